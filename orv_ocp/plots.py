"""PNG plots of a run. Headless (Agg); each function writes one file and returns its path.

The figures are :class:`matplotlib.figure.Figure` objects drawn straight onto the Agg canvas,
without pyplot (whose import costs a third of a second) and without ``bbox_inches="tight"``
(which draws every figure twice): the margins are fixed, in inches, by :func:`_figure`.
Loading matplotlib still costs about half a second; :class:`BackgroundPlots` lets the command
line load it in a second process while the first one solves.
"""

from __future__ import annotations

import os
import pickle
import sys
import threading
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from .physics.energy import ENERGY_KEYS, LOSS_KEYS
from .trajectory import Trajectory

#: One colour per system, in every plot that sets systems side by side (compare, sweep).
SYSTEM_COLOURS = {"orv": "C0", "mvs": "C1", "semu": "C2"}
DPI = 100
#: Colour of each energy book, in every bar plot.
BOOK_COLOURS = {"supply": "k", "meter_in": "C3", "exhaust": "C1", "crossflow": "C4",
                "backflow": "C5", "work": "C2", "compression": "C0", "tank_return": "0.5"}
#: Bins of the reference force in compare_loss_vs_force.png.
FORCE_BINS = 10


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _figure(width: float, height: float, *, left: float = 0.75, right: float = 0.2,
            bottom: float = 0.55, top: float = 0.35):
    """A figure of ``width`` x ``height`` inches with one axes, its margins in inches."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI)
    fig.subplots_adjust(left=left / width, right=1 - right / width, bottom=bottom / height,
                        top=1 - top / height)
    return fig, fig.add_subplot()


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    if getattr(fig.canvas, "manager", None) is not None:    # a pyplot figure: close it too
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
        sys.modules["matplotlib.pyplot"].close(fig)
    else:
        fig.savefig(tmp, dpi=DPI, format="png", pil_kwargs={"compress_level": 1})
    tmp.replace(path)
    return path


def _can_fork() -> bool:
    """Whether a second process may be forked: Linux, two cores or more, and no other Python
    thread (whose locks a fork could copy held)."""
    return (sys.platform.startswith("linux") and hasattr(os, "fork") and (os.cpu_count() or 1) > 1
            and threading.active_count() == 1)


def snapshot(run) -> SimpleNamespace:
    """What the plots read of a run (a :class:`Trajectory`, a solution, a closed loop), as plain
    numbers and arrays that pickle: ``t``, ``signals``, ``energy``, ``force_ref``,
    ``step_times``, ``sample_time`` and the model's pressures, units, load and valve."""
    model, valve = run.model, run.model.valve
    if hasattr(valve, "switch_point"):
        view_valve = _SwitchPoints([valve.switch_point(k) for k in range(model.units)], valve.spools)
    else:
        view_valve = SimpleNamespace(spools=valve.spools)
    return SimpleNamespace(
        t=run.t, signals=dict(run.signals), energy=run.energy,
        force_ref=getattr(run, "force_ref", None), step_times=getattr(run, "step_times", None),
        sample_time=getattr(run, "sample_time", None),
        model=SimpleNamespace(supply_pressure=model.supply_pressure, tank_pressure=model.tank_pressure,
                              units=model.units, valve=view_valve,
                              load=SimpleNamespace(has_force=model.load.has_force)))


class _SwitchPoints:
    """A valve's spools and port switch points [m], for :func:`snapshot`."""

    def __init__(self, points: list[float], spools: int):
        self.points, self.spools = list(points), spools

    def switch_point(self, k: int) -> float:
        return self.points[k]


