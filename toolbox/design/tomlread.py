"""Typed, checked reading of one TOML table: every error names the file and the dotted key.

A section parser takes a ``Table``, reads each key it knows with the typed getters, then calls
``finish()``, which rejects any key it did not read (with a did-you-mean hint).

Every value is checked for type, range and size before anyone uses it: numbers are finite (or
infinite where allowed) and at most ``MAX_NUMBER`` in magnitude, whole numbers at most
``MAX_INTEGER``, strings printable and short. Degree keys (``*_deg``, ``*_deg_s``) whose value
looks like radians, and radian-rate keys (``RADIAN_RATE_KEYS``) whose value looks like degrees,
add a one-line note to ``Table.notes`` (shown as a warning by every command).
"""

from __future__ import annotations

import difflib
import math
import re
from typing import Any

from toolbox.errors import DesignError

_MISSING: Any = object()
MAX_NUMBER = 1e12      # magnitude of any number in a design file (SI units)
MAX_INTEGER = 10**9    # any whole number (steps, ticks, horizons are limited further)
MAX_STRING = 1000      # characters of a string value
MAX_POINTS = 1000      # points of a path (the path is one CasADi graph: 10,000 take 0.9 GB)


_BARE = re.compile(r"^[A-Za-z0-9_-]+(\[\d+\])*$")  # a bare key, or one item of a list


def _quoted(name: str) -> str:
    """A key that is not bare, quoted as TOML would (an empty key reads ``""``)."""
    return '"' + name.replace("\\", "\\\\").replace('"', '\\"') + '"'


def radian_note(key: str, value: float, limit_like: bool) -> str | None:
    """Why a degree value looks like radians, or None. A limit (a stop, a saturation) of at
    most pi/2 (1.57 deg) is radians; any other angle that is not a whole or half degree but
    lies within 0.1 deg of a multiple of 5 deg read as radians (0.7854, 1.5708, 3.14) too."""
    v = abs(value)
    if v == 0 or v > 2 * math.pi + 0.01:
        return None
    step = math.pi / 36  # 5 deg in radians
    k = round(v / step)
    common = k >= 1 and abs(v / step - k) < 0.02 and (2 * v) % 1 != 0
    if not ((limit_like and v <= math.pi / 2 + 1e-9) or common):
        return None
    deg = math.degrees(value)
    return (f"{key} = {value:g} looks like radians ({value:g} rad = {deg:.4g} deg); "
            f"{key.rsplit('.', 1)[-1]} is in degrees")


# Keys in radians per second (no ``_deg`` suffix), and the yaw rate above which a value reads
# as degrees per second: 30 rad/s is 4.8 turns a second, beyond any wheeled robot's yaw rate,
# while 30 to 360 deg/s are everyday ones (180 typed for 3.14 rad/s).
RADIAN_RATE_KEYS = ("control.limits.omega", "control.mpc.limits.omega", "control.polar.w_max",
                    "scenario.omega")
DEGREE_LOOKING_RATE = 30.0  # rad/s


def degree_note(key: str, value: float) -> str | None:
    """Why a value of a rad/s key looks like degrees per second, or None (at least
    ``DEGREE_LOOKING_RATE`` in magnitude)."""
    if abs(value) < DEGREE_LOOKING_RATE or not math.isfinite(value):
        return None
    return (f"{key} = {value:g} looks like degrees per second ({value:g} deg/s = "
            f"{math.radians(value):.4g} rad/s; {value:g} rad/s would be "
            f"{value / (2 * math.pi):.3g} turns a second); {key.rsplit('.', 1)[-1]} is in rad/s")


