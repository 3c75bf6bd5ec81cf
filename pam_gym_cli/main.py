"""The ``pam-gym`` command line: one subcommand per job, each a thin shell over a Python function.

Every option is checked while the command line is parsed, before any work
starts: a value outside its range, or an output path that cannot be written
(a file where a folder is needed, a folder where a file is needed), is an
argparse error (exit status 2). Ctrl-C ends a job with one line and exit
status 130.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

#: The shortest scenario [s]: one control period of the scenarios (their dt, 1 ms).
MIN_DURATION = 1e-3
#: Exit status after Ctrl-C: 128 + SIGINT, as a shell reports a job it interrupted.
INTERRUPTED = 130


# ----------------------------------------------------------------------------- option types


def _duration(text: str) -> float:
    """A scenario duration [s]: a finite number >= MIN_DURATION."""
    allowed = f"the allowed range [{MIN_DURATION:g}, inf) s (at least one control period)"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds; {allowed}") from None
    if not (math.isfinite(value) and value >= MIN_DURATION):
        raise argparse.ArgumentTypeError(f"{text} s is outside {allowed}")
    return value


def _integer(minimum: int, what: str, maximum: int | None = None):
    """An option type: an integer in [minimum, maximum], ``what`` naming what it counts in the messages."""
    allowed = f"[{minimum}, inf)" if maximum is None else f"[{minimum}, {maximum}]"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer; {what} must be in the allowed "
                                             f"range {allowed}") from None
        if value < minimum or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"{value} is outside the allowed range {allowed} of {what}")
        return value
    return parse


#: Linux's SCHED_FIFO priorities
_realtime_priority = _integer(1, "the real-time priority", 99)


def _unwritable(folder: Path) -> str | None:
    """Why files cannot be written in ``folder`` (created if missing), or None when they can."""
    existing = folder.absolute()
    while not existing.exists():  # the folders would be created inside the nearest existing ancestor
        existing = existing.parent
    if not existing.is_dir():
        return f"{existing} is a file, not a folder"
    if not os.access(existing, os.W_OK | os.X_OK):
        return f"the folder {existing} is not writable"
    return None


def _output_folder(text: str) -> Path:
    """A folder to write files in: an existing folder, or one that can be created."""
    path = Path(text)
    reason = _unwritable(path)
    if reason is not None:
        raise argparse.ArgumentTypeError(f"cannot write in the folder {text}: {reason}")
    return path


def _output_file(text: str) -> Path:
    """A file to write: not an existing folder, in a folder that exists or can be created."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a folder; expected a file path")
    reason = _unwritable(path.parent)
    if reason is not None:
        raise argparse.ArgumentTypeError(f"cannot write {text}: {reason}")
    return path


def _plot_file(text: str) -> Path:
    """An image file matplotlib can write (checked now: the plot is drawn after the tuning)."""
    path = _output_file(text)
    try:
        from matplotlib.backend_bases import FigureCanvasBase
    except ImportError:
        raise argparse.ArgumentTypeError(f"drawing {text} needs matplotlib: pip install matplotlib, "
                                         "or pass --no-plot") from None
    formats = FigureCanvasBase.get_supported_filetypes()
    if path.suffix[1:].lower() not in formats:
        raise argparse.ArgumentTypeError(f"{text} has no image suffix matplotlib writes; allowed: "
                                         f"{', '.join('.' + f for f in sorted(formats))}")
    return path


