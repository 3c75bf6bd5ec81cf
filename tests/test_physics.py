"""The plant core against an independent tight solver, docs/model.md's reference figures and invariants."""

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pam_gym  # noqa: F401
from pam_gym import PAMParams
from pam_gym.task import OBSERVATION, Sensing
from pam_gym.physics.plant import PlantBatch, advance, advance_parallel
from pam_gym.signals.disturbances import StepForce
from pam_gym.signals.references import Trapezoid
from reference_solver import ReferencePlant

A_MAX = 6.28e-6
PRESETS = {"default": PAMParams(), "paper": PAMParams.paper()}


def run_plant(params, commands, dt=1e-3, x0=0.0, v0=0.0, p0=None, physics_dt=None, forces=None):
    """States after each period of the bare core, the commands [m^2] and the external forces [N] (None:
    none) held over each."""
    plant = PlantBatch(params, 1, physics_dt or dt)
    plant.reset(0, x0, v0, params.atmospheric_pressure if p0 is None else p0)
    out = np.empty((len(commands), 5))
    u = np.zeros(1)
    for k, c in enumerate(commands):
        u[0] = c
        plant.step(u, dt, force=None if forces is None else forces[k])
        out[k] = plant.state[0]
    return out


def piecewise_commands(seed, seconds=5.0, dt=1e-3, hold=0.1):
    rng = np.random.default_rng(seed)
    n_hold = round(hold / dt)
    levels = rng.uniform(-A_MAX, A_MAX, math.ceil(seconds / hold))
    cmds = np.repeat(levels, n_hold)[: round(seconds / dt)]
    cmds[: round(0.7 / dt)] = A_MAX  # fill to the upper stop first
    return cmds


def max_errors(ours, truth):
    """(max |dx| [m], max |dP| [Pa]) of (T, >=3) state records against the solver's."""
    return float(np.max(np.abs(ours[:, 0] - truth[:, 0]))), float(np.max(np.abs(ours[:, 2] - truth[:, 2])))


def assert_matches(ours, truth, tol_x, tol_p):
    dx, dp = max_errors(ours, truth)
    assert dx < tol_x, f"position error {dx:.3e} m (tolerance {tol_x:.1e} m)"
    assert dp < tol_p, f"pressure error {dp:.3e} Pa (tolerance {tol_p:.1e} Pa)"
    return dx, dp


# ------------------------------------------------------------ against the solver
# Every tolerance below is about 5 times the largest error measured against the solver
# (tests/reference_solver.py, DOP853 at rtol 1e-12, itself converged to < 1e-10 m and
# < 1e-4 Pa on these runs) at the 1 ms RK4 step; `python benchmarks/plant_accuracy.py`
# prints each measured value next to its tolerance. The errors are the core's: they
# fall 16-fold per halving of the step where the flow law is smooth.

# The free-motion closed loop: a PD on the environment's measured observation
# follows this trapezoid over 10-80 mm (rise 0.8 s, fall 3.5 s: about the venting
# limit), so the mass moves through the stroke instead of resting on a stop.
FREE_MOTION_REFERENCE = Trapezoid(low=0.010, high=0.080, rise_time=0.8, high_dwell=0.5, fall_time=3.5,
                                  low_dwell=0.2)
FREE_MOTION_SECONDS = 5.0
FREE_MARGIN = 1e-3  # [m]: a sample counts as free motion this far from both stops

