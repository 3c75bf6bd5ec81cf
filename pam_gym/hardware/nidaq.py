"""A National Instruments card as the DAQ backend, through NI's ``nidaqmx`` package (optional).

This is the only module of pam-gym that imports ``nidaqmx``, and only when a
:class:`NidaqBackend` is made: ``pip install pam-gym[hardware]`` installs the
Python package, and NI-DAQmx (the driver, from ni.com) must be installed too.

The card's wiring is a :class:`NidaqConfig`, kept in a readable, versioned JSON
file (:meth:`NidaqConfig.save` shows the layout): the device, the analog input
channels of the potentiometer wiper, its excitation and the pressure
transmitter's shunt (each with its range and terminal configuration), the valve's
analog output, the shunt resistor, the safe voltage and the watchdog timeout.

What the backend does for safety, where the device supports it:

* the analog output's power-up state is set to the safe voltage: NI cards drive
  their outputs to 0 V on a reset, which on the MPYE is full flow one way;
* an ``nidaqmx.system.WatchdogTask`` forces the valve output to the safe voltage
  when :meth:`NidaqBackend.kick_watchdog` is not called within the timeout (the
  hardware environment kicks it every control period);
* the safe voltage is written at start and on :meth:`NidaqBackend.close`.

Either may be unsupported (many USB devices have neither): the backend warns and
records it in :attr:`NidaqBackend.power_up_state_set` and
:attr:`NidaqBackend.watchdog_active`. None of this replaces a hardware
emergency stop that cuts the valve's supply: that is the bench owner's to fit.

Reads and writes are on-demand single points (software timed), stamped with
``time.monotonic()`` at the middle of the read; the control loop paces itself
(``wait_for_next_sample_clock`` is not exposed by ``nidaqmx``).
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

from pam_gym.hardware.backend import (DaqBackend, DaqDisconnectedError, DaqError, DaqNotFoundError, DaqSample,
                                      DaqTimeoutError, MonotonicClock)
from pam_gym.jsonfile import check_header, read_json

__all__ = ["NidaqConfig", "InputChannel", "NidaqBackend", "CONFIG_FORMAT", "CONFIG_VERSION", "TERMINALS"]

CONFIG_FORMAT = "pam-gym nidaq configuration"
CONFIG_VERSION = 1
#: Terminal configurations of an analog input (nidaqmx.constants.TerminalConfiguration names).
TERMINALS = ("RSE", "NRSE", "DIFF", "PSEUDO_DIFF", "DEFAULT")
INPUT_LIMIT = 10.0  # [V] the widest input range of NI's multifunction cards
_INSTALL = "pip install pam-gym[hardware] and install NI-DAQmx (the driver, from ni.com)"
# DAQmx status codes mapped to the backend's errors
_NOT_FOUND = {-200220, -50300}  # invalid device identifier; device not found
_REMOVED = {-200045, -88705}  # device removed; device not present
_TIMEOUT = {-200284, -200221, -200560}  # samples not yet available; timeout exceeded; wait-until-done timeout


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
        watchdog_timeout: [s] the hardware watchdog's timeout, or None for none.
        watchdog_device: the device that runs the watchdog (a cDAQ chassis); None: ``device``.
        power_up_safe: set the output's power-up state to the safe voltage.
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
    power_up_safe: bool = True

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
        if not isinstance(self.power_up_safe, bool):
            raise ValueError(f"power_up_safe = {self.power_up_safe!r} must be true or false")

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
                "power_up_safe": self.power_up_safe}

    @classmethod
    def from_dict(cls, data: dict, source: str = "configuration") -> "NidaqConfig":
        """The inverse of :meth:`to_dict`; errors name ``source`` and the bad entry."""
        check_header(data, source, "pam-gym nidaq configuration", CONFIG_FORMAT, CONFIG_VERSION, "configuration")
        keys = {"format", "version", "device", "channels", "safe_voltage_V", "shunt_resistance_ohm",
                "watchdog_timeout_s", "watchdog_device", "power_up_safe"}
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
                       power_up_safe=data["power_up_safe"], **inputs)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: {exc}") from None

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the configuration to ``path`` as readable JSON; returns the Path. Layout::

            {"format": "pam-gym nidaq configuration", "version": 1, "device": "Dev1",
             "channels": {"position": {"physical": "ai0", "range_V": [-10, 10], "terminal": "RSE"},
                          "excitation": {...}, "pressure": {...},
                          "valve": {"physical": "ao0", "range_V": [0, 10]}},
             "safe_voltage_V": 2.35, "shunt_resistance_ohm": 250, "watchdog_timeout_s": 0.1,
             "watchdog_device": null, "power_up_safe": true}
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")
        return path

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
        import nidaqmx.system
    except ImportError as exc:
        raise DaqNotFoundError(f"the nidaqmx package is not installed ({exc}): {_INSTALL}") from None
    return nidaqmx


class NidaqBackend(DaqBackend):
    """A National Instruments card behind the DAQ interface (see the module docstring).

    Args:
        config: a :class:`NidaqConfig` (:meth:`from_config` also takes the path of its file).

    Raises:
        DaqNotFoundError: the nidaqmx package, the NI-DAQmx driver or the device is missing
            (the message says which, and how to fix it).

    Attributes:
        config, power_up_state_set, watchdog_active.
    """

    def __init__(self, config: NidaqConfig) -> None:
        if not isinstance(config, NidaqConfig):
            raise TypeError(f"config = {config!r} must be a NidaqConfig (NidaqBackend.from_config reads a file)")
        self.config = config
        self.output_range = config.valve_range
        self._closed = False
        self._input = self._output = self._watchdog = None
        self.power_up_state_set = False
        self.watchdog_active = False
        self._nidaqmx = import_nidaqmx()
        super().__init__(config.safe_voltage, MonotonicClock())
        try:
            self._open()
        except BaseException:
            self._release()
            raise

    @classmethod
    def from_config(cls, config: NidaqConfig | str | os.PathLike[str]) -> "NidaqBackend":
        """The backend of ``config``: a :class:`NidaqConfig` or the path of its JSON file."""
        return cls(config if isinstance(config, NidaqConfig) else NidaqConfig.load(config))

    # the device-side safe states follow the safe voltage the environment sets from its calibration
    @DaqBackend.safe_voltage.setter
    def safe_voltage(self, volts: float) -> None:
        DaqBackend.safe_voltage.fset(self, volts)
        if self._output is not None:
            with self._errors("setting the safe state"):
                self._configure_safe_outputs()

    def read(self) -> DaqSample:
        self._check_open()
        with self._errors("reading the inputs"):
            before = time.monotonic()
            position, excitation, pressure = self._input.read()
            after = time.monotonic()
        return DaqSample(t=0.5 * (before + after), position=float(position), excitation=float(excitation),
                         pressure=float(pressure))

    def write_valve(self, volts: float) -> None:
        value = self.check_output(volts)
        self._check_open()
        with self._errors("writing the valve"):
            self._output.write(value)

    def kick_watchdog(self) -> None:
        self._check_open()
        if self._watchdog is not None:
            with self._errors("resetting the watchdog"):
                self._watchdog.reset_timer()

    def close(self) -> None:
        """Write the safe voltage (as far as the device answers) and release the tasks; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._output is not None:
                with self._errors("writing the safe state"):
                    self._output.write(self.safe_voltage)
        except DaqError as exc:
            warnings.warn(f"NI-DAQ close: could not write the safe voltage: {exc}", RuntimeWarning, stacklevel=2)
        finally:
            self._release()

    # ------------------------------------------------------------------ internals
    def _open(self) -> None:
        nidaqmx, config = self._nidaqmx, self.config
        from nidaqmx.constants import TerminalConfiguration

        with self._errors("opening the tasks"):
            self._input = nidaqmx.Task("pam-gym inputs")
            for channel in (config.position, config.excitation, config.pressure):
                self._input.ai_channels.add_ai_voltage_chan(
                    config.physical(channel.physical), terminal_config=TerminalConfiguration[channel.terminal],
                    min_val=channel.low, max_val=channel.high)
            self._output = nidaqmx.Task("pam-gym valve")
            self._output.ao_channels.add_ao_voltage_chan(config.physical(config.valve), min_val=config.valve_range[0],
                                                         max_val=config.valve_range[1])
            self._output.write(self.safe_voltage)
            self._configure_safe_outputs()

    def _configure_safe_outputs(self) -> None:
        """The power-up state and the watchdog's expiration state: the safe voltage (where supported)."""
        nidaqmx, config = self._nidaqmx, self.config
        from nidaqmx.constants import AOPowerUpOutputBehavior, WatchdogAOExpirState
        from nidaqmx.system.watchdog import AOExpirationState
        from nidaqmx.types import AOPowerUpState

        channel = config.physical(config.valve)
        if config.power_up_safe:
            try:
                nidaqmx.system.System.local().set_analog_power_up_states(config.device, [AOPowerUpState(
                    physical_channel=channel, power_up_state=self.safe_voltage,
                    channel_type=AOPowerUpOutputBehavior.VOLTAGE)])
                self.power_up_state_set = True
            except nidaqmx.errors.DaqError as exc:
                self.power_up_state_set = False
                warnings.warn(f"{config.device} does not take an analog power-up state ({exc}); after a reset its "
                              "output is 0 V, full flow on the MPYE: fit a hardware e-stop", RuntimeWarning,
                              stacklevel=3)
        if config.watchdog_timeout is None:
            return
        if self._watchdog is not None:
            self._watchdog.close()
            self._watchdog = None
        try:
            watchdog = nidaqmx.system.WatchdogTask(config.watchdog_device or config.device,
                                                   timeout=config.watchdog_timeout)
        except nidaqmx.errors.DaqError as exc:
            self.watchdog_active = False
            warnings.warn(f"{config.watchdog_device or config.device} has no hardware watchdog ({exc}); only the "
                          "software watchdog of the control loop protects the valve", RuntimeWarning, stacklevel=3)
            return
        try:
            watchdog.cfg_watchdog_ao_expir_states([AOExpirationState(
                physical_channel=channel, expiration_state=self.safe_voltage,
                output_type=WatchdogAOExpirState.VOLTAGE)])
            watchdog.start()
        except nidaqmx.errors.DaqError as exc:
            watchdog.close()
            self.watchdog_active = False
            warnings.warn(f"the watchdog of {config.watchdog_device or config.device} cannot drive {channel} "
                          f"({exc}); only the software watchdog protects the valve", RuntimeWarning, stacklevel=3)
            return
        self._watchdog = watchdog
        self.watchdog_active = True

    def _release(self) -> None:
        for task in (self._watchdog, self._input, self._output):
            if task is not None:
                try:
                    task.close()
                except Exception:  # noqa: BLE001 - releasing what is left; the device may be gone
                    pass
        self._watchdog = self._input = self._output = None

    def _check_open(self) -> None:
        if self._closed:
            raise DaqDisconnectedError(f"NI-DAQ {self.config.device}: the backend is closed")

    def _errors(self, doing: str):
        """A context that turns nidaqmx's errors into the backend's, naming the device."""
        return _MappedErrors(self._nidaqmx, self.config.device, doing)


