"""The PID-DNN's honest ablation: the same PID with a LINEAR map of the network's five inputs.

:class:`LinearModel` is ``u = w . x + b`` [mm^2] over the network's inputs
``x = [u(k-1), u(k-2), r(k), y(k-1), y(k-2)]`` (:data:`controllers.pid_dnn.data.INPUT_NAMES`, the
same units), fitted by least squares (:meth:`LinearModel.fit`) to the very training arrays the
network is trained on. :class:`PIDLinear` is :class:`~controllers.pid_dnn.PIDDNN` with that
model in place of the network: the same delay lines, the same one-interval reference lookahead,
the same PID and anti-windup; only the map from the five inputs differs. What the PID-DNN gains
over it is what the network's nonlinearity adds.

File (JSON, :data:`FORMAT`, :data:`VERSION`): the weights (named by input), the bias, the
interval [s] and how it was fitted.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numba
import numpy as np

from controllers.pid_dnn.controller import PIDDNN, PIDDNNKernel, finish_step, gather_inputs
from controllers.pid_dnn.data import INPUT_NAMES, TrainingArrays
from controllers.pid_dnn.model import PackedDNN
from pam_gym.jsonfile import check_header, read_json

__all__ = ["LinearModel", "PIDLinear", "linear_step", "FORMAT", "VERSION"]

FORMAT = "pam-gym linear feedforward"
VERSION = 1


@dataclass
class LinearModel:
    """u = weights . x + bias [mm^2] over the five inputs of :data:`INPUT_NAMES`, at ``interval`` [s]."""

    weights: np.ndarray  # (5,) in mm^2 per unit of each input
    bias: float  # [mm^2]
    interval: float  # [s]
    metadata: dict[str, Any] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.weights = np.asarray(self.weights, dtype=np.float64).reshape(-1)
        if self.weights.shape != (len(INPUT_NAMES),) or not np.all(np.isfinite(self.weights)):
            raise ValueError(f"weights = {self.weights.tolist()} must be {len(INPUT_NAMES)} finite numbers, one per "
                             f"input {list(INPUT_NAMES)}")
        self.bias, self.interval = float(self.bias), float(self.interval)
        if not math.isfinite(self.bias):
            raise ValueError(f"bias = {self.bias!r} mm^2 must be finite")
        if not (math.isfinite(self.interval) and self.interval > 0):
            raise ValueError(f"interval = {self.interval!r} s must be positive and finite")

    @classmethod
    def fit(cls, data: TrainingArrays) -> "LinearModel":
        """Least squares on the training samples of ``data`` (its validation blocks left out, as
        the network's training leaves them); the validation error goes into ``metadata``."""
        x, y = data.train()
        design = np.column_stack([x, np.ones(len(x))])
        solution, *_ = np.linalg.lstsq(design, y, rcond=None)
        model = cls(solution[:-1], float(solution[-1]), float(data.info["interval"]))
        xv, yv = data.valid()
        error = model.forward_batch(xv) - yv
        model.metadata = {"fit": "least squares on the network's training samples (numpy.linalg.lstsq)",
                          "train_samples": int(len(x)), "validation_samples": int(len(xv)),
                          "validation_rms_error_mm2": float(np.sqrt(np.mean(error**2))),
                          "validation_max_error_mm2": float(np.max(np.abs(error))),
                          "data": {**data.info, "recordings": [Path(r).name for r in data.info["recordings"]]}}
        return model

    def forward_batch(self, x: np.ndarray) -> np.ndarray:
        """u [mm^2] for inputs x (N, 5)."""
        return np.asarray(x, dtype=np.float64) @ self.weights + self.bias

    def save(self, path: str | Path) -> None:
        doc = {"format": FORMAT, "version": VERSION, "inputs": list(INPUT_NAMES),
               "weights": [float(w) for w in self.weights], "bias": self.bias, "interval_s": self.interval,
               "metadata": self.metadata}
        Path(path).write_text(json.dumps(doc, indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> "LinearModel":
        doc = read_json(path, "linear feedforward file")
        check_header(doc, str(path), "linear feedforward file", FORMAT, VERSION, "linear feedforward")
        if doc.get("inputs") != list(INPUT_NAMES):
            raise ValueError(f"{path}: inputs {doc.get('inputs')} are not the network's {list(INPUT_NAMES)}")
        return cls(doc["weights"], doc["bias"], doc["interval_s"], doc.get("metadata", {}))


@numba.njit(cache=True, nogil=True)
def linear_step(k, weights, bias, obs):
    """One step of every member of a :class:`PIDLinear` (``k`` its :class:`PIDDNNKernel`):
    ``k.out`` the commands [mm^2], not yet saturated."""
    gather_inputs(k, obs)
    x, ff = k.inputs, k.feedforward
    for i in range(x.shape[0]):
        total = bias
        for j in range(x.shape[1]):
            total += weights[j] * x[i, j]
        ff[i] = total
    finish_step(k, ff)


#: A network-shaped placeholder for the kernel's ``network`` field, which :func:`linear_step` never reads.
_NO_NETWORK = PackedDNN(np.zeros((len(INPUT_NAMES), 0)), np.zeros(0), np.zeros(0), 0.0)


class PIDLinear(PIDDNN):
    """PID + a linear feedforward of the PID-DNN's five inputs (module docstring).

    Args:
        model: the :class:`LinearModel`; the other arguments as :class:`PIDDNN` (no online
            learning: ``eta`` stays 0).
    """

    network_type = LinearModel

    def __init__(self, model: LinearModel, kp, ki=0.0, kd=0.0, **kwargs: Any) -> None:
        if np.any(np.asarray(kwargs.get("eta", 0.0)) != 0.0):
            raise ValueError(f"eta = {kwargs['eta']!r}: the linear feedforward does not learn online (eta = 0)")
        super().__init__(model, kp, ki, kd, **kwargs)

    @classmethod
    def pretrained(cls, *args, **kwargs):
        raise TypeError("PIDLinear ships no pretrained variant: fit a LinearModel (pam_experiment's tuned files "
                        "hold the benchmark's)")

    def __repr__(self) -> str:
        return super().__repr__().replace("PIDDNN(", "PIDLinear(", 1)

    def _packed_network(self) -> PackedDNN:
        return _NO_NETWORK

    def linear_kernel(self, num_members: int) -> tuple[PIDDNNKernel, np.ndarray, float]:
        """(the kernel of a fresh batch, the weights, the bias) for a compiled loop that runs
        :func:`linear_step`."""
        return self.kernel_state(num_members), np.ascontiguousarray(self.network.weights), self.network.bias

    def _act(self, obs: np.ndarray) -> np.ndarray:
        k = self.kernel()
        linear_step(k, self.network.weights, self.network.bias, obs)
        return k.out
