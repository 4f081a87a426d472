"""The embedded MPC step: real-time iteration, Gauss-Newton, condensed onto the controls.

One SQP iteration per sample. The horizon's states are eliminated by simulating the controls
through an implicit Radau IIA step per interval (a chamber-fed valve's supply-chamber
pressures, the DAE's algebraic variables, are stage unknowns of each step). Two ways to
condense, ``RTISettings.condensing``:

- ``"forward"`` (the default): each interval's step returns its sensitivities ``A_k =
  dx_{k+1}/dx_k``, ``B_k = dx_{k+1}/du_k`` by the implicit function theorem (as acados' IRK
  integrators do; LU solves in SX); the dense Jacobian of the predicted states with respect to
  the N nu controls is propagated forwards, ``M_{k+1} = A_k M_k + B_k E_k``, block lower
  triangular, in one SX function with the Gauss-Newton Hessian;
- ``"ad"``: the Jacobian by AD through the unrolled Newton iterations of every step (the
  original route, kept as the reference).

The Gauss-Newton QP in the control increments has box bounds on the controls and, for an ideal
spool, linear bounds on its position. ``qp = "qrqp"`` solves it with qrqp; ``qp = "cholesky"``
first takes the unconstrained minimiser (a Cholesky solve of the 20 x 20 Gauss-Newton
Hessian) and calls qrqp only when that violates a bound (a convex QP whose unconstrained
minimiser is feasible has no other solution), so the usual sample costs one solve.
Everything is one CasADi Function of SX pieces, so it code-generates into plain C.

    mpc_step(x [nx], ref [N], w [N nu]) -> (u [nu], w_next [N nu], qp_ok [1])

``w`` is the warm start (the previous step's shifted controls); ``qp_ok`` is 1 for a good
step, 0 when the QP returned no finite step (the step then falls back to holding the spool:
zero velocity for an ideal spool, the command that holds the current position for a dynamic
one), -1 when its step went beyond the QP's bounds (qrqp at its iteration limit). The controls
returned are clipped to their bounds in every case, and an ideal spool's first move to its
travel.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..objective import TrackingCost
from ..physics.bundle import BundleModel
from .radau import radau_sensitivity_step, radau_stage_guess, radau_step

CONDENSING = ("forward", "ad")
#: The one-sided guidance's switches are smooth over this fraction of their scales.
MASK_WIDTH = 0.01
QP_SOLVERS = ("cholesky", "qrqp")
#: A QP step beyond its bounds by more than this fraction of their span is a failed QP (qrqp's
#: steps on a 2-unit MVS reach 1.5 um beyond a 4 mm travel, 3.6e-4 of it; a badly scaled QP,
#: millimetres)
BOUND_TOLERANCE = 1e-3


@dataclass(frozen=True)
class RTISettings:
    """``horizon`` N intervals of ``sample_time`` [s]; ``force_scale`` [N]; ``rate_weight`` on
    squared scaled control increments; ``damping`` (Levenberg-Marquardt) on the step;
    ``degree`` stages and ``newton`` iterations per Radau IIA step; ``condensing`` and ``qp``
    (see the module docstring); ``qp_iterations`` for qrqp."""

    horizon: int = 20
    sample_time: float = 1e-3
    force_scale: float = 100.0
    rate_weight: float = 1e-4
    #: at 1 the RTI left unit 2 of orv_mpc's bundle unrecruited on steps and a 2 Hz sine (rms 39
    #: to 75 N); at 3 it tracks them at 8 to 25 N, orv_mpc itself and its MVS alike, air_mpc at
    #: 1.70 N against 1.54 (benchmarks/README.md "MPC guidance weight")
    guidance_weight: float = 3.0
    one_sided: bool = True
    damping: float = 1e-6
    degree: int = 2
    newton: int = 3
    qp_iterations: int = 50
    condensing: str = "forward"
    qp: str = "cholesky"


def build_rti_step(model: BundleModel, s: RTISettings) -> ca.Function:
    """The MPC step function (see the module docstring)."""
    if s.condensing not in CONDENSING:
        raise ValueError(f"condensing must be one of {CONDENSING} (got {s.condensing!r})")
    if s.qp not in QP_SOLVERS:
        raise ValueError(f"qp must be one of {QP_SOLVERS} (got {s.qp!r})")
    nx, nu, N = len(model.states), len(model.controls), s.horizon
    per = len(model.spool.states_per_spool)
    x0, ref, w = ca.MX.sym("x", nx), ca.MX.sym("ref", N), ca.MX.sym("w", N * nu)
    U = ca.reshape(w, nu, N)
    residuals = _residual_function(model, s)
    if s.condensing == "ad":
        step = radau_step(model, s.sample_time, degree=s.degree, newton=s.newton)
        X = step.mapaccum("horizon", N)(x0, U)                   # states at t_1 .. t_N
        F = _force(model).map(N)(X, U)
        S_pos = ca.vertcat(*[X[j * per, :] for j in range(nu)])  # (nu, N)
        r = residuals(F, S_pos, U, x0, ref, _guidance_mask(model, s, x0, ref, S_pos))
        J = ca.jacobian(r, w)
        # Gauss-Newton: min 0.5 |r + J du|^2 + 0.5 damping |du|^2
        H = J.T @ J + s.damping * ca.DM.eye(N * nu)
        g = J.T @ r
    else:
        H, g = _forward_condensing(model, s, x0, U, ref, residuals)
        H = ca.tril2symm(H)
    s0 = ca.vertcat(*[x0[j * per] for j in range(nu)])
    if model.spool.velocity_controlled:      # spool positions s_k = s_0 + h cumsum(u): linear in u
        low, high = model.valve.travel
        L = np.kron(np.tril(np.ones((N, N))), np.eye(nu)) * s.sample_time
        A = ca.DM(L)
        pos = ca.repmat(s0, N, 1) + A @ w
        lba, uba = low - pos, high - pos
    else:
        A = ca.DM(0, N * nu)
        lba = uba = ca.DM(0, 1)
    u_low, u_high = model.spool.control_bounds
    qp = ca.conic("qp", "qrqp", {"h": ca.Sparsity.dense(N * nu, N * nu), "a": A.sparsity()},
                  {"max_iter": s.qp_iterations, "print_iter": False, "print_header": False,
                   "print_info": False, "error_on_fail": False})
    lbx, ubx = u_low - w, u_high - w
    if s.qp == "qrqp":
        du = qp(h=H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx)["x"]
    else:
        du = _cholesky_or_qp(H, g, A, lba, uba, lbx, ubx, qp)
    # a usable step: finite data in, finite step out (NaN fails every comparison), within
    # the QP's bounds (qrqp stopped at its iteration limit may return a point beyond them)
    checks = ca.vertcat(du, g, ca.vec(x0))
    finite = ca.mmin(ca.fabs(checks) < 1e12)
    u_tol = BOUND_TOLERANCE * (u_high - u_low)
    beyond = ca.vertcat(lbx - du, du - ubx) - u_tol
    if A.size1():
        low, high = model.valve.travel
        beyond = ca.vertcat(beyond, ca.vertcat(lba - A @ du, A @ du - uba) - BOUND_TOLERANCE * (high - low))
    within = ca.mmax(ca.vertcat(beyond, -1.0)) <= 0
    u_new = w + du
    # the fallback holds each spool where it is (zero where the spool's position is not finite)
    hold = model.spool.holding_control(s0)
    hold = ca.repmat(ca.if_else(ca.fabs(hold) < 1e12, hold, 0.0), N, 1)
    u_new = ca.if_else(finite, u_new, hold)
    # whatever the QP did, the controls applied and kept stay within their bounds, and an
    # ideal spool's planned path within its travel (each move cut where it would leave it)
    u_new = ca.fmin(ca.fmax(u_new, u_low), u_high)
    if A.size1():
        moves, pos = [], s0
        for k in range(N):
            nxt = ca.fmin(ca.fmax(pos + s.sample_time * u_new[k * nu:(k + 1) * nu], low), high)
            moves.append((nxt - pos) / s.sample_time)
            pos = nxt
        # (a measured spool beyond its travel comes back no faster than its rate bound)
        u_new = ca.fmin(ca.fmax(ca.vertcat(*moves), u_low), u_high)
        # (a non-finite measurement holds: the cut above made its NaN moves the rate bound)
        u_new = ca.if_else(finite, u_new, hold)
    u0 = u_new[:nu]
    w_next = ca.vertcat(*([u_new[nu:]] if N > 1 else []), u_new[-nu:])   # (shifted)
    ok = ca.if_else(finite, ca.if_else(within, 1, -1), 0)
    return ca.Function("mpc_step", [x0, ref, w], [u0, w_next, ok],
                       ["x", "ref", "w"], ["u", "w_next", "qp_ok"])


def _force(model: BundleModel) -> ca.Function:
    """``force(x, u) -> F`` [N]: the force depends on no algebraic variable; the guess fills
    the signals' z input."""
    xs, us = model.x, model.u
    z_fill = model.algebraic_guess(xs, us)
    return ca.Function("force", [xs, us], [model.signals(x=xs, z=z_fill, u=us)["force"]])


