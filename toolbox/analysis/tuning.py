"""PI design on the root locus (pole placement) and on the Bode plot (crossover + phase margin).

Both work on the loop as built by ``loops.py``, continuous or as implemented, for any plant:
- root locus: the goal pole s* = -zeta wn + j wn sqrt(1 - zeta^2) (z* = e^{s* dt} when designing
  on the implemented loop) must be a closed-loop pole: 1 + C(s*) P(s*) = 0. C is linear in
  (kp, ki): kp + ki q(s*) = -1 / P(s*) with q = 1/s (continuous) or dt z/(z - 1) (the PID's own
  integrator), two real equations for two gains. For a first-order plant b/(s + a) this is the
  closed form kp = (2 zeta wn - a)/b, ki = wn^2 / b (a test checks it);
- Bode: L(j wc) = -e^{j PM} (|L| = 1 with the phase margin), i.e. kp + ki q(j wc) = -e^{j PM} / P.
Where the loop's plant depends on the gains (a wheel with the other wheel's loop closed by the
same PI) the equations are iterated to a fixed point. Overshoot and settling-time goals are
turned into (zeta, wn) with the second-order formulas (2 % settling: wn = 4 / (zeta Ts)), then
refined on the loop's own linear step response (``design_step_goals``): the PI's zero and the
other poles add overshoot the formulas do not see, so the pole goal is moved (more damping,
another wn) until the predicted step meets both goals, or the best found is reported as missing.
On a speed scenario the goals are then judged where the requirements are: the design's own run,
true speed, worst channel, by the judge's own function (``scenario_step`` calls
``step_metrics.step_metrics``), for the gains as written to the file; the measured (encoder)
speed the loop's output is, and the one channel the loop is, differ from it (5 % designed on
the measured speed was 5.06 % on the true one).
Gains must come out >= 0 and the closed loop stable on both bases (the one designed on and the
other: a continuous design is judged on the loop as implemented too, and the other way round),
and a goal frequency must lie below the Nyquist frequency pi/dt on either basis; otherwise the
goal is reported as impossible (``GoalError``): ``toolbox design`` never hands out gains it would
have to call unstable.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from toolbox.analysis.loops import Loop, StateSpaceData, loop_of
from toolbox.analysis.margins import MarginSet, margins
from toolbox.analysis.stability import unstable_of
from toolbox.controllers.pid import PIDGains
from toolbox.errors import SolverError, ToolboxError

if TYPE_CHECKING:
    from toolbox.design.schema import Design


class GoalError(ToolboxError, ValueError):
    """A design goal that cannot be met (or makes no sense, such as a negative frequency)."""


@dataclass(frozen=True)
class TuningResult:
    loop: str
    method: str
    basis: str
    gains: PIDGains
    goals: dict
    continuous: MarginSet
    implemented: MarginSet
    closed_loop_poles: tuple[complex, ...]  # of the basis the design was made on
    achieved: dict


def damping_from_overshoot(overshoot_pct: float) -> float:
    """zeta of a second-order pair with this step overshoot [%]: -ln(OS)/sqrt(pi^2 + ln^2 OS)."""
    if not 0 < overshoot_pct < 100:
        raise GoalError(f"overshoot must be in (0, 100) %, got {overshoot_pct!r}")
    lg = math.log(overshoot_pct / 100)
    return -lg / math.sqrt(math.pi ** 2 + lg ** 2)


def goals_from_time(overshoot_pct: float, settling_s: float) -> tuple[float, float]:
    """(zeta, wn [rad/s]) from overshoot [%] and 2 % settling time [s] (Ts = 4 / (zeta wn))."""
    if not settling_s > 0:
        raise GoalError(f"settling time must be > 0 s, got {settling_s!r}")
    zeta = damping_from_overshoot(overshoot_pct)
    return zeta, 4 / (zeta * settling_s)


def _eval(ss: StateSpaceData, point: complex) -> complex:
    n = ss.a.shape[0]
    return complex((ss.c @ np.linalg.solve(point * np.eye(n) - ss.a, ss.b) + ss.d)[0, 0])


def _q(point: complex, dt: float) -> complex:
    """The integrator's factor in C = kp + ki q: 1/s, or dt z/(z - 1) of the PID code."""
    return dt * point / (point - 1) if dt > 0 else 1 / point