class BackgroundPlots:
    """Plots drawn by a second process, forked on entry, that loads matplotlib while this one
    computes: ``with BackgroundPlots(enabled) as bg: ... ; bg.draw(plot_run, run, folder, title)``
    sends :func:`snapshot` of the run and waits (on leaving the block at the latest) until the
    files are written. If it cannot fork (:func:`_can_fork`), or the second process fails,
    the plots are drawn here instead; leaving the block without :meth:`draw` lets the second
    process go having drawn nothing."""

    def __init__(self, enabled: bool = True):
        self.enabled, self.pid, self.pipe = enabled, None, None

    def __enter__(self) -> "BackgroundPlots":
        if not (self.enabled and _can_fork()):
            return self
        read, write = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:                                    # the second process
            os.close(write)
            code = 1
            try:
                code = _background_main(read)
            finally:
                os._exit(code)
        os.close(read)
        self.pid, self.pipe = pid, write
        return self

    def draw(self, function, run, *args) -> list[Path] | None:
        """``function(run, *args)`` (a plot function of this module), in the second process if
        there is one (None returned), else here (its paths)."""
        if self.pid is None:
            return function(run, *args)
        try:
            with os.fdopen(self.pipe, "wb") as out:
                self.pipe = None
                pickle.dump((function.__name__, snapshot(run), args), out, protocol=pickle.HIGHEST_PROTOCOL)
            ok = self._wait()
        except OSError:                                  # the second process is gone
            ok = self._wait()
        return None if ok else function(run, *args)

    def _wait(self) -> bool:
        if self.pipe is not None:
            os.close(self.pipe)
            self.pipe = None
        _, status = os.waitpid(self.pid, 0)
        self.pid = None
        return status == 0

    def __exit__(self, *exc) -> None:
        if self.pid is not None:
            self._wait()


def _background_main(read: int) -> int:
    """The second process of :class:`BackgroundPlots`: load matplotlib, then draw what comes
    down the pipe (nothing, if it closes empty). Its exit code: 0 when all was drawn."""
    from matplotlib.figure import Figure
    from matplotlib.font_manager import FontProperties, findfont, get_font

    get_font(findfont(FontProperties()))
    Figure()
    with os.fdopen(read, "rb") as data:
        payload = data.read()
    if not payload:
        return 0
    name, run, args = pickle.loads(payload)
    globals()[name](run, *args)
    return 0


def _draw_pressures(ax, run: Trajectory, title: str = "") -> None:
    ps = run.model.supply_pressure
    lines = [p / ps for p in run.signals["pressure"]]
    for k, p in enumerate(lines):
        ax.plot(run.t, p, label=f"FAM {k + 1}")
    nodes = run.signals.get("node_pressure")
    if nodes is not None and len(nodes):
        for c, p in enumerate(nodes):
            ax.plot(run.t, p / ps, color="0.4", lw=0.9, ls="--",
                    label="supply chamber" if len(nodes) == 1 else f"chamber {c + 1}")
            lines.append(p / ps)
    ax.axhline(1.0, color="0.6", lw=0.8, ls=":")
    low = min(0.0, min(float(np.min(p)) for p in lines))
    high = max(1.0, max(float(np.max(p)) for p in lines))
    pad = 0.05 * (high - low)
    ax.set(xlabel="time [s]", ylabel="pressure / supply pressure [-]", title=title,
           ylim=(low - pad, high + pad))
    ax.grid(alpha=0.3)
    ax.legend()


def plot_pressures(run: Trajectory, path: Path, title: str = "") -> Path:
    """Normalised pressure P_k / P_s against time, one line per unit (the seed's Figure 2),
    the supply chamber's dashed (chamber valve); the axis spans the data and [0, 1]."""
    fig, ax = _figure(6.4, 3.6)
    _draw_pressures(ax, run, title)
    return _save(fig, path)


