"""The ``pam-gym`` command line, run in process with tiny budgets: every subcommand, resume, the errors."""

from __future__ import annotations

import argparse
import functools
import importlib.metadata
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import pam_gym
from pam_gym.physics.analysis import speed_limits
from pam_gym.physics.params import PAMParams
from pam_gym_cli.main import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
#: The tiny tuning run of these tests: 3 particles, 3 scenarios of 0.3 s.
TUNE = ["tune", "--swarm", "3", "--duration", "0.3", "--output", "x.json", "--plot", "p.png", "--checkpoint", "c.json"]


@pytest.fixture(autouse=True)
def in_tmp(tmp_path, monkeypatch):
    """Every test in its own folder: relative paths (and the default outputs) land there, not in the checkout."""
    monkeypatch.chdir(tmp_path)


def usage_error(capsys, argv: list[str]) -> str:
    """The error line of an argparse error (exit status 2, no work done, no traceback)."""
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    out, err = capsys.readouterr()
    assert exit_.value.code == 2
    assert out == "" and "Traceback" not in err
    assert err.startswith("usage: pam-gym")
    return err.strip().splitlines()[-1]


# --------------------------------------------------------------------------- the parser


def actions(parser: argparse.ArgumentParser):
    """Every action of the parser and of its subcommands, and the pseudo-actions that list the subcommands."""
    for action in parser._actions:
        yield action
        if isinstance(action, argparse._SubParsersAction):
            yield from action._choices_actions
            for sub in action.choices.values():
                yield from actions(sub)


def test_every_option_has_help():
    listed = [a for a in actions(build_parser()) if not isinstance(a, argparse._HelpAction)]
    assert len(listed) > 15
    missing = [a.option_strings or a.dest for a in listed if not (isinstance(a.help, str) and a.help.strip())]
    assert missing == []


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out == f"pam-gym {pam_gym.__version__}\n"
    assert pam_gym.__version__ == importlib.metadata.version("pam-gym")  # the code and the installed package agree


