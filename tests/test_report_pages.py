"""Pages as a person sees them (headless Chromium) and as numbers (``check``, ``compare``).

One report run, in parallel worker processes, of every shipped design (among them a design with
requirements and an infinite margin, the Ackermann speed loop, and a design with an MPC and five
loops); the tests read it: every figure of every page audited for clipped and overlapping texts
(``figures.text_problems``, recorded at drawing time), every page opened in Chromium at
1400 px for horizontal overflow and for "NaN" in its visible text.

In the browser: no console message and no error event (script errors, failed loads,
Content-Security-Policy violations: a page that fetches anything breaks its own CSP), every
figure decoded (naturalWidth > 0, and the size the page states), the sections and the
requirements table present; a screenshot is written for the record.

How: a copy of each page gets one probe script before its CSP, so the page's own policy is
unchanged; the probe records errors and image states into the DOM at ``load``, and Chromium's
``--dump-dom`` returns it. Chromium's console log (``--enable-logging=stderr``) is read as well.
"""

from __future__ import annotations

import itertools
import json
import math
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from test_report_build import parse, rows_by_first

from toolbox.report.build import build_reports

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (Debian: apt-get install -y chromium)")

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--hide-scrollbars", "--enable-logging=stderr", "--v=0")

PROBE = """<script>(function(){
var errors=[];
window.addEventListener('error',function(e){var t=e.target;
 errors.push(t&&t!==window?'load error: '+(t.tagName||'')+' '+String(t.src||t.href||'').slice(0,80)
 :'script error: '+e.message)},true);
document.addEventListener('securitypolicyviolation',function(e){
 errors.push('csp: '+e.violatedDirective+' '+e.blockedURI)});
['error','warn','log','info'].forEach(function(k){var f=console[k];
 console[k]=function(){errors.push('console.'+k+': '+Array.from(arguments).join(' '));
 return f.apply(console,arguments)}});
window.addEventListener('load',function(){
 var imgs=Array.from(document.images).map(function(i){return {w:i.naturalWidth,h:i.naturalHeight,
  complete:i.complete,attr_w:+i.getAttribute('width'),alt:i.alt}});
 var svgs=Array.from(document.querySelectorAll('svg')).map(function(s){
  var r=s.getBoundingClientRect();return {w:r.width,h:r.height}});
 Array.from(document.querySelectorAll('details')).forEach(function(d){d.open=true});
 var text=document.body.innerText;
 var out={errors:errors,images:imgs,svgs:svgs,title:document.title,
  overflow:document.documentElement.scrollWidth-document.documentElement.clientWidth,
  nan:(text.match(/\\bNaN\\b|\\bnan\\b/g)||[]).length,
  figures:document.querySelectorAll('figure').length,
  sections:Array.from(document.querySelectorAll('section')).map(function(s){return s.id}),
  requirements_rows:(function(){var t=document.getElementById('requirements-table');
   return t?t.querySelectorAll('tbody tr').length:-1})(),
  links:Array.from(document.querySelectorAll('a[href]')).map(function(a){
   return a.getAttribute('href')})};
 var p=document.createElement('pre');p.id='__probe__';p.textContent=JSON.stringify(out);
 document.body.appendChild(p)});
})();</script>"""


SPEED = ROOT / "designs" / "seed" / "ackermann_speed.toml"  # requirements, an infinite margin
MPC = ROOT / "designs" / "compare" / "diffdrive_point.toml"  # an MPC and five loops


def check_design(design):
    from toolbox.workflows.check import check_design as check

    return check(design)


def analysis_available() -> bool:
    try:
        import toolbox.workflows.check  # noqa: F401
    except ImportError:
        return False
    return True


needs_check = pytest.mark.skipif(not analysis_available(),
                                 reason="toolbox.workflows.check is not in this tree")


SHIPPED = ROOT / "designs"


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    """(out, run) of one parallel report run over every shipped design."""
    out = tmp_path_factory.mktemp("pages") / "reports"
    return out, build_reports([SHIPPED], out, jobs=2)


@pytest.fixture(scope="module")
def folders(reports):
    out, run = reports
    return {Path(e.design_file).resolve(): out / e.slug for e in run.entries}


