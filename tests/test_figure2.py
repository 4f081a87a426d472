"""The seed's Figure 2: what it shows, as numbers."""

import numpy as np
import pytest

import orv_ocp

from conftest import PROBLEMS


def _run(name):
    run = orv_ocp.simulate(orv_ocp.load(PROBLEMS / name))
    return run, run.sample("pressure") / run.model.supply_pressure, run.sample("spool")


def test_with_crossflow_fam1_dips_when_port2_opens():
    run, p, s = _run("figure2.toml")
    before = (s > 1.2e-3) & (s < 2.0e-3)        # port 1 well open, port 2 not yet
    assert p[0, before].min() > 0.99             # FAM 1 at supply pressure
    after = (s > 2.0e-3) & (s < 2.5e-3)
    assert p[0, after].min() < 0.7               # dips well below it (seed: "significantly")
    assert np.all(p[:, -1] > 0.999)              # both end at supply pressure
    assert run.energy["crossflow"] > 0.1 * run.energy["supply"]


def test_without_crossflow_fam1_never_dips():
    run, p, s = _run("figure2_no_crossflow.toml")
    reached = np.argmax(p[0] > 0.999)
    assert reached > 0 and p[0, reached:].min() > 0.999
    assert np.all(p[:, -1] > 0.999)
    assert run.energy["crossflow"] == 0.0


def test_crossflow_moves_loss_but_not_the_supply_energy():
    # Same spool path, same end state: the supply draws the same energy; crossflow only moves
    # throttling from FAM 2's meter-in to the FAM 1 -> FAM 2 path.
    with_cf, _, _ = _run("figure2.toml")
    without, _, _ = _run("figure2_no_crossflow.toml")
    assert with_cf.energy["supply"] == pytest.approx(without.energy["supply"], rel=1e-5)
    throttle = lambda e: e["meter_in"] + e["exhaust"] + e["crossflow"]
    assert throttle(with_cf.energy) == pytest.approx(throttle(without.energy), rel=1e-5)