def _pi_at(gains: PIDGains, point: complex, dt: float) -> complex:
    return gains.kp + gains.ki * _q(point, dt)


def _solve(design: Design, loop_name: str, basis: str, point: complex, target_l: complex,
           start: PIDGains) -> PIDGains:
    """PI gains with L(point) = target_l on ``basis``, iterated where P depends on the gains."""
    if loop_of(design, loop_name).channels != 1:
        raise GoalError(f"loop {loop_name!r} is the 2x2 system: design one of its single-loop "
                        "views (wheel_left, wheel_right, v, omega); both wheels get the gains")
    gains = replace(start, kd=0.0)
    if gains.kp == 0 and gains.ki == 0:
        gains = replace(gains, kp=1.0)
    attr = "continuous_ss" if basis == "continuous" else "implemented_ss"

    def loop_value(g: PIDGains) -> tuple[complex, float]:
        ss: StateSpaceData = getattr(loop_of(design, loop_name, g), attr)
        return _eval(ss, point), ss.dt

    q = _q(point, design.simulation.dt if basis != "continuous" else 0.0)
    if abs(q.imag) < 1e-300:
        raise GoalError("the goal point lies on the real axis: kp and ki are not determined")
    for _ in range(30):
        value, dt = loop_value(gains)
        need = target_l * _pi_at(gains, point, dt) / value  # C that meets it with this plant
        ki = need.imag / q.imag
        new = replace(gains, kp=float(need.real - ki * q.real), ki=float(ki))
        if abs(new.kp - gains.kp) <= 1e-12 * max(abs(new.kp), 1e-9) and \
                abs(new.ki - gains.ki) <= 1e-12 * max(abs(new.ki), 1e-9):
            return new
        gains = new
    # the plant depends on the gains (other wheel closed): solve L(point) = target directly
    from scipy.optimize import fsolve

    def residual(x: np.ndarray) -> list[float]:
        value, _ = loop_value(replace(gains, kp=float(x[0]), ki=float(x[1])))
        r = value / target_l - 1
        return [r.real, r.imag]

    x, _info, ok, _ = fsolve(residual, [gains.kp, gains.ki], full_output=True, xtol=1e-13)
    if ok != 1 or max(abs(v) for v in residual(x)) > 1e-9:
        raise SolverError(f"the PI gains for loop {loop_name!r} did not converge (the loop's "
                          "plant depends on the gains: the other wheel is closed by the same PI)")
    return replace(gains, kp=float(x[0]), ki=float(x[1]))


def _check_gains(gains: PIDGains, what: str) -> None:
    if gains.kp < 0 or gains.ki < 0:
        raise GoalError(f"{what} cannot be met by a PI with kp, ki >= 0 (it needs kp = "
                        f"{gains.kp:.4g}, ki = {gains.ki:.4g})")


def _result(design: Design, loop_name, method, basis, gains, goals, achieved_extra) -> TuningResult:
    loop: Loop = loop_of(design, loop_name, gains)
    ss = loop.continuous_ss if basis == "continuous" else loop.implemented_ss
    poles = ss.closed_loop_poles()
    mc, mi = margins(loop.continuous_ss), margins(loop.implemented_ss)
    return TuningResult(loop_name, method, basis, gains, goals, mc, mi,
                        tuple(complex(p) for p in poles), achieved_extra(ss, poles, mc, mi))


def design_root_locus(design: Design, loop_name: str, zeta: float, wn: float,
                      basis: str = "continuous") -> TuningResult:
    """PI gains placing a closed-loop pair at damping ``zeta`` and natural frequency ``wn``:
    a complex pair for 0 < zeta < 1, two real poles -wn (zeta -+ sqrt(zeta^2 - 1)) for
    zeta > 1 (a double pole, zeta = 1, is not fixed by the two conditions)."""
    gains, goal_poles = _root_locus_gains(design, loop_name, zeta, wn, basis)
    dt = design.simulation.dt
    goals = {"zeta": zeta, "wn": wn}

    def achieved(ss, poles, mc, mi):
        if basis == "continuous":
            s_poles = poles
        else:  # poles at z = 0 (pure delays) map to s = -inf: leave them out
            nonzero = poles[np.abs(poles) > 1e-12].astype(complex)
            s_poles = np.log(nonzero) / dt
        if s_poles.size == 0:  # every pole at z = 0 (a deadbeat loop): no finite s to read
            return {"zeta": math.nan, "wn": math.nan, "pole": complex(math.nan, math.nan)}
        found = [s_poles[int(np.argmin(np.abs(s_poles - g)))] for g in goal_poles]
        if len(found) == 1:
            p = found[0]
            return {"zeta": -p.real / abs(p), "wn": abs(p), "pole": p}
        # two real poles: the pair's zeta and wn from their sum and product
        prod, total = (found[0] * found[1]).real, -(found[0] + found[1]).real
        wn_a = math.sqrt(prod) if prod > 0 else math.nan
        return {"zeta": total / (2 * wn_a) if wn_a > 0 else math.nan, "wn": wn_a,
                "pole": found[0]}

    res = _result(design, loop_name, "rootlocus", basis, gains, goals, achieved)
    _stable_or_error(res, basis, f"poles at zeta = {zeta:g}, wn = {wn:g} rad/s")
    return res


