"""The ``PAMParams`` fields identification can fit: their bounds and scales, and the check of a ``fit`` list."""

from __future__ import annotations

import math

from pam_gym.physics.params import UNITS, PAMParams

#: Fields that can be fitted -> (lower, upper) bounds [SI], from ``PAMParams``' validation ranges.
#: Open ends of those ranges are closed a little inside (``_OPEN``), and the dead band stops at 0.95.
_OPEN = 1e-9
FIT_BOUNDS: dict[str, tuple[float, float]] = {
    "mass": (_OPEN, math.inf),
    "discharge_coefficient": (_OPEN, 1.0),
    "damping": (0.0, math.inf),
    "coulomb_friction": (0.0, math.inf),
    "coulomb_velocity": (_OPEN, math.inf),
    "valve_time_constant": (0.0, math.inf),
    "valve_deadband": (0.0, 0.95),
    "turns": (_OPEN, math.inf),
    "critical_ratio": (_OPEN, 1.0 - _OPEN),
    "temperature": (_OPEN, math.inf),
}
#: Typical magnitude of each fittable field [SI]: the unit of the scaled variables and of the
#: finite-difference step (``fd_step`` times it). A fitted value of order 0 (no lag, no dead band) still
#: has a sensible scale.
FIT_SCALES: dict[str, float] = {
    "mass": 5.0, "discharge_coefficient": 0.3, "damping": 200.0, "coulomb_friction": 2.0,
    "coulomb_velocity": 1e-3, "valve_time_constant": 2e-3, "valve_deadband": 0.08, "turns": 1.25,
    "critical_ratio": 0.5, "temperature": 295.0,
}


def check_fit(fit, initial: PAMParams) -> tuple[str, ...]:
    """``fit`` (names, or one comma-separated string) as a tuple of fittable fields, each once, each inside its
    bounds at ``initial``; ``ValueError`` naming the field otherwise."""
    if isinstance(fit, str):
        fit = [f.strip() for f in fit.split(",") if f.strip()]
    fit = tuple(fit)
    if not fit:
        raise ValueError(f"fit names no field; fittable fields: {sorted(FIT_BOUNDS)}")
    for name in fit:
        if name not in FIT_BOUNDS:
            raise ValueError(f"cannot fit {name!r}; fittable fields: {sorted(FIT_BOUNDS)}, and "
                             "command_delay_periods beside them")
    if len(set(fit)) != len(fit):
        raise ValueError(f"fit = {list(fit)} names a field twice")
    for name in fit:
        lo, hi = FIT_BOUNDS[name]
        value = getattr(initial, name)
        if not lo <= value <= hi:
            raise ValueError(f"initial {name} = {value:g} {UNITS[name]} is outside the fitting range "
                             f"[{lo:g}, {hi:g}] {UNITS[name]}")
    return fit
