"""Margins: python-control and closed forms as oracles, the guards against python-control's
discrete-loop defects, and the three-way self-check on every shipped design."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest

from toolbox.analysis.loops import StateSpaceData, design_loops
from toolbox.analysis.margins import (
    cancel_boundary_pairs,
    from_tf,
    margins,
    mimo_disk_margin,
    mu2,
    pade_coefficients,
)
from toolbox.analysis.selfcheck import nyquist_verdict, self_check, sweep_disk_margin


def _ct_margins(ss):
    import control as ct

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ct.stability_margins(ss.to_tf(), returnall=True)


def _single_loops(designs):
    for dname, design in designs.items():
        for lname, loop in design_loops(design).items():
            if loop.channels == 1:
                yield f"{dname}.{lname}", loop


def test_continuous_margins_equal_python_control(seed_designs):
    # oracle: python-control stability_margins on the same continuous loop (its 'poly' method is
    # exact for continuous TFs: roots of polynomials); 1e-9 relative covers root refinement
    import control as ct

    checked = 0
    for name, loop in _single_loops(seed_designs):
        m = margins(loop.continuous_ss)
        gm, pm, _, _, wc, _ = ct.stability_margins(loop.continuous_tf())
        assert m.gain_margin == gm == math.inf, name
        assert m.phase_margin_deg == pytest.approx(pm, rel=1e-9), name
        assert m.gain_crossover_rad_s == pytest.approx(wc, rel=1e-9), name
        checked += 1
    assert checked == 11
    # a loop with a finite gain margin: L = k / (s (s+1) (s+2)): GM = 6/k at omega = sqrt(2)
    ss = from_tf([2.0], np.polymul([1, 0], np.polymul([1, 1], [1, 2])))
    m = margins(ss)
    gm, pm, sm, _wg, wc, _ws = ct.stability_margins(ct.tf([2.0], [1, 3, 2, 0]))
    assert m.gain_margin == pytest.approx(3.0, rel=1e-12) == pytest.approx(gm, rel=1e-12)
    assert m.phase_crossover_rad_s == pytest.approx(math.sqrt(2), rel=1e-12)
    assert m.phase_margin_deg == pytest.approx(pm, rel=1e-9)
    assert m.modulus_margin == pytest.approx(sm, rel=1e-7)


@pytest.mark.parametrize(("a", "b", "kp", "ki"), [(0.09, 2.5, 1.0, 5.0), (3.0, 1.0, 0.4, 9.0),
                                                  (0.5, 20.0, 2.0, 0.3)])
def test_pi_on_first_order_plant_closed_form(a, b, kp, ki):
    # oracle: closed form. L = b (kp s + ki) / (s (s + a)); |L(j w)| = 1 solves
    # w^4 + (a^2 - b^2 kp^2) w^2 - b^2 ki^2 = 0, PM = 90 + atan(kp w / ki) - atan(w / a) deg,
    # delay margin PM / w. 1e-9: only root refinement separates the two.
    q = a * a - b * b * kp * kp
    wc = math.sqrt((-q + math.sqrt(q * q + 4 * b * b * ki * ki)) / 2)
    pm = 90 + math.degrees(math.atan(kp * wc / ki) - math.atan(wc / a))
    ss = from_tf([b * kp, b * ki], [1, a, 0])
    m = margins(ss)
    assert m.gain_crossover_rad_s == pytest.approx(wc, rel=1e-9)
    assert m.phase_margin_deg == pytest.approx(pm, rel=1e-9)
    assert m.delay_margin_s == pytest.approx(math.radians(pm) / wc, rel=1e-9)
    assert m.gain_margin == math.inf
    assert self_check(ss, m).ok


def test_every_shipped_margin_passes_the_self_check(seed_designs):
    # the three-way check (analytic vs sweep vs closed-loop poles at 0.99x / 1.01x), continuous
    # and as implemented, every single loop of every shipped seed design
    for name, loop in _single_loops(seed_designs):
        for ss in (loop.continuous_ss, loop.implemented_ss):
            m = margins(ss)
            sc = self_check(ss, m)
            assert sc.ok, (name, sc.failures())
            names = {item.name for item in sc.items}
            assert {"gain margin (poles)", "delay margin (poles)", "phase margin (sweep)",
                    "modulus margin (sweep)", "disk margin (sweep)", "Nyquist count"} <= names


def test_self_check_reports_a_wrong_margin(seed_designs):
    # a gain margin 5 % off, or a delay margin 5 % off, must be caught by the pole checks
    loop = design_loops(seed_designs["diffdrive_wheel_speed"])["wheel_left"]
    ss = loop.implemented_ss
    m = margins(ss)
    wrong = dataclasses.replace(m, gain_margin=m.gain_margin * 1.05)
    assert "gain margin (poles)" in {i.name for i in self_check(ss, wrong).failures()}
    car = design_loops(seed_designs["ackermann_speed"])["speed"].continuous_ss
    mc = margins(car)
    wrong = dataclasses.replace(mc, delay_margin_s=mc.delay_margin_s * 0.95)
    assert "delay margin (poles)" in {i.name for i in self_check(car, wrong).failures()}


def test_disk_margin_equals_python_control(seed_designs):
    # oracle: python-control disk_margins (skew 0) on a dense grid around the peak; the grid can
    # only over-estimate the margin, by at most the grid's resolution (1e-4 relative here)
    import control as ct

    picked = {"ackermann_speed": seed_designs["ackermann_speed"],
              "diffdrive_wheel_speed": seed_designs["diffdrive_wheel_speed"]}
    for name, loop in _single_loops(picked):
        for ss in (loop.continuous_ss, loop.implemented_ss):
            m = margins(ss)
            w0 = m.modulus_frequency_rad_s  # inf: the minimum is the limit s -> inf
            w0 = w0 if math.isfinite(w0) else m.gain_crossover_rad_s
            top = math.pi / ss.dt if ss.is_discrete else w0 * 1e3
            grid = np.unique(np.concatenate([np.geomspace(w0 / 3, min(w0 * 3, top), 1500),
                                             np.geomspace(1e-3, top, 1500)]))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                dm, _, _ = ct.disk_margins(ss.to_tf(), grid)
            if not ss.is_discrete:  # s -> inf, outside any grid: S -> 1/(1 + D)
                dm = min(dm, 1 / abs(1 / (1 + ss.d[0, 0]) - 0.5))
            assert m.disk_margin <= dm * (1 + 1e-12), name
            assert m.disk_margin == pytest.approx(dm, rel=1e-4), name
            # same formula, two evaluation routes (polynomials vs solves): rounding only
            assert sweep_disk_margin(ss, grid) == pytest.approx(dm, rel=1e-9)


# ---- guards against python-control's discrete-loop defects --------------------------------
def _pi_delay_loop(dt=0.005):
    # PI (the seed's difference equation) on a sampled first-order plant with one step of delay
    a = math.exp(-0.9 * dt)
    num = np.polymul([1 + 5 * dt, -1], [(1 - a) / 0.9 * 25])
    den = np.polymul([1, -1], np.polymul([1, -a], [1, 0]))
    return num, den, dt


def test_guard_spurious_gain_margin_at_zero_frequency():
    # python-control issue 784: with an integrator, it reports a phase crossover at omega = 0
    # with a gain margin of about 0; ours starts above 0 and drops crossings at a pole
    import control as ct

    num, den, dt = _pi_delay_loop()
    gms, _, _, w180, _, _ = ct.stability_margins(ct.tf(num, den, dt), returnall=True)
    assert np.any((w180 < 1e-9) & (gms < 1e-6))  # the defect, in python-control 0.10.2
    m = margins(from_tf(num, den, dt))
    assert min(m.phase_crossovers) > 1.0
    good = gms[w180 > 1e-9][0]
    assert m.gain_margin == pytest.approx(good, rel=1e-6)  # the real crossing, both agree
    assert self_check(from_tf(num, den, dt), m).ok


def test_guard_pole_zero_pair_at_one(seed_designs):
    # a loop written with an angle difference carries a (z - 1)/(z - 1) pair; python-control then
    # reports a nonsense modulus margin (far above |1 + L(-1)|, which bounds it); ours cancels
    # the pair and gives the loop's own margins
    import control as ct

    tf = design_loops(seed_designs["ackermann_speed"])["speed"].implemented_tf()
    num, den, dt = tf.num[0][0], tf.den[0][0], tf.dt
    num2, den2 = np.polymul(num, [1, -1]), np.polymul(den, [1, -1])
    with warnings.catch_warnings():  # it warns that it falls back to its 'frd' method
        warnings.simplefilter("ignore")
        _, _, sm, _, _, _ = ct.stability_margins(ct.tf(num2, den2, dt), returnall=True)
    bound = abs(1 + np.polyval(num, -1) / np.polyval(den, -1))
    assert sm.size == 0 or np.min(sm) > bound  # the defect
    _n3, _d3, count = cancel_boundary_pairs(num2, den2, discrete=True)
    assert count == 1
    m_pair, m_plain = margins(from_tf(num2, den2, dt)), margins(from_tf(num, den, dt))
    assert m_pair.modulus_margin == pytest.approx(m_plain.modulus_margin, rel=1e-9)
    assert m_pair.modulus_margin <= bound * (1 + 1e-12)  # rounding of two evaluation routes
    # python-control also misses the modulus margin of the plain loop (returns none: infinite)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, _, sm_plain, _, _, _ = ct.stability_margins(tf, returnall=True)
    assert sm_plain.size == 0 and math.isfinite(m_plain.modulus_margin)


def test_guard_no_crossover_above_nyquist(seed_designs):
    # python-control reports the modulus-margin frequency of the wheel loop above pi/dt; every
    # frequency of ours lies in (0, pi/dt], and a grid reaching past Nyquist is cut (noted)
    loop = design_loops(seed_designs["diffdrive_wheel_speed"])["wheel_left"]
    ss = loop.implemented_ss
    nyq = math.pi / ss.dt
    _, _, _, w180, _wc, ws = _ct_margins(ss)
    assert np.max(ws) > nyq  # the defect
    m = margins(ss)
    for w in (m.phase_crossover_rad_s, m.gain_crossover_rad_s, m.modulus_frequency_rad_s,
              *m.phase_crossovers, *m.gain_crossovers):
        assert 0 < w <= nyq
    m2 = margins(ss, omega=np.geomspace(1e-2, 4 * nyq, 20000))
    assert any("above Nyquist" in n for n in m2.notes)
    assert m2.gain_margin == pytest.approx(m.gain_margin, rel=1e-9)
    # python-control also finds a phase crossover near 25 rad/s that is not there (25.65 with
    # NumPy 2.3, 25.0 with 2.4): L's phase there is far from -180 deg, and ours has none below
    # Nyquist; our pole check shows the first instability at the gain margin found at Nyquist
    spurious = [w for w in np.atleast_1d(w180) if 1 < w < nyq / 2]
    assert spurious
    phase = np.degrees(np.angle(ss.frequency_response(np.array(spurious))[:, 0, 0]))
    assert np.all(np.abs(np.abs(phase) - 180) > 45)
    assert all(abs(w - nyq) < 1e-9 * nyq for w in m.phase_crossovers)
    assert self_check(ss, m).ok


def test_guard_nyquist_count_that_flips_with_rounding():
    # L = k / (s (s+1) (s+2)) at k = 6 (1 + 1e-6): closed-loop poles 1e-7 right of the axis; the
    # two indentations count 2 and 0. The verdict is "ambiguous" and the poles decide.
    den = np.polymul([1, 0], np.polymul([1, 1], [1, 2]))
    flip = nyquist_verdict(from_tf([6 * (1 + 1e-6)], den))
    assert round(flip.counts[0]) != round(flip.counts[1])
    assert flip.ambiguous and flip.poles_unstable == 2
    at = nyquist_verdict(from_tf([6.0], den))  # on the boundary: counts agree but pass by -1
    assert at.ambiguous and at.poles_unstable == 2
    for k, n in ((6 * (1 - 1e-3), 0), (6 * (1 + 1e-3), 2), (20.0, 2)):
        v = nyquist_verdict(from_tf([k], den))
        assert not v.ambiguous and v.count == n == v.poles_unstable


# ---- multivariable -------------------------------------------------------------------------
def test_mu_closed_form_equals_brute_force_scaling():
    # oracle: min over a fine grid of d of sigma_max(diag(d,1) M diag(1/d,1))
    rng = np.random.default_rng(7)
    for _ in range(20):
        m = rng.normal(size=(2, 2)) + 1j * rng.normal(size=(2, 2))
        ds = np.geomspace(1e-3, 1e3, 20001)
        stack = np.empty((ds.size, 2, 2), dtype=complex)
        stack[:, 0, 0], stack[:, 1, 1] = m[0, 0], m[1, 1]
        stack[:, 0, 1], stack[:, 1, 0] = m[0, 1] * ds, m[1, 0] / ds
        brute = float(np.min(np.linalg.svd(stack, compute_uv=False)[:, 0]))
        assert float(mu2(m)) == pytest.approx(brute, rel=1e-6)
        assert float(mu2(m)) >= max(abs(np.linalg.eigvals(m))) - 1e-12  # rho <= mu


def test_mimo_disk_margin_of_decoupled_loops_is_the_worst_loop():
    # oracle: for L = diag(L1, L2), mu(S - I/2) = max(|S1 - 1/2|, |S2 - 1/2|): the simultaneous
    # disk margin is the smaller SISO one
    l1 = from_tf([2.5, 12.5], [1, 0.9, 0])
    l2 = from_tf([8.0, 3.0], [1, 5.0, 0])
    z = np.zeros((l1.a.shape[0], l2.a.shape[0]))
    both = StateSpaceData(np.block([[l1.a, z], [z.T, l2.a]]), np.block([[l1.b, z[:, :1]],
                          [z.T[:, :1], l2.b]]), np.block([[l1.c, z[:1, :]], [z.T[:1, :], l2.c]]),
                          np.diag([l1.d[0, 0], l2.d[0, 0]]))
    alpha, _ = mimo_disk_margin(both)
    assert alpha == pytest.approx(min(margins(l1).disk_margin, margins(l2).disk_margin),
                                  rel=1e-6)


def test_pade_equals_python_control():
    import control as ct

    for order in (1, 4, 8):
        num, den = pade_coefficients(0.03, order)
        rnum, rden = ct.pade(0.03, order)
        np.testing.assert_allclose(num, rnum, rtol=1e-12)
        np.testing.assert_allclose(den, rden, rtol=1e-12)


def test_implemented_margins_equal_python_control_where_it_is_right(seed_designs):
    # oracle: python-control on the Ackermann discrete loop, where its 'poly' method is accurate
    # (its PM and crossover; it misses the gain margin at z = -1, checked by poles instead)
    ss = design_loops(seed_designs["ackermann_speed"])["speed"].implemented_ss
    _, pms, _, _, wcs, _ = _ct_margins(ss)
    m = margins(ss)
    assert m.phase_margin_deg == pytest.approx(pms[0], rel=1e-7)
    assert m.gain_crossover_rad_s == pytest.approx(wcs[0], rel=1e-7)


def test_mimo_self_check_catches_a_wrong_disk_margin(seed_designs):
    from toolbox.analysis.mimo_selfcheck import mimo_check as _mimo_check

    ss = design_loops(seed_designs["diffdrive_wheel_speed"])["wheels"].implemented_ss
    alpha, _ = mimo_disk_margin(ss)
    assert _mimo_check(ss, alpha).ok
    bad = _mimo_check(ss, alpha * 1.02)
    assert "multivariable disk margin (sweep)" in {i.name for i in bad.failures()}


# ---- crossings from closed-loop poles, and the common margins of a 2x2 loop ---------------
def test_boundary_crossings_closed_form():
    # oracle: L = k / (s (s+1) (s+2)): the closed loop 1 + g L has s^3 + 3 s^2 + 2 s + g k, on
    # the boundary at g k = 6 (omega = sqrt 2, Routh); its phase crossover is the same point
    from toolbox.analysis.perturbed import boundary_crossings

    den = np.polymul([1, 0], np.polymul([1, 1], [1, 2]))
    ss = from_tf([2.0], den)
    gains = boundary_crossings(ss, rotation=False)
    assert [c.gain for c in gains] == pytest.approx([3.0], rel=1e-10)
    assert abs(gains[0].omega) == pytest.approx(math.sqrt(2), rel=1e-10)
    m = margins(ss)
    rots = [c for c in boundary_crossings(ss, rotation=True) if c.omega > 0]
    assert len(rots) == 1 == len(m.gain_crossovers)
    assert rots[0].omega == pytest.approx(m.gain_crossover_rad_s, rel=1e-10)
    assert math.degrees(rots[0].phase_rad) == pytest.approx(m.phase_margin_deg, rel=1e-10)


def test_self_check_catches_a_missed_crossover(seed_designs):
    # a margin set claiming no gain crossover for a loop that has one: the closed-loop pole
    # crossings and the every-rotation check both object
    ss = design_loops(seed_designs["ackermann_speed"])["speed"].implemented_ss
    m = margins(ss)
    wrong = dataclasses.replace(m, gain_crossovers=(), phase_margins_deg=(), delay_margins_s=(),
                                phase_margin_deg=math.inf, gain_crossover_rad_s=math.nan,
                                delay_margin_s=math.inf)
    failed = {i.name for i in self_check(ss, wrong).failures()}
    assert {"gain crossovers (poles)", "phase margin (poles)"} <= failed


def test_common_margins_of_decoupled_loops_are_the_worst_loop():
    # oracle: for L = diag(L1, L2) a common perturbation acts on each loop alone, so the common
    # margins are the SISO ones of the worse loop (delay: the smaller; gain: the one nearer 1)
    from toolbox.analysis.perturbed import common_margins

    dt = 0.01
    l1 = from_tf(np.polymul([0.4, -0.38], [1.0]), np.polymul([1, -1], [1, -0.9, 0]), dt)
    l2 = from_tf([0.1, 0.05], np.polymul([1, -1], [1, -0.5]), dt)
    z = np.zeros((l1.a.shape[0], l2.a.shape[0]))
    both = StateSpaceData(np.block([[l1.a, z], [z.T, l2.a]]),
                          np.block([[l1.b, z[:, :1]], [z.T[:, :1], l2.b]]),
                          np.block([[l1.c, z[:1, :]], [z.T[:1, :], l2.c]]),
                          np.diag([l1.d[0, 0], l2.d[0, 0]]), dt)
    m1, m2 = margins(l1), margins(l2)
    assert m1.stable and m2.stable
    cm = common_margins(both)
    gms = [*m1.gain_margins, *m2.gain_margins]
    assert cm.gain_margin == pytest.approx(min(gms, key=lambda g: abs(math.log(g))), rel=1e-8)
    assert cm.delay_margin_s == pytest.approx(min(m1.delay_margin_s, m2.delay_margin_s),
                                              rel=1e-8)
    assert cm.phase_margin_deg == pytest.approx(min(abs(m1.phase_margin_deg),
                                                    abs(m2.phase_margin_deg)), rel=1e-8)


def test_slow_loop_against_its_sampling_is_stable_and_self_checked():
    # a car with its plant pole at b/M = 1e-6 rad/s and a crossover at 1e-3 rad/s, sampled at
    # 1e-4 s: every pole within 1e-7 of z = 1. The relative stability rule and the delta form
    # keep it apart from the boundary. Oracle for the crossover: the continuous closed form,
    # which sampling 1e4 times faster than the crossover leaves within 1e-3 (relative)
    from toolbox.analysis.loops import ackermann_loop
    from toolbox.controllers.pid import PIDGains
    from toolbox.model.params import AckermannParams

    car = AckermannParams(mass=1000.0, lin_friction=1e-3, traction_radius=0.1, wheelbase=0.3)
    k, a, dt = 1 / (1000.0 * 0.1), 1e-6, 1e-4
    gains = PIDGains(kp=0.1, ki=3e-5)
    ss = ackermann_loop(car, gains, dt, "rk4", 4).implemented_ss
    m = margins(ss)
    assert m.stable
    q = a * a - (k * gains.kp) ** 2
    wc = math.sqrt((-q + math.sqrt(q * q + 4 * (k * gains.ki) ** 2)) / 2)
    assert m.gain_crossover_rad_s == pytest.approx(wc, rel=1e-3)
    sc = self_check(ss, m)
    assert sc.ok, sc.failures()


def test_a_pencil_that_does_not_converge_is_said_and_the_grid_search_stands(seed_designs,
                                                                              monkeypatch):
    # LAPACK's QZ failed on one random robot of 5000: the margins then come from the grid search
    # (said in the notes), the pole comparison says it could not run, nothing raises
    import toolbox.analysis.crossings as crossings
    import toolbox.analysis.perturbed as perturbed

    ss = design_loops(seed_designs["ackermann_speed"])["speed"].implemented_ss
    good = margins(ss)

    def fail(*args, **kwargs):
        raise np.linalg.LinAlgError("ggev did not converge")

    monkeypatch.setattr(crossings, "eig", fail)
    monkeypatch.setattr(perturbed, "eig", fail)
    m = margins(ss)
    assert any("did not converge" in n for n in m.notes)
    assert m.phase_margin_deg == pytest.approx(good.phase_margin_deg, rel=1e-12)
    assert m.gain_margin == pytest.approx(good.gain_margin, rel=1e-9)
    sc = self_check(ss, m)
    item = next(i for i in sc.items if i.name == "crossovers (poles)")
    assert item.ok and "not compared" in item.detail


def test_a_realisation_is_factored_once_and_answers_as_a_fresh_one(seed_designs):
    """FrequencyResponse is memoised on the realisation object: the same object back, and the
    same numbers as an equal realisation built anew (the oracle: that one's own factoring)."""
    import dataclasses

    from toolbox.analysis.freqresp import FrequencyResponse
    from toolbox.analysis.loops import design_loops

    ss = design_loops(seed_designs["diffdrive_wheel_speed"])["wheel_left"].implemented_ss
    first = FrequencyResponse(ss)
    assert FrequencyResponse(ss) is first
    twin = dataclasses.replace(ss, a=ss.a.copy())  # equal numbers, another object
    other = FrequencyResponse(twin)
    assert other is not first
    omega = np.geomspace(1e-2, 0.9 * np.pi / ss.dt, 50)
    assert np.array_equal(first.matrix(omega), other.matrix(omega))


@pytest.mark.parametrize("dt", [0.0, 0.05])
def test_mimo_disk_margin_equals_a_brute_force_inversion_of_i_plus_l(dt):
    """The 2x2 disk margin, evaluated on the closed loop's own realisation of S - I/2, against
    inverting I + L point by point on a dense grid away from the open-loop poles (where that
    inversion is accurate): random stable loops, each with an integrator. The grid search of
    the brute force can only see a smaller peak: alpha <= brute force, and within 1e-3."""
    from toolbox.analysis.margins import mimo_disk_margin, mu2

    rng = np.random.default_rng(7)
    seen = 0
    while seen < 12:
        n = 3
        poles = np.array([0.0, -rng.uniform(0.1, 10), -rng.uniform(0.1, 10)])
        a = np.diag(np.exp(poles * dt) if dt else poles)
        b, c = rng.normal(size=(n, 2)), rng.normal(size=(2, n))
        ss = StateSpaceData(a, b, c, np.zeros((2, 2)), dt)
        cl = np.linalg.eigvals(a - b @ c)
        if (np.max(np.abs(cl)) >= 0.98) if dt else (np.max(cl.real) >= -0.05):
            continue
        seen += 1
        alpha, _ = mimo_disk_margin(ss)
        top = math.pi / dt if dt else 1e3
        w = np.geomspace(1e-3, top, 40001)
        from toolbox.analysis.freqresp import FrequencyResponse

        lw = FrequencyResponse(ss).matrix(w)
        eye = np.eye(2)
        brute = 1 / mu2(np.linalg.inv(eye[None] + lw) - 0.5 * eye[None]).max()
        assert alpha <= brute * (1 + 1e-9) and brute - alpha <= 1e-3 * brute, (alpha, brute)


def _jordan_realisation(rng, n: int, p: int, m: int, dt: float) -> StateSpaceData:
    """A random realisation whose A is not diagonalisable (a Jordan block, as a delay line or
    an encoder difference gives), hidden by a random similarity."""
    lam = -rng.uniform(0.1, 20)
    jordan = np.diag(np.full(n, lam)) + np.diag(np.ones(n - 1), 1)
    t = rng.normal(size=(n, n)) + 3 * np.eye(n)
    a = t @ jordan @ np.linalg.inv(t)
    if dt:
        a = np.eye(n) + dt * a  # poles near z = 1, as a fast-sampled loop has
    return StateSpaceData(a, rng.normal(size=(n, m)), rng.normal(size=(p, n)),
                          rng.normal(size=(p, m)), dt)


@pytest.mark.parametrize("dt", [0.0, 0.01])
@pytest.mark.parametrize("shape", [(1, 1), (2, 2)])
def test_schur_evaluation_equals_a_solve_per_point(dt, shape):
    """The Schur path (loops the modal form cannot take, and ``exact`` values) against the
    oracle c (pI - A)^-1 b + d by one LU solve per point, in the delta form for discrete loops:
    both are backward stable, so they agree to a few hundred eps of the resolvent's
    condition; 1e-10 relative leaves room for poles within 1e-3 of the grid."""
    from toolbox.analysis.freqresp import FrequencyResponse

    rng = np.random.default_rng(11)
    for _ in range(6):
        n = int(rng.integers(2, 9))
        ss = _jordan_realisation(rng, n, *shape, dt)
        fr = FrequencyResponse(ss)
        assert not fr.modal  # the Jordan block: the Schur path, not the modal sum
        top = 0.9 * math.pi / dt if dt else 1e4
        omega = np.geomspace(1e-3, top, 257)
        got = fr.matrix(omega, exact=True)
        m = ss.a - (np.eye(n) if dt else 0.0)
        for k, w in enumerate(omega):
            v = np.expm1(1j * w * dt) if dt else 1j * w
            want = ss.c @ np.linalg.solve(v * np.eye(n) - m, ss.b) + ss.d
            assert np.allclose(got[k], want, rtol=1e-10, atol=1e-12 * np.abs(want).max()), w


def test_schur_evaluation_on_a_pole_is_infinite():
    """A point exactly on a pole (an integrator at s = 0) is infinite, as a failed solve was."""
    from toolbox.analysis.freqresp import FrequencyResponse

    a = np.array([[0.0, 1.0], [0.0, 0.0]])  # a double integrator: not diagonalisable
    ss = StateSpaceData(a, np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]]), np.zeros((1, 1)), 0.0)
    out = FrequencyResponse(ss).at_points(np.array([0.0, 2.0j]))[:, 0, 0]
    assert np.isinf(out[0])
    assert out[1] == pytest.approx(1 / (2.0j) ** 2, rel=1e-14)


