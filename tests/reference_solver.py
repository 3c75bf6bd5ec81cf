"""An independent tight-tolerance solution of the plant of ``docs/model.md`` with scipy's solve_ivp.

Written from the equations in ``docs/model.md`` alone: it imports neither
``pam_gym.physics.plant`` nor ``pam_gym.physics.formulas`` and shares no code
with them (only the parameter record ``PAMParams`` is read). DOP853 at rtol
1e-12 integrates the five states (x, v, P, spool, air in); the spool lag is
integrated as the ODE ``ds/dt = (u - s) / tau`` rather than solved in closed form.

What it models, each from the equations:

* the printed model (geometry, force law, orifice law with reverse flow,
  adiabatic or polytropic pressure equation with separate exponents a_in,
  a_out, a_V);
* viscous damping and smoothed Coulomb friction;
* the valve's first-order spool lag and its dead band (rescaled outside);
* the command delay: the valve receives the command of ``command_delay_periods``
  control periods ago, closed before the first;
* an external force on the mass (positive lifting, against gravity), given per
  control period and held over it, added to the force balance beside the weight;
* hard inelastic end stops: contacts and lift-offs are terminal events, after
  which the integration restarts in the new mode.

Sensor noise is not modelled (it does not act on the plant).

The integration is also restarted where the right-hand side is not smooth,
so that DOP853 never steps across a kink: where the spool crosses an edge of
the dead band (or zero without one), where the pressure crosses the supply or
the atmospheric pressure (the orifice flow goes like sqrt(|dP|) there and,
with a_in != a_out, dP/dt jumps), and where the pressure ratio crosses the
critical ratio (choked/subsonic switch).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from pam_gym import PAMParams

#: Absolute tolerances of the states (x [m], v [m/s], P [Pa], spool [m^2], air [kg]).
ATOL = np.array([1e-13, 1e-12, 1e-6, 1e-18, 1e-16])
RTOL = 1e-12


class ReferencePlant:
    """The plant of ``params`` solved to about 1e-12 relative accuracy.

    ``simulate`` takes the commands the environment applied (before its delay
    line); ``command_delay_periods`` (the loop's, ``Sensing``) is applied here. For a
    comparison with the bare plant core (``PlantBatch``, which has no delay line) use 0.
    """

    def __init__(self, params: PAMParams, command_delay_periods: int = 0) -> None:
        self.p = params
        self.delay = int(command_delay_periods)
        g = params.gamma
        self.rt = params.gas_constant * params.temperature
        self.choked = params.discharge_coefficient * math.sqrt(g / self.rt * (2 / (g + 1)) ** ((g + 1) / (g - 1)))
        self.sub = params.discharge_coefficient * math.sqrt(2 * g / (self.rt * (g - 1)))
        self.a_in, self.a_out, self.a_v = params.exponents
        self.k = 4 * math.pi * params.turns**2
        self.deadband = params.valve_deadband * params.max_valve_area

    def area(self, x):
        length = self.p.rest_length - x
        return (3 * length**2 - self.p.thread_length**2) / self.k

    def volume(self, x):
        length = self.p.rest_length - x
        return length * (self.p.thread_length**2 - length**2) / self.k

    def psi(self, pu, pd):
        g = self.p.gamma
        r = pd / pu
        if r <= self.p.critical_ratio:
            return self.choked * pu
        return self.sub * pu * math.sqrt(max(r ** (2 / g) - r ** ((g + 1) / g), 0.0))

    def opening(self, spool):
        p = self.p
        d = self.deadband
        if abs(spool) <= d:
            return 0.0
        return math.copysign((abs(spool) - d) * p.max_valve_area / (p.max_valve_area - d), spool)

    def mass_flow(self, pressure, opening):
        p = self.p
        if opening == 0.0:
            return 0.0
        pu, pd = (p.supply_pressure, pressure) if opening > 0 else (pressure, p.atmospheric_pressure)
        if pd <= pu:
            flow = abs(opening) * self.psi(pu, pd)
            return flow if opening > 0 else -flow
        flow = abs(opening) * self.psi(pd, pu)  # reversed
        return -flow if opening > 0 else flow

    def rhs(self, y, command, free, external=0.0):
        p = self.p
        x, v, pressure, spool, _ = y
        if p.valve_time_constant > 0:
            dspool = (command - spool) / p.valve_time_constant
            opening = self.opening(spool)
        else:
            dspool = 0.0
            opening = self.opening(command)
        mdot = self.mass_flow(pressure, opening)
        vol = self.volume(x)
        exponent = self.a_in if mdot >= 0 else self.a_out
        dp = self.rt / vol * exponent * mdot
        if not free:
            return [0.0, 0.0, dp, dspool, mdot]
        a = self.area(x)
        dp -= self.a_v * pressure * a * v / vol
        force = a * (pressure - p.atmospheric_pressure) - p.mass * p.gravity + external - p.damping * v
        force -= p.coulomb_friction * math.tanh(v / p.coulomb_velocity)
        return [v, force / p.mass, dp, dspool, mdot]

    def net_force_at_rest(self, x, pressure, external=0.0):
        p = self.p
        return self.area(x) * (pressure - p.atmospheric_pressure) - p.mass * p.gravity + external

    def _kink_functions(self):
        """Functions of the state that cross zero where the right-hand side has a kink."""
        p = self.p
        funcs = [lambda y, c=c: y[2] - c for c in (p.supply_pressure, p.atmospheric_pressure,
                                                  p.critical_ratio * p.supply_pressure,
                                                  p.atmospheric_pressure / p.critical_ratio)]
        if p.valve_time_constant > 0:
            edges = (-self.deadband, self.deadband) if self.deadband > 0 else (0.0,)
            funcs += [lambda y, e=e: y[3] - e for e in edges]
        return funcs

    def delayed(self, commands):
        """The commands the valve receives: those applied ``command_delay_periods`` earlier, 0 before."""
        commands = np.asarray(commands, dtype=float)
        return np.concatenate([np.zeros(self.delay), commands])[: commands.size]

    def simulate(self, commands, dt, x0=0.0, v0=0.0, p0=None, forces=None):
        """States (x, v, P, spool, air in) after each control period for the applied commands [m^2] and the
        external forces [N, positive lifting] held over each period (None: none)."""
        p = self.p
        y = np.array([x0, v0, p.atmospheric_pressure if p0 is None else p0, 0.0, 0.0])
        mode = 0
        if x0 <= 0 and v0 <= 0:
            mode, y[0], y[1] = -1, 0.0, 0.0
        elif x0 >= p.stroke and v0 >= 0:
            mode, y[0], y[1] = 1, p.stroke, 0.0
        commands = self.delayed(commands)
        forces = np.zeros(len(commands)) if forces is None else np.asarray(forces, dtype=float)
        out = np.empty((len(commands), 5))
        kinks = self._kink_functions()
        # thresholds below which a kink function counts as "on its surface" at a segment start
        on_surface = [1e-9] * 4 + [1e-21] * (len(kinks) - 4)
        last_kink = None
        t = 0.0
        for k, u in enumerate(commands):
            u, f_ext = float(u), float(forces[k])
            t_end = (k + 1) * dt
            while t < t_end - 1e-15:
                if mode != 0:
                    f = self.net_force_at_rest(y[0], y[2], f_ext)
                    if (mode == -1 and f > 0) or (mode == 1 and f < 0):
                        mode = 0
                free = mode == 0
                if free:
                    def hit_low(_t, yy):
                        return yy[0]
                    hit_low.terminal, hit_low.direction = True, -1

                    def hit_high(_t, yy):
                        return yy[0] - p.stroke
                    hit_high.terminal, hit_high.direction = True, 1
                    events = [hit_low, hit_high]
                else:
                    stop = mode

                    def lift(_t, yy, f_ext=f_ext):
                        return self.net_force_at_rest(yy[0], yy[2], f_ext)
                    lift.terminal, lift.direction = True, (1 if stop == -1 else -1)
                    events = [lift]
                n_mode_events = len(events)
                kink_ids = []
                for j, g in enumerate(kinks):
                    # a kink the state sits on (just located, or held there) would fire at once
                    if j == last_kink or abs(g(y)) <= on_surface[j]:
                        continue

                    def kink(_t, yy, g=g):
                        return g(yy)
                    kink.terminal, kink.direction = True, 0
                    events.append(kink)
                    kink_ids.append(j)
                sol = solve_ivp(lambda _t, yy, u=u, free=free, f_ext=f_ext: self.rhs(yy, u, free, f_ext), (t, t_end), y,
                                method="DOP853", rtol=RTOL, atol=ATOL, events=events)
                y = sol.y[:, -1].copy()
                t = float(sol.t[-1])
                last_kink = None
                if sol.status == 1:  # an event
                    fired = [i for i, te in enumerate(sol.t_events) if te.size]
                    i = fired[0]
                    if i >= n_mode_events:
                        last_kink = kink_ids[i - n_mode_events]
                    elif free:
                        mode = -1 if i == 0 else 1
                        y[0] = 0.0 if mode == -1 else p.stroke
                        y[1] = 0.0
                    else:
                        mode = 0
            out[k] = y
        return out
