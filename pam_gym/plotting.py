"""A matplotlib ``Figure`` on its own Agg canvas, the one way pam-gym draws (needs the ``plot`` extra).

No pyplot and no ``matplotlib.use``: a user's backend, open figures and interactive state are left
as they are, and a figure is freed with its last reference.
"""

from __future__ import annotations

from typing import Any

from pam_gym.extras import require

__all__ = ["figure"]


def figure(width: float, height: float, purpose: str) -> Any:
    """A new ``matplotlib.figure.Figure`` of ``width`` x ``height`` inches (matplotlib's unit) with an Agg
    canvas; ``purpose`` (e.g. "the sweep's box plot") names what needs matplotlib when it is missing."""
    figure_module = require("matplotlib.figure", purpose)
    agg = require("matplotlib.backends.backend_agg", purpose)
    fig = figure_module.Figure(figsize=(width, height))
    agg.FigureCanvasAgg(fig)
    return fig