def plot_spool(run: Trajectory, path: Path, title: str = "") -> Path:
    """Spool position(s) [mm] against time, with the ORV's port switch points."""
    fig, ax = _figure(6.4, 3.2)
    spools = run.signals["spool"]
    for j, s in enumerate(spools):
        ax.plot(run.t, 1e3 * s, label="spool" if len(spools) == 1 else f"spool {j + 1}")
    valve = run.model.valve
    if hasattr(valve, "switch_point"):
        for k in range(run.model.units):
            ax.axhline(1e3 * valve.switch_point(k), color="0.6", lw=0.8, ls="--")
    ax.set(xlabel="time [s]", ylabel="spool position [mm]", title=title)
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def plot_mechanics(run: Trajectory, path: Path, title: str = "",
                   reference: np.ndarray | None = None) -> Path:
    """Bundle and unit forces [N] (with the reference, if any), or strains for a free load."""
    fig, ax = _figure(6.4, 3.6)
    if run.model.load.has_force:
        ax.plot(run.t, run.signals["force"][0], "k", lw=2, label="bundle")
        for k, f in enumerate(run.signals["unit_force"]):
            ax.plot(run.t, f, lw=1, label=f"unit {k + 1}")
        if reference is not None:
            ax.plot(run.t, reference, "r--", lw=1.5, label="reference")
        ax.set(ylabel="force [N]")
    else:
        for k, e in enumerate(run.signals["strain"]):
            ax.plot(run.t, e, label=f"FAM {k + 1}")
        ax.set(ylabel="strain [-]")
    ax.set(xlabel="time [s]", title=title)
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def plot_energy(run: Trajectory, path: Path, title: str = "") -> Path:
    """Where the supply energy went: one bar per energy book [J]."""
    books = run.energy
    fig, ax = _figure(6.4, 3.4, bottom=0.85)
    ax.bar(ENERGY_KEYS, [books[k] for k in ENERGY_KEYS], color=[BOOK_COLOURS[k] for k in ENERGY_KEYS])
    ax.set(ylabel="energy [J]", title=title)
    ax.tick_params(axis="x", rotation=30)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, path)


def plot_solution(sol, folder: Path, title: str = "") -> list[Path]:
    """An optimal control solution's plots: :func:`plot_run`'s, the force with the reference
    ``sol.force_ref``, and error.png (:func:`plot_tracking_error`)."""
    folder = Path(folder)
    return plot_run(sol, folder, title, sol.force_ref) + [
        plot_tracking_error(sol, sol.force_ref, folder / "error.png", title)]


def plot_run(run: Trajectory, folder: Path, title: str = "",
             reference: np.ndarray | None = None) -> list[Path]:
    """The standard set: pressure.png, spool.png, force.png or strain.png, energy.png."""
    folder = Path(folder)
    mech = "force.png" if run.model.load.has_force else "strain.png"
    return [plot_pressures(run, folder / "pressure.png", title),
            plot_spool(run, folder / "spool.png", title),
            plot_mechanics(run, folder / mech, title, reference),
            plot_energy(run, folder / "energy.png", title)]


def plot_tracking_error(run: Trajectory, reference: np.ndarray, path: Path, title: str = "") -> Path:
    """Force error F - F_ref [N] and crossflow power [W] against time, with the recruitment
    transitions (where a later unit's pressure crosses 2 % of supply) marked."""
    fig, ax = _figure(6.4, 3.6, right=0.8)
    ax.plot(run.t, run.signals["force"][0] - reference, "k", label="force error")
    ax.set(xlabel="time [s]", ylabel="F - F_ref [N]", title=title)
    ax.grid(alpha=0.3)
    half = run.model.tank_pressure + 0.02 * (run.model.supply_pressure - run.model.tank_pressure)
    for p in run.signals["pressure"][1:]:
        for i in np.nonzero(np.diff(np.sign(p - half)))[0]:
            ax.axvline(run.t[i], color="0.6", ls="--", lw=0.8)
    cross = run.signals["power"][ENERGY_KEYS.index("crossflow")]
    if np.any(cross != 0):
        ax2 = ax.twinx()
        ax2.plot(run.t, cross, "C4", lw=1, label="crossflow loss")
        ax2.set_ylabel("crossflow power [W]", color="C4")
    ax.legend(loc="upper left")
    return _save(fig, path)


#: The books in compare_energy.png: the supply, then where it went.
COMPARE_BOOKS = ("supply", "meter_in", "exhaust", "crossflow", "backflow", "work")


def _trapezoid_weights(t: np.ndarray) -> np.ndarray:
    """Weights w with sum(w * f) = the trapezoid integral of samples f at times t [s]."""
    dt = np.diff(t)
    w = np.zeros_like(t, dtype=float)
    w[:-1] += dt / 2
    w[1:] += dt / 2
    return w


