"""The DAQ backend interface: what the hardware environment needs from a data acquisition card.

It works at the voltage level, as the card does, so a backend knows nothing of
the muscle: the calibration (:mod:`pam_gym.hardware.calibration`) turns volts
into metres and pascals and mm^2 of valve opening into volts.

A backend offers:

=========================  ==========================================================
``read()``                 one :class:`DaqSample` of the three analog inputs, timestamped
``write_valve(volts)``     the valve command [V] on the analog output
``safe_state()``           write :attr:`safe_voltage` (also done by ``close``)
``kick_watchdog()``        tell a hardware watchdog the loop is alive (no-op where none)
``command(volts)``         a tick's output: ``write_valve`` then ``kick_watchdog`` (one message
                           where the transport allows it: the remote backend's, with no reply)
``close()``                go to the safe state and release the device; idempotent
``trip()``                 the safe voltage now, from a watchdog thread (see below)
``watchdog_expired``       the device watchdog expired (or ``trip`` ran): the output is locked
``clear_expiration()``     unlock the output once the valve is safe; it is left at the safe voltage
``clock``                  the :class:`Clock` the control loop paces on
``safe_voltage``           the valve voltage of the safe state [V]
``output_range``           (low, high) [V] the analog output accepts
``hardware_paced``         True: ``read()`` blocks until the card's next sample clock (paces the loop)
=========================  ==========================================================

The device watchdog (NI's rules, which the emulated bench follows too): it runs while the
valve is commanded away from the safe state. The first ``write_valve``/``command`` after
``safe_state()`` starts its timer; only ``kick_watchdog()`` restarts it (a write is not a
kick); ``safe_state()`` stops it, so pauses between episodes never expire it. On expiry
the device drives the safe voltage and locks the output: ``write_valve``, ``command`` and
``kick_watchdog`` raise :class:`DaqWatchdogError` (``safe_state`` returns quietly: the valve
is safe already) until ``clear_expiration()``. A caller that sees the error latches the
fault ``watchdog`` and clears the expiration only once its reset put the valve safe.

``trip()``: where :attr:`DaqBackend.concurrent_trip` is True it may be called from any
thread while ``read()`` is stalled in another, and it never waits for that read: it writes
the safe voltage and locks the output as an expiry would. Elsewhere it is ``safe_state()``
and the caller serialises it with its other calls.

Each error names the fault a control loop latches for it (:attr:`DaqError.fault`).

Backends: :mod:`pam_gym.hardware.emulated` (the plant behind this interface, in
process), :mod:`pam_gym.hardware.remote` (the same emulator in its own process,
reached over a socket on 127.0.0.1) and :mod:`pam_gym.hardware.nidaq` (a National
Instruments card through the optional ``nidaqmx`` package).
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Protocol

__all__ = ["DaqSample", "Clock", "MonotonicClock", "VirtualClock", "DaqBackend", "DaqError",
           "DaqNotFoundError", "DaqTimeoutError", "DaqDisconnectedError", "DaqWatchdogError",
           "DaqUnsupportedError", "clock_resolution"]


class DaqError(RuntimeError):
    """A data acquisition failure; the message names the device or channel."""

    #: the fault a control loop latches for this error (a name of ``pam_gym.hardware.safety.FAULT_NAMES``)
    fault = "exception"


class DaqNotFoundError(DaqError):
    """The driver or the device is missing."""


class DaqTimeoutError(DaqError):
    """A read or write did not complete in time."""

    fault = "daq_timeout"


class DaqDisconnectedError(DaqError):
    """The device (or the emulator's socket) is gone."""

    fault = "disconnect"


class DaqWatchdogError(DaqError):
    """The device watchdog expired (or ``trip`` ran): the output is locked at the safe voltage
    until ``clear_expiration()``."""

    fault = "watchdog"


class DaqUnsupportedError(DaqError):
    """The device or its driver lacks a feature the backend needs (the message says which)."""


@dataclass(frozen=True)
class DaqSample:
    """One reading of the analog inputs, in volts, stamped on the backend's clock [s]."""

    t: float
    position: float  # potentiometer wiper [V]
    excitation: float  # potentiometer excitation [V]
    pressure: float  # pressure transmitter's 4-20 mA across its shunt resistor [V]


class Clock(Protocol):
    """Time source of a control loop: ``now()`` [s] and ``sleep_until(deadline)`` [s]."""

    def now(self) -> float: ...

    def sleep_until(self, deadline: float) -> None: ...


def clock_resolution() -> float:
    """The resolution of ``time.perf_counter`` [s], the clock every real-time loop here paces on."""
    return float(time.get_clock_info("perf_counter").resolution)


class MonotonicClock:
    """The wall clock: ``time.perf_counter``, with a sleep that lands on absolute deadlines.

    ``time.perf_counter`` is monotonic and fine-grained on every platform, where
    ``time.monotonic`` ticks in 15.6 ms steps on Windows before CPython 3.13.
    ``time.sleep`` alone overshoots by up to a few ms under load (p99 2-4.5 ms measured
    here at 100-500 Hz); sleeping to ``spin`` seconds before the deadline and polling
    the rest keeps the error well under a millisecond at the cost of that much CPU.
    ``resolution`` [s]: the clock's own (a period below it cannot be paced)."""

    def __init__(self, spin: float = 1.5e-3) -> None:
        if not (math.isfinite(spin) and 0.0 <= spin <= 0.1):
            raise ValueError(f"spin = {spin!r} s is outside the allowed range [0, 0.1]")
        self.spin = float(spin)
        self.resolution = clock_resolution()

    def now(self) -> float:
        return time.perf_counter()

    def sleep_until(self, deadline: float) -> None:
        remaining = deadline - time.perf_counter() - self.spin
        if remaining > 0.0:
            time.sleep(remaining)
        while time.perf_counter() < deadline:
            pass


class VirtualClock:
    """Simulated time for tests and fast dry runs: ``sleep_until`` jumps to the deadline.

    ``advance(seconds)`` moves it on too, as a slow computation or a stalled agent would."""

    resolution = 0.0  # [s] exact

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)

    def now(self) -> float:
        return self._t

    def sleep_until(self, deadline: float) -> None:
        self._t = max(self._t, float(deadline))

    def advance(self, seconds: float) -> None:
        if not (math.isfinite(seconds) and seconds >= 0.0):
            raise ValueError(f"seconds = {seconds!r} must be finite and >= 0")
        self._t += float(seconds)


