"""Optimal control end to end: the shipped problems, warm starts, verification, honest failure."""

import copy
import dataclasses
import json
import os
import subprocess
import sys
import tomllib

import casadi as ca
import numpy as np
import pytest

import orv_ocp
from orv_ocp.physics.energy import balance_residual
from orv_ocp.reference import Sine
from orv_ocp.solve import SUCCESS, Solver
from orv_ocp.tasks import build_task, parse_settings

from conftest import PROBLEMS, ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import battery  # noqa: E402

PEAK = 240.0    # N, the sine's peak in the shipped tracking problems


@pytest.fixture(scope="module")
def orv():
    return orv_ocp.solve(PROBLEMS / "orv_force_tracking.toml")


@pytest.fixture(scope="module")
def mvs():
    return orv_ocp.solve(PROBLEMS / "mvs_force_tracking.toml")


@pytest.fixture(scope="module")
def min_energy():
    return orv_ocp.solve(PROBLEMS / "orv_min_energy.toml")


def test_orv_tracks_within_10_percent_and_verifies(orv):
    assert orv.success, orv.status
    assert orv.tracking_rmse < 0.10 * PEAK
    assert orv.verification["passed"] and orv.verification["max_deviation"] < 0.1
    assert orv.stats["iterations"] < 200


def test_mvs_tracks_within_5_percent_and_verifies(mvs):
    assert mvs.success, mvs.status
    assert mvs.tracking_rmse < 0.05 * PEAK
    assert mvs.verification["passed"]


def test_tracking_rmse_is_the_samples_rmse(orv):
    # the quadrature RMSE and a trapezoid over the dense samples agree
    err = orv.sample("force") - orv.force_ref
    rmse = np.sqrt(np.trapezoid(err**2, orv.t) / orv.t[-1])
    assert rmse == pytest.approx(orv.tracking_rmse, rel=0.15)


@pytest.mark.parametrize("name", ["orv", "mvs", "min_energy"])
def test_energy_books_close_and_agree_with_the_replay(name, request):
    sol = request.getfixturevalue(name)
    books = sol.energy
    assert abs(balance_residual(books)) <= 1e-6 * books["supply"]
    assert abs(sol.verification["supply_energy_difference"]) < 0.03


@pytest.mark.parametrize("spool", ["ideal", pytest.param("dynamic", marks=pytest.mark.slow)])
def test_the_replays_tolerances_are_far_inside_the_verification_tolerance(min_energy, spool):
    # the verification replay (REPLAY_RTOL, REPLAY_ATOL) against one at 1e-10 / 1e-11: the
    # states within 1e-4 (scaled; verify_tolerance is 0.1), the energy books within 1e-5
    from orv_ocp.simulate import replay
    from orv_ocp.solve import REPLAY_ATOL, REPLAY_RTOL
    sol = min_energy
    if spool == "dynamic":      # (the sign's event location on the command's grid)
        t = _small(intervals=40, refinements=0)
        t["valve"].update(spool="dynamic")
        sol = Solver(build_task(orv_ocp.from_dict(t))).solve()
    model = sol.task.problem.model()
    args = (model, sol.task.x0, sol.nlp.t_grid, sol.controls_grid, sol.t)
    x, _, q = replay(*args, rtol=REPLAY_RTOL, atol=REPLAY_ATOL)
    x_tight, _, q_tight = replay(*args, rtol=1e-10, atol=1e-11)
    assert np.max(np.abs(x - x_tight) / model.state_scale[:, None]) < 1e-4
    assert np.max(np.abs(q[:, -1] - q_tight[:, -1])) < 1e-5 * np.max(np.abs(q_tight[:, -1]))
    assert REPLAY_RTOL <= 1e-6 * parse_settings(sol.task.problem).verify_tolerance


