"""Recordings as Minari datasets (issue 26, item 6): simulated and emulated-bench recordings exported,
loaded back with minari itself, and compared with what the environments returned."""

from __future__ import annotations

import importlib.util
import sys

import gymnasium as gym
import numpy as np
import pytest

import pam_gym  # noqa: F401  (registers the environments)
from controllers import PID
from pam_gym import Recording, Sensing
from pam_gym.evaluation import evaluate
from pam_gym.hardware.calibration import Calibration
from pam_gym.recording_minari import OBSERVATION_COLUMNS, export_minari, load_recordings
from pam_gym_cli.main import main

needs_minari = pytest.mark.skipif(any(importlib.util.find_spec(m) is None for m in ("minari", "h5py", "PIL")),
                                  reason="minari with HDF5 storage is not installed (extra [minari])")

GAINS = {"kp": 2.0, "ki": 6.0, "kd": 0.1}
META = {"author": "pam-gym tests", "author_email": "tests@example.org", "code_permalink": "tests/",
        "algorithm_name": "PID"}
#: The emulated bench's default wiring (BenchTruth()), so that the env need not calibrate first
TRUE_CALIBRATION = Calibration.nominal(excitation_v=9.8, position_zero_v=0.5, position_gain_v_per_m=90.0,
                                       pressure_zero_v=4.05e-3 * 250.0, neutral_voltage=5.05,
                                       safe_voltage=5.05 - (0.4 + 0.5 * 4.6))