def test_parallel_run_is_complete_and_right(reports):
    from toolbox.design import load_design
    from toolbox.workflows.run import run_design

    out, run = reports
    slugs = {Path(e.design_file).resolve(): e.slug for e in run.entries}
    assert slugs[MPC.resolve()] == "compare-diffdrive_point"
    assert slugs[SPEED.resolve()] == "seed-ackermann_speed"
    assert not any(e.skipped for e in run.entries)
    assert all(e.status == "pass" for e in run.entries), [e.status_reason for e in run.entries]
    entries = {Path(e.design_file).resolve(): e for e in run.entries}
    for path in (MPC, SPEED):
        entry = entries[path.resolve()]
        # oracle: the same design simulated here, in this process
        summary = run_design(load_design(path)).summary()
        rows = rows_by_first(parse(out / entry.slug / "report.html").tables["simulation-summary"])
        for key, value in summary.items():
            if isinstance(value, float) and not (key.endswith("_rad") or "steering" in key):
                assert float(rows[key][0][1]) == value, key


def test_every_figure_of_every_page_has_its_texts_inside_and_apart(reports):
    """The audit ran on every figure as it was drawn: none has a text cut by its edge or two
    text blocks on one another (the audit itself is tested in test_report_figures)."""
    out, run = reports
    checked = 0
    for entry in run.entries:
        text = (out / entry.slug / "report.html").read_text(encoding="utf-8")
        figures = re.findall(r"<figure data-figure=\"([^\"]+)\"([^>]*)>", text)
        assert figures, entry.slug
        for name, attrs in figures:
            assert "data-layout-problems" not in attrs, (entry.slug, name, attrs)
        checked += len(figures)
    assert checked > 15 * 5


def test_index_shows_status_worst_margin_and_final_error(reports):
    out, run = reports
    rows = rows_by_first(parse(out / "index.html").tables["designs-table"])
    assert set(rows) == {e.slug for e in run.entries}
    for e in run.entries:
        row = rows[e.slug]
        assert row[0][0] == e.name and row[1][0] == "PASS"
        assert (row[2][0].startswith("PM ") and " dB (" in row[2][0]) or row[2][0].endswith("GM ∞")
        assert row[3][0].endswith(("m to the target", "speed error")), row[3][0]
        assert (out / e.slug / "report.html").is_file()


def test_step_table_holds_the_numbers_the_figure_draws(reports):
    """The step table's linear-prediction column is what ``step_info`` gives on the prediction
    (the figure draws the same StepInfo: test_analysis_plots)."""
    from toolbox.analysis import step_figure
    from toolbox.analysis.loops import design_loops
    from toolbox.design import load_design

    out, run = reports
    entry = next(e for e in run.entries if e.slug == "seed-ackermann_speed")
    design = load_design(SPEED)
    channels = step_figure.step_data(design_loops(design)["speed"], design)
    rows = rows_by_first(parse(out / entry.slug / "report.html").tables["step-speed"])
    info = channels[0].linear_info
    assert float(rows["rise time 10-90 %"][1][1]) == info.rise_time_s
    assert float(rows["settling time 2 %"][1][1]) == info.settling_time_s
    assert float(rows["overshoot"][1][1]) == info.overshoot_pct
    assert float(rows["step amplitude"][1][1]) == design.reference.v


def chromium(tmp: Path, *args: str) -> subprocess.CompletedProcess:
    import tempfile

    profile = Path(tempfile.mkdtemp(prefix="profile", dir=tmp))  # one each: runs may overlap
    return subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *args],
                          capture_output=True, text=True, timeout=120)


def open_in_browser(page: Path, tmp: Path) -> tuple[dict, list[str]]:
    """(what the probe saw, Chromium's console lines) for ``page``."""
    probed = page.with_name(f"probed-{page.name}")
    text = page.read_text(encoding="utf-8")
    assert text.count("<head>") == 1
    probed.write_text(text.replace("<head>", "<head>" + PROBE), encoding="utf-8")
    done = chromium(tmp, "--virtual-time-budget=10000", "--window-size=1400,900", "--dump-dom",
                    probed.as_uri())
    match = re.search(r'<pre id="__probe__">(.*?)</pre>', done.stdout, re.S)
    assert match, f"the probe did not report; chromium said:\n{done.stderr[-2000:]}"
    import html

    probe = json.loads(html.unescape(match.group(1)))
    console = [ln for ln in done.stderr.splitlines() if "CONSOLE" in ln]
    probed.unlink()
    return probe, console


def screenshot(page: Path, shot: Path, tmp: Path, height: int) -> None:
    chromium(tmp, f"--screenshot={shot}", f"--window-size=1300,{height}", page.as_uri())
    assert shot.is_file() and shot.stat().st_size > 10_000
    from matplotlib.image import imread

    pixels = imread(shot)
    assert pixels.shape[:2] == (height, 1300)
    assert pixels[..., :3].std() > 0.05  # not a blank screen


