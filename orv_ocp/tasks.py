"""Tasks: a bundle model and an ``[ocp]`` table become an optimal control problem.

``force-tracking``:  minimise  the tracking cost of :mod:`orv_ocp.objective` (shared with the
                     MPC step) + energy_weight * E_supply / E_scale
``min-energy``:      minimise  E_supply / E_scale + (rate_weight / n_u) * sum_k |du_k / u_scale|^2
                     subject to |F - F_ref| <= tolerance at every grid point after t = 0,
                     hard; made elastic (:data:`BAND_PENALTY`) by the solve strategy when
                     IPOPT fails on it: where the band cannot hold, the solve then reports by
                     how much it is missed, and when, instead of failing blind.
Both: optional ``end`` targets on named states, bounds on spool stroke, spool velocity or
command, and pressures. E_scale = P_s * sum_k V_k(0), the energy to fill the bundle once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import casadi as ca
import numpy as np

from .checks import Section
from .errors import ProblemError
from .ipopt_check import check_ipopt_options
from .objective import TrackingCost
from .physics.bundle import BundleModel
from .physics.energy import ENERGY_KEYS
from .problem import Problem
from .quantities import describe
from .reference import Reference, Sine, Steps, Table, fine_times, parse_reference, peak
from .statics import (check_command_reach, check_reach, check_rest_contraction, flow_warnings,
                      hold, rest_state)
from .transcription import SCHEMES, DirectCollocation, OptimalControlProblem
from .validity import ATMOSPHERE

OBJECTIVES = ("force-tracking", "min-energy")
INITIAL_STATES = ("reference", "rest")
CROSSFLOW_GATES = ("smooth", "exact")
#: ``[ocp] opening_smoothing`` at most this share of the port width.
SMOOTHING_SHARE, SMOOTHING_RULE = 0.25, "between 0 and a quarter of [valve] port_width"
#: ``[ocp] continuation``'s range (the stand-ins' widening factor).
CONTINUATION_RANGE = (1.0, 1e4)
#: rho of the elastic force band (min-energy), where the solve strategy makes the band elastic:
#: the cost of missing the band by one force scale for the whole horizon, against an energy
#: objective of order one (a few fillings of the bundle). An exact penalty binds the band
#: wherever it can hold once rho exceeds the band's multipliers; the strategy raises it where a
#: solution still misses the band.
BAND_PENALTY = 1e4
#: The solve strategy's first solve widens the valve's numerical stand-ins (the spool's friction
#: stand-in, without its stiction) this many times, then raises the stiction at the problem's
#: width from that optimum (benchmarks/README.md, "Continuation on the hysteresis smoothing",
#: and session o).
CONTINUATION = 10.0
#: [ocp] spool_scale's default: the model's own scales (benchmarks/README.md, "The spool's
#: scale in the NLP": 0.1 verified two of seed 7's ideal-spool battery cases that ran out of
#: time at 1, and lost one verified case in each of seeds 1 and 7)
SPOOL_SCALE = 1.0
SPOOL_SCALE_RANGE, SPOOL_SCALE_RULE = (1e-6, 1.0), "between 1e-6 and 1"
#: A slack above this (in force scales) means the band did not hold.
BAND_SLACK_LIMIT = 1e-5


@dataclass(frozen=True)
class OCPSettings:
    """The validated ``[ocp]`` table, SI units."""

    objective: str
    horizon: float
    intervals: int
    degree: int
    scheme: str
    grid: tuple[float, ...] | None
    reference: Reference
    force_scale: float
    energy_weight: float
    rate_weight: float
    tolerance: float
    initial: str
    end: dict[str, float]
    pressure_min: float | None
    pressure_max: float | None
    command_bound: float
    crossflow_gate: str
    crossflow_width: float
    opening_smoothing: float
    verify_tolerance: float
    feedforward: bool
    compile: bool = True
    solver: dict[str, Any] = field(default_factory=dict)
    refinements: int = 2
    #: the elastic band's rho (min-energy; 0: a hard band); set by the solve strategy, not
    #: a file key
    band_penalty: float = 0.0
    #: set by mesh refinement, not by a problem file: interval k keeps interval k-1's control
    control_hold: tuple[bool, ...] | None = None
    #: the solve strategy's first solve: the valve's numerical stand-ins (the spool's friction
    #: stand-in) this many times wider and without stiction (:meth:`~orv_ocp.problem.ValveSpec.
    #: widened`), then the stiction raised from that optimum; 1 turns it off
    continuation: float = CONTINUATION
    #: set by the solve strategy, not by a problem file: this NLP's stand-ins are this many
    #: times wider than the problem's (1: the problem's own)
    widen: float = 1.0
    #: set by the solve strategy, not by a problem file: the friction stand-in's stiction, where
    #: no widening (``widen``) drops it (1: the problem's stand-in; :meth:`~orv_ocp.physics.
    #: spool.DynamicSpool.friction`)
    stiction: float = 1.0
    #: set by the solve strategy, not by a problem file: the spool's friction f_hs times this
    #: (1: the problem's; 0: none, the continuation's first NLP, whose spool the friction
    #: compensation then carries onto the problem's: :func:`~orv_ocp.strategy.compensated`)
    friction: float = 1.0
    #: set by the solve strategy, not by a problem file: the continuation's route is the spool
    #: without friction, then the problem's from that optimum, its commands compensated
    #: (:func:`~orv_ocp.strategy.compensated`), instead of the widened stand-in's stiction steps
    compensated: bool = False
    #: the objective's size, which IPOPT measures it against: it sees J / objective_scale, and
    #: its absolute tolerances (tol 1e-6, acceptable_tol 1e-4) apply to that. 1: unscaled.
    #: A force-tracking optimum costs 1e-8 to 1e-3, below those tolerances; 1e-6 (the cost of
    #: an rms error of 0.1 % of the force scale) reached lower objectives on 12 of the
    #: battery's 23 tracking cases, by up to 280x, and higher ones on 6, at the same median
    #: time: not the default (benchmarks/README.md, "Objective scale")
    objective_scale: float = 1.0
    #: the NLP's scale of the spools' states, as a fraction of their own (the port width w,
    #: and w w_v for a dynamic spool's velocity; :func:`nlp_state_scale`): an oversized valve
    #: meters through openings far below w. The replay's deviation keeps the model's scales.
    spool_scale: float = SPOOL_SCALE


#: Every key an ``[ocp]`` table may hold.
#: (The solve strategy's own fields are no file key.)
STRATEGY_FIELDS = ("band_penalty", "control_hold", "widen", "stiction", "friction",
                   "compensated")
OCP_KEYS = tuple(f.name for f in fields(OCPSettings) if f.name not in STRATEGY_FIELDS)


def parse_settings(problem: Problem, table: dict | None = None) -> OCPSettings:
    """Read ``[ocp]`` (or ``table``) of a problem (the one it was loaded with, if any).
    Raises ProblemError naming the key."""
    if table is None and problem.ocp is not None:
        return problem.ocp
    raw = problem.raw.get("ocp") if table is None else table
    if raw is None:
        raise ProblemError("[ocp] is required to solve (missing)")
    sec = Section("ocp", raw, keys=OCP_KEYS)
    objective = sec.choice("objective", OBJECTIVES)
    horizon = sec.positive("horizon", "time")
    intervals = sec.integer("intervals", 100, minimum=1, maximum=100_000)
    degree = sec.integer("degree", 3, minimum=1, maximum=9)
    scheme = sec.choice("scheme", SCHEMES, "radau")
    grid = None
    if sec.has("grid"):
        rows = sec.raw("grid")
        if not isinstance(rows, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in rows):
            raise ProblemError(f"[ocp] grid must be a list of times in s (got {rows!r})")
        grid = tuple(float(v) for v in rows)
        if len(grid) != intervals + 1 and not sec.has("intervals"):
            intervals = len(grid) - 1
        try:
            DirectCollocation(intervals=intervals, degree=degree, scheme=scheme,
                              grid=np.array(grid)).time_grid(horizon)
        except ProblemError as exc:         # (the transcription knows no file sections)
            raise ProblemError(f"[ocp] {exc}") from None
    if not problem.model_has_force:
        raise ProblemError(f"[ocp] objective {objective} needs a load with a force: isometric "
                           f"or mass-spring (got [load] kind = {problem.load.kind!r})")
    base = problem.source.parent if problem.source else None
    reference = parse_reference(sec.raw("reference"), base, horizon=horizon)
    ref_peak = peak(reference, horizon)
    force_scale = sec.positive("force_scale", "force", max(ref_peak, 1.0))
    tolerance = sec.positive("tolerance", "force", 0.02 * max(ref_peak, 1.0))
    initial = sec.choice("initial", INITIAL_STATES, "reference")
    end_raw = sec.raw("end", {})
    if not isinstance(end_raw, dict):
        raise ProblemError(f"[ocp] end must be a table of state names to values (got {end_raw!r})")
    if end_raw:         # (read on loading like every key: the names and units now)
        end_values(problem.model(), end_raw)
    # (absolute zero is -atmosphere gauge: no fluid's pressure goes below it)
    air = getattr(problem, "air", None)
    vacuum = -(air.atmosphere if air is not None else ATMOSPHERE)
    pmin = sec.quantity("pressure_min", "pressure", None, rule=lambda p: p > vacuum,
                        rule_text=f"above absolute zero, {vacuum / 1e3:.6g} kPa gauge"
                        ) if sec.has("pressure_min") else None
    pmax = sec.quantity("pressure_max", "pressure", None) if sec.has("pressure_max") else None
    if pmin is not None and pmax is not None and pmin >= pmax:
        raise ProblemError(f"[ocp] pressure_min must be below pressure_max (got {describe(pmin, 'pressure')} "
                           f">= {describe(pmax, 'pressure')})")
    solver = sec.raw("solver", {})
    if not isinstance(solver, dict):
        raise ProblemError(f"[ocp] solver must be a table of IPOPT options (got {solver!r})")
    check_ipopt_options(solver)
    settings = OCPSettings(
        objective=objective, horizon=horizon, intervals=intervals, degree=degree, scheme=scheme,
        grid=grid, reference=reference, force_scale=force_scale,
        energy_weight=sec.nonnegative("energy_weight", "dimensionless", 0.0),
        rate_weight=sec.nonnegative("rate_weight", "dimensionless", 1e-6),
        tolerance=tolerance, initial=initial, end=dict(end_raw),
        pressure_min=pmin, pressure_max=pmax,
        command_bound=sec.positive("command_bound", "dimensionless", 1.0),
        crossflow_gate=sec.choice("crossflow_gate", CROSSFLOW_GATES, "smooth"),
        crossflow_width=sec.positive("crossflow_width", "length", problem.valve.crossflow_width),
        opening_smoothing=sec.quantity(
            "opening_smoothing", "length", 0.01 * problem.valve.port_width,
            rule=lambda e: 0 <= e <= SMOOTHING_SHARE * problem.valve.port_width,
            rule_text=SMOOTHING_RULE),
        verify_tolerance=sec.positive("verify_tolerance", "dimensionless", 0.1),
        feedforward=sec.boolean("feedforward", True),
        compile=sec.boolean("compile", True),
        solver=dict(solver),
        refinements=sec.integer("refinements", 2, minimum=0, maximum=6),
        continuation=sec.quantity("continuation", "dimensionless", CONTINUATION,
                                  rule=lambda f: CONTINUATION_RANGE[0] <= f <= CONTINUATION_RANGE[1],
                                  rule_text="between 1 and 1e4"),
        objective_scale=sec.positive("objective_scale", "dimensionless", 1.0),
        spool_scale=sec.quantity("spool_scale", "dimensionless", SPOOL_SCALE,
                                 rule=lambda f: SPOOL_SCALE_RANGE[0] <= f <= SPOOL_SCALE_RANGE[1],
                                 rule_text=SPOOL_SCALE_RULE),
    )
    sec.done()
    return settings


#: Settings a script may set by ``dataclasses.replace``, with the rule each must meet (the
#: file route's rules; :func:`check_settings`).
_POSITIVE = ("horizon", "force_scale", "tolerance", "command_bound", "crossflow_width",
             "verify_tolerance", "objective_scale")
_NONNEGATIVE = ("energy_weight", "rate_weight", "band_penalty")
_CHOICES = {"objective": OBJECTIVES, "scheme": SCHEMES, "initial": INITIAL_STATES,
            "crossflow_gate": CROSSFLOW_GATES}


def check_settings(s: OCPSettings, problem: Problem) -> None:
    """ProblemError naming the first setting of ``s`` that breaks its ``[ocp]`` rule: the
    route of settings made in a script (``dataclasses.replace(problem.ocp, ...)``), which no
    file parser saw."""
    def refuse(key: str, value, rule: str):
        raise ProblemError(f"[ocp] {key} must be {rule} (got {value!r})")

    def number(key: str) -> float:
        value = getattr(s, key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            refuse(key, value, "a finite number in SI units")
        return float(value)

    for key in _POSITIVE:
        if number(key) <= 0:
            refuse(key, getattr(s, key), "positive")
    for key in _NONNEGATIVE:
        if number(key) < 0:
            refuse(key, getattr(s, key), "zero or positive")
    for key, options in _CHOICES.items():
        if getattr(s, key) not in options:
            refuse(key, getattr(s, key), "one of " + ", ".join(map(repr, options)))
    for key, low, high in (("intervals", 1, 100_000), ("degree", 1, 9), ("refinements", 0, 6)):
        value = getattr(s, key)
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            refuse(key, value, f"a whole number from {low} to {high}")
    if not 0 <= number("opening_smoothing") <= SMOOTHING_SHARE * problem.valve.port_width:
        refuse("opening_smoothing", s.opening_smoothing, SMOOTHING_RULE)
    if not CONTINUATION_RANGE[0] <= number("continuation") <= CONTINUATION_RANGE[1]:
        refuse("continuation", s.continuation, "between 1 and 1e4")
    if not SPOOL_SCALE_RANGE[0] <= number("spool_scale") <= SPOOL_SCALE_RANGE[1]:
        refuse("spool_scale", s.spool_scale, SPOOL_SCALE_RULE)
    for key in ("pressure_min", "pressure_max"):
        if getattr(s, key) is not None:
            number(key)
    if s.pressure_min is not None and s.pressure_max is not None and s.pressure_min >= s.pressure_max:
        refuse("pressure_min", s.pressure_min, f"below pressure_max ({s.pressure_max!r})")
    if not isinstance(s.reference, (Sine, Steps, Table)):
        refuse("reference", s.reference, "a reference (orv_ocp.reference: Sine, Steps or Table)")
    if isinstance(s.reference, Table) and s.reference.t[-1] < s.horizon * (1.0 - 1e-9):
        refuse("horizon", s.horizon, f"within the CSV reference, which ends at t = {s.reference.t[-1]:g} s")
    for key in ("feedforward", "compile"):
        if not isinstance(getattr(s, key), bool):
            refuse(key, getattr(s, key), "true or false")
    if not isinstance(s.end, dict):
        refuse("end", s.end, "a table of state names to values")
    if not isinstance(s.solver, dict):
        refuse("solver", s.solver, "a table of IPOPT options")
    check_ipopt_options(s.solver)


@dataclass
class Task:
    """A problem's OCP, ready to transcribe: the model (with the NLP's crossflow gate), the
    settings, the continuous-time OCP and the initial state."""

    problem: Problem
    settings: OCPSettings
    model: BundleModel
    ocp: OptimalControlProblem
    x0: np.ndarray
    energy_scale: float
    #: what the task asks that the bundle may not deliver (e.g. more flow than the valve passes)
    warnings: list[str] = field(default_factory=list)
    #: those of them that say the reference asks for more flow than the valve passes
    #: (:func:`~orv_ocp.statics.flow_warnings`, generous bounds: a min-energy band cannot hold)
    beyond_valve: list[str] = field(default_factory=list)

    def method(self) -> DirectCollocation:
        return collocation_method(self.settings)

    def reference_at(self, t) -> np.ndarray:
        return np.asarray(self.settings.reference(t), float)

    def band_miss(self, slacks: np.ndarray) -> float:
        """How far [N] an elastic band's ``slacks`` (ns, N) say the band is missed (0 for none)."""
        return float(np.max(slacks)) * self.settings.force_scale if slacks.size else 0.0

    def path_violation(self, t_grid: np.ndarray, slacks: np.ndarray) -> str:
        """Why a solution is no solution of the task when its elastic path constraint's
        ``slacks`` (ns, N) at ``t_grid[1:]`` exceed :data:`BAND_SLACK_LIMIT`, else ""."""
        if slacks.size == 0 or float(np.max(slacks)) <= BAND_SLACK_LIMIT:
            return ""
        k = int(np.argmax(slacks.max(axis=0)))
        s = self.settings
        missed = self.band_miss(slacks)
        share = float(np.mean(slacks.max(axis=0) > BAND_SLACK_LIMIT))
        return (f"infeasible: the band |F - F_ref| <= {s.tolerance:.4g} N does not hold; the "
                f"least-violating trajectory found misses it by up to {missed:.4g} N, at "
                f"t = {t_grid[k + 1]:.4g} s, on {100 * share:.0f} % of the grid (widen "
                f"[ocp] tolerance or ask for a slower reference)")


