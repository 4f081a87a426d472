"""A FAM bundle fed by a valve: the whole DAE as CasADi SX functions (MODEL.md sections 1-4, 7).

States x, in order: every spool's states (position [m], and velocity [m/s] for a dynamic spool),
the unit pressures P_k [Pa], then the load's mechanical states. Algebraic variables z: the
supply-chamber pressures [Pa] of a chamber-fed valve (none for the seed's valve). Controls u:
one per spool (its velocity [m/s] for an ideal spool, the command [-] for a dynamic one).
The model is ``x' = f(x, z, u)``, ``0 = g(x, z, u)``, index 1 (g is strictly decreasing in each
z_i and depends on no other z_j).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import math

import casadi as ca
import numpy as np

from .energy import ENERGY_KEYS, power_terms
from .fam import TonduLopezFAM, contraction_range
from .fluids import Air, Liquid
from .loads import FreeLoad, IsometricLoad, MassSpringLoad
from .spool import DynamicSpool, IdealSpool
from .valves import Valve

UNITS_OF = {"spool": "m", "spool_velocity": "m/s", "pressure": "Pa", "contraction": "m",
            "velocity": "m/s", "spool_rate": "m/s", "command": "1", "node_pressure": "Pa"}
DIMENSION_OF = {"m": "length", "m/s": "velocity", "Pa": "pressure", "1": "dimensionless"}
#: Pressure bounds reach this fraction of (P_s - P_T) beyond tank and supply: collocation
#: polynomials overshoot a little in stiff decays.
PRESSURE_MARGIN = 0.02


@dataclass(frozen=True)
class Variable:
    """A named state, algebraic variable or control: ``unit`` (SI), ``scale`` (its typical
    size, for integrators and NLPs, which work on ``value / scale``) and the bounds
    ``lower``/``upper`` [SI] an optimiser must respect."""

    name: str
    unit: str
    scale: float
    lower: float = -np.inf
    upper: float = np.inf

    @property
    def dimension(self) -> str:
        return DIMENSION_OF[self.unit]


def _suffix(j: int, count: int) -> str:
    return "" if count == 1 else f"_{j + 1}"


class BundleModel:
    """The DAE of a valve (ORV or MVS, seed-fed or chamber-fed), its spools, n FAMs and a load.

    Attributes
    ----------
    states, algebraics, controls : tuple of :class:`Variable`
    x, z, u : casadi.SX, the symbolic state, algebraic and control vectors (SI units)
    ode : casadi.Function ``(x, z, u) -> xdot``
    alg : casadi.Function ``(x, z, u) -> residual`` in the orifice law's flow unit (m^3/s for a
        liquid, kg/s for air; 0 rows for the seed's valve)
    alg_scale : np.ndarray, typical size of each residual (that unit)
    signals : casadi.Function ``(x, z, u) -> pressure, node_pressure, spool, contraction,
        strain, unit_force, force, load_power, supply_flow, tank_flow, net_flow, crossflow,
        power`` (SI; ``power`` holds the energy rates [W] in the order of
        :data:`~orv_ocp.physics.energy.ENERGY_KEYS`, also one output ``power_<name>`` each)
    algebraic_guess, algebraic_bracket : casadi.Function ``(x, u) -> z`` and ``x -> (lo, hi)``
    """

    def __init__(self, *, valve: Valve, spool: IdealSpool | DynamicSpool,
                 fams: Sequence[TonduLopezFAM], load: FreeLoad | IsometricLoad | MassSpringLoad,
                 supply_pressure: float, tank_pressure: float, fluid: Liquid | Air):
        n = valve.units
        if len(fams) != n:
            raise ValueError(f"fams must have one FAM per unit ({n}) (got {len(fams)})")
        if (fluid.kind == "air") != (valve.ports.orifice.flow_unit == "kg/s"):
            raise ValueError(f"the valve's orifice law ({type(valve.ports.orifice).__name__}) "
                             f"is not one for the fluid ({fluid.kind})")
        self.valve, self.spool, self.fams, self.load = valve, spool, tuple(fams), load
        self.supply_pressure, self.tank_pressure = supply_pressure, tank_pressure
        self.fluid = fluid
        self.units = n
        self.system = valve.kind
        self.states, self.algebraics, self.controls = self._declare()
        nz = len(self.algebraics)
        x = ca.SX.sym("x", len(self.states))
        z = ca.SX.sym("z", nz)
        u = ca.SX.sym("u", len(self.controls))
        self.x, self.z, self.u = x, z, u
        spools, per = valve.spools, len(spool.states_per_spool)
        spool_x = [x[j * per:(j + 1) * per] for j in range(spools)]
        s = [sx[0] for sx in spool_x]
        P = [x[spools * per + k] for k in range(n)]
        mech = [x[spools * per + n + i] for i in range(len(load.state_names))]
        Pn = [z[c] for c in range(nz)]

        # Valve: openings, the feed (seed eq. 1-4 or the supply chamber, 7.2), the tank side.
        ps, pt = supply_pressure, tank_pressure
        a, b = valve.openings(s)
        ports, feed, chambers = valve.ports, valve.feed, valve.chambers
        flows = feed.feed(ports, chambers, a, P, Pn, ps)
        q_out = [ports.flow(b[k], P[k], pt) for k in range(n)]
        net = [flows.inflow[k] - q_out[k] for k in range(n)]
        units = self._units(mech, P, net)
        mech_dot = load.rates(mech, units["force"])
        spool_dot = []
        for j in range(spools):
            spool_dot += spool.rates(list(ca.vertsplit(spool_x[j])), u[j])

        xdot = ca.vertcat(*spool_dot, *units["pdot"], *mech_dot)
        residual = ca.vertcat(*flows.residual) if nz else ca.SX(0, 1)
        self.ode = ca.Function("ode", [x, z, u], [xdot], ["x", "z", "u"], ["xdot"])
        self.alg = ca.Function("alg", [x, z, u], [residual], ["x", "z", "u"], ["residual"])
        self.alg_scale = np.full(nz, ports.orifice.flow_scale(ports.c_v * ports.port_width, ps, pt))
        power = power_terms(flows, ports.orifice, ps, pt, P, q_out, units["vdot"],
                            units["compression"])
        outputs = {
            "pressure": ca.vertcat(*P),
            "node_pressure": ca.vertcat(*Pn) if nz else ca.SX(0, 1),
            "spool": ca.vertcat(*s),
            "contraction": ca.vertcat(*units["contraction"]),
            "strain": ca.vertcat(*units["strain"]),
            "unit_force": ca.vertcat(*units["force"]),
            "force": sum(units["force"]),
            "load_power": load.power(mech, sum(units["force"])),
            "supply_flow": flows.supply_flow,
            "unit_inflow": ca.vertcat(*flows.inflow),
            "tank_flow": ca.vertcat(*q_out),
            "net_flow": ca.vertcat(*net),
            "crossflow": ca.vertcat(*[q for _, _, q in flows.crossflows]) if flows.crossflows else ca.SX(0, 1),
            "power": ca.vertcat(*[power[key] for key in ENERGY_KEYS]),
            **{f"power_{key}": power[key] for key in ENERGY_KEYS},
        }
        self.crossflow_pairs = tuple((i, j) for i, j, _ in flows.crossflows)
        self.signals = ca.Function("signals", [x, z, u], list(outputs.values()), ["x", "z", "u"],
                                   list(outputs.keys()))
        lo, hi = feed.bracket(chambers, P, ps)
        guess = feed.guess(ports, chambers, a, P, ps)
        empty = ca.SX(0, 1)
        self.algebraic_bracket = ca.Function("bracket", [x], [ca.vertcat(*lo) if nz else empty,
                                                               ca.vertcat(*hi) if nz else empty])
        self.algebraic_guess = ca.Function("guess", [x, u], [ca.vertcat(*guess) if nz else empty])

    def _declare(self) -> tuple[tuple[Variable, ...], tuple[Variable, ...], tuple[Variable, ...]]:
        """The states, algebraic variables and controls with their units, scales and bounds:
        spool travel, pressures PRESSURE_MARGIN beyond tank and supply, the FAMs' range."""
        valve, spool, fams, load = self.valve, self.spool, self.fams, self.load
        ps, pt = self.supply_pressure, self.tank_pressure
        margin = PRESSURE_MARGIN * (ps - pt)
        p_lo, p_hi = pt - margin, ps + margin
        w, spools, travel = valve.ports.port_width, valve.spools, valve.travel
        states: list[Variable] = []
        for j in range(spools):
            states += [Variable(name + _suffix(j, spools), UNITS_OF[name], scale, lo, hi)
                       for name, scale, (lo, hi) in zip(spool.states_per_spool,
                                                        spool.state_scales(w),
                                                        spool.state_bounds(travel))]
        states += [Variable(f"pressure_{k + 1}", "Pa", ps, p_lo, p_hi) for k in range(self.units)]
        length, longest = min(f.length for f in fams), max(f.length for f in fams)
        mech_scale = {"contraction": 0.05 * longest, "velocity": 0.5 * longest}
        # (the NLP's box: the zero-force contraction, and half the FAM length stretched; the
        # physical floor, the stretch limit of contraction_range, binds no optimum and moved
        # IPOPT's paths: benchmarks/README.md "The FAMs' stretch limit in the NLP")
        mech_bounds = {"contraction": (-0.5 * length, min(f.length * f.max_strain for f in fams)),
                       "velocity": (-np.inf, np.inf)}
        states += [Variable(name, UNITS_OF[name], mech_scale[name], *mech_bounds[name])
                   for name in load.state_names]
        nz = valve.feed.algebraic_count(valve.chambers)
        algebraics = [Variable("node_pressure" + _suffix(c, nz), "Pa", ps - pt, p_lo, p_hi)
                      for c in range(nz)]
        lo_u, hi_u = spool.control_bounds
        controls = [Variable(spool.control_name + _suffix(j, spools), spool.control_unit,
                             spool.control_scale, lo_u, hi_u) for j in range(spools)]
        return tuple(states), tuple(algebraics), tuple(controls)

    def _units(self, mech, P, net) -> dict[str, list]:
        """Each FAM's pressure equation (seed eq. 12, 18, MODEL.md 8; one form for every load
        and fluid: the fluid's capacitance and volume flow, :mod:`~orv_ocp.physics.fluids`),
        volume rate, stored compression power [W], force and strain. ``net[k]``: unit k's net
        inflow in the orifice law's unit."""
        kin = self.load.kinematics(self.fams, mech, P)
        out: dict[str, list] = {k: [] for k in ("pdot", "vdot", "compression", "force", "strain",
                                                "contraction")}
        for k, fam in enumerate(self.fams):
            eps = kin[k].contraction / fam.length
            grad = fam.volume_gradient(eps)
            volume = fam.volume(eps) + fam.dead_volume
            capacitance = self.fluid.capacitance(volume, P[k])
            inflow = self.fluid.volume_flow(net[k], P[k])
            rate = (inflow - grad * kin[k].rate) / (capacitance + grad * kin[k].per_pressure)
            vdot = grad * (kin[k].rate + kin[k].per_pressure * rate)
            out["pdot"].append(rate)
            out["vdot"].append(vdot)
            out["compression"].append(self.fluid.stored_power(volume, P[k], rate, vdot))
            out["force"].append(fam.force(P[k], eps))
            out["strain"].append(eps)
            out["contraction"].append(kin[k].contraction)
        return out

    def solve_algebraic(self, states: np.ndarray, controls: np.ndarray, *,
                        tolerance: float = 1e-9) -> np.ndarray:
        """The algebraic variables [SI] (nz, N) consistent with ``states`` (nx, N) and
        ``controls`` (nu, N): each residual is strictly decreasing in its own z_i, so bisection
        on the model's bracket, vectorised over the samples, always converges; it stops when
        the bracket is below ``tolerance`` times the pressure scale."""
        states = np.atleast_2d(np.asarray(states, float).T).T
        N = states.shape[1]
        controls = np.asarray(controls, float).reshape(len(self.controls), -1)
        if controls.shape[1] != N:
            controls = np.repeat(controls[:, :1], N, axis=1)
        nz = len(self.algebraics)
        if nz == 0:
            return np.zeros((0, N))
        lo, hi = (np.array(v) for v in self.algebraic_bracket.map(N)(states))
        lo, hi = lo - 1.0, hi + 1.0
        alg = self.alg.map(N)
        stop = tolerance * (self.supply_pressure - self.tank_pressure)
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            r = np.array(alg(states, mid, controls))
            up = r > 0.0           # residual decreasing in z: the root lies above mid
            lo, hi = np.where(up, mid, lo), np.where(up, hi, mid)
            if np.max(hi - lo) < stop:
                break
        return 0.5 * (lo + hi)

    @property
    def parameters(self) -> dict[str, tuple[float, str]]:
        """Every physical parameter baked into the functions: {name: (value, SI unit)}."""
        ports = self.valve.ports
        out = {"supply_pressure": (self.supply_pressure, "Pa"),
               "tank_pressure": (self.tank_pressure, "Pa"),
               **self.fluid.parameters,
               "flow_coefficient": (ports.c_v, "m^3/s/(m Pa^0.5)" if self.fluid.kind == "liquid"
                                    else "m^3/(s Pa m)"),
               "port_width": (ports.port_width, "m"), "lap": (ports.lap, "m"),
               "radial_clearance": (ports.radial_clearance, "m"),
               **ports.orifice.parameters}
        if hasattr(self.valve.feed, "supply_port_width"):
            out["supply_port_width"] = (self.valve.feed.supply_port_width, "m")
        units = {"braid_angle": "rad", "radius": "m", "length": "m", "dead_volume": "m^3",
                 "max_rate": "m/s", "natural_frequency": "Hz", "damping": "1", "gain": "m",
                 "hysteresis": "m", "hysteresis_velocity": "m/s", "stiction": "1", "contraction": "m",
                 "mass": "kg", "stiffness": "N/m", "preload": "N"}
        for k, fam in enumerate(self.fams):
            for key in ("braid_angle", "radius", "length", "dead_volume"):
                out[f"fam_{k + 1}.{key}"] = (getattr(fam, key), units[key])
        for obj, prefix in ((self.spool, "spool"), (self.load, "load")):
            for key, value in vars(obj).items():
                unit = "N s/m" if (prefix, key) == ("load", "damping") else units[key]
                out[f"{prefix}.{key}"] = (value, unit)
        return out

    # -- names and vectors --------------------------------------------------------------
    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.states)

    @property
    def control_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.controls)

    @property
    def state_scale(self) -> np.ndarray:
        return np.array([v.scale for v in self.states])

    @property
    def control_scale(self) -> np.ndarray:
        return np.array([v.scale for v in self.controls])

    @property
    def algebraic_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.algebraics)

    @property
    def algebraic_scale(self) -> np.ndarray:
        return np.array([v.scale for v in self.algebraics])

    def index(self, name: str) -> int:
        """Position of the state called ``name``."""
        return self.state_names.index(name)

    def state_vector(self, *, spool: Sequence[float], pressure: Sequence[float],
                     spool_velocity: Sequence[float] | None = None,
                     contraction: float = 0.0, velocity: float = 0.0) -> np.ndarray:
        """Assemble a state vector [SI] from named parts (``spool`` one value per spool)."""
        if len(spool) != self.valve.spools or len(pressure) != self.units:
            raise ValueError(f"need {self.valve.spools} spool and {self.units} pressure values")
        vel = spool_velocity if spool_velocity is not None else [0.0] * self.valve.spools
        parts: list[float] = []
        for j in range(self.valve.spools):
            parts += [spool[j], vel[j]][: len(self.spool.states_per_spool)]
        parts += list(pressure)
        parts += [contraction, velocity][: len(self.load.state_names)]
        return np.array(parts, dtype=float)

    def holding_controls(self, x: np.ndarray) -> np.ndarray:
        """The controls that keep every spool still where the state ``x`` [SI] has it (the
        spool model's holding control; 0 where a position is not finite)."""
        per = len(self.spool.states_per_spool)
        out = [float(self.spool.holding_control(float(x[j * per]))) for j in range(self.valve.spools)]
        return np.array([u if np.isfinite(u) else 0.0 for u in out])

    @property
    def contraction_range(self) -> tuple[float, float]:
        """The FAMs' physical range of the contraction [m]: from the stretch limit (where the
        most restrictive FAM's braid fibres lie straight and its volume is 0) to the
        zero-force contraction (past it a FAM would push)."""
        return contraction_range(self.fams)

    def rest_contraction(self, pressure: Sequence[float]) -> float:
        """Contraction [m] at which a mass-spring load is in static equilibrium with the units at
        ``pressure`` [Pa]: sum_k F_k(P_k, x) = F_0 + k x (Newton's method; 0 for other loads).
        NaN where no contraction balances the load (an isotonic preload with every unit at
        tank: no force at any contraction); ``check_rest_contraction`` refuses it."""
        if "contraction" not in self.load.state_names:
            return 0.0
        xs = ca.SX.sym("xs")
        residual = sum(f.force(p, xs / f.length) for f, p in zip(self.fams, pressure)) \
            - self.load.external_force(xs, 0.0)
        g = ca.Function("g", [xs], [residual, ca.jacobian(residual, xs)])
        # (a force's size to compare the residual with: the preload, and each unit's force)
        size = abs(float(self.load.external_force(0.0, 0.0))) + sum(
            abs(p) * f.area * (f.a + f.b) for f, p in zip(self.fams, pressure)) + 1e-9
        guess = 0.0
        for _ in range(50):
            r, dr = (float(v) for v in g(guess))
            if dr == 0.0:
                break
            step = r / dr
            guess -= step
            if abs(step) < 1e-15:
                break
        return guess if abs(float(g(guess)[0])) <= 1e-9 * size else math.nan
