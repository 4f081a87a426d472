"""orv-ocp against rockit and do-mpc on the very same force-tracking OCPs.

    pip install '.[bench]'
    python benchmarks/peers.py [--quick] [--runs 3] --json OUT.json

Every tool gets orv-ocp's own CasADi functions (the ODE and the Lagrange integrand), the same
initial state, bounds, horizon, intervals, Radau collocation of the same degree, IPOPT with
MUMPS and the same tolerances, and `expand`. The reference is a CasADi interpolant of time, so
every tool sees the same F_ref(t). The rate regularisation is off (rate_weight = 0) so that the
objective is one functional for all: each tool's optimal controls are replayed through
orv-ocp's verification integrator (CVODES) with the Lagrange integrand as a quadrature, and
that replayed objective is what is compared. Each tool's own objective is reported too
(do-mpc sums its stage cost at interval starts, times the step, instead of integrating it).
All three start from orv-ocp's feedforward guess (rockit: set_initial on the control grid;
do-mpc: its opt_x_num at every collocation point); ``--constant-guess`` gives the peers the
initial state held constant instead. The peers' build time includes computing that guess.
"""

from __future__ import annotations

import argparse
import copy
import json
import platform
import statistics
import sys
import time
from importlib.metadata import version
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import orv_ocp  # noqa: E402
from ocp_speed import scaled_problem  # noqa: E402
from orv_ocp.solve import IPOPT_DEFAULTS, Solver  # noqa: E402
from orv_ocp.tasks import build_task  # noqa: E402

IPOPT = {k: v for k, v in IPOPT_DEFAULTS.items() if k not in ("sb",)}


def problems(quick: bool) -> dict:
    out = {}
    for name in ("orv_force_tracking", "mvs_force_tracking"):
        raw = copy.deepcopy(orv_ocp.load(ROOT / "problems" / f"{name}.toml").raw)
        raw["ocp"]["rate_weight"] = 0.0
        out[name] = orv_ocp.from_dict(raw)
    raw = scaled_problem("orv", 4, 100)
    raw["ocp"]["rate_weight"] = 0.0
    out["orv_4units"] = orv_ocp.from_dict(raw)
    if quick:
        out.pop("mvs_force_tracking")
    return out


def reference_function(task) -> ca.Function:
    tt = np.linspace(0.0, task.settings.horizon, 4001)
    return ca.interpolant("ref", "linear", [tt], task.reference_at(tt))


def replay_objective(task, U: np.ndarray) -> float:
    """The Lagrange integral of the plant under piecewise-constant U (CVODES quadrature)."""
    ocp = task.ocp
    ref = reference_function(task)
    z, u, t = ca.SX.sym("z", ocp.nx), ca.SX.sym("u", ocp.nu), ca.SX.sym("t")
    S = ca.DM(ocp.x_scale)
    grid = np.linspace(0.0, task.settings.horizon, U.shape[1] + 1)
    dae = {"x": z, "u": u, "t": t, "ode": ocp.ode(S * z, u) / S, "quad": ocp.lagrange(S * z, u, ref(t))}
    F = ca.integrator("J", "cvodes", dae, 0.0, list(grid),
                      {"abstol": 1e-9, "reltol": 1e-8, "quad_err_con": True, "max_order": 2,
                       "max_num_steps": 500000})
    controls = np.hstack([U[:, :1], U])
    out = F(x0=task.x0 / ocp.x_scale, u=controls)
    return float(np.array(out["qf"])[0, -1])


GUESS = {"use": True}


def feedforward(task):
    """orv-ocp's feedforward guess (X at the grid, U, X at the collocation points), SI, for the
    peers that take an initial guess (the issue: "where the peer allows, initial guess")."""
    if not GUESS["use"]:
        return None
    from orv_ocp.feedforward import feedforward_guess
    nlp = task.method().transcribe(task.ocp)
    return feedforward_guess(task, nlp)