@needs_chromium
def test_index_and_design_page_in_chromium(reports, tmp_path):
    out, run = reports
    entry = next(e for e in run.entries if e.slug == "compare-diffdrive_point")
    page = out / entry.slug / "report.html"

    index, console = open_in_browser(out / "index.html", tmp_path)
    assert index["errors"] == [] and console == []
    assert index["title"] == "Design reports"
    assert f"{entry.slug}/report.html" in index["links"]
    screenshot(out / "index.html", tmp_path / "index.png", tmp_path, 700)

    probe, console = open_in_browser(page, tmp_path)
    assert probe["errors"] == [], probe["errors"]
    assert console == [], console
    assert probe["title"] == f"Design report: {entry.name}"
    assert probe["sections"] == ["overview", "robot", "controller", "loops", "simulation",
                                 "comparison", "requirements", "robustness", "provenance"]
    # every figure decoded, at the size the page states
    assert probe["figures"] >= 4
    assert len(probe["images"]) + len(probe["svgs"]) == probe["figures"]
    for img in probe["images"]:
        assert img["complete"] and img["w"] > 0 and img["h"] > 0, img
        assert img["w"] == img["attr_w"], img
    for svg in probe["svgs"]:
        assert svg["w"] > 0 and svg["h"] > 0, svg
    if analysis_available():
        assert probe["requirements_rows"] > 0, "no requirements table"
    else:
        assert probe["requirements_rows"] == -1
    screenshot(page, tmp_path / "design.png", tmp_path, 3000)


@needs_chromium
def test_every_page_fits_1400_px_and_shows_no_nan(reports, tmp_path):
    """At 1400 px, with every section unfolded: no horizontal overflow, no "NaN" or "nan" in
    the visible text (a metric that does not apply reads n/a). The design pages are laid out
    in one Chromium run: their bodies one after another under the pages' own head (the same
    stylesheet), so that any page that overflows makes the whole overflow; the index alone."""
    out, run = reports
    index, _ = open_in_browser(out / "index.html", tmp_path)
    heads, bodies = set(), []
    for e in run.entries:
        text = (out / e.slug / "report.html").read_text(encoding="utf-8")
        head = re.search(r"<head>.*</head>", text, re.S).group(0)
        heads.add(re.sub(r"<title>.*?</title>", "", head, flags=re.S))
        body = re.search(r"<body[^>]*>(.*)</body>", text, re.S).group(1)
        bodies.append(f'<div data-page="{e.slug}">{body}</div>')
    assert len(heads) == 1  # one stylesheet and policy for every design page
    combined = out / "all-pages.html"
    combined.write_text(f"<!DOCTYPE html><html>{heads.pop()}<body>{''.join(bodies)}</body>"
                        "</html>", encoding="utf-8")
    pages, _ = open_in_browser(combined, tmp_path)
    combined.unlink()
    for what, probe in (("index", index), ("design pages", pages)):
        assert probe["errors"] == [], (what, probe["errors"])
        assert probe["overflow"] <= 0, (what, probe["overflow"])
        assert probe["nan"] == 0, what
    assert pages["figures"] == sum(len(parse(out / e.slug / "report.html").figures)
                                   for e in run.entries)


@needs_chromium
def test_probe_sees_overflow_and_nan(tmp_path):
    """The probe is not blind to what the test above checks."""
    from toolbox.report.html import page as shell

    page = tmp_path / "wide.html"
    page.write_text(shell("wide", "wide", '<p style="width:2000px">x</p><p>value NaN</p>'),
                    encoding="utf-8")
    probe, _ = open_in_browser(page, tmp_path)
    assert probe["overflow"] > 0 and probe["nan"] == 1


@needs_chromium
def test_probe_detects_broken_pages(tmp_path):
    """The probe is not blind: a fetch, a bad image and a console message are all reported."""
    from toolbox.report.html import page as shell

    page = tmp_path / "bad.html"

    body = ('<figure><img src="data:image/png;base64,AAAA" width="10"></figure>'
            '<figure><img src="https://example.invalid/x.png" width="10"></figure>')
    page.write_text(shell("bad", "bad", body), encoding="utf-8")
    probe, console = open_in_browser(page, tmp_path)
    assert any("Content Security Policy" in line for line in console), console
    assert [i["w"] for i in probe["images"]] == [0, 0]
    assert any(e.startswith("csp: img-src") for e in probe["errors"])
    assert sum(e.startswith("load error: IMG") for e in probe["errors"]) == 2
    assert probe["requirements_rows"] == -1


