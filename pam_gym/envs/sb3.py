"""stable-baselines3's ``VecEnv`` over a Gymnasium vector env (the only module of ``pam_gym`` importing SB3).

SB3 trains on its own ``VecEnv`` API; :class:`SB3VecEnv` gives it the package's native
:class:`~pam_gym.envs.pam_position.PAMPositionVectorEnv` (one batched simulation for all
members) instead of a ``DummyVecEnv`` that steps N scalar envs one after the other::

    vec = gym.make_vec("PAMPosition-v0", num_envs=8, vectorization_mode="vector_entry_point")
    model = SAC("MlpPolicy", VecNormalize(SB3VecEnv(vec)))

For the same seeds and actions it returns what ``DummyVecEnv`` of scalar ``PAMPosition-v0``
envs returns, bit for bit: observations, float32 rewards, dones, the infos (one dict per
member with the scalar env's keys, ``"TimeLimit.truncated"`` and, where an episode ended,
``"terminal_observation"``), ``reset_infos``, and the episodes after an automatic reset.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper

from pam_gym.extras import require

if TYPE_CHECKING:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

VecEnv = require("stable_baselines3.common.vec_env", "SB3VecEnv (pam_gym.envs.sb3)").VecEnv

__all__ = ["SB3VecEnv"]


class SB3VecEnv(VecEnv):
    """A stable-baselines3 ``VecEnv`` over a Gymnasium ``VectorEnv`` with ``Box`` spaces.

    Args:
        vector_env: the vector env (``PAMPositionVectorEnv``, possibly behind Gymnasium vector
            wrappers), in any ``autoreset_mode``: with ``SAME_STEP`` its ``final_obs`` and
            ``final_info`` are the terminal observation and info; with ``NEXT_STEP`` or ``DISABLED``
            the members whose episode ended are reset at once with ``reset_mask``, as
            ``DummyVecEnv`` resets each such env within ``step``.

    Seeding follows SB3: ``seed(s)`` gives member i the seed ``s + i`` and, like ``set_options``,
    is used once, by the next ``reset()``; automatic resets draw from each member's generator.
    Options that differ between members go to the vector env as ``{"per_env": [...]}`` (which
    ``PAMPositionVectorEnv`` takes).

    The vector env is one object for all members, so its attributes and methods are too:
    ``get_attr`` returns its attribute (found through its wrappers) once for each index asked,
    ``env_method`` calls a method once and returns the result for each index, ``set_attr`` sets
    an attribute on the outermost wrapper; the last two refuse a subset of the members.
    ``env_is_wrapped`` says whether a Gymnasium vector wrapper of that class is in the chain.
    """

    def __init__(self, vector_env: VectorEnv) -> None:
        if not isinstance(vector_env, VectorEnv):
            raise TypeError(f"vector_env = {vector_env!r} must be a gymnasium.vector.VectorEnv "
                            f"(gym.make_vec(...)), got {type(vector_env).__name__}")
        for name in ("single_observation_space", "single_action_space"):
            space = getattr(vector_env, name)
            if not isinstance(space, gym.spaces.Box):
                raise TypeError(f"SB3VecEnv takes Box spaces; the vector env's {name} is {space}")
        self.vector_env = vector_env
        self.autoreset_mode = AutoresetMode(vector_env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP))
        super().__init__(vector_env.num_envs, vector_env.single_observation_space, vector_env.single_action_space)
        self.metadata = dict(vector_env.metadata)  # render_fps for SB3's VecVideoRecorder, as DummyVecEnv passes it
        self._all = list(range(self.num_envs))
        self._actions: np.ndarray | None = None

    # ------------------------------------------------------------------ stepping
    def reset(self):
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        first = self._options[0]
        if all(o == first for o in self._options):
            options = dict(first) if first else None
        else:
            options = {"per_env": [dict(o) if o else None for o in self._options]}
        obs, info = self.vector_env.reset(seed=seeds, options=options)
        self.reset_infos = _split_info(info, self.num_envs)
        self._reset_seeds()  # seeds and options are used once (SB3's rule)
        self._reset_options()
        return np.array(obs, dtype=self.observation_space.dtype)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async(actions)")
        actions, self._actions = self._actions, None
        obs, rewards, terminated, truncated, info = self.vector_env.step(actions)
        obs = np.array(obs, dtype=self.observation_space.dtype)
        dones = np.logical_or(terminated, truncated)
        infos = _split_info(info, self.num_envs)
        ended = np.flatnonzero(dones).tolist()
        if ended:
            if self.autoreset_mode is AutoresetMode.SAME_STEP:  # obs and info are already the reset ones
                final = _split_info(info["final_info"], self.num_envs)
                for i in ended:
                    self.reset_infos[i] = infos[i]
                    infos[i] = final[i]
                    infos[i]["terminal_observation"] = np.array(info["final_obs"][i],
                                                                dtype=self.observation_space.dtype)
            else:
                for i in ended:
                    infos[i]["terminal_observation"] = obs[i].copy()
                obs, reset_info = self.vector_env.reset(options={"reset_mask": dones})
                obs = np.array(obs, dtype=self.observation_space.dtype)
                reset_infos = _split_info(reset_info, self.num_envs)
                for i in ended:
                    self.reset_infos[i] = reset_infos[i]
        for i, info_i in enumerate(infos):
            info_i["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, np.asarray(rewards, dtype=np.float32), dones, infos

    def close(self) -> None:
        self.vector_env.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            gym.logger.warn(f"the render mode is {self.render_mode!r}; get_images needs 'rgb_array'")
            return [None] * self.num_envs
        return list(self.vector_env.render())

    # ------------------------------------------------- attributes and methods
    def _owner(self, name: str):
        """The outermost env of the wrapper chain that has ``name`` (as ``get_wrapper_attr`` finds it)."""
        env = self.vector_env
        while not hasattr(env, name) and isinstance(env, VectorWrapper):
            env = env.env
        return env

    def _all_members(self, indices: VecEnvIndices, what: str) -> None:
        if sorted(self._get_indices(indices)) != self._all:
            raise ValueError(f"{what} acts on the one vector env, so on every member: indices = {indices!r} "
                             f"must be None or all of 0..{self.num_envs - 1}")

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self._owner(attr_name), attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._all_members(indices, "set_attr")
        setattr(self.vector_env, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        self._all_members(indices, "env_method")
        result = getattr(self._owner(method_name), method_name)(*method_args, **method_kwargs)
        return [result for _ in self._all]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        env, wrapped = self.vector_env, False
        while not wrapped:
            wrapped = isinstance(env, wrapper_class)
            if not isinstance(env, VectorWrapper):
                break
            env = env.env
        return [wrapped for _ in self._get_indices(indices)]


def _split_info(info: dict[str, Any], num_envs: int) -> list[dict[str, Any]]:
    """A vector env's info (arrays, ``_key`` masks) as one dict per member, values as the scalar
    env gives them (Python numbers, arrays for array entries); ``final_obs`` and ``final_info``
    (SAME_STEP's) are left to the caller."""
    members: list[dict[str, Any]] = [{} for _ in range(num_envs)]
    for key, value in info.items():
        if key.startswith("_") or key in ("final_obs", "final_info"):
            continue
        mask = info.get("_" + key)
        if isinstance(value, dict):
            items = _split_info(value, num_envs)
        elif isinstance(value, np.ndarray) and value.ndim == 1 and value.dtype != object:
            items = value.tolist()
        else:
            items = [np.copy(v) if isinstance(v, np.ndarray) else v for v in value]
        for i in range(num_envs) if mask is None else np.flatnonzero(mask).tolist():
            members[i][key] = items[i]
    return members
