"""orv-ocp against rockit and do-mpc on the very same force-tracking OCPs.

    pip install '.[bench]'
    python benchmarks/peers.py [--quick] [--runs 3] --json OUT.json [--scaling OUT.png] [--shipped-sine]

The same problem for every tool, down to the NLP:
- orv-ocp's own CasADi functions: the ODE and the Lagrange integrand; one reference function of
  time (a linear interpolant whose knots include every collocation time, so all tools see the
  same F_ref at the points where the integrand is evaluated);
- the same initial state, horizon, N intervals, Radau collocation of the same degree, the same
  Lagrange quadrature (h B_j L at the collocation points), the same rate term
  rate_weight * sum_k |(u_k - u_{k-1}) / u_scale|^2 (u_{-1} = 0), the same variable scaling
  (states / x_scale, controls / u_scale), the same state bounds at the grid *and* collocation
  points, the same control bounds, the same initial guess at every grid and collocation
  point (orv-ocp's feedforward, whose cost is counted in every tool's build time), IPOPT with
  MUMPS and the same options, each tool's documented speed settings (``expand``).
- rockit: ``DirectCollocation`` (Radau), state bounds on the control grid and the integrator
  roots, ``detect_simple_bounds`` so they reach IPOPT as bounds, collocation equations scaled
  as orv-ocp scales them (``set_der(..., scale=x_scale / h)``).
- do-mpc: its orthogonal collocation (Radau, one finite element per interval), one
  ``make_step`` over the whole horizon. do-mpc sums its stage cost at interval starts without
  the step (sum_k L(x_k, u_k)); to pose the *same* problem the Lagrange term is integrated as
  an extra state q (q' = L, collocated like every state, i.e. the same Radau quadrature) and
  q(T) is the Mayer term (guessed consistently: q solved from its collocation equations
  along the guess); a clock state t (t' = 1) gives the integrand the reference at the
  collocation times. The model is written in orv-ocp's scaled variables, so do-mpc's
  collocation residuals (h f - sum C z) are orv-ocp's and its rate term weighs the scaled
  controls as orv-ocp's does. do-mpc bounds the states of intervals 1..N-1 only; the last
  interval's are bounded here too.
- Every IPOPT gets a 300 s wall-time cap (``max_wall_time``), so a stalled peer is a failed
  row, not a stalled benchmark.

``objective``: every tool's optimal controls replayed through orv-ocp's evaluator: CVODES with
the Lagrange integrand as a quadrature (the verification replay), plus the rate term of the
controls. ``own_objective``: the tool's own NLP objective at its solution.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from importlib.metadata import version
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from ocp_speed import scaled_problem

import orv_ocp
from orv_ocp.compiled import FunctionCompiler, c_compiler
from orv_ocp.feedforward import feedforward_guess
from orv_ocp.solve import IPOPT_DEFAULTS, SUCCESS, Solver
from orv_ocp.tasks import build_task

# orv-ocp's IPOPT options for every tool, with a wall-time cap so that one slow peer
# solve cannot stall the sweep (a capped solve is a failed row)
IPOPT = {**{k: v for k, v in IPOPT_DEFAULTS.items() if k != "sb"}, "max_wall_time": 300.0}
QUIET = {"print_level": 0, "sb": "yes"}


#: The sine this benchmark has measured since it was written. The shipped files moved to 0.75 Hz
#: on 2026-12-15 (so that their 4 L/min valve meters at 10 % of its port or more);
#: ``--shipped-sine`` measures theirs instead.
SINE_FREQUENCY = "0.5 Hz"


def seed_valve(path, frequency: str | None = SINE_FREQUENCY) -> orv_ocp.Problem:
    """A shipped problem on the seed's sharp-edged valve (an ODE; the peers are posed ODEs
    here), with the ORV's eq. 4 crossflow, its sine at ``frequency`` (None: the file's): the
    NLP this benchmark has always measured."""
    problem = orv_ocp.load(path)
    raw = dict(problem.raw)
    raw["valve"] = {**raw.get("valve", {}), "model": "seed", "radial_clearance": "0 mm",
                    **({"crossflow": True} if problem.system == "orv" else {})}
    if frequency is not None:
        raw["ocp"] = {**raw["ocp"], "reference": {**raw["ocp"]["reference"], "frequency": frequency}}
    return orv_ocp.from_dict(raw, source=problem.source)


def problems(frequency: str | None = SINE_FREQUENCY) -> dict:
    """The benchmark's problems: the shipped 2-unit ORV and MVS tracking tasks (their sine at
    ``frequency``), a 4-unit ORV, all on the seed's valve."""
    out = {"orv_force_tracking": seed_valve(ROOT / "problems" / "orv_force_tracking.toml", frequency),
           "orv_4units": orv_ocp.from_dict(scaled_problem("orv", 4, 100)),
           "mvs_force_tracking": seed_valve(ROOT / "problems" / "mvs_force_tracking.toml", frequency)}
    return out


