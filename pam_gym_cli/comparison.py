"""The classical controller comparison: PID (hand-tuned and the paper's Table 2) and SMC.

The scenarios follow the paper's Section 5.2: a sine and a trapezoid over
80 % of the stroke, on the default plant and on the printed model, and the
mass uncertainty (+-40 %) the paper inserts. Everything runs through
:func:`pam_gym.evaluation.run_scenarios`, one batched vector environment per
policy.
"""

from __future__ import annotations

from pathlib import Path

from controllers import HAND_TUNED_GAINS, PID, SMC
from pam_gym.evaluation import ResultsTable, Scenario, run_scenarios
from pam_gym.physics.params import PAMParams

__all__ = ["comparison_scenarios", "classical_policies", "run_comparison"]

def comparison_scenarios(duration: float = 20.0) -> list[Scenario]:
    """Sine and trapezoid on both presets, and the sine with the mass 40 % off."""
    default, paper = PAMParams(), PAMParams.paper()
    return [
        Scenario("sine", "sine", default, duration=duration),
        Scenario("trapezoid", "trapezoid", default, duration=duration),
        Scenario("sine, mass 3 kg", "sine", default.replace(mass=3.0), duration=duration),
        Scenario("sine, mass 7 kg", "sine", default.replace(mass=7.0), duration=duration),
        Scenario("sine, printed model", "sine", paper, duration=duration),
        Scenario("trapezoid, printed model", "trapezoid", paper, duration=duration),
    ]


def classical_policies() -> dict[str, object]:
    """The classical policies, each on the nominal (default) model where it needs one."""

    return {
        "SMC": SMC(PAMParams()),
        "PID hand-tuned": PID(**HAND_TUNED_GAINS),
        "PID Table 2": PID.paper_table2(),
    }


def run_comparison(duration: float = 20.0, output: Path | None = None) -> ResultsTable:
    """Run every classical policy on every scenario; print and optionally save (CSV, JSON)."""
    table = ResultsTable()
    for name, policy in classical_policies().items():
        t, _ = run_scenarios(policy, comparison_scenarios(duration), name=name)
        table.extend(t)
    print(f"Controller comparison, {duration:g} s per scenario, whole-episode window "
          "(SMC on the nominal 5 kg default model in every scenario)")
    print(table.format(("itae", "ise", "iae", "rms_error_mm", "max_error_mm", "saturation_fraction",
                        "action_variation_per_second")))
    if output is not None:
        table.to_csv(output.with_suffix(".csv"))
        table.to_json(output.with_suffix(".json"))
        print(f"saved {output.with_suffix('.csv')} and {output.with_suffix('.json')}")
    return table
