"""One implicit Radau IIA step as a plain SX function: no integrator plugin, so it code-generates.

The pressure dynamics are stiff (time constants near 0.1 ms), so an explicit step would need
microsecond steps; Radau IIA is L-stable. The stage equations are solved by a fixed number of
Newton iterations, unrolled into the expression graph (deterministic cost, no branches).
"""

from __future__ import annotations

import casadi as ca
import numpy as np


def radau_step(ode: ca.Function, scale: np.ndarray, h: float, *, degree: int = 3,
               substeps: int = 1, newton: int = 4) -> ca.Function:
    """``step(x, u) -> x(t + h)`` [SI] for the ODE ``ode(x, u)``, over ``substeps`` Radau IIA
    steps of ``degree`` stages each, Newton on scaled stage values."""
    nx, nu = ode.size1_in(0), ode.size1_in(1)
    tau = np.array(ca.collocation_points(degree, "radau"))
    C, D, _ = (np.array(m) for m in ca.collocation_coeff(tau))
    S = ca.DM(scale)
    u = ca.SX.sym("u", nu)
    dt = h / substeps
    # stage residual in scaled values z: sum_r C[r, j] z_r - dt f(S z_j) / S = 0
    z0, Z = ca.SX.sym("z0", nx), ca.SX.sym("Z", nx * degree)
    zs = [z0] + [Z[j * nx:(j + 1) * nx] for j in range(degree)]
    res = ca.vertcat(*[sum(C[r, j] * zs[r] for r in range(degree + 1)) - dt * ode(S * zs[j + 1], u) / S
                       for j in range(degree)])
    G = ca.Function("stages", [Z, z0, u], [res, ca.jacobian(res, Z)])
    # the Newton steps in MX with a QR linear solver node: compact generated C (casadi_qr)
    xm, um = ca.MX.sym("x", nx), ca.MX.sym("u", nu)
    z = xm / S
    for _ in range(substeps):
        stages = ca.repmat(z, degree, 1)
        for _ in range(newton):
            r, J = G(stages, z, um)
            stages = stages - ca.solve(J, r, "qr")
        zs = [z] + [stages[j * nx:(j + 1) * nx] for j in range(degree)]
        z = sum(float(D.ravel()[r]) * zs[r] for r in range(degree + 1))
    return ca.Function("radau_step", [xm, um], [S * z], ["x", "u"], ["x_next"])
