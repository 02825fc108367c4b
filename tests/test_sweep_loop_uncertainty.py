"""``[uncertainty.loop]`` through ``toolbox sweep``: a sampled compute delay in the margins and
in the batched closed loop, a sampled steering lag in the batched closed loop, and the batched
divergence rule (the simulator's)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from toolbox.analysis.loops import ackermann_loop
from toolbox.analysis.margins import margins
from toolbox.analysis.verdicts import step_metrics
from toolbox.design import load_design
from toolbox.robust import sweep_design
from toolbox.robust.evaluate import Evaluator
from toolbox.robust.sampling import draw, sample_robot
from toolbox.sim.references import CarSpeedReference
from toolbox.sim.simulator import simulate

ROOT = Path(__file__).resolve().parent.parent

CAR = """
name = "delayed"
mode = "accurate"
[robot]
kind = "ackermann"
mass = 0.8
lin_friction = 0.3
traction_radius = 0.03
wheelbase = 0.25
[simulation]
dt = 0.01
duration = 1.5
[control.speed]
kp = {kp}
ki = {ki}
[scenario]
kind = "speed"
v = 0.5
[requirements.loops.speed]
basis = "implemented"
delay_margin_samples = {limit}
[requirements.scenario]
max_overshoot_pct = 1000.0
[uncertainty]
samples = 600
seed = 17
[uncertainty.loop]
compute_delay_samples = {{ low = 0, high = 2 }}
"""
GAINS = {"kp": 0.2, "ki": 1.0}


def _dm_samples(design, delay: int) -> float:
    """The implemented delay margin [periods] of the design's car with ``delay`` periods of
    compute delay, by the one-robot analysis."""
    sim = design.simulation
    loop = ackermann_loop(design.robot.true, design.speed_pid, sim.dt, sim.integrator,
                          sim.substeps, delay)
    return margins(loop.implemented_ss).delay_margin_s / sim.dt


def _car(tmp_path: Path, limit: float) -> Path:
    path = tmp_path / "car.toml"
    path.write_text(CAR.format(limit=limit, **GAINS))
    return path


def test_a_sampled_delay_gives_the_exact_yield_and_the_same_json_on_two_workers(tmp_path):
    probe = load_design(_car(tmp_path, 0.5))
    dm = [_dm_samples(probe, d) for d in range(3)]
    # closed form: each period of delay takes one period off the delay margin
    assert dm[1] == pytest.approx(dm[0] - 1, rel=1e-7) and dm[2] == pytest.approx(dm[0] - 2,
                                                                                   rel=1e-7)
    limit = dm[0] - 1.5  # delays 0 and 1 keep it, 2 does not
    design = load_design(_car(tmp_path, limit))
    one = sweep_design(design, workers=1, search_iterations=2)
    r = one.requirement("speed.implemented.delay_margin_samples")
    delays = one.values[:, one.keys.index("compute_delay_samples")]
    assert set(delays.tolist()) == {0.0, 1.0, 2.0}
    # exact: the yield is the share of samples drawn with a delay of at most one period
    assert r.fraction == np.mean(delays <= 1)
    sigma = math.sqrt(2 / 9 / one.samples)
    assert abs(r.fraction - 2 / 3) < 4 * sigma
    assert r.worst == pytest.approx(dm[2], rel=1e-8)
    assert delays[r.worst_index] == 2
    two = sweep_design(design, workers=2, search_iterations=2)
    assert json.dumps(one.to_json(), sort_keys=True) == json.dumps(two.to_json(),
                                                                   sort_keys=True)


def test_a_sampled_delay_reaches_the_batched_closed_loop(tmp_path):
    """Each sample's scenario metric equals a simulation of that robot alone with its delay
    (a fixed buffer of that length: ``delay_steps``), to the last bit."""
    design = load_design(_car(tmp_path, 0.5))
    values = draw(design.uncertainty, 4, 0, 12)
    res = Evaluator(design).evaluate(values)
    delays = values[:, design.uncertainty.keys.index("compute_delay_samples")]
    assert set(delays.tolist()) == {0.0, 1.0, 2.0}
    seen = set()
    for i, d in enumerate(delays):
        robot = sample_robot(design.robot, "ackermann", design.uncertainty, values[i])
        alone = dataclasses.replace(design, robot=robot)
        result = simulate(alone.closed_loop(delay_steps=int(d)), design.simulation.duration)
        ref = step_metrics(result, alone)
        assert res["scenario.max_overshoot_pct"][i] == ref["overshoot_pct"]
        seen.add(round(ref["overshoot_pct"], 6))
    assert len(seen) >= 3  # the delays made different responses


def test_fixed_and_parametric_delays_are_the_same_loop():
    """delay_steps 0/1 without a buffer parameter are the original loop; a parametric buffer
    set to the same delay runs the same numbers."""
    design = load_design(ROOT / "designs" / "seed" / "ackermann_speed.toml")
    for d in (0, 1, 2):
        fixed = simulate(design.closed_loop(delay_steps=d), 0.3)
        param = simulate(design.closed_loop(delay_steps=d, delay_buffer=3), 0.3)
        for name in ("v", "tau"):  # row 0 has no command yet: NaN on both sides
            assert np.array_equal(fixed[name], param[name], equal_nan=True), (d, name)
    # timing of a two-period buffer: the implemented loop with z^-2 predicts the simulator
    # (v_ref 0.2 m/s keeps the torque limit unreached; exact maps, rounding only: 1e-9)
    sim = design.simulation
    for d in (2, 3):
        result = simulate(design.closed_loop(delay_steps=d, reference=CarSpeedReference(0.2)),
                          0.5)
        assert np.nanmax(result["sat"]) == 0
        ss = ackermann_loop(design.robot.true, design.speed_pid, sim.dt, sim.integrator,
                            sim.substeps, d).implemented_ss
        ys = ss.closed_loop_response(np.array([0.2]), len(result.t))
        assert np.max(np.abs(ys[:, 0] - result["v"])) < 1e-9
        assert np.all(result["tau"][1:d + 1] == 0) and result["tau"][d + 1] != 0


def test_a_sampled_steering_lag_reaches_the_batched_closed_loop(tmp_path):
    text = (ROOT / "designs" / "robust" / "ackermann_point_robust.toml").read_text()
    text = text.replace("steering_limit_deg = 45.0", "steering_limit_deg = 45.0\n"
                        "steering_rate_limit_deg_s = 200.0")
    text = text.replace("duration = 10.0", "duration = 3.0")
    text = text[:text.index("[uncertainty]")] + (
        "[uncertainty]\nsamples = 8\n[uncertainty.loop]\n"
        "steering_time_constant = { low = 0.0, high = 0.3 }\n")
    path = tmp_path / "lag.toml"
    path.write_text(text)
    design = load_design(path)
    values = draw(design.uncertainty, 2, 0, 4)
    values[0, 0] = 0.0  # the ideal actuator at the low end
    res = Evaluator(design).evaluate(values)
    name = "scenario.final_position_error_m"
    got = set()
    for i in range(values.shape[0]):
        robot = sample_robot(design.robot, "ackermann", design.uncertainty, values[i])
        assert robot.true.steering_time_constant == values[i, 0]
        result = simulate(dataclasses.replace(design, robot=robot).closed_loop(),
                          design.simulation.duration)
        err = math.hypot(result.final("x") - 0.5, result.final("y") - 0.5)
        assert res[name][i] == pytest.approx(err, rel=1e-12, abs=1e-15)
        got.add(round(err, 9))
    assert len(got) == values.shape[0]  # the lag changed every run


def test_batched_divergence_is_the_simulators_rule(tmp_path):
    """A robot that diverges in the simulator is flagged diverged in the sweep; a healthy robot
    whose position and encoder counts grow past 1e6 (a long fast run with a fine encoder) is
    not: only speeds and controller states count, as in ``ClosedLoop.divergence_limits``."""
    text = (ROOT / "designs" / "seed" / "diffdrive_wheel_speed.toml").read_text()
    path = tmp_path / "speed.toml"
    text = text.replace('mode = "seed"', 'mode = "accurate"')  # counter encoders, RK4
    path.write_text(text + """
