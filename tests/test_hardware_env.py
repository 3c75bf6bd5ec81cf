"""``PAMPositionHardware-v0`` on the emulated bench: policies run unchanged, and every fault is handled.

Independent truth: the simulated ``PAMPosition-v0`` on the same preset (its metrics
are a peer the bench must match within what noise and quantisation explain); the
emulated bench's own ``command_history`` (what the device last received) and
``true_state``; recordings read back from disk.
"""

from __future__ import annotations

import functools
import gc
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import pam_gym  # noqa: F401  (registers the environments)
from controllers import PID, SMC
from controllers.pid_dnn import PIDDNN
from pam_gym import PAMParams, Sensing
from pam_gym.envs.interface import INFO_KEYS, pam_interface
from pam_gym.evaluation import evaluate
from pam_gym.hardware import EmulatedBench
from pam_gym.hardware.calibration import Calibration, calibrate
from pam_gym.hardware.backend import VirtualClock
from pam_gym.hardware.realtime import LatencyWarning, Pacer, RealtimeThreads, freeze_heap, thaw_heap
from pam_gym.hardware.safety import BenchFault, Watchdog
from pam_gym.recording import Recording

DT = 5e-3
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def calibration():
    """One calibration of the default emulated bench, shared (the env would measure the same)."""
    return calibrate(EmulatedBench(PAMParams.bench(), control_period=DT, seed=0))


def make_env(calibration, **kwargs):
    return gym.make("PAMPositionHardware-v0", backend="emulated", calibration=calibration, **kwargs)


def pid():
    return PID(kp=2.0, ki=6.0, kd=0.1)


def run(env, policy, steps, inject=None, at=0, **options):
    """Run ``policy`` for up to ``steps`` steps, injecting ``inject`` before step ``at``;
    returns (steps done, last info, terminated)."""
    policy.attach(env)
    policy.reset()
    obs, info = env.reset(seed=0)
    bench = env.unwrapped.backend
    for k in range(steps):
        if inject is not None and k == at:
            bench.inject(inject, **options)
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return k + 1, info, terminated
    return steps, info, False


# ---------------------------------------------------------------------------------------- tracking


@pytest.mark.parametrize("name", ["pid", "smc", "pid_dnn"])
def test_policies_track_as_in_simulation(calibration, name):
    """Each policy runs through evaluate unchanged and tracks as on the simulated bench.

    The peer is PAMPosition-v0 with PAMParams.bench() and Sensing.bench() at its dt and the same
    ``compensate_deadband`` (the paper's Section 6, on and off): the same plant, latency and
    noise, the controller's code unchanged. Measured over three noise seeds (10 s of the
    sine): the bench's RMS error and IAE within 2 % of the peer's for the PID, 8-12 % above
    for the SMC, -3 to +14 % for the PID-DNN, whose peer alone spreads by 8 % over the seeds
    (other noise draws, the 16-bit quantisation and the ratiometric excitation): 20 % allowed.
    The PID-DNN is the shipped variant tuned on that valve."""
    seconds = 10.0
    for compensate, variant in ((True, "compensated"), (False, "default")):
        make = {"pid": pid, "smc": lambda: SMC(PAMParams()),
                "pid_dnn": functools.partial(PIDDNN.pretrained, variant)}[name]
        env = make_env(calibration, episode_seconds=seconds, compensate_deadband=compensate)
        bench = evaluate(make(), env, seed=0)
        env.close()
        sim = gym.make("PAMPosition-v0", params=PAMParams.bench(), sensing=Sensing.bench(), dt=DT,
                       episode_seconds=seconds, compensate_deadband=compensate)
        peer = evaluate(make(), sim, seed=0)
        for metric in ("rms_error_mm", "iae"):
            assert bench.metrics[metric] == pytest.approx(peer.metrics[metric], rel=0.2), (compensate, metric)
        assert bench.metrics["max_error_mm"] < 2.0 * peer.metrics["max_error_mm"] + 0.2
        assert not bench.recording.has_true_state


def test_the_loop_s_delay_counts_periods_of_dt_and_the_noise_is_the_emulated_sensors(calibration):
    """The control period is given once: two periods of delay at 5 ms are a 10 ms latency on the
    emulated bench and two ticks in the valve check; a given emulated bench brings its own sensing."""
    env = make_env(calibration, sensing=Sensing(2, 2e-5, 0.0)).unwrapped
    assert env.backend._latency == pytest.approx(2 * DT) and env.monitor.valve.delay_ticks == 2
    assert env.backend.sensing.position_noise == 2e-5 and env.describe()["sensing"] == Sensing(2, 2e-5, 0.0).to_dict()
    assert make_env(calibration).unwrapped.sensing == Sensing.bench()  # the default: the paper's bench
    env.close()
    bench = EmulatedBench(PAMParams.bench(), sensing=Sensing(3), control_period=DT)
    own = gym.make("PAMPositionHardware-v0", backend=bench, calibration=calibration).unwrapped
    assert own.sensing == Sensing(3) and own.monitor.valve.delay_ticks == 3
    own.close()
    with pytest.raises(ValueError, match=r"is not the given EmulatedBench's own Sensing\(command_delay_periods=3"):
        gym.make("PAMPositionHardware-v0", backend=EmulatedBench(sensing=Sensing(3), control_period=DT),
                 calibration=calibration, sensing=Sensing.bench())


