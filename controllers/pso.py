r"""Particle swarm optimisation: batched, bounded, reproducible, resumable.

The paper tunes its controller gains with a particle swarm; that optimiser is
part of the product, so it lives here rather than behind a library: the PSO
packages on PyPI are unmaintained or evaluate one particle at a time, while our
cost (a closed-loop simulation of the whole swarm on the batched plant) wants
the whole swarm in one call. Benchmarks against pyswarms and nevergrad:
``benchmarks/pso_vs_libraries.py``.

Algorithm (constriction form, Clerc & Kennedy 2002)
---------------------------------------------------
N particles move in a D-dimensional box. Each dimension is searched in its
*scaled* coordinate ``z``: ``z = x`` (``"linear"``) or ``z = log10(x)``
(``"log"``, for gains spanning decades; requires ``lower > 0``). The cost always
receives natural values ``x``. With ``r1, r2 ~ U(0, 1)`` drawn per particle and
dimension, at iteration k = 1, 2, ...::

    v <- w_k v + c1 r1 (p - z) + c2 r2 (g - z)
    v <- clip(v, -vmax, vmax),            vmax = max_velocity * (z_hi - z_lo)
    z <- z + v,                           then the bound rule below

``p`` is the particle's personal best, ``g`` the best personal best of its
neighbourhood: the whole swarm (``topology="global"``, the default) or the
particle and its two neighbours on a ring of particle indices
(``topology="ring"``, the lbest variant: slower to converge, harder to trap).
Defaults: ``w = 0.7298``, ``c1 = c2 = 1.49618`` (the constriction coefficient
chi = 0.7298 for phi = 4.1 folded into the weights), ``max_velocity = 0.5``.
``inertia=(w_start, w_end)`` instead decreases w linearly from ``w_start`` at
iteration 1 to ``w_end`` at iteration ``iterations``.

Initial swarm (iteration 0): positions uniform in the scaled box (the first
rows may be given by ``initial``), velocities ``(u - z) / 2`` with ``u``
another uniform point (SPSO 2007), clamped to vmax.

Bound handling: clamp and zero the velocity ("absorbing walls"). A coordinate
that leaves ``[z_lo, z_hi]`` is set to the bound it crossed and its velocity
component to 0, so the particle can settle on a bound, which is where gain
optima often lie (a gain limited by saturation or stability). No wrapping: a
particle never jumps to the other side of the box. Natural values are clipped
to ``[lower, upper]`` after ``10 ** z``, so rounding never puts a point outside
either: the cost never sees an out-of-bounds point.

Costs that are NaN or infinite count as ``+inf``: never a best. If every cost
of the initial swarm is non-finite the run stops with a ``ValueError``.

Stopping: after ``iterations`` iterations; before an iteration whose N
evaluations would exceed ``max_evaluations``; when the best cost has not
improved by more than ``stall_tolerance`` (absolute) over the last
``stall_iterations`` iterations; or when ``callback`` returns True.

Reproducibility: one ``numpy.random.Generator(PCG64(seed))`` draws everything,
in a fixed order, so a seed fixes the run bit for bit on a given machine.
``checkpoint=path`` writes the whole state (swarm, bests, history, iteration,
the generator's state, the options, the caller's ``problem`` description and
the wall time spent so far) as JSON after every completed iteration,
atomically; a run resumed from it (``resume=True``) ends with the same result,
bit for bit, as the run that was never interrupted.

A checkpoint resumes only under the trajectory options it was written with and
the same ``problem`` (a JSON description of whatever defines the cost: the
optimiser cannot see inside the cost, so the caller says what it is). A file
that is not valid JSON, lacks a key, holds a value of the wrong type or shape,
or a state the algorithm cannot reach (a position outside the bounds, a
non-finite velocity, an iteration beyond the budget) raises
:class:`CheckpointError` naming the file and the value.
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence, TextIO

import numpy as np

__all__ = ["minimize", "PSOResult", "PSOHistory", "PSOState", "ProgressPrinter", "plot_convergence",
           "CheckpointError", "W_CONSTRICTION", "C_CONSTRICTION"]

#: Clerc & Kennedy's constriction coefficient chi for phi = c1 + c2 = 4.1.
W_CONSTRICTION = 0.7298
#: chi * 2.05: the cognitive and social weights of the constriction form.
C_CONSTRICTION = 1.49618

CHECKPOINT_FORMAT = "pam-gym-pso-checkpoint"
CHECKPOINT_VERSION = 2  # 2: the problem description and the accumulated wall time

Cost = Callable[[np.ndarray], np.ndarray]


# ----------------------------------------------------------------------------- public records


@dataclass(frozen=True)
class PSOHistory:
    """What the swarm did, one entry per iteration k = 0 (the initial swarm) ... nit.

    Plot ``best`` and ``mean`` against ``iteration`` (or ``nfev``), or call
    :func:`plot_convergence`.

    Attributes:
        iteration: (nit + 1,) int, 0 ... nit.
        best: (nit + 1,) the best cost found up to and including iteration k.
        mean: (nit + 1,) the mean of the finite costs of the swarm evaluated
            at iteration k (NaN if none was finite).
        nfev: (nit + 1,) int, cost evaluations (particles) up to and including iteration k.
    """

    iteration: np.ndarray
    best: np.ndarray
    mean: np.ndarray
    nfev: np.ndarray

    def __len__(self) -> int:
        return int(self.iteration.size)


@dataclass(frozen=True)
class PSOResult:
    """The outcome of :func:`minimize`.

    Attributes:
        x: (D,) the best point found, in natural values (what the cost saw).
        cost: its cost.
        history: per-iteration record (:class:`PSOHistory`).
        nfev: cost evaluations, counted in particles (N per call of the cost).
        nit: iterations after the initial swarm.
        reason: why it stopped: ``"iterations"``, ``"max_evaluations"``,
            ``"stall"`` or ``"callback"``.
        message: the same in words.
        seed: the seed of the run (drawn from OS entropy when none was given):
            pass it again to repeat the run.
        elapsed: wall time of this call [s].
        total_elapsed: wall time of this call and of the runs it resumed, up to
            their last checkpoint [s] (equal to ``elapsed`` for a fresh run).
    """

    x: np.ndarray
    cost: float
    history: PSOHistory
    nfev: int
    nit: int
    reason: str
    message: str
    seed: int
    elapsed: float
    total_elapsed: float


@dataclass(frozen=True)
class PSOState:
    """What a callback sees after each iteration (iteration 0 is the initial swarm).

    Attributes:
        iteration: iterations completed. iterations: the iteration budget.
        best_cost: the best cost so far. best_x: (D,) its point (a copy).
        mean_cost: mean finite cost of this iteration's swarm (NaN if none).
        nfev: evaluations so far. max_evaluations: the evaluation budget (None: none).
        elapsed: wall time of this call [s] (a resumed run counts from its resumption).
        evaluations_per_second: evaluations of this call / elapsed [1/s].
        time_left: estimated seconds to the iteration or evaluation budget, whichever
            comes first, at the rate so far (a stall may end the run sooner) [s].
    """

    iteration: int
    iterations: int
    best_cost: float
    best_x: np.ndarray
    mean_cost: float
    nfev: int
    max_evaluations: int | None
    elapsed: float
    evaluations_per_second: float
    time_left: float


class ProgressPrinter:
    """Callback that prints one line every ``every`` iterations and at the iteration budget::

        iter   40/100  best 1.234567e-03  1520 evals/s  left 0:00:01

    Args:
        every: print period [iterations], >= 1.
        stream: where to print (default: ``sys.stderr``).
    """

    def __init__(self, every: int = 10, stream: TextIO | None = None) -> None:
        self.every = _integer("every", every, 1)
        self.stream = stream

    def __call__(self, state: PSOState) -> bool:
        if state.iteration % self.every == 0 or state.iteration == state.iterations:
            width = len(str(state.iterations))
            left = "?" if not math.isfinite(state.time_left) else _clock(state.time_left)
            print(f"iter {state.iteration:>{width}}/{state.iterations}  best {state.best_cost:.6e}  "
                  f"{state.evaluations_per_second:.0f} evals/s  left {left}",
                  file=self.stream if self.stream is not None else sys.stderr, flush=True)
        return False


def _clock(seconds: float) -> str:
    """h:mm:ss of a duration [s]."""
    total = int(round(seconds))
    return f"{total // 3600}:{total % 3600 // 60:02d}:{total % 60:02d}"


# ----------------------------------------------------------------------------- validated options


@dataclass(frozen=True)
class _Options:
    """Validated options. Arrays (D,) are in natural values except ``z_lo``, ``z_hi``, ``vmax``."""

    lower: np.ndarray
    upper: np.ndarray
    log: np.ndarray  # (D,) bool: dimension searched in log10
    swarm_size: int
    iterations: int
    seed: int
    c1: float
    c2: float
    inertia: float | tuple[float, float]
    max_velocity: np.ndarray  # (D,) fraction of the scaled range
    topology: str
    initial: np.ndarray | None  # (k, D), natural values
    max_evaluations: int | None
    stall_iterations: int | None
    stall_tolerance: float
    problem: Any  # the caller's description of the cost, as JSON data: checkpoints resume only under it

    @property
    def dim(self) -> int:
        return int(self.lower.size)

    @property
    def z_lo(self) -> np.ndarray:
        return np.where(self.log, np.log10(np.where(self.log, self.lower, 1.0)), self.lower)

    @property
    def z_hi(self) -> np.ndarray:
        return np.where(self.log, np.log10(np.where(self.log, self.upper, 1.0)), self.upper)

    @property
    def vmax(self) -> np.ndarray:
        return self.max_velocity * (self.z_hi - self.z_lo)

    def weight(self, k: int) -> float:
        """Inertia w_k of iteration k >= 1."""
        if isinstance(self.inertia, float):
            return self.inertia
        start, end = self.inertia
        if self.iterations == 1:
            return start
        return start + (end - start) * (k - 1) / (self.iterations - 1)

    def natural(self, z: np.ndarray) -> np.ndarray:
        """Natural values (N, D) of scaled positions (N, D), inside [lower, upper]."""
        x = z.copy()
        x[:, self.log] = 10.0 ** z[:, self.log]
        return np.clip(x, self.lower, self.upper)

    def scaled(self, x: np.ndarray) -> np.ndarray:
        """Scaled positions of natural values (N, D)."""
        return np.where(self.log, np.log10(np.where(self.log, x, 1.0)), x)

    def trajectory(self) -> dict[str, Any]:
        """The options that fix the trajectory, as JSON values: a checkpoint resumes only under these."""
        out: dict[str, Any] = {
            "dimension": self.dim,
            "lower": self.lower.tolist(),
            "upper": self.upper.tolist(),
            "scale": ["log" if s else "linear" for s in self.log],
            "swarm_size": self.swarm_size,
            "seed": self.seed,
            "c1": self.c1,
            "c2": self.c2,
            "inertia": self.inertia if isinstance(self.inertia, float) else list(self.inertia),
            "max_velocity": _encode(self.max_velocity),  # inf (no clamp) as the string 'inf': strict JSON
            "topology": self.topology,
            "initial": None if self.initial is None else self.initial.tolist(),
        }
        if not isinstance(self.inertia, float):
            out["iterations"] = self.iterations  # the inertia schedule spans them
        return out

    def stopping(self) -> dict[str, Any]:
        """The stopping options (free to change on resume), as JSON values."""
        return {"iterations": self.iterations, "max_evaluations": self.max_evaluations,
                "stall_iterations": self.stall_iterations, "stall_tolerance": self.stall_tolerance}


def _integer(name: str, value: Any, minimum: int) -> int:
    """An int >= minimum (bools refused)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} = {value!r} must be an integer >= {minimum}")
    if value < minimum:
        raise ValueError(f"{name} = {value!r} is outside the allowed range [{minimum}, inf)")
    return int(value)


