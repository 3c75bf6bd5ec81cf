"""The benchmark's protocol: a tuning set, a disjoint judged set, the cases reported apart, the contestants.

Plants: the default plant ``PAMParams()`` (ideal loop) and the bench preset
``PAMParams.bench()`` (valve lag and dead band, friction) with the bench's loop
``Sensing.bench()`` (sensor noise, one period of command delay). The
controllers' nominal model is each preset at :data:`NOMINAL_MASS`.

:data:`TUNING` (what every tuned controller is tuned on, :mod:`pam_experiment.tuning`):
the built-in sine (0-80 mm, 0.05 Hz) and trapezoid (5-85 mm; rise 4 s, dwell 3 s,
fall 8 s, dwell 5 s), 20 s each, on the nominal preset at 3, 5 and 7 kg, seed 0.

The judged set (what the verdicts count), every case over :data:`EPISODES` episodes:

* references no tuning used: a 20-80 mm sine at 1/33 Hz, a 15-85 mm trapezoid
  (dwell 3 s, rise 3 s, dwell 2.5 s, fall 8 s) and references drawn by
  :func:`pam_gym.signals.named.random_reference` (a new draw per episode, each
  checked with :func:`~pam_gym.physics.analysis.check_feasible`);
* masses 3.5, 5.5 and 6.5 kg (none a tuning mass);
* plant variations drawn per episode (:func:`vary_plant`: damping, discharge
  coefficient, friction, valve lag and dead band), so the SMC's nominal model is
  never the judged plant, and each episode has its own seed (noise, variation,
  reference draw) from 1000 on (tuning: 0).

Two judged disturbance families (:func:`disturbed_cases`), the force on the mass of
:mod:`pam_gym.signals.disturbances` (positive lifting): a **step push** while holding 50 mm
(+20 N from 8 s to 20 s, the paper's disturbance-rejection test; peak deviation and recovery
after each step are measured, :data:`STEP_TIMES`), and a **rehabilitation** family on the
judged sine: an isokinetic-exercise-like patient who resists the motion (15 N against the
reference's velocity) with a band-limited random push and pull (5 N rms below 1 Hz, its own
seed per episode).

Periodic references are scored over whole periods (:func:`scored_window`).
Reported apart, outside the verdicts (:func:`apart_cases`): the stress sine (full
stroke at 0.5 Hz, infeasible), and the oracle case (the default plant at the
nominal mass, no variation: the SMC's model is the plant itself).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from pam_gym.evaluation import Scenario
from pam_gym.physics.analysis import check_feasible
from pam_gym.physics.params import PAMParams
from pam_gym.signals.disturbances import BandLimitedForce, SineForce, StepForce
from pam_gym.signals.named import named_reference, random_reference
from pam_gym.signals.references import Constant, Reference, Sine, Trapezoid
from pam_gym.task import Sensing

__all__ = ["PLANTS", "SENSING", "NOMINAL_MASS", "WARMUP", "DURATION", "QUICK_DURATION", "EPISODES", "QUICK_EPISODES",
           "JUDGED_SIGNALS", "JUDGED_MASSES", "TUNING", "STRESS", "VARIATIONS", "FIRST_JUDGED_SEED", "Case",
           "PolicyEntry", "plant_params", "tuning_scenarios", "vary_plant", "scored_window", "judged_cases",
           "apart_cases", "disturbed_cases", "STEP_TIMES", "STEP_FORCE", "protocol", "policy_entries", "rl_entry"]

#: The plants, by the name used in case labels; the controllers' nominal model is each at NOMINAL_MASS.
PLANTS: dict[str, PAMParams] = {"default": PAMParams(), "bench": PAMParams.bench()}
#: The loop of each plant: the command delay and the sensor noise.
SENSING: dict[str, Sensing] = {"default": Sensing.ideal(), "bench": Sensing.bench()}
#: The controllers' nominal mass [kg] (the SMC's model).
NOMINAL_MASS = 5.0
#: The warm-up the metrics skip at least (the start from the lower stop) [s] and a judged episode [s]:
#: 2 s + one period of the sine (33 s) = two periods of the trapezoid (16.5 s).
WARMUP, DURATION = 2.0, 35.0
#: A ``--quick`` episode [s] (a smoke run: no whole period of the sine fits; the window says so).
QUICK_DURATION = 6.0
#: Episodes per judged case (a 95 % t interval on 9 degrees of freedom) and in a quick run.
EPISODES, QUICK_EPISODES = 10, 3
#: Episodes per case of the RL agent (report only; it runs through the harness's Python loop).
RL_EPISODES = 3
#: The judged episodes' seeds start here; every tuning scenario has seed 0.
FIRST_JUDGED_SEED = 1000

#: The judged references (module docstring); "random" is drawn per episode.
JUDGED_SIGNALS: dict[str, Reference | str] = {
    "sine": Sine(amplitude=0.030, frequency=1.0 / 33.0, offset=0.050),
    "trapezoid": Trapezoid(low=0.015, high=0.085, rise_time=3.0, high_dwell=2.5, fall_time=8.0, low_dwell=3.0),
    "random": "random",
}
#: The judged masses [kg].
JUDGED_MASSES = (3.5, 5.5, 6.5)
#: The tuning set (module docstring): references by their built-in names, masses [kg], seeds, seconds.
TUNING: dict[str, Any] = {"references": ("sine", "trapezoid"), "masses": (3.0, 5.0, 7.0), "seeds": (0,),
                          "duration_s": 20.0, "plant_variations": "none (the nominal preset)"}
#: The stress sine: the full stroke at 0.5 Hz, about 9 times faster than the valve allows.
STRESS = Sine(amplitude=0.05, frequency=0.5, offset=0.05)
#: The step push: the force [N] and the times [s] it starts and ends, while the reference holds HOLD [m].
STEP_FORCE, STEP_TIMES, HOLD = 20.0, (8.0, 20.0), 0.05
#: The rehabilitation patient: resisting the motion [N] and the random push and pull (rms [N], cut-off [Hz]).
PATIENT_RESISTANCE, PATIENT_RANDOM_RMS, PATIENT_CUTOFF = 15.0, 5.0, 1.0
#: Relative ranges of the per-episode plant variations (uniform, drawn from the episode's seed).
VARIATIONS: dict[str, tuple[float, float]] = {"damping": (0.8, 1.25), "discharge_coefficient": (0.9, 1.1),
                                              "coulomb_friction": (0.5, 1.5), "valve_time_constant": (0.7, 1.5),
                                              "valve_deadband": (0.75, 1.25)}


def plant_params(plant: str) -> tuple[PAMParams, Sensing]:
    """The plant ``plant`` (a key of :data:`PLANTS`) and its loop's sensing."""
    if plant not in PLANTS:
        raise ValueError(f"plant = {plant!r}; allowed: {list(PLANTS)}")
    return PLANTS[plant], SENSING[plant]