def test_interface_spaces_and_info(calibration):
    env = make_env(calibration, episode_seconds=0.5)
    sim = gym.make("PAMPosition-v0", params=PAMParams.bench(), sensing=Sensing.bench(), dt=DT)
    iface = pam_interface(env)
    assert iface.has_true_state is False and iface.dt == DT and iface.episode_steps == 100
    assert env.action_space == sim.action_space and env.observation_space == sim.observation_space
    assert iface.observation_names == sim.unwrapped.observation_names
    obs, info = env.reset(seed=0)
    assert set(sim.reset(seed=0)[1]) <= set(info) and set(INFO_KEYS) <= set(info)
    assert info["disturbance"] == 0.0  # a bench applies no external force (and measures none)
    assert env.observation_space.contains(obs)
    bench = env.unwrapped.backend
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(np.array([2.0], dtype=np.float32))
        assert env.observation_space.contains(obs) and not terminated
    true = bench.true_state()
    # the measured position is the true one within the potentiometer's noise and a calibration error
    assert info["x"] == pytest.approx(true["x"], abs=5e-5)
    assert info["p"] == pytest.approx(true["p"], abs=3e3)
    assert info["period"] == pytest.approx(DT, abs=1e-9) and info["lateness"] == pytest.approx(0.0, abs=1e-9)
    assert info["fault"] is None and info["overruns"] == 0
    assert info["t"] == pytest.approx(20 * DT)
    # the default leaves the dead band in the loop, as PAMPosition-v0 does
    assert info["valve_volts"] == pytest.approx(env.unwrapped.calibration.opening_to_volts(2.0, compensate=False))
    assert bench.command_history[-1][1] == pytest.approx(info["valve_volts"], abs=1e-9)
    assert isinstance(env.unwrapped.describe()["calibration"], dict)
    env.close()


def test_same_seed_same_bits(calibration):
    runs = [evaluate(pid(), make_env(calibration, episode_seconds=1.0), seed=0).recording for _ in range(2)]
    assert runs[0] == runs[1]


def test_a_reset_seed_restarts_the_sensor_noise(calibration):
    """The emulated bench's sensor noise restarts with reset(seed=...): with the valve closed (the
    settled plant unchanged) an episode repeats bit for bit for its seed, as from a fresh env;
    another seed gives other noise, and a reset without a seed goes on drawing."""
    def episode(env, seed):
        observations = [env.reset(seed=seed)[0]]
        rewards = []
        for _ in range(40):
            obs, reward, _, _, _ = env.step(np.zeros(1, dtype=np.float32))
            observations.append(obs)
            rewards.append(reward)
        return np.array(observations), np.array(rewards)

    fresh = episode(make_env(calibration, episode_seconds=0.5).unwrapped, 3)
    env = make_env(calibration, episode_seconds=0.5).unwrapped
    episode(env, 11)
    for again in (episode(env, 3), episode(env, 3)):
        assert np.array_equal(fresh[0], again[0])
        # (the episode's time is a difference of the clock's absolute times, rounded anew each episode)
        assert again[1] == pytest.approx(fresh[1], rel=1e-9, abs=1e-15)
    assert not np.array_equal(episode(env, 4)[0], fresh[0])
    assert not np.array_equal(episode(env, None)[0], fresh[0])


def test_gymnasium_and_sb3_checkers_pass(calibration):
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    for check in (gym_check_env, lambda env: sb3_check_env(env, warn=True)):
        env = make_env(calibration, episode_seconds=0.5).unwrapped
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check(env)
        assert all("symmetric and normalized" in str(w.message) for w in caught), [str(w.message) for w in caught]
        env.close()


def test_reset_options_and_bad_input(calibration):
    # unwrapped: Gymnasium's passive checker fails on a step after a first step that raised
    env = make_env(calibration, episode_seconds=0.5).unwrapped
    with pytest.raises(ValueError, match="cannot be set on a bench"):
        env.reset(options={"state": (0.01, 0.0, 2e5)})
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.array([0.0]))
    env.reset(options={"reference": "step"})
    assert "Step" in repr(env.current_references()[0])
    with pytest.raises(ValueError, match="not finite"):
        env.step(np.array([np.nan]))
    # a bad action inside step is an exception: the valve goes safe and the fault is latched
    assert env.backend.command_history[-1][1] == env.backend.safe_voltage
    with pytest.raises(BenchFault, match="exception"):
        env.step(np.array([0.0]))
    with pytest.raises(ValueError, match="backend"):
        gym.make("PAMPositionHardware-v0", backend="serial", calibration=calibration)
    with pytest.raises(ValueError, match="calibration"):
        gym.make("PAMPositionHardware-v0", backend="remote", port=1)
    env.close()


# ---------------------------------------------------------------------------------------- faults


def assert_fault_handled(env, name, info, terminated, steps):
    bench = env.unwrapped.backend
    assert terminated and info["fault"] == name, (info["fault"], env.unwrapped.fault)
    assert bench.command_history[-1][1] == pytest.approx(bench.safe_voltage, abs=1e-12)
    with pytest.raises(BenchFault) as raised:
        env.step(np.array([1.0], dtype=np.float32))
    assert raised.value.fault == name
    recording = Recording.load(env.unwrapped.last_recording_path)
    assert recording.metadata["fault"] == name and recording.metadata["ended"] == "fault"
    assert recording.num_samples in (steps, steps + 1)  # the faulted step's sample, when it was read
    assert recording.metadata["environment"]["calibration"]["fields"]["neutral_voltage"]["value"] \
        == env.unwrapped.calibration.neutral_voltage


