"""pam-gym train-dnn: the whole PID-DNN pipeline (controllers.pid_dnn.pipeline.pipeline)."""

from __future__ import annotations

import argparse

from pam_gym_cli.options import duration, integer, output_folder, positive


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("train-dnn", help="the PID-DNN pipeline: record, train the network, PSO-tune its "
                                              "PID and the PSO-PID with the same budget, compare")
    parser.add_argument("--output-dir", type=output_folder, default="results/pid_dnn",
                        help="folder for recordings, network, gains, checkpoints and figures")
    parser.add_argument("--seed", type=integer(0, "the seed"), default=0, help="training and PSO seed (>= 0)")
    parser.add_argument("--interval", type=positive("the network's sampling interval", "s"), default=0.1,
                        help="the network's sampling interval [s], a multiple of the 1 ms control period")
    parser.add_argument("--epochs", type=integer(1, "the epochs"), default=10_000, help="training epochs (>= 1)")
    parser.add_argument("--swarm", type=integer(2, "the swarm size"), default=30, help="particles (>= 2)")
    parser.add_argument("--iterations", type=integer(1, "the iterations"), default=50,
                        help="PSO iterations after the initial swarm (>= 1)")
    parser.add_argument("--duration", type=duration, default=20.0, help="seconds per tuning scenario (>= 0.001)")
    parser.add_argument("--record-seconds", type=duration, default=120.0,
                        help="seconds per excitation recording (>= 0.001)")
    parser.add_argument("--ship", action="store_true",
                        help="copy the network and the tuned gains into the package (controllers/pid_dnn/pretrained)")
    parser.add_argument("--no-resume", action="store_true", help="start the PSO stages afresh, ignoring checkpoints")
    parser.add_argument("--no-evaluate", action="store_true", help="skip the final comparison")
    parser.add_argument("--workers", type=integer(1, "the workers"), default=1,
                        help="processes each PSO swarm is split over (>= 1; the same gains, bit for bit)")
    parser.add_argument("--compensate-deadband", action="store_true",
                        help="every stage with the valve's dead band jumped in the command path (the "
                             "environments' option; the paper's Section 6)")
    return parser


def needs(args: argparse.Namespace) -> list[tuple[str, str, str | None]]:
    """The optional modules the pipeline needs (module, what for, how to do without), checked before it starts."""
    return [("torch", "training the network", None), ("matplotlib", "drawing the figures (Figs. 6 and 8)", None)]


def run(args: argparse.Namespace) -> int:
    from controllers.pid_dnn.pipeline import pipeline

    pipeline(args.output_dir, seed=args.seed, interval=args.interval, epochs=args.epochs, swarm_size=args.swarm,
             iterations=args.iterations, duration=args.duration, record_seconds=args.record_seconds,
             ship=args.ship, resume=not args.no_resume, evaluate=not args.no_evaluate, workers=args.workers,
             compensate_deadband=args.compensate_deadband)
    return 0
