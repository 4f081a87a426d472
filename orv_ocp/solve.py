"""Solve a task's collocation NLP with IPOPT, verify it by replay, report it honestly.

The IPOPT options live here and only here. Every solution is replayed: its piecewise-constant
controls go into the adaptive integrator (CVODES) from the same initial state, and the largest
scaled state deviation from the collocation solution is reported; above the tolerance the
solution is *unverified* and ``success`` is false, whatever IPOPT said.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .compiled import FunctionCompiler, c_compiler
from .errors import ProblemError, SolveError
from .feedforward import feedforward_guess
from .hysteresis import has_hysteresis
from .ipopt_check import check_ipopt_options
from .physics.energy import ENERGY_KEYS, throttling_loss
from .problem import Problem, as_problem
from .simulate import VALIDITY_SAMPLES, integrator_plugin, replay
from .sizing import Sizing, sizing
from .tasks import Task, build_task, state_bounds
from .trajectory import Trajectory, evaluate_signals
from .validity import physical_warnings
from .transcription import CollocationNLP

IPOPT_DEFAULTS: dict[str, Any] = {
    # max_iter: random battery tasks that stop at 500 converge and verify by 1500 (IPOPT's
    # own default is 3000; benchmarks/README.md "Battery")
    "tol": 1e-6, "acceptable_tol": 1e-4, "acceptable_iter": 5, "max_iter": 1500,
    "mu_strategy": "adaptive", "linear_solver": "mumps", "print_level": 0, "sb": "yes",
    # the feedforward guess is a simulated trajectory: keep IPOPT's first point near it
    # (IPOPT's 1e-2 pushes every state off its bounds; benchmarks/README.md "IPOPT options")
    "bound_push": 1e-6, "bound_frac": 1e-6,
    # MUMPS's and IPOPT's own linear-algebra settings stay: no ordering, pivot tolerance,
    # scaling or inertia option was faster without moving an optimum (benchmarks/README.md
    # "Linear algebra: MUMPS and IPOPT inertia settings")
}
WARM_OPTIONS: dict[str, Any] = {
    "warm_start_init_point": "yes", "mu_init": 1e-5, "warm_start_bound_push": 1e-9,
    "warm_start_slack_bound_push": 1e-9, "warm_start_mult_bound_push": 1e-9,
}
#: A primal guess that is the optimum of a nearby NLP (a coarser grid's, interpolated; a smaller
#: band penalty's): IPOPT's adaptive barrier starts at mu = 0.1 and walks the iterate away from it
#: (case 029 of the battery: 814 iterations on its first refinement); a monotone barrier from a
#: small mu stays near it (benchmarks/README.md "IPOPT options and the solve strategy").
#: (A cap of 600 iterations on near starts lost three verified battery cases whose refinements
#: need 630 to 1100: the limit stays IPOPT_DEFAULTS'.)
NEAR_OPTIONS: dict[str, Any] = {"mu_strategy": "monotone", "mu_init": 1e-5}
#: A primal guess that is (nearly) a feasible point of this very NLP and near its optimum (another
#: system's optimum mapped onto this one: compare's ORV optimum as MVS spools): the barrier
#: starts where the objective is still seen. Force-tracking objectives are 1e-8 to 1e-3, and
#: from mu = 1e-5 IPOPT left an exact copy of a 1.8e-8 ORV optimum for 1.6e-6 (twice the
#: energy); from 1e-9 it ends at 3.2e-8 (benchmarks/README.md "compare's MVS from the ORV").
COPY_OPTIONS: dict[str, Any] = {"mu_strategy": "monotone", "mu_init": 1e-9}
SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: Largest rms of the replay's force error over the reference's peak for a verified optimum
#: (MODEL.md 6).
FORCE_RMS_LIMIT = 0.02
#: The replay's relative and absolute tolerances (on the scaled states). Against a replay at
#: 1e-10 / 1e-11, these stay within 2e-5 (scaled) and the energy books within 6e-6 (relative)
#: on the shipped OCPs and orv_force_tracking with a dynamic spool: nearly four decades below
#: ``verify_tolerance``'s default 0.1, at 0.35 to 0.8x the time of 1e-8 / 1e-9
#: (``benchmarks/replay_tolerance.py``; benchmarks/README.md, "The replay's tolerance").
REPLAY_RTOL, REPLAY_ATOL = 1e-7, 1e-8


@dataclass
class Solution(Trajectory):
    """An optimal control solution sampled at every grid and collocation point.

    ``status``: IPOPT's return status, or why the result is unverified; ``success``: IPOPT
    succeeded *and* the replay agreed. ``force_ref`` [N] at ``t``; ``objective`` the NLP's
    value; ``stats``: iterations and times [s], each named for what it times (``time_s``,
    FORMAT.md's key, and ``ipopt_time_s``: the IPOPT call; ``function_time_s``: the NLP
    function evaluations inside it; ``build_time_s``: the solver's build, transcription,
    derivatives, compiling (``compile_time_s``) and IPOPT's setup, spent once per
    :class:`Solver`; ``guess_time_s``, ``verify_time_s``; ``total_time_s``: all of these, from
    the :class:`Solver`'s construction (its first solve) or this solve's call (later solves)
    to the verified result); ``verification``: the replay's findings;
    ``sizing`` (:mod:`~orv_ocp.sizing`) and ``warnings`` (physical validity,
    :mod:`~orv_ocp.validity`, and an oversized valve), set with the verification.
    """

    task: Task | None = None
    nlp: CollocationNLP | None = None
    status: str = ""
    success: bool = False
    objective: float = float("nan")
    stats: dict = field(default_factory=dict)
    verification: dict = field(default_factory=dict)
    primal: np.ndarray | None = None
    dual_x: np.ndarray | None = None
    dual_g: np.ndarray | None = None
    force_ref: np.ndarray | None = None
    tracking_rmse: float = float("nan")
    controls_grid: np.ndarray | None = None
    sizing: Sizing | None = None
    warnings: list[str] = field(default_factory=list)

    def replay_energy_summary(self) -> dict[str, float] | None:
        """The replay's energy books [J] (the plant under the optimal controls: what a rig
        would measure) and their throttling loss; None when the replay did not run."""
        books = self.verification.get("energy")
        if not books:
            return None
        return {**books, "throttling": throttling_loss(books)}

    def warm_start(self) -> dict:
        """Primal and dual values, for ``solve(..., warm_start=solution.warm_start())``."""
        return {"x0": self.primal, "lam_x0": self.dual_x, "lam_g0": self.dual_g}

    def plot(self, folder: str | Path) -> list[Path]:
        """force.png (with the reference), spool.png, pressure.png, energy.png, error.png."""
        from .plots import plot_solution

        return plot_solution(self, Path(folder), self.plot_title)

    @property
    def plot_title(self) -> str:
        return f"{self.task.problem.name} ({self.task.problem.system})"

    def to_json(self) -> dict:
        """The result file (FORMAT.md) of an ``orv-ocp solve``."""
        p, s = self.task.problem, self.task.settings
        return {
            "problem": p.name, "system": p.system, "units": p.units, "command": "solve",
            "status": self.status, "success": self.success,
            **self.trajectories(),
            "force_ref": self.force_ref.tolist(),
            "objective": self.objective,
            "objective_kind": s.objective,
            "tracking_rmse": self.tracking_rmse,
            "grid": {"t": self.nlp.t_grid.tolist(), "intervals": s.intervals,
                     "degree": s.degree, "scheme": s.scheme},
            "controls_grid": {name: self.controls_grid[i].tolist()
                              for i, name in enumerate(self.model.control_names)},
            "energy": self.energy,
            "energy_summary": self.energy_summary(),
            "solver": {"name": "ipopt", **self.stats},
            "verification": self.verification,
            "sizing": self.sizing.to_json() if self.sizing else None,
            "warnings": list(self.warnings),
            "parameters": {**p.parameters(), "ocp": _settings_json(s, self.stats)},
        }


#: A min-energy band missed between the grid points by this many times its width gets a warning.
BETWEEN_POINTS = 2.0
#: The rms tracking error, as a fraction of the reference's peak, above which a force-tracking
#: optimum or a closed loop is warned about (the shipped orv_mpc tracks at 2 %).
TRACKING_WARNING = 0.05
#: The replay's supply energy may differ from the NLP's by this fraction before a warning says
#: so (a verified MVS on a sharp seed valve: +11 %, its work +47 %).
ENERGY_AGREEMENT = 0.05


def _poor_tracking(sol: Solution) -> str:
    """A force-tracking optimum whose rms error exceeds ``TRACKING_WARNING`` of the reference's
    peak: the best found, and far from the reference (compare's rows are then not like for
    like); '' otherwise."""
    if sol.task.settings.objective != "force-tracking":
        return ""
    peak = max(float(np.max(np.abs(sol.force_ref))), 1.0)
    if not sol.tracking_rmse > TRACKING_WARNING * peak:
        return ""
    return (f"the optimum misses its reference by {sol.tracking_rmse:.3g} N rms "
            f"({100 * sol.tracking_rmse / peak:.3g} % of its {peak:.4g} N peak; more than "
            f"{100 * TRACKING_WARNING:g} %): either the bundle and valve cannot follow this "
            f"reference (a larger valve, more units or a slower reference), or the optimum is a "
            f"poor local one (the attempts in solver.strategy may have found lower objectives "
            f"the replay did not confirm)")


#: A unit pressure within this share of (P_s - P_T) of a default bound, for more than
#: BOUND_TIME_SHARE of the horizon, is an active bound worth a warning.
AT_BOUND, BOUND_TIME_SHARE = 1e-4, 0.02


def _default_bound_active(sol: Solution) -> str:
    """A unit pressure that sits at a pressure bound the problem leaves at its default (2 % beyond
    tank or supply: no physical limit, a closed unit the load compresses rises above supply) for
    more than ``BOUND_TIME_SHARE`` of the horizon; '' otherwise (on a dynamic-spool ORV the
    default pressure_max held unit 1 at 1.02 P_s for 0.2 s: 17.6 N rms, against 2.16 N with
    pressure_max = 0.9 MPa)."""
    s, model = sol.task.settings, sol.task.model
    lo, hi = state_bounds(model, s)
    span = model.supply_pressure - model.tank_pressure
    found = []
    for key, given, side in (("pressure_max", s.pressure_max, hi), ("pressure_min", s.pressure_min, lo)):
        if given is not None:
            continue
        for k in range(model.units):
            i = model.index(f"pressure_{k + 1}")
            at = np.abs(sol.states[i] - side[i]) <= AT_BOUND * span
            share = float(np.mean(at))
            if share > BOUND_TIME_SHARE:
                found.append((key, k, side[i], share))
    if not found:
        return ""
    key, k, bound, share = max(found, key=lambda f: f[3])
    return (f"unit {k + 1}'s pressure sits at the default [ocp] {key} ({bound / 1e3:.4g} kPa gauge, 2 % "
            f"beyond {'supply' if key == 'pressure_max' else 'tank'}) on {100 * share:.0f} % of the samples"
            f"{' (and more)' if len(found) > 1 else ''}: a bound of the NLP, not of the plant (a closed "
            f"unit the load {'compresses rises above supply' if key == 'pressure_max' else 'stretches falls below tank'}); "
            f"set {key} to what the plant allows")


def _energy_disagreement(sol: Solution) -> str:
    """The replay's supply energy (what a rig would measure) off the NLP's by more than
    ``ENERGY_AGREEMENT``; '' otherwise."""
    v = sol.verification
    diff = v.get("supply_energy_difference")
    if diff is None or not abs(diff) > ENERGY_AGREEMENT:
        return ""
    return (f"the replay on the problem's own model draws {v['energy']['supply']:.4g} J from the "
            f"supply against the NLP's {sol.energy['supply']:.4g} J ({100 * diff:+.3g} %): the "
            f"energy books hold to that (the replay's are in the verification block)")


#: Validity findings of the NLP's own trajectory only: a unit that pushes a few newtons more on
#: the replay, which deviates from the NLP's pressures by up to the tolerance, is that deviation
#: (the replays of orv_force_tracking and orv_min_energy dip to -10 and -16 N as unit 2 vents).
NLP_ONLY = ("a unit pushes",)


def _replay_warnings(own: list[str], replayed: list[str]) -> list[str]:
    """The replay's physical-validity lines of a kind (the text before its first ':') the
    NLP's own lines ``own`` do not have (nor :data:`NLP_ONLY`), each said to be the replay's."""
    kinds = {line.split(":", 1)[0] for line in own} | set(NLP_ONLY)
    return [f"on the replay (the problem's own model under these controls): {line}"
            for line in replayed if line.split(":", 1)[0] not in kinds]


def _between_grid_points(sol: Solution) -> str:
    """A min-energy band is imposed at the grid points; a warning when the optimum's force at
    the collocation points between them leaves F_ref by more than ``BETWEEN_POINTS`` bands
    (a coarse grid lets the optimum spend its gaps: 106 N off a 5 N band, 20 s on 10
    intervals), else ''."""
    s = sol.task.settings
    if s.objective != "min-energy":
        return ""
    off = np.abs(sol.signals["force"][0] - sol.force_ref)
    k = int(np.argmax(off))
    if off[k] <= BETWEEN_POINTS * s.tolerance:
        return ""
    return (f"the band |F - F_ref| <= {s.tolerance:.4g} N holds at the grid points, where it is "
            f"imposed; between them the force leaves F_ref by up to {off[k]:.4g} N (t = "
            f"{sol.t[k]:.4g} s): raise [ocp] intervals for a band that holds throughout")


def shaped(name: str, value, shape: tuple[int, ...], note: str = "") -> np.ndarray:
    """``value`` as a float array of ``shape``; ValueError naming the argument otherwise."""
    try:
        array = np.asarray(value, float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numbers of shape {shape} (got {type(value).__name__})") from None
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}{' ' + note if note else ''} (got "
                         f"{array.shape})")
    return array


def _given_reference(nlp: CollocationNLP, rc: np.ndarray, rg: np.ndarray,
                     times: np.ndarray) -> np.ndarray:
    """F_ref [N] at ``times`` from the samples a solve was given (collocation and grid
    points), linear between them; t = 0, where none is given, takes the first sample's."""
    t = np.concatenate([nlp.t_colloc.ravel(), nlp.t_grid[1:]])
    f = np.concatenate([np.asarray(rc, float)[0].ravel(), np.asarray(rg, float)[0]])
    order = np.argsort(t, kind="stable")
    return np.interp(times, t[order], f[order])