def test_crossflow_costs_the_orv_at_recruitment(orv):
    # crossflow (through the supply chamber) flows while port 2 opens beside port 1, i.e.
    # while unit 2 is recruited; the largest tracking errors sit at the recruitment transitions
    cross = orv.sample("power_crossflow")
    p2 = orv.sample("pressure")[1] / orv.model.supply_pressure
    # (0.1 % of supply on this task's 4 L/min valve, sized to the bundle; over 1 % on the 38 L/min G761)
    assert orv.energy["crossflow"] > 2e-4 * orv.energy["supply"]
    idle = np.trapezoid(np.where(p2 < 1e-3, cross, 0.0), orv.t)
    assert idle < 0.01 * orv.energy["crossflow"]
    err = np.abs(orv.sample("force") - orv.force_ref)
    recruited = p2 > 0.02
    edges = np.nonzero(np.diff(recruited.astype(int)))[0]
    near = np.zeros_like(recruited)
    for i in edges:
        near |= np.abs(orv.t - orv.t[i]) < 0.1
    assert err[near].max() > err[~near].max()


def test_min_energy_keeps_the_band(min_energy):
    sol = min_energy
    assert sol.success, sol.status
    grid = np.isin(sol.t, sol.nlp.t_grid) & (sol.t > 0)
    err = np.abs(sol.sample("force") - sol.force_ref)[grid]
    assert err.max() <= 5.0 + 1e-3


def test_warm_start_from_the_optimum_takes_few_iterations():
    problem = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    solver = Solver(build_task(problem))
    first = solver.solve()
    again = solver.solve(warm_start=first.warm_start())
    assert again.success and again.stats["iterations"] <= 5
    assert again.objective == pytest.approx(first.objective, rel=1e-6)
    # a nearby task, warm-started, converges much faster than from the feedforward
    settings = dataclasses.replace(parse_settings(problem), reference=Sine(140.0, 95.0, 0.75))
    near = Solver(build_task(problem, settings)).solve(warm_start=first.warm_start())
    assert near.success and near.stats["iterations"] < first.stats["iterations"]


def test_the_objective_scale_is_what_ipopt_measures_the_objective_against():
    problem = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    task = build_task(problem)
    assert task.settings.objective_scale == 1.0
    assert Solver(task).options["obj_scaling_factor"] == 1.0      # unscaled by default
    raw = tomllib.loads((PROBLEMS / "orv_force_tracking.toml").read_text())
    raw["ocp"]["objective_scale"] = 1e-6
    source = PROBLEMS / "orv_force_tracking.toml"
    scaled = build_task(orv_ocp.from_dict(raw, source=source))
    solver = Solver(scaled)
    assert solver.options["obj_scaling_factor"] == pytest.approx(1e6)
    sol = solver.solve()
    assert sol.success and sol.stats["options"]["obj_scaling_factor"] == pytest.approx(1e6)
    # refinements are built from the solution's settings: they keep it
    assert sol.task.settings.objective_scale == 1e-6
    assert sol.to_json()["parameters"]["ocp"]["objective_scale"] == 1e-6
    # a user's IPOPT option wins
    assert Solver(scaled, options={"obj_scaling_factor": 3.0}).options["obj_scaling_factor"] == 3.0
    raw["ocp"]["objective_scale"] = -1.0
    with pytest.raises(orv_ocp.ProblemError, match=r"\[ocp\] objective_scale must be positive"):
        orv_ocp.from_dict(raw, source=source)


def test_the_spool_scale_scales_the_nlps_spool_states_only():
    for name in ("orv_force_tracking", "mvs_force_tracking"):
        problem = orv_ocp.load(PROBLEMS / f"{name}.toml")
        task = build_task(problem)
        model = task.model
        spools = model.valve.spools * len(model.spool.states_per_spool)
        assert task.settings.spool_scale == 1.0
        np.testing.assert_array_equal(task.ocp.x_scale, model.state_scale)
        scaled = build_task(problem, dataclasses.replace(task.settings, spool_scale=0.1))
        np.testing.assert_allclose(scaled.ocp.x_scale[:spools], 0.1 * model.state_scale[:spools])
        np.testing.assert_array_equal(scaled.ocp.x_scale[spools:], model.state_scale[spools:])
        np.testing.assert_array_equal(scaled.model.state_scale, model.state_scale)
        assert model.state_scale[0] == problem.valve.port_width     # the replay's scale: w
    dynamic = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    raw = copy.deepcopy(dynamic.raw)
    raw["valve"]["spool"] = "dynamic"
    raw["ocp"]["spool_scale"] = 0.25
    task = build_task(orv_ocp.from_dict(raw, source=dynamic.source))
    w, omega = dynamic.valve.port_width, task.model.spool.omega
    np.testing.assert_allclose(task.ocp.x_scale[:2], [0.25 * w, 0.25 * w * omega])


