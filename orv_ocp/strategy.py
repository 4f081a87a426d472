"""The solve strategy: what orv-ocp does when a first solve is not a verified optimum.

A solution counts only when it holds on the problem's own model (MODEL.md 6). Where the valve
has a numerical stand-in (a dynamic spool's friction), the first solve is a
continuation: the NLP with the stand-in ``[ocp] continuation`` times wider and without its
stiction, then at the problem's width with the stiction raised step by step, each from the
last optimum (:func:`_continued`); where that optimum stays unverified after its refinements,
the continuation's other route runs (the spool without friction, then the problem's own from
that optimum, its commands compensated: :func:`compensated`), and a force-tracking task still
unverified runs the plain strategy too; the best result is returned. Then three things go
wrong on problems nobody tuned, and each has its remedy here:

* The reference asks for more flow than the valve passes (``Task.beyond_valve``, the sizing
  checks' generous bounds): a min-energy band cannot hold, so the first solve makes it elastic
  and its least-violating trajectory, the penalty raised as below, is the answer, reported
  missed and not refined (:func:`beyond_the_valve`).
* IPOPT fails (restoration failure, iteration limit, infeasibility) from the feedforward
  guess. First (unless IPOPT called it infeasible), the NLP with the spools' states scaled
  ``SPOOL_RESCALE`` times smaller (an oversized valve meters through openings far below its
  port width, the spools' scale); where that converges, it is refined. A
  min-energy task's force band is made elastic (:data:`~orv_ocp.tasks.BAND_PENALTY`):
  that problem always has a solution, the same where the band can hold, and where it cannot,
  the least-violating trajectory, reported as infeasible with by how much and when the band is
  missed (the penalty raised ``PENALTY_STEPS`` times first, so a multiplier above it cannot
  fake a miss). When IPOPT called the NLP infeasible and the problem leaves a pressure bound
  unset, the unit pressures are then allowed from P_T - ``HEADROOM`` (P_s - P_T) (no lower
  than ``VACUUM_FLOOR`` of the atmosphere, absolute) to P_s + ``HEADROOM`` (P_s - P_T): the
  default bounds, 2 % beyond tank and supply, are no physical limit (a closed unit that the
  load compresses rises above supply; one it stretches falls below tank), with a warning
  saying how far they went. Last, the other start (the static-hold trajectory without the
  pressure loop, or the reverse). The first restart that verifies ends them
  (:func:`_restarts`); when none does, the converged one of the lowest objective is the one
  refined (:func:`_to_refine`).
* IPOPT converges, but the replay deviates: the optimum uses a transient the grid cannot
  resolve (a unit charged or vented within one interval, a spool's step response, where the
  collocation polynomial is not the plant). Refine the mesh where the error is made: each
  interval integrated on its own from the NLP's state (its local error,
  :func:`~orv_ocp.simulate.interval_errors`); an interval whose local error exceeds
  ``LOCAL_FRACTION`` of the tolerance is split (graded towards its start for a spool with
  dynamics, in ``SPLIT`` equal pieces otherwise), its pieces holding its control, and IPOPT
  starts from the coarse optimum interpolated onto the new grid, near it (``NEAR_OPTIONS``: a
  monotone barrier from a small mu; a cold start when that does not converge), and a refined
  solve that IPOPT calls infeasible is retried on its grid as a failed first solve is
  restarted: the band elastic, the pressures widened (:func:`_refined`). Where no interval's
  own error stands out, the intervals where the replay deviates are split. At most
  ``[ocp] refinements`` rounds (default 2; 0 turns refinement off), each refining the previous
  round's grid. Where that does not verify, as many rounds again from the coarse optimum,
  splitting where the replay deviates (:func:`refined_grid`) into pieces with controls of their
  own (the freedom lets some optima move off the transient). The best solution (verified first, then the
  smaller deviation) is returned.

Every returned solution says how it was found (``strategy`` in its stats): the rounds, the
grids' sizes, and each attempt's status. One that ends where IPOPT called the NLP infeasible
gets a warning saying which of the model's equations IPOPT left violated most, where, and that
the verdict is IPOPT's local one (:func:`_locally_infeasible`).
"""

from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from .simulate import interval_errors
from .solve import SUCCESS, Solution, Solver
from .tasks import BAND_PENALTY, SPOOL_SCALE_RANGE, Task, build_task, parse_settings
from .validity import atmosphere