def _noz(x):
    """The empty algebraic argument of the model's functions (these problems are ODEs)."""
    return type(x)(0, 1)


class Case:
    """What every tool shares for one problem: the task, the reference as a CasADi function
    of time, and the replay evaluator."""

    def __init__(self, problem):
        self.problem = problem
        self.task = build_task(problem)
        self.nlp = self.task.method().transcribe(self.task.ocp)
        self.t_grid, self.t_colloc, self.h = self.nlp.t_grid, self.nlp.t_colloc, self.nlp.h
        T = self.task.settings.horizon
        exact = np.unique(np.concatenate([self.t_grid, self.t_colloc.ravel()]))
        fine = np.linspace(0.0, T, 20001)
        # no fine knot within rounding of an exact one: two knots 1e-17 s apart make the
        # interpolant's slope garbage there, and do-mpc differentiates F_ref(t) in its clock
        i = np.searchsorted(exact, fine)
        gap = np.minimum(np.abs(fine - exact[np.clip(i - 1, 0, len(exact) - 1)]),
                         np.abs(fine - exact[np.clip(i, 0, len(exact) - 1)]))
        knots = np.union1d(fine[gap > 1e-9 * T], exact)
        self.ref = ca.interpolant("F_ref", "linear", [knots], self.task.reference_at(knots))

    def guess(self):
        """orv-ocp's feedforward guess (X (nx, N+1), U (nu, N), Xc (nx, N, d)), SI, and the
        states as one linear interpolant of time through every grid and collocation point."""
        X, U, Xc = feedforward_guess(self.task, self.nlp)
        times = np.concatenate([self.t_grid, self.t_colloc.ravel()])
        values = np.concatenate([X, Xc.reshape(X.shape[0], -1)], axis=1)
        order = np.argsort(times, kind="stable")
        times, values = times[order], values[:, order]
        keep = np.concatenate([[True], np.diff(times) > 0])
        Xf = ca.interpolant("x_guess", "linear", [times[keep]], values[:, keep].ravel(order="F"))
        Uf = ca.interpolant("u_guess", "linear", [self.t_grid],
                            np.hstack([U, U[:, -1:]]).ravel(order="F"))
        return X, U, Xc, Xf, Uf

    def quadrature_guess(self, X, U, Xc):
        """The Lagrange integral along a guess, solved from the collocation equations of
        q' = L (the values an extra quadrature state takes there): (Q (N+1), Qc (N, d))."""
        o, s = self.task.ocp, self.task.settings
        tau = ca.collocation_points(s.degree, s.scheme)
        C = np.array(ca.collocation_coeff(tau)[0])
        M = C[1:, :].T
        N = len(self.h)
        Q, Qc = np.zeros(N + 1), np.zeros((N, s.degree))
        x, u, t = ca.SX.sym("x", o.nx), ca.SX.sym("u", o.nu), ca.SX.sym("t")
        L = ca.Function("L", [x, u, t], [o.lagrange(x, _noz(x), u, self.ref(t))])
        for k in range(N):
            Lk = np.array([float(L(Xc[:, k, j], U[:, k], self.t_colloc[k, j])) for j in range(s.degree)])
            Qc[k] = np.linalg.solve(M, self.h[k] * Lk - C[0, :] * Q[k])
            Q[k + 1] = Qc[k, -1]
        return Q, Qc

    def rate_term(self, U: np.ndarray) -> float:
        o = self.task.ocp
        dU = np.diff(np.hstack([np.zeros((o.nu, 1)), U]), axis=1) / o.u_scale[:, None]
        return float(o.rate_weight * np.sum(dU ** 2))

    def replay_objective(self, U: np.ndarray) -> float:
        """The objective of piecewise-constant controls U (nu, N): CVODES with the Lagrange
        integrand as a quadrature, from the task's initial state, plus the rate term."""
        o = self.task.ocp
        z, u, t = ca.SX.sym("z", o.nx), ca.SX.sym("u", o.nu), ca.SX.sym("t")
        S = ca.DM(o.x_scale)
        dae = {"x": z, "u": u, "t": t, "ode": o.ode(S * z, _noz(z), u) / S,
               "quad": o.lagrange(S * z, _noz(z), u, self.ref(t))}
        F = ca.integrator("J", "cvodes", dae, 0.0, list(self.t_grid),
                          {"abstol": 1e-10, "reltol": 1e-9, "quad_err_con": True, "max_order": 2,
                           "max_num_steps": 1000000})
        out = F(x0=self.task.x0 / o.x_scale, u=np.hstack([U[:, :1], U]))
        return float(np.array(out["qf"])[0, -1]) + self.rate_term(U)


