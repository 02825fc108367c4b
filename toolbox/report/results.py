"""``results.json``: the numbers of a page, machine-readable (strict JSON).

Non-finite floats, which strict JSON cannot hold, are written as the strings "Infinity",
"-Infinity" and "NaN" (e.g. an infinite gain margin).
"""

from __future__ import annotations

import json
import math
from typing import Any

from toolbox.formatting import json_strings
from toolbox.report.cache import FORMAT, PAGE_NAME
from toolbox.report.data import ReportData
from toolbox.report.pages import robot_rows


def _json_of(obj: Any) -> Any:
    if obj is None:
        return None
    out = obj.to_json()
    return json.loads(out) if isinstance(out, str) else out


def results_dict(data: ReportData) -> dict[str, Any]:
    out: dict[str, Any] = {
        "format": FORMAT,
        "input_key": data.key,
        "name": data.name,
        "slug": data.slug,
        "design_file": str(data.path),
        "page": PAGE_NAME,
        "status": data.status,
        "status_reason": data.status_reason,
        "kind": data.design.kind if data.design is not None else None,
        "description": data.design.description if data.design is not None else "",
        "warnings": list(getattr(data.design, "warnings", ())),
        "provenance": data.provenance,
    }
    if data.design is not None:
        rows = robot_rows(data.design.robot)
        out["robot"] = {
            "units": {n: u for n, u, _, _ in rows},
            "nominal": {n: v for n, _, v, _ in rows},
            "true": {n: v for n, _, _, v in rows},
        }
    if data.result is not None:
        r = data.result
        out["simulation"] = {"status": r.status.reason, "message": r.status.message,
                             "meta": r.meta, "summary": r.summary()}
    for name, obj in (("check", data.check), ("comparison", data.comparison)):
        try:
            out[name] = _json_of(obj)
        except Exception as exc:
            out[name] = None
            out.setdefault("json_errors", {})[name] = f"{type(exc).__name__}: {exc}"
    out["headline"] = headline(data)
    out["failures"] = {stage: f.to_json() for stage, f in data.failures.items()}
    out["seconds"] = data.seconds
    return json_strings(out)


def worst_margin(check: Any) -> str:
    """The smallest phase and gain margins over every loop, as implemented, with their loops
    (an unstable loop says so instead)."""
    loops = getattr(check, "loops", None) or {}
    if not loops:
        return ""
    unstable = [n for n, la in loops.items() if not la.implemented.stable]
    if unstable:
        return "UNSTABLE: loop " + ", ".join(unstable)
    pm = min(loops.items(), key=lambda kv: abs(kv[1].implemented.phase_margin_deg))
    gm = min(loops.items(), key=lambda kv: abs(math.log(kv[1].implemented.gain_margin))
             if kv[1].implemented.gain_margin > 0 else math.inf)
    parts = []
    if math.isfinite(pm[1].implemented.phase_margin_deg):
        parts.append(f"PM {pm[1].implemented.phase_margin_deg:.1f} deg ({pm[0]})")
    g = gm[1].implemented.gain_margin_db
    parts.append(f"GM {g:.1f} dB ({gm[0]})" if math.isfinite(g) else "GM ∞")
    return ", ".join(parts)


def final_error(data: ReportData) -> str:
    """The error at the end of the run: distance to the target (position scenarios) or the
    largest speed error (speed scenarios)."""
    r, d = data.result, data.design
    if r is None or d is None:
        return ""
    if "x_ref" in r:
        return f"{r.summary()['final_distance_to_ref_m']:.3g} m to the target"
    try:
        from toolbox.analysis.step_metrics import speed_channels
    except ImportError:
        return ""
    parts = []
    for sig, ref in speed_channels(d):
        if sig in r and ref in r:
            parts.append((abs(r.final(sig) - r.final(ref)), r.units.get(sig, "")))
    if not parts:
        return ""
    worst = max(parts)
    return f"{worst[0]:.3g} {worst[1]} speed error"


def headline(data: ReportData) -> dict[str, str]:
    """What the index shows of a design: worst margin and final error, as text."""
    out = {}
    for key, make in (("worst_margin", lambda: worst_margin(data.check)),
                      ("final_error", lambda: final_error(data))):
        try:
            out[key] = make()
        except Exception as exc:  # the index still lists the design
            out[key] = f"not available ({type(exc).__name__})"
    return out


def results_text(data: ReportData) -> str:
    return json.dumps(results_dict(data), indent=1, allow_nan=False) + "\n"
