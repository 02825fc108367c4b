"""Small builders shared by tests."""

from __future__ import annotations

import math

import numpy as np

from toolbox.closedloop import ClosedLoop, ExternalCommand
from toolbox.references import PointReference


class ConstantCommand:
    """An external controller that holds one command for ever (open-loop plant)."""

    period_steps = 1

    def __init__(self, command):
        self.value = np.asarray(command, dtype=float)

    def initial_state(self):
        return None

    def command(self, state, t, observation):
        return self.value, None, {}


def constant_torque_loop(robot, encoder_mode, torque, dt, integrator="rk4"):
    names = ("tau_left", "tau_right") if robot.kind == "diffdrive" else ("tau", "steering")
    loop = ClosedLoop(robot, dt, PointReference((1.0, 0.0)), integrator=integrator,
                      encoder_mode=encoder_mode,
                      external=ExternalCommand(names, (math.inf, math.inf)))
    return loop, ConstantCommand(torque)
