"""pam-gym analyse: the static and dynamic limits of a plant preset and which references it can follow."""

from __future__ import annotations

import argparse


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("analyse", help="static and dynamic limits of a preset and feasibility of the references")
    parser.add_argument("--preset", choices=("default", "paper", "bench"), default="default",
                        help="plant: PAMParams(), PAMParams.paper() (as printed) or PAMParams.bench() "
                             "(with the real bench's valve lag, dead band and friction)")
    return parser


def preset(name: str):
    """The plant preset ``name`` of ``pam-gym analyse --preset``."""
    from pam_gym.physics.params import PAMParams

    return {"default": PAMParams, "paper": PAMParams.paper, "bench": PAMParams.bench}[name]()


def limits_table(params, points: int = 5) -> list[str]:
    """Lines of a table, one row per position x over the stroke [mm]: the gauge pressure that holds
    the mass at x [kPa] and the fastest rise and descent at full valve opening at x [mm/s]."""
    import numpy as np

    from pam_gym.physics.analysis import speed_limits

    limits = speed_limits(params, np.linspace(0.0, params.stroke, points))
    hold = params.holding_gauge_pressure(limits.x)
    lines = [f"{'x [mm]':>8} {'hold [kPa g]':>13} {'rise [mm/s]':>12} {'descent [mm/s]':>15}"]
    for x, p, up, down in zip(limits.x, hold, limits.rise, limits.descent):
        lines.append(f"{x * 1e3:8.1f} {p / 1e3:13.1f} {up * 1e3:12.1f} {down * 1e3:15.1f}")
    return lines


def run(args: argparse.Namespace) -> int:
    from pam_gym.physics.analysis import check_feasible, max_sine_amplitude
    from pam_gym.signals.named import REFERENCE_NAMES, named_reference
    from pam_gym.signals.references import RandomReference

    params = preset(args.preset)
    print(f"preset: {args.preset}")
    print("\n".join(limits_table(params)))
    for f in (0.05, 0.1, 0.5, 1.0):
        print(f"largest feasible sine amplitude at {f:g} Hz around mid-stroke: "
              f"{max_sine_amplitude(params, f) * 1e3:.1f} mm")
    for name in REFERENCE_NAMES:
        ref = named_reference(name, params)
        if isinstance(ref, RandomReference):
            continue
        print(f"{name:>10}: {check_feasible(ref, params, 40.0).message}")
    return 0
