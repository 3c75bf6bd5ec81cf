"""The PID-DNN pipeline: record, train, tune, compare, and all four in order (:func:`pipeline`).

Each stage is a function that logs its progress through this module's logger (``pam-gym record``
and ``pam-gym train-dnn`` call them; the studies in ``benchmarks/`` build on them).
The pipeline with its defaults regenerates the shipped files in
``controllers/pid_dnn/pretrained/`` (``ship=True``):

1. :func:`record`: open-loop APRBS recordings (seeds 1, 2, 3; 120 s each) and one
   eq. 21 recording on ``PAMParams.bench()`` with ``Sensing.bench()`` at the controllers' nominal 5 kg;
2. :func:`train`: the 5-7-1 inverse model from the APRBS recordings
   (10,000 epochs, seed 0) at the chosen interval;
3. :func:`tune`: its PID gains by PSO (30 particles x 50 iterations, seed 0) on the
   bench sine at 3, 5, 7 kg with ITAE + 10 x saturation + 0.01 x action variation;
   the PSO-PID is tuned by the same call with ``controller="PID"``;
4. :func:`compare`: the controllers on the evaluation references (below) at 3, 5, 7 kg.

Evaluation references (:func:`evaluation_scenarios`), never used in tuning:
a sine from 5 to 95 mm at 0.04 Hz (at most 79 % of the speed limit at 3 kg) and
a trapezoid from 5 to 95 mm (90 % of the stroke: rise 4 s, dwell 3 s, fall 12 s,
dwell 5 s; at most 84 % of the speed limit at 3 kg), 48 s each, metrics after a
2 s warm-up.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from pam_gym.atomic import write_atomic
from pam_gym.extras import MissingExtraError
from pam_gym.physics.params import PAPER_MAX_VALVE_AREA

__all__ = ["record", "train", "tune", "compare", "pipeline", "evaluation_scenarios", "ramp_settling_times",
           "variant_files", "default_policies", "comparison_row", "format_rows", "recording_mismatch",
           "recording_settings", "network_key",
           "DEFAULT_INTERVAL", "RESULTS", "HARDWARE_NEUTRAL_SHIFT_THRESHOLD"]

#: The network interval [s] picked by the interval study (``benchmarks/interval_study.py``).
DEFAULT_INTERVAL = 0.1
#: Where the pipeline's files go by default.
RESULTS = Path("results/pid_dnn")
#: [mm^2] neutral-shift threshold of the safety while an excitation is recorded on a bench (see :func:`record`):
#: the full opening, so that only a shift beyond any plausible model error trips.
HARDWARE_NEUTRAL_SHIFT_THRESHOLD = PAPER_MAX_VALVE_AREA * 1e6


_log = logging.getLogger(__name__)


# ---------------------------------------------------------------------- 1. data
def record(output_dir: str | Path = RESULTS / "data", *, preset: str = "bench", mass: float = 5.0,
           seeds: Sequence[int] = (1, 2, 3), duration: float = 120.0, eq21: bool = True,
           dt: float | None = None, hardware: str | None = None, calibration: str | Path | None = None,
           port: int | None = None, config: str | Path | None = None,
           neutral_shift_threshold: float = HARDWARE_NEUTRAL_SHIFT_THRESHOLD,
           realtime_priority: int | None = None, compensate_deadband: bool = False) -> list[Path]:
    """Open-loop excitation recordings: one APRBS per seed (and eq. 21 with ``eq21``).

    Returns the recording files ``aprbs_<seed>.npz`` (and ``eq21.npz``) in ``output_dir``.
    ``preset``: "bench", "default" or "paper"; ``mass`` [kg]; ``duration`` [s]; ``dt`` [s]
    (default 1 ms in simulation, the hardware environment's 5 ms on a bench).

    ``hardware``: None (the simulation, ``PAMPositionEnv``) or a backend of
    ``PAMPositionHardware-v0`` (``"emulated"``, ``"remote"`` at ``port``, ``"nidaqmx"`` with the
    card's ``config`` file): the same excitations drive the bench through its ``calibration``
    file (required but on the emulated bench, which is calibrated at start), each episode's
    recording is written to ``output_dir/episodes/`` by the environment and copied to
    ``aprbs_<seed>.npz`` with the excitation in its metadata. On the emulated bench the preset
    and mass are its plant; on a real one they only set the nominal model (bounds, safety).
    ``neutral_shift_threshold`` [mm^2]: the safety's neutral-shift check compares the pressure
    with the nominal plant, which an unidentified bench is not: on a plant 20-30 % off the
    nominal one an open-loop excitation reads false shifts of 0.6-3.3 mm^2 (the most near the
    lower stop, where the pressure hardly depends on the opening), above the default 0.55 mm^2.
    While an excitation is recorded the threshold is the full opening (the paper's valve); the other
    checks (pressure trip and runaway, position limits, speed, sensor wiring, watchdog) stay.
    ``realtime_priority``: on a bench, the environment's ``SCHED_FIFO`` priority (None: the
    default scheduling; see ``PAMPositionHardware-v0``). ``compensate_deadband``: the
    environments' option (the valve's dead band jumped in the command path): a network meant to
    run with it on trains on data recorded with it on.
    """
    if hardware is not None:
        return _record_on_bench(Path(output_dir), hardware, preset=preset, mass=mass, seeds=seeds,
                                duration=duration, eq21=eq21, dt=5e-3 if dt is None else dt,
                                calibration=calibration, port=port, config=config,
                                neutral_shift_threshold=neutral_shift_threshold,
                                realtime_priority=realtime_priority, compensate_deadband=compensate_deadband)
    if realtime_priority is not None:
        raise ValueError(f"realtime_priority = {realtime_priority!r} is for a bench (hardware=...); the "
                         "simulation does not run in real time: use None")
    dt = 1e-3 if dt is None else dt
    from controllers.pid_dnn.data import record_excitation
    from pam_gym import PAMPositionEnv

    params, sensing = _preset(preset, mass)
    output_dir = Path(output_dir)
    paths = []
    for name, excitation, seed in _excitation_jobs(seeds, duration, eq21):
        start = time.perf_counter()
        env = PAMPositionEnv(params=params, dt=dt, reference="constant", episode_seconds=duration,
                             compensate_deadband=compensate_deadband, sensing=sensing)
        path = output_dir / f"{name}.npz"
        record_excitation(excitation, env, seed=seed, path=path,
                          metadata=recording_settings(name, seed, preset=preset, mass=mass, duration=duration,
                                                      dt=dt, compensate_deadband=compensate_deadband))
        _log.info(f"  recorded {path} ({duration:g} s, {time.perf_counter() - start:.1f} s)")
        paths.append(path)
    return paths



def recording_settings(name: str, seed: int, *, preset: str, mass: float, duration: float, dt: float,
                       compensate_deadband: bool) -> dict[str, Any]:
    """What made an excitation recording (its ``metadata["data"]``): the pipeline reuses a
    recording only when all of it matches. ``mass`` [kg], ``duration`` and ``dt`` [s]."""
    return {"name": name, "preset": preset, "mass_kg": mass, "seed": seed, "duration_s": duration, "dt_s": dt,
            "compensate_deadband": compensate_deadband}


def _preset(preset: str, mass: float):
    """The plant and the loop's sensing of ``preset`` at ``mass`` [kg]."""
    from pam_gym import PAMParams, Sensing

    presets = {"bench": lambda: (PAMParams.bench(mass=mass), Sensing.bench()),
               "default": lambda: (PAMParams(mass=mass), Sensing.ideal()),
               "paper": lambda: (PAMParams.paper().replace(mass=mass), Sensing.ideal())}
    if preset not in presets:
        raise ValueError(f"preset = {preset!r}; allowed: {list(presets)}")
    return presets[preset]()


def _excitation_jobs(seeds: Sequence[int], duration: float, eq21: bool) -> list:
    from pam_gym.signals.excitations import APRBS, Eq21Excitation

    jobs = [(f"aprbs_{s}", APRBS(duration, seed=int(s)), int(s)) for s in seeds]
    if eq21:
        jobs.append(("eq21", Eq21Excitation(), 0))
    return jobs


def _record_on_bench(output_dir: Path, hardware: str, *, preset: str, mass: float, seeds: Sequence[int],
                     duration: float, eq21: bool, dt: float, calibration, port, config,
                     neutral_shift_threshold: float, realtime_priority: int | None,
                     compensate_deadband: bool) -> list[Path]:
    """:func:`record` through ``PAMPositionHardware-v0`` on the backend ``hardware``."""
    import gymnasium as gym

    import pam_gym  # noqa: F401  (registers PAMPositionHardware-v0)
    from controllers.pid_dnn.data import describe_excitation, record_excitation
    from pam_gym.envs.pam_hardware import BACKENDS
    from pam_gym.hardware.safety import SafetyConfig
    from pam_gym.recording import Recording

    if hardware not in BACKENDS:
        raise ValueError(f"hardware = {hardware!r}; allowed: {list(BACKENDS)}")
    if hardware != "emulated" and calibration is None:
        raise ValueError(f"hardware = {hardware!r} needs a calibration file (pam-gym calibrate --backend {hardware} "
                         "--out FILE, then --calibration FILE)")
    params, sensing = _preset(preset, mass)
    options: dict[str, Any] = {"port": port} if hardware == "remote" else {}
    if hardware == "nidaqmx":
        options["config"] = config
    episodes = output_dir / "episodes"
    env = gym.make("PAMPositionHardware-v0", backend=hardware, dt=dt, params=params, sensing=sensing,
                   calibration=calibration,
                   episode_seconds=duration, reference="constant", recording_dir=episodes,
                   safety=SafetyConfig(neutral_shift_threshold=neutral_shift_threshold),
                   realtime_priority=realtime_priority, compensate_deadband=compensate_deadband, **options)
    paths = []
    try:
        for name, excitation, seed in _excitation_jobs(seeds, duration, eq21):
            start = time.perf_counter()
            data = {**recording_settings(name, seed, preset=preset, mass=mass, duration=duration, dt=dt,
                                         compensate_deadband=compensate_deadband), "hardware": hardware}
            record_excitation(excitation, env, seed=seed, metadata=data)
            episode = env.unwrapped.last_recording_path
            rec = Recording.load(episode)  # the environment's own file: calibrated units, volts, timing
            rec.metadata = {**rec.metadata, "excitation": describe_excitation(excitation), "data": data}
            path = rec.save(output_dir / f"{name}.npz")
            _log.info(f"  recorded {path} on the {hardware} bench ({duration:g} s at {dt * 1e3:g} ms, from {episode}; "
                 f"{time.perf_counter() - start:.1f} s)")
            paths.append(path)
    finally:
        env.close()
    return paths


# ---------------------------------------------------------------------- 2. training
def train(recordings: Sequence[str | Path], output: str | Path = RESULTS / "network.json", *,
          interval: float = DEFAULT_INTERVAL, epochs: int = 10_000, seed: int = 0, hidden: int = 7,
          cutoff: float | None = None, learning_rate: float = 0.01, figure: str | Path | None = None,
          progress: bool = True):
    """Train the 5-``hidden``-1 inverse model from recording files and save it (JSON).

    ``interval`` [s] (a multiple of the recordings' dt), ``cutoff`` [Hz] (default
    :func:`controllers.pid_dnn.data.default_cutoff`). ``figure``: the Fig. 8 plot (PNG).
    Returns the :class:`controllers.pid_dnn.training.TrainingResult`.
    """
    from controllers.pid_dnn.data import training_arrays
    from controllers.pid_dnn.training import plot_weights, train_dnn

    files = [str(p) for p in recordings]
    data = training_arrays(files, interval, cutoff=cutoff)
    _log.info(f"  training 5-{hidden}-1 at {interval * 1e3:g} ms on {data.info['train_samples']} samples "
         f"({data.info['validation_samples']} for validation), {epochs} epochs, seed {seed}")
    result = train_dnn(data, epochs=epochs, hidden=hidden, learning_rate=learning_rate, seed=seed,
                       progress=progress, metadata={"data_files": [Path(f).name for f in files]})
    result.network.save(output)
    r = result.report
    _log.info(f"  saved {output}: validation max error {r['validation']['max_error_mm2']:.3f} mm^2, variance "
         f"{r['validation']['error_variance_mm4']:.4f} mm^4 (scaled {r['validation']['max_error_scaled']:.3e}, "
         f"{r['validation']['error_variance_scaled']:.3e}); {r['seconds']:.1f} s")
    if figure is not None:
        Path(figure).parent.mkdir(parents=True, exist_ok=True)
        plot_weights(result, figure)
    return result


# ---------------------------------------------------------------------- 3. tuning
def _gains_document(result, controller: str, network: Path | None, fixed: dict[str, Any]) -> dict[str, Any]:
    return {"format": "pam-gym PID-DNN gains" if controller == "PID-DNN" else "pam-gym PID gains", "version": 1,
            "controller": controller, "network_file": None if network is None else network.name,
            "network_key": None if network is None else network_key(network), "parameters": result.parameters,
            "fixed": fixed, "tuning": result.__dict__}


def tune(network: str | Path | None, output: str | Path = RESULTS / "gains.json", *, controller: str = "PID-DNN",
         swarm_size: int = 30, iterations: int = 50, seed: int = 0, duration: float = 20.0,
         masses: Sequence[float] = (3.0, 5.0, 7.0), tune_eta: bool = False, fixed: dict[str, Any] | None = None,
         checkpoint: str | Path | None = None, resume: bool = False, progress: bool = True, workers: int = 1,
         compensate_deadband: bool = False):
    """PSO on the bench sine at ``masses`` [kg] (``duration`` [s] each), cost of
    :data:`controllers.tuning.COST_WEIGHTS`; ``controller`` "PID-DNN" (around the
    network file ``network``) or "PID" (``network`` ignored). Writes the gains JSON
    (``parameters``, ``fixed`` keywords, the whole tuning record). ``checkpoint`` +
    ``resume=True``: continue an interrupted run. ``workers`` > 1: split each swarm over that many
    processes (the same gains, bit for bit). ``compensate_deadband``: tune on the valve with its
    dead band jumped (the environments' option). Returns the TuningResult.
    """
    from controllers.pid_dnn.model import DNN
    from controllers.tuning import COST_WEIGHTS, bench_scenarios, fair_pid_problem, piddnn_problem
    from controllers.tuning import tune as pso_tune

    scenarios = bench_scenarios(duration, masses, compensate_deadband=compensate_deadband)
    fixed = dict(fixed or {})
    if controller == "PID-DNN":
        if network is None:
            raise ValueError("tune(controller='PID-DNN') needs the network file")
        problem = piddnn_problem(DNN.load(network), scenarios, tune_eta=tune_eta, fixed=fixed, **COST_WEIGHTS)
    elif controller == "PID":
        problem = fair_pid_problem(scenarios)
    else:
        raise ValueError(f"controller = {controller!r}; allowed: 'PID-DNN', 'PID'")
    _log.info(f"  tuning {controller} ({', '.join(problem.names)}): {swarm_size} particles x {iterations} iterations, "
         f"{len(scenarios)} scenarios of {duration:g} s, seed {seed}")
    # the checkpoint is tied to the problem's description (controller, scenarios, cost), not to
    # the network's weights: the pipeline names its checkpoint after the network file's hash
    from pam_gym.evaluation.executors import ProcessExecutor

    with ProcessExecutor(workers) if workers > 1 else contextlib.nullcontext() as executor:
        result = pso_tune(problem, swarm_size=swarm_size, iterations=iterations, seed=seed, progress=progress,
                          checkpoint=checkpoint, resume=resume, executor=executor)
    doc = _gains_document(result, controller, None if network is None else Path(network), fixed)
    output = write_atomic(output, json.dumps(doc, indent=1) + "\n")
    _log.info(f"  {controller}: {result.parameters}  cost {result.cost:.3f}  ({result.seconds:.1f} s)  -> {output}")
    try:  # the paper's Fig. 6: the swarm's best and mean cost over the iterations
        from controllers.tuning import plot_convergence

        figure = output.with_name(output.stem + "_convergence.png")
        plot_convergence(result.history(), path=figure)
        _log.info(f"  convergence (Fig. 6) -> {figure}")
    except MissingExtraError as error:
        _log.warning(f"  no convergence plot: {error}")
    return result


# ---------------------------------------------------------------------- 4. evaluation
def evaluation_scenarios(masses: Sequence[float] = (3.0, 5.0, 7.0), duration: float = 48.0,
                         warmup: float = 2.0, sine=None, compensate_deadband: bool = False) -> list:
    """The sine (default 5-95 mm, 0.04 Hz; or ``sine``, a ``Sine``) and the 90 % trapezoid on
    ``PAMParams.bench(mass=m)`` with ``Sensing.bench()`` (with the dead band jumped: ``compensate_deadband``)."""
    from pam_gym import PAMParams, Sensing
    from pam_gym.evaluation import Scenario
    from pam_gym.signals.references import Sine, Trapezoid

    sine = Sine(amplitude=0.045, frequency=0.04, offset=0.05) if sine is None else sine
    trapezoid = Trapezoid(low=0.005, high=0.095, rise_time=4.0, high_dwell=3.0, fall_time=12.0, low_dwell=5.0)
    return [Scenario(f"{name} {m:g} kg", ref, PAMParams.bench(mass=float(m)), duration=duration, warmup=warmup,
                     compensate_deadband=compensate_deadband, sensing=Sensing.bench())
            for name, ref in (("sine", sine), ("trapezoid", trapezoid)) for m in masses]


def ramp_settling_times(recording, trapezoid, band: float = 1e-3) -> list[float]:
    """For each ramp end of a trapezoid inside the record: time [s] after it until |e| stays
    within ``band`` [m] to the end of the following dwell (NaN: never within it)."""
    t, e = recording.t, np.abs(recording.tracking_error())
    out = []
    period = trapezoid.period
    rise_end = trapezoid.low_dwell + trapezoid.rise_time  # the end of the rise, then of the high dwell
    high_end = rise_end + trapezoid.high_dwell
    k = 0
    while True:
        base = k * period
        ends = [(base + rise_end, base + high_end), (base + period, base + period + trapezoid.low_dwell)]
        done = False
        for t_end, t_next in ends:
            if t_next > t[-1] + 1e-9:
                done = True
                break
            keep = (t >= t_end - 1e-9) & (t < t_next - 1e-9)
            outside = np.flatnonzero(e[keep] > band)
            tau = t[keep] - t_end
            if outside.size == 0:
                out.append(0.0)
            elif outside[-1] == keep.sum() - 1:
                out.append(float("nan"))
            else:
                out.append(float(tau[outside[-1] + 1]))
        if done:
            break
        k += 1
    return out


def variant_files(compensate_deadband: bool) -> tuple[str, str, str]:
    """The file names of one shipped variant: the network, its PID-DNN gains, the PSO-PID gains
    tuned beside it. "default" has the valve's dead band in the loop, "compensated" jumps it."""
    if compensate_deadband:
        return "compensated.json", "compensated_gains.json", "pso_pid_compensated_gains.json"
    return "default.json", "default_gains.json", "pso_pid_gains.json"


def default_policies(pso_pid_gains: str | Path | None = None, compensate_deadband: bool = False) -> dict[str, Any]:
    """The hand-tuned PID, the PSO-PID of ``pso_pid_gains`` (default: the shipped one) and the shipped
    PID-DNN, of the variant tuned with or without the dead band compensated."""
    from controllers import HAND_TUNED_GAINS, PID
    from controllers.pid_dnn.controller import PIDDNN, PRETRAINED_DIR, read_gains

    network, _, pso_pid = variant_files(compensate_deadband)
    gains_file = Path(pso_pid_gains) if pso_pid_gains is not None else PRETRAINED_DIR / pso_pid
    pso_gains = read_gains(gains_file, "PID")["parameters"]
    return {"PID hand-tuned": PID(**HAND_TUNED_GAINS), "PID PSO": PID(**pso_gains),
            "PID-DNN": PIDDNN.pretrained(Path(network).stem)}


def comparison_row(label: str, reference: str, scenarios: list, results: dict) -> dict[str, Any]:
    """One controller on one reference: each metric per mass (the scenarios named ``reference ...``)."""
    chosen = [s for s in scenarios if s.name.startswith(reference)]
    ms = [results[s.name].metrics for s in chosen]
    row = {"controller": label, "reference": reference,
           "itae_mm_s2": [float(m["itae"]) for m in ms],
           "max_error_percent": [float(m["max_error_percent_stroke"]) for m in ms],
           "rms_error_mm": [float(m["rms_error_mm"]) for m in ms],
           "action_variation_mm2_s": [float(m["action_variation_per_second"]) for m in ms],
           "saturation_percent": [100.0 * float(m["saturation_fraction"]) for m in ms]}
    if reference == "trapezoid":
        # NaN (never settles) propagates: max() of a list with NaN is reported as NaN
        row["settling_s_max"] = [float(np.max(ramp_settling_times(results[s.name].recording, s.reference)))
                                 for s in chosen]
    return row


def compare(policies: dict[str, Any] | None = None, output: str | Path | None = RESULTS / "comparison", *,
            masses: Sequence[float] = (3.0, 5.0, 7.0), duration: float = 48.0, warmup: float = 2.0,
            pso_pid_gains: str | Path | None = None, sine=None, compensate_deadband: bool = False):
    """The controllers on :func:`evaluation_scenarios` (``sine``: another ``Sine`` than the default;
    ``compensate_deadband``: the valve's dead band jumped); prints and saves (CSV/JSON) the table.

    Default policies: hand-tuned PID, the PSO-PID of ``pso_pid_gains`` (a gains JSON from
    :func:`tune`), the shipped PID-DNN (both of the "compensated" variant with
    ``compensate_deadband``). Returns ``(rows, table)``: one row per controller and
    reference with the means over the masses.
    """
    from pam_gym.evaluation import run_scenarios

    policies = default_policies(pso_pid_gains, compensate_deadband) if policies is None else policies
    scenarios = evaluation_scenarios(masses, duration, warmup, sine, compensate_deadband)
    trapezoid = scenarios[-1].reference
    first_settle = trapezoid.low_dwell + trapezoid.rise_time + trapezoid.high_dwell
    if duration < first_settle:
        raise ValueError(f"duration = {duration!r} s: the trapezoid's settling after its first ramp is judged over "
                         f"the dwell that ends at {first_settle:g} s; give at least {first_settle:g} s")
    rows, tables = [], []
    for label, policy in policies.items():
        table, results = run_scenarios(policy, scenarios, name=label)
        tables.append(table)
        rows.extend(comparison_row(label, ref, scenarios, results) for ref in ("sine", "trapezoid"))
    print(format_rows(rows, masses))  # the comparison's result
    if output is not None:
        output = Path(output)
        output.mkdir(parents=True, exist_ok=True)
        summary = {"masses_kg": list(masses), "compensate_deadband": compensate_deadband, "rows": rows}
        (output / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
        for label, table in zip(policies, tables):
            table.to_csv(output / f"{label.replace(' ', '_')}.csv")
    return rows, tables


def format_rows(rows: list[dict[str, Any]], masses: Sequence[float]) -> str:
    head = (f"{'controller':<16} {'ref':<10} {'ITAE [mm s^2] (per mass)':<30} {'mean':>7} {'max err %':>9} "
            f"{'RMS mm':>7} {'dA/dt mm^2/s':>12} {'sat %':>6} {'settle s':>8}")
    lines = [f"masses {list(masses)} kg", head]
    for r in rows:
        per = " / ".join(f"{v:.2f}" for v in r["itae_mm_s2"])
        settle = f"{max(r['settling_s_max']):8.2f}" if "settling_s_max" in r else " " * 8
        lines.append(f"{r['controller']:<16} {r['reference']:<10} {per:<30} {np.mean(r['itae_mm_s2']):7.2f} "
                     f"{max(r['max_error_percent']):9.2f} {np.mean(r['rms_error_mm']):7.3f} "
                     f"{np.mean(r['action_variation_mm2_s']):12.0f} {np.mean(r['saturation_percent']):6.2f} {settle}")
    return "\n".join(lines)


# ---------------------------------------------------------------------- everything
def _same_tuning(path: Path, swarm_size: int, iterations: int, seed: int, duration: float,
                 compensate_deadband: bool, network: Path | None = None) -> bool:
    """Whether ``path`` holds a tuning with this budget, seed and the bench scenarios: of the PID, or with
    ``network`` of the PID-DNN around that network's weights (:func:`network_key`)."""
    from controllers.pid_dnn.controller import read_gains
    from controllers.tuning import bench_scenarios

    if not path.exists():
        return False
    document = read_gains(path, "PID" if network is None else "PID-DNN")
    if network is not None and document.get("network_key") != network_key(network):
        return False
    record = document.get("tuning", {})
    scenarios = bench_scenarios(duration, compensate_deadband=compensate_deadband)
    return (record.get("swarm_size") == swarm_size and record.get("iterations") == iterations
            and record.get("seed") == seed
            and record.get("scenarios") == json.loads(json.dumps([s.describe() for s in scenarios])))


def recording_mismatch(path: Path, *, duration: float, dt: float = 1e-3, preset: str = "bench", mass: float = 5.0,
                       compensate_deadband: bool = False) -> str | None:
    """Why the recording at ``path`` is not what the simulated :func:`record` makes with these settings
    (the seed and excitation its name says, ``aprbs_<seed>`` or ``eq21``; ``duration`` and ``dt`` [s],
    ``preset``, ``mass`` [kg], the valve), or None when it is."""
    from pam_gym.recording import Recording, RecordingError

    path = Path(path)
    name = path.stem
    seed = int(name.removeprefix("aprbs_")) if name.startswith("aprbs_") else 0
    settings = recording_settings(name, seed, preset=preset, mass=mass, duration=duration, dt=dt,
                                  compensate_deadband=compensate_deadband)
    if not path.is_file():
        return f"there is no {path}"
    try:
        rec = Recording.load(path)
    except RecordingError as exc:
        return str(exc)
    made = rec.metadata.get("data", {})
    differ = [f"{key} {made.get(key)!r} (this run: {value!r})" for key, value in settings.items()
              if made.get(key) != value] + ([f"hardware {made['hardware']!r}"] if "hardware" in made else [])
    samples = round(duration / dt) + 1
    if not differ and rec.num_samples != samples:
        differ.append(f"{rec.num_samples} samples (this run: {samples})")
    return f"{path} was made with {', '.join(differ)}" if differ else None


def network_key(path: str | Path) -> str:
    """A short digest of the network in the file ``path``: its weights, scaling and interval, not its
    training record (which holds the training's wall time), so that training again with the same
    seed and data gives the same key."""
    import hashlib

    from controllers.pid_dnn.model import DNN

    content = {k: v for k, v in DNN.load(path).to_dict().items() if k != "training"}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:12]


def pipeline(output_dir: str | Path = RESULTS, *, seed: int = 0, interval: float = DEFAULT_INTERVAL,
             epochs: int = 10_000, swarm_size: int = 30, iterations: int = 50, duration: float = 20.0,
             record_seconds: float = 120.0, ship: bool = False, resume: bool = True,
             evaluate: bool = True, workers: int = 1, compensate_deadband: bool = False) -> dict[str, Any]:
    """Record, train, tune the PID-DNN and (for the comparison) the PSO-PID with the same budget,
    compare, every stage on the bench preset with the valve's dead band in the loop or, with
    ``compensate_deadband``, jumped (the environments' option); with ``ship=True`` copy the network
    and both gain files into ``controllers/pid_dnn/pretrained/`` (as the variant of
    :func:`variant_files`). Existing recordings are reused; the PSO stages resume
    from their checkpoints (``output_dir/*.ckpt``) when ``resume``; ``workers`` > 1 splits each swarm over
    that many processes (the same gains, bit for bit). Returns the paths and timings.
    """
    import shutil

    from controllers.pid_dnn.controller import PRETRAINED_DIR

    out = Path(output_dir)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    _log.info("[1/4] recording open-loop excitations")
    data_dir = out / "data"
    names = [data_dir / f"aprbs_{s}.npz" for s in (1, 2, 3)] + [data_dir / "eq21.npz"]
    mismatch = [recording_mismatch(p, duration=record_seconds, compensate_deadband=compensate_deadband)
                for p in names]
    if not any(mismatch):
        _log.info(f"  reusing {[str(p) for p in names]} (made with these settings)")
    else:
        _log.info(f"  recording afresh: {next(m for m in mismatch if m)}")
        record(data_dir, duration=record_seconds, dt=1e-3, compensate_deadband=compensate_deadband)
    timings["record_s"] = time.perf_counter() - t0
    _log.info("[2/4] training the network")
    t1 = time.perf_counter()
    network_name, gains_name, pso_pid_name = variant_files(compensate_deadband)
    network = out / network_name
    result = train(names[:3], network, interval=interval, epochs=epochs, seed=seed, figure=out / "fig8_weights.png")
    timings["train_s"] = time.perf_counter() - t1
    _log.info("[3/4] tuning the PID-DNN's gains, then the PSO-PID with the same budget")
    t2 = time.perf_counter()
    # named after the network's weights: a checkpoint of another network never resumes here, and one
    # of this network does even though training again rewrote its file (with another wall time)
    ckpt = out / f"piddnn-{network_key(network)}.ckpt"
    if _same_tuning(out / gains_name, swarm_size, iterations, seed, duration, compensate_deadband, network):
        _log.info(f"  reusing {out / gains_name} (this network, the same budget, seed and scenarios)")
    else:
        tune(network, out / gains_name, controller="PID-DNN", swarm_size=swarm_size, iterations=iterations,
             seed=seed, duration=duration, checkpoint=ckpt, resume=resume and ckpt.exists(), workers=workers,
             compensate_deadband=compensate_deadband)
        ckpt.unlink(missing_ok=True)  # finished: nothing to resume
    timings["tune_piddnn_s"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    pid_file = out / pso_pid_name
    if _same_tuning(pid_file, swarm_size, iterations, seed, duration, compensate_deadband):
        _log.info(f"  reusing {pid_file} (same budget, seed and scenarios)")
    else:
        tune(None, pid_file, controller="PID", swarm_size=swarm_size, iterations=iterations, seed=seed,
             duration=duration, checkpoint=out / "pid.ckpt", resume=resume and (out / "pid.ckpt").exists(),
             workers=workers, compensate_deadband=compensate_deadband)
        (out / "pid.ckpt").unlink(missing_ok=True)
    timings["tune_pid_s"] = time.perf_counter() - t3
    if ship:
        for name in (network_name, gains_name, pso_pid_name):
            shutil.copyfile(out / name, PRETRAINED_DIR / name)
            _log.info(f"  shipped {PRETRAINED_DIR / name}")
    if evaluate:
        _log.info("[4/4] comparison on the evaluation references")
        from controllers import HAND_TUNED_GAINS, PID
        from controllers.pid_dnn.controller import PIDDNN, read_gains

        pid_gains = read_gains(pid_file, "PID")["parameters"]
        gains = read_gains(out / gains_name)
        from controllers.pid_dnn.model import DNN
        piddnn = PIDDNN(DNN.load(network), **gains["parameters"], **gains["fixed"])
        compare({"PID hand-tuned": PID(**HAND_TUNED_GAINS), "PID PSO": PID(**pid_gains), "PID-DNN": piddnn},
                out / "comparison", compensate_deadband=compensate_deadband)
    timings["total_s"] = time.perf_counter() - t0
    (out / "pipeline.json").write_text(json.dumps({"seed": seed, "interval": interval, "epochs": epochs,
                                                   "compensate_deadband": compensate_deadband,
                                                   "swarm_size": swarm_size, "iterations": iterations,
                                                   "timings": timings,
                                                   "training": result.report}, indent=1) + "\n")
    _log.info(f"done in {timings['total_s']:.0f} s: {timings}")
    return {"output_dir": str(out), "timings": timings}
