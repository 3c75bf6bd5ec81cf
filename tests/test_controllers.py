"""The policy interface, the PID against hand-computed responses, and the SMC on the plant."""

import functools
import math

import numpy as np
import pytest

from controllers import PID, SMC, TABLE2_GAINS
from pam_gym import PAMParams, PAMPositionEnv, PAMPositionVectorEnv
from pam_gym.evaluation import Scenario, evaluate, run_scenarios
from pam_gym.task import OBSERVATION
from pam_gym.physics import formulas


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
    pid = PID(2.0, 1.0, 0.1, derivative_filter=0.0, dt=0.1, valve_limit=100.0)
    out = [float(pid.predict(obs_with_error(e)[0])[0][0]) for e in (1.0, 2.0, 2.0, -1.0)]
    np.testing.assert_allclose(out, [2.0, 5.1, 4.3, -4.5], rtol=1e-6)


def test_pid_filtered_derivative_is_first_order_lowpass():
    # D_k = tf/(tf+dt) D_{k-1} + kd/(tf+dt) (e_k - e_{k-1}); a unit error step after a zero sample
    pid = PID(0.0, 0.0, 1.0, derivative_filter=0.02, dt=0.01, valve_limit=1e6)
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
    assert pid.dt == 2e-3 and pid.valve_limit == pytest.approx(6.28)


def test_table2_gains():
    pid = PID.paper_table2()
    assert (pid.kp[0], pid.ki[0], pid.kd[0]) == (6.490, 5.653, 0.2146) == tuple(TABLE2_GAINS.values())


# ------------------------------------------- PID against an independent re-implementation
@functools.lru_cache(maxsize=1)
def recorded_observations(seconds=3.0):
    """Observations of a closed loop that saturates the valve both ways and reverses the
    error (Table 2 gains on the undamped printed model, on which no PID settles)."""
    env = PAMPositionEnv(params=PAMParams.paper(), reference="sine", episode_seconds=seconds)
    pid = PID.paper_table2().attach(env)
    obs, _ = env.reset(seed=0)
    record = []
    for _ in range(env.episode_steps):
        record.append(obs)
        obs, *_ = env.step(pid.predict(obs)[0])
    record = np.array(record)
    record.flags.writeable = False
    return record


def reference_pid(errors, kp, ki, kd, dt, tf, limit, anti_windup, tracking_time):
    """The discrete PID of the PID docstring, written out sample by sample.

    Returns the unsaturated outputs u_k and the integrator I_{k+1} after each sample."""
    a, b = tf / (tf + dt), kd / (tf + dt)
    integral, derivative, previous = 0.0, 0.0, errors[0]  # first sample: e_{k-1} = e_k
    outputs, integrals = [], []
    for e in errors:
        derivative = a * derivative + b * (e - previous)
        u = kp * e + integral + derivative
        u_sat = min(max(u, -limit), limit)
        increment = ki * dt * e
        if anti_windup == "clamping" and abs(u) > limit and e * u > 0.0:
            increment = 0.0  # saturated and the error pushes further: hold
        elif anti_windup == "back-calculation":
            increment += dt / tracking_time * (u_sat - u)
        integral += increment
        previous = e
        outputs.append(u)
        integrals.append(integral)
    return np.array(outputs), np.array(integrals)


PID_GAINS = dict(kp=6.49, ki=5.653, kd=0.2146)
PID_DT, PID_TF, PID_LIMIT = 1e-3, 0.005, 6.28
# measured (`.venv/bin/python tests/test_controllers.py`): the integrators differ by at most
# 2.6e-16 of their largest value (the two formulations round differently), the float32
# outputs not at all; one unit in the last place allows a float64 difference of an ulp
# to round the other way
PID_INTEGRATOR_TOLERANCE = 2e-15
PID_OUTPUT_ULPS = 1


def pid_against_reference(anti_windup, tracking_time):
    """The PID and :func:`reference_pid` on the recorded errors: (outputs (float32), integrators,
    reference u, reference integrators, errors [mm])."""
    obs = recorded_observations()
    ie = OBSERVATION.index("error")
    errors_mm = obs[:, ie].astype(np.float64) * OBSERVATION.scales[ie] * 1e3  # what the PID reads
    pid = PID(**PID_GAINS, derivative_filter=PID_TF, anti_windup=anti_windup, tracking_time=tracking_time, dt=PID_DT,
              valve_limit=PID_LIMIT)
    outputs, integrals = [], []
    for o in obs:
        outputs.append(pid.predict(o)[0][0])
        integrals.append(float(pid.integral[0]))
    u, expected_integral = reference_pid(errors_mm, **PID_GAINS, dt=PID_DT, tf=PID_TF, limit=PID_LIMIT,
                                         anti_windup=anti_windup, tracking_time=tracking_time or 10 * PID_DT)
    return np.array(outputs, dtype=np.float32), np.array(integrals), u, expected_integral, errors_mm


