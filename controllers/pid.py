"""Discrete PID on the tracking error, with a filtered derivative and anti-windup."""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from controllers.base import Policy, gains_array
from pam_gym.physics.params import PAPER_MAX_VALVE_AREA

__all__ = ["PID", "PIDLaw", "TABLE2_GAINS", "HAND_TUNED_GAINS", "ANTI_WINDUP_MODES", "pid_step",
           "pid_law", "check_pid_options", "show_gains"]

#: The paper's Table 2 gains (no units printed; read as error in mm -> opening in mm^2).
TABLE2_GAINS = {"kp": 6.490, "ki": 5.653, "kd": 0.2146}

#: Picked by hand from a 48-point grid (kp 2-6, ki 1-6, kd 0.02-0.2) on the default
#: plant's sine, for RMS error with little chattering, and checked at 3 and 7 kg
#: (error in mm -> opening in mm^2).
HAND_TUNED_GAINS = {"kp": 2.0, "ki": 6.0, "kd": 0.1}

#: The anti-windup modes and their codes in :func:`pid_step`.
ANTI_WINDUP_MODES = {"none": 0, "clamping": 1, "back-calculation": 2}


class PIDLaw(NamedTuple):
    """What :func:`pid_step` reads and writes for a batch of N members: the law's constants and the
    members' memory (the policy's own arrays, so a compiled loop that steps them leaves the policy
    as ``predict`` would)."""

    kp: np.ndarray  # [mm^2/mm], (1,) or (N,)
    ki: np.ndarray  # [mm^2/(mm s)], (1,) or (N,)
    kd: np.ndarray  # [mm^2 s/mm], (1,) or (N,)
    dt: float  # control period [s]
    derivative_filter: float  # tf [s]
    valve_limit: float  # [mm^2]
    anti_windup: int  # a value of ANTI_WINDUP_MODES
    tracking_time: float  # Tt of back-calculation [s]
    integral: np.ndarray  # (N,) [mm^2]
    derivative: np.ndarray  # (N,) filtered derivative term [mm^2]
    last_error: np.ndarray  # (N,) [mm]
    fresh: np.ndarray  # (N,) bool: no sample since the reset
    pid_out: np.ndarray  # (N,) the PID part of the last output [mm^2]


@numba.njit(cache=True, nogil=True)
def pid_step(law, error_mm, feedforward, out):
    """One PID sample for every member, in place (compiled: tuning runs it for whole swarms).

    ``law``: a :class:`PIDLaw`. ``out`` = PID output + ``feedforward`` [mm^2] (the PID-DNN's
    network; zeros for the plain PID), with the anti-windup acting on that total;
    ``law.pid_out`` the PID part alone."""
    kp, ki, kd, dt, tf, limit = law.kp, law.ki, law.kd, law.dt, law.derivative_filter, law.valve_limit
    mode, tracking_time = law.anti_windup, law.tracking_time
    integral, derivative, last_error, fresh = law.integral, law.derivative, law.last_error, law.fresh
    for i in range(error_mm.shape[0]):
        # each gain is one value for all members or one per member
        p_gain = kp[i if kp.shape[0] > 1 else 0]
        i_gain = ki[i if ki.shape[0] > 1 else 0]
        d_gain = kd[i if kd.shape[0] > 1 else 0]
        e = error_mm[i]
        previous = e if fresh[i] else last_error[i]
        fresh[i] = False
        derivative[i] = (tf * derivative[i] + d_gain * (e - previous)) / (tf + dt)
        u_pid = p_gain * e + integral[i] + derivative[i]
        u = u_pid + feedforward[i]
        u_sat = min(max(u, -limit), limit)
        step = i_gain * dt * e
        if mode == 1:
            if u != u_sat and (e > 0.0) == (u > 0.0) and e != 0.0:
                step = 0.0
        elif mode == 2:
            step += dt / tracking_time * (u_sat - u)
        integral[i] += step
        last_error[i] = e
        law.pid_out[i] = u_pid
        out[i] = u


def pid_law(policy, pid_out: np.ndarray) -> PIDLaw:
    """The :class:`PIDLaw` of a policy that holds PID's gains, options and memory (``PID``, the
    PID-DNN), with ``pid_out`` (N,) to receive the PID part."""
    tt = policy.tracking_time if policy.tracking_time is not None else 10.0 * policy.dt
    return PIDLaw(policy.kp, policy.ki, policy.kd, float(policy.dt), policy.derivative_filter, policy.valve_limit,
                  ANTI_WINDUP_MODES[policy.anti_windup], float(tt), policy.integral, policy.derivative,
                  policy.last_error, policy.fresh, pid_out)


def check_pid_options(derivative_filter: float, anti_windup: str,
                      tracking_time: float | None) -> tuple[float, str, float | None]:
    """The PID law's options checked (filter tf [s] >= 0, an anti-windup mode, Tt [s] > 0 or None)."""
    if not (derivative_filter >= 0 and np.isfinite(derivative_filter)):
        raise ValueError(f"derivative_filter = {derivative_filter!r} s must be >= 0")
    if anti_windup not in ANTI_WINDUP_MODES:
        raise ValueError(f"anti_windup = {anti_windup!r}; allowed: 'clamping', 'back-calculation', 'none'")
    if tracking_time is not None and not (tracking_time > 0 and np.isfinite(tracking_time)):
        raise ValueError(f"tracking_time = {tracking_time!r} s must be positive")
    return float(derivative_filter), anti_windup, tracking_time


