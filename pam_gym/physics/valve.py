"""The valve command path, written once: the dead band, its jump and the command voltage.

An MPYE proportional valve takes a signed opening (> 0 connects the muscle to
the supply, < 0 to the atmosphere). Its spool has a dead band: no air flows
until the spool has travelled ``d`` of its full travel ``A`` (both m^2, the
spool's position expressed as an opening); beyond, the opening grows linearly
to the full ``A``::

    a = sign(s) max(|s| - d, 0) A / (A - d)      the valve        (valve_opening)
    s = sign(a) (d + |a| (A - d) / A), 0 at 0    its compensator  (deadband_jump)

so the full command still gives the full opening and the compensator jumps the
band: ``valve_opening(deadband_jump(a)) = a``. The compiled plant core calls
:func:`valve_opening`; the simulation's compensation (``compensate_deadband``),
the sliding-mode controller's inversion of its nominal valve and the safety
monitor's one-step model call :func:`deadband_jump`.

On a bench the spool follows a voltage (:class:`CommandVoltage`): closed at
``neutral``, filling on the side ``polarity`` points to, a dead band of
``band_fill`` / ``band_vent`` volts on each side and the full opening
``full_scale`` volts from neutral. A signed fraction ``f`` of the full opening
(the opening over its limit) maps to::

    f > 0:  u = neutral + polarity (band_fill + f (full_scale - band_fill))
    f < 0:  u = neutral - polarity (band_vent + |f| (full_scale - band_vent))
    f = 0:  u = neutral

(:func:`jump`: the smallest opening asked for already moves air), or without
compensation linearly, ``u = neutral + polarity f full_scale``; the inverse,
:meth:`CommandVoltage.travel`, is 0 inside the band. The calibration
(mm^2 <-> volts) and the emulated bench's true valve (volts -> spool) use it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

__all__ = ["valve_opening", "deadband_jump", "deadband_jump_array", "jump", "CommandVoltage"]

# The fast-math flags of pam_gym.physics.formulas and the plant core, so that these give the same
# bits wherever the core inlines them.
_formula = numba.njit(cache=True, nogil=True, inline="always", fastmath={"nsz", "arcp", "contract", "reassoc"},
                      error_model="numpy")


@_formula
def valve_opening(spool, deadband, max_valve_area):
    """Signed opening [m^2] of a valve whose spool stands at ``spool`` [m^2]: the dead band
    ``deadband`` [m^2] removed, the rest rescaled so that ``max_valve_area`` still gives the full opening."""
    if deadband <= 0.0:
        return spool
    magnitude = abs(spool) - deadband
    if magnitude <= 0.0:
        return 0.0
    magnitude *= max_valve_area / (max_valve_area - deadband)
    return magnitude if spool > 0.0 else -magnitude


@_formula
def deadband_jump(opening, deadband, max_valve_area):
    """The spool command [m^2] that gives the signed ``opening`` [m^2] through
    :func:`valve_opening`'s dead band: the inverse of that map (0 stays at 0, the
    smallest opening asked for already moves air)."""
    if deadband <= 0.0 or opening == 0.0:
        return opening
    magnitude = deadband + abs(opening) * (max_valve_area - deadband) / max_valve_area
    return magnitude if opening > 0.0 else -magnitude


@numba.njit(cache=True, nogil=True)
def deadband_jump_array(openings, deadband, max_valve_area):
    """:func:`deadband_jump` element by element over a 1-D float64 array of openings [m^2]."""
    out = np.empty(openings.shape[0])
    for i in range(openings.shape[0]):
        out[i] = deadband_jump(openings[i], deadband, max_valve_area)
    return out


def jump(fraction: float, band: float, full: float) -> float:
    """Where a command ``fraction`` (0-1) of the way beyond a dead band ``band`` lands on a travel
    whose full value is ``full`` (any unit): ``band + fraction (full - band)``."""
    return band + fraction * (full - band)


@dataclass(frozen=True)
class CommandVoltage:
    """The command voltage of a valve (module docstring): ``neutral`` [V] (spool centred),
    ``polarity`` (+1: volts above neutral fill), the dead bands ``band_fill`` and ``band_vent``
    [V] from neutral and ``full_scale`` [V] from neutral to the full opening."""

    neutral: float
    polarity: int
    band_fill: float
    band_vent: float
    full_scale: float

    def volts(self, fraction: float, compensate: bool = True) -> float:
        """The command [V] for a signed ``fraction`` (-1 to 1) of the full opening (> 0 fills);
        ``compensate`` jumps the dead band, else the map is linear and leaves it in the loop."""
        magnitude = abs(fraction)
        if not compensate:
            offset = math.copysign(magnitude * self.full_scale, fraction)
        elif fraction > 0.0:
            offset = jump(magnitude, self.band_fill, self.full_scale)
        elif fraction < 0.0:
            offset = -jump(magnitude, self.band_vent, self.full_scale)
        else:
            offset = 0.0
        return self.neutral + self.polarity * offset

    def offset(self, volts: float) -> float:
        """How far ``volts`` [V] stands from neutral towards filling [V] (< 0: towards venting)."""
        return self.polarity * (float(volts) - self.neutral)

    def band(self, offset: float) -> float:
        """The dead band [V] on the side of ``offset`` (:meth:`offset`)."""
        return self.band_fill if offset > 0.0 else self.band_vent

    def travel(self, volts: float) -> float:
        """The signed fraction (-1 to 1) of the travel beyond the dead band that ``volts`` [V]
        commands: 0 inside the band, +-1 from the full scale on."""
        offset = self.offset(volts)
        band = self.band(offset)
        beyond = abs(offset) - band
        if beyond <= 0.0:
            return 0.0
        return math.copysign(min(beyond / (self.full_scale - band), 1.0), offset)