PID_CASES = [("none", None), ("clamping", None), ("back-calculation", None), ("back-calculation", 0.003)]


@pytest.mark.parametrize("anti_windup, tracking_time", PID_CASES)
def test_pid_equals_independent_discrete_equations_on_recorded_errors(anti_windup, tracking_time):
    """On a recorded closed-loop error sequence that saturates both ways, the PID's
    output and integrator equal the documented difference equations, for each anti-windup."""
    outputs, integrals, u, expected_integral, errors_mm = pid_against_reference(anti_windup, tracking_time)
    saturated = np.abs(u) > PID_LIMIT
    assert 0.2 < saturated.mean() < 0.95 and np.any(saturated & (errors_mm * u < 0))  # both kinds of samples
    # the integrator in float64: only the rounding of the two formulations differs
    scale = np.max(np.abs(expected_integral))
    np.testing.assert_allclose(integrals, expected_integral, rtol=0, atol=PID_INTEGRATOR_TOLERANCE * scale)
    # the output is float32 (the action space): the rounding of the saturated value
    expected = np.clip(u, -PID_LIMIT, PID_LIMIT).astype(np.float32)
    assert np.max(np.abs(outputs - expected) / np.spacing(np.abs(expected))) <= PID_OUTPUT_ULPS


# -------------------------------------------------------------- on the plant
SINE = "sine"  # 0 to 80 mm at 0.05 Hz: 76 % of the speed limit (pam_gym.physics.analysis)


# SMC on the 0-80 mm sine (20 s), measured with `.venv/bin/python tests/test_controllers.py`:
# on its exact nominal model the RMS error is 7.7e-4 mm and, once the reaching transient
# is over (1 s), the error stays below 3.9e-6 mm; with a 40 % mass error the RMS error is
# 0.19 mm (3 kg) and 0.11 mm (7 kg) and the error after 2 s stays below 5e-5 mm.
# Tolerances: 5 times these.
SMC_NOMINAL_RMS_MM = 4e-3
SMC_NOMINAL_MAX_AFTER_REACHING_MM = 2e-5
SMC_MASS_ERROR_RMS_MM = {3.0: 1.0, 7.0: 0.6}
SMC_MASS_ERROR_MAX_AFTER_2S_MM = 2.5e-4


@functools.cache
def smc_on_the_sine() -> dict:
    """The nominal-model SMC on the sine at the nominal mass and at 3 and 7 kg, in one batched run
    (the members are independent: the same numbers as one run each)."""
    scenarios = [Scenario("nominal", SINE)]
    scenarios += [Scenario(f"{m:g} kg", SINE, params=PAMParams(mass=m)) for m in (3.0, 7.0)]
    return run_scenarios(SMC(PAMParams()), scenarios)[1]


def test_smc_tracks_the_sine_on_the_exact_nominal_model():
    """With the plant equal to its model the equivalent control cancels the dynamics:
    the error is that of the plant's integration, nanometres after the reaching transient."""
    rms = smc_on_the_sine()["nominal"].metrics["rms_error_mm"]
    rec = smc_on_the_sine()["nominal"].recording
    late = np.max(np.abs(rec.reference - rec.position)[rec.t >= 1.0]) * 1e3
    assert rms < SMC_NOMINAL_RMS_MM, f"RMS error {rms:.3g} mm"
    assert late < SMC_NOMINAL_MAX_AFTER_REACHING_MM, f"error after 1 s {late:.3g} mm"


@pytest.mark.parametrize("mass", [3.0, 7.0])
def test_smc_is_robust_to_a_40_percent_mass_error(mass):
    """A 40 % mass error costs a transient of a few mm; the integral term then removes the
    steady error (below 0.1 um after 2 s) and the loop stays stable."""
    rms = smc_on_the_sine()[f"{mass:g} kg"].metrics["rms_error_mm"]
    rec = smc_on_the_sine()[f"{mass:g} kg"].recording
    e = np.abs(rec.reference - rec.position)
    late = np.max(e[rec.t >= 2.0]) * 1e3
    assert rms < SMC_MASS_ERROR_RMS_MM[mass], f"RMS error {rms:.3g} mm"
    assert late < SMC_MASS_ERROR_MAX_AFTER_2S_MM, f"error after 2 s {late:.3g} mm"
    # stable: the error of the last period is no larger than that of the first
    assert e[-5000:].max() <= e[:5000].max() + 1e-4