def _root_locus_gains(design: Design, loop_name: str, zeta: float, wn: float, basis: str
                      ) -> tuple[PIDGains, list[complex]]:
    """(PI gains, goal poles in s) of ``design_root_locus``, before its margins and stability
    (``GoalError`` for a goal out of range or gains that would have to be negative)."""
    if not (zeta > 0 and math.isfinite(zeta)) or zeta == 1:
        raise GoalError(f"damping ratio must be > 0 and not 1 (0 < zeta < 1: a complex pair; "
                        f"zeta > 1: two real poles; 1 is a double pole), got {zeta!r}")
    if not (wn > 0 and math.isfinite(wn)):
        raise GoalError(f"natural frequency must be > 0 rad/s, got {wn!r}")
    dt = design.simulation.dt
    start = _start(design)
    if zeta < 1:
        s_goal = complex(-zeta * wn, wn * math.sqrt(1 - zeta * zeta))
        if s_goal.imag * dt >= math.pi:  # on either basis: the loop as implemented aliases it
            raise GoalError(f"the goal pole's frequency {s_goal.imag:g} rad/s (wn {wn:g} "
                            f"rad/s, zeta {zeta:g}) is beyond the Nyquist frequency "
                            f"{math.pi / dt:.4g} rad/s of dt = {dt:g} s")
        point = s_goal if basis == "continuous" else cmath.exp(s_goal * dt)
        gains = _solve(design, loop_name, basis, point, -1.0 + 0j, start)
        goal_poles = [s_goal]
    else:
        root = wn * math.sqrt(zeta * zeta - 1)
        goal_poles = [complex(-zeta * wn + root), complex(-zeta * wn - root)]
        points = [p if basis == "continuous" else cmath.exp(p * dt) for p in goal_poles]
        gains = _solve_real_pair(design, loop_name, basis, points, start)
    _check_gains(gains, f"poles at zeta = {zeta:g}, wn = {wn:g} rad/s on loop {loop_name!r}")
    return gains, goal_poles


def _stable_on_both_bases(design: Design, loop_name: str, gains: PIDGains) -> bool:
    """What ``_stable_or_error`` asks, from the closed-loop poles alone (no margins)."""
    loop = loop_of(design, loop_name, gains)
    return all(unstable_of(ss.closed_loop_a(), ss.is_discrete).size == 0
               for ss in (loop.continuous_ss, loop.implemented_ss))


def _solve_real_pair(design: Design, loop_name: str, basis: str, points: list[complex],
                     start: PIDGains) -> PIDGains:
    """PI gains with L(p) = -1 at two real points (two real equations for kp, ki), iterated
    where the plant depends on the gains."""
    if loop_of(design, loop_name).channels != 1:
        raise GoalError(f"loop {loop_name!r} is the 2x2 system: design one of its single-loop "
                        "views (wheel_left, wheel_right, v, omega); both wheels get the gains")
    gains = replace(start, kd=0.0)
    if gains.kp == 0 and gains.ki == 0:
        gains = replace(gains, kp=1.0)
    attr = "continuous_ss" if basis == "continuous" else "implemented_ss"
    dt = design.simulation.dt if basis != "continuous" else 0.0
    qs = [_q(p, dt).real for p in points]
    if abs(qs[0] - qs[1]) < 1e-12 * max(abs(qs[0]), abs(qs[1])):
        raise GoalError("the two real goal poles coincide: kp and ki are not determined")
    for _ in range(60):
        ss: StateSpaceData = getattr(loop_of(design, loop_name, gains), attr)
        # P(p) = L(p) / C(p) with the current gains; C that meets both: kp + ki q = -1 / P
        need = [(-_pi_at(gains, p, ss.dt) / _eval(ss, p)).real for p in points]
        ki = (need[0] - need[1]) / (qs[0] - qs[1])
        new = replace(gains, kp=float(need[0] - ki * qs[0]), ki=float(ki))
        if abs(new.kp - gains.kp) <= 1e-12 * max(abs(new.kp), 1e-9) and \
                abs(new.ki - gains.ki) <= 1e-12 * max(abs(new.ki), 1e-9):
            return new
        gains = new
    raise SolverError(f"the PI gains for loop {loop_name!r} placing two real poles did not "
                      "converge (the loop's plant depends on the gains)")