def tuning_scenarios(plant: str, *, duration: float = TUNING["duration_s"]) -> list[Scenario]:
    """The tuning set on ``plant``: each reference of :data:`TUNING` at each of its masses."""
    params, sensing = plant_params(plant)
    return [Scenario(f"tuning {ref} {m:g} kg", ref, params.replace(mass=float(m)), seed=TUNING["seeds"][0],
                     duration=duration, sensing=sensing) for ref in TUNING["references"] for m in TUNING["masses"]]


def vary_plant(params: PAMParams, rng: np.random.Generator) -> PAMParams:
    """``params`` with each field of :data:`VARIATIONS` scaled by a uniform draw from ``rng``."""
    return params.replace(**{name: getattr(params, name) * rng.uniform(lo, hi)
                             for name, (lo, hi) in VARIATIONS.items()})


def scored_window(reference: Reference, duration: float) -> tuple[float, bool]:
    """(warm-up [s], whole periods): the window [warm-up, duration] holds as many whole periods of
    a periodic reference as fit after :data:`WARMUP`; other references (or none fitting) from WARMUP."""
    period = getattr(reference, "period", None)
    if period is None and isinstance(reference, Sine) and reference.frequency > 0:
        period = 1.0 / reference.frequency
    if period is None or duration - WARMUP < period:
        return WARMUP, False
    whole = math.floor((duration - WARMUP) / period + 1e-9)
    return duration - whole * period, True


