"""Is the valve the right size for the task? Flow demand against capacity, and metering opening.

Three figures of a run (a solution, or any sampled trajectory), asked of its model, whatever the
valve:
Flows are volume flows, for air at ISO 8778's reference conditions (standard m^3/s, "ANR"; its
orifice law passes mass flows, MODEL.md 8).
- peak flow demand [m^3/s]: the largest total inflow to the bundle, the sum over the units of
  the flow each takes from the valve's supply side (its positive part; crossflow included);
- full-open flow [m^3/s]: what the valve passes with one metering path (supply to a unit) fully
  open under the whole supply-minus-tank drop, through the model's own feed and orifice law
  (the seed's ideal supply, or a supply chamber in series), once per valve body (one for the
  ORV, n for the MVS);
- metering fraction [-]: the opening, over the port width w, below which 95 % of the metering
  happens: the 95th percentile of the openings of the lands (supply and tank side) where they
  meter, i.e. are partly open (uncovered beyond their null, short of fully open), weighted by
  the power they throttle and the time (the samples' trapezoid weights). Unweighted, an open
  port that throttles nothing would count: an ORV port just short of fully open beside the one
  that meters (the spool a little below the next switch point), or a spool moving on across a
  port whose unit is already at supply.
  Below ``OVERSIZED_BELOW`` the optimum meters through openings of the order of the radial
  clearance: its results hang on the valve's leakage, not on its design.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .physics.bundle import BundleModel
from .statics import open_feed_inflows
from .trajectory import Trajectory

#: A solution that meters below this fraction of the port width gets the oversized warning.
OVERSIZED_BELOW = 0.05
OVERSIZED = "valve oversized for this task: results hang on leakage"
#: Openings within this fraction of the port width of the null or of full opening are counted
#: as closed or fully open (a sharp-edged port held at its switch point is closed).
METERING_EDGE = 1e-4
L_PER_MIN = 1e3 * 60.0        # (m^3/s) -> L/min


def path_flow(model: BundleModel) -> float:
    """Flow [m^3/s] (kg/s for air) through one fully open metering path of the model's valve
    into a unit at tank pressure, supply pressure upstream: the feed's own equations with one
    port of opening w, its chamber pressure (if it has one) solved from its residual."""
    return float(open_feed_inflows(model, ((0,),))[0])


def openings(model: BundleModel, spool: np.ndarray) -> np.ndarray:
    """Every port's supply and tank openings [m] (2 n, samples) at spool positions (spools,
    samples) [m], from the valve's own geometry (clearance or clamp)."""
    s = ca.SX.sym("s", model.valve.spools)
    a, b = model.valve.openings(ca.vertsplit(s))
    f = ca.Function("openings", [s], [ca.vertcat(*a, *b)])
    spool = np.atleast_2d(spool)
    return np.array(f.map(spool.shape[1])(spool))


@dataclass(frozen=True)
class Sizing:
    """The sizing figures of a run, SI: flows [m^3/s], the time of the peak [s]; ``valves``
    counts the valve bodies; ``metering_fraction`` is None when no port ever meters."""

    peak_flow: float
    peak_time: float
    path_flow: float
    valves: int
    pressure_drop: float
    metering_fraction: float | None
    metering_samples: int
    #: what results of a valve metering that little hang on: its leakage, or on a sharp-edged
    #: valve (no clearance, no leakage) the NLP's opening smoothing
    hangs_on: str = "leakage"

    @property
    def full_open_flow(self) -> float:
        """One fully open metering path per valve body [m^3/s]."""
        return self.valves * self.path_flow

    @property
    def oversized(self) -> bool:
        return self.metering_fraction is not None and self.metering_fraction < OVERSIZED_BELOW

    @property
    def warnings(self) -> list[str]:
        if not self.oversized:
            return []
        head = OVERSIZED.replace("leakage", self.hangs_on)
        return [f"{head} (it meters at {_percent(self.metering_fraction)} % of the port "
                f"width, 95th percentile, below {100 * OVERSIZED_BELOW:g} %; peak flow demand "
                f"{self.peak_flow * L_PER_MIN:.3g} L/min of {self.full_open_flow * L_PER_MIN:.3g} "
                f"L/min full open)"]

    def to_json(self) -> dict:
        """The ``sizing`` block of a result file: units in the key names."""
        return {
            "peak_flow_demand_m3_s": self.peak_flow, "peak_flow_demand_L_min": self.peak_flow * L_PER_MIN,
            "peak_flow_time_s": self.peak_time,
            "full_open_flow_m3_s": self.full_open_flow,
            "full_open_flow_L_min": self.full_open_flow * L_PER_MIN,
            "full_open_flow_per_valve_m3_s": self.path_flow, "valves": self.valves,
            "pressure_drop_Pa": self.pressure_drop,
            "demand_over_full_open": self.peak_flow / self.full_open_flow,
            "metering_fraction_p95": self.metering_fraction,
            "metering_samples": self.metering_samples,
            "oversized_below": OVERSIZED_BELOW, "oversized": self.oversized,
        }

    def line(self) -> str:
        """One line for the command line."""
        meter = ("no port meters" if self.metering_fraction is None else
                 f"meters at {100 * self.metering_fraction:.3g} % of the port width (95th percentile)")
        valves = "one valve" if self.valves == 1 else f"{self.valves} valves"
        return (f"sizing: peak flow demand {self.peak_flow * L_PER_MIN:.3g} L/min "
                f"({self.peak_flow:.3g} m^3/s) at t = {self.peak_time:.3g} s; full open "
                f"{self.full_open_flow * L_PER_MIN:.3g} L/min ({valves}, one path each at "
                f"{self.pressure_drop / 1e6:.3g} MPa); {meter}")