def run_orv_ocp(case: Case, cache: str) -> dict:
    """orv-ocp with its NLP functions compiled into (or found in) the cache folder ``cache``
    (uncompiled on a machine without a C compiler)."""
    start = time.perf_counter()
    task = build_task(case.problem)
    solver = Solver(task, compiler=FunctionCompiler(cache) if c_compiler() else False)
    build = time.perf_counter() - start
    sol = solver.solve(verify=False)
    st = sol.stats
    return {"success": st["return_status"] in SUCCESS, "status": st["return_status"],
            "own_objective": sol.objective, "iterations": st["iterations"],
            "build_time_s": build + st["guess_time_s"], "solve_time_s": st["time_s"],
            "compile_time_s": solver.compile_time, "U": sol.controls_grid}


def run_rockit(case: Case) -> dict:
    from rockit import DirectCollocation, Ocp

    start = time.perf_counter()
    task = build_task(case.problem)
    o, s = task.ocp, task.settings
    xs, us = ca.DM(o.x_scale), ca.DM(o.u_scale)
    ocp = Ocp(t0=0, T=s.horizon)
    x = ocp.state(o.nx, scale=xs)
    u = ocp.control(o.nu, scale=us)
    ocp.set_der(x, o.ode(x, _noz(x), u), scale=xs / float(case.h[0]))
    ocp.add_objective(ocp.integral(o.lagrange(x, _noz(x), u, case.ref(ocp.t))))
    if o.rate_weight:       # sum_k |u_k - u_{k-1}|^2 with u_{-1} = 0 (next(u) = u at k = N-1)
        ocp.add_objective(o.rate_weight * ocp.sum(ca.sumsqr((ocp.next(u) - u) / us)))
        ocp.add_objective(o.rate_weight * ca.sumsqr(ocp.at_t0(u) / us))
    ocp.subject_to(ocp.at_t0(x) == task.x0)
    ocp.subject_to(o.x_lb <= (x <= o.x_ub), grid="control")
    ocp.subject_to(o.x_lb <= (x <= o.x_ub), grid="integrator_roots")
    ocp.subject_to(o.u_lb <= (u <= o.u_ub))
    # the guess as functions of time: rockit evaluates them at the grid and at the roots
    # (its numeric-matrix guesses fail on CasADi 3.8: an unimported kron, a DM.value call)
    _, _, _, Xf, Uf = case.guess()
    ocp.set_initial(x, Xf(ocp.t))
    ocp.set_initial(u, Uf(ocp.t))
    ocp.method(DirectCollocation(N=s.intervals, M=1, degree=s.degree, scheme=s.scheme))
    ocp.solver("ipopt", {"expand": True, "detect_simple_bounds": True, "print_time": False,
                         "ipopt": {**IPOPT, **QUIET}})
    build = time.perf_counter() - start
    start = time.perf_counter()
    try:
        sol = ocp.solve()
    except Exception:            # rockit raises on a failed solve; its last iterate remains
        sol = ocp.non_converged_solution
    solve = time.perf_counter() - start
    stats = sol.stats
    _, us_ = sol.sample(u, grid="control")
    U = np.asarray(us_, float).reshape(-1, o.nu).T[:, : s.intervals]
    return {"success": bool(stats.get("success")), "status": stats.get("return_status"),
            "own_objective": float(sol.value(ocp.objective)), "iterations": stats.get("iter_count"),
            "build_time_s": build, "solve_time_s": solve, "U": U}


