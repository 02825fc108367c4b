"""The MPC closed loop of a design: checks against the rest of the design, build, simulate."""

from __future__ import annotations

import math
from typing import Any

from toolbox.errors import DesignError
from toolbox.mpc.controller import MpcController, external_command
from toolbox.mpc.fallback import PolarFallback
from toolbox.mpc.settings import MpcSettings
from toolbox.sim.closedloop import ClosedLoop
from toolbox.sim.references import (
    BodySpeedReference,
    CarSpeedReference,
    WheelSpeedReference,
)
from toolbox.sim.results import SimulationResult
from toolbox.sim.simulator import simulate

SPEED_SCENARIOS = {WheelSpeedReference: "wheel_speed", BodySpeedReference: "body_speed",
                   CarSpeedReference: "speed"}


def check_mpc(design: Any) -> MpcSettings:
    """The design's MPC settings, checked against its robot and scenario (``DesignError``)."""
    where = str(design.path)
    settings = design.mpc
    if settings is None:
        raise DesignError(where, "control.mpc", "is required for an MPC run")
    kind = SPEED_SCENARIOS.get(type(design.reference))
    if kind is not None:
        raise DesignError(where, "scenario.kind", "must be a position task (point, line or "
                          "path) for the MPC in control.mpc", kind)
    if design.kind == "ackermann" and settings.limits.steering is not None:
        stop = design.robot.nominal.steering_limit
        if settings.limits.steering > stop + 1e-12:
            raise DesignError(where, "control.mpc.limits.steering_deg",
                              f"must not exceed robot.steering_limit_deg = "
                              f"{math.degrees(stop):g}", math.degrees(settings.limits.steering))
    return settings


def steering_limit(design: Any, settings: MpcSettings) -> float:
    if design.kind != "ackermann":
        return math.inf
    return settings.limits.with_steering_stop(design.robot.nominal.steering_limit).steering


def mpc_closed_loop(design: Any, **changes: Any) -> ClosedLoop:
    """The design's loop with the MPC in the polar controller's place: same plant, sensors,
    odometry, integrator and reference; the commands come from outside, saturated.
    ``changes`` override loop fields as in ``design.closed_loop`` (e.g. the integrator)."""
    settings = check_mpc(design)
    ext = external_command(design.kind, settings, steering_limit(design, settings))
    return design.closed_loop(**changes, external=ext, polar=None)


def run_samples(design: Any) -> float:
    """The MPC samples of one run of the design's scenario."""
    return design.simulation.duration / design.mpc.period


def mpc_controller(design: Any, loop: ClosedLoop | None = None, solver: Any = None,
                   samples: float | None = None) -> MpcController:
    """The MPC for ``design`` (and its loop from ``mpc_closed_loop``); ``samples``: how many
    it will run (default: one run of the scenario, ``run_samples``), for ``jit = "auto"``."""
    settings = check_mpc(design)
    loop = loop if loop is not None else mpc_closed_loop(design)
    pid = design.speed_pid if design.kind == "ackermann" else design.wheel_pid
    fallback = PolarFallback(design.robot.nominal, design.polar, pid, settings.period,
                             settings.limits.torque, steering_limit(design, settings))
    samples = run_samples(design) if samples is None else samples
    return MpcController(loop, settings, fallback, solver, samples)


def simulate_mpc(design: Any, solver: Any = None, meta: dict | None = None,
                 **changes: Any) -> SimulationResult:
    """Run the design with its MPC; the controller's per-sample log is in
    ``result.meta["controller_log"]``. ``changes`` override loop fields (``mpc_closed_loop``)."""
    loop = mpc_closed_loop(design, **changes)
    controller = mpc_controller(design, loop, solver)
    meta = {"design": design.name, "path": str(design.path), **(meta or {}),
            "controller": "mpc", "solver": design.mpc.solver, "horizon": design.mpc.horizon,
            "period": design.mpc.period, "latency": design.simulation.latency}
    return simulate(loop, design.simulation.duration, controller=controller, meta=meta)


def uses_mpc(design: Any) -> bool:
    """Whether the design's controller is its MPC (``control.mpc.active = true``; the loader
    decides, ``Design.controller``)."""
    return getattr(design, "controller", None) == "mpc"
