"""The figures of a comparison: both paths over the reference, and the time histories."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from toolbox.analysis.run_metrics import reference_polyline
from toolbox.figures import finish, legend, new_figure
from toolbox.sim.plotting import is_turn_in_place

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from toolbox.workflows.compare import Comparison

RUNS = ("polar_pid", "mpc")  # the two controllers, in the order every table shows them
LABELS = {"polar_pid": "polar + PID", "mpc": "MPC"}


COLOURS = {"polar_pid": "C0", "mpc": "C1"}  # one colour per controller in every panel


def xy_figure(comparison: Comparison) -> Figure:
    """Both true paths (and odometry, dashed) over the reference polyline and targets; a turn
    in place (both paths a point) shows the headings over time instead."""
    fig = new_figure(7.0, 6.0)
    ax = fig.subplots()
    results = comparison.results
    if all(is_turn_in_place(results[run]) for run in RUNS):
        for run in RUNS:
            r = results[run]
            ax.plot(r.t, np.degrees(np.unwrap(r["theta"])), color=COLOURS[run],
                    label=f"{LABELS[run]} (true)")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("heading [deg]")
        ax.set_title(f"{comparison.design.name}: heading (the paths are a point)")
    else:
        poly = reference_polyline(comparison.design)
        ax.plot(poly[:, 0], poly[:, 1], "k:", lw=1, label="reference")
        ax.plot(poly[-1, 0], poly[-1, 1], "k+", markersize=12, mew=2, label="target")
        for run in RUNS:
            r = results[run]
            ax.plot(r["x"], r["y"], color=COLOURS[run], label=f"{LABELS[run]} (true)")
            if "x_odo" in r:
                ax.plot(r["x_odo"], r["y_odo"], "--", color=COLOURS[run], lw=0.8,
                        label=f"{LABELS[run]} (odometry)")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"{comparison.design.name}: paths")
        ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    legend(ax, outside=False)
    return finish(fig)

def time_figure(comparison: Comparison) -> Figure:
    """Speed [m/s], yaw rate [rad/s], torques [N m], steering [deg] (car) and distance to the
    target [m] over time, both runs: one unit per axis, one colour per controller (line styles
    tell the channels apart)."""
    design = comparison.design
    car = design.kind == "ackermann"
    panels = 5 if car else 4
    fig = new_figure(10.0, 2.3 * panels + 0.8)
    axes = fig.subplots(panels, 1, sharex=True)
    target = reference_polyline(design)[-1]
    ax_v, ax_w, ax_tau = axes[0], axes[1], axes[2]
    ax_steer = axes[3] if car else None
    ax_d = axes[-1]
    for run in RUNS:
        r, c, who = comparison.results[run], COLOURS[run], LABELS[run]
        t = r.t
        ax_v.plot(t, r["v"], color=c, label=who)
        ax_w.plot(t, r["omega"], color=c, label=who)
        if car:
            ax_tau.plot(t, r["tau"], color=c, label=who)
            ax_steer.plot(t, np.degrees(r["steering"]), color=c, label=who)
        else:
            ax_tau.plot(t, r["tau_left"], color=c, label=f"{who}, left wheel")
            ax_tau.plot(t, r["tau_right"], "--", color=c, lw=1.0, label=f"{who}, right wheel")
        ax_d.semilogy(t, np.maximum(np.hypot(r["x"] - target[0], r["y"] - target[1]), 1e-6),
                      color=c, label=who)
    ax_d.axhline(comparison.tolerance, color="k", ls=":", lw=1,
                 label=f"tolerance {comparison.tolerance:g} m")
    ax_v.set_ylabel("speed v [m/s]")
    ax_w.set_ylabel("yaw rate [rad/s]")
    ax_tau.set_ylabel("torque [N m]")
    if ax_steer is not None:
        ax_steer.set_ylabel("steering [deg]")
    ax_d.set_ylabel("distance to target [m]")
    ax_d.set_xlabel("t [s]")
    ax_v.set_title(f"{design.name}: polar + PID (blue) and MPC (orange)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        legend(ax)
    return finish(fig)