@dataclass
class Case:
    """One judged (or apart) case: a reference on a plant at a mass, over several episodes.

    ``kind``: "judged", "infeasible" or "oracle" (the last two are reported apart)."""

    name: str
    signal: str
    plant: str
    mass: float
    kind: str = "judged"
    vary: bool = True
    episodes: list[Scenario] = field(default_factory=list)
    feasibility: list[dict[str, Any]] = field(default_factory=list)
    whole_periods: bool = False
    step_times: tuple[float, ...] = ()  # [s] the steps of a step-force case (its rejection is measured after each)

    def describe(self) -> dict[str, Any]:
        first = self.episodes[0]
        return {"case": self.name, "kind": self.kind, "signal": self.signal, "plant": self.plant, "mass_kg": self.mass,
                "plant_variations": dict(VARIATIONS) if self.vary else "none",
                "references": sorted({repr(s.reference) for s in self.episodes}) if self.signal == "random"
                else [repr(first.reference)],
                "disturbances": sorted({repr(s.disturbance) for s in self.episodes}) if first.disturbance is not None
                else None,
                "step_times_s": list(self.step_times) or None,
                "seeds": [s.seed for s in self.episodes], "duration_s": first.duration,
                "window_s": [first.warmup, first.duration], "whole_periods": self.whole_periods}


def _random_draw(params: PAMParams, rng: np.random.Generator, duration: float) -> Reference:
    """A reference of :func:`random_reference` the plant ``params`` can follow (redrawn until
    :func:`check_feasible` agrees; the generator's own bound makes the first draw pass)."""
    generator = random_reference(params)
    for _ in range(20):
        reference = generator.sample(rng)
        if check_feasible(reference, params, duration).feasible:
            return reference
    raise ValueError(f"no feasible random reference in 20 draws on {params!r}")


def _case(name: str, signal: str, plant: str, mass: float, reference: Reference | str, *, kind: str, vary: bool,
          episodes: int, duration: float, first_seed: int,
          disturbance: Callable[[int], Any] | None = None) -> Case:
    base, sensing = plant_params(plant)
    case = Case(name, signal, plant, mass, kind=kind, vary=vary)
    for k in range(episodes):
        seed = first_seed + k
        rng = np.random.default_rng([seed, int(round(mass * 1000)), list(PLANTS).index(plant)])
        params = base.replace(mass=float(mass))
        if vary:
            params = vary_plant(params, rng)
        ref = _random_draw(params, rng, duration) if reference == "random" else reference
        warmup, whole = scored_window(ref, duration)
        case.whole_periods = whole
        verdict = check_feasible(ref, params, duration)
        case.feasibility.append({"seed": seed, "feasible": bool(verdict.feasible),
                                 "speed_ratio": float(verdict.worst_speed_ratio)})
        if kind == "judged" and not verdict.feasible:
            raise ValueError(f"the judged case {name!r} (seed {seed}) is not feasible: {verdict.message}")
        case.episodes.append(Scenario(f"{name} #{seed}", ref, params, seed=seed, duration=duration, warmup=warmup,
                                      sensing=sensing, disturbance=None if disturbance is None else disturbance(seed)))
    return case


def judged_cases(*, episodes: int = EPISODES, duration: float = DURATION, masses=JUDGED_MASSES,
                 first_seed: int = FIRST_JUDGED_SEED) -> list[Case]:
    """Every judged reference on both plants at every judged mass, ``episodes`` each."""
    return [_case(f"{signal}, {plant}, {m:g} kg", signal, plant, m, reference, kind="judged", vary=True,
                  episodes=episodes, duration=duration, first_seed=first_seed)
            for plant in PLANTS for signal, reference in JUDGED_SIGNALS.items() for m in masses]


def _patient(seed: int):
    sine = JUDGED_SIGNALS["sine"]
    # the reference offset - A cos(w t) moves at A w sin(w t): resisting it is -F sin(w t)
    return (SineForce(PATIENT_RESISTANCE, sine.frequency, phase=math.pi)
            + BandLimitedForce(PATIENT_RANDOM_RMS, PATIENT_CUTOFF, seed=seed))


def disturbed_cases(*, episodes: int = EPISODES, duration: float = DURATION, mass: float = JUDGED_MASSES[1],
                    first_seed: int = FIRST_JUDGED_SEED) -> list[Case]:
    """The judged disturbance families (module docstring): the step push on both plants and the
    rehabilitation patient on the bench, at ``mass`` [kg]. Episodes shorter than :data:`DURATION`
    (a quick run) push from a quarter to 4/7 of the episode instead of at :data:`STEP_TIMES`."""
    times = STEP_TIMES if duration >= DURATION else (duration / 4.0, duration * 4.0 / 7.0)

    def push(seed: int):
        return StepForce(times[0], STEP_FORCE) + StepForce(times[1], -STEP_FORCE)

    step = [_case(f"step push, {plant}, {mass:g} kg", "step push", plant, mass, Constant(HOLD), kind="judged",
                  vary=True, episodes=episodes, duration=duration, first_seed=first_seed, disturbance=push)
            for plant in PLANTS]
    for case in step:
        case.step_times = times
    rehab = _case(f"rehabilitation, bench, {mass:g} kg", "rehabilitation", "bench", mass, JUDGED_SIGNALS["sine"],
                  kind="judged", vary=True, episodes=episodes, duration=duration, first_seed=first_seed,
                  disturbance=_patient)
    return [*step, rehab]


