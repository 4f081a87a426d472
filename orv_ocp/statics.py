"""The static inverse of the force map: which pressures hold a bundle force, recruiting in order.

At rest a force F is held by units recruited in order 1, 2, ...: the first ones at supply
pressure, the next one partly pressurised, the rest at tank pressure. For the ORV that is also
the only static state its one spool can hold: the spool sits at the partial unit's switch point
(its port closed, the earlier ports open to supply, the later ones to tank).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ProblemError
from .physics.bundle import BundleModel
from .quantities import describe
from .reference import Reference, fine_times


@dataclass(frozen=True)
class StaticState:
    """Pressures [Pa] holding a force, the partial unit's index and the contraction [m]."""

    pressure: np.ndarray
    partial: int
    contraction: float


def load_contraction(model: BundleModel, force: float) -> float:
    """Contraction [m] at which the load balances a bundle force [N] at rest."""
    return model.load.rest_contraction_for(force)


def volume_gradients(model: BundleModel, contraction) -> np.ndarray:
    """dV_k/dx [m^2] of every unit (units, *shape) at contractions [m] (a float or an array)."""
    x = np.asarray(contraction, float)
    return np.array([f.volume_gradient(x / f.length) for f in model.fams])


def force_range(model: BundleModel, force) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """At the contraction the load takes for each bundle force [N] (a float or an array): the
    lowest and highest force [N] the bundle holds there at rest (every unit at tank, every unit
    at supply pressure), and whether every FAM gives force there (dV/dx > 0)."""
    force = np.asarray(force, float)
    x = np.broadcast_to(np.asarray(model.load.rest_contraction_for(force), float), force.shape)
    grads = volume_gradients(model, x)
    total = grads.sum(axis=0)
    return model.tank_pressure * total, model.supply_pressure * total, np.all(grads > 0, axis=0)


def static_reach(model: BundleModel) -> float:
    """The largest bundle force [N] held at rest, every unit at supply pressure: the root of
    ``P_s sum_k dV_k/dx(x(F)) = F``, x(F) the load's contraction for F (the left side falls as
    F grows: the load contracts, the FAMs weaken), by bisection."""
    def excess(f: float) -> float:
        _, hi, gives = force_range(model, f)
        return float(hi) - f if bool(gives) else -abs(f) - 1.0
    lo = 0.0
    for _ in range(60):                        # a force the bundle exceeds (its floor)
        if excess(lo) > 0.0:
            break
        lo = -2.0 * abs(lo) - 1.0
    hi = max(float(force_range(model, lo)[1]), lo + 1.0)    # the FAMs only weaken beyond lo
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if excess(mid) > 0.0 else (lo, mid)
        if hi - lo <= 1e-9 * max(abs(hi), 1.0):
            break
    return lo


def check_reach(model: BundleModel, reference: Reference, horizon: float,
                section: str = "ocp") -> None:
    """Refuse a force reference [N] that leaves the bundle's static reach anywhere on
    [0, horizon] [s] (checked on a fine grid with the reference's extrema): one line naming the
    time and the reach. Raises ProblemError."""
    t = fine_times(reference, horizon)
    force = np.asarray(reference(t), float)
    lo, hi, gives = force_range(model, force)
    slack = 1e-9 * max(float(np.max(np.abs(force))), 1.0)
    if not gives.all():
        i = int(np.argmin(gives))
        x = float(model.load.rest_contraction_for(force[i]))
        raise ProblemError(f"[{section}] reference force {force[i]:.4g} N at t = {t[i]:.4g} s needs "
                           f"a contraction of {x * 1e3:.4g} mm, where the FAMs give no force")
    above, below = force > hi + slack, force < lo - slack
    if above.any():
        i, j = int(np.argmax(above)), int(np.argmax(force))
        raise ProblemError(
            f"[{section}] reference rises above the bundle's static reach of "
            f"{static_reach(model):.4g} N (every unit at supply pressure "
            f"{describe(model.supply_pressure, 'pressure')}) from t = {t[i]:.4g} s, to {force[j]:.4g} N at "
            f"t = {t[j]:.4g} s")
    if below.any():
        i, j = int(np.argmax(below)), int(np.argmin(force))
        raise ProblemError(
            f"[{section}] reference falls below the bundle's static reach of {float(lo[i]):.4g} N "
            f"(every unit at tank pressure {describe(model.tank_pressure, 'pressure')}) from t = {t[i]:.4g} s, "
            f"to {force[j]:.4g} N at t = {t[j]:.4g} s")


