"""A battery of random optimal control problems of the kind users write, solved as they come.

    python benchmarks/battery.py [--cases N] [--seed S] [--out DIR] [--json OUT] [--workers K]
                                 [--timeout SECONDS] [--resume] [--ipopt KEY=VALUE ...]
                                 [--ocp KEY=VALUE ...] [--draw FACTOR=VALUE ...]

A seeded generator draws force-tracking and min-energy problems: ORV or MVS, 1 to 6 units, an
isometric or a mass-spring load (the free load has no force, so neither objective means
anything there), a sine or steps reference scaled to the bundle's static reach (so every
problem is feasible at rest), an ideal or a dynamic spool, a critically lapped or an overlapped
valve, rated 1, 4 or 38 L/min at 70 bar, supply 0.6 or 1 MPa; everything else at its default
(the chamber valve with the preset's radial clearance, the seed's FAM, 100 intervals of degree
3, IPOPT's default options). Nothing is tuned per case. Case i depends only on (seed, i), so
``--cases 10`` runs the first ten cases of ``--cases 40``.

Each problem is written as a problem file, ``DIR/problems/<case>.toml`` (``orv-ocp solve``
reruns it), then solved by orv-ocp's library exactly as ``orv-ocp solve`` does (``load`` and
``solve``: the feedforward guess, IPOPT, the replay), each in a child process with a time limit.
Each row (case, the draws, IPOPT's status, whether the replay verified it, force_rms, iterations
(the returned solve's, and all attempts' together), the whole solve time from loading the file
to the verified solution, warnings) is appended to ``DIR/battery.jsonl`` as soon as it is known
(flushed, fsynced); ``--resume`` skips the cases already there. ``--ipopt`` and ``--ocp`` write
an option into every case (to measure a setting across the battery, not on one problem);
``--draw spool=dynamic`` keeps only the cases of that draw (each the same case as in the full
battery). The summary: solve % (IPOPT converged), verify % (converged and verified), median
time, and the same by each draw. The JSON says where the compile cache was and whether it was
empty at the start (``ORV_OCP_CACHE`` sets it): from an empty cache, every case's time includes
compiling its NLP, which is most of a quick case's.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import statistics
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import orv_ocp  # noqa: E402
from orv_ocp.compiled import cache_dir  # noqa: E402
from orv_ocp.errors import ProblemError  # noqa: E402
from orv_ocp.results import write_atomic, write_json  # noqa: E402
from orv_ocp.solve import SUCCESS  # noqa: E402
from orv_ocp.statics import flow_warnings, force_range, static_reach  # noqa: E402
from orv_ocp.threads import single_threaded  # noqa: E402

SYSTEMS = ("orv", "mvs")
LOADS = ("isometric", "mass-spring")
REFERENCES = ("sine", "steps")
SPOOLS = ("ideal", "dynamic")
RATED_FLOWS_L_MIN = (1, 4, 38)
LAPS_MM = (0.0, 0.1)
OBJECTIVES = ("force-tracking", "min-energy")
SUPPLIES_MPA = (0.6, 1.0)
HORIZONS_S = (1.0, 2.0, 3.0)
#: The reference stays within these fractions of the static reach (the bundle's floor is 0 N
#: with the tank at 0 Pa).
REACH_LOW, REACH_HIGH = 0.05, 0.9
FACTORS = ("system", "units", "load", "reference", "spool", "valve_L_min", "lap_mm", "objective")


def _pick(rng: np.random.Generator, options):
    return options[int(rng.integers(len(options)))]


def _round(value: float, digits: int = 3) -> float:
    return float(f"{value:.{digits}g}")


def draw(seed: int, index: int) -> dict:
    """The draws of case ``index`` (a function of (seed, index) alone)."""
    rng = np.random.default_rng([seed, index])
    d = {"system": _pick(rng, SYSTEMS), "units": int(rng.integers(1, 7)),
         "load": _pick(rng, LOADS), "reference": _pick(rng, REFERENCES),
         "spool": _pick(rng, SPOOLS), "valve_L_min": _pick(rng, RATED_FLOWS_L_MIN),
         "lap_mm": _pick(rng, LAPS_MM), "objective": _pick(rng, OBJECTIVES),
         "supply_MPa": _pick(rng, SUPPLIES_MPA), "horizon_s": _pick(rng, HORIZONS_S)}
    if d["load"] == "isometric":
        d["contraction_mm"] = _round(rng.uniform(0.0, 15.0), 2)
    else:
        d["mass_kg"] = _pick(rng, (0.5, 1.0, 2.0))
        d["stiffness_N_m"] = 1000.0 * int(rng.integers(20, 101))
        d["damping_N_s_m"] = 100.0 * int(rng.integers(5, 31))
    # the reference's shape as fractions of the reach (scaled once the reach is known)
    if d["reference"] == "sine":
        d["mean_frac"] = rng.uniform(0.3, 0.6)
        d["amplitude_frac"] = rng.uniform(0.15, 0.4)
        d["frequency_Hz"] = _round(rng.uniform(0.25, 1.0), 2)
    else:
        levels = int(rng.integers(2, 5))
        d["step_fracs"] = [float(v) for v in rng.uniform(0.1, 0.85, levels)]
        d["rise_time_s"] = _pick(rng, (0.05, 0.1, 0.2))
    return d


def case_id(index: int, d: dict) -> str:
    load = "iso" if d["load"] == "isometric" else "spring"
    obj = "track" if d["objective"] == "force-tracking" else "energy"
    return (f"{index:03d}-{d['system']}{d['units']}-{load}-{d['reference']}-{d['spool']}-"
            f"{d['valve_L_min']}L-lap{d['lap_mm']:g}-{obj}")


def problem_table(index: int, d: dict) -> dict:
    """The problem file's table for draws ``d``: what a user writes, with unit strings."""
    load = ({"kind": "isometric", "contraction": f"{d['contraction_mm']:g} mm"}
            if d["load"] == "isometric" else
            {"kind": "mass-spring", "mass": f"{d['mass_kg']:g} kg",
             "stiffness": f"{d['stiffness_N_m']:g} N/m", "damping": f"{d['damping_N_s_m']:g} N s/m"})
    table = {
        "name": case_id(index, d), "system": d["system"], "units": d["units"],
        "supply": {"pressure": f"{d['supply_MPa']:g} MPa", "tank_pressure": "0 Pa"},
        "valve": {"rated_flow": f"{d['valve_L_min']:g} L/min", "rated_pressure_drop": "70 bar",
                  "lap": f"{d['lap_mm']:g} mm", "spool": d["spool"]},
        "load": load,
    }
    model = orv_ocp.from_dict(table).model()
    reach = static_reach(model)
    floor = float(force_range(model, 0.0)[0])
    span = reach - floor
    lo, hi = floor + REACH_LOW * span, floor + REACH_HIGH * span
    T = d["horizon_s"]
    if d["reference"] == "sine":
        mean = floor + d["mean_frac"] * span
        amplitude = min(d["amplitude_frac"] * span, hi - mean, mean - lo)
        reference = {"kind": "sine", "mean": f"{_round(mean, 4):g} N",
                     "amplitude": f"{_round(amplitude, 4):g} N",
                     "frequency": f"{d['frequency_Hz']:g} Hz"}
    else:
        k = len(d["step_fracs"])
        reference = {"kind": "steps", "times": [_round(T * i / k, 4) for i in range(k)],
                     "values": [f"{_round(floor + f * span, 4):g} N" for f in d["step_fracs"]],
                     "rise_time": f"{d['rise_time_s']:g} s"}
    table["ocp"] = {"objective": d["objective"], "horizon": f"{T:g} s", "reference": reference}
    return table


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)          # a TOML basic string for plain text
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"no TOML for {value!r}")


