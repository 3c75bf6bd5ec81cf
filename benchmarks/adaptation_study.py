"""Does the PID-DNN's online adaptation (eqs. 18-19, feedback-error learning) help?

PSO tunes kp, ki, kd and the learning rate eta together around the shipped network, with the
budget, scenarios and cost of the shipped gains; the comparison then judges the fixed and the
adaptive PID-DNN side by side on the evaluation references at 3, 5, 7 kg.

    python benchmarks/adaptation_study.py             # 30 particles x 50 iterations, 48 s per reference
    python benchmarks/adaptation_study.py --quick     # 4 x 1 on 0.5 s, judged on 12.5 s
"""

from __future__ import annotations

import argparse
from pathlib import Path

from controllers.pid_dnn import PIDDNN, PRETRAINED_DIR
from controllers.pid_dnn.pipeline import RESULTS, compare, tune


def adaptation_study(network: str | Path | None = None, output: str | Path = RESULTS / "adaptation", *,
                     swarm_size: int = 30, iterations: int = 50, seed: int = 0, duration: float = 20.0,
                     judge_seconds: float = 48.0):
    """Does online adaptation (eqs. 18-19, feedback-error learning) help? PSO tunes kp, ki, kd
    and eta together around ``network`` (default: the shipped one) with the budget, scenarios
    and cost of the shipped gains; :func:`controllers.pid_dnn.pipeline.compare` then judges the fixed and the adaptive
    PID-DNN side by side (``judge_seconds`` per reference). Writes ``output/gains_eta.json`` and
    ``output/summary.json``; returns ``(result, rows)``.
    """
    network = Path(network) if network is not None else PRETRAINED_DIR / "default.json"
    output = Path(output)
    result = tune(network, output / "gains_eta.json", swarm_size=swarm_size, iterations=iterations, seed=seed,
                  duration=duration, tune_eta=True)
    shipped = PIDDNN.pretrained()
    adaptive = PIDDNN(shipped.network, **result.parameters)
    rows, _ = compare({"PID-DNN": shipped, "PID-DNN + eta": adaptive}, output, duration=judge_seconds)
    return result, rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help="4 particles x 1 iteration on 0.5 s scenarios, judged on 12.5 s (a smoke run)")
    parser.add_argument("--output", type=Path, default=RESULTS / "adaptation",
                        help="folder for gains_eta.json, summary.json and the comparison's tables")
    args = parser.parse_args(argv)
    if args.quick:
        adaptation_study(output=args.output, swarm_size=4, iterations=1, duration=0.5, judge_seconds=12.5)
    else:
        adaptation_study(output=args.output)


if __name__ == "__main__":
    main()
