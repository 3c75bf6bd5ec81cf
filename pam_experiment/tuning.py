"""The fair fight: every tunable controller tuned with one PSO budget and one cost, per plant.

:class:`FairTuning` holds the budget (particles, iterations, seed) and the cost
(objective and penalty weights, the tuning scenarios of
:data:`pam_experiment.suite.TUNING`); :meth:`FairTuning.problem` builds the
:class:`controllers.tuning.TuningProblem` of each controller from it, so the
PSO-PID, the PID with a linear feedforward, the SMC and the PID-DNN see the
same swarm and the same cost on the plant they are judged on:

    cost = mean over the tuning set (built-in sine and trapezoid, 20 s, at 3, 5, 7 kg
           of the nominal preset, seed 0) of
           ITAE [mm s^2] + 10 x saturation fraction + 0.01 x action variation [mm^2/s]

(:data:`controllers.tuning.COST_WEIGHTS`: chattering and saturation are part of
the score). The judged set (:mod:`pam_experiment.suite`) shares no reference,
mass, plant or seed with it.

Tuned parameters: PID kp, ki, kd (log scale, :data:`controllers.tuning.PID_BOUNDS`),
the same three for the PID + linear feedforward and the PID-DNN around their
fixed maps; SMC surface bandwidth, switching gain, boundary layer, reaching
rate and the state estimate's filter time (:data:`SMC_BOUNDS`, log scale) on
each plant's nominal 5 kg model. The network is trained (not tuned) by the
PID-DNN pipeline on bench recordings at 5 kg; the linear feedforward is the
least-squares fit to the same training samples
(:meth:`controllers.pid_dnn.linear.LinearModel.fit`).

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
from pam_experiment.suite import PLANTS, tuning_scenarios

_log = logging.getLogger(__name__)

__all__ = ["FairTuning", "TunedSet", "read_tuned_folder", "SMC_BOUNDS", "SHIPPED_DIR", "TUNED_CONTROLLERS",
           "smc_factory", "retune", "ship", "tuned_file_name"]

#: The shipped tuned parameters (package data).
SHIPPED_DIR = Path(__file__).resolve().parent / "tuned"
#: The controllers PSO tunes, by the label they carry in the benchmark.
TUNED_CONTROLLERS = ("PSO-PID", "PID+LinFF", "SMC", "PID-DNN")
#: SMC parameters: lam [1/s], gain K [m/s^3], boundary_layer phi [m/s^2], reaching_rate eta [1/s],
#: filter_time tf [s] of the state estimate (from half a control period to 50 of them).
SMC_BOUNDS = {"names": ("lam", "gain", "boundary_layer", "reaching_rate", "filter_time"),
              "lower": (3.0, 0.1, 0.05, 1.0, 5e-4), "upper": (300.0, 1000.0, 500.0, 300.0, 0.05)}
_FILE_FORMAT = "pam-gym benchmark tuned parameters"


def smc_factory(nominal) -> Callable[[np.ndarray], Any]:
    """(K, 5) SMC parameters (:data:`SMC_BOUNDS` order) -> one SMC on ``nominal`` holding K parameter sets."""
    from controllers import SMC

    def build(x: np.ndarray) -> SMC:
        x = np.atleast_2d(np.asarray(x, dtype=float))
        return SMC(nominal, **{name: x[:, j] for j, name in enumerate(SMC_BOUNDS["names"])}, integral=True)

    return build


def tuned_file_name(controller: str, plant: str) -> str:
    """``<controller>_<plant>.json`` with the label made a file name (``PID+LinFF`` -> ``pid_linff``)."""
    return f"{controller.lower().replace('-', '_').replace('+', '_')}_{plant}.json"


class _LinearFactory:
    """(K, 3) kp, ki, kd -> a PIDLinear holding K gain sets around a fixed linear model."""

    def __init__(self, model) -> None:
        self.model = model

    def __call__(self, x: np.ndarray):
        from controllers.pid_dnn.linear import PIDLinear

        x = np.atleast_2d(x)
        return PIDLinear(self.model, kp=x[:, 0], ki=x[:, 1], kd=x[:, 2])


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
    objective: str = "itae"
    saturation_weight: float = COST_WEIGHTS["saturation_weight"]
    chattering_weight: float = COST_WEIGHTS["chattering_weight"]

    def scenarios(self, plant: str) -> list[Scenario]:
        """The tuning scenarios on ``plant`` (a key of :data:`~pam_experiment.suite.PLANTS`)."""
        return tuning_scenarios(plant, duration=self.duration)

    def cost_keywords(self) -> dict[str, Any]:
        return {"objective": self.objective, "saturation_weight": self.saturation_weight,
                "chattering_weight": self.chattering_weight}

    def problem(self, controller: str, plant: str, network=None, linear=None):
        """The tuning problem of ``controller`` (one of :data:`TUNED_CONTROLLERS`) on ``plant``;
        the PID-DNN needs its ``network`` (a :class:`controllers.pid_dnn.DNN`), the PID+LinFF its
        ``linear`` model (a :class:`controllers.pid_dnn.linear.LinearModel`)."""
        from controllers.tuning import TuningProblem, pid_problem, piddnn_problem

        scenarios = self.scenarios(plant)
        pid_bounds = {"lower": np.array(PID_BOUNDS["lower"]), "upper": np.array(PID_BOUNDS["upper"])}
        if controller == "PSO-PID":
            return pid_problem(scenarios, **PID_BOUNDS, scale="log", **self.cost_keywords())
        if controller == "PID+LinFF":
            if linear is None:
                raise ValueError("the PID+LinFF's tuning problem needs its linear model")
            return TuningProblem("PID+LinFF", _LinearFactory(linear), ("kp", "ki", "kd"), **pid_bounds,
                                 scenarios=scenarios, scale="log", **self.cost_keywords())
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
        return {**asdict(self), "tuning_set": "pam_experiment.suite.TUNING"}


def read_tuned_folder(folder: Path) -> dict[tuple[str, str], dict[str, Any]]:
    """The tuned-parameter documents of ``folder`` by (controller, plant); ``FileNotFoundError`` or
    ``ValueError`` naming the folder or the file and what is wrong (``pam-gym bench --tuned`` checks
    its folder with this before any work)."""
    from pam_gym.jsonfile import check_header

    advice = "run pam-gym bench --retune to make them"
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder} is not a folder of tuned parameter files; {advice}")
    files = {(c, p): folder / tuned_file_name(c, p) for c in TUNED_CONTROLLERS for p in PLANTS}
    missing = [path.name for path in files.values() if not path.is_file()]
    if not (folder / "linear_feedforward.json").is_file():
        missing.append("linear_feedforward.json")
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
        self._linear = None

    def file(self, controller: str, plant: str) -> Path:
        return self.folder / tuned_file_name(controller, plant)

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

    def linear(self):
        """The PID+LinFF's linear model (``linear_feedforward.json``)."""
        from controllers.pid_dnn.linear import LinearModel

        if self._linear is None:
            self._linear = LinearModel.load(self.folder / "linear_feedforward.json")
        return self._linear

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

    def pid_linear(self, plant: str):
        return _LinearFactory(self.linear())(np.array([[self.parameters("PID+LinFF", plant)[k]
                                                         for k in ("kp", "ki", "kd")]]))

    def piddnn(self, plant: str):
        from controllers import PIDDNN

        return PIDDNN(self.network(), **self.parameters("PID-DNN", plant))

    def piddnn_network_off(self, plant: str):
        """The PID-DNN's PID alone: its tuned gains, the network's output times 0."""
        from controllers import PIDDNN

        return PIDDNN(self.network(), **self.parameters("PID-DNN", plant), dnn_gain=0.0)


