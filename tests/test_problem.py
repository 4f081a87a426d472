"""Problem files: quantities to SI, and bad input as one-line errors that name key, value, rule."""

import copy
import math
import tomllib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import orv_ocp
from orv_ocp import ProblemError
from orv_ocp.tasks import build_task

from conftest import PROBLEMS, table


def test_quantities_resolve_to_si():
    t = table(supply={"pressure": "20 psi", "tank_pressure": 0}, fluid={"compressibility": "1e-9 1/Pa"})
    p = orv_ocp.from_dict(t)
    assert p.supply_pressure == pytest.approx(137_895.1, rel=1e-6)
    assert p.compressibility == pytest.approx(1e-9)
    assert p.fams[0].braid_angle == pytest.approx(math.radians(33))
    assert p.valve.rated_flow == pytest.approx(38e-3 / 60)
    assert p.valve.rated_pressure_drop == pytest.approx(70e5)


def test_figure2_file_is_the_issue_setup():
    p = orv_ocp.load(PROBLEMS / "figure2.toml")
    assert (p.system, p.units, p.valve.spool, p.load.kind) == ("orv", 2, "ideal", "free")
    assert p.simulate.duration == 4.4 and p.simulate.points[-1][1] == pytest.approx(4.4 * 2.16e-3)
    assert 1 / p.compressibility == pytest.approx(1e9) and p.valve.lap == 0.0
    assert p.valve.crossflow and not orv_ocp.load(PROBLEMS / "figure2_no_crossflow.toml").valve.crossflow


def test_physical_valve_keys_and_defaults():
    p = orv_ocp.from_dict(_chamber())
    assert p.valve.model == "chamber" and p.valve.radial_clearance == pytest.approx(10e-6)
    assert p.valve.supply_port_width == p.valve.port_width and p.smoothing_free
    model = p.model()
    assert model.algebraic_names == ("node_pressure",) and len(model.algebraics) == 1
    mvs = orv_ocp.from_dict({**_chamber(supply_port_width="0.5 mm"), "system": "mvs"}).model()
    assert mvs.algebraic_names == ("node_pressure_1", "node_pressure_2")
    assert mvs.valve.feed.supply_port_width == 5e-4
    seed = orv_ocp.load(PROBLEMS / "figure2.toml")
    assert seed.valve.model == "seed" and seed.valve.radial_clearance == 0 and not seed.smoothing_free
    assert seed.model().algebraics == ()
    # seed model without crossflow takes a clearance; the chamber default needs no [valve] at all
    assert orv_ocp.from_dict(table(valve={"crossflow": False, "radial_clearance": "5 um"})).smoothing_free
    bare = table()
    del bare["valve"]
    assert orv_ocp.from_dict(bare).valve.model == "chamber"


def test_per_unit_fams():
    t = table(units=2)
    t["fam"] = [{"radius": "4 mm"}, {"radius": "6 mm"}]
    p = orv_ocp.from_dict(t)
    assert [f.radius for f in p.fams] == [4e-3, 6e-3] and p.fams[1].length == 0.2


@pytest.mark.parametrize("edit, message", [
    (lambda t: t["fam"].update(braid_angle="60 deg"), "[fam] braid_angle must be from 1 deg to below 54.74 deg (arctan sqrt 2, the magic angle) (got '60 deg')"),
    (lambda t: t["fam"].update(radius="3 bar"), "[fam] radius must be a length like '4.76 mm' (got '3 bar': its unit is not a length)"),
    (lambda t: t["fam"].update(length="-2 mm"), "[fam] length must be positive (got '-2 mm')"),
    (lambda t: t["supply"].update(pressure="0 Pa"), "[supply] pressure must be above tank_pressure (0 MPa) (got '0 Pa')"),
    (lambda t: t.update(units=0), "units must be at least 1 (got 0)"),
    (lambda t: t.update(units="two"), "units must be a whole number (got 'two')"),
    (lambda t: t["valve"].update(rated_flow="lots"), "[valve] rated_flow must be a flow like '38 L/min' (got 'lots': not a quantity)"),
    (lambda t: t["fluid"].update(bulk_modulus="1e-9 1/Pa"), "[fluid] bulk_modulus must be a pressure"),
    (lambda t: t["fluid"].update(bulk_modulus=1e-9), "[fluid] bulk_modulus must be between 10 kPa and 100 GPa (got 1e-15 MPa)"),
    (lambda t: t["fam"].update(braid_angel="30 deg"), "[fam] unknown key 'braid_angel' (did you mean 'braid_angle'?)"),
    (lambda t: t.update(system="hydraulic"), "system must be one of 'orv', 'mvs' (got 'hydraulic')"),
    (lambda t: t["supply"].update(pressure="1 MPa"), "[supply] pressure must be at most 0.7 MPa with the free load"),
])
def test_bad_input_names_key_value_rule(edit, message):
    t = table()
    edit(t)
    with pytest.raises(ProblemError) as err:
        orv_ocp.from_dict(t)
    assert str(err.value).startswith(message)
    assert "\n" not in str(err.value)


