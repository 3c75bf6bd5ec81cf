"""The DAQ backends (pam_gym.hardware): the emulated bench against the simulation and its own truth,
its faults and watchdog, the same bench over a loopback socket, and the NI backend without its driver."""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from pam_gym.hardware import (FAULTS, BenchTruth, DaqDisconnectedError, DaqNotFoundError, DaqTimeoutError,
                              EmulatedBench, EmulatorServer, InputChannel, MonotonicClock, NidaqBackend, NidaqConfig,
                              Pacer, RemoteBackend, VirtualClock)
from pam_gym.hardware.backend import DaqWatchdogError
from pam_gym.hardware.remote import CLIENT_BUSY_POLL, EMULATOR_WATCHDOG
from pam_gym.physics.params import PAMParams
from pam_gym.task import Sensing
from pam_gym.simulation import Simulation
from pam_gym_cli.main import main as cli_main

DT = 1e-3  # control period of the tests [s]
ADC_STEP = 20.0 / 2**16  # 16 bits over +-10 V
DAC_STEP = 10.0 / 2**16  # 16 bits over 0-10 V


def run(bench: EmulatedBench, volts: float, seconds: float, dt: float = DT) -> list:
    """Write ``volts`` every ``dt`` for ``seconds`` on a virtual clock; the samples read after each period."""
    samples = []
    for _ in range(round(seconds / dt)):
        bench.write_valve(volts)
        bench.clock.sleep_until(bench.clock.now() + dt)
        samples.append(bench.read())
    return samples


def lift(bench: EmulatedBench, seconds: float = 0.35) -> None:
    """Fill at full opening for a while, then close at the true neutral (inside the dead band)."""
    truth = bench.truth
    run(bench, truth.neutral_voltage + truth.fill_polarity * truth.full_scale * 0.9, seconds)
    run(bench, truth.neutral_voltage, 1.5)


# ------------------------------------------------------------------ emulated bench: the plant
def test_a_voltage_inside_the_dead_band_holds_the_mass_and_the_pressure():
    bench = EmulatedBench()
    lift(bench)
    before = bench.true_state()
    assert 0.02 < before["x"] < 0.09  # mid-stroke, not on a stop
    # anywhere inside the true dead band, on either side of neutral, the valve is closed
    for offset in (0.0, 0.3, -0.3):
        run(bench, bench.truth.neutral_voltage + offset, 0.5)
    after = bench.true_state()
    assert abs(after["x"] - before["x"]) < 1e-6
    assert abs(after["p"] - before["p"]) < 1.0
    assert abs(after["v"]) < 1e-5


@pytest.mark.parametrize("polarity", [1, -1])
def test_full_fill_lifts_the_mass_on_the_side_the_polarity_says(polarity):
    truth = BenchTruth(fill_polarity=polarity)
    fill, vent = (10.0, 0.0) if polarity == 1 else (0.0, 10.0)
    bench = EmulatedBench(PAMParams.bench(mass=1.0), truth)  # a light load
    run(bench, vent, 0.2)
    assert bench.true_state()["x"] == 0.0  # venting keeps it down
    run(bench, fill, 1.0)
    state = bench.true_state()
    assert state["x"] == pytest.approx(bench.params.stroke)  # at the upper stop
    assert state["p"] > bench.params.holding_pressure(bench.params.stroke) + 5e4  # and still filling


def test_the_trajectory_of_a_voltage_sequence_is_the_simulations():
    params = PAMParams.bench()
    truth = BenchTruth.for_params(params)
    # the simulation starts with the valve closed; the bench powers up at its safe voltage unless told
    bench = EmulatedBench(params, truth, control_period=DT, safe_voltage=truth.neutral_voltage)
    sim = Simulation(params, 1, dt=DT, physics_dt=1e-4, sensing=Sensing(command_delay_periods=1))
    sim.reset_member(0, np.random.default_rng(0))
    rng = np.random.default_rng(3)
    codes = np.repeat(rng.integers(0, 2**16, 60), 25)  # DAC codes held for 25 ms
    codes[:400] = round((truth.neutral_voltage + 3.0) / DAC_STEP)  # start with a lift
    max_err_x = max_err_p = 0.0
    for k, code in enumerate(codes):
        volts = float(code * DAC_STEP)
        bench.write_valve(volts)
        # the same valve command in mm^2: the opening is linear in the distance from neutral
        fraction = min(max(truth.fill_polarity * (volts - truth.neutral_voltage) / truth.full_scale, -1.0), 1.0)
        sim.step(np.array([fraction * params.max_valve_area * 1e6]))
        bench.clock.sleep_until((k + 1) * DT)
        state = bench.true_state()
        max_err_x = max(max_err_x, abs(state["x"] - sim.state[0, 0]))
        max_err_p = max(max_err_p, abs(state["p"] - sim.state[0, 2]))
    assert 0.0 < state["x"] < params.stroke or sim.state[0, 0] == state["x"]
    assert max_err_x < 1e-8  # 10 nm (a lift-off instant located from a last-bit different opening)
    assert max_err_p < 1e-2


