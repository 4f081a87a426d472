"""The transcription on problems with known solutions: measured orders against theory."""

import casadi as ca
import numpy as np
import pytest

from orv_ocp import ProblemError
from orv_ocp.compiled import FunctionCompiler, c_compiler
from orv_ocp.transcription import DirectCollocation, OptimalControlProblem

x, u, r = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("r")
z, none = ca.SX.sym("z"), ca.SX.sym("none", 0)
T = 2.0


def _ocp(ode, lagrange=0 * x, u_bounds=(0.0, 0.0), alg=None):
    """An ODE OCP, or with ``alg`` a DAE one with one algebraic variable z."""
    zz = none if alg is None else z
    extra = {} if alg is None else dict(
        alg=ca.Function("g", [x, zz, u], [alg]), alg_scale=np.ones(1), z_scale=np.ones(1),
        z_lb=np.array([-10.0]), z_ub=np.array([10.0]))
    return OptimalControlProblem(
        ode=ca.Function("f", [x, zz, u], [ode]),
        lagrange=ca.Function("L", [x, zz, u, r], [lagrange]),
        horizon=T, x_scale=np.ones(1), u_scale=np.ones(1), x_lb=np.array([-10.0]),
        x_ub=np.array([10.0]), u_lb=np.array([u_bounds[0]]), u_ub=np.array([u_bounds[1]]),
        **extra)


def _solve(ocp, method, x0=1.0):
    nlp = method.transcribe(ocp)
    N, d = nlp.layout.intervals, nlp.layout.degree
    solver = ca.nlpsol("s", "ipopt", nlp.nlp, {"print_time": False, "ipopt": {
        "print_level": 0, "sb": "yes", "tol": 1e-14}})
    p = nlp.parameters([x0], [0.0], np.zeros((1, N, d)), np.zeros((1, N)))
    sol = solver(x0=0.5 * np.ones(nlp.layout.size), p=p, lbx=nlp.lbw, ubx=nlp.ubw,
                 lbg=nlp.lbg, ubg=nlp.ubg)
    return nlp, sol


@pytest.mark.parametrize("scheme, degree, order", [
    ("radau", 1, 1), ("radau", 2, 3), ("radau", 3, 5),
    ("legendre", 1, 2), ("legendre", 2, 4), ("legendre", 3, 6)])
def test_convergence_order_at_the_grid_points(scheme, degree, order):
    # x' = -x^3, x(0) = 1: x(T) = 1 / sqrt(1 + 2 T). Theory: Radau IIA 2d-1, Gauss 2d.
    ocp = _ocp(-x**3 + u)
    errors = []
    for N in (4, 8, 16):
        nlp, sol = _solve(ocp, DirectCollocation(intervals=N, degree=degree, scheme=scheme))
        X, *_ = nlp.unpack(np.array(sol["x"]))
        errors.append(abs(X[0, -1] - 1 / np.sqrt(1 + 2 * T)))
    measured = np.log2(errors[-2] / errors[-1])
    assert measured == pytest.approx(order, abs=0.25), (errors, measured)


@pytest.mark.parametrize("scheme, degree, order", [
    ("radau", 2, 3), ("radau", 3, 5), ("legendre", 2, 4), ("legendre", 3, 6)])
def test_dae_convergence_order_of_the_differential_state(scheme, degree, order):
    # x' = -z, 0 = x^3 - z (index 1): the same x(T) = 1 / sqrt(1 + 2 T); z lives at the
    # collocation points only, and the differential state keeps the method's order
    ocp = _ocp(-z + u, alg=x**3 - z)
    errors = []
    for N in (4, 8, 16):
        nlp, sol = _solve(ocp, DirectCollocation(intervals=N, degree=degree, scheme=scheme))
        X, _, Xc, Zc = nlp.unpack(np.array(sol["x"]))
        assert np.allclose(Zc, Xc**3, atol=1e-10)         # the algebraic equation holds
        errors.append(abs(X[0, -1] - 1 / np.sqrt(1 + 2 * T)))
    measured = np.log2(errors[-2] / errors[-1])
    assert measured == pytest.approx(order, abs=0.25), (errors, measured)


def test_lq_optimum_converges_to_the_riccati_solution():
    # min int (x^2 + u^2) dt, x' = u, x(0) = 1, free end: J* = tanh(T)
    ocp = _ocp(u, x**2 + u**2, (-10.0, 10.0))
    gaps = []
    for N in (20, 40, 80):
        _, sol = _solve(ocp, DirectCollocation(intervals=N, degree=3))
        gaps.append(float(sol["f"]) - np.tanh(T))
    assert all(g > 0 for g in gaps)            # piecewise-constant controls cost a little
    assert gaps[-1] < 1e-4 and gaps[0] / gaps[-1] > 10   # and that cost vanishes with h