def _residual_function(model: BundleModel, s: RTISettings) -> ca.Function:
    """``residuals(F [1, N], S [nu, N], U [nu, N], x0, ref [N], M [nu, N]) -> r``: the
    least-squares residuals of the step, from the predicted forces F [N], spool positions S [m]
    and controls U: the OCP's own tracking cost, the control increments, and the guidance,
    where the mask M (:func:`_guidance_mask`) is 1."""
    nx, nu, N = len(model.states), len(model.controls), s.horizon
    F, Sp, U = ca.SX.sym("F", 1, N), ca.SX.sym("S", nu, N), ca.SX.sym("U", nu, N)
    x0, ref, M = ca.SX.sym("x0", nx), ca.SX.sym("ref", N), ca.SX.sym("M", nu, N)
    cost = TrackingCost.for_model(model, s.force_scale, s.rate_weight)   # the OCP's own cost
    r_track, r_rate = cost.residuals(F.T, ref, ca.vec(U[:, 1:] - U[:, :-1]))
    # guidance: a pull of each spool towards where the static inverse of the force map holds
    # ref (the partial unit's switch point), one-sided (the mask): where no flow responds to the
    # spool (a unit at supply pressure, the next one open to tank) it is the only gradient, so
    # RTI recruits; past the switch point it lets go, so the partial unit's port can open
    target = guidance_targets(model, x0, ref, N)
    r_guide = np.sqrt(s.guidance_weight / N) * ca.vec(M * (Sp - target)) / model.valve.ports.port_width
    return ca.Function("residuals", [F, Sp, U, x0, ref, M], [ca.vertcat(r_track, r_rate, r_guide)])