# name: (params, command delay [control periods], tol_x [m], tol_p [Pa]) with the measured maxima (1 ms step, 5 s)
FREE_MOTION_CASES = {
    # measured 3.9e-10 m, 3.8e-4 Pa
    "default": (PAMParams(), 0, 2e-9, 2e-3),
    # measured 3.7e-7 m, 0.18 Pa: the undamped model rings and, venting near Patm,
    # crosses the singular point of the flow law (sqrt(|P - Patm|)) again and again
    "paper": (PAMParams.paper(), 0, 2e-6, 1.0),
    # bench without its sensor noise (the solver has none): spool lag, dead band,
    # Coulomb friction and one period of command delay. Measured 2.4e-7 m, 0.25 Pa
    "bench_without_noise": (PAMParams.bench(), 1, 1.2e-6, 1.2),
    # unequal exponents: adiabatic filling, isothermal venting, polytropic volume term.
    # Measured 3.3e-10 m, 2.7e-4 Pa
    "unequal_exponents": (PAMParams(inflow_exponent=1.4, outflow_exponent=1.0, volume_exponent=1.2), 0, 2e-9,
                          2e-3),
}


def pd_closed_loop(params, delay_periods=0, seconds=FREE_MOTION_SECONDS, reference=FREE_MOTION_REFERENCE,
                   disturbance=None):
    """A PD loop on the environment's observation (its command delayed by ``delay_periods``, no sensor
    noise; the env's ``disturbance``): (applied commands [m^2], true x [m], true P [Pa])."""
    env = gym.make("PAMPosition-v0", params=params, reference=reference, episode_seconds=seconds,
                   sensing=Sensing(command_delay_periods=delay_periods), disturbance=disturbance)
    obs, _ = env.reset(seed=0)
    ie, iv = OBSERVATION.index("error"), OBSERVATION.index("velocity")
    applied, xs, ps = [], [], []
    truncated = False
    while not truncated:
        e_mm, v_mm = obs[ie] * 10.0, obs[iv] * 100.0
        obs, _, _, truncated, info = env.step(np.array([3.0 * e_mm - 0.05 * v_mm], dtype=np.float32))
        applied.append(info["action_applied"])
        xs.append(info["x"])
        ps.append(info["p"])
    return np.array(applied) * 1e-6, np.array(xs), np.array(ps)


def free_motion_coverage(x, stroke):
    """(fraction of samples at least FREE_MARGIN from both stops, range of x as a fraction of the stroke)."""
    free = np.mean((x > FREE_MARGIN) & (x < stroke - FREE_MARGIN))
    return float(free), float(np.ptp(x) / stroke)


@pytest.mark.parametrize("case", list(FREE_MOTION_CASES))
def test_free_motion_across_the_stroke_matches_tight_solver(case):
    """In free motion through the stroke (a PD closed loop on the measured observation,
    its applied commands replayed into the solver, which applies the command delay
    itself) position and pressure equal the tight solution within about 5 times the
    core's measured RK4 error. Replayed without the bench's one period of delay the
    position differs by 2e-4 m, so the delay line is checked too."""
    params, delay, tol_x, tol_p = FREE_MOTION_CASES[case]
    cmds, xs, ps = pd_closed_loop(params, delay)
    free, span = free_motion_coverage(xs, params.stroke)
    assert free > 0.7 and span > 0.6, f"only {free:.0%} of samples free, range {span:.0%} of the stroke"
    truth = ReferencePlant(params, delay).simulate(cmds, 1e-3)
    assert_matches(np.column_stack([xs, np.zeros_like(xs), ps]), truth, tol_x, tol_p)


# Stop contacts: open-loop piecewise commands fill the muscle to the upper stop and
# rest there; the descent test lands on the lower stop and lifts off again.
# measured (seeds 0 and 1): default 2.6e-10 m, 3.3e-4 Pa; paper 1.9e-9 m, 9.4e-4 Pa
STOP_TOLERANCES = {"default": (2e-9, 2e-3), "paper": (1e-8, 5e-3)}


@pytest.mark.parametrize("preset", ["default", "paper"])
@pytest.mark.parametrize("seed", [0, 1])
def test_open_loop_matches_tight_solver_with_stop_contacts(preset, seed):
    """Upper-stop contacts and lift-offs located inside the step: the core equals the solver."""
    params = PRESETS[preset]
    cmds = piecewise_commands(seed)
    ours = run_plant(params, cmds)
    truth = ReferencePlant(params).simulate(cmds, 1e-3)
    assert_matches(ours, truth, *STOP_TOLERANCES[preset])
    assert np.any(ours[:, 0] == params.stroke)  # the run did rest on the upper stop


