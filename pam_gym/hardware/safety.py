"""The safety layer of the hardware environment: checked every tick, outside the policy's reach.

The environment runs :class:`SafetyMonitor` on every sample before the policy
sees it, the :class:`Watchdog` between steps, and :data:`EXIT_GUARD` around the
whole process. Any of them can latch a fault; a latched fault puts the valve
at the backend's safe voltage (the last command the device receives), ends the
episode with ``info["fault"]`` naming it, and makes the next ``step`` raise
:class:`BenchFault` until ``reset``.

Faults (the names of the emulated bench's injected faults are used for the
conditions they cause):

======================  ==============================================================================
``wire_break``          the wiper reads within 1 % of 0 V or of the excitation, or the excitation
                        is below half its calibrated value (a broken wiper, wire or supply)
``pressure_loop_open``  the 4-20 mA loop current is below 3.6 mA (NAMUR NE 43: a loop or device fault)
``over_pressure``       the gauge pressure is above the calibration's trip (also while ``reset``
                        settles), the loop current above 21 mA (NAMUR NE 43's high fault band lies
                        far above any trip), the pressure runs away towards the supply while the
                        valve is commanded to vent, or the valve delivers more fill than any neutral
                        drift explains (over half its full opening beyond the command): a stuck
                        spool or a failed regulator, before the pressure reaches the trip
``position_limit``      the measured position is above the soft upper limit, ``soft_limit_margin``
                        below the upper stop (the lower stop is where the mass rests, vented)
``position_implausible`` the measured position is outside the calibration's limits beyond the
                        stops (a sensor or calibration fault: the mass cannot be there)
``implausible_speed``   the position moved faster than ``max_speed`` between two samples
``stuck_mass``          during an episode: the mass stays put while the pressure is far from the one
                        that holds it there (on a stop: on the side that should move it off); in
                        ``reset``: the mass does not settle on the lower stop within the timeout
``neutral_shift``       the valve delivers a different opening than its calibrated model for the
                        command (:class:`ValvePlausibility`), persistently: its neutral has moved
``latency_spike``       the overrun policy of :mod:`pam_gym.hardware.realtime` was exceeded
``daq_timeout``         the DAQ raised ``DaqTimeoutError``
``disconnect``          the DAQ raised ``DaqDisconnectedError`` (the device goes safe on its own)
``watchdog``            ``step`` was not called within ``watchdog_periods`` control periods
``emergency_stop``      ``env.emergency_stop()`` was called
``interrupted``         KeyboardInterrupt (Ctrl-C) or SIGTERM during the episode
``exception``           any other exception inside ``step`` or ``reset`` (re-raised after going safe)
======================  ==============================================================================

Clearing a fault: the faults of the program driving the environment (:data:`SOFTWARE_FAULTS`:
``watchdog``, ``interrupted``, ``exception``: a slow or failed policy call, Ctrl-C) clear on the
next ``reset``, whose settling checks the bench afresh. Every other fault was reported by the bench
or the machine, and its cause may still be there (a shifted neutral, a failed regulator, a loaded
machine, an operator's emergency stop): ``reset`` refuses to start until it is acknowledged by
name, ``reset(options={"acknowledge": "neutral_shift"})``, once the cause has been seen to.
"""

from __future__ import annotations

import atexit
import math
import signal
import threading
import time
import weakref
from dataclasses import dataclass
from typing import Callable

import numpy as np

from pam_gym.hardware.calibration import NAMUR_HIGH_A, NAMUR_LOW_A, Calibration
from pam_gym.physics import formulas, plant
from pam_gym.physics.params import PAMParams
from pam_gym.physics.plant import PlantBatch
from pam_gym.physics.valve import deadband_jump

__all__ = ["BenchFault", "FAULT_NAMES", "SOFTWARE_FAULTS", "SafetyConfig", "SafetyMonitor", "ValvePlausibility",
           "Watchdog", "ExitGuard", "EXIT_GUARD"]

FAULT_NAMES = ("wire_break", "pressure_loop_open", "over_pressure", "position_limit", "position_implausible",
               "implausible_speed", "stuck_mass", "neutral_shift", "latency_spike", "daq_timeout", "disconnect",
               "watchdog", "emergency_stop", "interrupted", "exception")
