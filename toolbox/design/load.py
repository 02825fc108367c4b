"""Load a design file (TOML) into a ``Design``; every mistake is a one-line ``DesignError``.

This is the one validation of a design: every command loads through ``load_design``, so every
command accepts and refuses the same files with the same message. Sections are read by typed
getters (``tomlread.Table``: types, ranges, sizes, unknown keys); keys and tables that belong to
the other robot kind are named as such; the cross-key rules run last (``rules.py``).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from pathlib import Path

from toolbox.controllers.pid import PIDGains
from toolbox.controllers.polar import PolarGains
from toolbox.controllers.trajectory import Profile
from toolbox.design.limits_section import (
    ACTUATOR_KEYS,
    actuator_values,
    parse_control_limits,
    polar_caps,
)
from toolbox.design.mpc_section import parse_mpc
from toolbox.design.requirements import parse_requirements
from toolbox.design.rules import (
    MAX_STEPS,
    MAX_SUBSTEPS,
    check_rules,
    choose_controller,
    design_warnings,
    scenario_kind,
)
from toolbox.design.schema import Design, SimulationSettings
from toolbox.design.tomlread import Table
from toolbox.design.uncertainty_section import parse_robust, parse_uncertainty, requirement_names
from toolbox.errors import DesignError, ParameterError
from toolbox.model.params import (
    MAX_ENCODER_TICKS,
    PARAMETER_RANGE,
    AckermannParams,
    DiffDriveParams,
    Robot,
    loaded_radii,
)
from toolbox.model.sensors import ENCODER_MODES
from toolbox.sim.closedloop import MAX_DELAY_STEPS
from toolbox.sim.references import (
    BodySpeedReference,
    CarSpeedReference,
    LineReference,
    PathReference,
    PointReference,
    Reference,
    WheelSpeedReference,
)

DIFF_KEYS = (
    "mass", "body_radius", "lin_friction", "ang_friction", "traction_radius_left",
    "traction_radius_right", "torque_arm", "encoder_radius_left", "encoder_radius_right",
    "encoder_wheelbase",
)
COM_KEYS = ("com_offset_x", "com_offset_y")  # signed, default 0 (true robot's centre of mass)
ACK_KEYS = ("mass", "lin_friction", "traction_radius", "wheelbase")
SCENARIOS = {
    "diffdrive": ("wheel_speed", "body_speed", "point", "line", "path"),
    "ackermann": ("speed", "point", "line", "path"),
}
ROBOT_NAMES = {"diffdrive": "the differential drive", "ackermann": "the Ackermann car"}
OTHER = {"diffdrive": "ackermann", "ackermann": "diffdrive"}
# keys and tables that exist for one robot kind only: found in a design of the other kind, they
# are named as what they are (not as a misspelling of a missing key)
ROBOT_ONLY = {
    "diffdrive": (*(k for k in DIFF_KEYS if k not in ACK_KEYS), "inertia", "encoder_ticks",
                  *COM_KEYS, "radius_load_sensitivity"),
    "ackermann": (*(k for k in ACK_KEYS if k not in DIFF_KEYS), "steering_limit_deg"),
}
POLAR_ONLY = {"diffdrive": ("w_max",), "ackermann": ("steering_max_deg",)}
TOP_KEYS = ("name", "description", "mode", "robot", "simulation", "sensors", "control",
            "scenario", "requirements", "uncertainty")
SCENARIO_KEYS = ("kind", "v_left", "v_right", "ramp_time", "v", "omega", "steering_deg",
                 "target", "points", "v_max", "accel", "decel", "threshold")
DT_RANGE = (1e-6, 100.0)  # s: a control period from 1 us to 100 s
MAX_FILE_BYTES = 10_000_000


def load_design(path: str | Path) -> Design:
    """Read and check the design file at ``path``."""
    path = Path(path)
    where = str(path)
    try:
        if path.is_dir():
            raise DesignError(where, "", "is a folder, not a design file")
        if path.exists() and not path.is_file():  # a FIFO or a device would read for ever
            raise DesignError(where, "", "is not a regular file")
        if path.is_file() and path.stat().st_size > MAX_FILE_BYTES:
            raise DesignError(where, "", f"is {path.stat().st_size:,} bytes; a design file "
                              f"is at most {MAX_FILE_BYTES:,}")
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DesignError(where, "", "does not exist") from None
    except UnicodeDecodeError as exc:
        raise DesignError(where, "", f"cannot be read as a UTF-8 text file ({exc})") from None
    except OSError as exc:
        raise DesignError(where, "", f"cannot be read as a UTF-8 text file "
                          f"({exc.strerror or exc})") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DesignError(where, "", f"is not valid TOML: {exc}") from None
    except RecursionError:
        raise DesignError(where, "", "is not valid TOML here: arrays or tables nested too "
                          "deeply") from None
    return parse_design(doc, where, path, text)


def parse_design(doc: dict, where: str, path: Path, text: str = "") -> Design:
    """Check a parsed design (``doc``, as ``tomllib`` reads it) into a ``Design``: every
    section, then every cross-key rule (``rules.py``)."""
    top = Table(doc, where).declare(TOP_KEYS)
    name = top.string("name", path.stem)
    description = top.string("description", "")
    mode = top.string("mode", "accurate", ("seed", "accurate"))
    seedy = mode == "seed"

    robot_t = top.required_table("robot")
    kind = robot_t.string("kind", choices=("diffdrive", "ackermann"))
    robot, true_values = _robot(robot_t, kind)

    sim_t = top.required_table("simulation")
    simulation = _simulation(sim_t, seedy)
    if kind == "diffdrive" and robot.true.has_com_offset and simulation.integrator == "seed":
        raise robot_t.error("com_offset_x", "needs simulation.integrator = \"rk4\" (the "
                            "centre-of-mass coupling is in the accurate model only)")

    if kind == "diffdrive":
        sensors_t = top.table("sensors") or Table({}, where, "sensors")
        encoder = sensors_t.string("encoder", "seed" if seedy else "counter", ENCODER_MODES)
        sensors_t.finish()
    else:
        top.refuse({"sensors": "applies to the differential drive: the Ackermann car has no "
                               "encoders (its controllers read the true pose and speed)"})
        encoder = "seed" if seedy else "counter"  # unused by the car; kept for the loop

    control_t = top.required_table("control").declare(
        ("wheels", "speed", "polar", "mpc", "limits", "compute_delay"))
    limits, delay = parse_control_limits(control_t, kind, robot)
    torque = limits.torque if limits is not None else math.inf
    wheel_pid = speed_pid = polar = mpc = None
    if kind == "diffdrive":
        control_t.refuse({"speed": "is for the Ackermann car; the differential drive uses "
                                   "[control.wheels]"})
        wheel_pid = _pid(control_t.required_table("wheels"), torque)
    else:
        control_t.refuse({"wheels": "is for the differential drive; the Ackermann car uses "
                                    "[control.speed]"})
        speed_pid = _pid(control_t.required_table("speed"), torque)
    polar_t = control_t.table("polar")
    if polar_t is not None:
        polar = _polar(polar_t, kind, seedy, robot, polar_caps(limits, kind))
    mpc_t = control_t.table("mpc")
    if mpc_t is not None:
        mpc = parse_mpc(mpc_t, kind, simulation.dt, robot, limits, delay)
    control_t.finish()

    scen_t = top.required_table("scenario")
    reference = _scenario(scen_t, kind)
    controller = choose_controller(where, reference, polar, mpc)

    req_t = top.table("requirements")
    robust_t = req_t.table("robust") if req_t is not None else None  # read by its own module
    requirements = (parse_requirements(req_t, kind, scenario_kind(reference))
                    if req_t is not None else None)
    unc_t = top.table("uncertainty")
    uncertainty = None
    if unc_t is not None:
        uncertainty = parse_uncertainty(
            unc_t, kind, true_values,
            actuated=kind == "ackermann" and robot.true.actuated,
            delay_steps=1 if delay == "period" else 0, controller=controller)
    robust = None
    if robust_t is not None:
        robust = parse_robust(robust_t, requirement_names(requirements, kind),
                              uncertainty is not None)
    top.finish()
    design = Design(
        path=path, name=name, description=description, mode=mode, robot=robot,
        simulation=simulation, encoder=encoder, reference=reference, wheel_pid=wheel_pid,
        speed_pid=speed_pid, polar=polar, mpc=mpc, requirements=requirements, source=text,
        controller=controller, uncertainty=uncertainty, robust=robust, limits=limits,
        compute_delay=delay,
    )
    check_rules(design)
    return replace(design, warnings=tuple(dict.fromkeys([*top.notes,
                                                         *design_warnings(design, doc)])))


def _refuse_other_kind(t: Table, kind: str) -> None:
    other = OTHER[kind]
    t.refuse({k: f"is for {ROBOT_NAMES[other]}, not for robot.kind = {kind!r}"
              for k in ROBOT_ONLY[other]})


def _robot(t: Table, kind: str) -> tuple[Robot, dict]:
    """The robot, and the true robot's values as written (before wheel loads adjust radii)."""
    keys = DIFF_KEYS if kind == "diffdrive" else ACK_KEYS
    lo, hi = PARAMETER_RANGE
    t.declare((*DIFF_KEYS, *ACK_KEYS, *COM_KEYS, "radius_load_sensitivity", "kind", "inertia",
               "encoder_ticks", "steering_limit_deg", "true", *ACTUATOR_KEYS))
    _refuse_other_kind(t, kind)
    given_inertia = kind == "diffdrive" and t.has("inertia") and not t.has("body_radius")
    values: dict = {k: t.number(k, positive=True, minimum=lo, maximum=hi) for k in keys
                    if not (k == "body_radius" and given_inertia)}
    if kind == "diffdrive":
        values["encoder_ticks"] = t.integer("encoder_ticks", minimum=1,
                                            maximum=MAX_ENCODER_TICKS)
        inertia = t.number("inertia", None, positive=True, minimum=lo, maximum=hi)
        values["inertia"] = inertia
        if given_inertia:
            # only the cylinder default Iz = M r^2 / 2 needs the radius: with Iz given, the
            # radius is that of the cylinder of the same mass and inertia (it is never used)
            values["body_radius"] = math.sqrt(2.0 * inertia / values["mass"])
    else:
        values["steering_limit"] = math.radians(
            t.number("steering_limit_deg", 45.0, positive=True, maximum=89.0))
    values.update(actuator_values(t, kind))
    true_values = dict(values)
    if kind == "diffdrive":  # the true robot's only: odometry and controllers assume a centred one
        true_values.update({k: t.number(k, 0.0, minimum=-hi, maximum=hi) for k in COM_KEYS})
        true_values["radius_load_sensitivity"] = t.number("radius_load_sensitivity", 0.0,
                                                          nonnegative=True, maximum=hi)
    true_t = t.table("true")
    if true_t is not None:
        true_t.declare((*DIFF_KEYS, *ACK_KEYS, *COM_KEYS, "radius_load_sensitivity",
                        "inertia", *ACTUATOR_KEYS))
        _refuse_other_kind(true_t, kind)
        true_values.update(actuator_values(true_t, kind))
        for k in keys:
            if true_t.has(k):
                true_values[k] = true_t.number(k, positive=True, minimum=lo, maximum=hi)
        if kind == "diffdrive" and true_t.has("inertia"):
            true_values["inertia"] = true_t.number("inertia", positive=True, minimum=lo,
                                                   maximum=hi)
        if kind == "diffdrive":
            true_values.update({k: true_t.number(k, minimum=-hi, maximum=hi)
                                for k in COM_KEYS if true_t.has(k)})
            if true_t.has("radius_load_sensitivity"):
                true_values["radius_load_sensitivity"] = true_t.number(
                    "radius_load_sensitivity", nonnegative=True, maximum=hi)
        true_t.finish()
    t.finish()
    cls = DiffDriveParams if kind == "diffdrive" else AckermannParams
    plant = loaded_radii(true_values) if kind == "diffdrive" else true_values
    try:
        return Robot(nominal=cls(**values), true=cls(**plant)), true_values
    except ParameterError as exc:  # unreachable when the ranges above hold; kept as a guard
        raise DesignError(t.where, t.prefix, str(exc)) from None


