"""The emulated bench: the simulated plant behind the voltage-level DAQ interface.

:class:`EmulatedBench` is a :class:`~pam_gym.hardware.backend.DaqBackend` whose
"card" is wired to the plant of :mod:`pam_gym.physics.plant` instead of a
muscle. Everything a real bench adds at the voltage level is modelled here, from
the true wiring and sensors in a :class:`BenchTruth` (what a calibration must
recover):

* the MPYE valve: the opening follows the command's distance from the true
  neutral voltage, on the fill side for ``fill_polarity`` ``+1`` above it, with
  a dead band on each side and the full opening ``full_scale`` volts from
  neutral (0 V and 10 V are full flow each way); 16-bit DAC on 0-10 V;
* the command latency: a host write reaches the valve
  ``sensing.command_delay_periods`` control periods (of ``control_period``) later (a queue);
* the sensors: the potentiometer's wiper (``position_zero + position_gain x``)
  and its excitation, the 4-20 mA pressure transmitter across its shunt, each
  with Gaussian noise (``sensing.position_noise`` through the potentiometer gain,
  ``sensing.pressure_noise`` through the transmitter gain; the excitation gets the
  wiper's noise in volts) and a 16-bit ADC on +-10 V;
* a device-side watchdog with NI-DAQmx's rules and injectable faults (:data:`FAULTS`).

With the default truth (:meth:`BenchTruth.for_params`) the volts-to-opening map
is linear, ``opening = fill_polarity (V - neutral) / full_scale max_valve_area``,
and the plant integrated is ``params`` itself (the latency and the noise are
modelled here), so the bench is the same plant as the simulation of ``params``
and ``sensing`` at ``dt = control_period`` with that action. The dead band stays in the plant
core, which places it after the spool lag as the simulation does: a truth with
other dead bands is mapped onto it by a piecewise-linear spool characteristic
(exact without lag; with the 1.6 ms lag the asymmetric case lags in that warped
coordinate, a negligible difference).

Time: the plant advances lazily to ``clock.now()`` on every call, in whole
``physics_dt`` steps on a fixed grid from the bench's start; a command takes
effect at the first grid instant at or after its write time plus the latency.
With a :class:`VirtualClock` a run is deterministic for a seed, bit for bit;
with the :class:`MonotonicClock` it runs in real time (dry runs, the socket
server of :mod:`pam_gym.hardware.remote`). Events between calls (the
watchdog's expiry) are applied at their own instant on the grid, however late
the next call comes.

The safe state: venting, at half of the vent side's travel beyond its dead band
(2.35 V with the default truth). Venting empties the muscle, so the mass comes
down at the vent-limited 11-29 mm/s onto its lower stop and no pneumatic energy
is left stored; neutral would hold the mass but leaves the muscle charged, leaks,
and depends on an exact neutral voltage that drifts (``neutral_shift``): a
"closed" command 1 V off neutral fills. Half the vent travel stays venting for
any neutral drift smaller than 2.3 V, yet opens the vent only partly, so the
descent is gentle. The hardware environment sets :attr:`safe_voltage` from its
calibration; the default here is computed from the truth.

Faults (``inject(name, **options)``, ``clear(name=None)``):

======================  =====================================================================
``wire_break``          the wiper or a wire opens: the position input reads ~0 V
                        (``pinned="low"``, pulled down, the default) or the excitation
                        (``pinned="high"``)
``pressure_loop_open``  the 4-20 mA loop is open: 0 mA, the pressure input reads ~0 V
                        (below NAMUR NE 43's 3.6 mA = 0.90 V)
``over_pressure``       the supply regulator fails high (``supply`` [Pa abs], default 9 bar)
                        and the spool sticks at full fill: the chamber pressure climbs
                        whatever is commanded (commands are still recorded)
``daq_timeout``         ``read()`` waits ``timeout`` [s] (default 0.1, on the clock) and
                        raises ``DaqTimeoutError``
``disconnect``          every device call raises ``DaqDisconnectedError`` (``close`` returns
                        quietly); at the moment of the disconnect the device goes to the safe
                        voltage, recorded as its last command, as a card's watchdog or a USB
                        link with a safe power-up state would
``latency_spike``       each ``read()`` takes an extra ``delay`` [s] (default 0.02) on the clock
``neutral_shift``       the valve's true neutral moves by ``shift`` [V] (default 1.0) so that a
                        command at the old neutral fills by that much (against the polarity)
``stuck_mass``          the mass jams: position and velocity frozen while active (the
                        pressure still follows the valve)
======================  =====================================================================

Device-side commands (the watchdog's and the disconnect's safe voltage) act at
once; host writes go through the latency. Either kind is appended to
:attr:`EmulatedBench.command_history`.

The watchdog (``watchdog_timeout``) follows NI-DAQmx's rules, as the backend interface
states them (:mod:`pam_gym.hardware.backend`): its timer starts at the first write after
``safe_state()`` (the card's power-up state is safe, so it starts stopped) and only
``kick_watchdog()`` restarts it: a write is not a kick. On expiry the device drives the safe
voltage at once and locks: writes and kicks raise ``DaqWatchdogError`` until
``clear_expiration()``; ``safe_state()`` stops the timer (quietly, when it has expired).
``trip()`` is the same expiry, now.

A bench is not thread-safe: :class:`pam_gym.hardware.remote.EmulatorServer`
serialises the requests of its connections with a lock.
"""

