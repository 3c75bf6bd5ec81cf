"""The evaluation harness, its metrics and result tables.

* :mod:`pam_gym.evaluation.harness`: :func:`evaluate` and :func:`run_scenarios`.
* :mod:`pam_gym.evaluation.metrics`: ITAE, ISE, IAE and the other tracking metrics.
* :mod:`pam_gym.evaluation.tables`: :class:`ResultsTable`.
"""

from pam_gym.evaluation.harness import EvaluationResult, Scenario, evaluate, run_scenarios
from pam_gym.evaluation.tables import ResultsTable

__all__ = ["EvaluationResult", "ResultsTable", "Scenario", "evaluate", "run_scenarios"]
