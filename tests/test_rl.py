"""The stable-baselines3 agents (issue 10): training, agent files, the residual, the shipped agent."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from controllers import PID
from controllers.rl import ObservationNormaliser, RLAgent, load_agent, pretrained, save_agent
from controllers.rl.config import (CONTROL_PERIOD, ENVIRONMENT, RESIDUAL_LIMIT, RESIDUAL_PID_GAINS,
                                   validation_scenarios)
from controllers.rl.residual import ResidualPIDWrapper
from controllers.rl.training import TrainingSetupError, make_training_env, train
from pam_gym import PAMParams, PAMPositionEnv, PAMPositionVectorEnv, Sensing
from pam_gym.evaluation import Scenario, evaluate, run_scenarios
from pam_gym.signals.references import Sine

torch.set_num_threads(1)

# a training run small enough for a test: two short episodes' worth of steps
TINY_ENV = {**ENVIRONMENT, "episode_seconds": 0.2, "n_envs": 2}
TINY_SAC = {"learning_starts": 100, "batch_size": 32, "buffer_size": 2_000, "net_arch": [16, 16]}
TINY_VALIDATION = [Scenario("sine", "sine", duration=0.4, dt=CONTROL_PERIOD),
                   Scenario("bench", "sine", params=PAMParams.bench(), duration=0.4, dt=CONTROL_PERIOD,
                            sensing=Sensing.bench())]


def _train_tiny(out, steps=300, **kwargs):
    return train(out, algorithm="sac", residual=True, steps=steps, seed=3, eval_every=150, overrides=TINY_SAC,
                 environment=TINY_ENV, validation=TINY_VALIDATION, log=lambda text: None, **kwargs)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rl") / "run"
    return out, _train_tiny(out)


def test_training_smoke_run_saves_reloads_and_evaluates(tiny_run):
    out, summary = tiny_run
    assert summary["algorithm"] == "SAC" and summary["residual"] and summary["seed"] == 3
    assert summary["training_steps"] in (150, 300) and summary["total_steps"] == 300
    curve = (out / "learning_curve.csv").read_text().splitlines()
    assert curve[0].startswith("timesteps,wall_seconds,score_mm") and len(curve) == 3  # header + 2 validations
    agent = load_agent(out / "best")
    assert agent.name == "RL (SAC, residual)" and agent.dt == CONTROL_PERIOD and agent.algorithm == "SAC"
    table, results = run_scenarios(agent, TINY_VALIDATION)
    rms = [r.metrics["rms_error_mm"] for r in results.values()]
    assert np.all(np.isfinite(rms))
    # the validation the run recorded is the harness's own figure for that agent
    assert np.mean(rms) == pytest.approx(summary["validation_score_mm"], rel=1e-12)


def test_same_seed_same_agent_bit_for_bit(tiny_run, tmp_path):
    out, _ = tiny_run
    _train_tiny(tmp_path / "again")
    a, b = load_agent(out / "best"), load_agent(tmp_path / "again" / "best")
    for (name, p), (_, q) in zip(a.model.policy.state_dict().items(), b.model.policy.state_dict().items()):
        assert torch.equal(p, q), name
    assert np.array_equal(a.normaliser.mean, b.normaliser.mean) and np.array_equal(a.normaliser.var, b.normaliser.var)


def test_resume_continues_and_refuses_mismatch(tiny_run, tmp_path):
    out, _ = tiny_run
    with pytest.raises(TrainingSetupError, match="--resume"):
        _train_tiny(out)
    resumed = _train_tiny(out, steps=450, resume=True)
    assert resumed["total_steps"] == 450
    assert len((out / "learning_curve.csv").read_text().splitlines()) == 4
    with pytest.raises(TrainingSetupError, match=r"other settings \(residual: True -> False\)"):
        train(out, algorithm="sac", residual=False, steps=600, seed=3, eval_every=150, overrides=TINY_SAC,
              environment=TINY_ENV, validation=TINY_VALIDATION, resume=True, log=lambda text: None)
    with pytest.raises(TrainingSetupError, match="no checkpoint"):
        _train_tiny(tmp_path / "empty", resume=True)


def test_a_checkpoint_interrupted_while_written_leaves_the_previous_one_whole(tmp_path, monkeypatch):
    """Ctrl-C between the files of the second checkpoint: state.json still names the first, whose
    model is the one a run that stopped there saved (bit for bit), and the run resumes from it."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.vec_env import VecNormalize

    _train_tiny(tmp_path / "first", steps=150)
    saves = []
    original = VecNormalize.save

    def interrupted_second(self, path):  # after the second checkpoint's model.zip is written
        saves.append(path)
        if len(saves) == 2:
            raise KeyboardInterrupt
        original(self, path)

    monkeypatch.setattr(VecNormalize, "save", interrupted_second)
    with pytest.raises(KeyboardInterrupt):
        _train_tiny(tmp_path / "cut", steps=300)
    monkeypatch.undo()
    checkpoints = {}
    for run in ("first", "cut"):
        folder = tmp_path / run / "checkpoint"
        state = json.loads((folder / "state.json").read_text())
        assert state["timesteps"] == 150
        checkpoints[run] = SAC.load(folder / state["files"] / "model.zip", device="cpu")
    for (name, p), (_, q) in zip(checkpoints["first"].policy.state_dict().items(),
                                 checkpoints["cut"].policy.state_dict().items()):
        assert torch.equal(p, q), name
    assert _train_tiny(tmp_path / "cut", steps=300, resume=True)["total_steps"] == 300


