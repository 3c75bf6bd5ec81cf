"""The bench calibration: volts to engineering units, mm^2 of valve opening to volts, and how to measure it.

A :class:`Calibration` holds what the hardware environment needs to turn the
DAQ's volts into metres and pascals and a policy's valve opening into a
command voltage. It is a versioned, human-readable JSON file (every value with
its unit and meaning), measured on the bench by :func:`calibrate`
(``pam-gym calibrate``) and copied into every recording.

Sensors
-------
* Position: a ratiometric potentiometer. The wiper voltage is rescaled to the
  excitation measured at calibration, so a drifting excitation cancels::

      x = (wiper * excitation_v / excitation_measured - position_zero_v) / position_gain_v_per_m

* Pressure: a 4-20 mA transmitter across a shunt resistor::

      I = V / shunt;   p_gauge = (V - pressure_zero_v) / (shunt * 16 mA) * span

  ``pressure_zero_v`` is measured (the transmitter's zero offset included),
  the span and the shunt come from the data sheet and the wiring.

Valve (dead-band compensation, the paper's Section 6)
-----------------------------------------------------
The MPYE's spool is centred at ``neutral_voltage``; ``fill_polarity`` (+1 or -1)
says which side of neutral fills the muscle (it depends on the port the muscle
is plumbed to). No air flows within ``deadband_fill_v`` of neutral on the fill
side and ``deadband_vent_v`` on the vent side; the opening then grows linearly to
the full ``valve_limit_mm2`` at ``full_scale_v`` from neutral. A commanded
opening ``a`` [mm^2] is the fraction ``a / valve_limit_mm2`` of the full opening,
which :class:`pam_gym.physics.valve.CommandVoltage` maps to volts: past the dead
band (``compensate=True``: the smallest opening the policy asks for already moves
air, the band is not left to the controller's integrator) or linearly
(``compensate=False``: the dead band stays in the loop, as an uncompensated bench
has it). :meth:`Calibration.volts_to_opening` is the inverse (0 inside the dead band).

The safe state must vent: ``safe_voltage`` lies beyond the vent dead band on the calibration's own
vent side (below ``neutral - deadband_vent_v`` for ``fill_polarity`` +1, above ``neutral +
deadband_vent_v`` for -1). A calibration that breaks this (a hand-edited file) is refused when it
is made or loaded, and :func:`check_safe_voltage` holds a configured safe voltage (an environment's,
a backend configuration's) to the same rule for its calibration: a safe state on the fill side
filled the muscle to the supply pressure.

Version 1 files, which named ``valve_limit_mm2`` ``valve_max_area_mm2``, still load.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pam_gym.atomic import write_atomic
from pam_gym.hardware.backend import DaqBackend, DaqError, DaqSample
from pam_gym.jsonfile import check_header, read_fields, read_json
from pam_gym.physics import formulas
from pam_gym.physics.params import PAPER_MAX_VALVE_AREA, PAMParams
from pam_gym.physics.valve import CommandVoltage

if TYPE_CHECKING:
    from pam_gym.hardware.safety import SafetyConfig

__all__ = ["Calibration", "CALIBRATION_FORMAT", "CALIBRATION_VERSION", "CALIBRATION_FIELDS", "calibrate",
           "check_safe_voltage", "CalibrationFault", "open_backend", "NAMUR_LOW_A", "NAMUR_HIGH_A",
           "SAFE_VENT_FRACTION", "LOOP_SPAN_A", "LOOP_ZERO_A"]

CALIBRATION_FORMAT = "pam-gym bench calibration"
CALIBRATION_VERSION = 2
#: Fields renamed since version 1: old name -> new name.
_RENAMED_SINCE_V1 = {"valve_max_area_mm2": "valve_limit_mm2"}
LOOP_ZERO_A = 4e-3  # [A] the 4-20 mA loop's zero
LOOP_SPAN_A = 16e-3  # [A] its span
NAMUR_LOW_A = 3.6e-3  # [A] NAMUR NE 43: below is a device or loop fault
NAMUR_HIGH_A = 21e-3  # [A] NAMUR NE 43: above is a device fault
#: The safe state vents at this fraction of the travel beyond the vent dead band: venting for any
#: neutral drift up to about half the span, yet a gentle descent (docs/hardware.md).
SAFE_VENT_FRACTION = 0.5

#: field -> (unit, meaning), in file order.
CALIBRATION_FIELDS: dict[str, tuple[str, str]] = {
    "excitation_v": ("V", "potentiometer excitation at calibration"),
    "position_zero_v": ("V", "wiper voltage at x = 0 (lower stop), at excitation_v"),
    "position_gain_v_per_m": ("V/m", "wiper voltage per metre of contraction, at excitation_v"),
    "pressure_zero_v": ("V", "transmitter voltage at 0 Pa gauge (vented)"),
    "pressure_span_pa": ("Pa", "gauge pressure at 20 mA (transmitter data sheet)"),
    "pressure_shunt_ohm": ("ohm", "shunt resistor of the 4-20 mA loop"),
    "neutral_voltage": ("V", "valve command with the spool centred (closed)"),
    "fill_polarity": ("-", "+1: commands above neutral fill the muscle; -1: below neutral fill"),
    "deadband_fill_v": ("V", "dead band from neutral towards filling"),
    "deadband_vent_v": ("V", "dead band from neutral towards venting"),
    "full_scale_v": ("V", "command from neutral to the full opening (valve data sheet)"),
    "valve_limit_mm2": ("mm^2", "valve opening at full scale"),
    "position_low_m": ("m", "soft lower position limit"),
    "position_high_m": ("m", "soft upper position limit"),
    "pressure_limit_pa": ("Pa", "pressure trip (gauge)"),
    "safe_voltage": ("V", "valve command of the safe state (venting)"),
}


def _finite(name: str, value: Any) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} = {value!r} must be a real number in {CALIBRATION_FIELDS[name][0]}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} = {value!r} {CALIBRATION_FIELDS[name][0]} must be finite")
    return value


@dataclass(frozen=True)
class Calibration:
    """A bench calibration (fields, units and meanings in :data:`CALIBRATION_FIELDS`).

    Construction checks every field and raises ``ValueError`` naming the field,
    the value and the allowed range. ``Calibration.nominal()`` is the data-sheet
    bench (5 V neutral, 0.4 V dead band, 10 V excitation over 100 mm, 0-10 bar
    on 250 ohm) for a first dry run; measure the real one with :func:`calibrate`.
    """

    excitation_v: float
    position_zero_v: float
    position_gain_v_per_m: float
    pressure_zero_v: float
    pressure_span_pa: float
    pressure_shunt_ohm: float
    neutral_voltage: float
    fill_polarity: int
    deadband_fill_v: float
    deadband_vent_v: float
    full_scale_v: float
    valve_limit_mm2: float
    position_low_m: float
    position_high_m: float
    pressure_limit_pa: float
    safe_voltage: float

    def __post_init__(self) -> None:
        for name in CALIBRATION_FIELDS:
            if name != "fill_polarity":
                object.__setattr__(self, name, _finite(name, getattr(self, name)))
        if self.fill_polarity not in (1, -1) or isinstance(self.fill_polarity, bool):
            raise ValueError(f"fill_polarity = {self.fill_polarity!r} must be +1 or -1")
        object.__setattr__(self, "fill_polarity", int(self.fill_polarity))
        self._check("excitation_v", 0.5, 30.0)
        self._check("position_zero_v", -10.0, 10.0)
        if abs(self.position_gain_v_per_m) < 1.0:
            raise ValueError(f"position_gain_v_per_m = {self.position_gain_v_per_m!r} V/m is outside the "
                             "allowed range |gain| >= 1 V/m (a potentiometer over the stroke gives ~100 V/m)")
        self._check("pressure_zero_v", 0.5, 2.0, why="4 mA across 125-500 ohm, with offset")
        self._check("pressure_span_pa", 1e4, 1e8)
        self._check("pressure_shunt_ohm", 10.0, 1000.0)
        self._check("neutral_voltage", 0.0, 10.0)
        self._check("full_scale_v", 0.5, 10.0)
        for side in ("deadband_fill_v", "deadband_vent_v"):
            self._check(side, 0.0, self.full_scale_v, open_high=True, why="below full_scale_v")
        self._check("valve_limit_mm2", 1e-3, 1e3)
        if not self.position_low_m < self.position_high_m:
            raise ValueError(f"position_low_m = {self.position_low_m!r} m must be below position_high_m = "
                             f"{self.position_high_m!r} m")
        self._check("pressure_limit_pa", 1e3, self.pressure_span_pa * 1.05,
                    why="positive, within the transmitter's range")
        self._check("safe_voltage", 0.0, 10.0)
        if not self.vents(self.safe_voltage):
            raise ValueError(f"safe_voltage = {self.safe_voltage!r} V does not vent: with neutral_voltage = "
                             f"{self.neutral_voltage:.6g} V, fill_polarity = {self.fill_polarity:+d} and "
                             f"deadband_vent_v = {self.deadband_vent_v:.6g} V the safe state must lie beyond the "
                             f"vent dead band, in {self.safe_range_text}")
        object.__setattr__(self, "_voltage", CommandVoltage(self.neutral_voltage, self.fill_polarity,
                                                           self.deadband_fill_v, self.deadband_vent_v,
                                                           self.full_scale_v))

    def _check(self, name: str, low: float, high: float, open_high: bool = False, why: str = "") -> None:
        value = getattr(self, name)
        if not (low <= value < high if open_high else low <= value <= high):
            bracket = ")" if open_high else "]"
            note = f" ({why})" if why else ""
            raise ValueError(f"{name} = {value!r} {CALIBRATION_FIELDS[name][0]} is outside the allowed range "
                             f"[{low:g}, {high:g}{bracket}{note}")

    # ------------------------------------------------------------------ presets
    @classmethod
    def nominal(cls, stroke: float = 0.1, fill_polarity: int = 1, **overrides: float) -> "Calibration":
        """The data-sheet bench: MPYE (5 V neutral, +-0.4 V dead band, +-5 V span), a 10 V
        potentiometer over ``stroke`` [m], a 0-10 bar WIKA ECO-1 on 250 ohm, venting safe state."""
        values: dict[str, Any] = dict(
            excitation_v=10.0, position_zero_v=0.0, position_gain_v_per_m=10.0 / stroke, pressure_zero_v=1.0,
            pressure_span_pa=1e6, pressure_shunt_ohm=250.0, neutral_voltage=5.0, fill_polarity=fill_polarity,
            deadband_fill_v=0.4, deadband_vent_v=0.4, full_scale_v=5.0, valve_limit_mm2=PAPER_MAX_VALVE_AREA * 1e6,
            position_low_m=-0.003, position_high_m=stroke + 0.003, pressure_limit_pa=5.5e5,
            safe_voltage=5.0 - fill_polarity * (0.4 + SAFE_VENT_FRACTION * 4.6))
        values.update(overrides)
        return cls(**values)

    def replace(self, **changes: Any) -> "Calibration":
        """A copy with ``changes`` (checked again)."""
        return dataclasses.replace(self, **changes)

    # --------------------------------------------------------------- sensors
    def position(self, wiper_v: float, excitation_v: float) -> float:
        """Contraction [m] from the wiper and excitation voltages [V]."""
        ratio = wiper_v / excitation_v if excitation_v > 0.0 else math.nan
        return (ratio * self.excitation_v - self.position_zero_v) / self.position_gain_v_per_m

    def position_volts(self, x: float, excitation_v: float | None = None) -> float:
        """The wiper voltage [V] that reads as contraction ``x`` [m] at ``excitation_v`` (default: the
        calibration's)."""
        excitation = self.excitation_v if excitation_v is None else excitation_v
        return (self.position_zero_v + self.position_gain_v_per_m * x) * excitation / self.excitation_v

    def pressure(self, volts: float) -> float:
        """Gauge pressure [Pa] from the transmitter voltage [V]."""
        return (volts - self.pressure_zero_v) / (self.pressure_shunt_ohm * LOOP_SPAN_A) * self.pressure_span_pa

    def pressure_volts(self, p_gauge: float) -> float:
        """The transmitter voltage [V] of gauge pressure ``p_gauge`` [Pa]."""
        return self.pressure_zero_v + p_gauge / self.pressure_span_pa * self.pressure_shunt_ohm * LOOP_SPAN_A

    def loop_current(self, volts: float) -> float:
        """The 4-20 mA loop current [A] from the voltage across the shunt [V]."""
        return volts / self.pressure_shunt_ohm

    # ----------------------------------------------------------------- valve
    @property
    def command_voltage(self) -> CommandVoltage:
        """The valve's command voltage as calibrated (neutral, polarity, dead bands, full scale)."""
        return self._voltage

    def opening_to_volts(self, opening_mm2: float, compensate: bool = True,
                         output_range: tuple[float, float] = (0.0, 10.0)) -> float:
        """Valve command [V] for a signed opening [mm^2] (> 0 fills), saturated at the full
        opening and at ``output_range`` [V]; ``compensate`` jumps the dead band (module docstring)."""
        limit = self.valve_limit_mm2
        a = min(max(float(opening_mm2), -limit), limit)
        low, high = output_range
        return min(max(self._voltage.volts(a / limit, compensate), low), high)

    def volts_to_opening(self, volts: float) -> float:
        """The signed opening [mm^2] the calibrated valve model gives for a command [V] (0 in the dead band)."""
        return self._voltage.travel(volts) * self.valve_limit_mm2

    @property
    def fill_edge_v(self) -> float:
        """Command [V] where filling starts."""
        return self.neutral_voltage + self.fill_polarity * self.deadband_fill_v

    @property
    def vent_edge_v(self) -> float:
        """Command [V] where venting starts."""
        return self.neutral_voltage - self.fill_polarity * self.deadband_vent_v

    def vents(self, volts: float) -> bool:
        """Whether a command [V] within 0-10 V lies beyond the vent dead band (air leaves the muscle)."""
        return 0.0 <= volts <= 10.0 and self.fill_polarity * (volts - self.vent_edge_v) < 0.0

    @property
    def safe_range_text(self) -> str:
        """The commands that vent beyond the dead band, as an interval [V] (its edge excluded)."""
        edge = self.vent_edge_v
        return f"[0, {edge:.6g}) V" if self.fill_polarity == 1 else f"({edge:.6g}, 10] V"

    def vent_voltage(self, fraction: float = SAFE_VENT_FRACTION,
                     output_range: tuple[float, float] = (0.0, 10.0)) -> float:
        """The command [V] that vents at ``fraction`` (0-1) of the valve's travel beyond the vent dead band."""
        return self.opening_to_volts(-fraction * self.valve_limit_mm2, output_range=output_range)

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        """Plain values (JSON-ready), by field name."""
        return {name: getattr(self, name) for name in CALIBRATION_FIELDS}

    def to_json(self) -> dict[str, Any]:
        """The file's JSON object: format, version and each field with value, unit and meaning."""
        fields = {name: {"value": getattr(self, name), "unit": unit, "meaning": meaning}
                  for name, (unit, meaning) in CALIBRATION_FIELDS.items()}
        return {"format": CALIBRATION_FORMAT, "version": CALIBRATION_VERSION, "fields": fields}

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the calibration as readable JSON (floats by ``repr``: :meth:`load` gives it back exactly)."""
        return write_atomic(path, json.dumps(self.to_json(), indent=2) + "\n")

    @classmethod
    def from_json(cls, data: Any, source: str = "calibration") -> "Calibration":
        """The inverse of :meth:`to_json`; ``ValueError`` naming ``source`` and the bad entry."""
        if isinstance(data, dict) and data.get("version") == 1 and isinstance(data.get("fields"), dict):
            fields = {_RENAMED_SINCE_V1.get(name, name): entry for name, entry in data["fields"].items()}
            data = {**data, "version": CALIBRATION_VERSION, "fields": fields}
        check_header(data, source, "pam-gym bench calibration", CALIBRATION_FORMAT, CALIBRATION_VERSION,
                     "calibration")
        units = {name: unit for name, (unit, *_) in CALIBRATION_FIELDS.items()}
        values = read_fields(data, source, units, required=True)
        try:
            return cls(**values)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: {exc}") from None

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "Calibration":
        """Read a file written by :meth:`save` (``ValueError`` naming the file for a bad one)."""
        return cls.from_json(read_json(path, "pam-gym bench calibration"), str(path))

    def table(self) -> str:
        """The fields as an aligned text table (value, unit, meaning)."""
        rows = [f"{name:<24} {getattr(self, name):>12.6g} {unit:<5} {meaning}"
                for name, (unit, meaning) in CALIBRATION_FIELDS.items()]
        return "\n".join([f"{'field':<24} {'value':>12} {'unit':<5} meaning"] + rows)


def check_safe_voltage(calibration: Calibration, safe_voltage: float) -> float:
    """``safe_voltage`` [V] (an environment's or a backend configuration's) as a float, or a one-line
    ``ValueError`` when it does not vent beyond the dead band for ``calibration`` (its neutral and fill
    polarity): the safe state would fill the muscle, or hold it charged."""
    if not isinstance(calibration, Calibration):
        raise TypeError(f"calibration = {calibration!r} must be a Calibration")
    if isinstance(safe_voltage, (bool, np.bool_)) or not isinstance(safe_voltage, (int, float, np.integer,
                                                                                  np.floating)):
        raise TypeError(f"safe voltage = {safe_voltage!r} must be a number of volts")
    volts = float(safe_voltage)
    if not calibration.vents(volts):
        raise ValueError(f"safe voltage {safe_voltage!r} V disagrees with the calibration (its safe_voltage "
                         f"{calibration.safe_voltage:.6g} V, neutral {calibration.neutral_voltage:.6g} V, fill "
                         f"polarity {calibration.fill_polarity:+d}): a safe voltage must vent beyond the dead band, "
                         f"in {calibration.safe_range_text}")
    return volts


# ------------------------------------------------------------------------- measuring it on a bench


class CalibrationFault(DaqError):
    """A sensor check or the pressure trip fired during :func:`calibrate`; ``fault`` names it as the
    environment's safety layer does (``wire_break``, ``pressure_loop_open``, ``over_pressure``,
    ``position_limit``, ``implausible_speed``)."""

    def __init__(self, fault: str, message: str) -> None:
        super().__init__(f"calibration stopped, fault {fault!r}: {message}")
        self.fault = fault


class _SensorChecks:
    """The environment's per-sample checks, from what the calibration has measured so far: a pinned
    wiper or a lost excitation, the 4-20 mA loop outside NAMUR NE 43, the pressure above the trip
    (gauge, from the nominal 4 mA zero until the zero is measured), and once both stops are measured
    the position within them (``margin`` [m] beyond) and its speed. Raises :class:`CalibrationFault`."""

    def __init__(self, shunt_ohm: float, volts_per_pa: float, trip_pa: float, wiper_margin: float,
                 max_speed: float) -> None:
        self.shunt_ohm, self.volts_per_pa, self.trip_pa = shunt_ohm, volts_per_pa, trip_pa
        self.wiper_margin, self.max_speed = wiper_margin, max_speed
        self.pressure_zero_v = shunt_ohm * LOOP_ZERO_A
        self.min_excitation_v = 0.5  # [V] the lowest a calibration takes; half the measured one once known
        self.stops: tuple[float, float, float, float] | None = None  # zero ratio, V/m, excitation, margin [m]
        self._last: tuple[float, float] | None = None  # (t, x) of the previous sample

    def measured(self, pressure_zero_v: float, excitation_v: float) -> None:
        """The zero pressure voltage and the excitation, once measured on the lower stop [V]."""
        self.pressure_zero_v, self.min_excitation_v = pressure_zero_v, 0.5 * excitation_v

    def stroke(self, zero_ratio: float, gain_v_per_m: float, excitation_v: float, margin_m: float) -> None:
        """The position scale, once both stops are measured."""
        self.stops = (zero_ratio, gain_v_per_m, excitation_v, margin_m)

    def __call__(self, sample: DaqSample, stroke_m: float) -> None:
        wiper, excitation, margin = sample.position, sample.excitation, self.wiper_margin
        if not (excitation > self.min_excitation_v) or not margin < wiper / excitation < 1.0 - margin:
            raise CalibrationFault("wire_break", f"position wiper {wiper:.4g} V at excitation {excitation:.4g} V "
                                                 "is pinned, or the excitation is below "
                                                 f"{self.min_excitation_v:.3g} V: a broken wiper, wire or supply")
        current = sample.pressure / self.shunt_ohm
        if current < NAMUR_LOW_A:
            raise CalibrationFault("pressure_loop_open", f"pressure loop current {current * 1e3:.3g} mA is below "
                                                         "NAMUR NE 43's 3.6 mA")
        if current > NAMUR_HIGH_A:
            raise CalibrationFault("over_pressure", f"pressure loop current {current * 1e3:.3g} mA is above "
                                                    "NAMUR NE 43's 21 mA")
        gauge = (sample.pressure - self.pressure_zero_v) / self.volts_per_pa
        if gauge > self.trip_pa:
            raise CalibrationFault("over_pressure", f"pressure {gauge:.4g} Pa gauge is above the calibration's trip "
                                                    f"{self.trip_pa:.4g} Pa")
        if self.stops is None:
            return
        zero_ratio, gain, excitation_v, margin_m = self.stops
        x = (wiper / excitation - zero_ratio) * excitation_v / gain
        if not -margin_m <= x <= stroke_m + margin_m:
            raise CalibrationFault("position_limit", f"position {x * 1e3:.4g} mm is outside the measured stroke "
                                                     f"[{-margin_m * 1e3:g}, {(stroke_m + margin_m) * 1e3:g}] mm")
        if self._last is not None and sample.t > self._last[0] \
                and abs(x - self._last[1]) > self.max_speed * (sample.t - self._last[0]):
            raise CalibrationFault("implausible_speed", f"position moved {abs(x - self._last[1]) * 1e3:.4g} mm in "
                                                        f"{(sample.t - self._last[0]) * 1e3:.3g} ms, faster than "
                                                        f"{self.max_speed:g} m/s")
        self._last = (sample.t, x)


class _Sampler:
    """Reads the backend every ``period`` seconds on absolute deadlines of its clock, each sample checked."""

    def __init__(self, backend: DaqBackend, period: float, checks: _SensorChecks, stroke: float) -> None:
        self.backend, self.period, self.checks, self.stroke = backend, period, checks, stroke
        self.deadline = backend.clock.now()

    def hold(self, volts: float, seconds: float) -> list[DaqSample]:
        """Command ``volts`` and read for ``seconds``; the samples."""
        self.backend.write_valve(volts)
        samples = []
        for _ in range(max(1, round(seconds / self.period))):
            self.deadline += self.period
            self.backend.clock.sleep_until(self.deadline)
            self.backend.kick_watchdog()
            sample = self.backend.read()
            self.checks(sample, self.stroke)
            samples.append(sample)
        return samples


def _ratio(samples: list[DaqSample]) -> np.ndarray:
    return np.array([s.position / s.excitation for s in samples])


def _settle(sampler: _Sampler, volts: float, window: float, rate_limit: float, timeout: float,
            what: str) -> list[DaqSample]:
    """Hold ``volts`` until the wiper ratio moves less than ``rate_limit`` [1/s] over a ``window`` [s]
    (a straight-line fit, robust to noise); the last window's samples. ``DaqError`` after ``timeout``."""
    n = max(3, round(window / sampler.period))
    samples = sampler.hold(volts, window)
    elapsed = window
    while True:
        recent = samples[-n:]
        ratio = _ratio(recent)
        t = np.array([s.t for s in recent])
        slope = np.polyfit(t - t[0], ratio, 1)[0]
        if abs(slope) < rate_limit:
            return recent
        if elapsed >= timeout:
            raise DaqError(f"calibration: the mass did not settle ({what}) within {timeout:g} s at "
                           f"{volts:g} V (wiper ratio still moving at {slope:.3g} /s)")
        samples += sampler.hold(volts, window / 4)
        elapsed += window / 4


