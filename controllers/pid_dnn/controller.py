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
from typing import Any

import numba
import numpy as np

from controllers.base import Policy, gains_array
from controllers.pid import ANTI_WINDUP_MODES, check_pid_options, pid_step, show_gains
from controllers.pid_dnn.data import interval_steps
from controllers.pid_dnn.model import DNN
from pam_gym.envs.interface import pam_interface
from pam_gym.jsonfile import check_header, read_json
from pam_gym.physics.params import PAPER_MAX_VALVE_AREA

__all__ = ["PIDDNN", "PRETRAINED_DIR", "gather_inputs", "push_history"]

PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"


@numba.njit(cache=True, nogil=True)
def gather_inputs(obs, i_pos, s_pos, i_ref, s_ref, i_vel, s_vel, i_acc, s_acc, i_err, s_err, lookahead, ts, m, p,
            u_line, y_line, u_sum1, u_sum2, started, x, error_mm):
    """Network inputs x (N, 5) from the observations and the delay lines; writes y(t) into its line."""
    ly = m + 1
    for i in range(obs.shape[0]):
        y = obs[i, i_pos] * s_pos * 1e3
        if not started[i]:  # after a reset: at rest at the first measurement, valve closed
            for k in range(ly):
                y_line[i, k] = y
            for k in range(2 * m):
                u_line[i, k] = 0.0
            u_sum1[i] = 0.0
            u_sum2[i] = 0.0
            started[i] = True
        y_line[i, p % ly] = y
        r = obs[i, i_ref] * s_ref * 1e3
        if lookahead:
            r = r + ts * 1e3 * (obs[i, i_vel] * s_vel) + 0.5 * ts * ts * 1e3 * (obs[i, i_acc] * s_acc)
        x[i, 0] = u_sum1[i] * (1.0 / m)
        x[i, 1] = u_sum2[i] * (1.0 / m)
        x[i, 2] = r
        x[i, 3] = y
        x[i, 4] = y_line[i, (p + 1) % ly]  # y(t - Ts), written m steps ago
        error_mm[i] = obs[i, i_err] * s_err * 1e3


@numba.njit(cache=True, nogil=True)
def push_history(values, limit, m, p, u_line, u_sum1, u_sum2):
    """Put the saturated values into the u delay line (ring of 2 m) and update the window sums."""
    L = 2 * m
    for i in range(values.shape[0]):
        sent = min(max(values[i], -limit), limit)
        leaving1 = u_line[i, (p - m) % L]  # leaves window 1, enters window 2
        leaving2 = u_line[i, p % L]  # leaves window 2 (overwritten now)
        u_sum2[i] += leaving1 - leaving2
        u_sum1[i] += sent - leaving1
        u_line[i, p % L] = sent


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

    def __init__(self, network: DNN, kp: float | np.ndarray, ki: float | np.ndarray = 0.0,
                 kd: float | np.ndarray = 0.0, *, eta: float | np.ndarray = 0.0,
                 dnn_gain: float | np.ndarray = 1.0, derivative_filter: float = 0.005,
                 anti_windup: str = "clamping", tracking_time: float | None = None,
                 reference_lookahead: bool = True, u_history: str = "command", dt: float | None = None,
                 valve_limit: float = PAPER_MAX_VALVE_AREA * 1e6) -> None:
        super().__init__(dt=dt, valve_limit=valve_limit)
        if not isinstance(network, DNN):
            raise TypeError(f"network must be a controllers.pid_dnn.DNN, got {type(network).__name__}")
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
        tuned = _read_gains(gains_path)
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
        idx = [lay.index(k) for k in ("position", "reference", "reference_velocity", "reference_acceleration",
                                      "error")]
        self._columns = (idx, [float(lay.scales[i]) for i in idx])
        self._m = m
        self.integral = np.zeros(n)
        self.derivative = np.zeros(n)
        self.last_error = np.zeros(n)
        self.fresh = np.ones(n, dtype=bool)
        self.u_line = np.zeros((n, 2 * m))  # commands [mm^2], ring, 2 Ts
        self.y_line = np.zeros((n, m + 1))  # measured positions [mm], ring, Ts + dt
        self._u_sum1 = np.zeros(n)  # sum over the last m commands, sum over the m before
        self._u_sum2 = np.zeros(n)
        self._pointer = 0  # global ring pointer: all members step together
        self._started = np.zeros(n, dtype=bool)
        self._ff = np.zeros(n)
        self._inputs = np.zeros((n, 5))  # the network's inputs, rewritten every step
        self._error = np.zeros(n)  # [mm]
        self._out = np.zeros(n)
        self._pid = np.zeros(n)
        self._gain = np.broadcast_to(self.dnn_gain, (n,)).copy() if self.dnn_gain.size > 1 else None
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

    # ------------------------------------------------------------------ step
    def _act(self, obs: np.ndarray) -> np.ndarray:
        m, p = self._m, self._pointer
        idx, sc = self._columns
        x, e = self._inputs, self._error
        gather_inputs(obs, idx[0], sc[0], idx[1], sc[1], idx[2], sc[2], idx[3], sc[3], idx[4], sc[4],
                self.reference_lookahead, self.network.interval, m, p, self.u_line, self.y_line, self._u_sum1,
                self._u_sum2, self._started, x, e)
        if self.adaptive:
            ff, h, z = self._adaptive_forward(x)
        else:
            ff = self.network.forward_batch(x)
        if self._gain is not None:
            ff = ff * self._gain
        elif self.dnn_gain[0] != 1.0:
            ff = ff * self.dnn_gain[0]
        tt = self.tracking_time if self.tracking_time is not None else 10.0 * self.dt
        pid_step(e, ff, self.kp, self.ki, self.kd, self.dt, self.derivative_filter, self.valve_limit,
                 ANTI_WINDUP_MODES[self.anti_windup], tt, self.integral, self.derivative, self.last_error, self.fresh,
                 self._out, self._pid)
        u = self._out  # (predict copies what it returns)
        if self.adaptive:
            self._adapt(h, z, self._pid)
        # the command as the valve gets it (saturated), or the network's own output, into the u line
        push_history(u if self.u_history == "command" else ff, self.valve_limit, m, p, self.u_line, self._u_sum1,
              self._u_sum2)
        self._pointer = (p + 1) % (2 * m * (m + 1))
        return u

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


def _read_gains(path: Path) -> dict[str, Any]:
    """A version-1 'pam-gym PID-DNN gains' file (``ValueError`` naming it otherwise)."""
    tuned = read_json(path, "PID-DNN gains file")
    check_header(tuned, str(path), "PID-DNN gains file", "pam-gym PID-DNN gains", 1, "gains file")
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
    return {name: _tuned_valve(_read_gains(path), path) for name, path in gains.items() if path.exists()}
