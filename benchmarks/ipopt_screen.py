"""IPOPT options screened on the battery's random problems: one IPOPT run per problem and option
set, from orv-ocp's feedforward guess, without the solve strategy (restarts, refinement).

    python benchmarks/ipopt_screen.py [--cases 40] [--seed 1] [--timeout 300]
                                      [--variants NAME ...] [--json OUT.json]

Each first solve is what the strategy starts from: an option set that converges and verifies
more of them, in fewer iterations, is worth a whole battery run
(``battery.py --ipopt KEY=VALUE``). Per case and option set: IPOPT's return status, whether the
replay on the problem's own model verifies it, iterations and IPOPT wall time, each in a
child process with a time limit. The summary per option set: converged, verified, the median
iterations and time over the cases every option set converged on, and the sum of times.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import battery  # noqa: E402

VARIANTS: dict[str, dict] = {
    "default": {},
    "mu_oracle probing": {"mu_oracle": "probing"},
    "mu_oracle loqo": {"mu_oracle": "loqo"},
    "mu_min 1e-9": {"mu_min": 1e-9},
    "never-monotone": {"adaptive_mu_globalization": "never-monotone-mode"},
    "mu_init 1e-3": {"mu_init": 1e-3},
    "monotone": {"mu_strategy": "monotone"},
    "kkt-error globalization": {"adaptive_mu_globalization": "kkt-error"},
    "bound_push 1e-2": {"bound_push": 1e-2, "bound_frac": 1e-2},
    "limited-memory": {"hessian_approximation": "limited-memory"},
}


def first_solve(table: dict, options: dict) -> dict:
    """One IPOPT run of a battery problem table with ``options`` on top of orv-ocp's."""
    import orv_ocp
    from orv_ocp.solve import SUCCESS, Solver
    from orv_ocp.tasks import build_task

    task = build_task(orv_ocp.from_dict(table))
    start = time.perf_counter()
    sol = Solver(task, options=options).solve()
    return {"status": sol.stats["return_status"], "converged": sol.stats["return_status"] in SUCCESS,
            "verified": bool(sol.success), "iterations": sol.stats["iterations"],
            "ipopt_time_s": sol.stats["time_s"], "total_s": time.perf_counter() - start,
            "objective": sol.objective}


def _child(table, options, conn):
    try:
        conn.send(first_solve(table, options))
    except Exception as exc:                       # a crash is a finding, reported as such
        conn.send({"status": f"error: {type(exc).__name__}", "converged": False, "verified": False})
    conn.close()


def in_child(table: dict, options: dict, timeout: float) -> dict:
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(table, options, child))
    proc.start()
    child.close()
    row = parent.recv() if parent.poll(timeout) else None
    proc.join(5.0)
    if proc.is_alive():
        proc.terminate()
        proc.join()
    return row or {"status": f"timeout after {timeout:g} s", "converged": False, "verified": False}


def summary(rows: list[dict], variants: list[str]) -> list[dict]:
    cases = sorted({r["case"] for r in rows})
    common = [c for c in cases if all(any(r["case"] == c and r["variant"] == v and r["converged"]
                                          for r in rows) for v in variants)]
    out = []
    for v in variants:
        mine = [r for r in rows if r["variant"] == v]
        both = [r for r in mine if r["case"] in common]
        out.append({
            "variant": v, "cases": len(mine),
            "converged": sum(r["converged"] for r in mine),
            "verified": sum(r["verified"] for r in mine),
            "common_cases": len(both),
            "median_iterations_common": statistics.median(r["iterations"] for r in both) if both else None,
            "median_ipopt_s_common": statistics.median(r["ipopt_time_s"] for r in both) if both else None,
            "sum_total_s": sum(r.get("total_s", 0.0) or 0.0 for r in mine),
        })
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=40)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=300.0)
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    rows = []
    for cid, _d, table in battery.generate(args.cases, args.seed):
        for v in args.variants:       # interleaved: the machine's drift hits every variant alike
            row = {"case": cid, "variant": v, **in_child(table, VARIANTS[v], args.timeout)}
            rows.append(row)
            print(f"{cid[:44]:44s} {v:20s} {row['status'][:28]:28s} verified={row['verified']!s:5s} "
                  f"it={row.get('iterations')} t={row.get('ipopt_time_s', float('nan')):.2f}", flush=True)
            if args.json:
                args.json.write_text(json.dumps({"rows": rows, "summary": summary(rows, args.variants)},
                                                indent=1))
    print("| options | converged | verified | median iterations (common) | median IPOPT s (common) | sum s |")
    print("|---|---|---|---|---|---|")
    for s in summary(rows, args.variants):
        print(f"| {s['variant']} | {s['converged']}/{s['cases']} | {s['verified']}/{s['cases']} | "
              f"{s['median_iterations_common']} | {s['median_ipopt_s_common']:.3g} | {s['sum_total_s']:.0f} |"
              if s["common_cases"] else f"| {s['variant']} | {s['converged']}/{s['cases']} | "
              f"{s['verified']}/{s['cases']} | - | - | {s['sum_total_s']:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