def run_orv_ocp(problem):
    start = time.perf_counter()
    task = build_task(problem)
    solver = Solver(task)
    build = time.perf_counter() - start
    sol = solver.solve(verify=False)
    st = sol.stats
    return {"success": st["return_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level"),
            "status": st["return_status"], "own_objective": sol.objective,
            "iterations": st["iterations"], "build_time_s": build + st["guess_time_s"],
            "solve_time_s": st["time_s"], "U": sol.controls_grid, "task": task}


def run_rockit(problem):
    from rockit import DirectCollocation, Ocp

    start = time.perf_counter()
    task = build_task(problem)
    o, s = task.ocp, task.settings
    ref = reference_function(task)
    ocp = Ocp(t0=0, T=s.horizon)
    x = ocp.state(o.nx)
    u = ocp.control(o.nu)
    ocp.set_der(x, o.ode(x, u))
    ocp.add_objective(ocp.integral(o.lagrange(x, u, ref(ocp.t))))
    ocp.subject_to(ocp.at_t0(x) == task.x0)
    ocp.subject_to(o.x_lb <= (x <= o.x_ub))
    ocp.subject_to(o.u_lb <= (u <= o.u_ub))
    guess = feedforward(task)
    if guess is None:
        ocp.set_initial(x, task.x0)
    else:
        # as functions of time (rockit 0.6.7's numeric-matrix initial guesses fail on
        # CasADi 3.8: an unimported kron, then a DM.value call)
        X, U, _ = guess
        grid = np.linspace(0.0, s.horizon, s.intervals + 1)
        Xf = ca.interpolant("x_guess", "linear", [grid], X.ravel(order="F"))
        Uf = ca.interpolant("u_guess", "linear", [grid], np.hstack([U, U[:, -1:]]).ravel(order="F"))
        ocp.set_initial(x, Xf(ocp.t))
        ocp.set_initial(u, Uf(ocp.t))
    ocp.method(DirectCollocation(N=s.intervals, M=1, degree=s.degree, scheme="radau"))
    ocp.solver("ipopt", {"expand": True, "print_time": False,
                         "ipopt": {**IPOPT, "print_level": 0, "sb": "yes"}})
    build = time.perf_counter() - start
    start = time.perf_counter()
    try:
        sol = ocp.solve()
        status, stats = "Solve_Succeeded", sol.stats
    except Exception:            # rockit raises on a failed solve; take its last iterate
        sol = ocp.non_converged_solution
        stats = sol.stats
        status = stats.get("return_status", "failed")
    solve = time.perf_counter() - start
    _, us = sol.sample(u, grid="control")
    U = np.atleast_2d(np.asarray(us, float))
    U = U.reshape(-1, o.nu).T[:, : s.intervals] if U.ndim == 2 else U
    return {"success": stats.get("success", False), "status": stats.get("return_status", status),
            "own_objective": _value(sol, ocp.objective), "iterations": stats.get("iter_count"),
            "build_time_s": build, "solve_time_s": solve, "U": U, "task": task}


def _value(sol, expr) -> float:
    try:
        return float(sol.value(expr))
    except Exception:
        return float("nan")


