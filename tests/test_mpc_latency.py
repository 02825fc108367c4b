"""The MPC's local loop broken at the plant input, its common delay margin and latency budget,
and the simulated latency (issue 21).

Oracles: the closed-loop poles of the nonlinear closed-loop map (plant and QP solve composed,
differentiated by central differences), closed-loop poles at a margin's boundary, a lifted
sub-sampled loop with a shift-register latency (no modified z-transform) for the common delay
margin, and the nonlinear MPC simulation on both sides of the latency budget."""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import os
from pathlib import Path

import numpy as np
import pytest

from toolbox.analysis.margins import margins
from toolbox.analysis.mpc_linear import common_delay_margin, linearise
from toolbox.analysis.mpc_margins import broken_loop
from toolbox.design import load_design
from toolbox.errors import DesignError
from toolbox.mpc.condense import CondensedQp
from toolbox.mpc.ocp import Ocp
from toolbox.sim.references import PointReference

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = ROOT / "designs" / "robots"
# the oracle's plant: RK4 of 64 substeps per period (the analysis uses the matrix
# exponential): a second integrator, 1e-9 relative on these loops
FINE_SUBSTEPS = 64
# WMR_TOOLBOX_LATENCY_FULL=1: the lifted-loop check on 6 loops and the simulation check on
# all 8 (default: 2 and 3 of them)
FULL = os.environ.get("WMR_TOOLBOX_LATENCY_FULL") == "1"


@functools.cache
def _lin(name: str, delay: bool):
    """(design, its linearised MPC loop), once per test run."""
    variants = {"far": _far_robot, "small": _small_robot}
    design = variants[name](delay) if name in variants else _design(name, delay)
    return design, linearise(design, 0.0)


def _design(name: str, delay: bool, **mpc):
    d = load_design(ROBOTS / f"{name}.toml")
    return dataclasses.replace(d, compute_delay="period" if delay else "none",
                               mpc=dataclasses.replace(d.mpc, compute_delay=delay, jit=False,
                                                       **mpc))


def _scaled_jackal(delay: bool, *, mass: float, inertia: float, lin_friction: float,
                   ang_friction: float, radius: float, dt: float, period: float, **mpc):
    """The Jackal preset scaled (factors on its mass, inertia and frictions; both wheel radii
    set to ``radius`` [m]), simulated at ``dt`` [s] with an MPC of ``period`` [s]."""
    d = load_design(ROBOTS / "clearpath_jackal.toml")

    def scale(p):
        return dataclasses.replace(p, mass=mass * p.mass, inertia=inertia * p.inertia,
                                   lin_friction=lin_friction * p.lin_friction,
                                   ang_friction=ang_friction * p.ang_friction,
                                   traction_radius_left=radius, traction_radius_right=radius,
                                   encoder_radius_left=radius, encoder_radius_right=radius)

    robot = dataclasses.replace(d.robot, nominal=scale(d.robot.nominal),
                                true=scale(d.robot.true))
    return dataclasses.replace(d, robot=robot,
                               simulation=dataclasses.replace(d.simulation, dt=dt),
                               compute_delay="period" if delay else "none",
                               mpc=dataclasses.replace(d.mpc, period=period, compute_delay=delay,
                                                       jit=False, **mpc))


def _far_robot(delay: bool):
    """The Jackal made into a robot far from it: 6x the mass and inertia, half the wheel
    radius, 3x the frictions, a 60 ms MPC period on a 15 ms loop."""
    return _scaled_jackal(delay, mass=6, inertia=6, lin_friction=3, ang_friction=3,
                          radius=0.049, dt=0.015, period=0.06)


def _small_robot(delay: bool):
    """The Jackal made small: a tenth of the mass, 5 % of the inertia, a fifth and a tenth of
    the frictions, 25 mm wheels, 0.3 N m, a 30 ms MPC period on a 10 ms loop."""
    lim = load_design(ROBOTS / "clearpath_jackal.toml").mpc.limits
    return _scaled_jackal(delay, mass=0.1, inertia=0.05, lin_friction=0.2, ang_friction=0.1,
                          radius=0.025, dt=0.01, period=0.03,
                          limits=dataclasses.replace(lim, torque=0.3))


CASES = [("clearpath_jackal", False), ("clearpath_jackal", True),
         ("mit_racecar", False), ("mit_racecar", True)]


