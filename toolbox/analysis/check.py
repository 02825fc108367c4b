"""Evaluate a design's requirements: margins of every loop (self-checked) and its scenario.

``check_design(design)`` is the one entry point (``toolbox check`` and the report use it). Every
loop always gets two implicit requirements: its implemented closed loop is stable (an unstable
loop fails with its poles, it is not bad input), and its margins pass the self-check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from toolbox.analysis.loops import Loop, StateSpaceData, design_loops
from toolbox.analysis.margins import (
    MarginSet,
    characteristic_frequencies,
    frequency_grid,
    margins,
    mimo_disk_margin,
)
from toolbox.analysis.perturbed import (
    CommonMargins,
    closed_loop_unstable,
    common_margins,
    rotated_pole_gap,
)
from toolbox.analysis.selfcheck import CheckItem, SelfCheck, self_check
from toolbox.design import Design
from toolbox.design.requirements import SPEED_SCENARIOS, Requirements
from toolbox.errors import DesignError
from toolbox.sim.references import (
    BodySpeedReference,
    CarSpeedReference,
    LineReference,
    PathReference,
    PointReference,
    WheelSpeedReference,
)
from toolbox.sim.results import SimulationResult

MARGIN_UNITS = {
    "gain_margin_db": "dB", "phase_margin_deg": "deg", "delay_margin_s": "s",
    "delay_margin_samples": "samples", "disk_margin": "1", "modulus_margin": "1",
}
# margins of the 2x2 wheel loop with both wheels perturbed together (``perturbed.py``)
COMMON_UNITS = {
    "common_gain_margin_db": "dB", "common_phase_margin_deg": "deg",
    "common_delay_margin_s": "s", "common_delay_margin_samples": "samples",
}


@dataclass(frozen=True)
class LoopAnalysis:
    """Margins of one loop, continuous and as implemented, with their self-checks.

    For the 2x2 ``wheels`` loop the gain, phase, delay and modulus margins are the worst of the
    loop-at-a-time views (wheel_left, wheel_right: one wheel perturbed, the other loop closed)
    and ``disk_margin`` is the multivariable (simultaneous, independent per wheel) disk margin;
    ``loop_at_a_time_disk_margin`` keeps the single-loop one, and ``common`` holds the margins
    with both wheels perturbed together by one factor (the same gain, phase or delay), as
    (continuous, implemented).
    """

    name: str
    description: str
    continuous: MarginSet
    implemented: MarginSet
    check_continuous: SelfCheck
    check_implemented: SelfCheck
    loop_at_a_time_disk_margin: tuple[float, float] | None = None
    common: tuple[CommonMargins, CommonMargins] | None = None

    @property
    def selfcheck_ok(self) -> bool:
        return self.check_continuous.ok and self.check_implemented.ok

    def selfcheck_failures(self) -> list[str]:
        out = []
        for basis, sc in (("continuous", self.check_continuous),
                          ("implemented", self.check_implemented)):
            out.extend(f"{basis} {item.name}: {item.detail}" for item in sc.failures())
        return out

    def margin_set(self, basis: str) -> MarginSet:
        return self.continuous if basis == "continuous" else self.implemented

    def common_set(self, basis: str) -> CommonMargins | None:
        if self.common is None:
            return None
        return self.common[0] if basis == "continuous" else self.common[1]

    def to_json(self) -> dict:
        out = {
            "description": self.description,
            "continuous": self.continuous.as_dict(),
            "implemented": self.implemented.as_dict(),
            "selfcheck_ok": bool(self.selfcheck_ok),
            "selfcheck_failures": self.selfcheck_failures(),
        }
        if self.loop_at_a_time_disk_margin is not None:
            out["loop_at_a_time_disk_margin"] = {  # None for an unstable closed loop
                "continuous": _finite_or_none(self.loop_at_a_time_disk_margin[0])
                if self.continuous.stable else None,
                "implemented": _finite_or_none(self.loop_at_a_time_disk_margin[1])
                if self.implemented.stable else None,
            }
        if self.common is not None:  # an unstable closed loop has no margins: None
            out["common"] = {}
            for basis in ("continuous", "implemented"):
                doc = self.common_set(basis).as_dict()
                out["common"][basis] = doc if self.margin_set(basis).stable else \
                    _no_margins(doc)
        return out


@dataclass(frozen=True)
class RequirementResult:
    """One requirement: ``value`` against ``limit`` (``sense`` "min": value >= limit)."""

    name: str
    value: float
    limit: float
    passed: bool
    unit: str
    sense: str = "min"
    detail: str = ""
    unstable: bool = False  # a margin of an unstable closed loop: no value, the row fails
    info: dict | None = None  # structured detail for the JSON (e.g. the worst limit excess)

    @property
    def message(self) -> str:
        rel = ">=" if self.sense == "min" else "<="
        verdict = "holds" if self.passed else "FAILS"
        value, limit = format_pair(self.value, self.limit)
        if self.unstable:
            value = "unstable"
        text = f"{self.name} = {value} {self.unit}, required {rel} " \
               f"{limit} {self.unit}: {verdict}"
        return f"{text} ({self.detail})" if self.detail else text

    def to_json(self) -> dict:
        value = None if self.unstable else _finite_or_none(self.value)
        return {"name": self.name, "value": value, "limit": self.limit,
                "passed": bool(self.passed),
                "unit": self.unit, "sense": self.sense,
                "value_infinite": (value is None and not math.isnan(self.value)
                                   and not self.unstable),
                "unstable": bool(self.unstable), "detail": self.detail,
                **({"info": self.info} if self.info else {})}


@dataclass(frozen=True)
class DesignCheck:
    name: str
    path: str
    loops: dict[str, LoopAnalysis]
    requirements: list[RequirementResult] = field(default_factory=list)
    warnings: tuple[str, ...] = ()  # what the run shows that no requirement asked about

    @property
    def passed(self) -> bool:
        return all(r.passed for r in self.requirements)

    def failures(self) -> list[RequirementResult]:
        return [r for r in self.requirements if not r.passed]

    def to_json(self) -> dict:
        return {
            "name": self.name, "path": self.path, "passed": bool(self.passed),
            "loops": {name: la.to_json() for name, la in self.loops.items()},
            "requirements": [r.to_json() for r in self.requirements],
            "warnings": list(self.warnings),
        }


# ---- analysis ----------------------------------------------------------------------------
def analyse_loops(design: Design) -> dict[str, LoopAnalysis]:
    """Margins and self-checks of every loop of ``design`` (cached on the loop's numbers)."""
    return dict(_analyse_cached(analysis_key(design), design))


def analysis_key(design: Design) -> tuple:
    """The numbers that define ``design``'s loops: designs with equal keys share an analysis."""
    sim = design.simulation
    gains = design.speed_pid if design.kind == "ackermann" else design.wheel_pid
    return (design.robot, gains, sim.dt, sim.integrator, sim.substeps,
            design.encoder if design.kind == "diffdrive" else "", design.delay_steps)


def _analyse_cached(key, design: Design):
    return _ANALYSED(key, lambda: _analyse(design_loops(design)))


class _Cache:
    """A small memo on the loop-defining numbers (designs often share their inner loops); the
    results are frozen dataclasses, so sharing them is safe. Bounded to ``size`` entries."""

    def __init__(self, size: int = 64) -> None:
        self.store: dict = {}
        self.size = size

    def __call__(self, key, make):
        if key not in self.store:
            if len(self.store) >= self.size:
                self.store.pop(next(iter(self.store)))
            self.store[key] = tuple(make().items())
        return self.store[key]


_ANALYSED = _Cache()


def analyse_loop(loop: Loop) -> LoopAnalysis:
    """Margins and self-checks of one single loop."""
    mc, mi = margins(loop.continuous_ss), margins(loop.implemented_ss)
    return LoopAnalysis(loop.name, loop.description, mc, mi,
                        self_check(loop.continuous_ss, mc), self_check(loop.implemented_ss, mi))


def _analyse(loops: dict[str, Loop]) -> dict[str, LoopAnalysis]:
    out: dict[str, LoopAnalysis] = {}
    for name, loop in loops.items():
        if loop.channels == 1 and loop.mirror_of in out:  # the same L: the same analysis
            out[name] = replace(out[loop.mirror_of], name=name, description=loop.description)
        elif loop.channels == 1:
            out[name] = analyse_loop(loop)
    if "wheels" in loops:
        out = {"wheels": _mimo(loops["wheels"], out["wheel_left"], out["wheel_right"]), **out}
    return out


def _mimo(loop: Loop, left: LoopAnalysis, right: LoopAnalysis) -> LoopAnalysis:
    sets = []
    checks = []
    commons = []
    for basis, ss in (("continuous", loop.continuous_ss), ("implemented", loop.implemented_ss)):
        views = (left.margin_set(basis), right.margin_set(basis))
        corners = characteristic_frequencies(ss)  # the pencils once, for both grids
        alpha, w_peak = mimo_disk_margin(ss, frequency_grid(ss, 100, frequencies=corners))
        worst = _worst(views)
        sets.append(replace(worst, disk_margin=alpha,
                            notes=(*worst.notes, "gain/phase/delay/modulus: worst loop-at-a-time "
                                   f"view; disk margin: multivariable (peak at {w_peak:.6g} "
                                   "rad/s); common_*: both wheels perturbed together")))
        cm = common_margins(ss)
        commons.append(cm)
        mimo = _mimo_check(ss, alpha, frequency_grid(ss, 1000, frequencies=corners))
        checks.append(SelfCheck((*mimo.items, *common_check(ss, cm))))
    lat = (min(left.continuous.disk_margin, right.continuous.disk_margin),
           min(left.implemented.disk_margin, right.implemented.disk_margin))
    return LoopAnalysis(loop.name, loop.description, sets[0], sets[1], checks[0], checks[1], lat,
                        (commons[0], commons[1]))


def common_check(ss: StateSpaceData, cm: CommonMargins) -> list[CheckItem]:
    """The common margins against closed-loop poles of the 2x2 loop with both wheels scaled,
    rotated or delayed together: just inside stable, just beyond unstable."""
    from toolbox.analysis.margins import with_delay
    from toolbox.analysis.selfcheck import (
        MAX_DELAY_SAMPLES,
        gain_bracket,
        pade_order_for,
        phase_beyond,
        rounding_near_one,
    )
    from toolbox.analysis.stability import is_stable

    if closed_loop_unstable(ss):
        return []

    def word(n: int) -> str:
        return "stable" if n == 0 else "unstable"

    items = []
    if math.isfinite(cm.gain_margin):
        near, far = gain_bracket(cm.gain_margin)
        inside, beyond = closed_loop_unstable(ss, near), closed_loop_unstable(ss, far)
        items.append(CheckItem("common gain margin (poles)", inside == 0 and beyond > 0,
                               f"both wheels x{near:.6g}: {word(inside)}, x{far:.6g}: "
                               f"{word(beyond)}"))
    else:
        bad = [g for g in np.geomspace(1e-3, 1e3, 13) if closed_loop_unstable(ss, g)]
        items.append(CheckItem("common gain margin (poles)", not bad,
                               "no common gain crossing; both wheels x1e-3 to x1e3 "
                               + ("stable" if not bad else f"UNSTABLE at x{bad[0]:.3g}")))
    if math.isfinite(cm.phase_margin_deg) and cm.phase_margin_deg > 0:
        pm = math.radians(cm.phase_margin_deg)
        lo = closed_loop_unstable(ss, complex(math.cos(0.99 * pm), -math.sin(0.99 * pm)))
        far = phase_beyond(pm)
        hi = closed_loop_unstable(ss, complex(math.cos(far), -math.sin(far)))
        items.append(CheckItem("common phase margin (poles)", lo == 0 and hi > 0,
                               f"both wheels lagged {0.99 * cm.phase_margin_deg:.6g} deg: "
                               f"{word(lo)}, {math.degrees(far):.6g} deg: {word(hi)}"))
    if math.isfinite(cm.delay_margin_s) and cm.delay_margin_s > 0:
        lo_s, hi_s = 0.99 * cm.delay_margin_s, 1.01 * cm.delay_margin_s
        if ss.is_discrete:
            n_lo, n_hi = math.floor(lo_s / ss.dt), math.ceil(hi_s / ss.dt)
            s_lo = s_hi = True
            if n_hi <= MAX_DELAY_SAMPLES:
                s_lo = is_stable(with_delay(ss, n_lo * ss.dt).closed_loop_a(), True)
                s_hi = is_stable(with_delay(ss, n_hi * ss.dt).closed_loop_a(), True)
            if n_hi <= MAX_DELAY_SAMPLES and not (s_lo and s_hi):
                items.append(CheckItem("common delay margin (poles)", s_lo and not s_hi,
                                       f"both wheels delayed {n_lo} samples: "
                                       f"{'stable' if s_lo else 'unstable'}, {n_hi}: "
                                       f"{'stable' if s_hi else 'unstable'}"))
            elif cm.delay_crossing is not None:
                # z^-n too large, or unstable only between whole samples: the rotated loop
                phase, omega = cm.delay_crossing
                gap = rotated_pole_gap(ss, phase, omega)
                items.append(CheckItem("common delay margin (poles)",
                                       gap <= 1e-5 + rounding_near_one(ss, abs(omega)),
                                       f"{n_hi} samples exceed {MAX_DELAY_SAMPLES}; both wheels "
                                       f"rotated by {math.degrees(phase):.6g} deg: a pole "
                                       f"{gap:.2g} (relative) from {omega:.6g} rad/s"))
        else:
            order = pade_order_for(cm.delay_frequency_rad_s * hi_s)
            s_lo = is_stable(with_delay(ss, lo_s, order).closed_loop_a(), False)
            s_hi = is_stable(with_delay(ss, hi_s, order).closed_loop_a(), False)
            items.append(CheckItem("common delay margin (poles)", s_lo and not s_hi,
                                   f"both wheels delayed {lo_s:.6g} s: "
                                   f"{'stable' if s_lo else 'unstable'}, {hi_s:.6g} s: "
                                   f"{'stable' if s_hi else 'unstable'} (Pade order {order})"))
    return items


def _worst(views: tuple[MarginSet, MarginSet]) -> MarginSet:
    a, b = views
    pick = a if abs(a.phase_margin_deg) <= abs(b.phase_margin_deg) else b
    gm = a if abs(math.log(a.gain_margin)) <= abs(math.log(b.gain_margin)) else b
    dm = a if a.delay_margin_s <= b.delay_margin_s else b
    mm = a if a.modulus_margin <= b.modulus_margin else b
    return replace(pick, gain_margin=gm.gain_margin, phase_crossover_rad_s=gm.phase_crossover_rad_s,
                   delay_margin_s=dm.delay_margin_s, modulus_margin=mm.modulus_margin,
                   modulus_frequency_rad_s=mm.modulus_frequency_rad_s,
                   stable=a.stable and b.stable, unstable_poles=a.unstable_poles)


def _mimo_check(ss: StateSpaceData, alpha: float, dense: np.ndarray | None = None
                ) -> SelfCheck:
    """Gains inside the multivariable disk, independently per loop, must keep it stable;
    ``dense``: a grid ten times denser than the margin's (default ``frequency_grid(ss,
    1000)``)."""
    from toolbox.analysis.margins import is_stable
    from toolbox.analysis.stability import unstable_of

    items = []
    bad = unstable_of(ss.closed_loop_a(), ss.is_discrete)
    if bad.size:  # not a self-check failure: the stability requirement reports it
        return SelfCheck((CheckItem("closed loop", True, "unstable (poles " + ", ".join(
            f"{p:.6g}" for p in bad) + "): margins not self-checked"),))
    if math.isfinite(alpha) and alpha < 2:
        from toolbox.analysis.selfcheck import disk_probe_gains

        g_lo, g_hi = disk_probe_gains(alpha)  # the one-loop check's gains, per loop
        corners = [(f1, f2) for f1 in (g_lo, g_hi) for f2 in (g_lo, g_hi)]
        ok = True
        for f1, f2 in corners:
            f = np.diag([f1, f2])
            a = ss.a - ss.b @ f @ np.linalg.solve(np.eye(2) + ss.d @ f, ss.c)
            ok = ok and is_stable(a, ss.is_discrete)
        items.append(CheckItem("multivariable disk margin (poles)", ok,
                               f"independent loop gains in [{g_lo:.6g}, "
                               f"{g_hi:.6g}]: {'stable' if ok else 'UNSTABLE'}"))
    # sweep: a denser grid cannot find a larger mu (smaller margin) than the refined peak
    grid = frequency_grid(ss, per_decade=1000) if dense is None else dense
    swept, _ = mimo_disk_margin(ss, grid)
    ok = alpha <= swept * (1 + 1e-9) and swept - alpha <= 1e-3 * swept
    items.append(CheckItem("multivariable disk margin (sweep)", ok,
                           f"analytic {alpha:.6g}, dense sweep {swept:.6g}"))
    return SelfCheck(tuple(items))


# ---- requirements ------------------------------------------------------------------------
def check_design(design: Design, result: SimulationResult | None = None) -> DesignCheck:
    """Analyse every loop and evaluate every requirement of ``design``.

    ``result``: the design's own run (``toolbox.run.run_design``) when the caller has it
    already, so that scenario requirements do not simulate it a second time."""
    loops = analyse_loops(design)
    results: list[RequirementResult] = []
    for name, la in loops.items():
        ms = la.implemented
        n_bad = len(ms.unstable_poles)
        poles = ", ".join(f"{p:.6g}" for p in ms.unstable_poles)
        results.append(RequirementResult(f"{name}.implemented.stable", float(n_bad), 0.0,
                                         n_bad == 0, "unstable poles", "max",
                                         f"unstable poles {poles}" if n_bad else ""))
        fails = la.selfcheck_failures()
        results.append(RequirementResult(f"{name}.selfcheck", float(len(fails)), 0.0,
                                         not fails, "disagreements", "max", "; ".join(fails)))
    req: Requirements | None = design.requirements
    if req is not None:
        for lr in req.loops:
            la = loops[lr.loop]
            bases = ("continuous", "implemented") if lr.basis == "both" else (lr.basis,)
            for basis in bases:
                ms = la.margin_set(basis)
                cm = la.common_set(basis)
                for key, unit in (MARGIN_UNITS | COMMON_UNITS).items():
                    limit = getattr(lr, key)
                    if limit is None or (key.endswith("delay_margin_samples")
                                         and basis != "implemented"):
                        continue
                    if key in COMMON_UNITS:  # the loader admits them on ``wheels`` only
                        value = _margin_value(cm, key.removeprefix("common_"))
                    else:
                        value = _margin_value(ms, key)
                    # an unstable closed loop has no margins: the requirement fails
                    passed = ms.stable and value >= limit
                    detail = "" if ms.stable else "closed loop unstable"
                    results.append(RequirementResult(f"{lr.loop}.{basis}.{key}", value, limit,
                                                     passed, unit, "min", detail,
                                                     unstable=not ms.stable))
            results.extend(_pole_results(design, lr, bases))
        if req.scenario is not None:
            scenario, result = _scenario_results(design, result)
            results.extend(scenario)
    warnings = run_warnings(design, result)
    if getattr(design, "robust", None) is not None:  # [requirements.robust]: a sweep
        from toolbox.robust.gate import robust_results

        results.extend(robust_results(design))
    return DesignCheck(design.name, str(design.path), loops, results, warnings)


def run_warnings(design: Design, result: SimulationResult | None) -> tuple[str, ...]:
    """One line when the design's run breaks a limit it declares by more than
    ``WARN_EXCESS_PCT`` or its command chatter figure exceeds ``compare.CHATTER_LIMIT``, for
    what no requirement of the design asks about; () otherwise. A design that declares
    limits is run for it when ``result`` is None (one without limits or scenario
    requirements is not simulated by ``check``)."""
    from toolbox.analysis.limit_excess import WARN_EXCESS_PCT, declared_limits, worst_excess
    from toolbox.compare import CHATTER_LIMIT, run_smoothness

    scen = design.requirements.scenario if design.requirements is not None else None
    ask_limits = scen is None or scen.limit_excess_max_pct is None
    ask_chatter = scen is None or scen.chatter_max_per_s is None
    limits = declared_limits(design) if ask_limits else ()
    if result is None:
        if not limits:
            return ()
        from toolbox.run import run_design

        result = run_design(design)
    parts = []
    if limits:
        worst = worst_excess(design, result)
        if worst is not None and worst.pct > WARN_EXCESS_PCT:
            parts.append(f"breaks a declared limit by more than {WARN_EXCESS_PCT:g} %: "
                         f"{worst.describe()} (requirements.scenario.limit_excess_max_pct "
                         "makes it a requirement)")
    if ask_chatter:
        chatter = run_smoothness(design, result)["chatter_per_s"]
        if math.isfinite(chatter) and chatter > CHATTER_LIMIT:
            parts.append(f"its commands chatter: {chatter:.3g} reversals/s > "
                         f"{CHATTER_LIMIT:g} (docs/mpc.md; requirements.scenario."
                         "chatter_max_per_s makes it a requirement)")
    if not parts:
        return ()
    return (f"{design.path}: the {design.controller_label} run " + "; ".join(parts),)


def pole_damping(poles: np.ndarray, dt: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(zeta, omega_n [rad/s]) of each closed-loop pole; discrete poles through s = ln(z) / dt.

    A pole at s = 0 (or z = 1) has zeta = 0 and omega_n = 0; a discrete pole at z = 0 (a pure
    delay, infinitely fast) has zeta = 1 and omega_n = inf.
    """
    poles = np.asarray(poles, dtype=complex)
    if dt > 0:
        with np.errstate(divide="ignore", invalid="ignore"):  # ln(0): masked just below
            s = np.where(poles == 0, -np.inf, np.log(poles + 0j) / dt)
    else:
        s = poles
    wn = np.abs(s)
    with np.errstate(invalid="ignore", divide="ignore"):
        zeta = np.where(wn == 0, 0.0, np.where(np.isinf(wn), 1.0, -s.real / wn))
    return zeta, wn


def _pole_results(design: Design, lr, bases) -> list[RequirementResult]:
    """Damping and natural frequency of every closed-loop pole against the goal region."""
    if lr.damping_min is None and lr.natural_frequency_min_rad_s is None:
        return []
    from toolbox.analysis.loops import design_loops

    loop = design_loops(design)[lr.loop]
    out = []
    for basis in bases:
        ss = loop.continuous_ss if basis == "continuous" else loop.implemented_ss
        zeta, wn = pole_damping(ss.closed_loop_poles(), ss.dt if ss.is_discrete else 0.0)
        worst_zeta, slowest = int(np.argmin(zeta)), int(np.argmin(wn))
        poles = ss.closed_loop_poles()
        if lr.damping_min is not None:
            value = float(zeta[worst_zeta])
            out.append(RequirementResult(
                f"{lr.loop}.{basis}.damping_min", value, lr.damping_min,
                value >= lr.damping_min, "1", "min", f"least damped pole {poles[worst_zeta]:.6g}"))
        if lr.natural_frequency_min_rad_s is not None:
            value = float(wn[slowest])
            out.append(RequirementResult(
                f"{lr.loop}.{basis}.natural_frequency_min_rad_s", value,
                lr.natural_frequency_min_rad_s, value >= lr.natural_frequency_min_rad_s,
                "rad/s", "min", f"slowest pole {poles[slowest]:.6g}"))
    return out


def _margin_value(ms: MarginSet | CommonMargins, key: str) -> float:
    if key == "delay_margin_samples":
        return float(ms.delay_margin_samples)
    if key == "gain_margin_db":
        return ms.gain_margin_db
    return float(getattr(ms, key))


def _scenario_results(design: Design, result: SimulationResult | None
                      ) -> tuple[list[RequirementResult], SimulationResult]:
    """The scenario requirements' rows, and the run they were judged on."""
    from toolbox.run import run_design

    req = design.requirements.scenario
    ref = design.reference
    speed = isinstance(ref, (WheelSpeedReference, BodySpeedReference, CarSpeedReference))
    where = str(design.path)
    kind = {WheelSpeedReference: "wheel_speed", BodySpeedReference: "body_speed",
            CarSpeedReference: "speed"}.get(type(ref), "position")
    for key in ("max_overshoot_pct", "settling_time_s", "steady_state_error"):
        if getattr(req, key) is not None and not speed:
            raise DesignError(where, f"requirements.scenario.{key}",
                              f"applies to speed scenarios ({', '.join(SPEED_SCENARIOS)}), not "
                              "to a position scenario")
    if req.final_position_error_m is not None and speed:
        raise DesignError(where, "requirements.scenario.final_position_error_m",
                          f"applies to position scenarios, not to scenario.kind = {kind!r}")
    if result is None:
        result = run_design(design)
    ok_run = result.status.ok
    note = "" if ok_run else result.status.message
    out: list[RequirementResult] = []

    def add(key: str, value: float, limit: float, unit: str) -> None:
        passed = ok_run and math.isfinite(value) and value <= limit
        out.append(RequirementResult(f"scenario.{key}", value, limit, passed, unit, "max", note))

    if speed:
        metrics = step_metrics(result, design, req.settling_band_pct)
        if req.max_overshoot_pct is not None:
            add("max_overshoot_pct", metrics["overshoot_pct"], req.max_overshoot_pct, "%")
        if req.settling_time_s is not None:
            add("settling_time_s", metrics["settling_time_s"], req.settling_time_s, "s")
        if req.steady_state_error is not None:
            add("steady_state_error", metrics["steady_state_error"], req.steady_state_error,
                metrics["unit"])
    if req.final_position_error_m is not None:
        tx, ty = _final_target(ref)
        err = math.hypot(result.final("x") - tx, result.final("y") - ty)
        add("final_position_error_m", err, req.final_position_error_m, "m")
    if req.odometry_error_m is not None:
        err = math.hypot(result.final("x") - result.final("x_odo"),
                         result.final("y") - result.final("y_odo"))
        add("odometry_error_m", err, req.odometry_error_m, "m")
    if req.chatter_max_per_s is not None or req.converged_min_pct is not None:
        from toolbox.compare import run_smoothness  # issue 11: chatter and convergence

        smooth = run_smoothness(design, result)
        if req.chatter_max_per_s is not None:
            add("chatter_max_per_s", smooth["chatter_per_s"], req.chatter_max_per_s, "1/s")
        if req.converged_min_pct is not None:
            value, limit = smooth["converged_pct"], req.converged_min_pct
            out.append(RequirementResult("scenario.converged_min_pct", value, limit,
                                         ok_run and value >= limit, "%", "min", note))
    if req.limit_excess_max_pct is not None:
        out.append(_limit_excess_result(design, result, req.limit_excess_max_pct, note))
    return out, result


def _limit_excess_result(design: Design, result: SimulationResult, limit: float, note: str
                         ) -> RequirementResult:
    """``scenario.limit_excess_max_pct``: the worst excess in % of its limit; the detail
    and ``info`` name the limit, the signal and its unit (``analysis/limit_excess.py``)."""
    from toolbox.analysis.limit_excess import worst_excess

    worst = worst_excess(design, result)
    if worst is None:  # a run without a step: nothing to judge
        return RequirementResult("scenario.limit_excess_max_pct", math.nan, limit, False, "%",
                                 "max", note or "the run has no step to judge")
    detail = worst.describe() + (f"; {note}" if note else "")
    passed = result.status.ok and math.isfinite(worst.pct) and worst.pct <= limit
    return RequirementResult("scenario.limit_excess_max_pct", worst.pct, limit, passed,
                             "%", "max", detail, info={"worst_limit": worst.to_json()})


def speed_channels(design: Design) -> list[tuple[str, str]]:
    """(signal, reference) pairs of a speed scenario, in the simulation result's names."""
    ref = design.reference
    if isinstance(ref, WheelSpeedReference):
        return [("v_left_true", "v_left_ref"), ("v_right_true", "v_right_ref")]
    if isinstance(ref, BodySpeedReference):
        return [("v", "v_ref"), ("omega", "omega_ref")]
    return [("v", "v_ref")]


def step_metrics(result, design: Design, band_pct: float = 2.0) -> dict:
    """Overshoot [%], settling time [s] into +-band_pct of the final reference, final error."""
    t = result.t
    overshoot, settling, sse = 0.0, 0.0, 0.0
    for sig, refname in speed_channels(design):
        y, r = result[sig], result[refname]
        target = float(r[-1])
        sse = max(sse, abs(float(y[-1]) - target))
        if target == 0:
            continue
        sign = math.copysign(1.0, target)
        overshoot = max(overshoot, 100 * max(0.0, (np.nanmax(sign * y) - abs(target))
                                             / abs(target)))
        outside = np.flatnonzero(np.abs(y - target) > band_pct / 100 * abs(target))
        if outside.size and outside[-1] == len(y) - 1:
            settling = math.inf
        elif outside.size:
            settling = max(settling, float(t[outside[-1] + 1]))
    unit = "m/s" if not isinstance(design.reference, BodySpeedReference) else "m/s or rad/s"
    return {"overshoot_pct": overshoot, "settling_time_s": settling, "steady_state_error": sse,
            "unit": unit}


def _final_target(ref) -> tuple[float, float]:
    if isinstance(ref, (PointReference, LineReference)):
        return ref.target
    if isinstance(ref, PathReference):
        return ref.points[-1]
    raise DesignError("", "scenario", "has no final target")


def common_summary(cm: CommonMargins) -> str:
    """One line of the common margins (both wheels perturbed together)."""
    gm = "inf" if math.isinf(cm.gain_margin) else f"{cm.gain_margin_db:.3g} dB"
    pm = "none" if math.isinf(cm.phase_margin_deg) else f"{cm.phase_margin_deg:.3g} deg"
    dm = "inf" if math.isinf(cm.delay_margin_s) else f"{cm.delay_margin_s:.3g} s"
    if cm.dt > 0 and math.isfinite(cm.delay_margin_s):
        dm += f" ({cm.delay_margin_samples:.3g} samples)"
    return f"common (both wheels together): GM {gm}, PM {pm}, delay {dm}"


def _no_margins(doc: dict) -> dict:
    """A margins JSON of an unstable closed loop: every value None, none infinite (the
    loop's ``stable`` says why)."""
    return {**{k: None for k in doc}, "infinite": []}


def _finite_or_none(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def _fmt(x: float, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:.{digits}g}"


def format_pair(value: float, limit: float) -> tuple[str, str]:
    """Value and limit with enough digits that they read differently when they differ
    (19.9994 against 20 must not print as 20 >= 20)."""
    for digits in range(4, 13):
        a, b = _fmt(value, digits), _fmt(limit, digits)
        if a != b or value == limit:
            return a, b
    return _fmt(value, 17), _fmt(limit, 17)

