"""Hardware I/O: the DAQ backend interface, the emulated bench and the real card.

* :mod:`pam_gym.hardware.backend`: the voltage-level interface every backend implements;
* :mod:`pam_gym.hardware.emulated`: the plant behind that interface (in process);
* :mod:`pam_gym.hardware.remote`: the emulated bench in its own process, over loopback TCP;
* :mod:`pam_gym.hardware.nidaq`: a National Instruments card (optional ``nidaqmx``).

``nidaqmx`` is imported only by :mod:`pam_gym.hardware.nidaq`, and only when a
:class:`~pam_gym.hardware.nidaq.NidaqBackend` is made.
"""

from pam_gym.hardware.backend import (Clock, DaqBackend, DaqDisconnectedError, DaqError, DaqNotFoundError,
                                      DaqSample, DaqTimeoutError, DaqUnsupportedError, DaqWatchdogError,
                                      MonotonicClock, VirtualClock)
from pam_gym.hardware.emulated import FAULTS, BenchTruth, EmulatedBench
from pam_gym.hardware.nidaq import InputChannel, NidaqBackend, NidaqConfig
from pam_gym.hardware.remote import EmulatorServer, RemoteBackend
from pam_gym.hardware.calibration import Calibration, calibrate  # the bench's volts <-> units, measured
from pam_gym.hardware.realtime import Pacer  # absolute-deadline pacing with its overrun policy
from pam_gym.hardware.safety import FAULT_NAMES, BenchFault, SafetyConfig  # the hardware env's safety layer

__all__ = ["Clock", "DaqBackend", "DaqDisconnectedError", "DaqError", "DaqNotFoundError", "DaqSample",
           "DaqTimeoutError", "DaqUnsupportedError", "DaqWatchdogError", "MonotonicClock", "VirtualClock", "FAULTS",
           "BenchTruth", "EmulatedBench", "InputChannel", "NidaqBackend", "NidaqConfig", "EmulatorServer",
           "RemoteBackend", "Calibration", "calibrate", "Pacer", "FAULT_NAMES", "BenchFault", "SafetyConfig"]
