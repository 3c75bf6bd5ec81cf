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

__all__ = ["residual_opening", "ResidualPIDWrapper", "ResidualPIDVectorWrapper", "make_pid"]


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


class ResidualPIDVectorWrapper(gym.vector.VectorWrapper):
    """The vector version of :class:`ResidualPIDWrapper`: one batched PID over the N members of a
    PAM vector env, each member's PID memory cleared when that member starts an episode (by a
    reset, a ``reset_mask`` or an automatic reset in any ``autoreset_mode``), so that member i acts
    exactly as a :class:`ResidualPIDWrapper` over a scalar env would.

    Args:
        env: a PAM vector environment (mm^2 action space).
        gains: the PID's gains (mm -> mm^2).
        residual_limit: the correction at ``a = 1`` [mm^2], positive.
    """

    def __init__(self, env: gym.vector.VectorEnv, gains: dict[str, float], residual_limit: float) -> None:
        super().__init__(env)
        if not (math.isfinite(residual_limit) and residual_limit > 0):
            raise ValueError(f"residual_limit = {residual_limit!r} mm^2 is outside the allowed range (0, inf)")
        iface = pam_interface(env)
        limits = np.unique(np.asarray(iface.valve_limit, dtype=np.float64))
        if limits.size != 1:
            raise ValueError(f"the members' valve limits are {limits.tolist()} mm^2; one batched PID needs one limit")
        self.valve_limit = float(limits[0])
        self.residual_limit = float(residual_limit)
        self.pid = make_pid(gains, float(iface.dt), self.valve_limit)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.autoreset_mode = gym.vector.AutoresetMode(env.metadata.get("autoreset_mode", "NextStep"))
        self._observation: np.ndarray | None = None
        self._starts = np.ones(self.num_envs, dtype=bool)  # members whose next step starts an episode
        self._ended = np.zeros(self.num_envs, dtype=bool)  # NEXT_STEP: members the next step resets

    def reset(self, *, seed=None, options=None):
        mask = None if options is None else options.get("reset_mask")
        obs, info = self.env.reset(seed=seed, options=options)
        reset = np.ones(self.num_envs, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        self._starts |= reset
        self._ended &= ~reset
        self._observation = obs
        return obs, info

    def step(self, actions: np.ndarray):
        if self._observation is None:
            raise RuntimeError("ResidualPIDVectorWrapper.step before reset")
        a = np.clip(np.asarray(actions, dtype=np.float32).reshape(self.num_envs), -1.0, 1.0)
        total = residual_opening(self.pid, self._observation, a, self.residual_limit, episode_start=self._starts)
        opening = np.minimum(np.maximum(total, -self.valve_limit), self.valve_limit).astype(np.float32)
        obs, reward, terminated, truncated, info = self.env.step(opening.reshape(self.num_envs, 1))
        self._observation = obs
        ended = terminated | truncated
        if self.autoreset_mode is gym.vector.AutoresetMode.SAME_STEP:
            self._starts = ended  # obs is already the next episode's first
        elif self.autoreset_mode is gym.vector.AutoresetMode.NEXT_STEP:
            self._starts, self._ended = self._ended, ended  # this step reset the members that ended before
        else:
            self._starts = np.zeros(self.num_envs, dtype=bool)  # DISABLED: reset() marks them
        return obs, reward, terminated, truncated, info
