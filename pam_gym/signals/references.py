"""Reference signals (position, SI) and excitation signals (valve opening, mm^2).

A :class:`Reference` gives ``r(t)`` [m] and its first two derivatives
[m/s, m/s^2] through ``evaluate(t)``, for a float ``t`` or an array of times.
References never go below 0 (the free muscle) or above the stroke; the
environment checks :meth:`Reference.bounds` against the plant's stroke at
reset. Derivatives of piecewise-linear signals are one-sided (the impulses at
corners are left out).

References know nothing of a plant: :mod:`pam_gym.signals.named` scales the
built-in ones to a plant's stroke and speed limits.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence

import numba
import numpy as np

__all__ = ["Reference", "Constant", "Step", "MultiSine", "Sine", "Trapezoid", "RandomReference"]

TWO_PI = 2.0 * math.pi


class Reference(ABC):
    """A position reference r(t) [m] with derivatives."""

    @abstractmethod
    def evaluate(self, t: float | np.ndarray) -> tuple:
        """(r [m], dr/dt [m/s], d2r/dt2 [m/s^2]) at time(s) ``t`` [s]."""

    @abstractmethod
    def bounds(self) -> tuple[float, float]:
        """(min, max) of r over all t >= 0 [m]."""

    def __call__(self, t: float | np.ndarray):
        return self.evaluate(t)[0]

    def evaluate_into(self, t: np.ndarray, out: np.ndarray) -> None:
        """Write (r, dr, ddr) at times ``t`` (M,) into ``out`` (M, 3); the environments' path."""
        r, dr, ddr = self.evaluate(t)
        out[:, 0] = r
        out[:, 1] = dr
        out[:, 2] = ddr


@numba.njit(cache=True, nogil=True)
def _multisine_into(offset, amplitudes, omegas, phases, t, out):
    # Compiled so that one reference evaluated alone (scalar env) or stacked
    # with others (vector env) gives the same bits.
    for m in range(t.shape[0]):
        r, dr, ddr = offset[m], 0.0, 0.0
        for k in range(amplitudes.shape[1]):
            a, w = amplitudes[m, k], omegas[m, k]
            arg = w * t[m] + phases[m, k]
            s, c = math.sin(arg), math.cos(arg)
            r += a * s
            dr += a * w * c
            ddr -= a * w * w * s
        out[m, 0] = r
        out[m, 1] = dr
        out[m, 2] = ddr


def _check_nonnegative_range(cls: str, low: float, high: float) -> None:
    for name, value in (("minimum", low), ("maximum", high)):
        if not math.isfinite(value):
            raise ValueError(f"{cls}: {name} {value!r} m is not finite")
    if low < 0.0:
        raise ValueError(f"{cls}: the reference reaches {low * 1e3:g} mm; references must stay "
                         f"in [0, stroke] (x = 0 is the free muscle)")


class Constant(Reference):
    """r(t) = value [m]."""

    def __init__(self, value: float) -> None:
        self.value = float(value)
        _check_nonnegative_range("Constant", self.value, self.value)

    def evaluate(self, t):
        if isinstance(t, float):
            return self.value, 0.0, 0.0
        t = np.asarray(t, dtype=float)
        return np.full_like(t, self.value), np.zeros_like(t), np.zeros_like(t)

    def bounds(self):
        return self.value, self.value

    def __repr__(self) -> str:
        return f"Constant(value={self.value!r})"


class Step(Reference):
    """r = initial before ``time`` [s], ``final`` from it on [m]."""

    def __init__(self, final: float, time: float = 0.5, initial: float = 0.0) -> None:
        self.initial, self.final, self.time = float(initial), float(final), float(time)
        for name, value in (("initial", self.initial), ("final", self.final)):
            if not math.isfinite(value):
                raise ValueError(f"Step: {name} = {value!r} m is not finite")
        if not (self.time >= 0.0 and math.isfinite(self.time)):
            raise ValueError(f"Step: time = {time!r} s must be >= 0 and finite")
        _check_nonnegative_range("Step", min(self.initial, self.final), max(self.initial, self.final))

    def evaluate(self, t):
        if isinstance(t, float):
            return (self.final if t >= self.time else self.initial), 0.0, 0.0
        t = np.asarray(t, dtype=float)
        return np.where(t >= self.time, self.final, self.initial), np.zeros_like(t), np.zeros_like(t)

    def bounds(self):
        return min(self.initial, self.final), max(self.initial, self.final)

    def __repr__(self) -> str:
        return f"Step(final={self.final!r}, time={self.time!r}, initial={self.initial!r})"


