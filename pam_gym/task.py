"""The PAM position task, what both environments are: spaces, observation, reward, the loop's sensing, argument rules.

``PAMPosition-v0`` (through the compiled step of :mod:`pam_gym.simulation`) and
``PAMPositionHardware-v0`` both call what is here, so a policy written against
the simulation sees the same encoding, reward and refusals on the bench.

Observation (float32, shape (8,)); every entry is a physical quantity divided
by a fixed scale so that an agent sees values of order one:

===  ========================  ===========================  ==========  =========
idx  name                      quantity                     SI unit     scale
===  ========================  ===========================  ==========  =========
0    position                  measured contraction x       m           0.1 m
1    velocity                  velocity estimate dx/dt      m/s         0.1 m/s
2    pressure                  measured gauge pressure      Pa          1e5 Pa
3    reference                 r(t)                         m           0.1 m
4    reference_velocity        dr/dt                        m/s         0.1 m/s
5    reference_acceleration    d2r/dt2                      m/s^2       1 m/s^2
6    error                     r - measured x               m           0.01 m
7    previous_action           last applied valve opening   m^2         6.28e-6 m^2
===  ========================  ===========================  ==========  =========

So ``position`` is in units of 100 mm, ``pressure`` in bar gauge, ``error`` in
cm and ``previous_action`` as a fraction of the paper's 6.28 mm^2 limit
(:data:`pam_gym.physics.params.PAPER_MAX_VALVE_AREA`). The scales are constants
(not derived from the plant parameters), so a policy sees the same encoding on
every plant. Decode with :meth:`ObservationLayout.si`.

Action: ``Box(-A_max, A_max, (1,), float32)`` in mm^2 of signed valve opening
(A_max = 6.28 mm^2 by default); > 0 fills from the supply, < 0 vents.

The observation (:func:`observe`) and the reward (:func:`tracking_reward`) are
numba functions: the simulation's compiled step inlines them, the hardware env
calls them from Python, so both compute the same numbers by the same code.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

import numba
import numpy as np
from gymnasium import spaces

from pam_gym.physics.params import LEGACY_SENSING_FIELDS, PAPER_MAX_VALVE_AREA, PAMParams
from pam_gym.signals.disturbances import Disturbance, as_disturbance
from pam_gym.signals.named import named_reference
from pam_gym.signals.references import RandomReference, Reference

__all__ = ["ObservationLayout", "OBSERVATION", "VELOCITY_LIMIT", "ACCELERATION_LIMIT", "M2_PER_MM2",
           "observation_bounds", "observation_space", "action_space", "observe", "TrackingReward",
           "tracking_reward", "check_action", "action_error", "episode_steps", "MAX_VELOCITY_FILTER",
           "check_velocity_filter", "velocity_alpha", "check_reward", "check_flag", "check_range",
           "resolve_reference", "as_real", "short_repr", "Sensing", "check_sensing", "per_member", "MAX_DELAY_STEPS",
           "MAX_POSITION_NOISE", "MAX_PRESSURE_NOISE", "check_disturbances", "check_start_state"]

M2_PER_MM2 = 1e-6
#: The paper's valve limit in mm^2: the scale of the reward's action change.
_PAPER_MAX_VALVE_AREA_MM2 = PAPER_MAX_VALVE_AREA / M2_PER_MM2


# ---------------------------------------------------------------------------- arguments
def as_real(name: str, value, unit: str) -> float:
    """``value`` as a float: any real number, numpy scalars included (not bool); else ``TypeError``.

    A float32 (or float16) is read as its shortest decimal, the number it was
    meant to be: ``np.float32(0.001)`` is 0.001, not 0.0010000000475."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} = {short_repr(value)} must be a real number in {unit}, got {type(value).__name__}")
    if isinstance(value, np.floating) and value.itemsize < 8:
        return float(str(value))
    return float(value)


def short_repr(value) -> str:
    """``repr(value)``, cut to 80 characters (for error messages)."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def check_flag(name: str, value) -> bool:
    """``value`` as a bool (Python's or numpy's), else ``TypeError`` naming it."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} = {short_repr(value)} must be True or False")
    return bool(value)


