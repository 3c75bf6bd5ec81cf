"""Hardware I/O: the DAQ backend interface, the emulated bench and the real card.

* :mod:`pam_gym.hardware.backend`: the voltage-level interface every backend implements;
* :mod:`pam_gym.hardware.emulated`: the plant behind that interface (in process);
* :mod:`pam_gym.hardware.remote`: the emulated bench in its own process, over loopback TCP;
* :mod:`pam_gym.hardware.nidaq`: a National Instruments card (optional ``nidaqmx``).

``nidaqmx`` is imported only by :mod:`pam_gym.hardware.nidaq`, and only when a
:class:`~pam_gym.hardware.nidaq.NidaqBackend` is made.
"""

from pam_gym.hardware.backend import (Clock, DaqBackend, DaqDisconnectedError, DaqError, DaqNotFoundError,
                                      DaqSample, DaqTimeoutError, MonotonicClock, VirtualClock)
from pam_gym.hardware.emulated import FAULTS, BenchTruth, EmulatedBench
from pam_gym.hardware.nidaq import InputChannel, NidaqBackend, NidaqConfig
from pam_gym.hardware.remote import EmulatorServer, RemoteBackend

__all__ = ["Clock", "DaqBackend", "DaqDisconnectedError", "DaqError", "DaqNotFoundError", "DaqSample",
           "DaqTimeoutError", "MonotonicClock", "VirtualClock", "FAULTS", "BenchTruth", "EmulatedBench",
           "InputChannel", "NidaqBackend", "NidaqConfig", "EmulatorServer", "RemoteBackend"]
