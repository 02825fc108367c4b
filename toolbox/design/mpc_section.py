"""The ``[control.mpc]`` section of a design file -> ``MpcSettings``.

    [control.mpc]
    active = false          # true: the MPC replaces the polar controller; false: the
                            # alternative that `toolbox compare` runs beside polar+PID
    horizon = 20            # samples
    period = 0.05           # s, a whole multiple of simulation.dt
    solver = "rti"          # "rti" (globalised Gauss-Newton iterations) | "sqp" | "ipopt"
    qp_solver = "auto"      # "auto" (daqp up to N = 30, hpipm beyond) | "hpipm" | "daqp"
                            # | "qrqp" (no state bounds: it breaks them, see below)
    substeps = 2            # RK4 steps per sample in the prediction
    max_iterations = 4      # per sample (default 4 for rti, 20 for sqp / ipopt)
    jit = "auto"            # compile the QP data to C, cached on disk: "auto" where a C
                            # compiler is, true (an error without one), false
    line_search = true      # rti: globalised steps
    convergence_tol = 0.05  # rti: converged when the first input moves less than this
                            # fraction of its range in a full step
    budget = 0.5            # rti: no further iteration past this fraction of the period,
                            # with deadline = "enforced"
    deadline = "measured"   # "measured": times measured and reported, iterations stopped by
                            # the cap and the convergence test only (the same numbers on any
                            # machine load); "enforced": the wall clock stops them too
    reachable_reference = true  # point targets: stage references within the speed limit's
                                # reach (a far target makes Gauss-Newton fail to converge)
    allow_unlike_limits = false # toolbox compare although polar+PID is bound otherwise
    [control.mpc.weights]   # position, speed, torque; omega (diffdrive);
                            # steering, steering_rate (ackermann)
    [control.mpc.terminal]  # position, speed; omega (diffdrive)
    [control.mpc.limits]    # torque (N m); steering_deg, steering_rate_deg_s
                            # (ackermann); omega (diffdrive); speed_min, speed_max (m/s);
                            # each defaults to [control.limits] (design/limits_section.py)
"""

from __future__ import annotations

import math
from typing import Any

from toolbox.controllers.limits import Limits
from toolbox.design.tomlread import Table
from toolbox.mpc.settings import (
    QP_SOLVERS,
    RTI_ITERATIONS,
    SOLVERS,
    MpcSettings,
    MpcTerminal,
    MpcWeights,
)

STAGE_KEYS = {
    "diffdrive": ("position", "speed", "omega", "torque"),
    "ackermann": ("position", "speed", "torque", "steering", "steering_rate"),
}
TERMINAL_KEYS = {"diffdrive": ("position", "speed", "omega"), "ackermann": ("position", "speed")}
OTHER_KIND = {"diffdrive": "the Ackermann car", "ackermann": "the differential drive"}


def parse_mpc(table: Table, kind: str, dt: float, robot: Any = None,
              shared: Limits | None = None, compute_delay: str = "none"
              ) -> MpcSettings:
    """Read and check ``[control.mpc]`` for a robot of ``kind`` simulated at ``dt`` [s];
    ``shared`` (``[control.limits]``) gives the limits' defaults, ``robot`` the stops that
    no limit may exceed."""
    active = table.boolean("active", False)
    horizon = table.integer("horizon", 20, minimum=1)
    period = table.number("period", 0.05, positive=True)
    steps = round(period / dt)
    if steps < 1 or abs(steps * dt - period) > 1e-9 * max(1.0, period):
        raise table.error("period", f"must be a whole multiple of simulation.dt = {dt:g} s",
                          period)
    solver = table.string("solver", "rti", SOLVERS)
    qp_solver = table.string("qp_solver", "auto", QP_SOLVERS)
    substeps = table.integer("substeps", 2, minimum=1)
    max_iterations = table.integer("max_iterations",
                                   RTI_ITERATIONS if solver == "rti" else 20, minimum=1)
    jit = _jit(table)
    line_search = table.boolean("line_search", True)
    tol = table.number("convergence_tol", 0.05, positive=True, maximum=1.0)
    budget = table.number("budget", 0.5, positive=True, maximum=1.0)
    deadline = table.string("deadline", "measured", ("measured", "enforced"))
    reachable = table.boolean("reachable_reference", True)
    unlike = table.boolean("allow_unlike_limits", False)
    weights = MpcWeights(**_weights(table.table("weights"), table, "weights",
                                    STAGE_KEYS, kind, MpcWeights()))
    terminal = MpcTerminal(**_weights(table.table("terminal"), table, "terminal",
                                      TERMINAL_KEYS, kind, MpcTerminal()))
    limits_t = table.table("limits", required=shared is None)
    limits = _limits(limits_t if limits_t is not None else Table({}, table.where,
                                                                 table.key("limits")),
                     kind, shared or Limits(), robot)
    if qp_solver == "qrqp" and _has_state_bounds(limits):
        # measured with CasADi 3.8.2: on a speed-bounded Ackermann QP qrqp reported success
        # with a step breaking the bounds by 1.84 (HPIPM and DAQP agreed to 1e-13)
        raise table.error("qp_solver", "\"qrqp\" returns steps that break state bounds "
                          "(speed, omega, steering rate) in CasADi 3.8.2; use \"hpipm\" or "
                          "\"daqp\" with such limits", qp_solver)
    table.finish()
    return MpcSettings(horizon=horizon, period=steps * dt, limits=limits, weights=weights,
                       terminal=terminal, solver=solver, qp_solver=qp_solver,
                       substeps=substeps, max_iterations=max_iterations, active=active,
                       jit=jit, line_search=line_search, convergence_tol=tol, budget=budget,
                       deadline=deadline,
                       reachable_reference=reachable, compute_delay=compute_delay == "period",
                       allow_unlike_limits=unlike)


