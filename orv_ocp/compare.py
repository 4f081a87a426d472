"""ORV vs MVS: the same task solved for one valve with n ports and for n valves.

Same FAMs, same valve size per port, same reference, same initial state, same objective: the
problem file is solved once as ``system = "orv"`` and once as ``system = "mvs"`` (and, with
``semu``, for a single equivalent motor unit: one FAM with the bundle's total cross-section).
The MVS is solved from two starts: the ORV optimum mapped onto its valves (``s_k = s - c_k``,
held at the stop where that passes the stroke: the openings are saturated there; with crossflow
off, ideal spools and sharp-edged ports that start is feasible with the ORV's objective, and on
min-energy tasks it finds frugal optima the MVS feedforward misses), and its own feedforward (as
``orv-ocp solve`` of the MVS does, so the comparison's MVS is never worse than a solve of it); a
verified optimum is kept before an unverified one, then the lower objective. Every solve goes
through the solve strategy (:mod:`orv_ocp.strategy`).
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import io
import math
from contextlib import contextmanager
from pathlib import Path
from dataclasses import dataclass

import numpy as np

from .errors import ProblemError
from .physics.energy import ENERGY_KEYS
from .problem import Problem, as_problem, from_dict
from .solve import SUCCESS, Solution, Solver
from .strategy import LOG, beyond_the_valve, on_grid, pressure_bounds, solve_verified
from .tasks import build_task

SYSTEMS = ("orv", "mvs", "semu")


def variant(problem: Problem, system: str) -> Problem:
    """The problem for ``system``: "orv", "mvs", or "semu" (one unit whose FAM has the total
    cross-section of the bundle: radius sqrt(sum r_k^2), same braid angle and length)."""
    raw = copy.deepcopy(problem.raw)
    for unused in ("simulate", "mpc"):    # (a compare runs neither; their rows are per system)
        raw.pop(unused, None)
    valve = raw.setdefault("valve", {})
    if system == "orv":
        raw["system"] = "orv"
    else:
        raw["system"] = "mvs"
        valve.pop("crossflow", None)     # the seed's eq. 4 is the ORV's alone
    if system == "semu":
        fam = problem.fams[0]
        if any((f.braid_angle, f.length) != (fam.braid_angle, fam.length) for f in problem.fams):
            angles = sorted({round(math.degrees(f.braid_angle), 6) for f in problem.fams})
            lengths = sorted({round(f.length * 1e3, 6) for f in problem.fams})
            raise ProblemError(f"--semu needs units of one braid angle and length (the single "
                               f"equivalent unit is one FAM of the bundle's cross-section); "
                               f"[[fam]] gives braid_angle {', '.join(f'{a:g} deg' for a in angles)} "
                               f"and length {', '.join(f'{v:g} mm' for v in lengths)}")
        radius = math.sqrt(sum(f.radius**2 for f in problem.fams))
        raw["units"] = 1
        raw["fam"] = {"braid_angle": fam.braid_angle, "radius": radius, "length": fam.length,
                      "dead_volume": sum(f.dead_volume for f in problem.fams)}
        raw["name"] = f"{problem.name}_semu"
    with _as(system, problem):
        return from_dict(raw, source=problem.source)


@contextmanager
def _as(system: str, problem: Problem):
    """A ProblemError of ``problem`` posed for another ``system`` names that system."""
    try:
        yield
    except ProblemError as exc:
        if system == problem.system or str(exc).startswith("the problem as "):
            raise
        raise ProblemError(f"the problem as {system.upper()} (compare solves it so): {exc}") from None


def _task(problem: Problem, system: str):
    with _as(system, problem):
        return build_task(variant(problem, system))


def orv_to_mvs_guess(orv: Solution, mvs_solver: Solver) -> np.ndarray:
    """The ORV optimum as an MVS decision vector: each MVS spool k at s - c_k (and its
    velocity or command likewise), pressures and the load unchanged, the MVS's chamber
    pressures solved consistent with them (one chamber per valve). An ORV optimum found on
    a refined grid is interpolated onto the MVS's (:func:`orv_ocp.strategy.on_grid`)."""
    om, mm = orv.model, mvs_solver.task.model
    X, U, Xc = on_grid(orv, mvs_solver.nlp)
    per = len(om.spool.states_per_spool)
    n = mm.units
    shift = np.array([om.valve.switch_point(k) for k in range(n)])

    low, high = mm.valve.stroke

    def spools(A):            # rows of the ORV spool states -> n MVS spools (at most at the
        rows = []             # stop, as the MVS holds them: the openings saturate there)
        for k in range(n):
            rows.append(np.clip(A[0] - shift[k], low, high))
            if per == 2:
                rows.append(A[1])
        return rows

    Xm = np.vstack(spools(X) + [X[per:]])
    Xcm = np.concatenate([np.stack(spools(Xc)), Xc[per:]], axis=0)
    if mm.spool.velocity_controlled:
        Um = np.tile(U, (n, 1))
    else:     # command: K_orv u - c_k = K_mvs u_k
        Um = np.stack([(om.spool.gain * U[0] - shift[k]) / mm.spool.gain for k in range(n)])
        Um = np.clip(Um, -mvs_solver.task.settings.command_bound, mvs_solver.task.settings.command_bound)
    return mvs_solver.pack(Xm, Um, Xcm)


