"""Options and guarantees of PAMPosition-v0 that the contract tests leave out: partial and
automatic resets of the vector env, sub-steps, the threaded step, the velocity filter,
the pressure exponents and the PAM interface."""

import copy
import json
import math

import gymnasium as gym
import numpy as np
import pytest

import pam_gym  # noqa: F401  (registers PAMPosition-v0)
from pam_gym import PAMParams, PAMPositionEnv, PAMPositionVectorEnv, Sensing
from pam_gym.envs.interface import INFO_KEYS, INTERFACE_ATTRIBUTES, PAMEnvironment, pam_interface
from pam_gym.task import OBSERVATION
from pam_gym.physics import plant
from pam_gym.physics.plant import PlantBatch
from pam_gym.signals.named import random_reference
from pam_gym.signals.references import Reference, Sine

BENCH = PAMParams.bench()
LOOP = Sensing.bench()  # the bench's loop: one period of command delay, sensor noise
RANDOM = random_reference(BENCH)  # built once: a name would rebuild the speed limits per env


def vector_trace(env, actions):
    """Per step and member: observation, reward, truncated, true x, P and t."""
    rows = []
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        assert not terminated.any()
        rows.append(np.column_stack([obs, reward, truncated, info["x"], info["p"], info["t"]]))
    return np.array(rows)


def scalar_trace(env, actions, truncated=False):
    """The same for a scalar env, resetting on the step after truncation as NEXT_STEP does."""
    rows = []
    for a in actions:
        if truncated:
            obs, info = env.reset()
            reward, truncated = 0.0, False
        else:
            obs, reward, _, truncated, info = env.step(a)
        rows.append(np.concatenate([obs, [reward, truncated, info["x"], info["p"], info["t"]]]))
    return np.array(rows)


# --------------------------------------------------------------- vector resets
def test_reset_mask_resets_only_the_masked_members():
    kwargs = dict(params=BENCH, sensing=LOOP, reference=RANDOM, mass_range=(3.0, 7.0), episode_seconds=1.0)
    n, seed = 4, 21
    mask = np.array([False, True, False, True])
    per_env = [None, {"state": (0.03, 0.0, 1.3e5)}, None, {"mass": 4.0}]
    actions = np.random.default_rng(0).uniform(-6.28, 6.28, (300, n, 1)).astype(np.float32)
    env = PAMPositionVectorEnv(num_envs=n, **kwargs)
    env.reset(seed=seed)
    last = vector_trace(env, actions[:100])[-1]
    unreset = copy.deepcopy(env)
    obs, info = env.reset(options={"reset_mask": mask, "per_env": per_env})
    np.testing.assert_array_equal(info["t"], np.where(mask, 0.0, 0.1))
    np.testing.assert_array_equal(obs[~mask], last[~mask, :8])  # untouched members keep their observation
    after = vector_trace(env, actions[100:])
    # the others continue bit for bit as if there had been no reset
    np.testing.assert_array_equal(after[:, ~mask], vector_trace(unreset, actions[100:])[:, ~mask])
    # the masked ones as a scalar env (seed + i) reset a second time at that step
    for i in np.flatnonzero(mask).tolist():
        scalar = PAMPositionEnv(**kwargs)
        scalar.reset(seed=seed + i)
        scalar_trace(scalar, actions[:100, i])
        first, _ = scalar.reset(options=per_env[i])
        np.testing.assert_array_equal(obs[i], first)
        np.testing.assert_array_equal(after[:, i], scalar_trace(scalar, actions[100:, i]))


def test_autoreset_step_has_zero_reward_and_ignores_the_action():
    """NEXT_STEP: the step after a truncation resets the member, reward exactly 0,
    whatever its action; the member that did not truncate steps as usual."""
    env = PAMPositionVectorEnv(num_envs=3, params=BENCH, sensing=LOOP, reference=RANDOM, episode_seconds=0.05)
    env.reset(seed=3)
    rng = np.random.default_rng(4)
    vector_trace(env, rng.uniform(-6.0, 6.0, (20, 3, 1)))
    env.reset(options={"reset_mask": [False, True, False]})  # member 1 runs 20 steps behind
    trace = vector_trace(env, rng.uniform(-6.0, 6.0, (30, 3, 1)))
    np.testing.assert_array_equal(trace[-1, :, 9], [1.0, 0.0, 1.0])  # members 0 and 2 truncated
    other = copy.deepcopy(env)
    obs_a, reward_a, _, truncated_a, info_a = env.step(np.array([[6.0], [2.0], [-6.0]]))
    obs_b, reward_b, _, truncated_b, info_b = other.step(np.array([[-6.0], [2.0], [6.0]]))
    np.testing.assert_array_equal(obs_a, obs_b)
    assert reward_a[0] == reward_a[2] == reward_b[0] == reward_b[2] == 0.0
    assert reward_a[1] == reward_b[1] != 0.0
    np.testing.assert_array_equal(truncated_a, [False, False, False])
    np.testing.assert_array_equal(info_a["t"], [0.0, 0.031, 0.0])
    for i in (0, 2):  # the reset observation of a scalar env that truncated at the same step
        scalar = PAMPositionEnv(params=BENCH, sensing=LOOP, reference=RANDOM, episode_seconds=0.05)
        scalar.reset(seed=3 + i)
        for _ in range(50):
            scalar.step(np.zeros(1))  # (other actions: the reset draws only from the seeded generator)
        first, _ = scalar.reset()
        np.testing.assert_array_equal(obs_a[i], first)
        assert info_a["p"][i] == info_b["p"][i] == BENCH.atmospheric_pressure


