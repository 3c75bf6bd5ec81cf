"""``pam-gym bench``: the protocol's disjoint sets, the statistics and verdicts, the cases apart, determinism,
the fair tuning, the linear ablation and the SMC's state estimate, RL handling (a tiny protocol throughout)."""

from __future__ import annotations

import json
import math
import sys
import types
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from pam_experiment import results as tables
from pam_experiment.runner import PolicyBank, evaluate_entries, run_benchmark
from pam_experiment.suite import (FIRST_JUDGED_SEED, JUDGED_MASSES, JUDGED_SIGNALS, PLANTS, TUNING, apart_cases,
                                  judged_cases, rl_entry, scored_window, tuning_scenarios)
from pam_experiment.tuning import SHIPPED_DIR, TUNED_CONTROLLERS, FairTuning, TunedSet, retune, smc_factory
from pam_gym_cli.main import main

PNG = b"\x89PNG\r\n\x1a\n"
TINY = {"quick": True, "episodes": 2, "duration": 3.0, "include_rl": False, "progress": False}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """The benchmark on a tiny protocol (3 s episodes, 2 a case, one judged mass), with figures."""
    folder = tmp_path_factory.mktemp("bench")
    run = run_benchmark(folder, figures=True, **TINY)
    return run, folder, json.loads((folder / "bench.json").read_text())


def test_bench_json_states_disjoint_tuning_and_judged_sets(tiny_run):
    _, _, doc = tiny_run
    tuning, judged = doc["protocol"]["tuning"], doc["protocol"]["judged"]
    for key in ("masses_kg", "references", "seeds"):
        assert tuning[key] and judged[key], key
    assert not set(tuning["masses_kg"]) & set(judged["masses_kg"])
    assert not set(tuning["seeds"]) & set(judged["seeds"])
    tuning_refs = {r for refs in tuning["references"].values() for r in refs}
    assert tuning_refs and not tuning_refs & set(judged["references"])
    assert tuning["plant_variations"].startswith("none") and judged["plant_variations"]
    # the full protocol's constants too (building its 200 episodes is left to pam-gym bench)
    assert not set(TUNING["masses"]) & set(JUDGED_MASSES) and min(TUNING["seeds"]) < FIRST_JUDGED_SEED
    # every judged episode has its own seed, plant and (random) reference
    cases = judged_cases(episodes=3, duration=3.0, masses=(5.5,))
    random_bench = next(c for c in cases if c.name == "random, bench, 5.5 kg").episodes
    assert len({s.seed for s in random_bench}) == 3 and len({repr(s.reference) for s in random_bench}) == 3
    assert len({s.params.damping for s in random_bench}) == 3


def test_periodic_references_are_scored_over_whole_periods():
    sine, trapezoid = JUDGED_SIGNALS["sine"], JUDGED_SIGNALS["trapezoid"]
    assert scored_window(sine, 35.0) == (pytest.approx(2.0), True)  # one 33 s period
    warmup, whole = scored_window(trapezoid, 40.0)  # two 16.5 s periods end at 40 s
    assert whole and warmup == pytest.approx(40.0 - 33.0)
    assert scored_window(sine, 10.0) == (2.0, False)  # no whole period fits


