"""System identification: fit ``PAMParams`` fields to recordings by output-error least squares.

:func:`identify` takes one or more :class:`pam_gym.recording.Recording` (an open-loop excitation
such as the APRBS, or closed-loop episodes; simulated or measured on a bench), replays their valve
commands through candidate plants and estimates the fields named in ``fit``, holding every other
field at ``initial``. The parts:

* :mod:`~pam_gym.identification.data`: the recordings checked and read as tracks and segments (the
  command that reached the valve, the measured start states, the noise that weights them);
* :mod:`~pam_gym.identification.replay`: the batched replay of candidate plants, :func:`replay`;
* :mod:`~pam_gym.identification.fields`, :mod:`~pam_gym.identification.fit` and
  :mod:`~pam_gym.identification.delay`: what can be fitted, the least-squares fit with its
  uncertainty and identifiability (the method), and the command delay's profile;
* :mod:`~pam_gym.identification.result`: :class:`IdentificationResult`, its table and its figure.
"""

from pam_gym.identification.data import (DEFAULT_DELAY_PERIODS, DEFAULT_POSITION_NOISE, DEFAULT_PRESSURE_NOISE,
                                         check_finite)
from pam_gym.identification.fields import FIT_BOUNDS, FIT_SCALES
from pam_gym.identification.fit import identify
from pam_gym.identification.replay import Prediction, nrmse, replay
from pam_gym.identification.result import IdentifiabilityError, IdentifiabilityWarning, IdentificationResult

__all__ = ["identify", "IdentificationResult", "Prediction", "IdentifiabilityWarning", "IdentifiabilityError",
           "FIT_BOUNDS", "FIT_SCALES", "DEFAULT_POSITION_NOISE", "DEFAULT_PRESSURE_NOISE", "DEFAULT_DELAY_PERIODS",
           "replay", "nrmse", "check_finite"]
