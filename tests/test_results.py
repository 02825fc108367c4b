"""Result objects: divergence stops a run and says why; plots and summaries show the run."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from tests_helpers import ROOT

from toolbox.design import load_design
from toolbox.sim.simulator import simulate
from toolbox.workflows.run import run_design


def test_divergent_gains_stop_the_run_and_say_when(seed_designs):
    """Euler with kp = 1e5: v_{k+1} - v* = (1 - dT kp / (r M)) (v_k - v*) = -499 (v_k - v*),
    so |v| passes 1e6 within a few steps."""
    design = seed_designs["ackermann_speed"]
    loop = design.closed_loop(speed_pid=replace(design.speed_pid, kp=1e5, limit=math.inf))
    r = simulate(loop, 5.0)
    assert r.status.reason == "diverged"
    assert "exceeded 1e+06 in magnitude" in r.status.message  # and names the state
    assert 1 < r.status.step < 10
    assert "stopped at t = " in r.status.message
    assert len(r.t) == r.status.step  # the rows before the bad one
    assert np.all(np.isfinite(r["v"]))


def test_nan_is_reported_as_non_finite(seed_designs):
    design = seed_designs["ackermann_speed"]
    loop = design.closed_loop(speed_pid=replace(design.speed_pid, kp=math.nan))
    r = simulate(loop, 1.0)
    assert r.status.reason == "non_finite"
    assert r.status.step == 1


def test_plot_returns_its_handles(seed_designs):
    from toolbox.figures import text_problems
    from toolbox.workflows.run import run_design

    r = run_design(seed_designs["diffdrive_trajectory"])
    h = r.plot()
    ax_xy = h.axes[0]
    assert ax_xy.get_xlabel() == "x [m]" and ax_xy.get_ylabel() == "y [m]"
    np.testing.assert_array_equal(h.lines["x"][0].get_xdata(), r["x"])
    np.testing.assert_array_equal(h.lines["x_odo"][0].get_ydata(), r["y_odo"])
    # one unit per axis: speeds, yaw rate and torques on their own axes
    units = [ax.get_ylabel() for ax in h.axes]
    assert "wheel speed [m/s]" in units and "yaw rate [rad/s]" in units
    assert "torque [N m]" in units and "odometry error [mm]" in units
    assert text_problems(h.figure) == []
    # on the caller's axes, and named signals one axes per unit (angles in degrees)
    from matplotlib.figure import Figure

    fig = Figure()
    axes = fig.subplots(2, 1)
    h2 = r.plot(["v", "v_ref", "theta"], ax=axes)
    assert h2.figure is fig and h2.axes == tuple(axes)
    assert axes[0].get_ylabel() == "[m/s]" and axes[1].get_ylabel() == "[deg]"
    np.testing.assert_allclose(h2.lines["theta"][0].get_ydata(), np.degrees(r["theta"]))
    from toolbox.errors import ToolboxError

    with pytest.raises(ToolboxError, match="one axes per unit"):
        r.plot(["v", "theta"], ax=axes[0])
    with pytest.raises(KeyError, match="no signal 'nope'"):
        r.plot(["nope"])


def test_turn_in_place_plots_its_heading(seed_designs):
    """The seed wheel-speed design turns in place (left -1, right +1 m/s): its path is a point,
    so the overview shows the heading over time instead of a dot."""
    from toolbox.workflows.run import run_design

    r = run_design(seed_designs["diffdrive_wheel_speed"])
    h = r.plot()
    assert h.axes[0].get_ylabel() == "heading [deg]"
    theta = h.lines["theta"][0].get_ydata()
    # closed form: omega = (vr - vl) / B = 2 / 0.5 = 4 rad/s, so more than a full turn in 3 s
    assert theta[-1] > 360.0


def test_python_control_conventions(seed_designs):
    """time; states / inputs / outputs / references by name and as (signal, time) arrays;
    every signal in exactly one group; labels as python-control names them."""
    from toolbox.workflows.run import run_design

    r = run_design(seed_designs["diffdrive_trajectory"])
    np.testing.assert_array_equal(r.time, r["t"])
    assert r.state_labels == ("x", "y", "theta", "v", "omega", "phi_left", "phi_right")
    assert r.input_labels == ("tau_left", "tau_right")
    assert np.asarray(r.states).shape == (7, len(r.time))
    np.testing.assert_array_equal(r.states["v"], r["v"])
    assert r.states.units["omega"] == "rad/s" and r.inputs.units["tau_left"] == "N m"
    assert "v_left_meas" in r.outputs and "x_odo" in r.output_labels
    groups = [*r.state_labels, *r.input_labels, *r.output_labels, *r.references.labels]
    assert sorted(groups) == sorted(n for n in r.names if n != "t")
    with pytest.raises(KeyError, match="no signal 'tau'"):
        r.inputs["tau"]


def test_to_pandas_and_its_message_without_pandas(seed_designs, monkeypatch):
    import sys

    from toolbox.workflows.run import run_design

    r = run_design(seed_designs["ackermann_polar"])
    pd = pytest.importorskip("pandas")
    df = r.to_pandas()
    assert list(df.columns) == ["time", *r.names[1:]]
    np.testing.assert_array_equal(df["time"].to_numpy(), r.time)
    np.testing.assert_array_equal(df["steering"].to_numpy(), r["steering"])
    assert df.attrs["units"]["steering"] == "rad"
    assert isinstance(df, pd.DataFrame)
    monkeypatch.setitem(sys.modules, "pandas", None)  # as if pandas were not installed
    with pytest.raises(ModuleNotFoundError, match="needs pandas, which is not installed: "
                                                  "pip install pandas"):
        r.to_pandas()


def test_short_repr_and_compact_mpc_meta():
    from tests_helpers import ROOT

    from toolbox.design import load_design
    from toolbox.mpc import simulate_mpc

    r = simulate_mpc(load_design(ROOT / "designs" / "compare" / "diffdrive_point.toml"))
    text = repr(r)
    assert text.startswith("<SimulationResult 'compare_diffdrive_point': ") and len(text) < 300
    meta = repr(r.meta)
    n = len(r.meta["controller_log"])
    assert f"'controller_log': <{n} entries of {{t, solve_time_s" in meta and len(meta) < 600
    assert r.meta["controller_log"][0]["source"] == "mpc"  # the data itself is all there


def test_summary_and_notebook_view(seed_designs):
    from toolbox.workflows.run import run_design

    r = run_design(seed_designs["ackermann_polar"])
    s = r.summary()
    assert s["status"] == "completed"
    assert s["final_distance_to_ref_m"] == pytest.approx(
        math.hypot(r.final("x") - 0.5, r.final("y") - 0.5))
    html = r._repr_html_()
    assert "<table>" in html and 'src="data:image/png;base64,' in html
    assert "final_distance_to_ref_m" in html and "NaN" not in html
    with pytest.raises(KeyError, match="no signal 'nope'"):
        r["nope"]
    with pytest.raises(ValueError):
        r.data[0, 0] = 1.0  # immutable


def test_design_and_comparison_render_in_a_notebook(seed_designs):
    from tests_helpers import ROOT

    from toolbox.design import load_design
    from toolbox.workflows.compare import compare_design

    html = seed_designs["ackermann_polar"]._repr_html_()
    assert "Design ackermann_polar" in html and 'src="data:image/png;base64,' in html
    comparison = compare_design(load_design(ROOT / "designs" / "compare" /
                                            "ackermann_polar.toml"))
    html = comparison._repr_html_()
    assert "polar + PID versus MPC" in html and "reach_time_s" in html
    assert 'src="data:image/png;base64,' in html and "NaN" not in html


def test_compiled_and_interpreted_runs_are_bit_identical(seed_designs, monkeypatch, tmp_path):
    """Same IEEE operations in the same order (no FMA contraction): equality, not closeness.
    The runs are short: ``expected_steps`` asks for the compile a long run would make."""
    from toolbox.sim.simulator import COMPILE_MIN_STEPS

    monkeypatch.setenv("WMR_TOOLBOX_CACHE", str(tmp_path))
    for name in ("diffdrive_trajectory", "ackermann_polar"):
        design = seed_designs[name]
        fast = simulate(design.closed_loop(), design.simulation.duration,
                        expected_steps=COMPILE_MIN_STEPS)
        slow = simulate(design.closed_loop(), design.simulation.duration, compiled=False)
        assert "compiled C" in fast.meta["engine"], fast.meta["engine"]
        assert "compiled" not in slow.meta["engine"]
        np.testing.assert_array_equal(fast.data, slow.data)
    assert list(tmp_path.glob("*.so"))


def test_a_cached_chunk_is_found_by_its_step_and_runs_as_a_fresh_one(seed_designs,
                                                                        monkeypatch, tmp_path):
    """A compiled chunk is cached under the step it runs (``chunk_key``): the second run loads
    it without building the chunk, and gives the data of a run whose chunk is built and
    interpreted (the oracle; equality, as compiled and interpreted runs are bit-identical).
    Another builder source, or another step (another structure), is another file."""
    from toolbox.sim import simulator
    from toolbox.sim.simulator import COMPILE_MIN_STEPS, ChunkRunner, chunk_key

    monkeypatch.setenv("WMR_TOOLBOX_CACHE", str(tmp_path))
    design = seed_designs["diffdrive_trajectory"]
    first = simulate(design.closed_loop(), design.simulation.duration,
                     expected_steps=COMPILE_MIN_STEPS)
    built: list[tuple[bool, str]] = []
    original = ChunkRunner.__init__

    def spy(self, *args, **kwargs):
        original(self, *args, **kwargs)
        built.append((self.built, self.engine))

    monkeypatch.setattr(ChunkRunner, "__init__", spy)
    again = simulate(design.closed_loop(), design.simulation.duration)
    slow = simulate(design.closed_loop(), design.simulation.duration, compiled=False)
    compiled_ones = [b for b, engine in built if "compiled C" in engine]
    assert compiled_ones and not any(compiled_ones)  # loaded, not built
    assert "compiled C" in again.meta["engine"] and "_k" in again.meta["engine"]
    np.testing.assert_array_equal(again.data, slow.data)
    np.testing.assert_array_equal(first.data, slow.data)
    other = seed_designs["ackermann_polar"]
    files = {p.name for p in tmp_path.glob("closed_loop_run*_k*.so")}
    simulate(other.closed_loop(), other.simulation.duration, expected_steps=COMPILE_MIN_STEPS)
    assert len({p.name for p in tmp_path.glob("closed_loop_run*_k*.so")}) > len(files)
    monkeypatch.setattr(simulator, "_builder_source", lambda: "def build_chunk(): changed")
    key_changed = chunk_key(_a_step(), 200)
    monkeypatch.undo()
    assert key_changed != chunk_key(_a_step(), 200)


def _a_step():
    import casadi as ca

    z, ext, p = ca.SX.sym("z", 2), ca.SX.sym("ext", 1), ca.SX.sym("p", 1)
    return ca.Function("step", [z, ext, p], [p * z + ext, z[0]])


def test_a_fine_encoder_s_growing_count_is_not_divergence():
    # A 1e6-tick encoder passes 1e6 counts in one wheel revolution: counts, wheel angles and
    # positions grow in every healthy run, so only speeds and controller states are held to the
    # divergence limit. This robot used to stop at t = 1.9 s "diverged"; it reaches its target.
    design = load_design(ROOT / "tests/data/fine_encoder_heavy.toml")
    result = run_design(design)
    assert result.status.ok, result.status.message
    x, y = result.final("x"), result.final("y")
    assert math.hypot(x - 10.0, y + 5.0) < 0.05
    # more than one revolution of a 1e6-tick wheel: its count passed 1e6
    assert max(abs(result.final("phi_left")), abs(result.final("phi_right"))) > 2 * math.pi



def _unstable_copy(tmp_path, name: str, old: str, new: str):
    text = (ROOT / "designs" / "seed" / f"{name}.toml").read_text()
    assert old in text
    path = tmp_path / f"{name}.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def _implemented_closed_loop_poles(design, name: str) -> np.ndarray:
    """The oracle: python-control's closed loop of the design's implemented loop."""
    import control as ct

    from toolbox.analysis.loops import design_loops

    loop = design_loops(design)[name].implemented
    return ct.poles(ct.feedback(loop, np.eye(loop.ninputs)))


def test_simulate_warns_once_when_the_implemented_loop_is_unstable_but_completes(tmp_path,
                                                                                  capsys):
    """kp = 400 on the seed car: a closed-loop pole just beyond z = -1, but the 5 N m torque
    limit bounds the run, which completes. One warning line names the loop and its poles, the
    summary says it, and the exit status is 0 (the run completed; check is what fails it)."""
    from toolbox.cli import main

    path = _unstable_copy(tmp_path, "ackermann_speed", "\nkp = 2.0\n", "\nkp = 400.0\n")
    poles = _implemented_closed_loop_poles(load_design(path), "speed")
    assert np.max(np.abs(poles)) > 1  # unstable by python-control's reckoning
    assert main(["simulate", str(path)]) == 0
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("toolbox simulate: warning: ")
    assert "loop speed is UNSTABLE as implemented (closed-loop poles -1.00" in err[0]
    assert "completed 5 s" in captured.out.splitlines()[0]
    line = next(ln for ln in captured.out.splitlines() if ln.strip().startswith("closed loop"))
    assert "UNSTABLE as implemented: loop speed, poles -1.00" in line
    assert "bounded by the limits" in line
    # the stable seed design: no warning, no such line
    assert main(["simulate", str(ROOT / "designs" / "seed" / "ackermann_speed.toml")]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and "UNSTABLE" not in captured.out


def test_a_diverged_run_exits_1_and_keeps_its_outputs(tmp_path, capsys):
    """kp = 40 on the seed wheels: the 2x2 loop is unstable and the run diverges. Exit 1, as
    for a failing requirement (README, exit status: a reported run that fails), not 2 (the file
    is valid, and the CSV of the run up to the divergence is written) nor 3."""
    from toolbox.cli import main

    path = _unstable_copy(tmp_path, "diffdrive_wheel_speed", "kp = 1.0", "kp = 40.0")
    assert np.max(np.abs(_implemented_closed_loop_poles(load_design(path), "wheels"))) > 1
    csv = tmp_path / "run.csv"
    assert main(["simulate", str(path), "--csv", str(csv)]) == 1
    captured = capsys.readouterr()
    assert "stopped at t = " in captured.out and "diverged" in captured.out
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "loop wheels is UNSTABLE as implemented" in err[0]
    assert "the run diverged" in err[0]
    rows = csv.read_text().splitlines()
    assert rows[0].startswith("t,") and 1 < len(rows) < 20


def test_the_mpc_runs_no_pid_loop_so_no_instability_is_claimed():
    from toolbox.workflows.run import unstable_loops

    design = load_design(ROOT / "designs" / "compare" / "f1tenth_point.toml")
    assert design.controller == "mpc"
    hot = replace(design, speed_pid=replace(design.speed_pid, kp=1e4))
    assert unstable_loops(replace(hot, controller="polar_pid"))[0][0] == "speed"
    assert unstable_loops(hot) == ()


def test_a_short_run_compiles_nothing_and_uses_what_is_cached(seed_designs, monkeypatch,
                                                              tmp_path):
    """Compiling a chunk pays only for long runs (``COMPILE_MIN_STEPS``): a short run on an
    empty cache writes no file and runs interpreted; once a long run has compiled the chunk,
    the short run loads it. The oracle: both short runs' data equal, bit for bit."""
    from toolbox.sim.simulator import COMPILE_MIN_STEPS

    monkeypatch.setenv("WMR_TOOLBOX_CACHE", str(tmp_path))
    design = seed_designs["diffdrive_trajectory"]
    assert design.simulation.duration / design.simulation.dt < COMPILE_MIN_STEPS
    cold = simulate(design.closed_loop(), design.simulation.duration)
    assert not list(tmp_path.glob("*.so")) and "compiled" not in cold.meta["engine"]
    simulate(design.closed_loop(), design.simulation.duration, expected_steps=COMPILE_MIN_STEPS)
    assert list(tmp_path.glob("closed_loop_run*.so"))
    warm = simulate(design.closed_loop(), design.simulation.duration)
    assert "compiled C" in warm.meta["engine"]
    np.testing.assert_array_equal(warm.data, cold.data)
