"""Self-check of every margin by methods that share no blind spot with ``margins()``.

``margins()`` finds crossovers on the pencils of ``crossings.py`` and on its grid. Checked here:
- sweep: a denser grid whose extent is proved at run time, not taken from the pencils (beyond
  its top |L - d| is bounded below a quarter of the distance to 1 by the Neumann series of
  (j omega I - A)^-1; below its bottom L is settled: |L| > 100 or flat). Every crossing the sweep
  sees must be one of the analytic crossovers, the refined values must lie within the grid's
  resolution of the sweep's crude ones (a test checks the sweep's disk margin against
  python-control's ``disk_margins``);
- closed-loop poles under a perturbation: the loop gain at 0.99 and 1.01 times the gain margin
  on the two sides of the stability boundary, gains between 1 and 0.99 GM stable (no phase
  crossover: gains 1e-6 to 1e6 stable); the loop rotated by e^{-j phi} (a pure phase lag) stable
  for phi up to 0.99 |PM|, unstable at 1.01 |PM|, with a pole on the boundary at the crossover
  frequency at |PM| (no gain crossover: every rotation stable); the delay at 0.99 and 1.01 times
  the delay margin (Pade for continuous loops, whole samples z^-n for discrete ones); gains just
  inside the disk margin's interval (within 1e-3..1e3) stable;
- crossings by closed-loop poles: every real gain and every rotation that puts a closed-loop
  pole on the boundary (``perturbed.boundary_crossings``: Kronecker forms of the closed loop, no
  frequency response) must be a phase or gain crossover of the analysis, and the other way round;
- Nyquist: the encirclement count on a contour of proved extent, when it is unambiguous, must
  give the closed-loop poles.
A disagreement is an item with ``ok = False``: it is reported, never hidden.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from toolbox.analysis.crossings import PencilError
from toolbox.analysis.freqresp import FrequencyResponse, evaluate, response
from toolbox.analysis.loops import StateSpaceData
from toolbox.analysis.margins import (
    MarginSet,
    disk_gain_interval,
    is_stable,
    transmission_zeros,
    with_delay,
)
from toolbox.analysis.perturbed import boundary_crossings, closed_loop_matrix, closed_loop_unstable
from toolbox.analysis.stability import continuous_equivalent, unstable_of

NYQUIST_POINTS = 4000
NEAR_MINUS_ONE = 1e-4  # a contour this close to -1 cannot be counted reliably
MAX_DELAY_SAMPLES = 120  # beyond this z^-n is too large a matrix: the rotated loop instead
MAX_SWEEP_POINTS = 60000
MATCH_RTOL = 1e-6  # crossings by poles and by the frequency response must agree this well
GAIN_RANGE = (1e-3, 1e3)  # phase crossovers compared by poles: gain margins within +-60 dB
# an extremum must be attained and not beaten by the sweep to this much: |L| near z = 1 carries
# eps / (omega dt) of rounding
EXTREMUM_RTOL = 1e-6
# crossovers slower than this (omega dt, discrete loops) are not compared with the poles: the
# Kronecker forms of such a loop (every pole within 1e-6 of z = 1) blur its roots beyond what
# Newton's polish recovers
RESOLVED_OMEGA_DT = 1e-6
PHASE_STEPS = 6  # rotations tried between 0 and 0.99 |PM|
# a discrete loop's realisation holds A = I + dt A_delta to eps of 1: near z = 1 its response
# carries about this / (omega dt) of relative rounding, whichever way it is evaluated
Z_ONE_ROUNDING = 1e-13
NO_CROSSING_ROTATIONS = 72
# a continuous pole this close to s = 0, relative to the fastest pole, is within the rounding
# of the eigenvalues (sqrt(eps) for a cluster of two): neither stable nor unstable to doubles
UNRESOLVED_POLE = 1e-8


@dataclass(frozen=True)
class CheckItem:
    """One check; ``tolerance``: what its two values may differ by (the detail's unit; NaN
    where it compares no two numbers)."""

    name: str
    ok: bool
    detail: str
    tolerance: float = math.nan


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


def _word(stable: bool) -> str:
    return "stable" if stable else "unstable"


def self_check(ss: StateSpaceData, m: MarginSet) -> SelfCheck:
    """Check the margins ``m`` of the SISO loop ``ss`` (see the module docstring)."""
    items: list[CheckItem] = []
    if not m.stable:
        # margins of an unstable loop mean nothing; the stability requirement reports it
        poles = ", ".join(f"{p:.6g}" for p in m.unstable_poles)
        items.append(CheckItem("closed loop", True, f"unstable (poles {poles}): margins not "
                               "self-checked"))
        items.append(_nyquist_item(ss))
        return SelfCheck(tuple(items))
    items.extend(sweep_items(ss, m))
    items.extend(_gain_items(ss, m))
    items.extend(_phase_items(ss, m))
    items.extend(_delay_items(ss, m))
    items.extend(_disk_items(ss, m))
    items.extend(_pole_crossing_items(ss, m))
    items.append(_nyquist_item(ss))
    return SelfCheck(tuple(items))


# ---- a grid of proved extent -----------------------------------------------------------------
def settled_above(ss: StateSpaceData, fraction: float) -> float:
    """A frequency beyond which |L(j omega) - d| <= fraction (continuous loops): with the
    balanced realisation, |L - d| <= |c| |b| / (omega - |A|) (Neumann series)."""
    bal = ss.balanced
    if bal.a.size == 0:
        return 1.0
    norm_a = float(np.linalg.norm(bal.a, 2))
    gain = float(np.linalg.norm(bal.c, 2) * np.linalg.norm(bal.b, 2))
    return norm_a + gain / fraction


def sweep_grid(ss: StateSpaceData, per_decade: int = 1000) -> np.ndarray:
    """A log grid whose ends are proved: beyond the top (continuous) |L - d| is below a quarter
    of |1 - |d|| and of |1 + d| (no crossover, no winding, no extremum of |1 + L| left); below
    the bottom |L| exceeds 100 or has stopped changing (the low-frequency asymptote)."""
    poles = np.linalg.eigvals(ss.a) if ss.a.size else np.zeros(0)
    pts = np.concatenate([poles, transmission_zeros(ss)]) if ss.n_channels == 1 else poles
    if ss.is_discrete:
        pts = pts[np.abs(pts) > 0]
        corners = np.abs(np.log(pts.astype(complex))) / ss.dt
        top = math.pi / ss.dt
    else:
        corners = np.abs(pts)
        d = float(ss.d[0, 0]) if ss.n_channels == 1 else 0.0
        room = min(abs(1 - abs(d)), abs(1 + d), 1.0)
        top = settled_above(ss, 0.25 * room if room > 0 else 1e-3)
    corners = corners[np.isfinite(corners) & (corners > 0)]
    low = (corners.min() if corners.size else top * 1e-6) * 1e-3
    low = min(low, top * 1e-6)
    fr = FrequencyResponse(ss)
    for _ in range(30):  # settle the low end
        lw = fr.matrix(np.array([low, low * 10]))[:, 0, 0]
        if not np.all(np.isfinite(lw)) or abs(lw[0]) > 100 or \
                abs(lw[1] - lw[0]) <= 1e-3 * abs(lw[0]):
            break
        low /= 100
    n = int(min(MAX_SWEEP_POINTS, max(400, per_decade * math.log10(top / low))))
    return np.logspace(math.log10(low), math.log10(top), n)


def rounding_near_one(ss: StateSpaceData, omega: float) -> float:
    """Relative rounding of L at omega [rad/s] that a discrete realisation carries (0 for a
    continuous loop): ``Z_ONE_ROUNDING / (omega dt)``, 1e-13 at omega dt = 1, 2e-3 at a
    crossover 4e-11 of the sampling rate, where two evaluations of L differ in the sixth
    digit of the phase."""
    if not ss.is_discrete or omega <= 0:
        return 0.0
    return Z_ONE_ROUNDING / (omega * ss.dt)


def rounding_far_below(ss: StateSpaceData, omega: float) -> float:
    """Relative distance closed-loop poles and L may put between them at a crossover omega
    [rad/s] far below the fastest pole rho: ``rounding_near_one`` (discrete), ``Z_ONE_ROUNDING
    rho / omega`` (continuous: eigenvalue solvers carry eps rho). Not for two values of L."""
    if ss.is_discrete:
        return rounding_near_one(ss, omega)
    if omega <= 0 or not math.isfinite(omega):
        return 0.0
    rho = float(np.max(np.abs(np.linalg.eigvals(ss.a)))) if ss.a.size else 0.0
    return Z_ONE_ROUNDING * rho / omega if rho > omega else 0.0


def sweep_items(ss: StateSpaceData, m: MarginSet) -> list[CheckItem]:
    w = sweep_grid(ss)
    lw = response(ss, w)
    ratio = float(w[1] / w[0])  # grid resolution (log spacing)
    tol_w = 2 * (ratio - 1)
    items = []
    mag = np.abs(lw)
    cross = np.flatnonzero(np.sign(mag[:-1] - 1) * np.sign(mag[1:] - 1) < 0)
    analytic = np.array(m.gain_crossovers)
    missed = [float(w[i]) for i in cross
              if not (analytic.size and np.min(np.abs(analytic / w[i] - 1)) <= tol_w)]
    items.append(CheckItem("gain crossovers (sweep)", not missed,
                           f"{cross.size} sweep crossing(s), {analytic.size} analytic"
                           + (f"; missed near {', '.join(f'{x:.6g}' for x in missed)} rad/s"
                              if missed else "")))
    rounding = FrequencyResponse(ss).rounding  # relative, from the realisation's cond(V)
    if math.isfinite(m.gain_crossover_rad_s):
        near = w[cross][np.argmin(np.abs(w[cross] / m.gain_crossover_rad_s - 1))] if cross.size \
            else math.nan
        ok = abs(near / m.gain_crossover_rad_s - 1) <= tol_w
        k = int(np.argmin(np.abs(w - m.gain_crossover_rad_s)))
        pm_sweep = float(np.remainder(np.degrees(np.angle(lw[k])), 360) - 180)
        # the crossover lies between the nearest point's neighbours: the phase there differs
        # from the nearest point's by at most the larger step to a neighbour (also at a phase
        # extremum, where the two neighbours read alike: the 35 m wheel's 176.964 deg), plus
        # the rounding of both evaluations, relative to the realisation's conditioning
        steps = [abs(np.degrees(np.angle(lw[j] / lw[k])))
                 for j in (max(k - 1, 0), min(k + 1, len(w) - 1))]
        tol_pm = max(steps) + math.degrees(2 * (rounding + rounding_near_one(
            ss, m.gain_crossover_rad_s)))
        ok_pm = abs(pm_sweep - m.phase_margin_deg) <= tol_pm
        items.append(CheckItem("gain crossover (sweep)", ok,
                               f"analytic {shown(m.gain_crossover_rad_s, near)} rad/s, sweep "
                               f"{shown(near, m.gain_crossover_rad_s)} (resolution "
                               f"{tol_w:.2g} relative)"))
        items.append(CheckItem("phase margin (sweep)", ok_pm,
                               f"analytic {shown(m.phase_margin_deg, pm_sweep)} deg, sweep "
                               f"{shown(pm_sweep, m.phase_margin_deg)} (tolerance "
                               f"{tol_pm:.2g} deg)", tol_pm))
    if math.isfinite(m.gain_margin):
        k = int(np.argmin(np.abs(w - m.phase_crossover_rad_s)))
        gm_sweep = 1 / abs(lw[k])
        change = max(abs(math.log(abs(lw[j]) / abs(lw[k])))
                     for j in (max(k - 1, 0), min(k + 1, len(w) - 1)))
        tol_gm = change + 2 * (rounding + rounding_near_one(ss, m.phase_crossover_rad_s))
        ok = abs(math.log(gm_sweep / m.gain_margin)) <= tol_gm or m.phase_crossover_rad_s == 0
        items.append(CheckItem("gain margin (sweep)", ok,
                               f"analytic {shown(m.gain_margin, gm_sweep)}, sweep "
                               f"{shown(gm_sweep, m.gain_margin)} (tolerance {tol_gm:.2g} "
                               "relative)", tol_gm))
    # extrema: the analytic value must be attained where it says, and no grid point beyond it
    mm_sweep = float(np.abs(1 + lw).min())
    d = 0.0 if ss.is_discrete else float(ss.d[0, 0])
    if not ss.is_discrete:
        mm_sweep = min(mm_sweep, abs(1 + d))
    at = _at(ss, m.modulus_frequency_rad_s, lambda v: abs(1 + v))
    ok = m.modulus_margin <= mm_sweep * (1 + EXTREMUM_RTOL) + 1e-15 and \
        abs(at - m.modulus_margin) <= EXTREMUM_RTOL * max(m.modulus_margin, 1e-300)
    items.append(CheckItem("modulus margin (sweep)", ok,
                           f"analytic {shown(m.modulus_margin, mm_sweep)} (|1 + L| there "
                           f"{shown(at, m.modulus_margin)}), sweep "
                           f"{shown(mm_sweep, m.modulus_margin)}"))
    sw_disk = sweep_disk_margin(ss, w, lw)
    at = _at(ss, m.disk_frequency_rad_s, lambda v: 1 / abs(1 / (1 + v) - 0.5))
    ok = m.disk_margin <= sw_disk * (1 + EXTREMUM_RTOL) and \
        (not math.isfinite(m.disk_margin) or abs(at - m.disk_margin) <= EXTREMUM_RTOL
         * m.disk_margin)
    items.append(CheckItem("disk margin (sweep)", ok,
                           f"analytic {shown(m.disk_margin, sw_disk)} (attained "
                           f"{shown(at, m.disk_margin)}), sweep {shown(sw_disk, m.disk_margin)}"))
    return items


def shown(x: float, other: float, digits: int = 6) -> str:
    """``x`` with ``digits`` significant digits, or as many more (up to 17) as tell it from
    ``other``: two different values are never printed as the same number."""
    if x == other or not (math.isfinite(x) and math.isfinite(other)):
        return f"{x:.{digits}g}"
    n = next((k for k in range(digits, 17) if f"{x:.{k}g}" != f"{other:.{k}g}"), 17)
    return f"{x:.{n}g}"


def _at(ss: StateSpaceData, omega: float, fun) -> float:
    """fun(L) at omega (inf: the continuous limit L -> d); nan when omega is missing."""
    if math.isnan(omega):
        return math.nan
    value = complex(ss.d[0, 0]) if math.isinf(omega) else \
        complex(FrequencyResponse(ss).scalar(omega))
    if not (math.isfinite(value.real) and math.isfinite(value.imag)):
        value = complex(1e300)  # on a pole (an integrator at omega = 0): |L| infinite
    return float(fun(value))


def sweep_disk_margin(ss: StateSpaceData, w: np.ndarray, lw: np.ndarray | None = None) -> float:
    """Balanced disk margin 1 / max |S - 1/2| on the grid ``w`` (python-control's
    ``disk_margins`` formula for a SISO loop; a test checks they agree); ``lw``: L on ``w``,
    when the caller has it."""
    s = 1 / (1 + (response(ss, w) if lw is None else lw))
    peak = float(np.max(np.abs(s - 0.5)))
    if not ss.is_discrete:
        d = float(ss.d[0, 0])
        peak = max(peak, abs(1 / (1 + d) - 0.5))
    return 1 / peak if peak > 0 else math.inf


# ---- closed-loop poles under a perturbation --------------------------------------------------
def gain_bracket(gain: float) -> tuple[float, float]:
    """(just inside, just beyond) a gain margin: 1 % either side, in log scale and never more
    than a hundredth of the way to the nominal gain 1 (a margin of 1.005 is tested at 1.00498
    and 1.00503, not at 0.995, which lies on the other side of 1)."""
    step = min(0.01, 0.01 * abs(math.log(gain)))
    sign = 1.0 if gain > 1 else -1.0
    return gain * math.exp(-sign * step), gain * math.exp(sign * step)


def inside_gains(g_min: float, g_max: float) -> tuple[float, float]:
    """Gains 99 % (in log scale) of the way from 1 to the ends of a disk's gain interval."""
    return g_min ** 0.99, g_max ** 0.99