class MultiSine(Reference):
    """r(t) = offset + sum_k a_k sin(2 pi f_k t + phi_k) [m].

    Parameters may carry a leading batch axis (shape (M, K) with an (M,) offset)
    so one object evaluates M references at M times at once; the vector
    environment stacks references this way.
    """

    def __init__(self, offset: float | np.ndarray, amplitudes: Sequence[float] | np.ndarray = (),
                 frequencies: Sequence[float] | np.ndarray = (),
                 phases: Sequence[float] | np.ndarray | None = None) -> None:
        self.offset = np.asarray(offset, dtype=float)
        self.amplitudes = np.atleast_1d(np.asarray(amplitudes, dtype=float))
        self.frequencies = np.atleast_1d(np.asarray(frequencies, dtype=float))
        self.phases = (np.zeros_like(self.amplitudes) if phases is None
                       else np.atleast_1d(np.asarray(phases, dtype=float)))
        if not (self.amplitudes.shape == self.frequencies.shape == self.phases.shape):
            raise ValueError(f"MultiSine: amplitudes {self.amplitudes.shape}, frequencies "
                             f"{self.frequencies.shape} and phases {self.phases.shape} must have one shape")
        for name, values in (("offset", self.offset), ("amplitudes", self.amplitudes), ("phases", self.phases)):
            if not np.all(np.isfinite(values)):
                raise ValueError(f"MultiSine: {name} {np.asarray(values).tolist()} must be finite")
        if np.any(self.frequencies < 0.0) or not np.all(np.isfinite(self.frequencies)):
            raise ValueError(f"MultiSine: frequencies {self.frequencies.tolist()} Hz must be >= 0 and finite")
        self._omega = TWO_PI * self.frequencies
        self._scalar = self.offset.ndim == 0
        # (M, K) views for the compiled evaluation
        self._rows = tuple(np.ascontiguousarray(np.atleast_2d(v)) for v in (self.amplitudes, self._omega, self.phases))
        self._offsets = np.ascontiguousarray(np.atleast_1d(self.offset))
        if self._scalar:
            self._terms = list(zip(self.amplitudes.tolist(), self._omega.tolist(), self.phases.tolist()))
            low, high = self.bounds()
            _check_nonnegative_range(type(self).__name__, low, high)

    def evaluate(self, t):
        if self._scalar and isinstance(t, float):  # the scalar env's hot path: plain floats
            r, dr, ddr = float(self.offset), 0.0, 0.0
            for a, w, phi in self._terms:
                arg = w * t + phi
                s, c = math.sin(arg), math.cos(arg)
                r += a * s
                dr += a * w * c
                ddr -= a * w * w * s
            return r, dr, ddr
        t = np.asarray(t, dtype=float)[..., None]
        arg = self._omega * t + self.phases
        s, c = np.sin(arg), np.cos(arg)
        aw = self.amplitudes * self._omega
        return (self.offset + np.sum(self.amplitudes * s, axis=-1),
                np.sum(aw * c, axis=-1), -np.sum(aw * self._omega * s, axis=-1))

    def evaluate_into(self, t, out):
        amplitudes, omegas, phases = self._rows
        if t.ndim != 1 or out.shape != (t.shape[0], 3) or amplitudes.shape[0] not in (1, t.shape[0]):
            raise ValueError(f"evaluate_into: t of shape {t.shape} and out of shape {out.shape} do not fit "
                             f"{amplitudes.shape[0]} reference(s): need t (M,) and out (M, 3)")
        if amplitudes.shape[0] == 1 and t.shape[0] > 1:  # one reference at many times
            m = t.shape[0]
            amplitudes, omegas, phases = (np.broadcast_to(v, (m, v.shape[1])) for v in self._rows)
            _multisine_into(np.broadcast_to(self._offsets, (m,)), amplitudes, omegas, phases, t, out)
        else:
            _multisine_into(self._offsets, amplitudes, omegas, phases, t, out)

    def bounds(self):
        """Conservative bounds offset -/+ sum |a_k| (exact for one component)."""
        spread = float(np.sum(np.abs(self.amplitudes)))
        return float(np.min(self.offset)) - spread, float(np.max(self.offset)) + spread

    @staticmethod
    def stack(references: Sequence["MultiSine"]) -> "MultiSine":
        """One batched MultiSine evaluating ``references[m]`` at ``t[m]``."""
        k = max(r.amplitudes.size for r in references)

        def padded(attr: str) -> np.ndarray:
            out = np.zeros((len(references), k))
            for m, r in enumerate(references):
                values = getattr(r, attr)
                out[m, :values.size] = values
            return out

        return MultiSine(np.array([float(r.offset) for r in references]),
                         padded("amplitudes"), padded("frequencies"), padded("phases"))

    def __repr__(self) -> str:
        return (f"MultiSine(offset={self.offset.tolist()!r}, amplitudes={self.amplitudes.tolist()!r}, "
                f"frequencies={self.frequencies.tolist()!r}, phases={self.phases.tolist()!r})")


