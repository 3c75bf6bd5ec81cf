"""PSO tuning on the harness: the batched cost is the harness's ITAE, tuning beats hand gains, files round-trip."""

import numpy as np
import pytest

from controllers import PID
from controllers.tuning import (TuningProblem, load_tuned, pid_problem, save_tuned, tune, tune_pid)
from pam_gym import PAMParams
from controllers import HAND_TUNED_GAINS
from pam_gym.evaluation import Scenario, run_scenarios

SHORT = [Scenario(f"sine {m:g} kg", "sine", PAMParams(mass=m), duration=3.0) for m in (3.0, 7.0)]


def test_swarm_cost_equals_the_harness_per_particle():
    problem = pid_problem(SHORT)
    x = np.array([[2.0, 6.0, 0.1], [6.49, 5.653, 0.2146], [1.0, 0.5, 0.02]])
    costs = problem.cost_function()(x)
    for k, gains in enumerate(x):
        _, results = run_scenarios(PID(*gains), SHORT, batch=False)
        expected = np.mean([results[s.name].metrics["itae"] for s in SHORT])
        assert costs[k] == pytest.approx(expected, rel=1e-9)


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
    with pytest.raises(ValueError, match="share dt and duration"):
        pid_problem([Scenario("a", duration=2.0), Scenario("b", duration=3.0)])
    with pytest.raises(ValueError, match="saturation_weight"):
        pid_problem(SHORT, saturation_weight=-1.0)
