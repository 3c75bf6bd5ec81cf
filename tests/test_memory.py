"""Memory across steps and across ``reset``, against the equations written out here.

Every controller, wrapper and environment part that remembers something between
steps (the PID's integrator and derivative filter, the PID-DNN's delay lines and
online weights, the SMC's reference history and integral, the residual PID, the
environment's previous action, velocity filter and command delay line, the
harness's recorded action terms, the tuning's per-particle seeds) is run over a
short episode and then, after a reset, over a second, different one, and compared
with a plain-Python loop of the law its docstring states. Batched policies are also
checked member by member against one-member laws with staggered episode starts.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import PID, PIDDNN, SMC
from controllers.pid import HAND_TUNED_GAINS
from controllers.pid_dnn import DNN
from controllers.rl import RLAgent
from controllers.rl.residual import ResidualPIDWrapper
from controllers.tuning import particle_metrics, pid_problem
from pam_gym import PAMParams, PAMPositionEnv, Sensing
from pam_gym.evaluation import Scenario, evaluate
from pam_gym.physics import formulas

DT = 1e-3  # control period [s]
LIMIT = 6.28  # valve limit [mm^2] of the default plant
# the observation's scales (pam_gym.envs.spaces): position, velocity, pressure, reference,
# reference velocity, reference acceleration, error, previous action
SCALES = (0.1, 0.1, 1e5, 0.1, 0.1, 1.0, 0.01, 6.28e-6)


def observations(seed: int, steps: int, members: int = 1, noise: float = 1.0, speed: float = 1.0) -> np.ndarray:
    """A plausible observation stream (steps, members, 8): the mass near a reference moving at
    2 to 6 Hz (``speed``: a factor on that; ``noise``: a factor on the measurement noise)."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * DT
    out = np.empty((steps, members, 8))
    for j in range(members):
        f, phase = speed * rng.uniform(2.0, 6.0), rng.uniform(0.0, 2.0 * math.pi)
        w = 2.0 * math.pi * f
        r = 0.04 + 0.02 * np.sin(w * t + phase)
        dr = 0.02 * w * np.cos(w * t + phase)
        ddr = -0.02 * w * w * np.sin(w * t + phase)
        x = r + 0.003 * np.sin(0.7 * w * t + 2.0 * phase) + noise * 2e-4 * rng.standard_normal(steps)
        v = np.gradient(x, DT)
        p_gauge = PAMParams().holding_gauge_pressure(x) * (1.0 + noise * 0.05 * rng.standard_normal(steps))
        si = np.stack([x, v, p_gauge, r, dr, ddr, r - x, rng.uniform(-6e-6, 6e-6, steps)], axis=-1)
        out[:, j] = si / np.array(SCALES)
    return out


def clip(u: float, limit: float = LIMIT) -> float:
    return min(max(u, -limit), limit)


class LawPID:
    """controllers.PID's docstring for one member: filtered derivative, three anti-windups."""

    def __init__(self, kp, ki, kd, tf=0.005, mode="clamping", tracking_time=None, limit=LIMIT):
        self.kp, self.ki, self.kd, self.tf, self.mode, self.limit = kp, ki, kd, tf, mode, limit
        self.tt = 10.0 * DT if tracking_time is None else tracking_time
        self.reset()

    def reset(self):
        self.integral, self.derivative, self.previous = 0.0, 0.0, None

    def step(self, e: float, feedforward: float = 0.0) -> tuple[float, float]:
        """(saturated total output, PID part) [mm^2] for the error e [mm]."""
        previous = e if self.previous is None else self.previous
        a, b = self.tf / (self.tf + DT), self.kd / (self.tf + DT)
        self.derivative = a * self.derivative + b * (e - previous)
        u_pid = self.kp * e + self.integral + self.derivative
        u = u_pid + feedforward
        sat = clip(u, self.limit)
        if self.mode == "clamping":
            if not (u != sat and e * u > 0.0):  # holds while saturated and pushing further
                self.integral += self.ki * DT * e
        elif self.mode == "back-calculation":
            self.integral += self.ki * DT * e + DT / self.tt * (sat - u)
        else:
            self.integral += self.ki * DT * e
        self.previous = e
        return sat, u_pid

    def output(self, ob: np.ndarray) -> float:
        return self.step(error_mm(ob))[0]


def error_mm(ob: np.ndarray) -> float:
    """The observed error [mm], decoded in float64 as the controllers decode it."""
    return float(ob[6]) * SCALES[6] * 1e3