#: injected fault -> (options, inject at step, steps allowed for the response)
FAULT_CASES = {
    "wire_break": ({}, 200, 1),
    "pressure_loop_open": ({}, 200, 1),
    "over_pressure": ({}, 200, 200),
    "daq_timeout": ({}, 200, 1),
    "disconnect": ({}, 200, 1),
    "latency_spike": ({}, 200, 12),
    "neutral_shift": ({}, 500, 400),
    "stuck_mass": ({}, 500, 400),
}


@pytest.mark.parametrize("name", list(FAULT_CASES))
def test_each_injected_fault_ends_the_episode_safely(calibration, tmp_path, name):
    options, at, allowed = FAULT_CASES[name]
    env = make_env(calibration, episode_seconds=10.0, recording_dir=tmp_path)
    steps, info, terminated = run(env, pid(), 2000, inject=name, at=at, **options)
    assert at < steps <= at + allowed, steps
    assert_fault_handled(env, name, info, terminated, steps)
    env.close()


def test_wire_break_pinned_high(calibration, tmp_path):
    env = make_env(calibration, episode_seconds=5.0, recording_dir=tmp_path)
    steps, info, terminated = run(env, pid(), 1000, inject="wire_break", at=100, pinned="high")
    assert_fault_handled(env, "wire_break", info, terminated, steps)


def test_no_false_alarm_on_healthy_runs(calibration):
    """The plausibility checks stay quiet on references other than the sine too."""
    for reference in ("trapezoid", "step", "random"):
        env = make_env(calibration, episode_seconds=10.0, reference=reference)
        steps, info, terminated = run(env, PIDDNN.pretrained(), 2000)
        assert steps == 2000 and not terminated, (reference, info["fault"], env.unwrapped.fault)
        assert abs(env.unwrapped.monitor.valve.error_mm2) < 0.35
        env.close()


def test_valve_plausibility_starts_clean_after_its_warm_up(calibration):
    """Construction runs observe() to load its compiled code outside any control tick; what that
    left must be gone: the estimates on a sequence match those after an explicit reset()."""
    from pam_gym.hardware.safety import ValvePlausibility

    params = PAMParams.bench()
    valve = ValvePlausibility(params, calibration, DT, threshold_mm2=0.5, time_constant=0.5, command_delay_periods=1)
    t = np.arange(400) * DT
    x = 0.03 + 0.01 * np.sin(2 * np.pi * t)
    openings = 1.5 * np.cos(2 * np.pi * t)
    pressures = params.holding_gauge_pressure(x) + 2e3 * np.sin(6 * np.pi * t)

    def estimates():
        out = []
        for k in range(len(t)):
            valve.written(calibration.opening_to_volts(float(openings[k])))
            valve.observe(float(x[k]), 0.01 * np.cos(2 * np.pi * t[k]), float(pressures[k]), held=k % 7 == 0)
            out.append(valve.error_mm2)
        return out

    first = estimates()
    assert np.ptp(first) > 0.01  # the sequence moves the estimate
    valve.reset()
    assert estimates() == first


def test_stalled_agent_trips_the_watchdog(calibration, tmp_path):
    env = make_env(calibration, episode_seconds=5.0, recording_dir=tmp_path)
    run(env, pid(), 50)
    bench = env.unwrapped.backend
    bench.clock.advance(0.1)  # the agent stalls for 20 periods
    # the device's own watchdog went safe at its expiry (4 periods after the last write) ...
    assert bench.valve_voltage == pytest.approx(bench.safe_voltage, abs=1e-3)
    obs, reward, terminated, truncated, info = env.step(np.array([1.0], dtype=np.float32))
    # ... and the env detects the gap on the next step, without writing the stale command
    assert_fault_handled(env, "watchdog", info, terminated, 51)


def test_emergency_stop(calibration, tmp_path):
    env = make_env(calibration, episode_seconds=5.0, recording_dir=tmp_path)
    run(env, pid(), 100)
    env.unwrapped.emergency_stop()
    obs, reward, terminated, truncated, info = env.step(np.array([1.0], dtype=np.float32))
    assert_fault_handled(env, "emergency_stop", info, terminated, 101)


def test_keyboard_interrupt_mid_episode(calibration, tmp_path):
    env = make_env(calibration, episode_seconds=5.0, recording_dir=tmp_path).unwrapped  # see above
    run(env, pid(), 100)
    bench = env.unwrapped.backend
    read = bench.read

    def interrupted_read():
        raise KeyboardInterrupt

    bench.read = interrupted_read
    with pytest.raises(KeyboardInterrupt):
        env.step(np.array([3.0], dtype=np.float32))
    bench.read = read
    assert bench.command_history[-1][1] == bench.safe_voltage
    assert env.unwrapped.fault == "interrupted"
    recording = Recording.load(env.unwrapped.last_recording_path)
    assert recording.metadata["fault"] == "interrupted" and recording.num_samples == 101
    with pytest.raises(BenchFault, match="interrupted"):
        env.step(np.array([0.0]))
    env.reset(seed=0)  # reset clears the fault
    env.step(np.array([0.0], dtype=np.float32))
    env.close()


