"""The feedforward guess: its pressure servo is slowed for a spool with dynamics."""

import copy
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import orv_ocp
from orv_ocp import feedforward
from orv_ocp.solve import Solver
from orv_ocp.tasks import build_task

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"


def _task(spool: str, rated_flow: str = "4 L/min"):
    base = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    raw = copy.deepcopy(base.raw)
    raw["valve"].update(spool=spool, rated_flow=rated_flow)
    raw["ocp"].update(horizon="0.6 s", intervals=30, refinements=0)
    return build_task(orv_ocp.from_dict(raw, source=base.source))


def _guess_findings(task, gain):
    """The guess's largest collocation residual (scaled) and the sign changes of its spool
    velocity over the grid and collocation points, with the servo at ``gain``."""
    solver = Solver(task, compiler=False)
    nlp = solver.nlp
    original = feedforward.servo_gain
    feedforward.servo_gain = lambda t, interval: gain
    try:
        w0, _ = solver.initial_guess()
    finally:
        feedforward.servo_gain = original
    rc, rg = solver.reference_samples()
    p = nlp.parameters(task.x0, np.zeros(task.ocp.nu), rc, rg)
    g = np.array(ca.Function("g", [nlp.nlp["x"], nlp.nlp["p"]], [nlp.nlp["g"]])(w0, p)).ravel()
    residual = float(np.max(np.abs(g - np.clip(g, nlp.lbg, nlp.ubg))))
    X, _, Xc, _ = nlp.unpack(w0)
    row = task.model.state_names.index("spool_velocity")
    velocity = np.concatenate([[X[row, 0]], Xc[row].ravel()])
    return residual, int(np.sum(np.diff(np.sign(velocity)) != 0))


def test_an_ideal_spool_keeps_the_full_servo_gain():
    task = _task("ideal")
    assert feedforward.servo_gain(task, 0.02) == feedforward.PRESSURE_GAIN


@pytest.mark.parametrize("rated_flow", ["4 L/min", "38 L/min"])
def test_a_dynamic_spools_servo_is_slowed_and_its_guess_stops_chattering(rated_flow):
    task = _task("dynamic", rated_flow)
    interval = 0.02
    gain = feedforward.servo_gain(task, interval)
    fastest = min(task.model.spool.bandwidth / feedforward.SPOOL_MARGIN, 1.0 / interval)
    full = feedforward.loop_rate(task, feedforward.PRESSURE_GAIN)
    # at the full gain the loop is far faster than the spool follows (a limit cycle)
    assert full > 10 * task.model.spool.bandwidth
    # the gain is scaled down by the linear estimate, and the loop slows by far more than 10x
    assert gain == pytest.approx(feedforward.PRESSURE_GAIN * fastest / full, rel=1e-9)
    assert feedforward.loop_rate(task, gain) < full / 10
    # the guess at the full gain chatters: its spool velocity flips sign at most sample
    # points and the collocation residual is large; at the servo's gain it does neither
    res_full, flips_full = _guess_findings(task, feedforward.PRESSURE_GAIN)
    res, flips = _guess_findings(task, gain)
    assert flips_full > 30 and flips <= 4
    assert res < res_full / 5


def test_what_c_code_prints_is_kept_after_success_and_dropped_after_a_handled_failure(capfd):
    import os

    from orv_ocp.capture import native_stderr_held

    import sys

    with native_stderr_held():
        os.write(2, b"kept\n")
        print("kept too", file=sys.stderr)
    with pytest.raises(RuntimeError):
        with native_stderr_held():
            os.write(2, b"At t = 0.37, the corrector convergence failed\n")
            print("dropped", file=sys.stderr)
            raise RuntimeError("handled by the caller")
    assert capfd.readouterr().err == "kept\nkept too\n"


def test_the_feedforward_loop_that_fails_prints_nothing(capfd):
    # air_compare's MVS: IDAS fails in the closed loop (the guess falls back to static
    # states), and used to print its own line on stderr
    from orv_ocp.compare import variant

    problem = variant(orv_ocp.load(PROBLEMS / "air_compare.toml"), "mvs")
    task = build_task(problem)
    feedforward.feedforward_guess(task, task.method().transcribe(task.ocp))
    assert "corrector" not in capfd.readouterr().err
