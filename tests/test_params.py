"""PAMParams: Table 1 presets, validation, and the Chou-Hannaford geometry.

Truth comes from Table 1 of the paper, from the reference figures of
docs/model.md and from values computed by hand in this file.
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pam_gym import PAMParams, PAMPositionEnv, Sensing

FAST = settings(max_examples=50, deadline=None)

PUBLIC_FIELDS = (
    "mass", "gravity", "supply_pressure", "atmospheric_pressure", "gamma", "gas_constant",
    "temperature", "discharge_coefficient", "critical_ratio", "rest_length", "thread_length",
    "turns", "max_valve_area", "stroke", "damping", "coulomb_friction", "valve_time_constant",
    "valve_deadband",
)

# Table 1 (and Section 5.2 for A_max, 25 % of L0 for the stroke).
TABLE_1 = dict(
    mass=5.0, supply_pressure=6.0e5, atmospheric_pressure=1.01e5, gamma=1.4, gas_constant=287.0,
    temperature=295.0, discharge_coefficient=0.294, critical_ratio=0.528, rest_length=0.4,
    thread_length=0.483, turns=1.25, max_valve_area=6.28e-6, stroke=0.1,
)

EXTENSIONS = ("damping", "coulomb_friction", "valve_time_constant", "valve_deadband")


def _numbers_in(message: str) -> list[float]:
    return [float(s) for s in re.findall(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?", message)]


def _assert_names(message: str, name: str, value: float) -> None:
    """The error message names the field and shows the bad value."""
    assert name in message, message
    if math.isnan(value):
        assert "nan" in message.lower(), message
    elif math.isinf(value):
        assert "inf" in message.lower(), message
    else:
        assert any(math.isclose(n, value, rel_tol=1e-5, abs_tol=1e-300) for n in _numbers_in(message)), message


# ----------------------------------------------------------------- presets
@pytest.mark.parametrize("preset", [PAMParams, PAMParams.paper], ids=["default", "paper"])
@pytest.mark.parametrize("name,value", sorted(TABLE_1.items()))
def test_table_1_values(preset, name, value):
    assert getattr(preset(), name) == pytest.approx(value, rel=1e-12)


def test_gravity_is_standard():
    assert PAMParams().gravity == pytest.approx(9.81)


def test_default_preset_has_damping_200_and_no_other_extension():
    p = PAMParams()
    assert p.damping == 200.0
    for name in EXTENSIONS[1:]:
        assert getattr(p, name) == 0.0, name


def test_paper_preset_has_every_extension_off():
    p = PAMParams.paper()
    for name in EXTENSIONS:
        assert getattr(p, name) == 0.0, name
    # the printed model is adiabatic: all three exponents are gamma
    assert p.exponents == (1.4, 1.4, 1.4)


def test_paper_preset_accepts_overrides():
    p = PAMParams.paper(mass=7.0)
    assert p.mass == 7.0 and p.damping == 0.0


def test_default_and_paper_differ_only_in_damping():
    d, p = dataclasses.asdict(PAMParams()), dataclasses.asdict(PAMParams.paper())
    assert {k for k in d if d[k] != p[k]} == {"damping"}


@pytest.mark.parametrize("name", PUBLIC_FIELDS)
def test_public_field_exists(name):
    names = {f.name for f in dataclasses.fields(PAMParams)}
    assert name in names
    assert isinstance(getattr(PAMParams(), name), (int, float))


@pytest.mark.parametrize("name", ["mass", "damping", "stroke", "supply_pressure"])
def test_frozen(name):
    p = PAMParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(p, name, 1.0)
    assert getattr(p, name) == getattr(PAMParams(), name)


def test_equal_and_hashable():
    assert PAMParams() == PAMParams()
    assert PAMParams() != PAMParams.paper()
    assert hash(PAMParams()) == hash(PAMParams())


# --------------------------------------------------------------- validation
BAD_VALUES = [
    ("mass", -1.0),
    ("mass", 0.0),
    ("supply_pressure", 1.01e5),  # equal to Patm
    ("supply_pressure", 0.9e5),  # below Patm
    ("stroke", 0.1212),  # past L0 - b/sqrt(3) = 0.12114 m
    ("stroke", 0.2),
    ("stroke", 0.0),
    ("valve_deadband", 1.0),
    ("valve_deadband", 1.5),
    ("valve_deadband", -0.01),
    ("damping", -1.0),
    ("coulomb_friction", -0.5),
    ("valve_time_constant", -1e-3),
    ("gamma", 1.0),
    ("discharge_coefficient", 1.2),
    ("critical_ratio", 1.0),
    ("temperature", -10.0),
    ("thread_length", 0.39),  # shorter than L0: negative volume
    ("thread_length", 0.7),  # > sqrt(3) L0: no force at rest length
    ("mass", math.nan),
    ("mass", math.inf),
    ("damping", math.nan),
    ("supply_pressure", math.inf),
    ("stroke", -math.inf),
    ("gamma", math.nan),
]


@pytest.mark.parametrize("name,value", BAD_VALUES)
def test_bad_value_raises_value_error_naming_field_and_value(name, value):
    with pytest.raises(ValueError) as info:
        PAMParams(**{name: value})
    _assert_names(str(info.value), name, value)


@given(mass=st.floats(max_value=0.0, allow_nan=False, allow_infinity=False))
@FAST
def test_nonpositive_mass_rejected(mass):
    with pytest.raises(ValueError) as info:
        PAMParams(mass=mass)
    _assert_names(str(info.value), "mass", mass)


@given(stroke=st.floats(min_value=0.40 - 0.483 / math.sqrt(3.0) + 1e-9, max_value=10.0))
@FAST
def test_stroke_past_zero_force_contraction_rejected(stroke):
    with pytest.raises(ValueError) as info:
        PAMParams(stroke=stroke)
    _assert_names(str(info.value), "stroke", stroke)


@given(stroke=st.floats(min_value=1e-6, max_value=0.12))
@FAST
def test_stroke_below_zero_force_contraction_accepted(stroke):
    assert PAMParams(stroke=stroke).stroke == stroke


@given(ps=st.floats(min_value=-1e6, max_value=1.01e5))
@FAST
def test_supply_not_above_atmosphere_rejected(ps):
    with pytest.raises(ValueError) as info:
        PAMParams(supply_pressure=ps)
    assert "supply_pressure" in str(info.value)


@given(deadband=st.floats(min_value=1.0, max_value=1e3))
@FAST
def test_deadband_of_whole_valve_rejected(deadband):
    with pytest.raises(ValueError) as info:
        PAMParams(valve_deadband=deadband)
    _assert_names(str(info.value), "valve_deadband", deadband)


@given(damping=st.floats(max_value=-1e-12, allow_nan=False, allow_infinity=False))
@FAST
def test_negative_damping_rejected(damping):
    with pytest.raises(ValueError) as info:
        PAMParams(damping=damping)
    _assert_names(str(info.value), "damping", damping)


@pytest.mark.parametrize("name", PUBLIC_FIELDS)
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
def test_non_finite_rejected_for_every_field(name, value):
    with pytest.raises(ValueError) as info:
        PAMParams(**{name: value})
    _assert_names(str(info.value), name, value)


@pytest.mark.parametrize("name", ["mass", "stroke", "damping", "gamma", "valve_deadband"])
@pytest.mark.parametrize("value", ["5", None, True, [1.0], 1 + 2j], ids=["str", "None", "bool", "list", "complex"])
def test_non_number_raises_type_error(name, value):
    with pytest.raises(TypeError) as info:
        PAMParams(**{name: value})
    assert name in str(info.value)


def test_numpy_scalars_accepted():
    p = PAMParams(mass=np.float64(6.0), damping=np.int64(100), stroke=np.float32(0.09))
    assert p.mass == 6.0 and p.damping == 100 and p.stroke == pytest.approx(0.09)


def test_valid_extensions_accepted():
    p = PAMParams(coulomb_friction=5.0, valve_time_constant=3e-3, valve_deadband=0.03, damping=0.0)
    assert p.valve_deadband == 0.03


def test_replace_changes_and_revalidates():
    p = PAMParams()
    q = p.replace(mass=7.0)
    assert q.mass == 7.0 and p.mass == 5.0
    assert q.replace(mass=5.0) == p
    with pytest.raises(ValueError, match="mass"):
        p.replace(mass=-2.0)
    with pytest.raises(ValueError, match="stroke"):
        p.replace(stroke=0.13)
    with pytest.raises(ValueError, match="supply_pressure"):
        p.replace(atmospheric_pressure=7e5)
    with pytest.raises(TypeError):
        p.replace(damping="lots")


# ----------------------------------------------------------------- geometry
def _hand_area(x, L0=0.4, b=0.483, n=1.25):
    L = L0 - x
    return (3 * L * L - b * b) / (4 * math.pi * n * n)


def _hand_volume(x, L0=0.4, b=0.483, n=1.25):
    L = L0 - x
    return L * (b * b - L * L) / (4 * math.pi * n * n)


def test_zero_force_contraction():
    p = PAMParams()
    assert p.zero_force_contraction == pytest.approx(0.4 - 0.483 / math.sqrt(3.0), rel=1e-12)
    assert p.zero_force_contraction == pytest.approx(0.1211, abs=1e-4)
    assert abs(p.effective_area(p.zero_force_contraction)) < 1e-15
    assert p.effective_area(p.zero_force_contraction - 1e-3) > 0.0
    assert p.effective_area(p.zero_force_contraction + 1e-3) < 0.0


def test_rest_volume_is_1_49_litres():
    p = PAMParams()
    assert p.volume(0.0) == pytest.approx(1.49e-3, rel=3e-3)
    assert p.volume(0.0) == pytest.approx(0.4 * (0.483**2 - 0.16) / (4 * math.pi * 1.25**2), rel=1e-12)


def test_force_at_6_bar_gauge_is_7_5_kN():
    p = PAMParams()
    force = p.effective_area(0.0) * 6.0e5  # 6 bar gauge
    assert force == pytest.approx(7.5e3, rel=0.01)
    # A(0) by hand: (3 * 0.16 - 0.483^2) / (4 pi 1.25^2) = 0.0125649 m^2
    assert p.effective_area(0.0) == pytest.approx(0.0125649, rel=1e-5)


@given(x=st.floats(min_value=0.0, max_value=0.1))
@FAST
def test_effective_area_is_derivative_of_volume(x):
    p = PAMParams()
    h = 1e-6
    numeric = (p.volume(x + h) - p.volume(x - h)) / (2 * h)
    assert float(p.effective_area(x)) == pytest.approx(float(numeric), rel=1e-7, abs=1e-12)


@given(x=st.floats(min_value=0.0, max_value=0.1))
@FAST
def test_geometry_matches_hand_formulas(x):
    p = PAMParams()
    assert float(p.effective_area(x)) == pytest.approx(_hand_area(x), rel=1e-12)
    assert float(p.volume(x)) == pytest.approx(_hand_volume(x), rel=1e-12)


@given(x=st.floats(min_value=0.0, max_value=0.1))
@FAST
def test_holding_pressure_balances_gravity(x):
    for p in (PAMParams(), PAMParams.paper(), PAMParams(mass=3.0)):
        force = float(p.effective_area(x)) * (float(p.holding_pressure(x)) - p.atmospheric_pressure)
        assert force == pytest.approx(p.mass * p.gravity, rel=1e-12)


def test_geometry_vectorised():
    p = PAMParams()
    x = np.linspace(0.0, 0.1, 11)
    for fn, hand in ((p.effective_area, _hand_area), (p.volume, _hand_volume)):
        out = fn(x)
        assert out.shape == x.shape
        np.testing.assert_allclose(out, [hand(xi) for xi in x], rtol=1e-12)


def test_area_decreases_and_volume_increases_with_contraction():
    p = PAMParams()
    x = np.linspace(0.0, 0.1, 201)
    assert np.all(np.diff(p.effective_area(x)) < 0.0)
    assert np.all(np.diff(p.volume(x)) > 0.0)


@pytest.mark.parametrize("x_mm,gauge_kpa", [(0.0, 3.9), (50.0, 7.2), (100.0, 26.2)])
@pytest.mark.parametrize("preset", [PAMParams, PAMParams.paper], ids=["default", "paper"])
def test_holding_pressure_reference_figures(preset, x_mm, gauge_kpa):
    p = preset()
    gauge = float(p.holding_pressure(x_mm * 1e-3)) - p.atmospheric_pressure
    assert gauge / 1e3 == pytest.approx(gauge_kpa, abs=0.05)


def test_exponents_resolve_to_gamma_or_override():
    assert PAMParams(gamma=1.3).exponents == (1.3, 1.3, 1.3)
    assert PAMParams(inflow_exponent=1.0, volume_exponent=1.2).exponents == (1.0, 1.4, 1.2)
    with pytest.raises(ValueError, match="outflow_exponent"):
        PAMParams(outflow_exponent=1.5)  # above gamma


# ------------------------------------------------------------------ bench preset
def test_bench_preset_is_the_default_plant_plus_the_bench_effects():
    """Only the documented bench fields differ from the default plant, with the values of its docstring."""
    bench, default = PAMParams.bench().to_dict(), PAMParams().to_dict()
    changed = {k: v for k, v in bench.items() if v != default[k]}
    assert changed == pytest.approx({
        "valve_time_constant": 1.0 / (2.0 * math.pi * 100.0),  # 100 Hz critical frequency
        "valve_deadband": 0.4 / 5.0,  # +-0.4 V of the +-5 V span
        "coulomb_friction": 2.0,
    }, rel=1e-12)
    for cited in ("MPYE", "100 Hz", "0.4 V", "Sarosi", "Capace"):
        assert cited in PAMParams.bench.__doc__, cited
    # the bench's loop: one period of delay, the sensors' noise
    assert Sensing.bench().to_dict() == pytest.approx({
        "command_delay_periods": 1,  # the DAQ writes the command computed from the previous sample
        "position_noise": 1e-5,  # 0.01 mm potentiometer resolution
        "pressure_noise": 500.0,  # 2 mV on the 4 V span of a 10 bar transmitter
    }, rel=1e-12)
    for cited in ("Opkon", "WIKA ECO-1", "250 ohm"):
        assert cited in Sensing.bench.__doc__, cited


def test_the_bench_delay_follows_the_control_period_given_once():
    """One period of delay at dt = 2 ms is 2 ms: the first command reaches the valve one step late."""
    env = PAMPositionEnv(params=PAMParams.bench(mass=7.0), sensing=Sensing.bench(), dt=2e-3, episode_seconds=0.1)
    env.reset(seed=0)
    env.step(np.array([3.0], dtype=np.float32))
    assert env.sim.command[0] == 0.0
    env.step(np.array([3.0], dtype=np.float32))
    assert env.sim.command[0] == pytest.approx(3e-6)
    with pytest.raises(TypeError, match="control_period"):
        PAMParams.bench(control_period=2e-3)


LEGACY = {"command_delay": 2e-3, "position_noise": 1e-5, "pressure_noise": 500.0}


def test_a_dict_with_the_loop_fields_of_old_versions_loads_as_its_physics():
    old = {**PAMParams.bench(mass=6.5).to_dict(), **LEGACY}
    assert PAMParams.from_dict(old) == PAMParams.bench(mass=6.5)
    assert Sensing.from_legacy(old, 1e-3) == Sensing(2, 1e-5, 500.0)


def test_a_parameter_file_of_an_old_version_loads_as_its_physics(tmp_path):
    import json

    path = PAMParams.bench(mass=6.5).save(tmp_path / "old.json")
    data = json.loads(path.read_text())
    data["fields"].update({"command_delay": {"value": 2e-3, "unit": "s"},
                           "position_noise": {"value": 1e-5, "unit": "m"},
                           "pressure_noise": {"value": 500.0, "unit": "Pa"}})
    path.write_text(json.dumps(data))
    assert PAMParams.load(path) == PAMParams.bench(mass=6.5)
    data["fields"]["command_delay"]["unit"] = "ms"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"field 'command_delay' is in 'ms', expected 's'"):
        PAMParams.load(path)


def test_params_round_trip_through_a_dict():
    p = PAMParams.bench(mass=6.5, inflow_exponent=1.2)
    assert PAMParams.from_dict(p.to_dict()) == p
    with pytest.raises(ValueError, match=r"unknown PAMParams fields \['masss'\]"):
        PAMParams.from_dict({"masss": 5.0})
