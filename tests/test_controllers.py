"""The policy interface, the PID against hand-computed responses, and the SMC on the plant."""

import numpy as np
import pytest

from controllers import PID, SMC, TABLE2_GAINS
from pam_gym import PAMParams, PAMPositionEnv, PAMPositionVectorEnv
from pam_gym.evaluation import Scenario, evaluate, run_scenarios
from pam_gym.envs.spaces import OBSERVATION


def obs_with_error(errors_mm):
    """Observations (N, 8) whose only non-zero entry is the error [mm]."""
    errors_mm = np.atleast_1d(np.asarray(errors_mm, dtype=float))
    obs = np.zeros((errors_mm.size, OBSERVATION.size), dtype=np.float32)
    obs[:, OBSERVATION.index("error")] = errors_mm * 1e-3 / OBSERVATION.scales[OBSERVATION.index("error")]
    return obs


def test_pid_matches_hand_computed_discrete_response():
    # kp 2, ki 1, kd 0.1, dt 0.1 s, no derivative filter; errors 1, 2, 2, -1 mm
    #   k=0: P 2, I 0, D 0 (no kick)            -> 2.0;   I <- 0 + 1*0.1*1 = 0.1
    #   k=1: P 4, I 0.1, D 0.1*(2-1)/0.1 = 1    -> 5.1;   I <- 0.1 + 0.2 = 0.3
    #   k=2: P 4, I 0.3, D 0                    -> 4.3;   I <- 0.5
    #   k=3: P -2, I 0.5, D 0.1*(-3)/0.1 = -3   -> -4.5;  I <- 0.4
    pid = PID(2.0, 1.0, 0.1, derivative_filter=0.0, dt=0.1, output_limit=100.0)
    out = [float(pid.predict(obs_with_error(e)[0])[0][0]) for e in (1.0, 2.0, 2.0, -1.0)]
    np.testing.assert_allclose(out, [2.0, 5.1, 4.3, -4.5], rtol=1e-6)


def test_pid_filtered_derivative_is_first_order_lowpass():
    # D_k = tf/(tf+dt) D_{k-1} + kd/(tf+dt) (e_k - e_{k-1}); a unit error step after a zero sample
    pid = PID(0.0, 0.0, 1.0, derivative_filter=0.02, dt=0.01, output_limit=1e6)
    outs = [float(pid.predict(obs_with_error(e)[0])[0][0]) for e in (0.0, 1.0, 1.0, 1.0)]
    a, b = 0.02 / 0.03, 1.0 / 0.03
    np.testing.assert_allclose(outs, [0.0, b, a * b, a * a * b], rtol=1e-6)


def test_pid_saturates_and_batches_gain_sets():
    pid = PID(kp=[1.0, 2.0, 10.0], dt=1e-3)
    action, state = pid.predict(obs_with_error([1.0, 1.0, 1.0]))
    assert action.shape == (3, 1) and action.dtype == np.float32 and state is None
    np.testing.assert_allclose(action[:, 0], [1.0, 2.0, 6.28], rtol=1e-6)
    single, _ = PID(2.0, dt=1e-3).predict(obs_with_error(1.0)[0])
    assert single.shape == (1,)
    with pytest.raises(ValueError, match="3 gain sets but the batch has 2"):
        pid.predict(obs_with_error([1.0, 1.0]))


def recovery_steps(anti_windup):
    """Saturate for 5 s on +10 mm, then the error flips to -1 mm: samples until the output goes negative."""
    pid = PID(1.0, 2.0, 0.0, dt=1e-3, anti_windup=anti_windup)
    for _ in range(5000):
        pid.predict(obs_with_error(10.0)[0])
    for k in range(1, 20000):
        if pid.predict(obs_with_error(-1.0)[0])[0][0] < 0:
            return k
    return np.inf


def test_anti_windup_recovers_after_long_saturation():
    assert recovery_steps("clamping") <= 5
    assert recovery_steps("back-calculation") <= 50
    # without it the integrator has wound up to 100 mm^2 and needs ~50 s of -1 mm to unwind
    assert recovery_steps("none") > 10000


def test_pid_reset_and_episode_start_clear_memory():
    pid = PID(1.0, 5.0, 0.0, dt=1e-2)
    for _ in range(10):
        pid.predict(obs_with_error([1.0, 1.0]))
    fresh = PID(1.0, 5.0, 0.0, dt=1e-2).predict(obs_with_error([1.0, 1.0]))[0]
    out, _ = pid.predict(obs_with_error([1.0, 1.0]), episode_start=np.array([True, False]))
    assert out[0, 0] == fresh[0, 0] and out[1, 0] > fresh[1, 0]
    pid.reset()
    assert np.array_equal(pid.predict(obs_with_error([1.0, 1.0]))[0], fresh)


