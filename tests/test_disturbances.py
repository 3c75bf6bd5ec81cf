"""External load disturbances: the built-ins, the environments' info and recordings, the rollout.

The plant's integration of the force against the independent solver is in tests/test_physics.py."""

import dataclasses
import functools
import math

import numpy as np
import pytest

from controllers import PID
from controllers.rollout import METRIC_NAMES, SUM_RTOL, rollout
from controllers.tuning import TuningProblem
from pam_gym import PAMParams, PAMPositionEnv, PAMPositionVectorEnv, Recording, Sensing
from pam_gym.evaluation import Scenario, evaluate, run_scenarios
from pam_gym.evaluation.sweep import run_sweep
from pam_gym.signals.disturbances import (BandLimitedForce, Function, SineForce, SineSum, StepForce, Sum,
                                          as_disturbance)
from pam_gym.signals.references import Constant

DT = 1e-3


# ------------------------------------------------------------------ the built-ins
def test_step_and_sine_are_their_formulas():
    t = np.array([0.0, 0.2, 0.5, 0.7, 1.3])
    np.testing.assert_array_equal(StepForce(0.5, -12.0)(t), [0.0, 0.0, -12.0, -12.0, -12.0])
    assert StepForce(0.5, 3.0)(0.4999) == 0.0 and StepForce(0.5, 3.0)(0.5) == 3.0
    sine = SineForce(amplitude=4.0, frequency=0.5, phase=0.3, offset=-1.0)
    np.testing.assert_allclose(sine(t), -1.0 + 4.0 * np.sin(2 * np.pi * 0.5 * t + 0.3), rtol=0, atol=1e-14)
    assert isinstance(sine(0.2), float)


def test_disturbances_add_in_order_and_with_sum():
    a, b, c = StepForce(0.3, 2.0), SineForce(1.5, 2.0), Function(lambda t: 0.25 * t)
    total = a + b + c
    assert isinstance(total, Sum) and len(total.terms) == 3  # nested sums are flattened
    t = np.linspace(0.0, 1.0, 101)
    np.testing.assert_array_equal(total(t), (a(t) + b(t)) + c(t))
    np.testing.assert_array_equal(sum([a, b, c])(t), total(t))
    assert (a + (lambda t: 1.0))(0.5) == 3.0  # a callable is wrapped
    with pytest.raises(TypeError, match=r"StepForce\(0.0, F\)"):
        a + 1.0


def test_one_time_gives_the_same_bits_alone_and_in_an_array():
    """What lets the scalar env, the vector env and the rollout agree bit for bit."""
    t = np.arange(1000) * DT
    for d in (SineForce(3.0, 7.0, 0.1), BandLimitedForce(5.0, 3.0, seed=1), StepForce(0.25, 1.0) + SineForce(1, 1)):
        np.testing.assert_array_equal(d(t), [d(float(tk)) for tk in t])


@pytest.mark.parametrize("make, match", [
    (lambda: StepForce(-1.0, 5.0), r"StepForce: time = -1.0 s is outside the allowed range \[0, inf\) s"),
    (lambda: SineForce(1.0, 1.0, phase=math.inf), r"phase = inf rad is outside the allowed range \(-inf, inf\) rad"),
    (lambda: StepForce(0.0, 2e4), r"force = 20000.0 N is outside the allowed range \[-10000, 10000\] N"),
    (lambda: SineForce(5.0, -1.0), r"SineForce: frequency = -1.0 Hz is outside the allowed range \[0, 1000\] Hz"),
    (lambda: SineForce(-5.0, 1.0), r"amplitude = -5.0 N is outside the allowed range"),
    (lambda: SineSum([6e3, 6e3], [1.0, 2.0]), r"\|offset\| \+ sum\(amplitudes\) = 12000 N is outside"),
    (lambda: BandLimitedForce(0.0, 2.0), r"std = 0.0 N is outside the allowed range \(0, 2500\] N"),
    (lambda: BandLimitedForce(5.0, 0.0), r"cutoff = 0.0 Hz is outside the allowed range \(0, 1000\] Hz"),
    (lambda: BandLimitedForce(5.0, 2.0, components=0), r"components = 0 is outside the allowed range \[1, 4096\]"),
    (lambda: BandLimitedForce(5.0, 2.0, seed=-3), r"seed = -3 is outside the allowed range"),
    (lambda: Function(lambda t: math.nan), r"at t = 0.0 s returned nan: it must be a real number of newtons in"),
])
def test_bad_arguments_raise_one_line_naming_value_and_range(make, match):
    with pytest.raises(ValueError, match=match) as info:
        make()
    assert "\n" not in str(info.value)


