"""The dynamic spool's hysteresis as the problem states it, f_hs sign(s') (MODEL.md 6): the
closed-form motion against CVODES, the event-located stick-slip against the tanh stand-in as
its width goes to zero (a second method), and the physics only the sign has (stiction, a
rate-independent loop)."""

import casadi as ca
import numpy as np
import pytest

import orv_ocp
from orv_ocp import hysteresis
from orv_ocp.physics.spool import DynamicSpool
from orv_ocp.simulate import integrate

from conftest import table

F_HS = 6e-5


def _cvodes_spool(spool, grid, c0, c1, width=None, x0=(0.0, 0.0)):
    """Seed eq. 5 for one spool on its own by CVODES, restarted at every grid point (column k of
    (c0, c1) on (grid[k-1], grid[k]]): friction f_hs tanh(s'/width), or none (width None)."""
    zs, zv, p, t = ca.SX.sym("s"), ca.SX.sym("v"), ca.SX.sym("p", 2), ca.SX.sym("t")
    w, scale = spool.omega, 1e-3
    s, v = zs * scale, zv * scale * w
    friction = spool.hysteresis * ca.tanh(v / width) if width else 0.0
    accel = w * w * (spool.gain * (p[0] + p[1] * t) - s - friction) - 2 * spool.damping * w * v
    dae = {"x": ca.vertcat(zs, zv), "p": p, "t": t,
           "ode": ca.vertcat(v / scale, accel / (scale * w))}
    x, out = np.array(x0) / [scale, scale * w], []
    out.append(x)
    for k in range(1, len(grid)):
        F = ca.integrator("F", "cvodes", dae, grid[k - 1], grid[k],
                          {"abstol": 1e-10, "reltol": 1e-10, "max_num_steps": 10**7})
        x = np.array(F(x0=x, p=[c0[k], c1[k]])["xf"]).ravel()
        out.append(x)
    return np.array(out).T * np.array([[scale], [scale * w]])


def _commands(rng, n, grid, ramp):
    c1 = np.r_[0.0, rng.uniform(-3, 3, n)] if ramp else np.zeros(n + 1)
    c0 = np.r_[0.0, rng.uniform(-0.3, 0.3, n)] - c1 * grid
    c0[0], c1[0] = c0[1], c1[1]
    return c0, c1


@pytest.mark.parametrize("damping", [0.3, 1.0, 1.7])
def test_closed_form_motion_matches_cvodes(damping):
    spool = DynamicSpool(200.0, damping, 1e-3, 0.0)
    grid = np.linspace(0.0, 0.01, 11)
    alpha, beta = 4e-4, 0.05        # s''/w^2 + 2 D s'/w + s = alpha + beta t
    x = _cvodes_spool(spool, grid, np.full(11, alpha / 1e-3), np.full(11, beta / 1e-3),
                      x0=(1e-4, -0.02))
    s, v = spool.motion(1e-4, -0.02, grid, alpha, beta)
    np.testing.assert_allclose(s, x[0], atol=1e-9 * 1e-4)
    np.testing.assert_allclose(v, x[1], atol=1e-7 * np.max(np.abs(v)))


