"""Receding-horizon force tracking in closed loop against the plant (CVODES, or IDAS for a
chamber-fed valve's DAE).

Two solver paths for the same task: ``"rti"`` (the embedded step of :mod:`.rti`, the one that
code-generates) and ``"ipopt"`` (the collocation NLP over the horizon, with the RTI's
guidance term, warm-started from the previous step's primal and dual solution shifted by one
sample). The plant may differ from the controller's model (``[mpc.plant]``: dotted
problem keys, as in a sweep), and pressures may be measured with noise.

A step whose solve fails is recorded, and a run with any such step is reported failed
(``success`` false, the status names the steps and the solver's status): the QP gave no finite
step, or IPOPT did not converge (the fallback, holding the spool, is applied), or the QP's step
went beyond its bounds (it is applied clipped to them: the applied controls never leave their
bounds, nor an ideal spool its travel).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..checks import Section
from ..errors import ProblemError
from ..physics.bundle import BundleModel
from ..physics.energy import ENERGY_KEYS
from ..problem import Problem, as_problem, from_dict
from ..reference import Reference, parse_reference, peak
from ..hysteresis import exact_commands, has_hysteresis, without_hysteresis, without_stiction
from ..simulate import bundle_integrator, integrate, run_robust
from ..sizing import Sizing, sizing
from ..solve import SUCCESS, TRACKING_WARNING, Solver, shaped
from ..statics import check_reach, flow_warnings, hold, rest_state
from ..sweep import apply
from ..tasks import build_task, parse_settings
from ..trajectory import Trajectory
from ..validity import physical_warnings
from .rti import RTISettings, build_rti_step, hold_spools, one_sided_mask

SOLVERS = ("rti", "ipopt")


@dataclass(frozen=True)
class MPCSettings:
    """The validated ``[mpc]`` table, SI units."""

    duration: float
    rti: RTISettings
    reference: Reference
    solver: str
    noise_pressure: float
    seed: int
    plant: dict


MPC_KEYS = ("duration", "reference", "horizon", "sample_time", "force_scale", "rate_weight",
            "guidance_weight", "radau_degree", "newton_iterations", "plant", "solver",
            "noise_pressure", "seed")


def parse_mpc(problem: Problem) -> MPCSettings:
    """Read ``[mpc]`` of a problem (the one it was loaded with, if any)."""
    if problem.mpc is not None:
        return problem.mpc
    raw = problem.raw.get("mpc")
    if raw is None:
        raise ProblemError("[mpc] is required for MPC (missing)")
    sec = Section("mpc", raw, keys=MPC_KEYS)
    if not problem.model_has_force:
        raise ProblemError(f"[mpc] needs a load with a force (got [load] kind = {problem.load.kind!r})")
    duration = sec.positive("duration", "time")
    reference = parse_reference(sec.raw("reference"), problem.source.parent if problem.source else None,
                                "mpc.reference", horizon=duration)
    rti = RTISettings(
        horizon=sec.integer("horizon", 20, minimum=1, maximum=200),
        sample_time=sec.positive("sample_time", "time", "1 ms"),
        force_scale=sec.positive("force_scale", "force", max(peak(reference, duration), 1.0)),
        rate_weight=sec.nonnegative("rate_weight", "dimensionless", 1e-2),
        guidance_weight=sec.nonnegative("guidance_weight", "dimensionless", RTISettings.guidance_weight),
        degree=sec.integer("radau_degree", 2, minimum=1, maximum=9),
        newton=sec.integer("newton_iterations", 3, minimum=1, maximum=20),
    )
    samples = duration / rti.sample_time
    if round(samples) < 1 or abs(samples - round(samples)) > 1e-9 * max(samples, 1.0):
        raise ProblemError(f"[mpc] duration = {duration:.6g} s must be a whole number (at least 1) "
                           f"of sample_time = {rti.sample_time:.6g} s (got {samples:.6g} samples)")
    plant = sec.raw("plant", {})
    if not isinstance(plant, dict):
        raise ProblemError(f"[mpc.plant] must be a table of dotted problem keys (got {plant!r})")
    for key, value in plant.items():      # (what the plant may not change, said before it is built)
        if key.split(".")[0] in ("mpc", "ocp", "simulate"):
            raise ProblemError(f"[mpc.plant] {key} = {value!r}: the plant takes the physical "
                               f"problem's keys only, not the controller's or a task's ({key.split('.')[0]}.*)")
        if key in PLANT_KEPT:
            raise ProblemError(f"[mpc.plant] {key} = {value!r}: the plant must keep the system, "
                               f"units, spool and load kind, as the controller's model has them")
    settings = MPCSettings(duration=duration, rti=rti, reference=reference,
                           solver=sec.choice("solver", SOLVERS, "rti"),
                           noise_pressure=sec.nonnegative("noise_pressure", "pressure", 0.0),
                           seed=sec.integer("seed", 0, minimum=0), plant=dict(plant))
    sec.done()
    return settings


def plant_step(model: BundleModel, h: float, *, rtol: float = 1e-7, atol: float = 1e-9):
    """The plant over one sample with the control held (CVODES for an ODE, IDAS for the
    chamber-fed valve's DAE, from algebraic variables consistent with x0 and u):
    ``step(x0, u) -> (x(h) [SI], the energy books over the sample [J])``. A dynamic spool's
    hysteresis is the exact sign (:mod:`~orv_ocp.hysteresis`): the model without it under the
    equivalent command, and where the spool sticks or reverses within the sample, the sample
    integrated in those pieces (:func:`~orv_ocp.simulate.integrate`)."""
    exact = has_hysteresis(model)
    plant = without_hysteresis(model) if exact else model
    nu = len(model.controls)
    u = ca.SX.sym("u", nu)
    built = {}

    def make(order):
        if order not in built:
            built[order] = bundle_integrator(plant, "plant", h, lambda x, t: u, u, rtol=rtol,
                                             atol=atol, max_order=order)
        return built[order]

    def step(x0, u0):
        x0, u0 = np.asarray(x0, float).ravel(), np.asarray(u0, float).ravel()
        if exact:
            grid = np.array([0.0, h])
            held = np.vstack([np.repeat(u0[:, None], 2, axis=1), np.zeros((nu, 2))])
            fine, equivalent, _ = exact_commands(model, x0, grid, held)
            if len(fine) > 2:           # it sticks or reverses within the sample
                x, _, q = integrate(model, x0, grid, held, rtol=rtol, atol=atol)
                return x[:, -1], q[:, -1]
            u0 = equivalent[:nu, 1]
        out = run_robust(plant, make, x0, u0[:, None], u0)
        return out["x"][:, -1], out["q"][:, -1]

    return step


@dataclass
class ClosedLoop(Trajectory):
    """A closed-loop run: the plant's trajectory, the reference, and the controller's record."""

    problem: Problem | None = None
    force_ref: np.ndarray | None = None
    step_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    qp_failures: int = 0
    solver: str = "rti"
    warnings: list[str] = field(default_factory=list)
    sample_time: float | None = None
    failed_steps: list = field(default_factory=list)
    sizing: Sizing | None = None
    #: [mpc.plant]: the plant's departures from the controller's model (dotted keys to values)
    plant: dict = field(default_factory=dict)

    @property
    def tracking_rmse(self) -> float:
        return float(np.sqrt(np.mean((self.signals["force"][0][1:] - self.force_ref[1:]) ** 2)))

    @property
    def success(self) -> bool:
        """True when every step's solve succeeded (no fallback was applied)."""
        return not self.failed_steps

    @property
    def status(self) -> str:
        """``"ok"``, or which steps failed, the first one's time and the solver's status."""
        if not self.failed_steps:
            return "ok"
        t, why = self.failed_steps[0]
        return (f"failed: {len(self.failed_steps)} of {len(self.step_times)} steps' solves failed "
                f"(the first at t = {t:.4g} s: {why})")

    def to_json(self) -> dict:
        p = self.problem
        st = self.step_times
        return {
            "problem": p.name, "system": p.system, "units": p.units, "command": "mpc",
            "status": self.status, "success": self.success, **self.trajectories(),
            "force_ref": self.force_ref.tolist(), "tracking_rmse": self.tracking_rmse,
            "energy": self.energy, "energy_summary": self.energy_summary(),
            "mpc": {"step_time_s": {"median": float(np.median(st)), "p95": float(np.percentile(st, 95)),
                                    "max": float(np.max(st))},
                    "solver": self.solver, "qp_failures": self.qp_failures, "steps": int(len(st))},
            "solver": {"name": self.solver, "iterations": None, "time_s": float(np.sum(st)),
                       "return_status": self.failed_steps[0][1] if self.failed_steps else "ok"},
            "sizing": self.sizing.to_json() if self.sizing else None,
            "warnings": list(self.warnings),
            "parameters": p.parameters(),      # the controller's model
            "plant": {"mismatch": dict(self.plant),
                      "parameters": self.model.parameters if self.plant else None},
        }




#: What a plant mismatch may not change (the controller's model and the plant share their states).
PLANT_KEPT = ("system", "units", "valve.spool", "load.kind")
#: [ocp] keys of the file's own task that the IPOPT MPC's horizon NLP does not take.
OCP_TASK_ONLY = ("grid", "end", "tolerance", "energy_weight", "refinements", "continuation",
                 "objective_scale", "verify_tolerance")


class MPC:
    """Receding-horizon force tracking of ``problem`` (its ``[mpc]`` table)."""

    def __init__(self, problem: Problem, settings: MPCSettings | None = None, *,
                 solver: str | None = None):
        self.problem = problem = as_problem(problem, "MPC")
        self.settings = s = settings or parse_mpc(problem)
        self.solver = solver or s.solver
        if self.solver not in SOLVERS:
            raise ProblemError(f"solver must be one of 'rti', 'ipopt' (got {self.solver!r})")
        # (a dynamic spool's friction stand-in without its stiction: linearised where a spool
        # sticks, the sticking one answers no command at all, and the step would never move it)
        self.model = without_stiction(problem.model())
        check_reach(self.model, s.reference, s.duration, section="mpc")
        N, h = s.rti.horizon, s.rti.sample_time
        self.horizon_times = h * np.arange(1, N + 1)
        if self.solver == "rti":
            self.step_function = build_rti_step(self.model, s.rti)
        else:
            # the file's [ocp] gives the bounds, command bound, smoothing and IPOPT options; not
            # what belongs to its own task's horizon (a grid of its times, an end state imposed
            # on every step's horizon) nor to its solve strategy
            ocp = {k: v for k, v in problem.raw.get("ocp", {}).items() if k not in OCP_TASK_ONLY}
            ocp.update(objective="force-tracking", horizon=N * h, intervals=N, degree=2,
                       # a placeholder (each step passes its own), held at rest like F_ref(0)
                       reference={"kind": "sine", "mean": float(s.reference(0.0)),
                                  "amplitude": 0.0, "frequency": 0.0},
                       initial="reference", feedforward=False, rate_weight=s.rti.rate_weight,
                       force_scale=s.rti.force_scale)
            if "pressure_max" not in ocp:       # a load can pump a unit above supply: the
                ps, pt = problem.supply_pressure, problem.tank_pressure    # measured state
                ocp["pressure_max"] = ps + (ps - pt)                        # must stay feasible
            if not problem.smoothing_free:      # the NLP's own smoothing for a sharp valve
                ocp.update(crossflow_gate=problem.valve.crossflow_gate,
                           crossflow_width=problem.valve.crossflow_width, opening_smoothing=0.0)
            task = build_task(problem, dataclasses.replace(parse_settings(problem, ocp),
                                                           stiction=0.0))   # (as the RTI's)
            task = dataclasses.replace(task, ocp=dataclasses.replace(
                task.ocp, lagrange=_guided(task, s.rti.guidance_weight, N * h, s.rti.one_sided)))
            # (a step's iteration cap, unless the file's [ocp.solver] sets its own)
            self.nlp_solver = Solver(task, options={k: v for k, v in {"max_iter": 100}.items()
                                                    if k not in task.settings.solver})
            nx = len(self.model.states)      # X_0 = the measurement, whatever it is
            self.nlp_solver.nlp.lbw[:nx], self.nlp_solver.nlp.ubw[:nx] = -np.inf, np.inf
        self.warm = None
        self.u_prev = None
        self.last_status = ""

    def initial_state(self) -> np.ndarray:
        return rest_state(self.model, hold(self.model, float(self.settings.reference(0.0))))

    def step(self, x: np.ndarray, t: float) -> tuple[np.ndarray, bool]:
        """The control to apply at time t [s] from the measured state x; and whether the
        solver's step was good (False: the fallback, holding the spool, was applied)."""
        x = shaped("x", x, (len(self.model.states),), f"(the states {', '.join(self.model.state_names)})")
        if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)):
            raise ValueError(f"t must be a time in seconds, a number (got {t!r})")
        ref = np.asarray(self.settings.reference(t + self.horizon_times), float)
        nu = len(self.model.controls)
        if self.solver == "rti":
            w = np.zeros(self.settings.rti.horizon * nu) if self.warm is None else self.warm
            u, w_next, ok = self.step_function(x, ref, w)
            self.warm = np.array(w_next).ravel()
            code = float(ok)
            self.last_status = {1.0: "", 0.0: "the QP gave no finite step: the spool held"}.get(
                code, "the QP's step went beyond its bounds (qrqp at its iteration limit): clipped to them")
            return np.array(u).ravel(), code == 1.0
        nlp = self.nlp_solver.nlp
        rc = np.asarray(self.settings.reference(t + nlp.t_colloc), float)[None]
        rg = ref[None]
        finite = np.all(np.isfinite(x))
        sol = self.nlp_solver.solve(x0=x, reference=(rc, rg), verify=False, u_prev=self.u_prev,
                                    warm_start=self.warm) if finite else None
        self.last_status = sol.stats["return_status"] if sol is not None else "the measured state is not finite"
        if sol is None or self.last_status not in SUCCESS:     # (a step is never replayed)
            self.warm = None                   # start the next step afresh
            return self._hold(x), False
        self.warm = shift_warm_start(nlp, sol)
        # the rate term's u_prev: the plan's next control, so (as in the RTI) only changes
        # within the horizon cost, not the departure from the plan of one sample ago
        self.u_prev = sol.controls_grid[:, min(1, nlp.layout.intervals - 1)]
        return sol.controls_grid[:, 0], True

    def _hold(self, x: np.ndarray) -> np.ndarray:
        """The fallback: the control that holds each spool where it is (0 if not finite)."""
        return self.model.holding_controls(x)