def end_values(model: BundleModel, end: dict) -> dict[str, float]:
    """``[ocp] end``'s values [SI] by state name; ProblemError for a state the model lacks or a
    value not of the state's dimension."""
    out = {}
    for name, value in end.items():
        if name not in model.state_names:
            raise ProblemError(f"[ocp] end has an unknown state {name!r} (states: "
                               f"{', '.join(model.state_names)})")
        dimension = model.states[model.index(name)].dimension
        out[name] = Section("ocp.end", {name: value}).quantity(name, dimension)
    return out


def collocation_method(s: OCPSettings) -> DirectCollocation:
    """The transcription the settings ask for (grid, degree, scheme, refined control holds)."""
    return DirectCollocation(intervals=s.intervals, degree=s.degree, scheme=s.scheme,
                             grid=None if s.grid is None else np.array(s.grid), hold=s.control_hold)


#: The reference's departure from its own interpolation through the NLP's points (grid and
#: collocation) that gets a warning, as a fraction of its peak.
RESOLUTION_FRACTION = 0.05


def _resolution_warnings(s: OCPSettings, method: DirectCollocation) -> list[str]:
    """A warning when the grid is too coarse for the reference: the NLP sees F_ref only at its
    grid and collocation points, and between them the reference (a sine, a CSV, steps that rise
    over a time) departs from the line through them by more than ``RESOLUTION_FRACTION`` of its
    peak (steps with rise_time 0 are discontinuous: no grid resolves them, and they say so)."""
    if isinstance(s.reference, Steps) and s.reference.rise_time <= 0:
        return []
    points = method.sample_times(s.horizon)
    fine = np.union1d(fine_times(s.reference, s.horizon), points)
    values = np.asarray(s.reference(fine), float)
    miss = np.abs(values - np.interp(fine, points, np.asarray(s.reference(points), float)))
    scale = max(peak(s.reference, s.horizon), 1.0)
    k = int(np.argmax(miss))
    if miss[k] <= RESOLUTION_FRACTION * scale:
        return []
    longest = float(np.max(np.diff(method.time_grid(s.horizon))))
    return [f"the grid is coarse for the reference: between the NLP's points it departs by up to "
            f"{miss[k]:.4g} N ({100 * miss[k] / scale:.3g} % of its peak) from the line through them, "
            f"at t = {fine[k]:.4g} s, and the NLP neither tracks nor bounds the force there "
            f"(intervals up to {longest:.4g} s: raise [ocp] intervals)"]


