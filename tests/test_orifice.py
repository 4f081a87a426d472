"""The orifice law and c_v against the datasheet and an analytic filling solution."""

import math

import numpy as np
import pytest

import orv_ocp
from orv_ocp.physics.orifice import flow_coefficient, orifice_flow

from conftest import table


def test_flow_coefficient_from_the_datasheet():
    # Moog G761: 38 L/min at 70 bar across both lands, i.e. 35 bar per land; 2 mm stroke.
    q_n, per_land, stroke = 38e-3 / 60, 35e5, 2e-3
    cv = flow_coefficient(38e-3 / 60, 70e5, 2e-3)
    assert cv == pytest.approx(q_n / math.sqrt(per_land) / stroke, rel=1e-12)
    assert cv == pytest.approx(1.6927e-4, rel=1e-4)
    # the rated flow comes back at the rated drop per land through the full stroke
    assert orifice_flow(cv, stroke, per_land, 0.0) == pytest.approx(q_n, rel=1e-12)


def test_regularised_law_matches_square_root_away_from_zero():
    cv = 1.7e-4
    for dp in (1e4, 1e5, -3e5):
        exact = cv * 1e-3 * math.copysign(math.sqrt(abs(dp)), dp)
        assert orifice_flow(cv, 1e-3, dp, 1e3) == pytest.approx(exact, rel=0.26 * (1e3 / dp) ** 2)
    # finite slope at dp = 0
    assert orifice_flow(cv, 1e-3, 1.0, 1e3) / 1.0 == pytest.approx(cv * 1e-3 / math.sqrt(1e3), rel=1e-5)


def test_isometric_filling_matches_the_analytic_solution():
    # One unit held isometric, port held open at a: beta V dP/dt = c_v a sqrt(Ps - P), so
    # sqrt(Ps - P(t)) = sqrt(Ps) - c_v a t / (2 beta V0).
    opening = 1e-5
    t = table(units=1, load={"kind": "isometric", "contraction": "0 mm"},
              valve={"regularisation_pressure": "1 Pa"},
              simulate={"spool_points": [[0.0, opening], [0.015, opening]], "samples": 61})
    problem = orv_ocp.from_dict(t)
    run = orv_ocp.simulate(problem, rtol=1e-10, atol=1e-12)
    cv = problem.valve.flow_coefficient
    v0 = problem.fams[0].volume(0.0)
    root = np.sqrt(6e5) - cv * opening * run.t / (2 * 1e-9 * v0)
    expected = 6e5 - np.maximum(root, 0.0) ** 2
    filling = root > 50.0   # away from the end, where the regularisation matters
    assert filling.sum() > 20
    np.testing.assert_allclose(run.sample("pressure")[0][filling], expected[filling], rtol=1e-5, atol=2.0)
