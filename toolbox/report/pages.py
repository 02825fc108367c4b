"""The HTML of a design page, section by section, from a ``ReportData``.

Each section is built on its own: a section whose inputs are missing, or whose drawing raises,
says "not available: <reason>" and the rest of the page is still written.
"""

from __future__ import annotations

import math
import traceback
from collections.abc import Callable
from typing import Any

import numpy as np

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


class SectionUnavailable(Exception):
    """A section cannot be shown; the message says why."""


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


def simulation_section(data: ReportData) -> str:
    from toolbox.report import figures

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
    body += embed(figures.path_figure(r), "path",
                  f"Path in the plane: {seen}{' and reference' if 'x_ref' in r else ''}.")
    body += embed(figures.speeds_figure(r), "speeds",
                  "Wheel speeds: true, measured (encoders) and reference; yaw rate below."
                  if odometry else "Speed: true and reference; yaw rate below.")
    body += embed(figures.commands_figure(r, data.design), "commands",
                  "Commands with their limits (dashed) and saturation flags.")
    if odometry:
        body += embed(figures.odometry_figure(r), "odometry",
                      f"Odometry error over time ({encoder} encoders).")
    else:
        body += not_available("odometry error: this robot has no odometry (its controllers "
                              "see the true pose and speed)")
    if "distance" in r and "x_odo" not in r:  # the car: tracking in place of the odometry
        body += embed(figures.tracking_figure(r), "tracking",
                      "Distance to the reference point and heading error.")
    return body


UNIT_SUFFIXES = (("_rad_s", "rad/s"), ("_m_s", "m/s"), ("_Nm", "N m"), ("_ms", "ms"),
                 ("_pct", "%"), ("_rad", "rad"), ("_deg", "deg"), ("_s", "s"), ("_m", "m"))


def unit_of(key: str) -> tuple[str, str]:
    """(name without its unit suffix, unit) of a metric named like ``final_position_error_m``;
    ("key", "") when the name carries no unit."""
    for suffix, unit in UNIT_SUFFIXES:
        if key.endswith(suffix):
            return key[: -len(suffix)], unit
    return key, ""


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


def _check_or_raise(data: ReportData):
    if data.check is not None:
        return data.check
    failure = data.failures.get("check")
    raise SectionUnavailable(failure.message if failure else "the design did not load")


MARGINS = (("gain_margin_db", "gain margin [dB]"), ("phase_margin_deg", "phase margin [deg]"),
           ("gain_crossover_rad_s", "gain crossover [rad/s]"),
           ("phase_crossover_rad_s", "phase crossover [rad/s]"),
           ("delay_margin_s", "delay margin [s]"),
           ("delay_margin_samples", "delay margin [samples]"),
           ("modulus_margin", "modulus margin (min |1 + L|)"), ("disk_margin", "disk margin α"),
           ("disk_gain_margin_db", "disk gain margin [dB]"),
           ("disk_phase_margin_deg", "disk phase margin [deg]"))
WORST_VIEW = " (worst loop-at-a-time view)"


def margin_value(margins: Any, key: str) -> Any:
    """A margin of a ``MarginSet`` as the check reads it (None where it does not apply)."""
    value = getattr(margins, key, None)
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) \
        else value