# ------------------------------------------------------------------ sub-steps
def test_physics_dt_sub_steps_equal_the_plant_core():
    params = PAMParams.bench()
    actions = np.repeat(np.random.default_rng(1).uniform(-6.28, 6.28, 40), 20).astype(np.float32)

    def env_states(physics_dt):
        env = PAMPositionEnv(params=params, physics_dt=physics_dt)
        env.reset(seed=0)
        states = []
        for a in actions:
            info = env.step(np.array([a]))[4]
            states.append((info["x"], info["v"], info["p"]))
        return np.array(states)

    core = PlantBatch(params, physics_dt=2.5e-4)  # its default start: the lower stop at Patm, as the env's
    expected = []
    for a in actions:
        core.step(np.array([np.float64(a) * 1e-6]), 1e-3)  # 4 RK4 steps of 0.25 ms, the command in m^2
        expected.append(core.state[0, :3].copy())
    expected = np.array(expected)
    sub = env_states(2.5e-4)
    np.testing.assert_array_equal(sub, expected)
    assert expected[:, 0].max() > 0.01  # it moves
    single = env_states(None)
    assert np.abs(single[:, 0] - sub[:, 0]).max() > 1e-9  # one 1 ms step is another (less accurate) trajectory


# --------------------------------------------------------------- threaded step
def test_threaded_vector_step_equals_scalar_envs_member_by_member():
    n, seed, steps = 300, 40, 230
    assert n >= plant.PARALLEL_MIN_PLANTS  # the threaded kernel runs
    kwargs = dict(params=BENCH, sensing=LOOP, reference=RANDOM, mass_range=(3.0, 7.0),
                  start_position_range=(0.0, 0.08), episode_seconds=0.1)
    actions = np.random.default_rng(7).uniform(-7.0, 7.0, (steps, n, 1)).astype(np.float32)
    env = PAMPositionVectorEnv(num_envs=n, **kwargs)
    env.reset(seed=seed)
    trace = vector_trace(env, actions)  # two autoresets on the way
    for i in range(n):
        scalar = PAMPositionEnv(**kwargs)
        scalar.reset(seed=seed + i)
        np.testing.assert_array_equal(scalar_trace(scalar, actions[:, i]), trace[:, i], err_msg=f"member {i}")


# ------------------------------------------------------------- velocity filter
def test_velocity_filter_is_the_documented_low_pass_of_the_measured_position():
    tau, dt = 0.004, 1e-3
    env = PAMPositionEnv(sensing=Sensing(position_noise=1e-5), velocity_filter=tau)
    obs, _ = env.reset(seed=0)
    positions, velocities = [OBSERVATION.si(obs, "position")], [OBSERVATION.si(obs, "velocity")]
    for a in np.repeat(np.random.default_rng(1).uniform(-6.28, 6.28, 40), 20):
        obs = env.step(np.array([a]))[0]
        positions.append(OBSERVATION.si(obs, "position"))
        velocities.append(OBSERVATION.si(obs, "velocity"))

    def low_pass(alpha):
        v = [0.0]  # at reset: no motion yet
        for k in range(1, len(positions)):
            v.append(alpha * v[-1] + (1.0 - alpha) * (positions[k] - positions[k - 1]) / dt)
        return np.array(v)

    # The observed positions are float32: up to 3e-9 m off, 6e-6 m/s in a difference over 1 ms
    # (the filter's gain is 1).
    np.testing.assert_allclose(velocities, low_pass(tau / (tau + dt)), rtol=0, atol=6e-6)
    assert np.abs(velocities - low_pass(math.exp(-dt / tau))).max() > 1e-3  # another filter is told apart
    assert np.abs(velocities).max() > 0.1


