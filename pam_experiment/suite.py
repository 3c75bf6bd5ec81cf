"""The benchmark's scenario suite and its policies.

Plants: the default plant ``PAMParams()`` (with an ideal loop) and the bench
preset ``PAMParams.bench()`` (valve lag and dead band, friction) with the bench's
loop ``Sensing.bench()`` (sensor noise, one period of command delay), the
controllers' nominal mass 5 kg on both.

Signals (the paper's Section 5.2, over 90 % of the 100 mm stroke; neither is
used in tuning, which runs on the built-in 0-80 mm sine):

* ``sine``: 5 to 95 mm at 0.04 Hz;
* ``trapezoid``: 5 to 95 mm, rise 4 s, dwell 3 s, fall 12 s, dwell 5 s (the
  fall is slower than the rise: venting is about 11 times slower than filling);
* ``stress``: the full stroke (0 to 100 mm) at 0.5 Hz, about 10 times faster
  than the plant can follow (:func:`signal_feasibility` says by how much): it
  shows how each controller degrades in saturation.

Every scenario lasts :data:`DURATION` (a whole trapezoid period) with metrics
after a :data:`WARMUP` (the start from the lower stop). Robustness
(:func:`robustness_scenarios`): the sine on the bench plant with the mass at 3,
5 and 7 kg against the controllers' nominal 5 kg, 4x the sensor noise, 3x the
valve lag, a 15 % dead band (against 8 %), each over several noise seeds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

from pam_gym.evaluation import Scenario
from pam_gym.physics.analysis import check_feasible
from pam_gym.physics.params import PAMParams
from pam_gym.signals.references import Reference, Sine, Trapezoid
from pam_gym.task import Sensing

__all__ = ["PLANTS", "SENSING", "SIGNALS", "FEASIBLE_SIGNALS", "DURATION", "WARMUP", "QUICK_DURATION",
           "ROBUSTNESS_GROUPS", "PolicyEntry", "plant_params", "signal_feasibility", "main_scenarios",
           "robustness_scenarios", "scenario_group", "policy_entries", "rl_entry"]

#: The plants, by the name used in scenario labels; the controllers' nominal model is each at 5 kg.
PLANTS: dict[str, PAMParams] = {"default": PAMParams(), "bench": PAMParams.bench()}
#: The loop of each plant: the command delay and the sensor noise.
SENSING: dict[str, Sensing] = {"default": Sensing.ideal(), "bench": Sensing.bench()}
#: The signals of the suite (module docstring).
SIGNALS: dict[str, Reference] = {
    "sine": Sine(amplitude=0.045, frequency=0.04, offset=0.05),
    "trapezoid": Trapezoid(low=0.005, high=0.095, rise_time=4.0, high_dwell=3.0, fall_time=12.0, low_dwell=5.0),
    "stress": Sine(amplitude=0.05, frequency=0.5, offset=0.05),
}
#: The signals that must be feasible on every plant and mass of the suite (the stress case must not).
FEASIBLE_SIGNALS = ("sine", "trapezoid")
#: Seconds per scenario (a trapezoid period and the start of the next rise) and the warm-up the metrics skip [s].
DURATION, WARMUP = 30.0, 2.0
#: Seconds per scenario in a ``--quick`` run: past the trapezoid's first high dwell (its step metrics).
QUICK_DURATION = 14.0
#: Robustness variations of the bench: group name -> what changes (on top of the bench preset and its
#: loop): ``(params, sensing) -> (params, sensing)``.
ROBUSTNESS_GROUPS: dict[str, Callable[[PAMParams, Sensing], tuple[PAMParams, Sensing]]] = {
    "mass 3 kg": lambda p, s: (p.replace(mass=3.0), s),
    "mass 5 kg": lambda p, s: (p, s),
    "mass 7 kg": lambda p, s: (p.replace(mass=7.0), s),
    "noise x4": lambda p, s: (p, s.replace(position_noise=4 * s.position_noise, pressure_noise=4 * s.pressure_noise)),
    "valve lag x3": lambda p, s: (p.replace(valve_time_constant=3 * p.valve_time_constant), s),
    "dead band 15 %": lambda p, s: (p.replace(valve_deadband=0.15), s),
}


def signal_feasibility(duration: float = DURATION) -> list[dict[str, Any]]:
    """:func:`pam_gym.physics.analysis.check_feasible` of every signal on every plant and
    robustness variation (the lightest mass descends slowest). Raises ``ValueError`` when a
    signal of :data:`FEASIBLE_SIGNALS` is not feasible; returns one row per check."""
    rows = []
    variations = {f"{plant}": params for plant, params in PLANTS.items()}
    variations.update({f"bench, {group}": change(PLANTS["bench"], SENSING["bench"])[0]
                       for group, change in ROBUSTNESS_GROUPS.items()})
    for where, params in variations.items():
        for name, reference in SIGNALS.items():
            verdict = check_feasible(reference, params, duration)
            rows.append({"signal": name, "plant": where, "feasible": bool(verdict.feasible),
                         "speed_ratio": float(verdict.worst_speed_ratio), "message": verdict.message})
            if name in FEASIBLE_SIGNALS and not verdict.feasible:
                raise ValueError(f"the benchmark's {name} is not feasible on the {where} plant: {verdict.message}")
    return rows


def plant_params(plant: str) -> tuple[PAMParams, Sensing]:
    """The plant ``plant`` (a key of :data:`PLANTS`) and its loop's sensing (the delay in control
    periods: it follows any control period)."""
    if plant not in PLANTS:
        raise ValueError(f"plant = {plant!r}; allowed: {list(PLANTS)}")
    return PLANTS[plant], SENSING[plant]


def scenario_group(name: str) -> tuple[str, str, str]:
    """(signal, plant, robustness group or "") of a scenario name of this suite."""
    parts = name.split(", ")
    return parts[0], parts[1], parts[2] if len(parts) > 2 else ""


def main_scenarios(plant: str, *, dt: float = 1e-3, duration: float = DURATION, seed: int = 0) -> list[Scenario]:
    """The sine, the trapezoid and the stress sine on ``plant`` (a key of :data:`PLANTS`)."""
    params, sensing = plant_params(plant)
    return [Scenario(f"{signal}, {plant}", SIGNALS[signal], params, seed=seed, duration=duration, dt=dt,
                     warmup=WARMUP, sensing=sensing) for signal in SIGNALS]


def robustness_scenarios(*, seeds: tuple[int, ...] = (0, 1, 2, 3, 4), dt: float = 1e-3,
                         duration: float = DURATION) -> list[Scenario]:
    """The sine on every :data:`ROBUSTNESS_GROUPS` variation of the bench plant, once per noise seed."""
    bench = plant_params("bench")
    return [Scenario(f"sine, bench, {group}, seed {seed}", SIGNALS["sine"], params, seed=seed,
                     duration=duration, dt=dt, warmup=WARMUP, sensing=sensing)
            for group, change in ROBUSTNESS_GROUPS.items() for params, sensing in [change(*bench)]
            for seed in seeds]


@dataclass(frozen=True)
class PolicyEntry:
    """One contestant: its label, how to build it for a plant (a key of :data:`PLANTS`), its
    control period [s] and a one-line description of where its parameters come from."""

    label: str
    build: Callable[[str], Any]
    dt: float
    source: str


def policy_entries(tuned) -> list[PolicyEntry]:
    """The classical contestants and the PID-DNN; ``tuned`` is a
    :class:`pam_experiment.tuning.TunedSet` (per plant: PSO-PID gains, SMC
    parameters, the PID-DNN's network and gains)."""
    from controllers import HAND_TUNED_GAINS, PID

    return [
        PolicyEntry("PID", lambda plant: PID(**HAND_TUNED_GAINS), 1e-3,
                    f"hand-tuned gains {HAND_TUNED_GAINS} (controllers.HAND_TUNED_GAINS)"),
        PolicyEntry("PID (Table 2)", lambda plant: PID.paper_table2(), 1e-3, "the paper's Table 2 gains (context)"),
        PolicyEntry("PSO-PID", tuned.pso_pid, 1e-3, "PSO-tuned gains, per plant (fair tuning)"),
        PolicyEntry("SMC", tuned.smc, 1e-3, "PSO-tuned surface, gains and boundary layer on each plant's "
                                           "nominal 5 kg model"),
        PolicyEntry("PID-DNN", tuned.piddnn, 1e-3, "the network trained on bench recordings, its PID gains "
                                                  "PSO-tuned per plant"),
    ]


def rl_entry() -> tuple[PolicyEntry | None, str]:
    """The shipped RL agent as an entry, or None and the reason it is absent.

    Present when ``controllers.rl`` imports and ``controllers.rl.pretrained()`` loads; its
    control period is the agent's own ``dt``."""
    try:
        from controllers import rl
    except ImportError as exc:
        return None, f"controllers.rl cannot be imported ({exc})"
    try:
        agent = rl.pretrained()
    except Exception as exc:  # any failure to load the shipped agent makes it absent, with the reason
        return None, f"controllers.rl.pretrained() failed: {type(exc).__name__}: {exc}"
    dt = float(agent.dt)
    divides = all(abs(d / dt - round(d / dt)) < 1e-9 for d in (DURATION, QUICK_DURATION)) if dt > 0 else False
    if not (math.isfinite(dt) and dt > 0 and divides):
        return None, (f"the agent's control period dt = {dt!r} s does not divide the {DURATION:g} s (quick: "
                      f"{QUICK_DURATION:g} s) episodes")
    label = f"RL ({agent.algorithm})"
    # a fresh agent per plant: each keeps its own per-member memory (a residual agent's PID)
    return PolicyEntry(label, lambda plant: rl.pretrained(), dt, f"{getattr(agent, 'name', label)}: the shipped "
                                                                 f"trained agent, control period {dt * 1e3:g} ms"), ""
