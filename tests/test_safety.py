"""The safety checks, each driven to just short of and just past its threshold.

Independent truth: the thresholds as documented (NAMUR NE 43's 3.6 and 21 mA across the shunt, the
calibration's trip in pascals gauge, ``max_speed`` in m/s, the soft limit below the upper stop),
computed here from the calibration's fields, not from the monitor's code.
"""

from __future__ import annotations

import pytest

from pam_gym import PAMParams
from pam_gym.hardware.backend import VirtualClock
from pam_gym.hardware.calibration import Calibration, check_safe_voltage
from pam_gym.hardware.realtime import Pacer
from pam_gym.hardware.safety import SafetyConfig, SafetyMonitor

DT = 5e-3
EPS = 1e-6
PARAMS = PAMParams.bench()
DELAY_PERIODS = 2  # the loop's command delay [control periods]
CAL = Calibration.nominal(stroke=PARAMS.stroke)


def monitor(**config) -> SafetyMonitor:
    return SafetyMonitor(CAL, PARAMS, DT, SafetyConfig(**config), command_delay_periods=DELAY_PERIODS)


def balanced(x: float) -> float:
    """The gauge pressure [Pa] that holds the mass at ``x``."""
    return float(PARAMS.holding_gauge_pressure(x))


@pytest.mark.parametrize("current_ma, fault", [(21.0 + 1e-3, "over_pressure"), (21.0 - 1e-3, None),
                                               (3.6 - 1e-3, "pressure_loop_open"), (3.6 + 1e-3, None)])
def test_the_namur_bands(current_ma, fault):
    volts = current_ma * 1e-3 * CAL.pressure_shunt_ohm
    assert monitor().check_raw(5.0, 10.0, volts) == fault


@pytest.mark.parametrize("wiper, excitation, fault", [
    (0.1 - EPS, 10.0, "wire_break"), (0.1 + EPS, 10.0, None),  # within 1 % of 0 V
    (9.9 + EPS, 10.0, "wire_break"), (9.9 - EPS, 10.0, None),  # within 1 % of the excitation
    (2.5, 5.0 - EPS, "wire_break"), (2.5, 5.0 + EPS, None),  # below half the calibrated excitation
])
def test_the_wire_break_margins(wiper, excitation, fault):
    assert monitor().check_raw(wiper, excitation, 1.0) == fault


@pytest.mark.parametrize("excess, fault", [(1.0, "over_pressure"), (-1.0, None)])
def test_the_pressure_trip_is_in_pascals_gauge(excess, fault):
    x = 0.05
    assert monitor().check(0.0, x, 0.0, CAL.pressure_limit_pa + excess, DT) == fault
    assert monitor().check_settling(CAL.pressure_limit_pa + excess) == fault


@pytest.mark.parametrize("offset, fault", [(EPS, "position_limit"), (-EPS, None)])
def test_the_soft_limit_lies_inside_the_stroke(offset, fault):
    margin = SafetyConfig().soft_limit_margin
    assert 0.0 < margin
    x = PARAMS.stroke - margin + offset
    assert monitor().check(0.0, x, 0.0, balanced(x), DT) == fault


@pytest.mark.parametrize("x, fault", [(CAL.position_low_m - EPS, "position_implausible"),
                                      (CAL.position_low_m + EPS, None),
                                      (CAL.position_high_m + EPS, "position_implausible")])
def test_positions_beyond_the_stops_are_implausible(x, fault):
    assert monitor(soft_limit_margin=0.0).check(0.0, x, 0.0, 0.0, DT) == fault


@pytest.mark.parametrize("factor, fault", [(1.01, "implausible_speed"), (0.99, None)])
def test_the_speed_check_divides_by_the_period(factor, fault):
    m = monitor()
    x0 = 0.04
    assert m.check(0.0, x0, 0.0, balanced(x0), DT) is None
    x1 = x0 + factor * m.config.max_speed * DT
    assert m.check(DT, x1, 0.0, balanced(x1), DT) == fault


