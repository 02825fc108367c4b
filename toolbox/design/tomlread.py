"""Typed, checked reading of one TOML table: every error names the file and the dotted key.

A section parser takes a ``Table``, reads each key it knows with the typed getters, then calls
``finish()``, which rejects any key it did not read (with a did-you-mean hint).
"""

from __future__ import annotations

import difflib
import math
from typing import Any

from toolbox.errors import DesignError

_MISSING: Any = object()


class Table:
    """A TOML table being read; ``where`` is the file, ``prefix`` the dotted path to the table."""

    def __init__(self, data: dict[str, Any], where: str, prefix: str = "") -> None:
        if not isinstance(data, dict):
            raise DesignError(where, prefix or "(top level)", "must be a table",
                              type(data).__name__)
        self.data = data
        self.where = where
        self.prefix = prefix
        self._read: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str, rule: str, got: Any = None) -> DesignError:
        return DesignError(self.where, self.key(name), rule, got)

    def has(self, name: str) -> bool:
        return name in self.data

    def _get(self, name: str, default: Any) -> Any:
        self._read.add(name)
        if name in self.data:
            return self.data[name]
        if default is _MISSING:
            # a missing key is most often a misspelt one: name it
            close = difflib.get_close_matches(name, [k for k in self.data if k != name], n=1)
            hint = f" (found {self.key(close[0])!r}: misspelt?)" if close else ""
            raise self.error(name, f"is required{hint}")
        return default

    def number(self, name: str, default: Any = _MISSING, *, positive: bool = False,
               nonnegative: bool = False, allow_inf: bool = False,
               minimum: float | None = None, maximum: float | None = None) -> float:
        """A float (ints accepted); finite unless ``allow_inf``; range rules as named."""
        value = self._get(name, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(name, "must be a number", value)
        value = float(value)
        if math.isnan(value) or (math.isinf(value) and not allow_inf):
            raise self.error(name, "must be a finite number", value)
        if positive and not value > 0:
            raise self.error(name, "must be > 0", value)
        if nonnegative and not value >= 0:
            raise self.error(name, "must be >= 0", value)
        if minimum is not None and value < minimum:
            raise self.error(name, f"must be >= {minimum:g}", value)
        if maximum is not None and value > maximum:
            raise self.error(name, f"must be <= {maximum:g}", value)
        return value

    def integer(self, name: str, default: Any = _MISSING, *, minimum: int | None = None) -> int:
        value = self._get(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, "must be a whole number", value)
        if minimum is not None and value < minimum:
            raise self.error(name, f"must be >= {minimum}", value)
        return value

    def string(self, name: str, default: Any = _MISSING,
               choices: tuple[str, ...] | None = None) -> str:
        value = self._get(name, default)
        if not isinstance(value, str):
            raise self.error(name, "must be a string", value)
        if choices is not None and value not in choices:
            options = ", ".join(repr(c) for c in choices)
            raise self.error(name, f"must be one of {options}", value)
        return value

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        value = self._get(name, default)
        if not isinstance(value, bool):
            raise self.error(name, "must be true or false", value)
        return value

    def point(self, name: str, default: Any = _MISSING) -> tuple[float, float]:
        """A point [x, y] in metres."""
        value = self._get(name, default)
        return self._point(name, value)

    def _point(self, name: str, value: Any) -> tuple[float, float]:
        ok = (isinstance(value, list) and len(value) == 2
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
              and all(math.isfinite(v) for v in value))
        if not ok:
            raise self.error(name, "must be a point [x, y] of two finite numbers (m)", value)
        return (float(value[0]), float(value[1]))

    def points(self, name: str) -> tuple[tuple[float, float], ...]:
        value = self._get(name, _MISSING)
        if not isinstance(value, list) or not value:
            raise self.error(name, "must be a non-empty list of points [[x, y], ...]", value)
        return tuple(self._point(f"{name}[{i}]", v) for i, v in enumerate(value))

    def required_table(self, name: str) -> Table:
        """A sub-table that must be present."""
        table = self.table(name, required=True)
        if table is None:  # unreachable: _get raised already; kept for the type checker
            raise self.error(name, "is required")
        return table

    def table(self, name: str, required: bool = False) -> Table | None:
        value = self._get(name, _MISSING if required else None)
        if value is None:
            return None
        if not isinstance(value, dict):
            raise self.error(name, "must be a table", value)
        return Table(value, self.where, self.key(name))

    def raw(self, name: str, default: Any = None) -> Any:
        """Take a value unchecked (the caller checks it); marks it as read."""
        return self._get(name, default)

    def finish(self) -> None:
        """Reject keys that were never read: misspelt or unknown."""
        unknown = [k for k in self.data if k not in self._read]
        if unknown:
            name = unknown[0]
            known = sorted(self._read)
            close = difflib.get_close_matches(name, known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            allowed = ", ".join(known) if known else "none"
            raise self.error(name, f"is not a known key{hint}; known keys here: {allowed}")
