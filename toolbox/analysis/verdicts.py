"""Requirement verdicts: every row of ``toolbox check`` as a ``RequirementResult``.

From analyses already made, never running anything itself: the loops' stability and
self-check rows and the margin and pole-region requirements (``loop_results``), the scenario
requirements of a run (``scenario_results``), and the warnings of a run that no requirement
asked about (``run_warnings``). The orchestration (what to run, when) is
``toolbox.workflows.check``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from toolbox.analysis.limit_excess import WARN_EXCESS_PCT, worst_excess
from toolbox.analysis.loop_analysis import COMMON_UNITS, MARGIN_UNITS, LoopAnalysis
from toolbox.analysis.margins import MarginSet
from toolbox.analysis.oscillation import OSCILLATION_LIMIT
from toolbox.analysis.perturbed import CommonMargins
from toolbox.analysis.run_metrics import (
    CHATTER_LIMIT,
    OSCILLATION_UNITS,
    run_oscillation,
    run_smoothness,
    worst_oscillation,
)
from toolbox.analysis.stability import pole_damping
from toolbox.analysis.step_metrics import step_metrics
from toolbox.design.bindings import declared_limits
from toolbox.design.requirements import SPEED_SCENARIOS
from toolbox.errors import DesignError
from toolbox.formatting import finite_or_none, format_pair
from toolbox.sim.references import (
    BodySpeedReference,
    CarSpeedReference,
    LineReference,
    PathReference,
    PointReference,
    WheelSpeedReference,
)

if TYPE_CHECKING:
    from toolbox.analysis.loops import Loop
    from toolbox.design.requirements import LoopRequirement
    from toolbox.design.schema import Design
    from toolbox.sim.results import SimulationResult

SPEED_REFERENCES = (WheelSpeedReference, BodySpeedReference, CarSpeedReference)
POSITION_REFERENCES = (PointReference, LineReference, PathReference)  # with a final target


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
        value = None if self.unstable else finite_or_none(self.value)
        return {"name": self.name, "value": value, "limit": self.limit,
                "passed": bool(self.passed),
                "unit": self.unit, "sense": self.sense,
                "value_infinite": (value is None and not math.isnan(self.value)
                                   and not self.unstable),
                "unstable": bool(self.unstable), "detail": self.detail,
                **({"info": self.info} if self.info else {})}


def loop_results(design: Design, loops: dict[str, Loop], analyses: dict[str, LoopAnalysis]
                 ) -> list[RequirementResult]:
    """Every loop's stability and self-check rows, then the margin and pole-region
    requirements of ``[requirements.loops]``, from the design's ``loops`` and their
    ``analyses``."""
    results: list[RequirementResult] = []
    for name, la in analyses.items():
        ms = la.implemented
        n_bad = len(ms.unstable_poles)
        poles = ", ".join(f"{p:.6g}" for p in ms.unstable_poles)
        results.append(RequirementResult(f"{name}.implemented.stable", float(n_bad), 0.0,
                                         n_bad == 0, "unstable poles", "max",
                                         f"unstable poles {poles}" if n_bad else ""))
        fails = la.selfcheck_failures()
        results.append(RequirementResult(f"{name}.selfcheck", float(len(fails)), 0.0,
                                         not fails, "disagreements", "max", "; ".join(fails)))
    req = design.requirements
    if req is None:
        return results
    for lr in req.loops:
        la = analyses[lr.loop]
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
        results.extend(_pole_results(loops[lr.loop], lr, bases))
    return results


def _pole_results(loop: Loop, lr: LoopRequirement, bases: tuple[str, ...]
                  ) -> list[RequirementResult]:
    """Damping and natural frequency of every closed-loop pole against the goal region."""
    if lr.damping_min is None and lr.natural_frequency_min_rad_s is None:
        return []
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


def validate_scenario(design: Design) -> None:
    """``DesignError`` where a scenario requirement does not apply to the design's scenario
    (before anything is run)."""
    req = design.requirements.scenario
    ref = design.reference
    speed = isinstance(ref, SPEED_REFERENCES)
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


def scenario_results(design: Design, result: SimulationResult) -> list[RequirementResult]:
    """The rows of ``[requirements.scenario]``, judged on the design's own run ``result``
    (``validate_scenario`` first)."""
    req = design.requirements.scenario
    ref = design.reference
    speed = isinstance(ref, SPEED_REFERENCES)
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
        tx, ty = final_target(ref)
        err = math.hypot(result.final("x") - tx, result.final("y") - ty)
        add("final_position_error_m", err, req.final_position_error_m, "m")
    if req.odometry_error_m is not None:
        err = math.hypot(result.final("x") - result.final("x_odo"),
                         result.final("y") - result.final("y_odo"))
        add("odometry_error_m", err, req.odometry_error_m, "m")
    if req.chatter_max_per_s is not None or req.converged_min_pct is not None:
        smooth = run_smoothness(design, result)
        if req.chatter_max_per_s is not None:
            add("chatter_max_per_s", smooth["chatter_per_s"], req.chatter_max_per_s, "1/s")
        if req.converged_min_pct is not None:
            value, limit = smooth["converged_pct"], req.converged_min_pct
            out.append(RequirementResult("scenario.converged_min_pct", value, limit,
                                         ok_run and value >= limit, "%", "min", note))
    if req.limit_excess_max_pct is not None:
        out.append(_limit_excess_result(design, result, req.limit_excess_max_pct, note))
    if req.max_oscillation_per_s is not None:
        out.append(_oscillation_result(design, result, req.max_oscillation_per_s, note))
    return out


def _oscillation_result(design: Design, result: SimulationResult, limit: float, note: str
                        ) -> RequirementResult:
    """``scenario.max_oscillation_per_s``: the worst signal's swings per second; the detail and
    ``info`` name the signal, its reversals, largest swing against its range, lock to lock."""
    osc = run_oscillation(design, result)
    worst = worst_oscillation(osc)
    if worst is None or result.t.size < 2:  # a run without a step: nothing to judge
        return RequirementResult("scenario.max_oscillation_per_s", math.nan, limit, False,
                                 "1/s", "max", note or "the run has no step to judge")
    name, o = worst
    detail = o.describe(name, OSCILLATION_UNITS.get(name, "")) + (f"; {note}" if note else "")
    passed = result.status.ok and math.isfinite(o.rate_per_s) and o.rate_per_s <= limit
    info = {"worst_signal": name, **o.to_json(),
            "signals": {k: v.to_json() for k, v in osc.items()}}
    return RequirementResult("scenario.max_oscillation_per_s", o.rate_per_s, limit, passed,
                             "1/s", "max", detail, info=info)


def _limit_excess_result(design: Design, result: SimulationResult, limit: float, note: str
                         ) -> RequirementResult:
    """``scenario.limit_excess_max_pct``: the worst excess in % of its limit; the detail
    and ``info`` name the limit, the signal and its unit (``analysis/limit_excess.py``)."""
    worst = worst_excess(design, result)
    if worst is None:  # a run without a step: nothing to judge
        return RequirementResult("scenario.limit_excess_max_pct", math.nan, limit, False, "%",
                                 "max", note or "the run has no step to judge")
    detail = worst.describe() + (f"; {note}" if note else "")
    passed = result.status.ok and math.isfinite(worst.pct) and worst.pct <= limit
    return RequirementResult("scenario.limit_excess_max_pct", worst.pct, limit, passed,
                             "%", "max", detail, info={"worst_limit": worst.to_json()})


def final_target(ref: PointReference | LineReference | PathReference) -> tuple[float, float]:
    if isinstance(ref, (PointReference, LineReference)):
        return ref.target
    if isinstance(ref, PathReference):
        return ref.points[-1]
    raise DesignError("", "scenario", "has no final target")


def warnings_need_run(design: Design) -> bool:
    """Whether ``run_warnings`` has anything to judge without a scenario requirement asking
    for a run: a limit the design declares, or an outer loop (a position scenario) whose
    oscillation no requirement asks about."""
    scen = design.requirements.scenario if design.requirements is not None else None
    ask_limits = scen is None or scen.limit_excess_max_pct is None
    ask_osc = scen is None or scen.max_oscillation_per_s is None
    outer = isinstance(design.reference, POSITION_REFERENCES)
    return (ask_limits and bool(declared_limits(design))) or (ask_osc and outer)


def run_warnings(design: Design, result: SimulationResult | None) -> tuple[str, ...]:
    """One line when the design's run breaks a limit it declares by more than
    ``WARN_EXCESS_PCT``, its command chatter figure exceeds ``CHATTER_LIMIT`` or its steering /
    yaw rate / omega command oscillates above ``OSCILLATION_LIMIT``, for what no requirement of
    the design asks about; () otherwise, and () without a run."""
    if result is None:
        return ()
    scen = design.requirements.scenario if design.requirements is not None else None
    ask_limits = scen is None or scen.limit_excess_max_pct is None
    ask_chatter = scen is None or scen.chatter_max_per_s is None
    ask_osc = scen is None or scen.max_oscillation_per_s is None
    limits = declared_limits(design) if ask_limits else ()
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
            parts.append(f"chatters: {chatter:.3g} command reversals/s > "
                         f"{CHATTER_LIMIT:g} (docs/mpc.md; requirements.scenario."
                         "chatter_max_per_s makes it a requirement)")
    if ask_osc:
        worst = worst_oscillation(run_oscillation(design, result))
        if worst is not None and worst[1].rate_per_s > OSCILLATION_LIMIT:
            name, o = worst
            parts.append(f"oscillates (more than {OSCILLATION_LIMIT:g} swing/s): "
                         f"{o.describe(name, OSCILLATION_UNITS.get(name, ''))} "
                         "(requirements.scenario.max_oscillation_per_s makes it a requirement)")
    if not parts:
        return ()
    return (f"{design.path}: the {design.controller_label} run " + "; ".join(parts),)
