"""The batched simulated bench: plants, valve command path, sensors, references, reward.

:class:`Simulation` holds N members (one muscle each) and advances them one
control period at a time. The scalar environment is a simulation of one
member and the vector environment one of N, so the two share every line of
the step; only seeding and the Gymnasium bookkeeping differ.

Per control period, for each member:

1. the action [mm^2] is saturated to the valve limit (the *applied* action)
   and, with ``compensate_deadband``, mapped past the valve's dead band
   (:func:`pam_gym.physics.valve.deadband_jump`, as the bench's software does);
2. it enters the command-delay line; the plant receives the command from
   ``sensing.command_delay_periods`` control periods ago (valve closed before the first command);
3. the plant advances by ``dt`` with RK4 sub-steps of ``physics_dt``, under the member's external
   force (``disturbance``, [N] positive lifting) sampled at the period's start and held over it;
4. the sensors read position and gauge pressure (plus the Gaussian noise of ``sensing``),
   saturating at the ends of their range (the observation bounds);
5. a velocity estimate differentiates the measured position through a
   first-order filter of time constant ``velocity_filter`` (0: a plain
   backward difference);
6. the observation and the reward are formed by the task's functions
   (:func:`pam_gym.task.observe`, :func:`pam_gym.task.tracking_reward`); every
   channel saturates at the bounds of :func:`pam_gym.task.observation_bounds`,
   so observations always lie in the observation space.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numba
import numpy as np

from pam_gym.physics import plant, threads, valve
from pam_gym.physics.params import PAMParams
from pam_gym.physics.plant import PlantBatch
from pam_gym.signals.disturbances import Disturbance, as_disturbance
from pam_gym.signals.references import MultiSine, RandomReference, Reference
from pam_gym.task import (OBSERVATION, Sensing, TrackingReward, as_real, check_disturbances, check_flag, check_range,
                          check_reward, check_sensing, check_start_state, check_velocity_filter, observe, per_member,
                          resolve_reference, short_repr, tracking_reward, velocity_alpha)

__all__ = ["Simulation", "member_step"]

_NOISE_BLOCK = 256  # sensor-noise draws fetched from a member's generator at a time
_FORCE_BLOCK = 256  # control periods of a member's disturbance evaluated at a time


# Columns of Simulation.step_values (per member, float64; FORCE: the external force [N] held this period)
ACTION, APPLIED, COMMAND, REWARD, FORCE = range(5)
# Columns of Simulation.sensing: sensor noise, sensor memory, reference
NOISE_X, NOISE_P, MEAS_X, V_EST, LAST_ACTION, REF, REF_V, REF_A = range(8)
# Entries of Simulation.constants (SHARED_REF: 1 when row 0 of the reference holds every member's;
# JUMP_DEADBAND: 1 when the command path compensates each valve's dead band)
PHYSICS_DT, VELOCITY_ALPHA, INV_DT, ERROR_SCALE, CHANGE_WEIGHT, SHARED_REF, JUMP_DEADBAND = range(7)
# (packed so that a step is one compiled call of few arguments: numba's dispatch
# costs about 80 ns an argument, which counts at the scalar env's 10 us a step)


@numba.njit(cache=True, nogil=True, inline="always")
def _actuate(i, step_values, constants, rows, fifo, delay_steps, head):
    """Saturate member i's action [mm^2], compensate the dead band if asked, and pass it
    through the delay line (command in m^2)."""
    limit = rows[i, plant.MAX_VALVE_AREA] * 1e6
    a = min(max(step_values[i, ACTION], -limit), limit)
    step_values[i, APPLIED] = a
    command = a * 1e-6
    if constants[JUMP_DEADBAND] != 0.0:
        command = valve.deadband_jump(command, rows[i, plant.DEADBAND], rows[i, plant.MAX_VALVE_AREA])
    fifo[i, head] = command
    step_values[i, COMMAND] = fifo[i, (head - delay_steps[i]) % fifo.shape[1]]


@numba.njit(cache=True, nogil=True, inline="always")
def _sense(i, step_values, sensing, constants, rows, state, obs):
    """Member i's sensors, velocity estimate, observation and reward after its plant step.

    The sensors saturate at the ends of their range (the observation's bounds of position and
    pressure), and the velocity estimate and the error are formed from what they read."""
    if constants[SHARED_REF] != 0.0 and i > 0:  # row 0 holds the reference of every member
        sensing[i, REF] = sensing[0, REF]
        sensing[i, REF_V] = sensing[0, REF_V]
        sensing[i, REF_A] = sensing[0, REF_A]
    alpha = constants[VELOCITY_ALPHA]
    stroke, patm, supply = rows[i, plant.STROKE], rows[i, plant.PATM], rows[i, plant.SUPPLY]
    applied = step_values[i, APPLIED]
    x_meas = min(max(state[i, 0] + sensing[i, NOISE_X], -stroke), 2.0 * stroke)
    p_meas = min(max(state[i, 2] - patm + sensing[i, NOISE_P], -patm), 2.0 * supply)
    # the filter runs on the unsaturated estimate; only what is observed saturates
    v_est = alpha * sensing[i, V_EST] + (1.0 - alpha) * (x_meas - sensing[i, MEAS_X]) * constants[INV_DT]
    step_values[i, REWARD] = tracking_reward(sensing[i, REF] - x_meas, applied - sensing[i, LAST_ACTION],
                                             constants[ERROR_SCALE], constants[CHANGE_WEIGHT])
    observe(obs[i], x_meas, v_est, p_meas, sensing[i, REF], sensing[i, REF_V], sensing[i, REF_A], applied,
            stroke, patm, supply, rows[i, plant.MAX_VALVE_AREA])
    sensing[i, MEAS_X] = x_meas
    sensing[i, V_EST] = v_est
    sensing[i, LAST_ACTION] = applied


@numba.njit(cache=True, nogil=True, inline="always")
def member_step(i, step_values, sensing, constants, rows, fifo, delay_steps, head, n_sub, state, contact, obs):
    """A whole control period of member i: valve command path, plant, sensors.

    The arguments are :meth:`Simulation.kernel_arrays` with the delay line's ``head`` and the
    sub-step count; a compiled loop that steps members itself (a closed-loop rollout) calls
    this, so its periods are the step's, bit for bit."""
    _actuate(i, step_values, constants, rows, fifo, delay_steps, head)
    plant.set_load(rows, i, step_values[i, FORCE])
    for _ in range(n_sub):
        plant.physics_step(state, contact, rows[i], step_values[i, COMMAND], constants[PHYSICS_DT], i)
    _sense(i, step_values, sensing, constants, rows, state, obs)