# ---- the numbers are check's and compare's -------------------------------------------------
def value(c) -> float:
    """A cell's number; a crossover that does not exist reads "none" and counts as NaN."""
    if c[1] is None and c[0] == "none":
        return math.nan
    return float(c[1])


def same(a: float, b: float) -> bool:
    """Equal, or both NaN (a margin that does not exist, e.g. no phase crossover)."""
    return a == b or (math.isnan(a) and math.isnan(b))


def as_json(obj):
    """``obj`` through JSON (numpy scalars as their Python values), as results.json holds it."""
    return json.loads(json.dumps(obj, default=lambda o: o.item()))


def wall_clock(metric: str) -> bool:
    """Metrics measured with a clock (solver and step times, deadline misses) differ per run."""
    return ("time" in metric and metric.endswith("_ms")) or metric == "deadline_misses"


@needs_check
def test_requirements_table_is_check(folders, shipped_checks):
    for path, folder in folders.items():
        check = shipped_checks[path]
        page = parse(folder / "report.html")
        rows = page.tables["requirements-table"][1:]
        assert [r[0][0] for r in rows] == [r.name for r in check.requirements]
        for row, req in zip(rows, check.requirements, strict=True):
            assert same(value(row[1]), float(req.value))
            assert value(row[3]) == float(req.limit)
            assert row[4][0] == req.unit
            assert row[5][0] == ("PASS" if req.passed else "FAIL")
        results = json.loads((folder / "results.json").read_text())
        assert results["status"] == ("pass" if check.passed else "fail")
        # results.json holds check's own JSON (non-finite values as check writes them: None)
        assert results["check"] == as_json(check.to_json())


@needs_check
def test_margin_tables_are_check(folders, shipped_checks):
    """Every margin row holds check's number; the 2x2 loop's disk rows say which disk margin
    they are (multivariable or loop-at-a-time) and derive from its own alpha."""
    from toolbox.analysis.margins import disk_gain_phase

    for path, folder in folders.items():
        check = shipped_checks[path]
        page = parse(folder / "report.html")
        for name, analysis in check.loops.items():
            rows = rows_by_first(page.tables[f"margins-{name}"])
            mimo = analysis.loop_at_a_time_disk_margin is not None
            for col, ms in ((0, analysis.continuous), (1, analysis.implemented)):
                for key, start in (("gain_margin_db", "gain margin"),
                                   ("phase_margin_deg", "phase margin"),
                                   ("delay_margin_s", "delay margin [s]"),
                                   ("modulus_margin", "modulus margin")):
                    label = next(lb for lb in rows if lb.startswith(start))
                    assert same(value(rows[label][col]), float(getattr(ms, key))), (name, key)
                    assert label.endswith("(worst loop-at-a-time view)") == mimo
                if mimo:
                    assert value(rows["disk margin α, multivariable, both wheels at once"][col]) \
                        == ms.disk_margin
                    lat = analysis.loop_at_a_time_disk_margin[col]
                    assert value(rows["disk margin α, loop-at-a-time, worst wheel"][col]) == lat
                    gm, _ = disk_gain_phase(lat)
                    assert same(value(rows["disk gain margin [dB], loop-at-a-time, worst wheel"]
                                      [col]), gm)
                else:
                    assert value(rows["disk margin α"][col]) == ms.disk_margin
            ok = analysis.check_continuous.ok, analysis.check_implemented.ok
            got = tuple(c[0] == "PASS" for c in rows["self-check (independent recomputation)"])
            assert got == ok


