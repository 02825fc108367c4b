"""An independent, plain-Python transcription of the seed's course code (the oracle).

Written from the course slides and the course code's difference equations, one object per
course class, floats only, in the course's evaluation order. The toolbox composes the same
equations symbolically and compiles them; the seed-mode tests require both to agree exactly.
"""

from __future__ import annotations

import math


def normalize_angle(a: float) -> float:
    while a > math.pi:
        a = a - 2 * math.pi
    while a < -math.pi:
        a = a + 2 * math.pi
    return a


class PIDSat:
    def __init__(self, kp, ki, kd, saturation, antiwindup=False):
        self.kp, self.ki, self.kd = kp, ki, kd
        self.saturation = saturation
        self.antiwindup = antiwindup
        self.i_out = 0.0
        self.prev_error = 0.0
        self.in_saturation = False

    def evaluate(self, delta_t, target, current):
        error = target - current
        derivative = (error - self.prev_error) / delta_t
        self.prev_error = error
        if not self.antiwindup or not self.in_saturation:
            self.i_out = self.i_out + self.ki * error * delta_t
        output = self.kp * (target - current) + self.i_out + derivative * self.kd
        if output > self.saturation:
            output = self.saturation
            self.in_saturation = True
        elif output < -self.saturation:
            output = -self.saturation
            self.in_saturation = True
        else:
            self.in_saturation = False
        return output


class Polar2DController:
    def __init__(self, kp_lin, v_max, kp_ang, w_max):
        self.linear = PIDSat(kp_lin, 0, 0, v_max)
        self.angular = PIDSat(kp_ang, 0, 0, w_max)

    def evaluate(self, delta_t, xt, yt, pose):
        x, y, theta = pose
        dx = xt - x
        dy = yt - y
        target_heading = math.atan2(dy, dx)
        distance = math.sqrt(dx * dx + dy * dy)
        heading_error = normalize_angle(target_heading - theta)
        if heading_error > math.pi / 2 or heading_error < -math.pi / 2:
            distance = -distance
            heading_error = normalize_angle(heading_error + math.pi)
        v_target = self.linear.evaluate(delta_t, distance, 0.0)
        w_target = self.angular.evaluate(delta_t, heading_error, 0.0)
        return v_target, w_target


class VirtualRobot:
    ACCEL, CRUISE, DECEL, TARGET = 0, 1, 2, 3

    def __init__(self, p_target, vmax, acc, dec):
        self.p_target, self.vmax, self.accel, self.decel = p_target, vmax, acc, dec
        self.v = 0.0
        self.p = 0.0
        self.phase = self.ACCEL
        self.decel_distance = 0.5 * vmax * vmax / dec

    def evaluate(self, delta_t):
        if self.phase == self.ACCEL:
            self.p = self.p + self.v * delta_t + self.accel * delta_t * delta_t / 2
            self.v = self.v + self.accel * delta_t
            distance = self.p_target - self.p
            if distance < 0:
                distance = 0
            if self.v >= self.vmax:
                self.v = self.vmax
                self.phase = self.CRUISE
            elif distance <= self.decel_distance:
                v_exp = math.sqrt(2 * self.decel * distance)
                if v_exp < self.v:
                    self.phase = self.DECEL
        elif self.phase == self.CRUISE:
            self.p = self.p + self.vmax * delta_t
            distance = self.p_target - self.p
            if distance <= self.decel_distance:
                self.phase = self.DECEL
        elif self.phase == self.DECEL:
            self.p = self.p + self.v * delta_t - self.decel * delta_t * delta_t / 2
            v = self.v - self.decel * delta_t
            if v >= 0:
                self.v = v
            if self.p >= self.p_target:
                self.v = 0
                self.p = self.p_target
                self.phase = self.TARGET
        else:
            self.v = 0
            self.p = self.p_target


class StraightLine2DMotion:
    def __init__(self, vmax, acc, dec, start, end):
        self.xs, self.ys = start
        dx = end[0] - self.xs
        dy = end[1] - self.ys
        self.heading = math.atan2(dy, dx)
        self.distance = math.sqrt(dx * dx + dy * dy)
        self.robot = VirtualRobot(self.distance, vmax, acc, dec)

    def evaluate(self, delta_t):
        self.robot.evaluate(delta_t)
        return (self.xs + self.robot.p * math.cos(self.heading),
                self.ys + self.robot.p * math.sin(self.heading))