def test_t_interval_and_paired_verdicts_match_scipy():
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 0.5, 10)
    mean, low, high = tables.t_interval(x)
    expected = stats.t.interval(0.95, 9, loc=np.mean(x), scale=stats.sem(x))
    assert mean == pytest.approx(np.mean(x), rel=1e-14)
    assert (low, high) == pytest.approx(expected, rel=1e-12)
    assert tables.t_interval([1.0])[1:] == (-math.inf, math.inf)
    # paired: A = B - 1 + small noise holds; B - A fails; noise only ties
    b = rng.normal(10.0, 2.0, 8)
    rows = []
    for k, (a_val, b_val, c_val) in enumerate(zip(b - 1.0 + rng.normal(0, 0.1, 8), b, b + rng.normal(0, 1.0, 8))):
        rows += [{"case": "c", "kind": "judged", "policy": p, "seed": k, "itae": v, "saturation_fraction": 0.0}
                 for p, v in (("A", a_val), ("B", b_val), ("C", c_val))]
    kinds = {"c": "judged"}
    found = {(c["a"], c["b"]): c for c in tables.paired_comparisons(rows, kinds, [("A", "B"), ("B", "A"), ("C", "B")],
                                                                     metrics=("itae",))}
    assert found[("A", "B")]["verdict"] == "holds" and found[("B", "A")]["verdict"] == "fails"
    assert found[("C", "B")]["verdict"] == "tie"
    d = [r["itae"] for r in rows if r["policy"] == "A"]
    d = np.array(d) - np.array([r["itae"] for r in rows if r["policy"] == "B"])
    lo, hi = stats.t.interval(0.95, len(d) - 1, loc=d.mean(), scale=stats.sem(d))
    assert (found[("A", "B")]["low"], found[("A", "B")]["high"]) == pytest.approx((lo, hi), rel=1e-12)
    assert tables.verdict(-2.0, -1.0) == "holds" and tables.verdict(1.0, 2.0) == "fails"
    assert tables.verdict(-1.0, 1.0) == "tie"


def _rows(case, kind, values, saturation=0.0, saturating=None):
    """Four episodes of each policy (``saturating``: only that one at ``saturation``, the others at 0)."""
    return [{"case": case, "kind": kind, "policy": p, "seed": k, "itae": v + 0.01 * k * (j + 1), "ise": v, "iae": v,
             "saturation_fraction": saturation if saturating in (None, p) else 0.0}
            for j, (p, v) in enumerate(values.items()) for k in range(4)]


def test_the_ordering_holds_fails_or_ties_and_cases_apart_are_not_counted():
    order = {"PID-DNN": 1.0, "SMC": 2.0, "PSO-PID": 3.0}
    rows = (_rows("holds", "judged", order) + _rows("fails", "judged", {**order, "PID-DNN": 2.5})
            + _rows("oracle case", "oracle", {**order, "SMC": 0.1}) + _rows("stress", "infeasible", order)
            + _rows("all saturate", "judged", order, saturation=0.5)
            + _rows("one saturates", "judged", order, saturation=0.9, saturating="SMC"))
    kinds = tables.case_kinds(rows, list(order))
    assert kinds == {"holds": "judged", "fails": "judged", "oracle case": "oracle", "stress": "infeasible",
                     "all saturate": "saturated", "one saturates": "judged"}
    verdicts = {v["case"]: v for v in tables.ordering_verdicts(rows, kinds)}
    assert verdicts["holds"]["itae"]["verdict"] == "holds" and verdicts["fails"]["itae"]["verdict"] == "fails"
    # ISE and IAE are equal over the episodes of a pair (zero spread): a point interval at the difference
    assert verdicts["holds"]["ise"]["verdict"] == "holds"
    tie_rows = _rows("tie", "judged", order)
    for r in tie_rows:  # the SMC's episodes straddle the PID-DNN's
        if r["policy"] == "SMC":
            r["itae"] = 1.0 + (0.5 if r["seed"] % 2 else -0.5)
    tie_kinds = tables.case_kinds(tie_rows, list(order))
    assert tables.ordering_verdicts(tie_rows, tie_kinds)[0]["itae"]["verdict"] == "tie"
    counted = tables.verdict_counts([{"kind": v["kind"], "verdict": v["itae"]["verdict"]} for v in verdicts.values()])
    assert counted == {"holds": 2, "fails": 1, "tie": 0}  # oracle, infeasible and saturated left out
    assert "[oracle, not counted]" in tables.format_ordering(list(verdicts.values()))


def test_step_response_measures_the_peak_and_the_recovery():
    from pam_experiment.runner import step_response

    t = np.arange(0.0, 10.0, 1e-3)
    error = np.where(t >= 2.0, 4e-3 * np.exp(-(t - 2.0) / 0.5), 0.0)  # 4 mm, decaying with 0.5 s
    peak, recovery = step_response(t, error, 2.0, 8.0)
    assert peak == pytest.approx(4.0, rel=1e-9)
    assert recovery == pytest.approx(0.5 * math.log(4.0), abs=2e-3)  # |e| < 1 mm from 0.5 ln 4 s on
    assert math.isnan(step_response(t, np.full_like(t, 2e-3), 2.0, 8.0)[1])


