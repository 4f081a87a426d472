"""The integrators' BDF order: replays of the battery's and the shipped problems at BDF order up
to 2 against up to 5 (``orv_ocp.simulate.SAFE_ORDER`` and ``MAX_ORDER``).

    python benchmarks/integrator_order.py [--cases 40] [--seed 1] [--runs 3] [--json OUT]

Each OCP problem (the battery's first ``--cases`` cases, as ``battery.py`` draws them, and every
shipped problem with an ``[ocp]``) is replayed on its own model, as ``verify_by_replay`` does
(``simulate.replay`` at rtol 1e-8, atol 1e-9, sampled at the grid and collocation points), under
its feedforward guess's controls (no solve: the controls a first IPOPT iteration sees). Time:
the median over ``--runs`` of building and running the integrator; ``deviation``: the largest
state difference between the two orders, each state over its scale. Accuracy: figure2_chamber's
``[simulate]`` ramp at both orders against a run at rtol 1e-11 (its supply energy).
"""

from __future__ import annotations

import argparse
import importlib
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import orv_ocp  # noqa: E402
from orv_ocp.solve import Solver  # noqa: E402
from orv_ocp.tasks import build_task  # noqa: E402

sim = importlib.import_module("orv_ocp.simulate")     # (orv_ocp.simulate is also the function)


def at_order(order: int, fn):
    saved = sim.MAX_ORDER
    sim.MAX_ORDER = order
    try:
        return fn()
    finally:
        sim.MAX_ORDER = saved


def replay_row(path: Path, runs: int) -> dict | None:
    problem = orv_ocp.load(path)
    if problem.ocp is None:
        return None
    task = build_task(problem)
    solver = Solver(task)
    guess, _ = solver.initial_guess()
    _, U, _, _ = solver.nlp.unpack(guess)
    model, t = problem.model(), solver.nlp.t_grid
    times = np.union1d(t, solver.nlp.t_colloc.ravel())
    row, states = {"problem": path.stem}, {}
    for order in (sim.SAFE_ORDER, sim.MAX_ORDER):
        spent = []
        for _ in range(runs):
            start = time.perf_counter()
            try:
                states[order] = at_order(order, lambda: sim.replay(model, task.x0, t, U, times))[0]
            except Exception as exc:            # (a failure is a finding)
                row[f"order_{order}"] = f"failed: {str(exc)[-80:]}"
                break
            spent.append(time.perf_counter() - start)
        else:
            row[f"order_{order}_s"] = statistics.median(spent)
    if len(states) == 2:
        dev = np.abs(states[sim.MAX_ORDER] - states[sim.SAFE_ORDER]) / model.state_scale[:, None]
        row["deviation"] = float(dev.max())
        row["speedup"] = row[f"order_{sim.SAFE_ORDER}_s"] / row[f"order_{sim.MAX_ORDER}_s"]
    return row


def accuracy() -> dict:
    problem = orv_ocp.load(ROOT / "problems" / "figure2_chamber.toml")
    exact = orv_ocp.simulate(problem, rtol=1e-11, atol=1e-12).energy["supply"]
    out = {"exact_supply_J": exact}
    for order in (sim.SAFE_ORDER, sim.MAX_ORDER):
        supply = at_order(order, lambda: orv_ocp.simulate(problem).energy["supply"])
        out[f"order_{order}_relative_error"] = abs(supply - exact) / exact
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=40)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    from battery import generate, write_problems
    folder = Path(tempfile.mkdtemp(prefix="orv-ocp-order-"))
    paths = write_problems(generate(args.cases, args.seed), folder, args.seed) + sorted((ROOT / "problems").glob("*.toml"))
    rows = [r for r in (replay_row(p, args.runs) for p in paths) if r]
    for r in rows:
        print(f"{r['problem'][:46]:47s} " + "  ".join(
            f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items() if k != "problem"),
            flush=True)
    ratios = [r["speedup"] for r in rows if "speedup" in r]
    summary = {"problems": len(rows), "both_ran": len(ratios),
               "median_speedup": statistics.median(ratios), "min_speedup": min(ratios),
               "max_speedup": max(ratios),
               "max_deviation": max(r["deviation"] for r in rows if "deviation" in r),
               "accuracy": accuracy()}
    print(json.dumps(summary, indent=1))
    if args.json:
        args.json.write_text(json.dumps({"summary": summary, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
