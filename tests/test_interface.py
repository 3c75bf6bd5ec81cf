"""The PAM environment interface: the harness and the controllers need nothing else.

Independent truth: a minimal environment written here (a first-order lag from
valve opening to position, no simulator, no PAMParams) whose trajectory under a
known policy is computed in closed form in the test; Gymnasium's own
RescaleAction; a recording saved to disk and read back.
"""

from __future__ import annotations

import ast
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.wrappers import RescaleAction, TransformAction

import pam_gym  # noqa: F401  (registers PAMPosition-v0)
from controllers import PID, SMC
from pam_gym import PAMParams, PAMPositionEnv, PAMPositionVectorEnv, Sensing
from pam_gym.envs.interface import INFO_KEYS, PAMEnvironment, action_map, pam_interface
from pam_gym.task import OBSERVATION, action_space, observation_space
from pam_gym.evaluation import Scenario, evaluate, run_scenarios
from pam_gym.evaluation.harness import recording_metrics
from pam_gym.recording import Recording
from pam_gym.signals.references import Constant, Step

ROOT = Path(__file__).resolve().parents[1]


class LagEnv:
    """A toy muscle: x_{k+1} = x_k + dt * gain * u_k, no gym.Env, no simulator, no PAMParams.

    It implements only Gymnasium's reset/step/spaces and the PAM interface."""

    dt = 0.01
    episode_steps = 50
    num_members = 1
    stroke = 0.1
    valve_limit = 4.0
    compensate_deadband = False
    observation_layout = OBSERVATION
    observation_names = OBSERVATION.names
    has_true_state = False
    gain = 0.002  # m/s per mm^2

    def __init__(self) -> None:
        self.action_space = spaces.Box(-4.0, 4.0, (1,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (8,), np.float32)
        self.reference = Constant(0.03)

    def current_references(self):
        return (self.reference,)

    def describe(self):
        return {"source": "toy", "gain": self.gain}

    def _obs(self):
        si = np.zeros(8)
        si[OBSERVATION.index("position")] = self.x
        si[OBSERVATION.index("reference")] = 0.03
        si[OBSERVATION.index("error")] = 0.03 - self.x
        return (si / np.array(OBSERVATION.scales)).astype(np.float32)

    def _info(self, applied):
        return {"x": self.x, "v": 0.0, "p": 1e5, "reference": 0.03, "action_applied": applied, "t": self.k * self.dt,
                "disturbance": 0.0}  # it applies none

    def reset(self, *, seed=None, options=None):
        self.x, self.k = 0.0, 0
        return self._obs(), self._info(0.0)

    def step(self, action):
        u = float(np.clip(np.asarray(action, dtype=float).reshape(()), -4.0, 4.0))
        self.x += self.dt * self.gain * u
        self.k += 1
        return self._obs(), 0.0, False, self.k >= self.episode_steps, self._info(u)


class Proportional:
    """u = kp * e [mm^2 per mm], a policy with SB3's predict and nothing else."""

    def __init__(self, kp):
        self.kp = kp

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        e_mm = OBSERVATION.si(obs, "error") * 1e3
        return np.array([self.kp * e_mm], dtype=np.float32).reshape(np.shape(obs)[:-1] + (1,)), state


@pytest.mark.parametrize("compensate", [False, True])
def test_every_env_says_whether_it_jumps_the_dead_band(compensate):
    """``compensate_deadband`` is part of the interface: the scalar, vector and hardware env (as
    gym.make wraps it) name the option they were made with, so a controller can see its valve."""
    hardware = gym.make("PAMPositionHardware-v0", backend="emulated", episode_seconds=1.0,
                        compensate_deadband=compensate)
    for env in (PAMPositionEnv(compensate_deadband=compensate),
                PAMPositionVectorEnv(num_envs=2, compensate_deadband=compensate), hardware):
        assert pam_interface(env).compensate_deadband is compensate
    hardware.close()


def test_minimal_env_satisfies_the_interface():
    env = LagEnv()
    assert isinstance(env, PAMEnvironment)
    assert pam_interface(env) is env
    with pytest.raises(TypeError, match="lacks"):
        pam_interface(object())


def test_evaluate_runs_on_an_env_with_no_simulator_against_closed_form():
    """x_{k+1} = x_k + dt g sat(kp (r - x_k) 1e3): the recording must follow it exactly."""
    env = LagEnv()
    kp = 0.5
    result = evaluate(Proportional(kp), env, seed=0)
    rec = result.recording
    x = [0.0]
    for _ in range(env.episode_steps):
        u = float(np.float32(min(max(kp * (0.03 - np.float32(x[-1] / 0.1) * 0.1) * 1e3, -4.0), 4.0)))
        x.append(x[-1] + env.dt * env.gain * u)
    assert not rec.has_true_state and rec.position is None
    np.testing.assert_allclose(rec.position_measured, x, rtol=0, atol=1e-8)  # float32 observations
    assert rec.t[-1] == pytest.approx(0.5) and rec.num_samples == 51
    assert rec.metadata["environment"] == {"source": "toy", "gain": 0.002}
    # metrics come from the measured position when there is no true state
    e = (0.03 - rec.position_measured) * 1e3
    iae = float(np.sum(0.5 * (np.abs(e[1:]) + np.abs(e[:-1])) * np.diff(rec.t)))
    assert result.metrics["iae"] == pytest.approx(iae, rel=1e-12)
    assert result.metrics["saturation_fraction"] == pytest.approx(np.mean(np.abs(rec.action_applied) >= 4.0 - 1e-9))


def test_controllers_attach_through_the_interface_alone():
    env = LagEnv()
    pid = PID(1.0, 0.5, 0.0).attach(env)
    assert pid.dt == 0.01 and pid.valve_limit == 4.0
    result = evaluate(PID(1.0, 0.5, 0.0), env)
    assert np.max(np.abs(result.recording.action_applied)) <= 4.0


@pytest.mark.parametrize("shape", [(2,), (1, 2), (3, 1)])
def test_a_policy_of_the_wrong_shape_is_named(shape):
    class Wrong:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros(shape, dtype=np.float32), state

    with pytest.raises(ValueError, match=r"policy .* returned an action of shape .*the policy is at fault"):
        evaluate(Wrong(), LagEnv())


def test_warmup_past_the_episode_is_rejected_before_running():
    with pytest.raises(ValueError, match=r"warmup = 0.5 s is outside the allowed range \[0, 0.5\) s"):
        evaluate(Proportional(1.0), LagEnv(), warmup=0.5)
    with pytest.raises(ValueError, match="warmup"):
        run_scenarios(PID(1.0), [Scenario("s", duration=1.0, warmup=1.0)])


# ----------------------------------------------------------- action scaling
def test_pid_behind_rescale_action_scales_its_output():
    """The same PID behind RescaleAction(-1, 1) applies the same mm^2 (to float32 rounding)."""
    plain = evaluate(PID(2.0, 6.0, 0.1), gym.make("PAMPosition-v0", episode_seconds=1.0), seed=0)
    wrapped_env = RescaleAction(gym.make("PAMPosition-v0", episode_seconds=1.0), -1.0, 1.0)
    wrapped = evaluate(PID(2.0, 6.0, 0.1), wrapped_env, seed=0)
    np.testing.assert_allclose(wrapped.recording.action_applied, plain.recording.action_applied, atol=5e-5)
    np.testing.assert_allclose(wrapped.recording.action, plain.recording.action, atol=5e-5)
    np.testing.assert_allclose(wrapped.recording.position, plain.recording.position, atol=1e-6)
    # and the policy's raw output really is in [-1, 1]
    constant = RescaleAction(gym.make("PAMPosition-v0", reference="constant"), -1.0, 1.0)
    pid = PID(50.0).attach(constant)
    obs, _ = constant.reset(seed=0)
    assert float(pid.predict(obs)[0][0]) == pytest.approx(1.0)  # saturated at +6.28 mm^2 -> +1


def test_rescale_to_an_offset_range_and_on_the_vector_env():
    env = RescaleAction(gym.make("PAMPosition-v0"), 0.0, 10.0)  # 0 V .. 10 V style
    m = action_map(env)
    assert m.to_outer(np.array([-6.28, 0.0, 6.28])) == pytest.approx([0.0, 5.0, 10.0], abs=1e-5)
    from gymnasium.wrappers.vector import RescaleAction as VectorRescale
    venv = VectorRescale(PAMPositionVectorEnv(num_envs=2), -1.0, 1.0)
    assert action_map(venv).to_outer(np.array([6.28])) == pytest.approx([1.0], abs=1e-6)


def test_an_unknown_action_wrapper_is_refused():
    env = TransformAction(gym.make("PAMPosition-v0"), lambda a: a * 3.0, spaces.Box(-2.0, 2.0, (1,), np.float32))
    with pytest.raises(TypeError, match="TransformAction changes the action space"):
        PID(1.0).attach(env)
    with pytest.raises(TypeError, match="TransformAction"):
        evaluate(PID(1.0), env)


# --------------------------------------------------------------- recordings
def test_a_saved_recording_reloads_bit_for_bit_and_gives_the_same_metrics(tmp_path):
    params = PAMParams.bench()
    env = PAMPositionEnv(params=params, sensing=Sensing.bench(), reference=Step(final=0.05, time=0.5),
                         episode_seconds=3.0)
    result = evaluate(SMC(PAMParams()), env, seed=7, warmup=0.2, policy_name="SMC")
    path = result.recording.save(tmp_path / "episode.npz")
    loaded = Recording.load(path)
    assert loaded == result.recording
    for name in ("t", "position", "pressure_measured", "action", "action_applied"):
        assert getattr(loaded, name).tobytes() == getattr(result.recording, name).tobytes()
    assert _same(recording_metrics(loaded), result.metrics)
    meta = loaded.metadata
    assert meta["policy"] == "SMC" and meta["seed"] == 7 and meta["warmup"] == 0.2
    assert meta["environment"]["params"] == params.to_dict()
    assert PAMParams.from_dict(meta["environment"]["params"]) == params
    assert {"rise_time", "settling_time", "overshoot_percent"} <= set(result.metrics)


def _same(a: dict, b: dict) -> bool:
    """Equal dicts of metrics, bit for bit, NaN equal to NaN (a settling time never reached)."""
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)


