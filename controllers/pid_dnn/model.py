"""The 5-7-1 dynamic neural network of the paper (eq. 17): weights, scaling, numpy inference, files.

Network
-------
Inputs (eq. 17, units of :data:`controllers.pid_dnn.data.INPUT_NAMES`)::

    x = [u(k-1) mm^2, u(k-2) mm^2, r(k) mm, y(k-1) mm, y(k-2) mm]

scaled, one hidden layer of sigmoids, a linear output, unscaled::

    z = (x - input_offset) / input_scale                  (5,)
    h = sigmoid(W1 z + b1)                                (7,),   W1 (7, 5)
    u(k) = output_offset + output_scale * (W2 h + b2)     [mm^2], W2 (1, 7)

The paper's eq. 18 has a sigmoid output neuron (its delta carries O (1 - O));
a valve opening is signed and bounded by the saturation the controller applies
anyway, so the output here is linear (its delta is just T - O). The scaling is
part of the model and travels with the weights.

File (JSON, :data:`FORMAT`, :data:`VERSION`): the weights as nested lists of
floats (``repr`` precision, exact round trip), the scaling, the network
interval [s], the input names, and the training metadata (data files, seed,
epochs, errors, time). :meth:`DNN.load` checks the format, the version and
every shape, and names what is wrong.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numba
import numpy as np

from controllers.pid_dnn.data import INPUT_NAMES
from pam_gym.atomic import write_atomic
from pam_gym.jsonfile import check_header, read_json

__all__ = ["DNN", "PackedDNN", "forward_packed", "ModelFileError", "FORMAT", "VERSION"]

FORMAT = "pam-gym dynamic neural network"
VERSION = 1


class ModelFileError(ValueError):
    """A network file could not be read; the message names the file and what is wrong."""


def _array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name} has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} holds non-finite values: {arr.ravel()[~np.isfinite(arr.ravel())][:3].tolist()}")
    return arr


class PackedDNN(NamedTuple):
    """A network's weights folded for inference, with the scaling, in the tanh form
    ``u = w2h . tanh(x @ w1h_t + c1h) + c2h`` [mm^2] (sigmoid(a) = (1 + tanh(a / 2)) / 2)."""

    w1h_t: np.ndarray  # (5, H)
    c1h: np.ndarray  # (H,)
    w2h: np.ndarray  # (H,) [mm^2]
    c2h: float  # [mm^2]


@numba.njit(cache=True, nogil=True, fastmath={"contract"})
def forward_packed(packed, x, out):
    """:meth:`DNN.forward_batch` compiled, over the rows of x (N, 5) -> out (N,) [mm^2]: for a
    compiled loop; it rounds differently from numpy's BLAS in the last bits."""
    w1h_t, c1h, w2h = packed.w1h_t, packed.c1h, packed.w2h
    for i in range(x.shape[0]):
        total = 0.0
        for h in range(w1h_t.shape[1]):
            a = 0.0
            for j in range(x.shape[1]):
                a += x[i, j] * w1h_t[j, h]
            total += math.tanh(a + c1h[h]) * w2h[h]
        out[i] = total + packed.c2h


