"""The PID-versus-MPC section of a design page, drawn from the ``Comparison`` as data."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from toolbox.report.data import ReportData
from toolbox.report.html import cell, esc, kv_table, table
from toolbox.report.sections import SectionUnavailable, guarded_value, unit_of

if TYPE_CHECKING:
    from toolbox.design.schema import Design
    from toolbox.report.cache import FigureCache

NAN_MEANS = {"reach_time_s": "not reached"}  # what NaN means for a metric, where not "n/a"


LIMIT_METRICS = ("constraint_violations", "input_violations", "state_violations",
                 "max_input_violation", "max_state_violation")


def limit_text(design: Design) -> dict[str, str]:
    """What the MPC's limit metrics count, with the limited signals and their units."""
    try:
        from toolbox.design.bindings import mpc_limits
        from toolbox.mpc import check_mpc

        check_mpc(design)
        lim = mpc_limits(design)
    except Exception:  # the table still shows the numbers
        return {}
    inputs = [f"torque |tau| <= {lim.torque:g} N m"]
    states = []
    if math.isfinite(lim.speed_max) or math.isfinite(lim.speed_min):
        states.append(f"speed v in [{lim.speed_min:g}, {lim.speed_max:g}] m/s")
    if design.kind == "diffdrive" and math.isfinite(lim.omega):
        states.append(f"yaw rate |omega| <= {lim.omega:g} rad/s")
    if design.kind == "ackermann":
        inputs.append(f"steering <= {math.degrees(lim.steering):.3g} deg")
        if math.isfinite(lim.steering_rate):
            inputs.append(f"steering rate <= {math.degrees(lim.steering_rate):.3g} deg/s")
    return {"input": "; ".join(inputs), "state": "; ".join(states) or "no state limits"}


def comparison_rows(design: Design, metrics: dict[str, dict[str, Any]]
                    ) -> list[tuple[str, str, str, list[Any]]]:
    """(key, label, unit, value per controller) of the comparison table, generic over the
    metrics ``compare`` gives: units from the name's suffix, angles in degrees, metrics that do
    not apply left out (odometry metrics of a robot without odometry; NaN for every
    controller), and the MPC's limit metrics not charged to the polar+PID loop (None)."""
    controllers = list(metrics)
    names = list(dict.fromkeys(k for c in controllers for k in metrics[c]))
    limits = limit_text(design) if any(n in LIMIT_METRICS for n in names) else {}
    rows = []
    for key in names:
        if "odometry" in key and design.kind != "diffdrive":
            continue
        values = [metrics[c].get(key) for c in controllers]
        floats = [v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
        if floats and all(math.isnan(float(v)) for v in floats) and len(floats) == len(values):
            continue
        name, unit = unit_of(key)
        if unit == "rad":
            values = [math.degrees(v) if isinstance(v, (int, float)) else v for v in values]
            unit, name = "deg", name
        label = name.replace("_", " ")
        if key in LIMIT_METRICS:
            which = "input" if "input" in key else "state" if "state" in key else "all"
            what = (limits.get(which) if which != "all" else
                    "; ".join(v for v in limits.values()))
            if key.startswith("max_"):
                unit = "unit of the limit"
            else:
                unit = "control steps"
            label += f" (MPC limits: {what})" if what else " (the MPC's limits)"
            values = [v if c == "mpc" else None for c, v in zip(controllers, values, strict=True)]
        rows.append((key, label, unit, values))
    return rows


def comparison_section(data: ReportData, cache: FigureCache | None = None) -> str:
    d = data.design
    if d is None:
        raise SectionUnavailable("the design did not load")
    if getattr(d, "mpc", None) is None:
        return "<p>This design has no MPC ([control.mpc] absent): nothing to compare.</p>"
    comp = data.comparison
    if comp is None:
        failure = data.failures.get("compare")
        raise SectionUnavailable(failure.message if failure else "no comparison")
    metrics = getattr(comp, "metrics", {}) or {}
    controllers = list(metrics)

    def value_cell(key: str, value: Any) -> str:
        if isinstance(value, float) and math.isnan(value) and key in NAN_MEANS:
            return f'<td class="num" data-value="nan">{esc(NAN_MEANS[key])}</td>'
        return cell(value)

    rows = [[f'<td data-key="{esc(key)}">{esc(label)}</td>', cell(unit),
             *(value_cell(key, v) for v in values)]
            for key, label, unit, values in comparison_rows(d, metrics)]
    body = ("<p>Both controllers run on the same simulator, plant, encoders and limits of the "
            "robot; n/a: the metric does not apply to that controller (the violation counts "
            "judge the MPC against its declared limits only).</p>")
    body += table(("metric", "unit", *controllers), rows, css_id="comparison-table")
    notes = getattr(comp, "notes", ())
    if notes:
        body += "<ul>" + "".join(f"<li>{esc(n)}</li>" for n in notes) + "</ul>"
    body += _comparison_extras(comp)
    from toolbox.report.cache import fingerprint
    from toolbox.report.figures import embed_cached, lighten
    from toolbox.workflows.compare_figures import time_figure, xy_figure

    runs = ":".join(f"{fingerprint(r.data)}:{fingerprint(list(r.names))}"
                    for r in comp.results.values())
    what = f"{fingerprint(d)}:{comp.tolerance!r}:{runs}"
    captions = {"xy": "paths of both controllers over the reference",
                "time": "speed, yaw rate, commands and distance to the target, both "
                        "controllers (polar + PID blue, MPC orange)"}
    for fig_name, draw in (("xy", xy_figure), ("time", time_figure)):
        body += guarded_value(lambda n=fig_name, f=draw: embed_cached(
            cache, f"compare-{n}:{what}", lambda: lighten(f(comp)), f"compare-{n}",
            f"PID versus MPC: {captions[n]}."), "comparison figures")
    return body


def _comparison_extras(comp: Any) -> str:
    """The limits of both controllers, the MPC's local margins and latency budget, and the
    flags (``Comparison.limits``, ``local_rows``, ``flags``), as data."""
    limits = getattr(comp, "limits", None)
    if not limits:
        return ""
    from toolbox.workflows.compare import local_rows

    body = table(("limit", "polar_pid", "mpc"),
                 ([cell(n), cell(v.get("polar_pid")), cell(v.get("mpc"))]
                  for n, v in limits.items()), css_id="comparison-limits")
    rows = local_rows(comp.local)
    rows += [(f"flags {run}", "; ".join(f) if f else "none") for run, f in comp.flags.items()]
    return body + kv_table(rows, css_id="comparison-local")