def land_throttling(run: Trajectory) -> np.ndarray:
    """Power [W] (2 n, samples) throttled at every land: the supply side's (flow into unit k
    times the drop from its feed: the supply chamber's pressure where the model has one per
    valve body, else the supply), then the tank side's (flow out of unit k times P_k - P_T)."""
    model = run.model
    P = run.signals["pressure"]
    upstream = np.full_like(P, model.supply_pressure)
    if len(model.algebraics) == len(model.valve.chambers):
        for c, group in enumerate(model.valve.chambers):
            upstream[list(group)] = run.algebraics[c]
    supply_side = run.signals["unit_inflow"] * (upstream - P)
    tank_side = run.signals["tank_flow"] * (P - model.tank_pressure)
    return np.vstack([supply_side, tank_side])


def trapezoid_weights(t: np.ndarray) -> np.ndarray:
    """Weights [s] of the trapezoid rule on the samples ``t`` (1 for a single sample)."""
    if len(t) < 2:
        return np.ones(len(t))
    half = 0.5 * np.diff(t)
    return np.concatenate([half, [0.0]]) + np.concatenate([[0.0], half])


def weighted_percentile(values: np.ndarray, weights: np.ndarray, q: float) -> float | None:
    """The smallest value below which a fraction ``q`` of the total weight lies; None for no
    values or no weight."""
    if values.size == 0 or not weights.sum() > 0.0:
        return None
    order = np.argsort(values)
    cum = np.cumsum(weights[order])
    return float(values[order][min(np.searchsorted(cum, q * cum[-1]), len(cum) - 1)])


def sizing(run: Trajectory) -> Sizing:
    """The sizing figures of a sampled run (see the module docstring)."""
    model = run.model
    total = np.maximum(run.signals["unit_inflow"], 0.0).sum(axis=0)
    i = int(np.argmax(total))
    w = model.valve.ports.port_width
    null = model.valve.ports.null_leakage
    a = openings(model, run.signals["spool"]) / w
    lo, hi = null / w + METERING_EDGE, 1.0 - null / w - METERING_EDGE
    partly = (a > lo) & (a < hi)
    weight = np.abs(land_throttling(run)) * trapezoid_weights(run.t)
    metering = a[partly]
    standard = model.valve.ports.orifice.standard_volume_flow   # air: kg/s -> m^3/s (ANR)
    return Sizing(peak_flow=standard(float(total[i])), peak_time=float(run.t[i]),
                  path_flow=standard(path_flow(model)),
                  valves=len(model.valve.chambers),
                  pressure_drop=model.supply_pressure - model.tank_pressure,
                  metering_fraction=weighted_percentile(metering, weight[partly], 0.95),
                  metering_samples=int(metering.size),
                  hangs_on="leakage" if null > 0 else "the NLP's opening smoothing (no leakage: a sharp-edged valve)")


def _percent(fraction: float) -> str:
    """A fraction in percent with the digits that keep it apart from the 5 % limit (4.996 %
    written as "5" read as no reason for the warning)."""
    text = f"{100 * fraction:.2g}"
    return text if float(text) != 100 * OVERSIZED_BELOW else f"{100 * fraction:.4g}"
