"""MPC: closed-loop tracking, the generated C against the Python step, fallbacks, the CLI."""

import copy
import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import orv_ocp
from orv_ocp.mpc.codegen import generate
from orv_ocp.mpc.controller import MPC, parse_mpc, plant_step, run_closed_loop
from orv_ocp.mpc.radau import lu_solve, radau_sensitivity_step, radau_stage_guess, radau_step
from orv_ocp.mpc.rti import build_rti_step
from orv_ocp.physics.energy import ENERGY_KEYS, balance_residual
from orv_ocp.simulate import bundle_integrator, run_integrator
from orv_ocp.statics import hold, rest_state

from conftest import PROBLEMS

PROBLEM = PROBLEMS / "orv_mpc.toml"


@pytest.fixture(scope="module")
def closed_loop():
    return run_closed_loop(orv_ocp.load(PROBLEM))


def test_closed_loop_tracks_within_10_percent(closed_loop):
    run = closed_loop
    peak = np.max(np.abs(run.force_ref))
    assert run.tracking_rmse < 0.10 * peak
    assert run.qp_failures == 0
    assert len(run.model.algebraics) == 1          # the chamber model: a DAE plant (IDAS)
    assert tuple(run.energy) == ENERGY_KEYS
    assert abs(balance_residual(run.energy)) <= 1e-6 * run.energy["supply"]
    # it follows the steps and the sine: late in the run the error is small
    late = run.t > 0.8
    assert np.max(np.abs(run.signals["force"][0][late] - run.force_ref[late])) < 0.1 * peak


def test_orv_mpc_runs_a_valve_sized_to_it_warning_free(closed_loop):
    # issue 12: the shipped MPC problem meters its valve (the 4 L/min G771) at 10 % of the port
    # width or more; no cavitation, no spool beyond its stroke or rate, no oversized warning
    assert closed_loop.sizing.metering_fraction >= 0.10
    # (the step-time warning says how fast this machine ran CasADi's step, nothing of the plant;
    # unit 2, closed while the load stretches it, is sucked below 0 gauge for a moment and the
    # model's F = P dV/dx pushes with 22 N, 5 % of the largest unit force: said, not a sizing matter)
    assert [w for w in closed_loop.warnings
            if not w.startswith(("the controller's step takes", "a unit pushes"))] == []
    assert closed_loop.tracking_rmse < 0.03 * np.max(np.abs(closed_loop.force_ref))


def test_one_sided_guidance_recruits_where_the_two_sided_pull_holds_the_spool_back(closed_loop):
    # the two-sided pull towards the partial unit's holding position resists the opening that
    # charges it: on the sized valve it tracked at 12.4 N (and cavitated) where the one-sided
    # guidance tracks at 4.3 N (measured, same weight)
    p = orv_ocp.load(PROBLEM)
    s = parse_mpc(p)
    two = dataclasses.replace(p, mpc=dataclasses.replace(s, rti=dataclasses.replace(s.rti, one_sided=False)))
    run = run_closed_loop(two)
    assert run.tracking_rmse > 2.0 * closed_loop.tracking_rmse


@pytest.fixture(scope="module")
def generated(tmp_path_factory, closed_loop):
    """The generated C of orv_mpc's step, built with the default flags."""
    mpc = MPC(orv_ocp.load(PROBLEM))
    s = mpc.settings
    x0, w0 = closed_loop.states[:, 0], np.zeros(s.rti.horizon * len(mpc.model.controls))
    return generate(mpc.step_function, {"x": x0, "ref": s.reference(mpc.horizon_times), "w": w0},
                    tmp_path_factory.mktemp("c"), model=mpc.model, sample_time=s.rti.sample_time)


def test_generated_c_matches_the_python_step(generated, closed_loop):
    problem = orv_ocp.load(PROBLEM)
    mpc = MPC(problem)
    s = mpc.settings
    assert len(mpc.model.algebraics) == 1          # the DAE step (chamber pressure as stage unknowns)
    w0 = np.zeros(s.rti.horizon * len(mpc.model.controls))
    paths = generated
    header = paths["h"].read_text()
    for i, v in enumerate(mpc.model.states):        # the header documents the vectors
        unit = f"{v.unit}, gauge" if v.dimension == "pressure" else v.unit
        assert f"x[{i}]  {v.name} [{unit}]" in header
    for name in ("ref [20]", "w [20]", "u [1]", "w_next [20]", "qp_ok [1]"):
        assert name in header, name
    # standalone: only the C library's headers, nothing of CasADi's
    includes = set(re.findall(r"#include\s*[<\"]([^>\"]+)[>\"]", paths["c"].read_text()))
    assert includes <= {"math.h", "string.h", "stdio.h", "stdlib.h", "stdarg.h", "mpc_step.h"}, includes
    needed = subprocess.run(["readelf", "-d", str(paths["library"])], capture_output=True, text=True).stdout
    libs = set(re.findall(r"Shared library: \[([^\]]+)\]", needed))
    assert libs <= {"libc.so.6", "libm.so.6"}, libs
    lib = ca.external("mpc_step", str(paths["library"]))
    example = json.loads(paths["example"].read_text())
    out = lib(*(example["inputs"][k] for k in ("x", "ref", "w")))
    for name, value in zip(("u", "w_next", "qp_ok"), out):
        np.testing.assert_allclose(np.array(value).ravel(), example["outputs"][name], rtol=1e-6, atol=1e-12)
    w = w0
    for k in (0, 250, 500, 900):      # states the closed loop met, moving references
        ref = s.reference(closed_loop.t[k] + mpc.horizon_times)
        c_out = lib(closed_loop.states[:, k], ref, w)
        py_out = mpc.step_function(closed_loop.states[:, k], ref, w)
        for c, p in zip(c_out, py_out):
            np.testing.assert_allclose(np.array(c), np.array(p), rtol=1e-6, atol=1e-12)
        w = np.array(py_out[1]).ravel()


