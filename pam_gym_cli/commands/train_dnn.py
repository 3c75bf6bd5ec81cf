"""pam-gym train-dnn: the whole PID-DNN pipeline (controllers.pid_dnn.pipeline.pipeline)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from pam_gym_cli.options import duration, integer, output_folder

#: The control period [s] the pipeline records and tunes at.
CONTROL_PERIOD = 1e-3


def network_interval(text: str) -> float:
    """The network's sampling interval [s]: a whole multiple of the control period whose samples
    fit in the training split's blocks (controllers.pid_dnn.data.longest_interval)."""
    from controllers.pid_dnn.data import interval_steps, longest_interval

    longest = longest_interval(CONTROL_PERIOD)
    allowed = (f"the allowed range k * {CONTROL_PERIOD * 1e3:g} ms, from {CONTROL_PERIOD:g} to {longest:.3g} s "
               "(longer: no sample and its filter guards fit in one block of the training split)")
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds; {allowed}") from None
    if not (math.isfinite(value) and CONTROL_PERIOD <= value <= longest * (1 + 1e-9)):
        raise argparse.ArgumentTypeError(f"{text} s is outside {allowed}")
    try:
        interval_steps(value, CONTROL_PERIOD)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text} s is not a whole multiple of the {CONTROL_PERIOD * 1e3:g} ms "
                                         f"control period; {allowed}") from None
    return value


def record_seconds(text: str) -> float:
    """Seconds per excitation recording: at least what the training split draws validation samples from."""
    from controllers.pid_dnn.data import shortest_recording

    value = duration(text)
    shortest = shortest_recording()
    if value < shortest:
        raise argparse.ArgumentTypeError(f"{text} s is outside the allowed range [{shortest:g}, inf) s (the "
                                         f"training split validates on the time block that ends at {shortest:g} s)")
    return value


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("train-dnn", help="the PID-DNN pipeline: record, train the network, PSO-tune its "
                                              "PID and the PSO-PID with the same budget, compare")
    parser.add_argument("--output-dir", type=output_folder, default="results/pid_dnn",
                        help="folder for recordings, network, gains, checkpoints and figures")
    parser.add_argument("--seed", type=integer(0, "the seed"), default=0, help="training and PSO seed (>= 0)")
    parser.add_argument("--interval", type=network_interval, default=0.1,
                        help="the network's sampling interval [s], a whole multiple of the 1 ms control period "
                             "(the longest allowed is named when exceeded)")
    parser.add_argument("--epochs", type=integer(1, "the epochs"), default=10_000, help="training epochs (>= 1)")
    parser.add_argument("--swarm", type=integer(2, "the swarm size"), default=30, help="particles (>= 2)")
    parser.add_argument("--iterations", type=integer(1, "the iterations"), default=50,
                        help="PSO iterations after the initial swarm (>= 1)")
    parser.add_argument("--duration", type=duration, default=20.0, help="seconds per tuning scenario (>= 0.001)")
    parser.add_argument("--record-seconds", type=record_seconds, default=120.0,
                        help="seconds per excitation recording (>= 30: the training split validates on 20-30 s)")
    parser.add_argument("--ship", action="store_true",
                        help="copy the network and the tuned gains into the package (controllers/pid_dnn/pretrained)")
    parser.add_argument("--no-resume", action="store_true", help="start the PSO stages afresh, ignoring checkpoints")
    parser.add_argument("--no-evaluate", action="store_true", help="skip the final comparison")
    parser.add_argument("--workers", type=integer(1, "the workers"), default=1,
                        help="processes each PSO swarm is split over (>= 1; the same gains, bit for bit)")
    parser.add_argument("--compensate-deadband", action="store_true",
                        help="every stage with the valve's dead band jumped in the command path (the "
                             "environments' option; the paper's Section 6)")
    parser.set_defaults(resume_hint=resume_hint)
    return parser


def resume_hint(args: argparse.Namespace) -> str | None:
    """After Ctrl-C: what is kept (recordings, the PSO checkpoints) and how to resume."""
    out = Path(args.output_dir)
    checkpoints = sorted(str(p) for p in out.glob("*.ckpt"))
    if checkpoints:
        return (f"the PSO checkpoint(s) {', '.join(checkpoints)} keep the last completed iteration: run the same "
                "command again to resume (without --no-resume)")
    if list((out / "data").glob("*.npz")):
        return f"the finished recordings in {out / 'data'} are kept: run the same command again to go on"
    return None


def needs(args: argparse.Namespace) -> list[tuple[str, str, str | None]]:
    """The optional modules the pipeline needs (module, what for, how to do without), checked before it starts."""
    return [("torch", "training the network", None), ("matplotlib", "drawing the figures (Figs. 6 and 8)", None)]


def run(args: argparse.Namespace) -> int:
    from controllers.pid_dnn.data import TrainingDataError
    from controllers.pid_dnn.pipeline import pipeline

    try:
        pipeline(args.output_dir, seed=args.seed, interval=args.interval, epochs=args.epochs, swarm_size=args.swarm,
                 iterations=args.iterations, duration=args.duration, record_seconds=args.record_seconds,
                 ship=args.ship, resume=not args.no_resume, evaluate=not args.no_evaluate, workers=args.workers,
                 compensate_deadband=args.compensate_deadband)
    except TrainingDataError as exc:  # recordings too short or on the stops: nothing to train on
        print(f"pam-gym train-dnn: error: {exc}", file=sys.stderr)
        return 2
    return 0
