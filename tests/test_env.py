"""PAMPosition-v0: the Gymnasium contract, the checkers, seeding, vector = scalar, copies, bad input
and the observation bounds."""

import math
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import pam_gym
from pam_gym import PAMParams, PAMPositionEnv, PAMPositionVectorEnv, Sensing
from pam_gym.signals.named import random_reference
from pam_gym.signals.references import Sine
from pam_gym.task import OBSERVATION

# The one checker warning we keep: the action is in mm^2 of valve opening (the
# physical unit is the interface; wrap with gymnasium.wrappers.RescaleAction
# for agents that want [-1, 1]).
JUSTIFIED = "symmetric and normalized"


def pd_action(obs):
    """A deterministic policy of the observation (error in cm -> mm, velocity)."""
    obs = np.asarray(obs)
    e_mm = obs[..., OBSERVATION.index("error")] * 10.0
    v_mm = obs[..., OBSERVATION.index("velocity")] * 100.0
    return (2.0 * e_mm - 0.02 * v_mm)[..., None].astype(np.float32)


def collect_warnings(fn):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fn()
    return [str(w.message) for w in caught]


@pytest.mark.parametrize("preset", [PAMParams(), PAMParams.paper()])
def test_gymnasium_checker_passes(preset):
    env = gym.make("PAMPosition-v0", params=preset)
    messages = collect_warnings(lambda: gym_check_env(env.unwrapped))
    assert all(JUSTIFIED in m for m in messages), messages


def test_stable_baselines3_checker_passes():
    env = gym.make("PAMPosition-v0")
    messages = collect_warnings(lambda: sb3_check_env(env.unwrapped, warn=True))
    assert all(JUSTIFIED in m for m in messages), messages


def test_registration_and_spaces():
    env = gym.make("pam_gym:PAMPosition-v0")
    assert isinstance(env.unwrapped, PAMPositionEnv)
    assert env.action_space == gym.spaces.Box(-6.28, 6.28, (1,), np.float32)
    assert env.observation_space.shape == (8,) and env.observation_space.dtype == np.float32
    assert env.unwrapped.observation_names == ("position", "velocity", "pressure", "reference",
                                               "reference_velocity", "reference_acceleration", "error",
                                               "previous_action")
    vec = gym.make_vec("PAMPosition-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(vec, PAMPositionVectorEnv)
    assert vec.action_space.shape == (3, 1) and vec.observation_space.shape == (3, 8)


def test_default_start_is_the_papers():
    env = gym.make("PAMPosition-v0")
    obs, info = env.reset(seed=0)
    params = PAMParams()
    assert (info["x"], info["v"], info["p"], info["t"]) == (0.0, 0.0, params.atmospheric_pressure, 0.0)
    assert info["contact"] == -1 and info["action_applied"] == 0.0
    assert obs[OBSERVATION.index("position")] == 0.0 and obs[OBSERVATION.index("pressure")] == 0.0
    assert info["reference"] == pytest.approx(0.0, abs=1e-15)  # the sine starts at its bottom, where the mass rests
    assert obs[OBSERVATION.index("error")] == pytest.approx(0.0, abs=1e-12)
    assert set(info) >= {"x", "v", "p", "reference", "action_applied", "t"}


def test_observation_decodes_to_true_state_without_noise():
    env = gym.make("PAMPosition-v0")
    obs, info = env.reset(seed=0)
    for _ in range(400):
        obs, _, _, _, info = env.step(np.array([4.0], dtype=np.float32))
    layout = env.unwrapped.observation_layout
    assert layout.si(obs, "position") == pytest.approx(info["x"], rel=1e-6)
    assert layout.si(obs, "pressure") == pytest.approx(info["p"] - 1.01e5, rel=1e-6)
    assert layout.si(obs, "reference") == pytest.approx(info["reference"], rel=1e-6)
    assert layout.si(obs, "error") == pytest.approx(info["reference"] - info["x"], rel=1e-5, abs=1e-9)
    assert layout.si(obs, "previous_action") == pytest.approx(4e-6, rel=1e-6)


def test_velocity_estimate_is_the_backward_difference():
    env = gym.make("PAMPosition-v0")
    env.reset(seed=0)
    xs, vs = [], []
    for _ in range(300):
        obs, _, _, _, info = env.step(np.array([6.0], dtype=np.float32))
        xs.append(info["x"])
        vs.append(OBSERVATION.si(obs, "velocity"))
    np.testing.assert_allclose(vs[1:], np.diff(xs) / 1e-3, rtol=1e-5, atol=1e-9)


def test_reward_is_documented_formula():
    env = gym.make("PAMPosition-v0")
    obs, _ = env.reset(seed=0)
    prev = 0.0
    for a in [3.0, -2.0, 6.28, 0.0, 1.5]:
        obs, reward, terminated, _, info = env.step(np.array([a], dtype=np.float32))
        e = OBSERVATION.si(obs, "error")
        expected = -(e / 0.01) ** 2 - 0.01 * ((info["action_applied"] - prev) / 6.28) ** 2
        assert reward == pytest.approx(expected, rel=1e-5)
        assert terminated is False
        prev = info["action_applied"]


def test_saturation_is_applied_and_reported():
    env = gym.make("PAMPosition-v0")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([50.0], dtype=np.float32))
    assert info["action_applied"] == pytest.approx(6.28)
    _, _, _, _, info = env.step(np.array([-1e6], dtype=np.float32))
    assert info["action_applied"] == pytest.approx(-6.28)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_action_raises_and_loses_nothing(bad):
    env = gym.make("PAMPosition-v0")
    env.reset(seed=0)
    for _ in range(10):
        env.step(np.array([5.0], dtype=np.float32))
    before = env.unwrapped.state
    with pytest.raises(ValueError, match=r"not finite.*\[-6\.28, 6\.28\] mm\^2"):
        env.step(np.array([bad], dtype=np.float32))
    assert np.array_equal(env.unwrapped.state, before)
    _, _, _, _, info = env.step(np.array([5.0], dtype=np.float32))  # the episode goes on
    assert info["t"] == pytest.approx(0.011)


