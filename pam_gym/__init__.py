"""pam-gym: position control of pneumatic artificial muscles as Gymnasium environments.

``import pam_gym`` registers ``PAMPosition-v0`` (scalar, with a native vector
entry point for ``gym.make_vec(..., vectorization_mode="vector_entry_point")``).
"""

from gymnasium.envs.registration import register, registry

from pam_gym.envs import PAMPositionEnv, PAMPositionVectorEnv
from pam_gym.physics.params import PAMParams

__all__ = ["PAMParams", "PAMPositionEnv", "PAMPositionVectorEnv"]
__version__ = "0.1.0"

if "PAMPosition-v0" not in registry:
    register(
        id="PAMPosition-v0",
        entry_point="pam_gym.envs.pam_position:PAMPositionEnv",
        vector_entry_point="pam_gym.envs.pam_position:PAMPositionVectorEnv",
    )
