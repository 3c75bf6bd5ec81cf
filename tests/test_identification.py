"""System identification (``pam_gym.identification``) and the parameter files (``PAMParams.save`` / ``load``).

The recordings are simulated through the harness (``record_excitation``) with parameters no preset has:
discharge coefficient 0.33, damping 150 N s/m, mass 5.6 kg, valve lag 2 ms, dead band 5 %, friction 3 N,
with and without the bench's sensor noise (``Sensing.bench()``), one period of command delay. The fits start
from ``PAMParams.bench()``.
"""

from __future__ import annotations

import dataclasses
import json
import warnings

import gymnasium as gym
import numpy as np
import pytest

import pam_gym  # noqa: F401  (registers PAMPosition-v0)
from controllers.pid_dnn.data import record_excitation
from pam_gym.identification import (IdentifiabilityError, IdentifiabilityWarning, IdentificationResult, identify,
                                    nrmse, replay)
from pam_gym.physics.params import PAMParams
from pam_gym.task import Sensing
from pam_gym.signals.excitations import APRBS, Excitation

SIX = ("discharge_coefficient", "damping", "coulomb_friction", "valve_time_constant", "valve_deadband", "mass")
MOVED = {"discharge_coefficient": 0.33, "damping": 150.0, "mass": 5.6, "valve_time_constant": 2e-3,
         "valve_deadband": 0.05, "coulomb_friction": 3.0}
TRUE = PAMParams.bench(**MOVED)
NOISY = Sensing.bench()  # 0.01 mm and 0.5 kPa of sensor noise, one period of delay
CLEAN = Sensing(command_delay_periods=1)


def simulate(params: PAMParams, seconds: float, seed: int, excitation: Excitation | None = None, *,
             sensing: Sensing = CLEAN, compensate_deadband: bool = False):
    env = gym.make("PAMPosition-v0", params=params, episode_seconds=seconds, compensate_deadband=compensate_deadband,
                   sensing=sensing)
    return record_excitation(excitation or APRBS(seconds, seed=seed), env, seed=seed)


@pytest.fixture(scope="module")
def clean_fit() -> IdentificationResult:
    with warnings.catch_warnings():
        warnings.simplefilter("error", IdentifiabilityWarning)  # six fields from an APRBS: all identifiable
        return identify(simulate(TRUE, 15.0, seed=1), SIX)


@pytest.fixture(scope="module")
def noisy_recording():
    return simulate(TRUE, 30.0, seed=1, sensing=NOISY)


@pytest.fixture(scope="module")
def noisy_fit(noisy_recording) -> IdentificationResult:
    return identify(noisy_recording, SIX)


def test_noise_free_fit_recovers_every_field_to_1e_3(clean_fit):
    for name in SIX:
        assert clean_fit.values[name] == pytest.approx(MOVED[name], rel=1e-3), name
        assert getattr(clean_fit.params, name) == clean_fit.values[name]
    assert clean_fit.rank == len(SIX) and clean_fit.warnings == ()
    assert clean_fit.fit_nrmse[0]["position"] < 1e-4 and clean_fit.fit_nrmse[0]["pressure"] < 1e-4
    # the fields not fitted stay those of the start (the bench preset)
    assert clean_fit.params.replace(**{n: getattr(PAMParams.bench(), n) for n in SIX}) == PAMParams.bench()


def test_a_plant_recorded_with_its_dead_band_jumped_is_identified_as_well():
    """The environment jumps the dead band (``compensate_deadband=True``, in the recording's description):
    the replay jumps it as the recording did, and the fit finds the plant's dead band behind it."""
    rec = simulate(TRUE, 15.0, seed=1, compensate_deadband=True)
    assert rec.metadata["environment"]["compensate_deadband"] is True
    with warnings.catch_warnings():
        warnings.simplefilter("error", IdentifiabilityWarning)
        result = identify(rec, SIX)
    for name in SIX:
        tolerance = 0.05 if name in ("discharge_coefficient", "damping", "mass") else 0.15  # the issue's
        assert result.values[name] == pytest.approx(MOVED[name], rel=tolerance), name
    for name in SIX:
        assert result.values[name] == pytest.approx(MOVED[name], rel=1e-3), name  # as without the jump
    assert result.fit_nrmse[0]["position"] < 1e-4 and result.fit_nrmse[0]["pressure"] < 1e-4
    pred = replay(rec, TRUE)[0]  # the truth replays the recording exactly
    assert np.max(np.abs(pred.position - rec.position)) < 1e-6  # [m]