def guidance_targets(model: BundleModel, x0, ref, N: int):
    """The guidance's spool targets (nu, N) [m]: :func:`hold_spools` of each ref."""
    return ca.horzcat(*[hold_spools(model, x0, ref[k]) for k in range(N)])


def _guidance_mask(model: BundleModel, s: RTISettings, x0, ref, Sp):
    """Where the guidance acts (nu, N) at the linearisation point's spool positions Sp: all of
    the horizon when two-sided; one-sided (``s.one_sided``), only where a spool is short of its
    target on the side the force must move to (below it while the measured force is under ref,
    above it while over). The target is the partial unit's holding position: charging that unit
    needs its port open past it, which a two-sided pull resists, most on a small valve."""
    N = s.horizon
    if not s.one_sided:
        return ca.DM.ones(Sp.shape)
    target = guidance_targets(model, x0, ref, N)
    F0 = _force(model)(x0, ca.DM.zeros(len(model.controls)))
    rising = ca.repmat(ca.reshape(ref, 1, N) - F0, Sp.shape[0], 1)
    return one_sided_mask(model, rising, target - Sp, s.force_scale)


def one_sided_mask(model: BundleModel, force_short, spool_short, force_scale: float):
    """The one-sided guidance's weight (0 to 1) from how far the force is short of the
    reference (``force_short`` = F_ref - F [N]) and the spool of its target (``spool_short`` =
    target - s [m]): 1 where the spool is short on the side the force must move to, 0 past it.
    The switches are smooth (over ``MASK_WIDTH`` of the force scale and of the port width): the
    step stays a continuous function of its inputs, so rounding cannot flip it."""
    rising = _step(force_short / (MASK_WIDTH * force_scale))
    short = _step(spool_short / (MASK_WIDTH * model.valve.ports.port_width))
    return rising * short + (1 - rising) * (1 - short)