@dataclass
class Comparison:
    """Solutions by system ("orv", "mvs", optionally "semu") of one task."""

    problem: Problem
    solutions: dict[str, Solution]
    seeds: dict[str, str]
    mvs_attempts: dict | None = None

    def summary(self, system: str) -> dict:
        sol = self.solutions[system]
        e = sol.energy_summary()
        return {
            "success": sol.success, "status": sol.status, "objective": sol.objective,
            "tracking_rmse": sol.tracking_rmse,
            "energy": {k: e[k] for k in ENERGY_KEYS},
            "books": "exergy" if sol.model.fluid.kind == "air" else "energy",   # MODEL.md 8
            "throttling": e["throttling"], "efficiency": e["efficiency"],
            "valve_count": sol.model.valve.spools,
            "solve_time_s": sol.stats["time_s"] + sol.stats["build_time_s"] + sol.stats["guess_time_s"],
            "iterations": sol.stats["iterations"], "seed": self.seeds[system],
            "replay_deviation": sol.verification.get("max_deviation"),
            # the books of the replay on the problem's own model, beside the NLP's
            "replay_energy": sol.replay_energy_summary(),
            "sizing": sol.sizing.to_json() if sol.sizing else None,
            "warnings": list(sol.warnings),
            **({"attempts": self.mvs_attempts} if system == "mvs" and self.mvs_attempts else {}),
        }

    def to_json(self) -> dict:
        return {name: self.summary(name) for name in self.solutions}

    @property
    def success(self) -> bool:
        return all(s.success for s in self.solutions.values())

    def rows(self) -> list[dict]:
        out = []
        for name in self.solutions:
            s = self.summary(name)
            out.append({"system": name, "success": s["success"], "status": s["status"],
                        "valves": s["valve_count"], "objective": s["objective"],
                        "tracking_rmse_N": s["tracking_rmse"], **{f"{k}_J": v for k, v in s["energy"].items()},
                        "throttling_J": s["throttling"], "efficiency": s["efficiency"],
                        "replay_supply_J": (s["replay_energy"] or {}).get("supply"),
                        "replay_throttling_J": (s["replay_energy"] or {}).get("throttling"),
                        "solve_time_s": s["solve_time_s"]})
        return out

    def csv_text(self) -> str:
        rows = self.rows()
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
        return buf.getvalue()

    def markdown(self) -> str:
        cols = [("system", "{}"), ("valves", "{}"), ("success", "{}"), ("tracking_rmse_N", "{:.3g}"),
                ("supply_J", "{:.4g}"), ("meter_in_J", "{:.4g}"), ("exhaust_J", "{:.4g}"),
                ("crossflow_J", "{:.4g}"), ("backflow_J", "{:.4g}"), ("work_J", "{:.4g}"), ("throttling_J", "{:.4g}"),
                ("replay_supply_J", "{:.4g}"), ("replay_throttling_J", "{:.4g}"),
                ("efficiency", "{:.3g}"), ("solve_time_s", "{:.2f}")]
        lines = ["| " + " | ".join(c for c, _ in cols) + " |", "|" + "---|" * len(cols)]
        for r in self.rows():
            lines.append("| " + " | ".join(_fmt(f, r[c]) for c, f in cols) + " |")
        return "\n".join(lines) + "\n"


def _fmt(fmt: str, value) -> str:
    if value is None:
        return "-"
    return fmt.format(value)


