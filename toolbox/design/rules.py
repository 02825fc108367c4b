"""Cross-key rules of a design: the checks that need more than one key, run once at load.

Every command reads designs through ``load_design``, so a rule written here refuses a file in
``simulate``, ``check``, ``compare``, ``design`` and ``report`` alike, with one message. A rule
is a function ``rule(design) -> None`` that raises ``DesignError`` (build it with ``refuse``);
``@cross_rule`` registers it. Rules run in registration order after every section has been read,
so each value they see is already typed and in range. A section module that adds keys
(``mpc_section.py``, ...) registers its own rules the same way; the loader imports it, so its
rules are always on.

What a run fits is checked here too (``MAX_STEPS`` and the work budgets below): a design whose
log, QPs or run time would not fit is one line saying what fits, never a MemoryError or a hang.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from toolbox.design.tomlread import degree_note, radian_note
from toolbox.errors import DesignError
from toolbox.sim.references import POSITION_REFERENCES

if TYPE_CHECKING:
    from toolbox.design.schema import Controller, Design

Rule = Callable[["Design"], None]
RULES: list[Rule] = []

# A run must fit in memory and in a few minutes on a laptop (measured on a shared 2-core
# machine): the log holds up to ~40 signals a step (8 bytes each: 1e6 steps = 320 MB), an RK4
# sub-step costs up to ~7 us interpreted, an MPC sample with horizon N about 80 us x N x
# prediction substeps (rti, hpipm), a dense DAQP solve about 25 ns x N^3.
MAX_STEPS = 1_000_000
MAX_SUBSTEPS = 1000
MAX_RK4_SUBSTEPS = 20_000_000       # steps x substeps of one run
MAX_HORIZON = 1000
MAX_DENSE_HORIZON = 200             # qp_solver "daqp" condenses onto N x inputs, dense
MAX_MPC_WORK = 4_000_000            # samples x horizon x prediction substeps (x iterations)
MAX_DENSE_WORK = 4e9                # samples x horizon^3 (daqp)
MAX_ITERATIONS = 1000

SPEED_KINDS = {"WheelSpeedReference": "wheel_speed", "BodySpeedReference": "body_speed",
               "CarSpeedReference": "speed"}


def cross_rule(rule: Rule) -> Rule:
    """Register ``rule`` (a decorator); every loaded design goes through it."""
    RULES.append(rule)
    return rule


def refuse(design: Design, key: str, rule: str, got: Any = None) -> DesignError:
    """The error of a broken rule: ``<file>: <key> <rule>, got <value>``."""
    return DesignError(str(design.path), key, rule, got)


def check_rules(design: Design) -> None:
    """Run every registered rule on ``design``; the first broken one raises."""
    for rule in RULES:
        rule(design)


def scenario_kind(reference: Any) -> str:
    """The ``scenario.kind`` a reference was read from."""
    name = type(reference).__name__
    return SPEED_KINDS.get(name) or {"PointReference": "point", "LineReference": "line",
                                     "PathReference": "path"}[name]


def choose_controller(where: str, reference: Any, polar: Any, mpc: Any) -> Controller:
    """What a run of the design uses (``Design.controller``), or the error saying why the file
    does not say. A position task runs polar + PID unless ``control.mpc.active = true``."""
    position = isinstance(reference, POSITION_REFERENCES)
    kind = scenario_kind(reference)
    if not position:
        for table, what in ((polar, "the polar controller in control.polar"),
                            (mpc, "the MPC in control.mpc")):
            if table is not None:
                raise DesignError(where, "scenario.kind", "must be a position task (point, "
                                  f"line or path) for {what}", kind)
        return "pid"
    if mpc is not None and mpc.active:
        return "mpc"
    if polar is not None:
        return "polar_pid"
    if mpc is not None:
        raise DesignError(where, "control.polar", f"is required for scenario.kind = {kind!r}: "
                          "control.mpc.active = false keeps the MPC for `toolbox compare` "
                          "only (set active = true to run the MPC instead)")
    raise DesignError(where, "scenario.kind", "needs a position controller: add "
                      "[control.polar] (or [control.mpc] with active = true)", kind)


# ---- limits against the robot's stops ---------------------------------------------------------
STOP_KEY = "robot.steering_limit_deg"


def stop_exceeded(where: str, key: str, asked: float, stop: float) -> DesignError:
    """The error of a steering angle ``asked`` [rad] (given as ``key``) beyond the robot's
    stop ``stop`` [rad]. When the stop itself looks like radians (0.6 typed for 34 deg) it is
    the key to blame, and the message says so with the radians hint."""
    stop_deg, asked_deg = math.degrees(stop), float(f"{math.degrees(asked):.12g}")
    note = radian_note(STOP_KEY, stop_deg, True)
    if note is not None:  # the note reads "<STOP_KEY> = ... looks like radians (...)"
        return DesignError(where, STOP_KEY, f"{note.removeprefix(STOP_KEY + ' ')}: {key} = "
                           f"{asked_deg:g} deg exceeds the stop it reads, {stop_deg:g} deg "
                           f"(write the stop in degrees, {STOP_KEY} = "
                           f"{math.degrees(stop_deg):.4g} if it is {stop_deg:g} rad)")
    return DesignError(where, key, f"must not exceed {STOP_KEY} = {stop_deg:g}", asked_deg)


@cross_rule
def steering_within_the_stop(design: Design) -> None:
    """Every steering angle the file asks for is within the robot's steering stop."""
    if design.kind != "ackermann":
        return
    stop = design.robot.nominal.steering_limit
    asked = []
    if design.polar is not None:
        asked.append(("control.polar.steering_max_deg", design.polar.w_max))
    if design.mpc is not None and design.mpc.limits.steering is not None:
        asked.append(("control.mpc.limits.steering_deg", design.mpc.limits.steering))
    steering = getattr(design.reference, "steering", None)
    if steering is not None:
        asked.append(("scenario.steering_deg", abs(steering)))
    for key, value in asked:
        if value > stop + 1e-12:
            raise stop_exceeded(str(design.path), key, value, stop)