def test_a_command_acts_after_the_latency():
    bench = EmulatedBench(PAMParams.bench(), sensing=Sensing(command_delay_periods=2), control_period=1e-3)
    bench.write_valve(7.0)
    bench.clock.sleep_until(2e-3 - 1e-4)
    assert bench.valve_voltage == pytest.approx(bench.safe_voltage, abs=DAC_STEP)
    bench.clock.sleep_until(2e-3)
    assert bench.valve_voltage == pytest.approx(7.0, abs=DAC_STEP)


# ------------------------------------------------------------------ emulated bench: the sensors
def test_every_input_is_quantised_to_20_volts_over_2_to_the_16():
    bench = EmulatedBench()
    samples = run(bench, 8.0, 0.3)
    for channel in ("position", "excitation", "pressure"):
        values = np.array([getattr(s, channel) for s in samples])
        codes = values / ADC_STEP
        assert np.array_equal(codes, np.round(codes))
        steps = np.diff(np.unique(values))
        assert steps.min() == pytest.approx(ADC_STEP, rel=1e-9)


def test_the_sensors_read_the_truths_scales_with_the_noise_of_the_sensing():
    params, sensing = PAMParams.bench(), Sensing.bench()
    truth = BenchTruth.for_params(params)
    bench = EmulatedBench(params, truth)
    samples = [bench.read() for _ in range(4000)]  # at rest on the lower stop, at Patm
    position = np.array([s.position for s in samples])
    pressure = np.array([s.pressure for s in samples])
    excitation = np.array([s.excitation for s in samples])
    # x = 0: the wiper's zero; Patm: the zero current across the shunt
    assert position.mean() == pytest.approx(truth.position_zero, abs=1e-4)
    assert pressure.mean() == pytest.approx(truth.pressure_zero_current * truth.shunt_resistance, abs=1e-4)
    assert excitation.mean() == pytest.approx(truth.excitation, abs=1e-4)
    quantisation = ADC_STEP**2 / 12.0  # variance the ADC adds
    position_std = math.sqrt(position.var() - quantisation) / truth.position_gain
    pressure_std = math.sqrt(pressure.var() - quantisation) / (16e-3 / truth.pressure_span * truth.shunt_resistance)
    assert position_std == pytest.approx(sensing.position_noise, rel=0.05)
    assert pressure_std == pytest.approx(sensing.pressure_noise, rel=0.05)


def test_the_same_seed_gives_the_same_bytes_and_another_seed_other_noise():
    def readings(seed):
        bench = EmulatedBench(seed=seed)
        return np.array([[s.t, s.position, s.excitation, s.pressure] for s in run(bench, 7.5, 0.2)])

    assert readings(5).tobytes() == readings(5).tobytes()
    assert readings(5).tobytes() != readings(6).tobytes()


def test_out_of_range_writes_name_the_value_and_the_range():
    bench = EmulatedBench()
    for volts in (-0.01, 10.01, math.nan, math.inf):
        with pytest.raises(ValueError, match=r"outside the output range \[0.0, 10.0\] V"):
            bench.write_valve(volts)
    assert bench.command_history == []


@pytest.mark.parametrize("field, value", [("fill_polarity", 0), ("neutral_voltage", 10.0),
                                          ("deadband_vent", -0.1), ("deadband_fill", 5.0),
                                          ("pressure_zero_current", 3.0e-3), ("shunt_resistance", 600.0),
                                          ("adc_bits", 4), ("excitation", 12.0)])
def test_a_bad_truth_names_its_field(field, value):
    with pytest.raises(ValueError, match=f"BenchTruth.{field}"):
        BenchTruth(**{field: value})


