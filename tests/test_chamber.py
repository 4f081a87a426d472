"""The physical valve (MODEL.md 7): radial clearance and supply chamber, against their limits."""

import copy
import math

import casadi as ca
import numpy as np
import pytest

import orv_ocp
from orv_ocp.physics.orifice import root_drop
from orv_ocp.physics.valves import MVS, ORV, Ports, SupplyChamber, clamp_opening, radial_opening

from conftest import PROBLEMS, table

W = 2e-3
C_V = 1.7e-4
PS, PT = 6e5, 0.0


def _chamber_pressure(feed, ports, chambers, a, P):
    """Solve the chamber residual by bisection (independent of the model's solver)."""
    lo, hi = min(PS, *P) - 1, max(PS, *P) + 1
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        r = float(feed.feed(ports, chambers, a, P, [mid], PS).residual[0])
        lo, hi = (mid, hi) if r > 0 else (lo, mid)
    return 0.5 * (lo + hi)


def test_clearance_opening_converges_to_the_clamp_and_leaks_at_the_null():
    z = np.linspace(-3e-3, 5e-3, 2001)
    exact = np.array(clamp_opening(ca.DM(z), W)).ravel()
    errors = []
    for c in (1e-5, 1e-6, 1e-7):
        a = np.array(radial_opening(ca.DM(z), W, c)).ravel()
        errors.append(np.max(np.abs(a - exact)))
        assert errors[-1] <= c / 2 + 1e-15                     # within c_r/2 of the clamp
        null = float(radial_opening(0.0, W, c))
        assert null == pytest.approx(c / 2 - c * c / (4 * W), rel=1e-9)
        # overlapped by c_r << |z| the leak is c_r^2/4 (1/|z| - 1/(|z| + w)), c_r^2 / (4 |z|)
        # for |z| << w
        z_o = 100 * c
        assert float(radial_opening(-z_o, W, c)) == pytest.approx(
            c * c / 4 * (1 / z_o - 1 / (z_o + W)), rel=1e-3)
    assert float(radial_opening(-1e-5, W, 1e-7)) == pytest.approx(1e-14 / 4e-5, rel=1e-2)
    assert errors[0] / errors[-1] == pytest.approx(100, rel=1e-2)   # linear in c_r
    assert float(radial_opening(0.3e-3, W, 0.0)) == pytest.approx(0.3e-3)   # c_r = 0: the clamp


def test_zero_clearance_gives_the_seeds_valve_exactly():
    sharp = orv_ocp.load(PROBLEMS / "figure2.toml")
    raw = copy.deepcopy(sharp.raw)
    raw["valve"]["crossflow"] = False
    a = orv_ocp.simulate(orv_ocp.from_dict(raw))
    raw["valve"]["radial_clearance"] = 1e-9
    b = orv_ocp.simulate(orv_ocp.from_dict(raw))
    assert np.max(np.abs(a.sample("pressure") - b.sample("pressure"))) < 1e-3 * PS


def test_null_leakage_of_one_metering_path():
    # a critically lapped 3-way valve at its null with a blocked load: the load settles at
    # (P_s + P_T)/2 and one path leaks Q_L = c_v (c_r/2) sqrt((P_s - P_T)/2) (MODEL.md 7.1)
    c_r = 10e-6
    t = table("mvs", 1, valve={"radial_clearance": f"{c_r * 1e6} um"},
              load={"kind": "isometric", "contraction": "0 mm"},
              simulate={"duration": "3 s", "spool_points": [[0.0, 0.0], [3.0, 0.0]], "samples": 31})
    run = orv_ocp.simulate(orv_ocp.from_dict(t))
    P = run.sample("pressure")[0]
    assert P[-1] == pytest.approx(0.5 * (PS + PT), rel=1e-4)
    ports = run.model.valve.ports
    leak = float(run.sample("supply_flow")[-1])
    formula = ports.c_v * ports.null_leakage * math.sqrt(0.5 * (PS - PT))
    assert leak == pytest.approx(formula, rel=1e-4)
    assert ports.null_leakage == pytest.approx(c_r / 2, rel=2 * c_r / W)


