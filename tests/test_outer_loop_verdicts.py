"""The outer loop judged by `toolbox check` and `toolbox compare` (issue 21).

- A Donkey Car-like design (tests/data/donkey_polar.toml: Ackermann, L 0.26 m, r 0.055 m,
  2.7 kg, 25 deg, 20 Hz, a polar task) steers lock to lock: `check` warns without a requirement, and
  ``max_oscillation_per_s`` fails it, with the JSON and JUnit rows; the value is confirmed by
  an independent count on the run (sign changes between the two lock regions), and the verdict
  flips just inside / just outside the measured value.
- `compare` exits 1 with one line per controller that misses (a passenger car-like design,
  tests/data/passenger_car_behind.toml, whose MPC ends 0.36 m off after a reversal) and 0
  where both reach; ``missed_targets`` at its tolerance's boundary.
"""

from __future__ import annotations

import json
import math
import types
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from tests_helpers import ROOT

from toolbox.cli import main

DONKEY = ROOT / "tests" / "data" / "donkey_polar.toml"
CAR = ROOT / "tests" / "data" / "passenger_car_behind.toml"


def _with_requirement(tmp_path, limit: float) -> str:
    path = tmp_path / "donkey_req.toml"
    path.write_text(DONKEY.read_text() + f"\n[requirements.scenario]\nmax_oscillation_per_s = "
                    f"{limit!r}\n")
    return str(path)


def test_donkey_lock_to_lock_is_counted_independently():
    """Oracle: the steering's passages from one lock region (|delta| >= 0.9 of the limit) to
    the other are lock-to-lock swings (>= 90 % of the range), so the detector's lock-to-lock
    count is at least their number less two: a swing lies between two turning points, and
    neither the start nor an extreme the run ends on is one (a first move or a last one is
    not a reversal); the swings per second are at least that many over the run."""
    from toolbox.analysis.run_metrics import run_oscillation
    from toolbox.design import load_design
    from toolbox.workflows.run import run_design

    design = load_design(DONKEY)
    result = run_design(design)
    steer = result["steering"][1:]
    lim = design.robot.nominal.steering_limit
    at_lock = np.sign(steer[np.abs(steer) >= 0.9 * lim])
    passages = int(np.sum(at_lock[1:] != at_lock[:-1]))
    osc = run_oscillation(design, result)["steering"]
    assert passages >= 8  # the "8 sign changes in 3 s": lock to lock here too
    assert osc.lock_to_lock >= passages - 2
    assert osc.max_swing_pct == pytest.approx(100.0)
    duration = result.t[-1] - result.t[0]
    assert osc.rate_per_s >= (passages - 2) / duration


def test_check_warns_then_the_key_fails_it(tmp_path, capsys):
    junit, out = tmp_path / "c.xml", tmp_path / "c.json"
    assert main(["check", str(DONKEY), "--quiet", "--jobs", "1"]) == 0
    err = capsys.readouterr().err
    line = next(x for x in err.splitlines() if "oscillates" in x)
    assert "lock to lock" in line and "max_oscillation_per_s" in line
    assert "way to the target (sampled) is locally unstable" in err and "g = 2.308" in err
    assert main(["check", _with_requirement(tmp_path, 1.0), "--jobs", "1", "--junit",
                 str(junit), "--json", str(out)]) == 1
    capsys.readouterr()
    row = next(r for r in json.loads(out.read_text())["designs"][0]["requirements"]
               if r["name"] == "scenario.max_oscillation_per_s")
    assert not row["passed"] and row["value"] > 1.0 and row["unit"] == "1/s"
    assert row["info"]["worst_signal"] in ("steering", "omega")
    assert row["info"]["signals"]["steering"]["lock_to_lock"] >= 8
    case = next(c for c in ET.parse(junit).getroot().iter("testcase")
                if c.get("name") == "scenario.max_oscillation_per_s")
    assert "lock to lock" in case.find("failure").get("message")
    # the warning is not repeated once a requirement asks
    doc = json.loads(out.read_text())["designs"][0]
    assert not any("oscillates" in w for w in doc["warnings"])
    assert doc["outer_loop"]["modes"][0]["unstable"] is True
    # just inside and just outside the measured value
    value = row["value"]
    assert main(["check", _with_requirement(tmp_path, value * (1 + 1e-9)), "--quiet",
                 "--jobs", "1"]) == 0
    assert main(["check", _with_requirement(tmp_path, value * (1 - 1e-9)), "--quiet",
                 "--jobs", "1"]) == 1


