"""The outer loop's local poles (toolbox/analysis/outer_loop.py) against the eigenvalues of the
numerically linearised closed loop: central finite differences of the project's own
``PolarController.step`` (the code the simulator runs) composed with the kinematics (unicycle,
kinematic bicycle), on random gains over orders of magnitude.

Tolerance: central differences with step h have a truncation error O(h^2 |f'''|) and a
rounding error O(eps / h); with h = 1e-5 of each coordinate's scale for the Jacobian and 1e-4
of the loop's time scale for the time derivative inside it, both stay below 1e-6 of the
largest pole, so the poles agree to 1e-5 of the largest (the modes are well separated or
exactly triangular, so the eigenvalues are no more sensitive than the entries).
"""

from __future__ import annotations

import math
import os

import casadi as ca
import numpy as np
import pytest

from toolbox.analysis.outer_loop import (
    analyse_outer_loop,
    car_point_poles,
    point_poles,
    polar_state_to_pose,
    pose_to_polar_state,
    tracking_poles,
)
from toolbox.controllers.polar import PolarController, PolarGains

SAMPLES = int(os.environ.get("OUTER_LOOP_SAMPLES", "12"))  # random gain sets per test
H = 1e-5


def _command(gains: PolarGains, pose: np.ndarray, target) -> tuple[float, float]:
    """The project's polar step, evaluated numerically (direction state: forward)."""
    out, _, _, _ = PolarController(gains).step(ca.DM([1.0]), ca.DM(target), ca.DM(pose))
    out = np.array(ca.DM(out)).ravel()
    return float(out[0]), float(out[1])


def _pose_rate(kind: str, gains: PolarGains, pose: np.ndarray, target, wheelbase: float
               ) -> np.ndarray:
    v, w = _command(gains, pose, target)
    omega = w if kind == "diffdrive" else v * math.tan(w) / wheelbase
    return np.array([v * math.cos(pose[2]), v * math.sin(pose[2]), omega])


def _car_rate_function(gains: PolarGains, wheelbase: float) -> ca.Function:
    """The same composition (project's controller, bicycle kinematics, target at the origin)
    as one CasADi function, for the integrator's thousands of calls."""
    pose = ca.SX.sym("pose", 3)
    out, _, _, _ = PolarController(gains).step(ca.DM([1.0]), ca.DM([0.0, 0.0]), pose)
    v, delta = out[0], out[1]
    return ca.Function("rate", [pose], [ca.vertcat(v * ca.cos(pose[2]), v * ca.sin(pose[2]),
                                                   v * ca.tan(delta) / wheelbase)])