def test_tiny_run_writes_statistics_verdicts_report_and_figures(tiny_run):
    run, folder, doc = tiny_run
    labels = [p["label"] for p in doc["policies"]]
    assert labels == ["PSO-PID", "PID+LinFF", "SMC", "PID-DNN", "DNN off", "PID (Table 2)"]
    assert doc["absent"]["RL"].startswith("not requested")
    n_cases = len(doc["case_kinds"])
    assert len(doc["rows"]) == len(labels) * n_cases * 2
    assert doc["case_kinds"]["stress, bench, 5.5 kg"] == "infeasible"
    assert doc["case_kinds"]["sine, default, 5 kg (oracle)"] == "oracle"
    # every statistic is the rows' own mean, interval and worst; every verdict has an interval
    rows = doc["rows"]
    for s in doc["statistics"]:
        values = [r["itae"] for r in rows if r["case"] == s["case"] and r["policy"] == s["policy"]]
        assert s["itae"]["mean"] == pytest.approx(np.mean(values), rel=1e-12)
        assert s["itae"]["worst"] == max(values) and s["itae"]["n"] == 2
    assert all(c["low"] is not None and c["high"] is not None for c in doc["comparisons"])
    assert {v["case"] for v in doc["ordering"]} == set(doc["case_kinds"])
    text = (folder / "table.txt").read_text()
    assert max(len(line) for line in text.splitlines()) <= 105
    assert "[infeasible: reported apart]" in text and "tie within the interval" in text
    # the paper's measures: max error in % of stroke per reference, settling after each ramp's end
    measures = doc["paper_measures"]
    assert set(measures["max_error_percent_stroke"]) >= {"sine, bench", "trapezoid, default"}
    assert "trapezoid, bench, 5.5 kg" in measures["settling_after_ramp_s"]
    push, release = measures["disturbance_rejection"]["step push, bench, 5.5 kg"]["PID-DNN"].values()
    assert push["peak_mm"]["mean"] > 0.0 and release["peak_mm"]["mean"] > 0.0
    assert doc["case_kinds"]["rehabilitation, bench, 5.5 kg"] == "judged"
    rehab = next(c for c in doc["protocol"]["judged"]["cases"] if c["case"].startswith("rehabilitation"))
    assert len(rehab["disturbances"]) == 2  # a random push and pull of its own per episode
    report = (folder / "report.md").read_text()
    for figure in sorted((folder / "figures").glob("*.png")):
        assert figure.read_bytes()[:8] == PNG and f"figures/{figure.name}" in report
    assert {"itae_intervals.png", "paired_differences.png", "fig11_tracking_errors.png"} <= {
        f.name for f in (folder / "figures").glob("*.png")}
    assert "Budgets" in report and "The paper's ordering, tested" in report


def test_the_same_seed_gives_the_same_bench_json_bytes(tiny_run, tmp_path):
    _, folder, _ = tiny_run
    run_benchmark(tmp_path, figures=False, **TINY)
    assert (tmp_path / "bench.json").read_bytes() == (folder / "bench.json").read_bytes()


def test_the_harness_gives_the_rollouts_rows(tiny_run):
    """A compiled contestant's rows (the rollout) against the same contestant through the harness."""
    run, _, _ = tiny_run
    cases = [c for c in run.cases if c.plant == "bench"][:2]
    entry = run.entries[0]

    class Opaque:  # the same PID, hidden from the rollout
        def __init__(self, plant):
            self.pid = entry.build(plant)

        def __getattr__(self, name):
            return getattr(self.pid, name)

    rolled, _ = evaluate_entries([entry], cases)
    through, _ = evaluate_entries([replace(entry, build=Opaque)], cases)
    for a, b in zip(rolled, through):
        assert (a["case"], a["seed"]) == (b["case"], b["seed"])
        assert a["itae"] == pytest.approx(b["itae"], rel=1e-12) and a["max_error_mm"] == b["max_error_mm"]