def _simulation(t: Table, seedy: bool) -> SimulationSettings:
    t.declare(("dt", "duration", "integrator", "substeps", "start_x", "start_y",
               "start_heading_deg", "latency"))
    dt = t.number("dt", positive=True, minimum=DT_RANGE[0], maximum=DT_RANGE[1])
    duration = t.number("duration", positive=True)
    if duration / dt > MAX_STEPS + 0.5:
        raise t.error("duration", f"is {duration / dt:,.0f} steps of simulation.dt = {dt:g} s; "
                      f"at most {MAX_STEPS:,} steps fit (the log keeps every signal of every "
                      f"step): a duration of at most {MAX_STEPS * dt:g} s at this dt", duration)
    n = round(duration / dt)
    if n < 1 or abs(n * dt - duration) > 1e-9 * max(1.0, duration):
        raise t.error("duration", f"must be a whole multiple of simulation.dt = {dt:g} s",
                      duration)
    integrator = t.string("integrator", "seed" if seedy else "rk4", ("seed", "rk4"))
    substeps = t.integer("substeps", 4, minimum=1, maximum=MAX_SUBSTEPS)
    start = (t.number("start_x", 0.0), t.number("start_y", 0.0),
             math.radians(t.number("start_heading_deg", 0.0)))
    # the simulator's latency buffer holds at most MAX_DELAY_STEPS steps
    latency = t.number("latency", 0.0, nonnegative=True, maximum=MAX_DELAY_STEPS * dt)
    t.finish()
    return SimulationSettings(dt, duration, integrator, substeps, start, latency)


