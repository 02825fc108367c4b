"""Step characteristics: the one definition of overshoot, settling and steady-state error.

Every user of a step metric reads it from here: the figures and the tuner's linear loop step
(``step_info`` of one response, python-control's definitions), the scenario requirements of
``toolbox check`` and the goals of ``toolbox design --overshoot/--settling`` on a speed scenario
(``step_metrics`` of the design's run: the designer calls the judge's function on the same run,
``tuning.scenario_step``), and the sweeps (``step_metrics_batch``, the same numbers for many
robots at once). One rule for a response that has not settled by its end: its settling time is
``inf`` (it does not settle within the run); metrics that do not exist (a zero final value, a
non-finite response) are NaN.

The scenario requirements judge the true speed the plant reaches (``speed_channels``), not the
speed the encoders measure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from toolbox.sim.references import BodySpeedReference, WheelSpeedReference

if TYPE_CHECKING:
    from toolbox.design.schema import Design
    from toolbox.sim.results import SimulationResult


@dataclass(frozen=True)
class StepInfo:
    """Step characteristics, as python-control's ``step_info`` defines them, relative to the
    final value ``final`` (NaN where one does not exist; a settling time of inf: not settled
    within the run)."""

    amplitude: float  # the step asked for [unit of the signal]
    final: float  # the value the response settles at
    rise_start_s: float  # first time at 10 % of final
    rise_end_s: float  # first time at 90 % of final
    settling_time_s: float  # from then on within 2 % of final
    overshoot_pct: float
    peak: float
    peak_time_s: float

    @property
    def rise_time_s(self) -> float:
        return self.rise_end_s - self.rise_start_s


def step_info(t: np.ndarray, y: np.ndarray, final: float, amplitude: float | None = None,
              band: float = 0.02, rise: tuple[float, float] = (0.1, 0.9)) -> StepInfo:
    """Rise time (``rise`` fractions of ``final``), settling time (within ``band`` of
    ``final``), overshoot [%] and peak of the response ``y(t)`` (python-control's definitions)."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    nan = math.nan
    amplitude = final if amplitude is None else amplitude
    if not (math.isfinite(final) and final != 0 and np.all(np.isfinite(y))):
        return StepInfo(amplitude, final, nan, nan, nan, nan, nan, nan)
    sign = math.copysign(1.0, final)
    ys = sign * y
    fin = abs(final)
    lo = np.flatnonzero(ys >= rise[0] * fin)
    hi = np.flatnonzero(ys >= rise[1] * fin)
    t0 = float(t[lo[0]]) if lo.size else nan
    t1 = float(t[hi[0]]) if hi.size else nan
    outside = np.flatnonzero(np.abs(y - final) > band * fin)
    if outside.size == 0:
        settle = float(t[0])
    elif outside[-1] == len(y) - 1:
        settle = math.inf
    else:
        settle = float(t[outside[-1] + 1])
    k = int(np.argmax(ys))
    overshoot = max(0.0, 100.0 * (ys[k] - fin) / fin)
    return StepInfo(amplitude, final, t0, t1, settle, overshoot, float(y[k]), float(t[k]))


def speed_channels(design: Design) -> list[tuple[str, str]]:
    """(signal, reference) pairs of a speed scenario, in the simulation result's names."""
    ref = design.reference
    if isinstance(ref, WheelSpeedReference):
        return [("v_left_true", "v_left_ref"), ("v_right_true", "v_right_ref")]
    if isinstance(ref, BodySpeedReference):
        return [("v", "v_ref"), ("omega", "omega_ref")]
    return [("v", "v_ref")]


def step_metrics(result: SimulationResult, design: Design, band_pct: float = 2.0) -> dict:
    """Overshoot [%], settling time [s] into +-band_pct of the final reference, final error."""
    t = result.t
    overshoot, settling, sse = 0.0, 0.0, 0.0
    for sig, refname in speed_channels(design):
        y, r = result[sig], result[refname]
        target = float(r[-1])
        sse = max(sse, abs(float(y[-1]) - target))
        if target == 0:
            continue
        sign = math.copysign(1.0, target)
        overshoot = max(overshoot, 100 * max(0.0, (np.nanmax(sign * y) - abs(target))
                                             / abs(target)))
        outside = np.flatnonzero(np.abs(y - target) > band_pct / 100 * abs(target))
        if outside.size and outside[-1] == len(y) - 1:
            settling = math.inf
        elif outside.size:
            settling = max(settling, float(t[outside[-1] + 1]))
    unit = "m/s" if not isinstance(design.reference, BodySpeedReference) else "m/s or rad/s"
    return {"overshoot_pct": overshoot, "settling_time_s": settling, "steady_state_error": sse,
            "unit": unit}


def step_metrics_batch(series: np.ndarray, signals: tuple[str, ...],
                       channels: tuple[tuple[str, str], ...], dt: float, band_pct: float
                       ) -> dict[str, np.ndarray]:
    """``step_metrics`` for many robots: series[signal, robot, step] holds
    rows 1..N of the run; row 0 (the robot at rest, references NaN) is put back here."""
    n_rob, n_steps = series.shape[1], series.shape[2]
    t = np.arange(n_steps + 1) * dt
    overshoot = np.zeros(n_rob)
    settling = np.zeros(n_rob)
    sse = np.zeros(n_rob)
    for sig, ref in channels:
        y = np.concatenate([np.zeros((n_rob, 1)), series[signals.index(sig)]], axis=1)
        target = series[signals.index(ref)][:, -1]
        sse = np.maximum(sse, np.abs(y[:, -1] - target))
        nonzero = target != 0
        sign = np.where(target < 0, -1.0, 1.0)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):  # diverged robots
            peak = np.nanmax(sign[:, None] * y, axis=1)
            over = 100 * np.maximum(0.0, (peak - np.abs(target)) / np.abs(target))
        overshoot = np.where(nonzero, np.maximum(overshoot, over), overshoot)
        outside = np.abs(y - target[:, None]) > band_pct / 100 * np.abs(target)[:, None]
        any_out = outside.any(axis=1)
        last = n_steps - np.argmax(outside[:, ::-1], axis=1)  # index of the last outside row
        this = np.where(~any_out, 0.0,
                        np.where(last == n_steps, math.inf, t[np.minimum(last + 1, n_steps)]))
        settling = np.where(nonzero, np.maximum(settling, this), settling)
    return {"max_overshoot_pct": overshoot, "settling_time_s": settling,
            "steady_state_error": sse}
