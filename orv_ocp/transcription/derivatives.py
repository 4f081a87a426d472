"""Exact NLP derivatives assembled from one interval's derivatives.

The collocation NLP is a sum of identical interval pieces, so its objective gradient, its
constraint Jacobian and its Lagrangian Hessian are sums of one small interval gradient,
Jacobian and Hessian, scattered into place. Differentiating the interval once (SX, a few
hundred operations) and mapping the result over the grid is exact and much cheaper to build
than differentiating the expanded NLP as a whole (about a second at N = 100, growing with N
and n); evaluating it costs about the same. The scatter is one constant sparse matrix times
the stacked local nonzeros, so overlapping contributions (a grid state shared by two
intervals, a control that is also the next interval's previous control) add up.

The NLP itself, (x, p) -> (f, g), is assembled from the pieces' values the same way. The
interval functions are small SX functions (with common subexpressions eliminated); a
``compiler`` (e.g. :class:`orv_ocp.compiled.FunctionCompiler`) may replace them by compiled
ones before they are mapped, and then every evaluation IPOPT asks for runs machine code.

The functions have the signatures CasADi's NLP solvers take: the NLP (x, p) -> (f, g), and
the ``grad_f``, ``jac_g`` and ``hess_lag`` options (x, p) -> (f, grad f), (x, p) -> (g, jac g)
and (x, p, lam_f, lam_g) -> upper triangle of lam_f hess f + sum_i lam_g,i hess g_i.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np


@dataclass
class Piece:
    """A term of the NLP repeated ``copies`` times: the objective gets ``f`` (scalar SX) of
    every copy, g gets ``g`` (SX column) of copy k at rows ``g_rows[:, k]``; every row of g
    belongs to exactly one copy of one piece.

    ``v``: the local variables (SX symbols, vertcat); ``v_index`` (nv, copies): where they
    sit in [w; p] (indices >= len(w) are parameters, not differentiated). ``params``: further
    SX inputs, fed by ``args`` (MX, one column per copy)."""

    v: ca.SX
    v_index: np.ndarray
    params: list
    args: list
    f: ca.SX | None = None
    g: ca.SX | None = None
    g_rows: np.ndarray | None = None


class _Triplets:
    """Entries (row, col) of a sparse matrix, each the value of one MX source nonzero."""

    def __init__(self, shape):
        self.shape, self.rows, self.cols, self.values = shape, [], [], []

    def add(self, rows, cols, values: ca.MX):
        self.rows.append(np.asarray(rows, int).ravel())
        self.cols.append(np.asarray(cols, int).ravel())
        self.values.append(values)

    def matrix(self) -> ca.MX:
        rows = np.concatenate(self.rows) if self.rows else np.zeros(0, int)
        cols = np.concatenate(self.cols) if self.cols else np.zeros(0, int)
        sp, where = ca.Sparsity.triplet(*self.shape, rows.tolist(), cols.tolist(), True)
        if not len(rows):
            return ca.MX(sp)
        n = len(rows)
        add = ca.DM(ca.Sparsity.triplet(sp.nnz(), n, list(where), list(range(n))), 1.0)
        return ca.MX(sp, ca.mtimes(add, ca.vertcat(*self.values)))


def _entries(pattern: ca.Sparsity, values: ca.MX, v_index: np.ndarray):
    """For a local matrix of sparsity ``pattern`` mapped over the copies (its nonzeros in
    the columns of ``values``): local rows (nnz,), global columns (nnz, copies), and where
    each entry sits in vec(values) (nnz, copies)."""
    r, c = (np.asarray(a, int) for a in pattern.get_triplet())
    copies = v_index.shape[1]
    src = np.arange(len(r) * copies).reshape(copies, len(r)).T
    return r, v_index[c, :], src, ca.vec(values)


def _nonzeros(M: ca.SX) -> ca.SX:
    return ca.vertcat(*M.nonzeros()) if M.nnz() else ca.SX(0, 1)


class StructuredDerivatives:
    """The NLP {x: w, p} made of ``pieces`` with ``ng`` constraints: ``nlp`` (x, p) -> (f, g),
    and its exact ``grad_f``, ``jac_g``, ``hess_lag``. ``compiler``: list of CasADi functions
    -> drop-in replacements (compiled), applied to every interval function at once."""

    def __init__(self, w: ca.MX, p: ca.MX, ng: int, pieces: list[Piece], compiler=None):
        nw = w.numel()
        wp = ca.vertcat(w, p)
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ng)
        local, patterns = zip(*(_interval_functions(piece) for piece in pieces))
        if compiler is not None:
            flat = compiler([fn for fns in local for fn in fns])
            local = [flat[4 * i:4 * i + 4] for i in range(len(pieces))]
        f_value = f_grad = ca.MX(0)
        values, grad = _Triplets((ng, 1)), _Triplets((nw, 1))
        g_jac, jac, hess = _Triplets((ng, 1)), _Triplets((ng, nw)), _Triplets((nw, nw))
        for piece, (value, first_f, first_g, second), (pG, pJ, pH) in zip(pieces, local, patterns):
            nv, copies = piece.v_index.shape
            vi = piece.v_index
            V = ca.reshape(wp[vi.ravel(order="F").tolist()], nv, copies)
            rows = piece.g_rows if piece.g_rows is not None else np.zeros((0, copies), int)
            weights = ca.reshape(lam_g[rows.ravel(order="F").tolist()], rows.shape[0], copies)
            F, Gv = value.map(copies, "serial")(V, *piece.args)
            f_value += ca.sum2(F)
            values.add(rows.T, np.zeros(rows.size), ca.vec(Gv))
            F, Gnz = first_f.map(copies, "serial")(V, *piece.args)
            f_grad += ca.sum2(F)
            Gv, Jnz = first_g.map(copies, "serial")(V, *piece.args)
            g_jac.add(rows.T, np.zeros(rows.size), ca.vec(Gv))
            Hnz = second.map(copies, "serial")(V, *piece.args, ca.repmat(lam_f, 1, copies), weights)
            _, gc, src, val = _entries(pG, Gnz, vi)
            keep = gc < nw
            grad.add(gc[keep], np.zeros(keep.sum()), val[src[keep].tolist()])
            r, jc, src, val = _entries(pJ, Jnz, vi)
            keep = jc < nw
            jac.add(rows[r, :][keep], jc[keep], val[src[keep].tolist()])
            r, hc, src, val = _entries(pH, Hnz, vi)
            hr = vi[r, :]
            keep = (hr < nw) & (hc < nw) & (hr <= hc)
            hess.add(hr[keep], hc[keep], val[src[keep].tolist()])
        self.nlp = ca.Function("nlp", [w, p], [f_value, ca.densify(values.matrix())],
                               ["x", "p"], ["f", "g"])
        self.grad_f = ca.Function("grad_f", [w, p], [f_grad, ca.densify(grad.matrix())],
                                  ["x", "p"], ["f", "grad_f_x"])
        self.jac_g = ca.Function("jac_g", [w, p], [ca.densify(g_jac.matrix()), jac.matrix()],
                                 ["x", "p"], ["g", "jac_g_x"])
        self.hess_lag = ca.Function("hess_lag", [w, p, lam_f, lam_g], [hess.matrix()],
                                    ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])

    def options(self) -> dict:
        """The NLP solver options that plug the derivatives in."""
        return {"grad_f": self.grad_f, "jac_g": self.jac_g, "hess_lag": self.hess_lag}


def _interval_functions(piece: Piece) -> tuple[list[ca.Function], tuple[ca.Sparsity, ...]]:
    """One copy's value (f, g), (f, grad f), (g, jac g) and Hessian of the Lagrangian (whole:
    the scatter keeps the global upper triangle; symmetric entries are one node after CSE),
    each derivative as the column of its nonzeros; and the local patterns of the three."""
    sigma = ca.SX.sym("sigma")
    f_loc = piece.f if piece.f is not None else ca.SX(0)
    g_loc = piece.g if piece.g is not None else ca.SX(0, 1)
    lam = ca.SX.sym("lam", g_loc.numel())
    G = ca.jacobian(f_loc, piece.v)
    J = ca.jacobian(g_loc, piece.v)
    H = ca.hessian(sigma * f_loc + ca.dot(lam, g_loc), piece.v)[0]
    ins = [piece.v, *piece.params]
    cse = {"cse": True}
    functions = [ca.Function("interval_value", ins, [f_loc, g_loc], cse),
                 ca.Function("interval_gradient", ins, [f_loc, _nonzeros(G)], cse),
                 ca.Function("interval_jacobian", ins, [g_loc, _nonzeros(J)], cse),
                 ca.Function("interval_hessian", [*ins, sigma, lam], [_nonzeros(H)], cse)]
    return functions, (G.sparsity(), J.sparsity(), H.sparsity())