def test_entry_point_runs():
    script = Path(sys.executable).with_name("pam-gym")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "pam_gym_cli"]
    done = subprocess.run([*command, "--version"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout == f"pam-gym {pam_gym.__version__}\n"


# --------------------------------------------------------------------------- analyse


@pytest.mark.parametrize("preset, params", [("default", PAMParams()), ("paper", PAMParams.paper()),
                                            ("bench", PAMParams.bench())])
def test_analyse_rows_hold_the_limits_at_their_own_position(capsys, preset, params):
    assert main(["analyse", "--preset", preset]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"preset: {preset}\n")
    rows = [[float(v) for v in line.split()] for line in out.splitlines()
            if re.fullmatch(r"\s*[\d.]+(\s+[\d.]+){3}", line)]
    assert [r[0] for r in rows] == pytest.approx(np.linspace(0.0, params.stroke, 5) * 1e3, abs=0.05)
    for x_mm, hold_kpa, rise, descent in rows:
        x = x_mm * 1e-3
        alone = speed_limits(params, np.array([x]))  # computed at this position only
        assert hold_kpa == pytest.approx(params.holding_gauge_pressure(x) / 1e3, abs=0.051)
        assert rise == pytest.approx(alone.rise[0] * 1e3, abs=0.051)
        assert descent == pytest.approx(alone.descent[0] * 1e3, abs=0.051)
    assert "sine: feasible" in out


# --------------------------------------------------------------------------- compare and tune


def test_compare_writes_its_tables(capsys, tmp_path):
    assert main(["compare", "--duration", "0.5", "--output", "tables/cmp"]) == 0
    out = capsys.readouterr().out
    assert "Controller comparison, 0.5 s per scenario" in out
    assert (tmp_path / "tables/cmp.csv").is_file()
    assert json.loads((tmp_path / "tables/cmp.json").read_text())


def tuned_line(out: str) -> re.Match:
    """The 'tuned in ...' line: this run's seconds and, when resumed, the total."""
    match = re.search(r"^tuned in ([\d.]+) s( in this run, ([\d.]+) s over all the runs of c\.json)? "
                      r"\((\d+) evaluations\)", out, re.MULTILINE)
    assert match, out
    return match


def test_tune_then_resume_reports_this_run_and_the_total(capsys, tmp_path):
    assert main([*TUNE, "--iterations", "2"]) == 0
    out = capsys.readouterr().out
    first = tuned_line(out)
    assert first.group(2) is None and first.group(4) == "9"
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((tmp_path / "x.json").read_text())["nfev"] == 9
    stored = json.loads((tmp_path / "c.json").read_text())["seconds"]

    assert main([*TUNE, "--iterations", "3"]) == 0  # one more iteration
    out = capsys.readouterr().out
    assert "resuming from c.json" in out
    again = tuned_line(out)
    assert again.group(4) == "12"
    saved = json.loads((tmp_path / "x.json").read_text())
    assert saved["total_seconds"] == pytest.approx(stored + saved["seconds"], rel=1e-12)
    assert float(again.group(1)) == pytest.approx(saved["seconds"], abs=0.051)
    assert float(again.group(3)) == pytest.approx(saved["total_seconds"], abs=0.051)


def test_resume_under_other_options_is_refused_before_any_work(capsys, tmp_path):
    assert main([*TUNE, "--iterations", "1", "--no-plot"]) == 0
    capsys.readouterr()
    written = (tmp_path / "c.json").read_text()
    assert main([*TUNE, "--iterations", "2", "--duration", "0.5"]) == 2
    out, err = capsys.readouterr()
    assert "tuned in" not in out and "Traceback" not in err
    assert err.count("\n") == 1
    assert err.startswith("pam-gym tune: error: cannot resume from c.json: it was written with other options "
                          "(problem.scenarios[0].duration: checkpoint 0.3, this call 0.5;")
    assert "delete the file to start afresh, or rerun with the options it was written with" in err
    assert (tmp_path / "c.json").read_text() == written


def test_corrupt_checkpoint_is_one_line_naming_the_file(capsys, tmp_path):
    (tmp_path / "c.json").write_text('{"format": "pam-gym-pso-checkpoint", "version": 2, "iter')
    assert main([*TUNE, "--iterations", "2"]) == 2
    out, err = capsys.readouterr()
    assert "tuned in" not in out and err.count("\n") == 1
    assert err.startswith("pam-gym tune: error: c.json is not a PSO checkpoint: not JSON (")
    assert err.endswith("; delete it to start afresh\n")
    assert not (tmp_path / "x.json").exists()


def test_ctrl_c_ends_tune_with_one_line_and_the_run_resumes(capsys, monkeypatch):
    from controllers.tuning import SwarmCost

    original = SwarmCost.__call__

    def ctrl_c_after_the_initial_swarm(self, x):
        if self.evaluations:
            raise KeyboardInterrupt
        return original(self, x)

    monkeypatch.setattr(SwarmCost, "__call__", ctrl_c_after_the_initial_swarm)
    assert main([*TUNE, "--iterations", "2", "--no-plot"]) == 130
    out, err = capsys.readouterr()
    assert err.splitlines()[-1] == ("pam-gym tune: interrupted; c.json holds the last completed iteration: "
                                    "run the same command again to resume")
    assert "Traceback" not in err and "tuned in" not in out
    monkeypatch.setattr(SwarmCost, "__call__", original)
    assert main([*TUNE, "--iterations", "2", "--no-plot"]) == 0
    out = capsys.readouterr().out
    assert "resuming from c.json" in out and tuned_line(out).group(4) == "9"


def test_ctrl_c_without_checkpoint(capsys, monkeypatch):
    import pam_experiment.comparison

    def interrupted(**kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pam_experiment.comparison, "run_comparison", interrupted)
    assert main(["compare"]) == 130
    assert capsys.readouterr().err == "pam-gym compare: interrupted\n"


# --------------------------------------------------------------------------- invalid values


@pytest.mark.parametrize("argv, message", [
    (["tune", "--duration", "-5"], "argument --duration: -5 s is outside the allowed range [0.001, inf) s"),
    (["tune", "--duration", "nan"], "argument --duration: nan s is outside the allowed range [0.001, inf) s"),
    (["compare", "--duration", "inf"], "argument --duration: inf s is outside the allowed range [0.001, inf) s"),
    (["compare", "--duration", "0.0001"], "argument --duration: 0.0001 s is outside the allowed range"),
    (["tune", "--duration", "ten"], "argument --duration: 'ten' is not a number of seconds; the allowed range "
                                    "[0.001, inf) s"),
    (["tune", "--swarm", "0"], "argument --swarm: 0 is outside the allowed range [2, inf) of the swarm size"),
    (["tune", "--swarm", "1"], "argument --swarm: 1 is outside the allowed range [2, inf)"),
    (["tune", "--swarm", "2.5"], "argument --swarm: '2.5' is not an integer; the swarm size must be in the "
                                 "allowed range [2, inf)"),
    (["tune", "--iterations", "0"], "argument --iterations: 0 is outside the allowed range [1, inf) of the "
                                    "iterations"),
    (["tune", "--seed", "-1"], "argument --seed: -1 is outside the allowed range [0, inf) of the seed"),
    (["analyse", "--preset", "lab"], "argument --preset: invalid choice: 'lab'"),
], ids=lambda v: " ".join(v) if isinstance(v, list) else None)
def test_invalid_value_is_a_usage_error(capsys, argv, message):
    line = usage_error(capsys, argv)
    assert line.startswith(f"pam-gym {argv[0]}: error: ")
    assert message in line


@pytest.mark.parametrize("argv, message", [
    (["tune", "--output", "afile/x.json"], "argument --output: cannot write afile/x.json: {tmp}/afile is a file, "
                                           "not a folder"),
    (["tune", "--plot", "afile/deeper/p.png"], "argument --plot: cannot write afile/deeper/p.png: {tmp}/afile is "
                                               "a file, not a folder"),
    (["tune", "--checkpoint", "afile/c.json"], "argument --checkpoint: cannot write afile/c.json: {tmp}/afile is "
                                               "a file, not a folder"),
    (["tune", "--checkpoint", "folder"], "argument --checkpoint: folder is a folder; expected a file path"),
    (["tune", "--output", "folder"], "argument --output: folder is a folder; expected a file path"),
    (["tune", "--plot", "p.txt"], "argument --plot: p.txt has no image suffix matplotlib writes; allowed: "),
    (["compare", "--output", "afile/cmp"], "argument --output: cannot write afile/cmp: {tmp}/afile is a file"),
    (["bench", "--out", "afile"], "argument --out: cannot write in the folder afile: {tmp}/afile is a file, "
                                  "not a folder"),
    (["throughput", "--output", "folder"], "argument --output: folder is a folder; expected a file path"),
], ids=lambda v: " ".join(v) if isinstance(v, list) else None)
def test_unwritable_output_is_refused_before_any_work(capsys, tmp_path, argv, message):
    (tmp_path / "afile").write_text("")
    (tmp_path / "folder").mkdir()
    line = usage_error(capsys, argv)
    assert message.format(tmp=tmp_path) in line


def test_plot_without_matplotlib_is_refused_and_no_plot_needs_none(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib.backend_bases", None)  # its import now fails
    line = usage_error(capsys, ["tune", "--plot", "p.png"])
    assert line.endswith('argument --plot: drawing p.png needs matplotlib, which is not installed: '
                         'pip install "pam-gym[plot]"; or pass --no-plot')
    assert build_parser().parse_args(["tune", "--no-plot"]).plot is None


def test_record_writes_loadable_excitation_recordings(tmp_path, capsys):
    from pam_gym.recording import Recording

    assert main(["record", "--output-dir", str(tmp_path), "--seeds", "4", "--duration", "0.5", "--no-eq21",
                 "--preset", "default"]) == 0
    rec = Recording.load(tmp_path / "aprbs_4.npz")
    assert rec.num_samples == 501 and rec.metadata["excitation"]
    assert np.max(np.abs(rec.action_applied)) <= 6.28 and np.ptp(rec.action_applied) > 0.0


def test_record_with_the_dead_band_compensated(tmp_path):
    """--compensate-deadband reaches the environment: the same excitation then moves the bench
    preset's muscle otherwise, and the recording says how it was made (the pipeline reuses a
    recording only when that matches)."""
    from pam_gym.recording import Recording
    from controllers.pid_dnn.pipeline import recording_mismatch

    runs = {}
    for flag in (False, True):
        folder = tmp_path / str(flag)
        argv = ["record", "--output-dir", str(folder), "--seeds", "4", "--duration", "2", "--no-eq21"]
        assert main(argv + ["--compensate-deadband"] * flag) == 0
        runs[flag] = Recording.load(folder / "aprbs_4.npz")
        assert runs[flag].metadata["data"]["compensate_deadband"] is flag
        path = folder / "aprbs_4.npz"
        assert recording_mismatch(path, duration=2.0, compensate_deadband=flag) is None
        assert recording_mismatch(path, duration=2.0, compensate_deadband=not flag) == (
            f"{path} was made with compensate_deadband {flag} (this run: {not flag})")
    assert np.array_equal(runs[False].action_applied, runs[True].action_applied)
    assert np.abs(runs[False].position - runs[True].position).max() > 5e-4  # 0.9 mm in 2 s


@pytest.mark.parametrize("argv, message", [
    (["record", "--mass", "0"], "--mass: 0 kg is outside the allowed range (0, inf)"),
    (["record", "--seeds", "1,-2"], "--seeds: 1,-2: seeds must be integers"),
    (["train-dnn", "--interval", "-0.1"], "--interval: -0.1 s is outside the allowed range k * 1 ms, from 0.001 to"),
    (["train-dnn", "--epochs", "0"], "--epochs: 0 is outside the allowed range [1, inf)"),
])
def test_pid_dnn_commands_reject_bad_values(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


# --------------------------------------------------------------------------- identify


@pytest.fixture(scope="module")
def excitation_files(tmp_path_factory):
    """Two 4 s APRBS recordings of a plant with a heavier mass and less damping, saved as files."""
    import gymnasium as gym

    from controllers.pid_dnn.data import record_excitation
    from pam_gym.signals.excitations import APRBS

    folder = tmp_path_factory.mktemp("identify")
    from pam_gym import Sensing

    truth = PAMParams.bench(mass=5.6, damping=150.0)
    env = gym.make("PAMPosition-v0", params=truth, sensing=Sensing.bench(), episode_seconds=4.0)
    paths = []
    for seed in (1, 2):
        path = folder / f"aprbs_{seed}.npz"
        record_excitation(APRBS(4.0, seed=seed), env, seed=seed, path=path)
        paths.append(str(path))
    return paths


def test_identify_prints_the_table_and_writes_the_parameter_file(capsys, excitation_files):
    fitting, held_out = excitation_files
    assert main(["identify", fitting, "--fit", "mass,damping", "--output", "fitted.json", "--validate", held_out,
                 "--plot", "fit.png"]) == 0
    out, err = capsys.readouterr()
    assert "fitting mass, damping to 1 recording(s)" in out and "iteration 1:" in err  # a status line, logged
    assert re.search(r"^mass +5 +5\.\d+ .*\] +kg$", out, re.M) and "95 % interval" in out
    assert re.search(r"held-out .*aprbs_2\.npz: position NRMSE \d+\.\d+ %", out)
    fitted = PAMParams.load("fitted.json")
    assert fitted.mass == pytest.approx(5.6, rel=0.01) and fitted.damping == pytest.approx(150.0, rel=0.03)
    assert Path("fit.png").stat().st_size > 10_000 and "saved fit.png" in out


def test_identify_errors(capsys, excitation_files, tmp_path):
    assert "cannot fit gravity" in usage_error(capsys, ["identify", excitation_files[0], "--fit", "mass,gravity"])
    missing = usage_error(capsys, ["identify", "missing.npz", "--fit", "mass"])
    assert "missing.npz is not a file (no such file)" in missing
    assert "required: --fit" in usage_error(capsys, ["identify", excitation_files[0]])
    Path("bad.json").write_text("{}")
    assert main(["identify", excitation_files[0], "--fit", "mass", "--initial", "bad.json", "--no-plot"]) == 2
    assert "bad.json is not a pam-gym parameter file" in capsys.readouterr().err


# --------------------------------------------------------------------------- a command line that never loses work


@pytest.mark.parametrize("argv, message", [
    (["train-dnn", "--record-seconds", "5"], "argument --record-seconds: 5 s is outside the allowed range [30, inf) s"),
    (["train-dnn", "--interval", "0.0015"], "argument --interval: 0.0015 s is not a whole multiple of the 1 ms "
                                            "control period; the allowed range k * 1 ms, from 0.001 to 0.285 s"),
    (["train-dnn", "--interval", "0.286"], "argument --interval: 0.286 s is outside the allowed range k * 1 ms, "
                                           "from 0.001 to 0.285 s"),
    (["record", "--dt", "2"], "argument --dt: 2 s is outside the allowed range (0, 1] of the control period"),
], ids=lambda v: " ".join(v) if isinstance(v, list) else None)
def test_settings_that_would_fail_after_the_work_are_refused_at_parse_time(capsys, argv, message):
    assert message in usage_error(capsys, argv)


def test_train_dnn_accepts_the_bounds_it_names():
    args = build_parser().parse_args(["train-dnn", "--record-seconds", "30", "--interval", "0.285"])
    assert (args.record_seconds, args.interval) == (30.0, 0.285)


def test_the_longest_interval_is_where_a_sample_and_its_guards_still_fit_a_block():
    from controllers.pid_dnn.data import BLOCK_SECONDS, longest_interval, sample_span

    longest = longest_interval(1e-3)
    # the default cut-off 1 / (4 Ts) puts a guard of 16 Ts each side of a sample's 3 Ts: 35 Ts < 10 s
    assert longest == pytest.approx(0.285) and 35 * longest < BLOCK_SECONDS <= 35 * (longest + 1e-3)
    assert sample_span(longest, 1e-3) == pytest.approx(35 * longest)


def _fake_training(monkeypatch, calls):
    """The pipeline's training and tuning stages replaced: training writes a network whose file holds
    the wall time (as the real one does); each tuning, the first time, writes its checkpoint and is
    interrupted, and the second time finishes with a gains file as the real one writes it."""
    import time
    from types import SimpleNamespace

    from controllers.pid_dnn import pipeline
    from controllers.pid_dnn.model import DNN
    from controllers.tuning import bench_scenarios

    def train(recordings, output, **kwargs):
        network = DNN.random(0.1, seed=0)
        network.training = {"seconds": time.perf_counter()}
        network.save(output)
        return SimpleNamespace(report={})

    def tune(network, output, *, controller, checkpoint, resume, swarm_size, iterations, seed, duration,
             compensate_deadband, **kwargs):
        calls.append((controller, Path(checkpoint).name, resume))
        if not Path(checkpoint).exists():
            Path(checkpoint).write_text("{}")
            raise KeyboardInterrupt
        scenarios = [s.describe() for s in bench_scenarios(duration, compensate_deadband=compensate_deadband)]
        result = SimpleNamespace(parameters={"kp": 1.0}, swarm_size=swarm_size, iterations=iterations, seed=seed,
                                 scenarios=scenarios)
        doc = pipeline._gains_document(result, controller, None if network is None else Path(network), {})
        Path(output).write_text(json.dumps(doc))

    monkeypatch.setattr(pipeline, "train", train)
    monkeypatch.setattr(pipeline, "tune", tune)


def test_the_pipeline_reuses_what_matches_and_resumes_each_tuning_stage(caplog, monkeypatch, tmp_path):
    import logging

    from controllers.pid_dnn.pipeline import pipeline

    def said() -> str:
        text = caplog.text
        caplog.clear()
        return text

    caplog.set_level(logging.INFO, logger="controllers.pid_dnn.pipeline")
    calls: list = []
    _fake_training(monkeypatch, calls)
    run = functools.partial(pipeline, tmp_path, swarm_size=2, iterations=1, duration=0.1, evaluate=False)
    with pytest.raises(KeyboardInterrupt):
        run(record_seconds=0.1)  # Ctrl-C in the PID-DNN's tuning
    assert "recording afresh: there is no" in said()
    with pytest.raises(KeyboardInterrupt):
        run(record_seconds=0.1)  # the network is trained again: a new file, the same weights; Ctrl-C in the PID's
    assert "reusing" in said()
    run(record_seconds=0.1)
    out = said()
    assert f"reusing {tmp_path / 'default_gains.json'} (this network, the same budget" in out
    piddnn = [c for c in calls if c[0] == "PID-DNN"]
    assert len(piddnn) == 2 and piddnn[0][1] == piddnn[1][1] and [c[2] for c in piddnn] == [False, True]
    assert [c[2] for c in calls if c[0] == "PID"] == [False, True]
    assert not list(tmp_path.glob("*.ckpt"))  # finished: nothing left to resume
    run(record_seconds=0.2)
    assert (f"recording afresh: {tmp_path / 'data' / 'aprbs_1.npz'} was made with duration_s 0.1 (this run: 0.2)"
            in said())


def test_the_network_key_is_its_weights_not_its_training_record(tmp_path):
    from controllers.pid_dnn.model import DNN
    from controllers.pid_dnn.pipeline import network_key

    network = DNN.random(0.1, seed=0)
    keys = []
    for seconds in (1.0, 2.0):
        network.training = {"seconds": seconds}
        keys.append(network_key(network.save(tmp_path / f"{seconds}.json")))
    assert (tmp_path / "1.0.json").read_bytes() != (tmp_path / "2.0.json").read_bytes() and keys[0] == keys[1]
    assert network_key(DNN.random(0.1, seed=1).save(tmp_path / "other.json")) != keys[0]


def _one_line_error(capsys, argv, status=2) -> str:
    assert main(argv) == status
    out, err = capsys.readouterr()
    assert "Traceback" not in err and err.count("\n") == 1, err
    assert err.startswith(f"pam-gym {argv[0]}: error: ")
    return err.strip()


def test_bench_tuned_folder_is_checked_before_any_work(capsys, tmp_path):
    import shutil

    from pam_experiment.tuning import SHIPPED_DIR

    (tmp_path / "empty").mkdir()
    assert "empty lacks the tuned parameter files ['pso_pid_default.json'" in _one_line_error(
        capsys, ["bench", "--tuned", "empty", "--no-rl", "--no-figures"])
    shutil.copytree(SHIPPED_DIR, tmp_path / "broken")
    text = (tmp_path / "broken" / "smc_bench.json").read_text()
    (tmp_path / "broken" / "smc_bench.json").write_text(text[: len(text) // 2])  # a copy cut short
    assert "broken/smc_bench.json is not a tuned-parameter file: not JSON (" in _one_line_error(
        capsys, ["bench", "--tuned", "broken", "--no-rl", "--no-figures"])
    assert not Path("results").exists()


def test_bench_errors_name_what_is_missing(capsys, tmp_path):
    Path("cal.json").write_text("{}")
    assert ("no emulator listens at 127.0.0.1:1 ([Errno 111] Connection refused); start one with `pam-gym "
            "emulator --port 1`") in _one_line_error(
        capsys, ["record", "--hardware", "remote", "--port", "1", "--calibration", "cal.json", "--duration", "0.1"])
    Path("card.json").write_text('{"format": "pam-gym nidaq configuration", "version": 1, "dev')
    assert "--config card.json is not a pam-gym nidaq configuration: not JSON" in _one_line_error(
        capsys, ["calibrate", "--backend", "nidaqmx", "--config", "card.json", "--out", "c.json"])
    assert not Path("c.json").exists()


def test_identify_refuses_a_held_out_recording_with_non_finite_samples_before_the_fit(capsys, excitation_files):
    from pam_gym.recording import Recording

    rec = Recording.load(excitation_files[1])
    rec.position_measured[7] = np.inf
    rec.save("nan.npz")
    line = _one_line_error(capsys, ["identify", excitation_files[0], "--fit", "mass", "--validate", "nan.npz",
                                    "--no-plot"])
    assert line == ("pam-gym identify: error: nan.npz: channel position_measured has 1 non-finite sample(s), the "
                    "first inf at t = 0.007 s (sample 7); identification replays finite recordings only")


def test_ctrl_c_in_train_dnn_says_how_to_resume(capsys, monkeypatch):
    from controllers.pid_dnn import pipeline

    def interrupted(output_dir, **kwargs):
        (Path(output_dir) / "piddnn-0123.ckpt").write_text("{}")
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "pipeline", interrupted)
    Path("out").mkdir()
    assert main(["train-dnn", "--output-dir", "out"]) == 130
    assert capsys.readouterr().err == ("pam-gym train-dnn: interrupted; the PSO checkpoint(s) out/piddnn-0123.ckpt "
                                       "keep the last completed iteration: run the same command again to resume "
                                       "(without --no-resume)\n")


def _sweep(*extra):
    return ["sweep", "--executor", "inprocess", "--variations", "2", "--batch-size", "1", "--duration", "0.2",
            "--no-rl", "--no-plot", "--out", "sw", *extra]


def test_ctrl_c_in_a_sweep_keeps_the_finished_jobs_and_the_rerun_resumes(capsys, monkeypatch):
    import pam_gym.evaluation.sweep as sweep_module

    original, ran = sweep_module.run_job, []

    def counted(job, stop_after=None):
        if stop_after is not None and len(ran) == stop_after:
            raise KeyboardInterrupt
        ran.append(job.start)
        return original(job)

    monkeypatch.setattr(sweep_module, "run_job", lambda job: counted(job, stop_after=3))
    assert main(_sweep()) == 130
    err = capsys.readouterr().err
    assert err.splitlines()[-1] == ("pam-gym sweep: interrupted; 3 finished jobs are kept in sw/unfinished-jobs: "
                                    "run the same command again to resume")
    monkeypatch.setattr(sweep_module, "run_job", counted)
    assert main(_sweep()) == 0
    out = capsys.readouterr().out
    assert "resumed: 3 of 8 jobs from sw/unfinished-jobs" in out and len(ran) == 8  # 4 controllers x 2 batches
    assert not Path("sw/unfinished-jobs").exists()
    resumed = json.loads(Path("sw/sweep.json").read_text())["metrics"]
    main(_sweep("--out", "fresh"))
    assert json.loads(Path("fresh/sweep.json").read_text())["metrics"] == resumed


def test_sweep_gives_up_on_a_ray_address_where_nothing_listens(capsys):
    import time

    pytest.importorskip("ray")
    start = time.perf_counter()
    assert "no Ray cluster at 127.0.0.1:1: Connection refused; start one with `ray start --head`" in _one_line_error(
        capsys, _sweep("--executor", "ray", "--address", "127.0.0.1:1"))
    assert time.perf_counter() - start < 10.0
