"""The metrics of one run of a position scenario (polar+PID or the MPC), for ``toolbox compare``
and the scenario requirements of ``toolbox check``.

Definitions (SI units; ``nan`` where a metric does not apply, ``None`` in JSON):
- target: the scenario's final point (the point, the line's end, the path's last corner);
- ``reach_time_s``: the first time after which the true position stays within
  ``tolerance`` [m] of the target to the end of the run (nan: it never settles there);
- ``final_position_error_m`` / ``..._odometry_m``: distance from the target at the end, of
  the true position / of the position the odometry believes (Ackermann: no odometry, the true
  pose is what its controllers read, so both are equal);
- ``final_heading_error_rad`` (and ``_odometry``): final heading minus the direction of the
  reference's last segment (start -> point, start -> line end, last path segment), wrapped;
- trajectories only: ``max_cross_track_m`` (distance of the true position from the reference
  polyline) and ``max_lag_m`` (largest along-track distance behind the moving reference point);
- ``peak_torque_Nm``, ``rms_torque_Nm`` (over time and every torque channel), and
  ``saturation_time_s``: time with any torque command at its limit (|tau| >= limit - 1e-9);
- Ackermann: ``steering_rms_rad`` and ``steering_travel_rad`` (sum of |change| of the command);
  a steering rate is the change between consecutive commands over the controller's period;
- ``constraint_violations`` = ``input_violations`` + ``state_violations``: control steps where
  a command (torque, steering, steering rate) or the true state (speed, yaw rate) breaks the
  MPC's declared limits by more than 1e-9, both runs judged against the same limits;
  ``max_input_violation`` / ``max_state_violation`` the largest excess (unit of the limit).
  The MPC bounds its predicted states at its samples only, on the nominal model, so the plant
  may exceed a state limit by the prediction error (e.g. 3e-5 m/s on the seed-Euler plant);
- per command channel c (``tau`` / ``steering``; ``tau_left`` / ``tau_right``), from the
  commands at the controller's own period (the MPC's T; polar+PID's dt):
  ``tv_<c>`` the total variation sum |u_{k+1} - u_k| (unit of c), and ``chatter_<c>_per_s``
  the reversals of the command increment per second: of the increments u_{k+1} - u_k larger
  than ``CHATTER_BAND`` (5 %) of the channel's range (twice its limit), smaller ones being
  noise, the number of sign changes from one to the next within ``CHATTER_GAP`` (2) samples,
  divided by the duration (a bang-bang command reverses at every sample; a smooth manoeuvre
  turns through small increments and does not count); ``chatter_per_s`` the
  largest over the channels, and ``chattering`` = 1 when it exceeds ``CHATTER_LIMIT``
  (1 reversal per second; measured: a chattering RTI 1.5 to 9 /s, smooth runs at most 0.7 /s);
- oscillation (``analysis/oscillation.py``; the outer loop judged, issue 21), per signal s
  (Ackermann: the ``steering`` command and the yaw rate ``omega``; differential drive: the
  polar's ``omega_ref`` command where it runs and the yaw rate ``omega``), from every
  simulation step: ``oscillation_<s>_per_s`` the swings of at least 10 % of the signal's range
  per second in the worst 2 s window (turning points with a 5 % hysteresis, so quantisation
  noise and a single overshoot never count), ``oscillation_<s>_max_swing_pct`` the largest
  swing in % of the range (lock to lock: 100 %); ``oscillation_per_s`` the largest rate and
  ``oscillating`` = 1 when it exceeds ``OSCILLATION_LIMIT`` (1 swing per second). The range
  (``oscillation_spans``): twice the steering limit; twice the polar's ``w_max``; for the
  car's yaw rate twice v_max tan(steering limit) / wheelbase (v_max: the polar's, else the
  MPC's speed limit); where none is declared, twice the largest |value| of the run;
- named limits (``LIMIT_UNITS``): ``excess_<limit>`` the largest excess of the plant over
  the declared limit at any simulation step (unit of the limit, 0 when held) and
  ``excess_<limit>_of_limit_pct`` that excess in % of the limit;
- MPC only: ``solve_time_{median,p95,p99,max}_ms`` (the solver) and ``step_time_*`` (the whole
  controller call, reference and Python included) against ``period_ms``, ``deadline_misses``
  (controller calls longer than the period), ``failed_solves``, ``fallback_shifted`` and
  ``fallback_polar``; the RTI convergence figure ``converged_pct`` (samples whose iterations
  met the convergence test, ``rti.py``), ``iterations_mean`` / ``iterations_max``, and
  ``not_converged`` = 1 when ``converged_pct`` < ``CONVERGED_MIN_PCT`` (95 %).
Metrics that do not apply are ``nan`` here, ``None`` in JSON, ``n/a`` in the table.
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING

import numpy as np

from toolbox.analysis.limit_excess import run_excess
from toolbox.analysis.oscillation import OSCILLATION_LIMIT, Oscillation, oscillation
from toolbox.design.bindings import (
    INPUT_LIMITS,
    command_channels,
    declared_for,
    mpc_limits,
    run_torque_limit,
)
from toolbox.sim.references import LineReference, PathReference, PointReference

if TYPE_CHECKING:
    from toolbox.design.schema import Design
    from toolbox.mpc.settings import MpcSettings
    from toolbox.sim.results import SimulationResult

DEFAULT_TOLERANCE = 0.01  # m


EPS = 1e-9


CHATTER_BAND = 0.05       # fraction of a channel's range below which an increment is noise


CHATTER_LIMIT = 1.0       # reversals per second above which a run is flagged as chattering


CHATTER_GAP = 2           # samples: the most between the two increments of one reversal


CONVERGED_MIN_PCT = 95.0  # RTI samples converged below which a run is flagged


LIMIT_UNITS = {"torque": "N m", "speed_max": "m/s", "speed_min": "m/s", "omega": "rad/s",
               "steering": "rad", "steering_rate": "rad/s"}


def reference_polyline(design: Design) -> np.ndarray:
    """Vertices of the reference: start -> target, or start -> every path corner."""
    start = design.simulation.start[:2]
    ref = design.reference
    if isinstance(ref, PathReference):
        return np.array([start, *ref.points], dtype=float)
    if isinstance(ref, (PointReference, LineReference)):
        return np.array([start, ref.target], dtype=float)
    raise ValueError("no position reference")


def _distance_to_polyline(px: np.ndarray, py: np.ndarray, poly: np.ndarray) -> np.ndarray:
    best = np.full(px.shape, np.inf)
    for a, b in itertools.pairwise(poly):
        d = b - a
        length2 = float(d @ d)
        if length2 == 0.0:
            s = np.zeros_like(px)
        else:
            s = np.clip(((px - a[0]) * d[0] + (py - a[1]) * d[1]) / length2, 0.0, 1.0)
        best = np.minimum(best, np.hypot(px - (a[0] + s * d[0]), py - (a[1] + s * d[1])))
    return best


def _segment_direction(xr: np.ndarray, yr: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Unit direction of the polyline segment nearest to each reference point, (n, 2)."""
    dirs = np.zeros((len(xr), 2))
    best = np.full(xr.shape, np.inf)
    for a, b in itertools.pairwise(poly):
        d = b - a
        length = float(np.hypot(*d))
        if length == 0.0:
            continue
        u = d / length
        s = np.clip((xr - a[0]) * u[0] + (yr - a[1]) * u[1], 0.0, length)
        dist = np.hypot(xr - (a[0] + s * u[0]), yr - (a[1] + s * u[1]))
        closer = dist < best - 1e-12
        dirs[closer] = u
        best = np.where(closer, dist, best)
    return dirs


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def run_metrics(design: Design, result: SimulationResult, settings: MpcSettings,
                tolerance: float) -> dict[str, float]:
    """The metrics of one run (see the module docstring)."""
    poly = reference_polyline(design)
    target = poly[-1]
    seg = poly[-1] - poly[-2]
    final_dir = math.atan2(seg[1], seg[0]) if np.hypot(*seg) > 0 else 0.0
    t = result.t
    dt = design.simulation.dt
    x, y = result["x"], result["y"]
    xo, yo, tho = ((result["x_odo"], result["y_odo"], result["theta_odo"]) if "x_odo" in result
                   else (x, y, result["theta"]))
    dist = np.hypot(x - target[0], y - target[1])
    outside = np.nonzero(dist > tolerance)[0]
    if len(outside) == 0:
        reach = 0.0
    elif outside[-1] == len(dist) - 1:
        reach = math.nan
    else:
        reach = float(t[outside[-1] + 1])
    m: dict[str, float] = {
        "reach_time_s": reach,
        "final_position_error_m": float(dist[-1]),
        "final_position_error_odometry_m": float(math.hypot(xo[-1] - target[0],
                                                            yo[-1] - target[1])),
        "final_heading_error_rad": _wrap(float(result["theta"][-1]) - final_dir),
        "final_heading_error_odometry_rad": _wrap(float(tho[-1]) - final_dir),
    }
    if isinstance(design.reference, (LineReference, PathReference)):
        m["max_cross_track_m"] = _peak(_distance_to_polyline(x[1:], y[1:], poly))
        xr, yr = result["x_ref"][1:], result["y_ref"][1:]
        u = _segment_direction(xr, yr, poly)
        along = (x[1:] - xr) * u[:, 0] + (y[1:] - yr) * u[:, 1]
        m["max_lag_m"] = max(0.0, _peak(-along)) if along.size else math.nan
    else:
        m["max_cross_track_m"] = math.nan
        m["max_lag_m"] = math.nan
    torque_names = ("tau",) if design.kind == "ackermann" else ("tau_left", "tau_right")
    torques = np.array([result[n][1:] for n in torque_names])
    m["peak_torque_Nm"] = _peak(np.abs(torques))
    m["rms_torque_Nm"] = math.sqrt(_mean(torques ** 2))
    limit = run_torque_limit(design, result.meta.get("controller", ""))
    if math.isfinite(limit):
        at_limit = np.any(np.abs(torques) >= limit - EPS, axis=0)
        m["saturation_time_s"] = float(np.sum(at_limit) * dt)
    else:
        m["saturation_time_s"] = 0.0
    if design.kind == "ackermann":
        steer = result["steering"][1:]
        m["steering_rms_rad"] = math.sqrt(_mean(steer ** 2))
        m["steering_travel_rad"] = float(np.sum(np.abs(np.diff(np.concatenate([[0.0],
                                                                              steer])))))
    n_in, n_state, worst_in, worst_state, named = _violations(design, result)
    m["constraint_violations"] = float(n_in + n_state)
    m["input_violations"] = float(n_in)
    m["state_violations"] = float(n_state)
    m["max_input_violation"] = worst_in
    m["max_state_violation"] = worst_state
    m.update(named)
    m.update(command_smoothness(design, result))
    m.update(oscillation_metrics(run_oscillation(design, result)))
    m.update(_timing(result, settings))
    return m