#: Faults of the program driving the environment: the next ``reset`` clears them (module docstring).
SOFTWARE_FAULTS = frozenset({"watchdog", "interrupted", "exception"})
#: A valve that delivers more fill than this fraction of its full opening beyond the command is no
#: drifted neutral (the safe state is laid out for drifts up to half the span): a stuck spool or a
#: failed regulator, ``over_pressure``.
RUNAWAY_OPENING_FRACTION = 0.5


#: [s] time constant of the smoothed sensitivity in :class:`ValvePlausibility`.
SENSITIVITY_SMOOTHING = 0.1
#: [Pa per mm^2 per control period] below this rms sensitivity the valve check abstains.
MIN_SENSITIVITY = 3.0


class BenchFault(RuntimeError):
    """A latched bench fault: ``fault`` is its name (one of :data:`FAULT_NAMES`)."""

    def __init__(self, fault: str, message: str) -> None:
        super().__init__(f"bench fault {fault!r}: {message}")
        self.fault, self.message = fault, message


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the per-tick checks (SI units).

    Attributes:
        wiper_margin: the wiper within this fraction of 0 or of the excitation is a wire break.
        max_speed: [m/s] a faster position change between samples is implausible (free fall
            over the stroke reaches 1.4 m/s).
        stuck_seconds: [s] how long the stuck-mass condition must hold.
        stuck_speed: [m/s] below this filtered speed the mass counts as still.
        stuck_force: [N] the muscle's force must differ by more than this from the weight (a
            free mass at rest is off by its friction, 2 N on the bench, and m a at a turn).
        stop_band: [m] within this of a stop the mass may rest on it: there only a pressure that
            should move it off the stop counts for the stuck-mass check.
        neutral_shift_threshold: [mm^2] the opening error that is a neutral shift: 0.55 mm^2 is
            0.4 V of command on the MPYE (4.6 V from the dead band's edge to full opening). On
            the emulated bench at its default noise the healthy estimate stays within 0.35 mm^2
            (PID, SMC, PID-DNN on the 20 s sine); a 0.5 V shift reads 0.7-0.9 mm^2, 1 V about 1.5.
        plausibility_time: [s] time constant of the valve check's averaging; it starts judging
            after twice that (the lift-off from the stop is a transient the model follows less well).
        plausibility_persistence: [s] how long the opening error must stay above the threshold
            (the faster, specific checks below name their faults first).
        runaway_rate: [Pa/s] a pressure rising faster than this (filtered over 50 ms) while the
            valve is commanded to vent at half its opening or more is a runaway towards the supply
            (a stuck spool or a failed regulator): ``over_pressure`` before the trip is reached.
        runaway_seconds: [s] how long the runaway must last.
        soft_limit_margin: [m] the soft upper limit lies this far below the upper stop (the
            references stay 15 mm or more below it); above it the episode ends (``position_limit``).
    """

    wiper_margin: float = 0.01
    max_speed: float = 2.0
    stuck_seconds: float = 0.3
    stuck_speed: float = 2e-3
    stuck_force: float = 10.0
    stop_band: float = 2e-3
    neutral_shift_threshold: float = 0.55
    plausibility_time: float = 1.0
    plausibility_persistence: float = 0.3
    runaway_rate: float = 2e4
    runaway_seconds: float = 0.1
    soft_limit_margin: float = 5e-3

    def __post_init__(self) -> None:
        for name, low, high in (("wiper_margin", 0.0, 0.2), ("max_speed", 0.01, 100.0),
                                ("stuck_seconds", 0.0, 60.0), ("stuck_speed", 0.0, 1.0),
                                ("stuck_force", 0.0, 1e4), ("stop_band", 0.0, 0.05),
                                ("neutral_shift_threshold", 0.01, 100.0), ("plausibility_time", 0.01, 60.0),
                                ("plausibility_persistence", 0.0, 60.0), ("runaway_rate", 1e3, 1e8),
                                ("runaway_seconds", 0.0, 10.0), ("soft_limit_margin", 0.0, 0.05)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and low <= value <= high):
                raise ValueError(f"SafetyConfig.{name} = {value!r} is outside the allowed range [{low:g}, {high:g}]")


class ValvePlausibility:
    """Detects a shifted valve neutral: the opening the pressure shows against the one commanded.

    Every tick a one-step prediction by the plant core (:class:`~pam_gym.physics.plant.PlantBatch`,
    from the measured position, velocity estimate and pressure) gives the pressure change that
    the commanded opening should cause, and its sensitivity to the opening (a second plant with
    0.1 mm^2 more). The residual ``r`` (measured minus predicted change) is regressed on the
    sensitivity ``s`` with exponential weights of time constant ``time_constant``:
    ``opening error = sum(s' r) / sum(s' s)``, with ``s'`` the sensitivity smoothed over
    0.1 s, so that the noise of consecutive residuals (a change of a noisy pressure)
    telescopes even when the command flips between fill and vent; the newest residual's noise
    is averaged out over 0.1 s too. Where the opening barely moves the pressure (``s`` small)
    the estimate holds still. A neutral shifted by dV volts moves every opening by about
    dV / (full_scale - dead band) A_max in the same direction, so ``|error| > threshold`` [mm^2]
    is the fault. The valve's latency (``command_delay_periods``, the loop's ``Sensing``) is
    respected: the command acting on a period is the one written that many ticks before.
    """

    def __init__(self, params: PAMParams, calibration: Calibration, dt: float, threshold_mm2: float,
                 time_constant: float, *, command_delay_periods: int) -> None:
        # the valve's lag and dead band stay in the model; the latency is handled here
        self.params, self.calibration, self.dt = params, calibration, dt
        n_sub = max(1, math.ceil(dt / 1e-3))
        self._plants = PlantBatch(params, num_plants=2, physics_dt=dt / n_sub)
        self._command = np.zeros(2)
        self._core_band = params.valve_deadband * params.max_valve_area  # [m^2] of spool travel
        self.delay_ticks = int(command_delay_periods)
        self.threshold = threshold_mm2
        self.weight = min(1.0, dt / time_constant)
        self.smooth_weight = min(1.0, dt / SENSITIVITY_SMOOTHING)
        self.warmup_ticks = int(math.ceil(2.0 * time_constant / dt))
        # the first pass through observe() loads the compiled plant functions it calls (5 ms
        # measured): pay that here, not inside the first control tick, where it made the next
        # deadline late. The first call only stores the sample, the next two predict held and
        # free; reset() then clears all they left.
        self.reset()
        x = 0.5 * params.stroke
        for held in (True, True, False):
            self.observe(x, 0.0, float(params.holding_gauge_pressure(x)), held)
        self.reset()

    def reset(self, volts: float | None = None) -> None:
        """Start afresh; ``volts``: the command at the valve now (default: the calibrated neutral)."""
        opening = 0.0 if volts is None else self.calibration.volts_to_opening(volts)
        self._openings = [opening] * (self.delay_ticks + 1)  # openings [mm^2] written, the newest last
        self._spool = self._spool_command(opening)
        self._sr = self._ss = self._smooth = self._sr_smooth = 0.0
        self.ticks = 0
        self.error_mm2 = 0.0
        self._state: tuple[float, float, float] | None = None

    def _spool_command(self, opening_mm2: float) -> float:
        """The spool position [m^2] that the plant core's dead band turns into ``opening_mm2``."""
        return deadband_jump(opening_mm2 * 1e-6, self._core_band, self.params.max_valve_area)

    def written(self, volts: float) -> None:
        """The command [V] just written (before the period it starts acting on, after the latency)."""
        self._openings.append(self.calibration.volts_to_opening(volts))
        del self._openings[0]

    @property
    def acting_opening(self) -> float:
        """The opening [mm^2] the valve should deliver now (the command of ``delay_ticks`` ago)."""
        return self._openings[0]

    def observe(self, x: float, v: float, p_gauge: float, held: bool = False) -> bool:
        """A new sample; True when the opening error exceeds the threshold. ``held``: the mass has
        been still, so the prediction holds it where it is (at constant volume, as on a stop):
        right for a jammed mass, and within its small acceleration for a free one at rest."""
        patm = self.params.atmospheric_pressure
        if self._state is not None:
            x0, v0, p0 = self._state
            acting = self._openings[0]  # [mm^2]
            plants = self._plants
            x0 = min(max(x0, 0.0), self.params.stroke)
            plants.reset(slice(None), x0, 0.0 if held else v0, max(p0 + patm, 0.5 * patm))
            if held:  # pressed against an imaginary stop on the side the net force pushes it to
                net = formulas.muscle_force(float(self.params.effective_area(x0)), p0 + patm, patm) \
                    - self.params.mass * self.params.gravity
                plants.contact[:] = plant.UPPER if net > 0.0 else plant.LOWER
            plants.state[:, 3] = self._spool
            self._command[0] = self._spool_command(acting)
            self._command[1] = self._spool_command(acting + 0.1)
            plants.step(self._command, self.dt)
            self._spool = plants.state[0, 3]
            predicted = plants.state[0, 2] - patm
            sensitivity = (plants.state[1, 2] - plants.state[0, 2]) / 0.1  # [Pa per mm^2]
            residual = p_gauge - predicted
            # the residual is weighted by a smoothed sensitivity: the pressure noise in consecutive
            # residuals (n_k+1 - n_k) then telescopes, even when the command flips between fill
            # and vent and the sensitivity itself jumps from tick to tick
            self._smooth += self.smooth_weight * (sensitivity - self._smooth)
            w = self.weight
            self._sr += w * (self._smooth * residual - self._sr)
            self._ss += w * (self._smooth * sensitivity - self._ss)
            # the newest sample's noise enters the sum untelescoped: average it out
            self._sr_smooth += self.smooth_weight * (self._sr - self._sr_smooth)
            self.ticks += 1
            if self._ss > 0.0:
                self.error_mm2 = self._sr_smooth / self._ss
        self._state = (x, v, p_gauge)
        informed = self._ss > MIN_SENSITIVITY**2  # the opening moved the pressure enough to tell
        return self.ticks >= self.warmup_ticks and informed and abs(self.error_mm2) > self.threshold


