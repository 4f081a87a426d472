"""Air as a working fluid (MODEL.md 8): ISO 6358 against hand-computed values, its C1 joints,
mass conservation, the isothermal exergy books, ORV(1) = MVS(1), and the bad-input errors."""

from __future__ import annotations

import copy
import math
import os
import subprocess
import sys

import numpy as np
import pytest

import orv_ocp
from orv_ocp.errors import ProblemError
from orv_ocp.physics.fluids import GAS_CONSTANT_AIR, Air
from orv_ocp.physics.orifice import LAMINAR_RATIO, PneumaticOrifice, iso6358_psi
from orv_ocp.problem import from_dict
from orv_ocp.simulate import simulate

from conftest import PROBLEMS

P0 = 101325.0
AIR = Air(temperature=293.15)
LAW = PneumaticOrifice(AIR, 0.3)
C = 1e-8   # m^3/(s Pa)


def air_table(system="orv", units=2, *, load=None, simulate=None, fluid=None, valve=None,
              supply="138 kPa"):
    t = {"name": "air", "system": system, "units": units,
         "supply": {"pressure": supply},
         "fluid": {"preset": "air", **(fluid or {})},
         "valve": {"preset": "festo_mpye_5_m5", **(valve or {})},
         "fam": {"braid_angle": "33 deg", "radius": "4.76 mm", "length": "200 mm"},
         "load": load or {"kind": "free"}}
    if simulate is not None:
        t["simulate"] = simulate
    return copy.deepcopy(t)


RAMP = {"duration": "2.2 s", "spool_rate": "2.16 mm/s", "spool_start": "-1 mm"}


# -- the orifice law -------------------------------------------------------------------------
def test_choked_flow_is_the_hand_computed_value():
    # 600 kPa gauge into the atmosphere: r = 101.325/701.325 = 0.144 < b, choked
    expected = C * 1.185 * (600e3 + P0) * 1.0
    assert float(LAW.flow(C, 600e3, 0.0)) == pytest.approx(expected, rel=1e-12)
    assert float(LAW.flow(C, 0.0, 600e3)) == pytest.approx(-expected, rel=1e-12)   # symmetry


def test_subsonic_flow_is_the_hand_computed_value_at_another_temperature():
    warm = PneumaticOrifice(Air(temperature=313.15), 0.3)
    pu, pd = 200e3 + P0, 150e3 + P0
    r = pd / pu                                   # 0.8341
    psi = math.sqrt(1 - ((r - 0.3) / 0.7) ** 2)   # 0.6464
    expected = C * 1.185 * pu * math.sqrt(293.15 / 313.15) * psi
    assert 0.64 < psi < 0.65
    assert float(warm.flow(C, 200e3, 150e3)) == pytest.approx(expected, rel=1e-12)


def _value_and_slopes(f, x, h):
    left = (f(x) - f(x - h)) / h
    right = (f(x + h) - f(x)) / h
    return f(x - h), f(x + h), left, right


@pytest.mark.parametrize("b", [0.2, 0.3, 0.5])
def test_psi_is_c1_at_the_critical_ratio_and_at_the_laminar_branch(b):
    psi = lambda r: float(iso6358_psi(r, b))
    lo, hi, left, right = _value_and_slopes(psi, b, 1e-7)
    assert lo == pytest.approx(1.0, abs=1e-12) and hi == pytest.approx(1.0, abs=1e-12)
    assert abs(left) < 1e-5 and abs(right) < 1e-5
    r_l = LAMINAR_RATIO
    lo, hi, left, right = _value_and_slopes(psi, r_l, 1e-9)
    assert hi == pytest.approx(lo, abs=1e-7)
    assert right == pytest.approx(left, rel=1e-3)
    exact_slope = -((r_l - b) / (1 - b)) / ((1 - b) * math.sqrt(1 - ((r_l - b) / (1 - b)) ** 2))
    assert left == pytest.approx(exact_slope, rel=1e-3)
    assert psi(1.0) == 0.0 and psi(0.9995) > 0            # laminar branch, closing at r = 1


def test_flow_is_c1_through_zero_drop():
    p = 50e3
    g = lambda dp: float(LAW.flow(C, p + dp, p))
    h = 1.0
    assert g(0.0) == 0.0
    slope_fwd, slope_back = (g(h) - g(0.0)) / h, (g(0.0) - g(-h)) / h
    assert slope_fwd == pytest.approx(slope_back, rel=1e-3) and slope_fwd > 0