def test_c_library_in_the_loop_tracks_as_the_virtual_machine(generated, closed_loop):
    """The built library as the controller: the same closed loop as CasADi's VM evaluation."""
    lib = ca.external("mpc_step", str(generated["library"]))
    run = run_closed_loop(orv_ocp.load(PROBLEM), step_function=lib)
    assert run.qp_failures == 0
    assert run.tracking_rmse <= closed_loop.tracking_rmse * (1 + 1e-6)
    np.testing.assert_allclose(run.controls, closed_loop.controls, rtol=1e-6, atol=1e-9)


@pytest.mark.slow      # (about a minute: it builds and compiles its own C step)
def test_the_c_step_returns_where_its_qp_ends_unconverged(tmp_path):
    # a new user's 2-unit MVS: at these inputs qrqp ends unconverged; CasADi's step takes its
    # iterate (within the bounds: qp_ok 1), while the C as CasADi writes it failed the whole
    # call ("Evaluation failed", no outputs). The generated qrqp now returns its iterate too
    raw = {"name": "mpc_mvs", "system": "mvs", "units": 2, "supply": {"pressure": "0.6 MPa"},
           "valve": {"preset": "moog_g771", "spool": "ideal"},
           "load": {"kind": "mass-spring", "mass": "1 kg", "stiffness": "50000 N/m",
                    "damping": "2000 N s/m"},
           "mpc": {"duration": "0.4 s", "reference": {
               "kind": "steps", "times": ["0 s", "0.1 s", "0.25 s"],
               "values": ["100 N", "200 N", "80 N"], "rise_time": "100 ms"}}}
    mpc = MPC(orv_ocp.from_dict(raw))
    inputs = json.loads((Path(__file__).parent / "data" / "mvs_step_qrqp_unconverged.json").read_text())
    paths = generate(mpc.step_function, inputs, tmp_path, model=mpc.model)
    assert "orv-ocp: the iterate, whatever its status" in paths["c"].read_text()
    c_out = ca.external("mpc_step", str(paths["library"]))(inputs["x"], inputs["ref"], inputs["w"])
    py_out = mpc.step_function(inputs["x"], inputs["ref"], inputs["w"])
    for c, p in zip(c_out, py_out):
        np.testing.assert_allclose(np.array(c), np.array(p), rtol=1e-6, atol=1e-9)
    assert float(py_out[2]) == 1.0


def test_flags_that_break_the_c_step_are_refused(tmp_path, monkeypatch):
    # the built library is checked against CasADi's step at example.json's inputs; one that
    # disagrees (fast flags gave qp_ok 0 where CasADi gives 1 on an air MVS, until air's flow got
    # its derivative at zero drop) is refused, and neither it nor its object stays
    from orv_ocp.mpc import codegen
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "air_mpc.toml").raw)
    raw["system"] = "mvs"
    mpc = MPC(orv_ocp.from_dict(raw, source=PROBLEMS / "air_mpc.toml"))
    x = mpc.initial_state()
    inputs = {"x": x, "ref": mpc.settings.reference(mpc.horizon_times), "w": np.zeros(20)}
    paths = generate(mpc.step_function, inputs, tmp_path / "fast", cflags="fast")
    example = json.loads(paths["example"].read_text())
    codegen._agrees(paths["library"], example, "fast")          # these flags agree now
    wrong = {**example, "outputs": {**example["outputs"], "qp_ok": [0.0]}}
    with pytest.raises(orv_ocp.ProblemError, match=r"the library built with --cflags fast .* disagrees "
                                                   r"with CasADi's step .* build it with --cflags default"):
        codegen._agrees(paths["library"], wrong, "fast")
    # (loaded to be checked, the library left the process's floating-point mode alone)
    assert b"set_fast_math" not in (tmp_path / "fast" / "libmpc_step.so").read_bytes()
    real = codegen._agrees
    monkeypatch.setattr(codegen, "_agrees", lambda lib, ex, flags: real(lib, wrong, flags))
    with pytest.raises(orv_ocp.ProblemError, match="disagrees"):
        generate(mpc.step_function, inputs, tmp_path / "refused", cflags="fast")
    assert not (tmp_path / "refused" / "libmpc_step.so").exists()
    assert not (tmp_path / "refused" / "mpc_step.o").exists()
    assert "CFLAGS ?= -O2 -fPIC" in (tmp_path / "refused" / "Makefile").read_text()


