"""The two records a particle swarm run is made of: its validated options and the swarm's state.

The algorithm (:mod:`~controllers.tuning.pso`) updates the state; the checkpoint
(:mod:`~controllers.tuning.checkpoint`) writes and restores it. Apart from both so that
neither imports the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Options", "Swarm"]


@dataclass(frozen=True)
class Options:
    """The validated options of :func:`~controllers.tuning.pso.minimize`. Arrays (D,) are in natural values
    except ``z_lo``, ``z_hi``, ``vmax``."""

    lower: np.ndarray
    upper: np.ndarray
    log: np.ndarray  # (D,) bool: dimension searched in log10
    swarm_size: int
    iterations: int
    seed: int
    c1: float
    c2: float
    inertia: float | tuple[float, float]
    max_velocity: np.ndarray  # (D,) fraction of the scaled range
    topology: str
    initial: np.ndarray | None  # (k, D), natural values
    max_evaluations: int | None
    stall_iterations: int | None
    stall_tolerance: float
    problem: Any  # the caller's description of the cost, as JSON data: checkpoints resume only under it

    @property
    def dim(self) -> int:
        return int(self.lower.size)

    @property
    def z_lo(self) -> np.ndarray:
        return np.where(self.log, np.log10(np.where(self.log, self.lower, 1.0)), self.lower)

    @property
    def z_hi(self) -> np.ndarray:
        return np.where(self.log, np.log10(np.where(self.log, self.upper, 1.0)), self.upper)

    @property
    def vmax(self) -> np.ndarray:
        return self.max_velocity * (self.z_hi - self.z_lo)

    def weight(self, k: int) -> float:
        """Inertia w_k of iteration k >= 1."""
        if isinstance(self.inertia, float):
            return self.inertia
        start, end = self.inertia
        if self.iterations == 1:
            return start
        return start + (end - start) * (k - 1) / (self.iterations - 1)

    def natural(self, z: np.ndarray) -> np.ndarray:
        """Natural values (N, D) of scaled positions (N, D), inside [lower, upper]."""
        x = z.copy()
        x[:, self.log] = 10.0 ** z[:, self.log]
        return np.clip(x, self.lower, self.upper)

    def scaled(self, x: np.ndarray) -> np.ndarray:
        """Scaled positions of natural values (N, D)."""
        return np.where(self.log, np.log10(np.where(self.log, x, 1.0)), x)


@dataclass
class Swarm:
    """The whole state of a run after a completed iteration (arrays (N, D) in scaled coordinates)."""

    iteration: int
    nfev: int
    z: np.ndarray
    v: np.ndarray
    best_z: np.ndarray  # personal bests, scaled
    best_x: np.ndarray  # personal bests, natural values exactly as the cost saw them
    best_f: np.ndarray  # (N,) their costs (+inf where never finite)
    history_best: list[float]
    history_mean: list[float]
    history_nfev: list[int]
    rng: np.random.Generator
    seconds: float = 0.0  # wall time of the earlier runs this one resumed, up to their last checkpoint [s]

    def leader(self) -> int:
        """Index of the best personal best (the first one on ties)."""
        return int(np.argmin(self.best_f))

