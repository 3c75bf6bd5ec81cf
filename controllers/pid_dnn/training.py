"""Offline training of the dynamic neural network as an inverse model of the plant (torch, one thread).

Series-parallel form: the network's r(k) input is the measured y(k) (the
position the applied u(k) actually produced), its other inputs the measured
past, and its target the applied u(k) (:mod:`controllers.pid_dnn.data`). The
trained network is exported to :class:`controllers.pid_dnn.model.DNN` (numpy)
for inference; torch is used for training only.

Optimiser: full-batch Adam on the mean squared error in scaled units
(targets standardised), float64, ``torch.set_num_threads(1)``, initial
weights from :meth:`DNN.random` with the seed, so one seed gives the same bits.
One epoch is one pass over the whole training set (one step). The paper's
figures are reported after the last epoch: the maximum absolute error and the
error variance, on the training and on the validation set, in mm^2 (mm^4) and
in scaled units (error / output scale). The weights and biases are recorded
every ``record_every`` epochs (the paper's Fig. 8, :func:`plot_weights`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.pid_dnn.data import TrainingArrays
from controllers.pid_dnn.model import DNN
from pam_gym.extras import require
from pam_gym.plotting import figure
from pam_gym.progress import ProgressBar

__all__ = ["TrainingResult", "train_dnn", "errors", "torch_forward", "plot_weights"]


@dataclass
class TrainingResult:
    """The trained network, its figures, and the weights over training."""

    network: DNN
    report: dict[str, Any]
    history_epochs: np.ndarray  # (R,)
    history_parameters: np.ndarray  # (R, P): W1, b1, W2, b2 flattened
    history_train_mse: np.ndarray  # (R,) scaled units
    history_valid_mse: np.ndarray  # (R,) scaled units


def errors(network: DNN, inputs: np.ndarray, targets: np.ndarray) -> dict[str, float]:
    """Max |error| [mm^2], error variance [mm^4], RMS [mm^2] and the scaled figures of ``network``."""
    e = network.forward(inputs) - targets
    s = network.output_scale
    return {"max_error_mm2": float(np.max(np.abs(e))), "error_variance_mm4": float(np.var(e)),
            "rms_error_mm2": float(np.sqrt(np.mean(e * e))), "max_error_scaled": float(np.max(np.abs(e)) / s),
            "error_variance_scaled": float(np.var(e) / s ** 2), "samples": int(len(e))}


def _torch():
    torch = require("torch", "training the PID-DNN's network")
    torch.set_num_threads(1)
    return torch


def torch_forward(network: DNN, inputs: np.ndarray) -> np.ndarray:
    """The same network evaluated by torch (float64), for the numpy-torch agreement test."""
    torch = _torch()
    with torch.no_grad():
        x = torch.as_tensor(np.asarray(inputs, dtype=np.float64))
        z = (x - torch.as_tensor(network.input_offset)) / torch.as_tensor(network.input_scale)
        h = torch.sigmoid(z @ torch.as_tensor(network.W1).T + torch.as_tensor(network.b1))
        y = h @ torch.as_tensor(network.W2).T + torch.as_tensor(network.b2)
        return (network.output_offset + network.output_scale * y[:, 0]).numpy()


def train_dnn(data: TrainingArrays, *, epochs: int = 10_000, hidden: int = 7, learning_rate: float = 0.01,
              seed: int = 0, record_every: int = 10, progress: bool = True,
              metadata: dict[str, Any] | None = None) -> TrainingResult:
    """Train the 5-``hidden``-1 inverse model on ``data``'s training blocks (module docstring).

    ``progress``: draw a progress bar of the epochs, with the last recorded losses
    (:class:`pam_gym.progress.ProgressBar`).
    ``metadata`` is merged into the network's training metadata (data files, preset ...).
    """
    for name, value, low in (("epochs", epochs, 1), ("hidden", hidden, 1), ("record_every", record_every, 1)):
        if not (isinstance(value, (int, np.integer)) and value >= low):
            raise ValueError(f"{name} = {value!r} must be an integer >= {low}")
    if not (math.isfinite(learning_rate) and learning_rate > 0):
        raise ValueError(f"learning_rate = {learning_rate!r} must be positive and finite")
    torch = _torch()
    bar = ProgressBar("training", unit="epoch") if progress else None
    x_tr, y_tr = data.train()
    x_va, y_va = data.valid()
    in_off, in_scale = x_tr.mean(axis=0), x_tr.std(axis=0)
    in_scale = np.where(in_scale > 0, in_scale, 1.0)
    out_off, out_scale = float(y_tr.mean()), float(y_tr.std()) or 1.0
    init = DNN.random(data.info["interval"], seed, hidden=hidden)
    torch.manual_seed(seed)

    def tensor(a):
        return torch.as_tensor(np.ascontiguousarray(a, dtype=np.float64))

    z_tr, t_tr = tensor((x_tr - in_off) / in_scale), tensor((y_tr - out_off) / out_scale)
    z_va, t_va = tensor((x_va - in_off) / in_scale), tensor((y_va - out_off) / out_scale)
    W1 = tensor(init.W1).clone().requires_grad_(True)
    b1 = tensor(init.b1).clone().requires_grad_(True)
    W2 = tensor(init.W2).clone().requires_grad_(True)
    b2 = tensor(init.b2).clone().requires_grad_(True)
    params = [W1, b1, W2, b2]
    opt = torch.optim.Adam(params, lr=learning_rate)

    def model(z):
        return (torch.sigmoid(z @ W1.T + b1) @ W2.T + b2)[:, 0]

    rec_epochs, rec_params, rec_tr, rec_va = [], [], [], []

    def snapshot(epoch: int, train_mse: float) -> None:
        with torch.no_grad():
            va = float(torch.mean((model(z_va) - t_va) ** 2))
        rec_epochs.append(epoch)
        rec_params.append(np.concatenate([p.detach().numpy().ravel() for p in params]))
        rec_tr.append(train_mse)
        rec_va.append(va)
        return va

    start = time.perf_counter()
    with torch.no_grad():
        snapshot(0, float(torch.mean((model(z_tr) - t_tr) ** 2)))
    for epoch in range(1, epochs + 1):
        opt.zero_grad(set_to_none=True)
        loss = torch.mean((model(z_tr) - t_tr) ** 2)
        loss.backward()
        opt.step()
        if epoch % record_every == 0 or epoch == epochs:
            va = snapshot(epoch, float(loss.detach()))
            if bar is not None:
                bar(epoch, epochs, f"mse {float(loss.detach()):.3e}, validation {va:.3e} (scaled)")
    seconds = time.perf_counter() - start
    net = DNN(W1=W1.detach().numpy().copy(), b1=b1.detach().numpy().copy(), W2=W2.detach().numpy().copy(),
              b2=b2.detach().numpy().copy(), input_offset=in_off, input_scale=in_scale, output_offset=out_off,
              output_scale=out_scale, interval=data.info["interval"])
    report = {"epochs": epochs, "seed": seed, "learning_rate": learning_rate, "optimizer": "Adam, full batch",
              "seconds": seconds, "train": errors(net, x_tr, y_tr), "validation": errors(net, x_va, y_va),
              "initial_validation": errors(init_scaled(init, in_off, in_scale, out_off, out_scale), x_va, y_va),
              "data": data.info}
    net.training = {**report, **(metadata or {})}
    return TrainingResult(net, report, np.array(rec_epochs), np.array(rec_params), np.array(rec_tr),
                          np.array(rec_va))


def init_scaled(init: DNN, in_off, in_scale, out_off, out_scale) -> DNN:
    return DNN(W1=init.W1, b1=init.b1, W2=init.W2, b2=init.b2, input_offset=in_off, input_scale=in_scale,
               output_offset=out_off, output_scale=out_scale, interval=init.interval)


def plot_weights(result: TrainingResult, path=None):
    """The weights and biases over the epochs (the paper's Fig. 8); saved to ``path`` if given."""
    h = result.network.hidden
    n = result.network.num_inputs
    fig = figure(10, 6, "the PID-DNN's weight plot (Fig. 8)")
    axes = fig.subplots(2, 2, sharex=True)
    p = result.history_parameters
    e = result.history_epochs
    parts = [("W1 (hidden x input)", slice(0, h * n)), ("b1", slice(h * n, h * n + h)),
             ("W2", slice(h * n + h, h * n + 2 * h)), ("b2", slice(h * n + 2 * h, h * n + 2 * h + 1))]
    for ax, (title, sl) in zip(axes.ravel(), parts):
        ax.plot(e, p[:, sl], lw=0.8)
        ax.set_title(title)
        ax.set_xlabel("epoch")
    fig.suptitle("Convergence of weights and biases (cf. the paper's Fig. 8)")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig
