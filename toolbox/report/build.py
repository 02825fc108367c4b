"""``build_reports``: every design to a page and a results.json, plus the index.

Layout under ``out``: ``index.html``, and per design ``<slug>/report.html`` and
``<slug>/results.json``. A design whose inputs (content hash, see ``cache.py``) have not changed
since its last report is skipped unless ``force``. Each file is written atomically, the page
before the results that carry its input key, and the index last: an interrupted run leaves the
previous report of each design, never half a page, and never a key without its page.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from toolbox.errors import ToolboxError
from toolbox.report.cache import PAGE_NAME, RESULTS_NAME, input_key, is_current, read_results
from toolbox.report.entries import Entry


@dataclass(frozen=True)
class ReportRun:
    out: Path
    index: Path
    entries: tuple[Entry, ...]

    @property
    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for e in self.entries:
            if e.in_run:
                out[e.status] = out.get(e.status, 0) + 1
        return out

    @property
    def exit_code(self) -> int:
        """The worst of this run's designs: 3 internal error, 2 user error, 1 a failure, 0."""
        return max((e.exit_code for e in self.entries if e.in_run), default=0)


Progress = Callable[[int, int, Entry], None]


def find_designs(paths: Iterable[str | Path]) -> list[Path]:
    """Design files named by ``paths``: files as given, folders searched for ``*.toml``."""
    found: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if path.is_dir():
            files = sorted(p for p in path.rglob("*.toml") if p.is_file())
            if not files:
                raise ToolboxError(f"{path}: no design files (*.toml) in this folder")
            found += files
        elif path.is_file():
            found.append(path)
        else:
            raise ToolboxError(f"{path}: does not exist")
    unique = list(dict.fromkeys(found))
    if not unique:
        raise ToolboxError("no design files given")
    return unique


def slugs_for(paths: Sequence[Path], out: Path | None = None) -> dict[Path, str]:
    """A folder name per design, unique per design file and stable from run to run.

    The path of the file relative to the common folder of all ``paths``, its parts joined by
    "-" (``designs/seed/ackermann_polar.toml`` and ``designs/compare/ackermann_polar.toml`` in
    one run: ``seed-ackermann_polar`` and ``compare-ackermann_polar``, always, not only when two
    stems clash). A design already reported under ``out`` keeps its folder, so that a run of
    one file updates the report a run of the whole folder made.
    """
    import hashlib
    import os

    resolved = {p: p.resolve() for p in paths}
    parents = [str(r.parent) for r in resolved.values()]
    root = Path(os.path.commonpath(parents)) if parents else Path(".")
    earlier = _earlier_folders(out) if out is not None else {}
    slugs: dict[Path, str] = {}
    taken: set[str] = set()
    for p in paths:
        old = earlier.get(resolved[p])
        if old is not None and old not in taken:
            slugs[p] = old
        else:
            rel = resolved[p].with_suffix("").relative_to(root)
            slug = "-".join(rel.parts)
            if slug in taken or slug in earlier.values():
                slug += "-" + hashlib.sha256(str(resolved[p]).encode()).hexdigest()[:6]
            slugs[p] = slug
        taken.add(slugs[p])
    return slugs


def _earlier_folders(out: Path) -> dict[Path, str]:
    """Design file (resolved) -> folder, of the reports already under ``out``."""
    found: dict[Path, str] = {}
    if not out.is_dir():
        return found
    for results in sorted(out.glob(f"*/{RESULTS_NAME}")):
        data = read_results(results)
        if data and data.get("design_file"):
            found.setdefault(Path(str(data["design_file"])).resolve(), results.parent.name)
    return found


def write_text(path: Path, text: str) -> Path:
    """Atomically, with the mode the umask gives (reports are meant to be served and shared)."""
    from toolbox.outputs import atomic_write_text

    return atomic_write_text(path, text)


def render_one(path: str, slug: str, key: str, out: str) -> dict:
    """Collect, render and write one design's page and results (runs in a worker process)."""
    from toolbox.report.cache import FigureCache
    from toolbox.report.data import collect
    from toolbox.report.pages import design_page
    from toolbox.report.results import results_dict, results_text

    data = collect(Path(path), slug, key)
    folder = Path(out) / slug
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    html = design_page(data, FigureCache(out))
    data.seconds["render"] = time.perf_counter() - t0
    text = results_text(data)
    write_text(folder / PAGE_NAME, html)
    write_text(folder / RESULTS_NAME, text)
    return results_dict(data)


def _jobs(jobs: int | None, todo: int) -> int:
    if jobs is None:
        jobs = min(2, os.cpu_count() or 1)
    return max(1, min(jobs, todo))


