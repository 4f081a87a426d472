"""The solve strategy: restarts, and mesh refinement where the replay deviates."""

from __future__ import annotations

import copy
import dataclasses
import sys

import numpy as np
import pytest

import orv_ocp
from orv_ocp.objective import TrackingCost
from orv_ocp.solve import SUCCESS, Solver
from orv_ocp.simulate import interval_errors, replay
from orv_ocp.strategy import (GRADED, LOCAL_FRACTION, SPLIT, interpolated_guess, refined_grid,
                              refinement, solve_verified)
from orv_ocp.tasks import build_task
from orv_ocp import strategy
from conftest import PROBLEMS, ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import battery  # noqa: E402


class _Fake:
    """Just what refined_grid reads of a solution."""

    def __init__(self, t_grid, deviation, tol=0.1):
        self.nlp = type("N", (), {"t_grid": np.asarray(t_grid, float)})()
        self.verification = {"interval_deviation": list(deviation), "tolerance": tol}


class _FakeLocal(_Fake):
    """What refinement reads: the grid, its holds, the local errors, the spool's kind."""

    def __init__(self, t_grid, local, velocity_controlled, hold=None, tol=0.1):
        super().__init__(t_grid, [0.0] * (len(t_grid) - 1), tol)
        self.verification["interval_error"] = list(local)
        spool = type("S", (), {"velocity_controlled": velocity_controlled})()
        self.task = type("T", (), {"settings": type("O", (), {"control_hold": hold})(),
                                   "model": type("M", (), {"spool": spool})()})()


def test_refinement_splits_where_the_local_error_is_and_holds_the_control():
    big = 2 * LOCAL_FRACTION * 0.1
    t = np.linspace(0, 1, 5)
    # an ideal spool: the flagged interval in SPLIT equal pieces, all on its control
    grid, hold = refinement(_FakeLocal(t, [0.0, big, 0.0, 0.0], True))
    assert len(grid) == 5 + SPLIT - 1 and np.allclose(np.diff(grid[1:SPLIT + 2]), 0.25 / SPLIT)
    assert hold.tolist() == [False, False] + [True] * (SPLIT - 1) + [False, False]
    # a dynamic spool: graded towards the interval's start, where the command steps
    grid, hold = refinement(_FakeLocal(t, [0.0, 0.0, big, 0.0], False))
    assert np.allclose(grid[3:3 + len(GRADED)], 0.5 + 0.25 * GRADED)
    assert hold.sum() == len(GRADED) - 1 and not hold[2]
    # a second round keeps the first round's holds on the pieces it splits again
    grid2, hold2 = refinement(_FakeLocal(grid, [0.0] * 3 + [big] + [0.0] * (len(grid) - 5), False,
                                         hold=tuple(hold)))
    assert len(grid2) == len(grid) + len(GRADED) - 1 and hold2[3] and hold2.sum() == hold.sum() + len(GRADED) - 1


def test_interval_errors_vanish_on_the_plant_and_show_where_the_nlp_errs(mvs_first):
    task, first = mvs_first
    model = task.problem.model()
    X, U, _, _ = first.nlp.unpack(first.primal)
    t = first.nlp.t_grid
    # the plant's own trajectory under the same controls has no local error
    exact, _, _ = replay(model, X[:, 0], t, U, t)
    assert np.max(interval_errors(model, t, exact, U)) < 1e-5
    # the coarse optimum errs in a few intervals, which the replay's deviation follows
    local = interval_errors(model, t, X, U)
    flagged = np.flatnonzero(local > LOCAL_FRACTION * first.verification["tolerance"])
    assert 0 < len(flagged) < 0.2 * len(local)
    dev = np.asarray(first.verification["interval_deviation"])
    assert dev[flagged[0]:].max() > first.verification["tolerance"]


