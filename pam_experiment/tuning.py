"""The fair fight: every tunable controller tuned with one PSO budget and one cost, per plant.

:class:`FairTuning` holds the budget (particles, iterations, seed) and the cost
(objective and penalty weights, tuning scenarios); :meth:`FairTuning.problem`
builds the :class:`controllers.tuning.TuningProblem` of each controller from
it, so the PSO-PID, the SMC and the PID-DNN see the same swarm and the same
cost on the plant they are judged on:

    cost = mean over the built-in sine (0-80 mm, 0.05 Hz, 20 s) at 3, 5, 7 kg of
           ITAE [mm s^2] + 10 x saturation fraction + 0.01 x action variation [mm^2/s]

(:data:`controllers.tuning.COST_WEIGHTS`, the PID-DNN pipeline's cost:
chattering and saturation are part of the score). The benchmark's signals are
other references (5-95 mm), so no controller is judged on what it was tuned on.

Tuned parameters: PID kp, ki, kd (log scale, the bounds of
:data:`controllers.tuning.PID_BOUNDS`); SMC surface bandwidth lam,
switching gain, boundary layer and reaching rate (:data:`SMC_BOUNDS`, log
scale) on each plant's nominal 5 kg model; the PID-DNN's kp, ki, kd around
the network. The network itself is trained (not tuned) by the PID-DNN
pipeline (:func:`controllers.pid_dnn.pipeline.record`, :func:`controllers.pid_dnn.pipeline.train`)
on bench recordings at 5 kg.

The shipped results live in ``tuned/`` beside this module (``pam-gym bench
--retune --ship`` rewrote them); :class:`TunedSet` reads a folder of them.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from controllers.tuning import COST_WEIGHTS, PID_BOUNDS
from pam_gym.evaluation import Scenario
from pam_gym.jsonfile import read_json
from pam_experiment.suite import PLANTS, SENSING

_log = logging.getLogger(__name__)

__all__ = ["FairTuning", "TunedSet", "read_tuned_folder", "SMC_BOUNDS", "SHIPPED_DIR", "TUNED_CONTROLLERS",
           "smc_factory", "retune", "ship"]

#: The shipped tuned parameters (package data).
SHIPPED_DIR = Path(__file__).resolve().parent / "tuned"
#: The controllers PSO tunes, by the label they carry in the benchmark.
TUNED_CONTROLLERS = ("PSO-PID", "SMC", "PID-DNN")
#: SMC parameters: lam [1/s], gain K [m/s^3], boundary_layer phi [m/s^2], reaching_rate eta [1/s].
SMC_BOUNDS = {"names": ("lam", "gain", "boundary_layer", "reaching_rate"),
              "lower": (3.0, 0.1, 0.05, 1.0), "upper": (300.0, 1000.0, 500.0, 300.0)}
_FILE_FORMAT = "pam-gym benchmark tuned parameters"


def smc_factory(nominal) -> Callable[[np.ndarray], Any]:
    """(K, 4) SMC parameters -> one SMC on ``nominal`` holding K parameter sets.

    The SMC's constructor takes one parameter set; its control law broadcasts every
    parameter over the batch, so the per-member arrays replace the scalars after
    construction (checked: each value positive and finite, as the constructor checks).
    The surface coefficients are those of the integral surface, (3 lam, 3 lam^2, lam^3)."""
    from controllers import SMC

    def build(x: np.ndarray) -> SMC:
        x = np.atleast_2d(np.asarray(x, dtype=float))
        for j, name in enumerate(SMC_BOUNDS["names"]):
            bad = ~(np.isfinite(x[:, j]) & (x[:, j] > 0))
            if np.any(bad):
                raise ValueError(f"SMC {name} = {float(x[bad, j][0])!r} is outside the allowed range (0, inf)")
        smc = SMC(nominal, lam=float(x[0, 0]), gain=float(x[0, 1]), boundary_layer=float(x[0, 2]),
                  reaching_rate=float(x[0, 3]), integral=True)
        if x.shape[0] > 1:
            lam = x[:, 0]
            smc.lam, smc.gain, smc.boundary_layer, smc.reaching_rate = lam, x[:, 1], x[:, 2], x[:, 3]
            smc.coefficients = (3.0 * lam, 3.0 * lam ** 2, lam ** 3)
        return smc

    return build


@dataclass(frozen=True)
class FairTuning:
    """One PSO budget and one cost for every controller (module docstring).

    ``swarm_size`` particles x ``iterations`` (after the initial swarm), ``seed``;
    tuning scenarios: the built-in ``sine`` for ``duration`` [s] at ``masses`` [kg];
    cost: ``objective`` + ``saturation_weight`` x saturation fraction +
    ``chattering_weight`` x action variation [mm^2/s]."""

    swarm_size: int = 20
    iterations: int = 30
    seed: int = 0
    duration: float = 20.0
    masses: tuple[float, ...] = (3.0, 5.0, 7.0)
    objective: str = "itae"
    saturation_weight: float = COST_WEIGHTS["saturation_weight"]
    chattering_weight: float = COST_WEIGHTS["chattering_weight"]

    def scenarios(self, plant: str) -> list[Scenario]:
        """The tuning scenarios on ``plant`` (a key of :data:`~pam_experiment.suite.PLANTS`)."""
        if plant not in PLANTS:
            raise ValueError(f"plant = {plant!r}; allowed: {list(PLANTS)}")
        return [Scenario(f"tuning sine {m:g} kg", "sine", PLANTS[plant].replace(mass=float(m)),
                         duration=self.duration, sensing=SENSING[plant]) for m in self.masses]

    def cost_keywords(self) -> dict[str, Any]:
        return {"objective": self.objective, "saturation_weight": self.saturation_weight,
                "chattering_weight": self.chattering_weight}

    def problem(self, controller: str, plant: str, network=None):
        """The tuning problem of ``controller`` (one of :data:`TUNED_CONTROLLERS`) on ``plant``;
        the PID-DNN needs its ``network`` (a :class:`controllers.pid_dnn.DNN`)."""
        from controllers.tuning import TuningProblem, pid_problem, piddnn_problem

        scenarios = self.scenarios(plant)
        if controller == "PSO-PID":
            return pid_problem(scenarios, **PID_BOUNDS, scale="log", **self.cost_keywords())
        if controller == "SMC":
            return TuningProblem("SMC", smc_factory(PLANTS[plant]), SMC_BOUNDS["names"],
                                 np.array(SMC_BOUNDS["lower"]), np.array(SMC_BOUNDS["upper"]), scenarios=scenarios,
                                 scale="log", **self.cost_keywords())
        if controller == "PID-DNN":
            if network is None:
                raise ValueError("the PID-DNN's tuning problem needs its network")
            return piddnn_problem(network, scenarios, **PID_BOUNDS, scale="log", **self.cost_keywords())
        raise ValueError(f"controller = {controller!r}; allowed: {list(TUNED_CONTROLLERS)}")

    def describe(self) -> dict[str, Any]:
        return {**asdict(self), "masses": list(self.masses)}


def read_tuned_folder(folder: Path) -> dict[tuple[str, str], dict[str, Any]]:
    """The tuned-parameter documents of ``folder`` by (controller, plant); ``FileNotFoundError`` or
    ``ValueError`` naming the folder or the file and what is wrong (``pam-gym bench --tuned`` checks
    its folder with this before any work)."""
    from pam_gym.jsonfile import check_header

    advice = "run pam-gym bench --retune to make them"
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder} is not a folder of tuned parameter files; {advice}")
    files = {(c, p): folder / TunedSet.file_name(c, p) for c in TUNED_CONTROLLERS for p in PLANTS}
    missing = [path.name for path in files.values() if not path.is_file()]
    if missing:
        raise FileNotFoundError(f"{folder} lacks the tuned parameter files {missing}; {advice}")
    documents = {}
    for key, path in files.items():
        documents[key] = read_json(path, "tuned-parameter file", advice=advice)
        check_header(documents[key], str(path), "tuned-parameter file", _FILE_FORMAT, 1, "tuned-parameter file",
                     advice=advice)
        parameters = documents[key].get("tuning", {}).get("parameters")
        if not isinstance(parameters, dict) or not all(isinstance(v, (int, float)) for v in parameters.values()):
            raise ValueError(f"{path}: 'tuning.parameters' must be an object of numbers, got {parameters!r}")
    return documents


class TunedSet:
    """The tuned parameters of a folder (default: the shipped ones) as policies per plant.

    Files: ``<controller>_<plant>.json`` for each tuned controller and plant, ``network.json``
    (the PID-DNN's network; without it, the network of ``PIDDNN.pretrained()``),
    ``network_history.json`` (its training, for Fig. 8) and ``manifest.json`` (provenance)."""

    def __init__(self, folder: str | Path = SHIPPED_DIR) -> None:
        self.folder = Path(folder)
        self.documents = read_tuned_folder(self.folder)
        self._network = None

    @staticmethod
    def file_name(controller: str, plant: str) -> str:
        return f"{controller.lower().replace('-', '_')}_{plant}.json"

    def file(self, controller: str, plant: str) -> Path:
        return self.folder / self.file_name(controller, plant)

    def parameters(self, controller: str, plant: str) -> dict[str, float]:
        return dict(self.documents[(controller, plant)]["tuning"]["parameters"])

    @staticmethod
    def network_file(folder: Path) -> Path:
        """``folder/network.json``, or the network of ``PIDDNN.pretrained()`` when the folder has none."""
        from controllers.pid_dnn import PRETRAINED_DIR

        path = Path(folder) / "network.json"
        return path if path.is_file() else PRETRAINED_DIR / "default.json"

    def network(self):
        from controllers.pid_dnn import DNN

        if self._network is None:
            self._network = DNN.load(self.network_file(self.folder))
        return self._network

    def network_history(self) -> dict[str, Any] | None:
        path = self.folder / "network_history.json"
        return read_json(path, "network training history") if path.is_file() else None

    def manifest(self) -> dict[str, Any]:
        path = self.folder / "manifest.json"
        return read_json(path, "tuned-parameter manifest") if path.is_file() else {}

    def histories(self) -> dict[tuple[str, str], Any]:
        """(controller, plant) -> :class:`controllers.tuning.PSOHistory` of its tuning (Fig. 6)."""
        from controllers.tuning import TuningResult

        return {key: TuningResult(**doc["tuning"]).history() for key, doc in self.documents.items()}

    def pso_pid(self, plant: str):
        from controllers import PID

        return PID(**self.parameters("PSO-PID", plant))

    def smc(self, plant: str):
        p = self.parameters("SMC", plant)
        return smc_factory(PLANTS[plant])(np.array([[p[name] for name in SMC_BOUNDS["names"]]]))

    def piddnn(self, plant: str):
        from controllers import PIDDNN

        return PIDDNN(self.network(), **self.parameters("PID-DNN", plant))


def _train_network(folder: Path, data_folder: Path, quick: bool):
    """Record the bench excitations and train the network with the PID-DNN pipeline's defaults."""
    from controllers.pid_dnn import pipeline

    # quick: the shortest recordings the time-block split accepts (6 blocks of 10 s)
    recordings = pipeline.record(data_folder, duration=60.0 if quick else 120.0, eq21=False)
    result = pipeline.train(recordings, folder / "network.json", epochs=200 if quick else 10_000, seed=0,
                           progress=False)
    # about 100 snapshots of the weights: enough for Fig. 8, small enough to ship
    step = max(1, len(result.history_epochs) // 100)
    history = {"epochs": result.history_epochs[::step].tolist(),
               "train_mse_scaled": result.history_train_mse[::step].tolist(),
               "validation_mse_scaled": result.history_valid_mse[::step].tolist(),
               "parameters": result.history_parameters[::step].tolist(),
               "hidden": result.network.hidden, "inputs": result.network.num_inputs, "report": result.report}
    (folder / "network_history.json").write_text(json.dumps(history) + "\n")
    return result.network


def retune(folder: str | Path, fair: FairTuning = FairTuning(), *, quick: bool = False,
           data_folder: str | Path | None = None, command: str = "pam-gym bench --retune",
           train_network: bool = True) -> "TunedSet":
    """Train the PID-DNN's network, then PSO-tune every controller of :data:`TUNED_CONTROLLERS`
    on every plant with ``fair``; write the files :class:`TunedSet` reads into ``folder``.

    ``quick``: a short recording and 200 epochs (a smoke run; ``fair`` sets the PSO budget).
    ``data_folder``: where the excitation recordings go (default ``folder/../retune_data``).
    ``train_network=False``: keep the shipped network (copied into ``folder``) and tune only."""
    from controllers.pid_dnn import DNN
    from controllers.tuning import tune

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    data_folder = Path(data_folder) if data_folder is not None else folder.parent / "retune_data"
    start = time.perf_counter()
    if train_network:
        _log.info(f"retune: training the PID-DNN's network on bench recordings ({'quick' if quick else 'full'})")
        network = _train_network(folder, data_folder, quick)
    else:
        shipped = TunedSet.network_file(SHIPPED_DIR)
        shutil.copyfile(shipped, folder / "network.json")
        if (SHIPPED_DIR / "network_history.json").is_file():
            shutil.copyfile(SHIPPED_DIR / "network_history.json", folder / "network_history.json")
        network = DNN.load(folder / "network.json")
    seconds = {"network": time.perf_counter() - start}
    for plant in PLANTS:
        for controller in TUNED_CONTROLLERS:
            problem = fair.problem(controller, plant, network)
            _log.info(f"retune: {controller} on the {plant} plant, {fair.swarm_size} particles x {fair.iterations} "
                 f"iterations, seed {fair.seed}")
            result = tune(problem, swarm_size=fair.swarm_size, iterations=fair.iterations, seed=fair.seed,
                          progress=True)
            doc = {"format": _FILE_FORMAT, "version": 1, "controller": controller, "plant": plant,
                   "problem": problem.describe(), "budget": fair.describe(), "tuning": result.__dict__}
            path = folder / f"{controller.lower().replace('-', '_')}_{plant}.json"
            path.write_text(json.dumps(doc, indent=1) + "\n")
            seconds[f"{controller} {plant}"] = result.seconds
            _log.info(f"retune:   {result.parameters}  cost {result.cost:.3f}  ({result.seconds:.0f} s) -> {path}")
    manifest = {"command": command, "made_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
                "fair_tuning": fair.describe(), "quick": quick, "seconds": seconds,
                "network_trained": train_network,
                "network": "network.json (trained by controllers.pid_dnn.pipeline.train on APRBS seeds 1-3 of "
                           "PAMParams.bench() at 5 kg, 100 ms interval, seed 0)"}
    (folder / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    _log.info(f"retune: done in {time.perf_counter() - start:.0f} s")
    return TunedSet(folder)


def ship(folder: str | Path) -> list[Path]:
    """Copy a retuned folder's files into the package (:data:`SHIPPED_DIR`)."""
    SHIPPED_DIR.mkdir(parents=True, exist_ok=True)
    copied = []
    for path in sorted(Path(folder).glob("*.json")):
        shutil.copyfile(path, SHIPPED_DIR / path.name)
        copied.append(SHIPPED_DIR / path.name)
    return copied