def _pid(t: Table, torque: float = math.inf) -> PIDGains:
    t.declare(("kp", "ki", "kd", "torque_limit", "antiwindup"))
    gains = PIDGains(
        kp=t.number("kp", nonnegative=True),
        ki=t.number("ki", 0.0, nonnegative=True),
        kd=t.number("kd", 0.0, nonnegative=True),
        limit=t.number("torque_limit", torque, positive=True, allow_inf=True),
        antiwindup=t.boolean("antiwindup", True),
    )
    t.finish()
    return gains


def _polar(t: Table, kind: str, seedy: bool, robot: Robot,
           caps: tuple[float | None, float | None] = (None, None)) -> PolarGains:
    # caps: defaults from [control.limits] (None: the key is required here)
    t.declare(("kp_lin", "v_max", "kp_ang", "w_max", "steering_max_deg", "variant",
               "hysteresis_deg"))
    other = OTHER[kind]
    t.refuse({k: f"is for the polar controller of {ROBOT_NAMES[other]}, not for robot.kind = "
                 f"{kind!r}" for k in POLAR_ONLY[other]})
    kp_lin = t.number("kp_lin", positive=True)
    v_max = t.number("v_max", positive=True) if caps[0] is None else \
        t.number("v_max", caps[0], positive=True)
    kp_ang = t.number("kp_ang", positive=True)
    if kind == "diffdrive":
        w_max = t.number("w_max", positive=True) if caps[1] is None else \
            t.number("w_max", caps[1], positive=True)
    else:  # within the robot's stop: rules.steering_within_the_stop
        limit = robot.nominal.steering_limit
        default = math.degrees(limit if caps[1] is None else caps[1])
        w_max = math.radians(t.number("steering_max_deg", default, positive=True))
    variant = t.string("variant", "seed" if seedy else "fixed", ("seed", "fixed"))
    hysteresis = math.radians(t.number("hysteresis_deg", 10.0, nonnegative=True, maximum=45.0))
    t.finish()
    return PolarGains(kp_lin, v_max, kp_ang, w_max, variant, hysteresis,
                      steering_output=kind == "ackermann")