@numba.njit(cache=True, nogil=True)
def _hold_forces(step_values, block, cursor):
    """Each member's next force of its block into ``step_values``; whether some block is now used up."""
    due = False
    for i in range(cursor.shape[0]):
        step_values[i, FORCE] = block[i, cursor[i]]
        cursor[i] += 1
        due |= cursor[i] >= block.shape[1]
    return due


@numba.njit(cache=True, nogil=True)
def _control_step(step_values, sensing, constants, rows, fifo, delay_steps, head, n_sub, state, contact, obs):
    """A control period of every member in one compiled call."""
    for i in range(state.shape[0]):
        member_step(i, step_values, sensing, constants, rows, fifo, delay_steps, head, n_sub, state, contact, obs)


@numba.njit(cache=True, nogil=True, parallel=True)
def _control_step_parallel(step_values, sensing, constants, rows, fifo, delay_steps, head, n_sub, state, contact, obs):
    """:func:`_control_step` with the members spread over numba's threads (same bits:
    members are independent)."""
    for i in numba.prange(state.shape[0]):
        member_step(i, step_values, sensing, constants, rows, fifo, delay_steps, head, n_sub, state, contact, obs)


_KEEP_DEFAULT = object()  # a reset without a "disturbance" option: the member's default one


class MemberStart(NamedTuple):
    """A member's checked reset options (None: drawn or default)."""

    params: PAMParams | None  # with the given mass
    state: tuple[float, float, float] | None  # x [m], v [m/s], P [Pa abs]
    reference: Reference | RandomReference | None
    disturbance: Disturbance | None | object  # _KEEP_DEFAULT: the simulation's for this member