def design_bode(design: Design, loop_name: str, crossover: float, phase_margin_deg: float,
                basis: str = "continuous") -> TuningResult:
    """PI gains giving |L(j wc)| = 1 with phase margin ``phase_margin_deg`` at ``crossover``."""
    if not (crossover > 0 and math.isfinite(crossover)):
        raise GoalError(f"crossover frequency must be > 0 rad/s, got {crossover!r}")
    if not 0 < phase_margin_deg < 180:
        raise GoalError(f"phase margin must be in (0, 180) deg, got {phase_margin_deg!r}")
    dt = design.simulation.dt
    if crossover * dt >= math.pi:  # on either basis: the loop as implemented cannot cross there
        raise GoalError(f"crossover {crossover:g} rad/s is beyond the Nyquist frequency "
                        f"{math.pi / dt:.4g} rad/s of dt = {dt:g} s")
    point = 1j * crossover if basis == "continuous" else cmath.exp(1j * crossover * dt)
    target = -cmath.exp(1j * math.radians(phase_margin_deg))
    start = _start(design)
    gains = _solve(design, loop_name, basis, point, target, start)
    if gains.kp < 0 or gains.ki < 0:
        ss = getattr(loop_of(design, loop_name, gains),
                     "continuous_ss" if basis == "continuous" else "implemented_ss")
        phi = math.degrees(cmath.phase(_eval(ss, point) / _pi_at(gains, point, ss.dt)))
        lo = 180 + phi + math.degrees(cmath.phase(_q(point, ss.dt)))
        hi = 180 + phi
        raise GoalError(f"phase margin {phase_margin_deg:g} deg at {crossover:g} rad/s cannot be "
                        f"met by a PI on loop {loop_name!r} ({basis}): with kp, ki >= 0 it "
                        f"reaches {max(lo, 0):.4g} to {hi:.4g} deg there")
    goals = {"crossover_rad_s": crossover, "phase_margin_deg": phase_margin_deg}

    def achieved(ss, poles, mc, mi):
        # at the crossover the design placed (of several, the one nearest the goal); the
        # margins printed beside give the smallest phase margin over every crossover
        m = mc if basis == "continuous" else mi
        if not m.gain_crossovers:
            return {"crossover_rad_s": math.nan, "phase_margin_deg": math.nan}
        k = int(np.argmin([abs(math.log(w / crossover)) for w in m.gain_crossovers]))
        return {"crossover_rad_s": m.gain_crossovers[k],
                "phase_margin_deg": m.phase_margins_deg[k]}

    res = _result(design, loop_name, "bode", basis, gains, goals, achieved)
    _stable_or_error(res, basis, f"crossover {crossover:g} rad/s with {phase_margin_deg:g} deg")
    return res


def _start(design: Design) -> PIDGains:
    g = design.speed_pid if design.kind == "ackermann" else design.wheel_pid
    return g


def _stable_or_error(res: TuningResult, basis: str, what: str) -> None:
    """Both bases: the one designed on first, then the other."""
    other = "implemented" if basis == "continuous" else "continuous"
    for name in (basis, other):
        m = res.continuous if name == "continuous" else res.implemented
        if not m.stable:
            poles = ", ".join(f"{p:.4g}" for p in m.unstable_poles)
            raise GoalError(f"{what} on loop {res.loop!r} ({basis} design): the PI that meets it "
                            f"(kp = {res.gains.kp:.4g}, ki = {res.gains.ki:.4g}) leaves the "
                            f"{name} closed loop unstable (poles {poles}); nothing written")