# measured: default 1.3e-10 m, 1.6e-4 Pa; paper 3.8e-9 m, 3.2e-3 Pa
DESCENT_TOLERANCES = {"default": (7e-10, 8e-4), "paper": (2e-8, 1.6e-2)}
DESCENT_START = 0.004  # [m], at rest with the holding pressure
DESCENT_COMMANDS = np.concatenate([np.full(800, -A_MAX), np.full(300, 0.0), np.full(400, 3e-6), np.full(1500, -2e-6)])


@pytest.mark.parametrize("preset", ["default", "paper"])
def test_descent_onto_lower_stop_and_lift_off_match_solver(preset):
    """Landing on the lower stop, resting while the pressure builds, and lifting off."""
    params = PRESETS[preset]
    cmds, x0 = DESCENT_COMMANDS, DESCENT_START
    ours = run_plant(params, cmds, x0=x0, p0=params.holding_pressure(x0))
    truth = ReferencePlant(params).simulate(cmds, 1e-3, x0=x0, p0=params.holding_pressure(x0))
    assert_matches(ours, truth, *DESCENT_TOLERANCES[preset])
    assert np.any(ours[:, 0] == 0.0)
    assert np.any(ours[1200:, 0] > 0.0)  # and left it again


# stiffer friction, a slower spool and a smaller dead band than the bench, open loop;
# measured 1.25e-8 m, 1.6e-2 Pa
EXTENSIONS_TOLERANCE = (6e-8, 0.08)
EXTENSIONS = PAMParams(damping=150.0, coulomb_friction=10.0, valve_time_constant=0.003, valve_deadband=0.04)


def test_extensions_match_tight_solver():
    """Viscous and Coulomb friction, spool lag and dead band on piecewise commands."""
    params = EXTENSIONS
    cmds = piecewise_commands(3)
    ours = run_plant(params, cmds)
    truth = ReferencePlant(params).simulate(cmds, 1e-3)
    assert_matches(ours, truth, *EXTENSIONS_TOLERANCE)


# ------------------------------------------------------------ external forces
# A force on the mass enters the force balance where the weight does: held over each control
# period from its start, it is checked against the solver at the tolerances of the runs without.
# The free-motion PD loop for 2.5 s, pushed down by 20 N from 0.6 s (rising) and pulled up by 50 N
# more from 1.6 s (descending); measured 3.9e-10 m, 3.8e-4 Pa (as without the forces)
FORCE_STEPS = ((0.6, -20.0), (1.6, 50.0))  # (time [s], force [N])
FORCE_SECONDS = 2.5


def step_force_loop(params, delay):
    """The PD loop under the env's StepForces of FORCE_STEPS: (commands [m^2], x [m], P [Pa], the forces
    [N] held over each period from their definition, for the solver)."""
    cmds, xs, ps = pd_closed_loop(params, delay, seconds=FORCE_SECONDS,
                                  disturbance=sum(StepForce(t, f) for t, f in FORCE_STEPS))
    t = np.arange(len(cmds)) * 1e-3  # each period's start
    return cmds, xs, ps, sum(np.where(t >= time, force, 0.0) for time, force in FORCE_STEPS)


