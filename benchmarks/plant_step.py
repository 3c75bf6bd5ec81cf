"""Where the plant step's time goes: nanoseconds per member-step of the compiled plant core
(``pam_gym.physics.plant.advance``, 90 members, a 1 ms RK4 step, a slowly varying valve command),
for the bench preset and for the bench with one ingredient removed at a time (Coulomb friction and
its tanh, the valve's spool lag and the kinks it brings, the dead band), and for the default preset.
The share of an ingredient is its row's difference from the bench row. Each row is the best of
several repeats, the rows interleaved so that a change of the machine's speed spreads over all.

    python benchmarks/plant_step.py [--quick] [--output results/plant_step.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from pam_gym import PAMParams
from pam_gym.physics import plant

MEMBERS = 90
STEP = 1e-3  # [s]


def cases() -> dict[str, PAMParams]:
    bench = PAMParams.bench()
    return {"bench": bench, "bench without Coulomb friction": bench.replace(coulomb_friction=0.0),
            "bench without spool lag": bench.replace(valve_time_constant=0.0),
            "bench without dead band": bench.replace(valve_deadband=0.0), "default": PAMParams()}


def time_case(params: PAMParams, steps: int) -> float:
    """CPU seconds of ``steps`` control periods of every member."""
    rows = np.repeat(plant.pack_params(params)[None, :], MEMBERS, axis=0)
    state = np.zeros((MEMBERS, 5))
    state[:, 2] = params.atmospheric_pressure
    contact = np.zeros(MEMBERS, np.int8)
    plant.set_contacts(state, contact, rows)
    command = np.empty(MEMBERS)
    limit = params.max_valve_area
    start = time.process_time()
    for k in range(steps):
        command[:] = 0.5 * limit * np.sin(2.0 * np.pi * 0.5 * k * STEP)  # through both valve sides
        plant.advance(state, contact, rows, command, STEP, 1)
    return time.process_time() - start


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="200 periods, 2 repeats (a smoke test)")
    parser.add_argument("--output", type=Path, default=Path("results/plant_step.json"))
    args = parser.parse_args(argv)
    steps, repeats = (200, 2) if args.quick else (4000, 7)
    best = {name: float("inf") for name in cases()}
    for params in cases().values():
        time_case(params, 10)  # compiled and warm
    for _ in range(repeats):
        for name, params in cases().items():
            best[name] = min(best[name], time_case(params, steps))
    per_step = {name: 1e9 * seconds / (MEMBERS * steps) for name, seconds in best.items()}
    bench = per_step["bench"]
    print(f"plant step, {MEMBERS} members, {steps} periods of {STEP * 1e3:g} ms, best of {repeats}")
    for name, ns in per_step.items():
        share = "" if name in ("bench", "default") else f"   (its share of the bench step: {(bench - ns) / bench:.0%})"
        print(f"  {name:32s} {ns:7.1f} ns a member-step{share}")
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps({"members": MEMBERS, "periods": steps, "repeats": repeats,
                                       "ns_per_member_step": per_step}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