def _chamber(**valve):
    t = table()
    t["valve"] = {"model": "chamber", **valve}
    return t


@pytest.mark.parametrize("make, message", [
    (lambda: _chamber(radial_clearance="-1 um"), "[valve] radial_clearance must be between 0 and half the port width (0.001 m) (got '-1 um')"),
    (lambda: _chamber(radial_clearance="1.5 mm"), "[valve] radial_clearance must be between 0 and half the port width (0.001 m) (got '1.5 mm')"),
    (lambda: _chamber(supply_port_width="0 mm"), "[valve] supply_port_width must be positive (got '0 mm')"),
    (lambda: _chamber(supply_port_width="-1 mm"), "[valve] supply_port_width must be positive"),
    (lambda: _chamber(crossflow=True), '[valve] crossflow is not a key of model = "chamber"'),
    (lambda: _chamber(crossflow_gate="smooth"), '[valve] crossflow_gate is not a key of model = "chamber"'),
    (lambda: _chamber(model=True), "[valve] model must be one of 'chamber', 'seed' (got True)"),
    (lambda: _chamber(model="ideal"), "[valve] model must be one of 'chamber', 'seed' (got 'ideal')"),
    (lambda: table(valve={"radial_clearance": "5 um"}), "[valve] radial_clearance must be 0 with the seed's crossflow"),
    (lambda: table(valve={"supply_port_width": "1 mm"}), '[valve] supply_port_width needs model = "chamber"'),
    (lambda: _chamber(opening_smoothing="0.01 mm"), "[valve] opening_smoothing must be 0 with a radial clearance"),
])
def test_bad_physical_valve_input(make, message):
    t = make()
    with pytest.raises(ProblemError) as err:
        orv_ocp.from_dict(t)
    assert str(err.value).startswith(message)
    assert "\n" not in str(err.value)


# -- property: no mutation of a valid file escapes as anything but a ProblemError ----------------

BASE = tomllib.loads((PROBLEMS / "figure2.toml").read_text())
MASS = copy.deepcopy(BASE)
MASS["load"] = {"kind": "mass-spring", "mass": "2 kg", "stiffness": "2000 N/m", "damping": "20 N s/m"}
MASS["system"] = "mvs"
del MASS["valve"]["crossflow"]
MASS["simulate"] = {"spool_points": [[0.0, 0.0, 0.0], [1.0, 0.001, 0.002]]}


def _paths(t, prefix=()):
    for key, value in t.items():
        yield prefix + (key,)
        if isinstance(value, dict):
            yield from _paths(value, prefix + (key,))


