"""Integrate the model along a prescribed spool trajectory with a stiff adaptive integrator.

The pressure dynamics are stiff (time constants down to fractions of a millisecond where a
port opens), so a BDF method integrates them, on scaled states, with the energy books as
error-controlled quadratures: CVODES for the seed's valve (an ODE), IDAS for a chamber-fed one
(an index-1 DAE; its chamber pressures are algebraic variables). The same integrator replays
optimal controls, runs the feedforward guess and the MPC's plant (:func:`bundle_integrator`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from .capture import held, native_stderr_held
from .errors import ProblemError, SolveError
from .hysteresis import exact_commands, has_hysteresis, without_hysteresis
from .physics.bundle import BundleModel
from .physics.energy import ENERGY_KEYS
from .problem import Problem, as_problem
from .statics import check_rest_contraction
from .trajectory import Trajectory
from .validity import physical_warnings


#: The BDF order's limit of every integrator here (the feedforward's loose one aside). At rtol 1e-8
#: BDF of order up to 5 replays 1.1 to 2.9x faster than order 2 (median 1.7x over 46 problems: the
#: battery's 40 and the shipped OCPs under their feedforward controls; none failed, states within
#: 1.5e-4 of order 2's, scaled) and is the more accurate: figure2_chamber's supply energy is 1.1e-7
#: off a 1e-11 run, order 2's 4.4e-6 (``benchmarks/integrator_order.py``).
MAX_ORDER = 5
#: ... and where an integrator of MAX_ORDER fails, it runs again at this order: BDF of order <= 2
#: is A-stable (the hydraulic spring of a closed FAM on a mass is a stiff, lightly damped
#: oscillation, on which BDF3-5 can fail their error tests).
SAFE_ORDER = 2


def integrator_plugin(model: BundleModel) -> str:
    """The SUNDIALS integrator of a model: IDAS for a DAE (the chamber valve), CVODES for an ODE."""
    return "idas" if model.algebraics else "cvodes"


def bundle_integrator(model: BundleModel, name: str, grid, control, inputs: ca.SX, *,
                      time: ca.SX | None = None, rtol: float = 1e-8, atol: float = 1e-9,
                      quadratures: bool = True, max_steps: int = 500000,
                      quiet: bool = False, books_controlled: bool = True,
                      work_books: bool = False, max_order: int = MAX_ORDER) -> ca.Function:
    """The model's stiff integrator over ``grid`` [s]: CVODES for an ODE, IDAS for a DAE (the
    chamber pressures as algebraic variables). ``control(x, t)`` gives u [SI] as an expression
    of the state, the time symbol ``time`` and the symbols ``inputs`` (the integrator's ``u``
    input, piecewise constant: column k acts on (grid[k-1], grid[k]]). Works on scaled
    variables (x / scale, z / scale: tolerances then mean the same for Pa and m), the algebraic
    residual divided by its scale; quadratures: the energy rates [W] (:data:`ENERGY_KEYS`),
    and with ``work_books`` those of :data:`WORK_BOOKS` after them (only where asked: under the
    error control their kinks change the steps, so a replay that verifies an optimum keeps its own).
    ``max_order``: the BDF order's limit (:data:`MAX_ORDER`; :func:`run_robust` falls back to
    :data:`SAFE_ORDER`)."""
    nx, nz = len(model.states), len(model.algebraics)
    zx, za = ca.SX.sym("zx", nx), ca.SX.sym("za", nz)
    S, Sz = ca.DM(model.state_scale), ca.DM(model.algebraic_scale)
    x, y = zx * S, za * Sz
    u = control(x, time)
    dae = {"x": zx, "u": inputs, "ode": model.ode(x, y, u) / S}
    if time is not None:
        dae["t"] = time
    if nz:
        dae["z"] = za
        dae["alg"] = model.alg(x, y, u) / ca.DM(model.alg_scale)
    if quadratures:
        sig = model.signals(x=x, z=y, u=u)
        dae["quad"] = sig["power"]
        if work_books:   # (error-controlled too: a trapezoid over the output samples made
            dae["quad"] = ca.vertcat(                # them depend on how many were asked for)
                sig["power"], ca.fmax(sig["load_power"], 0.0), ca.fmax(sig["power_supply"], 0.0),
                ca.fmax(-sig["power_supply"], 0.0))
    opts = {"abstol": atol, "reltol": rtol, "max_num_steps": max_steps, "max_order": max_order}
    if quadratures:
        opts["quad_err_con"] = books_controlled
    if quiet:
        opts["show_eval_warnings"] = False
    times = [float(g) for g in np.atleast_1d(grid)]
    t0 = times[0] if len(times) > 1 else 0.0
    span = times[-1] - t0
    if nz and span > LONG_SPAN:
        opts["first_time"] = FIRST_TIME / span
    return ca.integrator(name, integrator_plugin(model), dae, t0, times, opts)


#: A simulation is integrated on at least this many evenly spaced points (and checked there).
VALIDITY_SAMPLES = 2001
#: IDAS finds its consistent start (IDACalcIC) from a trial time this far in [s] at most (CasADi's
#: ``first_time``, a fraction of the span): from its default, a 1000 s chamber run failed there.
FIRST_TIME = 1e-3
#: ... on spans longer than this [s] (shorter ones, every OCP's replay among them, keep CasADi's).
LONG_SPAN = 10.0
#: The one-sided books an integrator with quadratures accumulates after ENERGY_KEYS [J]: the
#: work delivered to the load while it is positive, and the supply energy drawn and returned.
WORK_BOOKS = ("positive_work", "supply_drawn", "supply_returned")




def run_robust(model: BundleModel, make, x0: np.ndarray, inputs: np.ndarray,
               u0: np.ndarray) -> dict:
    """:func:`run_integrator` on ``make(MAX_ORDER)`` (``make(max_order)`` builds the integrator
    of :func:`bundle_integrator`), and where that fails on ``make(SAFE_ORDER)``. Raises
    SolveError with the reason of the SAFE_ORDER run."""
    try:
        with native_stderr_held():     # (dropped when it fails: the retry is what counts)
            return run_integrator(model, make(MAX_ORDER), x0, inputs, u0)
    except SolveError:
        return run_integrator(model, make(SAFE_ORDER), x0, inputs, u0)


def run_integrator(model: BundleModel, F: ca.Function, x0: np.ndarray, inputs: np.ndarray,
                   u0: np.ndarray) -> dict:
    """Call an integrator of :func:`bundle_integrator` from ``x0`` [SI] (the algebraic
    variables start consistent with ``x0`` and the first control ``u0``); returns states
    ``x`` (nx, N) and algebraic variables ``z`` (nz, N) [SI] and the books ``q`` (nq, N) [J].
    Raises SolveError with the integrator's reason."""
    scale, zscale = model.state_scale, model.algebraic_scale
    z0 = model.solve_algebraic(np.asarray(x0, float)[:, None], np.asarray(u0, float)[:, None])[:, 0]
    try:
        out = F(x0=np.asarray(x0, float) / scale, z0=z0 / zscale if len(z0) else z0, u=inputs)
    except RuntimeError as exc:
        reason = str(exc).strip().splitlines()[-1]
        raise SolveError(f"the integrator failed: {reason}") from None
    result = {"x": np.array(out["xf"]) * scale[:, None]}
    result["z"] = np.array(out["zf"]) * zscale[:, None] if len(z0) else np.zeros((0, result["x"].shape[1]))
    result["q"] = np.array(out["qf"])
    return result


