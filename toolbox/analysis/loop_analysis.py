"""The margins of a design's loops, with their self-checks: ``analyse_loops(design)``.

Every loop gets its gain, phase, delay, modulus and disk margins, continuous and as
implemented, each self-checked against closed-loop poles; the 2x2 wheel loop also its
multivariable disk margin and its common margins (both wheels perturbed together).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from toolbox.analysis.loops import Loop, design_loops
from toolbox.analysis.margins import (
    MarginSet,
    characteristic_frequencies,
    frequency_grid,
    margins,
    mimo_disk_margin,
)
from toolbox.analysis.mimo_selfcheck import common_check, mimo_check
from toolbox.analysis.perturbed import CommonMargins, common_margins
from toolbox.analysis.selfcheck import SelfCheck, self_check
from toolbox.formatting import finite_or_none

if TYPE_CHECKING:
    from toolbox.design.schema import Design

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
                "continuous": finite_or_none(self.loop_at_a_time_disk_margin[0])
                if self.continuous.stable else None,
                "implemented": finite_or_none(self.loop_at_a_time_disk_margin[1])
                if self.implemented.stable else None,
            }
        if self.common is not None:  # an unstable closed loop has no margins: None
            out["common"] = {}
            for basis in ("continuous", "implemented"):
                doc = self.common_set(basis).as_dict()
                out["common"][basis] = doc if self.margin_set(basis).stable else \
                    _no_margins(doc)
        return out


def analyse_loops(design: Design, loops: dict[str, Loop] | None = None
                  ) -> dict[str, LoopAnalysis]:
    """Margins and self-checks of every loop of ``design``; ``loops``: its ``design_loops``
    when the caller has them. A cache, keyed by the numbers that define the loops
    (``analysis_key``): designs that share their inner loops (``toolbox check designs/``
    groups them into one worker) share one analysis."""
    return dict(_ANALYSED(analysis_key(design),
                          lambda: _analyse(design_loops(design) if loops is None else loops)))


def analysis_key(design: Design) -> tuple:
    """The numbers that define ``design``'s loops: designs with equal keys share an analysis."""
    sim = design.simulation
    gains = design.speed_pid if design.kind == "ackermann" else design.wheel_pid
    return (design.robot, gains, sim.dt, sim.integrator, sim.substeps,
            design.encoder if design.kind == "diffdrive" else "", design.delay_steps)


class _Cache:
    """A cache of analyses keyed by content (the loop-defining numbers, ``analysis_key``);
    the results are frozen dataclasses, so sharing them is safe. Bounded to ``size`` entries,
    the oldest dropped first."""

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
        mimo = mimo_check(ss, alpha, frequency_grid(ss, 1000, frequencies=corners))
        checks.append(SelfCheck((*mimo.items, *common_check(ss, cm))))
    lat = (min(left.continuous.disk_margin, right.continuous.disk_margin),
           min(left.implemented.disk_margin, right.implemented.disk_margin))
    return LoopAnalysis(loop.name, loop.description, sets[0], sets[1], checks[0], checks[1], lat,
                        (commons[0], commons[1]))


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


def margin_summary(m) -> str:
    """One line of margins: GM, PM, delay, modulus, disk (infinite as inf)."""
    if not m.stable:
        # six digits: a pole at -1.00009 must not read "-1+0j", on the boundary
        return "UNSTABLE, poles " + ", ".join(f"{p:.6g}" for p in m.unstable_poles)
    gm = "inf" if math.isinf(m.gain_margin) else \
        f"{m.gain_margin_db:.3g} dB @ {m.phase_crossover_rad_s:.4g} rad/s"
    pm = "none" if math.isinf(m.phase_margin_deg) else \
        f"{m.phase_margin_deg:.3g} deg @ {m.gain_crossover_rad_s:.4g} rad/s"
    dm = f"{m.delay_margin_s:.3g} s"
    if m.discrete and math.isfinite(m.delay_margin_s):
        dm += f" ({m.delay_margin_samples:.3g} samples)"
    return f"GM {gm}, PM {pm}, delay {dm}, modulus {m.modulus_margin:.3g}, " \
           f"disk {m.disk_margin:.3g}"