def test_user_grid_matches_uniform_where_it_is_uniform_and_checks_its_shape():
    ocp = _ocp(-x**3 + u)
    grid = np.linspace(0, T, 9) ** 1.0
    a, sa = _solve(ocp, DirectCollocation(intervals=8, degree=3, grid=grid))
    b, sb = _solve(ocp, DirectCollocation(intervals=8, degree=3))
    np.testing.assert_allclose(np.array(sa["x"]), np.array(sb["x"]), atol=1e-10)
    fine_end = np.concatenate([np.linspace(0, 1.0, 3), np.linspace(1.25, T, 6)])
    c, sc = _solve(ocp, DirectCollocation(intervals=8, degree=3, grid=fine_end))
    assert np.allclose(c.t_grid, fine_end)
    with pytest.raises(ProblemError, match="grid must be 9 increasing times"):
        DirectCollocation(intervals=8, grid=grid[::-1]).transcribe(ocp)
    for bad in (dict(degree=0), dict(degree=10), dict(scheme="euler"), dict(intervals=0)):
        with pytest.raises(ProblemError):
            DirectCollocation(**bad)


def test_held_intervals_keep_the_previous_control():
    # min int (x^2 + u^2) dt, x' = u: holding every second interval's control removes
    # freedom (the optimum costs more) and the held controls equal their predecessors
    ocp = _ocp(u, x**2 + u**2, (-10.0, 10.0))
    hold = np.arange(20) % 2 == 1
    free_nlp, free = _solve(ocp, DirectCollocation(intervals=20, degree=3))
    held_nlp, held = _solve(ocp, DirectCollocation(intervals=20, degree=3, hold=hold))
    U = held_nlp.unpack(np.array(held["x"]).ravel())[1][0]
    assert np.allclose(U[1::2], U[0::2], atol=1e-10) and not np.allclose(U[1:], U[:-1], atol=1e-3)
    assert float(held["f"]) > float(free["f"]) + 1e-9
    assert held_nlp.nlp["g"].numel() == free_nlp.nlp["g"].numel() + 10
    for bad in ([True] + [False] * 19, [False] * 19):
        with pytest.raises(ProblemError, match="hold must be 20 flags"):
            DirectCollocation(intervals=20, hold=bad)


def _band_ocp(penalty):
    # x' = u, |u| <= 1, min int u^2 dt, subject to |x - 0.5| <= 0.1 at every grid point after 0
    return OptimalControlProblem(
        ode=ca.Function("f", [x, none, u], [u]), lagrange=ca.Function("L", [x, none, u, r], [u**2]),
        horizon=T, x_scale=np.ones(1), u_scale=np.ones(1), x_lb=np.array([-10.0]),
        x_ub=np.array([10.0]), u_lb=-np.ones(1), u_ub=np.ones(1),
        path=ca.Function("h", [x, u, r], [x - 0.5]), path_lb=np.array([-0.1]),
        path_ub=np.array([0.1]), path_penalty=penalty)


def test_an_elastic_path_is_exact_where_it_holds_and_least_violating_where_it_cannot():
    method = DirectCollocation(intervals=10, degree=3)          # h = 0.2
    hard_nlp, hard = _solve(_band_ocp(0.0), method, x0=0.45)
    soft_nlp, soft = _solve(_band_ocp(100.0), method, x0=0.45)
    # (IPOPT relaxes the slacks' bounds by 1e-8, so the penalty may read -1e-6)
    assert np.isclose(float(soft["f"]), float(hard["f"]), atol=1e-5)
    assert np.max(soft_nlp.layout.slacks(np.array(soft["x"]).ravel())) < 1e-7
    # from x0 = 0: x(0.2) <= 0.2 misses the band's 0.4 by 0.2 at the first grid point (and
    # nowhere else: x(0.4) can be 0.4)
    nlp, sol = _solve(_band_ocp(100.0), method, x0=0.0)
    S = nlp.layout.slacks(np.array(sol["x"]).ravel())[0]
    assert np.isclose(S[0], 0.2, atol=1e-6) and np.all(S[1:] < 1e-6)


