"""The MPC's local loop margins at the plant input, its common delay margin, its latency
budget.

The loop is ``toolbox.analysis.mpc_linear``'s: linearised around the target, broken at the
plant input with the controller's memory of its pending command kept inside the controller,
so that with ``compute_delay`` the margins include the delay. Margins are the toolbox's own
(``analysis.margins``) on that discrete loop: per input channel with the other closed, and
the 2x2 disk margin; a per-channel delay margin is the discrete loop's phase margin over its
crossover (a pure e^{-j w tau} on the sampled signal).

The common delay margin is the smallest latency that, on every input at once, destabilises
the loop, computed exactly for the sampled-data loop (the continuous plant held by a ZOH,
the latency splitting the period: ``MpcLinear.closed_loop_matrix``; for the differential
drive with its measurement, encoder speeds averaged over a simulation step,
``measured_matrix``). A solve latency is such a latency, so the latency budget is the
common delay margin (on top of the design's compute delay), set against the run's measured
solve times: without compute delay every solve is a latency and must stay within the
budget; with it the command waits for the next sample, so a solve must stay within the
period and the budget is what is left for other latencies (communication, actuation)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.linalg import orth

from toolbox.analysis.loop_analysis import LoopAnalysis
from toolbox.analysis.loops import StateSpaceData
from toolbox.analysis.margins import margins, mimo_disk_margin
from toolbox.analysis.mpc_linear import (
    MpcLinear,
    common_delay_margin,
    feedback_gain,
    linearise,
    plant_jacobians,
    target_of,
)

if TYPE_CHECKING:
    from toolbox.design.schema import Design
    from toolbox.sim.results import SimulationResult

__all__ = ["common_delay_margin", "feedback_gain", "latency_budget", "linearise",
           "local_analysis", "loop_margins", "mpc_loop", "plant_jacobians"]


def minimal(a: np.ndarray, b: np.ndarray, c: np.ndarray, tol: float = 1e-9
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The controllable and observable part of (a, b, c), by orthonormal projections."""
    n = a.shape[0]
    ctrb = np.hstack([np.linalg.matrix_power(a, i) @ b for i in range(n)])
    t = orth(ctrb, rcond=tol)
    a, b, c = t.T @ a @ t, t.T @ b, c @ t
    n = a.shape[0]
    obsv = np.vstack([c @ np.linalg.matrix_power(a, i) for i in range(n)])
    t = orth(obsv.T, rcond=tol)
    return t.T @ a @ t, t.T @ b, c @ t


def broken_loop(lin: MpcLinear) -> StateSpaceData:
    """The loop of ``lin`` broken at the plant input, e -> y = -a (closes as e = -y), its
    controllable and observable part."""
    a, b, c, d = lin.broken()
    a, b, c = minimal(a, b, c)
    return StateSpaceData(a, b, c, d, lin.period)


def mpc_loop(design: Design, heading: float = 0.0) -> StateSpaceData:
    """The MPC's loop at the plant input, linearised around the target (module docstring)."""
    return broken_loop(linearise(design, heading))


def channel_names(design: Design) -> tuple[str, str]:
    return ("tau", "steering") if design.kind == "ackermann" else ("tau_left", "tau_right")


def loop_margins(loop: StateSpaceData, names: tuple[str, str]) -> dict[str, Any]:
    """Per channel (the other closed) margin sets as dicts, and the 2x2 disk margin."""
    out: dict[str, Any] = {}
    for keep, close in ((0, 1), (1, 0)):
        view = loop.close_channel(keep, close)
        if not _acts(view):
            out[names[keep]] = None  # the channel does nothing here (e.g. steering at rest)
            continue
        out[names[keep]] = margins(view).as_dict()
    if loop.a.shape[0]:
        alpha, _ = mimo_disk_margin(loop)
        out["both (2x2 disk margin)"] = {"disk_margin": alpha}
    return out


