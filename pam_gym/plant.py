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
====  =====  ==================================================================

``contact`` holds -1 while the mass rests on the lower stop, +1 on the upper
stop, 0 in free motion. At a stop x and v are frozen and only the pressure
(and spool) evolve; a contact or a lift-off inside a step is located by
re-integrating the step to the event time (regula falsi on the RK4 step
fraction), so stops add no first-order error.

The kernels are compiled with numba: the plant is stepped millions of times in
tuning and training and a pure numpy implementation is 30-100x slower for
N = 1 (see ``benchmarks/env_throughput.py``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from pam_gym.params import PAMParams

__all__ = ["PlantBatch", "pack_params", "advance", "advance_parallel", "advance_any"]

# Column layout of a packed parameter row (derived constants precomputed once).
(M, G, PS, PATM, RT, K_CHOKED, K_SUB, CR, INV_GAMMA, L0, B2, INV_4PIN2, AMAX, STROKE,
 C_VISC, F_C, V_C, TAU, DEADBAND, A_IN, A_OUT, A_V) = range(22)
N_PARAM_COLUMNS = 22
N_STATE = 4
FREE, LOWER, UPPER = 0, -1, 1
_MAX_SEGMENTS = 8  # events handled inside one physics step before giving up locating


def pack_params(params: PAMParams) -> np.ndarray:
    """Pack ``params`` into the float64 row the kernels read."""
    g = params.gamma
    rt = params.gas_constant * params.temperature
    a_in, a_out, a_v = params.exponents
    row = np.empty(N_PARAM_COLUMNS)
    row[M] = params.mass
    row[G] = params.gravity
    row[PS] = params.supply_pressure
    row[PATM] = params.atmospheric_pressure
    row[RT] = rt
    row[K_CHOKED] = params.discharge_coefficient * math.sqrt(
        g / rt * (2.0 / (g + 1.0)) ** ((g + 1.0) / (g - 1.0)))
    row[K_SUB] = params.discharge_coefficient * math.sqrt(2.0 * g / (rt * (g - 1.0)))
    row[CR] = params.critical_ratio
    row[INV_GAMMA] = 1.0 / g
    row[L0] = params.rest_length
    row[B2] = params.thread_length**2
    row[INV_4PIN2] = 1.0 / (4.0 * math.pi * params.turns**2)
    row[AMAX] = params.max_valve_area
    row[STROKE] = params.stroke
    row[C_VISC] = params.damping
    row[F_C] = params.coulomb_friction
    row[V_C] = params.coulomb_velocity
    row[TAU] = params.valve_time_constant
    row[DEADBAND] = params.valve_deadband * params.max_valve_area
    row[A_IN] = a_in
    row[A_OUT] = a_out
    row[A_V] = a_v
    return row


_jit = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")


@_jit
def _opening(spool, q):
    """Effective signed opening [m^2] of the spool position: dead band removed,
    the rest rescaled so that the full command still gives the full opening."""
    d = q[DEADBAND]
    if d <= 0.0:
        return spool
    mag = abs(spool) - d
    if mag <= 0.0:
        return 0.0
    mag *= q[AMAX] / (q[AMAX] - d)
    return mag if spool > 0.0 else -mag


@_jit
def _mass_flow(p, area, q):
    """Mass flow [kg/s] into the muscle (negative: out) through signed opening ``area``."""
    if area == 0.0:
        return 0.0
    if area > 0.0:
        pu = q[PS]
        pd = p
        sign = 1.0
    else:
        pu = p
        pd = q[PATM]
        sign = -1.0
    if pd > pu:  # pressures the other way round: the flow reverses physically
        pu, pd = pd, pu
        sign = -sign
    r = pd / pu
    if r <= q[CR]:
        psi = q[K_CHOKED] * pu
    else:
        s = r ** q[INV_GAMMA]  # r^(2/g) - r^((g+1)/g) = s*s - s*r, one pow instead of two
        psi = q[K_SUB] * pu * math.sqrt(max(s * s - s * r, 0.0))
    return sign * abs(area) * psi


@_jit
def _derivatives(x, v, p, area, q, free):
    """(dv/dt, dP/dt) at a state; in contact (free=False) v is zero and x fixed."""
    length = q[L0] - x
    a_eff = (3.0 * length * length - q[B2]) * q[INV_4PIN2]
    vol = length * (q[B2] - length * length) * q[INV_4PIN2]
    mdot = _mass_flow(p, area, q)
    if mdot >= 0.0:
        dp = q[RT] / vol * q[A_IN] * mdot
    else:
        dp = q[RT] / vol * q[A_OUT] * mdot
    if not free:
        return 0.0, dp
    dp -= q[A_V] * p * a_eff * v / vol
    force = a_eff * (p - q[PATM]) - q[M] * q[G] - q[C_VISC] * v
    if q[F_C] > 0.0:
        force -= q[F_C] * math.tanh(v / q[V_C])
    return force / q[M], dp


@_jit
def _rk4(x, v, p, s, u, q, h, free):
    """One classic RK4 step of length h; the spool follows its lag exactly."""
    tau = q[TAU]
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
    k1v, k1p = _derivatives(x, v, p, a0, q, free)
    if not free:
        k2v, k2p = _derivatives(x, v, p + 0.5 * h * k1p, a1, q, free)
        k3v, k3p = _derivatives(x, v, p + 0.5 * h * k2p, a1, q, free)
        k4v, k4p = _derivatives(x, v, p + h * k3p, a2, q, free)
        return x, 0.0, p + h / 6.0 * (k1p + 2.0 * k2p + 2.0 * k3p + k4p), s_end
    k2v, k2p = _derivatives(x + 0.5 * h * v, v + 0.5 * h * k1v, p + 0.5 * h * k1p, a1, q, free)
    v2 = v + 0.5 * h * k2v
    k3v, k3p = _derivatives(x + 0.5 * h * (v + 0.5 * h * k1v), v2, p + 0.5 * h * k2p, a1, q, free)
    v3 = v + h * k3v
    k4v, k4p = _derivatives(x + h * v2, v3, p + h * k3p, a2, q, free)
    x_new = x + h / 6.0 * (v + 2.0 * (v + 0.5 * h * k1v) + 2.0 * v2 + v3)
    v_new = v + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    p_new = p + h / 6.0 * (k1p + 2.0 * k2p + 2.0 * k3p + k4p)
    return x_new, v_new, p_new, s_end


@_jit
def _net_force(x, p, q):
    """Muscle force minus weight [N] at rest (v = 0) at contraction x."""
    length = q[L0] - x
    a_eff = (3.0 * length * length - q[B2]) * q[INV_4PIN2]
    return a_eff * (p - q[PATM]) - q[M] * q[G]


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
def _locate(x, v, p, s, u, q, h, free, side):
    """Fraction theta of the step at which the event of ``side`` happens and the
    state just past it (regula falsi, Illinois variant)."""
    lo, hi = 0.0, 1.0
    g_lo = _event_value(side, x, p, q, free)
    xh, vh, ph, sh = _rk4(x, v, p, s, u, q, h, free)
    g_hi = _event_value(side, xh, ph, q, free)
    best = (xh, vh, ph, sh)
    side_kept = 0
    for _ in range(60):
        if g_lo - g_hi == 0.0:
            break
        theta = (lo * g_hi - hi * g_lo) / (g_hi - g_lo)
        if not (lo < theta < hi):
            theta = 0.5 * (lo + hi)
        xt, vt, pt, st = _rk4(x, v, p, s, u, q, theta * h, free)
        g = _event_value(side, xt, pt, q, free)
        if g <= 0.0:
            hi, g_hi = theta, g
            best = (xt, vt, pt, st)
            if side_kept == -1:
                g_lo *= 0.5
            side_kept = -1
        else:
            lo, g_lo = theta, g
            if side_kept == 1:
                g_hi *= 0.5
            side_kept = 1
        if hi - lo < 1e-13 or g == 0.0:
            break
    return hi, best[0], best[1], best[2], best[3]


@_jit
def _physics_step(state, contact, q, u, h, i):
    """Advance plant i by h with stop contact and lift-off located inside the step."""
    x, v, p, s = state[i, 0], state[i, 1], state[i, 2], state[i, 3]
    c = contact[i]
    remaining = h
    for _ in range(_MAX_SEGMENTS):
        if c != FREE and _leaves_stop(c, x, p, q):
            c = FREE
        if c == FREE:
            xn, vn, pn, sn = _rk4(x, v, p, s, u, q, remaining, True)
            side = LOWER if xn < 0.0 else (UPPER if xn > q[STROKE] else FREE)
            if side == FREE:
                x, v, p, s = xn, vn, pn, sn
                remaining = 0.0
                break
            theta, x, v, p, s = _locate(x, v, p, s, u, q, remaining, True, side)
            x = 0.0 if side == LOWER else q[STROKE]
            v = 0.0
            c = side
        else:
            xn, vn, pn, sn = _rk4(x, v, p, s, u, q, remaining, False)
            if not _leaves_stop(c, xn, pn, q):
                p, s = pn, sn
                remaining = 0.0
                break
            theta, x, v, p, s = _locate(x, v, p, s, u, q, remaining, False, c)
            c = FREE
        remaining *= 1.0 - theta
        if remaining <= 1e-15 * h:
            break
    else:
        # Event chatter (net force exactly balanced at a stop): finish the step
        # without locating and keep the mass inside the stroke.
        xn, vn, pn, sn = _rk4(x, v, p, s, u, q, remaining, c == FREE)
        x, v, p, s = xn, vn, pn, sn
        if x <= 0.0:
            x, v, c = 0.0, 0.0, LOWER
        elif x >= q[STROKE]:
            x, v, c = q[STROKE], 0.0, UPPER
    state[i, 0] = x
    state[i, 1] = v
    state[i, 2] = p
    state[i, 3] = s
    contact[i] = c


@_jit
def advance(state, contact, params, command, h, n_substeps):
    """Advance every plant by ``n_substeps`` RK4 steps of ``h`` seconds, in place.

    state: (N, 4) float64; contact: (N,) int8; params: (N, 22) packed rows;
    command: (N,) float64 signed valve opening [m^2], held over the whole call.
    """
    for i in range(state.shape[0]):
        for _ in range(n_substeps):
            _physics_step(state, contact, params[i], command[i], h, i)


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def advance_parallel(state, contact, params, command, h, n_substeps):
    """:func:`advance` with the plants spread over numba's threads (same results,
    bit for bit: plants are independent)."""
    for i in numba.prange(state.shape[0]):
        for _ in range(n_substeps):
            _physics_step(state, contact, params[i], command[i], h, i)


PARALLEL_MIN_PLANTS = 256  # below this, thread start-up costs more than it saves


def advance_any(state, contact, params, command, h, n_substeps):
    """:func:`advance` or :func:`advance_parallel`, whichever is faster for N."""
    kernel = advance_parallel if state.shape[0] >= PARALLEL_MIN_PLANTS else advance
    kernel(state, contact, params, command, h, n_substeps)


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


class PlantBatch:
    """N plants with their own parameters, stepped together.

    Args:
        params: one ``PAMParams`` for all, or a sequence of N of them.
        num_plants: N (needed when ``params`` is a single ``PAMParams``).
        physics_dt: RK4 step [s].

    Attributes:
        state: (N, 4) float64, columns x [m], v [m/s], P [Pa abs], spool [m^2].
        contact: (N,) int8, -1 lower stop, +1 upper stop, 0 free.
        rows: (N, 22) packed parameters.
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
        self.params: list[PAMParams] = plist
        self.num_plants = len(plist)
        self.rows = np.stack([pack_params(p) for p in plist])
        self.state = np.zeros((self.num_plants, N_STATE))
        self.contact = np.zeros(self.num_plants, dtype=np.int8)
        self.reset()

    def set_params(self, index: int, params: PAMParams) -> None:
        """Replace the parameters of plant ``index``."""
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
        set_contacts(self.state, self.contact, self.rows)

    def step(self, command: np.ndarray, duration: float) -> None:
        """Hold ``command`` (N,) [m^2] for ``duration`` s (a whole number of physics steps)."""
        n = round(duration / self.physics_dt)
        if n < 1 or abs(n * self.physics_dt - duration) > 1e-9 * max(duration, 1.0):
            raise ValueError(f"duration = {duration!r} s is not a whole multiple of "
                             f"physics_dt = {self.physics_dt!r} s")
        advance_any(self.state, self.contact, self.rows, np.asarray(command, dtype=np.float64),
                    self.physics_dt, n)
