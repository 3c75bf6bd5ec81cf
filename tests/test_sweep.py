"""Monte-Carlo sweeps and their executors: draws independent of N and of the split, results identical bit for
bit across batch sizes, executors (in process, local processes, Ray) and against single scalar runs; PSO on an
executor gives the same tuning."""

from __future__ import annotations

import functools
import importlib.util
import json
import pickle
import sys

import gymnasium as gym
import numpy as np
import pytest

import pam_gym  # noqa: F401  (registers PAMPosition-v0)
from controllers import HAND_TUNED_GAINS, PID, SMC
from controllers.tuning import pid_problem, tune
from pam_gym import PAMParams, Sensing
from pam_gym.evaluation import Scenario, evaluate
from pam_gym.evaluation.executors import InProcessExecutor, ProcessExecutor, make_executor, split
from pam_gym.evaluation.sweep import (QUANTILES, PlantVariations, default_ranges, member_seed, run_sweep)
from pam_gym_cli.main import main

SCENARIO = Scenario("sweep", "sine", duration=0.4, seed=7)
FACTORIES = {"PID": functools.partial(PID, **HAND_TUNED_GAINS), "SMC": functools.partial(SMC, PAMParams.bench())}


class HoldValve:
    """A policy with its own control period (as an RL agent has): a constant opening [mm^2]."""

    def __init__(self, opening: float = 1.5, dt: float = 0.004) -> None:
        self.opening, self.dt = opening, dt

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = np.asarray(observation)
        return np.full((obs.shape[0], 1) if obs.ndim == 2 else (1,), self.opening), state


@pytest.fixture(scope="module")
def processes():
    with ProcessExecutor(2) as executor:
        yield executor


@pytest.fixture(scope="module")
def reference_sweep():
    """The sweep in one batch in this process: what every other split must reproduce."""
    return run_sweep(FACTORIES, PlantVariations(5, seed=3), SCENARIO, batch_size=5)


def assert_identical(a, b):
    assert a.labels == b.labels and a.seeds == b.seeds
    for label in a.labels:
        assert a.metrics[label].keys() == b.metrics[label].keys()
        for name, values in a.metrics[label].items():
            assert np.array_equal(values, b.metrics[label][name], equal_nan=True), (label, name)


# ----------------------------------------------------------------------------------- variations
def test_variation_i_is_the_ith_spawned_generator_whatever_the_count():
    few, many = PlantVariations(3, seed=11), PlantVariations(50, seed=11)
    children = np.random.SeedSequence(11).spawn(50)
    for i in range(3):
        assert few[i] == many[i]
        rng = np.random.default_rng(children[i])
        expected = {name: rng.uniform(lo, hi) for name, (lo, hi) in many.ranges.items()}
        assert many.values(i) == expected
    assert PlantVariations(3, seed=12)[0] != few[0]


def test_draws_cover_the_ranges_and_only_the_varied_fields_change():
    variations = PlantVariations(400, seed=0)
    bench = {**PAMParams.bench().to_dict(), **Sensing.bench().to_dict()}
    drawn = [{**variations[i].to_dict(), **variations.sensing_at(i).to_dict()} for i in range(len(variations))]
    for name, (lo, hi) in variations.ranges.items():
        values = np.array([d[name] for d in drawn])
        assert lo <= values.min() and values.max() <= hi
        assert values.min() < lo + 0.05 * (hi - lo) and values.max() > hi - 0.05 * (hi - lo)  # uniform over it
    unchanged = {k: v for k, v in bench.items() if k not in variations.ranges}
    assert all({k: d[k] for k in unchanged} == unchanged for d in drawn)


def test_default_ranges_are_centred_on_the_bench_plant():
    bench = {**PAMParams.bench().to_dict(), **Sensing.bench().to_dict()}
    ranges = default_ranges()
    assert set(ranges) == {"mass", "damping", "coulomb_friction", "valve_time_constant", "valve_deadband",
                           "position_noise", "pressure_noise", "supply_pressure"}
    for name, (lo, hi) in ranges.items():
        assert (lo + hi) / 2 == pytest.approx(bench[name], rel=1e-12) and lo < hi
    assert ranges["mass"] == pytest.approx((3.0, 7.0))