def test_policy_needs_a_control_period_and_validates_gains():
    with pytest.raises(RuntimeError, match="attach"):
        PID(1.0).predict(obs_with_error(1.0)[0])
    with pytest.raises(ValueError, match=r"kp = -1.0 mm\^2/mm is outside"):
        PID(-1.0)
    with pytest.raises(ValueError, match="anti_windup"):
        PID(1.0, anti_windup="sometimes")
    with pytest.raises(ValueError, match="observation has 5 entries"):
        PID(1.0, dt=1e-3).predict(np.zeros(5))
    with pytest.raises(TypeError, match="nominal model"):
        SMC("5 kg")
    with pytest.raises(ValueError, match=r"lam = -3.0 1/s"):
        SMC(PAMParams(), lam=-3.0)


def test_attach_reads_the_environment():
    env = PAMPositionEnv(dt=2e-3)
    pid = PID(1.0).attach(env)
    assert pid.dt == 2e-3 and pid.output_limit == pytest.approx(6.28)


def test_table2_gains():
    pid = PID.paper_table2()
    assert (pid.kp[0], pid.ki[0], pid.kd[0]) == (6.490, 5.653, 0.2146) == tuple(TABLE2_GAINS.values())


# -------------------------------------------------------------- on the plant
SINE = "sine"  # 0 to 80 mm at 0.05 Hz: 76 % of the speed limit (pam_gym.physics.analysis)


def test_smc_tracks_the_sine_on_the_exact_nominal_model():
    table, _ = run_scenarios(SMC(PAMParams()), [Scenario("sine", SINE)])
    assert table.metric(table.rows[0]["policy"], "sine", "rms_error_mm") < 0.1


@pytest.mark.parametrize("mass", [3.0, 7.0])
def test_smc_is_robust_to_a_40_percent_mass_error(mass):
    table, results = run_scenarios(SMC(PAMParams()), [Scenario("sine", SINE, params=PAMParams(mass=mass))])
    m = results["sine"].metrics
    assert m["rms_error_mm"] < 2.0
    # stable: the error of the last period is no larger than that of the first
    e = np.abs(results["sine"].recording.reference - results["sine"].recording.position)
    assert e[-5000:].max() <= e[:5000].max() + 1e-4


def test_hand_tuned_pid_is_stable_on_the_default_plant():
    _, results = run_scenarios(PID(2.0, 1.0, 0.05), [Scenario("sine", SINE)])
    assert results["sine"].metrics["rms_error_mm"] < 3.0
    e = np.abs(results["sine"].recording.reference - results["sine"].recording.position)
    assert e[-5000:].max() < 2.0


def test_no_pid_stabilises_the_undamped_printed_model():
    """PHYSICS.md: with c = 0 the loop's s^3 coefficient vanishes; the Table 2 gains saturate and oscillate."""
    _, results = run_scenarios(PID.paper_table2(), [Scenario("sine", SINE, params=PAMParams.paper())])
    m = results["sine"].metrics
    assert m["rms_error_mm"] > 5.0 and m["saturation_fraction"] > 0.5


def test_same_policy_object_runs_on_scalar_and_vector_envs():
    pid = PID(2.0, 1.0, 0.05)
    scalar = evaluate(pid, PAMPositionEnv(episode_seconds=2.0), seed=0)
    vector = evaluate(pid, PAMPositionVectorEnv(num_envs=2, episode_seconds=2.0), seed=[0, 0])
    np.testing.assert_array_equal(scalar.recording.position, vector.recording.position[0])
    np.testing.assert_array_equal(vector.recording.position[0], vector.recording.position[1])
    assert vector.metrics["itae"].shape == (2,)
    assert scalar.metrics["itae"] == pytest.approx(vector.metrics["itae"][0], rel=1e-12)  # summation order


def test_pid_gains_broadcast_each_on_its_own():
    """One kp per member with shared ki and kd equals the per-member scalar PIDs."""
    errors = obs_with_error([1.0, -2.0, 0.5, 3.0])
    batched = PID(kp=[1.0, 2.0, 3.0, 4.0], ki=0.5, kd=0.1, dt=1e-2)
    singles = [PID(kp=k, ki=0.5, kd=0.1, dt=1e-2) for k in (1.0, 2.0, 3.0, 4.0)]
    for _ in range(5):
        out = batched.predict(errors)[0][:, 0]
        expected = [p.predict(errors[i])[0][0] for i, p in enumerate(singles)]
        np.testing.assert_array_equal(out, np.array(expected, dtype=np.float32))
