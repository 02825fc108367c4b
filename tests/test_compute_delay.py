"""The compute delay (``control.compute_delay = "period"``) in the loops as implemented, on
random robots far from the shipped ones: the simulator against the implemented loop's
predicted step, and the margins against the closed form of a pure one-period delay."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from toolbox.analysis.loops import design_loops
from toolbox.analysis.margins import margins, with_delay
from toolbox.controllers.pid import PIDGains
from toolbox.design.schema import Design, SimulationSettings
from toolbox.model.params import AckermannParams, DiffDriveParams, Robot
from toolbox.sim.references import CarSpeedReference, WheelSpeedReference
from toolbox.sim.simulator import simulate

# Both sides of the step comparison are exact maps of the same linear speed dynamics (no
# saturation: no torque limit; no quantisation: encoder "ideal"), so they differ by rounding
# only; relative to the response's size 1e-9 leaves orders of magnitude of room (observed
# ~1e-13) and still fails on any off-by-one-step timing (an error of the response's order).
STEP_RTOL = 1e-9
# Margins are found by root refinement of the crossings (Brent, pencils): 1e-7 relative is the
# accuracy the margin campaign (tests/random_robots.py CLOSED_FORM_RTOL) holds them to.
MARGIN_RTOL = 1e-7


def _car(rng) -> AckermannParams:
    return AckermannParams(mass=10 ** rng.uniform(-0.5, 3), lin_friction=10 ** rng.uniform(-2, 1.5),
                           traction_radius=10 ** rng.uniform(-2, -0.3),
                           wheelbase=rng.uniform(0.1, 3))


def _diff(rng, symmetric: bool = False) -> DiffDriveParams:
    r = 10 ** rng.uniform(-1.7, -0.8)
    rl, rr = (r, r) if symmetric else (r, r * rng.uniform(0.8, 1.2))
    return DiffDriveParams(
        mass=10 ** rng.uniform(-0.5, 2.5), body_radius=rng.uniform(0.05, 0.6),
        lin_friction=10 ** rng.uniform(-1.5, 1), ang_friction=10 ** rng.uniform(-2.5, 0),
        traction_radius_left=rl, traction_radius_right=rr,
        torque_arm=rng.uniform(0.05, 0.4),
        encoder_radius_left=rl, encoder_radius_right=rr,
        encoder_wheelbase=rng.uniform(0.15, 0.9), encoder_ticks=4096,
        com_offset_x=0.0, com_offset_y=0.0)  # an offset couples v and omega nonlinearly


def _design(kind: str, true, nominal, gains: PIDGains, dt: float, integrator: str,
            delay: str) -> Design:
    ref = CarSpeedReference(0.7, 0.1) if kind == "ackermann" else WheelSpeedReference(0.4, -0.25)
    pid = {"speed_pid": gains} if kind == "ackermann" else {"wheel_pid": gains}
    return Design(path=None, name="t", description="", mode="accurate",
                  robot=Robot(nominal, true),
                  simulation=SimulationSettings(dt, 1.0, integrator, 4, (0.0, 0.0, 0.0)),
                  encoder="ideal", reference=ref, compute_delay=delay, **pid)


def _stable_design(kind: str, rng, integrator: str, symmetric: bool = False) -> Design:
    """A random robot with PI gains for a crossover well below Nyquist, halved until the loop
    with the delay is stable (and its delay margin exceeds one period)."""
    dt = 10 ** rng.uniform(-3, -1.5)
    if kind == "ackermann":
        true = _car(rng)
        nominal = dataclasses.replace(true, mass=true.mass * rng.uniform(0.8, 1.2))
        scale = true.mass * true.traction_radius
    else:
        true = _diff(rng, symmetric)
        nominal = true
        scale = true.mass * true.traction_radius_left / 2
    wc = rng.uniform(0.02, 0.15) / dt
    gains = PIDGains(wc * scale, wc * scale * wc / rng.uniform(3, 10), 0.0)
    for _ in range(40):
        design = _design(kind, true, nominal, gains, dt, integrator, "period")
        name = "speed" if kind == "ackermann" else "wheels"
        ss = design_loops(design)[name].implemented_ss
        if np.max(np.abs(ss.closed_loop_poles())) < 0.999:
            return design
        gains = PIDGains(gains.kp / 2, gains.ki / 4, 0.0)
    raise AssertionError("no stable gains found")


@pytest.mark.parametrize(("kind", "integrator", "seed"), [
    ("ackermann", "rk4", 1), ("ackermann", "seed", 2), ("ackermann", "rk4", 3),
    ("diffdrive", "rk4", 4), ("diffdrive", "seed", 5), ("diffdrive", "rk4", 6),
])
def test_delayed_loop_predicts_the_simulator(kind, integrator, seed):
    # oracle: simulate() on the compiled nonlinear closed loop with its one-period buffer
    rng = np.random.default_rng(seed)
    design = _stable_design(kind, rng, integrator)
    n = 150
    result = simulate(design.closed_loop(), n * design.simulation.dt)
    if kind == "ackermann":
        ss = design_loops(design)["speed"].implemented_ss
        ys = ss.closed_loop_response(np.array([0.7]), n + 1)
        pairs = [(ys[:, 0], result["v"])]
    else:
        ss = design_loops(design)["wheels"].implemented_ss
        ys = ss.closed_loop_response(np.array([0.4, -0.25]), n + 1)
        pairs = [(ys[:, 0], result["v_left_meas"]), (ys[:, 1], result["v_right_meas"])]
    for predicted, simulated in pairs:
        size = np.max(np.abs(simulated))
        assert size > 0.02  # the response moved
        assert np.max(np.abs(predicted - simulated)) < STEP_RTOL * size
    # the same loop without the delay predicts another response: the delay is what matches
    plain = dataclasses.replace(design, compute_delay="none")
    name = "speed" if kind == "ackermann" else "wheels"
    ref = np.array([0.7]) if kind == "ackermann" else np.array([0.4, -0.25])
    ys0 = design_loops(plain)[name].implemented_ss.closed_loop_response(ref, n + 1)
    assert np.max(np.abs(ys0[:, 0] - pairs[0][1])) > 1e3 * STEP_RTOL * size


def _delay_relation(plain, late, dt: float) -> None:
    """A pure z^-1: |L| unchanged on the unit circle (same gain crossovers), each phase margin
    lower by omega_c dt, the delay margin lower by exactly dt."""
    m0, m1 = margins(plain), margins(late)
    assert m0.stable and m1.stable
    np.testing.assert_allclose(m1.gain_crossovers, m0.gain_crossovers, rtol=MARGIN_RTOL)
    for w, pm0, pm1 in zip(m0.gain_crossovers, m0.phase_margins_deg, m1.phase_margins_deg,
                           strict=True):
        lag = math.degrees(w * dt)
        diff = (pm0 - lag - pm1 + 180) % 360 - 180
        assert abs(diff) < MARGIN_RTOL * 360
    assert m1.delay_margin_s == pytest.approx(m0.delay_margin_s - dt,
                                              rel=MARGIN_RTOL, abs=MARGIN_RTOL * dt)


@pytest.mark.parametrize(("integrator", "seed"), [("rk4", 11), ("seed", 12), ("rk4", 13),
                                                  ("rk4", 14)])
def test_delay_margin_drops_by_one_period_ackermann(integrator, seed):
    rng = np.random.default_rng(seed)
    design = _stable_design("ackermann", rng, integrator)
    dt = design.simulation.dt
    late = design_loops(design)["speed"].implemented_ss
    plain = design_loops(dataclasses.replace(design, compute_delay="none"))["speed"]
    assert margins(plain.implemented_ss).delay_margin_s > dt
    _delay_relation(plain.implemented_ss, late, dt)
    # the continuous (idealised PID) loop does not model the delay
    assert margins(plain.continuous_ss).delay_margin_s == margins(
        design_loops(design)["speed"].continuous_ss).delay_margin_s


@pytest.mark.parametrize(("integrator", "seed"), [("rk4", 21), ("seed", 22), ("rk4", 23)])
def test_delay_margin_drops_by_one_period_diffdrive(integrator, seed):
    # a symmetric robot: the v and omega views are single channels of a diagonal loop, so the
    # delay on both wheels is a pure z^-1 on each view
    rng = np.random.default_rng(seed)
    design = _stable_design("diffdrive", rng, integrator, symmetric=True)
    dt = design.simulation.dt
    late = design_loops(design)
    plain = design_loops(dataclasses.replace(design, compute_delay="none"))
    for view in ("v", "omega"):
        _delay_relation(plain[view].implemented_ss, late[view].implemented_ss, dt)
    # the 2x2 loop of any robot: L_late(e^{jw dt}) = e^{-jw dt} L(e^{jw dt}); the second
    # view is the margins module's own z^-1 (``with_delay``), built independently
    other = _stable_design("diffdrive", np.random.default_rng(seed + 100), integrator)
    dt = other.simulation.dt
    w = np.array([0.01, 0.3, 1.0, 2.5]) / dt
    wl = design_loops(other)["wheels"].implemented_ss.frequency_response(w)
    w0 = design_loops(dataclasses.replace(other, compute_delay="none"))["wheels"].implemented_ss
    np.testing.assert_allclose(wl, np.exp(-1j * w * dt)[:, None, None] * w0.frequency_response(w),
                               rtol=1e-10, atol=1e-12 * np.abs(wl).max())
    np.testing.assert_allclose(wl, with_delay(w0, dt).frequency_response(w), rtol=1e-10,
                               atol=1e-12 * np.abs(wl).max())


@pytest.mark.parametrize("seed", [31, 42])  # robots with wc dt 0.1 and 0.07: a visible lag
def test_bode_design_on_the_implemented_basis_sees_the_delay(seed):
    # closed form: the PI that puts L(e^{j wc dt}) = -e^{j PM} on the delayed loop gives, on the
    # loop without the delay, the same |L| = 1 at wc with PM + wc dt (the z^-1's lag)
    from toolbox.analysis.tuning import design_bode

    rng = np.random.default_rng(seed)
    design = _stable_design("ackermann", rng, "rk4")
    dt = design.simulation.dt
    # well above the plant's pole a = b / M (plant lag near 90 deg: a PI reaches 55 deg)
    true = design.robot.true
    wc, pm = min(5 * true.lin_friction / true.mass, 0.1 / dt), 55.0
    late = design_bode(design, "speed", wc, pm, basis="implemented")
    assert late.achieved["crossover_rad_s"] == pytest.approx(wc, rel=MARGIN_RTOL)
    assert late.achieved["phase_margin_deg"] == pytest.approx(pm, abs=MARGIN_RTOL * 360)
    plain = dataclasses.replace(design, compute_delay="none", speed_pid=late.gains)
    m = margins(design_loops(plain)["speed"].implemented_ss)
    k = int(np.argmin(np.abs(np.log(np.array(m.gain_crossovers) / wc))))
    assert m.gain_crossovers[k] == pytest.approx(wc, rel=MARGIN_RTOL)
    assert m.phase_margins_deg[k] == pytest.approx(pm + math.degrees(wc * dt),
                                                   abs=MARGIN_RTOL * 360)
    # the gains designed without the delay, run with it, lose exactly wc dt of phase margin
    other = design_bode(dataclasses.replace(design, compute_delay="none"), "speed", wc, pm,
                        basis="implemented")
    m = margins(design_loops(dataclasses.replace(design, speed_pid=other.gains))["speed"]
                .implemented_ss)
    k = int(np.argmin(np.abs(np.log(np.array(m.gain_crossovers) / wc))))
    assert math.degrees(wc * dt) > 1.0
    assert m.phase_margins_deg[k] == pytest.approx(pm - math.degrees(wc * dt),
                                                   abs=MARGIN_RTOL * 360)
