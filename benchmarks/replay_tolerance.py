"""The verification replay's tolerance: time against accuracy (solve.REPLAY_RTOL, REPLAY_ATOL).

    python benchmarks/replay_tolerance.py [--runs 5] [--json OUT.json] [PROBLEM.toml ...]

Each problem (default: the shipped OCPs and orv_force_tracking with a dynamic spool) is solved
once by ``Solver(task).solve()``; its controls are then replayed on the problem's own model,
as ``verify_by_replay`` does, at each tolerance pair of ``PAIRS`` (relative, absolute, on the
scaled states), the median wall time over ``--runs`` reported, and the replay's largest scaled
state deviation and relative energy-book difference against the replay at the tightest pair.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import orv_ocp  # noqa: E402
from orv_ocp.results import write_json  # noqa: E402
from orv_ocp.simulate import replay  # noqa: E402
from orv_ocp.solve import REPLAY_ATOL, REPLAY_RTOL, Solver  # noqa: E402
from orv_ocp.tasks import build_task  # noqa: E402

PAIRS = ((1e-10, 1e-11), (1e-8, 1e-9), (1e-7, 1e-8), (1e-6, 1e-7), (1e-5, 1e-6))
SHIPPED = ("orv_force_tracking", "mvs_force_tracking", "orv_min_energy", "compare_default")


def dynamic_spool() -> orv_ocp.Problem:
    """orv_force_tracking with the preset's 200 Hz spool and its 0.06 mm hysteresis."""
    base = orv_ocp.load(ROOT / "problems" / "orv_force_tracking.toml")
    raw = copy.deepcopy(base.raw)
    raw.update(name="orv_force_tracking_dynamic_spool")
    raw["valve"].update(spool="dynamic")
    raw["ocp"].update(refinements=0)
    return orv_ocp.from_dict(raw, source=base.source)


def rows_for(problem: orv_ocp.Problem, runs: int) -> list[dict]:
    task = build_task(problem)
    sol = Solver(task).solve()
    model = problem.model()
    args = (model, task.x0, sol.nlp.t_grid, sol.controls_grid, sol.t)
    rows, tight = [], None
    for rtol, atol in PAIRS:
        times = []
        for _ in range(runs):
            start = time.perf_counter()
            x, _, q = replay(*args, rtol=rtol, atol=atol)
            times.append(time.perf_counter() - start)
        tight = tight or (x, q)
        books = np.abs(tight[1][:, -1]).max()
        rows.append({"problem": problem.name, "rtol": rtol, "atol": atol,
                     "default": (rtol, atol) == (REPLAY_RTOL, REPLAY_ATOL),
                     "replay_time_s": statistics.median(times),
                     "max_deviation": float(np.max(np.abs(x - tight[0]) / model.state_scale[:, None])),
                     "books_difference": float(np.max(np.abs(q[:, -1] - tight[1][:, -1])) / books)})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("problems", nargs="*", type=Path)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    problems = ([orv_ocp.load(p) for p in args.problems] if args.problems else
                [orv_ocp.load(ROOT / "problems" / f"{n}.toml") for n in SHIPPED] + [dynamic_spool()])
    print("| problem | rtol / atol | replay [ms] | vs 1e-8 | max deviation (scaled) | books (relative) |")
    print("|---|---|---|---|---|---|")
    results = []
    for problem in problems:
        rows = rows_for(problem, args.runs)
        old = next(r["replay_time_s"] for r in rows if r["rtol"] == 1e-8)
        for r in rows:
            mark = " (default)" if r["default"] else ""
            print(f"| {r['problem']} | {r['rtol']:g} / {r['atol']:g}{mark} | "
                  f"{1e3 * r['replay_time_s']:.1f} | {r['replay_time_s'] / old:.2f}x | "
                  f"{r['max_deviation']:.1e} | {r['books_difference']:.1e} |", flush=True)
        results += rows
    if args.json:
        write_json(args.json, {"results": results})


if __name__ == "__main__":
    main()