def test_reset_that_never_settles(calibration, tmp_path):
    env = make_env(calibration, episode_seconds=5.0, recording_dir=tmp_path, settle_timeout=3.0)
    run(env, pid(), 600)  # the mass is up
    bench = env.unwrapped.backend
    bench.inject("stuck_mass")
    with pytest.raises(BenchFault) as raised:
        env.reset(seed=0)
    assert raised.value.fault == "stuck_mass"
    assert bench.command_history[-1][1] == bench.safe_voltage
    assert bench.true_state()["x"] > 0.005  # jammed up there
    with pytest.raises(BenchFault, match="stuck_mass"):
        env.step(np.array([0.0]))
    bench.clear("stuck_mass")
    with pytest.raises(BenchFault, match=r"reset\(options=\{'acknowledge': 'stuck_mass'\}\)"):
        env.reset(seed=0)  # a hardware fault: reset waits for its acknowledgement
    env.reset(seed=0, options={"acknowledge": "stuck_mass"})  # comes down once freed
    assert abs(bench.true_state()["x"]) < 1e-3
    env.close()


@pytest.mark.parametrize("mass", [3.0, 4.1])
def test_a_light_mass_on_the_upper_stop_is_waited_for_not_called_stuck(mass):
    """At 20 kPa a mass under about 5 kg still hangs on the upper stop, still: reset waits for the
    pressure to stop falling rather than calling it jammed."""
    bench = EmulatedBench(PAMParams.bench(mass=mass), control_period=DT, seed=0)
    env = gym.make("PAMPositionHardware-v0", backend=bench, calibration=calibrate(bench), episode_seconds=2.0)
    assert bench.true_state()["x"] > 0.09  # the calibration's full-stroke step leaves it on the upper stop
    env.reset(seed=0)
    assert abs(bench.true_state()["x"]) < 1e-3
    env.close()


def test_overruns_are_counted_in_the_ticks_and_warned_once_at_the_episode_end(calibration):
    """No warning inside a tick (it reads source files and writes stderr between sample and command):
    one for the episode once it is over, with the count and the first late tick."""
    env = make_env(calibration, episode_seconds=2.0, max_consecutive_late=1000)
    with warnings.catch_warnings(record=True) as during:
        warnings.simplefilter("always")
        steps, info, terminated = run(env, pid(), 399, inject="latency_spike", at=100, delay=2e-3)
    assert steps == 399 and not terminated and info["overruns"] == 299
    assert not [w for w in during if issubclass(w.category, LatencyWarning)]
    with pytest.warns(LatencyWarning) as warned:
        _, _, _, truncated, info = env.step(np.zeros(1, dtype=np.float32))
    assert truncated and info["overruns"] == 300 and info["lateness"] == pytest.approx(2e-3, abs=1e-9)
    latency = [w for w in warned if issubclass(w.category, LatencyWarning)]
    assert len(latency) == 1
    assert "300 overruns in the episode's 400 deadlines" in str(latency[0].message)
    assert "the first late tick at t = 0.505 s (2.00 ms late)" in str(latency[0].message)  # step 101
    with warnings.catch_warnings(record=True) as after:
        warnings.simplefilter("always")
        env.close()  # the episode already ended and warned
    assert not [w for w in after if issubclass(w.category, LatencyWarning)]


def test_pacer_counts_a_deadline_missed_only_when_the_work_overran_the_period():
    clock = VirtualClock()
    pacer = Pacer(clock, dt=0.005)
    pacer.start(clock.now(), clock.now())
    clock.advance(0.02)  # a slow first policy call: the grid starts at the first command
    deadline = pacer.wait()
    assert deadline == pytest.approx(0.025, abs=1e-12) and pacer.missed == 0
    tick = pacer.complete(deadline, clock.now())
    assert tick.slack == pytest.approx(0.005) and not tick.late and tick.period == pytest.approx(0.025)
    clock.advance(0.004)  # work inside the period: 1 ms of slack
    deadline = pacer.wait()
    assert pacer.complete(deadline, clock.now()).slack == pytest.approx(0.001) and pacer.missed == 0
    clock.advance(0.0065)  # work past the next deadline by 1.5 ms: missed (and late), not skipped
    deadline = pacer.wait()
    tick = pacer.complete(deadline, clock.now())
    assert tick.slack == pytest.approx(-0.0015) and tick.late and tick.skipped == 0 and pacer.missed == 1
    clock.advance(0.012)  # past two more deadlines: the one it waits for and one skipped
    deadline = pacer.wait()
    tick = pacer.complete(deadline, clock.now())
    assert tick.slack == pytest.approx(-0.0085) and tick.skipped == 1
    assert pacer.missed == 3 and pacer.overruns == 3
    with pytest.warns(LatencyWarning, match=r"3 overruns in the episode's 5 deadlines .* 3 missed deadlines"):
        pacer.warn_overruns()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pacer.warn_overruns()  # once an episode
        pacer.start(clock.now(), clock.now())
        pacer.warn_overruns()  # a new episode without overruns: nothing to say


def test_the_watchdog_thread_trips_only_when_the_kicks_stop():
    trips = []
    watchdog = Watchdog(0.05, lambda: trips.append(time.monotonic()))
    try:
        watchdog.arm()
        for _ in range(30):  # 0.3 s of kicks every 10 ms, six timeouts' worth
            time.sleep(0.01)
            watchdog.kick()
        assert trips == [] and not watchdog.tripped
        stalled = time.monotonic()
        deadline = stalled + 5.0
        while not trips and time.monotonic() < deadline:
            time.sleep(0.005)
        assert watchdog.tripped and len(trips) == 1 and trips[0] - stalled >= 0.05
        watchdog.arm()  # re-armed for the next episode, then disarmed: no trip however long it waits
        watchdog.disarm()
        time.sleep(0.15)
        assert len(trips) == 1
    finally:
        watchdog.stop()