def margin_rows(analysis: Any) -> list[tuple[str, str, Any, Any]]:
    """(key, label, continuous, as implemented) of the margin table.

    For the 2x2 wheel loop, ``check`` gives the gain, phase, delay and modulus margins of the
    worst loop-at-a-time view and the multivariable disk margin (both wheels perturbed at
    once); the disk gain and phase margins are shown for both kinds of disk margin, each
    derived from its own α (``margins.disk_gain_phase``), and every row says which it is.
    """
    from toolbox.analysis.margins import disk_gain_phase

    cont, impl = analysis.continuous, analysis.implemented
    mimo = getattr(analysis, "loop_at_a_time_disk_margin", None) is not None
    rows = []
    for key, label in MARGINS:
        if mimo and key.startswith("disk_"):
            continue
        a, b = margin_value(cont, key), margin_value(impl, key)
        if a is None and b is None:
            continue
        # a crossover frequency is NaN where the curve never crosses: say so in words
        a, b = (("none" if isinstance(v, float) and math.isnan(v) and key.endswith("_rad_s")
                 else v) for v in (a, b))
        rows.append((key, label + (WORST_VIEW if mimo else ""), a, b))
    if mimo:
        alphas = {"multivariable, both wheels at once": (cont.disk_margin, impl.disk_margin),
                  "loop-at-a-time, worst wheel": analysis.loop_at_a_time_disk_margin}
        for (kind, (a, b)), suffix in zip(alphas.items(), ("", "_loop_at_a_time"), strict=True):
            ga, pa = disk_gain_phase(float(a))
            gb, pb = disk_gain_phase(float(b))
            rows += [(f"disk_margin{suffix}", f"disk margin α, {kind}", float(a), float(b)),
                     (f"disk_gain_margin_db{suffix}", f"disk gain margin [dB], {kind}", ga, gb),
                     (f"disk_phase_margin_deg{suffix}", f"disk phase margin [deg], {kind}",
                      pa, pb)]
    return rows


UNSTABLE = "unstable"  # in place of every margin of an unstable closed loop


def margin_cell(value: Any, key: str, stable: bool) -> str:
    """A margin's cell: ``unstable`` where the closed loop is (it has no margins; crossover
    frequencies, which are not margins, keep their value), else the value."""
    if not stable and not key.endswith("_rad_s"):
        return f'<td class="unstable">{UNSTABLE}</td>'
    return cell(value)


def margin_table(analysis: Any, loop_name: str) -> str:
    """Margins continuous versus as implemented (sampled, delayed), and the self-check."""
    cont, impl = analysis.continuous, analysis.implemented
    rows = [[cell("closed loop stable"), cell(bool(cont.stable)), cell(bool(impl.stable))]]
    for key, label, a, b in margin_rows(analysis):
        rows.append([f'<td data-key="{esc(key)}">{esc(label)}</td>',
                     margin_cell(a, key, bool(cont.stable)),
                     margin_cell(b, key, bool(impl.stable))])
    poles = [", ".join(f"{p:.6g}" for p in ms.unstable_poles) or "none" for ms in (cont, impl)]
    rows.append([cell("unstable closed-loop poles"), cell(poles[0]), cell(poles[1])])
    ok = bool(analysis.selfcheck_ok)
    checks = [getattr(analysis, "check_continuous", None),
              getattr(analysis, "check_implemented", None)]
    rows.append([cell("self-check (independent recomputation)"),
                 *(raw_cell(status_badge("pass" if c.ok else "fail")) if c is not None
                   else cell("") for c in checks)])
    body = table(("margin", "continuous", "as implemented"), rows,
                 css_id=f"margins-{loop_name}")
    if not ok:
        body += "<ul>" + "".join(f"<li class=\"fail\">{esc(f)}</li>"
                                 for f in analysis.selfcheck_failures()) + "</ul>"
    notes = [(basis, n) for basis, ms in (("continuous", cont), ("as implemented", impl))
             for n in (getattr(ms, "notes", ()) if ms.stable else
                       ("closed loop unstable: no margins (the poles above)",))]
    if notes:
        body += "<ul>" + "".join(f"<li><b>{esc(basis)}:</b> {esc(n)}</li>"
                                 for basis, n in dict.fromkeys(notes)) + "</ul>"
    return body


STEP_LOOPS = ("wheels", "speed")  # the loops whose speed step the simulator can repeat


def goals_for(design: Any, loop_name: str) -> dict | None:
    """The pole goal {"zeta", "wn"} a design states for a loop, if any (root-locus region)."""
    def first(obj: Any, names: tuple[str, ...]) -> Any:
        return next((getattr(obj, n) for n in names if getattr(obj, n, None) is not None), None)

    req = getattr(design, "requirements", None)
    for lr in getattr(req, "loops", ()) or ():
        if getattr(lr, "loop", None) == loop_name:
            zeta = first(lr, ("damping_min", "zeta", "zeta_min", "damping", "min_damping"))
            wn = first(lr, ("natural_frequency_min_rad_s", "wn", "wn_rad_s",
                            "natural_frequency_rad_s"))
            if zeta is not None and wn is not None:
                return {"zeta": float(zeta), "wn": float(wn)}
    return None


