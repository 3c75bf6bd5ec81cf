"""The bench calibration: the file, the conversions, the dead-band compensation, and measuring it.

Independent truth: the emulated bench's ``BenchTruth`` (what a calibration must
recover); the closed-form inverses of the conversions; files written and read back.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pam_gym import PAMParams
from pam_gym.hardware import BenchTruth, EmulatedBench
from pam_gym.hardware.backend import DaqSample
from pam_gym.hardware.calibration import (CALIBRATION_FIELDS, Calibration, CalibrationFault, _SensorChecks, calibrate,
                                          check_safe_voltage)

PARAMS = PAMParams.bench()
CONFIGURED_SAFE = 2.35  # [V] a configuration's safe voltage: venting on the default wiring, filling when reversed


def measure(bench: EmulatedBench) -> Calibration:
    truth = bench.truth
    return calibrate(bench, stroke=PARAMS.stroke, params=PARAMS, pressure_span_pa=truth.pressure_span,
                     pressure_shunt_ohm=truth.shunt_resistance, full_scale_v=truth.full_scale)


def recovered(truth: BenchTruth, seed: int = 0) -> Calibration:
    return measure(EmulatedBench(PARAMS, truth, control_period=5e-3, seed=seed))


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
    bench = EmulatedBench(PARAMS, truth, control_period=5e-3, seed=0)
    cal = measure(bench)
    # the run ends with the calibration's safe voltage, the backend's and the valve's last command
    assert bench.safe_voltage == cal.safe_voltage and bench.command_history[-1][1] == cal.safe_voltage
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
    assert main(["calibrate", "--pressure-trip", "2e6", "--out", str(out)]) == 2  # beyond the 10 bar span
    assert "pressure_trip_pa = 2000000.0 Pa is outside the allowed range [1e3, 1.05e+06] Pa" in capsys.readouterr().err
    # a trip below the full-fill pressure (5 bar gauge) stops the run on the vent side (0 V on this bench)
    assert main(["calibrate", "--pressure-trip", "3e5", "--out", str(tmp_path / "tripped.json")]) == 1
    err = capsys.readouterr().err
    assert "fault 'over_pressure'" in err and "above the calibration's trip 3e+05 Pa" in err
    assert "the valve was left at 0 V" in err and not (tmp_path / "tripped.json").exists()


# ------------------------------------------------------------------ the safe voltage must vent
@pytest.mark.parametrize("polarity", [1, -1])
def test_a_safe_voltage_must_vent_beyond_the_dead_band(polarity):
    """The vent edge is neutral - polarity deadband_vent (5.05 -+ 0.5 V): a safe voltage just beyond it
    vents; at it, inside the dead band or on the fill side it is refused, when made and when loaded."""
    cal = Calibration.nominal(fill_polarity=polarity, neutral_voltage=5.05, deadband_vent_v=0.5)
    edge = 5.05 - polarity * 0.5
    assert cal.vent_edge_v == edge
    inside, outside = edge + polarity * 1e-9, edge - polarity * 1e-9
    assert cal.replace(safe_voltage=outside).safe_voltage == outside
    allowed = r"\[0, 4\.55\) V" if polarity == 1 else r"\(5\.55, 10\] V"
    for volts in (inside, edge, 5.05, 5.05 + polarity * 2.7):
        with pytest.raises(ValueError, match=rf"safe_voltage = {volts!r} V does not vent: with neutral_voltage = 5.05 "
                                             rf"V, fill_polarity = \{polarity:+d} and deadband_vent_v = 0.5 V .*"
                                             rf"in {allowed}$"):
            cal.replace(safe_voltage=volts)


def test_a_hand_edited_file_with_a_filling_safe_voltage_is_refused(tmp_path):
    path = Calibration.nominal().save(tmp_path / "cal.json")
    data = json.loads(path.read_text())
    data["fields"]["safe_voltage"]["value"] = 7.75  # the fill side of a +1 bench: its safe state filled to 6 bar
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=rf"{path}: safe_voltage = 7.75 V does not vent"):
        Calibration.load(path)


@pytest.mark.parametrize("polarity", [1, -1])
def test_check_safe_voltage_holds_a_configured_one_to_its_calibration(polarity):
    cal = Calibration.nominal(fill_polarity=polarity, neutral_voltage=5.05, deadband_vent_v=0.5)
    edge = 5.05 - polarity * 0.5
    assert check_safe_voltage(cal, edge - polarity * 1e-9) == edge - polarity * 1e-9
    assert check_safe_voltage(cal, cal.safe_voltage) == cal.safe_voltage
    allowed = r"\[0, 4\.55\) V" if polarity == 1 else r"\(5\.55, 10\] V"
    fill_side = 5.05 + polarity * 2.7
    for volts in (edge + polarity * 1e-9, fill_side, 10.5 if polarity == -1 else -0.5, float("nan")):
        with pytest.raises(ValueError, match=rf"^safe voltage {volts!r} V disagrees with the calibration \(its "
                                             rf"safe_voltage {cal.safe_voltage:.6g} V, neutral 5.05 V, fill polarity "
                                             rf"\{polarity:+d}\): a safe voltage must vent beyond the dead band, in "
                                             rf"{allowed}$"):
            check_safe_voltage(cal, volts)
    with pytest.raises(TypeError, match="safe voltage = '2.35' must be a number of volts"):
        check_safe_voltage(cal, "2.35")


# ------------------------------------------------------------------ calibrating leaves the bench safe
class FaultDuringFill(EmulatedBench):
    """An emulated bench that breaks (``inject(fault, **options)``) once the calibration has held full fill
    (``fill_volts``) for ``after`` reads (2 s: the mass on its upper stop, the muscle filling at 2.3 bar)."""

    def __init__(self, *args, fault: str, options: dict, fill_volts: float, after: int = 2000, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.fault, self.options, self.fill_volts, self.after = fault, options, fill_volts, after
        self.filling_reads, self.broke_at = 0, None

    def read(self) -> DaqSample:
        filling = self.command_history and self.command_history[-1][1] == self.fill_volts
        self.filling_reads = self.filling_reads + 1 if filling else 0
        if self.broke_at is None and self.filling_reads > self.after:
            self.inject(self.fault, **self.options)
            self.broke_at = self.true_state()
        return super().read()


def test_calibrating_a_bench_plumbed_the_other_way_leaves_it_venting(monkeypatch, tmp_path):
    """`pam-gym calibrate` on a bench whose configuration's safe voltage (2.35 V) fills it: the backend is
    closed with the measured safe voltage, and the pressure falls (it rose by 2 bar in 3 s before)."""
    from pam_gym.hardware import calibration as calibration_module
    from pam_gym_cli.main import main

    truth = TRUTHS["reversed"]
    bench = EmulatedBench(PARAMS, truth, control_period=5e-3, seed=0, safe_voltage=CONFIGURED_SAFE)
    assert truth.command_voltage.travel(CONFIGURED_SAFE) > 0.4  # the configured "safe" voltage fills this bench
    monkeypatch.setattr(calibration_module, "open_backend", lambda *args, **kwargs: bench)
    out = tmp_path / "calibration.json"
    assert main(["calibrate", "--backend", "emulated", "--out", str(out)]) == 0
    cal = Calibration.load(out)
    assert cal.fill_polarity == -1 and truth.command_voltage.travel(cal.safe_voltage) < -0.4
    assert bench.command_history[-1][1] == cal.safe_voltage == bench.safe_voltage  # the close's, and the last
    pressures = []
    for _ in range(6):
        pressures.append(bench.true_state()["p"])
        bench.clock.advance(0.5)
    assert np.all(np.diff(pressures) < 0.0) and pressures[-1] < pressures[0] - 5e4, pressures  # 73 kPa measured


@pytest.mark.parametrize("fault, options, named", [
    ("wire_break", {"pinned": "low"}, "wire_break"),
    ("wire_break", {"pinned": "high"}, "wire_break"),
    ("pressure_loop_open", {}, "pressure_loop_open"),
    ("over_pressure", {"supply": 9e5}, "over_pressure"),
])
def test_a_fault_while_filling_stops_the_calibration_at_the_vent_side(fault, options, named):
    """The reversed bench (0 V fills, 10 V vents) breaks 2 s into the full-fill hold: the calibration stops
    at the first sample that shows it, naming the fault, with full vent as the backend's safe voltage and the
    valve's last command; the muscle empties (with a failed regulator, whose spool sticks open, the trip
    acted at once: the pressure is within one sample's rise of it)."""
    truth = TRUTHS["reversed"]
    bench = FaultDuringFill(PARAMS, truth, seed=0, safe_voltage=CONFIGURED_SAFE, fault=fault, options=options,
                            fill_volts=0.0)
    with pytest.raises(CalibrationFault, match=f"fault '{named}'") as raised:
        measure(bench)
    assert raised.value.fault == named and bench.broke_at is not None
    assert bench.safe_voltage == 10.0 and bench.command_history[-1][1] == 10.0
    stopped = bench.true_state()
    if fault == "over_pressure":  # the pressure climbs towards 9 bar: tripped as it passed the supply + 10 %
        trip = 1.1 * (PARAMS.supply_pressure - PARAMS.atmospheric_pressure)
        assert stopped["p"] - PARAMS.atmospheric_pressure == pytest.approx(trip, abs=3e3)  # 6 sigma of the noise
        return
    assert stopped["t"] - bench.broke_at["t"] <= 0.0011  # at the first sample after the fault
    bench.clock.advance(1.0)
    assert bench.true_state()["p"] < stopped["p"] - 0.5e5  # 68 kPa measured


