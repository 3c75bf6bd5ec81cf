"""Every script of ``benchmarks/`` runs in its quick mode and produces its output; optional peers
that are not installed (pyswarms, nevergrad) are skipped with a message. How long a run takes is
the benchmarks' own business, never an assertion here: this machine's speed drifts 3-4x by hour."""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
#: Wall time [s] after which a quick run counts as hung and is killed (a quick run takes 5-35 s here).
HANG_SECONDS = 300.0


def run_quick(tmp_path: Path, script: str, *args: str, isolated: bool = False) -> subprocess.CompletedProcess:
    """Run ``benchmarks/script --quick args`` in ``tmp_path`` (so that nothing lands in the checkout): in
    this process (no interpreter start and imports of its own), or in a process of its own where the
    script changes what it runs on (``isolated``: its scheduling, numba's threads and their chooser)."""
    argv = [str(BENCHMARKS / script), "--quick", *args]
    if isolated:
        done = subprocess.run([sys.executable, *argv], cwd=tmp_path, capture_output=True, text=True,
                              timeout=HANG_SECONDS)
    else:
        module = load_script(script)
        out, err, before = io.StringIO(), io.StringIO(), (os.getcwd(), sys.argv)
        try:
            os.chdir(tmp_path)
            sys.argv = argv
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                try:
                    code = module.main()
                except SystemExit as exit_:
                    code = exit_.code
        finally:
            os.chdir(before[0])
            sys.argv = before[1]
        done = subprocess.CompletedProcess(argv, code or 0, out.getvalue(), err.getvalue())
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    return done


def load_script(script: str):
    """The module of ``benchmarks/script``, imported without running its main()."""
    spec = importlib.util.spec_from_file_location(Path(script).stem, BENCHMARKS / script)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # a dataclass of the script looks its module up there
    spec.loader.exec_module(module)
    return module