# ----------------------------------------------------------- pressure exponents
EXPONENTS = [dict(inflow_exponent=1.0, outflow_exponent=1.2, volume_exponent=1.1),
             dict(inflow_exponent=1.4, outflow_exponent=1.0, volume_exponent=1.3),
             dict(inflow_exponent=1.2, outflow_exponent=1.4, volume_exponent=1.0)]


def _pressures(params, start, action, steps):
    env = PAMPositionEnv(params=params, reference="constant", episode_seconds=10.0)
    _, info = env.reset(seed=0, options={"state": start})
    out = [(info["x"], info["v"], info["p"], info["contact"])]
    for _ in range(steps):
        info = env.step(np.array([action]))[4]
        out.append((info["x"], info["v"], info["p"], info["contact"]))
    return np.array(out)


def _geometry(params, x):
    """Volume [m^3] of the muscle at contraction x, and the choked orifice constant [s/m]
    (docs/model.md: V = L (b^2 - L^2) / (4 pi n^2),
    mdot = C_f A P_u sqrt(g / (R T) (2 / (g + 1))^((g + 1) / (g - 1))))."""
    length = params.rest_length - x
    volume = length * (params.thread_length**2 - length**2) / (4.0 * math.pi * params.turns**2)
    g, rt = params.gamma, params.gas_constant * params.temperature
    return volume, params.discharge_coefficient * math.sqrt(g / rt * (2.0 / (g + 1.0)) ** ((g + 1.0) / (g - 1.0)))


@pytest.mark.parametrize("exponents", EXPONENTS)
def test_valve_closed_at_a_stop_nothing_changes(exponents):
    params = PAMParams(**exponents)
    for start in [(0.0, 0.0, params.atmospheric_pressure), (params.stroke, 0.0, 2.0e5)]:
        trace = _pressures(params, start, 0.0, 300)
        assert np.all(trace == trace[0]), start  # dP/dt = (R T a mdot - a_V P A v) / V = 0 with mdot = v = 0


def test_filling_at_a_stop_scales_with_the_inflow_exponent_only():
    """At the upper stop (x frozen, v = 0) with choked inflow, dP/dt = R T a_in mdot / V is
    constant, so the rise is linear in time and in a_in: 1 vs 1.4 gives 1/1.4 of the rise."""
    base = PAMParams()
    x, p0, opening = base.stroke, 1.5e5, 5.0  # mm^2; the pressure stays below the choked limit 0.528 Ps
    volume, k = _geometry(base, x)
    rises = {}
    for a_in in (1.0, 1.4):
        trace = _pressures(PAMParams(inflow_exponent=a_in, outflow_exponent=1.2, volume_exponent=1.1),
                           (x, 0.0, p0), opening, 500)
        assert np.all(trace[:, 3] == 1) and trace[-1, 2] < base.critical_ratio * base.supply_pressure
        rate = base.gas_constant * base.temperature * a_in * k * opening * 1e-6 * base.supply_pressure / volume
        np.testing.assert_allclose(trace[:, 2] - p0, rate * 1e-3 * np.arange(501), rtol=1e-10, atol=1e-7)
        rises[a_in] = trace[-1, 2] - p0
        for other in (dict(outflow_exponent=1.0, volume_exponent=1.4), dict(outflow_exponent=1.4)):
            same = _pressures(PAMParams(inflow_exponent=a_in, **other), (x, 0.0, p0), opening, 500)
            np.testing.assert_array_equal(same, trace)  # a_out, a_V play no part in filling at a stop
    assert rises[1.0] / rises[1.4] == pytest.approx(1.0 / 1.4, rel=1e-12)


def test_venting_at_a_stop_decays_with_the_outflow_exponent_only():
    """At the upper stop with choked outflow mdot = -k A P: P = P0 exp(-R T a_out k A t / V)."""
    base = PAMParams()
    x, p0, opening = base.stroke, 3.0e5, -5.0
    volume, k = _geometry(base, x)
    t = 1e-3 * np.arange(1001)
    for a_out in (1.0, 1.2):
        trace = _pressures(PAMParams(inflow_exponent=1.1, outflow_exponent=a_out), (x, 0.0, p0), opening, 1000)
        assert np.all(trace[:, 3] == 1) and trace[-1, 2] > base.atmospheric_pressure / base.critical_ratio
        rate = base.gas_constant * base.temperature * a_out * k * 5.0e-6 / volume
        np.testing.assert_allclose(trace[:, 2], p0 * np.exp(-rate * t), rtol=1e-11)
        same = _pressures(PAMParams(inflow_exponent=1.4, outflow_exponent=a_out, volume_exponent=1.0),
                          (x, 0.0, p0), opening, 1000)
        np.testing.assert_array_equal(same, trace)


