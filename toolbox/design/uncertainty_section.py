"""The ``[uncertainty]`` and ``[requirements.robust]`` sections of a design file.

    [uncertainty]
    samples = 2000                 # default sample count of `toolbox sweep` and `toolbox check`
    seed = 7                       # the numpy SeedSequence entropy (default 0)

    [uncertainty.robot]            # parameters of the TRUE robot (the plant), any numeric key
    mass = { rel = 0.05 }                      # uniform +-5 % around the design's true value
    traction_radius_left = { low = 0.0395, high = 0.0405 }   # uniform on [low, high]
    com_offset_y = { mean = 0.0, std = 0.01 }  # normal, truncated to physical values
    encoder_ticks = { low = 512, high = 4096 } # whole numbers: uniform over low..high

    [uncertainty.loop]             # parameters of the loop around the robot
    compute_delay_samples = { low = 0, high = 2 }  # whole control periods (replaces the
                                   # design's control.compute_delay; polar/PID designs)
    steering_time_constant = { low = 0.0, high = 0.05 }  # s, Ackermann with a steering
                                   # actuator (robot.steering_rate_limit_deg_s or
                                   # robot.steering_time_constant)

    [requirements.robust]
    min_yield = 0.95               # fraction of samples meeting every requirement
    [requirements.robust.requirements]
    "scenario.odometry_error_m" = 0.99   # one requirement, named as in `toolbox check`

Only the true robot varies: odometry and the controllers keep the nominal values, as a robot
built from one drawing would. A normal distribution is truncated to the key's physical range
(positive keys stay > 0; ``low``/``high`` beside ``mean``/``std`` truncate further). The
typed form is read by ``toolbox.robust``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from toolbox.design.requirements import Requirements
from toolbox.design.tomlread import Table

# keys of [robot] that a sample may vary, per robot kind (positive unless listed as signed)
ROBOT_KEYS = {
    "diffdrive": (
        "mass", "body_radius", "inertia", "lin_friction", "ang_friction",
        "traction_radius_left", "traction_radius_right", "torque_arm", "encoder_radius_left",
        "encoder_radius_right", "encoder_wheelbase", "encoder_ticks", "com_offset_x",
        "com_offset_y", "radius_load_sensitivity",
    ),
    "ackermann": ("mass", "lin_friction", "traction_radius", "wheelbase"),
}
SIGNED_KEYS = ("com_offset_x", "com_offset_y")
NONNEGATIVE_KEYS = ("radius_load_sensitivity", "compute_delay_samples",
                    "steering_time_constant")
INTEGER_KEYS = ("encoder_ticks", "compute_delay_samples")
# keys of [uncertainty.loop]; the delay's nominal is the design's control.compute_delay
LOOP_KEYS = ("compute_delay_samples", "steering_time_constant")
MAX_DELAY_SAMPLES = 100  # as sim/closedloop.py MAX_DELAY_STEPS
DEFAULT_SAMPLES = 1000
STABILITY_LOOP = {"diffdrive": "wheels", "ackermann": "speed"}
MARGIN_KEYS = ("gain_margin_db", "phase_margin_deg", "delay_margin_s", "delay_margin_samples",
               "disk_margin", "modulus_margin")
SCENARIO_KEYS = ("max_overshoot_pct", "settling_time_s", "steady_state_error",
                 "final_position_error_m", "odometry_error_m", "limit_excess_max_pct")


@dataclass(frozen=True)
class Distribution:
    """One parameter's spread. ``uniform`` on [low, high]; ``normal`` (mean, std) truncated to
    [low, high] (infinite where unbounded). ``integer`` values are whole numbers."""

    kind: Literal["uniform", "normal"]
    low: float
    high: float
    mean: float = math.nan
    std: float = math.nan
    integer: bool = False

    def value(self, u: np.ndarray) -> np.ndarray:
        """The inverse CDF: uniform numbers u in [0, 1) -> parameter values (one draw each)."""
        from scipy.special import ndtr, ndtri

        u = np.asarray(u, dtype=float)
        if self.integer:
            lo, hi = math.ceil(self.low), math.floor(self.high)
            if self.kind == "uniform":
                return np.minimum(lo + np.floor(u * (hi - lo + 1)), hi)
            x = self._normal(u, ndtr, ndtri, lo - 0.5, hi + 0.5)
            return np.clip(np.round(x), lo, hi)
        if self.kind == "uniform":
            return self.low + u * (self.high - self.low)
        return self._normal(u, ndtr, ndtri, self.low, self.high)

    def _normal(self, u, ndtr, ndtri, low, high):
        a = ndtr((low - self.mean) / self.std)
        b = ndtr((high - self.mean) / self.std)
        q = a + u * (b - a)
        upper = (1 - a) - u * (b - a)  # 1 - q without cancellation in the upper tail
        with np.errstate(divide="ignore"):
            x = np.where(q <= 0.5, self.mean + self.std * ndtri(q),
                         self.mean - self.std * ndtri(upper))
        return np.clip(x, low, high)

    @property
    def box(self) -> tuple[float, float]:
        """The range the worst-case search explores: [low, high] for a uniform, mean +- 3 std
        (inside the truncation) for a normal."""
        if self.kind == "uniform":
            return self.low, self.high
        return max(self.low, self.mean - 3 * self.std), min(self.high, self.mean + 3 * self.std)


@dataclass(frozen=True)
class UncertainParameter:
    """``key`` of the true robot, its distribution, and the design's own (true) value."""

    key: str
    distribution: Distribution
    nominal: float


