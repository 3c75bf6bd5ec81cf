"""System identification from recordings written by the hardware environment on the emulated bench (issue 12).

The path a real bench takes: volts -> calibration -> engineering units -> Recording file -> identify.
An :class:`EmulatedBench` on a virtual clock holds the bench preset with six fields moved (values no
other test uses: discharge coefficient 0.36, damping 245 N s/m, friction 2.45 N, valve lag 1.95 ms,
dead band 9.5 % = 0.475 V of the valve's 5 V, mass 6.2 kg: a load under about 5 kg can still hang on
the upper stop when the reset's settling check, vented below 20 kPa, already holds, and the reset
reports stuck_mass) and two control periods of latency (10 ms),
its sensor noise on (0.01 mm, 0.5 kPa, through 16-bit ADCs). ``calibrate`` measures it through the
DAQ interface; ``PAMPositionHardware-v0`` at its control period (5 ms) plays APRBS excitations
(``record_excitation``) and writes one Recording file per episode, which the test reloads and fits.

What the truth is, and why:

* Discharge coefficient, damping, friction, lag, mass: the emulator's plant fields themselves. The
  calibration recovers the sensors (position gain to 2e-6, pressure zero measured), so positions
  and pressures are in the plant's units.
* Dead band: the environment runs with ``compensate_deadband=False``, so a commanded opening a
  [mm^2] is written as ``neutral + a / A_max * full_scale``, linear in a: the bench's 0.475 V dead
  band is then the fraction 0.475 / 5 = 0.095 of the full opening in mm^2, the plant's
  ``valve_deadband``. With the compensation on, the environment jumps the dead band in volts with
  its calibration's edges; the recording says so (``compensate_deadband`` and the calibration in its
  description), and the replay jumps the recorded openings the same way, so the fit still finds the
  bench's 9.5 % behind the jump (``test_compensated_bench_is_identified_as_well``).
* Delay: the latency is a whole number of control periods here (2 x 5 ms), so the fit's
  whole-period delay line can hold it exactly. A latency that is not a whole number of periods has no
  exact value on that grid: the profile picks a neighbouring period and the lag and friction absorb
  the rest, so they are no longer the valve's and the braid's own. Measured (the benchmark's plant,
  20 s, latency 7.5 ms = 1.5 periods): the delay 10 ms with an interval that excludes 7.5 ms, the lag
  13 % and the friction 22 % short, and a residual std of 3.9 that shows the misfit; the held-out
  position NRMSE stays 0.16 %.
* The 95 % intervals: Jacobian intervals assume that the model is exact and the residuals are white
  sensor noise. On the calibrated recordings two things are not: the calibration's own errors (its
  neutral 1 mV off the truth's, an opening offset of 0.0013 mm^2 on every command; its pressure
  zero averaged over 0.5 s of 0.5 kPa noise) and the replay's RK4 step (a bench file states none,
  so the fit integrates at the 5 ms control period: a bias of about one position noise std).
  4,000 samples at 0.01 mm make the statistical intervals far narrower (0.006 % on the discharge
  coefficient) than that bias (0.1-2 %), so the continuous fields' intervals do not hold the
  truth on calibrated bench data, and the test does not claim they do; the delay's profile
  interval does. ``test_with_the_calibration_error_removed_the_intervals_hold_the_truth`` reads
  the same recorded volts with the bench's true constants and replays at 1 ms: the fit is then
  down to the sensor noise and every true value lies inside its 99 % interval (the 95 % ones hold
  five of the six at this seed, as chance allows with six correlated fields).

The safety's neutral-shift check compares the pressure with the NOMINAL plant (bench preset), which
the moved plant is not: on an open-loop APRBS it reads a false 0.6-3.3 mm^2 "shift" and trips at its
default 0.55 mm^2. The recordings are made with that threshold at the full opening (the other checks
as they are), as ``pam-gym record --hardware`` does.
"""

from __future__ import annotations

import os
import warnings

import gymnasium as gym
import numpy as np
import pytest

import pam_gym  # noqa: F401  (registers PAMPositionHardware-v0)
from controllers.pid_dnn.data import record_excitation
from pam_gym.hardware.calibration import calibrate
from pam_gym.hardware.emulated import EmulatedBench
from pam_gym.hardware.safety import SafetyConfig
from pam_gym.identification import IdentifiabilityWarning, identify, replay
from pam_gym.physics.params import PAMParams
from pam_gym.recording import Recording
from pam_gym.signals.excitations import APRBS
from pam_gym.task import Sensing
from controllers.pid_dnn.pipeline import HARDWARE_NEUTRAL_SHIFT_THRESHOLD