class Table:
    """A TOML table being read; ``where`` is the file, ``prefix`` the dotted path to the table."""

    def __init__(self, data: dict[str, Any], where: str, prefix: str = "",
                 notes: list[str] | None = None) -> None:
        if not isinstance(data, dict):
            raise DesignError(where, prefix or "(top level)", "must be a table",
                              type(data).__name__)
        self.data = data
        self.where = where
        self.prefix = prefix
        self._read: set[str] = set()
        self._declared: set[str] = set()
        self.notes: list[str] = [] if notes is None else notes  # shared with sub-tables

    def declare(self, names: tuple[str, ...] | list[str]) -> Table:
        """Name every key this table may hold, before reading: a key present and declared is
        never offered as a misspelling of a missing one."""
        self._declared.update(names)
        return self

    def key(self, name: str) -> str:
        """The dotted key of ``name`` in this table, as TOML writes it (``a."b c"``)."""
        part = name if _BARE.match(name) else _quoted(name)
        return f"{self.prefix}.{part}" if self.prefix else part

    def error(self, name: str, rule: str, got: Any = None) -> DesignError:
        return DesignError(self.where, self.key(name), rule, got)

    def has(self, name: str) -> bool:
        return name in self.data

    def refuse(self, owners: dict[str, str]) -> None:
        """Reject keys that belong elsewhere, each with its reason: ``owners[key]`` says what
        the key is for (e.g. "is for the Ackermann car, not robot.kind = 'diffdrive'").
        Called before the required keys are read, so that the real cause is named instead of
        a missing key."""
        for name, reason in owners.items():
            if name in self.data:
                raise self.error(name, reason)

    def _get(self, name: str, default: Any) -> Any:
        self._read.add(name)
        if name in self.data:
            return self.data[name]
        if default is _MISSING:
            # a missing key is most often a misspelt one: name it
            others = [k for k in self.data
                      if k != name and k not in self._read and k not in self._declared]
            close = difflib.get_close_matches(name, others, n=1)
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
        if isinstance(value, int) and abs(value) > MAX_NUMBER:
            raise self.error(name, f"must be at most {MAX_NUMBER:g} in magnitude", value)
        value = float(value)
        if math.isnan(value) or (math.isinf(value) and not allow_inf):
            raise self.error(name, "must be a finite number", value)
        if math.isfinite(value) and abs(value) > MAX_NUMBER:
            raise self.error(name, f"must be at most {MAX_NUMBER:g} in magnitude"
                             + (" (or inf: no limit)" if allow_inf else ""), value)
        if positive and not value > 0:
            raise self.error(name, "must be > 0", value)
        if nonnegative and not value >= 0:
            raise self.error(name, "must be >= 0", value)
        if minimum is not None and value < minimum:
            raise self.error(name, f"must be >= {minimum:g}", value)
        if maximum is not None and value > maximum:
            raise self.error(name, f"must be <= {maximum:g}", value)
        if name.endswith(("_deg", "_deg_s")) and name in self.data:
            note = radian_note(self.key(name), value, positive)
            if note is not None:
                self.notes.append(f"{self.where}: {note}")
        if self.key(name) in RADIAN_RATE_KEYS and name in self.data:
            note = degree_note(self.key(name), value)
            if note is not None:
                self.notes.append(f"{self.where}: {note}")
        return value

    def integer(self, name: str, default: Any = _MISSING, *, minimum: int | None = None,
                maximum: int = MAX_INTEGER) -> int:
        value = self._get(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, "must be a whole number", value)
        if minimum is not None and value < minimum:
            raise self.error(name, f"must be >= {minimum}", value)
        if value > maximum:
            raise self.error(name, f"must be <= {maximum:,}", value)
        return value

    def string(self, name: str, default: Any = _MISSING,
               choices: tuple[str, ...] | None = None) -> str:
        value = self._get(name, default)
        if not isinstance(value, str):
            raise self.error(name, "must be a string", value)
        if choices is not None and value not in choices:
            options = ", ".join(repr(c) for c in choices)
            raise self.error(name, f"must be one of {options}", value)
        if len(value) > MAX_STRING:
            raise self.error(name, f"must be at most {MAX_STRING} characters", value)
        if not value.isprintable():
            raise self.error(name, "must be printable text (no control characters or line "
                             "breaks)", value)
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
              and all(abs(v) <= MAX_NUMBER and math.isfinite(v) for v in value))
        if not ok:
            raise self.error(name, "must be a point [x, y] of two finite numbers (m), each at "
                             f"most {MAX_NUMBER:g} in magnitude", value)
        return (float(value[0]), float(value[1]))

    def points(self, name: str) -> tuple[tuple[float, float], ...]:
        value = self._get(name, _MISSING)
        if not isinstance(value, list) or not value:
            raise self.error(name, "must be a non-empty list of points [[x, y], ...]", value)
        if len(value) > MAX_POINTS:
            raise self.error(name, f"must hold at most {MAX_POINTS:,} points",
                             f"{len(value):,} points")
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
        return Table(value, self.where, self.key(name), self.notes)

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