def _guided(task, weight: float, horizon: float, one_sided: bool = True) -> ca.Function:
    """The task's Lagrange integrand plus the RTI's guidance (:func:`.rti.hold_spools`):
    ``(weight / T) * sum_j (m_j (s_j - s_hold_j(x, F_ref)) / w)^2``, a pull of each spool towards
    where the static inverse of the force map holds the reference (where no flow responds to
    the spool it is the only gradient); ``m_j`` is the RTI's one-sided mask
    (:func:`.rti.one_sided_mask`, of the force here and now) or 1 (``one_sided`` false); its
    mean over the horizon is the RTI's term."""
    model = task.model
    x, z, u, r = model.x, model.z, model.u, ca.SX.sym("r")
    per = len(model.spool.states_per_spool)
    spools = ca.vertcat(*[x[j * per] for j in range(model.valve.spools)])
    target = hold_spools(model, x, r)
    pull = (spools - target) / model.valve.ports.port_width
    if one_sided:       # as the RTI's: where the spool is short of it on the force's side
        force = model.signals(x=x, z=z, u=u)["force"]
        pull = pull * one_sided_mask(model, r - force, target - spools, task.settings.force_scale)
    return ca.Function("L", [x, z, u, r],
                       [task.ocp.lagrange(x, z, u, r) + weight / horizon * ca.sumsqr(pull)])