def _jacobian(f, z0: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Central differences, step ``H * scale`` per coordinate (the scale over which each
    coordinate changes the command: a distance, or 1 / k_alpha in angle)."""
    n = z0.size
    jac = np.zeros((n, n))
    for i in range(n):
        h = H * scale[i]
        e = np.zeros(n)
        e[i] = h
        jac[:, i] = (f(z0 + e) - f(z0 - e)) / (2 * h)
    return jac


def _polar_rate(kind, gains, wheelbase):
    """(rho, alpha, beta) -> its time derivative, through poses: the chain rule done by a
    central difference along the pose's own rate (no formula of the module used), over a
    time step 1e-4 of the loop's time scale 1 / max(k_rho, k_alpha)."""
    h = 1e-4 / max(gains.kp_lin, gains.kp_ang)

    def f(z):
        pose = polar_state_to_pose(*z)
        rate = _pose_rate(kind, gains, pose, (0.0, 0.0), wheelbase)
        return (pose_to_polar_state(pose + h * rate) - pose_to_polar_state(pose - h * rate)) \
            / (2 * h)
    return f


def _gains(rng, kind):
    kr = 10 ** rng.uniform(-1.5, 1.5)
    ka = kr * 10 ** rng.uniform(-1.0, 1.5)  # k_alpha below and above k_rho
    wmax = 1e9 if kind == "diffdrive" else math.radians(89.0)
    return PolarGains(kr, 1e9, ka, wmax, "fixed", steering_output=kind == "ackermann")


def _sorted(p):
    p = np.asarray(p, dtype=complex)
    return p[np.lexsort((p.imag, p.real))]


@pytest.mark.parametrize("seed", range(SAMPLES))
def test_unicycle_at_its_target_against_finite_differences(seed):
    """Differential drive at a fixed target: poles -k_rho, -(k_alpha - k_rho), 0."""
    rng = np.random.default_rng(seed)
    g = _gains(rng, "diffdrive")
    # rho0 > 0 (the polar coordinates are singular at 0): the unicycle's alpha and beta rows
    # do not depend on rho, and the rho row is -k_rho cos(alpha)
    z0 = np.array([10 ** rng.uniform(-3, 0), 0.0, 0.0])
    ang = 1.0 / max(1.0, g.kp_ang)
    jac = _jacobian(_polar_rate("diffdrive", g, 1.0), z0, np.array([z0[0], ang, ang]))
    expected = point_poles(g.kp_lin, g.kp_ang)
    scale = max(abs(p) for p in expected)
    np.testing.assert_allclose(_sorted(np.linalg.eigvals(jac)), _sorted(expected),
                               atol=1e-5 * scale)
    # Siegwart's stability condition on this law (k_beta = 0: neutral heading mode)
    assert (max(p.real for p in expected if abs(p) > 1e-12) < 0) == (g.kp_ang > g.kp_lin)


@pytest.mark.parametrize("seed", range(SAMPLES))
def test_car_near_its_target_against_finite_differences(seed):
    """Kinematic bicycle at distance rho0: poles -k_rho, k_rho (1 - k_alpha rho0 / L), 0; the
    bearing pole changes sign at rho0 = L / k_alpha (checked on both sides)."""
    rng = np.random.default_rng(1000 + seed)
    g = _gains(rng, "ackermann")
    wheelbase = 10 ** rng.uniform(-1, 0.7)
    radius = wheelbase / g.kp_ang
    for rho0 in (0.5 * radius, 0.98 * radius, 1.02 * radius, 3 * radius):
        ang = 1.0 / max(1.0, g.kp_ang)
        jac = _jacobian(_polar_rate("ackermann", g, wheelbase), np.array([rho0, 0.0, 0.0]),
                        np.array([rho0, ang, ang]))
        expected = car_point_poles(g.kp_lin, g.kp_ang, wheelbase, rho0)
        scale = max(abs(p) for p in expected)
        np.testing.assert_allclose(_sorted(np.linalg.eigvals(jac)), _sorted(expected),
                                   atol=1e-5 * scale)
        assert (max(np.linalg.eigvals(jac).real) > 1e-6 * scale) == (rho0 < radius)


def _tracking_rate(kind, gains, v_ref, wheelbase):
    """(lag s, lateral e, heading psi) relative to a point moving along +x at v_ref: the
    robot at (x_r - s, e) heading psi, its rate from the project's controller."""
    def f(z):
        s, e, psi = z
        pose = np.array([-s, e, psi])  # the reference point at the origin at this instant
        rate = _pose_rate(kind, gains, pose, (0.0, 0.0), wheelbase)
        return np.array([v_ref - rate[0], rate[1], rate[2]])
    return f


@pytest.mark.parametrize("kind", ["diffdrive", "ackermann"])
@pytest.mark.parametrize("seed", range(SAMPLES))
def test_trailing_a_moving_point_against_finite_differences(kind, seed):
    """At the equilibrium s* = v_r / k_rho, e = psi = 0: -k_rho and the lateral pair."""
    rng = np.random.default_rng(2000 + seed)
    g = _gains(rng, kind)
    v_ref = 10 ** rng.uniform(-1, 1)
    wheelbase = 10 ** rng.uniform(-1, 0.7)
    z0 = np.array([v_ref / g.kp_lin, 0.0, 0.0])
    f = _tracking_rate(kind, g, v_ref, wheelbase)
    np.testing.assert_allclose(f(z0), 0.0, atol=1e-9 * v_ref)  # it is an equilibrium
    jac = _jacobian(f, z0, np.array([z0[0], z0[0], 1.0 / max(1.0, g.kp_ang)]))
    expected = tracking_poles(kind, g.kp_lin, g.kp_ang, v_ref, wheelbase)
    scale = max(abs(p) for p in expected)
    np.testing.assert_allclose(_sorted(np.linalg.eigvals(jac)), _sorted(expected),
                               atol=1e-5 * scale)


def test_oscillatory_boundary_of_the_trailing_pair():
    """Unicycle: the lateral pair is complex iff k_alpha < 4 k_rho (just inside / outside)."""
    for ratio, complex_pair in ((3.99, True), (4.01, False)):
        poles = tracking_poles("diffdrive", 1.0, ratio, 0.5)
        assert any(abs(p.imag) > 0 for p in poles) == complex_pair


def test_siegwart_condition_with_k_beta():
    """The closed form in Siegwart's general form: stable iff k_rho > 0, k_beta < 0 and
    k_alpha > k_rho (the classic conditions), checked just inside and outside each."""
    def stable(kr, ka, kb):
        return max(p.real for p in point_poles(kr, ka, kb)) < 0
    assert stable(3.0, 8.0, -1.5)
    assert not stable(3.0, 8.0, 1e-3)
    assert not stable(3.0, 2.99, -1.5) and stable(3.0, 3.01, -1.5)


def test_donkey_design_is_flagged_unstable_at_its_target():
    from tests_helpers import ROOT

    from toolbox.design import load_design

    design = load_design(ROOT / "tests" / "data" / "donkey_polar.toml")
    outer = analyse_outer_loop(design)
    assert outer is not None and outer.modes[0].unstable
    assert "0.04333 m of the target" in outer.findings[0]  # L / k_alpha = 0.26 / 6
    # g = dt v_max k_alpha / L = 0.05 x 2 x 6 / 0.26: the pole 1 - g outside the unit circle
    sampled = next(m for m in outer.modes if "sampled" in m.reference)
    assert sampled.poles[0] == pytest.approx(1 - 0.05 * 2 * 6 / 0.26) and sampled.unstable


def _analyses(w_v: float, w_omega: float):
    """Stand-ins for ``analyse_loops``: only the inner crossovers [rad/s] are read."""
    from types import SimpleNamespace

    def la(w):
        return SimpleNamespace(continuous=SimpleNamespace(gain_crossover_rad_s=w))
    return {"v": la(w_v), "omega": la(w_omega)}


def test_cascade_rule_at_its_boundary():
    """Differential drive, point target, k_rho 1, k_alpha 3: poles -1, 0, -2; the bearing pole
    is too fast iff 3 x 2 > the omega loop's crossover (just inside / just outside 6 rad/s)."""
    import dataclasses

    from tests_helpers import ROOT

    from toolbox.design import load_design
    from toolbox.sim.references import PointReference

    design = load_design(ROOT / "designs" / "compare" / "diffdrive_point.toml")
    design = dataclasses.replace(design, polar=dataclasses.replace(design.polar, kp_lin=1.0,
                                                                    kp_ang=3.0))
    assert isinstance(design.reference, PointReference)
    ok = analyse_outer_loop(design, _analyses(100.0, 6.0 * (1 + 1e-9)))
    assert ok.findings == () and _sorted(ok.modes[0].poles)[0] == pytest.approx(-2.0)
    bad = analyse_outer_loop(design, _analyses(100.0, 6.0 * (1 - 1e-9)))
    assert len(bad.findings) == 1 and "too fast for its inner loop" in bad.findings[0]
    # and the rho pole against the v loop: 3 x 1 against 3 rad/s
    assert analyse_outer_loop(design, _analyses(3.0 * (1 - 1e-9), 100.0)).findings
    # k_alpha below k_rho: the bearing pole +0.5 is unstable
    slow = dataclasses.replace(design, polar=dataclasses.replace(design.polar, kp_ang=0.5))
    assert "locally unstable" in analyse_outer_loop(slow, _analyses(100, 100)).findings[0]


def test_a_saturated_trailing_reference_has_no_linearisation():
    import dataclasses

    from tests_helpers import ROOT

    from toolbox.design import load_design

    design = load_design(ROOT / "designs" / "compare" / "diffdrive_path.toml")
    fast = dataclasses.replace(design, polar=dataclasses.replace(
        design.polar, v_max=0.5 * design.reference.profile.v_max))
    outer = analyse_outer_loop(fast)
    assert not any("moving point" in m.reference for m in outer.modes)
    assert "above the polar's v_max" in outer.undefined
    outer = analyse_outer_loop(design)
    assert sum("moving point" in m.reference for m in outer.modes) == 1
    assert outer.undefined == ""


@pytest.mark.parametrize("seed", range(4))
def test_car_lateral_offset_freezes_near_the_target(seed):
    """The car's polar law integrated by SciPy (the project's controller, the bicycle
    kinematics): the lateral offset d = rho sin(alpha) follows d0 exp(-k_alpha (rho0 - rho) /
    L) (the linearisation's closed form with rho as the independent variable), so it stops
    shrinking as rho -> 0 while the bearing error d / rho grows: the target is not
    asymptotically stable. Tolerance 1e-3 relative: the neglected terms are O(alpha^2) with
    alpha <= 1e-2 here, and the integrator runs at rtol 1e-10."""
    from scipy.integrate import solve_ivp

    rng = np.random.default_rng(3000 + seed)
    g = _gains(rng, "ackermann")
    wheelbase = 10 ** rng.uniform(-1, 0.5)
    rho0 = wheelbase / g.kp_ang * rng.uniform(0.5, 3.0)
    rho_end = rho0 / 100

    fun = _car_rate_function(g, wheelbase)
    probe = np.array([-rho0, 0.01, 0.02])  # the same numbers as the step-by-step composition
    np.testing.assert_allclose(np.array(fun(probe)).ravel(),
                               _pose_rate("ackermann", g, probe, (0.0, 0.0), wheelbase),
                               rtol=1e-14, atol=1e-300)

    def rate(_t, pose):
        return np.array(fun(pose)).ravel()

    def close(_t, pose):
        return math.hypot(pose[0], pose[1]) - rho_end
    close.terminal = True
    pose0 = np.array([-rho0, 0.0, 1e-4 * math.exp(-g.kp_ang * rho0 / wheelbase)])
    sol = solve_ivp(rate, (0.0, 100.0 / g.kp_lin), pose0, rtol=1e-10, atol=1e-14 * rho0,
                    events=close)
    assert sol.status == 1  # it came within rho_end
    rho_a, alpha_a, _ = pose_to_polar_state(pose0)
    rho_b, alpha_b, _ = pose_to_polar_state(sol.y[:, -1])
    d0, d1 = rho_a * math.sin(alpha_a), rho_b * math.sin(alpha_b)
    assert abs(alpha_b) < 1e-2
    assert d1 == pytest.approx(d0 * math.exp(-g.kp_ang * (rho_a - rho_b) / wheelbase), rel=1e-3)
    assert abs(alpha_b) > 10 * abs(alpha_a) * math.exp(-g.kp_ang * rho0 / wheelbase)


@pytest.mark.parametrize("delay", [0, 1])
@pytest.mark.parametrize("seed", range(SAMPLES))
def test_sampled_heading_loop_against_the_stepped_map(seed, delay):
    """The car far from its target (rho = 1e7 L: the geometric term dt v / rho is 1e-7 of the
    steering term), the command held over dt and applied ``delay`` steps late: the Jacobian of
    one step of the project's controller and the exact heading update theta += dt v tan(delta)
    / L (central differences) has the eigenvalues of z^d (z - 1) + g, g = dt v k_alpha / L."""
    from toolbox.analysis.outer_loop import sampled_heading_poles

    rng = np.random.default_rng(4000 + seed)
    g_want = rng.uniform(0.1, 3.0)
    wheelbase, dt, v = 10 ** rng.uniform(-1, 0.5), 10 ** rng.uniform(-3, -1), 1.0
    gains = PolarGains(1e9, v, g_want * wheelbase / (dt * v), math.radians(89.0), "fixed",
                       steering_output=True)
    rho = 1e7 * wheelbase
    target = (rho, 0.0)

    def step(z):  # z = (theta, steering commands pending, oldest first)
        theta, pending = z[0], list(z[1:])
        v_cmd, delta = _command(gains, np.array([0.0, 0.0, theta]), target)
        assert v_cmd == pytest.approx(v)  # the speed saturated at v_max
        applied = pending[0] if pending else delta
        pending = [*pending[1:], delta] if pending else []
        return np.array([theta + dt * v * math.tan(applied) / wheelbase, *pending])

    z0 = np.zeros(1 + delay)
    jac = _jacobian(step, z0, np.full(1 + delay, 1.0 / gains.kp_ang))
    expected = sampled_heading_poles(g_want, delay)
    np.testing.assert_allclose(_sorted(np.linalg.eigvals(jac)), _sorted(expected),
                               atol=1e-5 * max(1.0, g_want))


@pytest.mark.parametrize("g, lock_to_lock", [(1.9, False), (2.1, True)])
def test_sampled_heading_boundary_in_the_simulator(g, lock_to_lock):
    """The Donkey Car design (20 Hz, no delay) with k_alpha set for g = dt v_max k_alpha / L
    5 % below and above 2: the simulator's steering swings lock to lock exactly when the
    sampled mode is unstable. (The speed overshoots v_max by 7 % for a moment, so at 1.9 the
    gain briefly touches 2; the swings stay below half the range there, measured 40 %.)"""
    import dataclasses

    from tests_helpers import ROOT

    from toolbox.analysis.outer_loop import heading_gain
    from toolbox.analysis.run_metrics import run_oscillation
    from toolbox.design import load_design
    from toolbox.workflows.run import run_design

    d0 = load_design(ROOT / "tests" / "data" / "donkey_polar.toml")
    ka = g * d0.robot.nominal.wheelbase / (d0.simulation.dt * d0.polar.v_max)
    design = dataclasses.replace(d0, polar=dataclasses.replace(d0.polar, kp_ang=ka))
    assert heading_gain(design) == pytest.approx(g)
    mode = next(m for m in analyse_outer_loop(design).modes if "sampled" in m.reference)
    assert mode.oscillatory and mode.unstable == lock_to_lock
    osc = run_oscillation(design, run_design(design))["steering"]
    assert (osc.lock_to_lock >= 5) == lock_to_lock
    assert (osc.max_swing_pct >= 80.0) == lock_to_lock