def loss_by_force_bin(solutions: dict, bins: int = FORCE_BINS) -> tuple[np.ndarray, dict]:
    """Throttling energy (meter-in + exhaust + crossflow + backflow) [J] spent while the
    reference force is in each of ``bins`` equal bins spanning every solution's reference:
    (bin edges [N], {name: energy per bin [J]}); each solution's bins sum to its trapezoid
    integral of the throttling power."""
    refs = [np.asarray(sol.force_ref, float) for sol in solutions.values()]
    low, high = min(r.min() for r in refs), max(r.max() for r in refs)
    if high <= low:
        high = low + 1.0
    edges = np.linspace(low, high, bins + 1)
    out = {}
    for (name, sol), ref in zip(solutions.items(), refs):
        throttling = sum(sol.signals[f"power_{k}"][0] for k in LOSS_KEYS)       # [W]
        idx = np.clip(np.digitize(ref, edges) - 1, 0, bins - 1)
        out[name] = np.bincount(idx, weights=throttling * _trapezoid_weights(sol.t), minlength=bins)
    return edges, out


def _draw_compare_energy(ax, solutions: dict, title: str = "") -> None:
    width = 0.8 / len(solutions)
    for i, (name, sol) in enumerate(solutions.items()):
        ax.bar(np.arange(len(COMPARE_BOOKS)) + (i - (len(solutions) - 1) / 2) * width,
               [sol.energy[k] for k in COMPARE_BOOKS], width, label=name)
    ax.set_xticks(range(len(COMPARE_BOOKS)), [k.replace("_", "-") for k in COMPARE_BOOKS])
    ax.set(ylabel="energy [J]", title=title)
    ax.grid(alpha=0.3, axis="y")
    ax.legend()


def _draw_loss_vs_force(ax, solutions: dict, title: str = "") -> None:
    edges, per_bin = loss_by_force_bin(solutions)
    centres = 0.5 * (edges[1:] + edges[:-1])
    for name, energy in per_bin.items():
        ax.plot(centres, energy, "o-", label=name)
    ax.set(xlabel=f"reference force [N], {len(centres)} bins of {edges[1] - edges[0]:.3g} N "
                  f"(points at the bin centres)",
           ylabel="throttling loss in the bin [J]",
           title=f"{title + ': ' if title else ''}throttling loss by reference-force bin")
    ax.grid(alpha=0.3)
    ax.legend()


def plot_comparison(solutions: dict, folder: Path, title: str = "") -> list[Path]:
    """compare_tracking.png (force against the reference, per system), compare_energy.png
    (supply, meter-in, exhaust, crossflow, backflow and work bars per system) and
    compare_loss_vs_force.png (throttling energy spent while the reference force is in each
    of :data:`FORCE_BINS` equal bins, :func:`loss_by_force_bin`)."""
    folder = Path(folder)
    paths = []
    fig, ax = _figure(6.4, 3.6)
    first = next(iter(solutions.values()))
    ax.plot(first.t, first.force_ref, "k--", lw=1.5, label="reference")
    for name, sol in solutions.items():
        ax.plot(sol.t, sol.signals["force"][0], lw=1.2, color=SYSTEM_COLOURS.get(name), label=f"{name} ({sol.model.valve.spools} valve"
                f"{'s' if sol.model.valve.spools > 1 else ''})")
    ax.set(xlabel="time [s]", ylabel="force [N]", title=title)
    ax.grid(alpha=0.3)
    ax.legend()
    paths.append(_save(fig, folder / "compare_tracking.png"))

    fig, ax = _figure(6.4, 3.4)
    _draw_compare_energy(ax, solutions, title)
    paths.append(_save(fig, folder / "compare_energy.png"))

    fig, ax = _figure(6.4, 3.6)
    _draw_loss_vs_force(ax, solutions, title)
    paths.append(_save(fig, folder / "compare_loss_vs_force.png"))
    return paths