def test_every_controller_is_tuned_with_one_budget_and_one_cost_on_the_tuning_set():
    fair = FairTuning()
    tuned = TunedSet()
    for plant in PLANTS:
        described = [fair.problem(c, plant, tuned.network(), tuned.linear()).describe() for c in TUNED_CONTROLLERS]
        common = [{k: v for k, v in d.items() if k not in ("controller", "parameters")} for d in described]
        assert all(c == common[0] for c in common)
        assert common[0]["saturation_weight"] > 0 and common[0]["chattering_weight"] > 0
        assert [s["name"] for s in common[0]["scenarios"]] == [s.name for s in tuning_scenarios(plant)]
        docs = [tuned.documents[(c, plant)] for c in TUNED_CONTROLLERS]  # the shipped files agree
        assert len({(d["tuning"]["swarm_size"], d["tuning"]["iterations"], d["tuning"]["seed"]) for d in docs}) == 1
        problems = [{k: v for k, v in d["problem"].items() if k not in ("controller", "parameters")} for d in docs]
        assert all(p == common[0] for p in problems)


def test_retune_writes_files_the_benchmark_reads(tmp_path):
    fair = FairTuning(swarm_size=2, iterations=1, duration=0.2)
    tuned = retune(tmp_path / "tuned", fair, train_network=False)
    for plant in PLANTS:
        for controller in TUNED_CONTROLLERS:
            record = tuned.documents[(controller, plant)]["tuning"]
            assert (record["swarm_size"], record["iterations"], record["nfev"]) == (2, 1, 4)
        assert tuned.smc(plant).filter_time > 0 and tuned.pid_linear(plant).network.weights.shape == (5,)
    assert tuned.manifest()["plant_steps"]["SMC bench"] == 4 * 6 * 200


def test_batched_smc_with_its_state_estimate_acts_as_one_smc_each():
    from controllers import SMC
    from pam_gym import Sensing
    from pam_gym.envs import PAMPositionVectorEnv

    x = np.array([[30.0, 5.0, 2.0, 30.0, 0.0], [10.0, 1.0, 0.5, 50.0, 0.01], [100.0, 20.0, 10.0, 5.0, 0.003]])
    env = PAMPositionVectorEnv(num_envs=3, params=PLANTS["bench"], sensing=Sensing.bench(), episode_seconds=0.2,
                               reference="sine")
    obs, _ = env.reset(seed=0)
    batched = smc_factory(PLANTS["bench"])(x).attach(env)
    singles = [SMC(PLANTS["bench"], lam=r[0], gain=r[1], boundary_layer=r[2], reaching_rate=r[3],
                   filter_time=r[4]).attach(env) for r in x]
    for _ in range(200):
        action, _ = batched.predict(obs)
        alone = np.concatenate([s.predict(obs[i])[0] for i, s in enumerate(singles)])
        assert np.array_equal(action.ravel(), alone)
        obs, *_ = env.step(action)
    with pytest.raises(ValueError, match="boundary_layer = -1.0 m/s\\^2 is outside the allowed range"):
        smc_factory(PLANTS["bench"])(np.array([[30.0, 5.0, 2.0, 30.0, 0.0], [30.0, 5.0, -1.0, 30.0, 0.0]]))
    with pytest.raises(ValueError, match="filter_time = -0.1 s is outside the allowed range"):
        SMC(PLANTS["bench"], filter_time=-0.1)