def test_a_nan_measurement_falls_back_in_c(generated):
    mpc = MPC(orv_ocp.load(PROBLEM))
    lib = ca.external("mpc_step", str(generated["library"]))
    x = mpc.initial_state()
    x[1] = np.nan
    u, w_next, ok = lib(x, np.full(20, 150.0), np.zeros(20))
    assert float(ok) == 0.0 and float(u) == 0.0
    # a non-finite spool holds too (its travel cut turned the NaN moves into the rate bound)
    x = mpc.initial_state()
    x[mpc.model.index("spool")] = np.nan
    for step in (lib, mpc.step_function):
        u, w_next, ok = step(x, np.full(20, 150.0), np.zeros(20))
        assert float(ok) == 0.0 and float(u) == 0.0


@pytest.mark.slow
def test_fast_flags_keep_the_step(tmp_path, closed_loop):
    """gcc with -funsafe-math-optimizations: the same controls within 1e-6, the NaN fallback kept."""
    mpc = MPC(orv_ocp.load(PROBLEM))
    s = mpc.settings
    w = np.zeros(s.rti.horizon)
    paths = generate(mpc.step_function, {"x": closed_loop.states[:, 0], "ref": s.reference(mpc.horizon_times),
                                         "w": w}, tmp_path, cflags="fast")
    assert "-funsafe-math-optimizations" in paths["makefile"].read_text()
    # compiled with the flags, linked without them: no crtfastmath.o, whose constructor would
    # turn on flush-to-zero in the loading process (hypothesis's float strategies then refuse)
    assert "$(CC) -shared mpc_step.o -o libmpc_step.so -lm" in paths["makefile"].read_text()
    assert b"set_fast_math" not in paths["library"].read_bytes()
    lib = ca.external("mpc_step", str(paths["library"]))
    for k in (0, 250, 500, 900):
        ref = s.reference(closed_loop.t[k] + mpc.horizon_times)
        c_out, py_out = lib(closed_loop.states[:, k], ref, w), mpc.step_function(closed_loop.states[:, k], ref, w)
        for c, p in zip(c_out, py_out):
            np.testing.assert_allclose(np.array(c), np.array(p), rtol=1e-6, atol=1e-9)
        w = np.array(py_out[1]).ravel()
    x = mpc.initial_state()
    x[1] = np.nan
    assert float(lib(x, np.full(20, 150.0), np.zeros(20))[2]) == 0.0


def test_radau_sensitivities_are_the_converged_steps_derivatives(closed_loop):
    """The MPC's Radau step (3 Newton iterations, LU, sensitivities by the implicit function
    theorem at the last iterate): the iterates of the unrolled step (QR) wherever it starts,
    and on the states the closed loop met the converged step (12 iterations) and its AD
    Jacobians."""
    model = orv_ocp.load(PROBLEM).model()
    S = model.state_scale
    step = radau_sensitivity_step(model, 1e-3, degree=2, newton=3)
    qr = radau_sensitivity_step(model, 1e-3, degree=2, newton=3, linear_solver="qr")
    guess = radau_stage_guess(model, 2)
    unrolled, converged = (radau_step(model, 1e-3, degree=2, newton=n) for n in (3, 12))
    xs, us = ca.MX.sym("x", len(S)), ca.MX.sym("u", 1)
    jac = ca.Function("step_jacobian", [xs, us], [ca.jacobian(converged(xs, us), xs),
                                                  ca.jacobian(converged(xs, us), us)])
    rest = rest_state(model, hold(model, 100.0))
    for s0, u in ((rest[0], 0.3), (0.0, 0.5), (0.003, 0.5), (0.0025, -0.5), (0.001, 0.2), (rest[0], 0.0)):
        x = rest.copy()
        x[0] = s0
        got = step(x, u, guess(x, u))
        assert np.max(np.abs(np.array(got[0]).ravel() - np.array(unrolled(x, u)).ravel()) / S) < 1e-12
        for a, b in zip(got, qr(x, u, guess(x, u))):       # LU and QR: one solution
            np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-9, atol=1e-12 * np.max(np.abs(np.array(b))))
    scaled = lambda M: np.array(M) * S[None] / S[:, None]      # dy_next/dy0
    for k in range(0, closed_loop.states.shape[1] - 1, 20):
        x, u = closed_loop.states[:, k], closed_loop.controls[:, k]
        x_next, A, B, _ = step(x, u, guess(x, u))
        A_ref, B_ref = jac(x, u)
        assert np.max(np.abs(np.array(x_next - converged(x, u)).ravel()) / S) < 1e-6
        assert np.max(np.abs(scaled(A) - scaled(A_ref))) < 1e-3 * np.max(np.abs(scaled(A_ref)))
        b, b_ref = np.array(B).ravel() / S, np.array(B_ref).ravel() / S
        assert np.max(np.abs(b - b_ref)) < 1e-3 * np.max(np.abs(b_ref))