from __future__ import annotations

import math
from collections import deque
import dataclasses
from dataclasses import dataclass

import numpy as np

from pam_gym.hardware.backend import (Clock, DaqBackend, DaqDisconnectedError, DaqSample, DaqTimeoutError,
                                      DaqWatchdogError, MonotonicClock, VirtualClock)
from pam_gym.physics import formulas, plant
from pam_gym.physics.params import PAMParams
from pam_gym.physics.plant import PlantBatch
from pam_gym.physics.valve import CommandVoltage, jump
from pam_gym.task import Sensing

__all__ = ["BenchTruth", "EmulatedBench", "FAULTS", "SAFE_VENT_FRACTION"]

#: The injectable faults, with their options and defaults (see the module docstring).
FAULT_OPTIONS: dict[str, dict[str, object]] = {
    "wire_break": {"pinned": "low"},
    "pressure_loop_open": {},
    "over_pressure": {"supply": 9.0e5},
    "daq_timeout": {"timeout": 0.1},
    "disconnect": {},
    "latency_spike": {"delay": 0.02},
    "neutral_shift": {"shift": 1.0},
    "stuck_mass": {},
}
FAULTS = tuple(FAULT_OPTIONS)
#: The default safe voltage vents at this fraction of the vent side's travel beyond its dead band.
SAFE_VENT_FRACTION = 0.5
#: NAMUR NE 43 saturation of a healthy transmitter's output [A]: it never leaves 3.8-20.5 mA.
LOOP_SIGNAL_RANGE = (3.8e-3, 20.5e-3)
_SPAN_CURRENT = 16.0e-3  # [A], 4-20 mA
_GRID_SLACK = 1e-6  # [physics steps]: float slack when a time is placed on the integration grid


def _check(name: str, value, low: float, high: float, unit: str, *, closed_low: bool = True,
           closed_high: bool = True) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} = {value!r} must be a real number in {unit}")
    ok_low = value >= low if closed_low else value > low
    ok_high = value <= high if closed_high else value < high
    if not (math.isfinite(value) and ok_low and ok_high):
        interval = f"{'[' if closed_low else '('}{low:g}, {high:g}{']' if closed_high else ')'}"
        raise ValueError(f"{name} = {value!r} is outside the allowed range {interval} {unit}")