def build_reports(paths: Iterable[str | Path], out: str | Path = "reports", *,
                  force: bool = False, jobs: int | None = None,
                  progress: Progress | None = None) -> ReportRun:
    """Report every design in ``paths`` under ``out``; returns what was done per design."""
    from toolbox.errors import OutputError
    from toolbox.outputs import check_folder, remove_stale_temporaries

    designs = find_designs(paths)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"--out {out}: cannot create the folder ({exc.strerror or exc})"
                          ) from None
    check_folder(out, f"--out {out}")
    remove_stale_temporaries(out, recursive=True)  # left by a run that was killed
    slugs = slugs_for(designs, out)
    total = len(designs)
    entries: dict[Path, Entry] = {}
    todo: list[tuple[Path, str]] = []
    for path in designs:
        key = input_key(path)
        slug = slugs[path]
        old = None if force else is_current(out / slug / PAGE_NAME, out / slug / RESULTS_NAME,
                                            key)
        if old is not None:
            entries[path] = Entry.from_results(old, skipped=True)
            if progress:
                progress(len(entries), total, entries[path])
        else:
            todo.append((path, key))

    def done(path: Path, data: dict) -> None:
        stages = tuple((k, v) for k, v in data.get("seconds", {}).items()
                       if isinstance(v, float))
        entries[path] = Entry.from_results(data, skipped=False,
                                           seconds=sum(v for _, v in stages), stages=stages)
        if progress:
            progress(len(entries), total, entries[path])

    if todo:
        from toolbox.report.cache import FigureCache

        FigureCache(out).prune()
    n_jobs = _jobs(jobs, len(todo))
    if todo and n_jobs == 1:
        for path, key in todo:
            done(path, render_one(str(path), slugs[path], key, str(out)))
    elif todo:
        _run_parallel(todo, slugs, out, n_jobs, done)

    ordered = [entries[p] for p in designs]
    index = write_index(out, ordered)
    return ReportRun(out=out, index=index, entries=tuple(ordered))


def _schedule(todo: list[tuple[Path, str]]) -> list[tuple[Path, str]]:
    """An order for the workers: the heaviest designs first, and designs whose loops are alike
    (same robot, inner PIDs and sampling) apart, so that the second one finds the first one's
    loop figures cached instead of drawing them at the same time in the other worker."""
    import json
    import tomllib

    groups: dict[str, list[tuple[int, tuple[Path, str]]]] = {}
    for item in todo:
        try:
            doc = tomllib.loads(item[0].read_text(encoding="utf-8"))
            control, sim = doc.get("control", {}), doc.get("simulation", {})
            sig = json.dumps([doc.get("robot"), control.get("wheels"), control.get("speed"),
                              [sim.get(k) for k in ("dt", "integrator", "substeps")],
                              doc.get("mode"), doc.get("sensors")], sort_keys=True, default=str)
            kind = doc.get("robot", {}).get("kind")
            weight = (5 if kind == "diffdrive" else 1) + ("mpc" in control)
        except (OSError, ValueError, AttributeError):
            sig, weight = str(item[0]), 0
        groups.setdefault(sig, []).append((weight, item))
    firsts, rest = [], []
    for members in groups.values():
        members.sort(key=lambda m: -m[0])
        firsts.append(members[0])
        rest += members[1:]
    return [item for _, item in sorted(firsts, key=lambda m: -m[0])] + \
        [item for _, item in sorted(rest, key=lambda m: -m[0])]


def _render_item(args: tuple[str, str, str, str]) -> tuple[str, dict]:
    return args[0], render_one(*args)


def _worker_init() -> None:
    """Ctrl-C reaches the whole process group: the main process handles it and stops the
    workers, which would otherwise each print a traceback.

    What is compiled is decided where it pays (a report's simulations are short: nothing of
    them is compiled, a chunk already cached is used; ``docs/commands.md``).
    """
    import signal
    import warnings

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # a worker's stderr is the terminal: numerical warnings would print there raw, between
    # the progress lines (the report's numbers are checked for finiteness where they are shown)
    warnings.simplefilter("ignore")
    from toolbox.parallel import stop_with_parent

    stop_with_parent()


def _run_parallel(todo: list[tuple[Path, str]], slugs: dict[Path, str], out: Path, n_jobs: int,
                  done: Callable[[Path, dict], None]) -> None:
    """Render in ``n_jobs`` worker processes; an interrupt stops the workers at once."""
    import multiprocessing

    # spawn: the workers start clean (no forked CasADi or BLAS threads from the caller)
    ctx = multiprocessing.get_context("spawn")
    items = [(str(p), slugs[p], key, str(out)) for p, key in _schedule(todo)]
    pool = ctx.Pool(n_jobs, initializer=_worker_init)
    try:
        for path, data in pool.imap_unordered(_render_item, items, chunksize=1):
            done(Path(path), data)
        pool.close()
    except BaseException:
        pool.terminate()
        pool.join()
        # a worker stopped in the middle of a write leaves its temporary file: remove it (the
        # file it was replacing was never touched)
        for folder in {out / slugs[p] for p, _ in todo} | {out / ".figures"}:
            for tmp in folder.rglob(".*"):
                if tmp.is_file():
                    tmp.unlink(missing_ok=True)
        raise
    pool.join()


def write_index(out: Path, entries: Sequence[Entry]) -> Path:
    """``out/index.html``: this run's designs, then earlier reports still in ``out``."""
    from toolbox.report.index import index_page

    slugs = {e.slug for e in entries}
    others = []
    for results in sorted(out.glob(f"*/{RESULTS_NAME}")):
        if results.parent.name in slugs or not (results.parent / PAGE_NAME).is_file():
            continue
        data = read_results(results)
        if data is not None:
            others.append(Entry.from_results(data, skipped=True, in_run=False))
    return write_text(out / "index.html", index_page([*entries, *others]))