def stuck_ticks(m: SafetyMonitor, x: float, p_gauge: float, ticks: int, t0: float = 0.0) -> int | None:
    """Ticks until ``stuck_mass`` with the mass still at ``x`` and ``p_gauge``, or None."""
    for k in range(ticks):
        fault = m.check(t0 + k * DT, x, 0.0, p_gauge, DT)
        if fault is not None:
            assert fault == "stuck_mass", m.message
            return k
    return None


def test_on_the_upper_stop_only_too_little_pressure_is_stuck():
    """On the upper stop a pressure above the holding one presses it there (no fault); one far
    below it should bring the mass down: stuck after ``stuck_seconds``."""
    x = PARAMS.stroke - 1e-3
    force = SafetyConfig().stuck_force / float(PARAMS.effective_area(x))  # [Pa] of stuck_force
    assert stuck_ticks(monitor(soft_limit_margin=0.0), x, balanced(x) + 3 * force, 200) is None
    assert stuck_ticks(monitor(soft_limit_margin=0.0), x, balanced(x) - 3 * force, 200) == round(0.3 / DT)


def test_a_new_episode_forgets_the_filtered_speed():
    """After an episode that ended moving fast, a still off-balance mass is stuck after exactly
    ``stuck_seconds`` of the new one (not later, as a speed filter left running would make it)."""
    m = monitor()
    x = 0.05
    for k in range(50):
        m.check(k * DT, x, 1.0, balanced(x), DT)
    m.reset()
    force = SafetyConfig().stuck_force / float(PARAMS.effective_area(x))
    assert stuck_ticks(m, x, balanced(x) + 3 * force, 200, t0=1.0) == round(0.3 / DT)


def test_the_valve_check_waits_the_commands_latency():
    m = monitor()
    delay = m.valve.delay_ticks
    assert delay == DELAY_PERIODS
    m.reset(CAL.neutral_voltage)
    m.valve.written(CAL.opening_to_volts(2.0))
    for _ in range(delay - 1):
        assert m.valve.acting_opening == 0.0
        m.valve.written(CAL.opening_to_volts(2.0))
    assert m.valve.acting_opening == 0.0
    m.valve.written(CAL.opening_to_volts(2.0))
    assert m.valve.acting_opening == pytest.approx(2.0, abs=1e-9)


@pytest.mark.parametrize("limit", [0, 3, 10])
def test_the_latency_spike_comes_one_past_the_consecutive_limit_and_restarts_with_the_pacer(limit):
    clock = VirtualClock()
    pacer = Pacer(clock, DT, max_consecutive_late=limit, max_lateness=1.0)

    def late_tick():
        deadline = pacer.wait()
        clock.advance(0.2 * DT + 1e-6)  # later than the 20 % tolerance
        return pacer.complete(deadline, clock.now()).spike

    assert [late_tick() for _ in range(limit + 1)] == [False] * limit + [True]
    pacer.start(clock.now(), clock.now())
    assert [late_tick() for _ in range(limit + 1)] == [False] * limit + [True]
    pacer.start(clock.now(), clock.now())
    spikes = [late_tick() for _ in range(limit)]
    deadline = pacer.wait()  # one on time resets the count
    pacer.complete(deadline, clock.now())
    assert not any(spikes) and [late_tick() for _ in range(limit)] == [False] * limit


@pytest.mark.parametrize("polarity", [1, -1])
def test_the_nominal_safe_voltage_vents(polarity):
    cal = Calibration.nominal(fill_polarity=polarity)
    assert polarity * (cal.safe_voltage - cal.neutral_voltage) < -cal.deadband_vent_v
    assert check_safe_voltage(cal, cal.safe_voltage) == cal.safe_voltage
    with pytest.raises(ValueError, match="must vent beyond the dead band"):
        check_safe_voltage(cal, cal.neutral_voltage + polarity * 2.0)


def test_a_lateness_past_max_lateness_spikes_at_once():
    clock = VirtualClock()
    pacer = Pacer(clock, DT, max_lateness=4 * DT)
    for extra, spike in ((-1e-6, False), (1e-6, True)):
        deadline = pacer.wait()
        clock.advance(4 * DT + extra)
        assert pacer.complete(deadline, clock.now()).spike is spike
        pacer.start(clock.now(), clock.now())