def test_pack_and_unpack_are_inverse():
    nlp = DirectCollocation(intervals=5, degree=3).transcribe(_ocp(-x + u))
    rng = np.random.default_rng(0)
    w = rng.normal(size=nlp.layout.size)
    assert np.allclose(nlp.pack(*nlp.unpack(w)), w)
    dae = DirectCollocation(intervals=5, degree=2).transcribe(_ocp(-z + u, alg=x - z))
    w = rng.normal(size=dae.layout.size)
    assert dae.layout.size == 5 * (1 * 3 + 1 + 1 * 2) + 1 and np.allclose(dae.pack(*dae.unpack(w)), w)


@pytest.mark.parametrize("scheme,compiled", [
    ("radau", False), ("legendre", False),
    pytest.param("radau", True, marks=pytest.mark.skipif(c_compiler() is None, reason="no C compiler"))])
def test_structured_derivatives_equal_ad_of_the_whole_nlp(scheme, compiled, tmp_path):
    _check_structured_derivatives(scheme, compiled, tmp_path, elastic=False)


def test_structured_derivatives_with_an_elastic_path_equal_ad_of_the_whole_nlp(tmp_path):
    _check_structured_derivatives("radau", False, tmp_path, elastic=True)


def _check_structured_derivatives(scheme, compiled, tmp_path, elastic):
    # two states, an algebraic variable, two controls, a rate term, a path and a terminal
    # constraint: every kind of piece and every overlap (shared grid states, previous
    # controls, parameter u_prev)
    xs, us, zs = ca.SX.sym("x", 2), ca.SX.sym("u", 2), ca.SX.sym("z", 1)
    ocp = OptimalControlProblem(
        ode=ca.Function("f", [xs, zs, us], [ca.vertcat(xs[1] * us[0] + zs, -ca.sin(xs[0]) + us[1] ** 2)]),
        lagrange=ca.Function("L", [xs, zs, us, r], [(xs[0] * xs[1] - r) ** 2 + us[0] * us[1] * zs]),
        alg=ca.Function("g", [xs, zs, us], [zs**3 + zs - xs[0] * us[1]]), alg_scale=np.array([2.0]),
        z_scale=np.array([0.5]), z_lb=-np.ones(1), z_ub=np.ones(1),
        horizon=T, x_scale=np.array([2.0, 0.5]), u_scale=np.array([3.0, 1.0]),
        x_lb=-10 * np.ones(2), x_ub=10 * np.ones(2), u_lb=-np.ones(2), u_ub=np.ones(2),
        rate_weight=0.3,
        path=ca.Function("h", [xs, us, r], [ca.vertcat(xs[0] ** 2 * us[1] - r, ca.exp(xs[1]))]),
        path_lb=-np.ones(2), path_ub=np.ones(2), path_penalty=50.0 if elastic else 0.0,
        terminal=ca.Function("e", [xs], [ca.vertcat(xs[0] * xs[1], xs[1] ** 3)]),
        terminal_lb=np.zeros(2), terminal_ub=np.zeros(2))
    # intervals 2 and 4 hold the previous control (the hold piece's rows come last)
    nlp = DirectCollocation(intervals=5, degree=3, scheme=scheme,
                            hold=[False, False, True, False, True]).transcribe(ocp)
    D = nlp.derivatives(FunctionCompiler(tmp_path) if compiled else None)
    w, p, f, g = (nlp.nlp[k] for k in ("x", "p", "f", "g"))
    lam_f, lam_g = ca.MX.sym("lf"), ca.MX.sym("lg", g.numel())
    reference = ca.Function("ref", [w, p, lam_f, lam_g], [
        ca.gradient(f, w), ca.jacobian(g, w),
        ca.triu(ca.hessian(lam_f * f + ca.dot(lam_g, g), w)[0])])
    rng = np.random.default_rng(1)
    args = (rng.standard_normal(w.numel()), rng.standard_normal(p.numel()), 0.7,
            rng.standard_normal(g.numel()))
    grad, jac, hess = (ca.DM(v) for v in reference(*args))
    f_ref, g_ref = ca.Function("fg", [w, p], [f, g])(*args[:2])
    f_val, g_val = D.nlp(*args[:2])
    assert np.isclose(float(f_val), float(f_ref), rtol=1e-12) and float(f_ref) != 0
    assert np.allclose(np.array(g_val), np.array(g_ref), rtol=1e-12, atol=1e-12)
    assert np.isclose(float(D.grad_f(*args[:2])[0]), float(f_ref), rtol=1e-12)
    assert np.allclose(np.array(D.jac_g(*args[:2])[0]), np.array(g_ref), rtol=1e-12, atol=1e-12)
    assert np.allclose(np.array(D.grad_f(*args[:2])[1]), np.array(grad), rtol=1e-12, atol=1e-12)
    assert np.allclose(np.array(D.jac_g(*args[:2])[1]), np.array(jac), rtol=1e-12, atol=1e-12)
    assert np.allclose(np.array(D.hess_lag(*args)), np.array(hess), rtol=1e-12, atol=1e-12)
    assert D.hess_lag.sparsity_out(0).is_triu()


