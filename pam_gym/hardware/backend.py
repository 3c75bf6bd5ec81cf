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
``clock``                  the :class:`Clock` the control loop paces on
``safe_voltage``           the valve voltage of the safe state [V]
``output_range``           (low, high) [V] the analog output accepts
=========================  ==========================================================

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
           "DaqNotFoundError", "DaqTimeoutError", "DaqDisconnectedError"]


class DaqError(RuntimeError):
    """A data acquisition failure; the message names the device or channel."""


class DaqNotFoundError(DaqError):
    """The driver or the device is missing."""


class DaqTimeoutError(DaqError):
    """A read or write did not complete in time."""


class DaqDisconnectedError(DaqError):
    """The device (or the emulator's socket) is gone."""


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


class MonotonicClock:
    """The wall clock: ``time.monotonic``, with a sleep that lands on absolute deadlines.

    ``time.sleep`` alone overshoots by up to a few ms under load (p99 2-4.5 ms measured
    here at 100-500 Hz); sleeping to ``spin`` seconds before the deadline and polling
    the rest keeps the error well under a millisecond at the cost of that much CPU."""

    def __init__(self, spin: float = 1.5e-3) -> None:
        if not (math.isfinite(spin) and 0.0 <= spin <= 0.1):
            raise ValueError(f"spin = {spin!r} s is outside the allowed range [0, 0.1]")
        self.spin = float(spin)

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline: float) -> None:
        remaining = deadline - time.monotonic() - self.spin
        if remaining > 0.0:
            time.sleep(remaining)
        while time.monotonic() < deadline:
            pass


class VirtualClock:
    """Simulated time for tests and fast dry runs: ``sleep_until`` jumps to the deadline.

    ``advance(seconds)`` moves it on too, as a slow computation or a stalled agent would."""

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

    def kick_watchdog(self) -> None:
        """Reset a hardware watchdog timer, where the device has one."""

    def command(self, volts: float) -> None:
        """A control tick's output: command the valve, then kick the watchdog."""
        self.write_valve(volts)
        self.kick_watchdog()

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