def loop_figures(name: str, loop: Any, design: Any, cache: Any = None) -> str:
    """Bode, root locus, Nyquist (and the step, for the speed loops) of one loop.

    Each figure on its own (one may fail); Bode, root locus and Nyquist depend on the loop
    only, so identical loops of different designs share them through ``cache``.
    """
    import importlib

    from toolbox.report.cache import fingerprint
    from toolbox.report.figures import embed_png, lighten, render

    try:
        plots = importlib.import_module("toolbox.analysis.plots")
    except ModuleNotFoundError as exc:
        return not_available(f"loop plots: {exc.name} is not part of this toolbox yet")
    goals = goals_for(design, name)
    goal_text = ("and the goal region" if goals else
                 "(no pole goal stated in the design, so no goal region)")
    mimo = getattr(loop, "channels", 1) != 1
    subject = ("its loop-at-a-time views (each wheel with the other closed)" if mimo
               else "the loop")
    unstable = unstable_sentence(plots, loop)
    figures = [
        ("bode", lambda: plots.bode_figure(loop),
         f"Bode plot of {subject}, continuous (solid) and as implemented (dashed), gain and "
         "phase margins marked" + (" where the closed loop is stable." if unstable else ".")
         + unstable),
        ("root_locus", lambda: plots.root_locus_figure(loop, goals=goals),
         "Root locus: open-loop poles x, zeros o, the design's closed-loop poles as filled "
         f"squares, damping and natural-frequency grid {goal_text}." + unstable),
        ("nyquist", lambda: plots.nyquist_figure(loop),
         f"Nyquist plot of {subject}, continuous (solid) and as implemented (dashed), with "
         "the critical point -1 and the unit circle." + unstable),
    ]
    parts = []
    for fig_name, draw, caption in figures:
        def make(draw=draw) -> tuple[bytes, list[str]]:
            with np.errstate(all="ignore"):
                return render(lighten(draw()))

        what = f"{fig_name}:{fingerprint(loop)}:{fingerprint(goals)}"
        parts.append(guarded(
            lambda make=make, what=what, n=f"{name}-{fig_name}", c=f"{name}: {caption}":
            _embed_cached(embed_png, cache, what, make, n, c), f"the {fig_name} plot"))
    if name in STEP_LOOPS:
        parts.append(guarded(lambda: step_part(plots, name, loop, design), "the step plot"))
    return "".join(parts)


def unstable_sentence(plots: Any, loop: Any) -> str:
    """" The closed loop is UNSTABLE (as implemented): it has no margins." or "" (a caption's
    last sentence; ``plots.unstable_bases`` decides, the test ``check`` uses)."""
    bases = plots.unstable_bases(loop)
    return (f" The closed loop is UNSTABLE ({' and '.join(bases)}): it has no margins."
            if bases else "")


def _embed_cached(embed_png, cache, what, make, name, caption) -> str:
    data, problems = cache.png(what, make) if cache is not None else make()
    return embed_png(data, name, caption, problems)


STEP_ROWS = (("amplitude", "step amplitude", "m/s"), ("rise_time_s", "rise time 10-90 %", "s"),
             ("settling_time_s", "settling time 2 %", "s"),
             ("overshoot_pct", "overshoot", "%"), ("peak", "peak", "m/s"),
             ("peak_time_s", "peak time", "s"))