def check_rest_contraction(model: BundleModel, contraction: float, start: str) -> None:
    """Refuse a start whose plate rests at a ``contraction`` [m] outside the FAMs' range (the
    model's bounds on it): a mass-spring preload that no unit pressure balances there, ``start``
    saying which start it is. Raises ProblemError naming the load's keys."""
    if "contraction" not in model.state_names:
        return
    lower, upper = model.contraction_range
    if lower <= contraction <= upper:
        return
    load = model.load
    if not np.isfinite(contraction):
        raise ProblemError(f"[load] preload = {load.preload:.4g} N with stiffness = "
                           f"{load.stiffness:.4g} N/m has no rest {start}: no contraction in the "
                           f"FAMs' range {lower * 1e3:.4g} to {upper * 1e3:.4g} mm balances it "
                           f"(the units' pressure must be able to hold the preload)")
    raise ProblemError(f"[load] preload = {load.preload:.4g} N with stiffness = {load.stiffness:.4g} N/m "
                       f"puts the plate at rest at a contraction of {contraction * 1e3:.4g} mm "
                       f"{start}, outside the FAMs' range {lower * 1e3:.4g} to "
                       f"{upper * 1e3:.4g} mm")


def check_command_reach(model: BundleModel, reference: Reference, horizon: float,
                        command_bound: float, section: str = "ocp") -> None:
    """Refuse a reference above what the units a command-driven spool can open to supply hold
    at rest: its spool settles at ``gain * command_bound`` at most [m], and a unit whose supply
    port opens beyond that (an ORV's later units) stays at tank. Raises ProblemError."""
    spool = model.spool
    if spool.velocity_controlled:
        return
    reach = spool.gain * command_bound
    opens = np.array([model.valve.supply_edge(k) < reach for k in range(model.units)])
    if opens.all():
        return
    t = fine_times(reference, horizon)
    force = np.asarray(reference(t), float)
    x = np.broadcast_to(np.asarray(model.load.rest_contraction_for(force), float), force.shape)
    grads = volume_gradients(model, x)
    top = model.supply_pressure * grads[opens].sum(axis=0) + model.tank_pressure * grads[~opens].sum(axis=0)
    above = force > top + 1e-9 * max(float(np.max(np.abs(force))), 1.0)
    if above.any():
        i = int(np.argmax(force - top))        # (where it is beyond by the most)
        shut = ", ".join(str(k + 1) for k in np.flatnonzero(~opens))
        raise ProblemError(
            f"[{section}] reference force {force[i]:.4g} N at t = {t[i]:.4g} s is beyond what the "
            f"spool can open: [valve] gain x [ocp] command_bound puts it at {reach * 1e3:.4g} mm at "
            f"most, where unit(s) {shut} stay at tank ({float(top[i]):.4g} N at rest there)")