DT = 0.005  # the hardware environment's default control period [s]
SECONDS = 20.0
SIX = ("discharge_coefficient", "damping", "coulomb_friction", "valve_time_constant", "valve_deadband", "mass")
MOVED = {"discharge_coefficient": 0.36, "damping": 245.0, "coulomb_friction": 2.45, "valve_time_constant": 1.95e-3,
         "valve_deadband": 0.095, "mass": 6.2}
TRUE = PAMParams.bench(**MOVED)
LOOP = Sensing.bench().replace(command_delay_periods=2)  # the bench's sensors, two periods of latency
DELAY = "command_delay_periods"
#: The issue's tolerances: 5 % for these, 15 % for the friction, the lag and the dead band.
TIGHT = ("discharge_coefficient", "damping", "mass")
RECORDING_SAFETY = SafetyConfig(neutral_shift_threshold=HARDWARE_NEUTRAL_SHIFT_THRESHOLD)


def record_on_bench(folder, *, compensate: bool, seeds: tuple[int, ...], seconds: float = SECONDS):
    """Calibrate a fresh emulated bench of ``TRUE``, record one APRBS episode per seed.

    Returns the bench's ``BenchTruth``, the measured calibration and the recording files, reloaded."""
    bench = EmulatedBench(TRUE, sensing=LOOP, control_period=DT, clock="virtual", seed=11)
    calibration = calibrate(bench)
    env = gym.make("PAMPositionHardware-v0", backend=bench, calibration=calibration, dt=DT, episode_seconds=seconds,
                   reference="constant", compensate_deadband=compensate, recording_dir=folder,
                   safety=RECORDING_SAFETY)
    paths = []
    try:
        for seed in seeds:
            record_excitation(APRBS(seconds, seed=seed), env, seed=seed)
            paths.append(env.unwrapped.last_recording_path)
    finally:
        env.close()
    return bench.truth, calibration, [Recording.load(path) for path in paths]


@pytest.fixture(scope="module")
def uncompensated(tmp_path_factory):
    return record_on_bench(tmp_path_factory.mktemp("bench"), compensate=False, seeds=(1, 2))


@pytest.fixture(scope="module")
def bench_fit(uncompensated):
    _, _, (fitting, _) = uncompensated
    with warnings.catch_warnings():
        warnings.simplefilter("error", IdentifiabilityWarning)  # six fields and the delay: all identifiable
        # the DAQ writes the command computed from the previous sample: at least one period of latency
        return identify(fitting, SIX + (DELAY,), PAMParams.bench(), command_delay_periods=1, delay_periods=(1, 6))


def test_recordings_are_the_hardware_environments_files_in_engineering_units(uncompensated):
    _, calibration, (fitting, held_out) = uncompensated
    for rec in (fitting, held_out):
        env = rec.metadata["environment"]
        assert env["env"] == "PAMPositionHardware-v0" and env["backend"] == "EmulatedBench"
        assert env["calibration"] == calibration.to_json() and env["compensate_deadband"] is False
        assert rec.dt == pytest.approx(DT) and rec.num_samples == round(SECONDS / DT) + 1
        assert rec.metadata["ended"] == "truncated" and rec.metadata["fault"] is None
        # the written volts are the calibration's linear map of the applied opening (no dead band jump)
        volts = [calibration.opening_to_volts(a, compensate=False) for a in rec.action_applied[:-1]]
        assert np.allclose(rec.extras["valve_v"][:-1], volts, atol=1e-12)
    assert calibration.neutral_voltage == pytest.approx(5.05, abs=0.01)  # the truth's neutral (BenchTruth default)
    assert calibration.deadband_fill_v == pytest.approx(0.475, abs=0.01)  # 9.5 % of its 5 V


def test_six_fields_and_the_delay_recovered_from_bench_recordings(bench_fit):
    tolerance = {name: 0.05 if name in TIGHT else 0.15 for name in SIX}
    achieved = {"discharge_coefficient": 0.005, "damping": 0.01, "mass": 0.005, "coulomb_friction": 0.04,
                "valve_time_constant": 0.04, "valve_deadband": 0.01}  # near what this data gives
    for name in SIX:
        error = abs(bench_fit.values[name] - MOVED[name]) / MOVED[name]
        assert error < tolerance[name], (name, bench_fit.values[name])
        assert error < achieved[name], (name, bench_fit.values[name])
    assert bench_fit.values[DELAY] == 2 and bench_fit.command_delay_periods == 2  # two periods, from a start at one
    assert bench_fit.contains(TRUE, LOOP.command_delay_periods)[DELAY]
    assert bench_fit.rank == len(SIX) and bench_fit.warnings == ()


