"""Figures of a loop follow the conventions a control engineer reads (module docstring of
``toolbox.analysis.plots``): what each contains (axes, labels, markers, data), then closed.

Oracles: the margins of ``check`` (``analyse_loops``: for the 2x2 loop, its loop-at-a-time
views), the loop's own matrices (open-loop poles: eig A; closed-loop poles: eig of A - B C at
k = 1), the PI zero -ki/kp of a closed form, and python-control's ``step_info``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from tests_helpers import ROOT

from toolbox.analysis import plots, step_figure, step_metrics
from toolbox.analysis.loop_analysis import analyse_loops
from toolbox.analysis.loops import design_loops
from toolbox.figures import text_problems


def by_gid(fig, gid):
    return [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_gid() == gid]


LOOPS = [("ackermann_speed", "speed"), ("diffdrive_wheel_speed", "v"),
         ("diffdrive_wheel_speed", "omega"), ("diffdrive_wheel_speed", "wheels")]


@pytest.mark.parametrize(("design", "loop"), LOOPS)
def test_bode_marks_the_margins_check_reports(seed_designs, design, loop):
    d = seed_designs[design]
    lp = design_loops(d)[loop]
    analyses = analyse_loops(d)
    fig = plots.bode_figure(lp)
    ax_m, ax_p = fig.axes
    assert ax_m.get_ylabel() == "|L| [dB]" and ax_p.get_xlabel() == "omega [rad/s]"
    # the margins the plot marks are those of check: the loop itself, or for the 2x2 loop its
    # loop-at-a-time views (symmetric robot: one view, the left wheel's)
    views = [analyses[loop]] if lp.channels == 1 else [analyses["wheel_left"]]
    gm = by_gid(fig, "margin-gm")
    pm = by_gid(fig, "margin-pm")
    for la in views:
        for basis in ("continuous", "implemented"):
            ms = la.margin_set(basis)
            if math.isfinite(ms.gain_margin):
                assert any(math.isclose(ln.get_xdata()[0], ms.phase_crossover_rad_s,
                                        rel_tol=1e-12)
                           and math.isclose(ln.get_ydata()[0], -ms.gain_margin_db, rel_tol=1e-9)
                           for ln in gm), (basis, "GM")
            assert any(math.isclose(ln.get_xdata()[0], ms.gain_crossover_rad_s, rel_tol=1e-12)
                       and math.isclose(ln.get_ydata()[0], ms.phase_margin_deg - 180,
                                        rel_tol=1e-9) for ln in pm), (basis, "PM")
            assert f"PM {ms.phase_margin_deg:.1f} deg" in " ".join(
                t.get_text() for t in ax_p.get_legend().get_texts())
    assert pm, "no phase margin marker"
    for line in ax_p.get_lines():
        if line.get_label().startswith(("continuous", "implemented")):
            w, phase = line.get_xdata(), line.get_ydata()
            # no vertical jump (a wrap, or the last point at Nyquist): the grid is dense
            assert np.max(np.abs(np.diff(phase))) < 20.0, line.get_label()
            # the curves span every crossover, and the discrete ones end exactly at Nyquist
            # (the one grid rule, margins.on_axis: the margins' own grid ends there too)
            for la in views:
                for basis in ("continuous", "implemented"):
                    ms = la.margin_set(basis)
                    for wc in (*ms.gain_crossovers, *ms.phase_crossovers):
                        if line.get_label().startswith("continuous") or wc < math.pi / lp.dt:
                            assert w[0] < wc * 1.0001
            if line.get_label().startswith("implemented"):
                assert w[-1] == math.pi / lp.dt and np.all(w[:-1] < math.pi / lp.dt)
    assert text_problems(fig) == []
    fig.clear()


def test_root_locus_marker_conventions(seed_designs):
    """x open-loop poles, o zeros (the PI zero -ki/kp), filled squares the closed-loop poles at
    k = 1, continuous branches, the damping grid without any goal, axes in rad/s."""
    d = seed_designs["ackermann_speed"]
    lp = design_loops(d)["speed"]
    fig = plots.root_locus_figure(lp)
    s_axes = [ax for ax in fig.axes if ax.get_xlabel() == "Re s [rad/s]"]
    assert s_axes and all(ax.get_ylabel() == "Im s [rad/s]" for ax in s_axes)
    ax = s_axes[0]
    lines = {ln.get_gid(): ln for ln in ax.get_lines() if ln.get_gid()}
    open_poles = lines["open-loop-poles"]
    assert open_poles.get_marker() == "x"
    np.testing.assert_allclose(np.sort_complex(open_poles.get_xdata() + 1j *
                                               open_poles.get_ydata()),
                               np.sort_complex(np.linalg.eigvals(lp.continuous_ss.a)), atol=1e-12)
    zeros = lines["zeros"]
    assert zeros.get_marker() == "o" and zeros.get_markerfacecolor() == "none"
    g = d.speed_pid
    assert np.min(np.abs(zeros.get_xdata() + 1j * zeros.get_ydata() + g.ki / g.kp)) < 1e-9
    closed = lines["closed-loop-poles"]
    assert closed.get_marker() == "s" and closed.get_markerfacecolor() != "none"
    np.testing.assert_allclose(np.sort_complex(closed.get_xdata() + 1j * closed.get_ydata()),
                               np.sort_complex(lp.continuous_ss.closed_loop_poles(1.0)))
    # continuous branches: as many as poles, no jump within the view larger than 5 % of it
    branches = [ln for ln in ax.get_lines() if ln.get_gid() == "locus"]
    assert len(branches) == lp.continuous_ss.a.shape[0]
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    for ln in branches:
        x, y = ln.get_xdata(), ln.get_ydata()
        inside = (x > x0) & (x < x1) & (y > y0) & (y < y1)
        both = inside[1:] & inside[:-1]
        steps = np.hypot(np.diff(x), np.diff(y))[both]
        assert steps.size == 0 or steps.max() < 0.05 * (x1 - x0)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any(lb.startswith("damping 0.1") for lb in labels)
    assert any(lb.startswith("natural frequency") for lb in labels)
    # the implemented poles gather near z = 1 at 1 ms: a panel frames them
    zoom = next(a for a in fig.axes if a.get_title() == "z-plane near z = 1")
    zx0, zx1 = zoom.get_xlim()
    zcl = lp.implemented_ss.closed_loop_poles(1.0)
    assert zx0 < float(np.min(zcl.real)) and zx1 > 1.0 and zx1 - zx0 < 0.05
    assert text_problems(fig) == []
    fig.clear()


def test_root_locus_goal_region_and_poles(seed_designs):
    lp = design_loops(seed_designs["ackermann_speed"])["speed"]
    fig = plots.root_locus_figure(lp, goals={"zeta": 0.7, "wn": 5.0})
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert {"goal poles", "goal damping 0.7", "goal natural frequency 5 rad/s"} <= set(labels)
    ax_s = fig.axes[0]
    goal = next(ln for ln in ax_s.get_lines() if ln.get_label() == "goal poles")
    np.testing.assert_allclose(goal.get_xdata(), [-3.5, -3.5])  # -zeta wn
    assert text_problems(fig) == []
    fig.clear()


def test_nyquist_figure(seed_designs):
    lp = design_loops(seed_designs["diffdrive_wheel_speed"])["wheel_left"]
    fig = plots.nyquist_figure(lp)
    (ax,) = fig.axes
    labels = [line.get_label() for line in ax.get_lines()]
    assert "critical point -1" in labels and "continuous" in labels and "implemented" in labels
    assert text_problems(fig) == []
    fig.clear()


def test_step_info_is_python_controls():
    """Oracle: python-control's step_info on the same samples (its SteadyStateValue is the
    last sample; ours is given), on an underdamped second-order response."""
    ct = pytest.importorskip("control")
    t = np.linspace(0, 30, 6001)  # long enough that the last sample is the final value
    zeta, wn = 0.3, 2.0
    wd = wn * math.sqrt(1 - zeta ** 2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2)
                                      * np.sin(wd * t))
    ours = step_metrics.step_info(t, y, float(y[-1]))
    ref = ct.step_info(y, t)
    assert ours.rise_time_s == pytest.approx(ref["RiseTime"], abs=t[1])
    assert ours.settling_time_s == pytest.approx(ref["SettlingTime"], abs=t[1])
    assert ours.overshoot_pct == pytest.approx(ref["Overshoot"], rel=1e-9)
    assert ours.peak == pytest.approx(ref["Peak"], rel=1e-12)
    assert ours.peak_time_s == pytest.approx(ref["PeakTime"], abs=1e-12)
    # closed form: overshoot exp(-pi zeta / sqrt(1 - zeta^2)) = 37.2 %
    assert ours.overshoot_pct == pytest.approx(100 * math.exp(-math.pi * zeta /
                                                              math.sqrt(1 - zeta ** 2)), rel=1e-3)


@pytest.mark.parametrize(("design", "loop"), [("ackermann_speed", "speed"),
                                              ("diffdrive_wheel_speed", "wheels")])
def test_step_figure_draws_its_characteristics(seed_designs, design, loop):
    d = seed_designs[design]
    lp = design_loops(d)[loop]
    channels = step_figure.step_data(lp, d)
    info = channels[0].linear_info
    # the span covers a few settling times of the prediction
    assert channels[0].t[-1] >= 3 * info.settling_time_s
    fig = step_figure.step_figure(lp, d, channels=channels)
    (ax,) = fig.axes
    rise = next(p for p in ax.patches if p.get_gid() == "step-rise")
    x0, x1 = rise.get_x(), rise.get_x() + rise.get_width()  # axvspan: a Rectangle
    assert (x0, x1) == pytest.approx((info.rise_start_s, info.rise_end_s), rel=1e-12)
    settle = next(ln for ln in ax.get_lines() if ln.get_gid() == "step-settling")
    assert settle.get_xdata()[0] == pytest.approx(info.settling_time_s)
    if info.overshoot_pct > 0:
        peak = next(ln for ln in ax.get_lines() if ln.get_gid() == "step-peak")
        assert (peak.get_xdata()[0], peak.get_ydata()[0]) == (info.peak_time_s, info.peak)
    amplitude = f"{info.amplitude:g} m/s"
    assert amplitude in ax.get_title()
    assert text_problems(fig) == []
    fig.clear()


def test_unstable_loop_draws_without_warnings(seed_designs):
    """kp = 4000 makes the wheel loops unstable: the figures say so, no overflow warning."""
    import warnings
    from dataclasses import replace

    d = seed_designs["diffdrive_wheel_speed"]
    d = replace(d, wheel_pid=replace(d.wheel_pid, kp=4000.0))
    lp = design_loops(d)["wheels"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        for fig in (plots.bode_figure(lp), plots.root_locus_figure(lp)):
            fig.clear()
        channels = step_figure.step_data(lp, d)
        step_figure.step_figure(lp, d, channels=channels).clear()
    # the prediction diverges: it never settles (step_metrics' one rule: inf)
    assert math.isinf(channels[0].linear_info.settling_time_s)


def test_step_is_scaled_below_the_torque_limit_so_the_linear_prediction_applies():
    # The Burger preset's wheels reach at most 0.2108 m/s at full duty: the default 0.5 m/s step
    # saturates and the simulation would not be the linear loop. The scaled step keeps the torque
    # below its limit (peak at 80 % of it), and the simulated response then ends where the linear
    # prediction ends (within 1 %: the counter encoder's quantisation is the only difference).
    from toolbox.analysis.step_figure import _peak_torque_ratio, step_data
    from toolbox.design import load_design
    from toolbox.sim.references import WheelSpeedReference
    from toolbox.sim.simulator import simulate

    design = load_design(ROOT / "designs/robots/turtlebot3_burger.toml")
    channels = step_data(None, design)
    assert all(c.scaled for c in channels)
    amp = [c.linear_info.amplitude for c in channels]
    assert 0 < amp[0] < 0.2108 and amp[0] == amp[1]
    sim = simulate(design.closed_loop(reference=WheelSpeedReference(*amp)),
                   channels[0].t[-1] - channels[0].t[0])
    assert _peak_torque_ratio(sim, design) < 1.0
    for c in channels:
        assert abs(c.simulated[-1] - c.linear[-1]) < 0.01 * abs(c.linear_info.amplitude)
    # an unsaturated design keeps its scenario's step
    seed = load_design(ROOT / "designs/seed/diffdrive_wheel_speed.toml")
    assert [c.linear_info.amplitude for c in step_data(None, seed)] == [-1.0, 1.0]
    assert not any(c.scaled for c in step_data(None, seed))