def _settings_json(s, stats: dict | None = None) -> dict:
    out = {k: v for k, v in vars(s).items() if k != "reference"}
    out["reference"] = {"kind": type(s.reference).__name__.lower(), **vars(s.reference)}
    if stats and stats.get("reference_given"):       # (the samples are in force_ref)
        out["reference"] = {"kind": "given", "to": "Solver.solve(reference=...)"}
    return out


class Solver:
    """A task's NLP and IPOPT, built once and solved many times (warm starts, new initial
    states or references: both are NLP parameters, so nothing is rebuilt)."""

    def __init__(self, task: Task | Problem, *, options: dict | None = None,
                 compiler: FunctionCompiler | bool | None = None):
        """``task``: a :class:`~orv_ocp.tasks.Task` (``orv_ocp.tasks.build_task(problem)``,
        optionally with settings of your own), or a :class:`Problem`, whose ``[ocp]`` task is
        built. ``compiler``: None follows the task's ``compile`` setting (compiled and cached
        when a C compiler and a writable cache exist, else CasADi's virtual machine, with the
        reason in ``compile_note``); False: the virtual machine; True or a
        :class:`~orv_ocp.compiled.FunctionCompiler` of your own (another cache, flags):
        compiled, and a failure to compile is an error."""
        if isinstance(task, Problem):
            task = build_task(task)
        elif not isinstance(task, Task):
            raise TypeError(f"Solver takes a Problem (orv_ocp.load(path)) or a Task "
                            f"(orv_ocp.tasks.build_task(problem)) (got {type(task).__name__})")
        self.task = task
        start = time.perf_counter()
        self.nlp = task.method().transcribe(task.ocp)
        if options:
            check_ipopt_options(options, where="Solver options:")
        self._chosen = {**task.settings.solver, **(options or {})}     # the user's win
        # the objective measured against its size ([ocp] objective_scale)
        self.options = {**IPOPT_DEFAULTS,
                        "obj_scaling_factor": 1.0 / task.settings.objective_scale, **self._chosen}
        if not (compiler is None or isinstance(compiler, (bool, FunctionCompiler))):
            raise TypeError(f"Solver's compiler must be None, True, False or a FunctionCompiler "
                            f"(got {type(compiler).__name__})")
        auto = compiler is None
        self.compile_note = ""
        if auto:
            compiler = task.settings.compile and c_compiler() is not None
            if task.settings.compile and not compiler:
                self.compile_note = "no C compiler found (CC, gcc or cc)"
        self.compiler = (FunctionCompiler() if compiler is True else compiler) or None
        try:
            self.functions = self.nlp.derivatives(self.compiler)
        except SolveError as exc:
            if not auto:
                raise
            # compiling is a speed-up, not a requirement: say why, and run uncompiled
            self.compiler, self.compile_note = None, str(exc)
            self.functions = self.nlp.derivatives(None)
        self.compile_time = self.compiler.compile_time if self.compiler else 0.0
        self._solvers: dict[str, ca.Function] = {}
        self._ipopt: dict[str, dict] = {}           # each start's IPOPT options
        self._solver("cold")
        self.build_time = time.perf_counter() - start
        self._built_unreported = True      # the first solve's total_time_s counts the build

    def _solver(self, start: str) -> ca.Function:
        """IPOPT for a ``start``: "cold" (a guess of no NLP's), "warm" (primal and dual of this
        NLP's optimum: ``WARM_OPTIONS``), "near" (a nearby NLP's optimum: ``NEAR_OPTIONS``),
        "copy" (a near-feasible point near this NLP's optimum: ``COPY_OPTIONS``)."""
        if start not in self._solvers:
            extra = {"cold": {}, "warm": WARM_OPTIONS, "near": NEAR_OPTIONS,
                     "copy": COPY_OPTIONS}[start]
            ipopt = {**self.options, **{k: v for k, v in extra.items() if k not in self._chosen}}
            self._ipopt[start] = ipopt
            # the NLP and its exact derivatives from one interval's (SX, maybe compiled),
            # mapped: no expansion of the NLP, and nothing CasADi would have to differentiate
            # again (compiled functions have no derivatives: no lam_p, no nlp_grad)
            opts = {"print_time": False, "ipopt": ipopt, "error_on_fail": False,
                    "calc_lam_p": False, "no_nlp_grad": True,
                    **self.functions.options()}
            try:
                self._solvers[start] = ca.nlpsol("orv_ocp", "ipopt", self.functions.nlp, opts)
            except RuntimeError as exc:
                raise ProblemError(f"[ocp] solver options rejected by IPOPT: "
                                   f"{str(exc).strip().splitlines()[-1]}") from None
        return self._solvers[start]

    def reference_samples(self) -> tuple[np.ndarray, np.ndarray]:
        """F_ref at the collocation points (1, N, d) and at t_1..t_N (1, N)."""
        ref = self.task.reference_at
        return ref(self.nlp.t_colloc)[None], ref(self.nlp.t_grid[1:])[None]

    def initial_guess(self) -> tuple[np.ndarray, float]:
        """The feedforward guess (decision vector) and the time it took [s]."""
        start = time.perf_counter()
        if self.task.settings.feedforward:
            X, U, Xc = feedforward_guess(self.task, self.nlp)
        else:
            N, d = self.nlp.layout.intervals, self.nlp.layout.degree
            X = np.tile(self.task.x0[:, None], N + 1)
            Xc = np.tile(self.task.x0[:, None, None], (1, N, d))
            # every spool held where it starts (a spool with dynamics by its holding command)
            U = np.tile(self.task.model.holding_controls(self.task.x0)[:, None], (1, N))
        return self.pack(X, U, Xc), time.perf_counter() - start

    def pack(self, X: np.ndarray, U: np.ndarray, Xc: np.ndarray) -> np.ndarray:
        """A decision vector from SI states at the grid (nx, N+1), controls (nu, N) and states at
        the collocation points (nx, N, d); the algebraic variables there are solved consistent."""
        N, d = self.nlp.layout.intervals, self.nlp.layout.degree
        nx = Xc.shape[0]
        points = Xc.reshape(nx, N * d)
        Zc = self.task.model.solve_algebraic(points, np.repeat(U, d, axis=1)).reshape(-1, N, d)
        # a guess from an optimum may sit on a bound within IPOPT's relaxation (1e-8): clip it
        # (an elastic band's slacks start at 0: set to the guess's miss, so that the band rows
        # hold, they cost 015 of the battery its verified optimum and took more iterations on
        # 3 of 6 elastic cases; benchmarks/README.md "Run of 2026-12-15 (session l)")
        return np.clip(self.nlp.pack(X, U, Xc, Zc), self.nlp.lbw, self.nlp.ubw)

    def solve(self, *, warm_start: dict | None = None, guess: np.ndarray | None = None,
              x0: np.ndarray | None = None, u_prev: np.ndarray | None = None,
              reference: tuple[np.ndarray, np.ndarray] | None = None,
              verify: bool = True, near: bool = False, copy: bool = False) -> Solution:
        """Solve from the task's initial state (or ``x0``, SI). Start from ``warm_start``
        (:meth:`Solution.warm_start`: primal and dual), or from a primal ``guess`` (a decision
        vector, e.g. ``solver.pack(X, U, Xc)``), or from the feedforward.
        ``u_prev``: the control before t = 0 (for the rate term); ``reference``: F_ref at the
        collocation points (1, N, d) and grid points (1, N) instead of the task's own (MPC).
        ``near``: the ``guess`` is the optimum of a nearby NLP (``NEAR_OPTIONS``); ``copy``:
        it is a near-feasible point near this NLP's optimum (``COPY_OPTIONS``)."""
        called = time.perf_counter()
        task, nlp = self.task, self.nlp
        N, d, nr = nlp.layout.intervals, nlp.layout.degree, task.ocp.r_size
        x0 = task.x0 if x0 is None else shaped("x0", x0, (task.ocp.nx,))
        u_prev = np.zeros(task.ocp.nu) if u_prev is None else shaped("u_prev", u_prev, (task.ocp.nu,))
        if reference is None:
            rc, rg = self.reference_samples()
        else:
            if not isinstance(reference, (tuple, list)) or len(reference) != 2:
                raise ValueError(f"reference must be (F_ref at the collocation points ({nr}, {N}, "
                                 f"{d}), at the grid points t_1..t_N ({nr}, {N})) (got "
                                 f"{type(reference).__name__})")
            rc = shaped("reference[0]", reference[0], (nr, N, d))
            rg = shaped("reference[1]", reference[1], (nr, N))
        p = nlp.parameters(x0, u_prev, rc, rg)
        guess_time = 0.0
        if warm_start is not None:
            if not isinstance(warm_start, dict) or "x0" not in warm_start:
                raise ValueError("warm_start must be a Solution's warm_start() of this Solver's "
                                 f"NLP (got {type(warm_start).__name__})")
            args = {k: v for k, v in warm_start.items() if v is not None}
            for key, size in (("x0", len(nlp.lbw)), ("lam_x0", len(nlp.lbw)),
                              ("lam_g0", len(nlp.lbg))):
                if key in args:
                    args[key] = shaped(f"warm_start[{key!r}]", args[key], (size,),
                                        note="of an NLP with this Solver's grid")
        elif guess is not None:
            args = {"x0": shaped("guess", guess, (len(nlp.lbw),), note="(this NLP's decision "
                                                                         "vector: Solver.pack)")}
        else:
            w0, guess_time = self.initial_guess()
            args = {"x0": w0}
        start_kind = ("warm" if warm_start is not None else "cold" if guess is None else
                      "copy" if copy else "near" if near else "cold")
        solver = self._solver(start_kind)
        start = time.perf_counter()
        out = solver(p=p, lbx=nlp.lbw, ubx=nlp.ubw, lbg=nlp.lbg, ubg=nlp.ubg, **args)
        wall = time.perf_counter() - start
        st = solver.stats()
        sol = self._solution(out, st, p, x0, wall, guess_time, verify,
                             given=None if reference is None else (rc, rg))
        sol.stats.update(start=start_kind, options=self._ipopt[start_kind])
        if reference is not None:
            sol.stats["reference_given"] = True
        lo, hi = task.ocp.x_lb, task.ocp.x_ub
        outside = np.flatnonzero((x0 < lo) | (x0 > hi))
        if outside.size:     # (an MPC's measured state may be; the NLP cannot hold it)
            k = int(outside[0])
            sol.warnings.append(f"the initial state x0[{k}] ({task.model.states[k].name}) = "
                                f"{x0[k]:.6g} lies outside its bounds {lo[k]:.6g} to {hi[k]:.6g} "
                                f"(SI): no trajectory of this NLP starts there")
        total = time.perf_counter() - called
        if self._built_unreported:
            total += self.build_time
            self._built_unreported = False
        sol.stats["total_time_s"] = total
        return sol

    def _solution(self, out, st, p, x0, wall, guess_time, verify, given=None) -> Solution:
        task, nlp = self.task, self.nlp
        model = task.model
        w = np.array(out["x"]).ravel()
        X, U, Xc, Zc = nlp.unpack(w)
        times, states, controls = _samples(nlp, X, U, Xc)
        terms = np.array(nlp.objective_terms(w, p)).ravel()
        energy_t = _energy_at(nlp, model, U, Xc, Zc, times)
        status = st.get("return_status", "unknown")
        ok = bool(st.get("success", False)) or status in SUCCESS
        t_fun = sum(st.get(f"t_wall_{k}", 0.0) for k in
                    ("nlp_f", "nlp_g", "nlp_grad", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l"))
        stats = {"iterations": int(st.get("iter_count", -1)), "time_s": wall, "ipopt_time_s": wall,
                 "return_status": status, "build_time_s": self.build_time,
                 "guess_time_s": guess_time,
                 "functions": "compiled" if self.compiler else "virtual machine",
                 **({"compile_failure": self.compile_note} if self.compile_note else {}),
                 "compile_time_s": self.compile_time,
                 "function_time_s": t_fun, "verify_time_s": 0.0, "total_time_s": float("nan"),
                 "options": self.options}
        sol = Solution(model=model, t=times, states=states, controls=controls, energy_t=energy_t,
                       task=task, nlp=nlp, status=status, success=ok,
                       objective=float(out["f"]), stats=stats, primal=w,
                       dual_x=np.array(out["lam_x"]).ravel(), dual_g=np.array(out["lam_g"]).ravel(),
                       force_ref=(task.reference_at(times) if given is None
                                  else _given_reference(nlp, *given, times)),
                       tracking_rmse=float(np.sqrt(max(terms[0], 0.0))), controls_grid=U)
        sol.warnings += task.warnings      # the task's own (a failed solve needs them most)
        if not ok:      # where IPOPT stopped short of the model's own equations
            sol.stats["worst_violation"] = worst_violation(nlp, task, np.array(out["g"]).ravel())
        violation = task.path_violation(nlp.t_grid, nlp.layout.slacks(w))
        if ok and violation:   # converged to the least violation: no solution of the task
            ok = sol.success = False
            sol.status = violation
            sol.stats["band_miss_N"] = task.band_miss(nlp.layout.slacks(w))
        if verify and ok:     # a failed solve's trajectory is no task's: no sizing, no warnings
            sol.warnings += [w for w in [_between_grid_points(sol)] if w]
            sol.sizing = sizing(sol)
            sol.warnings += physical_warnings(sol, max_spool_rate=task.problem.valve.max_spool_rate)
            sol.warnings += sol.sizing.warnings
        if not verify and ok:   # success is verified success: unreplayed, it is not claimed
            sol.success = False
            sol.status = f"not verified (solved with verify=False): {status}"
        if verify:
            sol.verification = verify_by_replay(sol, x0, band=not violation)
            sol.stats["verify_time_s"] = sol.verification.get("time_s", 0.0)
            v = sol.verification
            if ok:      # (what the plant does that the NLP's trajectory does not show)
                sol.warnings += _replay_warnings(sol.warnings, v.get("warnings", []))
                sol.warnings += [w for w in (_poor_tracking(sol), _energy_disagreement(sol),
                                             sol.books_warning(), _default_bound_active(sol)) if w]
            if violation and status in SUCCESS and not v["passed"]:
                sol.status += (f"; the replay on the problem's own model deviates from that "
                               f"trajectory by {v['max_deviation']:.3g} (scaled, tolerance "
                               f"{v['tolerance']:g}): the miss is the collocation's")
                if "replay_band_miss_N" in v:
                    sol.status += (f"; under its controls the replay misses the band by up to "
                                   f"{v['replay_band_miss_N']:.4g} N (t = "
                                   f"{v['replay_band_miss_time']:.4g} s)")
            if ok and not v["passed"] and "reason" in v:
                sol.success = False
                sol.status = (f"unverified: {status}, but the replay on the problem's own model "
                              f"failed: {v['reason']}")
            elif ok and not v["passed"] and not v.get("band_held", True):
                sol.success = False
                sol.status = (f"unverified: {status}, but the replay on the problem's own model "
                              f"leaves the force band by up to {v['band_miss_N']:.4g} N (t = "
                              f"{v['band_miss_time']:.4g} s) at the grid points where it is "
                              f"imposed: the band is {v['band_tolerance_N']:.4g} N, allowed "
                              f"{v['band_allowance_N']:.3g} N more ({FORCE_RMS_LIMIT:g} of the peak)")
            elif ok and not v["passed"]:
                sol.success = False
                sol.status = (f"unverified: {status}, but the replay on the problem's own model "
                              f"deviates by {v['max_deviation']:.3g} (scaled, tolerance "
                              f"{v['tolerance']:g}) in {v['worst_state']} at t = "
                              f"{v['worst_time']:.4g} s, force rms {v.get('force_rms', float('nan')):.3g} "
                              f"of the peak (limit {FORCE_RMS_LIMIT:g})")
            if ok and not v["passed"] and v.get("stand_in", {}).get("passed"):
                h = v["stand_in"]
                sol.status += (f"; on the NLP's friction stand-in (width v_h = "
                               f"{h['hysteresis_velocity'] * 1e3:.3g} mm/s), it deviates by "
                               f"{h['max_deviation']:.3g} (force rms {h['force_rms']:.3g}): an "
                               f"optimum of the stand-in, not of the spool's friction sign")
            elif ok and not v["passed"] and "max_deviation" in v.get("stand_in", {}):
                h = v["stand_in"]
                sol.status += (f"; on the NLP's friction stand-in it deviates too, by "
                               f"{h['max_deviation']:.3g}: the grid, not the stand-in, misses "
                               f"the plant's transients (more [ocp] intervals or refinements)")
        return sol


def worst_violation(nlp: CollocationNLP, task: Task, g: np.ndarray) -> dict:
    """The NLP constraint ``g`` violates most (:meth:`~orv_ocp.transcription.CollocationNLP.
    worst_violation`), named for the task's model: ``{"constraint", "t_start", "t_end",
    "violation"}`` (times [s] of its interval, t = 0 for the initial state, T for an end value,
    the horizon for a control hold; the violation scaled, as IPOPT sees it)."""
    model = task.model
    w = nlp.worst_violation(g)
    kind, row, k = w["kind"], w["row"], w["interval"]
    names = {"initial state": model.state_names, "collocation": model.state_names,
             "continuity": model.state_names, "control hold": model.control_names,
             "algebraic": model.algebraic_names, "terminal": tuple(task.settings.end or ()),
             "path": ("the force band",)}[kind]      # (a task's one path constraint: its band)
    name = {"terminal": f"end value of {names[row]}", "path": names[0]}.get(
        kind, f"{kind} of {names[row]}")
    t = nlp.t_grid
    span = {"initial state": (t[0], t[0]), "terminal": (t[-1], t[-1])}.get(
        kind, (t[0], t[-1]) if k is None else (t[k], t[k + 1]))
    return {"constraint": name, "t_start": float(span[0]), "t_end": float(span[1]),
            "violation": w["violation"]}


def verify_by_replay(sol: Solution, x0: np.ndarray, band: bool = True) -> dict:
    """Replay the solution's controls on the problem's own model (MODEL.md 6: exactly as the
    problem file states it, without any smoothing the NLP added) through the stiff integrator;
    compare states at every sample. The replay is also what a rig would do, so two more
    findings are its own: its physical validity (:func:`~orv_ocp.validity.physical_warnings` on
    at least ``VALIDITY_SAMPLES`` points: a replay that cavitates between the NLP's samples, where
    the NLP's own trajectory does not, is said so in ``warnings``), and for a min-energy task
    whose NLP holds its band (``band``), the band on the replay at the grid points where it is
    imposed: the replay's force may leave the band by at most ``FORCE_RMS_LIMIT`` of the
    reference's peak (the force allowance of the replay's rms), else the optimum does not hold
    on the problem's own model and is not passed."""
    task = sol.task
    model = task.problem.model()
    start = time.perf_counter()
    dense = np.union1d(sol.t, np.linspace(sol.t[0], sol.t[-1], VALIDITY_SAMPLES))
    at = np.searchsorted(dense, sol.t)
    try:
        dense_states, dense_alg, dense_books = replay(model, x0, sol.nlp.t_grid, sol.controls_grid,
                                                      dense, rtol=REPLAY_RTOL, atol=REPLAY_ATOL)
    except Exception as exc:   # an integrator failure is a finding, not a crash
        return {"passed": False, "reason": str(exc), "tolerance": task.settings.verify_tolerance,
                "max_deviation": float("inf"), "worst_state": "", "worst_time": float("nan"),
                "time_s": time.perf_counter() - start}
    states, algebraics, books = dense_states[:, at], dense_alg[:, at], dense_books[:, at]
    dev = np.abs(states - sol.states) / model.state_scale[:, None]
    i, j = np.unravel_index(np.argmax(dev), dev.shape)
    # each sample belongs to the interval it lies in (a grid point to the one it ends)
    interval = np.clip(np.searchsorted(sol.nlp.t_grid, sol.t, side="left") - 1, 0, None)
    per_interval = np.zeros(len(sol.nlp.t_grid) - 1)
    np.maximum.at(per_interval, interval, dev.max(axis=0))
    force = evaluate_signals(model, states, algebraics, sol.controls)["force"][0]
    peak = max(float(np.max(np.abs(sol.force_ref))), 1e-12)
    force_rms = float(np.sqrt(np.mean((force - sol.signals["force"][0]) ** 2)) / peak)
    tol = task.settings.verify_tolerance
    replay_books = {k: float(books[n, -1]) for n, k in enumerate(ENERGY_KEYS)}
    supply = max(abs(sol.energy["supply"]), 1e-12)
    k_of = np.clip(np.searchsorted(sol.nlp.t_grid, dense, side="right") - 1, 0,
                   sol.controls_grid.shape[1] - 1)
    plant = Trajectory(model=model, t=dense, states=dense_states, controls=sol.controls_grid[:, k_of],
                       energy_t={k: dense_books[n] for n, k in enumerate(ENERGY_KEYS)},
                       algebraics=dense_alg)
    found = physical_warnings(plant, max_spool_rate=task.problem.valve.max_spool_rate)
    band_check = _band_on_replay(sol, force, peak)
    passed = bool(dev.max() <= tol and force_rms <= FORCE_RMS_LIMIT
                  and (not band or band_check.get("band_held", True)))
    if not band and band_check:     # (a band the NLP misses: what the plant's force does)
        band_check = {"replay_band_miss_N": band_check["band_miss_N"],
                      "replay_band_miss_time": band_check["band_miss_time"]}
    return {
        "passed": passed,
        **band_check,
        **({} if passed or not has_hysteresis(model) else
           {"stand_in": _on_the_stand_in(sol, x0, peak)}),
        "warnings": found,
        "tolerance": tol, "force_rms_limit": FORCE_RMS_LIMIT,
        "max_deviation": float(dev.max()), "force_rms": force_rms,
        "worst_state": model.state_names[i], "worst_time": float(sol.t[j]),
        "interval_deviation": per_interval.tolist(),
        "integrator": integrator_plugin(model),
        "model": "the problem's own" if task.problem.smoothing_free else
                 "the problem's own (the NLP smoothed the sharp-edged valve)",
        "time_s": time.perf_counter() - start,
        "energy": replay_books,
        "supply_energy_difference": (replay_books["supply"] - sol.energy["supply"]) / supply,
    }


def _on_the_stand_in(sol: Solution, x0: np.ndarray, peak: float) -> dict:
    """A dynamic spool's failed replay replayed again on the NLP's own model, its friction
    stand-in in place of the sign (at the samples): where that passes, the
    optimum is one of the stand-in (a spool the NLP lets creep where the friction holds it, or
    slide where it sticks), not of a grid too coarse. ``hysteresis_velocity`` [m/s] the NLP's
    v_h, ``max_deviation``, ``force_rms`` and ``passed`` as for the replay."""
    model = sol.task.model
    try:
        states, algebraics, _ = replay(model, x0, sol.nlp.t_grid, sol.controls_grid, sol.t,
                                       rtol=REPLAY_RTOL, atol=REPLAY_ATOL, exact_hysteresis=False)
    except Exception:
        return {"passed": False}
    dev = float(np.max(np.abs(states - sol.states) / model.state_scale[:, None]))
    force = evaluate_signals(model, states, algebraics, sol.controls)["force"][0]
    force_rms = float(np.sqrt(np.mean((force - sol.signals["force"][0]) ** 2)) / peak)
    return {"hysteresis_velocity": model.spool.hysteresis_velocity, "max_deviation": dev,
            "force_rms": force_rms,
            "passed": dev <= sol.task.settings.verify_tolerance and force_rms <= FORCE_RMS_LIMIT}


def _band_on_replay(sol: Solution, force: np.ndarray, peak: float) -> dict:
    """A min-energy band |F - F_ref| <= tolerance on the replay's force ``force`` [N] at
    ``sol.t``, at the grid points after t = 0 where the NLP imposes it: the largest miss [N], its
    time, and whether it holds within ``FORCE_RMS_LIMIT`` of the reference's ``peak`` [N]; {}
    for a force-tracking task."""
    s = sol.task.settings
    if s.objective != "min-energy":
        return {}
    points = np.isin(sol.t, sol.nlp.t_grid[1:])
    off = np.where(points, np.abs(force - sol.force_ref), -np.inf)
    k = int(np.argmax(off))
    allowed = FORCE_RMS_LIMIT * peak
    return {"band_miss_N": float(off[k]), "band_miss_time": float(sol.t[k]),
            "band_tolerance_N": float(s.tolerance), "band_allowance_N": float(allowed),
            "band_held": bool(off[k] <= s.tolerance + allowed)}


def _samples(nlp: CollocationNLP, X, U, Xc):
    """Every grid and collocation time, with the states there and the control in force."""
    N, d = nlp.layout.intervals, nlp.layout.degree
    times, cols, ctrl = [nlp.t_grid[0]], [X[:, 0]], [U[:, 0]]
    for k in range(N):
        for j in range(d):
            t = nlp.t_colloc[k, j]
            if np.isclose(t, nlp.t_grid[k + 1]):
                continue
            times.append(t); cols.append(Xc[:, k, j]); ctrl.append(U[:, k])
        times.append(nlp.t_grid[k + 1]); cols.append(X[:, k + 1])
        ctrl.append(U[:, min(k + 1, N - 1)])
    return np.array(times), np.array(cols).T, np.array(ctrl).T


def _energy_at(nlp, model, U, Xc, Zc, times) -> dict:
    """Energy books accumulated to every sample: exact (collocation quadrature) at the grid
    points, interpolated between them; the totals are the NLP's own quadratures."""
    N, d = nlp.layout.intervals, nlp.layout.degree
    B = nlp.quadrature_weights
    points = np.concatenate([Xc[:, k, :] for k in range(N)], axis=1)      # interval-major
    alg = np.concatenate([Zc[:, k, :] for k in range(N)], axis=1)
    power = model.signals.map(N * d)(x=points, z=alg, u=np.repeat(U, d, axis=1))["power"]
    power = np.array(power).reshape(len(ENERGY_KEYS), N, d)
    per = (power * B[None, None, :]).sum(axis=2) * nlp.h[None, :]
    cum = np.concatenate([np.zeros((len(ENERGY_KEYS), 1)), np.cumsum(per, axis=1)], axis=1)
    return {k: np.interp(times, nlp.t_grid, cum[i]) for i, k in enumerate(ENERGY_KEYS)}


def solve(problem: Problem | str | Path, *, warm_start: dict | None = None,
          options: dict | None = None, settings=None) -> Solution:
    """Solve a problem's ``[ocp]`` task. ``warm_start``: ``earlier.warm_start()``;
    ``options``: IPOPT options over the defaults; ``settings``: an
    :class:`~orv_ocp.tasks.OCPSettings` instead of the file's ``[ocp]``."""
    from .strategy import solve_verified

    problem = as_problem(problem, "solve")
    return solve_verified(build_task(problem, settings), options=options, warm_start=warm_start)
