"""The closed loop of one control period, composed from the blocks into one CasADi function.

Timing of one step k (the same for every design, documented once here):
  1. measure: the controller sees what the sensors reported at the end of step k-1 (measured
     wheel speeds = last encoder increment / dT, odometry pose; for Ackermann the true pose and
     speed, as the seed's car has no encoders);
  2. compute: reference generator, outer controller (polar, or an external command such as the
     MPC's), (v, omega) -> wheel split, inner PID loops; commands are saturated;
  3. hold the commands over [t_k, t_k + dT] and integrate the plant (seed Euler or RK4);
  4. the encoders read the new state, odometry integrates the increments;
  5. log every signal: row k+1 = the state after step k with the commands applied during it.
With ``delay_steps = d`` (the design's ``control.compute_delay = "period"`` is d = 1; a sweep's
``uncertainty.loop.compute_delay_samples`` any small d) the commands computed in step k are
applied during step k+d (a controller that needs its period to compute), through a buffer of
the last d commands; the MPC, an external controller, delays its own commands by its period
instead. With ``delay_buffer = D`` the buffer holds D commands and the delay is the loop
parameter ``delay_steps`` (0..D, one compiled step for robots with different delays).
With ``latency = L`` [s] (the design's ``simulation.latency``) every command, the MPC's too,
reaches the plant L after it was computed, on top of the compute delay: with L = n dT + f
(0 <= f < dT) step k holds the command of step k-n-1 for f, then that of step k-n for the
rest of the step (the integrator splits the step at f; the log shows the latter).
An Ackermann plant with a steering actuator (``AckermannParams.actuated``) carries the wheel
angle ``steering_actual``; ``steering`` is the command.

The step is ``step(z, ext) -> (z_next, log)`` with the whole state z flat; the simulator runs it
with ``mapaccum`` so that no Python sits in the loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import casadi as ca
import numpy as np

from toolbox.controllers.pid import PID, PIDGains
from toolbox.controllers.polar import PolarController, PolarGains
from toolbox.controllers.trajectory import Path, StraightLine
from toolbox.errors import SimulationError
from toolbox.model.integrators import (
    rk4_ackermann_actuated_step,
    rk4_ackermann_step,
    rk4_diffdrive_step,
    seed_ackermann_actuated_step,
    seed_ackermann_step,
    seed_diffdrive_step,
    wheel_speeds,
)
from toolbox.model.params import Robot
from toolbox.model.sensors import EncoderMode, Encoders, Odometry
from toolbox.model.symbolic import is_unbounded, saturate
from toolbox.sim.references import (
    BodySpeedReference,
    CarSpeedReference,
    LineReference,
    PathReference,
    PointReference,
    Reference,
    WheelSpeedReference,
    ramp_fraction,
)
from toolbox.sim.symparams import ParamPack

Integrator = Literal["seed", "rk4"]

DIFF_PLANT = ("x", "y", "theta", "v", "omega", "phi_left", "phi_right")
ACK_PLANT = ("x", "y", "theta", "v", "omega")

UNITS = {
    "t": "s", "x": "m", "y": "m", "theta": "rad", "v": "m/s", "omega": "rad/s",
    "phi_left": "rad", "phi_right": "rad", "x_odo": "m", "y_odo": "m", "theta_odo": "rad",
    "v_left_meas": "m/s", "v_right_meas": "m/s", "v_left_true": "m/s", "v_right_true": "m/s",
    "v_odo": "m/s", "omega_odo": "rad/s",
    "tau_left": "N m", "tau_right": "N m", "tau": "N m", "steering": "rad",
    "sat_left": "1", "sat_right": "1", "sat": "1", "sat_v": "1", "sat_w": "1",
    "v_ref": "m/s", "omega_ref": "rad/s", "steering_ref": "rad",
    "v_left_ref": "m/s", "v_right_ref": "m/s", "x_ref": "m", "y_ref": "m",
    "heading_error": "rad", "distance": "m", "direction": "1", "steering_actual": "rad",
}


@dataclass(frozen=True)
class ExternalCommand:
    """The loop takes its commands from outside (e.g. an MPC), held between samples.

    ``names`` are the command names, ``limits`` their symmetric saturation (inf: none).
    """

    names: tuple[str, ...]
    limits: tuple[float, ...]


MAX_DELAY_STEPS = 100  # a compute delay beyond this many periods is not a compute delay
DIVERGENCE_LIMIT = 1e6  # a speed or controller state beyond this magnitude counts as diverged
# States that grow without bound in a healthy run: the step counter, positions, accumulated
# wheel angles and encoder counts (a 1e6-tick encoder passes 1e6 counts in one revolution),
# distance along a path. Divergence is judged on the others (speeds, measured speeds, PID and
# actuator states); these only have to stay finite.
ACCUMULATING_STATES = frozenset({
    "k", "x", "y", "theta", "phi_left", "phi_right", "enc_left", "enc_right", "x_odo", "y_odo",
    "theta_odo", "traj_p", "traj_phase", "path_segment", "path_x0", "path_y0",
})


@dataclass(frozen=True)
class ClosedLoop:
    """Everything one simulation needs, already validated; build the step with ``.function``."""

    robot: Robot
    dt: float
    reference: Reference
    integrator: Integrator = "rk4"
    substeps: int = 4
    encoder_mode: EncoderMode = "counter"
    seed_normalize: bool = False
    polar: PolarGains | None = None
    wheel_pid: PIDGains | None = None
    speed_pid: PIDGains | None = None
    external: ExternalCommand | None = None
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    steering_rate: float = math.inf  # rad/s: the polar's steering command is rate-limited
    delay_steps: int = 0             # commands applied this many steps after computing
    delay_buffer: int | None = None  # D: delay_steps (<= D) is a parameter of the step
    steering_lag: bool = False       # the actuator's lag even at time constant 0 (a sweep
                                     # varies it; exp(-h/0) = 0 makes it the ideal actuator)
    latency: float = 0.0             # s: every command reaches the plant this much later

    def __post_init__(self) -> None:
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise SimulationError(f"dt must be finite and > 0, got {self.dt!r}")
        if self.substeps < 1:
            raise SimulationError(f"substeps must be >= 1, got {self.substeps!r}")
        for name in ("delay_steps", "delay_buffer"):
            value = getattr(self, name)
            if value is None and name == "delay_buffer":
                continue
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or \
                    not 0 <= value <= MAX_DELAY_STEPS:
                raise SimulationError(f"{name} must be a whole number of steps in 0.."
                                      f"{MAX_DELAY_STEPS}, got {value!r}")
        if not (math.isfinite(self.latency) and self.latency >= 0) or \
                self.latency > MAX_DELAY_STEPS * self.dt:
            raise SimulationError(f"latency must be finite, >= 0 and at most "
                                  f"{MAX_DELAY_STEPS} steps ({MAX_DELAY_STEPS * self.dt:g} s), "
                                  f"got {self.latency!r}")
        if self.delay_buffer is not None and self.delay_steps > self.delay_buffer:
            raise SimulationError(f"delay_steps {self.delay_steps} exceeds the buffer of "
                                  f"{self.delay_buffer} steps")

    @property
    def actuated(self) -> bool:
        """An Ackermann plant whose wheel angle is a state (its steering actuator)."""
        return self.kind == "ackermann" and self.robot.true.actuated

    @property
    def _rate_limited(self) -> bool:
        return (self.kind == "ackermann" and self.external is None
                and math.isfinite(self.steering_rate))

    @property
    def kind(self) -> str:
        return self.robot.kind

    # ---- layout of the flat state ------------------------------------------------------
    @cached_property
    def _parts(self) -> list[tuple[str, tuple[str, ...], np.ndarray]]:
        x0, y0, th0 = self.start
        parts: list[tuple[str, tuple[str, ...], np.ndarray]] = [("k", ("k",), np.zeros(1))]
        if self.kind == "diffdrive":
            parts.append(("plant", DIFF_PLANT, np.array([x0, y0, th0, 0, 0, 0, 0.0])))
            enc = self._encoders
            parts.append(("enc", enc.state_names, enc.initial_state()))
            odo = self._odometry
            parts.append(("odo", odo.state_names, odo.initial_state(self.start)))
        elif self.actuated:
            parts.append(("plant", (*ACK_PLANT, "steering_actual"),
                          np.array([x0, y0, th0, 0, 0.0, 0.0])))
        else:
            parts.append(("plant", ACK_PLANT, np.array([x0, y0, th0, 0, 0.0])))
        for j in range(1, self._latency_split[0] + 1):
            parts.append((f"latency{j}", (f"command_latency{j}_0", f"command_latency{j}_1"),
                          np.zeros(2)))
        traj = self._trajectory
        if traj is not None:
            parts.append(("traj", traj.state_names, traj.initial_state()))
        if self.polar is not None and self.external is None:
            parts.append(("polar", ("direction",), np.array([1.0])))
        if self.external is None:
            if self.kind == "diffdrive":
                parts.append(("pid_l", ("pid_l_i", "pid_l_e", "pid_l_sat"), np.zeros(3)))
                parts.append(("pid_r", ("pid_r_i", "pid_r_e", "pid_r_sat"), np.zeros(3)))
            else:
                parts.append(("pid", ("pid_i", "pid_e", "pid_sat"), np.zeros(3)))
            if self._rate_limited:
                parts.append(("steer_cmd", ("steering_command_prev",), np.zeros(1)))
            for j in range(1, self._buffer_steps + 1):
                # the command computed j steps ago (j = 1 keeps its original names)
                tag = "" if j == 1 else f"{j}"
                parts.append((f"delay{tag}", (f"command_delayed{tag}_0",
                                              f"command_delayed{tag}_1"), np.zeros(2)))
        return parts

    @cached_property
    def _latency_split(self) -> tuple[int, float]:
        """(commands the latency buffer holds, f [s]): latency = n dt + f, 0 <= f < dt; the
        buffer holds n + 1 commands where f > 0, n where the latency is whole steps."""
        if self.latency <= 0:
            return 0, 0.0
        n = math.floor(self.latency / self.dt + 1e-9)  # whole steps, robust to rounding
        f = self.latency - n * self.dt
        if f <= 1e-9 * self.dt:
            return n, 0.0
        return n + 1, f

    @property
    def _buffer_steps(self) -> int:
        """Commands the delay buffer holds."""
        return self.delay_steps if self.delay_buffer is None else self.delay_buffer

    @cached_property
    def state_names(self) -> tuple[str, ...]:
        return tuple(n for _, names, _ in self._parts for n in names)

    @cached_property
    def divergence_limits(self) -> np.ndarray:
        """Per state, the magnitude beyond which the run counts as diverged (inf: only
        finiteness is required, see ``ACCUMULATING_STATES``)."""
        return np.array([math.inf if n in ACCUMULATING_STATES else DIVERGENCE_LIMIT
                         for n in self.state_names])

    @cached_property
    def slices(self) -> dict[str, slice]:
        out, i = {}, 0
        for key, names, _ in self._parts:
            out[key] = slice(i, i + len(names))
            i += len(names)
        return out

    def initial_state(self) -> np.ndarray:
        return np.concatenate([init for _, _, init in self._parts]).astype(float)

    @property
    def n_external(self) -> int:
        return 0 if self.external is None else len(self.external.names)

    # ---- blocks ---------------------------------------------------------------------------
    @cached_property
    def _encoders(self) -> Encoders:
        return Encoders(self.encoder_mode, self.robot.true, self.dt)

    @cached_property
    def _odometry(self) -> Odometry:
        return Odometry(self.robot.nominal, self.dt, self.seed_normalize)

    @cached_property
    def _trajectory(self) -> StraightLine | Path | None:
        return _trajectory_of(self.reference, self.reference, self.start, self.dt)

    def _plant_step(self, x, u, p, dt):
        if self.kind == "diffdrive":
            if self.integrator == "seed":
                return seed_diffdrive_step(x, u, p, dt)
            return rk4_diffdrive_step(x, u, p, dt, self.substeps)
        if self.actuated:
            lag = self.steering_lag or self.robot.true.steering_time_constant > 0
            if self.integrator == "seed":
                return seed_ackermann_actuated_step(x, u, p, dt, lag)
            return rk4_ackermann_actuated_step(x, u, p, dt, self.substeps, lag)
        if self.integrator == "seed":
            return seed_ackermann_step(x, u, p, dt)
        return rk4_ackermann_step(x, u, p, dt, self.substeps)

    # ---- the step -----------------------------------------------------------------------
    @cached_property
    def _built(self) -> tuple[tuple[str, ...], ca.Function, tuple[str, ...], np.ndarray]:
        return self._build()

    @property
    def log_names(self) -> tuple[str, ...]:
        return self._built[0]

    @property
    def function(self) -> ca.Function:
        """step(z, ext, p) -> (z_next, log) as one CasADi function."""
        return self._built[1]

    @cached_property
    def runners(self) -> dict:
        """Compiled multi-step runners by chunk length (filled by the simulator)."""
        return {}

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return self._built[2]

    @property
    def parameters(self) -> np.ndarray:
        """The numeric value of the step's input p (every number of the design)."""
        return self._built[3].copy()

    def _build(self):
        pack = ParamPack()
        dt = pack.scalar("dt", self.dt)
        true = pack.mirror(self.robot.true, "true")
        nominal = pack.mirror(self.robot.nominal, "nominal")
        ref = pack.mirror(self.reference, "reference")
        polar_gains = pack.mirror(self.polar, "polar")
        wheel_gains = pack.mirror(self.wheel_pid, "wheel_pid")
        speed_gains = pack.mirror(self.speed_pid, "speed_pid")
        start = pack.mirror(self.start, "start")
        limits = pack.mirror(self.external.limits, "external.limits") if self.external else ()
        ramp = 0.0
        if getattr(self.reference, "ramp_time", 0.0) > 0:
            ramp = ref.ramp_time

        n = len(self.state_names)
        z = ca.SX.sym("z", n)
        ext = ca.SX.sym("ext", self.n_external)
        s = self.slices
        k = z[s["k"]][0]
        t = k * dt
        plant = z[s["plant"]]
        log: dict[str, ca.SX] = {}
        new: dict[str, ca.SX] = {"k": k + 1}

        encoders = Encoders(self.encoder_mode, true, dt)
        odometry = Odometry(nominal, dt, self.seed_normalize)
        trajectory = _trajectory_of(self.reference, ref, start, dt)

        # 1. measure
        if self.kind == "diffdrive":
            odo_state = z[s["odo"]]
            pose = ca.vertcat(odo_state[0], odo_state[1], odo_state[2])
            meas_l, meas_r = odo_state[3], odo_state[4]
        else:
            pose = ca.vertcat(plant[0], plant[1], plant[2])
            meas_v = plant[3]

        # 2. compute
        ref = self.reference
        target = None
        if trajectory is not None:
            target, new["traj"], _ = trajectory.step(z[s["traj"]], pose)
        elif isinstance(self.reference, PointReference):
            target = ca.vertcat(*ref.target)
        v_ref = w_ref = None
        if target is not None:
            log["x_ref"], log["y_ref"] = target[0], target[1]
        if self.external is not None:
            command = _clip_each(ext, limits)
        else:
            if target is not None:
                if self.polar is None:
                    raise SimulationError("a position reference needs a polar (or MPC) controller")
                polar = PolarController(polar_gains)
                out, new["polar"], heading_error, distance = polar.step(z[s["polar"]], target,
                                                                       pose)
                v_ref, w_ref = out[0], out[1]
                log["heading_error"], log["distance"] = heading_error, distance
                log["direction"] = new["polar"][0]
            elif isinstance(self.reference, BodySpeedReference):
                frac = ramp_fraction(t, ramp)
                v_ref, w_ref = ref.v * frac, ref.omega * frac
            elif isinstance(self.reference, CarSpeedReference):
                frac = ramp_fraction(t, ramp)
                v_ref, w_ref = ref.v * frac, ref.steering
            if self.kind == "diffdrive":
                command = self._wheels(z, s, new, log, ref, ramp, t, v_ref, w_ref, meas_l,
                                       meas_r, wheel_gains, nominal, dt)
            else:
                command = self._car(z, s, new, log, v_ref, w_ref, meas_v, speed_gains,
                                    nominal, dt)
            command = self._delay(z, s, new, command, pack)
        command, first, f = self._latency(z, s, new, command, pack)
        if v_ref is not None:
            log["v_ref"] = v_ref
            log["omega_ref" if self.kind == "diffdrive" else "steering_ref"] = w_ref

        # 3. integrate (split at f where a latency switches the command inside the step)
        if first is None:
            plant_next = self._plant_step(plant, command, true, dt)
        else:
            mid = self._plant_step(plant, first, true, f)
            plant_next = self._plant_step(mid, command, true, dt - f)
        new["plant"] = plant_next

        # 4. sense
        if self.kind == "diffdrive":
            inc, new["enc"] = encoders.read(z[s["enc"]], plant_next)
            new["odo"] = odometry.step(odo_state, inc)

        # 5. log (after-step values first, then what was applied during the step)
        row: dict[str, ca.SX] = {}
        plant_names = DIFF_PLANT if self.kind == "diffdrive" else ACK_PLANT
        if self.actuated:
            plant_names = (*plant_names, "steering_actual")
        for i, name in enumerate(plant_names):
            row[name] = plant_next[i]
        if self.kind == "diffdrive":
            odo_next = new["odo"]
            for i, name in enumerate(Odometry.state_names):
                row[name] = odo_next[i]
            v_odo, w_odo = odometry.body_speeds(odo_next)
            row["v_odo"], row["omega_odo"] = v_odo, w_odo
            vl, vr = wheel_speeds(plant_next[3], plant_next[4], true.encoder_wheelbase)
            row["v_left_true"], row["v_right_true"] = vl, vr
            row["tau_left"], row["tau_right"] = command[0], command[1]
        else:
            row["tau"], row["steering"] = command[0], command[1]
        row.update(log)

        z_next = ca.vertcat(*[new.get(key, z[s[key]]) for key, _, _ in self._parts])
        names = ("t", *row.keys())
        values = ca.vertcat((k + 1) * dt, *row.values())
        fn = ca.Function("closed_loop_step", [z, ext, pack.vector()], [z_next, values],
                         ["z", "ext", "p"], ["z_next", "log"])
        return names, fn, tuple(pack.names), pack.numeric()

    def _latency(self, z, s, new, command, pack: ParamPack):
        """(command at the step's end, command before the switch or None, switch time f):
        the latency buffer shifts by one and the command computed now enters it."""
        depth, f = self._latency_split
        if depth == 0:
            return command, None, None
        keys = [f"latency{j}" for j in range(1, depth + 1)]
        held = [z[s[key]] for key in keys]
        new[keys[0]] = command
        for j in range(1, depth):
            new[keys[j]] = held[j - 1]
        if f == 0.0:
            return held[-1], None, None
        # the command of step k-n acts from f on; that of step k-n-1 before it (n = depth - 1)
        late = held[-2] if depth >= 2 else command
        return late, held[-1], pack.scalar("latency_split", f)

    def _delay(self, z, s, new, command, pack: ParamPack):
        """The command applied this step: computed ``delay_steps`` steps ago (the buffer shifts
        by one; the one computed now enters it)."""
        depth = self._buffer_steps
        if depth == 0:
            return command
        keys = ["delay" if j == 1 else f"delay{j}" for j in range(1, depth + 1)]
        held = [z[s[key]] for key in keys]
        new[keys[0]] = command
        for j in range(1, depth):
            new[keys[j]] = held[j - 1]
        if self.delay_buffer is None:
            return held[-1]
        d = pack.scalar("delay_steps", float(self.delay_steps))
        applied = command
        for j in range(1, depth + 1):
            applied = ca.if_else(d == j, held[j - 1], applied)
        return applied

    def _wheels(self, z, s, new, log, ref, ramp, t, v_ref, w_ref, meas_l, meas_r, gains,
                nominal, dt):
        if gains is None:
            raise SimulationError("the differential drive needs wheel PID gains")
        if isinstance(self.reference, WheelSpeedReference):
            frac = ramp_fraction(t, ramp)
            ref_l, ref_r = ref.v_left * frac, ref.v_right * frac
        else:
            ref_l, ref_r = wheel_speeds(v_ref, w_ref, nominal.encoder_wheelbase)
        pid = PID(gains, dt)
        tau_l, new["pid_l"], sat_l = pid.step(z[s["pid_l"]], ref_l, meas_l)
        tau_r, new["pid_r"], sat_r = pid.step(z[s["pid_r"]], ref_r, meas_r)
        log["v_left_ref"], log["v_right_ref"] = ref_l, ref_r
        log["sat_left"], log["sat_right"] = sat_l, sat_r
        return ca.vertcat(tau_l, tau_r)

    def _car(self, z, s, new, log, v_ref, steering_ref, meas_v, gains, nominal, dt):
        if gains is None:
            raise SimulationError("the Ackermann car needs speed PID gains")
        tau, new["pid"], sat = PID(gains, dt).step(z[s["pid"]], v_ref, meas_v)
        log["sat"] = sat
        # the steering stop is physical: the wheel cannot turn further whatever is asked
        steering, _ = saturate(steering_ref, nominal.steering_limit)
        if self._rate_limited:
            # the declared steering-rate limit binds the polar's command as it binds the MPC's
            prev = z[s["steer_cmd"]][0]
            band = self.steering_rate * dt
            steering = prev + ca.fmin(ca.fmax(steering - prev, -band), band)
            new["steer_cmd"] = steering
        return ca.vertcat(tau, steering)


def _trajectory_of(kind: Reference, ref, start, dt) -> StraightLine | Path | None:
    """The generator for ``kind``'s reference, built on ``ref`` (numeric or its mirror)."""
    if isinstance(kind, LineReference):
        return StraightLine(start[:2], ref.target, ref.profile, dt)
    if isinstance(kind, PathReference):
        return Path(start[:2], ref.points, ref.profile, ref.threshold, dt)
    return None


def _clip_each(values, limits):
    parts = []
    for i, lim in enumerate(limits):
        parts.append(values[i] if is_unbounded(lim) else saturate(values[i], lim)[0])
    return ca.vertcat(*parts)
