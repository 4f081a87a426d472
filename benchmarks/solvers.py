"""Solver configurations on every shipped OCP problem and a 4-unit ORV task (issue 14).

    python benchmarks/solvers.py [--quick] [--runs 3] [--json OUT.json]

``"solver": "ipopt"`` is the plain configuration: the full collocation NLP (orv-ocp's
transcription, its functions in CasADi's virtual machine), IPOPT with MUMPS and IPOPT's own
default options, one solve from the feedforward guess. ``"default"`` is what ``orv-ocp solve``
does: compiled functions, orv-ocp's IPOPT options (``solve.IPOPT_DEFAULTS``) and its solve
strategy (restart, mesh refinement until the replay verifies: ``orv_ocp/strategy.py``).
Writes ``{"results": [{"problem", "solver", "success", "objective", "iterations",
"solve_time_s"}]}``: ``success`` means converged and verified on the problem's own model,
``iterations`` IPOPT's over every attempt, ``solve_time_s`` the median over ``--runs`` of the
wall time of the solve (guess, IPOPT, replay; the NLP built beforehand). ``--quick``: one run,
and the 4-unit task left out.
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import orv_ocp  # noqa: E402
from orv_ocp.solve import Solver  # noqa: E402
from orv_ocp.strategy import solve_verified  # noqa: E402
from orv_ocp.tasks import build_task  # noqa: E402

SHIPPED = ("orv_force_tracking", "mvs_force_tracking", "orv_min_energy", "compare_default")
#: IPOPT's own defaults for every option orv-ocp sets (print level aside).
PLAIN = {"tol": 1e-8, "acceptable_tol": 1e-6, "acceptable_iter": 15, "max_iter": 3000,
         "mu_strategy": "monotone", "bound_push": 1e-2, "bound_frac": 1e-2,
         "obj_scaling_factor": 1.0}


def four_unit_orv() -> orv_ocp.Problem:
    """orv_force_tracking on 4 units, its load and sine scaled as benchmarks/ocp_speed.py does."""
    base = orv_ocp.load(ROOT / "problems" / "orv_force_tracking.toml")
    raw = copy.deepcopy(base.raw)
    raw.update(name="orv4_force_tracking", units=4)
    raw["load"].update(stiffness="100000 N/m", damping="4000 N s/m")
    raw["ocp"]["reference"] = {"kind": "sine", "mean": "280 N", "amplitude": "200 N",
                               "frequency": "0.5 Hz"}
    return orv_ocp.from_dict(raw, source=base.source)


def timed(fn, runs: int):
    times, out = [], None
    for _ in range(runs):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return out, statistics.median(times)


def rows_for(problem: orv_ocp.Problem, runs: int) -> list[dict]:
    task = build_task(problem)
    plain = Solver(task, options=PLAIN, compiler=False)
    sol, t_plain = timed(plain.solve, runs)
    out = [{"problem": problem.name, "solver": "ipopt", "success": sol.success,
            "status": sol.status[:60], "objective": sol.objective,
            "iterations": sol.stats["iterations"], "solve_time_s": t_plain}]
    default = Solver(task)
    sol, t_default = timed(lambda: solve_verified(task, solver=default), runs)
    iterations = sum(a["iterations"] for a in sol.stats["strategy"]["attempts"])
    out.append({"problem": problem.name, "solver": "default", "success": sol.success,
                "status": sol.status[:60], "objective": sol.objective, "iterations": iterations,
                "solve_time_s": t_default, "intervals": sol.nlp.layout.intervals})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    runs = 1 if args.quick else args.runs
    problems = [orv_ocp.load(ROOT / "problems" / f"{name}.toml") for name in SHIPPED]
    if not args.quick:
        problems.append(four_unit_orv())
    results = []
    print("| problem | solver | success | iterations | objective | solve s |")
    print("|---|---|---|---|---|---|")
    for problem in problems:
        for row in rows_for(problem, runs):
            results.append(row)
            print(f"| {row['problem']} | {row['solver']} | {row['success']} | {row['iterations']} | "
                  f"{row['objective']:.4g} | {row['solve_time_s']:.2f} |", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"results": results}, indent=1))


if __name__ == "__main__":
    main()