def test_the_default_safe_voltage_vents_beyond_the_dead_band():
    truth = BenchTruth(neutral_voltage=4.9, fill_polarity=-1, deadband_vent=0.5)
    bench = EmulatedBench(truth=truth)
    # polarity -1: venting is above neutral, half-way through the vent travel past the dead band
    assert bench.safe_voltage == pytest.approx(4.9 + 0.5 + 0.5 * (5.0 - 0.5))
    lift(bench)
    x0 = bench.true_state()["x"]
    bench.safe_state()
    bench.clock.advance(1.0)
    state = bench.true_state()
    assert state["x"] < x0 - 5e-3 and state["v"] < 0.0  # coming down
    bench.close()
    bench.close()  # idempotent
    assert bench.command_history[-1][1] == bench.safe_voltage
    with pytest.raises(DaqDisconnectedError, match="closed"):
        bench.read()


# ------------------------------------------------------------------ emulated bench: watchdog and faults
def command(bench: EmulatedBench, volts: float, seconds: float, dt: float = DT) -> None:
    """A control loop's ticks on a virtual clock: command (write and kick), wait a period, read."""
    for _ in range(round(seconds / dt)):
        bench.command(volts)
        bench.clock.sleep_until(bench.clock.now() + dt)
        bench.read()


def test_a_stalled_agent_gets_the_safe_voltage_at_the_watchdogs_timeout():
    bench = EmulatedBench(watchdog_timeout=0.05)
    command(bench, 8.0, 0.1)
    t_last = bench.command_history[-1][0]  # the last tick's command and kick
    bench.clock.advance(1.0)  # the agent stalls
    state = bench.true_state()
    assert bench.command_history[-1] == (pytest.approx(t_last + 0.05), bench.safe_voltage)
    assert bench.valve_voltage == pytest.approx(bench.safe_voltage, abs=DAC_STEP)
    assert state["t"] == pytest.approx(t_last + 1.0 + DT)
    # locked until cleared; then kicking keeps it quiet
    bench.safe_state()
    bench.clear_expiration()
    bench.command(8.0)
    for _ in range(10):
        bench.clock.advance(0.04)
        bench.kick_watchdog()
    assert [c[1] for c in bench.command_history if c[0] > t_last + 0.06] == [bench.safe_voltage, 8.0]


def test_a_write_is_not_a_kick_and_an_expired_watchdog_locks_until_cleared():
    """NI-DAQmx's rules: only a timer reset kicks; on expiry the device drives the safe voltage and
    refuses writes and timer resets until the expiration is cleared."""
    bench = EmulatedBench(watchdog_timeout=0.05)
    with pytest.raises(DaqWatchdogError, match="the watchdog expired") as raised:
        run(bench, 8.0, 0.1)  # writes alone, every period
    assert raised.value.fault == "watchdog"
    assert bench.clock.now() == pytest.approx(0.05)  # the write at the expiry failed
    assert bench.command_history[-1] == (pytest.approx(0.05), bench.safe_voltage) and bench.watchdog_expired
    with pytest.raises(DaqWatchdogError):
        bench.kick_watchdog()
    bench.clock.advance(0.5)
    assert bench.valve_voltage == pytest.approx(bench.safe_voltage, abs=DAC_STEP)  # nothing moved it
    bench.safe_state()  # quiet: the device holds the safe voltage
    bench.clear_expiration()
    assert not bench.watchdog_expired and bench.command_history[-1][1] == bench.safe_voltage
    bench.write_valve(8.0)
    bench.clock.advance(0.01)
    assert bench.valve_voltage == pytest.approx(8.0, abs=DAC_STEP)


def test_the_watchdog_does_not_run_from_the_safe_state():
    """A pause between episodes (the valve safe) never expires it: the first write starts the timer."""
    bench = EmulatedBench(watchdog_timeout=0.05)
    bench.clock.advance(2.0)  # constructed: the card's power-up state, safe
    command(bench, 8.0, 0.1)
    bench.safe_state()
    bench.clock.advance(2.0)  # a pause between episodes
    command(bench, 8.0, 0.1)
    assert not bench.watchdog_expired and {v for _, v in bench.command_history} == {8.0, bench.safe_voltage}
    bench.trip()  # an expiry now, from software
    assert bench.watchdog_expired and bench.command_history[-1] == (pytest.approx(4.2), bench.safe_voltage)
    with pytest.raises(DaqWatchdogError):
        bench.command(8.0)


