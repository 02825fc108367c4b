"""The [uncertainty] and [requirements.robust] sections, and how samples are drawn."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolbox.design import load_design
from toolbox.design.uncertainty_section import Distribution
from toolbox.errors import DesignError
from toolbox.robust.sampling import draw, unit_samples

ROOT = Path(__file__).resolve().parent.parent
LINE = ROOT / "designs" / "robust" / "diffdrive_line_robust.toml"


def _with(tmp_path, old: str, new: str, base: Path = LINE) -> Path:
    text = base.read_text()
    assert old in text
    path = tmp_path / "d.toml"
    path.write_text(text.replace(old, new))
    return path


def test_shipped_section_loads():
    d = load_design(LINE)
    u = d.uncertainty
    assert u.samples == 500 and u.seed == 2026
    assert u.keys[0] == "mass" and "com_offset_y" in u.keys
    mass = u.parameters[0]
    assert mass.distribution.kind == "uniform"
    assert (mass.distribution.low, mass.distribution.high) == pytest.approx((0.7, 1.3))
    ticks = u.parameters[u.keys.index("encoder_ticks")].distribution
    assert ticks.integer and ticks.box == (1024, 4096)
    assert d.robust.min_yield == 0.85
    assert d.robust.per_requirement == (("scenario.odometry_error_m", 0.99),)


@pytest.mark.parametrize(("old", "new", "message"), [
    ("mass = { rel = 0.3 }", "mas = { rel = 0.3 }",
     r"uncertainty\.robot\.mas is not an uncertain parameter .*did you mean 'mass'"),
    ("mass = { rel = 0.3 }", "mass = 0.3", r"uncertainty\.robot\.mass must be an inline table"),
    ("mass = { rel = 0.3 }", "mass = { rel = -0.3 }", r"uncertainty\.robot\.mass\.rel must be > 0"),
    ("mass = { rel = 0.3 }", "mass = { low = 2.0, high = 1.0 }",
     r"uncertainty\.robot\.mass\.high must be above low"),
    ("mass = { rel = 0.3 }", "mass = { low = -1.0, high = 1.0 }",
     r"uncertainty\.robot\.mass\.low gives robot\.mass values that must be > 0"),
    ("mass = { rel = 0.3 }", "mass = { mean = 1.0, sd = 0.1 }",
     r"uncertainty\.robot\.mass\.std is required"),
    ("mass = { rel = 0.3 }", "mass = { mean = -1.0, std = 0.1 }",
     r"uncertainty\.robot\.mass\.mean must be a physical value of robot\.mass \(> 0\)"),
    ("mass = { rel = 0.3 }", "mass = { mean = 1.0, std = 0.1, skew = 1 }",
     r"uncertainty\.robot\.mass\.skew is not a known key"),
    ("com_offset_x = { mean = 0.0, std = 0.02 }", "com_offset_x = { rel = 0.1 }",
     r"uncertainty\.robot\.com_offset_x\.rel needs a nonzero value"),
    ("encoder_ticks = { low = 1024, high = 4096 }", "encoder_ticks = { low = 1024.5, high = 4096 }",
     r"whole number"),
    ("samples = 500", "samples = 0", r"uncertainty\.samples must be >= 1"),
    ("[uncertainty.robot]", "[uncertainty.loop]\ncompute_delay_sample = { low = 0, high = 2 }"
     "\n[uncertainty.robot]", r"uncertainty\.loop\.compute_delay_sample is not a loop "
     r"parameter \(did you mean 'compute_delay_samples'\?\)"),
    ("[uncertainty.robot]", "[uncertainty.loop]\ncompute_delay_samples = { low = 0, high = 1.5 }"
     "\n[uncertainty.robot]", r"uncertainty\.loop\.compute_delay_samples\.low loop\."
     r"compute_delay_samples is a whole number"),
    ("[uncertainty.robot]", "[uncertainty.loop]\ncompute_delay_samples = { low = -1, high = 1 }"
     "\n[uncertainty.robot]", r"compute_delay_samples values that must be >= 0"),
    ("[uncertainty.robot]", "[uncertainty.loop]\ncompute_delay_samples = { low = 0, high = 101 }"
     "\n[uncertainty.robot]", r"compute_delay_samples must stay within 0\.\.100"),
    ("[uncertainty.robot]", "[uncertainty.loop]\nsteering_time_constant = { low = 0, high = 0.1 }"
     "\n[uncertainty.robot]", r"uncertainty\.loop\.steering_time_constant needs a steering "
     r"actuator in the plant \(the differential drive has no steering\)"),
    ('"scenario.odometry_error_m" = 0.99', '"scenario.odometry_eror_m" = 0.99',
     r'requirements\.robust\.requirements\."scenario\.odometry_eror_m" is not a requirement of '
     r"this design; its requirements: wheels\.implemented\.stable"),
    ("min_yield = 0.85", "min_yield = 1.5", r"requirements\.robust\.min_yield must be <= 1"),
])
def test_bad_entries_are_one_line_errors(tmp_path, old, new, message):
    with pytest.raises(DesignError, match=message) as info:
        load_design(_with(tmp_path, old, new))
    assert "\n" not in str(info.value) and str(tmp_path / "d.toml") in str(info.value)


ACK = ROOT / "designs" / "robust" / "ackermann_point_robust.toml"


def test_a_steering_lag_needs_the_cars_actuator(tmp_path):
    path = _with(tmp_path, "[uncertainty.robot]", "[uncertainty.loop]\nsteering_time_constant"
                 " = { low = 0.0, high = 0.05 }\n[uncertainty.robot]", ACK)
    with pytest.raises(DesignError, match=r"uncertainty\.loop\.steering_time_constant needs a "
                       r"steering actuator in the plant \(this car's plant has no steering "
                       r"actuator: give robot\.steering_rate_limit_deg_s") as info:
        load_design(path)
    assert "\n" not in str(info.value)
    text = path.read_text().replace("steering_limit_deg = 45.0", "steering_limit_deg = 45.0\n"
                                    "steering_rate_limit_deg_s = 180.0")
    path.write_text(text)
    u = load_design(path).uncertainty
    i = u.keys.index("steering_time_constant")
    assert u.parameters[i].distribution.box == (0.0, 0.05) and u.parameters[i].nominal == 0.0


def test_loop_entries_load_with_their_nominals(tmp_path):
    path = _with(tmp_path, "[uncertainty.robot]", "[uncertainty.loop]\ncompute_delay_samples"
                 " = { low = 0, high = 2 }\n[uncertainty.robot]")
    u = load_design(path).uncertainty
    p = u.parameters[u.keys.index("compute_delay_samples")]
    assert p.distribution.integer and p.distribution.box == (0, 2) and p.nominal == 0.0
    assert u.max_delay == 2
    values = draw(u, 3, 0, 3000)[:, u.delay_index]
    assert set(values.tolist()) == {0.0, 1.0, 2.0}


def test_robust_requirements_need_an_uncertainty_section(tmp_path):
    text = LINE.read_text()
    start = text.index("[uncertainty]")
    end = text.index("# The yield a production run")
    path = tmp_path / "d.toml"
    path.write_text(text[:start] + text[end:])
    with pytest.raises(DesignError, match=r"requirements\.robust\.min_yield needs an "
                                          r"\[uncertainty\] section"):
        load_design(path)


def test_ackermann_keys_are_its_own(tmp_path):
    base = ROOT / "designs" / "robust" / "ackermann_point_robust.toml"
    path = _with(tmp_path, "wheelbase = { rel = 0.01 }", "encoder_ticks = { low = 1, high = 2 }",
                 base)
    with pytest.raises(DesignError, match="not an uncertain parameter of the ackermann robot"):
        load_design(path)


# ---- distributions --------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(low=st.floats(1e-6, 1e3), width=st.floats(1e-6, 1e3), seed=st.integers(0, 2**32))
def test_uniform_values_stay_in_their_interval(low, width, seed):
    d = Distribution("uniform", low, low + width)
    u = np.random.default_rng(seed).random(200)
    x = d.value(u)
    assert np.all((x >= low) & (x <= low + width))


@settings(max_examples=60, deadline=None)
@given(mean=st.floats(1e-3, 10.0), std=st.floats(1e-4, 100.0), seed=st.integers(0, 2**32))
def test_truncated_normal_stays_physical(mean, std, seed):
    """A positive key's normal never reaches 0, however wide: inverse CDF on the truncation
    (upper tail through the survival function, so u near 1 stays finite)."""
    d = Distribution("normal", math.ulp(0.0), math.inf, mean, std)
    x = d.value(np.random.default_rng(seed).random(500))
    assert np.all(x > 0) and np.all(np.isfinite(x))


def test_normal_inverse_cdf_has_the_right_moments():
    """Oracle: an untruncated normal's sample mean and std within 5 standard errors."""
    d = Distribution("normal", -math.inf, math.inf, 2.0, 0.5)
    x = d.value(np.random.default_rng(0).random(20000))
    assert abs(x.mean() - 2.0) < 5 * 0.5 / math.sqrt(20000)
    assert abs(x.std() - 0.5) < 5 * 0.5 / math.sqrt(2 * 20000)


def test_whole_numbers_cover_every_value_equally():
    d = Distribution("uniform", 3, 6, integer=True)
    x = d.value(np.random.default_rng(1).random(40000))
    counts = np.array([(x == k).sum() for k in (3, 4, 5, 6)])
    assert set(np.unique(x)) == {3, 4, 5, 6}
    assert np.all(np.abs(counts - 10000) < 5 * math.sqrt(10000 * 0.75))


# ---- one stream per sample ------------------------------------------------------------------
def test_a_sample_does_not_depend_on_how_the_work_is_split():
    whole = unit_samples(7, 0, 50, 3)
    parts = np.concatenate([unit_samples(7, 0, 17, 3), unit_samples(7, 17, 50, 3)])
    assert np.array_equal(whole, parts)
    # the i-th child of SeedSequence(seed).spawn(n): numpy's documented parallel streams
    children = np.random.SeedSequence(7).spawn(50)
    assert np.array_equal(whole[33], np.random.default_rng(children[33]).random(3))


def test_draws_are_distinct_per_seed_and_sample():
    u = load_design(LINE).uncertainty
    a, b = draw(u, 1, 0, 100), draw(u, 2, 0, 100)
    assert not np.array_equal(a, b)
    assert len({tuple(r) for r in a}) == 100