class _Version(argparse.Action):
    """``--version``: print the package version and exit (imported only when asked: it loads the plant)."""

    def __init__(self, option_strings: list[str], dest: str = argparse.SUPPRESS, help: str | None = None) -> None:
        super().__init__(option_strings, dest, default=argparse.SUPPRESS, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        from pam_gym import __version__

        print(f"{parser.prog} {__version__}")  # on stdout, as argparse's own version action
        parser.exit()


# ----------------------------------------------------------------------------- subcommands


def _bench(args: argparse.Namespace) -> int:
    from pam_gym_cli.benchmark import run_benchmark

    if args.ship and not args.retune:
        print("pam-gym bench: error: --ship copies what --retune made: pass --retune too", file=sys.stderr)
        return 2
    if args.retune and args.tuned is not None:
        print("pam-gym bench: error: --retune makes its own tuned parameters; drop --tuned", file=sys.stderr)
        return 2
    run_benchmark(args.out, quick=args.quick, seed=args.seed, retune_now=args.retune, ship_tuned=args.ship,
                  tuned_folder=args.tuned, include_rl=not args.no_rl, figures=not args.no_figures)
    return 0


def _throughput(args: argparse.Namespace) -> int:
    from pam_gym_cli.throughput import run

    run(args.output, quick=args.quick)
    return 0


def _compare(args: argparse.Namespace) -> int:
    from pam_gym_cli.comparison import run_comparison

    run_comparison(duration=args.duration, output=args.output)
    return 0


def _preset(name: str):
    """The plant preset ``name`` of ``pam-gym analyse --preset``."""
    from pam_gym.physics.params import PAMParams

    return {"default": PAMParams, "paper": PAMParams.paper, "bench": PAMParams.bench}[name]()


def _limits_table(params, points: int = 5) -> list[str]:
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


def _analyse(args: argparse.Namespace) -> int:
    from pam_gym.physics.analysis import check_feasible, max_sine_amplitude
    from pam_gym.signals.named import REFERENCE_NAMES, named_reference
    from pam_gym.signals.references import RandomReference

    params = _preset(args.preset)
    print(f"preset: {args.preset}")
    print("\n".join(_limits_table(params)))
    for f in (0.05, 0.1, 0.5, 1.0):
        print(f"largest feasible sine amplitude at {f:g} Hz around mid-stroke: "
              f"{max_sine_amplitude(params, f) * 1e3:.1f} mm")
    for name in REFERENCE_NAMES:
        ref = named_reference(name, params)
        if isinstance(ref, RandomReference):
            continue
        print(f"{name:>10}: {check_feasible(ref, params, 40.0).message}")
    return 0


def _tune(args: argparse.Namespace) -> int:
    import torch

    from controllers import HAND_TUNED_GAINS, PID
    from controllers.tuning import CheckpointError, default_scenarios, plot_convergence, save_tuned, tune_pid
    from pam_gym.evaluation import ResultsTable, run_scenarios

    torch.set_num_threads(1)
    scenarios = default_scenarios(args.duration)
    print(f"PSO tuning of the PID by ITAE: {args.swarm} particles x {args.iterations} iterations on "
          f"{len(scenarios)} scenarios of {args.duration:g} s ({', '.join(s.name for s in scenarios)})")
    resumed = args.checkpoint is not None and args.checkpoint.exists()
    if resumed:
        print(f"resuming from {args.checkpoint}")
    try:
        result = tune_pid(scenarios, swarm_size=args.swarm, iterations=args.iterations, seed=args.seed,
                          progress=max(1, args.iterations // 10), checkpoint=args.checkpoint,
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


def _record(args: argparse.Namespace) -> int:
    from pam_gym_cli.pid_dnn import record

    if args.hardware == "nidaqmx" and args.config is None:
        print("pam-gym record: error: --hardware nidaqmx needs --config FILE (the card's channels)", file=sys.stderr)
        return 2
    if args.hardware in ("remote", "nidaqmx") and args.calibration is None:
        print(f"pam-gym record: error: --hardware {args.hardware} needs --calibration FILE (measure it with "
              f"pam-gym calibrate --backend {args.hardware} --out FILE)", file=sys.stderr)
        return 2
    if args.realtime_priority is not None:
        from pam_gym.hardware.realtime import RealtimeThreads

        if args.hardware is None:
            print("pam-gym record: error: --realtime-priority is for a bench (--hardware); the simulation does not "
                  "run in real time", file=sys.stderr)
            return 2
        try:
            RealtimeThreads(args.realtime_priority)  # refused before a bench is touched
        except OSError as exc:  # PermissionError among them
            print(f"pam-gym record: error: {exc}", file=sys.stderr)
            return 2
    record(args.output_dir, preset=args.preset, mass=args.mass, seeds=args.seeds, duration=args.duration,
           eq21=not args.no_eq21, dt=args.dt, hardware=args.hardware, calibration=args.calibration,
           port=args.port, config=args.config, realtime_priority=args.realtime_priority,
           compensate_deadband=args.compensate_deadband)
    return 0


def _train_dnn(args: argparse.Namespace) -> int:
    from pam_gym_cli.pid_dnn import pipeline

    pipeline(args.output_dir, seed=args.seed, interval=args.interval, epochs=args.epochs, swarm_size=args.swarm,
             iterations=args.iterations, duration=args.duration, record_seconds=args.record_seconds,
             ship=args.ship, resume=not args.no_resume, evaluate=not args.no_evaluate, workers=args.workers,
             compensate_deadband=args.compensate_deadband)
    return 0


def _train_rl(args: argparse.Namespace) -> int:
    from pam_gym_cli.rl import run

    return run(args)


def _number(what: str, unit: str, low: float, high: float = math.inf, *, above: bool = False):
    """An option type: a finite number in [low, high], or in (low, high] with ``above``
    (``what`` and ``unit`` name it in the messages)."""
    allowed = f"{'(' if above else '['}{low:g}, {high:g}{']' if math.isfinite(high) else ')'}"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number; {what} [{unit}] must be in {allowed}") from None
        if not (math.isfinite(value) and (value > low if above else value >= low) and value <= high):
            raise argparse.ArgumentTypeError(f"{text} {unit} is outside the allowed range {allowed} of {what}")
        return value
    return parse


def _positive(what: str, unit: str):
    """An option type: a finite number > 0."""
    return _number(what, unit, 0.0, above=True)


def _seeds(text: str) -> tuple[int, ...]:
    """Comma-separated non-negative integers."""
    try:
        seeds = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers (e.g. 1,2,3)") from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"{text}: seeds must be integers in the allowed range [0, inf)")
    return seeds


def _existing_file(text: str) -> Path:
    """A file that exists (a recording or a parameter file to read)."""
    path = Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text} is not a file" + (" (it is a folder)" if path.is_dir() else
                                                                    " (no such file)"))
    return path