def _real(name: str, value: Any, minimum: float = -math.inf) -> float:
    """A finite float >= minimum."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} must be a real number") from None
    if not math.isfinite(out) or out < minimum:
        raise ValueError(f"{name} = {value!r} is outside the allowed range [{minimum}, inf)")
    return out


def _per_dimension(name: str, value: Any, dim: int) -> np.ndarray:
    """A number or a (D,) array as float64 (D,)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        return np.full(dim, float(arr))
    if arr.shape != (dim,):
        raise ValueError(f"{name} has shape {arr.shape}; expected a number or shape ({dim},)")
    return arr.copy()


def _bounds(lower: Any, upper: Any, scale: str | Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lower (D,), upper (D,), log (D,) bool), validated."""
    lo = np.asarray(lower, dtype=np.float64)
    hi = np.asarray(upper, dtype=np.float64)
    if lo.ndim != 1 or lo.size == 0:
        raise ValueError(f"lower has shape {lo.shape}; expected (D,) with D >= 1")
    if hi.shape != lo.shape:
        raise ValueError(f"upper has shape {hi.shape}; expected {lo.shape}, the shape of lower")
    for name, arr in (("lower", lo), ("upper", hi)):
        if not np.all(np.isfinite(arr)):
            i = int(np.flatnonzero(~np.isfinite(arr))[0])
            raise ValueError(f"{name}[{i}] = {float(arr[i])!r} must be finite")
    if np.any(lo >= hi):
        i = int(np.flatnonzero(lo >= hi)[0])
        raise ValueError(f"lower[{i}] = {float(lo[i])!r} >= upper[{i}] = {float(hi[i])!r}: "
                         "each lower bound must be < its upper bound")
    names = [scale] * lo.size if isinstance(scale, str) else list(scale)
    if len(names) != lo.size:
        raise ValueError(f"scale has {len(names)} entries; expected 1 or D = {lo.size}")
    for i, s in enumerate(names):
        if s not in ("linear", "log"):
            raise ValueError(f"scale[{i}] = {s!r}; allowed: 'linear', 'log'")
    log = np.array([s == "log" for s in names])
    if np.any(log & (lo <= 0)):
        i = int(np.flatnonzero(log & (lo <= 0))[0])
        raise ValueError(f"lower[{i}] = {float(lo[i])!r} with scale 'log': a log-scale dimension needs lower > 0")
    return lo, hi, log


def _json_data(name: str, value: Any) -> Any:
    """``value`` as plain JSON data (tuples become lists), so that it compares equal to what a checkpoint holds."""
    try:
        return json.loads(json.dumps(value, allow_nan=False))
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} = {value!r} must be JSON data (dicts, lists, strings, finite numbers, "
                         f"booleans, None): {err}") from None


def _options(lower: Any, upper: Any, *, swarm_size: Any, iterations: Any, seed: Any, scale: Any, inertia: Any,
             c1: Any, c2: Any, max_velocity: Any, topology: Any, initial: Any, max_evaluations: Any,
             stall_iterations: Any, stall_tolerance: Any, problem: Any) -> _Options:
    """Validate the arguments of :func:`minimize`."""
    lo, hi, log = _bounds(lower, upper, scale)
    dim = lo.size
    swarm_size = _integer("swarm_size", swarm_size, 2)
    iterations = _integer("iterations", iterations, 1)
    seed = int(np.random.SeedSequence().entropy) if seed is None else _integer("seed", seed, 0)
    if isinstance(inertia, (tuple, list)):
        if len(inertia) != 2:
            raise ValueError(f"inertia = {inertia!r}; expected a number or (w_start, w_end)")
        weight: float | tuple[float, float] = (_real("inertia[0]", inertia[0]), _real("inertia[1]", inertia[1]))
    else:
        weight = _real("inertia", inertia)
    vmax = _per_dimension("max_velocity", max_velocity, dim)
    if not np.all(vmax > 0):  # NaN fails too; inf means no clamp
        i = int(np.flatnonzero(~(vmax > 0))[0])
        raise ValueError(f"max_velocity[{i}] = {float(vmax[i])!r} is outside the allowed range (0, inf]")
    if topology not in ("global", "ring"):
        raise ValueError(f"topology = {topology!r}; allowed: 'global', 'ring'")
    if topology == "ring" and swarm_size < 3:
        raise ValueError(f"swarm_size = {swarm_size} with topology 'ring': a ring needs swarm_size >= 3")
    start = None
    if initial is not None:
        start = np.array(initial, dtype=np.float64, ndmin=2)
        if start.ndim != 2 or start.shape[1] != dim or not 1 <= start.shape[0] <= swarm_size:
            raise ValueError(f"initial has shape {np.shape(initial)}; expected (D,) or (k, D) with D = {dim} "
                             f"and 1 <= k <= swarm_size = {swarm_size}")
        outside = ~((start >= lo) & (start <= hi))  # NaN counts as outside
        if outside.any():
            r, c = (int(i[0]) for i in np.nonzero(outside))
            raise ValueError(f"initial[{r}, {c}] = {float(start[r, c])!r} is outside the bounds "
                             f"[{float(lo[c])!r}, {float(hi[c])!r}] of dimension {c}")
    if max_evaluations is not None:
        max_evaluations = _integer("max_evaluations", max_evaluations, swarm_size)
    if stall_iterations is not None:
        stall_iterations = _integer("stall_iterations", stall_iterations, 1)
    return _Options(lower=lo, upper=hi, log=log, swarm_size=swarm_size, iterations=iterations, seed=seed,
                    c1=_real("c1", c1, 0.0), c2=_real("c2", c2, 0.0), inertia=weight, max_velocity=vmax,
                    topology=topology, initial=start, max_evaluations=max_evaluations,
                    stall_iterations=stall_iterations, stall_tolerance=_real("stall_tolerance", stall_tolerance, 0.0),
                    problem=_json_data("problem", problem))


# ----------------------------------------------------------------------------- the swarm


@dataclass
class _Swarm:
    """The whole state of a run after a completed iteration (arrays (N, D) in scaled coordinates)."""

    iteration: int
    nfev: int
    z: np.ndarray
    v: np.ndarray
    best_z: np.ndarray  # personal bests, scaled
    best_x: np.ndarray  # personal bests, natural values exactly as the cost saw them
    best_f: np.ndarray  # (N,) their costs (+inf where never finite)
    history_best: list[float]
    history_mean: list[float]
    history_nfev: list[int]
    rng: np.random.Generator
    seconds: float = 0.0  # wall time of the earlier runs this one resumed, up to their last checkpoint [s]

    def leader(self) -> int:
        """Index of the best personal best (the first one on ties)."""
        return int(np.argmin(self.best_f))


def _evaluate(cost: Cost, x: np.ndarray) -> np.ndarray:
    """Costs (N,) of the points (N, D); non-finite costs become +inf."""
    f = np.asarray(cost(x.copy()), dtype=np.float64)
    if f.shape != (x.shape[0],):
        raise ValueError(f"cost returned shape {f.shape}; expected ({x.shape[0]},): one cost per particle "
                         f"of the ({x.shape[0]}, {x.shape[1]}) swarm it was given")
    return np.where(np.isfinite(f), f, np.inf)


def _finite_mean(f: np.ndarray) -> float:
    finite = f[np.isfinite(f)]
    return float(finite.mean()) if finite.size else math.nan


def _initial_swarm(cost: Cost, opts: _Options) -> _Swarm:
    """Iteration 0: draw and evaluate the initial swarm."""
    rng = np.random.Generator(np.random.PCG64(opts.seed))
    shape = (opts.swarm_size, opts.dim)
    z_lo, z_hi = opts.z_lo, opts.z_hi
    z = z_lo + rng.random(shape) * (z_hi - z_lo)
    other = z_lo + rng.random(shape) * (z_hi - z_lo)
    x = opts.natural(z)
    if opts.initial is not None:
        k = opts.initial.shape[0]
        x[:k] = opts.initial
        z[:k] = np.clip(opts.scaled(opts.initial), z_lo, z_hi)
    v = np.clip((other - z) / 2.0, -opts.vmax, opts.vmax)
    f = _evaluate(cost, x)
    if not np.any(np.isfinite(f)):
        raise ValueError(f"every cost of the initial swarm ({opts.swarm_size} points) is NaN or infinite: "
                         "the cost must be finite somewhere in the bounds")
    return _Swarm(iteration=0, nfev=opts.swarm_size, z=z, v=v, best_z=z.copy(), best_x=x, best_f=f,
                  history_best=[float(f.min())], history_mean=[_finite_mean(f)], history_nfev=[opts.swarm_size],
                  rng=rng)


def _neighbourhood_best(swarm: _Swarm, topology: str) -> np.ndarray:
    """Scaled positions (N, D) each particle is attracted to besides its own best."""
    if topology == "global":
        return np.broadcast_to(swarm.best_z[swarm.leader()], swarm.best_z.shape)
    idx = np.arange(swarm.best_f.size)
    ring = np.stack([np.roll(idx, 1), idx, np.roll(idx, -1)])  # (3, N): left, self, right
    winner = ring[np.argmin(swarm.best_f[ring], axis=0), idx]
    return swarm.best_z[winner]


def _iterate(cost: Cost, swarm: _Swarm, opts: _Options) -> None:
    """One iteration in place: move every particle, evaluate the swarm, update the bests."""
    k = swarm.iteration + 1
    r = swarm.rng.random((2, opts.swarm_size, opts.dim))
    attractor = _neighbourhood_best(swarm, opts.topology)
    v = (opts.weight(k) * swarm.v + opts.c1 * r[0] * (swarm.best_z - swarm.z)
         + opts.c2 * r[1] * (attractor - swarm.z))
    v = np.clip(v, -opts.vmax, opts.vmax)
    z = swarm.z + v
    z_lo, z_hi = opts.z_lo, opts.z_hi
    outside = (z < z_lo) | (z > z_hi)
    swarm.z = np.clip(z, z_lo, z_hi)
    swarm.v = np.where(outside, 0.0, v)
    x = opts.natural(swarm.z)
    f = _evaluate(cost, x)
    better = f < swarm.best_f
    swarm.best_z[better] = swarm.z[better]
    swarm.best_x[better] = x[better]
    swarm.best_f[better] = f[better]
    swarm.iteration = k
    swarm.nfev += opts.swarm_size
    swarm.history_best.append(float(swarm.best_f.min()))
    swarm.history_mean.append(_finite_mean(f))
    swarm.history_nfev.append(swarm.nfev)


def _stop_reason(swarm: _Swarm, opts: _Options) -> str | None:
    """Why the run must stop before its next iteration (None: go on)."""
    if swarm.iteration >= opts.iterations:
        return "iterations"
    if opts.max_evaluations is not None and swarm.nfev + opts.swarm_size > opts.max_evaluations:
        return "max_evaluations"
    s = opts.stall_iterations
    if s is not None and swarm.iteration >= s:
        if swarm.history_best[-1 - s] - swarm.history_best[-1] <= opts.stall_tolerance:
            return "stall"
    return None


def _message(reason: str, opts: _Options) -> str:
    return {
        "iterations": f"reached the iteration budget ({opts.iterations})",
        "max_evaluations": f"the next iteration would exceed the evaluation budget ({opts.max_evaluations})",
        "stall": (f"the best cost improved by no more than {opts.stall_tolerance!r} "
                  f"in {opts.stall_iterations} iterations"),
        "callback": "the callback asked to stop",
    }[reason]


# ----------------------------------------------------------------------------- checkpoints


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed: not valid JSON, corrupt or edited, or written for other options."""