def test_kron2_is_numpy_s_kron_bit_for_bit():
    """The Kronecker forms' products (``perturbed.kron2``) against np.kron, the oracle: the
    same entries exactly, real and complex, square, rectangular and 1 x 1."""
    from toolbox.analysis.perturbed import kron2

    rng = np.random.default_rng(5)
    for shape_a, shape_b in [((1, 1), (3, 3)), ((3, 3), (1, 1)), ((4, 4), (4, 4)),
                             ((2, 5), (3, 1)), ((6, 6), (2, 2))]:
        for cplx in (False, True):
            a = rng.normal(size=shape_a) * 10.0 ** rng.uniform(-200, 200, shape_a)
            b = rng.normal(size=shape_b) + (1j * rng.normal(size=shape_b) if cplx else 0)
            want = np.kron(a, b)
            got = kron2(a, b)
            assert got.shape == want.shape and got.dtype == want.dtype
            assert np.array_equal(got, want)
            assert np.array_equal(kron2(b, a), np.kron(b, a))


@pytest.mark.parametrize("dt", [0.0, 0.02])
@pytest.mark.parametrize("channels", [1, 2])
def test_real_gain_crossings_on_the_symmetric_part_equal_the_full_kronecker_form(
        dt, channels, monkeypatch):
    """``boundary_crossings`` solves the real-gain Kronecker forms on their swap-symmetric part;
    the oracle is the same search on the whole form (n^2 dimensions): the same crossings
    (gain and |frequency| to 1e-9 relative) on random stable loops with an integrator, single
    and 2x2, continuous and discrete. The basis is orthonormal and invariant: K U = U U^T K U."""
    from toolbox.analysis import perturbed

    rng = np.random.default_rng(21)
    n = 4
    u = perturbed.symmetric_basis(n)
    assert np.allclose(u.T @ u, np.eye(n * (n + 1) // 2), atol=1e-15)
    p = rng.normal(size=(n, n))
    k = np.kron(p, np.eye(n)) + np.kron(np.eye(n), p)
    assert np.allclose(k @ u, u @ (u.T @ k @ u), atol=1e-12)
    seen = 0
    for _ in range(200):
        if seen == 6:
            break
        poles = np.array([0.0, *(-rng.uniform(0.2, 20, n - 1))])
        a = np.diag(np.exp(poles * dt) if dt else poles) + 0.3 * np.triu(rng.normal(size=(n, n)), 1)
        ss = StateSpaceData(a, rng.normal(size=(n, channels)), rng.normal(size=(channels, n)),
                            np.zeros((channels, channels)), dt)
        if perturbed.closed_loop_unstable(ss):
            continue
        fast = perturbed.boundary_crossings(ss, rotation=False)
        with monkeypatch.context() as m:
            m.setattr(perturbed, "symmetric_part", lambda coeffs, n: coeffs)
            full = perturbed.boundary_crossings(ss, rotation=False)
        if not full:
            continue
        seen += 1
        assert len(fast) == len(full)
        for x, y in zip(fast, full, strict=True):
            assert x.gain == pytest.approx(y.gain, rel=1e-9)
            # the pole or its mirror image: a real gain's crossings are deduplicated on |omega|
            assert abs(abs(x.omega) - abs(y.omega)) <= 1e-9 * abs(y.omega) + 1e-12
    assert seen == 6
