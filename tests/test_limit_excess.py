"""``requirements.scenario.limit_excess_max_pct`` (issue 11: declared limits must hold on the
plant within 2 %): the worst excess against one recomputed by hand from the run's log and
against ``toolbox.compare``'s own named violations, the verdict both ways, the tables,
JSON and JUnit, the warning of ``check``, the loader's refusal, and the sweep."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from toolbox.analysis.limit_excess import DeclaredLimit, excess_pct, worst_excess
from toolbox.cli import main
from toolbox.design import load_design
from toolbox.errors import DesignError
from toolbox.workflows.check import check_design
from toolbox.workflows.run import run_design

ROOT = Path(__file__).resolve().parent.parent
NAME = "scenario.limit_excess_max_pct"


def polar_design(tmp_path: Path, requirement: str = "", extra: str = "",
                 limits: bool = True) -> Path:
    """The shipped differential drive to (1.5, 1.5) without its MPC, 3 s: polar+PID capped
    at 1 m/s whose PID overshoots that cap by a few per cent at the start."""
    text = (ROOT / "designs" / "compare" / "diffdrive_point.toml").read_text()
    text = text[:text.index("[control.mpc]")] + text[text.index("[scenario]"):]
    text = text.replace("duration = 10.0", "duration = 3.0")
    if not limits:
        start = text.index("[control.limits]")
        text = text[:start] + text[text.index("[control.wheels]"):]
        text = text.replace("kp_ang = 8.0      # 1/s", "kp_ang = 8.0\nv_max = 1.0\nw_max = 6.0")
        text = text.replace("ki = 5.0", "ki = 5.0\ntorque_limit = 2.0")
    text = text.replace("odometry_error_m = 0.05", "odometry_error_m = 0.05\n" + requirement)
    path = tmp_path / "limits.toml"
    path.write_text(text + extra)
    return path


def hand_excess_pct(result) -> dict[str, float]:
    """The excess of each declared limit of ``polar_design`` in % of the limit, from the log
    (rows 1..N: row 0 is the robot at rest, its commands NaN)."""
    v, w = result["v"][1:], result["omega"][1:]
    tau = np.maximum(np.abs(result["tau_left"][1:]), np.abs(result["tau_right"][1:]))
    return {"speed_max": 100 * max(0.0, v.max() - 1.0) / 1.0,
            "speed_min": 100 * max(0.0, -1.0 - v.min()) / 1.0,
            "omega": 100 * max(0.0, np.abs(w).max() - 6.0) / 6.0,
            "torque": 100 * max(0.0, tau.max() - 2.0) / 2.0}


@pytest.mark.parametrize(("limit", "passes"), [(2.0, False), (10.0, True)])
def test_the_requirement_is_the_worst_excess_recomputed_by_hand(tmp_path, limit, passes):
    design = load_design(polar_design(tmp_path, f"limit_excess_max_pct = {limit}"))
    result = run_design(design)
    check = check_design(design, result)
    row = {r.name: r for r in check.requirements}[NAME]
    hand = hand_excess_pct(result)
    worst = max(hand, key=hand.get)
    assert worst == "speed_max" and 2.0 < hand[worst] < 10.0  # the test's premise
    # the same arithmetic on the same log: equal to rounding
    assert row.value == pytest.approx(hand[worst], rel=1e-12)
    assert row.passed is passes
    assert row.unit == "%"
    assert row.info["worst_limit"]["limit"] == "speed_max"
    assert row.info["worst_limit"]["signal"] == "v"
    assert row.info["worst_limit"]["unit"] == "m/s"
    step = int(np.argmax(result["v"][1:]))
    assert row.info["worst_limit"]["time_s"] == pytest.approx(result.t[1 + step])
    assert "speed_max" in row.detail and "m/s" in row.detail


def test_table_json_and_junit_name_the_limit(tmp_path, capsys):
    path = polar_design(tmp_path, "limit_excess_max_pct = 2.0")
    junit, js = tmp_path / "c.xml", tmp_path / "c.json"
    assert main(["check", str(path), "--junit", str(junit), "--json", str(js)]) == 1
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if NAME in x)
    assert line.split()[-1] == "NO"
    assert "speed_max 1 m/s: v reached" in out
    doc = json.loads(js.read_text())
    req = {r["name"]: r for r in doc["designs"][0]["requirements"]}[NAME]
    assert req["info"]["worst_limit"]["limit"] == "speed_max" and req["passed"] is False
    case = next(c for c in ET.parse(junit).getroot().iter("testcase") if c.get("name") == NAME)
    assert "speed_max" in case.find("failure").get("message")
    # passing: the row still says which limit came nearest, in the table and the JUnit
    path = polar_design(tmp_path, "limit_excess_max_pct = 10.0")
    assert main(["check", str(path), "--junit", str(junit)]) == 0
    out = capsys.readouterr().out
    assert "speed_max 1 m/s: v reached" in out
    case = next(c for c in ET.parse(junit).getroot().iter("testcase") if c.get("name") == NAME)
    assert case.find("failure") is None and "speed_max" in case.find("system-out").text


def test_check_warns_once_when_no_requirement_asks(tmp_path, capsys):
    """Without the requirement, a limit broken by more than 2 % is one warning line (the
    exit status stays that of the requirements); with it, the limit part is not repeated."""
    assert main(["check", str(polar_design(tmp_path)), "--quiet"]) == 0
    err = capsys.readouterr().err.splitlines()
    lines = [x for x in err if "warning" in x and "declared limit" in x]
    assert len(lines) == 1 and "speed_max" in lines[0] and "m/s" in lines[0]
    main(["check", str(polar_design(tmp_path, "limit_excess_max_pct = 10.0")), "--quiet"])
    assert "declared limit" not in capsys.readouterr().err


def test_the_key_needs_a_declared_limit(tmp_path):
    """Polar+PID capped in its own tables only: no [control.limits], nothing declared for
    the requirement to judge: a one-line error naming the file and the key."""
    path = polar_design(tmp_path, "limit_excess_max_pct = 2.0", limits=False)
    with pytest.raises(DesignError, match=r"limits\.toml.*requirements\.scenario\."
                                          r"limit_excess_max_pct.*declare them"):
        load_design(path)
    load_design(polar_design(tmp_path, limits=False))  # the same design loads without it


def test_excess_of_synthetic_signals_against_closed_forms():
    """Two runs of 4 steps: a rate limit on a command held over a 0.05 s period, and a
    speed_min of 0 (no percentage of zero: 0 % when held, inf when broken)."""
    rate = DeclaredLimit("steering_rate", 2.0, ("steering",), "rate", "rad/s", 0.05)
    floor = DeclaredLimit("speed_min", 0.0, ("v",), "lower", "m/s")
    series = {"steering": np.array([[0.0, 0.05, 0.05, 0.2], [0.0, 0.1, 0.1, 0.1]]),
              "v": np.array([[0.1, 0.2, 0.3, 0.3], [0.1, -0.01, 0.2, 0.3]])}
    pct, which = excess_pct((rate, floor), series, dt=0.01)
    # run 0: the largest change 0.15 rad in one period -> 3 rad/s, 1 rad/s over 2: 50 %
    # run 1: 0.1 rad -> 2 rad/s, held; v dips to -0.01 below 0: inf
    assert pct[0] == pytest.approx(50.0) and which[0] == 0
    assert math.isinf(pct[1]) and which[1] == 1


def test_an_mpc_run_agrees_with_compares_named_violations(tmp_path):
    """A design whose controller is its MPC: the worst excess is the largest of
    ``toolbox.compare``'s ``excess_<limit>_of_limit_pct`` (its own implementation)."""
    from toolbox.analysis.run_metrics import run_metrics

    text = (ROOT / "designs" / "compare" / "ackermann_polar.toml").read_text()
    text = text.replace('solver = "rti"', 'solver = "rti"\nactive = true')
    text = text.replace("duration = 10.0", "duration = 3.0")
    path = tmp_path / "mpc.toml"
    path.write_text(text)
    design = load_design(path)
    assert design.controller == "mpc"
    result = run_design(design)
    m = run_metrics(design, result, design.mpc, 0.01)
    theirs = {k[len("excess_"):-len("_of_limit_pct")]: v for k, v in m.items()
              if k.endswith("_of_limit_pct") and math.isfinite(v)}
    worst = worst_excess(design, result)
    assert worst is not None
    assert worst.pct == pytest.approx(max(theirs.values()), rel=1e-12, abs=1e-12)
    assert theirs[worst.limit.name] == pytest.approx(worst.pct, rel=1e-12, abs=1e-12)


