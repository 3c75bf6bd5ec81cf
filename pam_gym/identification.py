"""System identification: fit ``PAMParams`` fields to recordings by output-error least squares.

:func:`identify` takes one or more :class:`pam_gym.recording.Recording` (an open-loop
excitation such as the APRBS, or closed-loop episodes; simulated or measured on a
bench) and estimates the fields named in ``fit``, holding every other field at
``initial``.

Method
------
* **Output error.** Each recording's applied valve commands (``action_applied``
  [mm^2], shifted by ``initial.command_delay`` in whole control periods, as the
  simulation's delay line does) are replayed through the batched plant
  (:class:`pam_gym.physics.plant.PlantBatch`, at the recording's ``physics_dt``, or
  at most 1 ms where it states none, as a bench's recordings do),
  and the simulated position and gauge pressure are compared with the measured
  ones at every sample.
* **Free run or segments.** By default each recording is one free run from its
  first sample. With ``segment_seconds`` it is cut into segments (in parallel in the
  batch: faster), each started from
  the measured state ``warmup_seconds`` before it (position measured, velocity from a
  local quadratic fit of the measured position, 0 at a stop; pressure measured plus
  ``atmospheric_pressure``; valve spool from the exact first-order lag of the
  commands before it), for recordings where a long free run would drift away. All
  segments of all candidate parameter sets run as members of one batch.
  Each segment's start pressure is fitted too (``fit_start_pressure``, a nuisance
  parameter per segment, profiled out of the fields' intervals): the muscle
  integrates its air flow, so the sensor noise on a start pressure (0.5 kPa on the
  bench, some 6 N on the muscle's 0.013 m^2) would otherwise stay in the air mass
  for seconds and bias the fit. Measured on 30 s of the bench preset's noise
  (``tests/test_identification.py``'s plant): the free run and 5 s segments both hold
  every true value inside its interval with a noise-weighted residual std of 1.00;
  2 s segments leave 1.015 (the start velocity estimated from noisy positions) and
  two fields 2-3 standard errors off. The end stops resynchronise this plant, so a
  free run of the APRBS does not drift: it is the default.
* **Weights.** Residuals are divided by each sensor's noise standard deviation:
  ``position_noise`` [m] and ``pressure_noise`` [Pa] of the recording's
  ``metadata["environment"]["params"]`` when present and positive, else
  :data:`DEFAULT_POSITION_NOISE` (0.01 mm) and :data:`DEFAULT_PRESSURE_NOISE`
  (0.5 kPa), the bench preset's values. ``weights`` scales each channel on top
  (``{"pressure": 0.0}`` drops the pressure sensor).
* **Optimiser.** ``scipy.optimize.least_squares`` with the bounded trust-region
  reflective method (``"trf"``): the problem is a bounded nonlinear least-squares
  problem (every field has a validity range: a dead band in [0, 1), a discharge
  coefficient in (0, 1], non-negative lags and frictions), TRF respects bounds
  without penalties, and it takes a Jacobian we supply. We build that Jacobian by
  central finite differences in one batched replay: the base parameter set and two
  perturbed sets per fitted field are extra batch members, so one compiled pass
  over the data gives every column. Trial steps evaluate the base set alone.
  Fields are scaled by their typical magnitude (:data:`FIT_SCALES`) so that the
  trust region is isotropic.

Uncertainty
-----------
Standard errors come from the **Jacobian at the optimum** (the Gauss-Newton
approximation): ``cov = s^2 (J^T J)^-1`` with ``s^2 = sum(r^2) / (m - p)`` the
residual variance of the weighted fit (m residuals, p fields), so they scale
with the actual misfit rather than trusting the stated noise. The 95 % interval
is ``value +- 1.96 standard error``. It assumes independent residuals and a
locally linear model; it is not a bootstrap.

Identifiability
---------------
The singular values of the scaled Jacobian show which combinations of fields the
data cannot pin down. A rank-deficient Jacobian (a singular value below
``rank_tolerance`` times the largest) or two fitted values correlated above
``correlation_limit`` (0.99) raises :class:`IdentifiabilityWarning` (or
:class:`IdentifiabilityError` with ``unidentifiable="raise"``) naming the fields;
the result lists the messages in ``warnings`` and gives an infinite standard error
to a direction the data do not determine. Example: with the pressure channel
dropped, the mass and the muscle's effective area (``turns``) trade off.

Command delay
-------------
The delay is a whole number of control periods (the simulation's delay line), so it
is not a least-squares variable: with ``command_delay`` in ``fit``, the continuous
fields are fitted at fixed delays, starting at ``initial.command_delay`` and stepping
one period at a time towards a lower cost until the profile turns up (a descent on
the profile, within ``delay_periods``). The delay with the lowest cost is the
estimate; its 95 % interval is the set of delays whose profile likelihood ratio
``(sum r_k^2 - sum r_best^2) / s^2`` stays below chi-squared(1) at 95 % (3.84), the
search extended until it does not. Each visited delay costs one full fit.

Fit quality: NRMSE, the root-mean-square error divided by the range (max - min) of
the measured signal, per channel and recording, on the fitting data (segmented, as
fitted) and, through :meth:`IdentificationResult.nrmse`, on held-out recordings
(by default one free run over the whole recording).
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy import optimize, signal

from pam_gym.physics.params import UNITS, PAMParams
from pam_gym.physics.plant import PlantBatch, check_step_stability
from pam_gym.recording import Recording

__all__ = ["identify", "IdentificationResult", "Prediction", "IdentifiabilityWarning", "IdentifiabilityError",
           "FIT_BOUNDS", "FIT_SCALES", "DEFAULT_POSITION_NOISE", "DEFAULT_PRESSURE_NOISE", "replay", "nrmse"]

#: Position noise [m] assumed when a recording does not state a positive one (the bench preset's).
DEFAULT_POSITION_NOISE = 1.0e-5
#: Pressure noise [Pa] assumed when a recording does not state a positive one (the bench preset's).
DEFAULT_PRESSURE_NOISE = 500.0
#: 97.5 % quantile of the standard normal: the 95 % interval is value +- Z95 standard errors.
Z95 = 1.959963984540054
#: 95 % quantile of chi-squared with one degree of freedom (Z95 squared): the command delay's profile threshold.
CHI2_1_95 = Z95 ** 2
#: Default upper end [control periods] of the command-delay search.
MAX_FITTED_DELAY_PERIODS = 20

#: Fields that can be fitted -> (lower, upper) bounds [SI], from ``PAMParams``' validation ranges.
#: Open ends of those ranges are closed a little inside (``_OPEN``), and the dead band stops at 0.95.
_OPEN = 1e-9
FIT_BOUNDS: dict[str, tuple[float, float]] = {
    "mass": (_OPEN, math.inf),
    "discharge_coefficient": (_OPEN, 1.0),
    "damping": (0.0, math.inf),
    "coulomb_friction": (0.0, math.inf),
    "coulomb_velocity": (_OPEN, math.inf),
    "valve_time_constant": (0.0, math.inf),
    "valve_deadband": (0.0, 0.95),
    "turns": (_OPEN, math.inf),
    "critical_ratio": (_OPEN, 1.0 - _OPEN),
    "temperature": (_OPEN, math.inf),
}
#: Typical magnitude of each fittable field [SI]: the unit of the scaled variables and of the
#: finite-difference step (``fd_step`` times it). A fitted value of order 0 (no lag, no dead band) still
#: has a sensible scale.
FIT_SCALES: dict[str, float] = {
    "mass": 5.0, "discharge_coefficient": 0.3, "damping": 200.0, "coulomb_friction": 2.0,
    "coulomb_velocity": 1e-3, "valve_time_constant": 2e-3, "valve_deadband": 0.08, "turns": 1.25,
    "critical_ratio": 0.5, "temperature": 295.0,
}
_CHANNELS = ("position", "pressure")
#: Largest RK4 step [s] of a replay when the recording states no ``physics_dt`` (the simulation's default).
MAX_REPLAY_STEP = 1e-3
#: Unit [Pa] of the scaled start-pressure corrections, their finite-difference step and their bound.
START_PRESSURE_SCALE = 1000.0
START_PRESSURE_STEP = 1.0
START_PRESSURE_RANGE = 2.0e4


class IdentifiabilityWarning(UserWarning):
    """The data cannot pin down some fitted fields (rank-deficient Jacobian or correlation above the limit)."""


class IdentifiabilityError(ValueError):
    """:class:`IdentifiabilityWarning` as an error (``identify(..., unidentifiable="raise")``)."""


# ---------------------------------------------------------------------------- data preparation


@dataclass(frozen=True)
class _Track:
    """One member of one recording, ready to replay (SI: m, Pa gauge, m^2)."""

    index: int  # recording number, in the order given
    dt: float  # control period [s]
    physics_dt: float  # RK4 step [s]
    x: np.ndarray  # measured position [m], (T+1,)
    p: np.ndarray  # measured gauge pressure [Pa], (T+1,)
    command: np.ndarray  # command at the valve on [t_k, t_k+1) [m^2], (T,), delay applied
    sigma: tuple[float, float]  # noise std of position [m] and pressure [Pa] used as weights
    stated_noise: tuple[float, float]  # the noise the recording states (0: none stated or none)


def _environment_params(rec: Recording) -> dict | None:
    env = rec.metadata.get("environment")
    if not isinstance(env, dict):
        return None
    params = env.get("params")
    if isinstance(params, list):
        member = rec.metadata.get("member", 0)
        params = params[member] if isinstance(member, int) and 0 <= member < len(params) else None
    return params if isinstance(params, dict) else None


def _physics_dt(rec: Recording, dt: float) -> float:
    """The recording's stated integration step, else the control period cut to at most
    :data:`MAX_REPLAY_STEP` (a bench states none; replaying 5 ms periods in one RK4 step
    biased the fitted valve lag by 3 %)."""
    env = rec.metadata.get("environment")
    value = env.get("physics_dt") if isinstance(env, dict) else None
    if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
        value = MAX_REPLAY_STEP
    return dt / max(1, round(dt / value))


def _tracks(recordings: Sequence[Recording], delay_s: float) -> list[_Track]:
    if isinstance(recordings, Recording):
        recordings = [recordings]
    if len(recordings) == 0:
        raise ValueError("identify needs at least one recording")
    tracks = []
    for index, rec in enumerate(recordings):
        if not isinstance(rec, Recording):
            raise TypeError(f"recordings[{index}] must be a pam_gym.recording.Recording, got {type(rec).__name__}")
        for member in range(rec.num_members):
            one = rec if rec.num_members == 1 else rec.member(member)
            dt = float(f"{one.dt:.12g}")  # the median step, without the rounding of t = k dt
            steps = np.diff(one.t)
            if np.max(np.abs(steps - dt)) > 1e-6 * dt:
                raise ValueError(f"recording {index}: the time step varies from {steps.min():g} to {steps.max():g} s; "
                                 "identification replays a fixed control period")
            delay = round(delay_s / dt)
            if abs(delay * dt - delay_s) > 1e-9:
                raise ValueError(f"command_delay = {delay_s:g} s is not a whole number of control periods "
                                 f"dt = {dt:g} s of recording {index}")
            applied = one.action_applied[:-1] * 1e-6  # [m^2]; entry k acts on [t_k, t_k+1)
            command = np.zeros_like(applied)
            if delay < applied.size:
                command[delay:] = applied[:applied.size - delay]
            stated = _environment_params(one) or {}
            noise = tuple(float(stated.get(name) or 0.0) for name in ("position_noise", "pressure_noise"))
            sigma = (noise[0] if noise[0] > 0 else DEFAULT_POSITION_NOISE,
                     noise[1] if noise[1] > 0 else DEFAULT_PRESSURE_NOISE)
            tracks.append(_Track(index, dt, _physics_dt(one, dt), one.position_measured.copy(),
                                 one.pressure_measured.copy(), command, sigma, noise))
    return tracks


def _local_fit(y: np.ndarray, k: int, half: int, dt: float) -> tuple[float, float]:
    """Value and slope at sample k of a least-squares quadratic through samples k-half .. k+half."""
    lo, hi = max(0, k - half), min(y.size - 1, k + half)
    if hi - lo < 2:
        lo, hi = max(0, min(lo, y.size - 3)), min(y.size - 1, max(hi, 2))
    tau = (np.arange(lo, hi + 1) - k) * dt
    c = np.polyfit(tau, y[lo:hi + 1], 2)
    return float(c[2]), float(c[1])


@dataclass(frozen=True)
class _Segment:
    track: int  # index into the track list
    begin: int  # sample the replay starts from (the measured state there)
    start: int  # sample k0 after which residuals count (begin + warm-up)
    stop: int  # last sample k1 it predicts (inclusive)
    x0: float  # start position [m]
    v0: float  # start velocity [m/s]
    p0_gauge: float  # start gauge pressure [Pa]


def _segments(tracks: list[_Track], segment_seconds: float | None, start_window: float,
              stroke: float, warmup_seconds: float = 0.0) -> list[_Segment]:
    segments = []
    for i, tr in enumerate(tracks):
        n = tr.x.size - 1  # control periods
        length = n if segment_seconds is None else max(1, round(segment_seconds / tr.dt))
        starts = list(range(0, n, length))
        if len(starts) > 1 and n - starts[-1] < length // 4:  # a short tail joins the segment before it
            starts.pop()
        half_x = 1 if tr.stated_noise[0] == 0 else max(2, round(start_window / tr.dt))
        half_p = 1 if tr.stated_noise[1] == 0 else max(2, round(start_window / tr.dt))
        warm = round(warmup_seconds / tr.dt)
        for j, k_start in enumerate(starts):
            k1 = starts[j + 1] if j + 1 < len(starts) else n
            k0 = max(0, k_start - warm)
            if k0 == 0:
                # the reset: the recording starts at rest (the environments' start), read as is
                x0, v0, p0 = float(tr.x[0]), 0.0, float(tr.p[0])
            else:
                x0, v0 = _local_fit(tr.x, k0, half_x, tr.dt)
                p0 = float(tr.p[k0]) if half_p == 1 else _local_fit(tr.p, k0, half_p, tr.dt)[0]
            band = 3.0 * tr.sigma[0] if tr.stated_noise[0] > 0 else 1e-12
            v_band = band / (tr.dt * half_x)
            if x0 <= band:  # on or at the lower stop
                x0 = 0.0
                v0 = 0.0 if v0 <= v_band else v0
            elif x0 >= stroke - band:
                x0 = stroke
                v0 = 0.0 if v0 >= -v_band else v0
            segments.append(_Segment(i, k0, k_start, k1, x0, v0, p0))
    return segments


def _spool(command: np.ndarray, tau: float, dt: float) -> np.ndarray:
    """Spool position [m^2] at every control instant from rest: s_k+1 = u_k + (s_k - u_k) exp(-dt / tau)."""
    s = np.zeros(command.size + 1)
    if tau <= 0.0:
        s[1:] = command
        return s
    a = math.exp(-dt / tau)
    s[1:] = signal.lfilter([1.0 - a], [1.0, -a], command)
    return s


# ---------------------------------------------------------------------------- the batched replay


class _Replay:
    """Every segment of every track, simulated for many candidate parameter sets in one batch."""

    def __init__(self, tracks: list[_Track], segments: list[_Segment]) -> None:
        self.tracks, self.segments = tracks, segments
        groups: dict[tuple[float, float], list[int]] = {}
        for j, seg in enumerate(segments):
            tr = tracks[seg.track]
            groups.setdefault((round(tr.dt, 12), round(tr.physics_dt, 12)), []).append(j)
        self.groups = list(groups.items())

    def run(self, candidates: Sequence[PAMParams],
            offsets: np.ndarray | None = None) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Simulated position [m] and gauge pressure [Pa] per segment: lists (one per segment) of (C, L) arrays.

        ``offsets`` (C, segments) [Pa] are added to each segment's start pressure. A candidate whose
        RK4 step would be unstable gives NaN (the optimiser then shrinks its step)."""
        n_c = len(candidates)
        if offsets is None:
            offsets = np.zeros((n_c, len(self.segments)))
        xs: list[np.ndarray] = [np.empty(0)] * len(self.segments)
        ps: list[np.ndarray] = [np.empty(0)] * len(self.segments)
        for (dt, physics_dt), members in self.groups:
            stable = []
            for c in candidates:
                try:
                    check_step_stability(c, physics_dt)
                    stable.append(True)
                except ValueError:
                    stable.append(False)
            runnable = [c if ok else candidates[0] for c, ok in zip(candidates, stable)]
            if not any(stable):
                for j in members:
                    length = self.segments[j].stop - self.segments[j].start
                    xs[j] = np.full((n_c, length), np.nan)
                    ps[j] = np.full((n_c, length), np.nan)
                continue
            x, p = self._run_group(runnable, members, dt, physics_dt, offsets)
            for slot, j in enumerate(members):
                seg = self.segments[j]
                keep = slice(seg.start - seg.begin, seg.stop - seg.begin)  # the warm-up is not compared
                xj, pj = x[:, slot, keep].copy(), p[:, slot, keep].copy()
                for c, ok in enumerate(stable):
                    if not ok:
                        xj[c], pj[c] = np.nan, np.nan
                xs[j], ps[j] = xj, pj
        return xs, ps

    def _run_group(self, candidates, members, dt, physics_dt, offsets):
        n_c, n_s = len(candidates), len(members)
        segs = [self.segments[j] for j in members]
        length = max(s.stop - s.begin for s in segs)
        commands = np.zeros((length, n_c * n_s))  # time-major: row k is one contiguous command vector
        x0 = np.empty(n_c * n_s)
        v0 = np.empty(n_c * n_s)
        p0 = np.empty(n_c * n_s)
        s0 = np.empty(n_c * n_s)
        spools: dict[tuple[int, int], np.ndarray] = {}
        for c, cand in enumerate(candidates):
            for slot, seg in enumerate(segs):
                m = c * n_s + slot
                tr = self.tracks[seg.track]
                key = (c, seg.track)
                if key not in spools:
                    spools[key] = _spool(tr.command, cand.valve_time_constant, dt)
                commands[:seg.stop - seg.begin, m] = tr.command[seg.begin:seg.stop]
                x0[m], v0[m] = seg.x0, seg.v0
                p0[m] = seg.p0_gauge + offsets[c, members[slot]] + cand.atmospheric_pressure
                s0[m] = spools[key][seg.begin]
        plants = PlantBatch([cand for cand in candidates for _ in segs], physics_dt=physics_dt)
        plants.reset(slice(None), x=x0, v=v0, p=p0)
        plants.state[:, 3] = s0  # the spool where the commands before the segment left it
        state = plants.state
        x = np.empty((length, n_c * n_s))
        p = np.empty((length, n_c * n_s))
        for k in range(length):
            plants.step(commands[k], dt)
            x[k] = state[:, 0]
            p[k] = state[:, 2]
        patm = np.repeat([cand.atmospheric_pressure for cand in candidates], n_s)
        p -= patm
        return (x.T.reshape(n_c, n_s, length), p.T.reshape(n_c, n_s, length))

    def measured(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        seg = self.segments[j]
        tr = self.tracks[seg.track]
        return tr.x[seg.start + 1:seg.stop + 1], tr.p[seg.start + 1:seg.stop + 1]


# ---------------------------------------------------------------------------- results


@dataclass(frozen=True)
class Prediction:
    """A replay of a recording: simulated position [m] and gauge pressure [Pa] at the recording's instants."""

    t: np.ndarray  # [s], (T+1,)
    position: np.ndarray  # simulated [m]
    pressure: np.ndarray  # simulated gauge pressure [Pa]
    position_measured: np.ndarray  # [m]
    pressure_measured: np.ndarray  # [Pa gauge]
    segment_starts: np.ndarray  # sample indices where a segment restarts from the measured state

    def nrmse(self) -> dict[str, float]:
        """NRMSE of position and pressure: RMS error over the range of the measured signal."""
        return {"position": nrmse(self.position[1:], self.position_measured[1:]),
                "pressure": nrmse(self.pressure[1:], self.pressure_measured[1:])}


def nrmse(simulated: np.ndarray, measured: np.ndarray) -> float:
    """RMS(simulated - measured) / (max(measured) - min(measured)), dimensionless (inf for a flat signal)."""
    simulated, measured = np.asarray(simulated, dtype=float), np.asarray(measured, dtype=float)
    span = float(np.max(measured) - np.min(measured))
    rms = float(np.sqrt(np.mean((simulated - measured) ** 2)))
    return rms / span if span > 0 else (0.0 if rms == 0 else math.inf)


def replay(recording: Recording, params: PAMParams, *, segment_seconds: float | None = None,
           start_window: float = 0.01, warmup_seconds: float = 0.0) -> list[Prediction]:
    """Replay ``recording``'s applied commands through the plant ``params``, one :class:`Prediction` per member.

    ``segment_seconds=None`` is one free run from the recording's start; a number restarts every
    ``segment_seconds`` from the measured state ``warmup_seconds`` before the segment, as
    :func:`identify` fits.
    """
    tracks = _tracks([recording], params.command_delay)
    segments = _segments(tracks, _check_segment(segment_seconds), _check_window(start_window), params.stroke,
                         _check_warmup(warmup_seconds))
    engine = _Replay(tracks, segments)
    xs, ps = engine.run([params])
    out = []
    for i, tr in enumerate(tracks):
        x = np.empty_like(tr.x)
        p = np.empty_like(tr.p)
        x[0], p[0] = tr.x[0], tr.p[0]
        starts = []
        for j, seg in enumerate(segments):
            if seg.track == i:
                x[seg.start + 1:seg.stop + 1] = xs[j][0]
                p[seg.start + 1:seg.stop + 1] = ps[j][0]
                starts.append(seg.start)
        out.append(Prediction(t=recording.t.copy(), position=x, pressure=p, position_measured=tr.x,
                              pressure_measured=tr.p, segment_starts=np.array(starts)))
    return out


@dataclass(frozen=True)
class IdentificationResult:
    """What :func:`identify` found. Values SI; ``units[name]`` names each field's unit.

    Attributes:
        params: the fitted ``PAMParams`` (the other fields as ``initial``).
        initial: the starting parameters.
        fit: the fitted fields, in order.
        values, standard_errors: per field [its unit]; a standard error is ``inf`` along a
            direction the data do not determine.
        intervals: per field, the 95 % interval ``value +- 1.96 standard error`` (from the
            Jacobian at the optimum; see the module docstring).
        correlation: (p, p) correlation matrix of the fitted values, rows in ``fit`` order.
        singular_values: of the scaled Jacobian at the optimum, largest first.
        rank: numerical rank of that Jacobian.
        fit_nrmse: per recording (in the order given; members of a vector recording in turn),
            ``{"position": ..., "pressure": ...}`` on the fitting data, segmented as fitted.
        residual_std: sqrt(sum(r^2) / (m - p)) of the noise-weighted residuals (about 1 when the
            model explains the data down to the stated noise).
        warnings: the identifiability messages.
        segment_seconds, start_window, warmup_seconds: the segmentation used [s].
        weights: the channel weights used.
        start_pressure_offsets: per segment (recordings in order), the fitted correction [Pa] of
            the start pressure read from the noisy sensor (zeros with ``fit_start_pressure=False``).
        sigma: per recording, the (position [m], pressure [Pa]) noise used as weights.
        cost, nfev, njev, status, message: from ``scipy.optimize.least_squares`` (of the chosen
            delay's fit; nfev and njev summed over the delays tried).
        seconds: wall time of the fit [s].
        delay_profile: when ``command_delay`` is fitted, the least-squares cost at each delay [s]
            the search fitted (empty otherwise). Its standard error is NaN and its correlations
            NaN: it is a profile over whole control periods, not a Jacobian estimate.
    """

    params: PAMParams
    initial: PAMParams
    fit: tuple[str, ...]
    values: dict[str, float]
    standard_errors: dict[str, float]
    intervals: dict[str, tuple[float, float]]
    correlation: np.ndarray
    singular_values: np.ndarray
    rank: int
    fit_nrmse: list[dict[str, float]]
    residual_std: float
    warnings: tuple[str, ...]
    segment_seconds: float | None
    start_window: float
    warmup_seconds: float
    weights: dict[str, float]
    start_pressure_offsets: np.ndarray
    sigma: list[tuple[float, float]]
    cost: float
    nfev: int
    njev: int
    status: int
    message: str
    seconds: float
    units: dict[str, str] = field(default_factory=lambda: {k: UNITS[k] for k in (*FIT_BOUNDS, "command_delay")})
    delay_profile: dict[float, float] = field(default_factory=dict)

    def predict(self, recording: Recording, *, segment_seconds: float | None = None) -> Prediction:
        """The fitted plant replaying ``recording`` (member 0 of a vector recording): one free run by default."""
        return replay(recording, self.params, segment_seconds=segment_seconds, start_window=self.start_window)[0]

    def nrmse(self, recording: Recording, *, segment_seconds: float | None = None) -> dict[str, float]:
        """NRMSE of position and pressure of :meth:`predict` on ``recording`` (a held-out one, say)."""
        return self.predict(recording, segment_seconds=segment_seconds).nrmse()

    def contains(self, params: PAMParams) -> dict[str, bool]:
        """Whether each fitted field of ``params`` (the truth, in a test) lies inside its 95 % interval."""
        return {name: self.intervals[name][0] <= getattr(params, name) <= self.intervals[name][1]
                for name in self.fit}

    def table(self) -> str:
        """The fitted values with standard errors, 95 % intervals and the fit quality, as text."""
        rows = [f"{'field':<22} {'initial':>12} {'fitted':>12} {'std error':>11} {'95 % interval':>27}  unit"]
        for name in self.fit:
            lo, hi = self.intervals[name]
            se = self.standard_errors[name]
            se_text = "profile" if math.isnan(se) else f"{se:.3g}"  # the command delay's
            rows.append(f"{name:<22} {getattr(self.initial, name):>12.6g} {self.values[name]:>12.6g} "
                        f"{se_text:>11} [{lo:>12.6g}, {hi:>12.6g}]  {UNITS[name]}")
        pairs = [(abs(self.correlation[i, j]), self.fit[i], self.fit[j])
                 for i in range(len(self.fit)) for j in range(i + 1, len(self.fit))
                 if np.isfinite(self.correlation[i, j])]
        if pairs:
            rho, a, b = max(pairs)
            rows.append(f"largest correlation: {a} / {b} {self.correlation[self.fit.index(a), self.fit.index(b)]:+.3f}")
        if self.delay_profile:
            profile = ", ".join(f"{1e3 * d:g} ms: {c:.6g}" for d, c in self.delay_profile.items())
            rows.append(f"command delay profile (least-squares cost): {profile}")
        for i, q in enumerate(self.fit_nrmse):
            rows.append(f"fit NRMSE, recording {i}: position {100 * q['position']:.3f} %, "
                        f"pressure {100 * q['pressure']:.3f} %")
        rows.append(f"residual std (noise-weighted) {self.residual_std:.3g}; {self.njev} Jacobians, "
                    f"{self.nfev} evaluations, {self.seconds:.1f} s; {self.message}")
        rows += [f"WARNING: {w}" for w in self.warnings]
        return "\n".join(rows)

    def plot(self, recording: Recording, path, *, segment_seconds: float | None = None):
        """Measured against simulated position and pressure (the paper's Fig. 3), written to ``path``.

        Needs matplotlib (the ``plot`` extra); returns the path."""
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        pred = self.predict(recording, segment_seconds=segment_seconds)
        q = pred.nrmse()
        fig, (ax_x, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(9, 6))
        ax_x.plot(pred.t, 1e3 * pred.position_measured, lw=0.8, label="measured")
        ax_x.plot(pred.t, 1e3 * pred.position, lw=0.8, ls="--", label="simulated (fitted plant)")
        ax_x.set_ylabel("position [mm]")
        ax_x.set_title(f"position NRMSE {100 * q['position']:.2f} %, pressure NRMSE {100 * q['pressure']:.2f} %")
        ax_x.legend(loc="upper right")
        ax_p.plot(pred.t, 1e-5 * pred.pressure_measured, lw=0.8, label="measured")
        ax_p.plot(pred.t, 1e-5 * pred.pressure, lw=0.8, ls="--", label="simulated (fitted plant)")
        ax_p.set_ylabel("gauge pressure [bar]")
        ax_p.set_xlabel("time [s]")
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)
        return path