# ---- the broken loop closes to the full closed loop --------------------------------------------
def _full_closed_loop(design) -> tuple[np.ndarray, int]:
    """Jacobian of the nonlinear closed-loop map over one period at rest on the target:
    state (plant states, pending command with compute delay, remembered steering where the
    prediction carries it); the plant is the nominal model (RK4, 64 substeps), the
    controller the unconstrained RTI QP solved at the (predicted) state. Returns (J, number
    of plant states)."""
    s = design.mpc
    ocp = Ocp(design.robot.nominal, s)
    fine = Ocp(design.robot.nominal, dataclasses.replace(s, substeps=FINE_SUBSTEPS))
    tx, ty = design.reference.points[-1] if hasattr(design.reference, "points") \
        else design.reference.target
    x_star = np.zeros(ocp.nx)
    x_star[:2] = (tx, ty)
    ref = np.tile([tx, ty, 0.0], ocp.horizon + 1)
    cq = CondensedQp(ocp)
    theta, w_star = cq.theta(), ocp.initial_guess(x_star)

    def first_input(x0):
        h, g = (np.array(v) for v in cq.data(w_star, x0, ref, theta)[:2])
        return -np.linalg.solve(h, g.ravel())[:2]

    memory = ocp.kind == "ackermann" and ocp.has_previous_steering and \
        not ocp.nominal.actuated
    n_phys = 4 if memory else ocp.nx
    step = fine.step

    def next_state(z):
        xp = z[:n_phys]
        i = n_phys
        p = None
        if s.compute_delay:
            p, i = z[i:i + 2], i + 2
        m = z[i:i + 1] if memory else np.zeros(0)
        x_meas = np.concatenate([xp, m])
        if p is None:  # no delay: solve now, apply now
            u = first_input(x_meas)
            applied = u
        else:  # solve from the state predicted under the pending command, apply it
            u = first_input(np.asarray(ocp.step(x_meas, p)).ravel())
            applied = p
        full = np.concatenate([xp, applied[1:2]]) if memory else xp
        xp_next = np.asarray(step(full, applied)).ravel()[:n_phys]
        out = [xp_next]
        if p is not None:
            out.append(u)
        if memory:
            out.append(applied[1:2])
        return np.concatenate(out)

    z0 = np.concatenate([x_star[:n_phys], np.zeros(2 if s.compute_delay else 0),
                         np.zeros(1 if memory else 0)])
    n = z0.size
    jac = np.zeros((n, n))
    eps = 1e-6
    for j in range(n):
        e = np.zeros(n)
        e[j] = eps
        jac[:, j] = (next_state(z0 + e) - next_state(z0 - e)) / (2 * eps)
    return jac, n_phys


@pytest.mark.parametrize(("name", "delay"), CASES)
def test_broken_loop_closes_to_the_full_linearised_closed_loop(name, delay):
    """Every pole of the broken loop closed (e = -y) is a pole of the full closed loop; the
    full loop's other poles are the removed ones: integrators at 1 (heading, lateral
    position) or controller modes the plant input does not see (kept by the latency
    model). Tolerance 1e-5: central differences of 1e-6 on the QP solve."""
    design, lin = _lin(name, delay)
    loop = broken_loop(lin)
    closed = np.linalg.eigvals(loop.a - loop.b @ loop.c)
    # the latency model's closed loop at zero latency keeps the controller's own modes too
    kept = np.linalg.eigvals(lin.closed_loop_matrix(0.0))
    jac, _ = _full_closed_loop(design)
    full = list(np.linalg.eigvals(jac))
    for pole in closed:
        i = int(np.argmin([abs(pole - q) for q in full]))
        assert abs(pole - full[i]) < 1e-5, (pole, full)
        full.pop(i)
    # what is left: the unseen integrators at 1, and modes of the controller that the plant
    # input does not see (the remembered steering at rest), which the latency model keeps
    for q in full:
        assert abs(q - 1) < 1e-6 or np.min(np.abs(kept - q)) < 1e-5, (q, kept)