def check_range(name: str, value, low: float, high: float, unit: str, open_low: bool = False,
                what: str | None = None) -> tuple[float, float] | None:
    """A pair (lo, hi) with ``low <= lo <= hi <= high`` (``low < lo`` if ``open_low``), or None."""
    if value is None:
        return None
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise TypeError(f"{name} = {short_repr(value)} must be a pair (low, high) in {unit} or None") from None
    lo, hi = as_real(f"{name}[0]", lo, unit), as_real(f"{name}[1]", hi, unit)
    if not ((lo > low if open_low else lo >= low) and lo <= hi <= high and math.isfinite(hi)):
        upper = "" if high == math.inf else f" <= {high:g}"
        where = f" ({what})" if what else ""
        raise ValueError(f"{name} = {value!r} {unit} is outside the allowed range: need "
                         f"{low:g} {'<' if open_low else '<='} low <= high{upper} {unit}{where}")
    return lo, hi


def check_start_state(state, params, where: str = "state") -> tuple[float, float, float]:
    """A start state ``(x [m], v [m/s], P [Pa abs])`` of the plant ``params``, as floats; ``ValueError``
    naming ``where``, the entry and its allowed range otherwise."""
    try:
        x, v, p = (float(s) for s in state)
    except (TypeError, ValueError):
        raise ValueError(f"{where} = {state!r} must be (x [m], v [m/s], P [Pa abs])") from None
    if not (0.0 <= x <= params.stroke):
        raise ValueError(f"{where} x = {x!r} m is outside the stroke [0, {params.stroke:g}] m")
    if not math.isfinite(v) or abs(v) > 10.0:
        raise ValueError(f"{where} v = {v!r} m/s is outside the allowed range [-10, 10] m/s")
    if not (0.5 * params.atmospheric_pressure <= p <= params.supply_pressure):
        raise ValueError(f"{where} P = {p!r} Pa is outside the allowed range "
                         f"[{0.5 * params.atmospheric_pressure:g}, {params.supply_pressure:g}] Pa absolute")
    return x, v, p


def episode_steps(episode_seconds, dt: float) -> int:
    """The episode's length in control periods: ``round(episode_seconds / dt)``, at least one."""
    episode_seconds = as_real("episode_seconds", episode_seconds, "s")
    if not (math.isfinite(episode_seconds) and episode_seconds > 0):
        raise ValueError(f"episode_seconds = {episode_seconds!r} s is outside the allowed range (0, inf) s")
    steps = round(episode_seconds / dt)
    if steps < 1:
        raise ValueError(f"episode_seconds = {episode_seconds!r} s is shorter than one control period dt = {dt!r} s")
    return int(steps)


#: [s] the longest time constant of the velocity estimate's low-pass: a longer one no longer
#: estimates a velocity.
MAX_VELOCITY_FILTER = 1.0


def check_velocity_filter(velocity_filter) -> float:
    """The velocity estimate's time constant [s], in [0, :data:`MAX_VELOCITY_FILTER`] (0: none)."""
    value = as_real("velocity_filter", velocity_filter, "s")
    if not (0.0 <= value <= MAX_VELOCITY_FILTER):
        raise ValueError(f"velocity_filter = {value!r} s is outside the allowed range "
                         f"[0, {MAX_VELOCITY_FILTER:g}] s (a time constant, 0 for none; a cutoff "
                         "frequency f_c [Hz] is the time constant 1 / (2 pi f_c))")
    return value


def velocity_alpha(velocity_filter: float, period: float) -> float:
    """The low-pass's coefficient over one period: ``v = alpha v + (1 - alpha) dx / period``."""
    return velocity_filter / (velocity_filter + period)


def resolve_reference(reference: str | Reference | RandomReference, params: PAMParams) -> Reference | RandomReference:
    """A reference object from a built-in name or an object (checked against the stroke)."""
    if isinstance(reference, str):
        return named_reference(reference, params)
    if isinstance(reference, RandomReference):
        return reference
    if not isinstance(reference, Reference):
        raise TypeError(f"reference must be a name, a pam_gym.signals.references.Reference or a RandomReference, "
                        f"got {reference!r}")
    low, high = reference.bounds()
    if low < 0.0 or high > params.stroke:
        raise ValueError(f"reference {reference!r} spans [{low * 1e3:g}, {high * 1e3:g}] mm, outside the "
                         f"stroke [0, {params.stroke * 1e3:g}] mm")
    return reference