def run_batched(policy, obs: np.ndarray, starts: dict[int, list[int]]) -> np.ndarray:
    """The policy's outputs (steps, members) [mm^2]; ``starts[k]``: members whose episode starts at step k."""
    steps, members = obs.shape[:2]
    out = np.empty((steps, members))
    for k in range(steps):
        flags = np.zeros(members, dtype=bool)
        flags[starts.get(k, [])] = True
        action, _ = policy.predict(obs[k], episode_start=flags if flags.any() else None)
        out[k] = action[:, 0]
    return out


def run_laws(laws, obs: np.ndarray, starts: dict[int, list[int]]) -> np.ndarray:
    """:func:`run_batched` for one law per member (each with ``reset`` and ``output(observation)``)."""
    steps, members = obs.shape[:2]
    out = np.empty((steps, members))
    for k in range(steps):
        for j in starts.get(k, []):
            laws[j].reset()
        for j in range(members):
            out[k, j] = laws[j].output(obs[k, j])
    return out


def assert_close(got: np.ndarray, want: np.ndarray) -> None:
    # the policies return float32: compare at that precision
    np.testing.assert_allclose(got, want, rtol=2e-6, atol=2e-6)


# ------------------------------------------------------------------------- PID
@pytest.mark.parametrize("mode", ["clamping", "back-calculation", "none"])
def test_pid_integrator_and_derivative_filter_across_reset(mode):
    kp, ki, kd = 2.0, 40.0, 0.1  # a large ki drives it into saturation, where the modes differ
    pid = PID(kp, ki, kd, dt=DT, anti_windup=mode)
    law = LawPID(kp, ki, kd, mode=mode)
    first, second = observations(1, 80)[:, 0], observations(2, 60)[:, 0]
    got, want = [], []
    # three episodes: the first and third start through episode_start, the second through reset()
    for episode, stream in enumerate((first, second, first)):
        if episode == 1:
            pid.reset()
        law.reset()
        for k, ob in enumerate(stream):
            start = None if episode == 1 else np.array([k == 0])
            got.append(pid.predict(ob, episode_start=start)[0][0])
            want.append(law.step(error_mm(ob))[0])
    want = np.array(want)
    assert np.mean(np.abs(want) >= LIMIT) > 0.05 and np.mean(np.abs(want) < LIMIT) > 0.3  # both regimes visited
    assert_close(np.array(got), want)


def test_pid_members_are_independent():
    kp, ki, kd = np.array([2.0, 4.0, 1.0]), np.array([6.0, 30.0, 0.5]), np.array([0.1, 0.02, 0.3])
    obs = observations(3, 70, 3)
    starts = {0: [0, 1, 2], 25: [1], 40: [0, 2], 55: [2]}
    got = run_batched(PID(kp, ki, kd, dt=DT), obs, starts)
    laws = [LawPID(kp[j], ki[j], kd[j]) for j in range(3)]
    assert_close(got, run_laws(laws, obs, starts))
    # and each member of the batch is the one-member PID
    for j in range(3):
        alone = run_batched(PID(kp[j], ki[j], kd[j], dt=DT), obs[:, j:j + 1],
                            {k: [0] for k, m in starts.items() if j in m})
        np.testing.assert_array_equal(alone[:, 0], got[:, j])


# --------------------------------------------------------------------- PID-DNN
def network(m: int, seed: int = 7) -> DNN:
    """A random 5-7-1 network at Ts = m dt, scaled so that each input moves its output."""
    return DNN.random(interval=m * DT, seed=seed, input_offset=[0.0, 0.0, 40.0, 40.0, 40.0],
                      input_scale=[2.0, 2.0, 5.0, 5.0, 5.0], output_offset=0.3, output_scale=2.0)


