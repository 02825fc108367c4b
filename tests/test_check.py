"""``toolbox check``: exit codes, the table, JUnit and JSON, and a perturbation that is caught."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest

from toolbox.cli import main
from toolbox.design import load_design
from toolbox.workflows.check import check_design

ROOT = Path(__file__).resolve().parent.parent
SEED = ROOT / "designs" / "seed"


def _copy(tmp_path, name, replace=(), append=""):
    text = (SEED / f"{name}.toml").read_text()
    for old, new in replace:
        assert old in text
        text = text.replace(old, new, 1)
    path = tmp_path / f"{name}.toml"
    path.write_text(text + append)
    return path


def test_shipped_designs_pass(tmp_path, capsys):
    junit, js = tmp_path / "c.xml", tmp_path / "c.json"
    assert main(["check", str(ROOT / "designs"), "--junit", str(junit), "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert "0 failed" in out
    doc = json.loads(js.read_text())
    assert doc["passed"] is True
    names = {d["name"] for d in doc["designs"]}
    assert {"ackermann_speed", "diffdrive_wheel_speed"} <= names
    for d in doc["designs"]:
        for loop in d["loops"].values():
            for basis in ("continuous", "implemented"):
                keys = set(loop[basis])
                assert {"gain_margin_db", "phase_margin_deg", "gain_crossover_rad_s",
                        "phase_crossover_rad_s", "delay_margin_s", "modulus_margin",
                        "disk_margin", "infinite"} <= keys
            assert loop["selfcheck_ok"] is True
        for r in d["requirements"]:
            assert {"name", "value", "limit", "passed"} <= set(r)
        if "wheels" in d["loops"]:  # the 2x2 loop: multivariable and loop-at-a-time disk margins
            wheels = d["loops"]["wheels"]
            lat = wheels["loop_at_a_time_disk_margin"]["implemented"]
            assert wheels["implemented"]["disk_margin"] <= lat
    suites = ET.parse(junit).getroot()
    assert sum(int(s.get("tests")) for s in suites) == sum(len(d["requirements"])
                                                           for d in doc["designs"])


def test_infinite_margin_is_null_with_a_flag(seed_designs):
    doc = check_design(seed_designs["ackermann_speed"]).to_json()
    cont = doc["loops"]["speed"]["continuous"]
    assert cont["gain_margin_db"] is None and "gain_margin_db" in cont["infinite"]
    assert cont["phase_crossover_rad_s"] is None  # missing, not infinite
    assert "phase_crossover_rad_s" not in cont["infinite"]
    req = {r["name"]: r for r in doc["requirements"]}
    gm = req["speed.continuous.gain_margin_db"]
    assert gm["value"] is None and gm["value_infinite"] and gm["passed"]
    json.dumps(doc, allow_nan=False)  # no NaN or Infinity anywhere


def test_perturbed_gains_break_a_margin_and_check_catches_it(tmp_path, capsys):
    # raise kp of the wheel PIDs until the implemented gain margin requirement (>= 10 dB) breaks;
    # the loop stays stable (GM falls from 13.2 dB at kp = 1) so the margin, not stability, fails
    for kp in (1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6):
        path = _copy(tmp_path, "diffdrive_wheel_speed", [("kp = 1.0", f"kp = {kp}")])
        junit = tmp_path / "r.xml"
        code = main(["check", str(path), "--junit", str(junit)])
        out = capsys.readouterr().out
        if code == 1:
            break
        assert code == 0
    assert code == 1 and kp > 1.0
    design = load_design(path)
    failed = [r for r in check_design(design).requirements if not r.passed]
    # only margin requirements of the wheel loops fail (gain margin first, the disk margin with it)
    assert failed and {r.name for r in failed} <= {"wheels.implemented.gain_margin_db",
                                                   "wheels.implemented.disk_margin"}
    gm = next(r for r in failed if r.name == "wheels.implemented.gain_margin_db")
    assert gm.value < gm.limit == 10.0
    row = next(line for line in out.splitlines() if "wheels.implemented.gain_margin_db" in line)
    assert f"{gm.value:.4g}" in row and "10" in row and row.rstrip().endswith("NO")
    cases = ET.parse(junit).getroot().iter("testcase")
    failures = {c.get("name"): c.find("failure") for c in cases}
    msg = failures["wheels.implemented.gain_margin_db"].get("message")
    assert f"{gm.value:.4g}" in msg and ">= 10 dB" in msg
    assert failures["wheels.implemented.stable"] is None


def test_unstable_design_fails_with_its_poles(tmp_path, capsys):
    # kp = 40 on the wheels: the implemented loop is unstable (GM was 4.6 at kp = 1)
    path = _copy(tmp_path, "diffdrive_wheel_speed", [("kp = 1.0", "kp = 40.0")])
    js = tmp_path / "u.json"
    assert main(["check", str(path), "--json", str(js)]) == 1
    out = capsys.readouterr().out
    assert re.search(r"wheel_left.implemented.stable .* NO", out)
    assert "unstable poles" in out
    # the continuous 2x2 loop is stable with disk margin 2: its pole check must agree (it read
    # UNSTABLE when it tried gains of 2e8, where eigenvalues lose the sign's digits)
    assert re.search(r"wheels.selfcheck +0 <= +0 +disagreements yes", out), out
    doc = json.loads(js.read_text())["designs"][0]
    poles = doc["loops"]["wheel_left"]["implemented"]["unstable_poles"]
    assert poles and all(math.hypot(*p) >= 1 for p in poles)
    # no margin of the unstable loop anywhere: the loop lines, the common margins, the JSON
    shown = ", ".join(f"{complex(*p):.6g}" for p in poles)
    assert f"loop wheel_left  implemented UNSTABLE, poles {shown}" in out
    assert "loop wheels      implemented common (both wheels together): UNSTABLE, no margins" \
        in out
    common = doc["loops"]["wheels"]["common"]["implemented"]
    assert common["infinite"] == [] and all(v is None for k, v in common.items()
                                            if k != "infinite")
    wheels = doc["loops"]["wheels"]
    assert all(v is None for k, v in wheels["implemented"].items()
               if k.endswith(("_db", "_deg", "_s", "_samples", "_margin"))
               and not k.endswith("_rad_s"))  # a crossover frequency is not a margin
    assert wheels["loop_at_a_time_disk_margin"]["implemented"] is None
    assert wheels["loop_at_a_time_disk_margin"]["continuous"] == 2.0  # stable: its value


@pytest.mark.parametrize(("append", "message"), [
    ("\n[requirements.loops.wheel_middle]\nphase_margin_deg = 40.0\n",
     "requirements.loops.wheel_middle is not a loop of the diffdrive design"),
    ("\n[requirements.loops.omega]\nphase_margin_deg = 200.0\n",
     "requirements.loops.omega.phase_margin_deg must be <= 180"),
    ("\n[requirements.loops.omega]\ndelay_margin_s = -0.01\n",
     "requirements.loops.omega.delay_margin_s must be >= 0"),
    ("\n[requirements.loops.omega]\ndisk_margin = 3.0\n",
     "requirements.loops.omega.disk_margin must be <= 2"),
])
def test_bad_requirements_are_one_line_errors(tmp_path, capsys, append, message):
    text = (SEED / "diffdrive_trajectory.toml").read_text()
    text = text[: text.index("# Requirements checked")]  # keep the scenario, drop the section
    path = tmp_path / "bad.toml"
    path.write_text(text + append)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


def test_requirement_that_does_not_apply_is_bad_input(tmp_path, capsys):
    path = _copy(tmp_path, "diffdrive_trajectory", [("final_position_error_m = 0.05",
                                                     "max_overshoot_pct = 5.0")])
    assert main(["check", str(path)]) == 2
    assert "applies to speed scenarios" in capsys.readouterr().err


def test_missing_path_is_bad_input(tmp_path, capsys):
    assert main(["check", str(tmp_path / "nothing_here")]) == 2
    assert "no such file or folder" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["check", str(empty)]) == 2


def test_folder_is_searched(tmp_path, capsys):
    sub = tmp_path / "a" / "b"
    sub.mkdir(parents=True)
    shutil.copy(SEED / "ackermann_speed.toml", sub / "x.toml")
    assert main(["check", str(tmp_path)]) == 0
    assert "ackermann_speed" in capsys.readouterr().out


def test_scenario_requirement_failure_is_caught(tmp_path, capsys):
    # the seed run overshoots 6.3 % (see the design's comments): a 5 % limit must fail
    path = _copy(tmp_path, "ackermann_speed", [("max_overshoot_pct = 10.0",
                                                "max_overshoot_pct = 5.0")])
    junit = tmp_path / "s.xml"
    assert main(["check", str(path), "--junit", str(junit)]) == 1
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if "scenario.max_overshoot_pct" in line)
    assert "6.336" in row and row.rstrip().endswith("NO")
    msg = next(c.find("failure").get("message") for c in ET.parse(junit).getroot().iter(
        "testcase") if c.find("failure") is not None)
    assert "scenario.max_overshoot_pct = 6.336 %, required <= 5 %" in msg


def test_a_failing_value_never_prints_equal_to_its_limit():
    """19.9994 dB against a 20 dB minimum must not read '20 >= 20 NO'."""
    from toolbox.analysis.verdicts import format_pair

    assert format_pair(19.999435412938922, 20.0) == ("19.999", "20")
    assert format_pair(84.269, 60.0) == ("84.27", "60")
    assert format_pair(20.0, 20.0) == ("20", "20")


def test_pole_damping_closed_forms():
    """s = -zeta wn +- j wn sqrt(1 - zeta^2); z = exp(s dT) maps back through ln(z) / dT."""
    import numpy as np

    from toolbox.analysis.verdicts import pole_damping

    zeta, wn, dt = 0.6, 7.0, 0.01
    s = -zeta * wn + 1j * wn * np.sqrt(1 - zeta**2)
    z_c, w_c = pole_damping(np.array([s, s.conjugate(), -3.0]))
    np.testing.assert_allclose(z_c, [0.6, 0.6, 1.0], rtol=1e-12)
    np.testing.assert_allclose(w_c, [7.0, 7.0, 3.0], rtol=1e-12)
    z_d, w_d = pole_damping(np.exp(np.array([s, -3.0]) * dt), dt)
    np.testing.assert_allclose(z_d, [0.6, 1.0], rtol=1e-12)
    np.testing.assert_allclose(w_d, [7.0, 3.0], rtol=1e-12)
    z0, w0 = pole_damping(np.array([0.0, 1.0]), dt)  # z = 0: a pure delay; z = 1: integrator
    assert (z0[0], w0[0]) == (1.0, np.inf) and (z0[1], w0[1]) == (0.0, 0.0)


def test_pole_goal_requirement_fails_with_the_least_damped_pole(tmp_path, capsys):
    from toolbox.cli import main

    src = (ROOT / "designs/designed/ackermann_speed_rootlocus.toml").read_text()
    path = tmp_path / "strict.toml"
    path.write_text(src.replace("damping_min = 0.65", "damping_min = 0.95"))
    assert main(["check", str(path)]) == 1
    out = capsys.readouterr().out
    assert "speed.continuous.damping_min" in out and "0.6901 >=      0.95" in out
    assert "least damped pole -2.66668+2.7965j" in out


def test_designs_that_differ_only_in_compute_delay_do_not_share_an_analysis(seed_designs):
    """The loop analysis is cached on the numbers that define the loops: the compute delay is
    one of them (it moved the implemented phase margin of the seed car; the oracle is the
    delayed design analysed alone, the cache emptied first)."""
    import dataclasses

    import toolbox.analysis.loop_analysis as check_module

    plain = seed_designs["ackermann_speed"]
    delayed = dataclasses.replace(plain, compute_delay="period")
    assert delayed.delay_steps == 1
    check_design(plain)  # fills the cache
    shared = check_design(delayed).loops["speed"].implemented.phase_margin_deg
    check_module._ANALYSED.store.clear()
    alone = check_design(delayed).loops["speed"].implemented.phase_margin_deg
    assert shared == alone
    assert alone < check_design(plain).loops["speed"].implemented.phase_margin_deg


def test_multivariable_disk_pole_check_still_catches_a_wrong_margin(seed_designs):
    """Clamping the corner gains to 1e-3..1e3 must not blind the check: a margin claimed
    above the true one puts a corner outside the stable region."""
    from toolbox.analysis.loops import design_loops
    from toolbox.analysis.margins import mimo_disk_margin
    from toolbox.analysis.mimo_selfcheck import mimo_check as _mimo_check

    ss = design_loops(seed_designs["diffdrive_wheel_speed"])["wheels"].implemented_ss
    alpha, _ = mimo_disk_margin(ss)
    ok = {i.name: i.ok for i in _mimo_check(ss, alpha).items}
    assert ok["multivariable disk margin (poles)"]
    wrong = min(1.999, alpha * 1.6)
    bad = {i.name: i.ok for i in _mimo_check(ss, wrong).items}
    assert not bad["multivariable disk margin (poles)"]