NASTY = st.one_of(
    st.none().map(lambda _: "__delete__"),
    st.text(max_size=12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-10**20, max_value=10**20),
    st.booleans(),
    st.sampled_from(["3 bar", "-1 mm", "60 deg", "54.8 deg", "0 Pa", "1e400 Pa", "5 kg",
                     "nan mm", "2 mm/s", "1 GPa", "10 psi", "-0.6 MPa", "0.59 MPa", "1/0",
                     "mvs", "orv", "dynamic", "isometric", "mass-spring", "free", "1 m**3"]),
    st.lists(st.floats(allow_nan=False, max_value=1e3, min_value=-1e3), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(base=st.sampled_from([BASE, MASS]), data=st.data())
def test_mutated_problem_files_never_escape(base, data):
    t = copy.deepcopy(base)
    paths = list(_paths(t))
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(paths))
        parent = t
        for key in path[:-1]:
            parent = parent.get(key) if isinstance(parent, dict) else None
        if not isinstance(parent, dict):
            continue
        value = data.draw(NASTY)
        if value == "__delete__":
            parent.pop(path[-1], None)
        else:
            parent[path[-1]] = value
    try:
        problem = orv_ocp.from_dict(t)
    except ProblemError as exc:
        assert "\n" not in str(exc) and str(exc)
        return
    problem.model()     # a file that loads builds a model
    assert problem.supply_pressure > problem.tank_pressure >= 0


@settings(max_examples=60, deadline=None)
@given(cut=st.integers(0, 60), junk=st.sampled_from(["", "=", "[x", "units = 3\nunits = 4", "\"", "a = [1,"]))
def test_mangled_toml_text_is_a_problem_error(tmp_path_factory, cut, junk):
    lines = (PROBLEMS / "figure2.toml").read_text().splitlines()
    text = "\n".join(lines[:cut] + [junk] + lines[cut + 1:])
    path = tmp_path_factory.mktemp("p") / "p.toml"
    path.write_text(text)
    try:
        orv_ocp.load(path)
    except ProblemError as exc:
        assert "\n" not in str(exc)


# -- unknown keys: the closest known one as a hint, in every table, before a "missing" --------

def _tracking():
    return tomllib.loads((PROBLEMS / "orv_force_tracking.toml").read_text())


def _mpc():
    return tomllib.loads((PROBLEMS / "orv_mpc.toml").read_text())


def _rename(t, table, old, new):
    node = t
    for part in table:
        node = node[part]
    node[new] = node.pop(old)
    return t


@pytest.mark.parametrize("make, message", [
    (lambda: _rename(table(), ["supply"], "pressure", "pressur"),
     "[supply] unknown key 'pressur' (did you mean 'pressure'?)"),
    (lambda: _rename(table(), [], "supply", "suply"),
     "unknown top-level table 'suply' (did you mean 'supply'?)"),
    (lambda: _rename(table(), [], "units", "unit"),
     "unknown top-level key 'unit' (did you mean 'units'?)"),
    (lambda: {**table(), "zzz": 1}, "unknown top-level key 'zzz' (known: fam, fluid, load"),
    (lambda: _rename(table(), ["fluid"], "bulk_modulus", "bulk_modulos"),
     "[fluid] unknown key 'bulk_modulos' (did you mean 'bulk_modulus'?)"),
    (lambda: table(valve={"rated_flw": "38 L/min"}),
     "[valve] unknown key 'rated_flw' (did you mean 'rated_flow'?)"),
    (lambda: table(load={"kind": "isometric", "contractoin": "5 mm"}),
     "[load] unknown key 'contractoin' (did you mean 'contraction'?)"),
    (lambda: table(load={"kind": "free", "mass": "2 kg"}),
     "[load] mass does not apply here (got mass = '2 kg'; the keys that do: kind)"),
    (lambda: table(simulate={"duraton": "1 s", "spool_rate": 0.001}),
     "[simulate] unknown key 'duraton' (did you mean 'duration'?)"),
    (lambda: _rename(_tracking(), ["ocp"], "horizon", "horizn"),
     "[ocp] unknown key 'horizn' (did you mean 'horizon'?)"),
    (lambda: _rename(_tracking(), ["ocp", "reference"], "amplitude", "amplitud"),
     "[ocp.reference] unknown key 'amplitud' (did you mean 'amplitude'?)"),
    (lambda: _rename(_mpc(), ["mpc"], "sample_time", "sampl_time"),
     "[mpc] unknown key 'sampl_time' (did you mean 'sample_time'?)"),
])
def test_unknown_key_names_the_closest_known_one(make, message):
    with pytest.raises(ProblemError) as err:
        orv_ocp.from_dict(make())
    assert str(err.value).startswith(message), str(err.value)
    assert "\n" not in str(err.value)


# -- [ocp] and [mpc] are validated on loading, whatever the problem is then used for ------------

@pytest.mark.parametrize("make, message", [
    (lambda: {**_tracking(), "ocp": {**_tracking()["ocp"], "objective": "bogus"}},
     "[ocp] objective must be one of 'force-tracking', 'min-energy' (got 'bogus')"),
    (lambda: {**_tracking(), "ocp": {**_tracking()["ocp"], "intervals": 0}},
     "[ocp] intervals must be at least 1 (got 0)"),
    (lambda: {**table(simulate={"duration": "1 s", "spool_rate": 0.001}),
              "ocp": {"objective": "force-tracking", "horizon": "1 s"}},
     "[ocp] objective force-tracking needs a load with a force"),
    (lambda: {**_mpc(), "mpc": {**_mpc()["mpc"], "solver": "qp"}},
     "[mpc] solver must be one of 'rti', 'ipopt' (got 'qp')"),
    (lambda: {**_mpc(), "mpc": {**_mpc()["mpc"], "plant": {"supply.presure": "0.5 MPa"}}},
     "[mpc.plant] [supply] unknown key 'presure' (did you mean 'pressure'?)"),
])
def test_ocp_and_mpc_tables_are_checked_on_loading(make, message):
    with pytest.raises(ProblemError) as err:
        orv_ocp.from_dict(make(), source=PROBLEMS / "x.toml")
    assert str(err.value).startswith(message), str(err.value)


def test_problem_holds_its_parsed_ocp_and_mpc():
    from orv_ocp.mpc.controller import parse_mpc
    from orv_ocp.tasks import OCPSettings, parse_settings

    p = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    assert isinstance(p.ocp, OCPSettings) and p.mpc is None
    assert p.ocp.horizon == 2.0 and p.ocp.objective == "force-tracking"
    assert parse_settings(p) is p.ocp            # later layers read it, no second parse
    m = orv_ocp.load(PROBLEMS / "orv_mpc.toml")
    assert m.ocp is None and parse_mpc(m) is m.mpc and m.mpc.rti.sample_time > 0
    assert orv_ocp.load(PROBLEMS / "figure2.toml").ocp is None


# -- Solver: a problem, or a task, and a plain TypeError otherwise ------------------------------

def test_solver_takes_a_problem_or_says_what_it_takes():
    t = _tracking()
    t["ocp"].update(horizon="0.5 s", intervals=10, compile=False)
    problem = orv_ocp.from_dict(t)
    solver = orv_ocp.Solver(problem, compiler=False)
    assert solver.task.problem is problem and solver.task.settings is problem.ocp
    assert solver.nlp.layout.intervals == 10
    sol = solver.solve(verify=False)
    assert sol.stats["return_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    with pytest.raises(TypeError, match=r"Solver takes a Problem \(orv_ocp.load\(path\)\) or a "
                                        r"Task \(orv_ocp.tasks.build_task\(problem\)\) \(got str\)"):
        orv_ocp.Solver("problems/orv_force_tracking.toml")


def test_api_calls_with_the_wrong_types_name_what_they_take(tmp_path):
    from orv_ocp.compare import compare
    from orv_ocp.tasks import build_task

    table = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml").raw
    takes = r"takes a Problem \(orv_ocp.load\(path\), orv_ocp.from_dict\(table\)\)"
    for call, name in ((orv_ocp.solve, "solve"), (orv_ocp.simulate, "simulate"),
                       (compare, "compare"), (build_task, "build_task")):
        with pytest.raises(TypeError, match=rf"^{name} {takes}.*\(got dict\)$"):
            call(table)
    with pytest.raises(TypeError, match=r"load takes a problem file's path \(got a dict"):
        orv_ocp.load(table)
    with pytest.raises(TypeError, match=r"compiler must be None, True, False or a FunctionCompiler"):
        orv_ocp.Solver(orv_ocp.from_dict(table), compiler="yes")
    with pytest.raises(ValueError, match=r"rtol must be a number between 0 and 1 \(got 'x'\)"):
        orv_ocp.simulate(PROBLEMS / "figure2.toml", rtol="x")
    # a path in a string is a source as a Path is
    assert orv_ocp.from_dict(table, source=str(tmp_path / "x.toml")).source == tmp_path / "x.toml"


@pytest.mark.parametrize("change, message", [
    ({"horizon": -1.0}, r"\[ocp\] horizon must be positive \(got -1.0\)"),
    ({"horizon": "1 s"}, r"\[ocp\] horizon must be a finite number in SI units \(got '1 s'\)"),
    ({"objective": "min energy"}, r"\[ocp\] objective must be one of 'force-tracking', 'min-energy'"),
    ({"initial": "bogus"}, r"\[ocp\] initial must be one of 'reference', 'rest'"),
    ({"energy_weight": -5.0}, r"\[ocp\] energy_weight must be zero or positive"),
    ({"reference": {"kind": "sine"}}, r"\[ocp\] reference must be a reference"),
    ({"solver": {"mu_strategy": "foo"}}, r"\[ocp.solver\] mu_strategy = 'foo' is refused by IPOPT"),
])
def test_settings_changed_in_a_script_meet_the_files_rules(change, message):
    import dataclasses

    from orv_ocp.tasks import build_task

    problem = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    with pytest.raises(orv_ocp.ProblemError, match=message):
        build_task(problem, dataclasses.replace(problem.ocp, **change))
    with pytest.raises(TypeError, match=r"settings must be an OCPSettings"):
        build_task(problem, {"horizon": 1.0})


def test_an_energy_weight_with_min_energy_is_said_to_be_ignored():
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "orv_min_energy.toml").raw)
    raw["ocp"]["energy_weight"] = 1.0
    task = build_task(orv_ocp.from_dict(raw))
    assert any(w.startswith("[ocp] energy_weight = 1 is ignored") for w in task.warnings)
    raw["ocp"].pop("energy_weight")
    assert not any("energy_weight" in w for w in build_task(orv_ocp.from_dict(raw)).warnings)


def test_air_below_its_critical_temperature_is_refused():
    # a bare 20 is kelvin: air there is no gas
    raw = copy.deepcopy(orv_ocp.load(PROBLEMS / "seed_pneumatic.toml").raw)
    raw["fluid"]["temperature"] = 20
    with pytest.raises(orv_ocp.ProblemError, match=r"\[fluid\] temperature must be above air's "
                                                   r"critical temperature, 132.5 K .*\(got 20 K\)"):
        orv_ocp.from_dict(raw)
    raw["fluid"]["temperature"] = "-40 degC"
    assert orv_ocp.from_dict(raw).model().fluid.temperature == pytest.approx(233.15)
