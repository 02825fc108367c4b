"""Compact HTML summaries for notebooks (``_repr_html_``): a title, a table and a figure.

Used by ``SimulationResult``, ``Design`` and ``Comparison``, as python-control and pandas
objects display themselves in Jupyter. The figure is embedded as a PNG (no files, no scripts).
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from matplotlib.figure import Figure

NOTEBOOK_DPI = 60  # small enough that a notebook stays light, large enough to read


def text(value: object, digits: int = 4) -> str:
    """A value as a person reads it: ``n/a`` for NaN and None, ``∞`` for infinity."""
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        value = value.item()
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if math.isnan(value):
            return "n/a"
        if math.isinf(value):
            return "∞" if value > 0 else "-∞"
        return f"{value:.{digits}g}"
    return str(value)


def figure_html(fig: Figure, dpi: int = NOTEBOOK_DPI) -> str:
    """``fig`` as an inline PNG ``<img>``; the figure is released afterwards."""
    from toolbox.figures import png_bytes

    data = png_bytes(fig, dpi)
    fig.clear()
    uri = base64.b64encode(data).decode("ascii")
    return f'<img src="data:image/png;base64,{uri}" style="max-width:100%">'


def html_table(rows: Iterable[Sequence[object]], header: Sequence[str] | None = None) -> str:
    head = ("<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in header) + "</tr>"
            if header else "")
    body = "".join("<tr>" + "".join(f"<td>{html.escape(text(c))}</td>" for c in row) + "</tr>"
                   for row in rows)
    return f"<table>{head}{body}</table>"


def html_summary(title: str, rows: Iterable[Sequence[object]], fig: Figure | None = None,
                 header: Sequence[str] | None = None) -> str:
    """A title, a table of ``rows`` beside the figure (when given)."""
    figure = f"<div>{figure_html(fig)}</div>" if fig is not None else ""
    return (f'<div><b>{html.escape(title)}</b><div style="display:flex;gap:12px;'
            f'align-items:flex-start;flex-wrap:wrap"><div>{html_table(rows, header)}</div>'
            f"{figure}</div></div>")