def test_chamber_limits():
    ports = Ports(C_V, W, 0.0, 1e3)
    # every port closed (sharp valve): the chamber sits at supply
    feed = SupplyChamber(W)
    assert _chamber_pressure(feed, ports, ((0, 1),), [0.0, 0.0], [2e5, 1e5]) == pytest.approx(PS, abs=1.0)
    # a FAM above supply lifts the chamber above supply
    assert _chamber_pressure(feed, ports, ((0, 1),), [1e-3, 0.0], [7e5, 1e5]) > PS
    # a wide supply port: the chamber is the supply, no crossflow (the no-crossflow model)
    wide = SupplyChamber(1e3)
    a, P = [W, W], [5e5, 2e5]
    pn = _chamber_pressure(wide, ports, ((0, 1),), a, P)
    assert pn == pytest.approx(PS, rel=1e-5)
    f = wide.feed(ports, ((0, 1),), a, P, [pn], PS)
    for k in range(2):
        assert float(f.inflow[k]) == pytest.approx(float(ports.flow(a[k], PS, P[k])), rel=1e-5)
    # a closed supply port: two open ports exchange through a_i a_j / sqrt(a_i^2 + a_j^2)
    narrow = SupplyChamber(1e-12)
    a, P = [1.5e-3, 0.5e-3], [5e5, 1e5]
    pn = _chamber_pressure(narrow, ports, ((0, 1),), a, P)
    f = narrow.feed(ports, ((0, 1),), a, P, [pn], PS)
    c_l = narrow.coefficients(ports)[0]
    effective = a[0] * a[1] / math.hypot(*a)
    assert float(f.inflow[1]) == pytest.approx(c_l * effective * math.sqrt(P[0] - P[1]), rel=1e-3)
    assert effective < min(a) < max(a) / math.sqrt(2) * 2   # eq. 4's max(a_i, a_j) overstates it


def test_rated_flow_through_one_fully_open_port():
    # the series path (supply port and land) at full opening passes the datasheet's rated flow
    # under the rated drop per land, whatever the supply port width
    for w_p in (0.5e-3, 2e-3, 8e-3):
        ports = Ports(C_V, W, 0.0, 1e-3)
        feed = SupplyChamber(w_p)
        P = [PS - 35e5 / 10]
        pn = _chamber_pressure(feed, ports, ((0,),), [W], P)
        q = float(feed.feed(ports, ((0,),), [W], P, [pn], PS).inflow[0])
        assert q == pytest.approx(C_V * W * math.sqrt(PS - P[0]), rel=1e-6)


def test_model_solve_algebraic_matches_an_independent_bisection():
    model = orv_ocp.from_dict(table("orv", 3, valve={"model": "chamber"})).model()
    rng = np.random.default_rng(3)
    states = np.zeros((len(model.states), 20))
    states[0] = rng.uniform(*model.valve.stroke, 20)
    states[1:4] = rng.uniform(0, 7e5, (3, 20))
    z = model.solve_algebraic(states, np.zeros((1, 20)))
    for i in range(20):
        a, _ = model.valve.openings([states[0, i]])
        a = [float(ca.evalf(ca.substitute(ak, model.x, ca.DM(states[:, i])))) if isinstance(ak, ca.SX) else ak
             for ak in a]
        ref = _chamber_pressure(model.valve.feed, model.valve.ports, model.valve.chambers, a,
                                list(states[1:4, i]))
        assert z[0, i] == pytest.approx(ref, abs=1e-3)


@pytest.mark.parametrize("system", ["orv", "mvs"])
def test_mixing_rule_books_close_and_the_mvs_books_no_crossflow(system):
    t = table(system, 2, valve={"model": "chamber", "supply_port_width": "0.5 mm"},
              load={"kind": "mass-spring", "mass": "1 kg", "stiffness": "50000 N/m", "damping": "200 N s/m"},
              simulate={"duration": "1 s", "samples": 201, "spool_points":
                        [[0.0, 0.0] + ([0.0] if system == "mvs" else []),
                         [0.4, 3e-3] + ([2e-3] if system == "mvs" else []),
                         [1.0, -2e-3] + ([-2e-3] if system == "mvs" else [])]})
    run = orv_ocp.simulate(orv_ocp.from_dict(t))
    e = run.energy_summary()
    assert abs(e["balance_residual"]) <= 1e-9 * e["supply"]
    assert len(run.sample("node_pressure") if system == "mvs" else run.sample("node_pressure")[None]) == \
        (2 if system == "mvs" else 1)
    if system == "mvs":
        assert e["crossflow"] == 0.0
    else:
        assert e["crossflow"] > 0.0
    # the chamber's books agree with the port losses they split: (P_s - P_n) q_P + sum (P_n - P_k) q_k
    pn = np.atleast_2d(run.sample("node_pressure"))
    P = run.sample("pressure")
    q = run.sample("unit_inflow")
    groups = run.model.valve.chambers
    port_loss = sum((PS - pn[c]) * q[list(g)].sum(axis=0) + sum((pn[c] - P[k]) * q[k] for k in g)
                    for c, g in enumerate(groups))
    books = run.sample("power_meter_in") + run.sample("power_crossflow") + run.sample("power_backflow")
    np.testing.assert_allclose(books, port_loss, atol=1e-9 * np.max(np.abs(port_loss)))