@pytest.mark.parametrize("damping,ramp", [(0.3, False), (1.0, True), (1.7, False)])
def test_stick_slip_is_the_limit_of_the_tanh_stand_in(damping, ramp):
    # the tanh model converges to the event-located sign linearly in its width: 0.01 to 0.1
    # f_hs off at 1 mm/s, 1e-3 at 1e-5 m/s, 1e-5 at 1e-7 m/s (random commands, steps or ramps)
    rng = np.random.default_rng(0)
    spool = DynamicSpool(200.0, damping, 1e-3, F_HS)
    grid = np.linspace(0.0, 0.1, 21)
    c0, c1 = _commands(rng, 20, grid, ramp)
    times, e0, e1 = hysteresis._schedule(spool, 0.0, 0.0, grid, c0, c1, 1e-12)
    assert len(times) > len(grid) + 5                 # it sticks and reverses, many times
    fine = np.unique(np.r_[grid, times])
    k = np.clip(np.searchsorted(times, 0.5 * (fine[:-1] + fine[1:])), 1, len(times) - 1)
    q0, q1 = np.r_[e0[k][0], e0[k]], np.r_[e1[k][0], e1[k]]
    exact = _cvodes_spool(DynamicSpool(200.0, damping, 1e-3, 0.0), fine, q0, q1)
    exact = exact[:, np.searchsorted(fine, grid)]
    off = [np.max(np.abs(_cvodes_spool(spool, grid, c0, c1, width)[0] - exact[0])) / F_HS
           for width in (1e-3, 1e-7)]
    assert off[0] > 1e3 * off[1] and off[1] < 1e-4, off


def _one_spool_model(hysteresis="0.06 mm", **valve):
    spec = {"spool": "dynamic", "hysteresis": hysteresis, "natural_frequency": "200 Hz",
            "damping": 1.0, "gain": "1 mm", **valve}
    return orv_ocp.from_dict(table("mvs", 1, valve=spec, load={"kind": "isometric",
                                                                  "contraction": "10 mm"})).model()


def test_a_spool_sticks_where_the_command_pulls_less_than_the_friction():
    # at rest at 0.1 mm, a command whose pull is 0.04 mm (< f_hs 0.06 mm) leaves the spool
    # where it is; the tanh stand-in (never sticking) creeps towards the command's position, as the spool
    # without friction goes there
    model = _one_spool_model()
    grid = np.linspace(0.0, 0.2, 201)
    x0 = model.state_vector(spool=[1e-4], pressure=[0.0])
    coeffs = np.zeros((2, len(grid)))
    coeffs[0] = (1e-4 + 4e-5) / 1e-3
    x, _, _ = integrate(model, x0, grid, coeffs)
    assert np.max(np.abs(x[0] - 1e-4)) < 1e-9 and np.max(np.abs(x[1])) < 1e-9
    creeps = integrate(hysteresis.without_hysteresis(model), x0, grid, coeffs)[0]  # no friction
    assert abs(creeps[0, -1] - 1.4e-4) < 1e-7


def test_the_loop_is_rate_independent_and_two_f_hs_wide():
    # a slow triangle command, up and back: with the sign the spool lags the command by f_hs
    # (and the damping's 2 D s'/w_v) both ways at any slow rate (the tanh stand-in's loop shrinks with the rate)
    model = _one_spool_model()
    for period in (0.4, 4.0):
        grid = np.linspace(0.0, period, 801)
        target = 4e-4 * (1 - np.abs(2 * grid / period - 1))      # 0 -> 0.4 mm -> 0
        coeffs = np.zeros((2, len(grid)))
        slope = np.gradient(target, grid)
        coeffs[0], coeffs[1] = (target - slope * grid) / 1e-3, slope / 1e-3
        coeffs[:, 0] = coeffs[:, 1]
        x, _, _ = integrate(model, model.state_vector(spool=[0.0], pressure=[0.0]), grid,
                            coeffs)
        up, down = slice(200, 380), slice(600, 780)
        lag = F_HS + 2 * np.abs(slope) / model.spool.omega    # the friction, and the damping's
        np.testing.assert_allclose(target[up] - x[0, up], lag[up], atol=1e-3 * F_HS)
        np.testing.assert_allclose(x[0, down] - target[down], lag[down], atol=1e-3 * F_HS)


