"""Tondu & Lopez ideal fluidic artificial muscle (seed eq. 6-11, MODEL.md section 2).

Contraction ``x`` [m] (positive when the FAM shortens), strain ``eps = x / l0``.
Every function works on floats, numpy arrays and CasADi expressions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca

#: The magic angle [rad], arctan(sqrt(2)) = 54.7356 deg: no force at rest at or above it.
MAGIC_ANGLE = math.atan(math.sqrt(2.0))


@dataclass(frozen=True)
class TonduLopezFAM:
    """One FAM: ``braid_angle`` alpha0 [rad], ``radius`` r0 [m], ``length`` l0 [m],
    ``dead_volume`` [m^3] (hose and port volume, compressed but not displaced)."""

    braid_angle: float
    radius: float
    length: float
    dead_volume: float = 0.0

    @property
    def a(self) -> float:
        """Geometric parameter a = 3 / tan^2(alpha0) [-] (seed eq. 7)."""
        return 3.0 / math.tan(self.braid_angle) ** 2

    @property
    def b(self) -> float:
        """Geometric parameter b = 1 / sin^2(alpha0) [-] (seed eq. 8)."""
        return 1.0 / math.sin(self.braid_angle) ** 2

    @property
    def area(self) -> float:
        """Cross-section pi r0^2 [m^2]."""
        return math.pi * self.radius**2

    @property
    def max_strain(self) -> float:
        """Strain at which the force vanishes, 1 - 1/(sqrt(3) cos alpha0) [-]."""
        return 1.0 - 1.0 / (math.sqrt(3.0) * math.cos(self.braid_angle))

    @property
    def min_strain(self) -> float:
        """The most a FAM stretches, 1 - 1/cos alpha0 [-] (negative): there its braid's fibres
        lie straight along the axis and the volume is 0 (-19.2 % at 33 deg, -6.4 % at 20 deg);
        further, the fibres themselves would have to stretch."""
        return 1.0 - 1.0 / math.cos(self.braid_angle)

    def volume(self, eps):
        """Bladder volume V(eps) [m^3] (seed eq. 6), pi r0^2 l0 at eps = 0."""
        r = 1.0 - eps
        return self.area * self.length * (self.b * r - self.a / 3.0 * r**3)

    def volume_gradient(self, eps):
        """dV/dx [m^2] = pi r0^2 [a (1-eps)^2 - b] (seed eq. 13 with its pi r0^2 restored)."""
        return self.area * (self.a * (1.0 - eps) ** 2 - self.b)

    def force(self, pressure, eps):
        """Axial force [N] at gauge pressure [Pa]: F = P dV/dx (virtual work, seed eq. 9-11)."""
        return pressure * self.volume_gradient(eps)


def contraction_range(fams) -> tuple[float, float]:
    """The physical range of a bundle's common contraction [m]: from the stretch limit of the
    most restrictive FAM (its fibres straight, volume 0) to the zero-force contraction of the
    most restrictive one (past it a FAM would push)."""
    return (max(f.length * f.min_strain for f in fams), min(f.length * f.max_strain for f in fams))


# Jenkins et al. free-strain fit (seed eq. 14), P in Pa.
FREE_STRAIN_COEFFS = (1.242e-18, -2.167e-12, 1.342e-6, -0.0377)
#: Upper end of the pressure range the free-strain fit was made for [Pa].
FREE_STRAIN_MAX_PRESSURE = 0.7e6


def free_strain_polynomial(pressure):
    """The fit eps_free(P) itself [-], without the clamp at zero."""
    c3, c2, c1, c0 = FREE_STRAIN_COEFFS
    return ((c3 * pressure + c2) * pressure + c1) * pressure + c0


def free_strain(pressure):
    """Free (unloaded) strain [-] at pressure [Pa]: the fit, and 0 below its root (~29.5 kPa)."""
    return ca.fmax(free_strain_polynomial(pressure), 0.0)


def free_strain_slope(pressure):
    """d eps_free / dP [1/Pa]: the fit's slope, 0 where the strain is clamped at 0."""
    c3, c2, c1, _ = FREE_STRAIN_COEFFS
    slope = (3.0 * c3 * pressure + 2.0 * c2) * pressure + c1
    return ca.if_else(free_strain_polynomial(pressure) > 0.0, slope, 0.0)
