"""Tracking metrics on recorded trajectories (pure numpy).

Conventions shared by every function:

* ``t`` is the sample time [s], a strictly increasing 1-D array of shape (T,).
* Every time a function takes or returns (``start``, ``end``, rise and
  settling times, and the weight ``t`` inside ITAE) is measured from the
  record start ``t[0]``, not from the window start: skipping a warm-up with
  ``start`` does not reset the clock that weights ITAE.
* Signals (``error``, ``y``, ``a``) have shape (T,) or (N, T): N records
  sampled on the shared ``t``. A 1-D signal gives a ``float``, an (N, T)
  signal an array of shape (N,) holding the per-row results.
* ``error`` is the reference minus the true position [m]; position traces
  ``y`` are in m; the applied action ``a`` and its limit ``a_max`` are in
  mm^2 of signed valve opening (what :class:`pam_gym.PAMPositionEnv` applies).
* Integrals are the trapezoidal rule on the samples (``np.trapezoid``). With a
  window, the error is interpolated linearly at ``start`` and ``end`` so that
  the integral covers exactly ``[start, end]``.

The integral criteria are those of the paper's eq. 22, reported in mm::

    ITAE = int t |e| dt   [mm s^2]
    ISE  = int e^2 dt     [mm^2 s]
    IAE  = int |e| dt     [mm s]

Bad inputs raise ``ValueError`` naming the offending value and what is allowed.
"""

from __future__ import annotations

from typing import Optional, Union

import numpy as np

__all__ = [
    "UNITS",
    "itae",
    "ise",
    "iae",
    "rms_error_mm",
    "max_error_mm",
    "percent_of_stroke",
    "rise_time",
    "settling_time",
    "overshoot_percent",
    "rms_action",
    "saturation_fraction",
    "action_variation_per_second",
    "tracking_metrics",
]

#: Result of a metric: a float for a 1-D signal, an array of shape (N,) for an (N, T) one.
Metric = Union[float, np.ndarray]

MM_PER_M = 1e3

#: Unit of every metric, keyed by the name used in :func:`tracking_metrics`.
UNITS: dict[str, str] = {
    "itae": "mm s^2",
    "ise": "mm^2 s",
    "iae": "mm s",
    "rms_error_mm": "mm",
    "max_error_mm": "mm",
    "rms_error_percent_stroke": "%",
    "max_error_percent_stroke": "%",
    "rms_action": "mm^2",
    "saturation_fraction": "-",
    "action_variation_per_second": "mm^2/s",
    "window_start": "s",
    "window_end": "s",
    "rise_time": "s",
    "settling_time": "s",
    "overshoot_percent": "%",
}

_trapezoid = getattr(np, "trapezoid", None) or np.trapz  # numpy < 2.0 only has trapz


# --------------------------------------------------------------------------- validation


def _out(x: np.ndarray) -> Metric:
    """A 0-d result as a Python float, anything else as a float array."""
    x = np.asarray(x, dtype=float)
    return float(x) if x.ndim == 0 else x


def _time(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"t must be 1-D of shape (T,), got shape {t.shape}")
    if t.size < 2:
        raise ValueError(f"t must hold at least 2 samples, got {t.size}")
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise ValueError(f"t[{i}] = {float(t[i])!r} s is not finite; times must be finite numbers")
    dt = np.diff(t)
    if np.any(dt <= 0.0):
        i = int(np.flatnonzero(dt <= 0.0)[0])
        raise ValueError(f"t must be strictly increasing, but t[{i}] = {float(t[i])!r} s and "
                         f"t[{i + 1}] = {float(t[i + 1])!r} s; allowed: t[k + 1] > t[k]")
    return t


def _signal(x: np.ndarray, n: int, name: str, unit: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim not in (1, 2):
        raise ValueError(f"{name} must have shape (T,) or (N, T), got shape {x.shape}")
    if x.shape[-1] != n:
        raise ValueError(f"{name} has {x.shape[-1]} samples along its last axis (shape {x.shape}) "
                         f"but t has {n}; the lengths must match")
    if not np.all(np.isfinite(x)):
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(x))[0])
        raise ValueError(f"{name}[{', '.join(map(str, idx))}] = {float(x[idx])!r} {unit} is not finite; "
                         f"{name} must hold finite numbers")
    return x


