"""ORV vs MVS building blocks: the variants are the same task, and an ORV trajectory maps
exactly onto the MVS's valves when crossflow is off."""

import copy
import math

import numpy as np
import pytest

import orv_ocp
from orv_ocp.physics.energy import ENERGY_KEYS
from orv_ocp.compare import compare, orv_to_mvs_guess, variant
from orv_ocp.solve import Solver
from orv_ocp.tasks import build_task

from conftest import PROBLEMS


def test_variants_share_everything_but_the_valves():
    base = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    orv, mvs, semu = (variant(base, s) for s in ("orv", "mvs", "semu"))
    assert (orv.system, mvs.system, semu.system) == ("orv", "mvs", "mvs")
    assert mvs.fams == orv.fams and mvs.load == orv.load and mvs.raw["ocp"] == orv.raw["ocp"]
    assert mvs.valve.port_width == orv.valve.port_width and not mvs.valve.crossflow
    assert semu.units == 1
    area = sum(math.pi * f.radius**2 for f in orv.fams)
    assert math.pi * semu.fams[0].radius**2 == pytest.approx(area)
    # the same initial state: pressures, contraction (the static state at F_ref(0))
    to, tm = build_task(orv), build_task(mvs)
    np.testing.assert_allclose(to.x0[1:], tm.x0[2:], rtol=1e-12)


SEED_NO_CROSSFLOW = {"model": "seed", "crossflow": False}   # with the preset's clearance


def test_orv_trajectory_maps_exactly_onto_the_mvs_without_crossflow():
    base = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    raw = copy.deepcopy(base.raw)
    raw["valve"].update(SEED_NO_CROSSFLOW, radial_clearance="0 mm")
    raw["ocp"].update(intervals=30, horizon="1 s")
    raw["ocp"]["reference"] = {**raw["ocp"]["reference"], "frequency": "0.5 Hz"}
    problem = orv_ocp.from_dict(raw)
    orv = Solver(build_task(variant(problem, "orv"))).solve()
    mvs_solver = Solver(build_task(variant(problem, "mvs")))
    w = orv_to_mvs_guess(orv, mvs_solver)
    assert np.all(w >= mvs_solver.nlp.lbw - 1e-12) and np.all(w <= mvs_solver.nlp.ubw + 1e-12)
    Xo, Uo, *_ = orv.nlp.unpack(orv.primal)
    Xm, Um, *_ = mvs_solver.nlp.unpack(w)
    # on the sharp-edged valves (the problems' own models) a port is fully open from its
    # switch point + w on, so an MVS spool held at its stop passes what the ORV's passes
    orv_model, mvs_model = variant(problem, "orv").model(), variant(problem, "mvs").model()
    fo = np.array(orv_model.ode(Xo[:, :-1], [], Uo))
    fm = np.array(mvs_model.ode(Xm[:, :-1], [], Um))
    # same pressure and load rates: the MVS reproduces the ORV's flows exactly
    np.testing.assert_allclose(fm[2:], fo[1:], rtol=1e-9, atol=1e-6)


@pytest.mark.parametrize("horizon", ["1 s", "0.5 s"])
def test_mvs_is_never_worse_without_crossflow(horizon):
    # ideal spools, crossflow off: the MVS can nearly copy any ORV trajectory (its spools stop
    # at their stroke where the ORV's runs on), and starts from it. On 0.5 s the cold start
    # from the copy ended at 6.2e-5 against the ORV's 3.46e-5: then it starts near the copy
    from orv_ocp.compare import compare
    base = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    raw = copy.deepcopy(base.raw)
    raw["valve"].update(SEED_NO_CROSSFLOW)
    raw["ocp"].update(intervals=40, horizon=horizon)
    result = compare(orv_ocp.from_dict(raw))
    orv, mvs = result.solutions["orv"], result.solutions["mvs"]
    assert orv.stats["return_status"] == "Solve_Succeeded"
    assert mvs.success and mvs.objective <= orv.objective * (1 + 1e-6)
    # and the attempts from the ORV's optimum are never worse either (the one from the
    # MVS's feedforward may be lower still, and is then kept)
    seeded = min(v["objective"] for k, v in result.mvs_attempts.items() if k.startswith("orv"))
    assert seeded <= orv.objective * (1 + 1e-6)
    assert mvs.objective <= seeded


