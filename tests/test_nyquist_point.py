"""The Nyquist point belongs to every discrete grid (issue 21: "The Nyquist point is dropped").

``frequency_grid``'s top point was 10 ** log10(pi/dt), 1 ulp above pi/dt for many periods, and
the 2x2 disk margin's filter ``w <= pi/dt`` removed it: where mu peaks at z = -1 the margin was
overstated (the Jackal's MPC loop 0.47443 against 0.47428). The rule now: every discrete grid
ends exactly at pi/dt and every filter keeps it (``margins.on_axis``).

Oracle: mu(S - I/2) at z = -1 computed directly, S = (I + L(-1))^-1 by a dense solve and mu as
min over d of sigma_max(diag(d, 1) M diag(1/d, 1)) by numpy's SVD and a scalar search (Doyle's
two-block result): no code of the margin path. Tolerance 1e-9 relative: the search over log d
is quadratic at its minimum (xatol 1e-10 gives ~1e-14), the margin's own evaluation is a
modal or Schur form of a realisation with a small eigenvector condition number (< 1e3 here).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from toolbox.analysis.loops import diffdrive_loops
from toolbox.analysis.margins import frequency_grid, margins, mimo_disk_margin, on_axis
from toolbox.controllers.pid import PIDGains
from toolbox.model.params import DiffDriveParams

RTOL = 1e-9
# the seed's differential drive (designs/seed/diffdrive_wheel_speed.toml)
SEED_ROBOT = DiffDriveParams(1.0, 0.3, 0.9, 0.8, 0.04, 0.04, 0.4, 0.03, 0.03, 0.5, 4096)


def rounds_up(dt: float) -> bool:
    """Whether np.logspace's last point, 10 ** log10(pi/dt), lands above pi/dt."""
    top = math.pi / dt
    return bool(np.logspace(-3.0, math.log10(top), 50)[-1] > top)


def round_up_periods() -> list[float]:
    """Control periods whose pi/dt rounds up through log10 (found, not listed by hand)."""
    candidates = [1e-3 * k for k in range(1, 101)] + [1 / f for f in (30, 60, 120, 250, 400)]
    return [dt for dt in candidates if rounds_up(dt)]


def mu_oracle(m: np.ndarray) -> float:
    """mu of a 2x2 complex matrix for two scalar complex blocks: min_d sigma_max(D M D^-1)."""
    def sigma(log_d: float) -> float:
        d = math.exp(log_d)
        scaled = np.array([[m[0, 0], m[0, 1] * d], [m[1, 0] / d, m[1, 1]]])
        return float(np.linalg.svd(scaled, compute_uv=False)[0])

    res = minimize_scalar(sigma, bounds=(-40.0, 40.0), method="bounded",
                          options={"xatol": 1e-10})
    return min(float(res.fun), sigma(-40.0), sigma(40.0))


def nyquist_disk_margin(ss) -> float:
    """1 / mu(S - I/2) at z = -1, by a dense solve (the oracle)."""
    n = ss.a.shape[0]
    l_nyq = ss.c @ np.linalg.solve(-np.eye(n) - ss.a, ss.b) + ss.d
    eye = np.eye(2)
    return 1 / mu_oracle(np.linalg.inv(eye + l_nyq) - 0.5 * eye)


def seed_loop(dt: float, kp: float, ki: float):
    return diffdrive_loops(SEED_ROBOT, SEED_ROBOT, PIDGains(kp, ki, 0.0), dt, "seed", 1,
                           "seed")


def test_periods_that_round_up_exist_and_every_grid_ends_exactly_at_nyquist():
    periods = round_up_periods()
    assert len(periods) >= 10  # 0.004, 0.008, 0.02, ... (the case needs one)
    assert 0.02 in periods
    for dt in periods[:12]:
        ss = seed_loop(dt, 1.0, 5.0)["wheels"].implemented_ss
        for per_decade in (100, 500, 1000):
            w = frequency_grid(ss, per_decade)
            assert w[-1] == math.pi / dt  # exactly, not 1 ulp above
            assert np.all(np.diff(w) > 0)
        # a caller's grid without the point, or with points beyond it, gets it back
        w = frequency_grid(ss, 100)
        for grid in (w[:-3], np.append(w, [w[-1] * (1 + 1e-15), 2 * w[-1]])):
            kept = on_axis(grid, dt)
            assert kept[-1] == math.pi / dt and np.sum(kept == math.pi / dt) == 1
            assert np.all(kept[:-1] < math.pi / dt)