def test_the_linear_model_recovers_a_linear_map_and_runs_bit_for_bit_compiled():
    from controllers.pid_dnn.data import TrainingArrays
    from controllers.pid_dnn.linear import LinearModel, PIDLinear
    from controllers.rollout import rollout
    from pam_gym.evaluation import run_scenarios

    rng = np.random.default_rng(1)
    x = rng.normal(size=(200, 5))
    truth = np.array([0.5, -0.2, 0.1, 1.5, -1.2])
    data = TrainingArrays(x, x @ truth + 0.7, np.arange(200.0), np.zeros(200, int), np.arange(200) // 50,
                          np.arange(200) % 4 == 0, {"interval": 0.1, "recordings": ["synthetic"]})
    model = LinearModel.fit(data)
    assert model.weights == pytest.approx(truth, abs=1e-12) and model.bias == pytest.approx(0.7, abs=1e-12)
    policy = PIDLinear(TunedSet().linear(), kp=[2.0, 3.0], ki=[5.0, 1.0], kd=[0.05, 0.1])
    scenarios = judged_cases(episodes=1, duration=2.5, masses=(5.5,))[3:5]  # bench: sine, trapezoid
    compiled = rollout(policy, [c.episodes[0] for c in scenarios])
    _, harness = run_scenarios(policy, [c.episodes[0] for c in scenarios])
    for i, c in enumerate(scenarios):
        assert compiled["itae"][i] == pytest.approx(harness[c.episodes[0].name].metrics["itae"], rel=1e-12)
    with pytest.raises(ValueError, match="does not learn online"):
        PIDLinear(model, 1.0, eta=0.1)


def test_policy_bank_gives_each_policy_what_it_would_get_alone():
    from controllers import PID
    from pam_gym.evaluation import run_scenarios

    first = apart_cases(episodes=1, duration=2.5)[0].episodes[0]
    pids = [PID(2.0, 6.0, 0.1), PID.paper_table2()]
    _, banked = run_scenarios(PolicyBank([PID(2.0, 6.0, 0.1), PID.paper_table2()], [1, 1]),
                              [first, replace(first, name="second")])
    for pid, name in zip(pids, (first.name, "second")):
        _, alone = run_scenarios(pid, [first])
        assert banked[name].metrics["itae"] == alone[first.name].metrics["itae"]
    with pytest.raises(ValueError, match="one member count"):
        PolicyBank([PID(1.0)], [0])


class _FakeAgent:
    """An agent as controllers.rl.pretrained() returns one: SB3's predict in mm^2, a 2 ms period."""

    dt, algorithm, name = 0.002, "SAC", "RL (SAC), fake"
    metadata = {"training_steps": 1000, "planned_steps": 2000}

    def __init__(self):
        from controllers import PID

        self.pid = PID(2.0, 6.0, 0.1)

    def attach(self, env):
        self.pid.attach(env)

    def reset(self):
        self.pid.reset()

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return self.pid.predict(observation, state, episode_start, deterministic)


def test_rl_entry_absent_with_its_reason_or_present_through_the_harness(monkeypatch):
    broken = types.ModuleType("controllers.rl")

    def no_agent():
        raise FileNotFoundError("no shipped agent")

    broken.pretrained = no_agent
    monkeypatch.setitem(sys.modules, "controllers.rl", broken)
    monkeypatch.setattr(sys.modules["controllers"], "rl", broken, raising=False)
    entry, reason = rl_entry()
    assert entry is None and "FileNotFoundError: no shipped agent" in reason

    working = types.ModuleType("controllers.rl")
    working.pretrained = _FakeAgent
    monkeypatch.setitem(sys.modules, "controllers.rl", working)
    monkeypatch.setattr(sys.modules["controllers"], "rl", working, raising=False)
    entry, reason = rl_entry()
    assert reason == "" and entry.label == "RL (SAC)" and entry.dt == 0.002 and entry.role == "report"
    cases = apart_cases(episodes=4, duration=2.5)
    rows, traces = evaluate_entries([entry], cases)
    assert {r["policy"] for r in rows} == {"RL (SAC)"} and {r["dt"] for r in rows} == {0.002}
    assert len(rows) == len(cases) * entry.episodes  # its first episodes of each case
    assert traces[("RL (SAC)", "stress, bench, 5.5 kg")].t[1] == pytest.approx(0.002)


def test_ship_needs_retune(capsys):
    assert main(["bench", "--ship"]) == 2
    assert "--ship copies what --retune made" in capsys.readouterr().err


def test_shipped_parameters_are_package_data():
    assert {p.name for p in SHIPPED_DIR.glob("*.json")} >= {"manifest.json", "network.json", "network_history.json",
                                                             "linear_feedforward.json", "pid_linff_bench.json",
                                                             "smc_bench.json"}
