"""How spool positions become port openings and flows: the ORV and the MVS.

The two systems share the orifice law and the opening clamp; they differ only in geometry
(MODEL.md section 1). Openings [m], spool positions [m], pressures [Pa], flows [m^3/s].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import casadi as ca

from .orifice import orifice_flow


def smooth_ramp(z, smoothing: float):
    """max(z, 0), rounded over [0, smoothing] [m] by a parabola: exactly 0 for z <= 0 (a closed
    port does not leak), z - smoothing/2 beyond, continuously differentiable."""
    if smoothing <= 0.0:
        return ca.fmax(z, 0.0)
    return ca.if_else(z <= 0.0, 0.0,
                      ca.if_else(z < smoothing, z * z / (2.0 * smoothing), z - 0.5 * smoothing))


def clamp_opening(z, width: float, smoothing: float = 0.0):
    """Port opening [m]: ``clamp(z, 0, width)`` for a spool overlap ``z`` [m]; with
    ``smoothing`` > 0 [m] its two corners are rounded (C1) for NLPs, still exactly 0 when closed
    and exactly ``width`` when fully open."""
    if smoothing <= 0.0:
        return ca.fmin(ca.fmax(z, 0.0), width)
    return smooth_ramp(z, smoothing) - smooth_ramp(z - width, smoothing)


def crossflow_gate(opening, kind: str, width: float):
    """1 where a port is open to supply, 0 where it is closed.

    ``kind = "exact"``: the seed's discontinuous gate ``opening > 0``.
    ``kind = "smooth"``: ``tanh(opening / width)``, ``width`` [m] > 0; converges pointwise
    to the exact gate as the width goes to 0 (for NLPs, which need derivatives).
    """
    if kind == "exact":
        return ca.if_else(opening > 0.0, 1.0, 0.0)
    return ca.tanh(opening / width)


@dataclass(frozen=True)
class Ports:
    """What every valve shares: flow coefficient ``c_v`` [m^3/s/(m sqrt(Pa))], ``port_width``
    w [m], ``lap`` [m] >= 0 (overlap: a deadband of ``lap`` around each switch point) and the
    orifice law's ``regularisation_pressure`` dp_r [Pa]; ``opening_smoothing`` [m] rounds the
    openings' corners (0: exact clamp)."""

    c_v: float
    port_width: float
    lap: float
    regularisation_pressure: float
    opening_smoothing: float = 0.0

    def flow(self, opening, dp):
        """Orifice flow [m^3/s] through an opening [m] of this valve under a drop dp [Pa]."""
        return orifice_flow(self.c_v, opening, dp, self.regularisation_pressure)

    def openings_at(self, overlap):
        """(to supply, to tank) openings [m] for a spool displacement ``overlap`` [m] from the
        port's switch point: positive opens to supply, negative to tank, with the lap."""
        half_lap = 0.5 * self.lap
        w, eps = self.port_width, self.opening_smoothing
        return (clamp_opening(overlap - half_lap, w, eps), clamp_opening(-overlap - half_lap, w, eps))


@dataclass(frozen=True)
class ORV:
    """Orderly recruitment valve: one spool, ``units`` ports opened one after another.

    Port k (k = 0..n-1 here) switches from tank to supply around ``c_k = k (w + lap)``.
    ``crossflow``: flow between ports open to supply together (seed eq. 4), gated by
    ``gate`` ("exact" | "smooth") of ``gate_width`` [m].
    """

    ports: Ports
    units: int
    crossflow: bool = True
    gate: str = "exact"
    gate_width: float = 1e-5

    @property
    def spools(self) -> int:
        return 1

    def switch_point(self, k: int) -> float:
        """Spool position [m] around which port k switches from tank to supply."""
        return k * (self.ports.port_width + self.ports.lap)

    @property
    def stroke(self) -> tuple[float, float]:
        """Spool range [m]: from every port fully open to tank to every port fully open to
        supply."""
        w, half_lap = self.ports.port_width, 0.5 * self.ports.lap
        return (-(w + half_lap), self.switch_point(self.units - 1) + w + half_lap)

    def openings(self, spool: Sequence) -> tuple[list, list]:
        """Supply and tank openings [m] of every port for the spool position ``spool[0]``."""
        pairs = [self.ports.openings_at(spool[0] - self.switch_point(k)) for k in range(self.units)]
        return [p[0] for p in pairs], [p[1] for p in pairs]

    def crossflows(self, supply_openings: Sequence, pressure: Sequence) -> list[tuple[int, int, object]]:
        """(i, j, Q_ij) for every pair i < j: flow [m^3/s] from port i to port j through the
        supply chamber, c_v max(a_i, a_j) sqrt|P_i - P_j| sgn(P_i - P_j), when both are open."""
        if not self.crossflow:
            return []
        a, out = supply_openings, []
        for i in range(self.units):
            for j in range(i + 1, self.units):
                gate = crossflow_gate(a[i], self.gate, self.gate_width) * crossflow_gate(
                    a[j], self.gate, self.gate_width)
                out.append((i, j, self.ports.flow(ca.fmax(a[i], a[j]) * gate, pressure[i] - pressure[j])))
        return out


@dataclass(frozen=True)
class MVS:
    """Multi-valve system: one 3-way valve (one spool) per motor unit, no crossflow.

    Valve k opens its unit to supply for ``s_k > lap/2`` and to tank for ``s_k < -lap/2``.
    """

    ports: Ports
    units: int

    @property
    def spools(self) -> int:
        return self.units

    @property
    def stroke(self) -> tuple[float, float]:
        """Range [m] of each spool: fully open to tank to fully open to supply."""
        reach = self.ports.port_width + 0.5 * self.ports.lap
        return (-reach, reach)

    @property
    def overtravel_stroke(self) -> tuple[float, float]:
        """Range [m] an MVS spool may travel in an OCP, beyond full opening (where its openings
        saturate): as far as an ORV spool of as many units, so that every ORV trajectory maps
        onto the MVS as ``s_k = s - c_k``."""
        reach = self.units * (self.ports.port_width + self.ports.lap)
        return (-reach, reach)

    def openings(self, spool: Sequence) -> tuple[list, list]:
        """Supply and tank openings [m] of every unit's valve for spool positions ``spool``."""
        pairs = [self.ports.openings_at(spool[k]) for k in range(self.units)]
        return [p[0] for p in pairs], [p[1] for p in pairs]

    def crossflows(self, supply_openings, pressure) -> list:
        return []
