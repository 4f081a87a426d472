"""MPC step times: the generated C step (RTI) against the IPOPT path, on the same states.

    python benchmarks/mpc_speed.py [--problem problems/orv_mpc.toml] [--ipopt-steps 150]

1. Runs the RTI controller in closed loop (Python/CasADi) and records the states it met.
2. Generates and compiles the C step, and times it on those states (and references, warm
   starts), checking that it returns what CasADi returns.
3. Times the IPOPT path (collocation NLP over the same horizon, warm-started) in closed loop
   for the first ``--ipopt-steps`` samples.
Prints medians, p95 and the ratio; the machines are shared, so medians.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import orv_ocp  # noqa: E402
from orv_ocp.mpc.codegen import generate  # noqa: E402
from orv_ocp.mpc.controller import MPC, parse_mpc, run_closed_loop  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--problem", default=str(ROOT / "problems" / "orv_mpc.toml"))
    parser.add_argument("--ipopt-steps", type=int, default=150)
    args = parser.parse_args()
    problem = orv_ocp.load(args.problem)
    run = run_closed_loop(problem, solver="rti")
    mpc = MPC(problem, solver="rti")
    s = mpc.settings
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        w0 = np.zeros(s.rti.horizon * len(mpc.model.controls))
        x0, ref0 = run.states[:, 0], np.asarray(s.reference(mpc.horizon_times), float)
        paths = generate(mpc.step_function, {"x": x0, "ref": ref0, "w": w0}, Path(tmp))
        build = time.perf_counter() - t0
        c_size = paths["c"].stat().st_size
        lib = ca.external("mpc_step", str(paths["library"]))
        c_times, worst = [], 0.0
        w = w0
        for k in range(len(run.t) - 1):
            ref = np.asarray(s.reference(run.t[k] + mpc.horizon_times), float)
            start = time.perf_counter()
            u, w_next, _ = lib(run.states[:, k], ref, w)
            c_times.append(time.perf_counter() - start)
            if k % 50 == 0:
                py = mpc.step_function(run.states[:, k], ref, w)
                worst = max(worst, float(np.max(np.abs(np.array(py[0]) - np.array(u)))))
            w = np.array(w_next).ravel()
    ipopt_settings = parse_mpc(problem)
    short = ipopt_settings.__class__(**{**ipopt_settings.__dict__,
                                        "duration": args.ipopt_steps * s.rti.sample_time})
    ipopt_run = run_closed_loop(problem, solver="ipopt", settings=short)
    c = np.array(c_times)
    ip = ipopt_run.step_times
    print(f"problem {problem.name}: {problem.system}, {problem.units} units, horizon {s.rti.horizon} x "
          f"{1e3 * s.rti.sample_time:g} ms")
    print(f"RTI closed loop (CasADi VM): tracking RMSE {run.tracking_rmse:.3g} N, step median "
          f"{1e3 * np.median(run.step_times):.3f} ms, {run.qp_failures} fallbacks")
    print(f"generated C: {c_size / 1e3:.0f} kB, generate + gcc {build:.1f} s; "
          f"step median {1e3 * np.median(c):.3f} ms, p95 {1e3 * np.percentile(c, 95):.3f} ms, "
          f"max {1e3 * c.max():.3f} ms over {len(c)} steps; |u_C - u_CasADi| <= {worst:.1e}")
    print(f"IPOPT path ({len(ip)} steps): step median {1e3 * np.median(ip):.2f} ms, p95 "
          f"{1e3 * np.percentile(ip, 95):.2f} ms, tracking RMSE {ipopt_run.tracking_rmse:.3g} N, "
          f"{ipopt_run.qp_failures} failed solves")
    print(f"ratio IPOPT / C (medians): {np.median(ip) / np.median(c):.0f}x")


if __name__ == "__main__":
    main()