def test_step_forces_in_free_motion_match_tight_solver():
    """The env's StepForces (FORCE_STEPS) on the free-motion PD loop of the default plant: the solver,
    given the forces from their definition, agrees to the tolerance of the run without them."""
    params, delay, tol_x, tol_p = FREE_MOTION_CASES["default"]
    cmds, xs, ps, forces = step_force_loop(params, delay)
    free, span = free_motion_coverage(xs, params.stroke)
    assert free > 0.7 and span > 0.6, f"only {free:.0%} of samples free, range {span:.0%} of the stroke"
    ours = np.column_stack([xs, np.zeros_like(xs), ps])
    assert_matches(ours, ReferencePlant(params, delay).simulate(cmds, 1e-3, forces=forces), tol_x, tol_p)
    # the forces matter: the loop without them runs far from this one
    assert np.max(np.abs(pd_closed_loop(params, delay, seconds=FORCE_SECONDS)[1] - xs)) > 1e4 * tol_x


# Valve closed at Patm: 15 N more than the weight lifts the mass off the lower stop at 0.1 s; released at
# 0.4 s it falls back and rests; then the muscle fills and vents against 30 N pushing down. Measured on
# the default plant 1.7e-10 m, 2.3e-4 Pa: held to the descent test's tolerances
LIFT_COMMANDS = np.concatenate([np.zeros(800), np.full(300, 3e-6), np.full(500, -2e-6)])


def lift_forces(params):
    """The external forces [N] of each period of LIFT_COMMANDS."""
    forces = np.zeros(LIFT_COMMANDS.size)
    forces[100:400] = params.mass * params.gravity + 15.0
    forces[1100:] = -30.0
    return forces


def test_lifting_force_lifts_off_the_lower_stop_matches_solver():
    """The contact logic sees the force as it sees the weight (LIFT_COMMANDS, lift_forces)."""
    params = PRESETS["default"]
    forces = lift_forces(params)
    ours = run_plant(params, LIFT_COMMANDS, forces=forces)
    truth = ReferencePlant(params).simulate(LIFT_COMMANDS, 1e-3, forces=forces)
    assert_matches(ours, truth, *DESCENT_TOLERANCES["default"])
    assert np.all(ours[:100, 0] == 0.0) and np.any(ours[100:400, 0] > 1e-3)  # lifted off by the force alone
    assert np.any(ours[400:800, 0] == 0.0)  # and set down again


def test_a_force_of_m_g_cancels_gravity():
    """Analytic checks on the undamped printed model with the valve closed: a lifting force of exactly
    M g holds the mass at rest anywhere in the stroke (at Patm the muscle pulls nothing); M g + 10 N
    lifts it off the lower stop at 10 N / M, against the air spring the rise compresses (the linear
    solution x = a / w^2 (1 - cos w t), w^2 = a_V Patm A^2 / (M V) at x = 0, the solver's A and V)."""
    params = PAMParams.paper()
    weight = params.mass * params.gravity
    closed = np.zeros(200)
    held = run_plant(params, closed, x0=0.05, forces=np.full(200, weight))
    assert np.all(held[:, 0] == 0.05) and np.all(held[:, 1] == 0.0)
    assert run_plant(params, closed, x0=0.05)[-1, 0] < 0.05 - 5e-4  # without it the mass falls
    lifted = run_plant(params, closed[:5], forces=np.full(5, weight + 10.0))
    solver = ReferencePlant(params)
    w2 = params.exponents[2] * params.atmospheric_pressure * solver.area(0.0) ** 2 / (params.mass * solver.volume(0.0))
    t = np.arange(1, 6) * 1e-3
    # measured 1.4e-6 relative after 5 ms (the linearisation's own error; 0.5 a t^2 is 1e-3 off)
    np.testing.assert_allclose(lifted[:, 0], 10.0 / params.mass / w2 * (1.0 - np.cos(np.sqrt(w2) * t)), rtol=1e-5)


SUBSTEP_TOLERANCE = 1e-8  # [m] with 1 ms sub-steps; measured 1.9e-9 m (5 ms steps: 1.2e-6 m)