# ---------------------------------------------------------------------------- checks


def _check_delay_periods(delay_periods) -> tuple[int, int]:
    try:
        lowest, highest = delay_periods
    except (TypeError, ValueError):
        raise ValueError(f"delay_periods = {delay_periods!r} must be a pair (lowest, highest) of whole control "
                         "periods") from None
    for value in (lowest, highest):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"delay_periods = {delay_periods!r}: {value!r} is outside the allowed range [0, inf) "
                             "(whole control periods)")
    if lowest > highest:
        raise ValueError(f"delay_periods = {delay_periods!r}: the lowest exceeds the highest")
    return int(lowest), int(highest)


def _check_segment(segment_seconds):
    if segment_seconds is None:
        return None
    if isinstance(segment_seconds, bool) or not isinstance(segment_seconds, (int, float)) or \
            not (math.isfinite(segment_seconds) and segment_seconds > 0):
        raise ValueError(f"segment_seconds = {segment_seconds!r} s is outside the allowed range (0, inf) s "
                         "(or None for one free run)")
    return float(segment_seconds)


def _check_warmup(warmup_seconds):
    if isinstance(warmup_seconds, bool) or not isinstance(warmup_seconds, (int, float)) or \
            not (math.isfinite(warmup_seconds) and warmup_seconds >= 0):
        raise ValueError(f"warmup_seconds = {warmup_seconds!r} s is outside the allowed range [0, inf) s")
    return float(warmup_seconds)