OSCILLATION_UNITS = {"steering": "rad", "omega": "rad/s", "omega_ref": "rad/s"}


def oscillation_spans(design: Design, result: SimulationResult) -> dict[str, float]:
    """The range [unit of the signal] each oscillating signal is judged against (module
    docstring), for the signals the run has."""
    polar = design.polar
    out: dict[str, float] = {}

    def observed(name: str) -> float:
        a = np.asarray(result[name][1:], dtype=float)
        a = a[np.isfinite(a)]
        return 2.0 * float(np.max(np.abs(a))) if a.size else math.nan

    if design.kind == "ackermann":
        steer = command_channels(design)["steering"]
        out["steering"] = 2.0 * steer if math.isfinite(steer) else observed("steering")
        v_max = polar.v_max if polar is not None else math.nan
        if not math.isfinite(v_max) and design.mpc is not None:
            lim = mpc_limits(design)
            v_max = max(abs(lim.speed_max), abs(lim.speed_min))
        wheelbase = design.robot.nominal.wheelbase
        yaw = v_max * math.tan(min(abs(steer), 1.5)) / wheelbase
        out["omega"] = 2.0 * yaw if math.isfinite(yaw) and yaw > 0 else observed("omega")
    else:
        w_max = polar.w_max if polar is not None else math.nan
        if "omega_ref" in result:
            out["omega_ref"] = 2.0 * w_max if math.isfinite(w_max) else observed("omega_ref")
        out["omega"] = 2.0 * w_max if math.isfinite(w_max) else observed("omega")
    return {k: v for k, v in out.items() if k in result and math.isfinite(v) and v > 0}