@dataclass(frozen=True)
class Uncertainty:
    """The uncertain parameters in file order, the default sample count and seed, and the
    true robot's values as written (before wheel loads adjust the radii)."""

    parameters: tuple[UncertainParameter, ...]
    samples: int = DEFAULT_SAMPLES
    seed: int = 0
    base_true: tuple[tuple[str, float], ...] = ()

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(p.key for p in self.parameters)

    @property
    def delay_index(self) -> int | None:
        """Column of ``compute_delay_samples`` in the sample values, None when not sampled."""
        keys = self.keys
        return keys.index("compute_delay_samples") if "compute_delay_samples" in keys else None

    @property
    def max_delay(self) -> int:
        """The largest compute delay a sample can draw [control periods] (0: not sampled)."""
        i = self.delay_index
        return 0 if i is None else math.floor(self.parameters[i].distribution.high)


@dataclass(frozen=True)
class RobustRequirements:
    """Minimum yields: overall (every requirement met at once) and per requirement name."""

    min_yield: float | None = None
    per_requirement: tuple[tuple[str, float], ...] = ()


def requirement_names(requirements: Requirements | None, kind: str) -> tuple[str, ...]:
    """The names a sweep evaluates, as ``toolbox check`` names them: the implemented closed
    loop's stability (once: every loop view has the same closed-loop poles), each required
    margin and pole goal per basis, each scenario limit."""
    names = [f"{STABILITY_LOOP[kind]}.implemented.stable"]
    if requirements is None:
        return tuple(names)
    for lr in requirements.loops:
        bases = ("continuous", "implemented") if lr.basis == "both" else (lr.basis,)
        for basis in bases:
            for key in MARGIN_KEYS:
                if getattr(lr, key) is None:
                    continue
                if key == "delay_margin_samples" and basis != "implemented":
                    continue
                names.append(f"{lr.loop}.{basis}.{key}")
        for basis in bases:
            for key in ("damping_min", "natural_frequency_min_rad_s"):
                if getattr(lr, key) is not None:
                    names.append(f"{lr.loop}.{basis}.{key}")
    if requirements.scenario is not None:
        for key in SCENARIO_KEYS:
            if getattr(requirements.scenario, key) is not None:
                names.append(f"scenario.{key}")
    return tuple(names)