def _gain_items(ss: StateSpaceData, m: MarginSet) -> list[CheckItem]:
    if not math.isfinite(m.gain_margin):
        gains = np.geomspace(1e-6, 1e6, 13)
        bad = [g for g in gains
               if not _stable_or_unresolved(_scaled(ss, g).closed_loop_a(), ss.is_discrete)]
        return [CheckItem("gain margin (poles)", not bad,
                          "no phase crossover; loop gains 1e-6 to 1e6 "
                          + ("stable" if not bad else f"UNSTABLE at x{bad[0]:.3g}"))]
    near, far = gain_bracket(m.gain_margin)  # the side of the nominal gain 1 is stable
    s_near, s_far = _stable(_scaled(ss, near)), _stable(_scaled(ss, far))
    inner = np.geomspace(1.0, near, 10)[1:-1]
    inside = all(_stable(_scaled(ss, g)) for g in inner)
    ok = s_near and not s_far and inside
    return [CheckItem("gain margin (poles)", ok,
                      f"gain x{near:.6g}: {_word(s_near)}, x{far:.6g}: {_word(s_far)}"
                      + ("" if inside else "; a gain between 1 and the margin is UNSTABLE"))]


def phase_beyond(pm_rad: float) -> float:
    """A lag just beyond a phase margin: 1 % more, but short of pi, the midpoint to the mirrored
    crossing at 2 pi - PM (near 180 deg the two may cross back)."""
    return min(1.01 * pm_rad, 0.5 * (pm_rad + math.pi))