class _MappedErrors:
    """nidaqmx.errors.DaqNotFoundError / DaqError -> the backend's DaqError subclasses."""

    def __init__(self, nidaqmx, device: str, doing: str) -> None:
        self.nidaqmx, self.device, self.doing = nidaqmx, device, doing

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind, exc, traceback) -> bool:
        if exc is None:
            return False
        errors = self.nidaqmx.errors
        if isinstance(exc, errors.DaqNotFoundError):
            raise DaqNotFoundError(f"NI-DAQ {self.device}: the NI-DAQmx driver is not installed ({exc}); the "
                                   "nidaqmx package is only its Python API: install NI-DAQmx from ni.com "
                                   "(`python -m nidaqmx installdriver` on Windows and supported Linux)") from None
        if isinstance(exc, errors.DaqError):
            code = exc.error_code
            where = f"NI-DAQ {self.device}, {self.doing}"
            if code in _NOT_FOUND:
                raise DaqNotFoundError(f"{where}: device {self.device!r} not found (status {code}); check its name "
                                       "in NI MAX and the configuration file's 'device'") from None
            if code in _REMOVED:
                raise DaqDisconnectedError(f"{where}: the device was removed (status {code})") from None
            if code in _TIMEOUT:
                raise DaqTimeoutError(f"{where}: timed out (status {code})") from None
            raise DaqError(f"{where}: {exc}") from None
        return False