def test_a_bad_limit_is_a_one_line_error(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(DONKEY.read_text() + "\n[requirements.scenario]\nmax_oscillation_per_s = -1\n")
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "max_oscillation_per_s" in err and "bad.toml" in err


def test_compare_exits_1_naming_the_controller_that_misses(capsys):
    assert main(["compare", str(CAR)]) == 1
    out = [x for x in capsys.readouterr().out.splitlines() if x.startswith("target missed: ")]
    mpc = next(x for x in out if ": mpc does not reach" in x)
    metres = float(mpc.split(" ends ")[1].split(" m ")[0])
    assert metres > 0.1 and "tolerance 0.01 m" in mpc and "heading" in mpc


def test_compare_exits_0_when_both_reach(tmp_path, capsys):
    text = CAR.read_text().replace("target = [-1.0, -0.5]", "target = [8.0, 0.0]")
    # 14 s: the polar's approach (rate k_rho = 1/s) ends about 1 mm off, well inside 1 cm
    text = text.replace("kp_lin = 0.5", "kp_lin = 1.0").replace("duration = 12.0",
                                                                "duration = 14.0")
    assert "8.0, 0.0" in text and "duration = 14.0" in text
    path = tmp_path / "ahead.toml"
    path.write_text(text)
    assert main(["compare", str(path)]) == 0
    assert "target missed" not in capsys.readouterr().out


def _comparison(err_pid: float, err_mpc: float, psi: float = 0.1, ok: bool = True):
    status = types.SimpleNamespace(ok=ok, message="completed" if ok else "diverged")
    metrics = {run: {"final_position_error_m": e, "final_heading_error_rad": psi,
                     "reach_time_s": 1.0 if e <= 0.01 else math.nan}
               for run, e in (("polar_pid", err_pid), ("mpc", err_mpc))}
    return types.SimpleNamespace(metrics=metrics, tolerance=0.01,
                                 design=types.SimpleNamespace(path="d.toml"),
                                 results={r: types.SimpleNamespace(status=status)
                                          for r in metrics})


def test_missed_targets_at_the_boundary():
    from toolbox.commands.compare import missed_targets

    assert missed_targets(_comparison(0.01 * (1 - 1e-9), 0.0)) == []
    lines = missed_targets(_comparison(0.01 * (1 + 1e-6), 0.0))
    assert len(lines) == 1 and "polar_pid does not reach" in lines[0]
    assert missed_targets(_comparison(math.nan, 0.0))  # no final position: not reached
    # the heading, judged only when asked: just inside / outside 0.1 rad
    assert missed_targets(_comparison(0.0, 0.0, psi=0.1), 0.1 * (1 + 1e-9)) == []
    lines = missed_targets(_comparison(0.0, 0.0, psi=-0.1), 0.1 * (1 - 1e-6))
    assert len(lines) == 2 and all("beyond the tolerance" in x for x in lines)
    lines = missed_targets(_comparison(0.0, 0.0, ok=False))
    assert len(lines) == 2 and "run diverged" in lines[0]


def test_a_slow_oscillation_the_chatter_figure_does_not_see(tmp_path, capsys):
    """The Donkey Car with one period's compute delay and k_alpha 2 (g = 0.77: the sampled
    pair 0.5 +- 0.72j, |z| = 0.88, a swing every 3 to 4 samples): the chatter figure, which
    counts reversals within two samples, stays below 1 /s, and the oscillation key fails."""
    text = DONKEY.read_text().replace("kp_ang = 6.0", "kp_ang = 2.0").replace(
        "[control.speed]", '[control]\ncompute_delay = "period"\n\n[control.speed]')
    path = tmp_path / "donkey_delay.toml"
    path.write_text(text + "\n[requirements.scenario]\nchatter_max_per_s = 1.0\n"
                    "max_oscillation_per_s = 1.0\n")
    out = tmp_path / "c.json"
    assert main(["check", str(path), "--quiet", "--jobs", "1", "--json", str(out)]) == 1
    capsys.readouterr()
    rows = {r["name"]: r for r in json.loads(out.read_text())["designs"][0]["requirements"]}
    assert rows["scenario.chatter_max_per_s"]["passed"]
    assert not rows["scenario.max_oscillation_per_s"]["passed"]
    assert rows["scenario.max_oscillation_per_s"]["value"] >= 2.0