@pytest.mark.parametrize(("name", "delay"), CASES)
def test_margins_change_with_the_compute_delay_and_hold_at_their_boundary(name, delay):
    """Gain margin: the channel's gain times 10^(GM/20) puts a closed-loop pole on the unit
    circle (1e-6). Delay margin: at the crossover, L(e^{jwT}) e^{-jw DM} = -1 (1e-6); the
    margins with and without the compute delay differ (they include it)."""
    loop = broken_loop(_lin(name, delay)[1])
    other = broken_loop(_lin(name, not delay)[1])
    for keep, close in ((0, 1), (1, 0)):
        view = loop.close_channel(keep, close)
        if not np.any(np.abs(view.c) > 1e-12):
            continue  # the steering does nothing at rest
        m = margins(view)
        m_other = margins(other.close_channel(keep, close))
        assert abs(m.delay_margin_s - m_other.delay_margin_s) > 1e-4
        if math.isfinite(m.gain_margin):
            k = np.eye(2)
            k[keep, keep] = m.gain_margin
            rho = max(abs(np.linalg.eigvals(loop.a - loop.b @ k @ loop.c)))
            assert rho == pytest.approx(1.0, abs=1e-6)
        # every crossover's delay turns its point onto -1; the margin is the smallest
        assert m.delay_margin_s == pytest.approx(min(m.delay_margins_s))
        for w, dm in zip(m.gain_crossovers, m.delay_margins_s, strict=True):
            z = np.exp(1j * w * view.dt)
            ell = (view.c @ np.linalg.solve(z * np.eye(view.a.shape[0]) - view.a, view.b)
                   + view.d)[0, 0]
            assert abs(ell) == pytest.approx(1.0, abs=1e-6)
            assert ell * np.exp(-1j * w * dm) == pytest.approx(-1.0, abs=1e-6)


# ---- the common delay margin against a lifted loop -----------------------------------------
def _lifted_radius(lin, k: int, m: int) -> float:
    """Spectral radius of the loop over one period built from m substeps of T/m with a
    shift register on the commands, latency k T/m: no modified z-transform. The register
    holds q = k + 1 commands; the plant takes its head each substep, it shifts by one, its
    tail holds the newest command, reloaded at each sample (so it reaches the head after k
    substeps)."""
    q = k + 1
    phi, gam = lin.split(lin.period / m)
    ac, bc, cc, dc = lin.controller
    nr, nc, nu = phi.shape[0], ac.shape[0], lin.nu
    nd = q * nu
    size = nr + nc + nd
    # sample: controller update; the new command enters the register's tail
    sample = np.eye(size)
    sample[nr:nr + nc, :nr], sample[nr:nr + nc, nr:nr + nc] = bc, ac
    sub = np.zeros((size, size))
    sub[nr:nr + nc, nr:nr + nc] = np.eye(nc)
    sub[:nr, :nr] = phi
    # plant input this substep: register head; register shifts by one, tail holds
    sub[:nr, nr + nc:nr + nc + nu] = gam
    for i in range(q - 1):
        rows = slice(nr + nc + i * nu, nr + nc + (i + 1) * nu)
        sub[rows, nr + nc + (i + 1) * nu: nr + nc + (i + 2) * nu] = np.eye(nu)
    tail = slice(nr + nc + (q - 1) * nu, nr + nc + q * nu)
    sub[tail, tail] = np.eye(nu)  # the held command stays until the next sample
    # at the sample the controller's output (from the state before the update) enters the tail
    load = np.eye(size)
    load[tail, :] = 0.0
    load[tail, :nr], load[tail, nr:nr + nc] = dc, cc
    period = np.linalg.matrix_power(sub, m) @ sample @ load
    return float(max(abs(np.linalg.eigvals(period))))


@pytest.mark.parametrize(("name", "delay"), [*CASES, ("far", True), ("small", False)] if FULL else
                         [("clearpath_jackal", False), ("far", True)])
def test_common_delay_margin_against_a_lifted_loop(name, delay):
    """The lifted loop (m = 100 substeps, latency in whole substeps) is stable one substep
    below the common delay margin and unstable one substep above: the margin is exact to
    the substep T/100."""
    # the state-measured loop (the modified z-transform), which the lifted loop rebuilds
    lin = dataclasses.replace(_lin(name, delay)[1], measure="state")
    tau = common_delay_margin(lin)
    assert lin.spectral_radius(tau) == pytest.approx(1.0, abs=1e-6)
    m = 100
    h = lin.period / m
    q_in, q_out = math.floor(tau / h), math.ceil(tau / h)
    assert _lifted_radius(lin, q_in, m) < 1.0 < _lifted_radius(lin, q_out, m)


