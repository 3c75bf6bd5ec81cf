"""External load disturbances: a force on the mass [N] as a function of the time since reset [s].

Sign: **positive lifts**, it acts along +x (the contraction, upwards) against gravity; the plant
adds it where the weight enters (``docs/model.md``)::

    M dv/dt = A(x) (P - Patm) - M g + F_d(t) - c v - F_c tanh(v / v_c)

so ``StepForce(0.0, M g)`` cancels the weight, and a lifting force larger than the muscle's pull
minus the weight lifts the mass off the lower stop. The environments hold the force over each
control period (zero-order hold), sampled at the period's start: ``F_d(k dt)`` acts on
``[k dt, (k + 1) dt)``.

A disturbance is any :class:`Disturbance` or any callable of one float, the time [s], returning
newtons (:func:`as_disturbance` wraps it in :class:`Function`); it must be a pure function of
time, as the environments evaluate it ahead, a block of periods at a time. Built-ins:
:class:`StepForce`, :class:`SineForce`, :class:`SineSum` and :class:`BandLimitedForce` (random,
band-limited, seeded), which add with ``+`` (a :class:`Sum`). Every built-in evaluates an array
of times element by element in compiled or exact code, so one time gives the same bits alone
or among others (the scalar env, the vector env and the compiled rollouts agree bit for bit).
"""

from __future__ import annotations

import math
import numbers
from abc import ABC, abstractmethod
from collections.abc import Callable

import numba
import numpy as np

__all__ = ["Disturbance", "StepForce", "SineForce", "SineSum", "BandLimitedForce", "Sum", "Function",
           "as_disturbance", "MAX_FORCE", "MAX_FREQUENCY", "MAX_COMPONENTS"]

TWO_PI = 2.0 * math.pi
#: [N] the largest force a built-in may reach, beyond the DMSP-40's 6 kN at 6 bar: a larger
#: value is almost surely a unit slip.
MAX_FORCE = 1.0e4
#: [Hz] the highest frequency of a built-in (a 1 ms hold cannot follow anything near it).
MAX_FREQUENCY = 1.0e3
#: the most sines of a :class:`BandLimitedForce`.
MAX_COMPONENTS = 4096


