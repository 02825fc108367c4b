"""The loops section of a design page: per loop its margin table, Bode, root locus and Nyquist
figures and the step figure with its table, drawn from the check's loops and analyses."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from toolbox.report.data import ReportData
from toolbox.report.figures import embed
from toolbox.report.html import cell, esc, not_available, raw_cell, status_badge, table
from toolbox.report.sections import SectionUnavailable, check_or_raise, guarded

if TYPE_CHECKING:
    from toolbox.design.schema import Design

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


def goals_for(design: Design, loop_name: str) -> dict | None:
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


def loop_figures(name: str, loop: Any, design: Design, cache: Any = None) -> str:
    """Bode, root locus, Nyquist (and the step, for the speed loops) of one loop.

    Each figure on its own (one may fail); Bode, root locus and Nyquist depend on the loop
    only, so identical loops of different designs share them through ``cache``.
    """
    import importlib

    from toolbox.report.cache import fingerprint
    from toolbox.report.figures import embed_cached, lighten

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
        what = f"{fig_name}:{fingerprint(loop)}:{fingerprint(goals)}"
        parts.append(guarded(
            lambda draw=draw, what=what, n=f"{name}-{fig_name}", c=f"{name}: {caption}":
            embed_cached(cache, what, lambda: lighten(draw()), n, c), f"the {fig_name} plot"))
    if name in STEP_LOOPS:
        parts.append(guarded(lambda: step_part(plots, name, loop, design), "the step plot"))
    return "".join(parts)


def unstable_sentence(plots: Any, loop: Any) -> str:
    """" The closed loop is UNSTABLE (as implemented): it has no margins." or "" (a caption's
    last sentence; ``plots.unstable_bases`` decides, the test ``check`` uses)."""
    bases = plots.unstable_bases(loop)
    return (f" The closed loop is UNSTABLE ({' and '.join(bases)}): it has no margins."
            if bases else "")


STEP_ROWS = (("amplitude", "step amplitude", "m/s"), ("rise_time_s", "rise time 10-90 %", "s"),
             ("settling_time_s", "settling time 2 %", "s"),
             ("overshoot_pct", "overshoot", "%"), ("peak", "peak", "m/s"),
             ("peak_time_s", "peak time", "s"))


def step_part(plots: Any, name: str, loop: Any, design: Design) -> str:
    """The step figure and its table: the characteristics the figure marks (linear prediction)
    beside those of the simulated run (true speed), per channel."""

    from toolbox.analysis.step_figure import step_data, step_figure

    with np.errstate(all="ignore"):
        channels = step_data(loop, design)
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
        fig = step_figure(loop, design, channels=channels)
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
    check = check_or_raise(data)
    analyses = check.loops or {}
    if not analyses:
        raise SectionUnavailable("the check found no linear loop in this design")
    loops = check.systems or {}  # the loops the check analysed, built once
    parts = []
    shown: list[str] = []  # loops whose figures are on the page
    for name, analysis in analyses.items():
        parts.append(f'<details class="loop" open id="loop-{esc(name)}" data-loop="{esc(name)}">'
                     f"<summary><h3>loop {esc(name)}</h3></summary>")
        description = getattr(analysis, "description", "")
        if description:
            parts.append(f"<p>{esc(description)}</p>")
        parts.append(guarded(lambda a=analysis, n=name: margin_table(a, n), "the margin table"))
        if name in loops:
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
