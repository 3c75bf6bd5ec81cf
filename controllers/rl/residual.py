"""Residual reinforcement learning: the valve opening is a fixed PID's plus the agent's correction.

``opening [mm^2] = PID(observation) + residual_limit * a``,  ``a`` in [-1, 1]

The PID holds the plant from the first step, so the agent explores around a
working controller (safe, and far fewer samples than learning the hold from
nothing) and only learns what the PID gets wrong: the valve's asymmetry, the
lag, the mass. :func:`residual_opening` is the one formula; the training
wrapper and the deployed :class:`~controllers.rl.agent.RLAgent` both call it,
so the agent acts in deployment exactly as it learned.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from controllers.pid import PID
from pam_gym.envs.interface import pam_interface

__all__ = ["residual_opening", "ResidualPIDWrapper", "make_pid"]


def make_pid(gains: dict[str, float], dt: float, valve_limit: float) -> PID:
    """The residual's PID: ``gains`` (mm -> mm^2) at control period ``dt`` [s], saturated to ``valve_limit`` [mm^2]."""
    return PID(gains["kp"], gains["ki"], gains["kd"], dt=dt, valve_limit=valve_limit)


def residual_opening(pid: PID, observation: np.ndarray, agent_action: np.ndarray, residual_limit: float,
                     episode_start: np.ndarray | None = None) -> np.ndarray:
    """PID output plus the scaled correction [mm^2], shape (N,), unsaturated.

    Args:
        pid: the fixed PID (its memory advances by one sample).
        observation: raw observations (N, 8).
        agent_action: the agent's actions in [-1, 1], (N,) or (N, 1).
        residual_limit: the correction at ``a = 1`` [mm^2].
        episode_start: members whose PID memory is cleared first (SB3's convention).
    """
    pid_mm2, _ = pid.predict(observation, episode_start=episode_start)
    correction = np.asarray(agent_action, dtype=np.float64).reshape(-1)
    return np.asarray(pid_mm2, dtype=np.float64).reshape(-1) + residual_limit * correction


class ResidualPIDWrapper(gym.Wrapper):
    """A scalar PAM environment whose action is the residual agent's ``a`` in [-1, 1].

    Each step applies ``residual_opening`` of the last observation, saturated to the
    valve limit, so the environment's ``info["action_applied"]`` is the total in mm^2.

    Args:
        env: a scalar PAM environment (mm^2 action space).
        gains: the PID's gains (mm -> mm^2).
        residual_limit: the correction at ``a = 1`` [mm^2], positive.
    """

    def __init__(self, env: gym.Env, gains: dict[str, float], residual_limit: float) -> None:
        super().__init__(env)
        if not (math.isfinite(residual_limit) and residual_limit > 0):
            raise ValueError(f"residual_limit = {residual_limit!r} mm^2 is outside the allowed range (0, inf)")
        iface = pam_interface(env)
        self.valve_limit = float(iface.valve_limit)
        self.residual_limit = float(residual_limit)
        self.pid = make_pid(gains, float(iface.dt), self.valve_limit)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._observation: np.ndarray | None = None

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.pid.reset()
        self._observation = obs
        return obs, info

    def step(self, action: np.ndarray):
        if self._observation is None:
            raise RuntimeError("ResidualPIDWrapper.step before reset")
        a = np.clip(np.asarray(action, dtype=np.float32).reshape(1), -1.0, 1.0)
        total = residual_opening(self.pid, self._observation[None, :], a, self.residual_limit)
        opening = np.minimum(np.maximum(total, -self.valve_limit), self.valve_limit).astype(np.float32)
        obs, reward, terminated, truncated, info = self.env.step(opening)
        self._observation = obs
        return obs, reward, terminated, truncated, info
