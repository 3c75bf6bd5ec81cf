"""Accuracy of the plant core against the independent tight solver (tests/reference_solver.py).

Runs every solver comparison of ``tests/test_physics.py`` with the same
trajectories and prints the largest position and pressure errors next to the
tolerance the test uses (the tolerances are about 5 times these):

* free motion across the stroke: a PD closed loop on the environment's
  observation following a 10-80 mm trapezoid, its applied commands replayed
  into the solver, for the default plant, the printed model, the bench without
  sensor noise (spool lag, dead band, Coulomb friction, command delay) and
  unequal pressure exponents; with the share of free-motion samples and the
  range covered;
* stop contacts (open-loop piecewise commands resting on the upper stop, a
  descent onto the lower stop and lift-off), external forces (step forces on the
  free-motion loop, a force lifting the mass off the lower stop), the extensions,
  sub-stepping.

Then, for the free-motion runs, the same commands replayed into the bare
core at RK4 steps of 1, 0.5 and 0.25 ms: the error falls about 16-fold per
halving where the flow law is smooth (the printed model and the bench, whose
runs cross the singular point of the flow law or the stiff friction, converge
more slowly), so the errors of the first table are the core's, not the solver's.

``--quick`` (a smoke test, seconds): the free-motion comparison of the default
plant only.

    python benchmarks/plant_accuracy.py [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import test_physics as T  # noqa: E402  (the tests' trajectories and tolerances)
from reference_solver import ReferencePlant  # noqa: E402

from pam_gym import PAMParams  # noqa: E402


def row(name: str, errors: tuple[float, float], tol: tuple[float, float], extra: str = "") -> None:
    (dx, dp), (tx, tp) = errors, tol
    print(f"{name:<34} {dx:>10.2e} {tx:>9.1e} {tx / dx:>6.1f}x {dp:>10.2e} {tp:>9.1e} {tp / dp:>6.1f}x  {extra}")


def main(quick: bool = False) -> None:
    """Print the tables; ``quick``: the free-motion comparison of the default plant only."""
    start = time.perf_counter()
    print(f"{'case (1 ms RK4 step)':<34} {'max|dx| m':>10} {'tol':>9} {'margin':>7} {'max|dP| Pa':>10} {'tol':>9} "
          f"{'margin':>7}")
    replays = {}
    cases = {"default": T.FREE_MOTION_CASES["default"]} if quick else T.FREE_MOTION_CASES
    for name, (params, delay, tx, tp) in cases.items():
        cmds, xs, ps = T.pd_closed_loop(params, delay)
        truth = ReferencePlant(params, delay).simulate(cmds, 1e-3)
        errors = T.max_errors(np.column_stack([xs, np.zeros_like(xs), ps]), truth)
        free, span = T.free_motion_coverage(xs, params.stroke)
        row(f"free motion, {name}", errors, (tx, tp), f"free {free:.0%}, range {span:.0%} of the stroke")
        replays[name] = (params, delay, cmds, truth)
    if quick:
        print(f"\n({time.perf_counter() - start:.0f} s; --quick: the default plant's free motion only)")
        return
    for preset in ("default", "paper"):
        params = T.PRESETS[preset]
        errs = []
        for seed in (0, 1):
            cmds = T.piecewise_commands(seed)
            errs.append(T.max_errors(T.run_plant(params, cmds), ReferencePlant(params).simulate(cmds, 1e-3)))
        row(f"upper stop, {preset} (seeds 0, 1)", tuple(np.max(errs, axis=0)), T.STOP_TOLERANCES[preset])
    for preset in ("default", "paper"):
        params = T.PRESETS[preset]
        cmds, x0 = T.DESCENT_COMMANDS, T.DESCENT_START
        p0 = params.holding_pressure(x0)
        row(f"lower stop and lift-off, {preset}",
            T.max_errors(T.run_plant(params, cmds, x0=x0, p0=p0),
                         ReferencePlant(params).simulate(cmds, 1e-3, x0=x0, p0=p0)), T.DESCENT_TOLERANCES[preset])
    params, delay, tx, tp = T.FREE_MOTION_CASES["default"]
    cmds, xs, ps, forces = T.step_force_loop(params, delay)
    row("free motion, default, step forces", T.max_errors(np.column_stack([xs, np.zeros_like(xs), ps]),
                                                           ReferencePlant(params, delay).simulate(cmds, 1e-3,
                                                                                                  forces=forces)),
        (tx, tp))
    params = T.PRESETS["default"]
    forces = T.lift_forces(params)
    row("lifted off by a force, default", T.max_errors(T.run_plant(params, T.LIFT_COMMANDS, forces=forces),
                                                       ReferencePlant(params).simulate(T.LIFT_COMMANDS, 1e-3,
                                                                                       forces=forces)),
        T.DESCENT_TOLERANCES["default"])
    params = T.EXTENSIONS
    cmds = T.piecewise_commands(3)
    row("extensions, open loop", T.max_errors(T.run_plant(params, cmds), ReferencePlant(params).simulate(cmds, 1e-3)),
        T.EXTENSIONS_TOLERANCE)
    params = PAMParams.paper()
    cmds = T.piecewise_commands(4, dt=5e-3)
    truth = ReferencePlant(params).simulate(cmds, 5e-3)
    coarse = T.max_errors(T.run_plant(params, cmds, dt=5e-3), truth)
    fine = T.max_errors(T.run_plant(params, cmds, dt=5e-3, physics_dt=1e-3), truth)
    print(f"sub-stepping, paper, 5 ms period: max|dx| {coarse[0]:.2e} m at a 5 ms step, {fine[0]:.2e} m with "
          f"1 ms sub-steps (tolerance {T.SUBSTEP_TOLERANCE:.1e} m)")
    params = PAMParams()
    for name, cmds in (("upper_stop", T.piecewise_commands(7)), ("free_motion", replays["default"][2])):
        ours, truth = T.run_plant(params, cmds), ReferencePlant(params).simulate(cmds, 1e-3)
        rel = np.max(np.abs(ours[:, 4] - truth[:, 4])) / np.max(np.abs(truth[:, 4]))
        print(f"air taken in, default, {name}: max error {rel:.2e} of the largest value "
              f"(tolerance {T.AIR_TOLERANCES[name]:.1e})")

    print("\nconvergence of the free-motion runs in the RK4 step (bare core, same valve commands):")
    print(f"{'case':<22} " + " ".join(f"{f'{h * 1e3:g} ms: dx m, dP Pa':>26}" for h in (1e-3, 5e-4, 2.5e-4)))
    for name, (params, delay, cmds, truth) in replays.items():
        valve = ReferencePlant(params, delay).delayed(cmds)  # the bare core has no delay line
        cells = []
        for h in (1e-3, 5e-4, 2.5e-4):
            dx, dp = T.max_errors(T.run_plant(params, valve, physics_dt=h), truth)
            cells.append(f"{dx:>12.2e} {dp:>12.2e}")
        print(f"{name:<22} " + " ".join(f"{c:>26}" for c in cells))
    print(f"\n({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="the default plant's free motion only (a smoke test)")
    main(quick=parser.parse_args().quick)