def test_comparison_table_is_compare(folders):
    """The table holds compare's numbers (angles in degrees), leaves out what does not apply
    (odometry of a car, NaN for both) and charges only the MPC with the MPC's limits."""
    # the comparison here runs as the report's workers run it: a short run, so jit = "auto"
    # compiles nothing (docs/commands.md) and the numbers are equal, not close
    compare = pytest.importorskip("toolbox.workflows.compare", reason="workflows absent")
    from toolbox.design import load_design
    from toolbox.report.comparison_section import LIMIT_METRICS

    for path in (MPC, ROOT / "designs" / "compare" / "ackermann_polar.toml"):
        design = load_design(path)
        comparison = compare.compare_design(design)
        table = parse(folders[path.resolve()] / "report.html").tables["comparison-table"]
        assert [c[0] for c in table[0]][2:] == list(comparison.metrics)
        rows = {r[0][0].split(" (")[0]: r[1:] for r in table[1:]}
        shown = 0
        for col, run in enumerate(comparison.metrics):
            for metric, expected in comparison.metrics[run].items():
                label = (metric.rsplit("_", 1)[0] if metric.endswith(
                    ("_s", "_m", "_rad", "_Nm", "_ms", "_pct")) else metric).replace("_", " ")
                if ("odometry" in metric and design.kind != "diffdrive") or all(
                        math.isnan(comparison.metrics[r].get(metric, math.nan))
                        for r in comparison.metrics):
                    assert label not in rows, metric
                    continue
                cell_ = rows[label][1 + col]
                shown += 1
                if metric in LIMIT_METRICS and run != "mpc":
                    assert cell_[0] == "n/a"
                elif wall_clock(metric):
                    assert math.isnan(expected) or value(cell_) >= 0.0, (run, metric)
                elif metric.endswith("_rad"):
                    assert rows[label][0][0] == "deg"
                    assert same(value(cell_), math.degrees(expected)), metric
                else:
                    assert same(value(cell_), expected), (run, metric)
        assert shown > 10


@needs_check
def test_every_loop_has_its_figures(folders, shipped_checks):
    from toolbox.analysis.loops import design_loops
    from toolbox.design import load_design
    from toolbox.report.loop_section import same_loop

    for path, folder in folders.items():
        design = load_design(path)
        text = (folder / "report.html").read_text()
        names = parse(folder / "report.html").figures
        assert {"path", "speeds", "commands"} <= set(names)
        assert ("odometry" in names) == (design.kind == "diffdrive")
        loops = design_loops(design)
        shown: list[str] = []
        for name in shipped_checks[path].loops:
            expected = {f"{name}-{f}" for f in ("bode", "root_locus", "nyquist")}
            first = next((o for o in shown if same_loop(loops[o], loops[name])), None)
            if first is None:
                shown.append(name)
                assert expected <= set(names), name
            else:  # the same loop as an earlier one: one set of figures, and a pointer to it
                assert not expected & set(names)
                assert f'data-same-as="{first}"' in text
        assert ("wheels-step" in names) == (design.kind == "diffdrive")
        assert ("speed-step" in names) == (design.kind == "ackermann")
        if design.mpc is not None:
            assert {"compare-xy", "compare-time"} <= set(names)


def test_root_locus_goal_region_comes_from_the_pole_requirements():
    from toolbox.design import load_design
    from toolbox.report.loop_section import goals_for

    design = load_design(ROOT / "designs/designed/ackermann_speed_rootlocus.toml")
    assert goals_for(design, "speed") == {"zeta": 0.65, "wn": 3.5}
    assert goals_for(load_design(ROOT / "designs/seed/ackermann_speed.toml"), "speed") is None


# ---- captions and unstable loops -------------------------------------------------------------
PREPOSITIONS = {"of", "with", "in", "on", "at", "for", "to", "by", "from", "over"}
ARTICLES = {"the", "a", "an"}
CONJUNCTIONS = {"and", "or"}


def caption_problems(caption: str) -> list[str]:
    """Doubled words ("the the"); a word left out between two small words ("of with",
    "the and", "and or": an article or a preposition needs its noun, two conjunctions a word
    between them); a preposition or an article before punctuation or at the end ("plot of.");
    empty brackets."""
    words = re.findall(r"[A-Za-z]+|[^\sA-Za-z]", caption)
    out = []
    for a, b in itertools.pairwise(words):
        la, lb = a.lower(), b.lower()
        if la == lb and la.isalpha():
            out.append(f"doubled {a!r}")
        elif (la in ARTICLES and lb in ARTICLES | PREPOSITIONS | CONJUNCTIONS) or \
                (la in PREPOSITIONS and lb in PREPOSITIONS | CONJUNCTIONS) or \
                (la in CONJUNCTIONS and lb in CONJUNCTIONS):
            out.append(f"{a} {b}")
        elif la in ARTICLES | PREPOSITIONS and b in ",.;:)":
            out.append(f"{a}{b}")
    if words and words[-1].lower() in ARTICLES | PREPOSITIONS:
        out.append(f"ends in {words[-1]!r}")
    if re.search(r"\(\s*\)", caption):
        out.append("empty brackets")
    return out