def test_wrong_action_shape_raises():
    env = PAMPositionEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))


def test_reset_from_a_given_state():
    env = gym.make("PAMPosition-v0")
    _, info = env.reset(seed=0, options={"state": (0.04, 0.0, 1.2e5)})
    assert (info["x"], info["v"], info["p"], info["contact"]) == (0.04, 0.0, 1.2e5, 0)
    _, info = env.reset(options={"state": (0.1, 0.0, 2e5)})
    assert info["contact"] == 1  # resting against the upper stop


@pytest.mark.parametrize("state, match", [
    ((-0.01, 0.0, 1.1e5), r"x = -0.01 m is outside the stroke \[0, 0.1\] m"),
    ((0.05, 50.0, 1.1e5), r"v = 50.0 m/s is outside"),
    ((0.05, 0.0, 9e5), r"P = 900000.0 Pa is outside"),
    ((0.05, 0.0), r"must be \(x \[m\], v \[m/s\], P \[Pa abs\]\)"),
])
def test_bad_reset_state_raises(state, match):
    env = PAMPositionEnv()
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options={"state": state})


def test_reset_reference_option_and_bad_references():
    env = PAMPositionEnv()
    _, info = env.reset(seed=0, options={"reference": "constant"})
    assert info["reference"] == pytest.approx(0.05)
    sine = Sine(amplitude=0.01, frequency=0.2, offset=0.03)
    _, info = env.reset(options={"reference": sine})
    assert env.reference is sine and info["reference"] == pytest.approx(0.02)
    with pytest.raises(ValueError, match="outside the stroke"):
        env.reset(options={"reference": Sine(amplitude=0.06, frequency=0.1, offset=0.07)})
    with pytest.raises(ValueError, match="unknown reference 'zigzag'"):
        env.reset(options={"reference": "zigzag"})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"temperature": 300})


def test_truncation_at_episode_seconds():
    env = gym.make("PAMPosition-v0", episode_seconds=0.05)
    env.reset(seed=0)
    for k in range(1, 51):
        _, _, terminated, truncated, info = env.step(np.array([1.0], dtype=np.float32))
        assert terminated is False
        assert truncated is (k == 50)
    assert info["t"] == pytest.approx(0.05)
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(np.array([1.0], dtype=np.float32))


