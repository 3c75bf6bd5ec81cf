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
``inertia=(w_start, w_end)`` decreases w linearly from ``w_start`` at iteration 1
to ``w_end`` at iteration ``iterations``. Defaults: w from 0.7298 to 0.4,
``c1 = c2 = 1.49618``, ``max_velocity = 0.1``, global best: of a grid of settings
the best by mean rank over nine standard functions at 10 and 30 dimensions
(``benchmarks/pso_vs_libraries.py``, docs/tuning.md). :data:`CONSTRICTION` is the
constant-weight form (Clerc & Kennedy's chi = 0.7298 for phi = 4.1 folded into the
weights, ``max_velocity = 0.5``): the setting the tuning problems run, which every
shipped tuned file was made with.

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
``checkpoint=path`` writes the whole state after every completed iteration; a
run resumed from it (``resume=True``) ends with the same result, bit for bit, as
the run that was never interrupted (:mod:`~controllers.tuning.checkpoint`).
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping, Sequence, TextIO

import numpy as np

from controllers.tuning.checkpoint import read_checkpoint, restore_swarm, save_checkpoint, stored_seed
from controllers.tuning.swarm import Options, Swarm
from pam_gym.progress import ProgressBar

__all__ = ["minimize", "PSOResult", "PSOHistory", "PSOState", "SwarmProgress", "W_CONSTRICTION", "C_CONSTRICTION",
           "CONSTRICTION"]

#: Clerc & Kennedy's constriction coefficient chi for phi = c1 + c2 = 4.1.
W_CONSTRICTION = 0.7298
#: chi * 2.05: the cognitive and social weights of the constriction form.
C_CONSTRICTION = 1.49618
#: The constriction form's options of :func:`minimize` (global best, velocity clamp 0.5 of the range): what the
#: tuning problems run (:func:`~controllers.tuning.problem.tune`), the setting of every shipped tuned file.
CONSTRICTION: Mapping[str, Any] = MappingProxyType({"inertia": W_CONSTRICTION, "c1": C_CONSTRICTION,
                                                   "c2": C_CONSTRICTION, "max_velocity": 0.5, "topology": "global"})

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


class SwarmProgress:
    """Callback that draws the run as a progress bar (:class:`pam_gym.progress.ProgressBar`, on a
    terminal only): iterations done of the budget, the best cost, evaluations per second, time left.

    Args:
        stream: where to draw (default: ``sys.stderr``).
    """

    def __init__(self, stream: TextIO | None = None) -> None:
        self.bar = ProgressBar("PSO", unit="iteration", stream=stream)

    def __call__(self, state: PSOState) -> bool:
        self.bar(state.iteration, state.iterations,
                 f"best {state.best_cost:.4e}, {state.evaluations_per_second:.0f} evals/s")
        return False


# ----------------------------------------------------------------------------- validated options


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
             stall_iterations: Any, stall_tolerance: Any, problem: Any) -> Options:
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
    return Options(lower=lo, upper=hi, log=log, swarm_size=swarm_size, iterations=iterations, seed=seed,
                    c1=_real("c1", c1, 0.0), c2=_real("c2", c2, 0.0), inertia=weight, max_velocity=vmax,
                    topology=topology, initial=start, max_evaluations=max_evaluations,
                    stall_iterations=stall_iterations, stall_tolerance=_real("stall_tolerance", stall_tolerance, 0.0),
                    problem=_json_data("problem", problem))


# ----------------------------------------------------------------------------- the swarm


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


def _initial_swarm(cost: Cost, opts: Options) -> Swarm:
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
    return Swarm(iteration=0, nfev=opts.swarm_size, z=z, v=v, best_z=z.copy(), best_x=x, best_f=f,
                  history_best=[float(f.min())], history_mean=[_finite_mean(f)], history_nfev=[opts.swarm_size],
                  rng=rng)


def _neighbourhood_best(swarm: Swarm, topology: str) -> np.ndarray:
    """Scaled positions (N, D) each particle is attracted to besides its own best."""
    if topology == "global":
        return np.broadcast_to(swarm.best_z[swarm.leader()], swarm.best_z.shape)
    idx = np.arange(swarm.best_f.size)
    ring = np.stack([np.roll(idx, 1), idx, np.roll(idx, -1)])  # (3, N): left, self, right
    winner = ring[np.argmin(swarm.best_f[ring], axis=0), idx]
    return swarm.best_z[winner]


def _iterate(cost: Cost, swarm: Swarm, opts: Options) -> None:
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


def _stop_reason(swarm: Swarm, opts: Options) -> str | None:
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


def _message(reason: str, opts: Options) -> str:
    return {
        "iterations": f"reached the iteration budget ({opts.iterations})",
        "max_evaluations": f"the next iteration would exceed the evaluation budget ({opts.max_evaluations})",
        "stall": (f"the best cost improved by no more than {opts.stall_tolerance!r} "
                  f"in {opts.stall_iterations} iterations"),
        "callback": "the callback asked to stop",
    }[reason]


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


def _after_iteration(swarm: Swarm, opts: Options, target: Path | None,
                     callback: Callable[[PSOState], bool | None] | None, started: float, nfev_at_start: int) -> bool:
    """Checkpoint the completed iteration, report it; whether the callback asks to stop."""
    elapsed = time.perf_counter() - started
    if target is not None:
        save_checkpoint(target, swarm, opts, seconds=swarm.seconds + elapsed)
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
             scale: str | Sequence[str] = "linear", inertia: float | tuple[float, float] = (W_CONSTRICTION, 0.4),
             c1: float = C_CONSTRICTION, c2: float = C_CONSTRICTION, max_velocity: float | np.ndarray = 0.1,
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
        checkpoint.CheckpointError: (a ValueError) a checkpoint that is not valid JSON, corrupt
            or edited, or written with other options or another problem.
        ValueError: on invalid arguments, a cost of the wrong shape, or an initial
            swarm without a finite cost.
    """
    source = _resume_source(checkpoint, resume)
    document = read_checkpoint(source) if source is not None else None
    if document is not None and seed is None:
        seed = stored_seed(source, document)
    opts = _options(lower, upper, swarm_size=swarm_size, iterations=iterations, seed=seed, scale=scale,
                    inertia=inertia, c1=c1, c2=c2, max_velocity=max_velocity, topology=topology, initial=initial,
                    max_evaluations=max_evaluations, stall_iterations=stall_iterations,
                    stall_tolerance=stall_tolerance, problem=problem)
    target = Path(checkpoint) if checkpoint is not None else source
    started = time.perf_counter()
    if document is not None:
        swarm = restore_swarm(document, opts, source)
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