# ---- what fits ------------------------------------------------------------------------------
@cross_rule
def run_fits(design: Design) -> None:
    """The run's RK4 work fits (``MAX_RK4_SUBSTEPS``); the step count is checked while
    ``[simulation]`` is read (``MAX_STEPS``)."""
    sim = design.simulation
    steps = round(sim.duration / sim.dt)
    if sim.integrator == "rk4" and steps * sim.substeps > MAX_RK4_SUBSTEPS:
        raise refuse(design, "simulation.substeps", f"x {steps:,} steps = "
                     f"{steps * sim.substeps:,} RK4 sub-steps; at most {MAX_RK4_SUBSTEPS:,} "
                     f"fit in a run: at most {max(1, MAX_RK4_SUBSTEPS // steps):,} substeps "
                     "for this duration", sim.substeps)


# ---- integrators within their stability limit -------------------------------------------------
RK4_LIMIT = 2.78   # h * lambda on the negative real axis (2.785 exactly, kept just inside)
EULER_LIMIT = 2.0  # explicit Euler: |1 - h * lambda| < 1


def time_constants(params: Any) -> list[tuple[str, float]]:
    """(name, time constant [s]) of the robot's speed dynamics: M / b, and Iz / beta."""
    out = [("speed time constant mass / lin_friction", params.mass / params.lin_friction)]
    if hasattr(params, "ang_friction"):
        out.append(("yaw time constant Iz / ang_friction", params.iz / params.ang_friction))
    return out


def _fastest(params: Any) -> tuple[str, float]:
    return min(time_constants(params), key=lambda nt: nt[1])


def _limit_text(params: Any, limit: float, what: str) -> str:
    name, tau = _fastest(params)
    return (f"beyond the stability limit of {what} for this robot ({name} = {tau:.3g} s: "
            f"steps of at most {limit * tau:.3g} s)")


@cross_rule
def integrators_are_stable(design: Design) -> None:
    """The simulator's integrator (on the true plant) and the MPC's prediction (on the nominal
    model) take steps within their stability limit: beyond it a run is numerical noise (it
    diverges, or the MPC's QP fills with NaN), not the robot."""
    sim = design.simulation
    _, tau = _fastest(design.robot.true)
    rk4_need = math.ceil(sim.dt / (RK4_LIMIT * tau))
    rk4_fix = (f"at least {rk4_need:,} substeps" if rk4_need <= MAX_SUBSTEPS else
               f"a simulation.dt of at most {MAX_SUBSTEPS * RK4_LIMIT * tau:.3g} s")
    if sim.integrator == "rk4" and sim.dt / sim.substeps > RK4_LIMIT * tau:
        raise refuse(design, "simulation.substeps", f"= {sim.substeps} makes RK4 steps of "
                     f"{sim.dt / sim.substeps:.3g} s (dt / substeps), "
                     f"{_limit_text(design.robot.true, RK4_LIMIT, 'RK4')}: use {rk4_fix}")
    if sim.integrator == "seed" and sim.dt > EULER_LIMIT * tau:
        fix = (f"integrator = \"rk4\" with at least {rk4_need:,} substeps, or "
               if rk4_need <= MAX_SUBSTEPS else "")
        raise refuse(design, "simulation.integrator", f"= \"seed\" (explicit Euler) at "
                     f"dt = {sim.dt:g} s is "
                     f"{_limit_text(design.robot.true, EULER_LIMIT, 'explicit Euler')}: use "
                     f"{fix}a simulation.dt of at most {EULER_LIMIT * tau:.3g} s")
    mpc = design.mpc
    if mpc is not None:
        _, tau = _fastest(design.robot.nominal)
        h = mpc.period / mpc.substeps
        if h > RK4_LIMIT * tau:
            need = math.ceil(mpc.period / (RK4_LIMIT * tau))
            raise refuse(design, "control.mpc.substeps", f"= {mpc.substeps} makes prediction "
                         f"steps of {h:.3g} s (period / substeps), "
                         f"{_limit_text(design.robot.nominal, RK4_LIMIT, 'RK4')}: use at least "
                         f"{need:,} substeps or a shorter period")


