"""Gymnasium environments: the simulated muscle (scalar and native vector)."""

from pam_gym.envs.pam_position import PAMPositionEnv, PAMPositionVectorEnv

__all__ = ["PAMPositionEnv", "PAMPositionVectorEnv"]
