"""Numbers as text and as JSON: the one home of the rules for non-finite values.

Three outputs, one rule each:
- text (tables of ``check``, ``compare``, ``sweep``): NaN and None read ``n/a`` (does not
  apply), infinities ``inf`` / ``-inf`` (``number_text``, ``metric_text``, ``format_pair``);
- strict JSON of the commands (``--json``): a non-finite float is ``null`` (``finite_or_none``,
  ``json_clean``); what the null stands for is said beside it (e.g. ``value_infinite``);
- the report's ``results.json``: the strings ``"Infinity"``, ``"-Infinity"`` and ``"NaN"``, so
  that nothing is lost (``json_strings``).
The ground floor of the package: it imports nothing of the toolbox.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def number_text(x: float | None, digits: int = 4) -> str:
    """``x`` with ``digits`` significant digits; ``n/a`` for NaN or None, ``inf`` / ``-inf``."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:.{digits}g}"


def metric_text(x: float | None) -> str:
    """A metric of a table: whole numbers (counts) without a decimal point, else 4 digits."""
    if x is not None and math.isfinite(x) and float(x).is_integer() and abs(x) < 1e9:
        return f"{int(x)}"
    return number_text(x, 4)


def format_pair(value: float, limit: float) -> tuple[str, str]:
    """Value and limit with enough digits that they read differently when they differ
    (19.9994 against 20 must not print as 20 >= 20)."""
    for digits in range(4, 13):
        a, b = number_text(value, digits), number_text(limit, digits)
        if a != b or value == limit:
            return a, b
    return number_text(value, 17), number_text(limit, 17)


def finite_or_none(x: float | None) -> float | None:
    """A float for strict JSON: None for non-finite values (and for None)."""
    return float(x) if x is not None and math.isfinite(x) else None


def json_clean(value: Any) -> Any:
    """Non-finite floats to None, numpy scalars to Python numbers, recursively."""
    if isinstance(value, dict):
        return {k: json_clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_clean(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def json_strings(value: Any) -> Any:
    """``value`` with non-finite floats as the strings "Infinity", "-Infinity", "NaN", numpy
    scalars made plain and anything else not JSON as its text, recursively."""
    if isinstance(value, dict):
        return {str(k): json_strings(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_strings(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        try:
            value = value.item()
        except (TypeError, ValueError):
            return str(value)
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)
