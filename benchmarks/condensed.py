"""Issue 14 route 1, measured: the collocation states eliminated inside each interval.

    python benchmarks/condensed.py PROBLEM.toml [exact|limited-memory] [MAX_ITER]

A measurement prototype, not an orv-ocp route: each interval's Radau collocation equations
(orv-ocp's own ``interval`` function) are solved for the collocation states and algebraic
variables by CasADi's ``rootfinder`` (Newton, from the feedforward guess's collocation values),
so that IPOPT sees the grid states and controls only (x_{k+1} = the end of the implicit step,
and the interval's quadrature as the cost); its derivatives are CasADi's (the implicit function
theorem through the rootfinder, MX, uncompiled). Prints the full NLP's first solve and the
condensed one's: sizes, status, iterations, time, objective (IPOPT prints each function's time).
The condensed NLP bounds the grid states only (the full one bounds the collocation points too).
"""
import sys, time, json
from pathlib import Path
import numpy as np, casadi as ca
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import orv_ocp
from orv_ocp.solve import Solver, IPOPT_DEFAULTS
from orv_ocp.tasks import build_task

path = sys.argv[1]
hess = sys.argv[2] if len(sys.argv) > 2 else "exact"
max_iter = int(sys.argv[3]) if len(sys.argv) > 3 else 3000
task = build_task(orv_ocp.load(path))
solver = Solver(task)
nlp, lay = solver.nlp, solver.nlp.layout
nx, nu, nz, d, N = lay.nx, lay.nu, lay.nz, lay.degree, lay.intervals
nr = task.ocp.r_size
assert lay.ns == 0, "force tracking only (no elastic band)"
full = solver.solve()                                   # the full NLP's first solve
w0, _ = solver.initial_guess()
X0, U0, Xc0, Zc0 = nlp.unpack(w0)
sx, su = np.asarray(task.ocp.x_scale, float), np.asarray(task.ocp.u_scale, float)
sz = np.asarray(task.ocp.z_scale, float) if nz else np.zeros(0)

# one interval's implicit step: its first (nx + nz) d rows (collocation and algebraic equations)
# depend on the start state, the control and h only; the next nx rows are D.Z - Zn
nV = (nx + nz) * d
V, Zk, U, h = ca.MX.sym("V", nV), ca.MX.sym("Zk", nx), ca.MX.sym("U", nu), ca.MX.sym("h")
Vg, Uprev = ca.MX.sym("Vg", nV), ca.MX.sym("Uprev", nu)
Rc, Re = ca.MX.sym("Rc", nr * d), ca.MX.sym("Re", nr)
no_slack, no_end = ca.MX(0, 1), ca.MX.zeros(nx)
res, _ = nlp.interval(Zk, U, V[:nx * d], V[nx * d:], no_slack, no_end, ca.MX.zeros(nu), h,
                      ca.MX.zeros(nr * d), ca.MX.zeros(nr))
G = ca.Function("G", [V, Zk, U, h], [res[:nV]])
rf = ca.rootfinder("rf", "newton", G, {"abstol": 1e-10, "max_iter": 50, "error_on_fail": False})
Vs = rf(Vg, Zk, U, h)
res, cost = nlp.interval(Zk, U, Vs[:nx * d], Vs[nx * d:], no_slack, no_end, Uprev, h, Rc, Re)
step = ca.Function("step", [Zk, U, Uprev, h, Rc, Re, Vg], [-res[nV:nV + nx], cost])

# the condensed NLP: grid states and controls only
Xs, Us = ca.MX.sym("X", nx, N + 1), ca.MX.sym("Us", nu, N)
x0p, rc, re = ca.MX.sym("x0", nx), ca.MX.sym("rc", nr * d, N), ca.MX.sym("re", nr, N)
vg = ca.MX.sym("vg", nV, N)
prev = ca.horzcat(ca.MX.zeros(nu), Us[:, :-1])
ends, costs = step.map(N, "serial")(Xs[:, :-1], Us, prev, ca.DM(nlp.h).T, rc, re, vg)
problem = {"x": ca.vertcat(ca.vec(Xs), ca.vec(Us)), "f": ca.sum2(costs),
           "g": ca.vertcat(Xs[:, 0] - x0p / sx, ca.vec(Xs[:, 1:] - ends)),
           "p": ca.vertcat(x0p, ca.vec(rc), ca.vec(re), ca.vec(vg))}
opts = {**IPOPT_DEFAULTS, "print_level": 5, "sb": "yes", "max_iter": max_iter}
if hess != "exact":
    opts["hessian_approximation"] = "limited-memory"
S = ca.nlpsol("condensed", "ipopt", problem, {"ipopt": opts, "print_time": True})

# Newton's guess per interval: the feedforward's collocation values, scaled, point-major
r_c, r_g = solver.reference_samples()
guess = [(Xc0 / sx[:, None, None]).transpose(2, 0, 1).reshape(d * nx, N)]
if nz:
    guess.append((Zc0 / sz[:, None, None]).transpose(2, 0, 1).reshape(d * nz, N))
Vguess = np.concatenate(guess)
lbx = np.concatenate([np.tile(task.ocp.x_lb / sx, N + 1), np.tile(task.ocp.u_lb / su, N)])
ubx = np.concatenate([np.tile(task.ocp.x_ub / sx, N + 1), np.tile(task.ocp.u_ub / su, N)])
wg = np.concatenate([(X0 / sx[:, None]).T.ravel(), (U0 / su[:, None]).T.ravel()])
pv = np.concatenate([task.x0, r_c[0].ravel(), r_g.T.ravel(), Vguess.T.ravel()])
start = time.perf_counter()
out = S(x0=np.clip(wg, lbx, ubx), p=pv, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
elapsed = time.perf_counter() - start
st = S.stats()
print(json.dumps({
    "problem": Path(path).name, "hessian": hess,
    "variables": {"full": int(lay.size), "condensed": int(problem["x"].numel())},
    "full": {"status": full.stats["return_status"], "iterations": full.stats["iterations"],
             "ipopt_s": round(full.stats["ipopt_time_s"], 3), "objective": full.objective},
    "condensed": {"status": st["return_status"], "iterations": st["iter_count"],
                  "s": round(elapsed, 3), "objective": float(out["f"])}}))