@pytest.mark.parametrize("exponents", EXPONENTS)
def test_closed_valve_motion_keeps_p_v_to_the_volume_exponent(exponents):
    """Valve closed, mass moving: dP/dt = -a_V P (dV/dt) / V, so P V^a_V stays constant."""
    params = PAMParams(**exponents)
    trace = _pressures(params, (0.05, 0.0, params.holding_pressure(0.05) + 2.0e4), 0.0, 2000)
    assert trace[:, 0].max() - trace[:, 0].min() > 0.03  # it oscillates over 30 mm
    volume = _geometry(params, trace[:, 0])[0]
    invariant = trace[:, 2] * volume ** params.volume_exponent
    np.testing.assert_allclose(invariant, invariant[0], rtol=3e-9)  # RK4 at 1 ms: 7e-10
    wrong = trace[:, 2] * volume ** (2.4 - params.volume_exponent)
    assert np.abs(wrong / wrong[0] - 1.0).max() > 1e-3


# --------------------------------------------------------------- the interface
INTERFACE_CASES = {
    "scalar": lambda: PAMPositionEnv(params=PAMParams(stroke=0.08, max_valve_area=5e-6), dt=2e-3,
                                     episode_seconds=0.5),
    "gym.make": lambda: gym.make("PAMPosition-v0", params=PAMParams(stroke=0.08, max_valve_area=5e-6), dt=2e-3,
                                 episode_seconds=0.5),
    "vector": lambda: PAMPositionVectorEnv(num_envs=2, params=[PAMParams(stroke=0.08, max_valve_area=5e-6),
                                                               PAMParams(mass=4.0)], dt=2e-3, episode_seconds=0.5),
}


@pytest.mark.parametrize("kind", INTERFACE_CASES)
def test_info_keys_and_the_pam_interface(kind):
    env = INTERFACE_CASES[kind]()
    vector = kind == "vector"
    n = 2 if vector else 1
    base = pam_interface(env)
    assert base is env.unwrapped and isinstance(base, PAMEnvironment)
    assert all(hasattr(base, name) for name in INTERFACE_ATTRIBUTES)
    assert (base.dt, base.episode_steps, base.num_members, base.has_true_state) == (2e-3, 250, n, True)
    assert base.observation_layout is OBSERVATION and base.observation_names == OBSERVATION.names
    strokes, limits = np.array([0.08, 0.1][:n]), np.array([5.0, 6.28][:n])
    if vector:
        np.testing.assert_array_equal(base.stroke, strokes)
        np.testing.assert_allclose(base.valve_limit, limits, rtol=1e-15)
    else:
        assert type(base.stroke) is float and base.stroke == 0.08
        assert type(base.valve_limit) is float and base.valve_limit == pytest.approx(5.0, rel=1e-15)

    sines = [Sine(amplitude=0.02, frequency=0.5, offset=0.03), Sine(amplitude=0.01, frequency=1.0, offset=0.05)]
    options = {"per_env": [{"reference": s} for s in sines]} if vector else {"reference": sines[0]}
    _, info = env.reset(seed=0, options=options)
    references = base.current_references()
    assert isinstance(references, tuple) and len(references) == n
    assert all(r is s and isinstance(r, Reference) for r, s in zip(references, sines))
    description = base.describe()
    assert json.loads(json.dumps(description)) == description
    params = [PAMParams(stroke=0.08, max_valve_area=5e-6).to_dict(), PAMParams(mass=4.0).to_dict()]
    assert description["dt"] == 2e-3 and description["params"] == (params if vector else params[0])

    action = np.array([[8.0], [-3.0]]) if vector else np.array([8.0])
    for _ in range(1, 4):
        _, _, _, _, info = env.step(action)
    assert set(info) >= set(INFO_KEYS) | {"contact"}
    expected = {"t": 3 * 2e-3, "action_applied": np.clip(action.reshape(n), -limits, limits), "disturbance": 0.0,
                "reference": [s.evaluate(3 * 2e-3)[0] for s in sines[:n]]}
    state = base.sim.state[:, :3]
    for key, column in (("x", 0), ("v", 1), ("p", 2)):
        expected[key] = state[:, column]
    for key in INFO_KEYS:
        value = info[key]
        if vector:
            assert isinstance(value, np.ndarray) and value.shape == (n,), key
            assert info["_" + key].all()
        else:
            assert type(value) is float, key
        np.testing.assert_allclose(np.ravel(value), np.broadcast_to(expected[key], (n,)), rtol=1e-12, err_msg=key)
    assert np.array_equal(np.ravel(info["contact"]), base.sim.contact)


