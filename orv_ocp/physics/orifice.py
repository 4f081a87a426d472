"""The orifice laws, defined once for every port, crossflow path and energy book: the seed's law
for a liquid (seed eq. 1-4) and ISO 6358 for air (MODEL.md 8)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np


def flow_coefficient(rated_flow: float, rated_pressure_drop: float, max_opening: float) -> float:
    """Valve flow coefficient ``c_v`` [m^3/s / (m sqrt(Pa))] (seed eq. 2).

    ``c_v = Q_N / sqrt(dp_N / 2) / x_max``: ``rated_flow`` Q_N [m^3/s] at
    ``rated_pressure_drop`` dp_N [Pa] across the whole valve (both lands, so dp_N/2 per land),
    ``max_opening`` x_max [m].
    """
    return rated_flow / math.sqrt(rated_pressure_drop / 2.0) / max_opening


def root_drop(dp, dp_reg):
    """phi(dp) [sqrt(Pa)]: the regularised ``sqrt(|dp|) sgn(dp)``, ``dp / (dp^2 + dp_reg^2)^(1/4)``.

    Equal to ``sqrt(|dp|) sgn(dp)`` for ``|dp| >> dp_reg`` [Pa], with a finite slope at dp = 0
    so that integrators and IPOPT can use it. Works on floats, numpy arrays and CasADi
    expressions. The fourth root is written as two square roots: the same value, and in
    generated C two ``sqrt`` where ``pow`` took nearly half of the MPC step."""
    return dp / _sqrt(_sqrt(dp * dp + dp_reg * dp_reg))


def _sqrt(value):
    """sqrt for CasADi expressions, floats and numpy arrays alike."""
    return ca.sqrt(value) if isinstance(value, (ca.SX, ca.MX, ca.DM)) else np.sqrt(value)


def orifice_flow(c_v, opening, dp, dp_reg):
    """Flow [m^3/s] through an opening [m] under a drop dp [Pa] (positive dp, positive flow):
    ``c_v x phi(dp)`` (:func:`root_drop`). Simulation and optimisation use this same law."""
    return c_v * opening * root_drop(dp, dp_reg)


# -- orifice laws: how a port of a given conductance passes a fluid between two pressures ----
# A law has ``flow(conductance, p_from, p_to)`` (positive from ``p_from`` to ``p_to``, gauge
# pressures [Pa]), ``potential(p)`` (the exergy a unit of its flow carries at p: an orifice from
# p_u to p_d destroys flow * (potential(p_u) - potential(p_d))), ``standard_volume_flow(flow)``
# (a volume flow [m^3/s], for reports), ``series_calibrated`` (whether a
# supply chamber's land and supply port are rated in series, MODEL.md 7.2) and ``parameters``.


@dataclass(frozen=True)
class LiquidOrifice:
    """The seed's law for a liquid (seed eq. 1): ``conductance`` = c_v x [m^3/s/sqrt(Pa)],
    flow ``c_v x phi(p_from - p_to)`` [m^3/s] with ``regularisation_pressure`` dp_r [Pa]."""

    regularisation_pressure: float
    series_calibrated = True
    flow_unit = "m^3/s"

    def flow(self, conductance, p_from, p_to):
        return conductance * root_drop(p_from - p_to, self.regularisation_pressure)

    def potential(self, pressure):
        """A liquid's exergy per volume is its pressure [J/m^3 = Pa]."""
        return pressure

    def standard_volume_flow(self, flow):
        """A flow as a volume flow [m^3/s]: a liquid's is one already."""
        return flow

    def flow_scale(self, conductance, p_from, p_to) -> float:
        """Typical size of a flow [m^3/s] through ``conductance`` between the pressures."""
        return conductance * math.sqrt(max(p_from - p_to, 1.0))

    @property
    def parameters(self) -> dict[str, tuple[float, str]]:
        return {"regularisation_pressure": (self.regularisation_pressure, "Pa")}


