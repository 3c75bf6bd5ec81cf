"""Compiled closed-loop rollouts: policy, plant and metrics in one compiled loop.

:func:`rollout` runs a controller whose step is a fixed formula (:class:`controllers.PID`,
:class:`controllers.SMC`, :class:`controllers.pid_dnn.PIDDNN` without online learning, its linear
ablation :class:`controllers.pid_dnn.linear.PIDLinear`, an
open-loop :class:`controllers.pid_dnn.data.ExcitationPolicy` or an array of openings) on
the simulated env over all members and all control periods, and accumulates the tracking
metrics inside the loop, so a swarm's evaluation is one call. It is the harness path
(:func:`pam_gym.evaluation.evaluate` with ``metrics=``, or :func:`run_scenarios`) without the
per-period Python: the env is reset by its own ``reset`` (same seeds, same draws), each period
is :func:`pam_gym.simulation.member_step` (the env's step), the sensor noise comes from the
env's generators (:meth:`Simulation.take_noise`) and a scenario's external force from the env's
disturbances (:meth:`Simulation.take_forces`, one per member and period), each policy steps
its own memory with its own compiled step (its ``kernel_state``), and the observation,
saturation and float32 action
are those of ``Policy.predict``. Any other policy (an SB3 model, a user's class) raises
``TypeError``: run it through the harness.

Agreement with the harness path:

* PID and open loop: the trajectory is the same bit for bit; ``saturation_fraction`` and
  ``max_error_mm`` too. The integrals and sums (ITAE, ISE, IAE, RMS error, action variation,
  RMS action) add the harness's own terms in time order where numpy sums pairwise: they
  agree to a relative 1e-12 (:data:`SUM_RTOL`).
* PID-DNN, PIDLinear and SMC: their numpy steps (``np.tanh``, BLAS) round differently from the
  compiled ones in the last bit, so the trajectories agree to :data:`MODEL_RTOL` relative
  on every metric (tests/test_rollout.py checks it on the default and bench presets).

The metrics are those of :data:`pam_gym.evaluation.METRICS_ALONE`, with the harness's
definitions, window and units: the error e = r - x (true position) at t_k = k dt, k = 0 to
T, integrated by the trapezoidal rule over exactly [warmup, duration] (the error
interpolated at the window's start); the applied opening a_k acting on [t_k, t_k+1) (a_T
repeats a_{T-1}) over the samples with t_k >= warmup.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numba
import numpy as np

from controllers.base import Policy
from controllers.pid import PID, pid_step
from controllers.pid_dnn.controller import PIDDNN, piddnn_step
from controllers.pid_dnn.data import ExcitationPolicy
from controllers.pid_dnn.linear import PIDLinear, linear_step
from controllers.smc import SMC, smc_opening
from pam_gym.envs.interface import pam_interface
from pam_gym.evaluation import Scenario
from pam_gym.simulation import APPLIED, ACTION, FORCE, NOISE_P, NOISE_X, REF, REF_A, REF_V, SHARED_REF, \
    Simulation, member_step

__all__ = ["rollout", "compiles", "RolloutSetup", "SUM_RTOL", "MODEL_RTOL", "METRIC_NAMES"]

#: The metrics :func:`rollout` returns (those of ``pam_gym.evaluation.METRICS_ALONE``).
METRIC_NAMES = ("itae", "ise", "iae", "rms_error_mm", "max_error_mm", "saturation_fraction",
                "action_variation_per_second", "rms_action")
#: Relative agreement of the summed metrics with the harness where the trajectory is the same.
SUM_RTOL = 1e-12
#: Relative agreement of every metric with the harness for the PID-DNN and the SMC.
MODEL_RTOL = 1e-6

_CHUNK = 256  # control periods per compiled call (the sensor noise and the references are fetched per chunk)

# Columns of the accumulator (per member)
(ITAE, ISE, IAE, MAX_ABS, LAST_E, NODE_T, NODE_E, STARTED, SAT, COUNT, VARIATION, SQUARES,
 LAST_A) = range(13)
N_ACC = 13
# Columns of the window: integers (per member) and floats
S_NODE_K, INNER_K, ACTION_K = range(3)
START, START_W, SAT_THRESHOLD = range(3)


# ------------------------------------------------------------------ the loop's pieces
@numba.njit(cache=True, nogil=True, inline="always")
def _node(acc, i, t, e):
    """Add the node (t, e) to member i's trapezoidal integrals (the harness's terms exactly)."""
    ae = abs(e)
    if acc[i, STARTED] != 0.0:
        tp, ep = acc[i, NODE_T], acc[i, NODE_E]
        d = t - tp
        acc[i, ITAE] += d * (t * ae + tp * abs(ep)) / 2.0
        acc[i, ISE] += d * (e * e + ep * ep) / 2.0
        acc[i, IAE] += d * (ae + abs(ep)) / 2.0
    acc[i, STARTED] = 1.0
    acc[i, NODE_T] = t
    acc[i, NODE_E] = e
    if ae > acc[i, MAX_ABS]:
        acc[i, MAX_ABS] = ae


@numba.njit(cache=True, nogil=True, inline="always")
def _action_sample(acc, i, k, a, window_k, threshold):
    """Add applied opening a [mm^2] at sample k to member i's action metrics."""
    if k < window_k[i, ACTION_K]:
        return
    if acc[i, COUNT] > 0.0:
        acc[i, VARIATION] += abs(a - acc[i, LAST_A])
    acc[i, COUNT] += 1.0
    if abs(a) >= threshold:
        acc[i, SAT] += 1.0
    acc[i, SQUARES] += a * a
    acc[i, LAST_A] = a


