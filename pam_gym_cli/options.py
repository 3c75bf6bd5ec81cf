"""The checked option types every subcommand shares.

Each type refuses a bad value while the command line is parsed, before any work starts, with
one line naming the value and the allowed range (argparse's usage error, exit status 2).
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from pam_gym.extras import MissingExtraError, require

__all__ = ["MIN_DURATION", "duration", "integer", "number", "positive", "seeds", "existing_file", "output_folder",
           "output_file", "plot_file", "realtime_priority", "Version"]

#: The shortest scenario [s]: one control period of the scenarios (their dt, 1 ms).
MIN_DURATION = 1e-3


def duration(text: str) -> float:
    """A scenario duration [s]: a finite number >= MIN_DURATION."""
    allowed = f"the allowed range [{MIN_DURATION:g}, inf) s (at least one control period)"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds; {allowed}") from None
    if not (math.isfinite(value) and value >= MIN_DURATION):
        raise argparse.ArgumentTypeError(f"{text} s is outside {allowed}")
    return value


def integer(minimum: int, what: str, maximum: int | None = None):
    """An option type: an integer in [minimum, maximum], ``what`` naming what it counts in the messages."""
    allowed = f"[{minimum}, inf)" if maximum is None else f"[{minimum}, {maximum}]"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer; {what} must be in the allowed "
                                             f"range {allowed}") from None
        if value < minimum or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"{value} is outside the allowed range {allowed} of {what}")
        return value
    return parse


#: Linux's SCHED_FIFO priorities
realtime_priority = integer(1, "the real-time priority", 99)


def number(what: str, unit: str, low: float, high: float = math.inf, *, above: bool = False):
    """An option type: a finite number in [low, high], or in (low, high] with ``above``
    (``what`` and ``unit`` name it in the messages)."""
    allowed = f"{'(' if above else '['}{low:g}, {high:g}{']' if math.isfinite(high) else ')'}"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number; {what} [{unit}] must be in "
                                             f"{allowed}") from None
        if not (math.isfinite(value) and (value > low if above else value >= low) and value <= high):
            raise argparse.ArgumentTypeError(f"{text} {unit} is outside the allowed range {allowed} of {what}")
        return value
    return parse


def positive(what: str, unit: str):
    """An option type: a finite number > 0."""
    return number(what, unit, 0.0, above=True)


def seeds(text: str) -> tuple[int, ...]:
    """Comma-separated non-negative integers."""
    try:
        values = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers (e.g. 1,2,3)") from None
    if not values or min(values) < 0:
        raise argparse.ArgumentTypeError(f"{text}: seeds must be integers in the allowed range [0, inf)")
    return values


def existing_file(text: str) -> Path:
    """A file that exists (a recording or a parameter file to read)."""
    path = Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text} is not a file" + (" (it is a folder)" if path.is_dir() else
                                                                    " (no such file)"))
    return path


def _unwritable(folder: Path) -> str | None:
    """Why files cannot be written in ``folder`` (created if missing), or None when they can."""
    existing = folder.absolute()
    while not existing.exists():  # the folders would be created inside the nearest existing ancestor
        existing = existing.parent
    if not existing.is_dir():
        return f"{existing} is a file, not a folder"
    if not os.access(existing, os.W_OK | os.X_OK):
        return f"the folder {existing} is not writable"
    return None


def output_folder(text: str) -> Path:
    """A folder to write files in: an existing folder, or one that can be created."""
    path = Path(text)
    reason = _unwritable(path)
    if reason is not None:
        raise argparse.ArgumentTypeError(f"cannot write in the folder {text}: {reason}")
    return path


def output_file(text: str) -> Path:
    """A file to write: not an existing folder, in a folder that exists or can be created."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a folder; expected a file path")
    reason = _unwritable(path.parent)
    if reason is not None:
        raise argparse.ArgumentTypeError(f"cannot write {text}: {reason}")
    return path


def plot_file(text: str) -> Path:
    """An image file matplotlib can write (checked now: the plot is drawn after the work)."""
    path = output_file(text)
    try:
        backend_bases = require("matplotlib.backend_bases", f"drawing {text}")
    except MissingExtraError as error:
        raise argparse.ArgumentTypeError(f"{error}; or pass --no-plot") from None
    formats = backend_bases.FigureCanvasBase.get_supported_filetypes()
    if path.suffix[1:].lower() not in formats:
        raise argparse.ArgumentTypeError(f"{text} has no image suffix matplotlib writes; allowed: "
                                         f"{', '.join('.' + f for f in sorted(formats))}")
    return path


class Version(argparse.Action):
    """``--version``: print the package version and exit (imported only when asked: it loads the plant)."""

    def __init__(self, option_strings: list[str], dest: str = argparse.SUPPRESS, help: str | None = None) -> None:
        super().__init__(option_strings, dest, default=argparse.SUPPRESS, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        from pam_gym import __version__

        print(f"{parser.prog} {__version__}")  # on stdout, as argparse's own version action
        parser.exit()
