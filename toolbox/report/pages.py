"""The HTML of a design page, section by section, from a ``ReportData``.

Each section is built on its own: a section whose inputs are missing, or whose drawing raises,
says "not available: <reason>" and the rest of the page is still written.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from toolbox.report.comparison_section import comparison_section
from toolbox.report.data import Failure, ReportData
from toolbox.report.figures import embed
from toolbox.report.html import (
    cell,
    contents,
    esc,
    kv_table,
    not_available,
    page,
    raw_cell,
    section,
    status_badge,
    table,
)
from toolbox.report.loop_section import UNSTABLE, loops_section
from toolbox.report.sections import (
    SectionUnavailable,
    check_or_raise,
    guarded,
    unit_of,
)

if TYPE_CHECKING:
    from toolbox.report.cache import FigureCache

DIFF_UNITS = {
    "mass": "kg", "body_radius": "m", "lin_friction": "N s/m", "ang_friction": "N m s/rad",
    "traction_radius_left": "m", "traction_radius_right": "m", "torque_arm": "m",
    "encoder_radius_left": "m", "encoder_radius_right": "m", "encoder_wheelbase": "m",
    "encoder_ticks": "1/rev", "iz": "kg m^2",
}


ACK_UNITS = {"mass": "kg", "lin_friction": "N s/m", "traction_radius": "m", "wheelbase": "m",
             "steering_limit_deg": "deg"}


SECTIONS = (("overview", "Overview"), ("robot", "Robot"), ("controller", "Controller and run"),
            ("loops", "Loops"), ("simulation", "Simulation"), ("comparison", "PID versus MPC"),
            ("requirements", "Requirements"), ("robustness", "Robustness"),
            ("provenance", "Provenance"))


def robot_rows(robot: Any) -> list[tuple[str, str, float, float]]:
    """(parameter, unit, nominal, true) in SI, angles in degrees (the page's edge)."""
    rows = []
    if robot.kind == "diffdrive":
        for name, unit in DIFF_UNITS.items():
            rows.append((name, unit, getattr(robot.nominal, name), getattr(robot.true, name)))
    else:
        for name, unit in ACK_UNITS.items():
            if name == "steering_limit_deg":
                rows.append((name, unit, math.degrees(robot.nominal.steering_limit),
                             math.degrees(robot.true.steering_limit)))
            else:
                rows.append((name, unit, getattr(robot.nominal, name),
                             getattr(robot.true, name)))
    return rows


# ---- sections ----------------------------------------------------------------------------


def overview_section(data: ReportData) -> str:
    items: list[tuple[str, object]] = [("design file", str(data.path))]
    d = data.design
    if d is not None:
        items += [("name", d.name), ("description", d.description), ("robot", d.kind),
                  ("mode", d.mode)]
    body = f"<p>Status: {status_badge(data.status)} — {esc(data.status_reason)}</p>"
    body += kv_table(items, css_id="overview-table")
    for stage in ("load", "simulate", "check", "compare"):
        failure = data.failures.get(stage)
        if failure is not None and not failure.unavailable:
            body += failure_box(failure)
    return body


def failure_box(failure: Failure) -> str:
    body = (f'<div class="failure" data-stage="{esc(failure.stage)}"><b>{esc(failure.stage)} '
            f"failed:</b> {esc(failure.message)}")
    if failure.detail:
        body += f"<details><summary>traceback</summary><pre>{esc(failure.detail)}</pre></details>"
    return body + "</div>"


def robot_section(data: ReportData) -> str:
    if data.design is None:
        raise SectionUnavailable("the design did not load")
    rows = robot_rows(data.design.robot)
    differs = ["differs" if n != t else "" for _, _, n, t in rows]
    body = ("<p>The plant is simulated with the <b>true</b> parameters; odometry and the "
            "controllers use the <b>nominal</b> ones. Rows where they differ are highlighted.</p>")
    body += table(("parameter", "unit", "nominal", "true"),
                  ([cell(name), cell(unit), cell(n), cell(t)] for name, unit, n, t in rows),
                  css_id="robot-table", row_classes=differs)
    return body


def controller_section(data: ReportData) -> str:
    d = data.design
    if d is None:
        raise SectionUnavailable("the design did not load")
    parts = []
    for label, gains in (("wheel PID (per wheel)", d.wheel_pid), ("speed PID", d.speed_pid)):
        if gains is not None:
            parts.append(f"<h3>{esc(label)}</h3>" + kv_table([
                ("kp", gains.kp), ("ki [1/s]", gains.ki), ("kd [s]", gains.kd),
                ("torque limit [N m]", gains.limit), ("anti-windup", gains.antiwindup)]))
    if d.polar is not None:
        p = d.polar
        steering = d.kind == "ackermann"
        parts.append("<h3>polar controller</h3>" + kv_table([
            ("kp_lin [1/s]", p.kp_lin), ("v_max [m/s]", p.v_max),
            ("kp_ang [rad/rad]" if steering else "kp_ang [1/s]", p.kp_ang),
            ("steering_max [deg]" if steering else "w_max [rad/s]",
             math.degrees(p.w_max) if steering else p.w_max),
            ("variant", p.variant), ("hysteresis [deg]", math.degrees(p.hysteresis))]))
    s = d.simulation
    encoder = d.encoder if d.kind == "diffdrive" else "none (the car's loops use the true state)"
    parts.append("<h3>simulation</h3>" + kv_table([
        ("dt [s]", s.dt), ("duration [s]", s.duration), ("integrator", s.integrator),
        ("RK4 substeps", s.substeps), ("encoder mode", encoder),
        ("start x [m]", s.start[0]), ("start y [m]", s.start[1]),
        ("start heading [deg]", math.degrees(s.start[2])),
        ("scenario", type(d.reference).__name__)], css_id="run-table"))
    return "".join(parts)


def simulation_section(data: ReportData, cache: FigureCache | None = None) -> str:
    """The run: its summary and figures (``cache``: PNGs shared with earlier runs of the same
    numbers, keyed by the design and every logged value)."""
    from toolbox.report import figures
    from toolbox.report.cache import fingerprint

    if "simulate" in data.failures:
        return failure_box(data.failures["simulate"])
    r = data.result
    if r is None:
        raise SectionUnavailable("the design did not load")
    encoder = r.meta.get("encoder", "")
    body = (f"<p>Run: {esc(r.status.message)} ({esc(r.status.reason)}); integrator "
            f"<b>{esc(r.meta.get('integrator', ''))}</b>; encoder mode <b data-encoder>"
            f"{esc(encoder)}</b>.</p>")
    body += table(("quantity", "value", "unit"),
                  ([cell(key), cell(value), cell(unit)] for key, value, unit in
                   summary_rows(r.summary())), css_id="simulation-summary")
    odometry = "x_odo" in r
    seen = "true path, odometry estimate" if odometry else "true path"
    run = f"{fingerprint(data.design)}:{fingerprint(r.data)}:{fingerprint(list(r.names))}"

    def cached(name: str, draw, caption: str) -> str:
        return figures.embed_cached(cache, f"simulation-{name}:{run}", draw, name, caption)

    body += cached("path", lambda: figures.path_figure(r),
                   f"Path in the plane: {seen}{' and reference' if 'x_ref' in r else ''}.")
    body += cached("speeds", lambda: figures.speeds_figure(r),
                   "Wheel speeds: true, measured (encoders) and reference; yaw rate below."
                   if odometry else "Speed: true and reference; yaw rate below.")
    body += cached("commands", lambda: figures.commands_figure(r, data.design),
                   "Commands with their limits (dashed) and saturation flags.")
    if odometry:
        body += cached("odometry", lambda: figures.odometry_figure(r),
                       f"Odometry error over time ({encoder} encoders).")
    else:
        body += not_available("odometry error: this robot has no odometry (its controllers "
                              "see the true pose and speed)")
    if "distance" in r and "x_odo" not in r:  # the car: tracking in place of the odometry
        body += cached("tracking", lambda: figures.tracking_figure(r),
                       "Distance to the reference point and heading error.")
    return body


SUMMARY_UNITS = {"peak_abs_tau_left": "N m", "peak_abs_tau_right": "N m", "peak_abs_tau": "N m",
                 "peak_abs_steering": "rad"}


def summary_rows(summary: dict) -> list[tuple[str, object, str]]:
    """(key, value, unit) of a run's summary; angles in degrees (the page's edge), their keys
    renamed ``..._deg``."""
    rows = []
    for key, value in summary.items():
        name, unit = unit_of(key)
        unit = SUMMARY_UNITS.get(key, unit)
        if unit == "rad" and isinstance(value, float):
            rows.append((f"{name if name != key else key}_deg", math.degrees(value), "deg"))
        else:
            rows.append((key, value, unit))
    return rows


def requirements_section(data: ReportData) -> str:
    check = check_or_raise(data)
    reqs = list(getattr(check, "requirements", None) or [])
    rows = []
    for r in reqs:
        sense = {"min": "≥", "max": "≤"}.get(getattr(r, "sense", ""), "")
        value = f'<td class="unstable">{UNSTABLE}</td>' if getattr(r, "unstable", False) \
            else cell(float(r.value))  # a margin of an unstable closed loop: none
        rows.append([cell(r.name), value, cell(sense), cell(float(r.limit)),
                     cell(getattr(r, "unit", "")),
                     raw_cell(status_badge("pass" if bool(r.passed) else "fail")),
                     cell(getattr(r, "detail", ""))])
    overall = status_badge("pass" if bool(check.passed) else "fail")
    return (f"<p>Overall: {overall}. These are the numbers <code>toolbox check</code> gives "
            "(the same function, <code>check_design</code>).</p>"
            + table(("requirement", "value", "", "limit", "unit", "result", "detail"), rows,
                    css_id="requirements-table",
                    row_classes=["" if bool(r.passed) else "failed" for r in reqs]))


def robustness_section(data: ReportData) -> str:
    """The sweep over [uncertainty] (content from ``toolbox.robust.report``)."""
    d = data.design
    if d is None:
        raise SectionUnavailable("the design did not load")
    if getattr(d, "uncertainty", None) is None:
        return "<p>This design has no [uncertainty] section: nothing to sweep.</p>"
    from toolbox.report.figures import lighten
    from toolbox.robust.report import robustness_content

    if data.sweep is None:
        failure = data.failures.get("robustness")
        raise SectionUnavailable(failure.message if failure else "no sweep")
    content = robustness_content(data.sweep)
    body = f"<p>{esc(content.summary)}</p>"
    for ident, (headers, rows) in (("yield", content.yields), ("worst", content.worst),
                                   ("sensitivity", content.sensitivity)):
        body += table(headers, ([cell(v) for v in row] for row in rows),
                      css_id=f"robust-{ident}-table")
    for name, fig in content.figures.items():
        body += embed(lighten(fig), f"robust-{name}", f"Robustness: {name}.")
    return body


def provenance_section(data: ReportData) -> str:
    p = data.provenance
    items = [(k, v) for k, v in p.items() if k != "packages"]
    items += [(f"package {k}", v) for k, v in p["packages"].items()]
    items.append(("report input key", data.key))
    items += [(f"time {k} [s]", round(v, 3)) for k, v in data.seconds.items()]
    return kv_table(items, css_id="provenance-table")


# ---- assembly ----------------------------------------------------------------------------


BUILDERS: dict[str, Callable[[ReportData], str]] = {
    "overview": overview_section, "robot": robot_section, "controller": controller_section,
    "loops": loops_section, "simulation": simulation_section,
    "comparison": comparison_section, "requirements": requirements_section,
    "robustness": robustness_section, "provenance": provenance_section,
}


def design_page(data: ReportData, cache: Any = None) -> str:
    """The complete page of one design; ``cache`` (a ``FigureCache``) shares loop figures."""
    builders = {**BUILDERS, "loops": lambda d: loops_section(d, cache),
                "simulation": lambda d: simulation_section(d, cache),
                "comparison": lambda d: comparison_section(d, cache)}
    body = "".join(section(ident, title, guarded(lambda b=builders[ident]: b(data),
                                                 f"the {title.lower()} section"),
                           open_=ident not in ("robot", "provenance"))
                   for ident, title in SECTIONS)
    loops = list(getattr(data.check, "loops", None) or {})
    toc = contents((ident, title, [(f"loop-{n}", f"loop {n}") for n in loops]
                    if ident == "loops" else []) for ident, title in SECTIONS)
    subtitle = f"{data.path} · {data.status.upper()}"
    return page(f"Design report: {data.name}", subtitle, toc + body)