@pytest.mark.parametrize("value, shown", [(0.0, "0"), (2.0, "2"), (-0.1, "-0.1")])
def test_a_spool_scale_out_of_its_range_is_refused(value, shown):
    problem = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    raw = copy.deepcopy(problem.raw)
    raw["ocp"]["spool_scale"] = value
    with pytest.raises(orv_ocp.ProblemError,
                       match=rf"\[ocp\] spool_scale must be between 1e-6 and 1 \(got {shown}"):
        orv_ocp.from_dict(raw, source=problem.source)
    settings = dataclasses.replace(parse_settings(problem), spool_scale=value)
    with pytest.raises(orv_ocp.ProblemError, match=r"\[ocp\] spool_scale must be between"):
        build_task(problem, settings)


@pytest.mark.slow
def test_scaled_by_the_port_width_ipopt_wanders_where_the_spool_scale_converges():
    # battery case 026 of seed 7 (a 4-unit MVS, ideal spools, 38 L/min at 0.6 MPa, an
    # isometric load, min energy over steps): its valves meter far below their port width.
    # With the spools scaled by w (spool_scale 1), IPOPT reached its 1500-iteration limit
    # from the feedforward when measured (and the strategy before its rescaled restart ran to
    # 396 s, then called the band missed); at spool_scale 0.1 it converged in 18 iterations
    # and verified
    _, _, table = battery.generate(27, seed=7)[26]
    assert (table["system"], table["units"], table["valve"]["spool"],
            table["valve"]["rated_flow"], table["ocp"]["objective"]) == \
        ("mvs", 4, "ideal", "38 L/min", "min-energy")
    task = build_task(orv_ocp.from_dict(table))
    assert task.settings.spool_scale == 1.0
    scaled = Solver(build_task(task.problem, dataclasses.replace(task.settings,
                                                                 spool_scale=0.1))).solve()
    assert scaled.success and scaled.stats["iterations"] < 100
    by_width = dataclasses.replace(task.settings, solver={"max_iter": 300})
    wanders = Solver(build_task(task.problem, by_width)).solve()
    assert wanders.stats["return_status"] not in SUCCESS


@pytest.mark.slow
def test_unscaled_ipopt_stops_far_above_the_tracking_optimum():
    # battery case 027 (seed 1: a 6-unit MVS, ideal spools, a sine on a 1 L/min valve): its
    # tracking cost is far below IPOPT's tolerances unscaled, and IPOPT stops at an
    # acceptable level (787 iterations when measured) 90 times above the optimum the NLP
    # scaled by objective_scale = 1e-6 converges to (416), which verifies where the unscaled
    # stop did not
    _, _, table = battery.generate(28, seed=1)[27]
    assert (table["system"], table["units"], table["valve"]["spool"]) == ("mvs", 6, "ideal")
    table["ocp"]["objective_scale"] = 1e-6
    task = build_task(orv_ocp.from_dict(table))
    scaled = Solver(task).solve()
    unscaled = Solver(task, options={"obj_scaling_factor": 1.0}).solve()
    assert scaled.stats["return_status"] == "Solve_Succeeded" and scaled.success
    assert scaled.objective < 0.05 * unscaled.objective


@pytest.mark.slow
def test_without_feedforward_ipopt_does_worse():
    problem = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    settings = dataclasses.replace(parse_settings(problem), feedforward=False,
                                   solver={"max_iter": 150})
    cold = Solver(build_task(problem, settings)).solve()
    assert not cold.success or cold.tracking_rmse > 5.0