def test_refined_grid_splits_the_deviating_interval_and_the_one_before():
    grid = refined_grid(_Fake(np.linspace(0, 1, 6), [0.0, 0.0, 0.2, 0.01, 0.0]))
    # intervals 1 and 2 split in SPLIT, the others kept
    assert len(grid) == 6 + 2 * (SPLIT - 1)
    assert np.allclose(grid[:2], [0.0, 0.2])
    assert np.allclose(np.diff(grid[1:2 * SPLIT + 2]), 0.2 / SPLIT)
    assert np.allclose(grid[-3:], [0.6, 0.8, 1.0])


def test_refined_grid_refines_everywhere_when_no_interval_stands_out():
    grid = refined_grid(_Fake([0, 0.5, 1.0], [0.04, 0.04]))
    assert len(grid) == 2 * SPLIT + 1


@pytest.fixture(scope="module")
def mvs_first():
    """mvs_force_tracking's first solve: its optimum charges one unit and vents the other
    within one 20 ms interval, which the replay does not follow."""
    task = build_task(orv_ocp.load(PROBLEMS / "mvs_force_tracking.toml"))
    return task, Solver(task).solve()


def test_the_first_solve_is_unverified_and_refinement_verifies_it(mvs_first):
    task, first = mvs_first
    assert first.stats["return_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert not first.success and first.verification["max_deviation"] > first.verification["tolerance"]
    sol = solve_verified(task)
    log = sol.stats["strategy"]["attempts"]
    assert log[0]["attempt"] == "first" and not log[0]["verified"]
    assert log[-1]["attempt"].startswith("refinement") and log[-1]["verified"]
    assert sol.success and sol.verification["max_deviation"] <= sol.verification["tolerance"]
    assert sol.nlp.layout.intervals > task.settings.intervals
    # the whole solve's time covers every attempt (the returned one's total_time_s does not)
    assert sol.stats["strategy"]["time_s"] >= sum(a["time_s"] for a in log) * 0.99
    # the refined grid keeps the coarse grid's points (intervals are split, never moved)
    assert np.all(np.min(np.abs(task.method().time_grid(task.settings.horizon)[:, None]
                                - sol.nlp.t_grid[None, :]), axis=1) < 1e-12)


def test_the_interpolated_guess_keeps_the_coarse_controls(mvs_first):
    task, first = mvs_first
    grid = refined_grid(first)
    finer = dataclasses.replace(task.settings, grid=tuple(grid), intervals=len(grid) - 1)
    solver = Solver(build_task(task.problem, finer))
    X, U, Xc, Zc = solver.nlp.unpack(interpolated_guess(first, solver))
    mids = 0.5 * (grid[:-1] + grid[1:])
    coarse = np.clip(np.searchsorted(first.nlp.t_grid, mids) - 1, 0, None)
    assert np.array_equal(U, first.controls_grid[:, coarse])
    assert np.allclose(X[:, 0], first.states[:, 0])
    # the chamber pressures of the guess are consistent with its states
    nz = len(solver.task.model.algebraics)
    res = solver.task.model.alg.map(Xc.shape[1] * Xc.shape[2])(
        Xc.reshape(Xc.shape[0], -1), Zc.reshape(nz, -1), np.repeat(U, Xc.shape[2], axis=1))
    assert np.max(np.abs(np.array(res))) < 1e-6 * solver.task.model.alg_scale.max()


@pytest.mark.slow
def test_a_refinement_started_near_the_coarse_optimum_verifies_faster_than_a_cold_start():
    # battery case 005 (seed 1: a 3-unit MVS with dynamic spools on a 38 L/min valve, steps):
    # its first solve converges but the replay deviates; from the coarse optimum interpolated
    # onto the refined grid, IPOPT's adaptive barrier (mu from 0.1) took 500 iterations to an
    # unverified optimum when measured with the tanh stand-in, and 551 to a verified one with
    # the sticking stand-in; the near start (NEAR_OPTIONS, mu from 1e-5) 146 and 153 to
    # verified ones
    _, _, table = battery.generate(6, seed=1)[5]
    task = build_task(orv_ocp.from_dict(table))
    first = Solver(task).solve()
    assert first.stats["return_status"] in SUCCESS and not first.success
    grid, hold = refinement(first)
    finer = dataclasses.replace(task.settings, grid=tuple(grid), intervals=len(grid) - 1,
                                control_hold=tuple(bool(h) for h in hold))
    runs = {}
    for near in (False, True):
        solver = Solver(build_task(task.problem, finer))
        runs[near] = solver.solve(guess=interpolated_guess(first, solver), near=near)
    assert runs[True].success
    assert 2 * runs[True].stats["iterations"] < runs[False].stats["iterations"]
    assert runs[True].stats["start"] == "near" and runs[False].stats["start"] == "cold"
    assert runs[True].stats["options"]["mu_strategy"] == "monotone"
    assert runs[False].stats["options"]["mu_strategy"] == "adaptive"     # the default untouched


def test_no_refinement_when_turned_off(mvs_first):
    task, _ = mvs_first
    off = dataclasses.replace(task, settings=dataclasses.replace(task.settings, refinements=0))
    sol = solve_verified(off)
    assert [a["attempt"] for a in sol.stats["strategy"]["attempts"]] == ["first"]
    assert not sol.success


def test_a_failed_first_solve_is_restarted_from_the_other_guess():
    task = build_task(orv_ocp.load(PROBLEMS / "orv_force_tracking.toml"))
    sol = solve_verified(task, options={"max_iter": 3})
    names = [a["attempt"] for a in sol.stats["strategy"]["attempts"]]
    assert names[:3] == ["first", "restart: spools scaled by 0.1 of their own",
                         "restart: static guess"]
    assert not sol.success and sol.status.startswith("Maximum_Iterations_Exceeded")


def test_the_tracking_cost_residuals_are_the_documented_cost():
    cost = TrackingCost(force_scale=200.0, rate_weight=1e-3, control_scale=0.05, controls=2)
    rng = np.random.default_rng(0)
    F, ref, du = rng.normal(100, 30, 50), rng.normal(100, 30, 50), rng.normal(0, 0.01, 98)
    r_track, r_rate = cost.residuals(F, ref, du)
    mean_sq = np.mean(((F - ref) / 200.0) ** 2)
    assert np.isclose(np.sum(r_track ** 2), mean_sq)
    assert np.isclose(np.sum(r_rate ** 2), 1e-3 / 2 * np.sum((du / 0.05) ** 2))
    # the OCP's integrand over a horizon T integrates to the same mean
    assert np.isclose(np.mean(cost.integrand(F, ref, 2.0)) * 2.0, mean_sq)


def test_the_same_problem_gives_the_same_answer_every_run():
    # a fresh load, task, guess and solver each time: bit-for-bit the same optimum
    runs = [orv_ocp.solve(PROBLEMS / "compare_default.toml") for _ in range(2)]
    assert runs[0].objective == runs[1].objective
    assert np.array_equal(runs[0].primal, runs[1].primal)
    untimed = [[{k: v for k, v in a.items() if k != "time_s"} for a in r.stats["strategy"]["attempts"]]
               for r in runs]
    assert untimed[0] == untimed[1]


def _impossible_step(**ocp) -> orv_ocp.Problem:
    """orv_min_energy asked for a 190 N step in 20 ms: 9.04 L/min at rest, where its 4 L/min (at
    70 bar) valve passes 2.09 L/min at this supply with every port fully open."""
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_min_energy.toml").raw)
    raw["ocp"].update({"horizon": "0.4 s", "intervals": 20, "reference": {
        "kind": "steps", "times": [0.0, 0.2], "values": ["60 N", "250 N"], "rise_time": "0.02 s"},
        **ocp})
    return orv_ocp.from_dict(raw)


def test_a_band_that_cannot_hold_is_reported_missed_by_how_much_and_when(caplog):
    # a 190 N step in 20 ms on the 4 L/min valve: no trajectory stays within 5 N of it, and the
    # sizing checks say so before any solve (the reference asks for more flow than the valve
    # passes). The first solve is the elastic band's: it says where and by how much it is missed
    with caplog.at_level("INFO", logger="orv_ocp.strategy"):
        sol = orv_ocp.solve(_impossible_step())
    # each attempt is logged as it ends, in the order of solver.strategy, with its status
    attempts = sol.stats["strategy"]["attempts"]
    logged = [r.getMessage() for r in caplog.records if r.name == "orv_ocp.strategy"]
    assert len(logged) == len(attempts) >= 2
    for line, a in zip(logged, attempts):
        assert line.startswith(f"attempt {a['attempt']} -> infeasible: the band")
        assert f"({a['iterations']} iterations, {a['intervals']} intervals, " in line
    assert sol.task.beyond_valve and "9.04 L/min" in sol.task.beyond_valve[0]
    names = [a["attempt"] for a in sol.stats["strategy"]["attempts"]]
    assert names[0] == ("first, elastic band (penalty 10000): the reference asks for more flow "
                        "than the valve passes")
    assert not sol.success and sol.status.startswith("infeasible: the band |F - F_ref| <= 5 N")
    missed = float(sol.status.split("misses it by up to ")[1].split(" N")[0])
    when = float(sol.status.split("at t = ")[1].split(" s")[0])
    # the least-violating trajectory misses the band by a physical amount, during the rise
    error = np.abs(sol.sample("force") - sol.force_ref)
    grid = np.isin(sol.t, sol.nlp.t_grid[1:])
    assert 20.0 < missed and np.isclose(error[grid].max() - 5.0, missed, rtol=0.05)
    assert 0.2 <= when <= 0.25
    # the valve's miss is not the grid's: no refinement, and the status says why
    assert not any(n.startswith("refinement") for n in names)
    assert "; not refined: the valve cannot pass the flow the reference asks for (9.04 L/min" \
        in sol.status
    # the plant misses the band too under the least-violating controls: the replay says by how much
    v = sol.verification
    assert v["replay_band_miss_N"] > 5.0 + 20.0 and 0.2 <= v["replay_band_miss_time"] <= 0.3
    assert ("the miss is the collocation's" in sol.status) == (not v["passed"])
    assert (f"the replay misses the band by up to {v['replay_band_miss_N']:.4g} N" in sol.status) \
        == (not v["passed"])


def test_a_band_within_the_valves_flow_starts_hard():
    # the same step over 150 ms asks for less flow than the valve passes: no elastic first solve
    task = build_task(_impossible_step(reference={
        "kind": "steps", "times": [0.0, 0.2], "values": ["60 N", "120 N"], "rise_time": "0.15 s"}))
    assert task.beyond_valve == [] and strategy.beyond_the_valve(task) is None
    # a force-tracking task beyond the valve has no band to make elastic
    raw = copy.deepcopy(_impossible_step().raw)
    raw["ocp"]["objective"] = "force-tracking"
    track = build_task(orv_ocp.from_dict(raw))
    assert track.beyond_valve and strategy.beyond_the_valve(track) is None
    elastic, label = strategy.beyond_the_valve(build_task(_impossible_step()))
    assert elastic.settings.band_penalty == strategy.BAND_PENALTY and label.startswith("elastic band")


def test_a_confirmed_lower_unconverged_attempt_is_a_warning():
    from orv_ocp.strategy import _lower_unconverged

    class Sol:
        objective = 0.2346
        stats = {"return_status": "Solve_Succeeded"}
        task = type("T", (), {"settings": type("S", (), {"band_penalty": 0.0})()})()

    first = {"attempt": "first", "status": "Maximum_Iterations_Exceeded", "objective": 0.0023,
             "replay_passed": True}
    restart = {"attempt": "restart: static guess", "status": "Solve_Succeeded",
               "objective": 0.2346, "replay_passed": True}
    warning = _lower_unconverged(Sol, [first, restart])
    assert warning.startswith("a poor local optimum, likely: the first attempt stopped") and "102x" in warning
    # not when the replay did not confirm the unconverged trajectory, nor for a small gap
    assert _lower_unconverged(Sol, [{**first, "replay_passed": False}, restart]) == ""
    assert _lower_unconverged(Sol, [{**first, "objective": 0.05}, restart]) == ""
    # nor when the returned solution did not converge either (no optimum to call poor)
    Sol.stats = {"return_status": "Maximum_Iterations_Exceeded"}
    assert _lower_unconverged(Sol, [first, restart]) == ""


def test_the_restart_refined_is_the_converged_one_of_lowest_objective():
    from types import SimpleNamespace as NS

    from orv_ocp.strategy import _rank, _to_refine

    def sol(status, objective, deviation, success=False):
        return NS(success=success, objective=objective, stats={"return_status": status},
                  verification={"max_deviation": deviation})

    first = sol("Infeasible_Problem_Detected", 0.0047, 0.5)
    widened = sol("Solved_To_Acceptable_Level", 0.0056, 0.9)
    static = sol("Solved_To_Acceptable_Level", 0.0661, 0.2)
    # the static guess's optimum deviates least, so it ranks first as a result ...
    assert min([first, widened, static], key=_rank) is static
    # ... but the one refined is the lower converged optimum, whatever its replay
    assert _to_refine(static, [first, widened, static]) is widened
    # a verified best is kept; nothing converged: the best by rank
    done = sol("Solve_Succeeded", 0.07, 0.01, success=True)
    assert _to_refine(done, [first, widened, done]) is done
    assert _to_refine(first, [first]) is first


def test_restarts_keep_a_band_elastic_and_widen_pressures_only_after_an_infeasible_nlp():
    from orv_ocp.strategy import (AFTER_INFEASIBLE, ALWAYS, BAND_PENALTY, UNLESS_INFEASIBLE,
                                  VACUUM_FLOOR, _restarts, _wider_pressures)
    from orv_ocp.validity import atmosphere

    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_min_energy.toml").raw)
    for key in ("pressure_min", "pressure_max"):
        raw["ocp"].pop(key, None)
    task = build_task(orv_ocp.from_dict(raw))
    restarts = _restarts(task)
    names = [r[0] for r in restarts]
    assert names[0] == "restart: spools scaled by 0.1 of their own"
    assert names[1].startswith("elastic band") and names[2].startswith("restart: pressures from")
    assert names[3].startswith("restart: static guess")
    # the first rescales the spools (only: its band stays hard); every other restart of a
    # min-energy task makes the band elastic; only the widening waits for an infeasible NLP;
    # each restart with other settings than the task's is built again
    assert restarts[0][1] == dataclasses.replace(task.settings, spool_scale=0.1)
    assert all(r[1].spool_scale == 1.0 for r in restarts[1:])
    assert all(r[1].band_penalty == BAND_PENALTY for r in restarts[1:])
    assert [r[3] for r in restarts] == [UNLESS_INFEASIBLE, ALWAYS, AFTER_INFEASIBLE, ALWAYS]
    assert all(r[2] for r in restarts)
    m = task.model
    low, high = _wider_pressures(m)
    span = m.supply_pressure - m.tank_pressure
    assert high == pytest.approx(m.supply_pressure + 2 * span)
    # a liquid's closed unit stretched by the load falls below tank, but not below absolute 0
    assert low == pytest.approx(max(m.tank_pressure - 2 * span, (VACUUM_FLOOR - 1) * atmosphere(m)))
    assert -atmosphere(m) < low < m.tank_pressure - 0.02 * span
    widened = restarts[2][1]
    assert (widened.pressure_min, widened.pressure_max) == (low, high)
    # a bound the problem sets stays; the track task restarts from the other guess unrebuilt
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_force_tracking.toml").raw)
    raw["ocp"]["pressure_max"] = "0.7 MPa"
    track = build_task(orv_ocp.from_dict(raw))
    r = _restarts(track)
    assert [x[0].split(":")[0] for x in r] == ["restart", "restart", "restart"]
    assert r[0][1].spool_scale == 0.1 and r[0][1].band_penalty == 0.0
    assert r[1][1].pressure_max == pytest.approx(0.7e6) and r[1][1].pressure_min == pytest.approx(low)
    assert r[2][2] is False and r[2][1].pressure_max == pytest.approx(0.7e6)
    # a spool scale the problem sets is rescaled from there
    raw["ocp"]["spool_scale"] = 0.05
    assert _restarts(build_task(orv_ocp.from_dict(raw)))[0][1].spool_scale == pytest.approx(0.005)
    raw["ocp"]["spool_scale"] = 1e-6      # the floor: no rescaled restart
    assert [x[0].split(":")[0] for x in _restarts(build_task(orv_ocp.from_dict(raw)))] == \
        ["restart", "restart"]


@pytest.mark.slow  # (CI time: 30 to 63 s on a slow machine)
def test_a_missed_band_the_replay_does_not_confirm_says_so():
    # the same impossible step through a 200 Hz servo spool on 20 ms intervals, not refined:
    # the least-violating trajectory is the collocation's, not the plant's, and the status says so
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_min_energy.toml").raw)
    raw["valve"].update(spool="dynamic")
    raw["ocp"].update(horizon="0.4 s", intervals=20, refinements=0, reference={
        "kind": "steps", "times": [0.0, 0.2], "values": ["60 N", "250 N"], "rise_time": "0.02 s"})
    sol = orv_ocp.solve(orv_ocp.from_dict(raw))
    assert not sol.success and sol.status.startswith("infeasible: the band")
    assert not sol.verification["passed"]
    assert "the miss is the collocation's; under its controls the replay misses the band by" \
        in sol.status
    assert f"deviates from that trajectory by {sol.verification['max_deviation']:.3g}" in sol.status


def _dynamic_spool_task(**ocp):
    base = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    raw = copy.deepcopy(base.raw)
    raw["valve"].update(spool="dynamic")           # the preset's 200 Hz spool, 0.06 mm hysteresis
    raw["ocp"].update({"horizon": "0.6 s", "intervals": 30, "refinements": 0, **ocp})
    return build_task(orv_ocp.from_dict(raw, source=base.source))


def test_the_stand_ins_widen_only_where_the_valve_has_them():
    task = _dynamic_spool_task()
    v = task.problem.valve
    assert v.widened(10.0) == {"hysteresis_velocity": 10.0 * v.hysteresis_velocity,
                               "stiction": 0.0}
    assert v.widened(1.0) == {}
    assert dataclasses.replace(v, hysteresis=0.0).widened(10.0) == {}
    assert dataclasses.replace(v, spool="ideal").widened(10.0) == {}
    wide = build_task(task.problem, dataclasses.replace(task.settings, widen=10.0))
    assert wide.model.spool.hysteresis_velocity == pytest.approx(10 * task.model.spool.hysteresis_velocity)
    assert task.model.spool.hysteresis_velocity == v.hysteresis_velocity
    assert wide.model.spool.stiction == 0.0 and task.model.spool.stiction == 1.0
    held = build_task(task.problem, dataclasses.replace(task.settings, stiction=0.9))
    assert held.model.spool.stiction == 0.9
    assert held.model.spool.hysteresis_velocity == v.hysteresis_velocity
    assert task.problem.model().spool.stiction == 1.0          # (the replay's has the sign)


def test_the_first_solve_continues_from_wider_stand_ins_to_the_problems_own():
    task = _dynamic_spool_task()
    sol = solve_verified(task)
    names = [a["attempt"] for a in sol.stats["strategy"]["attempts"]]
    # wide without stiction, then the problem's width with the stiction raised step by step
    # until one verifies (the last step: the problem's own stand-in)
    steps = ["continuation: stand-ins x10"] + [
        f"continuation: stiction {x:g}" if x < 1 else "first, from the continuation"
        for x in strategy.STICTION_STEPS]
    first = [n for n in names if n.startswith(("continuation", "first"))]
    assert first == steps[:len(first)] and len(first) >= 3, names
    assert not sol.stats["strategy"]["attempts"][0]["verified"]     # never replayed
    # the returned optimum is one of the problem's width (the replay's the problem's own model)
    assert sol.task.settings.widen == 1.0
    assert sol.task.model.spool.hysteresis_velocity == task.problem.valve.hysteresis_velocity
    assert sol.stats["return_status"] in SUCCESS
    # each step starts IPOPT near the last one's optimum
    log = []
    continued = strategy._continued(task, Solver(task), log, None)
    assert continued.stats["start"] == "near" and [a["attempt"] for a in log] == first[:len(log)]
    off = solve_verified(_dynamic_spool_task(continuation=1))
    assert [a["attempt"] for a in off.stats["strategy"]["attempts"]] == ["first"]
    # both are optima of the same NLP: where both converge, neither is far worse
    assert sol.objective <= 1.5 * off.objective


def test_the_compensated_command_moves_a_sliding_spool_as_the_spool_without_friction():
    # seed eq. 5 while the spool slides: its friction is +-f_hs, which a command f_hs / K_v
    # larger in the sliding direction cancels; the NLP's stand-in is exactly +-f_hs there
    # (beyond 1 + STAND_IN_ROUNDING / 2 of its band), so the rates agree to rounding
    spool = _dynamic_spool_task().model.spool
    free = dataclasses.replace(spool, hysteresis=0.0)
    rng = np.random.default_rng(3)
    w = 2e-3
    for _ in range(50):
        s, u = rng.uniform(-w, w), rng.uniform(-0.9, 0.9)
        v = rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 0.6)       # m/s, >> v_h = 1 mm/s
        with_friction = spool.rates((s, v), u + spool.hysteresis / spool.gain * np.sign(v))
        without = free.rates((s, v), u)
        assert float(with_friction[1]) == pytest.approx(float(without[1]), rel=1e-9, abs=1e-6)
    # uncompensated, the friction decelerates it by w_v^2 f_hs
    off = float(spool.rates((0.0, 0.3), 0.0)[1]) - float(free.rates((0.0, 0.3), 0.0)[1])
    assert off == pytest.approx(-spool.omega ** 2 * spool.hysteresis, rel=1e-9)