def test_run_scenarios_records_each_scenario(tmp_path):
    scenarios = [Scenario("a", "sine", duration=1.0, seed=1), Scenario("b", "step", PAMParams(mass=3.0), duration=1.0)]
    _, results = run_scenarios(PID(2.0, 6.0, 0.1), scenarios, name="pid")
    for s in scenarios:
        rec = results[s.name].recording
        assert rec.num_members == 1 and rec.metadata["scenario"]["name"] == s.name
        again = Recording.load(rec.save(tmp_path / f"{s.name}.npz"))
        assert _same(recording_metrics(again), results[s.name].metrics)
    assert results["b"].recording.metadata["scenario"]["params_changed"] == {"mass": 3.0}


def test_same_seed_same_recording_bytes(tmp_path):
    def once(name):
        env = PAMPositionEnv(params=PAMParams.bench(), sensing=Sensing.bench(), episode_seconds=0.5)
        return evaluate(PID(2.0, 6.0, 0.1), env, seed=3).recording.save(tmp_path / name).read_bytes()

    assert once("a.npz") == once("b.npz")


def test_info_keys_are_the_documented_ones():
    env = PAMPositionEnv(episode_seconds=0.1)
    _, info = env.reset(seed=0)
    assert set(INFO_KEYS) <= set(info)
    _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert set(INFO_KEYS) <= set(info)


