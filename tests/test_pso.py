"""The particle swarm optimiser (controllers.tuning.pso): convergence, reproducibility, resume, bounds, stopping."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.tuning import (CONSTRICTION, W_CONSTRICTION, CheckpointError, PSOHistory, PSOState,
                                minimize, plot_convergence)


def sphere(x: np.ndarray) -> np.ndarray:
    return np.sum(x * x, axis=1)


class Recorder:
    """A cost that keeps every swarm it was given."""

    def __init__(self, function=sphere):
        self.function = function
        self.swarms: list[np.ndarray] = []

    def __call__(self, x: np.ndarray) -> np.ndarray:
        self.swarms.append(x.copy())
        return self.function(x)


class Interrupt:
    """A cost that raises KeyboardInterrupt at the given call (1 = the initial swarm)."""

    def __init__(self, function, at_call: int):
        self.function, self.at_call, self.calls = function, at_call, 0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        self.calls += 1
        if self.calls == self.at_call:
            raise KeyboardInterrupt
        return self.function(x)


def assert_same(a, b) -> None:
    """Bit-for-bit equal results."""
    assert np.array_equal(a.x, b.x)
    assert a.cost == b.cost
    for field in ("iteration", "best", "mean", "nfev"):
        assert np.array_equal(getattr(a.history, field), getattr(b.history, field), equal_nan=True), field
    assert (a.nfev, a.nit, a.reason, a.message, a.seed) == (b.nfev, b.nit, b.reason, b.message, b.seed)


# --------------------------------------------------------------------------- convergence


def test_convex_quadratic_minimiser_to_1e_6():
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(5, 5)))
    a = q @ np.diag(np.linspace(1.0, 10.0, 5)) @ q.T  # SPD, condition number 10
    x_star = rng.uniform(-2.0, 2.0, 5)

    def quadratic(x):
        d = x - x_star
        return 0.5 * np.einsum("ni,ij,nj->n", d, a, d)

    res = minimize(quadratic, np.full(5, -5.0), np.full(5, 5.0), iterations=400, seed=0)
    assert np.max(np.abs(res.x - x_star)) < 1e-6
    assert res.cost < 1e-11
    assert res.cost == res.history.best[-1] == quadratic(res.x[None])[0]


def test_shifted_sphere_10d():
    shift = np.linspace(-3.0, 4.0, 10)
    res = minimize(lambda x: sphere(x - shift), np.full(10, -5.0), np.full(10, 5.0), iterations=500, seed=1)
    assert np.max(np.abs(res.x - shift)) < 1e-6
    assert np.all(np.diff(res.history.best) <= 0)


def test_log_scale_finds_minimum_spanning_decades():
    target = np.array([3e-3, 40.0])
    res = minimize(lambda x: np.sum(np.log10(x / target) ** 2, axis=1), [1e-5, 1e-2], [1.0, 1e3],
                   scale="log", iterations=200, seed=2)
    assert np.allclose(res.x, target, rtol=1e-6)


def test_ring_topology_converges():
    res = minimize(sphere, np.full(4, -5.0), np.full(4, 5.0), topology="ring", iterations=300, seed=4)
    assert res.cost < 1e-10


# --------------------------------------------------------------------------- reproducibility


def test_same_seed_same_run_different_seed_different_run():
    lo, hi = np.full(6, -5.0), np.full(6, 5.0)
    a = minimize(sphere, lo, hi, iterations=30, seed=11)
    b = minimize(sphere, lo, hi, iterations=30, seed=11)
    c = minimize(sphere, lo, hi, iterations=30, seed=12)
    assert_same(a, b)
    assert not np.array_equal(a.x, c.x)
    assert not np.array_equal(a.history.mean, c.history.mean)


def test_no_seed_draws_one_that_repeats_the_run():
    a = minimize(sphere, [-1.0, -1.0], [1.0, 1.0], iterations=5)
    b = minimize(sphere, [-1.0, -1.0], [1.0, 1.0], iterations=5, seed=a.seed)
    assert_same(a, b)


# --------------------------------------------------------------------------- checkpoint and resume


def nan_corner(x: np.ndarray) -> np.ndarray:
    """Sphere around 2, NaN where x[:, 1] > 5 (so checkpoints hold infinite personal bests)."""
    f = np.sum((x - 2.0) ** 2, axis=1)
    return np.where(x[:, 1] > 5.0, np.nan, f)


def nan_first(x: np.ndarray) -> np.ndarray:
    """nan_corner, and NaN always for particle 0 (its personal best stays infinite)."""
    return np.where(np.arange(len(x)) == 0, np.nan, nan_corner(x))


CONFIGS = {
    "defaults": dict(lower=np.full(3, -5.0), upper=np.full(3, 5.0), function=sphere, options={}),
    "everything": dict(lower=np.array([1e-3, -10.0, 0.5]), upper=np.array([10.0, 10.0, 50.0]), function=nan_first,
                       options=dict(scale=["log", "linear", "log"], inertia=(0.9, 0.4), topology="ring",
                                    max_velocity=[0.3, 0.5, 0.2], initial=[[1.0, 9.0, 2.0]], swarm_size=12)),
}


@pytest.mark.parametrize("config", CONFIGS.values(), ids=CONFIGS.keys())
@pytest.mark.parametrize("how", ["resume=True", "resume=path"])
def test_interrupted_run_resumed_equals_uninterrupted(tmp_path, config, how):
    lo, hi, f, options = config["lower"], config["upper"], config["function"], config["options"]
    reference = minimize(f, lo, hi, iterations=15, seed=5, **options)
    path = tmp_path / "pso.json"
    cost = Interrupt(f, at_call=8)  # call 8 evaluates iteration 7
    with pytest.raises(KeyboardInterrupt):
        minimize(cost, lo, hi, iterations=15, seed=5, checkpoint=path, **options)
    stored = json.loads(path.read_text())
    assert stored["iteration"] == 6
    assert (stored["personal_best_costs"][0] == "inf") == (f is nan_first)
    resume = {"checkpoint": path, "resume": True} if how == "resume=True" else {"resume": path}
    calls = Recorder(f)
    resumed = minimize(calls, lo, hi, iterations=15, seed=5, **resume, **options)
    assert_same(resumed, reference)
    assert len(calls.swarms) == 15 - 6
    assert json.loads(path.read_text())["iteration"] == 15


def test_checkpoint_is_strict_json_holding_the_result(tmp_path):
    calls = []

    def cost(x):  # particle 0 never finite; the whole swarm non-finite at iteration 3
        calls.append(None)
        f = np.where(np.arange(len(x)) == 0, np.nan, sphere(x))
        return np.full(len(x), np.inf) if len(calls) == 4 else f

    path = tmp_path / "pso.json"
    res = minimize(cost, np.full(2, -10.0), np.full(2, 10.0), iterations=8, seed=0, checkpoint=path)
    assert np.isnan(res.history.mean[3])

    def refuse(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    doc = json.loads(path.read_text(), parse_constant=refuse)
    assert doc["iteration"] == res.nit and doc["nfev"] == res.nfev
    assert np.array_equal(np.array(doc["best"]["x"]), res.x) and doc["best"]["cost"] == res.cost
    assert np.array_equal(np.array(doc["history"]["best"], dtype=float), res.history.best)
    assert np.array_equal(np.array(doc["history"]["mean"], dtype=float), res.history.mean, equal_nan=True)
    assert doc["personal_best_costs"][0] == "inf"
    assert set(doc["rng"]) >= {"bit_generator", "state"}
    assert not list(tmp_path.glob("*.tmp"))  # the temporary file was renamed over the checkpoint


KILLED_RUN = """
import os, signal, sys
import numpy as np
from controllers.tuning import minimize
calls = 0
def cost(x):
    global calls
    calls += 1
    if calls == 8:  # iteration 7
        os.kill(os.getpid(), signal.SIGKILL)
    return np.sum(x * x, axis=1)