@pytest.mark.parametrize("kwargs, match", [
    ({"dt": -0.001}, r"dt = -0.001 s is outside the allowed range"),
    ({"dt": 0.001, "physics_dt": 0.0003}, "whole multiple"),
    ({"episode_seconds": 0.0}, "episode_seconds = 0.0"),
    ({"render_mode": "ascii"}, "render_mode = 'ascii'"),
    ({"mass_range": (7.0, 3.0)}, r"mass_range = \(7.0, 3.0\)"),
    ({"start_position_range": (0.0, 0.3)}, "start_position_range"),
    ({"reference": 42}, "reference must be"),
    ({"sensing": "bench"}, "sensing = .bench. must be a pam_gym.Sensing"),
    ({"sensing": [Sensing.bench()]}, "a list of sensings is for PAMPositionVectorEnv"),
])
def test_bad_constructor_arguments_raise(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        PAMPositionEnv(**kwargs)


RANDOMISED = dict(reference="random", mass_range=(3.0, 7.0), start_position_range=(0.0, 0.08),
                  params=PAMParams(valve_time_constant=0.003), sensing=Sensing(0, 1e-5, 500.0))


def rollout(env, seed, steps):
    obs, info = env.reset(seed=seed)
    trace = [np.concatenate([obs, [0.0, info["x"], info["p"]]])]
    for _ in range(steps):
        obs, reward, _, truncated, info = env.step(pd_action(obs))
        trace.append(np.concatenate([obs, [reward, info["x"], info["p"]]]))
        if truncated:
            obs, info = env.reset()
    return np.array(trace)


def test_same_seed_same_episode_bit_for_bit():
    a = rollout(gym.make("PAMPosition-v0", **RANDOMISED), 123, 500)
    b = rollout(gym.make("PAMPosition-v0", **RANDOMISED), 123, 500)
    c = rollout(gym.make("PAMPosition-v0", **RANDOMISED), 124, 500)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_vector_sub_environments_equal_scalar_environments():
    n, seed, steps = 4, 7, 600
    kwargs = dict(RANDOMISED, episode_seconds=0.25)
    vec = PAMPositionVectorEnv(num_envs=n, **kwargs)
    obs, info = vec.reset(seed=seed)
    vec_trace = [obs.copy()]
    vec_x = [info["x"].copy()]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = vec.step(pd_action(obs))
        vec_trace.append(obs.copy())
        vec_x.append(info["x"].copy())
        assert not terminated.any()
    vec_trace, vec_x = np.array(vec_trace), np.array(vec_x)
    for i in range(n):
        env = PAMPositionEnv(**kwargs)
        obs, info = env.reset(seed=seed + i)
        trace, xs = [obs], [info["x"]]
        truncated = False
        for _ in range(steps):
            if truncated:  # NEXT_STEP autoreset: the vector env resets on the step after truncation
                obs, info = env.reset()
                truncated = False
            else:
                obs, _, _, truncated, info = env.step(pd_action(obs))
            trace.append(obs)
            xs.append(info["x"])
        assert np.array_equal(np.array(trace), vec_trace[:, i]), f"sub-environment {i} differs"
        assert np.array_equal(np.array(xs), vec_x[:, i])


def test_vector_env_rejects_bad_actions():
    vec = PAMPositionVectorEnv(num_envs=3)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions\[1\] = nan mm\^2 is not finite"):
        vec.step(np.array([[0.0], [np.nan], [1.0]]))
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((2, 1)))


def test_vector_env_scenario_grid_of_parameters():
    masses = [3.0, 5.0, 7.0]
    vec = PAMPositionVectorEnv(num_envs=3, params=[PAMParams(mass=m) for m in masses], reference="constant")
    vec.reset(seed=0)
    for _ in range(1500):
        _, _, _, _, info = vec.step(np.full((3, 1), 2.0, dtype=np.float32))
    # same filling, heavier masses lift later: positions ordered by mass
    assert info["x"][0] > info["x"][1] > info["x"][2]


def test_mass_randomisation_is_within_range_and_seeded():
    env = PAMPositionEnv(mass_range=(3.0, 7.0))
    masses = []
    for seed in range(5):
        env.reset(seed=seed)
        masses.append(env.sim.plants.params[0].mass)
    assert all(3.0 <= m <= 7.0 for m in masses) and len(set(masses)) == 5
    env.reset(seed=2)
    assert env.sim.plants.params[0].mass == masses[2]


def test_sensor_noise_has_the_configured_spread():
    params = PAMParams()
    env = PAMPositionEnv(params=params, reference="constant", sensing=Sensing(0, 1e-5, 500.0))
    obs, info = env.reset(seed=0, options={"state": (0.05, 0.0, params.holding_pressure(0.05))})
    dx, dp = [], []
    for _ in range(4000):
        obs, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
        dx.append(OBSERVATION.si(obs, "position") - info["x"])
        dp.append(OBSERVATION.si(obs, "pressure") - (info["p"] - params.atmospheric_pressure))
    assert np.std(dx) == pytest.approx(1e-5, rel=0.06)
    assert np.std(dp) == pytest.approx(500.0, rel=0.06)
    assert abs(np.mean(dx)) < 1e-6