def _scalar(v: float, name: str, unit: str, positive: bool = False, nonneg: bool = False) -> float:
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {v!r} must be a real number [{unit}]") from None
    if not np.isfinite(v):
        raise ValueError(f"{name} = {v!r} {unit} is not finite")
    if positive and v <= 0.0:
        raise ValueError(f"{name} = {v!r} {unit} must be > 0")
    if nonneg and v < 0.0:
        raise ValueError(f"{name} = {v!r} {unit} must be >= 0")
    return v


def _level(v, lead: tuple[int, ...], name: str) -> np.ndarray:
    """A step level (float, or one per row) as an array broadcasting against (..., T)."""
    v = np.asarray(v, dtype=float)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} = {v.tolist()!r} m is not finite")
    try:
        v = np.broadcast_to(v, lead)
    except ValueError:
        raise ValueError(f"{name} has shape {v.shape}; allowed: a float or shape {lead} "
                         f"(one level per row of the signal)") from None
    return v[..., None]


def _window(t: np.ndarray, start: float, end: Optional[float]) -> tuple[float, float]:
    """Validate a window in seconds since ``t[0]``; ``end=None`` means the record end."""
    duration = float(t[-1] - t[0])
    slack = 1e-12 * max(1.0, abs(duration))
    start = _scalar(start, "start", "s")
    end = duration if end is None else _scalar(end, "end", "s")
    if start < -slack or start > duration + slack:
        raise ValueError(f"start = {start!r} s is outside the record [0, {duration!r}] s "
                         f"(seconds since t[0])")
    if end < -slack or end > duration + slack:
        raise ValueError(f"end = {end!r} s is outside the record [0, {duration!r}] s "
                         f"(seconds since t[0])")
    if start >= end:
        raise ValueError(f"start = {start!r} s must be < end = {end!r} s")
    return min(max(start, 0.0), duration), min(max(end, 0.0), duration)


def _interp(tau: np.ndarray, x: np.ndarray, s: float) -> np.ndarray:
    """Linear interpolation of x (..., T) at the time s (row-wise, vectorised)."""
    i = int(np.clip(np.searchsorted(tau, s, side="right") - 1, 0, tau.size - 2))
    w = (s - tau[i]) / (tau[i + 1] - tau[i])
    return x[..., i] * (1.0 - w) + x[..., i + 1] * w


def _windowed_error(t, error, start, end) -> tuple[np.ndarray, np.ndarray]:
    """Nodes tau (M,) [s since t[0]] and error (..., M) [m] covering exactly [start, end]."""
    t = _time(t)
    e = _signal(error, t.size, "error", "m")
    s, f = _window(t, start, end)
    tau = t - t[0]
    inner = (tau > s) & (tau < f)
    nodes = np.concatenate(([s], tau[inner], [f]))
    values = np.concatenate((_interp(tau, e, s)[..., None], e[..., inner], _interp(tau, e, f)[..., None]),
                            axis=-1)
    return nodes, values


def _windowed_samples(t, a, start, end, name: str) -> tuple[np.ndarray, np.ndarray]:
    """The samples of a (..., T) whose time lies in [start, end] (seconds since t[0])."""
    t = _time(t)
    a = _signal(a, t.size, name, "mm^2")
    s, f = _window(t, start, end)
    tau = t - t[0]
    slack = 1e-12 * max(1.0, float(tau[-1]))
    keep = (tau >= s - slack) & (tau <= f + slack)
    if np.count_nonzero(keep) < 2:
        raise ValueError(f"the window [{s!r}, {f!r}] s holds {np.count_nonzero(keep)} sample(s) of {name}; "
                         f"allowed: a window holding at least 2 samples")
    return tau[keep], a[..., keep]


# --------------------------------------------------------------------------- integral criteria