def hold(model: BundleModel, force: float, *, strict: bool = True) -> StaticState:
    """Pressures that hold bundle ``force`` [N] at rest, units recruited in order.

    ``strict``: refuse a force outside the bundle's static reach (else clip to it).
    """
    x = load_contraction(model, force)
    grads = volume_gradients(model, x)
    ps, pt = model.supply_pressure, model.tank_pressure
    if np.any(grads <= 0):
        raise ProblemError(f"[ocp] reference force {force:.4g} N needs a contraction of "
                           f"{x * 1e3:.4g} mm, where the FAMs give no force")
    lo, hi = pt * grads.sum(), ps * grads.sum()
    if strict and not lo - 1e-9 <= force <= hi + 1e-9:
        raise ProblemError(f"[ocp] reference force {force:.4g} N must be within the bundle's "
                           f"static reach {lo:.4g} to {hi:.4g} N at that contraction")
    pressure = np.full(len(grads), pt)
    need = min(max(force, lo), hi) - lo
    partial = len(grads) - 1
    for k, g in enumerate(grads):
        add = min(need, (ps - pt) * g)
        pressure[k] = pt + add / g
        need -= add
        if pressure[k] < ps - 1e-9 * ps:
            partial = k
            break
    return StaticState(pressure, partial, x)


def holding_spools(model: BundleModel, state: StaticState) -> list[float]:
    """Spool positions [m] that hold ``state``: the ORV at the partial unit's switch point
    (earlier ports open to supply, later ones to tank); each MVS valve where the ORV would put
    it, ``(partial - k)(w + lap)``: recruited units open to supply, the partial one closed, the
    rest open to tank. Both hold the same pressures, so ORV and MVS start alike."""
    return model.valve.holding_spools(state.partial)


def rest_state(model: BundleModel, state: StaticState) -> np.ndarray:
    """The full state vector [SI] of a static state (spools still, the load at rest)."""
    spools = holding_spools(model, state)
    return model.state_vector(spool=spools, pressure=state.pressure,
                              contraction=model.rest_contraction(state.pressure))


def _static_path(model: BundleModel, reference: Reference, horizon: float):
    """Along the static states holding F_ref(t): the times [s], each unit's pressure [Pa], the
    rate of its fluid volume (V_k + V_dead)(1 + beta (P_k - P_T)) [m^3/s] (its displacement and
    the fluid's compression), and the volume rate per unit of orifice flow (1 for a liquid;
    for air, m^3/s per kg/s at the unit's pressure): rate / per_flow is the orifices' own flow."""
    t = fine_times(reference, horizon, samples=2001)
    force = np.asarray(reference(t), float)
    n = model.units
    volume, pressure = np.zeros((n, len(t))), np.zeros((n, len(t)))
    for i, f in enumerate(force):
        st = hold(model, float(f), strict=False)
        pressure[:, i] = st.pressure
        for k, fam in enumerate(model.fams):
            volume[k, i] = float(fam.volume(st.contraction / fam.length)) + fam.dead_volume
    capacitance = np.array(model.fluid.capacitance(volume, pressure), float)
    rate = np.gradient(volume, t, axis=1) + capacitance * np.gradient(pressure, t, axis=1)
    # in the orifices' own flow (volume for a liquid, mass for air: V-rate = volume_flow(G, p))
    per_flow = np.array(model.fluid.volume_flow(1.0, pressure), float)
    return t, pressure, rate, per_flow


def flow_demand(model: BundleModel, reference: Reference, horizon: float) -> tuple[float, float]:
    """The largest flow (the orifices' own: m^3/s for a liquid, kg/s for air) the valve's
    supply side must deliver to follow ``reference`` quasi-statically, and when [s]: the sum
    of the pressurised units' volume rates along the static path (:func:`_static_path`; a
    unit at tank pressure fills from the tank). A load's inertia can delay the displacement a
    little, not avoid it."""
    t, pressure, rate, per_flow = _static_path(model, reference, horizon)
    fed = pressure > model.tank_pressure + 1e-6 * (model.supply_pressure - model.tank_pressure)
    demand = np.where(fed, np.maximum(rate, 0.0) / per_flow, 0.0).sum(axis=0)
    k = int(np.argmax(demand))
    return float(demand[k]), float(t[k])