def _profile(t: Table) -> Profile:
    return Profile(t.number("v_max", positive=True), t.number("accel", positive=True),
                   t.number("decel", positive=True))


def _scenario(t: Table, kind: str) -> Reference:
    t.declare(SCENARIO_KEYS)
    given = t.data.get("kind")
    other = OTHER[kind]
    if isinstance(given, str) and given in SCENARIOS[other] and given not in SCENARIOS[kind]:
        raise t.error("kind", f"{given!r} is a scenario of {ROBOT_NAMES[other]}; scenarios of "
                      f"{ROBOT_NAMES[kind]}: {', '.join(map(repr, SCENARIOS[kind]))}")
    scen = t.string("kind", choices=SCENARIOS[kind])
    ref: Reference
    if scen == "wheel_speed":
        ref = WheelSpeedReference(t.number("v_left"), t.number("v_right"),
                                  t.number("ramp_time", 0.0, nonnegative=True))
    elif scen == "body_speed":
        ref = BodySpeedReference(t.number("v"), t.number("omega"),
                                 t.number("ramp_time", 0.0, nonnegative=True))
    elif scen == "speed":
        ref = CarSpeedReference(t.number("v"), math.radians(t.number("steering_deg", 0.0)),
                                t.number("ramp_time", 0.0, nonnegative=True))
    elif scen == "point":
        ref = PointReference(t.point("target"))
    elif scen == "line":
        ref = LineReference(t.point("target"), _profile(t))
    else:
        ref = PathReference(t.points("points"), _profile(t),
                            t.number("threshold", positive=True))
    t.finish()
    return ref