class Sine(MultiSine):
    """r(t) = offset - amplitude cos(2 pi f t + phase) [m]: starts at its lowest point.

    Args:
        amplitude: [m]. frequency: [Hz]. offset: [m] (default: the amplitude,
        so the sine starts at 0). phase: [rad].
    """

    def __init__(self, amplitude: float, frequency: float, offset: float | None = None, phase: float = 0.0) -> None:
        self.amplitude, self.frequency, self.phase = float(amplitude), float(frequency), float(phase)
        if self.amplitude < 0.0:
            raise ValueError(f"Sine: amplitude = {amplitude!r} m must be >= 0")
        offset = self.amplitude if offset is None else float(offset)
        super().__init__(offset, [self.amplitude], [self.frequency], [self.phase - 0.5 * math.pi])

    def __repr__(self) -> str:
        return (f"Sine(amplitude={self.amplitude!r}, frequency={self.frequency!r}, "
                f"offset={float(self.offset)!r}, phase={self.phase!r})")


class Trapezoid(Reference):
    """Periodic trapezoid [m]: dwell low, ramp up, dwell high, ramp down.

    One period is ``low_dwell + rise_time + high_dwell + fall_time`` [s]; the
    fall is usually slower than the rise because venting is slower than
    filling. The signal starts with the low dwell.
    """

    def __init__(self, low: float, high: float, rise_time: float, high_dwell: float,
                 fall_time: float, low_dwell: float) -> None:
        self.low, self.high = float(low), float(high)
        times = dict(rise_time=rise_time, high_dwell=high_dwell, fall_time=fall_time, low_dwell=low_dwell)
        for name, value in times.items():
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"Trapezoid: {name} = {value!r} s must be >= 0 and finite")
        if rise_time <= 0.0 or fall_time <= 0.0:
            raise ValueError(f"Trapezoid: rise_time = {rise_time!r} s and fall_time = {fall_time!r} s "
                             "must be > 0 (use Step for a jump)")
        if self.high < self.low:
            raise ValueError(f"Trapezoid: high = {high!r} m is below low = {low!r} m")
        _check_nonnegative_range("Trapezoid", self.low, self.high)
        self.rise_time, self.high_dwell = float(rise_time), float(high_dwell)
        self.fall_time, self.low_dwell = float(fall_time), float(low_dwell)
        self.period = self.low_dwell + self.rise_time + self.high_dwell + self.fall_time
        self._t1 = self.low_dwell
        self._t2 = self._t1 + self.rise_time
        self._t3 = self._t2 + self.high_dwell

    def evaluate(self, t):
        span = self.high - self.low
        if isinstance(t, float):
            tau = t % self.period
            if tau < self._t1:
                return self.low, 0.0, 0.0
            if tau < self._t2:
                rate = span / self.rise_time
                return self.low + rate * (tau - self._t1), rate, 0.0
            if tau < self._t3:
                return self.high, 0.0, 0.0
            rate = -span / self.fall_time
            return self.high + rate * (tau - self._t3), rate, 0.0
        tau = np.mod(np.asarray(t, dtype=float), self.period)
        up, down = span / self.rise_time, -span / self.fall_time
        r = np.select([tau < self._t1, tau < self._t2, tau < self._t3],
                      [self.low, self.low + up * (tau - self._t1), self.high],
                      self.high + down * (tau - self._t3))
        dr = np.select([tau < self._t1, tau < self._t2, tau < self._t3], [0.0, up, 0.0], down)
        return r, dr, np.zeros_like(tau)

    def bounds(self):
        return self.low, self.high

    def __repr__(self) -> str:
        return (f"Trapezoid(low={self.low!r}, high={self.high!r}, rise_time={self.rise_time!r}, "
                f"high_dwell={self.high_dwell!r}, fall_time={self.fall_time!r}, low_dwell={self.low_dwell!r})")


