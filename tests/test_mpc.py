"""The nonlinear MPC in the simulator: prediction, constraints, failures, targets."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from tests_helpers import assert_tight_ackermann_limits_hold

from toolbox.design import load_design
from toolbox.model.params import Robot
from toolbox.mpc import mpc_closed_loop, mpc_controller, simulate_mpc
from toolbox.mpc.ocp import Ocp
from toolbox.mpc.rti import NlpSolver, SolveOutcome
from toolbox.sim.simulator import simulate

COMPARE = ROOT / "designs" / "compare"
# the seed car with an ideal steering actuator and the MPC's limits in its own table: the bed
# for tests of the MPC's internals that edit the text (see the file's header)
ACK_BED = ROOT / "tests" / "data" / "ackermann_mpc.toml"


def _path(name: str) -> Path:
    return ACK_BED if name == "ackermann_polar" else COMPARE / f"{name}.toml"


def _design(name: str, tmp_path: Path | None = None, **text_changes: str):
    path = _path(name)
    if not text_changes:
        return load_design(path)
    text = path.read_text()
    for old, new in text_changes.values():
        assert old in text
        text = text.replace(old, new)
    assert tmp_path is not None
    out = tmp_path / f"{name}.toml"
    out.write_text(text)
    return load_design(out)


def _error(result, odometry: bool = False) -> float:
    x, y = ("x_odo", "y_odo") if odometry else ("x", "y")
    return math.hypot(result.final(x) - result.final("x_ref"),
                      result.final(y) - result.final("y_ref"))


def _sources(result) -> list[str]:
    return [e["source"] for e in result.meta["controller_log"]]


# ---- prediction = simulator ------------------------------------------------------------------
class _Replay:
    """External controller that applies a given input sequence, one input per MPC period."""

    def __init__(self, inputs: np.ndarray, period_steps: int) -> None:
        self.inputs = inputs
        self.period_steps = period_steps

    def initial_state(self):
        return 0

    def command(self, state, t, observation):
        return self.inputs[min(state, len(self.inputs) - 1)], state + 1, {}


@pytest.mark.parametrize(("name", "sim_substeps"), [("ackermann_polar", 1),
                                                    ("diffdrive_point", 2)])
def test_prediction_matches_the_simulator_rollout(name, sim_substeps):
    """Oracle: the simulator's RK4 of the same nominal dynamics, run on the MPC's planned
    inputs held over each period. The MPC predicts with RK4 of step T/M; the simulator's plant
    (nominal parameters, RK4 with dt/substeps) is set to the same step h, so the two rollouts
    perform the same arithmetic: agreement to 1e-9 (rounding over <= 20 x 50 RK4 steps).
    The converged plan's own states satisfy the model to the SQP's primal tolerance (1e-6)."""
    design = load_design(_path(name))
    dt = design.simulation.dt
    period_steps = design.mpc.period_steps(dt)
    substeps = period_steps * sim_substeps  # prediction RK4 steps per MPC sample: h = dt / m
    settings = dataclasses.replace(design.mpc, substeps=substeps, solver="sqp")
    ocp = Ocp(design.robot.nominal, settings)
    solver = NlpSolver(ocp, "sqpmethod", 100)
    x0 = np.zeros(ocp.nx)
    tx, ty = design.reference.target
    ref = np.tile([tx, ty, 0.0], ocp.horizon + 1)
    out = solver.solve(ocp.initial_guess(x0), x0, ref)
    assert out.ok, out.status
    plan_x, plan_u = ocp.states(out.w), ocp.inputs(out.w)
    assert np.max(np.abs(plan_u)) > 0.1  # the plan does move the robot
    predicted = [x0]
    for u in plan_u:
        predicted.append(np.asarray(ocp.step(predicted[-1], u)).ravel())
    predicted = np.array(predicted)
    loop = design.closed_loop(robot=Robot.ideal(design.robot.nominal), integrator="rk4",
                              substeps=sim_substeps, external=mpc_closed_loop(design).external,
                              polar=None)
    result = simulate(loop, ocp.horizon * settings.period,
                      controller=_Replay(plan_u, period_steps))
    rows = np.arange(ocp.horizon + 1) * period_steps
    names = ("x", "y", "theta", "v") + (("omega",) if design.kind == "diffdrive" else ())
    for i, signal in enumerate(names):
        np.testing.assert_allclose(result[signal][rows], predicted[:, i], rtol=0, atol=1e-9,
                                   err_msg=signal)
        np.testing.assert_allclose(result[signal][rows], plan_x[:, i], rtol=0, atol=1e-6,
                                   err_msg=signal)


def test_default_prediction_is_close_to_the_accurate_plant():
    """Oracle: the accurate plant (RK4, dt = 1 ms, 4 substeps) on the planned inputs. The MPC's
    default prediction (RK4 in 2 steps of 25 ms) differs by the RK4 truncation error; the
    car's time constants are >= 0.05 s, so 1e-5 m over one second is generous."""
    design = load_design(ACK_BED)
    ocp = Ocp(design.robot.nominal, design.mpc)
    solver = NlpSolver(ocp, "sqpmethod", 100)
    ref = np.tile([0.5, 0.5, 0.0], ocp.horizon + 1)
    x0 = np.zeros(ocp.nx)
    out = solver.solve(ocp.initial_guess(x0), x0, ref)
    assert out.ok, out.status
    loop = design.closed_loop(robot=Robot.ideal(design.robot.nominal), integrator="rk4",
                              substeps=4, external=mpc_closed_loop(design).external, polar=None)
    result = simulate(loop, 1.0, controller=_Replay(ocp.inputs(out.w), 50))
    rows = np.arange(ocp.horizon + 1) * 50
    plan = ocp.states(out.w)
    assert np.max(np.abs(result["x"][rows] - plan[:, 0])) < 1e-5
    assert np.max(np.abs(result["y"][rows] - plan[:, 1])) < 1e-5