def rotated_matrix(ss: StateSpaceData, phase_rad: float) -> np.ndarray:
    """Closed-loop matrix of the loop rotated by e^{-j phase} (a pure phase lag)."""
    return closed_loop_matrix(ss, complex(math.cos(phase_rad), -math.sin(phase_rad)))


def _rotated_stable(ss: StateSpaceData, phase_rad: float) -> bool:
    return is_stable(rotated_matrix(ss, phase_rad), ss.is_discrete)


def _phase_items(ss: StateSpaceData, m: MarginSet) -> list[CheckItem]:
    if not math.isfinite(m.phase_margin_deg):
        phases = np.linspace(0, 2 * math.pi, NO_CROSSING_ROTATIONS, endpoint=False)[1:]
        bad = [p for p in phases if not _rotated_stable(ss, p)]
        return [CheckItem("phase margin (poles)", not bad,
                          "no gain crossover; every rotation "
                          + ("stable" if not bad else
                             f"is not: UNSTABLE at {math.degrees(bad[0]):.4g} deg")), ]
    pm = math.radians(abs(m.phase_margin_deg))
    if pm == 0:
        return [CheckItem("phase margin (poles)", True, "phase margin 0: the loop is on the "
                          "boundary")]
    inner = np.linspace(0, 0.99 * pm, PHASE_STEPS + 1)[1:]
    s_in = all(_rotated_stable(ss, p) for p in inner)
    beyond = phase_beyond(pm)
    s_out = _rotated_stable(ss, beyond)
    poles = continuous_equivalent(rotated_matrix(ss, pm), ss.dt)
    wc = m.gain_crossover_rad_s
    gap = float(np.min(np.abs(np.abs(poles.imag) - wc) + np.abs(poles.real))) / wc \
        if poles.size else math.inf
    # the closed-loop matrix near z = 1 carries eps / (omega dt) of rounding
    on = gap <= 1e-5 + rounding_far_below(ss, wc)
    return [CheckItem("phase margin (poles)", s_in and not s_out and on,
                      f"lag up to {0.99 * math.degrees(pm):.6g} deg: {_word(s_in)}, "
                      f"{math.degrees(beyond):.6g} deg: {_word(s_out)}; at the margin a pole "
                      f"{gap:.2g} (relative) from the crossover {wc:.6g} rad/s")]