def test_the_worst_violation_is_found_where_the_trajectory_breaks_the_constraint():
    # x' = -z + u, 0 = x - z, |x| <= 0.1 at every grid point (hard), the control of interval 6
    # held (and, in a second OCP, x(T) = 0.2 instead of the band): trajectories constant on
    # each interval (x' = 0 there), each breaking one constraint
    def nlp_of(**extra):
        ocp = OptimalControlProblem(
            ode=ca.Function("f", [x, z, u], [-z + u]), lagrange=ca.Function("L", [x, z, u, r], [u**2]),
            horizon=T, x_scale=np.ones(1), u_scale=np.ones(1), x_lb=np.array([-10.0]),
            x_ub=np.array([10.0]), u_lb=-np.full(1, 10.0), u_ub=np.full(1, 10.0),
            alg=ca.Function("g", [x, z, u], [x - z]), alg_scale=np.ones(1), z_scale=np.ones(1),
            z_lb=np.array([-10.0]), z_ub=np.array([10.0]), **extra)
        hold = np.arange(10) == 6
        return DirectCollocation(intervals=10, degree=3, hold=hold).transcribe(ocp)

    def worst(nlp, level, x0=None, bump=None):
        """x = z = u = level[k] on interval k, X_k = level[k], X_N = level[-1]; ``bump(w)``."""
        X = np.append(level, level[-1])[None, :]
        U = np.array(level, float)[None, :]
        Xc = np.repeat(U[:, :, None], 3, axis=2)
        w = nlp.pack(X, U, Xc, Xc.copy())
        if bump:
            bump(w, nlp.layout.block)
        p = nlp.parameters([X[0, 0] if x0 is None else x0], [0.0], np.zeros((1, 10, 3)),
                           np.zeros((1, 10)))
        g = ca.Function("g", [nlp.nlp["x"], nlp.nlp["p"]], [nlp.nlp["g"]])(w, p)
        return nlp.worst_violation(np.array(g).ravel())

    band = nlp_of(path=ca.Function("h", [x, u, r], [x]), path_lb=np.array([-0.1]),
                  path_ub=np.array([0.1]))
    ok = np.full(10, 0.1)
    assert worst(band, ok)["violation"] == pytest.approx(0.0, abs=1e-12)
    assert worst(band, np.full(10, 0.2)) == {"kind": "path", "row": 0, "interval": 0,
                                             "violation": pytest.approx(0.1)}
    # interval 3 ends at 0.05, X_4 is 0.1
    assert worst(band, np.where(np.arange(10) < 4, 0.05, 0.1)) == {
        "kind": "continuity", "row": 0, "interval": 3, "violation": pytest.approx(0.05)}
    assert worst(band, ok, x0=0.4) == {"kind": "initial state", "row": 0, "interval": None,
                                       "violation": pytest.approx(0.3)}

    def control_6(w, block):      # U_6 off its hold by 0.5 (x' off by 0.5: h x' = 0.1)
        w[6 * block + 1] += 0.5

    def z_4(w, block):            # z at interval 4's second point off by 0.5 (h x' = 0.1)
        w[4 * block + 1 + 1 + 3 + 1] += 0.5
    assert worst(band, ok, bump=control_6) == {"kind": "control hold", "row": 0, "interval": None,
                                               "violation": pytest.approx(0.5)}
    assert worst(band, ok, bump=z_4) == {"kind": "algebraic", "row": 0, "interval": 4,
                                         "violation": pytest.approx(0.5)}
    def x_2(w, block):            # x at interval 2's first point off (the polynomial's slopes)
        w[2 * block + 1 + 1] += 0.5
    assert {k: v for k, v in worst(band, ok, bump=x_2).items() if k != "violation"} == {
        "kind": "collocation", "row": 0, "interval": 2}
    end = nlp_of(terminal=ca.Function("e", [x], [x - 0.2]), terminal_lb=np.zeros(1),
                 terminal_ub=np.zeros(1))
    assert worst(end, np.full(10, 0.05)) == {"kind": "terminal", "row": 0, "interval": None,
                                             "violation": pytest.approx(0.15)}
    assert worst(end, np.full(10, 0.2), bump=control_6)["kind"] == "control hold"