@pytest.mark.parametrize(("name", "delay"), [("clearpath_jackal", True), ("far", False)])
def test_measured_loop_reduces_to_the_state_measured_one(name, delay):
    """The measured loop (lifted over the simulation steps, split at the latency) with the
    state measured has the spectral radius of the modified z-transform's loop at latencies
    inside a step, across steps and across periods (1e-9); with the encoders' measurement
    it differs (the measurement has dynamics)."""
    lin = _lin(name, delay)[1]
    state = dataclasses.replace(lin, measure="state")
    for tau in (0.0, 0.3 * lin.dt, 1.7 * lin.dt, 1.3 * lin.period):
        rho = max(abs(np.linalg.eigvals(state.measured_matrix(tau))))
        assert rho == pytest.approx(state.spectral_radius(tau), abs=1e-9)
    assert abs(lin.spectral_radius(0.01) - state.spectral_radius(0.01)) > 1e-9


# ---- the simulation confirms the budget ---------------------------------------------------------
def _growth(design, latency: float) -> tuple[float, float]:
    """(peak |v| in the last 5 s over the peak in the first 2 s, the move's own transient;
    over the peak in the 5 s before) of the nonlinear MPC run from rest
    1 cm behind the target (the speed mode: the critical one, see the test), ideal
    encoders (their quantisation would add a limit cycle of a few ticks)."""
    from toolbox.mpc.run import simulate_mpc

    start = design.simulation.start
    dt = design.simulation.dt
    duration = round(25.0 / dt) * dt
    de = dataclasses.replace(
        design, reference=PointReference((start[0] + 0.01, start[1])),
        simulation=dataclasses.replace(design.simulation, latency=latency, duration=duration,
                                       start=(start[0], start[1], 0.0)))
    r = simulate_mpc(de, encoder_mode="ideal")
    t, v = np.asarray(r["t"]), np.asarray(r["v"])
    early = np.abs(v[t <= 2]).max()
    before = np.abs(v[(t >= t[-1] - 10) & (t < t[-1] - 5)]).max()
    late = np.abs(v[t >= t[-1] - 5]).max()
    return float(late / early), float(late / before)


SIMULATED = [*CASES, ("far", False), ("far", True), ("small", False), ("small", True)]
DEFAULT_SIMULATED = [("clearpath_jackal", True), ("mit_racecar", False), ("far", True)]


@pytest.mark.parametrize(("name", "delay"), SIMULATED if FULL else DEFAULT_SIMULATED)
def test_latency_budget_confirmed_by_simulation(name, delay):
    """budget - 1 ms: the speed oscillation decays (late peak < half the move's own, and
    < 0.9 of the 5 s before; measured 0.1-0.69); budget + 1 ms: it does not (late peak
    > 0.99 of the 5 s before: growing, or held by the torque limit in a limit cycle, and
    > half the move's own; measured 0.995-1.37 and 0.86-5.9). Loops: the Jackal and the
    MIT racecar presets, the Jackal 6x heavier and 10x lighter (``_far_robot``,
    ``_small_robot``), with and without the compute delay."""
    design, lin = _lin(name, delay)
    budget = common_delay_margin(lin)
    # the critical mode at the boundary is the speed mode the test excites
    vals, vecs = np.linalg.eig(lin.closed_loop_matrix(budget + 1e-3))
    i = int(np.argmax(abs(vals)))
    plant = lin.basis @ vecs[:lin.basis.shape[1], i]
    assert abs(plant[3]) > 10 * abs(plant[4]) if len(plant) > 4 else True
    inside, outside = _growth(design, budget - 1e-3), _growth(design, budget + 1e-3)
    print(f"{name} delay={delay}: budget {1e3 * budget:.3f} ms, late/early peak "
          f"{inside} at -1 ms, {outside} at +1 ms")
    assert inside[0] < 0.5 and inside[1] < 0.9
    assert outside[0] > 0.5 and outside[1] > 0.99