@numba.njit(cache=True, nogil=True, inline="always")
def _measure(acc, i, k, steps, e, applied, tau, window_k, window_x, trace):
    """Member i after step k (1..T): its error e [m] at t_k and the opening that acted on [t_k-1, t_k)
    (into ``trace`` (N, T + 1, 2) too, unless it is the (1, 1, 2) placeholder)."""
    if trace.shape[1] > 1:
        trace[i, k, 0] = e
        trace[i, k - 1, 1] = applied
        if k == steps:
            trace[i, k, 1] = applied
    if k == window_k[i, S_NODE_K]:  # the window's start, interpolated as the harness does
        w = window_x[i, START_W]
        _node(acc, i, window_x[i, START], acc[i, LAST_E] * (1.0 - w) + e * w)
    if window_k[i, INNER_K] <= k:
        _node(acc, i, tau[k], e)
    acc[i, LAST_E] = e
    threshold = window_x[i, SAT_THRESHOLD]
    _action_sample(acc, i, k - 1, applied, window_k, threshold)
    if k == steps:  # the record's last sample repeats the last opening
        _action_sample(acc, i, k, applied, window_k, threshold)


# Not inlined: the plant then compiles once for the four kernels, at one call (no copy) per period.
@numba.njit(cache=True, nogil=True)
def _periods(k, c, step_values, sensing, constants, rows, fifo, delay_steps, head, n_sub, state, contact, obs,
             noise, refs, forces, ref_index, acc, steps, tau, window_k, window_x, trace):
    """Step k (chunk column c) of every member, its actions already in ``step_values``."""
    for i in range(state.shape[0]):
        step_values[i, FORCE] = forces[i, c]
        sensing[i, NOISE_X] = noise[i, c, 0]
        sensing[i, NOISE_P] = noise[i, c, 1]
        r = ref_index[i]
        sensing[i, REF] = refs[r, c, 0]
        sensing[i, REF_V] = refs[r, c, 1]
        sensing[i, REF_A] = refs[r, c, 2]
        member_step(i, step_values, sensing, constants, rows, fifo, delay_steps, head, n_sub, state, contact, obs)
        _measure(acc, i, k, steps, sensing[i, REF] - state[i, 0], step_values[i, APPLIED], tau, window_k, window_x,
                 trace)


