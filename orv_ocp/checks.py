"""Reading one TOML table with the key, the value and the rule in every error."""

from __future__ import annotations

from typing import Any, Callable, Sequence

from .errors import ProblemError
from .quantities import describe, to_si

_MISSING = object()


class Section:
    """A table of a problem file being read: typed getters with defaults, and a final check
    that no key was left unread (a misspelt key is an error, not silently ignored)."""

    def __init__(self, name: str, table: Any, defaults: dict | None = None):
        if not isinstance(table, dict):
            raise ProblemError(f"[{name}] must be a table (got {table!r})")
        self.name = name
        self.table = table
        self.defaults = defaults or {}
        self.read: set[str] = set()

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
        value = to_si(self.raw(key, default), dimension, section=self.name, key=key)
        if rule is not None and not rule(value):
            raise ProblemError(
                f"{self.where(key)} must be {rule_text} (got {describe(value, dimension)})")
        return value

    def positive(self, key: str, dimension: str, default: Any = _MISSING) -> float:
        return self.quantity(key, dimension, default, rule=lambda v: v > 0, rule_text="positive")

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
        if unknown:
            raise ProblemError(f"[{self.name}] has an unknown key {unknown[0]!r}" if self.name
                               else f"unknown top-level key {unknown[0]!r}")
