"""The observation and action interface shared by the simulated and hardware environments.

Everything a controller or an agent sees is defined here, once, so that a
policy written against the simulation runs unchanged on the bench.

Observation (float32, shape (8,)); every entry is a physical quantity divided
by a fixed scale so that an agent sees values of order one:

===  ========================  ===========================  ==========  =========
idx  name                      quantity                     SI unit     scale
===  ========================  ===========================  ==========  =========
0    position                  measured contraction x       m           0.1 m
1    velocity                  velocity estimate dx/dt      m/s         0.1 m/s
2    pressure                  measured gauge pressure      Pa          1e5 Pa
3    reference                 r(t)                         m           0.1 m
4    reference_velocity        dr/dt                        m/s         0.1 m/s
5    reference_acceleration    d2r/dt2                      m/s^2       1 m/s^2
6    error                     r - measured x               m           0.01 m
7    previous_action           last applied valve opening   m^2         6.28e-6 m^2
===  ========================  ===========================  ==========  =========

So ``position`` is in units of 100 mm, ``pressure`` in bar gauge, ``error`` in
cm and ``previous_action`` as a fraction of the paper's 6.28 mm^2 limit. The
scales are constants (not derived from the plant parameters), so a policy
sees the same encoding on every plant. Decode with :meth:`ObservationLayout.si`.

Action: ``Box(-A_max, A_max, (1,), float32)`` in mm^2 of signed valve opening
(A_max = 6.28 mm^2 by default); > 0 fills from the supply, < 0 vents.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

__all__ = ["ObservationLayout", "OBSERVATION", "action_space", "observation_bounds", "observation_space",
           "M2_PER_MM2"]

M2_PER_MM2 = 1e-6


@dataclass(frozen=True)
class ObservationLayout:
    """Names, SI units and scales of the observation vector."""

    names: tuple[str, ...]
    units: tuple[str, ...]
    scales: tuple[float, ...]

    def index(self, name: str) -> int:
        """Position of ``name`` in the observation vector."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"unknown observation name {name!r}; the names are {list(self.names)}") from None

    def si(self, observation: np.ndarray, name: str) -> np.ndarray:
        """Value of ``name`` in SI units from an observation of shape (..., 8)."""
        i = self.index(name)
        return np.asarray(observation, dtype=np.float64)[..., i] * self.scales[i]

    @property
    def size(self) -> int:
        return len(self.names)


OBSERVATION = ObservationLayout(
    names=("position", "velocity", "pressure", "reference", "reference_velocity",
           "reference_acceleration", "error", "previous_action"),
    units=("m", "m/s", "Pa", "m", "m/s", "m/s^2", "m", "m^2"),
    scales=(0.1, 0.1, 1e5, 0.1, 0.1, 1.0, 0.01, 6.28e-6),
)


# Bounds of the observation in SI, per channel, for a plant (see observation_space)
VELOCITY_LIMIT = 10.0  # [m/s]: velocity estimate and reference velocity
ACCELERATION_LIMIT = 1000.0  # [m/s^2]: reference acceleration
INV_SCALES = 1.0 / np.array(OBSERVATION.scales)  # the simulation encodes with these very numbers


def observation_bounds(params) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) [SI] of every observation channel for ``params`` (float64, shape (8,)).

    The simulation saturates each channel at these values (as a sensor or a DAQ
    channel saturates at the end of its range) and :func:`observation_space`
    encodes the same numbers, so every observation lies in the space.
    """
    s = params.stroke
    a = params.max_valve_area
    low = np.array([-s, -VELOCITY_LIMIT, -params.atmospheric_pressure, -s, -VELOCITY_LIMIT,
                    -ACCELERATION_LIMIT, -2.0 * s, -a])
    high = np.array([2.0 * s, VELOCITY_LIMIT, 2.0 * params.supply_pressure, 2.0 * s, VELOCITY_LIMIT,
                     ACCELERATION_LIMIT, 2.0 * s, a])
    return low, high


def observation_space(params) -> spaces.Box:
    """Generous physical bounds (in the scaled units above), not a normalisation.

    Positions and the reference within one stroke beyond either stop, speeds
    within 10 m/s (free fall over the stroke reaches 1.4 m/s), gauge pressure
    from vacuum to twice the supply, reference accelerations within 1000 m/s^2
    (the built-in references stay below 0.1 m/s^2), the error within two
    strokes, the previous action within the valve limit.

    The bounds are a promise, not a likelihood: every channel saturates at
    them, as a sensor or a DAQ channel does at the end of its range. With the
    largest sensor noise ``PAMParams`` allows (1 mm, 10 kPa) the measured
    position and pressure stay far inside; the velocity estimate, a difference
    of noisy positions over one control period (noise std
    sqrt(2) position_noise / dt, 1.4 m/s at 1 mm and 1 kHz), saturates at
    +-10 m/s when the noise is large against dt (for example 1 mm at 10 kHz),
    and so do the derivatives of a user's reference faster than the bounds.

    ``params``: one ``PAMParams``, or a sequence of them for the union of their
    bounds (a vector env over a scenario grid).
    """
    plist = [params] if not isinstance(params, (list, tuple)) else list(params)
    bounds = [observation_bounds(p) for p in plist]
    low_si = np.min([b[0] for b in bounds], axis=0)
    high_si = np.max([b[1] for b in bounds], axis=0)
    return spaces.Box((low_si * INV_SCALES).astype(np.float32), (high_si * INV_SCALES).astype(np.float32),
                      dtype=np.float32)


def action_space(max_valve_area: float) -> spaces.Box:
    """Signed valve opening in mm^2, for a valve limit given in m^2."""
    limit = np.float32(max_valve_area / M2_PER_MM2)
    return spaces.Box(-limit, limit, shape=(1,), dtype=np.float32)