def test_fitted_plant_predicts_the_held_out_bench_recording(bench_fit, uncompensated):
    _, _, (_, held_out) = uncompensated
    quality = bench_fit.nrmse(held_out)  # another APRBS seed, another episode of the bench: a free run
    assert quality["position"] < 0.05  # the bar
    # the true plant replayed from the same recording is the limit (its start state and noise): the fit
    # comes within 1.5x of it (1.3x here: 0.22 % against 0.16 % of position, 2.7 % of pressure for both)
    limit = replay(held_out, TRUE, command_delay_periods=2)[0].nrmse()
    assert quality["position"] < 1.5 * limit["position"] and quality["pressure"] < 1.1 * limit["pressure"]
    start = replay(held_out, PAMParams.bench(), command_delay_periods=1)[0].nrmse()
    assert start["position"] > 10 * quality["position"]  # the unfitted bench preset predicts far worse


def test_compensated_bench_is_identified_as_well(tmp_path):
    """The dead band jumped in volts (``compensate_deadband=True``): the replay jumps the recorded openings
    with the recording's calibration, and the six fields come out as they do without the jump."""
    _, calibration, (rec,) = record_on_bench(tmp_path, compensate=True, seeds=(3,), seconds=10.0)
    env = rec.metadata["environment"]
    assert env["compensate_deadband"] is True and env["calibration"] == calibration.to_json()
    with warnings.catch_warnings():
        warnings.simplefilter("error", IdentifiabilityWarning)
        result = identify(rec, SIX, PAMParams.bench(), command_delay_periods=2)
    for name in SIX:
        tolerance = 0.05 if name in TIGHT else 0.15  # the issue's
        assert result.values[name] == pytest.approx(MOVED[name], rel=tolerance), name
    for name in SIX:
        assert result.values[name] == pytest.approx(MOVED[name], rel=0.02), name  # what this data gives
    assert result.residual_std < 1.05  # down to the sensor noise


def as_the_bench_saw_it(rec: Recording, truth) -> Recording:
    """``rec`` with the calibration's and the replay's approximations removed, from the recorded volts.

    Positions and pressures converted with the bench's TRUE sensor constants (not the measured
    calibration); the command as the opening that reached the valve (the written volts through the
    16-bit DAC, from the TRUE neutral, linear over the full scale: the uncompensated map); and the
    replay's RK4 step set to 1 ms (a bench file states none, so the fit would integrate at the 5 ms
    control period)."""
    volts = np.round(rec.extras["valve_v"] / truth.dac_step) * truth.dac_step
    opening = truth.fill_polarity * (volts - truth.neutral_voltage) / truth.full_scale * TRUE.max_valve_area * 1e6
    loop_current = rec.extras["pressure_v"] / truth.shunt_resistance  # [A]
    environment = {**rec.metadata["environment"], "physics_dt": 1e-3}
    return Recording(t=rec.t, reference=rec.reference,
                     position_measured=(rec.extras["wiper_v"] - truth.position_zero) / truth.position_gain,
                     velocity_measured=rec.velocity_measured,
                     pressure_measured=(loop_current - truth.pressure_zero_current) / 16e-3 * truth.pressure_span,
                     action=rec.action, action_applied=opening, metadata={**rec.metadata, "environment": environment})


def test_with_the_calibration_error_removed_the_intervals_hold_the_truth(uncompensated):
    """What is left of the misfit is the calibration's: read with the bench's true constants, the same
    recording is fitted down to its sensor noise and every true value lies in its 99 % interval."""
    truth, calibration, (fitting, _) = uncompensated
    exact = as_the_bench_saw_it(fitting, truth)
    # the calibration's errors that bias the fit above: the neutral 1 mV off (an opening offset of
    # 0.0013 mm^2 on every command) and the pressure zero, averaged over 0.5 s of 0.5 kPa noise
    assert 2e-4 < abs(calibration.neutral_voltage - truth.neutral_voltage) < 5e-3  # [V]
    assert np.max(np.abs(exact.position_measured - fitting.position_measured)) < 2e-6  # [m]: 0.002 mm
    assert np.max(np.abs(exact.pressure_measured - fitting.pressure_measured)) < 50.0  # [Pa]
    start = TRUE.replace(**{name: getattr(PAMParams.bench(), name) for name in SIX})
    result = identify(exact, SIX, start, command_delay_periods=2)  # the delay known
    assert 0.98 < result.residual_std < 1.03  # white sensor noise, nothing else
    for name in SIX:
        z = (result.values[name] - MOVED[name]) / result.standard_errors[name]
        assert abs(z) < 2.576, (name, z)  # inside the 99 % interval
        assert result.standard_errors[name] < 0.01 * MOVED[name]