def _train_maps(folder: Path, data_folder: Path, quick: bool):
    """Record the bench excitations, train the network with the PID-DNN pipeline's defaults and
    fit the linear feedforward to the same training samples; (network, linear model)."""
    from controllers.pid_dnn import pipeline
    from controllers.pid_dnn.data import training_arrays
    from controllers.pid_dnn.linear import LinearModel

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
    linear = LinearModel.fit(training_arrays([str(p) for p in recordings], result.network.interval))
    linear.save(folder / "linear_feedforward.json")
    return result.network, linear


def retune(folder: str | Path, fair: FairTuning = FairTuning(), *, quick: bool = False,
           data_folder: str | Path | None = None, command: str = "pam-gym bench --retune",
           train_network: bool = True) -> "TunedSet":
    """Train the PID-DNN's network and fit the linear feedforward, then PSO-tune every controller
    of :data:`TUNED_CONTROLLERS` on every plant with ``fair``; write the files :class:`TunedSet`
    reads into ``folder``.

    ``quick``: a short recording and 200 epochs (a smoke run; ``fair`` sets the PSO budget).
    ``data_folder``: where the excitation recordings go (default ``folder/../retune_data``).
    ``train_network=False``: keep the shipped network and linear model (copied into ``folder``)
    and tune only."""
    from controllers.pid_dnn import DNN
    from controllers.pid_dnn.linear import LinearModel
    from controllers.tuning import tune

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    data_folder = Path(data_folder) if data_folder is not None else folder.parent / "retune_data"
    start = time.perf_counter()
    if train_network:
        _log.info(f"retune: training the PID-DNN's network and fitting the linear feedforward on bench recordings "
             f"({'quick' if quick else 'full'})")
        network, linear = _train_maps(folder, data_folder, quick)
    else:
        shutil.copyfile(TunedSet.network_file(SHIPPED_DIR), folder / "network.json")
        for name in ("network_history.json", "linear_feedforward.json"):
            if (SHIPPED_DIR / name).is_file():
                shutil.copyfile(SHIPPED_DIR / name, folder / name)
        network, linear = DNN.load(folder / "network.json"), LinearModel.load(folder / "linear_feedforward.json")
    seconds = {"network and linear model": time.perf_counter() - start}
    plant_steps = {}
    for plant in PLANTS:
        for controller in TUNED_CONTROLLERS:
            problem = fair.problem(controller, plant, network, linear)
            _log.info(f"retune: {controller} on the {plant} plant, {fair.swarm_size} particles x {fair.iterations} "
                 f"iterations, seed {fair.seed}")
            result = tune(problem, swarm_size=fair.swarm_size, iterations=fair.iterations, seed=fair.seed,
                          progress=True)
            doc = {"format": _FILE_FORMAT, "version": 1, "controller": controller, "plant": plant,
                   "problem": problem.describe(), "budget": fair.describe(), "tuning": result.__dict__}
            path = folder / tuned_file_name(controller, plant)
            path.write_text(json.dumps(doc, indent=1) + "\n")
            seconds[f"{controller} {plant}"] = result.seconds
            steps = round(fair.duration / problem.scenarios[0].dt)
            plant_steps[f"{controller} {plant}"] = result.nfev * len(problem.scenarios) * steps
            _log.info(f"retune:   {result.parameters}  cost {result.cost:.3f}  ({result.seconds:.0f} s) -> {path}")
    manifest = {"command": command, "made_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
                "fair_tuning": fair.describe(), "quick": quick, "seconds": seconds,
                "plant_steps": plant_steps, "network_trained": train_network,
                "network": "network.json (trained by controllers.pid_dnn.pipeline.train on APRBS seeds 1-3 of "
                           "PAMParams.bench() at 5 kg, 100 ms interval, seed 0)",
                "linear_feedforward": "linear_feedforward.json (least squares on the network's training samples)"}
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