@pytest.mark.parametrize("ranges, message", [
    ({"mass": (-1.0, 5.0)}, "PAMParams.mass = -1 is outside the allowed range"),
    ({"valve_deadband": (0.1, 1.5)}, "valve_deadband"),
    ({"mass": (6.0, 4.0)}, "low <= high"),
    ({"colour": (0.0, 1.0)}, "not a PAMParams field nor one of"),
    ({"position_noise": (0.0, 0.01)},
     r"range of position_noise = \(0, 0.01\): Sensing.position_noise = 0.01 is outside"),
])
def test_bad_ranges_are_refused_naming_the_field(ranges, message):
    with pytest.raises(ValueError, match=message):
        PlantVariations(4, ranges=ranges)


def test_bad_count_and_seed_are_refused():
    with pytest.raises(ValueError, match=r"count = 0 is outside the allowed range \[1, inf\)"):
        PlantVariations(0)
    with pytest.raises(ValueError, match="seed = -1"):
        PlantVariations(3, seed=-1)
    with pytest.raises(ValueError, match="batch size = 0"):
        split([1, 2], 0)


# ---------------------------------------------------------------------------------- the sweep
def test_each_variation_equals_its_own_scalar_run(reference_sweep):
    """The independent truth: variation i on the scalar env, reset with its seed, gives the same numbers."""
    variations = PlantVariations(5, seed=3)
    for i in (0, 4):
        env = gym.make("PAMPosition-v0", params=variations[i], sensing=variations.sensing_at(i),
                       episode_seconds=SCENARIO.duration, reference="sine")
        alone = evaluate(PID(**HAND_TUNED_GAINS), env, seed=member_seed(SCENARIO.seed, i)).metrics
        for name, values in reference_sweep.metrics["PID"].items():
            assert values[i] == pytest.approx(alone[name], rel=1e-12, abs=1e-15), name


def test_the_scenario_s_dead_band_compensation_reaches_the_plants():
    """As the harness and the tuning: the sweep's env jumps the dead band when the scenario says so."""
    variations = PlantVariations(2, seed=3)
    scenario = Scenario("compensated", "sine", duration=0.4, seed=7, compensate_deadband=True)
    swept = run_sweep({"PID": FACTORIES["PID"]}, variations, scenario).metrics["PID"]["itae"]
    for i in range(2):
        runs = {}
        for compensate in (True, False):
            env = gym.make("PAMPosition-v0", params=variations[i], sensing=variations.sensing_at(i),
                           episode_seconds=scenario.duration, reference="sine", compensate_deadband=compensate)
            runs[compensate] = evaluate(PID(**HAND_TUNED_GAINS), env, seed=member_seed(scenario.seed, i)).metrics
        assert swept[i] == pytest.approx(runs[True]["itae"], rel=1e-12)
        assert runs[True]["itae"] != pytest.approx(runs[False]["itae"], rel=1e-5)


def test_results_are_identical_for_any_batch_size(reference_sweep):
    for batch_size in (1, 2, 3):
        assert_identical(reference_sweep, run_sweep(FACTORIES, PlantVariations(5, seed=3), SCENARIO,
                                                    batch_size=batch_size))


def test_an_injected_evaluator_gives_the_harness_metrics_for_any_batch_size(reference_sweep, processes):
    """The compiled rollout as the sweep's evaluator: the lean metrics of the harness (PID: the same
    trajectory, sums in time order; SMC: its compiled law), the same bits for any split, and the
    harness's lean metrics for a policy it refuses."""
    from controllers.rollout import MODEL_RTOL, SUM_RTOL, rollout
    from pam_gym.evaluation.harness import METRICS_ALONE

    factories = {**FACTORIES, "hold": functools.partial(HoldValve, dt=SCENARIO.dt)}
    fast = run_sweep(factories, PlantVariations(5, seed=3), SCENARIO, batch_size=5, evaluator=rollout)
    harness = run_sweep({"hold": factories["hold"]}, PlantVariations(5, seed=3), SCENARIO, batch_size=5)
    for label, rtol in (("PID", SUM_RTOL), ("SMC", MODEL_RTOL)):
        assert set(fast.metrics[label]) == set(METRICS_ALONE)
        for name in METRICS_ALONE:
            np.testing.assert_allclose(fast.metrics[label][name], reference_sweep.metrics[label][name], rtol=rtol,
                                       atol=0, err_msg=f"{label} {name}")
    assert set(fast.metrics["hold"]) == set(METRICS_ALONE)
    for name in METRICS_ALONE:
        assert np.array_equal(fast.metrics["hold"][name], harness.metrics["hold"][name])
    for batch_size, executor in ((1, None), (2, processes)):
        assert_identical(fast, run_sweep(factories, PlantVariations(5, seed=3), SCENARIO, batch_size=batch_size,
                                         executor=executor, evaluator=rollout))