# ---------------------------------------------------------------------------- the loop
#: [control periods] the longest command delay: the delay line's length (80 kB a member, 1 s at 10 kHz).
MAX_DELAY_STEPS = 10_000
#: [m] the largest position noise std, 1 % of the default stroke.
MAX_POSITION_NOISE = 1.0e-3
#: [Pa] the largest pressure noise std, 0.1 bar.
MAX_PRESSURE_NOISE = 1.0e4


@dataclass(frozen=True)
class Sensing:
    """What the control loop puts between the controller and the plant: the command delay and the sensor noise.

    These belong to the loop, not to the plant (:class:`~pam_gym.physics.params.PAMParams`): the
    delay counts control periods, so a user gives the control period once (``dt`` of the
    environment) and the delay follows it.

    Fields:
        command_delay_periods: the valve receives the command of this many control periods ago
            (valve closed before the first one), 0 to :data:`MAX_DELAY_STEPS` (the delay line).
        position_noise: std [m] of the Gaussian noise on the measured position, 0 to 1 mm.
        pressure_noise: std [Pa] of the Gaussian noise on the measured gauge pressure, 0 to 10 kPa.

    The noise limits lie far beyond the bench (0.01 mm, 0.5 kPa; :meth:`bench`): a larger value
    is almost surely a unit slip (mm for m); they also keep the noisy measurements well inside
    the observation bounds. Presets: :meth:`ideal` (the default, nothing added) and :meth:`bench`.
    """

    command_delay_periods: int = 0
    position_noise: float = 0.0
    pressure_noise: float = 0.0

    def __post_init__(self) -> None:
        periods = self.command_delay_periods
        if isinstance(periods, (bool, np.bool_)) or not isinstance(periods, (int, np.integer)):
            raise TypeError(f"Sensing.command_delay_periods = {short_repr(periods)} must be a whole number of "
                            f"control periods, got {type(periods).__name__}")
        if not 0 <= periods <= MAX_DELAY_STEPS:
            raise ValueError(f"Sensing.command_delay_periods = {periods} is outside the allowed range "
                             f"[0, {MAX_DELAY_STEPS}] control periods (the delay line's length)")
        object.__setattr__(self, "command_delay_periods", int(periods))
        for name, high, unit in (("position_noise", MAX_POSITION_NOISE, "m"),
                                 ("pressure_noise", MAX_PRESSURE_NOISE, "Pa")):
            value = as_real(f"Sensing.{name}", getattr(self, name), unit)
            if not 0.0 <= value <= high:
                raise ValueError(f"Sensing.{name} = {value:g} is outside the allowed range [0, {high:g}] {unit}")
            object.__setattr__(self, name, value)

    @classmethod
    def ideal(cls) -> "Sensing":
        """No delay, no noise: the controller acts on the plant's true outputs at once."""
        return cls()

    @classmethod
    def bench(cls) -> "Sensing":
        """The paper's bench, each value with its basis:

        * ``command_delay_periods = 1``: the DAQ writes the command computed from the previous
          sample (one period of transport delay, whatever the period).
        * ``position_noise = 0.01 mm``: the resolution of the paper's Opkon linear potentiometer
          (Section 2). A 16-bit DAQ on +-10 V with a 10 V excitation over the 100 mm stroke
          resolves 20 V / 2^16 = 0.31 mV = 3 um, a third of that, so quantisation is not
          modelled separately here (the emulated bench quantises at the voltage level).
        * ``pressure_noise = 0.5 kPa``: the WIKA ECO-1 transmitter's 4-20 mA through 250 ohm gives
          1-5 V for its span (0-10 bar); 2 mV rms of loop and DAQ noise is 500 Pa. Its accuracy
          class (about 0.5 % of span) is a calibration offset, not noise. The 16-bit step,
          0.3 mV = 76 Pa, is far below.
        """
        return cls(command_delay_periods=1, position_noise=1.0e-5, pressure_noise=500.0)

    def replace(self, **changes) -> "Sensing":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def delay_seconds(self, dt: float) -> float:
        """The command delay [s] in a loop of control period ``dt`` [s]."""
        return self.command_delay_periods * dt

    def to_dict(self) -> dict[str, int | float]:
        """The fields as a plain dict (JSON-serialisable; the delay in control periods)."""
        return {"command_delay_periods": self.command_delay_periods, "position_noise": self.position_noise,
                "pressure_noise": self.pressure_noise}

    @classmethod
    def from_dict(cls, values: dict) -> "Sensing":
        """The inverse of :meth:`to_dict`; unknown keys raise ``ValueError`` naming them."""
        if not isinstance(values, dict):
            raise TypeError(f"Sensing.from_dict expects a dict, got {type(values).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown Sensing fields {unknown}; the fields are {sorted(known)}")
        return cls(**values)

    @classmethod
    def from_legacy(cls, values: dict, dt: float) -> "Sensing":
        """The sensing of a parameter dict written when the plant carried it, in a loop of period ``dt`` [s].

        Rule: ``command_delay`` [s] becomes ``round(command_delay / dt)`` periods and must be a whole
        number of them (within 1 ns), else ``ValueError``; ``position_noise`` [m] and
        ``pressure_noise`` [Pa] are taken as they are; a missing one is 0; the other keys (the
        physics, for :meth:`PAMParams.from_dict`) are ignored."""
        if not isinstance(values, dict):
            raise TypeError(f"Sensing.from_legacy expects a dict, got {type(values).__name__}")
        dt = as_real("dt", dt, "s")
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt = {dt!r} s is outside the allowed range (0, inf) s")
        legacy = {name: as_real(name, values.get(name) or 0.0, unit) for name, unit in LEGACY_SENSING_FIELDS.items()}
        delay = legacy["command_delay"]
        periods = round(delay / dt) if math.isfinite(delay) else -1
        if periods < 0 or abs(periods * dt - delay) > 1e-9:
            raise ValueError(f"command_delay = {delay:g} s is not a whole number of control periods dt = {dt:g} s")
        return cls(int(periods), legacy["position_noise"], legacy["pressure_noise"])