def test_what_is_no_disturbance_is_refused():
    with pytest.raises(TypeError, match=r"disturbance = 5.0 must be .* \(a constant force F \[N\] is StepForce"):
        as_disturbance(5.0)
    with pytest.raises(TypeError, match="is random: draw a realisation with .sample"):
        BandLimitedForce(5.0, 2.0)(0.0)


def test_band_limited_force_is_reproducible_per_seed():
    d = BandLimitedForce(std=8.0, cutoff=2.0)
    t = np.arange(5000) * DT
    a, b = d.sample(np.random.default_rng(7))(t), d.sample(np.random.default_rng(7))(t)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, d.sample(np.random.default_rng(8))(t))
    fixed = BandLimitedForce(std=8.0, cutoff=2.0, seed=7)  # its own seed: the same whatever the generator
    np.testing.assert_array_equal(fixed.sample(np.random.default_rng(1))(t), fixed(t))


def test_band_limited_force_has_its_std_and_no_power_above_the_cutoff():
    """Invariants of the construction: the mean square over realisations is std^2, and a Hann-windowed
    spectrum holds next to nothing beyond the cutoff (only the window's leakage)."""
    std, cutoff, fs = 6.0, 2.0, 50.0
    d = BandLimitedForce(std, cutoff, components=32)
    t = np.arange(int(60.0 * fs)) / fs
    rng = np.random.default_rng(0)
    runs = np.array([d.sample(rng)(t) for _ in range(40)])
    assert np.sqrt(np.mean(runs**2)) / std == pytest.approx(1.0, abs=0.02)  # measured 1.0004
    power = np.abs(np.fft.rfft(runs * np.hanning(t.size), axis=1)) ** 2
    f = np.fft.rfftfreq(t.size, 1.0 / fs)
    above = power[:, f > cutoff + 4.0 / t[-1]].sum() / power.sum()  # 4 bins past the cutoff: the window's leakage
    assert above < 1e-6, f"{above:.2e} of the power lies above the cutoff"  # measured 3.5e-8
    assert all(d.sample(rng).frequencies.max() <= cutoff for _ in range(20))  # by construction
    below = power[:, (f > 0.1) & (f < 0.9 * cutoff)].sum() / power.sum()
    assert below > 0.8  # the band is filled, not one line


# ------------------------------------------------------------------ the environments
def test_info_reports_the_force_held_over_each_period():
    d = StepForce(0.0105, 30.0) + SineForce(5.0, 3.0)
    env = PAMPositionEnv(episode_seconds=0.05, disturbance=d)
    _, info = env.reset(seed=0)
    assert info["disturbance"] == 0.0  # none has acted yet
    seen = []
    for _ in range(env.episode_steps):
        info = env.step(np.array([1.0], dtype=np.float32))[4]
        seen.append(info["disturbance"])
    np.testing.assert_array_equal(seen, d(np.arange(env.episode_steps) * DT))  # sampled at each period's start
    _, info = env.reset(seed=0)  # time restarts at 0
    assert env.step(np.array([1.0], dtype=np.float32))[4]["disturbance"] == d(0.0)


def test_a_weight_sized_step_force_only_moves_the_mass_once_it_acts():
    params = PAMParams()
    lift = StepForce(0.2, params.mass * params.gravity + 20.0)  # more than the weight: lifts off at Patm
    env = PAMPositionEnv(params=params, episode_seconds=0.4, disturbance=lift)
    env.reset(seed=0)
    xs = [env.step(np.zeros(1, dtype=np.float32))[4]["x"] for _ in range(env.episode_steps)]
    assert max(xs[:200]) == 0.0 and xs[-1] > 1e-4  # on the lower stop until 0.2 s, lifted off after


