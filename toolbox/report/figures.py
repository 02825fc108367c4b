"""Figures of the simulation section, and embedding any figure in a page as a PNG data URI.

Figures are drawn on ``matplotlib.figure.Figure`` (no pyplot state). PNG at a modest dpi keeps
pages small and rendering fast; a 10 000-sample time history costs the same as a short one.
"""

from __future__ import annotations

import base64
import struct
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from toolbox.report.html import esc

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from toolbox.design import Design
    from toolbox.report.cache import FigureCache
    from toolbox.sim.results import SimulationResult

DPI = 90


def new_figure(width: float = 7.0, height: float = 4.0) -> Figure:
    from toolbox.figures import new_figure as make

    return make(width, height)


def lighten(fig: Figure) -> Figure:
    """Lay out a figure drawn elsewhere once (``figures.finish``): every text inside,
    minor ticks of log axes dropped, no layout engine left to measure at each draw."""
    from toolbox.figures import finish

    return finish(fig)


def png_bytes(fig: Figure, dpi: int = DPI) -> bytes:
    from toolbox.figures import png_bytes as encode

    return encode(fig, dpi)


def png_size(data: bytes) -> tuple[int, int]:
    """(width, height) [px] from the PNG header."""
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG")
    return struct.unpack(">II", data[16:24])


def render(fig: Figure, dpi: int = DPI) -> tuple[bytes, list[str]]:
    """(PNG, layout problems) of ``fig`` from one draw; the figure is released afterwards."""
    from toolbox.figures import render_png

    data, problems = render_png(fig, dpi)
    fig.clear()
    return data, problems


def embed(fig: Figure, name: str, caption: str, dpi: int = DPI) -> str:
    """``<figure>`` holding ``fig`` as an inline PNG; the figure is released afterwards."""
    data, problems = render(fig, dpi)
    return embed_png(data, name, caption, problems)


def embed_cached(cache: FigureCache | None, what: str, draw: Callable[[], Figure], name: str,
                 caption: str) -> str:
    """``embed(draw())``, the PNG taken from ``cache`` under the fingerprint ``what`` (every
    number the figure shows) where it holds one; drawn here without a cache."""
    def make() -> tuple[bytes, list[str]]:
        with np.errstate(all="ignore"):
            return render(draw())

    data, problems = cache.png(what, make) if cache is not None else make()
    return embed_png(data, name, caption, problems)


def embed_png(data: bytes, name: str, caption: str, problems: Sequence[str] = ()) -> str:
    """``<figure>`` holding the PNG ``data`` inline, at its own size. ``problems`` (clipped or
    overlapping texts, from ``figures.text_problems``) are kept in ``data-layout-problems``
    for the tests that audit every figure of every page."""
    width, height = png_size(data)
    uri = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
    audit = f' data-layout-problems="{esc(" | ".join(problems))}"' if problems else ""
    return (f'<figure data-figure="{esc(name)}"{audit}><img src="{uri}" alt="{esc(caption)}" '
            f'width="{width}" height="{height}"><figcaption>{esc(caption)}</figcaption></figure>')


# ---- simulation ---------------------------------------------------------------------------
def path_figure(result: SimulationResult) -> Figure:
    """XY plane: true path, odometry estimate (diff drive), reference and target; a turn in
    place (the path is a point) shows its heading over time instead."""
    from toolbox.figures import finish
    from toolbox.sim.plotting import draw_heading, draw_path, is_turn_in_place

    fig = new_figure(6.0, 5.0)
    ax = fig.subplots()
    if is_turn_in_place(result):
        draw_heading(ax, result)
        ax.set_title("turn in place: heading over time (the path is a point)")
    else:
        draw_path(ax, result)
    return finish(fig)


def speeds_figure(result: SimulationResult) -> Figure:
    """Wheel speeds (true, measured, reference) or car speed [m/s]; yaw rate [rad/s] below."""
    from toolbox.figures import finish
    from toolbox.sim.plotting import draw_speed, draw_yaw_rate

    fig = new_figure(8.0, 5.5)
    top, bottom = fig.subplots(2, 1, sharex=True)
    draw_speed(top, result)
    top.set_xlabel("")
    draw_yaw_rate(bottom, result)
    return finish(fig)


def command_limits(design: Design) -> dict[str, float]:
    """Saturation of each command [N m or rad] (inf: none)."""
    if design.kind == "diffdrive":
        assert design.wheel_pid is not None
        return {"tau_left": design.wheel_pid.limit, "tau_right": design.wheel_pid.limit}
    assert design.speed_pid is not None
    steer = design.polar.w_max if design.polar is not None else design.robot.nominal.steering_limit
    return {"tau": design.speed_pid.limit, "steering": steer}


def commands_figure(result: SimulationResult, design: Design) -> Figure:
    """Torque commands [N m] with their limits (dashed) and the time at a limit (shaded);
    the car's steering [deg] on its own axes below."""
    from toolbox.figures import finish
    from toolbox.sim.plotting import draw_steering, draw_torque

    limits = command_limits(design)
    car = "steering" in result
    fig = new_figure(8.0, 5.5 if car else 3.6)
    axes = fig.subplots(2, 1, sharex=True) if car else [fig.subplots()]
    draw_torque(axes[0], result, limits)
    if car:
        axes[0].set_xlabel("")
        draw_steering(axes[1], result, limits["steering"])
    return finish(fig)


def odometry_error(result: SimulationResult) -> tuple[np.ndarray, np.ndarray]:
    """Position error [m] and wrapped heading error [rad] of the odometry, per sample."""
    pos = np.hypot(result["x"] - result["x_odo"], result["y"] - result["y_odo"])
    head = np.angle(np.exp(1j * (result["theta"] - result["theta_odo"])))
    return pos, head


def odometry_figure(result: SimulationResult) -> Figure:
    """Odometry position error [mm] and heading error [deg] over time."""
    from toolbox.figures import finish

    fig = new_figure(7.0, 4.5)
    top, bottom = fig.subplots(2, 1, sharex=True)
    pos, head = odometry_error(result)
    encoder = result.meta.get("encoder", "")
    top.plot(result.t, 1000 * pos, color="C1", label="position error")
    top.set_ylabel("position error [mm]")
    top.set_title(f"odometry error ({encoder} encoders)")
    bottom.plot(result.t, np.degrees(head), color="C4", label="heading error")
    bottom.set_ylabel("heading error [deg]")
    bottom.set_xlabel("t [s]")
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
    return finish(fig)


def tracking_figure(result: SimulationResult) -> Figure:
    """Distance to the reference point [m] and heading error [deg] of a position controller."""
    from toolbox.figures import finish

    fig = new_figure(7.0, 4.5)
    top, bottom = fig.subplots(2, 1, sharex=True)
    top.plot(result.t, result["distance"], color="C0", label="distance to reference")
    top.set_ylabel("distance [m]")
    top.set_title("tracking of the reference point")
    bottom.plot(result.t, np.degrees(result["heading_error"]), color="C4",
                label="heading error")
    bottom.set_ylabel("heading error [deg]")
    bottom.set_xlabel("t [s]")
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
    return finish(fig)