#: Each flagged interval becomes this many equal ones.
SPLIT = 4
#: ... or, for a spool with dynamics, pieces ending at these fractions of it (h/16, h/16,
#: h/8, h/4, h/2: the first resolves the transient a command step starts).
GRADED = np.array([1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0])
#: After an NLP IPOPT calls infeasible, the pressure bounds are widened to P_s + HEADROOM (P_s - P_T)
#: above and P_T - HEADROOM (P_s - P_T) below, but no lower than VACUUM_FLOOR of the atmosphere
#: in absolute pressure (cavitation, or no gas, at absolute zero).
HEADROOM = 2.0
VACUUM_FLOOR = 0.01
#: An unconverged attempt this many times below the returned objective gets a warning.
LOWER_FACTOR = 10.0
#: The elastic band's penalty is raised this many times, by this factor, while it is missed.
PENALTY_STEPS, PENALTY_STEP = 2, 100.0
#: A failed first solve's first restart scales the spools' states by this times the task's
#: ``[ocp] spool_scale`` (:func:`_restarts`; benchmarks/README.md, "The spool's scale in the
#: NLP").
SPOOL_RESCALE = 0.1
#: Each attempt, as it ends, at INFO (``orv-ocp solve`` and ``compare`` show them on a terminal).
LOG = logging.getLogger(__name__)
#: ... with its status cut at its first clause, and at this many characters.
LOG_STATUS = 120
#: When a restart runs (:func:`_restarts`).
ALWAYS, AFTER_INFEASIBLE, UNLESS_INFEASIBLE = "always", "after infeasible", "unless infeasible"
#: An interval whose own (local) error exceeds this fraction of the tolerance is refined.
LOCAL_FRACTION = 0.25
#: The attempts of the continuation's route from the spool without friction, where it follows
#: the stiction steps' (:func:`solve_verified`), are named with this prefix.
COMPENSATED = "friction compensated: "
#: After the continuation's NLP without stiction, the problem's friction stand-in's width with
#: its stiction raised in these steps, each from the last; the first that verifies ends them (a
#: spool the friction holds answers no small change of its command: from a start where it
#: sticks, IPOPT finds every direction flat. Battery cases 003 and 006: from the continuation
#: straight to stiction 1, IPOPT called the NLP infeasible; in these steps 003 verified at 0.99)
STICTION_STEPS = (0.0, 0.9, 0.99, 1.0)