def test_lu_solve_is_a_solve():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(6, 6)) + 6 * np.eye(6)
    A[0, 3] = A[4, 1] = 0.0
    B = rng.normal(size=(6, 2))
    a, b = ca.SX.sym("a", ca.Sparsity(ca.DM(A).sparsity())), ca.SX.sym("b", 6, 2)
    f = ca.Function("f", [a, b], [lu_solve(a, b)])
    np.testing.assert_allclose(np.array(f(A, B)), np.linalg.solve(A, B), rtol=1e-12, atol=1e-12)


def test_forward_condensing_equals_ad_condensing(closed_loop):
    """Sensitivities propagated forwards give the step of AD through the unrolled iterations
    (to the iterations' convergence), and the Cholesky path the qrqp step."""
    mpc = MPC(orv_ocp.load(PROBLEM))
    s = mpc.settings
    ad = build_rti_step(mpc.model, dataclasses.replace(s.rti, condensing="ad", qp="qrqp"))
    w = np.zeros(s.rti.horizon)
    for k in (0, 100, 250, 500, 900):
        ref = s.reference(closed_loop.t[k] + mpc.horizon_times)
        new, old = mpc.step_function(closed_loop.states[:, k], ref, w), ad(closed_loop.states[:, k], ref, w)
        assert np.max(np.abs(np.array(new[1]) - np.array(old[1]))) < 1e-3 * 0.5
        w = np.array(new[1]).ravel()


def test_the_qp_fallback_when_a_bound_binds():
    """Where the unconstrained Gauss-Newton step leaves the rate or the stroke bounds, the
    Cholesky path hands over to qrqp: the same step as qrqp alone, on the bound."""
    # a spool rate of 0.2 m/s: from rest at a 400 N reference the unconstrained step asks for
    # 0.4 m/s (the 4 L/min valve's own 0.5 m/s never binds from these states)
    raw = copy.deepcopy(orv_ocp.load(PROBLEM).raw)
    raw["valve"]["max_spool_rate"] = "0.2 m/s"
    mpc = MPC(orv_ocp.from_dict(raw, source=PROBLEM))
    s = mpc.settings.rti
    qrqp = build_rti_step(mpc.model, dataclasses.replace(s, qp="qrqp"))
    x = mpc.initial_state()
    top = mpc.model.valve.travel[1]
    for s0, w0, bound in ((x[0], 0.2, "rate"), (top - 0.002, 0.2, "stroke")):
        x[0] = s0
        args = (x, np.full(20, 400.0), np.full(20, w0))
        got, want = mpc.step_function(*args), qrqp(*args)
        for a, b in zip(got, want):
            np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-9, atol=1e-12)
        u = np.array(got[1]).ravel()
        if bound == "rate":
            assert np.any(np.isclose(u, 0.2, atol=1e-9))
        else:
            assert np.max(x[0] + 1e-3 * np.cumsum(np.r_[float(got[0]), u[:-1]])) == pytest.approx(top, abs=1e-9)


def _seed(raw):
    raw = copy.deepcopy(raw)
    raw["valve"].update(model="seed", crossflow=False)
    return orv_ocp.from_dict(raw, source=PROBLEM)


def _one_sample(model, h, x, u):
    us = ca.SX.sym("u", len(model.controls))
    F = bundle_integrator(model, "plant", h, lambda x, t: us, us, rtol=1e-10, atol=1e-12,
                          quadratures=False)
    return run_integrator(model, F, x, np.atleast_2d(u).T, np.atleast_1d(u))["x"][:, -1]


