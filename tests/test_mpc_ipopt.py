"""The IPOPT MPC path: shifted warm starts, a failed step's solve makes a failed run (exit 1),
and closed-loop tracking of orv_mpc."""

import copy
import json
import os
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

import orv_ocp
from orv_ocp.mpc.controller import MPC, run_closed_loop, shift_warm_start

from conftest import PROBLEMS

PROBLEM = PROBLEMS / "orv_mpc.toml"


def _problem(**mpc):
    raw = copy.deepcopy(orv_ocp.load(PROBLEM).raw)
    raw["mpc"].update(mpc)
    return raw


def test_warm_start_moves_one_interval_earlier():
    mpc = MPC(orv_ocp.from_dict(_problem(), source=PROBLEM), solver="ipopt")
    nlp = mpc.nlp_solver.nlp
    lay = nlp.layout
    N, B, nx = lay.intervals, lay.block, lay.nx
    w = np.arange(lay.size, dtype=float)
    g = np.arange(len(nlp.lbg), dtype=float)
    m = (len(g) - nx) // N
    sol = SimpleNamespace(primal=w, dual_x=-w, dual_g=g)
    warm = shift_warm_start(nlp, sol)
    x0, lam_x, lam_g = warm["x0"], warm["lam_x0"], warm["lam_g0"]
    assert x0.shape == w.shape and lam_x.shape == w.shape and lam_g.shape == g.shape
    np.testing.assert_array_equal(x0[:B * (N - 1)], w[B:B * N])           # blocks 1.. -> 0..
    last = x0[B * (N - 1):B * N]
    np.testing.assert_array_equal(last[:nx], w[B * N:])                    # starts at the old end
    np.testing.assert_array_equal(last[nx:nx + lay.nu], w[B * (N - 1) + nx:B * (N - 1) + nx + lay.nu])
    np.testing.assert_array_equal(x0[B * N:], w[B * N:])
    np.testing.assert_array_equal(lam_x[:B * (N - 1)], -w[B:B * N])
    np.testing.assert_array_equal(lam_g[nx:nx + m * (N - 1)], g[nx + m:nx + m * N])
    np.testing.assert_array_equal(lam_g[nx + m * (N - 1):], g[nx + m * (N - 1):])


def test_a_non_finite_measurement_holds_the_spool_and_is_named():
    mpc = MPC(orv_ocp.from_dict(_problem(), source=PROBLEM), solver="ipopt")
    x = mpc.initial_state()
    x[1] = np.nan
    u, ok = mpc.step(x, 0.0)
    assert not ok and np.all(u == 0.0) and "not finite" in mpc.last_status
    u, ok = mpc.step(mpc.initial_state(), 0.0)
    assert ok and np.all(np.isfinite(u))


def test_failed_ipopt_steps_fail_the_run_with_the_status(tmp_path):
    raw = _problem(duration="3 ms", reference={"kind": "csv", "path": str(PROBLEMS / "orv_mpc_reference.csv")})
    raw["ocp"] = {"solver": {"max_cpu_time": 1e-9}}          # every step's IPOPT runs out of time
    run = run_closed_loop(orv_ocp.from_dict(raw, source=PROBLEM), solver="ipopt")
    assert not run.success and len(run.failed_steps) == 3 == run.qp_failures
    assert run.status.startswith("failed: 3 of 3 steps' solves failed") and "CpuTime" in run.status
    doc = run.to_json()
    assert doc["success"] is False and doc["status"] == run.status and "CpuTime" in doc["solver"]["return_status"]
    path = tmp_path / "p.toml"
    text = PROBLEM.read_text().replace('duration = "1.2 s"', 'duration = "3 ms"').replace(
        'path = "orv_mpc_reference.csv"', f'path = "{PROBLEMS / "orv_mpc_reference.csv"}"')
    path.write_text(text + "\n[ocp.solver]\nmax_cpu_time = 1e-9\n")
    proc = subprocess.run([sys.executable, "-m", "orv_ocp.cli", "mpc", str(path), "--solver", "ipopt",
                           "--out", str(tmp_path / "o"), "--no-plots"], capture_output=True, text=True,
                          env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 1 and "orv-ocp: mpc failed: failed: 3 of 3 steps" in proc.stderr
    assert json.loads((tmp_path / "o" / "result.json").read_text())["success"] is False


@pytest.mark.slow
def test_ipopt_path_tracks_orv_mpc():
    """The whole orv_mpc run (1.2 s, 1200 IPOPT solves, ~40 s), every step solved. On the
    G761 it tracked at 24.7 N rms and recruited unit 2; on the 4 L/min G771 (session h) it
    tracks at 23 N but holds at unit 1's reach (148 N) wherever the reference asks for unit 2
    (the RTI recruits: 4.3 N): its converged optimum over the 20 ms horizon does not open port
    2 (a known weakness, README "MPC"). Below unit 1's reach it follows the reference."""
    run = run_closed_loop(orv_ocp.load(PROBLEM), solver="ipopt")
    assert run.success and run.qp_failures == 0
    assert run.tracking_rmse < 30.0
    force = run.signals["force"][0]
    below = (run.t > 0.6) & (run.t < 0.95)         # the 80 N hold and the sine's lower half
    assert np.max(np.abs(force[below] - run.force_ref[below])) < 0.03 * 200.0


def test_the_ipopt_mpc_takes_no_key_of_the_files_own_task():
    # a grid of the file's task's times and an end state were applied to every step's horizon:
    # the grid refused a file that solves, the end dragged the loop (17 N rms against 0.94 N)
    raw = copy.deepcopy(orv_ocp.load(PROBLEM).raw)
    raw["ocp"] = {"objective": "force-tracking", "horizon": "1 s", "intervals": 2,
                  "grid": [0.0, 0.5, 1.0], "end": {"velocity": 0.0},
                  "reference": {"kind": "sine", "mean": "100 N", "amplitude": "0 N", "frequency": "1 Hz"}}
    mpc = MPC(orv_ocp.from_dict(raw, source=PROBLEM), solver="ipopt")
    assert mpc.nlp_solver.task.settings.grid is None and mpc.nlp_solver.task.settings.end == {}


def test_the_files_ipopt_options_reach_the_ipopt_mpc():
    raw = copy.deepcopy(orv_ocp.load(PROBLEM).raw)
    raw.setdefault("ocp", {})["solver"] = {"max_iter": 7}
    mpc = MPC(orv_ocp.from_dict(raw, source=PROBLEM), solver="ipopt")
    assert mpc.nlp_solver.options["max_iter"] == 7
    assert MPC(orv_ocp.load(PROBLEM), solver="ipopt").nlp_solver.options["max_iter"] == 100