# ---- the simulated latency -----------------------------------------------------------------------
def test_latency_of_whole_steps_is_the_delay_buffer_and_continuous_between():
    """Latency k dt equals the compute delay buffer of k steps (bit for bit up to 1e-12);
    a latency just past k dt tends to it (split step of length 1e-9 s) and one just short
    of (k+1) dt to k + 1 steps."""
    from toolbox.sim.simulator import simulate

    d = load_design(ROBOTS / "clearpath_jackal.toml")
    d = dataclasses.replace(d, compute_delay="none",
                            simulation=dataclasses.replace(d.simulation, duration=2.0))
    dt = d.simulation.dt

    def run(**changes):
        return np.asarray(simulate(d.closed_loop(**changes), 2.0)["x"])

    two = run(delay_steps=2)
    three = run(delay_steps=3)
    np.testing.assert_allclose(run(latency=2 * dt), two, atol=1e-12)
    np.testing.assert_allclose(run(latency=2 * dt + 1e-7), two, atol=1e-5)
    np.testing.assert_allclose(run(latency=3 * dt - 1e-7), three, atol=1e-5)
    mid = run(latency=2.5 * dt)
    assert np.abs(mid - two).max() > 1e-4 and np.abs(mid - three).max() > 1e-4


@pytest.mark.parametrize(("literal", "rule"), [("-0.01", "must be >= 0"),
                                               ('"1 ms"', "must be a number"),
                                               ("inf", "must be a finite number"),
                                               ("2.5", "must be <= 2")])  # 100 steps of 20 ms
def test_latency_key_is_validated(tmp_path, literal, rule):
    """One line naming the file and simulation.latency, and the rule broken."""
    text = (ROBOTS / "clearpath_jackal.toml").read_text()
    text = text.replace("duration = 30.0   # s", f"duration = 30.0\nlatency = {literal}")
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(DesignError) as err:
        load_design(path)
    msg = str(err.value)
    assert "simulation.latency" in msg and rule in msg and "bad.toml" in msg
    assert "\n" not in msg


def test_a_latency_loads_and_reaches_the_loop(tmp_path):
    text = (ROBOTS / "clearpath_jackal.toml").read_text()
    path = tmp_path / "late.toml"
    path.write_text(text.replace("duration = 30.0   # s", "duration = 30.0\nlatency = 0.013"))
    d = load_design(path)
    assert d.simulation.latency == 0.013 and d.closed_loop().latency == 0.013




def test_compare_rows_print_the_common_margin_and_the_budget():
    """The table's lines: the common delay margin beside the per-channel ones, the budget in
    ms with what it is added to, an unstable local loop said as such."""
    from toolbox.workflows.compare import local_rows

    channel = {"gain_margin_db": 5.0, "phase_margin_deg": 50.0, "delay_margin_s": 0.077,
               "disk_margin": 0.6, "stable": True}
    lat = {"budget_ms": 18.81, "solve_median_ms": 1.0, "solve_p99_ms": 2.0,
           "solve_max_ms": 3.0, "period_ms": 100.0, "compute_delay": True,
           "verdict": "max solve 3 % of the period: within"}
    rows = dict(local_rows({"margins": {"mpc": {"tau_left": channel,
                                                "common (all inputs)": {"delay_margin_s":
                                                                        0.01881}}},
                            "latency": lat}))
    assert rows["local margins mpc, common (all inputs)"].startswith("DM 0.01881 s")
    assert rows["latency budget (MPC)"].startswith("18.81 ms of extra latency on every input "
                                                   "on top of the one-period compute delay")
    gone = dict(local_rows({"margins": {"mpc": {"common (all inputs)":
                                                {"delay_margin_s": 0.0}}}}))
    assert "unstable" in gone["local margins mpc, common (all inputs)"]


def test_budget_of_an_unstable_loop_is_over():
    """A loop unstable without extra latency: budget 0, OVER, no division by zero."""
    from toolbox.analysis.mpc_margins import latency_budget
    from toolbox.sim.results import RunStatus, SimulationResult

    result = SimulationResult(("t",), {"t": "s"}, np.zeros((1, 1)),
                              RunStatus("completed", "", 0.0, 0),
                              {"controller_log": [{"solve_time_s": 1e-3}]})
    out = latency_budget(result, 0.1, 0.0, compute_delay=False)
    assert out["budget_ms"] == 0 and not out["within_budget"] and "OVER" in out["verdict"]
    ok = latency_budget(result, 0.1, 0.02, compute_delay=False)
    assert ok["within_budget"] and ok["budget_ms"] == pytest.approx(20.0)
    late = latency_budget(result, 0.1, 0.0005, compute_delay=False)
    assert not late["within_budget"]  # a 1 ms solve is a 1 ms latency: over 0.5 ms


class _Scripted:
    """An external controller that sends a fixed sequence of torques, one per period."""

    def __init__(self, commands: np.ndarray, period_steps: int) -> None:
        self.commands = commands
        self.period_steps = period_steps

    def initial_state(self) -> int:
        return 0

    def command(self, state: int, t: float, observation: dict) -> tuple:
        return self.commands[state], state + 1, {}