def test_the_mpc_plant_sticks_and_reverses_as_a_simulation_does():
    from orv_ocp.mpc.controller import plant_step

    model = _one_spool_model()
    h = 0.004
    step = plant_step(model, h)
    at_rest = model.state_vector(spool=[1e-4], pressure=[0.0])
    x, _ = step(at_rest, [(1e-4 + 4e-5) / 1e-3])        # pulls 0.04 mm < f_hs: it sticks
    assert abs(x[0] - 1e-4) < 1e-9 and abs(x[1]) < 1e-9
    # moving fast against the command: it stops and reverses within the sample; the plant
    # agrees with the simulation's integration of the same sample
    moving = model.state_vector(spool=[1e-4], spool_velocity=[0.2], pressure=[0.0])
    x, books = step(moving, [-0.2])
    grid = np.array([0.0, h])
    ref, _, q = integrate(model, moving, grid, np.array([[-0.2, -0.2], [0.0, 0.0]]))
    np.testing.assert_allclose(x / model.state_scale, ref[:, -1] / model.state_scale, atol=1e-6)
    np.testing.assert_allclose(books, q[:, -1], rtol=1e-5, atol=1e-7)
    assert x[0] < 1e-4                              # it went back


def test_the_sticking_stand_in_is_far_closer_to_the_sign_than_tanh():
    # the NLP's friction, f_hs sat((K u - s)/f_hs + s'/v_h), against the tanh at the same
    # 1 mm/s: 2e-4 to 2e-3 f_hs off the event-located sign where the tanh is 0.01 to 0.1 off
    rng = np.random.default_rng(0)
    for damping, ramp in [(0.3, False), (1.0, True)]:
        spool = DynamicSpool(200.0, damping, 1e-3, F_HS, 1e-3)
        grid = np.linspace(0.0, 0.1, 21)
        c0, c1 = _commands(rng, 20, grid, ramp)
        times, e0, e1 = hysteresis._schedule(spool, 0.0, 0.0, grid, c0, c1, 1e-12)
        fine = np.unique(np.r_[grid, times])
        k = np.clip(np.searchsorted(times, 0.5 * (fine[:-1] + fine[1:])), 1, len(times) - 1)
        exact = _cvodes_spool(DynamicSpool(200.0, damping, 1e-3, 0.0), fine,
                              np.r_[e0[k][0], e0[k]], np.r_[e1[k][0], e1[k]])
        exact = exact[0, np.searchsorted(fine, grid)]
        tanh = np.max(np.abs(_cvodes_spool(spool, grid, c0, c1, 1e-3)[0] - exact)) / F_HS
        stand_in = np.max(np.abs(_stand_in_spool(spool, grid, c0, c1) - exact)) / F_HS
        assert stand_in < 3e-3 and tanh > 20 * stand_in, (tanh, stand_in)


def _stand_in_spool(spool, grid, c0, c1):
    """The spool position under the NLP's friction stand-in (DynamicSpool.rates), by CVODES
    restarted at every grid point."""
    zs, zv, p, t = ca.SX.sym("s"), ca.SX.sym("v"), ca.SX.sym("p", 2), ca.SX.sym("t")
    w, scale = spool.omega, 1e-3
    ds, dv = spool.rates([zs * scale, zv * scale * w], p[0] + p[1] * t)
    dae = {"x": ca.vertcat(zs, zv), "p": p, "t": t,
           "ode": ca.vertcat(ds / scale, dv / (scale * w))}
    x, out = np.zeros(2), [0.0]
    for k in range(1, len(grid)):
        F = ca.integrator("F", "cvodes", dae, grid[k - 1], grid[k],
                          {"abstol": 1e-10, "reltol": 1e-10, "max_num_steps": 10**7})
        x = np.array(F(x0=x, p=[c0[k], c1[k]])["xf"]).ravel()
        out.append(x[0] * scale)
    return np.array(out)


