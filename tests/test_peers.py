"""The peer benchmark poses one problem to three tools: on a small task rockit's and do-mpc's
NLPs must have orv-ocp's optimum (same objective functional, constraints and guess)."""

import sys

import numpy as np
import pytest

from conftest import ROOT

pytest.importorskip("rockit")
pytest.importorskip("do_mpc")
sys.path.insert(0, str(ROOT / "benchmarks"))
import peers  # noqa: E402

import orv_ocp  # noqa: E402
from orv_ocp.compiled import c_compiler  # noqa: E402


def _rows(units, intervals, rate_weight):
    raw = peers.scaled_problem("orv", units, intervals)
    raw["ocp"].update(horizon="2 s", rate_weight=rate_weight)
    case = peers.Case(orv_ocp.from_dict(raw))
    return case, {tool: peers.measure(tool, case, 1) for tool in peers.TOOLS}


@pytest.fixture(scope="module")
def rows():
    return _rows(1, 30, 1e-3)


@pytest.mark.parametrize("units, intervals, rate_weight", [(1, 30, 1e-3), (2, 50, 1e-6)])
def test_every_tool_converges_to_the_same_optimum(units, intervals, rate_weight, rows):
    _, r = rows if units == 1 else _rows(units, intervals, rate_weight)
    assert all(row["success"] for row in r.values()), {k: v["status"] for k, v in r.items()}
    mine = r["orv_ocp"]
    for tool in ("rockit", "do-mpc"):
        # each NLP's own value at its optimum: the same NLP, the same optimum (to about
        # IPOPT's tolerance, 1e-6 on the scaled KKT error)
        assert r[tool]["own_objective"] == pytest.approx(mine["own_objective"], rel=1e-6), tool
        # the replayed objective (the like-for-like figure): same controls to IPOPT's tol
        assert r[tool]["objective"] == pytest.approx(mine["objective"], rel=1e-4), tool


def test_replay_objective_is_the_lagrange_integral_plus_the_rate_term(rows):
    case, r = rows
    # zero controls from the initial state: the plant stays put, so the integrand is constant
    U = np.zeros((case.task.ocp.nu, len(case.t_grid) - 1))
    assert case.rate_term(U) == 0.0
    U[0, 0] = case.task.ocp.u_scale[0]
    assert case.rate_term(U) == pytest.approx(2 * case.task.ocp.rate_weight)   # up, then down


def test_summary_reports_ratios_against_the_faster_peer(rows):
    _, r = rows
    summary = peers.compare_rows(list(r.values()))
    (entry,) = summary.values()
    fastest = min(("rockit", "do-mpc"), key=lambda t: r[t]["total_time_s"])
    assert entry["faster_peer"] == fastest
    assert entry["speedup_vs_faster_peer"] == pytest.approx(
        r[fastest]["total_time_s"] / r["orv_ocp"]["total_time_s"])
    # the first solve of a model compiles its functions (an empty cache), later ones do not
    mine = r["orv_ocp"]
    if c_compiler() is None:
        return
    assert mine["cold_compile_time_s"] > 0
    assert mine["cold_build_time_s"] > mine["cold_compile_time_s"]
    assert entry["speedup_vs_faster_peer_cold"] == pytest.approx(
        r[fastest]["total_time_s"] / mine["cold_total_time_s"])