class SafetyMonitor:
    """The per-sample checks (see the module docstring); :meth:`check` returns a fault name or None."""

    def __init__(self, calibration: Calibration, params: PAMParams, dt: float, config: SafetyConfig, *,
                 command_delay_periods: int) -> None:
        self.calibration, self.params, self.dt, self.config = calibration, params, dt, config
        self.valve = ValvePlausibility(params, calibration, dt, config.neutral_shift_threshold,
                                       config.plausibility_time, command_delay_periods=command_delay_periods)
        self.reset()

    def reset(self, volts: float | None = None) -> None:
        """Start an episode; ``volts``: the valve command now."""
        self.valve.reset(volts)
        self._last_x: float | None = None
        self._last_p: float | None = None
        self._still_since: float | None = None
        self._runaway_since: float | None = None
        self._implausible_since: float | None = None
        self._speed = 0.0
        self._p_rate = 0.0
        self.message = ""

    @property
    def soft_limit(self) -> float:
        """[m] the soft upper position limit."""
        return self.params.stroke - self.config.soft_limit_margin

    def check_settling(self, p_gauge: float) -> str | None:
        """The pressure trip while ``reset`` vents and waits (after :meth:`check_raw`)."""
        trip = self.calibration.pressure_limit_pa
        if p_gauge > trip:
            self.message = (f"pressure {p_gauge:.4g} Pa gauge is above the trip {trip:.4g} Pa with the valve venting: "
                            "a stuck spool or a failed supply regulator")
            return "over_pressure"
        return None

    def check_raw(self, wiper: float, excitation: float, pressure_v: float) -> str | None:
        """The checks on the raw volts: wire break, the 4-20 mA loop."""
        cal, margin = self.calibration, self.config.wiper_margin
        if not (excitation > 0.5 * cal.excitation_v) or not (margin < wiper / excitation < 1.0 - margin):
            self.message = (f"position wiper {wiper:.4g} V at excitation {excitation:.4g} V is pinned "
                            f"(calibrated excitation {cal.excitation_v:.4g} V)")
            return "wire_break"
        current = cal.loop_current(pressure_v)
        if current < NAMUR_LOW_A:
            self.message = f"pressure loop current {current * 1e3:.3g} mA is below NAMUR NE 43's 3.6 mA"
            return "pressure_loop_open"
        if current > NAMUR_HIGH_A:
            self.message = f"pressure loop current {current * 1e3:.3g} mA is above NAMUR NE 43's 21 mA"
            return "over_pressure"
        return None

    def check(self, t: float, x: float, v: float, p_gauge: float, period: float) -> str | None:
        """The checks in engineering units at sample time ``t`` [s] (after :meth:`check_raw`)."""
        cal, cfg = self.calibration, self.config
        if p_gauge > cal.pressure_limit_pa:
            self.message = f"pressure {p_gauge:.4g} Pa gauge is above the trip {cal.pressure_limit_pa:.4g} Pa"
            return "over_pressure"
        if not cal.position_low_m <= x <= cal.position_high_m:
            self.message = (f"position {x * 1e3:.4g} mm is outside the plausible range "
                            f"[{cal.position_low_m * 1e3:g}, {cal.position_high_m * 1e3:g}] mm beyond the stops: "
                            "a sensor or calibration fault")
            return "position_implausible"
        if x > self.soft_limit:
            self.message = (f"position {x * 1e3:.4g} mm is above the soft limit {self.soft_limit * 1e3:g} mm "
                            f"({cfg.soft_limit_margin * 1e3:g} mm below the upper stop)")
            return "position_limit"
        if self._last_x is not None and period > 0.0 and abs(x - self._last_x) / period > cfg.max_speed:
            self.message = (f"position moved {abs(x - self._last_x) * 1e3:.4g} mm in {period * 1e3:.3g} ms, "
                            f"faster than {cfg.max_speed:g} m/s")
            return "implausible_speed"
        self._last_x = x
        if self._runaway(t, p_gauge, period):
            self.message = (f"the pressure rises at {self._p_rate * 1e-3:.3g} kPa/s ({p_gauge:.4g} Pa gauge) with "
                            f"the valve commanded to vent: a stuck spool or failed regulator is driving it "
                            f"towards the supply")
            return "over_pressure"
        if self._stuck(t, x, v, p_gauge):
            self.message = (f"the mass has stayed at {x * 1e3:.4g} mm for {cfg.stuck_seconds:g} s at "
                            f"{p_gauge:.4g} Pa gauge, where the pressure that holds it is "
                            f"{float(self.params.holding_gauge_pressure(x)):.4g} Pa: {cfg.stuck_force:g} N "
                            "or more off balance")
            return "stuck_mass"
        # a still mass (jammed, or at rest) is predicted at constant volume
        if self.valve.observe(x, v, p_gauge, held=abs(self._speed) < cfg.stuck_speed):
            if self._implausible_since is None:
                self._implausible_since = t
            if t - self._implausible_since >= cfg.plausibility_persistence:
                if self.valve.error_mm2 > RUNAWAY_OPENING_FRACTION * self.calibration.valve_limit_mm2:
                    self.message = (f"the valve delivers {self.valve.error_mm2:+.3g} mm^2 more fill than commanded, "
                                    f"over {RUNAWAY_OPENING_FRACTION:g} of its full opening "
                                    f"{self.calibration.valve_limit_mm2:.3g} mm^2 (no neutral drift explains it): a "
                                    "stuck spool or a failed supply regulator")
                    return "over_pressure"
                self.message = (f"the valve delivers {self.valve.error_mm2:+.3g} mm^2 against its calibrated "
                                f"model (threshold {cfg.neutral_shift_threshold:g} mm^2) for "
                                f"{cfg.plausibility_persistence:g} s: its neutral has moved")
                return "neutral_shift"
        else:
            self._implausible_since = None
        return None

    def _runaway(self, t: float, p_gauge: float, period: float) -> bool:
        cfg = self.config
        if self._last_p is not None and period > 0.0:
            self._p_rate += min(1.0, period / 0.05) * ((p_gauge - self._last_p) / period - self._p_rate)
        self._last_p = p_gauge
        venting = self.valve.acting_opening <= -0.5 * self.calibration.valve_limit_mm2
        if not (venting and self._p_rate > cfg.runaway_rate):
            self._runaway_since = None
            return False
        if self._runaway_since is None:
            self._runaway_since = t
        return t - self._runaway_since >= cfg.runaway_seconds

    def _stuck(self, t: float, x: float, v: float, p_gauge: float) -> bool:
        """Whether the mass has been still while off balance for ``stuck_seconds``."""
        cfg = self.config
        self._speed += min(1.0, self.dt / 0.05) * (v - self._speed)  # 50 ms: the estimate's noise out
        x_in = min(max(x, 0.0), self.params.stroke)
        excess = (p_gauge - float(self.params.holding_gauge_pressure(x_in))) * float(self.params.effective_area(x_in))
        if x <= cfg.stop_band:  # on the lower stop only too much pressure must lift it
            off_balance = excess > cfg.stuck_force
        elif x >= self.params.stroke - cfg.stop_band:  # on the upper stop only too little must lower it
            off_balance = excess < -cfg.stuck_force
        else:
            off_balance = abs(excess) > cfg.stuck_force
        if not (off_balance and abs(self._speed) < cfg.stuck_speed):
            self._still_since = None
            return False
        if self._still_since is None:
            self._still_since = t
        return t - self._still_since >= cfg.stuck_seconds