def toml_text(table: dict, header: str = "") -> str:
    """TOML for a problem table: top-level values, then one [table] per section (deeper tables
    inline)."""
    lines = [f"# {line}" for line in header.splitlines()]
    lines += [f"{k} = {_toml_value(v)}" for k, v in table.items() if not isinstance(v, dict)]
    for name, section in table.items():
        if isinstance(section, dict):
            lines += ["", f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in section.items()]
    return "\n".join(lines) + "\n"


def generate(cases: int, seed: int) -> list[tuple[str, dict, dict]]:
    """(case id, draws, problem table) of cases 0 .. cases-1."""
    out = []
    for i in range(cases):
        d = draw(seed, i)
        out.append((case_id(i, d), d, problem_table(i, d)))
    return out


def write_problems(cases, folder: Path, seed: int) -> list[Path]:
    paths = []
    for cid, d, table in cases:
        header = (f"battery case {cid} (seed {seed}): generated by benchmarks/battery.py, not tuned.\n"
                  f"Rerun: orv-ocp solve {cid}.toml --out out/{cid}")
        paths.append(write_atomic(folder / f"{cid}.toml", toml_text(table, header)))
    return paths


# -- solving --------------------------------------------------------------------------------

def solve_file(path: str, result_path: str | None = None) -> dict:
    """Load and solve a problem file as ``orv-ocp solve`` does; the row's solver fields."""
    start = time.perf_counter()
    try:
        sol = orv_ocp.solve(orv_ocp.load(path))
    except ProblemError as exc:
        return {"status": f"invalid: {exc}", "converged": False, "verified": False,
                "solve_time_s": time.perf_counter() - start}
    elapsed = time.perf_counter() - start
    if result_path:
        write_json(result_path, sol.to_json())
    v, st = sol.verification, sol.stats
    attempts = st.get("strategy", {}).get("attempts", [])
    return {"status": st["return_status"], "converged": st["return_status"] in SUCCESS,
            "verified": bool(sol.success), "result_status": sol.status,
            "force_rms": v.get("force_rms"), "max_deviation": v.get("max_deviation"),
            # the returned solve's IPOPT iterations and time, and the whole strategy's (every
            # attempt: continuation, restarts, refinements, raised penalties)
            "iterations": st["iterations"], "solve_time_s": elapsed, "ipopt_time_s": st["time_s"],
            "attempts": len(attempts),
            "iterations_all": sum(a["iterations"] for a in attempts) or st["iterations"],
            "tracking_rmse_N": sol.tracking_rmse,
            "metering_fraction": sol.sizing.metering_fraction if sol.sizing else None,
            "warnings": list(sol.warnings),
            # the task asks for more flow than the valve passes (statics.flow_warnings, generous
            # bounds): a band reported missed is then the problem's answer, not a solver failure
            "beyond_valve": bool(flow_warnings(sol.task.model, sol.task.settings.reference,
                                               sol.task.settings.horizon))}