def per_member(name: str, value, kind: type, num_members: int) -> list:
    """``value`` (one ``kind``, or a list of one per member) as a list of ``num_members``; else
    ``TypeError`` or ``ValueError`` naming it."""
    if isinstance(value, kind):
        return [value] * num_members
    if not isinstance(value, (list, tuple)):
        hint = f" (from a dict: {kind.__name__}.from_dict(...))" if isinstance(value, dict) else ""
        raise TypeError(f"{name} = {short_repr(value)} must be a pam_gym.{kind.__name__} or a list of {num_members} "
                        f"of them, got {type(value).__name__}{hint}")
    for k, item in enumerate(value):
        if not isinstance(item, kind):
            raise TypeError(f"{name}[{k}] = {short_repr(item)} must be a pam_gym.{kind.__name__}, "
                            f"got {type(item).__name__}")
    if len(value) != num_members:
        raise ValueError(f"{len(value)} values of {name} given for {num_members} members")
    return list(value)


def check_sensing(sensing, num_members: int = 1) -> list[Sensing]:
    """``sensing`` (None: :meth:`Sensing.ideal`; one ``Sensing``; or a list of one per member) as a
    list of ``num_members``."""
    return per_member("sensing", Sensing.ideal() if sensing is None else sensing, Sensing, num_members)


def check_disturbances(disturbance, num_members: int = 1) -> list[Disturbance | None]:
    """``disturbance`` (None; one ``Disturbance`` or callable of t [s] returning N, for every member; or a
    list of one per member, each of those or None) as a list of ``num_members``."""
    if isinstance(disturbance, (list, tuple)):
        if len(disturbance) != num_members:
            raise ValueError(f"{len(disturbance)} disturbances given for {num_members} members")
        return [as_disturbance(d, f"disturbance[{k}]") for k, d in enumerate(disturbance)]
    return [as_disturbance(disturbance)] * num_members


# ---------------------------------------------------------------------------- the action
def action_error(given, limit: float, actions: bool = False) -> TypeError:
    """The error for an action that is no real number (``actions``: a vector env's batch)."""
    what = "actions must be real numbers" if actions else "action must be a real number"
    kind = type(given).__name__ + (f" of {given.dtype}" if isinstance(given, np.ndarray) else "")
    return TypeError(f"{what} in mm^2 within [{-limit:g}, {limit:g}] mm^2 (values outside are saturated), "
                     f"got {short_repr(given)} ({kind})")