@pytest.mark.parametrize("valve", ["chamber", "seed"])
def test_radau_step_agrees_with_the_stiff_integrator(valve):
    problem = orv_ocp.load(PROBLEM)
    if valve == "seed":
        problem = _seed(problem.raw)
    model = problem.model()
    assert len(model.algebraics) == (1 if valve == "chamber" else 0)
    h, ps = 1e-3, model.supply_pressure
    fine = radau_step(model, h, degree=2, substeps=8, newton=12)
    coarse = radau_step(model, h, degree=2, newton=3)     # the MPC's prediction step
    rest = rest_state(model, hold(model, 100.0))
    # moving spools, opening and closing, one and both units, and a held spool
    for s0, u in ((rest[0], 0.3), (0.0, 0.5), (0.003, 0.5), (0.0025, -0.5), (0.001, 0.2),
                  (rest[0], 0.0)):
        x = rest.copy()
        x[0] = s0
        ref = _one_sample(model, h, x, u)
        got = np.array(fine(x, u)).ravel()
        assert np.max(np.abs(got[1:3] - ref[1:3])) < 1e-3 * ps, (s0, u, got, ref)
        assert got[0] == pytest.approx(ref[0], abs=1e-9)
        assert got[3] == pytest.approx(ref[3], abs=1e-6)
        if u == 0.0:
            got = np.array(coarse(x, u)).ravel()
            assert np.max(np.abs(got[1:3] - ref[1:3])) < 1e-4 * ps


def test_radau_step_without_algebraics_is_the_ode_step():
    """With nz = 0 the DAE step is, to round-off, the ODE-only Radau IIA step it replaced."""
    model = _seed(orv_ocp.load(PROBLEM).raw).model()
    nx, degree, h = len(model.states), 2, 1e-3
    tau = np.array(ca.collocation_points(degree, "radau"))
    C, D, _ = (np.array(m) for m in ca.collocation_coeff(tau))
    S, u = ca.DM(model.state_scale), ca.SX.sym("u", 1)
    z0, Z = ca.SX.sym("z0", nx), ca.SX.sym("Z", nx * degree)
    zs = [z0] + [Z[j * nx:(j + 1) * nx] for j in range(degree)]
    res = ca.vertcat(*[sum(C[r, j] * zs[r] for r in range(degree + 1))
                       - h * model.ode(S * zs[j + 1], ca.DM(0, 1), u) / S for j in range(degree)])
    G = ca.Function("stages", [Z, z0, u], [res, ca.jacobian(res, Z)])
    xm, um = ca.MX.sym("x", nx), ca.MX.sym("u", 1)
    z = xm / S
    stages = ca.repmat(z, degree, 1)
    for _ in range(3):
        r, J = G(stages, z, um)
        stages = stages - ca.solve(J, r, "qr")
    zs = [z] + [stages[j * nx:(j + 1) * nx] for j in range(degree)]
    old = ca.Function("old", [xm, um], [S * sum(float(D.ravel()[r]) * zs[r] for r in range(degree + 1))])
    new = radau_step(model, h, degree=degree, newton=3)
    x = rest_state(model, hold(model, 100.0))
    for s0, u0 in ((x[0], 0.3), (0.0, 0.5), (0.003, -0.5)):
        x[0] = s0
        np.testing.assert_allclose(np.array(new(x, u0)), np.array(old(x, u0)), rtol=1e-13, atol=1e-12)


def test_plant_step_books_close_over_a_sample():
    model = orv_ocp.load(PROBLEM).model()
    step = plant_step(model, 1e-3)
    x, q = step(rest_state(model, hold(model, 100.0)), [0.4])
    assert x.shape == (len(model.states),) and q.shape == (len(ENERGY_KEYS),)
    books = dict(zip(ENERGY_KEYS, q))
    assert books["supply"] > 0 and abs(balance_residual(books)) <= 1e-6 * books["supply"]


def test_a_failed_qp_step_holds_the_spool():
    mpc = MPC(orv_ocp.load(PROBLEM))
    x = mpc.initial_state()
    x[1] = np.nan                       # a broken pressure measurement
    u, ok = mpc.step(x, 0.3)
    assert not ok and np.all(u == 0.0)  # ideal spool: zero velocity holds it
    u, ok = mpc.step(mpc.initial_state(), 0.3)   # and the next good sample recovers
    assert ok and np.all(np.isfinite(u))


def test_a_qp_step_beyond_its_bounds_is_clipped_and_reported():
    # a user's 1 N force scale with no rate weight: the Gauss-Newton Hessian is so stiff that
    # qrqp stops at its iteration limit beyond the bounds (the spool reached 10.3 mm of a 4 mm
    # stroke at 2.1 m/s of 0.5, reported as success); now the applied spool stays in its travel
    # and rate, and the run is failed, naming the clipped steps
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_mpc.toml").raw)
    raw["mpc"] = {"duration": "0.3 s", "rate_weight": 0, "force_scale": "1 N", "reference": {
        "kind": "steps", "times": ["0 s", "0.1 s"], "values": ["60 N", "220 N"], "rise_time": "0 s"}}
    problem = orv_ocp.from_dict(raw, source=PROBLEM)
    run = run_closed_loop(problem)
    low, high = run.model.valve.travel
    spool = run.states[run.model.index("spool")]
    assert low - 1e-12 <= spool.min() and spool.max() <= high + 1e-12
    assert np.max(np.abs(run.controls)) <= problem.valve.max_spool_rate * (1 + 1e-12)
    assert not any("beyond its stroke" in w or "faster than" in w for w in run.warnings)
    assert run.qp_failures > 0 and not run.success
    assert "the QP's step went beyond its bounds (qrqp at its iteration limit): clipped" in run.status