def test_chamber_pressure_is_bracketed_above_supply_when_a_load_pushes():
    # a preloaded mass pushes the FAMs above supply: the chamber follows above supply, and the
    # supply takes flow back (backflow)
    t = table("orv", 1, valve={"model": "chamber"},
              load={"kind": "isometric", "contraction": "0 mm"},
              simulate={"duration": "0.2 s", "samples": 21, "initial_pressure": "0.6 MPa",
                        "spool_points": [[0.0, 1e-3], [0.2, 1e-3]]})
    p = orv_ocp.from_dict(t)
    model = p.model()
    x = model.state_vector(spool=[1e-3], pressure=[7e5])
    z = model.solve_algebraic(x[:, None], np.zeros((1, 1)))
    assert PS < z[0, 0] < 7e5
    f = model.signals(x=x, z=z, u=0)
    assert float(f["supply_flow"]) < 0 and float(f["power_backflow"]) > 0


def test_a_long_chamber_simulation_finds_its_consistent_start():
    # IDACalcIC took its trial step from CasADi's default first time and failed on 1000 s
    import copy
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "figure2_chamber.toml").raw)
    raw["simulate"] = {"duration": "1000 s", "spool_rate": "0.004 mm/s", "samples": 201}
    run = orv_ocp.simulate(orv_ocp.from_dict(raw))
    assert run.to_json()["solver"]["name"] == "idas" and run.energy["supply"] > 0


def test_bdf_up_to_order_5_is_the_more_accurate_and_order_2_is_the_fallback():
    # at the same tolerances BDF up to order 5 (MAX_ORDER) lands nearer a 1e-11 run than BDF2
    # (figure2_chamber's supply energy: 1e-7 against 4.4e-6 relative, measured)
    import importlib
    sim = importlib.import_module("orv_ocp.simulate")
    problem = orv_ocp.load(PROBLEMS / "figure2_chamber.toml")
    exact = orv_ocp.simulate(problem, rtol=1e-11, atol=1e-12).energy["supply"]
    high = orv_ocp.simulate(problem).energy["supply"]
    sim_max = sim.MAX_ORDER
    try:
        sim.MAX_ORDER = sim.SAFE_ORDER
        low = orv_ocp.simulate(problem).energy["supply"]
    finally:
        sim.MAX_ORDER = sim_max
    assert abs(high - exact) < 0.1 * abs(low - exact)
    assert abs(high - exact) < 1e-6 * exact
    # an integrator that fails at MAX_ORDER runs again at SAFE_ORDER (and only then)
    model = problem.model()
    grid = np.linspace(0.0, 0.05, 11)
    coeffs = np.zeros((2, len(grid)))
    coeffs[0] = 1e-3                      # the spool ramps open at 1 mm/s
    x0 = model.state_vector(spool=[0.0], pressure=[0.0, 0.0],
                            contraction=model.rest_contraction(np.zeros(2)))
    asked = []

    def make(order):
        asked.append(order)
        steps = 1 if order == sim.MAX_ORDER else 500000     # (one step: it fails)
        c = ca.SX.sym("c", 2)
        return sim.bundle_integrator(model, "plant", grid, lambda x, t: c[:1], c,
                                     max_steps=steps, max_order=order)

    out = sim.run_robust(model, make, x0, coeffs, coeffs[:1, 1])
    assert asked == [sim.MAX_ORDER, sim.SAFE_ORDER]
    assert np.all(np.isfinite(out["x"])) and out["x"][0, -1] == pytest.approx(5e-5, rel=1e-6)
