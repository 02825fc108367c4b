"""Sweep tables with diverged samples (issue 12 review): quantiles over the finite values with
the left-out samples counted, a divergence printed as ``diverged`` / ``unstable`` (never
``inf``), a footnote that says what ``*`` means, JSON without NaN (null with a reason), and the
report's robustness section the same."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from toolbox.design import load_design
from toolbox.robust import sweep_design
from toolbox.robust.sampling import sample_robot
from toolbox.workflows.run import run_design

ROOT = Path(__file__).resolve().parent.parent
# the seed's wheel-speed PIs, fixed, on robots from 2 g to 1 kg: below about 0.3 kg the wheel
# loops as implemented go unstable and the speed step diverges
SPREAD = """
[uncertainty]
samples = 60
seed = 3
[uncertainty.robot]
mass = { low = 0.002, high = 1.0 }
"""
MARGIN = "wheels.implemented.phase_margin_deg"
SCENARIO = "scenario.max_overshoot_pct"


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    path = tmp_path_factory.mktemp("spread") / "spread.toml"
    path.write_text((ROOT / "designs" / "seed" / "diffdrive_wheel_speed.toml").read_text()
                    + SPREAD)
    design = load_design(path)
    return design, sweep_design(design, search_iterations=1)


def _inverted_cdf(x: np.ndarray, p: float) -> float:
    """The quantile as the smallest sorted value whose rank reaches p n (Hyndman-Fan 1)."""
    x = np.sort(x)
    return float(x[max(0, math.ceil(p * x.size) - 1)])


def test_quantiles_are_over_the_finite_values_and_the_rest_is_counted(swept):
    design, sw = swept
    for name in (MARGIN, SCENARIO):
        r = sw.requirement(name)
        n_bad = int(np.sum(~r.valid))
        assert 0 < n_bad < sw.samples  # the premise: some samples diverge, some do not
        finite = r.values[r.valid & np.isfinite(r.values)]
        for key, p in (("q05", 0.05), ("q50", 0.5), ("q95", 0.95)):
            assert dict(r.quantiles)[key] == _inverted_cdf(finite, p)
        assert r.invalid_count == n_bad and r.finite_count == finite.size
    # cross-view: the unstable samples of the margin are those whose closed loop has an
    # unstable pole (the stability requirement's count)
    stable = sw.requirement("wheels.implemented.stable")
    assert np.array_equal(~sw.requirement(MARGIN).valid, stable.values > 0)
    # a sample counted as diverged does diverge when run alone by check
    i = int(np.flatnonzero(~sw.requirement(SCENARIO).valid)[0])
    alone = run_design(dataclasses.replace(design, robot=sample_robot(
        design.robot, "diffdrive", design.uncertainty, sw.values[i])))
    assert alone.status.reason in ("diverged", "non_finite")


def test_the_table_prints_divergence_as_a_word_and_says_what_the_star_means(swept):
    _, sw = swept
    text = sw.table()
    rows = {line.split()[0]: line for line in text.splitlines() if line.startswith("  ")
            and line.split() and "." in line.split()[0]}
    assert rows[MARGIN].split()[5] == "unstable"
    assert rows[SCENARIO].split()[5] == "diverged"
    assert "inf" not in rows[SCENARIO].split()
    r = sw.requirement(SCENARIO)
    assert f"{r.invalid_count} of {sw.samples} left out: {r.invalid_count} diverged" in text
    assert "worst found*" in text
    star = next(line for line in text.splitlines() if line.strip().startswith("* "))
    assert "local" in star and "lower bound on the true worst case" in star
    assert "diverged:" in text and "unstable:" in text


def test_json_has_no_nan_and_says_why_a_value_is_null(swept):
    _, sw = swept
    doc = sw.to_json()
    json.dumps(doc, allow_nan=False)  # raises on NaN or inf
    reqs = {r["name"]: r for r in doc["requirements"]}
    scen, margin = reqs[SCENARIO], reqs[MARGIN]
    assert scen["worst"] is None and scen["worst_reason"] == "diverged"
    assert margin["worst"] is None and margin["worst_reason"] == "unstable"
    r = sw.requirement(SCENARIO)
    assert scen["non_finite"] == {"count": r.invalid_count, "diverged": r.invalid_count,
                                  "infinite": 0}
    assert scen["quantiles_over"] == r.finite_count
    assert all(v is not None and math.isfinite(v) for v in scen["quantiles"].values())
    if scen.get("worst_found") is None:
        assert scen["worst_found_reason"] in ("diverged", "infinite")
    # the continuous gain margin of a PI on a first-order plant is infinite: a valid value,
    # null in JSON with its reason, left out of the quantiles as infinite
    gm = reqs["wheels.continuous.gain_margin_db"]
    assert gm["worst"] is None and gm["worst_reason"] == "infinite"
    assert gm["non_finite"]["infinite"] == sw.samples
    assert gm["quantiles_reason"] == "no finite values"


def test_the_report_section_says_the_same(swept):
    from toolbox.robust.report import robustness_content

    _, sw = swept
    content = robustness_content(sw)  # the section lays out the sweep it is given
    headers, rows = content.yields
    by_name = {row[0]: dict(zip(headers, row, strict=True)) for row in rows}
    assert by_name[SCENARIO]["worst"] == "diverged"
    assert by_name[MARGIN]["worst"] == "unstable"
    assert re.search(r"\d+ of 60 left out: \d+ diverged", by_name[SCENARIO][headers[9]])
    assert "lower bound on the true worst case" in content.summary
    r = sw.requirement(SCENARIO)
    assert by_name[SCENARIO]["q50"] == dict(r.quantiles)["q50"]