def pade_order_for(omega_tau: float) -> int:
    """Pade order accurate for a phase lag omega tau [rad] (8 up to 4 rad, then more)."""
    return 8 if omega_tau <= 4 else min(16, math.ceil(2 * omega_tau))


def _delay_items(ss: StateSpaceData, m: MarginSet) -> list[CheckItem]:
    if not math.isfinite(m.delay_margin_s):
        return [CheckItem("delay margin (poles)", True, "no gain crossover: no delay margin")]
    if m.delay_margin_s == 0:
        return [CheckItem("delay margin (poles)", True, "delay margin 0: not checked by poles")]
    lo, hi = 0.99 * m.delay_margin_s, 1.01 * m.delay_margin_s
    if ss.is_discrete:
        n_lo, n_hi = math.floor(lo / ss.dt), math.ceil(hi / ss.dt)
        if n_hi > MAX_DELAY_SAMPLES:
            return [_delay_by_rotation(ss, m, n_hi)]
        s_lo = _stable(with_delay(ss, n_lo * ss.dt))
        s_hi = _stable(with_delay(ss, n_hi * ss.dt))
        text = f"{n_lo} samples: {_word(s_lo)}, {n_hi}: {_word(s_hi)}"
        if s_lo and s_hi:
            # whole samples step over the destabilising delays (several crossovers: unstable
            # between two fractions of a sample, stable again at the next whole one); the
            # crossing that sets the margin is then checked on the rotated loop
            by_rotation = _delay_by_rotation(ss, m, n_hi)
            return [replace(by_rotation, detail=f"{text} (the unstable delays lie between whole "
                            f"samples); {by_rotation.detail}")]
    else:
        k = int(np.argmin(m.delay_margins_s)) if m.delay_margins_s else 0
        w_dm = m.gain_crossovers[k] if m.gain_crossovers else m.gain_crossover_rad_s
        order = pade_order_for(w_dm * hi)
        s_lo = _stable(with_delay(ss, lo, order))
        s_hi = _stable(with_delay(ss, hi, order))
        text = f"{lo:.6g} s: {_word(s_lo)}, {hi:.6g} s: {_word(s_hi)} (Pade order {order})"
    return [CheckItem("delay margin (poles)", s_lo and not s_hi, text)]


