"""Figures of a simulation result, drawn to the conventions of ``toolbox.figures``.

Axes-level ``draw_*`` functions are shared by the report's figures and by
``SimulationResult.plot``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from toolbox.figures import finish, legend, new_figure

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from toolbox.sim.results import SimulationResult

WHEEL_COLOURS = {"left": "C0", "right": "C3"}
POINT_PATH_M = 5e-3  # a path whose extent is below this is a turn in place: heading shown


@dataclass(frozen=True)
class PlotHandles:
    """What a plot drew: the figure, its axes, and the lines per signal name (as python-control's
    ``ControlPlot`` returns them, so that a caller can restyle or read back what was drawn)."""

    figure: Figure
    axes: tuple[Axes, ...]
    lines: dict[str, list[Any]] = field(default_factory=dict)

    def savefig(self, *args: Any, **kwargs: Any) -> None:
        self.figure.savefig(*args, **kwargs)


# ---- panels of a simulation result ----------------------------------------------------------
def is_turn_in_place(result: SimulationResult) -> bool:
    """Whether the robot's path is (nearly) a point: the XY plot would show a dot."""
    x, y = result["x"], result["y"]
    extent = math.hypot(float(np.nanmax(x) - np.nanmin(x)), float(np.nanmax(y) - np.nanmin(y)))
    return extent < POINT_PATH_M and "x_ref" not in result


