"""The robots of a new user's trial (issue 8), as design-file fixtures built from its numbers:
a low-friction car whose continuous crossover a truncated grid missed, an F1TENTH-like car on
which `toolbox design` wrote unstable gains, the shipped car with a P controller, and the seed
wheel loops under a common (both wheels) perturbation."""

from __future__ import annotations

import json
import math
import stat
import warnings
from pathlib import Path

import numpy as np
import pytest

from toolbox.analysis.design_io import margin_text
from toolbox.analysis.loops import design_loops
from toolbox.analysis.margins import frequency_grid, margins, with_delay
from toolbox.analysis.perturbed import closed_loop_unstable, common_margins
from toolbox.cli import main
from toolbox.design import load_design
from toolbox.workflows.check import check_design

ROOT = Path(__file__).resolve().parent.parent

# The low-friction car: M 3.5 kg, b 0.01 N s/m, r 0.05 m, PI kp 3.68935, ki 34.9908.
LOW_FRICTION_CAR = """\
name = "low_friction_car"
[robot]
kind = "ackermann"
mass = 3.5
lin_friction = 0.01
traction_radius = 0.05
wheelbase = 0.3
[simulation]
dt = 0.01
duration = 1.0
[control.speed]
kp = 3.68935
ki = 34.9908
[scenario]
kind = "speed"
v = 1.0
[requirements.loops.speed]
basis = "continuous"
phase_margin_deg = 100.0
"""