#: The keys a checkpoint must hold (``best`` is there for readers, not read back).
_KEYS = ("options", "problem", "stopping", "iteration", "nfev", "seconds", "positions", "velocities",
         "personal_best_positions", "personal_best_x", "personal_best_costs", "history", "rng")
#: How _encode writes the non-finite floats.
_NON_FINITE = ("inf", "-inf", "nan")
#: Differences listed in a refusal before "and N more".
_SHOWN = 4


def _corrupt(path: Path, detail: str) -> CheckpointError:
    return CheckpointError(f"checkpoint {path} is corrupt or was edited: {detail}; delete it to start afresh")


def _encode(values: np.ndarray) -> list:
    """An array as nested lists of floats (repr round-trips float64 exactly); non-finite as strings."""
    def item(v: float) -> float | str:
        return v if math.isfinite(v) else repr(v)  # 'inf', '-inf', 'nan': strict JSON
    if values.ndim == 1:
        return [item(v) for v in values.tolist()]
    return [_encode(row) for row in values]


def _save(path: Path, swarm: _Swarm, opts: _Options, seconds: float) -> None:
    """Write the state and the wall time so far [s] atomically: a temporary file in the same folder, then os.replace."""
    leader = swarm.leader()
    document = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "options": opts.trajectory(),
        "problem": opts.problem,
        "stopping": opts.stopping(),
        "iteration": swarm.iteration,
        "nfev": swarm.nfev,
        "seconds": seconds,
        "best": {"cost": float(swarm.best_f[leader]), "x": _encode(swarm.best_x[leader])},
        "positions": _encode(swarm.z),
        "velocities": _encode(swarm.v),
        "personal_best_positions": _encode(swarm.best_z),
        "personal_best_x": _encode(swarm.best_x),
        "personal_best_costs": _encode(swarm.best_f),
        "history": {"best": _encode(np.array(swarm.history_best)), "mean": _encode(np.array(swarm.history_mean)),
                    "nfev": swarm.history_nfev},
        "rng": swarm.rng.bit_generator.state,
    }
    text = json.dumps(document, indent=1, allow_nan=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def _require(path: Path, where: str, value: Any, keys: Sequence[str]) -> None:
    """``value`` is a JSON object holding ``keys``."""
    if not isinstance(value, dict):
        raise _corrupt(path, f"{where} is a {type(value).__name__}, not an object")
    missing = [key for key in keys if key not in value]
    if missing:
        raise _corrupt(path, f"{where} lacks the key(s) {', '.join(map(repr, missing))}")


def _read(path: Path) -> dict[str, Any]:
    """The document of a checkpoint file, checked to be a complete checkpoint of this version."""
    try:
        with open(path, encoding="utf-8") as fh:
            document = json.load(fh)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise _corrupt(path, f"it is not valid JSON ({err})") from None
    if not isinstance(document, dict) or document.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a PSO checkpoint (no \"format\": \"{CHECKPOINT_FORMAT}\"): "
                              "name a checkpoint written by a run, or a new file to start afresh")
    if document.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"checkpoint {path} has version {document.get('version')!r}; this version of "
                              f"pam-gym reads version {CHECKPOINT_VERSION} only: delete it to start afresh")
    _require(path, "the checkpoint", document, _KEYS)
    _require(path, "options", document["options"], ("seed",))
    _require(path, "stopping", document["stopping"], ("iterations",))
    _require(path, "history", document["history"], ("best", "mean", "nfev"))
    return document


