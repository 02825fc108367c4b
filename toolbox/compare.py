"""Polar+PID against the MPC on the same design: same simulator, plant, encoders,
quantisation, odometry and limits; only the controller differs.

Metric definitions (SI units; ``nan`` where a metric does not apply, ``None`` in JSON):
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
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from toolbox.sim.references import LineReference, PathReference, PointReference
from toolbox.sim.results import SimulationResult

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from toolbox.design import Design

RUNS = ("polar_pid", "mpc")
DEFAULT_TOLERANCE = 0.01  # m
EPS = 1e-9
CHATTER_BAND = 0.05       # fraction of a channel's range below which an increment is noise
CHATTER_LIMIT = 1.0       # reversals per second above which a run is flagged as chattering
CHATTER_GAP = 2           # samples: the most between the two increments of one reversal
CONVERGED_MIN_PCT = 95.0  # RTI samples converged below which a run is flagged
LIMIT_UNITS = {"torque": "N m", "speed_max": "m/s", "speed_min": "m/s", "omega": "rad/s",
               "steering": "rad", "steering_rate": "rad/s"}


@dataclass(frozen=True)
class Comparison:
    """Both runs of one design and their metrics (``metrics[run][name]``).

    ``limits``: each declared limit as each controller is bound by it (``limit_table``);
    ``local``: the MPC's and the PID's local loop margins at the plant input and the MPC's
    latency budget (``toolbox.mpc_margins.local_analysis``); ``delay_cost``: with
    ``control.compute_delay``, per run what the delay costs (metric with the delay minus
    metric without it); ``violations``: per run, the named limits the plant broke."""

    design: Any
    results: dict[str, SimulationResult]
    metrics: dict[str, dict[str, float]]
    tolerance: float = DEFAULT_TOLERANCE
    notes: tuple[str, ...] = field(default=())
    limits: dict[str, dict[str, float | None]] = field(default_factory=dict)
    local: dict[str, Any] = field(default_factory=dict)
    delay_cost: dict[str, dict[str, float]] = field(default_factory=dict)

    @property
    def flags(self) -> dict[str, list[str]]:
        """Per run, what a reviewer must look at: chattering, not converged, a failed solve,
        a limit broken by more than 2 %."""
        out: dict[str, list[str]] = {}
        for run in RUNS:
            m = self.metrics[run]
            f = []
            if m.get("chattering") == 1:
                f.append(f"chattering ({m['chatter_per_s']:.3g} reversals/s > "
                         f"{CHATTER_LIMIT:g})")
            if m.get("not_converged") == 1:
                f.append(f"not converged ({m['converged_pct']:.3g} % of samples < "
                         f"{CONVERGED_MIN_PCT:g} %)")
            if m.get("failed_solves", 0) and math.isfinite(m["failed_solves"]):
                f.append(f"{int(m['failed_solves'])} failed solves")
            for v in self.violations(run):
                if v["excess_pct"] > 2.0:
                    f.append(f"{v['name']} limit broken by {v['excess']:.3g} {v['unit']} "
                             f"({v['excess_pct']:.3g} %)")
            out[run] = f
        return out

    def violations(self, run: str) -> list[dict[str, Any]]:
        """The named limits that the plant broke in ``run`` (excess > 1e-9)."""
        m = self.metrics[run]
        out = []
        for name, unit in LIMIT_UNITS.items():
            ex = m.get(f"excess_{name}", math.nan)
            if math.isfinite(ex) and ex > EPS:
                out.append({"name": name, "unit": unit, "excess": ex,
                            "excess_pct": m.get(f"excess_{name}_of_limit_pct", math.nan),
                            "limit": self.limits.get(name, {}).get(run)})
        return out

    def to_json(self) -> dict:
        """Everything the table shows, for scripts and the report: ``limits`` (the limits
        each controller is bound by), ``local_margins`` and ``latency`` (the MPC's local
        analysis), ``flags`` and ``violations`` per run, ``delay_cost``; every number that
        does not apply is None."""
        mpc = self.design.mpc
        return json_clean({
            "design": self.design.name,
            "path": str(self.design.path),
            "robot": self.design.kind,
            "tolerance_m": self.tolerance,
            "mpc": {"solver": mpc.solver, "qp_solver": mpc.resolved_qp_solver(),
                    "jit": "auto" if mpc.jit is None else mpc.jit, "horizon": mpc.horizon,
                    "period_s": mpc.period,
                    "compute_delay": mpc.compute_delay},
            "status": {run: self.results[run].status.message for run in RUNS},
            "limits": self.limits,
            "metrics": self.metrics,
            "flags": self.flags,
            "violations": {run: self.violations(run) for run in RUNS},
            "local_margins": self.local.get("margins", {}),
            "latency": self.local.get("latency", {}),
            "delay_cost": self.delay_cost,
            "notes": list(self.notes),
        })

    def table(self) -> str:
        """The limits, the metrics side by side, the local margins and latency budget, flags."""
        d = self.design
        lines = [f"{d.name}: polar+PID vs MPC ({d.mpc.solver}, N = {d.mpc.horizon}, "
                 f"T = {d.mpc.period:g} s, compute delay "
                 f"{'one period' if d.mpc.compute_delay else 'none'})",
                 f"  {'limit':32s} {'polar_pid':>14s} {'mpc':>14s}"]
        for name, by_run in self.limits.items():
            unit = LIMIT_UNITS.get(name, "")
            cells = [_fmt(_nan(by_run.get(run))) for run in RUNS]
            lines.append(f"  {name + ' [' + unit + ']':32s} {cells[0]:>14s} {cells[1]:>14s}")
        lines.append(f"  {'metric':32s} {'polar_pid':>14s} {'mpc':>14s}")
        names = list(dict.fromkeys(k for run in RUNS for k in self.metrics[run]))
        for name in names:
            cells = [_fmt(self.metrics[run].get(name, math.nan)) for run in RUNS]
            lines.append(f"  {name:32s} {cells[0]:>14s} {cells[1]:>14s}")
        for run, cost in self.delay_cost.items():
            for key, value in cost.items():
                lines.append(f"  delay cost {run}: {key} {_fmt(value)}")
        lines += local_lines(self.local)
        for run, fl in self.flags.items():
            lines.append(f"  flags {run}: {'; '.join(fl) if fl else 'none'}")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        """A notebook's view: the metrics side by side and both paths."""
        from toolbox.sim.notebook import html_summary

        names = list(dict.fromkeys(k for run in RUNS for k in self.metrics[run]))
        rows = [(n, *(self.metrics[run].get(n, math.nan) for run in RUNS)) for n in names]
        return html_summary(f"{self.design.name}: polar + PID versus MPC", rows,
                            xy_figure(self), header=("metric", *(LABELS[r] for r in RUNS)))

    def figures(self) -> dict[str, Figure]:
        """'xy': both paths over the reference; 'time': speeds, commands, distance."""
        return {"xy": xy_figure(self), "time": time_figure(self)}