def step_part(plots: Any, name: str, loop: Any, design: Any) -> str:
    """The step figure and its table: the characteristics the figure marks (linear prediction)
    beside those of the simulated run (true speed), per channel."""
    from toolbox.report.figures import embed

    with np.errstate(all="ignore"):
        channels = plots.step_data(loop, design)
    headers = ["characteristic", "unit"]
    for c in channels:
        headers += [f"{c.label}: linear prediction", f"{c.label}: simulated"]
    rows = []
    for key, label, unit in STEP_ROWS:
        row = [f'<td data-key="{esc(key)}">{esc(label)}</td>', cell(unit)]
        for c in channels:
            row += [cell(float(getattr(c.linear_info, key))),
                    cell(float(getattr(c.simulated_info, key)))]
        rows.append(row)
    with np.errstate(all="ignore"):
        fig = plots.step_figure(loop, design, channels=channels)
    body = embed(fig, f"{name}-step",
                 f"{name}: step response, linear prediction (dashed) over the simulated run "
                 "(true speed solid, measured thin); rise time, settling time and peak of the "
                 "prediction marked (the numbers of the table)." + unstable_sentence(plots, loop))
    return body + table(headers, rows, css_id=f"step-{name}")


SAME_RTOL = 1e-9  # far above rounding (1e-15), far below a pixel of any plot


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= SAME_RTOL * (1 + np.abs(b))))


def same_loop(p: Any, q: Any) -> bool:
    """Whether two loops draw the same Bode, root-locus and Nyquist plots (up to their names).

    Per basis: the same sample time and order, the same open-loop and closed-loop poles, and
    the same frequency response at 2n + 2 points. Two rational functions of order n that agree
    at more than 2n points are equal, and the poles fix the modes a realisation may hide, so the
    loci agree for every gain. Different realisations (state orderings) of one loop pass.
    """
    if getattr(p, "dt", None) != getattr(q, "dt", None) or \
            getattr(p, "channels", None) != getattr(q, "channels", None):
        return False
    for basis in ("continuous_ss", "implemented_ss"):
        a, b = getattr(p, basis, None), getattr(q, basis, None)
        if a is None or b is None or a.dt != b.dt or a.a.shape != b.a.shape \
                or a.c.shape != b.c.shape or a.b.shape != b.b.shape:
            return False
        n = a.a.shape[0]
        if not (_close(np.sort_complex(np.linalg.eigvals(a.a)),
                       np.sort_complex(np.linalg.eigvals(b.a)))
                and _close(np.sort_complex(a.closed_loop_poles(1.0)),
                           np.sort_complex(b.closed_loop_poles(1.0)))):
            return False
        top = math.pi / a.dt if a.is_discrete else 1e3
        omega = np.geomspace(1e-2, 0.9 * top, 2 * n + 2)
        if not _close(a.frequency_response(omega), b.frequency_response(omega)):
            return False
    return True


def _first_same(loops: dict, shown: list[str], name: str) -> str | None:
    """The first loop in ``shown`` that draws like ``name`` (see ``same_loop``), if any."""
    for other in shown:
        try:
            if same_loop(loops[other], loops[name]):
                return other
        except Exception:  # a loop we cannot compare is drawn on its own
            continue
    return None


def loops_section(data: ReportData, cache: Any = None) -> str:
    check = _check_or_raise(data)
    analyses = getattr(check, "loops", None) or {}
    if not analyses:
        raise SectionUnavailable("the check found no linear loop in this design")
    from toolbox.analysis.loops import design_loops

    loops = guarded_value(lambda: design_loops(data.design), "design_loops")
    parts = []
    shown: list[str] = []  # loops whose figures are on the page
    for name, analysis in analyses.items():
        parts.append(f'<details class="loop" open id="loop-{esc(name)}" data-loop="{esc(name)}">'
                     f"<summary><h3>loop {esc(name)}</h3></summary>")
        description = getattr(analysis, "description", "")
        if description:
            parts.append(f"<p>{esc(description)}</p>")
        parts.append(guarded(lambda a=analysis, n=name: margin_table(a, n), "the margin table"))
        if isinstance(loops, str):
            parts.append(loops)
        elif name in loops:
            same = _first_same(loops, shown, name)
            if same is not None:
                parts.append(f'<p class="na" data-same-as="{esc(same)}">figures: those of loop '
                             f"{esc(same)}: the same poles and frequency response (a symmetric "
                             "robot)</p>")
            else:
                shown.append(name)
                parts.append(loop_figures(name, loops[name], data.design, cache))
        parts.append("</details>")
    return "".join(parts)


