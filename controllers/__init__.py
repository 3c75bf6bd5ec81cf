"""Controllers as policies with stable-baselines3's ``predict`` convention.

Every controller maps observations of ``PAMPosition-v0`` ((8,) or (N, 8)) to
valve openings in mm^2 ((1,) or (N, 1)) and runs unchanged on the scalar, the
vector and the hardware environments, through ``pam_gym.evaluation``.
"""

import logging

from controllers.base import Policy
from controllers.pid import HAND_TUNED_GAINS, PID, TABLE2_GAINS
from controllers.smc import SMC
from controllers.pid_dnn import PIDDNN
from controllers.rl import RLAgent  # stable-baselines3 and torch load only with a model

# silent unless the application configures logging (pam-gym's --verbose / --quiet)
logging.getLogger(__name__).addHandler(logging.NullHandler())

__all__ = ["Policy", "PID", "PIDDNN", "RLAgent", "SMC", "TABLE2_GAINS", "HAND_TUNED_GAINS"]
