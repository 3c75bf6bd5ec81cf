"""PSO tuning on the harness: the batched cost is the harness's ITAE, tuning beats hand gains, files round-trip,
checkpoints resume only for the problem they were written for."""

import json

import numba
import numpy as np
import pytest

from controllers import PID
from controllers.tuning import CheckpointError, TuningProblem, load_tuned, pid_problem, save_tuned, tune, tune_pid
from pam_gym import PAMParams
from controllers import HAND_TUNED_GAINS
from pam_gym.evaluation import Scenario, run_scenarios
from pam_gym.physics.threads import fixed_threads

SHORT = [Scenario(f"sine {m:g} kg", "sine", PAMParams(mass=m), duration=3.0) for m in (3.0, 7.0)]


@pytest.mark.parametrize("compensate", [False, True])
def test_swarm_cost_equals_the_harness_per_particle(compensate):
    """Also with the valve's dead band jumped: the cost's rollout has the scenarios' compensation."""
    scenarios = [Scenario(s.name, s.reference, s.params.replace(valve_deadband=0.08), duration=s.duration,
                          compensate_deadband=compensate) for s in SHORT] if compensate else SHORT
    problem = pid_problem(scenarios)
    x = np.array([[2.0, 6.0, 0.1], [6.49, 5.653, 0.2146], [1.0, 0.5, 0.02]])
    costs = problem.cost_function()(x)
    for k, gains in enumerate(x):
        _, results = run_scenarios(PID(*gains), scenarios, batch=False)
        expected = np.mean([results[s.name].metrics["itae"] for s in scenarios])
        assert costs[k] == pytest.approx(expected, rel=1e-9)


@pytest.mark.skipif(numba.get_num_threads() < 2, reason="one numba thread: the cost never splits")
def test_a_swarm_split_over_threads_costs_the_same_bits():
    x = np.array([[2.0, 6.0, 0.1], [6.49, 5.653, 0.2146], [1.0, 0.5, 0.02]])
    costs, steps = {}, {}
    for threads in (1, 2):
        cost = pid_problem(SHORT).cost_function()
        with fixed_threads(threads):
            costs[threads] = cost(x)
        steps[threads] = cost.plant_steps
        assert cost.evaluations == 3
    assert len(cost._shares) == 2  # the threaded run did split
    assert np.array_equal(costs[1], costs[2])
    assert steps[1] == steps[2] == 3 * len(SHORT) * 3000


def test_penalties_add_to_the_cost():
    x = np.array([[6.49, 5.653, 0.2146]])
    plain = pid_problem(SHORT).cost_function()
    penalised = pid_problem(SHORT, saturation_weight=10.0, chattering_weight=0.01).cost_function()
    m = plain.metrics(x)
    _, results = run_scenarios(PID(*x[0]), SHORT, batch=False)
    sat = np.mean([results[s.name].metrics["saturation_fraction"] for s in SHORT])
    chat = np.mean([results[s.name].metrics["action_variation_per_second"] for s in SHORT])
    assert penalised(x)[0] == pytest.approx(np.mean(m["itae"]) + 10.0 * sat + 0.01 * chat, rel=1e-9)


def test_tuned_pid_beats_the_hand_tuned_gains():
    result = tune_pid(SHORT, swarm_size=10, iterations=8, seed=1)
    hand = pid_problem(SHORT).cost_function()(np.array([[HAND_TUNED_GAINS[k] for k in ("kp", "ki", "kd")]]))[0]
    assert result.cost < hand
    assert result.nfev == 10 * 9
    assert result.history_best[-1] == result.cost
    assert all(b >= a for a, b in zip(result.history_best[1:], result.history_best[:-1]))


def test_tuning_is_reproducible_and_saves(tmp_path):
    a = tune_pid(SHORT[:1], swarm_size=6, iterations=3, seed=4)
    b = tune_pid(SHORT[:1], swarm_size=6, iterations=3, seed=4)
    assert a.parameters == b.parameters and a.history_best == b.history_best
    save_tuned(a, tmp_path / "pid.json")
    loaded = load_tuned(tmp_path / "pid.json")
    assert loaded.parameters == a.parameters and loaded.cost == a.cost
    assert loaded.scenarios[0]["params_changed"] == {"mass": 3.0}
    assert isinstance(loaded.policy(), PID)
    (tmp_path / "other.json").write_text('{"format": "something else"}')
    with pytest.raises(ValueError, match="not a pam-gym tuned-parameters file"):
        load_tuned(tmp_path / "other.json")


def test_any_vector_parameterised_controller_fits():
    """A proportional-only controller as a 1-D problem: the same machinery tunes it."""
    problem = TuningProblem("P", lambda x: PID(kp=x[:, 0]), ("kp",), np.array([0.1]), np.array([10.0]),
                            scenarios=SHORT[:1], scale="log")
    result = tune(problem, swarm_size=6, iterations=3, seed=0)
    assert 0.1 <= result.parameters["kp"] <= 10.0