# ------------------------------------------------------------------ dead-band compensation
def test_deadband_jump_inverts_the_valve_dead_band():
    """valve_opening(deadband_jump(a)) = a on the whole range, 0 stays 0, and the smallest
    opening asked for is commanded at the band's edge on its own side."""
    from pam_gym.physics.valve import deadband_jump, valve_opening

    area, band = BENCH.max_valve_area, BENCH.valve_deadband * BENCH.max_valve_area
    for a in np.linspace(-area, area, 201):
        command = deadband_jump(a, band, area)
        assert valve_opening(command, band, area) == pytest.approx(a, abs=1e-15 * area)
        assert abs(command) >= band or a == 0.0
    assert deadband_jump(0.0, band, area) == 0.0
    assert deadband_jump(1e-15, band, area) == pytest.approx(band) and deadband_jump(-1e-15, band, area) < -band
    assert deadband_jump(area, band, area) == pytest.approx(area)  # the full opening stays the full command
    assert deadband_jump(2e-6, 0.0, area) == 2e-6  # no band, nothing to jump


def test_compensated_dead_band_moves_the_plant_as_one_without_a_dead_band():
    """Without the spool lag, the compensated valve is the valve with no dead band: the true
    trajectories under the same actions agree to rounding; uncompensated they differ by mm."""
    no_lag = dict(valve_time_constant=0.0)
    actions = 1.5 * np.sin(np.arange(3000) * 2e-3)[:, None] + 0.4  # crosses zero both ways

    def trajectory(deadband, compensate):
        env = PAMPositionEnv(params=BENCH.replace(valve_deadband=deadband, **no_lag), reference="constant",
                             episode_seconds=3.0, compensate_deadband=compensate, sensing=LOOP.replace(
                                 position_noise=0.0, pressure_noise=0.0))
        env.reset(seed=0)
        out = [env.step(a)[4]["x"] for a in actions]
        assert env.describe()["compensate_deadband"] is compensate and env.compensate_deadband is compensate
        return np.array(out), env.sim.command[0], env.sim.applied[0]

    ideal, _, _ = trajectory(0.0, False)
    compensated, command, applied = trajectory(0.08, True)
    raw, _, _ = trajectory(0.08, False)
    assert np.abs(compensated - ideal).max() < 1e-12
    assert np.abs(raw - ideal).max() > 5e-3
    # the applied action stays what the policy asked for; the valve gets it past the band
    delayed = float(actions[-1 - LOOP.command_delay_periods, 0])
    assert applied == pytest.approx(float(actions[-1, 0]))
    assert command == pytest.approx(math.copysign(1e-6 * (0.08 * 6.28 + abs(delayed) * 0.92), delayed), rel=1e-12)


def test_compensation_is_the_same_in_the_vector_env_and_the_harness():
    """The option reaches every member of the vector env, and the harness's Scenario carries it
    (batched or one env a scenario, the same numbers)."""
    from pam_gym.evaluation import Scenario, run_scenarios
    from controllers import PID

    vec = PAMPositionVectorEnv(num_envs=2, params=BENCH, sensing=LOOP, reference="constant", episode_seconds=0.1,
                               compensate_deadband=True)
    assert vec.compensate_deadband is True
    vec.reset(seed=0)
    vec.step(np.array([[1e-6], [-1e-6]]))
    assert np.allclose(vec.sim.fifo[:, vec.sim.head], [0.08 * 6.28e-6, -0.08 * 6.28e-6], rtol=1e-6)
    scenarios = [Scenario(f"sine {c}", "sine", BENCH, duration=2.0, compensate_deadband=c, sensing=LOOP)
                 for c in (False, True)]
    batched = run_scenarios(PID(2.0, 6.0, 0.1), scenarios)[1]
    single = run_scenarios(PID(2.0, 6.0, 0.1), scenarios, batch=False)[1]
    for s in scenarios:
        assert batched[s.name].metrics["iae"] == single[s.name].metrics["iae"]
        assert batched[s.name].recording.metadata["scenario"]["compensate_deadband"] is s.compensate_deadband
    assert batched["sine True"].metrics["iae"] != batched["sine False"].metrics["iae"]


@pytest.mark.parametrize("bad", ["yes", 1, None])
def test_compensate_deadband_must_be_a_bool(bad):
    with pytest.raises(TypeError, match="compensate_deadband = .* must be True or False"):
        PAMPositionEnv(params=BENCH, compensate_deadband=bad)