def _delay_by_rotation(ss: StateSpaceData, m: MarginSet, n_hi: int) -> CheckItem:
    """The delay margin is mod(PM_k, 360) / omega_k at the crossover k that sets it, and the
    loop rotated by that lag must have a pole on the unit circle there (for delays z^-n cannot
    show: too many samples, or a margin between two whole samples)."""
    k = int(np.argmin(m.delay_margins_s))
    wk, lag = m.gain_crossovers[k], math.radians(m.phase_margins_deg[k] % 360)
    s = continuous_equivalent(rotated_matrix(ss, lag), ss.dt)
    gap = float(np.min(np.abs(s - 1j * wk))) / wk if s.size else math.inf
    ok = gap <= 1e-5 + rounding_far_below(ss, wk)
    head = f"{n_hi} samples exceed {MAX_DELAY_SAMPLES} for z^-n; " \
        if n_hi > MAX_DELAY_SAMPLES else ""
    return CheckItem("delay margin (poles)", ok,
                     f"{head}rotated by "
                     f"{math.degrees(lag):.6g} deg the loop has a pole {gap:.2g} (relative) from "
                     f"e^(j {wk:.6g} dt)")


def _stable_or_unresolved(a: np.ndarray, discrete: bool) -> bool:
    """Stable, or its only poles on the boundary are within rounding of z = 1 (a discrete loop
    slower than ``RESOLVED_OMEGA_DT`` per sample: marginal as far as doubles can tell), or of
    s = 0 (a continuous pole within ``UNRESOLVED_POLE`` of the fastest one, a 35 m wheel's
    integrator at loop gain 1e-6: 3e-16 of it)."""
    bad = unstable_of(a, discrete)
    if bad.size == 0:
        return True
    if discrete:
        return bool(np.all(np.abs(bad - 1) < RESOLVED_OMEGA_DT))
    fastest = float(np.max(np.abs(np.linalg.eigvals(a)))) if a.size else 0.0
    return bool(np.all(np.abs(bad) <= UNRESOLVED_POLE * fastest))