# -- the model -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ramp_run():
    return simulate(from_dict(air_table(simulate=dict(RAMP, samples=2001))))


def test_isothermal_books_close_and_compression_is_the_stored_exergy(ramp_run):
    run = ramp_run
    e = run.energy_summary()
    assert e["supply"] > 1.0
    assert abs(e["balance_residual"]) <= 1e-9 * e["supply"]
    assert e["tank_return"] == 0.0 and "energy_residual" not in e
    phi = 0.0
    for k, fam in enumerate(run.model.fams):
        for i, sign in ((-1, 1.0), (0, -1.0)):
            eps = run.signals["strain"][k, i]
            phi += sign * AIR.stored_exergy(float(fam.volume(eps)), run.signals["pressure"][k, i])
    assert e["compression"] == pytest.approx(phi, rel=1e-6)


def test_mass_is_conserved(ramp_run):
    run = ramp_run
    R, T = GAS_CONSTANT_AIR, 293.15
    mass = sum((run.signals["pressure"][k] + P0) * run.model.fams[k].volume(run.signals["strain"][k])
               for k in range(2)) / (R * T)
    net = run.signals["supply_flow"][0] - run.signals["tank_flow"].sum(axis=0)
    delivered = np.trapezoid(net, run.t)
    assert delivered > 1e-5
    assert mass[-1] - mass[0] == pytest.approx(delivered, rel=2e-3)


def test_the_ramp_recruits_the_units_in_order(ramp_run):
    p = ramp_run.signals["pressure"]
    t1 = ramp_run.t[np.argmax(p[0] > 0.9 * 138e3)]
    t2_start = ramp_run.t[np.argmax(p[1] > 0.05 * 138e3)]
    assert t2_start > t1 + 0.2


def test_polytropic_books_report_their_residual():
    run = simulate(from_dict(air_table(fluid={"polytropic_exponent": 1.3},
                                       simulate=dict(RAMP, samples=401))))
    e = run.energy_summary()
    assert "energy_residual" in e and abs(e["energy_residual"]) > 1e-4 * e["supply"]
    assert "energy_residual" in run.to_json()["energy_summary"]


def test_air_orv_of_one_unit_is_the_air_mvs_of_one_unit():
    sim = {"duration": "0.5 s", "spool_points": [[0.0, -1e-3], [0.2, 1e-3], [0.5, 1e-3]],
           "samples": 201}
    orv = simulate(from_dict(air_table("orv", 1, simulate=sim)))
    mvs = simulate(from_dict(air_table("mvs", 1, simulate=sim)))
    assert orv.signals["pressure"][0, -1] > 100e3
    np.testing.assert_allclose(orv.signals["pressure"], mvs.signals["pressure"], rtol=0, atol=1e-3)
    assert orv.energy["supply"] == pytest.approx(mvs.energy["supply"], rel=1e-7)


ISOMETRIC = {"kind": "isometric", "contraction": "10 mm"}
MASS_SPRING = {"kind": "mass-spring", "mass": "0.5 kg", "stiffness": "500 N/m",
               "damping": "5 N s/m"}


@pytest.mark.parametrize("load", [ISOMETRIC, MASS_SPRING])
def test_force_is_tondu_lopez_on_gauge_pressure_and_books_close(load):
    sim = {"duration": "1.0 s", "spool_points": [[0.0, 0.0], [0.1, 4e-3], [1.0, 4e-3]],
           "samples": 201}
    run = simulate(from_dict(air_table(load=load, simulate=sim, supply="300 kPa")))
    fam = run.model.fams[0]
    eps = run.signals["strain"][0, -1]
    p_gauge = run.signals["pressure"][0, -1]
    assert p_gauge == pytest.approx(300e3, rel=1e-3)
    expected = math.pi * 4.76e-3 ** 2 * p_gauge * (fam.a * (1 - eps) ** 2 - fam.b)
    assert run.signals["unit_force"][0, -1] == pytest.approx(expected, rel=1e-12)
    e = run.energy_summary()
    assert abs(e["balance_residual"]) <= 1e-9 * e["supply"]
    if load is MASS_SPRING:
        assert e["work"] > 0.01 and run.signals["contraction"][0, -1] > 1e-3


# -- bad input -------------------------------------------------------------------------------
def _with(**changes):
    t = air_table()
    for path, value in changes.items():
        section, key = path.split("__")
        if value is None:
            t[section].pop(key, None)
        else:
            t[section][key] = value
    return t