def test_unknown_faults_and_options_list_the_allowed_ones():
    bench = EmulatedBench()
    with pytest.raises(ValueError, match="the faults are"):
        bench.inject("smoke")
    with pytest.raises(ValueError, match=r"its options are \['pinned'\]"):
        bench.inject("wire_break", side="low")
    with pytest.raises(ValueError, match="'low' or 'high'"):
        bench.inject("wire_break", pinned="middle")
    with pytest.raises(ValueError, match="the faults are"):
        bench.clear("smoke")
    assert bench.active_faults == {}


@pytest.mark.parametrize("pinned, expected", [("low", 0.0), ("high", 9.8)])
def test_wire_break_pins_the_wiper(pinned, expected):
    bench = EmulatedBench()
    lift(bench)
    bench.inject("wire_break", pinned=pinned)
    assert bench.active_faults == {"wire_break": {"pinned": pinned}}
    assert bench.read().position == pytest.approx(expected, abs=0.01)
    bench.clear("wire_break")
    assert 2.0 < bench.read().position < 9.0


def test_pressure_loop_open_reads_below_namur():
    bench = EmulatedBench()
    lift(bench)
    assert bench.read().pressure > 1.0
    bench.inject("pressure_loop_open")
    assert abs(bench.read().pressure) < 0.05  # 0 mA, far below 3.6 mA = 0.90 V


def test_over_pressure_climbs_whatever_is_commanded():
    bench = EmulatedBench()
    bench.inject("over_pressure")
    run(bench, bench.safe_voltage, 0.1)  # venting is commanded
    bench.clock.advance(4.0)
    assert bench.true_state()["p"] > 8.0e5  # past the 6 bar supply: the regulator failed high
    assert len(bench.command_history) == 100 and {v for _, v in bench.command_history} == {bench.safe_voltage}
    climbed = bench.true_state()["p"]
    bench.clear()
    run(bench, bench.safe_voltage, 1.0)
    assert bench.true_state()["p"] < climbed - 5.0e4  # the valve obeys again: venting


def test_daq_timeout_waits_then_raises():
    bench = EmulatedBench()
    bench.inject("daq_timeout", timeout=0.2)
    with pytest.raises(DaqTimeoutError, match="timed out after 0.2 s"):
        bench.read()
    assert bench.clock.now() == pytest.approx(0.2)
    bench.clear("daq_timeout")
    assert bench.read().t == pytest.approx(0.2)


def test_disconnect_goes_safe_on_the_device_and_every_call_raises():
    bench = EmulatedBench()
    run(bench, 8.0, 0.2)
    bench.inject("disconnect")
    assert bench.command_history[-1] == (pytest.approx(0.2), bench.safe_voltage)
    for call in (bench.read, bench.safe_state, bench.kick_watchdog, lambda: bench.write_valve(5.0)):
        with pytest.raises(DaqDisconnectedError, match="disconnected"):
            call()
    bench.clock.advance(1.0)
    assert bench.true_state()["v"] < 0.0  # the device vents on its own
    bench.close()  # quiet
    assert bench.command_history[-1][1] == bench.safe_voltage


def test_latency_spike_delays_each_read():
    bench = EmulatedBench()
    bench.inject("latency_spike", delay=0.03)
    first, second = bench.read(), bench.read()
    assert (first.t, second.t) == (pytest.approx(0.03), pytest.approx(0.06))


def test_neutral_shift_makes_the_old_neutral_fill():
    bench = EmulatedBench()
    lift(bench)
    x0 = bench.true_state()["x"]
    bench.inject("neutral_shift")
    run(bench, bench.truth.neutral_voltage, 0.3)
    assert bench.true_state()["x"] > x0 + 5e-3


def test_stuck_mass_freezes_position_and_velocity_while_the_pressure_moves():
    bench = EmulatedBench()
    lift(bench)
    frozen = bench.true_state()
    bench.inject("stuck_mass")
    run(bench, bench.safe_voltage, 0.1)
    bench.clock.advance(1.9)
    stuck = bench.true_state()
    assert (stuck["x"], stuck["v"]) == (frozen["x"], 0.0)
    patm = bench.params.atmospheric_pressure
    assert stuck["p"] - patm < 0.2 * (frozen["p"] - patm)  # vented, yet not coming down
    bench.clear("stuck_mass")
    run(bench, bench.safe_voltage, 0.3)
    assert bench.true_state()["x"] < frozen["x"] - 5e-3


