"""SB3VecEnv: stable-baselines3's VecEnv over the native vector env, against SB3's own DummyVecEnv of scalar envs."""

import importlib.util
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

import pam_gym  # noqa: F401  (registers PAMPosition-v0)
from controllers import PID
from controllers.rl.config import ENVIRONMENT
from controllers.rl.training import make_training_env
from pam_gym import PAMParams, Sensing
from pam_gym.envs.sb3 import SB3VecEnv
from pam_gym.signals.named import random_reference

torch.set_num_threads(1)

_SPEC = importlib.util.spec_from_file_location("rl_throughput", Path(__file__).parents[1] / "benchmarks" /
                                               "rl_throughput.py")
rl_throughput = importlib.util.module_from_spec(_SPEC)  # its dummy_training_env: the path train-rl left
_SPEC.loader.exec_module(rl_throughput)

BENCH = PAMParams.bench()
# noise, a drawn mass, a drawn start and a random reference: every draw from each member's generator
KWARGS = dict(params=BENCH, sensing=Sensing.bench(), reference=random_reference(BENCH), mass_range=(3.0, 7.0),
              start_position_range=(0.0, 0.05), episode_seconds=0.012)
N = 3


def dummy(**kwargs):
    return DummyVecEnv([lambda: gym.make("PAMPosition-v0", **{**KWARGS, **kwargs}) for _ in range(N)])


def native(mode=AutoresetMode.NEXT_STEP, **kwargs):
    return SB3VecEnv(gym.make_vec("PAMPosition-v0", num_envs=N, vectorization_mode="vector_entry_point",
                                  autoreset_mode=mode, **{**KWARGS, **kwargs}))


def assert_same(mine, theirs):
    """Equal bit for bit, of the same types (dicts, lists and arrays entry by entry)."""
    assert type(mine) is type(theirs), (mine, theirs)
    if isinstance(theirs, dict):
        assert mine.keys() == theirs.keys()
        for key in theirs:
            assert_same(mine[key], theirs[key])
    elif isinstance(theirs, (list, tuple)):
        assert len(mine) == len(theirs)
        for a, b in zip(mine, theirs):
            assert_same(a, b)
    elif isinstance(theirs, np.ndarray):
        assert mine.dtype == theirs.dtype and mine.shape == theirs.shape
        np.testing.assert_array_equal(mine, theirs)
    else:
        assert mine == theirs


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_sb3_vec_env_equals_dummy_vec_env_bit_for_bit(mode):
    """Seeds and options used once, by the next reset; four episodes with their automatic resets;
    a second reset without seeds continues each member's generator."""
    envs = native(mode), dummy()
    options = [{"mass": 4.0}, {}, {"state": (0.02, 0.0, 2.0e5)}]  # different per member: the "per_env" path
    for env in envs:
        assert env.seed(7) == [7, 8, 9]
        env.set_options(options)
    assert_same(*[env.reset() for env in envs])
    assert_same(*[env.reset_infos for env in envs])
    actions = np.random.default_rng(2).uniform(-7.0, 7.0, (50, N, 1)).astype(np.float32)
    ends = 0
    for k, a in enumerate(actions):
        if k == 20:
            assert_same(*[env.reset() for env in envs])  # no seed, no options: the generators go on
        out = [env.step(a) for env in envs]
        assert_same(*out)
        assert_same(*[env.reset_infos for env in envs])
        dones, infos = out[1][2], out[1][3]
        ends += int(dones.sum())
        assert all(("terminal_observation" in info) == done for info, done in zip(infos, dones))
    assert ends == 9  # at steps 12, 32 and 44 (the reset at step 20 started the second episode again)


def test_vec_normalize_vec_monitor_and_evaluate_policy_as_on_dummy_vec_env():
    pid = PID(kp=2.0, ki=6.0, kd=0.1, dt=1e-3)
    scores = []
    for env in native(), dummy():
        env.seed(0)
        scores.append(evaluate_policy(pid, VecMonitor(env), n_eval_episodes=6, return_episode_rewards=True))
    assert_same(*scores)
    assert len(scores[0][0]) == 6 and set(scores[0][1]) == {12}
    envs = [VecNormalize(VecMonitor(env), gamma=0.99) for env in (native(), dummy())]
    for env in envs:
        env.seed(3)
    assert_same(*[env.reset() for env in envs])
    episodes = 0
    for a in np.random.default_rng(4).uniform(-7.0, 7.0, (30, N, 1)).astype(np.float32):
        out = [env.step(a) for env in envs]
        for info in (*out[0][3], *out[1][3]):
            episodes += "episode" in info
            info.get("episode", {}).pop("t", None)  # wall time
        assert_same(*out)
    assert episodes == 2 * 2 * N
    assert envs[0].obs_rms.count == envs[1].obs_rms.count > 31 * N - 1  # the resets and 30 steps
    assert_same(envs[0].obs_rms.var, envs[1].obs_rms.var)
    assert_same(envs[0].ret_rms.var, envs[1].ret_rms.var)