def test_the_static_guess_holds_each_spool_where_it_starts():
    # a dynamic spool commanded to 0 would leave its holding position at once: the static guess
    # commands it to stay (x0 held is then a trajectory of the NLP but for the clearance's
    # leakage between the ports, which drifts the pressures: 0.107 scaled on an interval)
    t = _small(feedforward=False)
    t["valve"].update(spool="dynamic")
    t["ocp"]["reference"] = {"kind": "sine", "mean": "200 N", "amplitude": "60 N", "frequency": "0.75 Hz"}
    task = build_task(orv_ocp.from_dict(t))
    solver = Solver(task)
    w, _ = solver.initial_guess()
    X, U, _, _ = solver.nlp.unpack(w)
    model = task.model
    s0 = task.x0[model.index("spool")]
    assert s0 != 0.0 and np.allclose(U, s0 / model.spool.gain)
    nlp = solver.nlp
    p = nlp.parameters(task.x0, np.zeros(task.ocp.nu), *solver.reference_samples())
    g = np.array(ca.Function("g", [nlp.nlp["x"], nlp.nlp["p"]], [nlp.nlp["g"]])(w, p)).ravel()
    held = nlp.worst_violation(g)
    assert held["kind"] == "collocation" and model.state_names[held["row"]].startswith("pressure")
    # commanded to 0 instead, the spool's own ODE is violated by far more
    zero = solver.pack(X, np.zeros_like(U), np.repeat(X[:, :-1, None], nlp.layout.degree, axis=2))
    g0 = np.array(ca.Function("g", [nlp.nlp["x"], nlp.nlp["p"]], [nlp.nlp["g"]])(zero, p)).ravel()
    worst = nlp.worst_violation(g0)
    assert model.state_names[worst["row"]] == "spool_velocity"
    assert worst["violation"] > 10 * held["violation"]


def _small(**ocp):
    t = tomllib.loads((PROBLEMS / "orv_force_tracking.toml").read_text())
    t["ocp"].update({"horizon": "1 s", "intervals": 40, **ocp})
    return t


@pytest.mark.slow  # (CI time: 30 to 63 s on a slow machine)
def test_dynamic_spool_solves_and_its_replay_converges_with_the_grid():
    # the servo spool (200 Hz) is faster than a 25 ms interval: the replay shows it, and the
    # deviation shrinks when the grid is refined
    deviations = []
    for n in (40, 100):
        t = _small(intervals=n)
        t["valve"].update(spool="dynamic")
        t["ocp"]["refinements"] = 0          # this grid, not the strategy's refined one
        sol = orv_ocp.solve(orv_ocp.from_dict(t))
        assert sol.stats["return_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        assert sol.model.control_names == ("command",) and sol.tracking_rmse < 0.05 * PEAK
        deviations.append(sol.verification["max_deviation"])
    # (0.15 -> 0.080 here; 0.18 -> 0.080 with the feedforward's full-gain servo, whose
    # chattering guess led the 40-interval solve to an optimum tracking 2x worse)
    assert deviations[1] < 0.6 * deviations[0]


def test_isometric_load_solves():
    t = _small(reference={"kind": "sine", "mean": "150 N", "amplitude": "100 N", "frequency": "1 Hz"})
    t["load"] = {"kind": "isometric", "contraction": "5 mm"}
    sol = orv_ocp.solve(orv_ocp.from_dict(t))
    assert sol.success, sol.status
    assert sol.tracking_rmse < 0.10 * 250
    assert "contraction" not in sol.model.state_names


def test_csv_reference_equals_the_sine(tmp_path):
    ts = np.linspace(0, 1, 501)
    csv = tmp_path / "ref.csv"
    csv.write_text("t,force\n" + "\n".join(f"{t},{140 + 100 * np.sin(1.5 * np.pi * t)}" for t in ts))
    a = orv_ocp.solve(orv_ocp.from_dict(_small()))
    b = orv_ocp.solve(orv_ocp.from_dict(_small(reference={"kind": "csv", "path": str(csv)})))
    assert a.success and b.success
    assert b.objective == pytest.approx(a.objective, rel=0.05, abs=1e-6)


def test_steps_reference_on_the_mvs():
    t = _small(reference={"kind": "steps", "times": [0.0, 0.3, 0.6], "values": ["100 N", "220 N", "60 N"],
                          "rise_time": "0.1 s"}, intervals=50)
    t["system"] = "mvs"
    sol = orv_ocp.solve(orv_ocp.from_dict(t))
    # on the physical valve the optimum holds its force on the valve's own model; a unit's fill
    # inside one interval at a step can leave a pressure transient the replay shows (known limit)
    assert sol.stats["return_status"] == "Solve_Succeeded", sol.status
    assert sol.verification["force_rms"] <= 0.02
    assert sol.tracking_rmse < 0.05 * 220


def test_unverified_when_the_replay_disagrees():
    sol = orv_ocp.solve(orv_ocp.from_dict(_small(verify_tolerance=1e-5)))
    assert not sol.success and sol.status.startswith("unverified: Solve_Succeeded")
    assert sol.verification["max_deviation"] > 1e-5


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "orv_ocp.cli", *args], capture_output=True,
                          text=True, env={**os.environ, "MPLBACKEND": "Agg"})


