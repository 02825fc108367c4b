"""``[requirements.robust]`` as requirements of ``toolbox check``.

``robust_results(sweep)`` turns the design's own sweep (file seed and sample count, so the
verdict is reproducible: the same numbers on every machine and executor) into one
``RequirementResult`` per minimum yield: ``robust.<requirement>.yield`` and the overall
``robust.yield``, value = the yield, limit = min_yield. The sweep is made by the caller
(``workflows.check``) and kept on the check, so the report shows the same samples.
"""

from __future__ import annotations

from toolbox.analysis.verdicts import RequirementResult
from toolbox.robust.sweep import SweepResult


def robust_results(sw: SweepResult) -> list[RequirementResult]:
    """One requirement result per minimum yield of ``[requirements.robust]``."""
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