[uncertainty]
samples = 4
[uncertainty.robot]
mass = { low = 0.01, high = 3.0 }
encoder_ticks = { low = 1000000, high = 2000000 }
""")
    design = load_design(path)
    sim = design.simulation
    values = np.array([[0.01, 1_000_000.0], [design.robot.true.mass, 2_000_000.0]])
    for compile_ in (True, False):
        res = Evaluator(design, compile=compile_).evaluate(values)
        valid = res["scenario.steady_state_error:valid"]
        for i in range(2):
            robot = sample_robot(design.robot, "diffdrive", design.uncertainty, values[i])
            alone = simulate(dataclasses.replace(design, robot=robot).closed_loop(),
                             sim.duration)
            assert bool(valid[i]) == alone.status.ok, (compile_, i, alone.status)
        assert not valid[0] and valid[1]
        # the healthy robot's encoder counts went far beyond the 1e6 speed limit
        healthy = simulate(dataclasses.replace(design, robot=sample_robot(
            design.robot, "diffdrive", design.uncertainty, values[1])).closed_loop(),
            sim.duration)
        assert healthy.status.ok
        counts = abs(healthy.final("phi_right")) * values[1, 1] / (2 * math.pi)
        assert counts > 1e6  # the old rule (1e6 on every state) called this diverged
