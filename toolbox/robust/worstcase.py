"""Worst case beyond sampling: a bounded local search from the worst samples.

For each requirement, a compass search (pattern search) starts from its ``starts`` worst
samples inside the uncertainty box (uniform: [low, high]; normal: mean +- 3 std within the
truncation), in coordinates scaled to the box: it tries each parameter one step up and down,
moves to the worst point found, and halves the step when nothing gets worse, for at most
``iterations`` rounds, and no further round once it would take the search past its budget of
evaluations (``max_evaluations``: by default a share of the sweep's samples, so that the search
costs a bounded part of the sweep, ``SEARCH_BUDGET``). All trial points of all requirements in
a round are evaluated as one batch. What it reports ("worst found") is a value the design
really reaches inside the box, so the true worst case is at least as bad: it is a lower bound
on the true worst case (an upper bound on the smallest margin), never a guarantee.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

SEARCH_STARTS = 3  # the worst samples a search starts from
# the search evaluates at most this fraction of the sweep's sample count (robots), its start
# points included: it runs in one process while the samples run on every worker, so on two
# workers it is at most 0.2 / (0.5 + 0.2) = 29 % of the sweep's time, on one 17 %
SEARCH_BUDGET = 0.2


@dataclass(frozen=True)
class SearchAccount:
    """What the search did: rounds run of those asked for, points evaluated against its
    budget, and why it stopped ("rounds", "converged", "budget"; "none" when it had nothing to
    search)."""

    rounds: int
    rounds_asked: int
    evaluations: int
    budget: float
    stopped: str

    def describe(self) -> str:
        budget = "no budget" if self.budget == float("inf") else f"budget {self.budget:g}"
        why = {"rounds": "it ran the rounds asked for", "converged": "every step fell below 1e-3",
               "budget": "the next round would pass the budget (--search-budget)",
               "none": "there was nothing to search"}[self.stopped]
        return (f"worst-case search: {self.rounds} of {self.rounds_asked} rounds, "
                f"{self.evaluations} evaluations ({budget}); stopped: {why}")

    def to_json(self) -> dict:
        return {"rounds": self.rounds, "rounds_asked": self.rounds_asked,
                "evaluations": self.evaluations,
                "budget": None if self.budget == float("inf") else self.budget,
                "stopped": self.stopped}


@dataclass(frozen=True)
class WorstFound:
    """The worst value found for one requirement, the parameters that give it, and how many
    points the search evaluated."""

    value: float
    params: np.ndarray
    valid: bool
    evaluations: int


def badness(values: np.ndarray, ok_run: np.ndarray, sense: str) -> np.ndarray:
    """Larger is worse: the value (negated for "min" requirements); an invalid sample (an
    unstable loop, a diverged run) is worse than every valid one."""
    b = -values if sense == "min" else values.astype(float).copy()
    b = np.where(np.isnan(b), np.inf, b)
    return np.where(ok_run, b, np.inf)


def search(evaluate: Callable[[np.ndarray], dict[str, np.ndarray]], names: list[str],
           senses: list[str], valid_key: dict[str, str], starts: dict[str, np.ndarray],
           lo: np.ndarray, hi: np.ndarray, integer: np.ndarray, iterations: int = 10,
           step: float = 0.25, max_evaluations: float = float("inf")
           ) -> tuple[dict[str, WorstFound], SearchAccount]:
    """Compass search per requirement from ``starts[name]`` (k, d) points.

    ``evaluate(points)`` returns per name the values and the validity array named
    ``valid_key[name]``. Returns the worst point found per name, and what the search did;
    a round whose points would take the evaluations past ``max_evaluations`` is not run (the
    start points are always evaluated)."""
    d = lo.size
    span = np.where(hi > lo, hi - lo, 0.0)

    def to_x(s: np.ndarray) -> np.ndarray:
        x = lo + np.clip(s, 0.0, 1.0) * span
        return np.where(integer, np.round(x), x)

    state = {}
    for name in names:
        s0 = np.where(span > 0, (starts[name] - lo) / np.where(span > 0, span, 1.0), 0.0)
        state[name] = {"s": np.clip(s0, 0, 1), "step": np.full(s0.shape[0], step),
                       "bad": None}
    evaluations = 0
    # the start points' own badness
    points = np.concatenate([to_x(state[n]["s"]) for n in names])
    res = evaluate(points)
    evaluations += points.shape[0]
    at = 0
    for i, name in enumerate(names):
        k = state[name]["s"].shape[0]
        sl = slice(at, at + k)
        state[name]["bad"] = badness(res[name][sl], res[valid_key[name]][sl], senses[i])
        state[name]["val"] = res[name][sl].copy()
        at += k
    rounds, stopped = 0, "rounds"
    for _ in range(iterations):
        trials, owners = [], []
        for name in names:
            st = state[name]
            for j in range(st["s"].shape[0]):
                if st["step"][j] < 1e-3 or st["bad"][j] == np.inf:
                    continue  # converged, or already invalid (nothing is worse)
                for q in range(d):
                    if span[q] == 0:
                        continue
                    for sign in (1.0, -1.0):
                        s = st["s"][j].copy()
                        s[q] = np.clip(s[q] + sign * st["step"][j], 0.0, 1.0)
                        trials.append(s)
                        owners.append((name, j))
        if not trials:
            stopped = "converged"
            break
        if evaluations + len(trials) > max_evaluations:
            stopped = "budget"
            break
        rounds += 1
        pts = np.stack(trials)
        res = evaluate(to_x(pts))
        evaluations += pts.shape[0]
        best: dict[tuple[str, int], tuple[float, int]] = {}
        for t, (name, j) in enumerate(owners):
            i = names.index(name)
            b = badness(res[name][t:t + 1], res[valid_key[name]][t:t + 1], senses[i])[0]
            if b > best.get((name, j), (-np.inf, -1))[0]:
                best[(name, j)] = (b, t)
        for (name, j), (b, t) in best.items():
            st = state[name]
            if b > st["bad"][j]:
                st["bad"][j], st["s"][j], st["val"][j] = b, pts[t], res[name][t]
            else:
                st["step"][j] /= 2
    out = {}
    for name in names:
        st = state[name]
        j = int(np.argmax(st["bad"]))
        out[name] = WorstFound(float(st["val"][j]), to_x(st["s"][j]),
                               bool(np.isfinite(st["bad"][j])), evaluations)
    return out, SearchAccount(rounds, iterations, evaluations, max_evaluations, stopped)