def test_continuation_is_refused_below_one():
    with pytest.raises(orv_ocp.ProblemError, match=r"\[ocp\] continuation must be between 1 and 1e4"):
        _dynamic_spool_task(continuation=0.5)


def test_an_unverified_continued_optimum_falls_back_to_the_plain_first_solve():
    # no refinement rounds: the continued first optimum of this short dynamic-spool task stays
    # unverified (its spool's step transients), so the plain path runs too, and the better of
    # the two is returned
    task = _dynamic_spool_task()
    sol = solve_verified(task)
    names = [a["attempt"] for a in sol.stats["strategy"]["attempts"]]
    # (between them, the continuation's other route: the spool without friction, then the
    # problem's own NLP from that optimum, its commands compensated)
    assert names == ["continuation: stand-ins x10"] + [
        f"continuation: stiction {x:g}" for x in strategy.STICTION_STEPS[:-1]] + [
        "first, from the continuation",
        f"{strategy.COMPENSATED}continuation: without friction",
        f"{strategy.COMPENSATED}first, from the compensated optimum without friction",
        "without the continuation: first"]
    attempts = sol.stats["strategy"]["attempts"]
    assert not any(a["verified"] for a in attempts)
    # whichever is returned, it is an optimum of the problem's own friction stand-in
    assert sol.task.model.spool.hysteresis == task.problem.valve.hysteresis
    # the best of the continuation's steps (by the replay) or the plain path's
    assert sol.objective in [a["objective"] for a in attempts[1:]]


