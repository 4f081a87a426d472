"""Reading one TOML table with the key, the value and the rule in every error."""

from __future__ import annotations

import difflib
import sys
from typing import Any, Callable, Collection, Sequence

from .errors import ProblemError
from .quantities import describe, to_si

_MISSING = object()


def unknown_key(section: str, key: str, known: Collection[str], what: str = "key") -> ProblemError:
    """``[section] unknown key 'pressur' (did you mean 'pressure'?)``: the closest known key
    (difflib), else the known keys. ``what``: "key" or "table"."""
    close = difflib.get_close_matches(key, sorted(known), n=1, cutoff=0.6)
    hint = (f"did you mean {close[0]!r}?" if close else
            f"known: {', '.join(sorted(known))}" if known else "none is known here")
    where = f"[{section}] unknown {what}" if section else f"unknown top-level {what}"
    return ProblemError(f"{where} {key!r} ({hint})")


def check_keys(section: str, table: dict, known: Collection[str]) -> None:
    """Refuse a key of ``table`` outside ``known`` at once, before any required key is missed
    (so ``pressur = ...`` is reported as itself, not as a missing ``pressure``)."""
    for key in table:
        if key not in known:
            raise unknown_key(section, key, known)


class Section:
    """A table of a problem file being read: typed getters with defaults, and a final check
    that no key was left unread (a misspelt key is an error, not silently ignored).

    ``keys``: every key the table may hold; one outside them is refused when the section is
    made, with the closest known key as a hint."""

    def __init__(self, name: str, table: Any, defaults: dict | None = None, *,
                 keys: Collection[str] | None = None):
        if not isinstance(table, dict):
            raise ProblemError(f"[{name}] must be a table (got {table!r})")
        self.name = name
        self.table = table
        self.defaults = defaults or {}
        self.keys = keys
        self.read: set[str] = set()
        if keys is not None:
            check_keys(name, table, keys)

    def where(self, key: str) -> str:
        return f"[{self.name}] {key}" if self.name else key

    def has(self, key: str) -> bool:
        return key in self.table

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        self.read.add(key)
        if key in self.table:
            return self.table[key]
        if key in self.defaults:
            return self.defaults[key]
        if default is _MISSING:
            raise ProblemError(f"{self.where(key)} is required (missing)")
        return default

    def quantity(self, key: str, dimension: str, default: Any = _MISSING, *,
                 rule: Callable[[float], bool] | None = None, rule_text: str = "") -> float:
        """An SI float; ``rule(value)`` must hold, else ``[section] key must be {rule_text}``."""
        written = self.raw(key, default)
        value = to_si(written, dimension, section=self.name, key=key)
        if rule is not None and not rule(value):      # (the value as the user wrote it)
            got = repr(written) if isinstance(written, str) else describe(value, dimension)
            raise ProblemError(f"{self.where(key)} must be {rule_text} (got {got})")
        return value

    def positive(self, key: str, dimension: str, default: Any = _MISSING) -> float:
        # (a normal float: 5e-324 Pa is positive, and its square root divides by zero)
        return self.quantity(key, dimension, default, rule=lambda v: v >= sys.float_info.min,
                             rule_text="positive")

    def nonnegative(self, key: str, dimension: str, default: Any = _MISSING) -> float:
        return self.quantity(key, dimension, default, rule=lambda v: v >= 0,
                             rule_text="zero or positive")

    def choice(self, key: str, options: Sequence[str], default: Any = _MISSING) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str) or value not in options:
            raise ProblemError(
                f"{self.where(key)} must be one of {', '.join(map(repr, options))} (got {value!r})")
        return value

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise ProblemError(f"{self.where(key)} must be true or false (got {value!r})")
        return value

    def integer(self, key: str, default: Any = _MISSING, *, minimum: int | None = None,
                maximum: int | None = None) -> int:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ProblemError(f"{self.where(key)} must be a whole number (got {value!r})")
        if minimum is not None and value < minimum:
            raise ProblemError(f"{self.where(key)} must be at least {minimum} (got {value})")
        if maximum is not None and value > maximum:
            raise ProblemError(f"{self.where(key)} must be at most {maximum} (got {value})")
        return value

    def text(self, key: str, default: Any = _MISSING) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str):
            raise ProblemError(f"{self.where(key)} must be a string (got {value!r})")
        return value

    def number_rows(self, key: str, width: int) -> list[list[float]]:
        """A list of rows of ``width`` finite numbers (SI units)."""
        value = self.raw(key)
        if not isinstance(value, list) or not value:
            raise ProblemError(f"{self.where(key)} must be a non-empty list of rows (got {value!r})")
        rows = []
        for i, row in enumerate(value):
            if not isinstance(row, list) or len(row) != width or not all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) and v == v
                    and abs(v) != float("inf") for v in row):
                raise ProblemError(
                    f"{self.where(key)} row {i + 1} must be {width} finite numbers (got {row!r})")
            rows.append([float(v) for v in row])
        return rows

    def done(self) -> None:
        """Refuse keys nobody read: they are misspellings or keys of another table."""
        unknown = sorted(set(self.table) - self.read)
        if not unknown:
            return
        key = unknown[0]
        if self.keys is not None and key in self.keys:   # a key of the table, not of this case
            raise ProblemError(f"{self.where(key)} does not apply here (got {key} = "
                               f"{self.table[key]!r}; the keys that do: {', '.join(sorted(self.read))})")
        raise unknown_key(self.name, key, self.read)
