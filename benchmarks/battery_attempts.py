"""Where a battery run's solve time goes, by kind of attempt.

    python benchmarks/battery_attempts.py [DIR ...] [--json OUT]

Reads the result files a battery run wrote (``DIR/results/<case>.json``, ``DIR`` as given to
``battery.py --out``; ``out/battery`` by default) and sums each solve strategy's attempts
(``solver.strategy.attempts``: every IPOPT run with its build, guess and replay) by kind: the
continuation's wide NLP, its stiction steps, the first solve, restarts, raised band penalties,
refinements with held and with free controls, and the same again for the plain path a
continued force-tracking task falls back to. A case cut off by the time limit wrote no result
file and is not counted. Per kind: the attempts, the cases with one, IPOPT iterations, seconds
and their share of the total, and how many of the kind verified.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from orv_ocp.results import write_json  # noqa: E402
from orv_ocp.strategy import COMPENSATED  # noqa: E402

#: (kind, test on the attempt's name), first match wins; the plain path's and the friction-
#: compensated route's attempts are the same kinds behind their prefixes (:data:`PREFIXES`)
KINDS = (
    ("continuation: without friction", lambda n: n.startswith("continuation: without friction")),
    ("continuation: compensated (the problem's own)",
     lambda n: n.startswith("first, from the compensated")),
    ("continuation: wide NLP", lambda n: n.startswith("continuation: stand-ins x")),
    ("continuation: stiction steps", lambda n: n.startswith("continuation: stiction")),
    ("continuation: stiction 1 (the problem's own)",
     lambda n: n.startswith("first, from the continuation")),
    ("first solve, band elastic (beyond the valve)",
     lambda n: n.startswith("first, elastic band")),
    ("first solve", lambda n: n.startswith("first")),
    ("refinement, free controls", lambda n: n.startswith("refinement") and "(free controls)" in n),
    ("refinement, held controls", lambda n: n.startswith("refinement")),
    ("band penalty raised", lambda n: n.startswith("band penalty")),
    ("restart: spools rescaled", lambda n: n.startswith("restart: spools scaled")),
    ("restart", lambda n: n.startswith(("restart", "elastic band"))),
)
#: attempt-name prefix: the kind's prefix
PREFIXES = {"without the continuation: ": "plain path: ", COMPENSATED: "compensated route: "}


def kind(name: str) -> str:
    """The kind of an attempt named ``name`` (:data:`KINDS`), prefixed for the plain path and
    the friction-compensated route."""
    prefix = ""
    for start, label in PREFIXES.items():
        while name.startswith(start):
            name, prefix = name[len(start):], label
    for label, test in KINDS:
        if test(name):
            return prefix + label
    return prefix + "other"


def tally(folders: list[Path]) -> tuple[dict[str, dict], int]:
    """Per kind: attempts, cases, iterations, seconds, verified; and the number of cases read."""
    out: dict[str, dict] = {}
    cases = 0
    for folder in folders:
        for path in sorted((folder / "results").glob("*.json")):
            attempts = json.loads(path.read_text())["solver"].get("strategy", {}).get("attempts", [])
            cases += 1
            seen = set()
            for a in attempts:
                k = kind(a["attempt"])
                row = out.setdefault(k, {"attempts": 0, "cases": 0, "iterations": 0,
                                         "time_s": 0.0, "verified": 0})
                row["attempts"] += 1
                row["iterations"] += int(a["iterations"])
                row["time_s"] += float(a["time_s"])
                row["verified"] += bool(a["verified"])
                if k not in seen:
                    row["cases"] += 1
                    seen.add(k)
    return out, cases


def markdown(rows: dict[str, dict], cases: int) -> str:
    total = sum(r["time_s"] for r in rows.values()) or 1.0
    lines = [f"{cases} cases with a result file; attempts' own times (build, guess, IPOPT, replay)",
             "", "| kind | attempts | cases | iterations | time [s] | share | verified |",
             "|---|---|---|---|---|---|---|"]
    for k, r in sorted(rows.items(), key=lambda kv: -kv[1]["time_s"]):
        lines.append(f"| {k} | {r['attempts']} | {r['cases']} | {r['iterations']} | "
                     f"{r['time_s']:.1f} | {100 * r['time_s'] / total:.0f} % | {r['verified']} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="*", type=Path, default=[ROOT / "out" / "battery"],
                    help="battery output folders (battery.py --out; out/battery)")
    ap.add_argument("--json", type=Path, help="write the tally here")
    args = ap.parse_args(argv)
    missing = [str(f) for f in args.folders if not (f / "results").is_dir()]
    if missing:
        ap.error(f"no results folder in {', '.join(missing)} (a battery.py --out folder)")
    rows, cases = tally(args.folders)
    print(markdown(rows, cases), end="")
    if args.json:
        write_json(args.json, {"cases": cases, "kinds": rows})        # (atomically)
    return 0


if __name__ == "__main__":
    sys.exit(main())