def shift_warm_start(nlp, sol) -> dict:
    """The next sample's warm start from this one's solution: primal and dual values moved
    one interval earlier (the horizon recedes by one sample), the last interval repeated
    from the end state; for :meth:`~orv_ocp.solve.Solver.solve` ``warm_start``."""
    lay = nlp.layout
    N, B, nx = lay.intervals, lay.block, lay.nx

    def shift(v: np.ndarray, fresh_last) -> np.ndarray:
        blocks = v[:B * N].reshape(N, B)
        last = blocks[-1].copy() if fresh_last is None else fresh_last(blocks[-1], v[B * N:])
        return np.concatenate([blocks[1:].ravel(), last, v[B * N:]])

    def end_block(block, x_end):            # states at the end, the same control and algebraics
        out = block.copy()
        out[:nx] = x_end
        xc = slice(nx + lay.nu, nx + lay.nu + nx * lay.degree)
        out[xc] = np.tile(x_end, lay.degree)
        return out

    lam_g = np.asarray(sol.dual_g, float)
    m = (len(lam_g) - nx - _terminal_rows(nlp)) // N
    rows = lam_g[nx:nx + m * N].reshape(N, m)
    lam_g = np.concatenate([lam_g[:nx], rows[1:].ravel(), rows[-1], lam_g[nx + m * N:]])
    return {"x0": shift(np.asarray(sol.primal, float), end_block),
            "lam_x0": shift(np.asarray(sol.dual_x, float), None), "lam_g0": lam_g}