def test_vector_env_gives_each_member_its_disturbance_as_the_scalar_env_does():
    disturbances = [None, StepForce(0.02, -15.0), SineForce(20.0, 4.0), BandLimitedForce(10.0, 5.0)]
    vec = PAMPositionVectorEnv(num_envs=4, episode_seconds=0.1, disturbance=disturbances)
    vec.reset(seed=10)
    actions = np.full((4, 1), 2.0, dtype=np.float32)
    steps = [vec.step(actions)[4] for _ in range(vec.episode_steps)]
    for i, d in enumerate(disturbances):
        env = PAMPositionEnv(episode_seconds=0.1, disturbance=d)
        env.reset(seed=10 + i)
        for info in steps:
            single = env.step(actions[i])[4]
            assert (single["x"], single["disturbance"]) == (info["x"][i], info["disturbance"][i])
    assert np.all(np.array([s["disturbance"][0] for s in steps]) == 0.0)


def test_random_force_draws_from_the_reset_seed():
    env = PAMPositionEnv(episode_seconds=0.3, disturbance=BandLimitedForce(10.0, 5.0))

    def forces(seed):
        env.reset(seed=seed)
        return [env.step(np.zeros(1, dtype=np.float32))[4]["disturbance"] for _ in range(env.episode_steps)]

    first = forces(3)
    assert forces(3) == first and forces(4) != first
    # drawn after everything else: the sensor noise (in the reset's observation) is that of the same seed without
    noisy = [PAMPositionEnv(episode_seconds=0.3, sensing=Sensing.bench(), disturbance=d)
             for d in (None, BandLimitedForce(10.0, 5.0))]
    assert noisy[0].reset(seed=3)[0].tolist() == noisy[1].reset(seed=3)[0].tolist()


def test_reset_option_replaces_the_default_and_is_checked():
    env = PAMPositionEnv(episode_seconds=0.01, disturbance=StepForce(0.0, 5.0))
    env.reset(seed=0, options={"disturbance": None})
    assert env.step(np.zeros(1, dtype=np.float32))[4]["disturbance"] == 0.0
    env.reset(seed=0, options={"disturbance": lambda t: -2.0})
    assert env.step(np.zeros(1, dtype=np.float32))[4]["disturbance"] == -2.0
    with pytest.raises(TypeError, match=r"options\['disturbance'\] = 'push' must be"):
        env.reset(seed=0, options={"disturbance": "push"})


def test_a_function_that_fails_mid_episode_raises_naming_t_and_changes_nothing():
    env = PAMPositionEnv(episode_seconds=1.0, disturbance=lambda t: 0.0 if t < 0.3 else math.inf)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"at t = 0.3 s returned inf: it must be a real number of newtons"):
        for _ in range(env.episode_steps):
            before = (env.sim.steps.copy(), env.sim.state.copy(), env.sim.obs.copy())
            env.step(np.array([1.0], dtype=np.float32))
    after = (env.sim.steps, env.sim.state, env.sim.obs)
    assert all(np.array_equal(a, b) for a, b in zip(before, after))  # evaluated ahead: it fails before 0.3 s


def test_recording_carries_the_force_and_loads_without_it(tmp_path):
    d = StepForce(0.05, 12.0)
    result = evaluate(PID(2.0, 6.0, 0.1), PAMPositionEnv(episode_seconds=0.1, disturbance=d), seed=0)
    rec = result.recording
    np.testing.assert_array_equal(rec.disturbance[:-1], d(rec.t[:-1]))  # index k: the force on [t_k, t_k+1)
    assert rec.disturbance[-1] == rec.disturbance[-2]
    assert Recording.load(rec.save(tmp_path / "d.npz")) == rec
    old = Recording(**{name: getattr(rec, name) for name in ("t", "reference", "position_measured", "velocity_measured",
                                                             "pressure_measured", "action", "action_applied")})
    loaded = Recording.load(old.save(tmp_path / "old.npz"))  # as a bench or an older pam-gym writes it
    assert loaded.disturbance is None and loaded == old


