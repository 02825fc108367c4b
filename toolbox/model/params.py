"""Robot parameters: one frozen, validated set per robot kind, SI units, radians.

Everything else (transfer functions, CasADi dynamics, simulator, reports) derives from these.
A design holds two sets per robot: ``true`` (the plant) and ``nominal`` (what odometry and the
controllers believe); they differ where a real robot differs from its drawing, e.g. a loaded wheel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Literal

from toolbox.errors import ParameterError, shown

RobotKind = Literal["diffdrive", "ackermann"]

# Every physical parameter (SI units) lies in this range: 18 orders of magnitude around any
# wheeled robot, and narrow enough that every product and quotient the models form (inertia
# M r^2 / 2, poles b / M, gains L / (r Iz)) stays a finite, normal float.
PARAMETER_RANGE = (1e-9, 1e9)
MAX_ENCODER_TICKS = 10**9


def _check_positive(obj: object, names: tuple[str, ...]) -> None:
    lo, hi = PARAMETER_RANGE
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{name} must be a number, got {shown(value)}")
        if isinstance(value, int) and abs(value) > hi:
            raise ParameterError(f"{name} must be at most {hi:g}, got {shown(value)}")
        if not math.isfinite(value) or value <= 0:
            raise ParameterError(f"{name} must be finite and > 0, got {shown(value)}")
        if not lo <= value <= hi:
            raise ParameterError(f"{name} must be within [{lo:g}, {hi:g}] (SI units), "
                                 f"got {shown(value)}")


def _check_finite(obj: object, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{name} must be a number, got {shown(value)}")
        if not math.isfinite(value) or abs(value) > PARAMETER_RANGE[1]:
            raise ParameterError(f"{name} must be finite, at most {PARAMETER_RANGE[1]:g} in "
                                 f"size, got {shown(value)}")


@dataclass(frozen=True)
class DiffDriveParams:
    """Two-wheel differential drive, as in the seed's ``TwoWheelsCart2DEncodersOdometry``.

    mass [kg], body_radius [m] (inertia defaults to a cylinder, Iz = M r^2 / 2),
    lin_friction b [N s/m], ang_friction beta [N m s/rad], traction wheel radii [m],
    torque_arm [m] (the seed's L in T = L (F_right - F_left); the seed sets it to the distance
    between the traction wheels, physically the arm is half the track), encoder (measurement)
    wheel radii [m], encoder_wheelbase B [m], encoder_ticks per revolution.

    The seed's fourth odometry approximation: the centre of mass need not lie on the middle of
    the traction axis. ``com_offset_x`` (forward) and ``com_offset_y`` (left) [m] place it; the
    accurate model (``dynamics.py``) then couples v and omega and uses the yaw inertia about the
    axle midpoint (parallel axis); ``inertia``/``body_radius`` give the inertia about the centre
    of mass. ``radius_load_sensitivity`` [m/N] is how much a wheel's rolling radius shrinks per
    newton of extra load (see ``wheel_load_shift``); the loader applies it to the true robot.
    Both default to 0, which reproduces the centred robot exactly.
    """

    mass: float
    body_radius: float
    lin_friction: float
    ang_friction: float
    traction_radius_left: float
    traction_radius_right: float
    torque_arm: float
    encoder_radius_left: float
    encoder_radius_right: float
    encoder_wheelbase: float
    encoder_ticks: int
    inertia: float | None = None
    com_offset_x: float = 0.0
    com_offset_y: float = 0.0
    radius_load_sensitivity: float = 0.0

    def __post_init__(self) -> None:
        if isinstance(self.encoder_ticks, bool) or not isinstance(self.encoder_ticks, int):
            raise ParameterError(
                f"encoder_ticks must be a whole number, got {shown(self.encoder_ticks)}")
        if not 1 <= self.encoder_ticks <= MAX_ENCODER_TICKS:
            raise ParameterError(f"encoder_ticks must be within [1, {MAX_ENCODER_TICKS:,}], "
                                 f"got {shown(self.encoder_ticks)}")
        _check_positive(self, tuple(f.name for f in fields(self)
                                    if f.name not in ("encoder_ticks", *OPTIONAL_DIFF)))
        if self.inertia is not None:
            _check_positive(self, ("inertia",))
        _check_finite(self, ("com_offset_x", "com_offset_y", "radius_load_sensitivity"))
        if self.radius_load_sensitivity < 0:
            raise ParameterError("radius_load_sensitivity must be >= 0, got "
                                 f"{shown(self.radius_load_sensitivity)}")

    @property
    def iz(self) -> float:
        """Yaw moment of inertia [kg m^2]; the seed's cylinder 0.5 M r^2 unless given."""
        if self.inertia is not None:
            return self.inertia
        return 0.5 * self.mass * self.body_radius * self.body_radius

    @property
    def encoder_resolution(self) -> float:
        """Smallest measurable wheel-angle change epsilon [rad]."""
        return 2 * math.pi / self.encoder_ticks

    @property
    def has_com_offset(self) -> bool:
        return self.com_offset_x != 0 or self.com_offset_y != 0

    def with_values(self, **changes: float) -> DiffDriveParams:
        return replace(self, **changes)

    def mirrored(self) -> DiffDriveParams:
        """The robot seen in a mirror through its axis of motion: every ``*_left`` value
        swapped with its ``*_right`` one, the sideways centre-of-mass offset negated."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        swapped = {name: values[name[:-5] + "_right"] if name.endswith("_left") else
                   values[name[:-6] + "_left"] if name.endswith("_right") else value
                   for name, value in values.items()}
        swapped["com_offset_y"] = -self.com_offset_y
        return replace(self, **swapped)


GRAVITY = 9.80665  # m/s^2, standard gravity
OPTIONAL_DIFF = ("inertia", "com_offset_x", "com_offset_y", "radius_load_sensitivity")
LOADED_RADII = ("traction_radius_left", "traction_radius_right", "encoder_radius_left",
                "encoder_radius_right")


def wheel_load_shift(mass: float, com_offset_y: float, wheelbase: float) -> float:
    """Extra normal load [N] on the left wheels (the right ones lose as much) from a lateral
    centre-of-mass offset [m] (left positive), the wheels ``wheelbase`` [m] apart on one axle
    line: statics gives dN = M g y / B. Casters are taken to carry no load, so the longitudinal
    offset moves no load between left and right."""
    return mass * GRAVITY * com_offset_y / wheelbase


def loaded_radii(values: dict) -> dict:
    """``values`` (keys of ``DiffDriveParams``) with each wheel radius reduced by
    radius_load_sensitivity x its extra load (``wheel_load_shift``): r_left - k dN,
    r_right + k dN. Unchanged (the same dict) when the sensitivity or the offset is 0."""
    k = values.get("radius_load_sensitivity", 0.0)
    y = values.get("com_offset_y", 0.0)
    if k == 0 or y == 0:
        return values
    shift = k * wheel_load_shift(values["mass"], y, values["encoder_wheelbase"])
    out = dict(values)
    for name in LOADED_RADII:
        out[name] = values[name] - shift if name.endswith("_left") else values[name] + shift
    return out


@dataclass(frozen=True)
class AckermannParams:
    """Car-like vehicle, as in the seed's ``AckermannSteering``.

    mass [kg], lin_friction b [N s/m], traction_radius [m], wheelbase L [m] (axle distance, the
    seed's ``lateral_wheelbase``), steering_limit [rad] (physical stop of the virtual centre wheel).
    The steering actuator: steering_rate_limit [rad/s] (inf: ideal) and steering_time_constant
    [s] (first-order lag of the wheel angle behind its command; 0: none); with either set the
    plant carries the wheel angle as a state (``actuated``).
    """

    mass: float
    lin_friction: float
    traction_radius: float
    wheelbase: float
    steering_limit: float = math.pi / 4
    steering_rate_limit: float = math.inf
    steering_time_constant: float = 0.0

    def __post_init__(self) -> None:
        _check_positive(self, ("mass", "lin_friction", "traction_radius", "wheelbase",
                               "steering_limit"))
        if self.steering_rate_limit != math.inf:
            _check_positive(self, ("steering_rate_limit",))
        tc = self.steering_time_constant
        if isinstance(tc, bool) or not isinstance(tc, (int, float)) or not (
                math.isfinite(tc) and tc >= 0):
            raise ParameterError(f"steering_time_constant must be finite and >= 0, got {tc!r}")
        if self.steering_limit >= math.pi / 2:
            raise ParameterError(
                f"steering_limit must be below pi/2 rad (90 deg), got {shown(self.steering_limit)}"
            )

    @property
    def actuated(self) -> bool:
        """Whether the steering actuator is modelled (a rate limit or a lag)."""
        return math.isfinite(self.steering_rate_limit) or self.steering_time_constant > 0

    def with_values(self, **changes: float) -> AckermannParams:
        return replace(self, **changes)


RobotParams = DiffDriveParams | AckermannParams


@dataclass(frozen=True)
class Robot:
    """A robot as designed (``nominal``) and as built (``true``); both of one kind."""

    nominal: RobotParams
    true: RobotParams

    def __post_init__(self) -> None:
        if type(self.nominal) is not type(self.true):
            raise ParameterError("nominal and true parameters must be of the same robot kind")

    @property
    def kind(self) -> RobotKind:
        return "diffdrive" if isinstance(self.nominal, DiffDriveParams) else "ackermann"

    @classmethod
    def ideal(cls, params: RobotParams) -> Robot:
        """A robot built exactly as designed."""
        return cls(nominal=params, true=params)