def run_oscillation(design: Design, result: SimulationResult) -> dict[str, Oscillation]:
    """The oscillation of each signal of the run (module docstring), at every simulation step
    (a command held over the MPC's period gives plateaus, which are no turning points)."""
    return {name: oscillation(result.t[1:], result[name][1:], span)
            for name, span in oscillation_spans(design, result).items()}


def oscillation_metrics(osc: dict[str, Oscillation]) -> dict[str, float]:
    """``oscillation_<s>_per_s``, ``oscillation_<s>_max_swing_pct``, the worst rate
    ``oscillation_per_s`` and the ``oscillating`` flag (module docstring)."""
    out: dict[str, float] = {}
    for name, o in osc.items():
        out[f"oscillation_{name}_per_s"] = o.rate_per_s
        out[f"oscillation_{name}_max_swing_pct"] = o.max_swing_pct
    worst = max((o.rate_per_s for o in osc.values()), default=0.0)
    out["oscillation_per_s"] = worst
    out["oscillating"] = float(worst > OSCILLATION_LIMIT)
    return out


def worst_oscillation(osc: dict[str, Oscillation]) -> tuple[str, Oscillation] | None:
    """The signal with the largest rate (ties: the largest swing); None without signals."""
    if not osc:
        return None
    name = max(osc, key=lambda k: (osc[k].rate_per_s, osc[k].max_swing_pct))
    return name, osc[name]


