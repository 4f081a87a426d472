"""Issue 14 route 1, measured: the collocation states eliminated inside each interval.

    python benchmarks/condensed.py PROBLEM.toml [exact|limited-memory] [MAX_ITER]

A measurement prototype, not an orv-ocp route: each interval's Radau collocation equations
(orv-ocp's own ``interval`` function) are solved for the collocation states and algebraic
variables by CasADi's ``rootfinder`` (Newton, from the feedforward guess's collocation values),
so that IPOPT sees the grid states and controls only (x_{k+1} = the end of the implicit step,
and the interval's quadrature as the cost); its derivatives are CasADi's (the implicit function
theorem through the rootfinder, MX, uncompiled). Prints the full NLP's first solve and the
condensed one's: sizes, status, iterations, time, objective (IPOPT prints each function's time).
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
task = build_task(orv_ocp.load(path))
solver = Solver(task)
nlp = solver.nlp
lay = nlp.layout
nx, nu, nz, d, N = lay.nx, lay.nu, lay.nz, lay.degree, lay.intervals
assert lay.ns == 0
interval = nlp.interval
nr = task.ocp.r_size
# the full NLP, its first solve, for reference
t0 = time.perf_counter(); full = solver.solve(); t_full = time.perf_counter() - t0
print("full done", full.stats["iterations"], flush=True)
w0, _ = solver.initial_guess()
X0, U0, Xc0, Zc0 = nlp.unpack(w0)
sx = np.asarray(task.ocp.x_scale, float); su = np.asarray(task.ocp.u_scale, float)
sz = np.asarray(task.ocp.z_scale, float) if nz else np.zeros(0)
nV = (nx + nz) * d
V = ca.MX.sym("V", nV); Zk = ca.MX.sym("Zk", nx); U = ca.MX.sym("U", nu); h = ca.MX.sym("h")
Zc, Ya = V[:nx * d], V[nx * d:]
dummy = [ca.MX(0, 1), ca.MX.zeros(nx), ca.MX.zeros(nu)]
res, _ = interval(Zk, U, Zc, Ya, dummy[0], dummy[1], dummy[2], h, ca.MX.zeros(nr * d), ca.MX.zeros(nr))
G = ca.Function("G", [V, Zk, U, h], [res[:nV]])
rf = ca.rootfinder("rf", "newton", G, {"abstol": 1e-10, "max_iter": 50, "error_on_fail": False})
Vg = ca.MX.sym("Vg", nV); Uprev = ca.MX.sym("Uprev", nu); Rc = ca.MX.sym("Rc", nr * d); Re = ca.MX.sym("Re", nr)
Vs = rf(Vg, Zk, U, h)
res2, cost = interval(Zk, U, Vs[:nx * d], Vs[nx * d:], dummy[0], ca.MX.zeros(nx), Uprev, h, Rc, Re)
Zn = -res2[nV:nV + nx]      # continuity row: D.Z - Zn with Zn = 0 -> D.Z
step = ca.Function("step", [Zk, U, Uprev, h, Rc, Re, Vg], [Zn, cost])
Xs = ca.MX.sym("X", nx, N + 1); Us = ca.MX.sym("Us", nu, N)
w = ca.vertcat(ca.vec(Xs), ca.vec(Us))
x0p = ca.MX.sym("x0", nx); rc = ca.MX.sym("rc", nr * d, N); re = ca.MX.sym("re", nr, N); vg = ca.MX.sym("vg", nV, N)
prev = ca.horzcat(ca.MX.zeros(nu), Us[:, :-1])
Zn_all, costs = step.map(N, "serial")(Xs[:, :-1], Us, prev, ca.DM(nlp.h).T, rc, re, vg)
g = ca.vertcat(Xs[:, 0] - x0p / sx, ca.vec(Xs[:, 1:] - Zn_all))
f = ca.sum2(costs)
p = ca.vertcat(x0p, ca.vec(rc), ca.vec(re), ca.vec(vg))
opts = {k: v for k, v in IPOPT_DEFAULTS.items()}
if hess != "exact":
    opts["hessian_approximation"] = "limited-memory"
opts.update(print_level=5, sb="yes", max_iter=int(sys.argv[3]) if len(sys.argv) > 3 else 3000)
tb = time.perf_counter()
S = ca.nlpsol("c", "ipopt", {"x": w, "p": p, "f": f, "g": g}, {"ipopt": opts, "print_time": True})
print("build", time.perf_counter() - tb, flush=True)
r_c, r_g = solver.reference_samples()
# Xc0 is SI (nx, N, d): scaled, interval-major: [x_1; x_2; ...]
Vguess = np.concatenate([(Xc0 / sx[:, None, None]).transpose(2, 0, 1).reshape(d * nx, N),
                         (Zc0 / sz[:, None, None]).transpose(2, 0, 1).reshape(d * nz, N) if nz else np.zeros((0, N))])
lbx = np.concatenate([np.tile(task.ocp.x_lb / sx, N + 1), np.tile(task.ocp.u_lb / su, N)])
ubx = np.concatenate([np.tile(task.ocp.x_ub / sx, N + 1), np.tile(task.ocp.u_ub / su, N)])
wg = np.concatenate([(X0 / sx[:, None]).T.ravel(), (U0 / su[:, None]).T.ravel()])
pv = np.concatenate([task.x0, r_c[0].ravel(), r_g.T.ravel(), Vguess.T.ravel()])
t0 = time.perf_counter()
out = S(x0=np.clip(wg, lbx, ubx), p=pv, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
t_c = time.perf_counter() - t0
st = S.stats()
print(json.dumps({"problem": path.split("/")[-1], "hessian": hess, "vars_full": int(lay.size), "vars_condensed": int(w.numel()),
   "full": {"status": full.stats["return_status"], "it": full.stats["iterations"], "ipopt_s": round(full.stats["ipopt_time_s"], 3), "obj": full.objective},
   "condensed": {"status": st["return_status"], "it": st["iter_count"], "s": round(t_c, 3), "obj": float(out["f"])}}))