def disk_probe_gains(alpha: float) -> tuple[float, float]:
    """The two real gains a pole check of disk margin ``alpha`` tries: 99 % of the way to the
    ends of its gain interval, within 1e-3..1e3. Closer to 0 the loop is the open loop, whose
    integrator a gain of 1e-6 leaves within rounding of z = 1 (marginal, not a disk margin's
    business); beyond 1e3 (a margin near 2) the closed loop's eigenvalues lose the digits
    that tell their sign (a stable continuous loop read UNSTABLE at 2e8)."""
    if not math.isfinite(alpha) or alpha >= 2 * (1 - 1e-9):
        g_min, g_max = max((1 - alpha / 2) / (1 + alpha / 2), 0.0), 10.0
    else:
        g_min, g_max = disk_gain_interval(alpha)
    lo, hi = inside_gains(max(g_min, 1e-300), g_max)
    return max(lo, 1e-3), min(hi, 1e3)


def _disk_items(ss: StateSpaceData, m: MarginSet) -> list[CheckItem]:
    gains = disk_probe_gains(m.disk_margin)
    ok = all(_stable_or_unresolved(_scaled(ss, g).closed_loop_a(), ss.is_discrete)
             for g in gains)
    return [CheckItem("disk margin (poles)", ok,
                      f"gains {gains[0]:.6g} and {gains[1]:.6g} inside the disk: "
                      f"{'stable' if ok else 'UNSTABLE'}")]