@numba.njit(cache=True, nogil=True, inline="always")
def _send(step_values, i, u, limit):
    """What ``Policy.predict`` and the env make of u [mm^2]: saturated, float32, back to float64."""
    step_values[i, ACTION] = np.float64(np.float32(min(max(u, -limit), limit)))


# ------------------------------------------------------------------ one kernel per policy
@numba.njit(cache=True, nogil=True)
def _open_loop_chunk(k0, k1, head, commands, step_values, sensing, constants, rows, fifo, delay_steps, n_sub, state,
                     contact, obs, noise, refs, forces, ref_index, acc, steps, tau, window_k, window_x, trace):
    period = fifo.shape[1]
    per_member = commands.shape[0] > 1
    for k in range(k0, k1):
        for i in range(state.shape[0]):
            step_values[i, ACTION] = commands[i if per_member else 0, k - 1]
        head = (head + 1) % period
        _periods(k, k % _CHUNK, step_values, sensing, constants, rows, fifo, delay_steps, head, n_sub, state, contact,
                 obs, noise, refs, forces, ref_index, acc, steps, tau, window_k, window_x, trace)
    return head


@numba.njit(cache=True, nogil=True)
def _pid_chunk(k0, k1, head, law, i_err, s_err, error_mm, zeros, out, step_values, sensing, constants, rows, fifo,
               delay_steps, n_sub, state, contact, obs, noise, refs, forces, ref_index, acc, steps, tau, window_k,
               window_x, trace):
    period = fifo.shape[1]
    n = state.shape[0]
    for k in range(k0, k1):
        for i in range(n):
            error_mm[i] = np.float64(obs[i, i_err]) * s_err * 1e3
        pid_step(law, error_mm, zeros, out)
        for i in range(n):
            _send(step_values, i, out[i], law.valve_limit)
        head = (head + 1) % period
        _periods(k, k % _CHUNK, step_values, sensing, constants, rows, fifo, delay_steps, head, n_sub, state, contact,
                 obs, noise, refs, forces, ref_index, acc, steps, tau, window_k, window_x, trace)
    return head


@numba.njit(cache=True, nogil=True)
def _piddnn_chunk(k0, k1, head, kernel, step_values, sensing, constants, rows, fifo, delay_steps, n_sub, state,
                  contact, obs, noise, refs, forces, ref_index, acc, steps, tau, window_k, window_x, trace):
    period = fifo.shape[1]
    limit = kernel.law.valve_limit
    for k in range(k0, k1):
        piddnn_step(kernel, obs)
        for i in range(state.shape[0]):
            _send(step_values, i, kernel.out[i], limit)
        head = (head + 1) % period
        _periods(k, k % _CHUNK, step_values, sensing, constants, rows, fifo, delay_steps, head, n_sub, state, contact,
                 obs, noise, refs, forces, ref_index, acc, steps, tau, window_k, window_x, trace)
    return head


@numba.njit(cache=True, nogil=True)
def _linear_chunk(k0, k1, head, kernel, weights, bias, step_values, sensing, constants, rows, fifo, delay_steps, n_sub,
                  state, contact, obs, noise, refs, forces, ref_index, acc, steps, tau, window_k, window_x,
                  trace):
    period = fifo.shape[1]
    limit = kernel.law.valve_limit
    for k in range(k0, k1):
        linear_step(kernel, weights, bias, obs)
        for i in range(state.shape[0]):
            _send(step_values, i, kernel.out[i], limit)
        head = (head + 1) % period
        _periods(k, k % _CHUNK, step_values, sensing, constants, rows, fifo, delay_steps, head, n_sub, state, contact,
                 obs, noise, refs, forces, ref_index, acc, steps, tau, window_k, window_x, trace)
    return head


