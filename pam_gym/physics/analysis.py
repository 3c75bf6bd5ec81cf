"""Static and dynamic limits of a plant: what any controller can and cannot do.

The muscle fills from a 6 bar supply through a choked orifice but vents into
1 bar through an unchoked one, at a pressure barely above atmospheric (a 5 kg
load needs only 4-26 kPa gauge on the printed model). Venting is therefore
about 11 times slower than filling, and the mass can descend only at about
11-29 mm/s even with the valve wide open (:func:`speed_limits`).

Why no controller can track a 0.5 Hz full-stroke sine: a sine of amplitude A
at frequency f needs a peak speed of 2 pi f A; for the full stroke (A = 50 mm)
at 0.5 Hz that is 157 mm/s, five to fourteen times faster than the fastest
descent the fully open valve allows. The limit is the air that can leave the
muscle, not the controller: at 0.5 Hz only about 7 mm of amplitude is
feasible, and a full-stroke sine only below about 0.06 Hz
(:func:`max_sine_amplitude`).

The speed limits are quasi-static: at each contraction x the mass moves at the
constant speed at which the full-opening mass flow keeps the pressure on the
force balance ``A(x) (P - Patm) = M g + c v``. Accelerations are assumed small,
which is what a feasible tracking reference needs anyway.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from pam_gym.physics.params import PAMParams
from pam_gym.physics import formulas

__all__ = ["speed_limits", "SpeedLimits", "max_sine_amplitude",
           "check_feasible", "Feasibility", "full_stroke_times"]


@dataclass(frozen=True)
class SpeedLimits:
    """Fastest steady speeds [m/s, both positive] at full opening, at positions ``x`` [m]."""

    x: np.ndarray
    rise: np.ndarray
    descent: np.ndarray

    def at(self, x: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(rise, descent) interpolated at positions ``x``."""
        return np.interp(x, self.x, self.rise), np.interp(x, self.x, self.descent)


def _steady_speed(params: PAMParams, x: float, opening: float) -> float:
    """Constant speed [m/s] at contraction x [m] under a constant signed opening [m^2]:
    the speed at which the orifice flow keeps the pressure on the force balance."""
    a_in, a_out, a_v = params.exponents
    mg = params.mass * params.gravity
    c = params.damping
    b2, k = params.braid_constants
    k_choked, k_sub = params.orifice_constants
    length = params.rest_length - x
    area = formulas.effective_area(length, b2, k)
    darea = formulas.effective_area_slope(length, k)
    vol = formulas.volume(length, b2, k)
    rt = params.gas_constant * params.temperature

    def residual(v: float) -> float:
        load = mg + c * v + params.coulomb_friction * math.tanh(v / params.coulomb_velocity)
        p = params.atmospheric_pressure + load / area
        dp_dx = -load * darea / area**2
        mdot = formulas.mass_flow(p, opening, params.supply_pressure, params.atmospheric_pressure, k_choked,
                                  k_sub, params.critical_ratio, 1.0 / params.gamma)
        exponent = a_in if mdot >= 0.0 else a_out
        return v - rt * exponent * mdot / (vol * dp_dx + a_v * p * area)

    if opening > 0.0:
        return brentq(residual, 0.0, 50.0, xtol=1e-12)
    low = -mg / c if c > 0.0 else -50.0
    return -brentq(residual, max(low, -50.0), 0.0, xtol=1e-12)


def speed_limits(params: PAMParams, x: np.ndarray | None = None) -> SpeedLimits:
    """Fastest quasi-static rise and descent speeds at full valve opening.

    Args:
        params: the plant.
        x: contractions [m] (default: 101 points over the stroke).
    """
    x = np.linspace(0.0, params.stroke, 101) if x is None else np.asarray(x, dtype=float)
    a_max = params.max_valve_area
    rise = np.array([_steady_speed(params, float(xi), a_max) for xi in x])
    descent = np.array([_steady_speed(params, float(xi), -a_max) for xi in x])
    return SpeedLimits(x=x, rise=rise, descent=descent)


def full_stroke_times(params: PAMParams) -> tuple[float, float]:
    """Quasi-static times [s] to rise from 0 to the stroke and to descend back at full opening."""
    limits = speed_limits(params, np.linspace(0.0, params.stroke, 401))
    rise = float(np.trapezoid(1.0 / limits.rise, limits.x))
    descent = float(np.trapezoid(1.0 / limits.descent, limits.x))
    return rise, descent