def test_an_nlp_ipopt_calls_infeasible_is_reported_failed_with_where_it_stopped():
    # orv_min_energy asked to end at 0.5 m/s on a 50 kN/m spring, 1 kg: the load's end state
    # the band and the bundle cannot give (the terminal rows are hard even with the band elastic)
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_min_energy.toml").raw)
    raw["ocp"]["end"] = {"velocity": "0.5 m/s"}
    sol = orv_ocp.solve(orv_ocp.from_dict(raw))
    assert not sol.success and sol.stats["return_status"] == "Infeasible_Problem_Detected"
    worst = sol.stats["worst_violation"]
    assert worst["constraint"] == "end value of velocity" and worst["t_start"] == worst["t_end"] == 2.0
    assert worst["violation"] > 1e-3
    [note] = [w for w in sol.warnings if w.startswith("IPOPT stopped at a point of local infeasibility")]
    attempts = sol.stats["strategy"]["attempts"]
    stuck = sum(a["status"] == "Infeasible_Problem_Detected" for a in attempts)
    assert f"in {stuck} of {len(attempts)} attempts" in note and "force band elastic" in note
    assert "end value of velocity at t = 2 s" in note and "no proof" in note
    # an NLP IPOPT called infeasible is not rescaled: the spools' scale cures no infeasibility
    assert attempts[0]["status"] == "Infeasible_Problem_Detected"
    assert not any(a["attempt"].startswith("restart: spools scaled") for a in attempts)
    # a converged solve carries neither
    ok = orv_ocp.solve(orv_ocp.load(PROBLEMS / "orv_min_energy.toml"))
    assert ok.success and "worst_violation" not in ok.stats
    assert not any("local infeasibility" in w for w in ok.warnings)


