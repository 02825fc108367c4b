"""Self-check tolerances scaled to what is compared (issue 21: "False FAIL from rounding").

Two false FAILs, reproduced: the Kobuki's continuous 2x2 disk margin (2, a limit at both ends of
the axis, "analytic 2, dense sweep 2": 2.0000011670 against 2.0000011617 with a fixed 1e-9; the
closed form of mu cancelled where the two singular values of S - I/2 meet), and a 35 m wheel's
phase margin read at a phase extremum ("analytic 172.835 deg, sweep 172.835", 4.1e-6 deg apart
while the two grid neighbours read alike). Tolerances now: the larger step to a grid neighbour
plus the rounding of the realisation (16 n eps cond(V), ``FrequencyResponse.rounding``) and of
z = 1 (``rounding_near_one``); messages print as many digits as tell two values apart.
A planted disagreement just beyond a tolerance still FAILs; just inside it passes.
"""

from __future__ import annotations

import math
import os
from dataclasses import replace

import numpy as np
import pytest
from random_robots import N_UNITS, robot_from
from test_nyquist_point import mu_oracle

from toolbox.analysis.freqresp import FrequencyResponse
from toolbox.analysis.loops import diffdrive_loops
from toolbox.analysis.margins import (
    characteristic_frequencies,
    frequency_grid,
    half_sensitivity,
    margins,
    mimo_disk_margin,
    mu2,
)
from toolbox.analysis.mimo_selfcheck import mimo_check, sweep_rtol
from toolbox.analysis.selfcheck import SelfCheck, self_check, shown, sweep_items
from toolbox.controllers.pid import PIDGains
from toolbox.model.params import DiffDriveParams

KOBUKI = "tests/data/kobuki_step_kp4.toml"
# the robot of the 35 m false FAIL (drawn by random_robots with the radii set to 35 m)
BIG_WHEEL = DiffDriveParams(0.7447900548393934, 0.3596232123920551, 0.002852793342141581,
                            0.395383036126069, 35.0, 35.0, 0.08143401534074056, 35.0, 35.0,
                            0.5978327228838377, 4096)
BIG_WHEEL_GAINS = PIDGains(4.8159663347779474e-05, 7.229054595258612e-07, 0.0)
BIG_WHEEL_DT = 0.0052378822803799885


def _item(check, name):
    return next(i for i in check.items if i.name == name)


def test_shown_never_prints_two_values_alike():
    # the pair, which printed "analytic 2, dense sweep 2"
    assert (shown(2.0000011670, 2.0000011617), shown(2.0000011617, 2.0000011670)) == \
        ("2.00000117", "2.00000116")
    for x, y in ((172.835, 172.835 + 4.1e-6), (1.0, 1.0 + 2e-16), (1e-300, 1.0000001e-300)):
        assert shown(x, y) != shown(y, x)
        assert float(shown(x, y)) == pytest.approx(x, rel=1e-6)
    assert shown(1.5, 1.5) == "1.5"
    assert shown(math.inf, 2.0) == "inf"


def test_mu2_is_accurate_where_the_two_singular_values_meet():
    """Oracle: min over d of numpy's SVD (test_nyquist_point.mu_oracle). Near M = I/2 (a PI
    loop's ends) the former closed form lost half the digits (1e-9)."""
    rng = np.random.default_rng(5)
    worst = 0.0
    for i in range(300):
        m = (rng.normal(size=(2, 2)) + 1j * rng.normal(size=(2, 2))) * 10 ** rng.uniform(
            -3, 3, (2, 2))
        if i % 3 == 0:
            m = 0.5 * np.eye(2) + 10 ** rng.uniform(-12, -6) * m
        if i % 5 == 0:
            m[0, 1] = 0.0
        worst = max(worst, abs(float(mu2(m)) / mu_oracle(m) - 1))
    assert worst < 1e-11


