"""A FAM bundle fed by a valve: the whole ODE as CasADi SX functions (MODEL.md sections 1-4).

States, in order: every spool's states (position [m], and velocity [m/s] for a dynamic spool),
the unit pressures P_k [Pa], then the load's mechanical states. Controls: one per spool (its
velocity [m/s] for an ideal spool, the command [-] for a dynamic one).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import casadi as ca
import numpy as np

from .energy import ENERGY_KEYS, power_terms
from .fam import TonduLopezFAM
from .loads import FreeLoad, IsometricLoad, MassSpringLoad
from .spool import DynamicSpool, IdealSpool
from .valves import MVS, ORV

UNITS_OF = {"spool": "m", "spool_velocity": "m/s", "pressure": "Pa", "contraction": "m",
            "velocity": "m/s", "spool_rate": "m/s", "command": "1"}


@dataclass(frozen=True)
class Variable:
    """A named state or control: ``unit`` (SI) and ``scale`` (its typical size, for
    integrators and NLPs, which work on ``value / scale``)."""

    name: str
    unit: str
    scale: float


class BundleModel:
    """The ODE ``x' = f(x, u)`` of a valve (ORV or MVS), its spools, n FAMs and a load.

    Attributes
    ----------
    states, controls : tuple of :class:`Variable`
    x, u : casadi.SX, the symbolic state and control vectors (SI units)
    ode : casadi.Function ``(x, u) -> xdot``
    signals : casadi.Function ``(x, u) -> pressure, spool, contraction, strain, unit_force,
        force, supply_flow, tank_flow, net_flow, crossflow, power`` (SI; ``power`` holds the
        energy rates [W] in the order of :data:`~orv_ocp.physics.energy.ENERGY_KEYS`)
    """

    def __init__(self, *, valve: ORV | MVS, spool: IdealSpool | DynamicSpool,
                 fams: Sequence[TonduLopezFAM], load: FreeLoad | IsometricLoad | MassSpringLoad,
                 supply_pressure: float, tank_pressure: float, compressibility: float):
        n = valve.units
        if len(fams) != n:
            raise ValueError(f"fams must have one FAM per unit ({n}) (got {len(fams)})")
        self.valve, self.spool, self.fams, self.load = valve, spool, tuple(fams), load
        self.supply_pressure, self.tank_pressure = supply_pressure, tank_pressure
        self.compressibility = compressibility
        self.units = n
        self.system = "orv" if isinstance(valve, ORV) else "mvs"

        w = valve.ports.port_width
        speed = w * spool.omega if isinstance(spool, DynamicSpool) else spool.max_rate
        spool_scale = {"spool": w, "spool_velocity": speed}
        states: list[Variable] = []
        for j in range(valve.spools):
            suffix = "" if valve.spools == 1 else f"_{j + 1}"
            states += [Variable(name + suffix, UNITS_OF[name], spool_scale[name])
                       for name in spool.states_per_spool]
        states += [Variable(f"pressure_{k + 1}", "Pa", supply_pressure) for k in range(n)]
        length = max(f.length for f in fams)
        mech_scale = {"contraction": 0.05 * length, "velocity": 0.5 * length}
        states += [Variable(name, UNITS_OF[name], mech_scale[name]) for name in load.state_names]
        ctrl_scale = spool.max_rate if isinstance(spool, IdealSpool) else 1.0
        controls = [Variable(spool.control_name + ("" if valve.spools == 1 else f"_{j + 1}"),
                             spool.control_unit, ctrl_scale) for j in range(valve.spools)]
        self.states, self.controls = tuple(states), tuple(controls)

        x = ca.SX.sym("x", len(states))
        u = ca.SX.sym("u", len(controls))
        self.x, self.u = x, u
        per = len(spool.states_per_spool)
        spool_x = [x[j * per:(j + 1) * per] for j in range(valve.spools)]
        s = [sx[0] for sx in spool_x]
        P = [x[valve.spools * per + k] for k in range(n)]
        mech = [x[valve.spools * per + n + i] for i in range(len(load.state_names))]

        # Valve: openings and flows (seed eq. 1-4).
        a, b = valve.openings(s)
        ports = valve.ports
        q_in = [ports.flow(a[k], supply_pressure - P[k]) for k in range(n)]
        q_out = [ports.flow(b[k], P[k] - tank_pressure) for k in range(n)]
        cross = valve.crossflows(a, P)
        net = [q_in[k] - q_out[k] for k in range(n)]
        for i, j, q in cross:
            net[i] = net[i] - q
            net[j] = net[j] + q

        # FAMs and the pressure equation (seed eq. 12, 18), one form for every load.
        kin = load.kinematics(self.fams, mech, P)
        pdot, vdot, comp, force, strain = [], [], [], [], []
        for k, fam in enumerate(self.fams):
            eps = kin[k].contraction / fam.length
            grad = fam.volume_gradient(eps)
            fluid = compressibility * (fam.volume(eps) + fam.dead_volume)
            rate = (net[k] - grad * kin[k].rate) / (fluid + grad * kin[k].per_pressure)
            pdot.append(rate)
            vdot.append(grad * (kin[k].rate + kin[k].per_pressure * rate))
            comp.append(fluid * rate)
            force.append(fam.force(P[k], eps))
            strain.append(eps)
        mech_dot = load.rates(mech, force)
        spool_dot = []
        for j in range(valve.spools):
            spool_dot += spool.rates(list(ca.vertsplit(spool_x[j])), u[j])

        xdot = ca.vertcat(*spool_dot, *pdot, *mech_dot)
        self.ode = ca.Function("ode", [x, u], [xdot], ["x", "u"], ["xdot"])
        power = power_terms(supply_pressure, tank_pressure, P, q_in, q_out, cross, vdot, comp)
        outputs = {
            "pressure": ca.vertcat(*P),
            "spool": ca.vertcat(*s),
            "contraction": ca.vertcat(*[k.contraction for k in kin]),
            "strain": ca.vertcat(*strain),
            "unit_force": ca.vertcat(*force),
            "force": sum(force),
            "supply_flow": ca.vertcat(*q_in),
            "tank_flow": ca.vertcat(*q_out),
            "net_flow": ca.vertcat(*net),
            "crossflow": ca.vertcat(*[q for _, _, q in cross]) if cross else ca.SX(0, 1),
            "power": ca.vertcat(*[power[key] for key in ENERGY_KEYS]),
        }
        self.crossflow_pairs = tuple((i, j) for i, j, _ in cross)
        self.signals = ca.Function("signals", [x, u], list(outputs.values()), ["x", "u"],
                                   list(outputs.keys()))

    @property
    def parameters(self) -> dict[str, tuple[float, str]]:
        """Every physical parameter baked into the functions: {name: (value, SI unit)}."""
        ports = self.valve.ports
        out = {"supply_pressure": (self.supply_pressure, "Pa"),
               "tank_pressure": (self.tank_pressure, "Pa"),
               "compressibility": (self.compressibility, "1/Pa"),
               "flow_coefficient": (ports.c_v, "m^3/s/(m Pa^0.5)"),
               "port_width": (ports.port_width, "m"), "lap": (ports.lap, "m"),
               "regularisation_pressure": (ports.regularisation_pressure, "Pa")}
        units = {"braid_angle": "rad", "radius": "m", "length": "m", "dead_volume": "m^3",
                 "max_rate": "m/s", "natural_frequency": "Hz", "damping": "1", "gain": "m",
                 "hysteresis": "m", "hysteresis_velocity": "m/s", "contraction": "m",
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

    def rest_contraction(self, pressure: Sequence[float]) -> float:
        """Contraction [m] at which a mass-spring load is in static equilibrium with the units at
        ``pressure`` [Pa]: sum_k F_k(P_k, x) = F_0 + k x (Newton's method; 0 for other loads)."""
        if not isinstance(self.load, MassSpringLoad):
            return 0.0
        xs = ca.SX.sym("xs")
        residual = sum(f.force(p, xs / f.length) for f, p in zip(self.fams, pressure)) \
            - self.load.external_force(xs, 0.0)
        if not ca.depends_on(residual, xs) or float(ca.substitute(ca.jacobian(residual, xs), xs, 0)) == 0.0:
            return 0.0
        g = ca.Function("g", [xs], [residual, ca.jacobian(residual, xs)])
        guess = 0.0
        for _ in range(50):
            r, dr = (float(v) for v in g(guess))
            if dr == 0.0:
                break
            step = r / dr
            guess -= step
            if abs(step) < 1e-15:
                break
        return guess
