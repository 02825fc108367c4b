"""Random speed-step designs for the step-goal property test (``test_step_goal_property.py``).

A design is drawn from a seeded generator over orders of magnitude, far from the shipped robots:
mass 0.05 to 5000 kg, speed time constants M / b from 0.01 to 1000 s (linear friction
from 5e-5 to 5e5 N s/m), wheel radius 0.5 % to 40 % of the track, dt from 1/400 to 1/40 of the
fastest closed-loop time asked for, both robot kinds, seed Euler or RK4, counter or ideal
encoders, with or without a torque limit, wheel-speed or body-speed steps of either sign. The
goals: an overshoot of 1 to 20 % and a settling time of 0.2 to 3 times the speed time constant
(at least 40 controller periods, so that the goal is not a few samples).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _log(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(10 ** rng.uniform(math.log10(lo), math.log10(hi)))


@dataclass(frozen=True)
class StepGoalCase:
    text: str  # the design file (TOML)
    loop: str
    basis: str
    overshoot_pct: float
    settling_s: float
    tau_s: float  # the speed time constant M / b

    def describe(self) -> str:
        return (f"loop {self.loop} ({self.basis}), overshoot {self.overshoot_pct:.4g} %, "
                f"settling {self.settling_s:.4g} s, tau {self.tau_s:.4g} s\n{self.text}")


def random_case(rng: np.random.Generator, index: int) -> StepGoalCase:
    """One random speed design with its step goals (``index`` names it)."""
    kind = "ackermann" if rng.uniform() < 0.4 else "diffdrive"
    mass = _log(rng, 0.05, 5000.0)
    tau = _log(rng, 0.01, 1000.0)  # the speed time constant M / b
    friction = mass / tau
    overshoot = float(rng.uniform(1.0, 20.0))
    settling = tau * _log(rng, 0.2, 3.0)
    dt = settling / _log(rng, 40.0, 400.0)
    settling = max(settling, 40 * dt)
    steps = 6 * math.ceil(settling / dt)  # the run: six settling times
    duration = steps * dt
    integrator = "seed" if rng.uniform() < 0.3 else "rk4"
    track = _log(rng, 0.05, 3.0)
    radius = track * _log(rng, 0.005, 0.4)
    speed = float(rng.choice([-1.0, 1.0])) * _log(rng, 0.01, 10.0)
    basis = "implemented" if rng.uniform() < 0.5 else "continuous"
    lines = [f'name = "step_goal_{index}"', 'mode = "accurate"', "", "[robot]",
             f'kind = "{kind}"', f"mass = {mass!r}", f"lin_friction = {friction!r}"]
    if kind == "ackermann":
        lines += [f"traction_radius = {radius!r}", f"wheelbase = {track * 1.5!r}"]
        loop = "speed"
        scenario = ['kind = "speed"', f"v = {speed!r}"]
        force = friction * abs(speed)  # the steady drive force at the step's speed
    else:
        body = track / 2
        iz = mass * body * body / 2
        ang_friction = iz / (tau * _log(rng, 0.3, 3.0))  # the yaw mode 0.3 to 3 x as fast
        arm = track * rng.uniform(0.3, 0.6)
        # counter encoders fine enough that one tick per step is at most 0.5 % of the step
        # (coarser ones make the true speed ripple: design_warnings says so)
        ticks = math.ceil(2 * math.pi * radius / (dt * 0.005 * abs(speed)))
        lines += [f"body_radius = {body!r}", f"ang_friction = {ang_friction!r}",
                  f"traction_radius_left = {radius!r}", f"traction_radius_right = {radius!r}",
                  f"torque_arm = {arm!r}", f"encoder_radius_left = {radius!r}",
                  f"encoder_radius_right = {radius!r}", f"encoder_wheelbase = {track!r}",
                  f"encoder_ticks = {min(ticks, 10**9)}"]
        if rng.uniform() < 0.5:
            other = speed * float(rng.uniform(0.5, 1.0))  # one sign: the v mode leads
            scenario = ['kind = "wheel_speed"', f"v_left = {speed!r}", f"v_right = {other!r}"]
            loop = "v"
            force = friction * abs(speed)
        else:
            omega = speed / track * float(rng.uniform(-2.0, 2.0))
            scenario = ['kind = "body_speed"', f"v = {speed!r}", f"omega = {omega!r}"]
            loop = str(rng.choice(["v", "omega"]))
            force = friction * abs(speed) + ang_friction * abs(omega) / arm
    lines += ["", "[simulation]", f"dt = {dt!r}", f"duration = {duration!r}",
              f'integrator = "{integrator}"']
    if kind == "diffdrive":
        encoder = "ideal" if rng.uniform() < 0.4 or ticks > 10**9 else "counter"
        lines += ["", "[sensors]", f'encoder = "{encoder}"']
    table = "speed" if kind == "ackermann" else "wheels"
    lines += ["", f"[control.{table}]", "kp = 1.0", "ki = 1.0", "kd = 0.0"]
    if rng.uniform() < 0.3:  # a torque limit the step leans on: 3 to 30 x the steady torque
        lines.append(f"torque_limit = {force * radius * _log(rng, 3.0, 30.0)!r}")
    lines += ["", "[scenario]", *scenario, "", "[requirements.scenario]",
              f"max_overshoot_pct = {overshoot!r}", f"settling_time_s = {settling!r}"]
    return StepGoalCase("\n".join(lines) + "\n", loop, basis, overshoot, settling, tau)
