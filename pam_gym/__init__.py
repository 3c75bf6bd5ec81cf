"""pam-gym: position control of pneumatic artificial muscles as Gymnasium environments.

``import pam_gym`` registers ``PAMPosition-v0`` (scalar, with a native vector
entry point for ``gym.make_vec(..., vectorization_mode="vector_entry_point")``).

Layers, each importing only those before it:

* :mod:`pam_gym.physics`: parameters, formulas, the compiled plant core, limits;
* :mod:`pam_gym.signals`: references, valve excitations and load disturbances;
* :mod:`pam_gym.task`: what both environments are (spaces, observation, reward, the loop's
  :class:`~pam_gym.task.Sensing`, argument rules);
* :mod:`pam_gym.simulation`: the simulated bench behind the environments;
* :mod:`pam_gym.envs`: the PAM environment interface, the environments;
* :mod:`pam_gym.recording` and :mod:`pam_gym.evaluation`: the episode format, the
  harness, the metrics and result tables.

The controllers (package ``controllers``) and the command line (``pam_gym_cli``)
build on this package; it never imports them.
"""

import logging

from gymnasium.envs.registration import register, registry

from pam_gym.envs import PAMPositionEnv, PAMPositionVectorEnv
from pam_gym.physics.params import PAMParams
from pam_gym.recording import Recording
from pam_gym.task import Sensing
from pam_gym.version import __version__

# silent unless the application configures logging (pam-gym's --verbose / --quiet)
logging.getLogger(__name__).addHandler(logging.NullHandler())

__all__ = ["PAMParams", "PAMPositionEnv", "PAMPositionVectorEnv", "Recording", "Sensing", "__version__"]

if "PAMPosition-v0" not in registry:
    register(
        id="PAMPosition-v0",
        entry_point="pam_gym.envs.pam_position:PAMPositionEnv",
        vector_entry_point="pam_gym.envs.pam_position:PAMPositionVectorEnv",
    )
if "PAMPositionHardware-v0" not in registry:  # the same task on a bench, through a DAQ backend
    register(id="PAMPositionHardware-v0", entry_point="pam_gym.envs.pam_hardware:PAMPositionHardwareEnv")
