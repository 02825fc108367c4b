"""Batched loops and margins against the one-robot analysis (``design_loops``, ``margins``),
on random robots and gains far from the shipped ones."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from toolbox.analysis.loops import design_loops
from toolbox.analysis.margins import margins, mimo_disk_margin, on_axis
from toolbox.controllers.pid import PIDGains
from toolbox.design.schema import Design, SimulationSettings
from toolbox.model.params import AckermannParams, DiffDriveParams, Robot
from toolbox.robust.batched_loops import ackermann_loop_stacks, diffdrive_loop_stacks
from toolbox.robust.batched_margins import mimo_disk_margins, siso_margins
from toolbox.sim.references import CarSpeedReference, WheelSpeedReference
from toolbox.workflows.check import check_design

KEYS = ("gain_margin_db", "phase_margin_deg", "delay_margin_s", "modulus_margin",
        "disk_margin")
# The batched values use another (shared) frequency grid and bisection / golden section
# where the one-loop analysis uses Brent's method: both converge to the same crossing or
# extremum to rounding, so 1e-8 relative leaves ample room (measured: below 1e-13).
RTOL = 1e-8


def _diff_robot(rng, scale: float) -> DiffDriveParams:
    return DiffDriveParams(
        mass=scale * rng.uniform(0.5, 2), body_radius=rng.uniform(0.05, 0.5),
        lin_friction=scale * rng.uniform(0.1, 3), ang_friction=scale * rng.uniform(0.01, 1),
        traction_radius_left=rng.uniform(0.02, 0.1), traction_radius_right=rng.uniform(0.02, 0.1),
        torque_arm=rng.uniform(0.05, 0.4), encoder_radius_left=rng.uniform(0.02, 0.05),
        encoder_radius_right=rng.uniform(0.02, 0.05), encoder_wheelbase=rng.uniform(0.2, 0.8),
        encoder_ticks=1024, com_offset_x=rng.uniform(-0.05, 0.05),
        com_offset_y=rng.uniform(-0.05, 0.05))


def _columns(robots, names):
    cols = {k: np.array([float(getattr(r, k)) for r in robots]) for k in names}
    if "iz" in names:
        cols["iz"] = np.array([r.iz for r in robots])
    return cols


def _agree(batched: float, ref: float, what: str) -> None:
    if math.isinf(ref) or math.isinf(batched):
        assert batched == ref, what
    elif "disk" in what and abs(ref - 2) < 1e-6:
        # a disk margin of 2 is |S - 1/2| -> 1/2 at omega -> 0 (an integrator) or infinity; the
        # one-loop analysis takes those limits, the batched grid only approaches them (to 1e-5)
        assert batched == pytest.approx(ref, abs=1e-5), what
    else:
        assert batched == pytest.approx(ref, rel=RTOL, abs=1e-12), what


@pytest.mark.parametrize(("integrator", "encoder", "scale", "gains", "delay"), [
    ("seed", "seed", 1.0, PIDGains(1.0, 5.0, 0.0), "none"),
    ("rk4", "counter", 30.0, PIDGains(20.0, 100.0, 0.05), "none"),
    ("rk4", "seed", 0.05, PIDGains(0.05, 0.2, 0.0), "none"),
    ("rk4", "counter", 30.0, PIDGains(20.0, 100.0, 0.05), "period"),
    ("seed", "seed", 1.0, PIDGains(1.0, 5.0, 0.0), "period"),
])
def test_diffdrive_batched_margins_equal_the_one_loop_analysis(integrator, encoder, scale,
                                                               gains, delay):
    rng = np.random.default_rng(11)
    dt = 0.005
    nominal = _diff_robot(rng, scale)
    trues = [_diff_robot(rng, scale) for _ in range(12)]
    names = ("mass", "iz", "lin_friction", "ang_friction", "traction_radius_left",
             "traction_radius_right", "torque_arm", "encoder_radius_left",
             "encoder_radius_right", "encoder_wheelbase", "com_offset_x", "com_offset_y")
    stacks = diffdrive_loop_stacks(_columns(trues, names), nominal, gains, dt, integrator, 4,
                                   encoder, 1 if delay == "period" else 0)
    results = {name: [siso_margins(s) for s in pair] for name, pair in stacks.items()
               if name != "wheels"}
    mimo = [mimo_disk_margins(s) for s in stacks["wheels"]]
    for i, true in enumerate(trues):
        design = Design(path=None, name="t", description="", mode="accurate",
                        robot=Robot(nominal, true),
                        simulation=SimulationSettings(dt, 1.0, integrator, 4, (0, 0, 0)),
                        encoder=encoder, reference=WheelSpeedReference(1, 1), wheel_pid=gains,
                        compute_delay=delay)
        loops = design_loops(design)
        for name, pair in results.items():
            for basis, ss in enumerate((loops[name].continuous_ss, loops[name].implemented_ss)):
                np.testing.assert_allclose(stacks[name][basis].a[i], ss.a, rtol=1e-12,
                                           atol=1e-12 * np.abs(ss.a).max())
                ms = margins(ss)
                for key in KEYS:
                    _agree(pair[basis][key][i], getattr(ms, key), f"{name} {basis} {key}")
                assert bool(pair[basis]["stable"][i]) == ms.stable
        for basis, ss in enumerate((loops["wheels"].continuous_ss,
                                    loops["wheels"].implemented_ss)):
            alpha, _ = mimo_disk_margin(ss)
            _agree(mimo[basis][i], alpha, f"wheels {basis} multivariable disk margin")


@pytest.mark.parametrize(("integrator", "delay"), [("seed", "none"), ("rk4", "none"),
                                                  ("rk4", "period")])
def test_ackermann_batched_margins_equal_the_one_loop_analysis(integrator, delay):
    rng = np.random.default_rng(4)
    trues = [AckermannParams(rng.uniform(1, 500), rng.uniform(0.01, 20), rng.uniform(0.01, 0.5),
                             rng.uniform(0.1, 3)) for _ in range(16)]
    gains = PIDGains(3.0, 4.0, 0.01)
    dt = 0.002
    stacks = ackermann_loop_stacks(_columns(trues, ("mass", "lin_friction", "traction_radius",
                                                    "wheelbase")), gains, dt, integrator, 3,
                                   1 if delay == "period" else 0)
    res = [siso_margins(s) for s in stacks["speed"]]
    for i, true in enumerate(trues):
        design = Design(path=None, name="t", description="", mode="accurate",
                        robot=Robot(true, true),
                        simulation=SimulationSettings(dt, 1.0, integrator, 3, (0, 0, 0)),
                        encoder="counter", reference=CarSpeedReference(1, 0), speed_pid=gains,
                        compute_delay=delay)
        loop = design_loops(design)["speed"]
        for basis, ss in enumerate((loop.continuous_ss, loop.implemented_ss)):
            ms = margins(ss)
            for key in KEYS:
                _agree(res[basis][key][i], getattr(ms, key), f"speed {basis} {key}")


def test_an_unstable_sample_is_flagged_as_check_flags_it(tmp_path):
    """A huge gain destabilises the discrete loop: both views call it unstable."""
    from test_sweep import monotone_design

    from toolbox.design import load_design
    from toolbox.robust.evaluate import Evaluator

    design = load_design(monotone_design(tmp_path, kp=2.0))
    ev = Evaluator(design)
    # a very light car: the fixed gain is far too high for it at dt = 1 ms
    res = ev.evaluate(np.array([[0.001], [10.0]]))
    light = dataclasses.replace(design, robot=dataclasses.replace(
        design.robot, true=dataclasses.replace(design.robot.true, mass=0.001)))
    ref = {r.name: r for r in check_design(light).requirements}
    assert res["speed.implemented.stable"][0] == ref["speed.implemented.stable"].value > 0
    assert not res["speed.implemented.phase_margin_deg:ok"][0]
    assert res["speed.implemented.stable"][1] == 0


def test_points_on_the_unit_circle_are_numpy_s_complex_exponential():
    """``on_circle`` (cos and sin filled in place) against np.exp(1j theta), the oracle: the
    same doubles (bit for bit) over angles from 1e-12 to 1e4 rad, both signs, and NaN/inf."""
    from toolbox.robust.batched_margins import on_circle

    rng = np.random.default_rng(2)
    theta = np.concatenate([rng.choice([-1, 1], 4000) * 10 ** rng.uniform(-12, 4, 4000),
                            [0.0, np.pi, np.nan, np.inf, -np.inf]]).reshape(5, -1)
    with np.errstate(invalid="ignore"):  # inf: NaN either way
        got, want = on_circle(theta), np.exp(1j * theta)
    assert got.shape == want.shape
    np.testing.assert_array_equal(got, want)


def _grids_row_by_row(lam, dt, per_decade, mimo=False):
    """The oracle: each sample's grid as ``margins.frequency_grid`` forms it, np.logspace per
    row, then the filtering of ``margins`` / ``mimo_disk_margin``."""
    rows = []
    for poles in lam:
        if dt > 0:
            nz = poles[np.abs(poles) > 0].astype(complex)
            with np.errstate(divide="ignore"):
                corners = np.abs(np.log(nz)) / dt
            top = math.pi / dt
        else:
            corners, top = np.abs(poles), None
        corners = corners[corners > 1e-9]
        lo = (corners.min() if corners.size else 1.0) * 1e-3
        hi = top if top is not None else (corners.max() if corners.size else 1.0) * 1e3
        lo = min(lo, hi * 1e-6)
        w = np.logspace(math.log10(lo), math.log10(hi),
                        max(200, int(per_decade * math.log10(hi / lo))))
        if dt > 0:  # margins.frequency_grid's end: exactly pi/dt, then the one grid rule
            w[-1] = math.pi / dt
        w = on_axis(w, dt)
        rows.append(w)
    return rows


@pytest.mark.parametrize("dt, mimo", [(0.0, False), (0.01, False), (0.002, True), (1e-4, False),
                                     (0.02, True), (0.004, False)])
def test_the_stacked_grids_are_each_sample_s_logspace(dt, mimo):
    """All samples' grids formed at once equal np.logspace per sample (bit for bit, the same
    lengths), on poles from integrators (z = 1, s = 0) to fast and complex ones."""
    from toolbox.robust.batched_margins import _grids

    rng = np.random.default_rng(4)
    n, k = 40, 5
    s = -(10 ** rng.uniform(-4, 3, (n, k))) + 1j * rng.normal(size=(n, k)) * 10 ** rng.uniform(
        -3, 2, (n, k))
    s[::7, 0] = 0.0  # integrators
    s[::5, :] = 0.0  # a sample with no corner at all
    lam = np.exp(s * dt) if dt else s
    grid, lengths = _grids(lam, dt, 500, mimo)
    for i, row in enumerate(_grids_row_by_row(lam, dt, 500, mimo)):
        assert lengths[i] == row.size
        np.testing.assert_array_equal(grid[i, :row.size], row)
        assert np.all(np.isnan(grid[i, row.size:]))