def _check_window(start_window):
    if isinstance(start_window, bool) or not isinstance(start_window, (int, float)) or \
            not (math.isfinite(start_window) and 0 < start_window <= 1.0):
        raise ValueError(f"start_window = {start_window!r} s is outside the allowed range (0, 1] s")
    return float(start_window)


def _check_fit(fit, initial: PAMParams) -> tuple[str, ...]:
    if isinstance(fit, str):
        fit = [f.strip() for f in fit.split(",") if f.strip()]
    fit = tuple(fit)
    if not fit:
        raise ValueError(f"fit names no field; fittable fields: {sorted(FIT_BOUNDS)}")
    for name in fit:
        if name not in FIT_BOUNDS:
            raise ValueError(f"cannot fit {name!r}; fittable fields: {sorted(FIT_BOUNDS)}, and command_delay "
                             "beside them")
    if len(set(fit)) != len(fit):
        raise ValueError(f"fit = {list(fit)} names a field twice")
    for name in fit:
        lo, hi = FIT_BOUNDS[name]
        value = getattr(initial, name)
        if not lo <= value <= hi:
            raise ValueError(f"initial {name} = {value:g} {UNITS[name]} is outside the fitting range "
                             f"[{lo:g}, {hi:g}] {UNITS[name]}")
    return fit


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