def _ignored_weight(s: OCPSettings) -> list[str]:
    """``energy_weight`` is force-tracking's weight on the supply energy: with min-energy, whose
    objective is that energy itself, it does nothing (a warning: a sweep over ``ocp.objective``
    keeps its base's weight)."""
    if s.objective == "min-energy" and s.energy_weight:
        return [f"[ocp] energy_weight = {s.energy_weight:g} is ignored: objective = \"min-energy\" "
                f"minimises the supply energy itself"]
    return []


def _isotonic_warnings(model: BundleModel, s: OCPSettings) -> list[str]:
    """An isotonic load (mass-spring, stiffness 0) holds only its preload at rest: a reference
    away from it moves the plate on (a lift accelerates, then brakes), and an initial state
    "at the reference" is the preload's; a warning line for each where the reference is not it."""
    load = model.load
    if getattr(load, "kind", "") != "mass-spring" or load.stiffness > 0:
        return []
    t = np.linspace(0.0, s.horizon, 2001)
    force = np.asarray(s.reference(t), float)
    slack = max(s.tolerance, 1e-6 * max(abs(load.preload), 1.0))
    out = []
    if s.initial == "reference" and abs(force[0] - load.preload) > slack:
        out.append(f"[ocp] initial = \"reference\": the isotonic load (stiffness 0) holds only its "
                   f"preload {load.preload:.4g} N at rest, so the run starts there, not at "
                   f"F_ref(0) = {force[0]:.4g} N")
    away = np.abs(force - load.preload) > slack
    if away.mean() > 0.5:
        out.append(f"the reference is away from the isotonic load's preload {load.preload:.4g} N on "
                   f"{100 * away.mean():.0f} % of the horizon: at rest the load holds only that, so "
                   f"the plate accelerates wherever the force differs (expect tracking errors)")
    return out


