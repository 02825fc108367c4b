"""What every section of a design page shares: how a section says it cannot be shown, and
the guard that turns a section's failure into "not available" instead of a broken page."""

from __future__ import annotations

import traceback
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from toolbox.report.html import esc, not_available

if TYPE_CHECKING:
    from toolbox.report.data import ReportData
    from toolbox.workflows.check import DesignCheck


class SectionUnavailable(Exception):
    """A section cannot be shown; the message says why."""


def guarded_value(make: Callable[[], Any], what: str) -> Any:
    try:
        return make()
    except SectionUnavailable as exc:
        return not_available(str(exc))
    except Exception as exc:
        detail = esc("".join(traceback.format_exception(exc)))
        return (not_available(f"{what} raised {type(exc).__name__}: {exc}")
                + f"<details><summary>traceback</summary><pre>{detail}</pre></details>")


def guarded(make: Callable[[], str], what: str) -> str:
    value = guarded_value(make, what)
    return value if isinstance(value, str) else str(value)


def check_or_raise(data: ReportData) -> DesignCheck:
    if data.check is not None:
        return data.check
    failure = data.failures.get("check")
    raise SectionUnavailable(failure.message if failure else "the design did not load")


UNIT_SUFFIXES = (("_rad_s", "rad/s"), ("_m_s", "m/s"), ("_Nm", "N m"), ("_ms", "ms"),
                 ("_pct", "%"), ("_rad", "rad"), ("_deg", "deg"), ("_s", "s"), ("_m", "m"))


def unit_of(key: str) -> tuple[str, str]:
    """(name without its unit suffix, unit) of a metric named like ``final_position_error_m``;
    ("key", "") when the name carries no unit."""
    for suffix, unit in UNIT_SUFFIXES:
        if key.endswith(suffix):
            return key[: -len(suffix)], unit
    return key, ""