STEP_REFINE_ROUNDS = 20  # outer rounds: damping for the overshoot, then wn for the settling time
STEP_ZETA_MAX = 8.0  # beyond 1 the pair is real: a slow pole near the PI's zero, a fast one
STEP_SLOWER_MAX = 4  # halvings of wn when no damping meets the overshoot (wn / 16 at most)


def linear_step(ss: StateSpaceData, horizon_s: float, points: int = 4000
                ) -> tuple[np.ndarray, np.ndarray]:
    """(t [s], y) of the unit-step response of the unity-feedback loop ``ss`` (SISO) from rest:
    the implemented loop step by step as the simulator samples it, the continuous loop by the
    exact matrix exponential over ``points`` steps of ``horizon_s``."""
    if ss.is_discrete:
        steps = max(math.ceil(horizon_s / ss.dt), 8)
        with np.errstate(all="ignore"):
            y = ss.closed_loop_response(np.ones(1), steps)[:, 0]
        return np.arange(steps) * ss.dt, y
    from scipy.linalg import expm

    h = horizon_s / points
    m = np.linalg.solve(np.eye(1) + ss.d, np.eye(1))  # e = r - y, y = c x + d e
    a = ss.a - ss.b @ m @ ss.c
    b = ss.b @ m
    c, d = m @ ss.c, ss.d @ m
    n = a.shape[0]
    big = np.zeros((n + 1, n + 1))
    big[:n, :n], big[:n, n:] = a * h, b * h
    phi = expm(big)  # [[e^{Ah}, int e^{As} ds B], [0, 1]]: exact for a step held constant
    ad, bd = phi[:n, :n], phi[:n, n]
    block = 64  # x_{k+m} = ad^m x_k + x_m (x_0 = 0): m steps of every row at once
    xs = np.zeros((points + 1 + block, n))
    for k in range(1, block):
        xs[k] = ad @ xs[k - 1] + bd
    xs[block] = ad @ xs[block - 1] + bd
    jump, shift = np.linalg.matrix_power(ad, block), xs[block].copy()
    for k in range(block, points + 1, block):
        xs[k:k + block] = xs[k - block:k] @ jump.T + shift
    y = xs[:points + 1] @ c[0] + float(d.sum())
    return np.arange(points + 1) * h, y


def predicted_step(design: Design, loop_name: str, gains: PIDGains, basis: str, horizon_s: float
                   ) -> tuple[float, float]:
    """(overshoot [%], 2 % settling time [s]) of the loop's linear unit step on ``basis``
    (NaN settling: not settled within ``horizon_s``)."""
    from toolbox.analysis.step_metrics import step_info

    loop = loop_of(design, loop_name, gains)
    ss = loop.continuous_ss if basis == "continuous" else loop.implemented_ss
    t, y = linear_step(ss, horizon_s)
    info = step_info(t, y, 1.0)
    return info.overshoot_pct, info.settling_time_s


