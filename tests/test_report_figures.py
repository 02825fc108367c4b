"""What the report's simulation figures hold: axes, labels and the lines, with their data.

Oracle: the lines must carry the result's own signals (compared exactly, they are the same
arrays) or a closed form of them (odometry error = hypot of the pose differences).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from toolbox.report import figures


@pytest.fixture(scope="module")
def runs(seed_designs):
    from toolbox.workflows.run import run_design

    names = ("diffdrive_trajectory", "ackermann_polar")
    return {n: (seed_designs[n], run_design(seed_designs[n])) for n in names}


def same(a, b) -> bool:
    """Exactly equal, NaN where NaN (row 0 holds NaN for commands and references)."""
    return np.array_equal(a, b, equal_nan=True)


def lines_by_label(ax):
    return {line.get_label(): line for line in ax.get_lines()}


def test_path_figure(runs):
    _, r = runs["diffdrive_trajectory"]
    fig = figures.path_figure(r)
    (ax,) = fig.axes
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [m]", "y [m]")
    lines = lines_by_label(ax)
    assert {"true path", "odometry estimate", "reference", "target", "start"} <= set(lines)
    assert same(lines["true path"].get_xdata(), r["x"])
    assert same(lines["odometry estimate"].get_ydata(), r["y_odo"])
    assert lines["target"].get_xdata()[0] == r["x_ref"][-1]
    assert ax.get_legend() is not None
    # the car has no odometry: no odometry line
    _, car = runs["ackermann_polar"]
    assert "odometry estimate" not in lines_by_label(figures.path_figure(car).axes[0])


def test_speeds_figure(runs):
    _, r = runs["diffdrive_trajectory"]
    top, bottom = figures.speeds_figure(r).axes
    lines = lines_by_label(top)
    for side in ("left", "right"):
        assert same(lines[f"{side} wheel, true"].get_ydata(), r[f"v_{side}_true"])
        assert same(lines[f"{side} wheel, measured"].get_ydata(), r[f"v_{side}_meas"])
        # one colour per wheel: true, measured and reference of a wheel share it
        colours = {lines[f"{side} wheel, {k}"].get_color()
                   for k in ("true", "measured", "reference")}
        assert len(colours) == 1
    assert top.get_ylabel() == "wheel speed [m/s]"
    assert bottom.get_xlabel() == "t [s]" and bottom.get_ylabel() == "yaw rate [rad/s]"
    assert {"omega, true", "omega, reference", "omega, odometry"} <= set(lines_by_label(bottom))
    _, car = runs["ackermann_polar"]
    top, _ = figures.speeds_figure(car).axes
    assert set(lines_by_label(top)) == {"v, true", "v, reference"}


def test_commands_figure_one_unit_per_axis_limits_and_saturation(runs):
    from dataclasses import replace

    from toolbox.workflows.run import run_design

    design, _ = runs["ackermann_polar"]
    # a torque limit of 1 N m (the seed's peak is 1.4 N m) makes the speed loop saturate
    design = replace(design, speed_pid=replace(design.speed_pid, limit=1.0))
    r = run_design(design)
    torque, steering = figures.commands_figure(r, design).axes
    assert torque.get_ylabel() == "torque [N m]" and steering.get_ylabel() == "steering [deg]"
    assert same(lines_by_label(torque)["drive torque"].get_ydata(), r["tau"])
    # steering drawn in degrees (the edge), from the radians of the result
    assert np.allclose(lines_by_label(steering)["steering"].get_ydata(),
                       np.degrees(r["steering"]), rtol=0, atol=0, equal_nan=True)
    # the torque limit (1 N m) and the polar's steering limit (45 deg), each on its axis
    limits = sorted(ln.get_ydata()[0] for ln in torque.get_lines() if ln.get_linestyle() == "--")
    assert limits == pytest.approx([-1.0, 1.0], rel=1e-15)
    limits = sorted(ln.get_ydata()[0] for ln in steering.get_lines()
                    if ln.get_linestyle() == "--")
    assert limits == pytest.approx([-45.0, 45.0], rel=1e-15)
    # the time at the limit is shaded and named in the legend
    assert r["sat"][1:].max() == 1.0
    labels = [t.get_text() for t in torque.get_legend().get_texts()]
    assert "drive torque at its limit" in labels
    # the diff drive's wheel loops have no limit here: no dashed limit line, no shading
    design, r = runs["diffdrive_trajectory"]
    assert math.isinf(design.wheel_pid.limit)
    (torque,) = figures.commands_figure(r, design).axes
    assert not [ln for ln in torque.get_lines() if ln.get_linestyle() == "--"]
    assert {"left wheel torque", "right wheel torque"} == set(lines_by_label(torque))


def test_odometry_figure(runs):
    _, r = runs["diffdrive_trajectory"]
    top, bottom = figures.odometry_figure(r).axes
    pos = lines_by_label(top)["position error"].get_ydata()
    # closed form: the distance between the true and the estimated position, in mm
    assert np.allclose(pos, 1000 * np.hypot(r["x"] - r["x_odo"], r["y"] - r["y_odo"]),
                       rtol=1e-15, atol=0)
    assert pos[0] == 0.0 and pos[-1] > 0.0
    head = lines_by_label(bottom)["heading error"].get_ydata()
    assert np.max(np.abs(head)) <= 180.0
    assert "seed encoders" in top.get_title()
    assert top.get_ylabel() == "position error [mm]"
    assert bottom.get_ylabel() == "heading error [deg]"


def test_tracking_figure(runs):
    _, r = runs["ackermann_polar"]
    top, bottom = figures.tracking_figure(r).axes
    assert same(lines_by_label(top)["distance to reference"].get_ydata(),
                          r["distance"])
    assert bottom.get_xlabel() == "t [s]"


def test_text_audit_finds_clipped_and_overlapping_texts():
    """The audit is not blind: a label pushed out of the figure and two annotations on top of
    one another are both reported; the same figure laid out by ``finish`` is clean."""
    from toolbox.figures import finish, new_figure, text_problems

    fig = new_figure(4.0, 3.0)
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1])
    ax.set_ylabel("a long label that needs room [m/s]")
    ax.annotate("PM 84.8 deg (continuous)", (0.2, 0.5))
    ax.annotate("PM 84.5 deg (implemented)", (0.2, 0.5))
    fig.subplots_adjust(left=0.0)
    problems = text_problems(fig)
    assert any(p.startswith("clipped: axis y axis") for p in problems), problems
    assert any(p.startswith("overlap: annotation text 'PM 84.8") for p in problems), problems
    ax.texts[1].remove()
    fig._toolbox_finished = False
    assert text_problems(finish(fig)) == []


def test_embed_is_a_decodable_png(runs):
    import base64
    import io

    from matplotlib.image import imread

    _, r = runs["diffdrive_trajectory"]
    html = figures.embed(figures.path_figure(r), "path", "a <caption>")
    src = html.split('src="', 1)[1].split('"', 1)[0]
    data = base64.b64decode(src.split(",", 1)[1])
    width, height = figures.png_size(data)
    assert f'width="{width}" height="{height}"' in html
    # 6 x 5 in at the report's dpi
    assert (width, height) == (6 * figures.DPI, 5 * figures.DPI)
    assert imread(io.BytesIO(data), format="png").shape[:2] == (height, width)
    assert "a &lt;caption&gt;" in html


def test_lighten_keeps_the_data():
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullLocator

    from toolbox.figures import text_problems

    fig = Figure(figsize=(9.0, 7.0))
    fig.set_layout_engine("constrained")
    top, bottom = fig.subplots(2, 1, sharex=True)
    w = np.geomspace(1e-3, 1e4, 500)
    top.semilogx(w, 1 / w, label="a")
    bottom.semilogx(w, -w, label="b")
    top.set_ylabel("a label with a unit [rad/s]")
    fig.suptitle("title")
    before = [ln.get_xydata().copy() for ln in top.get_lines() + bottom.get_lines()]
    figures.lighten(fig)
    after = [ln.get_xydata() for ln in top.get_lines() + bottom.get_lines()]
    assert all(np.array_equal(a, b) for a, b in zip(before, after, strict=True))
    assert isinstance(top.xaxis.get_minor_locator(), NullLocator)
    from matplotlib.layout_engine import ConstrainedLayoutEngine

    assert not isinstance(fig.get_layout_engine(), ConstrainedLayoutEngine)
    # the axes stay inside the figure, stacked, below the suptitle
    (t0, t1), (b0, b1) = (top.get_position().intervaly, bottom.get_position().intervaly)
    assert 0 < b0 < b1 < t0 < t1 < 1
    assert text_problems(fig) == []
    png = figures.png_bytes(fig)
    assert figures.png_size(png) == (9 * figures.DPI, 7 * figures.DPI)


def test_same_loop_tells_realisations_from_different_loops(seed_designs):
    """Oracle: a similarity transform (state permutation) keeps the loop; a 1e-6 change of one
    gain does not (far above the 1e-9 tolerance, far below anything a test of plots sees)."""
    from dataclasses import replace

    pytest.importorskip("toolbox.analysis.loops", reason="toolbox.analysis (issue 3) absent")
    from toolbox.analysis.loops import design_loops
    from toolbox.report.loop_section import same_loop

    loop = design_loops(seed_designs["diffdrive_wheel_speed"])["v"]

    def permuted(ss):
        n = ss.a.shape[0]
        p = np.eye(n)[::-1]  # x' = P x, P^-1 = P
        return replace(ss, a=p @ ss.a @ p, b=p @ ss.b, c=ss.c @ p)

    other = replace(loop, name="x", continuous_ss=permuted(loop.continuous_ss),
                    implemented_ss=permuted(loop.implemented_ss))
    assert same_loop(loop, other)
    nudged = replace(loop, implemented_ss=replace(loop.implemented_ss,
                                                  b=loop.implemented_ss.b * (1 + 1e-6)))
    assert not same_loop(loop, nudged)
    assert not same_loop(loop, replace(loop, dt=loop.dt * 2))


def test_goals_come_from_the_design_requirements(seed_designs):
    from dataclasses import dataclass, replace

    from toolbox.report.loop_section import goals_for

    @dataclass(frozen=True)
    class LoopGoal:  # the shape a pole goal in [requirements.loops.v] would take
        loop: str
        zeta: float | None = None
        wn: float | None = None

    @dataclass(frozen=True)
    class Reqs:
        loops: tuple

    design = seed_designs["diffdrive_wheel_speed"]
    assert goals_for(design, "v") is None  # the seed states no pole goal
    stated = replace(design, requirements=Reqs((LoopGoal("omega"), LoopGoal("v", 0.8, 30.0))))
    assert goals_for(stated, "v") == {"zeta": 0.8, "wn": 30.0}
    assert goals_for(stated, "omega") is None  # a loop without both numbers has no region
