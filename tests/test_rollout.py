"""The compiled closed-loop rollout against the harness path (the reference)."""

import numpy as np
import pytest

from controllers import PID, SMC
from controllers.pid_dnn import PIDDNN
from controllers.pid_dnn.data import ExcitationPolicy
from controllers.rollout import METRIC_NAMES, MODEL_RTOL, SUM_RTOL, rollout
from pam_gym.evaluation import Scenario, evaluate, run_scenarios
from pam_gym.physics.params import PAMParams
from pam_gym.task import Sensing
from pam_gym.signals.excitations import APRBS

# bit for bit: the trajectory's metrics; to SUM_RTOL: the sums the harness adds pairwise
EXACT = ("max_error_mm", "saturation_fraction")
DURATION = 1.5


def _members(preset):
    base = PAMParams.bench() if preset == "bench" else PAMParams()
    return [base.replace(mass=m) for m in (3.0, 5.0, 7.0, 4.2)]


def _harness(policy, env, seeds, options, warmup):
    return evaluate(policy, env, seed=seeds, options=options, warmup=warmup, metrics=METRIC_NAMES).metrics


def _compare(got, want, rtol):
    for name in METRIC_NAMES:
        if rtol == SUM_RTOL and name in EXACT:
            np.testing.assert_array_equal(got[name], want[name], err_msg=name)
        else:
            np.testing.assert_allclose(got[name], want[name], rtol=rtol, atol=0.0, err_msg=name)


def _policies(kind, compensate=False):
    """Two copies of a policy with per-member parameters (one for each path); the PID-DNN is the
    shipped variant tuned on the valve the env drives."""
    kp, ki, kd = np.array([2.0, 6.0, 1.0, 12.0]), np.array([6.0, 20.0, 1.0, 60.0]), np.array([0.1, 0.02, 0.3, 0.05])
    if kind == "pid":
        return [PID(kp=kp, ki=ki, kd=kd) for _ in range(2)]
    if kind == "pid-back-calculation":
        return [PID(kp=kp, ki=ki, kd=kd, anti_windup="back-calculation", derivative_filter=0.0) for _ in range(2)]
    if kind == "piddnn":
        variant = "compensated" if compensate else "default"
        return [PIDDNN.pretrained(variant, kp=kp, ki=ki, kd=kd, dnn_gain=np.array([1.0, 0.5, 1.0, 2.0]))
                for _ in range(2)]
    if kind == "smc":
        return [SMC(PAMParams.bench(mass=4.0), lam=20.0) for _ in range(2)]
    return [ExcitationPolicy(APRBS(DURATION, valve_limit=7.0, seed=3)) for _ in range(2)]


@pytest.mark.parametrize("preset", ["default", "bench"])
@pytest.mark.parametrize("compensate", [False, True])
@pytest.mark.parametrize("kind", ["pid", "pid-back-calculation", "piddnn", "smc", "excitation"])
def test_rollout_equals_the_harness(kind, preset, compensate):
    members = _members(preset)
    scenario = Scenario("s", "sine", members[0], duration=DURATION, compensate_deadband=compensate,
                        sensing=Sensing.bench() if preset == "bench" else Sensing.ideal())
    seeds = [11, 12, 13, 14]
    options = {"per_env": [{"reference": "sine"}, {"reference": "step"}, {"reference": "sine"},
                           {"reference": "sine", "state": (0.01, 0.0, 2e5)}]}
    harness_policy, compiled_policy = _policies(kind, compensate)
    env = scenario.make_env(members)
    want = _harness(harness_policy, env, seeds, options, 0.3)
    got = rollout(compiled_policy, scenario.make_env(members), seed=seeds, options=options, warmup=0.3)
    _compare(got, want, MODEL_RTOL if kind in ("piddnn", "smc") else SUM_RTOL)
    if kind.startswith("pid-") or kind == "pid":  # the policy's memory ends as the harness leaves it
        np.testing.assert_array_equal(compiled_policy.integral, harness_policy.integral)


