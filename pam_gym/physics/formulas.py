"""The one definition of each formula of the muscle-and-valve model (SI units).

The compiled plant core, :class:`~pam_gym.physics.params.PAMParams`, the
analysis, the sliding-mode controller, the rendering and the emulated bench
all call these functions, so a formula is written once. Each is compiled with
numba so that the plant kernels inline it; called from Python it takes floats
or, where it is plain arithmetic, numpy arrays. ``orifice_flux`` and
``mass_flow`` branch on the pressure ratio, so they take floats;
``orifice_flux_array`` applies the first to arrays.

Geometry (Chou-Hannaford braid of thread length b and n turns, muscle length
L = L0 - x). The braid constants enter as ``b2 = b^2`` and
``k = 1 / (4 pi n^2)`` (:func:`braid_constants`), precomputed once per plant::

    A(L) = (3 L^2 - b^2) k          effective area dV/dx           [m^2]
    V(L) = L (b^2 - L^2) k          volume                         [m^3]
    D(L) = sqrt(b^2 - L^2) / (n pi) diameter                       [m]
    F    = A (P - Patm)             muscle force                   [N]

Orifice (ISO 6358 form, upstream pressure pu, downstream pd, r = pd / pu)::

    r <= Cr:  psi = k_choked pu
    r >  Cr:  psi = k_sub pu sqrt(r^(2/gamma) - r^((gamma+1)/gamma))

with ``k_choked = Cf sqrt(gamma/(R T) (2/(gamma+1))^((gamma+1)/(gamma-1)))``
and ``k_sub = Cf sqrt(2 gamma / (R T (gamma-1)))`` (:func:`orifice_constants`);
mass flow ``|A_v| psi`` [kg/s]. ``docs/model.md`` derives and discusses them.

The valve's dead band and its compensator live with the rest of the valve
command path in :mod:`pam_gym.physics.valve`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["braid_constants", "orifice_constants", "effective_area", "effective_area_slope", "volume",
           "diameter", "muscle_force", "orifice_flux", "orifice_flux_array", "mass_flow"]

# Inlined into the kernels; the same fast-math flags as the plant core so that a formula
# gives the same bits wherever the core calls it.
_formula = numba.njit(cache=True, nogil=True, inline="always", fastmath={"nsz", "arcp", "contract", "reassoc"},
                      error_model="numpy")


def braid_constants(thread_length: float, turns: float) -> tuple[float, float]:
    """(b^2 [m^2], 1 / (4 pi n^2) [-]) of a braid of thread length b [m] and n turns."""
    return thread_length**2, 1.0 / (4.0 * math.pi * turns**2)


def orifice_constants(discharge_coefficient: float, gamma: float, gas_constant: float,
                      temperature: float) -> tuple[float, float]:
    """(k_choked, k_sub) [s/m] of the orifice law for a discharge coefficient Cf,
    the ratio of specific heats gamma, the gas constant R [J/(kg K)] and T [K]."""
    g, rt = gamma, gas_constant * temperature
    k_choked = discharge_coefficient * math.sqrt(g / rt * (2.0 / (g + 1.0)) ** ((g + 1.0) / (g - 1.0)))
    k_sub = discharge_coefficient * math.sqrt(2.0 * g / (rt * (g - 1.0)))
    return k_choked, k_sub


@_formula
def effective_area(length, b2, k):
    """A = dV/dx [m^2] at muscle length ``length`` [m] (float or array)."""
    return (3.0 * length * length - b2) * k


@_formula
def effective_area_slope(length, k):
    """dA/dx [m] at muscle length ``length`` [m] (x = L0 - L, so dA/dx = -dA/dL)."""
    return -6.0 * length * k


@_formula
def volume(length, b2, k):
    """V [m^3] at muscle length ``length`` [m] (float or array)."""
    return length * (b2 - length * length) * k


@_formula
def diameter(length, b2, turns):
    """Outer diameter [m] of the braid at length ``length`` [m] (0 once fully stretched)."""
    return math.sqrt(max(b2 - length * length, 0.0)) / (turns * math.pi)


@_formula
def muscle_force(area, pressure, atmospheric_pressure):
    """F = A (P - Patm) [N] for effective area [m^2] and absolute pressure [Pa]."""
    return area * (pressure - atmospheric_pressure)


@_formula
def orifice_flux(pu, pd, k_choked, k_sub, critical_ratio, inv_gamma):
    """psi [kg/(s m^2)]: mass flux per unit opening from pu to pd [Pa], pu >= pd > 0."""
    r = pd / pu
    if r <= critical_ratio:
        return k_choked * pu
    s = r**inv_gamma  # r^(2/g) - r^((g+1)/g) = s*s - s*r: one pow instead of two
    return k_sub * pu * math.sqrt(max(s * s - s * r, 0.0))


@numba.njit(cache=True, nogil=True)
def orifice_flux_array(pu, pd, k_choked, k_sub, critical_ratio, inv_gamma):
    """:func:`orifice_flux` element by element over equal-shaped 1-D arrays ``pu``, ``pd``."""
    out = np.empty(pu.shape[0])
    for i in range(pu.shape[0]):
        out[i] = orifice_flux(pu[i], pd[i], k_choked, k_sub, critical_ratio, inv_gamma)
    return out


@_formula
def mass_flow(pressure, opening, supply_pressure, atmospheric_pressure, k_choked, k_sub, critical_ratio,
              inv_gamma):
    """Mass flow [kg/s] into the muscle (negative: out) through the signed opening [m^2].

    ``opening > 0`` connects the muscle to the supply, ``< 0`` to the atmosphere.
    When the pressures are the other way round (the muscle dips below Patm while
    venting) the flow reverses physically: upstream and downstream swap."""
    if opening == 0.0:
        return 0.0
    if opening > 0.0:
        pu, pd, sign = supply_pressure, pressure, 1.0
    else:
        pu, pd, sign = pressure, atmospheric_pressure, -1.0
    if pd > pu:
        pu, pd = pd, pu
        sign = -sign
    return sign * abs(opening) * orifice_flux(pu, pd, k_choked, k_sub, critical_ratio, inv_gamma)
