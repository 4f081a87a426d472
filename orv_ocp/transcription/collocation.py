"""Direct collocation: an :class:`~.ocp.OptimalControlProblem` becomes an NLP.

Continuous states, piecewise-constant controls, N intervals on a uniform or given grid, each
with ``degree`` collocation points of Gauss-Radau IIA (default; order 2d-1 at the grid points,
stiffly accurate, so stiff pressure transients are damped, not rung) or Gauss-Legendre
(order 2d). One SX function per interval, mapped over the grid: the NLP graph stays small,
and its derivatives are the interval's, mapped (:meth:`CollocationNLP.derivatives`).
Variables and constraints are scaled.

Algebraic variables (a DAE's) live at the collocation points only, as rockit's ``add_alg``
does: each interval carries z at its d points, and the algebraic equations hold there.

The decision vector is ordered interval by interval, ``[X_0, U_0, Xc_0, Zc_0, X_1, U_1, Xc_1,
Zc_1, ..., X_N]``, and the constraints likewise, so the KKT matrix is banded.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import ProblemError
from .derivatives import Piece, StructuredDerivatives
from .ocp import OptimalControlProblem

SCHEMES = ("radau", "legendre")


class DirectCollocation:
    """Transcription settings: ``intervals`` N >= 1, ``degree`` d in 1..9, ``scheme``
    ("radau" | "legendre"), and optionally ``grid``: N + 1 increasing times [s] from 0 to the
    horizon (otherwise uniform), and ``hold``: N flags, ``hold[k]`` true when interval k keeps
    interval k-1's control (an equality constraint): a control interval integrated on several
    collocation intervals, as a refined mesh does where one control step excites a transient
    shorter than its interval (``hold[0]`` must be false)."""

    def __init__(self, *, intervals: int = 100, degree: int = 3, scheme: str = "radau",
                 grid: np.ndarray | None = None, hold=None):
        if isinstance(intervals, bool) or not isinstance(intervals, int) or intervals < 1:
            raise ProblemError(f"intervals must be a whole number >= 1 (got {intervals!r})")
        if isinstance(degree, bool) or not isinstance(degree, int) or not 1 <= degree <= 9:
            raise ProblemError(f"degree must be a whole number from 1 to 9 (got {degree!r})")
        if scheme not in SCHEMES:
            raise ProblemError(f"scheme must be one of {', '.join(map(repr, SCHEMES))} (got {scheme!r})")
        self.intervals, self.degree, self.scheme = intervals, degree, scheme
        self.grid = None if grid is None else np.asarray(grid, dtype=float)
        self.hold = None
        if hold is not None:
            hold = np.asarray(hold, dtype=bool)
            if hold.shape != (intervals,) or hold[0]:
                raise ProblemError(f"hold must be {intervals} flags, the first false "
                                   f"(got {hold.size} values)")
            self.hold = hold if hold.any() else None

    def time_grid(self, horizon: float) -> np.ndarray:
        if self.grid is None:
            return np.linspace(0.0, horizon, self.intervals + 1)
        g = self.grid
        rule = f"grid must be {self.intervals + 1} increasing times from 0 to the horizon {horizon:g} s"
        if g.ndim != 1 or len(g) != self.intervals + 1:
            raise ProblemError(f"{rule} (got {g.size} values)")
        if not np.all(np.isfinite(g)):
            k = int(np.argmax(~np.isfinite(g)))
            raise ProblemError(f"{rule} (got {g[k]:g} at position {k + 1}: times must be finite)")
        if g[0] != 0.0 or not np.isclose(g[-1], horizon):
            raise ProblemError(f"{rule} (got {g[0]:g} to {g[-1]:g} s)")
        if np.any(np.diff(g) <= 0):
            k = int(np.argmax(np.diff(g) <= 0))
            raise ProblemError(f"{rule} (got {g[k]:g} then {g[k + 1]:g} s)")
        return g

    def sample_times(self, horizon: float) -> np.ndarray:
        """Every grid and collocation time [s], sorted: where the NLP sees a trajectory."""
        t = self.time_grid(horizon)
        tau = np.array(ca.collocation_points(self.degree, self.scheme))
        return np.union1d(t, (t[:-1, None] + np.diff(t)[:, None] * tau[None, :]).ravel())

    def transcribe(self, ocp: OptimalControlProblem) -> "CollocationNLP":
        return CollocationNLP(ocp, self)


@dataclass
class Layout:
    """Where the pieces sit in the decision vector (see the module docstring)."""

    nx: int
    nu: int
    degree: int
    intervals: int
    nz: int = 0
    #: slack variables per interval (an elastic path constraint's), last in each block
    ns: int = 0

    @property
    def block(self) -> int:
        return self.nx * (1 + self.degree) + self.nu + self.nz * self.degree + self.ns

    @property
    def size(self) -> int:
        return self.block * self.intervals + self.nx

    def split(self, w):
        """(X (nx, N+1), U (nu, N), Xc (nx*d, N), Zc (nz*d, N)) views of a decision vector
        (MX or numpy)."""
        N, nx, nu = self.intervals, self.nx, self.nu
        blocks = self._blocks(w)
        last = w[self.block * N:]
        X = ca.horzcat(blocks[:nx, :], last) if not isinstance(w, np.ndarray) \
            else np.hstack([blocks[:nx, :], last.reshape(nx, 1)])
        xc_end = nx + nu + nx * self.degree
        zc_end = xc_end + self.nz * self.degree
        return X, blocks[nx:nx + nu, :], blocks[nx + nu:xc_end, :], blocks[xc_end:zc_end, :]

    def slacks(self, w):
        """The slack variables (ns, N) of a decision vector (MX or numpy)."""
        return self._blocks(w)[self.block - self.ns:, :]

    def _blocks(self, w):
        """The interval blocks (block, N) of a decision vector (MX or numpy), X_N left out."""
        N, B = self.intervals, self.block
        return ca.reshape(w[: B * N], B, N) if not isinstance(w, np.ndarray) \
            else w[: B * N].reshape(N, B).T

    def join(self, X: np.ndarray, U: np.ndarray, Xc: np.ndarray, Zc: np.ndarray,
             S: np.ndarray | None = None) -> np.ndarray:
        """The inverse of :meth:`split` (and :meth:`slacks`: zero if not given) for numpy arrays."""
        S = np.zeros((self.ns, X.shape[1] - 1)) if S is None else S
        blocks = np.vstack([X[:, :-1], U, Xc, Zc, S])
        return np.concatenate([blocks.T.ravel(), X[:, -1]])


class CollocationNLP:
    """The NLP of one OCP under one collocation scheme.

    ``nlp``: {'x', 'p', 'f', 'g'} (MX); its exact derivatives: :meth:`derivatives`. Bounds ``lbw``, ``ubw``,
    ``lbg``, ``ubg``. Parameters p = [x0 / x_scale, u_prev / u_scale, r at every collocation
    point, r at every grid point after 0]: build them with :meth:`parameters`.
    """

    def __init__(self, ocp: OptimalControlProblem, method: DirectCollocation):
        self.ocp, self.method = ocp, method
        d, N = method.degree, method.intervals
        nx, nu, nz, nr = ocp.nx, ocp.nu, ocp.nz, ocp.r_size
        npath = 0 if ocp.path is None else int(ocp.path.size1_out(0))
        elastic = npath > 0 and ocp.path_penalty > 0
        ns = npath if elastic else 0
        self.layout = Layout(nx, nu, d, N, nz, ns)
        self.tau = np.array(ca.collocation_points(d, method.scheme))
        C, D, B = (np.array(m) for m in ca.collocation_coeff(self.tau))
        self.t_grid = method.time_grid(ocp.horizon)
        self.h = np.diff(self.t_grid)
        self.t_colloc = self.t_grid[:-1, None] + self.h[:, None] * self.tau[None, :]   # (N, d)
        self.quadrature_weights = B.ravel()

        sx, su = ca.DM(ocp.x_scale), ca.DM(ocp.u_scale)
        sz = ca.DM(ocp.z_scale) if nz else ca.DM(0, 1)
        sg = ca.DM(ocp.alg_scale) if nz else ca.DM(0, 1)
        Zk, Zn = ca.SX.sym("Zk", nx), ca.SX.sym("Zn", nx)
        Zc = ca.SX.sym("Zc", nx * d)
        Ya = ca.SX.sym("Ya", nz * d)
        U, Uprev = ca.SX.sym("U", nu), ca.SX.sym("Uprev", nu)
        Sl = ca.SX.sym("S", ns)
        h = ca.SX.sym("h")
        Rc, Re = ca.SX.sym("Rc", nr * d), ca.SX.sym("Re", nr)
        Z = [Zk] + [Zc[j * nx:(j + 1) * nx] for j in range(d)]
        u = U * su
        residual, cost, terms = [], 0, 0
        for j in range(d):
            slope = sum(C[r, j] * Z[r] for r in range(d + 1))
            x = Z[j + 1] * sx
            y = Ya[j * nz:(j + 1) * nz] * sz
            residual.append(slope - h * ocp.ode(x, y, u) / sx)
            if nz:
                residual.append(ocp.alg(x, y, u) / sg)
            rj = Rc[j * nr:(j + 1) * nr]
            cost += h * B.ravel()[j] * ocp.lagrange(x, y, u, rj)
            if ocp.lagrange_terms is not None:
                terms += h * B.ravel()[j] * ocp.lagrange_terms(x, y, u, rj)
        residual.append(sum(D.ravel()[r] * Z[r] for r in range(d + 1)) - Zn)
        if ocp.path is not None:
            hk = ocp.path(Zn * sx, u, Re)
            residual += [hk + Sl, hk - Sl] if elastic else [hk]
        if elastic:
            cost += ocp.path_penalty * h / ocp.horizon * ca.sum1(Sl)
        du = (U - Uprev)
        cost += ocp.rate_weight * ca.dot(du, du)
        args = [Zk, U, Zc, Ya, Sl, Zn, Uprev, h, Rc, Re]
        interval = ca.Function("interval", args, [ca.vertcat(*residual), cost])
        self.interval = interval

        w = ca.MX.sym("w", self.layout.size)
        p = ca.MX.sym("p", nx + nu + nr * d * N + nr * N)
        X, Us, Xc, Ys = self.layout.split(w)
        Ss = self.layout.slacks(w)
        x0 = p[:nx]
        u0 = p[nx:nx + nu]
        rc = ca.reshape(p[nx + nu: nx + nu + nr * d * N], nr * d, N)
        re = ca.reshape(p[nx + nu + nr * d * N:], nr, N)
        prev = ca.horzcat(u0, Us[:, :-1])
        mapped = interval.map(N, "serial")
        res = mapped(X[:, :-1], Us, Xc, Ys, Ss, X[:, 1:], prev, ca.DM(self.h).T, rc, re)
        g = [X[:, 0] - x0, ca.vec(res[0])]
        f = ca.sum2(res[1])
        if ocp.terminal is not None:
            g.append(ocp.terminal(X[:, -1] * sx))
        self.held = np.flatnonzero(method.hold) if method.hold is not None else np.zeros(0, int)
        if len(self.held):
            g.append(ca.vec(Us[:, self.held] - Us[:, self.held - 1]))
        self.nlp = {"x": w, "p": p, "f": f, "g": ca.vertcat(*g)}
        self._pieces = (w, p, [Zk, U, Zc, Ya, Sl, Zn, Uprev], [h, Rc, Re], ca.vertcat(*residual), cost,
                        [ca.DM(self.h).T, rc, re])
        self._derivatives = {}
        self.objective_terms = None
        if ocp.lagrange_terms is not None:     # for reports only: kept out of the NLP's graph
            terms_f = ca.Function("interval_terms", args, [terms]).map(N, "serial")
            self.objective_terms = ca.Function("terms", [w, p], [ca.sum2(
                terms_f(X[:, :-1], Us, Xc, Ys, Ss, X[:, 1:], prev, ca.DM(self.h).T, rc, re))])

        zeros = np.zeros((nx + nz) * d + nx)
        if elastic:      # h + s >= lb and h - s <= ub
            inf = np.full(npath, np.inf)
            lo_i = np.concatenate([zeros, ocp.path_lb, -inf])
            up_i = np.concatenate([zeros, inf, ocp.path_ub])
        else:
            lo_i = np.concatenate([zeros, ocp.path_lb if npath else []])
            up_i = np.concatenate([zeros, ocp.path_ub if npath else []])
        term_lb = ocp.terminal_lb if ocp.terminal is not None else []
        term_ub = ocp.terminal_ub if ocp.terminal is not None else []
        held = np.zeros(nu * len(self.held))
        self.lbg = np.concatenate([np.zeros(nx), np.tile(lo_i, N), term_lb, held])
        self.ubg = np.concatenate([np.zeros(nx), np.tile(up_i, N), term_ub, held])
        xs, us = np.asarray(ocp.x_scale, float), np.asarray(ocp.u_scale, float)
        zl, zu = ocp.x_lb / xs, ocp.x_ub / xs
        yl = ocp.z_lb / ocp.z_scale if nz else np.zeros(0)
        yu = ocp.z_ub / ocp.z_scale if nz else np.zeros(0)
        self.lbw = self.layout.join(np.tile(zl[:, None], N + 1), np.tile((ocp.u_lb / us)[:, None], N),
                                    np.tile(np.tile(zl, d)[:, None], N), np.tile(np.tile(yl, d)[:, None], N),
                                    np.zeros((ns, N)))
        self.ubw = self.layout.join(np.tile(zu[:, None], N + 1), np.tile((ocp.u_ub / us)[:, None], N),
                                    np.tile(np.tile(zu, d)[:, None], N), np.tile(np.tile(yu, d)[:, None], N),
                                    np.full((ns, N), np.inf))

    def derivatives(self, compiler=None) -> StructuredDerivatives:
        """The NLP as a function and its exact gradient, Jacobian and Lagrangian Hessian, all
        built from one interval's (see :mod:`.derivatives`); made on first use for each
        ``compiler`` (None: CasADi's virtual machine; see :mod:`orv_ocp.compiled`)."""
        if compiler not in self._derivatives:
            self._derivatives[compiler] = self._structured_derivatives(compiler)
        return self._derivatives[compiler]

    def _structured_derivatives(self, compiler) -> StructuredDerivatives:
        w, p, v, params, residual, cost, args = self._pieces
        lay, o = self.layout, self.ocp
        nx, nu, N, B = lay.nx, lay.nu, lay.intervals, lay.block
        nw, m = lay.size, residual.numel()
        k = np.arange(N)
        x_start, x_given = ca.SX.sym("X0", nx), ca.SX.sym("x0", nx)      # X_0 = x0 (p[:nx])
        pieces = [Piece(v=ca.vertcat(x_start, x_given),
                        v_index=np.concatenate([np.arange(nx), nw + np.arange(nx)])[:, None],
                        params=[], args=[], g=x_start - x_given, g_rows=np.arange(nx)[:, None])]
        window = k[None, :] * B + np.arange(B + nx)[:, None]             # Zk, U, Zc, Ya, S, Zn
        prev = np.where(k[None, :] > 0, (k[None, :] - 1) * B + nx, nw + nx) + np.arange(nu)[:, None]
        pieces.append(Piece(v=ca.vertcat(*v), v_index=np.vstack([window, prev]), params=params,
                            args=args, f=cost, g=residual,
                            g_rows=nx + k[None, :] * m + np.arange(m)[:, None]))
        if o.terminal is not None:
            xn = ca.SX.sym("xN", nx)
            term = o.terminal(xn * ca.DM(o.x_scale))
            pieces.append(Piece(v=xn, v_index=(N * B + np.arange(nx))[:, None], params=[], args=[],
                                g=term, g_rows=(nx + N * m + np.arange(term.numel()))[:, None]))
        if len(self.held):                      # U_k - U_{k-1} = 0 where interval k holds
            uk, ul = ca.SX.sym("Uk", nu), ca.SX.sym("Ul", nu)
            kh = self.held[None, :]
            first = self.nlp["g"].numel() - nu * len(self.held)
            pieces.append(Piece(v=ca.vertcat(uk, ul),
                                v_index=np.vstack([kh * B + nx + np.arange(nu)[:, None],
                                                   (kh - 1) * B + nx + np.arange(nu)[:, None]]),
                                params=[], args=[], g=uk - ul,
                                g_rows=first + np.arange(len(self.held))[None, :] * nu
                                + np.arange(nu)[:, None]))
        return StructuredDerivatives(w, p, self.nlp["g"].numel(), pieces, compiler)

    # -- numbers in and out ---------------------------------------------------------------
    def parameters(self, x0: np.ndarray, u_prev: np.ndarray, r_colloc: np.ndarray,
                   r_grid: np.ndarray) -> np.ndarray:
        """p from the initial state [SI], the control before t = 0 [SI], and the reference at
        the collocation times (nr, N, d) and at the grid times t_1..t_N (nr, N)."""
        o = self.ocp
        N, d = self.layout.intervals, self.layout.degree
        rc = np.asarray(r_colloc, float).reshape(o.r_size, N, d)
        re = np.asarray(r_grid, float).reshape(o.r_size, N)
        return np.concatenate([np.asarray(x0, float) / o.x_scale, np.asarray(u_prev, float) / o.u_scale,
                               rc.transpose(1, 2, 0).ravel(), re.T.ravel()])

    def pack(self, X: np.ndarray, U: np.ndarray, Xc: np.ndarray,
             Zc: np.ndarray | None = None) -> np.ndarray:
        """Decision vector from SI states at the grid (nx, N+1), controls (nu, N), states
        at the collocation points (nx, N, d) and algebraic variables there (nz, N, d)
        (an elastic path constraint's slacks 0)."""
        o, d, N = self.ocp, self.layout.degree, self.layout.intervals
        xs = o.x_scale[:, None]
        Xc_cols = np.concatenate([Xc[:, :, j] / xs for j in range(d)], axis=0)
        if o.nz:
            if Zc is None:
                raise ValueError("pack needs the algebraic variables Zc (nz, N, d)")
            zs = o.z_scale[:, None]
            Zc_cols = np.concatenate([Zc[:, :, j] / zs for j in range(d)], axis=0)
        else:
            Zc_cols = np.zeros((0, N))
        return self.layout.join(X / xs, U / o.u_scale[:, None], Xc_cols, Zc_cols)

    def worst_violation(self, g: np.ndarray) -> dict:
        """Where the constraints ``g`` (the NLP's, scaled, at some point) are violated most:
        ``{"kind", "row", "interval", "violation"}``. ``kind``: "initial state", "collocation"
        (the ODE at a collocation point; ``row`` a state), "algebraic" (``row`` an algebraic
        equation), "continuity" (an interval's end against the next grid state; ``row`` a
        state), "path" (``row`` a path constraint's, either side of an elastic one),
        "terminal" or "control hold"; ``interval`` k (None outside the intervals);
        ``violation`` the scaled amount beyond the bound (0 at a feasible point)."""
        g = np.asarray(g, float).ravel()
        excess = np.maximum(np.maximum(self.lbg - g, g - self.ubg), 0.0)
        i = int(np.argmax(excess))
        o, L = self.ocp, self.layout
        nx, nz, d, N = o.nx, o.nz, L.degree, L.intervals
        per = (len(self.lbg) - nx - self._tail_size()) // N
        out = {"violation": float(excess[i]), "interval": None}
        if i < nx:
            return {**out, "kind": "initial state", "row": i}
        if i >= nx + N * per:
            j = i - nx - N * per
            nt = len(o.terminal_lb) if o.terminal is not None else 0
            return {**out, "kind": "terminal" if j < nt else "control hold",
                    "row": j if j < nt else (j - nt) % o.nu}
        k, j = divmod(i - nx, per)
        out["interval"] = k
        if j < (nx + nz) * d:
            j %= nx + nz
            return {**out, "kind": "collocation" if j < nx else "algebraic",
                    "row": j if j < nx else j - nx}
        j -= (nx + nz) * d
        if j < nx:
            return {**out, "kind": "continuity", "row": j}
        npath = int(o.path.size1_out(0))
        return {**out, "kind": "path", "row": (j - nx) % npath}

    def _tail_size(self) -> int:
        """The constraints after the intervals' (terminal, control holds)."""
        o = self.ocp
        return (len(o.terminal_lb) if o.terminal is not None else 0) + o.nu * len(self.held)

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """SI states at the grid (nx, N+1), controls (nu, N), states at the collocation
        points (nx, N, d) and algebraic variables there (nz, N, d) from a decision vector."""
        o = self.ocp
        X, U, Xc, Zc = self.layout.split(np.asarray(w, float).ravel())
        nx, nz, d = o.nx, o.nz, self.layout.degree
        Xc3 = np.stack([Xc[j * nx:(j + 1) * nx, :] for j in range(d)], axis=2)
        Zc3 = np.stack([Zc[j * nz:(j + 1) * nz, :] for j in range(d)], axis=2)
        zs = o.z_scale[:, None, None] if nz else 1.0
        return (X * o.x_scale[:, None], U * o.u_scale[:, None], Xc3 * o.x_scale[:, None, None],
                Zc3 * zs)
