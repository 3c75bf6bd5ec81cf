"""The public face every PAM environment offers: what the harness and the controllers may use.

The simulated scalar env, the native vector env and the hardware env all
implement it, and so may any environment a user writes (a test here runs the
harness on one that implements nothing else). On a wrapped environment the
attributes live on ``env.unwrapped``; :func:`pam_interface` finds them.

Besides Gymnasium's ``reset``, ``step``, ``action_space`` and
``observation_space`` (vector envs: ``single_action_space`` too), a PAM
environment has:

=========================  =====================================================
``dt``                     control period [s]
``episode_steps``          steps from a reset to truncation
``num_members``            muscles stepped together: 1 (scalar env) or N
``stroke``                 upper end stop [m]: a float, or (N,) on a vector env
``valve_limit``            saturation of the applied action [mm^2]: a float, or (N,)
``compensate_deadband``    True when the environment jumps the valve's dead band in its
                           command path (:func:`pam_gym.physics.valve.deadband_jump`, or
                           the calibration's volts on a bench): a controller that inverts
                           the dead band itself, or was tuned on one valve, reads it in ``attach``
``observation_layout``     :class:`~pam_gym.task.ObservationLayout` (names, units, scales)
``observation_names``      ``observation_layout.names``
``has_true_state``         True when ``info`` reports the true state (simulation),
                           False when it reports measurements (hardware)
``current_references()``   the :class:`~pam_gym.signals.references.Reference` of
                           each member in the current episode (a tuple of N)
``describe()``             JSON-serialisable description for recordings (plant
                           parameters or bench calibration, options, source)
=========================  =====================================================

and ``info`` (after ``reset`` and every ``step``) holds :data:`INFO_KEYS`: ``x``
[m], ``v`` [m/s], ``p`` [Pa abs], ``reference`` [m], ``action_applied`` [mm^2],
``t`` [s] and ``disturbance`` [N] (the external force the environment applied to the mass over
the period just stepped, positive lifting; 0.0 on a bench, which applies none): floats on a
scalar env, (N,) arrays on a vector env.

A policy works in mm^2 of valve opening. Where a wrapper changes the action
space (``RescaleAction`` to [-1, 1] for an agent), :func:`action_map` gives the
linear map from mm^2 to what the outermost environment expects, or refuses a
wrapper whose change it cannot see through.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces
from gymnasium.wrappers import ClipAction, RescaleAction
from gymnasium.wrappers.vector import ClipAction as VectorClipAction
from gymnasium.wrappers.vector import RescaleAction as VectorRescaleAction

from pam_gym.task import ObservationLayout

__all__ = ["PAMEnvironment", "INFO_KEYS", "INTERFACE_ATTRIBUTES", "pam_interface", "ActionMap", "action_map"]

INFO_KEYS = ("x", "v", "p", "reference", "action_applied", "t", "disturbance")
INTERFACE_ATTRIBUTES = ("dt", "episode_steps", "num_members", "stroke", "valve_limit", "compensate_deadband",
                        "observation_layout", "observation_names", "has_true_state", "current_references",
                        "describe")


@runtime_checkable
class PAMEnvironment(Protocol):
    """Structural type of the interface above (``isinstance`` checks the names only)."""

    dt: float
    episode_steps: int
    num_members: int
    stroke: float | np.ndarray
    valve_limit: float | np.ndarray
    compensate_deadband: bool
    observation_layout: ObservationLayout
    observation_names: tuple[str, ...]
    has_true_state: bool

    def current_references(self) -> tuple[Any, ...]: ...

    def describe(self) -> dict[str, Any]: ...


def pam_interface(env: Any) -> PAMEnvironment:
    """The object that carries the PAM interface of ``env`` (``env.unwrapped`` if wrapped).

    Raises ``TypeError`` naming the missing attributes when ``env`` is not a PAM environment."""
    base = getattr(env, "unwrapped", env)
    missing = [name for name in INTERFACE_ATTRIBUTES if not hasattr(base, name)]
    if missing:
        raise TypeError(f"{type(base).__name__} is not a PAM environment: it lacks {missing} "
                        "(see pam_gym.envs.interface for what a PAM environment offers)")
    return base


class ActionMap:
    """``outer = scale * opening_mm2 + offset``: from a policy's mm^2 to the outermost action space."""

    def __init__(self, scale: float = 1.0, offset: float = 0.0) -> None:
        self.scale, self.offset = float(scale), float(offset)

    @property
    def identity(self) -> bool:
        return self.scale == 1.0 and self.offset == 0.0

    def to_outer(self, opening_mm2: np.ndarray) -> np.ndarray:
        return opening_mm2 * self.scale + self.offset

    def to_mm2(self, outer: np.ndarray) -> np.ndarray:
        return (np.asarray(outer, dtype=np.float64) - self.offset) / self.scale

    def __repr__(self) -> str:
        return f"ActionMap(scale={self.scale!r}, offset={self.offset!r})"


def _box(env: Any) -> spaces.Space:
    return getattr(env, "single_action_space", None) or env.action_space


def _same_box(a: spaces.Space, b: spaces.Space) -> bool:
    return (isinstance(a, spaces.Box) and isinstance(b, spaces.Box) and a.shape == b.shape
            and np.array_equal(a.low, b.low) and np.array_equal(a.high, b.high))


def action_map(env: Any) -> ActionMap:
    """The map from mm^2 of valve opening to the action space of ``env`` as wrapped.

    Wrappers that keep the action space pass; ``RescaleAction`` (scalar or vector)
    composes a linear map; ``ClipAction`` clips to the inner bounds and passes. Any
    other wrapper that changes the action space raises ``TypeError`` naming it: the
    policy cannot know what its mm^2 would become."""
    chain = []
    layer = env
    base = getattr(env, "unwrapped", env)
    while layer is not base and hasattr(layer, "env"):
        chain.append(layer)
        layer = layer.env
    mapping = ActionMap()
    for wrapper in reversed(chain):  # from the innermost wrapper outwards
        inner, outer = _box(wrapper.env), _box(wrapper)
        if _same_box(inner, outer) or isinstance(wrapper, (ClipAction, VectorClipAction)):
            continue
        if isinstance(wrapper, (RescaleAction, VectorRescaleAction)) and inner.shape == outer.shape == (1,):
            lo, hi = float(inner.low[0]), float(inner.high[0])
            new_lo, new_hi = float(outer.low[0]), float(outer.high[0])
            gain = (new_hi - new_lo) / (hi - lo)
            mapping = ActionMap(mapping.scale * gain, (mapping.offset - lo) * gain + new_lo)
            continue
        raise TypeError(f"{type(wrapper).__name__} changes the action space from {inner} to {outer}; a policy "
                        "that outputs mm^2 of valve opening can run only through wrappers that keep it, "
                        "RescaleAction or ClipAction")
    return mapping