def smc_observation(x, v, r):
    """An observation (8,) at position x [m], velocity estimate v [m/s] and a constant
    reference r [m], with the pressure that holds the default mass at x."""
    si = np.zeros(OBSERVATION.size)
    si[OBSERVATION.index("position")] = x
    si[OBSERVATION.index("velocity")] = v
    si[OBSERVATION.index("pressure")] = PAMParams().holding_gauge_pressure(x)
    si[OBSERVATION.index("reference")] = r
    si[OBSERVATION.index("error")] = r - x
    return (si / np.array(OBSERVATION.scales)).astype(np.float32)


def observed_e(obs):
    """e = x - r [m] as the SMC reads it from a float32 observation."""
    ix, ir = OBSERVATION.index("position"), OBSERVATION.index("reference")
    return float(obs[ix]) * OBSERVATION.scales[ix] - float(obs[ir]) * OBSERVATION.scales[ir]


def test_smc_integral_holds_only_while_saturated_by_the_error():
    """The SMC's anti-windup: while the valve saturates and the error pushes further into
    saturation the integral of e = x - r holds; otherwise it integrates e dt."""
    smc = SMC(PAMParams(), dt=1e-3)
    # 20 mm below the reference: the valve fills wide open, the error asks for more -> hold
    below = smc_observation(0.03, 0.0, 0.05)
    for _ in range(3):
        assert smc.predict(below)[0][0] == pytest.approx(6.28)
    assert smc.sigma[0] == 0.0
    # 1 mm above the reference but falling at 0.5 m/s: the valve still fills wide open,
    # against the error -> integrate (e = +1 mm for 1 ms, in float32 observation units)
    falling = smc_observation(0.05, -0.5, 0.049)
    assert smc.predict(falling)[0][0] == pytest.approx(6.28)
    assert smc.sigma[0] == pytest.approx(observed_e(falling) * 1e-3, rel=1e-12) and observed_e(falling) > 0
    # unsaturated: integrates
    smc.reset()
    near = smc_observation(0.05, 0.0, 0.0501)
    assert abs(smc.predict(near)[0][0]) < 6.28
    assert smc.sigma[0] == pytest.approx(observed_e(near) * 1e-3, rel=1e-12) and observed_e(near) < 0


def smc_law(params, smc, obs, sigma, dt):
    """The SMC docstring's sliding variable s [m/s^2] and requested mass flow [kg/s], written
    out from the model's equations for observations (T, 8) and the integral sigma (T,)."""
    si = obs.astype(np.float64) * np.array(OBSERVATION.scales)
    x, v, gauge, r, dr, ddr = (si[:, OBSERVATION.index(n)] for n in
                               ("position", "velocity", "pressure", "reference", "reference_velocity",
                                "reference_acceleration"))
    p = params
    a_in, _, a_v = p.exponents
    length = p.rest_length - x
    braid = 4.0 * math.pi * p.turns**2
    area = (3.0 * length**2 - p.thread_length**2) / braid
    darea = -6.0 * length / braid  # dA/dx
    vol = length * (p.thread_length**2 - length**2) / braid
    pressure = gauge + p.atmospheric_pressure
    accel = (area * gauge - p.mass * p.gravity - p.damping * v) / p.mass
    lam = smc.lam
    k1, k2, k3 = 3 * lam, 3 * lam**2, lam**3
    e, de, dde = x - r, v - dr, accel - ddr
    s = dde + k1 * de + k2 * e + k3 * sigma
    f = (darea * v * gauge - area * a_v * pressure * area * v / vol - p.damping * accel) / p.mass
    g = area * p.gas_constant * p.temperature * a_in / (vol * p.mass)
    dddr = np.concatenate([[0.0], np.diff(ddr) / dt])
    jerk = dddr - k1 * dde - k2 * de - k3 * e - smc.reaching_rate * s - smc.gain * np.clip(s / smc.boundary_layer,
                                                                                          -1, 1)
    return s, (jerk - f) / g


def valve_opening(params, command):
    """Effective opening [m^2] of a command through the dead band (docs/model.md: openings
    within +-d A_max give no flow, the rest is rescaled so a full command opens fully)."""
    a_max, d = params.max_valve_area, params.valve_deadband * params.max_valve_area
    return np.sign(command) * np.maximum(np.abs(command) - d, 0.0) * a_max / (a_max - d)


def deadband_jump(params, opening):
    """The spool command [m^2] that gives ``opening`` through the dead band (docs/model.md: the
    band's edge plus the opening rescaled, 0 at 0): what a compensating environment sends."""
    a_max, d = params.max_valve_area, params.valve_deadband * params.max_valve_area
    return np.where(opening != 0.0, np.sign(opening) * (d + np.abs(opening) * (a_max - d) / a_max), 0.0)


