"""The evaluation harness, its metrics and result tables.

* :mod:`pam_gym.evaluation.harness`: :func:`evaluate` and :func:`run_scenarios`.
* :mod:`pam_gym.evaluation.metrics`: ITAE, ISE, IAE and the other tracking metrics.
* :mod:`pam_gym.evaluation.tables`: :class:`ResultsTable`.
* :mod:`pam_gym.evaluation.sweep`: :class:`PlantVariations`, :func:`run_sweep` (Monte-Carlo robustness sweeps).
* :mod:`pam_gym.evaluation.executors`: where the jobs of a sweep or a swarm run (in process, local
  processes; :mod:`pam_gym.evaluation.ray_executor` for Ray).
"""

from pam_gym.evaluation.harness import EvaluationResult, Scenario, evaluate, run_scenarios
from pam_gym.evaluation.tables import ResultsTable
from pam_gym.evaluation.executors import Executor, InProcessExecutor, ProcessExecutor, make_executor
from pam_gym.evaluation.sweep import PlantVariations, SweepResult, run_sweep

__all__ = ["EvaluationResult", "ResultsTable", "Scenario", "evaluate", "run_scenarios",
           "Executor", "InProcessExecutor", "ProcessExecutor", "make_executor", "PlantVariations", "SweepResult",
           "run_sweep"]