def check(samples: list[tuple[float, float, float]], stops: bool = True, t0: float = 0.0) -> str | None:
    """The fault the calibration's sensor checks name for (wiper, excitation, pressure) samples 1 ms apart
    (None: none); a shunt of 250 ohm on a 0-10 bar span, a 650 kPa trip, the stops of an 80 V/m wiper at
    9.8 V (zero ratio 0.05) with a 3 mm margin, 2 m/s."""
    checks = _SensorChecks(250.0, 4e-6, 6.5e5, 0.01, 2.0)
    checks.measured(1.0, 9.8)
    if stops:
        checks.stroke(0.05, 80.0, 9.8, 0.003)
    try:
        for k, (wiper, excitation, pressure) in enumerate(samples):
            checks(DaqSample(t=t0 + 1e-3 * k, position=wiper, excitation=excitation, pressure=pressure), 0.1)
    except CalibrationFault as fault:
        return fault.fault
    return None


def test_the_calibrations_sensor_checks_at_their_thresholds():
    """Each check just short of and just past its threshold (independent truth: the thresholds' definitions)."""
    ok_wiper, exc, ok_p = 0.49 + 2.0, 9.8, 2.0  # 22 mm, 1 bar gauge
    assert check([(ok_wiper, exc, ok_p)]) is None
    # a pinned wiper: within 1 % of 0 V or of the excitation
    assert check([(0.0101 * exc, exc, ok_p)], stops=False) is None
    assert check([(0.0099 * exc, exc, ok_p)], stops=False) == "wire_break"
    assert check([(0.9899 * exc, exc, ok_p)], stops=False) is None
    assert check([(0.9901 * exc, exc, ok_p)], stops=False) == "wire_break"
    # the excitation lost: below half the measured 9.8 V
    assert check([(2.5, 4.91, ok_p)], stops=False) is None and check([(2.4, 4.89, ok_p)], stops=False) == "wire_break"
    # NAMUR NE 43: 3.6 mA and 21 mA across 250 ohm (0.9 V, 5.25 V); the trip raised above 21 mA to see that band
    assert check([(ok_wiper, exc, 0.9001)]) is None and check([(ok_wiper, exc, 0.8999)]) == "pressure_loop_open"
    high = _SensorChecks(250.0, 4e-6, 2e6, 0.01, 2.0)
    high.measured(1.0, 9.8)
    high(DaqSample(0.0, ok_wiper, exc, 5.2499), 0.1)
    with pytest.raises(CalibrationFault, match="above NAMUR NE 43's 21 mA") as raised:
        high(DaqSample(0.0, ok_wiper, exc, 5.2501), 0.1)
    assert raised.value.fault == "over_pressure"
    # the pressure trip, 650 kPa gauge = 2.6 V above the measured 1.0 V zero
    assert check([(ok_wiper, exc, 3.5999)]) is None and check([(ok_wiper, exc, 3.6001)]) == "over_pressure"
    # the stops: 0.05 ratio at 0 m, 80 V/m; -3 mm and 103 mm are the limits
    at = lambda x: (0.05 + 80.0 * x / 9.8) * exc  # noqa: E731 - the wiper voltage at x [m]
    assert check([(at(-0.00299), exc, ok_p)]) is None and check([(at(-0.00301), exc, ok_p)]) == "position_limit"
    assert check([(at(0.10299), exc, ok_p)]) is None and check([(at(0.10301), exc, ok_p)]) == "position_limit"
    assert check([(at(-0.004), exc, ok_p)], stops=False) is None  # before both stops are measured: no limit yet
    # the speed: 2 m/s is 2 mm in the 1 ms between samples
    assert check([(at(0.05), exc, ok_p), (at(0.05199), exc, ok_p)]) is None
    assert check([(at(0.05), exc, ok_p), (at(0.05201), exc, ok_p)]) == "implausible_speed"
    assert check([(at(0.05), exc, ok_p), (at(0.05201), exc, ok_p)], stops=False) is None


