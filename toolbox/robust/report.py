"""The content of a report's robustness section (the report formats it): the yield table,
the worst sample's parameters per requirement, the sensitivity ranking, and the figures."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from toolbox.design.schema import Design
    from toolbox.robust.sweep import SweepResult

SEARCH_ITERATIONS = 6  # rounds of the worst-case search on a report page


@dataclass(frozen=True)
class RobustnessContent:
    """Tables as (headers, rows) of plain values, figures by name, and one summary line."""

    summary: str
    yields: tuple[tuple[str, ...], list[list[Any]]]
    worst: tuple[tuple[str, ...], list[list[Any]]]
    sensitivity: tuple[tuple[str, ...], list[list[Any]]]
    figures: dict[str, Any] = field(default_factory=dict)


def report_sweep(design: Design, plain: SweepResult | None = None) -> SweepResult:
    """The sweep a report shows: the design's own (its seed and sample count) with the
    worst-case search of ``SEARCH_ITERATIONS`` rounds; ``plain``: that sweep without the
    search, when the caller has it (the check's), whose samples are then not evaluated
    again."""
    from toolbox.robust.sweep import sweep_design, with_search

    if plain is not None:
        return with_search(design, plain, SEARCH_ITERATIONS)
    return sweep_design(design, search_iterations=SEARCH_ITERATIONS)


def robustness_content(sw: SweepResult) -> RobustnessContent:
    """Lay out what a reader needs of a sweep (``report_sweep``): which requirements hold for
    how many robots, which robot fails first, and which parameter drives each metric."""
    from toolbox.robust.tables import FOOTNOTE_STAR, FOOTNOTE_WORDS, left_out

    yields = []
    words = False
    for r in sw.requirements:
        rel = ">=" if r.requirement.sense == "min" else "<="
        q = dict(r.quantiles)
        # a divergence is a word, not the inf that stands in for it; quantiles are over the
        # finite values, the samples they leave out counted beside them
        worst: Any = r.worst if r.worst_valid else r.invalid_word
        found: Any = None
        if r.worst_found is not None:
            found = r.worst_found.value if r.worst_found.valid else r.invalid_word
            words = words or not r.worst_found.valid
        words = words or not r.worst_valid
        yields.append([r.name, f"{rel} {r.requirement.limit:g} {r.requirement.unit}",
                       r.fraction, r.standard_error, worst, f"#{r.worst_index}", q["q05"],
                       q["q50"], q["q95"], left_out(r) or "none", found,
                       "" if r.min_yield is None else f">= {r.min_yield:g}: "
                       + ("holds" if r.yield_ok else "FAILS")])
    worst = [[r.name, f"#{r.worst_index}", *(v for _, v in r.worst_params)]
             for r in sw.requirements]
    sens = [[r.name, *(f"{k}: S1 {s1:.2f}, rho {rho:+.2f}" for k, s1, rho in r.sensitivity)]
            for r in sw.requirements]
    summary = (f"{sw.samples} sampled robots (seed {sw.seed}) over {', '.join(sw.keys)}: "
               f"overall yield {sw.overall_yield:.4f} ({sw.all_passed} meet every "
               "requirement)")
    if sw.min_yield is not None:
        summary += f", required >= {sw.min_yield:g}: {'holds' if sw.overall_ok else 'FAILS'}"
    summary += ". " + FOOTNOTE_STAR[2].upper() + FOOTNOTE_STAR[3:] + "."
    if words:
        summary += " " + FOOTNOTE_WORDS[0].upper() + FOOTNOTE_WORDS[1:] + "."
    n_sens = max((len(r.sensitivity) for r in sw.requirements), default=0)
    return RobustnessContent(
        summary,
        (("requirement", "limit", "yield", "+-", "worst", "sample", "q05", "q50", "q95",
          "non-finite (left out of the quantiles)", "worst found*", "min yield"), yields),
        (("requirement", "sample", *sw.keys), worst),
        (("requirement", *(f"#{i + 1}" for i in range(n_sens))), sens),
        sw.figures(),
    )