def test_every_fault_is_covered():
    covered = {"wire_break", "pressure_loop_open", "over_pressure", "daq_timeout", "disconnect", "latency_spike",
               "neutral_shift", "stuck_mass"}
    assert set(FAULTS) == covered


def test_the_real_clock_runs_the_plant_in_real_time():
    bench = EmulatedBench(clock="real")
    assert isinstance(bench.clock, MonotonicClock)
    bench.clock.sleep_until(bench.clock.now() + 0.05)
    before = bench.clock.now()
    plant_time = bench.true_state()["t"]
    after = bench.clock.now()
    assert before - bench.physics_dt <= plant_time <= after  # the plant is brought to the clock's now


# ------------------------------------------------------------------ the bench over a loopback socket
@pytest.fixture
def served():
    """An emulator server (real clock) in this process and a RemoteBackend connected to it."""
    server = EmulatorServer(EmulatedBench(clock="real", watchdog_timeout=5.0)).start()
    backend = RemoteBackend(port=server.port, timeout=2.0)
    yield server, backend
    backend.close()
    server.stop()


def wait_for(condition, seconds: float = 10.0) -> bool:
    """Poll ``condition`` until it holds or ``seconds`` pass (a bounded wait, not a timing check)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.02)
    return condition()


def test_the_remote_backend_is_the_served_bench(served):
    server, backend = served
    assert backend.safe_voltage == server.bench.safe_voltage
    assert (backend.truth, backend.params) == (server.bench.truth, server.bench.params)
    backend.write_valve(8.0)
    sample = backend.read()
    assert backend.clock.now() - 1.0 < sample.t <= backend.clock.now()  # the same monotonic clock
    assert sample.excitation == pytest.approx(server.bench.truth.excitation, abs=0.01)
    assert backend.command_history == server.bench.command_history[:1] == [(pytest.approx(sample.t, abs=0.5), 8.0)]
    backend.safe_voltage = 3.0  # the server's own safe commands follow
    assert server.bench.safe_voltage == 3.0
    with pytest.raises(ValueError, match=r"outside the output range \[0.0, 10.0\] V"):
        backend.write_valve(12.0)
    with pytest.raises(ValueError, match="the faults are"):
        backend.inject("smoke")
    backend.close()
    assert server.bench.command_history[-1][1] == 3.0  # close went safe
    with pytest.raises(DaqDisconnectedError, match="closed"):
        backend.read()


@pytest.mark.parametrize("fault", FAULTS)
def test_each_fault_over_the_socket(served, fault):
    server, backend = served
    patm = server.bench.params.atmospheric_pressure
    backend.inject(fault)
    assert list(backend.active_faults) == [fault]
    if fault == "wire_break":
        assert abs(backend.read().position) < 0.01
    elif fault == "pressure_loop_open":
        assert abs(backend.read().pressure) < 0.05
    elif fault == "over_pressure":
        backend.write_valve(backend.safe_voltage)
        assert wait_for(lambda: backend.true_state()["p"] > patm + 2e4)
    elif fault == "daq_timeout":
        with pytest.raises(DaqTimeoutError, match="timed out"):
            backend.read()
    elif fault == "disconnect":
        for call in (backend.read, lambda: backend.write_valve(5.0)):
            with pytest.raises(DaqDisconnectedError, match="disconnected"):
                call()
        assert backend.command_history[-1][1] == backend.safe_voltage
    elif fault == "latency_spike":
        before = backend.clock.now()
        assert backend.read().t >= before + 0.02
    elif fault == "neutral_shift":
        backend.write_valve(server.bench.truth.neutral_voltage)
        assert wait_for(lambda: backend.true_state()["p"] > patm + 2e3)
    elif fault == "stuck_mass":
        backend.write_valve(10.0)
        assert wait_for(lambda: backend.true_state()["p"] > patm + 2e4)
        assert backend.true_state()["x"] == 0.0
    backend.clear()
    assert backend.active_faults == {}


def test_a_command_writes_and_kicks_in_one_exchange(served):
    server, backend = served
    ops, kicks = [], []
    dispatch, kick = server.dispatch, server.bench.kick_watchdog
    server.dispatch = lambda op, request: (ops.append(op), dispatch(op, request))[1]
    server.bench.kick_watchdog = lambda: (kicks.append(1), kick())[1]
    backend.command(8.0)  # no reply: the read after it is the first exchange
    backend.read()
    assert ops == ["command", "read"] and kicks == [1]  # one message, the valve written and the watchdog kicked
    assert server.bench.command_history[-1][1] == 8.0
    with pytest.raises(ValueError, match=r"outside the output range \[0.0, 10.0\] V"):
        backend.command(-1.0)
    backend.read()
    assert ops == ["command", "read", "read"]  # refused before it was sent


def test_a_commands_error_is_raised_by_the_next_request(served):
    """A command has no reply; an error it raised on the server answers the next request instead,
    once, and the connection goes on."""
    server, backend = served
    write = server.bench.write_valve
    server.bench.write_valve = lambda volts: (_ for _ in ()).throw(DaqTimeoutError("the card did not answer"))
    backend.command(6.0)  # returns at once
    with pytest.raises(DaqTimeoutError, match="the card did not answer"):
        backend.read()
    server.bench.write_valve = write
    backend.read()  # delivered once: the next request gets its own reply
    backend.command(7.0)
    assert backend.command_history[-1][1] == 7.0


def test_busy_polling_is_for_another_process_only(served):
    _, backend = served  # the server runs in this process: polling would hold the lock the server needs
    assert backend.busy_poll == 0.0
    with pytest.raises(ValueError, match=r"busy_poll = -0.1 s is outside the allowed range \[0, 1\] s"):
        RemoteBackend(port=served[0].port, busy_poll=-0.1)
    with pytest.raises(ValueError, match=r"busy_poll = 2 s is outside the allowed range \[0, 1\] s"):
        EmulatorServer(EmulatedBench(clock="real"), busy_poll=2)


def test_only_loopback_addresses_are_served_or_reached():
    bench = EmulatedBench(clock="real")
    for host in ("0.0.0.0", "192.168.1.10", "example.org", "::"):
        with pytest.raises(ValueError, match="not a loopback address"):
            EmulatorServer(bench, host=host)
        with pytest.raises(ValueError, match="not a loopback address"):
            RemoteBackend(host=host, port=5555)
    with pytest.raises(ValueError, match="real clock"):
        EmulatorServer(EmulatedBench())


def test_nothing_listening_is_a_clear_not_found_error():
    with socket.socket() as probe:  # a port that was free a moment ago
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with pytest.raises(DaqNotFoundError, match=f"no emulator listens at 127.0.0.1:{port}.*pam-gym emulator"):
        RemoteBackend(port=port)


CLIENT = """
import sys, time
from pam_gym.hardware import RemoteBackend
backend = RemoteBackend(port=int(sys.argv[1]))
while True:
    backend.command(8.0)
    backend.read()
    time.sleep(0.002)
