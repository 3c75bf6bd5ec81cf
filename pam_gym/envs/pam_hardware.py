"""The PAM position task on a bench: ``PAMPositionHardware-v0``, through a voltage-level DAQ backend."""

from __future__ import annotations

import math
import os
import threading
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from pam_gym.hardware.backend import DaqBackend, DaqError, DaqSample
from pam_gym.hardware.bench import EXCITATION_FILTER, CalibratedBench
from pam_gym.hardware.calibration import Calibration
from pam_gym.hardware.emulated import EmulatedBench
from pam_gym.hardware.episode import EpisodeBuffer
from pam_gym.hardware.loop import TickLoop
from pam_gym.hardware.safety import EXIT_GUARD, FAULT_NAMES, SOFTWARE_FAULTS, BenchFault, SafetyConfig, SafetyMonitor
from pam_gym.physics.params import PAMParams
from pam_gym.recording import Recording
from pam_gym.signals.references import RandomReference, Reference
from pam_gym.task import (OBSERVATION, Sensing, TrackingReward, action_space, as_real, check_action, check_flag,
                          check_reward, check_velocity_filter, episode_steps, observation_space, observe,
                          resolve_reference, short_repr, velocity_alpha)

__all__ = ["PAMPositionHardwareEnv", "BACKENDS", "EXCITATION_FILTER"]

BACKENDS = ("emulated", "remote", "nidaqmx")
#: A reset's settle test, as fractions of the transmitter's span: every gauge pressure of the window
#: below SETTLED_PRESSURE of it, and its trend below SETTLED_PRESSURE_RATE of it per second.
SETTLED_PRESSURE = 0.02
SETTLED_PRESSURE_RATE = 0.005

def _check_bench_sensing(sensing, backend) -> Sensing:
    """The hardware env's ``sensing`` (see its docstring): a given emulated bench's own by default."""
    if sensing is None:
        return backend.sensing if isinstance(backend, EmulatedBench) else Sensing.bench()
    if not isinstance(sensing, Sensing):
        raise TypeError(f"sensing = {short_repr(sensing)} must be a pam_gym.Sensing or None")
    if isinstance(backend, EmulatedBench) and sensing != backend.sensing:
        raise ValueError(f"sensing = {sensing!r} is not the given EmulatedBench's own {backend.sensing!r}: pass "
                         "sensing=None, or build the bench with EmulatedBench(..., sensing=...)")
    return sensing