def solve_verified(task: Task, *, options: dict | None = None, solver: Solver | None = None,
                   warm_start: dict | None = None, guess: np.ndarray | None = None,
                   near: bool = False, copy: bool = False, beat: float | None = None
                   ) -> Solution | None:
    """Solve ``task``; restart and refine as the module docstring says. ``solver``: one already
    built for ``task`` (it is reused for the first attempt). ``near``: ``guess`` is a nearby
    NLP's optimum (IPOPT started near it: :data:`~orv_ocp.solve.NEAR_OPTIONS`); ``copy``: a
    near-feasible point near this NLP's own (:data:`~orv_ocp.solve.COPY_OPTIONS`). ``beat``:
    the objective of a verified optimum of ``task`` found otherwise (compare's other start): a
    first solve that converges unverified above it is returned as it is, not refined (refining
    a coarse optimum resolves the transients it cheated on, which costs; on compare_default's
    MVS its objective rose from 4.46e-4 to 7.26e-4 against the other start's verified 3.86e-4).
    None only for a task whose settings say ``compensated`` (this strategy's own second route:
    its continuation and refinements, no restart, no plain path) where that route does not
    converge."""
    started = time.perf_counter()
    solver = solver or Solver(task, options=options)
    log = []
    sol = None
    continued = False
    if warm_start is None and guess is None:
        sol = _continued(task, solver, log, options)
        continued = sol is not None
    if sol is None and task.settings.compensated:
        return None             # (the caller's own attempts follow: the plain first solve)
    beyond = None
    if sol is None and warm_start is None and guess is None:
        beyond = beyond_the_valve(task)
        if beyond:          # (a hard band the valve's flow cannot hold: IPOPT calls it infeasible)
            task, solver = beyond[0], Solver(beyond[0], options=options)
    if sol is None:
        sol = solver.solve(warm_start=warm_start, guess=guess, near=near, copy=copy)
        log.append(_entry("first" + (f", {beyond[1]}" if beyond else ""), sol))
    candidates = [sol]
    if (sol.stats["return_status"] not in SUCCESS and warm_start is None and guess is None
            and not task.settings.compensated):
        # (the continuation's steps count: an NLP they call infeasible is this one widened)
        infeasible = any(a["status"] == "Infeasible_Problem_Detected" for a in log)
        for name, other, rebuild, when in _restarts(task):
            if (when == AFTER_INFEASIBLE and not infeasible) or (when == UNLESS_INFEASIBLE
                                                                 and infeasible):
                continue
            retry_task = (build_task(task.problem, other) if rebuild
                          else dataclasses.replace(task, settings=other))
            retry = Solver(retry_task, options=options).solve()
            log.append(_entry(name, retry))
            candidates.append(retry)
            infeasible |= retry.stats["return_status"] == "Infeasible_Problem_Detected"
            if _rank(retry) < _rank(sol):
                sol = retry
            rescaled = other.spool_scale != task.settings.spool_scale
            if sol.success or ((rescaled or beyond) and retry.stats["return_status"] in SUCCESS):
                # (a converged optimum of the rescaled NLP is one of the problem's own, as the
                # other restarts' would be: it is refined, not solved again from other starts;
                # beyond the valve, a converged least-violating trajectory is the answer)
                break
    chosen = _to_refine(sol, candidates)
    coarse = _hold_the_band(chosen, log, options)
    if chosen is sol or _rank(coarse) <= _rank(sol):
        sol = coarse
    beaten = (beat is not None and sol.stats["return_status"] in SUCCESS and not sol.success
              and sol.objective > beat)
    # beyond the valve, a missed band is the valve's, not the grid's: no refinement holds it
    missed = beyond is not None and coarse.status.startswith("infeasible")
    rounds = 0 if beaten or missed else task.settings.refinements
    for free in (False, True):
        # first where the error is made, the pieces holding the coarse controls; where that
        # does not verify, where the replay deviates, the pieces free (each has its own
        # control), from the coarse optimum again
        latest = coarse
        for round_ in range(rounds):
            # refine the latest grid (the refinements accumulate: an optimum that moved its
            # transient elsewhere gets that place refined too); keep the best
            # (a band reported missed is refined too, so that the miss is the plant's)
            if (sol.success or latest.stats["return_status"] not in SUCCESS
                    or not _deviates(latest) or latest.verification.get("passed")):
                break
            name = f"refinement {round_ + 1}" + (" (free controls)" if free else "")
            latest = _refined(latest, _finer(latest, free), name, log, options)
            if _rank(latest) <= _rank(sol):
                sol = latest
    if continued and not sol.success and not beaten and not task.settings.compensated:
        # the stiction steps' optimum, refined, did not verify: the continuation's other route,
        # from the spool without friction (as the first route, it verified 3 of 13 battery
        # cases' optima 40 to 600x worse than the stiction steps' own, and cost 007 its
        # verification; after them it verified 025 in 249 s, where they alone were cut off at
        # 300 s: benchmarks/README.md, session q)
        route = dataclasses.replace(task, settings=dataclasses.replace(task.settings,
                                                                       compensated=True))
        other = solve_verified(route, options=options, solver=solver)
        if other is not None:
            log += [{**a, "attempt": f"{COMPENSATED}{a['attempt']}"}
                    for a in other.stats["strategy"]["attempts"]]
            if _rank(other) < _rank(sol):
                sol = other
    if continued and not sol.success and task.ocp.path is None and not beaten \
            and sol.stats["return_status"] in SUCCESS and not task.settings.compensated:
        # the continued optimum converged but no refinement verified it: the plain first solve
        # may land in another basin whose transients the grid resolves (a force-tracking task's
        # safety net; a min-energy band that cannot hold would only pay twice). (Run before the
        # free-controls rounds instead, it saved case 005 150 s and verified 029 within 300 s,
        # and cost case 016 36 s and a 400x worse verified optimum: benchmarks/README.md,
        # session p)
        plain = dataclasses.replace(task, settings=dataclasses.replace(task.settings,
                                                                       continuation=1.0))
        other = solve_verified(plain, options=options, solver=solver)
        log += [{**a, "attempt": f"without the continuation: {a['attempt']}"}
                for a in other.stats["strategy"]["attempts"]]
        if _rank(other) < _rank(sol):        # (its warnings are its own strategy's already)
            other.stats["strategy"] = {"attempts": log, "intervals": other.nlp.layout.intervals,
                                       "time_s": time.perf_counter() - started}
            return other
    sol.stats["strategy"] = {"attempts": log, "intervals": sol.nlp.layout.intervals,
                             "time_s": time.perf_counter() - started}
    if missed and sol.status.startswith("infeasible"):
        sol.status += (f"; not refined: the valve cannot pass the flow the reference asks for "
                       f"({task.beyond_valve[0].split(': ', 1)[-1].split(' (')[0]}), so no grid "
                       f"holds this band")
    if pressure_bounds(sol.task.settings) != pressure_bounds(task.settings):
        sol.warnings += [w for w in [_beyond_bounds(sol, sol.task.settings)] if w]
    lower = _lower_unconverged(sol, log)
    if lower:
        sol.warnings.append(lower)
    stuck = _locally_infeasible(sol, log)
    if stuck:
        sol.warnings.append(stuck)
    return sol


def _finer(sol: Solution, free: bool = False):
    """``sol``'s settings on its refined grid: split where the error is made, the pieces holding
    the coarse controls (:func:`refinement`), or, ``free``, where the replay deviates, each piece
    with a control of its own (:func:`refined_grid`; the coarse grid's holds are dropped)."""
    if free:
        grid = refined_grid(sol)
        hold = np.zeros(len(grid) - 1, bool)
    else:
        grid, hold = refinement(sol)
    return dataclasses.replace(sol.task.settings, grid=tuple(grid), intervals=len(grid) - 1,
                               control_hold=tuple(bool(h) for h in hold))