def test_problem_validation():
    with pytest.raises(ValueError, match="share dt, duration and compensate_deadband"):
        pid_problem([Scenario("a", duration=2.0), Scenario("b", duration=3.0)])
    with pytest.raises(ValueError, match="share dt, duration and compensate_deadband"):
        pid_problem([Scenario("a"), Scenario("b", compensate_deadband=True)])
    with pytest.raises(ValueError, match="saturation_weight"):
        pid_problem(SHORT, saturation_weight=-1.0)


TINY = [Scenario("sine 5 kg", "sine", PAMParams(), duration=0.3)]


@pytest.mark.parametrize("change, differs", [
    (dict(scenarios=[Scenario("sine 5 kg", "sine", PAMParams(), duration=0.5)]),
     r"problem\.scenarios\[0\]\.duration: checkpoint 0\.3, this call 0\.5"),
    (dict(scenarios=[Scenario("sine 5 kg", "sine", PAMParams(mass=7.0), duration=0.3)]),
     r"problem\.scenarios\[0\]\.params_changed\.mass: checkpoint absent, this call 7\.0"),
    (dict(scenarios=TINY * 2), r"problem\.scenarios: checkpoint \[.*\], this call \[.*\]"),
    (dict(objective="iae"), r"problem\.objective: checkpoint 'itae', this call 'iae'"),
    (dict(saturation_weight=2.0), r"problem\.saturation_weight: checkpoint 0\.0, this call 2\.0"),
    (dict(chattering_weight=0.1), r"problem\.chattering_weight: checkpoint 0\.0, this call 0\.1"),
    (dict(upper=(30.0, 300.0, 2.0)), r"upper: checkpoint \[30\.0, 300\.0, 3\.0\], this call \[30\.0, 300\.0, 2\.0\]"),
    (dict(scale="linear"), r"scale: checkpoint \['log', 'log', 'log'\], this call \['linear', 'linear', 'linear'\]"),
    (dict(swarm_size=4), r"swarm_size: checkpoint 3, this call 4"),
    (dict(seed=1), r"seed: checkpoint 0, this call 1"),
], ids=["duration", "mass", "scenarios", "objective", "saturation", "chattering", "bounds", "scale", "swarm", "seed"])
def test_checkpoint_of_another_problem_is_refused(tmp_path, change, differs):
    path = tmp_path / "tune.json"
    base = dict(scenarios=TINY, swarm_size=3, iterations=1, seed=0, checkpoint=path)
    tune_pid(**base)
    written = path.read_text()
    with pytest.raises(CheckpointError, match=rf"cannot resume from {path}: it was written with other options "
                                              rf"\(.*{differs}.*\); delete the file to start afresh, or rerun "
                                              "with the options it was written with"):
        tune_pid(**{**base, "iterations": 2, **change}, resume=True)
    assert path.read_text() == written


def test_resumed_tuning_reports_this_run_and_the_total(tmp_path):
    path = tmp_path / "tune.json"
    first = tune_pid(TINY, swarm_size=3, iterations=1, seed=0, checkpoint=path)
    assert first.total_seconds == first.seconds > 0
    stored = json.loads(path.read_text())
    assert stored["problem"] == json.loads(json.dumps(pid_problem(TINY).describe()))
    resumed = tune_pid(TINY, swarm_size=3, iterations=2, seed=0, checkpoint=path, resume=True)
    assert resumed.nfev == 9 and resumed.history_best[:2] == first.history_best
    assert resumed.total_seconds == pytest.approx(stored["seconds"] + resumed.seconds, rel=1e-12)
    save_tuned(resumed, tmp_path / "pid.json")
    assert load_tuned(tmp_path / "pid.json").total_seconds == resumed.total_seconds


def test_problem_description_names_what_defines_the_cost():
    described = pid_problem(TINY, saturation_weight=1.5).describe()
    assert described == {"controller": "PID", "parameters": ["kp", "ki", "kd"], "objective": "itae",
                         "saturation_weight": 1.5, "chattering_weight": 0.0,
                         "scenarios": [TINY[0].describe()]}
    json.dumps(described, allow_nan=False)


def test_tuned_file_without_total_seconds_loads_as_one_run(tmp_path):
    result = tune_pid(TINY, swarm_size=3, iterations=1, seed=0)
    save_tuned(result, tmp_path / "pid.json")
    data = json.loads((tmp_path / "pid.json").read_text())
    del data["total_seconds"]
    (tmp_path / "old.json").write_text(json.dumps(data))
    assert load_tuned(tmp_path / "old.json").total_seconds == result.seconds