def test_noisy_fit_holds_every_true_value_inside_its_95_percent_interval(noisy_fit):
    assert noisy_fit.contains(TRUE) == {name: True for name in SIX}
    for name in SIX:
        lo, hi = noisy_fit.intervals[name]
        se = noisy_fit.standard_errors[name]
        assert 0 < se < 0.02 * MOVED[name], name  # informative: within 2 % of the value
        assert lo == pytest.approx(noisy_fit.values[name] - 1.959964 * se) and hi > lo
        assert abs(noisy_fit.values[name] - MOVED[name]) < 0.01 * MOVED[name], name
    assert 0.8 < noisy_fit.residual_std < 1.2  # the model explains the data down to the stated noise
    assert noisy_fit.sigma == [(1e-5, 500.0)]  # the noise the recording's metadata states
    corr = noisy_fit.correlation
    assert corr.shape == (6, 6) and np.allclose(corr, corr.T) and np.allclose(np.diag(corr), 1.0)
    assert np.all(np.abs(corr) <= 1.0 + 1e-12)


def test_segmented_fit_with_fitted_start_pressures_holds_the_truth_too(noisy_recording):
    result = identify(noisy_recording, SIX, segment_seconds=5.0)
    assert result.contains(TRUE) == {name: True for name in SIX}
    assert result.start_pressure_offsets.shape == (6,)  # one per 5 s segment
    assert np.all(np.abs(result.start_pressure_offsets) < 3e3)  # [Pa]: a few sensor noise std
    assert 0.9 < result.residual_std < 1.1


def test_fitted_plant_predicts_a_held_out_recording(noisy_fit):
    held_out = simulate(TRUE, 15.0, seed=2, sensing=NOISY)  # another APRBS seed, another noise draw
    quality = noisy_fit.nrmse(held_out)
    assert quality["position"] < 0.05
    assert quality["position"] < 1e-3 and quality["pressure"] < 0.05  # what it actually achieves
    initial = replay(held_out, PAMParams.bench())[0].nrmse()  # the unfitted start predicts far worse
    assert initial["position"] > 10 * quality["position"]
    pred = noisy_fit.predict(held_out)
    assert pred.position.shape == held_out.t.shape and pred.nrmse() == quality


def test_table_names_every_field_with_its_unit(noisy_fit):
    text = noisy_fit.table()
    for name in SIX:
        assert name in text
    assert "N s/m" in text and "kg" in text and "95 % interval" in text and "fit NRMSE" in text


def test_plot_writes_the_figure_and_leaves_the_callers_backend_alone(clean_fit, tmp_path):
    matplotlib = pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    before = matplotlib.get_backend()
    try:
        matplotlib.use("svg")  # a caller's own choice, not the Agg canvas plot draws on
        mine = plt.figure()
        path = clean_fit.plot(simulate(TRUE, 1.0, seed=2), tmp_path / "fit.png")
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert matplotlib.get_backend() == "svg" and plt.get_fignums() == [mine.number]
    finally:
        plt.close("all")
        matplotlib.use(before)


def test_segmented_replay_of_the_truth_is_exact_without_noise():
    rec = simulate(TRUE, 4.0, seed=3)
    for segment in (None, 1.0):
        pred = replay(rec, TRUE, segment_seconds=segment, warmup_seconds=0.2)[0]
        assert np.max(np.abs(pred.position - rec.position)) < 1e-6  # [m]
        assert np.max(np.abs(pred.pressure - (rec.pressure - TRUE.atmospheric_pressure))) < 50.0  # [Pa]
    assert list(replay(rec, TRUE, segment_seconds=1.0, warmup_seconds=0.2)[0].segment_starts) == [0, 1000, 2000,
                                                                                                       3000]