def apart_cases(*, episodes: int = EPISODES, duration: float = DURATION,
                first_seed: int = FIRST_JUDGED_SEED) -> list[Case]:
    """The cases reported apart: the infeasible stress sine (bench, 5.5 kg, varied plants) and the
    oracle (the judged sine on the default plant at the nominal mass, unvaried)."""
    return [_case("stress, bench, 5.5 kg", "stress", "bench", 5.5, STRESS, kind="infeasible", vary=True,
                  episodes=episodes, duration=duration, first_seed=first_seed),
            _case(f"sine, default, {NOMINAL_MASS:g} kg (oracle)", "sine", "default", NOMINAL_MASS,
                  JUDGED_SIGNALS["sine"], kind="oracle", vary=False, episodes=episodes, duration=duration,
                  first_seed=first_seed)]


def protocol(judged: list[Case], apart: list[Case]) -> dict[str, Any]:
    """The protocol as ``bench.json`` states it: tuning and judged sets (masses [kg], references,
    seeds, plant variations) and the cases apart."""
    tuning_refs = {plant: [repr(named_reference(r, PLANTS[plant])) for r in TUNING["references"]] for plant in PLANTS}
    return {
        "tuning": {"masses_kg": list(TUNING["masses"]), "references": tuning_refs, "seeds": list(TUNING["seeds"]),
                   "duration_s": TUNING["duration_s"], "plant_variations": TUNING["plant_variations"],
                   "reference_names": list(TUNING["references"])},
        "judged": {"masses_kg": sorted({c.mass for c in judged}),
                   "references": sorted({ref for c in judged for ref in c.describe()["references"]}),
                   "seeds": sorted({s.seed for c in judged for s in c.episodes}),
                   "plant_variations": {k: list(v) for k, v in VARIATIONS.items()},
                   "episodes_per_case": len(judged[0].episodes) if judged else 0,
                   "cases": [c.describe() for c in judged]},
        "apart": [c.describe() for c in apart],
    }


@dataclass(frozen=True)
class PolicyEntry:
    """One contestant: its label, how to build it for a plant (a key of :data:`PLANTS`), its
    control period [s], where its parameters come from, its role: "verdict" (in the paper's
    ordering and the comparisons), "report" (context only), and how many episodes of each case it
    plays (None: all; the harness's Python loop makes an uncompiled policy's episodes dear)."""

    label: str
    build: Callable[[str], Any]
    dt: float
    source: str
    role: str = "verdict"
    episodes: int | None = None


def policy_entries(tuned) -> list[PolicyEntry]:
    """The tuned contestants and the report-only rows; ``tuned`` is a
    :class:`pam_experiment.tuning.TunedSet`."""
    from controllers import PID

    return [
        PolicyEntry("PSO-PID", tuned.pso_pid, 1e-3, "PSO-tuned gains, per plant (the paper's optimal PID)"),
        PolicyEntry("PID+LinFF", tuned.pid_linear, 1e-3, "PID + a least-squares linear map of the PID-DNN's five "
                                                        "inputs (same data, same lookahead), gains PSO-tuned"),
        PolicyEntry("SMC", tuned.smc, 1e-3, "nominal 5 kg model, filtered state estimate; surface, gains, "
                                           "boundary layer and filter PSO-tuned per plant"),
        PolicyEntry("PID-DNN", tuned.piddnn, 1e-3, "the network trained on bench recordings, its PID gains "
                                                  "PSO-tuned per plant"),
        PolicyEntry("DNN off", tuned.piddnn_network_off, 1e-3, "the PID-DNN's tuned gains with the network's "
                                                              "output times 0 (report only)", role="report"),
        PolicyEntry("PID (Table 2)", lambda plant: PID.paper_table2(), 1e-3, "the paper's Table 2 gains "
                                                                            "(report only)", role="report"),
    ]


def rl_entry() -> tuple[PolicyEntry | None, str]:
    """The shipped RL agent as a report-only entry, or None and the reason it is absent.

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
                                                                 f"trained agent, control period {dt * 1e3:g} ms; "
                                                                 f"the first {RL_EPISODES} episodes of each case",
                       role="report", episodes=RL_EPISODES), ""