def test_local_processes_give_identical_results(reference_sweep, processes):
    done = []
    result = run_sweep(FACTORIES, PlantVariations(5, seed=3), SCENARIO, executor=processes, batch_size=2,
                       progress=lambda k, total: done.append((k, total)))
    assert_identical(reference_sweep, result)
    assert done == [(k, 6) for k in range(1, 7)]  # 2 policies x 3 batches
    assert result.run["executor"] == "ProcessExecutor" and result.run["jobs"] == 6


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason='ray is not installed (pip install "pam-gym[ray]")')
def test_ray_gives_identical_results(reference_sweep):
    from pam_gym.evaluation.ray_executor import RayExecutor

    import ray

    with RayExecutor(num_cpus=2) as executor:
        assert executor.workers == 2
        result = run_sweep(FACTORIES, PlantVariations(5, seed=3), SCENARIO, executor=executor, batch_size=2)
    assert not ray.is_initialized()  # the executor shut down the instance it started
    assert_identical(reference_sweep, result)


def test_missing_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(ImportError, match=r'pip install "pam-gym\[ray\]"'):
        make_executor("ray")


def test_executor_names_and_addresses_are_checked():
    with pytest.raises(ValueError, match="'threads' is not one of"):
        make_executor("threads")
    with pytest.raises(ValueError, match="only applies to the 'ray' executor"):
        make_executor("processes", address="auto")
    with pytest.raises(ValueError, match=r"workers = 0 is outside the allowed range \[1, inf\)"):
        ProcessExecutor(0)


def test_executors_return_results_in_the_items_order(processes):
    items = list(range(-5, 0))
    assert InProcessExecutor().map(abs, items) == processes.map(abs, items) == [5, 4, 3, 2, 1]


def test_a_policy_with_its_own_control_period_runs_at_that_period():
    """As an RL agent at 4 ms: its plant has the bench's delay of one period, now 4 ms."""
    variations = PlantVariations(2, seed=1)
    result = run_sweep({"hold": HoldValve}, variations, SCENARIO)
    sensing = variations.sensing_at(1)
    assert sensing.command_delay_periods == 1
    env = gym.make("PAMPosition-v0", params=variations[1], sensing=sensing, dt=0.004,
                   episode_seconds=SCENARIO.duration, reference="sine")
    alone = evaluate(HoldValve(), env, seed=member_seed(SCENARIO.seed, 1)).metrics
    assert result.metrics["hold"]["itae"][1] == pytest.approx(alone["itae"], rel=1e-12)
    fast = gym.make("PAMPosition-v0", params=variations[1], sensing=sensing, episode_seconds=SCENARIO.duration,
                    reference="sine")
    assert evaluate(HoldValve(), fast, seed=member_seed(SCENARIO.seed, 1)).metrics["itae"] != alone["itae"]


def test_bad_sweep_inputs_are_refused():
    with pytest.raises(TypeError, match="not a callable"):
        run_sweep({"PID": PID(1.0)}, PlantVariations(2), SCENARIO)
    with pytest.raises(TypeError, match="variation 1 is"):
        run_sweep(FACTORIES, [PAMParams(), "bench"], SCENARIO)
    with pytest.raises(ValueError, match="batch size = 0"):
        run_sweep(FACTORIES, PlantVariations(2), SCENARIO, batch_size=0)


