"""The robustness section's content (tables and figures for ``toolbox report``)."""

from __future__ import annotations

from pathlib import Path

from toolbox.design import load_design
from toolbox.robust.report import report_sweep, robustness_content

ROOT = Path(__file__).resolve().parent.parent


def test_content_has_the_yield_table_worst_parameters_sensitivity_and_figures(tmp_path):
    text = (ROOT / "designs" / "robust" / "ackermann_point_robust.toml").read_text()
    text = text.replace("samples = 500", "samples = 40").replace("duration = 10.0",
                                                                   "duration = 2.0")
    path = tmp_path / "a.toml"
    path.write_text(text)
    content = robustness_content(report_sweep(load_design(path)))
    headers, rows = content.yields
    assert headers[:3] == ("requirement", "limit", "yield")
    assert [r[0] for r in rows][1] == "speed.implemented.gain_margin_db"
    w_headers, w_rows = content.worst
    assert w_headers == ("requirement", "sample", "mass", "lin_friction", "traction_radius",
                         "wheelbase")
    assert all(len(r) == len(w_headers) for r in w_rows)
    assert "S1" in content.sensitivity[1][0][1]
    assert "lower bound on the true worst case" in content.summary
    hist = content.figures["histograms"]
    titles = [ax.get_title() for ax in hist.axes if ax.get_visible()]
    assert any("speed.implemented.phase_margin_deg" in t for t in titles)
    # the limit is drawn: a vertical line at the requirement's limit on its histogram
    ax = next(a for a in hist.axes if "phase_margin_deg" in a.get_title())
    xs = {round(float(line.get_xdata()[0]), 9) for line in ax.get_lines()}
    assert 80.0 in xs