def _jit(table: Table) -> bool | None:
    value = table.raw("jit", "auto")
    if isinstance(value, bool):
        return value
    if value != "auto":
        raise table.error("jit", 'must be true, false or "auto"', value)
    return None


def _weights(t: Table | None, parent: Table, name: str, keys: dict, kind: str,
             defaults) -> dict[str, float]:
    if t is None:
        return {}
    other = "diffdrive" if kind == "ackermann" else "ackermann"
    for key in keys[other]:
        if key not in keys[kind] and t.has(key):
            raise t.error(key, f"is for {OTHER_KIND[kind]}, not this robot", t.data[key])
    values = {k: t.number(k, getattr(defaults, k), nonnegative=True) for k in keys[kind]}
    t.finish()
    return values


def _has_state_bounds(limits: Limits) -> bool:
    return any(math.isfinite(v) for v in (limits.speed_min, limits.speed_max, limits.omega,
                                          limits.steering_rate))


def _limits(t: Table, kind: str, shared: Limits, robot: Any) -> Limits:
    if math.isfinite(shared.torque):
        torque = t.number("torque", shared.torque, positive=True)
    else:
        torque = t.number("torque", positive=True)
    speed_min = t.number("speed_min", shared.speed_min, allow_inf=True)
    speed_max = t.number("speed_max", shared.speed_max, allow_inf=True)
    if speed_min > 0:
        raise t.error("speed_min", "must be <= 0 (the robot starts at rest)", speed_min)
    if speed_max < 0:
        raise t.error("speed_max", "must be >= 0 (the robot starts at rest)", speed_max)
    if not speed_min < speed_max:
        raise t.error("speed_max", f"must be above limits.speed_min = {speed_min:g}", speed_max)
    if kind == "diffdrive":
        for key in ("steering_deg", "steering_rate_deg_s"):
            if t.has(key):
                raise t.error(key, "is for the Ackermann car, not the differential drive",
                              t.data[key])
        omega = t.number("omega", shared.omega, positive=True, allow_inf=True)
        t.finish()
        return Limits(torque=torque, speed_min=speed_min, speed_max=speed_max, omega=omega)
    if t.has("omega"):
        raise t.error("omega", "is for the differential drive, not the Ackermann car",
                      t.data["omega"])
    default_deg = None if shared.steering is None else math.degrees(shared.steering)
    steering_deg = t.number("steering_deg", default_deg, positive=True, maximum=89.0)
    rate = shared.steering_rate
    if robot is not None and not math.isfinite(rate):
        rate = robot.nominal.steering_rate_limit  # never faster than the actuator
    rate_deg = t.number("steering_rate_deg_s", math.degrees(rate), positive=True,
                        allow_inf=True)
    t.finish()
    steering = None if steering_deg is None else math.radians(steering_deg)
    return Limits(torque=torque, steering=steering, steering_rate=math.radians(rate_deg),
                  speed_min=speed_min, speed_max=speed_max)