BAD = [
    (lambda: _with(valve__rated_flow="38 L/min"), "[valve] rated_flow"),
    (lambda: _with(fluid__bulk_modulus="1 GPa"), "[fluid] bulk_modulus"),
    (lambda: _with(fluid__compressibility="1e-9 1/Pa"), "[fluid] compressibility"),
    (lambda: _with(valve__model="seed"), "[valve] model must be \"chamber\" with air"),
    (lambda: _with(supply__tank_pressure="10 kPa"), "[supply] tank_pressure must be 0 with air"),
    (lambda: _with(valve__critical_pressure_ratio=1.0), "[valve] critical_pressure_ratio must be between 0 and 0.99"),
    (lambda: _with(valve__critical_pressure_ratio=0), "[valve] critical_pressure_ratio must be between 0 and 0.99"),
    (lambda: _with(fluid__temperature="-273.15 degC"), "[fluid] temperature must be above air's critical temperature, 132.5 K"),
    (lambda: _with(fluid__temperature=0), "[fluid] temperature must be above air's critical temperature, 132.5 K"),
    (lambda: _with(supply__pressure="0 kPa"), "[supply] pressure must be above 0 gauge"),
    (lambda: _with(supply__pressure="-20 kPa"), "[supply] pressure must be above 0 gauge"),
    (lambda: _with(fluid__polytropic_exponent=0.8), "[fluid] polytropic_exponent must be between 1"),
    (lambda: _with(valve__sonic_conductance="3 bar"), "[valve] sonic_conductance must be a conductance"),
]


@pytest.mark.parametrize("make, message", BAD)
def test_bad_air_input_is_one_line_naming_the_key(make, message):
    with pytest.raises(ProblemError) as err:
        from_dict(make())
    text = str(err.value)
    assert message in text and "\n" not in text, text


def test_liquid_with_sonic_conductance_is_refused():
    from conftest import table
    t = table(valve={"model": "chamber", "sonic_conductance": "0.4 dm^3/(s*bar)"})
    with pytest.raises(ProblemError, match=r"\[valve\] sonic_conductance is not a key of a valve for liquid"):
        from_dict(t)
    t = table()
    t["fluid"]["temperature"] = "20 degC"
    with pytest.raises(ProblemError, match=r"\[fluid\] temperature is a key of kind = \"air\""):
        from_dict(t)


