"""Three-way self-check of every margin: analytic value, dense sweep, closed-loop poles.

- sweep: an independent, denser grid (the refined values must lie within the grid's own
  resolution of the sweep's crude values; a test checks the sweep's disk margin against
  python-control's ``disk_margins``);
- poles: the loop gain scaled by 0.99 and 1.01 times the gain margin must sit on the two sides
  of the stability boundary (stable on the side of the nominal gain), the delay scaled by 0.99
  and 1.01 times the delay margin likewise (a Pade approximant of order 8 for continuous loops,
  whole samples z^-n for discrete ones), and gains just inside the disk margin's gain interval
  must be stable;
- Nyquist: the encirclement count, when it is unambiguous, must give the closed-loop poles.
A disagreement is an item with ``ok = False``: it is reported, never hidden.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from toolbox.analysis.loops import StateSpaceData
from toolbox.analysis.margins import (
    MarginSet,
    disk_gain_interval,
    evaluate,
    frequency_grid,
    is_stable,
    response,
    unstable,
    with_delay,
)

NYQUIST_POINTS = 4000
NEAR_MINUS_ONE = 1e-4  # a contour this close to -1 cannot be counted reliably
MAX_DELAY_SAMPLES = 600  # beyond this the z^-n delay check is skipped (said so in the detail)


@dataclass(frozen=True)
class CheckItem:
    name: str
    ok: bool
    detail: str


@dataclass(frozen=True)
class SelfCheck:
    items: tuple[CheckItem, ...]

    @property
    def ok(self) -> bool:
        return all(item.ok for item in self.items)

    def failures(self) -> list[CheckItem]:
        return [item for item in self.items if not item.ok]


def _scaled(ss: StateSpaceData, gain: float) -> StateSpaceData:
    return replace(ss, c=gain * ss.c, d=gain * ss.d)


def _stable(ss: StateSpaceData) -> bool:
    return is_stable(ss.closed_loop_a(), ss.is_discrete)


def self_check(ss: StateSpaceData, m: MarginSet) -> SelfCheck:
    """Check the margins ``m`` of the SISO loop ``ss`` three ways (see the module docstring)."""
    items: list[CheckItem] = []
    if not m.stable:
        # margins of an unstable loop mean nothing; the stability requirement reports it
        poles = ", ".join(f"{p:.6g}" for p in m.unstable_poles)
        items.append(CheckItem("closed loop", True, f"unstable (poles {poles}): margins not "
                               "self-checked"))
        return SelfCheck(tuple(items))
    items.extend(_sweep_items(ss, m))
    items.extend(_gain_items(ss, m))
    items.extend(_delay_items(ss, m))
    items.extend(_disk_items(ss, m))
    items.append(_nyquist_item(ss))
    return SelfCheck(tuple(items))


def _sweep_items(ss: StateSpaceData, m: MarginSet) -> list[CheckItem]:
    w = frequency_grid(ss, per_decade=1000)
    if ss.is_discrete:
        w = w[w <= math.pi / ss.dt]
    lw = response(ss, w)
    ratio = float(w[1] / w[0])  # grid resolution (log spacing)
    tol_w = 2 * (ratio - 1)
    items = []
    mag = np.abs(lw)
    cross = np.flatnonzero(np.sign(mag[:-1] - 1) * np.sign(mag[1:] - 1) < 0)
    if math.isfinite(m.gain_crossover_rad_s):
        near = w[cross][np.argmin(np.abs(w[cross] / m.gain_crossover_rad_s - 1))] if cross.size \
            else math.nan
        ok = abs(near / m.gain_crossover_rad_s - 1) <= tol_w
        k = int(np.argmin(np.abs(w - m.gain_crossover_rad_s)))
        pm_sweep = float(np.remainder(np.degrees(np.angle(lw[k])), 360) - 180)
        slope = abs(np.degrees(np.angle(lw[min(k + 1, len(w) - 1)] / lw[max(k - 1, 0)])))
        ok_pm = abs(pm_sweep - m.phase_margin_deg) <= slope + 1e-9
        items.append(CheckItem("gain crossover (sweep)", ok,
                               f"analytic {m.gain_crossover_rad_s:.6g} rad/s, sweep {near:.6g}"))
        items.append(CheckItem("phase margin (sweep)", ok_pm,
                               f"analytic {m.phase_margin_deg:.6g} deg, sweep {pm_sweep:.6g}"))
    else:
        items.append(CheckItem("gain crossover (sweep)", cross.size == 0,
                               f"analytic none, sweep {cross.size} crossing(s)"))
    if math.isfinite(m.gain_margin):
        k = int(np.argmin(np.abs(w - m.phase_crossover_rad_s)))
        gm_sweep = 1 / abs(lw[k])
        change = abs(math.log(abs(lw[min(k + 1, len(w) - 1)]) / abs(lw[max(k - 1, 0)])))
        ok = abs(math.log(gm_sweep / m.gain_margin)) <= change + 1e-9
        items.append(CheckItem("gain margin (sweep)", ok,
                               f"analytic {m.gain_margin:.6g}, sweep {gm_sweep:.6g}"))
    dist = np.abs(1 + lw)
    mm_sweep = float(dist.min())
    if not ss.is_discrete:
        mm_sweep = min(mm_sweep, abs(1 + float(ss.d[0, 0])))
    ok = m.modulus_margin <= mm_sweep + 1e-12 and mm_sweep - m.modulus_margin <= 1e-3 * mm_sweep
    items.append(CheckItem("modulus margin (sweep)", ok,
                           f"analytic {m.modulus_margin:.6g}, sweep {mm_sweep:.6g}"))
    sw_disk = sweep_disk_margin(ss, w)
    ok = m.disk_margin <= sw_disk * (1 + 1e-9) and sw_disk - m.disk_margin <= 1e-3 * sw_disk
    items.append(CheckItem("disk margin (sweep)", ok,
                           f"analytic {m.disk_margin:.6g}, sweep {sw_disk:.6g}"))
    return items


def sweep_disk_margin(ss: StateSpaceData, w: np.ndarray) -> float:
    """Balanced disk margin 1 / max |S - 1/2| on the grid ``w`` (python-control's
    ``disk_margins`` formula for a SISO loop; a test checks they agree)."""
    s = 1 / (1 + response(ss, w))
    peak = float(np.max(np.abs(s - 0.5)))
    if not ss.is_discrete:
        d = float(ss.d[0, 0])
        peak = max(peak, abs(1 / (1 + d) - 0.5))
    return 1 / peak if peak > 0 else math.inf


def _gain_items(ss: StateSpaceData, m: MarginSet) -> list[CheckItem]:
    if not math.isfinite(m.gain_margin):
        ok = _stable(_scaled(ss, 10.0))
        return [CheckItem("gain margin (poles)", ok,
                          f"no phase crossover; loop gain x10 {'stable' if ok else 'UNSTABLE'}")]
    lo, hi = 0.99 * m.gain_margin, 1.01 * m.gain_margin
    s_lo, s_hi = _stable(_scaled(ss, lo)), _stable(_scaled(ss, hi))
    expect_lo = m.gain_margin > 1  # the side of the nominal gain 1 is stable
    ok = s_lo == expect_lo and s_hi != expect_lo
    return [CheckItem("gain margin (poles)", ok,
                      f"gain x{lo:.6g}: {'stable' if s_lo else 'unstable'}, x{hi:.6g}: "
                      f"{'stable' if s_hi else 'unstable'}")]


def _delay_items(ss: StateSpaceData, m: MarginSet) -> list[CheckItem]:
    if not math.isfinite(m.delay_margin_s):
        return [CheckItem("delay margin (poles)", True, "no gain crossover: no delay margin")]
    lo, hi = 0.99 * m.delay_margin_s, 1.01 * m.delay_margin_s
    if ss.is_discrete:
        n_lo, n_hi = math.floor(lo / ss.dt), math.ceil(hi / ss.dt)
        if n_hi > MAX_DELAY_SAMPLES:
            return [CheckItem("delay margin (poles)", True,
                              f"not checked by poles: {n_hi} samples exceed "
                              f"{MAX_DELAY_SAMPLES}")]
        s_lo = _stable(with_delay(ss, n_lo * ss.dt))
        s_hi = _stable(with_delay(ss, n_hi * ss.dt))
        text = f"{n_lo} samples: {'stable' if s_lo else 'unstable'}, {n_hi}: " \
               f"{'stable' if s_hi else 'unstable'}"
    else:
        s_lo, s_hi = _stable(with_delay(ss, lo)), _stable(with_delay(ss, hi))
        text = f"{lo:.6g} s: {'stable' if s_lo else 'unstable'}, {hi:.6g} s: " \
               f"{'stable' if s_hi else 'unstable'}"
    return [CheckItem("delay margin (poles)", s_lo and not s_hi, text)]


def _disk_items(ss: StateSpaceData, m: MarginSet) -> list[CheckItem]:
    if not math.isfinite(m.disk_margin) or m.disk_margin >= 2:
        g_min, g_max = (1 - m.disk_margin / 2) / (1 + m.disk_margin / 2), 10.0
        g_min = max(g_min, 0.0)
    else:
        g_min, g_max = disk_gain_interval(m.disk_margin)
    gains = (1.01 * g_min if g_min > 0 else 0.01, 0.99 * g_max)
    ok = all(_stable(_scaled(ss, g)) for g in gains)
    return [CheckItem("disk margin (poles)", ok,
                      f"gains {gains[0]:.6g} and {gains[1]:.6g} inside the disk: "
                      f"{'stable' if ok else 'UNSTABLE'}")]


def nyquist_count(ss: StateSpaceData, shift: float) -> tuple[float, float]:
    """Closed-loop poles on the unstable side of a contour shifted by ``shift`` (relative), from
    the winding of 1 + L (argument principle), and the contour's closest approach min |1 + L|.

    The count is a float, near an integer when well posed; NaN when the grid cannot follow it.
    """
    poles = np.linalg.eigvals(ss.a) if ss.a.size else np.zeros(0)
    if ss.is_discrete:
        rho = 1 + shift
        grid = np.concatenate([[0.0], np.logspace(math.log10(shift) - 3, math.log10(math.pi),
                                                  NYQUIST_POINTS)])
        turns, closest = _winding(lambda th: 1 + _eval(ss, rho * np.exp(1j * th)), grid)
        return int(np.sum(np.abs(poles) > rho)) - turns, closest
    scale = max(1.0, float(np.max(np.abs(poles)))) if poles.size else 1.0
    sigma = shift * scale
    grid = np.concatenate([[0.0], np.logspace(math.log10(sigma) - 3, math.log10(scale * 1e4),
                                              NYQUIST_POINTS)])
    turns, closest = _winding(lambda w: 1 + _eval(ss, sigma + 1j * w), grid)
    return int(np.sum(poles.real > sigma)) - turns, closest


def _winding(fun, grid: np.ndarray, rounds: int = 8) -> tuple[float, float]:
    """Turns of fun around 0 over the full (conjugate-symmetric) contour, and min |fun|.

    Where the phase moves more than pi/4 between two points the interval is subdivided (up to
    ``rounds`` times); NaN when it still cannot be followed (a step over pi/2 could hide a turn).
    """
    x = grid
    f = fun(x)
    for _ in range(rounds):
        step = np.abs(np.angle(f[1:] / f[:-1]))
        big = np.flatnonzero(step > math.pi / 4)
        if big.size == 0:
            break
        extra = np.concatenate([np.linspace(x[i], x[i + 1], 18)[1:-1] for i in big])
        x = np.concatenate([x, extra])
        order = np.argsort(x)
        x = x[order]
        f = np.concatenate([f, fun(extra)])[order]
    step = np.angle(f[1:] / f[:-1])
    closest = float(np.min(np.abs(f)))
    if np.max(np.abs(step)) > math.pi / 2:
        return math.nan, closest
    return 2 * float(np.sum(step)) / (2 * math.pi), closest


def _eval(ss: StateSpaceData, points: np.ndarray) -> np.ndarray:
    return evaluate(ss, points)[:, 0, 0]


@dataclass(frozen=True)
class NyquistVerdict:
    count: int | None  # None: ambiguous
    counts: tuple[float, float]
    poles_unstable: int

    @property
    def ambiguous(self) -> bool:
        return self.count is None


def nyquist_verdict(ss: StateSpaceData) -> NyquistVerdict:
    """Nyquist count on two indentations (1e-7 and 1e-5, relative); ambiguous when the counts
    disagree, are not near an integer, or the contour passes within ``NEAR_MINUS_ONE`` of -1:
    then a closed-loop pole sits on the boundary and the count flips with rounding."""
    (c1, d1), (c2, d2) = nyquist_count(ss, 1e-7), nyquist_count(ss, 1e-5)
    counts = (c1, c2)
    n_unstable = int(unstable(np.linalg.eigvals(ss.closed_loop_a()), ss.is_discrete).size)
    if any(math.isnan(c) for c in counts) or min(d1, d2) < NEAR_MINUS_ONE:
        return NyquistVerdict(None, counts, n_unstable)
    rounded = [round(c) for c in counts]
    well_posed = all(abs(c - r) < 0.05 for c, r in zip(counts, rounded, strict=True))
    count = rounded[0] if well_posed and rounded[0] == rounded[1] else None
    return NyquistVerdict(count, counts, n_unstable)


def _nyquist_item(ss: StateSpaceData) -> CheckItem:
    v = nyquist_verdict(ss)
    if v.ambiguous:
        return CheckItem("Nyquist count", True,
                         f"ambiguous ({v.counts[0]:.3g} vs {v.counts[1]:.3g}); the closed-loop "
                         f"poles decide: {v.poles_unstable} unstable")
    return CheckItem("Nyquist count", v.count == v.poles_unstable,
                     f"{v.count} unstable closed-loop pole(s) by Nyquist, "
                     f"{v.poles_unstable} by eigenvalues")