def build_task(problem: Problem, settings: OCPSettings | None = None) -> Task:
    """The OCP of ``problem``'s ``[ocp]`` table (or of ``settings``).

    The NLP uses the problem's own model when it is smooth as stated (a radial clearance, no
    seed crossflow gate); only a sharp-edged seed valve gets the NLP's smoothing (the ``[ocp]``
    keys crossflow_gate, crossflow_width, opening_smoothing), and its replay then tells
    whether the optimum holds without it."""
    if not isinstance(problem, Problem):
        raise TypeError(f"build_task takes a Problem (orv_ocp.load(path), orv_ocp.from_dict(table)) "
                        f"(got {type(problem).__name__})")
    if settings is not None and not isinstance(settings, OCPSettings):
        raise TypeError(f"build_task's settings must be an OCPSettings (problem.ocp, or "
                        f"dataclasses.replace of it) (got {type(settings).__name__})")
    if settings is not None:
        check_settings(settings, problem)
    s = settings or parse_settings(problem)
    overrides = problem.valve.widened(s.widen)
    if s.stiction != 1.0 and problem.valve.friction_stand_in:
        overrides.setdefault("stiction", s.stiction)
    if s.friction != 1.0 and problem.valve.friction_stand_in:
        overrides["hysteresis"] = s.friction * problem.valve.hysteresis
    if not problem.smoothing_free:
        overrides.update(crossflow_gate=s.crossflow_gate, crossflow_width=s.crossflow_width,
                         opening_smoothing=s.opening_smoothing)
    model = problem.model(**overrides)
    check_reach(model, s.reference, s.horizon)
    check_command_reach(model, s.reference, s.horizon, s.command_bound)
    beyond_valve = flow_warnings(model, s.reference, s.horizon)
    flow = (beyond_valve + _isotonic_warnings(model, s)
            + _resolution_warnings(s, collocation_method(s)) + _ignored_weight(s))
    x, z, u, r = model.x, model.z, model.u, ca.SX.sym("r")
    sig = model.signals(x=x, z=z, u=u)
    force = sig["force"]
    supply_power = sig["power_supply"]
    energy_scale = model.supply_pressure * sum(float(f.volume(0.0)) for f in model.fams)
    cost = TrackingCost.for_model(model, s.force_scale, s.rate_weight)
    error = cost.error(force, r)
    if s.objective == "force-tracking":
        integrand = cost.integrand(force, r, s.horizon) + s.energy_weight * supply_power / energy_scale
    else:
        integrand = supply_power / energy_scale
    terms = ca.vertcat((force - r) ** 2 / s.horizon, sig["power"])
    lagrange = ca.Function("L", [x, z, u, r], [integrand])
    lagrange_terms = ca.Function("terms", [x, z, u, r], [terms])

    x_lb, x_ub = state_bounds(model, s)
    u_lb = np.array([v.lower for v in model.controls])
    u_ub = np.array([v.upper for v in model.controls])
    if all(v.unit == "1" for v in model.controls):     # commands: the [ocp] command bound
        u_lb, u_ub = -s.command_bound * np.ones(len(u_lb)), s.command_bound * np.ones(len(u_ub))
    u_scale = np.full(len(model.controls), cost.control_scale)
    path = path_lb = path_ub = None
    path_penalty = 0.0
    if s.objective == "min-energy":
        path = ca.Function("path", [x, u, r], [error])
        band = s.tolerance / s.force_scale
        path_lb, path_ub = np.array([-band]), np.array([band])
        path_penalty = s.band_penalty
    terminal = terminal_lb = terminal_ub = None
    if s.end:
        rows, values = [], []
        for name, v in end_values(model, s.end).items():
            var, value = model.states[model.index(name)], s.end[name]
            i = model.index(name)
            if not x_lb[i] <= v <= x_ub[i]:
                raise ProblemError(f"[ocp] end {name} = {value!r} must lie within the state's bounds, "
                                   f"{describe(x_lb[i], var.dimension)} to "
                                   f"{describe(x_ub[i], var.dimension)}")
            rows.append((x[model.index(name)] - v) / var.scale)
            values.append(0.0)
        terminal = ca.Function("terminal", [x], [ca.vertcat(*rows)])
        terminal_lb = terminal_ub = np.array(values)

    z_lb, z_ub = _bounds(model.algebraics, s)
    ocp = OptimalControlProblem(
        ode=model.ode, lagrange=lagrange, horizon=s.horizon, x_scale=nlp_state_scale(model, s.spool_scale),
        u_scale=u_scale, x_lb=x_lb, x_ub=x_ub, u_lb=u_lb, u_ub=u_ub, r_size=1,
        rate_weight=cost.rate_weight_per_control,
        path=path, path_lb=path_lb, path_ub=path_ub, path_penalty=path_penalty, terminal=terminal,
        terminal_lb=terminal_lb, terminal_ub=terminal_ub, lagrange_terms=lagrange_terms,
        term_names=("squared_error", *ENERGY_KEYS),
        alg=model.alg if model.algebraics else None, alg_scale=model.alg_scale,
        z_scale=model.algebraic_scale, z_lb=z_lb, z_ub=z_ub)
    x0 = initial_state(model, s)
    _check_start(model, s, x0, (x_lb, x_ub), (z_lb, z_ub))
    return Task(problem, s, model, ocp, x0, energy_scale, flow, beyond_valve)