def installed(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


#: The scripts the tests below run: a new script needs its quick test here.
TESTED = {"env_throughput.py", "plant_accuracy.py", "pso_vs_libraries.py", "tuning_speed.py", "pid_dnn_speed.py",
          "identification_speed.py", "sweep_speed.py", "hardware_timing.py", "rl_training.py", "sine_study.py",
          "adaptation_study.py", "interval_study.py", "rollout_speed.py", "rl_throughput.py", "plant_step.py"}


def test_every_script_is_covered():
    untested = sorted({p.name for p in BENCHMARKS.glob("*.py")} - TESTED)
    assert not untested, f"no quick-mode test in tests/test_benchmark_scripts.py for {', '.join(untested)}"


def test_env_throughput(tmp_path):
    done = run_quick(tmp_path, "env_throughput.py", "--output", "throughput.json", isolated=True)
    report = json.loads((tmp_path / "throughput.json").read_text())
    rows = report["peers"]
    assert [r["case"] for r in rows] == ["scalar gym.make", "vector N=1", "vector N=16", "vector N=256",
                                         "vector N=1024"]
    assert all(r["pam_gym"] > 0 and r["peer_rate"] > 0 and r["ratio"] > 0 for r in rows)
    assert "Pendulum-v1" in done.stdout and "CartPoleVectorEnv" in done.stdout
    threads = report["threads"]
    for condition in ("idle", "loaded"):
        assert set(threads["ratio_to_serial"][condition]) == {"serial", "all threads", "chooser"}
        assert threads["ratio_to_serial"][condition]["serial"] == 1.0
        assert len(threads["load_average_1min"][condition]) == 1
    assert "chooser / serial" in done.stdout


def test_rollout_speed(tmp_path):
    done = run_quick(tmp_path, "rollout_speed.py", "--output", "rollout.json")
    report = json.loads((tmp_path / "rollout.json").read_text())
    assert set(report["member_steps_per_second"]) == {"open_loop_vector_env", "tuning_cost_harness",
                                                      "tuning_cost_rollout", "swarm_cost"}
    assert report["cost_max_relative_difference"] < 1e-12
    assert report["swarm_cost_equals_rollout"]
    assert "x open loop" in done.stdout


def test_plant_accuracy(tmp_path):
    done = run_quick(tmp_path, "plant_accuracy.py", isolated=True)  # it imports test_physics, which pytest holds
    rows = [line.split() for line in done.stdout.splitlines() if line.startswith("free motion, default ")]
    assert len(rows) == 1
    dx, dx_tolerance, dp, dp_tolerance = (float(rows[0][k]) for k in (3, 4, 6, 7))
    assert 0 < dx < dx_tolerance and 0 < dp < dp_tolerance


def test_plant_step(tmp_path, capsys):
    """In-process (no interpreter start): every case timed and its share printed."""
    assert load_script("plant_step.py").main(["--quick", "--output", str(tmp_path / "step.json")]) == 0
    per_step = json.loads((tmp_path / "step.json").read_text())["ns_per_member_step"]
    assert set(per_step) == {"bench", "bench without Coulomb friction", "bench without spool lag",
                             "bench without dead band", "default"}
    assert all(ns > 0 for ns in per_step.values())
    assert "its share of the bench step" in capsys.readouterr().out


def test_pso_vs_libraries_skips_missing_peers(tmp_path):
    done = run_quick(tmp_path, "pso_vs_libraries.py", "--output", "pso.json")
    report = json.loads((tmp_path / "pso.json").read_text())
    functions = {"sphere", "rosenbrock", "rastrigin", "ackley", "griewank", "schwefel", "levy", "styblinski_tang",
                 "zakharov"}
    cases = {f"{name} {dim}" for name in functions for dim in (10, 30)}
    assert set(report["choosing"]["medians"]["constriction"]) == cases
    assert report["choosing"]["chosen"] in report["candidates"]
    assert report["judging"]["seeds"] == {"10": [0, 1], "30": [0, 1]}
    expected = {"ours", "ours-constriction"}
    for name, module in (("pyswarms", "pyswarms"), ("nevergrad", "nevergrad"), ("ng-ident", "nevergrad")):
        if installed(module):
            expected.add(name)
        else:
            assert f"skipping {name}: cannot import {module}" in done.stderr
            assert f"pip install {module}" in done.stderr
    assert set(report["judging"]["cases"]) == cases
    for case in report["judging"]["cases"].values():
        assert set(case["optimisers"]) == expected
        assert all(len(row["errors"]) == 2 and min(row["errors"]) >= report["error_floor"]
                   for row in case["optimisers"].values())
        if expected > {"ours", "ours-constriction"}:
            assert case["verdict"] in ("win", "tie", "loss") and case["best_peer"] in expected


def test_pso_test_functions_reach_their_minimum_at_their_argmin():
    """Each function's value at x* is f* (to rounding), and every point of a random swarm in the box lies above it."""
    module = load_script("pso_vs_libraries.py")
    rng = np.random.default_rng(0)
    for name, test in module.FUNCTIONS.items():
        for dim in (2, 10, 30):
            at_argmin = test.function(np.full((1, dim), test.argmin))[0]
            assert at_argmin == pytest.approx(test.minimum(dim), abs=1e-9 * dim), name
            swarm = rng.uniform(test.lower, test.upper, (200, dim))
            assert np.all(test.function(swarm) > test.minimum(dim) + 1e-6), name


def test_tuning_speed_skips_the_naive_time_without_pyswarms(tmp_path):
    done = run_quick(tmp_path, "tuning_speed.py", "--output", "tuning.json")
    report = json.loads((tmp_path / "tuning.json").read_text())
    assert report["swarm"] == 6 and report["iterations"] == 3 and report["duration_s"] == 1.0
    assert report["throughput_ratio"] > 0 and report["time_to_target_s"]["batched"] >= 0
    if installed("pyswarms"):
        assert report["time_to_target_s"]["naive"] is not None
    else:
        assert report["time_to_target_s"]["naive"] is None
        assert "skipping the naive time to ITAE" in done.stderr and "pip install pyswarms" in done.stderr
    assert "same costs to 1e-9" in done.stdout


def test_pid_dnn_speed(tmp_path):
    done = run_quick(tmp_path, "pid_dnn_speed.py")
    assert "forward, one control step" in done.stdout and "batch of 1,024" in done.stdout
    assert "offline training, 200 epochs" in done.stdout
    assert "PSO tuning, 4 particles x 2 iterations on 3 scenarios of 1 s, one thread" in done.stdout
    assert "PSO tuning, 4 particles x 2 iterations on 3 scenarios of 1 s, threads as chosen" in done.stdout
    assert (tmp_path / "results/pid_dnn/quick_data/aprbs_1.npz").exists()


def test_identification_speed(tmp_path):
    done = run_quick(tmp_path, "identification_speed.py", "--output", "ident.json")
    report = json.loads((tmp_path / "ident.json").read_text())
    assert report["seconds_of_data"] == 5.0 and report["fit_seconds"] > 0
    assert set(report["fields"]) == {"discharge_coefficient", "damping", "coulomb_friction", "valve_time_constant",
                                     "valve_deadband", "mass"}
    assert report["held_out_nrmse"]["position"] < 0.05
    assert "fit of 6 fields to 5 s at 1 ms" in done.stdout and "held out" in done.stdout


def test_sweep_speed(tmp_path):
    done = run_quick(tmp_path, "sweep_speed.py", "--output", "sweep.json")
    report = json.loads((tmp_path / "sweep.json").read_text())
    assert report["variations"] == 4 and report["duration_s"] == 0.5
    assert set(report["executors"]) == {"inprocess", "processes"}
    for executor in report["executors"].values():
        assert executor["identical_to_first"] is True
        assert {"PID", "PSO-PID", "SMC", "PID-DNN"} <= set(executor["seconds"])
        assert executor["total_s"] == sum(executor["seconds"].values()) > 0
    assert "results identical to inprocess's" in done.stdout and "fastest:" in done.stdout


def test_hardware_timing(tmp_path):
    """The loop runs against a `pam-gym emulator` process and reports its timing (the figures
    themselves depend on the machine's load: the target is checked on an idle machine)."""
    done = run_quick(tmp_path, "hardware_timing.py", "--seconds", "1", "--output", "timing.json", isolated=True)
    report = json.loads((tmp_path / "timing.json").read_text())
    assert report["steps"] == 200 and report["dt"] == 0.005 and report["fault"] is None
    assert 0 <= report["period_error_s"]["median"] <= report["period_error_s"]["p99"] <= report["period_error_s"]["max"]
    assert report["late_ticks"] <= report["overruns"] and report["missed_deadlines"] >= 0
    assert report["slack_s"]["min"] <= report["slack_s"]["median"] < report["dt"]
    assert "period error: median" in done.stdout and "over loopback" in done.stdout
    assert report["steal_s"] is None or 0 <= report["missed_with_steal_near"] <= report["missed_deadlines"]
    assert report["cpu_wait_s"] is None or 0 <= report["missed_with_cpu_wait_near"] <= report["missed_deadlines"]


def test_hardware_timing_peer_loop(tmp_path):
    """The machine's floor: the same loop without pam_gym, with and without polling."""
    for extra in ((), ("--no-poll",)):
        done = run_quick(tmp_path, "hardware_timing.py", "--peer", *extra, "--seconds", "1", "--output", "peer.json",
                         isolated=True)
        report = json.loads((tmp_path / "peer.json").read_text())
        assert report["steps"] == 200 and report["poll"] is not bool(extra) and report["missed_deadlines"] >= 0
        assert report["slack_s"]["min"] <= report["slack_s"]["median"] < report["dt"]
        assert "without pam_gym" in done.stdout
        assert report["steal_s"] is None or 0 <= report["missed_with_steal_near"] <= report["missed_deadlines"]


def test_hardware_timing_runs_at_sched_fifo_only_where_permitted(monkeypatch, capsys):
    """By default the benchmark measures at SCHED_FIFO 50 where the process may; where it may
    not, it says why and measures at the default scheduling."""
    spec = importlib.util.spec_from_file_location("hardware_timing", BENCHMARKS / "hardware_timing.py")
    timing = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(timing)
    import pam_gym.hardware.realtime as realtime

    def refused(priority):
        raise PermissionError("RLIMIT_RTPRIO is 0")

    monkeypatch.setattr(realtime, "RealtimeThreads", refused)
    assert timing.permitted_priority(50) is None
    assert "not at SCHED_FIFO 50: RLIMIT_RTPRIO is 0; measuring at the default scheduling" in capsys.readouterr().out
    monkeypatch.setattr(realtime, "RealtimeThreads", lambda priority: None)
    assert timing.permitted_priority(50) == 50


def test_hardware_timing_attributes_a_miss_to_steal_or_cpu_wait_near_it():
    """A miss counts as the host's when /proc/stat's steal rose within 0.1 s (20 ticks) of it, and
    as this machine's when its CPU pressure rose by over 1 ms within 15 ms (3 ticks)."""
    spec = importlib.util.spec_from_file_location("hardware_timing", BENCHMARKS / "hardware_timing.py")
    timing = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(timing)
    meter = timing.StallMeter()
    steal = [500] * 60 + [501] * 40  # one clock tick of steal between ticks 59 and 60
    wait_us = [7_000_000] * 30 + [7_002_000] * 70  # 2 ms of CPU wait between ticks 29 and 30
    wait_us[70:] = [7_002_500] * 30  # 0.5 ms more at tick 70: under the 1 ms that counts
    meter.raw = {"steal": [f"cpu  10 0 20 30 0 0 5 {value} 0 0\ncpu0 1 2".encode() for value in steal],
                 "wait": [f"some avg10=0.00 avg60=0.00 avg300=0.00 total={v}\nfull avg10=0.00 total=0".encode()
                          for v in wait_us]}
    report = meter.report(np.array([10, 27, 39, 40, 70, 79, 80]))
    assert report["steal_s"] == pytest.approx(1 / os.sysconf("SC_CLK_TCK"), rel=1e-12)
    assert report["ticks_with_steal_near"] == 0.4  # ticks 40-79
    assert report["missed_with_steal_near"] == 3  # 40, 70, 79
    assert report["cpu_wait_s"] == pytest.approx(2.5e-3, rel=1e-12)
    assert report["ticks_with_cpu_wait_near"] == 0.06  # ticks 27-32
    assert report["missed_with_cpu_wait_near"] == 1  # 27
    assert report["missed_with_neither"] == 3  # 10, 39, 80


def test_rl_training(tmp_path):
    done = run_quick(tmp_path, "rl_training.py", "--out", "rl")
    assert "RMS mm" in done.stdout and "PSO-PID" in done.stdout


def test_rl_throughput(tmp_path, capsys):
    """In process (torch and SB3 are loaded once for the suite): each case on both paths."""
    assert load_script("rl_throughput.py").main(["--quick", "--output", str(tmp_path / "rl.json")]) == 0
    rows = json.loads((tmp_path / "rl.json").read_text())["env_steps_per_second"]
    assert [r["case"] for r in rows] == ["env only", "SAC collecting", "SAC learning", "PPO"]
    assert all(r[clock][path] > 0 for r in rows for clock in ("wall", "cpu") for path in ("DummyVecEnv", "SB3VecEnv"))
    assert "DummyVecEnv   SB3VecEnv" in capsys.readouterr().out


def test_sine_study(tmp_path):
    done = run_quick(tmp_path, "sine_study.py", "--output", "sine.json")
    (row,) = json.loads((tmp_path / "sine.json").read_text())
    assert (row["amplitude_m"], row["frequency_hz"], row["offset_m"], row["masses_kg"]) == (0.03, 0.1, 0.05, [3.5])
    assert set(row["controllers"]) == {"PID hand-tuned", "PID PSO", "PID-DNN"}
    assert "masses [3.5] kg" in done.stdout and " 20- 80 0.1" in done.stdout


def test_sine_study_reports_what_the_comparison_measures_on_that_sine():
    from pam_gym.signals.references import Sine
    from controllers.pid_dnn.pipeline import compare

    sine_study = load_script("sine_study.py").sine_study

    sine, masses = (0.03, 0.1, 0.05), (4.5,)
    rows = sine_study([sine], masses, duration=12.0, warmup=1.0)
    peer, _ = compare(output=None, masses=masses, duration=12.0, warmup=1.0,
                      sine=Sine(amplitude=sine[0], frequency=sine[1], offset=sine[2]))
    (row,) = rows
    for r in (r for r in peer if r["reference"] == "sine"):
        mine = row["controllers"][r["controller"]]
        assert mine["itae_mm_s2"] == r["itae_mm_s2"][0] and mine["rms_error_mm"] == r["rms_error_mm"][0]
        assert mine["action_variation_mm2_s"] == r["action_variation_mm2_s"][0]
        assert mine["max_error_percent"] == r["max_error_percent"][0]
    c = row["controllers"]
    assert row["hand_ratio"] == c["PID hand-tuned"]["itae_mm_s2"] / c["PID-DNN"]["itae_mm_s2"]
    assert row["below_pso"] == (c["PID-DNN"]["itae_mm_s2"] < c["PID PSO"]["itae_mm_s2"])
    assert row["all_hold"] == all(row[k] for k in ("below_pso", "hand_ratio_ok", "rms_below_hand", "max_error_ok",
                                                   "variation_ok"))
    with pytest.raises(ValueError, match="duration = 6.0 s: .* at least 12 s"):
        compare(output=None, masses=masses, duration=6.0)


def test_sine_study_judges_a_controller_against_itself_as_no_better():
    from controllers import HAND_TUNED_GAINS, PID

    sine_study = load_script("sine_study.py").sine_study
    hand = PID(**HAND_TUNED_GAINS)
    (row,) = sine_study([(0.04, 0.05, 0.05)], (5.0,), duration=4.0, warmup=1.0,
                        policies={"PID hand-tuned": hand, "PID PSO": PID(**HAND_TUNED_GAINS), "PID-DNN": hand})
    assert row["hand_ratio"] == 1.0
    assert not row["below_pso"] and not row["hand_ratio_ok"] and not row["rms_below_hand"] and not row["all_hold"]
    assert row["max_error_ok"] and row["variation_ok"]  # the same action variation is within 1.5x of itself
    with pytest.raises(ValueError, match="needs the policies"):
        sine_study([(0.04, 0.05, 0.05)], (5.0,), policies={"PID-DNN": hand})
    # 10-90 mm at 0.07 Hz asks 3.5 kg for more speed than the full opening gives
    with pytest.raises(ValueError, match=r"frequency 0.07 Hz.* not feasible at 3.5 kg: .* at most 14.0 mm/s"):
        sine_study([(0.04, 0.05, 0.05), (0.04, 0.07, 0.05)], (6.0, 3.5))


def test_adaptation_study_tunes_eta_and_judges_both(tmp_path):
    run_quick(tmp_path, "adaptation_study.py", "--output", "adaptation")
    gains = json.loads((tmp_path / "adaptation/gains_eta.json").read_text())
    assert set(gains["parameters"]) == {"kp", "ki", "kd", "eta"} and gains["parameters"]["eta"] > 0
    rows = json.loads((tmp_path / "adaptation/summary.json").read_text())["rows"]
    assert [(r["controller"], r["reference"]) for r in rows] == [
        ("PID-DNN", "sine"), ("PID-DNN", "trapezoid"), ("PID-DNN + eta", "sine"), ("PID-DNN + eta", "trapezoid")]


def test_interval_study(tmp_path):
    done = run_quick(tmp_path, "interval_study.py", "--data", "data", "--output", "interval.json")
    (row,) = json.loads((tmp_path / "interval.json").read_text())
    assert row["interval_ms"] == 100.0 and row["validation_rms_mm2"] > 0
    assert set(row["tuned_gains"]) == {"kp", "ki", "kd"}
    assert all(np.isfinite(row[k]) for k in ("hand_gains_itae_sine", "hand_gains_itae_trapezoid", "tuned_itae_sine",
                                             "tuned_itae_trapezoid"))
    assert (tmp_path / "data/aprbs_1.npz").exists() and "100 ms: validation RMS" in done.stdout