class Vent(Excitation):
    """The valve open to the atmosphere all the time: the load never leaves the lower stop."""

    def command(self, t):
        return np.full(np.shape(t), -3.0)


def test_unidentifiable_fields_warn_or_raise():
    rec = simulate(TRUE, 0.5, seed=0, excitation=Vent())
    with pytest.warns(IdentifiabilityWarning, match=r"rank 0 < 2 .*damping, mass"):
        result = identify(rec, ["damping", "mass"])
    assert result.rank == 0 and len(result.warnings) == 1
    assert result.standard_errors == {"damping": np.inf, "mass": np.inf}
    with pytest.raises(IdentifiabilityError, match="do not determine damping, mass"):
        identify(rec, ["damping", "mass"], unidentifiable="raise")


def test_argument_errors_name_value_and_range():
    rec = simulate(TRUE, 0.05, seed=0)
    with pytest.raises(ValueError, match="cannot fit 'gravity'"):
        identify(rec, ["gravity"])
    with pytest.raises(ValueError, match=r"segment_seconds = -1 s is outside the allowed range \(0, inf\) s"):
        identify(rec, ["mass"], segment_seconds=-1)
    with pytest.raises(ValueError, match=r"weights\['pressure'\] = -1"):
        identify(rec, ["mass"], weights={"pressure": -1})
    with pytest.raises(ValueError, match=r"initial valve_deadband = 0.99 - \(fraction of max_valve_area\) is outside"):
        identify(rec, ["valve_deadband"], initial=PAMParams(valve_deadband=0.99))
    assert nrmse(np.array([1.0, 2.0]), np.array([1.0, 3.0])) == pytest.approx(np.sqrt(0.5) / 2.0)


def test_a_recording_that_cannot_be_replayed_is_refused_naming_it_and_why():
    rec = simulate(TRUE, 0.05, seed=0)
    described = {k: v for k, v in rec.metadata["environment"].items() if k != "params"}
    jumped_unknown = dataclasses.replace(rec, metadata={**rec.metadata, "environment": {
        **described, "compensate_deadband": True}})
    with pytest.raises(ValueError, match=r"^recording 1 was recorded with compensate_deadband=True but states "
                                         r"neither the calibration nor the params' valve_deadband"):
        identify([rec, jumped_unknown], ["mass"])
    for channel in ("action_applied", "position_measured", "pressure_measured"):
        values = getattr(rec, channel).copy()
        values[3] = np.nan
        broken = dataclasses.replace(rec, **{channel: values})
        with pytest.raises(ValueError, match=rf"^recording 1: channel {channel} has 1 non-finite sample\(s\), the "
                                             r"first nan at t = 0\.003 s \(sample 3\); identification replays finite"):
            identify([rec, broken], ["mass"])
        with pytest.raises(ValueError, match=rf"^recording 0: channel {channel} has 1 non-finite"):
            replay(broken, TRUE)


# ----------------------------------------------------------------------------- parameter files


def test_params_file_round_trip_is_exact(tmp_path):
    params = PAMParams.bench(discharge_coefficient=0.1 + 0.2, mass=5.6, inflow_exponent=1.2)
    path = params.save(tmp_path / "sub" / "params.json")
    assert PAMParams.load(path) == params
    data = json.loads(path.read_text())
    assert data["format"] == "pam-gym plant parameters" and data["version"] == 1
    assert data["fields"]["mass"] == {"value": 5.6, "unit": "kg"}
    assert data["fields"]["damping"]["unit"] == "N s/m"
    assert data["fields"]["discharge_coefficient"]["value"] == 0.30000000000000004
    assert data["fields"]["volume_exponent"] == {"value": None, "unit": "-"}
    env = gym.make("PAMPosition-v0", params=PAMParams.load(path))  # a fitted plant is one call away
    assert env.unwrapped.describe()["params"]["mass"] == 5.6