def test_solve_cli_writes_the_result(tmp_path):
    proc = _cli("solve", str(PROBLEMS / "orv_force_tracking.toml"), "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / "result.json").read_text())
    assert doc["success"] is True and doc["command"] == "solve"
    assert doc["solver"]["return_status"] == "Solve_Succeeded" and doc["solver"]["iterations"] > 0
    assert len(doc["force_ref"]) == len(doc["t"]) == len(doc["force"])
    assert len(doc["t"]) == 100 * 3 + 1      # every grid and collocation point (Radau: shared end)
    assert doc["verification"]["passed"] and "objective" in doc
    for png in ("force.png", "spool.png", "pressure.png", "energy.png", "error.png"):
        assert (tmp_path / png).exists()


def test_failed_solve_is_exit_1_with_its_status(tmp_path):
    t = (PROBLEMS / "orv_force_tracking.toml").read_text() + '\n[ocp.solver]\nmax_iter = 2\n'
    path = tmp_path / "p.toml"
    path.write_text(t)
    proc = _cli("solve", str(path), "--out", str(tmp_path / "o"))
    assert proc.returncode == 1
    assert proc.stderr.strip() == "orv-ocp: solve failed: Maximum_Iterations_Exceeded"
    doc = json.loads((tmp_path / "o" / "result.json").read_text())
    assert doc["success"] is False and doc["status"] == "Maximum_Iterations_Exceeded"


@pytest.mark.parametrize("edit, key", [
    ('objective = "force-tracking"', 'objective = "fastest"'),
    ("intervals = 100", "intervals = -3"),
    ("degree = 3", "degree = 12"),
    ('horizon = "2 s"', 'horizon = "2 m"'),
])
def test_bad_ocp_input_exit_2(tmp_path, edit, key):
    text = (PROBLEMS / "orv_force_tracking.toml").read_text().replace(edit, key)
    path = tmp_path / "p.toml"
    path.write_text(text)
    proc = _cli("solve", str(path), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "[ocp]" in proc.stderr


@pytest.mark.parametrize("edit, message", [
    ({"grid": [0.0, 0.5, 1.0, 1.5], "intervals": 3}, r"^\[ocp\] grid must be 4 increasing times from 0 to the horizon "
                                      r"2 s \(got 0 to 1.5 s\)$"),
    ({"grid": [0.0, 1.0, 0.5, 2.0], "intervals": 3}, r"\(got 1 then 0.5 s\)$"),
    ({"grid": [0.0, 2.0], "intervals": 3}, r"\(got 2 values\)$"),
    ({"end": {"spool": 0.05}}, r"^\[ocp\] end spool = 0.05 must lie within the state's bounds, "
                               r"-0.002 m to 0.004 m$"),
])
def test_ocp_input_no_solve_can_meet_is_refused(edit, message):
    raw = tomllib.loads((PROBLEMS / "orv_force_tracking.toml").read_text())
    raw["ocp"].update(edit)
    with pytest.raises(orv_ocp.ProblemError, match=message):
        build_task(orv_ocp.from_dict(raw))


@pytest.mark.parametrize("script", sorted(p.name for p in (ROOT / "examples").glob("*.py")))
def test_examples_run_headless(script):
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / script)], capture_output=True,
                          text=True, env={**os.environ, "MPLBACKEND": "Agg"}, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_a_replay_whose_integrator_fails_says_so_in_the_status(monkeypatch):
    import importlib

    from orv_ocp.errors import SolveError

    solve_module = importlib.import_module("orv_ocp.solve")     # (orv_ocp.solve: the function)

    def failing(*args, **kwargs):
        raise SolveError('the integrator failed: IDACalcIC returned "IDA_CONV_FAIL"')

    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_force_tracking.toml").raw)
    raw["ocp"].update(horizon="0.4 s", intervals=20, refinements=0)
    monkeypatch.setattr(solve_module, "replay", failing)
    sol = Solver(build_task(orv_ocp.from_dict(raw))).solve()
    assert not sol.success and sol.status.startswith("unverified: Solve_Succeeded, but the replay "
                                                     "on the problem's own model failed: the "
                                                     "integrator failed: IDACalcIC")


