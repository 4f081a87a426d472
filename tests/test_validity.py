"""Physical validity warnings (cavitation, stroke, spool speed) and the reference's reach over
the whole horizon (refused before solving)."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

import orv_ocp
from orv_ocp import ProblemError
from orv_ocp.cli import main
from orv_ocp.physics.fam import TonduLopezFAM
from orv_ocp.reference import Sine, Steps, Table, fine_times
from orv_ocp.statics import check_reach, force_range, static_reach
from orv_ocp.tasks import build_task
from orv_ocp.validity import ATMOSPHERE, physical_warnings

from conftest import PROBLEMS, table

SPRING = {"kind": "mass-spring", "mass": "1 kg", "stiffness": "20000 N/m"}


def _run(points, **valve):
    """A 1-unit ORV (the seed's sharp valve) on an undamped spring, along spool ``points``."""
    t = table("orv", 1, load=SPRING, valve=valve,
              simulate={"spool_points": points, "samples": 501})
    return orv_ocp.simulate(orv_ocp.from_dict(t))


def test_closing_on_a_moving_mass_cavitates():
    # fill for 4 ms, then close within 5 ms (0.4 m/s, under the 0.5 m/s limit): the mass goes
    # on contracting the closed FAM, whose oil pressure then falls far below vacuum
    run = _run([[0, 0.002], [0.004, 0.002], [0.009, 0.0], [0.05, 0.0]])
    p = run.sample("pressure")
    assert p.min() + ATMOSPHERE < 0
    # (and the FAM sucked below vacuum pushes: F = P dV/dx < 0)
    assert [w.split(":")[0] for w in run.warnings] == ["cavitation", "a unit pushes"]
    assert run.warnings[0].startswith("cavitation: pressure_1")
    # found on the integration's dense samples: no later than on the output's, and within
    # one output sample before it
    first = run.t[np.argmax(p + ATMOSPHERE <= 0)]
    found = float(re.search(r"from t = ([0-9.e+-]+) s", run.warnings[0]).group(1))
    assert first - (run.t[1] - run.t[0]) < found <= first
    assert run.to_json()["warnings"] == run.warnings


def test_a_gauge_pressure_above_minus_one_atmosphere_is_valid():
    run = _run([[0, 0.002], [0.004, 0.002], [0.009, 0.0], [0.05, 0.0]])
    # the same run with its pressures lifted to just above vacuum: no warning
    lifted = np.array(run.states)
    rows = [run.model.index("pressure_1")]
    lifted[rows] = np.maximum(lifted[rows], -ATMOSPHERE + 1.0)
    run2 = orv_ocp.trajectory.Trajectory(model=run.model, t=run.t, states=lifted,
                                         controls=run.controls, energy_t=run.energy_t)
    assert [w.split(":")[0] for w in physical_warnings(run2, max_spool_rate=0.5)] == ["a unit pushes"]
    lifted[rows[0], 100] = -ATMOSPHERE         # absolute exactly 0 cavitates
    run3 = orv_ocp.trajectory.Trajectory(model=run.model, t=run.t, states=lifted,
                                         controls=run.controls, energy_t=run.energy_t)
    assert [w.split(":")[0] for w in physical_warnings(run3)] == ["cavitation", "a unit pushes"]


def test_spool_beyond_stroke_and_too_fast():
    # 1-unit ORV stroke: -2 to 2 mm; a ramp to 3 mm in 2 ms is 1.5 m/s (limit 0.5 m/s)
    run = _run([[0, 0.0], [0.002, 0.003], [0.01, 0.003]])
    kinds = [w.split(":")[0] for w in run.warnings]
    assert kinds == ["spool beyond its stroke", "spool faster than max_spool_rate"]
    assert "reaches 3 mm" in run.warnings[0] and "-2 to 2 mm" in run.warnings[0]
    assert "1.5 m/s" in run.warnings[1]
    slow = _run([[0, 0.0], [0.01, 0.0015]])
    assert slow.warnings == []


def test_figure2_ramp_runs_past_the_stroke(tmp_path):
    # the seed's 2.16 mm/s for 4.4 s ends at 9.5 mm; the 2-unit ORV's stroke ends at 4 mm
    assert main(["simulate", str(PROBLEMS / "figure2.toml"), "--out", str(tmp_path), "--no-plots"]) == 0
    doc = json.loads((tmp_path / "result.json").read_text())
    assert len(doc["warnings"]) == 1 and "reaches 9.504 mm" in doc["warnings"][0]


# -- the reference within the bundle's static reach --------------------------------------------

def _problem(reference, horizon="2 s", load=None):
    t = table("orv", 2, load=load or {"kind": "mass-spring", "mass": "1 kg",
                                      "stiffness": "50000 N/m", "damping": "2000 N s/m"},
              valve={"model": "chamber"},
              ocp={"objective": "force-tracking", "horizon": horizon, "intervals": 20,
                   "reference": reference})
    return orv_ocp.from_dict(t, source=PROBLEMS / "test.toml")


def test_static_reach_is_the_supply_pressure_fixed_point():
    model = _problem({"kind": "sine", "mean": 100, "amplitude": 10, "frequency": 1}).model()
    reach = static_reach(model)
    x = reach / 50000.0
    fam = model.fams[0]
    assert reach == pytest.approx(0.6e6 * 2 * float(fam.volume_gradient(x / fam.length)), rel=1e-9)
    assert 280 < reach < 290        # the 286 N the NLP flattened out at
    iso = _problem({"kind": "sine", "mean": 100, "amplitude": 10, "frequency": 1},
                   load={"kind": "isometric", "contraction": "10 mm"}).model()
    assert static_reach(iso) == pytest.approx(0.6e6 * 2 * float(fam.volume_gradient(0.05)))


def test_reference_above_reach_is_refused_naming_time_and_reach(tmp_path):
    text = (PROBLEMS / "orv_force_tracking.toml").read_text().replace(
        'mean = "140 N", amplitude = "100 N", frequency = "0.75 Hz"',
        'mean = "250 N", amplitude = "60 N", frequency = "0.5 Hz"')
    path = tmp_path / "too_strong.toml"
    path.write_text(text)
    with pytest.raises(ProblemError, match=r"static reach of 285\.5 N .* from t = 0\.20\d* s, to 310 N "
                                           r"at t = 0\.5 s"):
        build_task(orv_ocp.load(path))
    assert main(["solve", str(path), "--out", str(tmp_path / "out"), "--no-plots"]) == 2
    assert not (tmp_path / "out" / "result.json").exists()


def test_reach_is_checked_between_the_grid_points():
    # a 25 Hz sine is at its mean at every point of a 20 ms grid, its peaks lie between them
    ref = Sine(200.0, 100.0, 25.0)
    grid = np.linspace(0, 2, 101)
    assert np.allclose(ref(grid), 200.0)
    model = _problem({"kind": "sine", "mean": 100, "amplitude": 10, "frequency": 1}).model()
    assert ref(grid).max() < static_reach(model) < 300
    with pytest.raises(ProblemError, match=r"to 300 N at t = 0\.01 s"):
        check_reach(model, ref, 2.0)


def test_fine_times_hold_every_extremum():
    ref = Sine(0.0, 1.0, 7.3, phase=0.4)
    assert np.max(ref(fine_times(ref, 1.0, samples=11))) == pytest.approx(1.0, abs=1e-12)
    steps = Steps((0.0, 0.3), (10.0, 20.0), 0.05)
    assert {0.3, 0.35} <= set(np.round(fine_times(steps, 1.0, samples=3), 12))
    table_ref = Table((0.0, 0.123, 1.0), (0.0, 5.0, 0.0))
    assert 0.123 in fine_times(table_ref, 1.0, samples=3)


def test_reference_below_reach_is_refused():
    model = _problem({"kind": "sine", "mean": 100, "amplitude": 10, "frequency": 1}).model()
    lo, hi, gives = force_range(model, np.array([0.0, 100.0]))
    assert np.all(lo == 0.0) and np.all(gives) and hi[1] < hi[0]
    with pytest.raises(ProblemError, match=r"falls below the bundle's static reach of 0 N .* from "
                                           r"t = 1\.866 s, to -10 N at t = 2 s"):
        check_reach(model, Steps((0.0, 1.5), (50.0, -10.0), 0.5), 2.0)
    check_reach(model, Steps((0.0, 1.5), (50.0, 0.0), 0.5), 2.0)       # 0 N is held at tank


def test_csv_reference_must_reach_the_horizon(tmp_path):
    csv = tmp_path / "short.csv"
    csv.write_text("t, force\n0, 100\n0.5, 120\n1.5, 110\n")
    ok = _problem({"kind": "csv", "path": str(csv)}, horizon="1.5 s")
    build_task(ok)
    # refused when the file is loaded (every table is checked then), whatever the verb
    with pytest.raises(ProblemError, match=r"\[ocp\.reference\] path '.*short\.csv' ends at "
                                           r"t = 1\.5 s, before the horizon 2 s"):
        build_task(_problem({"kind": "csv", "path": str(csv)}, horizon="2 s"))


def test_mvs_spool_beyond_its_stroke_is_named():
    # a prescribed MVS spool past its stop: the openings saturate, but no real spool goes there
    t = table("mvs", 3, load={"kind": "isometric", "contraction": "5 mm"},
              simulate={"spool_points": [[0, 0.004, 0.0, -0.003], [0.01, 0.004, 0.0, -0.003]]})
    run = orv_ocp.simulate(orv_ocp.from_dict(t))
    assert len(run.warnings) == 1
    assert run.warnings[0].startswith("spool beyond its stroke: spool_1 reaches 4 mm")
    assert "(and 1 more)" in run.warnings[0]


def test_an_mvs_solution_stays_within_the_stroke():
    # the OCP's bounds are the stroke: the MVS optimiser never parks a spool past its stop
    problem = orv_ocp.load(PROBLEMS / "mvs_force_tracking.toml")
    lo, hi = problem.model().valve.stroke
    task = build_task(problem)
    for k, var in enumerate(task.model.states[:task.model.valve.spools]):
        assert (var.lower, var.upper) == (lo, hi)


def test_quasi_static_flow_demand_is_what_the_optimum_draws():
    # the shipped ORV task: its optimum's peak inflow is the static path's demand
    from orv_ocp.statics import flow_demand, supply_capacity
    problem = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    model = problem.model()
    demand, when = flow_demand(model, problem.ocp.reference, problem.ocp.horizon)
    sol = orv_ocp.solve(problem)
    assert sol.success
    drawn = np.max(np.sum(np.atleast_2d(sol.sample("unit_inflow")), axis=0))
    assert demand == pytest.approx(drawn, rel=0.1)
    assert demand < supply_capacity(model) and build_task(problem).warnings == []


def _stepped(first: str, second: str):
    """Four units on a 1 L/min valve, min energy, stepped from ``first`` to ``second`` at
    0.5 s in 0.2 s."""
    t = table("orv", 4, load={"kind": "mass-spring", "mass": "2 kg", "stiffness": "54000 N/m"},
              valve={"model": "chamber", "rated_flow": "1 L/min"})
    t["ocp"] = {"objective": "min-energy", "horizon": "1 s",
                "reference": {"kind": "steps", "times": [0.0, 0.5], "values": [first, second],
                              "rise_time": "0.2 s"}}
    return build_task(orv_ocp.from_dict(t))


def test_a_reference_faster_than_the_valve_is_a_warning():
    # four units stepped up in 0.2 s through a 1 L/min valve: more flow than it can pass
    task = _stepped("60 N", "340 N")
    assert len(task.warnings) == 1
    assert task.warnings[0].startswith("the reference asks for more flow than the valve passes")
    assert "a min-energy band cannot hold" in task.warnings[0]


def test_a_reference_falling_faster_than_the_valve_vents_is_a_warning_and_cannot_be_followed():
    # four units stepped down in 0.2 s through a 1 L/min valve: the fully recruited unit must
    # vent faster than its tank port passes even from supply pressure
    from orv_ocp.simulate import replay
    from orv_ocp.statics import vent_capacity, vent_demand
    task = _stepped("340 N", "60 N")
    vents = [w for w in task.warnings
             if w.startswith("the reference falls faster than the valve vents")]
    assert len(vents) == 1 and "a min-energy band cannot hold" in vents[0]
    model, ref = task.model, task.settings.reference
    vent, unit, when = vent_demand(model, ref, task.settings.horizon)
    assert 0.5 <= when <= 0.7 and vent > vent_capacity(model)
    # the capacity is the model's own tank flow: the unit at supply, its tank port fully open
    # (the clearance's smooth opening is within 1e-5 of the port width there)
    lo, _ = model.valve.stroke
    x = model.state_vector(spool=[lo], pressure=[model.supply_pressure] * 4,
                           contraction=model.rest_contraction([model.supply_pressure] * 4))
    z = model.solve_algebraic(x[:, None], np.zeros((1, 1)))
    out = model.signals(x=x, z=z, u=np.zeros(1))
    tank_flow = np.array(out["tank_flow"]).ravel()
    assert tank_flow[unit] == pytest.approx(vent_capacity(model), rel=1e-5)
    # the fastest venting there is (the spool driven to the tank end within 1 ms of the step's
    # start, every port fully open to tank) still lags the reference by more than the band
    # all through the step's second half
    travel = abs(lo - task.x0[0])
    grid = np.array([0.0, 0.5, 0.501, 0.7])
    controls = np.array([[0.0, -travel / 1e-3, 0.0]])
    samples = np.union1d(np.linspace(0.0, 0.7, 141), grid)
    states, algebraics, _ = replay(model, task.x0, grid, controls, samples)
    force = np.array(model.signals.map(len(samples))(
        x=states, z=algebraics, u=np.zeros((1, len(samples))))["force"]).ravel()
    late = samples >= 0.6
    assert np.min(force[late] - ref(samples[late])) > task.settings.tolerance


def test_a_reference_beyond_what_the_spools_command_opens_is_refused():
    # a dynamic spool settles at gain x command_bound at most: 0.5 mm never opens unit 2's port
    import copy
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_force_tracking.toml").raw)
    raw["valve"].update(spool="dynamic", gain="0.5 mm")
    with pytest.raises(ProblemError, match=r"\[ocp\] reference force [0-9.]+ N at t = .* is beyond what "
                                           r"the spool can open: .* 0.5 mm at most, where unit\(s\) 2 "
                                           r"stay at tank"):
        build_task(orv_ocp.from_dict(raw))


def test_an_isotonic_load_says_it_holds_only_its_preload():
    import copy
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_force_tracking.toml").raw)
    raw["load"].update(stiffness="0 N/m", preload="100 N")
    raw["ocp"]["reference"] = {"kind": "steps", "times": [0.0], "values": ["140 N"]}
    task = build_task(orv_ocp.from_dict(raw))
    assert any(w.startswith('[ocp] initial = "reference": the isotonic load (stiffness 0) holds only '
                            'its preload 100 N') for w in task.warnings)
    assert any("away from the isotonic load's preload 100 N on 100 % of the horizon" in w
               for w in task.warnings)


def test_a_preload_no_unit_balances_within_the_fams_range_is_refused():
    import copy
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_force_tracking.toml").raw)
    raw["load"].update(preload="-5000 N")
    raw["simulate"] = {"duration": "0.1 s", "spool_rate": "4 mm/s"}
    with pytest.raises(ProblemError, match=r"^\[load\] preload = -5000 N with stiffness = 5e\+04 N/m "
                                           r"puts the plate at rest at a contraction of 100 mm at "
                                           r"\[simulate\]'s initial_pressure, outside the FAMs' range"):
        orv_ocp.simulate(orv_ocp.from_dict(raw))


def test_a_plate_carried_past_the_zero_force_contraction_is_flagged():
    # 20 kg on a soft spring, undamped: the plate overshoots where the FAM's force vanishes,
    # and the Tondu-Lopez force there turns negative (a FAM that pushes)
    p = orv_ocp.from_dict({
        "system": "orv", "units": 1, "supply": {"pressure": "0.6 MPa"}, "valve": {"preset": "moog_g771"},
        "load": {"kind": "mass-spring", "mass": "20 kg", "stiffness": "100 N/m", "damping": "0 N s/m"},
        "simulate": {"duration": "1 s", "spool_points": [[0, 0.0], [0.01, 0.002], [1, 0.002]]}})
    run = orv_ocp.simulate(p)
    line = [w for w in run.warnings if w.startswith("contraction beyond the FAMs' range")]
    x_max = p.model().fams[0].length * p.model().fams[0].max_strain
    assert np.max(run.states[run.model.index("contraction")]) > x_max
    assert line and "a FAM would push there" in line[0] and "62.32 mm" in line[0]
    # a gentle spring keeps it inside: no such line
    p.raw["load"]["stiffness"] = "20000 N/m"
    p.raw["load"]["damping"] = "2000 N s/m"
    quiet = orv_ocp.simulate(orv_ocp.from_dict(p.raw))
    assert not [w for w in quiet.warnings if w.startswith("contraction beyond")]


def test_fibre_stretch_limit_bounds_the_contraction():
    # V = pi r0^2 l0 (1 - eps) (b - a (1 - eps)^2 / 3) vanishes where 1 - eps = 1 / cos(alpha0)
    fam = TonduLopezFAM(braid_angle=np.radians(20.0), radius=4.76e-3, length=0.2)
    assert fam.volume(fam.min_strain) == pytest.approx(0.0, abs=1e-18)
    assert fam.volume(fam.min_strain + 1e-3) > 0 > fam.volume(fam.min_strain - 1e-3)
    assert fam.min_strain == pytest.approx(-0.0642, abs=1e-4)


@pytest.mark.parametrize("load, message", [
    ({"kind": "isometric", "contraction": "-20 mm"},          # past 20 deg's -12.84 mm
     "[load] contraction must be between the stretch limit"),
    ({"kind": "mass-spring", "mass": "1 kg", "stiffness": "0 N/m", "preload": "-300 N"},
     "[load] preload = -300 N with stiffness = 0 N/m has no rest"),     # isotonic, units at tank
])
def test_a_start_outside_the_fams_range_is_refused(tmp_path, load, message):
    text = (f'system = "mvs"\nunits = 2\n[supply]\npressure = "0.6 MPa"\n[valve]\npreset = "moog_g771"\n[fam]\nbraid_angle = "20 deg"\n'
            f'[load]\n' + "".join(f'{k} = "{v}"\n' for k, v in load.items()) +
            '[simulate]\nduration = "0.5 s"\nspool_points = [[0, 0.0, 0.0], [0.1, 0.002, 0.002]]\n')
    path = tmp_path / "p.toml"
    path.write_text(text)
    proc = subprocess.run([sys.executable, "-m", "orv_ocp.cli", "simulate", str(path), "--out",
                           str(tmp_path / "o"), "--no-plots"], capture_output=True, text=True)
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_a_unit_sucked_below_the_default_floor_that_pushes_is_flagged():
    # closing on a moving mass sucks the closed FAM below 0 gauge: F = P dV/dx turns into a push
    # of 310 N that no braid can give; held open, the same fill pushes nothing
    run = _run([[0, 0.002], [0.004, 0.002], [0.009, 0.0], [0.05, 0.0]])
    unit = run.signals["unit_force"][0]
    line = [w for w in run.warnings if w.startswith("a unit pushes: unit 1's force falls to")]
    assert unit.min() < -300 and line
    # (found on the integration's dense points: at least as deep as the output's samples)
    assert float(re.search(r"falls to (\S+) N", line[0]).group(1)) <= unit.min() * (1 - 1e-4)
    held = _run([[0, 0.002], [0.05, 0.002]])
    assert not any(w.startswith("a unit pushes") for w in held.warnings)