def test_identification_refuses_a_recording_made_under_a_force():
    from pam_gym.identification.data import read_tracks

    env = PAMPositionEnv(episode_seconds=0.05, disturbance=StepForce(0.02, 8.0))
    rec = evaluate(PID(2.0, 6.0, 0.1), env, seed=0).recording
    with pytest.raises(ValueError, match=r"recording 0 was recorded under an external force .* reaches 8 N"):
        read_tracks([rec], 0)
    assert len(read_tracks([evaluate(PID(2.0, 6.0, 0.1), PAMPositionEnv(episode_seconds=0.05), seed=0).recording],
                           0)) == 1  # a zero channel is no force


# ------------------------------------------------------------------ scenarios, the harness, the rollout
def _scenarios():
    base = dict(reference="sine", duration=0.6, params=PAMParams(mass=4.0))
    return [Scenario("none", **base),
            Scenario("push", **base, disturbance=StepForce(0.3, -25.0), seed=1),
            Scenario("random", **base, disturbance=BandLimitedForce(15.0, 4.0), seed=2)]


def test_scenario_checks_describes_and_carries_its_disturbance():
    with pytest.raises(TypeError, match=r"scenario 'x': disturbance = 3 must be"):
        Scenario("x", disturbance=3)
    s = _scenarios()[1]
    assert s.describe()["disturbance"] == "StepForce(time=0.3, force=-25.0)"
    assert "disturbance" not in _scenarios()[0].describe()  # as before disturbances existed
    env = s.make_env()
    env.reset(seed=0)
    infos = [env.step(np.zeros(1, dtype=np.float32))[4] for _ in range(env.episode_steps)]
    assert infos[299]["disturbance"] == 0.0 and infos[300]["disturbance"] == -25.0


def test_rollout_and_harness_agree_under_disturbances():
    """The batched harness (a member per scenario, each with its own disturbance) and the compiled
    rollout run the same trajectories: the same metrics to SUM_RTOL, the largest error bit for bit."""
    scenarios = _scenarios()
    _, results = run_scenarios(PID(2.0, 6.0, 0.1), scenarios)
    fast = rollout(PID(2.0, 6.0, 0.1), scenarios)
    for i, s in enumerate(scenarios):
        for name in METRIC_NAMES:
            np.testing.assert_allclose(fast[name][i], results[s.name].metrics[name], rtol=SUM_RTOL, err_msg=name)
        assert fast["max_error_mm"][i] == results[s.name].metrics["max_error_mm"]
    # and the disturbances did act: the pushed and shaken members track differently from the plain one
    assert len({round(float(v), 9) for v in fast["itae"]}) == 3


def test_sweep_and_tuning_cost_carry_the_scenarios_disturbance():
    """The sweep (harness and rollout paths) and the tuning cost judge a scenario with its force: each
    equals that scenario's plant run through the harness alone, and differs from it without."""
    hold = (0.04, 0.0, PAMParams().holding_pressure(0.04))  # at rest mid-stroke: the push is what moves it
    push = Scenario("push", Constant(0.04), duration=0.4, state=hold, disturbance=StepForce(0.1, -30.0))
    plants = [PAMParams(mass=4.0), PAMParams(mass=6.0)]
    alone = np.array([run_scenarios(PID(2.0, 6.0, 0.1), [dataclasses.replace(push, params=p)])[1]["push"]
                      .metrics["itae"] for p in plants])
    factory = {"PID": functools.partial(PID, 2.0, 6.0, 0.1)}
    np.testing.assert_allclose(run_sweep(factory, plants, push).metrics["PID"]["itae"], alone, rtol=SUM_RTOL)
    np.testing.assert_allclose(run_sweep(factory, plants, push, evaluator=rollout).metrics["PID"]["itae"], alone,
                               rtol=SUM_RTOL)
    unpushed = run_sweep(factory, plants, dataclasses.replace(push, disturbance=None)).metrics["PID"]["itae"]
    assert np.all(np.abs(unpushed / alone - 1.0) > 1e-3)
    problem = TuningProblem("PID", lambda x: PID(kp=x[:, 0], ki=x[:, 1], kd=x[:, 2]), ("kp", "ki", "kd"),
                            np.zeros(3), np.full(3, 20.0), [dataclasses.replace(push, params=plants[0])])
    cost = problem.cost_function()(np.array([[2.0, 6.0, 0.1], [3.0, 1.0, 0.0]]))
    assert cost[0] == pytest.approx(alone[0], rel=SUM_RTOL)