def test_pressure_bounds_that_exclude_the_initial_state_are_refused():
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_min_energy.toml").raw)
    raw["ocp"]["pressure_max"] = "0.2 MPa"      # F_ref(0) = 140 N needs unit 1 at 0.555 MPa
    with pytest.raises(orv_ocp.ProblemError, match=r"\[ocp\] pressure_max = 0.2 MPa excludes the "
                       r"initial state: .* has pressure_1 at 0.5549 MPa gauge"):
        build_task(orv_ocp.from_dict(raw))
    raw["ocp"].update(pressure_max="0.7 MPa", pressure_min="0.1 MPa", initial="rest")
    with pytest.raises(orv_ocp.ProblemError, match=r"pressure_min = 0.1 MPa .* every unit at tank"):
        build_task(orv_ocp.from_dict(raw))
    # the bounds hold for the supply chamber's pressure too: 0.5 MPa under a 0.6 MPa supply, on
    # a task whose units need 0.33 MPa at most, was 3 attempts IPOPT called infeasible
    raw["ocp"].update(pressure_max="0.5 MPa", initial="reference", reference={
        "kind": "sine", "mean": "60 N", "amplitude": "20 N", "frequency": "2 Hz"})
    raw["ocp"].pop("pressure_min")
    with pytest.raises(orv_ocp.ProblemError, match=r"pressure_max = 0.5 MPa excludes the initial "
                       r"state: .* has node_pressure \(the valve's supply chamber.*\) at 0.6 MPa"):
        build_task(orv_ocp.from_dict(raw))


def test_a_first_solve_above_a_known_verified_optimum_is_not_refined():
    # compare_default's MVS from its feedforward: a first solve that converges unverified at
    # 4.46e-4, which refining turns into a verified 7.26e-4; the MVS from the ORV's optimum
    # verifies at 3.86e-4. Told so (beat), the strategy stops after the first solve
    from orv_ocp.compare import variant
    task = build_task(variant(orv_ocp.load(PROBLEMS / "compare_default.toml"), "mvs"))
    stopped = solve_verified(task, beat=3.86e-4)
    assert [a["attempt"] for a in stopped.stats["strategy"]["attempts"]] == ["first"]
    assert not stopped.success and stopped.status.startswith("unverified")
    assert stopped.objective > 3.86e-4
    full = solve_verified(task, beat=1.0)          # a bound it beats: refined as without one
    names = [a["attempt"] for a in full.stats["strategy"]["attempts"]]
    assert names[0] == "first" and names[1].startswith("refinement") and full.success
    assert full.objective > stopped.objective
