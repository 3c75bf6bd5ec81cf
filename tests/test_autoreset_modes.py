"""The native vector env's autoreset modes against Gymnasium's own SyncVectorEnv of scalar envs."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import pam_gym  # noqa: F401  (registers PAMPosition-v0)
from pam_gym import PAMParams, PAMPositionVectorEnv, Sensing
from pam_gym.signals.disturbances import BandLimitedForce
from pam_gym.signals.named import random_reference

BENCH = PAMParams.bench()
# noise, a drawn mass, a drawn start, a random reference and a random force: every draw from each
# member's generator
KWARGS = dict(params=BENCH, sensing=Sensing.bench(), reference=random_reference(BENCH), mass_range=(3.0, 7.0),
              start_position_range=(0.0, 0.05), episode_seconds=0.012, disturbance=BandLimitedForce(5.0, 20.0))


def assert_info_equal(native, sync):
    """Every entry SyncVectorEnv gives, bit for bit (values where its mask is set; the native env may
    also give the current values of members SyncVectorEnv has no info for)."""
    assert set(native) == set(sync)
    for key, value in sync.items():
        if key.startswith("_"):
            continue
        mask = sync["_" + key]
        assert native["_" + key][mask].all()
        if key in ("final_obs", "final_info"):  # only where an episode ended
            np.testing.assert_array_equal(native["_" + key], mask)
        if isinstance(value, dict):
            assert_info_equal(native[key], value)
        elif key == "final_obs":
            for i in np.flatnonzero(mask):
                np.testing.assert_array_equal(native[key][i], value[i])
                assert native[key][i].dtype == value[i].dtype
        else:
            assert native[key].dtype == value.dtype, key
            np.testing.assert_array_equal(native[key][mask], value[mask], err_msg=key)


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_each_autoreset_mode_equals_sync_vector_env_bit_for_bit(mode):
    n = 3
    native = gym.make_vec("PAMPosition-v0", num_envs=n, vectorization_mode="vector_entry_point",
                          autoreset_mode=mode, **KWARGS)
    sync = SyncVectorEnv([lambda: gym.make("PAMPosition-v0", **KWARGS) for _ in range(n)], autoreset_mode=mode)
    assert native.metadata["autoreset_mode"] is mode is sync.metadata["autoreset_mode"]
    actions = np.random.default_rng(1).uniform(-7.0, 7.0, (40, n, 1)).astype(np.float32)
    first = [env.reset(seed=5) for env in (native, sync)]
    np.testing.assert_array_equal(first[0][0], first[1][0])
    assert_info_equal(first[0][1], first[1][1])
    ends = 0
    for k, a in enumerate(actions):
        if k == 4:  # member 1 starts again (a seed of None keeps its generator): its episodes end apart
            reset = [env.reset(seed=[None, None, None], options={"reset_mask": np.array([False, True, False])})
                     for env in (native, sync)]
            np.testing.assert_array_equal(reset[0][0], reset[1][0])
            assert_info_equal(reset[0][1], reset[1][1])
        out = [env.step(a) for env in (native, sync)]
        for mine, theirs in zip(out[0][:4], out[1][:4]):
            np.testing.assert_array_equal(mine, theirs)
            assert mine.dtype == theirs.dtype
        assert_info_equal(out[0][4], out[1][4])
        truncated = out[1][3]
        ends += truncated.sum()
        if mode is AutoresetMode.DISABLED and truncated.any():
            reset = [env.reset(options={"reset_mask": truncated.copy()}) for env in (native, sync)]
            np.testing.assert_array_equal(reset[0][0], reset[1][0])
            assert_info_equal(reset[0][1], reset[1][1])
    assert ends >= 6  # several episode ends, at different steps


def test_disabled_mode_refuses_a_step_before_the_reset():
    env = PAMPositionVectorEnv(num_envs=2, episode_seconds=0.002, autoreset_mode=AutoresetMode.DISABLED)
    env.reset(seed=0)
    env.step(np.zeros((2, 1)))
    assert env.step(np.zeros((2, 1)))[3].all()
    with pytest.raises(RuntimeError, match=r"sub-environments \[0, 1\] are truncated.*reset_mask"):
        env.step(np.zeros((2, 1)))
    env.reset(options={"reset_mask": np.array([True, True])})
    assert not env.step(np.zeros((2, 1)))[3].any()


def test_unknown_autoreset_mode_names_the_allowed_ones():
    with pytest.raises(ValueError, match=r"autoreset_mode = 'later' is not one of \['NextStep', 'SameStep'"):
        PAMPositionVectorEnv(num_envs=2, autoreset_mode="later")
