"""The recordings as identification reads them: checked, and cut into tracks and segments (SI: m, Pa gauge, m^2).

A track is one member of one recording with the command that reached the valve (the recorded
opening, past the dead band when the recording environment jumped it, through the command delay
of a whole number of its control periods).
A segment is the stretch of a track one replay predicts, from the measured state at its start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from pam_gym.hardware.calibration import Calibration
from pam_gym.physics import valve
from pam_gym.recording import Recording
from pam_gym.task import Sensing

#: Position noise [m] assumed when a recording does not state a positive one (the bench's, ``Sensing.bench()``).
DEFAULT_POSITION_NOISE = Sensing.bench().position_noise
#: Pressure noise [Pa] assumed when a recording does not state a positive one (the bench's).
DEFAULT_PRESSURE_NOISE = Sensing.bench().pressure_noise
#: Command delay [control periods] replayed when none is given (the bench's: the DAQ writes the
#: command computed from the previous sample).
DEFAULT_DELAY_PERIODS = Sensing.bench().command_delay_periods
#: Largest RK4 step [s] of a replay when the recording states no ``physics_dt`` (the simulation's default).
MAX_REPLAY_STEP = 1e-3
#: The channels a replay reads: the commands it plays and the sensors it is compared with.
REPLAYED_CHANNELS = ("action_applied", "position_measured", "pressure_measured")


@dataclass(frozen=True)
class Track:
    """One member of one recording, ready to replay (SI: m, Pa gauge, m^2)."""

    index: int  # recording number, in the order given
    dt: float  # control period [s]
    physics_dt: float  # RK4 step [s]
    x: np.ndarray  # measured position [m], (T+1,)
    p: np.ndarray  # measured gauge pressure [Pa], (T+1,)
    command: np.ndarray  # spool command at the valve on [t_k, t_k+1) [m^2], (T,), delay applied
    sigma: tuple[float, float]  # noise std of position [m] and pressure [Pa] used as weights
    stated_noise: tuple[float, float]  # the noise the recording states (0: none stated or none)


def _environment(rec: Recording) -> dict:
    env = rec.metadata.get("environment")
    return env if isinstance(env, dict) else {}


def _environment_member(rec: Recording, key: str) -> dict | None:
    """The environment's ``key`` entry (``"params"``, ``"sensing"``) for the recording's member."""
    value = _environment(rec).get(key)
    if isinstance(value, list):
        member = rec.metadata.get("member", 0)
        value = value[member] if isinstance(member, int) and 0 <= member < len(value) else None
    return value if isinstance(value, dict) else None


def _environment_params(rec: Recording) -> dict | None:
    return _environment_member(rec, "params")


def stated_noise(rec: Recording) -> tuple[float, float]:
    """The (position [m], pressure [Pa]) noise std the recording states, 0 where it states none: its
    environment's ``sensing``, or the params of a recording made when the plant carried the noise."""
    stated = _environment_member(rec, "sensing") or _environment_params(rec) or {}
    return tuple(float(stated.get(name) or 0.0) for name in ("position_noise", "pressure_noise"))


def _physics_dt(rec: Recording, dt: float) -> float:
    """The recording's stated integration step, else the control period cut to at most
    :data:`MAX_REPLAY_STEP` (a bench states none, and one RK4 step over its control period biases the fit)."""
    value = _environment(rec).get("physics_dt")
    if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
        value = MAX_REPLAY_STEP
    return dt / max(1, round(dt / value))


def _jumped_deadband(rec: Recording, what: str) -> tuple[float, float, float] | None:
    """The dead band the recording environment jumped: (fill side [m^2], vent side [m^2], full opening
    [m^2]), or None where it passed the opening through (``compensate_deadband`` false or not stated).

    A bench jumps it in volts with its calibration's dead band; a simulation with its plant's own."""
    env = _environment(rec)
    if not env.get("compensate_deadband", False):
        return None
    if "calibration" in env:
        cal = Calibration.from_json(env["calibration"], f"{what}'s calibration")
        area = cal.valve_limit_mm2 * 1e-6
        return (cal.deadband_fill_v / cal.full_scale_v * area, cal.deadband_vent_v / cal.full_scale_v * area, area)
    stated = _environment_params(rec) or {}
    deadband, area = stated.get("valve_deadband"), stated.get("max_valve_area")
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in (deadband, area)):
        raise ValueError(f"{what} was recorded with compensate_deadband=True but states neither the calibration "
                         "nor the params' valve_deadband and max_valve_area, so its valve command is unknown")
    band = deadband * area  # as the plant's row holds it
    return band, band, area


def _spool_command(opening: np.ndarray, jumped: tuple[float, float, float] | None) -> np.ndarray:
    """The spool command [m^2] for each recorded opening [m^2]: the opening itself, or past the jumped dead band."""
    if jumped is None:
        return opening
    fill, vent, area = jumped
    return np.array([valve.deadband_jump(a, fill if a > 0.0 else vent, area) for a in opening.tolist()])


