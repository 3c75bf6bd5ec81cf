"""The hybrid PID-DNN controller (the paper's Section 4, Fig. 5): u = sat(u_DNN + u_PID).

At every control step t (period dt) and for every batch member::

    u_DNN = DNN(u(k-1), u(k-2), r(k), y(k-1), y(k-2))        [mm^2], numpy, batched
    u_PID = PID on e = r - y (controllers.PID's law)           [mm^2]
    u     = sat(u_DNN + u_PID) to +-valve_limit

The network works at its own interval Ts = m dt (m whole; :meth:`attach` and
the first ``predict`` refuse a dt that does not divide Ts). Its inputs come
from per-member tapped delay lines, with the indexing of
:mod:`controllers.pid_dnn.data` (interval k runs from t to t + Ts):

* ``u(k-1)``, ``u(k-2)``: means of the commands this controller sent
  (saturated) over [t - Ts, t) and [t - 2 Ts, t - Ts);
* ``y(k-1)`` = the newest measured position y(t), ``y(k-2)`` = y(t - Ts) [mm];
* ``r(k)``: the reference at the end of the interval, r(t + Ts) ~ r + Ts dr/dt
  + Ts^2 / 2 d2r/dt2 from the observation (``reference_lookahead=False``: r(t)).

The network is evaluated at every control step on these sliding windows (it
is a static map of the five values, whatever the phase of the window), so its
output changes every dt and adds no hold delay. After a reset the delay lines
hold the first measured position and zero opening.

The PID part is the law of :class:`controllers.PID` (filtered derivative,
clamping or back-calculation anti-windup), with the anti-windup acting on the
total output u_DNN + u_PID: with a network whose output is 0 the controller
equals ``PID`` bit for bit.

Online adaptation (optional, ``eta > 0``): feedback-error learning. Online
there is no target u; the PID's output is what the network failed to
deliver, so it is the output error (T - O = u_PID, in the network's scaled
units u_PID / output_scale), back-propagated with the rules of eqs. 18-19 for
a linear output neuron, at every control step, per member::

    delta3 = u_PID / output_scale
    W2 += eta delta3 h,               b2 += eta delta3
    delta2 = h (1 - h) W2 delta3     (W2 before the update)
    W1 += eta delta2 z^T,             b1 += eta delta2

(h the hidden outputs, z the scaled inputs). Each member adapts its own copy
of the weights, reset to the trained ones at ``episode_start``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import numba
import numpy as np

from controllers.base import Policy, gains_array
from controllers.pid import PIDLaw, check_pid_options, pid_law, pid_step, show_gains
from controllers.pid_dnn.data import interval_steps
from controllers.pid_dnn.model import DNN, PackedDNN, forward_packed
from pam_gym.envs.interface import pam_interface
from pam_gym.jsonfile import check_header, read_json
from pam_gym.physics.params import PAPER_MAX_VALVE_AREA

__all__ = ["PIDDNN", "PIDDNNKernel", "PRETRAINED_DIR", "GAINS_FORMATS", "read_gains", "gather_inputs", "finish_step",
           "piddnn_step"]

PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"


#: The observation entries the PID-DNN reads, in the order of ``PIDDNNKernel.columns``.
KERNEL_INPUTS = ("position", "reference", "reference_velocity", "reference_acceleration", "error")


class PIDDNNKernel(NamedTuple):
    """What a PID-DNN step reads and writes for a batch of N members (module docstring): the
    observation's columns, the delay lines, the network, the PID and their buffers (the policy's
    own arrays, so a compiled loop that steps them leaves the policy as ``predict`` would)."""

    columns: np.ndarray  # (5,) int64: the observation columns of KERNEL_INPUTS
    scales: np.ndarray  # (5,) their scales to SI
    lookahead: bool  # feed r(t + Ts) as r(k)
    interval: float  # the network's Ts [s]
    m: int  # Ts / dt
    pointer: np.ndarray  # (1,) int64: the ring pointer all members share
    u_line: np.ndarray  # (N, 2 m) commands [mm^2], ring, 2 Ts
    y_line: np.ndarray  # (N, m + 1) measured positions [mm], ring, Ts + dt
    u_sum1: np.ndarray  # (N,) sum over the last m commands [mm^2]
    u_sum2: np.ndarray  # (N,) sum over the m before [mm^2]
    started: np.ndarray  # (N,) bool: the delay lines hold this episode's values
    inputs: np.ndarray  # (N, 5) the network's inputs, rewritten every step
    error_mm: np.ndarray  # (N,) [mm]
    feedforward: np.ndarray  # (N,) the network's output [mm^2] (buffer of piddnn_step)
    out: np.ndarray  # (N,) the total u_DNN + u_PID [mm^2], before the saturation
    dnn_gain: np.ndarray  # (1,) or (N,)
    history_is_command: bool  # u_history == "command"
    network: PackedDNN
    law: PIDLaw


@numba.njit(cache=True, nogil=True)
def gather_inputs(k, obs):
    """The network's inputs ``k.inputs`` (N, 5) and the error ``k.error_mm`` from the observations
    and the delay lines (``k``: a :class:`PIDDNNKernel`); writes y(t) into its line."""
    m, p, c, s = k.m, k.pointer[0], k.columns, k.scales
    u_line, y_line, u_sum1, u_sum2, started, x = k.u_line, k.y_line, k.u_sum1, k.u_sum2, k.started, k.inputs
    ts = k.interval
    ly = m + 1
    for i in range(obs.shape[0]):
        y = obs[i, c[0]] * s[0] * 1e3
        if not started[i]:  # after a reset: at rest at the first measurement, valve closed
            for j in range(ly):
                y_line[i, j] = y
            for j in range(2 * m):
                u_line[i, j] = 0.0
            u_sum1[i] = 0.0
            u_sum2[i] = 0.0
            started[i] = True
        y_line[i, p % ly] = y
        r = obs[i, c[1]] * s[1] * 1e3
        if k.lookahead:
            r = r + ts * 1e3 * (obs[i, c[2]] * s[2]) + 0.5 * ts * ts * 1e3 * (obs[i, c[3]] * s[3])
        x[i, 0] = u_sum1[i] * (1.0 / m)
        x[i, 1] = u_sum2[i] * (1.0 / m)
        x[i, 2] = r
        x[i, 3] = y
        x[i, 4] = y_line[i, (p + 1) % ly]  # y(t - Ts), written m steps ago
        k.error_mm[i] = obs[i, c[4]] * s[4] * 1e3


@numba.njit(cache=True, nogil=True)
def finish_step(k, ff):
    """The step after the network's output ff (N,) [mm^2]: ff times dnn_gain (in place), the PID
    (``k.out`` the total), the saturated command or network output into the u delay line (ring of
    2 m, with its window sums) and the ring pointer on."""
    gain = k.dnn_gain
    for i in range(ff.shape[0]):
        ff[i] = ff[i] * gain[i if gain.shape[0] > 1 else 0]
    pid_step(k.law, k.error_mm, ff, k.out)
    values = k.out if k.history_is_command else ff
    m, p, limit = k.m, k.pointer[0], k.law.valve_limit
    L = 2 * m
    u_line, u_sum1, u_sum2 = k.u_line, k.u_sum1, k.u_sum2
    for i in range(values.shape[0]):
        sent = min(max(values[i], -limit), limit)
        leaving1 = u_line[i, (p - m) % L]  # leaves window 1, enters window 2
        leaving2 = u_line[i, p % L]  # leaves window 2 (overwritten now)
        u_sum2[i] += leaving1 - leaving2
        u_sum1[i] += sent - leaving1
        u_line[i, p % L] = sent
    k.pointer[0] = (p + 1) % (2 * m * (m + 1))


@numba.njit(cache=True, nogil=True)
def piddnn_step(k, obs):
    """One step of every member without online learning, compiled (the network by
    :func:`forward_packed`, which rounds differently from ``predict``'s BLAS in the last bits):
    ``k.out`` the commands [mm^2], not yet saturated."""
    gather_inputs(k, obs)
    forward_packed(k.network, k.inputs, k.feedforward)
    finish_step(k, k.feedforward)


class PIDDNN(Policy):
    """Hybrid PID + dynamic neural network (module docstring), batched, per-member memory.

    Args:
        network: the trained :class:`DNN` (its interval must be a multiple of dt).
        kp [mm^2/mm], ki [mm^2/(mm s)], kd [mm^2 s/mm]: PID gains, each a number or one per member.
        eta: online learning rate (0: off), a number or one per member, >= 0.
        dnn_gain: factor on u_DNN (1: the paper's sum; 0: the plain PID), number or per member.
        derivative_filter [s], anti_windup, tracking_time [s]: as :class:`controllers.PID`.
        reference_lookahead: feed r(t + Ts) (True) or r(t) as the network's r(k).
        u_history: what the u(k-1), u(k-2) delay line holds: ``"command"`` (the saturated
            total u sent to the valve, as in training) or ``"network"`` (the network's own
            saturated outputs: the network then runs parallel in u, a feedforward that the
            PID's action does not feed back into).
        dt: control period [s] (else from the env in :meth:`attach`).
    """

    #: the model of u from the five inputs (a subclass swaps it: the linear ablation)
    network_type: type = DNN

    def __init__(self, network: DNN, kp: float | np.ndarray, ki: float | np.ndarray = 0.0,
                 kd: float | np.ndarray = 0.0, *, eta: float | np.ndarray = 0.0,
                 dnn_gain: float | np.ndarray = 1.0, derivative_filter: float = 0.005,
                 anti_windup: str = "clamping", tracking_time: float | None = None,
                 reference_lookahead: bool = True, u_history: str = "command", dt: float | None = None,
                 valve_limit: float = PAPER_MAX_VALVE_AREA * 1e6) -> None:
        super().__init__(dt=dt, valve_limit=valve_limit)
        if not isinstance(network, self.network_type):
            raise TypeError(f"network must be a {self.network_type.__module__}.{self.network_type.__name__}, got "
                            f"{type(network).__name__}")
        self.network = network
        self.kp = gains_array("kp", kp, "mm^2/mm")
        self.ki = gains_array("ki", ki, "mm^2/(mm s)")
        self.kd = gains_array("kd", kd, "mm^2 s/mm")
        self.eta = gains_array("eta", eta, "(learning rate, dimensionless)")
        self.dnn_gain = gains_array("dnn_gain", dnn_gain, "(dimensionless)")
        sizes = {g.size for g in (self.kp, self.ki, self.kd, self.eta, self.dnn_gain)} - {1}
        if len(sizes) > 1:
            raise ValueError(f"kp, ki, kd, eta, dnn_gain have {self.kp.size}, {self.ki.size}, {self.kd.size}, "
                             f"{self.eta.size}, {self.dnn_gain.size} values: give one value or the same number "
                             "per batch member")
        self.size = sizes.pop() if sizes else 1
        self.derivative_filter, self.anti_windup, self.tracking_time = check_pid_options(
            derivative_filter, anti_windup, tracking_time)
        self.reference_lookahead = bool(reference_lookahead)
        if u_history not in ("command", "network"):
            raise ValueError(f"u_history = {u_history!r}; allowed: 'command' (the saturated total sent, as in "
                             "training) or 'network' (the network's own past outputs)")
        self.u_history = u_history
        self.adaptive = bool(np.any(self.eta > 0))
        self._steps: int | None = None
        #: the shipped variant (``pretrained``'s name) and the valve its gains were tuned on (the
        #: environments' ``compensate_deadband``); None for a PIDDNN built from its parts
        self.variant: str | None = None
        self.tuned_compensate_deadband: bool | None = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def pretrained(cls, name: str = "default", **overrides: Any) -> "PIDDNN":
        """The shipped network with its PSO-tuned gains (``pretrained/<name>.json`` and
        ``pretrained/<name>_gains.json``); keywords override constructor arguments.

        ``"default"`` was trained and tuned on ``PAMParams.bench()`` in the bench's loop
        (``Sensing.bench()``) with the valve's dead band in
        the loop (the environments' default); ``"compensated"`` on the same plant with
        ``compensate_deadband=True``, for an environment that jumps the dead band. The gains file
        names that valve (its tuning scenarios' ``compensate_deadband``), and :meth:`attach`
        refuses an environment with the other one."""
        net_path = PRETRAINED_DIR / f"{name}.json"
        gains_path = PRETRAINED_DIR / f"{name}_gains.json"
        if not net_path.exists() or not gains_path.exists():
            raise ValueError(f"no pretrained PID-DNN named {name!r}; shipped: {sorted(_shipped_valves())}")
        network = DNN.load(net_path)
        tuned = read_gains(gains_path)
        kwargs = {**tuned["parameters"], **tuned.get("fixed", {}), **overrides}
        policy = cls(network, **kwargs)
        policy.variant, policy.tuned_compensate_deadband = name, _tuned_valve(tuned, gains_path)
        return policy

    @property
    def interval_steps(self) -> int:
        """m = Ts / dt (needs dt)."""
        if self.dt is None:
            raise RuntimeError("PIDDNN has no control period: pass dt=... or call attach(env)")
        return interval_steps(self.network.interval, self.dt)

    def attach(self, env: Any) -> "PIDDNN":
        """As :meth:`Policy.attach`; refuses a control period that does not divide the network's
        interval, and a shipped variant on the valve it was not tuned on (``compensate_deadband``)."""
        env_setting = bool(pam_interface(env).compensate_deadband)
        if self.tuned_compensate_deadband is not None and env_setting != self.tuned_compensate_deadband:
            right = [name for name, valve in sorted(_shipped_valves().items()) if valve == env_setting]
            raise ValueError(f"PIDDNN.pretrained({self.variant!r}) was tuned with compensate_deadband="
                             f"{self.tuned_compensate_deadband}; this environment has compensate_deadband="
                             f"{env_setting}: use PIDDNN.pretrained({right[0] if right else '...'!r})")
        super().attach(env)
        try:
            self._steps = interval_steps(self.network.interval, self.dt)
        except ValueError as exc:
            raise ValueError(f"PIDDNN cannot run this network on this environment: {exc}") from None
        self._batch = None  # re-allocate the delay lines for the new period
        return self

    def __repr__(self) -> str:
        show = show_gains
        return (f"PIDDNN({self.network!r}, kp={show(self.kp)}, ki={show(self.ki)}, kd={show(self.kd)}, "
                f"eta={show(self.eta)}, dnn_gain={show(self.dnn_gain)})")

    # ------------------------------------------------------------------ memory
    def _allocate(self, n: int) -> None:
        if self.size not in (1, n):
            raise ValueError(f"this PIDDNN holds {self.size} parameter sets but the batch has {n} observations")
        m = self._steps = self.interval_steps
        lay = self.layout
        self._columns = np.array([lay.index(name) for name in KERNEL_INPUTS], dtype=np.int64)
        self._scales = np.array([lay.scales[i] for i in self._columns], dtype=np.float64)
        self._m = m
        self.integral = np.zeros(n)
        self.derivative = np.zeros(n)
        self.last_error = np.zeros(n)
        self.fresh = np.ones(n, dtype=bool)
        self.u_line = np.zeros((n, 2 * m))  # commands [mm^2], ring, 2 Ts
        self.y_line = np.zeros((n, m + 1))  # measured positions [mm], ring, Ts + dt
        self._u_sum1 = np.zeros(n)  # sum over the last m commands, sum over the m before
        self._u_sum2 = np.zeros(n)
        self._pointer = np.zeros(1, dtype=np.int64)  # global ring pointer: all members step together
        self._started = np.zeros(n, dtype=bool)
        self._ff = np.zeros(n)  # the compiled step's network output
        self._inputs = np.zeros((n, 5))  # the network's inputs, rewritten every step
        self._error = np.zeros(n)  # [mm]
        self._out = np.zeros(n)
        self._pid = np.zeros(n)
        if self.adaptive:
            net = self.network
            self.W1 = np.repeat(net.W1[None], n, axis=0)
            self.b1 = np.repeat(net.b1[None], n, axis=0)
            self.W2 = np.repeat(net.W2[:, :][None, 0], n, axis=0)  # (n, H)
            self.b2 = np.repeat(net.b2[None], n, axis=0)[:, 0].copy()
            self._eta = np.broadcast_to(self.eta, (n,)).copy()

    def _reset_members(self, mask: np.ndarray) -> None:
        self.integral[mask] = 0.0
        self.derivative[mask] = 0.0
        self.fresh[mask] = True
        self._started[mask] = False
        if self.adaptive:
            net = self.network
            self.W1[mask] = net.W1
            self.b1[mask] = net.b1
            self.W2[mask] = net.W2[0]
            self.b2[mask] = net.b2[0]

    def kernel(self) -> PIDDNNKernel:
        """The current batch's memory, buffers and parameters as the compiled step functions take
        them: the one state that ``predict`` and a compiled loop both step."""
        return PIDDNNKernel(self._columns, self._scales, self.reference_lookahead, self.network.interval, self._m,
                            self._pointer, self.u_line, self.y_line, self._u_sum1, self._u_sum2, self._started,
                            self._inputs, self._error, self._ff, self._out, self.dnn_gain,
                            self.u_history == "command", self._packed_network(), pid_law(self, self._pid))

    def _packed_network(self) -> PackedDNN:
        return self.network.packed

    def kernel_state(self, num_members: int) -> PIDDNNKernel:
        """:meth:`kernel` of a fresh batch of ``num_members`` (memory allocated and cleared as the first
        ``predict`` on that batch has it), for a compiled loop that runs :func:`piddnn_step`; refuses
        online learning (eta > 0), which only ``predict`` runs."""
        if self.adaptive:
            raise TypeError("the PID-DNN's online learning (eta > 0) runs in predict only: it has no compiled step")
        self.start_batch(num_members)
        return self.kernel()

    # ------------------------------------------------------------------ step
    def _act(self, obs: np.ndarray) -> np.ndarray:
        k = self.kernel()
        gather_inputs(k, obs)
        if self.adaptive:
            ff, h, z = self._adaptive_forward(k.inputs)
        else:
            ff = self.network.forward_batch(k.inputs)
        finish_step(k, ff)
        if self.adaptive:
            self._adapt(h, z, self._pid)
        return k.out  # (predict copies what it returns)

    def _adaptive_forward(self, x: np.ndarray):
        net = self.network
        z = (x - net.input_offset) / net.input_scale
        a = np.einsum("nhi,ni->nh", self.W1, z) + self.b1
        h = 0.5 * (1.0 + np.tanh(0.5 * a))
        out = net.output_offset + net.output_scale * (np.einsum("nh,nh->n", self.W2, h) + self.b2)
        return out, h, z

    def _adapt(self, h: np.ndarray, z: np.ndarray, u_pid: np.ndarray) -> None:
        eta = self._eta
        d3 = u_pid / self.network.output_scale
        d2 = h * (1.0 - h) * self.W2 * d3[:, None]
        step3 = (eta * d3)[:, None]
        self.W2 += step3 * h
        self.b2 += eta * d3
        self.W1 += (eta[:, None] * d2)[:, :, None] * z[:, None, :]
        self.b1 += eta[:, None] * d2


#: The header of each controller's gains file (written by ``controllers.pid_dnn.pipeline.tune``).
GAINS_FORMATS = {"PID-DNN": "pam-gym PID-DNN gains", "PID": "pam-gym PID gains"}


def read_gains(path: str | Path, controller: str = "PID-DNN") -> dict[str, Any]:
    """A version-1 gains file of ``controller`` ("PID-DNN" or "PID"): its ``parameters`` (finite numbers)
    and ``fixed`` keywords checked; ``ValueError`` naming the file and what is wrong otherwise."""
    if controller not in GAINS_FORMATS:
        raise ValueError(f"controller = {controller!r}; allowed: {list(GAINS_FORMATS)}")
    kind = f"{controller} gains file"
    tuned = read_json(path, kind)
    check_header(tuned, str(path), kind, GAINS_FORMATS[controller], 1, "gains file")
    parameters, fixed = tuned.get("parameters"), tuned.get("fixed", {})
    if not isinstance(parameters, dict) or not parameters or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in parameters.values()):
        raise ValueError(f"{path}: 'parameters' must be an object of finite numbers (name: gain), got {parameters!r}")
    if not isinstance(fixed, dict):
        raise ValueError(f"{path}: 'fixed' must be an object of keyword: value, got {fixed!r}")
    return tuned


def _tuned_valve(tuned: dict[str, Any], path: Path) -> bool:
    """The ``compensate_deadband`` every tuning scenario of a gains file ran with (absent: False,
    the scenarios' default)."""
    valves = {bool(s.get("compensate_deadband", False)) for s in tuned.get("tuning", {}).get("scenarios", [])}
    if len(valves) != 1:
        raise ValueError(f"{path}: its tuning scenarios must all name one valve (compensate_deadband), "
                         f"found {sorted(valves)}")
    return valves.pop()


def _shipped_valves() -> dict[str, bool]:
    """Each shipped variant's name and the valve (``compensate_deadband``) its gains were tuned on."""
    gains = {p.stem: PRETRAINED_DIR / f"{p.stem}_gains.json" for p in PRETRAINED_DIR.glob("*.json")
             if not p.stem.endswith("_gains")}
    return {name: _tuned_valve(read_gains(path), path) for name, path in gains.items() if path.exists()}