def test_tensorboard_without_the_package_is_a_clear_error(tmp_path):
    pytest.importorskip("stable_baselines3")
    try:
        import tensorboard  # noqa: F401
        pytest.skip("tensorboard is installed here")
    except ImportError:
        pass
    with pytest.raises(ModuleNotFoundError, match="tensorboard package"):
        _train_tiny(tmp_path / "tb", tensorboard=str(tmp_path / "logs"))


def _fresh_agent(residual):
    """An untrained SAC agent with a non-trivial normaliser (the statistics of a few steps)."""
    from stable_baselines3 import SAC

    venv = make_training_env(residual=residual, seed=1, gamma=0.99, environment=TINY_ENV)
    venv.reset()
    for _ in range(30):
        venv.step(np.random.default_rng(0).uniform(-1, 1, (2, 1)).astype(np.float32))
    model = SAC("MlpPolicy", venv, seed=1, device="cpu", policy_kwargs={"net_arch": [16, 16]}, learning_starts=10)
    meta = {"algorithm": "SAC", "dt": CONTROL_PERIOD, "action_limit": RESIDUAL_LIMIT if residual else 6.28,
            "residual_gains": RESIDUAL_PID_GAINS if residual else None, "valve_limit": 6.28}
    normaliser = ObservationNormaliser.from_vec_normalize(venv)
    agent = RLAgent(model, dt=CONTROL_PERIOD, algorithm="SAC", normaliser=normaliser,
                    action_limit=meta["action_limit"], residual_gains=meta["residual_gains"])
    return agent, venv, meta


@pytest.mark.parametrize("residual", [False, True])
def test_save_load_gives_the_same_actions_bit_for_bit(tmp_path, residual):
    agent, _, meta = _fresh_agent(residual)
    save_agent(tmp_path / "a", agent.model, agent.normaliser, meta)
    back = load_agent(tmp_path / "a")
    assert back.residual == residual and back.name == ("RL (SAC, residual)" if residual else "RL (SAC)")
    env = PAMPositionVectorEnv(num_envs=3, reference="random", params=PAMParams.bench(), sensing=Sensing.bench(),
                               episode_seconds=1.0)
    first = evaluate(agent, env, seed=5).recording
    second = evaluate(back, env, seed=5).recording
    assert np.array_equal(first.action, second.action) and np.array_equal(first.position, second.position)


def test_normaliser_matches_vec_normalize_and_round_trips():
    _, venv, _ = _fresh_agent(False)
    normaliser = ObservationNormaliser.from_vec_normalize(venv)
    obs = np.random.default_rng(2).normal(size=(20, 8)).astype(np.float32)  # as the env gives them
    # SB3's own formula as the peer (it returns float32, the dtype the policy network takes)
    assert np.array_equal(normaliser(obs.astype(np.float64)).astype(np.float32), venv.normalize_obs(obs))
    back = ObservationNormaliser.from_dict(json.loads(json.dumps(normaliser.to_dict())))
    assert np.array_equal(back(obs), normaliser(obs))
    with pytest.raises(ValueError, match="var >= 0"):
        ObservationNormaliser(np.zeros(8), -np.ones(8))


def test_residual_wrapper_applies_pid_plus_scaled_correction():
    env = ResidualPIDWrapper(PAMPositionEnv(params=PAMParams(), reference="sine"), RESIDUAL_PID_GAINS, 2.0)
    peer = PID(**RESIDUAL_PID_GAINS, dt=1e-3)  # an independent PID fed the same observations
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(1)
    for k in range(300):
        a = rng.uniform(-1, 1, 1).astype(np.float32)
        expected = float(np.clip(peer.predict(obs, episode_start=np.array([k == 0]))[0][0] + 2.0 * float(a[0]),
                                 -6.28, 6.28))
        obs, _, _, _, info = env.step(a)
        assert info["action_applied"] == pytest.approx(expected, abs=1e-6)  # float32 action
    with pytest.raises(ValueError, match="residual_limit"):
        ResidualPIDWrapper(PAMPositionEnv(), RESIDUAL_PID_GAINS, 0.0)


