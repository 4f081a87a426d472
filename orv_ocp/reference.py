"""Force references F_ref(t) [N]: sine, steps, or a CSV file of (t, force) rows."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .checks import Section
from .errors import ProblemError


@dataclass(frozen=True)
class Sine:
    """``mean + amplitude sin(2 pi frequency t + phase)``: N, N, Hz, rad."""

    mean: float
    amplitude: float
    frequency: float
    phase: float = 0.0

    def __call__(self, t):
        return self.mean + self.amplitude * np.sin(2 * math.pi * self.frequency * np.asarray(t) + self.phase)

    def knots(self, horizon: float) -> np.ndarray:
        """Times [s] in [0, horizon] of the extrema (where the phase is pi/2 + k pi)."""
        if self.frequency <= 0.0:
            return np.zeros(0)
        w = 2 * math.pi * self.frequency
        k = np.arange(math.floor((self.phase - 0.5 * math.pi) / math.pi),
                      math.ceil((w * horizon + self.phase - 0.5 * math.pi) / math.pi) + 1)
        t = (0.5 * math.pi + k * math.pi - self.phase) / w
        return t[(t >= 0.0) & (t <= horizon)]


@dataclass(frozen=True)
class Steps:
    """Steps to ``values[i]`` [N] starting at ``times[i]`` [s] (``values[0]`` before), each a
    smooth (raised-cosine) rise over ``rise_time`` [s]; 0 gives true discontinuities, which no
    bundle can follow (its force is the spring's and the mass's) and which no grid resolves."""

    times: tuple[float, ...]
    values: tuple[float, ...]
    rise_time: float = 0.05

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        out = np.full(t.shape, self.values[0], dtype=float)
        for t_i, before, after in zip(self.times[1:], self.values, self.values[1:]):
            if self.rise_time > 0:
                f = np.clip((t - t_i) / self.rise_time, 0.0, 1.0)
                out += (after - before) * 0.5 * (1.0 - np.cos(np.pi * f))
            else:
                out += (after - before) * (t >= t_i)
        return out

    def knots(self, horizon: float) -> np.ndarray:
        """Times [s] where a rise starts and ends (the extrema lie there)."""
        t = np.concatenate([self.times, np.array(self.times) + self.rise_time])
        return t[(t >= 0.0) & (t <= horizon)]


@dataclass(frozen=True)
class Table:
    """Linear interpolation in (t [s], force [N]) samples, held constant beyond them."""

    t: tuple[float, ...]
    force: tuple[float, ...]

    path: str = ""

    def __call__(self, t):
        return np.interp(np.asarray(t, float), self.t, self.force)

    def knots(self, horizon: float) -> np.ndarray:
        """The sample times [s] in [0, horizon] (the extrema lie there)."""
        t = np.array(self.t)
        return t[(t >= 0.0) & (t <= horizon)]


Reference = Sine | Steps | Table


def fine_times(ref: Reference, horizon: float, samples: int = 10001) -> np.ndarray:
    """A fine grid [s] over [0, horizon]: ``samples`` uniform times and every knot of the
    reference (where its extrema lie), so that a check on it sees the reference's peaks."""
    return np.union1d(np.linspace(0.0, horizon, samples), ref.knots(horizon))


def peak(ref: Reference, horizon: float) -> float:
    """Largest |F_ref| [N] on [0, horizon] (sampled finely)."""
    return float(np.max(np.abs(ref(np.linspace(0.0, horizon, 2001)))))


def parse_reference(value, base: Path | None, section: str = "ocp.reference", *,
                    horizon: float | None = None) -> Reference:
    """A ``reference`` table (of ``[ocp]`` or ``[mpc]``): ``kind`` = "sine" | "steps" | "csv".
    ``horizon`` [s]: a CSV file must reach it (a reference that ends early is refused, not
    held at its last value)."""
    sec = Section(section, value, keys=("kind", "mean", "amplitude", "frequency", "phase",
                                        "times", "values", "rise_time", "path"))
    kind = sec.choice("kind", ("sine", "steps", "csv"))
    if kind == "sine":
        ref = Sine(sec.quantity("mean", "force"), sec.quantity("amplitude", "force"),
                   sec.nonnegative("frequency", "frequency"), sec.quantity("phase", "angle", 0.0))
    elif kind == "steps":
        times, values = sec.raw("times"), sec.raw("values")
        if not isinstance(times, list) or not isinstance(values, list) or not times \
                or len(times) != len(values):
            raise ProblemError(f"[{section}] times and values must be lists of equal, "
                               f"non-zero length (got {times!r} and {values!r})")
        ts = [Section(section, {"times": t}).quantity("times", "time") for t in times]
        vs = [Section(section, {"values": v}).quantity("values", "force") for v in values]
        if any(b <= a for a, b in zip(ts, ts[1:])):
            raise ProblemError(f"[{section}] times must increase (got {times!r})")
        rise = sec.nonnegative("rise_time", "time", 0.05)
        if any(b - a < rise for a, b in zip(ts, ts[1:])):
            raise ProblemError(f"[{section}] rise_time must be shorter than the gaps between "
                               f"times (got {rise:g} s)")
        ref = Steps(tuple(ts), tuple(vs), rise)
    else:
        ref = _read_csv(sec.text("path"), base, section)
        if horizon is not None and ref.t[-1] < horizon * (1.0 - 1e-9):
            raise ProblemError(f"[{section}] path {ref.path!r} ends at t = {ref.t[-1]:g} s, before "
                               f"the horizon {horizon:g} s (a reference must cover it)")
    sec.done()
    return ref


def _read_csv(path_text: str, base: Path | None, section: str) -> Table:
    path = Path(path_text)
    if not path.is_absolute() and base is not None:
        path = base / path
    try:
        # (a '#' starts a comment, on its own line or after a row)
        rows = list(csv.reader(line.split("#", 1)[0]
                               for line in path.read_text(encoding="utf-8").splitlines()))
    except OSError as exc:
        raise ProblemError(f"[{section}] path {path_text!r} cannot be read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise ProblemError(f"[{section}] path {path_text!r} must be UTF-8 text (byte "
                           f"{exc.object[exc.start]:#04x} at offset {exc.start} is not)") from None
    data, header_seen = [], False
    for i, row in enumerate(rows):
        if not row or not "".join(row).strip():
            continue
        try:
            if any(cell.strip() for cell in row[2:]):
                raise ValueError("more than two columns")
            t, f = float(row[0]), float(row[1])
        except (ValueError, IndexError):
            if not data and not header_seen:
                header_seen = True
                continue   # a header
            raise ProblemError(f"[{section}] {path_text!r} line {i + 1} must be 't, force' "
                               f"numbers in s and N (got {','.join(row)!r})") from None
        if not (math.isfinite(t) and math.isfinite(f)):
            raise ProblemError(f"[{section}] {path_text!r} line {i + 1} must be finite")
        if data and t <= data[-1][0]:
            raise ProblemError(f"[{section}] {path_text!r} line {i + 1} must have a time after the "
                               f"row before's {data[-1][0]:g} s (got {t:g} s: times must increase)")
        data.append((t, f))
    if len(data) < 2:
        raise ProblemError(f"[{section}] {path_text!r} must hold at least 2 rows with "
                           "increasing times")
    return Table(tuple(d[0] for d in data), tuple(d[1] for d in data), path_text)
