"""Design files: every shipped design loads and runs; bad input is one clear line, exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT

from toolbox.cli import main
from toolbox.design import load_design
from toolbox.errors import DesignError
from toolbox.sim.results import SimulationResult
from toolbox.workflows.run import simulate_design

ALL_DESIGNS = sorted((ROOT / "designs").rglob("*.toml"))
GOOD = (ROOT / "designs" / "seed" / "diffdrive_wheel_speed.toml").read_text()


def test_every_shipped_design_loads_and_simulates():
    assert len(ALL_DESIGNS) >= 5
    from toolbox.workflows.run import run_design

    for path in ALL_DESIGNS:
        design = load_design(path)
        result = run_design(design)
        assert result.status.ok, f"{path}: {result.status.message}"


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "design.toml"
    path.write_text(text)
    return path


BAD = [
    ("mass = 1.0", "mass = -1.0", "robot.mass must be > 0, got -1.0"),
    ("mass = 1.0", 'mass = "heavy"', "robot.mass must be a number, got 'heavy'"),
    ("dt = 0.005", "dt = 0.0", "simulation.dt must be > 0, got 0.0"),
    ("duration = 3.0", "duration = 3.0021", "simulation.duration must be a whole multiple"),
    ("ki = 5.0", "kii = 5.0", "control.wheels.kii is not a known key (did you mean 'ki'?)"),
    ('kind = "wheel_speed"', 'kind = "wheel_speeds"',
     "scenario.kind must be one of 'wheel_speed'"),
    ("encoder_ticks = 4096", "encoder_ticks = 4096.5", "robot.encoder_ticks must be a whole"),
    ("body_radius = 0.3", "body_radius = nan", "robot.body_radius must be a finite number"),
    ('mode = "seed"', 'mode = "fast"', "mode must be one of 'seed', 'accurate'"),
]


@pytest.mark.parametrize("old, new, message", BAD)
def test_bad_design_gives_a_one_line_error_naming_file_and_key(tmp_path, old, new, message):
    assert old in GOOD
    path = _write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(DesignError) as err:
        load_design(path)
    text = str(err.value)
    assert text.startswith(str(path))
    assert message in text
    assert "\n" not in text


def test_missing_file_and_malformed_toml(tmp_path):
    with pytest.raises(DesignError, match="does not exist"):
        load_design(tmp_path / "nope.toml")
    with pytest.raises(DesignError, match="is not valid TOML"):
        load_design(_write(tmp_path, "[robot\nmass = 1"))
    with pytest.raises(DesignError, match="robot is required"):
        load_design(_write(tmp_path, GOOD.replace("[robot]", "[robott]")))


def test_cli_bad_input_exits_2_with_one_line_and_no_partial_output(tmp_path, capsys):
    path = _write(tmp_path, GOOD.replace("mass = 1.0", "mass = -1.0"))
    csv = tmp_path / "out.csv"
    assert main(["simulate", str(path), "--csv", str(csv)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "robot.mass must be > 0" in err and str(path) in err
    assert not csv.exists()
    assert main(["simulate", str(ROOT / "designs/seed/ackermann_speed.toml"), "--csv",
                 str(tmp_path / "no_such_dir" / "x.csv")]) == 2
    assert main(["simulate", str(ROOT / "designs/seed/ackermann_speed.toml"), "--plot",
                 str(tmp_path / "x.jpg")]) == 2
    assert list(tmp_path.iterdir()) == [path]


def test_cli_runs_as_a_process_without_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "toolbox", "simulate", "missing.toml"],
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "missing.toml: does not exist" in proc.stderr


def test_csv_columns_and_exact_round_trip(tmp_path):
    csv = tmp_path / "run.csv"
    plot = tmp_path / "run.png"
    result = simulate_design(ROOT / "designs/seed/diffdrive_trajectory.toml", csv_path=csv,
                             plot_path=plot)
    names, data = SimulationResult.from_csv(csv)
    assert names[:13] == ("t", "x", "y", "theta", "v", "omega", "x_odo", "y_odo", "theta_odo",
                          "v_left_meas", "v_right_meas", "tau_left", "tau_right")
    assert data.shape == (601, len(result.names))
    for i, name in enumerate(names):
        np.testing.assert_array_equal(data[:, i], result[name])  # bit for bit, NaN in row 0
    assert np.isnan(data[0, names.index("tau_left")])  # no command before step 1
    assert data[0, names.index("x")] == 0.0
    assert plot.stat().st_size > 10_000 and plot.read_bytes()[:4] == b"\x89PNG"


def test_ackermann_csv_has_its_columns(tmp_path):
    csv = tmp_path / "car.csv"
    simulate_design(ROOT / "designs/seed/ackermann_speed.toml", csv_path=csv)
    header = csv.read_text().splitlines()[0].split(",")
    assert header[:8] == ["t", "x", "y", "theta", "v", "omega", "tau", "steering"]


def test_a_misspelt_required_key_is_named(tmp_path):
    path = _write(tmp_path, GOOD.replace("kp = 1.0", "kpp = 1.0", 1))
    with pytest.raises(DesignError, match=r"control\.wheels\.kp is required \(found "
                                          r"'control\.wheels\.kpp': misspelt\?\)"):
        load_design(path)


def test_an_inertia_makes_the_body_radius_optional(tmp_path):
    # Iz given: the cylinder radius is not needed (docs/design-files.md); without both the
    # loader asks for the radius
    given = GOOD.replace("body_radius = 0.3", "inertia = 0.07", 1)
    design = load_design(_write(tmp_path, given))
    assert design.robot.nominal.iz == 0.07 and design.robot.true.iz == 0.07
    missing = GOOD.replace("body_radius = 0.3", "", 1)
    with pytest.raises(DesignError, match=r"robot\.body_radius is required"):
        load_design(_write(tmp_path, missing))


def test_an_encoder_too_coarse_for_the_speed_limit_is_a_warning(tmp_path):
    # one tick per step = (2 pi / ticks) r / dt: 64 ticks, r = 0.03 m, dt = 5 ms give
    # 0.589 m/s against the polar's 1 m/s cap (59 %): the controllers see speeds that coarse
    text = (ROOT / "designs" / "seed" / "diffdrive_trajectory.toml").read_text()
    assert "encoder_ticks = 4096" in text and "dt = 0.005" in text
    design = load_design(_write(tmp_path, text.replace("encoder_ticks = 4096",
                                                       "encoder_ticks = 64", 1)))
    (note,) = design.warnings
    assert "one tick per step is 0.589 m/s" in note and "\n" not in note
    assert not any(load_design(p).warnings for p in ALL_DESIGNS)