def check_action(action, limit: float) -> float:
    """One env's action as a float [mm^2], or the error naming it and ``[-limit, limit]``
    (the simulated and the hardware env refuse the same inputs alike)."""
    if isinstance(action, np.ndarray) and action.shape == (1,) and action.dtype.kind == "f":
        a = float(action[0])  # the common case, first
    else:
        try:
            arr = np.asarray(action)
        except ValueError:  # ragged nesting
            raise action_error(action, limit) from None
        if arr.dtype.kind not in "fiu":  # bool, complex, str, None (object) are no valve opening
            raise action_error(action, limit)
        if arr.size != 1:
            raise ValueError(f"action must hold one valve opening in mm^2, got shape {arr.shape}")
        a = float(arr.reshape(()))
    if not math.isfinite(a):
        raise ValueError(f"action = {a!r} mm^2 is not finite; the valve opening must be a number in "
                         f"[{-limit:g}, {limit:g}] mm^2 (values outside are saturated)")
    return a


# ---------------------------------------------------------------------------- the spaces
@dataclass(frozen=True)
class ObservationLayout:
    """Names, SI units and scales of the observation vector."""

    names: tuple[str, ...]
    units: tuple[str, ...]
    scales: tuple[float, ...]

    def index(self, name: str) -> int:
        """Position of ``name`` in the observation vector."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"unknown observation name {name!r}; the names are {list(self.names)}") from None

    def si(self, observation: np.ndarray, name: str) -> np.ndarray:
        """Value of ``name`` in SI units from an observation of shape (..., 8)."""
        i = self.index(name)
        return np.asarray(observation, dtype=np.float64)[..., i] * self.scales[i]

    @property
    def size(self) -> int:
        return len(self.names)


OBSERVATION = ObservationLayout(
    names=("position", "velocity", "pressure", "reference", "reference_velocity",
           "reference_acceleration", "error", "previous_action"),
    units=("m", "m/s", "Pa", "m", "m/s", "m/s^2", "m", "m^2"),
    scales=(0.1, 0.1, 1e5, 0.1, 0.1, 1.0, 0.01, PAPER_MAX_VALVE_AREA),
)

# Bounds of the observation in SI, per channel, for a plant (see observation_space)
VELOCITY_LIMIT = 10.0  # [m/s]: velocity estimate and reference velocity
ACCELERATION_LIMIT = 1000.0  # [m/s^2]: reference acceleration
_INV_SCALES = 1.0 / np.array(OBSERVATION.scales)  # what observe encodes with (a compile-time constant)


def observation_bounds(params) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) [SI] of every observation channel for ``params`` (float64, shape (8,)).

    :func:`observe` saturates each channel at these values (as a sensor or a DAQ
    channel saturates at the end of its range) and :func:`observation_space`
    encodes the same numbers, so every observation lies in the space.
    """
    s = params.stroke
    a = params.max_valve_area
    low = np.array([-s, -VELOCITY_LIMIT, -params.atmospheric_pressure, -s, -VELOCITY_LIMIT,
                    -ACCELERATION_LIMIT, -2.0 * s, -a])
    high = np.array([2.0 * s, VELOCITY_LIMIT, 2.0 * params.supply_pressure, 2.0 * s, VELOCITY_LIMIT,
                     ACCELERATION_LIMIT, 2.0 * s, a])
    return low, high


def observation_space(params) -> spaces.Box:
    """Generous physical bounds (in the scaled units above), not a normalisation.

    Positions and the reference within one stroke beyond either stop, speeds
    within 10 m/s (free fall over the stroke reaches 1.4 m/s), gauge pressure
    from vacuum to twice the supply, reference accelerations within 1000 m/s^2
    (the built-in references stay below 0.1 m/s^2), the error within two
    strokes, the previous action within the valve limit.

    The bounds are a promise, not a likelihood: every channel saturates at
    them, as a sensor or a DAQ channel does at the end of its range. With the
    largest sensor noise :class:`Sensing` allows (1 mm, 10 kPa) the measured
    position and pressure stay far inside; the velocity estimate, a difference
    of noisy positions over one control period (noise std
    sqrt(2) position_noise / dt, 1.4 m/s at 1 mm and 1 kHz), saturates at
    +-10 m/s when the noise is large against dt (for example 1 mm at 10 kHz),
    and so do the derivatives of a user's reference faster than the bounds.

    ``params``: one ``PAMParams``, or a sequence of them for the union of their
    bounds (a vector env over a scenario grid).
    """
    plist = [params] if not isinstance(params, (list, tuple)) else list(params)
    bounds = [observation_bounds(p) for p in plist]
    low_si = np.min([b[0] for b in bounds], axis=0)
    high_si = np.max([b[1] for b in bounds], axis=0)
    return spaces.Box((low_si * _INV_SCALES).astype(np.float32), (high_si * _INV_SCALES).astype(np.float32),
                      dtype=np.float32)