def test_solve_arguments_are_checked_and_a_given_reference_is_the_one_reported():
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_force_tracking.toml").raw)
    raw["ocp"].update(horizon="0.4 s", intervals=20, refinements=0)
    solver = Solver(build_task(orv_ocp.from_dict(raw)))
    x0, (rc, rg) = solver.task.x0, solver.reference_samples()
    nx, nw = len(x0), len(solver.nlp.lbw)
    for kwargs, message in [
        ({"x0": x0[:3]}, rf"x0 must have shape \({nx},\) \(got \(3,\)\)"),
        ({"u_prev": np.zeros(3)}, r"u_prev must have shape \(1,\) \(got \(3,\)\)"),
        ({"guess": np.zeros(3)}, rf"guess must have shape \({nw},\) \(this NLP's decision vector"),
        ({"reference": (rc[0].T, rg)}, r"reference\[0\] must have shape \(1, 20, 3\) \(got \(3, 20\)\)"),
        ({"warm_start": {"x0": np.zeros(nw + 5)}}, r"warm_start\['x0'\] must have shape"),
    ]:
        with pytest.raises(ValueError, match=message):
            solver.solve(**kwargs)
    # a reference given to the solve (MPC's route) is the one the result carries
    shifted = (rc - 20.0, rg - 20.0)
    sol = solver.solve(reference=shifted)
    ref_at_grid = sol.force_ref[np.isin(sol.t, solver.nlp.t_grid[1:])]
    np.testing.assert_allclose(ref_at_grid, rg[0] - 20.0, rtol=0, atol=1e-9)
    assert sol.to_json()["parameters"]["ocp"]["reference"]["kind"] == "given"
    # an initial state beyond the bounds is said, not only left to IPOPT's infeasibility
    far = x0.copy()
    far[solver.task.model.index("contraction")] = 0.1
    sol = solver.solve(x0=far, verify=False)
    assert any(w.startswith("the initial state x0[") and "(contraction) = 0.1 lies outside its "
               "bounds" in w for w in sol.warnings)


def test_a_coarse_grid_is_said_for_the_reference_and_for_a_band_between_its_points():
    # 20 s on 10 intervals of a 0.75 Hz sine: the NLP sees the reference at 31 points, and a
    # min-energy optimum spends the gaps between the grid points where its band is imposed
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_min_energy.toml").raw)
    raw["ocp"].update(horizon="20 s", intervals=10, refinements=0)
    task = build_task(orv_ocp.from_dict(raw, source=PROBLEMS / "orv_min_energy.toml"))
    assert any(w.startswith("the grid is coarse for the reference: between the NLP's points it "
                            "departs by up to") for w in task.warnings)
    sol = Solver(task).solve()
    assert sol.success
    assert any(w.startswith("the band |F - F_ref| <= 5 N holds at the grid points") for w in sol.warnings)
    # the shipped grids resolve their references
    for name in ("orv_force_tracking", "orv_min_energy", "mvs_force_tracking", "compare_default"):
        shipped = build_task(orv_ocp.load(PROBLEMS / f"{name}.toml"))
        assert not [w for w in shipped.warnings if w.startswith("the grid is coarse")], name


