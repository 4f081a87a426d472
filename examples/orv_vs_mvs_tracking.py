"""Track the same force with an ORV (one valve) and an MVS (one valve per unit), from Python.

    python examples/orv_vs_mvs_tracking.py [--out DIR]

No problem file: the problem is a dict, validated by ``orv_ocp.from_dict`` like a TOML file.
"""

import argparse

import orv_ocp


def problem(system: str) -> dict:
    return {
        "name": f"{system}_example", "system": system, "units": 2,
        "supply": {"pressure": "0.6 MPa"},
        "valve": {"port_width": "2 mm", "spool": "ideal"},
        "fam": {"braid_angle": "33 deg", "radius": "4.76 mm", "length": "200 mm"},
        "load": {"kind": "mass-spring", "mass": "1 kg", "stiffness": "50000 N/m",
                 "damping": "2000 N s/m"},
        "ocp": {"objective": "force-tracking", "horizon": "2 s", "intervals": 60,
                "reference": {"kind": "sine", "mean": "140 N", "amplitude": "90 N",
                              "frequency": "0.5 Hz"}},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", help="folder for plots")
    args = parser.parse_args()
    for system in ("orv", "mvs"):
        sol = orv_ocp.solve(orv_ocp.from_dict(problem(system)))
        e = sol.energy_summary()
        print(f"{system}: {sol.status}, RMSE {sol.tracking_rmse:.3g} N, supply {e['supply']:.4g} J, "
              f"throttling {e['throttling']:.4g} J (crossflow {e['crossflow']:.4g} J)")
        if not sol.success:
            raise SystemExit(1)
        if args.out:
            sol.plot(f"{args.out}/{system}")


if __name__ == "__main__":
    main()