def affine_integrator(model: BundleModel, grid: np.ndarray, *, rtol: float = 1e-8,
                      atol: float = 1e-9, books_controlled: bool = True,
                      quiet: bool = False, work_books: bool = False,
                      max_order: int = MAX_ORDER) -> ca.Function:
    """The integrator over ``grid`` [s] for controls affine in time, ``u(t) = c0 + c1 t`` with
    (c0, c1) piecewise constant between grid points (the integrator's ``u`` input)."""
    nu = len(model.controls)
    c, t = ca.SX.sym("c", 2 * nu), ca.SX.sym("t")
    return bundle_integrator(model, "plant", grid, lambda x, time: c[:nu] + c[nu:] * time, c,
                             time=t, rtol=rtol, atol=atol, books_controlled=books_controlled,
                             quiet=quiet, work_books=work_books, max_order=max_order)


def integrate(model: BundleModel, x0: np.ndarray, grid: np.ndarray, coeffs: np.ndarray, *,
              rtol: float = 1e-8, atol: float = 1e-9, notes: list | None = None,
              work_books: bool = False, exact_hysteresis: bool = True
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integrate from ``x0`` [SI] over ``grid``; ``coeffs`` (2 nu, N): column k holds (c0, c1)
    of the control on (grid[k-1], grid[k]]. Returns states (nx, N) and algebraic variables
    (nz, N) [SI] and the energy books accumulated at every grid point (len(ENERGY_KEYS), N) [J],
    then, with ``work_books``, those of :data:`WORK_BOOKS` (3, N) [J]. BDF up to
    :data:`MAX_ORDER`, else :data:`SAFE_ORDER` (:func:`run_robust`). Where the integrator fails
    with the books under its error control, the run is integrated again with the states alone
    controlled (a note in ``notes``: a 3-unit MVS on a sharp seed valve met a NaN in the step
    the compression book's control chose, and runs without it). A dynamic spool's hysteresis
    is the exact sign (:mod:`~orv_ocp.hysteresis`): the model without it, under the equivalent
    commands on the grid refined by the spool's stick and reversal events (``exact_hysteresis``
    False: the model's own smooth stand-in, as an NLP has it)."""
    grid = np.asarray(grid, float)
    if exact_hysteresis and has_hysteresis(model):
        fine, equivalent, keep = exact_commands(model, x0, grid, coeffs)
        x, z, q = _halved_on_failure(without_hysteresis(model), x0, fine, equivalent, rtol,
                                     atol, notes, work_books)
        return x[:, keep], z[:, keep], q[:, keep]
    return _halved_on_failure(model, x0, grid, coeffs, rtol, atol, notes, work_books)


def _halved_on_failure(model, x0, grid, coeffs, rtol, atol, notes, work_books):
    """:func:`_integrate_once`; where it fails, each half of the grid on its own, the second
    from the first's end (recursively, down to one interval). CVODES with many output times
    keeps its history across the commands' jumps there: after a long step (a stuck spool, the
    pressures settled) the first step past a jump can fail its error test to the smallest step
    size, where an integrator started at the jump does not (casadi/casadi#3189)."""
    try:
        return _integrate_once(model, x0, grid, coeffs, rtol, atol, notes, work_books)
    except SolveError:
        if len(grid) <= 2:
            raise
    m = len(grid) // 2
    xa, za, qa = _halved_on_failure(model, x0, grid[:m + 1], coeffs[:, :m + 1], rtol, atol,
                                    notes, work_books)
    xb, zb, qb = _halved_on_failure(model, xa[:, -1], grid[m:], coeffs[:, m:], rtol, atol,
                                    notes, work_books)
    return (np.hstack([xa, xb[:, 1:]]), np.hstack([za, zb[:, 1:]]),
            np.hstack([qa, qb[:, 1:] + qa[:, -1:]]))


def _integrate_once(model, x0, grid, coeffs, rtol, atol, notes, work_books):
    """One integrator over ``grid`` (:func:`integrate`, whose fallbacks on the BDF order and on
    the books' error control are here)."""
    nu = len(model.controls)
    u0 = coeffs[:nu, 1] + coeffs[nu:, 1] * grid[0] if coeffs.shape[1] > 1 else coeffs[:nu, 0]
    try:
        with native_stderr_held():       # (CasADi's NaN warning of a failure handled here)
            out = run_robust(model, lambda order: affine_integrator(
                model, grid, rtol=rtol, atol=atol, work_books=work_books, max_order=order),
                x0, coeffs, u0)
    except SolveError as exc:
        # (quiet: the NaN the first attempt met is met again, and each is a warning line)
        F = affine_integrator(model, grid, rtol=rtol, atol=atol, books_controlled=False,
                              quiet=True, work_books=work_books, max_order=SAFE_ORDER)
        try:
            out = run_integrator(model, F, x0, coeffs, u0)
        except SolveError:
            raise exc from None
        if notes is not None:
            notes.append(f"the energy books were integrated without the integrator's error control "
                         f"on them (with it, {str(exc).split(': ', 1)[-1][:120]})")
    return out["x"], out["z"], out["q"]


@dataclass
class SimulationResult(Trajectory):
    """A simulated run: a :class:`~orv_ocp.trajectory.Trajectory` plus what produced it, and
    ``warnings``: its physical validity (:func:`~orv_ocp.validity.physical_warnings`)."""

    problem: Problem | None = None
    wall_time: float = 0.0
    warnings: list[str] = field(default_factory=list)
    integrator: str = "cvodes"

    def to_json(self) -> dict:
        """The result file (FORMAT.md)."""
        p = self.problem
        return {
            "problem": p.name, "system": p.system, "units": p.units, "command": "simulate",
            "status": "ok", "success": True,
            **self.trajectories(),
            "energy": self.energy,
            "energy_summary": self.energy_summary(),
            "solver": {"name": self.integrator, "iterations": None, "time_s": self.wall_time,
                       "return_status": "ok"},
            "warnings": list(self.warnings),
            "parameters": p.parameters(),
        }


def simulate(problem: Problem | str | Path, *, rtol: float = 1e-8, atol: float = 1e-9,
             model: BundleModel | None = None) -> SimulationResult:
    """Simulate a problem's ``[simulate]`` spool trajectory.

    ``problem``: a :class:`~orv_ocp.problem.Problem` or a path to a problem file.
    ``rtol``/``atol``: the integrator's tolerances on scaled states. ``model``: the model to
    use (default ``problem.model()``, the problem's own valve settings).
    """
    problem = as_problem(problem, "simulate")
    for name, value in (("rtol", rtol), ("atol", atol)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < 1:
            raise ValueError(f"{name} must be a number between 0 and 1 (got {value!r})")
    spec = problem.simulate
    if spec is None:
        raise ProblemError("[simulate] is required to simulate (missing)")
    model = model or problem.model()
    points = np.array(spec.points)
    grid = np.union1d(np.linspace(0.0, spec.duration, spec.samples), points[:, 0])
    # integrated on at least VALIDITY_SAMPLES points, whatever the output asks: the validity
    # checks see those (3 samples of a spool held open missed a cavitation 201 found)
    dense = np.union1d(grid, np.linspace(0.0, spec.duration, VALIDITY_SAMPLES))
    keep = np.searchsorted(dense, grid)
    coeffs = prescribed_controls(model, points, dense)

    s0 = points[0, 1:]
    pressure = np.array(spec.initial_pressure)
    rest = model.rest_contraction(pressure)
    check_rest_contraction(model, rest, "at [simulate]'s initial_pressure")
    x0 = model.state_vector(spool=s0, pressure=pressure, contraction=rest)
    start = time.perf_counter()
    notes = []
    states, algebraics, books = integrate(model, x0, dense, coeffs, rtol=rtol, atol=atol,
                                          notes=notes, work_books=True)
    wall = time.perf_counter() - start
    nu = len(model.controls)
    # the control in force on the interval that starts at each sample (the last repeats)
    follow = np.concatenate([coeffs[:, 1:], coeffs[:, -1:]], axis=1)
    controls = follow[:nu] + follow[nu:] * dense
    energy_t = {k: books[i] for i, k in enumerate(ENERGY_KEYS)}
    work = {k: float(books[len(ENERGY_KEYS) + i, -1]) for i, k in enumerate(WORK_BOOKS)}
    checked = Trajectory(model=model, t=dense, states=states, controls=controls,
                         energy_t=energy_t, algebraics=algebraics)
    run = SimulationResult(model=model, t=grid, states=states[:, keep], controls=controls[:, keep],
                           energy_t={k: v[keep] for k, v in energy_t.items()},
                           algebraics=algebraics[:, keep], problem=problem, wall_time=wall,
                           work_books=work, integrator=integrator_plugin(model))
    run.warnings = (physical_warnings(checked, max_spool_rate=problem.valve.max_spool_rate) + notes
                    + [w for w in [run.books_warning()] if w])
    return run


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
        coeffs[:nu, k], coeffs[nu:, k] = model.spool.prescribed(points[i, 1:], slope, seg_t[i])
    coeffs[:, 0] = coeffs[:, 1] if len(grid) > 1 else 0.0
    return coeffs


def replay(model: BundleModel, x0: np.ndarray, t_grid: np.ndarray, controls: np.ndarray,
           times: np.ndarray, *, rtol: float = 1e-8, atol: float = 1e-9,
           exact_hysteresis: bool = True):
    """Play piecewise-constant ``controls`` (nu, N) [SI] on ``t_grid`` (N + 1 times) into the
    plant from ``x0``; sample at ``times`` (sorted, within the grid, containing every grid
    point). Returns states (nx, len(times)), algebraic variables (nz, len(times)) and the
    energy books there (len(ENERGY_KEYS), len(times)). ``exact_hysteresis``: :func:`integrate`'s."""
    nu = len(model.controls)
    times = np.asarray(times, float)
    if exact_hysteresis and has_hysteresis(model):
        # the spool's events located on the control grid (not on every sample: 9x faster on
        # a 3 s, 100-interval replay at 2001 samples), the samples added to the refined grid
        held = np.zeros((2 * nu, len(t_grid)))
        held[:nu, 1:] = controls[:, :len(t_grid) - 1]
        held[:, 0] = held[:, 1]
        fine, equivalent, keep = exact_commands(model, x0, t_grid, held, samples=times)
        x, z, q = integrate(without_hysteresis(model), x0, fine, equivalent, rtol=rtol,
                            atol=atol)
        return x[:, keep], z[:, keep], q[:, keep]
    coeffs = np.zeros((2 * nu, len(times)))
    for i in range(1, len(times)):
        mid = 0.5 * (times[i - 1] + times[i])
        k = min(max(np.searchsorted(t_grid, mid) - 1, 0), controls.shape[1] - 1)
        coeffs[:nu, i] = controls[:, k]
    coeffs[:, 0] = coeffs[:, 1] if len(times) > 1 else 0.0
    return integrate(model, x0, times, coeffs, rtol=rtol, atol=atol,
                     exact_hysteresis=exact_hysteresis)


def interval_errors(model: BundleModel, t_grid: np.ndarray, states: np.ndarray,
                    controls: np.ndarray, *, rtol: float = 1e-8, atol: float = 1e-9) -> np.ndarray:
    """The local error of a discretised trajectory, interval by interval: each interval k
    integrated on its own, from the trajectory's state at ``t_grid[k]`` under its constant
    control ``controls[:, k]`` [SI], and the end state compared with ``states[:, k + 1]``; the
    largest scaled difference (state / its scale) per interval, (N,) (inf where the integrator
    failed). One integrator over the unit interval, t = t_k + h s, with (h, u) its parameters.

    Where the replay from t = 0 (:func:`replay`) deviates, this says *where the error is
    made*: an interval the grid does not resolve has a large local error, while intervals that
    only carry an earlier error forward (a closed unit holds whatever pressure it was left at)
    have small ones."""
    N = len(t_grid) - 1
    x0, U = np.asarray(states, float)[:, :N], np.asarray(controls, float)[:, :N]
    segments = [[(t_grid[k + 1] - t_grid[k], U[:, k])] for k in range(N)]
    if has_hysteresis(model):       # each interval's spool events, from its own start state
        for k in range(N):
            fine, eq, _ = exact_commands(model, x0[:, k], t_grid[k:k + 2],
                                         np.vstack([np.repeat(U[:, k:k + 1], 2, axis=1),
                                                    np.zeros((len(U), 2))]))
            segments[k] = [(fine[i] - fine[i - 1], eq[:len(U), i]) for i in range(1, len(fine))]
        model = without_hysteresis(model)
    nx, nz, nu = len(model.states), len(model.algebraics), len(model.controls)
    zx, za, p = ca.SX.sym("zx", nx), ca.SX.sym("za", nz), ca.SX.sym("p", 1 + nu)
    S, Sz = ca.DM(model.state_scale), ca.DM(model.algebraic_scale)
    h, u = p[0], p[1:]
    x, y = zx * S, za * Sz
    dae = {"x": zx, "p": p, "ode": h * model.ode(x, y, u) / S}
    if nz:
        dae["z"], dae["alg"] = za, model.alg(x, y, u) / ca.DM(model.alg_scale)
    opts = {"abstol": atol, "reltol": rtol, "max_num_steps": 100000, "show_eval_warnings": False}
    F = {order: ca.integrator("interval", integrator_plugin(model), dae, 0.0, 1.0,
                              {**opts, "max_order": order}) for order in (MAX_ORDER, SAFE_ORDER)}
    scale = model.state_scale
    errors = np.full(N, np.inf)
    first = np.array([segment[0][1] for segment in segments]).T
    z0 = model.solve_algebraic(x0, first) / model.algebraic_scale[:, None] if nz else None
    with held(2):           # (what SUNDIALS says of a failing interval: the inf is the finding)
        for k in range(N):  # one by one: a failing interval is itself the finding
            end = _interval_end(model, F, x0[:, k], None if z0 is None else z0[:, k],
                                segments[k], scale)
            if end is not None:
                err = float(np.max(np.abs(end - states[:, k + 1] / scale)))
                errors[k] = err if np.isfinite(err) else np.inf
    return errors


def _interval_end(model, F: dict, x0, z0, segments, scale):
    """The scaled end state of one interval integrated through its ``segments`` ((h, u): one,
    or a dynamic spool's stick and reversal pieces) from ``x0`` [SI] (``z0``: the scaled
    algebraic start of the first, None without algebraic variables); None where it fails."""
    x = np.asarray(x0, float) / scale
    for i, (h, u) in enumerate(segments):
        if z0 is None:
            z0 = []
        elif i:
            z0 = (model.solve_algebraic((x * scale)[:, None], np.asarray(u)[:, None])[:, 0]
                  / model.algebraic_scale)
        for order in (MAX_ORDER, SAFE_ORDER):
            try:
                x = np.array(F[order](x0=x, z0=z0, p=np.r_[h, u])["xf"]).ravel()
                break
            except RuntimeError:
                continue
        else:
            return None
    return x