def _step(z):
    """A smooth unit step of z: 0.5 at 0, within 0.02 of 0 below -1 and of 1 above 1."""
    return 0.5 * (1 + ca.tanh(2 * z))


def _forward_condensing(model: BundleModel, s: RTISettings, x0, U, ref, residuals):
    """The Gauss-Newton Hessian and gradient from the horizon simulated with sensitivities
    (MX: N calls of one SX step, each from the constant guess at its initial state; a guess
    from the previous interval's stage values diverged from measured states with noise) and
    condensed by :func:`_condense`."""
    N = s.horizon
    step = radau_sensitivity_step(model, s.sample_time, degree=s.degree, newton=s.newton)
    guess = radau_stage_guess(model, s.degree)
    x = x0
    Xs, As, Bs = [], [], []
    for k in range(N):
        x, A, B, _ = step(x, U[:, k], guess(x, U[:, k]))
        Xs.append(x)
        As.append(A)
        Bs.append(B)
    return _condense(model, s, residuals)(x0, ref, ca.vec(U), ca.horzcat(*Xs), ca.horzcat(*As),
                                          ca.horzcat(*Bs))


def _condense(model: BundleModel, s: RTISettings, residuals) -> ca.Function:
    """``condense(x0, ref, w, X [nx, N], A [nx, N nx], B [nx, N nu]) -> (H, g)`` in SX: the
    state Jacobians ``M_{k+1} = A_k M_k + B_k E_k`` (M_k = dx_k/dw, its blocks j >= k
    structurally zero), the force's and the spool positions' rows of dr/dw from them, and the
    Gauss-Newton ``H = J'J + damping I`` (its lower triangle), ``g = J'r``."""
    nx, nu, N = len(model.states), len(model.controls), s.horizon
    per = len(model.spool.states_per_spool)
    x0, ref, w = ca.SX.sym("x0", nx), ca.SX.sym("ref", N), ca.SX.sym("w", N * nu)
    X, A, B = ca.SX.sym("X", nx, N), ca.SX.sym("A", nx, N * nx), ca.SX.sym("B", nx, N * nu)
    U = ca.reshape(w, nu, N)
    xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    fx = _force(model)(xs, us)
    force = ca.Function("force_sens", [xs, us], [fx, ca.jacobian(fx, xs), ca.jacobian(fx, us)])
    M = None
    F, dF, Sp, dS = [], [], [], []
    for k in range(N):
        Ak, Bk = A[:, k * nx:(k + 1) * nx], B[:, k * nu:(k + 1) * nu]
        M = Bk if M is None else ca.horzcat(Ak @ M, Bk)             # nx x (k+1) nu
        f, f_x, f_u = force(X[:, k], U[:, k])
        row = f_x @ M + ca.horzcat(ca.DM(1, k * nu), f_u)
        F.append(f)
        dF.append(ca.horzcat(row, ca.DM(1, (N - k - 1) * nu)))
        for j in range(nu):
            Sp.append(X[j * per, k])
            dS.append(ca.horzcat(M[j * per, :], ca.DM(1, (N - k - 1) * nu)))
    F, Sp = ca.horzcat(*F), ca.reshape(ca.vertcat(*Sp), nu, N)
    mask = _guidance_mask(model, s, x0, ref, Sp)
    r = residuals(F, Sp, U, x0, ref, mask)
    # r is linear in F, S and U (the guidance target depends on x0 and ref only; its mask is
    # the linearisation point's)
    Fs, Ss, Us = ca.SX.sym("F", 1, N), ca.SX.sym("S", nu, N), ca.SX.sym("U", nu, N)
    rs = residuals(Fs, Ss, Us, x0, ref, mask)
    r_F, r_U = (ca.sparsify(ca.evalf(ca.jacobian(rs, ca.vec(v)))) for v in (Fs, Us))
    r_S = ca.jacobian(rs, ca.vec(Ss))
    J = r_F @ ca.vertcat(*dF) + r_S @ ca.vertcat(*dS) + r_U
    H = ca.tril(J.T @ J) + s.damping * ca.DM.eye(N * nu)       # the lower triangle only
    return ca.Function("condense", [x0, ref, w, X, A, B], [H, J.T @ r],
                       ["x0", "ref", "w", "X", "A", "B"], ["H", "g"])


