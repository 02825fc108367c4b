"""Which parameter matters, from the sweep's samples as drawn (no extra sampling design).

Two measures per (metric, parameter):
- Spearman's rank correlation rho: how monotonically the metric follows the parameter (sign
  included), whatever the units;
- a first-order variance-based index S1 (the share of the metric's variance explained by the
  parameter alone, Var(E[Y | X_j]) / Var(Y)), estimated from the same samples by sorting them on
  X_j into sqrt(n) bins of equal count ("given data" estimate), with the estimator's bias for
  an unrelated parameter, (bins - 1) / (n - 1), removed. It also catches dependences that are
  not monotone, such as an odometry error growing with |r_left - r_right| whatever the sign.
Both work on the metric's ranks, so infinite values (a margin that does not exist) rank as
the largest and outliers do not dominate; samples with NaN are left out. The ranking orders
parameters by S1. A variance-based total index (interactions included) would need a
dedicated design (Saltelli sampling, SALib); with independent parameters S1 and rho already
say which parameter to tighten.
"""

from __future__ import annotations

import itertools

import numpy as np

# metric values closer than this share of the metric's spread over the sweep are ties: a
# parameter that moves the metric by less cannot matter, yet where another parameter takes few
# values (a delay in whole periods) it would order every tie group and score high on ranks
TIE_SPREAD = 1e-6


def _ranks(x: np.ndarray, tie: float = 0.0) -> np.ndarray:
    """Average ranks (1-based, ties share their mean rank) of a 1-D array without NaN: what
    ``scipy.stats.rankdata(x, method="average")`` returns (``tests/test_robust_sweep.py``
    compares them), without importing ``scipy.stats`` (about 0.8 s, a sixth of a
    ``toolbox check designs/``). With ``tie`` > 0, sorted neighbours at most ``tie`` apart
    share a rank (a chain of such neighbours is one group)."""
    x = np.asarray(x)
    n = x.size
    order = np.argsort(x, kind="stable")
    y = x[order]
    with np.errstate(invalid="ignore"):  # inf - inf: equal infinities, a tie
        new = (y[1:] - y[:-1] > tie) if tie > 0 else (y[:-1] != y[1:])
    first = np.concatenate(([True], new)) if n else np.zeros(0, bool)
    starts = np.flatnonzero(first)
    counts = np.diff(starts, append=n)
    # a tie group from start s of c members has ranks s+1 .. s+c: their mean is exact in binary
    mean = (starts + 1) + (counts.astype(float) - 1) / 2
    ranks = np.empty(n)
    ranks[order] = np.repeat(mean, counts)
    return ranks


def _metric_ranks(m: np.ndarray) -> np.ndarray:
    """Average ranks of the metric, values within ``TIE_SPREAD`` of its finite spread tied."""
    finite = m[np.isfinite(m)]
    spread = float(finite.max() - finite.min()) if finite.size else 0.0
    return _ranks(m, TIE_SPREAD * spread)


def rank_correlations(values: np.ndarray, metric: np.ndarray) -> np.ndarray:
    """Spearman's rho of ``metric`` (n,) with each column of ``values`` (n, d); 0 where a
    column or the metric is constant."""
    keep = ~np.isnan(metric)
    out = np.zeros(values.shape[1])
    if keep.sum() < 3:
        return out
    rm = _metric_ranks(metric[keep])
    rm = rm - rm.mean()
    for j in range(values.shape[1]):
        rv = _ranks(values[keep, j])
        rv = rv - rv.mean()
        den = np.sqrt(np.dot(rv, rv) * np.dot(rm, rm))
        out[j] = float(np.dot(rv, rm) / den) if den > 0 else 0.0
    return out


def first_order_indices(values: np.ndarray, metric: np.ndarray) -> np.ndarray:
    """S1 of ``metric`` (n,) for each column of ``values`` (n, d), on the metric's ranks."""
    keep = ~np.isnan(metric)
    n = int(keep.sum())
    out = np.zeros(values.shape[1])
    if n < 8:
        return out
    y = _metric_ranks(metric[keep])
    var = y.var()
    if var == 0:
        return out
    bins = max(2, int(np.sqrt(n)))
    null = (bins - 1) / (n - 1)
    edges = np.linspace(0, n, bins + 1).astype(int)
    for j in range(values.shape[1]):
        order = np.argsort(values[keep, j], kind="stable")
        ys = y[order]
        means = np.array([ys[a:b].mean() for a, b in itertools.pairwise(edges)])
        counts = np.diff(edges)
        s1 = float(np.sum(counts * (means - y.mean()) ** 2) / n / var)
        out[j] = max(0.0, (s1 - null) / (1 - null))
    return out


def ranking(keys: tuple[str, ...], s1: np.ndarray, rho: np.ndarray
            ) -> list[tuple[str, float, float]]:
    """(parameter, S1, rho), the largest S1 first (then |rho|, then file order)."""
    order = sorted(range(len(keys)), key=lambda j: (-s1[j], -abs(rho[j]), j))
    return [(keys[j], float(s1[j]), float(rho[j])) for j in order]
