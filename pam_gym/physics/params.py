"""Plant parameters of the muscle-and-valve model, in SI units.

The model is Section 2 of the seed paper with its typos corrected (``docs/model.md``):
Chou-Hannaford geometry, Shen's force law, adiabatic pressure dynamics and the
standard orifice law, with optional extensions (friction, valve lag, dead
band). The command delay and the sensor noise belong to the control loop, not to the
plant: :class:`pam_gym.task.Sensing`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pam_gym.atomic import write_atomic
from pam_gym.jsonfile import check_header, read_fields, read_json
from pam_gym.physics import formulas

__all__ = ["PAMParams", "PAPER_MAX_VALVE_AREA", "LEGACY_SENSING_FIELDS"]

_INF = math.inf
#: The MPYE opening limit of the paper's Table 1 [m^2]: the default valve limit, and the fixed
#: scale of the observation's previous action and of the reward's action change on every plant.
PAPER_MAX_VALVE_AREA = 6.28e-6

#: ``"format"`` and ``"version"`` of a parameter file written by :meth:`PAMParams.save`.
PARAMS_FORMAT = "pam-gym plant parameters"
PARAMS_VERSION = 1
#: The unit of every field, as a parameter file names it.
UNITS = {
    "mass": "kg", "gravity": "m/s^2", "supply_pressure": "Pa abs", "atmospheric_pressure": "Pa abs", "gamma": "-",
    "gas_constant": "J/(kg K)", "temperature": "K", "discharge_coefficient": "-", "critical_ratio": "-",
    "rest_length": "m", "thread_length": "m", "turns": "-", "max_valve_area": "m^2", "stroke": "m",
    "damping": "N s/m", "coulomb_friction": "N", "coulomb_velocity": "m/s", "valve_time_constant": "s",
    "valve_deadband": "- (fraction of max_valve_area)", "inflow_exponent": "-", "outflow_exponent": "-",
    "volume_exponent": "-",
}
#: The loop's fields (with their units) that parameter dicts and files carried before
#: :class:`pam_gym.task.Sensing` took them: :meth:`PAMParams.from_dict` and :meth:`PAMParams.load`
#: skip them, :meth:`pam_gym.task.Sensing.from_legacy` reads them.
LEGACY_SENSING_FIELDS = {"command_delay": "s", "position_noise": "m", "pressure_noise": "Pa"}


def _fmt(value: float) -> str:
    return "inf" if value == _INF else f"{value:g}"


@dataclass(frozen=True)
class PAMParams:
    """Parameters of one Festo DMSP-40-400 muscle lifting a mass through an MPYE valve.

    All values are SI (kg, m, s, Pa absolute, K) unless the field says otherwise.
    Construction validates every field and raises ``ValueError`` naming the
    field, the value and the allowed range.

    Presets:

    * ``PAMParams()``: the default plant, Table 1 of the paper plus viscous
      damping ``damping = 200 N s/m``. The printed model has no dissipation at
      all (no linear PID can stabilise it); a real braided muscle dissipates
      through braid friction and bladder hysteresis. With the small-signal
      natural frequencies of this plant (9.0 Hz at 0 mm, 4.7 Hz at 50 mm,
      3.4 Hz at 90 mm, 5 kg) 200 N s/m gives damping ratios of about 0.35,
      0.68 and 0.94: lightly damped at the bottom, near critical at the top,
      and a mid-stroke ratio of 0.68, inside the 0.5-1.0 band that keeps a PID
      stable without hiding the plant's character (``docs/model.md``).
    * ``PAMParams.paper()``: the model exactly as printed, every extension off
      (this preset matches the reference figures of ``docs/model.md``).
    * ``PAMParams.bench()``: the default plant plus what a real bench's plant adds
      (valve lag and dead band, braid friction), each value with its source in
      the method's docstring; the bench's loop (one period of command delay,
      sensor noise) is ``pam_gym.Sensing.bench()``.

    Fields (units):

    ======================  =======  ==========================================
    field                   unit     meaning
    ======================  =======  ==========================================
    mass                    kg       load mass M
    gravity                 m/s^2    g
    supply_pressure         Pa abs   Ps ("6 bar" read as absolute)
    atmospheric_pressure    Pa abs   Patm
    gamma                   -        ratio of specific heats
    gas_constant            J/(kg K) specific gas constant of air R
    temperature             K        air temperature T
    discharge_coefficient   -        valve discharge coefficient C_f
    critical_ratio          -        critical pressure ratio C_r
    rest_length             m        muscle rest length L0
    thread_length           m        braid thread length b
    turns                   -        number of thread turns n
    max_valve_area          m^2      valve opening limit A_max
    stroke                  m        upper end stop x_max (25 % of L0)
    damping                 N s/m    viscous damping c
    coulomb_friction        N        smoothed Coulomb friction F_c
    coulomb_velocity        m/s      smoothing velocity v_c of tanh(v/v_c)
    valve_time_constant     s        first-order spool lag (0: none)
    valve_deadband          -        dead band as a fraction of max_valve_area
    inflow_exponent         -        a_in of the pressure equation (None: gamma)
    outflow_exponent        -        a_out (None: gamma)
    volume_exponent         -        a_V (None: gamma)
    ======================  =======  ==========================================
    """

    mass: float = 5.0
    gravity: float = 9.81
    supply_pressure: float = 6.0e5
    atmospheric_pressure: float = 1.01e5
    gamma: float = 1.4
    gas_constant: float = 287.0
    temperature: float = 295.0
    discharge_coefficient: float = 0.294
    critical_ratio: float = 0.528
    rest_length: float = 0.400
    thread_length: float = 0.483
    turns: float = 1.25
    max_valve_area: float = PAPER_MAX_VALVE_AREA
    stroke: float = 0.100
    damping: float = 200.0
    coulomb_friction: float = 0.0
    coulomb_velocity: float = 1.0e-3
    valve_time_constant: float = 0.0
    valve_deadband: float = 0.0
    inflow_exponent: float | None = field(default=None)
    outflow_exponent: float | None = field(default=None)
    volume_exponent: float | None = field(default=None)

    # ------------------------------------------------------------------ presets
    @classmethod
    def paper(cls, **overrides: float) -> "PAMParams":
        """The model exactly as printed in the paper: Table 1, no extension.

        ``overrides`` change fields on top of it (``paper(mass=7.0)``)."""
        return cls(**{"damping": 0.0, **overrides})

    @classmethod
    def bench(cls, **overrides: float) -> "PAMParams":
        """The default plant plus what the paper's real bench adds to it (a lagging, imperfect valve and braid).

        Each value and its basis:

        * ``valve_time_constant = 1.6 ms``: Festo's MPYE-5-1/8 data sheet gives a
          critical (-3 dB) frequency of about 100 Hz; a first-order lag with that
          bandwidth has tau = 1 / (2 pi 100 Hz) = 1.59 ms.
        * ``valve_deadband = 0.08`` (of the full opening on each side): the opening
          curve of an MPYE fitted in public firmware delivers under 10 % of the full
          opening within +-0.4 V of the 5 V neutral, an effective dead band of about
          +-0.4-0.6 V of the +-5 V command span; we take the lower end, 0.4 V / 5 V.
          The paper compensates such a dead band in software (Section 6).
        * ``coulomb_friction = 2 N`` (smoothed over 1 mm/s): measured force-contraction
          loops of Festo fluidic muscles (e.g. Sarosi, Tehnicki vjesnik 22(6), 2015;
          Capace et al., Actuators 8(2):49, 2019) show a hysteresis band of a few
          percent of the force; 2 N is 4 % of the 49 N load. No identification of the
          DMSP-40 at this load was found: treat it as an estimate.

        The damping and every Table 1 value stay those of ``PAMParams()``.
        ``overrides`` change fields on top (``bench(mass=7.0)``). The bench's command
        delay and sensor noise are the loop's: ``pam_gym.Sensing.bench()``.
        """
        values = {"valve_time_constant": 1.0 / (2.0 * math.pi * 100.0), "valve_deadband": 0.08,
                  "coulomb_friction": 2.0, "coulomb_velocity": 1.0e-3}
        return cls(**{**values, **overrides})

    def to_dict(self) -> dict[str, float | None]:
        """The fields as a plain dict (SI, JSON-serialisable)."""
        return {f.name: (None if getattr(self, f.name) is None else float(getattr(self, f.name)))
                for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, values: dict) -> "PAMParams":
        """The inverse of :meth:`to_dict`; unknown keys raise ``ValueError`` naming them.

        The loop's keys of older dicts (:data:`LEGACY_SENSING_FIELDS`) are skipped: the physics
        is returned, and ``pam_gym.Sensing.from_legacy(values, dt)`` reads the rest."""
        if not isinstance(values, dict):
            raise TypeError(f"PAMParams.from_dict expects a dict, got {type(values).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known - set(LEGACY_SENSING_FIELDS))
        if unknown:
            raise ValueError(f"unknown PAMParams fields {unknown}; the fields are {sorted(known)}")
        return cls(**{name: value for name, value in values.items() if name in known})

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the parameters to ``path`` as readable JSON with the unit of every field; returns the Path.

        Layout::

            {"format": "pam-gym plant parameters", "version": 1,
             "fields": {"mass": {"value": 5.0, "unit": "kg"}, ...}}

        Floats are written by ``repr`` (Python's shortest round-tripping form), so
        :meth:`load` gives back an equal object exactly. Missing parent folders are created.
        """
        path = Path(path)
        fields = {name: {"value": value, "unit": UNITS[name]} for name, value in self.to_dict().items()}
        text = json.dumps({"format": PARAMS_FORMAT, "version": PARAMS_VERSION, "fields": fields}, indent=2)
        return write_atomic(path, text + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "PAMParams":
        """Read a file written by :meth:`save`. Fields it does not list take their defaults; the loop's
        fields of older files (:data:`LEGACY_SENSING_FIELDS`, unit-checked) are skipped, as by :meth:`from_dict`.

        Raises:
            FileNotFoundError: no file at ``path``.
            ValueError: the file is not JSON, not a parameter file, of another version, lists an
                unknown field, gives a field in another unit or a value out of range; the message
                names the file.
        """
        path = Path(path)
        data = read_json(path, "pam-gym parameter file")
        check_header(data, str(path), "pam-gym parameter file", PARAMS_FORMAT, PARAMS_VERSION, "parameter file")
        fields = read_fields(data, str(path), {**UNITS, **LEGACY_SENSING_FIELDS}, required=False)
        values = {name: value for name, value in fields.items() if name in UNITS}
        try:
            return cls(**values)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{path}: {exc}") from None

    def replace(self, **changes: float) -> "PAMParams":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # --------------------------------------------------------------- validation
    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None and f.name.endswith("_exponent"):
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise TypeError(f"PAMParams.{f.name} must be a real number, got {value!r}")
            if not math.isfinite(float(value)):
                raise ValueError(f"PAMParams.{f.name} = {value!r} is not finite")
        positive = (0.0, _INF, False)
        non_negative = (0.0, _INF, True)
        checks: dict[str, tuple[float, float, bool, str]] = {
            "mass": (*positive, "kg"),
            "gravity": (*non_negative, "m/s^2"),
            "atmospheric_pressure": (*positive, "Pa"),
            "gamma": (1.0, _INF, False, "-"),
            "gas_constant": (*positive, "J/(kg K)"),
            "temperature": (*positive, "K"),
            "discharge_coefficient": (0.0, 1.0, False, "-"),
            "critical_ratio": (0.0, 1.0, False, "-"),
            "rest_length": (*positive, "m"),
            "turns": (*positive, "-"),
            "max_valve_area": (*positive, "m^2"),
            "damping": (*non_negative, "N s/m"),
            "coulomb_friction": (*non_negative, "N"),
            "coulomb_velocity": (*positive, "m/s"),
            "valve_time_constant": (*non_negative, "s"),
        }
        for name, (lo, hi, closed_lo, unit) in checks.items():
            self._check(name, lo, hi, unit, closed_lo=closed_lo, closed_hi=(name == "discharge_coefficient"))
        self._check("valve_deadband", 0.0, 1.0, "- (fraction of max_valve_area)", closed_lo=True)
        self._check("supply_pressure", self.atmospheric_pressure, _INF, "Pa (above atmospheric_pressure)")
        # b must exceed L0 (positive volume) and stay below sqrt(3) L0 (positive
        # force at rest length).
        self._check("thread_length", self.rest_length, math.sqrt(3.0) * self.rest_length,
                    "m (between rest_length and sqrt(3) rest_length)")
        self._check("stroke", 0.0, self.zero_force_contraction,
                    "m (below the contraction where the muscle force vanishes, "
                    "rest_length - thread_length/sqrt(3))")
        for name in ("inflow_exponent", "outflow_exponent", "volume_exponent"):
            if getattr(self, name) is not None:
                self._check(name, 1.0, self.gamma, "- (1: isothermal to gamma: adiabatic)",
                            closed_lo=True, closed_hi=True)

    def _check(self, name: str, lo: float, hi: float, unit: str, *,
               closed_lo: bool = False, closed_hi: bool = False) -> None:
        value = float(getattr(self, name))
        ok_lo = value >= lo if closed_lo else value > lo
        ok_hi = value <= hi if closed_hi else value < hi
        if not (ok_lo and ok_hi):
            interval = f"{'[' if closed_lo else '('}{_fmt(lo)}, {_fmt(hi)}{']' if closed_hi else ')'}"
            raise ValueError(f"PAMParams.{name} = {value:g} is outside the allowed range {interval} {unit}")

    # ------------------------------------------------------- derived quantities
    @property
    def zero_force_contraction(self) -> float:
        """Contraction [m] at which the effective area, and so the force, vanishes."""
        return self.rest_length - self.thread_length / math.sqrt(3.0)

    @property
    def exponents(self) -> tuple[float, float, float]:
        """(a_in, a_out, a_V) of the pressure equation; None fields resolve to gamma."""
        g = self.gamma
        return tuple(g if e is None else float(e) for e in  # type: ignore[return-value]
                     (self.inflow_exponent, self.outflow_exponent, self.volume_exponent))

    @property
    def braid_constants(self) -> tuple[float, float]:
        """(b^2 [m^2], 1 / (4 pi n^2)) of the braid (see :mod:`pam_gym.physics.formulas`)."""
        return formulas.braid_constants(self.thread_length, self.turns)

    @property
    def orifice_constants(self) -> tuple[float, float]:
        """(k_choked, k_sub) [s/m] of the valve's orifice law (see :mod:`pam_gym.physics.formulas`)."""
        return formulas.orifice_constants(self.discharge_coefficient, self.gamma, self.gas_constant,
                                          self.temperature)

    def effective_area(self, x: np.ndarray | float) -> np.ndarray | float:
        """Effective area A(x) = dV/dx [m^2] at contraction x [m]."""
        return formulas.effective_area(self.rest_length - np.asarray(x, dtype=float), *self.braid_constants)

    def volume(self, x: np.ndarray | float) -> np.ndarray | float:
        """Muscle volume V(x) [m^3] at contraction x [m]."""
        return formulas.volume(self.rest_length - np.asarray(x, dtype=float), *self.braid_constants)

    def holding_pressure(self, x: np.ndarray | float) -> np.ndarray | float:
        """Absolute pressure [Pa] whose force holds the mass still at contraction x [m]."""
        return self.atmospheric_pressure + self.mass * self.gravity / self.effective_area(x)

    def holding_gauge_pressure(self, x: np.ndarray | float) -> np.ndarray | float:
        """Gauge pressure [Pa] (above atmospheric) that holds the mass still at contraction x [m]."""
        return self.mass * self.gravity / self.effective_area(x)