def _pressure_slope(samples: list[DaqSample], skip: float) -> tuple[float, float]:
    """(slope [V/s], mean [V]) of the pressure voltage after the first ``skip`` seconds."""
    t = np.array([s.t for s in samples])
    v = np.array([s.pressure for s in samples])
    keep = t >= t[0] + skip
    return float(np.polyfit(t[keep] - t[keep][0], v[keep], 1)[0]), float(v[keep].mean())


def calibrate(backend: DaqBackend, *, stroke: float = 0.1, pressure_span_pa: float = 1e6,
              pressure_shunt_ohm: float = 250.0, full_scale_v: float = 5.0,
              valve_limit_mm2: float = PAPER_MAX_VALVE_AREA * 1e6,
              params: PAMParams | None = None, sample_period: float = 1e-3, probe_seconds: float = 1.0,
              probe_pressure_pa: float = 2e5, settle_timeout: float = 60.0,
              limit_margin_m: float = 0.003, pressure_trip_pa: float | None = None,
              safety: SafetyConfig | None = None) -> Calibration:
    """Measure a :class:`Calibration` on a bench (or the emulated bench) through ``backend``.

    The steps (the muscle hangs free; the supply must be on):

    1. fill polarity: command 1.5 V below 5 V for 0.5 s, then 1.5 V above; the side on which the
       pressure rises more fills;
    2. zero: vent fully and wait until the mass has settled on the lower stop; the wiper,
       excitation and pressure voltages there are x = 0 and 0 Pa gauge;
    3. full stroke: fill fully and wait until it has settled on the upper stop (``stroke`` [m]);
       the gain is the wiper change over the stroke; the pressure limit is the full-fill pressure
       once settled (rising by less than 1 kPa/s) + 10 % (a trip that normal use never reaches);
    4. dead band on each side: with the mass held on the upper stop (constant volume) at about
       ``probe_pressure_pa`` gauge, hold each of four commands 0.9-1.5 V from 5 V (beyond any
       MPYE dead band) for ``probe_seconds`` and fit the pressure rate. The rate over the orifice
       flux of :mod:`pam_gym.physics.formulas` at the probe's pressure is proportional to the
       opening, so a straight line through the four points meets zero at the edge of the dead
       band. The neutral voltage is the midpoint of the two edges, each dead band half their
       distance (the edges are what the compensation needs; a dead band's asymmetry is not
       observable from the edges alone).

    ``pressure_span_pa``, ``pressure_shunt_ohm``, ``full_scale_v`` and ``valve_limit_mm2``
    come from the data sheets; ``params`` (default ``PAMParams.bench()``) gives the supply and
    atmospheric pressures and the gas for the orifice flux.

    Safety, as the environment's (the run holds full fill for up to ``settle_timeout``): every
    sample is checked for a pinned wiper or a lost excitation, the 4-20 mA loop outside NAMUR NE 43,
    the gauge pressure above ``pressure_trip_pa`` (default: the supply of ``params`` + 10 %, at most
    the span) and, once both stops are measured, the position beyond them by ``limit_margin_m`` and
    its speed (``safety``: the thresholds, default ``SafetyConfig()``); a check that fires raises
    :class:`CalibrationFault` at once. The backend's safe voltage (its device watchdog's expiration
    state, what its ``close`` writes) follows what is known: 5 V (closed: no side is known to vent)
    until the polarity is measured, then full vent, and at the end the calibration's safe voltage.
    Every exit, an exception included, ends with that safe voltage on the valve, the last command.
    Raises ``DaqError`` when the bench does not respond as a muscle would.
    """
    from pam_gym.hardware.safety import SafetyConfig  # the environment's thresholds (it imports this module)

    params = PAMParams.bench() if params is None else params
    safety = SafetyConfig() if safety is None else safety
    if pressure_trip_pa is None:
        pressure_trip_pa = min(1.1 * (params.supply_pressure - params.atmospheric_pressure), pressure_span_pa)
    if not (math.isfinite(pressure_trip_pa) and 1e3 <= pressure_trip_pa <= 1.05 * pressure_span_pa):
        raise ValueError(f"pressure_trip_pa = {pressure_trip_pa!r} Pa is outside the allowed range "
                         f"[1e3, {1.05 * pressure_span_pa:g}] Pa (positive, within the transmitter's range)")
    gain_loop = pressure_shunt_ohm * LOOP_SPAN_A / pressure_span_pa  # [V/Pa]
    checks = _SensorChecks(pressure_shunt_ohm, gain_loop, pressure_trip_pa, safety.wiper_margin, safety.max_speed)
    sampler = _Sampler(backend, sample_period, checks, stroke)
    window = 0.5
    backend.safe_voltage = 5.0  # until the polarity is known: inside any MPYE dead band, closed
    try:
        # 1. polarity: the fill side raises the pressure (lifting the mass, or towards the supply
        # on the upper stop); the vent side lowers it or, vented already, leaves it
        low = sampler.hold(5.0 - 1.5, 0.5)
        high = sampler.hold(5.0 + 1.5, 0.5)
        rise_low = np.mean([s.pressure for s in low[-10:]]) - np.mean([s.pressure for s in low[:10]])
        rise_high = np.mean([s.pressure for s in high[-10:]]) - np.mean([s.pressure for s in high[:10]])
        if abs(rise_high - rise_low) < 1e3 * gain_loop:
            raise DaqError("calibration: the pressure hardly changed on either side of 5 V "
                           f"({rise_low / gain_loop:.3g} Pa, {rise_high / gain_loop:.3g} Pa): is the supply on "
                           "and the transmitter wired?")
        polarity = 1 if rise_high > rise_low else -1
        full_vent, full_fill = 5.0 - 5.0 * polarity, 5.0 + 5.0 * polarity
        backend.safe_voltage = full_vent
        # 2. zero: vented, on the lower stop
        rest = _settle(sampler, full_vent, window, 2e-4, settle_timeout, "vented, lower stop")
        sampler.hold(full_vent, 1.0)  # the last few pascals out
        rest = sampler.hold(full_vent, window)
        excitation = float(np.mean([s.excitation for s in rest]))
        zero_ratio = float(_ratio(rest).mean())
        pressure_zero = float(np.mean([s.pressure for s in rest]))
        checks.measured(pressure_zero, excitation)
        # 3. full stroke: filled, on the upper stop
        _settle(sampler, full_fill, window, 2e-4, settle_timeout, "filled, upper stop")
        top = sampler.hold(full_fill, window)
        waited = window
        while abs(_pressure_slope(top, 0.0)[0]) > 1e3 * gain_loop:  # the pressure still rising [1 kPa/s]
            if waited > settle_timeout:
                raise DaqError(f"calibration: the pressure did not settle at full fill within {settle_timeout:g} s")
            top = sampler.hold(full_fill, window)
            waited += window
        full_ratio = float(_ratio(top).mean())
        full_pressure = (float(np.mean([s.pressure for s in top])) - pressure_zero) / gain_loop
        gain = (full_ratio - zero_ratio) * excitation / stroke
        if abs(gain) < 1.0:
            raise DaqError(f"calibration: the wiper moved {(full_ratio - zero_ratio) * excitation:.3g} V between the "
                           f"vented and the filled stop, {gain:.3g} V/m over the {stroke:g} m stroke (at least 1 V/m): "
                           "is the potentiometer coupled to the mass, and the mass free to move?")
        checks.stroke(zero_ratio, gain, excitation, limit_margin_m)
        # 4. dead band on each side, at the upper stop around probe_pressure_pa
        target_v = pressure_zero + probe_pressure_pa * gain_loop
        k_choked, k_sub = params.orifice_constants
        patm, supply = params.atmospheric_pressure, params.supply_pressure

        def flux(p_abs: float, filling: bool) -> float:
            pu, pd = (supply, p_abs) if filling else (p_abs, patm)
            return formulas.orifice_flux(pu, min(pd, pu), k_choked, k_sub, params.critical_ratio,
                                         1.0 / params.gamma)

        def to_target() -> None:
            for _ in range(round(5.0 / sample_period)):
                p = sampler.hold(full_vent, sample_period)[-1].pressure
                if p <= target_v:
                    break
            for _ in range(round(5.0 / sample_period)):
                p = sampler.hold(full_fill, sample_period)[-1].pressure
                if p >= target_v:
                    return
            raise DaqError(f"calibration: could not bring the pressure to {probe_pressure_pa:g} Pa gauge")

        edges = {}
        for filling in (True, False):
            sign = polarity if filling else -polarity
            offsets = np.array([0.9, 1.1, 1.3, 1.5])
            normalised = []
            for offset in offsets:
                to_target()
                slope_v, mean_v = _pressure_slope(sampler.hold(5.0 + sign * offset, probe_seconds), 0.05)
                p_abs = (mean_v - pressure_zero) / gain_loop + patm
                normalised.append(abs(slope_v / gain_loop) / flux(p_abs, filling))
            fit_slope, fit_intercept = np.polyfit(offsets, normalised, 1)
            if fit_slope <= 0.0:
                raise DaqError(f"calibration: the {'fill' if filling else 'vent'} flow does not grow with the "
                               "command beyond 0.9 V from 5 V; is the valve connected?")
            edges[filling] = 5.0 + sign * (-fit_intercept / fit_slope)
        neutral = 0.5 * (edges[True] + edges[False])
        band = 0.5 * abs(edges[True] - edges[False])
        try:
            measured = Calibration(
                excitation_v=excitation, position_zero_v=zero_ratio * excitation, position_gain_v_per_m=gain,
                pressure_zero_v=pressure_zero, pressure_span_pa=pressure_span_pa,
                pressure_shunt_ohm=pressure_shunt_ohm, neutral_voltage=neutral, fill_polarity=polarity,
                deadband_fill_v=band, deadband_vent_v=band, full_scale_v=full_scale_v,
                valve_limit_mm2=valve_limit_mm2, position_low_m=-limit_margin_m,
                position_high_m=stroke + limit_margin_m,
                pressure_limit_pa=min(1.1 * full_pressure, pressure_span_pa), safe_voltage=full_vent)
            calibration = measured.replace(safe_voltage=measured.vent_voltage(SAFE_VENT_FRACTION,
                                                                              backend.output_range))
        except ValueError as exc:
            raise DaqError(f"calibration: the bench's measurements make no valid calibration: {exc}") from None
        backend.safe_voltage = calibration.safe_voltage
    finally:
        backend.safe_state()  # the last command: the safe voltage of what has been measured
    return calibration


def open_backend(name: str, *, port: int = 5555, config: str | Path | None = None, host: str = "127.0.0.1",
                 seed: int = 0) -> DaqBackend:
    """The DAQ backend a calibration measures through: ``"emulated"`` (the bench preset in process,
    on a virtual clock), ``"remote"`` (``pam-gym emulator`` at ``host``:``port``) or ``"nidaqmx"``
    (the card of the ``config`` file)."""
    if name == "emulated":
        from pam_gym.hardware.emulated import EmulatedBench

        return EmulatedBench(clock="virtual", seed=seed)
    if name == "remote":
        from pam_gym.hardware.remote import RemoteBackend

        return RemoteBackend(host=host, port=port)
    if name == "nidaqmx":
        from pam_gym.hardware.nidaq import NidaqBackend

        return NidaqBackend.from_config(config)
    raise ValueError(f"backend = {name!r}; allowed: 'emulated', 'remote', 'nidaqmx'")