class Watchdog:
    """A thread that calls ``trip()`` when :meth:`kick` has not come for ``timeout`` seconds.

    Armed only between :meth:`arm` and :meth:`disarm` (an episode); used with the real clock,
    where a stalled agent must not leave the valve where it was. With a virtual clock the
    environment detects the gap on the next ``step`` instead (time does not pass by itself).
    A kick only stamps the time: the thread wakes when the last kick would expire, not at
    every tick (each wake-up takes the interpreter lock from the control loop)."""

    def __init__(self, timeout: float, trip: Callable[[], None]) -> None:
        self.timeout, self._trip = float(timeout), trip
        self._last_kick = time.monotonic()
        self._limit = self.timeout
        self._armed = threading.Event()
        self._wake = threading.Event()  # set by disarm and stop: sleep no longer
        self._stop = False
        self.tripped = False
        self._thread = threading.Thread(target=self._run, name="pam-gym watchdog", daemon=True)
        self._thread.start()

    @property
    def native_id(self) -> int:
        """The thread's id in the operating system (to raise its scheduling priority)."""
        return self._thread.native_id

    def arm(self, first_timeout: float | None = None) -> None:
        """Start watching; ``first_timeout`` [s]: the limit until the first kick (default ``timeout``)."""
        self.tripped = False
        self._limit = self.timeout if first_timeout is None else float(first_timeout)
        self._last_kick = time.monotonic()
        self._armed.set()

    def disarm(self) -> None:
        self._armed.clear()
        self._wake.set()

    def kick(self) -> None:
        self._last_kick = time.monotonic()
        if self._limit != self.timeout:  # the first kick after arm(first_timeout): the thread sleeps on that
            self._limit = self.timeout
            self._wake.set()

    def stop(self) -> None:
        self._stop = True
        self._armed.set()
        self._wake.set()
        self._thread.join(timeout=1.0)

    def _run(self) -> None:
        while not self._stop:
            self._armed.wait()
            while True:
                self._wake.clear()  # before the checks: a disarm from now on ends the sleep below
                if self._stop or not self._armed.is_set():
                    break
                left = self._last_kick + self._limit - time.monotonic()
                if left > 0.0:
                    self._wake.wait(left)
                    continue
                self.tripped = True
                self._armed.clear()
                self._trip()