def _stored_integer(path: Path, name: str, value: Any, minimum: int) -> int:
    """An integer >= minimum stored under ``name`` (bools refused)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise _corrupt(path, f"{name} = {value!r} is not an integer in the allowed range [{minimum}, inf)")
    return value


def _is_number(value: Any) -> bool:
    """A JSON number (not a bool), or one of the strings _encode writes for non-finite floats."""
    return (isinstance(value, (int, float)) and not isinstance(value, bool)) or value in _NON_FINITE


def _stored_array(path: Path, name: str, value: Any, shape: tuple[int, ...], meaning: str) -> np.ndarray:
    """The float64 array of ``shape`` (``meaning`` says what its axes count) stored as nested lists under ``name``."""
    if not isinstance(value, list):
        raise _corrupt(path, f"{name} is a {type(value).__name__}, not a list of shape {shape} = {meaning}")
    try:
        cells = np.array(value, dtype=object)
    except ValueError:  # nested too irregularly for numpy to hold even as objects
        cells = None
    if cells is None or cells.shape != shape:
        found = "an irregular nesting" if cells is None else f"shape {cells.shape}"
        raise _corrupt(path, f"{name} has {found}; expected shape {shape} = {meaning}")
    for index, cell in np.ndenumerate(cells):
        if not _is_number(cell):
            raise _corrupt(path, f"{name}[{', '.join(map(str, index))}] = {cell!r} is not a number")
    return cells.astype(np.float64)


def _check_inside(path: Path, name: str, values: np.ndarray, lo: np.ndarray, hi: np.ndarray, what: str) -> None:
    """Every entry of ``values`` (N, D) finite and inside ``[lo, hi]`` (D,) of its dimension."""
    outside = ~(np.isfinite(values) & (values >= lo) & (values <= hi))
    if outside.any():
        r, c = (int(i[0]) for i in np.nonzero(outside))
        raise _corrupt(path, f"{name}[{r}, {c}] = {float(values[r, c])!r} is outside the {what} "
                             f"[{float(lo[c])!r}, {float(hi[c])!r}] of dimension {c}")


class _Absent:
    """Stands for a key one side of a comparison lacks."""

    def __repr__(self) -> str:
        return "absent"


def _differences(stored: Any, wanted: Any, where: str) -> list[str]:
    """'where: checkpoint X, this call Y' for each value that differs, inside objects and lists of objects."""
    if isinstance(stored, dict) and isinstance(wanted, dict):
        return [line for key in sorted(set(stored) | set(wanted), key=str)
                for line in _differences(stored.get(key, _Absent()), wanted.get(key, _Absent()),
                                         f"{where}.{key}" if where else str(key))]
    if (isinstance(stored, list) and isinstance(wanted, list) and len(stored) == len(wanted)
            and any(isinstance(item, dict) for item in stored + wanted)):
        return [line for i, (a, b) in enumerate(zip(stored, wanted)) for line in _differences(a, b, f"{where}[{i}]")]
    if isinstance(stored, _Absent) or isinstance(wanted, _Absent) or stored != wanted:
        return [f"{where}: checkpoint {stored!r}, this call {wanted!r}"]
    return []


def _check_same(path: Path, document: dict[str, Any], opts: _Options) -> None:
    """Refuse a checkpoint written under other trajectory options or for another problem."""
    differ = (_differences(document["options"], json.loads(json.dumps(opts.trajectory())), "")
              + _differences(document["problem"], opts.problem, "problem"))
    if differ:
        shown = "; ".join(differ[:_SHOWN]) + (f"; and {len(differ) - _SHOWN} more" if len(differ) > _SHOWN else "")
        raise CheckpointError(f"cannot resume from {path}: it was written with other options ({shown}); delete "
                              "the file to start afresh, or rerun with the options it was written with")


def _restored_iteration(path: Path, document: dict[str, Any], opts: _Options) -> int:
    """The completed iteration stored, within the budget it was written under and this call's."""
    iteration = _stored_integer(path, "iteration", document["iteration"], 0)
    budget = _stored_integer(path, "stopping.iterations", document["stopping"]["iterations"], 1)
    if iteration > budget:
        raise _corrupt(path, f"iteration = {iteration} is beyond the iteration budget it was written under "
                             f"(stopping.iterations = {budget})")
    if iteration > opts.iterations:
        raise CheckpointError(f"cannot resume from {path}: it holds iteration {iteration}, beyond this call's "
                              f"budget iterations = {opts.iterations}; ask for iterations >= {iteration}, or "
                              "delete the file to start afresh")
    return iteration