def itae(t: np.ndarray, error: np.ndarray, start: float = 0.0, end: Optional[float] = None) -> Metric:
    """Integral of time-weighted absolute error, ``int t |e| dt`` [mm s^2].

    Args:
        t: sample times [s], shape (T,), strictly increasing.
        error: reference minus position [m], shape (T,) or (N, T).
        start, end: integration window [s since ``t[0]``] (default: whole record).
            The weight ``t`` is the time since ``t[0]`` also when ``start > 0``.

    Returns:
        ITAE [mm s^2]: a float, or shape (N,) for 2-D ``error``.
    """
    tau, e = _windowed_error(t, error, start, end)
    return _out(MM_PER_M * _trapezoid(tau * np.abs(e), tau, axis=-1))


def ise(t: np.ndarray, error: np.ndarray, start: float = 0.0, end: Optional[float] = None) -> Metric:
    """Integral of squared error, ``int e^2 dt`` [mm^2 s]; arguments as :func:`itae`."""
    tau, e = _windowed_error(t, error, start, end)
    return _out(MM_PER_M ** 2 * _trapezoid(e * e, tau, axis=-1))


def iae(t: np.ndarray, error: np.ndarray, start: float = 0.0, end: Optional[float] = None) -> Metric:
    """Integral of absolute error, ``int |e| dt`` [mm s]; arguments as :func:`itae`."""
    tau, e = _windowed_error(t, error, start, end)
    return _out(MM_PER_M * _trapezoid(np.abs(e), tau, axis=-1))


def rms_error_mm(t: np.ndarray, error: np.ndarray, start: float = 0.0, end: Optional[float] = None) -> Metric:
    """Time-weighted RMS error over the window, ``sqrt(ISE / (end - start))`` [mm].

    Weighted by time (trapezoidal rule), so irregular sampling does not bias it;
    for a uniformly sampled sine over whole periods it is exactly ``A / sqrt(2)``.
    Arguments as :func:`itae`.
    """
    tau, e = _windowed_error(t, error, start, end)
    mean_square = _trapezoid(e * e, tau, axis=-1) / (tau[-1] - tau[0])
    return _out(MM_PER_M * np.sqrt(mean_square))


def max_error_mm(t: np.ndarray, error: np.ndarray, start: float = 0.0, end: Optional[float] = None) -> Metric:
    """Largest absolute error over the window, ``max |e|`` [mm].

    Taken over the samples inside the window and the error interpolated at its
    edges (the maximum of the piecewise-linear error). Arguments as :func:`itae`.
    """
    _, e = _windowed_error(t, error, start, end)
    return _out(MM_PER_M * np.max(np.abs(e), axis=-1))


def percent_of_stroke(value_mm: Union[float, np.ndarray], stroke_m: float) -> Metric:
    """A length [mm] as a percentage of the muscle stroke ``stroke_m`` [m] (> 0)."""
    stroke_m = _scalar(stroke_m, "stroke", "m", positive=True)
    return _out(100.0 * np.asarray(value_mm, dtype=float) / (MM_PER_M * stroke_m))


# --------------------------------------------------------------------------- step response