# -------------------------------------------------------------------------------- the outputs
def test_summary_matches_numpy_and_the_files_hold_every_run(reference_sweep, tmp_path):
    summary = reference_sweep.summary()
    for label in reference_sweep.labels:
        for name, stats in summary[label].items():
            values = reference_sweep.metrics[label][name]
            assert stats["mean"] == pytest.approx(np.mean(values)) and stats["worst"] == np.max(values)
            assert values[stats["worst_variation"]] == np.max(values)
            for q in QUANTILES:
                assert stats[f"q{round(100 * q):02d}"] == pytest.approx(np.quantile(values, q))
    reference_sweep.to_csv(tmp_path / "s.csv")
    lines = (tmp_path / "s.csv").read_text().splitlines()
    assert len(lines) == 1 + 2 * 5 and lines[0].startswith("variation,policy,seed,mass,")
    data = json.loads(reference_sweep.to_json(tmp_path / "s.json"))
    assert data["metrics"]["SMC"]["itae"] == reference_sweep.metrics["SMC"]["itae"].tolist()
    assert data["varied_fields"]["mass"] == [p.mass for p in PlantVariations(5, seed=3)]
    text = reference_sweep.format()
    assert "rms_error_mm [mm]" in text and "SMC" in text and max(map(len, text.splitlines())) <= 100


def test_cli_sweep_writes_the_table_files_and_figure(capsys, tmp_path):
    code = main(["sweep", "--variations", "3", "--duration", "0.2", "--executor", "inprocess", "--batch-size", "2",
                 "--no-rl", "--out", str(tmp_path)])
    out = capsys.readouterr()
    assert code == 0
    assert "4 controllers (PID, PSO-PID, SMC, PID-DNN)" in out.out and "12 runs of 0.2 s" in out.out
    assert "job" not in out.err  # no progress bar: stderr is not a terminal
    for name in ("sweep.csv", "sweep.json", "sweep_boxplot.png"):
        assert (tmp_path / name).stat().st_size > 0
    assert main(["sweep", "--address", "auto", "--out", str(tmp_path)]) == 2
    assert "--address auto needs --executor ray" in capsys.readouterr().err


# ------------------------------------------------------------------------------ PSO on executors
def test_pso_on_an_executor_tunes_identically(processes):
    scenarios = [Scenario(f"sine {m:g} kg", "sine", PAMParams(mass=m), duration=0.3) for m in (3.0, 7.0)]
    here = tune(pid_problem(scenarios), swarm_size=5, iterations=2, seed=4)
    there = tune(pid_problem(scenarios), swarm_size=5, iterations=2, seed=4, executor=processes)
    assert there.parameters == here.parameters and there.cost == here.cost
    assert there.history_best == here.history_best and there.history_mean == here.history_mean
    cost = pid_problem(scenarios).cost_function(processes)
    x = np.array([[2.0, 6.0, 0.1], [6.49, 5.653, 0.2146], [1.0, 0.5, 0.02]])
    assert np.array_equal(cost(x), pid_problem(scenarios).cost_function()(x))
    assert cost.evaluations == 3 and cost.plant_steps == 3 * 2 * 300


def test_swarm_shares_never_shrink_to_one_member():
    """One member alone is summed in another order (its arrays are contiguous): the split must avoid it."""
    scenarios = [Scenario("sine 3 kg", "sine", PAMParams(mass=3.0), duration=0.3)]
    executor = InProcessExecutor()
    executor.workers = 3
    x = np.array([[2.0, 6.0, 0.1], [6.49, 5.653, 0.2146], [1.0, 0.5, 0.02], [3.0, 1.0, 0.05]])
    for rows in (3, 4):
        split_cost = pid_problem(scenarios).cost_function(executor)
        assert np.array_equal(split_cost(x[:rows]), pid_problem(scenarios).cost_function()(x[:rows]))


def shipped_rl_agent():
    """controllers.rl.pretrained if an agent is shipped, else None."""
    try:
        from controllers import rl

        rl.pretrained()
    except (ImportError, FileNotFoundError):
        return None
    return rl.pretrained


