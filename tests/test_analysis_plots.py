"""Figures of a loop: what each contains (axes, labels, lines), then closed."""

from __future__ import annotations

import numpy as np
import pytest

from toolbox.analysis import plots
from toolbox.analysis.loops import design_loops
from toolbox.analysis.margins import margins


@pytest.mark.parametrize(("design", "loop"), [("ackermann_speed", "speed"),
                                              ("diffdrive_wheel_speed", "v"),
                                              ("diffdrive_wheel_speed", "wheels")])
def test_bode_figure(seed_designs, design, loop):
    lp = design_loops(seed_designs[design])[loop]
    fig = plots.bode_figure(lp)
    ax_m, ax_p = fig.axes
    assert ax_m.get_ylabel() == "|L| [dB]" and ax_p.get_xlabel() == "omega [rad/s]"
    labels = [line.get_label() for line in ax_m.get_lines()]
    assert any(lb.startswith("continuous") for lb in labels)
    assert any(lb.startswith("implemented") for lb in labels)
    if lp.channels == 1:  # the implemented gain margin is annotated with its value
        m = margins(lp.implemented_ss)
        texts = [t.get_text() for t in ax_m.texts]
        assert f"GM {m.gain_margin_db:.1f} dB (implemented)" in texts
    fig.clear()


def test_root_locus_figure_marks_goal_and_poles(seed_designs):
    lp = design_loops(seed_designs["ackermann_speed"])["speed"]
    fig = plots.root_locus_figure(lp, goals={"zeta": 0.7, "wn": 5.0})
    ax_s, ax_z = fig.axes
    assert "s-plane" in ax_s.get_title() and "z-plane" in ax_z.get_title()
    labels = [line.get_label() for line in ax_s.get_lines()]
    assert "goal poles" in labels and "closed-loop poles (k = 1)" in labels
    marked = next(li for li in ax_s.get_lines() if li.get_label() == "closed-loop poles (k = 1)")
    poles = np.sort_complex(lp.continuous_ss.closed_loop_poles())
    got = np.sort_complex(marked.get_xdata() + 1j * marked.get_ydata())
    np.testing.assert_allclose(got, poles)
    assert "unit circle" in [line.get_label() for line in ax_z.get_lines()]
    fig.clear()


def test_nyquist_figure(seed_designs):
    lp = design_loops(seed_designs["diffdrive_wheel_speed"])["wheel_left"]
    fig = plots.nyquist_figure(lp)
    (ax,) = fig.axes
    labels = [line.get_label() for line in ax.get_lines()]
    assert "-1" in labels and "continuous" in labels and "implemented" in labels
    fig.clear()


def test_step_figure_prediction_over_simulation(seed_designs):
    d = seed_designs["ackermann_speed"]
    lp = design_loops(d)["speed"]
    fig = plots.step_figure(lp, d)
    (ax,) = fig.axes
    labels = [line.get_label() for line in ax.get_lines()]
    assert labels == ["simulated v [m/s]", "linear v [m/s]"]
    sim, lin = ax.get_lines()
    assert len(sim.get_xdata()) == len(lin.get_xdata()) > 100
    fig.clear()


def test_root_locus_zooms_on_z_equals_one(seed_designs):
    """At 1 ms sampling every slow pole sits within 0.01 of z = 1: the inset must hold the
    implemented closed-loop poles, and its view must be that small."""
    import matplotlib.pyplot as plt

    loop = design_loops(seed_designs["ackermann_speed"])["speed"]
    fig = plots.root_locus_figure(loop)
    ax_z = fig.axes[1]
    insets = ax_z.child_axes
    assert len(insets) == 1 and insets[0].get_title() == "near z = 1"
    inset = insets[0]
    x0, x1 = inset.get_xlim()
    assert x1 - x0 < 0.05 and x0 < 1.0 < x1
    poles = loop.implemented_ss.closed_loop_poles(1.0)
    marked = [line for line in inset.get_lines() if line.get_marker() == "x"]
    np.testing.assert_allclose(np.sort(marked[0].get_xdata()), np.sort(poles.real))
    assert ax_z.get_xlim() == (-1.1, 1.1)
    plt.close(fig)