def run_do_mpc(problem):
    import do_mpc

    start = time.perf_counter()
    task = build_task(problem)
    o, s = task.ocp, task.settings
    N, h = s.intervals, s.horizon / s.intervals
    model = do_mpc.model.Model("continuous")
    x = model.set_variable("_x", "x", (o.nx, 1))
    u = model.set_variable("_u", "u", (o.nu, 1))
    r = model.set_variable("_tvp", "ref")
    model.set_rhs("x", o.ode(x, u))
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = N
    mpc.settings.t_step = h
    mpc.settings.state_discretization = "collocation"
    mpc.settings.collocation_type = "radau"
    mpc.settings.collocation_deg = s.degree
    mpc.settings.collocation_ni = 1
    mpc.settings.store_full_solution = True
    mpc.settings.nlpsol_opts = {"expand": True, "print_time": False,
                                "ipopt": {**IPOPT, "print_level": 0, "sb": "yes"}}
    mpc.set_objective(lterm=o.lagrange(x, u, r), mterm=ca.DM(0))
    mpc.set_rterm(u=0.0)
    mpc.bounds["lower", "_x", "x"] = o.x_lb
    mpc.bounds["upper", "_x", "x"] = o.x_ub
    mpc.bounds["lower", "_u", "u"] = o.u_lb
    mpc.bounds["upper", "_u", "u"] = o.u_ub
    template = mpc.get_tvp_template()
    times = h * np.arange(N + 1)
    values = task.reference_at(times)

    def tvp(t_now):
        for k in range(N + 1):
            template["_tvp", k, "ref"] = values[k]
        return template

    mpc.set_tvp_fun(tvp)
    mpc.setup()
    mpc.x0 = task.x0
    mpc.set_initial_guess()
    guess = feedforward(task)
    if guess is not None:
        X, U, Xc = guess
        for k in range(N):
            mpc.opt_x_num["_u", k, 0] = U[:, k]
            mpc.opt_x_num["_x", k, 0, 0] = X[:, k]
            for j in range(s.degree):
                mpc.opt_x_num["_x", k, 0, j + 1] = Xc[:, k, j]
        mpc.opt_x_num["_x", N, 0, 0] = X[:, N]
    build = time.perf_counter() - start
    start = time.perf_counter()
    mpc.make_step(task.x0)
    solve = time.perf_counter() - start
    stats = mpc.solver_stats
    U = np.hstack([np.array(mpc.opt_x_num["_u", k, 0]).reshape(o.nu, 1) for k in range(N)])
    # do-mpc's own objective: its stage costs lterm(x_k, u_k, r_k) at the interval starts
    X = np.hstack([np.array(mpc.opt_x_num["_x", k, 0, -1]).reshape(o.nx, 1) for k in range(N)])
    own = float(sum(float(o.lagrange(X[:, k], U[:, k], values[k])) for k in range(N)))
    return {"success": bool(stats.get("success")), "status": stats.get("return_status"),
            "own_objective": own, "iterations": stats.get("iter_count"), "build_time_s": build,
            "solve_time_s": solve, "U": U, "task": task}


TOOLS = {"orv_ocp": (run_orv_ocp, "orv-ocp"), "rockit": (run_rockit, "rockit-meco"),
         "do-mpc": (run_do_mpc, "do-mpc")}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="two problems, one run each")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--json", required=True)
    parser.add_argument("--constant-guess", action="store_true",
                        help="give the peers the constant initial state instead of orv-ocp's feedforward")
    args = parser.parse_args()
    runs = 1 if args.quick else args.runs
    GUESS["use"] = not args.constant_guess
    results = []
    for pname, problem in problems(args.quick).items():
        for tool, (fn, dist) in TOOLS.items():
            samples = []
            for _ in range(runs):
                try:
                    samples.append(fn(problem))
                except Exception as exc:        # a tool that cannot run is a row, not a crash
                    samples.append({"success": False, "status": f"error: {str(exc).splitlines()[0][:200]}",
                                    "own_objective": float("nan"), "iterations": None,
                                    "build_time_s": float("nan"), "solve_time_s": float("nan"), "U": None})
                    break
            last = samples[-1]
            objective = replay_objective(last["task"], last["U"]) if last.get("U") is not None else float("nan")
            b = statistics.median(s["build_time_s"] for s in samples)
            sv = statistics.median(s["solve_time_s"] for s in samples)
            row = {"tool": tool, "version": version(dist), "problem": pname,
                   "success": bool(last["success"]), "status": last["status"],
                   "objective": objective, "own_objective": last["own_objective"],
                   "iterations": last["iterations"], "build_time_s": b, "solve_time_s": sv,
                   "total_time_s": b + sv, "runs": len(samples)}
            results.append(row)
            print(f"{pname:<20}{tool:<9}{str(row['status'])[:26]:<28}it {str(row['iterations']):>4}  "
                  f"J {objective:.6g}  build {b:6.2f}  solve {sv:6.2f}  total {b + sv:6.2f} s", flush=True)
    Path(args.json).write_text(json.dumps({
        "machine": {"python": platform.python_version(), "platform": platform.platform(),
                    "cpus": __import__("os").cpu_count(), "casadi": ca.__version__},
        "date": time.strftime("%Y-%m-%d"), "results": results}, indent=1))


if __name__ == "__main__":
    main()