def compare(problem: Problem | str | Path, *, semu: bool = False, options: dict | None = None) -> Comparison:
    """Solve ``problem``'s ``[ocp]`` task (a Problem, or a problem file's path) for the ORV and
    the MVS (and the SEMU)."""
    problem = as_problem(problem, "compare")
    if "ocp" not in problem.raw:
        raise ProblemError("[ocp] is required to compare (missing)")
    solutions, seeds = {}, {}
    orv_task = _task(problem, "orv")
    LOG.info("the orv, from its feedforward:")
    orv = solve_verified(orv_task, options=options)
    solutions["orv"], seeds["orv"] = orv, "feedforward"
    mvs_task = _task(problem, "mvs")
    # the ORV's strategy widened the pressure bounds (after an NLP IPOPT called infeasible):
    # the other systems get the same task
    same = (pressure_bounds(orv.task.settings) != pressure_bounds(orv_task.settings)
            and (lambda t: build_task(t.problem, dataclasses.replace(
                t.settings, pressure_min=orv.task.settings.pressure_min,
                pressure_max=orv.task.settings.pressure_max))))
    mvs_task = same(mvs_task) if same else mvs_task
    mvs_solver = Solver(mvs_task, options=options)
    attempts = {}
    # (a band beyond the MVS's valve cannot hold: from its feedforward its band is elastic at
    # once; the ORV's copy would start the hard band, which IPOPT only calls infeasible)
    if orv.stats["return_status"] in SUCCESS and beyond_the_valve(mvs_task) is None:
        # the MVS nearly copies the ORV's trajectory (its spools stop at their stroke where
        # the ORV's runs on): IPOPT starts at that copy with a barrier small enough to see the
        # objective; where it still ends above the ORV or unverified, from a cold start too
        guess = orv_to_mvs_guess(orv, mvs_solver)
        LOG.info("the mvs, from the orv's optimum:")
        seeded = solve_verified(mvs_task, solver=mvs_solver, options=options, guess=guess,
                                copy=True)
        attempts["orv"] = seeded
        if not (seeded.success and seeded.objective <= orv.objective):
            attempts["orv, cold start"] = solve_verified(mvs_task, solver=mvs_solver,
                                                         options=options, guess=guess)
    # and always from its own feedforward, as `orv-ocp solve` of the MVS would: the ORV's start
    # can lead to a worse optimum (a force-tracking MVS at 6.1e-4 against solve's 2.3e-7); an
    # unverified first solve above the verified one from the ORV's start is not refined
    verified = [a.objective for a in attempts.values() if a.success]
    beat = min(verified) if verified else None
    LOG.info("the mvs, from its feedforward:")
    attempts["feedforward"] = solve_verified(mvs_task, solver=mvs_solver, options=options, beat=beat)
    # converged and verified first (an unverified optimum exploits the grid, not the plant),
    # then the lowest objective
    ranked = sorted(attempts.items(), key=lambda kv: (kv[1].stats["return_status"] not in SUCCESS,
                                                      not kv[1].success, kv[1].objective))
    seeds["mvs"], solutions["mvs"] = ranked[0]
    attempts_json = {k: {"status": v.status, "objective": v.objective,
                         "supply_energy": v.energy["supply"]} for k, v in attempts.items()}
    if semu:
        semu_task = _task(problem, "semu")
        LOG.info("the semu, from its feedforward:")
        solutions["semu"] = solve_verified(same(semu_task) if same else semu_task, options=options)
        seeds["semu"] = "feedforward"
    _said_unlike(solutions, problem)
    return Comparison(problem, solutions, seeds, attempts_json)


def _said_unlike(solutions: dict, problem: Problem) -> None:
    """Warnings where the systems' rows are not one task's: solved under different pressure
    bounds (one system's strategy widened them after an NLP IPOPT called infeasible), or one
    unit (the ORV and the MVS are then the same valve)."""
    bounds = {name: pressure_bounds(sol.task.settings) for name, sol in solutions.items()}
    if len(set(bounds.values())) > 1:
        said = "; ".join(f"{name.upper()} {_range(b)}" for name, b in bounds.items())
        for sol in solutions.values():
            sol.warnings.append(f"the systems were solved under different pressure bounds ({said}): "
                                f"their rows are not one task's")
    if problem.units == 1:
        solutions["mvs"].warnings.append("one unit: the ORV and the MVS are the same valve, so "
                                         "their rows are the same task solved twice")


def _range(bounds: tuple) -> str:
    lo, hi = ("the default" if v is None else f"{v / 1e3:.4g} kPa" for v in bounds)
    return f"pressures {lo} to {hi}"
