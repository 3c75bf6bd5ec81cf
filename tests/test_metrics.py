"""Tracking metrics against hand-computed truth (pam_gym.evaluation.metrics)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pam_gym.evaluation import metrics as M

A_MAX = 6.28  # mm^2
STROKE = 0.100  # m

KEYS = {"itae", "ise", "iae", "rms_error_mm", "max_error_mm", "rms_error_percent_stroke",
        "max_error_percent_stroke", "rms_action", "saturation_fraction",
        "action_variation_per_second", "window_start", "window_end"}


def trapezoid_by_hand(f: np.ndarray, t: np.ndarray) -> float:
    return float(sum(0.5 * (f[k] + f[k + 1]) * (t[k + 1] - t[k]) for k in range(len(t) - 1)))


# --------------------------------------------------------------------------- integral criteria


@pytest.mark.parametrize("e0", [0.003, -0.0025])
@pytest.mark.parametrize("n", [2, 11, 1001])
def test_constant_error_is_exact(e0, n):
    T = 7.5
    t = np.linspace(0.0, T, n)
    e = np.full(n, e0)
    e_mm = abs(e0) * 1e3
    assert M.iae(t, e) == pytest.approx(e_mm * T, rel=1e-12)
    assert M.ise(t, e) == pytest.approx(e_mm ** 2 * T, rel=1e-12)
    assert M.itae(t, e) == pytest.approx(e_mm * T ** 2 / 2, rel=1e-12)
    assert M.rms_error_mm(t, e) == pytest.approx(e_mm, rel=1e-12)
    assert M.max_error_mm(t, e) == pytest.approx(e_mm, rel=1e-12)


def test_ramp_error_matches_trapezoid_sum_and_bound():
    k = 0.002  # m/s
    T, n = 4.0, 801
    t = np.linspace(0.0, T, n)
    h = t[1] - t[0]
    e = k * t
    # |e| is linear: the trapezoid rule is exact.
    assert M.iae(t, e) == pytest.approx(1e3 * k * T ** 2 / 2, rel=1e-12)
    # t |e| = k t^2: the uniform trapezoid sum of t^2 over [0, T] is T^3/3 + h^2 T/6 exactly,
    # which is the analytic value plus the trapezoid error bound (T h^2 / 12) max|f''|.
    itae = M.itae(t, e)
    assert itae == pytest.approx(1e3 * k * (T ** 3 / 3 + h ** 2 * T / 6), rel=1e-11)
    assert abs(itae - 1e3 * k * T ** 3 / 3) <= 1e3 * T * h ** 2 / 12 * (2 * k) * (1 + 1e-9)
    assert M.ise(t, e) == pytest.approx(1e6 * k ** 2 * (T ** 3 / 3 + h ** 2 * T / 6), rel=1e-11)


def test_irregular_sampling_equals_hand_trapezoid():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.001, 0.02, 300)) + 3.0  # record starting at t[0] = 3 s
    e = 0.004 * np.sin(3 * t) + 0.001 * rng.standard_normal(t.size)
    tau = t - t[0]
    assert M.iae(t, e) == pytest.approx(1e3 * trapezoid_by_hand(np.abs(e), t), rel=1e-12)
    assert M.ise(t, e) == pytest.approx(1e6 * trapezoid_by_hand(e ** 2, t), rel=1e-12)
    assert M.itae(t, e) == pytest.approx(1e3 * trapezoid_by_hand(tau * np.abs(e), t), rel=1e-12)


def test_window_skips_warm_up_on_piecewise_error():
    T, dt = 10.0, 0.01
    t = np.arange(0.0, T + dt / 2, dt)
    e = np.where(t < 2.0 - dt / 2, 0.010, -0.001)  # 10 mm during the warm-up, then -1 mm
    for start in (2.0, 2.005, 3.3):  # on a sample, between samples, later
        L = T - start
        assert M.iae(t, e, start=start) == pytest.approx(1.0 * L, rel=1e-9)
        assert M.ise(t, e, start=start) == pytest.approx(1.0 * L, rel=1e-9)
        # t inside ITAE is the time since t[0], not since the window start
        assert M.itae(t, e, start=start) == pytest.approx((T ** 2 - start ** 2) / 2, rel=1e-9)
        assert M.max_error_mm(t, e, start=start) == pytest.approx(1.0, rel=1e-9)
        assert M.rms_error_mm(t, e, start=start) == pytest.approx(1.0, rel=1e-9)
    # an end before the record end, and the warm-up alone
    assert M.iae(t, e, start=2.5, end=8.0) == pytest.approx(5.5, rel=1e-9)
    assert M.iae(t, e, start=0.0, end=1.5) == pytest.approx(15.0, rel=1e-9)
    # the whole record sees the warm-up
    assert M.max_error_mm(t, e) == pytest.approx(10.0, rel=1e-12)


def test_window_times_are_relative_to_record_start():
    t = np.linspace(0.0, 5.0, 501)
    e = 0.002 * np.cos(2 * t)
    a = np.clip(8.0 * np.sin(5 * t), -A_MAX, A_MAX)
    base = M.tracking_metrics(t, e, a, A_MAX, STROKE, start=1.0, end=4.0)
    shifted = M.tracking_metrics(t + 123.4, e, a, A_MAX, STROKE, start=1.0, end=4.0)
    for key in KEYS:
        assert shifted[key] == pytest.approx(base[key], rel=1e-9, abs=1e-12), key
    assert base["window_start"] == 1.0 and base["window_end"] == 4.0


def test_rms_and_max_of_sine_over_whole_periods():
    A, f = 0.004, 0.5  # 4 mm at 0.5 Hz
    t = np.linspace(0.0, 4.0, 401)  # two whole periods, a sample on each peak
    e = A * np.sin(2 * np.pi * f * t)
    assert M.rms_error_mm(t, e) == pytest.approx(4.0 / math.sqrt(2), rel=1e-12)
    assert M.max_error_mm(t, e) == pytest.approx(4.0, rel=1e-12)
    out = M.tracking_metrics(t, e, np.zeros_like(t), A_MAX, STROKE)
    assert out["rms_error_percent_stroke"] == pytest.approx(100 * (4.0 / math.sqrt(2)) / 100.0, rel=1e-12)
    assert out["max_error_percent_stroke"] == pytest.approx(4.0, rel=1e-12)
    assert out["ise"] == pytest.approx(16.0 / 2 * 4.0, rel=1e-12)


def test_percent_of_stroke():
    assert M.percent_of_stroke(5.0, 0.1) == pytest.approx(5.0)
    assert M.percent_of_stroke(1.0, 0.05) == pytest.approx(2.0)
    np.testing.assert_allclose(M.percent_of_stroke(np.array([1.0, 10.0]), 0.1), [1.0, 10.0])


# --------------------------------------------------------------------------- step response


@pytest.mark.parametrize("y0, y1", [(0.0, 1.0), (0.02, 0.07), (0.08, 0.03)])
def test_rise_time_of_first_order_step(y0, y1):
    tau, dt = 0.5, 1e-3
    t = np.arange(0.0, 5.0, dt)
    y = y0 + (y1 - y0) * (1.0 - np.exp(-t / tau))
    assert M.rise_time(t, y, y0, y1) == pytest.approx(tau * math.log(9.0), abs=dt)
    assert math.isnan(M.rise_time(t[:500], y[:500], y0, y1))  # 90 % is never reached in 0.5 s


def test_settling_time_of_damped_oscillation_within_envelope():
    sigma, wd, band, dt = 2.0, 2 * np.pi * 3.0, 0.02, 1e-4
    t = np.arange(0.0, 4.0, dt)
    y = 1.0 - np.exp(-sigma * t) * np.cos(wd * t)  # |y - 1| <= exp(-sigma t), equal at t = k pi / wd
    ts = M.settling_time(t, y, 1.0, band)
    t_env = math.log(1.0 / band) / sigma  # the envelope enters the band here
    assert t_env - math.pi / wd - dt <= ts <= t_env + dt
    # in metres on a step from 30 to 60 mm
    ts_m = M.settling_time(t, 0.03 + 0.03 * y, 0.06, 0.03 * band)
    assert ts_m == pytest.approx(ts, abs=dt)
    assert math.isnan(M.settling_time(t[t < 1.0], y[t < 1.0], 1.0, band))  # still ringing at 1 s
    assert M.settling_time(t, np.full_like(t, 1.01), 1.0, band) == 0.0


def ramp(t_rel, y0, y1, t_a, t_b):
    """y0 until t_a, a straight line to y1 at t_b, y1 after: exactly linear between any two
    samples that both lie on the ramp, so linear interpolation finds its crossings exactly."""
    return y0 + (y1 - y0) * np.clip((t_rel - t_a) / (t_b - t_a), 0.0, 1.0)


# coarse, irregular samples [s since t[0]]; the ramp runs from 0.3 s to 2.3 s and no sample
# lies on a crossing of 10, 25, 75 or 90 % (0.5, 0.8, 1.8, 2.1 s)
RAMP_T = np.array([0.0, 0.3, 0.77, 1.13, 1.61, 2.02, 2.3, 2.9, 3.5])


@pytest.mark.parametrize("y0, y1", [(0.0, 1.0), (0.02, 0.07), (0.08, 0.03)])
def test_rise_time_interpolates_between_coarse_samples_exactly(y0, y1):
    """The 10 % and 90 % crossings of a coarsely sampled linear ramp lie between samples;
    interpolated linearly they are exact: rise time 0.8 (t_b - t_a) to rounding."""
    t = RAMP_T + 4.0  # a record not starting at 0
    y = ramp(RAMP_T, y0, y1, 0.3, 2.3)
    assert M.rise_time(t, y, y0, y1) == pytest.approx(1.6, abs=1e-12)
    assert M.rise_time(t, y, y0, y1, low=0.25, high=0.75) == pytest.approx(1.0, abs=1e-12)
    # one step per row of a batch, on the shared samples
    rows = np.stack([ramp(RAMP_T, y0, y1, 0.3, 2.3), ramp(RAMP_T, y1, y0, 0.3, 2.3)])
    np.testing.assert_allclose(M.rise_time(t, rows, np.array([y0, y1]), np.array([y1, y0])), [1.6, 1.6],
                               rtol=0, atol=1e-12)


def test_rise_time_from_the_first_sample_above_the_low_level():
    """A record that starts above the 10 % level: the low crossing is the record start."""
    t = np.array([0.0, 0.5, 1.5, 2.0])
    y = np.array([0.2, 0.4, 0.8, 1.0])  # 90 % reached between 1.5 s and 2.0 s, at 1.75 s
    assert M.rise_time(t, y, 0.0, 1.0) == pytest.approx(1.75, abs=1e-12)


def test_rise_time_counts_a_level_reached_exactly():
    """A trace that reaches a level exactly (here the final value, high = 1) has crossed it:
    a ramp sampled on its corner at 2.3 s reaches y1 there."""
    t = RAMP_T
    y = ramp(RAMP_T, 0.02, 0.07, 0.3, 2.3)
    assert y[6] == 0.07 and np.all(y[:6] < 0.07)
    assert M.rise_time(t, y, 0.02, 0.07, low=0.1, high=1.0) == pytest.approx(2.3 - 0.5, abs=1e-12)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_settling_time_interpolates_the_last_exit_exactly(side):
    """A coarsely sampled straight approach to y_final (from above or below) crosses the band
    edge between samples; the interpolated last exit is the exact crossing time."""
    y_final, rate, t_arrive, band = 0.05, 0.01, 3.0, 0.004  # the band edge is crossed at 2.6 s
    t_rel = np.array([0.0, 0.9, 1.7, 2.45, 2.75, 3.0, 3.6, 4.0])
    y = y_final + side * rate * np.clip(t_arrive - t_rel, 0.0, None)
    assert M.settling_time(t_rel + 7.0, y, y_final, band) == pytest.approx(2.6, abs=1e-12)


def test_settling_time_takes_the_last_of_several_exits():
    """A trace that enters the band, leaves it once more and comes back: the settling time is
    the last exit, between the samples at 4 s and 5 s (here y - y_final keeps its sign)."""
    t = np.arange(7.0)
    dev = np.array([-0.02, -0.003, 0.001, 0.003, 0.0075, 0.0025, 0.0])  # edge 0.005 crossed at 4.5 s
    assert M.settling_time(t, 0.05 + dev, 0.05, 0.005) == pytest.approx(4.5, abs=1e-12)
    rows = np.stack([0.05 + dev, 0.05 - dev])
    np.testing.assert_allclose(M.settling_time(t, rows, 0.05, 0.005), [4.5, 4.5], rtol=0, atol=1e-12)


def test_settling_time_exact_when_the_next_sample_lies_across_the_final_value():
    """The last exit of a piecewise-linear trace is where its straight segment crosses the band
    edge, also when the sample after the exit lies on the other side of y_final."""
    t = np.arange(7.0)
    dev = np.array([-0.02, -0.01, 0.001, 0.003, 0.0075, -0.0005, 0.0])  # y - y_final; edge +0.005
    exact = 4.0 + (0.0075 - 0.005) / (0.0075 - (-0.0005))  # 4.3125 s
    assert M.settling_time(t, 0.05 + dev, 0.05, 0.005) == pytest.approx(exact, abs=1e-12)


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_overshoot_of_second_order_step(zeta):
    wn = 10.0
    wd = wn * math.sqrt(1 - zeta ** 2)
    t = np.arange(0.0, 5.0, 1e-3)
    s = 1.0 - np.exp(-zeta * wn * t) / math.sqrt(1 - zeta ** 2) * np.sin(wd * t + math.acos(zeta))
    expected = 100.0 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2))
    y0, y1 = 0.02, 0.05
    assert M.overshoot_percent(y0 + (y1 - y0) * s, y0, y1) == pytest.approx(expected, abs=0.5)
    assert M.overshoot_percent(y1 + (y0 - y1) * s, y1, y0) == pytest.approx(expected, abs=0.5)  # step down
    assert M.overshoot_percent(1.0 - np.exp(-t), 0.0, 1.0) == 0.0


# --------------------------------------------------------------------------- control effort


def test_saturation_fraction_on_hand_made_signal():
    a = np.array([0.0, 6.28, -6.28, 3.0, 6.28 - 1e-12, 6.2, 7.0, -6.279])
    # saturated: 6.28, -6.28, 6.28 - 1e-12 (within tol), 7.0 (beyond) -> 4 of 8
    assert M.saturation_fraction(a, A_MAX) == pytest.approx(0.5)
    assert M.saturation_fraction(a, A_MAX, tol=0.01) == pytest.approx(5 / 8)
    assert M.saturation_fraction(np.zeros(5), A_MAX) == 0.0


def test_action_variation_and_rms_of_square_wave():
    A, dt = 4.0, 0.002
    a = np.repeat([A, -A, A, -A], 250)  # 3 switches of 2 A each
    t = np.arange(a.size) * dt
    assert M.action_variation_per_second(t, a) == pytest.approx(3 * 2 * A / (t[-1] - t[0]), rel=1e-12)
    assert M.rms_action(a) == pytest.approx(A, rel=1e-12)
    assert M.action_variation_per_second(t, np.full_like(t, A)) == 0.0
    # per second of the record's duration, not of the clock: a record starting at 100 s
    assert M.action_variation_per_second(t + 100.0, a) == pytest.approx(3 * 2 * A / (t[-1] - t[0]), rel=1e-12)


def test_tracking_metrics_window_applies_to_action():
    t = np.linspace(0.0, 10.0, 1001)
    a = np.where(t < 2.0, A_MAX, 1.0)  # saturated during the warm-up only
    e = np.full_like(t, 0.001)
    out = M.tracking_metrics(t, e, a, A_MAX, STROKE, start=2.0)
    assert set(out) == KEYS
    assert out["saturation_fraction"] == 0.0
    assert out["rms_action"] == pytest.approx(1.0)
    assert out["action_variation_per_second"] == 0.0
    assert out["window_start"] == 2.0 and out["window_end"] == 10.0
    whole = M.tracking_metrics(t, e, a, A_MAX, STROKE)
    assert whole["saturation_fraction"] == pytest.approx(200 / 1001)
    assert whole["window_end"] == 10.0


def test_units_cover_every_metric():
    t = np.linspace(0.0, 1.0, 11)
    out = M.tracking_metrics(t, np.zeros(11), np.zeros(11), A_MAX, STROKE)
    assert set(out) == KEYS
    assert KEYS <= set(M.UNITS)
    assert set(M.UNITS.values()) <= {"mm s^2", "mm^2 s", "mm s", "mm", "%", "mm^2", "-", "mm^2/s", "s"}
    assert M.UNITS["itae"] == "mm s^2" and M.UNITS["ise"] == "mm^2 s" and M.UNITS["iae"] == "mm s"


# --------------------------------------------------------------------------- batches


def test_batch_equals_per_row():
    rng = np.random.default_rng(1)
    N, T = 4, 300
    t = np.linspace(0.0, 6.0, T)
    e = 0.005 * rng.standard_normal((N, T))
    a = np.clip(8.0 * rng.standard_normal((N, T)), -A_MAX, A_MAX)
    batch = M.tracking_metrics(t, e, a, A_MAX, STROKE, start=1.0, end=5.5)
    for key in KEYS - {"window_start", "window_end"}:
        assert np.shape(batch[key]) == (N,), key
    for i in range(N):
        row = M.tracking_metrics(t, e[i], a[i], A_MAX, STROKE, start=1.0, end=5.5)
        for key in KEYS:
            assert isinstance(row[key], float), key
            value = batch[key] if key.startswith("window") else batch[key][i]
            assert value == pytest.approx(row[key], rel=1e-12, abs=1e-15), key

    # step metrics with one step per row, one of them never settling
    y0 = np.array([0.0, 0.02, 0.08, 0.01])
    y1 = np.array([0.05, 0.07, 0.03, 0.09])
    tau = np.array([0.3, 0.5, 0.8, 5.0])
    s = 1.0 - np.exp(-t[None, :] / tau[:, None]) * np.cos(4.0 * t[None, :])
    y = y0[:, None] + (y1 - y0)[:, None] * s
    rise = M.rise_time(t, y, y0, y1)
    settle = M.settling_time(t, y, y1, 0.001)
    over = M.overshoot_percent(y, y0, y1)
    for i in range(N):
        np.testing.assert_equal(rise[i], M.rise_time(t, y[i], y0[i], y1[i]))
        np.testing.assert_equal(settle[i], M.settling_time(t, y[i], y1[i], 0.001))
        assert over[i] == M.overshoot_percent(y[i], y0[i], y1[i])
    assert math.isnan(settle[3]) and not np.isnan(settle[:3]).any()
    np.testing.assert_array_equal(M.saturation_fraction(a, A_MAX),
                                  [M.saturation_fraction(r, A_MAX) for r in a])
    np.testing.assert_array_equal(M.action_variation_per_second(t, a),
                                  [M.action_variation_per_second(t, r) for r in a])


# --------------------------------------------------------------------------- bad inputs


def test_bad_inputs_raise_with_the_value():
    t = np.linspace(0.0, 2.0, 21)
    e = np.zeros(21)
    a = np.zeros(21)
    with pytest.raises(ValueError, match=r"20 samples.*t has 21"):
        M.iae(t, e[:20])
    with pytest.raises(ValueError, match=r"action has 19 samples"):
        M.tracking_metrics(t, e, a[:19], A_MAX, STROKE)
    with pytest.raises(ValueError, match=r"shape \(2, 21\).*shape \(21,\)"):
        M.tracking_metrics(t, e, np.zeros((2, 21)), A_MAX, STROKE)
    bad_t = t.copy()
    bad_t[5] = bad_t[4]
    with pytest.raises(ValueError, match=r"strictly increasing.*t\[4\] = 0\.4.*t\[5\] = 0\.4"):
        M.ise(bad_t, e)
    with pytest.raises(ValueError, match=r"start = -0\.5 s is outside the record \[0, 2\.0\]"):
        M.itae(t, e, start=-0.5)
    with pytest.raises(ValueError, match=r"end = 3\.0 s is outside the record \[0, 2\.0\]"):
        M.tracking_metrics(t, e, a, A_MAX, STROKE, end=3.0)
    with pytest.raises(ValueError, match=r"start = 1\.5 s must be < end = 1\.0 s"):
        M.iae(t, e, start=1.5, end=1.0)
    with pytest.raises(ValueError, match=r"start = 1\.0 s must be < end = 1\.0 s"):
        M.iae(t, e, start=1.0, end=1.0)
    with pytest.raises(ValueError, match=r"holds 0 sample"):
        M.tracking_metrics(t, e, a, A_MAX, STROKE, start=1.01, end=1.02)
    e_nan = e.copy()
    e_nan[3] = np.nan
    with pytest.raises(ValueError, match=r"error\[3\] = nan m is not finite"):
        M.tracking_metrics(t, e_nan, a, A_MAX, STROKE)
    a_inf = a.copy()
    a_inf[7] = np.inf
    with pytest.raises(ValueError, match=r"action\[7\] = inf mm\^2 is not finite"):
        M.tracking_metrics(t, e, a_inf, A_MAX, STROKE)
    t_nan = t.copy()
    t_nan[2] = np.nan
    with pytest.raises(ValueError, match=r"t\[2\] = nan s is not finite"):
        M.iae(t_nan, e)
    e2 = np.zeros((2, 21))
    e2[1, 4] = np.nan
    with pytest.raises(ValueError, match=r"error\[1, 4\] = nan"):
        M.iae(t, e2)
    for bad in (0.0, -6.28):
        with pytest.raises(ValueError, match=rf"a_max = {bad!r} mm\^2 must be > 0"):
            M.tracking_metrics(t, e, a, bad, STROKE)
        with pytest.raises(ValueError, match=rf"a_max = {bad!r} mm\^2 must be > 0"):
            M.saturation_fraction(a, bad)
    with pytest.raises(ValueError, match=r"a_max = nan mm\^2 is not finite"):
        M.saturation_fraction(a, float("nan"))
    with pytest.raises(ValueError, match=r"stroke = 0\.0 m must be > 0"):
        M.tracking_metrics(t, e, a, A_MAX, 0.0)
    with pytest.raises(ValueError, match=r"band = -0\.1 m must be > 0"):
        M.settling_time(t, e, 0.0, -0.1)
    with pytest.raises(ValueError, match=r"y1 = .*0\.5.* equals y0"):
        M.rise_time(t, e, 0.5, 0.5)
    with pytest.raises(ValueError, match=r"low = 0\.9, high = 0\.1"):
        M.rise_time(t, e, 0.0, 1.0, low=0.9, high=0.1)
    with pytest.raises(ValueError, match=r"at least 2 samples, got 1"):
        M.iae(np.array([0.0]), np.array([0.0]))
    with pytest.raises(ValueError, match=r"shape \(T,\) or \(N, T\), got shape \(2, 3, 21\)"):
        M.iae(t, np.zeros((2, 3, 21)))


# --------------------------------------------------------------------------- properties

_T = 40
_t = np.linspace(0.0, 3.0, _T)
# errors on a 1 nm grid: squares of far smaller values underflow and break the rms <= max identity
_errors = arrays(np.float64, _T, elements=st.integers(-50_000_000, 50_000_000).map(lambda k: k * 1e-9))
_scales = st.floats(-20.0, 20.0, allow_nan=False).filter(lambda c: abs(c) > 1e-3)


@settings(max_examples=50, deadline=None)
@given(e=_errors, c=_scales)
def test_iae_and_itae_scale_linearly_ise_quadratically(e, c):
    for f, power in ((M.iae, 1), (M.itae, 1), (M.ise, 2), (M.rms_error_mm, 1), (M.max_error_mm, 1)):
        assert f(_t, c * e, start=0.4) == pytest.approx(abs(c) ** power * f(_t, e, start=0.4),
                                                        rel=1e-9, abs=1e-12)


@settings(max_examples=50, deadline=None)
@given(e=_errors, a=arrays(np.float64, _T, elements=st.floats(-8.0, 8.0, allow_nan=False, width=64)),
       start=st.floats(0.0, 1.5), length=st.floats(0.2, 1.5))  # >= 2 samples
def test_metrics_of_negated_signals_are_equal(e, a, start, length):
    a = np.clip(a, -A_MAX, A_MAX)
    m = M.tracking_metrics(_t, e, a, A_MAX, STROKE, start=start, end=start + length)
    n = M.tracking_metrics(_t, -e, -a, A_MAX, STROKE, start=start, end=start + length)
    assert m == n
    for key in KEYS - {"window_start", "window_end"}:
        assert m[key] >= 0.0, key
    assert m["max_error_mm"] >= m["rms_error_mm"] * (1 - 1e-12)


@settings(max_examples=50, deadline=None)
@given(e=_errors, split=st.floats(0.05, 2.95))
def test_iae_is_additive_over_windows_for_one_signed_error(e, split):
    # |e| is linear between samples when e keeps its sign, so the node
    # interpolated at the split leaves the trapezoid sum unchanged.
    e = np.abs(e)
    whole = M.iae(_t, e)
    assert M.iae(_t, e, end=split) + M.iae(_t, e, start=split) == pytest.approx(whole, rel=1e-9, abs=1e-12)
    assert M.iae(_t, -e, end=split) + M.iae(_t, -e, start=split) == pytest.approx(whole, rel=1e-9, abs=1e-12)