def _real(cls: str, name: str, value, unit: str, low: float, high: float, open_low: bool = False) -> float:
    """``value`` as a finite float in [low, high] (``(low, high]`` if ``open_low``; an infinite bound is
    open), or the one-line error naming it and the range."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{cls}: {name} = {value!r} must be a real number in {unit}, got {type(value).__name__}")
    value = float(value)
    if not (math.isfinite(value) and (low < value if open_low else low <= value) and value <= high):
        left = "(" if open_low or math.isinf(low) else "["
        right = ")" if math.isinf(high) else "]"
        raise ValueError(f"{cls}: {name} = {value!r} {unit} is outside the allowed range "
                         f"{left}{low:g}, {high:g}{right} {unit}")
    return value


def _times(t) -> np.ndarray:
    return np.ascontiguousarray(np.atleast_1d(np.asarray(t, dtype=np.float64)))


@numba.njit(cache=True, nogil=True)
def _sine_sum_into(t, offset, amplitudes, omegas, phases, out):
    # compiled, element by element and in component order: the same bits for a time alone or in an array
    for m in range(t.shape[0]):
        f = offset
        for k in range(amplitudes.shape[0]):
            f += amplitudes[k] * math.sin(omegas[k] * t[m] + phases[k])
        out[m] = f


class Disturbance(ABC):
    """A force on the mass [N] (positive lifting) as a function of the time since reset [s].

    ``d(t)`` for a float ``t`` is a float; for an array, an array of its shape. ``d1 + d2`` is
    their :class:`Sum`. A random disturbance (``random`` True) is a generator: the environment
    draws a realisation from its reset generator at every reset (:meth:`sample`).
    """

    random = False

    @abstractmethod
    def forces(self, t: np.ndarray) -> np.ndarray:
        """Forces [N] at the times ``t`` [s] ((M,) float64) as a new (M,) float64 array."""

    def sample(self, rng: np.random.Generator) -> Disturbance:
        """The disturbance of one episode: itself, or for a random one a realisation drawn from ``rng``."""
        return self

    def __call__(self, t):
        if self.random:
            raise TypeError(f"{self!r} is random: draw a realisation with .sample(rng) first "
                            "(the environment does at every reset)")
        values = self.forces(_times(t))
        return float(values[0]) if np.ndim(t) == 0 else values.reshape(np.shape(t))

    def __add__(self, other) -> Sum:
        return Sum(self, _operand(other))

    def __radd__(self, other) -> Disturbance:
        if isinstance(other, numbers.Real) and not isinstance(other, (bool, np.bool_)) and other == 0:
            return self  # sum([d1, d2, ...]) starts from 0
        return Sum(_operand(other), self)


def _operand(other) -> Disturbance:
    if isinstance(other, Disturbance):
        return other
    if isinstance(other, numbers.Real):
        raise TypeError(f"cannot add the number {other!r} to a disturbance: a constant force F [N] is "
                        "StepForce(0.0, F)")
    return as_disturbance(other, "the added disturbance")


class StepForce(Disturbance):
    """``force`` [N] from ``time`` [s] on (t >= time), 0 before.

    Args:
        time: [s], in [0, inf).
        force: [N], in [-MAX_FORCE, MAX_FORCE]; positive lifts.
    """

    def __init__(self, time: float, force: float) -> None:
        self.time = _real("StepForce", "time", time, "s", 0.0, math.inf)
        self.force = _real("StepForce", "force", force, "N", -MAX_FORCE, MAX_FORCE)

    def forces(self, t):
        return np.where(t >= self.time, self.force, 0.0)

    def __repr__(self) -> str:
        return f"StepForce(time={self.time!r}, force={self.force!r})"


class SineSum(Disturbance):
    """``offset + sum_k amplitudes[k] sin(2 pi frequencies[k] t + phases[k])`` [N].

    Args:
        amplitudes: [N], each in [0, MAX_FORCE], with ``|offset| + sum(amplitudes) <= MAX_FORCE``.
        frequencies: [Hz], each in [0, MAX_FREQUENCY].
        phases: [rad], finite (default 0).
        offset: [N].
    """

    def __init__(self, amplitudes, frequencies, phases=None, offset: float = 0.0) -> None:
        cls = type(self).__name__
        self.amplitudes = np.ascontiguousarray(np.atleast_1d(np.asarray(amplitudes, dtype=np.float64)))
        self.frequencies = np.ascontiguousarray(np.atleast_1d(np.asarray(frequencies, dtype=np.float64)))
        self.phases = (np.zeros_like(self.amplitudes) if phases is None
                       else np.ascontiguousarray(np.atleast_1d(np.asarray(phases, dtype=np.float64))))
        if not (self.amplitudes.ndim == 1 and self.amplitudes.shape == self.frequencies.shape == self.phases.shape):
            raise ValueError(f"{cls}: amplitudes {self.amplitudes.shape}, frequencies {self.frequencies.shape} and "
                             f"phases {self.phases.shape} must be 1-D of one length")
        for name, values, unit, low, high in (("amplitudes", self.amplitudes, "N", 0.0, MAX_FORCE),
                                              ("frequencies", self.frequencies, "Hz", 0.0, MAX_FREQUENCY),
                                              ("phases", self.phases, "rad", -math.inf, math.inf)):
            bad = np.flatnonzero(~((values >= low) & (values <= high) & np.isfinite(values)))
            if bad.size:
                raise ValueError(f"{cls}: {name}[{bad[0]}] = {float(values[bad[0]])!r} {unit} is outside the "
                                 f"allowed range [{low:g}, {high:g}] {unit}")
        self.offset = _real(cls, "offset", offset, "N", -MAX_FORCE, MAX_FORCE)
        peak = abs(self.offset) + float(np.sum(self.amplitudes))
        if peak > MAX_FORCE:
            raise ValueError(f"{cls}: |offset| + sum(amplitudes) = {peak:g} N is outside the allowed range "
                             f"[0, {MAX_FORCE:g}] N")
        self._omegas = TWO_PI * self.frequencies

    def forces(self, t):
        out = np.empty(t.shape[0])
        _sine_sum_into(t, self.offset, self.amplitudes, self._omegas, self.phases, out)
        return out

    def __repr__(self) -> str:
        return (f"SineSum(amplitudes={self.amplitudes.tolist()!r}, frequencies={self.frequencies.tolist()!r}, "
                f"phases={self.phases.tolist()!r}, offset={self.offset!r})")


class SineForce(SineSum):
    """``offset + amplitude sin(2 pi frequency t + phase)`` [N].

    Args:
        amplitude: [N], in [0, MAX_FORCE]. frequency: [Hz], in [0, MAX_FREQUENCY].
        phase: [rad]. offset: [N], with ``|offset| + amplitude <= MAX_FORCE``.
    """

    def __init__(self, amplitude: float, frequency: float, phase: float = 0.0, offset: float = 0.0) -> None:
        self.amplitude = _real("SineForce", "amplitude", amplitude, "N", 0.0, MAX_FORCE)
        self.frequency = _real("SineForce", "frequency", frequency, "Hz", 0.0, MAX_FREQUENCY)
        self.phase = _real("SineForce", "phase", phase, "rad", -math.inf, math.inf)
        super().__init__([self.amplitude], [self.frequency], [self.phase], offset)

    def __repr__(self) -> str:
        return (f"SineForce(amplitude={self.amplitude!r}, frequency={self.frequency!r}, phase={self.phase!r}, "
                f"offset={self.offset!r})")


class BandLimitedForce(Disturbance):
    """A random force of standard deviation ``std`` [N] with no power above ``cutoff`` [Hz].

    A realisation is a sum of ``components`` sines of equal amplitude ``std sqrt(2 / components)``
    (so the mean square over time, and over realisations, is ``std^2``), random phases, and
    frequencies jittered in equal bands of ``(0, cutoff]``: component j lies uniformly in
    ``cutoff (j, j + 1] / components``, so the spectrum is flat up to the cutoff, nothing lies
    above it, and the signal never repeats. It is defined for every t, with no grid.

    Seeds: with ``seed=None`` (the default) the disturbance is random: the environment draws a
    new realisation from its reset generator at every reset (after the draws it made before
    disturbances existed, so the rest of the episode is unchanged), and the same reset seed gives
    the same force, bit for bit. With an integer ``seed`` the realisation is fixed (the same
    every episode, whatever the reset seed) and the object can be called directly.

    Args:
        std: [N], in (0, MAX_FORCE / 4] (so that 4 standard deviations stay below MAX_FORCE).
        cutoff: [Hz], in (0, MAX_FREQUENCY].
        components: sines per realisation, 1 to MAX_COMPONENTS.
        seed: None (drawn at every reset) or an integer >= 0 (one fixed realisation).
    """

    def __init__(self, std: float, cutoff: float, components: int = 64, seed: int | None = None) -> None:
        self.std = _real("BandLimitedForce", "std", std, "N", 0.0, MAX_FORCE / 4, open_low=True)
        self.cutoff = _real("BandLimitedForce", "cutoff", cutoff, "Hz", 0.0, MAX_FREQUENCY, open_low=True)
        if isinstance(components, (bool, np.bool_)) or not isinstance(components, (int, np.integer)) \
                or not 1 <= components <= MAX_COMPONENTS:
            raise ValueError(f"BandLimitedForce: components = {components!r} is outside the allowed range "
                             f"[1, {MAX_COMPONENTS}] (an integer)")
        self.components = int(components)
        if seed is not None and (isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer))
                                 or seed < 0):
            raise ValueError(f"BandLimitedForce: seed = {seed!r} is outside the allowed range: None or an "
                             "integer in [0, inf)")
        self.seed = None if seed is None else int(seed)
        self.random = self.seed is None
        self._fixed = None if self.seed is None else self._draw(np.random.default_rng(self.seed))

    def _draw(self, rng: np.random.Generator) -> SineSum:
        k = self.components
        band = self.cutoff / k
        # 1 - U in (0, 1]: a frequency never 0 (a constant) and never above the cutoff
        frequencies = band * (np.arange(k) + (1.0 - rng.random(k)))
        phases = rng.uniform(0.0, TWO_PI, k)
        return SineSum(np.full(k, self.std * math.sqrt(2.0 / k)), frequencies, phases)

    def sample(self, rng):
        return self._fixed if self._fixed is not None else self._draw(rng)

    def forces(self, t):
        if self._fixed is None:
            raise TypeError(f"{self!r} is random: draw a realisation with .sample(rng) first "
                            "(the environment does at every reset)")
        return self._fixed.forces(t)

    def __repr__(self) -> str:
        return (f"BandLimitedForce(std={self.std!r}, cutoff={self.cutoff!r}, components={self.components}, "
                f"seed={self.seed!r})")


class Sum(Disturbance):
    """The sum of disturbances [N], added in the order given (nested sums are flattened)."""

    def __init__(self, *terms: Disturbance) -> None:
        flat: list[Disturbance] = []
        for k, term in enumerate(terms):
            if not isinstance(term, Disturbance):
                raise TypeError(f"Sum: term {k} = {term!r} must be a Disturbance (a callable: as_disturbance(f))")
            flat.extend(term.terms if isinstance(term, Sum) else [term])
        if not flat:
            raise ValueError("Sum: needs at least one term")
        self.terms = tuple(flat)
        self.random = any(term.random for term in flat)

    def sample(self, rng):
        if not self.random:
            return self
        return Sum(*(term.sample(rng) for term in self.terms))  # random terms draw in the order given

    def forces(self, t):
        total = self.terms[0].forces(t)
        for term in self.terms[1:]:
            total = total + term.forces(t)
        return total

    def __repr__(self) -> str:
        return " + ".join(repr(term) for term in self.terms)


class Function(Disturbance):
    """A user's callable ``fn(t: float [s]) -> float [N]`` as a disturbance.

    It is called once per time with a Python float; each value must be a finite real number within
    [-MAX_FORCE, MAX_FORCE] N, checked at every call (and once at t = 0 s when wrapped, so a bad
    function fails where it is given). It must be a pure function of time: the environments
    evaluate a block of periods ahead.
    """

    def __init__(self, fn: Callable[[float], float]) -> None:
        if not callable(fn):
            raise TypeError(f"Function: {fn!r} is not callable; a disturbance is a callable of t [s] returning N")
        self.fn = fn
        self.forces(np.zeros(1))

    def forces(self, t):
        out = np.empty(t.shape[0])
        fn = self.fn
        for m, tm in enumerate(t.tolist()):
            value = fn(tm)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real) \
                    or not (-MAX_FORCE <= value <= MAX_FORCE):
                raise ValueError(f"disturbance {self!r} at t = {tm!r} s returned {value!r}: it must be a real "
                                 f"number of newtons in [{-MAX_FORCE:g}, {MAX_FORCE:g}] N")
            out[m] = value
        return out

    def __repr__(self) -> str:
        name = getattr(self.fn, "__qualname__", None) or type(self.fn).__name__
        return f"Function({name})"


def as_disturbance(value, name: str = "disturbance") -> Disturbance | None:
    """``value`` as a :class:`Disturbance`: None stays None, a Disturbance is itself, another callable of
    t [s] is wrapped in :class:`Function`; anything else raises ``TypeError`` naming ``name``."""
    if value is None or isinstance(value, Disturbance):
        return value
    if callable(value) and not isinstance(value, type):
        return Function(value)
    hint = " (a constant force F [N] is StepForce(0.0, F))" if isinstance(value, numbers.Real) else ""
    raise TypeError(f"{name} = {value!r} must be a pam_gym.signals.disturbances.Disturbance, a callable of "
                    f"t [s] returning N, or None{hint}")