# ------------------------------------------------------------------ pam-gym power-up, on the fake NI card
def bench_files(tmp_path, polarity: int = 1) -> tuple[Calibration, str, str]:
    """A calibration of the given fill polarity and a card configuration (Dev1/ao0) on disk."""
    from pam_gym.hardware.nidaq import NidaqConfig

    cal = Calibration.nominal(fill_polarity=polarity, neutral_voltage=5.05)
    cal_path = cal.save(tmp_path / "calibration.json")
    config_path = NidaqConfig(safe_voltage=cal.safe_voltage).save(tmp_path / "card.json")
    return cal, str(cal_path), str(config_path)


@pytest.mark.parametrize("polarity", [1, -1])
def test_pam_gym_power_up_writes_the_safe_voltage_once_and_reads_it_back(monkeypatch, tmp_path, capsys, polarity):
    """Through the real nidaqmx over the fake driver: one EEPROM write of the calibration's safe voltage as a
    voltage power-up state (PowerUpChannelType.CHANNEL_VOLTAGE, 0); a warning where 0 V (NI's reset state)
    fills, i.e. fill polarity -1."""
    pytest.importorskip("nidaqmx", reason="the nidaqmx package is not installed (pip install pam-gym[dev])")
    from fake_daqmx import FakeCard, install
    from pam_gym_cli.main import main

    card = install(monkeypatch, FakeCard())
    cal, cal_path, config_path = bench_files(tmp_path, polarity)
    assert main(["power-up", "--calibration", cal_path, "--config", config_path]) == 0
    assert card.power_up["Dev1/ao0"] == (cal.safe_voltage, 0) and card.eeprom_writes == 1
    out, err = capsys.readouterr()
    assert f"Dev1/ao0 reads back {cal.safe_voltage:.6g} V" in out
    assert ("0 V fills the muscle on this bench" in err) == (polarity == -1)
    assert card.valve == 0.0  # the output itself is not touched: only its power-up state