def _fit_fields(text: str) -> tuple[str, ...]:
    """Comma-separated names of fittable PAMParams fields, each once."""
    from pam_gym.identification import FIT_BOUNDS

    names = tuple(part.strip() for part in text.split(",") if part.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"{text!r} names no field; fittable: "
                                         f"{','.join(sorted([*FIT_BOUNDS, 'command_delay']))}")
    fittable = sorted([*FIT_BOUNDS, "command_delay"])
    unknown = [name for name in names if name not in fittable]
    if unknown:
        raise argparse.ArgumentTypeError(f"cannot fit {', '.join(unknown)}; fittable: {','.join(fittable)}")
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"{text} names a field twice")
    return names


def _identify(args: argparse.Namespace) -> int:
    import warnings

    from pam_gym.identification import IdentifiabilityWarning, identify
    from pam_gym.physics.params import PAMParams
    from pam_gym.recording import Recording, RecordingError

    try:
        recordings = [Recording.load(path) for path in args.recordings]
        held_out = [Recording.load(path) for path in args.validate]
        initial = PAMParams.load(args.initial) if args.initial is not None else None
    except (RecordingError, ValueError) as err:  # both name the file
        print(f"pam-gym identify: error: {err}", file=sys.stderr)
        return 2
    start = "the bench preset" if initial is None else str(args.initial)
    samples = sum(r.num_samples * r.num_members for r in recordings)
    print(f"fitting {', '.join(args.fit)} to {len(recordings)} recording(s), {samples} samples, from {start}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IdentifiabilityWarning)  # the table lists them
        try:
            result = identify(recordings, args.fit, initial, segment_seconds=args.segment_seconds,
                              weights={"pressure": 0.0} if args.no_pressure else None,
                              max_iterations=args.iterations, progress=lambda line: print(f"  {line}", flush=True))
        except ValueError as err:
            print(f"pam-gym identify: error: {err}", file=sys.stderr)
            return 2
    print(result.table())
    for path, rec in zip(args.validate, held_out):
        quality = result.nrmse(rec)
        print(f"held-out {path}: position NRMSE {100 * quality['position']:.3f} %, "
              f"pressure NRMSE {100 * quality['pressure']:.3f} %")
    result.params.save(args.output)
    print(f"saved {args.output}")
    plot = args.plot
    if plot is None and not args.no_plot:
        try:
            import matplotlib  # noqa: F401
            plot = args.output.with_suffix(".png")
        except ImportError:
            print("no figure: matplotlib is not installed (pip install matplotlib)")
    if plot is not None and not args.no_plot:
        result.plot(held_out[0] if held_out else recordings[0], plot)
        print(f"saved {plot} (measured against simulated position and pressure, "
              f"{'held-out' if held_out else 'fitting'} recording)")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    import importlib.util

    from pam_gym_cli.sweep import sweep

    if args.address is not None and args.executor != "ray":
        print(f"pam-gym sweep: error: --address {args.address} needs --executor ray", file=sys.stderr)
        return 2
    if args.executor == "ray" and importlib.util.find_spec("ray") is None:
        print('pam-gym sweep: error: --executor ray needs ray: pip install "pam-gym[ray]"', file=sys.stderr)
        return 2
    sweep(variations=args.variations, duration=args.duration, reference=args.reference, seed=args.seed,
          executor=args.executor, address=args.address, workers=args.workers, batch_size=args.batch_size,
          out=args.out, rl=not args.no_rl, plot=not args.no_plot)
    return 0


def _emulator(args: argparse.Namespace) -> int:
    from pam_gym_cli.emulator import run

    return run(port=args.port, seed=args.seed, params_file=args.params, watchdog=args.watchdog,
               no_watchdog=args.no_watchdog, busy_poll=args.busy_poll, realtime_priority=args.realtime_priority)


def _calibrate(args: argparse.Namespace) -> int:
    from pam_gym_cli.hardware import run_calibrate

    if args.backend == "nidaqmx" and args.config is None:
        print("pam-gym calibrate: error: --backend nidaqmx needs --config FILE (the card's channels)", file=sys.stderr)
        return 2
    return run_calibrate(args.backend, args.out, port=args.port, config=args.config)


def _interrupted(args: argparse.Namespace) -> str:
    """The one line that reports a Ctrl-C: with a checkpoint on disk, how to resume."""
    checkpoint = getattr(args, "checkpoint", None)
    if checkpoint is not None and checkpoint.is_file():
        return (f"pam-gym {args.command}: interrupted; {checkpoint} holds the last completed iteration: "
                "run the same command again to resume")
    return f"pam-gym {args.command}: interrupted"


# ----------------------------------------------------------------------------- the parser


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``pam-gym`` and its subcommands (every option with its help and its checked type)."""
    parser = argparse.ArgumentParser(prog="pam-gym", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action=_Version, help="print the version of pam-gym and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", help="the job to run")
    bench = sub.add_parser("bench", help="the main benchmark: PID, PSO-PID, SMC, PID-DNN and the RL agent on one "
                                         "suite (Table 4, Figs. 6-12, robustness, stress); docs/benchmark.md")
    bench.add_argument("--out", type=_output_folder, default="results/bench",
                       help="folder for table.txt, bench.csv, bench.json, report.md and figures/")
    bench.add_argument("--quick", action="store_true", help="14 s scenarios and 2 robustness seeds (smoke run); "
                                                             "with --retune also a tiny PSO budget")
    bench.add_argument("--seed", type=_integer(0, "the seed"), default=0,
                       help="base seed of the scenarios (robustness: seed to seed + 4) and of --retune (>= 0)")
    bench.add_argument("--retune", action="store_true",
                       help="train the PID-DNN's network and PSO-tune every controller afresh (20 particles x 30 "
                            "iterations each, per plant; about 30 min on 2 busy cores) into OUT/tuned")
    bench.add_argument("--ship", action="store_true", help="with --retune: copy the new parameter files into the "
                                                           "package (pam_gym_cli/benchmark/tuned)")
    bench.add_argument("--tuned", type=Path, default=None,
                       help="folder of tuned parameter files to use (default: the shipped ones)")
    bench.add_argument("--no-rl", action="store_true", help="leave the RL agent out")
    bench.add_argument("--no-figures", action="store_true", help="tables only (no matplotlib needed)")
    bench.set_defaults(func=_bench)
    throughput = sub.add_parser("throughput", help="steps per second of the environments against Gymnasium peers "
                                                   "(Pendulum-v1, CartPoleVectorEnv), side by side")
    throughput.add_argument("--output", type=_output_file, default="results/throughput.json",
                            help="JSON file for the table")
    throughput.add_argument("--quick", action="store_true", help="short runs (smoke test)")
    throughput.set_defaults(func=_throughput)
    compare = sub.add_parser("compare", help="PID (hand-tuned, Table 2) and SMC on the paper-style scenarios")
    compare.add_argument("--duration", type=_duration, default=20.0, help="seconds per scenario (>= 0.001)")
    compare.add_argument("--output", type=_output_file, default="results/comparison",
                         help="path stem for the .csv and .json tables")
    compare.set_defaults(func=_compare)
    tune = sub.add_parser("tune", help="PSO-tune the PID by ITAE (the paper's optimal PID)")
    tune.add_argument("--swarm", type=_integer(2, "the swarm size"), default=30, help="particles (>= 2)")
    tune.add_argument("--iterations", type=_integer(1, "the iterations"), default=50,
                      help="PSO iterations after the initial swarm (>= 1)")
    tune.add_argument("--seed", type=_integer(0, "the seed"), default=0, help="seed of the swarm (>= 0)")
    tune.add_argument("--duration", type=_duration, default=20.0, help="seconds per scenario (>= 0.001)")
    tune.add_argument("--output", type=_output_file, default="results/tuned_pid.json",
                      help="JSON file for the tuned gains and their provenance")
    tune.add_argument("--plot", type=_plot_file, default="results/tuning_convergence.png",
                      help="image file for the convergence plot (format from the suffix; needs matplotlib)")
    tune.add_argument("--no-plot", dest="plot", action="store_const", const=None, help="draw no convergence plot")
    tune.add_argument("--checkpoint", type=_output_file, default=None,
                      help="checkpoint file: written every iteration, resumed from when it exists "
                           "(only with the options it was written with)")
    tune.set_defaults(func=_tune)
    analyse = sub.add_parser("analyse", help="static and dynamic limits of a preset and feasibility of the references")
    analyse.add_argument("--preset", choices=("default", "paper", "bench"), default="default",
                         help="plant: PAMParams(), PAMParams.paper() (as printed) or PAMParams.bench() "
                              "(with the real bench's lag, dead band, noise and friction)")
    analyse.set_defaults(func=_analyse)
    record = sub.add_parser("record", help="open-loop excitation recordings (APRBS per seed, and eq. 21) for "
                                           "training the PID-DNN's network")
    record.add_argument("--output-dir", type=_output_folder, default="results/pid_dnn/data",
                        help="folder for the recording files (aprbs_<seed>.npz, eq21.npz)")
    record.add_argument("--preset", choices=("bench", "default", "paper"), default="bench",
                        help="plant preset the excitation drives")
    record.add_argument("--mass", type=_positive("the mass", "kg"), default=5.0, help="load mass [kg] (> 0)")
    record.add_argument("--seeds", type=_seeds, default=(1, 2, 3), help="APRBS seeds, comma-separated (e.g. 1,2,3)")
    record.add_argument("--duration", type=_duration, default=120.0, help="seconds per recording (>= 0.001)")
    record.add_argument("--no-eq21", action="store_true", help="skip the recording of the paper's eq. 21 signal")
    record.add_argument("--hardware", choices=("emulated", "remote", "nidaqmx"), default=None,
                        help="record on a bench through PAMPositionHardware-v0 instead of the simulation: the "
                             "emulated bench (calibrated at start), a `pam-gym emulator` at --port, or a National "
                             "Instruments card (--config); each episode's file also goes to OUTPUT_DIR/episodes/")
    record.add_argument("--calibration", type=_existing_file, default=None,
                        help="bench calibration file from pam-gym calibrate (required for remote and nidaqmx)")
    record.add_argument("--port", type=_integer(1, "the port"), default=5555,
                        help="port of the pam-gym emulator on 127.0.0.1 (--hardware remote)")
    record.add_argument("--config", type=_existing_file, default=None,
                        help="the card's channel configuration file (--hardware nidaqmx)")
    record.add_argument("--dt", type=_positive("the control period", "s"), default=None,
                        help="control period [s] (default 0.001 in simulation, 0.005 on a bench)")
    record.add_argument("--realtime-priority", type=_realtime_priority, default=None,
                        help="on a bench: run each episode at Linux's SCHED_FIFO of this priority (1-99; needs "
                             "root or CAP_SYS_NICE; default: the default scheduling)")
    record.add_argument("--compensate-deadband", action="store_true",
                        help="jump the valve's dead band in the command path (the environments' option)")
    record.set_defaults(func=_record)
    train_dnn = sub.add_parser("train-dnn", help="the PID-DNN pipeline: record, train the network, PSO-tune its "
                                                 "PID and the PSO-PID with the same budget, compare")
    train_dnn.add_argument("--output-dir", type=_output_folder, default="results/pid_dnn",
                           help="folder for recordings, network, gains, checkpoints and figures")
    train_dnn.add_argument("--seed", type=_integer(0, "the seed"), default=0, help="training and PSO seed (>= 0)")
    train_dnn.add_argument("--interval", type=_positive("the network's sampling interval", "s"), default=0.1,
                           help="the network's sampling interval [s], a multiple of the 1 ms control period")
    train_dnn.add_argument("--epochs", type=_integer(1, "the epochs"), default=10_000, help="training epochs (>= 1)")
    train_dnn.add_argument("--swarm", type=_integer(2, "the swarm size"), default=30, help="particles (>= 2)")
    train_dnn.add_argument("--iterations", type=_integer(1, "the iterations"), default=50,
                           help="PSO iterations after the initial swarm (>= 1)")
    train_dnn.add_argument("--duration", type=_duration, default=20.0, help="seconds per tuning scenario (>= 0.001)")
    train_dnn.add_argument("--record-seconds", type=_duration, default=120.0,
                           help="seconds per excitation recording (>= 0.001)")
    train_dnn.add_argument("--ship", action="store_true",
                           help="copy the network and the tuned gains into the package (controllers/pid_dnn/pretrained)")
    train_dnn.add_argument("--no-resume", action="store_true", help="start the PSO stages afresh, ignoring checkpoints")
    train_dnn.add_argument("--no-evaluate", action="store_true", help="skip the final comparison")
    train_dnn.add_argument("--workers", type=_integer(1, "the workers"), default=1,
                           help="processes each PSO swarm is split over (>= 1; the same gains, bit for bit)")
    train_dnn.add_argument("--compensate-deadband", action="store_true",
                           help="every stage with the valve's dead band jumped in the command path (the "
                                "environments' option; the paper's Section 6)")
    train_dnn.set_defaults(func=_train_dnn)
    from pam_gym_cli.rl import add_arguments as rl_arguments
    train_rl = sub.add_parser("train-rl", help="train a stable-baselines3 agent (plain or residual on a PID) with "
                                               "validation through the harness, checkpoints and resume")
    rl_arguments(train_rl, integer=_integer, output_folder=_output_folder)
    train_rl.set_defaults(func=_train_rl)
    ident = sub.add_parser("identify", help="fit plant parameters to recordings (system identification) and "
                                            "write a parameter file")
    ident.add_argument("recordings", nargs="+", type=_existing_file, metavar="RECORDING",
                       help="recording files (.npz) to fit, e.g. from pam-gym record or a bench")
    ident.add_argument("--fit", type=_fit_fields, required=True,
                       help="comma-separated fields to fit, e.g. discharge_coefficient,damping,coulomb_friction,"
                            "valve_time_constant,valve_deadband,mass")
    ident.add_argument("--initial", type=_existing_file, default=None,
                       help="parameter file (JSON, PAMParams.save) to start from and to take the other fields "
                            "from (default: the bench preset)")
    ident.add_argument("--output", type=_output_file, default="results/identified_params.json",
                       help="parameter file (JSON with units) to write the fitted plant to")
    ident.add_argument("--plot", type=_plot_file, default=None,
                       help="figure of measured against simulated position and pressure (default: the output "
                            "path with .png, when matplotlib is installed)")
    ident.add_argument("--no-plot", action="store_true", help="draw no figure")
    ident.add_argument("--validate", nargs="+", type=_existing_file, default=[], metavar="RECORDING",
                       help="held-out recordings: report the fitted plant's NRMSE on them (the figure shows the first)")
    ident.add_argument("--segment-seconds", type=_positive("the segment length", "s"), default=None,
                       help="restart the replay from the measured state every this many seconds [s] "
                            "(default: one free run per recording)")
    ident.add_argument("--no-pressure", action="store_true",
                       help="fit to the position sensor alone (the pressure channel gets weight 0)")
    ident.add_argument("--iterations", type=_integer(1, "the iterations"), default=30,
                       help="most Jacobian evaluations of the least-squares fit (>= 1)")
    ident.set_defaults(func=_identify)
    emulator = sub.add_parser("emulator", help="serve the emulated bench (the plant behind a DAQ's voltages) on "
                                               "127.0.0.1 for the hardware environment, until Ctrl-C or SIGTERM")
    emulator.add_argument("--port", type=_integer(0, "the port"), default=5555,
                          help="TCP port on 127.0.0.1 (0: any free port; the chosen one is printed)")
    emulator.add_argument("--seed", type=_integer(0, "the seed"), default=0, help="seed of the sensor noise (>= 0)")
    emulator.add_argument("--params", type=_existing_file, default=None,
                          help="parameter file (JSON, PAMParams.save) of the plant (default: the bench preset)")
    emulator.add_argument("--watchdog", type=_positive("the watchdog timeout", "s"), default=None,
                          help="device watchdog [s]: go to the safe voltage and lock when no command or kick "
                               "comes for this long (default: pam_gym.hardware.remote.EMULATOR_WATCHDOG, 0.5)")
    emulator.add_argument("--no-watchdog", action="store_true",
                          help="run without the device watchdog: a client that stops leaves the valve where it was")
    emulator.add_argument("--busy-poll", type=_number("the busy poll", "s", 0.0, 1.0), default=None,
                          help="[s] how long a connection polls for its next request before it blocks: keeps a "
                               "core busy while a controller is connected, for timing like a card's (default "
                               "0.02; 0: never poll; 0 with --realtime-priority)")
    emulator.add_argument("--realtime-priority", type=_realtime_priority, default=None,
                          help="serve at Linux's SCHED_FIFO of this priority (1-99; needs root or CAP_SYS_NICE), "
                               "without polling (default: the default scheduling)")
    emulator.set_defaults(func=_emulator)
    calibrate = sub.add_parser("calibrate", help="measure a bench's calibration (sensor zeros and gains, valve "
                                                 "neutral, polarity and dead band) and write it to a file")
    calibrate.add_argument("--backend", choices=("emulated", "remote", "nidaqmx"), default="emulated",
                           help="the DAQ: the emulated bench in process, `pam-gym emulator` over loopback, or an "
                                "NI card")
    calibrate.add_argument("--port", type=_integer(1, "the port"), default=5555,
                           help="port of `pam-gym emulator` on 127.0.0.1 (--backend remote)")
    calibrate.add_argument("--config", type=_existing_file, default=None,
                           help="the card's configuration file (--backend nidaqmx)")
    calibrate.add_argument("--out", type=_output_file, required=True, help="calibration file (JSON) to write")
    calibrate.set_defaults(func=_calibrate)
    sweep = sub.add_parser("sweep", help="Monte-Carlo robustness sweep: the shipped controllers on many plant "
                                         "variations, in process, on local processes or on a Ray cluster")
    sweep.add_argument("--variations", type=_integer(1, "the plant variations"), default=1000,
                       help="plant variations around PAMParams.bench() (>= 1)")
    sweep.add_argument("--duration", type=_duration, default=20.0, help="seconds per run (>= 0.001)")
    sweep.add_argument("--reference", choices=("sine", "trapezoid"), default="sine", help="the reference signal")
    sweep.add_argument("--seed", type=_integer(0, "the seed"), default=0,
                       help="seed of the variations and of their sensor noise (>= 0)")
    sweep.add_argument("--executor", choices=("inprocess", "processes", "ray"), default="processes",
                       help="where the batches run: this process, local worker processes, or Ray")
    sweep.add_argument("--address", default=None,
                       help="Ray cluster address (e.g. ray://head:10001; default: a local Ray instance)")
    sweep.add_argument("--workers", type=_integer(1, "the workers"), default=None,
                       help="worker processes, or CPUs of a local Ray instance (default: all CPUs)")
    sweep.add_argument("--batch-size", type=_integer(1, "the batch size"), default=None,
                       help="variations per batched vector environment (>= 1; default: the variations over "
                            "the workers, at most 500; memory ~0.2 MB per member-second)")
    sweep.add_argument("--out", type=_output_folder, default="results/sweep",
                       help="folder for sweep.csv, sweep.json and sweep_boxplot.png")
    sweep.add_argument("--no-rl", action="store_true", help="leave the shipped RL agent out")
    sweep.add_argument("--no-plot", action="store_true", help="draw no box plot")
    sweep.set_defaults(func=_sweep)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``pam-gym`` with ``argv`` (default: the process's arguments); the exit status."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print(_interrupted(args), file=sys.stderr)
        return INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