"""


def emulator_process(*options: str, **env: str) -> tuple[subprocess.Popen, int]:
    """A ``pam-gym emulator --port 0 *options`` subprocess (``env`` added to this one's) and its port."""
    emulator = subprocess.Popen([sys.executable, "-m", "pam_gym_cli", "emulator", "--port", "0", *options],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1", **env})
    line = emulator.stdout.readline()
    match = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
    if match is None:
        emulator.kill()
        emulator.wait()
    assert match, f"no port in {line!r}"
    return emulator, int(match.group(1))


@contextlib.contextmanager
def running_emulator(*options: str, **env: str):
    """:func:`emulator_process` for a ``with`` block: (process, port); SIGTERM at the end, which
    must stop it with exit status 0."""
    emulator, port = emulator_process(*options, **env)
    try:
        yield emulator, port
    finally:
        emulator.terminate()
        _, stderr = emulator.communicate(timeout=60)
    assert emulator.returncode == 0, stderr


def test_the_emulator_process_goes_safe_when_its_client_is_killed():
    emulator, port = emulator_process("--seed", "3")
    client = None
    try:
        client = subprocess.Popen([sys.executable, "-c", CLIENT, str(port)],
                                  env={**os.environ, "PYTHONUNBUFFERED": "1"})
        monitor = RemoteBackend(port=port)
        assert monitor.busy_poll == CLIENT_BUSY_POLL  # another process: the reply is polled for
        assert wait_for(lambda: len(monitor.command_history) > 20, seconds=60.0)
        assert monitor.command_history[-1][1] == 8.0
        client.send_signal(signal.SIGKILL)
        client.wait(timeout=30)
        assert wait_for(lambda: monitor.command_history[-1][1] == monitor.safe_voltage)
        history = monitor.command_history
        assert {v for _, v in history[:-1]} == {8.0} and history[-1][1] == monitor.safe_voltage
        monitor.close()  # a monitor that never wrote sends no command of its own ...
        emulator.send_signal(signal.SIGTERM)  # ... and SIGTERM stops the server, safe
        _, stderr = emulator.communicate(timeout=30)
        assert emulator.returncode == 0
        assert "the valve is at the safe voltage" in stderr
    finally:
        for process in (client, emulator):
            if process is not None and process.poll() is None:
                process.kill()
                process.wait()


def test_the_emulator_process_runs_its_watchdog_by_default():
    """A client that stays connected but stops commanding has its valve vented by the device watchdog."""
    with running_emulator() as (_, port):
        client = RemoteBackend(port=port)
        client.command(8.0)
        stopped = time.monotonic()
        assert wait_for(lambda: client.command_history[-1][1] == client.safe_voltage, seconds=5.0)
        assert time.monotonic() - stopped < EMULATOR_WATCHDOG + 1.0
        with pytest.raises(DaqWatchdogError, match="the watchdog expired"):  # locked
            client.command(8.0)
            client.read()  # (a command's error answers the next request)
        assert client.watchdog_expired
        client.safe_state()  # a reset: safe, then cleared
        client.clear_expiration()
        assert not client.watchdog_expired
        client.write_valve(8.0)
        assert client.command_history[-1][1] == 8.0
        client.close()
    with running_emulator("--no-watchdog") as (emulator, port):
        client = RemoteBackend(port=port)
        client.command(8.0)
        time.sleep(EMULATOR_WATCHDOG + 0.3)
        assert client.command_history[-1][1] == 8.0
        client.close()


def test_a_fresh_emulator_answers_its_first_client_at_once(tmp_path):
    """With numba's cache empty (a fresh clone), compiling the plant takes seconds: the emulator
    does it before it says it listens, so a client's first request meets the 1 s timeout."""
    with running_emulator(NUMBA_CACHE_DIR=str(tmp_path / "cold-cache")) as (_, port):
        client = RemoteBackend(port=port, timeout=1.0)
        assert client.read().pressure > 0.0
        client.close()


def test_the_emulator_process_serves_at_the_realtime_priority_without_polling(realtime_allowed):
    with running_emulator("--realtime-priority", "12") as (emulator, port):
        client = RemoteBackend(port=port)
        client.read()  # a connection's thread exists now
        threads = [int(tid) for tid in os.listdir(f"/proc/{emulator.pid}/task")]
        assert len(threads) >= 3  # the accept loop, the bench's tick, the connection
        assert {(os.sched_getscheduler(t), os.sched_getparam(t).sched_priority) for t in threads} \
            == {(os.SCHED_FIFO, 12)}
        client.close()


def test_the_emulator_refuses_to_poll_at_a_realtime_priority(capsys):
    assert cli_main(["emulator", "--realtime-priority", "10", "--busy-poll", "0.01"]) == 2
    assert "busy_poll = 0.01 s with realtime_priority = 10" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exited:
        cli_main(["emulator", "--realtime-priority", "100"])
    assert exited.value.code == 2
    assert "100 is outside the allowed range [1, 99] of the real-time priority" in capsys.readouterr().err


# ------------------------------------------------------------------ the NI backend, without its driver
def test_the_nidaq_configuration_file_round_trips(tmp_path):
    config = NidaqConfig(safe_voltage=2.35, device="cDAQ1Mod1", position=InputChannel("ai3", 0.0, 10.0, "DIFF"),
                         valve="ao1", watchdog_timeout=None, watchdog_device="cDAQ1", allow_no_device_watchdog=True)
    path = config.save(tmp_path / "daq.json")
    assert NidaqConfig.load(path) == config
    data = json.loads(path.read_text())
    assert data["format"] == "pam-gym nidaq configuration" and data["version"] == 2
    assert data["channels"]["position"] == {"physical": "ai3", "range_V": [0.0, 10.0], "terminal": "DIFF"}
    assert NidaqConfig.load(NidaqConfig(safe_voltage=5.0).save(tmp_path / "default.json")) == NidaqConfig(5.0)


@pytest.mark.parametrize("change, message", [
    ({"safe_voltage": 10.5}, r"safe_voltage = 10.5 V is outside the valve range \[0, 10\] V"),
    ({"valve_range": (-1.0, 10.0)}, "0 <= low < high <= 10 V"),
    ({"position": InputChannel("ai0", terminal="SINGLE")}, "position terminal = 'SINGLE' must be one of"),
    ({"pressure": InputChannel("ai2", 5.0, 1.0)}, r"pressure range \[5.0, 1.0\] V"),
    ({"excitation": InputChannel("ai0")}, "must be three channels"),
    ({"device": "Dev1/ai0"}, "device name"),
    ({"watchdog_timeout": 0.0}, r"watchdog_timeout = 0.0 s is outside the allowed range \(0, 60\] s"),
    ({"shunt_resistance": 0.0}, "shunt_resistance = 0.0 ohm"),
])
def test_a_bad_nidaq_configuration_names_the_entry(change, message):
    with pytest.raises(ValueError, match=message):
        NidaqConfig(safe_voltage=2.35).replace(**change)


def test_a_bad_nidaq_configuration_file_names_the_file(tmp_path):
    good = NidaqConfig(safe_voltage=2.35).to_dict()
    cases = [({**good, "version": 3}, "version 3; this pam-gym reads version 2"),
             ({**good, "format": "other"}, "is not a pam-gym nidaq configuration"),
             ({**good, "extra": 1}, r"unknown keys \['extra'\]"),
             ({**good, "channels": {**good["channels"], "valve": {"physical": "ao0"}}}, "channel 'valve' must have"),
             ({**good, "safe_voltage_V": -1.0}, "safe_voltage = -1.0 V")]
    for data, message in cases:
        path = tmp_path / "bad.json"
        path.write_text(json.dumps(data))
        with pytest.raises(ValueError, match=message) as error:
            NidaqConfig.load(path)
        assert str(path) in str(error.value)


def test_without_the_nidaqmx_package_the_backend_says_how_to_install_it(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # an import of nidaqmx now fails, as where it is missing
    path = NidaqConfig(safe_voltage=2.35).save(tmp_path / "daq.json")
    for make in (lambda: NidaqBackend(NidaqConfig(safe_voltage=2.35)), lambda: NidaqBackend.from_config(path)):
        with pytest.raises(DaqNotFoundError, match=r"pip install pam-gym\[hardware\] and install NI-DAQmx"):
            make()


def test_with_nidaqmx_but_without_the_driver_the_backend_names_the_device():
    nidaqmx = pytest.importorskip("nidaqmx", reason="the nidaqmx package is not installed (pam-gym[hardware])")
    try:
        _ = nidaqmx.system.System.local().driver_version
    except nidaqmx.errors.DaqNotFoundError:
        pass
    else:
        pytest.skip("the NI-DAQmx driver is installed: the missing-driver path cannot be exercised here")
    with pytest.raises(DaqNotFoundError, match="NI-DAQ Dev7, opening the tasks: the NI-DAQmx driver is not installed"):
        NidaqBackend(NidaqConfig(safe_voltage=2.35, device="Dev7"))


def test_the_emulator_command_refuses_a_bad_port_or_a_taken_one(capsys):
    assert cli_main(["emulator", "--port", "70000"]) == 2
    assert "port = 70000 is outside the allowed range [0, 65535]" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exited:
        cli_main(["emulator", "--busy-poll", "1.5"])
    assert exited.value.code == 2
    assert "1.5 s is outside the allowed range [0, 1] of the busy poll" in capsys.readouterr().err
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert cli_main(["emulator", "--port", str(port)]) == 2
    assert "in use" in capsys.readouterr().err


# ------------------------------------------------------------------ the clock
def test_the_real_clock_is_perf_counter(monkeypatch):
    clock = MonotonicClock()
    monkeypatch.setattr(time, "perf_counter", lambda: 1234.5)
    monkeypatch.setattr(time, "monotonic", lambda: 0.0)  # 15.6 ms steps on Windows before CPython 3.13
    assert clock.now() == 1234.5


def test_a_period_below_the_clocks_resolution_is_refused(monkeypatch):
    coarse = type("Info", (), {"resolution": 0.0156, "monotonic": True, "adjustable": False, "implementation": ""})
    monkeypatch.setattr(time, "get_clock_info", lambda name: coarse)
    with pytest.raises(ValueError, match=r"dt = 0.005 s is below the clock's resolution 0.0156 s"):
        Pacer(MonotonicClock(), 0.005)
    assert Pacer(MonotonicClock(), 0.02).dt == 0.02
    assert Pacer(VirtualClock(), 1e-6).dt == 1e-6  # simulated time is exact
