"""Minimum-energy force steps on an isometric 3-unit ORV bundle, with an end target.

    python examples/min_energy_isometric.py [--out DIR]

Built in Python: the force must stay within 3 N of a staircase reference; the spool must end
back at its starting switch point.
"""

import argparse

import orv_ocp


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", help="folder for plots")
    args = parser.parse_args()
    table = {
        "name": "isometric_steps", "system": "orv", "units": 3,
        "supply": {"pressure": "0.6 MPa"},
        "fam": {"braid_angle": "33 deg", "radius": "4.76 mm", "length": "200 mm"},
        "load": {"kind": "isometric", "contraction": "5 mm"},
        "ocp": {"objective": "min-energy", "horizon": "1.2 s", "intervals": 60,
                "tolerance": "3 N",
                "reference": {"kind": "steps", "times": [0.0, 0.3, 0.6, 0.9],
                              "values": ["100 N", "250 N", "400 N", "100 N"]}},
    }
    sol = orv_ocp.solve(orv_ocp.from_dict(table))
    e = sol.energy_summary()
    worst = abs(sol.sample("force") - sol.force_ref)[1:].max()
    print(f"{sol.status}: supply {e['supply']:.4g} J, meter-in {e['meter_in']:.4g} J, exhaust "
          f"{e['exhaust']:.4g} J, crossflow {e['crossflow']:.4g} J; worst force error {worst:.3g} N")
    if args.out:
        sol.plot(args.out)
    if not sol.success:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
