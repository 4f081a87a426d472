"""Initial guesses for the OCP: a feedforward from the static inverse of the force map,
simulated into a consistent trajectory.

Why: a fully pressurised unit with its supply port open has no gradient with respect to the
spool (no pressure drop, no flow change), so IPOPT started from a constant guess can stall far
from the optimum. The feedforward recruits units in order, holds the partial unit's pressure at
its static target with a pressure loop on the spool (fast; for a spool with dynamics, slowed to
what the spool and the grid follow: :func:`servo_gain`), and is integrated by CVODES; the
closed-loop trajectory (a solution of the plant's ODE under that law) is the state guess, and
the spool motion per interval the control guess.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .errors import SolveError
from .capture import native_stderr_held
from .hysteresis import without_stiction
from .simulate import SAFE_ORDER, bundle_integrator, run_integrator
from .statics import hold, rest_state
from .tasks import Task
from .transcription import CollocationNLP

PRESSURE_GAIN = 5.0       # full port opening for a 20 % (of supply) pressure error
SPOOL_TIME = 5e-3         # s, how fast the ideal spool follows its target in the loop
#: A spool with dynamics lags its command: the loop is kept this many times slower than the
#: spool's bandwidth, and no faster than the grid's longest interval resolves (at
#: PRESSURE_GAIN, the battery's loops ran at 850 to 1.65e5 1/s against a 1257 rad/s spool and
#: chattered: benchmarks/README.md "The feedforward's pressure loop")
SPOOL_MARGIN = 4.0


def feedforward_guess(task: Task, nlp: CollocationNLP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(X at the grid (nx, N+1), U (nu, N), X at the collocation points (nx, N, d)), SI."""
    model = task.model
    t_grid, t_col = nlp.t_grid, nlp.t_colloc
    times = np.union1d(t_grid, t_col.ravel())
    targets = _targets(task, times)
    gain = servo_gain(task, float(np.max(nlp.h)))
    try:
        states = _closed_loop(task, times, targets, gain)
    except RuntimeError:     # the loop could not be integrated: fall back to the static states
        states = np.stack([rest_state(model, hold(model, float(task.reference_at(t)), strict=False))
                           for t in times], axis=1)
    U = _controls(task, nlp, times, states, targets, gain)
    X, Xc = _arrange(states, times, t_grid, t_col)
    if model.spool.velocity_controlled:
        # the spool moves at U_k over interval k: put it on that line exactly
        per = len(model.spool.states_per_spool)
        for j in range(model.valve.spools):
            row = j * per
            X[row] = X[row, 0] + np.concatenate([[0.0], np.cumsum(U[j] * nlp.h)])
            Xc[row] = X[row, :-1, None] + U[j][:, None] * (t_col - t_grid[:-1, None])
    return X, U, Xc


def _arrange(states, times, t_grid, t_col):
    idx = {t: i for i, t in enumerate(times)}
    X = states[:, [idx[t] for t in t_grid]]
    Xc = np.stack([states[:, [idx[t] for t in t_col[:, j]]] for j in range(t_col.shape[1])], axis=2)
    return X, Xc


def _targets(task: Task, times: np.ndarray) -> np.ndarray:
    """Per time: [spool base positions (spools), target pressures (n), partial one-hot (n)]."""
    model = task.model
    n, spools = model.units, model.valve.spools
    out = np.zeros((spools + 2 * n, len(times)))
    for i, t in enumerate(times):
        st = hold(model, float(task.reference_at(t)), strict=False)
        out[:spools, i] = model.valve.holding_spools(st.partial)
        out[spools:spools + n, i] = st.pressure
        out[spools + n + st.partial, i] = 1.0
    return out


def servo_gain(task: Task, interval: float) -> float:
    """The pressure servo's gain [full opening per unit error over supply]: PRESSURE_GAIN, or
    less for a spool with dynamics: scaled by the ratio of the fastest rate wanted (the spool's
    bandwidth over SPOOL_MARGIN, and 1 / ``interval`` [s], the grid's longest) to the loop's
    rate at PRESSURE_GAIN (:func:`loop_rate`). That linear estimate is generous: at the small
    openings it gives, the clearance's leakage keeps the loop above the rate wanted (2 to 13x
    on tests/test_feedforward.py's tasks), yet 150 to 230x slower than at PRESSURE_GAIN,
    where it chattered."""
    bandwidth = task.model.spool.bandwidth
    if not np.isfinite(bandwidth):
        return PRESSURE_GAIN
    fastest = min(bandwidth / SPOOL_MARGIN, 1.0 / interval)
    return PRESSURE_GAIN * min(1.0, fastest / loop_rate(task, PRESSURE_GAIN))


