"""``toolbox compare``: metrics on known signals, and every shipped comparison design."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import ROOT

from toolbox.analysis.run_metrics import run_metrics
from toolbox.design import load_design
from toolbox.sim.results import RunStatus, SimulationResult
from toolbox.workflows.compare import RUNS, compare_design

COMPARE_DESIGNS = sorted((ROOT / "designs" / "compare").glob("*.toml"))
SEED_POSITION = ("ackermann_polar", "ackermann_trajectory", "diffdrive_trajectory")


@pytest.fixture(scope="module")
def comparisons():
    return {p.stem: compare_design(load_design(p)) for p in COMPARE_DESIGNS}


def test_shipped_designs_cover_the_seed_position_scenarios_and_target_behind():
    names = {p.stem for p in COMPARE_DESIGNS}
    assert set(SEED_POSITION) | {"ackermann_target_behind"} <= names


def _fake(design, x, y, theta, tau, steering=None, meta=None):
    n = len(x)
    t = np.arange(n) * design.simulation.dt
    cols = {"t": t, "x": x, "y": y, "theta": theta, "v": np.zeros(n), "tau": tau,
            "steering": np.zeros(n) if steering is None else steering,
            "x_ref": x.copy(), "y_ref": y.copy()}
    names = tuple(cols)
    data = np.column_stack([cols[k] for k in names])
    return SimulationResult(names, {}, data, RunStatus("completed", "", t[-1], n - 1),
                            meta or {})


def test_metrics_of_known_signals():
    """Oracle: hand computations on synthetic signals. The Ackermann line design's
    reference runs from (0, 0) to (5, 5); the 'robot' moves along the parallel line offset by
    d = 0.1 m (cross-track exactly 0.1), and its reference point sits 0.2 m ahead along the
    line (lag exactly 0.2). It ends 0.1 m from the target (never within 1 cm: no reach time);
    torque is 3 N m for half the samples and 0 else (peak 3, RMS 3/sqrt(2))."""
    design = load_design(ROOT / "designs" / "compare" / "ackermann_trajectory.toml")
    n = 101
    s = np.linspace(0.0, 5.0 * math.sqrt(2.0), n)
    u = np.array([1.0, 1.0]) / math.sqrt(2.0)
    normal = np.array([-u[1], u[0]])
    px = s * u[0] + 0.1 * normal[0]
    py = s * u[1] + 0.1 * normal[1]
    tau = np.where(np.arange(n) % 2 == 1, 3.0, 0.0)
    tau[0] = np.nan  # row 0 has no command
    r = _fake(design, px, py, np.full(n, math.pi / 4), tau)
    xr = np.clip(s + 0.2, 0, 5 * math.sqrt(2)) * u[0]
    yr = np.clip(s + 0.2, 0, 5 * math.sqrt(2)) * u[1]
    data = r.data.copy()
    data[:, r.names.index("x_ref")] = xr
    data[:, r.names.index("y_ref")] = yr
    r = SimulationResult(r.names, {}, data, r.status, {})
    m = run_metrics(design, r, design.mpc, 0.01)
    assert m["max_cross_track_m"] == pytest.approx(0.1, abs=1e-12)
    # near the end the reference point is clipped at the end point, so the lag shrinks there
    assert m["max_lag_m"] == pytest.approx(0.2, abs=1e-12)
    assert m["final_position_error_m"] == pytest.approx(0.1, abs=1e-12)
    assert math.isnan(m["reach_time_s"])
    assert m["final_heading_error_rad"] == pytest.approx(0.0, abs=1e-12)
    assert m["peak_torque_Nm"] == 3.0
    assert m["rms_torque_Nm"] == pytest.approx(3.0 / math.sqrt(2.0), rel=1e-12)
    assert m["constraint_violations"] == 0.0  # 3 N m < 10 N m, no steering, v = 0
    data = r.data.copy()
    data[:, r.names.index("tau")] = np.where(np.arange(n) == 7, 10.5, tau)
    data[:, r.names.index("v")] = np.where(np.arange(n) == 9, 3.25, 0.0)
    m = run_metrics(design, SimulationResult(r.names, {}, data, r.status, {}), design.mpc, 0.01)
    # the design's limits: |tau| <= 10 N m, |v| <= 3 m/s; one sample over each
    assert (m["input_violations"], m["state_violations"]) == (1.0, 1.0)
    assert m["max_input_violation"] == pytest.approx(0.5, abs=1e-12)
    assert m["max_state_violation"] == pytest.approx(0.25, abs=1e-12)


def test_reach_time_is_the_last_entry_into_the_tolerance():
    """Distance to the target 1.0, 0.005, 0.02, 0.005, 0.0 m at t = 0..4 ms: inside 1 cm from
    t = 3 ms on (the brief entry at 1 ms does not count)."""
    design = load_design(ROOT / "designs" / "compare" / "ackermann_polar.toml")
    tx, ty = design.reference.target
    d = np.array([1.0, 0.005, 0.02, 0.005, 0.0])
    r = _fake(design, tx - d, np.full(5, ty), np.zeros(5), np.zeros(5))
    m = run_metrics(design, r, design.mpc, 0.01)
    assert m["reach_time_s"] == pytest.approx(0.003, abs=1e-15)


@pytest.mark.parametrize("path", COMPARE_DESIGNS, ids=lambda p: p.stem)
def test_every_comparison_design_gives_the_table_json_and_plots(comparisons, path):
    comp = comparisons[path.stem]
    assert set(comp.metrics) == set(RUNS) and set(comp.results) == set(RUNS)
    for run in RUNS:
        assert comp.results[run].status.ok
        m = comp.metrics[run]
        for key in ("reach_time_s", "final_position_error_m", "final_position_error_odometry_m",
                    "final_heading_error_rad", "max_cross_track_m", "max_lag_m",
                    "peak_torque_Nm", "rms_torque_Nm", "saturation_time_s",
                    "constraint_violations", "solve_time_median_ms", "solve_time_p95_ms",
                    "solve_time_max_ms", "deadline_misses", "period_ms"):
            assert key in m, key
    mpc = comp.metrics["mpc"]
    assert mpc["input_violations"] == 0
    # states are bounded on the prediction at the samples, tightened by what the encoders
    # cannot resolve: the plant stays within 2 % of every declared limit (the issue's
    # acceptance; measured at most 1.1 %, the TurtleBot3-like yaw rate)
    for key, value in mpc.items():
        if key.startswith("excess_") and key.endswith("_pct"):
            assert value <= 2.0, (key, value)
    assert mpc["chattering"] == 0 and mpc["not_converged"] == 0
    assert mpc["final_position_error_m"] < 0.01
    assert comp.flags["mpc"] == []
    for name, by_run in comp.limits.items():  # like for like
        assert by_run["polar_pid"] == by_run["mpc"], name
    assert comp.local["margins"]["mpc"] and comp.local["latency"]["period_ms"] > 0
    assert mpc["failed_solves"] == 0
    # wall-clock: counted, not asserted (a shared machine stalls a call now and then; speed is
    # the benchmark's business)
    assert 0 <= mpc["deadline_misses"] <= len(comp.results["mpc"].meta["controller_log"])
    assert mpc["solve_time_median_ms"] <= mpc["solve_time_p95_ms"] <= mpc["solve_time_max_ms"]
    assert mpc["period_ms"] == pytest.approx(1e3 * comp.design.mpc.period)
    assert math.isnan(comp.metrics["polar_pid"]["solve_time_median_ms"])
    text = json.dumps(comp.to_json(), allow_nan=False)
    assert json.loads(text)["metrics"]["mpc"]["failed_solves"] == 0
    table = comp.table()
    assert "polar_pid" in table and "final_position_error_m" in table
    figs = comp.figures()
    assert set(figs) == {"xy", "time"}
    (ax,) = figs["xy"].axes
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [m]", "y [m]")
    labels = [line.get_label() for line in ax.get_lines()]
    assert {"reference", "polar + PID (true)", "MPC (true)"} <= set(labels)
    mpc_line = ax.get_lines()[labels.index("MPC (true)")]
    np.testing.assert_array_equal(mpc_line.get_xdata(), comp.results["mpc"]["x"])
    axes = figs["time"].axes
    # one unit per axis, one colour per controller in every panel
    car = comp.design.kind == "ackermann"
    assert [a.get_ylabel() for a in axes] == ["speed v [m/s]", "yaw rate [rad/s]",
                                              "torque [N m]",
                                              *(["steering [deg]"] if car else []),
                                              "distance to target [m]"]
    assert all(len(a.get_lines()) >= 2 for a in axes)
    for who, colour in (("polar + PID", "C0"), ("MPC", "C1")):
        assert {ln.get_color() for a in axes for ln in a.get_lines()
                if ln.get_label().startswith(who)} == {colour}
    for fig in figs.values():
        fig.clear()


def test_mpc_beats_the_seed_polar_on_the_target_behind(comparisons):
    """The issue's case: the seed polar steers the wrong way when reversing and never settles
    within 1 cm; the MPC reaches the target."""
    comp = comparisons["ackermann_target_behind"]
    assert math.isnan(comp.metrics["polar_pid"]["reach_time_s"])
    assert comp.metrics["mpc"]["final_position_error_m"] < 1e-3
    assert comp.metrics["mpc"]["reach_time_s"] < 2.0


def test_cli_writes_json_and_two_plots(tmp_path, capsys):
    from toolbox.cli import main

    design = ROOT / "designs" / "compare" / "ackermann_target_behind.toml"
    out_json, out_png = tmp_path / "c.json", tmp_path / "c.png"
    # exit 1: the seed polar loop never reaches a target behind the car (the design's point)
    assert main(["compare", str(design), "--json", str(out_json), "--plot", str(out_png)]) == 1
    printed = capsys.readouterr().out
    assert "polar_pid does not reach the target" in printed
    assert "solve_time_median_ms" in printed
    assert json.loads(out_json.read_text())["design"] == "compare_ackermann_target_behind"
    assert out_png.stat().st_size > 0 and (tmp_path / "c_time.png").stat().st_size > 0


def test_cli_rejects_a_design_without_mpc(capsys):
    from toolbox.cli import main

    assert main(["compare", str(ROOT / "designs" / "seed" / "ackermann_polar.toml")]) == 2
    err = capsys.readouterr().err
    assert "control.mpc is required" in err and err.count("\n") == 1


def test_local_margins_of_an_unstable_loop_read_unstable():
    """An unstable local loop has no margins: its line says unstable, with no GM/PM in place."""
    from toolbox.workflows.compare import local_lines

    stable = {"gain_margin_db": 12.0, "phase_margin_deg": 60.0, "delay_margin_s": 0.01,
              "disk_margin": 0.9, "stable": True}
    unstable = {k: None for k in stable} | {"stable": False}
    lines = local_lines({"margins": {"mpc": {"v": stable, "omega": unstable}}})
    assert lines[0] == "  local margins mpc at v: GM 12 dB, PM 60 deg, DM 0.01 s, disk 0.9"
    assert lines[1] == "  local margins mpc at omega: unstable (closed loop unstable)"