def design_step_goals(design: Design, loop_name: str, overshoot_pct: float, settling_s: float,
                      basis: str = "continuous", on: str = "scenario") -> TuningResult:
    """PI gains whose step has at most ``overshoot_pct`` [%] overshoot and settles within
    ``settling_s`` [s]: root-locus pole placement, starting from the second-order formulas and
    moving the goal pair until the step meets both goals (damping by bisection for the
    overshoot, wn scaled for the settling time).

    Which step (``on``): ``"scenario"`` (default) judges a speed scenario's own run as
    ``toolbox check`` does, with the judge's one function (``scenario_step``: the true speed,
    worst channel, the design's settling band), the linear loop step searched first as a cheap
    start; ``"loop"``, and any position scenario (no step requirement applies there): the
    loop's linear unit step on ``basis``. ``achieved`` holds the linear step (``step_*``) and,
    when judged on the scenario, the judged numbers (``scenario_*``, for the gains as they are
    written: ``written_gains``); ``step_goals_met`` says whether the goals hold on the step
    they were judged on."""
    if on not in ("scenario", "loop"):
        raise GoalError(f"step goals are judged on 'scenario' or 'loop', got {on!r}")
    zeta0, wn0 = goals_from_time(overshoot_pct, settling_s)
    horizon = 6.0 * settling_s

    def linear(gains: PIDGains) -> dict:
        os_, ts = predicted_step(design, loop_name, gains, basis, horizon)
        return {"overshoot_pct": os_, "settling_time_s": ts}

    search = StepSearch(design, loop_name, basis, overshoot_pct, settling_s)
    zeta, wn, judged = search.run(zeta0, wn0, linear)
    if on == "scenario" and speed_scenario(design):
        zeta, wn, judged = search.run(zeta, wn, lambda g: scenario_step(design, g))
    res = design_root_locus(design, loop_name, zeta, wn, basis)
    lin = linear(res.gains)
    achieved = {**res.achieved, "step_overshoot_pct": lin["overshoot_pct"],
                "step_settling_s": lin["settling_time_s"]}
    if "band_pct" in judged:  # judged on the scenario's run, for the gains as written
        res = replace(res, gains=written_gains(res.gains))
        achieved.update({"scenario_overshoot_pct": judged["overshoot_pct"],
                         "scenario_settling_s": judged["settling_time_s"],
                         "scenario_steady_state_error": judged["steady_state_error"]})
    goals = {"overshoot_pct": overshoot_pct, "settling_s": settling_s, "zeta": zeta, "wn": wn}
    return replace(res, goals=goals, achieved=achieved, method="rootlocus")


WRITTEN_DIGITS = 6  # significant digits of a gain in a design file (analysis/design_io.py)


def written_gains(gains: PIDGains) -> PIDGains:
    """``gains`` rounded as ``toolbox design --write`` stores them (rounding is idempotent)."""
    return replace(gains, kp=float(f"{gains.kp:.{WRITTEN_DIGITS}g}"),
                   ki=float(f"{gains.ki:.{WRITTEN_DIGITS}g}"))


def speed_scenario(design: Design) -> bool:
    """Whether the design's scenario is a speed step (the scenario step requirements apply)."""
    from toolbox.sim.references import (
        BodySpeedReference,
        CarSpeedReference,
        WheelSpeedReference,
    )

    return isinstance(design.reference, (WheelSpeedReference, BodySpeedReference,
                                         CarSpeedReference))


def scenario_step(design: Design, gains: PIDGains) -> dict:
    """The step characteristics of the design's own run with the speed PI ``gains`` as they
    are written (``written_gains``), as the requirement judge computes them
    (``step_metrics.step_metrics`` of the run on the true speed, with the design's
    ``settling_band_pct``, in ``band_pct``); overshoot and settling inf for a run that stopped
    early (the judge fails every scenario requirement of such a run)."""
    from toolbox.analysis.step_metrics import step_metrics
    from toolbox.sim.simulator import simulate

    key = "speed_pid" if design.kind == "ackermann" else "wheel_pid"
    trial = replace(design, **{key: written_gains(gains)})
    scen = design.requirements.scenario if design.requirements is not None else None
    band = scen.settling_band_pct if scen is not None else 2.0
    result = simulate(trial.closed_loop(), design.simulation.duration)
    m = step_metrics(result, trial, band)
    if not result.status.ok:
        m = {**m, "overshoot_pct": math.inf, "settling_time_s": math.inf}
    return {**m, "band_pct": band}


