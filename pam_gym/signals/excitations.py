"""Valve excitations: open-loop commands u(t) [mm^2] for identification and for
training an inverse model (paper Section 5.1)."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np

from pam_gym.physics.params import PAPER_MAX_VALVE_AREA

__all__ = ["Excitation", "Eq21Excitation", "APRBS"]

TWO_PI = 2.0 * math.pi


class Excitation(ABC):
    """An open-loop valve command u(t) in mm^2 of signed opening."""

    @abstractmethod
    def command(self, t: float | np.ndarray) -> float | np.ndarray:
        """Valve opening [mm^2] at time(s) t [s]."""


class Eq21Excitation(Excitation):
    """The paper's eq. 21 data-generation signal with Table 3's values.

    ``value(t) = a4 * sum_i (a_i sin(2 pi f_i t) + b_i) + b4`` exactly as
    printed (the paper gives no unit; it calls it "around 0.5 V"). With
    a4 = 3.33e-8 the sum only makes sense as m^2 of valve opening (docs/model.md):
    :meth:`command` returns ``a4 * sum_i (...)`` read as m^2, in mm^2, without
    the b4 bias (-0.07 to 1.87 mm^2: almost only filling, of small amplitude).
    """

    def __init__(self, a: Sequence[float] = (10.5, 9.1, 9.5), f: Sequence[float] = (2.0, 5.0, 20.0),
                 b: Sequence[float] = (9.0, 9.0, 9.0), a4: float = 3.33e-8, b4: float = 0.5) -> None:
        self.a, self.f, self.b = (np.asarray(v, dtype=float) for v in (a, f, b))
        self.a4, self.b4 = float(a4), float(b4)

    def _sum(self, t):
        t = np.asarray(t, dtype=float)[..., None]
        return np.sum(self.a * np.sin(TWO_PI * self.f * t) + self.b, axis=-1)

    def value(self, t):
        """Eq. 21 as printed."""
        return self.a4 * self._sum(t) + self.b4

    def command(self, t):
        return self.a4 * self._sum(t) * 1e6


class APRBS(Excitation):
    """Amplitude-modulated pseudo-random binary sequence over the whole valve range.

    Levels are uniform in ``[-valve_limit, valve_limit]`` mm^2, each held for a
    time uniform in ``hold_range`` [s]. Filling is about 11 times faster than
    venting on this plant, so filling levels are held ``fill_hold_ratio`` as
    long; without it an open-loop run sits on the upper stop. The sequence is
    fixed by ``seed`` and ``duration``.
    """

    def __init__(self, duration: float, valve_limit: float = PAPER_MAX_VALVE_AREA * 1e6,
                 hold_range: tuple[float, float] = (0.05, 0.5), fill_hold_ratio: float = 0.1, seed: int = 0) -> None:
        if not (duration > 0.0 and math.isfinite(duration)):
            raise ValueError(f"APRBS: duration = {duration!r} s must be positive and finite")
        if not (0.0 < hold_range[0] <= hold_range[1]):
            raise ValueError(f"APRBS: hold_range = {hold_range!r} s must satisfy 0 < low <= high")
        if not (0.0 < fill_hold_ratio <= 1.0):
            raise ValueError(f"APRBS: fill_hold_ratio = {fill_hold_ratio!r} must be in (0, 1]")
        rng = np.random.default_rng(seed)
        levels, starts, t = [], [], 0.0
        while t < duration:
            level = rng.uniform(-valve_limit, valve_limit)
            hold = rng.uniform(*hold_range) * (fill_hold_ratio if level > 0.0 else 1.0)
            levels.append(level)
            starts.append(t)
            t += hold
        self.levels = np.array(levels)
        self.starts = np.array(starts)
        self.duration = float(duration)

    def command(self, t):
        i = np.searchsorted(self.starts, t, side="right") - 1
        return self.levels[np.clip(i, 0, self.levels.size - 1)]
