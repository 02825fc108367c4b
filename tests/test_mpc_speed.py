"""The condensed real-time iteration (qp_solver = "daqp"): same QP step, same closed loop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import ROOT
from tests_helpers import assert_tight_ackermann_limits_hold

from toolbox.design import load_design
from toolbox.mpc import simulate_mpc
from toolbox.mpc.ocp import Ocp
from toolbox.mpc.rti import RtiSolver

COMPARE = ROOT / "designs" / "compare"


def _tight(settings):
    """The tight Ackermann limits of test_mpc: speed bounds and a steering-rate limit make
    general rows in the condensed QP (state bounds, rate rows with delta_prev)."""
    limits = dataclasses.replace(settings.limits, torque=2.0, steering=math.radians(30.0),
                                 steering_rate=math.radians(90.0), speed_min=-0.4,
                                 speed_max=0.4)
    weights = dataclasses.replace(settings.weights, steering_rate=0.01)
    return dataclasses.replace(settings, limits=limits, weights=weights)


@pytest.mark.parametrize(("name", "tight"), [("ackermann_polar", False),
                                             ("ackermann_polar", True),
                                             ("diffdrive_point", False)])
def test_condensed_step_equals_the_sparse_step(name, tight):
    """Oracle: the multiple-shooting QP of the same RTI step solved by HPIPM (sparse,
    interior point). Eliminating the states changes neither the QP's unique solution nor
    (up to the 1e-8 regularisation, placed on du only here) its data. HPIPM stays off weakly
    active bounds by its tolerance (measured up to 9e-8 here), DAQP lands on them: 1e-6.
    (qrqp is no oracle here: on the speed-bounded QP it returned a step 3.8 away from both.)"""
    path = ROOT / "tests" / "data" / "ackermann_mpc.toml" if name == "ackermann_polar" \
        else COMPARE / f"{name}.toml"
    design = load_design(path)
    settings = dataclasses.replace(design.mpc, horizon=8)
    if tight:
        settings = _tight(settings)
    ocp = Ocp(design.robot.nominal, settings)
    if design.kind == "ackermann":
        x0 = np.array([0.1, 0.0, 0.2, 0.35, 0.1][: ocp.nx])
    else:
        x0 = np.array([0.1, 0.05, 0.2, 0.3, 0.5])
    ref = np.tile([0.5, 0.5, 0.0], ocp.horizon + 1)
    guess = ocp.initial_guess(x0)
    guess[ocp.u_index(0)] = [1.0, 0.2]
    sparse = RtiSolver(ocp, "hpipm").solve(guess, x0, ref)
    dense = RtiSolver(ocp, "daqp").solve(guess, x0, ref)
    assert sparse.ok and dense.ok
    np.testing.assert_allclose(dense.w, sparse.w, rtol=1e-7, atol=1e-6)


def test_compiled_condensed_step_equals_the_interpreted_one(tmp_path, monkeypatch):
    """Oracle: the interpreted condensed step; compiled with -ffp-contract=off the same
    operations run in the same order (1e-12 for the QP solver's rounding on the same data).
    A horizon of 3 keeps the compile short; the cache goes to a temporary folder."""
    monkeypatch.setenv("WMR_TOOLBOX_CACHE", str(tmp_path))
    design = load_design(COMPARE / "ackermann_polar.toml")
    ocp = Ocp(design.robot.nominal, dataclasses.replace(design.mpc, horizon=3))
    x0 = np.array([0.1, -0.05, 0.3, 0.4, 0.0])[: ocp.nx]
    ref = np.tile([0.5, 0.5, 0.0], 4)
    guess = ocp.initial_guess(x0)
    plain = RtiSolver(ocp, "daqp").solve(guess, x0, ref)
    compiled = RtiSolver(ocp, "daqp", jit=True).solve(guess, x0, ref)
    assert plain.ok and compiled.ok
    assert list(tmp_path.glob("condensed_qp_data_*.so"))
    np.testing.assert_allclose(compiled.w, plain.w, rtol=0, atol=1e-12)


def test_condensed_closed_loop_keeps_the_tight_constraints():
    """The same checks as test_mpc's tight-constraint test, with qp_solver = "daqp": every
    command within its bound (clipped and bounded by the QP), steering steps <= rate * T
    (1e-9 rounding), true speed <= 0.4 m/s + 1e-3 (seed-Euler plant vs RK4 prediction),
    final error < 5 mm, no fallback."""
    design = load_design(COMPARE / "ackermann_polar.toml")
    mpc = dataclasses.replace(_tight(design.mpc), qp_solver="daqp")
    assert_tight_ackermann_limits_hold(simulate_mpc(dataclasses.replace(design, mpc=mpc)))


@pytest.mark.parametrize("name", ["ackermann_polar", "diffdrive_point"])
def test_condensed_closed_loop_reaches_the_target(name):
    """qp_solver = "daqp" on the shipped point designs: no fallback, final error (as the
    controller reads the pose) below 1 mm, as the issue asks of the MPC."""
    design = load_design(COMPARE / f"{name}.toml")
    design = dataclasses.replace(design, mpc=dataclasses.replace(design.mpc,
                                                                 qp_solver="daqp"))
    result = simulate_mpc(design)
    assert {e["source"] for e in result.meta["controller_log"]} == {"mpc"}
    x, y = ("x_odo", "y_odo") if design.kind == "diffdrive" else ("x", "y")
    assert math.hypot(result.final(x) - result.final("x_ref"),
                      result.final(y) - result.final("y_ref")) < 1e-3


def test_a_nan_measurement_is_a_failed_solve_not_an_exception():
    """CasADi's QP interfaces raise on NaN bounds; the solver must report a failure (the
    controller then falls back) instead."""
    design = load_design(COMPARE / "ackermann_polar.toml")
    ocp = Ocp(design.robot.nominal, dataclasses.replace(design.mpc, horizon=4))
    x0 = np.array([0.1, 0.0, np.nan, 0.2, 0.0])[: ocp.nx]
    ref = np.tile([0.5, 0.5, 0.0], 5)
    for qp in ("daqp", "hpipm"):
        out = RtiSolver(ocp, qp).solve(ocp.initial_guess(np.zeros(ocp.nx)), x0, ref)
        assert not out.ok and out.status == "non_finite"


def test_one_compiled_file_serves_designs_that_differ_only_in_numbers(tmp_path, monkeypatch):
    """The condensed data take every design number as an input (theta): a second design
    with other weights, limits and mass loads the same compiled file, and its compiled step
    equals its interpreted step (oracle; 1e-12 as above)."""
    monkeypatch.setenv("WMR_TOOLBOX_CACHE", str(tmp_path))
    design = load_design(COMPARE / "ackermann_polar.toml")
    base = dataclasses.replace(design.mpc, horizon=3)
    other = dataclasses.replace(
        base, weights=dataclasses.replace(base.weights, position=30.0, torque=0.01),
        limits=dataclasses.replace(base.limits, torque=1.5))
    nominal = dataclasses.replace(design.robot.nominal, mass=design.robot.nominal.mass * 1.3)
    x0 = np.array([0.1, -0.05, 0.3, 0.4, 0.0])  # nx = 5: delta_prev (steering-rate weight)
    ref = np.tile([0.5, 0.5, 0.0], 4)
    RtiSolver(Ocp(design.robot.nominal, base), "daqp", jit=True)
    files = sorted(tmp_path.glob("*.so"))
    ocp = Ocp(nominal, other)
    compiled = RtiSolver(ocp, "daqp", jit=True).solve(ocp.initial_guess(x0), x0, ref)
    assert sorted(tmp_path.glob("*.so")) == files
    plain = RtiSolver(ocp, "daqp").solve(ocp.initial_guess(x0), x0, ref)
    assert plain.ok and compiled.ok
    np.testing.assert_allclose(compiled.w, plain.w, rtol=0, atol=1e-12)
    first = RtiSolver(Ocp(design.robot.nominal, base), "daqp").solve(
        Ocp(design.robot.nominal, base).initial_guess(x0), x0, ref)
    assert np.max(np.abs(first.w - plain.w)) > 1e-3  # the numbers do act


def test_jit_auto_compiles_only_where_it_pays(tmp_path, monkeypatch):
    """``jit = "auto"`` compiles for runs of at least ``JIT_AUTO_MIN_SAMPLES`` samples (and
    for a controller on the robot, ``samples`` inf); the comparison of a shipped design runs a
    few hundred samples and writes nothing to an empty cache, and its numbers are those of the
    interpreted MPC (the oracle: the run with WMR_TOOLBOX_COMPILE=0, equal bit for bit)."""
    from toolbox import compiled
    from toolbox.mpc import simulate_mpc
    from toolbox.mpc.run import run_samples
    from toolbox.mpc.settings import JIT_AUTO_MIN_SAMPLES

    monkeypatch.setenv("WMR_TOOLBOX_CACHE", str(tmp_path))
    if compiled.compiler() is None:
        pytest.skip("no C compiler")
    design = load_design(COMPARE / "ackermann_polar.toml")
    mpc = design.mpc
    assert mpc.jit is None and run_samples(design) < JIT_AUTO_MIN_SAMPLES
    assert not mpc.resolved_jit(run_samples(design))
    assert mpc.resolved_jit(JIT_AUTO_MIN_SAMPLES) and mpc.resolved_jit()
    assert dataclasses.replace(mpc, jit=True).resolved_jit(1)
    assert not dataclasses.replace(mpc, jit=False).resolved_jit()
    run = simulate_mpc(design)
    assert not list(tmp_path.glob("*.so"))
    monkeypatch.setenv("WMR_TOOLBOX_COMPILE", "0")
    plain = simulate_mpc(design)
    np.testing.assert_array_equal(run.data, plain.data)


def test_the_mpc_s_numbers_do_not_depend_on_the_wall_clock(monkeypatch):
    """By default (``deadline = "measured"``) the RTI's iterations stop by the cap and the
    convergence test only: a budget of a microsecond gives the numbers of the default budget
    bit for bit, also with two busy processes beside it (the oracle: the quiet run). With
    ``deadline = "enforced"`` the same tiny budget stops every sample after one iteration."""
    import subprocess
    import sys

    from toolbox.mpc import simulate_mpc

    design = load_design(ROOT / "designs" / "robots" / "clearpath_jackal.toml")
    quiet = simulate_mpc(design)
    tiny = dataclasses.replace(design, mpc=dataclasses.replace(design.mpc, budget=1e-8))
    busy = [subprocess.Popen([sys.executable, "-c",
                              "import time\nt = time.time()\nwhile time.time() - t < 20: pass"])
            for _ in range(2)]
    try:
        loaded = simulate_mpc(tiny)
    finally:
        for p in busy:
            p.kill()
            p.wait()
    np.testing.assert_array_equal(loaded.data, quiet.data)
    # and what toolbox compare prints of it: every number but the measured times
    sys.path.insert(0, str(ROOT / "tests"))
    from same_outputs import stable

    from toolbox.workflows.compare import compare_design

    busy = [subprocess.Popen([sys.executable, "-c",
                              "import time\nt = time.time()\nwhile time.time() - t < 20: pass"])
            for _ in range(2)]
    try:
        loaded_json = stable(compare_design(tiny).to_json())
    finally:
        for p in busy:
            p.kill()
            p.wait()
    assert loaded_json == stable(compare_design(design).to_json())
    iterations = [e["iterations"] for e in quiet.meta["controller_log"]]
    assert max(iterations) > 1  # some samples iterate: a deadline would cut them
    enforced = dataclasses.replace(tiny, mpc=dataclasses.replace(tiny.mpc,
                                                                 deadline="enforced"))
    cut = simulate_mpc(enforced)
    assert {e["iterations"] for e in cut.meta["controller_log"]} == {1}