@numba.njit(cache=True, nogil=True)
def _smc_chunk(k0, k1, head, kernel, limit, step_values, sensing, constants, rows, fifo, delay_steps, n_sub, state,
               contact, obs, noise, refs, forces, ref_index, acc, steps, tau, window_k, window_x, trace):
    period = fifo.shape[1]
    for k in range(k0, k1):
        for i in range(state.shape[0]):
            _send(step_values, i, smc_opening(kernel, obs, i), limit)
        head = (head + 1) % period
        _periods(k, k % _CHUNK, step_values, sensing, constants, rows, fifo, delay_steps, head, n_sub, state, contact,
                 obs, noise, refs, forces, ref_index, acc, steps, tau, window_k, window_x, trace)
    return head


# ------------------------------------------------------------------ set-up
@dataclass
class RolloutSetup:
    """What :func:`rollout` runs on: an unwrapped simulated env and how to reset and measure it."""

    env: Any
    seed: int | list[int] | None
    options: dict | None
    warmup: np.ndarray  # [s] per member


def _setup(target, seed, options, warmup) -> RolloutSetup:
    if isinstance(target, Scenario):
        target = [target]
    if isinstance(target, (list, tuple)) and target and all(isinstance(s, Scenario) for s in target):
        if seed is not None or options is not None:
            raise TypeError("seed and options come from the scenarios: pass them only with an env")
        timing = {(s.dt, s.duration, s.compensate_deadband) for s in target}
        if len(timing) != 1:
            raise ValueError(f"the scenarios of one rollout must share dt, duration and compensate_deadband, "
                             f"got {sorted(timing)}")
        env = target[0].make_env([s.params for s in target], sensing=[s.sensing for s in target])
        w = np.array([float(s.warmup) for s in target]) if warmup is None else warmup
        return RolloutSetup(env, [s.seed for s in target], {"per_env": [s.reset_options() for s in target]}, w)
    if not isinstance(getattr(target, "sim", None), Simulation) or hasattr(target, "env"):
        raise TypeError(f"rollout runs on scenarios or an unwrapped PAMPosition-v0 env (scalar or native vector), "
                        f"got {type(target).__name__}: run other envs through pam_gym.evaluation.evaluate")
    return RolloutSetup(target, seed, options, 0.0 if warmup is None else warmup)


def _windows(tau: np.ndarray, warmup: np.ndarray, valve_limit: np.ndarray):
    """Per member: (the sample at which the window's start node is added, the first inner
    sample, the first action sample) and (start [s], its interpolation weight, the saturation
    threshold [mm^2]), computed as pam_gym.evaluation.metrics does."""
    n, steps = warmup.shape[0], tau.shape[0] - 1
    window_k = np.empty((n, 3), dtype=np.int64)
    window_x = np.empty((n, 3))
    duration = float(tau[-1])
    for i, s in enumerate(warmup):
        if not (math.isfinite(s) and 0.0 <= s < duration):
            raise ValueError(f"warmup = {s!r} s is outside the allowed range [0, {duration:g}) s "
                             f"(the episode lasts {duration:g} s)")
        j = int(np.clip(np.searchsorted(tau, s, side="right") - 1, 0, steps - 1))
        window_k[i, S_NODE_K] = j + 1
        window_k[i, INNER_K] = int(np.argmax(tau > s))
        window_k[i, ACTION_K] = int(np.argmax(tau >= s - 1e-12))
        window_x[i] = (s, (s - tau[j]) / (tau[j + 1] - tau[j]), float(valve_limit[i]) - 1e-9)
    return window_k, window_x


def _metrics(acc: np.ndarray, tau: np.ndarray, warmup: np.ndarray, window_k: np.ndarray) -> dict[str, np.ndarray]:
    duration = float(tau[-1])
    first_action = tau[window_k[:, ACTION_K]]
    return {"itae": 1e3 * acc[:, ITAE], "ise": 1e3**2 * acc[:, ISE], "iae": 1e3 * acc[:, IAE],
            "rms_error_mm": 1e3 * np.sqrt(acc[:, ISE] / (duration - warmup)),
            "max_error_mm": 1e3 * acc[:, MAX_ABS],
            "saturation_fraction": acc[:, SAT] / acc[:, COUNT],
            "action_variation_per_second": acc[:, VARIATION] / (duration - first_action),
            "rms_action": np.sqrt(acc[:, SQUARES] / acc[:, COUNT])}