class ExitGuard:
    """Puts every live hardware environment safe on SIGTERM and at interpreter exit.

    Environments register a callback ``emergency(fault_name)`` that goes safe and saves the
    recording. The SIGTERM handler (installed on the first registration, from the main
    thread, when SIGTERM still has its default handler) calls each with ``"interrupted"`` and
    then exits with status 143 (128 + SIGTERM) through ``SystemExit``, so ``finally`` blocks
    and ``atexit`` run. ``atexit`` calls each with ``"interrupted"`` as well (a no-op for an
    environment already closed)."""

    def __init__(self) -> None:
        self._callbacks: weakref.WeakValueDictionary = weakref.WeakValueDictionary()
        self._lock = threading.Lock()
        self._installed = False
        self._previous = None

    def register(self, owner: object, callback_name: str = "_exit_safe") -> None:
        with self._lock:
            self._callbacks[id(owner)] = owner
            self.callback_name = callback_name
            if not self._installed:
                self._installed = True
                atexit.register(self._at_exit)
                if threading.current_thread() is threading.main_thread() \
                        and signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):
                    self._previous = signal.signal(signal.SIGTERM, self._on_sigterm)

    def unregister(self, owner: object) -> None:
        with self._lock:
            self._callbacks.pop(id(owner), None)

    def _each(self, fault: str) -> None:
        for owner in list(self._callbacks.values()):
            try:
                getattr(owner, self.callback_name)(fault)
            except Exception:  # one bench failing to go safe must not stop the others
                pass

    def _on_sigterm(self, signum, frame) -> None:
        self._each("interrupted")
        raise SystemExit(128 + signum)

    def _at_exit(self) -> None:
        self._each("interrupted")


#: The process-wide guard the hardware environments register with.
EXIT_GUARD = ExitGuard()