def _to_refine(best: Solution, candidates: list[Solution]) -> Solution:
    """Which of the first solve and its restarts to refine when none verified: the converged
    one of the lowest objective (the restarts' objectives are of one NLP, up to the pressure
    bounds: a min-energy band is elastic in each), not the one whose replay deviates least. A
    coarse optimum's replay deviation says how much refining will move it, not where it ends:
    on a 4-unit ORV with a 1 L/min valve (battery case 036 tracked), the static guess's optimum
    (objective 0.066) deviated less than the widened pressures' (0.0056), and refined to a
    verified 102 N rms where the reference asks for 156 N of amplitude."""
    if best.success:
        return best
    converged = [c for c in candidates if c.stats["return_status"] in SUCCESS]
    return min(converged, key=lambda c: c.objective) if converged else best


def _locally_infeasible(sol: Solution, log: list) -> str:
    """A warning when the returned solve ended where IPOPT called the NLP infeasible: which
    attempts did, with what relaxed, and which of the model's equations IPOPT could not satisfy
    (``worst_violation`` in the stats). IPOPT's verdict is local (its restoration phase stopped
    at a minimum of the constraint violation), so it is said to be no proof."""
    if sol.stats["return_status"] != "Infeasible_Problem_Detected":
        return ""
    s = sol.task.settings
    stuck = sum(a["status"] == "Infeasible_Problem_Detected" for a in log)
    relaxed = [f"the force band elastic (penalty {s.band_penalty:g})" if s.band_penalty else "",
               "the pressures from {:.4g} to {:.4g} MPa".format(s.pressure_min / 1e6,
                                                                   s.pressure_max / 1e6)
               if pressure_bounds(s) != pressure_bounds(parse_settings(sol.task.problem)) else ""]
    relaxed = " and ".join(r for r in relaxed if r)
    w = sol.stats.get("worst_violation")
    when = "" if not w else (f"at t = {w['t_start']:.4g} s" if w["t_start"] == w["t_end"]
                             else f"on t = {w['t_start']:.4g} to {w['t_end']:.4g} s")
    where = (f"; where it stopped, the {w['constraint']} {when} is violated by "
             f"{w['violation']:.3g} (scaled)" if w else "")
    return (f"IPOPT stopped at a point of local infeasibility in {stuck} of {len(log)} attempts, "
            f"the returned one{' with ' + relaxed if relaxed else ''}{where}. That is IPOPT's "
            f"local verdict, no proof that the task has no solution (try other [ocp] intervals, "
            f"or a slower reference)")


def _continued(task: Task, solver: Solver, log: list, options) -> Solution | None:
    """The first solve by continuation, where the task asks for it (``[ocp] continuation`` >
    1) and the valve has a numerical stand-in (:meth:`~orv_ocp.problem.ValveSpec.widened`: a
    dynamic spool's friction): the widened stand-in's stiction steps (:func:`_stiction_steps`),
    or, for a task whose settings say ``compensated``, the NLP without the friction and the
    problem's own from that optimum, its commands compensated (:func:`_compensated_route`).
    None (the first solve is then the plain one, from the feedforward) where it does not
    apply, or where nothing converges."""
    factor = task.settings.continuation
    if (task.settings.widen != 1.0 or task.settings.friction != 1.0
            or not task.problem.valve.widened(factor)):
        return None
    if task.settings.compensated:
        return _compensated_route(task, solver, log, options)
    return _stiction_steps(task, solver, log, options)


def _compensated_route(task: Task, solver: Solver, log: list, options) -> Solution | None:
    """The NLP with the spool's friction removed (f_hs = 0), from the feedforward (with the
    pressures widened where IPOPT calls it infeasible, as a failed first solve is restarted);
    then the problem's own NLP started near that optimum, its commands compensated
    (:func:`compensated`). That solution, or None where either does not converge."""
    free, settings, label = _first_nlp(task, options, log, {"friction": 0.0},
                                       "continuation: without friction")
    if free.stats["return_status"] not in SUCCESS:
        return None
    own = solver if settings is task.settings else Solver(build_task(task.problem, settings),
                                                          options=options)
    step = own.solve(guess=compensated(free, own), near=True)
    log.append(_entry(f"first, from the compensated optimum without friction{label}", step))
    return step if step.stats["return_status"] in SUCCESS else None


def compensated(free: Solution, solver: Solver) -> np.ndarray:
    """The optimum ``free`` of a dynamic spool's NLP without friction, as a guess for
    ``solver``'s NLP, whose spool has it: the states kept, each interval's command plus
    f_hs sign(s') / K_v, the sign of the spool's mean velocity over that interval. While a
    spool slides its friction is that constant, +-f_hs, which the added command cancels: where
    the velocity keeps its sign over an interval, the spool with friction moves under the
    compensated command as the spool without it did (seed eq. 5)."""
    model = solver.task.model
    spool = model.spool
    X, U, Xc, _ = free.nlp.unpack(free.primal)
    U = np.array(U, float)
    velocities = [i for i, name in enumerate(model.state_names) if name.startswith("spool_velocity")]
    for j, i in enumerate(velocities):
        U[j] += spool.hysteresis / spool.gain * np.sign(Xc[i].mean(axis=1))
    ocp = solver.task.ocp
    U = np.clip(U, ocp.u_lb[:, None], ocp.u_ub[:, None])
    return solver.pack(X, U, Xc)


