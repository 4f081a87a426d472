"""Solve a family of tracking tasks, each warm-started from the previous solution.

    python examples/warm_start_amplitudes.py

One Solver (one NLP, built once); the reference is an NLP parameter, so a new amplitude needs
no rebuild, and primal and dual values carry over.
"""

import dataclasses

import orv_ocp
from orv_ocp.reference import Sine
from orv_ocp.solve import SUCCESS, Solver
from orv_ocp.tasks import build_task, parse_settings


PROBLEM = {
    "name": "warm_start_family", "system": "orv", "units": 2,
    "supply": {"pressure": "0.6 MPa"},
    "load": {"kind": "mass-spring", "mass": "1 kg", "stiffness": "50000 N/m",
             "damping": "2000 N s/m"},
    "ocp": {"objective": "force-tracking", "horizon": "2 s", "intervals": 100,
            "reference": {"kind": "sine", "mean": "140 N", "amplitude": "50 N",
                          "frequency": "0.5 Hz"}},
}


def main() -> None:
    problem = orv_ocp.from_dict(PROBLEM)
    base = parse_settings(problem)
    previous = None
    for amplitude in (50.0, 60.0, 70.0, 80.0, 90.0):
        settings = dataclasses.replace(base, reference=Sine(140.0, amplitude, 0.5))
        solver = Solver(build_task(problem, settings))
        sol = solver.solve(warm_start=previous.warm_start() if previous else None)
        print(f"amplitude {amplitude:5.1f} N: {sol.status:<28} {sol.stats['iterations']:3d} "
              f"iterations, RMSE {sol.tracking_rmse:.3g} N, supply {sol.energy['supply']:.4g} J")
        if sol.stats["return_status"] not in SUCCESS:   # an unverified optimum is reported above
            raise SystemExit(1)
        previous = sol


if __name__ == "__main__":
    main()