def _acts(view: StateSpaceData, rtol: float = 1e-9) -> bool:
    """Whether the SISO loop's transfer is not identically zero: a Markov parameter
    c a^k b (k < n) above ``rtol`` of |c| |b| (the car's steering at rest moves nothing)."""
    n = view.a.shape[0]
    if n == 0:
        return bool(np.any(np.abs(view.d) > 0))
    scale = float(np.linalg.norm(view.c) * np.linalg.norm(view.b))
    if scale == 0.0:
        return False
    ak_b = view.b
    for _ in range(n):
        if abs(float((view.c @ ak_b)[0, 0])) > rtol * scale:
            return True
        ak_b = view.a @ ak_b
    return False


def pid_margins(analyses: dict[str, LoopAnalysis]) -> dict[str, Any]:
    """The implemented margins of the design's PID loops (``toolbox check``'s analysis)."""
    return {name: la.implemented.as_dict() for name, la in analyses.items()}


def latency_budget(result: SimulationResult, period: float, common_margin_s: float,
                   compute_delay: bool, channel_margin_s: float = math.inf,
                   stated_s: float = 0.0, budget_s: float | None = None) -> dict[str, Any]:
    """The latency budget [ms]: ``budget_s`` [s], the extra latency on every input at once
    that the linearised loop tolerates on top of the design's compute delay and its stated
    latency ``stated_s`` (``simulation.latency``); without a stated latency it is the common
    delay margin ``common_margin_s`` (the default). Set against the run's solve times
    (module docstring). ``channel_margin_s``: the smallest per-channel delay margin."""
    log = result.meta.get("controller_log") or []
    solve = 1e3 * np.array([e["solve_time_s"] for e in log]) if log else np.array([np.nan])
    p99, worst = float(np.percentile(solve, 99)), float(np.max(solve))
    budget = 1e3 * (common_margin_s if budget_s is None else budget_s)
    period_ms = 1e3 * period
    # with the compute delay a solve only has to end before the next sample; without it the
    # solve itself is a latency on every input
    limit, what = ((period_ms, "period (compute delay: the command waits for the next "
                    "sample)") if compute_delay else (budget, "latency budget"))
    verdict = "n/a"
    within = bool(worst <= limit) and budget > 0
    if budget <= 0:
        verdict = "OVER: the linearised loop is unstable without any extra latency"
    elif math.isfinite(worst):
        verdict = f"max solve {100 * worst / limit:.3g} % of the {what}"
        verdict += ": within" if within else ": OVER"
    return {"budget_ms": budget, "common_delay_margin_ms": 1e3 * common_margin_s,
            "stated_latency_ms": 1e3 * stated_s,
            "solve_median_ms": float(np.median(solve)), "solve_p99_ms": p99,
            "solve_max_ms": worst, "period_ms": period_ms,
            "compute_delay": bool(compute_delay),
            "delay_margin_ms": 1e3 * channel_margin_s,
            "p99_of_period_pct": 100 * p99 / period_ms,
            "p99_of_budget_pct": 100 * p99 / budget if budget > 0 else math.inf,
            "within_budget": within, "verdict": verdict}


def local_analysis(design: Design, mpc_result: SimulationResult,
                   pid_analyses: dict[str, LoopAnalysis]) -> dict[str, Any]:
    """{"margins": {"mpc": ..., "pid": ...}, "latency": ...} for ``toolbox compare``;
    ``pid_analyses``: the design's PID loops as ``analyse_loops`` gives them. The MPC's
    margins carry "common (all inputs)": the common delay margin [s]."""
    heading = float(mpc_result["theta"][-1])
    lin = linearise(design, heading)
    mpc = loop_margins(broken_loop(lin), channel_names(design))
    common = common_delay_margin(lin)
    stated = design.simulation.latency
    budget = common_delay_margin(lin, base=stated) if stated > 0 else common
    mpc[COMMON] = {"delay_margin_s": common}
    delays = [m["delay_margin_s"] for name, m in mpc.items()
              if name != COMMON and isinstance(m, dict) and m.get("delay_margin_s") is not None]
    dm = min(delays) if delays else math.inf
    tx, ty = target_of(design)
    return {"margins": {"mpc": mpc, "pid": pid_margins(pid_analyses)},
            "latency": latency_budget(mpc_result, design.mpc.period, common,
                                      design.mpc.compute_delay, dm, stated, budget),
            "operating_point": {"x": tx, "y": ty, "heading_rad": heading}}


COMMON = "common (all inputs)"
