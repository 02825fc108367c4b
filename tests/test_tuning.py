"""PI design on the root locus and the Bode plot: goals reached (closed forms and the margins
code as oracles), impossible goals refused, and ``--write`` keeping the file's layout."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from toolbox.analysis.tuning import (
    GoalError,
    damping_from_overshoot,
    design_bode,
    design_root_locus,
    goals_from_time,
)
from toolbox.cli import main
from toolbox.design import load_design

SEED = Path(__file__).resolve().parent.parent / "designs" / "seed"


def test_root_locus_closed_form_first_order(seed_designs):
    # oracle: s^2 + (a + b kp) s + b ki = s^2 + 2 zeta wn s + wn^2 for P = b / (s + a)
    d = seed_designs["ackermann_speed"]
    p = d.robot.true
    b, a = 1 / (p.mass * p.traction_radius), p.lin_friction / p.mass
    for zeta, wn in ((0.7, 5.0), (0.5, 12.0), (0.9, 2.0)):
        r = design_root_locus(d, "speed", zeta, wn)
        assert r.gains.kp == pytest.approx((2 * zeta * wn - a) / b, rel=1e-9)
        assert r.gains.ki == pytest.approx(wn * wn / b, rel=1e-9)
        assert r.achieved["zeta"] == pytest.approx(zeta, rel=1e-9)
        assert r.achieved["wn"] == pytest.approx(wn, rel=1e-9)


@pytest.mark.parametrize("loop", ["wheel_left", "v", "omega"])
@pytest.mark.parametrize("basis", ["continuous", "implemented"])
def test_root_locus_goal_reached_on_wheel_loops(seed_designs, loop, basis):
    # the goal pair must be among the closed-loop poles of the basis (1 % is the bound;
    # the solve is exact to ~1e-9)
    d = seed_designs["diffdrive_wheel_speed"]
    r = design_root_locus(d, loop, 0.75, 30.0, basis)
    assert r.achieved["zeta"] == pytest.approx(0.75, rel=1e-2)
    assert r.achieved["wn"] == pytest.approx(30.0, rel=1e-2)
    assert r.achieved["zeta"] == pytest.approx(0.75, rel=1e-8)


@pytest.mark.parametrize(("design", "loop", "wc", "pm"), [
    ("ackermann_speed", "speed", 10.0, 60.0), ("ackermann_speed", "speed", 3.0, 75.0),
    ("diffdrive_wheel_speed", "v", 40.0, 60.0), ("diffdrive_wheel_speed", "omega", 60.0, 55.0),
    ("diffdrive_wheel_speed", "wheel_left", 40.0, 60.0)])
@pytest.mark.parametrize("basis", ["continuous", "implemented"])
def test_bode_goal_reached(seed_designs, design, loop, wc, pm, basis):
    # oracle: margins() of the resulting loop (itself checked against python-control)
    r = design_bode(seed_designs[design], loop, wc, pm, basis)
    m = r.continuous if basis == "continuous" else r.implemented
    assert m.gain_crossover_rad_s == pytest.approx(wc, rel=1e-2)
    assert m.phase_margin_deg == pytest.approx(pm, rel=1e-2)
    assert m.phase_margin_deg == pytest.approx(pm, rel=1e-8)
    assert r.continuous.stable and r.implemented.stable


def test_implemented_design_differs_from_continuous(seed_designs):
    # designing on the implemented loop is what makes the discrete PM meet the goal: the
    # continuous design loses phase once sampled (sample-and-hold and measurement delay)
    d = seed_designs["diffdrive_wheel_speed"]
    cont = design_bode(d, "v", 40.0, 60.0, "continuous")
    impl = design_bode(d, "v", 40.0, 60.0, "implemented")
    assert cont.implemented.phase_margin_deg < 59.0
    assert impl.implemented.phase_margin_deg == pytest.approx(60.0, rel=1e-8)


def test_overshoot_and_settling_to_damping():
    # oracle: the second-order overshoot exp(-pi zeta / sqrt(1 - zeta^2)) inverts the formula
    for os_pct in (1.0, 5.0, 20.0, 60.0):
        z = damping_from_overshoot(os_pct)
        assert 100 * math.exp(-math.pi * z / math.sqrt(1 - z * z)) == pytest.approx(os_pct,
                                                                                   rel=1e-12)
    zeta, wn = goals_from_time(5.0, 1.5)
    assert 4 / (zeta * wn) == pytest.approx(1.5, rel=1e-12)


def test_impossible_goals(seed_designs):
    d = seed_designs["ackermann_speed"]
    with pytest.raises(GoalError, match=r"phase margin 95 deg .* reaches 0.45\d+ to 90.4\d+"):
        design_bode(d, "speed", 10.0, 95.0)
    with pytest.raises(GoalError, match="must be > 0"):
        design_bode(d, "speed", -1.0, 60.0)
    with pytest.raises(GoalError, match="beyond the Nyquist frequency"):
        design_bode(d, "speed", 4000.0, 60.0, "implemented")
    with pytest.raises(GoalError, match="kp, ki >= 0"):
        design_root_locus(d, "speed", 0.7, 0.01)  # slower than the plant: kp < 0
    with pytest.raises(GoalError, match="2x2"):
        design_bode(seed_designs["diffdrive_wheel_speed"], "wheels", 40.0, 60.0)


@pytest.mark.parametrize("argv", [
    ["--loop", "wheels", "--method", "bode", "--crossover", "10", "--phase-margin", "60"],
    ["--loop", "speed", "--method", "bode", "--crossover", "-3", "--phase-margin", "60"],
    ["--loop", "speed", "--method", "bode", "--crossover", "10", "--phase-margin", "95"],
    ["--loop", "speed", "--method", "rootlocus", "--zeta", "0.7"],
])
def test_design_cli_bad_input_is_one_line(capsys, argv):
    assert main(["design", str(SEED / "ackermann_speed.toml"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("toolbox design: error:") and "\n" not in err


def test_write_keeps_comments_and_layout(tmp_path, capsys):
    path = tmp_path / "wheels.toml"
    shutil.copy(SEED / "diffdrive_wheel_speed.toml", path)
    before = path.read_text().splitlines()
    plot = tmp_path / "bode.png"
    assert main(["design", str(path), "--loop", "v", "--method", "bode", "--crossover", "40",
                 "--phase-margin", "60", "--basis", "implemented", "--write",
                 "--plot", str(plot)]) == 0
    out = capsys.readouterr().out
    assert "implemented" in out and "PM 60 deg at 40 rad/s" in out
    after = path.read_text().splitlines()
    changed = [(a, b) for a, b in zip(before, after, strict=True) if a != b]
    assert len(before) == len(after) and len(changed) == 2  # the kp and ki lines only
    assert changed[0][1].startswith("kp = ") and "toolbox design --loop v" in changed[0][1]
    assert changed[1][1].startswith("ki = ")
    assert "# no torque_limit: the seed's wheel loops here are unsaturated" in after
    d = load_design(path)
    r = design_bode(load_design(SEED / "diffdrive_wheel_speed.toml"), "v", 40, 60, "implemented")
    assert d.wheel_pid.kp == pytest.approx(r.gains.kp, rel=1e-5)  # 6 significant digits
    assert plot.stat().st_size > 1000


def test_shipped_designed_variants_meet_their_goals():
    # the files in designs/designed were made by toolbox design; re-derive the goal margins
    root = SEED.parent / "designed"
    d = load_design(root / "ackermann_speed_bode.toml")
    from toolbox.analysis.loops import loop_of
    from toolbox.analysis.margins import margins

    m = margins(loop_of(d, "speed").implemented_ss)
    assert m.phase_margin_deg == pytest.approx(60.0, rel=1e-2)
    assert m.gain_crossover_rad_s == pytest.approx(10.0, rel=1e-2)
    d = load_design(root / "diffdrive_wheel_speed_bode.toml")
    m = margins(loop_of(d, "v").implemented_ss)
    assert m.phase_margin_deg == pytest.approx(60.0, rel=1e-2)
    assert m.gain_crossover_rad_s == pytest.approx(40.0, rel=1e-2)


def test_root_locus_real_pair_closed_form_first_order(seed_designs):
    # zeta > 1 places two real poles p1,2 = -wn (zeta -+ sqrt(zeta^2 - 1)); oracle for
    # P = b / (s + a): s^2 + (a + b kp) s + b ki = (s - p1)(s - p2), so kp = (2 zeta wn - a) / b
    # and ki = wn^2 / b as for the complex pair, and both poles are closed-loop poles
    d = seed_designs["ackermann_speed"]
    p = d.robot.true
    b, a = 1 / (p.mass * p.traction_radius), p.lin_friction / p.mass
    zeta, wn = 2.0, 6.0
    r = design_root_locus(d, "speed", zeta, wn)
    assert r.gains.kp == pytest.approx((2 * zeta * wn - a) / b, rel=1e-9)
    assert r.gains.ki == pytest.approx(wn * wn / b, rel=1e-9)
    poles = sorted(r.closed_loop_poles, key=lambda s: s.real)
    root = wn * math.sqrt(zeta * zeta - 1)
    assert poles[0] == pytest.approx(-zeta * wn - root, rel=1e-9)
    assert poles[1] == pytest.approx(-zeta * wn + root, rel=1e-9)
    with pytest.raises(GoalError, match="double pole"):
        design_root_locus(d, "speed", 1.0, wn)


@pytest.mark.parametrize(("design", "loop", "overshoot", "settling"), [
    ("ackermann_speed", "speed", 5.0, 0.5), ("ackermann_speed", "speed", 15.0, 0.5),
    ("diffdrive_wheel_speed", "v", 3.0, 0.3), ("diffdrive_wheel_speed", "omega", 10.0, 0.3)])
@pytest.mark.parametrize("basis", ["continuous", "implemented"])
def test_step_goals_met_on_the_predicted_step(seed_designs, design, loop, overshoot,
                                              settling, basis):
    # The second-order formulas alone miss (the PI's zero adds overshoot: 5 % asked gave 28 %
    # on a user's truck); the refined pair meets both goals on the loop's linear step, judged
    # by an independent oracle: python-control's step_info of the closed loop (its overshoot in
    # %, its 2 % settling time). Tolerances: 0.05 % points and one sample / 0.5 % of the time,
    # the resolution of the two step computations.
    import control as ct

    from toolbox.analysis.loops import loop_of
    from toolbox.analysis.tuning import design_step_goals, step_goals_met

    d = seed_designs[design]
    r = design_step_goals(d, loop, overshoot, settling, basis, on="loop")
    assert step_goals_met(r)
    lp = loop_of(d, loop, r.gains)
    sys = lp.implemented_tf() if basis == "implemented" else lp.continuous_tf()
    closed = ct.feedback(sys, 1)
    t = (np.arange(0, round(6 * settling / d.simulation.dt) + 1) * d.simulation.dt
         if basis == "implemented" else np.linspace(0, 6 * settling, 24001))
    resp = ct.step_response(closed, T=t)
    info = ct.step_info(resp.outputs, resp.time, yfinal=1.0, SettlingTimeThreshold=0.02)
    assert info["Overshoot"] <= overshoot + 0.05
    assert info["SettlingTime"] <= settling + max(d.simulation.dt, 0.005 * settling)


def test_step_goals_that_a_pi_cannot_meet_are_refused_and_nothing_is_written(tmp_path):
    # A PI at 10 Hz on this car cannot settle within half the 0.1 s period: the best pair is
    # reported with its step, exit 2, one line, and --write leaves the file as it was.
    src = SEED / "ackermann_speed.toml"
    path = tmp_path / "car.toml"
    path.write_text(src.read_text().replace("dt = 0.001", "dt = 0.1"))
    before = path.read_bytes()
    code = main(["design", str(path), "--loop", "speed", "--method", "rootlocus",
                 "--overshoot", "1", "--settling", "0.05", "--basis", "implemented", "--write"])
    assert code == 2
    assert path.read_bytes() == before