def draw_path(ax: Axes, result: SimulationResult) -> dict[str, list]:
    """XY plane: true path, odometry estimate (diff drive), reference and target, start."""
    lines = {"x": ax.plot(result["x"], result["y"], color="C0", label="true path")}
    if "x_odo" in result:
        lines["x_odo"] = ax.plot(result["x_odo"], result["y_odo"], "--", color="C1",
                                 label="odometry estimate")
    if "x_ref" in result:
        lines["x_ref"] = ax.plot(result["x_ref"][1:], result["y_ref"][1:], ":", color="k",
                                 label="reference")
        ax.plot(result["x_ref"][-1], result["y_ref"][-1], "k+", markersize=12, mew=2,
                label="target")
    ax.plot(result["x"][0], result["y"][0], "o", color="tab:green", label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("path in the plane")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    legend(ax, outside=False)
    return lines


def draw_heading(ax: Axes, result: SimulationResult) -> dict[str, list]:
    """Heading over time [deg], unwrapped (a turn in place shows its whole rotation)."""
    t = result.t
    lines = {"theta": ax.plot(t, np.degrees(np.unwrap(result["theta"])), color="C0",
                              label="true heading")}
    if "theta_odo" in result:
        lines["theta_odo"] = ax.plot(t, np.degrees(np.unwrap(result["theta_odo"])), "--",
                                     color="C1", lw=1.0, label="odometry heading")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("heading [deg]")
    ax.set_title("heading (unwrapped)")
    ax.grid(True, alpha=0.3)
    legend(ax, outside=False)
    return lines


def draw_speed(ax: Axes, result: SimulationResult) -> dict[str, list]:
    """Wheel speeds (true, measured, reference; one colour per wheel) or the car's speed [m/s]."""
    t = result.t
    lines: dict[str, list] = {}
    if "v_left_meas" in result:
        for side, colour in WHEEL_COLOURS.items():
            lines[f"v_{side}_true"] = ax.plot(t, result[f"v_{side}_true"], color=colour,
                                              label=f"{side} wheel, true")
            lines[f"v_{side}_meas"] = ax.plot(t, result[f"v_{side}_meas"], color=colour,
                                              lw=0.7, alpha=0.5,
                                              label=f"{side} wheel, measured")
            if f"v_{side}_ref" in result:
                lines[f"v_{side}_ref"] = ax.plot(t, result[f"v_{side}_ref"], ":", color=colour,
                                                 lw=1.2, label=f"{side} wheel, reference")
        ax.set_ylabel("wheel speed [m/s]")
        ax.set_title("wheel speeds")
    else:
        lines["v"] = ax.plot(t, result["v"], color="C0", label="v, true")
        if "v_ref" in result:
            lines["v_ref"] = ax.plot(t, result["v_ref"], ":", color="k", label="v, reference")
        ax.set_ylabel("speed [m/s]")
        ax.set_title("speed")
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    legend(ax)
    return lines


def draw_yaw_rate(ax: Axes, result: SimulationResult) -> dict[str, list]:
    t = result.t
    lines = {"omega": ax.plot(t, result["omega"], color="C0", label="omega, true")}
    if "omega_ref" in result:
        lines["omega_ref"] = ax.plot(t, result["omega_ref"], ":", color="k",
                                     label="omega, reference")
    if "omega_odo" in result:
        lines["omega_odo"] = ax.plot(t, result["omega_odo"], color="C1", lw=0.7, alpha=0.6,
                                     label="omega, odometry")
    ax.set_ylabel("yaw rate [rad/s]")
    ax.set_xlabel("t [s]")
    ax.set_title("yaw rate")
    ax.grid(True, alpha=0.3)
    legend(ax)
    return lines


def _shade(ax: Axes, t: np.ndarray, flag: np.ndarray, colour: str, label: str) -> None:
    on = np.nan_to_num(flag) > 0.5
    if np.any(on):
        ax.fill_between(t, 0, 1, where=on, step="post", color=colour, alpha=0.15, lw=0,
                        transform=ax.get_xaxis_transform(), label=label)


def draw_torque(ax: Axes, result: SimulationResult,
                limits: dict[str, float] | None = None) -> dict[str, list]:
    """Torque commands [N m], their limits (dashed) and the time at a limit (shaded)."""
    t = result.t
    limits = limits or {}
    lines: dict[str, list] = {}
    if "tau_left" in result:
        channels = [("tau_left", WHEEL_COLOURS["left"], "left wheel torque", "sat_left"),
                    ("tau_right", WHEEL_COLOURS["right"], "right wheel torque", "sat_right")]
    else:
        channels = [("tau", "C0", "drive torque", "sat")]
    for name, colour, label, sat in channels:
        lines[name] = ax.plot(t, result[name], color=colour, label=label)
        limit = limits.get(name, math.inf)
        if math.isfinite(limit):
            for sign in (1, -1):
                ax.axhline(sign * limit, ls="--", lw=0.8, color=colour,
                           label=f"{label} limit ±{limit:g} N m" if sign > 0 else None)
        if sat in result:
            _shade(ax, t, result[sat], colour, f"{label} at its limit")
    ax.set_ylabel("torque [N m]")
    ax.set_xlabel("t [s]")
    ax.set_title("torque commands")
    ax.grid(True, alpha=0.3)
    legend(ax)
    return lines


def draw_steering(ax: Axes, result: SimulationResult, limit_rad: float | None = None
                  ) -> dict[str, list]:
    """Steering command [deg] with its limit (dashed)."""
    lines = {"steering": ax.plot(result.t, np.degrees(result["steering"]), color="C2",
                                 label="steering")}
    if limit_rad is not None and math.isfinite(limit_rad):
        for sign in (1, -1):
            ax.axhline(sign * math.degrees(limit_rad), ls="--", lw=0.8, color="C2",
                       label=f"limit ±{math.degrees(limit_rad):.3g} deg" if sign > 0 else None)
    ax.set_ylabel("steering [deg]")
    ax.set_xlabel("t [s]")
    ax.set_title("steering command")
    ax.grid(True, alpha=0.3)
    legend(ax, outside=False)
    return lines


def draw_odometry_error(ax: Axes, result: SimulationResult) -> dict[str, list]:
    err = np.hypot(result["x"] - result["x_odo"], result["y"] - result["y_odo"])
    lines = {"odometry_error": ax.plot(result.t, 1000 * err, color="C1",
                                       label="position error")}
    ax.set_ylabel("odometry error [mm]")
    ax.set_xlabel("t [s]")
    ax.set_title(f"odometry error ({result.meta.get('encoder', '')} encoders)")
    ax.grid(True, alpha=0.3)
    return lines


def overview_panels(result: SimulationResult) -> list:
    """The panels of a run's overview, in order: path (a turn in place: heading instead),
    heading, odometry error (diff drive), speed, yaw rate, torque, steering (car)."""
    spin = is_turn_in_place(result)
    panels = [] if spin else [draw_path]
    panels.append(draw_heading)
    if "x_odo" in result:
        panels.append(draw_odometry_error)
    panels += [draw_speed, draw_yaw_rate, draw_torque]
    if "steering" in result:
        panels.append(draw_steering)
    return panels


def plot_result(result: SimulationResult, ax: Any = None) -> PlotHandles:
    """Overview of a run, one unit per panel (see ``overview_panels``): at most six panels.

    ``ax``: six axes (any shape) to draw on, unused ones are hidden; default a new figure.
    """
    panels = overview_panels(result)
    if ax is None:
        fig = new_figure(11.0, 10.0)
        axes = fig.subplots(3, 2).ravel()
    else:
        axes = np.asarray(ax, dtype=object).ravel()
        if axes.size < len(panels):
            from toolbox.errors import ToolboxError

            raise ToolboxError(f"plot(ax=...) needs {len(panels)} axes for this overview, got "
                               f"{axes.size}; or name signals: plot(['v', 'omega'], ax=ax)")
        fig = axes[0].get_figure()
    lines: dict[str, list] = {}
    for a, draw in zip(axes, panels, strict=False):
        lines.update(draw(a, result))
    for a in axes[len(panels):]:
        a.set_visible(False)
    name = result.meta.get("design", "simulation")
    fig.suptitle(f"{name}: {result.status.message}")
    if ax is None:
        finish(fig)
    return PlotHandles(fig, tuple(axes[:len(panels)]), lines)


def plot_signals(result: SimulationResult, names: list[str] | tuple[str, ...],
                 ax: Any = None) -> PlotHandles:
    """The named signals over time, one axes per unit (angles in degrees), sharing the time axis.

    ``ax``: one axes per unit, in the order the units first appear in ``names``.
    """
    from toolbox.errors import ToolboxError

    groups: dict[str, list[str]] = {}
    for n in names:
        if n not in result:
            result[n]  # raises the KeyError that lists the signals
        unit = result.units.get(n, "")
        groups.setdefault("deg" if unit == "rad" else unit, []).append(n)
    if ax is None:
        fig = new_figure(9.0, 2.2 + 2.0 * len(groups))
        axes = np.atleast_1d(fig.subplots(len(groups), 1, sharex=True))
    else:
        axes = np.atleast_1d(np.asarray(ax, dtype=object)).ravel()
        if axes.size != len(groups):
            raise ToolboxError(f"plot(ax=...) got {axes.size} axes for {len(groups)} units "
                               f"({', '.join(u or '1' for u in groups)}): one axes per unit")
        fig = axes[0].get_figure()
    lines: dict[str, list] = {}
    for a, (unit, members) in zip(axes, groups.items(), strict=True):
        for n in members:
            y = np.degrees(result[n]) if unit == "deg" else result[n]
            lines[n] = a.plot(result.t, y, label=n)
        a.set_ylabel(f"[{unit}]" if unit and unit != "1" else "value")
        a.grid(True, alpha=0.3)
        legend(a)
    axes[-1].set_xlabel("t [s]")
    if ax is None:
        for a in axes[:-1]:
            a.set_xlabel("")
        finish(fig)
    return PlotHandles(fig, tuple(axes), lines)


def scenario_figure(reference: Any, start: tuple[float, float, float], duration: float
                    ) -> Figure:
    """What a design asks of its robot: the start pose and the target or path (position
    scenarios), or the speed references over the run (speed scenarios)."""
    fig = new_figure(5.0, 4.0)
    ax = fig.subplots()
    points = getattr(reference, "points", None)
    target = getattr(reference, "target", None)
    if points is not None or target is not None:
        poly = np.array([start[:2], *(points if points is not None else [target])], dtype=float)
        ax.plot(poly[:, 0], poly[:, 1], "k:", label="reference")
        ax.plot(poly[-1, 0], poly[-1, 1], "k+", ms=12, mew=2, label="target")
        ax.quiver([start[0]], [start[1]], [math.cos(start[2])], [math.sin(start[2])],
                  color="tab:green", angles="xy", label="start pose")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title("scenario: reach the target")
    else:
        t = np.array([0.0, duration])
        fields = [(n, getattr(reference, n)) for n in ("v_left", "v_right", "v", "omega")
                  if getattr(reference, n, None) is not None]
        for name, value in fields:
            unit = "rad/s" if name == "omega" else "m/s"
            ax.plot(t, [value, value], label=f"{name} = {value:g} {unit}")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("reference [m/s, rad/s]")
        ax.set_title("scenario: speed steps")
    ax.grid(True, alpha=0.3)
    legend(ax, outside=False)
    return finish(fig)