@cross_rule
def mpc_fits(design: Design) -> None:
    """The MPC's QPs and its run time fit (``MAX_HORIZON``, ``MAX_MPC_WORK``, ...)."""
    mpc = design.mpc
    if mpc is None:
        return
    dense = mpc.qp_solver == "daqp"
    top = MAX_DENSE_HORIZON if dense else MAX_HORIZON
    if mpc.horizon > top:
        why = " with qp_solver = \"daqp\" (dense: its cost grows as N^3; \"hpipm\" takes " \
              f"up to {MAX_HORIZON})" if dense else ""
        raise refuse(design, "control.mpc.horizon", f"must be at most {top}{why}",
                     mpc.horizon)
    if mpc.max_iterations > MAX_ITERATIONS:
        raise refuse(design, "control.mpc.max_iterations", f"must be at most {MAX_ITERATIONS}",
                     mpc.max_iterations)
    samples = math.ceil(design.simulation.duration / mpc.period - 1e-9)
    iterations = 1 if mpc.solver == "rti" else mpc.max_iterations
    work = samples * mpc.horizon * mpc.substeps * iterations
    budget = MAX_MPC_WORK * (1 if iterations == 1 else 10)
    if work > budget:
        raise refuse(design, "control.mpc", f"asks {samples:,} samples x horizon "
                     f"{mpc.horizon} x substeps {mpc.substeps}"
                     + (f" x max_iterations {iterations}" if iterations > 1 else "")
                     + f" = {work:,} prediction steps; at most {budget:,} fit in a run "
                     "(shorten simulation.duration, or lower the horizon or substeps)")
    if dense and samples * mpc.horizon ** 3 > MAX_DENSE_WORK:
        raise refuse(design, "control.mpc.horizon", f"with qp_solver = \"daqp\": {samples:,} "
                     f"dense solves of horizon {mpc.horizon} do not fit in a run (samples x "
                     f"N^3 at most {MAX_DENSE_WORK:g}); use qp_solver = \"hpipm\" or a shorter "
                     "horizon or duration", mpc.horizon)


# ---- warnings: valid designs that a user should hear about ---------------------------------
COARSE_ENCODER = 0.25  # a tick per step above this fraction of the speed limit is a warning
# A wheel radius beyond the robot's track (or the car's wheelbase) is a wheel wider than the
# robot; one below 1/500 of it a wheel of 1 mm on a 0.5 m robot: a unit slip either way
# (35 typed for 35 mm, or 0.035 mm for 35 mm), never a robot.
RADIUS_TOO_SMALL = 1 / 500
# A speed or yaw-rate limit above what the wheels reach at the torque limit, by more than this
# factor: limits are rounded catalogue values, and the presets put theirs at the reach
# (TurtleBot3 Burger: 0.2108 m/s declared, 0.2109 m/s reached at 1.5 N m).
REACH_MARGIN = 1.1


def _has(doc: dict, dotted: str) -> bool:
    node: Any = doc
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return True


def radius_warnings(design: Design, doc: dict) -> list[str]:
    """A wheel radius far from the body size (``RADIUS_TOO_SMALL``, or beyond the track or
    wheelbase), per key given in the file (``robot.*`` and ``robot.true.*``)."""
    out = []
    for prefix, params in (("robot", design.robot.nominal), ("robot.true", design.robot.true)):
        if design.kind == "diffdrive":
            size_key, size = "encoder_wheelbase", params.encoder_wheelbase
            radii = ("traction_radius_left", "traction_radius_right", "encoder_radius_left",
                     "encoder_radius_right")
            what = "track"
        else:
            size_key, size = "wheelbase", params.wheelbase
            radii, what = ("traction_radius",), "wheelbase"
        for name in radii:
            key = f"{prefix}.{name}"
            if not _has(doc, key):
                continue
            r = float(getattr(params, name))
            if r > size:
                why = f"is larger than the {what} robot.{size_key} = {size:g} m"
            elif r < RADIUS_TOO_SMALL * size:
                why = (f"is below 1/{1 / RADIUS_TOO_SMALL:g} of the {what} robot.{size_key} = "
                       f"{size:g} m")
            else:
                continue
            out.append(f"{design.path}: {key} = {r:g} m {why}: a unit slip? (radii are in "
                       f"metres: {r:g} mm = {r / 1000:g} m)")
    return out


