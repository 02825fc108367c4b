"""Plausibility warnings for units (issue 21): a wheel radius far from the body size, a speed or
yaw-rate limit the wheels cannot reach, a degree-looking value in a rad/s key, and a steering
error that blames the key that looks wrong. Warnings, not errors: the design still loads, and
every command prints them (``Design.warnings``).

Oracles: the reach against the plant itself (an open-loop run at the torque limit, settled over
twelve time constants: within e^-12 of its final value, so 1e-4 either side of the threshold is
outside the simulation's error); the shipped designs and random plausible robots as the
no-false-warning set.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from tests_helpers import ROOT, constant_torque_loop

from toolbox.cli import main
from toolbox.design import load_design
from toolbox.design.rules import REACH_MARGIN
from toolbox.errors import DesignError
from toolbox.sim.simulator import simulate

SEED_WHEELS = ROOT / "designs" / "seed" / "diffdrive_wheel_speed.toml"
F1TENTH = ROOT / "designs" / "robots" / "f1tenth.toml"


def diffdrive_point(mass: float, lin_friction: float, ang_friction: float, radius: float,
                    track: float, torque: float, speed_max: float, omega: float) -> str:
    """A differential drive to a point, bound by ``[control.limits]`` (SI units)."""
    return f"""\
name = "plausible"
[robot]
kind = "diffdrive"
mass = {mass!r}
body_radius = {track / 2!r}
lin_friction = {lin_friction!r}
ang_friction = {ang_friction!r}
traction_radius_left = {radius!r}
traction_radius_right = {radius!r}
torque_arm = {track / 2!r}
encoder_radius_left = {radius!r}
encoder_radius_right = {radius!r}
encoder_wheelbase = {track!r}
encoder_ticks = 100000
[sensors]
encoder = "ideal"
[simulation]
dt = 0.01
duration = 1.0
[control.limits]
torque = {torque!r}
speed_max = {speed_max!r}
omega = {omega!r}
[control.wheels]
kp = 1.0
ki = 1.0
[control.polar]
kp_lin = 1.0
kp_ang = 2.0
[scenario]
kind = "point"
target = [1.0, 1.0]
"""


def _write(tmp_path: Path, text: str, name: str = "slip.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _one_warning(path: Path, key: str) -> str:
    warnings = load_design(path).warnings
    assert len(warnings) == 1, warnings
    assert warnings[0].startswith(f"{path}: {key} = "), warnings[0]
    return warnings[0]


def test_a_traction_radius_in_millimetres_is_one_warning(tmp_path):
    path = _write(tmp_path, SEED_WHEELS.read_text().replace(
        "traction_radius_left = 0.04", "traction_radius_left = 35"))
    text = _one_warning(path, "robot.traction_radius_left")
    assert "larger than the track robot.encoder_wheelbase = 0.5 m" in text
    # and a thousand times too small: below 1/500 of the track
    path = _write(tmp_path, SEED_WHEELS.read_text().replace(
        "encoder_radius_right = 0.03", "encoder_radius_right = 0.00003"))
    assert "below 1/500 of the track" in _one_warning(path, "robot.encoder_radius_right")
    # near the bounds: a radius equal to the track, and just above 1/500 of it, are still a robot
    for value in ("0.5", "0.0011"):
        path = _write(tmp_path, SEED_WHEELS.read_text().replace(
            "traction_radius_left = 0.04", f"traction_radius_left = {value}"))
        assert load_design(path).warnings == ()


def test_a_car_wheel_beyond_its_wheelbase_is_one_warning(tmp_path):
    path = _write(tmp_path, F1TENTH.read_text().replace("traction_radius = 0.0508",
                                                        "traction_radius = 50.8"))
    assert "larger than the wheelbase" in _one_warning(path, "robot.traction_radius")


def test_degrees_in_a_radian_rate_key_are_one_warning(tmp_path):
    # the seed robot at 2 N m: reach 111 m/s, 50 rad/s; omega = 180 is degrees, one warning
    text = diffdrive_point(1.0, 0.9, 0.8, 0.04, 0.5, 2.0, 1.0, 180.0)
    warning = _one_warning(_write(tmp_path, text), "control.limits.omega")
    assert "looks like degrees per second (180 deg/s = 3.142 rad/s" in warning
    # without a torque limit too (no reach to compare with)
    path = _write(tmp_path, text.replace("torque = 2.0\n", ""), "no_torque.toml")
    _one_warning(path, "control.limits.omega")
    # in the polar's own key, and just below the threshold nothing
    path = _write(tmp_path, text.replace("omega = 180.0", "omega = 6.0").replace(
        "kp_ang = 2.0", "kp_ang = 2.0\nw_max = 90.0"), "polar.toml")
    _one_warning(path, "control.polar.w_max")
    path = _write(tmp_path, text.replace("omega = 180.0", "omega = 29.9"), "fast.toml")
    assert load_design(path).warnings == ()


def _settled(robot, torque: tuple[float, float], tau: float) -> tuple[float, float]:
    """(v, omega) of the plant after twelve time constants at constant wheel torques."""
    dt = tau / 50
    loop, command = constant_torque_loop(robot, "ideal", torque, dt)
    result = simulate(loop, 600 * dt, controller=command)
    return result.final("v"), result.final("omega")


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_limit_beyond_the_wheels_reach_is_one_warning_just_outside(tmp_path, seed):
    rng = np.random.default_rng(seed)
    mass, track = 10 ** rng.uniform(-1, 3), 10 ** rng.uniform(-1, 0.5)
    tau_v, tau_w = 10 ** rng.uniform(-1, 1), 10 ** rng.uniform(-1, 1)
    iz = mass * (track / 2) ** 2 / 2
    b, beta = mass / tau_v, iz / tau_w
    radius = track * rng.uniform(0.05, 0.4)
    # the torque whose yaw-rate reach is 0.5 to 20 rad/s (closed form, only to pick it)
    torque = 10 ** rng.uniform(math.log10(0.5), math.log10(20)) * beta * radius / track
    base = diffdrive_point(mass, b, beta, radius, track, torque, 1.0, 1.0)
    robot = load_design(_write(tmp_path, base, "base.toml")).robot
    v_reach, _ = _settled(robot, (torque, torque), tau_v)
    _, w_reach = _settled(robot, (-torque, torque), tau_w)
    assert w_reach < 29  # below a degree-looking yaw rate, which has its own note
    for key, reach, value_of in (("speed_max", v_reach, lambda x: (x, 0.5 * w_reach)),
                                 ("omega", w_reach, lambda x: (0.5 * v_reach, x))):
        for factor, warned in ((1 - 1e-4, False), (1 + 1e-4, True)):
            speed, omega = value_of(REACH_MARGIN * reach * factor)
            path = _write(tmp_path, diffdrive_point(mass, b, beta, radius, track, torque,
                                                    speed, omega), f"{key}_{warned}.toml")
            warnings = load_design(path).warnings
            if not warned:
                assert warnings == (), warnings
                continue
            text = _one_warning(path, f"control.limits.{key}")
            shown = float(text.split("torque limit, ")[1].split()[0])
            assert shown == pytest.approx(reach, rel=1e-3)  # 4 digits printed


def test_a_steering_stop_in_radians_is_the_key_the_error_blames(tmp_path):
    path = _write(tmp_path, F1TENTH.read_text().replace("steering_limit_deg = 24.0012",
                                                        "steering_limit_deg = 0.6"))
    with pytest.raises(DesignError) as err:
        load_design(path)
    msg = str(err.value)
    assert err.value.key == "robot.steering_limit_deg"
    assert msg.startswith(f"{path}: robot.steering_limit_deg = 0.6 looks like radians "
                          "(0.6 rad = 34.38 deg); steering_limit_deg is in degrees: "), msg
    assert "\n" not in msg
    # the MPC's limit (a cross-key rule) and the shared limits' own check, read first
    for old, new, key in (("steering_max_deg = 24.0012", "", "control.mpc.limits.steering_deg"),
                          ("[control.polar]", "[control.limits]\nsteering_deg = 30.0\n\n"
                           "[control.polar]", "control.limits.steering_deg")):
        text = F1TENTH.read_text().replace("steering_limit_deg = 24.0012",
                                           "steering_limit_deg = 0.6").replace(old, new)
        path = _write(tmp_path, text, "limits.toml")
        with pytest.raises(DesignError, match=r"robot.steering_limit_deg = 0.6 looks like "
                                              rf"radians.*: {key} = [0-9.]+ deg exceeds"):
            load_design(path)
    # a stop in degrees: the asked angle is the one to blame, as before
    path = _write(tmp_path, F1TENTH.read_text().replace("steering_max_deg = 24.0012",
                                                        "steering_max_deg = 30"), "deg.toml")
    with pytest.raises(DesignError, match=r"control.polar.steering_max_deg must not exceed "
                                          r"robot.steering_limit_deg = 24.0012, got 30"):
        load_design(path)


def test_no_shipped_design_gets_a_warning():
    paths = sorted((ROOT / "designs").rglob("*.toml"))
    assert len(paths) >= 20
    for path in paths:
        assert load_design(path).warnings == (), path


def test_random_plausible_robots_get_none(tmp_path):
    # radius 2 % to 50 % of the track, limits at 10 % to 100 % of the reach (yaw rate at most
    # 20 rad/s), masses and frictions over orders of magnitude
    rng = np.random.default_rng(21)
    for i in range(40):
        mass, track = 10 ** rng.uniform(-1, 3.5), 10 ** rng.uniform(-1.3, 0.5)
        radius = track * rng.uniform(0.02, 0.5)
        tau_v, tau_w = 10 ** rng.uniform(-2, 2), 10 ** rng.uniform(-2, 2)
        b, beta = mass / tau_v, mass * (track / 2) ** 2 / 2 / tau_w
        torque = 10 ** rng.uniform(-2, 3)
        v_reach = 2 * torque / (radius * b)
        w_reach = (track / 2) * 2 * torque / (radius * beta)
        speed = v_reach * rng.uniform(0.1, 1.0)
        omega = min(w_reach * rng.uniform(0.1, 1.0), 20.0)
        path = _write(tmp_path, diffdrive_point(mass, b, beta, radius, track, torque, speed,
                                                omega), f"r{i}.toml")
        assert load_design(path).warnings == (), path.read_text()


def test_every_command_shows_the_warning(tmp_path, capsys):
    path = _write(tmp_path, SEED_WHEELS.read_text().replace(
        "traction_radius_left = 0.04", "traction_radius_left = 35"))
    assert main(["simulate", str(path), "--csv", str(tmp_path / "run.csv")]) in (0, 1)
    assert "robot.traction_radius_left = 35 m is larger than the track" in \
        capsys.readouterr().err
