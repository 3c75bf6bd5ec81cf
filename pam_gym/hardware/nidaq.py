"""A National Instruments card as the DAQ backend, through NI's ``nidaqmx`` package (optional).

This is the only module of pam-gym that imports ``nidaqmx``, and only when a
:class:`NidaqBackend` is made or a setup function below runs: ``pip install
pam-gym[hardware]`` installs the Python package, and NI-DAQmx (the driver, from
ni.com) must be installed too.

The card's wiring is a :class:`NidaqConfig`, kept in a readable, versioned JSON
file (:meth:`NidaqConfig.save` shows the layout): the device, the analog input
channels of the potentiometer wiper, its excitation and the pressure
transmitter's shunt (each with its range and terminal configuration), the valve's
analog output, the shunt resistor, the safe voltage, the device watchdog's
timeout, the read/write timeout and, where the card can, the sample clock rate.

Safety, following NI-DAQmx's rules (``docs/hardware.md``, and the backend interface
in :mod:`pam_gym.hardware.backend`):

* the device watchdog (an ``nidaqmx.system.WatchdogTask`` whose expiration state
  is the safe voltage) runs while the valve is commanded away from the safe state:
  the first write after :meth:`NidaqBackend.safe_state` starts it, only
  :meth:`NidaqBackend.kick_watchdog` restarts its timer, ``safe_state`` stops it.
  On expiry the card drives the safe voltage and locks the output (DAQmx -200678 on
  writes, -200644 on timer resets): :class:`~pam_gym.hardware.backend.DaqWatchdogError`
  until :meth:`NidaqBackend.clear_expiration`. It is the only defence after a
  ``kill -9``, a crash or a hung process, so a card that cannot drive its output to an
  expiration state (``cfg_watchdog_ao_expir_states`` fails: most PCIe and USB cards;
  cDAQ chassis with some modules can) is refused unless the configuration says
  ``allow_no_device_watchdog``;
* :meth:`NidaqBackend.trip` puts the safe voltage on the valve from another thread
  while a read is stalled: reads and writes hold separate locks, and DAQmx serves
  two tasks from two threads at once;
* the output's power-up state (what a device reset or a power cycle leaves on the
  valve; 0 V unless set, full flow on an MPYE) is an EEPROM setting, written once
  with :func:`set_power_up_state` (never by the backend); the backend reads it back
  (:attr:`NidaqBackend.power_up_voltage`) and
  :meth:`NidaqBackend.check_power_up_state` warns when it fills the muscle;
* reads and writes time out after ``io_timeout`` (order of the control period, not
  nidaqmx's 10 s); DAQmx's status codes map to the backend's named errors.

None of this replaces a hardware emergency stop that cuts the valve's supply: that
is the bench owner's to fit.

Tasks are started once (an unstarted on-demand task starts and stops on every read
and write) and served by nidaqmx's single-sample stream reader and writer. Without a
sample clock the reads are on demand (software timed), stamped with
``time.perf_counter()`` at the middle of the read, and the control loop paces itself;
with ``sample_clock_rate`` the card paces it (hardware-timed single point: the input
task's sample clock drives the output task, and each read blocks until the next
tick: :attr:`NidaqBackend.hardware_paced`), on the cards that support it (PCIe/PXI
M- and X-series, generally not USB).
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

from pam_gym.atomic import write_atomic
from pam_gym.hardware.backend import (DaqBackend, DaqDisconnectedError, DaqError, DaqNotFoundError, DaqSample,
                                      DaqTimeoutError, DaqUnsupportedError, DaqWatchdogError, MonotonicClock)
from pam_gym.jsonfile import check_header, read_json

__all__ = ["NidaqConfig", "InputChannel", "NidaqBackend", "set_power_up_state", "read_power_up_state",
           "CONFIG_FORMAT", "CONFIG_VERSION", "TERMINALS"]

CONFIG_FORMAT = "pam-gym nidaq configuration"
CONFIG_VERSION = 2  # 1: had power_up_safe (the backend wrote the EEPROM); read with the defaults below
#: Terminal configurations of an analog input (nidaqmx.constants.TerminalConfiguration names).
TERMINALS = ("RSE", "NRSE", "DIFF", "PSEUDO_DIFF", "DEFAULT")
INPUT_LIMIT = 10.0  # [V] the widest input range of NI's multifunction cards
_INSTALL = "pip install pam-gym[hardware] and install NI-DAQmx (the driver, from ni.com)"
# DAQmx status codes mapped to the backend's errors
_NOT_FOUND = {-200220, -50300}  # invalid device identifier; device not found
# device removed; device not present; device not accessible (USB unplugged); transfer aborted (the link went)
_REMOVED = {-200045, -88705, -201003, -50405}
# operation timed out; samples not yet available; timeout exceeded; wait-until-done timeout
_TIMEOUT = {-200474, -200284, -200221, -200560}
_WATCHDOG = {-200678, -200644}  # write failed: watchdog expired; cannot reset an expired watchdog timer
POWER_UP_TOLERANCE = 1e-3  # [V] a read-back power-up state this close to the one written is it


@dataclass(frozen=True)
class InputChannel:
    """An analog input: ``physical`` channel on the device (``"ai0"``), range [V], terminal configuration."""

    physical: str
    low: float = -10.0
    high: float = 10.0
    terminal: str = "RSE"

    def check(self, role: str) -> None:
        if not (isinstance(self.physical, str) and self.physical and "/" not in self.physical):
            raise ValueError(f"{role} channel = {self.physical!r} must be a channel name on the device such as 'ai0'")
        for name in ("low", "high"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{role} {name} = {value!r} V must be a finite number")
        if not -INPUT_LIMIT <= self.low < self.high <= INPUT_LIMIT:
            raise ValueError(f"{role} range [{self.low!r}, {self.high!r}] V must satisfy "
                             f"-{INPUT_LIMIT:g} <= low < high <= {INPUT_LIMIT:g} V")
        if self.terminal not in TERMINALS:
            raise ValueError(f"{role} terminal = {self.terminal!r} must be one of {list(TERMINALS)}")


@dataclass(frozen=True)
class NidaqConfig:
    """How the bench is wired to an NI card (see the module docstring).

    Args:
        safe_voltage: valve command of the safe state [V] (the calibration's; set as the
            output's power-up state and the watchdog's expiration state).
        device: the device name in NI MAX (``"Dev1"``, ``"cDAQ1Mod1"``).
        position, excitation, pressure: the analog inputs.
        valve: the analog output channel (``"ao0"``); ``valve_range`` its range [V].
        shunt_resistance: [ohm] the pressure loop's resistor (recorded with the calibration).
        watchdog_timeout: [s] the device watchdog's timeout (None: none, only with
            ``allow_no_device_watchdog``).
        watchdog_device: the device that runs the watchdog (a cDAQ chassis); None: ``device``.
        allow_no_device_watchdog: run on a card whose output has no watchdog expiration state,
            giving up the only protection after a ``kill -9``, a crash or a hang (the valve stays
            where it was last commanded).
        io_timeout: [s] the longest a read or a write may take (order of the control period).
        sample_clock_rate: [Hz] hardware-timed single point at this rate (the card paces the
            loop; its period must be the environment's ``dt``); None: on-demand, software paced.
    """

    safe_voltage: float
    device: str = "Dev1"
    position: InputChannel = field(default_factory=lambda: InputChannel("ai0"))
    excitation: InputChannel = field(default_factory=lambda: InputChannel("ai1"))
    pressure: InputChannel = field(default_factory=lambda: InputChannel("ai2"))
    valve: str = "ao0"
    valve_range: tuple[float, float] = (0.0, 10.0)
    shunt_resistance: float = 250.0
    watchdog_timeout: float | None = 0.1
    watchdog_device: str | None = None
    allow_no_device_watchdog: bool = False
    io_timeout: float = 0.05
    sample_clock_rate: float | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.device, str) and self.device and "/" not in self.device):
            raise ValueError(f"device = {self.device!r} must be a device name such as 'Dev1'")
        for role in ("position", "excitation", "pressure"):
            channel = getattr(self, role)
            if not isinstance(channel, InputChannel):
                raise TypeError(f"{role} = {channel!r} must be an InputChannel")
            channel.check(role)
        physical = [self.position.physical, self.excitation.physical, self.pressure.physical]
        if len(set(physical)) != 3:
            raise ValueError(f"the position, excitation and pressure inputs must be three channels, got {physical}")
        if not (isinstance(self.valve, str) and self.valve and "/" not in self.valve):
            raise ValueError(f"valve = {self.valve!r} must be an analog output name on the device such as 'ao0'")
        try:
            low, high = (float(v) for v in self.valve_range)
        except (TypeError, ValueError):
            raise ValueError(f"valve_range = {self.valve_range!r} must be (low, high) in V") from None
        object.__setattr__(self, "valve_range", (low, high))
        if not 0.0 <= low < high <= 10.0:
            raise ValueError(f"valve_range = {self.valve_range!r} V must satisfy 0 <= low < high <= 10 V "
                             "(the MPYE takes 0-10 V)")
        safe = self.safe_voltage
        if isinstance(safe, bool) or not isinstance(safe, (int, float)) or not low <= safe <= high:
            raise ValueError(f"safe_voltage = {safe!r} V is outside the valve range [{low:g}, {high:g}] V")
        if not (isinstance(self.shunt_resistance, (int, float)) and 1.0 <= self.shunt_resistance <= 1000.0):
            raise ValueError(f"shunt_resistance = {self.shunt_resistance!r} ohm is outside the allowed range "
                             "[1, 1000] ohm")
        timeout = self.watchdog_timeout
        if timeout is not None and not (isinstance(timeout, (int, float)) and 0.0 < timeout <= 60.0):
            raise ValueError(f"watchdog_timeout = {timeout!r} s is outside the allowed range (0, 60] s "
                             "(None: no watchdog)")
        if self.watchdog_device is not None and not (isinstance(self.watchdog_device, str) and self.watchdog_device):
            raise ValueError(f"watchdog_device = {self.watchdog_device!r} must be a device name or None")
        if not isinstance(self.allow_no_device_watchdog, bool):
            raise ValueError(f"allow_no_device_watchdog = {self.allow_no_device_watchdog!r} must be true or false")
        if timeout is None and not self.allow_no_device_watchdog:
            raise ValueError("watchdog_timeout = None leaves the valve where it was after a kill -9, a crash or a "
                             "hang; give a timeout in (0, 60] s, or set allow_no_device_watchdog = true to run "
                             "without a device watchdog")
        io = self.io_timeout
        if isinstance(io, bool) or not (isinstance(io, (int, float)) and 0.0 < io <= 10.0):
            raise ValueError(f"io_timeout = {io!r} s is outside the allowed range (0, 10] s")
        rate = self.sample_clock_rate
        if rate is not None:
            if isinstance(rate, bool) or not (isinstance(rate, (int, float)) and 1.0 <= rate <= 1.0e5):
                raise ValueError(f"sample_clock_rate = {rate!r} Hz is outside the allowed range [1, 1e5] Hz "
                                 "(None: software paced)")
            if io <= 1.0 / rate:
                raise ValueError(f"io_timeout = {io!r} s must exceed the sample clock's period {1.0 / rate:g} s: "
                                 "each read waits for the next tick")

    def physical(self, channel: str) -> str:
        """``device/channel``, the name nidaqmx takes."""
        return f"{self.device}/{channel}"

    def to_dict(self) -> dict:
        """The file's content (see :meth:`save`)."""
        def channel(c: InputChannel) -> dict:
            return {"physical": c.physical, "range_V": [c.low, c.high], "terminal": c.terminal}

        return {"format": CONFIG_FORMAT, "version": CONFIG_VERSION, "device": self.device,
                "channels": {"position": channel(self.position), "excitation": channel(self.excitation),
                             "pressure": channel(self.pressure),
                             "valve": {"physical": self.valve, "range_V": list(self.valve_range)}},
                "safe_voltage_V": self.safe_voltage, "shunt_resistance_ohm": self.shunt_resistance,
                "watchdog_timeout_s": self.watchdog_timeout, "watchdog_device": self.watchdog_device,
                "allow_no_device_watchdog": self.allow_no_device_watchdog, "io_timeout_s": self.io_timeout,
                "sample_clock_rate_Hz": self.sample_clock_rate}

    @classmethod
    def from_dict(cls, data: dict, source: str = "configuration") -> "NidaqConfig":
        """The inverse of :meth:`to_dict` (a version 1 file too); errors name ``source`` and the bad entry."""
        if isinstance(data, dict) and data.get("format") == CONFIG_FORMAT and data.get("version") == 1:
            # version 1 wrote the power-up state from the backend: now a one-time setup (set_power_up_state)
            data = {key: value for key, value in data.items() if key != "power_up_safe"}
            data.update(version=CONFIG_VERSION, allow_no_device_watchdog=False, io_timeout_s=cls.io_timeout,
                        sample_clock_rate_Hz=None)
        check_header(data, source, "pam-gym nidaq configuration", CONFIG_FORMAT, CONFIG_VERSION, "configuration")
        keys = {"format", "version", "device", "channels", "safe_voltage_V", "shunt_resistance_ohm",
                "watchdog_timeout_s", "watchdog_device", "allow_no_device_watchdog", "io_timeout_s",
                "sample_clock_rate_Hz"}
        unknown, missing = sorted(set(data) - keys), sorted(keys - set(data))
        if unknown or missing:
            raise ValueError(f"{source}: unknown keys {unknown}, missing keys {missing}; the keys are {sorted(keys)}")
        channels = data["channels"]
        roles = {"position", "excitation", "pressure", "valve"}
        if not isinstance(channels, dict) or set(channels) != roles:
            raise ValueError(f"{source}: 'channels' must have exactly the entries {sorted(roles)}, got "
                             f"{sorted(channels) if isinstance(channels, dict) else channels!r}")

        def entry(role: str, keys: set[str]) -> dict:
            value = channels[role]
            if not isinstance(value, dict) or set(value) != keys:
                raise ValueError(f"{source}: channel {role!r} must have the entries {sorted(keys)}, got {value!r}")
            low_high = value["range_V"]
            if not (isinstance(low_high, list) and len(low_high) == 2):
                raise ValueError(f"{source}: channel {role!r} range_V = {low_high!r} must be [low, high]")
            return value

        try:
            inputs = {}
            for role in ("position", "excitation", "pressure"):
                value = entry(role, {"physical", "range_V", "terminal"})
                inputs[role] = InputChannel(value["physical"], *value["range_V"], terminal=value["terminal"])
            valve = entry("valve", {"physical", "range_V"})
            return cls(safe_voltage=data["safe_voltage_V"], device=data["device"], valve=valve["physical"],
                       valve_range=tuple(valve["range_V"]), shunt_resistance=data["shunt_resistance_ohm"],
                       watchdog_timeout=data["watchdog_timeout_s"], watchdog_device=data["watchdog_device"],
                       allow_no_device_watchdog=data["allow_no_device_watchdog"], io_timeout=data["io_timeout_s"],
                       sample_clock_rate=data["sample_clock_rate_Hz"], **inputs)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: {exc}") from None

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the configuration to ``path`` as readable JSON; returns the Path. Layout::

            {"format": "pam-gym nidaq configuration", "version": 2, "device": "Dev1",
             "channels": {"position": {"physical": "ai0", "range_V": [-10, 10], "terminal": "RSE"},
                          "excitation": {...}, "pressure": {...},
                          "valve": {"physical": "ao0", "range_V": [0, 10]}},
             "safe_voltage_V": 2.35, "shunt_resistance_ohm": 250, "watchdog_timeout_s": 0.1,
             "watchdog_device": null, "allow_no_device_watchdog": false, "io_timeout_s": 0.05,
             "sample_clock_rate_Hz": null}
        """
        return write_atomic(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "NidaqConfig":
        """Read a file written by :meth:`save` (``ValueError`` naming the file and the bad entry)."""
        return cls.from_dict(read_json(path, "pam-gym nidaq configuration"), source=str(path))

    def replace(self, **changes) -> "NidaqConfig":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


def import_nidaqmx():
    """The ``nidaqmx`` module, or ``DaqNotFoundError`` saying how to install it."""
    try:
        import nidaqmx
        import nidaqmx.errors
        import nidaqmx.stream_readers
        import nidaqmx.stream_writers
        import nidaqmx.system
    except ImportError as exc:
        raise DaqNotFoundError(f"the nidaqmx package is not installed ({exc}): {_INSTALL}") from None
    return nidaqmx


def _mapped(nidaqmx, exc: Exception, where: str) -> DaqError | None:
    """nidaqmx's exception ``exc`` as the backend's named error (None: not nidaqmx's)."""
    errors = nidaqmx.errors
    if isinstance(exc, (errors.DaqNotFoundError, errors.DaqNotSupportedError)):
        return DaqNotFoundError(f"{where}: the NI-DAQmx driver is not installed ({exc}); the nidaqmx package is "
                                "only its Python API: install NI-DAQmx from ni.com (`python -m nidaqmx "
                                "installdriver` on Windows and supported Linux)")
    if isinstance(exc, errors.DaqFunctionNotSupportedError):
        return DaqUnsupportedError(f"{where}: this NI-DAQmx driver lacks the call ({exc})")
    if not isinstance(exc, errors.DaqError):
        return None
    code = exc.error_code
    if code in _NOT_FOUND:
        return DaqNotFoundError(f"{where}: device not found (status {code}); check its name in NI MAX and the "
                                "configuration file's 'device'")
    if code in _REMOVED:
        return DaqDisconnectedError(f"{where}: the device is not accessible: unplugged, powered off or removed "
                                    f"(status {code})")
    if code in _TIMEOUT:
        return DaqTimeoutError(f"{where}: timed out (status {code})")
    if code in _WATCHDOG:
        return DaqWatchdogError(f"{where}: the device watchdog expired (status {code}): the output is locked at its "
                                "safe voltage until clear_expiration()")
    return DaqError(f"{where}: {exc}")


@contextmanager
def _errors(nidaqmx, where: str):
    """nidaqmx's exceptions inside the block raised as the backend's named errors (:func:`_mapped`)."""
    try:
        yield
    except Exception as exc:  # noqa: BLE001 - only nidaqmx's are translated, the rest go on as they are
        mapped = _mapped(nidaqmx, exc, where)
        if mapped is None:
            raise
        raise mapped from None


def _physical_channel(device: str, channel: str) -> str:
    for name, value in (("device", device), ("channel", channel)):
        if not (isinstance(value, str) and value and "/" not in value):
            raise ValueError(f"{name} = {value!r} must be a name such as 'Dev1' or 'ao0'")
    return f"{device}/{channel}"


def read_power_up_state(device: str, channel: str) -> float | None:
    """The power-up state [V] of ``device/channel`` as the card holds it (0 V when never set), or
    None where the driver or the device cannot say."""
    nidaqmx = import_nidaqmx()
    physical = _physical_channel(device, channel)
    from nidaqmx.constants import PowerUpChannelType

    try:
        with _errors(nidaqmx, f"NI-DAQ {device}, reading the power-up state of {physical}"):
            (state,) = nidaqmx.system.System.local().get_analog_power_up_states_with_output_type([physical])
    except (DaqUnsupportedError, DaqError) as exc:
        if isinstance(exc, (DaqNotFoundError, DaqDisconnectedError)):
            raise
        return None
    return float(state.power_up_state) if state.channel_type == PowerUpChannelType.CHANNEL_VOLTAGE else None


def set_power_up_state(device: str, channel: str, volts: float) -> float:
    """One-time bench setup: make ``volts`` the power-up state of ``device/channel`` (what a device
    reset or a power cycle leaves on the valve: the calibration's safe voltage), then read it back.

    The state is kept in the device's EEPROM: run this once per bench (and again only when the
    safe voltage changes), never per environment. Returns the state read back [V].

    Raises:
        ValueError: ``volts`` outside 0-10 V.
        DaqUnsupportedError: the driver lacks the call (some Linux drivers) or the device takes
            no power-up state; the message says where to set it instead.
        DaqError: the read-back differs from ``volts``.
    """
    if isinstance(volts, bool) or not isinstance(volts, (int, float)) or not (math.isfinite(volts)
                                                                             and 0.0 <= volts <= 10.0):
        raise ValueError(f"volts = {volts!r} V is outside the allowed range [0, 10] V (the MPYE's command)")
    nidaqmx = import_nidaqmx()
    physical = _physical_channel(device, channel)
    from nidaqmx.constants import PowerUpChannelType
    from nidaqmx.types import AOPowerUpState

    where = f"NI-DAQ {device}, setting the power-up state of {physical}"
    instead = (f"; set it once in NI MAX (Devices and Interfaces > {device} > Properties > Power-Up States) or "
               "from a machine whose NI-DAQmx driver has DAQmxSetAnalogPowerUpStatesWithOutputType; without it a "
               "device reset leaves 0 V on the valve")
    system = nidaqmx.system.System.local()
    try:
        with _errors(nidaqmx, where):
            system.set_analog_power_up_states_with_output_type([AOPowerUpState(
                physical_channel=physical, power_up_state=float(volts),
                channel_type=PowerUpChannelType.CHANNEL_VOLTAGE)])
    except DaqUnsupportedError as exc:
        raise DaqUnsupportedError(f"{exc}{instead}") from None
    except (DaqNotFoundError, DaqDisconnectedError, DaqTimeoutError):
        raise
    except DaqError as exc:
        raise DaqUnsupportedError(f"{exc}: {device} takes no analog power-up state{instead}") from None
    read_back = read_power_up_state(device, channel)
    if read_back is None or abs(read_back - volts) > POWER_UP_TOLERANCE:
        raise DaqError(f"{where}: wrote {volts:g} V, read back {read_back!r}: the device did not keep it")
    return read_back


class NidaqBackend(DaqBackend):
    """A National Instruments card behind the DAQ interface (see the module docstring).

    Args:
        config: a :class:`NidaqConfig` (:meth:`from_config` also takes the path of its file).

    Raises:
        DaqNotFoundError: the nidaqmx package, the NI-DAQmx driver or the device is missing
            (the message says which, and how to fix it).
        DaqUnsupportedError: the card cannot drive its output to a watchdog expiration state and
            the configuration does not say ``allow_no_device_watchdog``; or it cannot run the
            configured sample clock.

    Attributes:
        config; watchdog_active (a device watchdog protects the valve); power_up_voltage (the
        output's power-up state read back [V], None where the driver cannot say).
    """

    concurrent_trip = True

    def __init__(self, config: NidaqConfig) -> None:
        if not isinstance(config, NidaqConfig):
            raise TypeError(f"config = {config!r} must be a NidaqConfig (NidaqBackend.from_config reads a file)")
        self.config = config
        self.output_range = config.valve_range
        self.hardware_paced = config.sample_clock_rate is not None
        self._closed = False
        self._input = self._output = self._watchdog = None
        self._reader = self._writer = None
        self._input_lock = threading.Lock()  # reads
        self._output_lock = threading.Lock()  # writes and the watchdog: never waits on a read
        self._armed = False  # the watchdog's timer runs
        self._locked = False  # expired on the device, or tripped: only the safe voltage until cleared
        self.watchdog_active = False
        self.power_up_voltage: float | None = None
        self._nidaqmx = import_nidaqmx()
        super().__init__(config.safe_voltage, MonotonicClock())
        import numpy as np

        self._sample = np.zeros(3)
        try:
            self._open()
        except BaseException:
            self._release()
            raise

    @classmethod
    def from_config(cls, config: NidaqConfig | str | os.PathLike[str]) -> "NidaqBackend":
        """The backend of ``config``: a :class:`NidaqConfig` or the path of its JSON file."""
        return cls(config if isinstance(config, NidaqConfig) else NidaqConfig.load(config))

    # the watchdog's expiration state follows the safe voltage the environment sets from its calibration
    @DaqBackend.safe_voltage.setter
    def safe_voltage(self, volts: float) -> None:
        DaqBackend.safe_voltage.fset(self, volts)
        if self._watchdog is not None:
            with self._output_lock, self._errors("setting the watchdog's expiration state"):
                armed = self._armed
                self._disarm()
                self._configure_expiration()
                if armed:
                    self._arm()

    # ------------------------------------------------------------------ interface
    def read(self) -> DaqSample:
        self._check_open()
        timeout = self.config.io_timeout
        with self._input_lock, self._errors("reading the inputs"):
            before = time.perf_counter()
            self._reader.read_one_sample(self._sample, timeout=timeout)
            after = time.perf_counter()
        position, excitation, pressure = self._sample
        # hardware timed: the read returned at the card's sample clock; on demand: sampled mid-read
        t = after if self.hardware_paced else 0.5 * (before + after)
        return DaqSample(t=t, position=float(position), excitation=float(excitation), pressure=float(pressure))

    def write_valve(self, volts: float) -> None:
        value = self.check_output(volts)
        self._check_open()
        with self._output_lock, self._errors("writing the valve"):
            self._write_locked(value)

    def kick_watchdog(self) -> None:
        self._check_open()
        with self._output_lock, self._errors("resetting the watchdog timer"):
            self._kick_locked()

    def command(self, volts: float) -> None:
        value = self.check_output(volts)
        self._check_open()
        with self._output_lock, self._errors("commanding the valve"):
            self._write_locked(value)
            self._kick_locked()

    def safe_state(self) -> None:
        """The safe voltage, then the watchdog's timer stopped (quiet where the watchdog expired:
        the card holds the safe voltage then)."""
        self._check_open()
        with self._output_lock, self._errors("writing the safe state"):
            self._write_safe_locked()
            self._disarm()

    def trip(self) -> None:
        """The safe voltage now, from any thread, without waiting for a read in progress (it takes
        the output's lock only, held at most ``io_timeout`` by a write); the output then takes only
        the safe voltage until :meth:`clear_expiration`."""
        self._locked = True  # before the lock: a write waiting for it is refused
        self._check_open()
        with self._output_lock, self._errors("tripping to the safe state"):
            self._write_safe_locked()
            self._disarm()

    @property
    def watchdog_expired(self) -> bool:
        if self._locked or self._watchdog is None or self._closed:
            return self._locked
        with self._output_lock, self._errors("reading the watchdog's state"):
            self._locked = bool(self._watchdog.expired)
        return self._locked

    def clear_expiration(self) -> None:
        """Unlock the output after an expiry or a trip, with the timer stopped, and write the safe
        voltage; call it once the valve is safe (a reset)."""
        self._check_open()
        with self._output_lock, self._errors("clearing the watchdog's expiration"):
            if self._watchdog is not None and self._watchdog.expired:
                self._watchdog.clear_expiration()
            self._disarm()
            self._locked = False
            self._writer.write_one_sample(self.safe_voltage, timeout=self.config.io_timeout)

    def check_power_up_state(self, calibration) -> float:
        """The voltage a device reset leaves on the valve (the power-up state read back, or NI's 0 V
        where the driver cannot say); a ``RuntimeWarning`` when it fills the muscle for
        ``calibration`` (a :class:`~pam_gym.hardware.calibration.Calibration`: its neutral, dead
        band and fill polarity)."""
        volts = 0.0 if self.power_up_voltage is None else self.power_up_voltage
        fill = calibration.fill_polarity * (volts - calibration.neutral_voltage)
        if fill > calibration.deadband_fill_v:
            known = "its power-up state" if self.power_up_voltage is not None else "NI's default (no power-up state)"
            warnings.warn(f"after a device reset {self.config.physical(self.config.valve)} goes to {volts:g} V "
                          f"({known}), which fills the muscle (neutral {calibration.neutral_voltage:g} V, fill "
                          f"polarity {calibration.fill_polarity:+d}): set it once with pam_gym.hardware.nidaq."
                          f"set_power_up_state({self.config.device!r}, {self.config.valve!r}, "
                          f"{calibration.safe_voltage:g})", RuntimeWarning, stacklevel=2)
        return volts

    def close(self) -> None:
        """Write the safe voltage (as far as the device answers) and release the tasks; idempotent."""
        if self._closed:
            return
        try:
            if self._writer is not None:
                with self._output_lock, self._errors("writing the safe state"):
                    self._write_safe_locked()
                    self._disarm()
        except DaqError as exc:
            warnings.warn(f"NI-DAQ close: could not write the safe voltage: {exc}", RuntimeWarning, stacklevel=2)
        finally:
            self._closed = True
            self._release()

    # ------------------------------------------------------------------ internals (output lock held)
    def _write_locked(self, value: float) -> None:
        if self._locked and value != self.safe_voltage:
            raise DaqWatchdogError(f"NI-DAQ {self.config.device}: the output is locked at the safe voltage "
                                   f"{self.safe_voltage:g} V (the watchdog expired or tripped); clear_expiration() "
                                   "once the valve is safe")
        if not self._armed:
            self._arm()
        try:
            self._writer.write_one_sample(value, timeout=self.config.io_timeout)
        except self._nidaqmx.errors.DaqError as exc:
            self._locked = self._locked or exc.error_code in _WATCHDOG
            raise

    def _kick_locked(self) -> None:
        if self._locked:
            raise DaqWatchdogError(f"NI-DAQ {self.config.device}: the watchdog expired or tripped; "
                                   "clear_expiration() once the valve is safe")
        if self._armed and self._watchdog is not None:
            try:
                self._watchdog.reset_timer()
            except self._nidaqmx.errors.DaqError as exc:
                self._locked = exc.error_code in _WATCHDOG
                raise

    def _write_safe_locked(self) -> None:
        try:
            self._writer.write_one_sample(self.safe_voltage, timeout=self.config.io_timeout)
        except self._nidaqmx.errors.DaqError as exc:
            if exc.error_code not in _WATCHDOG:
                raise
            self._locked = True  # the card holds its expiration state: the safe voltage

    def _arm(self) -> None:
        if self._watchdog is not None and not self._armed:
            self._watchdog.start()
        self._armed = True

    def _disarm(self) -> None:
        if self._watchdog is not None and self._armed:
            self._watchdog.stop()
        self._armed = False

    # ------------------------------------------------------------------ opening and closing
    def _open(self) -> None:
        nidaqmx, config = self._nidaqmx, self.config
        from nidaqmx.constants import AcquisitionType, TerminalConfiguration

        with self._errors("opening the tasks"):
            self._input = nidaqmx.Task("pam-gym inputs")
            for channel in (config.position, config.excitation, config.pressure):
                self._input.ai_channels.add_ai_voltage_chan(
                    config.physical(channel.physical), terminal_config=TerminalConfiguration[channel.terminal],
                    min_val=channel.low, max_val=channel.high)
            self._output = nidaqmx.Task("pam-gym valve")
            self._output.ao_channels.add_ao_voltage_chan(config.physical(config.valve), min_val=config.valve_range[0],
                                                         max_val=config.valve_range[1])
        if config.sample_clock_rate is not None:
            try:
                with self._errors(f"configuring hardware-timed single point at {config.sample_clock_rate:g} Hz"):
                    self._input.timing.cfg_samp_clk_timing(config.sample_clock_rate,
                                                           sample_mode=AcquisitionType.HW_TIMED_SINGLE_POINT)
                    self._output.timing.cfg_samp_clk_timing(config.sample_clock_rate,
                                                            source=f"/{config.device}/ai/SampleClock",
                                                            sample_mode=AcquisitionType.HW_TIMED_SINGLE_POINT)
            except (DaqNotFoundError, DaqDisconnectedError):
                raise
            except DaqError as exc:
                raise DaqUnsupportedError(f"{exc}; set sample_clock_rate_Hz to null in the configuration to pace "
                                          "the loop in software") from None
        with self._errors("starting the tasks"):
            self._reader = nidaqmx.stream_readers.AnalogMultiChannelReader(self._input.in_stream)
            self._writer = nidaqmx.stream_writers.AnalogSingleChannelWriter(self._output.out_stream, auto_start=False)
            self._output.start()  # first: a hardware-timed output waits for the input's sample clock
            self._writer.write_one_sample(self.safe_voltage, timeout=config.io_timeout)
            self._input.start()
        self._open_watchdog()
        self.power_up_voltage = read_power_up_state(config.device, config.valve)

    def _open_watchdog(self) -> None:
        """The device watchdog, configured and stopped; refused where the card has none (module docstring)."""
        nidaqmx, config = self._nidaqmx, self.config
        if config.watchdog_timeout is None:
            return  # waived in the configuration (checked there)
        device = config.watchdog_device or config.device
        try:
            with self._errors(f"configuring the watchdog of {device}"):
                self._watchdog = nidaqmx.system.WatchdogTask(device, timeout=config.watchdog_timeout)
                self._configure_expiration()
        except (DaqNotFoundError, DaqDisconnectedError, DaqTimeoutError):
            raise
        except DaqError as exc:
            if self._watchdog is not None:
                try:
                    self._watchdog.close()
                finally:
                    self._watchdog = None
            message = (f"{exc}: no device watchdog can drive {config.physical(config.valve)} to the safe voltage, "
                       "the only protection after a kill -9, a crash or a hang of this process (most PCIe/USB "
                       "cards have none; cDAQ chassis with some modules do)")
            if not config.allow_no_device_watchdog:
                raise DaqUnsupportedError(f"{message}. Fit such a device, or set allow_no_device_watchdog = true "
                                          "in the configuration to run without it") from None
            warnings.warn(f"{message}; running without it (allow_no_device_watchdog)", RuntimeWarning, stacklevel=3)
            return
        self.watchdog_active = True

    def _configure_expiration(self) -> None:
        from nidaqmx.constants import WatchdogAOExpirState
        from nidaqmx.system.watchdog import AOExpirationState

        self._watchdog.cfg_watchdog_ao_expir_states([AOExpirationState(
            physical_channel=self.config.physical(self.config.valve), expiration_state=self.safe_voltage,
            output_type=WatchdogAOExpirState.VOLTAGE)])

    def _release(self) -> None:
        for task in (self._input, self._output, self._watchdog):
            if task is not None:
                try:
                    task.close()
                except Exception:  # noqa: BLE001 - releasing what is left; the device may be gone
                    pass
        self._watchdog = self._input = self._output = None
        self._reader = self._writer = None
        self._armed = False

    def _check_open(self) -> None:
        if self._closed:
            raise DaqDisconnectedError(f"NI-DAQ {self.config.device}: the backend is closed")

    def _errors(self, doing: str):
        """A context that turns nidaqmx's errors into the backend's named ones, naming the device."""
        return _errors(self._nidaqmx, f"NI-DAQ {self.config.device}, {doing}")

    def __repr__(self) -> str:
        return f"NidaqBackend({self.config!r})"