@pytest.mark.parametrize("dt", [0.0125, 0.02, 0.004])
def test_seed_encoder_loops_peaking_at_nyquist_get_the_nyquist_value(dt):
    """The seed's PI on the seed encoder (one step of measurement delay): mu peaks at
    z = -1 (before: 0.21818 at dt = 12.5 ms against 0.21525 at Nyquist)."""
    assert rounds_up(dt)
    ss = seed_loop(dt, 1.0, 5.0)["wheels"].implemented_ss
    oracle = nyquist_disk_margin(ss)
    alpha, w_peak = mimo_disk_margin(ss)
    assert alpha <= oracle * (1 + RTOL)
    if w_peak == math.pi / dt:
        assert alpha == pytest.approx(oracle, rel=RTOL)
    # a coarse grid or one that stops short of Nyquist: the same number
    short = frequency_grid(ss, 20)[:-7]
    assert mimo_disk_margin(ss, short)[0] <= oracle * (1 + RTOL)


def test_the_jackal_mpc_loop_peaks_at_nyquist():
    """The issue's case: the Jackal preset's MPC loop (dt = 0.1 s rounds up), 0.47443 before,
    mu at Nyquist gives 0.47428. Without the preset's compute delay: the loop with it, now
    broken with the controller's pending command inside, peaks at 16.5 rad/s instead."""
    import dataclasses

    from toolbox.analysis.mpc_margins import mpc_loop
    from toolbox.design import load_design

    design = load_design("designs/robots/clearpath_jackal.toml")
    design = dataclasses.replace(design, compute_delay="none",
                                 mpc=dataclasses.replace(design.mpc, compute_delay=False))
    ss = mpc_loop(design)
    assert rounds_up(ss.dt)
    oracle = nyquist_disk_margin(ss)
    alpha, w_peak = mimo_disk_margin(ss)
    assert w_peak == math.pi / ss.dt
    assert alpha == pytest.approx(oracle, rel=RTOL)
    assert alpha == pytest.approx(0.474283, abs=1e-6)


def test_random_seed_encoder_loops_never_exceed_their_nyquist_value():
    """Random robots (masses 0.1-5000 kg, frictions 1e-3-1e2, wheel radii 0.01-0.6 m, gains
    placing the crossover from 1e-3 to 0.9 of Nyquist) with the seed encoder, at periods that
    round up: the 2x2 disk margin, the SISO disk and modulus margins, and the batched robust
    path's margin, never above the value at z = -1; equal to it where the peak is there.
    30 robots by default (~3 s); WMR_NYQUIST_SAMPLES=400 for the issue's count."""
    import os
    import sys

    sys.path.insert(0, os.path.dirname(__file__))
    from random_robots import N_UNITS, robot_from

    from toolbox.robust.batched_loops import LoopStack
    from toolbox.robust.batched_margins import mimo_disk_margins

    periods = round_up_periods()
    rng = np.random.default_rng(21)
    samples = int(os.environ.get("WMR_NYQUIST_SAMPLES", "30"))
    at_nyquist = 0
    checked = 0
    for _ in range(samples):
        u = list(rng.random(N_UNITS))
        u[0], u[17] = 0.9, 0.0  # a differential drive, seed encoder
        robot = robot_from(u)
        dt = periods[int(rng.integers(len(periods)))]
        loops = diffdrive_loops(robot.true, robot.nominal, robot.gains, dt, robot.integrator,
                                robot.substeps, "seed")
        ss = loops["wheels"].implemented_ss
        if np.any(np.abs(np.linalg.eigvals(ss.closed_loop_a())) >= 1):
            continue
        checked += 1
        oracle = nyquist_disk_margin(ss)
        alpha, w_peak = mimo_disk_margin(ss)
        assert alpha <= oracle * (1 + RTOL), robot.describe()
        if w_peak == math.pi / dt:
            at_nyquist += 1
            assert alpha == pytest.approx(oracle, rel=RTOL), robot.describe()
        batched = float(mimo_disk_margins(LoopStack(ss.a[None], ss.b[None], ss.c[None],
                                                    ss.d[None], ss.dt))[0])
        assert batched <= oracle * (1 + RTOL), robot.describe()
        # the batched path refines an interior peak by golden section, this one by Brent: 7e-7
        # apart seen on a loop of disk margin 0.006 (400 robots)
        assert batched == pytest.approx(alpha, rel=1e-6), robot.describe()
        view = loops["wheel_left"].implemented_ss
        m = margins(view)
        l_nyq = complex((view.c @ np.linalg.solve(-np.eye(view.a.shape[0]) - view.a, view.b)
                         + view.d)[0, 0])
        assert m.modulus_margin <= abs(1 + l_nyq) * (1 + RTOL), robot.describe()
        assert m.disk_margin <= 1 / abs(1 / (1 + l_nyq) - 0.5) * (1 + RTOL), robot.describe()
    assert checked >= samples // 2
    assert at_nyquist >= 1  # the case the fix is about occurs in the sample
