"""The fit: ``PAMParams`` fields by output-error least squares on the replayed recordings.

* **Output error.** Each recording's valve commands are replayed through the candidate plant
  (:mod:`pam_gym.identification.replay`) and the simulated position and gauge pressure are
  compared with the measured ones at every sample.
* **Free run or segments.** By default each recording is one free run from its first sample (the
  end stops resynchronise this plant, so a free run of an APRBS does not drift). With
  ``segment_seconds`` it is cut into segments, each started from the measured state
  ``warmup_seconds`` before it, for recordings where a long free run would drift away. Each
  segment's start pressure is then fitted too (``fit_start_pressure``, a nuisance parameter per
  segment, profiled out of the fields' intervals): the muscle integrates its air flow, so the sensor
  noise on a start pressure would otherwise stay in the air mass for seconds and bias the fit.
* **Weights.** Residuals are divided by each sensor's noise standard deviation, the recording's
  stated ``position_noise`` [m] and ``pressure_noise`` [Pa] (its ``Sensing``) when positive, else
  :data:`~pam_gym.identification.data.DEFAULT_POSITION_NOISE` and ``DEFAULT_PRESSURE_NOISE`` (the bench preset's).
  ``weights`` scales each channel on top (``{"pressure": 0.0}`` drops the pressure sensor).
* **Optimiser.** ``scipy.optimize.least_squares``' bounded trust-region reflective method: every
  field has a validity range, which TRF respects without penalties. The Jacobian is central finite
  differences in one batched replay (two perturbed sets per field as extra batch members); fields
  are scaled by :data:`FIT_SCALES` so that the trust region is isotropic.
* **Uncertainty.** From the Jacobian at the optimum (Gauss-Newton): ``cov = s^2 (J^T J)^-1`` with
  ``s^2 = sum(r^2) / (m - p)``, so the intervals scale with the actual misfit rather than trusting
  the stated noise; 95 % intervals are value +- 1.96 standard errors. A rank-deficient Jacobian or
  two fitted values correlated above ``correlation_limit`` raises :class:`IdentifiabilityWarning`
  (or :class:`IdentifiabilityError`) naming the fields; a direction the data do not determine gets
  an infinite standard error (with the pressure channel dropped, the mass and ``turns`` trade off).
* **Fit quality.** NRMSE (RMS error over the range of the measured signal) per channel and
  recording, on the fitting data as fitted, and through :meth:`IdentificationResult.nrmse` on
  held-out recordings.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy import optimize

from pam_gym.identification.data import (DEFAULT_DELAY_PERIODS, check_delay, check_segment_seconds,
                                         check_start_window, check_warmup_seconds, cut_segments, read_tracks)
from pam_gym.identification.delay import MAX_FITTED_DELAY_PERIODS, check_delay_periods, profile_delay
from pam_gym.identification.fields import FIT_BOUNDS, FIT_SCALES, check_fit
from pam_gym.identification.replay import BatchReplay, nrmse
from pam_gym.identification.result import (DELAY_FIELD, Z95, IdentifiabilityError, IdentifiabilityWarning,
                                            IdentificationResult)
from pam_gym.physics.params import PAMParams
from pam_gym.physics.plant import check_step_stability
from pam_gym.recording import Recording

#: Unit [Pa] of the scaled start-pressure corrections, their finite-difference step and their bound.
START_PRESSURE_SCALE = 1000.0
START_PRESSURE_STEP = 1.0
START_PRESSURE_RANGE = 2.0e4


def identify(recordings: Recording | Sequence[Recording], fit: Sequence[str] | str,
             initial: PAMParams | None = None, *, command_delay_periods: int = DEFAULT_DELAY_PERIODS,
             segment_seconds: float | None = None,
             warmup_seconds: float = 0.0,
             weights: Mapping[str, float] | None = None, start_window: float = 0.01, fd_step: float = 1e-4,
             max_iterations: int = 30, tolerance: float = 1e-8, correlation_limit: float = 0.99,
             rank_tolerance: float = 1e-6, unidentifiable: str = "warn", fit_start_pressure: bool = True,
             delay_periods: tuple[int, int] = (0, MAX_FITTED_DELAY_PERIODS),
             progress: Callable[[str], None] | None = None) -> IdentificationResult:
    """Fit the fields ``fit`` of the plant to ``recordings`` by output-error least squares (module docstring).

    Args:
        recordings: one ``Recording`` or several (vector recordings count member by member).
        fit: field names (a list, or one comma-separated string), each in :data:`FIT_BOUNDS`, or
            ``command_delay_periods`` beside at least one of them (a profile over whole control
            periods: see :mod:`pam_gym.identification.delay`).
        initial: the start of the fit and the value of every other field. Default:
            ``PAMParams.bench()`` (the bench preset: lag, dead band, friction).
        command_delay_periods: the command delay [control periods of the recordings] that shifts
            the replayed commands (and starts the delay search when it is fitted); default the
            bench's one period (``Sensing.bench()``).
        segment_seconds: length [s] of the segments each recording is cut into; None (the
            default): one free run per recording (see the module docstring for why).
        warmup_seconds: each segment's replay starts from the measured state this long [s] before
            the segment, and that warm-up is not compared (default 0: the start pressure is fitted
            instead, ``fit_start_pressure``).
        weights: ``{"position": w, "pressure": w}`` multiplying each channel's noise-weighted
            residuals (default 1 each; 0 drops the channel).
        start_window: half width [s] of the local quadratic fit that estimates a segment's start
            position, velocity and pressure from noisy measurements (default 10 ms).
        fd_step: central finite-difference step, as a fraction of each field's :data:`FIT_SCALES`.
        max_iterations: the most Jacobian evaluations (least_squares' ``max_nfev`` is 3 times it).
        tolerance: ``ftol`` and ``xtol`` of least_squares.
        correlation_limit: |correlation| of two fitted values above which they are reported
            as not separately identifiable.
        rank_tolerance: a singular value of the scaled Jacobian below this times the largest
            counts as zero (rank deficiency).
        unidentifiable: ``"warn"`` (an :class:`IdentifiabilityWarning`) or ``"raise"``
            (an :class:`IdentifiabilityError`).
        fit_start_pressure: also fit each segment's start pressure (a nuisance parameter, within
            +-START_PRESSURE_RANGE of the measured one). The muscle integrates its air flow, so the
            sensor's noise on the start pressure (0.5 kPa on the bench) would stay in the air mass
            and bias the fit; its uncertainty is profiled out of the fields' intervals.
        delay_periods: (lowest, highest) command delay the search may reach, in whole control
            periods (used when ``fit`` names ``command_delay_periods``).
        progress: called with a line of text after every Jacobian evaluation.

    Returns:
        An :class:`IdentificationResult`.
    """
    started = time.perf_counter()
    if isinstance(recordings, Recording):
        recordings = [recordings]
    recordings = list(recordings)
    if not recordings:
        raise ValueError("identify needs at least one recording")
    first = recordings[0]
    # the median step, to 12 digits (t = k dt carries rounding: 0.0009999999999998899 for 1 ms)
    dt = float(f"{first.dt:.12g}") if isinstance(first, Recording) else 1e-3
    if initial is None:
        initial = PAMParams.bench()
    command_delay_periods = check_delay(command_delay_periods)
    if not isinstance(initial, PAMParams):
        raise TypeError(f"initial must be a pam_gym.PAMParams or None, got {type(initial).__name__}")
    if unidentifiable not in ("warn", "raise"):
        raise ValueError(f"unidentifiable = {unidentifiable!r} must be 'warn' or 'raise'")
    options = dict(segment_seconds=segment_seconds, warmup_seconds=warmup_seconds, weights=weights,
                   start_window=start_window, fd_step=fd_step, max_iterations=max_iterations, tolerance=tolerance,
                   correlation_limit=correlation_limit, rank_tolerance=rank_tolerance, unidentifiable=unidentifiable,
                   fit_start_pressure=fit_start_pressure, progress=progress)
    names = [f.strip() for f in fit.split(",") if f.strip()] if isinstance(fit, str) else list(fit)
    if DELAY_FIELD not in names:
        return _fit_fields(recordings, names, initial, command_delay_periods, **options)
    continuous = [name for name in names if name != DELAY_FIELD]
    if not continuous:
        raise ValueError(f"{DELAY_FIELD} is fitted as a profile beside the other fields: name at least one of "
                         f"{sorted(FIT_BOUNDS)} too")
    lowest, highest = check_delay_periods(delay_periods)
    check_fit(continuous, initial)  # errors about the other fields before any replay

    def fit_at_delay(delay: int) -> IdentificationResult:
        return _fit_fields(recordings, continuous, initial, delay, **{**options, "unidentifiable": "warn"})

    result = profile_delay(fit_at_delay, command_delay_periods, dt, lowest, highest, unidentifiable=unidentifiable,
                           progress=progress)
    return dataclasses.replace(result, seconds=time.perf_counter() - started)


def _fit_fields(recordings: list[Recording], fit, initial: PAMParams, delay_periods: int, *, segment_seconds,
                warmup_seconds, weights, start_window, fd_step, max_iterations, tolerance, correlation_limit,
                rank_tolerance, unidentifiable, fit_start_pressure, progress) -> IdentificationResult:
    """:func:`identify` of continuous fields at the fixed command delay ``delay_periods`` [control periods]."""
    started = time.perf_counter()
    fit = check_fit(fit, initial)
    weights = _check_weights(weights)
    segment_seconds = check_segment_seconds(segment_seconds)
    start_window = check_start_window(start_window)
    warmup_seconds = check_warmup_seconds(warmup_seconds)
    if not (isinstance(fd_step, (int, float)) and 0 < fd_step < 0.1):
        raise ValueError(f"fd_step = {fd_step!r} is outside the allowed range (0, 0.1) (fraction of the field's scale)")
    if not (isinstance(max_iterations, int) and max_iterations >= 1):
        raise ValueError(f"max_iterations = {max_iterations!r} is outside the allowed range [1, inf)")

    tracks = read_tracks(recordings, delay_periods)
    segments = cut_segments(tracks, segment_seconds, start_window, initial.stroke, warmup_seconds)
    engine = BatchReplay(tracks, segments)
    n_p, n_s = len(fit), len(segments)
    n_q = n_s if fit_start_pressure else 0  # nuisance: each segment's start pressure offset
    scale = np.array([FIT_SCALES[name] for name in fit])
    lower = np.concatenate([np.array([FIT_BOUNDS[name][0] for name in fit]) / scale,
                            np.full(n_q, -START_PRESSURE_RANGE / START_PRESSURE_SCALE)])
    upper = np.concatenate([np.array([FIT_BOUNDS[name][1] for name in fit]) / scale,
                            np.full(n_q, START_PRESSURE_RANGE / START_PRESSURE_SCALE)])
    z0 = np.concatenate([np.array([getattr(initial, name) for name in fit]) / scale, np.zeros(n_q)])
    channel_weights = []
    for seg in segments:
        tr = tracks[seg.track]
        channel_weights.append((weights["position"] / tr.sigma[0], weights["pressure"] / tr.sigma[1]))
    use_pressure = weights["pressure"] > 0
    use_position = weights["position"] > 0
    rows = []  # residual rows of each segment
    first = 0
    for j in range(n_s):
        count = (segments[j].stop - segments[j].start) * (int(use_position) + int(use_pressure))
        rows.append(slice(first, first + count))
        first += count

    def candidate(z: np.ndarray) -> PAMParams:
        values = {name: float(v) for name, v in zip(fit, np.clip(z[:n_p], lower[:n_p], upper[:n_p]) * scale)}
        return initial.replace(**values)

    def offsets(z: np.ndarray) -> np.ndarray:
        return z[n_p:] * START_PRESSURE_SCALE if n_q else np.zeros(n_s)

    def residuals(xs, ps, c: int) -> np.ndarray:
        parts = []
        for j in range(n_s):
            xm, pm = engine.measured(j)
            wx, wp = channel_weights[j]
            if use_position:
                parts.append(wx * (xs[j][c] - xm))
            if use_pressure:
                parts.append(wp * (ps[j][c] - pm))
        return np.concatenate(parts)

    counters = {"jac": 0}

    def fun(z):
        xs, ps = engine.run([candidate(z)], offsets(z)[None, :])
        return residuals(xs, ps, 0)

    def jac(z):
        cands, offs, steps = [], [], []
        for i in range(n_p):
            a, b = max(z[i] - fd_step, lower[i]), min(z[i] + fd_step, upper[i])
            za, zb = z.copy(), z.copy()
            za[i], zb[i] = a, b
            cands += [candidate(za), candidate(zb)]
            offs += [offsets(z), offsets(z)]
            steps.append(b - a)
        if n_q:
            # the segments are independent: shifting every start pressure at once gives each
            # segment's column on its own rows (two batch members for all of them)
            h = START_PRESSURE_STEP / START_PRESSURE_SCALE
            cands += [candidate(z), candidate(z)]
            offs += [offsets(z) - h * START_PRESSURE_SCALE, offsets(z) + h * START_PRESSURE_SCALE]
        xs, ps = engine.run(cands, np.array(offs))
        J = np.zeros((rows[-1].stop, n_p + n_q))
        for i in range(n_p):
            J[:, i] = (residuals(xs, ps, 2 * i + 1) - residuals(xs, ps, 2 * i)) / steps[i]
        if n_q:
            d = (residuals(xs, ps, 2 * n_p + 1) - residuals(xs, ps, 2 * n_p)) / (2 * h)
            for j in range(n_s):
                J[rows[j], n_p + j] = d[rows[j]]
        counters["jac"] += 1
        if progress is not None:
            values = ", ".join(f"{name} {v:.5g}" for name, v in zip(fit, z[:n_p] * scale))
            progress(f"iteration {counters['jac']}: {values}")
        if not np.all(np.isfinite(J)):
            raise ValueError("the finite-difference Jacobian is not finite: a perturbed candidate's RK4 step is "
                             f"unstable at {dict(zip(fit, (z[:n_p] * scale).tolist()))}; pass a smaller "
                             "physics_dt in the recording or a larger coulomb_velocity")
        return J

    try:
        check_step_stability(candidate(z0), min(tr.physics_dt for tr in tracks))
    except ValueError as exc:
        raise ValueError(f"the initial parameters cannot be replayed: {exc}") from None
    solution = optimize.least_squares(fun, z0, jac=jac, bounds=(lower, upper), method="trf", x_scale=1.0,
                                      ftol=tolerance, xtol=tolerance, gtol=tolerance, max_nfev=3 * max_iterations)
    z = np.clip(solution.x, lower, upper)
    fitted = candidate(z)
    J = jac(z)
    xs, ps = engine.run([fitted], offsets(z)[None, :])
    r = residuals(xs, ps, 0)
    m = r.size
    dof = max(m - n_p - n_q, 1)
    s2 = float(r @ r) / dof

    # The fields' information with the start pressures profiled out: project the fields' columns
    # onto the complement of the nuisance columns (disjoint rows, so orthogonal to each other).
    J1 = J[:, :n_p].copy()
    for j in range(n_q):
        q = J[:, n_p + j]
        norm2 = float(q @ q)
        if norm2 > 0:
            J1 -= np.outer(q, (q @ J1) / norm2)
    # covariance from that Jacobian at the optimum, through its SVD (pseudo-inverse on a null space)
    _, sv, vt = np.linalg.svd(J1, full_matrices=False)
    rank = int(np.sum(sv > rank_tolerance * sv[0])) if sv.size and sv[0] > 0 else 0
    inv_sv2 = np.where(np.arange(sv.size) < rank, 1.0 / np.where(sv > 0, sv, 1.0) ** 2, 0.0)
    cov_z = s2 * (vt.T * inv_sv2) @ vt
    se_z = np.sqrt(np.maximum(np.diag(cov_z), 0.0))
    null = vt[rank:]  # directions the data do not determine
    undetermined = np.zeros(n_p, dtype=bool)
    for row in null:
        undetermined |= np.abs(row) > 0.1
    se = np.where(undetermined, math.inf, se_z * scale)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov_z / np.outer(se_z, se_z)
    corr = np.where(np.isfinite(corr), corr, np.nan)
    np.fill_diagonal(corr, 1.0)

    messages = []
    if rank < n_p:
        names = [name for name, bad in zip(fit, undetermined) if bad]
        messages.append(f"the Jacobian has rank {rank} < {n_p} fitted fields: the data do not determine "
                        f"{', '.join(names)} (a combination of them leaves the residuals unchanged); fix some "
                        "of them, add an excitation that moves them, or use the pressure channel")
    for i in range(n_p):
        for j in range(i + 1, n_p):
            if not (undetermined[i] or undetermined[j]) and abs(corr[i, j]) > correlation_limit:
                messages.append(f"{fit[i]} and {fit[j]} correlate at {corr[i, j]:+.4f} (above {correlation_limit:g}): "
                                "the data determine a combination of them, not each one; fix one of them")
    for text in messages:
        if unidentifiable == "raise":
            raise IdentifiabilityError(text)
        warnings.warn(text, IdentifiabilityWarning, stacklevel=2)

    values = {name: float(getattr(fitted, name)) for name in fit}
    ses = {name: float(s) for name, s in zip(fit, se)}
    intervals = {name: (values[name] - Z95 * ses[name], values[name] + Z95 * ses[name]) for name in fit}
    fit_quality = []
    for i in range(len(tracks)):
        sim_x = np.concatenate([xs[j][0] for j, seg in enumerate(segments) if seg.track == i])
        sim_p = np.concatenate([ps[j][0] for j, seg in enumerate(segments) if seg.track == i])
        meas = [engine.measured(j) for j, seg in enumerate(segments) if seg.track == i]
        fit_quality.append({"position": nrmse(sim_x, np.concatenate([mx for mx, _ in meas])),
                            "pressure": nrmse(sim_p, np.concatenate([mp for _, mp in meas]))})
    return IdentificationResult(
        params=fitted, initial=initial, command_delay_periods=delay_periods,
        initial_command_delay_periods=delay_periods, fit=fit, values=values, standard_errors=ses, intervals=intervals,
        correlation=corr, singular_values=sv, rank=rank, fit_nrmse=fit_quality, residual_std=math.sqrt(s2),
        warnings=tuple(messages), segment_seconds=segment_seconds, start_window=start_window,
        warmup_seconds=warmup_seconds, weights=weights, start_pressure_offsets=offsets(z).copy(),
        sigma=[tr.sigma for tr in tracks], cost=float(solution.cost), nfev=int(solution.nfev),
        njev=int(solution.njev or 0) + 1, status=int(solution.status), message=str(solution.message),
        seconds=time.perf_counter() - started)


def _check_weights(weights) -> dict[str, float]:
    out = {"position": 1.0, "pressure": 1.0}
    if weights is None:
        return out
    if not isinstance(weights, Mapping):
        raise TypeError(f"weights = {weights!r} must be a dict {{'position': w, 'pressure': w}} or None")
    for key, value in weights.items():
        if key not in out:
            raise ValueError(f"unknown weight {key!r}; the channels are {list(out)}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value >= 0):
            raise ValueError(f"weights[{key!r}] = {value!r} is outside the allowed range [0, inf) (dimensionless)")
        out[key] = float(value)
    if out["position"] == 0 and out["pressure"] == 0:
        raise ValueError("weights: at least one channel needs a positive weight")
    return out

