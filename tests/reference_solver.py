"""An independent tight-tolerance solution of the plant of PHYSICS.md with scipy's solve_ivp.

Written from the equations in ``shared/PHYSICS.md`` alone (it shares no code
with ``pam_gym.physics.plant``): DOP853 at rtol 1e-12, end-stop contacts and lift-offs
as terminal events, the command held constant over each control period.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from pam_gym import PAMParams


class ReferencePlant:
    def __init__(self, params: PAMParams) -> None:
        self.p = params
        g = params.gamma
        self.rt = params.gas_constant * params.temperature
        self.choked = params.discharge_coefficient * math.sqrt(g / self.rt * (2 / (g + 1)) ** ((g + 1) / (g - 1)))
        self.sub = params.discharge_coefficient * math.sqrt(2 * g / (self.rt * (g - 1)))
        self.a_in, self.a_out, self.a_v = params.exponents
        self.k = 4 * math.pi * params.turns**2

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
        d = p.valve_deadband * p.max_valve_area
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

    def rhs(self, y, command, free):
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
        force = a * (pressure - p.atmospheric_pressure) - p.mass * p.gravity - p.damping * v
        force -= p.coulomb_friction * math.tanh(v / p.coulomb_velocity)
        return [v, force / p.mass, dp, dspool, mdot]

    def net_force_at_rest(self, x, pressure):
        p = self.p
        return self.area(x) * (pressure - p.atmospheric_pressure) - p.mass * p.gravity

    def simulate(self, commands, dt, x0=0.0, v0=0.0, p0=None):
        """States (x, v, P, spool, air in) after each control period for commands [m^2]."""
        p = self.p
        y = np.array([x0, v0, p.atmospheric_pressure if p0 is None else p0, 0.0, 0.0])
        mode = 0
        if x0 <= 0 and v0 <= 0:
            mode, y[0], y[1] = -1, 0.0, 0.0
        elif x0 >= p.stroke and v0 >= 0:
            mode, y[0], y[1] = 1, p.stroke, 0.0
        out = np.empty((len(commands), 5))
        scale = np.array([1e-13, 1e-12, 1e-6, 1e-18, 1e-16])
        t = 0.0
        for k, u in enumerate(commands):
            u = float(u)
            t_end = (k + 1) * dt
            while t < t_end - 1e-15:
                if mode != 0:
                    f = self.net_force_at_rest(y[0], y[2])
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

                    def lift(_t, yy):
                        return self.net_force_at_rest(yy[0], yy[2])
                    lift.terminal, lift.direction = True, (1 if stop == -1 else -1)
                    events = [lift]
                sol = solve_ivp(lambda _t, yy: self.rhs(yy, u, free), (t, t_end), y, method="DOP853",
                                rtol=1e-12, atol=scale, events=events)
                y = sol.y[:, -1].copy()
                t = float(sol.t[-1])
                if sol.status == 1:  # an event
                    if free:
                        hit = 0 if sol.t_events[0].size else 1
                        mode = -1 if hit == 0 else 1
                        y[0] = 0.0 if mode == -1 else p.stroke
                        y[1] = 0.0
                    else:
                        mode = 0
            out[k] = y
        return out
