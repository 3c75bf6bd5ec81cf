"""The NI backend through the real ``nidaqmx`` package over a fake driver with NI-DAQmx's rules.

Only nidaqmx's library interpreter (its ctypes layer over the C driver) is replaced, by
:mod:`fake_daqmx`: nidaqmx's Task, channel collections, stream reader/writer, WatchdogTask,
System and enum conversions run as on a bench, so a wrong enum or a call the driver does not
have fails here. Independent truth: the fake card's own record of what reached its output
(``history``, ``valve``), its EEPROM writes and its task transitions.
"""

from __future__ import annotations

import threading
import time
import warnings
from types import SimpleNamespace

import pytest

pytest.importorskip("nidaqmx", reason="the nidaqmx package is not installed (pip install pam-gym[dev])")

from fake_daqmx import FakeCard, install  # noqa: E402
from pam_gym.hardware.backend import (DaqDisconnectedError, DaqError, DaqTimeoutError, DaqUnsupportedError,  # noqa: E402
                                      DaqWatchdogError)
from pam_gym.hardware.nidaq import NidaqBackend, NidaqConfig, read_power_up_state, set_power_up_state  # noqa: E402
from pam_gym.hardware.safety import Watchdog  # noqa: E402

SAFE = 2.35  # [V] the default truth's venting safe voltage
FILL = 8.0  # [V] a fill command
DT = 5e-3  # [s] control period


def backend(card_options=None, monkeypatch=None, **config) -> tuple[NidaqBackend, FakeCard]:
    card = install(monkeypatch, FakeCard(**(card_options or {})))
    return NidaqBackend(NidaqConfig(safe_voltage=SAFE, **config)), card


def settle(daq: NidaqBackend, ticks: int = 10) -> None:
    """What the environment's reset does on the backend: clear a watchdog expiry once safe,
    then the safe state and a few paced reads (kicks included, as the settle loop has them)."""
    daq.safe_state()
    if daq.watchdog_expired:
        daq.clear_expiration()
    for _ in range(ticks):
        time.sleep(DT)
        daq.kick_watchdog()
        daq.read()


def episode(daq: NidaqBackend, seconds: float) -> None:
    """What the environment's steps do: command (write and kick), wait a period, read; then the
    truncation's safe state."""
    for _ in range(round(seconds / DT)):
        daq.command(FILL)
        time.sleep(DT)
        daq.read()
    daq.safe_state()


def watchdog_actions(card: FakeCard) -> list:
    return [entry for entry in card.history if entry[3] == "watchdog"]


# ------------------------------------------------------------------ 1. the device watchdog
def test_pauses_between_episodes_do_not_lock_the_card(monkeypatch):
    """A 1 s device watchdog: reset, a 1 s episode, a 1.5 s pause and two more resets, no fault."""
    daq, card = backend(monkeypatch=monkeypatch, watchdog_timeout=1.0)
    assert daq.watchdog_active
    time.sleep(1.2)  # the env's construction and a slow first reset: the timer does not run from the safe state
    settle(daq)
    episode(daq, 1.0)
    time.sleep(1.5)  # a training update between episodes
    settle(daq)
    settle(daq)
    assert watchdog_actions(card) == [] and not card.expired
    assert card.valve == SAFE and card.history[-1][2] == SAFE
    daq.close()


def test_a_stalled_episode_expires_locks_and_is_cleared_by_reset(monkeypatch):
    daq, card = backend(monkeypatch=monkeypatch, watchdog_timeout=0.05)
    settle(daq, 2)
    daq.command(FILL)
    time.sleep(0.1)  # the agent stalls: no kick
    assert card.valve == SAFE and [entry[2] for entry in watchdog_actions(card)] == [SAFE]
    assert daq.watchdog_expired
    with pytest.raises(DaqWatchdogError) as raised:
        daq.command(FILL)
    assert raised.value.fault == "watchdog"
    with pytest.raises(DaqWatchdogError):
        daq.kick_watchdog()
    assert card.valve == SAFE  # the stale command never reached the valve
    settle(daq)  # the next reset: safe, cleared, and the card takes commands again
    assert not daq.watchdog_expired and not card.expired
    daq.command(FILL)
    assert card.valve == FILL
    daq.close()
    assert card.valve == SAFE and card.tasks == {}


def test_the_device_itself_locks_writes_and_timer_resets_until_cleared(monkeypatch):
    """The lock is the card's (-200678 / -200644 through nidaqmx), not only the backend's flag."""
    daq, card = backend(monkeypatch=monkeypatch, watchdog_timeout=0.05)
    daq.command(FILL)
    time.sleep(0.08)
    daq._locked = False  # as if the backend had not seen it: the card's own error must be named
    with pytest.raises(DaqWatchdogError, match="status -200678"):
        daq.write_valve(FILL)
    daq._locked = False
    with pytest.raises(DaqWatchdogError, match="status -200644"):
        daq.kick_watchdog()
    daq.safe_state()  # quiet: the card holds its expiration state, the safe voltage
    assert card.valve == SAFE
    daq.close()


