"""stable-baselines3 agents (SAC, TD3, PPO; plain or residual on a PID) as PAM policies.

* :mod:`~controllers.rl.config`: the training setup (control period, plants,
  references, hyper-parameters, the validation set), as data;
* :mod:`~controllers.rl.residual`: the residual formula and its training wrapper;
* :mod:`~controllers.rl.agent`: :class:`RLAgent` (raw observation in, mm^2 out),
  agent folders, :func:`pretrained`;
* :mod:`~controllers.rl.training`: :func:`~controllers.rl.training.train`, what
  ``pam-gym train-rl`` runs.

Importing this package does not import stable-baselines3 or torch; loading a
model does.
"""

from controllers.rl.agent import PRETRAINED_DIR, ObservationNormaliser, RLAgent, load_agent, pretrained, save_agent
from controllers.rl.config import ALGORITHMS, CONTROL_PERIOD

__all__ = ["RLAgent", "ObservationNormaliser", "load_agent", "save_agent", "pretrained", "PRETRAINED_DIR",
           "ALGORITHMS", "CONTROL_PERIOD"]
