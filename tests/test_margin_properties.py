"""Margins of random robots over orders of magnitude, against independent oracles.

The robots and the oracles are in ``random_robots.py`` (closed forms and python-control for the
continuous loops, closed-loop eigenvalues for the loops as implemented and for the common margins
of the 2x2 wheel loop). Hypothesis draws a fast subset here, derandomised so that CI is
repeatable; ``tests/margin_campaign.py`` runs thousands (see docs/requirements.md).
"""

from __future__ import annotations

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from random_robots import N_UNITS, check_robot, robot_from

UNITS = st.lists(st.floats(0.0, 1.0, allow_nan=False), min_size=N_UNITS, max_size=N_UNITS)


def _kind(u: list[float], kind: str) -> list[float]:
    return [0.25 if kind == "ackermann" else 0.75, *u[1:]]


@settings(max_examples=20, deadline=None, derandomize=True)
@given(u=UNITS)
def test_margins_of_random_cars(u):
    out = check_robot(robot_from(_kind(u, "ackermann")))
    assert not out.problems, out.problems
    assert out.counts["continuous vs closed form"] == 1  # the car's loop has a closed form


@settings(max_examples=12, deadline=None, derandomize=True)
@given(u=UNITS)
def test_margins_of_random_differential_drives(u):
    out = check_robot(robot_from(_kind(u, "diffdrive")))
    assert not out.problems, out.problems


def test_the_drawn_robots_span_the_ranges():
    # the unit-interval ends reach the ranges' ends (Hypothesis tries them first)
    lo = robot_from([0.0] * N_UNITS)
    hi = robot_from([1.0] * N_UNITS)
    assert lo.true.mass == 0.1 and abs(hi.true.mass / 5000 - 1) < 1e-12
    assert lo.true.lin_friction == 1e-3 and abs(hi.true.lin_friction / 1e2 - 1) < 1e-12
    assert lo.dt == 1e-4 and abs(hi.dt / 0.05 - 1) < 1e-12
    assert lo.kind == "ackermann" and hi.kind == "diffdrive"


@settings(max_examples=15, deadline=None, derandomize=True)
@given(u=UNITS)
@example(u=[0.5] * N_UNITS)  # symmetric: mirrored
def test_the_mirrored_wheel_loop_is_the_left_one_where_check_says_so(u):
    """``check`` takes the right wheel's analysis from the left one's when the robot is its own
    mirror image (``Loop.mirror_of``). The claim against the frequency responses of the two
    realisations, each by its own factoring at random points off the axis: the two transfer
    functions agree to rounding, 1e-9 relative plus what the conditioning of zI - A makes of
    the rounding (100 eps cond: a loop sampled fast against its slow plant puts both near
    z = 1, cond 3.5e6 and 3e-9 apart on one robot); and the analysis against the right loop's
    own margins (1e-9: two factorings of one L)."""
    import numpy as np

    from toolbox.analysis.freqresp import FrequencyResponse
    from toolbox.analysis.loop_analysis import _analyse
    from toolbox.analysis.margins import margins

    robot = robot_from(_kind(u, "diffdrive"))
    loops = robot.loops()
    mirrored = loops["wheel_right"].mirror_of == "wheel_left"
    assert mirrored or not robot.symmetric
    if not mirrored:
        return
    rng = np.random.default_rng(int(1e6 * u[1]))
    for basis in ("continuous_ss", "implemented_ss"):
        left, right = getattr(loops["wheel_left"], basis), getattr(loops["wheel_right"], basis)
        if left.is_discrete:
            points = np.exp(rng.uniform(-0.5, 0.5, 8) + 1j * rng.uniform(0, np.pi, 8))
        else:
            scale = float(np.max(np.abs(np.linalg.eigvals(left.a))))
            points = scale * (rng.uniform(0.1, 2, 8) + 1j * rng.uniform(-2, 2, 8))
        fl, fr = (FrequencyResponse(x).at_points(points, exact=True)[:, 0, 0]
                  for x in (left, right))
        n = left.a.shape[0]
        cond = np.array([max(np.linalg.cond(z * np.eye(n) - x.a) for x in (left, right))
                         for z in points])
        tol = 1e-9 + 100 * np.finfo(float).eps * cond
        assert np.all(np.abs(fl - fr) <= tol * np.abs(fr)), (basis, robot.describe())
    got = _analyse(loops)["wheel_right"]
    own = margins(loops["wheel_right"].implemented_ss)
    assert got.name == "wheel_right" and "right wheel" in got.description
    for key in ("gain_margin", "phase_margin_deg", "delay_margin_s", "disk_margin"):
        x, y = getattr(got.implemented, key), getattr(own, key)
        assert (x == y) or abs(x - y) <= 1e-9 * abs(y), (key, x, y, robot.describe())