@pytest.fixture(autouse=True)
def datasets(tmp_path, monkeypatch):
    """Every test's datasets in its own folder (minari reads MINARI_DATASETS_PATH at each call)."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    return tmp_path / "datasets"


def run_episode(env, seed: int, fault_at: int | None = None):
    """One PID episode, and what the env returned: observations, rewards, terminated, truncated."""
    pid = PID(**GAINS)
    pid.attach(env)
    obs, _ = env.reset(seed=seed)
    observations, rewards = [obs], []
    while True:
        if fault_at is not None and len(rewards) == fault_at:
            env.unwrapped.backend.inject("wire_break")
        obs, reward, terminated, truncated, _ = env.step(pid.predict(obs)[0])
        observations.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            return np.array(observations), np.array(rewards), terminated, truncated


def episodes(dataset_id: str):
    import minari

    dataset = minari.load_dataset(dataset_id)  # read back by minari itself, from the files
    return dataset, list(dataset.iterate_episodes())


@needs_minari
def test_simulated_recordings_round_trip(datasets):
    env = gym.make("PAMPosition-v0", episode_seconds=0.1, sensing=Sensing.bench())
    recording = evaluate(PID(**GAINS), env, seed=3).recording
    observations, rewards, _, _ = run_episode(env, seed=3)  # the same episode: what the env returned
    vector = gym.make_vec("PAMPosition-v0", num_envs=2, vectorization_mode="vector_entry_point",
                          episode_seconds=0.05)
    batch = evaluate(PID(**GAINS), vector, seed=[1, 2]).recording
    path = recording.save(datasets.parent / "sim.npz")

    export_minari([path, batch], "pam/sim-pid-v0", **META)
    dataset, (first, *members) = episodes("pam/sim-pid-v0")
    assert dataset.total_episodes == 3 and dataset.total_steps == 100 + 2 * 50
    assert dataset.action_space == gym.spaces.Box(-6.28, 6.28, (1,), np.float64)

    # the observation's columns are the recording's channels, bit for bit, the previous action 0 at the reset
    for episode, member in ((first, recording), *zip(members, (batch.member(0), batch.member(1)))):
        columns = [getattr(member, name) for name, _ in OBSERVATION_COLUMNS[:-1]]
        columns.append(np.concatenate(([0.0], member.action_applied[:-1])))
        np.testing.assert_array_equal(episode.observations, np.stack(columns, axis=1))
        np.testing.assert_array_equal(episode.actions[:, 0], member.action_applied[:-1])
        assert not episode.terminations.any() and episode.truncations.tolist() == [False] * (len(episode) - 1) + [True]
    # ... and they are what the env observed, decoded to SI (float32 there, float64 here)
    layout = env.unwrapped.observation_layout
    for k, name in enumerate(("position", "velocity", "pressure", "reference", "previous_action")):
        expected = layout.si(observations, name) * (1e6 if name == "previous_action" else 1.0)
        np.testing.assert_allclose(first.observations[:, k], expected, rtol=1e-6, atol=1e-9)
    # the env's own rewards, within the float32 rounding of the measured position the recording keeps
    np.testing.assert_allclose(first.rewards, rewards, rtol=2e-5, atol=1e-12)
    assert not np.array_equal(first.rewards, rewards)  # (a check that compared the env with itself would be equal)

    # and back: the recordings, equal to the exported ones
    back = load_recordings("pam/sim-pid-v0")
    assert back[0] == Recording.load(path) and back[1] == batch.member(0) and back[2] == batch.member(1)


@needs_minari
def test_bench_recordings_round_trip_with_a_fault(tmp_path):
    env = gym.make("PAMPositionHardware-v0", backend="emulated", episode_seconds=0.1,
                   calibration=TRUE_CALIBRATION, recording_dir=tmp_path / "episodes")
    _, rewards, terminated, truncated = run_episode(env, seed=0)
    assert truncated and not terminated
    _, faulted_rewards, terminated, _ = run_episode(env, seed=1, fault_at=5)  # a wire breaks at the 6th step
    assert terminated
    env.close()
    files = sorted((tmp_path / "episodes").glob("episode_*.npz"))
    assert [Recording.load(f).metadata["ended"] for f in files] == ["truncated", "fault"]

    export_minari(files, "bench-pid-v0", **META)
    _, (whole, faulted) = episodes("bench-pid-v0")
    # on a bench the recording keeps the measured position as the env had it: its rewards, bit for bit
    np.testing.assert_array_equal(whole.rewards, rewards)
    assert whole.truncations[-1] and not whole.terminations.any()
    # the step that read the broken wire is recorded and ends the episode terminated; the env gave it reward 0,
    # the dataset the reward of what was read (a recording does not tell a faulted step from a good one)
    assert len(faulted) == 6 and faulted_rewards[5] == 0.0 and faulted.rewards[5] < faulted.rewards[4]
    np.testing.assert_array_equal(faulted.rewards[:5], faulted_rewards[:5])
    assert faulted.terminations.tolist() == [False] * 5 + [True] and not faulted.truncations.any()
    assert sorted(whole.infos["extras"]) == sorted(Recording.load(files[0]).extras)
    assert load_recordings("bench-pid-v0") == [Recording.load(f) for f in files]


@needs_minari
def test_bad_exports_refused_before_anything_is_written(tmp_path, datasets):
    recording = evaluate(PID(**GAINS), gym.make("PAMPosition-v0", episode_seconds=0.01), seed=0).recording
    with pytest.raises(ValueError, match=r"dataset_id = 'no version' is not a Minari dataset id"):
        export_minari([recording], "no version")
    export_minari([recording], "taken-v0", **META)
    with pytest.raises(ValueError, match=r"dataset_id = 'taken-v0' is taken"):
        export_minari([recording], "taken-v0", **META)
    wide = evaluate(PID(**GAINS), gym.make("PAMPosition-v0", episode_seconds=0.01,
                                           params=pam_gym.PAMParams(max_valve_area=8e-6)), seed=0).recording
    with pytest.raises(ValueError, match=r"different valve limits .* one dataset has one action space"):
        export_minari([recording, wide], "mixed-v0")
    bare = Recording(t=recording.t, reference=recording.reference, position_measured=recording.position_measured,
                     velocity_measured=recording.velocity_measured, pressure_measured=recording.pressure_measured,
                     action=recording.action, action_applied=recording.action_applied)
    with pytest.raises(ValueError, match=r"recording 0: its metadata names no valve limit"):
        export_minari([bare], "bare-v0")
    assert sorted(p.name for p in datasets.iterdir()) == ["taken-v0"]


@needs_minari
def test_cli_export_minari(tmp_path, datasets, capsys):
    path = evaluate(PID(**GAINS), gym.make("PAMPosition-v0", episode_seconds=0.01), seed=0).recording.save(
        tmp_path / "a.npz")
    assert main(["export-minari", str(path), str(path), "--dataset-id", "pam/cli-v1", "--author", "a",
                 "--author-email", "a@example.org", "--code-permalink", "x", "--algorithm-name", "PID"]) == 0
    assert capsys.readouterr().out == f"pam/cli-v1: 2 episode(s), 20 steps in {datasets / 'pam' / 'cli-v1'}\n"
    assert main(["export-minari", str(path), "--dataset-id", "pam/cli-v1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pam-gym export-minari: error: dataset_id = 'pam/cli-v1' is taken") and err.count("\n") == 1


@pytest.mark.parametrize("missing", ["minari", "h5py"])
def test_without_the_extra_the_command_says_how_to_install_it(tmp_path, capsys, monkeypatch, missing):
    monkeypatch.setitem(sys.modules, missing, None)  # as if not installed: importing it fails
    (tmp_path / "a.npz").write_text("not read: the check comes first")
    assert main(["export-minari", str(tmp_path / "a.npz"), "--dataset-id", "x-v0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pam-gym export-minari: error: Minari datasets need the extra [minari] "
                          "(pip install 'pam-gym[minari]')") and missing in err and err.count("\n") == 1


def test_minari_is_imported_by_one_module_only():
    from test_architecture import ROOT, imports, python_files

    candidates = [path for folder in ("pam_gym", "controllers", "pam_experiment", "pam_gym_cli")
                  for path in python_files(folder) if "minari" in path.read_text()]  # parse only these
    importers = {str(path.relative_to(ROOT)) for path in candidates
                 for module, _, _ in imports(path) if module.split(".")[0] == "minari"}
    assert importers == {"pam_gym/recording_minari.py"}