P09 = {"name": "p09", "system": "orv", "units": 2,
       "supply": {"pressure": "0.6 MPa", "tank_pressure": "0 Pa"}, "fluid": {"bulk_modulus": "1.0 GPa"},
       "valve": {"preset": "moog_g771", "spool": "ideal"},
       "load": {"kind": "isometric", "contraction": "10 mm"},
       "ocp": {"objective": "min-energy", "tolerance": "5 N", "horizon": "2 s", "intervals": 80,
               "rate_weight": 1e-5,
               "reference": {"kind": "steps", "times": ["0 s", "0.5 s", "1.3 s"],
                             "values": ["40 N", "200 N", "90 N"], "rise_time": "250 ms"}}}


def test_a_band_the_replay_leaves_is_not_verified():
    # the NLP holds its 5 N band at the grid points; the replay of its controls on the
    # problem's own model left it by 16.7 N there, and the optimum was called verified
    task = build_task(orv_ocp.from_dict(P09))
    sol = Solver(task).solve()
    v = sol.verification
    assert sol.stats["return_status"] in SUCCESS and not sol.success
    assert v["band_miss_N"] > v["band_tolerance_N"] + v["band_allowance_N"] and not v["band_held"]
    assert sol.status.startswith("unverified: Solve_Succeeded, but the replay on the problem's own "
                                 "model leaves the force band by up to")
    # the figure is the replay's own: its force at the grid points after t = 0
    from orv_ocp.simulate import replay
    from orv_ocp.trajectory import evaluate_signals
    model = task.problem.model()
    x, z, _ = replay(model, task.x0, sol.nlp.t_grid, sol.controls_grid, sol.nlp.t_grid)
    f = evaluate_signals(model, x, z, np.hstack([sol.controls_grid, sol.controls_grid[:, -1:]]))["force"][0]
    assert np.max(np.abs(f[1:] - task.reference_at(sol.nlp.t_grid[1:]))) == pytest.approx(v["band_miss_N"], rel=1e-3)


def _three_unit_steps(objective: str) -> dict:
    """A 3-unit ORV on a spring, steps of 300 ms rise, pressures bounded at -50 kPa and 0.7 MPa
    (a new user's problem)."""
    return {"system": "orv", "units": 3, "supply": {"pressure": "0.6 MPa", "tank_pressure": "0 Pa"},
            "valve": {"preset": "moog_g771", "spool": "ideal"},
            "load": {"kind": "mass-spring", "mass": "1 kg", "stiffness": "60000 N/m", "damping": "2000 N s/m"},
            "ocp": {"objective": objective, "pressure_min": "-50 kPa", "pressure_max": "0.7 MPa",
                    "horizon": "2 s", "intervals": 100,
                    "reference": {"kind": "steps", "times": ["0 s", "0.4 s", "1.2 s"],
                                  "values": ["80 N", "320 N", "150 N"], "rise_time": "300 ms"}}}


def test_a_replay_that_cavitates_between_the_samples_is_said_so():
    # a verified force-tracking optimum whose NLP stays above its -50 kPa bound; the plant
    # under its controls falls to -140 kPa gauge between the samples (-39 kPa absolute)
    sol = Solver(build_task(orv_ocp.from_dict(_three_unit_steps("force-tracking")))).solve()
    assert sol.success
    assert min(np.min(p) for p in sol.signals["pressure"]) >= -50e3 * (1 + 1e-6)   # the NLP's own
    line = [w for w in sol.warnings if w.startswith("on the replay (the problem's own model under "
                                                    "these controls): cavitation: pressure_3")]
    assert line and line[0] in [f"on the replay (the problem's own model under these controls): {w}"
                                for w in sol.verification["warnings"]]


