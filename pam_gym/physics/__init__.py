"""The physics of the muscle-and-valve plant: parameters, formulas, the compiled core, limits.

* :mod:`pam_gym.physics.params`: :class:`PAMParams` and its presets.
* :mod:`pam_gym.physics.formulas`: the one definition of each formula (effective
  area, volume, force, orifice flow) that every other module calls.
* :mod:`pam_gym.physics.plant`: N plants advanced at once by compiled RK4.
* :mod:`pam_gym.physics.analysis`: static and dynamic limits, feasibility.

The model is described in ``docs/model.md``.
"""

from pam_gym.physics.params import PAMParams

__all__ = ["PAMParams"]
