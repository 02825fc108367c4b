"""A sweep as text (the table ``toolbox sweep`` prints) and as JSON (``--json``)."""

from __future__ import annotations

import math

import numpy as np

from toolbox.formatting import finite_or_none, format_pair, number_text
from toolbox.robust.worstcase import SEARCH_STARTS

FOOTNOTE_STAR = ("* worst found: the worst value a local (compass) search reached from the "
                 f"(up to {SEARCH_STARTS}) worst samples, inside the uncertainty box (uniform: "
                 "[low, high]; normal: mean +- 3 std); the design really reaches it, so it "
                 "is a lower bound on the true worst case (for a minimum margin: an upper "
                 "bound on the smallest), not a guarantee")
FOOTNOTE_WORDS = ("diverged: the sample's run stopped (a state beyond the divergence limit or "
                  "not finite), so its metric has no value; unstable: its closed loop is "
                  "unstable, so it has no margins; both fail the requirement")


def worst_text(value: float, valid: bool, word: str) -> str:
    """A worst value as the table prints it: ``diverged`` / ``unstable`` (``word``) for an
    invalid sample, never the ``inf`` that stands in for it."""
    return number_text(value) if valid else word


def worst_reason(value: float, valid: bool, word: str) -> str | None:
    """Why a worst value is null in JSON: ``word`` (diverged / unstable), ``infinite``,
    ``no value``; None when it is a number."""
    if not valid:
        return word
    if value is None or math.isnan(value):
        return "no value"
    return None if math.isfinite(value) else ("infinite" if value > 0 else "-infinite")


def left_out(r) -> str:
    """The samples the quantiles leave out, e.g. ``12 of 500 left out: 10 diverged, 2
    infinite`` ('' when none)."""
    parts = []
    if r.invalid_count:
        parts.append(f"{r.invalid_count} {r.invalid_word}")
    if r.infinite_count:
        parts.append(f"{r.infinite_count} infinite")
    if not parts:
        return ""
    n_out = r.invalid_count + r.infinite_count
    return (f"quantiles over the {r.finite_count} finite values; {n_out} of {r.samples} "
            f"left out: {', '.join(parts)}")


def sweep_table(sw) -> str:
    """Per requirement: limit, yield (+- its binomial standard error), worst value and the
    sample that gave it, quantiles over the finite values and how many samples they leave
    out, worst found by the search, the leading sensitivities; then the overall yield and
    the verdict on ``[requirements.robust]``."""
    lines = [f"{sw.name} ({sw.path}): {sw.samples} samples, seed {sw.seed}, "
             f"uncertain: {', '.join(sw.keys)}"]
    width = max([28] + [len(r.name) for r in sw.requirements])
    head = (f"  {'requirement':{width}s} {'limit':>12s} {'yield':>7s} {'+-':>6s} "
            f"{'worst':>10s} {'sample':>7s} {'q05':>9s} {'q50':>9s} {'q95':>9s} "
            f"{'non-finite':>10s} {'worst found*':>12s}")
    lines.append(head)
    words = False
    for r in sw.requirements:
        rel = ">=" if r.requirement.sense == "min" else "<="
        q = dict(r.quantiles)
        worst, limit = format_pair(r.worst, r.requirement.limit)
        if not r.worst_valid:
            worst, words = r.invalid_word, True
        found = "-"
        if r.worst_found is not None:
            found = worst_text(r.worst_found.value, r.worst_found.valid, r.invalid_word)
            words = words or not r.worst_found.valid
        n_out = r.invalid_count + r.infinite_count
        lines.append(f"  {r.name:{width}s} {rel}{limit:>10s} {r.fraction:7.4f} "
                     f"{r.standard_error:6.4f} {worst:>10s} {'#' + str(r.worst_index):>7s} "
                     f"{number_text(q['q05']):>9s} {number_text(q['q50']):>9s} "
                     f"{number_text(q['q95']):>9s} "
                     f"{n_out:>10d} {found:>12s}")
        top = ", ".join(f"{k} S1 {s1:.2f} rho {rho:+.2f}" for k, s1, rho in r.sensitivity[:3])
        total = sum(s1 for _, s1, _ in r.sensitivity)
        lines.append(f"  {'':{width}s}   unit {r.requirement.unit}; sensitivity: {top}")
        if n_out:
            lines.append(f"  {'':{width}s}   {left_out(r)}")
        finite = r.values[r.valid & np.isfinite(r.values.astype(float))]
        if 0 < total < 0.5 and finite.size and np.ptp(finite) > 0:
            lines.append(f"  {'':{width}s}   (first-order indices sum to {total:.2f}: most of "
                         "the spread comes from parameters acting together)")
        if r.min_yield is not None:
            verdict = "holds" if r.yield_ok else "FAILS"
            lines.append(f"  {'':{width}s}   yield required >= {r.min_yield:g}: {verdict}")
    lines.append("  non-finite: samples left out of the quantiles (diverged, unstable or "
                 "infinite)")
    if words:
        lines.append("  " + FOOTNOTE_WORDS)
    if any(r.worst_found is not None for r in sw.requirements):
        lines.append("  " + FOOTNOTE_STAR)
    if sw.search is not None:
        lines.append("  " + sw.search.describe())
    text = (f"overall yield {sw.overall_yield:.4f} ({sw.all_passed} of {sw.samples} samples "
            "meet every requirement)")
    if sw.min_yield is not None:
        text += f", required >= {sw.min_yield:g}: {'holds' if sw.overall_ok else 'FAILS'}"
    lines.append(text)
    if sw.has_robust:
        lines.append(f"robust requirements: {'PASS' if sw.passed else 'FAIL'}")
    return "\n".join(lines)