@pytest.mark.parametrize("unit, value", [(14, 0.9), (16, 0.9)])
def test_a_robot_with_unequal_wheels_is_not_mirrored(unit, value):
    """Unequal true wheel radii (unit 14) or nominal encoder radii (unit 16): the two wheel loops
    differ (their responses by far more than rounding), and ``check`` analyses each."""
    import numpy as np

    from toolbox.analysis.freqresp import FrequencyResponse

    u = [0.5] * N_UNITS
    u[13] = u[15] = 0.1  # both asymmetries on; the unit under test sets their size
    u[14 if unit == 16 else 16] = 0.5  # the other one of size 0
    u[unit] = value
    loops = robot_from(u).loops()
    assert loops["wheel_right"].mirror_of is None
    left, right = loops["wheel_left"].continuous_ss, loops["wheel_right"].continuous_ss
    points = np.array([1j, 10j, 100j])
    fl, fr = (FrequencyResponse(x).at_points(points)[:, 0, 0] for x in (left, right))
    assert not np.allclose(fl, fr, rtol=1e-6, atol=0)


def test_a_crossover_far_below_the_sampling_rate_is_judged_within_its_rounding():
    """The long campaign's robot 2952 (seed 1): the omega loop crosses over at 1.06e-8 rad/s
    with dt = 4.2 ms (omega dt = 4.4e-11), where the realisation's A = I + dt A_delta carries
    eps / (omega dt) of relative rounding; the refined phase margin and the sweep's value there
    differed by 3e-6 deg and the self-check called it a disagreement. Within that rounding
    (``selfcheck.rounding_near_one``) it holds; the same check at omega dt near 1 stays as
    tight as before (1e-13 relative)."""
    import numpy as np

    from toolbox.analysis.margins import margins
    from toolbox.analysis.selfcheck import rounding_near_one, self_check

    rng = np.random.default_rng(1)
    for _ in range(2952):
        rng.random(N_UNITS)
    ss = robot_from(list(rng.random(N_UNITS))).loops()["omega"].implemented_ss
    m = margins(ss)
    assert m.gain_crossover_rad_s * ss.dt < 1e-10
    assert not self_check(ss, m).failures()
    assert rounding_near_one(ss, 1 / ss.dt) == pytest.approx(1e-13)


def test_a_common_gain_crossing_at_nyquist_is_polished_on_the_gain():
    """The campaign's robot 85 (seed 1): both wheels' common gain margin is a real pole at
    z = -1 under g = 815.7. At Nyquist (and at 0) L is real, so the crossing is one real
    equation in g; solved from the Kronecker root alone its residual was 1e-8, at the test's
    edge, and the margin was lost (inf). Newton on g finds it: equal to the v loop's gain
    margin (the oracle: both wheels scaled together scale v and omega alike) to 1e-9."""
    import numpy as np

    from toolbox.analysis.margins import margins
    from toolbox.analysis.perturbed import common_margins

    rng = np.random.default_rng(1)
    for _ in range(85):
        rng.random(N_UNITS)
    loops = robot_from(list(rng.random(N_UNITS))).loops()
    common = common_margins(loops["wheels"].implemented_ss).gain_margin
    single = min(margins(loops[name].implemented_ss).gain_margin for name in ("v", "omega"))
    assert common == pytest.approx(single, rel=1e-9)


def test_a_sideways_centre_of_mass_is_not_a_mirror_image():
    """``DiffDriveParams.mirrored`` swaps every left/right value and negates the sideways
    offset: mirrored twice is the robot itself, and an offset of 1 cm alone (equal wheels)
    keeps ``check`` from taking the right wheel's analysis from the left's."""
    from toolbox.analysis.loops import mirror_symmetric

    robot = robot_from([0.5] * N_UNITS)
    true = robot.true.with_values(traction_radius_right=0.9 * robot.true.traction_radius_left)
    assert true.mirrored().mirrored() == true
    assert true.mirrored().traction_radius_left == true.traction_radius_right
    assert mirror_symmetric(robot.true, robot.nominal)
    off = robot.true.with_values(com_offset_y=0.01)
    assert off.mirrored().com_offset_y == -0.01
    assert not mirror_symmetric(off, robot.nominal)