class RandomReference:
    """A generator of random references that the plant can follow, for learning agents.

    Each sample is a :class:`MultiSine` with ``components`` sines of
    log-uniform frequencies in ``frequency_range`` [Hz] and random phases,
    around a random offset. The amplitudes are scaled so that the reference
    stays inside ``[margin, stroke - margin]`` and its speed never exceeds
    ``max_speed``. :func:`pam_gym.signals.named.random_reference` sets
    ``max_speed`` from a plant's slowest full-opening speed, so that every
    sample is feasible on that plant.

    Args:
        stroke: upper end of the travel [m].
        max_speed: largest speed of a sample [m/s].
        components: number of sines per sample.
        frequency_range: (low, high) Hz.
        margin: distance kept from both stops [m].
    """

    def __init__(self, stroke: float, max_speed: float, components: int = 3,
                 frequency_range: tuple[float, float] = (0.02, 0.5), margin: float = 0.005) -> None:
        if not (stroke > 0.0 and math.isfinite(stroke)):
            raise ValueError(f"RandomReference: stroke = {stroke!r} m must be positive and finite")
        if not (max_speed > 0.0 and math.isfinite(max_speed)):
            raise ValueError(f"RandomReference: max_speed = {max_speed!r} m/s must be positive and finite")
        low, high = frequency_range
        if not (0.0 < low <= high and math.isfinite(high)):
            raise ValueError(f"RandomReference: frequency_range = {frequency_range!r} Hz must satisfy 0 < low <= high")
        if components < 1:
            raise ValueError(f"RandomReference: components = {components!r} must be >= 1")
        if not (0.0 <= margin < 0.5 * stroke):
            raise ValueError(f"RandomReference: margin = {margin!r} m must be in [0, stroke/2 = {stroke / 2:g}) m")
        self.stroke = float(stroke)
        self.max_speed = float(max_speed)
        self.components = int(components)
        self.frequency_range = (float(low), float(high))
        self.margin = float(margin)

    def sample(self, rng: np.random.Generator) -> MultiSine:
        """A new feasible reference drawn from ``rng``."""
        lo, hi = self.margin, self.stroke - self.margin
        offset = rng.uniform(lo, hi)
        log_f = rng.uniform(math.log(self.frequency_range[0]), math.log(self.frequency_range[1]), self.components)
        frequencies = np.exp(log_f)
        phases = rng.uniform(0.0, TWO_PI, self.components)
        weights = rng.uniform(0.1, 1.0, self.components)
        room = min(offset - lo, hi - offset)
        speed_per_unit = float(np.sum(weights * TWO_PI * frequencies))
        # shrunk by 1e-9 so that rounding never takes the sum past a stop
        scale = (1.0 - 1e-9) * min(room / float(np.sum(weights)), self.max_speed / speed_per_unit)
        return MultiSine(offset, weights * scale, frequencies, phases)

    def __repr__(self) -> str:
        return (f"RandomReference(stroke={self.stroke!r}, max_speed={self.max_speed!r}, components={self.components}, "
                f"frequency_range={self.frequency_range}, margin={self.margin})")
