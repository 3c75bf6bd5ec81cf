"""``pam-gym sweep``: the shipped controllers on a Monte-Carlo sweep of plant variations.

The controllers (each built in the worker from a picklable factory):

* ``PID``: the hand-tuned gains (``controllers.HAND_TUNED_GAINS``);
* ``PSO-PID``: the PSO-tuned gains shipped with the PID-DNN (``pso_pid_gains.json``);
* ``SMC``: on the nominal model ``PAMParams.bench()``, the centre of the sweep;
* ``PID-DNN``: ``controllers.PIDDNN.pretrained()``;
* the shipped RL agent (``controllers/rl/pretrained``, labelled by its name, run at its
  own control period), when one is shipped: its files are read once, at the start, and
  travel with the jobs (:class:`AgentSnapshot`).

The controllers that :func:`controllers.rollout.rollout` compiles (all but the RL agent) run
in its compiled closed loop, the others through the harness; every one reports the metrics
``pam_gym.evaluation.harness.METRICS_ALONE``.

The plants are :class:`pam_gym.evaluation.sweep.PlantVariations` around
``PAMParams.bench()`` and ``Sensing.bench()`` (mass, damping, friction, valve lag,
dead band, sensor noise, supply pressure); see docs/sweep.md.
"""

from __future__ import annotations

import functools
import shutil
from pathlib import Path
from typing import Any, Callable

from controllers.rollout import rollout
from pam_gym.evaluation import Scenario
from pam_gym.evaluation.executors import make_executor
from pam_gym.evaluation.sweep import PlantVariations, SweepResult, auto_batch_size, run_sweep
from pam_gym.physics.params import PAMParams
from pam_gym.progress import ProgressBar

__all__ = ["shipped_factories", "AgentSnapshot", "sweep", "job_store"]


def job_store(out: Path) -> Path:
    """Where :func:`sweep` keeps the finished jobs until the sweep's files are written: an
    interrupted sweep run again with the same options and ``out`` runs only the jobs it lacks."""
    return Path(out) / "unfinished-jobs"


def shipped_factories(rl: bool = True) -> tuple[dict[str, Callable[[], Any]], list[str]]:
    """``({label: factory}, notes)``: the shipped controllers as picklable factories, and a note
    for each one left out (no shipped RL agent, or ``rl=False``)."""
    from controllers import HAND_TUNED_GAINS, PID, PIDDNN, SMC
    from controllers.pid_dnn.controller import PRETRAINED_DIR, read_gains

    gains = read_gains(PRETRAINED_DIR / "pso_pid_gains.json", "PID")["parameters"]
    factories: dict[str, Callable[[], Any]] = {
        "PID": functools.partial(PID, **HAND_TUNED_GAINS),
        "PSO-PID": functools.partial(PID, **gains),
        "SMC": functools.partial(SMC, PAMParams.bench()),
        "PID-DNN": PIDDNN.pretrained,
    }
    notes: list[str] = []
    if not rl:
        notes.append("RL agent left out (--no-rl)")
        return factories, notes
    try:
        from controllers import rl as rl_agents

        snapshot = AgentSnapshot.of(rl_agents.PRETRAINED_DIR)
        agent = snapshot()  # loaded once here for its name; each job loads its own from the same bytes
    except (ImportError, FileNotFoundError) as exc:
        notes.append(f"RL agent left out: {exc}")
        return factories, notes
    factories[agent.name] = snapshot
    return factories, notes


class AgentSnapshot:
    """A picklable RL-agent factory that carries the agent's files (a few hundred kB) as bytes.

    Every job of a sweep then runs the agent the sweep started with, on any machine of a
    cluster, even if the shipped files change meanwhile (a new ``pam-gym train-rl --ship``)."""

    def __init__(self, files: dict[str, bytes]) -> None:
        self.files = dict(files)

    @classmethod
    def of(cls, folder: Path) -> "AgentSnapshot":
        """The files of the agent folder ``folder``, read now."""
        if not (folder / "metadata.json").is_file():
            raise FileNotFoundError(f"no agent in {folder} (no metadata.json); train one with pam-gym train-rl --ship")
        return cls({p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()})

    def __call__(self):
        import tempfile

        from controllers.rl import load_agent

        with tempfile.TemporaryDirectory(prefix="pam-gym-agent-") as folder:
            for name, data in self.files.items():
                (Path(folder) / name).write_bytes(data)
            return load_agent(folder)


def sweep(*, variations: int = 1000, duration: float = 20.0, reference: str = "sine", seed: int = 0,
          executor: str = "processes", address: str | None = None, workers: int | None = None,
          batch_size: int | None = None, out: Path = Path("results/sweep"), rl: bool = True,
          plot: bool = True) -> SweepResult:
    """Run the sweep, print the summary, write ``sweep.csv``, ``sweep.json`` and ``sweep_boxplot.png`` in ``out``
    (each finished job is kept in :func:`job_store` until then, so that a rerun resumes)."""
    factories, notes = shipped_factories(rl)
    plants = PlantVariations(variations, seed=seed)
    scenario = Scenario("sweep", reference, duration=duration, seed=seed)
    ranges = ", ".join(f"{k} {lo:.4g}..{hi:.4g}" for k, (lo, hi) in plants.ranges.items())
    print(f"sweep: {variations} plant variations around PAMParams.bench() and Sensing.bench() (SI: {ranges}), "
          f"seed {seed}")
    for note in notes:
        print(note)
    with make_executor(executor, workers=workers, address=address) as ex:
        batch_size = auto_batch_size(variations, ex.workers) if batch_size is None else batch_size
        print(f"{len(factories)} controllers ({', '.join(factories)}), {duration:g} s of {reference!r} each, "
              f"batches of {batch_size}, executor {executor} with {ex.workers} worker(s)")
        result = run_sweep(factories, plants, scenario, executor=ex, batch_size=batch_size,
                           progress=ProgressBar("sweep", unit="job"), evaluator=rollout, job_store=job_store(out))
    seconds = result.run["seconds"]
    if result.run["jobs_kept"]:
        print(f"resumed: {result.run['jobs_kept']} of {result.run['jobs']} jobs from {job_store(out)}")
    print(f"{len(factories) * variations} runs of {duration:g} s in {seconds:.1f} s")
    print(result.format())
    out.mkdir(parents=True, exist_ok=True)
    result.to_csv(out / "sweep.csv")
    result.to_json(out / "sweep.json")
    written = [out / "sweep.csv", out / "sweep.json"]
    if plot:
        result.plot(out / "sweep_boxplot.png")
        written.append(out / "sweep_boxplot.png")
    shutil.rmtree(job_store(out))  # the files hold every job now
    print("saved " + ", ".join(map(str, written)))
    return result
