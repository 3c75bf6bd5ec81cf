"""``pam-gym bench``: the quick run end to end, determinism, the fair tuning, the ordering verdict, RL handling."""

from __future__ import annotations

import json
import sys
import types

import numpy as np
import pytest

from pam_experiment import results as tables
from pam_experiment.runner import PolicyBank, evaluate_entries, run_benchmark
from pam_experiment.suite import (PLANTS, ROBUSTNESS_GROUPS, SIGNALS, main_scenarios,
                                         policy_entries, rl_entry, signal_feasibility)
from pam_experiment.tuning import SHIPPED_DIR, TUNED_CONTROLLERS, FairTuning, TunedSet, retune, smc_factory
from pam_gym_cli.main import main

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """``pam-gym bench --quick`` once for the module (about 20 s on an idle core)."""
    folder = tmp_path_factory.mktemp("bench")
    assert main(["bench", "--quick", "--out", str(folder)]) == 0
    return folder


def test_quick_run_writes_table_csv_json_report_and_figures(quick_run, capsys):
    doc = json.loads((quick_run / "bench.json").read_text())
    labels = [p["label"] for p in doc["policies"]]
    assert labels[:5] == ["PID", "PID (Table 2)", "PSO-PID", "SMC", "PID-DNN"]
    assert set(labels[5:]) <= {lab for lab in labels if lab.startswith("RL (")}
    assert ("RL" in doc["absent"]) == (len(labels) == 5)  # absent with a reason, or present: never both
    per_policy = len(SIGNALS) * len(PLANTS) + len(ROBUSTNESS_GROUPS) * len(doc["config"]["robustness_seeds"])
    assert len(doc["rows"]) == per_policy * len(labels)
    csv_lines = (quick_run / "bench.csv").read_text().splitlines()
    assert len(csv_lines) == 1 + len(doc["rows"])
    table = (quick_run / "table.txt").read_text()
    assert max(len(line) for line in table.splitlines()) <= 100
    assert "-- trapezoid, bench" in table and "-- stress, default" in table and "-- valve lag x3" in table
    # the trapezoid has settling time and overshoot; the sine has none
    trapezoid = [r for r in doc["rows"] if r["scenario"] == "trapezoid, bench"]
    assert trapezoid and all("settling_time" in r and "overshoot_percent" in r for r in trapezoid)
    assert all("settling_time" not in r for r in doc["rows"] if r["scenario"] == "sine, bench")
    report = (quick_run / "report.md").read_text()
    figures = sorted((quick_run / "figures").glob("*.png"))
    names = {f.name for f in figures}
    assert {"fig06_pso_convergence.png", "fig09_tracking_trapezoid.png", "fig10_tracking_sine.png",
            "fig11_tracking_errors.png", "fig12_control_signals.png", "robustness_boxplots.png",
            "stress_0p5hz.png", "fig08_network_training.png"} <= names
    for f in figures:
        assert f.read_bytes()[:8] == PNG and f.stat().st_size > 10_000
        assert f"figures/{f.name}" in report
    assert "The paper's ordering, tested" in report


def test_the_ordering_verdict_is_computed_from_the_numbers(quick_run):
    doc = json.loads((quick_run / "bench.json").read_text())
    rows = {(r["policy"], r["scenario"]): r for r in doc["rows"]}
    checked = 0
    for verdict in doc["ordering"]:
        if "(seed mean)" in verdict["case"]:
            continue
        for metric in ("itae", "ise", "iae"):
            v = [rows[(p, verdict["case"])][metric] for p in ("PID-DNN", "SMC", "PSO-PID")]
            assert verdict[metric]["holds"] == (v[0] < v[1] < v[2])
            assert verdict[metric]["piddnn_best"] == (v[0] < min(v[1], v[2]))
            checked += 1
    assert checked == 3 * len(SIGNALS) * len(PLANTS)


def _row(policy, scenario, **metrics):
    return {"policy": policy, "scenario": scenario, "group": "", **metrics}


def test_ordering_holds_and_fails_on_constructed_rows():
    rows = [_row("PID-DNN", "sine, bench", itae=1.0, ise=3.0, iae=1.0),
            _row("SMC", "sine, bench", itae=2.0, ise=2.0, iae=2.0),
            _row("PSO-PID", "sine, bench", itae=3.0, ise=1.0, iae=2.5)]
    (verdict,) = tables.ordering_verdicts(rows)
    assert verdict["itae"]["holds"] and verdict["iae"]["holds"]
    assert not verdict["ise"]["holds"] and verdict["ise"]["observed_order"] == ["PSO-PID", "SMC", "PID-DNN"]
    assert "ISE PSO<SMC<DNN" in tables.format_ordering([verdict])


def test_best_entry_of_each_column_is_its_minimum():
    rows = [_row("A", "s", itae=2.0, saturation_fraction=0.1), _row("B", "s", itae=1.0, saturation_fraction=0.1),
            _row("C", "s", itae=float("nan"), saturation_fraction=0.3)]
    marks = tables.best_marks(rows, ["itae", "saturation_fraction"])
    assert marks == {"itae": {"B"}, "saturation_fraction": {"A", "B"}}
    assert tables.format_number(0.0123) == "0.012" and tables.format_number(4711.2) == "4711"
    assert tables.format_number(3e-5) == "3e-5" and tables.format_number(float("nan")) == "-"


def test_two_quick_runs_give_identical_json(quick_run, tmp_path):
    run_benchmark(tmp_path, quick=True, figures=False, progress=False)
    assert (tmp_path / "bench.json").read_bytes() == (quick_run / "bench.json").read_bytes()


