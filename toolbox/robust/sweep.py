"""A Monte-Carlo sweep of a design over its ``[uncertainty]``: ``sweep_design(design)``.

Draws the samples (``sampling.py``), evaluates every requirement of every sample in chunks
through an executor (``executors.py``), then per requirement: the yield (fraction of samples
that meet it), the worst value and the sample that gave it, quantiles, the rank-correlation
sensitivity of the metric to each parameter, and the worst value a local search finds from
the worst samples (``worstcase.py``: a lower bound on the true worst case). The quantiles are
over the finite values of the samples whose value exists; samples that diverged (scenario
metrics), whose closed loop is unstable (margins) or whose value is infinite are counted
beside them. The overall yield counts the samples that meet every requirement at once.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from toolbox.errors import ToolboxError
from toolbox.formatting import finite_or_none
from toolbox.robust.evaluate import CHUNK, Requirement
from toolbox.robust.executors import ChunkTask, Executor, make_executor, run_chunk
from toolbox.robust.sensitivity import first_order_indices, rank_correlations, ranking
from toolbox.robust.worstcase import (
    SEARCH_BUDGET,
    SEARCH_STARTS,
    SearchAccount,
    WorstFound,
    badness,
    search,
)

if TYPE_CHECKING:
    from toolbox.design.schema import Design

QUANTILES = (("q01", 0.01), ("q05", 0.05), ("q50", 0.50), ("q95", 0.95), ("q99", 0.99))



@dataclass(frozen=True)
class Step:
    """Where a sweep is: ``phase`` ("sampling", "worst-case search", "sensitivity"), robots
    ``done`` of the phase's ``total``, and ``later``: robots the phases after it may still
    evaluate (the search's budget), so that a time left can count them."""

    phase: str
    done: int
    total: int
    later: int = 0


Progress = Callable[[Step], None]


@dataclass(frozen=True)
class RequirementYield:
    """The sweep's account of one requirement."""

    requirement: Requirement
    passed: int
    samples: int
    worst: float
    worst_index: int
    worst_valid: bool
    worst_params: tuple[tuple[str, float], ...]
    quantiles: tuple[tuple[str, float], ...]
    sensitivity: tuple[tuple[str, float, float], ...]  # (parameter, S1, rho), S1 first
    min_yield: float | None = None
    worst_found: WorstFound | None = None
    values: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    ok: np.ndarray = field(default_factory=lambda: np.zeros(0, bool), repr=False)
    valid: np.ndarray = field(default_factory=lambda: np.zeros(0, bool), repr=False)

    @property
    def name(self) -> str:
        return self.requirement.name

    @property
    def invalid_word(self) -> str:
        """What an invalid sample of this requirement is: a scenario run that ``diverged``,
        a closed loop that is ``unstable`` (its margins do not exist)."""
        return "diverged" if self.name.startswith("scenario.") else "unstable"

    @property
    def finite_count(self) -> int:
        """Samples whose value enters the quantiles: valid and finite."""
        return int(np.sum(self.valid & np.isfinite(self.values.astype(float))))

    @property
    def invalid_count(self) -> int:
        """Samples that diverged (scenario) or whose closed loop is unstable (margins)."""
        return int(np.sum(~self.valid))

    @property
    def infinite_count(self) -> int:
        """Valid samples with a non-finite value (an infinite margin, a run that never
        settles)."""
        return int(np.sum(self.valid & ~np.isfinite(self.values.astype(float))))

    @property
    def fraction(self) -> float:
        """The yield: the fraction of samples that meet the requirement."""
        return self.passed / self.samples

    @property
    def standard_error(self) -> float:
        """The binomial standard error of the yield, sqrt(p (1 - p) / n)."""
        p = self.fraction
        return math.sqrt(p * (1 - p) / self.samples)

    @property
    def yield_ok(self) -> bool | None:
        return None if self.min_yield is None else self.fraction >= self.min_yield


@dataclass(frozen=True)
class SweepResult:
    """Everything a sweep found; ``table()`` for people, ``to_json()`` for tools (the same for
    any executor: no timing in it)."""

    name: str
    path: str
    seed: int
    keys: tuple[str, ...]
    distributions: tuple[dict, ...]
    values: np.ndarray = field(repr=False)
    requirements: tuple[RequirementYield, ...]
    all_passed: int
    min_yield: float | None
    has_robust: bool
    executor: str = ""
    engine: str = ""
    elapsed_s: float = 0.0
    search: SearchAccount | None = None
    search_s: float = 0.0  # of elapsed_s, the worst-case search's

    @property
    def samples(self) -> int:
        return self.values.shape[0]

    @property
    def overall_yield(self) -> float:
        return self.all_passed / self.samples

    @property
    def overall_ok(self) -> bool | None:
        return None if self.min_yield is None else self.overall_yield >= self.min_yield

    @property
    def passed(self) -> bool:
        """Every minimum yield of ``[requirements.robust]`` is met (True without any)."""
        checks = [r.yield_ok for r in self.requirements] + [self.overall_ok]
        return all(c for c in checks if c is not None)

    def requirement(self, name: str) -> RequirementYield:
        for r in self.requirements:
            if r.name == name:
                return r
        raise KeyError(name)

    def table(self) -> str:
        from toolbox.robust.tables import sweep_table

        return sweep_table(self)

    def to_json(self) -> dict:
        from toolbox.robust.tables import sweep_json

        return sweep_json(self)

    def figures(self) -> dict:
        from toolbox.robust.plots import sweep_figures

        return sweep_figures(self)


def sweep_design(design: Design, samples: int | None = None, seed: int | None = None, *,
                 workers: int | None = None, scheduler: str | None = None,
                 executor: Executor | None = None, progress: Progress | None = None,
                 search_iterations: int = 10, search_budget: float = SEARCH_BUDGET
                 ) -> SweepResult:
    """Sweep ``design`` over its ``[uncertainty]``: ``samples`` and ``seed`` default to the
    file's; ``workers``/``scheduler``/``executor`` choose where the chunks run (results do not
    depend on it); ``progress(step)`` is called as chunks finish and the phases go on
    (``Step``); ``search_iterations`` bounds the worst-case search's rounds (0: none) and
    ``search_budget`` its evaluations, as a fraction of the samples (``SEARCH_BUDGET``; inf:
    unbounded)."""
    unc = design.uncertainty
    if unc is None:
        raise ToolboxError(f"{design.path}: has no [uncertainty] section to sweep over")
    n = unc.samples if samples is None else samples
    s = unc.seed if seed is None else seed
    if n < 1:
        raise ToolboxError(f"--samples must be >= 1, got {n}")
    if s < 0:
        raise ToolboxError(f"--seed must be >= 0, got {s}")
    if not search_budget >= 0:
        raise ToolboxError(f"--search-budget must be >= 0, got {search_budget}")
    budget = search_budget * n if search_iterations > 0 else 0.0
    source, where = design.source, str(design.path)
    if not source:
        raise ToolboxError(f"{where}: the sweep needs the design's file text (load it with "
                           "load_design)")
    t0 = time.perf_counter()
    from toolbox.robust.evaluate import evaluator_for

    parent = evaluator_for(source, where)
    parent.prepare()  # build and compile here once: worker processes load the cached files
    tasks = [ChunkTask(source, where, s, lo, min(lo + CHUNK, n)) for lo in range(0, n, CHUNK)]
    own = executor is None
    ex = make_executor(n, workers, scheduler) if own else executor
    results: list[dict | None] = [None] * len(tasks)
    done = 0
    later = int(min(budget, 1e12))
    if progress is not None:
        progress(Step("sampling", 0, n, later))
    try:
        for i, res in ex.run(tasks):
            results[i] = res
            done += tasks[i].stop - tasks[i].start
            if progress is not None:
                progress(Step("sampling", done, n, later))
    finally:
        if own:
            ex.close()
    merged = {k: np.concatenate([r[k] for r in results]) for k in results[0]}  # type: ignore
    values = merged["_values"]
    reqs = parent.requirements
    per = dict(design.robust.per_requirement) if design.robust is not None else {}
    worst_found: dict[str, WorstFound] = {}
    account = None
    t_search = time.perf_counter()
    if search_iterations > 0:
        worst_found, account = _search(parent, unc, merged, values, reqs, search_iterations,
                                       source, where, budget, progress)
    t_search = time.perf_counter() - t_search
    if progress is not None:
        progress(Step("sensitivity", 0, 1))
    yields = []
    all_ok = np.ones(n, bool)
    for r in reqs:
        vals, ok, valid = merged[r.name], merged[r.name + ":ok"], merged[r.name + ":valid"]
        all_ok &= ok
        bad = badness(vals, valid, r.sense)
        w = int(np.argmax(bad))
        # over the finite values of valid samples: a diverged run or an unstable loop has no
        # value to rank (its count is reported beside the quantiles)
        finite = vals[valid & np.isfinite(vals.astype(float))]
        q = (np.quantile(finite, [p for _, p in QUANTILES], method="inverted_cdf")
             if finite.size else np.full(len(QUANTILES), math.nan))
        rho = rank_correlations(values, vals.astype(float))
        s1 = first_order_indices(values, vals.astype(float))
        yields.append(RequirementYield(
            r, int(ok.sum()), n, float(vals[w]), w, bool(valid[w]),
            tuple(zip(unc.keys, (float(x) for x in values[w]), strict=True)),
            tuple(zip((k for k, _ in QUANTILES), (float(x) for x in q), strict=True)),
            tuple(ranking(unc.keys, s1, rho)), per.get(r.name), worst_found.get(r.name),
            vals, ok, valid))
    dists = tuple(_distribution_json(p) for p in unc.parameters)
    if progress is not None:
        progress(Step("sensitivity", 1, 1))
    return SweepResult(
        design.name, where, s, unc.keys, dists, values, tuple(yields), int(all_ok.sum()),
        design.robust.min_yield if design.robust is not None else None,
        design.robust is not None, ex.name, parent.engine, time.perf_counter() - t0,
        account, t_search)


def with_search(design: Design, sw: SweepResult, iterations: int = 10,
                search_budget: float = SEARCH_BUDGET) -> SweepResult:
    """``sw`` (a sweep of ``design``) with the worst-case search run from its worst samples
    (``search_budget`` as in ``sweep_design``): the samples are not evaluated again."""
    from toolbox.robust.evaluate import evaluator_for

    parent = evaluator_for(design.source, str(design.path))
    merged = {}
    for r in sw.requirements:
        merged[r.name], merged[r.name + ":valid"] = r.values, r.valid
    t0 = time.perf_counter()
    found, account = _search(parent, design.uncertainty, merged, sw.values,
                             parent.requirements, iterations, design.source, str(design.path),
                             search_budget * sw.samples)
    reqs = tuple(dataclasses.replace(r, worst_found=found.get(r.name))
                 for r in sw.requirements)
    return dataclasses.replace(sw, requirements=reqs, search=account,
                               search_s=time.perf_counter() - t0)


def _search(parent, unc, merged, values, reqs, iterations, source, where,
            budget: float = math.inf, progress: Progress | None = None
            ) -> tuple[dict[str, WorstFound], SearchAccount]:
    names = [r.name for r in reqs if not r.name.endswith(".stable")]
    if not names:
        return {}, SearchAccount(0, iterations, 0, budget, "none")
    senses = [r.sense for r in reqs if r.name in names]
    boxes = [p.distribution.box for p in unc.parameters]
    lo = np.array([b[0] for b in boxes])
    hi = np.array([b[1] for b in boxes])
    # as many starts per requirement (up to SEARCH_STARTS) as leave room in the budget for
    # one round: the starts' own points and 2 per uncertain parameter from each start
    per_start = 1 + 2 * int(np.sum(hi > lo))
    k = next((k for k in range(SEARCH_STARTS, 0, -1)
              if k * len(names) * per_start <= budget), 1)
    if k * len(names) > budget:  # not even the start points fit: no search
        return {}, SearchAccount(0, iterations, 0, budget, "budget")
    starts = {}
    for name, sense in zip(names, senses, strict=True):
        bad = badness(merged[name], merged[name + ":valid"], sense)
        order = np.argsort(-bad, kind="stable")[:k]
        starts[name] = values[order]
    integer = np.array([p.distribution.integer for p in unc.parameters])

    used = [0]
    total = int(min(budget, 1e12))

    def evaluate(points: np.ndarray) -> dict[str, np.ndarray]:
        out = run_chunk(ChunkTask(source, where, 0, 0, points.shape[0], values=points))
        used[0] += points.shape[0]
        if progress is not None:
            progress(Step("worst-case search", used[0], max(total, used[0])))
        return out

    if progress is not None:
        progress(Step("worst-case search", 0, total))
    return search(evaluate, names, senses, {n: n + ":valid" for n in names}, starts, lo, hi,
                  integer, iterations, max_evaluations=budget)


def _distribution_json(p) -> dict:
    d = p.distribution
    out: dict = {"distribution": d.kind, "nominal": p.nominal}
    if d.kind == "uniform":
        out.update(low=d.low, high=d.high)
    else:
        out.update(mean=d.mean, std=d.std, low=finite_or_none(d.low),
                   high=finite_or_none(d.high))
    out["integer"] = d.integer
    return out
