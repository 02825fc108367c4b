"""The typed form of a design file (see docs/design-files.md for every key)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from toolbox.controllers.pid import PIDGains
from toolbox.controllers.polar import PolarGains
from toolbox.model.params import Robot
from toolbox.model.sensors import EncoderMode
from toolbox.sim.closedloop import ClosedLoop, Integrator
from toolbox.sim.references import Reference

if TYPE_CHECKING:
    from toolbox.controllers.limits import Limits
    from toolbox.design.requirements import Requirements
    from toolbox.design.uncertainty_section import RobustRequirements, Uncertainty
    from toolbox.mpc.settings import MpcSettings

Mode = Literal["seed", "accurate"]
# What ``toolbox simulate`` (``run_design``) runs, decided once by the loader:
# "pid" the speed loop(s) alone (speed scenarios), "polar_pid" the polar controller over the
# PID loop(s), "mpc" the MPC of [control.mpc] (``active = true``) over the plant
Controller = Literal["pid", "polar_pid", "mpc"]
CONTROLLER_LABELS = {"pid": "PID speed loop", "polar_pid": "polar + PID", "mpc": "MPC"}


@dataclass(frozen=True)
class SimulationSettings:
    """dt [s], duration [s], integrator, RK4 substeps, start pose (x [m], y [m], theta [rad]),
    latency [s]: every command reaches the plant this long after it was computed, on top of
    ``control.compute_delay`` (``ClosedLoop.latency``)."""

    dt: float
    duration: float
    integrator: Integrator
    substeps: int
    start: tuple[float, float, float]
    latency: float = 0.0


@dataclass(frozen=True)
class Design:
    """One design file, loaded and checked. ``requirements`` and ``mpc`` are parsed by their
    own modules (``design/requirements.py``, ``design/mpc_section.py``). ``controller`` is
    what a run of the design uses; ``warnings`` are one-line notes for the user (e.g. a degree
    key whose value looks like radians), which every command prints."""

    path: Path
    name: str
    description: str
    mode: Mode
    robot: Robot
    simulation: SimulationSettings
    encoder: EncoderMode
    reference: Reference
    wheel_pid: PIDGains | None = None
    speed_pid: PIDGains | None = None
    polar: PolarGains | None = None
    mpc: MpcSettings | None = None
    requirements: Requirements | None = None
    source: str = field(default="", repr=False)
    controller: Controller = "polar_pid"
    warnings: tuple[str, ...] = ()
    uncertainty: Uncertainty | None = None  # design/uncertainty_section.py
    robust: RobustRequirements | None = None  # [requirements.robust]
    limits: Limits | None = None  # [control.limits] (design/limits_section.py)
    compute_delay: str = "none"   # "period": commands applied one controller period late

    @property
    def kind(self) -> str:
        return self.robot.kind

    @property
    def delay_steps(self) -> int:
        """Control periods between a measurement and the command computed from it acting."""
        return 1 if self.compute_delay == "period" else 0

    @property
    def controller_label(self) -> str:
        """What runs, for people: "polar + PID", "PID speed loop", "MPC (rti, N = 20, ...)"."""
        if self.controller == "mpc" and self.mpc is not None:
            return (f"MPC ({self.mpc.solver}, N = {self.mpc.horizon}, "
                    f"T = {self.mpc.period:g} s)")
        return CONTROLLER_LABELS[self.controller]

    def closed_loop(self, **changes: Any) -> ClosedLoop:
        """The polar/PID closed loop this design describes; ``changes`` override its fields."""
        loop = ClosedLoop(
            robot=self.robot,
            dt=self.simulation.dt,
            reference=self.reference,
            integrator=self.simulation.integrator,
            substeps=self.simulation.substeps,
            encoder_mode=self.encoder,
            seed_normalize=self.mode == "seed",
            polar=self.polar,
            wheel_pid=self.wheel_pid,
            speed_pid=self.speed_pid,
            start=self.simulation.start,
            steering_rate=self.limits.steering_rate if self.limits is not None else math.inf,
            delay_steps=self.delay_steps,
            latency=self.simulation.latency,
        )
        return replace(loop, **changes) if changes else loop

    def _repr_html_(self) -> str:
        """A notebook's view: the design's robot, controllers and scenario, with its figure."""
        from toolbox.sim.notebook import html_summary
        from toolbox.sim.plotting import scenario_figure

        rows: list[tuple[str, object]] = [("file", str(self.path)), ("robot", self.kind),
                                          ("mode", self.mode), ("dt [s]", self.simulation.dt),
                                          ("duration [s]", self.simulation.duration)]
        for label, gains in (("wheel PID", self.wheel_pid), ("speed PID", self.speed_pid)):
            if gains is not None:
                rows.append((f"{label} kp, ki [1/s], kd [s]",
                             f"{gains.kp:g}, {gains.ki:g}, {gains.kd:g}"))
        if self.polar is not None:
            rows.append(("polar kp_lin, kp_ang", f"{self.polar.kp_lin:g}, {self.polar.kp_ang:g}"))
        rows.append(("MPC", "yes" if self.mpc is not None else "no"))
        rows.append(("scenario", type(self.reference).__name__))
        fig = scenario_figure(self.reference, self.simulation.start, self.simulation.duration)
        return html_summary(f"Design {self.name}: {self.description}", rows, fig)