# ---- targets ---------------------------------------------------------------------------------
def test_ackermann_point_reaches_the_target_within_limits():
    """The seed car from rest to (0.5, 0.5): every sample solved, final error below 1 mm (the
    issue's target), |tau| <= 5 N m, |steering| <= 45 deg, |v| <= 2 m/s (the design's limits;
    speed judged with 1e-3 m/s for the seed-Euler plant against the RK4 prediction)."""
    design = load_design(COMPARE / "ackermann_polar.toml")
    result = simulate_mpc(design)
    assert result.status.ok
    assert set(_sources(result)) == {"mpc"}
    assert _error(result) < 1e-3
    assert np.nanmax(np.abs(result["tau"])) <= 5.0
    assert np.nanmax(np.abs(result["steering"])) <= math.radians(45.0)
    assert np.max(np.abs(result["v"])) <= 2.0 + 1e-3
    log = result.meta["controller_log"]
    assert len(log) == 200  # 10 s / 0.05 s
    assert all(e["iterations"] == 1 and e["status"] == "solved" for e in log)
    assert all(0 < e["solve_time_s"] <= e["step_time_s"] for e in log)


def test_ackermann_target_behind_is_reached_by_reversing():
    """Target (-0.5, -0.3) behind the car at rest: the MPC reverses (v < 0) and stops within
    1 mm; the seed polar in the same design does not settle within 1 cm."""
    design = load_design(COMPARE / "ackermann_target_behind.toml")
    result = simulate_mpc(design)
    assert set(_sources(result)) == {"mpc"}
    assert _error(result) < 1e-3
    assert np.min(result["v"]) < -0.1


