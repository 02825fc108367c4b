"""``[requirements.robust]`` as requirements of ``toolbox check``, and the report's content.

``robust_results(design)`` sweeps the design with its own seed and sample count (so the
verdict is reproducible: the same numbers on every machine and executor) and returns one
``RequirementResult`` per minimum yield: ``robust.<requirement>.yield`` and the overall
``robust.yield``, value = the yield, limit = min_yield.
"""

from __future__ import annotations

from toolbox.analysis.check import RequirementResult
from toolbox.robust.sweep import SweepResult, sweep_design, with_search

_MEMO: dict[tuple, SweepResult] = {}


def design_sweep(design, search_iterations: int = 0) -> SweepResult:
    """The design's own sweep (file seed and samples), memoised on its text in this process:
    ``check`` and ``report`` of one design share its samples; a search asked for later runs
    from them (``with_search``) without evaluating the samples again."""
    key = (str(design.path), design.source, search_iterations)
    if key not in _MEMO:
        if len(_MEMO) > 16:
            _MEMO.pop(next(iter(_MEMO)))
        plain = _MEMO.get((str(design.path), design.source, 0))
        if plain is not None and search_iterations > 0:
            _MEMO[key] = with_search(design, plain, search_iterations)
        else:
            _MEMO[key] = sweep_design(design, search_iterations=search_iterations)
    return _MEMO[key]


def robust_results(design) -> list[RequirementResult]:
    """One requirement result per minimum yield of ``[requirements.robust]``."""
    sw = design_sweep(design)
    out = []
    for r in sw.requirements:
        if r.min_yield is None:
            continue
        worst = f"{r.worst:.6g} {r.requirement.unit}" if r.worst_valid else r.invalid_word
        detail = (f"{r.passed} of {r.samples} samples meet {r.name}; worst {worst} "
                  f"at sample #{r.worst_index} (seed {sw.seed})")
        out.append(RequirementResult(f"robust.{r.name}.yield", r.fraction, r.min_yield,
                                     r.fraction >= r.min_yield, "1", "min", detail))
    if sw.min_yield is not None:
        detail = (f"{sw.all_passed} of {sw.samples} samples meet every requirement "
                  f"(seed {sw.seed})")
        out.append(RequirementResult("robust.yield", sw.overall_yield, sw.min_yield,
                                     sw.overall_yield >= sw.min_yield, "1", "min", detail))
    return out
