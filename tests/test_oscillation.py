"""The oscillation detector (toolbox/analysis/oscillation.py) against closed forms.

Oracles (written beside each test): the extremes of A sin(2 pi f t) at t = (k + 1/2) / (2 f),
each confirmed arccos(1 - h/A) / (2 pi f) later, swings of 2A; the extremes of the damped
cosine A exp(-s t) cos(w t) at w t_k = k pi - atan(s / w) with |x_k| = A exp(-s t_k) cos(atan(s
/ w)); a step with one overshoot has one turning point and no swing. Signals are sampled fine
(dt such that the sampled extreme is within (2 pi f dt)^2 / 2 of the true one, far below the
hysteresis) and the random cases keep every threshold at least 10 % away from the values
compared, so the counts are exact integers, not approximations.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from toolbox.analysis.oscillation import oscillation, turning_points

# default sample: 15 random signals per test (about 2 s); OSCILLATION_SAMPLES=200 for a long run
RNG_SEEDS = range(int(os.environ.get("OSCILLATION_SAMPLES", "15")))


def _quantise(u: np.ndarray, q: float) -> np.ndarray:
    return q * np.round(u / q)


@pytest.mark.parametrize("seed", RNG_SEEDS)
def test_sinusoid_counts_with_quantisation(seed):
    """Random amplitude (orders of magnitude), frequency, span, quantisation below the band."""
    rng = np.random.default_rng(seed)
    amp = 10 ** rng.uniform(-3, 2)
    span = amp * rng.uniform(2.0, 10.0)          # the swing 2A is 20 % to 100 % of the span
    f = 10 ** rng.uniform(-0.5, 1.0)             # 0.3 to 10 Hz
    dt = 1.0 / (f * 1000)                         # 1000 samples per period
    h_frac = 0.05
    h = h_frac * span
    assert h < 2 * amp * 0.9
    q = h / rng.uniform(3.0, 20.0)               # quantisation noise well inside the band
    periods = rng.integers(3, 12)
    # end a quarter period after the last extreme + its confirmation, far from a boundary
    tau = math.acos(1 - h / amp) / (2 * math.pi * f) if h < 2 * amp else math.inf
    duration = periods / f + 0.1 / f
    t = np.arange(0.0, duration, dt)
    u = _quantise(amp * np.sin(2 * math.pi * f * t), q)
    # closed form: extremes at (k + 1/2) / (2 f), confirmed tau later, before the end
    t_ext = (np.arange(0, 4 * periods) + 0.5) / (2 * f)
    expected = int(np.sum(t_ext + tau < t[-1] - 2 * dt))
    if abs(((t[-1] - tau) * 2 * f - 0.5) % 1.0) < 0.02:
        pytest.skip("the last extreme's confirmation falls on the run's end")
    window = rng.uniform(0.7, 3.0) / f
    osc = oscillation(t, u, span, hysteresis=h_frac, min_swing=0.1, window=window)
    assert osc.reversals == expected
    # every swing is 2A to within the quantisation step q (the extremes are sampled to q)
    np.testing.assert_allclose(osc.swings, 2 * amp, atol=2 * q + 1e-9 * amp)
    assert osc.max_swing_pct == pytest.approx(100 * 2 * amp / span, abs=100 * 2 * q / span)
    # a window (t_j - W, t_j] ending at a swing's end holds ceil(2 f W) ends when enough swings
    per = 2 * f * window
    if abs(per - round(per)) > 0.05 and expected - 1 >= math.ceil(per):
        assert osc.rate_per_s == pytest.approx(math.ceil(per) / window, rel=1e-12)
    # the turning times within a sample (+ the quantisation plateau) of the closed form
    plateau = math.acos(1 - q / amp) / (2 * math.pi * f) if q < amp else 0.0
    np.testing.assert_allclose(osc.turning_times, t_ext[:expected], atol=plateau + 2 * dt)


@pytest.mark.parametrize("seed", RNG_SEEDS)
def test_decaying_oscillation(seed):
    """A exp(-s t) cos(w t): turning point k counts while |x_k| + |x_{k+1}| > h."""
    rng = np.random.default_rng(100 + seed)
    amp = 10 ** rng.uniform(-2, 1)
    w = 2 * math.pi * 10 ** rng.uniform(-0.3, 0.7)
    zeta = rng.uniform(0.03, 0.4)
    s = zeta * w / math.sqrt(1 - zeta ** 2)
    span = 2 * amp
    k = np.arange(1, 200)
    tk = (k * math.pi - math.atan(s / w)) / w
    xk = amp * np.exp(-s * tk) * math.cos(math.atan(s / w))
    move = xk[:-1] + xk[1:]
    while True:  # a band no move comes within 1 % of: the count is unambiguous
        h_frac = rng.uniform(0.01, 0.1)
        h = h_frac * span
        if np.min(np.abs(move - h)) >= 0.01 * h:
            break
    expected = int(np.sum(move > h))  # moves shrink: the first `expected` count
    duration = tk[expected + 3]          # three extremes beyond the last that counts
    t = np.arange(0.0, duration, 2 * math.pi / w / 2000)
    u = amp * np.exp(-s * t) * np.cos(w * t)
    osc = oscillation(t, u, span, hysteresis=h_frac, min_swing=0.0)
    assert osc.reversals == expected
    np.testing.assert_allclose(osc.turning_times, tk[:expected], atol=2 * (t[1] - t[0]))
    np.testing.assert_allclose(osc.swings, move[:expected - 1], rtol=1e-5, atol=1e-9 * amp)


@pytest.mark.parametrize("overshoot", [0.02, 0.3, 0.9])
def test_single_overshoot_is_no_oscillation(overshoot):
    """A second-order step (zeta chosen for the overshoot) clipped after its first peak: one
    turning point, no swing, rate 0, for any overshoot (here up to 90 % of the range)."""
    zeta = -math.log(overshoot) / math.sqrt(math.pi ** 2 + math.log(overshoot) ** 2)
    wn = 5.0
    wd = wn * math.sqrt(1 - zeta ** 2)
    t = np.arange(0.0, 8.0, 1e-3)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2)
                                      * np.sin(wd * t))
    t_peak = math.pi / wd
    # after the peak the signal only decays back to 1 (an overshoot, no undershoot)
    y = np.where(t > t_peak, 1 + (y.max() - 1) * np.exp(-(t - t_peak) * 3.0), y)
    osc = oscillation(t, _quantise(y, 1e-4), 2.0, hysteresis=0.005, min_swing=0.0)
    assert osc.reversals == 1
    assert osc.turning_times[0] == pytest.approx(t_peak, abs=0.02)
    assert len(osc.swings) == 0 and osc.rate_per_s == 0.0 and osc.max_swing_pct == 0.0


def test_noise_below_the_band_never_counts():
    """Uniform noise of peak-to-peak 0.9 h on a constant: no turning point at all."""
    rng = np.random.default_rng(7)
    t = np.arange(0, 10, 1e-3)
    u = 0.3 + rng.uniform(-0.45, 0.45, t.size) * 0.05 * 2.0
    assert oscillation(t, u, 2.0, hysteresis=0.05).reversals == 0
    # and just outside the band (peak-to-peak 1.2 h, seen many times): it counts
    u = 0.3 + rng.choice([-0.6, 0.6], t.size) * 0.05 * 2.0
    assert oscillation(t, u, 2.0, hysteresis=0.05).reversals > 1000


def test_lock_to_lock_square_wave():
    """A square wave between the limits: every swing is 100 % of the range, 2 per period."""
    t = np.arange(0, 3.0, 0.01)
    lim = math.radians(25)
    u = lim * np.sign(np.sin(2 * math.pi * (4 / 3) * t + 0.1))  # 8 sign changes in 3 s
    osc = oscillation(t, u, 2 * lim, window=3.0)
    assert osc.reversals == 7      # the 8th change ends the run without a move back
    assert osc.lock_to_lock == 6 and osc.max_swing_pct == pytest.approx(100.0)
    # the window is the run (2.99 s, shorter than 3 s asked): 6 swings in it
    assert osc.window_s == pytest.approx(t[-1]) and osc.rate_per_s == pytest.approx(6 / t[-1])


def test_turning_points_edges():
    assert turning_points(np.array([]), 0.1) == []
    assert turning_points(np.array([0.0, 1.0, 0.0]), 0.5) == [1]
    assert turning_points(np.array([0.0, 1.0, 0.5]), 0.5) == []    # back by exactly h: no
    assert turning_points(np.array([0.0, 1.0, 0.49]), 0.5) == [1]  # just beyond: yes
    with pytest.raises(ValueError, match="span"):
        oscillation(np.arange(3.0), np.zeros(3), 0.0)
