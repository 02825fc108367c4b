"""The ``[control.mpc]`` section: defaults, and one-line errors naming the key (exit 2)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from conftest import ROOT

from toolbox.design import load_design
from toolbox.errors import DesignError
from toolbox.mpc import check_mpc

ACK = (ROOT / "tests" / "data" / "ackermann_mpc.toml").read_text()
DIFF = (ROOT / "tests" / "data" / "diffdrive_mpc.toml").read_text()


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "design.toml"
    path.write_text(text)
    return path


def test_shipped_section_reads_back_in_si_units(tmp_path):
    d = load_design(_write(tmp_path, ACK))
    s = d.mpc
    assert (s.horizon, s.solver, s.qp_solver, s.active) == (20, "rti", "auto", False)
    assert s.resolved_qp_solver() == "daqp"  # N = 20 <= 30
    assert s.period == pytest.approx(0.05, abs=1e-15)
    assert s.period_steps(d.simulation.dt) == 50
    assert s.limits.torque == 5.0
    # 45 deg in radians, exactly as math.radians computes it
    assert s.limits.steering == math.radians(45.0)
    assert (s.limits.speed_min, s.limits.speed_max) == (-2.0, 2.0)
    assert s.terminal.position == 10000.0


def test_a_design_without_mpc_has_none(seed_designs):
    assert all(d.mpc is None for d in seed_designs.values())


BAD = [
    (ACK, "horizon = 20", "horizon = 0", "control.mpc.horizon must be >= 1, got 0"),
    (ACK, "period = 0.05 ", "period = 0.0505 ",
     "control.mpc.period must be a whole multiple of simulation.dt = 0.001 s, got 0.0505"),
    (ACK, "position = 100.0", "position = -1.0",
     "control.mpc.weights.position must be >= 0, got -1.0"),
    (ACK, "speed_min = -2.0 ", "speed_min = 3.0 ",
     "control.mpc.limits.speed_min must be <= 0 (the robot starts at rest), got 3.0"),
    (ACK.replace("speed_min = -2.0 ", "speed_min = 0.0 "), "speed_max = 2.0", "speed_max = 0.0",
     "control.mpc.limits.speed_max must be above limits.speed_min = 0, got 0.0"),
    (ACK, 'solver = "rti"', 'solver = "fast"', "control.mpc.solver must be one of"),
    (ACK, "steering = 0.1 ", "omega = 0.1 ",
     "control.mpc.weights.omega is for the differential drive, not this robot"),
    (DIFF, "omega = 0.1 ", "steering = 0.1 ",
     "control.mpc.weights.steering is for the Ackermann car, not this robot"),
    (DIFF, "torque = 2.0 ", "torque = 2.0\nsteering_deg = 30.0 ",
     "control.mpc.limits.steering_deg is for the Ackermann car"),
    (ACK, "[control.mpc.limits]\ntorque = 5.0", "[control.mpc.limits]\ntorqe = 5.0",
     "control.mpc.limits.torque is required"),
    (ACK, "horizon = 20", "horizon = 20\nhorizn = 3", "control.mpc.horizn is not a known key"),
]


@pytest.mark.parametrize(("base", "old", "new", "message"), BAD)
def test_bad_section_is_one_line_naming_the_key(tmp_path, base, old, new, message):
    assert old in base
    path = _write(tmp_path, base.replace(old, new, 1))
    with pytest.raises(DesignError) as info:
        load_design(path)
    text = str(info.value)
    assert text.startswith(f"{path}: "), text
    assert message in text, text
    assert "\n" not in text


def test_steering_limit_beyond_the_robot_stop_contradicts(tmp_path):
    path = _write(tmp_path, ACK.replace("steering_deg = 45.0", "steering_deg = 50.0"))
    with pytest.raises(DesignError, match=r"control.mpc.limits.steering_deg must not exceed "
                       r"robot.steering_limit_deg = 45, got 50"):
        check_mpc(load_design(path))


def test_a_speed_task_cannot_be_an_mpc_target(tmp_path):
    text = ACK.split("[scenario]")[0] + '[scenario]\nkind = "speed"\nv = 1.0\n'
    with pytest.raises(DesignError, match=r"scenario.kind must be a position task .*"
                       r"got 'speed'"):
        check_mpc(load_design(_write(tmp_path, text)))


def test_cli_exit_2_with_one_line(tmp_path, capsys):
    from toolbox.cli import main

    path = _write(tmp_path, ACK.replace("horizon = 20", "horizon = 0"))
    assert main(["compare", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "control.mpc.horizon must be >= 1" in err


def test_the_design_selects_its_controller(tmp_path):
    from toolbox.mpc import uses_mpc

    assert not uses_mpc(load_design(_write(tmp_path, ACK)))  # polar, MPC for compare only
    active = ACK.replace('solver = "rti"', 'solver = "rti"\nactive = true')
    assert uses_mpc(load_design(_write(tmp_path, active)))
    start, rest = ACK.split("[control.polar]")
    no_polar = start + "[control.mpc]" + rest.split("[control.mpc]", 1)[1]
    # without [control.polar] the file must say that the MPC runs (issue 9: no silent choice)
    with pytest.raises(DesignError, match=r"control\.polar is required for scenario\.kind = "
                       r"'point': control\.mpc\.active = false keeps the MPC for"):
        load_design(_write(tmp_path, no_polar))
    active_alone = no_polar.replace('solver = "rti"', 'solver = "rti"\nactive = true')
    assert uses_mpc(load_design(_write(tmp_path, active_alone)))


def test_simulate_runs_the_selected_mpc(tmp_path):
    """``toolbox simulate`` (``run_design``) runs the MPC when the design selects it."""
    from toolbox.workflows.run import run_design

    text = ACK.replace('solver = "rti"', 'solver = "rti"\nactive = true')
    text = text.replace("duration = 10.0", "duration = 2.0")
    result = run_design(load_design(_write(tmp_path, text)))
    assert result.meta["controller"] == "mpc" and result.status.ok
    assert len(result.meta["controller_log"]) == 40  # 2 s / 0.05 s
    assert math.hypot(result.final("x") - 0.5, result.final("y") - 0.5) < 1e-2


def test_qrqp_with_state_bounds_is_refused(tmp_path):
    """qrqp broke a speed bound by 1.84 while reporting success (CasADi 3.8.2, measured)."""
    text = ACK.replace('[control.mpc]\n', '[control.mpc]\nqp_solver = "qrqp"\n', 1)
    with pytest.raises(DesignError, match=r'control\.mpc\.qp_solver "qrqp" returns steps '
                                          r'that break state bounds'):
        load_design(_write(tmp_path, text))
    unbounded = text.replace("speed_min = -2.0 ", "").replace("speed_max = 2.0", "")
    assert load_design(_write(tmp_path, unbounded)).mpc.qp_solver == "qrqp"