def _stiction_steps(task: Task, solver: Solver, log: list, options) -> Solution | None:
    """The continuation's first route: the NLP with the friction stand-in ``[ocp]
    continuation`` times wider and without its stiction, from the feedforward; then at the
    problem's width with the stiction raised in ``STICTION_STEPS``, each started near the last
    converged optimum (the first from the feedforward where the wide NLP failed), until one
    verifies or one fails to converge; the best of them (:func:`_rank`), or None."""
    factor = task.settings.continuation
    wide, settings, label = _first_nlp(task, options, log, {"widen": factor},
                                       f"continuation: stand-ins x{factor:g}")
    # (where the wide NLP fails, the steps start from the feedforward: a start whose spools
    # stick, at stiction 1, is flat)
    latest = wide if wide.stats["return_status"] in SUCCESS else None
    best = None
    for stiction in STICTION_STEPS:
        start = {} if latest is None else {"guess": latest.primal, "near": True}
        name = ("first, from the continuation" if stiction == 1.0
                else f"continuation: stiction {stiction:g}") + label
        if stiction == 1.0 and settings is task.settings:
            step = solver.solve(**start)
        else:
            step = Solver(build_task(task.problem, dataclasses.replace(settings, stiction=stiction)),
                          options=options, compiler=stiction == 1.0).solve(**start)
        log.append(_entry(name, step))
        if step.stats["return_status"] not in SUCCESS:
            break
        latest = step
        if best is None or _rank(step) <= _rank(best):
            best = step
        if step.success:
            break
    return best


def _first_nlp(task: Task, options, log: list, change: dict, name: str):
    """The continuation's first NLP: ``task``'s settings with ``change`` (the friction
    stand-in widened, or the friction removed), from the feedforward; uncompiled (as fast as
    compiled on these first solves, whose functions are a small share of the time, without the
    compile: 0.1 to 0.35 s for each of 7 battery cases) and not replayed (it is no optimum of
    the problem's own model, and never returned). Where IPOPT calls it infeasible, solved again
    with the pressures beyond tank and supply, as a failed first solve is restarted (battery
    case 009, a 5-unit ORV on a spring: infeasible within the default bounds). Returns it, the
    settings the steps after it keep (their pressures widened or not) and their label."""
    settings, label = task.settings, ""

    def attempt():
        first = Solver(build_task(task.problem, dataclasses.replace(settings, **change)),
                       options=options, compiler=False).solve(verify=False)
        log.append({**_entry(f"{name}{label}", first), "verified": False})
        return first

    first = attempt()
    wider = _widened(settings, task.model)
    if first.stats["return_status"] == "Infeasible_Problem_Detected" and wider:
        settings, label = wider[0], f", {wider[1]}"
        first = attempt()
    return first, settings, label


def _refined(coarse: Solution, finer, name: str, log: list, options) -> Solution:
    """Solve ``coarse``'s task on the ``finer`` settings from ``coarse`` interpolated, IPOPT
    started near it (``start: "near"``); where that does not converge (and IPOPT did not call
    the NLP infeasible), the same guess from a cold start. A failure is then retried on the
    same grid as the restarts are: with a min-energy band made elastic (the
    transient the coarse grid could not resolve may not fit in the band the coarse grid let it
    cheat), then, after an NLP IPOPT calls infeasible, with the pressure bounds the problem
    leaves unset widened (the resolved transient may pump a closed unit beyond supply)."""
    problem = coarse.task.problem

    def attempt(settings, label, near=True):
        solver = Solver(build_task(problem, settings), options=options)
        sol = solver.solve(guess=interpolated_guess(coarse, solver), near=near)
        log.append(_entry(label, sol))
        return sol

    sol = attempt(finer, name)
    if sol.stats["return_status"] not in (*SUCCESS, "Infeasible_Problem_Detected"):
        # the near start lost the coarse optimum (iteration limit, restoration failure):
        # the same guess from IPOPT's own cold start
        cold = attempt(finer, f"{name}, cold start", near=False)
        sol = cold if _rank(cold) <= _rank(sol) else sol
    settings, labels = finer, [name]
    elastic = _elastic(settings, coarse.task)
    if sol.stats["return_status"] not in SUCCESS and elastic:
        settings, label = elastic
        labels.append(label)
        sol = attempt(settings, ", ".join(labels))
    wider = _widened(settings, coarse.task.model)
    if sol.stats["return_status"] == "Infeasible_Problem_Detected" and wider:
        settings, label = wider
        labels.append(label)
        sol = attempt(settings, ", ".join(labels))
    return _hold_the_band(sol, log, options)


