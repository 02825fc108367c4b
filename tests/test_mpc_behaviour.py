"""Issue 11: an MPC that behaves on real robots (no chatter, like-for-like limits, actuators,
compute delay, local margins)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT

from toolbox.analysis.run_metrics import (
    CHATTER_LIMIT,
    CONVERGED_MIN_PCT,
    command_smoothness,
    run_metrics,
)
from toolbox.design import load_design
from toolbox.errors import DesignError
from toolbox.mpc import mpc_closed_loop, mpc_controller, simulate_mpc
from toolbox.mpc.ocp import Ocp
from toolbox.mpc.rti import RtiSolver
from toolbox.sim.results import RunStatus, SimulationResult
from toolbox.workflows.compare import compare_design

COMPARE = ROOT / "designs" / "compare"
REAL_ROBOTS = ("turtlebot3_point", "f1tenth_point")


@pytest.fixture(scope="module")
def real_runs():
    out = {}
    for name in REAL_ROBOTS:
        design = load_design(COMPARE / f"{name}.toml")
        out[name] = (design, simulate_mpc(design))
    return out


# ---- smooth with the default solver ---------------------------------------------------------
@pytest.mark.parametrize("name", REAL_ROBOTS)
def test_real_robots_run_smooth_with_the_default_solver(real_runs, name):
    """The TurtleBot3-like and F1TENTH-like designs (the issue's figures) with the default
    set-up: chatter figure below its threshold on every command channel, >= 95 % of samples
    converged, no fallback, the target reached within 1 cm, every declared limit held on the
    plant within 2 % (the issue's acceptance; tolerance: encoder quantisation of the
    differential drive's speed measurement, about 1 % of its limits)."""
    design, result = real_runs[name]
    assert design.mpc.solver == "rti" and design.mpc.qp_solver == "auto"
    m = run_metrics(design, result, design.mpc, 0.01)
    assert m["chatter_per_s"] < CHATTER_LIMIT, m
    assert m["chattering"] == 0
    assert m["converged_pct"] >= CONVERGED_MIN_PCT
    assert m["failed_solves"] == 0
    assert m["final_position_error_m"] < 0.01
    for key, value in m.items():
        if key.startswith("excess_") and key.endswith("_pct"):
            assert value <= 2.0, (key, value)


def test_plain_rti_chatters_on_the_turtlebot_and_is_flagged(real_runs):
    """Oracle: the issue's finding. One full Gauss-Newton step per sample towards the raw
    far target (the set-up before this issue) reverses the wheel torques many times a second;
    the chatter figure and the convergence figure flag it."""
    design, _ = real_runs["turtlebot3_point"]
    plain = dataclasses.replace(design.mpc, line_search=False, max_iterations=1,
                                reachable_reference=False)
    d = dataclasses.replace(design, mpc=plain)
    m = run_metrics(d, simulate_mpc(d), plain, 0.01)
    assert m["chatter_per_s"] > 3 * CHATTER_LIMIT
    assert m["chattering"] == 1
    assert m["not_converged"] == 1 and m["converged_pct"] < CONVERGED_MIN_PCT


def test_forced_non_convergence_is_detected_and_handled():
    """At one state of the TurtleBot3-like robot 1 m from its target with the raw target as
    every stage's reference (a large-residual problem), full Gauss-Newton steps cycle: the
    first input moves by 48 % of its range at every iteration for ever (detected:
    ``converged`` False, status "not_converged" after the iteration cap). The line search on
    the rollout merit (handled) settles the first input below the 5 % test within 20
    iterations, but the rest of the plan still moves (a QP step of about 20 % of the range at
    a later stage): not converged by the KKT test, which the first input alone once called
    converged (issue 21). With 40 iterations the first input goes on towards 0."""
    design = load_design(COMPARE / "turtlebot3_point.toml")
    ocp = Ocp(design.robot.nominal, design.mpc)
    x0 = np.array([0.3, 0.2, 0.5, 0.15, 1.0])
    ref = np.tile([1.0, 1.0, 0.0], ocp.horizon + 1)
    full = RtiSolver(ocp, "hpipm", line_search=False, max_iterations=20, tol=0.05)
    out = full.solve(ocp.initial_guess(x0), x0, ref)
    assert out.ok and not out.converged and out.status == "not_converged"
    assert out.iterations == 20 and out.first_input_change > 0.4
    damped = RtiSolver(ocp, "hpipm", line_search=True, max_iterations=20, tol=0.05)
    out = damped.solve(ocp.initial_guess(x0), x0, ref)
    assert out.ok and out.status == "solved" and not out.converged and out.kkt > 0.1
    assert out.iterations == 20 and out.first_input_change <= 0.05
    longer = RtiSolver(ocp, "hpipm", line_search=True, max_iterations=40, tol=1e-3)
    assert longer.solve(ocp.initial_guess(x0), x0, ref).first_input_change <= 1e-3


def test_the_controller_iterates_more_where_a_sample_does_not_converge():
    """In the closed loop the controller repeats iterations on a sample whose first input
    still moves (up to max_iterations) and logs it: the plain far-target set-up with the line
    search on takes more than one iteration on some samples, a sample still stalled after its
    iterations and the second starts gets the capped full solve, and each log entry says
    whether it converged (the KKT test: every input's QP step within the tolerance)."""
    design = load_design(COMPARE / "turtlebot3_point.toml")
    mpc = dataclasses.replace(design.mpc, reachable_reference=False, max_iterations=4)
    design = dataclasses.replace(design, mpc=mpc,
                                 simulation=dataclasses.replace(design.simulation,
                                                                duration=2.0))
    log = simulate_mpc(design).meta["controller_log"]
    assert min(e["iterations"] for e in log if e["second_start"] != "full_solve") == 1
    assert any(e["second_start"] == "full_solve" for e in log)
    assert {type(e["converged"]) for e in log} == {bool}
    assert all(e["converged"] for e in log)
    assert all(e["first_input_change"] <= 0.05 and e["kkt"] <= 0.05 for e in log
               if e["second_start"] != "full_solve")


# ---- metrics ---------------------------------------------------------------------------------
def _result(design, columns: dict[str, np.ndarray], meta: dict) -> SimulationResult:
    n = len(next(iter(columns.values())))
    t = np.arange(n) * design.simulation.dt
    names = ("t", *columns)
    data = np.column_stack([t, *columns.values()])
    return SimulationResult(names, {}, data, RunStatus("completed", "", t[-1], n - 1), meta)


def test_chatter_figure_and_total_variation_of_known_commands():
    """Oracle: hand counts. The polar run (commands every dt = 1 ms) of the Ackermann point
    design, 1 s: the torque alternates +5 / -5 N m (range 10 N m, every increment 10 N m >
    5 % band, 999 increments, 998 sign changes: 998 reversals/s; TV 999 * 10); the steering
    ramps up then down once (one reversal, increments 0.1 rad > 0.0785 = 5 % of 1.571);
    an increment of 0.01 rad (below the band) is noise and never counts."""
    design = load_design(COMPARE / "ackermann_polar.toml")
    n = 1001
    tau = np.where(np.arange(n) % 2 == 0, 5.0, -5.0)
    steer = np.zeros(n)
    steer[1:6] = 0.1 * np.arange(1, 6)
    steer[6:11] = 0.5 - 0.1 * np.arange(1, 6)
    steer[20:] = 0.01 * (np.arange(20, n) % 2)
    r = _result(design, {"tau": np.concatenate([[np.nan], tau[1:]]),
                         "steering": np.concatenate([[np.nan], steer[1:]])},
                {"controller": "polar_pid"})
    m = command_smoothness(design, r)
    duration = (n - 1) * design.simulation.dt
    assert m["tv_tau"] == pytest.approx(999 * 10.0)
    assert m["chatter_tau_per_s"] == pytest.approx(998 / duration)
    assert m["chatter_steering_per_s"] == pytest.approx(1 / duration)
    assert m["chattering"] == 1.0


# ---- like for like ---------------------------------------------------------------------------
def _write(tmp_path: Path, name: str, old: str, new: str) -> Path:
    text = (COMPARE / f"{name}.toml").read_text()
    assert old in text
    path = tmp_path / f"{name}.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def test_unlike_limits_are_refused_in_one_line_by_every_command(tmp_path, capsys):
    """A torque limit given again to the MPC only: one line naming both values and exit 2, from
    every command alike (a loader rule: the commands accept and refuse the same files)."""
    from toolbox.cli import main

    path = _write(tmp_path, "diffdrive_point", "[control.mpc]\n",
                  "[control.mpc.limits]\ntorque = 1.5\n\n[control.mpc]\n")
    lines = set()
    for command in (["compare"], ["simulate"], ["check"], ["report", "--out",
                                                          str(tmp_path / "rep")]):
        assert main([command[0], str(path), *command[1:]]) == 2
        err = capsys.readouterr().err
        if command[0] == "report":  # its progress line comes first
            err = err.splitlines(keepends=True)[-1]
        assert err.count("\n") == 1
        assert "control.limits must bind polar+PID and the MPC alike" in err
        assert "control.wheels.torque_limit = 2 N m, control.mpc.limits.torque = 1.5 N m" in err
        lines.add(err.split("error: ", 1)[1])
    assert len(lines) == 1
    with pytest.raises(DesignError, match="must bind polar"):
        load_design(path)


def test_unlike_limits_on_purpose_are_compared_with_a_note(tmp_path):
    path = _write(tmp_path, "ackermann_polar", "[control.mpc]\n",
                  "[control.mpc]\nallow_unlike_limits = true\n")
    text = path.read_text().replace("[control.polar]\n", "[control.polar]\nv_max = 1.0\n")
    path.write_text(text.replace("duration = 10.0", "duration = 2.0"))
    comp = compare_design(load_design(path))
    assert comp.limits["speed_max"] == {"polar_pid": 1.0, "mpc": 2.0}
    assert any("limits differ on purpose" in n and "speed" in n for n in comp.notes)


def test_shared_limits_bind_both_controllers():
    """[control.limits] is the one source: the PID's torque limit, the polar's caps and the
    MPC's bounds all come from it."""
    d = load_design(COMPARE / "diffdrive_point.toml")
    assert d.wheel_pid.limit == d.mpc.limits.torque == 2.0
    assert d.polar.v_max == d.mpc.limits.speed_max == -d.mpc.limits.speed_min == 1.0
    assert d.polar.w_max == d.mpc.limits.omega == 6.0
    a = load_design(COMPARE / "ackermann_polar.toml")
    assert a.mpc.limits.steering_rate == a.limits.steering_rate == math.radians(180.0)
    assert a.robot.true.steering_rate_limit == math.radians(180.0)


@pytest.mark.parametrize(("old", "new", "message"), [
    ("steering_deg = 45.0", "steering_deg = 50.0",
     "control.limits.steering_deg must not exceed robot.steering_limit_deg = 45, got 50"),
    ("[control.limits]", "[control.limits]\nomega = 3.0",
     "control.limits.omega is for the differential drive"),
    ("steering_rate_limit_deg_s = 180.0", "steering_rate_limit_deg_s = -1.0",
     "robot.steering_rate_limit_deg_s must be > 0"),
])
def test_bad_shared_limits_are_one_line_errors(tmp_path, old, new, message):
    path = _write(tmp_path, "ackermann_polar", old, new)
    with pytest.raises(DesignError) as info:
        load_design(path)
    assert message in str(info.value) and "\n" not in str(info.value)


# ---- actuator and delay ----------------------------------------------------------------------
def test_steering_actuator_limits_the_wheel_angle_rate_for_both_controllers():
    """The plant's wheel angle never moves faster than the actuator's rate (180 deg/s here,
    0.00314 rad per 1 ms step, 1e-12 rounding), for polar+PID (whose command is rate-limited
    like the MPC's) and the MPC."""
    from toolbox.sim.simulator import simulate

    design = load_design(COMPARE / "ackermann_polar.toml")
    design = dataclasses.replace(design, simulation=dataclasses.replace(design.simulation,
                                                                        duration=2.0))
    band = math.radians(180.0) * design.simulation.dt + 1e-12
    for result in (simulate(design.closed_loop(), 2.0), simulate_mpc(design)):
        actual = result["steering_actual"]
        assert np.max(np.abs(np.diff(actual))) <= band
        assert np.max(np.abs(actual)) > 0.1  # it does steer


def test_first_order_lag_of_the_actuator_against_its_closed_form():
    """Oracle: a held command c from rest through a lag T (no rate limit reached):
    delta(t) = c (1 - exp(-t / T)), exact per step in the simulator's actuator."""
    from tests_helpers import ConstantCommand

    from toolbox.model.params import AckermannParams, Robot
    from toolbox.sim.closedloop import ClosedLoop, ExternalCommand
    from toolbox.sim.references import PointReference
    from toolbox.sim.simulator import simulate

    p = AckermannParams(3.74, 1.0, 0.049, 0.33, math.radians(24.0), math.inf, 0.02)
    loop = ClosedLoop(Robot.ideal(p), 0.001, PointReference((1.0, 0.0)),
                      external=ExternalCommand(("tau", "steering"), (math.inf, math.inf)))
    result = simulate(loop, 0.1, controller=ConstantCommand([0.0, 0.2]))
    t = result.t
    np.testing.assert_allclose(result["steering_actual"], 0.2 * (1 - np.exp(-t / 0.02)),
                               rtol=0, atol=1e-12)


def test_compute_delay_applies_each_command_one_period_later():
    """With compute_delay the MPC returns, at sample j, the command it computed at j - 1
    (the first sample applies zero), and solves from the state predicted one period ahead."""
    design = load_design(COMPARE / "f1tenth_point.toml")
    assert design.mpc.compute_delay and design.compute_delay == "period"
    loop = mpc_closed_loop(design)
    controller = mpc_controller(design, loop)
    state = controller.initial_state()
    obs = dict(zip(loop.state_names, loop.initial_state().tolist(), strict=True))
    applied0, state1, _ = controller.command(state, 0.0, obs)
    assert np.all(applied0 == 0.0)
    computed0 = state1.last_u.copy()
    assert np.max(np.abs(computed0)) > 0
    applied1, _, _ = controller.command(state1, design.mpc.period, obs)
    np.testing.assert_array_equal(applied1, computed0)


def test_polar_compute_delay_shifts_the_commands_by_one_step(tmp_path):
    """Oracle: the same loop without the delay. With compute_delay the polar+PID's command
    applied in step k+1 is the one computed in step k: over the first step (before the loop
    diverges from the undelayed one) the delayed command row k+1 equals the undelayed row k."""
    from toolbox.sim.simulator import simulate

    design = load_design(COMPARE / "ackermann_polar.toml")
    plain = simulate(design.closed_loop(), 0.01)
    late = simulate(design.closed_loop(delay_steps=1), 0.01)
    assert late["tau"][1] == 0.0 and late["steering"][1] == 0.0
    assert late["tau"][2] == plain["tau"][1]
    assert late["steering"][2] == plain["steering"][1]


# ---- local margins ---------------------------------------------------------------------------
def test_mpc_feedback_gain_is_the_finite_horizon_lqr_gain():
    """Oracle: the backward Riccati recursion of the finite-horizon LQ problem on the
    prediction model linearised at rest on the target. There the unconstrained RTI QP IS that
    LQ problem (the Gauss-Newton Hessian of linear residuals is exact): stage weights
    Q = 2 diag(w_p, w_p, 0, w_v, w_omega), R = 2 w_tau I, terminal Q_N from the terminal
    weights; u_0 = -(R + B'P_1 B)^-1 B'P_1 A x. Agreement to 1e-6 relative (central
    differences of 1e-6 on smooth data)."""
    from toolbox.analysis.mpc_margins import feedback_gain, plant_jacobians

    design = load_design(COMPARE / "diffdrive_point.toml")
    ocp = Ocp(design.robot.nominal, design.mpc)
    tx, ty = design.reference.target
    x_star = np.array([tx, ty, 0.3, 0.0, 0.0])
    ref = np.tile([tx, ty, 0.0], ocp.horizon + 1)
    k = feedback_gain(ocp, x_star, ref)
    a, b = plant_jacobians(ocp, x_star)
    w, term = design.mpc.weights, design.mpc.terminal
    q = 2 * np.diag([w.position, w.position, 0.0, w.speed, w.omega])
    q_n = 2 * np.diag([term.position, term.position, 0.0, term.speed, term.omega])
    r = 2 * w.torque * np.eye(2)
    p = q_n
    for _ in range(ocp.horizon):
        gain = -np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p = q + a.T @ p @ a + a.T @ p @ b @ gain
    np.testing.assert_allclose(k, gain, rtol=1e-6, atol=1e-6 * np.max(np.abs(gain)))


def test_compare_shows_local_margins_and_latency_budget():
    """The JSON carries the MPC's local margins at each plant input next to the PID's, and
    the latency budget; a stable local loop has finite gain and phase margins on the torque
    channel of the seed car."""
    import json

    design = load_design(COMPARE / "ackermann_polar.toml")
    design = dataclasses.replace(design, simulation=dataclasses.replace(design.simulation,
                                                                        duration=3.0))
    comp = compare_design(design)
    data = json.loads(json.dumps(comp.to_json(), allow_nan=False))
    tau = data["local_margins"]["mpc"]["tau"]
    assert tau["stable"] and tau["gain_margin_db"] > 0 and 0 < tau["phase_margin_deg"] < 180
    assert tau["delay_margin_s"] > 0
    assert "speed" in data["local_margins"]["pid"]
    lat = data["latency"]
    assert lat["solve_median_ms"] <= lat["solve_p99_ms"] <= lat["solve_max_ms"]
    assert lat["period_ms"] == pytest.approx(50.0)
    assert lat["delay_margin_ms"] == pytest.approx(1e3 * tau["delay_margin_s"])
    assert data["limits"]["torque"] == {"polar_pid": 5.0, "mpc": 5.0}
    assert "latency budget (MPC)" in comp.table() and "local margins mpc at tau" in comp.table()