def _restored_costs(path: Path, value: Any, n: int) -> np.ndarray:
    """The personal best costs (N,): each finite or +inf (never evaluated finite), at least one finite."""
    f = _stored_array(path, "personal_best_costs", value, (n,), f"(swarm_size,) = ({n},)")
    bad = np.isnan(f) | (f == -np.inf)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise _corrupt(path, f"personal_best_costs[{i}] = {float(f[i])!r} is outside the allowed range "
                             "(-inf, inf] (non-finite costs count as 'inf')")
    if not np.isfinite(f).any():
        raise _corrupt(path, "no personal best cost is finite, while the initial swarm always has one")
    return f


def _restored_history(path: Path, history: dict[str, Any], iteration: int, n: int) -> tuple[list, list, list]:
    """(best, mean, nfev) per iteration 0 ... iteration: best finite, mean finite or NaN, nfev n per iteration."""
    k = iteration + 1
    meaning = f"(iteration + 1,) = ({k},)"
    best = _stored_array(path, "history.best", history["best"], (k,), meaning)
    mean = _stored_array(path, "history.mean", history["mean"], (k,), meaning)
    for name, bad in (("history.best", ~np.isfinite(best)), ("history.mean", np.isinf(mean))):
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            value = (best if name == "history.best" else mean)[i]
            raise _corrupt(path, f"{name}[{i}] = {float(value)!r} is not finite")
    nfev = [n * (j + 1) for j in range(k)]
    if history["nfev"] != nfev:
        raise _corrupt(path, f"history.nfev does not count {n} evaluations per iteration over iterations "
                             f"0 ... {iteration}")
    return best.tolist(), mean.tolist(), nfev