def sweep_json(sw) -> dict:
    """The ``--json`` document (see docs/design-files.md, ``[uncertainty]``)."""
    reqs = []
    for r in sw.requirements:
        item = {
            "name": r.name, "limit": r.requirement.limit, "sense": r.requirement.sense,
            "unit": r.requirement.unit, "yield": r.fraction, "passed_samples": r.passed,
            "worst": finite_or_none(r.worst) if r.worst_valid else None,
            "worst_reason": worst_reason(r.worst, r.worst_valid, r.invalid_word),
            "worst_infinite": bool(r.worst_valid and math.isinf(r.worst)),
            "worst_valid": r.worst_valid, "worst_sample_index": r.worst_index,
            "worst_sample": {k: v for k, v in r.worst_params},
            "quantiles": {k: finite_or_none(v) for k, v in r.quantiles},
            "quantiles_over": r.finite_count,
            "quantiles_reason": None if r.finite_count else "no finite values",
            "non_finite": {"count": r.invalid_count + r.infinite_count,
                           r.invalid_word: r.invalid_count, "infinite": r.infinite_count},
            "sensitivity": [{"parameter": k, "first_order_index": finite_or_none(s1),
                             "rank_correlation": finite_or_none(rho)}
                            for k, s1, rho in r.sensitivity],
            "min_yield": r.min_yield, "yield_ok": r.yield_ok,
        }
        if r.worst_found is not None:
            wf = r.worst_found
            item["worst_found"] = finite_or_none(wf.value) if wf.valid else None
            item["worst_found_reason"] = worst_reason(wf.value, wf.valid, r.invalid_word)
            item["worst_found_valid"] = wf.valid
            item["worst_found_sample"] = dict(zip(sw.keys, (float(x) for x in
                                                            r.worst_found.params), strict=True))
            item["search_evaluations"] = r.worst_found.evaluations
        reqs.append(item)
    return {
        "design": sw.name, "path": sw.path, "samples": sw.samples, "seed": sw.seed,
        "parameters": dict(zip(sw.keys, sw.distributions, strict=True)),
        "requirements": reqs,
        "yield": sw.overall_yield, "passed_samples": sw.all_passed, "min_yield": sw.min_yield,
        "passed": sw.passed if sw.has_robust else None,
        "search": sw.search.to_json() if sw.search is not None else None,
    }