def test_compare_cli_runs_the_built_in_problem(tmp_path):
    import json
    import os
    import subprocess
    import sys
    proc = subprocess.run([sys.executable, "-m", "orv_ocp.cli", "compare", "--out", str(tmp_path)],
                          capture_output=True, text=True, env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads((tmp_path / "compare.json").read_text())
    assert set(doc) == {"orv", "mvs"}
    for system, valves in (("orv", 1), ("mvs", 3)):
        d = doc[system]
        for key in ("success", "status", "objective", "tracking_rmse", "energy", "efficiency",
                    "valve_count", "solve_time_s"):
            assert key in d, key
        assert d["valve_count"] == valves and d["success"]
        e = d["energy"]
        residual = e["supply"] - e["tank_return"] - sum(e[k] for k in (
            "meter_in", "exhaust", "crossflow", "backflow", "work", "compression"))
        assert abs(residual) < 1e-6 * e["supply"]
        # the replay's books (the plant under the optimal controls) beside the NLP's: a
        # verified optimum's supply and throttling agree with them to a few per cent
        r = d["replay_energy"]
        assert set(ENERGY_KEYS) <= set(r) and "throttling" in r
        assert abs(r["supply"] - e["supply"]) < 0.03 * abs(e["supply"]) + 1e-3
        assert abs(r["throttling"] - d["throttling"]) < 0.03 * d["throttling"] + 1e-3
    # one chamber per MVS valve: backflow possible, crossflow never
    assert doc["mvs"]["energy"]["crossflow"] == 0 and doc["orv"]["energy"]["crossflow"] > 0
    assert "| orv | 1 |" in proc.stdout and "| mvs | 3 |" in proc.stdout
    assert (tmp_path / "compare.md").read_text().startswith("| system |")
    assert (tmp_path / "compare.csv").read_text().startswith("system,")
    for png in ("compare_tracking.png", "compare_energy.png", "compare_loss_vs_force.png"):
        assert (tmp_path / png).stat().st_size > 5000


def test_an_orv_optimum_on_a_refined_grid_seeds_the_mvs():
    # the solve strategy may return the ORV on a finer grid than the MVS's: the seed is then
    # interpolated onto the MVS's grid (it used to fail to reshape)
    import dataclasses

    from orv_ocp.strategy import interpolated_guess, refined_grid
    base = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    raw = copy.deepcopy(base.raw)
    raw["ocp"].update(intervals=20, horizon="1 s")
    problem = orv_ocp.from_dict(raw)
    coarse = Solver(build_task(variant(problem, "orv"))).solve()
    coarse.verification["interval_deviation"] = [1.0 if k == 5 else 0.0 for k in range(20)]
    grid = refined_grid(coarse)
    task = build_task(variant(problem, "orv"))
    fine_task = build_task(task.problem, dataclasses.replace(task.settings, grid=tuple(grid),
                                                             intervals=len(grid) - 1))
    fine_solver = Solver(fine_task)
    orv = fine_solver.solve(guess=interpolated_guess(coarse, fine_solver))
    assert orv.nlp.layout.intervals == 26
    mvs_solver = Solver(build_task(variant(problem, "mvs")))
    w = orv_to_mvs_guess(orv, mvs_solver)
    assert w.shape == mvs_solver.nlp.lbw.shape
    assert np.all(w >= mvs_solver.nlp.lbw) and np.all(w <= mvs_solver.nlp.ubw)
    assert mvs_solver.solve(guess=w).stats["return_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def test_the_compared_mvs_is_no_worse_than_a_solve_of_it():
    # a new user's 2-unit force-tracking steps: from the ORV's optimum alone the MVS stopped at
    # an objective of 6.1e-4 (4.5 N rms); `orv-ocp solve` of the MVS, from its feedforward,
    # verifies at 2.3e-7 (0.07 N). compare solves it from both and keeps the better
    from orv_ocp.compare import compare
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "mvs_force_tracking.toml").raw)
    raw["ocp"].update(horizon="1.5 s", intervals=60, reference={
        "kind": "steps", "times": ["0 s", "0.5 s", "1.0 s"], "values": ["60 N", "200 N", "100 N"],
        "rise_time": "200 ms"})
    problem = orv_ocp.from_dict(raw)
    result = compare(problem)
    alone = orv_ocp.solve(variant(problem, "mvs"))
    mvs = result.solutions["mvs"]
    assert alone.success and mvs.success
    assert mvs.objective <= alone.objective * (1 + 1e-6)
    assert set(result.mvs_attempts) == {"orv", "feedforward"}
    assert result.mvs_attempts["orv"]["objective"] > 100 * mvs.objective   # the ORV's start alone


def test_a_band_beyond_both_valves_is_missed_by_both_without_the_orvs_start():
    # orv_min_energy asked for a 190 N step in 20 ms: more flow than either system's valves pass
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_min_energy.toml").raw)
    raw["ocp"].update({"horizon": "0.4 s", "intervals": 20, "reference": {
        "kind": "steps", "times": [0.0, 0.2], "values": ["60 N", "250 N"], "rise_time": "0.02 s"}})
    result = compare(orv_ocp.from_dict(raw))
    for system in ("orv", "mvs"):
        sol = result.solutions[system]
        assert not sol.success and sol.status.startswith("infeasible: the band")
        first = sol.stats["strategy"]["attempts"][0]["attempt"]
        assert first.startswith("first, elastic band") and "not refined" in sol.status
    # the ORV's least-violating trajectory would start the MVS's hard band: not tried
    assert set(result.mvs_attempts) == {"feedforward"}
    # n valves pass more than one: the MVS misses by less
    miss = {k: float(s.status.split("misses it by up to ")[1].split(" N")[0])
            for k, s in result.solutions.items()}
    assert miss["mvs"] < miss["orv"]


