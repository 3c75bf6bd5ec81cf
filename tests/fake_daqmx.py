"""A fake NI-DAQmx driver under the real ``nidaqmx`` package: only its library interpreter is replaced.

``nidaqmx`` turns every Task, channel collection, stream reader/writer, WatchdogTask and System
call into a call of the interpreter that ``nidaqmx.utils._select_interpreter`` makes:
``nidaqmx._library_interpreter.LibraryInterpreter()`` (looked up at each call), the ctypes layer
over the C driver. :func:`install` puts :class:`FakeInterpreter` there, over one :class:`FakeCard`,
so the package's own Python (enum ``.value`` conversions, channel strings, argument order) stays
in the path: a wrong enum or a call the fake does not model fails the test.

The card follows the DAQmx rules of docs/hardware.md (``HARDWARE.md``'s "NI-DAQmx rules"):

* watchdog: the timer runs once its task is started; only a RESET_TIMER kicks it; on expiry the
  configured AO lines go to their expiration states and lock: writes fail with -200678 and timer
  resets with -200644 until CLEAR_EXPIRATION (or the watchdog task is cleared); expiration states
  exist only where ``ao_expiration_states`` (a cDAQ-like card);
* power-up states: ``DAQmxSetAnalogPowerUpStatesWithOutputType`` takes ``PowerUpChannelType``
  (0-2) and writes the EEPROM (counted); the deprecated ``DAQmxSetAnalogPowerUpStates`` exists on
  ``platform="windows"`` only, and ``power_up_call=False`` is a driver that lacks the current one
  (both raise nidaqmx's ``DaqFunctionNotSupportedError``, as a missing symbol does);
* on-demand tasks: a read or an auto-start write on an unstarted task starts and stops it
  (counted in ``implicit_transitions``); timeouts raise -200474; an unplugged card -201003;
* hardware-timed single point (``hw_timed``): each read blocks until the next tick of the
  input's sample clock; an output task must be clocked from ``/Dev/ai/SampleClock``.

Time is ``time.perf_counter``; the watchdog's expiry is applied, at its own instant, at the next
call or when the test looks (``card.valve``), as the card would have acted by then.
"""

from __future__ import annotations

import itertools
import math
import threading
import time

import nidaqmx._library_interpreter
from nidaqmx.constants import (AcquisitionType, FillMode, PowerUpChannelType, TerminalConfiguration, VoltageUnits,
                               WatchdogAOExpirState, WDTTaskAction)
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.errors import DaqError, DaqFunctionNotSupportedError, DaqReadError, DaqWriteError
from nidaqmx.utils import flatten_channel_string, unflatten_channel_string

_TASK_NAME, _CHANNEL_NAMES, _NUM_CHANS, _READ_NUM_CHANS = 0x1276, 0x1273, 0x2181, 0x217B
_WATCHDOG_EXPIRED = 0x21A8
_CURRENT_CALL = "DAQmxSetAnalogPowerUpStatesWithOutputType"


class _Task:
    def __init__(self, name: str, watchdog: bool = False) -> None:
        self.name, self.watchdog = name, watchdog
        self.channels: list[tuple[str, str]] = []  # (physical, "ai" | "ao")
        self.running = False
        self.rate: float | None = None
        self.clock_source = ""
        self.t0 = 0.0  # start of the sample clock
        self.ticks = 0  # sample clock ticks read
        self.timeout = 0.0  # watchdog [s]
        self.last_reset = 0.0
        self.expiration: dict[str, float] = {}
        self.pending: float | None = None  # written to an unstarted task: output at its start


