"""Position control of a pneumatic artificial muscle lifting a mass: scalar and vector environments."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from pam_gym.envs.rendering import steps_per_frame, video_fps
from pam_gym.physics.params import PAMParams
from pam_gym.signals.references import RandomReference, Reference
from pam_gym.simulation import Simulation
from pam_gym.task import (OBSERVATION, Sensing, TrackingReward, action_error, action_space, check_action,
                          episode_steps, observation_space, short_repr)

__all__ = ["PAMPositionEnv", "PAMPositionVectorEnv"]

_COMMON_DOC = """
    ## Description

    A Festo DMSP-40-400 pneumatic muscle hangs vertically and lifts a mass
    through a Festo MPYE proportional valve (the plant of the seed paper; the
    model is written out in ``docs/model.md``). The agent commands the signed valve opening and
    must make the contraction ``x`` follow a reference over the whole stroke
    (0 to 100 mm). Filling from a 6 bar supply is fast; venting into the
    atmosphere is about 11 times slower, so the mass descends at most at
    11-29 mm/s (see ``pam_gym.physics.analysis``).

    ## Action Space

    ``Box(-6.28, 6.28, (1,), float32)``: signed valve opening in **mm^2**
    (limit ``params.max_valve_area``). Positive fills from the supply,
    negative vents to the atmosphere, 0 closes both ports. Values outside the
    limit are saturated (``info["action_applied"]`` reports the applied
    value); NaN or infinite values raise ``ValueError``, anything that is not
    a real number (a string, a bool, a complex number, None) ``TypeError``.

    ## Observation Space

    ``Box(low, high, (8,), float32)``, physical values divided by fixed
    scales so that agents see numbers of order one (bounds: generous
    physical limits, ``pam_gym.task.observation_space``; names in
    ``env.unwrapped.observation_names``, decoding in
    ``pam_gym.task.OBSERVATION.si``). Every observation lies in the
    space: each channel saturates at its bound, as a sensor or a DAQ channel
    does at the end of its range. Within the noise ``Sensing`` allows, only
    the velocity estimate gets there (+-10 m/s), when the position noise is
    large against ``dt`` (its noise std is sqrt(2) position_noise / dt); so
    do the derivatives of a user's reference faster than 10 m/s or 1000 m/s^2:

    | idx | name                   | quantity                         | scale        |
    |-----|------------------------|----------------------------------|--------------|
    | 0   | position               | measured contraction             | 0.1 m        |
    | 1   | velocity               | velocity estimate                | 0.1 m/s      |
    | 2   | pressure               | measured gauge pressure          | 1e5 Pa (bar) |
    | 3   | reference              | r(t)                             | 0.1 m        |
    | 4   | reference_velocity     | dr/dt                            | 0.1 m/s      |
    | 5   | reference_acceleration | d2r/dt2                          | 1 m/s^2      |
    | 6   | error                  | r - measured position            | 0.01 m       |
    | 7   | previous_action        | last applied opening             | 6.28 mm^2    |

    Only what a bench can measure or a controller can know is observed: the
    measured position and pressure (with the noise of ``sensing``), a
    velocity from differentiating the measured position, the reference and
    the last action. The true state is in ``info``.

    ## Rewards

    Dimensionless, per control period:
    ``-(e / 10 mm)^2 - 0.01 (delta_a / 6.28 mm^2)^2`` with ``e`` the measured
    tracking error and ``delta_a`` the change of the applied action (weights in
    ``pam_gym.task.TrackingReward``).

    ## Starting State

    The paper's: the mass at rest on the lower stop, the muscle at
    atmospheric pressure (``step`` before the first ``reset`` raises
    ``RuntimeError``). ``start_position_range`` draws a rest position
    (pressure at equilibrium) instead; ``options={"state": (x, v, P)}`` (SI,
    P absolute) starts from a given state.

    ## Episode End

    Truncation after ``episode_seconds``. ``terminated`` is always False in
    simulation (the end stops are part of the physics, not a failure).

    ## Arguments

    | keyword              | default            | meaning                                                    |
    |----------------------|--------------------|------------------------------------------------------------|
    | params               | ``PAMParams()``    | plant parameters (``PAMParams.paper()``: model as printed) |
    | sensing              | ``Sensing.ideal()``| the loop's command delay [control periods] and sensor      |
    |                      |                    | noise (``Sensing.bench()``: the paper's bench)             |
    | dt                   | 0.001              | control period [s], in (0, 1]                              |
    | physics_dt           | ``dt``             | RK4 step [s]; ``dt`` must be a whole multiple of it        |
    | reference            | ``"sine"``         | a name in ``pam_gym.signals.named.REFERENCE_NAMES``, a     |
    |                      |                    | ``Reference`` or a ``RandomReference`` generator           |
    | episode_seconds      | 20.0               | episode length [s], > 0                                    |
    | mass_range           | None               | (low, high) kg, 0 < low <= high: mass drawn at every reset |
    | start_position_range | None               | (low, high) m within [0, stroke]: start position drawn at  |
    |                      |                    | every reset                                                |
    | velocity_filter      | 0.0                | time constant [s] of the velocity estimate's low-pass, in  |
    |                      |                    | [0, 1] (0: a plain backward difference)                    |
    | reward               | ``TrackingReward()`` | reward weights                                           |
    | compensate_deadband  | False              | jump the valve's dead band in the command path (the        |
    |                      |                    | paper's Section 6; ``PAMPositionHardware-v0``'s option)    |
    | disturbance          | None               | external force on the mass [N, positive lifting] as a      |
    |                      |                    | function of the time since reset [s]: a ``Disturbance`` of |
    |                      |                    | ``pam_gym.signals.disturbances`` or a callable of a float  |
    | render_mode          | None               | ``"human"`` or ``"rgb_array"`` (``render_fps`` = 1 / dt, a |
    |                      |                    | frame a step; a new picture every 20 ms simulated)         |

    Numbers may be numpy scalars. A bad argument raises ``TypeError`` (wrong
    type) or ``ValueError`` (out of range) naming the value, unit and range.
    The command delay counts control periods (``sensing.command_delay_periods``,
    at most ``pam_gym.task.MAX_DELAY_STEPS``), so it follows ``dt``.

    ``reset`` options: ``"reference"``, ``"state"`` (x [m], v [m/s], P [Pa abs]), ``"mass"`` [kg],
    ``"disturbance"`` (this episode's, replacing the keyword's; None: none).

    The disturbance is held over each control period, sampled at its start (``F_d(k dt)`` acts on
    ``[k dt, (k + 1) dt)``; time restarts at 0 every reset); a random one (``BandLimitedForce``
    without a seed) draws a new realisation from the reset generator at every reset, so the same
    seed gives the same force.

    ``info`` (reset and step): ``"x"`` [m], ``"v"`` [m/s], ``"p"`` [Pa abs]
    (true state), ``"reference"`` [m], ``"action_applied"`` [mm^2], ``"t"`` [s],
    ``"contact"`` (-1 lower stop, 0 free, +1 upper stop), ``"disturbance"`` [N] (the external
    force that acted over the period just stepped, like ``action_applied``; 0.0 at reset).

    ## Version History

    * v0: initial version.