def smc_on_its_nominal_model(params, seconds, compensate_deadband=False):
    """The SMC on the plant it models, no noise: (sliding variable s, requested and
    delivered mass flow, flow of the command without dead band [kg/s], openings [m^2],
    positions [m], t [s]) per control period; ``compensate_deadband``: on an environment
    that jumps the dead band itself."""
    env = PAMPositionEnv(params=params, reference=SINE, episode_seconds=seconds,
                         compensate_deadband=compensate_deadband)
    smc = SMC(params).attach(env)
    obs, _ = env.reset(seed=0)
    observations, sigma, openings = [], [], []
    for _ in range(env.episode_steps):
        sigma.append(float(smc.sigma[0]) if smc._batch else 0.0)  # the integral the law uses
        action, _ = smc.predict(obs)
        observations.append(obs)
        openings.append(float(action[0]) * 1e-6)
        obs, *_ = env.step(action)
    observations, openings = np.array(observations), np.array(openings)
    dt = env.unwrapped.dt
    s, requested = smc_law(params, smc, observations, np.array(sigma), dt)
    gauge = observations[:, OBSERVATION.index("pressure")].astype(np.float64) * OBSERVATION.scales[2]
    def flow(openings):
        return np.array([formulas.mass_flow(pg + params.atmospheric_pressure, a, params.supply_pressure,
                                            params.atmospheric_pressure, *params.orifice_constants,
                                            params.critical_ratio, 1.0 / params.gamma)
                         for pg, a in zip(gauge, openings)])
    x = observations[:, OBSERVATION.index("position")] * OBSERVATION.scales[0]
    spool = deadband_jump(params, openings) if compensate_deadband else openings
    return s, requested, flow(valve_opening(params, spool)), flow(openings), openings, x, np.arange(len(s)) * dt


# Measured with `.venv/bin/python tests/test_controllers.py`: on the exact nominal model
# (sine, first 12 s) the sliding variable stays below 3.7e-4 m/s^2 after the 0.3 s
# reaching phase (1/5400 of the 2 m/s^2 boundary layer) and the valve delivers the
# requested mass flow to 6e-8 of the flow of the commanded opening, the float32 rounding
# of the action; the same on the two other models. Tolerances: about 5 times these.
SMC_S_AFTER_REACHING = 2e-3  # [m/s^2]
SMC_MDOT_RTOL = 3e-7
SMC_MODELS = {
    "default": PAMParams(),
    # a_in != a_V: the two exponents of the model enter separately
    "polytropic": PAMParams(inflow_exponent=1.2, outflow_exponent=1.2, volume_exponent=1.3),
    # the nominal dead band is inverted
    "dead_band": PAMParams(valve_deadband=0.08),
}


@pytest.mark.parametrize("model, compensate", [(model, False) for model in SMC_MODELS] + [("dead_band", True)])
def test_smc_equivalent_control_holds_the_sliding_variable_and_delivers_the_mass_flow(model, compensate):
    """The equivalent control on the exact nominal model without noise: after the reaching
    phase the sliding variable stays deep inside the boundary layer, and the opening the
    SMC outputs delivers, through the environment's command path (the dead band jumped or
    not) and the plant's valve (dead band, orifice law) at the observed pressure, the mass
    flow its control law requests. On an environment that jumps the dead band the SMC must
    not invert it too (it did, and the valve delivered up to twice the flow)."""
    params = SMC_MODELS[model]
    s, requested, delivered, flow_of_command, openings, x, t = smc_on_its_nominal_model(params, 12.0, compensate)
    after = t >= 0.3
    assert np.max(np.abs(s[after])) < SMC_S_AFTER_REACHING < 0.01 * SMC(params).boundary_layer
    assert np.ptp(x) > 0.079  # 0 to 80 mm
    unsaturated = after & (np.abs(openings) < params.max_valve_area * (1 - 1e-6))
    assert unsaturated.mean() > 0.95
    assert np.any(requested[unsaturated] < 0) and np.any(requested[unsaturated] > 0)  # filling and venting
    # the action is float32: its rounding, relative to the flow of the whole commanded
    # opening (behind a dead band a small opening's flow is a small difference)
    scale = np.abs(flow_of_command[unsaturated])
    assert np.all(np.abs(delivered[unsaturated] - requested[unsaturated]) <= SMC_MDOT_RTOL * scale)