def test_a_loop_that_misses_its_reference_is_warned_about():
    # every QP solved, yet on this 50 ms step the RTI leaves unit 2 unrecruited: 67 N rms of a
    # 220 N peak; the shipped orv_mpc (2 %) is warning-free (test above)
    raw = copy.deepcopy(orv_ocp.load(PROBLEM).raw)
    raw["mpc"] = {"duration": "0.3 s", "reference": {
        "kind": "steps", "times": ["0 s", "0.1 s"], "values": ["60 N", "220 N"], "rise_time": "50 ms"}}
    run = run_closed_loop(orv_ocp.from_dict(raw, source=PROBLEM))
    assert run.success and run.tracking_rmse > 0.05 * 220.0
    [miss] = [w for w in run.warnings if w.startswith("the closed loop misses its reference")]
    assert f"by {run.tracking_rmse:.3g} N rms" in miss and "of its 220 N peak" in miss


def test_a_step_slower_than_its_sample_is_warned_about():
    # the 2-unit MVS's RTI step in CasADi's virtual machine takes over a millisecond: at a
    # 0.2 ms sample it cannot keep up, and the run says so; the same run at 1 ms sampling here
    # takes about 1.4 ms too, so only the clearly too short sample is asserted
    raw = copy.deepcopy(orv_ocp.load(PROBLEM).raw)
    raw["system"] = "mvs"
    raw["valve"].pop("crossflow", None)
    raw["mpc"] = {"duration": "20 ms", "sample_time": "0.1 ms", "reference": {
        "kind": "sine", "mean": "150 N", "amplitude": "50 N", "frequency": "2 Hz"}}
    run = run_closed_loop(orv_ocp.from_dict(raw, source=PROBLEM))
    assert np.median(run.step_times) > 0.1e-3
    [slow] = [w for w in run.warnings if w.startswith("the controller's step takes")]
    assert "longer than its 0.1 ms sample: not real-time as run" in slow and "codegen" in slow


def test_plant_mismatch_and_noise(tmp_path):
    raw = copy.deepcopy(orv_ocp.load(PROBLEM).raw)
    raw["mpc"].update(noise_pressure="2 kPa",
                      plant={"supply.pressure": "0.59 MPa", "load.stiffness": "55000 N/m"})
    problem = orv_ocp.from_dict(raw, source=PROBLEM)
    run = run_closed_loop(problem)
    assert run.model.supply_pressure == pytest.approx(0.59e6)
    assert run.model.load.stiffness == pytest.approx(55000.0)
    assert run.tracking_rmse < 0.15 * 200.0
    # the result says which plant ran, beside the controller's parameters
    doc = json.loads(json.dumps(run.to_json()))
    assert doc["plant"]["mismatch"] == {"supply.pressure": "0.59 MPa", "load.stiffness": "55000 N/m"}
    assert doc["plant"]["parameters"]["supply_pressure"][0] == pytest.approx(0.59e6)
    assert doc["parameters"]["supply"]["pressure"] == pytest.approx(0.6e6)


def test_ipopt_path_runs_the_same_task():
    raw = copy.deepcopy(orv_ocp.load(PROBLEM).raw)
    raw["mpc"].update(duration="0.3 s")
    problem = orv_ocp.from_dict(raw, source=PROBLEM)
    run = run_closed_loop(problem, solver="ipopt")
    assert run.solver == "ipopt" and run.qp_failures == 0
    assert run.tracking_rmse < 0.2 * 200.0
    assert np.all(np.isfinite(run.controls))


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "orv_ocp.cli", *args], capture_output=True,
                          text=True, cwd=cwd, env={**os.environ, "MPLBACKEND": "Agg"})


