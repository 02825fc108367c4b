"""``index.html``: every reported design with its pass/fail status and a link to its page."""

from __future__ import annotations

import os
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

from toolbox.report.cache import PAGE_NAME, RESULTS_NAME
from toolbox.report.html import cell, esc, page, raw_cell, section, status_badge, table

if TYPE_CHECKING:
    from toolbox.report.entries import Entry


def index_page(entries: Sequence[Entry]) -> str:
    """Per design: its folder (the link), its name, status, worst margin, final error."""
    counts: dict[str, int] = {}
    for e in entries:
        counts[e.status] = counts.get(e.status, 0) + 1
    summary = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
    by_name: dict[str, list[Entry]] = {}
    for e in entries:
        by_name.setdefault(e.name, []).append(e)
    shared = {n: es for n, es in by_name.items() if len(es) > 1}
    # every path resolved one way (absolute, links followed): the designs may have been
    # given as absolute, relative and linked paths, in this run and earlier ones
    files = [Path(e.design_file).resolve() for e in entries if e.design_file]
    root = Path(os.path.commonpath([f.parent for f in files])) if files else None
    rows = []
    classes = []
    for e in entries:
        link = f'<a href="{esc(e.slug)}/{PAGE_NAME}">{_breakable(e.slug)}</a>'
        data = f'<a href="{esc(e.slug)}/{RESULTS_NAME}">json</a>'
        note = ("earlier run" if not e.in_run else "unchanged, kept" if e.skipped
                else "regenerated")
        name = _breakable(e.name)
        if e.name in shared:
            name += (f' <span class="warning-badge" data-shared-name="{len(shared[e.name])}">'
                     f"(name shared by {len(shared[e.name])} designs)</span>")
        rows.append([raw_cell(link), raw_cell(name), raw_cell(status_badge(e.status)),
                     cell(e.worst_margin or "n/a"), cell(e.final_error or "n/a"),
                     cell(e.status_reason), cell(e.kind or "n/a"),
                     raw_cell(_file_link(e.design_file, root)),
                     cell(f"{note}, {_short_date(e.date_utc)}" if e.date_utc else note),
                     raw_cell(data)])
        classes.append(f"status-{e.status}" + (" shared-name" if e.name in shared else ""))
    warning = ""
    if shared:
        items = "".join(f"<li><b>{esc(n)}</b>: {', '.join(esc(e.slug) for e in es)}</li>"
                        for n, es in shared.items())
        warning = (f'<div class="warning" id="shared-names">{len(shared)} name(s) shared by '
                   "several design files; give each design its own <code>name</code> so "
                   f"that results and plots tell them apart:<ul>{items}</ul></div>")
    body = section("designs", f"Designs ({len(entries)}: {summary})", warning + table(
        ("design (folder)", "name", "status", "worst margin (as implemented)", "final error",
         "why", "robot", "design file", "this run (report date, UTC)", "data"), rows,
        css_id="designs-table", row_classes=classes))
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    return page("Design reports", f"{len(entries)} designs · index written {stamp}", body)


def _file_link(design_file: str, root: Path | None) -> str:
    """The design file below the designs' common folder; the whole path on hover."""
    if not design_file:
        return "n/a"
    path = Path(design_file).resolve()
    shown = path.relative_to(root) if root is not None and path.is_relative_to(root) else path
    return f'<span title="{esc(design_file)}">{_breakable(shown.as_posix())}</span>'


def _short_date(stamp: str) -> str:
    """``2026-12-15T23:02:55Z`` as ``2026-12-15 23:02``."""
    return stamp.replace("T", " ")[:16] if len(stamp) >= 16 else stamp


def _breakable(text: str) -> str:
    """Escaped ``text`` that may wrap after ``/``, ``_`` and ``-`` (never inside a word)."""
    out = esc(text)
    for mark in ("/", "_", "-"):
        out = out.replace(mark, mark + "<wbr>")
    return out
