"""The policy interface every controller implements: stable-baselines3's ``predict``.

A policy maps observations of ``PAMPosition-v0`` (shape (8,) or a batch (N, 8))
to valve openings in mm^2 (shape (1,) or (N, 1)). It reads the observation by
the environment's documented names (``pam_gym.task.OBSERVATION``), never by
position, and keeps its memory (integrators, filters) per batch member. A
trained SB3 model has the same ``predict`` and runs through the same harness.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from pam_gym.envs.interface import ActionMap, action_map, pam_interface
from pam_gym.task import OBSERVATION, ObservationLayout
from pam_gym.physics.params import PAPER_MAX_VALVE_AREA

__all__ = ["Policy", "as_batch", "gains_array"]


def as_batch(observation: np.ndarray) -> tuple[np.ndarray, bool]:
    """(observation as (N, obs_dim) float64, whether it was a single observation)."""
    obs = np.asarray(observation, dtype=np.float64)
    if obs.ndim == 1:
        return obs[None, :], True
    if obs.ndim != 2:
        raise ValueError(f"observation must have shape (obs_dim,) or (N, obs_dim), got {obs.shape}")
    return obs, False


def gains_array(name: str, value: float | np.ndarray, unit: str, *, nonneg: bool = True) -> np.ndarray:
    """A gain as a float64 array (scalar, or one per batch member), validated: a contiguous copy, so
    that a column of a swarm's parameters compiles the same kernels as any other gains."""
    arr = np.array(value, dtype=np.float64, ndmin=1)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a number or a 1-D array of one value per batch member, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or (nonneg and np.any(arr < 0)):
        bad = arr[~np.isfinite(arr) | ((arr < 0) if nonneg else False)][0]
        raise ValueError(f"{name} = {float(bad)!r} {unit} is outside the allowed range [0, inf)")
    return arr


class Policy(ABC):
    """Base class: batched ``predict`` with SB3's signature, per-member memory.

    Args:
        dt: control period [s]; taken from the environment by :meth:`attach`.
        layout: the observation layout (default: the environments' one).
        valve_limit: valve opening limit [mm^2] the output is saturated to.
    """

    def __init__(self, dt: float | None = None, layout: ObservationLayout = OBSERVATION,
                 valve_limit: float = PAPER_MAX_VALVE_AREA * 1e6) -> None:
        if dt is not None and not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r} s must be positive and finite")
        if not (math.isfinite(valve_limit) and valve_limit > 0):
            raise ValueError(f"valve_limit = {valve_limit!r} mm^2 must be positive and finite")
        self.dt = dt
        self.layout = layout
        self.valve_limit = float(valve_limit)
        self._action_map = ActionMap()
        self._batch: int | None = None

    # ------------------------------------------------------------ environment
    def attach(self, env: Any) -> "Policy":
        """Take the control period, observation layout, valve limit and action scaling
        from a PAM environment (scalar, vector or hardware, through its public interface).

        Behind ``RescaleAction`` the output [mm^2] is mapped into the rescaled space;
        a wrapper that changes the action space otherwise is refused (``TypeError``)."""
        iface = pam_interface(env)
        self.dt = float(iface.dt)
        self.layout = iface.observation_layout
        self.valve_limit = float(np.min(iface.valve_limit))
        self._action_map = action_map(env)
        return self

    def _si(self, obs: np.ndarray, name: str) -> np.ndarray:
        i = self.layout.index(name)
        return obs[:, i] * self.layout.scales[i]

    # ----------------------------------------------------------------- memory
    def reset(self, mask: np.ndarray | None = None) -> None:
        """Clear the memory of all members, or of those where ``mask`` is True."""
        if self._batch is None:
            return
        self._reset_members(np.ones(self._batch, dtype=bool) if mask is None else np.asarray(mask, dtype=bool))

    def start_batch(self, num_members: int) -> None:
        """Fresh memory for a batch of ``num_members``, cleared: what the first ``predict`` on such a
        batch starts from (a compiled loop that steps the memory itself starts here)."""
        self._allocate(num_members)
        self._batch = num_members
        self._reset_members(np.ones(num_members, dtype=bool))

    @abstractmethod
    def _allocate(self, n: int) -> None:
        """Create the memory for a batch of n members."""

    @abstractmethod
    def _reset_members(self, mask: np.ndarray) -> None:
        """Clear the memory of the members where mask is True."""

    @abstractmethod
    def _act(self, obs: np.ndarray) -> np.ndarray:
        """Actions (N,) [mm^2] for observations (N, obs_dim), updating the memory (the array
        may be the policy's own buffer: :meth:`predict` reads it and returns a new one)."""

    # ---------------------------------------------------------------- predict
    def predict(self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Valve opening [mm^2] for an observation (8,) -> (1,) or a batch (N, 8) -> (N, 1).

        ``episode_start`` (bool, (N,)) clears the memory of those members first,
        as SB3 does for recurrent policies; ``state`` is passed through.
        """
        if self.dt is None:
            raise RuntimeError(f"{type(self).__name__} has no control period: pass dt=... or call attach(env)")
        obs, single = as_batch(observation)
        if obs.shape[1] != self.layout.size:
            raise ValueError(f"observation has {obs.shape[1]} entries, the layout {list(self.layout.names)} has "
                             f"{self.layout.size}")
        # one reduction on the hot path: a sum of finite observations is finite (unless it overflows)
        if not math.isfinite(obs.sum()) and not np.isfinite(obs).all():
            i, j = np.argwhere(~np.isfinite(obs))[0]
            raise ValueError(f"observation[{i}] {self.layout.names[j]!r} = {float(obs[i, j])!r} is not finite: "
                             f"{type(self).__name__} refuses it rather than carry it in its memory")
        n = obs.shape[0]
        if self._batch != n:
            self._allocate(n)
            self._batch = n
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1)
            if starts.any():
                self._reset_members(np.broadcast_to(starts, (n,)).copy())
        action = self._act(obs)
        if not math.isfinite(action.sum()) and not np.isfinite(action).all():
            i = int(np.argmin(np.isfinite(action)))
            raise ValueError(f"{type(self).__name__} computed a non-finite action for member {i} from the observation "
                             f"{obs[i].tolist()}")
        out = np.empty((n, 1), dtype=np.float32)  # saturated, in the action space's dtype
        saturated = np.maximum(action, -self.valve_limit)
        if self._action_map.identity:  # (min selects: rounding to float32 after it or in it is the same)
            np.minimum(saturated, self.valve_limit, out=out[:, 0])
        else:
            out[:, 0] = self._action_map.to_outer(np.minimum(saturated, self.valve_limit))
        return (out[0] if single else out), state