class LawPIDDNN:
    """The PID-DNN module docstring for one member, from explicit histories (no rings)."""

    def __init__(self, net: DNN, law: LawPID, eta: float = 0.0, lookahead: bool = True,
                 u_history: str = "command", gain: float = 1.0):
        self.net, self.law, self.eta, self.lookahead, self.u_history, self.gain = net, law, eta, lookahead, \
            u_history, gain
        self.m = int(round(net.interval / DT))
        self.reset()

    def reset(self):
        self.ys, self.us = [], []  # measured positions [mm] since the reset; commands [mm^2] sent since it
        self.law.reset()
        self.W1, self.b1 = self.net.W1.copy(), self.net.b1.copy()
        self.W2, self.b2 = self.net.W2[0].copy(), float(self.net.b2[0])

    def output(self, ob: np.ndarray) -> float:
        m, net, ts = self.m, self.net, self.net.interval
        y = ob[0] * SCALES[0] * 1e3
        self.ys.append(y)
        y_before = self.ys[-1 - m] if len(self.ys) > m else self.ys[0]  # y(t - Ts); the first one before it
        n = len(self.us)
        sent = [self.us[j] if j >= 0 else 0.0 for j in range(n - 2 * m, n)]  # zero opening before the reset
        u1, u2 = sum(sent[m:]) / m, sum(sent[:m]) / m
        r = ob[3] * SCALES[3] * 1e3
        if self.lookahead:
            r += ts * 1e3 * ob[4] * SCALES[4] + 0.5 * ts * ts * 1e3 * ob[5] * SCALES[5]
        x = np.array([u1, u2, r, y, y_before])
        z = (x - net.input_offset) / net.input_scale
        h = 1.0 / (1.0 + np.exp(-(self.W1 @ z + self.b1)))
        u_dnn = self.gain * (net.output_offset + net.output_scale * (self.W2 @ h + self.b2))
        sat, u_pid = self.law.step(error_mm(ob), u_dnn)
        if self.eta > 0:  # feedback-error learning, eqs. 18-19 with a linear output
            d3 = u_pid / net.output_scale
            d2 = h * (1.0 - h) * self.W2 * d3
            self.W2 = self.W2 + self.eta * d3 * h
            self.b2 += self.eta * d3
            self.W1 = self.W1 + self.eta * np.outer(d2, z)
            self.b1 = self.b1 + self.eta * d2
        self.us.append(sat if self.u_history == "command" else clip(u_dnn))
        return sat


@pytest.mark.parametrize("m, options", [
    (3, {}),
    (4, {"reference_lookahead": False, "u_history": "network", "dnn_gain": 0.7}),
    (2, {"eta": 1e-3}),
])
def test_piddnn_delay_lines_across_reset(m, options):
    net = network(m)
    gains = {"kp": 1.5, "ki": 4.0, "kd": 0.05}
    policy = PIDDNN(net, **gains, dt=DT, **options)
    law = LawPIDDNN(net, LawPID(**gains), eta=options.get("eta", 0.0),
                    lookahead=options.get("reference_lookahead", True),
                    u_history=options.get("u_history", "command"), gain=options.get("dnn_gain", 1.0))
    # odd lengths: the second episode starts at another phase of the rings
    obs = np.concatenate([observations(4, 47), observations(5, 41)])
    starts = {0: [0], 47: [0]}
    got = run_batched(policy, obs, starts)
    want = run_laws([law], obs, starts)
    assert np.mean(np.abs(want) < LIMIT) > 0.5
    assert_close(got, want)


def test_piddnn_members_are_independent():
    net = network(3, seed=11)
    kp, ki, kd = np.array([1.5, 3.0, 0.5]), np.array([4.0, 1.0, 8.0]), np.array([0.05, 0.0, 0.1])
    eta = np.array([2e-3, 0.0, 8e-3])
    obs = observations(6, 64, 3)
    starts = {0: [0, 1, 2], 20: [1], 31: [0, 2], 45: [2]}
    got = run_batched(PIDDNN(net, kp, ki, kd, eta=eta, dt=DT), obs, starts)
    laws = [LawPIDDNN(net, LawPID(kp[j], ki[j], kd[j]), eta=eta[j]) for j in range(3)]
    assert_close(got, run_laws(laws, obs, starts))
    for j in range(3):
        alone = run_batched(PIDDNN(net, kp[j], ki[j], kd[j], eta=eta[j], dt=DT), obs[:, j:j + 1],
                            {k: [0] for k, members in starts.items() if j in members})
        assert_close(alone[:, 0], got[:, j])


