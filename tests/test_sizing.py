"""The sizing report: flow demand against the valve's full-open flow, and the metering opening."""

import copy
import json

import numpy as np
import pytest

import orv_ocp
from orv_ocp.cli import main
from orv_ocp.sizing import OVERSIZED, L_PER_MIN, path_flow, sizing, weighted_percentile
from orv_ocp.solve import solve

from conftest import PROBLEMS, table

ISOMETRIC = {"kind": "isometric", "contraction": "5 mm"}


@pytest.mark.parametrize("valve", [{"model": "seed"}, {"model": "chamber"},
                                   {"model": "chamber", "supply_port_width": "0.5 mm"},
                                   {"model": "chamber", "radial_clearance": "20 um"}])
def test_full_open_path_passes_the_rated_law(valve):
    # every feed is calibrated so that one fully open meter-in path passes c_v w sqrt(dp)
    # (Q_N at dp_N / 2), whatever its supply port or clearance
    p = orv_ocp.from_dict(table("orv", 3, load=ISOMETRIC, valve=valve))
    model = p.model()
    expected = p.valve.flow_coefficient * p.valve.port_width * np.sqrt(0.6e6)
    assert path_flow(model) == pytest.approx(expected, rel=1e-4)
    assert expected * L_PER_MIN == pytest.approx(38 * np.sqrt(0.6e6 / 3.5e6), rel=1e-9)


def _held(system, units, spool, valve=None):
    points = [[0.0, *spool], [0.05, *spool]]
    t = table(system, units, load=ISOMETRIC, valve=valve or {"model": "chamber"},
              simulate={"spool_points": points, "samples": 401})
    return orv_ocp.simulate(orv_ocp.from_dict(t))


def test_one_valve_body_per_mvs_unit():
    orv, mvs = _held("orv", 3, [0.0006]), _held("mvs", 3, [0.0006, -0.002, -0.002])
    s_orv, s_mvs = sizing(orv), sizing(mvs)
    assert (s_orv.valves, s_mvs.valves) == (1, 3)
    assert s_mvs.full_open_flow == pytest.approx(3 * s_orv.full_open_flow)
    assert s_mvs.to_json()["full_open_flow_L_min"] == pytest.approx(3 * 38 * np.sqrt(0.6 / 3.5), rel=1e-4)


def test_a_port_held_at_30_percent_meters_at_30_percent():
    run = _held("mvs", 1, [0.0006])
    s = sizing(run)
    ports = run.model.valve.ports
    opening = float(ports.openings_at(0.0006)[0]) / ports.port_width
    assert opening == pytest.approx(0.3, abs=0.003)
    assert s.metering_fraction == pytest.approx(opening, rel=1e-12)
    assert not s.oversized and s.warnings == []
    # the unit fills from tank: the peak inflow is at t = 0, into 0 Pa through the land of
    # opening a (c_l = c_v sqrt(2)) in series with the supply port (c_l w)
    assert s.peak_time == 0.0
    a, w = opening * ports.port_width, ports.port_width
    series = ports.c_v * np.sqrt(2.0) * a * w / np.sqrt(a * a + w * w) * np.sqrt(0.6e6)
    assert s.peak_flow == pytest.approx(series, rel=1e-4)


def test_a_closed_valve_meters_nothing():
    s = sizing(_held("orv", 2, [0.0], valve={"model": "seed", "radial_clearance": "0 mm",
                                             "crossflow": False}))
    assert s.metering_fraction is None and s.metering_samples == 0 and not s.oversized


def test_weighted_percentile():
    values = np.array([0.5, 0.01, 0.02, 0.9])
    assert weighted_percentile(values, np.array([0.0, 1.0, 1.0, 0.0]), 0.95) == 0.02
    assert weighted_percentile(values, np.ones(4), 0.95) == 0.9
    assert weighted_percentile(values, np.ones(4), 0.5) == 0.02
    assert weighted_percentile(values[:0], np.ones(0), 0.95) is None
    assert weighted_percentile(values, np.zeros(4), 0.95) is None


def test_oversized_valve_is_reported(tmp_path, capsys):
    # the shipped 2-unit task on the 38 L/min G761 instead of its 4 L/min G771: it meters
    # through openings of about the radial clearance (10 um of 2 mm)
    text = (PROBLEMS / "orv_force_tracking.toml").read_text().replace(
        'preset = "moog_g771"', 'preset = "moog_g761"')
    assert 'preset = "moog_g761"' in text
    path = tmp_path / "oversized.toml"
    path.write_text(text)
    assert main(["solve", str(path), "--out", str(tmp_path), "--no-plots"]) == 0
    out = capsys.readouterr()
    doc = json.loads((tmp_path / "result.json").read_text())
    sz = doc["sizing"]
    assert sz["valves"] == 1 and sz["oversized"] and sz["metering_fraction_p95"] < 0.05
    assert sz["peak_flow_demand_L_min"] == pytest.approx(sz["peak_flow_demand_m3_s"] * 6e4)
    assert sz["peak_flow_demand_m3_s"] < 0.05 * sz["full_open_flow_m3_s"]
    assert len(doc["warnings"]) == 1 and doc["warnings"][0].startswith(OVERSIZED)
    assert "sizing: peak flow demand" in out.out and f"warning: {OVERSIZED}" in out.err


def test_a_small_valve_meters_wide_open():
    p = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    raw = copy.deepcopy(p.raw)
    raw["valve"]["rated_flow"] = "1 L/min"
    sol = solve(orv_ocp.from_dict(raw, source=p.source))
    assert sol.sizing.metering_fraction > 0.2
    assert not any(w.startswith(OVERSIZED) for w in sol.warnings)
    assert sol.to_json()["sizing"]["demand_over_full_open"] > 0.3


@pytest.mark.parametrize("name", ["orv_force_tracking", "mvs_force_tracking", "orv_min_energy"])
def test_shipped_ocps_verify_on_a_valve_sized_to_them(name):
    # issue 12: the shipped OCPs meter at 10 % of the port width or more, verified, warning-free
    sol = orv_ocp.solve(PROBLEMS / f"{name}.toml")
    assert sol.success, sol.status
    assert sol.sizing.metering_fraction >= 0.10
    assert sol.warnings == []


def test_shipped_compare_and_sweep_meter_at_10_percent_or_more(tmp_path):
    from orv_ocp.compare import compare
    from orv_ocp.sweep import load_sweep, run_sweep

    result = compare(orv_ocp.load(PROBLEMS / "compare_default.toml"))
    for name, sol in result.solutions.items():
        assert sol.success, (name, sol.status)
        assert sol.sizing.metering_fraction >= 0.10, name
    rows = run_sweep(load_sweep(PROBLEMS / "sweeps" / "small.toml"), tmp_path / "sweep",
                     progress=False).rows()
    assert len(rows) == 4 and all(r["success"] == "True" for r in rows)
    assert all(float(r["metering_fraction"]) >= 0.10 for r in rows)


def test_a_metering_fraction_just_below_the_limit_is_not_printed_as_the_limit():
    from orv_ocp.sizing import _percent
    assert _percent(0.049956) == "4.996" and _percent(0.0074) == "0.74" and _percent(0.12) == "12"