class TwoWheelsCart2DEncodersOdometry:
    def __init__(self, mass, radius, lin_friction, ang_friction, r_traction_left,
                 r_traction_right, traction_wheelbase, r_encoder_left, r_encoder_right,
                 encoder_wheelbase, encoder_ticks):
        self.M, self.b, self.beta = mass, lin_friction, ang_friction
        self.Iz = 0.5 * mass * radius * radius
        self.v = self.w = self.x = self.y = self.theta = 0.0
        self.traction_wheelbase = traction_wheelbase
        self.r_traction_left, self.r_traction_right = r_traction_left, r_traction_right
        self.r_encoder_left, self.r_encoder_right = r_encoder_left, r_encoder_right
        self.encoder_wheelbase = encoder_wheelbase
        self.encoder_resolution = 2 * math.pi / encoder_ticks
        self.x_r = self.y_r = self.theta_r = 0.0
        self.vleft = self.vright = 0.0
        self.ticks_left = self.ticks_right = 0

    def evaluate(self, delta_t, torque_left, torque_right):
        f_left = torque_left / self.r_traction_left
        f_right = torque_right / self.r_traction_right
        f = f_left + f_right
        t = self.traction_wheelbase * (f_right - f_left)
        new_v = self.v * (1 - self.b * delta_t / self.M) + delta_t * f / self.M
        new_w = self.w * (1 - self.beta * delta_t / self.Iz) + delta_t * t / self.Iz
        self.x = self.x + self.v * delta_t * math.cos(self.theta)
        self.y = self.y + self.v * delta_t * math.sin(self.theta)
        self.theta = self.theta + delta_t * self.w
        self.v = new_v
        self.w = new_w
        vl = self.v - self.w * self.encoder_wheelbase / 2
        vr = self.v + self.w * self.encoder_wheelbase / 2
        n_left = int((vl / self.r_encoder_left) * (delta_t / self.encoder_resolution))
        n_right = int((vr / self.r_encoder_right) * (delta_t / self.encoder_resolution))
        self.ticks_left += n_left
        self.ticks_right += n_right
        delta_rot_left = n_left * self.encoder_resolution
        delta_rot_right = n_right * self.encoder_resolution
        p_left = delta_rot_left * self.r_encoder_left
        p_right = delta_rot_right * self.r_encoder_right
        self.vleft = p_left / delta_t
        self.vright = p_right / delta_t
        delta_p = (p_left + p_right) / 2
        delta_theta = (p_right - p_left) / self.encoder_wheelbase
        self.x_r = self.x_r + delta_p * math.cos(self.theta_r + delta_theta / 2)
        self.y_r = self.y_r + delta_p * math.sin(self.theta_r + delta_theta / 2)
        self.theta_r = normalize_angle(self.theta_r + delta_theta)


class AckermannSteering:
    def __init__(self, mass, lin_friction, r_traction, wheelbase):
        self.M, self.b, self.r_wheels, self.l_wb = mass, lin_friction, r_traction, wheelbase
        self.v = self.w = self.x = self.y = self.theta = 0.0

    def evaluate(self, delta_t, torque, steering_angle):
        force = torque / self.r_wheels
        new_v = self.v * (1 - self.b * delta_t / self.M) + delta_t * force / self.M
        if steering_angle == 0:
            new_w = 0
        else:
            curvature_radius = self.l_wb / math.tan(steering_angle)
            new_w = new_v / curvature_radius
        self.x = self.x + self.v * delta_t * math.cos(self.theta)
        self.y = self.y + self.v * delta_t * math.sin(self.theta)
        self.theta = self.theta + delta_t * self.w
        self.v = new_v
        self.w = new_w


# ---- the five seed scenarios, as the course's RoboticSystem.run() loops ---------------------

DIFF_ROBOT = (1.0, 0.3, 0.9, 0.8, 0.04, 0.04, 0.4, 0.03, 0.03, 0.5, 4096)