def test_sub_stepping_converges_to_solver():
    """Five 1 ms sub-steps per 5 ms control period: the error drops to that of the 1 ms step."""
    params = PAMParams.paper()
    cmds = piecewise_commands(4, dt=5e-3)
    truth = ReferencePlant(params).simulate(cmds, 5e-3)
    coarse = run_plant(params, cmds, dt=5e-3)
    fine = run_plant(params, cmds, dt=5e-3, physics_dt=1e-3)
    err_coarse = np.max(np.abs(coarse[:, 0] - truth[:, 0]))
    err_fine = np.max(np.abs(fine[:, 0] - truth[:, 0]))
    assert err_fine < SUBSTEP_TOLERANCE and err_coarse > 100 * err_fine


# ------------------------------------------------------------ reference figures
def test_full_opening_from_rest_reference_times():
    params = PAMParams.paper()
    dt = 1e-4
    plant = PlantBatch(params, 1, dt)
    u = np.array([A_MAX])
    t, lift_off, x50, top, released = 0.0, None, None, None, None
    while top is None and t < 1.0:
        plant.step(u, dt)
        t += dt
        x = plant.state[0, 0]
        if released is None and plant.contact[0] == 0:
            released = t
        if lift_off is None and x > 1e-6:
            lift_off = t
        if x50 is None and x >= 0.05:
            x50 = t
        if plant.contact[0] == 1:
            top = t
    # analytic lift-off: choked filling at constant volume up to the holding pressure
    g, rt = params.gamma, params.gas_constant * params.temperature
    psi = (params.discharge_coefficient * math.sqrt(g / rt * (2 / (g + 1)) ** ((g + 1) / (g - 1)))
           * params.supply_pressure)
    dp_dt = rt * g * A_MAX * psi / params.volume(0.0)
    t_release = (params.holding_pressure(0.0) - params.atmospheric_pressure) / dp_dt
    assert released == pytest.approx(t_release, abs=2 * dt)
    # x > 1 um about 2 ms after the release (docs/model.md: 18.9 ms)
    assert lift_off == pytest.approx(0.021, abs=0.0015)
    assert x50 == pytest.approx(0.26, abs=0.01)
    assert top == pytest.approx(0.56, abs=0.01)


def linear_frequency(params, x):
    """Small-signal natural frequency [Hz] at x with the valve closed (adiabatic)."""
    g = params.gamma
    length = params.rest_length - x
    k_geo = 4 * math.pi * params.turns**2
    area, darea = params.effective_area(x), -6 * length / k_geo
    p = params.holding_pressure(x)
    stiffness = -darea * (p - params.atmospheric_pressure) + g * p * area**2 / params.volume(x)
    return math.sqrt(stiffness / params.mass) / (2 * math.pi)


@pytest.mark.parametrize("x, hz", [(0.0, 9.0), (0.05, 4.7), (0.09, 3.4)])
def test_natural_frequency_reference_figures(x, hz):
    assert linear_frequency(PAMParams.paper(), x) == pytest.approx(hz, abs=0.06)


@pytest.mark.parametrize("x", [0.05, 0.09])
def test_simulated_free_oscillation_has_linear_frequency(x):
    params = PAMParams.paper()
    x0 = x + 2e-4  # 0.2 mm off equilibrium, pressure of the equilibrium at x (same air mass)
    p0 = params.holding_pressure(x) * (params.volume(x) / params.volume(x0)) ** params.gamma
    out = run_plant(params, np.zeros(3000), x0=x0, p0=p0)
    dev = out[:, 0] - np.mean(out[:, 0])
    ups = np.flatnonzero((dev[:-1] < 0) & (dev[1:] >= 0))
    period = np.mean(np.diff(ups)) * 1e-3
    assert 1 / period == pytest.approx(linear_frequency(params, x), rel=0.01)


def test_venting_is_about_eleven_times_slower_than_filling():
    params = PAMParams.paper()
    x0 = 0.05
    p0 = params.holding_pressure(x0)
    up = run_plant(params, np.full(2000, A_MAX), x0=x0, p0=p0)
    down = run_plant(params, np.full(2000, -A_MAX), x0=x0, p0=p0)
    t_up = np.argmax(up[:, 0] >= 0.07) * 1e-3
    t_down = np.argmax(down[:, 0] <= 0.03) * 1e-3
    speed_down = 0.02 / t_down
    assert 0.012 <= speed_down <= 0.028  # docs/model.md: 11-29 mm/s over the stroke
    assert 5.0 < t_down / t_up < 20.0