def _reach(params: Any, torque: float) -> tuple[float, float]:
    """(speed [m/s], yaw rate [rad/s]) the centred robot settles at with every wheel at
    ``torque`` [N m]: M v' = F - b v and Iz w' = L (F_r - F_l) - beta w at rest
    (Ackermann: no yaw rate limit, nan)."""
    if hasattr(params, "traction_radius"):
        return torque / (params.traction_radius * params.lin_friction), math.nan
    force = torque * (1 / params.traction_radius_left + 1 / params.traction_radius_right)
    return force / params.lin_friction, params.torque_arm * force / params.ang_friction


def reach_warnings(design: Design, doc: dict) -> list[str]:
    """A speed or yaw-rate limit the wheels cannot reach at the torque limit of the controller
    it binds (``REACH_MARGIN``), per key given in the file; none without a torque limit (the
    design declares no wheel-speed limit: the torque is what bounds the wheels). A key whose
    value looks like degrees has that note already (``tomlread.degree_note``)."""
    pid = design.speed_pid if design.kind == "ackermann" else design.wheel_pid
    pid_torque = pid.limit if pid is not None else math.inf
    mpc_torque = design.mpc.limits.torque if design.mpc is not None else -math.inf
    caps = []  # (key, value [m/s or rad/s], which: 0 speed / 1 yaw rate, torque [N m])
    if design.limits is not None:
        shared = max(pid_torque, mpc_torque)
        lim = design.limits
        caps += [("control.limits.speed_max", lim.speed_max, 0, shared),
                 ("control.limits.speed_min", -lim.speed_min, 0, shared),
                 ("control.limits.omega", lim.omega, 1, shared)]
    if design.polar is not None and design.kind == "diffdrive":
        caps += [("control.polar.v_max", design.polar.v_max, 0, pid_torque),
                 ("control.polar.w_max", design.polar.w_max, 1, pid_torque)]
    elif design.polar is not None:
        caps.append(("control.polar.v_max", design.polar.v_max, 0, pid_torque))
    if design.mpc is not None:
        lim = design.mpc.limits
        caps += [("control.mpc.limits.speed_max", lim.speed_max, 0, mpc_torque),
                 ("control.mpc.limits.speed_min", -lim.speed_min, 0, mpc_torque),
                 ("control.mpc.limits.omega", lim.omega, 1, mpc_torque)]
    out = []
    for key, value, which, torque in caps:
        if not (_has(doc, key) and math.isfinite(value) and math.isfinite(torque)):
            continue
        if which == 1 and degree_note(key, value) is not None:
            continue
        reach = max(_reach(design.robot.nominal, torque)[which],
                    _reach(design.robot.true, torque)[which])
        if abs(value) > REACH_MARGIN * reach:
            unit, what = ("m/s", "speed") if which == 0 else ("rad/s", "yaw rate")
            out.append(f"{design.path}: {key} = {value:g} {unit} is beyond the {what} the "
                       f"wheels reach at the {torque:g} N m torque limit, {reach:.4g} {unit} "
                       "(every wheel at the limit against the friction): a unit slip, or a "
                       "limit that never binds?")
    return out


def design_warnings(design: Design, doc: dict) -> list[str]:
    """One-line notes on a valid design (the loader adds them to ``Design.warnings``): a coarse
    encoder, a wheel radius far from the body size, a speed or yaw-rate limit beyond reach.
    ``doc``: the file as ``tomllib`` read it (which keys it gives)."""
    # a radius slip makes the reach wrong too: its one warning says what to fix
    out = radius_warnings(design, doc) or reach_warnings(design, doc)
    if design.kind == "diffdrive" and design.encoder != "ideal":
        p = design.robot.nominal
        tick = p.encoder_resolution * min(p.encoder_radius_left, p.encoder_radius_right) \
            / design.simulation.dt
        caps = [design.polar.v_max] if design.polar is not None else []
        if design.mpc is not None and math.isfinite(design.mpc.limits.speed_max):
            caps.append(design.mpc.limits.speed_max)
        cap = min(caps, default=math.nan)
        if math.isfinite(cap) and tick > COARSE_ENCODER * cap:
            out.append(
                f"{design.path}: robot.encoder_ticks = {p.encoder_ticks} at simulation.dt = "
                f"{design.simulation.dt:g} s: one tick per step is {tick:.3g} m/s of wheel "
                f"speed, {100 * tick / cap:.0f} % of the {cap:g} m/s speed limit, so the "
                "measured speeds the controllers see jump in steps that coarse (more ticks or "
                "a longer dt resolve them)")
    return out
