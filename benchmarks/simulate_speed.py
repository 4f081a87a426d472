"""Time `orv-ocp simulate problems/figure2.toml` as a whole process and the integration alone.

    python benchmarks/simulate_speed.py [--repeat 7]

Prints medians (and min/max) over the repeats; the machines are shared and noisy.
Targets (issue 2): whole process < 10 s, integration < 1 s.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--problem", default=str(ROOT / "problems" / "figure2.toml"))
    args = parser.parse_args()

    import orv_ocp

    problem = orv_ocp.load(args.problem)
    integration, build = [], []
    for _ in range(args.repeat):
        start = time.perf_counter()
        run = orv_ocp.simulate(problem)
        build.append(time.perf_counter() - start - run.wall_time)
        integration.append(run.wall_time)
    process = []
    with tempfile.TemporaryDirectory() as out:
        for _ in range(args.repeat):
            start = time.perf_counter()
            subprocess.run([sys.executable, "-m", "orv_ocp.cli", "simulate", args.problem,
                            "--out", out], check=True, capture_output=True)
            process.append(time.perf_counter() - start)

    def line(name, xs):
        return (f"{name:<28} median {statistics.median(xs):8.4f} s   "
                f"min {min(xs):8.4f}   max {max(xs):8.4f}   (n={len(xs)})")

    print(f"problem: {args.problem}  ({len(run.t)} samples, {run.t[-1]:g} s simulated)")
    print(line("integration (CVODES)", integration))
    print(line("model + integrator build", build))
    print(line("whole process (CLI)", process))
    print(f"energy closure residual: {run.energy_summary()['balance_residual']:.3e} J "
          f"of {run.energy['supply']:.4g} J supplied")


if __name__ == "__main__":
    main()