def test_params_file_errors_name_the_file(tmp_path):
    path = tmp_path / "p.json"
    path.write_text("not json")
    with pytest.raises(ValueError, match=r"p\.json is not a pam-gym parameter file: not JSON"):
        PAMParams.load(path)
    PAMParams().save(path)
    data = json.loads(path.read_text())
    for change, message in (({"version": 2}, "version 2"), ({"format": "x"}, "format 'x'")):
        path.write_text(json.dumps({**data, **change}))
        with pytest.raises(ValueError, match=message) as err:
            PAMParams.load(path)
        assert str(path) in str(err.value)
    path.write_text(json.dumps({**data, "fields": {**data["fields"], "colour": {"value": 1, "unit": "-"}}}))
    with pytest.raises(ValueError, match=r"unknown fields \['colour'\]"):
        PAMParams.load(path)
    path.write_text(json.dumps({**data, "fields": {"mass": {"value": 5.0, "unit": "g"}}}))
    with pytest.raises(ValueError, match=r"'mass' is in 'g', expected 'kg'"):
        PAMParams.load(path)
    path.write_text(json.dumps({**data, "fields": {"mass": {"value": -1.0, "unit": "kg"}}}))
    with pytest.raises(ValueError, match=r"p\.json: PAMParams\.mass = -1 is outside the allowed range"):
        PAMParams.load(path)
    with pytest.raises(FileNotFoundError):
        PAMParams.load(tmp_path / "missing.json")


DELAY = "command_delay_periods"


def test_command_delay_is_found_by_its_profile_with_the_truth_inside_its_interval():
    # three periods of delay where the fit starts from the bench's one
    truth = PAMParams.bench(discharge_coefficient=0.33, mass=5.6)
    three = NOISY.replace(command_delay_periods=3)
    result = identify(simulate(truth, 10.0, seed=3, sensing=three),
                      ("discharge_coefficient", "mass", DELAY))
    assert result.initial == PAMParams.bench() and result.initial_command_delay_periods == 1
    assert result.values[DELAY] == 3.0 and result.command_delay_periods == 3
    assert result.units[DELAY] == "control periods"
    lo, hi = result.intervals[DELAY]
    assert hi - lo <= 2.0  # at most one period either side
    profile = result.delay_profile
    assert min(profile, key=profile.get) == 3
    assert sorted(profile)[0] <= 2 and sorted(profile)[-1] >= 4  # both neighbours were fitted
    assert result.contains(truth, 3) == {"discharge_coefficient": True, "mass": True, DELAY: True}
    assert not result.contains(truth, 6)[DELAY]
    assert np.isnan(result.standard_errors[DELAY]) and "profile" in result.table()
    # the fitted plant predicts with the fitted delay
    held = simulate(truth, 2.0, seed=4, sensing=three)
    assert np.array_equal(result.predict(held).position,
                          replay(held, result.params, command_delay_periods=3)[0].position)
    assert not np.array_equal(result.predict(held).position, replay(held, result.params)[0].position)


def test_the_replay_takes_the_delay_in_periods_of_the_recording():
    """Two periods of a 2 ms recording replay as the truth; one does not."""
    truth = PAMParams.bench(**MOVED)
    env = gym.make("PAMPosition-v0", params=truth, dt=2e-3, episode_seconds=2.0, sensing=Sensing(2))
    rec = record_excitation(APRBS(2.0, seed=5), env, seed=5)
    assert replay(rec, truth, command_delay_periods=2)[0].nrmse()["position"] < 1e-6
    assert replay(rec, truth, command_delay_periods=1)[0].nrmse()["position"] > 1e-4
    with pytest.raises(TypeError, match="command_delay_periods = 0.002 must be a whole number of control periods"):
        replay(rec, truth, command_delay_periods=0.002)


def test_command_delay_needs_a_continuous_field_and_a_valid_range():
    rec = simulate(TRUE, 1.0, seed=1)
    with pytest.raises(ValueError, match="at least one"):
        identify(rec, (DELAY,))
    with pytest.raises(ValueError, match=r"delay_periods = \(3, 1\)"):
        identify(rec, ("mass", DELAY), delay_periods=(3, 1))
    with pytest.raises(ValueError, match=r"-1 is outside the allowed range"):
        identify(rec, ("mass", DELAY), delay_periods=(-1, 4))
