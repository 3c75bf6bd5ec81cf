"""pam-gym sweep: the shipped controllers on a Monte-Carlo sweep of plant variations."""

from __future__ import annotations

import argparse
import sys

from pam_gym_cli.options import duration, integer, output_folder


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("sweep", help="Monte-Carlo robustness sweep: the shipped controllers on many plant "
                                          "variations, in process, on local processes or on a Ray cluster")
    parser.add_argument("--variations", type=integer(1, "the plant variations"), default=1000,
                        help="plant variations around PAMParams.bench() and Sensing.bench() (>= 1)")
    parser.add_argument("--duration", type=duration, default=20.0, help="seconds per run (>= 0.001)")
    parser.add_argument("--reference", choices=("sine", "trapezoid"), default="sine", help="the reference signal")
    parser.add_argument("--seed", type=integer(0, "the seed"), default=0,
                        help="seed of the variations and of their sensor noise (>= 0)")
    parser.add_argument("--executor", choices=("inprocess", "processes", "ray"), default="processes",
                        help="where the batches run: this process, local worker processes, or Ray")
    parser.add_argument("--address", default=None,
                        help="Ray cluster address (auto, host:port or ray://head:10001; default: a local Ray "
                             "instance); the sweep gives up when it does not accept a connection within 10 s")
    parser.add_argument("--workers", type=integer(1, "the workers"), default=None,
                        help="worker processes, or CPUs of a local Ray instance (default: all CPUs)")
    parser.add_argument("--batch-size", type=integer(1, "the batch size"), default=None,
                        help="variations per batched vector environment (>= 1; default: the variations over "
                             "the workers, at most 500; memory ~0.2 MB per member-second)")
    parser.add_argument("--out", type=output_folder, default="results/sweep",
                        help="folder for sweep.csv, sweep.json and sweep_boxplot.png")
    parser.add_argument("--no-rl", action="store_true", help="leave the shipped RL agent out")
    parser.add_argument("--no-plot", action="store_true", help="draw no box plot")
    parser.set_defaults(resume_hint=resume_hint)
    return parser


def resume_hint(args: argparse.Namespace) -> str | None:
    """After Ctrl-C: where the finished jobs are and how to resume (None when none finished)."""
    from pam_experiment.sweep import job_store

    store = job_store(args.out)
    kept = len(list(store.glob("*.npz"))) if store.is_dir() else 0
    if not kept:
        return None
    return f"{kept} finished jobs are kept in {store}: run the same command again to resume"


def needs(args: argparse.Namespace) -> list[tuple[str, str, str | None]]:
    """The optional modules this run needs: (module, what for, how to do without), checked before it starts."""
    wanted = [] if args.no_plot else [("matplotlib", "drawing the box plot", "pass --no-plot")]
    if args.executor == "ray":
        wanted.append(("ray", "--executor ray", None))
    return wanted


def run(args: argparse.Namespace) -> int:
    from pam_experiment.sweep import sweep

    if args.address is not None and args.executor != "ray":
        print(f"pam-gym sweep: error: --address {args.address} needs --executor ray", file=sys.stderr)
        return 2
    try:
        sweep(variations=args.variations, duration=args.duration, reference=args.reference, seed=args.seed,
              executor=args.executor, address=args.address, workers=args.workers, batch_size=args.batch_size,
              out=args.out, rl=not args.no_rl, plot=not args.no_plot)
    except ConnectionError as exc:  # no Ray cluster at --address: refused before any job
        print(f"pam-gym sweep: error: {exc}", file=sys.stderr)
        return 2
    return 0