def test_diffdrive_point_reaches_the_target_as_the_odometry_believes():
    """The MPC reads the odometry: the odometry pose ends within 1 mm of the target; the true
    pose is off by the odometry drift (seed encoders), which the controller cannot see."""
    design = load_design(COMPARE / "diffdrive_point.toml")
    result = simulate_mpc(design)
    assert set(_sources(result)) == {"mpc"}
    assert _error(result, odometry=True) < 1e-3
    drift = math.hypot(result.final("x") - result.final("x_odo"),
                       result.final("y") - result.final("y_odo"))
    assert _error(result) <= drift + 1e-3
    assert np.nanmax(np.abs(result["tau_left"])) <= 2.0
    assert np.nanmax(np.abs(result["tau_right"])) <= 2.0


# ackermann_trajectory: the 2 m car's steering actuator (60 deg/s) ends it 4.5 mm off (1 cm:
# the acceptance)
@pytest.mark.parametrize(("name", "tolerance"), [("ackermann_trajectory", 1e-2),
                                                 ("diffdrive_trajectory", 1e-3),
                                                 ("diffdrive_path", 1e-3)])
def test_trajectories_are_followed_to_the_end(name, tolerance):
    """Straight-line trapezoid and three-segment path: the pose the controller reads ends
    within 1 mm of the final reference point, and the reference got there (the path switched
    through every corner)."""
    design = load_design(COMPARE / f"{name}.toml")
    result = simulate_mpc(design)
    assert set(_sources(result)) == {"mpc"}
    odometry = design.kind == "diffdrive"
    assert _error(result, odometry) < tolerance
    final = design.reference.points[-1] if hasattr(design.reference, "points") \
        else design.reference.target
    assert (result.final("x_ref"), result.final("y_ref")) == pytest.approx(final, abs=1e-9)


@pytest.mark.parametrize("solver", ["sqp", "ipopt"])
def test_converged_solvers_reach_the_target_too(tmp_path, solver):
    design = _design("ackermann_polar", tmp_path,
                     a=('solver = "rti"', f'solver = "{solver}"'),
                     b=("duration = 10.0", "duration = 3.0"))
    result = simulate_mpc(design)
    assert set(_sources(result)) == {"mpc"}
    assert _error(result) < 1e-3
    assert max(e["iterations"] for e in result.meta["controller_log"]) > 1


# ---- constraints ----------------------------------------------------------------------------
def test_tight_constraints_hold_at_every_step(tmp_path):
    """Torque 2 N m, steering 30 deg, steering rate 90 deg/s, speed in [-0.4, 0.4] m/s: each
    held command within its bound (exactly: the commands are clipped and the QP bounds them),
    steering changes <= rate * T between samples (1e-9 for rounding), the true speed within
    its bound at every 1 ms step (1e-3 m/s: seed-Euler plant vs RK4 prediction)."""
    design = _design("ackermann_polar", tmp_path,
                     a=("torque = 5.0 ", "torque = 2.0 "),
                     b=("steering_deg = 45.0\nspeed_min = -2.0 ",
                        "steering_deg = 30.0\nsteering_rate_deg_s = 90.0\nspeed_min = -0.4 "),
                     c=("speed_max = 2.0", "speed_max = 0.4"),
                     d=("steering = 0.1 ", "steering = 0.1\nsteering_rate = 0.01 "))
    assert_tight_ackermann_limits_hold(simulate_mpc(design))


# ---- failures --------------------------------------------------------------------------------
class _Failing:
    """Wraps a solver; fails (or returns NaN) on the samples in ``bad``."""

    def __init__(self, inner, bad: set[int], nan: bool = False) -> None:
        from toolbox.mpc.controller import PRIME_ITERATIONS

        self.inner = inner
        self.bad = bad
        self.nan = nan
        # the priming before the loop (two warm starts, PRIME_ITERATIONS solves each) is no
        # sample
        self.calls = -2 * PRIME_ITERATIONS

    def solve(self, w, x0, ref):
        out = self.inner.solve(w, x0, ref)
        sample = self.calls
        self.calls += 1
        if sample in self.bad:
            if self.nan:
                return SolveOutcome(np.full_like(out.w, np.nan), False, "non_finite", 1,
                                    out.solve_time)
            return SolveOutcome(out.w, False, "qp_failed (forced)", 1, out.solve_time)
        return out