def compiles(policy) -> bool:
    """Whether :func:`rollout` runs ``policy`` (else it raises ``TypeError``: use the harness)."""
    try:
        _check_policy(policy)
    except TypeError:
        return False
    return True


def _check_policy(policy) -> None:
    if isinstance(policy, np.ndarray):
        return
    if type(policy) not in (PID, PIDDNN, PIDLinear, SMC, ExcitationPolicy):
        raise TypeError(f"rollout compiles PID, SMC, PIDDNN, PIDLinear, ExcitationPolicy and arrays of openings, not "
                        f"{type(policy).__name__}: run it through pam_gym.evaluation.evaluate")
    if isinstance(policy, PIDDNN) and policy.adaptive:
        raise TypeError("rollout does not compile the PID-DNN's online learning (eta > 0): run it through "
                        "pam_gym.evaluation.evaluate")


def rollout(policy, target, *, seed: int | list[int] | None = None, options: dict | None = None,
            warmup: float | Sequence[float] | None = None, trace: bool = False) -> dict[str, np.ndarray]:
    """One episode of ``policy`` on every member in one compiled loop; the metrics per member.

    Args:
        policy: a :class:`controllers.PID`, :class:`controllers.SMC`, a
            :class:`controllers.pid_dnn.PIDDNN` (eta = 0), an ``ExcitationPolicy``, or an array of
            valve openings [mm^2] of shape (T,) or (N, T) sent as they are (open loop).
        target: scenarios (one member each, with their seeds, start states and warm-ups; one dt,
            duration and dead-band compensation), or an unwrapped ``PAMPosition-v0`` env (scalar
            or native vector), reset here with ``seed`` and ``options`` as ``evaluate`` does.
        warmup: [s] the metrics skip [0, warmup) (a number or one per member); default: each
            scenario's, or 0 for an env.
        trace: also return ``"error"``, the tracking error r - x [m] at t_k = k dt, and
            ``"action_applied"``, the opening [mm^2] that acted on [t_k, t_k+1) (the last repeated),
            each (N, T + 1): what a harness recording holds of them.

    Returns:
        :data:`METRIC_NAMES` -> arrays of shape (N,), in the harness's units. The policy is
        left as after the episode; the env at its end (reset it before stepping it again).
    """
    _check_policy(policy)
    setup = _setup(target, seed, options, warmup)
    env = setup.env
    iface = pam_interface(env)
    n, steps, dt = int(iface.num_members), int(iface.episode_steps), float(iface.dt)
    tau = np.arange(steps + 1) * dt
    warmups = np.broadcast_to(np.asarray(setup.warmup, dtype=float), (n,)).copy()
    window_k, window_x = _windows(tau, warmups, np.broadcast_to(np.asarray(iface.valve_limit, dtype=float), (n,)))
    if isinstance(policy, Policy):
        policy.attach(env)
        policy.reset()
    env.reset(seed=setup.seed, options=setup.options)
    sim: Simulation = env.sim
    kernel = _kernel(policy, sim, n, steps, dt)

    acc = np.zeros((n, N_ACC))
    acc[:, LAST_E] = sim.ref[:, 0] - sim.state[:, 0]
    references = list(sim.references)
    distinct = list({id(r): r for r in references}.values())
    ref_index = np.array([next(j for j, r in enumerate(distinct) if r is ref) for ref in references], dtype=np.int64)
    constants = sim.constants.copy()
    constants[SHARED_REF] = 0.0  # every member's reference is written per member
    step_values, sensing, _, rows, fifo, delay_steps = sim.kernel_arrays()
    arrays = (step_values, sensing, constants, rows, fifo, delay_steps, sim.n_substeps, sim.plants.state,
              sim.plants.contact, sim.obs)
    noise = np.zeros((n, _CHUNK, 2))
    forces = np.zeros((n, _CHUNK))
    refs = np.empty((len(distinct), _CHUNK, 3))
    traced = np.zeros((n, steps + 1, 2) if trace else (1, 1, 2))
    if trace:
        traced[:, 0, 0] = acc[:, LAST_E]
    head = sim.head
    for k0 in range(0, steps + 1, _CHUNK):  # the steps of one noise block each (step k: draw k)
        first = max(k0, 1)
        k1 = min(k0 + _CHUNK, steps + 1)
        c0 = first - k0  # the first chunk starts at step 1: its column 0 is the reset's draw
        sim.take_noise(noise[:, c0:k1 - k0])  # the env's generators: step k gets the env's draw k
        sim.take_forces(forces[:, c0:k1 - k0])  # step k: the force of the period from t_k-1, as the env's
        times = np.arange(k0, k0 + _CHUNK) * dt
        for j, ref in enumerate(distinct):
            ref.evaluate_into(times, refs[j])
        # step k reads column k % _CHUNK: whole blocks are passed, so each kernel compiles for one layout
        head = kernel(first, k1, head, *arrays, noise, refs, forces, ref_index, acc, steps, tau, window_k,
                      window_x, traced)
    sim.head = head
    sim.steps[:] = steps
    metrics = _metrics(acc, tau, warmups, window_k)
    if trace:
        metrics.update(error=traced[:, :, 0], action_applied=traced[:, :, 1])
    return metrics