def nlp_state_scale(model: BundleModel, spool_scale: float) -> np.ndarray:
    """The NLP's state scales: the model's own (SI), the spools' states times ``spool_scale``."""
    scale = model.state_scale.copy()
    scale[:model.valve.spools * len(model.spool.states_per_spool)] *= spool_scale
    return scale


def _check_start(model: BundleModel, s: OCPSettings, x0: np.ndarray, x_bounds: tuple,
                 z_bounds: tuple) -> None:
    """The initial state within the [ocp] pressure bounds, the unit pressures and a supply
    chamber's (held near supply while its ports are closed) alike; else the NLP has no feasible
    point: the ProblemError names the key, its value and the pressure at the start."""
    start = ("the static state holding F_ref(0)" if s.initial == "reference"
             else "every unit at tank pressure")
    z0 = (model.solve_algebraic(x0[:, None], model.holding_controls(x0)[:, None])[:, 0]
          if model.algebraics else np.zeros(0))
    check_rest_contraction(model, float(x0[model.index("contraction")]) if "contraction" in
                           model.state_names else 0.0, f"in {start} ([ocp] initial = {s.initial!r})")
    chamber = " (the valve's supply chamber, near supply while its ports are closed)"
    for variables, values, (lb, ub), what in ((model.states, x0, x_bounds, ""),
                                              (model.algebraics, z0, z_bounds, chamber)):
        for i, v in enumerate(variables):
            if v.dimension != "pressure" or lb[i] <= values[i] <= ub[i]:
                continue
            key, bound = ("pressure_max", ub[i]) if values[i] > ub[i] else ("pressure_min", lb[i])
            raise ProblemError(f"[ocp] {key} = {describe(bound, 'pressure')} excludes the initial "
                               f"state: {start} ([ocp] initial = {s.initial!r}) has {v.name}{what} "
                               f"at {describe(values[i], 'pressure')} gauge, and the bounds hold from t = 0")