def test_pam_gym_power_up_refuses_without_a_calibration_and_names_a_driver_without_the_call(monkeypatch, tmp_path,
                                                                                            capsys):
    pytest.importorskip("nidaqmx", reason="the nidaqmx package is not installed (pip install pam-gym[dev])")
    from fake_daqmx import FakeCard, install
    from pam_gym_cli.main import main

    card = install(monkeypatch, FakeCard(platform="linux", power_up_call=False))
    cal, cal_path, config_path = bench_files(tmp_path)
    with pytest.raises(SystemExit) as usage:
        main(["power-up", "--config", config_path])
    assert usage.value.code == 2 and "--calibration" in capsys.readouterr().err
    filling = json.loads(Path(cal_path).read_text())
    filling["fields"]["safe_voltage"]["value"] = 7.75  # a hand-edited safe state on the fill side
    Path(cal_path).write_text(json.dumps(filling))
    assert main(["power-up", "--calibration", cal_path, "--config", config_path]) == 2
    assert "safe_voltage = 7.75 V does not vent" in capsys.readouterr().err
    cal.save(cal_path)
    assert main(["power-up", "--calibration", cal_path, "--config", config_path]) == 1
    assert "lacks the call" in capsys.readouterr().err and card.eeprom_writes == 0


def test_calibrating_on_an_ni_card_never_writes_its_power_up_state(monkeypatch, tmp_path, capsys):
    """`pam-gym calibrate --backend nidaqmx` on the fake card (constant inputs: no muscle, so it stops after
    the polarity step): no EEPROM write, and the valve left closed at 5 V, the polarity being unknown."""
    pytest.importorskip("nidaqmx", reason="the nidaqmx package is not installed (pip install pam-gym[dev])")
    from fake_daqmx import FakeCard, install
    from pam_gym_cli.main import main

    card = install(monkeypatch, FakeCard())
    _, _, config_path = bench_files(tmp_path)
    assert main(["calibrate", "--backend", "nidaqmx", "--config", config_path, "--out",
                 str(tmp_path / "new.json")]) == 1
    assert "the pressure hardly changed" in capsys.readouterr().err
    assert card.eeprom_writes == 0 and not any(call.startswith("set_analog_power_up") for call in card.calls)
    assert card.history[-1][2] == 5.0 and card.valve == 5.0
