"""A sampled run of the model (simulation or optimal control): signals, energy books, JSON.

Both ``simulate`` and ``solve`` return objects built on :class:`Trajectory`, so a result file,
its plots and its energy books are made one way.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .physics.bundle import BundleModel
from .physics.energy import balance_residual, efficiency, throttling_loss


def evaluate_signals(model: BundleModel, states: np.ndarray, algebraics: np.ndarray,
                     controls: np.ndarray) -> dict:
    """Every model signal on a grid: ``states`` (nx, N), ``algebraics`` (nz, N) and
    ``controls`` (nu, N) [SI] -> {name: array (rows, N)}."""
    n = states.shape[1]
    mapped = model.signals.map(n)
    out = mapped(x=states, z=algebraics, u=controls)
    return {k: np.array(v) for k, v in out.items()}


#: Signals that exist only for a load with a force (see :class:`Trajectory`).
FORCE_SIGNALS = ("force", "unit_force")
#: Books that cannot close exactly (air at n != 1) are said not to close beyond this share of the
#: supply.
OPEN_BOOKS = 0.01


@dataclass
class Trajectory:
    """A run sampled at times ``t`` [s]: states (nx, N), controls (nu, N) and algebraic
    variables (nz, N; solved from the states and controls when not given) in SI units;
    ``energy_t``: each energy book [J] accumulated from t[0] to every t.

    ``force`` and ``unit_force`` are the forces the bundle and each unit exert on the load
    [N]. A free load takes none: it has no ``force`` signal, :meth:`sample` refuses the name,
    and the result file writes ``null``, all three alike. (The Tondu-Lopez ``P dV/dx`` at the
    fitted free strain is not zero, some 49 N in figure2.toml, but the fit is of a real FAM
    whose bladder holds that force internally; nothing outside pulls back.)"""

    model: BundleModel
    t: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    energy_t: dict[str, np.ndarray]
    algebraics: np.ndarray | None = None
    #: positive_work, supply_drawn, supply_returned [J] integrated with the run (a simulation's
    #: quadratures); None: the trapezoid over the samples
    work_books: dict[str, float] | None = None
    signals: dict[str, np.ndarray] = field(init=False)

    def __post_init__(self):
        if self.algebraics is None:
            self.algebraics = self.model.solve_algebraic(self.states, self.controls)
        self.signals = evaluate_signals(self.model, self.states, self.algebraics, self.controls)
        if not self.model.load.has_force:
            for name in FORCE_SIGNALS:
                del self.signals[name]

    @property
    def positive_work(self) -> float | None:
        """Positive mechanical work delivered to the load [J], the integral of max(F x', 0)
        (the integrator's, or the trapezoid over the samples); None for a load that takes no
        external work (MODEL.md 4)."""
        if not self.model.load.takes_work:
            return None
        if self.work_books is not None:
            return self.work_books["positive_work"]
        return float(np.trapezoid(np.maximum(self.signals["load_power"][0], 0.0), self.t))

    @property
    def energy(self) -> dict[str, float]:
        """The energy books over the whole run [J] (MODEL.md section 4)."""
        return {k: float(v[-1]) for k, v in self.energy_t.items()}

    def energy_summary(self) -> dict[str, float | None]:
        """The books plus throttling loss, efficiency and the closure residual [J]; with a
        fluid whose books cannot close exactly (air with a polytropic exponent other than 1,
        MODEL.md 8) the residual is also written as ``energy_residual``."""
        books = self.energy
        work = self.positive_work
        supply_power = np.asarray(self.signals["power_supply"], float).ravel()
        if self.work_books is not None:
            drawn, returned = self.work_books["supply_drawn"], self.work_books["supply_returned"]
        else:
            drawn = float(np.trapezoid(np.maximum(supply_power, 0.0), self.t))
            returned = float(np.trapezoid(np.maximum(-supply_power, 0.0), self.t))
        out = {**books, "throttling": throttling_loss(books),
               "positive_work": work, "efficiency": efficiency(books, work),
               "balance_residual": balance_residual(books),
               # the supply book is net: a load can push fluid back into the supply line, which
               # only a supply with an accumulator takes
               "supply_drawn": drawn, "supply_returned": returned}
        if not self.model.fluid.exact_books:
            out["energy_residual"] = out["balance_residual"]
        return out

    def books_warning(self) -> str:
        """A warning where the books cannot close (``fluid.exact_books`` false: air with a
        polytropic exponent other than 1) and their residual exceeds ``OPEN_BOOKS`` of the
        supply; '' otherwise (a residual of -26 % of the supply went unsaid at n = 1.4)."""
        if self.model.fluid.exact_books:
            return ""
        books = self.energy
        residual, supply = balance_residual(books), abs(books["supply"])
        if not abs(residual) > OPEN_BOOKS * max(supply, 1e-12):
            return ""
        return (f"the energy books do not close by {residual:.4g} J ({100 * residual / max(supply, 1e-12):+.3g} % "
                f"of the supply): with a polytropic exponent other than 1 the exergy books are "
                f"approximate (docs/model.md, section 10; energy_summary's energy_residual)")

    def sample(self, name: str) -> np.ndarray:
        """A state, algebraic variable, control or signal by name, sampled at ``t``: 1-D for
        those and for the bundle's scalars (``force``, ``load_power``, ``supply_flow``, every
        ``power_<book>``) and the ORV's one ``spool``; (rows, N) for per-unit, per-chamber and
        per-pair signals. ``force`` and ``unit_force`` of a free load: ``KeyError`` (it takes no
        force)."""
        if name in FORCE_SIGNALS and not self.model.load.has_force:
            raise KeyError(f"no signal {name!r} for the {self.model.load.kind} load: it pulls on "
                           f"nothing, so the bundle exerts no force (result.json writes null)")
        if name in self.model.state_names:
            return self.states[self.model.index(name)]
        if name in self.model.control_names:
            return self.controls[self.model.control_names.index(name)]
        if name in self.model.algebraic_names:
            return self.algebraics[self.model.algebraic_names.index(name)]
        if name in self.signals:
            value = self.signals[name]
            single = (name in ("force", "load_power", "supply_flow") or name.startswith("power_")
                      or (name == "spool" and self.model.valve.spools == 1))
            return value[0] if single else value
        known = sorted({*self.model.state_names, *self.model.control_names,
                        *self.model.algebraic_names, *self.signals})
        raise KeyError(f"no signal {name!r} (known: {', '.join(known)})")

    def trajectories(self) -> dict[str, Any]:
        """The FORMAT.md trajectory keys: t, spool, pressure, contraction, force, unit_force."""
        has_force = self.model.load.has_force
        return {
            "t": self.t.tolist(),
            "spool": self.signals["spool"].tolist(),
            "pressure": self.signals["pressure"].tolist(),
            **({"node_pressure": self.signals["node_pressure"].tolist()}
               if self.model.algebraics else {}),
            "contraction": self.signals["contraction"].tolist(),
            "strain": self.signals["strain"].tolist(),
            "force": self.signals["force"][0].tolist() if has_force else None,
            "unit_force": self.signals["unit_force"].tolist() if has_force else None,
            "controls": {name: self.controls[i].tolist()
                         for i, name in enumerate(self.model.control_names)},
        }

