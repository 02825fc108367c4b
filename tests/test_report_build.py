"""``toolbox report``: pages, results.json, index, cache, failures and atomic writes.

Oracles: the numbers on a page are those of the functions the page claims to show
(``run_design(...).summary()``, the design's own parameters, ``hashlib`` over the file), read
back exactly from the ``data-value`` attributes (``repr`` of the float: equality is exact).
"""

from __future__ import annotations

import base64
import hashlib
import io
import json
import math
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from toolbox import __version__
from toolbox.report.build import build_reports, find_designs, slugs_for
from toolbox.report.cache import input_key

ROOT = Path(__file__).resolve().parent.parent
SEED = ROOT / "designs" / "seed"
FAST = ("diffdrive_wheel_speed", "ackermann_speed")  # the two quickest seed designs


class Tables(HTMLParser):
    """Tables by id: rows of (text, data-value) cells; images' src; section ids; CSP."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, list[list[tuple[str, str | None]]]] = {}
        self.images: list[str] = []
        self.figures: list[str] = []
        self.sections: list[str] = []
        self.csp = ""
        self.urls: list[str] = []
        self._table: str | None = None
        self._cell: list | None = None
        self._value: str | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for name in ("src", "href"):
            if name in a:
                self.urls.append(a[name])
        if tag == "table":
            self._table = a.get("id") or f"anon{len(self.tables)}"
            self.tables[self._table] = []
        elif tag == "tr" and self._table is not None:
            self.tables[self._table].append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell, self._value = [], a.get("data-value")
        elif tag == "img":
            self.images.append(a["src"])
        elif tag == "figure":
            self.figures.append(a.get("data-figure", ""))
        elif tag == "section":
            self.sections.append(a["id"])
        elif tag == "meta" and a.get("http-equiv") == "Content-Security-Policy":
            self.csp = a["content"]

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[self._table][-1].append(("".join(self._cell).strip(), self._value))
            self._cell = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def parse(path: Path) -> Tables:
    p = Tables()
    p.feed(path.read_text(encoding="utf-8"))
    return p


def rows_by_first(table) -> dict[str, list[tuple[str, str | None]]]:
    return {row[0][0]: row[1:] for row in table[1:]}


def copy_designs(folder: Path, names=FAST) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    return [Path(shutil.copy(SEED / f"{n}.toml", folder / f"{n}.toml")) for n in names]


BROKEN = 'name = "broken"\n[robot]\nkind = "diffdrive"\nmass = -1.0\n'


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """One report run over the two fast designs and one broken design (in-process)."""
    base = tmp_path_factory.mktemp("report")
    designs = copy_designs(base / "designs")
    (base / "designs" / "broken.toml").write_text(BROKEN)
    seen = []
    run = build_reports([base / "designs"], base / "out", jobs=1,
                        progress=lambda done, total, e: seen.append((done, total, e.slug)))
    return base, run, seen, designs


def test_layout_index_and_progress(built):
    base, run, seen, _ = built
    out = base / "out"
    assert run.index == out / "index.html"
    assert sorted(e.slug for e in run.entries) == ["ackermann_speed", "broken",
                                                    "diffdrive_wheel_speed"]
    for e in run.entries:
        assert (out / e.slug / "report.html").is_file()
        json.loads((out / e.slug / "results.json").read_text())  # strict JSON
    # progress: once per design, counting up to the total
    assert [(d, t) for d, t, _ in seen] == [(1, 3), (2, 3), (3, 3)]
    index = parse(out / "index.html")
    rows = rows_by_first(index.tables["designs-table"])
    assert set(rows) == {"ackermann_speed", "broken", "diffdrive_wheel_speed"}
    assert rows["broken"][1][0] == "ERROR"
    # the link text is the folder; the name column says the design's name
    assert rows["diffdrive_wheel_speed"][0][0] == "diffdrive_wheel_speed"
    links = [u for u in index.urls if u.endswith("report.html")]
    assert sorted(links) == sorted(f"{e.slug}/report.html" for e in run.entries)
    # no temporary file left behind by the atomic writes
    assert not [p for p in out.rglob(".*") if p.is_file()]


def test_page_is_self_contained(built):
    base, *_ = built
    page = parse(base / "out" / "diffdrive_wheel_speed" / "report.html")
    # the page forbids itself every fetch: what it shows, it holds
    assert page.csp.startswith("default-src 'none'")
    assert all(u.startswith(("data:", "#")) for u in page.urls), page.urls
    assert len(page.images) >= 4
    from matplotlib.image import imread

    for src in page.images:
        assert src.startswith("data:image/png;base64,")
        pixels = imread(io.BytesIO(base64.b64decode(src.split(",", 1)[1])), format="png")
        assert pixels.shape[0] > 100 and pixels.shape[1] > 100
        assert np.ptp(pixels[..., :3]) > 0.5  # not a blank image: it holds dark lines on white
    assert page.sections == ["overview", "robot", "controller", "loops", "simulation",
                             "comparison", "requirements", "robustness", "provenance"]


def test_robot_table_is_the_design(built, seed_designs):
    base, *_ = built
    page = parse(base / "out" / "diffdrive_wheel_speed" / "report.html")
    rows = rows_by_first(page.tables["robot-table"])
    robot = seed_designs["diffdrive_wheel_speed"].robot
    for name in ("mass", "lin_friction", "encoder_wheelbase", "iz", "encoder_ticks"):
        _, nominal, true = rows[name]
        assert float(nominal[1]) == getattr(robot.nominal, name)
        assert float(true[1]) == getattr(robot.true, name)
    assert rows["mass"][0][0] == "kg" and rows["iz"][0][0] == "kg m^2"
    page = parse(base / "out" / "ackermann_speed" / "report.html")
    rows = rows_by_first(page.tables["robot-table"])
    assert float(rows["steering_limit_deg"][1][1]) == pytest.approx(45.0, rel=1e-15)
    assert rows["steering_limit_deg"][0][0] == "deg"


def test_simulation_numbers_are_run_design(built, seed_designs):
    from toolbox.workflows.run import run_design

    base, *_ = built
    for name in FAST:
        page = parse(base / "out" / name / "report.html")
        rows = rows_by_first(page.tables["simulation-summary"])
        # oracle: a second, independent run of the same design (the simulator is deterministic)
        summary = run_design(seed_designs[name]).summary()
        for key, value in summary.items():
            if isinstance(value, float):
                # angles at the page's edge in degrees, under a _deg key
                if key.endswith("_rad") or key == "peak_abs_steering":
                    shown = key[:-4] + "_deg" if key.endswith("_rad") else key + "_deg"
                    assert float(rows[shown][0][1]) == math.degrees(value), key
                    assert rows[shown][1][0] == "deg"
                else:
                    assert float(rows[key][0][1]) == value, key
        results = json.loads((base / "out" / name / "results.json").read_text())
        assert results["simulation"]["summary"]["final_x_m"] == summary["final_x_m"]
    text = (base / "out" / "diffdrive_wheel_speed" / "report.html").read_text()
    assert "encoder mode <b data-encoder>seed</b>" in text


def test_provenance(built):
    base, _, _, designs = built
    results = json.loads((base / "out" / "diffdrive_wheel_speed" / "results.json").read_text())
    prov = results["provenance"]
    design = next(p for p in designs if p.stem == "diffdrive_wheel_speed")
    assert prov["design_sha256"] == hashlib.sha256(design.read_bytes()).hexdigest()
    assert prov["toolbox_version"] == __version__
    assert set(prov["packages"]) >= {"python", "numpy", "casadi", "control", "matplotlib"}
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", prov["date_utc"])
    assert prov["platform"]
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                          text=True).stdout.strip()
    if head:
        assert prov["git_commit"].split("+")[0] == head
    assert results["input_key"] == input_key(design)
    page = parse(base / "out" / "diffdrive_wheel_speed" / "report.html")
    rows = rows_by_first(page.tables["provenance-table"])
    assert rows["design_sha256"][0][0] == prov["design_sha256"]


def test_broken_design_gets_a_page_saying_why(built):
    base, run, _, _ = built
    entry = next(e for e in run.entries if e.slug == "broken")
    assert entry.status == "error"
    text = (base / "out" / "broken" / "report.html").read_text()
    assert 'data-stage="load"' in text
    assert "load failed" in text and "robot" in text  # the DesignError names the key
    results = json.loads((base / "out" / "broken" / "results.json").read_text())
    assert results["failures"]["load"]["stage"] == "load"
    assert results["status"] == "error"


@pytest.fixture
def cheap(monkeypatch):
    """Stage-free pages: for tests of what is redone and kept, not of what a page holds."""
    import toolbox.report.data as data
    import toolbox.report.pages as pages
    from toolbox.report.provenance import provenance

    monkeypatch.setattr(data, "collect", lambda path, slug, key: data.ReportData(
        path=path, slug=slug, key=key, provenance=provenance(path)))
    monkeypatch.setattr(pages, "design_page",
                        lambda d, cache=None: f"<html>{d.slug} {d.key}</html>")


def test_rerun_skips_unchanged_and_force_redoes(tmp_path, cheap):
    designs = copy_designs(tmp_path / "d")
    out = tmp_path / "out"
    first = build_reports(designs, out, jobs=1)
    assert not any(e.skipped for e in first.entries)
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("report.html")}
    second = build_reports(designs, out, jobs=1)
    assert all(e.skipped for e in second.entries)
    assert {p: p.stat().st_mtime_ns for p in out.rglob("report.html")} == stamps
    # a change of the design's content (not of its date) redoes that design only
    designs[0].write_text(designs[0].read_text().replace("kp = 1.0", "kp = 1.5"))
    third = build_reports(designs, out, jobs=1)
    assert [e.skipped for e in third.entries] == [False, True]
    forced = build_reports(designs[1:], out, jobs=1, force=True)
    assert not forced.entries[0].skipped


def test_interrupted_run_leaves_previous_report(tmp_path, cheap, monkeypatch):
    import toolbox.report.build as build
    import toolbox.report.pages as pages

    designs = copy_designs(tmp_path / "d", FAST[:1])
    out = tmp_path / "out"
    build_reports(designs, out, jobs=1)
    page = out / FAST[0] / "report.html"
    before = page.read_bytes()
    designs[0].write_text(designs[0].read_text() + "\n# changed\n")

    def interrupted(data, cache=None):
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(pages, "design_page", interrupted)
        with pytest.raises(KeyboardInterrupt):
            build_reports(designs, out, jobs=1)
    assert page.read_bytes() == before
    assert sorted(p.name for p in (out / FAST[0]).iterdir()) == ["report.html", "results.json"]

    # interrupted while writing: the temporary file goes, the page stays whole
    real = build.write_text
    with monkeypatch.context() as m:
        def half_written(tmp):
            tmp.write_text("<html>half")
            raise KeyboardInterrupt

        import toolbox.outputs as outputs

        real_atomic = outputs.atomic_write
        m.setattr(outputs, "atomic_write", lambda path, write: real_atomic(path, half_written))
        with pytest.raises(KeyboardInterrupt):
            build_reports(designs, out, jobs=1)
    assert page.read_bytes() == before
    assert sorted(p.name for p in (out / FAST[0]).iterdir()) == ["report.html", "results.json"]

    # interrupted between the page and its results: the key is not stored, the next run redoes
    def stop_at_results(path, text):
        if path.name == "results.json":
            raise KeyboardInterrupt
        return real(path, text)

    with monkeypatch.context() as m:
        m.setattr(build, "write_text", stop_at_results)
        with pytest.raises(KeyboardInterrupt):
            build_reports(designs, out, jobs=1)
    assert page.read_bytes() != before  # the new page is in place, whole
    again = build_reports(designs, out, jobs=1)
    assert not again.entries[0].skipped
    assert build_reports(designs, out, jobs=1).entries[0].skipped


def test_index_keeps_earlier_reports(tmp_path, cheap):
    designs = copy_designs(tmp_path / "d")
    out = tmp_path / "out"
    build_reports(designs, out, jobs=1)
    run = build_reports(designs[:1], out, jobs=1)
    assert [e.slug for e in run.entries] == [FAST[0]]
    rows = rows_by_first(parse(out / "index.html").tables["designs-table"])
    assert set(rows) == set(FAST)
    assert rows[FAST[1]][7][0].startswith("earlier run")


def test_find_designs_and_slugs(tmp_path):
    a = copy_designs(tmp_path / "a", FAST[:1])
    b = copy_designs(tmp_path / "b", FAST[:1])
    slugs = slugs_for(a + b)
    assert slugs == {a[0]: f"a-{FAST[0]}", b[0]: f"b-{FAST[0]}"}
    assert find_designs([tmp_path]) == sorted(a + b)
    from toolbox.errors import ToolboxError

    with pytest.raises(ToolboxError, match="does not exist"):
        find_designs([tmp_path / "missing.toml"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ToolboxError, match="no design files"):
        find_designs([tmp_path / "empty"])


def test_command_line(tmp_path, capsys):
    from toolbox.cli import main

    designs = copy_designs(tmp_path / "d", FAST[1:])  # the quickest: one loop
    assert main(["report", str(designs[0]), "--out", str(tmp_path / "out"), "--jobs", "1"]) == 0
    captured = capsys.readouterr()
    assert re.search(rf"^\[1/1\] {FAST[1]}: (pass|fail|unchecked) \(\d+\.\d s(: .*)?\)$",
                     captured.err, re.M), captured.err
    assert captured.out.strip().startswith(str(tmp_path / "out" / "index.html"))
    assert main(["report", str(designs[0]), "--out", str(tmp_path / "out")]) == 0
    assert "unchanged, skipped" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "does not exist" in err


def test_fingerprint_sees_every_number():
    from dataclasses import replace

    from toolbox.controllers.pid import PIDGains
    from toolbox.report.cache import fingerprint

    a = {"gains": PIDGains(1.0, 5.0), "m": np.eye(2)}
    assert fingerprint(a) == fingerprint({"gains": PIDGains(1.0, 5.0), "m": np.eye(2)})
    assert fingerprint(a) != fingerprint({"gains": replace(a["gains"], ki=5.000000000000001),
                                          "m": np.eye(2)})
    one_ulp_more = np.eye(2) * np.nextafter(1.0, 2.0)
    assert fingerprint(a) != fingerprint({"gains": a["gains"], "m": one_ulp_more})
    assert fingerprint(np.eye(2)) != fingerprint(np.eye(2).astype(np.float32))


def test_figure_cache(tmp_path):
    from toolbox.report.cache import FigureCache

    made = []

    def make():
        made.append(1)
        return b"\x89PNG fake", ["clipped: x"]

    cache = FigureCache(tmp_path)
    assert cache.png("loop A", make) == (b"\x89PNG fake", ["clipped: x"])
    # another process reads the PNG and its layout notes
    assert FigureCache(tmp_path).png("loop A", make) == (b"\x89PNG fake", ["clipped: x"])
    assert len(made) == 1
    cache.png("loop B", make)
    assert len(made) == 2
    stale = cache.root / ("0" * 20)
    stale.mkdir()
    cache.prune()
    assert [p.name for p in cache.root.iterdir()] == [cache.folder.name]


@pytest.mark.parametrize("damage", ["truncate", "flip", "notes"])
def test_a_damaged_cached_figure_is_drawn_again_not_embedded(tmp_path, damage):
    """The oracle: the PNG the figure's own drawing gives; a cached file cut short, with one
    byte flipped, or whose notes are garbage is never returned, and is replaced."""
    from toolbox.report.cache import FigureCache

    made = []

    def make():
        made.append(1)
        return b"\x89PNG real picture", []

    cache = FigureCache(tmp_path)
    cache.png("fig", make)
    (png,) = cache.folder.glob("*.png")
    if damage == "truncate":
        png.write_bytes(png.read_bytes()[:5])
    elif damage == "flip":
        data = bytearray(png.read_bytes())
        data[7] ^= 0x01
        png.write_bytes(bytes(data))
    else:
        png.with_suffix(".json").write_text("[")
    assert FigureCache(tmp_path).png("fig", make) == (b"\x89PNG real picture", [])
    assert len(made) == 2
    assert png.read_bytes() == b"\x89PNG real picture"


def test_folders_follow_the_path_and_stay(tmp_path, cheap):
    """Folders from the path below the common folder, always (not only on a clash); a later
    run of one file updates the folder the run of the whole tree made; shared names flagged."""
    designs = tmp_path / "designs"
    a = copy_designs(designs / "seed", FAST[:1])[0]
    b = copy_designs(designs / "compare", FAST[:1])[0]
    c = copy_designs(designs / "compare", FAST[1:])[0]
    out = tmp_path / "out"
    run = build_reports([designs], out, jobs=1)
    assert [e.slug for e in run.entries] == [f"compare-{FAST[1]}", f"compare-{FAST[0]}",
                                             f"seed-{FAST[0]}"]
    assert slugs_for([a, b, c]) == {a: f"seed-{FAST[0]}", b: f"compare-{FAST[0]}",
                                    c: f"compare-{FAST[1]}"}
    again = build_reports([a], out, jobs=1, force=True)
    assert again.entries[0].slug == f"seed-{FAST[0]}"
    assert sorted(p.name for p in out.iterdir() if p.is_dir() and p.name[0] != ".") == \
        sorted([f"seed-{FAST[0]}", f"compare-{FAST[0]}", f"compare-{FAST[1]}"])
    page = parse(out / "index.html")
    rows = rows_by_first(page.tables["designs-table"])
    # a and b are copies of one design: the same name, flagged on both rows and above
    assert "(name shared by 2 designs)" in rows[f"seed-{FAST[0]}"][0][0]
    assert "(name shared by 2 designs)" not in rows[f"compare-{FAST[1]}"][0][0]
    assert 'id="shared-names"' in (out / "index.html").read_text()


def section_text(page: Path, ident: str) -> str:
    text = page.read_text(encoding="utf-8")
    start = text.index(f'<section id="{ident}">')
    return text[start:text.index("</section>", start)]


def test_a_failing_stage_is_stated_and_the_rest_is_shown(tmp_path, monkeypatch):
    import toolbox.workflows.run
    from toolbox.errors import SimulationError

    designs = copy_designs(tmp_path / "d", FAST[1:])
    page = tmp_path / "out" / FAST[1] / "report.html"

    def no_run(design, **kw):
        raise SimulationError("the integrator went to NaN at t = 1.25 s")

    monkeypatch.setattr(toolbox.workflows.run, "run_design", no_run)
    run = build_reports(designs, tmp_path / "out", jobs=1)
    assert run.entries[0].status == "error"
    assert "simulate failed: the integrator went to NaN" in run.entries[0].status_reason
    assert 'data-stage="simulate"' in section_text(page, "simulation")
    assert "robot-table" in section_text(page, "robot")  # the rest of the page is there
    rows = rows_by_first(parse(tmp_path / "out" / "index.html").tables["designs-table"])
    assert rows[FAST[1]][1][0] == "ERROR"


def test_a_missing_or_raising_module_is_not_available(tmp_path, monkeypatch):
    import sys

    designs = copy_designs(tmp_path / "d", FAST[1:])
    page = tmp_path / "out" / FAST[1] / "report.html"
    # as if toolbox.analysis were not there: the import fails, the page says so
    monkeypatch.setitem(sys.modules, "toolbox.workflows.check", None)
    run = build_reports(designs, tmp_path / "out", jobs=1)
    assert run.entries[0].status == "unchecked"
    for ident in ("loops", "requirements"):
        assert "not available: " in section_text(page, ident)
    assert "simulation-summary" in section_text(page, "simulation")
    results = json.loads((tmp_path / "out" / FAST[1] / "results.json").read_text())
    assert results["check"] is None and results["failures"]["check"]["stage"] == "check"


def test_a_check_that_raises_makes_an_error_page(tmp_path, monkeypatch):
    check = pytest.importorskip("toolbox.workflows.check", reason="toolbox.workflows absent")
    from toolbox.errors import DesignError

    def bad(design, result=None, **kwargs):
        raise DesignError(str(design.path), "requirements.scenario.settling_time_s",
                          "applies to speed scenarios")

    monkeypatch.setattr(check, "check_design", bad)
    designs = copy_designs(tmp_path / "d", FAST[1:])
    run = build_reports(designs, tmp_path / "out", jobs=1)
    assert run.entries[0].status == "error"
    assert run.entries[0].status_reason.startswith("check failed: ")
    assert "requirements.scenario.settling_time_s" in run.entries[0].status_reason
    page = tmp_path / "out" / FAST[1] / "report.html"
    assert "not available: " in section_text(page, "requirements")


def test_a_report_analyses_each_design_once(tmp_path, monkeypatch):
    """The page draws from the check: each design's loops are built once and analysed once,
    its sweep evaluated once (the robustness section reuses the check's samples), whatever
    the stages (a speed loop, an MPC comparison, a robust design). The oracle is a count of
    the calls, with the analysis cache emptied first."""
    import sys

    import toolbox.analysis.loop_analysis as loop_analysis
    import toolbox.analysis.loops as loops_module
    import toolbox.robust.sweep as sweep_module

    loop_analysis._ANALYSED.store.clear()
    built: dict[str, int] = {}
    analysed: list[int] = []
    swept: dict[str, int] = {}
    real_loops, real_analyse, real_sweep = (loops_module.design_loops, loop_analysis._analyse,
                                            sweep_module.sweep_design)

    def counting_loops(design, *args, **kwargs):
        built[design.path.name] = built.get(design.path.name, 0) + 1
        return real_loops(design, *args, **kwargs)

    def counting_analyse(loops):
        analysed.append(1)
        return real_analyse(loops)

    def counting_sweep(design, *args, **kwargs):
        swept[design.path.name] = swept.get(design.path.name, 0) + 1
        return real_sweep(design, *args, **kwargs)

    import toolbox.figures
    import toolbox.report.figures

    real_finish = toolbox.figures.finish
    for module in [m for name, m in sys.modules.items() if name.startswith("toolbox")]:
        if getattr(module, "design_loops", None) is real_loops:
            monkeypatch.setattr(module, "design_loops", counting_loops)
        if getattr(module, "finish", None) is real_finish:  # no layout: the data is tested
            monkeypatch.setattr(module, "finish", lambda fig: fig)
    tiny = base64.b64decode("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAAAAAA6fptVAAAACklEQVR4nGNgAAAAAgAB"
                            "4iG8MwAAAABJRU5ErkJggg==")  # a 1 x 1 PNG in place of each figure
    monkeypatch.setattr(toolbox.report.figures, "render", lambda fig, dpi=0: (tiny, []))
    monkeypatch.setattr(loop_analysis, "_analyse", counting_analyse)
    monkeypatch.setattr(sweep_module, "sweep_design", counting_sweep)
    robust = tmp_path / "ackermann_point_robust.toml"  # 40 robots: the same stages
    robust.write_text((ROOT / "designs" / "robust" / "ackermann_point_robust.toml").read_text()
                      .replace("samples = 500", "samples = 40"))
    paths = [SEED / "diffdrive_wheel_speed.toml",
             ROOT / "designs" / "compare" / "ackermann_polar.toml", robust]
    run = build_reports(paths, tmp_path / "out", jobs=1)
    assert [e.status for e in run.entries[:2]] == ["pass"] * 2
    assert run.entries[2].status in ("pass", "fail")  # 40 robots may miss a minimum yield
    assert built == {p.name: 1 for p in paths}
    assert len(analysed) == 3
    assert swept == {"ackermann_point_robust.toml": 1}
    page = (tmp_path / "out" / run.entries[2].slug / "report.html").read_text()
    assert 'id="robust-yield-table"' in page and 'id="requirements-table"' in page


def test_mixed_absolute_relative_and_linked_paths_give_one_report(tmp_path, cheap,
                                                                 monkeypatch):
    """``toolbox report /abs/a.toml rel/b.toml link/c.toml``: one run, one index listing all
    three, and every later run into the folder works too (it exited 3 for good before)."""
    designs = copy_designs(tmp_path / "d")
    (tmp_path / "link").symlink_to(tmp_path / "d")
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    paths = [designs[0].resolve(), Path("d") / designs[1].name]
    first = build_reports(paths, out, jobs=1)
    assert len(first.entries) == 2 and first.index.is_file()
    again = build_reports([Path("link") / designs[0].name, designs[1].resolve()], out, jobs=1,
                          force=True)
    assert {e.slug for e in again.entries} == {e.slug for e in first.entries}
    index = (out / "index.html").read_text()
    assert all(e.slug in index for e in first.entries)
