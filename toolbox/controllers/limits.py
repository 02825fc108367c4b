"""The limits a controller is bound by: one dataclass for ``[control.limits]`` and the MPC's.

Which of a design's limits binds which controller is decided in one place above this one,
``toolbox.design.bindings``; here is only the value type.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace


@dataclass(frozen=True, kw_only=True)
class Limits:
    """|torque| <= torque [N m] (each wheel of the differential drive, the drive torque of the
    car); speed_min <= v <= speed_max [m/s]; |omega| <= omega [rad/s] (differential drive);
    |steering| <= steering [rad] (car; None: the robot's steering stop); |d steering / dt| <=
    steering_rate [rad/s] (car). ``inf`` (or None) where nothing is declared. Built by keyword
    only: the six fields are easy to swap by position."""

    torque: float = math.inf
    speed_max: float = math.inf
    speed_min: float = -math.inf
    omega: float = math.inf
    steering: float | None = None
    steering_rate: float = math.inf

    def with_steering_stop(self, stop: float) -> Limits:
        """These limits with a steering limit of None read as the robot's stop [rad]."""
        return self if self.steering is not None else replace(self, steering=stop)