def test_a_replay_drawing_other_energy_than_the_nlp_is_said_so():
    # a sharp seed valve without crossflow: the replay draws 11 % more from the supply than the
    # NLP's trajectory (the headline energy is the NLP's)
    raw = {"system": "orv", "units": 2, "supply": {"pressure": "0.6 MPa"},
           "valve": {"preset": "moog_g771", "model": "seed", "radial_clearance": "0 mm",
                     "crossflow": False, "spool": "ideal"},
           "load": {"kind": "mass-spring", "mass": "1 kg", "stiffness": "50000 N/m", "damping": "2000 N s/m"},
           "ocp": {"objective": "force-tracking", "horizon": "2 s", "intervals": 100, "rate_weight": 1e-5,
                   "reference": {"kind": "sine", "mean": "130 N", "amplitude": "80 N", "frequency": "0.5 Hz"}}}
    sol = Solver(build_task(orv_ocp.from_dict(raw))).solve()
    v = sol.verification
    diff = (v["energy"]["supply"] - sol.energy["supply"]) / sol.energy["supply"]
    assert diff == pytest.approx(v["supply_energy_difference"]) and abs(diff) > 0.05
    line = [w for w in sol.warnings if w.startswith("the replay on the problem's own model draws")]
    assert line and f"({100 * diff:+.3g} %)" in line[0]


def test_of_confirmed_band_misses_the_smallest_is_returned():
    # a 3-unit ORV that cannot hold a 6.4 N band on 300 ms steps: an elastic solve misses it by
    # 16 N, a restart from the static guess by 55 N; both misses are the plant's (the replays
    # pass), and the restart's smaller replay deviation had it returned
    sol = orv_ocp.solve(orv_ocp.from_dict(_three_unit_steps("min-energy")))
    misses = {a["attempt"]: a for a in sol.stats["strategy"]["attempts"] if a["replay_passed"]}
    assert len(misses) >= 2 and sol.verification["passed"] and not sol.success
    assert sol.stats["band_miss_N"] < 20.0
    assert "misses it by up to 15.9 N" in sol.status or sol.stats["band_miss_N"] == pytest.approx(
        min(float(a["status"].split("misses it by up to ")[1].split(" N")[0]) for a in misses.values()), rel=1e-3)


@pytest.mark.slow  # (CI time: 30 to 63 s on a slow machine)
def test_a_pressure_sitting_at_a_default_bound_is_said_so():
    # a dynamic-spool ORV: while unit 2 de-recruits, the plate squeezes unit 1 against its
    # part-open supply port and the default pressure_max (supply + 2 %) holds it (17.6 N rms,
    # against 2.16 N with pressure_max = 0.9 MPa, a new user measured)
    raw = {"system": "orv", "units": 2, "supply": {"pressure": "0.6 MPa"},
           "valve": {"preset": "moog_g771", "spool": "dynamic", "natural_frequency": "150 Hz",
                     "damping": 0.7, "hysteresis": "0.06 mm", "lap": "0.1 mm"},
           "fam": [{"radius": "4.76 mm", "length": "200 mm"},
                   {"radius": "5.5 mm", "length": "200 mm", "dead_volume": "3 mL"}],
           "load": {"kind": "mass-spring", "mass": "1 kg", "stiffness": "50000 N/m", "damping": "2000 N s/m"},
           "ocp": {"objective": "force-tracking", "horizon": "1 s", "intervals": 50,
                   "reference": {"kind": "sine", "mean": "150 N", "amplitude": "100 N", "frequency": "1 Hz"}}}
    sol = orv_ocp.solve(orv_ocp.from_dict(raw))     # (the whole strategy: a verified optimum)
    p1 = sol.states[sol.task.model.index("pressure_1")]
    assert sol.success and np.mean(np.abs(p1 - 1.02 * 0.6e6) < 60.0) > 0.02
    assert any(w.startswith("unit 1's pressure sits at the default [ocp] pressure_max (612 kPa gauge")
               for w in sol.warnings)
    raw["ocp"]["pressure_max"] = "0.9 MPa"          # stated: no such line
    stated = orv_ocp.solve(orv_ocp.from_dict(raw))
    assert not any("sits at the default [ocp] pressure_max" in w for w in stated.warnings)