def _hold_the_band(sol: Solution, log: list, options) -> Solution:
    """A converged solution that misses its elastic band: solve again from it with the band's
    penalty raised by ``PENALTY_STEP`` (up to ``PENALTY_STEPS`` times). The penalty is exact
    once it exceeds the band's multipliers: a band that can hold then holds, and one that still
    does not is reported missed, by how much and when."""
    penalty = sol.task.settings.band_penalty
    top = BAND_PENALTY * PENALTY_STEP ** PENALTY_STEPS     # (a refined grid keeps its raised one)
    for _ in range(PENALTY_STEPS):
        if not (sol.stats["return_status"] in SUCCESS and sol.status.startswith("infeasible")
                and penalty * PENALTY_STEP <= top * (1 + 1e-9)):
            break
        penalty *= PENALTY_STEP
        raised = dataclasses.replace(sol.task.settings, band_penalty=penalty)
        solver = Solver(build_task(sol.task.problem, raised), options=options)
        again = solver.solve(guess=sol.primal, near=True)
        log.append(_entry(f"band penalty {raised.band_penalty:g}", again))
        holds = again.stats["return_status"] in SUCCESS and not again.status.startswith("infeasible")
        if holds or _rank(again) <= _rank(sol):
            sol = again
    return sol


def _restarts(task: Task) -> list[tuple[str, object, bool, str]]:
    """The restarts after a failed first solve, in order (the first that verifies ends them).
    First, the task itself with the spools' NLP scale ``SPOOL_RESCALE`` times its own (``[ocp]
    spool_scale``): an oversized valve meters through openings far below its port width, and,
    scaled by it, IPOPT wandered to its iteration limit on battery cases (016 and 026 of seed
    7) that a tenth of that scale solved in 18 and 97 iterations. Its band stays hard (what it
    cures is the scaling: with the band elastic, 026 converged too but its replay left the
    band), and it does not run once IPOPT has called an NLP infeasible (a band that cannot
    hold: cases 000 and 008 of seeds 1 and 7 paid 29 and 31 s for it, infeasible again). In
    the others a min-energy band is made elastic: that problem always has a solution where the
    dynamics can hold, and says how far the band is missed where it cannot (an exact penalty:
    the same optimum where it can). Once IPOPT has called an NLP infeasible, and when the
    problem leaves a pressure bound unset, the unit pressures are widened beyond tank and
    supply (:func:`_wider_pressures`: the default bounds, 2 % beyond them, are no physical
    limit: a closed unit that the load compresses rises above supply, one it stretches falls
    below tank). Last, the other start. Each: (name, settings, whether the OCP must be built
    again (only the guess differs otherwise), when it runs: ``ALWAYS``, ``AFTER_INFEASIBLE``
    (only once an attempt ended where IPOPT called the NLP infeasible) or
    ``UNLESS_INFEASIBLE``)."""
    s = task.settings
    scale = max(SPOOL_RESCALE * s.spool_scale, SPOOL_SCALE_RANGE[0])
    out = [(f"restart: spools scaled by {scale:g} of their own",
            dataclasses.replace(s, spool_scale=scale), True, UNLESS_INFEASIBLE)
           ] if scale < s.spool_scale else []       # (none below the range's floor)
    band = ""
    elastic = _elastic(s, task)
    if elastic:
        s, band = elastic
        out.append((band, s, True, ALWAYS))
    also = f", {band}" if band else ""
    wider = _widened(s, task.model)
    if wider:
        out.append((f"restart: {wider[1]}{also}", wider[0], True, AFTER_INFEASIBLE))
    other = dataclasses.replace(s, feedforward=not s.feedforward)
    out.append(("restart: " + ("feedforward" if other.feedforward else "static guess") + also,
                other, bool(band), ALWAYS))
    return out


def pressure_bounds(settings) -> tuple:
    """``[ocp] pressure_min, pressure_max`` of ``settings`` [Pa gauge, None where unset]."""
    return settings.pressure_min, settings.pressure_max


def _wider_pressures(model) -> tuple[float, float]:
    """The widened pressure bounds [Pa gauge] (``HEADROOM``, ``VACUUM_FLOOR``)."""
    span = model.supply_pressure - model.tank_pressure
    floor = (VACUUM_FLOOR - 1.0) * atmosphere(model)
    return (max(model.tank_pressure - HEADROOM * span, floor),
            model.supply_pressure + HEADROOM * span)


def beyond_the_valve(task: Task) -> tuple[Task, str] | None:
    """``task`` with its hard force band made elastic, and the first attempt's label, where the
    reference asks for more flow than the valve passes (``task.beyond_valve``: the sizing
    checks' generous bounds, every supply port fully open or a unit's tank port from supply
    pressure); None otherwise. Such a band cannot hold: from the hard band IPOPT ends in
    local infeasibility (battery cases 000, 039 of seed 1 and 003, 008 of seed 7, 15 to 28 s
    each) and the restarts make it elastic anyway; the least-violating trajectory is the
    answer, and the strategy returns it unrefined (:func:`solve_verified`)."""
    elastic = _elastic(task.settings, task)
    if not task.beyond_valve or elastic is None:
        return None
    return (build_task(task.problem, elastic[0]),
            f"{elastic[1]}: the reference asks for more flow than the valve passes")


