"""How spool positions become port openings and flows: the ORV and the MVS, and their feeds.

A valve is a port geometry (:class:`ORV`: one spool opening n ports in order; :class:`MVS`: one
3-way valve per unit) and a *feed*, the path from the supply to the lands:
:class:`SeedFeed` (MODEL.md sections 1-4: an ideal supply at every land, and the ORV's eq. 4
crossflow) or :class:`SupplyChamber` (MODEL.md 7.2: one supply port and a chamber of negligible
volume per valve body, whose pressure is an algebraic variable). Both share the orifice law, the
port openings (with a radial clearance, MODEL.md 7.1) and the tank side. The orifice law is the
fluid's (:mod:`.orifice`): volume flows [m^3/s] for a liquid, mass flows [kg/s] for air
(MODEL.md 8), with every energy book built from the law's ``potential``.
Openings [m], spool positions [m], gauge pressures [Pa], flows in the law's unit, powers [W].

A new valve is a subclass of :class:`Valve` (geometry) or a new feed with the methods of
:class:`SeedFeed` (``algebraic_count``, ``feed``, ``bracket``, ``guess``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Sequence

import casadi as ca

from .orifice import LiquidOrifice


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


def clearance_ramp(z, clearance: float):
    """sigma(z) = (z + sqrt(z^2 + c_r^2)) / 2 [m]: max(z, 0) rounded by a radial clearance c_r."""
    return 0.5 * (z + ca.sqrt(z * z + clearance * clearance))


def radial_opening(z, width: float, clearance: float):
    """Opening [m] of a port at overlap ``z`` [m] with radial clearance ``clearance`` c_r [m]
    (MODEL.md 7.1): ``sigma(z) - sigma(z - w)``; infinitely smooth, within c_r/2 of
    ``clamp(z, 0, w)``, ``c_r/2 - c_r^2/(4 w)`` at the null."""
    return clearance_ramp(z, clearance) - clearance_ramp(z - width, clearance)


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
    """What every valve shares: flow coefficient ``c_v``, the conductance per metre of opening
    (liquid: [m^3/s/(m sqrt(Pa))], seed eq. 2; air: C_max / w [m^3/(s Pa m)], MODEL.md 8),
    ``port_width`` w [m], ``lap`` [m] >= 0 (overlap: a deadband of ``lap`` around each switch
    point), the liquid law's ``regularisation_pressure`` dp_r [Pa], ``radial_clearance`` c_r
    [m] (0: a sharp-edged spool), ``opening_smoothing`` [m] (rounds a sharp spool's corners for
    an NLP; 0: the exact clamp; unused with a clearance) and ``law``, the orifice law
    (:mod:`.orifice`; None: the liquid's, with dp_r)."""

    c_v: float
    port_width: float
    lap: float
    regularisation_pressure: float
    opening_smoothing: float = 0.0
    radial_clearance: float = 0.0
    law: object = None

    @property
    def orifice(self):
        """The orifice law of these ports."""
        return self.law if self.law is not None else LiquidOrifice(self.regularisation_pressure)

    def flow(self, opening, p_from, p_to, c_v: float | None = None):
        """Orifice flow (the law's unit) through an opening [m] of this valve from pressure
        ``p_from`` to ``p_to`` [Pa] (``c_v``: another coefficient than the valve's, e.g. a
        chamber-fed land's)."""
        return self.orifice.flow((self.c_v if c_v is None else c_v) * opening, p_from, p_to)

    def opening(self, z):
        """Opening [m] at overlap ``z`` [m]: the clearance's smooth opening, or the clamp."""
        if self.radial_clearance > 0.0:
            return radial_opening(z, self.port_width, self.radial_clearance)
        return clamp_opening(z, self.port_width, self.opening_smoothing)

    def openings_at(self, overlap):
        """(to supply, to tank) openings [m] for a spool displacement ``overlap`` [m] from the
        port's switch point: positive opens to supply, negative to tank, with the lap."""
        half_lap = 0.5 * self.lap
        return self.opening(overlap - half_lap), self.opening(-overlap - half_lap)

    @property
    def null_leakage(self) -> float:
        """Leak opening [m] of one land of a critically lapped port at its null (MODEL.md 7.1)."""
        c, w = self.radial_clearance, self.port_width
        return 0.5 * c - c * c / (4.0 * w) if c > 0 else 0.0


@dataclass
class FeedFlows:
    """What a feed gives the bundle, flows in the orifice law's unit (m^3/s for a liquid, kg/s
    for air): ``inflow[k]`` into unit k from the supply side (crossflow included),
    ``supply_flow`` drawn from the supply (net of what flows back), ``residual``: the
    algebraic equations (one per chamber), the losses
    ``meter_in``, ``crossflow``, ``backflow`` [W], and ``crossflows`` (i, j, Q_ij) for reports."""

    inflow: list
    supply_flow: object
    residual: list
    meter_in: object
    crossflow: object
    backflow: object
    crossflows: list


@dataclass(frozen=True)
class SeedFeed:
    """The seed's supply (MODEL.md sections 1-4): every land sees the supply pressure directly;
    with ``crossflow`` (ORV only) eq. 4 flows between ports of one valve both open to supply,
    gated by ``gate`` ("exact" | "smooth") of ``gate_width`` [m]. No algebraic variables."""

    crossflow: bool = False
    gate: str = "exact"
    gate_width: float = 1e-5

    model = "seed"

    def algebraic_count(self, chambers) -> int:
        return 0

    def feed(self, ports: Ports, chambers, a, P, Pn, Ps) -> FeedFlows:
        n = len(P)
        q = [ports.flow(a[k], Ps, P[k]) for k in range(n)]
        pot = ports.orifice.potential
        cross = []
        if self.crossflow:
            for group in chambers:
                for i in group:
                    for j in group:
                        if j <= i:
                            continue
                        g = crossflow_gate(a[i], self.gate, self.gate_width) * crossflow_gate(
                            a[j], self.gate, self.gate_width)
                        cross.append((i, j, ports.flow(ca.fmax(a[i], a[j]) * g, P[i], P[j])))
        inflow = list(q)
        for i, j, qc in cross:
            inflow[i] = inflow[i] - qc
            inflow[j] = inflow[j] + qc
        return FeedFlows(
            inflow=inflow, supply_flow=sum(q), residual=[],
            meter_in=sum((pot(Ps) - pot(P[k])) * q[k] for k in range(n)),
            crossflow=sum(((pot(P[i]) - pot(P[j])) * qc for i, j, qc in cross), 0.0),
            backflow=0.0, crossflows=cross)

    def bracket(self, chambers, P, Ps):
        return [], []

    def guess(self, ports, chambers, a, P, Ps):
        return []


@dataclass(frozen=True)
class SupplyChamber:
    """A supply chamber per valve body (MODEL.md 7.2), fed through one supply port of opening
    ``supply_port_width`` w_P [m]; its pressure P_n [Pa] is an algebraic variable:
    ``k_P phi(P_s - P_n) = sum_k c_l a_k phi(P_n - P_k)`` over the chamber's ports.
    A liquid's valve is calibrated on the series path: ``c_l = c_v sqrt(1 + (w / w_P)^2)``,
    ``k_P = c_l w_P``, so one fully open port passes the rated flow; air's ISO conductances do
    not combine in series, so ``c_l = c_v``, ``k_P = c_v w_P`` (MODEL.md 8). The residual is a
    balance of the law's flows (mass flows for air). Losses by proportional mixing at the
    chamber."""

    supply_port_width: float

    model = "chamber"

    def coefficients(self, ports: Ports) -> tuple[float, float]:
        """(c_l, k_P): the lands' flow coefficient (per metre of opening) and the supply port's
        conductance, in the units of ``ports.c_v`` times metres."""
        c_l = ports.c_v
        if ports.orifice.series_calibrated:
            c_l = ports.c_v * math.sqrt(1.0 + (ports.port_width / self.supply_port_width) ** 2)
        return c_l, c_l * self.supply_port_width

    def algebraic_count(self, chambers) -> int:
        return len(chambers)

    def feed(self, ports: Ports, chambers, a, P, Pn, Ps) -> FeedFlows:
        c_l, k_P = self.coefficients(ports)
        law = ports.orifice
        pot = law.potential
        n = len(P)
        inflow = [None] * n
        residual, supply, meter_in, crossflow, backflow = [], 0.0, 0.0, 0.0, 0.0
        for c, group in enumerate(chambers):
            pn = Pn[c]
            q_p = law.flow(k_P, Ps, pn)
            q = {k: ports.flow(a[k], pn, P[k], c_l) for k in group}
            residual.append(q_p - sum(q.values()))
            # the books count the supply flow as what the lands pass (equal to q_p where the
            # residual vanishes), so they close exactly whatever the algebraic solve's error
            q_s = sum(q.values())
            supply = supply + q_s
            for k in group:
                inflow[k] = q[k]
            # proportional mixing: a path from inflow i to outflow o carries I_i O_o / Q_tot
            i_s, o_s = ca.fmax(q_s, 0.0), ca.fmax(-q_s, 0.0)
            i_k = {k: ca.fmax(-q[k], 0.0) for k in group}
            o_k = {k: ca.fmax(q[k], 0.0) for k in group}
            total = ca.fmax(i_s + sum(i_k.values()), 1e-300)
            meter_in = meter_in + sum(i_s * o_k[k] * (pot(Ps) - pot(P[k])) for k in group) / total
            crossflow = crossflow + sum(i_k[j] * o_k[k] * (pot(P[j]) - pot(P[k]))
                                        for j in group for k in group if j != k) / total
            backflow = backflow + sum(i_k[j] * o_s * (pot(P[j]) - pot(Ps)) for j in group) / total
        return FeedFlows(inflow=inflow, supply_flow=supply, residual=residual, meter_in=meter_in,
                         crossflow=crossflow, backflow=backflow, crossflows=[])

    def bracket(self, chambers, P, Ps):
        """Bounds [Pa] that hold each chamber pressure: between the supply and its units'."""
        lo = [ca.fmin(Ps, _fold(ca.fmin, [P[k] for k in g])) for g in chambers]
        hi = [ca.fmax(Ps, _fold(ca.fmax, [P[k] for k in g])) for g in chambers]
        return lo, hi

    def guess(self, ports, chambers, a, P, Ps):
        """Chamber pressures [Pa] of the unregularised series law with each port alone
        (exact for one port): a conductance-squared-weighted mean of supply and units."""
        c_l, k_P = self.coefficients(ports)
        out = []
        for g in chambers:
            w = [(c_l * a[k]) ** 2 for k in g]
            out.append((k_P**2 * Ps + sum(wk * P[k] for wk, k in zip(w, g))) / (k_P**2 + sum(w)))
        return out


def _fold(op, items):
    out = items[0]
    for item in items[1:]:
        out = op(out, item)
    return out


class Valve(ABC):
    """A port geometry: what spool positions do to the ports. Subclasses provide ``spools``
    (how many), :meth:`openings`, ``chambers`` (the groups of ports that share a valve body and
    so one supply path), ``stroke`` (the physical range of a spool), ``travel`` (the range an
    optimiser may use), :meth:`holding_spools` and :meth:`recruitment_spools` (statics for
    guesses and MPC guidance). ``ports`` and ``feed`` are shared by all."""

    ports: Ports
    units: int
    feed: SeedFeed | SupplyChamber
    kind: str = ""

    spools: int
    chambers: tuple[tuple[int, ...], ...]

    @abstractmethod
    def openings(self, spool: Sequence) -> tuple[list, list]:
        """Supply and tank openings [m] of every port for the spool positions ``spool``."""

    @property
    @abstractmethod
    def stroke(self) -> tuple[float, float]:
        """Physical range [m] of each spool."""

    @property
    def travel(self) -> tuple[float, float]:
        """Range [m] an optimiser may move each spool over (default: the stroke)."""
        return self.stroke

    @abstractmethod
    def supply_edge(self, k: int) -> float:
        """Spool position [m] (of unit k's spool) beyond which unit k's supply port opens."""

    @abstractmethod
    def holding_spools(self, partial: int) -> list[float]:
        """Spool positions [m] that hold units before ``partial`` at supply, ``partial``
        closed, the rest at tank."""

    @abstractmethod
    def recruitment_spools(self, recruited: Sequence) -> list:
        """Spool positions [m] (CasADi) for smooth recruitment fractions ``recruited[k]`` in [0, 1]."""

    @abstractmethod
    def servo_spools(self, base: Sequence, errors: Sequence, partial: Sequence, gain: float) -> list:
        """Spool positions [m] (CasADi) of a pressure servo for guesses: ``base`` the holding
        positions, ``errors[k]`` unit k's pressure error over supply, ``partial`` a one-hot of
        the partly recruited unit, ``gain`` full opening per unit error."""

    @property
    def pitch(self) -> float:
        """Spool travel [m] from one port's switch point to the next's: w + lap."""
        return self.ports.port_width + self.ports.lap


@dataclass(frozen=True)
class ORV(Valve):
    """Orderly recruitment valve: one spool, ``units`` ports opened one after another, one
    valve body (one supply path). Port k (k = 0..n-1 here) switches around ``c_k = k (w + lap)``."""

    ports: Ports
    units: int
    feed: SeedFeed | SupplyChamber = SeedFeed()

    kind = "orv"
    spools = 1

    @property
    def chambers(self) -> tuple[tuple[int, ...], ...]:
        return (tuple(range(self.units)),)

    def switch_point(self, k: int) -> float:
        """Spool position [m] around which port k switches from tank to supply."""
        return k * self.pitch

    @property
    def stroke(self) -> tuple[float, float]:
        """Spool range [m]: from every port fully open to tank to every port fully open to supply."""
        w, half_lap = self.ports.port_width, 0.5 * self.ports.lap
        return (-(w + half_lap), self.switch_point(self.units - 1) + w + half_lap)

    def openings(self, spool: Sequence) -> tuple[list, list]:
        pairs = [self.ports.openings_at(spool[0] - self.switch_point(k)) for k in range(self.units)]
        return [p[0] for p in pairs], [p[1] for p in pairs]

    def supply_edge(self, k: int) -> float:
        return self.switch_point(k) + 0.5 * self.ports.lap

    def holding_spools(self, partial: int) -> list[float]:
        return [self.switch_point(partial)]

    def recruitment_spools(self, recruited: Sequence) -> list:
        return [self.pitch * sum(recruited)]

    def servo_spools(self, base, errors, partial, gain) -> list:
        """The one spool regulates the partial unit around its switch point."""
        err = sum(partial[k] * errors[k] for k in range(self.units))
        return [base[0] + self.ports.port_width * ca.tanh(gain * err)]


@dataclass(frozen=True)
class MVS(Valve):
    """Multi-valve system: one 3-way valve (one spool, one body) per motor unit. Valve k opens
    its unit to supply for ``s_k > lap/2`` and to tank for ``s_k < -lap/2``."""

    ports: Ports
    units: int
    feed: SeedFeed | SupplyChamber = SeedFeed()

    kind = "mvs"

    @property
    def spools(self) -> int:
        return self.units

    @property
    def chambers(self) -> tuple[tuple[int, ...], ...]:
        return tuple((k,) for k in range(self.units))

    @property
    def stroke(self) -> tuple[float, float]:
        reach = self.ports.port_width + 0.5 * self.ports.lap
        return (-reach, reach)


    def openings(self, spool: Sequence) -> tuple[list, list]:
        pairs = [self.ports.openings_at(spool[k]) for k in range(self.units)]
        return [p[0] for p in pairs], [p[1] for p in pairs]

    def supply_edge(self, k: int) -> float:
        return 0.5 * self.ports.lap

    def holding_spools(self, partial: int) -> list[float]:
        """Each valve where the ORV would put it, ``(partial - k)(w + lap)``, within its stroke (a
        real spool rests at its stop; beyond it the openings are saturated anyway): recruited
        units open to supply, the partial one closed, the rest open to tank."""
        low, high = self.stroke
        return [min(max((partial - k) * self.pitch, low), high) for k in range(self.units)]

    def recruitment_spools(self, recruited: Sequence) -> list:
        started = [1.0] + list(recruited[:-1])
        w = self.ports.port_width
        return [w * (recruited[k] + started[k] - 1) for k in range(self.units)]

    def servo_spools(self, base, errors, partial, gain) -> list:
        """Each valve regulates its own unit."""
        return [self.ports.port_width * ca.tanh(gain * errors[k]) for k in range(self.units)]