def test_an_optimum_of_a_creeping_stand_in_is_said_and_the_strategy_finds_one_that_holds():
    # battery case 003 (a 1-unit ORV, min-energy, 200 Hz spool with 0.06 mm hysteresis): the
    # NLP with the stand-in's stiction dropped (its spool creeps where the sign holds it)
    # holds on its own model but not on the sign, and says so; the strategy's continuation
    # (the stiction raised in steps) ends at an optimum that holds on the sign
    import dataclasses

    from orv_ocp.solve import Solver
    from orv_ocp.tasks import build_task, parse_settings

    from conftest import DATA

    problem = orv_ocp.load(DATA / "dynamic_spool_min_energy.toml")
    creeping = build_task(problem, dataclasses.replace(parse_settings(problem), stiction=0.0))
    sol = Solver(creeping, compiler=False).solve()
    assert sol.stats["return_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    v = sol.verification
    assert not sol.success and v["max_deviation"] > 0.2
    assert v["stand_in"]["passed"] and v["stand_in"]["max_deviation"] < 0.05
    assert "an optimum of the stand-in, not of the spool's friction sign" in sol.status
    held = orv_ocp.solve(problem)
    assert held.success, held.status
    assert held.verification["max_deviation"] < 0.05 and "stand_in" not in held.verification


def test_a_replay_that_fails_on_the_stand_in_too_is_said_to_be_the_grids():
    # orv_force_tracking with a 200 Hz spool over 0.6 s, the stand-in without stiction: its
    # optimum deviates on the sign and on the NLP's own stand-in alike (the collocation does
    # not follow the spool's and the units' transients), less on a finer grid; the status
    # says the grid misses them, not the stand-in
    import copy
    import dataclasses

    from conftest import PROBLEMS
    from orv_ocp.solve import Solver
    from orv_ocp.tasks import build_task, parse_settings

    base = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    deviation = {}
    for n in (10, 30):
        raw = copy.deepcopy(base.raw)
        raw["valve"]["spool"] = "dynamic"
        raw["ocp"].update({"horizon": "0.6 s", "intervals": n})
        problem = orv_ocp.from_dict(raw, source=base.source)
        task = build_task(problem, dataclasses.replace(parse_settings(problem), stiction=0.0))
        sol = Solver(task, compiler=False).solve()
        assert sol.stats["return_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        h = sol.verification["stand_in"]
        assert not sol.success and not h["passed"]
        assert h["max_deviation"] > sol.verification["tolerance"]
        assert "the grid, not the stand-in, misses the plant's transients" in sol.status
        assert f"deviates too, by {h['max_deviation']:.3g}" in sol.status
        assert "an optimum of the stand-in" not in sol.status
        deviation[n] = h["max_deviation"]
    assert deviation[30] < 0.8 * deviation[10]


def test_an_mpc_on_a_dynamic_spool_linearises_the_friction_without_stiction():
    # orv_mpc with a 200 Hz spool, 0.06 mm hysteresis, 0.5 s: the plant has the sign; the
    # controller's model drops the stand-in's stiction (linearised where the spool sticks, a
    # sticking stand-in answers no command: 58 N rms of a 200 N peak, against 9.4 N without)
    import copy

    from conftest import PROBLEMS
    from orv_ocp.mpc.controller import MPC, run_closed_loop

    base = orv_ocp.load(PROBLEMS / "orv_mpc.toml")
    raw = copy.deepcopy(base.raw)
    raw["valve"]["spool"] = "dynamic"
    raw["mpc"]["duration"] = "0.5 s"
    problem = orv_ocp.from_dict(raw, source=base.source)
    assert MPC(problem).model.spool.stiction == 0.0
    run = run_closed_loop(problem)
    assert run.model.spool.stiction == 1.0 and hysteresis.has_hysteresis(run.model)
    assert run.tracking_rmse < 0.08 * np.max(np.abs(run.force_ref)), run.tracking_rmse


def test_the_stand_ins_stiction_is_no_file_key():
    from orv_ocp.errors import ProblemError

    raw = table("mvs", 1, valve={"spool": "dynamic", "stiction": 0.5})
    with pytest.raises(ProblemError, match=r"\[valve\] unknown key 'stiction'"):
        orv_ocp.from_dict(raw)