# ------------------------------------------------------------------ 2. no device watchdog
def test_a_card_without_an_output_watchdog_is_refused_unless_waived(monkeypatch):
    with pytest.raises(DaqUnsupportedError, match="allow_no_device_watchdog") as raised:
        backend({"ao_expiration_states": False}, monkeypatch)
    assert "kill -9" in str(raised.value) and "expiration states are not supported" in str(raised.value)
    with pytest.warns(RuntimeWarning, match="running without it"):
        daq, card = backend({"ao_expiration_states": False}, monkeypatch, allow_no_device_watchdog=True)
    assert not daq.watchdog_active and card.watchdog_tasks() == []  # the refused one was released
    daq.command(FILL)
    assert card.valve == FILL
    daq.close()
    with pytest.raises(ValueError, match="watchdog_timeout = None leaves the valve.*allow_no_device_watchdog"):
        NidaqConfig(safe_voltage=SAFE, watchdog_timeout=None)


# ------------------------------------------------------------------ 3. the power-up state
def test_the_backend_never_writes_the_eeprom(monkeypatch):
    daq, card = backend(monkeypatch=monkeypatch)
    daq.safe_voltage = 2.0
    daq.safe_voltage = SAFE
    daq.close()
    assert card.eeprom_writes == 0
    assert not any(call.startswith("set_analog_power_up") for call in card.calls)


def test_set_power_up_state_writes_once_with_the_voltage_channel_type(monkeypatch):
    card = install(monkeypatch, FakeCard())
    assert read_power_up_state("Dev1", "ao0") == 0.0  # never set: NI's 0 V
    assert set_power_up_state("Dev1", "ao0", SAFE) == SAFE
    assert card.power_up["Dev1/ao0"] == (SAFE, 0) and card.eeprom_writes == 1  # PowerUpChannelType.CHANNEL_VOLTAGE
    daq = NidaqBackend(NidaqConfig(safe_voltage=SAFE))
    assert daq.power_up_voltage == SAFE and card.eeprom_writes == 1
    daq.close()
    with pytest.raises(ValueError, match=r"volts = 11.0 V is outside the allowed range \[0, 10\] V"):
        set_power_up_state("Dev1", "ao0", 11.0)


def test_a_linux_driver_without_the_call_gives_the_projects_error(monkeypatch):
    options = {"platform": "linux", "power_up_call": False}
    daq, card = backend(options, monkeypatch)  # the constructor does not touch it
    assert daq.power_up_voltage is None
    daq.close()
    with pytest.raises(DaqUnsupportedError, match="lacks the call.*NI MAX") as raised:
        set_power_up_state("Dev1", "ao0", SAFE)
    assert isinstance(raised.value, DaqError) and card.eeprom_writes == 0


@pytest.mark.parametrize("polarity, neutral, fills", [(-1, 5.05, True), (1, 5.05, False)])
def test_a_reset_state_that_fills_is_warned_about(monkeypatch, polarity, neutral, fills):
    """0 V is NI's reset state: on a bench whose fill side is below neutral it fills the muscle."""
    calibration = SimpleNamespace(fill_polarity=polarity, neutral_voltage=neutral, deadband_fill_v=0.4,
                                  safe_voltage=neutral + polarity * 2.7)
    daq, _ = backend({"platform": "linux", "power_up_call": False}, monkeypatch)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert daq.check_power_up_state(calibration) == 0.0
    messages = [str(w.message) for w in caught]
    assert (len(messages) == 1 and "fills the muscle" in messages[0] and "set_power_up_state" in messages[0]) == fills
    assert fills or messages == []
    daq.close()


# ------------------------------------------------------------------ 4. timeouts and the trip path
def test_reads_time_out_at_the_configured_timeout(monkeypatch):
    daq, card = backend(monkeypatch=monkeypatch, io_timeout=0.02)
    card.read_stall = 3.0
    start = time.perf_counter()
    with pytest.raises(DaqTimeoutError, match="status -200474") as raised:
        daq.read()
    assert time.perf_counter() - start < 0.5 and raised.value.fault == "daq_timeout"  # not nidaqmx's 10 s
    daq.close()