def test_the_heap_is_frozen_only_for_the_episodes_on_the_real_clock():
    assert gc.get_freeze_count() == 0
    freeze_heap()
    frozen = gc.get_freeze_count()
    freeze_heap()  # a second environment's episode
    thaw_heap()
    assert frozen > 0 and gc.get_freeze_count() == frozen  # still held by the first
    thaw_heap()
    thaw_heap()  # an extra thaw is harmless
    assert gc.get_freeze_count() == 0


def scheduling(native_id: int) -> tuple[int, int]:
    """A thread's (policy, priority) as the kernel has them."""
    return os.sched_getscheduler(native_id), os.sched_getparam(native_id).sched_priority


needs_fifo = pytest.mark.skipif(not hasattr(os, "SCHED_FIFO"), reason="no SCHED_FIFO on this platform")


def test_realtime_threads_are_raised_and_each_put_back(realtime_allowed):
    here = threading.get_native_id()
    before = scheduling(here)
    assert before[0] != os.SCHED_FIFO
    release = threading.Event()
    other = threading.Thread(target=release.wait)
    other.start()
    try:
        realtime = RealtimeThreads(20)
        assert scheduling(here) == before  # the check at construction put it back
        realtime.raise_thread(here)
        realtime.raise_thread(other.native_id, 120)  # capped at Linux's highest
        assert scheduling(here) == (os.SCHED_FIFO, 20)
        assert scheduling(other.native_id) == (os.SCHED_FIFO, os.sched_get_priority_max(os.SCHED_FIFO))
        realtime.raise_thread(here, 30)  # raised again: put back to what it had before the first
        realtime.restore()
        assert scheduling(here) == before and scheduling(other.native_id) == before
    finally:
        release.set()
        other.join()


@needs_fifo
@pytest.mark.parametrize("priority", [0, 100, 1.5, True, "50"])
def test_a_realtime_priority_outside_linuxs_range_is_refused(priority):
    with pytest.raises(ValueError, match=rf"realtime_priority = {priority!r} is outside the allowed range \[1, 99\]"):
        RealtimeThreads(priority)


@needs_fifo
def test_a_process_without_the_right_to_realtime_is_told_what_to_change(calibration, monkeypatch):
    here = threading.get_native_id()
    before = scheduling(here)

    def refused(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refused)
    with pytest.raises(PermissionError, match="may not use SCHED_FIFO .*CAP_SYS_NICE.*rtprio 50"):
        make_env(calibration, clock="real", realtime_priority=50)
    assert scheduling(here) == before


def test_the_episode_runs_at_the_realtime_priority_on_the_real_clock(calibration, realtime_allowed):
    here = threading.get_native_id()
    before = scheduling(here)
    env = make_env(calibration, clock="real", episode_seconds=0.05, realtime_priority=10, **RELAXED)
    watchdog = env.unwrapped.loop.watchdog.native_id
    seen = []
    try:
        policy = pid().attach(env)
        policy.reset()
        obs, _ = env.reset(seed=0)
        truncated = False
        while not truncated:
            seen.append((scheduling(here), scheduling(watchdog)))
            obs, _, _, truncated, _ = env.step(policy.predict(obs)[0])
        assert set(seen) == {((os.SCHED_FIFO, 10), (os.SCHED_FIFO, 11))}  # the watchdog above the loop
        assert scheduling(here) == before and scheduling(watchdog) == before  # the episode's end
        assert env.unwrapped.describe()["timing"]["realtime_priority"] == 10
    finally:
        env.close()
    virtual = make_env(calibration, episode_seconds=0.05, realtime_priority=10)  # no real time to keep
    run(virtual, pid(), 5)
    assert scheduling(here) == before and virtual.unwrapped.describe()["timing"]["realtime_priority"] is None
    virtual.close()


def test_every_episode_is_recorded(calibration, tmp_path):
    env = make_env(calibration, episode_seconds=1.0, recording_dir=tmp_path)
    result = evaluate(pid(), env, seed=0)
    run(env, pid(), 50)
    env.close()  # the unfinished second episode is written on close
    files = sorted(tmp_path.glob("episode_*.npz"))
    assert [f.name for f in files] == ["episode_0001.npz", "episode_0002.npz"]
    first, second = Recording.load(files[0]), Recording.load(files[1])
    assert first.metadata["ended"] == "truncated" and second.metadata["ended"] == "closed"
    assert first.num_samples == 201 and second.num_samples == 51
    # the engineering units are the calibrated volts, and what the controller saw
    cal = env.unwrapped.calibration
    assert np.allclose([cal.pressure(v) for v in first.extras["pressure_v"]], first.pressure_measured)
    assert np.allclose(first.position_measured, result.recording.position_measured, atol=1e-7)
    assert np.allclose([cal.opening_to_volts(a, compensate=False) for a in first.action_applied[:-1]],
                       first.extras["valve_v"][:-1])
    assert first.extra_units["valve_v"] == "V" and first.extra_units["lateness"] == "s"


# ---------------------------------------------------------------------------------------- over the socket

#: A shared test machine misses 5 ms deadlines: relaxed timing limits where the clock is real
#: (these tests are about the path and the faults, the timing has its benchmark).
RELAXED = {"watchdog_periods": 100, "max_lateness": 1.0, "max_consecutive_late": 10**6}


@pytest.fixture
def server():
    from pam_gym.hardware.remote import EmulatorServer

    bench = EmulatedBench(PAMParams.bench(), control_period=DT, clock="real", seed=0, watchdog_timeout=0.5)
    with EmulatorServer(bench).start() as served:
        yield served