@dataclass(eq=False)
class DNN:
    """A 5-H-1 network with its scaling (H = 7 by default) at a sampling interval [s].

    Args:
        W1 (H, 5), b1 (H,), W2 (1, H), b2 (1,): weights and biases (scaled units).
        input_offset, input_scale (5,): input scaling (units of ``input_names``); scale > 0.
        output_offset, output_scale: output scaling [mm^2]; scale > 0.
        interval: the network's sampling interval Ts [s].
        input_names: the five inputs with units.
        training: metadata of how it was made (JSON).
    """

    W1: np.ndarray
    b1: np.ndarray
    W2: np.ndarray
    b2: np.ndarray
    input_offset: np.ndarray
    input_scale: np.ndarray
    output_offset: float
    output_scale: float
    interval: float
    input_names: tuple[str, ...] = INPUT_NAMES
    training: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        W1 = np.array(self.W1, dtype=np.float64)
        if W1.ndim != 2:
            raise ValueError(f"W1 has shape {W1.shape}, expected (hidden, inputs)")
        hidden, n_in = W1.shape
        self.input_names = tuple(self.input_names)
        if n_in != len(self.input_names):
            raise ValueError(f"W1 has {n_in} input columns but input_names lists {len(self.input_names)}: "
                             f"{list(self.input_names)}")
        self.W1 = _array("W1", W1, (hidden, n_in))
        self.b1 = _array("b1", self.b1, (hidden,))
        self.W2 = _array("W2", self.W2, (1, hidden))
        self.b2 = _array("b2", self.b2, (1,))
        self.input_offset = _array("input_offset", self.input_offset, (n_in,))
        self.input_scale = _array("input_scale", self.input_scale, (n_in,))
        if np.any(self.input_scale <= 0):
            raise ValueError(f"input_scale = {self.input_scale.tolist()} must be > 0 everywhere")
        self.output_offset = float(self.output_offset)
        self.output_scale = float(self.output_scale)
        if not (math.isfinite(self.output_offset) and math.isfinite(self.output_scale) and self.output_scale > 0):
            raise ValueError(f"output_offset = {self.output_offset!r} mm^2 must be finite and output_scale = "
                             f"{self.output_scale!r} mm^2 in (0, inf)")
        self.interval = float(self.interval)
        if not (math.isfinite(self.interval) and self.interval > 0):
            raise ValueError(f"interval = {self.interval!r} s must be positive and finite")
        self._refresh()

    def _refresh(self) -> None:
        # folded for inference: W1 (x - off) / scale = W1s x + c
        w1s = self.W1 / self.input_scale
        c1 = self.b1 - w1s @ self.input_offset
        # the same halved for tanh(a / 2): halving is exact, so the hidden sums keep their bits
        w2 = self.W2[0] * self.output_scale
        # sigmoid(a) = (1 + tanh(a / 2)) / 2: out = (w2 / 2) . tanh(a / 2) + c2 + sum(w2) / 2
        self._packed = PackedDNN(0.5 * np.ascontiguousarray(w1s.T), 0.5 * c1, 0.5 * w2,
                                 float(self.output_offset + self.output_scale * self.b2[0] + 0.5 * float(w2.sum())))

    @property
    def packed(self) -> PackedDNN:
        """The folded weights both :meth:`forward_batch` and :func:`forward_packed` compute with."""
        return self._packed

    # ------------------------------------------------------------------ shape
    @property
    def hidden(self) -> int:
        return self.W1.shape[0]

    @property
    def num_inputs(self) -> int:
        return self.W1.shape[1]

    @property
    def num_parameters(self) -> int:
        return self.W1.size + self.b1.size + self.W2.size + self.b2.size

    # ------------------------------------------------------------------ construct
    @classmethod
    def zeros(cls, interval: float, hidden: int = 7, input_offset=None, input_scale=None) -> "DNN":
        """A network whose output is exactly 0 mm^2 for every input."""
        n = len(INPUT_NAMES)
        return cls(W1=np.zeros((hidden, n)), b1=np.zeros(hidden), W2=np.zeros((1, hidden)), b2=np.zeros(1),
                   input_offset=np.zeros(n) if input_offset is None else input_offset,
                   input_scale=np.ones(n) if input_scale is None else input_scale,
                   output_offset=0.0, output_scale=1.0, interval=interval)

    @classmethod
    def random(cls, interval: float, seed: int, hidden: int = 7, input_offset=None, input_scale=None,
               output_offset: float = 0.0, output_scale: float = 1.0) -> "DNN":
        """Glorot-uniform weights from ``numpy.random.default_rng(seed)``, zero biases."""
        rng = np.random.default_rng(seed)
        n = len(INPUT_NAMES)
        a1, a2 = math.sqrt(6.0 / (n + hidden)), math.sqrt(6.0 / (hidden + 1))
        return cls(W1=rng.uniform(-a1, a1, (hidden, n)), b1=np.zeros(hidden),
                   W2=rng.uniform(-a2, a2, (1, hidden)), b2=np.zeros(1),
                   input_offset=np.zeros(n) if input_offset is None else input_offset,
                   input_scale=np.ones(n) if input_scale is None else input_scale,
                   output_offset=output_offset, output_scale=output_scale, interval=interval)

    # ------------------------------------------------------------------ inference
    def forward(self, x: np.ndarray) -> np.ndarray:
        """u [mm^2] for inputs (5,) -> float or (N, 5) -> (N,), numpy, float64."""
        x = np.asarray(x, dtype=np.float64)
        if x.shape[-1] != self.num_inputs or x.ndim not in (1, 2):
            raise ValueError(f"inputs have shape {x.shape}, expected ({self.num_inputs},) or "
                             f"(N, {self.num_inputs}): {list(self.input_names)}")
        out = self.forward_batch(x)
        return float(out) if x.ndim == 1 else out

    def forward_batch(self, x: np.ndarray) -> np.ndarray:
        """:meth:`forward` without the checks, for the control loop: x float64 (N, 5) -> (N,) [mm^2]."""
        w1h_t, c1h, w2h, c2h = self._packed
        a = x @ w1h_t
        a += c1h
        return np.tanh(a, out=a) @ w2h + c2h

    __call__ = forward

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        return {"format": FORMAT, "version": VERSION, "hidden": self.hidden, "activation": "sigmoid",
                "output": "linear", "interval_s": self.interval, "input_names": list(self.input_names),
                "input_offset": self.input_offset.tolist(), "input_scale": self.input_scale.tolist(),
                "output_offset_mm2": self.output_offset, "output_scale_mm2": self.output_scale,
                "W1": self.W1.tolist(), "b1": self.b1.tolist(), "W2": self.W2.tolist(), "b2": self.b2.tolist(),
                "training": self.training}

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the JSON file (atomically); returns the path."""
        return write_atomic(path, json.dumps(self.to_dict(), indent=1, sort_keys=True) + "\n")

    @classmethod
    def from_dict(cls, data: Any, source: str = "<dict>") -> "DNN":
        check_header(data, source, "network file", FORMAT, VERSION, "network file", error=ModelFileError)
        keys = ("hidden", "activation", "output", "interval_s", "input_names", "input_offset", "input_scale",
                "output_offset_mm2", "output_scale_mm2", "W1", "b1", "W2", "b2")
        missing = [k for k in keys if k not in data]
        if missing:
            raise ModelFileError(f"{source} lacks the key(s) {missing}")
        if data["activation"] != "sigmoid" or data["output"] != "linear":
            raise ModelFileError(f"{source}: activation {data['activation']!r} / output {data['output']!r}; "
                                 "this version knows 'sigmoid' / 'linear' only")
        hidden = data["hidden"]
        names = data["input_names"]
        if type(hidden) is not int or hidden < 1:
            raise ModelFileError(f"{source}: hidden = {hidden!r} must be a positive integer")
        if list(names) != list(INPUT_NAMES):
            raise ModelFileError(f"{source}: input_names {names} differ from this version's {list(INPUT_NAMES)}")
        n = len(INPUT_NAMES)
        expected = {"W1": (hidden, n), "b1": (hidden,), "W2": (1, hidden), "b2": (1,), "input_offset": (n,),
                    "input_scale": (n,)}
        for key, shape in expected.items():
            try:
                got = np.array(data[key], dtype=np.float64).shape
            except (TypeError, ValueError):
                raise ModelFileError(f"{source}: {key} is not an array of numbers") from None
            if got != shape:
                raise ModelFileError(f"{source}: {key} has shape {got}, expected {shape} for a "
                                     f"{n}-{hidden}-1 network")
        try:
            return cls(W1=data["W1"], b1=data["b1"], W2=data["W2"], b2=data["b2"], input_offset=data["input_offset"],
                       input_scale=data["input_scale"], output_offset=data["output_offset_mm2"],
                       output_scale=data["output_scale_mm2"], interval=data["interval_s"], input_names=names,
                       training=data.get("training", {}))
        except ValueError as exc:
            raise ModelFileError(f"{source}: {exc}") from exc

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "DNN":
        """Read a file written by :meth:`save`; ModelFileError naming the file and the fault."""
        return cls.from_dict(read_json(path, "network file", error=ModelFileError), str(path))

    def __repr__(self) -> str:
        return f"DNN(5-{self.hidden}-1, interval={self.interval * 1e3:g} ms)"
