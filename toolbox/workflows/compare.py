"""Polar+PID against the MPC on the same design: same simulator, plant, encoders,
quantisation, odometry and limits; only the controller differs (``compare_design``).

The metrics of each run are defined in ``toolbox.analysis.run_metrics`` (SI units; ``nan``
where a metric does not apply, ``None`` in JSON, ``n/a`` in the table); the MPC's local margins
and latency budget in ``toolbox.analysis.mpc_margins``; which limit binds which controller in
``toolbox.design.bindings``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from toolbox.analysis.oscillation import OSCILLATION_LIMIT
from toolbox.analysis.run_metrics import (
    CHATTER_LIMIT,
    CONVERGED_MIN_PCT,
    DEFAULT_TOLERANCE,
    EPS,
    LIMIT_UNITS,
    run_metrics,
)
from toolbox.formatting import json_clean, metric_text
from toolbox.workflows.compare_figures import LABELS, RUNS, time_figure, xy_figure

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from toolbox.analysis.loop_analysis import LoopAnalysis
    from toolbox.design.schema import Design
    from toolbox.sim.results import SimulationResult

@dataclass(frozen=True)
class Comparison:
    """Both runs of one design and their metrics (``metrics[run][name]``).

    ``limits``: each declared limit as each controller is bound by it (``limit_table``);
    ``local``: the MPC's and the PID's local loop margins at the plant input and the MPC's
    latency budget (``toolbox.analysis.mpc_margins.local_analysis``); ``delay_cost``: with
    ``control.compute_delay``, per run what the delay costs (metric with the delay minus
    metric without it); ``violations``: per run, the named limits the plant broke."""

    design: Design
    results: dict[str, SimulationResult]
    metrics: dict[str, dict[str, float]]
    tolerance: float = DEFAULT_TOLERANCE
    notes: tuple[str, ...] = field(default=())
    limits: dict[str, dict[str, float | None]] = field(default_factory=dict)
    local: dict[str, Any] = field(default_factory=dict)
    delay_cost: dict[str, dict[str, float]] = field(default_factory=dict)

    @property
    def flags(self) -> dict[str, list[str]]:
        """Per run, what a reviewer must look at: chattering, oscillating, not converged, a
        failed solve, a limit broken by more than 2 %."""
        out: dict[str, list[str]] = {}
        for run in RUNS:
            m = self.metrics[run]
            f = []
            if m.get("chattering") == 1:
                f.append(f"chattering ({m['chatter_per_s']:.3g} reversals/s > "
                         f"{CHATTER_LIMIT:g})")
            if m.get("oscillating") == 1:
                f.append(f"oscillating ({m['oscillation_per_s']:.3g} swings/s > "
                         f"{OSCILLATION_LIMIT:g})")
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
                    "compute_delay": mpc.compute_delay,
                    "latency_s": self.design.simulation.latency},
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
                 f"{'one period' if d.mpc.compute_delay else 'none'}{_latency_text(d)})",
                 f"  {'limit':32s} {'polar_pid':>14s} {'mpc':>14s}"]
        for name, by_run in self.limits.items():
            unit = LIMIT_UNITS.get(name, "")
            cells = [metric_text(_nan(by_run.get(run))) for run in RUNS]
            lines.append(f"  {name + ' [' + unit + ']':32s} {cells[0]:>14s} {cells[1]:>14s}")
        lines.append(f"  {'metric':32s} {'polar_pid':>14s} {'mpc':>14s}")
        names = list(dict.fromkeys(k for run in RUNS for k in self.metrics[run]))
        for name in names:
            cells = [metric_text(self.metrics[run].get(name, math.nan)) for run in RUNS]
            lines.append(f"  {name:32s} {cells[0]:>14s} {cells[1]:>14s}")
        for run, cost in self.delay_cost.items():
            for key, value in cost.items():
                lines.append(f"  delay cost {run}: {key} {metric_text(value)}")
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

def _latency_text(d: Design) -> str:
    lat = d.simulation.latency
    return f", latency {1e3 * lat:g} ms" if lat else ""


def _nan(v: float | None) -> float:
    return math.nan if v is None else float(v)

def local_rows(local: dict) -> list[tuple[str, str]]:
    """(what, value) of the local margins and the latency budget: the table's lines, and the
    report's rows, as data."""
    out = []
    for who, channels in local.get("margins", {}).items():
        for ch, ms in channels.items():
            if ms is None:
                out.append((f"local margins {who} at {ch}", "n/a (the input does not act "
                            "at the operating point)"))
                continue
            if set(ms) == {"disk_margin"}:
                out.append((f"local margins {who}, {ch}", metric_text(_nan(ms["disk_margin"]))))
                continue
            if set(ms) == {"delay_margin_s"}:  # the common delay margin (every input)
                if ms["delay_margin_s"] == 0:
                    out.append((f"local margins {who}, {ch}", "unstable (closed loop "
                                "unstable)"))
                    continue
                out.append((f"local margins {who}, {ch}",
                            f"DM {metric_text(_nan(ms['delay_margin_s']))} s (a latency on "
                            "every input at once, sampled-data exact)"))
                continue
            if not ms.get("stable", True):  # no margins: none printed in their place
                out.append((f"local margins {who} at {ch}", "unstable (closed loop unstable)"))
                continue
            parts = [f"GM {metric_text(_nan(ms.get('gain_margin_db')))} dB",
                     f"PM {metric_text(_nan(ms.get('phase_margin_deg')))} deg",
                     f"DM {metric_text(_nan(ms.get('delay_margin_s')))} s",
                     f"disk {metric_text(_nan(ms.get('disk_margin')))}"]
            out.append((f"local margins {who} at {ch}", ", ".join(parts)))
    lat = local.get("latency")
    if lat:
        on = ["the one-period compute delay"] if lat.get("compute_delay") else []
        if lat.get("stated_latency_ms"):
            on.append(f"the stated {metric_text(_nan(lat['stated_latency_ms']))} ms latency")
        extra = f" on top of {' and '.join(on)}" if on else ""
        out.append(("latency budget (MPC)",
                    f"{metric_text(_nan(lat.get('budget_ms')))} ms of extra latency on every "
                    f"input{extra} (the common delay margin"
                    f"{', from the stated latency on' if lat.get('stated_latency_ms') else ''}); "
                    "solve median "
                    f"{metric_text(_nan(lat.get('solve_median_ms')))} / p99 "
                    f"{metric_text(_nan(lat.get('solve_p99_ms')))} / max "
                    f"{metric_text(_nan(lat.get('solve_max_ms')))} ms, period "
                    f"{metric_text(_nan(lat.get('period_ms')))} ms: "
                    f"{lat.get('verdict', 'n/a')}"))
    return out