# -------------------------------------------------------------------- invariants
def energy(params, out):
    x, v, p = out[:, 0], out[:, 1], out[:, 2]
    vol = params.volume(x)
    return (0.5 * params.mass * v**2 + params.mass * params.gravity * x
            + p * vol / (params.gamma - 1) + params.atmospheric_pressure * vol)


@settings(max_examples=10, deadline=None)
# pressure factor 1 is the equilibrium itself, where nothing moves: keep away from it
@given(x0=st.floats(0.02, 0.08), pressure_factor=st.one_of(st.floats(0.8, 0.95), st.floats(1.05, 1.5)))
def test_closed_valve_conserves_energy_on_printed_model(x0, pressure_factor):
    params = PAMParams.paper()
    p0 = params.atmospheric_pressure + pressure_factor * (params.holding_pressure(x0) - params.atmospheric_pressure)
    out = run_plant(params, np.zeros(5000), x0=x0, p0=p0)
    assert np.all((out[:, 0] > 0) & (out[:, 0] < params.stroke))  # stays off the stops
    e = energy(params, out)
    assert np.max(np.abs(e - e[0])) / e[0] < 1e-9
    swing = np.ptp(out[:, 0])
    assert swing > 0.5 * abs(out[0, 0] - x0) or swing > 1e-5  # it oscillates: nothing damps it


def test_closed_valve_adiabatic_invariant():
    params = PAMParams()
    out = run_plant(params, np.zeros(3000), x0=0.04, p0=1.3e5)
    invariant = out[:, 2] * params.volume(out[:, 0]) ** params.gamma
    assert np.max(np.abs(invariant / invariant[0] - 1)) < 1e-8


@pytest.mark.parametrize("seed", [0, 5])
def test_air_mass_balance_isothermal(seed):
    """With isothermal exponents the air mass is P V / (R T): its change equals the integrated valve flow."""
    params = PAMParams(inflow_exponent=1.0, outflow_exponent=1.0, volume_exponent=1.0)
    out = run_plant(params, piecewise_commands(seed))
    rt = params.gas_constant * params.temperature
    mass = out[:, 2] * params.volume(out[:, 0]) / rt
    mass0 = params.atmospheric_pressure * params.volume(0.0) / rt
    np.testing.assert_allclose(mass - mass0, out[:, 4], rtol=0, atol=1e-8 * np.max(mass))


# of the largest value; measured: 1.7e-12 on the piecewise commands (mostly resting on the
# upper stop), 8.2e-11 in the free-motion closed loop (filling and venting, choked and not)
AIR_TOLERANCES = {"upper_stop": 1e-11, "free_motion": 4e-10}


@pytest.mark.parametrize("commands", list(AIR_TOLERANCES))
def test_air_in_matches_solver_integral_adiabatic(commands):
    """The air taken in (the integral of the valve flow) equals the solver's, at a stop and in free motion."""
    params = PAMParams()
    cmds = piecewise_commands(7) if commands == "upper_stop" else pd_closed_loop(params)[0]
    ours = run_plant(params, cmds)
    truth = ReferencePlant(params).simulate(cmds, 1e-3)
    tol = AIR_TOLERANCES[commands] * np.max(np.abs(truth[:, 4]))
    np.testing.assert_allclose(ours[:, 4], truth[:, 4], rtol=0, atol=tol)