def vent_demand(model: BundleModel, reference: Reference, horizon: float) -> tuple[float, int, float]:
    """The largest flow (the orifices' own) one unit must vent to tank to follow ``reference``
    quasi-statically, which unit, and when [s] (:func:`_static_path`)."""
    t, _, rate, per_flow = _static_path(model, reference, horizon)
    out = np.maximum(-rate, 0.0) / per_flow
    k, i = np.unravel_index(int(np.argmax(out)), out.shape)
    return float(out[k, i]), int(k), float(t[i])


def vent_capacity(model: BundleModel) -> float:
    """The most flow (m^3/s, or kg/s for air) one unit vents: its tank port fully open, the
    unit at supply pressure (an upper bound: it vents from lower pressures)."""
    ports = model.valve.ports
    return float(ports.flow(ports.port_width, model.supply_pressure, model.tank_pressure))


def open_feed_inflows(model: BundleModel, chambers: tuple[tuple[int, ...], ...]) -> np.ndarray:
    """Inflow into each unit (m^3/s, or kg/s for air) through the model's own feed with every
    port of ``chambers`` fully open (opening w) into units at tank pressure, supply pressure
    upstream; the chamber pressures (if the feed has them) solved from their residuals by
    bisection (each decreases strictly in its own chamber pressure)."""
    import casadi as ca

    ports, feed = model.valve.ports, model.valve.feed
    n = sum(len(c) for c in chambers)
    ps, pt = model.supply_pressure, model.tank_pressure
    pn = ca.SX.sym("pn", feed.algebraic_count(chambers))
    flows = feed.feed(ports, chambers, [ports.port_width] * n, [pt] * n, ca.vertsplit(pn), ps)
    inflow = ca.Function("inflow", [pn], [ca.vertcat(*flows.inflow)])
    if pn.numel() == 0:
        return np.array(inflow(ca.DM(0, 1))).ravel()
    residual = ca.Function("residual", [pn], [ca.vertcat(*flows.residual)])
    lo, hi = np.full(pn.numel(), min(ps, pt)), np.full(pn.numel(), max(ps, pt))
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        up = np.array(residual(mid)).ravel() > 0.0
        lo, hi = np.where(up, mid, lo), np.where(up, hi, mid)
        if np.max(hi - lo) < 1e-9 * (ps - pt):
            break
    return np.array(inflow(0.5 * (lo + hi))).ravel()


def supply_capacity(model: BundleModel) -> float:
    """The most flow (m^3/s, or kg/s for air) the valve passes from supply: every supply port
    fully open into units at tank pressure."""
    return float(open_feed_inflows(model, model.valve.chambers).sum())


def flow_warnings(model: BundleModel, reference: Reference, horizon: float) -> list[str]:
    """A warning line for each way the reference asks for more flow than the valve passes:
    into the bundle (every supply port fully open) and out of one unit (its tank port fully
    open from supply pressure); both bounds are generous, so a line means the band or the
    reference cannot be followed, not that it can."""
    scale, unit = (6e4, "L/min") if model.fluid.kind == "liquid" else (1e3, "g/s")

    def amount(q: float) -> str:
        return f"{q * scale:.3g} {unit}"

    after = " (expect tracking errors; a min-energy band cannot hold)"
    out = []
    demand, when = flow_demand(model, reference, horizon)
    capacity = supply_capacity(model)
    if demand > capacity:
        out.append(f"the reference asks for more flow than the valve passes: {amount(demand)} at "
                   f"t = {when:.4g} s to follow it at rest, {amount(capacity)} with every supply "
                   f"port fully open" + after)
    vent, k, when = vent_demand(model, reference, horizon)
    capacity = vent_capacity(model)
    if vent > capacity:
        out.append(f"the reference falls faster than the valve vents: unit {k + 1} must pass "
                   f"{amount(vent)} to tank at t = {when:.4g} s to follow it at rest, "
                   f"{amount(capacity)} through its tank port fully open from supply pressure"
                   + after)
    return out
