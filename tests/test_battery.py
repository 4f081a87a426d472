"""The battery's generator: deterministic for a seed, and every problem file it writes loads,
validates and is feasible at rest (no solves here)."""

import json
import sys
import tomllib

import numpy as np
import pytest

import orv_ocp
from orv_ocp.statics import flow_warnings, static_reach
from orv_ocp.tasks import build_task

from conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import battery  # noqa: E402


def test_generator_is_deterministic_for_a_seed():
    a, b = battery.generate(6, seed=1), battery.generate(6, seed=1)
    assert [(cid, t) for cid, _, t in a] == [(cid, t) for cid, _, t in b]
    # case i depends on (seed, i) alone: a shorter battery is a prefix of a longer one
    assert [cid for cid, _, _ in battery.generate(3, seed=1)] == [cid for cid, _, _ in a[:3]]
    other = battery.generate(6, seed=2)
    assert [t for _, _, t in other] != [t for _, _, t in a]


def test_forty_draws_cover_every_option():
    draws = [battery.draw(1, i) for i in range(40)]
    options = {"system": battery.SYSTEMS, "units": tuple(range(1, 7)), "load": battery.LOADS,
               "reference": battery.REFERENCES, "spool": battery.SPOOLS,
               "valve_L_min": battery.RATED_FLOWS_L_MIN, "lap_mm": battery.LAPS_MM,
               "objective": battery.OBJECTIVES}
    for factor, values in options.items():
        assert {d[factor] for d in draws} == set(values), factor


def test_every_problem_file_loads_validates_and_is_within_reach(tmp_path):
    cases = battery.generate(10, seed=1)
    paths = battery.write_problems(cases, tmp_path, seed=1)
    for (cid, d, table), path in zip(cases, paths):
        assert path.name == f"{cid}.toml"
        assert tomllib.loads(path.read_text()) == table
        problem = orv_ocp.load(path)
        assert (problem.system, problem.units, problem.load.kind, problem.valve.spool) == \
            (d["system"], d["units"], d["load"], d["spool"])
        assert problem.valve.rated_flow == pytest.approx(d["valve_L_min"] / 6e4)
        task = build_task(problem)              # validates [ocp] and refuses any unreachable force
        force = task.reference_at(np.linspace(0.0, task.settings.horizon, 2001))
        reach = static_reach(task.model)
        assert force.max() <= battery.REACH_HIGH * reach * (1 + 1e-3)
        assert force.min() >= 0.0


def test_toml_writer_round_trips():
    table = {"name": "x", "units": 2, "flag": True,
             "ocp": {"horizon": "2 s", "reference": {"kind": "steps", "times": [0.0, 0.5],
                                                    "values": ["1 N", "2 N"]}}}
    assert tomllib.loads(battery.toml_text(table, "a\nb")) == table


@pytest.mark.slow
def test_an_infeasible_first_solve_under_the_default_pressure_bound_is_restarted_above_it():
    # battery case 009 (5-unit ORV on a spring, steps): its optimum holds closed units above
    # supply; under the default bound (2 % above supply) IPOPT reports the NLP infeasible
    d = battery.draw(1, 9)
    sol = orv_ocp.solve(orv_ocp.from_dict(battery.problem_table(9, d)))
    attempts = sol.stats["strategy"]["attempts"]
    names = [a["attempt"] for a in attempts]
    # (its dynamic spool's friction: the continuation's wide NLP is infeasible too, and is
    # solved again with the pressures widened, as a failed first solve is restarted; from the
    # feedforward, the plain first solve ran to IPOPT's iteration limit, and the case failed)
    assert names[0] == "continuation: stand-ins x10"
    assert attempts[0]["status"].startswith("Infeasible_Problem_Detected")
    assert names[1].startswith("continuation: stand-ins x10, pressures from")
    assert "first" not in names
    assert sol.success
    m = sol.task.model
    rows = [i for i, v in enumerate(m.states) if v.dimension == "pressure"]
    assert sol.states[rows].max() > 1.1 * m.supply_pressure
    assert any(w.startswith("the NLP was infeasible with the unit pressures bounded") for w in sol.warnings)