def json_clean(value: Any) -> Any:
    """Non-finite floats to None, numpy scalars to Python numbers, recursively."""
    if isinstance(value, dict):
        return {k: json_clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_clean(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def _nan(v: float | None) -> float:
    return math.nan if v is None else float(v)


def local_lines(local: dict) -> list[str]:
    """The table's lines of the local margins and the latency budget."""
    out = []
    for who, channels in local.get("margins", {}).items():
        for ch, ms in channels.items():
            if ms is None:
                out.append(f"  local margins {who} at {ch}: n/a (the input does not act "
                           "at the operating point)")
                continue
            if set(ms) == {"disk_margin"}:
                out.append(f"  local margins {who}, {ch}: {_fmt(_nan(ms['disk_margin']))}")
                continue
            if not ms.get("stable", True):  # no margins: none printed in their place
                out.append(f"  local margins {who} at {ch}: unstable (closed loop unstable)")
                continue
            parts = [f"GM {_fmt(_nan(ms.get('gain_margin_db')))} dB",
                     f"PM {_fmt(_nan(ms.get('phase_margin_deg')))} deg",
                     f"DM {_fmt(_nan(ms.get('delay_margin_s')))} s",
                     f"disk {_fmt(_nan(ms.get('disk_margin')))}"]
            out.append(f"  local margins {who} at {ch}: {', '.join(parts)}")
    lat = local.get("latency")
    if lat:
        out.append("  latency budget (MPC): solve median "
                   f"{_fmt(_nan(lat.get('solve_median_ms')))} / p99 "
                   f"{_fmt(_nan(lat.get('solve_p99_ms')))} / max "
                   f"{_fmt(_nan(lat.get('solve_max_ms')))} ms against period "
                   f"{_fmt(_nan(lat.get('period_ms')))} ms and delay margin "
                   f"{_fmt(_nan(lat.get('delay_margin_ms')))} ms: "
                   f"{lat.get('verdict', 'n/a')}")
    return out


def compare_design(design: Design, tolerance: float = DEFAULT_TOLERANCE) -> Comparison:
    """Run the design's polar+PID loop and its MPC; ``design.mpc`` must be set, and both
    controllers must be bound by the same limits (``require_like_for_like``)."""
    import dataclasses

    from toolbox.design.limits_section import require_like_for_like, unlike_limits
    from toolbox.errors import DesignError
    from toolbox.mpc import check_mpc, simulate_mpc
    from toolbox.mpc_margins import local_analysis
    from toolbox.sim.simulator import simulate

    settings = check_mpc(design)
    if design.polar is None:
        raise DesignError(str(design.path), "control.polar",
                          "is required to compare the polar+PID loop with the MPC")
    require_like_for_like(design)
    polar = simulate(design.closed_loop(), design.simulation.duration,
                     meta={"design": design.name, "controller": "polar_pid"})
    mpc = simulate_mpc(design)
    results = {"polar_pid": polar, "mpc": mpc}
    metrics = {run: run_metrics(design, results[run], settings, tolerance) for run in RUNS}
    delay_cost: dict[str, dict[str, float]] = {}
    if design.compute_delay == "period":
        plain = dataclasses.replace(design, compute_delay="none",
                                    mpc=dataclasses.replace(settings, compute_delay=False))
        base = {"polar_pid": simulate(plain.closed_loop(), design.simulation.duration,
                                      meta={"controller": "polar_pid"}),
                "mpc": simulate_mpc(plain)}
        for run in RUNS:
            m0 = run_metrics(plain, base[run], plain.mpc, tolerance)
            delay_cost[run] = {k: metrics[run][k] - m0[k] for k in DELAY_COST_KEYS
                               if k in m0}
    notes = [f"limits differ on purpose (control.mpc.allow_unlike_limits): {d}"
             for d in unlike_limits(design)]
    if design.kind == "diffdrive":
        notes.append("the differential drive's controllers read the odometry: the true error "
                     "includes the odometry drift")
    local = local_analysis(design, mpc)
    return Comparison(design, results, metrics, tolerance, tuple(notes),
                      limit_table(design), local, delay_cost)


DELAY_COST_KEYS = ("reach_time_s", "final_position_error_m", "max_cross_track_m",
                   "chatter_per_s")


def limit_table(design: Design) -> dict[str, dict[str, float | None]]:
    """Each declared limit as each controller is bound by it (None: not bound)."""
    lim = design.mpc.limits
    polar = design.polar
    pid = design.speed_pid if design.kind == "ackermann" else design.wheel_pid

    def fin(v: float) -> float | None:
        return v if math.isfinite(v) else None

    out: dict[str, dict[str, float | None]] = {
        "torque": {"polar_pid": fin(pid.limit), "mpc": fin(lim.torque)},
        "speed_max": {"polar_pid": polar.v_max, "mpc": fin(lim.speed_max)},
        "speed_min": {"polar_pid": -polar.v_max, "mpc": fin(lim.speed_min)},
    }
    if design.kind == "diffdrive":
        out["omega"] = {"polar_pid": polar.w_max, "mpc": fin(lim.omega)}
    else:
        stop = design.robot.nominal.steering_limit
        out["steering"] = {"polar_pid": polar.w_max,
                           "mpc": stop if lim.steering is None else lim.steering}
        rate = min(design.limits.steering_rate if design.limits is not None else math.inf,
                   design.robot.true.steering_rate_limit)
        out["steering_rate"] = {"polar_pid": fin(rate), "mpc": fin(lim.steering_rate)}
    return out


# ---- geometry of the reference ---------------------------------------------------------------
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


# ---- metrics ---------------------------------------------------------------------------------
def run_metrics(design: Design, result: SimulationResult, settings, tolerance: float
                ) -> dict[str, float]:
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
    limit = _torque_limit(design, result, settings)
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
    n_in, n_state, worst_in, worst_state, named = _violations(design, result, settings)
    m["constraint_violations"] = float(n_in + n_state)
    m["input_violations"] = float(n_in)
    m["state_violations"] = float(n_state)
    m["max_input_violation"] = worst_in
    m["max_state_violation"] = worst_state
    m.update(named)
    m.update(command_smoothness(design, result))
    m.update(_timing(result, settings))
    return m


def command_channels(design: Design) -> dict[str, float]:
    """Each command channel and its limit (its range is twice the limit)."""
    if design.kind == "ackermann":
        lim = design.mpc.limits if design.mpc is not None else None
        torque = lim.torque if lim is not None else design.speed_pid.limit
        stop = design.robot.nominal.steering_limit
        steer = lim.steering if lim is not None and lim.steering is not None else stop
        return {"tau": torque, "steering": steer}
    torque = design.mpc.limits.torque if design.mpc is not None else design.wheel_pid.limit
    return {"tau_left": torque, "tau_right": torque}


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


def _torque_limit(design: Design, result: SimulationResult, settings) -> float:
    if result.meta.get("controller") == "mpc":
        return settings.limits.torque
    pid = design.speed_pid if design.kind == "ackermann" else design.wheel_pid
    return pid.limit


def _violations(design: Design, result: SimulationResult, settings
                ) -> tuple[int, int, float, float, dict[str, float]]:
    """(input violations, state violations, largest input excess, largest state excess,
    {excess_<limit>, excess_<limit>_of_limit_pct} per named limit)."""
    lim = settings.limits
    named: dict[str, float] = {}
    inputs, states = [], []

    def record(name: str, excess: np.ndarray, limit: float, group: list) -> None:
        group.append(excess)
        worst = max(0.0, _peak(excess)) if excess.size else 0.0
        named[f"excess_{name}"] = worst
        named[f"excess_{name}_of_limit_pct"] = 100 * worst / abs(limit) if limit else math.nan

    torque_names = ("tau",) if design.kind == "ackermann" else ("tau_left", "tau_right")
    torques = np.vstack([np.abs(result[name][1:]) for name in torque_names]).max(axis=0)
    record("torque", torques - lim.torque, lim.torque, inputs)
    v = result["v"][1:]
    if math.isfinite(lim.speed_max):
        record("speed_max", v - lim.speed_max, lim.speed_max, states)
    if math.isfinite(lim.speed_min):
        record("speed_min", lim.speed_min - v, lim.speed_min, states)
    if design.kind == "diffdrive" and math.isfinite(lim.omega):
        record("omega", np.abs(result["omega"][1:]) - lim.omega, lim.omega, states)
    if design.kind == "ackermann":
        steer = result["steering"][1:]
        stop = design.robot.nominal.steering_limit if lim.steering is None else lim.steering
        record("steering", np.abs(steer) - stop, stop, inputs)
        if math.isfinite(lim.steering_rate):
            if "steering_actual" in result:
                # the plant's wheel angle, step by step: what the limit is about
                actual = np.concatenate([[0.0], result["steering_actual"][1:]])
                rate = np.abs(np.diff(actual)) / design.simulation.dt
            else:
                # rate = change between consecutive commands / the controller's own period
                # (the MPC holds its command over T; polar+PID updates every dt)
                period = settings.period if result.meta.get("controller") == "mpc" \
                    else design.simulation.dt
                rate = np.abs(np.diff(np.concatenate([[0.0], steer]))) / period
            record("steering_rate", rate - lim.steering_rate, lim.steering_rate, inputs)
    out = []
    for group in (inputs, states):
        if not group:
            out.append((0, 0.0))
            continue
        stacked = np.vstack(group)
        if stacked.shape[1] == 0:  # a run that stopped at its first step: nothing to judge
            out.append((0, 0.0))
            continue
        ex = np.where(np.isnan(stacked), -np.inf, stacked).max(axis=0)
        out.append((int(np.sum(ex > EPS)), max(0.0, _peak(ex))))
    return out[0][0], out[1][0], out[0][1], out[1][1], named


def _timing(result: SimulationResult, settings) -> dict[str, float]:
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


def _fmt(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if float(v).is_integer() and abs(v) < 1e9:
        return f"{int(v)}"
    return f"{v:.4g}"


# ---- figures ---------------------------------------------------------------------------------
LABELS = {"polar_pid": "polar + PID", "mpc": "MPC"}
COLOURS = {"polar_pid": "C0", "mpc": "C1"}  # one colour per controller in every panel


def xy_figure(comparison: Comparison) -> Figure:
    """Both true paths (and odometry, dashed) over the reference polyline and targets; a turn
    in place (both paths a point) shows the headings over time instead."""
    from toolbox.sim.plotting import finish, is_turn_in_place, legend, new_figure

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
    from toolbox.sim.plotting import finish, legend, new_figure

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