def test_record_cli_writes_bench_recordings_that_identify_reads(tmp_path, capsys):
    from pam_gym_cli.main import main

    assert main(["record", "--hardware", "emulated", "--output-dir", str(tmp_path), "--seeds", "5", "--duration",
                 "2", "--no-eq21"]) == 0
    assert "on the emulated bench (2 s at 5 ms" in capsys.readouterr().err  # a status line
    rec, episode = Recording.load(tmp_path / "aprbs_5.npz"), Recording.load(tmp_path / "episodes" / "episode_0001.npz")
    assert rec.metadata["environment"]["env"] == "PAMPositionHardware-v0"
    assert rec.metadata["data"]["hardware"] == "emulated"
    assert rec.metadata["excitation"]["class"] == "APRBS" and rec.num_samples == 401
    for name in ("t", "position_measured", "pressure_measured", "action_applied"):
        assert np.array_equal(getattr(rec, name), getattr(episode, name)), name  # the environment's own file
    expected = np.array([APRBS(2.0, seed=5).command(k * DT) for k in range(400)])
    assert np.allclose(rec.action_applied[:-1], np.clip(expected, -6.28, 6.28))  # the excitation was played
    assert identify(rec, ("discharge_coefficient",)).values["discharge_coefficient"] > 0


def test_record_cli_runs_a_bench_at_the_realtime_priority(tmp_path, capsys, realtime_allowed):
    """Over loopback (the real clock) each episode runs at SCHED_FIFO and the recording says so."""
    from pam_gym.hardware import EmulatorServer, RemoteBackend
    from pam_gym_cli.main import main
    bench = EmulatedBench(PAMParams.bench(), control_period=DT, clock="real", seed=0)
    with EmulatorServer(bench).start() as served:
        twin = EmulatedBench(PAMParams.bench(), bench.truth, control_period=DT, seed=1)
        calibrate(twin).save(tmp_path / "cal.json")
        assert main(["record", "--hardware", "remote", "--port", str(served.port), "--calibration",
                     str(tmp_path / "cal.json"), "--output-dir", str(tmp_path), "--seeds", "5", "--duration", "0.2",
                     "--no-eq21", "--realtime-priority", "7"]) == 0
        assert RemoteBackend(port=served.port).command_history  # the bench was driven
    rec = Recording.load(tmp_path / "aprbs_5.npz")
    assert rec.metadata["environment"]["timing"]["realtime_priority"] == 7 and rec.num_samples == 41
    assert os.sched_getscheduler(0) != os.SCHED_FIFO  # put back after the episode


def test_record_cli_refuses_a_realtime_priority_off_a_bench(tmp_path, capsys):
    from pam_gym_cli.main import main
    from controllers.pid_dnn.pipeline import record

    assert main(["record", "--output-dir", str(tmp_path), "--realtime-priority", "10"]) == 2
    assert "--realtime-priority is for a bench (--hardware)" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["record", "--hardware", "emulated", "--realtime-priority", "0"])
    assert "0 is outside the allowed range [1, 99] of the real-time priority" in capsys.readouterr().err
    with pytest.raises(ValueError, match="realtime_priority = 10 is for a bench"):
        record(tmp_path, realtime_priority=10)  # the function under the command says the same
    assert list(tmp_path.iterdir()) == []


def test_record_cli_names_what_a_real_bench_needs(tmp_path, capsys):
    from pam_gym_cli.main import main

    assert main(["record", "--hardware", "remote", "--output-dir", str(tmp_path)]) == 2
    assert "--hardware remote needs --calibration FILE" in capsys.readouterr().err
    assert main(["record", "--hardware", "nidaqmx", "--output-dir", str(tmp_path)]) == 2
    assert "--hardware nidaqmx needs --config FILE" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