def command_smoothness(design: Design, result: SimulationResult) -> dict[str, float]:
    """Per channel total variation and chatter figure (module docstring), the largest chatter
    figure and the ``chattering`` flag, of the commands at the controller's own period."""
    step = 1
    if result.meta.get("controller") == "mpc":
        step = design.mpc.period_steps(design.simulation.dt)
    duration = float(result.t[-1] - result.t[0]) if len(result.t) > 1 else math.nan
    out: dict[str, float] = {}
    worst = 0.0
    for name, limit in command_channels(design).items():
        u = result[name][1::step]
        u = u[np.isfinite(u)]
        du = np.diff(u)
        out[f"tv_{name}"] = float(np.sum(np.abs(du)))
        band = CHATTER_BAND * 2 * limit if math.isfinite(limit) else \
            CHATTER_BAND * 2 * float(np.max(np.abs(u), initial=0.0))
        idx = np.nonzero(np.abs(du) > band)[0]
        big = du[idx]
        # a reversal within CHATTER_GAP samples: a slow manoeuvre (brake, then accelerate)
        # turns through small increments and is not chatter
        rev = int(np.sum((big[1:] * big[:-1] < 0) & (np.diff(idx) <= CHATTER_GAP)))
        rate = rev / duration if duration > 0 else math.nan
        out[f"chatter_{name}_per_s"] = rate
        worst = max(worst, rate)
    out["chatter_per_s"] = worst
    out["chattering"] = float(worst > CHATTER_LIMIT)
    return out


def run_smoothness(design: Design, result: SimulationResult) -> dict[str, float]:
    """The chatter figure and the convergence figure of any run of ``design`` (its own
    polar+PID loop: 100 % converged, nothing iterates), for ``toolbox check``."""
    out = command_smoothness(design, result)
    log = result.meta.get("controller_log")
    out["converged_pct"] = 100.0 if not log else \
        100.0 * float(np.mean([bool(e.get("converged", True)) for e in log]))
    return out


