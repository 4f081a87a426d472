"""Integrate the model along a prescribed spool trajectory with a stiff adaptive integrator.

The pressure dynamics are stiff (time constants down to fractions of a millisecond where a
port opens), so CVODES (BDF, Newton) integrates them, on scaled states, with the energy
books as error-controlled quadratures. The same integrator replays optimal controls.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .errors import ProblemError, SolveError
from .physics.bundle import BundleModel
from .physics.energy import ENERGY_KEYS
from .physics.spool import IdealSpool
from .problem import Problem, load
from .trajectory import Trajectory


def affine_integrator(model: BundleModel, grid: np.ndarray, *, rtol: float = 1e-8,
                      atol: float = 1e-9) -> ca.Function:
    """CVODES over ``grid`` [s] for controls affine in time, ``u(t) = c0 + c1 t`` with
    (c0, c1) piecewise constant between grid points (the integrator's ``u`` input, column k
    acting on (grid[k-1], grid[k]]). States are scaled by the model's scales (tolerances then
    mean the same for Pa and m); quadratures: the energy rates [W]."""
    nu = len(model.controls)
    z = ca.SX.sym("z", len(model.states))
    c = ca.SX.sym("c", 2 * nu)
    t = ca.SX.sym("t")
    scale = ca.DM(model.state_scale)
    x = z * scale
    u = c[:nu] + c[nu:] * t
    dae = {"x": z, "u": c, "t": t, "ode": model.ode(x, u) / scale,
           "quad": model.signals(x=x, u=u)["power"]}
    # BDF of order <= 2 is A-stable: the hydraulic spring of a closed FAM on a mass is a stiff,
    # lightly damped oscillation, on which BDF3-5 fail their error tests.
    opts = {"abstol": atol, "reltol": rtol, "quad_err_con": True, "max_num_steps": 500000,
            "max_order": 2}
    return ca.integrator("plant", "cvodes", dae, float(grid[0]), [float(g) for g in grid], opts)


def integrate(model: BundleModel, x0: np.ndarray, grid: np.ndarray, coeffs: np.ndarray, *,
              rtol: float = 1e-8, atol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Integrate from ``x0`` [SI] over ``grid``; ``coeffs`` (2 nu, N): column k holds (c0, c1)
    of the control on (grid[k-1], grid[k]]. Returns states (nx, N) [SI] and the energy books
    accumulated at every grid point (7, N) [J]."""
    F = affine_integrator(model, grid, rtol=rtol, atol=atol)
    scale = model.state_scale
    try:
        out = F(x0=x0 / scale, u=coeffs)
    except RuntimeError as exc:
        reason = str(exc).strip().splitlines()[-1]
        raise SolveError(f"the integrator failed: {reason}") from None
    return np.array(out["xf"]) * scale[:, None], np.array(out["qf"])


@dataclass
class SimulationResult(Trajectory):
    """A simulated run: a :class:`~orv_ocp.trajectory.Trajectory` plus what produced it."""

    problem: Problem | None = None
    wall_time: float = 0.0

    def to_json(self) -> dict:
        """The result file (FORMAT.md)."""
        p = self.problem
        return {
            "problem": p.name, "system": p.system, "units": p.units, "command": "simulate",
            "status": "ok", "success": True,
            **self.trajectories(),
            "energy": self.energy,
            "energy_summary": self.energy_summary(),
            "solver": {"name": "cvodes", "iterations": None, "time_s": self.wall_time,
                       "return_status": "ok"},
            "parameters": p.parameters(),
        }


def simulate(problem: Problem | str | Path, *, rtol: float = 1e-8, atol: float = 1e-9,
             model: BundleModel | None = None) -> SimulationResult:
    """Simulate a problem's ``[simulate]`` spool trajectory.

    ``problem``: a :class:`~orv_ocp.problem.Problem` or a path to a problem file.
    ``rtol``/``atol``: the integrator's tolerances on scaled states. ``model``: the model to
    use (default ``problem.model()``, the problem's own valve settings).
    """
    if not isinstance(problem, Problem):
        problem = load(problem)
    spec = problem.simulate
    if spec is None:
        raise ProblemError("[simulate] is required to simulate (missing)")
    model = model or problem.model()
    points = np.array(spec.points)
    grid = np.union1d(np.linspace(0.0, spec.duration, spec.samples), points[:, 0])
    coeffs = prescribed_controls(model, points, grid)

    s0 = points[0, 1:]
    pressure = np.array(spec.initial_pressure)
    x0 = model.state_vector(spool=s0, pressure=pressure,
                            contraction=model.rest_contraction(pressure))
    start = time.perf_counter()
    states, books = integrate(model, x0, grid, coeffs, rtol=rtol, atol=atol)
    wall = time.perf_counter() - start
    nu = len(model.controls)
    # the control in force on the interval that starts at each sample (the last repeats)
    follow = np.concatenate([coeffs[:, 1:], coeffs[:, -1:]], axis=1)
    controls = follow[:nu] + follow[nu:] * grid
    energy_t = {k: books[i] for i, k in enumerate(ENERGY_KEYS)}
    return SimulationResult(model=model, t=grid, states=states, controls=controls,
                            energy_t=energy_t, problem=problem, wall_time=wall)


def prescribed_controls(model: BundleModel, points: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Control coefficients (2 nu, N) that make the spools follow the piecewise-linear
    ``points`` rows [t, s_1, ...]: an ideal spool's velocity is the segment's slope; a dynamic
    spool's command is the target position over the gain, ``u = s_ref(t) / K_v``."""
    nu = len(model.controls)
    coeffs = np.zeros((2 * nu, len(grid)))
    seg_t = points[:, 0]
    for k in range(1, len(grid)):
        mid = 0.5 * (grid[k - 1] + grid[k])
        i = min(max(np.searchsorted(seg_t, mid) - 1, 0), len(seg_t) - 2)
        slope = (points[i + 1, 1:] - points[i, 1:]) / (seg_t[i + 1] - seg_t[i])
        if isinstance(model.spool, IdealSpool):
            coeffs[:nu, k] = slope
        else:
            gain = model.spool.gain
            coeffs[:nu, k] = (points[i, 1:] - slope * seg_t[i]) / gain
            coeffs[nu:, k] = slope / gain
    coeffs[:, 0] = coeffs[:, 1] if len(grid) > 1 else 0.0
    return coeffs


def replay(model: BundleModel, x0: np.ndarray, t_grid: np.ndarray, controls: np.ndarray,
           times: np.ndarray, *, rtol: float = 1e-8, atol: float = 1e-9):
    """Play piecewise-constant ``controls`` (nu, N) [SI] on ``t_grid`` (N + 1 times) into the
    plant from ``x0``; sample at ``times`` (sorted, within the grid, containing every grid
    point). Returns states (nx, len(times)) and the energy books there (7, len(times))."""
    nu = len(model.controls)
    times = np.asarray(times, float)
    coeffs = np.zeros((2 * nu, len(times)))
    for i in range(1, len(times)):
        mid = 0.5 * (times[i - 1] + times[i])
        k = min(max(np.searchsorted(t_grid, mid) - 1, 0), controls.shape[1] - 1)
        coeffs[:nu, i] = controls[:, k]
    coeffs[:, 0] = coeffs[:, 1] if len(times) > 1 else 0.0
    return integrate(model, x0, times, coeffs, rtol=rtol, atol=atol)