def test_mpc_and_codegen_commands(tmp_path):
    raw = (PROBLEM.read_text().replace('duration = "1.2 s"', 'duration = "0.3 s"')
           .replace('path = "orv_mpc_reference.csv"', f'path = "{PROBLEMS / "orv_mpc_reference.csv"}"'))
    path = tmp_path / "p.toml"
    path.write_text(raw)
    proc = _cli("mpc", str(path), "--out", str(tmp_path / "mpc"))
    assert proc.returncode == 0, proc.stderr[-1000:]
    doc = json.loads((tmp_path / "mpc" / "result.json").read_text())
    for key in ("t", "force", "force_ref", "spool", "pressure", "energy", "mpc"):
        assert key in doc
    assert set(doc["mpc"]["step_time_s"]) == {"median", "p95", "max"} and doc["mpc"]["solver"] == "rti"
    assert (tmp_path / "mpc" / "mpc_tracking.png").exists() and (tmp_path / "mpc" / "mpc_step_time.png").exists()
    proc = _cli("codegen", str(path), "--out", str(tmp_path / "c"))
    assert proc.returncode == 0, proc.stderr[-1000:]
    for name in ("mpc_step.c", "mpc_step.h", "main.c", "Makefile", "libmpc_step.so", "example.json"):
        assert (tmp_path / "c" / name).exists(), name
    header = (tmp_path / "c" / "mpc_step.h").read_text()    # (an absolute sensor is 1 bar off)
    assert "pressure_1 [Pa, gauge]" in header and "pressures are gauge: absolute minus the atmosphere" in header
    make = subprocess.run(["make", "-s", "main"], cwd=tmp_path / "c", capture_output=True, text=True)
    assert make.returncode == 0, make.stderr
    demo = subprocess.run(["./main"], cwd=tmp_path / "c", capture_output=True, text=True)
    example = json.loads((tmp_path / "c" / "example.json").read_text())
    first = float(re.search(r"step 0: u = (\S+)", demo.stdout).group(1))
    assert first == pytest.approx(example["outputs"]["u"][0], rel=1e-6)


@pytest.mark.slow  # (CI time: 30 to 63 s on a slow machine)
def test_codegen_leaves_no_earlier_build_beside_new_sources(tmp_path, monkeypatch):
    # a --no-compile run (or a failed build) into a folder of an earlier build kept its
    # libmpc_step.so: another problem's controller beside these sources
    raw = (PROBLEM.read_text().replace('duration = "1.2 s"', 'duration = "0.3 s"')
           .replace('path = "orv_mpc_reference.csv"', f'path = "{PROBLEMS / "orv_mpc_reference.csv"}"'))
    path = tmp_path / "p.toml"
    path.write_text(raw)
    out = tmp_path / "c"
    assert _cli("codegen", str(path), "--out", str(out)).returncode == 0
    assert (out / "libmpc_step.so").exists() and (out / "mpc_step.o").exists()
    proc = _cli("codegen", str(path), "--out", str(out), "--no-compile")
    assert proc.returncode == 0 and (out / "mpc_step.c").exists()
    assert not (out / "libmpc_step.so").exists() and not (out / "mpc_step.o").exists()
    # a compiler that fails: exit 1, one line naming the command, no library
    assert _cli("codegen", str(path), "--out", str(out)).returncode == 0
    monkeypatch.setenv("CC", "/bin/false")
    proc = _cli("codegen", str(path), "--out", str(out))
    assert proc.returncode == 1 and not (out / "libmpc_step.so").exists()
    line = proc.stderr.strip().splitlines()[-1]
    assert line.startswith("orv-ocp: the C compiler failed (exit 1): /bin/false") and "Traceback" not in proc.stderr