"""


def _describe(sim: Simulation, env_id: str, episode_seconds: float) -> dict[str, Any]:
    params = [p.to_dict() for p in sim.member_params()]  # as drawn for this episode (mass_range)
    sensing = [s.to_dict() for s in sim.nominal_sensing]
    description = {"source": "simulation", "env": env_id, "params": params[0] if len(params) == 1 else params,
            "sensing": sensing[0] if len(sensing) == 1 else sensing,
            "dt": sim.dt, "physics_dt": sim.physics_dt, "episode_seconds": episode_seconds,
            "mass_range": sim.mass_range, "start_position_range": sim.start_position_range,
            "velocity_filter": sim.velocity_filter, "reward": repr(sim.tracking_reward),
            "compensate_deadband": sim.compensate_deadband,
            "default_references": sorted({repr(r) for r in sim.default_references})}
    if any(d is not None for d in sim.default_disturbances):  # (absent without one: older descriptions stay)
        disturbances = [None if d is None else repr(d) for d in sim.default_disturbances]
        description["disturbance"] = disturbances[0] if len(disturbances) == 1 else disturbances
    return description


def _render_mode(render_mode: str | None, modes: list[str]) -> str | None:
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"render_mode = {render_mode!r} is not one of {modes} or None")
    return render_mode


class PAMPositionEnv(gym.Env[np.ndarray, np.ndarray]):
    __doc__ = "Position control of one pneumatic artificial muscle (``PAMPosition-v0``).\n" + _COMMON_DOC

    # render_fps: a frame per step at the default dt (each instance sets its own, 1 / dt)
    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 1000}

    def __init__(self, params: PAMParams | None = None, dt: float = 1e-3,
                 reference: str | Reference | RandomReference = "sine", episode_seconds: float = 20.0,
                 render_mode: str | None = None, mass_range: tuple[float, float] | None = None,
                 start_position_range: tuple[float, float] | None = None, physics_dt: float | None = None,
                 velocity_filter: float = 0.0, reward: TrackingReward | None = None,
                 compensate_deadband: bool = False, sensing: Sensing | None = None, disturbance=None) -> None:
        if params is not None and not isinstance(params, PAMParams):
            hint = {dict: " (from a dict: PAMParams.from_dict(...))",
                    list: " (a list of parameter sets is for PAMPositionVectorEnv)"}.get(type(params), "")
            raise TypeError(f"params = {short_repr(params)} must be a pam_gym.PAMParams or None, "
                            f"got {type(params).__name__}{hint}")
        if sensing is not None and not isinstance(sensing, Sensing):
            hint = {dict: " (from a dict: Sensing.from_dict(...))",
                    list: " (a list of sensings is for PAMPositionVectorEnv)"}.get(type(sensing), "")
            raise TypeError(f"sensing = {short_repr(sensing)} must be a pam_gym.Sensing or None, "
                            f"got {type(sensing).__name__}{hint}")
        self.params = PAMParams() if params is None else params
        self.sim = Simulation(self.params, 1, dt=dt, physics_dt=physics_dt, reference=reference,
                              mass_range=mass_range, start_position_range=start_position_range,
                              velocity_filter=velocity_filter, reward=reward,
                              compensate_deadband=compensate_deadband, sensing=sensing, disturbance=disturbance)
        self.sensing = self.sim.nominal_sensing[0]
        self.dt = self.sim.dt
        self.episode_steps = episode_steps(episode_seconds, self.dt)
        self.episode_seconds = self.episode_steps * self.dt
        self.render_mode = _render_mode(render_mode, self.metadata["render_modes"])
        self.metadata = {**type(self).metadata, "render_fps": video_fps(self.dt)}
        self.action_space = action_space(self.params.max_valve_area)
        self.observation_space = observation_space(self.params)
        self.observation_names = OBSERVATION.names
        self.observation_layout = OBSERVATION
        self.num_members = 1
        self.stroke = self.params.stroke
        self._limit = float(self.action_space.high[0])
        self.valve_limit = self.params.max_valve_area * 1e6  # [mm^2], what the plant saturates to
        self.compensate_deadband = self.sim.compensate_deadband  # as PAMPositionHardware-v0 names it
        self._action = np.zeros(1)
        self._renderer = None
        self._frame: np.ndarray | None = None
        self._frame_step: int | None = None  # the step the last picture shows (None: draw at the next render)

    has_true_state = True

    @property
    def reference(self) -> Reference:
        """The reference of the current episode."""
        return self.sim.references[0]

    def current_references(self) -> tuple[Reference]:
        """The reference of the current episode, as a tuple of one (the PAM interface)."""
        return (self.sim.references[0],)

    def describe(self) -> dict[str, Any]:
        """The plant and the options, JSON-serialisable (copied into every recording)."""
        return _describe(self.sim, "PAMPosition-v0", self.episode_seconds)

    @property
    def state(self) -> np.ndarray:
        """True plant state (x [m], v [m/s], P [Pa abs], spool [m^2]), a copy."""
        return self.sim.state[0, :4].copy()

    def _info(self) -> dict[str, Any]:
        sim = self.sim
        x, v, p = sim.state[0, :3].tolist()
        return {"x": x, "v": v, "p": p, "reference": sim.ref.item(0, 0), "action_applied": sim.applied.item(0),
                "t": sim.steps.item(0) * self.dt, "contact": sim.contact.item(0), "disturbance": sim.force.item(0)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        start = self.sim.check_reset_options(0, options)  # a bad option raises before the generator is reseeded
        super().reset(seed=seed)
        self.sim.start_member(0, self.np_random, start)
        self._frame_step = None
        if self.render_mode == "human":
            self.render()
        return self.sim.obs[0].copy(), self._info()

    def step(self, action):
        a = check_action(action, self._limit)
        if self.sim.steps.item(0) >= self.episode_steps:
            raise RuntimeError("the episode is over (truncated); call reset() before step()")
        self._action[0] = a
        self.sim.step(self._action)
        truncated = self.sim.steps.item(0) >= self.episode_steps
        if self.render_mode == "human":
            self.render()
        return self.sim.obs[0].copy(), self.sim.rewards.item(0), False, truncated, self._info()

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        from pam_gym.envs.rendering import MuscleRenderer  # (pygame only when drawing)

        every = steps_per_frame(self.dt)
        if self._renderer is None:
            self._renderer = MuscleRenderer(self.params, human=self.render_mode == "human", fps=1.0 / (every * self.dt))
        step = int(self.sim.steps[0])
        # A picture every few steps (drawing each 1 ms step would be far slower than real time); in between,
        # rgb_array returns the last one again: a recorder's frame per step at render_fps = 1 / dt keeps time.
        if self._frame_step is not None and 0 <= step - self._frame_step < every:
            return self._frame if self.render_mode == "rgb_array" else None
        self._frame_step = step
        s = self.sim.state[0]
        frame = self._renderer.draw(x=s[0], p=s[2], reference=self.sim.ref[0, 0], action=self.sim.applied[0],
                                    t=step * self.dt)
        if frame is not None:
            frame.flags.writeable = False  # returned for several steps: one picture, shared
        self._frame = frame
        return frame

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_renderer"] = None  # a pygame surface or window belongs to one env: a copy draws its own
        state["_frame"], state["_frame_step"] = None, None
        return state


class PAMPositionVectorEnv(VectorEnv):
    __doc__ = ("N muscles in one batched simulation (the native vector version of ``PAMPosition-v0``).\n\n"
               "    Sub-environment i reset with ``seed`` follows exactly the trajectory of the scalar\n"
               "    environment reset with ``seed + i`` (as with Gymnasium's SyncVectorEnv, in each of its\n"
               "    ``autoreset_mode``s). ``NEXT_STEP`` (the default): the step after a truncation resets that\n"
               "    sub-environment and ignores its action. ``SAME_STEP``: the truncating step resets it and\n"
               "    returns the reset observation, the last one in ``info[\"final_obs\"]`` and its info in\n"
               "    ``info[\"final_info\"]``. ``DISABLED``: the caller resets it with\n"
               "    ``reset(options={\"reset_mask\": ...})``; stepping it before raises ``RuntimeError``.\n"
               "    ``params`` may also be a list of N parameter sets (a scenario grid), ``reference`` a list of\n"
               "    N references.\n"
               "    ``info`` holds arrays of shape (N,) with the keys of the scalar env. Reset options\n"
               "    apply to every sub-environment; ``options={\"per_env\": [dict, ...]}`` gives each its\n"
               "    own, and ``\"reset_mask\"`` resets only some. A reset is all or nothing: a bad option\n"
               "    or seed for any sub-environment raises before any is reset (a seed of None keeps that\n"
               "    sub-environment's generator). ``info`` after a partial reset holds\n"
               "    every member's current values (masks all True). With a list of\n"
               "    ``params`` the observation space is the union of their bounds; ``sensing`` may be a\n"
               "    list of N too, and so may ``disturbance`` (one per member, None for none; a single one is\n"
               "    every member's, each evaluating it at its own episode time and drawing its own realisation\n"
               "    of a random one).\n" + _COMMON_DOC)

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1000, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, params: PAMParams | list[PAMParams] | None = None, dt: float = 1e-3,
                 reference: str | Reference | RandomReference | list[str | Reference | RandomReference] = "sine",
                 episode_seconds: float = 20.0,
                 render_mode: str | None = None, mass_range: tuple[float, float] | None = None,
                 start_position_range: tuple[float, float] | None = None, physics_dt: float | None = None,
                 velocity_filter: float = 0.0, reward: TrackingReward | None = None,
                 compensate_deadband: bool = False, sensing: Sensing | list[Sensing] | None = None,
                 disturbance=None, autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP) -> None:
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(f"autoreset_mode = {autoreset_mode!r} is not one of "
                             f"{[m.value for m in AutoresetMode]}") from None
        if isinstance(num_envs, (bool, np.bool_)) or not isinstance(num_envs, (int, np.integer)):
            raise TypeError(f"num_envs = {num_envs!r} must be a positive integer, got {type(num_envs).__name__}")
        if num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r} is outside the allowed range [1, inf)")
        self.num_envs = int(num_envs)
        params = PAMParams() if params is None else params
        self.sim = Simulation(params, self.num_envs, dt=dt, physics_dt=physics_dt, reference=reference,
                              mass_range=mass_range, start_position_range=start_position_range,
                              velocity_filter=velocity_filter, reward=reward,
                              compensate_deadband=compensate_deadband, sensing=sensing, disturbance=disturbance)
        self.params = self.sim.nominal[0]
        self.sensing = self.sim.nominal_sensing[0]
        self.dt = self.sim.dt
        self.episode_steps = episode_steps(episode_seconds, self.dt)
        self.episode_seconds = self.episode_steps * self.dt
        self.render_mode = _render_mode(render_mode, self.metadata["render_modes"])
        self.metadata = {**type(self).metadata, "render_fps": video_fps(self.dt), "autoreset_mode": self.autoreset_mode}
        self.single_action_space = action_space(min(p.max_valve_area for p in self.sim.nominal))
        self.single_observation_space = observation_space(list(set(self.sim.nominal)))
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.observation_names = OBSERVATION.names
        self.observation_layout = OBSERVATION
        self.num_members = self.num_envs
        self.stroke = np.array([p.stroke for p in self.sim.nominal])
        self.valve_limit = np.array([p.max_valve_area * 1e6 for p in self.sim.nominal])  # [mm^2]
        self.compensate_deadband = self.sim.compensate_deadband
        self._limit = float(self.single_action_space.high[0])
        self._rngs: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)
        self._all_true = np.ones(self.num_envs, dtype=bool)
        self._all_true.flags.writeable = False
        self._no_force = np.zeros(self.num_envs)  # info["disturbance"] without one (shared, so read-only)
        self._no_force.flags.writeable = False
        self._action_shapes = ((self.num_envs, 1), (self.num_envs,))
        # Gymnasium's vector-env convention: "_key" marks the members each info entry is valid for
        self._info_masks = {"_" + key: self._all_true
                            for key in ("x", "v", "p", "reference", "action_applied", "t", "contact", "disturbance")}
        self._renderers: list = []

    @property
    def np_random(self) -> list[np.random.Generator]:  # one generator per sub-environment
        return self._rngs

    has_true_state = True

    def current_references(self) -> tuple[Reference, ...]:
        """The reference of each sub-environment in its current episode."""
        return tuple(self.sim.references)

    def describe(self) -> dict[str, Any]:
        """The plants and the options, JSON-serialisable (copied into every recording)."""
        return _describe(self.sim, "PAMPosition-v0 (vector)", self.episode_seconds)

    def _info(self) -> dict[str, Any]:
        sim = self.sim
        x, v, p = sim.state[:, :3].T.copy()  # one copy, three contiguous rows
        info = {"x": x, "v": v, "p": p, "reference": sim.ref[:, 0].copy(), "action_applied": sim.applied.copy(),
                "t": sim.steps * self.dt, "contact": sim.contact.astype(np.int64),
                "disturbance": sim.force.copy() if sim.disturbed else self._no_force}
        info.update(self._info_masks)
        return info

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        # All or nothing: everything is checked (and new generators made) before any member changes.
        if options is not None and not isinstance(options, dict):
            raise TypeError(f"options = {options!r} must be a dict or None")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        mask = self._all_true if mask is None else np.asarray(mask, dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"options['reset_mask'] has shape {mask.shape}, expected ({self.num_envs},)")
        members = np.flatnonzero(mask).tolist()
        rngs = [self._rngs[i] for i in members]
        if seed is not None:
            if isinstance(seed, (int, np.integer)):
                seeds = [int(seed) + i for i in range(self.num_envs)]
            elif isinstance(seed, (list, tuple, np.ndarray)):
                seeds = [int(s) if isinstance(s, np.integer) else s for s in seed]  # Gymnasium takes Python ints
            else:
                raise TypeError(f"seed = {seed!r} must be an int, a list of {self.num_envs} ints (or None) or None")
            if len(seeds) != self.num_envs:
                raise ValueError(f"{len(seeds)} seeds given for {self.num_envs} sub-environments")
            rngs = [rng if seeds[i] is None else seeding.np_random(seeds[i])[0] for i, rng in zip(members, rngs)]
        per_env = options.pop("per_env", None)
        if per_env is not None:
            if not isinstance(per_env, (list, tuple)):
                raise TypeError(f"options['per_env'] = {short_repr(per_env)} must be a list of {self.num_envs} "
                                "dicts (or None), one per sub-environment")
            if len(per_env) != self.num_envs:
                raise ValueError(f"options['per_env'] has {len(per_env)} entries for {self.num_envs} "
                                 "sub-environments")
            for i, entry in enumerate(per_env):
                if entry is not None and not isinstance(entry, dict):
                    raise TypeError(f"options['per_env'][{i}] = {entry!r} must be a dict or None")
        member_options = [options if per_env is None else {**options, **(per_env[i] or {})} for i in members]
        self.sim.reset_members(members, rngs, member_options)
        for i, rng in zip(members, rngs):
            self._rngs[i] = rng
        self._needs_reset[mask] = False
        return self.sim.obs.copy(), self._info()

    def step(self, actions):
        shapes = self._action_shapes
        if type(actions) is np.ndarray and actions.dtype.kind == "f" and actions.shape in shapes:
            actions = actions.reshape(self.num_envs)  # a policy's float array: the plant's buffer converts it
        else:
            given = actions
            try:
                actions = np.asarray(actions)
            except ValueError:  # ragged nesting
                raise action_error(given, self._limit, actions=True) from None
            if actions.dtype.kind not in "fiu":  # bool, complex, str, None (object) are no valve openings
                raise action_error(given, self._limit, actions=True)
            actions = actions.astype(np.float64, copy=False)
            if actions.shape not in shapes:
                raise ValueError(f"actions have shape {actions.shape}, expected ({self.num_envs}, 1) in mm^2")
            actions = actions.reshape(self.num_envs)
        if not math.isfinite(actions.sum()) and not np.isfinite(actions).all():  # one reduction when all is well
            i = int(np.argmin(np.isfinite(actions)))
            raise ValueError(f"actions[{i}] = {float(actions[i])!r} mm^2 is not finite; valve openings must be "
                             f"numbers in [{-self._limit:g}, {self._limit:g}] mm^2 (values outside are saturated)")
        sim = self.sim
        mode = self.autoreset_mode
        pending = np.count_nonzero(self._needs_reset)  # (cheaper than .any() on small arrays)
        if pending and mode is AutoresetMode.DISABLED:
            raise RuntimeError(f"sub-environments {np.flatnonzero(self._needs_reset).tolist()} are truncated; "
                               "reset them with reset(options={'reset_mask': ...}) before step() "
                               "(autoreset_mode DISABLED)")
        sim.step(actions)
        rewards = sim.rewards.copy()
        truncated = sim.steps >= self.episode_steps
        if pending:  # NEXT_STEP: the members truncated last step start again, their action ignored
            for i in np.flatnonzero(self._needs_reset):
                sim.reset_member(int(i), self._rngs[i])
            rewards[self._needs_reset] = 0.0
            truncated[self._needs_reset] = False
        terminated = np.zeros(self.num_envs, dtype=bool)
        if mode is AutoresetMode.SAME_STEP and np.count_nonzero(truncated):
            # as SyncVectorEnv: the last observation and info under "final_obs" and "final_info", masked by
            # the members that ended; the info is the reset one for those, the step's for the others
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(truncated).tolist():
                final_obs[i] = sim.obs[i].copy()
            final_info = self._info()
            final_info.update({key: truncated.copy() for key in self._info_masks})
            for i in np.flatnonzero(truncated).tolist():
                sim.reset_member(i, self._rngs[i])
            info = self._info()
            info.update(final_obs=final_obs, _final_obs=truncated.copy(), final_info=final_info,
                        _final_info=truncated.copy())
            return sim.obs.copy(), rewards, terminated, truncated, info
        self._needs_reset = truncated.copy()
        return sim.obs.copy(), rewards, terminated, truncated, self._info()

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        from pam_gym.envs.rendering import MuscleRenderer

        sim = self.sim
        if not self._renderers:
            self._renderers = [MuscleRenderer(p, human=False, fps=self.metadata["render_fps"]) for p in sim.nominal]
        s = sim.state
        return tuple(r.draw(x=s[i, 0], p=s[i, 2], reference=sim.ref[i, 0], action=sim.applied[i],
                            t=float(sim.steps[i]) * self.dt) for i, r in enumerate(self._renderers))

    def close_extras(self, **kwargs):
        for r in self._renderers:
            r.close()
        self._renderers = []

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_renderers"] = []  # pygame surfaces belong to one env: a copy draws its own
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._all_true.flags.writeable = False  # shared by every info dict; copies come back writeable
        self._no_force.flags.writeable = False