def loop_rate(task: Task, gain: float, error: float = 0.05) -> float:
    """The servo loop's rate [1/s] at ``gain``: the partial unit's pressure rate per pressure
    error, the error ``error`` of the supply-to-tank span either way (charging, venting; the
    faster), at the static state holding the reference's median force, the spool where the servo
    puts it (its own lag left out), from the model's own ODE."""
    model = task.model
    times = np.linspace(0.0, task.settings.horizon, 201)
    st = hold(model, float(np.median(task.reference_at(times))), strict=False)
    n, k = model.units, st.partial
    delta = error * (model.supply_pressure - model.tank_pressure)
    row = model.valve.spools * len(model.spool.states_per_spool) + k     # as in _law
    onehot = [float(i == k) for i in range(n)]
    rates = []
    for sign in (1.0, -1.0):
        pressure = st.pressure.copy()
        pressure[k] -= sign * delta
        errors = [(st.pressure[i] - pressure[i]) / model.supply_pressure for i in range(n)]
        spools = [float(ca.DM(s)) for s in model.valve.servo_spools(
            model.valve.holding_spools(k), errors, onehot, gain)]
        x = model.state_vector(spool=spools, pressure=pressure,
                               contraction=model.rest_contraction(pressure))
        u = np.zeros(len(model.controls))
        z = model.solve_algebraic(x[:, None], u[:, None])[:, 0]
        rates.append(float(np.array(model.ode(x, z, u)).ravel()[row]) / (sign * delta))
    return max(max(rates), 1e-12)


def _law(task: Task, x, r, gain: float = PRESSURE_GAIN):
    """The feedforward's control law u(x, targets) as a CasADi expression."""
    model = task.model
    n, spools = model.units, model.valve.spools
    ps = model.supply_pressure
    per = len(model.spool.states_per_spool)
    pressure = [x[spools * per + k] for k in range(n)]
    base, target, onehot = r[:spools], r[spools:spools + n], r[spools + n:]
    errors = [(target[k] - pressure[k]) / ps for k in range(n)]
    wanted = model.valve.servo_spools([base[j] for j in range(spools)], errors,
                                      [onehot[k] for k in range(n)], gain)
    spool = [x[j * per] for j in range(spools)]
    if model.spool.velocity_controlled:
        vmax = model.spool.max_rate
        return ca.vertcat(*[vmax * ca.tanh((wanted[j] - spool[j]) / (SPOOL_TIME * vmax))
                            for j in range(spools)])
    bound = task.settings.command_bound
    return ca.vertcat(*[ca.fmin(ca.fmax(wanted[j] / model.spool.gain, -bound), bound)
                        for j in range(spools)])


def _closed_loop(task: Task, times: np.ndarray, targets: np.ndarray, gain: float) -> np.ndarray:
    # (a dynamic spool's friction without its stiction: a servo loop on a spool that sticks
    # hunts in a stick-slip cycle, and the guess chatters: 9 to 21 sign flips of its velocity
    # against 4 at most)
    model = without_stiction(task.model)
    r = ca.SX.sym("r", targets.shape[0])
    x0, law = task.x0, ca.Function("law", [model.x, r], [_law(task, model.x, r, gain)])
    try:
        with native_stderr_held():      # (a failure is handled: the static states)
            # (BDF order <= 2: at this loose tolerance order 5 saved no measurable time on 16
            # battery cases, and it would move every guess, and with it IPOPT's paths)
            F = bundle_integrator(model, "feedforward", times, lambda x, t: _law(task, x, r, gain),
                                  r, rtol=1e-4, atol=1e-6, quadratures=False, quiet=True,
                                  max_order=SAFE_ORDER)
            return run_integrator(model, F, x0, targets,
                                  np.array(law(x0, targets[:, 0])).ravel())["x"]
    except SolveError as exc:
        raise RuntimeError(str(exc)) from None


def _controls(task, nlp, times, states, targets, gain) -> np.ndarray:
    model = task.model
    N = len(nlp.t_grid) - 1
    nu = len(model.controls)
    U = np.zeros((nu, N))
    idx = {t: i for i, t in enumerate(times)}
    if model.spool.velocity_controlled:
        per = len(model.spool.states_per_spool)
        for k in range(N):
            a, b = idx[nlp.t_grid[k]], idx[nlp.t_grid[k + 1]]
            U[:, k] = (states[::per, b][:nu] - states[::per, a][:nu]) / nlp.h[k]
        lo, hi = model.spool.control_bounds
        return np.clip(U, lo, hi)
    x, r = ca.SX.sym("x", len(model.states)), ca.SX.sym("r", targets.shape[0])
    law = ca.Function("law", [x, r], [_law(task, x, r, gain)])
    for k in range(N):
        cols = [idx[t] for t in nlp.t_colloc[k]]
        U[:, k] = np.mean([np.array(law(states[:, c], targets[:, c])).ravel() for c in cols], axis=0)
    return U