NAN_MEANS = {"reach_time_s": "not reached"}  # what NaN means for a metric, where not "n/a"
LIMIT_METRICS = ("constraint_violations", "input_violations", "state_violations",
                 "max_input_violation", "max_state_violation")


def limit_text(design: Any) -> dict[str, str]:
    """What the MPC's limit metrics count, with the limited signals and their units."""
    try:
        from toolbox.mpc import check_mpc

        lim = check_mpc(design).limits
    except Exception:  # the table still shows the numbers
        return {}
    inputs = [f"torque |tau| <= {lim.torque:g} N m"]
    states = []
    if math.isfinite(lim.speed_max) or math.isfinite(lim.speed_min):
        states.append(f"speed v in [{lim.speed_min:g}, {lim.speed_max:g}] m/s")
    if design.kind == "diffdrive" and math.isfinite(lim.omega):
        states.append(f"yaw rate |omega| <= {lim.omega:g} rad/s")
    if design.kind == "ackermann":
        stop = design.robot.nominal.steering_limit if lim.steering is None else lim.steering
        inputs.append(f"steering <= {math.degrees(stop):.3g} deg")
        if math.isfinite(lim.steering_rate):
            inputs.append(f"steering rate <= {math.degrees(lim.steering_rate):.3g} deg/s")
    return {"input": "; ".join(inputs), "state": "; ".join(states) or "no state limits"}


def comparison_rows(design: Any, metrics: dict[str, dict[str, Any]]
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


def comparison_section(data: ReportData) -> str:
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
    figs = guarded_value(comp.figures, "comparison figures")
    if isinstance(figs, str):
        return body + figs
    from toolbox.report.figures import lighten

    captions = {"xy": "paths of both controllers over the reference",
                "time": "speed, yaw rate, commands and distance to the target, both "
                        "controllers (polar + PID blue, MPC orange)"}
    for fig_name, fig in figs.items():
        body += embed(lighten(fig), f"compare-{fig_name}",
                      f"PID versus MPC: {captions.get(fig_name, fig_name)}.")
    return body


def _comparison_extras(comp: Any) -> str:
    """Issue 11's hook: the limits of both controllers, the MPC's local margins and latency
    budget, and the flags (``Comparison.limits``, ``local_lines``, ``flags``)."""
    limits = getattr(comp, "limits", None)
    if not limits:
        return ""
    from toolbox.compare import local_lines

    body = table(("limit", "polar_pid", "mpc"),
                 ([cell(n), cell(v.get("polar_pid")), cell(v.get("mpc"))]
                  for n, v in limits.items()), css_id="comparison-limits")
    lines = [line.strip() for line in local_lines(comp.local)]
    lines += [f"flags {run}: {'; '.join(f) if f else 'none'}" for run, f in comp.flags.items()]
    return body + kv_table(((line.split(":")[0], ":".join(line.split(":")[1:]).strip())
                            for line in lines), css_id="comparison-local")


def requirements_section(data: ReportData) -> str:
    check = _check_or_raise(data)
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

    content = robustness_content(d)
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


BUILDERS: dict[str, Callable[[ReportData], str]] = {
    "overview": overview_section, "robot": robot_section, "controller": controller_section,
    "loops": loops_section, "simulation": simulation_section,
    "comparison": comparison_section, "requirements": requirements_section,
    "robustness": robustness_section, "provenance": provenance_section,
}


def design_page(data: ReportData, cache: Any = None) -> str:
    """The complete page of one design; ``cache`` (a ``FigureCache``) shares loop figures."""
    builders = {**BUILDERS, "loops": lambda d: loops_section(d, cache)}
    body = "".join(section(ident, title, guarded(lambda b=builders[ident]: b(data),
                                                 f"the {title.lower()} section"),
                           open_=ident not in ("robot", "provenance"))
                   for ident, title in SECTIONS)
    loops = list(getattr(data.check, "loops", None) or {})
    toc = contents((ident, title, [(f"loop-{n}", f"loop {n}") for n in loops]
                    if ident == "loops" else []) for ident, title in SECTIONS)
    subtitle = f"{data.path} · {data.status.upper()}"
    return page(f"Design report: {data.name}", subtitle, toc + body)
