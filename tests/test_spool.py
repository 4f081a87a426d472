"""The dynamic spool (seed eq. 5) against its analytic step response."""

import math

import numpy as np

import orv_ocp

from conftest import table


def test_critically_damped_step_response():
    # D = 1, no hysteresis: s(t) = K u (1 - (1 + w t) e^{-w t}) for a step in u at t = 0
    f, gain, target = 200.0, 4e-3, 1e-3
    valve = {"spool": "dynamic", "natural_frequency": f"{f} Hz", "damping": 1.0,
             "gain": f"{gain} m", "hysteresis": "0 mm"}
    run = orv_ocp.simulate(orv_ocp.from_dict(table(
        "orv", 2, valve=valve,
        simulate={"spool_points": [[0.0, target], [0.02, target]], "samples": 201})),
        rtol=1e-10, atol=1e-12)
    assert run.model.state_names[:2] == ("spool", "spool_velocity")
    w = 2 * math.pi * f
    # the spool starts at the target in spool_points: step from 0 instead
    x0 = run.model.state_vector(spool=[0.0], pressure=[0.0, 0.0])
    from orv_ocp.simulate import integrate, prescribed_controls
    coeffs = prescribed_controls(run.model, np.array([[0.0, target], [0.02, target]]), run.t)
    states, _, _ = integrate(run.model, x0, run.t, coeffs, rtol=1e-10, atol=1e-12)
    expected = target * (1 - (1 + w * run.t) * np.exp(-w * run.t))
    np.testing.assert_allclose(states[0], expected, atol=1e-6 * target)


def test_hysteresis_opposes_motion():
    valve = {"spool": "dynamic", "hysteresis": "0.06 mm", "hysteresis_velocity": "1 mm/s"}
    model = orv_ocp.from_dict(table("orv", 1, valve=valve)).model()
    moving = model.state_vector(spool=[0.0], spool_velocity=[0.01], pressure=[0.0])
    still = model.state_vector(spool=[0.0], spool_velocity=[0.0], pressure=[0.0])
    w = 2 * math.pi * 200
    accel = float(model.ode(moving, [], 0.0)[1]) + 2 * w * 0.01   # remove the damping part
    assert accel < 0 and abs(accel + w**2 * 0.06e-3 * math.tanh(10)) < 1e-6 * w**2 * 1e-3
    assert float(model.ode(still, [], 0.0)[1]) == 0.0


def test_an_ocp_keeps_a_dynamic_spool_within_max_spool_rate():
    # the linear servo model reaches w_v * stroke / e (0.9 m/s for a 2 mm step at 200 Hz); a
    # real valve's pilot stage saturates at max_spool_rate, so the OCP bounds the velocity
    # state, and the optimum's replay is then free of the speed warning
    import copy

    from conftest import PROBLEMS
    from orv_ocp.tasks import build_task

    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_force_tracking.toml").raw)
    raw["valve"].update(spool="dynamic", max_spool_rate="0.2 m/s")
    raw["ocp"].update(horizon="0.5 s", intervals=40)
    problem = orv_ocp.from_dict(raw)
    task = build_task(problem)
    i = task.model.index("spool_velocity")
    assert task.ocp.x_ub[i] == 0.2 and task.ocp.x_lb[i] == -0.2
    sol = orv_ocp.solve(problem)
    assert sol.success, sol.status
    assert np.abs(sol.states[i]).max() <= 0.2 * (1 + 1e-6)
    assert not any(w.startswith("spool faster") for w in sol.warnings)
    # the bound is active: the unbounded optimum moves faster
    raw["valve"]["max_spool_rate"] = "10 m/s"
    free = orv_ocp.solve(orv_ocp.from_dict(raw))
    assert np.abs(free.states[i]).max() > 0.2