#: ISO 8778 reference conditions of ISO 6358 conductances: density [kg/m^3], temperature [K].
ISO_REFERENCE_DENSITY = 1.185
ISO_REFERENCE_TEMPERATURE = 293.15
#: Pressure ratio above which psi follows the C1 laminar branch (MODEL.md 8).
LAMINAR_RATIO = 0.999


def iso6358_psi(r, critical_ratio: float, laminar_ratio: float = LAMINAR_RATIO):
    """ISO 6358 flow function psi(r) [-] of the pressure ratio r = p_d / p_u (absolute) in
    [0, 1]: 1 when choked (r <= b), ``sqrt(1 - ((r - b)/(1 - b))^2)`` when subsonic, and
    above ``laminar_ratio`` r_l the laminar branch ``alpha (1 - r) + beta (1 - r)^2`` that
    matches psi and psi' at r_l and vanishes at r = 1 (C1 throughout)."""
    b, x_l = critical_ratio, 1.0 - laminar_ratio
    y_l = (laminar_ratio - b) / (1.0 - b)
    psi_l = math.sqrt(1.0 - y_l * y_l)
    slope_l = y_l / ((1.0 - b) * psi_l)          # d psi / d(1 - r) at r_l
    beta = (slope_l - psi_l / x_l) / x_l
    alpha = 2.0 * psi_l / x_l - slope_l
    x = 1.0 - r
    r_sub = ca.fmin(ca.fmax(r, b), laminar_ratio)  # choked below b: psi = 1
    y = (r_sub - b) / (1.0 - b)
    return ca.if_else(r > laminar_ratio, alpha * x + beta * x * x, ca.sqrt(1.0 - y * y))


@dataclass(frozen=True)
class PneumaticOrifice:
    """ISO 6358 for air (MODEL.md 8): ``conductance`` C [m^3/(s Pa)], ``critical_pressure_ratio``
    b in (0, 1); mass flow ``G = C rho_ref p_u sqrt(T_ref / T) psi(p_d / p_u)`` [kg/s] from the
    upstream to the downstream absolute pressure, reverse flow by symmetry. ``air``: the
    :class:`~orv_ocp.physics.fluids.Air` (temperature, atmosphere, exergy)."""

    air: object
    critical_pressure_ratio: float
    series_calibrated = False
    flow_unit = "kg/s"

    def __post_init__(self):
        if not 0.0 < self.critical_pressure_ratio < 1.0:
            raise ValueError(f"critical_pressure_ratio must be in (0, 1) "
                             f"(got {self.critical_pressure_ratio!r})")

    @property
    def density_factor(self) -> float:
        """rho_ref sqrt(T_ref / T) [kg/m^3]."""
        return ISO_REFERENCE_DENSITY * math.sqrt(ISO_REFERENCE_TEMPERATURE / self.air.temperature)

    def flow(self, conductance, p_from, p_to):
        pf, pt = self.air.absolute(p_from), self.air.absolute(p_to)
        b = self.critical_pressure_ratio
        # each direction its own expression: written with fmax/fmin of the two pressures, the
        # flow's derivative vanished at zero drop (their tie), so a valve with every land closed
        # (no clearance) had a singular chamber equation and IDAS could not start
        forward, backward = pf * iso6358_psi(pt / pf, b), pt * iso6358_psi(pf / pt, b)
        return conductance * self.density_factor * ca.if_else(pf >= pt, forward, -backward)

    def potential(self, pressure):
        return self.air.potential(pressure)

    def standard_volume_flow(self, flow):
        """A mass flow [kg/s] as a volume flow at ISO 8778's reference conditions [m^3/s]
        ("standard", ANR: what a data sheet's nominal flow in l/min means)."""
        return flow / ISO_REFERENCE_DENSITY

    def flow_scale(self, conductance, p_from, p_to) -> float:
        """The choked mass flow [kg/s] from ``p_from``: the typical size of a flow."""
        return conductance * self.density_factor * float(self.air.absolute(max(p_from, p_to)))

    @property
    def parameters(self) -> dict[str, tuple[float, str]]:
        return {"critical_pressure_ratio": (self.critical_pressure_ratio, "1")}
