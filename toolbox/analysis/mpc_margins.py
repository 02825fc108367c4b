"""The MPC's local loop margins at the plant input and its latency budget.

Around the target (the robot at rest on it, heading as the MPC run ends, inputs zero, every
stage's reference the target), the MPC's first input is, to first order, a linear state
feedback u = K dx: the unconstrained QP of the real-time iteration at that point,
du = -H^-1 g(x0), differentiated in x0 (central differences of 1e-6; the QP data are smooth
there). With the prediction model's Jacobians (A, B) over one MPC period T, the loop broken at
the plant input is the discrete system
    x+ = A x + B e,  y = -K x              (compute delay none)
    x+ = A x + B d,  d+ = e,  y = -K (A x + B d)   (compute delay one period: the MPC solves
                                             from the state predicted under the pending command)
whose loop gain e -> y closes as e = -y. Modes that the feedback cannot see or the inputs
cannot move (the heading and the lateral position of a robot at rest) are removed first
(``minimal``): they are integrators on the unit circle that no controller stabilises
locally, and they do not enter the loop gain. Margins are the toolbox's own
(``analysis.margins``): per input channel with the other closed, and the 2x2 disk margin.

The latency budget sets the solve times measured in the run (median, p99, max) against the
period and the smallest per-channel delay margin: a solve longer than the delay margin is a
latency the loop cannot absorb."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
from scipy.linalg import orth

from toolbox.analysis.loop_analysis import LoopAnalysis
from toolbox.analysis.loops import StateSpaceData
from toolbox.analysis.margins import margins, mimo_disk_margin
from toolbox.mpc.condense import CondensedQp
from toolbox.mpc.ocp import Ocp

if TYPE_CHECKING:
    from toolbox.design.schema import Design
    from toolbox.sim.results import SimulationResult

EPSILON = 1e-6


def feedback_gain(ocp: Ocp, x_star: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """K (nu x nx): d u_0 / d x0 of the unconstrained RTI QP at the rest point ``x_star``."""
    cq = CondensedQp(ocp)
    theta = cq.theta()
    w_star = ocp.initial_guess(x_star)
    data = cq.data

    def first_input(x0: np.ndarray) -> np.ndarray:
        h, g = (np.array(v) for v in data(w_star, x0, ref, theta)[:2])
        du = -np.linalg.solve(h, g.ravel())
        return du[:ocp.nu]

    k = np.zeros((ocp.nu, ocp.nx))
    for i in range(ocp.nx):
        e = np.zeros(ocp.nx)
        e[i] = EPSILON
        k[:, i] = (first_input(x_star + e) - first_input(x_star - e)) / (2 * EPSILON)
    return k


def plant_jacobians(ocp: Ocp, x_star: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the prediction model over one period at (x_star, u = 0)."""
    x = ca.SX.sym("x", ocp.nx)
    u = ca.SX.sym("u", ocp.nu)
    f = ocp.step(x, u)
    jac = ca.Function("plant_jacobians", [x, u], [ca.jacobian(f, x), ca.jacobian(f, u)])
    a, b = jac(x_star, np.zeros(ocp.nu))
    return np.array(a), np.array(b)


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


def mpc_loop(design: Design, heading: float = 0.0) -> StateSpaceData:
    """The MPC's loop at the plant input, linearised around the target (module docstring)."""
    settings = design.mpc
    ocp = Ocp(design.robot.nominal, settings)
    tx, ty = _target(design)
    x_star = np.zeros(ocp.nx)
    x_star[:3] = (tx, ty, heading)
    ref = np.tile([tx, ty, 0.0], ocp.horizon + 1)
    k = feedback_gain(ocp, x_star, ref)
    a, b = plant_jacobians(ocp, x_star)
    nx, nu = ocp.nx, ocp.nu
    if settings.compute_delay:
        a_l = np.block([[a, b], [np.zeros((nu, nx)), np.zeros((nu, nu))]])
        b_l = np.vstack([np.zeros((nx, nu)), np.eye(nu)])
        c_l = -k @ np.hstack([a, b])
    else:
        a_l, b_l, c_l = a, b, -k
    a_l, b_l, c_l = minimal(a_l, b_l, c_l)
    return StateSpaceData(a_l, b_l, c_l, np.zeros((nu, nu)), settings.period)