def test_pressure_stays_physical_without_clipping():
    """Hard bang-bang commands: P stays in [~0.9 Patm, Ps] by itself (reverse flow included)."""
    params = PAMParams()
    rng = np.random.default_rng(3)
    cmds = np.repeat(rng.choice([-A_MAX, A_MAX], 200), 25)
    out = run_plant(params, cmds)
    assert out[:, 2].min() > 0.85 * params.atmospheric_pressure
    assert out[:, 2].max() <= params.supply_pressure + 1e-6
    assert np.all((out[:, 0] >= 0) & (out[:, 0] <= params.stroke))


def test_parallel_kernel_equals_serial_bit_for_bit():
    params = [PAMParams(mass=m) for m in np.linspace(3, 7, 300)]
    a, b = PlantBatch(params), PlantBatch(params)
    rng = np.random.default_rng(0)
    for _ in range(300):
        u = rng.uniform(-A_MAX, A_MAX, 300)
        advance(a.state, a.contact, a.rows, u, 1e-3, 1)
        advance_parallel(b.state, b.contact, b.rows, u, 1e-3, 1)
    assert np.array_equal(a.state, b.state) and np.array_equal(a.contact, b.contact)


def test_friction_too_stiff_for_the_step_is_refused():
    with pytest.raises(ValueError, match="physics_dt"):
        PlantBatch(PAMParams(coulomb_friction=50.0), 1, 1e-3)


def test_step_duration_must_be_whole_multiple():
    plant = PlantBatch(PAMParams(), 1, 1e-3)
    with pytest.raises(ValueError, match="whole multiple"):
        plant.step(np.zeros(1), 1.5e-3)


# ------------------------------------------------------------------ the valve command path
def test_deadband_jump_array_is_the_scalar_jump_element_by_element():
    """The SMC's batched inversion and the simulation's scalar compensation are one map, bit for
    bit, and both are the docstring's s = sign(a) (d + |a| (A - d) / A), 0 at 0."""
    from pam_gym.physics.valve import deadband_jump, deadband_jump_array

    d = 0.08 * A_MAX
    a = np.concatenate([np.random.default_rng(0).uniform(-A_MAX, A_MAX, 1000), [0.0, A_MAX, -A_MAX, 1e-12]])
    batched = deadband_jump_array(a, d, A_MAX)
    assert np.array_equal(batched, [deadband_jump(x, d, A_MAX) for x in a])
    written_out = np.where(a != 0.0, np.sign(a) * (d + np.abs(a) * (A_MAX - d) / A_MAX), 0.0)
    np.testing.assert_allclose(batched, written_out, rtol=1e-15, atol=0.0)
    assert np.array_equal(deadband_jump_array(a, 0.0, A_MAX), a)  # no band: nothing to jump


@pytest.mark.parametrize("polarity", [1, -1])
def test_command_voltage_jumps_each_side_of_its_dead_band(polarity):
    """Volts for a fraction f of the full opening, written out: neutral + polarity (band + |f|
    (full - band)) on the side of f; linear without compensation; travel() is the inverse,
    0 inside the band."""
    from pam_gym.physics.valve import CommandVoltage

    cv = CommandVoltage(neutral=5.05, polarity=polarity, band_fill=0.3, band_vent=0.55, full_scale=5.0)
    for f in np.linspace(-1.0, 1.0, 41):
        band = 0.3 if f > 0 else 0.55
        expected = 5.05 + polarity * np.sign(f) * (band + abs(f) * (5.0 - band)) if f != 0.0 else 5.05
        assert cv.volts(f) == pytest.approx(expected, abs=1e-12)
        assert cv.travel(cv.volts(f)) == pytest.approx(f, abs=1e-12)
        assert cv.volts(f, compensate=False) == pytest.approx(5.05 + polarity * f * 5.0, abs=1e-12)
    assert cv.travel(5.05 + polarity * 0.29) == 0.0 and cv.travel(5.05 - polarity * 0.54) == 0.0
    assert cv.travel(5.05 + polarity * 7.0) == 1.0 and cv.travel(5.05 - polarity * 7.0) == -1.0  # beyond full scale
