"""rl_zoo3 out of the box (issue 26, item 5): the shipped agent's hyper-parameters in rl_zoo3's YAML, and a
two hundred steps of rl_zoo3's own train entry point on them."""

import ast
import importlib.util
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pam_gym import PAMParams

yaml = pytest.importorskip("yaml")

ROOT = Path(__file__).resolve().parents[1]
ZOO_FILE = ROOT / "controllers" / "rl" / "zoo" / "sac.yml"
SHIPPED = ROOT / "controllers" / "rl" / "pretrained" / "metadata.json"


def _call_keywords(text: str) -> dict:
    """The keywords of a ``dict(...)`` string as rl_zoo3 evaluates it, read without evaluating anything."""
    call = ast.parse(text, mode="eval").body
    assert isinstance(call, ast.Call) and call.func.id == "dict" and not call.args
    return {k.arg: ast.literal_eval(k.value) for k in call.keywords}


def test_zoo_file_holds_what_trained_the_shipped_agent():
    zoo = yaml.safe_load(ZOO_FILE.read_text())["PAMPosition-v0"]
    shipped = json.loads(SHIPPED.read_text())  # what the shipped agent's run recorded
    hyper = dict(shipped["hyperparameters"])
    assert _call_keywords(zoo.pop("policy_kwargs")) == {"net_arch": hyper.pop("net_arch")}
    assert {k: zoo[k] for k in hyper} == hyper
    assert zoo["n_timesteps"] == shipped["training_steps"] and zoo["policy"] == "MlpPolicy"
    setup = shipped["environment"]
    assert zoo["n_envs"] == setup["n_envs"]
    assert _call_keywords(zoo["normalize"]) == {"norm_obs": setup["normalise_observation"],
                                                "norm_reward": setup["normalise_reward"],
                                                "clip_obs": setup["clip_observation"]}
    stroke = PAMParams().stroke  # [m], the bench preset's too: one range for both plants
    assert PAMParams.bench().stroke == stroke
    assert zoo["env_kwargs"] == {"dt": setup["dt"], "physics_dt": setup["physics_dt"],
                                 "episode_seconds": setup["episode_seconds"], "reference": "random",
                                 "mass_range": setup["mass_range"],
                                 "start_position_range": [f * stroke for f in setup["start_position_fraction"]]}
    assert setup["reference"] == "random_reference(plant)"  # what the name "random" builds
    [wrapper] = zoo["env_wrapper"]
    assert wrapper == {"controllers.rl.residual.ResidualPIDWrapper": {"gains": shipped["residual_gains"],
                                                                      "residual_limit": shipped["action_limit"]}}


# rl_zoo3 patches gymnasium's TimeLimit when imported, so it runs in a process of its own. The budget of a
# test replaces the file's: two envs of 0.1 s episodes (each runs one), a tiny network, 100 updates.
ZOO_RUNS = """
import sys
from rl_zoo3.train import train
conf, out, env_kwargs = sys.argv[1], sys.argv[2], sys.argv[3:]
common = ["--gym-packages", "pam_gym", "--env", "PAMPosition-v0", "--algo", "sac", "-conf", conf,
          "--seed", "0", "--num-threads", "1", "--device", "cpu", "-n", "200", "--eval-freq", "-1",
          "--verbose", "0", "--env-kwargs", *env_kwargs,
          "--hyperparams", "n_envs:2", "learning_starts:100", "buffer_size:1000", "batch_size:32",
          "policy_kwargs:dict(net_arch=[8])"]
sys.argv = ["train", *common, "-f", out + "/residual"]
train()
sys.argv = ["train", *common,
            "env_wrapper:[{'gymnasium.wrappers.RescaleAction': {'min_action': -1.0, 'max_action': 1.0}}]",
            "-f", out + "/plain"]
train()
"""


@pytest.mark.skipif(importlib.util.find_spec("rl_zoo3") is None, reason="rl_zoo3 is not installed (extra [zoo])")
def test_rl_zoo3_trains_from_the_shipped_file_and_its_agent_runs_through_the_harness(tmp_path):
    from stable_baselines3 import SAC

    from controllers.rl import ObservationNormaliser, RLAgent
    from pam_gym import PAMPositionEnv
    from pam_gym.evaluation import evaluate

    env_kwargs = {**yaml.safe_load(ZOO_FILE.read_text())["PAMPosition-v0"]["env_kwargs"], "episode_seconds": 0.1}
    done = subprocess.run([sys.executable, "-c", ZOO_RUNS, str(ZOO_FILE), str(tmp_path),
                           *[f"{k}:{v!r}" for k, v in env_kwargs.items()]],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 0, done.stderr[-3000:]
    for variant, action_limit, gains in (("residual", 2.0, {"kp": 2.0, "ki": 6.0, "kd": 0.1}),
                                         ("plain", 6.28, None)):
        run = tmp_path / variant / "sac" / "PAMPosition-v0_1"
        # the run's record of its settings: an OrderedDict, pickled as YAML (the file is this test's own)
        config = yaml.load((run / "PAMPosition-v0" / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
        wrappers = dict(config)["env_wrapper"]
        assert list(wrappers[0]) == (["controllers.rl.residual.ResidualPIDWrapper"] if gains
                                     else ["gymnasium.wrappers.RescaleAction"])
        # every env ran its 100-step episode through the wrapper (Monitor's log: reward, length, time)
        for member in ("0", "1"):
            rows = (run / f"{member}.monitor.csv").read_text().splitlines()[2:]
            assert [row.split(",")[1] for row in rows] == ["100"]
        model = SAC.load(run / "PAMPosition-v0.zip", device="cpu")
        assert model.num_timesteps == 200 and model.action_space.shape == (1,)
        assert model.action_space.low[0] == -1.0 and model.action_space.high[0] == 1.0
        with open(run / "PAMPosition-v0" / "vecnormalize.pkl", "rb") as f:
            statistics = pickle.load(f)
        agent = RLAgent(model, dt=0.001, algorithm="SAC", normaliser=ObservationNormaliser.from_vec_normalize(
            statistics), action_limit=action_limit, residual_gains=gains)
        result = evaluate(agent, PAMPositionEnv(episode_seconds=0.05), seed=0)
        assert np.isfinite(result.metrics["rms_error_mm"])
        assert np.all(np.abs(result.recording.action) <= (8.28 if gains else 6.28))
