"""Energy books: they close, and the work and compression books agree with a second method
(the load's own mechanical energy; the compressed fluid's elastic energy)."""

import numpy as np
import pytest

import orv_ocp
from orv_ocp.physics.energy import balance_residual

from conftest import MASS_SPRING, PROBLEMS, table

RECRUIT_DERECRUIT = [[0.0, 0.0], [0.3, 3.5e-3], [0.6, 3.5e-3], [0.9, -1.5e-3], [1.2, -1.5e-3]]


def _closes(run):
    books = run.energy
    assert books["supply"] > 0
    assert abs(balance_residual(books)) <= 1e-6 * books["supply"]


def test_books_close_on_figure2():
    _closes(orv_ocp.simulate(orv_ocp.load(PROBLEMS / "figure2.toml")))


@pytest.mark.parametrize("system", ["orv", "mvs"])
def test_books_close_and_work_is_mechanical_on_a_mass_spring(system):
    spools = 1 if system == "orv" else 2
    points = [[t] + [s] * spools for t, s in RECRUIT_DERECRUIT]
    run = orv_ocp.simulate(orv_ocp.from_dict(table(
        system, 2, load=MASS_SPRING, simulate={"spool_points": points, "samples": 4001})),
        rtol=1e-9, atol=1e-10)
    _closes(run)
    books = run.energy
    assert books["exhaust"] > 0.05 * books["supply"]          # it did de-recruit
    x, v = run.sample("contraction"), run.sample("velocity")
    m, k, c, f0 = 2.0, 20000.0, 40.0, 10.0
    kinetic = 0.5 * m * (v[-1] ** 2 - v[0] ** 2)
    spring = 0.5 * k * (x[-1] ** 2 - x[0] ** 2) + f0 * (x[-1] - x[0])
    damping = np.trapezoid(c * v**2, run.t)
    mechanical = kinetic + spring + damping
    assert abs(books["work"] - mechanical) < 2e-3 * max(abs(mechanical), 1e-3) + 1e-6


def test_compression_book_is_the_fluids_elastic_energy():
    # isometric: V fixed, so int P beta V dP = beta V (P1^2 - P0^2) / 2 per unit
    run = orv_ocp.simulate(orv_ocp.from_dict(table(
        "orv", 2, load={"kind": "isometric", "contraction": "5 mm"},
        simulate={"spool_points": [[0.0, 0.0], [0.2, 3e-3], [0.4, 3e-3]], "samples": 201})))
    _closes(run)
    problem_fam = run.model.fams[0]
    volume = float(problem_fam.volume(5e-3 / 0.2))
    p = run.sample("pressure")
    expected = sum(1e-9 * volume * (pk[-1] ** 2 - pk[0] ** 2) / 2 for pk in p)
    assert run.energy["compression"] == pytest.approx(expected, rel=1e-5)
    assert run.energy["work"] == 0.0


@pytest.mark.parametrize("system", ["orv", "mvs"])
@pytest.mark.parametrize("units", [1, 3, 8])
def test_books_close_for_n_units(system, units):
    spools = 1 if system == "orv" else units
    top = 2e-3 * units if system == "orv" else 2e-3
    points = [[0.0] + [0.0] * spools, [0.5] + [top] * spools, [1.0] + [-top / 2] * spools]
    run = orv_ocp.simulate(orv_ocp.from_dict(table(
        system, units, load={"kind": "isometric", "contraction": "2 mm"},
        simulate={"spool_points": points, "samples": 201})))
    _closes(run)
    assert run.sample("pressure").shape == (units, len(run.t))
    assert run.model.parameters["supply_pressure"] == (6e5, "Pa")


