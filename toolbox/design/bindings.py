"""Which limit binds which controller of a design: the one home of that rule.

- The MPC is bound by ``control.mpc.limits`` (which default to ``[control.limits]``); its
  steering limit None means the robot's steering stop (``mpc_limits`` resolves it).
- Polar+PID and the PID speed loops are bound by ``[control.limits]`` (the PID's torque limit,
  the polar controller's v_max / w_max or steering_max); the steering of polar+PID moves no
  faster than its command rate limit nor the plant's actuator.
- ``declared_limits`` are the limits of the controller a run uses, as the limit-excess
  analysis judges them (``toolbox.analysis.limit_excess``); ``command_channels`` the command
  channels and the limit that sets each one's range (the chatter figure).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from toolbox.controllers.limits import Limits
    from toolbox.controllers.pid import PIDGains
    from toolbox.design.schema import Design


@dataclass(frozen=True)
class DeclaredLimit:
    """One limit: ``name`` (as in ``[control.limits]``), its ``value`` (SI, > 0 except a
    ``speed_min`` <= 0), the ``signals`` it is judged on, how (``rule``), and its ``unit``."""

    name: str
    value: float
    signals: tuple[str, ...]
    rule: str  # "abs" | "upper" | "lower" | "rate"
    unit: str
    period: float = 0.0  # rate limits on a command: the controller's period [s]


INPUT_LIMITS = ("torque", "steering", "steering_rate")  # on commands; the others on states


def speed_pid(design: Design) -> PIDGains:
    """The PID gains of the design's speed loop(s): the car's speed loop, or the wheels'."""
    return design.speed_pid if design.kind == "ackermann" else design.wheel_pid


def mpc_limits(design: Design) -> Limits:
    """``control.mpc.limits`` with the steering limit resolved (None: the robot's stop)."""
    lim = design.mpc.limits
    if design.kind == "ackermann":
        return lim.with_steering_stop(design.robot.nominal.steering_limit)
    return lim


def polar_pid_steering_rate(design: Design) -> float:
    """The fastest steering of polar+PID [rad/s]: its command rate limit or the actuator's."""
    return min(design.limits.steering_rate if design.limits is not None else math.inf,
               design.robot.true.steering_rate_limit)


def declared_for(lim: Limits, kind: str, period: float) -> tuple[DeclaredLimit, ...]:
    """``lim`` as judged limits of a run whose controller has ``period`` [s]; the finite ones
    only (a steering limit None declares none)."""
    car = kind == "ackermann"
    torques = ("tau",) if car else ("tau_left", "tau_right")
    out = []

    def add(name: str, value: float | None, signals: tuple[str, ...], rule: str, unit: str,
            per: float = 0.0) -> None:
        if value is not None and math.isfinite(value):
            out.append(DeclaredLimit(name, float(value), signals, rule, unit, per))

    add("torque", lim.torque, torques, "abs", "N m")
    add("speed_max", lim.speed_max, ("v",), "upper", "m/s")
    add("speed_min", lim.speed_min, ("v",), "lower", "m/s")
    if car:
        add("steering", lim.steering, ("steering",), "abs", "rad")
        add("steering_rate", lim.steering_rate, ("steering",), "rate", "rad/s", period)
    else:
        add("omega", lim.omega, ("omega",), "abs", "rad/s")
    return tuple(out)


def declared_limits(design: Design) -> tuple[DeclaredLimit, ...]:
    """The limits binding the controller ``design`` runs (module docstring); () when it
    declares none."""
    if design.controller == "mpc" and design.mpc is not None:
        return declared_for(mpc_limits(design), design.kind, design.mpc.period)
    if design.limits is not None:
        return declared_for(design.limits, design.kind, design.simulation.dt)
    return ()


def command_channels(design: Design) -> dict[str, float]:
    """Each command channel and its limit (its range is twice the limit): the MPC's limits
    where the design has an MPC, else the PID's torque limit and the steering stop."""
    if design.kind == "ackermann":
        if design.mpc is not None:
            lim = mpc_limits(design)
            return {"tau": lim.torque, "steering": lim.steering}
        return {"tau": design.speed_pid.limit,
                "steering": design.robot.nominal.steering_limit}
    torque = design.mpc.limits.torque if design.mpc is not None else design.wheel_pid.limit
    return {"tau_left": torque, "tau_right": torque}


def run_torque_limit(design: Design, controller: str) -> float:
    """The torque limit of the run of ``controller`` ("mpc" or the PID loops) [N m]."""
    return design.mpc.limits.torque if controller == "mpc" else speed_pid(design).limit


def limit_table(design: Design) -> dict[str, dict[str, float | None]]:
    """Each declared limit as polar+PID and the MPC are bound by it (None: not bound)."""
    lim = mpc_limits(design)
    polar = design.polar

    def fin(v: float) -> float | None:
        return v if math.isfinite(v) else None

    out: dict[str, dict[str, float | None]] = {
        "torque": {"polar_pid": fin(speed_pid(design).limit), "mpc": fin(lim.torque)},
        "speed_max": {"polar_pid": polar.v_max, "mpc": fin(lim.speed_max)},
        "speed_min": {"polar_pid": -polar.v_max, "mpc": fin(lim.speed_min)},
    }
    if design.kind == "diffdrive":
        out["omega"] = {"polar_pid": polar.w_max, "mpc": fin(lim.omega)}
    else:
        out["steering"] = {"polar_pid": polar.w_max, "mpc": lim.steering}
        out["steering_rate"] = {"polar_pid": fin(polar_pid_steering_rate(design)),
                                "mpc": fin(lim.steering_rate)}
    return out


def unlike_limits(design: Design) -> list[str]:
    """Where polar+PID and the MPC of ``design`` are not bound alike, one phrase each."""
    if design.mpc is None or design.polar is None:
        return []
    lim, polar, pid = mpc_limits(design), design.polar, speed_pid(design)
    out = []

    def differ(a: float, b: float) -> bool:
        if math.isinf(a) or math.isinf(b):
            return a != b
        return abs(a - b) > 1e-9 * max(1.0, abs(a), abs(b))

    where_pid = "control.speed" if design.kind == "ackermann" else "control.wheels"
    if differ(pid.limit, lim.torque):
        out.append(f"torque: {where_pid}.torque_limit = {pid.limit:g} N m, "
                   f"control.mpc.limits.torque = {lim.torque:g} N m")
    if differ(polar.v_max, lim.speed_max) or differ(-polar.v_max, lim.speed_min):
        out.append(f"speed: control.polar.v_max = {polar.v_max:g} m/s, control.mpc.limits "
                   f"speed_min/speed_max = {lim.speed_min:g}/{lim.speed_max:g} m/s")
    if design.kind == "diffdrive":
        if differ(polar.w_max, lim.omega):
            out.append(f"yaw rate: control.polar.w_max = {polar.w_max:g} rad/s, "
                       f"control.mpc.limits.omega = {lim.omega:g} rad/s")
    else:
        if differ(polar.w_max, lim.steering):
            out.append(f"steering: control.polar.steering_max_deg = "
                       f"{math.degrees(polar.w_max):g}, control.mpc.limits.steering_deg = "
                       f"{math.degrees(lim.steering):g}")
        loop_rate = polar_pid_steering_rate(design)
        if differ(loop_rate, lim.steering_rate):
            out.append(f"steering rate: polar+PID {math.degrees(loop_rate):g} deg/s, "
                       f"control.mpc.limits.steering_rate_deg_s = "
                       f"{math.degrees(lim.steering_rate):g}")
    return out
