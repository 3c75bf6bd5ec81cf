"""PSO checkpoints: the JSON file that lets a run stop and resume bit for bit.

:func:`~controllers.tuning.pso.minimize` with ``checkpoint=path`` writes the whole
state (swarm, bests, history, iteration, the generator's state, the options, the
caller's ``problem`` description and the wall time spent so far) after every
completed iteration, atomically; a run resumed from it ends with the same result,
bit for bit, as the run that was never interrupted. Floats are written by ``repr``
(exact for float64), non-finite ones as the strings ``"inf"``, ``"-inf"``, ``"nan"``
(strict JSON).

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
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from controllers.tuning.swarm import Options, Swarm
from pam_gym.atomic import write_atomic
from pam_gym.jsonfile import check_header, read_json

__all__ = ["CheckpointError", "FORMAT", "VERSION", "save_checkpoint", "read_checkpoint", "restore_swarm", "stored_seed"]

FORMAT = "pam-gym-pso-checkpoint"
VERSION = 2  # 2: the problem description and the accumulated wall time


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed: not valid JSON, corrupt or edited, or written for other options."""


#: The keys a checkpoint must hold (``best`` is there for readers, not read back).
_KEYS = ("options", "problem", "stopping", "iteration", "nfev", "seconds", "positions", "velocities",
         "personal_best_positions", "personal_best_x", "personal_best_costs", "history", "rng")
#: How _encode writes the non-finite floats.
_NON_FINITE = ("inf", "-inf", "nan")
#: Differences listed in a refusal before "and N more".
_SHOWN = 4
_START_AFRESH = "delete it to start afresh"


def _corrupt(path: Path, detail: str) -> CheckpointError:
    return CheckpointError(f"checkpoint {path} is corrupt or was edited: {detail}; {_START_AFRESH}")


def _encode(values: np.ndarray) -> list:
    """An array as nested lists of floats (repr round-trips float64 exactly); non-finite as strings."""
    def item(v: float) -> float | str:
        return v if math.isfinite(v) else repr(v)  # 'inf', '-inf', 'nan': strict JSON
    if values.ndim == 1:
        return [item(v) for v in values.tolist()]
    return [_encode(row) for row in values]


def _trajectory(opts: Options) -> dict[str, Any]:
    """The options that fix the trajectory, as JSON values: a checkpoint resumes only under these."""
    out: dict[str, Any] = {
        "dimension": opts.dim,
        "lower": opts.lower.tolist(),
        "upper": opts.upper.tolist(),
        "scale": ["log" if s else "linear" for s in opts.log],
        "swarm_size": opts.swarm_size,
        "seed": opts.seed,
        "c1": opts.c1,
        "c2": opts.c2,
        "inertia": opts.inertia if isinstance(opts.inertia, float) else list(opts.inertia),
        "max_velocity": _encode(opts.max_velocity),  # inf (no clamp) as the string 'inf': strict JSON
        "topology": opts.topology,
        "initial": None if opts.initial is None else opts.initial.tolist(),
    }
    if not isinstance(opts.inertia, float):
        out["iterations"] = opts.iterations  # the inertia schedule spans them
    return out


def _stopping(opts: Options) -> dict[str, Any]:
    """The stopping options (free to change on resume), as JSON values."""
    return {"iterations": opts.iterations, "max_evaluations": opts.max_evaluations,
            "stall_iterations": opts.stall_iterations, "stall_tolerance": opts.stall_tolerance}


def save_checkpoint(path: Path, swarm: Swarm, opts: Options, seconds: float) -> None:
    """Write the state and the wall time so far [s] atomically (:func:`pam_gym.atomic.write_atomic`)."""
    leader = swarm.leader()
    document = {
        "format": FORMAT,
        "version": VERSION,
        "options": _trajectory(opts),
        "problem": opts.problem,
        "stopping": _stopping(opts),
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
    write_atomic(path, json.dumps(document, indent=1, allow_nan=False))


def _require(path: Path, where: str, value: Any, keys: Sequence[str]) -> None:
    """``value`` is a JSON object holding ``keys``."""
    if not isinstance(value, dict):
        raise _corrupt(path, f"{where} is a {type(value).__name__}, not an object")
    missing = [key for key in keys if key not in value]
    if missing:
        raise _corrupt(path, f"{where} lacks the key(s) {', '.join(map(repr, missing))}")


def read_checkpoint(path: Path) -> dict[str, Any]:
    """The document of a checkpoint file, checked to be a complete checkpoint of this version."""
    document = read_json(path, "PSO checkpoint", error=CheckpointError, advice=_START_AFRESH)
    check_header(document, str(path), "PSO checkpoint", FORMAT, VERSION, "checkpoint", error=CheckpointError,
                 advice="name a checkpoint this pam-gym wrote, or a new file to start afresh")
    _require(path, "the checkpoint", document, _KEYS)
    _require(path, "options", document["options"], ("seed",))
    _require(path, "stopping", document["stopping"], ("iterations",))
    _require(path, "history", document["history"], ("best", "mean", "nfev"))
    return document


def stored_seed(path: Path, document: dict[str, Any]) -> int:
    """The seed the checkpoint's run was started with."""
    return _stored_integer(path, "options.seed", document["options"]["seed"], 0)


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


def _check_same(path: Path, document: dict[str, Any], opts: Options) -> None:
    """Refuse a checkpoint written under other trajectory options or for another problem."""
    differ = (_differences(document["options"], json.loads(json.dumps(_trajectory(opts))), "")
              + _differences(document["problem"], opts.problem, "problem"))
    if differ:
        shown = "; ".join(differ[:_SHOWN]) + (f"; and {len(differ) - _SHOWN} more" if len(differ) > _SHOWN else "")
        raise CheckpointError(f"cannot resume from {path}: it was written with other options ({shown}); delete "
                              "the file to start afresh, or rerun with the options it was written with")


def _restored_iteration(path: Path, document: dict[str, Any], opts: Options) -> int:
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


def restore_swarm(document: dict[str, Any], opts: Options, path: Path) -> Swarm:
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
    return Swarm(iteration=iteration, nfev=nfev, z=z, v=v, best_z=best_z, best_x=best_x,
                  best_f=_restored_costs(path, document["personal_best_costs"], n), history_best=best,
                  history_mean=mean, history_nfev=history_nfev, rng=_restored_rng(path, document["rng"]),
                  seconds=float(seconds))