@dataclass(frozen=True)
class BenchTruth:
    """The true wiring and sensors of an emulated bench: what a calibration must recover.

    Fields (units):

    =====================  ======  ===============================================================
    neutral_voltage        V       valve command with the spool centred (closed)
    fill_polarity          -       +1: volts above neutral fill the muscle; -1: below
    deadband_fill          V       dead band on the fill side of neutral
    deadband_vent          V       dead band on the vent side of neutral
    full_scale             V       distance from neutral of the full opening (both sides)
    excitation             V       potentiometer excitation (default 9.8 V: headroom below the ADC's
                                   +10 V, so that a wire pinned at the excitation still reads)
    position_zero          V       wiper voltage at x = 0
    position_gain          V/m     wiper volts per metre of contraction
    pressure_span          Pa      gauge pressure of the transmitter's 20 mA
    pressure_zero_current  A       transmitter current at 0 Pa gauge (nominally 4 mA)
    shunt_resistance       ohm     resistor the loop current is read across
    adc_bits, adc_range    -, V    inputs: ``adc_bits`` over +-``adc_range``
    dac_bits, dac_range    -, V    valve output: ``dac_bits`` over [0, ``dac_range``]
    =====================  ======  ===============================================================
    """

    neutral_voltage: float = 5.05
    fill_polarity: int = 1
    deadband_fill: float = 0.4
    deadband_vent: float = 0.4
    full_scale: float = 5.0
    excitation: float = 9.8
    position_zero: float = 0.5
    position_gain: float = 90.0
    pressure_span: float = 1.0e6
    pressure_zero_current: float = 4.05e-3
    shunt_resistance: float = 250.0
    adc_bits: int = 16
    adc_range: float = 10.0
    dac_bits: int = 16
    dac_range: float = 10.0

    @classmethod
    def for_params(cls, params: PAMParams, **overrides) -> "BenchTruth":
        """The default truth with dead bands of ``params.valve_deadband`` of the full scale on each
        side (the same valve as the simulation of ``params``); ``overrides`` change fields on top."""
        full_scale = overrides.get("full_scale", cls.full_scale)
        band = params.valve_deadband * full_scale
        return cls(**{"deadband_fill": band, "deadband_vent": band, **overrides})

    def __post_init__(self) -> None:
        if self.fill_polarity not in (1, -1) or isinstance(self.fill_polarity, bool):
            raise ValueError(f"BenchTruth.fill_polarity = {self.fill_polarity!r} must be +1 or -1")
        for name in ("adc_bits", "dac_bits"):
            bits = getattr(self, name)
            if isinstance(bits, bool) or not isinstance(bits, (int, np.integer)) or not 8 <= bits <= 24:
                raise ValueError(f"BenchTruth.{name} = {bits!r} must be an integer in [8, 24]")
        _check("BenchTruth.adc_range", self.adc_range, 0.0, 100.0, "V", closed_low=False)
        _check("BenchTruth.dac_range", self.dac_range, 0.0, 100.0, "V", closed_low=False)
        _check("BenchTruth.full_scale", self.full_scale, 0.0, self.dac_range, "V", closed_low=False)
        _check("BenchTruth.neutral_voltage", self.neutral_voltage, 0.0, self.dac_range, "V",
               closed_low=False, closed_high=False)
        for name in ("deadband_fill", "deadband_vent"):
            _check(f"BenchTruth.{name}", getattr(self, name), 0.0, self.full_scale, "V (below full_scale)",
                   closed_high=False)
        low_band = self.deadband_vent if self.fill_polarity == 1 else self.deadband_fill
        high_band = self.deadband_fill if self.fill_polarity == 1 else self.deadband_vent
        if not (self.neutral_voltage - low_band > 0.0 and self.neutral_voltage + high_band < self.dac_range):
            raise ValueError(f"BenchTruth: the dead band [{self.neutral_voltage - low_band:g}, "
                             f"{self.neutral_voltage + high_band:g}] V around neutral_voltage = "
                             f"{self.neutral_voltage:g} V must lie inside the output range (0, {self.dac_range:g}) V")
        _check("BenchTruth.excitation", self.excitation, 0.0, self.adc_range, "V (within the ADC range)",
               closed_low=False)
        _check("BenchTruth.position_zero", self.position_zero, 0.0, self.excitation, "V (within the excitation)")
        _check("BenchTruth.position_gain", self.position_gain, 0.0, 1.0e4, "V/m", closed_low=False)
        _check("BenchTruth.pressure_span", self.pressure_span, 1.0e4, 1.0e8, "Pa")
        _check("BenchTruth.pressure_zero_current", self.pressure_zero_current, 3.8e-3, 4.2e-3,
               "A (a transmitter's 4 mA, within NAMUR NE 43's 3.8-4.2 mA)")
        _check("BenchTruth.shunt_resistance", self.shunt_resistance, 1.0,
               self.adc_range / LOOP_SIGNAL_RANGE[1], "ohm (20.5 mA must stay within the ADC range)")
        object.__setattr__(self, "_voltage", CommandVoltage(self.neutral_voltage, self.fill_polarity,
                                                           self.deadband_fill, self.deadband_vent, self.full_scale))

    @property
    def command_voltage(self) -> CommandVoltage:
        """The true valve's command voltage (neutral, polarity, dead bands, full scale)."""
        return self._voltage

    @property
    def adc_step(self) -> float:
        """One ADC code [V]: 2 adc_range / 2^adc_bits."""
        return 2.0 * self.adc_range / 2**self.adc_bits

    @property
    def dac_step(self) -> float:
        """One DAC code [V]: dac_range / 2^dac_bits."""
        return self.dac_range / 2**self.dac_bits

    @property
    def pressure_gain(self) -> float:
        """Volts across the shunt per pascal of gauge pressure [V/Pa]."""
        return _SPAN_CURRENT / self.pressure_span * self.shunt_resistance

    def vent_voltage(self, fraction: float) -> float:
        """The command [V] that vents at ``fraction`` (0-1) of the vent side's travel beyond its dead band."""
        _check("fraction", fraction, 0.0, 1.0, "-")
        distance = jump(fraction, self.deadband_vent, self.full_scale)
        return float(min(max(self.neutral_voltage - self.fill_polarity * distance, 0.0), self.dac_range))