def run_do_mpc(case: Case) -> dict:
    import do_mpc

    start = time.perf_counter()
    task = build_task(case.problem)
    o, s = task.ocp, task.settings
    N = s.intervals
    xs, us = o.x_scale, o.u_scale
    # the model in orv-ocp's scaled variables (z = x / x_scale, v = u / u_scale), so that
    # do-mpc's collocation residuals are scaled as orv-ocp's are
    model = do_mpc.model.Model("continuous")
    z = model.set_variable("_x", "z", (o.nx, 1))
    q = model.set_variable("_x", "q")            # the Lagrange integral
    clock = model.set_variable("_x", "t")
    v = model.set_variable("_u", "v", (o.nu, 1))
    x, u = z * ca.DM(xs), v * ca.DM(us)
    model.set_rhs("z", o.ode(x, _noz(x), u) / ca.DM(xs))
    model.set_rhs("q", o.lagrange(x, _noz(x), u, case.ref(clock)))
    model.set_rhs("t", ca.DM(1.0))
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = N
    mpc.settings.t_step = float(case.h[0])
    mpc.settings.state_discretization = "collocation"
    mpc.settings.collocation_type = "radau"
    mpc.settings.collocation_deg = s.degree
    mpc.settings.collocation_ni = 1
    mpc.settings.store_full_solution = True
    mpc.settings.nlpsol_opts = {"expand": True, "print_time": False, "ipopt": {**IPOPT, **QUIET}}
    mpc.set_objective(lterm=ca.DM(0), mterm=q)
    mpc.set_rterm(v=np.full(o.nu, o.rate_weight))
    mpc.bounds["lower", "_x", "z"] = o.x_lb / xs
    mpc.bounds["upper", "_x", "z"] = o.x_ub / xs
    mpc.bounds["lower", "_u", "v"] = o.u_lb / us
    mpc.bounds["upper", "_u", "v"] = o.u_ub / us
    mpc.setup()
    x0 = np.concatenate([task.x0 / xs, [0.0, 0.0]])
    mpc.x0 = x0
    mpc.set_initial_guess()
    X, U, Xc, _, _ = case.guess()
    Q, Qc = case.quadrature_guess(X, U, Xc)
    # do-mpc's layout: ["_x", k, 0, -1] is the grid state x_k; ["_x", k + 1, 0, j] for
    # j < d the collocation points of interval k and for j = d its end state (a copy of
    # x_{k+1}, tied to it by an equation)
    for k in range(N + 1):
        mpc.opt_x_num["_x", k, 0, -1] = np.concatenate([X[:, k] / xs, [Q[k], case.t_grid[k]]])
    for k in range(N):
        mpc.opt_x_num["_u", k, 0] = U[:, k] / us
        for j in range(s.degree):
            mpc.opt_x_num["_x", k + 1, 0, j] = np.concatenate([Xc[:, k, j] / xs, [Qc[k, j], case.t_colloc[k, j]]])
        mpc.opt_x_num["_x", k + 1, 0, s.degree] = np.concatenate([X[:, k + 1] / xs, [Q[k + 1], case.t_grid[k + 1]]])
    # do-mpc bounds the states of intervals 1..N-1 only; bound the last interval's too
    lb, ub = np.concatenate([o.x_lb / xs, [-np.inf] * 2]), np.concatenate([o.x_ub / xs, [np.inf] * 2])
    for j in range(s.degree + 1):
        mpc.lb_opt_x["_x", N, 0, j] = lb
        mpc.ub_opt_x["_x", N, 0, j] = ub
    build = time.perf_counter() - start
    start = time.perf_counter()
    mpc.make_step(x0)
    solve = time.perf_counter() - start
    stats = mpc.solver_stats
    U = np.hstack([np.array(mpc.opt_x_num["_u", k, 0]).reshape(o.nu, 1) for k in range(N)]) * us[:, None]
    qT = float(np.array(mpc.opt_x_num["_x", N, 0, -1]).ravel()[o.nx])
    return {"success": bool(stats.get("success")), "status": stats.get("return_status"),
            "own_objective": qT + case.rate_term(U), "iterations": stats.get("iter_count"),
            "build_time_s": build, "solve_time_s": solve, "U": U}


