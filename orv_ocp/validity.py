"""Physical validity of a run: what the model computes but a real bundle cannot do.

Checked on every simulation, solution and closed-loop run (a warning each, never an error: the
numbers are still the model's, but they describe no physical bundle there):
- cavitation: an absolute pressure at or below 0 in a unit or a supply chamber. Problem files
  and the model use gauge pressures, so that is a gauge pressure at or below -``ATMOSPHERE``;
- a spool beyond its stroke (the valve's physical range; an OCP's bounds keep it inside, a
  prescribed simulation may not);
- a spool faster than the valve's ``max_spool_rate`` [m/s]: the ideal spool's velocity (its
  control) or a dynamic spool's velocity state;
- a moving load's plate beyond the FAMs' range (``BundleModel.contraction_range``): past the
  zero-force contraction a FAM would push, past its stretch limit (its fibres straight) its
  volume would be negative;
- a unit that pushes: ``F = P dV/dx`` is negative at a negative gauge pressure (a FAM sucked
  below the atmosphere), and a braided FAM cannot push its load (its braid buckles).
"""

from __future__ import annotations

import numpy as np

from .physics.bundle import PRESSURE_MARGIN
from .trajectory import Trajectory

#: Atmospheric pressure [Pa]: gauge + ATMOSPHERE is absolute.
ATMOSPHERE = 101325.0
#: Slack on the stroke, as a fraction of the port width, and on the rate (relative): what an
#: interior-point solver's bound tolerance, a QP's and rounding leave beyond a bound (a
#: real-time QP step overshot a stop by 0.4 um, 2e-4 of a 2 mm port: no physical finding).
STROKE_SLACK = 1e-3
RATE_SLACK = 1e-6


def physical_warnings(run: Trajectory, *, max_spool_rate: float | None = None) -> list[str]:
    """One line per violated check on ``run`` (see the module docstring); [] when valid.
    ``max_spool_rate`` [m/s]: the spool speed limit (None: not checked)."""
    lines = [_cavitation(run), _stroke(run),
             _speed(run, max_spool_rate) if max_spool_rate is not None else "", _fam_range(run),
             _pushing(run)]
    return [line for line in lines if line]


def _worst(excess: np.ndarray, bad: np.ndarray, t: np.ndarray) -> tuple[int, int, float, int] | None:
    """Where ``bad`` (rows, samples) holds (a check fails): the row of the largest ``excess``,
    its sample of the largest excess, the first time that row fails and how many rows fail;
    None when nothing fails."""
    if not bad.any():
        return None
    excess = np.where(bad, excess, -np.inf)
    row = int(np.argmax(np.max(excess, axis=1)))
    return row, int(np.argmax(excess[row])), float(t[np.argmax(bad[row])]), int(bad.any(axis=1).sum())


def _others(count: int) -> str:
    return "" if count <= 1 else f" (and {count - 1} more)"


def _spool_names(count: int) -> list[str]:
    return ["spool" if count == 1 else f"spool_{j + 1}" for j in range(count)]


def atmosphere(model) -> float:
    """The atmosphere [Pa] the model's gauge pressures are measured from (air states its own):
    -atmosphere(model) gauge is absolute zero."""
    return getattr(model.fluid, "atmosphere", ATMOSPHERE)


def _cavitation(run: Trajectory) -> str:
    model = run.model
    names = [f"pressure_{k + 1}" for k in range(model.units)] + list(model.algebraic_names)
    gauge = np.vstack([run.signals["pressure"], run.algebraics]) if len(model.algebraics) \
        else run.signals["pressure"]
    atm = atmosphere(model)
    absolute = gauge + atm
    found = _worst(-absolute, absolute <= 0.0, run.t)
    if found is None:
        return ""
    row, i, when, count = found
    value = float(gauge[row, i])
    what, holds = (("absolute pressure", "no gas has that") if model.fluid.kind == "air" else
                   ("cavitation", "no liquid holds that"))
    return (f"{what}: {names[row]} falls to {value:.4g} Pa gauge ({value + atm:.4g} Pa "
            f"absolute, at or below 0) from t = {when:.4g} s{_others(count)}: {holds}, the "
            f"results there are not physical")