# ---------------------------------------------------------------------------- identify


def identify(recordings: Recording | Sequence[Recording], fit: Sequence[str] | str,
             initial: PAMParams | None = None, *, segment_seconds: float | None = None,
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
            ``command_delay`` beside at least one of them (a profile over whole control periods:
            see "Command delay" in the module docstring).
        initial: the start of the fit and the value of every other field; its ``command_delay``
            shifts the replayed commands (and starts the delay search when it is fitted). Default:
            ``PAMParams.bench(control_period=dt)`` of the first recording (the bench preset: lag,
            dead band, friction, one period of delay).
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
            periods (used when ``fit`` names ``command_delay``).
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
        initial = PAMParams.bench(control_period=dt)
    if not isinstance(initial, PAMParams):
        raise TypeError(f"initial must be a pam_gym.PAMParams or None, got {type(initial).__name__}")
    options = dict(segment_seconds=segment_seconds, warmup_seconds=warmup_seconds, weights=weights,
                   start_window=start_window, fd_step=fd_step, max_iterations=max_iterations, tolerance=tolerance,
                   correlation_limit=correlation_limit, rank_tolerance=rank_tolerance, unidentifiable=unidentifiable,
                   fit_start_pressure=fit_start_pressure, progress=progress)
    names = [f.strip() for f in fit.split(",") if f.strip()] if isinstance(fit, str) else list(fit)
    if "command_delay" not in names:
        return _identify_fields(recordings, names, initial, **options)
    continuous = [name for name in names if name != "command_delay"]
    if not continuous:
        raise ValueError("command_delay is fitted as a profile beside the other fields: name at least one of "
                         f"{sorted(FIT_BOUNDS)} too")
    lowest, highest = _check_delay_periods(delay_periods)
    _check_fit(continuous, initial)  # errors about the other fields before any replay
    result = _profile_delay(recordings, continuous, initial, dt, lowest, highest, options)
    return dataclasses.replace(result, seconds=time.perf_counter() - started)


def _profile_delay(recordings, continuous, initial: PAMParams, dt: float, lowest: int, highest: int,
                   options: dict) -> IdentificationResult:
    """The continuous fit at each whole-period delay the search visits; the best one with the delay's interval."""
    fits: dict[int, IdentificationResult] = {}

    def fit_at(k: int) -> IdentificationResult:
        if k not in fits:
            if options["progress"] is not None:
                options["progress"](f"command delay {k} control periods ({1e3 * k * dt:g} ms)")
            with warnings.catch_warnings():
                # each delay's fit warns on its own; only the chosen one's warnings are kept and re-issued
                warnings.simplefilter("ignore", IdentifiabilityWarning)
                fits[k] = _identify_fields(recordings, continuous, initial.replace(command_delay=k * dt),
                                           **{**options, "unidentifiable": "warn"})
        return fits[k]

    # descend from the initial delay to the neighbouring minimum of the profile
    best = min(max(round(initial.command_delay / dt), lowest), highest)
    while True:
        neighbours = [k for k in (best - 1, best + 1) if lowest <= k <= highest]
        better = min(neighbours, key=lambda k: fit_at(k).cost, default=best)
        if fit_at(better).cost >= fit_at(best).cost:
            break
        best = better
    chosen = fit_at(best)
    s2 = chosen.residual_std ** 2
    # profile likelihood: a delay is inside the 95 % interval while 2 (cost_k - cost_best) / s^2 < chi2(1, 0.95)
    inside = [best]
    for step in (-1, 1):
        k = best + step
        while lowest <= k <= highest and 2.0 * (fit_at(k).cost - chosen.cost) / s2 < CHI2_1_95:
            inside.append(k)
            k += step
    for text in chosen.warnings:
        if options["unidentifiable"] == "raise":
            raise IdentifiabilityError(text)
        warnings.warn(text, IdentifiabilityWarning, stacklevel=3)
    p = len(chosen.fit)
    correlation = np.full((p + 1, p + 1), np.nan)
    correlation[:p, :p] = chosen.correlation
    correlation[p, p] = 1.0
    delay = best * dt
    return dataclasses.replace(
        chosen, initial=initial, fit=chosen.fit + ("command_delay",), values={**chosen.values, "command_delay": delay},
        standard_errors={**chosen.standard_errors, "command_delay": math.nan},
        intervals={**chosen.intervals, "command_delay": (min(inside) * dt, max(inside) * dt)},
        correlation=correlation, delay_profile={k * dt: fits[k].cost for k in sorted(fits)},
        nfev=sum(f.nfev for f in fits.values()), njev=sum(f.njev for f in fits.values()))


def _identify_fields(recordings: list[Recording], fit, initial: PAMParams, *, segment_seconds, warmup_seconds, weights,
                     start_window, fd_step, max_iterations, tolerance, correlation_limit, rank_tolerance,
                     unidentifiable, fit_start_pressure, progress) -> IdentificationResult:
    """:func:`identify` of continuous fields at the fixed ``initial.command_delay``."""
    started = time.perf_counter()
    fit = _check_fit(fit, initial)
    weights = _check_weights(weights)
    segment_seconds = _check_segment(segment_seconds)
    start_window = _check_window(start_window)
    warmup_seconds = _check_warmup(warmup_seconds)
    if unidentifiable not in ("warn", "raise"):
        raise ValueError(f"unidentifiable = {unidentifiable!r} must be 'warn' or 'raise'")
    if not (isinstance(fd_step, (int, float)) and 0 < fd_step < 0.1):
        raise ValueError(f"fd_step = {fd_step!r} is outside the allowed range (0, 0.1) (fraction of the field's scale)")
    if not (isinstance(max_iterations, int) and max_iterations >= 1):
        raise ValueError(f"max_iterations = {max_iterations!r} is outside the allowed range [1, inf)")

    tracks = _tracks(recordings, initial.command_delay)
    segments = _segments(tracks, segment_seconds, start_window, initial.stroke, warmup_seconds)
    engine = _Replay(tracks, segments)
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
    for i, tr in enumerate(tracks):
        sim_x = np.concatenate([xs[j][0] for j, seg in enumerate(segments) if seg.track == i])
        sim_p = np.concatenate([ps[j][0] for j, seg in enumerate(segments) if seg.track == i])
        meas = [engine.measured(j) for j, seg in enumerate(segments) if seg.track == i]
        fit_quality.append({"position": nrmse(sim_x, np.concatenate([mx for mx, _ in meas])),
                            "pressure": nrmse(sim_p, np.concatenate([mp for _, mp in meas]))})
    return IdentificationResult(
        params=fitted, initial=initial, fit=fit, values=values, standard_errors=ses, intervals=intervals,
        correlation=corr, singular_values=sv, rank=rank, fit_nrmse=fit_quality, residual_std=math.sqrt(s2),
        warnings=tuple(messages), segment_seconds=segment_seconds, start_window=start_window,
        warmup_seconds=warmup_seconds, weights=weights, start_pressure_offsets=offsets(z).copy(),
        sigma=[tr.sigma for tr in tracks], cost=float(solution.cost), nfev=int(solution.nfev),
        njev=int(solution.njev or 0) + 1, status=int(solution.status), message=str(solution.message),
        seconds=time.perf_counter() - started)