def _violations(design: Design, result: SimulationResult
                ) -> tuple[int, int, float, float, dict[str, float]]:
    """(input violations, state violations, largest input excess, largest state excess,
    {excess_<limit>, excess_<limit>_of_limit_pct} per named limit): every run judged against
    the MPC's limits (``design.bindings.mpc_limits``), by ``analysis.limit_excess``."""
    period = design.mpc.period if result.meta.get("controller") == "mpc" \
        else design.simulation.dt
    limits = declared_for(mpc_limits(design), design.kind, period)
    worst, per_step = run_excess(limits, result, design.simulation.dt)
    named: dict[str, float] = {}
    for lim in limits:
        named[f"excess_{lim.name}"], named[f"excess_{lim.name}_of_limit_pct"] = worst[lim.name]
    out = []
    for inputs in (True, False):
        rows = [per_step[lim.name] for lim in limits if (lim.name in INPUT_LIMITS) == inputs]
        if not rows or rows[0].size == 0:  # none declared, or a run that stopped at once
            out.append((0, 0.0))
            continue
        ex = np.vstack(rows).max(axis=0)
        out.append((int(np.sum(ex > EPS)), max(0.0, _peak(ex))))
    return out[0][0], out[1][0], out[0][1], out[1][1], named


def _timing(result: SimulationResult, settings: MpcSettings) -> dict[str, float]:
    log = result.meta.get("controller_log")
    keys = ("solve_time_median_ms", "solve_time_p95_ms", "solve_time_p99_ms",
            "solve_time_max_ms", "step_time_median_ms", "step_time_p95_ms",
            "step_time_p99_ms", "step_time_max_ms", "period_ms", "deadline_misses",
            "failed_solves", "fallback_shifted", "fallback_polar", "converged_pct",
            "iterations_mean", "iterations_max", "not_converged")
    if not log:
        return dict.fromkeys(keys, math.nan)
    solve = 1e3 * np.array([e["solve_time_s"] for e in log])
    step = 1e3 * np.array([e["step_time_s"] for e in log])
    period_ms = 1e3 * settings.period
    sources = [e["source"] for e in log]
    converged = np.array([bool(e.get("converged", True)) for e in log])
    iters = np.array([e["iterations"] for e in log], dtype=float)
    conv_pct = 100.0 * float(np.mean(converged))
    return {
        "solve_time_median_ms": float(np.median(solve)),
        "solve_time_p95_ms": float(np.percentile(solve, 95)),
        "solve_time_p99_ms": float(np.percentile(solve, 99)),
        "solve_time_max_ms": float(np.max(solve)),
        "step_time_median_ms": float(np.median(step)),
        "step_time_p95_ms": float(np.percentile(step, 95)),
        "step_time_p99_ms": float(np.percentile(step, 99)),
        "step_time_max_ms": float(np.max(step)),
        "period_ms": period_ms,
        "deadline_misses": float(np.sum(step > period_ms)),
        "failed_solves": float(sum(s != "mpc" for s in sources)),
        "fallback_shifted": float(sources.count("shifted_plan")),
        "fallback_polar": float(sources.count("polar")),
        "converged_pct": conv_pct,
        "iterations_mean": float(np.mean(iters)),
        "iterations_max": float(np.max(iters)),
        "not_converged": float(conv_pct < CONVERGED_MIN_PCT),
    }


def _peak(a: np.ndarray) -> float:
    """The largest non-NaN value; NaN for an empty or all-NaN array (a run that stopped at
    once), without NumPy's warning or error."""
    a = np.asarray(a, dtype=float)
    a = a[~np.isnan(a)]
    return float(a.max()) if a.size else math.nan


def _mean(a: np.ndarray) -> float:
    a = np.asarray(a, dtype=float)
    a = a[~np.isnan(a)]
    return float(a.mean()) if a.size else math.nan