def action_space(max_valve_area: float) -> spaces.Box:
    """Signed valve opening in mm^2, for a valve limit given in m^2."""
    limit = np.float32(max_valve_area / M2_PER_MM2)
    return spaces.Box(-limit, limit, shape=(1,), dtype=np.float32)


@numba.njit(cache=True, nogil=True, inline="always")
def _clip(value, low, high):
    return min(max(value, low), high)


@numba.njit(cache=True, nogil=True, inline="always")
def observe(out, x, v, p, r, dr, ddr, applied, stroke, atmospheric_pressure, supply_pressure, max_valve_area):
    """Write the observation into ``out`` (8,): measured x [m], velocity estimate v [m/s], gauge
    pressure p [Pa], reference r [m], dr/dt [m/s], d2r/dt2 [m/s^2], the applied action [mm^2].

    Each channel saturates at the bounds of :func:`observation_bounds` (the same numbers in the
    same way: the observation never leaves the observation space); the error is ``r - x``."""
    out[0] = _clip(x, -stroke, 2.0 * stroke) * _INV_SCALES[0]
    out[1] = _clip(v, -VELOCITY_LIMIT, VELOCITY_LIMIT) * _INV_SCALES[1]
    out[2] = _clip(p, -atmospheric_pressure, 2.0 * supply_pressure) * _INV_SCALES[2]
    out[3] = _clip(r, -stroke, 2.0 * stroke) * _INV_SCALES[3]
    out[4] = _clip(dr, -VELOCITY_LIMIT, VELOCITY_LIMIT) * _INV_SCALES[4]
    out[5] = _clip(ddr, -ACCELERATION_LIMIT, ACCELERATION_LIMIT) * _INV_SCALES[5]
    out[6] = _clip(r - x, -2.0 * stroke, 2.0 * stroke) * _INV_SCALES[6]
    out[7] = _clip(applied * M2_PER_MM2, -max_valve_area, max_valve_area) * _INV_SCALES[7]


# ---------------------------------------------------------------------------- the reward
@numba.njit(cache=True, nogil=True, inline="always")
def tracking_reward(error, action_change, error_scale, action_change_weight):
    """``-(error / error_scale)^2 - action_change_weight (action_change / 6.28 mm^2)^2``
    (error [m], action change [mm^2]; see :class:`TrackingReward`)."""
    change = action_change / _PAPER_MAX_VALVE_AREA_MM2
    return -(error / error_scale) ** 2 - action_change_weight * change * change


class TrackingReward:
    """``reward = -(e / error_scale)^2 - action_change_weight (da / A_ref)^2`` per step.

    ``e`` is the measured tracking error [m], ``da`` the change of the applied
    action since the previous step [mm^2] and ``A_ref`` = 6.28 mm^2 (the paper's
    valve limit, on every plant), so the reward is dimensionless: 0 for perfect,
    calm tracking; -1 for a steady error of ``error_scale`` (default 10 mm).
    """

    def __init__(self, error_scale: float = 0.01, action_change_weight: float = 0.01) -> None:
        error_scale = as_real("error_scale", error_scale, "m")
        action_change_weight = as_real("action_change_weight", action_change_weight, "-")
        if not (error_scale > 0.0 and math.isfinite(error_scale)):
            raise ValueError(f"error_scale = {error_scale!r} m must be positive and finite")
        if not (action_change_weight >= 0.0 and math.isfinite(action_change_weight)):
            raise ValueError(f"action_change_weight = {action_change_weight!r} must be >= 0 and finite")
        self.error_scale = float(error_scale)
        self.action_change_weight = float(action_change_weight)

    def __call__(self, error: float, action_change: float) -> float:
        """The reward of a step with tracking error [m] and action change [mm^2]."""
        return tracking_reward(error, action_change, self.error_scale, self.action_change_weight)

    def __repr__(self) -> str:
        return f"TrackingReward(error_scale={self.error_scale!r}, action_change_weight={self.action_change_weight!r})"


def check_reward(reward) -> TrackingReward:
    """``reward``, or the default ``TrackingReward()`` for None; else ``TypeError``."""
    if reward is None:
        return TrackingReward()
    if not isinstance(reward, TrackingReward):
        raise TypeError(f"reward = {short_repr(reward)} must be a pam_gym.task.TrackingReward or None")
    return reward
