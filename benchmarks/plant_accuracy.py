"""Accuracy of the plant core against the independent tight solver (tests/reference_solver.py).

For both presets and the extensions, over 5 s of open-loop piecewise-constant
commands (with upper- and lower-stop contacts) and of a closed loop (a PD on
the environment's observation, its applied commands replayed into the
solver), prints the largest position and pressure errors at the default 1 ms
step and at a few other steps.

    python benchmarks/plant_accuracy.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from reference_solver import ReferencePlant  # noqa: E402

from pam_gym import PAMParams, PAMPositionEnv  # noqa: E402
from pam_gym.physics.plant import PlantBatch  # noqa: E402
from pam_gym.envs.spaces import OBSERVATION  # noqa: E402

A_MAX = 6.28e-6


def open_loop(seed: int, dt: float, seconds: float = 5.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    cmds = np.repeat(rng.uniform(-A_MAX, A_MAX, int(seconds / 0.1)), round(0.1 / dt))
    cmds[: round(0.7 / dt)] = A_MAX
    return cmds


def ours(params: PAMParams, cmds: np.ndarray, dt: float, physics_dt: float) -> np.ndarray:
    plant = PlantBatch(params, 1, physics_dt)
    out = np.empty((len(cmds), 5))
    for k, c in enumerate(cmds):
        plant.step(np.array([c]), dt)
        out[k] = plant.state[0]
    return out


def closed_loop(params: PAMParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    env = PAMPositionEnv(params=params, dt=dt, reference="trapezoid", episode_seconds=5.0)
    obs, _ = env.reset(seed=0)
    ie, iv = OBSERVATION.index("error"), OBSERVATION.index("velocity")
    applied, states = [], []
    for _ in range(env.episode_steps):
        obs, _, _, _, info = env.step(np.array([3.0 * obs[ie] * 10 - 0.05 * obs[iv] * 100], dtype=np.float32))
        applied.append(info["action_applied"] * 1e-6)
        states.append((info["x"], info["p"]))
    return np.array(applied), np.array(states)


def main() -> None:
    cases = {"default": PAMParams(), "printed": PAMParams.paper(),
             "extensions": PAMParams(damping=150.0, coulomb_friction=10.0, valve_time_constant=0.003,
                                     valve_deadband=0.04)}
    print(f"{'case':<34} {'dt [ms]':>7} {'max |dx| [m]':>13} {'max |dP| [Pa]':>14}  (5 s, RK4 step = min(dt, 1 ms) "
          "for the extensions, = dt otherwise)")
    for name, params in cases.items():
        for dt in (1e-3, 2e-3):
            cmds = open_loop(0, dt)
            # stiff friction: the extensions' 2 ms control periods run two 1 ms RK4 steps
            physics_dt = min(dt, 1e-3) if name == "extensions" else dt
            a = ours(params, cmds, dt, physics_dt)
            b = ReferencePlant(params).simulate(cmds, dt)
            print(f"{name + ' open loop':<34} {dt * 1e3:>7g} {np.max(np.abs(a[:, 0] - b[:, 0])):>13.2e} "
                  f"{np.max(np.abs(a[:, 2] - b[:, 2])):>14.3g}")
        if name != "extensions":
            cmds, states = closed_loop(params, 1e-3)
            b = ReferencePlant(params).simulate(cmds, 1e-3)
            print(f"{name + ' closed loop (PD, trapezoid)':<34} {1:>7g} {np.max(np.abs(states[:, 0] - b[:, 0])):>13.2e} "
                  f"{np.max(np.abs(states[:, 1] - b[:, 2])):>14.3g}")


if __name__ == "__main__":
    main()