def test_scenarios_take_their_own_seeds_warmups_and_start_states():
    bench = PAMParams.bench()
    scenarios = [Scenario("a", "sine", bench.replace(mass=3.0), seed=4, duration=DURATION, warmup=0.25,
                          sensing=Sensing.bench()),
                 Scenario("b", "step", bench.replace(mass=6.0), seed=9, duration=DURATION, warmup=0.0,
                          state=(0.02, 0.0, 2.5e5), sensing=Sensing.bench()),
                 Scenario("c", "sine", PAMParams(mass=5.0), seed=1, duration=DURATION, warmup=1.0015)]
    _, results = run_scenarios(PID(kp=3.0, ki=8.0, kd=0.1), scenarios)
    got = rollout(PID(kp=3.0, ki=8.0, kd=0.1), scenarios)
    want = {name: np.array([results[s.name].metrics[name] for s in scenarios]) for name in METRIC_NAMES}
    _compare(got, want, SUM_RTOL)


def test_open_loop_array_is_the_env_stepped_by_hand():
    env = Scenario("s", "sine", PAMParams.bench(), duration=0.6, sensing=Sensing.bench()).make_env(
        [PAMParams.bench()] * 2)
    steps = env.episode_steps
    commands = np.vstack([np.linspace(-7.0, 7.0, steps), 3.0 * np.sin(np.arange(steps) * 0.05)])
    got = rollout(commands, env, seed=5)
    env.reset(seed=5)
    errors, applied = [env.sim.ref[:, 0] - env.sim.state[:, 0]], []
    for k in range(steps):
        _, _, _, _, info = env.step(commands[:, k])
        errors.append(info["reference"] - info["x"])
        applied.append(info["action_applied"])
    error, applied = np.array(errors).T, np.array(applied + [applied[-1]]).T
    np.testing.assert_array_equal(got["max_error_mm"], 1e3 * np.abs(error).max(axis=1))
    np.testing.assert_array_equal(got["saturation_fraction"], np.mean(np.abs(applied) >= 6.28 - 1e-9, axis=1))
    t = np.arange(steps + 1) * env.dt
    np.testing.assert_allclose(got["iae"], 1e3 * np.trapezoid(np.abs(error), t, axis=1), rtol=SUM_RTOL)


def test_a_scalar_env_gives_the_harness_numbers():
    env = Scenario("s", "sine", PAMParams.bench(), duration=DURATION, sensing=Sensing.bench()).make_env()
    want = _harness(PID(kp=2.0, ki=6.0, kd=0.1), env, 3, None, 0.0)
    got = rollout(PID(kp=2.0, ki=6.0, kd=0.1), env, seed=3)
    _compare({k: v[0] for k, v in got.items()}, want, SUM_RTOL)


class _Mine(PID):
    pass


@pytest.mark.parametrize("policy", [_Mine(kp=1.0), object(), PIDDNN.pretrained(eta=1e-4)])
def test_policies_it_cannot_compile_are_refused(policy):
    env = Scenario("s", duration=0.1).make_env()
    with pytest.raises(TypeError, match="evaluate"):
        rollout(policy, env)


def test_a_wrapped_env_is_refused():
    from gymnasium.wrappers import RescaleAction

    env = RescaleAction(Scenario("s", duration=0.1).make_env(), -1.0, 1.0)
    with pytest.raises(TypeError, match="unwrapped"):
        rollout(PID(kp=1.0), env)


@pytest.mark.parametrize("kind", ["pid", "smc-filtered"])
def test_the_trace_is_the_harness_recording(kind):
    """``trace=True``: the error and the applied opening of every step, as the harness records them
    (bit for bit where the trajectory is: the PID; the SMC with its state estimate to MODEL_RTOL)."""
    scenarios = [Scenario(f"m{i}", "trapezoid", p, seed=i, duration=DURATION, sensing=Sensing.bench())
                 for i, p in enumerate(_members("bench")[:2])]
    make = (lambda: PID(kp=[2.0, 6.0], ki=[6.0, 1.0], kd=[0.1, 0.02])) if kind == "pid" else \
        (lambda: SMC(PAMParams.bench(), lam=[20.0, 40.0], filter_time=[0.01, 0.003]))
    traced = rollout(make(), scenarios, trace=True)
    _, results = run_scenarios(make(), scenarios)
    for i, s in enumerate(scenarios):
        rec = results[s.name].recording
        tol = 0.0 if kind == "pid" else MODEL_RTOL
        np.testing.assert_allclose(traced["error"][i], rec.tracking_error(), rtol=tol, atol=tol * 1e-3)
        np.testing.assert_allclose(traced["action_applied"][i], rec.action_applied, rtol=tol, atol=tol * 1e-2)