def diffdrive_wheel_speed(steps: int = 600, dt: float = 0.005) -> list[tuple[float, ...]]:
    cart = TwoWheelsCart2DEncodersOdometry(*DIFF_ROBOT)
    left = PIDSat(1.0, 5.0, 0.0, math.inf)
    right = PIDSat(1.0, 5.0, 0.0, math.inf)
    rows = []
    for _ in range(steps):
        tl = left.evaluate(dt, -1.0, cart.vleft)
        tr = right.evaluate(dt, 1.0, cart.vright)
        cart.evaluate(dt, tl, tr)
        rows.append(_diff_row(cart, tl, tr))
    return rows


def diffdrive_trajectory(steps: int = 600, dt: float = 0.005) -> list[tuple[float, ...]]:
    cart = TwoWheelsCart2DEncodersOdometry(*DIFF_ROBOT)
    left = PIDSat(1.0, 5.0, 0.0, math.inf)
    right = PIDSat(1.0, 5.0, 0.0, math.inf)
    polar = Polar2DController(4.0, 1.0, 8.0, 6.0)
    line = StraightLine2DMotion(1.0, 1.5, 1.5, (0.0, 0.0), (1.5, 1.5))
    rows = []
    for _ in range(steps):
        xt, yt = line.evaluate(dt)
        v_ref, w_ref = polar.evaluate(dt, xt, yt, (cart.x_r, cart.y_r, cart.theta_r))
        vref_l = v_ref - w_ref * cart.encoder_wheelbase / 2
        vref_r = v_ref + w_ref * cart.encoder_wheelbase / 2
        tl = left.evaluate(dt, vref_l, cart.vleft)
        tr = right.evaluate(dt, vref_r, cart.vright)
        cart.evaluate(dt, tl, tr)
        rows.append(_diff_row(cart, tl, tr))
    return rows


def _diff_row(cart, tl, tr):
    return (cart.x, cart.y, cart.theta, cart.v, cart.w, cart.x_r, cart.y_r, cart.theta_r,
            cart.vleft, cart.vright, tl, tr)


DIFF_COLUMNS = ("x", "y", "theta", "v", "omega", "x_odo", "y_odo", "theta_odo",
                "v_left_meas", "v_right_meas", "tau_left", "tau_right")
ACK_COLUMNS = ("x", "y", "theta", "v", "omega", "tau", "steering")


def ackermann_speed(steps: int = 5000, dt: float = 0.001) -> list[tuple[float, ...]]:
    car = AckermannSteering(10, 0.8, 0.02, 0.15)
    pid = PIDSat(2.0, 2.0, 0, 5, True)
    rows = []
    for _ in range(steps):
        torque = pid.evaluate(dt, 1.5, car.v)
        car.evaluate(dt, torque, 0)
        rows.append((car.x, car.y, car.theta, car.v, car.w, torque, 0.0))
    return rows


def ackermann_polar(steps: int = 10000, dt: float = 0.001, target=(0.5, 0.5),
                    robot=(10, 0.8, 0.02, 0.15), pid=(2.0, 2.0, 0, 5),
                    polar=(1.0, 2.0, 1.0, math.pi / 4), line=None) -> list[tuple[float, ...]]:
    car = AckermannSteering(*robot)
    speed = PIDSat(*pid, True)
    polar_c = Polar2DController(*polar)
    traj = StraightLine2DMotion(*line, (0.0, 0.0), target) if line else None
    rows = []
    for _ in range(steps):
        xt, yt = traj.evaluate(dt) if traj else target
        vref, steering = polar_c.evaluate(dt, xt, yt, (car.x, car.y, car.theta))
        torque = speed.evaluate(dt, vref, car.v)
        car.evaluate(dt, torque, steering)
        rows.append((car.x, car.y, car.theta, car.v, car.w, torque, steering))
    return rows


def ackermann_trajectory(steps: int = 10000, dt: float = 0.001) -> list[tuple[float, ...]]:
    return ackermann_polar(steps, dt, target=(5.0, 5.0), robot=(10, 0.8, 0.5, 2.0),
                           pid=(50.0, 10.0, 0, math.inf),
                           polar=(1.0, 3.0, 5.0, math.radians(40)), line=(1.0, 1.5, 1.5))