@pytest.mark.parametrize("dt", [1e-3, 5e-3])
def test_command_delay_holds_the_valve_closed_for_the_delay(dt):
    """Five periods of delay are five periods at any control period: the delay follows dt."""
    env = PAMPositionEnv(sensing=Sensing(command_delay_periods=5), dt=dt)
    env.reset(seed=0)
    pressures = []
    for _ in range(8):
        _, _, _, _, info = env.step(np.array([6.0], dtype=np.float32))
        pressures.append(info["p"])
    assert pressures[:5] == [1.01e5] * 5
    assert pressures[5] > 1.01e5


def test_rgb_array_render_draws_the_motion():
    env = gym.make("PAMPosition-v0", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (540, 360, 3) and first.dtype == np.uint8
    for _ in range(400):
        env.step(np.array([6.28], dtype=np.float32))
    assert not np.array_equal(env.render(), first)
    env.close()


def test_vector_env_renders_every_sub_environment():
    vec = PAMPositionVectorEnv(num_envs=2, render_mode="rgb_array")
    vec.reset(seed=0)
    frames = vec.render()
    assert len(frames) == 2 and frames[0].shape == (540, 360, 3)


def test_random_reference_generator_draws_a_new_reference_per_reset():
    env = PAMPositionEnv(reference=random_reference(PAMParams()))
    env.reset(seed=0)
    first = env.reference
    env.reset()
    assert env.reference is not first
    lo, hi = env.reference.bounds()
    assert 0.0 <= lo and hi <= 0.1


def test_version_and_exports():
    assert pam_gym.__version__
    assert {"PAMParams", "PAMPositionEnv", "PAMPositionVectorEnv"} <= set(pam_gym.__all__)


def test_human_render_runs_headless(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # no display here: SDL's offscreen driver
    env = gym.make("PAMPosition-v0", render_mode="human", episode_seconds=0.1)
    env.reset(seed=0)
    for _ in range(100):
        env.step(np.array([3.0], dtype=np.float32))
    env.close()


@pytest.mark.parametrize("seed", [0, 2])
def test_aprbs_excitation_covers_the_stroke_and_the_valve_range_open_loop(seed):
    """The two-sided APRBS (for training an inverse model) drives the mass over the
    whole stroke without sitting on the stops, with openings across +-A_max."""
    from pam_gym.signals.excitations import APRBS

    excitation = APRBS(duration=60.0, seed=seed)
    env = PAMPositionEnv(episode_seconds=60.0, reference="constant")
    env.reset(seed=0)
    xs, actions = [], []
    for k in range(60000):
        _, _, _, _, info = env.step(np.array([excitation.command(k * 1e-3)], dtype=np.float32))
        xs.append(info["x"])
        actions.append(info["action_applied"])
    xs, actions = np.array(xs), np.array(actions)
    assert xs.min() == 0.0 and xs.max() >= 0.09
    assert np.mean((xs <= 1e-4) | (xs >= 0.0999)) < 0.05
    assert actions.min() < -5.5 and actions.max() > 5.5


# ------------------------------------------------- copies, all-or-nothing resets, bad input, bounds
COPYABLE = dict(reference="random", mass_range=(3.0, 7.0), start_position_range=(0.0, 0.08),
                params=PAMParams.bench(), episode_seconds=0.12, render_mode="rgb_array")


def _scalar_run(env, actions):
    """Observations, rewards and true x of a scalar env (reset again at truncation)."""
    trace = []
    for a in actions:
        obs, reward, _, truncated, info = env.step(a)
        trace.append(np.concatenate([obs, [reward, info["x"], info["p"], info["t"]]]))
        if truncated:
            obs, info = env.reset()
            trace.append(np.concatenate([obs, [0.0, info["x"], info["p"], info["t"]]]))
    return np.array(trace)


def _vector_run(env, actions):
    trace = []
    for a in actions:
        obs, reward, _, truncated, info = env.step(a)
        trace.append(np.column_stack([obs, reward, info["x"], info["p"], info["t"], truncated]))
    return np.array(trace)


def _deepcopy(env):
    import copy
    return copy.deepcopy(env)


def _pickled(env):
    import pickle
    return pickle.loads(pickle.dumps(env))


ENV_KINDS = {
    "scalar": (lambda: PAMPositionEnv(**COPYABLE), (1,), _scalar_run),
    "gym.make": (lambda: gym.make("PAMPosition-v0", **COPYABLE), (1,), _scalar_run),
    "vector": (lambda: PAMPositionVectorEnv(num_envs=3, **COPYABLE), (3, 1), _vector_run),
}


@pytest.mark.parametrize("copier", [_deepcopy, _pickled], ids=["deepcopy", "pickle"])
@pytest.mark.parametrize("kind", ENV_KINDS)
@pytest.mark.parametrize("copy_after", [0, 70])
def test_a_copy_is_independent_and_behaves_exactly_like_the_original(kind, copier, copy_after):
    """A copy made after reset or mid-episode (with a renderer made, a random reference
    drawn and autoresets ahead) continues exactly as an env never copied, and stepping it
    leaves the original alone: both equal a fresh env given the same seed and actions."""
    make, shape, run = ENV_KINDS[kind]
    actions = np.random.default_rng(3).uniform(-7.0, 7.0, (copy_after + 200,) + shape).astype(np.float32)
    truth_env = make()
    truth_env.reset(seed=11)
    truth = run(truth_env, actions)
    original = make()
    original.reset(seed=11)
    before = run(original, actions[:copy_after])
    frame = original.render()
    clone = copier(original)
    clone_frames = clone.render()  # the copy draws with a renderer of its own
    assert np.array_equal(np.asarray(clone_frames), np.asarray(frame))
    after_clone = run(clone, actions[copy_after:])  # the copy first: it must not move the original
    after_original = run(original, actions[copy_after:])
    expected = truth[len(before):] if copy_after else truth
    assert np.array_equal(after_clone, expected)
    assert np.array_equal(after_original, expected)
    if kind == "vector":  # the shared flags of info stay read-only in the copy
        _, info = clone.reset()
        assert not info["_x"].flags.writeable
    clone.close()
    original.close()


def _step_pair(a, b, steps=60):
    actions = np.random.default_rng(5).uniform(-6.0, 6.0, (steps, a.num_envs, 1))
    return _vector_run(a, actions), _vector_run(b, actions)


@pytest.mark.parametrize("seed, options, error, match", [
    (None, {"per_env": [{}, {"mass": -1.0}, {}]}, ValueError, r"member 1: options\['mass'\] = -1.0 kg"),
    (9, {"per_env": [{}, {}, {"state": (0.05, 0.0, 9e5)}]}, ValueError, r"member 2: .*P = 900000.0 Pa"),
    ([1, 2, 3], {"per_env": [{}, {"reference": "zigzag"}, {}]}, ValueError, "member 1: unknown reference"),
    (None, {"per_env": [{}, {}, "mass"]}, TypeError, r"options\['per_env'\]\[2\] = 'mass' must be a dict"),
    (4, {"mass": "heavy"}, TypeError, r"options\['mass'\] = 'heavy' must be a real number in kg"),
    ([1, 2], {}, ValueError, "2 seeds given for 3"),
    (1.5, {}, TypeError, "seed = 1.5 must be an int, a list of 3 ints"),
    (None, {"per_env": {"mass": 4.0}}, TypeError, r"options\['per_env'\] = \{'mass': 4.0\} must be a list of 3"),
])
def test_a_bad_vector_reset_changes_nothing(seed, options, error, match):
    """All or nothing: after the error the env (states, generators, references) is exactly
    as before the call, so it goes on, and resets later, like a copy never asked."""
    env = PAMPositionVectorEnv(num_envs=3, **RANDOMISED, episode_seconds=0.05)
    env.reset(seed=0)
    _step_pair(env, env, steps=20)
    twin = _deepcopy(env)
    with pytest.raises(error, match=match):
        env.reset(seed=seed, options=options)
    a, b = _step_pair(env, twin)  # 60 steps: autoresets from the generators included
    assert np.array_equal(a, b)
    env.reset(options={"per_env": [{}, {"mass": 4.0}, {}]})
    twin.reset(options={"per_env": [{}, {"mass": 4.0}, {}]})
    a, b = _step_pair(env, twin)
    assert np.array_equal(a, b)


def test_a_bad_scalar_reset_option_keeps_the_generator():
    env = PAMPositionEnv(**RANDOMISED)
    env.reset(seed=0)
    twin = _deepcopy(env)
    with pytest.raises(ValueError, match=r"options\['mass'\] = 0.0 kg is outside the allowed range \(0, inf\) kg"):
        env.reset(seed=5, options={"mass": 0.0})
    assert np.array_equal(rollout(env, None, 50), rollout(twin, None, 50))


def test_step_before_reset_raises():
    for env in (PAMPositionEnv(), PAMPositionVectorEnv(num_envs=2)):
        with pytest.raises(RuntimeError, match=r"step\(\) called before reset\(\).*call reset\(\) first"):
            env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        env.reset(seed=0)
        env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    env = PAMPositionVectorEnv(num_envs=3)
    env.reset(seed=0, options={"reset_mask": [True, False, True]})
    with pytest.raises(RuntimeError, match=r"members \[1\] were never reset"):
        env.step(np.zeros((3, 1)))


@pytest.mark.parametrize("cls, kwargs, attribute, value", [
    (PAMPositionEnv, {"dt": np.float32(0.001)}, "dt", 0.001),
    (PAMPositionEnv, {"dt": np.float32(0.001)}, "episode_steps", 20000),
    (PAMPositionEnv, {"episode_seconds": np.float64(2.0)}, "episode_steps", 2000),
    (PAMPositionEnv, {"episode_seconds": np.float32(0.3)}, "episode_steps", 300),
    (PAMPositionVectorEnv, {"num_envs": np.int64(3)}, "num_envs", 3),
    (PAMPositionEnv, {"physics_dt": np.float32(2.5e-4)}, "sim.n_substeps", 4),
    (PAMPositionEnv, {"velocity_filter": np.float32(0.002)}, "sim.velocity_filter", 0.002),
    (PAMPositionEnv, {"mass_range": (np.float32(3.0), np.int64(7))}, "sim.mass_range", (3.0, 7.0)),
])
def test_numpy_scalar_arguments_are_accepted(cls, kwargs, attribute, value):
    env = cls(**kwargs)
    got = env
    for name in attribute.split("."):
        got = getattr(got, name)
    assert got == value and type(got) is type(value)
    env.reset(seed=0)
    env.step(np.zeros(env.action_space.shape))


@pytest.mark.parametrize("cls, kwargs, error, match", [
    (PAMPositionEnv, {"params": "paper"}, TypeError, r"params = 'paper' must be a pam_gym.PAMParams or None"),
    (PAMPositionEnv, {"params": {"mass": 3.0}}, TypeError, r"pam_gym.PAMParams .*PAMParams.from_dict"),
    (PAMPositionEnv, {"params": [PAMParams()]}, TypeError, "list of parameter sets is for PAMPositionVectorEnv"),
    (PAMPositionVectorEnv, {"num_envs": 2, "params": "paper"}, TypeError,
     r"must be a pam_gym.PAMParams or a list of 2 of them, got str"),
    (PAMPositionVectorEnv, {"num_envs": 2, "params": [PAMParams(), {"mass": 3.0}]}, TypeError,
     r"params\[1\] = \{'mass': 3.0\} must be a pam_gym.PAMParams"),
    (PAMPositionVectorEnv, {"num_envs": 3.0}, TypeError, "num_envs = 3.0 must be a positive integer"),
    (PAMPositionVectorEnv, {"num_envs": 0}, ValueError, r"num_envs = 0 is outside the allowed range \[1, inf\)"),
    (PAMPositionEnv, {"dt": "0.001"}, TypeError, "dt = '0.001' must be a real number in s"),
    (PAMPositionEnv, {"dt": 2.0}, ValueError, r"dt = 2.0 s is outside the allowed range \(0, 1\] s"),
    (PAMPositionEnv, {"mass_range": (0, 3)}, ValueError, r"mass_range = \(0, 3\) kg .*need 0 < low <= high"),
    (PAMPositionEnv, {"mass_range": 3.0}, TypeError, r"mass_range = 3.0 must be a pair \(low, high\) in kg"),
    (PAMPositionEnv, {"params": PAMParams(damping=3000.0), "mass_range": (0.5, 3.0)}, ValueError,
     "mass_range low = 0.5 kg: physics_dt = 0.001 s is too long"),
    (PAMPositionEnv, {"start_position_range": (0.05, 0.2)}, ValueError,
     r"start_position_range = \(0.05, 0.2\) m .*0 <= low <= high <= 0.1 m \(the stroke\)"),
    (PAMPositionEnv, {"start_position_range": (-0.01, 0.05)}, ValueError, r"start_position_range = \(-0.01, 0.05\)"),
    (PAMPositionEnv, {"velocity_filter": 50.0}, ValueError,
     r"velocity_filter = 50.0 s is outside the allowed range \[0, 1\] s .*cutoff frequency"),
    (PAMPositionEnv, {"velocity_filter": -0.01}, ValueError, r"velocity_filter = -0.01 s is outside"),
    (PAMPositionEnv, {"velocity_filter": None}, TypeError, "velocity_filter = None must be a real number in s"),
    (PAMPositionEnv, {"episode_seconds": "10"}, TypeError, "episode_seconds = '10' must be a real number in s"),
    (PAMPositionEnv, {"episode_seconds": -1.0}, ValueError, r"episode_seconds = -1.0 s is outside .*\(0, inf\) s"),
    (PAMPositionEnv, {"render_mode": "rgb"}, ValueError, r"render_mode = 'rgb' is not one of \['human', 'rgb_array'\]"),
    (PAMPositionVectorEnv, {"render_mode": "human"}, ValueError,
     r"render_mode = 'human' is not one of \['rgb_array'\]"),
    (PAMPositionEnv, {"reward": "quadratic"}, TypeError, "reward = 'quadratic' must be a pam_gym.task.TrackingReward"),
    (PAMPositionEnv, {"sensing": {"command_delay_periods": 1}}, TypeError,
     r"sensing = \{'command_delay_periods': 1\} must be a pam_gym.Sensing .*Sensing.from_dict"),
    (PAMPositionVectorEnv, {"num_envs": 2, "sensing": [Sensing()]}, ValueError,
     "1 values of sensing given for 2 members"),
])
def test_bad_keyword_arguments_raise_naming_value_and_range(cls, kwargs, error, match):
    with pytest.raises(error, match=match):
        cls(**kwargs)


@pytest.mark.parametrize("field, value, largest, match", [
    ("command_delay_periods", 10001, 10000, r"Sensing.command_delay_periods = 10001 is outside the allowed range "
                                           r"\[0, 10000\] control periods \(the delay line's length\)"),
    ("position_noise", 5e-3, 1e-3, r"Sensing.position_noise = 0.005 is outside the allowed range \[0, 0.001\] m"),
    ("pressure_noise", 2e4, 1e4, r"Sensing.pressure_noise = 20000 is outside the allowed range \[0, 10000\] Pa"),
])
def test_delay_and_noise_are_bounded_in_the_sensing(field, value, largest, match):
    with pytest.raises(ValueError, match=match):  # (a delay of 1e6 periods used to allocate 7 GiB in the env)
        Sensing(**{field: value})
    assert getattr(Sensing(**{field: largest}), field) == largest


@pytest.mark.parametrize("bad, error, match", [
    (1.0, TypeError, "Sensing.command_delay_periods = 1.0 must be a whole number of control periods, got float"),
    (True, TypeError, "Sensing.command_delay_periods = True must be a whole number"),
    (-1, ValueError, r"Sensing.command_delay_periods = -1 is outside the allowed range \[0, 10000\]"),
])
def test_the_delay_is_a_whole_number_of_periods(bad, error, match):
    with pytest.raises(error, match=match):
        Sensing(command_delay_periods=bad)


def test_sensing_presets_and_the_legacy_rule():
    assert Sensing.ideal() == Sensing() == Sensing(0, 0.0, 0.0)
    assert Sensing.bench() == Sensing(1, 1e-5, 500.0)
    assert Sensing.from_dict(Sensing.bench().to_dict()) == Sensing.bench()
    legacy = {**PAMParams.bench().to_dict(), "command_delay": 0.002, "position_noise": 1e-5, "pressure_noise": 500.0}
    assert Sensing.from_legacy(legacy, 1e-3) == Sensing(2, 1e-5, 500.0)
    assert Sensing.from_legacy(legacy, 2e-3) == Sensing(1, 1e-5, 500.0)
    assert Sensing.from_legacy(PAMParams().to_dict(), 1e-3) == Sensing.ideal()  # none stated: none
    with pytest.raises(ValueError, match=r"^command_delay = 0.002 s is not a whole number of control periods "
                                         r"dt = 0.003 s$"):
        Sensing.from_legacy(legacy, 3e-3)


BAD_ACTIONS = ["1.5", True, np.array([True]), 1 + 2j, np.array([1.0 + 0j]), None, [None], [[1.0], [2.0, 3.0]]]


@pytest.mark.parametrize("make", [PAMPositionEnv, lambda: gym.make("PAMPosition-v0")], ids=["scalar", "gym.make"])
@pytest.mark.parametrize("bad", BAD_ACTIONS, ids=repr)
def test_an_action_that_is_no_real_number_raises_and_loses_nothing(make, bad):
    env = make()
    env.reset(seed=0)
    env.step(np.array([5.0], dtype=np.float32))
    with pytest.raises(TypeError, match=r"action must be a real number in mm\^2 within \[-6.28, 6.28\] mm\^2.*got "
                                        + re.escape(repr(bad)[:20])):
        env.step(bad)
    _, _, _, _, info = env.step(np.array([5.0], dtype=np.float32))
    assert info["t"] == pytest.approx(0.002)
    assert env.step(3)[4]["action_applied"] == 3.0  # integers are real numbers


@pytest.mark.parametrize("bad", [["1", "2", "3"], [True, False, True], np.full(3, 1j), None, [None, 1.0, 2.0]],
                         ids=repr)
def test_vector_actions_that_are_no_real_numbers_raise(bad):
    env = PAMPositionVectorEnv(num_envs=3)
    env.reset(seed=0)
    with pytest.raises(TypeError, match=r"actions must be real numbers in mm\^2 within \[-6.28, 6.28\] mm\^2.*got "
                                        + re.escape(repr(bad)[:10])):
        env.step(bad)
    assert np.array_equal(env.step(np.array([1, 2, 3]))[4]["t"], np.full(3, 0.001))


NOISIEST = Sensing(1, position_noise=1e-3, pressure_noise=1e4)  # the largest noise Sensing allows


@pytest.mark.parametrize("dt, reference", [(1e-3, "random"), (1e-3, "fast_sine"), (1e-4, "random")])
def test_observations_stay_in_the_space_under_the_largest_noise(dt, reference):
    """Every observation of a long random-action run (the velocity estimate of 1 mm noise
    differenced over 0.1 ms has an 14 m/s std) lies in the space, saturating at its bounds."""
    env = PAMPositionEnv(params=PAMParams.bench(), sensing=NOISIEST, dt=dt, reference=reference, episode_seconds=2.0)
    space = env.observation_space
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(1)
    actions = rng.uniform(-8.0, 8.0, (20000, 1)).astype(np.float32)
    velocity, acceleration = OBSERVATION.index("velocity"), OBSERVATION.index("reference_acceleration")
    observed = [obs]
    for a in actions:
        obs, _, _, truncated, _ = env.step(a)
        assert space.contains(obs), obs
        observed.append(obs)
        if truncated:
            obs, _ = env.reset()
    observed = np.array(observed)
    saturated = np.isin(observed[:, velocity], [space.low[velocity], space.high[velocity]])
    if dt == 1e-4:
        assert saturated.mean() > 0.3  # the saturation is what keeps it in
    else:
        assert not saturated.any() and np.abs(observed[:, velocity]).max() > 30.0  # > 3 m/s: the noise is there
    assert np.abs(observed[:, acceleration]).max() < 0.1  # the built-in references: < 0.1 m/s^2


@pytest.mark.parametrize("reference", ["random", "fast_sine"])
def test_vector_observations_stay_in_the_space_over_a_scenario_grid(reference):
    """Members with different stroke, valve and supply: the space is the union of theirs."""
    bench = PAMParams.bench()
    grid = [bench, bench.replace(stroke=0.06, max_valve_area=8e-6, supply_pressure=8e5), bench.replace(mass=3.0)] * 2
    env = PAMPositionVectorEnv(num_envs=6, params=grid, dt=1e-4, physics_dt=1e-4, reference=reference,
                               episode_seconds=0.5, sensing=NOISIEST.replace(command_delay_periods=10))
    obs, _ = env.reset(seed=2)
    rng = np.random.default_rng(2)
    applied = []
    for _ in range(3000):
        obs, _, _, _, info = env.step(rng.uniform(-8.5, 8.5, (6, 1)))
        assert env.observation_space.contains(obs)
        applied.append(info["action_applied"])
    assert np.max(applied) == pytest.approx(8.0)  # member 1 opens beyond the others' 6.28 mm^2
    assert env.single_observation_space.high[OBSERVATION.index("previous_action")] == np.float32(8e-6 / 6.28e-6)


def test_a_reference_faster_than_the_bounds_saturates_at_them():
    """A 200 Hz sine (12.6 m/s, 15800 m/s^2) is observed exactly at the velocity and acceleration bounds."""
    fast = Sine(amplitude=0.01, frequency=200.0, offset=0.05)
    for env in (PAMPositionEnv(reference=fast), PAMPositionVectorEnv(num_envs=2, reference=fast)):
        space = getattr(env, "single_observation_space", env.observation_space)
        observed = [env.reset(seed=0)[0]]
        for _ in range(200):
            observed.append(env.step(np.zeros(env.action_space.shape))[0])
        observed = np.array(observed).reshape(-1, 8)
        assert all(space.contains(o) for o in observed)
        for k in (OBSERVATION.index("reference_velocity"), OBSERVATION.index("reference_acceleration")):
            assert observed[:, k].min() == space.low[k] and observed[:, k].max() == space.high[k]


def test_the_task_and_the_simulation_never_import_the_envs():
    """The task layer sits below both environments: the simulation and the task import no env module."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "pam_gym"
    for path in (root / "task.py", root / "simulation.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                assert not node.module.startswith("pam_gym.envs"), f"{path.name} imports {node.module}"
