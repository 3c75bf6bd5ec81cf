"""Training data for the dynamic neural network: open-loop excitation recordings -> arrays.

Recording
---------
:func:`record_excitation` drives a PAM environment open loop with a valve
excitation (``pam_gym.signals.excitations``: the paper's eq. 21 as printed, or
the two-sided ``APRBS``) through :func:`pam_gym.evaluation.evaluate`, with a
policy (:class:`ExcitationPolicy`) that plays ``excitation.command(k dt)`` at
control step k. The result is a :class:`pam_gym.recording.Recording` like any
other episode (measured position and pressure, commanded and applied opening
[mm^2], the environment's description and the excitation in its metadata), so
a bench recording of the same excitation trains the network the same way.

From recording to arrays (:func:`training_arrays`)
--------------------------------------------------
The network runs at an interval ``Ts = m dt`` (m a whole number of recording
samples). Sample j of the network is the interval [t_{jm}, t_{(j+1)m}):

* ``u(j)`` [mm^2]: the mean of ``action_applied`` over the interval, the
  opening the plant integrated during it (the command is held over each dt);
* ``y(j)`` [m]: the measured position at the END of interval j, t_{(j+1)m},
  after zero-phase low-pass filtering.

So ``y(j-1)`` is the newest measurement when ``u(j)`` is decided and ``y(j)``
the position ``u(j)`` led to. Eq. 17 of the paper,
``u(j) = f(u(j-1), u(j-2), r(j), y(j-1), y(j-2))``, is then causal, and in
series-parallel (inverse-model) training ``r(j)`` is the measured ``y(j)``.

Filtering: the measured position is filtered with a 4th-order Butterworth
low-pass applied forward and backward (``scipy.signal.sosfiltfilt``), which
has zero phase: it removes sensor noise without delaying the signal, so the
timing between u and y that the inverse model learns is untouched. Default
cut-off: ``min(25 Hz, 0.5 / (2 Ts))``, half the network's Nyquist frequency
(25 Hz at 1-10 ms, 12.5 Hz at 20 ms, 2.5 Hz at the default 100 ms): an
anti-aliasing filter before the decimation. At the long intervals it lies
below the plant's mechanical modes (3.4-9 Hz), which a network sampled that
slowly cannot represent anyway. The command is not filtered: its interval mean
is exact. In closed loop the controller feeds the measured position unfiltered
(a causal filter would add the delay this one avoids; the bench's 0.01 mm of
noise is far below the network's errors).

Samples where the load sits on an end stop (within ``stop_margin`` of 0 or of
the stroke at any of y(j-2), y(j-1), y(j)) are dropped: there the position
does not depend on the opening and no inverse exists.

Split by time blocks (:func:`split_blocks`): the time axis is cut into blocks
of ``block_seconds``; every ``validation_every``-th block (offset by
``validation_offset``) is validation, the rest training. A network sample
belongs to the block of all the recording samples it touches (its delay
window and the filter's guard of ``guard_seconds``): samples whose window
crosses a block edge are dropped from both sets, so no validation sample
reads a recording sample of a training block, and vice versa.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy import signal

from controllers.base import Policy
from pam_gym.physics.params import PAPER_MAX_VALVE_AREA
from pam_gym.recording import Recording
from pam_gym.signals.excitations import Excitation

__all__ = ["ExcitationPolicy", "record_excitation", "interval_steps", "lowpass_zero_phase", "default_cutoff",
           "TrainingArrays", "training_arrays", "split_blocks", "INPUT_NAMES", "BLOCK_SECONDS", "VALIDATION_EVERY",
           "VALIDATION_OFFSET", "TrainingDataError", "sample_span", "longest_interval", "shortest_recording"]

#: The network's inputs in order (eq. 17), with units.
INPUT_NAMES = ("u(k-1) [mm^2]", "u(k-2) [mm^2]", "r(k) [mm]", "y(k-1) [mm]", "y(k-2) [mm]")

#: The default split of :func:`training_arrays`: blocks of BLOCK_SECONDS [s], every VALIDATION_EVERY-th
#: (from block VALIDATION_OFFSET on) for validation.
BLOCK_SECONDS = 10.0
VALIDATION_EVERY = 5
VALIDATION_OFFSET = 2


class TrainingDataError(ValueError):
    """Recordings that give no training or no validation samples (too short for the split)."""


class ExcitationPolicy(Policy):
    """Plays an open-loop excitation: ``command(k dt)`` [mm^2] at control step k of each member.

    The step counter is per member and restarts at ``episode_start`` / :meth:`reset`.
    """

    def __init__(self, excitation: Excitation, dt: float | None = None,
                 valve_limit: float = PAPER_MAX_VALVE_AREA * 1e6) -> None:
        super().__init__(dt=dt, valve_limit=valve_limit)
        if not hasattr(excitation, "command"):
            raise TypeError(f"excitation {excitation!r} has no command(t) method")
        self.excitation = excitation

    def _allocate(self, n: int) -> None:
        self.steps = np.zeros(n, dtype=np.int64)

    def _reset_members(self, mask: np.ndarray) -> None:
        self.steps[mask] = 0

    def _act(self, obs: np.ndarray) -> np.ndarray:
        u = np.asarray(self.excitation.command(self.steps * self.dt), dtype=np.float64)
        self.steps += 1
        return np.broadcast_to(u, (obs.shape[0],)).copy()

    def __repr__(self) -> str:
        return f"ExcitationPolicy({describe_excitation(self.excitation)})"


def describe_excitation(excitation: Excitation) -> dict[str, Any]:
    """JSON description of an excitation (class and its defining numbers)."""
    out: dict[str, Any] = {"class": type(excitation).__name__}
    for key, value in vars(excitation).items():
        if isinstance(value, np.ndarray):
            if value.size <= 16:
                out[key] = value.tolist()
            else:
                out[key] = f"<{value.size} values>"
        elif isinstance(value, (int, float, str, bool)) or value is None:
            out[key] = value
    return out


def record_excitation(excitation: Excitation, env: Any, *, seed: int | None = 0,
                      metadata: dict[str, Any] | None = None, path: str | Path | None = None) -> Recording:
    """Drive ``env`` (any PAM environment, scalar or vector) open loop for one episode.

    Returns the harness's recording with ``metadata["excitation"]`` (and ``metadata["data"]``
    from ``metadata``); written to ``path`` when given.
    """
    from pam_gym.evaluation import evaluate

    policy = ExcitationPolicy(excitation)
    result = evaluate(policy, env, seed=seed, metrics=(), policy_name=repr(policy))
    rec = result.recording
    rec.metadata["excitation"] = describe_excitation(excitation)
    if metadata:
        rec.metadata["data"] = metadata
    rec.metadata = dict(rec.metadata)  # keep JSON form
    rec = Recording(t=rec.t, reference=rec.reference, position_measured=rec.position_measured,
                    velocity_measured=rec.velocity_measured, pressure_measured=rec.pressure_measured,
                    action=rec.action, action_applied=rec.action_applied, position=rec.position,
                    velocity=rec.velocity, pressure=rec.pressure, metadata=rec.metadata)
    if path is not None:
        rec.save(path)
    return rec


# ---------------------------------------------------------------------- filtering and decimation

def interval_steps(interval: float, dt: float) -> int:
    """m = interval / dt as an integer; ValueError unless dt divides the interval (to 1e-9 relative)."""
    if not (math.isfinite(interval) and interval > 0):
        raise ValueError(f"network interval = {interval!r} s must be positive and finite")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt = {dt!r} s must be positive and finite")
    m = round(interval / dt)
    if m < 1 or abs(m * dt - interval) > 1e-9 * interval:
        raise ValueError(f"the network interval {interval * 1e3:g} ms is not a whole multiple of the sample "
                         f"period dt = {dt * 1e3:g} ms; allowed: intervals k * {dt * 1e3:g} ms, k = 1, 2, ...")
    return int(m)


def default_cutoff(interval: float) -> float:
    """min(25 Hz, half the network's Nyquist frequency 1 / (2 Ts)) [Hz]."""
    return min(25.0, 0.5 / (2.0 * interval))


def sample_span(interval: float, dt: float) -> float:
    """[s] The recording time one network sample touches in :func:`training_arrays` with the default
    cut-off: its three intervals and the filter's guard on each side; it must lie in one block."""
    return 3.0 * interval + 2.0 * math.ceil(4.0 / default_cutoff(interval) / dt) * dt


def longest_interval(dt: float, block_seconds: float = BLOCK_SECONDS) -> float:
    """[s] The longest network interval k dt whose samples fit in a block of ``block_seconds``
    (:func:`sample_span`); longer ones give no samples at all."""
    k = 1
    while sample_span((k + 1) * dt, dt) < block_seconds:
        k += 1
    return k * dt


def shortest_recording(block_seconds: float = BLOCK_SECONDS, validation_offset: int = VALIDATION_OFFSET) -> float:
    """[s] The shortest recording the default split draws validation samples from: it must hold the
    first validation block whole."""
    return (validation_offset + 1) * block_seconds


def lowpass_zero_phase(x: np.ndarray, dt: float, cutoff: float, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass along the last axis (``sosfiltfilt``), cut-off [Hz].

    The forward-backward pass squares the magnitude (-6 dB at ``cutoff``) and cancels the phase."""
    nyquist = 0.5 / dt
    if not (0.0 < cutoff < nyquist):
        raise ValueError(f"cutoff = {cutoff!r} Hz is outside the allowed range (0, {nyquist:g}) Hz "
                         f"(the Nyquist frequency of dt = {dt:g} s)")
    sos = signal.butter(order, cutoff, btype="low", fs=1.0 / dt, output="sos")
    return signal.sosfiltfilt(sos, np.asarray(x, dtype=np.float64), axis=-1)


@dataclass
class TrainingArrays:
    """Network samples: ``inputs`` (S, 5) in :data:`INPUT_NAMES` units, ``targets`` (S,) [mm^2].

    ``time`` (S,) [s]: start of each sample's interval; ``source`` (S,): index of the
    recording (member) it came from; ``block`` (S,): its time block, -1 if it crosses an edge;
    ``validation`` (S,) bool. ``info``: how they were made (JSON).
    """

    inputs: np.ndarray
    targets: np.ndarray
    time: np.ndarray
    source: np.ndarray
    block: np.ndarray
    validation: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    def train(self) -> tuple[np.ndarray, np.ndarray]:
        keep = (~self.validation) & (self.block >= 0)
        return self.inputs[keep], self.targets[keep]

    def valid(self) -> tuple[np.ndarray, np.ndarray]:
        keep = self.validation & (self.block >= 0)
        return self.inputs[keep], self.targets[keep]


def _members(recordings: Sequence[Recording | str | Path]) -> list[tuple[Recording, str]]:
    out = []
    for item in recordings:
        rec = Recording.load(item) if isinstance(item, (str, Path)) else item
        name = str(item) if isinstance(item, (str, Path)) else rec.metadata.get("data", {}).get("name", "memory")
        for i in range(rec.num_members):
            out.append((rec.member(i) if rec.num_members > 1 else rec, f"{name}[{i}]" if rec.num_members > 1 else name))
    return out


def split_blocks(time: np.ndarray, block_seconds: float, validation_every: int,
                 validation_offset: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(block index, validation flag) of each time [s]: block = floor(t / block_seconds)."""
    if not (math.isfinite(block_seconds) and block_seconds > 0):
        raise ValueError(f"block_seconds = {block_seconds!r} s must be positive and finite")
    if validation_every < 2:
        raise ValueError(f"validation_every = {validation_every!r} must be >= 2 (one block in that many validates)")
    block = np.floor(np.asarray(time) / block_seconds).astype(np.int64)
    return block, (block % validation_every) == (validation_offset % validation_every)


def training_arrays(recordings: Sequence[Recording | str | Path], interval: float, *,
                    cutoff: float | None = None, block_seconds: float = BLOCK_SECONDS,
                    validation_every: int = VALIDATION_EVERY, validation_offset: int = VALIDATION_OFFSET,
                    guard_seconds: float | None = None,
                    stop_margin: float = 0.5e-3, skip_seconds: float = 0.5) -> TrainingArrays:
    """The series-parallel training set of eq. 17 from excitation recordings (module docstring).

    Args:
        recordings: recordings or their files (any number of members each).
        interval: the network's sampling interval Ts [s], a whole multiple of the recordings' dt.
        cutoff: low-pass cut-off [Hz] for the position (default :func:`default_cutoff`).
        block_seconds, validation_every, validation_offset: the time-block split.
        guard_seconds: recording time each side of a sample's window that must lie in its
            block too (default: 4 / cutoff, where the zero-phase filter's response has died out).
        stop_margin: samples with a position within this of an end stop [m] are dropped.
        skip_seconds: the start of each recording [s] is dropped (filter edge, start on the stop).
    """
    members = _members(recordings)
    if not members:
        raise ValueError("training_arrays needs at least one recording")
    dt = members[0][0].dt
    for rec, name in members:
        if abs(rec.dt - dt) > 1e-9 * dt:
            raise ValueError(f"recording {name} has dt = {rec.dt:g} s, the first has {dt:g} s; use one sample period")
    m = interval_steps(interval, dt)
    cutoff = default_cutoff(interval) if cutoff is None else float(cutoff)
    guard = 4.0 / cutoff if guard_seconds is None else float(guard_seconds)
    g = int(math.ceil(guard / dt))

    inputs, targets, times, sources, blocks = [], [], [], [], []
    for index, (rec, _name) in enumerate(members):
        stroke = float(rec.metadata.get("stroke_m", 0.1)) if np.ndim(rec.metadata.get("stroke_m", 0.1)) == 0 \
            else float(rec.metadata["stroke_m"][0])
        y_f = lowpass_zero_phase(rec.position_measured, dt, cutoff)
        applied = rec.action_applied
        n_int = (len(rec.t) - 1) // m  # whole intervals
        u = applied[: n_int * m].reshape(n_int, m).mean(axis=1)  # mm^2
        y = y_f[m: (n_int + 1) * m: m]  # end of interval j, m
        j = np.arange(2, n_int)
        x = np.stack([u[j - 1], u[j - 2], y[j] * 1e3, y[j - 1] * 1e3, y[j - 2] * 1e3], axis=1)
        t0 = rec.t[j * m]
        # recording samples touched: [start of interval j-2 (its u) ... end of interval j] plus the guard
        first = rec.t[np.maximum((j - 2) * m - g, 0)]
        last = rec.t[np.minimum((j + 1) * m + g, len(rec.t) - 1)]
        b_first, _ = split_blocks(first, block_seconds, validation_every, validation_offset)
        b_last, _ = split_blocks(last, block_seconds, validation_every, validation_offset)
        block = np.where(b_first == b_last, b_first, -1)
        ys = np.stack([y[j], y[j - 1], y[j - 2]], axis=1)
        on_stop = np.any((ys < stop_margin) | (ys > stroke - stop_margin), axis=1)
        keep = (~on_stop) & (t0 >= skip_seconds) & ((j + 1) * m + g <= len(rec.t) - 1)
        inputs.append(x[keep])
        targets.append(u[j][keep])
        times.append(t0[keep])
        sources.append(np.full(int(keep.sum()), index))
        blocks.append(block[keep])
    block = np.concatenate(blocks)
    validation = (block % validation_every) == (validation_offset % validation_every)
    info = {"recordings": [name for _, name in members], "dt": dt, "interval": interval, "interval_steps": m,
            "cutoff_hz": cutoff, "filter": "Butterworth order 4, sosfiltfilt (zero phase)",
            "block_seconds": block_seconds, "validation_every": validation_every,
            "validation_offset": validation_offset, "guard_seconds": guard, "stop_margin_m": stop_margin,
            "skip_seconds": skip_seconds}
    arrays = TrainingArrays(np.concatenate(inputs), np.concatenate(targets), np.concatenate(times),
                            np.concatenate(sources), block, validation & (block >= 0), info)
    info["train_samples"] = int(((~arrays.validation) & (block >= 0)).sum())
    info["validation_samples"] = int(arrays.validation.sum())
    if info["train_samples"] == 0 or info["validation_samples"] == 0:
        raise TrainingDataError(f"the split left {info['train_samples']} training and {info['validation_samples']} "
                         f"validation samples; record longer than {validation_every} blocks of {block_seconds:g} s")
    return arrays