def test_smc_inverts_the_dead_band_only_where_the_environment_leaves_it_in_the_loop():
    """The same observations: on an environment that jumps the dead band (compensate_deadband)
    the SMC asks for the opening itself, which that environment's jump turns into the command
    the SMC sends, inverted, on an environment that does not."""
    params = SMC_MODELS["dead_band"]
    observations = np.array([smc_observation(x, v, r) for x, v, r in
                             ((0.05, 0.0, 0.0501), (0.05, 0.0, 0.0499), (0.03, 0.01, 0.0302), (0.06, -0.02, 0.0598))])
    inverting = SMC(params).attach(PAMPositionEnv(params=params))
    compensated = SMC(params).attach(PAMPositionEnv(params=params, compensate_deadband=True))
    assert inverting.invert_deadband and not compensated.invert_deadband
    sent_inverted = inverting.predict(observations)[0][:, 0].astype(np.float64)
    asked = compensated.predict(observations)[0][:, 0].astype(np.float64)
    assert np.all(np.abs(sent_inverted) < 6.0) and np.all(asked != 0.0)  # unsaturated, filling and venting
    assert np.any(asked > 0) and np.any(asked < 0)
    np.testing.assert_allclose(deadband_jump(params, asked * 1e-6) * 1e6, sent_inverted, rtol=1e-6)


def test_smc_equivalent_control_exact_with_unequal_inflow_and_outflow_exponents():
    """With a_out != a_in the nominal model's pressure equation has a different gain while
    venting; an equivalent control of that model holds s inside the same band as above
    (with a_in used for every flow, |s| reached 0.048 m/s^2 while the muscle vented, against
    1e-3 while it filled, and the error over the 20 s sine 0.6 mm instead of 4 nm)."""
    params = PAMParams(inflow_exponent=1.4, outflow_exponent=1.0, volume_exponent=1.4)
    s, *_, t = smc_on_its_nominal_model(params, 12.0)
    assert np.max(np.abs(s[t >= 0.3])) < SMC_S_AFTER_REACHING


def test_hand_tuned_pid_is_stable_on_the_default_plant():
    _, results = run_scenarios(PID(2.0, 1.0, 0.05), [Scenario("sine", SINE)])
    assert results["sine"].metrics["rms_error_mm"] < 3.0
    e = np.abs(results["sine"].recording.reference - results["sine"].recording.position)
    assert e[-5000:].max() < 2.0


def test_no_pid_stabilises_the_undamped_printed_model():
    """docs/model.md: with c = 0 the loop's s^3 coefficient vanishes; the Table 2 gains saturate and oscillate."""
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


def measure():
    """Print the measured values behind this file's tolerances (`python tests/test_controllers.py`)."""
    for anti_windup, tracking_time in PID_CASES:
        outputs, integrals, u, expected_integral, _ = pid_against_reference(anti_windup, tracking_time)
        expected = np.clip(u, -PID_LIMIT, PID_LIMIT).astype(np.float32)
        ulps = np.max(np.abs(outputs - expected) / np.spacing(np.abs(expected)))
        rel = np.max(np.abs(integrals - expected_integral)) / np.max(np.abs(expected_integral))
        print(f"PID {anti_windup} (Tt {tracking_time}): integrator {rel:.1e} of its largest value, output {ulps:g} ulp")
    for mass, late_from in ((5.0, 1.0), (3.0, 2.0), (7.0, 2.0)):
        _, results = run_scenarios(SMC(PAMParams()), [Scenario("sine", SINE, params=PAMParams(mass=mass))])
        rec = results["sine"].recording
        late = np.max(np.abs(rec.reference - rec.position)[rec.t >= late_from]) * 1e3
        print(f"SMC on {mass:g} kg: RMS error {results['sine'].metrics['rms_error_mm']:.2e} mm, "
              f"max error after {late_from:g} s {late:.2e} mm")
    models = {**SMC_MODELS, "unequal_in_out": PAMParams(inflow_exponent=1.4, outflow_exponent=1.0, volume_exponent=1.4)}
    for name, params in models.items():
        s, requested, delivered, flow_of_command, openings, _, t = smc_on_its_nominal_model(params, 12.0)
        unsaturated = (t >= 0.3) & (np.abs(openings) < params.max_valve_area * (1 - 1e-6))
        rel = np.max(np.abs(delivered - requested)[unsaturated] / np.abs(flow_of_command[unsaturated]))
        print(f"SMC equivalent control, {name}: max |s| after 0.3 s {np.max(np.abs(s[t >= 0.3])):.2e} m/s^2 "
              f"(venting {np.max(np.abs(s[unsaturated & (requested < 0)])):.2e}), mass flow {rel:.1e} of the command's")


if __name__ == "__main__":
    measure()