def test_the_supply_book_splits_into_drawn_and_returned():
    # compare_default's stiff spring pushes fluid back through the open ports into the supply:
    # the net book hides it, the split shows it (and adds up to the net book)
    import orv_ocp
    from conftest import PROBLEMS
    sol = orv_ocp.solve(PROBLEMS / "compare_default.toml")
    e = sol.energy_summary()
    assert e["supply_returned"] > 0.25 * e["supply"]
    assert abs(e["supply_drawn"] - e["supply_returned"] - e["supply"]) < 0.01 * e["supply_drawn"]
    ramp = orv_ocp.simulate(PROBLEMS / "figure2.toml").energy_summary()      # a free ramp: none back
    assert ramp["supply_returned"] < 1e-6 * ramp["supply_drawn"]
    assert abs(ramp["supply_drawn"] - ramp["supply"]) < 1e-3 * ramp["supply"]


def test_one_sided_books_are_integrated_whatever_the_sample_count():
    # positive work, supply drawn and returned were trapezoids over the output samples: with 2
    # samples the efficiency of a 4 mm/s ramp read 0.0005 against 0.76
    import copy
    base = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")     # a mass-spring load
    summaries = []
    for samples in (2, 11, 1001):
        raw = copy.deepcopy(base.raw)
        raw["simulate"] = {"duration": "1 s", "spool_rate": "4 mm/s", "samples": samples}
        summaries.append(orv_ocp.simulate(orv_ocp.from_dict(raw, source=base.source)).energy_summary())
    for key in ("positive_work", "efficiency", "supply_drawn", "supply_returned"):
        values = [s[key] for s in summaries]
        assert max(values) - min(values) <= 1e-6 * max(1.0, abs(values[0])), (key, values)
    s = summaries[-1]
    assert s["supply_drawn"] - s["supply_returned"] == pytest.approx(s["supply"], rel=1e-6, abs=1e-9)


def test_a_run_the_books_error_control_fails_is_integrated_without_it(capfd, monkeypatch):
    # a 3-unit MVS on a sharp seed valve: with the compression book under CVODES's error
    # control a BDF2 step met a NaN (CV_REPTD_RHSFUNC_ERR); the states alone controlled, it runs.
    # (BDF up to order 5, the default, runs it with the books controlled: checked at the end)
    import importlib
    simulate_module = importlib.import_module("orv_ocp.simulate")
    monkeypatch.setattr(simulate_module, "MAX_ORDER", simulate_module.SAFE_ORDER)
    points = [[0.0, 3.80e-05, 4.36e-05, 1.0121e-03], [0.025, -1.4083e-03, 1.2785e-03, 7.331e-04],
              [0.05, 1.1484e-03, -1.2335e-03, 1.2095e-03], [0.075, -1.2347e-03, -1.6738e-03, 1.4209e-03],
              [0.1, 1.4451e-03, 1.5061e-03, -1.124e-04], [0.125, -9.038e-04, -1.9716e-03, 5.829e-04],
              [0.15, 8.796e-04, 1.3423e-03, -8.725e-04]]
    problem = orv_ocp.from_dict({
        "system": "mvs", "units": 3, "supply": {"pressure": "2 MPa"}, "fluid": {"bulk_modulus": "1.0 GPa"},
        "valve": {"rated_flow": "38 L/min", "rated_pressure_drop": "70 bar", "port_width": "2 mm",
                  "lap": "0 mm", "model": "seed", "radial_clearance": "0 mm", "crossflow": False},
        "fam": {"braid_angle": "33 deg", "radius": "4.76 mm", "length": "200 mm"},
        "load": {"kind": "isometric", "contraction": "3 mm"},
        "simulate": {"spool_points": points, "initial_pressure": "0 Pa", "duration": 0.141}})
    run = orv_ocp.simulate(problem)
    assert run.warnings[-1].startswith("the energy books were integrated without the integrator's "
                                       "error control on them")
    assert abs(balance_residual(run.energy)) < 1e-9 * run.energy["supply"]
    assert "NaN detected" not in capfd.readouterr().err
    monkeypatch.undo()
    default = orv_ocp.simulate(problem)
    assert not default.warnings
    assert default.energy["supply"] == pytest.approx(run.energy["supply"], rel=1e-5)
