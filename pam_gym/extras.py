"""The optional dependencies: which extra of ``pip install "pam-gym[...]"`` brings each, and the one
way they are imported.

The core (the environments, the plant, the harness, the PID, the SMC and the shipped PID-DNN, whose
network runs in numpy) needs none of them. Each module that uses one imports it through
:func:`require`, so that a missing one is one line naming the extra to install; a command that
will need one checks with :func:`missing` before it starts any work.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from types import ModuleType

__all__ = ["EXTRAS", "MissingExtraError", "install_hint", "missing", "require"]

#: The extra that brings each optional top-level module.
EXTRAS = {
    "torch": "rl",  # training the PID-DNN's network and the RL agents
    "stable_baselines3": "rl",
    "pygame": "render",
    "matplotlib": "plot",
    "ray": "ray",
    "nidaqmx": "hardware",
}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message says which extra brings it."""


def install_hint(module: str) -> str:
    """The pip command that installs ``module``'s extra, e.g. ``pip install "pam-gym[plot]"``."""
    top = module.split(".")[0]
    if top not in EXTRAS:
        raise ValueError(f"module = {module!r} is no optional dependency of pam-gym; allowed: {', '.join(EXTRAS)}")
    return f'pip install "pam-gym[{EXTRAS[top]}]"'


def _message(module: str, purpose: str) -> str:
    return f"{purpose} needs {module.split('.')[0]}, which is not installed: {install_hint(module)}"


def missing(module: str, purpose: str) -> str | None:
    """The one-line message for ``purpose`` (what needs it, e.g. "the figures") when ``module`` is not
    installed, else None; nothing is imported, so a command can check before it starts."""
    top = module.split(".")[0]
    install_hint(top)  # refuses a module that is no extra's
    if top in sys.modules:  # imported already, or blocked (None)
        found = sys.modules[top] is not None
    else:
        try:
            found = importlib.util.find_spec(top) is not None
        except ImportError:  # an import hook that refuses it
            found = False
    return None if found else _message(module, purpose)


def require(module: str, purpose: str) -> ModuleType:
    """``module`` (e.g. ``"matplotlib.figure"``) imported, or :class:`MissingExtraError` saying that
    ``purpose`` needs it and which extra installs it."""
    install_hint(module)
    try:
        return importlib.import_module(module)
    except ImportError as error:
        if error.name is not None and error.name.split(".")[0] != module.split(".")[0]:
            raise  # the module is there but one of its own dependencies is not: its error says which
        raise MissingExtraError(_message(module, purpose)) from None