@pytest.mark.parametrize("nan", [False, True])
def test_forced_solver_failure_falls_back_and_is_counted(nan):
    """Samples 5..34 fail: 19 samples use the previous plan (N = 20: its inputs 1..19), then
    the polar fallback acts until the solver recovers at sample 35; the run completes and the
    car still reaches the target."""
    from toolbox.mpc.rti import make_solver

    design = load_design(ACK_BED)
    loop = mpc_closed_loop(design)
    inner = make_solver(Ocp(design.robot.nominal, design.mpc), samples=0)  # interpreted
    failing = _Failing(inner, set(range(5, 35)), nan=nan)
    controller = mpc_controller(design, loop, solver=failing)
    result = simulate(loop, design.simulation.duration, controller=controller)
    assert result.status.ok
    sources = _sources(result)
    assert sources[:5] == ["mpc"] * 5
    assert sources[5:24] == ["shifted_plan"] * 19
    assert sources[24:35] == ["polar"] * 11
    assert set(sources[35:]) == {"mpc"}
    statuses = [e["status"] for e in result.meta["controller_log"]]
    assert statuses[5] == ("non_finite" if nan else "qp_failed (forced)")
    assert np.all(np.isfinite(result["tau"][1:]))
    assert _error(result) < 1e-3


def test_jit_step_equals_the_interpreted_step():
    """Oracle: the interpreted RTI step. The compiled QP data (gcc, -ffp-contract=off) run the
    same operations in the same order, so the step agrees to rounding (1e-12); a short horizon
    keeps the compile under a second or two."""
    from toolbox.mpc.rti import RtiSolver

    design = load_design(COMPARE / "ackermann_polar.toml")
    settings = dataclasses.replace(design.mpc, horizon=3)
    ocp = Ocp(design.robot.nominal, settings)
    x0 = np.array([0.1, -0.05, 0.3, 0.4, 0.0])[: ocp.nx]
    ref = np.tile([0.5, 0.5, 0.0], 4)
    guess = ocp.initial_guess(x0)
    plain = RtiSolver(ocp).solve(guess, x0, ref)
    compiled = RtiSolver(ocp, jit=True).solve(guess, x0, ref)
    assert plain.ok and compiled.ok
    np.testing.assert_allclose(compiled.w, plain.w, rtol=0, atol=1e-12)