def test_caption_checker_finds_the_nyquist_caption_of_old():
    assert caption_problems("speed: Nyquist plot of with the critical point -1.") == \
        ["of with"]
    assert caption_problems("the the plot") and caption_problems("a plot of.") and \
        caption_problems("margins () marked") and caption_problems("marked as the")
    assert caption_problems("Bode plot of the loop, continuous (solid) and as implemented "
                            "(dashed), gain and phase margins marked.") == []


def captions(page: str) -> dict[str, str]:
    import html as html_

    return {name: html_.unescape(text) for name, text in re.findall(
        r'<figure data-figure="([^"]+)"[^>]*>.*?<figcaption>(.*?)</figcaption>', page, re.S)}


def test_every_caption_of_every_page_reads_whole(reports):
    """No word doubled or left out in any figure caption of any shipped design's page (the
    Nyquist caption read "Nyquist plot of with the critical point -1")."""
    out, run = reports
    seen = 0
    for entry in run.entries:
        for name, caption in captions((out / entry.slug / "report.html").read_text()).items():
            assert caption_problems(caption) == [], (entry.slug, name, caption)
            seen += 1
    assert seen > 15 * 5


@pytest.fixture(scope="module")
def unstable_page(tmp_path_factory):
    """The page of the seed Ackermann speed design with kp = 400: its implemented loop is
    unstable (a closed-loop pole at z = -1.00009), the torque limit keeps the run bounded."""
    folder = tmp_path_factory.mktemp("unstable")
    text = SPEED.read_text()
    assert "\nkp = 2.0\n" in text
    (folder / "designs").mkdir()
    path = folder / "designs" / "unstable_speed.toml"
    path.write_text(text.replace("\nkp = 2.0\n", "\nkp = 400.0\n", 1))
    run = build_reports([folder / "designs"], folder / "reports", jobs=1)
    (entry,) = run.entries
    return path, folder / "reports" / entry.slug / "report.html"


@needs_check
def test_an_unstable_loop_reads_unstable_wherever_a_margin_would_be(unstable_page):
    from toolbox.design import load_design

    path, page_path = unstable_page
    check = check_design(load_design(path))
    la = check.loops["speed"]
    assert la.continuous.stable and not la.implemented.stable  # the case this test is about
    page = parse(page_path)
    rows = rows_by_first(page.tables["margins-speed"])
    margin_rows = [label for label in rows if "margin" in label and "self-check" not in label]
    assert len(margin_rows) >= 6
    for label in margin_rows:
        assert rows[label][1][0] == "unstable", label  # as implemented: no number, inf or nan
        assert rows[label][0][0] != "unstable", label  # continuous: stable, its numbers
    assert rows["gain crossover [rad/s]"][0][0] == "2000"  # frequencies are not margins
    reqs = {r[0][0]: r for r in page.tables["requirements-table"][1:]}
    for r in check.requirements:
        assert (reqs[r.name][1][0] == "unstable") == r.unstable, r.name
    assert any(r.unstable for r in check.requirements)
    caps = captions(page_path.read_text())
    for fig in ("bode", "root_locus", "nyquist", "step"):
        caption = caps[f"speed-{fig}"]
        assert "The closed loop is UNSTABLE (as implemented): it has no margins." in caption
        assert caption_problems(caption) == [], caption


@needs_check
def test_unstable_figures_say_so_in_their_titles_and_mark_no_margin(unstable_page):
    from toolbox.analysis import plots, step_figure
    from toolbox.analysis.loops import design_loops
    from toolbox.design import load_design
    from toolbox.figures import text_problems

    path, _ = unstable_page
    design = load_design(path)
    loop = design_loops(design)["speed"]
    assert plots.unstable_bases(loop) == ("as implemented",)
    figures = {"bode": plots.bode_figure(loop), "root_locus": plots.root_locus_figure(loop),
               "nyquist": plots.nyquist_figure(loop),
               "step": step_figure.step_figure(loop, design)}
    for name, fig in figures.items():
        titles = " ".join(t.get_text() for t in fig.findobj(
            lambda a: hasattr(a, "get_text")) if t.get_text())
        assert "closed loop UNSTABLE (as implemented)" in titles.replace("\n", " "), name
        assert text_problems(fig) == [], name
    ax_m, ax_p = figures["bode"].axes
    legend = " ".join(t.get_text() for ax in (ax_m, ax_p) for t in ax.get_legend().get_texts())
    assert "implemented: closed loop UNSTABLE, no margins" in legend
    assert "(implemented)" not in legend  # no GM / PM entry of the unstable basis
    assert "PM 90.0 deg at 2000 rad/s (continuous)" in legend  # the stable one keeps its own
    for fig in figures.values():
        fig.clear()