def plot_sweep(rows: list[dict], grid: dict, folder: Path) -> list[Path]:
    """One sweep_<key>.png per swept parameter (other than the system): supply energy and
    throttling loss [J] against it, one line per system in its colour (means over the other
    parameters, successful cases only); a cross on the axis at every grid value where a case of
    that system failed."""
    plt = _pyplot()
    paths = []
    for key, values in grid.items():
        if key == "system":
            continue
        labels = [str(v) for v in _ordered(values)]
        fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.4))
        order = list(SYSTEM_COLOURS)
        systems = sorted({r["system"] for r in rows},
                         key=lambda k: (order.index(k) if k in order else len(order), k))
        for n, system in enumerate(systems):
            colour = SYSTEM_COLOURS.get(system)
            mine = [r for r in rows if r["system"] == system]
            failed = [i for i, v in enumerate(labels)
                      if any(str(r[key]) == v and str(r["success"]) != "True" for r in mine)]
            for ax, column in zip(axes, ("supply", "throttling")):
                ys = []
                for v in labels:
                    sel = [float(r[column]) for r in mine
                           if str(r[key]) == v and str(r["success"]) == "True" and r[column] != ""]
                    ys.append(np.mean(sel) if sel else np.nan)
                ax.plot(range(len(labels)), ys, "o-", color=colour, label=system)
                if failed:      # on the axis (x: data, y: axes fraction): failed cases have no value
                    ax.plot(failed, [0.04 + 0.06 * n] * len(failed), "x", color=colour, ms=9, mew=2,
                            transform=ax.get_xaxis_transform(), clip_on=False,
                            label=f"{system}: failed")
        for ax, column in zip(axes, ("supply energy [J]", "throttling loss [J]")):
            ax.set_xticks(range(len(labels)), labels)
            ax.set(xlabel=key, ylabel=column)
            ax.grid(alpha=0.3)
            ax.legend()
        safe = "".join(c if c.isalnum() else "_" for c in key)
        paths.append(_save(fig, Path(folder) / f"sweep_{safe}.png"))
    return paths


def _ordered(values: list) -> list:
    """Grid values in increasing order of their size (numbers, and quantities of one dimension
    in SI: "6 bar" after "550 kPa"), or as the grid lists them where they have none (names)."""
    def size(v):
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
        from .quantities import registry
        return float(registry().Quantity(str(v)).to_base_units().magnitude)
    try:
        return sorted(values, key=size)
    except Exception:      # names, or units pint cannot compare: the grid's order
        return list(values)


def _draw_step_times(ax, step_times: np.ndarray, sample_time: float | None, title: str = "") -> None:
    ms = 1e3 * np.asarray(step_times, float)
    ax.hist(ms, bins=50, color="C0", label="steps")
    if sample_time:
        late = int(np.sum(ms > 1e3 * sample_time))
        ax.axvline(1e3 * sample_time, color="C3", lw=1.5, ls="--",
                   label=f"deadline: the sample time, {1e3 * sample_time:.3g} ms "
                         f"({late} of {len(ms)} steps late)")
        ax.set_xlim(0.0, max(float(ms.max()) if len(ms) else 0.0, 1e3 * sample_time) * 1.05)
    ax.set(xlabel="step time [ms]", ylabel="steps", title=title)
    ax.grid(alpha=0.3)
    ax.legend()


def plot_mpc(run, folder: Path, title: str = "") -> list[Path]:
    """mpc_tracking.png (closed-loop force against the reference) and mpc_step_time.png (a
    histogram of the controller's step times, the sample time marked as the deadline), plus
    the standard spool and pressure plots."""
    folder = Path(folder)
    fig, ax = _figure(6.4, 3.6)
    ax.plot(run.t, run.force_ref, "r--", lw=1.5, label="reference")
    ax.plot(run.t, run.signals["force"][0], "k", lw=1.2, label="closed loop")
    ax.set(xlabel="time [s]", ylabel="force [N]", title=title)
    ax.grid(alpha=0.3)
    ax.legend()
    paths = [_save(fig, folder / "mpc_tracking.png")]
    fig, ax = _figure(6.4, 3.2)
    _draw_step_times(ax, run.step_times, getattr(run, "sample_time", None), title)
    paths.append(_save(fig, folder / "mpc_step_time.png"))
    return paths + [plot_spool(run, folder / "spool.png", title),
                    plot_pressures(run, folder / "pressure.png", title)]
