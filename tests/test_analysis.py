"""Static and dynamic limits of the plant (pam_gym.physics.analysis).

Independent truth: the docs/model.md reference figures, a quasi-static speed
computed in this file from the docs/model.md equations (own orifice law), and a
simulation of the plant itself with the valve wide open.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from pam_gym import PAMParams
from pam_gym.physics.analysis import (
    Feasibility, check_feasible, full_stroke_times, max_sine_amplitude, speed_limits,
)
from pam_gym.physics.plant import PlantBatch
from pam_gym.signals.references import Constant, Sine, Step, Trapezoid

FAST = settings(max_examples=50, deadline=None)
PAPER = PAMParams.paper()
DEFAULT = PAMParams()
PRESETS = {"paper": PAPER, "default": DEFAULT}
LIMITS = {name: speed_limits(p) for name, p in PRESETS.items()}


# ------------------------------------------ an independent quasi-static model
def _psi(pu: float, pd: float, p: PAMParams) -> float:
    """Orifice flux per unit area [kg/(s m^2)], docs/model.md eq. 13 (corrected)."""
    g, rt = p.gamma, p.gas_constant * p.temperature
    r = pd / pu
    if r <= p.critical_ratio:
        return p.discharge_coefficient * pu * math.sqrt(g / rt * (2 / (g + 1)) ** ((g + 1) / (g - 1)))
    return (p.discharge_coefficient * pu * math.sqrt(2 * g / (rt * (g - 1)))
            * math.sqrt(r ** (2 / g) - r ** ((g + 1) / g)))


def _quasi_static_speed(p: PAMParams, x: float, rising: bool) -> float:
    """|v| at full opening with the force balance A (P - Patm) = M g + c v held along the motion.

    dP/dt = dP/dx v on the balance; the pressure equation then gives
    v (V dP/dx + gamma P A) = gamma R T mdot.
    """
    n2 = 4 * math.pi * p.turns**2
    L = p.rest_length - x
    area = (3 * L * L - p.thread_length**2) / n2
    darea = -6 * L / n2  # dA/dx
    vol = L * (p.thread_length**2 - L * L) / n2
    rt = p.gas_constant * p.temperature
    mg = p.mass * p.gravity

    def residual(v: float) -> float:
        load = mg + p.damping * v
        pressure = p.atmospheric_pressure + load / area
        dp_dx = -load * darea / area**2
        if rising:
            mdot = p.max_valve_area * _psi(p.supply_pressure, pressure, p)
        else:
            mdot = -p.max_valve_area * _psi(pressure, p.atmospheric_pressure, p)
        return v * (vol * dp_dx + p.gamma * pressure * area) - p.gamma * rt * mdot

    if rising:
        # with damping the load grows with v; above this speed the muscle would need more than Ps
        high = ((p.supply_pressure - p.atmospheric_pressure) * area - mg) / p.damping * (1 - 1e-9) \
            if p.damping > 0 else 10.0
        return brentq(residual, 0.0, min(high, 10.0), xtol=1e-14)
    low = -mg / p.damping * (1 - 1e-9) if p.damping > 0 else -10.0
    return -brentq(residual, max(low, -10.0), 0.0, xtol=1e-14)


# ------------------------------------------------------ equilibrium pressure
@pytest.mark.parametrize("x_mm,gauge_kpa", [(0.0, 3.9), (50.0, 7.2), (100.0, 26.2)])
@pytest.mark.parametrize("preset", list(PRESETS))
def test_holding_gauge_pressure_reference_figures(preset, x_mm, gauge_kpa):
    assert PRESETS[preset].holding_gauge_pressure(x_mm * 1e-3) / 1e3 == pytest.approx(gauge_kpa, abs=0.05)


@given(x=st.floats(0.0, 0.1), mass=st.floats(0.5, 20.0))
@FAST
def test_holding_gauge_pressure_balances_the_load(x, mass):
    p = PAPER.replace(mass=mass)
    L = 0.4 - x
    area = (3 * L * L - 0.483**2) / (4 * math.pi * 1.25**2)
    assert float(p.holding_gauge_pressure(x)) == pytest.approx(mass * 9.81 / area, rel=1e-12)


def test_holding_gauge_pressure_vectorised_and_increasing():
    x = np.linspace(0.0, 0.1, 51)
    gauge = PAPER.holding_gauge_pressure(x)
    assert gauge.shape == x.shape
    assert np.all(np.diff(gauge) > 0.0)  # the area shrinks with contraction


# ------------------------------------------------------------- speed limits
def test_speed_limits_grid_and_signs():
    lim = LIMITS["paper"]
    np.testing.assert_allclose(lim.x, np.linspace(0.0, 0.1, 101))
    assert np.all(lim.rise > 0.0) and np.all(lim.descent > 0.0)
    x = np.array([0.0, 0.033, 0.1])
    lim2 = speed_limits(PAPER, x)
    assert lim2.rise.shape == (3,) and lim2.descent.shape == (3,)
    rise, descent = lim.at(0.05)
    assert float(rise) == pytest.approx(float(lim.rise[50])) and float(descent) == pytest.approx(float(lim.descent[50]))


@pytest.mark.parametrize("preset", list(PRESETS))
def test_descent_speeds_in_reference_band(preset):
    # docs/model.md: with the valve wide open the mass descends at only 12-28 mm/s
    d = LIMITS[preset].descent * 1e3
    assert d.min() >= 10.0 and d.max() <= 30.0
    assert d.min() <= 14.0 and d.max() >= 25.0  # the band is actually spanned


@pytest.mark.parametrize("preset", list(PRESETS))
def test_rise_much_faster_than_descent(preset):
    lim = LIMITS[preset]
    ratio = lim.rise.mean() / lim.descent.mean()  # docs/model.md: about 11
    assert 6.0 <= ratio <= 20.0
    assert np.all(lim.rise > 3.0 * lim.descent)


@pytest.mark.parametrize("preset", list(PRESETS))
@pytest.mark.parametrize("x", [0.0, 0.01, 0.05, 0.077, 0.1])
def test_speed_limits_match_independent_quasi_static_model(preset, x):
    p = PRESETS[preset]
    lim = speed_limits(p, np.array([x]))
    assert float(lim.rise[0]) == pytest.approx(_quasi_static_speed(p, x, rising=True), rel=1e-8)
    assert float(lim.descent[0]) == pytest.approx(_quasi_static_speed(p, x, rising=False), rel=1e-8)


@given(mass=st.floats(2.0, 10.0))
@settings(max_examples=15, deadline=None)
def test_heavier_load_descends_faster_and_rises_slower(mass):
    # a heavier load needs more pressure to hold: more air to fill, a larger
    # pressure difference to vent through
    light, heavy = speed_limits(PAPER.replace(mass=mass), np.array([0.05])), \
        speed_limits(PAPER.replace(mass=mass * 1.3), np.array([0.05]))
    assert heavy.descent[0] > light.descent[0]
    assert heavy.rise[0] < light.rise[0]


def _descend(p: PAMParams, x0: float) -> tuple[np.ndarray, np.ndarray]:
    plant = PlantBatch(p, 1, 1e-3)
    plant.reset(x=x0, v=0.0, p=float(p.holding_pressure(x0)))
    xs, ts = [x0], [0.0]
    vent = np.array([-6.28e-6])
    for k in range(1, 6000):
        plant.step(vent, 1e-3)
        xs.append(float(plant.state[0, 0]))
        ts.append(k * 1e-3)
        if xs[-1] < 0.035:
            break
    return np.array(xs), np.array(ts)


def _crossing(xs: np.ndarray, ts: np.ndarray, level: float) -> float:
    i = int(np.argmax(xs < level))
    assert i > 0, "never crossed"
    return float(np.interp(level, [xs[i], xs[i - 1]], [ts[i], ts[i - 1]]))


@pytest.mark.parametrize("preset", list(PRESETS))
def test_simulated_descent_matches_quasi_static_speed(preset):
    p = PRESETS[preset]
    xs, ts = _descend(p, 0.07)
    assert xs[0] == 0.07
    measured = 0.02 / (_crossing(xs, ts, 0.04) - _crossing(xs, ts, 0.06))
    lim = speed_limits(p, np.linspace(0.04, 0.06, 201))
    predicted_time_mean = 0.02 / np.trapezoid(1.0 / lim.descent, lim.x)  # distance / time
    predicted_mean = float(np.mean(lim.descent))
    assert measured == pytest.approx(predicted_time_mean, rel=0.15)
    assert measured == pytest.approx(predicted_mean, rel=0.15)
    assert 0.010 < measured < 0.030


def test_simulated_rise_matches_quasi_static_speed():
    p = PAPER
    plant = PlantBatch(p, 1, 1e-3)
    plant.reset()
    xs, ts = [0.0], [0.0]
    for k in range(1, 2000):
        plant.step(np.array([6.28e-6]), 1e-3)
        xs.append(float(plant.state[0, 0]))
        ts.append(k * 1e-3)
        if plant.contact[0] == 1:
            break
    xs, ts = np.array(xs), np.array(ts)
    t20 = float(np.interp(0.02, xs, ts))
    t80 = float(np.interp(0.08, xs, ts))
    lim = speed_limits(p, np.linspace(0.02, 0.08, 201))
    assert 0.06 / (t80 - t20) == pytest.approx(0.06 / np.trapezoid(1.0 / lim.rise, lim.x), rel=0.2)
    # docs/model.md: the top stop after about 0.56 s at full opening from rest at Patm
    assert ts[-1] == pytest.approx(0.56, abs=0.03)


# ------------------------------------------------------- max sine amplitude
@pytest.mark.parametrize("preset", list(PRESETS))
def test_max_sine_amplitude_at_half_a_hertz(preset):
    # docs/model.md: a 0.5 Hz sine is feasible only up to about 7-9 mm amplitude
    amp = max_sine_amplitude(PRESETS[preset], 0.5, limits=LIMITS[preset])
    assert 0.0065 <= amp <= 0.009


@pytest.mark.parametrize("preset", list(PRESETS))
def test_full_stroke_sine_feasible_only_below_about_0_07_hz(preset):
    p, lim = PRESETS[preset], LIMITS[preset]
    assert max_sine_amplitude(p, 0.04, limits=lim) == pytest.approx(0.05)
    assert max_sine_amplitude(p, 0.1, limits=lim) < 0.05
    assert check_feasible(Sine(0.05, 0.04, 0.05), p, 60.0, limits=lim).feasible
    assert not check_feasible(Sine(0.05, 0.1, 0.05), p, 60.0, limits=lim).feasible
    # the crossover lies near 0.07 Hz
    assert max_sine_amplitude(p, 0.055, limits=lim) == pytest.approx(0.05)
    assert max_sine_amplitude(p, 0.085, limits=lim) < 0.05


@given(f=st.floats(0.7, 5.0))
@FAST
def test_small_sine_limit_is_descent_speed_over_omega(f):
    # for a small amplitude the binding point is the mid-stroke peak descent speed
    amp = max_sine_amplitude(PAPER, f, limits=LIMITS["paper"])
    v_mid = _quasi_static_speed(PAPER, 0.05, rising=False)
    assert 2 * math.pi * f * amp == pytest.approx(v_mid, rel=0.05)
    assert 2 * math.pi * f * amp <= v_mid * (1 + 1e-3)


@given(f=st.floats(0.1, 3.0))
@FAST
def test_max_sine_amplitude_agrees_with_check_feasible(f):
    lim = LIMITS["paper"]
    amp = max_sine_amplitude(PAPER, f, limits=lim)
    duration = 1.5 / f
    assert check_feasible(Sine(0.97 * amp, f, 0.05), PAPER, duration, limits=lim, sample_time=1e-3).feasible
    if amp < 0.05:
        assert not check_feasible(Sine(1.05 * amp, f, 0.05), PAPER, duration, limits=lim, sample_time=1e-3).feasible


def test_max_sine_amplitude_decreases_with_frequency():
    amps = [max_sine_amplitude(PAPER, f, limits=LIMITS["paper"]) for f in (0.1, 0.2, 0.5, 1.0, 2.0)]
    assert all(a > b for a, b in zip(amps, amps[1:]))


def test_max_sine_amplitude_respects_offset_room():
    assert max_sine_amplitude(PAPER, 0.01, offset=0.02, limits=LIMITS["paper"]) == pytest.approx(0.02)
    assert max_sine_amplitude(PAPER, 0.01, offset=0.1, limits=LIMITS["paper"]) == 0.0


@pytest.mark.parametrize("kwargs", [
    dict(frequency=0.0), dict(frequency=-1.0), dict(frequency=math.inf), dict(frequency=math.nan),
    dict(frequency=0.5, offset=-0.01), dict(frequency=0.5, offset=0.11),
])
def test_max_sine_amplitude_rejects_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        max_sine_amplitude(PAPER, **kwargs)


# ------------------------------------------------------------ check_feasible
@pytest.mark.parametrize("ref", [Constant(0.11), Sine(0.06, 0.01, 0.06), Step(final=0.15, time=1.0)],
                         ids=["constant", "sine", "step"])
def test_check_feasible_rejects_references_outside_the_stroke(ref):
    result = check_feasible(ref, PAPER, 60.0, limits=LIMITS["paper"])
    assert isinstance(result, Feasibility)
    assert not result.feasible and not bool(result)
    assert result.worst_speed_ratio == math.inf
    assert "outside" in result.message


def test_check_feasible_rejects_a_too_fast_sine_and_accepts_a_slow_one():
    lim = LIMITS["paper"]
    fast = check_feasible(Sine(0.02, 0.5, 0.05), PAPER, 10.0, limits=lim)
    assert not fast and fast.worst_speed_ratio > 1.0
    assert "descent" in fast.message
    slow = check_feasible(Sine(0.01, 0.05, 0.05), PAPER, 40.0, limits=lim)
    assert slow and 0.0 < slow.worst_speed_ratio <= 1.0
    # required 2 pi f A = 3.14 mm/s against at least 11 mm/s available
    assert slow.worst_speed_ratio < 2 * math.pi * 0.05 * 0.01 / 0.011
    assert check_feasible(Constant(0.05), PAPER, 10.0, limits=lim).worst_speed_ratio == 0.0


def test_check_feasible_is_asymmetric_between_rise_and_descent():
    lim = LIMITS["paper"]
    # 40 mm/s up is far below the ~100+ mm/s rise limit; 40 mm/s down exceeds every descent limit
    fast_fall = Trapezoid(low=0.01, high=0.09, rise_time=2.0, high_dwell=1.0, fall_time=2.0, low_dwell=1.0)
    slow_fall = Trapezoid(low=0.01, high=0.09, rise_time=2.0, high_dwell=1.0, fall_time=8.0, low_dwell=1.0)
    result = check_feasible(fast_fall, PAPER, 12.0, limits=lim)
    assert not result and "descent" in result.message
    assert check_feasible(slow_fall, PAPER, 24.0, limits=lim).feasible


def test_check_feasible_speed_margin():
    lim = LIMITS["paper"]
    ref = Sine(0.04, 0.05, 0.05)
    ratio = check_feasible(ref, PAPER, 40.0, limits=lim).worst_speed_ratio
    assert check_feasible(ref, PAPER, 40.0, limits=lim, speed_margin=1.01 * ratio).feasible
    assert not check_feasible(ref, PAPER, 40.0, limits=lim, speed_margin=0.99 * ratio).feasible


def test_check_feasible_catches_jumps_by_sampled_differences():
    result = check_feasible(Step(final=0.05, time=0.5), PAPER, 2.0, limits=LIMITS["paper"])
    assert not result
    assert result.worst_time == pytest.approx(0.5, abs=0.01)


def test_check_feasible_default_limits_match_precomputed():
    ref = Sine(0.03, 0.1, 0.05)
    a = check_feasible(ref, PAPER, 20.0)
    b = check_feasible(ref, PAPER, 20.0, limits=LIMITS["paper"])
    assert a.feasible == b.feasible and a.worst_speed_ratio == pytest.approx(b.worst_speed_ratio)


# --------------------------------------------------------- full stroke times
@pytest.mark.parametrize("preset", list(PRESETS))
def test_full_stroke_times(preset):
    p = PRESETS[preset]
    rise, descent = full_stroke_times(p)
    assert rise > 0.0 and descent > 0.0
    assert descent / rise > 5.0
    # independent: time = integral of dx / v over the stroke
    x = np.linspace(0.0, 0.1, 81)
    up = np.trapezoid([1.0 / _quasi_static_speed(p, xi, True) for xi in x], x)
    down = np.trapezoid([1.0 / _quasi_static_speed(p, xi, False) for xi in x], x)
    assert rise == pytest.approx(up, rel=1e-3)
    assert descent == pytest.approx(down, rel=1e-3)
    # the descent at 12-28 mm/s takes 100 mm / (28..12 mm/s) = 3.6-8.3 s
    assert 3.5 < descent < 8.5


def test_infeasibility_message_names_the_position_of_the_limit_it_quotes():
    """A jump from 0 to 50 mm: the quoted limit is the one at 25 mm, and the message says so."""
    result = check_feasible(Step(final=0.05, time=0.5), DEFAULT, 1.0)
    assert not result.feasible
    rise_at_25mm = float(speed_limits(DEFAULT, np.array([0.025])).rise[0])
    assert f"at 25.0 mm, the middle of that move, at most {rise_at_25mm * 1e3:.1f} mm/s" in result.message
    assert "from 0.0 to 50.0 mm" in result.message
