"""Quantity strings at the edge: ``"38 L/min"`` -> 6.33e-4 (SI), with the key in every error.

Everything inside orv-ocp is SI. A problem file may give a plain number (taken as SI) or a
string with a unit, parsed by pint. This module is the only place that converts units.
"""

from __future__ import annotations

import atexit
import json
import math
import os
from functools import lru_cache
from pathlib import Path
from typing import Any

from .errors import ProblemError

# Dimension name -> (SI unit understood by pint, pint dimensionality string, example)
DIMENSIONS: dict[str, tuple[str, str, str]] = {
    "pressure": ("Pa", "[mass] / [length] / [time] ** 2", "0.6 MPa"),
    "compressibility": ("1/Pa", "[length] * [time] ** 2 / [mass]", "1e-9 1/Pa"),
    "flow": ("m**3/s", "[length] ** 3 / [time]", "38 L/min"),
    "length": ("m", "[length]", "4.76 mm"),
    "volume": ("m**3", "[length] ** 3", "2 mL"),
    "angle": ("rad", "", "33 deg"),
    "time": ("s", "[time]", "2 s"),
    "frequency": ("Hz", "1 / [time]", "200 Hz"),
    "velocity": ("m/s", "[length] / [time]", "2.16 mm/s"),
    "mass": ("kg", "[mass]", "2 kg"),
    "force": ("N", "[length] * [mass] / [time] ** 2", "50 N"),
    "stiffness": ("N/m", "[mass] / [time] ** 2", "2000 N/m"),
    "damping": ("N*s/m", "[mass] / [time]", "20 N s/m"),
    "dimensionless": ("", "", "0.5"),
    "temperature": ("K", "[temperature]", "20 degC"),
    "conductance": ("m**3/(s*Pa)", "[length] ** 4 * [time] / [mass]", "0.3 dm^3/(s*bar)"),
}


@lru_cache(maxsize=1)
def registry():
    """The shared pint registry (built once, lazily). Its parsed definitions are cached on disk
    by pint (``cache_folder``: a fifth of the time of building them anew); without a writable
    cache it is built from the definitions."""
    import pint

    try:
        return pint.UnitRegistry(autoconvert_offset_to_baseunit=True,   # "20 degC" -> 293.15 K
                                 cache_folder=":auto:")
    except OSError:
        return pint.UnitRegistry(autoconvert_offset_to_baseunit=True)


def _where(section: str, key: str) -> str:
    return f"[{section}] {key}" if section else key


#: No quantity of this model comes near this in SI units; beyond it products overflow.
LARGEST = 1e30


def to_si(value: Any, dimension: str, *, section: str, key: str) -> float:
    """Return ``value`` in SI units as a finite float.

    ``value`` is a number (already SI) or a string with a unit of the given ``dimension``
    (a key of :data:`DIMENSIONS`). Raises :class:`ProblemError` naming ``[section] key``.
    """
    unit, dims, example = DIMENSIONS[dimension]
    where = _where(section, key)
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise ProblemError(
            f"{where} must be a {dimension} as a number (SI) or a string like '{example}' "
            f"(got {value!r})"
        )
    if isinstance(value, str):
        if "," in value:      # pint drops a comma: "6,0 bar" would be 60 bar
            raise ProblemError(f"{where} must be a {dimension} like '{example}' with a decimal "
                               f"point, not a comma (got {value!r})")
        number = _remembered(value.strip(), dimension)
        if number is None:
            number = _pint_to_si(value, dimension, where, unit, example)
            _remember(value.strip(), dimension, number)
    else:
        number = float(value)
    if not math.isfinite(number):
        raise ProblemError(f"{where} must be finite (got {value!r})")
    if abs(number) > LARGEST:        # (a radius of 1e154 m overflowed the FAM's area)
        raise ProblemError(f"{where} must be at most {LARGEST:g} in SI units (got {value!r})")
    return number


@lru_cache(maxsize=1)
def _memo() -> dict:
    """Conversions pint made before, kept on disk beside the compiled functions
    (``quantities-<MEMO_VERSION>-<pint version>.json`` in the cache folder of :mod:`orv_ocp.compiled`), so a
    run whose strings pint has converted once needs no pint at all (importing it and building
    its registry is about half a second). A missing or unreadable file is an empty memo."""
    try:
        with open(_memo_path(), encoding="utf-8") as f:
            data = json.load(f)
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


#: Raised whenever a conversion rule changes, so that no memo of the old rule is read (2:
#: angular rates such as rpm and deg/s converted to cycles per second).
MEMO_VERSION = 2


def _memo_path() -> Path:
    from importlib.metadata import PackageNotFoundError, version

    from .compiled import cache_dir

    try:
        pint_version = version("pint")
    except PackageNotFoundError:
        pint_version = "unknown"
    return cache_dir() / f"quantities-{MEMO_VERSION}-{pint_version}.json"


def _remembered(text: str, dimension: str) -> float | None:
    value = _memo().get(f"{dimension}|{text}")
    return float(value) if isinstance(value, (int, float)) else None


def _remember(text: str, dimension: str, number: float) -> None:
    memo = _memo()
    if not memo.get("__dirty__"):
        atexit.register(_save_memo)
    memo["__dirty__"] = 1
    memo[f"{dimension}|{text}"] = number


def _save_memo() -> None:
    """Write the memo atomically (a temporary file, then rename); a cache that cannot be
    written only costs the next run its speed."""
    memo = {k: v for k, v in _memo().items() if k != "__dirty__"}
    try:
        path = _memo_path()
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(memo), encoding="utf-8")
        os.replace(tmp, path)
    except OSError:
        pass


def _pint_to_si(value: str, dimension: str, where: str, unit: str, example: str) -> float:
    """``value`` converted by pint to the SI ``unit`` of ``dimension``; ProblemError if not."""
    ureg = registry()
    try:
        q = ureg.Quantity(value.strip())
    except Exception:  # pint raises many kinds for unparsable text
        raise ProblemError(
            f"{where} must be a {dimension} like '{example}' (got {value!r}: not a quantity)"
        ) from None
    if not isinstance(q, ureg.Quantity):  # a bare number string: SI
        q = ureg.Quantity(float(q))
    try:
        if dimension == "frequency" and "radian" in str(ureg.get_root_units(q.units)[1]):
            # an angular rate (rad/s, deg/s, rpm, turn/s): one turn, 2 pi rad, is one cycle
            number = float(q.to("radian / second").magnitude) / (2 * math.pi)
        elif dimension in ("angle", "dimensionless"):
            number = float(q.to("radian" if dimension == "angle" else "dimensionless").magnitude)
        else:
            number = float(q.to(unit).magnitude)
    except Exception:
        raise ProblemError(
            f"{where} must be a {dimension} like '{example}' (got {value!r}: "
            f"its unit is not a {dimension})"
        ) from None
    return number


def describe(value: float, dimension: str) -> str:
    """A short human string of an SI value, for error messages (``"60 deg"``, ``"0.6 MPa"``)."""
    if dimension == "angle":
        return f"{math.degrees(value):.4g} deg"
    if dimension == "pressure":
        return f"{value / 1e6:.4g} MPa"
    unit = DIMENSIONS[dimension][0].replace("**", "^")
    return f"{value:.4g} {unit}".strip()