def _kernel(policy, sim: Simulation, n: int, steps: int, dt: float):
    """A function (k0, k1, head, *sim arrays, noise, refs, ...) -> head running ``policy``'s kernel."""
    if isinstance(policy, (np.ndarray, ExcitationPolicy)):
        if isinstance(policy, ExcitationPolicy):
            u = np.asarray(policy.excitation.command(np.arange(steps) * dt), dtype=np.float64)
            limit = policy.valve_limit  # saturated and sent as float32, as predict does
            commands = np.clip(np.broadcast_to(u, (steps,)), -limit, limit).astype(np.float32).astype(np.float64)
            commands = commands[None, :]
            policy.start_batch(n)
            policy.steps[:] = steps
        else:
            commands = np.asarray(policy, dtype=np.float64)
            commands = commands[None, :] if commands.ndim == 1 else commands
            if commands.shape not in ((1, steps), (n, steps)) or not np.all(np.isfinite(commands)):
                raise ValueError(f"open-loop openings of shape {np.shape(policy)} must be finite, of shape "
                                 f"({steps},) or ({n}, {steps}) [mm^2]")
        commands = np.ascontiguousarray(commands)
        return lambda k0, k1, head, *rest: _open_loop_chunk(k0, k1, head, commands, *rest)
    if isinstance(policy, PIDLinear):
        kernel, weights, bias = policy.linear_kernel(n)
        return lambda k0, k1, head, *rest: _linear_chunk(k0, k1, head, kernel, weights, bias, *rest)
    kernel = policy.kernel_state(n)  # the policy's own memory, fresh as for a first predict
    if isinstance(policy, PID):
        i_err = policy.layout.index("error")
        buffers = (np.empty(n), np.zeros(n), np.empty(n))  # error [mm], no feedforward, output [mm^2]
        return lambda k0, k1, head, *rest: _pid_chunk(k0, k1, head, kernel, i_err,
                                                      float(policy.layout.scales[i_err]), *buffers, *rest)
    if isinstance(policy, PIDDNN):
        return lambda k0, k1, head, *rest: _piddnn_chunk(k0, k1, head, kernel, *rest)
    return lambda k0, k1, head, *rest: _smc_chunk(k0, k1, head, kernel, policy.valve_limit, *rest)
