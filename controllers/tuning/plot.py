"""The convergence plot of a particle swarm run (the paper's Fig. 6), drawn on a matplotlib
``Figure`` of its own: no pyplot, no backend switch, nothing global touched."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from controllers.tuning.pso import PSOHistory, PSOResult
from pam_gym.plotting import figure

__all__ = ["plot_convergence"]


def plot_convergence(history: PSOHistory | PSOResult, path: str | os.PathLike | None = None, ax: Any = None) -> Any:
    """Best and swarm-mean cost against iteration; log y when all are positive.

    Args:
        history: a :class:`PSOHistory` (or a :class:`PSOResult`, whose history is used).
        path: image file to write (format from the suffix, e.g. ``.png``).
        ax: matplotlib Axes to draw on (default: a new ``matplotlib.figure.Figure``).

    Returns:
        The matplotlib Figure.
    """
    if isinstance(history, PSOResult):
        history = history.history
    if ax is None:
        fig = figure(6.4, 4.0, "the convergence plot")
        ax = fig.add_subplot()
    else:
        fig = ax.figure
    ax.plot(history.iteration, history.best, label="best cost")
    ax.plot(history.iteration, history.mean, label="swarm mean cost", alpha=0.7)
    shown = np.concatenate([history.best, history.mean])
    shown = shown[np.isfinite(shown)]
    if shown.size and np.all(shown > 0):
        ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("cost")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    if path is not None:
        fig.savefig(path, dpi=150, bbox_inches="tight")
    return fig
