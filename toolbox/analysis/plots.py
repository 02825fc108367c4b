"""Figures of a loop: Bode, root locus (s- and z-plane), Nyquist; the step response (linear
prediction over the simulated run) is ``analysis/step_figure.py``. Each returns a
``matplotlib.figure.Figure`` (no pyplot state), laid out once by ``figures.finish``.

Conventions a control engineer expects, and the tests check:
- Bode: margin markers on every plot (gain margin: a square and a bar from |L| to 0 dB at the
  phase crossover; phase margin: a circle and a bar from -180 deg at the gain crossover), their
  values in the legend; the 2x2 wheel loop as its loop-at-a-time views (each wheel with the
  other loop closed), which are where its margins come from; the phase unwrapped, on the branch
  where the phase margin reads against -180 deg, and stopped short of Nyquist;
- root locus: continuous branches; x open-loop poles, o zeros (the PI zero too), filled squares
  the closed-loop poles of the design (k = 1); the damping / natural-frequency grid always;
  s-plane axes in rad/s; the view framed on the dominant poles, with a second panel for the
  rest when they are far apart; a near-z = 1 panel where fast sampling packs the slow poles;
- step: spans a few settling times; rise time (10-90 %), settling time (2 %) and overshoot
  drawn from ``step_info``, the numbers the report's table shows; the step amplitude stated;
- an unstable closed loop has no margins: every title says "closed loop UNSTABLE" and on which
  basis (``unstable_note``), and the Bode plot marks no margin for that basis, its legend says
  why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from toolbox.analysis.loops import Loop, StateSpaceData
from toolbox.analysis.margins import (
    MarginSet,
    _response_matrix,
    frequency_grid,
    margins,
    on_axis,
)
from toolbox.figures import finish, legend, new_figure

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


BASES = (("continuous", "continuous_ss", "-"), ("implemented", "implemented_ss", "--"))
VIEW_COLOURS = ("C0", "C3")  # one colour per single-loop view (the left and right wheel)
BASIS_COLOURS = {"continuous": "C0", "implemented": "C1"}


# ---- frequency grid (the one place; the margins module owns the grid itself) -----------------
def bode_grid(ss: StateSpaceData, m: MarginSet | None = None, top: float = 0.0
              ) -> np.ndarray:
    """Frequencies [rad/s] for a Bode or Nyquist plot of ``ss``: the margins' grid (every corner,
    decades beyond), widened to hold every crossover of ``m`` and ``top`` (e.g. the implemented
    loop's Nyquist frequency, for the continuous curve beside it); discrete: up to pi/dt exactly."""
    w = frequency_grid(ss, per_decade=200)
    found = [top] if top > 0 else []
    if m is not None:
        found += [x for x in (*m.gain_crossovers, *m.phase_crossovers,
                              m.gain_crossover_rad_s, m.phase_crossover_rad_s)
                  if isinstance(x, float) and math.isfinite(x) and x > 0]
    if found:
        lo, hi = min(w[0], min(found) / 10), max(w[-1], max(found) * (1 if ss.is_discrete else 3))
        w = np.geomspace(lo, hi, max(len(w), int(200 * math.log10(hi / lo))))
    if ss.is_discrete:
        w = on_axis(w, ss.dt)  # the one grid rule: up to and with z = -1
    return w


def single_views(loop: Loop) -> list[tuple[str, StateSpaceData, StateSpaceData]]:
    """(label, continuous, implemented) single-loop views: the loop itself, or for the 2x2 loop
    each wheel with the other loop closed (one view when both draw the same)."""
    if loop.channels == 1:
        return [("", loop.continuous_ss, loop.implemented_ss)]
    views = [("left wheel", loop.continuous_ss.close_channel(0, 1),
              loop.implemented_ss.close_channel(0, 1)),
             ("right wheel", loop.continuous_ss.close_channel(1, 0),
              loop.implemented_ss.close_channel(1, 0))]
    (_, c0, i0), (_, c1, i1) = views
    same = True
    for a, b in ((c0, c1), (i0, i1)):
        w = bode_grid(a)[::25]
        ra, rb = _response_matrix(a, w)[:, 0, 0], _response_matrix(b, w)[:, 0, 0]
        same = same and bool(np.all(np.abs(ra - rb) <= 1e-9 * (1 + np.abs(rb))))
    if same:
        return [("each wheel", c0, i0)]
    return views


def unstable_bases(loop: Loop) -> tuple[str, ...]:
    """The bases ("continuous", "as implemented") on which ``loop``'s closed loop (unity
    feedback, every channel closed) is unstable: the test of ``margins`` (``stable``)."""
    from toolbox.analysis.stability import unstable_of

    return tuple(label for label, ss in (("continuous", loop.continuous_ss),
                                         ("as implemented", loop.implemented_ss))
                 if unstable_of(ss.closed_loop_a(), ss.is_discrete).size)


def unstable_note(loop: Loop) -> str:
    """"closed loop UNSTABLE (as implemented)" and the like, or "" for a stable loop."""
    bases = unstable_bases(loop)
    return f"closed loop UNSTABLE ({' and '.join(bases)})" if bases else ""


def _phase_branch(phase_deg: np.ndarray, w: np.ndarray, m: MarginSet) -> np.ndarray:
    """Shift an unwrapped phase by whole turns so that the phase margin reads against -180."""
    if math.isfinite(m.gain_crossover_rad_s) and math.isfinite(m.phase_margin_deg):
        at = float(np.interp(math.log(m.gain_crossover_rad_s), np.log(w), phase_deg))
        turns = round((at - (m.phase_margin_deg - 180.0)) / 360.0)
    else:
        turns = math.floor((phase_deg[0] + 180.0) / 360.0) if phase_deg.size else 0
    return phase_deg - 360.0 * turns


def bode_figure(loop: Loop, fig: Figure | None = None) -> Figure:
    """|L| [dB] and angle L [deg] against omega [rad/s], continuous (solid) and implemented
    (dashed), with the gain and phase margins of each marked and listed in the legend."""
    fig = fig or new_figure(10.0, 7.5)
    ax_m, ax_p = fig.subplots(2, 1, sharex=True)
    nyq = math.pi / loop.dt
    views = single_views(loop)
    for v, (view, cont, impl) in enumerate(views):
        for (basis, _, style), ss in zip(BASES, (cont, impl), strict=True):
            colour = BASIS_COLOURS[basis] if len(views) == 1 else VIEW_COLOURS[v]
            name = f"{basis}, {view}" if view else basis
            with np.errstate(all="ignore"):
                m = margins(ss)
                w = bode_grid(ss, m, top=nyq)
                resp = _response_matrix(ss, w)[:, 0, 0]
                mag = 20 * np.log10(np.abs(resp))
            phase = _phase_branch(np.degrees(np.unwrap(np.angle(resp))), w, m)
            ax_m.semilogx(w, mag, style, color=colour, label=name)
            ax_p.semilogx(w, phase, style, color=colour, label=name)
            _mark_margins(ax_m, ax_p, m, colour, name)
    ax_m.axhline(0.0, color="0.5", lw=0.8)
    ax_p.axhline(-180.0, color="0.5", lw=0.8)
    for ax in (ax_m, ax_p):
        ax.axvline(nyq, color="0.3", ls=":", lw=0.8, label=f"Nyquist {nyq:.4g} rad/s")
        ax.grid(True, which="major", alpha=0.3)
    ax_m.set_ylabel("|L| [dB]")
    ax_p.set_ylabel("angle L [deg]")
    ax_p.set_xlabel("omega [rad/s]")
    what = (loop.description if loop.channels == 1 else
            "2x2 wheel loop, loop-at-a-time: each wheel with the other loop closed"
            + (" (left = right)" if len(views) == 1 else ""))
    note = unstable_note(loop)
    ax_m.set_title(f"Bode: {loop.name} ({what})" + (f";\n{note}: no margins" if note else ""))
    _split_legends(ax_m, ax_p)
    return finish(fig)


def _mark_margins(ax_m: Axes, ax_p: Axes, m: MarginSet, colour: str, name: str) -> None:
    """GM: a square at -GM dB on the phase crossover and a bar up to 0 dB; PM: a circle at
    -180 + PM on the gain crossover and a bar from -180. Values go to the legend. An unstable
    closed loop has no margins: none is marked, the legend says so."""
    if not m.stable:
        ax_m.plot([], [], " ", label=f"{name}: closed loop UNSTABLE, no margins")
        return
    if math.isfinite(m.gain_margin) and math.isfinite(m.phase_crossover_rad_s):
        wc, gm = m.phase_crossover_rad_s, m.gain_margin_db
        ax_m.plot([wc, wc], [-gm, 0.0], "-", color=colour, lw=2.0, alpha=0.6)
        ax_m.plot(wc, -gm, "s", color=colour, ms=7, mec="k", gid="margin-gm",
                  label=f"GM {gm:.1f} dB at {wc:.4g} rad/s ({name})")
    else:
        ax_m.plot([], [], " ", label=f"GM ∞ ({name}: no phase crossover)")
    if math.isfinite(m.gain_crossover_rad_s) and math.isfinite(m.phase_margin_deg):
        wc, pm = m.gain_crossover_rad_s, m.phase_margin_deg
        ax_p.plot([wc, wc], [-180.0, pm - 180.0], "-", color=colour, lw=2.0, alpha=0.6)
        ax_p.plot(wc, pm - 180.0, "o", color=colour, ms=7, mec="k", gid="margin-pm",
                  label=f"PM {pm:.1f} deg at {wc:.4g} rad/s ({name})")
    else:
        ax_p.plot([], [], " ", label=f"PM none ({name}: |L| never crosses 0 dB)")


def _split_legends(ax_m: Axes, ax_p: Axes) -> None:
    """Curves and gain margins on the magnitude axes, phase margins on the phase axes, outside
    on the right (the curves fill the axes)."""
    for ax in (ax_m, ax_p):
        legend(ax, outside=True)


# ---- root locus ---------------------------------------------------------------------------
def loop_zeros(ss: StateSpaceData) -> np.ndarray:
    """Finite transmission zeros of a square loop: the finite generalised eigenvalues of the
    Rosenbrock pencil [[A, B], [C, D]] - lambda [[I, 0], [0, 0]] (no polynomial cancellation)."""
    from scipy.linalg import eigvals

    n, p = ss.a.shape[0], ss.b.shape[1]
    top = np.hstack([ss.a, ss.b])
    pencil = np.vstack([top, np.hstack([ss.c, ss.d])])
    mass = np.zeros_like(pencil)
    mass[:n, :n] = np.eye(n)
    with np.errstate(all="ignore"):
        values = eigvals(pencil, mass)
    values = values[np.isfinite(values)]
    del p
    return values[np.abs(values) < 1e8]


def locus_branches(ss: StateSpaceData, k_min: float = 1e-4, k_max: float = 1e4,
                   points: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """(gains, poles[gain, branch]): the closed-loop poles as continuous branches.

    Poles at successive gains are paired by the assignment of least total distance (so branches
    do not swap where they pass close), and the gain grid is refined where a branch jumps."""
    from scipy.optimize import linear_sum_assignment

    def poles(k: float) -> np.ndarray:
        with np.errstate(all="ignore"):
            return ss.closed_loop_poles(k)

    gains = list(np.geomspace(k_min, k_max, points))
    rows = [np.sort_complex(poles(gains[0]))]
    i = 1
    scale = float(np.max(np.abs(poles(1.0)))) or 1.0
    while i < len(gains):
        new = poles(gains[i])
        cost = np.abs(rows[-1][:, None] - new[None, :])
        if not np.all(np.isfinite(cost)):
            cost = np.nan_to_num(cost, nan=1e300, posinf=1e300)
        _, cols = linear_sum_assignment(cost)
        new = new[cols]
        jump = float(np.max(np.abs(new - rows[-1])))
        if jump > 0.05 * max(scale, float(np.max(np.abs(rows[-1])))) and \
                gains[i] / gains[i - 1] > 1.0005 and len(gains) < 4 * points:
            gains.insert(i, math.sqrt(gains[i] * gains[i - 1]))
            continue
        rows.append(new)
        i += 1
    return np.array(gains), np.array(rows)


@dataclass(frozen=True)
class View:
    """One panel of the root-locus figure: which plane and the box it frames."""

    plane: str  # "s" or "z"
    title: str
    xlim: tuple[float, float]
    ylim: tuple[float, float]


def _box(points: np.ndarray, pad: float = 0.15, origin: bool = True) -> tuple[tuple, tuple]:
    pts = np.asarray(points, dtype=complex)
    if origin:
        pts = np.append(pts, 0.0)
    x0, x1 = float(pts.real.min()), float(pts.real.max())
    # near-square boxes: an equal-aspect panel of a long, flat box would be a thin strip
    y = max(float(np.max(np.abs(pts.imag))), 0.3 * (x1 - x0))
    span = max(x1 - x0, 2 * y, 1e-12)
    return ((x0 - pad * span, x1 + pad * span), (-(y + pad * span), y + pad * span))


def locus_views(loop: Loop, goals: dict | None = None) -> list[View]:
    """The panels: s-plane on the dominant poles (and all poles when they spread over more than
    a factor 20); z-plane with the unit circle (and near z = 1 when the slow poles gather
    there)."""
    ss = loop.continuous_ss
    cl = ss.closed_loop_poles(1.0)
    features = np.concatenate([cl, np.linalg.eigvals(ss.a), loop_zeros(ss)])
    mags = np.abs(cl[np.abs(cl) > 1e-9])
    slow = float(mags.min()) if mags.size else 1.0
    if goals and goals.get("wn") is not None:
        slow = min(slow, float(goals["wn"]))
    near = features[np.abs(features) <= 20 * slow]
    if goals and goals.get("wn") is not None:
        wn, zeta = float(goals["wn"]), float(goals.get("zeta") or 0.0)
        near = np.append(near, [-zeta * wn + 1j * wn * math.sqrt(max(1 - zeta ** 2, 0.0)), -wn])
    xlim, ylim = _box(near if near.size else np.array([-1.0]))
    views = [View("s", "s-plane: dominant poles", xlim, ylim)]
    if np.any(np.abs(features) > 20 * slow):
        xlim, ylim = _box(features)
        views.append(View("s", "s-plane: all poles and zeros", xlim, ylim))
    views.append(View("z", "z-plane (implemented)", (-1.15, 1.15), (-1.15, 1.15)))
    zcl = loop.implemented_ss.closed_loop_poles(1.0)
    slow_z = zcl[np.abs(zcl) > 0.5]
    if slow_z.size:
        radius = max(float(np.max(np.abs(slow_z - 1.0))) * 1.6, 1e-4)
        if radius <= 0.35:
            views.append(View("z", "z-plane near z = 1", (1.0 - 1.6 * radius, 1.0 + 0.4 * radius),
                              (-radius, radius)))
    return views


def _nice_frequencies(limit: float) -> list[float]:
    """Round natural frequencies [rad/s] below ``limit``: 1, 2, 5 x 10^k, at most eight."""
    if not limit > 0:
        return []
    out = []
    top = math.floor(math.log10(limit))
    for e in range(top - 2, top + 1):
        out += [m * 10.0 ** e for m in (1, 2, 5) if m * 10.0 ** e < limit]
    return out[-8:]


DAMPING_GRID = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)


def _s_grid(ax: Axes, view: View) -> list[float]:
    """Damping lines (zeta = 0.1 .. 0.9) and natural-frequency circles, light grey; returns the
    circles' frequencies (drawn where they cross the view)."""
    reach = math.hypot(max(abs(view.xlim[0]), abs(view.xlim[1])),
                       max(abs(view.ylim[0]), abs(view.ylim[1])))
    for i, zeta in enumerate(DAMPING_GRID):
        ang = math.acos(zeta)
        r = np.array([0.0, 2 * reach])
        for sign in (1, -1):
            ax.plot(-r * zeta, sign * r * math.sin(ang), color="0.82", lw=0.6, zorder=0,
                    label="damping 0.1 .. 0.9 (grey lines)" if i == 0 and sign > 0 else None)
    wns = _nice_frequencies(reach)
    t = np.linspace(math.pi / 2, 3 * math.pi / 2, 120)
    for i, wn in enumerate(wns):
        ax.plot(wn * np.cos(t), wn * np.sin(t), color="0.8", lw=0.6, ls="--", zorder=0,
                label=("natural frequency " + ", ".join(f"{w:g}" for w in wns) + " rad/s")
                if i == 0 else None)
    return wns


def _z_grid(ax: Axes, dt: float, wns: list[float], zoom: bool) -> None:
    """The s-plane grid mapped by z = exp(s dt): damping spirals and natural-frequency curves;
    on the full view the usual zgrid (omega_n dt = k pi / 10)."""
    if not zoom:
        wns = [k * math.pi / (10 * dt) for k in range(1, 11)]
    for i, zeta in enumerate(DAMPING_GRID):
        ang = math.acos(zeta)
        r = np.linspace(0, math.pi / dt / max(math.sin(ang), 1e-9), 200)
        for sign in (1, -1):
            z = np.exp((-r * zeta + sign * 1j * r * math.sin(ang)) * dt)
            ax.plot(z.real, z.imag, color="0.82", lw=0.6, zorder=0,
                    label="damping 0.1 .. 0.9 (grey lines)" if i == 0 and sign > 0 else None)
    th = np.linspace(math.pi / 2, 3 * math.pi / 2, 120)
    for i, wn in enumerate(wns):
        z = np.exp(wn * np.exp(1j * th) * dt)
        ax.plot(z.real, z.imag, color="0.8", lw=0.6, ls="--", zorder=0,
                label=("natural frequency " + (", ".join(f"{w:g}" for w in wns) + " rad/s" if zoom
                                               else "k pi / (10 dt)")) if i == 0 else None)
    t = np.linspace(0, 2 * math.pi, 400)
    ax.plot(np.cos(t), np.sin(t), color="0.3", lw=0.9, label="unit circle")


def _draw_goal(ax: Axes, goals: dict, plane: str, dt: float) -> None:
    zeta, wn = float(goals["zeta"]), float(goals["wn"])
    ang = math.acos(min(max(zeta, 0.0), 1.0))
    r = np.linspace(0, 3 * wn, 60)
    edge = np.concatenate([(-r * math.cos(ang) + 1j * r * math.sin(ang))[::-1],
                           -r * math.cos(ang) - 1j * r * math.sin(ang)])
    circle = wn * np.exp(1j * np.linspace(math.pi / 2, 3 * math.pi / 2, 120))
    goal = -zeta * wn + 1j * wn * math.sqrt(max(1 - zeta * zeta, 0.0))
    to = (lambda s: s) if plane == "s" else (lambda s: np.exp(np.asarray(s) * dt))
    e, c, g = to(edge), to(circle), to(np.array([goal, np.conj(goal)]))
    ax.plot(e.real, e.imag, color="C2", lw=1.2, label=f"goal damping {zeta:.3g}")
    ax.fill(e.real, e.imag, color="C2", alpha=0.08, label="goal region (damping at least)")
    ax.plot(c.real, c.imag, "--", color="C2", lw=1.0, label=f"goal natural frequency {wn:.3g}"
            " rad/s")
    ax.plot(g.real, g.imag, "D", mfc="none", color="C2", ms=9, label="goal poles")


def root_locus_figure(loop: Loop, goals: dict | None = None, fig: Figure | None = None
                      ) -> Figure:
    """Closed-loop poles as the loop gain k goes from 1e-4 to 1e4 (continuous branches), with
    open-loop poles (x), zeros (o) and the design's closed-loop poles at k = 1 (filled
    squares), in the s-plane (continuous loop) and the z-plane (implemented); ``goals``
    {"zeta", "wn"} draws the goal region, mapped by z = e^{s dt} in the z-plane."""
    views = locus_views(loop, goals)
    s_views = [v for v in views if v.plane == "s"]
    z_views = [v for v in views if v.plane == "z"]
    n = len(views)
    fig = fig or new_figure(*{2: (12.0, 6.2), 3: (14.4, 5.8), 4: (12.0, 10.8)}[n])
    slots = list(np.ravel(fig.subplots(2, 2) if n == 4 else fig.subplots(1, n)))
    data = {}
    for plane, ss in (("s", loop.continuous_ss), ("z", loop.implemented_ss)):
        _, branches = locus_branches(ss)
        data[plane] = (branches, np.linalg.eigvals(ss.a), loop_zeros(ss),
                       ss.closed_loop_poles(1.0))
    wns: list[float] = []
    for ax, view in zip(slots, s_views + z_views, strict=True):
        branches, open_poles, zeros, closed = data[view.plane]
        if view.plane == "s":
            wns = _s_grid(ax, view)
            ax.axvline(0.0, color="0.4", lw=0.8)
        else:
            _z_grid(ax, loop.dt, wns, zoom=view.title.endswith("z = 1"))
        if goals and goals.get("zeta") is not None and goals.get("wn") is not None:
            _draw_goal(ax, goals, view.plane, loop.dt)
        for b in range(branches.shape[1]):
            ax.plot(branches[:, b].real, branches[:, b].imag, "-", color="C0", lw=1.4,
                    gid="locus", label="root locus (k from 1e-4 to 1e4)" if b == 0 else None)
        ax.plot(open_poles.real, open_poles.imag, "x", color="k", ms=9, mew=2, ls="none",
                gid="open-loop-poles", label="open-loop poles (x)")
        if zeros.size:
            ax.plot(zeros.real, zeros.imag, "o", mfc="none", mec="k", ms=9, mew=1.5, ls="none",
                    gid="zeros", label="zeros (o)")
        ax.plot(closed.real, closed.imag, "s", color="C3", mec="k", ms=8, ls="none",
                gid="closed-loop-poles", label="closed-loop poles of the design (k = 1)")
        ax.set_xlim(*view.xlim)
        ax.set_ylim(*view.ylim)
        ax.set_aspect("equal", adjustable="box")  # keeps the framed view; the box shrinks
        if view.plane == "s":
            ax.set_xlabel("Re s [rad/s]")
            ax.set_ylabel("Im s [rad/s]")
        else:
            ax.set_xlabel("Re z")
            ax.set_ylabel("Im z")
        ax.set_title(view.title)
        ax.grid(False)
    note = unstable_note(loop)
    fig.suptitle(f"Root locus: {loop.name} ({loop.description})" + (f";\n{note}" if note else ""))
    _figure_legend(fig, slots)
    return finish(fig)


def _figure_legend(fig: Figure, axes: list) -> None:
    """One legend for all panels, below them (entries of every panel, each once)."""
    seen: dict = {}
    for ax in axes:
        for h, lb in zip(*ax.get_legend_handles_labels(), strict=True):
            if lb and not lb.startswith("_"):
                seen.setdefault(lb, h)
    if seen:
        fig.legend(seen.values(), seen.keys(), loc="lower center", ncol=3, fontsize="small",
                   frameon=False)


# ---- Nyquist --------------------------------------------------------------------------------
def nyquist_figure(loop: Loop, fig: Figure | None = None) -> Figure:
    """L(j omega) for omega > 0 (solid) and its mirror (thin), continuous and implemented (the
    2x2 loop: each wheel with the other loop closed), with the critical point -1 and the unit
    circle; the view is clipped to |L| <= 4."""
    fig = fig or new_figure(7.5, 7.0)
    ax = fig.subplots()
    views = single_views(loop)
    for v, (view, cont, impl) in enumerate(views):
        for (basis, _, style), ss in zip(BASES, (cont, impl), strict=True):
            colour = BASIS_COLOURS[basis] if len(views) == 1 else VIEW_COLOURS[v]
            with np.errstate(all="ignore"):
                w = bode_grid(ss, margins(ss))
                resp = _response_matrix(ss, w)[:, 0, 0]
            clip = np.abs(resp) <= 4
            name = f"{basis}, {view}" if view else basis
            ax.plot(resp.real[clip], resp.imag[clip], style, color=colour, label=name)
            ax.plot(resp.real[clip], -resp.imag[clip], style, lw=0.5, color="0.6")
    t = np.linspace(0, 2 * math.pi, 400)
    ax.plot(np.cos(t), np.sin(t), color="0.7", lw=0.6, label="unit circle")
    ax.plot([-1], [0], "r+", ms=14, mew=2, label="critical point -1")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("Re L")
    ax.set_ylabel("Im L")
    ax.grid(True, alpha=0.3)
    legend(ax, outside=False)
    note = unstable_note(loop)
    ax.set_title(f"Nyquist: {loop.name}" + (f";\n{note}" if note else ""))
    return finish(fig)