@pytest.mark.parametrize("latency", [0.0, 0.013, 0.0537, 0.1])
def test_simulated_latency_against_a_second_integrator(latency):
    """Torques held over each MPC period (T = 0.1 s on a 20 ms loop) reach the plant
    ``latency`` later: the simulated wheel speeds and pose equal scipy's adaptive
    integration (rtol 1e-10) of the same dynamics with the input switching at
    j T + latency, to 1e-7 (RK4 of 4 substeps inside the split steps). Rounding the latency
    to a step instead would be off by about 1e-3 (checked)."""
    from scipy.integrate import solve_ivp

    from toolbox.model.dynamics import diffdrive_dynamics, diffdrive_param_vector
    from toolbox.mpc.run import mpc_closed_loop
    from toolbox.sim.simulator import simulate

    d = _design("clearpath_jackal", False)
    d = dataclasses.replace(d, reference=PointReference((1.0, 0.0)))
    loop = mpc_closed_loop(d, latency=latency)
    rng = np.random.default_rng(21)
    n_periods, period = 12, d.mpc.period
    torques = rng.uniform(-3.0, 3.0, size=(n_periods, 2))
    steps = round(period / d.simulation.dt)
    result = simulate(loop, n_periods * period, controller=_Scripted(torques, steps))
    f = diffdrive_dynamics()
    p = diffdrive_param_vector(d.robot.true)

    def applied(t: float) -> np.ndarray:
        j = math.floor((t - latency) / period + 1e-12)
        return torques[j] if j >= 0 else np.zeros(2)

    # integrate piece by piece between the switching times (the input is constant on each)
    switches = sorted({0.0, *(j * period + latency for j in range(n_periods)),
                       n_periods * period})
    switches = [s for s in switches if s <= n_periods * period]
    t_out = np.asarray(result["t"])
    x = np.zeros(7)
    expected = {}
    for a, b in itertools.pairwise(switches):
        if b <= a:
            continue
        u = applied(0.5 * (a + b))
        inside = np.clip(t_out[(t_out > a - 1e-12) & (t_out <= b + 1e-12)], a, b)
        sol = solve_ivp(lambda _t, s, u=u: np.asarray(f(s, u, p)).ravel(), (a, b), x,
                        t_eval=inside, rtol=1e-10, atol=1e-12, method="DOP853")
        for t, col in zip(sol.t, sol.y.T, strict=True):
            expected[round(t / d.simulation.dt)] = col
        x = solve_ivp(lambda _t, s, u=u: np.asarray(f(s, u, p)).ravel(), (a, b), x,
                      rtol=1e-10, atol=1e-12, method="DOP853").y[:, -1]
    for name, i in (("x", 0), ("y", 1), ("theta", 2), ("v", 3), ("omega", 4)):
        sim = np.asarray(result[name])
        ref = np.array([expected[k][i] for k in range(len(t_out))])
        np.testing.assert_allclose(sim, ref, atol=1e-7, err_msg=name)
    steps_late = latency / d.simulation.dt
    if abs(steps_late - round(steps_late)) > 1e-6:  # a latency inside a step
        rounded = simulate(mpc_closed_loop(d, latency=round(latency / d.simulation.dt)
                                           * d.simulation.dt), n_periods * period,
                           controller=_Scripted(torques, steps))
        assert np.abs(np.asarray(rounded["v"]) - np.asarray(result["v"])).max() > 1e-4


def test_compare_budget_counts_from_a_stated_latency():
    """A design stating 5 ms: the budget is what is left beyond it (the common margin less
    5 ms, to 1e-6 ms: the spectral radius grows monotonically there), the header says it."""
    from toolbox.workflows.compare import compare_design

    d = _design("clearpath_jackal", False)
    d = dataclasses.replace(d, simulation=dataclasses.replace(d.simulation, duration=1.0,
                                                              latency=0.005))
    comp = compare_design(d)
    lat = comp.local["latency"]
    assert lat["stated_latency_ms"] == pytest.approx(5.0)
    assert lat["budget_ms"] == pytest.approx(lat["common_delay_margin_ms"] - 5.0, abs=1e-6)
    table = comp.table()
    assert "latency 5 ms)" in table.splitlines()[0]
    assert "on top of the stated 5 ms latency" in table
