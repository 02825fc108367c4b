"""``index.html``: every reported design with its pass/fail status and a link to its page."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import UTC, datetime
from typing import TYPE_CHECKING

from toolbox.report.cache import PAGE_NAME, RESULTS_NAME
from toolbox.report.html import cell, esc, page, raw_cell, section, status_badge, table

if TYPE_CHECKING:
    from toolbox.report.build import Entry


def index_page(entries: Sequence[Entry]) -> str:
    counts: dict[str, int] = {}
    for e in entries:
        counts[e.status] = counts.get(e.status, 0) + 1
    summary = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
    rows = []
    classes = []
    for e in entries:
        link = f'<a href="{esc(e.slug)}/{PAGE_NAME}">{esc(e.name)}</a>'
        data = f'<a href="{esc(e.slug)}/{RESULTS_NAME}">json</a>'
        note = ("earlier run" if not e.in_run else "unchanged, kept" if e.skipped
                else "regenerated")
        rows.append([raw_cell(link), raw_cell(status_badge(e.status)), cell(e.status_reason),
                     cell(e.kind or "–"), cell(e.design_file), cell(e.date_utc), cell(note),
                     raw_cell(data)])
        classes.append(f"status-{e.status}")
    body = section("designs", f"Designs ({len(entries)}: {summary})",
                   table(("design", "status", "why", "robot", "design file", "report date (UTC)",
                          "this run", "data"), rows, css_id="designs-table", row_classes=classes))
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    return page("Design reports", f"{len(entries)} designs · index written {stamp}", body)
