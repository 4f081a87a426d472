"""Sweep throughput, cases per minute, with 1 and 2 local workers (and optionally Dask).

    python benchmarks/sweep_throughput.py [--cases 12] [--dask] [--no-compile]

Cases: the orv_force_tracking task (N = 100) over supply pressures, ORV and MVS. Each run
starts from an empty folder and an empty cache of compiled functions (every case is a new
model: its supply pressure is a constant of the compiled code, so each compiles once); the
figure includes worker start-up (spawned processes import CasADi), as a user's sweep does.
``--no-compile``: ``[ocp] compile = false`` (CasADi's virtual machine) for comparison.
"""

from __future__ import annotations

import argparse
import csv
import os
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--cases", type=int, default=12, help="even number of cases")
    parser.add_argument("--dask", action="store_true", help="also on a 2-worker LocalCluster")
    parser.add_argument("--no-compile", action="store_true", help="[ocp] compile = false")
    args = parser.parse_args()
    from orv_ocp.sweep import load_sweep, run_sweep

    pressures = [f"{0.5 + 0.1 * i / max(args.cases // 2 - 1, 1):.3f} MPa" for i in range(args.cases // 2)]
    with tempfile.TemporaryDirectory() as tmp:
        sweep_file = Path(tmp) / "sweep.toml"
        sweep_file.write_text(f'base = "{ROOT / "problems" / "orv_force_tracking.toml"}"\n[grid]\n'
                              f'"supply.pressure" = {pressures!r}\nsystem = ["orv", "mvs"]\n'.replace("'", '"')
                              + ('"ocp.compile" = [false]\n' if args.no_compile else ""))
        sweep = load_sweep(sweep_file)
        runs = [("local, 1 worker", {"workers": 1}), ("local, 2 workers", {"workers": 2})]
        cluster = None
        if args.dask:
            os.environ["ORV_OCP_CACHE"] = tempfile.mkdtemp(dir=tmp)      # the workers' cache
            from distributed import LocalCluster
            cluster = LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                   dashboard_address=None)
            runs.append(("dask, 2 workers", {"scheduler": cluster.scheduler_address}))
        for name, kw in runs:
            out = Path(tmp) / name.replace(" ", "_").replace(",", "")
            if "scheduler" not in kw:
                os.environ["ORV_OCP_CACHE"] = tempfile.mkdtemp(dir=tmp)  # empty for every run
            start = time.perf_counter()
            run_sweep(sweep, out, progress=False, **kw)
            wall = time.perf_counter() - start
            with open(out / "results.csv") as fh:
                rows = list(csv.DictReader(fh))
            ok = sum(r["success"] == "True" for r in rows)
            print(f"{name:<18} {len(rows)} cases ({ok} verified) in {wall:6.1f} s: "
                  f"{60 * len(rows) / wall:5.1f} cases/min")
        if cluster is not None:
            cluster.close()


if __name__ == "__main__":
    main()