@dataclass(frozen=True)
class Feasibility:
    """Result of :func:`check_feasible`."""

    feasible: bool
    worst_speed_ratio: float  # largest required speed over the available one (<= 1: feasible)
    worst_time: float  # s
    message: str

    def __bool__(self) -> bool:
        return self.feasible


def check_feasible(reference, params: PAMParams, duration: float, *, sample_time: float = 0.005,
                   speed_margin: float = 1.0, limits: SpeedLimits | None = None) -> Feasibility:
    """Whether the plant can follow ``reference`` over ``[0, duration]`` s.

    A reference is feasible when it stays inside ``[0, stroke]`` and its speed,
    from its derivative and from the sampled differences (which catches
    jumps), never exceeds ``speed_margin`` times the full-opening speed limit
    at the position it asks for.
    """
    limits = limits or speed_limits(params)
    t = np.arange(0.0, duration + 0.5 * sample_time, sample_time)
    r, dr, _ = reference.evaluate(t)
    r, dr = np.asarray(r, dtype=float), np.asarray(dr, dtype=float)
    if np.min(r) < 0.0 or np.max(r) > params.stroke:
        i = int(np.argmin(r)) if np.min(r) < 0.0 else int(np.argmax(r))
        return Feasibility(False, math.inf, float(t[i]),
                           f"the reference reaches {r[i] * 1e3:.3f} mm at t = {t[i]:.3f} s, outside "
                           f"[0, {params.stroke * 1e3:g}] mm")
    diff = np.diff(r) / sample_time
    speed = np.maximum(np.abs(dr[:-1]), np.abs(dr[1:]))
    speed = np.where(np.sign(diff) == 0.0, speed, np.maximum(speed, np.abs(diff)))
    direction = np.where(np.abs(diff) > 0.0, np.sign(diff), np.sign(dr[:-1]))
    rise, descent = limits.at(0.5 * (r[:-1] + r[1:]))
    available = np.where(direction >= 0.0, rise, descent) * speed_margin
    ratio = speed / available
    i = int(np.argmax(ratio))
    worst = float(ratio[i])
    if worst <= 1.0:
        return Feasibility(True, worst, float(t[i]), f"feasible: at most {100 * worst:.0f} % of the speed limit")
    word = "rise" if direction[i] >= 0 else "descent"
    middle = 0.5 * (r[i] + r[i + 1])  # where the limit was taken
    return Feasibility(False, worst, float(t[i]),
                       f"between t = {t[i]:.3f} and {t[i + 1]:.3f} s the reference asks for {speed[i] * 1e3:.1f} "
                       f"mm/s of {word} from {r[i] * 1e3:.1f} to {r[i + 1] * 1e3:.1f} mm; at {middle * 1e3:.1f} mm, "
                       f"the middle of that move, at most {available[i] * 1e3:.1f} mm/s is possible")


def max_sine_amplitude(params: PAMParams, frequency: float, offset: float | None = None, *,
                       speed_margin: float = 1.0, limits: SpeedLimits | None = None) -> float:
    """Largest amplitude [m] of ``offset + A sin(2 pi f t)`` the plant can follow.

    Args:
        frequency: [Hz].
        offset: centre [m] (default: mid-stroke).
    """
    if not (frequency > 0.0 and math.isfinite(frequency)):
        raise ValueError(f"frequency = {frequency!r} Hz must be positive and finite")
    offset = 0.5 * params.stroke if offset is None else float(offset)
    if not (0.0 <= offset <= params.stroke):
        raise ValueError(f"offset = {offset!r} m is outside [0, stroke = {params.stroke:g}] m")
    limits = limits or speed_limits(params)
    theta = np.linspace(0.0, 2.0 * math.pi, 2001)

    def feasible(amplitude: float) -> bool:
        x = offset + amplitude * np.sin(theta)
        v = 2.0 * math.pi * frequency * amplitude * np.cos(theta)
        rise, descent = limits.at(x)
        return bool(np.all(v <= speed_margin * rise) and np.all(-v <= speed_margin * descent))

    hi = min(offset, params.stroke - offset)
    if feasible(hi):
        return hi
    lo = 0.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if feasible(mid) else (lo, mid)
    return lo