def test_bad_mpc_input_exit_2(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text(PROBLEM.read_text().replace("horizon = 20", "horizon = 0").replace(
        'path = "orv_mpc_reference.csv"', f'path = "{PROBLEMS / "orv_mpc_reference.csv"}"'))
    proc = _cli("mpc", str(path), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "[mpc] horizon must be at least 1" in proc.stderr


def test_a_one_sample_horizon_and_a_zero_reference_run():
    # horizon = 1 is allowed: the step's plan has nothing to shift (it failed to build); a
    # zero reference is no peak: a miss is measured against 1 N (a 0.03 N miss was "3e+12 %")
    raw = copy.deepcopy(orv_ocp.load(PROBLEM).raw)
    raw["mpc"] = {"duration": "50 ms", "reference": {
        "kind": "steps", "times": ["0 s"], "values": ["0 N"]}}
    run = run_closed_loop(orv_ocp.from_dict(raw, source=PROBLEM))
    misses = [w for w in run.warnings if w.startswith("the closed loop misses")]
    assert run.success and all("of its 1 N peak" in w for w in misses)
    raw["mpc"].update(horizon=1)
    run = run_closed_loop(orv_ocp.from_dict(raw, source=PROBLEM))
    assert run.success and len(run.step_times) == 50


@pytest.mark.parametrize("edit, message", [
    ({"seed": -1}, r"\[mpc\] seed must be at least 0 \(got -1\)"),
    ({"duration": "0.5 ms"}, r"\[mpc\] duration = 0.0005 s must be a whole number \(at least 1\) of "
                             r"sample_time = 0.001 s \(got 0.5 samples\)"),
    ({"duration": "2.5 ms"}, r"got 2.5 samples"),
    ({"reference": {"kind": "sine", "mean": "300 N", "amplitude": "100 N", "frequency": "1 Hz"}},
     r"\[mpc\] reference rises above the bundle's static reach of [0-9.]+ N .* from t = "),
    ({"plant": {"system": "mvs"}}, r"\[mpc.plant\] system = 'mvs': the plant must keep the system, "
                                   r"units, spool and load kind"),
    ({"plant": {"mpc.duration": "1 s"}}, r"\[mpc.plant\] mpc.duration = '1 s': the plant takes the "
                                          r"physical problem's keys only"),
])
def test_mpc_input_the_run_cannot_honour_is_refused(edit, message):
    raw = copy.deepcopy(orv_ocp.load(PROBLEM).raw)
    raw["mpc"].update(edit)
    with pytest.raises(orv_ocp.ProblemError, match=message):
        run_closed_loop(orv_ocp.from_dict(raw, source=PROBLEM))


def test_mvs_closed_loop_tracks():
    raw = copy.deepcopy(orv_ocp.load(PROBLEM).raw)
    raw["system"] = "mvs"
    run = run_closed_loop(orv_ocp.from_dict(raw, source=PROBLEM))
    assert run.model.control_names == ("spool_rate_1", "spool_rate_2")
    assert run.tracking_rmse < 0.10 * 200.0 and run.qp_failures == 0
    assert run.energy["crossflow"] == 0.0


def test_a_plant_of_another_system_is_refused_even_with_the_same_states():
    # a 1-unit ORV and a 1-unit MVS have the same states: the count let the plant change system
    raw = copy.deepcopy(orv_ocp.load(PROBLEM).raw)
    raw["units"] = 1
    raw["mpc"].update(duration="5 ms", plant={"system": "mvs"}, reference={
        "kind": "sine", "mean": "80 N", "amplitude": "20 N", "frequency": "1 Hz"})
    raw["valve"].pop("crossflow", None)
    with pytest.raises(orv_ocp.ProblemError, match=r"\[mpc.plant\] system = 'mvs': the plant must "
                                                   r"keep the system, units, spool and load kind"):
        run_closed_loop(orv_ocp.from_dict(raw, source=PROBLEM))


def test_a_step_function_of_another_horizon_is_refused():
    raw = copy.deepcopy(orv_ocp.load(PROBLEM).raw)
    raw["mpc"]["horizon"] = 5
    step = MPC(orv_ocp.load(PROBLEM)).step_function             # horizon 20
    with pytest.raises(ValueError, match=r"step_function must take \(x, ref, w\) of sizes \(5, 5, 5\) .* "
                                         r"\(got \(5, 20, 20\) and \(1, 20, 1\)"):
        run_closed_loop(orv_ocp.from_dict(raw, source=PROBLEM), step_function=step)


def test_a_reference_the_valve_cannot_feed_is_said_by_mpc_as_by_solve():
    # a 1 L/min valve asked to follow a fast step: the flow check warns, as orv-ocp solve does
    raw = copy.deepcopy(orv_ocp.load(PROBLEM).raw)
    raw["valve"].pop("preset", None)
    raw["valve"].update(rated_flow="1 L/min", rated_pressure_drop="70 bar", port_width="2 mm")
    raw["mpc"] = {"duration": "20 ms", "reference": {
        "kind": "steps", "times": ["0 s", "5 ms"], "values": ["60 N", "200 N"], "rise_time": "5 ms"}}
    run = run_closed_loop(orv_ocp.from_dict(raw, source=PROBLEM))
    assert any(w.startswith("the reference asks for more flow than the valve passes") for w in run.warnings)
    # the shipped orv_mpc asks for no more than its valve passes
    assert not [w for w in run_closed_loop(orv_ocp.load(PROBLEM)).warnings if "more flow" in w]


def test_mpc_step_names_a_wrong_state_or_time():
    mpc = MPC(orv_ocp.load(PROBLEM), solver="rti")
    x0 = mpc.initial_state()
    with pytest.raises(ValueError, match=r"x must have shape \(\d+,\) \(the states spool, "):
        mpc.step(x0[:-1], 0.0)
    with pytest.raises(ValueError, match=r"t must be a time in seconds, a number \(got '0'\)"):
        mpc.step(x0, "0")
    u, ok = mpc.step(list(x0), 0)          # (a list and an int are fine)
    assert ok and np.all(np.isfinite(u))


def test_a_plant_key_into_a_fam_array_is_named_once():
    raw = copy.deepcopy(orv_ocp.load(PROBLEM).raw)
    raw["fam"] = [{"radius": "4.76 mm"}, {"radius": "4.76 mm"}]
    raw["mpc"]["plant"] = {"fam.radius": "4.9 mm"}
    with pytest.raises(orv_ocp.ProblemError) as err:
        orv_ocp.from_dict(raw, source=PROBLEM)
    assert str(err.value) == "[mpc.plant] fam.radius: fam is not a table in the problem"