@pytest.mark.skipif(shipped_rl_agent() is None, reason="no RL agent shipped (controllers/rl/pretrained)")
def test_the_rl_agent_is_identical_across_executors_and_close_across_batch_sizes(processes):
    """The agent's float32 network runs on torch, whose matrix kernels depend on the batch's size: across
    batch sizes its results agree to about 1e-7 (measured: 2e-7 here, 7e-8 after 20 s), not bit for bit;
    the same batches give the same bits in any process."""
    factories = {"RL": shipped_rl_agent()}
    whole = run_sweep(factories, PlantVariations(5, seed=3), SCENARIO, batch_size=2)
    assert_identical(whole, run_sweep(factories, PlantVariations(5, seed=3), SCENARIO, batch_size=2,
                                      executor=processes))
    single = run_sweep(factories, PlantVariations(5, seed=3), SCENARIO, batch_size=1)
    for name, values in whole.metrics["RL"].items():
        np.testing.assert_allclose(single.metrics["RL"][name], values, rtol=1e-6, atol=1e-12, err_msg=name)


@pytest.mark.skipif(shipped_rl_agent() is None, reason="no RL agent shipped (controllers/rl/pretrained)")
def test_the_rl_factory_keeps_the_agent_it_was_made_with(tmp_path):
    """A sweep runs one agent from start to end, even if the shipped files change meanwhile."""
    import shutil

    from controllers import rl
    from pam_experiment.sweep import AgentSnapshot

    folder = tmp_path / "agent"
    shutil.copytree(rl.PRETRAINED_DIR, folder)
    snapshot = AgentSnapshot.of(folder)
    before = snapshot()
    (folder / "model.zip").write_bytes(b"not a model any more")
    after = pickle.loads(pickle.dumps(snapshot))()
    obs = np.zeros((3, 8))
    obs[:, 0] = 0.4
    assert after.name == before.name and after.dt == before.dt
    assert np.array_equal(after.predict(obs)[0], before.predict(obs)[0])


# Ctrl-C at a terminal reaches the whole process group: the driver and every worker.
_CTRL_C_SCRIPT = """
import os, signal, sys, time
from pam_gym.evaluation.executors import ProcessExecutor

# Ctrl-C as at a terminal: a shell's background job (a CI runner's, say) starts with SIGINT ignored,
# which every child would inherit
signal.signal(signal.SIGINT, signal.default_int_handler)

def ctrl_c(done):  # the first job is done: the worker is up and takes the next one
    os.killpg(os.getpgid(0), signal.SIGINT)

with ProcessExecutor(1) as executor:
    try:
        executor.map(time.sleep, [0.0, 60.0], progress=ctrl_c)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
"""


@pytest.mark.skipif(not hasattr(__import__("os"), "killpg"), reason="process groups are POSIX")
def test_ctrl_c_ends_the_process_pool_at_once_and_without_worker_tracebacks():
    import subprocess
    import time

    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _CTRL_C_SCRIPT], capture_output=True, text=True, timeout=60,
                          start_new_session=True)
    assert (done.returncode, done.stderr) == (130, "interrupted\n"), done.stderr
    assert time.perf_counter() - start < 30.0  # not after the running job's 60 s


def test_a_sweep_with_a_job_store_resumes_with_the_same_result(tmp_path):
    """The store keeps each finished job; a sweep run again runs only the others, to the same numbers."""
    import pam_gym.evaluation.sweep as sweep_module

    factories = {"PID": functools.partial(PID, **HAND_TUNED_GAINS)}
    plants, scenario = PlantVariations(3, seed=1), Scenario("s", "sine", duration=0.2, seed=1)
    whole = run_sweep(factories, plants, scenario, batch_size=1)
    ran = []

    def stop_after_two(done, total):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(factories, plants, scenario, batch_size=1, job_store=tmp_path, progress=stop_after_two)
    assert len(list(tmp_path.glob("*.npz"))) == 2
    original = sweep_module.run_job
    sweep_module.run_job = lambda job: ran.append(job.start) or original(job)
    try:
        resumed = run_sweep(factories, plants, scenario, batch_size=1, job_store=tmp_path)
    finally:
        sweep_module.run_job = original
    assert ran == [2] and resumed.run["jobs_kept"] == 2
    for name, values in whole.metrics["PID"].items():
        assert np.array_equal(resumed.metrics["PID"][name], values, equal_nan=True), name