class StepSearch:
    """The goal pair (zeta, wn) whose step meets an overshoot [%] and a settling [s] goal, for
    one design, loop and basis; each pair is placed once (``_root_locus_gains``, kept only when
    the closed loop is stable on both bases) and judged once per judge."""

    def __init__(self, design: Design, loop_name: str, basis: str, overshoot_pct: float,
                 settling_s: float) -> None:
        self.design, self.loop, self.basis = design, loop_name, basis
        self.overshoot, self.settling = overshoot_pct, settling_s
        self._gains: dict[tuple[float, float], PIDGains | None] = {}

    def gains(self, zeta: float, wn: float) -> PIDGains | None:
        key = (zeta, wn)
        if key not in self._gains:
            try:
                g, _ = _root_locus_gains(self.design, self.loop, zeta, wn, self.basis)
                ok = _stable_on_both_bases(self.design, self.loop, g)
            except (GoalError, SolverError):  # this pair cannot be placed: try others
                g, ok = None, False
            self._gains[key] = g if ok else None
        return self._gains[key]

    def run(self, zeta: float, wn: float, step: Callable[[PIDGains], dict]
            ) -> tuple[float, float, dict]:
        """(zeta, wn, step characteristics) of the pair found from (``zeta``, ``wn``) that
        meets both goals, or of the best found; ``step(gains)`` judges a pair (a dict with
        ``overshoot_pct`` and ``settling_time_s``). A start that cannot be placed at all is
        the error ``design_root_locus`` gives for it."""
        seen: dict[tuple[float, float], tuple[float, float, dict] | None] = {}

        def trial(z: float, w: float) -> tuple[float, float, dict] | None:
            if (z, w) not in seen:
                g = self.gains(z, w)
                seen[(z, w)] = None if g is None else (z, w, step(g))
            return seen[(z, w)]

        zeta0, wn0 = zeta, wn
        wn_top = max(wn0, 0.99 * math.pi / self.design.simulation.dt)
        best = trial(zeta, wn)
        for z in (1.05, 1.5, 2.0, 4.0, STEP_ZETA_MAX):  # e.g. a pair slower than the open loop
            if best is not None:
                break
            zeta, best = z, trial(z, wn)
        if best is None:  # no pair at this wn: the starting goal's own error
            design_root_locus(self.design, self.loop, zeta0, wn0, self.basis)
            raise GoalError(f"no stable PI places a pair at wn = {wn0:g} rad/s on loop "
                            f"{self.loop!r} ({self.basis})")

        def os_of(t: tuple[float, float, dict]) -> float:
            return t[2]["overshoot_pct"]

        def ts_of(t: tuple[float, float, dict]) -> float:
            return t[2]["settling_time_s"]

        def score(t: tuple[float, float, dict]) -> float:
            miss_os = max(0.0, os_of(t) - self.overshoot) / self.overshoot
            ts = ts_of(t)
            miss_ts = max(0.0, ts - self.settling) / self.settling if math.isfinite(ts) \
                else math.inf
            return max(miss_os, miss_ts)

        slower = 0
        for _ in range(STEP_REFINE_ROUNDS):
            if score(best) == 0.0:
                break
            current = trial(zeta, wn)
            if current is None:
                break
            if os_of(current) > self.overshoot:  # more damping at this wn: bisect on zeta
                lo, hi, met = zeta, STEP_ZETA_MAX, False
                top = trial(STEP_ZETA_MAX, wn)  # the most damping tried: if it misses, so do all
                for _ in range(30 if top is not None and os_of(top) <= self.overshoot else 0):
                    mid = 0.5 * (lo + hi)
                    if abs(mid - 1.0) < 1e-6:  # a double pole is not placed: step past it
                        mid = 1.0 + 1e-6
                    t = trial(mid, wn)
                    if t is not None and os_of(t) <= self.overshoot:
                        hi, current, met = mid, t, True
                    else:
                        lo = mid
                    if hi - lo < 1e-4:
                        break
                if not met and slower < STEP_SLOWER_MAX:
                    # no damping up to STEP_ZETA_MAX meets the overshoot at this wn (a torque
                    # limit that winds the step up, the other mode of the wheels): slower
                    slower += 1
                    wn *= 0.5
                    continue
                zeta = hi
            if current is not None and score(current) < score(best):
                best = current
            ts = ts_of(current) if current is not None else math.nan
            if not math.isfinite(ts) or ts <= self.settling or wn >= wn_top:
                break
            # settling scales about as 1 / wn; a goal wn at or beyond the Nyquist frequency
            # is not a goal (a real pair there maps to z ~ 0: every such pair gives the same
            # gains)
            wn = min(wn * min(ts / self.settling, 4.0), wn_top)
        return best


def step_goals_met(res: TuningResult) -> bool:
    """Whether a ``design_step_goals`` result meets its overshoot and settling goals on the
    step they were judged on (the scenario run where it was judged, else the linear step)."""
    a = res.achieved
    judged = "scenario_overshoot_pct" in a
    os_ = a.get("scenario_overshoot_pct" if judged else "step_overshoot_pct")
    ts = a.get("scenario_settling_s" if judged else "step_settling_s")
    if os_ is None or ts is None:
        return True
    return os_ <= res.goals["overshoot_pct"] + 1e-9 and math.isfinite(ts) and \
        ts <= res.goals["settling_s"] + 1e-12
