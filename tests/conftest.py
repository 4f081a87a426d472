"""Shared fixtures: problem tables built in code, so each test states what it varies."""

from __future__ import annotations

import copy
import os
import tempfile
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
# compiled NLP functions go to a cache of this test session, not the user's
os.environ.setdefault("ORV_OCP_CACHE", tempfile.mkdtemp(prefix="orv-ocp-cache-"))

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"
DATA = ROOT / "tests" / "data"


def table(system="orv", units=2, *, load=None, simulate=None, valve=None, **top):
    """A problem table: the seed's valve (model = "seed", sharp-edged, crossflow for the ORV),
    FAM and oil, 0.6 MPa supply. ``valve`` entries override; ``valve={"model": "chamber"}``
    gives the physical valve (the seed-only keys are dropped)."""
    t = {
        "name": "test", "system": system, "units": units,
        "supply": {"pressure": "0.6 MPa", "tank_pressure": "0 Pa"},
        "fluid": {"bulk_modulus": "1 GPa"},
        "valve": {"model": "seed", "radial_clearance": "0 mm", "crossflow": system == "orv",
                  **(valve or {})},
        "fam": {"braid_angle": "33 deg", "radius": "4.76 mm", "length": "200 mm"},
        "load": load or {"kind": "free"},
    }
    if system == "mvs" and "crossflow" not in (valve or {}):
        t["valve"].pop("crossflow")
    if t["valve"]["model"] == "chamber":
        for key in ("crossflow", "crossflow_gate", "crossflow_width"):
            if key not in (valve or {}):
                t["valve"].pop(key, None)
        if "radial_clearance" not in (valve or {}):
            t["valve"].pop("radial_clearance")
    if simulate is not None:
        t["simulate"] = simulate
    t.update(top)
    return copy.deepcopy(t)


MASS_SPRING = {"kind": "mass-spring", "mass": "2 kg", "stiffness": "20000 N/m",
               "damping": "40 N s/m", "preload": "10 N"}


@pytest.fixture
def root() -> Path:
    return ROOT


@pytest.fixture(params=[None, "2"], ids=["unset", "user-set"])
def omp_threads(request, monkeypatch):
    """``OMP_NUM_THREADS`` unset, or set by the user to 2; the value (None when unset)."""
    if request.param is None:
        monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    else:
        monkeypatch.setenv("OMP_NUM_THREADS", request.param)
    return request.param