def test_compare_ignores_simulate_and_names_the_system_that_refuses_a_key():
    from orv_ocp.compare import compare
    base = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    raw = copy.deepcopy(base.raw)
    # ORV rows [t, s] in [simulate]: compare runs no simulation, so the MVS need not take them
    raw["simulate"] = {"duration": "1 s", "spool_points": [[0, 0.0], [1, 0.002]]}
    assert variant(orv_ocp.from_dict(raw), "mvs").simulate is None
    raw["ocp"]["end"] = {"spool": "0 mm"}        # the ORV's state; the MVS has spool_1, spool_2
    with pytest.raises(orv_ocp.ProblemError, match=r"^the problem as MVS \(compare solves it so\): "
                                                   r"\[ocp\] end has an unknown state 'spool'"):
        compare(orv_ocp.from_dict(raw))


def test_a_semu_of_unlike_units_is_refused():
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_force_tracking.toml").raw)
    fam = raw.pop("fam")
    raw["fam"] = [fam, {**fam, "length": "150 mm"}]
    with pytest.raises(orv_ocp.ProblemError, match=r"--semu needs units of one braid angle and length"):
        variant(orv_ocp.from_dict(raw), "semu")


LIFT = {"system": "orv", "units": 2, "supply": {"pressure": "0.6 MPa", "tank_pressure": "0 Pa"},
        "fluid": {"bulk_modulus": "1.0 GPa"}, "valve": {"preset": "moog_g761", "spool": "ideal"},
        "load": {"kind": "mass-spring", "mass": "1 kg", "stiffness": "50000 N/m", "damping": "2000 N s/m"},
        "ocp": {"objective": "force-tracking", "horizon": "2 s", "intervals": 100, "rate_weight": 1e-5,
                "energy_weight": 1e-3,
                "reference": {"kind": "sine", "mean": "130 N", "amplitude": "80 N", "frequency": "0.5 Hz"}}}


def test_the_systems_share_the_orvs_widened_pressure_bounds():
    # on a 1 L/min valve the ORV's NLP is infeasible within tank..supply and its strategy widens
    # the bounds: the MVS was solved within the default ones, another task
    raw = copy.deepcopy(LIFT)
    raw["valve"]["rated_flow"] = "1 L/min"
    result = compare(orv_ocp.from_dict(raw))
    orv, mvs = result.solutions["orv"], result.solutions["mvs"]
    widened = (orv.task.settings.pressure_min, orv.task.settings.pressure_max)
    assert widened[0] is not None and widened[0] < -50e3
    assert (mvs.task.settings.pressure_min, mvs.task.settings.pressure_max) == widened
    assert not any("different pressure bounds" in w for s in (orv, mvs) for w in s.warnings)


def test_an_optimum_far_from_its_reference_is_said_so():
    # 4 Hz through a 1 L/min valve: the best the ORV does is 43 N rms off a 210 N peak (compare's
    # rows of such a task are not like for like)
    raw = copy.deepcopy(LIFT)
    raw["valve"]["rated_flow"] = "1 L/min"
    raw["ocp"].update(horizon="1 s", energy_weight=0.0)
    raw["ocp"]["reference"]["frequency"] = "4 Hz"
    sol = Solver(build_task(orv_ocp.from_dict(raw))).solve()
    assert sol.tracking_rmse > 0.05 * 210.0
    line = [w for w in sol.warnings if w.startswith("the optimum misses its reference by")]
    assert line and f"{sol.tracking_rmse:.3g} N rms" in line[0]
    raw["ocp"]["reference"]["frequency"] = "0.5 Hz"      # one it can follow: no such line
    raw["valve"]["rated_flow"] = "4 L/min"
    calm = Solver(build_task(orv_ocp.from_dict(raw))).solve()
    assert calm.tracking_rmse < 0.05 * 210.0 and not any("misses its reference" in w for w in calm.warnings)


def test_one_unit_and_unlike_semu_units_are_said_so():
    raw = copy.deepcopy(LIFT)
    raw.update(units=1)
    raw["valve"]["preset"] = "moog_g771"
    raw["ocp"]["reference"] = {"kind": "sine", "mean": "80 N", "amplitude": "40 N", "frequency": "0.5 Hz"}
    result = compare(orv_ocp.from_dict(raw))
    assert any(w.startswith("one unit: the ORV and the MVS are the same valve")
               for w in result.solutions["mvs"].warnings)
    raw = copy.deepcopy(LIFT)
    raw.pop("fam", None)
    raw["fam"] = [{"braid_angle": "33 deg"}, {"braid_angle": "25 deg"}]
    with pytest.raises(orv_ocp.ProblemError, match=r"\[\[fam\]\] gives braid_angle 25 deg, 33 deg "
                                                   r"and length 200 mm"):
        compare(orv_ocp.from_dict(raw), semu=True)