def local_lines(local: dict) -> list[str]:
    """The table's lines of the local margins and the latency budget."""
    return [f"  {what}: {value}" for what, value in local_rows(local)]


def compare_design(design: Design, tolerance: float = DEFAULT_TOLERANCE, *,
                   pid_analyses: dict[str, LoopAnalysis] | None = None) -> Comparison:
    """Run the design's polar+PID loop and its MPC; ``design.mpc`` must be set, and both
    controllers must be bound by the same limits (``require_like_for_like``).
    ``pid_analyses``: the design's PID loops as ``analyse_loops`` gives them, when the caller
    has them (a check of the same design)."""
    import dataclasses

    from toolbox.analysis.loop_analysis import analyse_loops
    from toolbox.analysis.mpc_margins import local_analysis
    from toolbox.design.bindings import limit_table, unlike_limits
    from toolbox.design.limits_section import require_like_for_like
    from toolbox.errors import DesignError
    from toolbox.mpc import check_mpc, simulate_mpc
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
    local = local_analysis(design, mpc,
                           analyse_loops(design) if pid_analyses is None else pid_analyses)
    return Comparison(design, results, metrics, tolerance, tuple(notes),
                      limit_table(design), local, delay_cost)

DELAY_COST_KEYS = ("reach_time_s", "final_position_error_m", "max_cross_track_m",
                   "chatter_per_s")
