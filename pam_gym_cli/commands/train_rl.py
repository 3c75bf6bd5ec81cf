"""pam-gym train-rl: train a stable-baselines3 agent (plain or residual) and optionally ship it.

Over controllers.rl.training.train: reads a hyper-parameter override file, trains, prints the
best agent's validation figures and, with --ship, copies it into the package
(controllers/rl/pretrained, what controllers.rl.pretrained() loads).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from pam_gym_cli.options import existing_file, integer, output_folder


def _overrides(path: Path | None, algorithm: str) -> dict[str, Any] | None:
    """The hyper-parameters of the --hyperparameters file (None: the defaults), names and types checked
    against ``algorithm``'s (``TrainingSetupError`` naming the file otherwise)."""
    from controllers.rl.config import hyperparameters, read_json
    from controllers.rl.training import TrainingSetupError

    if path is None:
        return None
    try:
        data = read_json(path, "hyper-parameter file")  # its messages name the file
    except ValueError as exc:
        raise TrainingSetupError(f"--hyperparameters {exc}") from None
    overrides = data.get("hyperparameters", data)  # a run's hyperparameters.json works too
    try:
        if not isinstance(overrides, dict):
            raise ValueError("'hyperparameters' must be an object of name: value pairs")
        hyperparameters(algorithm, overrides)
    except ValueError as exc:
        raise TrainingSetupError(f"--hyperparameters {path}: {exc}") from None
    return overrides


def add_parser(sub) -> argparse.ArgumentParser:
    from controllers.rl.config import ALGORITHMS

    parser = sub.add_parser("train-rl", help="train a stable-baselines3 agent (plain or residual on a PID) with "
                                             "validation through the harness, checkpoints and resume")
    parser.add_argument("--algorithm", choices=ALGORITHMS, default="sac",
                        help="SB3 algorithm (default sac: best of a short sac/td3/ppo comparison, docs/rl.md)")
    parser.add_argument("--residual", action="store_true",
                        help="learn a correction on top of the fixed hand-tuned PID (default: the plain agent)")
    parser.add_argument("--steps", type=integer(1, "the steps"), default=300_000,
                        help="environment steps over all training envs (>= 1; docs/rl.md gives the time here)")
    parser.add_argument("--seed", type=integer(0, "the seed"), default=0, help="training seed (>= 0)")
    parser.add_argument("--out", type=output_folder, default="results/rl/train",
                        help="run folder: best/ (the best agent), checkpoint/, learning_curve.csv")
    parser.add_argument("--eval-every", type=integer(1, "the evaluation interval"), default=50_000,
                        help="steps between validations through the harness and checkpoints (>= 1)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    parser.add_argument("--tensorboard", default=None, metavar="DIR",
                        help="write TensorBoard logs to DIR (needs the tensorboard package)")
    parser.add_argument("--hyperparameters", type=existing_file, default=None, metavar="FILE",
                        help="JSON object of hyper-parameters replacing the defaults (controllers/rl/config.py)")
    parser.add_argument("--ship", action="store_true",
                        help="copy the best agent into the package (controllers/rl/pretrained)")
    parser.set_defaults(resume_hint=resume_hint)
    return parser


def resume_hint(args: argparse.Namespace) -> str | None:
    """After Ctrl-C: the checkpoint of the last validation and how to continue from it."""
    from controllers.rl.training import CHECKPOINT_DIR, has_checkpoint

    if not has_checkpoint(args.out):
        return None
    again = "the same command again" if args.resume else "the same command again with --resume"
    return f"{Path(args.out) / CHECKPOINT_DIR} holds the run at its last validation: run {again} to continue"


def needs(args: argparse.Namespace) -> list[tuple[str, str, str | None]]:
    """The optional modules training needs (module, what for, how to do without), checked before it starts."""
    return [("stable_baselines3", "training an agent", None), ("torch", "training an agent", None)]


def run(args: argparse.Namespace) -> int:
    """Train as ``args`` say; print the best agent's validation figures."""
    from controllers.rl.agent import ship
    from controllers.rl.training import TrainingSetupError, train

    try:
        overrides = _overrides(args.hyperparameters, args.algorithm)
        summary = train(args.out, algorithm=args.algorithm, residual=args.residual, steps=args.steps,
                        seed=args.seed, eval_every=args.eval_every, resume=args.resume,
                        tensorboard=args.tensorboard, overrides=overrides)
    except (TrainingSetupError, FileNotFoundError, ModuleNotFoundError) as error:  # the run could not start
        print(f"pam-gym train-rl: error: {error}", file=sys.stderr)
        return 2
    validation = summary["validation"]
    print(f"{summary['name']}: best at {summary['training_steps']} of {summary['total_steps']} steps, "
          f"{summary['total_wall_seconds'] / 60:.1f} min; validation RMS error {summary['validation_score_mm']:.3f} mm")
    for name, rms in validation["rms_error_mm"].items():
        print(f"  {name:28s} RMS {rms:7.3f} mm   action variation "
              f"{validation['action_variation_per_second'][name]:8.1f} mm^2/s   saturation "
              f"{100 * validation['saturation_fraction'][name]:5.1f} %")
    if args.ship:
        print(f"shipped to {ship(Path(args.out) / 'best')}")
    return 0