def _stroke(run: Trajectory) -> str:
    model = run.model
    lo, hi = model.valve.stroke
    slack = STROKE_SLACK * model.valve.ports.port_width
    spool = np.atleast_2d(run.signals["spool"])
    beyond = np.maximum(spool - hi, lo - spool)
    found = _worst(beyond, beyond > slack, run.t)
    if found is None:
        return ""
    row, i, when, count = found
    return (f"spool beyond its stroke: {_spool_names(len(spool))[row]} reaches "
            f"{spool[row, i] * 1e3:.4g} mm from t = {when:.4g} s, its stroke is {lo * 1e3:.4g} "
            f"to {hi * 1e3:.4g} mm{_others(count)}")


def spool_speed(run: Trajectory) -> np.ndarray:
    """Every spool's velocity [m/s] (spools, samples): a dynamic spool's velocity state, or an
    ideal spool's control (its velocity)."""
    model = run.model
    names = [n for n in model.state_names if n.startswith("spool_velocity")]
    if names:
        return np.vstack([run.states[model.index(n)] for n in names])
    if model.spool.velocity_controlled:
        return np.atleast_2d(run.controls)
    return np.zeros((0, len(run.t)))


def _speed(run: Trajectory, limit: float) -> str:
    speed = np.abs(spool_speed(run))
    found = _worst(speed, speed > limit * (1.0 + RATE_SLACK), run.t)
    if found is None:
        return ""
    row, i, when, count = found
    return (f"spool faster than max_spool_rate: {_spool_names(len(speed))[row]} moves at "
            f"{speed[row, i]:.4g} m/s from t = {when:.4g} s, above {limit:.4g} m/s{_others(count)}")


def _fam_range(run: Trajectory) -> str:
    model = run.model
    if "contraction" not in model.state_names:
        return ""
    lower, upper = model.contraction_range
    scale = model.states[model.index("contraction")].scale
    x = np.atleast_2d(run.states[model.index("contraction")])
    beyond = np.maximum(x - upper, lower - x)
    found = _worst(beyond, beyond > STROKE_SLACK * scale, run.t)
    if found is None:
        return ""
    _, i, when, _ = found
    side = ("a FAM would push there" if x[0, i] > upper else
            "a FAM's braid would have to stretch there (its volume below 0)")
    return (f"contraction beyond the FAMs' range: the plate reaches {x[0, i] * 1e3:.4g} mm from "
            f"t = {when:.4g} s, the range is {lower * 1e3:.4g} to {upper * 1e3:.4g} mm: "
            f"{side}, the results there are not physical")


#: A unit pushing by more than this fraction of the run's largest unit force is warned about
#: where its pressure is also below the model's default floor (``PRESSURE_MARGIN`` of P_s - P_T
#: below tank) or its contraction past zero force: a venting unit dips to that floor, a few
#: newtons of push on the shipped problems (where a braided FAM just goes slack: a margin of the
#: bounds, not a finding); a unit sucked to -68 kPa that holds a step with -41 N is one.
PUSH_FRACTION = 0.05


def _pushing(run: Trajectory) -> str:
    """A unit pushing (see :data:`PUSH_FRACTION`) with a force it cannot have."""
    if "unit_force" not in run.signals:
        return ""
    model = run.model
    unit = np.atleast_2d(run.signals["unit_force"])
    pressure = np.atleast_2d(run.signals["pressure"])
    floor = model.tank_pressure - PRESSURE_MARGIN * (model.supply_pressure - model.tank_pressure)
    slack = PUSH_FRACTION * max(float(np.max(np.abs(unit))), 1.0)
    found = _worst(-unit, (unit < -slack) & ((pressure < floor * (1 + 1e-6)) | (pressure > 0)),
                   run.t)
    if found is None:
        return ""
    row, i, when, count = found
    why = ("its pressure below 0 gauge" if run.signals["pressure"][row, i] < 0 else
           "past its zero-force contraction")
    return (f"a unit pushes: unit {row + 1}'s force falls to {unit[row, i]:.4g} N from t = "
            f"{when:.4g} s{_others(count)} ({why}): a braided FAM cannot push its load, the "
            f"results there are not physical")