minimize(cost, np.full(3, -5.0), np.full(3, 5.0), iterations=15, seed=5, checkpoint=sys.argv[1])
"""


def test_killed_run_resumed_equals_uninterrupted(tmp_path):
    path = tmp_path / "pso.json"
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, "-c", KILLED_RUN, str(path)], cwd=root, capture_output=True)
    assert done.returncode == -signal.SIGKILL, done.stderr.decode()
    assert json.loads(path.read_text())["iteration"] == 6
    lo, hi = np.full(3, -5.0), np.full(3, 5.0)
    resumed = minimize(sphere, lo, hi, iterations=15, seed=5, checkpoint=path, resume=True)
    assert_same(resumed, minimize(sphere, lo, hi, iterations=15, seed=5))


def test_resume_of_a_finished_run_extends_it(tmp_path):
    """With a constant inertia: a schedule spans the iterations, so its runs are not extended (next test)."""
    path = tmp_path / "pso.json"
    lo, hi = np.full(3, -5.0), np.full(3, 5.0)
    minimize(sphere, lo, hi, iterations=10, seed=9, inertia=W_CONSTRICTION, checkpoint=path)
    longer = minimize(sphere, lo, hi, iterations=25, seed=9, inertia=W_CONSTRICTION, checkpoint=path, resume=True)
    assert_same(longer, minimize(sphere, lo, hi, iterations=25, seed=9, inertia=W_CONSTRICTION))
    again = minimize(sphere, lo, hi, iterations=25, inertia=W_CONSTRICTION, checkpoint=path,
                     resume=True)  # seed taken from the file
    assert_same(again, longer)


def test_a_finished_run_of_the_default_inertia_schedule_is_not_extended(tmp_path):
    path = tmp_path / "pso.json"
    lo, hi = np.full(3, -5.0), np.full(3, 5.0)
    minimize(sphere, lo, hi, iterations=10, seed=9, checkpoint=path)
    with pytest.raises(CheckpointError, match="other options.*iterations: checkpoint 10, this call 25"):
        minimize(sphere, lo, hi, iterations=25, seed=9, checkpoint=path, resume=True)


@pytest.mark.parametrize("change, name", [
    (dict(upper=np.full(3, 6.0)), "upper"),
    (dict(lower=np.full(4, -5.0), upper=np.full(4, 5.0)), "dimension"),
    (dict(swarm_size=20), "swarm_size"),
    (dict(seed=8), "seed"),
    (dict(scale="log", lower=np.full(3, 0.1)), "scale"),
    (dict(inertia=0.6), "inertia"),
])
def test_resume_with_other_options_is_refused(tmp_path, change, name):
    path = tmp_path / "pso.json"
    base = dict(lower=np.full(3, -5.0), upper=np.full(3, 5.0), iterations=5, seed=7)
    minimize(sphere, checkpoint=path, **base)
    with pytest.raises(ValueError, match=f"other options.*{name}"):
        minimize(sphere, checkpoint=path, resume=True, **{**base, **change})


def test_resume_for_another_problem_is_refused(tmp_path):
    path = tmp_path / "pso.json"
    base = dict(lower=np.full(2, -5.0), upper=np.full(2, 5.0), iterations=3, seed=7, inertia=W_CONSTRICTION,
                checkpoint=path)
    written = {"scenarios": [{"name": "a", "duration": 0.3}], "objective": "itae"}
    minimize(sphere, **base, problem=written)
    other = {"scenarios": [{"name": "a", "duration": 0.5}], "objective": "itae"}
    with pytest.raises(CheckpointError, match=rf"cannot resume from {path}: .*other options "
                                              r"\(problem\.scenarios\[0\]\.duration: checkpoint 0\.3, this call 0\.5\)"
                                              r".*delete the file"):
        minimize(sphere, **base, resume=True, problem=other)
    with pytest.raises(CheckpointError, match=r"problem: checkpoint \{.*\}, this call None"):
        minimize(sphere, **base, resume=True)
    same = minimize(sphere, **{**base, "iterations": 5}, resume=True, problem=json.loads(json.dumps(written)))
    assert same.nit == 5


def test_problem_must_be_json_data():
    with pytest.raises(ValueError, match=r"problem = .* must be JSON data"):
        minimize(sphere, [0.0], [1.0], iterations=1, problem={"scenario": object()})
    with pytest.raises(ValueError, match=r"problem = .* must be JSON data"):
        minimize(sphere, [0.0], [1.0], iterations=1, problem={"weight": float("nan")})


def test_unclamped_velocity_is_checkpointed_and_resumed(tmp_path):
    path = tmp_path / "pso.json"
    lo, hi = np.full(2, -5.0), np.full(2, 5.0)
    options = dict(seed=1, max_velocity=np.inf, inertia=W_CONSTRICTION)
    minimize(sphere, lo, hi, iterations=3, **options, checkpoint=path)
    assert json.loads(path.read_text())["options"]["max_velocity"] == ["inf", "inf"]
    resumed = minimize(sphere, lo, hi, iterations=6, **options, checkpoint=path, resume=True)
    assert_same(resumed, minimize(sphere, lo, hi, iterations=6, **options))


def test_wall_time_accumulates_over_resumed_runs(tmp_path):
    path = tmp_path / "pso.json"
    lo, hi = np.full(3, -5.0), np.full(3, 5.0)
    first = minimize(sphere, lo, hi, iterations=5, seed=2, inertia=W_CONSTRICTION, checkpoint=path)
    assert first.total_elapsed == first.elapsed > 0
    stored = json.loads(path.read_text())["seconds"]
    assert 0 < stored <= first.elapsed
    second = minimize(sphere, lo, hi, iterations=10, seed=2, inertia=W_CONSTRICTION, checkpoint=path, resume=True)
    assert second.total_elapsed == pytest.approx(stored + second.elapsed, rel=1e-12)
    assert stored < json.loads(path.read_text())["seconds"] <= second.total_elapsed


def test_resume_needs_a_file(tmp_path):
    with pytest.raises(ValueError, match="resume=True needs checkpoint"):
        minimize(sphere, [0.0], [1.0], resume=True)
    with pytest.raises(FileNotFoundError, match="no such checkpoint"):
        minimize(sphere, [0.0], [1.0], resume=tmp_path / "missing.json")
    fresh = minimize(sphere, [0.0], [1.0], iterations=3, seed=0, checkpoint=tmp_path / "new.json", resume=True)
    assert fresh.nit == 3  # no file yet: a fresh start


# --------------------------------------------------------------------------- corrupt checkpoints

#: The run whose checkpoint the corruption tests edit: 3 particles in 2 dimensions (one on a log scale), the
#: constriction setting (a constant inertia, so that a resume may ask for more iterations; velocity clamp 0.5).
CORRUPT_RUN = {**CONSTRICTION, **dict(lower=[1e-2, -5.0], upper=[10.0, 5.0], scale=["log", "linear"], swarm_size=3,
                                      iterations=4, seed=3)}


@pytest.fixture(scope="module")
def written_checkpoint(tmp_path_factory) -> str:
    """The text of the checkpoint of CORRUPT_RUN after its 4 iterations."""
    path = tmp_path_factory.mktemp("checkpoint") / "pso.json"
    minimize(sphere, **CORRUPT_RUN, checkpoint=path)
    return path.read_text()


def edited(document: dict, key: str, value) -> dict:
    """The document with ``key`` ("a.b" reaches inside "a") set to ``value``, or deleted when value is DELETE."""
    *outer, last = key.split(".")
    inner = document
    for name in outer:
        inner = inner[name]
    if value is DELETE:
        del inner[last]
    else:
        inner[last] = value
    return document


DELETE = object()

CORRUPTIONS = {
    "missing positions": ("positions", DELETE, r"the checkpoint lacks the key\(s\) 'positions'"),
    "missing history.best": ("history.best", DELETE, r"history lacks the key\(s\) 'best'"),
    "missing seed": ("options.seed", DELETE, r"options lacks the key\(s\) 'seed'"),
    "history not an object": ("history", [1, 2], r"history is a list, not an object"),
    "iteration a string": ("iteration", "4", r"iteration = '4' is not an integer in the allowed range \[0, inf\)"),
    "iteration not an integer": ("iteration", 2.5, r"iteration = 2.5 is not an integer"),
    "iteration negative": ("iteration", -1, r"iteration = -1 is not an integer in the allowed range \[0, inf\)"),
    "iteration a bool": ("iteration", True, r"iteration = True is not an integer"),
    "iteration beyond its budget": ("iteration", 9, r"iteration = 9 is beyond the iteration budget it was written "
                                                    r"under \(stopping.iterations = 4\)"),
    "nfev off": ("nfev", 14, r"nfev = 14 does not match iteration = 4: a swarm of 3 has made 15 evaluations"),
    "positions a string": ("positions", "abc", r"positions is a str, not a list of shape \(3, 2\)"),
    "positions of another dimension": ("positions", [[0.0, 0.0, 0.0]] * 3,
                                       r"positions has shape \(3, 3\); expected shape \(3, 2\) = "
                                       r"\(swarm_size, dimension\)"),
    "positions of another swarm size": ("positions", [[0.0, 0.0]] * 4, r"positions has shape \(4, 2\); expected"),
    "positions ragged": ("positions", [[0.0, 0.0], [0.0], [0.0, 0.0]], r"positions has shape \(3,\); expected"),
    "position not a number": ("positions", [[0.0, 0.0], [0.0, "x"], [0.0, 0.0]],
                              r"positions\[1, 1\] = 'x' is not a number"),
    "position outside the bounds": ("positions", [[0.0, 0.0], [0.0, 6.0], [0.0, 0.0]],
                                    r"positions\[1, 1\] = 6.0 is outside the scaled bounds .* \[-5.0, 5.0\] "
                                    r"of dimension 1"),
    "log position outside the bounds": ("personal_best_positions", [[0.0, 0.0], [0.0, 0.0], [1.5, 0.0]],
                                        r"personal_best_positions\[2, 0\] = 1.5 is outside the scaled bounds "
                                        r"\(log10 on log-scale dimensions\) \[-2.0, 1.0\]"),
    "personal best outside the bounds": ("personal_best_x", [[1.0, 0.0], [1.0, 0.0], [20.0, 0.0]],
                                         r"personal_best_x\[2, 0\] = 20.0 is outside the bounds \[0.01, 10.0\]"),
    "velocity nan": ("velocities", [[0.0, 0.0], [0.0, "nan"], [0.0, 0.0]],
                     r"velocities\[1, 1\] = nan is outside the velocity clamp \[-5.0, 5.0\]"),
    "velocity inf": ("velocities", [["inf", 0.0], [0.0, 0.0], [0.0, 0.0]],
                     r"velocities\[0, 0\] = inf is outside the velocity clamp \[-1.5, 1.5\]"),
    "velocity beyond the clamp": ("velocities", [[0.0, 0.0], [0.0, 0.0], [0.0, -7.0]],
                                  r"velocities\[2, 1\] = -7.0 is outside the velocity clamp"),
    "cost nan": ("personal_best_costs", [1.0, "nan", 2.0],
                 r"personal_best_costs\[1\] = nan is outside the allowed range \(-inf, inf\]"),
    "no finite cost": ("personal_best_costs", ["inf", "inf", "inf"], r"no personal best cost is finite"),
    "costs of another swarm size": ("personal_best_costs", [1.0, 2.0],
                                    r"personal_best_costs has shape \(2,\); expected shape \(3,\)"),
    "history too short": ("history.best", [1.0, 1.0], r"history.best has shape \(2,\); expected shape \(5,\) = "
                                                      r"\(iteration \+ 1,\)"),
    "history best infinite": ("history.best", [1.0, 1.0, "inf", 1.0, 1.0], r"history.best\[2\] = inf is not finite"),
    "history nfev off": ("history.nfev", [3, 6, 9, 12, 16], r"history.nfev does not count 3 evaluations per "
                                                            r"iteration"),
    "rng garbage": ("rng", {"bit_generator": "PCG64", "state": "x"}, r"rng is not the state of a PCG64 generator"),
    "rng not an object": ("rng", 5, r"rng is not the state of a PCG64 generator"),
    "seconds negative": ("seconds", -1.0, r"seconds = -1.0 is not a wall time in the allowed range \[0, inf\) s"),
    "seconds a string": ("seconds", "inf", r"seconds = 'inf' is not a wall time"),
}


@pytest.mark.parametrize("key, value, match", CORRUPTIONS.values(), ids=CORRUPTIONS.keys())
def test_corrupt_checkpoint_is_named_with_what_is_wrong(tmp_path, written_checkpoint, key, value, match):
    path = tmp_path / "pso.json"
    path.write_text(json.dumps(edited(json.loads(written_checkpoint), key, value)))
    with pytest.raises(CheckpointError, match=rf"checkpoint {path} is corrupt or was edited: {match}.*"
                                              r"delete it to start afresh"):
        minimize(sphere, **{**CORRUPT_RUN, "iterations": 6}, checkpoint=path, resume=True)


@pytest.mark.parametrize("content, match", [
    (lambda good: good[: len(good) // 2].encode(), r" is not a PSO checkpoint: not JSON \(.*line \d+ column.*\); "
                                                   r"delete it to start afresh"),
    (lambda good: b"", r" is not a PSO checkpoint: not JSON"),
    (lambda good: b"\xff\xfe{", r" is not a PSO checkpoint: not JSON \('utf-8' codec can't decode"),
    (lambda good: b"[1, 2]", r" is not a PSO checkpoint: format 'list', expected 'pam-gym-pso-checkpoint'; name a "
                             r"checkpoint this pam-gym wrote, or a new file to start afresh"),
    (lambda good: b'{"format": "something else"}', r" is not a PSO checkpoint: format 'something else'"),
    (lambda good: good.replace('"version": 2', '"version": 1').encode(),
     r" has checkpoint version 1; this pam-gym reads version 2; name a checkpoint this pam-gym wrote"),
], ids=["truncated", "empty", "not utf-8", "not an object", "another format", "another version"])
def test_unreadable_checkpoint_is_named(tmp_path, written_checkpoint, content, match):
    path = tmp_path / "pso.json"
    path.write_bytes(content(written_checkpoint))
    with pytest.raises(CheckpointError, match=rf"{path}.*{match}"):
        minimize(sphere, **CORRUPT_RUN, checkpoint=path, resume=True)


def test_checkpoint_beyond_this_budget_is_refused(tmp_path, written_checkpoint):
    path = tmp_path / "pso.json"
    path.write_text(written_checkpoint)
    with pytest.raises(CheckpointError, match=rf"cannot resume from {path}: it holds iteration 4, beyond this "
                                              r"call's budget iterations = 2; ask for iterations >= 4"):
        minimize(sphere, **{**CORRUPT_RUN, "iterations": 2}, checkpoint=path, resume=True)
    assert path.read_text() == written_checkpoint  # a refused checkpoint is left as it was


def test_the_written_checkpoint_resumes(tmp_path, written_checkpoint):
    """The corruption tests edit a checkpoint that is valid as written."""
    path = tmp_path / "pso.json"
    path.write_text(written_checkpoint)
    resumed = minimize(sphere, **{**CORRUPT_RUN, "iterations": 6}, checkpoint=path, resume=True)
    assert_same(resumed, minimize(sphere, **{**CORRUPT_RUN, "iterations": 6}))



#: A checkpoint written before the optimiser moved into controllers.tuning (format version 2),
#: at iteration 4 of this run (under the constriction defaults of the time):
SHIPPED_RUN = {**CONSTRICTION, **dict(lower=[-1.0, -1.0, 0.01], upper=[1.0, 1.0, 10.0],
                                      scale=["linear", "linear", "log"], swarm_size=6, seed=3, topology="ring",
                                      problem={"cost": "shifted sphere"})}


def shifted_sphere(x: np.ndarray) -> np.ndarray:
    return np.sum((x - 0.3) ** 2, axis=1)


def test_a_checkpoint_of_the_earlier_layout_resumes_bit_for_bit(tmp_path):
    path = tmp_path / "pso.json"
    path.write_bytes((Path(__file__).parent / "data" / "pso_checkpoint_v2.json").read_bytes())
    assert json.loads(path.read_text())["iteration"] == 4
    resumed = minimize(shifted_sphere, **{**SHIPPED_RUN, "iterations": 10}, checkpoint=path, resume=True)
    assert resumed.nit == 10 and len(resumed.history) == 11
    assert_same(resumed, minimize(shifted_sphere, **{**SHIPPED_RUN, "iterations": 10}))


# --------------------------------------------------------------------------- velocity clamp


def test_velocity_never_exceeds_the_clamp(tmp_path):
    """Every velocity component of every particle, at every iteration, within max_velocity x the scaled range."""
    path = tmp_path / "pso.json"
    lower, upper = np.array([1e-3, -10.0, 0.0]), np.array([10.0, 10.0, 1.0])
    max_velocity = np.array([0.05, 0.02, 0.1])
    vmax = max_velocity * np.array([4.0, 20.0, 1.0])  # ranges in the scaled coordinates: log10 for the first
    seen = []

    def observe(state):
        seen.append(np.array(json.loads(path.read_text())["velocities"], dtype=float))  # written before the call

    minimize(lambda x: np.sum((x - [3.0, 7.0, 0.9]) ** 2, axis=1), lower, upper, scale=["log", "linear", "linear"],
             max_velocity=max_velocity, swarm_size=10, iterations=30, seed=0, checkpoint=path, callback=observe)
    v = np.stack(seen)  # (iterations + 1, N, D)
    assert v.shape == (31, 10, 3)
    assert np.all(np.abs(v) <= vmax)
    assert np.all(np.isclose(np.abs(v), vmax, rtol=1e-12).any(axis=(0, 1)))  # the clamp acted in every dimension


# --------------------------------------------------------------------------- bounds


@st.composite
def boxes(draw):
    dim = draw(st.integers(1, 4))
    lower, upper, scale = [], [], []
    for _ in range(dim):
        if draw(st.booleans()):
            lo = draw(st.floats(1e-6, 1e3))
            lower.append(lo)
            upper.append(lo * draw(st.floats(1.0 + 1e-6, 1e6)))
            scale.append("log")
        else:
            lo = draw(st.floats(-1e3, 1e3))
            lower.append(lo)
            upper.append(lo + draw(st.floats(1e-6, 1e3)))
            scale.append("linear")
    return np.array(lower), np.array(upper), scale


@settings(max_examples=150, deadline=None)
@given(box=boxes(), seed=st.integers(0, 2 ** 32), pull=st.integers(0, 2 ** 32),
       max_velocity=st.sampled_from([0.1, 0.5, 2.0, np.inf]), inertia=st.sampled_from([0.7298, (1.2, 0.2)]))
def test_bounds_are_never_violated(box, seed, pull, max_velocity, inertia):
    lower, upper, scale = box
    weights = np.random.default_rng(pull).normal(size=lower.size)  # a linear cost: optima on the bounds
    cost = Recorder(lambda x: x @ weights)
    res = minimize(cost, lower, upper, scale=scale, swarm_size=8, iterations=25, seed=seed,
                   max_velocity=max_velocity, inertia=inertia)
    points = np.concatenate(cost.swarms)
    assert np.all(points >= lower) and np.all(points <= upper)
    assert np.all(res.x >= lower) and np.all(res.x <= upper)
    assert res.nfev == points.shape[0] == 8 * 26


# --------------------------------------------------------------------------- counting and stopping


def test_nfev_and_history_count_particles():
    cost = Recorder()
    res = minimize(cost, np.full(2, -1.0), np.full(2, 1.0), swarm_size=7, iterations=10, seed=0)
    assert len(cost.swarms) == 11 and all(s.shape == (7, 2) for s in cost.swarms)
    assert res.nfev == 77 and res.nit == 10 and res.reason == "iterations"
    assert isinstance(res.history, PSOHistory) and len(res.history) == 11
    assert np.array_equal(res.history.iteration, np.arange(11))
    assert np.array_equal(res.history.nfev, 7 * np.arange(1, 12))
    assert np.allclose(res.history.mean, [sphere(s).mean() for s in cost.swarms], rtol=1e-15)


def test_max_evaluations_stops_before_the_budget_is_exceeded():
    res = minimize(sphere, np.full(2, -1.0), np.full(2, 1.0), swarm_size=10, iterations=100, max_evaluations=55,
                   seed=0)
    assert res.nfev == 50 and res.nit == 4 and res.reason == "max_evaluations"
    assert "55" in res.message


def test_stall_stops_a_flat_cost():
    res = minimize(lambda x: np.ones(len(x)), [0.0], [1.0], iterations=100, stall_iterations=5, seed=0)
    assert res.nit == 5 and res.reason == "stall"


def test_stall_tolerance_is_absolute():
    res = minimize(sphere, np.full(3, -5.0), np.full(3, 5.0), iterations=1000, stall_iterations=10,
                   stall_tolerance=1e-6, seed=0)
    best = res.history.best
    assert res.reason == "stall" and res.nit < 1000
    assert best[-11] - best[-1] <= 1e-6
    assert all(best[k - 10] - best[k] > 1e-6 for k in range(10, res.nit))


def test_non_finite_costs_are_never_best():
    def cost(x):
        f = sphere(x - 0.5)
        f[x[:, 0] < 0.2] = np.nan
        f[x[:, 1] < 0.2] = np.inf
        return f

    res = minimize(cost, np.full(2, -1.0), np.full(2, 1.0), iterations=100, seed=0)
    assert np.isfinite(res.cost) and np.all(np.isfinite(res.history.best))
    assert np.allclose(res.x, 0.5, atol=1e-6)


def test_all_non_finite_initial_costs_raise():
    with pytest.raises(ValueError, match="every cost of the initial swarm"):
        minimize(lambda x: np.full(len(x), np.nan), [0.0], [1.0], seed=0)


def test_initial_points_are_evaluated_as_given():
    cost = Recorder()
    start = np.array([[0.123456789, 2.5e-3], [0.5, 1.0]])
    minimize(cost, [0.0, 1e-4], [1.0, 10.0], scale=["linear", "log"], initial=start, iterations=2, seed=0)
    assert np.array_equal(cost.swarms[0][:2], start)


# --------------------------------------------------------------------------- options


def test_inertia_schedule_changes_the_trajectory():
    lo, hi = np.full(4, -5.0), np.full(4, 5.0)
    constant = minimize(sphere, lo, hi, iterations=20, seed=3, inertia=0.9)
    flat = minimize(sphere, lo, hi, iterations=20, seed=3, inertia=(0.9, 0.9))
    falling = minimize(sphere, lo, hi, iterations=20, seed=3, inertia=(0.9, 0.4))
    assert_same(constant, flat)
    assert np.array_equal(constant.history.best[:2], falling.history.best[:2])  # w_1 = w_start
    assert not np.array_equal(constant.history.mean, falling.history.mean)


def test_callback_sees_progress_and_can_stop():
    seen: list[PSOState] = []

    def callback(state):
        seen.append(state)
        return state.iteration == 5

    res = minimize(sphere, np.full(2, -1.0), np.full(2, 1.0), swarm_size=4, iterations=50, seed=0, callback=callback)
    assert res.nit == 5 and res.reason == "callback"
    assert [s.iteration for s in seen] == list(range(6))
    assert [s.nfev for s in seen] == [4 * (k + 1) for k in range(6)]
    assert [s.best_cost for s in seen] == list(res.history.best)
    assert all(s.elapsed >= 0 and s.evaluations_per_second > 0 and s.time_left >= 0 for s in seen)


def test_plot_convergence_writes_png(tmp_path):
    pytest.importorskip("matplotlib")
    res = minimize(sphere, np.full(3, -5.0), np.full(3, 5.0), iterations=20, seed=0)
    path = tmp_path / "convergence.png"
    fig = plot_convergence(res.history, path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert fig.axes[0].get_yscale() == "log"


# --------------------------------------------------------------------------- validation


LO, HI = np.zeros(2), np.ones(2)


@pytest.mark.parametrize("kwargs, match", [
    (dict(lower=[1.0, 0.0], upper=[1.0, 1.0]), r"lower\[0\] = 1.0 >= upper\[0\] = 1.0"),
    (dict(lower=[[0.0, 0.0]], upper=[[1.0, 1.0]]), r"lower has shape \(1, 2\)"),
    (dict(upper=[1.0, 1.0, 1.0]), r"upper has shape \(3,\); expected \(2,\)"),
    (dict(upper=[1.0, np.inf]), r"upper\[1\] = inf must be finite"),
    (dict(swarm_size=1), r"swarm_size = 1 is outside the allowed range \[2, inf\)"),
    (dict(swarm_size=2.5), r"swarm_size = 2.5 must be an integer"),
    (dict(iterations=0), r"iterations = 0 is outside the allowed range \[1, inf\)"),
    (dict(scale="log"), r"lower\[0\] = 0.0 with scale 'log'.*lower > 0"),
    (dict(scale="logarithmic"), r"scale\[0\] = 'logarithmic'; allowed: 'linear', 'log'"),
    (dict(scale=["linear"]), r"scale has 1 entries; expected 1 or D = 2"),
    (dict(seed=-1), r"seed = -1 is outside the allowed range \[0, inf\)"),
    (dict(max_velocity=0.0), r"max_velocity\[0\] = 0.0 is outside the allowed range \(0, inf\]"),
    (dict(max_velocity=[0.5, 0.5, 0.5]), r"max_velocity has shape \(3,\)"),
    (dict(inertia=(0.9, 0.5, 0.4)), r"inertia = \(0.9, 0.5, 0.4\); expected a number or \(w_start, w_end\)"),
    (dict(c1=-1.0), r"c1 = -1.0 is outside the allowed range \[0.0, inf\)"),
    (dict(topology="star"), r"topology = 'star'; allowed: 'global', 'ring'"),
    (dict(topology="ring", swarm_size=2), r"a ring needs swarm_size >= 3"),
    (dict(initial=[[0.5, 1.5]]), r"initial\[0, 1\] = 1.5 is outside the bounds \[0.0, 1.0\]"),
    (dict(initial=np.zeros((31, 2))), r"initial has shape \(31, 2\)"),
    (dict(max_evaluations=10), r"max_evaluations = 10 is outside the allowed range \[30, inf\)"),
    (dict(stall_iterations=0), r"stall_iterations = 0 is outside the allowed range \[1, inf\)"),
    (dict(stall_tolerance=-1.0), r"stall_tolerance = -1.0 is outside the allowed range \[0.0, inf\)"),
])
def test_bad_inputs_raise_naming_the_value(kwargs, match):
    args = {"lower": LO, "upper": HI, **kwargs}
    with pytest.raises(ValueError, match=match):
        minimize(sphere, args.pop("lower"), args.pop("upper"), **args)


@pytest.mark.parametrize("returned", [lambda x: sphere(x)[:, None], lambda x: sphere(x)[:-1], lambda x: 1.0])
def test_cost_of_wrong_shape_raises(returned):
    with pytest.raises(ValueError, match=r"cost returned shape .*; expected \(30,\)"):
        minimize(returned, LO, HI, seed=0)