def test_kobuki_kp4_passes_its_self_check_and_a_planted_error_fails():
    from toolbox.analysis.loop_analysis import analyse_loops
    from toolbox.design import load_design

    analyses = analyse_loops(load_design(KOBUKI))
    for name, la in analyses.items():
        assert la.selfcheck_ok, (name, la.selfcheck_failures())
    ss = load_wheels()
    corners = characteristic_frequencies(ss)
    alpha, _ = mimo_disk_margin(ss, frequency_grid(ss, 100, frequencies=corners))
    dense = frequency_grid(ss, 1000, frequencies=corners)
    swept, w_swept = mimo_disk_margin(ss, dense)
    # oracle: the supremum of mu is the limit 1/2 at omega -> 0 (S -> 0, the integrators) and
    # omega -> inf (S -> I), so the margin is 2 to the grid's reach
    assert alpha == pytest.approx(2.0, rel=1e-7)
    low = np.linalg.inv(np.eye(2) + FrequencyResponse(ss).point(dense[0])) - 0.5 * np.eye(2)
    assert swept == pytest.approx(1 / mu_oracle(low), rel=1e-9)
    rtol = sweep_rtol(ss, w_swept)
    assert 0 < rtol < 1e-11  # 16 n eps cond(V): a well-conditioned realisation
    item = _item(mimo_check(ss, alpha, dense), "multivariable disk margin (sweep)")
    assert item.ok and "tolerance" in item.detail
    # planted: just beyond the tolerance FAILs, just inside passes
    beyond = _item(mimo_check(ss, swept * (1 + 3 * rtol), dense),
                   "multivariable disk margin (sweep)")
    inside = _item(mimo_check(ss, swept * (1 + 0.5 * rtol), dense),
                   "multivariable disk margin (sweep)")
    assert not beyond.ok and inside.ok
    numbers = beyond.detail.split("analytic ")[1].split(" (")[0].split(", dense sweep ")
    assert numbers[0] != numbers[1]  # the message shows the difference


def load_wheels():
    from toolbox.analysis.loops import loop_of
    from toolbox.design import load_design

    return loop_of(load_design(KOBUKI), "wheels").continuous_ss


def test_a_35_m_wheel_phase_margin_at_a_phase_extremum_passes_and_a_planted_error_fails():
    ss = diffdrive_loops(BIG_WHEEL, BIG_WHEEL, BIG_WHEEL_GAINS, BIG_WHEEL_DT, "rk4", 7,
                         "ideal")["wheel_left"].continuous_ss
    m = margins(ss)
    # oracle: the closed form of the phase at the crossover, from the transfer function's
    # poles and zeros (numpy roots of scipy's ss2tf), 177 deg with the phase lead at its peak
    tf = ss.to_tf()
    num, den = np.asarray(tf.num[0][0]), np.asarray(tf.den[0][0])
    wc = m.gain_crossover_rad_s
    lw = np.polyval(num, 1j * wc) / np.polyval(den, 1j * wc)
    assert abs(lw) == pytest.approx(1.0, rel=1e-9)
    assert m.phase_margin_deg == pytest.approx(np.degrees(np.angle(lw)) % 360 - 180, abs=1e-6)
    check = _sweep(ss, m)
    assert _item(check, "phase margin (sweep)").ok
    assert _item(check, "gain crossover (sweep)").ok
    tol = _item(check, "phase margin (sweep)").tolerance
    assert tol < 1e-4  # the neighbour step at the extremum, 8e-6 deg
    for delta in (2 * tol, -2 * tol):
        bad = _sweep(ss, replace(m, phase_margin_deg=m.phase_margin_deg + delta))
        item = _item(bad, "phase margin (sweep)")
        assert not item.ok
        analytic, sweep = item.detail.split("analytic ")[1].split(" deg, sweep ")
        assert analytic != sweep.split(" ")[0]


def _sweep(ss, m) -> SelfCheck:
    """The sweep items alone (the pole checks are not what these tolerances are about)."""
    return SelfCheck(tuple(sweep_items(ss, m)))


def _siso_views(robot):
    loops = robot.loops()
    for name, loop in loops.items():
        if loop.channels == 1:
            yield name, "continuous", loop.continuous_ss
            yield name, "implemented", loop.implemented_ss


SWEEP_ITEMS = ("gain crossover (sweep)", "phase margin (sweep)", "gain margin (sweep)",
               "modulus margin (sweep)", "disk margin (sweep)", "gain crossovers (sweep)")