def test_a_stalled_read_does_not_delay_the_watchdogs_safe_command(monkeypatch):
    """The environment's loop holds its device lock through a read stalled for 3 s; its software
    watchdog thread trips through the backend without that lock: the valve is safe within 0.25 s."""
    daq, card = backend(monkeypatch=monkeypatch, io_timeout=5.0, watchdog_timeout=10.0)
    assert daq.concurrent_trip
    device_lock = threading.Lock()
    daq.command(FILL)
    card.read_stall = 3.0
    stalled = threading.Event()

    def loop():
        with device_lock:
            stalled.set()
            daq.read()

    thread = threading.Thread(target=loop)
    watchdog = Watchdog(0.02, daq.trip)
    try:
        thread.start()
        stalled.wait()
        start = time.perf_counter()
        watchdog.arm()
        while card.valve != SAFE and time.perf_counter() - start < 2.0:
            time.sleep(1e-3)
        assert time.perf_counter() - start < 0.25 and watchdog.tripped
    finally:
        watchdog.stop()
        thread.join()
    with pytest.raises(DaqWatchdogError, match="locked"):  # the loop's next, stale command
        daq.command(FILL)
    assert card.valve == SAFE
    daq.clear_expiration()
    daq.command(FILL)
    assert card.valve == FILL
    daq.close()


# ------------------------------------------------------------------ 5. named errors
@pytest.mark.parametrize("call, code, error", [
    ("read_analog_f64", -201003, DaqDisconnectedError),
    ("read_analog_f64", -50405, DaqDisconnectedError),
    ("read_analog_f64", -200474, DaqTimeoutError),
    ("write_analog_scalar_f64", -200678, DaqWatchdogError),
    ("control_watchdog_task", -200644, DaqWatchdogError),
])
def test_daqmx_status_codes_are_named(monkeypatch, call, code, error):
    daq, card = backend(monkeypatch=monkeypatch)
    daq.command(FILL)
    card.fail[call] = code
    with pytest.raises(error, match=f"status {code}") as raised:
        daq.read() if call == "read_analog_f64" else daq.command(FILL)
    assert type(raised.value) is error
    assert raised.value.fault == {DaqDisconnectedError: "disconnect", DaqTimeoutError: "daq_timeout",
                                  DaqWatchdogError: "watchdog"}[error]
    daq.close()


def test_an_unplugged_card_is_a_disconnect(monkeypatch):
    daq, card = backend(monkeypatch=monkeypatch)
    card.unplugged = True
    for call in (daq.read, lambda: daq.command(FILL)):
        with pytest.raises(DaqDisconnectedError, match="not accessible"):
            call()
    with pytest.warns(RuntimeWarning, match="could not write the safe voltage"):
        daq.close()


# ------------------------------------------------------------------ 6. tasks and pacing
def test_tasks_are_started_once_and_served_by_the_stream_reader_and_writer(monkeypatch):
    daq, card = backend(monkeypatch=monkeypatch)
    for _ in range(50):
        daq.command(FILL)
        daq.read()
    daq.safe_state()
    assert card.implicit_transitions == 0
    assert card.calls.count("read_analog_f64") == 50 and card.calls.count("write_analog_scalar_f64") == 52
    daq.close()


def test_hardware_timed_single_point_paces_the_reads(monkeypatch):
    rate = 200.0
    daq, card = backend(monkeypatch=monkeypatch, sample_clock_rate=rate)
    assert daq.hardware_paced
    tasks = {task.name: task for task in card.tasks.values()}
    output, inputs = tasks["pam-gym valve"], tasks["pam-gym inputs"]
    assert output.clock_source == "/Dev1/ai/SampleClock" and output.rate == inputs.rate == rate
    assert output.running and inputs.running and output.t0 < inputs.t0  # the clocked output first
    start = time.perf_counter()
    for _ in range(20):
        daq.read()  # each waits for the next tick of the card's clock
    assert time.perf_counter() - start == pytest.approx(20 / rate, abs=0.03)
    daq.close()
    with pytest.raises(DaqUnsupportedError, match="sample_clock_rate_Hz to null"):
        backend({"hw_timed": False}, monkeypatch, sample_clock_rate=rate)
    with pytest.raises(ValueError, match="io_timeout = 0.004 s must exceed the sample clock's period"):
        NidaqConfig(safe_voltage=SAFE, sample_clock_rate=rate, io_timeout=0.004)


def test_a_version_1_configuration_still_reads(tmp_path):
    import json

    data = NidaqConfig(safe_voltage=SAFE).to_dict()
    for key in ("allow_no_device_watchdog", "io_timeout_s", "sample_clock_rate_Hz"):
        del data[key]
    data.update(version=1, power_up_safe=True)
    path = tmp_path / "v1.json"
    path.write_text(json.dumps(data))
    assert NidaqConfig.load(path) == NidaqConfig(safe_voltage=SAFE)