def test_benchmark_smoke():
    """The benchmark's toolbox runner on a 0.5 s run (do-mpc and acados are benchmark-only)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_mpc", ROOT / "benchmarks" /
                                                  "bench_mpc.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = bench.run_toolbox("ackermann_N20", 0.5, jit=False)  # compiling is not the point
    assert out["samples"] == 10 and out["failed"] == 0
    assert 0 < out["median_ms"] <= out["p95_ms"] <= out["max_ms"]


def test_horizon_reference_is_the_loops_own_reference():
    """Oracle: the closed loop's logged reference (its compiled trapezoid generator). From the
    loop state after k steps, horizon stage j must equal the reference the loop applies during
    step k + j P (row k + j P + 1), P = period steps; exact, it is the same arithmetic."""
    from toolbox.mpc.horizon import HorizonReference

    design = load_design(COMPARE / "ackermann_trajectory.toml")
    loop = mpc_closed_loop(design)
    p_steps = design.mpc.period_steps(design.simulation.dt)
    horizon = HorizonReference(loop.reference, loop.start, loop.dt, 20, p_steps)
    k = 700  # 0.7 s: the reference is accelerating
    n = k + 20 * p_steps + 1
    z_all, log = loop.function.mapaccum("run", n)(loop.initial_state(), np.zeros(2),
                                                  loop.parameters)
    z_all, log = np.asarray(z_all), np.asarray(log)
    names = loop.log_names
    z_k = z_all[:, k - 1]  # state after k steps
    obs = dict(zip(loop.state_names, z_k.tolist(), strict=True))
    ref = horizon.evaluate(obs, np.array([obs["x"], obs["y"], obs["theta"]])).reshape(-1, 3)
    for j in range(21):
        row = k + j * p_steps  # column i of the log is step i (0-based): result row i + 1
        assert ref[j, 0] == log[names.index("x_ref"), row]
        assert ref[j, 1] == log[names.index("y_ref"), row]
    assert ref[5, 2] > 0  # the trapezoid's speed is the stage speed reference


def test_qrqp_and_hpipm_solve_the_same_qp():
    """Oracle: two QP solvers on the same strictly convex QP (one RTI step from a moving
    state) must agree on its unique solution, to the solvers' tolerances: qrqp (active set)
    lands on active bounds exactly, HPIPM (interior point) stays off a weakly active bound by
    complementarity / multiplier, measured 2e-5 rad on the steering stop; hence 1e-4."""
    from toolbox.mpc.rti import RtiSolver

    design = load_design(COMPARE / "ackermann_polar.toml")
    ocp = Ocp(design.robot.nominal, design.mpc)
    x0 = np.array([0.1, 0.0, 0.2, 0.5, 0.0])[: ocp.nx]
    ref = np.tile([0.5, 0.5, 0.0], ocp.horizon + 1)
    guess = ocp.initial_guess(x0)
    a = RtiSolver(ocp, "hpipm").solve(guess, x0, ref)
    b = RtiSolver(ocp, "qrqp").solve(guess, x0, ref)
    assert a.ok and b.ok
    np.testing.assert_allclose(ocp.inputs(a.w), ocp.inputs(b.w), rtol=0, atol=1e-4)


def test_shift_drops_stage_zero_and_repeats_the_last_stage():
    """Oracle: the definition of the shifted warm start, on w = 0, 1, 2, ..."""
    design = load_design(COMPARE / "diffdrive_point.toml")
    ocp = Ocp(design.robot.nominal, design.mpc)
    w = np.arange(ocp.nw, dtype=float)
    shifted = ocp.shift(w)
    xs, us = ocp.states(w), ocp.inputs(w)
    np.testing.assert_array_equal(ocp.states(shifted), np.vstack([xs[1:], xs[-1:]]))
    np.testing.assert_array_equal(ocp.inputs(shifted), np.vstack([us[1:], us[-1:]]))


@pytest.mark.parametrize(("name", "old", "new"), [
    ("ackermann_polar", "target = [0.5, 0.5]", "target = [0.0, 0.5]"),
    ("diffdrive_point", "target = [1.5, 1.5]", "target = [0.0, 1.5]"),
])
def test_a_target_straight_to_the_side_is_reached(tmp_path, name, old, new):
    """From rest, a target at 90 deg makes the zero guess a stationary point (first-order
    symmetric in driving forward or back; steering and turning act only once moving): the
    polar-rollout warm start must break the tie. Final error (as the controller reads the
    pose) below 1 mm."""
    design = _design(name, tmp_path, a=(old, new))
    result = simulate_mpc(design)
    assert set(_sources(result)) == {"mpc"}
    assert _error(result, odometry=design.kind == "diffdrive") < 1e-3


def _merit(ocp: Ocp, w: np.ndarray, x0: np.ndarray, ref: np.ndarray, du: np.ndarray,
           alpha: float) -> float:
    """Independent numeric merit of the step length alpha: the inputs u + alpha du rolled out
    with ``Ocp.step`` (numbers), the cost by ``Ocp.cost``, plus the exact penalty on every
    state-bound and steering-rate excess, computed here from the bounds."""
    from toolbox.mpc.linesearch import PENALTY

    lo, hi = ocp.bounds()
    out, x, excess = ocp.initial_guess(x0), x0.copy(), 0.0
    band = ocp.rate_limit * ocp.settings.period if ocp.ng else math.inf
    for k in range(ocp.horizon):
        u = w[ocp.u_index(k)] + alpha * du[k * ocp.nu:(k + 1) * ocp.nu]
        if ocp.ng:
            excess += max(0.0, abs(u[1] - x[4]) - band)
        x = np.asarray(ocp.step(x, u)).ravel()
        out[ocp.u_index(k)], out[ocp.x_index(k + 1)] = u, x
        xi = ocp.x_index(k + 1)
        excess += float(np.sum(np.maximum(0.0, x - hi[xi]) + np.maximum(0.0, lo[xi] - x)))
    return float(ocp.cost()(out, ref)) + PENALTY * excess


# measured choices: 1, 1, 1/2, 1/4, 1/8 and 1/8 without descent
@pytest.mark.parametrize("scale", [0.0, 0.3, 0.8, 1.2, 2.2, 40.0])
def test_line_search_takes_the_longest_descending_step(scale):
    """Oracle: the merits computed with numbers (``_merit``). The full step is taken when it
    does not raise the merit of the current inputs' rollout (1e-10 relative allowance);
    otherwise the longest of 1/2, 1/4, 1/8 that lowers it; if none does, 1/8 with
    descent = 0. Steps of growing size along one direction exercise every case; the plan
    returned is the rollout of the chosen inputs (1e-9: the same RK4 in another order)."""
    import casadi as ca

    from toolbox.mpc.condense import CondensedQp
    from toolbox.mpc.linesearch import ALPHAS, LineSearch

    design = load_design(COMPARE / "ackermann_polar.toml")
    ocp = Ocp(design.robot.nominal, dataclasses.replace(design.mpc, horizon=6))
    x0 = np.array([0.1, -0.05, 0.3, 0.4, 0.05])[: ocp.nx]
    ref = np.tile([0.5, 0.5, 0.0], ocp.horizon + 1)
    w = ocp.initial_guess(x0)
    for k in range(ocp.horizon):
        w[ocp.u_index(k)] = [0.5, 0.05]
    du = scale * np.tile([1.0, 0.6], ocp.horizon)
    args = [ca.MX.sym(n, s) for n, s in (("w", ocp.nw), ("x0", ocp.nx),
                                         ("ref", 3 * (ocp.horizon + 1)),
                                         ("du", ocp.horizon * ocp.nu))]
    theta = ca.DM(CondensedQp(ocp).theta())
    step = ca.Function("ls", args, list(LineSearch(ocp).step(*args, theta)))
    w_next, alpha, descent = (np.asarray(v).ravel() for v in step(w, x0, ref, du))
    base = _merit(ocp, w, x0, ref, du, 0.0)
    base += 1e-10 * (1 + abs(base))
    merits = {a: _merit(ocp, w, x0, ref, du, a) for a in ALPHAS}
    descending = [a for a in ALPHAS if merits[a] < base]
    expected = descending[0] if descending else ALPHAS[-1]
    assert alpha[0] == expected and descent[0] == (1.0 if descending else 0.0)
    rollout = w.copy()
    x = x0.copy()
    for k in range(ocp.horizon):
        u = w[ocp.u_index(k)] + expected * du[k * ocp.nu:(k + 1) * ocp.nu]
        x = np.asarray(ocp.step(x, u)).ravel()
        rollout[ocp.u_index(k)], rollout[ocp.x_index(k + 1)] = u, x
    np.testing.assert_allclose(w_next, rollout, rtol=0, atol=1e-9)
    if scale == 0.0:
        assert alpha[0] == 1.0
    if scale == 40.0:
        assert descent[0] == 0.0