# ------------------------------------------------------------------------- SMC
class LawSMC:
    """controllers.SMC's docstring for one member (a nominal valve without dead band)."""

    def __init__(self, p: PAMParams, lam=30.0, gain=5.0, phi=2.0, eta=None, integral=True):
        self.p, self.gain, self.phi, self.eta, self.integral = p, gain, phi, lam if eta is None else eta, integral
        self.k = (3 * lam, 3 * lam**2, lam**3) if integral else (2 * lam, lam**2, 0.0)
        self.reset()

    def reset(self):
        self.sigma, self.last_ref_accel = 0.0, None

    def output(self, ob: np.ndarray) -> float:
        p = self.p
        a_in, a_out, a_v = p.exponents
        patm = p.atmospheric_pressure
        x, v = ob[0] * SCALES[0], ob[1] * SCALES[1]
        pressure = ob[2] * SCALES[2] + patm
        r, dr, ddr = ob[3] * SCALES[3], ob[4] * SCALES[4], ob[5] * SCALES[5]
        dddr = 0.0 if self.last_ref_accel is None else (ddr - self.last_ref_accel) / DT
        self.last_ref_accel = ddr
        area, volume = float(p.effective_area(x)), float(p.volume(x))
        h = 1e-4  # A(x) is quadratic: the central difference is its slope
        slope = float(p.effective_area(x + h) - p.effective_area(x - h)) / (2 * h)
        accel = (area * (pressure - patm) - p.mass * p.gravity - p.damping * v
                 - p.coulomb_friction * math.tanh(v / p.coulomb_velocity)) / p.mass
        e, de, dde = x - r, v - dr, accel - ddr
        k1, k2, k3 = self.k
        s = dde + k1 * de + k2 * e + k3 * self.sigma
        f = (slope * v * (pressure - patm) - area * a_v * pressure * area * v / volume - p.damping * accel) / p.mass
        g_unit = area * p.gas_constant * p.temperature / (volume * p.mass)
        need = dddr - k1 * dde - k2 * de - k3 * e - self.eta * s - self.gain * clip(s / self.phi, 1.0) - f
        mdot = need / (g_unit * (a_in if need >= 0 else a_out))
        orifice = (*p.orifice_constants, p.critical_ratio, 1.0 / p.gamma)
        if mdot >= 0:
            opening = mdot / formulas.orifice_flux(p.supply_pressure, pressure, *orifice) \
                if pressure < p.supply_pressure else 0.0
        else:
            opening = mdot / formulas.orifice_flux(pressure, patm, *orifice) if pressure > patm else 0.0
        a_max = p.max_valve_area
        opening = clip(opening, a_max)
        if self.integral and not (abs(opening) >= a_max and np.sign(e) == -np.sign(opening)):
            self.sigma += e * DT
        return opening * 1e6


@pytest.mark.parametrize("integral", [True, False])
def test_smc_reference_history_across_reset(integral):
    p = PAMParams(mass=4.0, coulomb_friction=3.0)  # no dead band: the law has no compensation to make
    kwargs = {"lam": 8.0, "gain": 2.0, "boundary_layer": 5.0}
    policy = SMC(p, integral=integral, dt=DT, **kwargs)
    law = LawSMC(p, lam=8.0, gain=2.0, phi=5.0, integral=integral)
    obs = np.concatenate([observations(8, 40, noise=0.05, speed=0.1), observations(9, 30, noise=0.05, speed=0.1)])
    starts = {0: [0], 40: [0]}
    got = run_batched(policy, obs, starts)
    want = run_laws([law], obs, starts)
    assert np.mean(np.abs(want) < LIMIT) > 0.5
    assert_close(got, want)


def test_smc_members_are_independent():
    p = PAMParams(mass=4.0)
    obs = observations(10, 50, 3, noise=0.05, speed=0.1)
    starts = {0: [0, 1, 2], 17: [2], 33: [0, 1]}
    got = run_batched(SMC(p, lam=8.0, gain=2.0, boundary_layer=5.0, dt=DT), obs, starts)
    laws = [LawSMC(p, lam=8.0, gain=2.0, phi=5.0) for _ in range(3)]
    assert_close(got, run_laws(laws, obs, starts))