def _target(design: Design) -> tuple[float, float]:
    ref = design.reference
    if hasattr(ref, "points"):
        return ref.points[-1]
    return ref.target


def channel_names(design: Design) -> tuple[str, str]:
    return ("tau", "steering") if design.kind == "ackermann" else ("tau_left", "tau_right")


def loop_margins(loop: StateSpaceData, names: tuple[str, str]) -> dict[str, Any]:
    """Per channel (the other closed) margin sets as dicts, and the 2x2 disk margin."""
    out: dict[str, Any] = {}
    for keep, close in ((0, 1), (1, 0)):
        view = loop.close_channel(keep, close)
        if view.a.shape[0] == 0 or not np.any(np.abs(view.c) > 0):
            out[names[keep]] = None  # the channel does nothing here (e.g. steering at rest)
            continue
        out[names[keep]] = margins(view).as_dict()
    if loop.a.shape[0]:
        alpha, _ = mimo_disk_margin(loop)
        out["both (2x2 disk margin)"] = {"disk_margin": alpha}
    return out


def pid_margins(analyses: dict[str, LoopAnalysis]) -> dict[str, Any]:
    """The implemented margins of the design's PID loops (``toolbox check``'s analysis)."""
    return {name: la.implemented.as_dict() for name, la in analyses.items()}


def latency_budget(result: SimulationResult, period: float, delay_margin_s: float
                   ) -> dict[str, Any]:
    """Solve times of the run (ms) against the period and the loop's delay margin."""
    log = result.meta.get("controller_log") or []
    solve = 1e3 * np.array([e["solve_time_s"] for e in log]) if log else np.array([np.nan])
    p99, worst = float(np.percentile(solve, 99)), float(np.max(solve))
    budget = min(1e3 * period, 1e3 * delay_margin_s)
    verdict = "n/a"
    if math.isfinite(worst):
        verdict = (f"max solve {100 * worst / budget:.3g} % of the budget "
                   f"(min of period and delay margin)")
        verdict += ": within" if worst <= budget else ": OVER"
    return {"solve_median_ms": float(np.median(solve)), "solve_p99_ms": p99,
            "solve_max_ms": worst, "period_ms": 1e3 * period,
            "delay_margin_ms": 1e3 * delay_margin_s,
            "p99_of_period_pct": 100 * p99 / (1e3 * period),
            "p99_of_delay_margin_pct": 100 * p99 / (1e3 * delay_margin_s)
            if delay_margin_s > 0 else math.inf,
            "within_budget": bool(worst <= budget), "verdict": verdict}


def local_analysis(design: Design, mpc_result: SimulationResult,
                   pid_analyses: dict[str, LoopAnalysis]) -> dict[str, Any]:
    """{"margins": {"mpc": ..., "pid": ...}, "latency": ...} for ``toolbox compare``;
    ``pid_analyses``: the design's PID loops as ``analyse_loops`` gives them."""
    heading = float(mpc_result["theta"][-1])
    loop = mpc_loop(design, heading)
    mpc = loop_margins(loop, channel_names(design))
    delays = [m["delay_margin_s"] for m in mpc.values()
              if isinstance(m, dict) and m.get("delay_margin_s") is not None]
    dm = min(delays) if delays else math.inf
    return {"margins": {"mpc": mpc, "pid": pid_margins(pid_analyses)},
            "latency": latency_budget(mpc_result, design.mpc.period, dm),
            "operating_point": {"x": _target(design)[0], "y": _target(design)[1],
                                "heading_rad": heading}}
