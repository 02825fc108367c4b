"""Do two versions of the toolbox give the same outputs on the shipped designs?

    python tests/same_outputs.py REV [--designs designs]

Runs, with the toolbox of git revision REV (a temporary worktree) and with this working tree:
``toolbox check designs/ --json --junit`` (compared byte for byte), ``toolbox compare D
--json`` and its table on every compare design and preset, and ``toolbox report designs/``
(every page's tables and results.json). Some fields differ between two runs of the same code:
the MPC's solve and step times and the latency verdict built from them, the report's timings,
dates and input keys, and which engine ran a simulation (compiled C where a chunk is cached,
else CasADi's VM: the same numbers). Those are left out of the comparison of compare and
report; everything else must be equal. Prints one line per difference and a summary; exit 1
when any differs.
"""

from __future__ import annotations

import argparse
import difflib
import json
import os
import re
import subprocess
import sys
import tempfile
from html.parser import HTMLParser
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VARIES = re.compile(r"(solve_time|step_time|solve_median|solve_p99|solve_max|p99_of|deadline|"
                    r"within_budget|verdict|seconds|date_utc|input_key|report input key|time |"
                    r"engine)")


def run_all(tree: Path, out: Path, designs: str) -> None:
    """The outputs of the toolbox in ``tree`` on ``designs`` (a folder of ``tree``)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out.mkdir(parents=True)

    def toolbox(*args: str, log: str) -> None:
        with open(out / log, "w") as f:
            subprocess.run([sys.executable, "-m", "toolbox", *args], cwd=tree, env=env,
                           stdout=f, stderr=subprocess.DEVNULL, check=False)

    toolbox("check", designs, "--json", str(out / "check.json"), "--junit",
            str(out / "check.xml"), log="check.txt")
    for path in sorted([*(tree / designs / "compare").glob("*.toml"),
                        *(tree / designs / "robots").glob("*.toml")]):
        name = f"compare-{path.parent.name}-{path.stem}"
        toolbox("compare", str(path.relative_to(tree)), "--json", str(out / f"{name}.json"),
                log=f"{name}.txt")  # relative: the JSON holds the design's path
    toolbox("report", designs, "--out", str(out / "reports"), log="report.txt")


def stable(value):
    """``value`` without the fields that vary between runs of the same code."""
    if isinstance(value, dict):
        return {k: stable(v) for k, v in value.items() if not VARIES.search(k)}
    if isinstance(value, list):
        return [stable(v) for v in value]
    return value


class Tables(HTMLParser):
    """Every table of a page: rows of cells, each its text and exact ``data-value``."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, list[str]] = {}
        self._table: str | None = None
        self._row: list[str] | None = None
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self._table = a.get("id") or f"table{len(self.tables)}"
            self.tables[self._table] = []
        elif tag == "tr" and self._table is not None:
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = [f"={a['data-value']}"] if "data-value" in a else []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None and self._row is not None:
            self._row.append("".join(self._cell).strip())
            self._cell = None
        elif tag == "tr" and self._row is not None and self._table is not None:
            line = " | ".join(self._row)
            if not VARIES.search(line) and "latency budget" not in line:
                self.tables[self._table].append(line)
            self._row = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def page_tables(path: Path) -> dict[str, list[str]]:
    parser = Tables()
    parser.feed(path.read_text(encoding="utf-8"))
    return {k: v for k, v in parser.tables.items() if "provenance" not in k}


def text_lines(path: Path) -> list[str]:
    return [ln for ln in path.read_text().splitlines()
            if not VARIES.search(ln) and "latency budget" not in ln]


def differences(a: Path, b: Path) -> list[str]:
    out = []
    for name in ("check.json", "check.xml"):
        if (a / name).read_bytes() != (b / name).read_bytes():
            out.append(f"{name}: not byte-identical")
    for path in sorted(a.glob("compare-*.json")):
        if stable(json.loads(path.read_text())) != stable(json.loads((b / path.name)
                                                                     .read_text())):
            out.append(f"{path.name}: differs")
        txt = path.with_suffix(".txt")
        if text_lines(txt) != text_lines(b / txt.name):
            diff = difflib.unified_diff(text_lines(txt), text_lines(b / txt.name), n=0,
                                        lineterm="")
            out.append(f"{txt.name}: differs\n    " + "\n    ".join(list(diff)[2:8]))
    for page in sorted((a / "reports").glob("*/report.html")):
        other = b / "reports" / page.parent.name / "report.html"
        if not other.exists():
            out.append(f"{page.parent.name}: no page")
            continue
        ta, tb = page_tables(page), page_tables(other)
        for table in sorted(set(ta) | set(tb)):
            if ta.get(table) != tb.get(table):
                out.append(f"{page.parent.name}: table {table} differs")
        ra, rb = (stable(json.loads((p.parent / "results.json").read_text()))
                  for p in (page, other))
        for key in sorted(set(ra) | set(rb)):
            if key not in ("provenance", "headline") and ra.get(key) != rb.get(key):
                out.append(f"{page.parent.name}: results.json {key} differs")
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rev", help="the git revision to compare with (e.g. HEAD~3)")
    parser.add_argument("--designs", default="designs")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="same_outputs_") as tmp:
        before = Path(tmp) / "before"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(before), args.rev],
                       cwd=ROOT, check=True)
        try:
            run_all(before, Path(tmp) / "out-before", args.designs)
            run_all(ROOT, Path(tmp) / "out-after", args.designs)
            found = differences(Path(tmp) / "out-before", Path(tmp) / "out-after")
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(before)], cwd=ROOT,
                           check=False)
    for line in found:
        print(line)
    pages = len(list((ROOT / args.designs).rglob("*.toml")))
    print(f"same outputs as {args.rev}: {'yes' if not found else 'no'} ({len(found)} "
          f"difference(s); check, compare of the compare designs and presets, {pages} report "
          "pages)")
    return 0 if not found else 1


if __name__ == "__main__":
    sys.exit(main())