def _elastic(settings, task: Task) -> tuple[object, str] | None:
    """``settings`` with the task's hard force band made elastic (``BAND_PENALTY``), and a
    label; None when the task has no band or it is elastic already."""
    if task.ocp.path is None or settings.band_penalty != 0.0:
        return None
    return (dataclasses.replace(settings, band_penalty=BAND_PENALTY),
            f"elastic band (penalty {BAND_PENALTY:g})")


def _widened(settings, model) -> tuple[object, str] | None:
    """``settings`` with the pressure bounds they leave unset widened (:func:`_wider_pressures`),
    and a label; None when both are set."""
    if settings.pressure_min is not None and settings.pressure_max is not None:
        return None
    low, high = _wider_pressures(model)
    low = low if settings.pressure_min is None else settings.pressure_min
    high = high if settings.pressure_max is None else settings.pressure_max
    return (dataclasses.replace(settings, pressure_min=low, pressure_max=high),
            f"pressures from {low / 1e6:.4g} to {high / 1e6:.4g} MPa")


def _beyond_bounds(sol: Solution, settings) -> str:
    """What the solve with the wider pressure bounds (a restart's or a refinement's) did."""
    m = sol.task.model
    rows = [i for i, v in enumerate(m.states) if v.dimension == "pressure"]
    if not rows:
        return ""
    top, bottom = float(np.max(sol.states[rows])), float(np.min(sol.states[rows]))
    return (f"the NLP was infeasible with the unit pressures bounded just beyond tank and supply; "
            f"solved with them from {settings.pressure_min / 1e6:.4g} to "
            f"{settings.pressure_max / 1e6:.4g} MPa, they reach {bottom / 1e3:.4g} to "
            f"{top / 1e3:.4g} kPa gauge ({top / m.supply_pressure:.3g} x supply: a closed unit the "
            f"load compresses or stretches); set [ocp] pressure_min and pressure_max to bound them")


def _lower_unconverged(sol: Solution, log: list) -> str:
    """A warning when an attempt that did not converge, but whose trajectory the replay
    confirms (a physical trajectory of the problem's own model), had reached an objective far
    below the returned one (``LOWER_FACTOR``): the returned optimum, verified or not, is then
    likely a poor local one (a restart from the other guess can land in another basin)."""
    seen = [a for a in log if a["replay_passed"] and not a["status"].startswith(SUCCESS)
            and not a["status"].startswith(("unverified", "infeasible"))]
    if (not seen or not np.isfinite(sol.objective) or sol.task.settings.band_penalty
            or sol.stats["return_status"] not in SUCCESS):
        return ""
    best = min(seen, key=lambda a: a["objective"])
    if sol.objective <= LOWER_FACTOR * max(best["objective"], 0.0):
        return ""
    return (f"a poor local optimum, likely: the {best['attempt']} attempt stopped "
            f"({best['status']}) at objective {best['objective']:.4g}, "
            f"{sol.objective / max(best['objective'], 1e-300):.3g}x below this one's {sol.objective:.4g}")


def _entry(name: str, sol: Solution) -> dict:
    """An attempt's record in ``solver.strategy``, logged at INFO (:data:`LOG`) as it ends."""
    entry = {"attempt": name, "status": sol.status, "intervals": sol.nlp.layout.intervals,
             "iterations": sol.stats["iterations"], "objective": sol.objective,
             "time_s": sol.stats.get("total_time_s", float("nan")),
             "verified": sol.success, "replay_passed": bool(sol.verification.get("passed"))}
    status = sol.status.split("; ")[0]
    status = status if len(status) <= LOG_STATUS else status[:LOG_STATUS - 3] + "..."
    LOG.info("attempt %s -> %s (%d iterations, %d intervals, %.3g s)", name,
             "verified" if sol.success else status, entry["iterations"], entry["intervals"],
             entry["time_s"])
    return entry


def _rank(sol: Solution) -> tuple:
    """Verified first, then converged, then confirmed by the replay (a band reported missed
    whose miss is the plant's) with the smaller miss, then the smaller replay deviation. (By
    deviation alone, a restart missing a band by 55 N was returned over an elastic solve's 16 N,
    both confirmed.)"""
    v = sol.verification
    confirmed = bool(v.get("passed"))
    return (not sol.success, sol.stats["return_status"] not in SUCCESS, not confirmed,
            sol.stats.get("band_miss_N", 0.0) if confirmed else 0.0,
            v.get("max_deviation", np.inf))


def _deviates(sol: Solution) -> bool:
    v = sol.verification
    return np.isfinite(v.get("max_deviation", np.inf)) and v.get("interval_deviation") is not None


