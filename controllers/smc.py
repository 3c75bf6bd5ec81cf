"""Sliding-mode control of the third-order muscle-valve plant on a nominal model."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numba
import numpy as np

from controllers.base import Policy, gains_array
from controllers.pid import show_gains
from pam_gym.envs.interface import pam_interface
from pam_gym.physics import formulas
from pam_gym.physics.params import PAMParams
from pam_gym.physics.valve import deadband_jump, deadband_jump_array

__all__ = ["SMC", "SMCModel", "SMCKernel", "LAW_COLUMNS", "smc_opening"]

#: The observation entries the SMC reads, in the order of ``SMCKernel.columns``.
KERNEL_INPUTS = ("position", "velocity", "pressure", "reference", "reference_velocity", "reference_acceleration")
#: The law's per-member numbers in ``SMCKernel.law``: eta [1/s], K [m/s^3], phi [m/s^2], the surface's
#: coefficients k1, k2, k3, and the state estimate's filter weight alpha = dt / (tf + dt) (1: no filter).
LAW_COLUMNS = ("reaching_rate", "gain", "boundary_layer", "k1", "k2", "k3", "alpha")


class SMCModel(NamedTuple):
    """The nominal plant's numbers of an :class:`SMC` (SI units; see ``PAMParams``)."""

    atmospheric_pressure: float  # [Pa]
    supply_pressure: float  # [Pa]
    rest_length: float  # [m]
    braid_b2: float  # braid constant b^2 [m^2]
    braid_k: float  # braid constant [m]
    damping: float  # [N s/m]
    coulomb_friction: float  # [N]
    coulomb_velocity: float  # [m/s]
    mass: float  # [kg]
    gravity: float  # [m/s^2]
    exponent_in: float
    exponent_out: float
    exponent_volume: float
    rt: float  # R T [J/kg]
    k_choked: float  # orifice constants
    k_sub: float
    critical_ratio: float
    inverse_gamma: float
    max_valve_area: float  # [m^2]
    deadband: float  # the dead band inverted [fraction of max_valve_area]: 0 where the env jumps it itself


class SMCKernel(NamedTuple):
    """What the SMC's compiled step reads and writes for a batch of N members (the policy's own
    memory arrays, so a compiled loop that steps them leaves the policy as ``predict`` would)."""

    columns: np.ndarray  # (6,) int64: the observation columns of KERNEL_INPUTS
    scales: np.ndarray  # (6,) their scales to SI
    model: SMCModel
    law: np.ndarray  # (1, 7) or (N, 7): the columns of LAW_COLUMNS, one row for all members or one each
    sigma: np.ndarray  # (N,) integral of the error [m s]
    last_ref_accel: np.ndarray  # (N,) [m/s^2]
    estimate: np.ndarray  # (N, 2) the filtered velocity [m/s] and pressure [Pa abs]
    fresh: np.ndarray  # (N,) bool: no sample since the reset
    integral: bool  # the surface has the integral term
    dt: float  # [s]


