"""The thread chooser: on a fake clock, it keeps the faster kernel, loses at most a few percent to
probing when the threaded one collapses, follows a change of the machine, and never changes bits."""

import numpy as np
import pytest

from pam_gym.physics import threads
from pam_gym.physics.threads import ThreadChooser, fixed_threads, thread_options


class FakeMachine:
    """Kernels that advance a fake nanosecond clock by their cost per call."""

    def __init__(self, serial_ns: float, parallel_ns: float) -> None:
        self.now = 0
        self.cost = {"serial": serial_ns, "parallel": parallel_ns}
        self.calls = {"serial": 0, "parallel": 0}

    def clock(self) -> int:
        return self.now

    def kernel(self, name):
        def run():
            self.now += int(self.cost[name])
            self.calls[name] += 1
        return run


def drive(machine, chooser, calls):
    for _ in range(calls):
        chooser.run(machine.kernel("serial"), machine.kernel("parallel"))


def test_it_keeps_the_threaded_kernel_where_it_is_faster():
    machine = FakeMachine(serial_ns=300_000, parallel_ns=200_000)
    chooser = ThreadChooser((1, 2), clock=machine.clock)
    drive(machine, chooser, 20_000)
    assert chooser.threads == 2
    assert machine.now / 20_000 < 1.02 * 200_000  # within 2 % of always threaded


def test_a_collapsed_threaded_kernel_costs_little():
    """25x slower threaded (a core taken): the probes cost under 2 % of the serial time."""
    machine = FakeMachine(serial_ns=300_000, parallel_ns=25 * 300_000)
    chooser = ThreadChooser((1, 2), clock=machine.clock)
    drive(machine, chooser, 20_000)
    assert chooser.threads == 1
    assert machine.now < 1.02 * 20_000 * 300_000


def test_it_follows_the_machine_both_ways():
    machine = FakeMachine(serial_ns=300_000, parallel_ns=200_000)
    chooser = ThreadChooser((1, 2), clock=machine.clock)
    drive(machine, chooser, 2_000)
    assert chooser.threads == 2
    machine.cost["parallel"] = 25 * 300_000  # another process takes a core
    drive(machine, chooser, 2 * threads.WINDOW_CALLS)
    assert chooser.threads == 1
    machine.cost["parallel"] = 200_000  # and leaves
    drive(machine, chooser, 200_000)
    assert chooser.threads == 2


def test_fixed_choosers_never_probe():
    machine = FakeMachine(serial_ns=300_000, parallel_ns=200_000)
    chooser = ThreadChooser((1, 2), clock=machine.clock, fixed=1)
    drive(machine, chooser, 1_000)
    assert machine.calls == {"serial": 1_000, "parallel": 0}
    with pytest.raises(ValueError, match="not one of the options"):
        ThreadChooser((1, 2), fixed=3)
    with pytest.raises(ValueError, match="starting with 1"):
        ThreadChooser((2, 4))


def test_thread_options():
    assert thread_options(1) == (1,)
    assert thread_options(2) == (1, 2)
    assert thread_options(12) == (1, 2, 4, 8, 12)


def test_the_env_steps_the_same_bits_on_any_kernel():
    import gymnasium as gym

    import pam_gym  # noqa: F401

    def run(count):
        env = gym.make_vec("PAMPosition-v0", num_envs=300, vectorization_mode="vector_entry_point")
        obs, _ = env.reset(seed=3)
        rng = np.random.default_rng(0)
        with fixed_threads(count):
            for _ in range(20):
                obs, *_ = env.step(rng.uniform(-6, 6, (300, 1)).astype(np.float32))
        return obs

    top = thread_options(threads.numba.config.NUMBA_NUM_THREADS)[-1]
    assert np.array_equal(run(1), run(top))