def _child(path: str, result_path: str, conn) -> None:
    single_threaded()           # as a sweep's worker: the cases run side by side
    try:
        conn.send(solve_file(path, result_path))
    except Exception as exc:          # a crash is a finding of the battery, reported as such
        conn.send({"status": f"error: {type(exc).__name__}: {str(exc).splitlines()[-1] if str(exc) else ''}",
                   "converged": False, "verified": False})
    conn.close()


def solve_in_child(path: Path, result_path: Path, timeout: float) -> dict:
    """:func:`solve_file` in a child process, stopped after ``timeout`` seconds."""
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(str(path), str(result_path), child))
    start = time.perf_counter()
    proc.start()
    child.close()
    row = None
    if parent.poll(timeout):
        try:
            row = parent.recv()
        except EOFError:
            row = None
    proc.join(5.0)
    if proc.is_alive():
        proc.terminate()
        proc.join()
    if row is None:
        reason = (f"timeout after {timeout:g} s" if time.perf_counter() - start >= timeout
                  else f"the solving process died (exit code {proc.exitcode})")
        row = {"status": reason, "converged": False, "verified": False,
               "solve_time_s": time.perf_counter() - start}
    return row


def _append(path: Path, row: dict) -> None:
    with open(path, "a") as fh:
        fh.write(json.dumps(row) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def read_rows(path: Path) -> list[dict]:
    """Rows of ``battery.jsonl`` (a line torn by a kill is dropped)."""
    rows = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return rows


# -- the summary ------------------------------------------------------------------------------

def summary(rows: list[dict]) -> dict:
    times = [r["solve_time_s"] for r in rows if r.get("solve_time_s") is not None]
    n = len(rows)
    return {"cases": n,
            "solve_pct": 100.0 * sum(r["converged"] for r in rows) / n if n else None,
            "verify_pct": 100.0 * sum(r["verified"] for r in rows) / n if n else None,
            "band_missed": sum(_band_missed(r) for r in rows),
            "band_missed_beyond_valve": sum(_band_missed(r) and bool(r.get("beyond_valve"))
                                            for r in rows),
            "median_time_s": statistics.median(times) if times else None}


def _band_missed(row: dict) -> bool:
    """A min-energy case whose solve says its force band cannot hold (the least-violating
    trajectory misses it): a finding about the problem, still not a verified optimum."""
    return str(row.get("result_status") or "").startswith("infeasible: the band")


def by_factor(rows: list[dict]) -> dict[str, dict[str, dict]]:
    out = {}
    for factor in FACTORS:
        groups: dict[str, list] = {}
        for r in rows:
            groups.setdefault(str(r[factor]), []).append(r)
        out[factor] = {k: summary(v) for k, v in sorted(groups.items(), key=lambda kv: _order(kv[0]))}
    return out


def _order(key: str):
    try:
        return (0, float(key), "")
    except ValueError:
        return (1, 0.0, key)


def markdown(rows: list[dict]) -> str:
    """The summary table, a table by draw, and the cases that failed with their statuses."""
    s = summary(rows)
    lines = ["| cases | solved (IPOPT converged) | verified | band missed (reported infeasible) | "
             "of them, beyond the valve's flow | median solve time [s] |",
             "|---|---|---|---|---|---|",
             f"| {s['cases']} | {s['solve_pct']:.0f} % | {s['verify_pct']:.0f} % | "
             f"{s['band_missed']} | {s['band_missed_beyond_valve']} | {s['median_time_s']:.3g} |", "",
             "| draw | value | cases | solved | verified | median time [s] |",
             "|---|---|---|---|---|---|"]
    for factor, groups in by_factor(rows).items():
        for value, g in groups.items():
            lines.append(f"| {factor} | {value} | {g['cases']} | {g['solve_pct']:.0f} % | "
                         f"{g['verify_pct']:.0f} % | {g['median_time_s']:.3g} |")
    failed = [r for r in rows if not r["verified"]]
    if failed:
        lines += ["", "| case | status | force_rms | max deviation | iterations (all attempts) "
                  "| time [s] |",
                  "|---|---|---|---|---|---|"]
        for r in failed:
            lines.append(f"| {r['case']} | {_short(r)} | {_fmt(r.get('force_rms'))} | "
                         f"{_fmt(r.get('max_deviation'))} | "
                         f"{r.get('iterations_all', r.get('iterations', '-'))} | "
                         f"{_fmt(r.get('solve_time_s'))} |")
    return "\n".join(lines) + "\n"


def _short(row: dict) -> str:
    if _band_missed(row):
        beyond = "; the reference asks for more flow than the valve passes" \
            if row.get("beyond_valve") else ""
        return ("band missed (" + row["result_status"].split("; ")[1].split(" (widen")[0]
                + beyond + ")")
    if row["converged"] and not row["verified"]:
        return f"unverified ({row['status']})"
    return row["status"].replace("|", "/")


def _fmt(value) -> str:
    return "-" if value is None else f"{value:.3g}"


def _pairs(ap, flag: str, items: list[str]) -> dict:
    """KEY=VALUE items as a dict, numbers as numbers."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            ap.error(f"{flag} must be KEY=VALUE (got {item!r})")
        try:
            out[key] = int(value) if value.lstrip("-").isdigit() else float(value)
        except ValueError:
            out[key] = value
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=40, help="number of cases (40)")
    ap.add_argument("--seed", type=int, default=1, help="generator seed (1)")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "battery",
                    help="folder for the problem files, battery.jsonl and results (out/battery)")
    ap.add_argument("--json", type=Path, help="write the rows and the summary here")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per case (600)")
    ap.add_argument("--resume", action="store_true", help="skip the cases already in battery.jsonl")
    ap.add_argument("--workers", type=int, default=1, help="cases solved at a time (1)")
    ap.add_argument("--ipopt", action="append", default=[], metavar="KEY=VALUE",
                    help="an IPOPT option written into every case's [ocp.solver] (repeatable): "
                         "to measure options across the battery, not on one problem")
    ap.add_argument("--ocp", action="append", default=[], metavar="KEY=VALUE",
                    help="an [ocp] key written into every case (repeatable), e.g. continuation=1")
    ap.add_argument("--draw", action="append", default=[], metavar="FACTOR=VALUE",
                    help=f"keep only the cases with this draw (repeatable; factors: "
                         f"{', '.join(FACTORS)})")
    args = ap.parse_args(argv)
    if args.cases < 1:
        ap.error(f"--cases must be at least 1 (got {args.cases})")
    if args.workers < 1:
        ap.error(f"--workers must be at least 1 (got {args.workers})")

    cache = cache_dir()     # what the times include: compiling, unless the cache holds it
    cache_state = {"compile_cache": str(cache),
                   "compile_cache_empty_at_start": not (cache.exists() and any(cache.iterdir()))}
    cases = generate(args.cases, args.seed)
    options = _pairs(ap, "--ipopt", args.ipopt)
    ocp = _pairs(ap, "--ocp", args.ocp)
    draws = _pairs(ap, "--draw", args.draw)
    unknown = sorted(set(draws) - set(FACTORS))
    if unknown:
        ap.error(f"--draw factor must be one of {', '.join(FACTORS)} (got {unknown[0]!r})")
    cases = [c for c in cases if all(str(c[1][k]) == str(v) for k, v in draws.items())]
    for _, _, table in cases:
        if options:
            table["ocp"].setdefault("solver", {}).update(options)
        table["ocp"].update(ocp)
    paths = write_problems(cases, args.out / "problems", args.seed)
    log = args.out / "battery.jsonl"
    done = {(r["seed"], r["case"]) for r in read_rows(log)} if args.resume else set()
    if not args.resume and log.exists():
        log.unlink()
    def run(case):
        (cid, d, _), path = case
        row = {"seed": args.seed, "case": cid, **{k: d[k] for k in FACTORS},
               "file": str(path.relative_to(args.out))}
        row.update(solve_in_child(path, args.out / "results" / f"{cid}.json", args.timeout))
        return row

    todo = [c for c in zip(cases, paths) if (args.seed, c[0][0]) not in done]
    # each case solves in its own child process: threads only wait for them
    with ThreadPoolExecutor(max_workers=args.workers) as pool:
        for future in as_completed([pool.submit(run, c) for c in todo]):
            row = future.result()
            _append(log, row)
            print(f"{row['case']}: {_short(row)}, {row.get('iterations_all', '-')} iterations in "
                  f"{row.get('attempts', '-')} attempts, "
                  f"{_fmt(row.get('solve_time_s'))} s", flush=True)
    ids = {cid for cid, _, _ in cases}
    rows = [r for r in read_rows(log) if r["seed"] == args.seed and r["case"] in ids]
    text = markdown(rows)
    print(text, end="")
    if args.json:
        write_json(args.json, {"seed": args.seed, "cases": args.cases, **cache_state,
                               "summary": summary(rows),
                               "by_draw": by_factor(rows), "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