# F1TENTH-like car (mass 3.74 kg, wheel radius 0.049 m, wheelbase 0.3302 m, dt 0.01 s; the
# friction, which F1TENTH does not publish, taken as 0.1 N s/m: a light rolling resistance)
F1TENTH = """\
name = "f1tenth_like"
[robot]
kind = "ackermann"
mass = 3.74
lin_friction = 0.1
traction_radius = 0.049
wheelbase = 0.3302
[simulation]
dt = 0.01
duration = 2.0
[control.speed]
kp = 1.0     # placeholder gains, to be designed
ki = 1.0
[scenario]
kind = "speed"
v = 1.0
"""


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def test_low_friction_car_fails_its_phase_margin_requirement(tmp_path, capsys):
    # oracle: python-control's margin on the same continuous loop, and the closed form of a PI
    # on b/(s + a): PM 67.4 deg at 22.8 rad/s, which the grid ending at 1000 b/M = 3 rad/s missed
    import control as ct

    path = _write(tmp_path, "low_friction_car", LOW_FRICTION_CAR)
    js = tmp_path / "out.json"
    assert main(["check", str(path), "--json", str(js)]) == 1
    out = capsys.readouterr().out
    assert "PM 67.4 deg @ 22.83 rad/s" in out
    assert "speed.continuous.phase_margin_deg               67.45 >=       100  deg      NO" \
        in out
    doc = json.loads(js.read_text())["designs"][0]
    cont = doc["loops"]["speed"]["continuous"]
    loop = design_loops(load_design(path))["speed"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, pm, _, _, wc, _ = ct.stability_margins(loop.continuous_tf())
    assert cont["phase_margin_deg"] == pytest.approx(pm, rel=1e-9)
    assert cont["gain_crossover_rad_s"] == pytest.approx(wc, rel=1e-9)
    assert round(pm, 1) == 67.4 and round(wc, 1) == 22.8
    # the delay margin python-control implies, PM / wc
    assert cont["delay_margin_s"] == pytest.approx(math.radians(pm) / wc, rel=1e-9)
    # the Bode plots' grid spans the crossover by decades, whatever the plant pole
    w = frequency_grid(loop.continuous_ss, per_decade=200)
    assert w[0] < 1e-3 * 0.01 / 3.5 and w[-1] > 100 * wc


def test_crossovers_do_not_depend_on_the_grid(tmp_path):
    # a grid that stops at 3 rad/s (the old grid's end for this car) still gives the crossover:
    # the pencils find it, the grid only searches beside them
    loop = design_loops(load_design(_write(tmp_path, "car", LOW_FRICTION_CAR)))["speed"]
    m = margins(loop.continuous_ss, omega=np.geomspace(1e-6, 3.0, 500))
    assert m.gain_crossover_rad_s == pytest.approx(22.83, rel=1e-3)
    assert m.phase_margin_deg == pytest.approx(margins(loop.continuous_ss).phase_margin_deg,
                                               rel=1e-12)


def test_shipped_car_with_a_p_controller_fails_its_delay_requirement(tmp_path, capsys):
    # kp = 20 (no integral), judged on the continuous loop: python-control gives PM 90.05 deg at
    # 100 rad/s, a delay margin of 0.0157 s, far from the required 0.1 s
    import control as ct

    text = (ROOT / "designs/seed/ackermann_speed.toml").read_text()
    for old, new in (("kp = 2.0", "kp = 20.0"), ("ki = 2.0", "ki = 0.0"),
                     ('basis = "both"', 'basis = "continuous"')):
        assert old in text
        text = text.replace(old, new, 1)
    path = _write(tmp_path, "p_car", text)
    assert main(["check", str(path)]) == 1
    out = capsys.readouterr().out
    assert "speed.continuous.delay_margin_s               0.01572 >=       0.1  s        NO" in out
    loop = design_loops(load_design(path))["speed"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, pm, _, _, wc, _ = ct.stability_margins(loop.continuous_tf())
    assert margins(loop.continuous_ss).delay_margin_s == pytest.approx(math.radians(pm) / wc,
                                                                       rel=1e-9)


@pytest.mark.parametrize(("crossover", "message"), [
    ("1000", "crossover 1000 rad/s is beyond the Nyquist frequency 314.2 rad/s"),
    ("200", "leaves the implemented closed loop unstable (poles -2.083+0j)"),
])
def test_f1tenth_design_refuses_unsafe_goals_and_writes_nothing(tmp_path, capsys, crossover,
                                                               message):
    path = _write(tmp_path, "f1tenth_like", F1TENTH)
    path.chmod(0o640)
    before, mode = path.read_bytes(), stat.S_IMODE(path.stat().st_mode)
    code = main(["design", str(path), "--loop", "speed", "--method", "bode", "--crossover",
                 crossover, "--phase-margin", "60", "--write"])
    captured = capsys.readouterr()
    assert code == 2
    err = captured.err.strip()
    assert "\n" not in err and err.startswith("toolbox design: error:") and message in err
    assert captured.out == ""  # no margins printed for gains that are refused
    assert path.read_bytes() == before and stat.S_IMODE(path.stat().st_mode) == mode
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f1tenth_like.toml"]  # no temp left


def test_f1tenth_gains_the_design_refuses_are_unstable_as_implemented(tmp_path):
    # the refused gains (crossover 200 rad/s, PM 60 deg on the continuous loop), checked on their
    # own: the implemented closed loop has a pole at z = -2.08 and every output says `unstable`
    text = F1TENTH.replace("kp = 1.0     # placeholder gains, to be designed",
                           "kp = 31.7391").replace("ki = 1.0", "ki = 3666.05")
    path = _write(tmp_path, "f1tenth_unstable", text + """
[requirements.loops.speed]
phase_margin_deg = 30.0
modulus_margin = 0.1
""")
    result = check_design(load_design(path))
    assert not result.passed
    req = {r.name: r for r in result.requirements}
    assert not req["speed.implemented.stable"].passed
    assert "-2.083" in req["speed.implemented.stable"].detail
    for key in ("phase_margin_deg", "modulus_margin"):
        r = req[f"speed.implemented.{key}"]
        assert not r.passed and r.unstable and r.to_json()["value"] is None
        assert r.message.startswith(f"speed.implemented.{key} = unstable")
    m = result.loops["speed"].implemented
    assert margin_text(m).startswith("unstable (closed-loop poles -2.083")
    assert "inf" not in margin_text(m) and "nan" not in margin_text(m)
    d = m.as_dict()
    assert d["stable"] is False and d["modulus_margin"] is None and d["phase_margin_deg"] is None


def test_common_margins_of_the_seed_wheel_loops():
    # both wheels perturbed together destabilise earlier than one at a time: +10.62 dB and
    # 3 whole samples of delay (2.35 fractional), against 13.17 dB and 4.23 samples per wheel.
    # Oracle: closed-loop poles of the 2x2 loop with both wheels scaled / delayed together.
    design = load_design(ROOT / "designs/seed/diffdrive_wheel_speed.toml")
    ss = design_loops(design)["wheels"].implemented_ss
    cm = common_margins(ss)
    assert cm.gain_margin_db == pytest.approx(10.62, abs=0.005)
    assert closed_loop_unstable(ss, 0.99 * cm.gain_margin) == 0
    assert closed_loop_unstable(ss, 1.01 * cm.gain_margin) > 0
    assert cm.delay_margin_samples == pytest.approx(2.346, abs=1e-3)
    assert closed_loop_unstable(with_delay(ss, 2 * ss.dt)) == 0
    assert closed_loop_unstable(with_delay(ss, 3 * ss.dt)) > 0
    la = check_design(design).loops["wheels"]
    assert la.implemented.gain_margin_db == pytest.approx(13.17, abs=0.005)  # loop at a time
    assert la.implemented.delay_margin_samples == pytest.approx(4.23, abs=0.005)
    assert la.common_set("implemented") == cm


def test_common_requirements_are_checked_and_belong_to_wheels(tmp_path, capsys):
    text = (ROOT / "designs/seed/diffdrive_wheel_speed.toml").read_text()
    strict = text.replace("disk_margin = 0.8\n", "disk_margin = 0.8\n"
                          "common_gain_margin_db = 10.0\ncommon_delay_margin_samples = 2.5\n", 1)
    path = _write(tmp_path, "common", strict)
    assert main(["check", str(path)]) == 1
    out = capsys.readouterr().out
    assert "wheels.implemented.common_gain_margin_db              10.62 >=        10  dB       " \
           "yes" in out
    assert "wheels.implemented.common_delay_margin_samples        2.346 >=       2.5  samples  " \
           "NO" in out
    assert "common (both wheels together): GM 10.6 dB, PM 78.2 deg, delay 0.0117 s (2.35 " \
           "samples)" in out
    wrong = text.replace("modulus_margin = 0.6", "modulus_margin = 0.6\ncommon_gain_margin_db = 6",
                         1)
    path = _write(tmp_path, "wrong", wrong)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert "requirements.loops.wheel_left.common_gain_margin_db applies to the 2x2 loop " \
           "\"wheels\"" in err