def _cholesky_solve(n: int) -> ca.Function:
    """``solve(H [n, n], g [n]) -> H^-1 g`` by a dense Cholesky factorisation in SX (H
    symmetric positive definite; a NaN when it is not)."""
    H, g = ca.SX.sym("H", n, n), ca.SX.sym("g", n)
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        L[j][j] = ca.sqrt(H[j, j] - sum((L[j][k] ** 2 for k in range(j)), ca.SX(0)))
        for i in range(j + 1, n):
            L[i][j] = (H[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), ca.SX(0))) / L[j][j]
    y = [None] * n
    for i in range(n):
        y[i] = (g[i] - sum((L[i][k] * y[k] for k in range(i)), ca.SX(0))) / L[i][i]
    z = [None] * n
    for i in reversed(range(n)):
        z[i] = (y[i] - sum((L[k][i] * z[k] for k in range(i + 1, n)), ca.SX(0))) / L[i][i]
    return ca.Function("cholesky_solve", [H, g], [ca.vertcat(*z)], ["H", "g"], ["x"])


def _cholesky_or_qp(H, g, A, lba, uba, lbx, ubx, qp):
    """The QP's solution: the unconstrained minimiser -H^-1 g (Cholesky) when it satisfies
    every bound, otherwise qrqp's; a Switch, so the branch not taken is not evaluated."""
    n = g.numel()
    du = -_cholesky_solve(n)(H, g)
    a = A @ du
    feasible = ca.logic_and(ca.mmin(ca.vertcat(du - lbx, ubx - du)) >= 0,
                            ca.mmin(ca.vertcat(a - lba, uba - a, 0)) >= 0)
    syms = [ca.MX.sym(name, v.sparsity()) for name, v in
            zip(("du", "H", "g", "lba", "uba", "lbx", "ubx"), (du, H, g, lba, uba, lbx, ubx))]
    d_, H_, g_, lba_, uba_, lbx_, ubx_ = syms
    constrained = qp(h=H_, g=g_, a=A, lba=lba_, uba=uba_, lbx=lbx_, ubx=ubx_)["x"]
    switch = ca.Function.if_else("qp_if_needed", ca.Function("unconstrained", syms, [d_]),
                                 ca.Function("constrained", syms, [constrained]))
    return switch(feasible, du, H, g, lba, uba, lbx, ubx)


def hold_spools(model: BundleModel, x, force, sharpness: float = 0.02):
    """Smooth static inverse (cf. :func:`orv_ocp.statics.holding_spools`): the spool
    positions that hold ``force`` [N] with units recruited in order, at the measured
    contraction; a unit counts as recruited through a sigmoid of width ``sharpness`` of its
    reach."""
    idx = [model.index(n) for n in ("contraction",) if n in model.state_names]
    contraction = x[idx[0]] if idx else getattr(model.load, "contraction", 0.0)
    reach = [f.force(model.supply_pressure, contraction / f.length) for f in model.fams]
    full, below = [], 0
    for cap in reach:
        below = below + cap
        full.append(0.5 * (1 + ca.tanh((force - below) / (sharpness * cap))))
    # ORV: the spool a pitch per recruited unit; MVS: recruited units open to supply, the
    # partial one closed, the rest open to tank
    return ca.vertcat(*model.valve.recruitment_spools(full))