def _terminal_rows(nlp) -> int:
    terminal = nlp.ocp.terminal
    return 0 if terminal is None else int(terminal.size1_out(0))


def _check_step(step: ca.Function, mpc: "MPC") -> None:
    """ValueError unless ``step`` takes (x, ref, w) and gives (u, w_next, qp_ok) of this MPC's
    sizes (a library generated for another horizon ran, its inputs broadcast)."""
    nx, nu = len(mpc.model.states), len(mpc.model.controls)
    N = mpc.settings.rti.horizon
    want_in, want_out = (nx, N, N * nu), (nu, N * nu, 1)
    try:
        have_in = tuple(step.numel_in(i) for i in range(step.n_in()))
        have_out = tuple(step.numel_out(i) for i in range(step.n_out()))
    except AttributeError:
        raise ValueError(f"step_function must be a casadi.Function (got {type(step).__name__})") from None
    if have_in != want_in or have_out != want_out:
        raise ValueError(f"step_function must take (x, ref, w) of sizes {want_in} and give (u, w_next, "
                         f"qp_ok) of sizes {want_out}, this problem's (got {have_in} and {have_out}: "
                         f"generated for another problem or horizon?)")


def run_closed_loop(problem: Problem, *, solver: str | None = None,
                    settings: MPCSettings | None = None,
                    step_function: ca.Function | None = None) -> ClosedLoop:
    """Simulate the MPC against the plant for ``[mpc] duration``; ``step_function`` replaces
    the RTI step (e.g. ``casadi.external`` of its generated library)."""
    problem = as_problem(problem, "run_closed_loop")
    mpc = MPC(problem, settings, solver=solver)
    if step_function is not None:
        _check_step(step_function, mpc)
        mpc.step_function = step_function
    s = mpc.settings
    plant_problem = from_dict(apply(problem.raw, s.plant), source=problem.source) if s.plant else problem
    plant_model = plant_problem.model()
    kept = (plant_problem.system, plant_problem.units, plant_problem.valve.spool,
            plant_problem.load.kind) == (problem.system, problem.units, problem.valve.spool,
                                         problem.load.kind)
    if not kept or len(plant_model.states) != len(mpc.model.states):
        changed = {k: v for k, v in s.plant.items() if k in PLANT_KEPT} or s.plant
        raise ProblemError(f"[mpc.plant] must keep the system, units, spool and load kind, as the "
                           f"controller's model has them (got {', '.join(f'{k} = {v!r}' for k, v in changed.items())})")
    step = plant_step(plant_model, s.rti.sample_time)
    rng = np.random.default_rng(s.seed)
    steps = int(round(s.duration / s.rti.sample_time))
    x = mpc.initial_state()
    pidx = [mpc.model.index(f"pressure_{k + 1}") for k in range(mpc.model.units)]
    states, controls, books, times = [x], [], [np.zeros(len(ENERGY_KEYS))], []
    failed = []
    for k in range(steps):
        measured = x.copy()
        if s.noise_pressure > 0:
            measured[pidx] += rng.normal(0.0, s.noise_pressure, len(pidx))
        start = time.perf_counter()
        u, ok = mpc.step(measured, k * s.rti.sample_time)
        times.append(time.perf_counter() - start)
        if not ok:
            failed.append((k * s.rti.sample_time, mpc.last_status or "the QP gave no finite step"))
        x, q = step(x, u)
        states.append(x)
        controls.append(u)
        books.append(books[-1] + q)
    controls.append(controls[-1])
    t = s.rti.sample_time * np.arange(steps + 1)
    books = np.array(books).T
    run = ClosedLoop(model=plant_model, t=t, states=np.array(states).T,
                     controls=np.array(controls).T,
                     energy_t={key: books[i] for i, key in enumerate(ENERGY_KEYS)},
                     problem=problem, force_ref=np.asarray(s.reference(t), float),
                     step_times=np.array(times), qp_failures=len(failed), solver=mpc.solver,
                     sample_time=s.rti.sample_time, failed_steps=failed, plant=dict(s.plant or {}))
    run.warnings = physical_warnings(run, max_spool_rate=plant_problem.valve.max_spool_rate)
    # what the reference asks of the valve, as a solve says it (more flow than it passes)
    run.warnings += flow_warnings(mpc.model, s.reference, s.duration)
    run.sizing = sizing(run)
    run.warnings += run.sizing.warnings
    miss = tracking_warning(run)
    if miss:
        run.warnings.append(miss)
    median = float(np.median(run.step_times))
    if median > s.rti.sample_time:
        run.warnings.append(
            f"the controller's step takes {1e3 * median:.3g} ms (median; here in "
            f"{'CasADi' if mpc.solver == 'rti' else 'IPOPT'}), longer than its "
            f"{1e3 * s.rti.sample_time:.3g} ms sample: not real-time as run"
            + (" (orv-ocp codegen builds the step as C)" if mpc.solver == "rti" else ""))
    return run


def tracking_warning(run: ClosedLoop) -> str:
    """A warning when the closed loop's force misses its reference by more than
    ``TRACKING_WARNING`` of the reference's peak (rms over the run): the steps' solves may all
    have succeeded, yet the loop not follow (a unit never recruited, a reference the plant cannot
    follow); '' otherwise."""
    error = run.signals["force"][0][1:] - run.force_ref[1:]
    # (measured against 1 N at least, as the force scale is: a zero reference is no peak)
    peak = max(float(np.max(np.abs(run.force_ref))), 1.0)
    if run.tracking_rmse <= TRACKING_WARNING * peak:
        return ""
    k = int(np.argmax(np.abs(error)))
    return (f"the closed loop misses its reference by {run.tracking_rmse:.3g} N rms "
            f"({100 * run.tracking_rmse / peak:.3g} % of its {peak:.4g} N peak; more than "
            f"{100 * TRACKING_WARNING:g} %), by up to {abs(error[k]):.4g} N at t = {run.t[k + 1]:.4g} s")


