"""Limits shared by both controllers (``[control.limits]``), the compute delay, the steering
actuator keys of ``[robot]``, and the like-for-like rule of ``toolbox compare``.

    [robot]                          # Ackermann only: the steering actuator of the plant
    steering_rate_limit_deg_s = 183  # deg/s, the wheel angle's fastest travel (default: ideal)
    steering_time_constant = 0.02    # s, first-order lag of the wheel angle (default 0: none)

    [control]
    compute_delay = "none"           # "period": every command is applied one controller
                                     # period after the measurement it was computed from

    [control.limits]                 # one place: polar+PID and the MPC are bound alike
    torque = 2.0                     # N m, each wheel / the drive torque (PID torque_limit,
                                     # MPC input bound)
    speed_max = 1.0                  # m/s (polar v_max; MPC state bound)
    speed_min = -1.0                 # m/s, default -speed_max (the polar reverses at -v_max)
    omega = 6.0                      # rad/s, differential drive (polar w_max; MPC bound)
    steering_deg = 45.0              # Ackermann (polar steering_max_deg; MPC bound); default
                                     # the robot's stop
    steering_rate_deg_s = 183.0      # Ackermann: both controllers' steering command rate;
                                     # default the actuator's rate limit

A value given again in a controller's own table (``control.wheels.torque_limit``,
``control.polar.v_max``, ``control.mpc.limits.*``) overrides the shared one for that
controller; the loader then refuses the design (``require_like_for_like``, a cross-key rule:
every command, not only ``toolbox compare``, so that they all accept the same files) unless
``control.mpc.allow_unlike_limits = true`` says that the difference is meant.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from toolbox.controllers.limits import Limits
from toolbox.design.bindings import declared_limits, unlike_limits
from toolbox.design.rules import cross_rule, stop_exceeded
from toolbox.design.tomlread import Table
from toolbox.errors import DesignError

if TYPE_CHECKING:
    from toolbox.design.schema import Design

DELAYS = ("none", "period")
ACTUATOR_KEYS = ("steering_rate_limit_deg_s", "steering_time_constant")


def actuator_values(t: Table, kind: str) -> dict[str, float]:
    """The steering-actuator keys of ``[robot]`` (or ``[robot.true]``) as parameter values."""
    out: dict[str, float] = {}
    keys = ACTUATOR_KEYS
    if kind != "ackermann":
        for key in keys:
            if t.has(key):
                raise t.error(key, "is for the Ackermann car's steering actuator", t.data[key])
        return out
    if t.has(keys[0]):
        out["steering_rate_limit"] = math.radians(t.number(keys[0], positive=True))
    if t.has(keys[1]):
        out["steering_time_constant"] = t.number(keys[1], nonnegative=True)
    return out


def parse_control_limits(control: Table, kind: str, robot: Any) -> tuple[Limits | None,
                                                                          str]:
    """``[control.limits]`` (None when absent) and ``control.compute_delay``."""
    delay = control.string("compute_delay", "none", DELAYS)
    t = control.table("limits")
    if t is None:
        return None, delay
    torque = t.number("torque", math.inf, positive=True, allow_inf=True)
    speed_max = t.number("speed_max", math.inf, positive=True, allow_inf=True)
    speed_min = t.number("speed_min", -speed_max, allow_inf=True)
    if speed_min > 0:
        raise t.error("speed_min", "must be <= 0 (the robot starts at rest)", speed_min)
    omega, steering, rate = math.inf, None, math.inf
    nominal = robot.nominal
    if kind == "diffdrive":
        for key in ("steering_deg", "steering_rate_deg_s"):
            if t.has(key):
                raise t.error(key, "is for the Ackermann car, not the differential drive",
                              t.data[key])
        omega = t.number("omega", math.inf, positive=True, allow_inf=True)
    else:
        if t.has("omega"):
            raise t.error("omega", "is for the differential drive; the Ackermann car's yaw "
                          "rate follows from its speed and steering", t.data["omega"])
        stop = nominal.steering_limit
        steering = math.radians(t.number("steering_deg", math.degrees(stop), positive=True))
        if steering > stop + 1e-12:
            raise stop_exceeded(t.where, t.key("steering_deg"), steering, stop)
        default_rate = math.degrees(nominal.steering_rate_limit)
        rate = math.radians(t.number("steering_rate_deg_s", default_rate, positive=True,
                                     allow_inf=True))
    t.finish()
    return Limits(torque=torque, speed_max=speed_max, speed_min=speed_min, omega=omega,
                  steering=steering, steering_rate=rate), delay


def polar_caps(limits: Limits | None, kind: str) -> tuple[float | None, float | None]:
    """Defaults of the polar controller's (v_max, w_max or steering_max) from the shared
    limits, None where they declare nothing."""
    if limits is None:
        return None, None
    v = limits.speed_max if math.isfinite(limits.speed_max) else None
    if kind == "diffdrive":
        return v, limits.omega if math.isfinite(limits.omega) else None
    return v, limits.steering


# ---- like for like ---------------------------------------------------------------------------
def require_like_for_like(design: Design) -> None:
    """``DesignError`` (one line) unless both controllers are bound alike or the design says
    the difference is meant (``control.mpc.allow_unlike_limits = true``)."""
    if design.mpc is None or design.mpc.allow_unlike_limits:
        return
    diffs = unlike_limits(design)
    if diffs:
        raise DesignError(str(design.path), "control.limits",
                          "must bind polar+PID and the MPC alike (declare "
                          "them once under [control.limits], or set control.mpc."
                          "allow_unlike_limits = true); they differ in " + "; ".join(diffs))


@cross_rule
def limits_bind_both_controllers(design: Design) -> None:
    """A design with polar+PID and an MPC binds both alike (``require_like_for_like``)."""
    require_like_for_like(design)


@cross_rule
def limit_excess_needs_limits(design: Design) -> None:
    """``requirements.scenario.limit_excess_max_pct`` needs a limit to judge: one declared
    for the controller that runs (``design/bindings.py``)."""
    req = design.requirements
    if req is None or req.scenario is None or req.scenario.limit_excess_max_pct is None:
        return
    if not declared_limits(design):
        where = ("control.mpc.limits" if design.controller == "mpc"
                 else "[control.limits]")
        raise DesignError(str(design.path), "requirements.scenario.limit_excess_max_pct",
                          f"needs a limit to judge, and the {design.controller} controller "
                          f"this design runs is bound by none (declare them in {where})")