@pytest.mark.parametrize("name", ["wire_break", "disconnect", "over_pressure"])
def test_over_the_socket(calibration, server, tmp_path, name):
    """The PID through RemoteBackend to an emulator server; an injected fault gets its response."""
    env = gym.make("PAMPositionHardware-v0", backend="remote", port=server.port, calibration=calibration,
                   episode_seconds=10.0, recording_dir=tmp_path, **RELAXED)
    bench = env.unwrapped.backend
    steps, info, terminated = run(env, pid(), 200)
    assert steps == 200 and not terminated and abs(info["x"] - bench.true_state()["x"]) < 1e-3
    assert gc.get_freeze_count() > 0  # a real-clock episode: no full collection inside a tick
    steps, info, terminated = run(env, pid(), 600, inject=name, at=100)
    assert 100 < steps <= 300
    assert_fault_handled(env, name, info, terminated, steps)
    assert gc.get_freeze_count() == 0  # the episode ended: the collector has everything back
    env.close()


SIGTERM_SCRIPT = textwrap.dedent("""
    import sys
    import gymnasium as gym, numpy as np
    import pam_gym
    from pam_gym.hardware.calibration import Calibration
    out, port = sys.argv[1], int(sys.argv[2])
    env = gym.make("PAMPositionHardware-v0", backend="remote", port=port, episode_seconds=60.0,
                   calibration=Calibration.load(out + "/calibration.json"), recording_dir=out,
                   watchdog_periods=100, max_lateness=1.0, max_consecutive_late=10**6)
    obs, info = env.reset(seed=0)
    print("running", flush=True)
    while True:
        obs, *_ = env.step(np.array([1.0], dtype=np.float32))
""")