def test_random_robots_have_no_false_sweep_fail_and_planted_errors_fail():
    """Random robots (tests/random_robots.py: masses 0.1-5000 kg, frictions 1e-3-1e2, periods
    1e-4-0.05 s, both kinds, three encoders) with wheel radii from 0.01 to 50 m: every sweep
    item of every single-loop view and the 2x2 sweep pass; the phase margin, the gain margin
    and the 2x2 disk margin moved beyond their tolerances (2x, 3x) FAIL. 6 robots by default
    (~5 s), WMR_TOLERANCE_SAMPLES for more (200 checked, 0 false FAILs)."""
    rng = np.random.default_rng(2121)
    samples = int(os.environ.get("WMR_TOLERANCE_SAMPLES", "6"))
    planted = 0
    for _ in range(samples):
        u = list(rng.random(N_UNITS))
        robot = robot_from(u)
        radius = float(10 ** rng.uniform(-2, math.log10(50)))
        if robot.kind == "diffdrive":
            true = robot.true.with_values(traction_radius_left=radius,
                                          traction_radius_right=radius,
                                          encoder_radius_left=radius,
                                          encoder_radius_right=radius)
        else:
            true = replace(robot.true, traction_radius=radius)
        robot = replace(robot, true=true, nominal=true)
        for name, basis, ss in _siso_views(robot):
            m = margins(ss)
            if not m.stable:
                continue
            check = _sweep(ss, m)
            for item in check.items:
                if item.name in SWEEP_ITEMS:
                    assert item.ok, (robot.describe(), name, basis, item)
            # planted: just beyond each tolerance (2x) FAILs
            if math.isfinite(m.phase_margin_deg):
                tol = _item(check, "phase margin (sweep)").tolerance
                assert tol < 5.0, (robot.describe(), name, basis)  # still a real check
                for sign in (1, -1):
                    bad = _sweep(ss, replace(m, phase_margin_deg=m.phase_margin_deg
                                             + sign * (2 * tol + 1e-9)))
                    assert not _item(bad, "phase margin (sweep)").ok, robot.describe()
                planted += 1
            if math.isfinite(m.gain_margin) and m.phase_crossover_rad_s > 0:
                tol = _item(check, "gain margin (sweep)").tolerance
                bad = _sweep(ss, replace(m, gain_margin=m.gain_margin * math.exp(2 * tol
                                                                                 + 1e-9)))
                assert not _item(bad, "gain margin (sweep)").ok, robot.describe()
        if robot.kind == "diffdrive":
            for basis in ("continuous_ss", "implemented_ss"):
                ss = getattr(robot.loops()["wheels"], basis)
                if half_sensitivity(ss) is None:
                    continue
                corners = characteristic_frequencies(ss)
                alpha, _ = mimo_disk_margin(ss, frequency_grid(ss, 100, frequencies=corners))
                dense = frequency_grid(ss, 1000, frequencies=corners)
                chk = mimo_check(ss, alpha, dense)
                if chk.items[0].name == "closed loop":
                    continue
                assert _item(chk, "multivariable disk margin (sweep)").ok, robot.describe()
                swept, w_swept = mimo_disk_margin(ss, dense)
                rtol = sweep_rtol(ss, w_swept)
                far = _item(mimo_check(ss, swept * (1 + 3 * rtol), dense),
                            "multivariable disk margin (sweep)")
                assert not far.ok, robot.describe()
    assert planted >= samples


def test_the_35_m_wheel_passes_every_self_check():
    """The same robot's other false FAILs, from closed-loop poles: at loop gain 1e-6 the omega
    loop's integrator pole sits 3e-16 of the fastest pole from s = 0 (within rounding: not
    "UNSTABLE"), and a crossover at 2.5e-9 rad/s, 3e-10 of the fastest pole, is beyond what
    the Kronecker forms resolve (the sweep still checks it)."""
    loops = diffdrive_loops(BIG_WHEEL, BIG_WHEEL, BIG_WHEEL_GAINS, BIG_WHEEL_DT, "rk4", 7,
                            "ideal")
    for name in ("wheel_left", "v", "omega"):
        for ss in (loops[name].continuous_ss, loops[name].implemented_ss):
            m = margins(ss)
            check = self_check(ss, m)
            assert check.ok, (name, ss.dt, check.failures())
    # just outside rounding a pole on the wrong side is still unstable
    from toolbox.analysis.selfcheck import _stable_or_unresolved

    assert _stable_or_unresolved(np.diag([-8.2, 1e-16]), False)  # 1.2e-17 of the fastest
    assert not _stable_or_unresolved(np.diag([-8.2, 1e-7]), False)  # 1.2e-8 of it
    assert not _stable_or_unresolved(np.diag([-8.2, 0.0, 1e-4]), False)