def test_every_controller_is_tuned_with_one_budget_and_one_cost():
    fair = FairTuning()
    network = TunedSet().network()
    for plant in PLANTS:
        described = [fair.problem(c, plant, network).describe() for c in TUNED_CONTROLLERS]
        common = [{k: v for k, v in d.items() if k not in ("controller", "parameters")} for d in described]
        assert common[0] == common[1] == common[2]
        assert common[0]["saturation_weight"] > 0 and common[0]["chattering_weight"] > 0
        assert [d["controller"] for d in described] == ["PID", "SMC", "PID-DNN"]
    # the shipped files: one budget, one cost, per plant, for every controller
    shipped = TunedSet()
    for plant in PLANTS:
        docs = [shipped.documents[(c, plant)] for c in TUNED_CONTROLLERS]
        budgets = {(d["tuning"]["swarm_size"], d["tuning"]["iterations"], d["tuning"]["seed"]) for d in docs}
        assert len(budgets) == 1
        problems = [{k: v for k, v in d["problem"].items() if k not in ("controller", "parameters")} for d in docs]
        assert problems[0] == problems[1] == problems[2]


def test_retune_writes_files_the_benchmark_reads(tmp_path):
    fair = FairTuning(swarm_size=2, iterations=1, duration=0.2)
    tuned = retune(tmp_path / "tuned", fair, train_network=False)
    for plant in PLANTS:
        for controller in TUNED_CONTROLLERS:
            record = tuned.documents[(controller, plant)]["tuning"]
            assert (record["swarm_size"], record["iterations"], record["seed"]) == (2, 1, 0)
            assert record["nfev"] == 4
        assert tuned.smc(plant).gain > 0 and tuned.pso_pid(plant) is not None
    assert tuned.manifest()["fair_tuning"]["swarm_size"] == 2
    assert set(tuned.histories()) == {(c, p) for c in TUNED_CONTROLLERS for p in PLANTS}


def test_batched_smc_parameters_act_as_one_smc_each():
    from controllers import SMC
    from pam_gym.envs import PAMPositionVectorEnv

    x = np.array([[30.0, 5.0, 2.0, 30.0], [10.0, 1.0, 0.5, 50.0], [100.0, 20.0, 10.0, 5.0]])
    env = PAMPositionVectorEnv(num_envs=3, params=PLANTS["bench"], episode_seconds=0.3, reference="sine")
    obs, _ = env.reset(seed=0)
    batched = smc_factory(PLANTS["bench"])(x).attach(env)
    singles = [SMC(PLANTS["bench"], lam=r[0], gain=r[1], boundary_layer=r[2], reaching_rate=r[3]).attach(env)
               for r in x]
    for _ in range(300):
        action, _ = batched.predict(obs)
        alone = np.concatenate([s.predict(obs[i])[0] for i, s in enumerate(singles)])
        assert np.array_equal(action.ravel(), alone)
        obs, *_ = env.step(action)
    with pytest.raises(ValueError, match="boundary_layer = -1.0 is outside the allowed range"):
        smc_factory(PLANTS["bench"])(np.array([[30.0, 5.0, 2.0, 30.0], [30.0, 5.0, -1.0, 30.0]]))


def test_policy_bank_gives_each_policy_what_it_would_get_alone():
    from controllers import PID
    from pam_gym.evaluation import run_scenarios

    entries = policy_entries(TunedSet())[:2]  # PID and PID (Table 2)
    rows, _ = evaluate_entries(entries, duration=2.5, seed=3, robustness_seeds=(0,))
    for entry, pid in zip(entries, (PID(2.0, 6.0, 0.1), PID.paper_table2())):
        table, _ = run_scenarios(pid, main_scenarios("bench", duration=2.5, seed=3))
        for alone in table.rows:
            mine = next(r for r in rows if r["policy"] == entry.label and r["scenario"] == alone["scenario"])
            assert mine["itae"] == alone["itae"] and mine["rms_action"] == alone["rms_action"]
    with pytest.raises(ValueError, match="one member count"):
        PolicyBank([PID(1.0)], [0])


class _FakeAgent:
    """An agent as controllers.rl.pretrained() returns one: SB3's predict in mm^2, a 2 ms period."""

    dt, algorithm, name = 0.002, "SAC", "RL (SAC), fake"

    def __init__(self):
        from controllers import PID

        self.pid = PID(2.0, 6.0, 0.1)

    def attach(self, env):
        self.pid.attach(env)

    def reset(self):
        self.pid.reset()

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return self.pid.predict(observation, state, episode_start, deterministic)


def test_rl_entry_absent_with_its_reason_or_present_with_its_algorithm(monkeypatch):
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
    assert reason == "" and entry.label == "RL (SAC)" and entry.dt == 0.002
    rows, recordings = evaluate_entries([entry], duration=2.5, seed=0, robustness_seeds=(0,))
    assert {r["policy"] for r in rows} == {"RL (SAC)"} and {r["dt"] for r in rows} == {0.002}
    assert recordings[("RL (SAC)", "sine, bench")].t[1] == pytest.approx(0.002)


def test_the_suite_signals_are_feasible_and_the_stress_case_is_not():
    rows = signal_feasibility()
    assert all(r["feasible"] for r in rows if r["signal"] != "stress")
    assert all(not r["feasible"] and r["speed_ratio"] > 5 for r in rows if r["signal"] == "stress")


def test_ship_needs_retune(capsys):
    assert main(["bench", "--ship"]) == 2
    assert "--ship copies what --retune made" in capsys.readouterr().err


def test_shipped_parameters_are_package_data():
    assert {p.name for p in SHIPPED_DIR.glob("*.json")} >= {"manifest.json", "network.json", "network_history.json",
                                                             "pso_pid_default.json", "smc_bench.json"}