def test_bad_air_file_exits_2_with_one_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('system = "orv"\nunits = 2\n[supply]\npressure = "138 kPa"\n'
                    '[fluid]\nkind = "air"\nbulk_modulus = "1 GPa"\n')
    proc = subprocess.run([sys.executable, "-m", "orv_ocp.cli", "simulate", str(path), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "[fluid] bulk_modulus" in proc.stderr


def test_parameters_name_the_air():
    p = from_dict(air_table())
    params = p.parameters()
    assert params["fluid"] == {"kind": "air", "temperature": 293.15, "polytropic_exponent": 1.0,
                               "atmosphere": 101325.0}
    assert p.valve.sonic_conductance == pytest.approx(0.393e-3 / 1e5)
    model = p.model().parameters
    assert model["critical_pressure_ratio"] == (0.3, "1")


def test_seed_pneumatic_shows_the_sequential_activation_of_figure_5():
    from conftest import PROBLEMS
    run = simulate(PROBLEMS / "seed_pneumatic.toml")
    p, t = run.signals["pressure"] / 138e3, run.t
    up1 = t[np.argmax(p[0] > 0.95)]
    start2 = t[np.argmax(p[1] > 0.02)]
    assert 0.2 < up1 < start2 - 0.3          # unit 2 starts only once unit 1 is well up
    assert p[1, np.searchsorted(t, up1)] < 1e-3
    assert p[0, -1] > 0.999 and p[1, -1] > 0.999
    e = run.energy_summary()
    assert abs(e["balance_residual"]) <= 1e-9 * e["supply"]


# -- optimal control on air ------------------------------------------------------------------
@pytest.fixture(scope="module")
def air_tracking():
    from conftest import PROBLEMS
    return orv_ocp.solve(PROBLEMS / "air_force_tracking.toml")


def test_air_force_tracking_is_verified_on_its_own_model(air_tracking):
    sol = air_tracking
    assert sol.success, sol.status
    v = sol.verification
    assert v["passed"] and v["model"] == "the problem's own" and v["force_rms"] < 0.02
    assert sol.tracking_rmse < 0.02 * 150.0
    assert abs(sol.energy_summary()["balance_residual"]) <= 1e-6 * sol.energy["supply"]
    assert sol.energy["tank_return"] == 0.0


def test_air_min_energy_keeps_the_band_and_verifies():
    from conftest import PROBLEMS
    t = orv_ocp.problem.read_toml(PROBLEMS / "air_force_tracking.toml", "air")
    t["ocp"].update(objective="min-energy", tolerance="5 N")
    sol = orv_ocp.solve(from_dict(t))
    assert sol.success and sol.verification["passed"], sol.status
    grid = np.isin(sol.t, sol.nlp.t_grid) & (sol.t > 0)
    assert np.abs(sol.sample("force") - sol.force_ref)[grid].max() <= 5.0 + 1e-3


def test_air_compare_books_are_exergy_and_the_mvs_tracks_at_least_as_well():
    from conftest import PROBLEMS
    from orv_ocp.compare import compare
    result = compare(orv_ocp.load(PROBLEMS / "air_compare.toml"))
    doc = result.to_json()
    assert result.success
    assert doc["orv"]["books"] == doc["mvs"]["books"] == "exergy"
    assert doc["mvs"]["objective"] <= doc["orv"]["objective"] * (1 + 1e-6)
    assert doc["orv"]["energy"]["crossflow"] > 0 and doc["mvs"]["energy"]["crossflow"] == 0


# -- MPC and codegen on air ------------------------------------------------------------------
@pytest.fixture(scope="module")
def air_closed_loop():
    from conftest import PROBLEMS
    from orv_ocp.mpc.controller import run_closed_loop
    return run_closed_loop(orv_ocp.load(PROBLEMS / "air_mpc.toml"))


def test_air_mpc_tracks_within_5_percent_of_the_peak(air_closed_loop):
    run = air_closed_loop
    peak = np.max(np.abs(run.force_ref))
    assert peak == pytest.approx(150.0, rel=1e-3)
    assert run.tracking_rmse < 0.05 * peak and run.qp_failures == 0
    assert abs(run.energy_summary()["balance_residual"]) <= 1e-6 * run.energy["supply"]
    assert run.signals["pressure"].max() > 0.5 * 400e3          # unit 2 is recruited


@pytest.mark.slow
def test_air_generated_c_matches_the_python_step(tmp_path, air_closed_loop):
    import casadi as ca
    from conftest import PROBLEMS
    from orv_ocp.mpc.codegen import generate
    from orv_ocp.mpc.controller import MPC
    mpc = MPC(orv_ocp.load(PROBLEMS / "air_mpc.toml"))
    s, run = mpc.settings, air_closed_loop
    w = np.zeros(s.rti.horizon * len(mpc.model.controls))
    paths = generate(mpc.step_function, {"x": run.states[:, 0], "ref": s.reference(mpc.horizon_times),
                                         "w": w}, tmp_path, model=mpc.model,
                     sample_time=s.rti.sample_time)
    lib = ca.external("mpc_step", str(paths["library"]))
    for k in (0, 50, 120, 180):
        ref = s.reference(run.t[k] + mpc.horizon_times)
        for c, p in zip(lib(run.states[:, k], ref, w), mpc.step_function(run.states[:, k], ref, w)):
            np.testing.assert_allclose(np.array(c), np.array(p), rtol=1e-6, atol=1e-12)


def test_kind_air_alone_takes_the_air_defaults_and_the_pneumatic_valve():
    t = air_table()
    t["fluid"] = {"kind": "air", "temperature": "30 degC", "atmosphere": "95 kPa"}
    t["valve"] = {}
    p = from_dict(t)
    assert p.air == Air(temperature=303.15, polytropic_exponent=1.0, atmosphere=95e3)
    assert p.valve.sonic_conductance > 0 and p.valve.rated_flow == 0.0
    assert p.model().valve.ports.orifice.flow_unit == "kg/s"


def test_air_sizing_reports_standard_volume_flows(air_tracking):
    from orv_ocp.sizing import path_flow, sizing
    sz = sizing(air_tracking)
    mass = path_flow(air_tracking.model)                 # kg/s through one open path
    assert sz.path_flow == pytest.approx(mass / 1.185, rel=1e-12)
    # below one choked land's C_max p_s (two lands in series), above half of it
    one_land = 0.393e-8 * (400e3 + P0)
    assert 0.5 * one_land < sz.path_flow < one_land
    assert 0.05 < sz.peak_flow / sz.full_open_flow < 1.0 and not sz.oversized


def test_an_absolute_pressure_at_or_below_zero_is_a_warning_for_air(ramp_run):
    from orv_ocp.trajectory import Trajectory
    from orv_ocp.validity import physical_warnings
    run = ramp_run
    assert not [w for w in physical_warnings(run) if "absolute" in w]
    states = run.states.copy()
    states[run.model.index("pressure_1"), 10] = -P0 - 1.0
    bad = Trajectory(model=run.model, t=run.t, states=states, controls=run.controls,
                     energy_t=run.energy_t, algebraics=run.algebraics)
    lines = [w for w in physical_warnings(bad) if w.startswith("absolute pressure: pressure_1")]
    assert lines and "no gas" in lines[0]


def test_a_sweep_runs_on_air(tmp_path):
    # the sweep verb on air: both systems, every case verified, exergy books closing
    import csv

    from conftest import PROBLEMS
    from orv_ocp.sweep import load_sweep, run_sweep
    base = (PROBLEMS / "air_force_tracking.toml").read_text().replace(
        "intervals = 80", "intervals = 40").replace('horizon = "2 s"', 'horizon = "1 s"')
    (tmp_path / "base.toml").write_text(base)
    path = tmp_path / "sweep.toml"
    path.write_text('base = "base.toml"\n[grid]\nsystem = ["orv", "mvs"]\n')
    run_sweep(load_sweep(path), tmp_path / "out", workers=1, progress=False)
    with open(tmp_path / "out" / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted(r["system"] for r in rows) == ["mvs", "orv"]
    for r in rows:
        assert r["success"] == "True", r["status"]
        e = {k: float(r[k]) for k in ("supply", "meter_in", "exhaust", "crossflow", "backflow",
                                      "work", "compression", "tank_return")}
        residual = e["supply"] - e["tank_return"] - sum(v for k, v in e.items() if k not in ("supply", "tank_return"))
        assert abs(residual) <= 1e-6 * abs(e["supply"])


def test_a_sharp_edged_air_valve_simulates():
    # every land closed and no clearance: air's flow had no derivative at zero drop (fmax/fmin
    # tie), the chamber equation was singular and IDAS could not start (IDA_NO_RECOVERY)
    import copy
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "seed_pneumatic.toml").raw)
    raw["valve"]["radial_clearance"] = "0 mm"
    run = orv_ocp.simulate(orv_ocp.from_dict(raw, source=PROBLEMS / "seed_pneumatic.toml"))
    assert run.energy["supply"] > 0 and abs(run.energy_summary()["balance_residual"]) < 1e-9


def test_open_books_at_a_polytropic_exponent_are_said_and_isothermal_ones_are_not():
    # one FAM filled to 6 bar at n = 1.4: the exergy books miss by -26 % of the supply
    raw = {"system": "orv", "units": 1, "supply": {"pressure": "6 bar"},
           "fluid": {"preset": "air", "polytropic_exponent": 1.4},
           "valve": {"preset": "festo_mpye_5_m5", "supply_port_width": "2000 mm"},
           "load": {"kind": "isometric", "contraction": "0 mm"},
           "simulate": {"spool_points": [[0.0, 0.0], [0.004, 0.002], [0.3, 0.002]], "samples": 301}}
    run = orv_ocp.simulate(orv_ocp.from_dict(raw))
    residual = run.energy_summary()["energy_residual"]
    assert residual < -0.2 * run.energy["supply"]
    line = [w for w in run.warnings if w.startswith("the energy books do not close by")]
    assert line and f"{residual:.4g} J" in line[0]
    raw["fluid"]["polytropic_exponent"] = 1.0
    assert not any("books do not close" in w for w in orv_ocp.simulate(orv_ocp.from_dict(raw)).warnings)


def test_a_pressure_bound_below_absolute_zero_is_refused():
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "air_force_tracking.toml").raw)
    raw["ocp"]["pressure_min"] = "-1.2 bar"
    with pytest.raises(ProblemError, match=r"\[ocp\] pressure_min must be above absolute zero, "
                                           r"-101.325 kPa gauge \(got '-1.2 bar'\)"):
        orv_ocp.from_dict(raw)