def _bounds(variables, s: OCPSettings) -> tuple[np.ndarray, np.ndarray]:
    """The variables' declared bounds [SI], with ``[ocp] pressure_min/max`` for pressures."""
    lo = np.array([v.lower for v in variables], float)
    hi = np.array([v.upper for v in variables], float)
    for i, v in enumerate(variables):
        if v.dimension == "pressure":
            lo[i] = s.pressure_min if s.pressure_min is not None else lo[i]
            hi[i] = s.pressure_max if s.pressure_max is not None else hi[i]
    return lo, hi


def state_bounds(model: BundleModel, s: OCPSettings) -> tuple[np.ndarray, np.ndarray]:
    """Box bounds [SI] per state, as the model declares them (the spool's travel, pressures
    2 % beyond tank and supply, the FAMs' working range), with the [ocp] pressure bounds."""
    return _bounds(model.states, s)


def initial_state(model: BundleModel, s: OCPSettings) -> np.ndarray:
    """``initial = "reference"``: the static state holding F_ref(0), units recruited in order,
    valves closed; ``"rest"``: every unit at tank pressure, spools at 0."""
    if s.initial == "reference":
        return rest_state(model, hold(model, float(s.reference(0.0))))
    pressure = np.full(model.units, model.tank_pressure)
    return model.state_vector(spool=[0.0] * model.valve.spools, pressure=pressure,
                              contraction=model.rest_contraction(pressure))
