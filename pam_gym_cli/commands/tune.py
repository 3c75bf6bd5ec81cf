"""pam-gym tune: PSO-tune the PID by ITAE, then judge it against the hand-tuned gains."""

from __future__ import annotations

import argparse
import sys

from pam_gym_cli.options import duration, integer, output_file, plot_file


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("tune", help="PSO-tune the PID by ITAE (the paper's optimal PID)")
    parser.add_argument("--swarm", type=integer(2, "the swarm size"), default=30, help="particles (>= 2)")
    parser.add_argument("--iterations", type=integer(1, "the iterations"), default=50,
                        help="PSO iterations after the initial swarm (>= 1)")
    parser.add_argument("--seed", type=integer(0, "the seed"), default=0, help="seed of the swarm (>= 0)")
    parser.add_argument("--duration", type=duration, default=20.0, help="seconds per scenario (>= 0.001)")
    parser.add_argument("--output", type=output_file, default="results/tuned_pid.json",
                        help="JSON file for the tuned gains and their provenance")
    parser.add_argument("--plot", type=plot_file, default="results/tuning_convergence.png",
                        help="image file for the convergence plot (format from the suffix; needs matplotlib)")
    parser.add_argument("--no-plot", dest="plot", action="store_const", const=None, help="draw no convergence plot")
    parser.add_argument("--checkpoint", type=output_file, default=None,
                        help="checkpoint file: written every iteration, resumed from when it exists "
                             "(only with the options it was written with)")
    return parser


def run(args: argparse.Namespace) -> int:
    from controllers import HAND_TUNED_GAINS, PID
    from controllers.tuning import CheckpointError, default_scenarios, plot_convergence, save_tuned, tune_pid
    from pam_gym.evaluation import ResultsTable, run_scenarios

    scenarios = default_scenarios(args.duration)
    print(f"PSO tuning of the PID by ITAE: {args.swarm} particles x {args.iterations} iterations on "
          f"{len(scenarios)} scenarios of {args.duration:g} s ({', '.join(s.name for s in scenarios)})")
    resumed = args.checkpoint is not None and args.checkpoint.exists()
    if resumed:
        print(f"resuming from {args.checkpoint}")
    try:
        result = tune_pid(scenarios, swarm_size=args.swarm, iterations=args.iterations, seed=args.seed,
                          progress=True, checkpoint=args.checkpoint,
                          resume=args.checkpoint is not None)
    except CheckpointError as err:  # checked before the first simulation
        print(f"pam-gym tune: error: {err}", file=sys.stderr)
        return 2
    gains = ", ".join(f"{k} = {v:.4g}" for k, v in result.parameters.items())
    timing = f"{result.seconds:.1f} s"
    if resumed:
        timing += f" in this run, {result.total_seconds:.1f} s over all the runs of {args.checkpoint}"
    print(f"tuned in {timing} ({result.nfev} evaluations): {gains}; mean ITAE {result.cost:.4g} mm s^2")
    save_tuned(result, args.output)
    print(f"saved {args.output}")
    if args.plot is not None:
        plot_convergence(result.history(), path=args.plot)
        print(f"saved {args.plot}")
    table = ResultsTable()
    for name, policy in (("PID PSO-tuned", PID(**result.parameters)), ("PID hand-tuned", PID(**HAND_TUNED_GAINS))):
        table.extend(run_scenarios(policy, scenarios, name=name)[0])
    print(table.format(("itae", "iae", "rms_error_mm", "max_error_mm", "saturation_fraction")))
    return 0