def parse_uncertainty(table: Table, kind: str, true_values: dict, *, actuated: bool = False,
                      delay_steps: int = 0, controller: str = "polar_pid") -> Uncertainty:
    """Read ``[uncertainty]``; ``true_values`` are the true robot's keys as the file gives them,
    ``actuated`` whether the Ackermann plant has a steering actuator, ``delay_steps`` the
    design's compute delay [periods], ``controller`` what runs (``Design.controller``)."""
    samples = table.integer("samples", DEFAULT_SAMPLES, minimum=1)
    seed = table.integer("seed", 0, minimum=0)
    params: list[UncertainParameter] = []
    robot_t = table.table("robot")
    if robot_t is not None:
        allowed = ROBOT_KEYS[kind]
        for key in list(robot_t.data):
            if key not in allowed:
                import difflib

                close = difflib.get_close_matches(key, allowed, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise robot_t.error(key, f"is not an uncertain parameter of the {kind} robot"
                                    f"{hint}; allowed: {', '.join(allowed)}")
            nominal = _nominal(true_values, key)
            params.append(UncertainParameter(key, _distribution(robot_t, key, nominal), nominal))
        robot_t.finish()
    loop_t = table.table("loop")
    if loop_t is not None:
        for key in list(loop_t.data):
            _check_loop_key(loop_t, key, kind, actuated, controller)
            nominal = (float(delay_steps) if key == "compute_delay_samples"
                       else float(true_values.get(key) or 0.0))
            dist = _distribution(loop_t, key, nominal, "loop")
            if key == "compute_delay_samples" and dist.high > MAX_DELAY_SAMPLES:
                raise loop_t.error(key, f"must stay within 0..{MAX_DELAY_SAMPLES} control "
                                   "periods", dist.high)
            params.append(UncertainParameter(key, dist, nominal))
        loop_t.finish()
    table.finish()
    if not params:
        raise table.error("robot", "must name at least one uncertain parameter (in "
                          "[uncertainty.robot] or [uncertainty.loop])")
    base = tuple((k, float(v)) for k, v in true_values.items() if v is not None)
    return Uncertainty(tuple(params), samples, seed, base)


def _check_loop_key(t: Table, key: str, kind: str, actuated: bool, controller: str) -> None:
    """One-line errors for a key of ``[uncertainty.loop]`` the design cannot vary."""
    if key not in LOOP_KEYS:
        import difflib

        close = difflib.get_close_matches(key, LOOP_KEYS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise t.error(key, f"is not a loop parameter{hint}; allowed: {', '.join(LOOP_KEYS)}")
    if key == "steering_time_constant" and (kind != "ackermann" or not actuated):
        what = ("the differential drive has no steering" if kind != "ackermann" else
                "this car's plant has no steering actuator: give robot."
                "steering_rate_limit_deg_s or robot.steering_time_constant")
        raise t.error(key, f"needs a steering actuator in the plant ({what})")
    if key == "compute_delay_samples" and controller == "mpc":
        raise t.error(key, "is for the polar/PID loop; the MPC's compute delay is "
                      "control.compute_delay (one MPC period)")


def _nominal(true_values: dict, key: str) -> float:
    value = true_values.get(key)
    if value is None:
        if key == "inertia":  # the cylinder's Iz = M r^2 / 2 is the design's value
            return 0.5 * true_values["mass"] * true_values["body_radius"] ** 2
        return 0.0
    return float(value)


def _distribution(parent: Table, key: str, nominal: float, group: str = "robot"
                  ) -> Distribution:
    if not isinstance(parent.data.get(key), dict):
        raise parent.error(key, "must be an inline table { low = .., high = .. }, "
                           "{ rel = .. } or { mean = .., std = .. }", parent.data.get(key))
    t = parent.required_table(key)
    integer = key in INTEGER_KEYS
    if key in SIGNED_KEYS:
        floor, strict = -math.inf, False
    elif key in NONNEGATIVE_KEYS:
        floor, strict = 0.0, False
    else:
        floor, strict = (1.0, False) if integer else (0.0, True)
    if t.has("rel"):
        rel = t.number("rel", positive=True, maximum=0.99)
        if nominal == 0:
            raise t.error("rel", f"needs a nonzero value of {group}.{key}; give low and high")
        low, high = sorted((nominal * (1 - rel), nominal * (1 + rel)))
        dist = Distribution("uniform", low, high, integer=integer)
    elif t.has("mean"):
        mean = t.number("mean")
        std = t.number("std", positive=True)
        low = t.number("low", -math.inf, allow_inf=True)
        high = t.number("high", math.inf, allow_inf=True)
        if low >= high:
            raise t.error("high", f"must be above low = {low:g}", high)
        if not low <= mean <= high:
            raise t.error("mean", f"must lie within [low, high] = [{low:g}, {high:g}]", mean)
        if mean < floor or (strict and mean <= 0):
            raise t.error("mean", f"must be a physical value of {group}.{key} "
                          f"({'> 0' if strict else f'>= {floor:g}'})", mean)
        dist = Distribution("normal", max(low, floor), high, mean, std, integer)
        if strict and dist.low <= 0:
            # positive keys: truncate just above zero (a normal draw never reaches it exactly)
            dist = Distribution("normal", math.ulp(0.0), high, mean, std, integer)
    else:
        low = t.number("low")
        high = t.number("high")
        if integer and (low != int(low) or high != int(high)):
            raise t.error("low", f"{group}.{key} is a whole number: low and high must be too",
                          low)
        if not high > low:
            raise t.error("high", f"must be above low = {low:g}", high)
        dist = Distribution("uniform", low, high, integer=integer)
    bad_low = dist.low < floor or (strict and dist.low <= 0)
    if bad_low:
        rule = "> 0" if strict else f">= {floor:g}"
        raise t.error("low" if t.has("low") else "rel", f"gives {group}.{key} values that must be "
                      f"{rule}", dist.low)
    t.finish()
    return dist


def parse_robust(table: Table, names: tuple[str, ...], has_uncertainty: bool
                 ) -> RobustRequirements:
    """Read ``[requirements.robust]``; requirement names must be ones the design evaluates."""
    if not has_uncertainty:
        raise table.error("min_yield", "needs an [uncertainty] section to sample from")
    overall = table.number("min_yield", None, positive=True, maximum=1.0)
    per: list[tuple[str, float]] = []
    req_t = table.table("requirements")
    if req_t is not None:
        for name in list(req_t.data):
            if name not in names:
                raise req_t.error(name, "is not a requirement of this design; its requirements: "
                                  + ", ".join(names))
            per.append((name, req_t.number(name, positive=True, maximum=1.0)))
        req_t.finish()
    table.finish()
    if overall is None and not per:
        raise table.error("min_yield", "is required (or per-requirement yields in "
                          "requirements.robust.requirements)")
    return RobustRequirements(overall, tuple(per))