def _crossing(tau: np.ndarray, p: np.ndarray, level: float) -> np.ndarray:
    """First time (..., ) at which p (..., T) reaches ``level``, linearly interpolated; NaN if never."""
    hit = p >= level
    i = np.argmax(hit, axis=-1)
    prev = np.maximum(i - 1, 0)
    p_i = np.take_along_axis(p, i[..., None], -1)[..., 0]
    p_prev = np.take_along_axis(p, prev[..., None], -1)[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(i > 0, (level - p_prev) / (p_i - p_prev), 0.0)
        time = tau[prev] + frac * (tau[i] - tau[prev])
    return np.where(hit.any(axis=-1), time, np.nan)


def _progress(y: np.ndarray, y0, y1) -> np.ndarray:
    lead = y.shape[:-1]
    y0 = _level(y0, lead, "y0")
    y1 = _level(y1, lead, "y1")
    same = np.flatnonzero((y1 == y0).ravel())
    if same.size:
        i = int(same[0])
        raise ValueError(f"y1 = {float(y1.ravel()[i])!r} m equals y0 = {float(y0.ravel()[i])!r} m; "
                         f"a step needs y1 != y0")
    return (y - y0) / (y1 - y0)


def rise_time(t: np.ndarray, y: np.ndarray, y0, y1, low: float = 0.1, high: float = 0.9) -> Metric:
    """Time to go from ``low`` to ``high`` of a step from ``y0`` to ``y1`` [s].

    The first crossing of ``y0 + low (y1 - y0)`` to the first crossing of
    ``y0 + high (y1 - y0)``, each interpolated linearly between samples; works
    for steps up and down.

    Args:
        t: sample times [s], shape (T,).
        y: position trace [m], shape (T,) or (N, T).
        y0, y1: initial and final levels of the step [m] (float, or shape (N,)), y1 != y0.
        low, high: fractions of the step, ``0 <= low < high <= 1``.

    Returns:
        Rise time [s] (float or shape (N,)); NaN where ``high`` is never reached.
    """
    t = _time(t)
    y = _signal(y, t.size, "y", "m")
    low = _scalar(low, "low", "-")
    high = _scalar(high, "high", "-")
    if not (0.0 <= low < high <= 1.0):
        raise ValueError(f"low = {low!r}, high = {high!r}; allowed: 0 <= low < high <= 1")
    p = _progress(y, y0, y1)
    tau = t - t[0]
    return _out(_crossing(tau, p, high) - _crossing(tau, p, low))


def settling_time(t: np.ndarray, y: np.ndarray, y_final, band: float) -> Metric:
    """Time after which ``|y - y_final|`` stays within ``band`` [s since ``t[0]``].

    The last exit from the band is located by linear interpolation of ``y``
    between the last sample outside it and the next one; 0 if ``y`` never leaves
    the band.

    Args:
        t: sample times [s], shape (T,).
        y: position trace [m], shape (T,) or (N, T).
        y_final: final value [m] (float, or shape (N,)).
        band: half-width of the tolerance band [m], > 0.

    Returns:
        Settling time [s] (float or shape (N,)); NaN where the last sample is
        still outside the band (never settles within the record).
    """
    t = _time(t)
    y = _signal(y, t.size, "y", "m")
    band = _scalar(band, "band", "m", positive=True)
    e = y - _level(y_final, y.shape[:-1], "y_final")
    outside = np.abs(e) > band
    n = t.size
    k = n - 1 - np.argmax(outside[..., ::-1], axis=-1)  # last sample outside the band
    nxt = np.minimum(k + 1, n - 1)
    e_k = np.take_along_axis(e, k[..., None], -1)[..., 0]
    e_n = np.take_along_axis(e, nxt[..., None], -1)[..., 0]
    edge = np.sign(e_k) * band  # the edge of the band on the side of the last exit
    tau = t - t[0]
    # interpolate the signed deviation: the next sample may lie across y_final, where
    # |y - y_final| has a kink that a linear interpolation of it would miss
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = (e_k - edge) / (e_k - e_n)
        time = tau[k] + frac * (tau[nxt] - tau[k])
    time = np.where(k == n - 1, np.nan, time)
    return _out(np.where(outside.any(axis=-1), time, 0.0))


def overshoot_percent(y: np.ndarray, y0, y1) -> Metric:
    """Peak overshoot beyond ``y1`` as a percentage of the step ``y1 - y0`` [%].

    ``100 max(0, max_k (y_k - y0) / (y1 - y0) - 1)``; works for steps up and down.

    Args:
        y: position trace [m], shape (T,) or (N, T).
        y0, y1: initial and final levels of the step [m] (float, or shape (N,)), y1 != y0.
    """
    y = np.asarray(y, dtype=float)
    y = _signal(y, y.shape[-1] if y.ndim else 0, "y", "m")
    p = _progress(y, y0, y1)
    return _out(100.0 * np.maximum(0.0, np.max(p, axis=-1) - 1.0))


# --------------------------------------------------------------------------- control effort


def rms_action(a: np.ndarray) -> Metric:
    """RMS of the applied action over its samples, ``sqrt(mean(a^2))`` [mm^2].

    Args:
        a: applied valve opening [mm^2], shape (T,) or (N, T).
    """
    a = np.asarray(a, dtype=float)
    a = _signal(a, a.shape[-1] if a.ndim else 0, "a", "mm^2")
    return _out(np.sqrt(np.mean(a * a, axis=-1)))


def saturation_fraction(a: np.ndarray, a_max: float, tol: float = 1e-9) -> Metric:
    """Fraction of samples at the limit, ``|a| >= a_max - tol`` [-].

    Args:
        a: applied valve opening [mm^2], shape (T,) or (N, T).
        a_max: action limit [mm^2], > 0.
        tol: tolerance [mm^2], >= 0. A float32 action clipped to the limit can
            land just below it: pass e.g. ``tol=1e-6`` for float32 records.
    """
    a = np.asarray(a, dtype=float)
    a = _signal(a, a.shape[-1] if a.ndim else 0, "a", "mm^2")
    a_max = _scalar(a_max, "a_max", "mm^2", positive=True)
    tol = _scalar(tol, "tol", "mm^2", nonneg=True)
    return _out(np.mean(np.abs(a) >= a_max - tol, axis=-1))


def action_variation_per_second(t: np.ndarray, a: np.ndarray) -> Metric:
    """Total variation of the action per second, ``sum |a_{k+1} - a_k| / (t[-1] - t[0])`` [mm^2/s].

    A measure of chattering: a bang-bang square wave between -A and A that
    switches n times has ``2 A n / duration``.

    Args:
        t: sample times [s], shape (T,).
        a: applied valve opening [mm^2], shape (T,) or (N, T).
    """
    t = _time(t)
    a = _signal(a, t.size, "a", "mm^2")
    return _out(np.sum(np.abs(np.diff(a, axis=-1)), axis=-1) / (t[-1] - t[0]))


# --------------------------------------------------------------------------- all together


def tracking_metrics(
    t: np.ndarray,
    error: np.ndarray,
    action: np.ndarray,
    a_max: float,
    stroke: float,
    start: float = 0.0,
    end: Optional[float] = None,
) -> dict[str, Metric]:
    """All tracking and control-effort metrics of one record (or N records) over a window.

    Args:
        t: sample times [s], shape (T,), strictly increasing.
        error: reference minus true position [m], shape (T,) or (N, T).
        action: applied valve opening [mm^2], the same shape as ``error``.
        a_max: action limit [mm^2], > 0.
        stroke: muscle stroke [m], > 0, for the errors as a percentage of it.
        start, end: window [s since ``t[0]``] (default: whole record), e.g.
            ``start=2.0`` to skip a warm-up. The error integrals cover exactly
            ``[start, end]``; the action metrics use the samples inside it.

    Returns:
        A dict with the keys of :data:`UNITS` except the step-response ones:
        ``itae, ise, iae, rms_error_mm, max_error_mm, rms_error_percent_stroke,
        max_error_percent_stroke, rms_action, saturation_fraction,
        action_variation_per_second, window_start, window_end``; each value is
        a float, or shape (N,) for 2-D inputs (``window_*`` are always floats).
    """
    t = _time(t)
    error = _signal(error, t.size, "error", "m")
    action = _signal(action, t.size, "action", "mm^2")
    if action.shape != error.shape:
        raise ValueError(f"action has shape {action.shape} but error has shape {error.shape}; "
                         f"they must match")
    a_max = _scalar(a_max, "a_max", "mm^2", positive=True)
    stroke = _scalar(stroke, "stroke", "m", positive=True)
    s, f = _window(t, start, end)

    rms = rms_error_mm(t, error, s, f)
    peak = max_error_mm(t, error, s, f)
    t_a, a = _windowed_samples(t, action, s, f, "action")
    return {
        "itae": itae(t, error, s, f),
        "ise": ise(t, error, s, f),
        "iae": iae(t, error, s, f),
        "rms_error_mm": rms,
        "max_error_mm": peak,
        "rms_error_percent_stroke": percent_of_stroke(rms, stroke),
        "max_error_percent_stroke": percent_of_stroke(peak, stroke),
        "rms_action": rms_action(a),
        "saturation_fraction": saturation_fraction(a, a_max),
        "action_variation_per_second": action_variation_per_second(t_a, a),
        "window_start": s,
        "window_end": f,
    }