class Simulation:
    """N simulated benches stepped together (the core of both environments).

    Args:
        params: nominal ``PAMParams`` of every member (a single set, or a list of one per member).
        num_members: N.
        dt: control period [s], in (0, 1].
        physics_dt: RK4 step [s]; ``dt`` must be a whole multiple of it (default: ``dt``).
        reference: a built-in name, a ``Reference`` or a ``RandomReference`` (shared by all members),
            or a list of one per member.
        mass_range: (low, high) [kg], 0 < low <= high, to draw the mass from at every reset, or None.
        start_position_range: (low, high) [m] within the stroke to draw the start position from
            (at rest, pressure at equilibrium), or None for the paper's start (lower stop, Patm).
        velocity_filter: time constant [s] of the velocity estimate's low-pass, in [0, 1] (0: none).
        reward: a ``TrackingReward``.
        compensate_deadband: jump each valve's dead band (``valve_deadband`` of its params) in the
            command path, so that an opening a [mm^2] gives the opening a (the paper's Section 6);
            False leaves the dead band in the loop.
        sensing: the loop's command delay [control periods] and sensor noise of every member (a
            single ``Sensing``, a list of one per member, or None: ``Sensing.ideal()``).
        disturbance: the external force on the mass [N, positive lifting] as a function of the time
            since reset [s] (:mod:`pam_gym.signals.disturbances`: a ``Disturbance`` or a callable of a
            float): one for every member (each evaluates it at its own time; a random one draws its
            own realisation), a list of one per member (None: none), or None.

    Numbers may be numpy scalars.
    """

    def __init__(self, params: PAMParams | Sequence[PAMParams], num_members: int, dt: float = 1e-3,
                 physics_dt: float | None = None,
                 reference: str | Reference | RandomReference | Sequence[str | Reference | RandomReference] = "sine",
                 mass_range: tuple[float, float] | None = None,
                 start_position_range: tuple[float, float] | None = None,
                 velocity_filter: float = 0.0, reward: TrackingReward | None = None,
                 compensate_deadband: bool = False, sensing: Sensing | Sequence[Sensing] | None = None,
                 disturbance=None) -> None:
        nominal = per_member("params", params, PAMParams, num_members)
        self.nominal_sensing = check_sensing(sensing, num_members)
        self.default_disturbances = check_disturbances(disturbance, num_members)
        dt = as_real("dt", dt, "s")
        if not (math.isfinite(dt) and 0.0 < dt <= 1.0):
            raise ValueError(f"dt = {dt!r} s is outside the allowed range (0, 1] s")
        physics_dt = dt if physics_dt is None else as_real("physics_dt", physics_dt, "s")
        if not (math.isfinite(physics_dt) and 0.0 < physics_dt <= dt):
            raise ValueError(f"physics_dt = {physics_dt!r} s is outside the allowed range (0, dt = {dt:g}] s")
        n_sub = round(dt / physics_dt)
        if abs(n_sub * physics_dt - dt) > 1e-9 * dt:
            raise ValueError(f"dt = {dt:g} s is not a whole multiple of physics_dt = {physics_dt:g} s")
        velocity_filter = check_velocity_filter(velocity_filter)
        self.tracking_reward = check_reward(reward)
        self.compensate_deadband = check_flag("compensate_deadband", compensate_deadband)
        self.num_members = int(num_members)
        self.dt = dt
        self.physics_dt = dt / n_sub
        self.n_substeps = int(n_sub)
        self.nominal = nominal
        self.mass_range = check_range("mass_range", mass_range, 0.0, math.inf, "kg", open_low=True)
        if self.mass_range is not None:  # the lightest mass has the fastest friction rate
            for p in set(nominal):
                try:
                    plant.check_step_stability(p.replace(mass=self.mass_range[0]), self.physics_dt)
                except ValueError as exc:
                    raise ValueError(f"mass_range low = {self.mass_range[0]:g} kg: {exc}") from None
        self.start_position_range = check_range(
            "start_position_range", start_position_range, 0.0, min(p.stroke for p in nominal), "m",
            what="the stroke")
        self.velocity_filter = velocity_filter
        self._named: dict[tuple[str, float], Reference | RandomReference] = {}
        references = list(reference) if isinstance(reference, (list, tuple)) else [reference] * self.num_members
        if len(references) != self.num_members:
            raise ValueError(f"{len(references)} references given for {self.num_members} members")
        # a name is scaled to each member's own plant; an object is checked against it (and stays one object)
        self.default_references = [self._named_reference(r, p) if isinstance(r, str) else resolve_reference(r, p)
                                   for r, p in zip(references, nominal)]

        self.delay_steps = np.array([s.command_delay_periods for s in self.nominal_sensing], dtype=np.int64)
        self.plants = PlantBatch(nominal, physics_dt=self.physics_dt)
        self.fifo = np.zeros((self.num_members, int(self.delay_steps.max()) + 1))
        self.head = 0
        self.noise_std = np.array([[s.position_noise, s.pressure_noise] for s in self.nominal_sensing])
        self.noisy = bool(np.any(self.noise_std > 0.0))
        self.sensing = np.zeros((self.num_members, 8))
        self._noise_block = np.zeros((self.num_members, _NOISE_BLOCK, 2))
        self._noise_cursor = np.full(self.num_members, _NOISE_BLOCK, dtype=np.int64)
        self._noise_aligned: bool | None = None  # all cursors equal (None: not known since they moved apart)
        self.noise_rngs: list[np.random.Generator | None] = [None] * self.num_members
        self.steps = np.zeros(self.num_members, dtype=np.int64)
        self.references: list[Reference | None] = [None] * self.num_members  # None: never reset
        self._plan: list[tuple[np.ndarray, Reference, bool]] | None = None
        self._synchronous: bool | None = None
        self.obs = np.zeros((self.num_members, OBSERVATION.size), dtype=np.float32)
        self.step_values = np.zeros((self.num_members, 5))
        self.disturbances: list[Disturbance | None] = [None] * self.num_members  # this episode's, as drawn
        self._num_disturbed = 0  # members with a disturbance this episode
        self._force_block = np.zeros((self.num_members, _FORCE_BLOCK))
        self._force_cursor = np.full(self.num_members, _FORCE_BLOCK, dtype=np.int64)
        self._force_next = np.zeros(self.num_members, dtype=np.int64)  # period of the next block's first force
        self._forces_due = True  # some member's block is used up
        self._bind_views()
        self._times = np.zeros(self.num_members)
        self.constants = np.array([self.physics_dt, velocity_alpha(self.velocity_filter, self.dt), 1.0 / self.dt,
                                   self.tracking_reward.error_scale, self.tracking_reward.action_change_weight, 0.0,
                                   float(self.compensate_deadband)])

    def _bind_views(self) -> None:
        """Named views into the packed arrays the compiled step writes. A copy or an
        unpickled simulation must rebind them (copying a view makes an independent array,
        which the step would no longer write)."""
        self.noise = self.sensing[:, NOISE_X:NOISE_P + 1]  # this step's sensor noise (x [m], P [Pa])
        # last measured x [m], v estimate [m/s], last action [mm^2]
        self.sensor = self.sensing[:, MEAS_X:LAST_ACTION + 1]
        self.ref = self.sensing[:, REF:REF_A + 1]  # r [m], dr/dt [m/s], d2r/dt2 [m/s^2]
        self.action = self.step_values[:, ACTION]  # as given [mm^2]
        self.applied = self.step_values[:, APPLIED]  # saturated [mm^2]
        self.command = self.step_values[:, COMMAND]  # at the valve after the delay line [m^2]
        self.rewards = self.step_values[:, REWARD]
        self.force = self.step_values[:, FORCE]  # external force held over the last period [N, lifting]
        self.state = self.plants.state  # true plant state (N, 5): x [m], v [m/s], P [Pa abs], spool [m^2], air [kg]
        self.contact = self.plants.contact  # (N,) -1 lower stop, 0 free, +1 upper stop

    _VIEWS = ("noise", "sensor", "ref", "action", "applied", "command", "rewards", "force", "state", "contact")

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._bind_views()

    def kernel_arrays(self) -> tuple:
        """The packed arrays of :func:`member_step`: (step_values, sensing, constants, rows, fifo,
        delay_steps); its further arguments are ``head``, ``n_substeps``, state, contact and obs."""
        return self.step_values, self.sensing, self.constants, self.plants.rows, self.fifo, self.delay_steps

    def member_params(self) -> list[PAMParams]:
        """The parameters of each member in its current episode (a drawn mass included)."""
        return list(self.plants.params)

    # ------------------------------------------------------------------ reset
    def _named_reference(self, name: str, params: PAMParams) -> Reference | RandomReference:
        """The built-in reference ``name`` scaled to ``params``; one object per name and
        stroke, so members that share it share one evaluation per step."""
        key = (name, params.stroke)
        if key not in self._named:
            self._named[key] = resolve_reference(name, params)
        return self._named[key]

    def check_reset_options(self, i: int, options: dict | None) -> MemberStart:
        """Member ``i``'s reset options, checked (errors name the option, value and range); changes nothing.

        Options: ``"reference"`` (a name or a reference object), ``"state"``
        ((x [m], v [m/s], P [Pa abs]), a start state), ``"mass"`` ([kg], > 0), ``"disturbance"``
        (this episode's external force: a ``Disturbance``, a callable of t [s] returning N, or None).
        """
        if options is None:
            options = {}
        elif not isinstance(options, dict):
            raise TypeError(f"reset options = {short_repr(options)} must be a dict or None")
        unknown = set(options) - {"reference", "state", "mass", "disturbance"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; allowed: 'reference', 'state', 'mass', "
                             "'disturbance'")
        nominal = self.nominal[i]
        params = self._check_mass(options["mass"], nominal) if "mass" in options else None
        state = check_start_state(options["state"], nominal, "options['state']") if "state" in options else None
        reference = None
        if "reference" in options:
            spec = options["reference"]
            if isinstance(spec, str):
                reference = self._named_reference(spec, nominal)
            else:
                reference = resolve_reference(spec, nominal)
        disturbance = (as_disturbance(options["disturbance"], "options['disturbance']") if "disturbance" in options
                       else _KEEP_DEFAULT)
        return MemberStart(params, state, reference, disturbance)

    def reset_members(self, members: Sequence[int], rngs: Sequence[np.random.Generator],
                      options: Sequence[dict | None]) -> None:
        """Start ``members`` anew, all or none: every member's options are checked before
        any member (or generator) changes. See :meth:`reset_member`."""
        starts = []
        for i, o in zip(members, options):
            try:
                starts.append(self.check_reset_options(i, o))
            except (TypeError, ValueError) as exc:
                raise type(exc)(f"member {i}: {exc}") from None
        for i, rng, start in zip(members, rngs, starts):
            self.start_member(i, rng, start)

    def reset_member(self, i: int, rng: np.random.Generator, options: dict | None = None) -> None:
        """Start member ``i`` anew, drawing its randomisation from ``rng``.

        Options: see :meth:`check_reset_options`; a bad one raises before anything
        changes. Draws from ``rng`` in a fixed order (mass, start position,
        reference, noise stream, then a random disturbance's realisation), so equal
        generators give equal members.
        """
        self.start_member(i, rng, self.check_reset_options(i, options))

    def start_member(self, i: int, rng: np.random.Generator, start: MemberStart) -> None:
        """Start member ``i`` from options checked by :meth:`check_reset_options`.

        Bad input cannot make it fail: the options are checked, and the constructor checked the
        ranges drawn from (the lightest mass included)."""
        nominal = self.nominal[i]
        if start.params is not None:
            params = start.params
        elif self.mass_range is not None:
            params = nominal.replace(mass=float(rng.uniform(*self.mass_range)))
        else:
            params = nominal
        if start.state is not None:
            x, v, p = start.state
        elif self.start_position_range is not None:
            x = float(rng.uniform(*self.start_position_range))
            v, p = 0.0, float(params.holding_pressure(x))
        else:
            x, v, p = 0.0, 0.0, params.atmospheric_pressure
        reference = self.default_references[i] if start.reference is None else start.reference
        if isinstance(reference, RandomReference):
            reference = reference.sample(rng)
        noise_seed = int(rng.integers(0, 2**63 - 1))
        disturbance = self.default_disturbances[i] if start.disturbance is _KEEP_DEFAULT else start.disturbance
        if disturbance is not None:
            disturbance = disturbance.sample(rng)

        if params is not self.plants.params[i]:
            self.plants.set_params(i, params)
        self.plants.reset(i, x, v, p)
        self.fifo[i] = 0.0
        self.noise_rngs[i] = np.random.default_rng(noise_seed)
        self._noise_cursor[i] = _NOISE_BLOCK
        self._noise_aligned = None
        self._num_disturbed += (disturbance is not None) - (self.disturbances[i] is not None)
        self.disturbances[i] = disturbance
        self._force_cursor[i] = _FORCE_BLOCK
        self._force_next[i] = 0
        self._forces_due = True
        self.force[i] = 0.0  # none has acted yet
        self.steps[i] = 0
        self._synchronous = None
        if self.references[i] is not reference:
            self.references[i] = reference
            self._plan = None
        # Initial observation: sensors read the start state, no motion yet (saturating as in a step).
        self._draw_noise(np.array([i]))
        stroke, patm, supply = params.stroke, params.atmospheric_pressure, params.supply_pressure
        x_meas = min(max(x + self.noise[i, 0], -stroke), 2.0 * stroke)
        p_meas = min(max(p - patm + self.noise[i, 1], -patm), 2.0 * supply)
        self.sensor[i] = (x_meas, 0.0, 0.0)
        reference.evaluate_into(np.zeros(1), self.ref[i:i + 1])
        observe(self.obs[i], x_meas, 0.0, p_meas, self.ref[i, 0], self.ref[i, 1], self.ref[i, 2], 0.0,
                stroke, patm, supply, params.max_valve_area)
        self.applied[i] = 0.0
        self.rewards[i] = 0.0

    def _check_mass(self, mass, nominal: PAMParams) -> PAMParams:
        mass = as_real("options['mass']", mass, "kg")
        if not (mass > 0.0 and math.isfinite(mass)):
            raise ValueError(f"options['mass'] = {mass!r} kg is outside the allowed range (0, inf) kg")
        params = nominal.replace(mass=mass)
        try:
            plant.check_step_stability(params, self.physics_dt)
        except ValueError as exc:
            raise ValueError(f"options['mass'] = {mass!r} kg: {exc}") from None
        return params

    # ------------------------------------------------------------------- step
    def _draw_noise(self, members: np.ndarray | None = None) -> None:
        if not self.noisy:
            return
        if members is None:
            cursor = self._noise_cursor
            c = cursor.item(0)
            if self._noise_aligned is None:
                self._noise_aligned = bool((cursor == c).all())
            if c < _NOISE_BLOCK and self._noise_aligned:
                # members that reset together draw together: one slice instead of fancy indexing
                np.multiply(self._noise_block[:, c], self.noise_std, out=self.noise)
                cursor += 1
                return
            members = np.arange(self.num_members)
        for i in members[self._noise_cursor[members] >= _NOISE_BLOCK]:
            self._next_noise_block(i)
        self.noise[members] = self._noise_block[members, self._noise_cursor[members]] * self.noise_std[members]
        self._noise_cursor[members] += 1
        self._noise_aligned = None

    def _next_noise_block(self, i: int) -> None:
        """Member i's next block of standard normal sensor-noise draws from its generator."""
        self._noise_block[i] = self.noise_rngs[i].standard_normal((_NOISE_BLOCK, 2))
        self._noise_cursor[i] = 0

    def take_noise(self, out: np.ndarray) -> None:
        """The sensor noise (x [m], P [Pa]) of every member's next ``out.shape[1]`` steps into ``out``
        (N, steps, 2), taken from the members' generators as :meth:`step` takes it, so that stepping
        on after it draws what stepping through those steps would have left: for a compiled loop
        that steps the members itself (zeros where the sensors are noiseless)."""
        if not self.noisy:
            out[:] = 0.0
            return
        for i in range(self.num_members):
            done = 0
            while done < out.shape[1]:
                if self._noise_cursor[i] >= _NOISE_BLOCK:
                    self._next_noise_block(i)
                c = int(self._noise_cursor[i])
                take = min(out.shape[1] - done, _NOISE_BLOCK - c)
                np.multiply(self._noise_block[i, c:c + take], self.noise_std[i], out=out[i, done:done + take])
                self._noise_cursor[i] += take
                done += take
        self._noise_aligned = None

    @property
    def disturbed(self) -> bool:
        """Whether any member has an external force this episode."""
        return self._num_disturbed > 0

    def _next_force_blocks(self, members: np.ndarray) -> None:
        """The forces [N] of the next block of control periods (held from each period's start) of
        ``members``; those that share a disturbance and its periods share one evaluation."""
        groups: dict[tuple[int, int], list[int]] = {}
        for i in members.tolist():
            groups.setdefault((id(self.disturbances[i]), self._force_next.item(i)), []).append(i)
        for (_, k0), rows in groups.items():
            d = self.disturbances[rows[0]]
            self._force_block[rows] = 0.0 if d is None else d.forces(np.arange(k0, k0 + _FORCE_BLOCK) * self.dt)
        self._force_cursor[members] = 0
        self._force_next[members] += _FORCE_BLOCK

    def _draw_forces(self) -> None:
        """Every member's force for the period being stepped into ``force``."""
        if self._forces_due:
            self._next_force_blocks(np.flatnonzero(self._force_cursor >= _FORCE_BLOCK))
        self._forces_due = _hold_forces(self.step_values, self._force_block, self._force_cursor)

    def take_forces(self, out: np.ndarray) -> None:
        """The external forces [N] of every member's next ``out.shape[1]`` control periods into ``out``
        (N, periods), taken as :meth:`step` takes them (zeros where a member has none): for a compiled
        loop that steps the members itself."""
        if not self.disturbed:
            out[:] = 0.0
            return
        for i in range(self.num_members):
            done = 0
            while done < out.shape[1]:
                if self._force_cursor[i] >= _FORCE_BLOCK:
                    self._next_force_blocks(np.array([i]))
                c = int(self._force_cursor[i])
                take = min(out.shape[1] - done, _FORCE_BLOCK - c)
                out[i, done:done + take] = self._force_block[i, c:c + take]
                self._force_cursor[i] += take
                done += take
        self._forces_due = bool(np.any(self._force_cursor >= _FORCE_BLOCK))

    def _evaluation_plan(self) -> list[tuple[np.ndarray, Reference, bool]]:
        """Group members by shared reference; stack the unshared MultiSines into one.

        Each entry: (members, evaluator, whether all members share one reference).
        Rebuilt only after a reset changed a reference, so this is also where a step
        before the first reset is caught, at no cost to the step."""
        never = [i for i, r in enumerate(self.references) if r is None]
        if never:
            which = f" (members {never} were never reset)" if self.num_members > 1 else ""
            raise RuntimeError(f"step() called before reset(){which}: call reset() first")
        groups: dict[int, list[int]] = {}
        for i, r in enumerate(self.references):
            groups.setdefault(id(r), []).append(i)
        plan, singles = [], []
        for members in groups.values():
            ref = self.references[members[0]]
            if len(members) == 1 and isinstance(ref, MultiSine) and ref.offset.ndim == 0:
                singles.append(members[0])
            else:
                plan.append((np.array(members), ref, True))
        if len(singles) == 1:
            plan.append((np.array(singles), self.references[singles[0]], True))
        elif singles:
            plan.append((np.array(singles), MultiSine.stack([self.references[i] for i in singles]), False))
        return plan

    def step(self, action: np.ndarray) -> None:
        """Advance every member by one control period; ``action`` (N,) [mm^2], finite."""
        if self._plan is None:
            self._plan = self._evaluation_plan()
        if self._num_disturbed:  # first: a user's function that raises leaves every member as it was
            self._draw_forces()
        self.action[:] = action
        self.head = (self.head + 1) % self.fifo.shape[1]
        self.steps += 1
        if self._synchronous is None:  # members keep their relative timing until the next reset
            self._synchronous = bool(np.all(self.steps == self.steps[0]))
        shared = len(self._plan) == 1 and self._plan[0][2] and self._synchronous
        self.constants[SHARED_REF] = 1.0 if shared else 0.0
        if shared:  # one reference at one time: evaluate once, _sense copies it to every member
            self._times[0] = self.steps.item(0) * self.dt
            self._plan[0][1].evaluate_into(self._times[:1], self.ref[:1])
        else:
            np.multiply(self.steps, self.dt, out=self._times)
            for members, ref, _ in self._plan:
                out = np.empty((members.size, 3))
                ref.evaluate_into(self._times[members], out)
                self.ref[members] = out
        self._draw_noise()
        plants = self.plants
        arrays = (self.step_values, self.sensing, self.constants, plants.rows, self.fifo, self.delay_steps, self.head,
                  self.n_substeps, plants.state, plants.contact, self.obs)
        if self.num_members < plant.PARALLEL_MIN_PLANTS:
            _control_step(*arrays)
        else:  # serial or threaded, whichever the machine runs faster now (same bits)
            threads.chooser("control_step", self.num_members).run(_control_step, _control_step_parallel, *arrays)