@numba.njit(cache=True, nogil=True)
def smc_opening(k, obs, i):
    """:meth:`SMC.predict`'s law for member i of observations obs, compiled, before the saturation
    to the valve limit [mm^2] (``k``: an :class:`SMCKernel`, its memory updated). It rounds
    differently from ``predict``'s numpy (``np.tanh``) in the last bits."""
    c, sc, md = k.columns, k.scales, k.model
    row = k.law[i if k.law.shape[0] > 1 else 0]
    eta, gain, phi, k1, k2, k3, alpha = row[0], row[1], row[2], row[3], row[4], row[5], row[6]
    patm, supply, a_max = md.atmospheric_pressure, md.supply_pressure, md.max_valve_area
    x = np.float64(obs[i, c[0]]) * sc[0]
    v = np.float64(obs[i, c[1]]) * sc[1]
    pressure = np.float64(obs[i, c[2]]) * sc[2] + patm
    r = np.float64(obs[i, c[3]]) * sc[3]
    dr = np.float64(obs[i, c[4]]) * sc[4]
    ddr = np.float64(obs[i, c[5]]) * sc[5]
    if alpha < 1.0:  # the state estimate: velocity and pressure through a first-order low-pass
        if not k.fresh[i]:
            v = k.estimate[i, 0] + alpha * (v - k.estimate[i, 0])
            pressure = k.estimate[i, 1] + alpha * (pressure - k.estimate[i, 1])
        k.estimate[i, 0] = v
        k.estimate[i, 1] = pressure
    dddr = 0.0 if k.fresh[i] else (ddr - k.last_ref_accel[i]) / k.dt
    k.last_ref_accel[i] = ddr
    k.fresh[i] = False
    length = md.rest_length - x
    area = formulas.effective_area(length, md.braid_b2, md.braid_k)
    darea = formulas.effective_area_slope(length, md.braid_k)
    volume = formulas.volume(length, md.braid_b2, md.braid_k)
    friction = md.damping * v + md.coulomb_friction * math.tanh(v / md.coulomb_velocity)
    accel = (formulas.muscle_force(area, pressure, patm) - md.mass * md.gravity - friction) / md.mass
    e, de, dde = x - r, v - dr, accel - ddr
    s = dde + k1 * de + k2 * e + k3 * k.sigma[i]
    f = (darea * v * (pressure - patm) - area * md.exponent_volume * pressure * area * v / volume
         - md.damping * accel) / md.mass
    g_per_exponent = area * md.rt / (volume * md.mass)
    jerk = dddr - k1 * dde - k2 * de - k3 * e - eta * s - gain * min(max(s / phi, -1.0), 1.0)
    needed = jerk - f
    mdot = needed / (g_per_exponent * (md.exponent_in if needed >= 0.0 else md.exponent_out))
    k_choked, k_sub, critical, inv_gamma = md.k_choked, md.k_sub, md.critical_ratio, md.inverse_gamma
    if mdot >= 0.0:
        fill = formulas.orifice_flux(supply, min(pressure, supply), k_choked, k_sub, critical, inv_gamma)
        opening = mdot / fill if pressure < supply else 0.0
    else:
        vent = formulas.orifice_flux(max(pressure, patm), patm, k_choked, k_sub, critical, inv_gamma)
        opening = mdot / vent if pressure > patm else 0.0
    opening = deadband_jump(opening, md.deadband * a_max, a_max)
    if math.isnan(opening):
        opening = 0.0
    opening = min(max(opening, -a_max), a_max)
    if k.integral:  # integrate unless saturated and the error pushes further
        saturated = abs(opening) >= a_max
        if not (saturated and np.sign(e) == -np.sign(opening)):
            k.sigma[i] = k.sigma[i] + e * k.dt
    return opening * 1e6


