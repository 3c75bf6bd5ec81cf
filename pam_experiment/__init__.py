"""``pam-gym bench``: the controller comparison of the paper's Table 4 and Figs. 9-14, on one suite.

* :mod:`~pam_experiment.suite`: the plants, the signals (checked for
  feasibility), the scenarios (main, robustness, stress) and the policies;
* :mod:`~pam_experiment.tuning`: the fair tuning (one PSO budget and one
  cost for every tunable controller, on the plant it is judged on) and the
  shipped tuned parameters in ``tuned/``;
* :mod:`~pam_experiment.runner`: runs every policy through the harness,
  with a progress bar;
* :mod:`~pam_experiment.results`: the terminal table, CSV, JSON, the
  robustness statistics and the test of the paper's ordering;
* :mod:`~pam_experiment.report`: the figures and ``report.md``.

``docs/benchmark.md`` describes what it runs and how to read it.
"""

import logging

# silent unless the application configures logging (pam-gym's --verbose / --quiet)
logging.getLogger(__name__).addHandler(logging.NullHandler())

__all__ = ["BenchmarkRun", "run_benchmark"]


def __getattr__(name: str):
    # the runner on first use: the tuning and the suite import without the tables and figures
    if name in __all__:
        from pam_experiment import runner

        return getattr(runner, name)
    raise AttributeError(f"module 'pam_experiment' has no attribute {name!r}")