def local_errors(sol: Solution) -> np.ndarray:
    """Each interval's local error on the problem's own model (:func:`~orv_ocp.simulate.
    interval_errors`), computed once and kept in ``sol.verification["interval_error"]``."""
    v = sol.verification
    if "interval_error" not in v:
        X, U, _, _ = sol.nlp.unpack(sol.primal)
        errors = interval_errors(sol.task.problem.model(), sol.nlp.t_grid, X, U)
        v["interval_error"] = [float(e) if np.isfinite(e) else None for e in errors]
    return np.array([np.inf if e is None else e for e in v["interval_error"]], float)


def refinement(sol: Solution) -> tuple[np.ndarray, np.ndarray]:
    """The refined grid and its control holds (see :class:`~orv_ocp.transcription.
    DirectCollocation`): every interval whose local error exceeds ``LOCAL_FRACTION`` of the
    tolerance is split -- geometrically towards its start for a spool driven through its own
    dynamics (the transient a command step excites decays from the interval's start), into
    ``SPLIT`` equal parts otherwise -- and its pieces keep its control, so the control
    parametrisation stays the coarse one and only its integration gets finer. Where no
    interval's own error stands out, :func:`refined_grid` splits where the replay deviates."""
    t = sol.nlp.t_grid
    hold = np.asarray(sol.task.settings.control_hold or np.zeros(len(t) - 1, bool), bool)
    flagged = local_errors(sol) > LOCAL_FRACTION * sol.verification["tolerance"]
    if not flagged.any():
        grid = refined_grid(sol)
        return grid, _held(t, grid, hold)
    graded = not getattr(sol.task.model.spool, "velocity_controlled", True)
    fractions = GRADED if graded else np.linspace(0.0, 1.0, SPLIT + 1)[1:]
    pieces, holds = [t[:1]], []
    for k in range(len(t) - 1):
        cuts = fractions if flagged[k] else np.ones(1)
        pieces.append(t[k] + (t[k + 1] - t[k]) * cuts)
        holds.append(np.r_[hold[k], np.ones(len(cuts) - 1, bool)])
    return np.concatenate(pieces), np.concatenate(holds)


def _held(t: np.ndarray, grid: np.ndarray, hold: np.ndarray) -> np.ndarray:
    """Holds on ``grid`` (a refinement of ``t``): a piece that starts inside an interval of
    ``t`` keeps its control; a piece that starts at a point of ``t`` keeps that interval's."""
    starts = grid[:-1]
    k = np.clip(np.searchsorted(t, starts, side="right") - 1, 0, len(t) - 2)
    at_point = np.isclose(starts, t[k], rtol=0.0, atol=1e-12 * max(t[-1], 1.0))
    return np.where(at_point, hold[k], True)


def refined_grid(sol: Solution) -> np.ndarray:
    """The solution's grid with every interval whose replay deviates by more than half the
    tolerance (and the interval before it, where the transient starts) split in ``SPLIT``."""
    t = sol.nlp.t_grid
    dev = np.asarray(sol.verification["interval_deviation"])
    tol = sol.verification["tolerance"]
    flagged = dev > 0.5 * tol
    flagged[:-1] |= flagged[1:]
    if not flagged.any():                       # deviation spread thin: refine everywhere
        flagged[:] = True
    pieces = [t[:1]]
    for k in range(len(t) - 1):
        parts = SPLIT if flagged[k] else 1
        pieces.append(np.linspace(t[k], t[k + 1], parts + 1)[1:])
    return np.concatenate(pieces)


def on_grid(sol: Solution, nlp) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``sol``'s states at ``nlp``'s grid (nx, N+1) and collocation points (nx, N, d), and its
    controls on ``nlp``'s intervals (nu, N), SI: exactly the primal on the same grid, else
    states interpolated linearly between the solution's samples, each interval keeping the
    control of the solution's interval it lies in (so a velocity-controlled spool keeps its
    exact path where the grid is a refinement)."""
    if np.array_equal(nlp.t_grid, sol.nlp.t_grid) and nlp.layout.degree == sol.nlp.layout.degree:
        X, U, Xc, _ = sol.nlp.unpack(sol.primal)
        return X, U, Xc
    mids = 0.5 * (nlp.t_grid[:-1] + nlp.t_grid[1:])
    k_old = np.clip(np.searchsorted(sol.nlp.t_grid, mids) - 1, 0, sol.controls_grid.shape[1] - 1)
    U = sol.controls_grid[:, k_old]
    X = np.stack([np.interp(nlp.t_grid, sol.t, row) for row in sol.states])
    Xc = np.stack([np.interp(nlp.t_colloc, sol.t, row) for row in sol.states])
    return X, U, Xc


def interpolated_guess(sol: Solution, solver: Solver) -> np.ndarray:
    """A decision vector for ``solver``'s (finer) grid from ``sol`` (:func:`on_grid`)."""
    return solver.pack(*on_grid(sol, solver.nlp))