ROBUST = """
[uncertainty]
samples = 24
seed = 2
[uncertainty.robot]
mass = { rel = 0.3 }
lin_friction = { rel = 0.5 }
[requirements.robust.requirements]
"scenario.limit_excess_max_pct" = 0.5
"""


def test_the_sweep_evaluates_it_as_check_does_on_each_robot(tmp_path):
    """The batched compiled loop records the limited signals: each sample's worst excess
    equals check's on that robot alone, and the sweep's worst is its worst sample's."""
    from toolbox.robust import sweep_design
    from toolbox.robust.evaluate import Evaluator
    from toolbox.robust.sampling import draw, sample_robot

    design = load_design(polar_design(tmp_path, "limit_excess_max_pct = 4.0", ROBUST))
    values = draw(design.uncertainty, 2, 0, 6)
    res = Evaluator(design).evaluate(values)
    for i in range(values.shape[0]):
        alone = check_design(dataclasses.replace(design, robot=sample_robot(
            design.robot, "diffdrive", design.uncertainty, values[i])))
        ref = {r.name: r for r in alone.requirements}[NAME]
        assert res[NAME][i] == pytest.approx(ref.value, rel=1e-12, abs=1e-12)
        assert bool(res[NAME + ":ok"][i]) == ref.passed
    sw = sweep_design(design, search_iterations=0)
    r = sw.requirement(NAME)
    assert 0 < r.fraction < 1  # the premise: some robots break 4 %, some do not
    worst = check_design(dataclasses.replace(design, robot=sample_robot(
        design.robot, "diffdrive", design.uncertainty, sw.values[r.worst_index])))
    assert r.worst == pytest.approx({x.name: x for x in worst.requirements}[NAME].value,
                                    rel=1e-12)
