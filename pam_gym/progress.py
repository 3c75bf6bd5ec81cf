"""The progress bar of every long job (sweeps, the benchmark, the PID-DNN's training, PSO): tqdm's,
behind the ``progress(done, total)`` hooks of the library.

The bar is drawn on stderr only when stderr is a terminal: a pipe or a log file gets nothing (the
jobs' status lines go through :mod:`logging`).
"""

from __future__ import annotations

import sys
from typing import TextIO

from tqdm import tqdm

__all__ = ["ProgressBar"]


class ProgressBar:
    """A ``progress(done, total, status=None)`` hook that draws one bar.

    Args:
        description: what runs, shown before the bar (e.g. ``"sweep"``).
        unit: what ``done`` counts (e.g. ``"job"``, ``"epoch"``).
        stream: where to draw (default: ``sys.stderr`` at the first call); nothing is drawn unless
            it is a terminal.

    The bar closes when ``done`` reaches ``total``, or at the end of a ``with`` block.
    """

    def __init__(self, description: str, unit: str = "it", stream: TextIO | None = None) -> None:
        self.description, self.unit, self.stream = description, unit, stream
        self._bar: tqdm | None = None

    def __call__(self, done: int, total: int, status: str | None = None) -> None:
        if self._bar is None:
            self._bar = tqdm(total=total, desc=self.description, unit=self.unit, dynamic_ncols=True,
                             file=sys.stderr if self.stream is None else self.stream, disable=None)
        bar = self._bar
        bar.total = total
        if status is not None:
            bar.set_postfix_str(status, refresh=False)
        bar.update(done - bar.n)
        if done >= total:
            self.close()

    def close(self) -> None:
        """End the bar's line (a later call starts a new bar)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
