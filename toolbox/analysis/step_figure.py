"""The step figure of a loop: the linear prediction over the simulated run, with rise time
(10-90 %), settling time (2 %) and overshoot drawn from ``step_metrics.step_info``, the numbers
the report's table shows; the step amplitude stated (conventions: ``analysis/plots.py``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from toolbox.analysis.loops import Loop, StateSpaceData, design_loops
from toolbox.analysis.plots import VIEW_COLOURS, unstable_bases
from toolbox.analysis.step_metrics import StepInfo, step_info
from toolbox.figures import finish, legend, new_figure

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from toolbox.design import Design


@dataclass(frozen=True)
class StepChannel:
    """One channel of the step figure: its signal, the prediction and the simulation."""

    label: str
    unit: str
    t: np.ndarray
    linear: np.ndarray
    simulated: np.ndarray  # true speed
    measured: np.ndarray  # what the loop measures (encoders); the true speed for the car
    linear_info: StepInfo
    simulated_info: StepInfo
    scaled: bool = False  # the step was made smaller to keep the torque below its limit


STEP_SETTLING_TIMES = 4.0  # the figure spans this many settling times of the prediction
STEP_MAX_S = 60.0


def _linear_settling(ss: StateSpaceData, r: np.ndarray, dt: float) -> float:
    """Settling time [s] of the linear prediction (NaN: unstable or not settled in 60 s)."""
    n = 512
    while n * dt <= 2 * STEP_MAX_S:
        with np.errstate(all="ignore"):
            ys = ss.closed_loop_response(r, n)
        if not np.all(np.isfinite(ys)) or np.max(np.abs(ys)) > 1e6 * (1 + np.max(np.abs(r))):
            return math.nan
        t = np.arange(n) * dt
        worst = 0.0
        for i in range(ys.shape[1]):
            if r[i] == 0:
                continue
            info = step_info(t, ys[:, i], float(r[i]))
            if math.isnan(info.settling_time_s) or info.settling_time_s > 0.5 * t[-1]:
                worst = math.inf
                break
            worst = max(worst, info.settling_time_s)
        if math.isfinite(worst):
            return worst
        n *= 4
    return math.nan


STEP_SATURATION_TRIES = 10  # halvings of the step that keep its torque off the PID's limit
STEP_PEAK_TORQUE = 0.8  # a scaled step aims its peak torque at this fraction of the limit


def _saturated(sim, kind: str) -> float:
    """Fraction of the run with a torque command at its limit (the loop is then not linear)."""
    names = ("sat",) if kind == "ackermann" else ("sat_left", "sat_right")
    # row 0 of a command log is NaN: no command has been computed before the first step
    flags = [f[np.isfinite(f)] for f in (np.asarray(sim[n]) for n in names if n in sim)]
    return max((float(np.mean(f != 0)) for f in flags if f.size), default=0.0)


def _peak_torque_ratio(sim, design: Design) -> float:
    """Largest |torque command| of the run over its limit (0 without a limit)."""
    gains = design.speed_pid if design.kind == "ackermann" else design.wheel_pid
    if gains is None or not math.isfinite(gains.limit):
        return 0.0
    names = ("tau",) if design.kind == "ackermann" else ("tau_left", "tau_right")
    with np.errstate(all="ignore"):
        peak = max(float(np.nanmax(np.abs(sim[n]))) for n in names if n in sim)
    return peak / gains.limit if math.isfinite(peak) else 0.0


def step_data(loop: Loop | None, design: Design) -> list[StepChannel]:
    """Linear prediction of the implemented loop and the simulated response (the design's own
    mode, integrator and encoder) to a speed step, over a few settling times. ``loop``: the
    design's ``speed`` (car) or ``wheels`` loop (None: built here).

    The step is the scenario's own speed where it has one (else 1 m/s for the car, 0.5 m/s per
    wheel); when its torque command reaches the PID's limit the loop is not the linear one the
    prediction describes, so the step is scaled down until it is not (its peak torque then at
    80 % of the limit)."""
    from toolbox.sim.references import CarSpeedReference, WheelSpeedReference
    from toolbox.sim.simulator import simulate

    dt = design.simulation.dt
    if design.kind == "ackermann":
        base = np.array([design.reference.v if isinstance(design.reference, CarSpeedReference)
                         else 1.0])
        ss = (loop or design_loops(design)["speed"]).implemented_ss
        names = [("v", "v", "speed")]

        def make(r: np.ndarray, duration: float):
            return simulate(design.closed_loop(reference=CarSpeedReference(float(r[0]))),
                            duration)
    else:
        base = np.array((design.reference.v_left, design.reference.v_right) if isinstance(
            design.reference, WheelSpeedReference) else (0.5, 0.5))
        ss = (loop or design_loops(design)["wheels"]).implemented_ss
        names = [("v_left_true", "v_left_meas", "left wheel"),
                 ("v_right_true", "v_right_meas", "right wheel")]

        def make(r: np.ndarray, duration: float):
            return simulate(design.closed_loop(reference=WheelSpeedReference(
                float(r[0]), float(r[1]))), duration)
    settle = _linear_settling(ss, base, dt)
    span = STEP_SETTLING_TIMES * settle if math.isfinite(settle) else 2.0
    span = min(max(span, 40 * dt), STEP_MAX_S)
    duration = round(span / dt) * dt
    r, sim = base, make(base, duration)
    tries = 0
    while (_saturated(sim, design.kind) > 0.0 or _peak_torque_ratio(sim, design) >= 1.0) \
            and tries < STEP_SATURATION_TRIES:
        r, sim, tries = r / 2, make(r / 2, duration), tries + 1
    ratio = _peak_torque_ratio(sim, design)
    if tries and 0.0 < ratio < STEP_PEAK_TORQUE:
        # below the limit the response is linear in the step: aim the peak at 80 % of it
        up = r * (STEP_PEAK_TORQUE / ratio)
        up_sim = make(up, duration)
        if _saturated(up_sim, design.kind) == 0.0:
            r, sim = up, up_sim
    with np.errstate(all="ignore"):
        ys = ss.closed_loop_response(r, len(sim.t))
    out = []
    for i, (true, meas, label) in enumerate(names):
        final = float(r[i])
        lin = ys[:, i]
        out.append(StepChannel(label, "m/s", sim.t, lin, sim[true], sim[meas],
                               step_info(sim.t, lin, final),
                               step_info(sim.t, sim[true], final), scaled=tries > 0))
    return out


def step_figure(loop: Loop, design: Design, fig: Figure | None = None,
                channels: list[StepChannel] | None = None) -> Figure:
    """The step response: linear prediction (dashed) over the simulated one (true speed solid,
    measured thin), with the prediction's rise time, settling time and peak marked."""
    channels = channels if channels is not None else step_data(loop, design)
    fig = fig or new_figure(10.0, 5.5)
    ax = fig.subplots()
    if len(channels) == 2 and _same_channel(*channels):  # a symmetric robot: draw it once
        channels = [replace(channels[0], label="each wheel")]
    amplitudes = ", ".join((f"{c.label} " if len(channels) > 1 else "")
                           + f"{c.linear_info.amplitude:g} {c.unit}" for c in channels)
    for k, c in enumerate(channels):
        colour = VIEW_COLOURS[k] if len(channels) > 1 else "C0"
        if not np.array_equal(c.measured, c.simulated, equal_nan=True):
            ax.plot(c.t, c.measured, color=colour, lw=0.6, alpha=0.45,
                    label=f"{c.label}, simulated (measured)")
        ax.plot(c.t, c.simulated, color=colour, lw=1.6, label=f"{c.label}, simulated (true)")
        ax.plot(c.t, c.linear, "--", color="k" if len(channels) == 1 else colour, lw=1.2,
                label=f"{c.label}, linear prediction")
        _mark_step(ax, c, colour)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("speed [m/s]")
    ax.grid(True, alpha=0.3)
    legend(ax, outside=True)
    scaled = " (scaled below the torque limit)" if any(c.scaled for c in channels) else ""
    bad = "as implemented" in unstable_bases(loop)  # the prediction is the implemented loop's
    ax.set_title(f"Step of {amplitudes}{scaled}: loop {loop.name}, linear prediction vs "
                 "simulation" + (";\nclosed loop UNSTABLE (as implemented): the prediction "
                                 "diverges" if bad else ""))
    return finish(fig)


