"""The built-in references, scaled to a plant: the one place that joins signals and physics.

References are plant-agnostic numbers; a name such as ``"sine"`` means "80 %
of this plant's stroke", and a random reference must stay below this plant's
speed limits (:mod:`pam_gym.physics.analysis`). Both scalings happen here.
"""

from __future__ import annotations

import numpy as np

from pam_gym.physics.analysis import speed_limits
from pam_gym.physics.params import PAMParams
from pam_gym.signals.references import Constant, RandomReference, Reference, Sine, Step, Trapezoid

__all__ = ["REFERENCE_NAMES", "named_reference", "random_reference"]


def random_reference(params: PAMParams, *, components: int = 3, frequency_range: tuple[float, float] = (0.02, 0.5),
                     margin: float = 0.005, speed_fraction: float = 0.8) -> RandomReference:
    """A :class:`RandomReference` whose samples ``params``' plant can follow.

    Their speed stays below ``speed_fraction`` of the slowest full-opening speed
    (rise or descent) over the stroke, so every sample is feasible.
    """
    if not (0.0 < speed_fraction <= 1.0):
        raise ValueError(f"RandomReference: speed_fraction = {speed_fraction!r} must be in (0, 1]")
    limits = speed_limits(params, np.linspace(0.0, params.stroke, 41))
    max_speed = float(speed_fraction * min(np.min(limits.descent), np.min(limits.rise)))
    return RandomReference(params.stroke, max_speed, components=components, frequency_range=frequency_range,
                           margin=margin)


REFERENCE_NAMES = ("sine", "trapezoid", "step", "constant", "random", "slow_sine", "fast_sine")


def named_reference(name: str, params: PAMParams) -> Reference | RandomReference:
    """The built-in references, scaled to the stroke of ``params``.

    * ``sine``: 80 % of the stroke (0 to 80 %) at 0.05 Hz, starting at 0 where the
      mass rests at reset; the paper-style tracking benchmark (feasible: at most
      71 % of the speed limit on both presets, see :mod:`pam_gym.physics.analysis`).
    * ``trapezoid``: 5 % to 85 % of the stroke, rise 4 s, dwell 3 s, fall 8 s, dwell 5 s.
    * ``slow_sine``: the full stroke (2 % to 98 %) at 0.025 Hz.
    * ``fast_sine``: 6 mm amplitude at 0.5 Hz around mid-stroke (the fast end of feasibility).
    * ``step``: 0 to mid-stroke at 0.5 s (for rise and settling time; a jump is
      not feasible by definition).
    * ``constant``: mid-stroke.
    * ``random``: a :class:`RandomReference` generator (a new sample every reset).
    """
    s = params.stroke
    if name == "sine":
        return Sine(amplitude=0.40 * s, frequency=0.05, offset=0.40 * s)
    if name == "trapezoid":
        return Trapezoid(low=0.05 * s, high=0.85 * s, rise_time=4.0, high_dwell=3.0, fall_time=8.0, low_dwell=5.0)
    if name == "slow_sine":
        return Sine(amplitude=0.48 * s, frequency=0.025, offset=0.50 * s)
    if name == "fast_sine":
        return Sine(amplitude=0.006, frequency=0.5, offset=0.50 * s)
    if name == "step":
        return Step(final=0.5 * s, time=0.5)
    if name == "constant":
        return Constant(0.5 * s)
    if name == "random":
        return random_reference(params)
    raise ValueError(f"unknown reference {name!r}; the built-in names are {list(REFERENCE_NAMES)}")
