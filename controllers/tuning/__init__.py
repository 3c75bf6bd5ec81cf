"""Controller tuning by particle swarm: the optimiser, its checkpoints and the tuning problems.

* :mod:`~controllers.tuning.pso`: the particle swarm (:func:`minimize`), its results,
  history and progress callback; batched, bounded, reproducible;
* :mod:`~controllers.tuning.swarm`: the validated options and the swarm's state;
* :mod:`~controllers.tuning.checkpoint`: the checkpoint file a run resumes from, bit for bit;
* :mod:`~controllers.tuning.problem`: a controller's parameters judged on the harness
  (:class:`TuningProblem`, its batched cost, :func:`tune`, the tuned-parameters file);
* :mod:`~controllers.tuning.presets`: the PSO-PID and the PID-DNN's gains on one footing;
* :mod:`~controllers.tuning.plot`: the convergence plot (matplotlib, imported on use).
"""

from controllers.tuning.checkpoint import CheckpointError
from controllers.tuning.plot import plot_convergence
from controllers.tuning.presets import (COST_WEIGHTS, PID_BOUNDS, bench_scenarios, default_scenarios,
                                        fair_pid_problem, pid_problem, piddnn_problem, tune_pid)
from controllers.tuning.problem import (SwarmCost, TuningProblem, TuningResult, load_tuned, particle_metrics,
                                        save_tuned, tune)
from controllers.tuning.pso import (C_CONSTRICTION, CONSTRICTION, W_CONSTRICTION, SwarmProgress, PSOHistory,
                                    PSOResult, PSOState, minimize)

__all__ = ["minimize", "PSOResult", "PSOHistory", "PSOState", "SwarmProgress", "W_CONSTRICTION", "C_CONSTRICTION",
           "CONSTRICTION", "CheckpointError", "plot_convergence",
           "TuningProblem", "SwarmCost", "TuningResult", "tune", "particle_metrics", "save_tuned", "load_tuned",
           "default_scenarios", "bench_scenarios", "pid_problem", "tune_pid", "piddnn_problem", "fair_pid_problem",
           "COST_WEIGHTS", "PID_BOUNDS"]