def _same_channel(a: StepChannel, b: StepChannel) -> bool:
    return all(np.allclose(x, y, rtol=1e-9, atol=1e-12, equal_nan=True)
               for x, y in ((a.linear, b.linear), (a.simulated, b.simulated),
                            (a.measured, b.measured)))


def _mark_step(ax: Axes, c: StepChannel, colour: str) -> None:
    info = c.linear_info
    who = "" if c.label in ("speed", "each wheel") else f" ({c.label})"
    if math.isfinite(info.rise_start_s) and math.isfinite(info.rise_end_s):
        ax.axvspan(info.rise_start_s, info.rise_end_s, color=colour, alpha=0.12, lw=0,
                   gid="step-rise", label=f"rise time 10-90 %{who}: "
                   f"{_seconds(info.rise_time_s)}")
    if math.isfinite(info.settling_time_s):
        ax.axvline(info.settling_time_s, color=colour, ls="-.", lw=1.0, gid="step-settling",
                   label=f"settling time 2 %{who}: {_seconds(info.settling_time_s)}")
        for sign in (1, -1):
            ax.axhline(info.final * (1 + sign * 0.02), color="0.6", lw=0.6, ls=":",
                       label="2 % band" if sign > 0 else None)
    if math.isfinite(info.peak_time_s) and info.overshoot_pct > 0:
        ax.plot(info.peak_time_s, info.peak, "v", color=colour, mec="k", ms=8, gid="step-peak",
                label=f"peak: overshoot {info.overshoot_pct:.3g} %{who}")


def _seconds(x: float) -> str:
    return f"{1000 * x:.3g} ms" if abs(x) < 1 else f"{x:.3g} s"