def _pole_crossing_items(ss: StateSpaceData, m: MarginSet) -> list[CheckItem]:
    """The crossovers again, from closed-loop eigenvalues (Kronecker forms) alone."""
    def compared(gs):  # beyond +-60 dB both methods lose digits, and nothing depends on it
        return sorted(g for g in gs if GAIN_RANGE[0] <= g <= GAIN_RANGE[1])

    fastest = float(np.max(np.abs(np.linalg.eigvals(ss.a)))) if ss.a.size else 0.0

    def resolved(w: float) -> bool:  # discrete: per sample; continuous: against the fastest
        # pole, whose rounding (eps of it) blurs the Kronecker forms' slow roots alike
        if w == 0:
            return True
        if ss.is_discrete:
            return abs(w) * ss.dt >= RESOLVED_OMEGA_DT
        return abs(w) >= RESOLVED_OMEGA_DT * fastest

    try:
        by_gain = boundary_crossings(ss, rotation=False)
        by_rotation = boundary_crossings(ss, rotation=True)
    except PencilError as exc:  # the check cannot run: said so, not counted as a disagreement
        return [CheckItem("crossovers (poles)", True, f"not compared: {exc}")]
    gains = compared(c.gain for c in by_gain if resolved(c.omega))
    rots = [c for c in by_rotation if c.omega > 0 and resolved(c.omega)]
    analytic_g = compared(g for g, w in zip(m.gain_margins, m.phase_crossovers, strict=True)
                          if resolved(w))
    items = [_match("phase crossovers (poles)", analytic_g, gains, "gain")]
    analytic_w = sorted(w for w in m.gain_crossovers if resolved(w))
    pole_w = sorted(c.omega for c in rots)
    items.append(_match("gain crossovers (poles)", analytic_w, pole_w, "rad/s"))
    skipped = len(m.gain_crossovers) - len(analytic_w)
    if skipped:
        items[-1] = replace(items[-1], detail=items[-1].detail + f"; {skipped} crossover(s) "
                            f"below {RESOLVED_OMEGA_DT:g} per sample (discrete) or of the "
                            "fastest pole (continuous) not compared (rounding)")
    return items


def _match(name: str, analytic: list[float], poles: list[float], unit: str) -> CheckItem:
    def unmatched(xs, ys):
        return [x for x in xs if not any(abs(x - y) <= MATCH_RTOL * max(abs(x), 1e-300)
                                         for y in ys)]

    miss_a, miss_p = unmatched(poles, analytic), unmatched(analytic, poles)
    text = f"{len(analytic)} by the frequency response, {len(poles)} by closed-loop poles"
    if miss_a:
        text += f"; not in the analysis: {', '.join(f'{x:.6g}' for x in miss_a)} {unit}"
    if miss_p:
        text += f"; not in the poles: {', '.join(f'{x:.6g}' for x in miss_p)} {unit}"
    return CheckItem(name, not (miss_a or miss_p), text)


# ---- Nyquist -----------------------------------------------------------------------------------
def nyquist_count(ss: StateSpaceData, shift: float) -> tuple[float, float]:
    """Closed-loop poles on the unstable side of a contour shifted by ``shift`` (relative), from
    the winding of 1 + L (argument principle), and the contour's closest approach min |1 + L|.

    The count is a float, near an integer when well posed; NaN when the grid cannot follow it.
    The continuous contour reaches where |L - d| < |1 + d| / 4 (proved, ``settled_above``).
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
    d = float(ss.d[0, 0])
    reach = settled_above(ss, 0.25 * abs(1 + d)) if 1 + d != 0 else scale * 1e4
    top = max(scale * 1e4, reach + sigma)
    grid = np.concatenate([[0.0], np.logspace(math.log10(sigma) - 3, math.log10(top),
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
    n_unstable = int(unstable_of(ss.closed_loop_a(), ss.is_discrete).size)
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


__all__ = ["CheckItem", "SelfCheck", "closed_loop_unstable", "nyquist_count", "nyquist_verdict",
           "self_check", "shown", "sweep_disk_margin", "sweep_grid", "sweep_items"]
