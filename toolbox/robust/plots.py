"""Figures of a sweep (``matplotlib.figure.Figure``, no pyplot state): one histogram per
requirement with its limit drawn, and the sensitivity ranking."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def histogram_figure(sw, fig: Figure | None = None) -> Figure:
    """Histograms of every requirement's metric over the samples with a value (the title
    counts those diverged, unstable or infinite); the limit as a red line, the worst value
    found by the search as a dashed one; failing samples in red."""
    from toolbox.figures import new_figure

    reqs = sw.requirements
    cols = min(3, len(reqs))
    rows = math.ceil(len(reqs) / cols)
    fig = fig or new_figure(4.2 * cols, 3.2 * rows)
    axes = np.atleast_1d(fig.subplots(rows, cols)).ravel()
    for ax, r in zip(axes, reqs, strict=False):
        vals = r.values.astype(float)
        finite = np.isfinite(vals) & r.valid  # a diverged run's number is not a value
        lo_hi = vals[finite]
        if lo_hi.size:
            span = [float(lo_hi.min()), float(lo_hi.max())]
            limit = r.requirement.limit
            span = [min(span[0], limit), max(span[1], limit)]
            if span[1] == span[0]:
                span = [span[0] - 0.5, span[1] + 0.5]
            bins = np.linspace(span[0], span[1], 41)
            ax.hist(vals[finite & r.ok], bins=bins, color="tab:blue", label="meets")
            ax.hist(vals[finite & ~r.ok], bins=bins, color="tab:red", label="fails")
        ax.axvline(r.requirement.limit, color="red", lw=1.5, label="limit")
        if r.worst_found is not None and r.worst_found.valid and \
                math.isfinite(r.worst_found.value):
            ax.axvline(r.worst_found.value, color="k", ls="--", lw=1, label="worst found")
        extra = "".join(f", {n} {what}" for n, what in ((r.invalid_count, r.invalid_word),
                                                        (r.infinite_count, "infinite")) if n)
        ax.set_title(f"{r.name}\nyield {r.fraction:.3f}{extra}", fontsize="small")
        ax.set_xlabel(r.requirement.unit)
        ax.set_ylabel("samples")
        ax.legend(fontsize="x-small")
    for ax in axes[len(reqs):]:
        ax.set_visible(False)
    fig.suptitle(f"{sw.name}: {sw.samples} samples, overall yield {sw.overall_yield:.3f}")
    return fig


def sensitivity_figure(sw, fig: Figure | None = None) -> Figure:
    """Sensitivity of each requirement's metric to each parameter: a heat map of the rank
    correlation rho, each cell labelled with rho and the first-order index S1."""
    from toolbox.figures import new_figure

    keys = list(sw.keys)
    names = [r.name for r in sw.requirements]
    mat = np.zeros((len(names), len(keys)))
    s1 = np.zeros_like(mat)
    for i, r in enumerate(sw.requirements):
        by_key = {k: (a, b) for k, a, b in r.sensitivity}
        mat[i] = [by_key[k][1] for k in keys]
        s1[i] = [by_key[k][0] for k in keys]
    fig = fig or new_figure(1.3 * len(keys) + 4.5, 0.6 * len(names) + 2.2)
    ax = fig.subplots()
    im = ax.imshow(mat, cmap="RdBu_r", vmin=-1, vmax=1, aspect="auto")
    ax.set_xticks(range(len(keys)), keys, rotation=30, ha="right", fontsize="small")
    ax.set_yticks(range(len(names)), names, fontsize="small")
    for i in range(len(names)):
        for j in range(len(keys)):
            ax.text(j, i, f"{mat[i, j]:+.2f}\nS1 {s1[i, j]:.2f}", ha="center", va="center",
                    fontsize="x-small")
    fig.colorbar(im, ax=ax, label="Spearman rank correlation")
    ax.set_title("which parameter matters")
    return fig


def sweep_figures(sw) -> dict[str, Figure]:
    return {"histograms": histogram_figure(sw), "sensitivity": sensitivity_figure(sw)}
