"""The classical controller comparison: PID (hand-tuned and the paper's Table 2) and SMC.

The scenarios follow the paper's Section 5.2: a sine and a trapezoid over
80 % of the stroke and the mass uncertainty (+-40 %) the paper inserts, on
three plants: the default one, the printed model and the bench preset
(``PAMParams.bench()``: valve lag and dead band, friction; with the bench's
loop ``Sensing.bench()``: sensor noise, one period of command delay). The SMC's nominal model is each plant's own preset
at the nominal 5 kg, so no controller is judged on a plant it was not built
for; the PID gains are fixed numbers. Everything runs through
:func:`pam_gym.evaluation.run_scenarios`, one batched vector environment per
policy and plant.
"""

from __future__ import annotations

from pathlib import Path

from controllers import HAND_TUNED_GAINS, PID, SMC
from pam_gym.evaluation import ResultsTable, Scenario, run_scenarios
from pam_gym.physics.params import PAMParams
from pam_gym.task import Sensing

__all__ = ["PLANTS", "SENSING", "comparison_scenarios", "classical_policies", "run_comparison"]

#: The plants of the comparison, by the name used in scenario labels.
PLANTS = {"default": PAMParams(), "printed model": PAMParams.paper(), "bench": PAMParams.bench()}
#: The loop of each plant (the bench's: one period of command delay, sensor noise).
SENSING = {"default": Sensing.ideal(), "printed model": Sensing.ideal(), "bench": Sensing.bench()}


def comparison_scenarios(plant: str, duration: float = 20.0) -> list[Scenario]:
    """Sine and trapezoid on ``plant`` (a key of :data:`PLANTS`), and the sine with the mass 40 % off."""
    params, sensing = PLANTS[plant], SENSING[plant]
    scenarios = [Scenario(f"sine, {plant}", "sine", params, duration=duration, sensing=sensing),
                 Scenario(f"trapezoid, {plant}", "trapezoid", params, duration=duration, sensing=sensing)]
    if plant != "printed model":
        scenarios += [Scenario(f"sine, {plant}, mass {m:g} kg", "sine", params.replace(mass=m), duration=duration,
                               sensing=sensing) for m in (3.0, 7.0)]
    return scenarios


def classical_policies(plant: str) -> dict[str, object]:
    """The classical policies for ``plant``: the SMC on that plant's nominal model."""
    return {"SMC": SMC(PLANTS[plant]), "PID hand-tuned": PID(**HAND_TUNED_GAINS), "PID Table 2": PID.paper_table2()}


def run_comparison(duration: float = 20.0, output: Path | None = None) -> ResultsTable:
    """Run every classical policy on every plant's scenarios; print and optionally save (CSV, JSON)."""
    table = ResultsTable()
    for plant in PLANTS:
        for name, policy in classical_policies(plant).items():
            table.extend(run_scenarios(policy, comparison_scenarios(plant, duration), name=name)[0])
    print(f"Controller comparison, {duration:g} s per scenario, whole-episode window "
          "(SMC on each plant's nominal 5 kg model)")
    print(table.format(("itae", "ise", "iae", "rms_error_mm", "max_error_mm", "saturation_fraction",
                        "action_variation_per_second")))
    if output is not None:
        table.to_csv(output.with_suffix(".csv"))
        table.to_json(output.with_suffix(".json"))
        print(f"saved {output.with_suffix('.csv')} and {output.with_suffix('.json')}")
    return table