class PAMPositionHardwareEnv(gym.Env[np.ndarray, np.ndarray]):
    """Position control of the pneumatic muscle on a bench (``PAMPositionHardware-v0``).

    The same task as ``PAMPosition-v0`` (the same action and observation spaces,
    observation names, reward and ``info`` keys, and the PAM environment
    interface of :mod:`pam_gym.envs.interface` with ``has_true_state = False``),
    played on a bench through a :class:`~pam_gym.hardware.backend.DaqBackend`, so
    a policy tuned in simulation runs on the bench by changing one line::

        env = gym.make("PAMPosition-v0", params=PAMParams.bench(), sensing=Sensing.bench(), dt=0.005)
        env = gym.make("PAMPositionHardware-v0", backend="emulated")           # the emulated bench
        env = gym.make("PAMPositionHardware-v0", backend="nidaqmx", config="bench.json",
                       calibration="calibration.json")                          # the real one

    ## Spaces, reward

    As ``PAMPosition-v0`` (``Box(-6.28, 6.28, (1,))`` mm^2; the 8 scaled
    measurements of ``pam_gym.task``; ``-(e / 10 mm)^2 - 0.01 (da / 6.28)^2``).
    The position is the calibrated potentiometer (ratiometric to its filtered
    excitation), the pressure the calibrated 4-20 mA transmitter, the velocity a
    backward difference of the measured position over the measured period through
    a first-order low-pass of time constant ``velocity_filter`` (0: none, the
    simulation's default).

    ## Timing

    Each ``step`` writes the command, sleeps to the next absolute deadline of the
    backend's clock, reads the inputs and checks them (:mod:`pam_gym.hardware.realtime`).
    ``info`` adds ``period``, ``lateness`` and ``slack`` [s], ``overruns`` (late or skipped
    ticks this episode), ``missed_deadlines`` (ticks whose work overran the next deadline,
    or skipped: see :mod:`pam_gym.hardware.realtime`), ``fault`` (None or a name), ``valve_volts`` [V] and ``contact``
    (estimated from the measured position: within 2 mm of a stop). ``disturbance`` is 0.0:
    the external force the environment applies, and a bench applies none (what a person may
    push with is not measured, so recordings of a bench carry no ``disturbance`` channel).

    ## Safety

    :mod:`pam_gym.hardware.safety`: checked every tick; a fault is latched, puts the valve
    at the safe voltage, terminates the episode with ``info["fault"]`` naming it, and the
    next ``step`` raises ``BenchFault`` until ``reset``. Every end of an episode (truncation,
    a fault, ``close()``, a new ``reset``) puts the valve safe first: between episodes the mass
    comes down. Any exception in ``step``/``reset``, Ctrl-C, SIGTERM and interpreter exit go safe.

    Faults of the program driving the env (``watchdog``, ``interrupted``, ``exception``) clear
    on ``reset``; every fault the bench or the machine reported needs an acknowledgement by
    name, ``reset(options={"acknowledge": "neutral_shift"})``, once its cause has been seen to
    (until then ``reset`` raises ``BenchFault`` saying so). ``fault`` is the latched fault.

    A recording that cannot be written is kept (``unsaved_recordings``, and
    ``episode_recording()`` until the next reset) with a warning. The env cannot be copied or
    pickled (it holds a device), and a closed env says so on ``step``/``reset``.

    ## Starting state

    ``reset`` goes safe (venting), waits until the mass has settled on the lower stop
    (still for ``settle_seconds`` with the muscle vented; ``stuck_mass`` after
    ``settle_timeout``), checks the zero against the calibration (a warning beyond
    0.5 mm, ``stuck_mass`` beyond ``zero_tolerance``), then starts the episode. Reset
    options: ``"reference"``, ``"acknowledge"`` (above); ``"state"`` and ``"mass"`` cannot be
    set on a bench. An over-pressure while settling is ``over_pressure``.

    ## Arguments

    | keyword              | default            | meaning                                                     |
    |----------------------|--------------------|-------------------------------------------------------------|
    | backend              | ``"emulated"``     | ``"emulated"``, ``"remote"``, ``"nidaqmx"`` or a DaqBackend   |
    | dt                   | 0.005              | control period [s]                                          |
    | reference            | ``"sine"``         | as ``PAMPosition-v0``                                       |
    | episode_seconds      | 20.0               | episode length [s]                                          |
    | calibration          | None               | a ``Calibration`` or a path; None: measured on the emulated |
    |                      |                    | bench at construction (required for the other backends)    |
    | params               | ``bench()``        | the nominal plant (stroke, valve limit, bounds; the         |
    |                      |                    | emulated bench's plant; the valve check's model)            |
    | sensing              | ``Sensing.bench()``| the loop's command delay [control periods] and the sensor   |
    |                      |                    | noise (set on the emulated bench, stated on a real one)     |
    | velocity_filter      | 0.0                | velocity estimate's time constant [s], in [0, 1]            |
    | reward               | ``TrackingReward()`` | reward weights                                            |
    | compensate_deadband  | False              | jump the valve's dead band (the paper's Section 6); False,  |
    |                      |                    | as in ``PAMPosition-v0``, leaves it in the loop              |
    | clock                | ``"virtual"``      | emulated only: ``"virtual"`` (fast, bit-for-bit per seed),  |
    |                      |                    | ``"real"`` (a dry run in real time) or a clock object       |
    | seed                 | 0                  | emulated only: the sensor noise's seed (``reset(seed=...)`` |
    |                      |                    | restarts it from the env's generator)                       |
    | truth                | None               | emulated only: a ``BenchTruth``                              |
    | host, port           | 127.0.0.1, None    | remote only: the ``pam-gym emulator`` to reach              |
    | config               | None               | nidaqmx only: the card's configuration file                 |
    | recording_dir        | None               | folder for one recording per episode (None: none written)   |
    | watchdog_periods     | 4                  | ``step`` later than this many periods: fault ``watchdog``   |
    | first_action_timeout | 1.0                | [s] allowed for the first ``step`` after ``reset`` (the      |
    |                      |                    | valve is safe meanwhile): a slow first policy call          |
    | late_tolerance       | 0.2 dt             | lateness [s] that counts a tick as late                     |
    | max_consecutive_late | 10                 | late ticks in a row before fault ``latency_spike``          |
    | max_lateness         | 4 dt               | one tick later than this [s]: ``latency_spike``             |
    | settle_timeout       | 30.0               | [s] for the mass to settle in ``reset``                     |
    | settle_seconds       | 0.5                | [s] it must stay still                                      |
    | settle_speed         | 5e-4               | [m/s] below which it is still                               |
    | zero_tolerance       | 0.002              | [m] settled position allowed from the calibrated zero       |
    | safety               | ``SafetyConfig()`` | thresholds of the per-tick checks                           |
    | realtime_priority    | None               | real clock: ``SCHED_FIFO`` priority (1-99, Linux) of the     |
    |                      |                    | thread running the episode, the watchdog's one above it     |

    ``realtime_priority`` (see :class:`~pam_gym.hardware.realtime.RealtimeThreads`) runs the
    loop as real-time back-ends do: at the default scheduling a tick waits for a core whenever
    other work holds them all. It holds from ``reset`` to the episode's end, on the real clock
    only; a process that may not use it is told so at construction.

    ``sensing`` (a :class:`~pam_gym.task.Sensing`, default ``Sensing.bench()``, or a given
    ``EmulatedBench``'s own): its ``command_delay_periods`` is the valve latency the safety check's
    model assumes and, on ``backend="emulated"``, the emulated bench's (in periods of ``dt``). Its
    noise is the sensors': on ``backend="emulated"`` what the emulated sensors add; on a real bench
    the sensors bring their own, which cannot be set: it is only stated, in ``describe()`` and so in
    every recording (identification weighs the residuals by it).

    The default clock of the emulated bench is virtual: tests and the judged
    comparisons with the simulation are then fast and reproducible bit for bit;
    ``clock="real"`` rehearses a bench run (pacing, the watchdog thread) in real time.

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": []}
    has_true_state = False

    def __init__(self, backend: str | DaqBackend = "emulated", *, dt: float = 5e-3,
                 reference: str | Reference | RandomReference = "sine", episode_seconds: float = 20.0,
                 calibration: Calibration | str | os.PathLike | None = None, params: PAMParams | None = None,
                 velocity_filter: float = 0.0, reward: TrackingReward | None = None,
                 compensate_deadband: bool = False, sensing: Sensing | None = None, clock: Any = "virtual",
                 seed: int | None = 0, truth: Any = None,
                 host: str = "127.0.0.1", port: int | None = None, config: str | os.PathLike | None = None,
                 recording_dir: str | os.PathLike | None = None, watchdog_periods: float = 4.0,
                 first_action_timeout: float = 1.0, late_tolerance: float | None = None,
                 max_consecutive_late: int = 10, max_lateness: float | None = None, settle_timeout: float = 30.0,
                 settle_seconds: float = 0.5, settle_speed: float = 5e-4, zero_tolerance: float = 2e-3,
                 safety: SafetyConfig | None = None, realtime_priority: int | None = None,
                 render_mode: str | None = None) -> None:
        self._closed = True  # until the bench exists
        self._running = False
        if render_mode is not None:
            raise ValueError(f"render_mode = {render_mode!r}: the hardware environment does not render (None)")
        dt = as_real("dt", dt, "s")
        if not (math.isfinite(dt) and 1e-4 <= dt <= 1.0):
            raise ValueError(f"dt = {dt!r} s is outside the allowed range [0.0001, 1] s")
        self.episode_steps = episode_steps(episode_seconds, dt)
        self.velocity_filter = check_velocity_filter(velocity_filter)
        if params is not None and not isinstance(params, PAMParams):
            raise TypeError(f"params = {short_repr(params)} must be a pam_gym.PAMParams or None")
        self.tracking_reward = check_reward(reward)
        checked = {}
        for name, value, low in (("watchdog_periods", watchdog_periods, 1.0), ("settle_timeout", settle_timeout, 0.0),
                                 ("settle_seconds", settle_seconds, 0.0), ("settle_speed", settle_speed, 0.0),
                                 ("zero_tolerance", zero_tolerance, 0.0),
                                 ("first_action_timeout", first_action_timeout, 0.0)):
            checked[name] = as_real(name, value, "SI units")
            if not (math.isfinite(checked[name]) and checked[name] >= low and checked[name] > 0.0):
                raise ValueError(f"{name} = {value!r} is outside the allowed range "
                                 + ("(0, inf)" if low == 0.0 else f"[{low:g}, inf)"))
        self.dt = dt
        self.params = PAMParams.bench() if params is None else params
        self.sensing = _check_bench_sensing(sensing, backend)
        self.episode_seconds = self.episode_steps * dt
        self.compensate_deadband = check_flag("compensate_deadband", compensate_deadband)
        self.watchdog_timeout = checked["watchdog_periods"] * dt
        self.first_action_timeout = max(checked["first_action_timeout"], self.watchdog_timeout)
        self.settle_timeout, self.settle_seconds = checked["settle_timeout"], checked["settle_seconds"]
        self.settle_speed, self.zero_tolerance = checked["settle_speed"], checked["zero_tolerance"]
        self.safety_config = SafetyConfig() if safety is None else safety
        if not isinstance(self.safety_config, SafetyConfig):
            raise TypeError(f"safety = {short_repr(safety)} must be a pam_gym.hardware.safety.SafetyConfig or None")
        self.episode = EpisodeBuffer(self.episode_steps, recording_dir)
        self.recording_dir = self.episode.recording_dir
        self.default_reference = resolve_reference(reference, self.params)

        self.action_space = action_space(self.params.max_valve_area)
        self.observation_space = observation_space(self.params)
        self.observation_layout = OBSERVATION
        self.observation_names = OBSERVATION.names
        self.num_members = 1
        self.stroke = self.params.stroke
        self.valve_limit = self.params.max_valve_area * 1e6  # [mm^2]

        if calibration is None and backend != "emulated":
            raise ValueError("calibration = None is only for backend='emulated'; measure the bench with "
                             "`pam-gym calibrate` and pass calibration=PATH")
        self.backend = self._make_backend(backend, clock, seed, truth, host, port, config)
        self._closed = False
        EXIT_GUARD.register(self)
        self.loop: TickLoop | None = None
        try:
            self.bench = CalibratedBench(self.backend, calibration, self.params)
            self.calibration = self.bench.calibration
            self.clock = self.backend.clock
            rate = getattr(getattr(self.backend, "config", None), "sample_clock_rate", None)
            if rate is not None and not math.isclose(dt, 1.0 / rate, rel_tol=1e-9):
                raise ValueError(f"dt = {dt!r} s must be the card's sample clock period 1 / {rate:g} Hz = "
                                 f"{1.0 / rate:g} s (sample_clock_rate_Hz in the configuration)")
            self.loop = TickLoop(self.clock, dt, watchdog_timeout=self.watchdog_timeout,
                                 first_action_timeout=self.first_action_timeout, late_tolerance=late_tolerance,
                                 max_consecutive_late=max_consecutive_late, max_lateness=max_lateness,
                                 hardware_paced=self.backend.hardware_paced, realtime_priority=realtime_priority,
                                 trip=self._watchdog_trip)
        except BaseException:
            self.close()
            raise
        self.pacer = self.loop.pacer
        self.monitor = SafetyMonitor(self.calibration, self.params, dt, self.safety_config,
                                     command_delay_periods=self.sensing.command_delay_periods)
        self.tracking_reward(0.0, 0.0)  # loads its compiled code now: inside the first tick it tripped the watchdog
        self._alpha = velocity_alpha(self.velocity_filter, dt)
        self._ref_out = np.zeros((1, 3))
        self._ref_t = np.zeros(1)
        self._saved = True
        self._fault: str | None = None
        self._fault_message = ""
        self._fault_reported = False
        self._acknowledged: str | None = None
        self._episode = 0
        self.reference: Reference | None = None
        self._obs = np.zeros(8, dtype=np.float32)
        self._info: dict[str, Any] = {}

    # ------------------------------------------------------------------ construction
    def _make_backend(self, backend, clock, seed, truth, host, port, config) -> DaqBackend:
        if isinstance(backend, DaqBackend):
            return backend
        if backend == "emulated":
            return EmulatedBench(self.params, truth, sensing=self.sensing, control_period=self.dt, clock=clock,
                                 seed=seed, watchdog_timeout=self.watchdog_timeout)
        if backend == "remote":
            from pam_gym.hardware.remote import RemoteBackend

            if port is None:
                raise ValueError("backend='remote' needs port= (the port `pam-gym emulator` listens on)")
            return RemoteBackend(host=host, port=port)
        if backend == "nidaqmx":
            from pam_gym.hardware.nidaq import NidaqBackend

            if config is None:
                raise ValueError("backend='nidaqmx' needs config=PATH (the card's channel configuration file)")
            return NidaqBackend.from_config(config)
        raise ValueError(f"backend = {short_repr(backend)} must be one of {list(BACKENDS)} or a DaqBackend")

    def __reduce_ex__(self, protocol):
        raise TypeError(f"PAMPositionHardwareEnv on {type(self.backend).__name__} cannot be copied or pickled: "
                        "it holds a bench (a device, its lock and threads); make another env instead")

    def __deepcopy__(self, memo):
        self.__reduce_ex__(2)

    # ------------------------------------------------------------------ the interface
    def current_references(self) -> tuple[Reference]:
        """The reference of the current episode, as a tuple of one (the PAM interface)."""
        if self.reference is None:
            raise RuntimeError("no episode yet: call reset() first")
        return (self.reference,)

    def describe(self) -> dict[str, Any]:
        """The bench, its calibration and the options, JSON-serialisable (copied into every recording)."""
        pacer = self.loop.pacer
        return {"source": "hardware", "env": "PAMPositionHardware-v0", "backend": type(self.backend).__name__,
                "backend_repr": repr(self.backend), "params": self.params.to_dict(), "sensing": self.sensing.to_dict(),
                "calibration": self.calibration.to_json(), "dt": self.dt, "episode_seconds": self.episode_seconds,
                "velocity_filter": self.velocity_filter, "excitation_filter": EXCITATION_FILTER,
                "reward": repr(self.tracking_reward), "compensate_deadband": self.compensate_deadband,
                "default_reference": repr(self.default_reference),
                "timing": {"late_tolerance": pacer.tolerance, "max_lateness": pacer.max_lateness,
                           "max_consecutive_late": pacer.max_consecutive_late,
                           "watchdog_timeout": self.watchdog_timeout,
                           "first_action_timeout": self.first_action_timeout, "clock": type(self.clock).__name__,
                           "realtime_priority": None if self.loop.realtime is None else self.loop.realtime.priority},
                "reset": {"settle_timeout": self.settle_timeout, "settle_seconds": self.settle_seconds,
                          "settle_speed": self.settle_speed, "zero_tolerance": self.zero_tolerance},
                "safety": {k: getattr(self.safety_config, k) for k in self.safety_config.__dataclass_fields__}}

    @property
    def fault(self) -> str | None:
        """The latched fault's name, or None."""
        return self._fault

    @property
    def last_recording_path(self) -> Path | None:
        """The file of the last episode written (None before one)."""
        return self.episode.last_path

    @property
    def unsaved_recordings(self) -> list[Recording]:
        """Recordings whose save failed, kept in memory (oldest first)."""
        return self.episode.unsaved

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._check_open()
        reference, acknowledged = self._check_options(options)
        super().reset(seed=seed)
        self._end_episode("reset")
        self._clear_fault(acknowledged)
        if isinstance(reference, RandomReference):
            reference = reference.sample(self.np_random)
        if seed is not None and isinstance(self.backend, EmulatedBench):  # its noise is the episode's
            self.backend.reseed(int(self.np_random.integers(0, 2**63 - 1)))
        try:
            self.loop.hold()
            sample = self._settle()
            self.bench.kick()
            self.reference = reference
            self.monitor.reset(self.bench.safe_voltage)
            self._t_start = sample.t
            self.loop.start(sample.t)
            self.episode.start()
            self.bench.restart(sample)
            self._v = 0.0
            self._x_prev = None
            self._last_applied = 0.0
            self._valve_volts = self.bench.safe_voltage
            self._saved = False
            self._running = True
            self._episode += 1
            fault = self._measure(sample, 0.0, 0.0)
            if fault is not None:
                self._latch(fault, self.monitor.message)
                self._fault_reported = True
                raise BenchFault(fault, self._fault_message)
        except BenchFault:
            raise
        except BaseException as exc:
            self._fail_unexpected(exc)
            raise
        return self._obs.copy(), dict(self._info)

    def step(self, action):
        self._check_open()
        if self._fault is not None:
            if not self._fault_reported:  # latched between steps (watchdog thread, emergency stop, signal)
                return self._fault_step(self._fault, self._fault_message)
            raise BenchFault(self._fault, f"{self._fault_message}; call reset() before step()")
        if not self._running:
            if self.reference is None:
                raise RuntimeError("step() called before reset(): call reset() first")
            raise RuntimeError("the episode is over (truncated); call reset() before step()")
        try:
            a = check_action(action, self.valve_limit)
            stalled = self.loop.stalled()
            if stalled is not None:  # (the watchdog thread's trip latches a fault, seen above)
                return self._fault_step("watchdog", stalled)
            applied = min(max(a, -self.valve_limit), self.valve_limit)
            volts = self.bench.volts(applied, self.compensate_deadband)
            self.episode.add_command(a, applied, volts)
            try:
                with self.bench.device():
                    if self._fault is not None:  # the watchdog thread or a signal got there first
                        return self._fault_step(self._fault, self._fault_message)
                    self.backend.command(volts)
                self.loop.commanded()
                self.monitor.valve.written(volts)
                self._valve_volts = volts
                deadline = self.loop.wait()
                sample = self.bench.read()
            except DaqError as exc:
                return self._fault_step(exc.fault, str(exc))
            if self._fault is not None:  # the watchdog thread tripped while this step was held up
                return self._fault_step(self._fault, self._fault_message)
            tick = self.loop.complete(deadline, sample.t)
            fault = self._measure(sample, tick.period, tick.lateness, applied, tick.slack)
            if fault is None and tick.spike:
                fault, self.monitor.message = "latency_spike", self._spike_message(tick)
            if fault is not None:
                return self._fault_step(fault, self.monitor.message)
            reward = self.tracking_reward(self._info["reference"] - self._info["x"], applied - self._last_applied)
            self._last_applied = applied
            truncated = self.episode.samples - 1 >= self.episode_steps
            if truncated:
                self._end_episode("truncated")
            self.loop.returned()
            return self._obs.copy(), float(reward), False, truncated, dict(self._info)
        except BaseException as exc:
            self._fail_unexpected(exc)
            raise

    def acknowledge(self, fault: str) -> None:
        """Acknowledge the latched fault ``fault`` (by name) once its cause has been seen to: the next
        ``reset`` then starts (as ``reset(options={"acknowledge": fault})`` does)."""
        self._check_acknowledgement(fault)
        self._acknowledged = fault

    def emergency_stop(self) -> None:
        """Go to the safe state now and latch the fault ``emergency_stop`` (callable from any thread;
        ``reset`` needs it acknowledged)."""
        if self._fault is None:
            self._fault, self._fault_message = "emergency_stop", "env.emergency_stop() was called"
        self.bench.trip()
        self._latch("emergency_stop", "env.emergency_stop() was called")

    def close(self) -> None:
        """Go safe, write the unfinished episode's recording, release the backend; idempotent."""
        if self._closed:
            return
        self._closed = True
        loop = getattr(self, "loop", None)
        if loop is not None:
            loop.stop()
        if getattr(self, "bench", None) is not None:
            if loop is not None:
                self._end_episode("closed")
            self.bench.close()
        else:  # the bench was never set up (a construction that failed)
            try:
                self.backend.close()
            except DaqError:
                pass
        if loop is not None:
            loop.close()
        EXIT_GUARD.unregister(self)

    # ------------------------------------------------------------------ the tick's parts
    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("the environment is closed (close() was called): make a new one")

    def _check_options(self, options):
        if options is None:
            return self.default_reference, None
        if not isinstance(options, dict):
            raise TypeError(f"reset options = {short_repr(options)} must be a dict or None")
        unknown = set(options) - {"reference", "state", "mass", "acknowledge"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; allowed: 'reference', 'acknowledge'")
        for name in ("state", "mass"):
            if name in options:
                raise ValueError(f"reset option {name!r} cannot be set on a bench: the mass starts at rest on "
                                 "the lower stop with the muscle vented, and its mass is what hangs there")
        acknowledged = options.get("acknowledge")
        if acknowledged is not None and acknowledged not in FAULT_NAMES:
            raise ValueError(f"reset option acknowledge = {short_repr(acknowledged)} must be a fault name, one of "
                             f"{list(FAULT_NAMES)}")
        return resolve_reference(options.get("reference", self.default_reference), self.params), acknowledged

    def _check_acknowledgement(self, acknowledged: str) -> None:
        if acknowledged != self._fault:
            raise ValueError(f"acknowledge = {acknowledged!r} does not name the latched fault "
                             f"({'none is latched' if self._fault is None else repr(self._fault)})")

    def _clear_fault(self, acknowledged: str | None) -> None:
        """The latched fault cleared for a new episode: software faults at once, the others only when
        acknowledged by name (``safety`` module docstring)."""
        if acknowledged is not None:
            self._check_acknowledgement(acknowledged)
        acknowledged = acknowledged or self._acknowledged
        fault = self._fault
        if fault is not None and fault not in SOFTWARE_FAULTS and acknowledged != fault:
            raise BenchFault(fault, f"{self._fault_message}; its cause may still be there: once it is seen to, "
                                    f"reset(options={{'acknowledge': {fault!r}}}) or env.acknowledge({fault!r})")
        self._fault, self._fault_message, self._fault_reported = None, "", False
        self._acknowledged = None

    def _spike_message(self, tick) -> str:
        pacer = self.loop.pacer
        return (f"tick {tick.lateness * 1e3:.2f} ms late after {pacer.consecutive_late} late ticks in a row "
                f"(tolerance {pacer.tolerance * 1e3:.2f} ms, limits {pacer.max_consecutive_late} in a row or "
                f"{pacer.max_lateness * 1e3:.2f} ms)")

    def _measure(self, sample: DaqSample, period: float, lateness: float, applied: float = 0.0,
                 slack: float = 0.0) -> str | None:
        """Convert, check and record one sample; sets the observation and info. The fault or None."""
        fault = self.monitor.check_raw(sample.position, sample.excitation, sample.pressure)
        t = sample.t - self._t_start
        x, p = self.bench.measure(sample, period)
        if self._x_prev is not None and period > 0.0:
            self._v = self._alpha * self._v + (1.0 - self._alpha) * (x - self._x_prev) / period
        self._x_prev = x
        if fault is None:
            fault = self.monitor.check(t, x, self._v, p, period)
        self._ref_t[0] = t
        self.reference.evaluate_into(self._ref_t, self._ref_out)
        r, dr, ddr = self._ref_out[0]
        params = self.params
        observe(self._obs, x, self._v, p, r, dr, ddr, applied, params.stroke, params.atmospheric_pressure,
                params.supply_pressure, params.max_valve_area)
        self.episode.add_sample(t, r, x, self._v, p, sample, period, lateness, slack)
        band = self.safety_config.stop_band
        pacer = self.loop.pacer
        self._info = {"x": x, "v": self._v, "p": p + self.params.atmospheric_pressure, "reference": r,
                      "action_applied": applied, "t": t,
                      "contact": -1 if x < band else (1 if x > self.stroke - band else 0),
                      "disturbance": 0.0,  # the env applies none (a bench's own forces are not measured)
                      "period": period, "lateness": lateness, "slack": slack, "overruns": pacer.overruns,
                      "missed_deadlines": pacer.missed, "fault": None,
                      "valve_volts": self._valve_volts}
        return fault

    # ------------------------------------------------------------------ reset's settling
    def _settle(self) -> DaqSample:
        """Safe state (a device watchdog's lock cleared), then wait for the mass to settle on the
        lower stop, the sensors and the pressure trip checked every tick; the last sample."""
        cal, dt = self.calibration, self.dt
        window = max(3, round(self.settle_seconds / dt))
        xs: list[float] = []
        ps: list[float] = []
        ts: list[float] = []
        try:
            self.bench.settle_safe()
            start = deadline = self.clock.now()
            while True:
                deadline += dt
                self.clock.sleep_until(deadline)
                self.bench.kick()
                sample = self.bench.read()
                p = cal.pressure(sample.pressure)
                fault = self.monitor.check_raw(sample.position, sample.excitation, sample.pressure) \
                    or self.monitor.check_settling(p)
                if fault is not None:
                    raise BenchFault(fault, f"during reset: {self.monitor.message}")
                xs.append(cal.position(sample.position, sample.excitation))
                ps.append(p)
                ts.append(sample.t)
                if len(xs) >= window:
                    x, p = np.array(xs[-window:]), np.array(ps[-window:])
                    t = np.array(ts[-window:]) - ts[-window]
                    # vented over the whole window and no longer venting: a light mass still hangs on
                    # the upper stop at a few tens of kPa, still but not settled
                    vented = np.all(np.abs(p) < SETTLED_PRESSURE * cal.pressure_span_pa)
                    pressure_rate = np.polyfit(t, p, 1)[0]
                    slope = np.polyfit(t, x, 1)[0]
                    if vented and abs(pressure_rate) < SETTLED_PRESSURE_RATE * cal.pressure_span_pa \
                            and abs(slope) < self.settle_speed:
                        zero = float(x.mean())
                        if abs(zero) > self.zero_tolerance:
                            raise BenchFault("stuck_mass", f"the mass is still at {zero * 1e3:.3g} mm with the "
                                             f"muscle vented, more than {self.zero_tolerance * 1e3:g} mm from the "
                                             "calibrated zero: jammed, or the zero moved (recalibrate)")
                        if abs(zero) > 5e-4:
                            warnings.warn(f"the settled zero is {zero * 1e3:.3g} mm from the calibration's; "
                                          "recalibrate (pam-gym calibrate)", RuntimeWarning, stacklevel=3)
                        return sample
                if sample.t - start > self.settle_timeout:
                    raise BenchFault("stuck_mass", f"the mass did not settle on the lower stop within "
                                     f"{self.settle_timeout:g} s of venting (at {xs[-1] * 1e3:.3g} mm)")
        except BenchFault as exc:
            self.bench.go_safe()
            self.loop.release()
            self._fault, self._fault_message, self._fault_reported = exc.fault, exc.message, True
            raise
        except DaqError as exc:
            self.bench.go_safe()
            self.loop.release()
            self._fault, self._fault_message, self._fault_reported = exc.fault, str(exc), True
            raise BenchFault(exc.fault, f"during reset: {exc}") from exc

    # ------------------------------------------------------------------ faults
    def _latch(self, fault: str, message: str) -> None:
        """Go safe, latch ``fault``, write the episode's recording (idempotent for one episode)."""
        with self.bench.device():
            self.bench.go_safe()
            if self._fault is None:
                self._fault, self._fault_message = fault, message
        self._end_episode("fault")

    def _fault_step(self, fault: str, message: str):
        self._latch(fault, message)
        self._fault_reported = True
        info = dict(self._info)
        info["fault"] = self._fault
        info["overruns"] = self.loop.pacer.overruns
        info["missed_deadlines"] = self.loop.pacer.missed
        return self._obs.copy(), 0.0, True, False, info

    def _fail_unexpected(self, exc: BaseException) -> None:
        if isinstance(exc, (KeyboardInterrupt, SystemExit)):
            name = "interrupted"
        elif isinstance(exc, DaqError):
            name = exc.fault
        else:
            name = "exception"
        self.loop.release()
        self._latch(name, f"{type(exc).__name__}: {exc}")
        self._fault_reported = True  # the caller sees the exception itself

    def _watchdog_trip(self) -> None:
        """From the watchdog thread: the agent stalled; latch, then the safe voltage now (the next step reports)."""
        if self._fault is None and self._running:
            self._fault, self._fault_message = "watchdog", (
                f"step not called within {self.loop.step_timeout * 1e3:g} ms (watchdog thread)")
        self.bench.trip()

    def _exit_safe(self, fault: str) -> None:
        """From the exit guard (SIGTERM, interpreter exit): go safe and save what was recorded."""
        if self._closed:
            return
        if self.bench.busy and threading.current_thread() is threading.main_thread():
            # a signal arrived inside a backend call: the exception it raises unwinds the call,
            # and step's handler goes safe and saves once the device is free again
            return
        if self._running:
            self._latch(fault, "the process is being terminated")
        self.close()

    # ------------------------------------------------------------------ the episode's end
    def _end_episode(self, ended: str) -> None:
        """Stop the episode: the valve safe first, then its recording written once (no I/O inside a tick)."""
        self.loop.release()  # (also after a reset that failed before its episode began)
        if not self._running:
            return
        self._running = False
        self.loop.stop()
        self.bench.go_safe()  # for every ending, before the recording's I/O
        if not self._saved:
            self._saved = True
            self.episode.save(self.episode_recording(ended))
        self.loop.pacer.warn_overruns()  # with the valve safe and the recording on disk

    def episode_recording(self, ended: str = "running") -> Recording | None:
        """The current (or last) episode as a :class:`~pam_gym.recording.Recording` (None before two samples)."""
        pacer = self.loop.pacer
        return self.episode.recording(
            {"environment": self.describe(), "episode": self._episode, "ended": ended,
             "fault": self._fault, "fault_message": self._fault_message or None,
             "overruns": pacer.overruns, "missed_deadlines": pacer.missed, "reference": repr(self.reference),
             "episode_steps": self.episode_steps})

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass
