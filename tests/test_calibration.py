"""The bench calibration: the file, the conversions, the dead-band compensation, and measuring it.

Independent truth: the emulated bench's ``BenchTruth`` (what a calibration must
recover); the closed-form inverses of the conversions; files written and read back.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pam_gym import PAMParams
from pam_gym.hardware import BenchTruth, EmulatedBench
from pam_gym.hardware.calibration import CALIBRATION_FIELDS, Calibration, calibrate


def recovered(truth: BenchTruth, seed: int = 0) -> Calibration:
    params = PAMParams.bench()
    return calibrate(EmulatedBench(params, truth, control_period=5e-3, seed=seed), stroke=params.stroke, params=params,
                     pressure_span_pa=truth.pressure_span, pressure_shunt_ohm=truth.shunt_resistance,
                     full_scale_v=truth.full_scale)


TRUTHS = {
    "default": BenchTruth.for_params(PAMParams.bench()),
    "reversed": BenchTruth(neutral_voltage=4.9, fill_polarity=-1, deadband_fill=0.55, deadband_vent=0.55,
                           excitation=9.5, position_zero=0.8, position_gain=80.0, pressure_zero_current=3.95e-3),
}


@pytest.mark.parametrize("case", list(TRUTHS))
def test_calibrate_recovers_the_bench_truth(case):
    """Tolerances, from the noise and the 16-bit quantisation (0.3 mV a step), each a few times
    the largest error measured over four seeds of both truths:

    * the sensor offsets average 500 samples of 0.9 mV (position) and 2 mV (pressure) rms noise
      (measured: within 0.06 mV and 0.2 mV); 0.3 mV and 0.5 mV (125 Pa) allowed;
    * the position gain comes from two such averages over the 100 mm stroke (measured: within
      0.001 %); 0.01 % allowed;
    * each valve edge is where a line through four fitted pressure rates (1 s each, at
      0.9-1.5 V from 5 V) meets zero (measured: within 13 mV); 25 mV allowed. The neutral and
      the dead bands are the edges' midpoint and half-distance.
    """
    truth = TRUTHS[case]
    cal = recovered(truth)
    assert cal.fill_polarity == truth.fill_polarity
    assert cal.excitation_v == pytest.approx(truth.excitation, abs=3e-4)
    assert cal.position_zero_v == pytest.approx(truth.position_zero, abs=3e-4)
    assert cal.position_gain_v_per_m == pytest.approx(truth.position_gain, rel=1e-4)
    assert cal.pressure_zero_v == pytest.approx(truth.pressure_zero_current * truth.shunt_resistance, abs=5e-4)
    fill_edge = truth.neutral_voltage + truth.fill_polarity * truth.deadband_fill
    vent_edge = truth.neutral_voltage - truth.fill_polarity * truth.deadband_vent
    assert cal.fill_edge_v == pytest.approx(fill_edge, abs=0.025)
    assert cal.vent_edge_v == pytest.approx(vent_edge, abs=0.025)
    assert cal.neutral_voltage == pytest.approx(truth.neutral_voltage, abs=0.025)
    assert cal.deadband_fill_v == pytest.approx(truth.deadband_fill, abs=0.025)
    # the safe state vents, halfway from the vent edge to the full opening
    assert cal.volts_to_opening(cal.safe_voltage) == pytest.approx(-0.5 * cal.valve_limit_mm2)
    assert truth.fill_polarity * (cal.safe_voltage - truth.neutral_voltage) < -truth.deadband_vent - 1.0
    # the trip lies above the full-fill pressure (5 bar gauge in the bench preset), below the span
    assert 5.0e5 < cal.pressure_limit_pa < truth.pressure_span


def test_file_round_trip_and_errors(tmp_path):
    cal = Calibration.nominal(neutral_voltage=5.0123456789)
    path = cal.save(tmp_path / "cal.json")
    assert Calibration.load(path) == cal
    data = json.loads(path.read_text())
    assert data["format"] == "pam-gym bench calibration" and data["version"] == 2
    assert data["fields"]["neutral_voltage"] == {"value": 5.0123456789, "unit": "V",
                                                 "meaning": CALIBRATION_FIELDS["neutral_voltage"][1]}

    def broken(change, match):
        bad = json.loads(path.read_text())
        change(bad)
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        with pytest.raises(ValueError, match=match):
            Calibration.load(tmp_path / "bad.json")

    broken(lambda d: d.update(version=3), "version 3")
    broken(lambda d: d.update(format="other"), "not a pam-gym bench calibration")
    broken(lambda d: d["fields"].pop("safe_voltage"), r"missing fields \['safe_voltage'\]")
    broken(lambda d: d["fields"].update(extra={"value": 1, "unit": "V"}), r"unknown fields \['extra'\]")
    broken(lambda d: d["fields"]["neutral_voltage"].update(unit="mV"), "neutral_voltage")
    broken(lambda d: d["fields"]["neutral_voltage"].update(value=12.0), r"neutral_voltage = 12.0 V is outside")
    broken(lambda d: d["fields"]["fill_polarity"].update(value=0), "fill_polarity")
    (tmp_path / "text.json").write_text("not json")
    with pytest.raises(ValueError, match="not JSON"):
        Calibration.load(tmp_path / "text.json")


def test_a_version_1_file_still_loads(tmp_path):
    """Version 1 named the valve limit ``valve_max_area_mm2``; such a file reads as the same calibration."""
    cal = Calibration.nominal(neutral_voltage=5.0123456789, valve_limit_mm2=5.5)
    data = cal.to_json()
    data["version"] = 1
    data["fields"] = {("valve_max_area_mm2" if name == "valve_limit_mm2" else name): entry
                      for name, entry in data["fields"].items()}
    (tmp_path / "v1.json").write_text(json.dumps(data))
    assert Calibration.load(tmp_path / "v1.json") == cal
    assert Calibration.load(tmp_path / "v1.json").valve_limit_mm2 == 5.5


def test_invalid_fields_name_the_range():
    with pytest.raises(ValueError, match=r"deadband_fill_v = 6.0 V is outside the allowed range \[0, 5\)"):
        Calibration.nominal(deadband_fill_v=6.0)
    with pytest.raises(ValueError, match="position_low_m"):
        Calibration.nominal(position_low_m=0.2)
    with pytest.raises(TypeError, match="excitation_v"):
        Calibration.nominal(excitation_v="10")


@pytest.mark.parametrize("polarity", [1, -1])
def test_dead_band_compensation(polarity):
    cal = Calibration.nominal(fill_polarity=polarity, neutral_voltage=5.05, deadband_fill_v=0.4,
                              deadband_vent_v=0.5)
    assert cal.opening_to_volts(0.0) == 5.05
    # the smallest opening already lands on the dead band's edge, on the side that fills or vents
    assert cal.opening_to_volts(1e-9) == pytest.approx(5.05 + polarity * 0.4)
    assert cal.opening_to_volts(-1e-9) == pytest.approx(5.05 - polarity * 0.5)
    # the full opening is full_scale from neutral, within the output range
    assert cal.opening_to_volts(6.28) == pytest.approx(min(max(5.05 + polarity * 5.0, 0.0), 10.0))
    assert cal.opening_to_volts(100.0) == cal.opening_to_volts(6.28)  # saturated
    for a in np.linspace(-6.2, 6.2, 41):
        if a != 0.0 and abs(5.05 + np.sign(a) * polarity * 5.0 - 5.0) < 5.0:
            assert cal.volts_to_opening(cal.opening_to_volts(a)) == pytest.approx(a, abs=1e-12)
    # within the dead band no air moves
    assert cal.volts_to_opening(5.05 + polarity * 0.39) == 0.0 and cal.volts_to_opening(5.05 - polarity * 0.49) == 0.0
    # uncompensated: linear from neutral, the dead band left in the loop
    assert cal.opening_to_volts(3.14, compensate=False) == pytest.approx(5.05 + polarity * 2.5)
    assert cal.volts_to_opening(cal.opening_to_volts(0.5, compensate=False)) == 0.0


def test_sensor_conversions_invert():
    cal = Calibration.nominal(position_zero_v=0.5, position_gain_v_per_m=90.0, pressure_zero_v=1.0125)
    for x in (0.0, 0.0371, 0.1):
        # ratiometric: an excitation 2 % low scales the wiper and reads the same position
        assert cal.position(cal.position_volts(x, 9.8), 9.8) == pytest.approx(x, abs=1e-15)
    for p in (0.0, 1.234e5, 5e5):
        assert cal.pressure(cal.pressure_volts(p)) == pytest.approx(p, abs=1e-9)
    assert cal.pressure_volts(0.0) == 1.0125 and cal.loop_current(1.0) == pytest.approx(4e-3)
    assert cal.pressure(cal.pressure_zero_v + 4.0) == pytest.approx(1e6)  # 16 mA across 250 ohm is the span


def test_pam_gym_calibrate_writes_the_file(tmp_path, capsys):
    from pam_gym_cli.main import main

    out = tmp_path / "bench" / "calibration.json"
    assert main(["calibrate", "--backend", "emulated", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    cal = Calibration.load(out)
    assert "neutral_voltage" in printed and f"wrote {out}" in printed
    truth = BenchTruth.for_params(PAMParams.bench())  # the CLI's emulated bench
    assert cal.neutral_voltage == pytest.approx(truth.neutral_voltage, abs=0.025)
    assert main(["calibrate", "--backend", "nidaqmx", "--out", str(out)]) == 2  # no --config
    assert "--config" in capsys.readouterr().err