# ------------------------------------------------------------ residual agents
def test_residual_wrapper_restarts_its_pid():
    """Each reset starts the wrapper's PID afresh: the second episode is a fresh PID's."""
    limit_r = 1.5
    env = PAMPositionEnv(episode_seconds=0.05)
    wrapper = ResidualPIDWrapper(env, HAND_TUNED_GAINS, residual_limit=limit_r)
    twin = PAMPositionEnv(episode_seconds=0.05)
    law = LawPID(**HAND_TUNED_GAINS)
    rng = np.random.default_rng(12)
    near = (0.048, 0.0, float(PAMParams().holding_pressure(0.048)))  # 2 mm from the constant 50 mm
    for seed, options in ((0, {"reference": "sine"}), (1, {"reference": "constant", "state": near})):
        obs, _ = wrapper.reset(seed=seed, options=options)
        ref_obs, _ = twin.reset(seed=seed, options=options)
        law.reset()
        applied = []
        for _ in range(40):
            a = rng.uniform(-1.0, 1.0)
            # the PID's output as a policy returns it (float32), plus the correction
            total = clip(float(np.float32(law.step(error_mm(ref_obs))[0])) + limit_r * float(np.float32(a)))
            obs, _, _, _, info = wrapper.step(np.array([a], dtype=np.float32))
            ref_obs, _, _, _, ref_info = twin.step(np.array([total], dtype=np.float32))
            assert info["action_applied"] == pytest.approx(ref_info["action_applied"], rel=1e-6, abs=1e-9)
            np.testing.assert_allclose(obs, ref_obs, rtol=1e-6, atol=1e-9)
            applied.append(info["action_applied"])
        assert np.mean(np.abs(applied) < LIMIT) > 0.5  # the PID's memory shows in the output


class _FixedModel:
    """Stands in for an SB3 model: a fixed function of the observation, in [-1, 1]."""

    def predict(self, x, deterministic=True):
        return np.tanh(3.0 * x[:, 6:7] - x[:, 0:1]), None


def test_residual_agent_pid_is_per_member():
    agent = RLAgent(_FixedModel(), dt=DT, algorithm="SAC", normaliser=None, action_limit=1.5,
                    residual_gains=HAND_TUNED_GAINS)
    obs = observations(13, 60, 2)
    starts = {0: [0, 1], 22: [1], 41: [0]}
    got = run_batched(agent, obs, starts)

    class Law(LawPID):
        def output(self, ob):
            a = float(np.tanh(3.0 * ob[6] - ob[0]))
            return clip(self.step(error_mm(ob))[0] + 1.5 * np.float32(a))

    assert_close(got, run_laws([Law(**HAND_TUNED_GAINS) for _ in range(2)], obs, starts))


# ------------------------------------------------- environment and harness
VELOCITY_FILTER = 0.004  # [s]


class _CountingPolicy:
    """Open loop with a memory: a_k = 9 sin(0.4 k) + 0.3 e [mm^2] (k since the episode start)."""

    def __init__(self):
        self.k = None

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        if episode_start is not None and np.any(episode_start):
            self.k = 0
        a = 9.0 * math.sin(0.4 * self.k) + 0.3 * error_mm(observation)
        self.k += 1
        return np.array([a], dtype=np.float32), state


def law_episode(env: PAMPositionEnv, seed: int, options: dict, steps: int) -> dict[str, np.ndarray]:
    """The episode of _CountingPolicy by hand, with what the environment's docstrings promise."""
    obs, info = env.reset(seed=seed, options=options)
    assert obs[7] == 0.0
    commanded, applied, xs = [], [], [info["x"]]
    previous = 0.0  # the previous applied action at the reset
    velocity = 0.0
    alpha = VELOCITY_FILTER / (VELOCITY_FILTER + DT)
    for k in range(steps):
        a = float(np.float32(9.0 * math.sin(0.4 * k) + 0.3 * error_mm(obs)))
        obs, reward, _, _, info = env.step(np.array([a], dtype=np.float32))
        sent = clip(a)
        assert info["action_applied"] == pytest.approx(sent, rel=1e-12)
        assert obs[7] * SCALES[7] * 1e6 == pytest.approx(sent, rel=1e-6, abs=1e-6)
        error = info["reference"] - info["x"]  # the sensors are noiseless here
        change = (sent - previous) / 6.28
        assert reward == pytest.approx(-(error / 0.01) ** 2 - 0.01 * change * change, rel=1e-9, abs=1e-12)
        velocity = alpha * velocity + (1.0 - alpha) * (info["x"] - xs[-1]) / DT
        assert obs[1] * SCALES[1] == pytest.approx(velocity, rel=1e-5, abs=1e-6)
        previous = sent
        commanded.append(a)
        applied.append(sent)
        xs.append(info["x"])
    return {"action": np.array(commanded + commanded[-1:]), "action_applied": np.array(applied + applied[-1:]),
            "position": np.array(xs)}