def show_gains(gains: np.ndarray) -> float | str:
    """A gain array for a repr: its value, or how many per-member values it holds."""
    return float(gains[0]) if gains.size == 1 else f"<{gains.size} values>"


class PID(Policy):
    """PID on the error e = r - x_measured, in the paper's units: e in mm, output in mm^2.

    At sample k (period dt)::

        P_k = kp e_k
        D_k = a D_{k-1} + b (e_k - e_{k-1}),  a = tf / (tf + dt),  b = kd / (tf + dt)
        u_k = P_k + I_k + D_k,                 applied: sat(u_k) to +-valve_limit
        I_{k+1} = I_k + ki dt e_k              (forward Euler), with anti-windup:

    * ``"clamping"`` (default): the integrator holds while the output is
      saturated and the error pushes further into saturation;
    * ``"back-calculation"``: ``I_{k+1} += (dt / tracking_time) (sat(u_k) - u_k)``;
    * ``"none"``.

    On the first sample after a reset ``e_{k-1} = e_k`` (no derivative kick)
    and ``I = D = 0``. ``tf = 0`` gives the unfiltered backward difference.

    Args:
        kp: [mm^2/mm]. ki: [mm^2/(mm s)]. kd: [mm^2 s/mm]. Each a number or an
            array of one value per batch member (a whole swarm of gain sets in one object).
        derivative_filter: tf [s].
        anti_windup: ``"clamping"``, ``"back-calculation"`` or ``"none"``.
        tracking_time: Tt [s] of back-calculation (default: dt * 10).
        dt: control period [s] (else taken from the env by ``attach``).
    """

    def __init__(self, kp: float | np.ndarray, ki: float | np.ndarray = 0.0, kd: float | np.ndarray = 0.0, *,
                 derivative_filter: float = 0.005, anti_windup: str = "clamping",
                 tracking_time: float | None = None, dt: float | None = None,
                 valve_limit: float = PAPER_MAX_VALVE_AREA * 1e6) -> None:
        super().__init__(dt=dt, valve_limit=valve_limit)
        self.kp = gains_array("kp", kp, "mm^2/mm")
        self.ki = gains_array("ki", ki, "mm^2/(mm s)")
        self.kd = gains_array("kd", kd, "mm^2 s/mm")
        sizes = {g.size for g in (self.kp, self.ki, self.kd)} - {1}
        if len(sizes) > 1:
            raise ValueError(f"kp, ki, kd have {self.kp.size}, {self.ki.size}, {self.kd.size} values: "
                             "give one value or the same number per batch member")
        self.size = sizes.pop() if sizes else 1
        self.derivative_filter, self.anti_windup, self.tracking_time = check_pid_options(
            derivative_filter, anti_windup, tracking_time)

    @classmethod
    def paper_table2(cls, **kwargs) -> "PID":
        """The paper's Table 2 gains: P 6.490, I 5.653, D 0.2146 (mm -> mm^2)."""
        return cls(**TABLE2_GAINS, **kwargs)

    def __repr__(self) -> str:
        show = show_gains
        return (f"PID(kp={show(self.kp)}, ki={show(self.ki)}, kd={show(self.kd)}, "
                f"derivative_filter={self.derivative_filter}, anti_windup={self.anti_windup!r})")

    # ------------------------------------------------------------------ memory
    def _allocate(self, n: int) -> None:
        if self.size not in (1, n):
            raise ValueError(f"this PID holds {self.size} gain sets but the batch has {n} observations")
        self.integral = np.zeros(n)  # mm^2
        self.derivative = np.zeros(n)  # mm^2
        self.last_error = np.zeros(n)  # mm
        self.fresh = np.ones(n, dtype=bool)
        self._no_feedforward = np.zeros(n)
        self._pid_part = np.empty(n)  # equal to the output: there is no feedforward

    def kernel(self) -> PIDLaw:
        """The gains, options and memory of the current batch as :func:`pid_step` takes them: the one
        law that ``predict`` and a compiled loop both step."""
        return pid_law(self, self._pid_part)

    def kernel_state(self, num_members: int) -> PIDLaw:
        """:meth:`kernel` of a fresh batch of ``num_members`` (memory allocated and cleared as the first
        ``predict`` on that batch has it), for a compiled loop that runs :func:`pid_step` itself on the
        observation's ``"error"`` in mm."""
        self.start_batch(num_members)
        return self.kernel()

    def _reset_members(self, mask: np.ndarray) -> None:
        self.integral[mask] = 0.0
        self.derivative[mask] = 0.0
        self.fresh[mask] = True

    def _act(self, obs: np.ndarray) -> np.ndarray:
        e = self._si(obs, "error") * 1e3  # mm
        out = np.empty(e.shape[0])
        pid_step(self.kernel(), e, self._no_feedforward, out)
        return out