@pytest.mark.parametrize("algorithm, kwargs", [
    (PPO, {"n_steps": 64, "batch_size": 64, "n_epochs": 1}),
    (SAC, {"learning_starts": 50, "batch_size": 32, "buffer_size": 1_000}),
])
def test_ppo_and_sac_train_on_it_as_on_dummy_vec_env(algorithm, kwargs):
    """A few hundred steps over episode ends: the same networks, bit for bit, as on DummyVecEnv."""
    policies = []
    for env in (native(episode_seconds=0.05), dummy(episode_seconds=0.05)):
        model = algorithm("MlpPolicy", VecNormalize(env), seed=1, device="cpu", policy_kwargs={"net_arch": [8, 8]},
                          **kwargs)
        model.learn(total_timesteps=192)
        policies.append(model.policy.state_dict())
    assert policies[0].keys() == policies[1].keys()
    for name in policies[1]:
        assert torch.equal(policies[0][name], policies[1][name]), name


def test_attributes_and_methods_of_the_one_vector_env():
    env = native()
    assert env.get_attr("dt") == [1e-3] * N and env.get_attr("episode_steps", indices=[1]) == [12]
    assert env.render_mode is None and env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert env.metadata["render_fps"] == 1000  # what SB3's VecVideoRecorder writes the video at: a frame a step
    assert env.env_method("describe")[2]["params"][0]["mass"] == BENCH.mass
    env.set_attr("label", "run 1")
    assert env.get_attr("label") == ["run 1"] * N
    with pytest.raises(ValueError, match=r"set_attr acts on the one vector env.*indices = \[0\]"):
        env.set_attr("label", "x", indices=[0])
    with pytest.raises(AttributeError):
        env.get_attr("no_such_attribute")
    assert not env.has_attr("no_such_attribute")
    assert env.env_is_wrapped(Monitor) == [False] * N
    vec = gym.make_vec("PAMPosition-v0", num_envs=2, vectorization_mode="vector_entry_point")
    wrapped = SB3VecEnv(gym.wrappers.vector.RescaleAction(vec, np.float32(-1), np.float32(1)))
    assert wrapped.env_is_wrapped(gym.wrappers.vector.RescaleAction) == [True, True]
    assert wrapped.get_attr("stroke")[0].shape == (2,)  # found through the wrapper
    with pytest.raises(TypeError, match="must be a gymnasium.vector.VectorEnv"):
        SB3VecEnv(gym.make("PAMPosition-v0"))


@pytest.mark.parametrize("residual", [True, False])
def test_training_env_equals_its_dummy_vec_env_of_scalar_envs(residual):
    """train-rl's environments (one native vector env) against what they replace: SB3's DummyVecEnv of
    scalar envs, each behind Monitor and the residual PID or RescaleAction (as benchmarks/rl_throughput.py
    keeps it); the same VecNormalize."""
    setup = {**ENVIRONMENT, "episode_seconds": 0.015, "n_envs": 3}
    old = rl_throughput.dummy_training_env(residual=residual, seed=11, gamma=0.99, environment=setup)
    new = make_training_env(residual=residual, seed=11, gamma=0.99, environment=setup)
    assert_same(new.reset(), old.reset())
    for a in np.random.default_rng(5).uniform(-1.1, 1.1, (40, 3, 1)).astype(np.float32):
        out = [env.step(a) for env in (new, old)]
        for mine, theirs in zip(out[0][3], out[1][3]):  # VecMonitor sums float32 rewards, Monitor float64 ones
            if "episode" in theirs:
                episode, expected = mine.pop("episode"), theirs.pop("episode")
                assert episode["l"] == expected["l"] == 15
                assert episode["r"] == pytest.approx(expected["r"], rel=1e-6)
        assert_same(*out)
    assert_same(new.obs_rms.var, old.obs_rms.var)