def test_attach_refuses_another_control_period():
    agent, _, _ = _fresh_agent(True)
    with pytest.raises(ValueError, match=r"dt = 0\.001 s.*dt = 0\.002 s"):
        agent.attach(PAMPositionEnv(dt=2e-3))
    agent.attach(PAMPositionEnv(dt=1e-3))  # its own period is accepted


# ----------------------------------------------------------------- shipped agent
@pytest.fixture(scope="module")
def shipped():
    return pretrained()


def test_shipped_agent_metadata(shipped):
    meta = shipped.metadata
    for key in ("algorithm", "hyperparameters", "seed", "training_steps", "wall_seconds", "validation_score_mm",
                "package_version", "residual", "dt"):
        assert key in meta, key
    assert shipped.dt == CONTROL_PERIOD == meta["dt"] and shipped.algorithm == meta["algorithm"]
    assert shipped.name.startswith("RL (")


def test_shipped_agent_beats_zero_action_and_proportional_only(shipped):
    scenarios = validation_scenarios(duration=5.0)
    zero = PID(0.0)  # a policy whose opening is always 0
    proportional = PID(kp=2.0)  # the hand-tuned PID's proportional part alone
    agent_rms = np.mean([r.metrics["rms_error_mm"] for r in run_scenarios(shipped, scenarios)[1].values()])
    for peer in (zero, proportional):
        peer_rms = np.mean([r.metrics["rms_error_mm"] for r in run_scenarios(peer, scenarios)[1].values()])
        # over 5 s the start from the lower stop weighs in (measured: the agent scores about 0.6 of P-only)
        assert agent_rms < 0.75 * peer_rms, (peer, agent_rms, peer_rms)


def test_shipped_agent_scalar_and_vector_env_agree_per_member(shipped):
    obs_single = PAMPositionEnv().reset(seed=0)[0]
    action, _ = shipped.predict(obs_single)
    assert action.shape == (1,) and action.dtype == np.float32 and abs(action[0]) <= 6.28
    references = [Sine(0.02, 0.1, 0.04), Sine(0.03, 0.05, 0.05)]
    params = [PAMParams(mass=3.0), PAMParams.bench()]
    scalar = [evaluate(shipped, PAMPositionEnv(params=p, reference=r, episode_seconds=1.0), seed=i).recording
              for i, (p, r) in enumerate(zip(params, references))]
    vec = PAMPositionVectorEnv(num_envs=2, params=params, episode_seconds=1.0, reference="constant")
    batch = evaluate(shipped, vec, seed=[0, 1], options={"per_env": [{"reference": r} for r in references]}).recording
    for i in range(2):
        # a batched matrix product may round differently from a single row: agree to float32 rounding
        np.testing.assert_allclose(batch.action[i], scalar[i].action, atol=1e-4)
        np.testing.assert_allclose(batch.position[i], scalar[i].position, atol=1e-6)


def test_shipped_agent_behind_rescale_action_records_mm2(shipped):
    env = gym.wrappers.RescaleAction(PAMPositionEnv(episode_seconds=1.0), -1.0, 1.0)
    wrapped = evaluate(shipped, env, seed=0).recording
    plain = evaluate(shipped, PAMPositionEnv(episode_seconds=1.0), seed=0).recording
    # the [-1, 1] float32 action rounds the opening to ~1e-6 mm^2, which the loop carries on
    np.testing.assert_allclose(wrapped.action, plain.action, atol=1e-4)


