"""A DAQ backend with its calibration: valve openings [mm^2] in, SI measurements out.

:class:`CalibratedBench` is the one owner of the backend (as lerobot's motors bus owns its
calibration): it sets the backend's safe voltage from the calibration once that is checked to
vent, serialises the device's use between the control loop, the watchdog thread and the signal
handlers, and converts volts both ways. The environment never touches the backend directly.
"""

from __future__ import annotations

import os
import threading
from contextlib import contextmanager

from pam_gym.hardware.backend import DaqBackend, DaqError, DaqSample
from pam_gym.hardware.calibration import Calibration, calibrate, check_safe_voltage
from pam_gym.physics.params import PAMParams

__all__ = ["CalibratedBench", "EXCITATION_FILTER"]

#: [s] time constant of the low-pass on the potentiometer excitation: a supply drifts slowly, and
#: its raw noise would add to the position's through the ratiometric division.
EXCITATION_FILTER = 0.2


class CalibratedBench:
    """``backend`` behind ``calibration`` (measured on the backend now where None: emulated only).

    The configured safe voltage (the backend's, and the calibration's) must vent for the
    calibration (:func:`~pam_gym.hardware.calibration.check_safe_voltage`); a backend that can
    tell its power-up state (NI) warns when a device reset would fill."""

    def __init__(self, backend: DaqBackend, calibration: Calibration | str | os.PathLike | None,
                 params: PAMParams) -> None:
        self.backend = backend
        self.lock = threading.RLock()  # the backend is shared with the watchdog thread and signal handlers
        self.busy = 0  # backend calls in progress (a signal handler must not interleave with one)
        backend.safe_state()
        if calibration is None:
            calibration = calibrate(backend, stroke=params.stroke, params=params)
        elif not isinstance(calibration, Calibration):
            calibration = Calibration.load(calibration)
        configured = getattr(getattr(backend, "config", None), "safe_voltage", None)
        for volts in (calibration.safe_voltage,) + (() if configured is None else (configured,)):
            check_safe_voltage(calibration, volts)
        self.calibration = calibration
        backend.safe_voltage = calibration.safe_voltage
        backend.safe_state()
        check_power_up_state = getattr(backend, "check_power_up_state", None)
        if check_power_up_state is not None:  # (NI: a device reset's 0 V may fill)
            check_power_up_state(calibration)
        self.excitation = calibration.excitation_v

    @property
    def clock(self):
        return self.backend.clock

    @property
    def safe_voltage(self) -> float:
        return self.backend.safe_voltage

    @contextmanager
    def device(self):
        """Exclusive use of the backend."""
        with self.lock:
            self.busy += 1
            try:
                yield self.backend
            finally:
                self.busy -= 1

    # ------------------------------------------------------------------ valve
    def volts(self, opening_mm2: float, compensate_deadband: bool) -> float:
        """The command [V] of a signed opening [mm^2] (> 0 fills), within the output range."""
        return self.calibration.opening_to_volts(opening_mm2, compensate_deadband, self.backend.output_range)

    def command(self, volts: float) -> None:
        with self.device():
            self.backend.command(volts)

    def go_safe(self) -> None:
        """The safe voltage, as far as the device can be reached (a lost device goes safe by itself)."""
        with self.device():
            try:
                self.backend.safe_state()
            except DaqError:
                pass

    def trip(self) -> None:
        """``backend.trip()`` from a watchdog or an emergency stop: without the device lock where the
        backend allows it (a stalled read holds that lock), under it elsewhere; the output stays
        locked safe until :meth:`settle_safe`."""
        try:
            if self.backend.concurrent_trip:
                self.backend.trip()
            else:
                with self.device():
                    self.backend.trip()
        except DaqError:
            pass

    def settle_safe(self) -> None:
        """The safe voltage, and a device watchdog's expiry (or a trip) cleared now that it is safe."""
        with self.device():
            self.backend.safe_state()
            if self.backend.watchdog_expired:
                self.backend.clear_expiration()

    def kick(self) -> None:
        with self.device():
            self.backend.kick_watchdog()

    # ------------------------------------------------------------------ sensors
    def read(self) -> DaqSample:
        with self.device():
            return self.backend.read()

    def restart(self, sample: DaqSample) -> None:
        """An episode's first sample: the excitation filter starts from it."""
        self.excitation = sample.excitation

    def measure(self, sample: DaqSample, period: float) -> tuple[float, float]:
        """(position [m], gauge pressure [Pa]) of ``sample``, the excitation low-passed over ``period`` [s]."""
        self.excitation += min(1.0, period / EXCITATION_FILTER) * (sample.excitation - self.excitation)
        cal = self.calibration
        return cal.position(sample.position, self.excitation), cal.pressure(sample.pressure)

    def close(self) -> None:
        with self.device():
            try:
                self.backend.close()
            except DaqError:
                pass