def check_finite(rec: Recording, what: str) -> None:
    """``ValueError`` naming ``what`` (the recording), the channel and the first bad sample unless every
    channel identification replays is finite in every member."""
    for name in REPLAYED_CHANNELS:
        values = np.atleast_2d(getattr(rec, name))  # (members, samples)
        bad = np.argwhere(~np.isfinite(values))
        if bad.size:
            member, k = (int(i) for i in bad[0])
            where = f" member {member}" if values.shape[0] > 1 else ""
            raise ValueError(f"{what}: channel {name}{where} has {len(bad)} non-finite sample(s), the first "
                             f"{float(values[member, k])!r} at t = {float(rec.t[k]):g} s (sample {k}); "
                             "identification replays finite recordings only")


def read_tracks(recordings: Sequence[Recording], delay_periods: int) -> list[Track]:
    """Every member of ``recordings``, checked, with its commands delayed by ``delay_periods`` of its control
    periods."""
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
            what = f"recording {index}" + (f" member {member}" if rec.num_members > 1 else "")
            check_finite(one, what)
            if one.disturbance is not None and np.any(one.disturbance != 0.0):
                raise ValueError(f"{what} was recorded under an external force (its disturbance channel reaches "
                                 f"{np.max(np.abs(one.disturbance)):g} N; allowed: 0 N): the replay plays the valve "
                                 "commands only and would fit the force into the plant")
            dt = float(f"{one.dt:.12g}")  # the median step, without the rounding of t = k dt
            steps = np.diff(one.t)
            if np.max(np.abs(steps - dt)) > 1e-6 * dt:
                raise ValueError(f"recording {index}: the time step varies from {steps.min():g} to {steps.max():g} s; "
                                 "identification replays a fixed control period")
            delay = delay_periods
            # [m^2]; entry k acts on [t_k, t_k+1)
            spool = _spool_command(one.action_applied[:-1] * 1e-6, _jumped_deadband(one, what))
            command = np.zeros_like(spool)
            if delay < spool.size:
                command[delay:] = spool[:spool.size - delay]
            noise = stated_noise(one)
            sigma = (noise[0] if noise[0] > 0 else DEFAULT_POSITION_NOISE,
                     noise[1] if noise[1] > 0 else DEFAULT_PRESSURE_NOISE)
            tracks.append(Track(index, dt, _physics_dt(one, dt), one.position_measured.copy(),
                                one.pressure_measured.copy(), command, sigma, noise))
    return tracks


def check_delay(command_delay_periods) -> int:
    """The command delay [control periods] to replay, by the rule of :class:`~pam_gym.task.Sensing`."""
    try:
        return Sensing(command_delay_periods=command_delay_periods).command_delay_periods
    except (TypeError, ValueError) as exc:
        raise type(exc)(str(exc).replace("Sensing.", "", 1)) from None


def _local_fit(y: np.ndarray, k: int, half: int, dt: float) -> tuple[float, float]:
    """Value and slope at sample k of a least-squares quadratic through samples k-half .. k+half."""
    lo, hi = max(0, k - half), min(y.size - 1, k + half)
    if hi - lo < 2:
        lo, hi = max(0, min(lo, y.size - 3)), min(y.size - 1, max(hi, 2))
    tau = (np.arange(lo, hi + 1) - k) * dt
    c = np.polyfit(tau, y[lo:hi + 1], 2)
    return float(c[2]), float(c[1])


@dataclass(frozen=True)
class Segment:
    """A stretch of one track that a replay predicts from the measured state at ``begin``."""

    track: int  # index into the track list
    begin: int  # sample the replay starts from (the measured state there)
    start: int  # sample k0 after which residuals count (begin + warm-up)
    stop: int  # last sample k1 it predicts (inclusive)
    x0: float  # start position [m]
    v0: float  # start velocity [m/s]
    p0_gauge: float  # start gauge pressure [Pa]


def cut_segments(tracks: list[Track], segment_seconds: float | None, start_window: float,
                 stroke: float, warmup_seconds: float = 0.0) -> list[Segment]:
    """The tracks cut every ``segment_seconds`` [s] (None: one free run each), each segment's start state
    estimated from the measurements ``warmup_seconds`` [s] before it (a quadratic over ``start_window`` [s])."""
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
            segments.append(Segment(i, k0, k_start, k1, x0, v0, p0))
    return segments


def check_segment_seconds(segment_seconds) -> float | None:
    if segment_seconds is None:
        return None
    if isinstance(segment_seconds, bool) or not isinstance(segment_seconds, (int, float)) or \
            not (math.isfinite(segment_seconds) and segment_seconds > 0):
        raise ValueError(f"segment_seconds = {segment_seconds!r} s is outside the allowed range (0, inf) s "
                         "(or None for one free run)")
    return float(segment_seconds)


def check_warmup_seconds(warmup_seconds) -> float:
    if isinstance(warmup_seconds, bool) or not isinstance(warmup_seconds, (int, float)) or \
            not (math.isfinite(warmup_seconds) and warmup_seconds >= 0):
        raise ValueError(f"warmup_seconds = {warmup_seconds!r} s is outside the allowed range [0, inf) s")
    return float(warmup_seconds)


def check_start_window(start_window) -> float:
    if isinstance(start_window, bool) or not isinstance(start_window, (int, float)) or \
            not (math.isfinite(start_window) and 0 < start_window <= 1.0):
        raise ValueError(f"start_window = {start_window!r} s is outside the allowed range (0, 1] s")
    return float(start_window)
