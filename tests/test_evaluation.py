"""The harness: batch = scalar, metrics reproducible from the trajectory, tables, SB3 models as policies."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from controllers import PID, SMC
from pam_gym import PAMParams, PAMPositionEnv, PAMPositionVectorEnv, Sensing
from pam_gym.evaluation import ResultsTable, Scenario, evaluate, run_scenarios
from pam_gym.signals.references import Step

SCENARIOS = [
    Scenario("sine", "sine", duration=4.0),
    Scenario("sine heavy noisy", "sine", params=PAMParams(mass=6.5), sensing=Sensing(0, 1e-5, 300.0),
             duration=4.0, seed=3),
    Scenario("step lagged", Step(final=0.04, time=0.5), params=PAMParams(valve_time_constant=0.003,
                                                                          valve_deadband=0.03), duration=4.0),
]


@pytest.mark.parametrize("policy", [PID(2.0, 1.0, 0.05), SMC(PAMParams())], ids=["pid", "smc"])
def test_batched_scenarios_equal_one_by_one(policy):
    batched, rb = run_scenarios(policy, SCENARIOS, name="p")
    single, rs = run_scenarios(policy, SCENARIOS, name="p", batch=False)
    for s in SCENARIOS:
        for key in ("position", "pressure", "action_applied"):
            np.testing.assert_allclose(getattr(rb[s.name].recording, key), getattr(rs[s.name].recording, key),
                                       rtol=1e-9, atol=1e-12)
        for key, value in rs[s.name].metrics.items():
            assert rb[s.name].metrics[key] == pytest.approx(value, rel=1e-9, abs=1e-12, nan_ok=True), key
    assert len(batched.rows) == len(single.rows) == 3


def test_metrics_are_reproducible_from_the_recorded_trajectory():
    _, results = run_scenarios(PID(2.0, 1.0, 0.05), [Scenario("sine", "sine", duration=3.0, warmup=0.5)])
    r = results["sine"]
    rec = r.recording
    t, e = rec.t, (rec.reference - rec.position) * 1e3  # mm
    keep = t >= 0.5
    tk, ek = t[keep], e[keep]

    def trap(y, x):
        return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))

    assert r.metrics["iae"] == pytest.approx(trap(np.abs(ek), tk), rel=1e-9)
    assert r.metrics["ise"] == pytest.approx(trap(ek**2, tk), rel=1e-9)
    assert r.metrics["itae"] == pytest.approx(trap(tk * np.abs(ek), tk), rel=1e-9)
    assert r.metrics["max_error_mm"] == pytest.approx(np.max(np.abs(ek)), rel=1e-12)
    assert r.metrics["rms_error_mm"] == pytest.approx(np.sqrt(trap(ek**2, tk) / 2.5), rel=1e-9)
    assert r.metrics["max_error_percent_stroke"] == pytest.approx(r.metrics["max_error_mm"] / 100 * 100, rel=1e-12)
    assert rec.t.shape == rec.position.shape == rec.action.shape == rec.velocity_measured.shape == (3001,)


def test_step_metrics_on_a_step_reference():
    scenario = Scenario("step", Step(final=0.05, time=0.5), duration=5.0, settle_band=0.001)
    _, results = run_scenarios(SMC(PAMParams()), [scenario])
    m = results["step"].metrics
    assert 0.0 < m["rise_time"] < 1.0  # 10-90 % of 50 mm; the fastest full-opening rise is about 0.3 s
    assert m["rise_time"] < m["settling_time"] < 4.5
    assert m["overshoot_percent"] < 10.0


def test_results_table_prints_saves_and_compares(tmp_path):
    table = ResultsTable()
    for policy in (PID(2.0, 1.0, 0.05), PID.paper_table2()):
        t, _ = run_scenarios(policy, SCENARIOS[:1], name="table2" if policy.kp[0] > 5 else "hand")
        table.extend(t)
    text = table.format()
    assert "itae [mm s^2]" in text and "hand" in text and "table2" in text
    csv_text = table.to_csv(tmp_path / "r.csv")
    assert csv_text.splitlines()[0].startswith("policy,scenario,itae")
    loaded = ResultsTable.from_json(table.to_json(tmp_path / "r.json"))
    assert loaded.rows == ResultsTable.load(tmp_path / "r.json").rows == table.rows
    assert json.loads((tmp_path / "r.json").read_text())["units"]["itae"] == "mm s^2"
    ratios = table.relative_to("hand")
    assert ratios[("hand", "sine")] == 1.0
    assert ratios[("table2", "sine")] == pytest.approx(table.metric("table2", "sine", "itae")
                                                       / table.metric("hand", "sine", "itae"))


def test_duplicate_scenario_names_are_refused():
    with pytest.raises(ValueError, match="unique"):
        run_scenarios(PID(1.0), [Scenario("a"), Scenario("a")])


def test_stable_baselines3_model_is_a_policy_as_it_is():
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    env = gym.make("PAMPosition-v0", episode_seconds=0.2)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(64)
    scalar = evaluate(model, gym.make("PAMPosition-v0", episode_seconds=0.2), seed=1)
    vector = evaluate(model, PAMPositionVectorEnv(num_envs=3, episode_seconds=0.2), seed=1)
    assert np.all(np.isfinite(scalar.recording.position)) and scalar.metrics["iae"] >= 0
    assert vector.recording.position.shape == (3, 201)
    # deterministic predict: sub-environment 0 of the vector env (seed 1) is the scalar env (seed 1)
    np.testing.assert_allclose(vector.recording.position[0], scalar.recording.position, rtol=1e-6, atol=1e-9)


def test_evaluate_refuses_an_episode_that_ends_early():
    class Stopper(gym.Wrapper):
        def step(self, action):
            obs, r, term, trunc, info = self.env.step(action)
            return obs, r, True, trunc, info

    with pytest.raises(RuntimeError, match="ended early"):
        evaluate(PID(1.0), Stopper(PAMPositionEnv(episode_seconds=0.1)), seed=0)


def test_classical_comparison_runs_every_policy_on_every_scenario(tmp_path, capsys):
    from pam_experiment.comparison import PLANTS, comparison_scenarios, run_comparison

    table = run_comparison(duration=0.5, output=tmp_path / "cmp")
    assert len(table.rows) == 3 * sum(len(comparison_scenarios(plant)) for plant in PLANTS) == 30
    assert {r["scenario"] for r in table.rows} >= {"sine, bench", "trapezoid, printed model"}
    assert (tmp_path / "cmp.csv").exists() and (tmp_path / "cmp.json").exists()
    assert "PID Table 2" in capsys.readouterr().out


@pytest.mark.parametrize("fields, message", [
    ({"params": PAMParams(mass=0.01)}, r"scenario 'bad': physics_dt = 0.001 s is too long"),
    ({"duration": 0.0}, r"duration = 0.0 s is outside the allowed range \[dt = 0.001, inf\) s"),
    ({"dt": 0.0}, r"dt = 0.0 s is outside the allowed range \(0, 1\] s"),
    ({"dt": 2.0}, r"dt = 2.0 s is outside the allowed range \(0, 1\] s"),
    ({"warmup": 20.0}, r"warmup = 20.0 s is outside the allowed range \[0, duration = 20\) s"),
    ({"reference": "sinus"}, r"scenario 'bad': unknown reference 'sinus'"),
    ({"reference": Step(final=0.2)}, r"outside the stroke \[0, 100\] mm"),
    ({"seed": -1}, r"seed = -1 is outside the allowed range \[0, inf\)"),
    ({"settle_band": 0.0}, r"settle_band = 0.0 m is outside the allowed range \(0, inf\) m"),
    ({"state": (0.2, 0.0, 2e5)}, r"state x = 0.2 m is outside the stroke \[0, 0.1\] m"),
    ({"state": (0.05, float("nan"), 2e5)}, r"state v = nan m/s is outside the allowed range \[-10, 10\] m/s"),
    ({"state": (0.05, 0.0, 7e5)}, r"state P = 700000.0 Pa is outside the allowed range \[50500, 600000\] Pa absolute"),
    ({"state": (0.05, 0.0)}, r"state = \(0.05, 0.0\) must be \(x \[m\], v \[m/s\], P \[Pa abs\]\)"),
])
def test_a_scenario_checks_its_fields_when_made(fields, message):
    with pytest.raises(ValueError, match=message) as caught:
        Scenario("bad", **fields)
    assert "\n" not in str(caught.value)


def test_a_scenario_builds_its_env():
    """The harness, the tuning and the sweep run the env the scenario makes: its plant, sensing, period,
    duration, reference and dead-band compensation."""
    s = Scenario("s", "step", PAMParams(mass=4.0, valve_deadband=0.08), duration=0.3, dt=0.002,
                 compensate_deadband=True, sensing=Sensing(2, 1e-5, 500.0))
    env = s.make_env()
    assert isinstance(env, PAMPositionEnv)
    described = env.describe()
    assert described["params"] == s.params.to_dict() and described["dt"] == 0.002
    assert described["episode_seconds"] == 0.3 and described["compensate_deadband"] is True
    assert described["sensing"] == s.sensing.to_dict() == s.describe()["sensing"]
    assert described["default_references"][0].startswith("Step(")
    plants = [PAMParams(mass=3.0), PAMParams(mass=7.0)]
    vector = s.make_env(plants, dt=0.004)
    assert isinstance(vector, PAMPositionVectorEnv) and vector.num_envs == 2 and vector.dt == 0.004
    assert [p["mass"] for p in vector.describe()["params"]] == [3.0, 7.0] and vector.compensate_deadband
    assert vector.describe()["sensing"] == [s.sensing.to_dict()] * 2  # the scenario's for every plant, in periods
    with pytest.raises(TypeError, match="scenario 'x': sensing = 1 must be a pam_gym.Sensing"):
        Scenario("x", sensing=1)
    # the same episode as the env written out by hand
    by_hand = PAMPositionEnv(params=s.params, dt=0.002, episode_seconds=0.3, reference="step",
                             compensate_deadband=True, sensing=Sensing(2, 1e-5, 500.0))
    a = evaluate(PID(2.0, 1.0, 0.05), env, seed=2).recording
    b = evaluate(PID(2.0, 1.0, 0.05), by_hand, seed=2).recording
    assert np.array_equal(a.position, b.position) and np.array_equal(a.action_applied, b.action_applied)