def test_cli_refuses_a_run_that_cannot_start(tmp_path, capsys):
    from pam_gym_cli.main import main

    assert main(["train-rl", "--out", str(tmp_path / "none"), "--resume", "--steps", "10"]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    with pytest.raises(SystemExit) as bad:
        main(["train-rl", "--steps", "0"])
    assert bad.value.code == 2 and "[1, inf)" in capsys.readouterr().err


def test_shipped_agent_runs_on_the_emulated_bench_as_in_simulation(shipped):
    """The hardware env at the agent's period: the same harness, tracking as on the simulated bench."""
    from pam_gym.hardware import EmulatedBench
    from pam_gym.hardware.calibration import calibrate

    bench = EmulatedBench(PAMParams.bench(), control_period=CONTROL_PERIOD, seed=0)
    hardware = gym.make("PAMPositionHardware-v0", backend=bench, calibration=calibrate(bench),
                        dt=CONTROL_PERIOD, episode_seconds=3.0)
    with pytest.raises(ValueError, match="dt"):
        shipped.attach(gym.make("PAMPositionHardware-v0", backend="emulated", episode_seconds=1.0))  # 5 ms
    on_bench = evaluate(shipped, hardware, seed=0).metrics["rms_error_mm"]
    simulated = PAMPositionEnv(params=PAMParams.bench(), sensing=Sensing.bench(), dt=CONTROL_PERIOD,
                               episode_seconds=3.0)
    in_simulation = evaluate(shipped, simulated, seed=0).metrics["rms_error_mm"]
    # measured: 0.122 mm on the bench against 0.133 in simulation (the bench compensates the dead band)
    assert on_bench == pytest.approx(in_simulation, rel=0.2), (on_bench, in_simulation)
    hardware.close()


# ----------------------------------------------------------------- refusals and damaged files (issue 26)
def _cli_error(capsys, argv) -> str:
    from pam_gym_cli.main import main

    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert "Traceback" not in err and err.count("\n") == 1 and err.startswith("pam-gym train-rl: error: "), err
    return err.strip()


def _fake_run(out, **saved):
    """A run folder as train writes it (its settings and a checkpoint's state), without training."""
    from controllers.rl.config import hyperparameters, write_json

    write_json(out / "hyperparameters.json", {"algorithm": "sac", "residual": False,
                                              "hyperparameters": hyperparameters("sac"), "environment": ENVIRONMENT,
                                              **saved})
    write_json(out / "checkpoint" / "state.json", {"timesteps": 50_000})


def test_train_rl_refuses_what_cannot_start_in_one_line(capsys, tmp_path):
    _fake_run(tmp_path / "run", hyperparameters={**TINY_SAC, "gamma": 0.9})
    line = _cli_error(capsys, ["train-rl", "--out", str(tmp_path / "run"), "--resume", "--residual"])
    assert "other settings (residual: False -> True; hyperparameters.batch_size: 32 -> 256;" in line
    for text, message in (('{"bogus": 1}', "unknown hyper-parameters ['bogus'] for sac"),
                          ('{"learning_rate": "fast"}', "learning_rate = 'fast' must be a finite number"),
                          ('{"batch_size": 32.5}', "batch_size = 32.5 must be an integer (default 256)"),
                          ('{"net_arch": [64, 0]}', "net_arch = [64, 0] must be a list of positive integers"),
                          ('{"gamma": 0.9', "is not a hyper-parameter file: not JSON (")):
        (tmp_path / "hp.json").write_text(text)
        line = _cli_error(capsys, ["train-rl", "--hyperparameters", str(tmp_path / "hp.json"), "--out",
                                   str(tmp_path / "new")])
        assert f"--hyperparameters {tmp_path / 'hp.json'}" in line and message in line, line
    assert not (tmp_path / "new").exists()


def test_ctrl_c_in_train_rl_says_how_to_resume(capsys, monkeypatch, tmp_path):
    import controllers.rl.training
    from pam_gym_cli.main import main

    def interrupted(out, **kwargs):
        _fake_run(out)
        raise KeyboardInterrupt

    monkeypatch.setattr(controllers.rl.training, "train", interrupted)
    assert main(["train-rl", "--out", str(tmp_path)]) == 130
    assert capsys.readouterr().err == (f"pam-gym train-rl: interrupted; {tmp_path / 'checkpoint'} holds the run at "
                                       "its last validation: run the same command again with --resume to continue\n")


def test_damaged_agent_files_are_named_with_what_is_wrong(tmp_path):
    import shutil

    from controllers.rl import PRETRAINED_DIR

    def damaged(name, change):
        folder = tmp_path / name
        shutil.copytree(PRETRAINED_DIR, folder)
        change(folder)
        return folder

    def cut(path):
        path.write_text(path.read_text()[:40])

    def edit(path, **fields):
        path.write_text(json.dumps({**json.loads(path.read_text()), **fields}))

    cases = [
        (damaged("cut", lambda f: cut(f / "metadata.json")), ValueError, "cut/metadata.json is not a RL agent "
                                                                         "metadata file: not JSON ("),
        (damaged("dt", lambda f: edit(f / "metadata.json", dt="1 ms")), ValueError, "dt = '1 ms' must be a positive"),
        (damaged("version", lambda f: edit(f / "metadata.json", version=2)), ValueError, "agent metadata version 2"),
        (damaged("model", lambda f: (f / "model.zip").unlink()), FileNotFoundError, "model/model.zip is missing"),
        (damaged("norm", lambda f: (f / "normaliser.json").unlink()), FileNotFoundError,
         "norm/normaliser.json is missing: "),
        (damaged("normcut", lambda f: cut(f / "normaliser.json")), ValueError, "normcut/normaliser.json is not a"),
        (damaged("zip", lambda f: (f / "model.zip").write_bytes(b"PK")), ValueError,
         "zip/model.zip is not a stable-baselines3 SAC model"),
    ]
    for folder, error, message in cases:
        with pytest.raises(error) as caught:
            load_agent(folder)
        assert message in str(caught.value) and "\n" not in str(caught.value), (folder.name, caught.value)