# --------------------------------------------------------------- controllers
@pytest.mark.parametrize("policy", [PID(2.0, 6.0, 0.1), SMC(PAMParams())], ids=["pid", "smc"])
def test_controllers_refuse_non_finite_observations_and_keep_their_memory(policy):
    env = PAMPositionEnv(episode_seconds=0.2)
    policy.attach(env)
    obs, _ = env.reset(seed=0)
    policy.reset()
    first = policy.predict(obs)[0]
    bad = obs.copy()
    bad[OBSERVATION.index("position")] = np.nan
    with pytest.raises(ValueError, match="'position' = nan is not finite"):
        policy.predict(bad)
    # the NaN left no trace: the same history gives the same next output as a fresh run
    fresh = type(policy)(**({"kp": 2.0, "ki": 6.0, "kd": 0.1} if isinstance(policy, PID) else {})).attach(env)
    fresh.predict(obs)
    assert policy.predict(obs)[0] == fresh.predict(obs)[0]
    assert np.isfinite(first).all()


# ------------------------------------------------------------------ layering
def _imports(path: Path) -> list[tuple[str, list[str]]]:
    """(module, names) of every import in a file, at any depth (lazy imports included)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(alias.name, []) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.append((node.module, [alias.name for alias in node.names]))
    return out


def test_no_module_imports_another_modules_private_names():
    for package in ("pam_gym", "controllers", "pam_experiment", "pam_gym_cli"):
        for path in (ROOT / package).rglob("*.py"):
            for module, names in _imports(path):
                private = [n for n in names if n.startswith("_") and not n.startswith("__")]
                assert not private, f"{path} imports private {private} from {module}"
                assert not any(part.startswith("_") and part != "__future__" for part in module.split(".")), \
                    f"{path} imports the private module {module}"


def test_no_module_reads_private_attributes_of_other_objects():
    """``obj._name`` only on ``self`` or ``cls``: another class's internals are not an interface
    (``os._exit`` is the documented exit without clean-up, not an internal)."""
    for package in ("pam_gym", "controllers", "pam_experiment", "pam_gym_cli"):
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                        and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))
                        and ast.unparse(node) != "os._exit"):
                    raise AssertionError(f"{path}:{node.lineno} reads {ast.unparse(node)}")


def test_the_harness_reads_no_simulator_internals():
    text = (ROOT / "pam_gym" / "evaluation" / "harness.py").read_text()
    evaluate_source = text[text.index("def evaluate("):text.index("def _json_seed")]
    for internal in (".sim", ".params", ".plants", "unwrapped"):
        assert internal not in evaluate_source, internal


def test_stroke_and_valve_limit_follow_the_plant():
    short = PAMParams(max_valve_area=4e-6, stroke=0.08)
    env = PAMPositionVectorEnv(num_envs=2, params=[PAMParams(), short])  # "sine" scaled to each stroke
    env.reset(seed=0)
    assert [r.bounds()[1] for r in env.current_references()] == pytest.approx([0.08, 0.064])
    np.testing.assert_array_equal(env.valve_limit, [6.28, 4.0])
    np.testing.assert_array_equal(env.stroke, [0.1, 0.08])
    scalar = PAMPositionEnv(params=PAMParams(max_valve_area=5e-6))
    assert scalar.valve_limit == pytest.approx(5.0) and math.isclose(scalar.stroke, 0.1)
    assert observation_space(PAMParams()).shape == (8,) and action_space(5e-6).high[0] == np.float32(5.0)


def test_huge_finite_observations_are_not_mistaken_for_non_finite():
    """The finite check sums the batch; a sum that overflows must not be read as a NaN."""
    pid = PID(1.0, dt=1e-3)
    obs = np.zeros((2, 8))
    obs[:, OBSERVATION.index("reference")] = 1e308  # the sum overflows to inf, every value is finite
    assert np.all(np.isfinite(pid.predict(obs)[0]))