def _restored_rng(path: Path, state: Any) -> np.random.Generator:
    """The generator in the state it had at the checkpoint."""
    rng = np.random.Generator(np.random.PCG64())
    try:
        rng.bit_generator.state = state
    except (TypeError, ValueError, KeyError, OverflowError) as err:
        raise _corrupt(path, f"rng is not the state of a PCG64 generator ({type(err).__name__}: {err})") from None
    return rng


def _restore(document: dict[str, Any], opts: _Options, path: Path) -> _Swarm:
    """The state in a checkpoint: refused unless written under the same options and problem, and
    checked to be a state the algorithm can reach."""
    _check_same(path, document, opts)
    iteration = _restored_iteration(path, document, opts)
    n, shape = opts.swarm_size, (opts.swarm_size, opts.dim)
    meaning = f"(swarm_size, dimension) = {shape}"
    nfev = _stored_integer(path, "nfev", document["nfev"], n)
    if nfev != n * (iteration + 1):
        raise _corrupt(path, f"nfev = {nfev} does not match iteration = {iteration}: a swarm of {n} has made "
                             f"{n * (iteration + 1)} evaluations by then")
    z, best_z, best_x, v = (_stored_array(path, key, document[key], shape, meaning) for key in
                            ("positions", "personal_best_positions", "personal_best_x", "velocities"))
    scaled = "scaled bounds (log10 on log-scale dimensions)"
    _check_inside(path, "positions", z, opts.z_lo, opts.z_hi, scaled)
    _check_inside(path, "personal_best_positions", best_z, opts.z_lo, opts.z_hi, scaled)
    _check_inside(path, "personal_best_x", best_x, opts.lower, opts.upper, "bounds")
    _check_inside(path, "velocities", v, -opts.vmax, opts.vmax, "velocity clamp")
    seconds = document["seconds"]
    if not (_is_number(seconds) and not isinstance(seconds, str) and math.isfinite(seconds) and seconds >= 0):
        raise _corrupt(path, f"seconds = {seconds!r} is not a wall time in the allowed range [0, inf) s")
    best, mean, history_nfev = _restored_history(path, document["history"], iteration, n)
    return _Swarm(iteration=iteration, nfev=nfev, z=z, v=v, best_z=best_z, best_x=best_x,
                  best_f=_restored_costs(path, document["personal_best_costs"], n), history_best=best,
                  history_mean=mean, history_nfev=history_nfev, rng=_restored_rng(path, document["rng"]),
                  seconds=float(seconds))


