"""The batched plant core: N muscles advanced at once by compiled fixed-step RK4.

State of one plant (a row of ``state``, SI):

====  =====  ==================================================================
col   unit   meaning
====  =====  ==================================================================
0     m      x, contraction from rest length (0: free muscle, > 0 lifts)
1     m/s    v = dx/dt
2     Pa     P, absolute muscle pressure
3     m^2    spool position expressed as signed valve opening (follows the
             command through the first-order lag; equals it when there is none)
4     kg     air that has entered through the valve since reset (net; a
             diagnostic for air consumption and the mass-balance check)
====  =====  ==================================================================

``contact`` holds -1 while the mass rests on the lower stop, +1 on the upper
stop, 0 in free motion. At a stop x and v are frozen and only the pressure
(and spool) evolve; a contact or a lift-off inside a step is located by
re-integrating the step to the event time (regula falsi on the RK4 step
fraction), so stops add no first-order error.

The load on the mass is the row's ``LOAD`` column [N, downwards]: the weight minus the external
lifting force held over the current control period (:mod:`pam_gym.signals.disturbances`). It
enters the force balance, and so the stop contact and lift-off logic, exactly where the weight
would; :func:`pack_params` sets it to the weight, and :func:`set_load` from a force
(:meth:`PlantBatch.step` takes one too).

The kernels are compiled with numba: the plant is stepped millions of times in
tuning and training, and a step is four RK4 stages of a few dozen scalar
operations, which numpy would dispatch one by one at about a microsecond each;
compiled, one plant step takes 0.1-0.3 us (``benchmarks/env_throughput.py``
measures the environments built on it against Gymnasium's peers).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from pam_gym.physics import formulas, threads, valve
from pam_gym.physics.params import PAMParams

__all__ = ["PlantBatch", "pack_params", "set_load", "physics_step", "advance", "advance_parallel", "advance_any",
           "set_contacts", "check_step_stability"]

# Column layout of a packed parameter row (derived constants precomputed once).
(MASS, GRAVITY, SUPPLY, PATM, RT, K_CHOKED, K_SUB, CRITICAL_RATIO, INV_GAMMA, REST_LENGTH, B2, BRAID_K,
 MAX_VALVE_AREA, STROKE, DAMPING, COULOMB, COULOMB_VELOCITY, VALVE_TAU, DEADBAND, A_IN, A_OUT, A_V, INV_MASS, WEIGHT,
 RT_IN, RT_OUT, LOAD) = range(27)
N_PARAM_COLUMNS = 27
N_STATE = 5
FREE, LOWER, UPPER = 0, -1, 1
_MAX_SEGMENTS = 10  # events and kinks handled inside one physics step before giving up locating


def pack_params(params: PAMParams) -> np.ndarray:
    """Pack ``params`` into the float64 row the kernels read."""
    a_in, a_out, a_v = params.exponents
    rt = params.gas_constant * params.temperature
    b2, braid_k = formulas.braid_constants(params.thread_length, params.turns)
    k_choked, k_sub = formulas.orifice_constants(params.discharge_coefficient, params.gamma,
                                                 params.gas_constant, params.temperature)
    row = np.empty(N_PARAM_COLUMNS)
    row[MASS] = params.mass
    row[GRAVITY] = params.gravity
    row[SUPPLY] = params.supply_pressure
    row[PATM] = params.atmospheric_pressure
    row[RT] = rt
    row[K_CHOKED] = k_choked
    row[K_SUB] = k_sub
    row[CRITICAL_RATIO] = params.critical_ratio
    row[INV_GAMMA] = 1.0 / params.gamma
    row[REST_LENGTH] = params.rest_length
    row[B2] = b2
    row[BRAID_K] = braid_k
    row[MAX_VALVE_AREA] = params.max_valve_area
    row[STROKE] = params.stroke
    row[DAMPING] = params.damping
    row[COULOMB] = params.coulomb_friction
    row[COULOMB_VELOCITY] = params.coulomb_velocity
    row[VALVE_TAU] = params.valve_time_constant
    row[DEADBAND] = params.valve_deadband * params.max_valve_area
    row[A_IN] = a_in
    row[A_OUT] = a_out
    row[A_V] = a_v
    row[INV_MASS] = 1.0 / params.mass
    row[WEIGHT] = params.mass * params.gravity
    row[RT_IN] = rt * a_in
    row[RT_OUT] = rt * a_out
    row[LOAD] = row[WEIGHT]  # no external force
    return row


# Fast-math without the no-NaN/no-inf assumptions: FMA contraction and reassociation
# are worth about 15 % here; results stay deterministic and identical between the
# serial and the threaded kernel (tests/test_physics.py checks both).
_jit = numba.njit(cache=True, nogil=True, fastmath={"nsz", "arcp", "contract", "reassoc"}, error_model="numpy")
# The per-plant step functions are inlined into their loop: a call that passes arrays
# costs reference-count updates, about 20 % of an idle plant step (measured).
_jit_inline = numba.njit(cache=True, nogil=True, fastmath={"nsz", "arcp", "contract", "reassoc"},
                         error_model="numpy", inline="always")


@_jit
def _opening(spool, q):
    """Effective signed opening [m^2] of the spool position (:func:`pam_gym.physics.valve.valve_opening`)."""
    return valve.valve_opening(spool, q[DEADBAND], q[MAX_VALVE_AREA])


@_jit
def _mass_flow(p, area, q):
    """Mass flow [kg/s] into the muscle (negative: out) through signed opening ``area``."""
    return formulas.mass_flow(p, area, q[SUPPLY], q[PATM], q[K_CHOKED], q[K_SUB], q[CRITICAL_RATIO],
                              q[INV_GAMMA])


@_jit
def _derivatives(x, v, p, area, q, free):
    """(dv/dt, dP/dt, mass flow in) at a state; in contact (free=False) v is zero and x fixed."""
    length = q[REST_LENGTH] - x
    a_eff = formulas.effective_area(length, q[B2], q[BRAID_K])
    vol = formulas.volume(length, q[B2], q[BRAID_K])
    mdot = _mass_flow(p, area, q)
    flow_term = (q[RT_IN] if mdot >= 0.0 else q[RT_OUT]) * mdot
    inv_vol = 1.0 / vol
    if not free:
        return 0.0, flow_term * inv_vol, mdot
    dp = (flow_term - q[A_V] * p * a_eff * v) * inv_vol
    force = formulas.muscle_force(a_eff, p, q[PATM]) - q[LOAD] - q[DAMPING] * v
    if q[COULOMB] > 0.0:
        force -= q[COULOMB] * math.tanh(v / q[COULOMB_VELOCITY])
    return force * q[INV_MASS], dp, mdot


@_jit
def _rk4(x, v, p, s, air, u, q, h, free):
    """One classic RK4 step of length h; the spool follows its lag exactly."""
    tau = q[VALVE_TAU]
    if tau > 0.0:
        decay_half = math.exp(-0.5 * h / tau)
        s_half = u + (s - u) * decay_half
        s_end = u + (s - u) * decay_half * decay_half
    else:
        s_half = u
        s_end = u
    a0 = _opening(s if tau > 0.0 else u, q)
    a1 = _opening(s_half, q)
    a2 = _opening(s_end, q)
    k1v, k1p, m1 = _derivatives(x, v, p, a0, q, free)
    if not free:
        k2v, k2p, m2 = _derivatives(x, v, p + 0.5 * h * k1p, a1, q, free)
        k3v, k3p, m3 = _derivatives(x, v, p + 0.5 * h * k2p, a1, q, free)
        k4v, k4p, m4 = _derivatives(x, v, p + h * k3p, a2, q, free)
        return (x, 0.0, p + h / 6.0 * (k1p + 2.0 * k2p + 2.0 * k3p + k4p), s_end,
                air + h / 6.0 * (m1 + 2.0 * m2 + 2.0 * m3 + m4))
    v1 = v + 0.5 * h * k1v
    k2v, k2p, m2 = _derivatives(x + 0.5 * h * v, v1, p + 0.5 * h * k1p, a1, q, free)
    v2 = v + 0.5 * h * k2v
    k3v, k3p, m3 = _derivatives(x + 0.5 * h * v1, v2, p + 0.5 * h * k2p, a1, q, free)
    v3 = v + h * k3v
    k4v, k4p, m4 = _derivatives(x + h * v2, v3, p + h * k3p, a2, q, free)
    x_new = x + h / 6.0 * (v + 2.0 * v1 + 2.0 * v2 + v3)
    v_new = v + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    p_new = p + h / 6.0 * (k1p + 2.0 * k2p + 2.0 * k3p + k4p)
    return x_new, v_new, p_new, s_end, air + h / 6.0 * (m1 + 2.0 * m2 + 2.0 * m3 + m4)


@_jit
def _net_force(x, p, q):
    """Muscle force minus the load (weight less any lifting force) [N] at rest (v = 0) at contraction x."""
    area = formulas.effective_area(q[REST_LENGTH] - x, q[B2], q[BRAID_K])
    return formulas.muscle_force(area, p, q[PATM]) - q[LOAD]


@_jit
def _leaves_stop(contact, x, p, q):
    f = _net_force(x, p, q)
    return f > 0.0 if contact == LOWER else f < 0.0


@_jit
def _event_value(contact, x, p, q, free):
    """Signed event function: crosses from > 0 to <= 0 at the event.

    Free motion: distance to the nearest stop being approached (contact is the
    side). At a stop: the net force towards the stop (lift-off when <= 0).
    """
    if free:
        return x if contact == LOWER else q[STROKE] - x
    f = _net_force(x, p, q)
    return -f if contact == LOWER else f


@_jit
def _locate(x, v, p, s, air, u, q, h, free, side, full):
    """Fraction theta of the step at which the event of ``side`` happens and the
    state just past it (regula falsi, Illinois variant). ``full`` is the state
    after the whole step, already past the event. It stops once a state past
    the event lies within 1e-13 m of the stop, or 1e-9 N of lift-off."""
    tol = 1e-13 if free else 1e-9
    lo, hi = 0.0, 1.0
    g_lo = _event_value(side, x, p, q, free)
    best = full
    g_hi = _event_value(side, best[0], best[2], q, free)
    side_kept = 0
    for _ in range(60):
        if g_lo - g_hi == 0.0:
            break
        theta = (lo * g_hi - hi * g_lo) / (g_hi - g_lo)
        if not (lo < theta < hi):
            theta = 0.5 * (lo + hi)
        trial = _rk4(x, v, p, s, air, u, q, theta * h, free)
        g = _event_value(side, trial[0], trial[2], q, free)
        if g <= 0.0:
            hi, g_hi = theta, g
            best = trial
            if side_kept == -1:
                g_lo *= 0.5
            side_kept = -1
        else:
            lo, g_lo = theta, g
            if side_kept == 1:
                g_hi *= 0.5
            side_kept = 1
        if hi - lo < 1e-13 or -tol <= g <= 0.0:
            break
    return hi, best


@_jit
def _crosses_reservoir(p0, p1, u, s, q):
    """Whether a step took P across the pressure of the reservoir the valve is open
    to. There the orifice flow goes like sqrt(|P - P_reservoir|) (an infinite slope)
    and a plain RK4 step loses most of its order."""
    if (u > 0.0 or s > 0.0) and (p0 - q[SUPPLY]) * (p1 - q[SUPPLY]) < 0.0:
        return True
    return (u < 0.0 or s < 0.0) and (p0 - q[PATM]) * (p1 - q[PATM]) < 0.0


@_jit
def _time_to_kink(s, u, q, h):
    """Time (<= h) until the lagging spool reaches the next edge of the dead band
    (or zero without one), where the flow law has a kink; h if none comes first.
    The spool path s(t) = u + (s - u) exp(-t / tau) is exact, so is the time."""
    tau = q[VALVE_TAU]
    if tau <= 0.0 or s == u:
        return h
    d = q[DEADBAND]
    direction = 1.0 if u > s else -1.0
    best = h
    for edge in (-d, d):  # with no dead band both edges are 0
        if (edge - s) * direction > 0.0 and (u - edge) * direction > 0.0:
            t = tau * math.log((s - u) / (edge - u))
            if 0.0 < t < best:
                best = t
    return best


@_jit_inline
def _segment_step(x, v, p, s, air, c, u, q, h):
    """Advance one plant by h with stop contact and lift-off located inside the step.

    Returns the new state, the contact and whether an accepted RK4 step crossed
    the reservoir pressure (see :func:`_crosses_reservoir`)."""
    remaining = h
    singular = False
    for _ in range(_MAX_SEGMENTS):
        if c != FREE and _leaves_stop(c, x, p, q):
            c = FREE
        hk = _time_to_kink(s, u, q, remaining)
        if c == FREE:
            xn, vn, pn, sn, an = _rk4(x, v, p, s, air, u, q, hk, True)
            side = LOWER if xn < 0.0 else (UPPER if xn > q[STROKE] else FREE)
            if side == FREE:
                singular = singular or _crosses_reservoir(p, pn, u, s, q)
                x, v, p, s, air = xn, vn, pn, sn, an
                theta = 1.0
            else:
                theta, (x, v, p, s, air) = _locate(x, v, p, s, air, u, q, hk, True, side, (xn, vn, pn, sn, an))
                x = 0.0 if side == LOWER else q[STROKE]
                v = 0.0
                c = side
        else:
            xn, vn, pn, sn, an = _rk4(x, v, p, s, air, u, q, hk, False)
            if not _leaves_stop(c, xn, pn, q):
                singular = singular or _crosses_reservoir(p, pn, u, s, q)
                p, s, air = pn, sn, an
                theta = 1.0
            else:
                theta, (x, v, p, s, air) = _locate(x, v, p, s, air, u, q, hk, False, c, (xn, vn, pn, sn, an))
                c = FREE
        remaining -= theta * hk
        if remaining <= 1e-15 * h:
            remaining = 0.0
            break
    if remaining > 0.0:
        # Event chatter (net force exactly balanced at a stop): finish the step
        # without locating and keep the mass inside the stroke.
        x, v, p, s, air = _rk4(x, v, p, s, air, u, q, remaining, c == FREE)
        if x <= 0.0:
            x, v, c = 0.0, 0.0, LOWER
        elif x >= q[STROKE]:
            x, v, c = q[STROKE], 0.0, UPPER
    return x, v, p, s, air, c, singular


_REFINE = 16  # sub-steps for a step that crosses the reservoir pressure (error / 64)


@_jit_inline
def physics_step(state, contact, q, u, h, i):
    """Advance plant i by h in place (refined where the flow law is singular)."""
    x0, v0, p0, s0, air0 = state[i, 0], state[i, 1], state[i, 2], state[i, 3], state[i, 4]
    c0 = contact[i]
    x, v, p, s, air, c, singular = _segment_step(x0, v0, p0, s0, air0, c0, u, q, h)
    if singular:
        x, v, p, s, air, c = x0, v0, p0, s0, air0, c0
        for _ in range(_REFINE):
            x, v, p, s, air, c, _ = _segment_step(x, v, p, s, air, c, u, q, h / _REFINE)
    state[i, 0] = x
    state[i, 1] = v
    state[i, 2] = p
    state[i, 3] = s
    state[i, 4] = air
    contact[i] = c


@_jit
def advance(state, contact, params, command, h, n_substeps):
    """Advance every plant by ``n_substeps`` RK4 steps of ``h`` seconds, in place.

    state: (N, 5) float64; contact: (N,) int8; params: (N, 27) packed rows;
    command: (N,) float64 signed valve opening [m^2], held over the whole call.
    """
    for i in range(state.shape[0]):
        for _ in range(n_substeps):
            physics_step(state, contact, params[i], command[i], h, i)


@numba.njit(cache=True, nogil=True, parallel=True, fastmath={"nsz", "arcp", "contract", "reassoc"},
            error_model="numpy")
def advance_parallel(state, contact, params, command, h, n_substeps):
    """:func:`advance` with the plants spread over numba's threads (same results,
    bit for bit: plants are independent)."""
    for i in numba.prange(state.shape[0]):
        for _ in range(n_substeps):
            physics_step(state, contact, params[i], command[i], h, i)


PARALLEL_MIN_PLANTS = 256  # below this, thread start-up costs more than it saves (measured)


def advance_any(state, contact, params, command, h, n_substeps):
    """:func:`advance` or :func:`advance_parallel`, whichever is faster for N and on the machine now
    (:mod:`pam_gym.physics.threads`)."""
    if state.shape[0] < PARALLEL_MIN_PLANTS:
        advance(state, contact, params, command, h, n_substeps)
    else:
        threads.chooser("advance", state.shape[0]).run(advance, advance_parallel, state, contact, params, command, h,
                                                        n_substeps)


@numba.njit(cache=True, nogil=True, inline="always")
def set_load(rows, i, force):
    """Hold the external force ``force`` [N, positive lifting] on plant i: its load becomes weight - force
    (exactly the weight for 0)."""
    rows[i, LOAD] = rows[i, WEIGHT] - force


@_jit
def set_contacts(state, contact, params):
    """Set ``contact`` from the state: resting at a stop when x is there and v
    does not point away from it; positions outside the stroke are an error upstream."""
    for i in range(state.shape[0]):
        x, v = state[i, 0], state[i, 1]
        if x <= 0.0 and v <= 0.0:
            state[i, 0], state[i, 1] = 0.0, 0.0
            contact[i] = LOWER
        elif x >= params[i, STROKE] and v >= 0.0:
            state[i, 0], state[i, 1] = params[i, STROKE], 0.0
            contact[i] = UPPER
        else:
            contact[i] = FREE


def check_step_stability(params: PAMParams, physics_dt: float) -> None:
    """Raise if friction makes the RK4 step unstable.

    Near v = 0 viscous damping and the smoothed Coulomb friction act like a
    damper of (c + F_c / v_c) N s/m; explicit RK4 is stable for h * rate < 2.78.
    """
    rate = (params.damping + params.coulomb_friction / params.coulomb_velocity) / params.mass
    if rate * physics_dt > 2.5:
        raise ValueError(
            f"physics_dt = {physics_dt:g} s is too long for the friction of these parameters "
            f"((damping + coulomb_friction / coulomb_velocity) / mass = {rate:g} 1/s needs physics_dt <= "
            f"{2.5 / rate:.3g} s): pass a smaller physics_dt or a larger coulomb_velocity")


class PlantBatch:
    """N plants with their own parameters, stepped together.

    Args:
        params: one ``PAMParams`` for all, or a sequence of N of them.
        num_plants: N (needed when ``params`` is a single ``PAMParams``).
        physics_dt: RK4 step [s].

    Attributes:
        state: (N, 5) float64, columns x [m], v [m/s], P [Pa abs], spool [m^2], air in [kg].
        contact: (N,) int8, -1 lower stop, +1 upper stop, 0 free.
        rows: (N, 27) packed parameters (their ``LOAD`` column: the load of the last :meth:`step`).
    """

    def __init__(self, params: PAMParams | list[PAMParams], num_plants: int | None = None,
                 physics_dt: float = 1e-3) -> None:
        if isinstance(params, PAMParams):
            if num_plants is None:
                num_plants = 1
            plist = [params] * num_plants
        else:
            plist = list(params)
            if num_plants is not None and num_plants != len(plist):
                raise ValueError(f"num_plants = {num_plants} but {len(plist)} parameter sets were given")
        if not plist:
            raise ValueError("PlantBatch needs at least one plant")
        if not (physics_dt > 0.0 and math.isfinite(physics_dt)):
            raise ValueError(f"physics_dt = {physics_dt!r} s must be positive and finite")
        self.physics_dt = float(physics_dt)
        for p in plist:
            check_step_stability(p, self.physics_dt)
        self.params: list[PAMParams] = plist
        self.num_plants = len(plist)
        self.rows = np.stack([pack_params(p) for p in plist])
        self.state = np.zeros((self.num_plants, N_STATE))
        self.contact = np.zeros(self.num_plants, dtype=np.int8)
        self._forced = False  # whether the last step held a force (the next one without must clear it)
        self.reset()

    def set_params(self, index: int, params: PAMParams) -> None:
        """Replace the parameters of plant ``index``."""
        check_step_stability(params, self.physics_dt)
        self.params[index] = params
        self.rows[index] = pack_params(params)

    def reset(self, index: int | np.ndarray | slice = slice(None),
              x: float | np.ndarray = 0.0, v: float | np.ndarray = 0.0,
              p: float | np.ndarray | None = None) -> None:
        """Put plants at a state (SI); default: at rest on the lower stop at Patm."""
        if p is None:
            p = self.rows[index, PATM]
        self.state[index, 0] = x
        self.state[index, 1] = v
        self.state[index, 2] = p
        self.state[index, 3] = 0.0
        self.state[index, 4] = 0.0
        set_contacts(self.state, self.contact, self.rows)

    def step(self, command: np.ndarray, duration: float, force: np.ndarray | float | None = None) -> None:
        """Hold ``command`` (N,) [m^2] and the external ``force`` ((N,) or one for all [N, positive lifting];
        None: none) for ``duration`` s (a whole number of physics steps)."""
        n = round(duration / self.physics_dt)
        if n < 1 or abs(n * self.physics_dt - duration) > 1e-9 * max(duration, 1.0):
            raise ValueError(f"duration = {duration!r} s is not a whole multiple of "
                             f"physics_dt = {self.physics_dt!r} s")
        if force is not None or self._forced:
            self.rows[:, LOAD] = self.rows[:, WEIGHT] - (0.0 if force is None else force)  # set_load for all
            self._forced = force is not None
        advance_any(self.state, self.contact, self.rows, np.asarray(command, dtype=np.float64),
                    self.physics_dt, n)