def test_harness_records_the_action_terms_across_episodes():
    """evaluate() twice on one env and policy: each episode starts the policy and the env's
    previous action afresh, and its action terms are those of the window after the warm-up."""
    steps, warmup = 60, 0.02
    env = PAMPositionEnv(episode_seconds=steps * DT, velocity_filter=VELOCITY_FILTER)
    twin = PAMPositionEnv(episode_seconds=steps * DT, velocity_filter=VELOCITY_FILTER)
    policy = _CountingPolicy()
    for seed, options in ((0, {"reference": "sine"}), (3, {"reference": "step", "state": (0.005, 0.0, 1.6e5)})):
        full = evaluate(policy, env, seed=seed, options=options, warmup=warmup)
        lean = evaluate(policy, env, seed=seed, options=options, warmup=warmup,
                        metrics=("saturation_fraction", "action_variation_per_second", "rms_action"))
        want = law_episode(twin, seed, options, steps)
        rec = full.recording
        np.testing.assert_allclose(rec.action, want["action"], rtol=1e-12)
        np.testing.assert_allclose(rec.action_applied, want["action_applied"], rtol=1e-12)
        np.testing.assert_array_equal(rec.position, want["position"])
        t = np.arange(steps + 1) * DT
        window = t >= warmup - 1e-12
        a = want["action_applied"][window]
        assert 0.05 < np.mean(np.abs(a) >= LIMIT) < 0.95
        expected = {"saturation_fraction": np.mean(np.abs(a) >= LIMIT - 1e-9),
                    "action_variation_per_second": np.sum(np.abs(np.diff(a))) / (t[-1] - warmup),
                    "rms_action": math.sqrt(np.mean(a * a))}
        for name, value in expected.items():
            assert full.metrics[name] == pytest.approx(value, rel=1e-12), name
            assert lean.metrics[name] == pytest.approx(value, rel=1e-12), name


def test_command_delay_line_restarts_closed():
    """A delay of d periods is the undelayed plant fed the commands of d steps ago, and
    after a reset the commands of the last episode are gone (the valve starts closed)."""
    d = 3
    delayed = PAMPositionEnv(sensing=Sensing(command_delay_periods=d), episode_seconds=0.05)
    plain = PAMPositionEnv(episode_seconds=0.05)
    rng = np.random.default_rng(14)
    for seed, options in ((0, {}), (1, {"state": (0.02, 0.0, 2.0e5)})):
        delayed.reset(seed=seed, options=options)
        plain.reset(seed=seed, options=options)
        actions = rng.uniform(-6.0, 6.0, 30).astype(np.float32)
        fed = np.concatenate([np.zeros(d, dtype=np.float32), actions[:-d]])
        for a, b in zip(actions, fed):
            *_, info = delayed.step(np.array([a]))
            *_, twin = plain.step(np.array([b]))
            assert (info["x"], info["p"]) == (twin["x"], twin["p"])


# ------------------------------------------------------------------ tuning
def test_particle_cost_does_not_depend_on_its_batch():
    """A particle's cost is its own: the same in any batch, at any position, after any other
    swarm, in a worker's share, and equal to its scenarios' costs evaluated one by one."""
    noisy = Sensing(command_delay_periods=0, position_noise=3e-4, pressure_noise=2e3)
    scenarios = [Scenario("sine", "sine", PAMParams(), seed=5, duration=0.06, warmup=0.01, sensing=noisy),
                 Scenario("step 3 kg", "step", PAMParams(mass=3.0), seed=9, duration=0.06, warmup=0.01,
                          sensing=noisy)]
    problem = pid_problem(scenarios)
    cost = problem.cost_function()
    swarm = np.array([[2.0, 6.0, 0.1], [6.5, 5.7, 0.21], [1.0, 20.0, 0.02], [4.0, 1.0, 0.3]])
    forward = cost(swarm)
    # another swarm of the same size in between: the cost's vector environment is reused
    cost(np.array([[9.0, 50.0, 1.0], [0.5, 0.5, 0.005], [3.0, 3.0, 0.03], [20.0, 100.0, 2.0]]))
    backward = cost(swarm[::-1])[::-1]
    np.testing.assert_array_equal(backward, forward)
    np.testing.assert_array_equal(cost(np.repeat(swarm[2:3], 4, axis=0)), np.repeat(forward[2], 4))
    share, _ = particle_metrics((problem, swarm[1:3]))
    np.testing.assert_array_equal(share["itae"].mean(axis=1), forward[1:3])
    for particle, value in zip(swarm, forward):
        alone = []
        for s in scenarios:
            env = s.make_env()
            result = evaluate(PID(*particle), env, seed=s.seed, options=s.reset_options(), warmup=s.warmup)
            alone.append(result.metrics["itae"])
        assert value == pytest.approx(np.mean(alone), rel=1e-9)