def test_sigterm_mid_episode_goes_safe_and_saves(calibration, tmp_path):
    """A process running an episode against a `pam-gym emulator` process is sent SIGTERM: it
    commands the safe voltage itself, then closes the backend (the server goes safe on close):
    two safe commands in a row end the history, where a process killed outright leaves one (the
    server's, as the link drops). It exits with 143 and leaves the episode's recording on disk."""
    from pam_gym.hardware.remote import RemoteBackend

    calibration.save(tmp_path / "calibration.json")
    script = tmp_path / "episode.py"
    script.write_text(SIGTERM_SCRIPT)
    environment = {**os.environ, "PYTHONPATH": str(ROOT)}
    emulator = subprocess.Popen([sys.executable, "-m", "pam_gym_cli", "emulator", "--port", "0"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=environment)
    try:
        port = int(emulator.stdout.readline().split("listening on 127.0.0.1:")[1].split()[0])
        episode = subprocess.Popen([sys.executable, str(script), str(tmp_path), str(port)], stdout=subprocess.PIPE,
                                   text=True, env=environment)
        assert episode.stdout.readline().strip() == "running"
        time.sleep(0.5)
        episode.send_signal(signal.SIGTERM)
        assert episode.wait(timeout=30) == 128 + signal.SIGTERM
        with RemoteBackend(port=port) as probe:
            history = probe.command_history
            safe = calibration.safe_voltage
        assert any(volts != safe for _, volts in history)  # the episode did command the valve
        assert [volts for _, volts in history[-2:]] == [safe] * 2
    finally:
        emulator.terminate()
        try:
            emulator.wait(timeout=60)  # with a cold numba cache it may still be compiling the plant
        except subprocess.TimeoutExpired:
            emulator.kill()  # no orphan left behind by a failing test
            raise
    recording = Recording.load(tmp_path / "episode_0001.npz")
    assert recording.metadata["fault"] == "interrupted" and recording.num_samples > 20


EXIT_SCRIPT = textwrap.dedent("""
    import atexit, json, sys
    import gymnasium as gym, numpy as np
    import pam_gym
    from pam_gym.hardware.calibration import Calibration
    out = sys.argv[1]
    benches = []
    # registered before the environment exists: atexit runs it after the environment's exit guard
    atexit.register(lambda: json.dump({"last": benches[0].command_history[-1][1],
                                       "safe": benches[0].safe_voltage}, open(out + "/last.json", "w")))
    env = gym.make("PAMPositionHardware-v0", backend="emulated", recording_dir=out,
                   calibration=Calibration.load(out + "/calibration.json"))
    benches.append(env.unwrapped.backend)
    env.reset(seed=0)
    for _ in range(100):
        env.step(np.array([2.0], dtype=np.float32))
    sys.exit(0)  # mid-episode, without close()
""")


def test_interpreter_exit_mid_episode_goes_safe_and_saves(calibration, tmp_path):
    import json

    calibration.save(tmp_path / "calibration.json")
    script = tmp_path / "exit.py"
    script.write_text(EXIT_SCRIPT)
    done = subprocess.run([sys.executable, str(script), str(tmp_path)], capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 0, done.stderr
    last = json.loads((tmp_path / "last.json").read_text())
    assert last["last"] == last["safe"]
    recording = Recording.load(tmp_path / "episode_0001.npz")
    assert recording.num_samples == 101 and recording.metadata["fault"] == "interrupted"


# ---------------------------------------------------------------------------------------- faults, resets, bad input


def last_command_is_safe(bench) -> bool:
    return bench.command_history[-1][1] == pytest.approx(bench.safe_voltage, abs=1e-12)


def test_a_hardware_fault_needs_its_acknowledgement(calibration):
    env = make_env(calibration, episode_seconds=5.0).unwrapped
    steps, info, terminated = run(env, pid(), 2000, inject="neutral_shift", at=500)
    assert terminated and info["fault"] == "neutral_shift"
    env.backend.clear("neutral_shift")
    with pytest.raises(BenchFault, match="acknowledge"):
        env.reset(seed=0)
    with pytest.raises(ValueError, match="does not name the latched fault"):
        env.reset(seed=0, options={"acknowledge": "wire_break"})
    with pytest.raises(ValueError, match="must be a fault name"):
        env.reset(seed=0, options={"acknowledge": "oops"})
    assert last_command_is_safe(env.backend)
    env.acknowledge("neutral_shift")
    env.reset(seed=0)
    assert env.fault is None
    env.emergency_stop()  # an operator's stop is acknowledged too
    with pytest.raises(BenchFault, match="acknowledge"):
        env.reset(seed=0)
    env.reset(seed=0, options={"acknowledge": "emergency_stop"})
    env.close()


def test_a_software_fault_clears_on_reset(calibration):
    env = make_env(calibration, episode_seconds=5.0).unwrapped
    run(env, pid(), 50)
    env.backend.clock.advance(0.1)
    assert env.step(np.zeros(1, dtype=np.float32))[4]["fault"] == "watchdog"
    env.reset(seed=0)  # a slow policy: no acknowledgement
    env.close()


def test_an_over_pressure_while_settling_is_named_at_once(calibration):
    env = make_env(calibration, episode_seconds=5.0, settle_timeout=30.0).unwrapped
    run(env, pid(), 300)
    env.backend.inject("over_pressure")
    start = env.clock.now()
    with pytest.raises(BenchFault) as raised:
        env.reset(seed=0)
    assert raised.value.fault == "over_pressure" and env.clock.now() - start < 10.0  # not stuck_mass at 30 s
    assert last_command_is_safe(env.backend)
    env.close()


@pytest.mark.parametrize("action", [0.0, 1.0, -2.0])
def test_a_failed_regulator_is_over_pressure_whatever_the_command(calibration, action):
    env = make_env(calibration, episode_seconds=10.0).unwrapped
    env.reset(seed=0)
    for k in range(1000):
        if k == 500:
            env.backend.inject("over_pressure")
        info = env.step(np.array([action if k >= 500 else 0.3], dtype=np.float32))[4]
        if info["fault"] is not None:
            break
    assert info["fault"] == "over_pressure" and last_command_is_safe(env.backend), env.monitor.message
    env.close()


def test_the_first_action_has_its_own_timeout(calibration):
    env = make_env(calibration, episode_seconds=1.0, first_action_timeout=0.5).unwrapped
    env.reset(seed=0)
    env.backend.clock.advance(0.45)  # a slow first policy call: tolerated
    assert env.step(np.zeros(1, dtype=np.float32))[4]["fault"] is None
    env.backend.clock.advance(0.021)  # later ones: watchdog_periods (4 dt)
    assert env.step(np.zeros(1, dtype=np.float32))[4]["fault"] == "watchdog"
    env.reset(seed=0)
    env.backend.clock.advance(0.51)
    assert env.step(np.zeros(1, dtype=np.float32))[4]["fault"] == "watchdog"
    env.close()


def test_a_1s_device_watchdog_survives_pauses_between_episodes(calibration):
    bench = EmulatedBench(PAMParams.bench(), control_period=DT, seed=0, watchdog_timeout=1.0)
    env = gym.make("PAMPositionHardware-v0", backend=bench, calibration=calibration, episode_seconds=1.0).unwrapped
    steps, info, terminated = run(env, pid(), 400)
    assert steps == 200 and not terminated and info["fault"] is None
    bench.clock.advance(1.5)
    for _ in range(2):
        env.reset(seed=0)
        assert env.step(np.array([1.0], dtype=np.float32))[4]["fault"] is None
    # a stall inside an episode expires the device watchdog: latched, then cleared by reset once safe
    bench.clock.advance(1.5)
    assert bench.watchdog_expired and last_command_is_safe(bench)
    assert env.step(np.zeros(1, dtype=np.float32))[4]["fault"] == "watchdog"
    env.reset(seed=0)
    assert not bench.watchdog_expired and env.step(np.array([1.0], dtype=np.float32))[4]["fault"] is None
    env.close()


@pytest.mark.parametrize("ending", ["truncation", "close", "calibration", "reset"])
def test_every_ending_leaves_the_safe_voltage_last(calibration, ending):
    if ending == "calibration":  # measured by the env itself on the emulated bench
        env = make_env(None, episode_seconds=0.5).unwrapped
        assert last_command_is_safe(env.backend)
        env.close()
        return
    env = make_env(calibration, episode_seconds=0.5).unwrapped
    bench = env.backend
    env.reset(seed=0)
    for _ in range(100 if ending == "truncation" else 50):
        _, _, _, truncated, _ = env.step(np.array([3.0], dtype=np.float32))
    assert truncated == (ending == "truncation")
    if ending == "close":
        env.close()
    elif ending == "reset":
        env.reset(seed=0)
    assert last_command_is_safe(bench)
    env.close()


def test_reset_forgets_the_last_applied_action(calibration):
    env = make_env(calibration, episode_seconds=0.5).unwrapped
    env.reset(seed=0)
    for _ in range(10):
        env.step(np.array([5.0], dtype=np.float32))
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert reward == pytest.approx(env.tracking_reward(info["reference"] - info["x"], 0.0), rel=1e-12, abs=1e-15)
    env.close()


def test_a_bad_recording_dir_is_refused_when_made(calibration, tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="is a file, not a folder"):
        make_env(calibration, recording_dir=tmp_path / "file")
    with pytest.raises(ValueError, match="cannot be created"):
        make_env(calibration, recording_dir=tmp_path / "file" / "sub")


def test_a_failed_save_keeps_the_episode(calibration, tmp_path):
    env = make_env(calibration, episode_seconds=0.5, recording_dir=tmp_path / "out").unwrapped
    env.reset(seed=0)
    (tmp_path / "out").rmdir()
    (tmp_path / "out").write_text("")  # the folder replaced by a file mid-episode
    with pytest.warns(RuntimeWarning, match="kept in memory"):
        for _ in range(100):
            env.step(np.zeros(1, dtype=np.float32))
    assert len(env.unsaved_recordings) == 1 and env.unsaved_recordings[0].num_samples == 101
    assert env.episode_recording().num_samples == 101 and last_command_is_safe(env.backend)
    env.close()


def test_copy_pickle_and_closed_are_refused_clearly(calibration):
    import copy
    import pickle

    env = make_env(calibration, episode_seconds=0.5).unwrapped
    for duplicate in (copy.deepcopy, pickle.dumps, copy.copy):
        with pytest.raises(TypeError, match="EmulatedBench cannot be copied or pickled"):
            duplicate(env)
    env.reset(seed=0)
    env.close()
    for call in (lambda: env.step(np.zeros(1, dtype=np.float32)), lambda: env.reset(seed=0)):
        with pytest.raises(RuntimeError, match="the environment is closed"):
            call()


def test_a_safe_voltage_on_the_fill_side_is_refused(calibration):
    """Refused when the calibration is made (a hand-edited file, a re-plumbed bench), before any env."""
    with pytest.raises(ValueError, match="does not vent"):
        calibration.replace(safe_voltage=calibration.neutral_voltage + calibration.fill_polarity * 2.0)


def test_on_a_fake_ni_card_a_stalled_read_is_made_safe_by_the_envs_watchdog(monkeypatch):
    """The env on the NI backend over the fake DAQmx driver (tests/fake_daqmx.py), with a 1 s device
    watchdog: resets, an episode and a 1.5 s pause run with no fault; then a read stalled for 3 s
    (the env's device lock held through it) gets the safe voltage from the env's software
    watchdog within 0.25 s."""
    pytest.importorskip("nidaqmx", reason="the nidaqmx package is not installed (pip install pam-gym[dev])")
    from fake_daqmx import FakeCard, install
    from pam_gym.hardware.nidaq import NidaqBackend, NidaqConfig

    cal = Calibration.nominal(position_zero_v=0.5)  # the card's static inputs read x = 0, 0 Pa gauge
    card = install(monkeypatch, FakeCard())
    card.inputs.update({"Dev1/ai0": 0.5, "Dev1/ai1": 10.0, "Dev1/ai2": 1.0})
    daq = NidaqBackend(NidaqConfig(safe_voltage=cal.safe_voltage, watchdog_timeout=1.0, io_timeout=5.0))
    env = gym.make("PAMPositionHardware-v0", backend=daq, calibration=cal, episode_seconds=0.2,
                   settle_seconds=0.02, **RELAXED | {"watchdog_periods": 10}).unwrapped
    try:
        for pause in (0.0, 1.5, 0.0):
            time.sleep(pause)
            env.reset(seed=0)
            for _ in range(40):
                _, _, terminated, truncated, info = env.step(np.zeros(1, dtype=np.float32))
                assert not terminated and info["fault"] is None, env.fault
            assert truncated and card.valve == cal.safe_voltage
        env.reset(seed=0)
        env.step(np.array([3.0], dtype=np.float32))
        assert card.valve != cal.safe_voltage
        card.read_stall = 3.0
        stepped = threading.Thread(target=env.step, args=(np.array([3.0], dtype=np.float32),))
        stepped.start()
        time.sleep(0.01)  # inside the stalled read
        start = time.perf_counter()
        while card.valve != cal.safe_voltage and time.perf_counter() - start < 2.0:
            time.sleep(1e-3)
        assert time.perf_counter() - start < 0.25
        stepped.join()
        assert env.fault == "watchdog"
        card.read_stall = 0.0
        env.reset(seed=0)  # the software fault clears, the card's lock with it
        assert env.step(np.array([1.0], dtype=np.float32))[4]["fault"] is None
    finally:
        env.close()


def test_a_client_that_only_commands_is_in_control_and_its_drop_goes_safe():
    """A bench driven by one-way ``command`` messages only (the env's steps): when its connection
    drops without a close, the server puts the valve safe (no device watchdog here to do it)."""
    from pam_gym.hardware.remote import EmulatorServer, RemoteBackend

    bench = EmulatedBench(PAMParams.bench(), control_period=DT, clock="real", seed=0, watchdog_timeout=None)
    with EmulatorServer(bench).start() as served:
        client = RemoteBackend(port=served.port)
        client.command(8.0)
        client.read()  # the command has arrived
        assert bench.command_history[-1][1] == 8.0
        client._sock.close()  # the process dies: no close message
        deadline = time.monotonic() + 5.0
        while bench.command_history[-1][1] != bench.safe_voltage and time.monotonic() < deadline:
            time.sleep(0.01)
        assert bench.command_history[-1][1] == bench.safe_voltage