class FakeCard:
    """One device ``device`` with ``ai0``-``ai7`` and ``ao0``-``ao1`` (module docstring for the options).

    State a test reads: ``outputs`` (AO physical channel -> volts now), ``history`` ((t, channel,
    volts, by): ``by`` "host" or "watchdog"), ``power_up`` (channel -> (volts, type)),
    ``eeprom_writes``, ``implicit_transitions``, ``calls`` (interpreter method names in order).
    A test sets ``inputs`` (AI channel -> volts), ``read_stall`` [s] (each read blocks this long
    before it reads or times out), ``unplugged``, ``fail`` (interpreter method name -> the DAQmx
    status code its next call fails with).
    """

    def __init__(self, device: str = "Dev1", *, platform: str = "windows", ao_expiration_states: bool = True,
                 power_up_call: bool = True, hw_timed: bool = True) -> None:
        self.device, self.platform = device, platform
        self.ao_expiration_states, self.power_up_call, self.hw_timed = ao_expiration_states, power_up_call, hw_timed
        self.inputs = {f"{device}/ai{k}": 1.0 + 0.5 * k for k in range(8)}
        self.outputs = {f"{device}/ao{k}": 0.0 for k in range(2)}  # NI's reset state: 0 V
        self.power_up = {name: (0.0, PowerUpChannelType.CHANNEL_VOLTAGE.value) for name in self.outputs}
        self.history: list[tuple[float, str, float, str]] = []
        self.eeprom_writes = 0
        self.implicit_transitions = 0
        self.calls: list[str] = []
        self.read_stall = 0.0
        self.unplugged = False
        self.fail: dict[str, int] = {}
        self.expired = False
        self.lock = threading.RLock()  # the card's state; never held while a call blocks
        self.tasks: dict[int, _Task] = {}
        self._handles = itertools.count(1)

    # ------------------------------------------------------------------ what a test looks at
    @property
    def valve(self) -> float:
        """The voltage on ``ao0`` now (the watchdog's expiry applied)."""
        with self.lock:
            self.update()
            return self.outputs[f"{self.device}/ao0"]

    def watchdog_tasks(self) -> list[_Task]:
        return [task for task in self.tasks.values() if task.watchdog]

    # ------------------------------------------------------------------ the card's own behaviour
    def update(self) -> None:
        """Apply a watchdog expiry that has come due (at its own instant)."""
        now = time.perf_counter()
        for task in self.watchdog_tasks():
            if task.running and not self.expired and now >= task.last_reset + task.timeout:
                self.expired = True
                for channel, volts in task.expiration.items():
                    self.outputs[channel] = volts
                    self.history.append((task.last_reset + task.timeout, channel, volts, "watchdog"))

    def error(self, code: int, message: str, kind=DaqError, **extra):
        return kind(f"fake DAQmx: {message}", code, **extra)