class EmulatedBench(DaqBackend):
    """The plant behind the voltage interface of a DAQ card (see the module docstring).

    Args:
        params: the plant (default ``PAMParams.bench()``); its ``valve_deadband`` gives the
            default dead bands of the truth.
        sensing: the loop (default ``Sensing.bench()``): its ``command_delay_periods`` of
            ``control_period`` are the command latency, its noise the sensors' noise.
        control_period: [s] the host loop's period the latency counts (default 1 ms; the
            hardware environment passes its ``dt``).
        truth: the wiring and sensors (default ``BenchTruth.for_params(params)``).
        clock: ``"virtual"`` (a new :class:`VirtualClock`), ``"real"`` (a
            :class:`MonotonicClock`) or a clock object.
        seed: seed of the sensor noise (None: fresh entropy).
        safe_voltage: the safe state's command [V] (default: venting, see the module docstring).
        physics_dt: RK4 step of the plant [s], in (0, 1e-3].
        watchdog_timeout: [s] the device goes to the safe voltage and locks when its running
            timer was not kicked for this long (module docstring); None: no watchdog.

    Attributes:
        command_history: list of (t [s], volts [V]) of every valve command received, the
            device's own safe commands included (read it, do not modify it).
        truth, params, sensing, physics_dt, watchdog_timeout.
    """

    def __init__(self, params: PAMParams | None = None, truth: BenchTruth | None = None, *,
                 sensing: Sensing | None = None, control_period: float = 1e-3,
                 clock: str | Clock = "virtual", seed: int | None = 0, safe_voltage: float | None = None,
                 physics_dt: float = 1e-4, watchdog_timeout: float | None = None) -> None:
        params = PAMParams.bench() if params is None else params
        if not isinstance(params, PAMParams):
            raise TypeError(f"params = {params!r} must be a pam_gym.PAMParams or None")
        sensing = Sensing.bench() if sensing is None else sensing
        if not isinstance(sensing, Sensing):
            raise TypeError(f"sensing = {sensing!r} must be a pam_gym.Sensing or None")
        _check("control_period", control_period, 0.0, 1.0, "s", closed_low=False)
        truth = BenchTruth.for_params(params) if truth is None else truth
        if not isinstance(truth, BenchTruth):
            raise TypeError(f"truth = {truth!r} must be a BenchTruth or None")
        wiper_top = truth.position_zero + truth.position_gain * params.stroke
        if wiper_top > truth.excitation:
            raise ValueError(f"BenchTruth: the wiper at the full stroke, position_zero + position_gain * stroke = "
                             f"{wiper_top:g} V, exceeds the excitation {truth.excitation:g} V")
        _check("physics_dt", physics_dt, 0.0, 1e-3, "s", closed_low=False)
        if watchdog_timeout is not None:
            _check("watchdog_timeout", watchdog_timeout, 0.0, 60.0, "s", closed_low=False)
        if isinstance(clock, str):
            if clock not in ("virtual", "real"):
                raise ValueError(f"clock = {clock!r} must be 'virtual', 'real' or a clock object")
            clock = VirtualClock() if clock == "virtual" else MonotonicClock()
        elif not (callable(getattr(clock, "now", None)) and callable(getattr(clock, "sleep_until", None))):
            raise TypeError(f"clock = {clock!r} must be 'virtual', 'real' or have now() and sleep_until(deadline)")
        self.params = params
        self.sensing = sensing
        self.truth = truth
        self.physics_dt = float(physics_dt)
        self.watchdog_timeout = None if watchdog_timeout is None else float(watchdog_timeout)
        super().__init__(truth.vent_voltage(SAFE_VENT_FRACTION) if safe_voltage is None else safe_voltage, clock)
        # the plant core integrates the valve lag and dead band; latency and noise are modelled here
        self._plant_params = params
        self._plants = PlantBatch(self._plant_params, physics_dt=self.physics_dt)
        self._rng = np.random.default_rng(seed)
        self._latency = sensing.delay_seconds(float(control_period))
        self._position_noise_v = sensing.position_noise * truth.position_gain
        self._pressure_noise_v = sensing.pressure_noise * truth.pressure_gain
        self._t0 = float(clock.now())
        self._steps = 0  # plant time = t0 + steps * physics_dt
        self._pending: deque[tuple[int, float]] = deque()  # (grid step it acts from, DAC volts)
        self._valve_volts = self._dac(self.safe_voltage)  # the card's power-up state: safe
        self._command = np.zeros(1)
        self._last_kick = self._t0
        self._watchdog_running = False  # the power-up state is safe: the timer starts at the first write
        self._watchdog_expired = False
        self._faults: dict[str, dict[str, object]] = {}
        self._closed = False
        self.command_history: list[tuple[float, float]] = []

    def reseed(self, seed: int | None) -> None:
        """Restart the sensor noise from ``seed`` (the env's ``reset(seed=...)``: one seed, one episode)."""
        self._rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------ interface
    def read(self) -> DaqSample:
        self._check_reachable()
        if "daq_timeout" in self._faults:
            timeout = self._faults["daq_timeout"]["timeout"]
            self.clock.sleep_until(self.clock.now() + timeout)
            self._advance()
            raise DaqTimeoutError(f"emulated DAQ: read timed out after {timeout:g} s (fault 'daq_timeout')")
        if "latency_spike" in self._faults:
            self.clock.sleep_until(self.clock.now() + self._faults["latency_spike"]["delay"])
        t = self._advance()
        truth = self.truth
        x, p = self._plants.state[0, 0], self._plants.state[0, 2]
        noise = self._rng.standard_normal(3)
        excitation = truth.excitation + self._position_noise_v * noise[1]
        wire_break = self._faults.get("wire_break")
        if wire_break is None:
            position = truth.position_zero + truth.position_gain * x + self._position_noise_v * noise[0]
        elif wire_break["pinned"] == "low":
            position = self._position_noise_v * noise[0]
        else:
            position = excitation + self._position_noise_v * noise[0]
        if "pressure_loop_open" in self._faults:
            current = 0.0
        else:
            current = truth.pressure_zero_current + _SPAN_CURRENT * (p - self._plant_params.atmospheric_pressure) \
                / truth.pressure_span
            current = min(max(current, LOOP_SIGNAL_RANGE[0]), LOOP_SIGNAL_RANGE[1])
        pressure = current * truth.shunt_resistance + self._pressure_noise_v * noise[2]
        return DaqSample(t=t, position=self._adc(position), excitation=self._adc(excitation),
                         pressure=self._adc(pressure))

    def write_valve(self, volts: float) -> None:
        value = self.check_output(volts)
        self._check_reachable()
        t = self._advance()
        self._check_unlocked("write")
        if not self._watchdog_running:
            self._watchdog_running, self._last_kick = True, t
        self._host_write(t, value)

    def _host_write(self, t: float, value: float) -> None:
        """A host write at ``t``: recorded now, at the valve after the latency."""
        self.command_history.append((t, value))
        start = math.ceil((t + self._latency - self._t0) / self.physics_dt - _GRID_SLACK)
        self._pending.append((max(start, self._steps), self._dac(value)))

    def safe_state(self) -> None:
        """The safe voltage, and the watchdog's timer stopped; quiet when it has expired (the device
        holds the safe voltage then)."""
        self._check_reachable()
        t = self._advance()
        self._watchdog_running = False
        if not self._watchdog_expired:
            self._host_write(t, self.check_output(self.safe_voltage))

    def kick_watchdog(self) -> None:
        self._check_reachable()
        t = self._advance()
        self._check_unlocked("reset the watchdog timer")
        self._last_kick = t

    @property
    def watchdog_expired(self) -> bool:
        self._advance()
        return self._watchdog_expired

    def clear_expiration(self) -> None:
        """Unlock after an expiry (or a trip): the safe voltage is written, the timer stays stopped."""
        self._check_reachable()
        t = self._advance()
        if self._watchdog_expired:
            self._watchdog_expired = self._watchdog_running = False
            self._host_write(t, self.check_output(self.safe_voltage))

    def trip(self) -> None:
        """Expire the watchdog now: the device's safe voltage at once, the output locked."""
        self._check_reachable()
        t = self._advance()
        self._watchdog_running = False
        if not self._watchdog_expired:
            self._watchdog_expired = True
            self._device_command(t, self.safe_voltage)

    def close(self) -> None:
        """Go to the safe voltage and close; idempotent, and quiet when the device is disconnected."""
        if self._closed:
            return
        if "disconnect" not in self._faults:
            self.safe_state()
        self._closed = True

    # ------------------------------------------------------------------ emulator side
    @property
    def active_faults(self) -> dict[str, dict[str, object]]:
        """The injected faults and their options (a copy)."""
        return {name: dict(options) for name, options in self._faults.items()}

    @property
    def valve_voltage(self) -> float:
        """The voltage at the valve now [V] (after the latency and the DAC)."""
        self._advance()
        return self._valve_volts

    def inject(self, name: str, **options) -> None:
        """Start fault ``name`` (one of :data:`FAULTS`) with its options (see the module docstring)."""
        if name not in FAULT_OPTIONS:
            raise ValueError(f"unknown fault {name!r}; the faults are {list(FAULTS)}")
        allowed = FAULT_OPTIONS[name]
        unknown = sorted(set(options) - set(allowed))
        if unknown:
            raise ValueError(f"fault {name!r} has no options {unknown}; its options are {sorted(allowed) or 'none'}")
        settings = {**allowed, **options}
        if name == "wire_break" and settings["pinned"] not in ("low", "high"):
            raise ValueError(f"wire_break pinned = {settings['pinned']!r} must be 'low' or 'high'")
        if name == "over_pressure":
            _check("over_pressure supply", settings["supply"], self._plant_params.atmospheric_pressure, 2.0e6,
                   "Pa abs", closed_low=False)
        if name in ("daq_timeout", "latency_spike"):
            key = "timeout" if name == "daq_timeout" else "delay"
            _check(f"{name} {key}", settings[key], 0.0, 10.0, "s", closed_low=False)
        if name == "neutral_shift":
            _check("neutral_shift shift", settings["shift"], -self.truth.full_scale, self.truth.full_scale, "V")
        t = self._advance()
        self._faults[name] = settings
        if name == "over_pressure":
            self._plants.set_params(0, self._plant_params.replace(supply_pressure=float(settings["supply"])))
        elif name == "disconnect":
            self._watchdog_running = False
            self._device_command(t, self.safe_voltage)

    def clear(self, name: str | None = None) -> None:
        """End fault ``name`` (None: every fault); clearing one that is not active does nothing."""
        if name is not None and name not in FAULT_OPTIONS:
            raise ValueError(f"unknown fault {name!r}; the faults are {list(FAULTS)}")
        self._advance()
        names = list(self._faults) if name is None else [name]
        for fault in names:
            if self._faults.pop(fault, None) is None:
                continue
            if fault == "over_pressure":
                self._plants.set_params(0, self._plant_params)
            elif fault == "stuck_mass":
                plant.set_contacts(self._plants.state, self._plants.contact, self._plants.rows)
            elif fault == "disconnect":  # the link is back, the valve safe: the watchdog starts afresh
                self._watchdog_expired = False

    def true_state(self) -> dict[str, float]:
        """The plant's state now: x [m], v [m/s], p [Pa abs], t [s] (the plant's time on the clock)."""
        self._advance()
        state = self._plants.state[0]
        return {"x": float(state[0]), "v": float(state[1]), "p": float(state[2]),
                "t": self._t0 + self._steps * self.physics_dt}

    # ------------------------------------------------------------------ internals
    def _check_reachable(self) -> None:
        if self._closed:
            raise DaqDisconnectedError("emulated DAQ: the bench is closed")
        if "disconnect" in self._faults:
            raise DaqDisconnectedError("emulated DAQ: the device is disconnected (fault 'disconnect')")

    def _check_unlocked(self, doing: str) -> None:
        if self._watchdog_expired:
            raise DaqWatchdogError(f"emulated DAQ: cannot {doing}: the watchdog expired and holds the valve at the "
                                   f"safe voltage {self.safe_voltage:g} V; clear_expiration() once it is safe")

    def _adc(self, volts: float) -> float:
        step = self.truth.adc_step
        half = 2 ** (self.truth.adc_bits - 1)
        return float(min(max(round(volts / step), -half), half - 1) * step)

    def _dac(self, volts: float) -> float:
        step = self.truth.dac_step
        return float(min(max(round(volts / step), 0), 2**self.truth.dac_bits - 1) * step)

    def _device_command(self, t: float, volts: float) -> None:
        """The device's own command: at once, overriding anything still in the latency queue."""
        self.command_history.append((t, float(volts)))
        self._pending.clear()
        self._valve_volts = self._dac(volts)

    def _spool(self) -> float:
        """The signed spool command [m^2] for the voltage at the valve (see the module docstring)."""
        truth, area = self.truth, self._plant_params.max_valve_area
        if "over_pressure" in self._faults:
            return area
        voltage = truth.command_voltage
        if "neutral_shift" in self._faults:
            shifted = truth.neutral_voltage - truth.fill_polarity * self._faults["neutral_shift"]["shift"]
            voltage = dataclasses.replace(voltage, neutral=shifted)
        core_band = self._plant_params.valve_deadband * area
        travel = voltage.travel(self._valve_volts)
        if travel != 0.0:  # beyond the dead band: past the core's band, as far in as the volts are
            return math.copysign(jump(abs(travel), core_band, area), travel)
        # inside it: through the core's band in proportion, so that the spool's lag stays continuous
        relative = voltage.offset(self._valve_volts)
        band = voltage.band(relative)
        return math.copysign(core_band * abs(relative) / band if band > 0.0 else 0.0, relative)

    def _advance(self) -> float:
        """Bring the plant to the clock's now, applying queued commands and the watchdog; returns now."""
        now = float(self.clock.now())
        target = math.floor((now - self._t0) / self.physics_dt + _GRID_SLACK)
        while True:
            expiry = None
            if self.watchdog_timeout is not None and self._watchdog_running and not self._watchdog_expired \
                    and "disconnect" not in self._faults:
                expiry_time = self._last_kick + self.watchdog_timeout
                if expiry_time <= now:
                    expiry = (max(math.ceil((expiry_time - self._t0) / self.physics_dt - _GRID_SLACK), self._steps),
                              expiry_time)
            next_command = self._pending[0][0] if self._pending else None
            candidates = [s for s in (next_command, None if expiry is None else expiry[0]) if s is not None]
            event = min(candidates) if candidates else None
            if event is None or event > target:
                self._integrate(target - self._steps)
                return now
            self._integrate(event - self._steps)
            if expiry is not None and expiry[0] == event:
                self._watchdog_expired, self._watchdog_running = True, False
                self._device_command(expiry[1], self.safe_voltage)
            else:
                while self._pending and self._pending[0][0] <= self._steps:
                    self._valve_volts = self._pending.popleft()[1]

    def _integrate(self, n: int) -> None:
        if n <= 0:
            return
        plants, h = self._plants, self.physics_dt
        self._command[0] = self._spool()
        if "stuck_mass" not in self._faults:
            plant.advance(plants.state, plants.contact, plants.rows, self._command, h, n)
        else:
            # A jam: hold the mass as the core holds it on a stop (x fixed, v = 0, the
            # pressure integrated), on the side the net force pushes it to.
            state, params = plants.state, self._plant_params
            for _ in range(n):
                x, p = state[0, 0], state[0, 2]
                net = formulas.muscle_force(float(params.effective_area(x)), p, params.atmospheric_pressure) \
                    - params.mass * params.gravity
                plants.contact[0] = plant.UPPER if net > 0.0 else plant.LOWER
                plant.advance(state, plants.contact, plants.rows, self._command, h, 1)
                state[0, 0], state[0, 1] = x, 0.0
        self._steps += n

    def __repr__(self) -> str:
        return (f"EmulatedBench(truth={self.truth!r}, physics_dt={self.physics_dt!r}, "
                f"watchdog_timeout={self.watchdog_timeout!r}, safe_voltage={self.safe_voltage!r})")

