"""One validation for every command (issue 9): each cross-key rule refuses the same file with
the same one-line message and exit 2 from simulate, check, compare, design and report; values
are checked for range before use; exit codes mean one thing; warnings and long or hostile
values never reach the terminal raw."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
from conftest import ROOT

from toolbox.cli import main
from toolbox.design import load_design
from toolbox.errors import DesignError

SEED, COMPARE = ROOT / "designs" / "seed", ROOT / "designs" / "compare"
# the MPC test bed: the MPC's limits in its own table (designs/compare now use [control.limits])
ACK_MPC = (ROOT / "tests" / "data" / "ackermann_mpc.toml").read_text()
DIFF_MPC = (COMPARE / "diffdrive_point.toml").read_text()
ACK_SPEED = (SEED / "ackermann_speed.toml").read_text()
ACK_POLAR = (SEED / "ackermann_polar.toml").read_text()
DIFF_SPEED = (SEED / "diffdrive_wheel_speed.toml").read_text()
DIFF_LINE = (SEED / "diffdrive_trajectory.toml").read_text()


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def _drop_table(text: str, header: str) -> str:
    """``text`` without the table ``[header]`` (up to the next header)."""
    start = text.index(f"[{header}]\n")
    nxt = text.find("\n[", start + 1)
    return text[:start] + (text[nxt + 1:] if nxt >= 0 else "")


# (name, design text, the message every command must give)
RULES = [
    ("mpc steering beyond the stop",
     _edit(ACK_MPC, "steering_deg = 45.0", "steering_deg = 50.0"),
     "control.mpc.limits.steering_deg must not exceed robot.steering_limit_deg = 45, got 50"),
    ("polar steering beyond the stop",
     _edit(ACK_POLAR, "steering_max_deg = 45.0", "steering_max_deg = 60.0"),
     "control.polar.steering_max_deg must not exceed robot.steering_limit_deg = 45, got 60"),
    ("scenario steering beyond the stop",
     _edit(ACK_SPEED, "steering_deg = 0.0", "steering_deg = -50.0"),
     "scenario.steering_deg must not exceed robot.steering_limit_deg = 45, got 50"),
    ("sensors in an Ackermann design",
     _edit(ACK_SPEED, "[simulation]", '[sensors]\nencoder = "ideal"\n\n[simulation]'),
     "sensors applies to the differential drive: the Ackermann car has no encoders"),
    ("wheel PIDs in an Ackermann design",
     _edit(ACK_SPEED, "[control.speed]", "[control.wheels]"),
     "control.wheels is for the differential drive; the Ackermann car uses [control.speed]"),
    ("car speed PID in a differential drive",
     _edit(DIFF_SPEED, "[control.wheels]", "[control.speed]"),
     "control.speed is for the Ackermann car; the differential drive uses [control.wheels]"),
    ("kind flipped to diffdrive",
     _edit(ACK_SPEED, 'kind = "ackermann"', 'kind = "diffdrive"'),
     "robot.traction_radius is for the Ackermann car, not for robot.kind = 'diffdrive'"),
    ("kind flipped to ackermann",
     _edit(DIFF_SPEED, 'kind = "diffdrive"', 'kind = "ackermann"'),
     "robot.body_radius is for the differential drive, not for robot.kind = 'ackermann'"),
    ("a scenario of the other robot",
     _edit(ACK_SPEED, 'kind = "speed"', 'kind = "wheel_speed"'),
     "scenario.kind 'wheel_speed' is a scenario of the differential drive; scenarios of the "
     "Ackermann car: 'speed', 'point', 'line', 'path'"),
    ("polar gain of the other robot",
     _edit(ACK_POLAR, "steering_max_deg = 45.0", "w_max = 6.0"),
     "control.polar.w_max is for the polar controller of the differential drive"),
    ("no position controller",
     _drop_table(DIFF_LINE, "control.polar"),
     "scenario.kind needs a position controller: add [control.polar] (or [control.mpc] with "
     "active = true), got 'line'"),
    ("an MPC kept for compare, no polar: nothing says what simulate runs",
     _drop_table(ACK_MPC, "control.polar"),
     "control.polar is required for scenario.kind = 'point': control.mpc.active = false keeps "
     "the MPC for `toolbox compare` only"),
    ("an MPC on a speed task",
     ACK_MPC.split("[scenario]")[0] + '[scenario]\nkind = "speed"\nv = 1.0\n',
     "scenario.kind must be a position task (point, line or path) for the polar controller in "
     "control.polar, got 'speed'"),
    ("a polar controller on a speed task",
     _edit(ACK_SPEED, "[scenario]", "[control.polar]\nkp_lin = 1.0\nv_max = 1.0\nkp_ang = 1.0"
           "\n\n[scenario]"),
     "scenario.kind must be a position task (point, line or path) for the polar controller in "
     "control.polar, got 'speed'"),
    ("a speed requirement on a position task",
     _edit(ACK_POLAR, "final_position_error_m = 0.01", "max_overshoot_pct = 5.0"),
     "requirements.scenario.max_overshoot_pct applies to speed scenarios"),
    ("odometry on the car",
     _edit(ACK_POLAR, "final_position_error_m = 0.01", "odometry_error_m = 0.01"),
     "requirements.scenario.odometry_error_m applies to the differential drive"),
    ("a loop of the other robot",
     _edit(ACK_SPEED, "[requirements.loops.speed]", "[requirements.loops.wheels]"),
     "requirements.loops.wheels is not a loop of the ackermann design"),
    ("a run whose log does not fit",
     _edit(ACK_SPEED, "duration = 5.0", "duration = 1e9"),
     "simulation.duration is 1,000,000,000,000 steps of simulation.dt = 0.001 s; at most "
     "1,000,000 steps fit"),
    ("RK4 work that does not fit",
     _edit(_edit(ACK_SPEED, "dt = 0.001", 'dt = 0.001\nintegrator = "rk4"\nsubsteps = 1000'),
           "duration = 5.0", "duration = 100.0"),
     "simulation.substeps x 100,000 steps = 100,000,000 RK4 sub-steps; at most 20,000,000"),
    ("an MPC horizon whose QPs do not fit",
     _edit(ACK_MPC, "horizon = 20", "horizon = 1000000"),
     "control.mpc.horizon must be at most 1000, got 1000000"),
    ("an MPC run that does not fit",
     _edit(_edit(ACK_MPC, "horizon = 20", "horizon = 1000\nsubsteps = 10"), "duration = 10.0",
           "duration = 100.0"),
     "control.mpc asks 2,000 samples x horizon 1000 x substeps 10 = 20,000,000 prediction "
     "steps; at most 4,000,000 fit"),
    ("explicit Euler beyond its stability limit",
     _edit(ACK_SPEED, "lin_friction = 0.8", "lin_friction = 800000.0"),
     'simulation.integrator = "seed" (explicit Euler) at dt = 0.001 s is beyond the stability '
     "limit of explicit Euler for this robot (speed time constant mass / lin_friction = "
     "1.25e-05 s: steps of at most 2.5e-05 s): use integrator = \"rk4\" with at least 29 "
     "substeps, or a simulation.dt of at most 2.5e-05 s"),
    ("RK4 beyond its stability limit",
     _edit(_edit(DIFF_SPEED, 'mode = "seed"', 'mode = "accurate"'), "ang_friction = 0.8",
           "ang_friction = 500.0"),
     "simulation.substeps = 4 makes RK4 steps of 0.00125 s (dt / substeps), beyond the "
     "stability limit of RK4 for this robot (yaw time constant Iz / ang_friction = 9e-05 s: "
     "steps of at most 0.00025 s): use at least 20 substeps"),
    ("the MPC's prediction beyond its stability limit",
     _edit(ACK_MPC, "lin_friction = 0.8", "lin_friction = 8000.0"),
     "control.mpc.substeps = 2 makes prediction steps of 0.025 s (period / substeps), beyond "
     "the stability limit of RK4 for this robot (speed time constant mass / lin_friction = "
     "0.00125 s: steps of at most 0.00347 s): use at least 15 substeps or a shorter period"),
    ("a limit-excess requirement with no limit to judge",
     _edit(ACK_POLAR, "[requirements.scenario]\n",
           "[requirements.scenario]\nlimit_excess_max_pct = 2.0\n"),
     "requirements.scenario.limit_excess_max_pct needs a limit to judge, and the polar_pid "
     "controller this design runs is bound by none (declare them in [control.limits])"),
    ("an MPC period off the grid",
     _edit(ACK_MPC, "period = 0.05 ", "period = 0.0505 "),
     "control.mpc.period must be a whole multiple of simulation.dt = 0.001 s, got 0.0505"),
]
COMMANDS = {
    "simulate": lambda p, out: ["simulate", p, "--csv", str(out / "run.csv")],
    "check": lambda p, out: ["check", p, "--json", str(out / "check.json")],
    "compare": lambda p, out: ["compare", p, "--json", str(out / "compare.json")],
    "design": lambda p, out: ["design", p, "--loop", "speed", "--method", "bode",
                              "--crossover", "10", "--phase-margin", "60", "--output",
                              str(out / "designed.toml")],
    "report": lambda p, out: ["report", p, "--out", str(out / "reports"), "--jobs", "1"],
}


def _error_line(err: str, command: str) -> str:
    lines = [ln for ln in err.splitlines() if f"toolbox {command}: error: " in ln]
    assert len(lines) == 1, err
    return lines[0].split(": error: ", 1)[1]


@pytest.mark.parametrize(("name", "text", "message"), RULES, ids=[r[0] for r in RULES])
def test_every_command_refuses_a_broken_rule_alike(tmp_path, capsys, name, text, message):
    path = tmp_path / "design.toml"
    path.write_text(text)
    with pytest.raises(DesignError) as info:
        load_design(path)
    expected = str(info.value)
    assert expected.startswith(f"{path}: ") and message in expected, expected
    for command, argv in COMMANDS.items():
        out = tmp_path / command
        out.mkdir()
        assert main(argv(str(path), out)) == 2, command
        err = capsys.readouterr().err
        assert "Traceback" not in err
        assert _error_line(err, command) == expected, (command, err)
        if command != "report":  # the report still shows the design's error page
            assert list(out.iterdir()) == [], (command, list(out.iterdir()))


def test_the_rules_are_registered_in_one_place():
    """The MPC and other sections plug their cross-key rules into the same list."""
    from toolbox.design import rules

    names = [r.__name__ for r in rules.RULES]
    assert {"steering_within_the_stop", "run_fits", "mpc_fits", "limits_bind_both_controllers",
            "limit_excess_needs_limits"} <= set(names)
    assert len(names) == len(set(names))


# ---- the run says what ran; degree keys that look like radians ---------------------------------
def test_the_summary_says_which_controller_ran(tmp_path, capsys):
    assert main(["simulate", str(SEED / "ackermann_polar.toml")]) == 0
    assert re.search(r"^  controller +polar \+ PID$", capsys.readouterr().out, re.M)
    assert main(["simulate", str(SEED / "ackermann_speed.toml")]) == 0
    assert re.search(r"^  controller +PID speed loop$", capsys.readouterr().out, re.M)
    text = _edit(_edit(ACK_MPC, 'solver = "rti"', 'solver = "rti"\nactive = true'),
                 "duration = 10.0", "duration = 0.5")
    path = tmp_path / "mpc.toml"
    path.write_text(text)
    assert main(["simulate", str(path)]) == 0
    assert re.search(r"^  controller +MPC \(rti, N = 20, T = 0.05 s\)$",
                     capsys.readouterr().out, re.M)


@pytest.mark.parametrize(("old", "new", "key"), [
    ("steering_max_deg = 45.0", "steering_max_deg = 0.4", "control.polar.steering_max_deg"),
    ("steering_limit_deg = 45.0", "steering_limit_deg = 0.785", "robot.steering_limit_deg"),
    ("[simulation]\n", "[simulation]\nstart_heading_deg = 1.5708\n",
     "simulation.start_heading_deg"),
])
def test_a_degree_key_that_looks_like_radians_warns_in_one_line(tmp_path, capsys, old, new,
                                                                  key):
    text = _edit(ACK_POLAR, old, new)
    if "steering_limit_deg" in new:  # keep the polar limit within the stop
        text = _edit(text, "steering_max_deg = 45.0", "steering_max_deg = 0.5")
    path = tmp_path / "design.toml"
    path.write_text(_edit(text, "duration = 10.0", "duration = 0.1"))
    design = load_design(path)
    assert len([w for w in design.warnings if key in w]) == 1, design.warnings
    for argv in (["simulate", str(path)], ["check", str(path)]):
        assert main(argv) in (0, 1)
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if key in ln]
        assert len(lines) == 1, err
        assert re.match(rf"toolbox \w+: warning: {re.escape(str(path))}: {re.escape(key)} = "
                        r"\S+ looks like radians \(.* rad = .* deg\); \w+ is in degrees$",
                        lines[0]), lines[0]


def test_degrees_that_are_degrees_do_not_warn():
    from toolbox.design.tomlread import radian_note

    for value, limit in ((45.0, True), (30.0, False), (2.5, False), (0.0, False), (90, False),
                         (12.0, True), (-10.0, False), (7.3, False)):
        assert radian_note("k", value, limit) is None, value
    for value, limit in ((0.4, True), (0.7854, False), (-1.5708, False), (3.14, False)):
        assert radian_note("k", value, limit) is not None, value


# ---- range and finiteness before use ----------------------------------------------------------
@pytest.mark.parametrize(("old", "new", "message"), [
    ("mass = 10.0", "mass = 1" + "0" * 400, "robot.mass must be at most 1e+12 in magnitude"),
    ("mass = 10.0", "mass = 1e308", "robot.mass must be at most 1e+12 in magnitude"),
    ("mass = 10.0", "mass = 5e-324", "robot.mass must be >= 1e-09, got 5e-324"),
    ("mass = 10.0", "mass = 1e10", "robot.mass must be <= 1e+09, got 10000000000.0"),
    ("mass = 10.0", "mass = nan", "robot.mass must be a finite number, got nan"),
    ("mass = 10.0", "mass = -inf", "robot.mass must be a finite number, got -inf"),
    ("dt = 0.001", "dt = 1e-300", "simulation.dt must be >= 1e-06"),
    ("kp = 2.0", "kp = 1e300", "control.speed.kp must be at most 1e+12 in magnitude"),
    ("target = [0.5, 0.5]", "target = [0.5, 1e300]", "scenario.target must be a point"),
    ("target = [0.5, 0.5]", "target = " + "[" * 3000 + "]" * 3000,
     "is not valid TOML here: arrays or tables nested too deeply"),
    ("[simulation]\n", "[simulation]\nsubsteps = 1000000\n",
     "simulation.substeps must be <= 1,000, got 1000000"),
])
def test_values_out_of_range_are_one_line(tmp_path, old, new, message):
    path = tmp_path / "design.toml"
    path.write_text(_edit(ACK_POLAR, old, new))
    with pytest.raises(DesignError) as info:
        load_design(path)
    text = str(info.value)
    assert message in text and "\n" not in text and len(text) < 400, text


def test_encoder_ticks_and_huge_ints_in_the_mpc_are_refused(tmp_path):
    path = tmp_path / "design.toml"
    path.write_text(_edit(DIFF_LINE, "encoder_ticks = 4096", "encoder_ticks = 10000000000"))
    with pytest.raises(DesignError, match=r"robot\.encoder_ticks must be <= 1,000,000,000"):
        load_design(path)
    path.write_text(_edit(ACK_MPC, "horizon = 20", "horizon = " + "9" * 50))
    with pytest.raises(DesignError, match=r"control\.mpc\.horizon must be <= 1,000,000,000, "
                                          r"got 9+\.\.\.9+$"):
        load_design(path)


def test_parameters_are_range_checked_for_python_users_too():
    from toolbox.errors import ParameterError
    from toolbox.model.params import AckermannParams

    with pytest.raises(ParameterError, match=r"mass must be within \[1e-09, 1e\+09\]"):
        AckermannParams(mass=1e-300, lin_friction=1.0, traction_radius=0.1, wheelbase=1.0)
    with pytest.raises(ParameterError, match="mass must be at most 1e"):
        AckermannParams(mass=10**400, lin_friction=1.0, traction_radius=0.1, wheelbase=1.0)


def test_the_simulator_refuses_a_log_that_does_not_fit():
    from toolbox.errors import SimulationError
    from toolbox.sim.simulator import simulate

    loop = load_design(SEED / "ackermann_speed.toml").closed_loop()
    with pytest.raises(SimulationError, match=r"at most 50,000,000 fit"):
        simulate(loop, 1e7)


# ---- messages: long values cut, control characters escaped, real causes --------------------------
def test_long_values_and_control_characters_never_reach_the_terminal(tmp_path, capsys):
    path = tmp_path / "design.toml"
    path.write_text(_edit(ACK_SPEED, 'mode = "seed"', 'mode = "' + "x" * 200_000 + '"'))
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and len(err) < 400 and "(200000 characters)" in err
    path.write_text(_edit(ACK_SPEED, "ki = 2.0", 'ki = 2.0\n"k\\u001b[2Jey" = 1'))
    assert main(["simulate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "\x1b" not in err and 'control.speed."k\\x1b[2Jey" is not a known key' in err
    path.write_text(_edit(ACK_SPEED, 'name = "ackermann_speed"', 'name = "a\\u0007b"'))
    assert main(["simulate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "\x07" not in err and "name must be printable text" in err


def test_a_deleted_key_is_not_called_a_misspelling_of_another_known_key(tmp_path):
    path = tmp_path / "design.toml"
    path.write_text(_edit(DIFF_SPEED, "encoder_ticks = 4096", ""))
    with pytest.raises(DesignError) as info:
        load_design(path)
    assert str(info.value).endswith("robot.encoder_ticks is required")
    path.write_text(_edit(ACK_POLAR, "kp_lin = 1.0\n", ""))
    with pytest.raises(DesignError) as info:
        load_design(path)
    assert str(info.value).endswith("control.polar.kp_lin is required")


# ---- exit codes --------------------------------------------------------------------------------
def test_exit_codes_of_check_mean_one_thing(tmp_path, capsys, monkeypatch):
    assert main(["check", str(SEED / "ackermann_speed.toml")]) == 0
    path = tmp_path / "failing.toml"
    path.write_text(_edit(ACK_SPEED, "max_overshoot_pct = 10.0", "max_overshoot_pct = 1.0"))
    assert main(["check", str(path)]) == 1
    capsys.readouterr()
    # a numerical failure inside the analysis of a valid design: the toolbox's own error
    import numpy as np

    import toolbox.workflows.check as check

    def singular(*args, **kwargs):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(check, "check_design", singular)
    assert main(["check", str(SEED / "ackermann_speed.toml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the loop analysis failed numerically (LinAlgError: " \
        "Singular matrix); the loops of this design are numerically degenerate" in err


def test_an_internal_error_is_exit_3_with_the_traceback_saved(tmp_path, capsys, monkeypatch):
    import toolbox.workflows.run

    monkeypatch.setenv("WMR_TOOLBOX_CACHE", str(tmp_path / "cache"))

    def bug(*args, **kwargs):
        return {}["no such key"]

    monkeypatch.setattr(toolbox.workflows.run, "run_design", bug)
    csv = tmp_path / "run.csv"
    assert main(["simulate", str(SEED / "ackermann_speed.toml"), "--csv", str(csv)]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    m = re.match(r"toolbox simulate: internal error: KeyError: 'no such key' \(a bug in the "
                 r"toolbox, not in your input; the traceback is in (\S+)\)$", err.strip())
    assert m, err
    saved = Path(m.group(1))
    assert saved.parent == tmp_path / "cache" / "crashes"
    assert "Traceback" in saved.read_text() and "no such key" in saved.read_text()
    assert not csv.exists()


def test_numerical_warnings_are_one_note_not_raw(capsys, monkeypatch):
    import warnings

    import toolbox.workflows.run

    real = toolbox.workflows.run.run_design

    def noisy(design, **kwargs):
        warnings.warn("overflow encountered in matmul", RuntimeWarning, stacklevel=1)
        return real(design, **kwargs)

    monkeypatch.setattr(toolbox.workflows.run, "run_design", noisy)
    assert main(["simulate", str(SEED / "ackermann_speed.toml")]) == 0
    err = capsys.readouterr().err
    assert err.strip() == ("toolbox simulate: note: 1 warning(s) of the numerical libraries "
                           "hidden (first: RuntimeWarning: overflow encountered in matmul); "
                           "WMR_TOOLBOX_DEBUG=1 shows them")


def test_report_exit_codes_and_no_errored_stage_shown_as_pass(tmp_path, capsys, monkeypatch):
    out = tmp_path / "reports"
    failing = tmp_path / "failing.toml"
    failing.write_text(_edit(ACK_SPEED, "max_overshoot_pct = 10.0", "max_overshoot_pct = 1.0")
                       .replace("duration = 5.0", "duration = 3.0"))
    assert main(["report", str(failing), "--out", str(out), "--jobs", "1"]) == 1
    capsys.readouterr()
    # an internal error in a stage: exit 3, the design is an error (not a pass), and one line
    # says where the traceback is
    import toolbox.workflows.compare

    def bug(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(toolbox.workflows.compare, "compare_design", bug)
    design = tmp_path / "with_mpc.toml"
    design.write_text(_edit(ACK_MPC, "duration = 10.0", "duration = 1.0")
                      .replace("final_position_error_m = 0.01", "final_position_error_m = 10"))
    assert main(["report", str(design), "--out", str(out), "--jobs", "1"]) == 3
    err = capsys.readouterr().err
    assert ": error" in err or "internal error" in err
    line = [ln for ln in err.splitlines() if "internal error" in ln]
    assert len(line) == 1 and "compare: RuntimeError: boom" in line[0], err
    assert "results.json" in line[0]
    import json

    results = json.loads(next(out.glob("*with_mpc*/results.json")).read_text())
    assert results["status"] == "error" and results["failures"]["compare"]["detail"]


# ---- outputs: all or nothing, checked before any work ---------------------------------------
def test_an_unwritable_output_writes_nothing(tmp_path, capsys, monkeypatch):
    design = str(SEED / "ackermann_speed.toml")
    blocker = tmp_path / "ro"
    blocker.write_text("a file where a folder is expected")
    ok = tmp_path / "ok.csv"
    assert main(["simulate", design, "--csv", str(ok), "--plot", str(blocker / "p.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--plot" in err and "is not a folder" in err
    assert not ok.exists()
    folder = tmp_path / "a_folder.csv"
    folder.mkdir()
    assert main(["simulate", design, "--csv", str(folder)]) == 2
    assert "is a folder; give a file name" in capsys.readouterr().err
    # a read-only folder (permission bits do not stop root: refuse the probe instead)
    ro = tmp_path / "readonly"
    ro.mkdir()
    import tempfile

    real = tempfile.mkstemp

    def mkstemp(*args, dir=None, **kwargs):
        if dir is not None and Path(dir) == ro:
            raise PermissionError(13, "Permission denied")
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    for argv in (["simulate", design, "--csv", str(ok), "--plot", str(ro / "p.png")],
                 ["check", design, "--json", str(ok.with_suffix(".json")), "--junit",
                  str(ro / "j.xml")],
                 ["compare", str(COMPARE / "ackermann_polar.toml"), "--json",
                  str(ro / "c.json")],
                 ["design", design, "--loop", "speed", "--method", "bode", "--crossover", "10",
                  "--phase-margin", "60", "--output", str(ro / "d.toml")]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "cannot write in the folder" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_folder.csv", "readonly", "ro"]
    assert list(ro.iterdir()) == []


def test_the_same_path_twice_is_refused(tmp_path, capsys):
    out = tmp_path / "x.json"
    assert main(["check", str(SEED / "ackermann_speed.toml"), "--json", str(out), "--junit",
                 str(out)]) == 2
    assert "--json " + str(out) + ": is also the path of --junit; give two files" in \
        capsys.readouterr().err
    assert not out.exists()


def test_outputs_follow_the_umask_and_write_keeps_the_mode(tmp_path, capsys):
    import os
    import shutil

    old = os.umask(0o022)
    try:
        design = SEED / "ackermann_speed.toml"
        outs = {"csv": tmp_path / "run.csv", "plot": tmp_path / "run.png",
                "json": tmp_path / "check.json", "junit": tmp_path / "check.xml"}
        assert main(["simulate", str(design), "--csv", str(outs["csv"]), "--plot",
                     str(outs["plot"])]) == 0
        assert main(["check", str(design), "--json", str(outs["json"]), "--junit",
                     str(outs["junit"])]) == 0
        copy = tmp_path / "copy.toml"
        shutil.copy(design, copy)
        copy.chmod(0o640)
        assert main(["design", str(copy), "--loop", "speed", "--method", "bode",
                     "--crossover", "10", "--phase-margin", "60", "--write", "--output",
                     str(tmp_path / "new.toml"), "--plot", str(tmp_path / "bode.png")]) == 0
        outs |= {"output": tmp_path / "new.toml", "bode": tmp_path / "bode.png"}
        bad = tmp_path / "bad.toml"  # a report of a design that does not load: quick
        bad.write_text("[robot\n")
        assert main(["report", str(bad), "--out", str(tmp_path / "reports")]) == 2
        reports = [p for p in (tmp_path / "reports").rglob("*") if p.is_file()]
        assert {p.name for p in reports} >= {"index.html", "report.html", "results.json"}
        for path in [*outs.values(), *reports]:
            assert path.stat().st_mode & 0o777 == 0o644, path
        assert copy.stat().st_mode & 0o777 == 0o640  # --write kept the file's mode
        os.umask(0o077)
        outs["csv"].unlink()
        assert main(["simulate", str(design), "--csv", str(outs["csv"])]) == 0
        assert outs["csv"].stat().st_mode & 0o777 == 0o600
    finally:
        os.umask(old)
    capsys.readouterr()


# ---- temporary files of an interrupted write ----------------------------------------------------
def test_stale_temporary_files_are_removed_by_the_next_write_but_live_ones_kept(tmp_path):
    import fcntl
    import os

    from toolbox.outputs import atomic_write_text

    target = tmp_path / "out.csv"
    stale = tmp_path / ".out.csv.k2j4h5g6.csv"
    stale.write_text("half a run")
    live = tmp_path / ".out.csv.abcdefgh.csv"
    live.write_text("a run being written")
    other = tmp_path / ".notes.txt"
    other.write_text("not ours")
    fd = os.open(live, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        atomic_write_text(target, "t\n0\n")
    finally:
        os.close(fd)
    assert target.read_text() == "t\n0\n"
    assert not stale.exists() and live.exists() and other.exists()


def test_a_report_run_removes_what_a_killed_run_left(tmp_path, capsys):
    out = tmp_path / "reports"
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot\n")
    assert main(["report", str(bad), "--out", str(out)]) == 2
    folder = next(p for p in out.iterdir() if p.is_dir() and not p.name.startswith("."))
    left = [folder / ".results.json.a1b2c3d4.json", out / ".figures" / ".x.png.zzzzzzzz.png"]
    for path in left:
        path.parent.mkdir(exist_ok=True)
        path.write_text("{")
    assert main(["report", str(bad), "--out", str(out)]) == 2
    assert not any(p.exists() for p in left)
    capsys.readouterr()


def test_broken_pipe_ends_quietly(tmp_path):
    import subprocess
    import sys

    for argv in (["simulate", str(SEED / "ackermann_speed.toml")], ["check", str(SEED)]):
        proc = subprocess.Popen([sys.executable, "-m", "toolbox", *argv],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        proc.stdout.close()  # the reader went away before the first line, as `| head -0`
        err = proc.stderr.read().decode()
        assert proc.wait(timeout=120) == 141, err
        assert "Traceback" not in err and "BrokenPipe" not in err, err


def test_report_workers_stop_with_their_parent(tmp_path):
    """kill -9 of `toolbox report` takes its worker processes with it at once."""
    import sys

    code = ("import sys; from toolbox.report.build import build_reports; "
            "build_reports(sys.argv[1:3], sys.argv[3], jobs=2)")
    out = tmp_path / "reports"
    _kill_and_expect_no_worker([sys.executable, "-c", code,
                                str(SEED / "diffdrive_trajectory.toml"),
                                str(SEED / "diffdrive_wheel_speed.toml"), str(out)], within=3.0)


def _kill_and_expect_no_worker(command: list[str], within: float) -> None:
    """Start ``command``, wait for two worker processes, SIGKILL it a second later: no worker
    may be alive ``within`` seconds after."""
    import os
    import signal
    import subprocess
    import time

    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    children: list[int] = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(children) < 2:
        time.sleep(0.2)
        children = _workers_of(proc.pid)
    assert len(children) >= 2, "the workers did not start"
    time.sleep(1.0)  # the workers are importing or running
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    end = time.monotonic() + within
    while time.monotonic() < end and any(_alive(c) for c in children):
        time.sleep(0.05)
    assert not any(_alive(c) for c in children), "workers outlived their parent"


def _workers_of(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    # the multiprocessing resource tracker is a child too; the workers run spawn_main
    return [c for c in out if "spawn_main" in _cmdline(c)]


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_documented_exit_codes_agree_with_the_code():
    from toolbox.errors import ExitCode

    readme = (ROOT / "README.md").read_text()
    docs = (ROOT / "docs" / "design-files.md").read_text()
    for code in (ExitCode.OK, ExitCode.FAILED, ExitCode.BAD_INPUT, ExitCode.INTERNAL):
        assert f"| {int(code)} |" in readme and f"| {int(code)} |" in docs, code
    assert math.isfinite(float(ExitCode.PIPE_CLOSED))


def test_streams_and_links_are_written_through_never_replaced(tmp_path, capsys):
    import os

    design = str(SEED / "ackermann_speed.toml")
    assert main(["simulate", design, "--csv", os.devnull]) == 0
    assert Path(os.devnull).is_char_device()  # written to, not replaced by a file
    target = tmp_path / "runs" / "run42.json"
    target.parent.mkdir()
    link = tmp_path / "latest.json"
    link.symlink_to(target)
    assert main(["check", design, "--json", str(link)]) == 0
    assert link.is_symlink() and target.is_file() and target.read_text().startswith("{")
    fifo = tmp_path / "design.toml"
    os.mkfifo(fifo)
    assert main(["simulate", str(fifo)]) == 2  # a FIFO would be read for ever
    assert "is not a regular file" in capsys.readouterr().err


def test_keys_that_are_not_bare_are_quoted_in_messages(tmp_path):
    path = tmp_path / "design.toml"
    for line, key in (('"" = 1', '""'), ('"two words" = 1', '"two words"')):
        path.write_text(f"{line}\n{ACK_SPEED}")
        with pytest.raises(DesignError) as info:
            load_design(path)
        assert str(info.value).startswith(f"{path}: {key} is not a known key;"), info.value
        assert info.value.key == key


def test_sweep_workers_stop_with_their_parent():
    """kill -9 of `toolbox sweep` takes its worker processes with it within a second (they
    lived on for minutes before)."""
    import sys

    design = ROOT / "designs" / "robust" / "diffdrive_line_robust.toml"
    _kill_and_expect_no_worker([sys.executable, "-m", "toolbox", "sweep", str(design),
                                "--samples", "200000", "--workers", "2", "--quiet"], within=1.0)