# ----------------------------------------------------------------------------- entry point


def _resume_source(checkpoint: str | os.PathLike | None, resume: bool | str | os.PathLike) -> Path | None:
    """The checkpoint file to continue from, or None to start afresh."""
    if isinstance(resume, bool):
        if not resume:
            return None
        if checkpoint is None:
            raise ValueError("resume=True needs checkpoint=path (or pass the checkpoint file as resume=path)")
        path = Path(checkpoint)
        return path if path.exists() else None
    path = Path(resume)
    if not path.is_file():
        raise FileNotFoundError(f"resume = {str(path)!r}: no such checkpoint file")
    return path


def _after_iteration(swarm: _Swarm, opts: _Options, target: Path | None,
                     callback: Callable[[PSOState], bool | None] | None, started: float, nfev_at_start: int) -> bool:
    """Checkpoint the completed iteration, report it; whether the callback asks to stop."""
    elapsed = time.perf_counter() - started
    if target is not None:
        _save(target, swarm, opts, seconds=swarm.seconds + elapsed)
    if callback is None:
        return False
    done = swarm.nfev - nfev_at_start
    rate = done / elapsed if elapsed > 0 else math.inf
    remaining = opts.iterations - swarm.iteration
    if opts.max_evaluations is not None:
        remaining = min(remaining, (opts.max_evaluations - swarm.nfev) // opts.swarm_size)
    leader = swarm.leader()
    state = PSOState(iteration=swarm.iteration, iterations=opts.iterations, best_cost=float(swarm.best_f[leader]),
                     best_x=swarm.best_x[leader].copy(), mean_cost=swarm.history_mean[-1], nfev=swarm.nfev,
                     max_evaluations=opts.max_evaluations, elapsed=elapsed, evaluations_per_second=rate,
                     time_left=remaining * opts.swarm_size / rate if remaining > 0 else 0.0)
    return bool(callback(state))


def minimize(cost: Cost, lower: Sequence[float] | np.ndarray, upper: Sequence[float] | np.ndarray, *,
             swarm_size: int = 30, iterations: int = 100, seed: int | None = None,
             scale: str | Sequence[str] = "linear", inertia: float | tuple[float, float] = W_CONSTRICTION,
             c1: float = C_CONSTRICTION, c2: float = C_CONSTRICTION, max_velocity: float | np.ndarray = 0.5,
             topology: str = "global", initial: np.ndarray | None = None, max_evaluations: int | None = None,
             stall_iterations: int | None = None, stall_tolerance: float = 0.0,
             callback: Callable[[PSOState], bool | None] | None = None,
             checkpoint: str | os.PathLike | None = None, resume: bool | str | os.PathLike = False,
             problem: Any = None) -> PSOResult:
    """Minimise ``cost`` over the box ``[lower, upper]`` with a particle swarm (see the module docstring).

    Args:
        cost: maps a swarm (N, D) of natural values to costs (N,); called once
            for the initial swarm and once per iteration. NaN/inf count as +inf.
        lower, upper: (D,) bounds, ``lower < upper`` in every dimension.
        swarm_size: N >= 2 (>= 3 for ``topology="ring"``).
        iterations: iteration budget >= 1 (the initial swarm not counted).
        seed: integer >= 0 seeding ``Generator(PCG64(seed))``; None draws one
            (``PSOResult.seed``). On resume, None takes the checkpoint's.
        scale: ``"linear"`` or ``"log"``, or one per dimension.
        inertia: w, or ``(w_start, w_end)`` for a linear decrease over ``iterations``.
        c1, c2: cognitive and social weights >= 0.
        max_velocity: velocity clamp as a fraction of the scaled range, a number
            or (D,), in (0, inf].
        topology: ``"global"`` (gbest) or ``"ring"`` (lbest, two neighbours).
        initial: (D,) or (k, D) points, inside the bounds, for the first k particles.
        max_evaluations: evaluation budget >= N (stops before an iteration that would exceed it).
        stall_iterations, stall_tolerance: stop when the best cost improved by
            no more than ``stall_tolerance`` (absolute, >= 0) over that many iterations.
        callback: called with a :class:`PSOState` after iteration 0 and every
            iteration; returning True stops the run.
        checkpoint: JSON file rewritten atomically after every completed iteration
            (an existing file is overwritten unless resuming).
        resume: True: continue from ``checkpoint`` if that file exists (else
            start afresh); a path: continue from that file (and keep
            checkpointing to it unless ``checkpoint`` names another).
            Refused if the checkpoint was written with other trajectory options
            (bounds, scale, swarm size, seed, weights, velocity clamp, topology,
            initial points; with an inertia schedule, iterations too) or another
            ``problem``, or holds an iteration beyond ``iterations``; the
            stopping options may change (e.g. more iterations extend a finished run).
        problem: JSON data describing what defines the cost (for a simulation:
            its scenarios, objective, penalty weights ...), stored in the
            checkpoint: a resume under another description is refused, so that a
            run never mixes costs of two problems. The cost itself is opaque to
            the optimiser; this is the caller's word for it.

    Returns:
        :class:`PSOResult`.

    Raises:
        CheckpointError: (a ValueError) a checkpoint that is not valid JSON, corrupt
            or edited, or written with other options or another problem.
        ValueError: on invalid arguments, a cost of the wrong shape, or an initial
            swarm without a finite cost.
    """
    source = _resume_source(checkpoint, resume)
    document = _read(source) if source is not None else None
    if document is not None and seed is None:
        seed = _stored_integer(source, "options.seed", document["options"]["seed"], 0)
    opts = _options(lower, upper, swarm_size=swarm_size, iterations=iterations, seed=seed, scale=scale,
                    inertia=inertia, c1=c1, c2=c2, max_velocity=max_velocity, topology=topology, initial=initial,
                    max_evaluations=max_evaluations, stall_iterations=stall_iterations,
                    stall_tolerance=stall_tolerance, problem=problem)
    target = Path(checkpoint) if checkpoint is not None else source
    started = time.perf_counter()
    if document is not None:
        swarm = _restore(document, opts, source)
        nfev_at_start, asked = swarm.nfev, False
    else:
        swarm = _initial_swarm(cost, opts)
        nfev_at_start = 0
        asked = _after_iteration(swarm, opts, target, callback, started, nfev_at_start)
    while True:
        reason = _stop_reason(swarm, opts) or ("callback" if asked else None)
        if reason is not None:
            break
        _iterate(cost, swarm, opts)
        asked = _after_iteration(swarm, opts, target, callback, started, nfev_at_start)
    leader = swarm.leader()
    history = PSOHistory(iteration=np.arange(swarm.iteration + 1), best=np.array(swarm.history_best),
                         mean=np.array(swarm.history_mean), nfev=np.array(swarm.history_nfev))
    elapsed = time.perf_counter() - started
    return PSOResult(x=swarm.best_x[leader].copy(), cost=float(swarm.best_f[leader]), history=history,
                     nfev=swarm.nfev, nit=swarm.iteration, reason=reason, message=_message(reason, opts),
                     seed=opts.seed, elapsed=elapsed, total_elapsed=swarm.seconds + elapsed)


# ----------------------------------------------------------------------------- plotting


def plot_convergence(history: PSOHistory | PSOResult, path: str | os.PathLike | None = None, ax: Any = None) -> Any:
    """Best and swarm-mean cost against iteration (as the paper's Fig. 6); log y when all are positive.

    Args:
        history: a :class:`PSOHistory` (or a :class:`PSOResult`, whose history is used).
        path: image file to write (format from the suffix, e.g. ``.png``); drawn
            with the Agg backend, without pyplot, when no ``ax`` is given.
        ax: matplotlib Axes to draw on (default: a new figure).

    Returns:
        The matplotlib Figure.
    """
    if isinstance(history, PSOResult):
        history = history.history
    if ax is None:
        if path is None:
            import matplotlib.pyplot as plt

            fig, ax = plt.subplots(figsize=(6.4, 4.0))
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            fig = Figure(figsize=(6.4, 4.0))
            FigureCanvasAgg(fig)
            ax = fig.add_subplot()
    else:
        fig = ax.figure
    ax.plot(history.iteration, history.best, label="best cost")
    ax.plot(history.iteration, history.mean, label="swarm mean cost", alpha=0.7)
    shown = np.concatenate([history.best, history.mean])
    shown = shown[np.isfinite(shown)]
    if shown.size and np.all(shown > 0):
        ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("cost")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    if path is not None:
        fig.savefig(path, dpi=150, bbox_inches="tight")
    return fig
