"""Reference and excitation signals: derivatives, consistency of the evaluation
paths, hand-checked shapes, feasibility of the built-in references, and the
paper's eq. 21 with Table 3 recomputed by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pam_gym import PAMParams
from pam_gym.physics.analysis import check_feasible, speed_limits
from pam_gym.signals.excitations import APRBS, Eq21Excitation
from pam_gym.signals.named import REFERENCE_NAMES, named_reference, random_reference
from pam_gym.signals.references import Constant, MultiSine, RandomReference, Reference, Sine, Step, Trapezoid

FAST = settings(max_examples=50, deadline=None)
PRESETS = {"default": PAMParams(), "paper": PAMParams.paper()}
LIMITS = {name: speed_limits(p) for name, p in PRESETS.items()}


def _examples() -> dict[str, Reference]:
    return {
        "constant": Constant(0.042),
        "step": Step(final=0.05, time=0.5, initial=0.01),
        "multisine": MultiSine(0.05, [0.01, 0.004, 0.002], [0.2, 0.7, 1.9], [0.3, 1.1, -2.0]),
        "sine": Sine(amplitude=0.03, frequency=0.3, offset=0.05, phase=0.4),
        "trapezoid": Trapezoid(low=0.005, high=0.085, rise_time=4.0, high_dwell=3.0, fall_time=8.0, low_dwell=5.0),
    }


EXAMPLES = _examples()


def _corner_times(ref: Reference) -> np.ndarray:
    if isinstance(ref, Trapezoid):
        base = np.array([0.0, ref.low_dwell, ref.low_dwell + ref.rise_time,
                         ref.low_dwell + ref.rise_time + ref.high_dwell])
        return (base[None, :] + ref.period * np.arange(-1, 10)[:, None]).ravel()
    if isinstance(ref, Step):
        return np.array([ref.time])
    return np.array([])


def _away_from_corners(ref: Reference, t: float, gap: float) -> bool:
    corners = _corner_times(ref)
    return corners.size == 0 or np.min(np.abs(corners - t)) > gap


# ----------------------------------------------------------- derivatives
@pytest.mark.parametrize("name", list(EXAMPLES))
@given(t=st.floats(min_value=0.01, max_value=60.0))
@FAST
def test_derivatives_match_central_differences(name, t):
    ref = EXAMPLES[name]
    h = 1e-5
    if not _away_from_corners(ref, t, 3 * h):
        return
    r_plus, dr_plus, _ = ref.evaluate(t + h)
    r_minus, dr_minus, _ = ref.evaluate(t - h)
    _, dr, ddr = ref.evaluate(t)
    assert dr == pytest.approx((r_plus - r_minus) / (2 * h), rel=1e-6, abs=1e-9)
    assert ddr == pytest.approx((dr_plus - dr_minus) / (2 * h), rel=1e-6, abs=1e-8)


def test_multisine_derivatives_analytic():
    ref = MultiSine(0.05, [0.01, 0.002], [0.5, 3.0], [0.2, -1.0])
    t = 1.234
    w = 2 * math.pi * np.array([0.5, 3.0])
    a = np.array([0.01, 0.002])
    arg = w * t + np.array([0.2, -1.0])
    r, dr, ddr = ref.evaluate(t)
    assert r == pytest.approx(0.05 + np.sum(a * np.sin(arg)), rel=1e-14)
    assert dr == pytest.approx(np.sum(a * w * np.cos(arg)), rel=1e-14)
    assert ddr == pytest.approx(-np.sum(a * w * w * np.sin(arg)), rel=1e-14)


# ------------------------------------------------- scalar vs array vs into
@pytest.mark.parametrize("name", list(EXAMPLES))
@given(times=st.lists(st.floats(min_value=0.0, max_value=100.0), min_size=1, max_size=20))
@FAST
def test_float_and_array_time_agree(name, times):
    ref = EXAMPLES[name]
    t = np.array(times)
    arr = [np.asarray(v) for v in ref.evaluate(t)]
    for k, tk in enumerate(times):
        scalar = ref.evaluate(float(tk))
        for j in range(3):
            assert np.isscalar(scalar[j]) or np.ndim(scalar[j]) == 0
            assert np.allclose(float(scalar[j]), arr[j][k], rtol=1e-12, atol=1e-15), (j, tk)
    np.testing.assert_allclose(ref(t), arr[0], rtol=0, atol=0)


@pytest.mark.parametrize("name", list(EXAMPLES))
@given(times=st.lists(st.floats(min_value=0.0, max_value=100.0), min_size=1, max_size=20))
@FAST
def test_evaluate_into_matches_evaluate(name, times):
    ref = EXAMPLES[name]
    t = np.array(times, dtype=np.float64)
    out = np.full((t.size, 3), np.nan)
    ref.evaluate_into(t, out)
    expected = np.column_stack([np.broadcast_to(np.asarray(v, dtype=float), t.shape) for v in ref.evaluate(t)])
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------- Constant
def test_constant():
    ref = Constant(0.03)
    assert ref.evaluate(2.0) == (0.03, 0.0, 0.0)
    assert ref.bounds() == (0.03, 0.03)
    r, dr, ddr = ref.evaluate(np.linspace(0, 5, 7))
    assert np.all(r == 0.03) and np.all(dr == 0.0) and np.all(ddr == 0.0)
    assert Constant(0.0).bounds() == (0.0, 0.0)


@pytest.mark.parametrize("value", [-1e-6, -0.01, math.nan, math.inf])
def test_constant_rejects_bad_values(value):
    with pytest.raises(ValueError):
        Constant(value)


# ----------------------------------------------------------------- Step
def test_step_switches_at_its_time():
    ref = Step(final=0.05, time=0.5, initial=0.01)
    assert ref.evaluate(0.4999)[0] == 0.01
    assert ref.evaluate(0.5)[0] == 0.05
    assert ref.evaluate(3.0) == (0.05, 0.0, 0.0)
    assert ref.bounds() == (0.01, 0.05)
    assert Step(final=0.01, initial=0.05).bounds() == (0.01, 0.05)  # a downward step
    assert Step(final=0.02).evaluate(0.0)[0] == 0.0  # default initial 0 ... switching at 0.5 s


@pytest.mark.parametrize("kwargs", [
    dict(final=-0.01), dict(final=0.05, initial=-0.001), dict(final=0.05, time=-1.0),
    dict(final=0.05, time=math.nan), dict(final=0.05, time=math.inf), dict(final=math.inf),
    dict(final=0.05, initial=math.nan),
])
def test_step_rejects_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        Step(**kwargs)


# ------------------------------------------------------------- MultiSine
def test_multisine_bounds_conservative_and_rejects_negative():
    ref = MultiSine(0.05, [0.01, -0.02], [0.3, 1.0])
    assert ref.bounds() == pytest.approx((0.02, 0.08), abs=1e-15)
    r = ref(np.linspace(0.0, 100.0, 20001))
    lo, hi = ref.bounds()
    assert r.min() >= lo - 1e-15 and r.max() <= hi + 1e-15
    with pytest.raises(ValueError):
        MultiSine(0.01, [0.02], [1.0])  # goes to -10 mm
    with pytest.raises(ValueError):
        MultiSine(0.05, [0.01], [-1.0])  # negative frequency
    with pytest.raises(ValueError):
        MultiSine(0.05, [0.01], [math.inf])
    with pytest.raises(ValueError):
        MultiSine(0.05, [0.01, 0.01], [1.0])  # shape mismatch
    with pytest.raises(ValueError):
        MultiSine(math.nan, [0.01], [1.0])


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 8))
@FAST
def test_stack_evaluates_each_reference_at_its_own_time_bit_identically(seed, n):
    rng = np.random.default_rng(seed)
    refs: list[MultiSine] = []
    for _ in range(n):
        if rng.uniform() < 0.4:
            amp = rng.uniform(0.0, 0.04)
            refs.append(Sine(amplitude=amp, frequency=rng.uniform(0.01, 1.0),
                             offset=amp + rng.uniform(0.0, 0.02), phase=rng.uniform(-3, 3)))
        else:
            k = int(rng.integers(1, 5))
            amps = rng.uniform(0.0, 0.01, k)
            refs.append(MultiSine(0.05, amps, rng.uniform(0.0, 2.0, k), rng.uniform(0, 2 * math.pi, k)))
    stacked = MultiSine.stack(refs)
    t = rng.uniform(0.0, 100.0, n)
    out = np.empty((n, 3))
    stacked.evaluate_into(t, out)
    for m, ref in enumerate(refs):
        single = np.empty((1, 3))
        ref.evaluate_into(t[m:m + 1].copy(), single)
        assert np.array_equal(out[m], single[0]), (m, out[m], single[0])
        np.testing.assert_allclose(out[m], ref.evaluate(float(t[m])), rtol=1e-12, atol=1e-15)
    # the numpy path of the batched object agrees too
    np.testing.assert_allclose(np.column_stack(stacked.evaluate(t)), out, rtol=1e-12, atol=1e-15)


# ----------------------------------------------------------------- Sine
@given(amp=st.floats(0.0, 0.05), f=st.floats(0.001, 5.0), extra=st.floats(0.0, 0.05))
@FAST
def test_sine_starts_at_its_lowest_point(amp, f, extra):
    ref = Sine(amplitude=amp, frequency=f, offset=amp + extra)
    r, dr, ddr = ref.evaluate(0.0)
    assert r == pytest.approx(extra, abs=1e-15)  # offset - amplitude
    assert dr == pytest.approx(0.0, abs=1e-15)
    assert ddr == pytest.approx(amp * (2 * math.pi * f) ** 2, rel=1e-12, abs=1e-300)  # a minimum
    assert ref.bounds() == (pytest.approx(extra, abs=1e-15), pytest.approx(2 * amp + extra, abs=1e-15))
    # half a period later it is at its top
    assert ref.evaluate(0.5 / f)[0] == pytest.approx(2 * amp + extra, abs=1e-12)


def test_sine_default_offset_starts_at_zero_and_bounds_are_attained():
    ref = Sine(amplitude=0.02, frequency=0.25)
    assert ref.evaluate(0.0)[0] == pytest.approx(0.0, abs=1e-17)
    assert ref.bounds() == (0.0, 0.04)
    r = ref(np.linspace(0.0, 4.0, 4001))  # exactly one period, top at t = 2 s
    assert r.min() == pytest.approx(0.0, abs=1e-15)
    assert r.max() == pytest.approx(0.04, abs=1e-15)


def test_sine_hand_values():
    ref = Sine(amplitude=0.01, frequency=0.5, offset=0.05, phase=0.3)
    for t in (0.0, 0.37, 1.5, 10.2):
        arg = math.pi * t + 0.3
        r, dr, ddr = ref.evaluate(t)
        assert r == pytest.approx(0.05 - 0.01 * math.cos(arg), rel=1e-14)
        assert dr == pytest.approx(0.01 * math.pi * math.sin(arg), rel=1e-12, abs=1e-16)
        assert ddr == pytest.approx(0.01 * math.pi**2 * math.cos(arg), rel=1e-12, abs=1e-16)


@pytest.mark.parametrize("kwargs", [
    dict(amplitude=0.02, frequency=0.5, offset=0.01),  # dips to -10 mm
    dict(amplitude=-0.01, frequency=0.5),
    dict(amplitude=0.01, frequency=-0.5),
    dict(amplitude=0.01, frequency=math.nan),
    dict(amplitude=math.inf, frequency=0.5),
])
def test_sine_rejects_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        Sine(**kwargs)


# ------------------------------------------------------------ Trapezoid
def test_trapezoid_hand_checked():
    ref = EXAMPLES["trapezoid"]  # 5-85 mm; low 5 s, rise 4 s, high 3 s, fall 8 s
    assert ref.period == 20.0
    expected = {
        0.0: 0.005, 2.5: 0.005, 5.0: 0.005, 7.0: 0.045, 8.0: 0.065, 9.0: 0.085, 10.5: 0.085,
        12.0: 0.085, 14.0: 0.065, 16.0: 0.045, 19.0: 0.015, 20.0: 0.005, 27.0: 0.045, 36.0: 0.045,
    }
    for t, r in expected.items():
        assert ref.evaluate(t)[0] == pytest.approx(r, abs=1e-12), t
    # slopes: +80 mm / 4 s on the rise, -80 mm / 8 s on the fall, 0 on the dwells
    assert ref.evaluate(6.0)[1] == pytest.approx(0.02)
    assert ref.evaluate(13.0)[1] == pytest.approx(-0.01)
    assert ref.evaluate(2.0)[1] == 0.0 and ref.evaluate(10.0)[1] == 0.0
    assert ref.bounds() == (0.005, 0.085)
    r = ref(np.linspace(0.0, 60.0, 60001))
    assert r.min() == pytest.approx(0.005, abs=1e-15) and r.max() == pytest.approx(0.085, abs=1e-15)


@given(t=st.floats(0.0, 40.0))
@FAST
def test_trapezoid_is_periodic(t):
    ref = EXAMPLES["trapezoid"]
    assert ref.evaluate(t + ref.period)[0] == pytest.approx(ref.evaluate(t)[0], abs=1e-9)


def test_trapezoid_without_dwells_is_a_triangle():
    ref = Trapezoid(low=0.0, high=0.02, rise_time=1.0, high_dwell=0.0, fall_time=3.0, low_dwell=0.0)
    assert ref.period == 4.0
    assert ref.evaluate(0.5)[0] == pytest.approx(0.01)
    assert ref.evaluate(1.0)[0] == pytest.approx(0.02)
    assert ref.evaluate(2.5)[0] == pytest.approx(0.01)


@pytest.mark.parametrize("kwargs", [
    dict(low=-0.01),  # negative-going
    dict(low=0.05, high=0.04),  # high below low
    dict(rise_time=0.0),
    dict(fall_time=0.0),
    dict(rise_time=-1.0),
    dict(high_dwell=-1.0),
    dict(low_dwell=math.nan),
    dict(fall_time=math.inf),
    dict(high=math.inf),
    dict(high=math.nan),
])
def test_trapezoid_rejects_bad_arguments(kwargs):
    args = dict(low=0.005, high=0.085, rise_time=4.0, high_dwell=3.0, fall_time=8.0, low_dwell=5.0)
    args.update(kwargs)
    with pytest.raises(ValueError):
        Trapezoid(**args)


# ------------------------------------------------------- RandomReference
RANDOM = {name: random_reference(p) for name, p in PRESETS.items()}
GRID = np.arange(0.0, 60.0 + 1e-9, 0.005)


@pytest.mark.parametrize("preset", list(PRESETS))
@given(seed=st.integers(0, 2**63 - 1))
@FAST
def test_random_reference_samples_stay_inside_and_are_feasible(preset, seed):
    params, gen = PRESETS[preset], RANDOM[preset]
    ref = gen.sample(np.random.default_rng(seed))
    assert isinstance(ref, MultiSine)
    r = ref(GRID)
    assert r.min() >= gen.margin - 1e-12
    assert r.max() <= params.stroke - gen.margin + 1e-12
    lo, hi = ref.bounds()
    assert lo >= gen.margin - 1e-12 and hi <= params.stroke - gen.margin + 1e-12
    result = check_feasible(ref, params, 60.0, limits=LIMITS[preset])
    assert result.feasible, result.message
    f = ref.frequencies
    assert np.all((f >= 0.02 - 1e-12) & (f <= 0.5 + 1e-12)) and f.size == 3


@given(seed=st.integers(0, 2**63 - 1), components=st.integers(1, 6),
       margin=st.floats(1e-4, 0.03), fraction=st.floats(0.05, 1.0))
@FAST
def test_random_reference_options_respected(seed, components, margin, fraction):
    params = PRESETS["paper"]
    gen = random_reference(params, components=components, margin=margin, speed_fraction=fraction,
                          frequency_range=(0.05, 1.0))
    ref = gen.sample(np.random.default_rng(seed))
    assert ref.amplitudes.size == components
    r, dr, _ = ref.evaluate(GRID)
    assert r.min() >= margin - 1e-12 and r.max() <= params.stroke - margin + 1e-12
    slowest = min(LIMITS["paper"].descent.min(), LIMITS["paper"].rise.min())
    assert np.abs(dr).max() <= fraction * slowest * (1 + 1e-9)
    assert check_feasible(ref, params, 60.0, limits=LIMITS["paper"]).feasible


@given(seed=st.integers(0, 2**63 - 1))
@settings(max_examples=20, deadline=None)
def test_random_reference_is_deterministic_per_seed(seed):
    gen = RANDOM["default"]
    a = gen.sample(np.random.default_rng(seed))
    b = gen.sample(np.random.default_rng(seed))
    c = gen.sample(np.random.default_rng(seed + 1))
    assert np.array_equal(a(GRID), b(GRID))
    assert float(a.offset) == float(b.offset)
    assert not np.array_equal(a(GRID), c(GRID))


@pytest.mark.parametrize("kwargs", [
    dict(frequency_range=(0.0, 0.5)), dict(frequency_range=(0.5, 0.1)), dict(frequency_range=(-1.0, 0.5)),
    dict(frequency_range=(0.1, math.inf)), dict(frequency_range=(math.nan, 0.5)),
    dict(components=0), dict(components=-2),
    dict(margin=-0.001), dict(margin=0.05), dict(margin=0.2),
    dict(speed_fraction=0.0), dict(speed_fraction=1.5), dict(speed_fraction=-0.5),
])
def test_random_reference_rejects_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        random_reference(PAMParams(), **kwargs)


# ------------------------------------------------------------ Eq. 21
def _eq21_by_hand(t: float) -> float:
    s = 2 * math.pi
    total = ((10.5 * math.sin(s * 2.0 * t) + 9.0) + (9.1 * math.sin(s * 5.0 * t) + 9.0)
             + (9.5 * math.sin(s * 20.0 * t) + 9.0))
    return 3.33e-8 * total + 0.5


@pytest.mark.parametrize("t", [0.0, 0.0125, 0.05, 0.1, 0.137, 0.25, 1.0, 3.3])
def test_eq21_value_matches_printed_equation(t):
    exc = Eq21Excitation()
    assert float(exc.value(t)) == pytest.approx(_eq21_by_hand(t), rel=1e-14)


def test_eq21_hand_values():
    exc = Eq21Excitation()
    # t = 0: all sines vanish, sum = 27
    assert float(exc.value(0.0)) == pytest.approx(3.33e-8 * 27 + 0.5, rel=1e-14)
    assert float(exc.command(0.0)) == pytest.approx(3.33e-8 * 27 * 1e6, rel=1e-12)  # 0.899 mm^2
    # t = 0.0125 s: 20 Hz term at its peak (sin(pi/2)), 2 Hz: sin(pi/20), 5 Hz: sin(pi/8)
    total = 27 + 10.5 * math.sin(math.pi / 20) + 9.1 * math.sin(math.pi / 8) + 9.5
    assert float(exc.command(0.0125)) == pytest.approx(3.33e-8 * total * 1e6, rel=1e-12)


def test_eq21_command_range_and_vectorised():
    exc = Eq21Excitation()
    t = np.linspace(0.0, 10.0, 200001)  # 10 s covers the 1 s common period ten times
    u = exc.command(t)
    assert u.shape == t.shape
    assert u.min() >= -0.07 and u.max() <= 1.87
    assert u.max() > 1.7  # close to its analytic bound a4 (27 + 29.1) = 1.868 mm^2
    np.testing.assert_allclose(exc.value(t), 3.33e-8 * u * 1e-6 / 3.33e-8 + 0.5, rtol=1e-12)
    for k in (0, 777, 123456):
        assert u[k] == pytest.approx((_eq21_by_hand(t[k]) - 0.5) * 1e6, rel=1e-9)


# ----------------------------------------------------------------- APRBS
def test_aprbs_levels_cover_the_valve_range():
    exc = APRBS(60.0, seed=3)
    levels = exc.levels
    assert np.all(np.abs(levels) <= 6.28)
    assert levels.max() > 0.9 * 6.28 and levels.min() < -0.9 * 6.28
    assert np.any(levels > 0) and np.any(levels < 0)
    u = exc.command(np.arange(0.0, 60.0, 1e-3))
    assert np.all(np.abs(u) <= 6.28)
    assert u.max() > 0.9 * 6.28 and u.min() < -0.9 * 6.28
    assert exc.starts[0] == 0.0 and exc.starts[-1] < 60.0


def test_aprbs_hold_times():
    exc = APRBS(60.0, hold_range=(0.05, 0.5), fill_hold_ratio=0.1, seed=1)
    holds = np.diff(exc.starts)
    filling = exc.levels[:-1] > 0
    assert np.all(holds[filling] >= 0.005 - 1e-12) and np.all(holds[filling] <= 0.05 + 1e-12)
    assert np.all(holds[~filling] >= 0.05 - 1e-12) and np.all(holds[~filling] <= 0.5 + 1e-12)
    # the command holds each level from its start on
    for i in (0, 5, len(exc.starts) // 2):
        assert exc.command(exc.starts[i]) == exc.levels[i]
        assert exc.command(exc.starts[i + 1] - 1e-9) == exc.levels[i]


def test_aprbs_deterministic_for_a_seed():
    a, b, c = APRBS(60.0, seed=7), APRBS(60.0, seed=7), APRBS(60.0, seed=8)
    t = np.arange(0.0, 60.0, 1e-3)
    assert np.array_equal(a.levels, b.levels) and np.array_equal(a.starts, b.starts)
    assert np.array_equal(a.command(t), b.command(t))
    assert not np.array_equal(a.command(t), c.command(t))


def test_aprbs_valve_limit():
    exc = APRBS(30.0, valve_limit=2.0, seed=0)
    assert np.all(np.abs(exc.levels) <= 2.0)


@pytest.mark.parametrize("kwargs", [
    dict(duration=0.0), dict(duration=-1.0), dict(duration=math.inf), dict(duration=math.nan),
    dict(duration=10.0, hold_range=(0.0, 0.5)), dict(duration=10.0, hold_range=(0.5, 0.1)),
    dict(duration=10.0, fill_hold_ratio=0.0), dict(duration=10.0, fill_hold_ratio=1.5),
])
def test_aprbs_rejects_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        APRBS(**kwargs)


# ------------------------------------------------------- named references
TRACKING = ("sine", "trapezoid", "slow_sine", "fast_sine", "constant")


@pytest.mark.parametrize("preset", list(PRESETS))
@pytest.mark.parametrize("name", REFERENCE_NAMES)
def test_every_named_reference_constructs(preset, name):
    params = PRESETS[preset]
    ref = named_reference(name, params)
    if name == "random":
        assert isinstance(ref, RandomReference)
        ref = ref.sample(np.random.default_rng(0))
    assert isinstance(ref, Reference)
    lo, hi = ref.bounds()
    assert 0.0 <= lo <= hi <= params.stroke


@pytest.mark.parametrize("preset", list(PRESETS))
@pytest.mark.parametrize("name", TRACKING)
def test_tracking_references_are_feasible(preset, name):
    params = PRESETS[preset]
    result = check_feasible(named_reference(name, params), params, 40.0, limits=LIMITS[preset])
    assert result.feasible, result.message


@pytest.mark.parametrize("preset", list(PRESETS))
def test_step_reference_is_not_feasible(preset):
    params = PRESETS[preset]
    result = check_feasible(named_reference("step", params), params, 40.0, limits=LIMITS[preset])
    assert not result.feasible
    assert result.worst_time == pytest.approx(0.5, abs=0.01)


@pytest.mark.parametrize("preset", list(PRESETS))
def test_sine_reference_covers_most_of_the_stroke(preset):
    params = PRESETS[preset]
    ref = named_reference("sine", params)
    r = ref(np.arange(0.0, 40.0, 1e-3))  # 0.05 Hz: two periods
    assert r.max() - r.min() >= 0.8 * params.stroke - 1e-9
    assert r.min() >= 0.0 and r.max() <= params.stroke
    assert ref.evaluate(0.0)[0] == pytest.approx(r.min(), abs=1e-12)  # starts at the bottom


def test_named_references_scale_with_the_stroke():
    short = PAMParams(stroke=0.05)
    assert named_reference("constant", short).bounds() == (0.025, 0.025)
    lo, hi = named_reference("sine", short).bounds()
    assert (lo, hi) == (pytest.approx(0.0), pytest.approx(0.04))


def test_unknown_reference_name():
    with pytest.raises(ValueError, match="nope"):
        named_reference("nope", PAMParams())


# ------------------------------------------------------------ non-finite input
def test_step_rejects_nan_final():
    with pytest.raises(ValueError, match="final"):
        Step(final=math.nan)


def test_multisine_rejects_nan_phase():
    with pytest.raises(ValueError, match="phases"):
        MultiSine(0.05, [0.01], [1.0], [math.nan])


def test_random_reference_with_zero_margin_samples():
    gen = random_reference(PAMParams.paper(), components=2, margin=0.0, speed_fraction=1.0,
                          frequency_range=(0.05, 1.0))
    for seed in range(300):  # seed 113 once rounded to -8.7e-19 m
        ref = gen.sample(np.random.default_rng(seed))
        assert ref.bounds()[0] >= 0.0 and ref.bounds()[1] <= 0.1