TOOLS = {"orv_ocp": (None, "orv-ocp"), "rockit": (run_rockit, "rockit-meco"),
         "do-mpc": (run_do_mpc, "do-mpc")}


def measure(tool: str, case: Case, runs: int) -> dict:
    """Median times over ``runs`` runs of one tool on one case; the last run's controls are
    replayed for the objective. A tool that raises is a failed row, not a crash.

    orv-ocp compiles its NLP functions once per model and keeps them in a cache: its row is
    the steady state (functions compiled by an earlier run, as for anyone who solves the
    model a second time) and ``cold_*`` the first solve of a model, compiling counted in the
    build (medians over ``runs`` runs, each with an empty cache)."""
    if tool == "orv_ocp":
        cold = []
        with tempfile.TemporaryDirectory() as top:
            try:
                for i in range(runs):                   # each in an empty cache
                    cold.append(run_orv_ocp(case, str(Path(top) / str(i))))
            except Exception:                           # the warm runs below report it
                cold = []
            warm = str(Path(top) / str(max(len(cold), 1) - 1))  # the last one's functions
            row = _measure(tool, case, runs, lambda c: run_orv_ocp(c, warm))
        med = statistics.median
        nan = float("nan")
        row["cold_compile_time_s"] = med(x["compile_time_s"] for x in cold) if cold else nan
        row["cold_build_time_s"] = med(x["build_time_s"] for x in cold) if cold else nan
        row["cold_total_time_s"] = (med(x["build_time_s"] + x["solve_time_s"] for x in cold)
                                    if cold else nan)
        return row
    return _measure(tool, case, runs, TOOLS[tool][0])


def _measure(tool: str, case: Case, runs: int, fn) -> dict:
    dist = TOOLS[tool][1]
    samples = []
    for _ in range(runs):
        try:
            samples.append(fn(case))
        except Exception as exc:
            samples.append({"success": False, "status": f"error: {str(exc).splitlines()[0][:200]}",
                            "own_objective": float("nan"), "iterations": None,
                            "build_time_s": float("nan"), "solve_time_s": float("nan"), "U": None})
            break
    last = samples[-1]
    b = statistics.median(x["build_time_s"] for x in samples)
    sv = statistics.median(x["solve_time_s"] for x in samples)
    return {"tool": tool, "version": version(dist), "problem": case.problem.name,
            "success": bool(last["success"]), "status": last["status"],
            "objective": case.replay_objective(last["U"]) if last["U"] is not None else float("nan"),
            "own_objective": last["own_objective"], "iterations": last["iterations"],
            "build_time_s": b, "solve_time_s": sv, "total_time_s": b + sv, "runs": len(samples)}


def compare_rows(rows: list[dict]) -> dict:
    """Per problem: each peer's objective relative to orv-ocp's, and orv-ocp's speed-up
    against the faster peer (total time)."""
    out = {}
    for name in dict.fromkeys(r["problem"] for r in rows):
        mine = next(r for r in rows if r["problem"] == name and r["tool"] == "orv_ocp")
        peers = [r for r in rows if r["problem"] == name and r["tool"] != "orv_ocp"]
        fastest = min((r for r in peers if r["success"]), key=lambda r: r["total_time_s"], default=None)
        out[name] = {
            "relative_objective": {r["tool"]: (r["objective"] - mine["objective"]) / abs(mine["objective"])
                                   for r in peers},
            "faster_peer": fastest["tool"] if fastest else None,
            "speedup_vs_faster_peer": fastest["total_time_s"] / mine["total_time_s"] if fastest else None,
            "speedup_vs_faster_peer_cold": (fastest["total_time_s"] / mine["cold_total_time_s"]
                                            if fastest else None),
        }
    return out