class DaqBackend(ABC):
    """Base class of the DAQ backends (see the module docstring for the interface)."""

    #: (low, high) [V] of the valve's analog output; the MPYE takes 0-10 V.
    output_range: tuple[float, float] = (0.0, 10.0)
    #: ``trip()`` may run in another thread while ``read()`` is in progress (module docstring).
    concurrent_trip = False
    #: ``read()`` blocks until the card's next sample clock: the loop is paced by the card.
    hardware_paced = False

    def __init__(self, safe_voltage: float, clock: Clock) -> None:
        self.clock = clock
        self.safe_voltage = safe_voltage

    @property
    def safe_voltage(self) -> float:
        """Valve voltage of the safe state [V]; the hardware env sets it from the calibration."""
        return self._safe_voltage

    @safe_voltage.setter
    def safe_voltage(self, volts: float) -> None:
        low, high = self.output_range
        if not (isinstance(volts, (int, float)) and math.isfinite(volts) and low <= volts <= high):
            raise ValueError(f"safe_voltage = {volts!r} V is outside the output range [{low}, {high}] V")
        self._safe_voltage = float(volts)

    @abstractmethod
    def read(self) -> DaqSample:
        """One sample of the position, excitation and pressure inputs."""

    @abstractmethod
    def write_valve(self, volts: float) -> None:
        """Command the valve; ``volts`` outside :attr:`output_range` raises ``ValueError``."""

    def safe_state(self) -> None:
        """Command the safe voltage."""
        self.write_valve(self._safe_voltage)

    def kick_watchdog(self) -> None:  # noqa: B027 - a backend without a device watchdog has none to kick
        """Reset a hardware watchdog timer, where the device has one."""

    def command(self, volts: float) -> None:
        """A control tick's output: command the valve, then kick the watchdog."""
        self.write_valve(volts)
        self.kick_watchdog()

    @property
    def watchdog_expired(self) -> bool:
        """The device watchdog expired (or ``trip`` ran) and the output is locked (module docstring)."""
        return False

    def clear_expiration(self) -> None:  # noqa: B027 - a backend without a device watchdog has nothing to clear
        """Unlock the output after an expiry and leave it at the safe voltage; call it only once the
        valve is safe (a reset's settling); nothing happens where it has not expired."""

    def trip(self) -> None:
        """The safe voltage now, from a watchdog (module docstring; here: ``safe_state()``)."""
        self.safe_state()

    @abstractmethod
    def close(self) -> None:
        """Go to the safe state (as far as the device can still be reached) and release it; idempotent."""

    def check_output(self, volts: float) -> float:
        """``volts`` as a float, or ``ValueError`` naming it and the output range."""
        low, high = self.output_range
        value = float(volts)
        if not (math.isfinite(value) and low <= value <= high):
            raise ValueError(f"valve command {volts!r} V is outside the output range [{low}, {high}] V")
        return value

    def __enter__(self) -> "DaqBackend":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
