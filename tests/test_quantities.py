"""Unit strings to SI (pint at the edge), with the key in every error."""

import math

import pytest

from orv_ocp import ProblemError
from orv_ocp.quantities import to_si

CASES = [
    ("0.6 MPa", "pressure", 6e5), ("20 psi", "pressure", 137_895.14586336727), ("70 bar", "pressure", 7e6),
    ("38 L/min", "flow", 38e-3 / 60), ("4.76 mm", "length", 4.76e-3), ("10 um", "length", 1e-5),
    ("2 mL", "volume", 2e-6), ("33 deg", "angle", math.radians(33)), ("1 ms", "time", 1e-3),
    ("200 Hz", "frequency", 200.0), ("60 rpm", "frequency", 1.0), ("360 deg/s", "frequency", 1.0),
    ("1 turn/s", "frequency", 1.0), ("12000 rpm", "frequency", 200.0),
    ("6.283185307179586 rad/s", "frequency", 1.0), ("2 kHz", "frequency", 2000.0), ("2.16 mm/s", "velocity", 2.16e-3), ("50 N", "force", 50.0),
    ("20 N s/m", "damping", 20.0), ("1e-9 1/Pa", "compressibility", 1e-9),
    ("20 degC", "temperature", 293.15), ("0.3 dm^3/(s*bar)", "conductance", 3e-9), (0.5, "length", 0.5),
]


@pytest.mark.parametrize("text, dimension, value", CASES)
def test_quantities_convert_to_si(text, dimension, value):
    assert to_si(text, dimension, section="t", key="k") == pytest.approx(value, rel=1e-12)


@pytest.mark.parametrize("text, message", [
    ("3 kg", r"\[t\] k must be a length like '4.76 mm' \(got '3 kg'"),
    ("lots", r"\[t\] k must be a length like '4.76 mm' \(got 'lots'"),
])
def test_a_wrong_dimension_or_no_quantity_names_the_key(text, message):
    with pytest.raises(ProblemError, match=message):
        to_si(text, "length", section="t", key="k")


def test_pint_converts_a_string_once_and_later_runs_remember_it(tmp_path):
    # a run remembers what pint converted (in the cache folder); the next needs no pint
    import os
    import subprocess
    import sys
    code = ("import sys, orv_ocp; p = orv_ocp.load(sys.argv[1]); "
            "print(repr(p.supply_pressure), repr(p.valve.port_width), 'pint' in sys.modules)")
    env = {**os.environ, "ORV_OCP_CACHE": str(tmp_path)}
    runs = [subprocess.run([sys.executable, "-c", code, "problems/orv_force_tracking.toml"],
                           capture_output=True, text=True, env=env, cwd=os.path.dirname(os.path.dirname(__file__)))
            for _ in range(2)]
    first, second = (r.stdout.split() for r in runs)
    assert first[:2] == second[:2] and first[0] == "600000.0"
    assert first[2] == "True" and second[2] == "False"
    assert list(tmp_path.glob("quantities-*.json"))


def test_a_remembered_string_is_still_checked_for_its_dimension():
    to_si("3 mm", "length", section="t", key="k")
    with pytest.raises(ProblemError, match="its unit is not a pressure"):
        to_si("3 mm", "pressure", section="t", key="k")


def test_a_quantity_too_large_for_the_model_is_refused():
    # a FAM radius of 1.34e154 m (found by hypothesis) overflowed its area in float arithmetic
    with pytest.raises(ProblemError, match=r"\[fam\] radius must be at most 1e\+30 in SI units"):
        to_si(1.3407807929942597e154, "length", section="fam", key="radius")
