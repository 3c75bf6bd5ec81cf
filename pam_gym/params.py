"""Plant parameters of the muscle-and-valve model, in SI units.

The model is Section 2 of the seed paper as corrected in ``shared/PHYSICS.md``:
Chou-Hannaford geometry, Shen's force law, adiabatic pressure dynamics and the
standard orifice law, with optional extensions (friction, valve lag, dead
band, command delay, sensor noise).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["PAMParams"]

_INF = math.inf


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
      and a mid-stroke ratio of 0.68 inside the 0.5-1.0 band PHYSICS.md asks
      for.
    * ``PAMParams.paper()``: the model exactly as printed, every extension off
      (this preset matches the reference figures of PHYSICS.md).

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
    command_delay           s        transport delay of the command (a whole
                                     number of control periods)
    position_noise          m        std of the position sensor noise
    pressure_noise          Pa       std of the pressure sensor noise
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
    max_valve_area: float = 6.28e-6
    stroke: float = 0.100
    damping: float = 200.0
    coulomb_friction: float = 0.0
    coulomb_velocity: float = 1.0e-3
    valve_time_constant: float = 0.0
    valve_deadband: float = 0.0
    command_delay: float = 0.0
    position_noise: float = 0.0
    pressure_noise: float = 0.0
    inflow_exponent: float | None = field(default=None)
    outflow_exponent: float | None = field(default=None)
    volume_exponent: float | None = field(default=None)

    # ------------------------------------------------------------------ presets
    @classmethod
    def paper(cls, **overrides: float) -> "PAMParams":
        """The model exactly as printed in the paper: Table 1, no extension.

        ``overrides`` change fields on top of it (``paper(mass=7.0)``)."""
        return cls(**{"damping": 0.0, **overrides})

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
            "command_delay": (*non_negative, "s"),
            "position_noise": (*non_negative, "m"),
            "pressure_noise": (*non_negative, "Pa"),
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

    def effective_area(self, x: np.ndarray | float) -> np.ndarray | float:
        """A(x) = dV/dx = (3 L^2 - b^2) / (4 pi n^2) [m^2], L = L0 - x."""
        length = self.rest_length - np.asarray(x, dtype=float)
        return (3.0 * length**2 - self.thread_length**2) / (4.0 * math.pi * self.turns**2)

    def volume(self, x: np.ndarray | float) -> np.ndarray | float:
        """V(x) = L (b^2 - L^2) / (4 pi n^2) [m^3]."""
        length = self.rest_length - np.asarray(x, dtype=float)
        return length * (self.thread_length**2 - length**2) / (4.0 * math.pi * self.turns**2)

    def holding_pressure(self, x: np.ndarray | float) -> np.ndarray | float:
        """Absolute pressure [Pa] whose force holds the mass still at contraction x."""
        return self.atmospheric_pressure + self.mass * self.gravity / self.effective_area(x)