def scaling(quick: bool, known: list[dict] = ()) -> list[dict]:
    """Total time against N (2-unit ORV) and against n (N = 100), every tool, one run each;
    a point whose problem is in ``known`` (the main rows) reuses those rows."""
    Ns = (50, 200) if quick else (50, 100, 200, 400, 800)
    ns = (1, 4) if quick else (1, 2, 4, 8)
    cases = [("N", N, orv_ocp.from_dict(scaled_problem("orv", 2, N))) for N in Ns]
    cases += [("n", n, orv_ocp.from_dict(scaled_problem("orv", n, 100))) for n in ns]
    rows = []
    done = {(r["problem"], r["tool"]): r for r in known}
    for axis, value, problem in cases:
        case = None
        for tool in TOOLS:
            if (problem.name, tool) in done:
                row = {"axis": axis, "value": value, **done[problem.name, tool]}
            else:
                case = case or Case(problem)
                row = {"axis": axis, "value": value, **measure(tool, case, 1)}
            rows.append(row)
            print(f"scaling {axis}={value:<4}{tool:<9}{str(row['status'])[:24]:<26}it "
                  f"{row['iterations']!s:>4}  J {row['objective']:.6g}  total {row['total_time_s']:7.2f} s",
                  flush=True)
    return rows


def plot_scaling(rows: list[dict], path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, axis, label in ((axes[0], "N", "intervals N (2-unit ORV)"), (axes[1], "n", "units n (N = 100)")):
        for tool in TOOLS:
            pts = [(r["value"], r["total_time_s"], r["success"]) for r in rows
                   if r["axis"] == axis and r["tool"] == tool]
            if not pts:
                continue
            v, t, _ = zip(*pts)
            line, = ax.plot(v, t, "o-", label=f"{tool} build + solve")
            solve = [r["solve_time_s"] for r in rows if r["axis"] == axis and r["tool"] == tool]
            ax.plot(v, solve, "s--", color=line.get_color(), alpha=0.6, markersize=4,
                    label=f"{tool} solve")
            cold = [r.get("cold_total_time_s") for r in rows if r["axis"] == axis and r["tool"] == tool]
            if all(c is not None for c in cold):
                ax.plot(v, cold, "^:", color=line.get_color(), alpha=0.8, markersize=4,
                        label=f"{tool} first solve (compiling)")
            bad = [(a, b) for a, b, c in pts if not c]
            if bad:
                ax.plot(*zip(*bad), "x", color=line.get_color(), markersize=10)
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xlabel(label)
        ax.set_ylabel("time [s]")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(title="x: not converged", fontsize=8)
    fig.suptitle(f"Force tracking, Radau d = 3, IPOPT/MUMPS ({time.strftime('%Y-%m-%d')}, "
                 f"{os.cpu_count()} cores)")
    fig.tight_layout()
    tmp = Path(path).with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one run each, a small scaling sweep")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--json", required=True)
    parser.add_argument("--scaling", metavar="PNG", help="also run the scaling sweep and plot it here")
    parser.add_argument("--shipped-sine", action="store_true",
                        help=f"the 2-unit tasks at the shipped files' sine, not {SINE_FREQUENCY}")
    args = parser.parse_args()
    runs = 1 if args.quick else args.runs
    results = []
    for name, problem in problems(None if args.shipped_sine else SINE_FREQUENCY).items():
        case = Case(problem)
        for tool in TOOLS:
            row = measure(tool, case, runs)
            results.append(row)
            print(f"{name:<20}{tool:<9}{str(row['status'])[:26]:<28}it {row['iterations']!s:>4}  "
                  f"J {row['objective']:.8g}  build {row['build_time_s']:6.2f}  solve "
                  f"{row['solve_time_s']:6.2f}  total {row['total_time_s']:6.2f} s"
                  + (f"  (first solve, compiling: {row['cold_total_time_s']:.2f} s)"
                     if "cold_total_time_s" in row else ""), flush=True)
    summary = compare_rows(results)
    for name, c in summary.items():
        print(name, json.dumps(c))
    out = {"machine": {"python": platform.python_version(), "platform": platform.platform(),
                       "cpus": os.cpu_count(), "casadi": ca.__version__},
           "date": time.strftime("%Y-%m-%d"), "results": results, "summary": summary}
    _write(out, args.json)
    if args.scaling:
        out["scaling"] = scaling(args.quick, results)
        _write(out, args.json)
        plot_scaling(out["scaling"], args.scaling)


def _write(out: dict, path: str) -> None:
    tmp = Path(path).with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=1))
    os.replace(tmp, path)


if __name__ == "__main__":
    main()