def test_workers_must_be_positive(capsys):
    with pytest.raises(SystemExit) as exc:
        battery.main(["--cases", "1", "--workers", "0"])
    assert exc.value.code == 2 and "--workers must be at least 1 (got 0)" in capsys.readouterr().err


@pytest.mark.slow
def test_two_workers_write_every_row_and_the_summary(tmp_path):
    assert battery.main(["--cases", "2", "--workers", "2", "--out", str(tmp_path),
                         "--json", str(tmp_path / "b.json")]) == 0
    rows = battery.read_rows(tmp_path / "battery.jsonl")
    assert sorted(r["case"][:3] for r in rows) == ["000", "001"]
    assert json.loads((tmp_path / "b.json").read_text())["summary"]["cases"] == 2


def test_a_band_missed_beyond_the_valves_flow_is_counted_apart():
    # case 000 (4-unit ORV, 1 L/min valve, steps): the reference asks for more flow than every
    # supply port passes fully open, so its band cannot hold whatever the solver does
    task = build_task(orv_ocp.from_dict(battery.problem_table(0, battery.draw(1, 0))))
    assert flow_warnings(task.model, task.settings.reference, task.settings.horizon)
    missed = {"result_status": "infeasible: the band |F - F_ref| <= 3 N cannot hold; missed by "
                               "12 N at t = 1 s (widen it)", "converged": True, "verified": False,
              "status": "Solve_Succeeded", "solve_time_s": 1.0}
    rows = [{**missed, "beyond_valve": True}, {**missed, "beyond_valve": False},
            {**missed, "result_status": "unverified: ...", "beyond_valve": True}]
    s = battery.summary(rows)
    assert s["band_missed"] == 2 and s["band_missed_beyond_valve"] == 1
    assert battery._short(rows[0]).endswith("the reference asks for more flow than the valve passes)")
    assert "valve passes" not in battery._short(rows[1])


def test_attempts_are_tallied_by_kind(tmp_path):
    import battery_attempts as ba

    assert ba.kind("continuation: stand-ins x10, pressures from -0.1 to 3 MPa") == \
        "continuation: wide NLP"
    assert ba.kind("continuation: stiction 0.9") == "continuation: stiction steps"
    assert ba.kind("first, from the continuation") == "continuation: stiction 1 (the problem's own)"
    assert ba.kind("refinement 2 (free controls), cold start") == "refinement, free controls"
    assert ba.kind("without the continuation: refinement 1") == "plain path: refinement, held controls"
    assert ba.kind("restart: static guess, elastic band (penalty 10000)") == "restart"
    assert ba.kind("first, elastic band (penalty 10000): the reference asks for more flow than "
                   "the valve passes") == "first solve, band elastic (beyond the valve)"
    assert ba.kind("first") == "first solve"
    assert ba.kind("restart: spools scaled by 0.1 of their own") \
        == "restart: spools rescaled"
    assert ba.kind("friction compensated: continuation: without friction") == \
        "compensated route: continuation: without friction"
    assert ba.kind("friction compensated: refinement 1") == "compensated route: refinement, held controls"
    (tmp_path / "results").mkdir()
    attempts = [{"attempt": "first", "iterations": 10, "time_s": 1.0, "verified": False},
                {"attempt": "refinement 1", "iterations": 5, "time_s": 3.0, "verified": True}]
    (tmp_path / "results" / "a.json").write_text(
        json.dumps({"solver": {"strategy": {"attempts": attempts}}}))
    rows, cases = ba.tally([tmp_path])
    assert cases == 1 and rows["refinement, held controls"] == {
        "attempts": 1, "cases": 1, "iterations": 5, "time_s": 3.0, "verified": 1}
    assert "| refinement, held controls | 1 | 1 | 5 | 3.0 | 75 % | 1 |" in ba.markdown(rows, cases)