class SMC(Policy):
    r"""Sliding-mode controller with model-based equivalent control (Shen's scheme).

    With ``e = x - r`` the plant is third order from the valve flow to the
    position. From the measured position x, the velocity estimate v and the
    measured pressure P, on the nominal model (``params``):

    * acceleration from the force law:
      ``a = (A(x)(P - Patm) - M g - c v - F_c tanh(v / v_c)) / M``;
    * sliding surface (``lam`` [1/s]), without / with the integral term
      (``integral=True``, sigma = int e dt, anti-windup while saturated)::

          s = (a - r'') + 2 lam (v - r') + lam^2 e
          s = (a - r'') + 3 lam (v - r') + 3 lam^2 e + lam^3 sigma

    * jerk of the model, ``x''' = f + g mdot`` with
      ``f = (A'(x) v (P - Patm) - A(x) a_V P A(x) v / V(x) - c a) / M`` and
      ``g = A(x) R T a / (V(x) M)`` with ``a = a_in`` where air must enter and
      ``a_out`` where it must leave;
    * reaching law ``s' = -eta s - K sat(s / phi)`` (rate ``eta`` [1/s],
      boundary layer ``phi`` [m/s^2], gain ``K`` [m/s^3]) gives the mass flow needed::

          mdot = (r''' - k1 (a - r'') - k2 (v - r') - k3 e - eta s - K sat(s / phi) - f) / g

      The linear part keeps a model error from pinning ``s`` at the edge of
      the boundary layer, so that the integral term removes the steady error
      that a wrong mass leaves (the acceleration from the force law is then biased);

      (k1, k2, k3 the surface's coefficients; r''' is the difference of the
      observed reference acceleration);
    * the valve opening that delivers mdot through the orifice law: filling,
      ``A_v = mdot / psi(Ps, P)``; venting, ``A_v = mdot / psi(P, Patm)``
      (0 where the port cannot deliver that sign of flow); a dead band of the
      nominal valve is inverted (:func:`pam_gym.physics.valve.deadband_jump`)
      unless the environment jumps the dead band itself (its
      ``compensate_deadband``, read by :meth:`attach`); the result is
      saturated to +-A_max.

    * the state estimate (``filter_time`` tf > 0): the velocity estimate and the measured
      pressure pass a first-order low-pass of time constant tf before the law reads them
      (the velocity estimate is the backward difference of the measured position, so this is
      a filtered derivative). On the bench's loop the raw difference carries about 10 mm/s of
      noise from 0.01 mm of position noise, and the pressure's 0.5 kPa reaches the
      acceleration through the force law: without the filter the equivalent control chatters.

    Args:
        params: the nominal model (``PAMParams``), which may differ from the plant.
        lam: surface bandwidth [1/s]. gain: K [m/s^3]. boundary_layer: phi [m/s^2].
        reaching_rate: eta [1/s] (default: lam). filter_time: tf [s] of the state estimate (0: none).
            Each a number or an array of one value per batch member (a swarm in one object).
        integral: add the integral term.
    """

    def __init__(self, params: PAMParams | None = None, lam: float | np.ndarray = 30.0,
                 gain: float | np.ndarray = 5.0, boundary_layer: float | np.ndarray = 2.0,
                 reaching_rate: float | np.ndarray | None = None, integral: bool = True,
                 filter_time: float | np.ndarray = 0.0, dt: float | None = None) -> None:
        params = PAMParams() if params is None else params
        if not isinstance(params, PAMParams):
            raise TypeError(f"params must be a pam_gym.PAMParams (the nominal model), got {params!r}")
        super().__init__(dt=dt, valve_limit=params.max_valve_area * 1e6)
        reaching_rate = lam if reaching_rate is None else reaching_rate
        values = {}
        for name, value, unit in (("lam", lam, "1/s"), ("gain", gain, "m/s^3"),
                                  ("boundary_layer", boundary_layer, "m/s^2"), ("reaching_rate", reaching_rate, "1/s")):
            arr = np.atleast_1d(np.asarray(value, dtype=np.float64))
            bad = ~(np.isfinite(arr) & (arr > 0))
            if arr.ndim != 1 or np.any(bad):
                shown = float(arr[bad][0]) if arr.ndim == 1 else value
                raise ValueError(f"{name} = {shown!r} {unit} is outside the allowed range (0, inf)")
            values[name] = arr
        values["filter_time"] = gains_array("filter_time", filter_time, "s")
        sizes = {v.size for v in values.values()} - {1}
        if len(sizes) > 1:
            raise ValueError(f"lam, gain, boundary_layer, reaching_rate, filter_time have "
                             f"{[v.size for v in values.values()]} values: give one value or the same number "
                             "per batch member")
        self.size = sizes.pop() if sizes else 1

        def shown(arr):  # a number where one value is given (the repr, the tuned files)
            return float(arr[0]) if arr.size == 1 else arr

        self.params = params
        self.lam, self.gain, self.boundary_layer = (shown(values[k]) for k in ("lam", "gain", "boundary_layer"))
        self.reaching_rate, self.filter_time = shown(values["reaching_rate"]), shown(values["filter_time"])
        self.integral = bool(integral)
        lam_arr = values["lam"]
        if self.integral:
            self.coefficients = (3.0 * lam_arr, 3.0 * lam_arr**2, lam_arr**3)
        else:
            self.coefficients = (2.0 * lam_arr, lam_arr**2, 0.0 * lam_arr)
        self._rt = params.gas_constant * params.temperature
        self._braid = params.braid_constants
        self._orifice = (*params.orifice_constants, params.critical_ratio, 1.0 / params.gamma)
        self.invert_deadband = True  # until attach() learns whether the environment jumps the dead band

    def attach(self, env: Any) -> "SMC":
        """As :meth:`Policy.attach`; the nominal dead band is inverted only on an environment that
        leaves it in the loop (``compensate_deadband`` False): inverting it there too would jump it twice."""
        super().attach(env)
        self.invert_deadband = not pam_interface(env).compensate_deadband
        return self

    def __repr__(self) -> str:
        show = show_gains
        return (f"SMC(lam={show(np.atleast_1d(self.lam))}, gain={show(np.atleast_1d(self.gain))}, "
                f"boundary_layer={show(np.atleast_1d(self.boundary_layer))}, "
                f"reaching_rate={show(np.atleast_1d(self.reaching_rate))}, "
                f"filter_time={show(np.atleast_1d(self.filter_time))}, integral={self.integral}, "
                f"mass={self.params.mass})")

    # ------------------------------------------------------------------ memory
    def _allocate(self, n: int) -> None:
        if self.size not in (1, n):
            raise ValueError(f"this SMC holds {self.size} parameter sets but the batch has {n} observations")
        self.sigma = np.zeros(n)  # m s
        self.last_ref_accel = np.zeros(n)
        self.estimate = np.zeros((n, 2))  # filtered velocity [m/s], pressure [Pa abs]
        self.fresh = np.ones(n, dtype=bool)

    def _reset_members(self, mask: np.ndarray) -> None:
        self.sigma[mask] = 0.0
        self.fresh[mask] = True

    def model(self) -> SMCModel:
        """The nominal plant's numbers as :func:`smc_opening` takes them (the dead band only where
        :meth:`attach` found the environment leaving it in the loop)."""
        p = self.params
        return SMCModel(p.atmospheric_pressure, p.supply_pressure, p.rest_length, *self._braid, p.damping,
                        p.coulomb_friction, p.coulomb_velocity, p.mass, p.gravity, *p.exponents, self._rt,
                        *self._orifice, p.max_valve_area, p.valve_deadband if self.invert_deadband else 0.0)

    def law(self) -> np.ndarray:
        """The law's numbers of :data:`LAW_COLUMNS`, (1, 7) or one row per member (N, 7)."""
        if self.dt is None:
            raise RuntimeError("SMC has no control period: pass dt=... or call attach(env)")
        tf = np.atleast_1d(self.filter_time)
        alpha = np.where(tf > 0.0, self.dt / (tf + self.dt), 1.0)
        columns = [np.atleast_1d(self.reaching_rate), np.atleast_1d(self.gain), np.atleast_1d(self.boundary_layer),
                   *self.coefficients, alpha]
        return np.ascontiguousarray(np.stack(np.broadcast_arrays(*columns), axis=1), dtype=np.float64)

    def kernel(self) -> SMCKernel:
        """The current batch's memory with the law's numbers, as :func:`smc_opening` takes them."""
        lay = self.layout
        columns = np.array([lay.index(name) for name in KERNEL_INPUTS], dtype=np.int64)
        return SMCKernel(columns, np.array([lay.scales[i] for i in columns], dtype=np.float64), self.model(),
                         self.law(), self.sigma, self.last_ref_accel, self.estimate, self.fresh, self.integral,
                         float(self.dt))

    def kernel_state(self, num_members: int) -> SMCKernel:
        """:meth:`kernel` of a fresh batch of ``num_members`` (memory allocated and cleared as the first
        ``predict`` on that batch has it), for a compiled loop that runs :func:`smc_opening`."""
        self.start_batch(num_members)
        return self.kernel()

    # ------------------------------------------------------------------- model
    def _flux(self, pu: np.ndarray, pd: np.ndarray) -> np.ndarray:
        """Orifice mass flux per unit opening [kg/(s m^2)] from pu to pd [Pa], pu >= pd, (N,) arrays."""
        return formulas.orifice_flux_array(np.ascontiguousarray(pu, dtype=np.float64),
                                           np.ascontiguousarray(pd, dtype=np.float64), *self._orifice)

    def _act(self, obs: np.ndarray) -> np.ndarray:
        p = self.params
        a_in, a_out, a_v = p.exponents
        law = self.law()
        eta, gain, phi, k1, k2, k3, alpha = (law[:, j] for j in range(law.shape[1]))
        x = self._si(obs, "position")
        v = self._si(obs, "velocity")
        pressure = self._si(obs, "pressure") + p.atmospheric_pressure
        if np.any(alpha < 1.0):  # the state estimate (class docstring); alpha = 1 passes the sample
            v = np.where(self.fresh, v, self.estimate[:, 0] + alpha * (v - self.estimate[:, 0]))
            pressure = np.where(self.fresh, pressure, self.estimate[:, 1] + alpha * (pressure - self.estimate[:, 1]))
            self.estimate[:, 0] = v
            self.estimate[:, 1] = pressure
        r, dr, ddr = (self._si(obs, n) for n in ("reference", "reference_velocity", "reference_acceleration"))
        dddr = np.where(self.fresh, 0.0, (ddr - self.last_ref_accel) / self.dt)
        self.last_ref_accel = ddr
        self.fresh[:] = False

        length = p.rest_length - x
        area = formulas.effective_area(length, *self._braid)
        darea = formulas.effective_area_slope(length, self._braid[1])
        volume = formulas.volume(length, *self._braid)
        friction = p.damping * v + p.coulomb_friction * np.tanh(v / p.coulomb_velocity)
        accel = (formulas.muscle_force(area, pressure, p.atmospheric_pressure) - p.mass * p.gravity - friction) / p.mass
        e, de, dde = x - r, v - dr, accel - ddr
        s = dde + k1 * de + k2 * e + k3 * self.sigma
        f = (darea * v * (pressure - p.atmospheric_pressure) - area * a_v * pressure * area * v / volume
             - p.damping * accel) / p.mass
        g_per_exponent = area * self._rt / (volume * p.mass)
        jerk = dddr - k1 * dde - k2 * de - k3 * e - eta * s - gain * np.clip(s / phi, -1.0, 1.0)
        needed = jerk - f  # = g mdot, g > 0: its sign says whether air must enter or leave
        mdot = needed / (g_per_exponent * np.where(needed >= 0.0, a_in, a_out))

        fill_flux = self._flux(np.full_like(pressure, p.supply_pressure), np.minimum(pressure, p.supply_pressure))
        vent_flux = self._flux(np.maximum(pressure, p.atmospheric_pressure),
                               np.full_like(pressure, p.atmospheric_pressure))
        with np.errstate(divide="ignore", invalid="ignore"):
            opening = np.where(mdot >= 0.0,
                               np.where(pressure < p.supply_pressure, mdot / fill_flux, 0.0),
                               np.where(pressure > p.atmospheric_pressure, mdot / vent_flux, 0.0))
        a_max = p.max_valve_area
        if self.invert_deadband and p.valve_deadband > 0:
            opening = deadband_jump_array(opening, p.valve_deadband * a_max, a_max)
        opening = np.clip(np.nan_to_num(opening), -a_max, a_max)
        if self.integral:  # integrate unless saturated and the error pushes further
            saturated = np.abs(opening) >= a_max
            self.sigma = np.where(saturated & (np.sign(e) == -np.sign(opening)), self.sigma, self.sigma + e * self.dt)
        return opening * 1e6