class FakeInterpreter:
    """The driver layer ``nidaqmx`` calls (the methods of ``nidaqmx._library_interpreter.LibraryInterpreter``
    that the backend's path uses); any other call raises ``NotImplementedError`` naming it."""

    def __init__(self, card: FakeCard) -> None:
        self.card = card

    def __getattr__(self, name: str):
        def missing(*args, **kwargs):
            raise NotImplementedError(f"fake DAQmx: the interpreter call {name} is not modelled")
        return missing

    # ------------------------------------------------------------------ helpers
    def _enter(self, name: str) -> FakeCard:
        card = self.card
        with card.lock:
            card.calls.append(name)
            card.update()
        if card.unplugged:
            raise card.error(DAQmxErrors.DEV_CANNOT_BE_ACCESSED.value, "device cannot be accessed")
        if name in card.fail:
            raise card.error(card.fail.pop(name), f"{name} failed (injected)")
        return card

    def _task(self, handle) -> _Task:
        task = self.card.tasks.get(handle)
        if task is None:
            raise self.card.error(DAQmxErrors.INVALID_TASK.value, f"invalid task handle {handle!r}")
        return task

    def _physical(self, names: str, kind: str) -> list[str]:
        card, found = self.card, []
        for name in unflatten_channel_string(names):
            device, _, channel = name.partition("/")
            if device != card.device:
                raise card.error(DAQmxErrors.INVALID_DEVICE_ID.value, f"device {device!r} not found")
            if not (channel.startswith(kind) and name in (card.inputs if kind == "ai" else card.outputs)):
                raise card.error(DAQmxErrors.INVALID_PHYS_CHAN_TYPE.value, f"{name!r} is not a {kind} channel")
            found.append(name)
        return found

    @staticmethod
    def _enum(enum, value: int, what: str):
        try:
            return enum(value)
        except ValueError:
            raise DaqError(f"fake DAQmx: {what} = {value!r} is not a {enum.__name__} value",
                           DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value) from None

    # ------------------------------------------------------------------ tasks
    def create_task(self, name):
        card = self._enter("create_task")
        with card.lock:
            handle = next(card._handles)
            card.tasks[handle] = _Task(name or f"_unnamedTask<{handle}>")
        return handle, True

    def hash_task_handle(self, handle):
        return hash(handle)

    def get_task_attribute_string(self, handle, attribute):
        task = self._task(handle)
        if attribute == _TASK_NAME:
            return task.name
        if attribute == _CHANNEL_NAMES:
            return flatten_channel_string([name for name, _ in task.channels])
        raise NotImplementedError(f"fake DAQmx: task attribute {attribute:#x}")

    def get_task_attribute_uint32(self, handle, attribute):
        if attribute == _NUM_CHANS:
            return len(self._task(handle).channels)
        raise NotImplementedError(f"fake DAQmx: task attribute {attribute:#x}")

    def get_read_attribute_uint32(self, handle, attribute):
        if attribute == _READ_NUM_CHANS:
            return len(self._task(handle).channels)
        raise NotImplementedError(f"fake DAQmx: read attribute {attribute:#x}")

    def internal_get_last_created_chan(self):
        raise DaqFunctionNotSupportedError("fake DAQmx: DAQmxInternalGetLastCreatedChan is not in this driver")

    def create_ai_voltage_chan(self, handle, physical_channel, name, terminal_config, min_val, max_val, units,
                               custom_scale_name):
        self._enter("create_ai_voltage_chan")
        self._enum(TerminalConfiguration, terminal_config, "terminal configuration")
        if self._enum(VoltageUnits, units, "units") is not VoltageUnits.VOLTS or not min_val < max_val:
            raise self.card.error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, "bad range or units")
        task = self._task(handle)
        task.channels += [(name, "ai") for name in self._physical(physical_channel, "ai")]

    def create_ao_voltage_chan(self, handle, physical_channel, name, min_val, max_val, units, custom_scale_name):
        self._enter("create_ao_voltage_chan")
        if self._enum(VoltageUnits, units, "units") is not VoltageUnits.VOLTS or not min_val < max_val:
            raise self.card.error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, "bad range or units")
        task = self._task(handle)
        task.channels += [(name, "ao") for name in self._physical(physical_channel, "ao")]

    def cfg_samp_clk_timing(self, handle, rate, source, active_edge, sample_mode, samps_per_chan):
        card = self._enter("cfg_samp_clk_timing")
        task = self._task(handle)
        mode = self._enum(AcquisitionType, sample_mode, "sample mode")
        if mode is not AcquisitionType.HW_TIMED_SINGLE_POINT or not card.hw_timed:
            raise card.error(DAQmxErrors.NON_BUFFERED_AND_HW_TIMED.value,
                             "hardware-timed single point is not supported by this device")
        if task.channels and task.channels[0][1] == "ao" and source != f"/{card.device}/ai/SampleClock":
            raise card.error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"output clock source {source!r}")
        task.rate, task.clock_source = float(rate), source

    def start_task(self, handle):
        card = self._enter("start_task")
        with card.lock:
            task = self._task(handle)
            task.running = True
            task.t0 = task.last_reset = time.perf_counter()
            task.ticks = 0
            if task.pending is not None:
                (name, _), = task.channels
                card.outputs[name] = task.pending
                card.history.append((task.t0, name, task.pending, "host"))
                task.pending = None

    def stop_task(self, handle):
        card = self._enter("stop_task")
        with card.lock:
            self._task(handle).running = False  # a stopped watchdog keeps its lock

    def clear_task(self, handle):
        card = self.card
        with card.lock:
            card.calls.append("clear_task")
            card.update()
            task = card.tasks.pop(handle, None)
            if task is not None and task.watchdog:
                card.expired = False  # clearing the watchdog task ends its lock

    # ------------------------------------------------------------------ reads and writes
    def read_analog_f64(self, handle, number_of_samples_per_channel, timeout, fill_mode, read_array):
        card = self._enter("read_analog_f64")
        self._enum(FillMode, fill_mode, "fill mode")
        task = self._task(handle)
        if not task.running:
            card.implicit_transitions += 2  # started for this read and stopped after it
        wait = card.read_stall
        if task.rate is not None and task.running:
            task.ticks += 1
            wait = max(wait, task.t0 + task.ticks / task.rate - time.perf_counter())
        if timeout >= 0 and wait > timeout:
            time.sleep(timeout)
            raise card.error(DAQmxErrors.OPERATION_TIMED_OUT.value, f"read timed out after {timeout:g} s",
                             DaqReadError, samps_per_chan_read=0)
        if wait > 0.0:
            time.sleep(wait)
        with card.lock:
            for k, (name, _) in enumerate(task.channels):
                read_array[k] = card.inputs[name]
        return read_array, 1

    def write_analog_scalar_f64(self, handle, auto_start, timeout, value):
        card = self._enter("write_analog_scalar_f64")
        with card.lock:
            task = self._task(handle)
            if not task.running:
                if not auto_start:
                    task.pending = float(value)
                    return
                card.implicit_transitions += 2
            (name, _), = task.channels
            locked = card.expired and any(name in wd.expiration for wd in card.watchdog_tasks())
            if locked:
                raise card.error(DAQmxErrors.WRITE_FAILED_BECAUSE_WATCHDOG_EXPIRED.value,
                                 "write failed because the watchdog timer expired", DaqWriteError,
                                 samps_per_chan_written=0)
            card.outputs[name] = float(value)
            card.history.append((time.perf_counter(), name, float(value), "host"))

    # ------------------------------------------------------------------ the watchdog
    def create_watchdog_timer_task_ex(self, device_name, session_name, timeout):
        card = self._enter("create_watchdog_timer_task_ex")
        if device_name != card.device:
            raise card.error(DAQmxErrors.INVALID_DEVICE_ID.value, f"device {device_name!r} not found")
        with card.lock:
            handle = next(card._handles)
            task = card.tasks[handle] = _Task(session_name or f"_unnamedTask<{handle}>", watchdog=True)
            task.timeout = float(timeout)
        return handle, True

    def cfg_watchdog_ao_expir_states(self, handle, channel_names, expir_state_array, output_type_array):
        card = self._enter("cfg_watchdog_ao_expir_states")
        task = self._task(handle)
        if not card.ao_expiration_states:
            raise card.error(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT.value,
                             "analog output expiration states are not supported by this device")
        if card.expired:
            raise card.error(DAQmxErrors.CONFIG_FAILED_BECAUSE_WATCHDOG_EXPIRED.value, "the watchdog expired")
        for output_type in output_type_array:
            if self._enum(WatchdogAOExpirState, int(output_type), "output type") is not WatchdogAOExpirState.VOLTAGE:
                raise card.error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, "only voltage outputs here")
        with card.lock:
            names = self._physical(channel_names, "ao")
            task.expiration = dict(zip(names, (float(v) for v in expir_state_array)))

    def control_watchdog_task(self, handle, action):
        card = self._enter("control_watchdog_task")
        with card.lock:
            task = self._task(handle)
            action = self._enum(WDTTaskAction, action, "watchdog action")
            if action is WDTTaskAction.RESET_TIMER:
                if card.expired:
                    raise card.error(DAQmxErrors.CANT_RESET_EXPIRED_WATCHDOG.value,
                                     "cannot reset an expired watchdog timer")
                task.last_reset = time.perf_counter()
            else:  # CLEAR_EXPIRATION: unlocked; the lines keep their expiration states until written
                card.expired = False
                task.last_reset = time.perf_counter()

    def get_watchdog_attribute_bool(self, handle, lines, attribute):
        card = self._enter("get_watchdog_attribute_bool")
        self._task(handle)
        if attribute == _WATCHDOG_EXPIRED:
            return card.expired
        raise NotImplementedError(f"fake DAQmx: watchdog attribute {attribute:#x}")

    # ------------------------------------------------------------------ power-up states (the EEPROM)
    def set_analog_power_up_states(self, device_name, channel_names, state, channel_type):
        card = self._enter("set_analog_power_up_states")
        if card.platform != "windows":
            raise DaqFunctionNotSupportedError("fake DAQmx: DAQmxSetAnalogPowerUpStates is not in this driver")
        self._store_power_up([f"{n}" for n in channel_names], state, channel_type)

    def set_analog_power_up_states_with_output_type(self, channel_names, state_array, channel_type_array):
        card = self._enter("set_analog_power_up_states_with_output_type")
        if not card.power_up_call:
            raise DaqFunctionNotSupportedError(f"fake DAQmx: {_CURRENT_CALL} is not in this driver")
        self._store_power_up(unflatten_channel_string(channel_names), state_array, channel_type_array)

    def get_analog_power_up_states_with_output_type(self, channel_names, array_size):
        card = self._enter("get_analog_power_up_states_with_output_type")
        if not card.power_up_call:
            raise DaqFunctionNotSupportedError("fake DAQmx: DAQmxGetAnalogPowerUpStatesWithOutputType is not in "
                                               "this driver")
        names = unflatten_channel_string(channel_names)
        if len(names) != array_size:
            raise card.error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, "array size")
        states = [card.power_up[name] for name in self._physical(channel_names, "ao")]
        return [s for s, _ in states], [t for _, t in states]

    def _store_power_up(self, names, states, types) -> None:
        card = self.card
        for channel_type in types:
            self._enum(PowerUpChannelType, int(channel_type), "power-up channel type")
        for name, volts, channel_type in zip(self._physical(flatten_channel_string(list(names)), "ao"), states, types):
            if not (math.isfinite(volts) and 0.0 <= volts <= 10.0):
                raise card.error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"power-up state {volts!r} V")
            card.power_up[name] = (float(volts), int(channel_type))
        card.eeprom_writes += 1


def install(monkeypatch, card: FakeCard | None = None) -> FakeCard:
    """Make ``nidaqmx`` drive ``card`` (a new default :class:`FakeCard` if None) for the test; returns it."""
    card = FakeCard() if card is None else card
    monkeypatch.setattr(nidaqmx._library_interpreter, "LibraryInterpreter", lambda: FakeInterpreter(card))
    return card
