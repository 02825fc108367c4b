"""Stability margins of one loop (continuous or discrete), computed on its frequency response.

Definitions (L the loop e -> y, unity negative feedback; omega in rad/s; discrete loops are
evaluated at z = e^{j omega dt} for 0 < omega <= pi/dt, the Nyquist frequency):
- gain margin GM = 1/|L| at a phase crossover (L real and negative, omega = 0 included when
  L(0) is finite); of several, the one closest to 1 in log scale (python-control's choice), in
  ratio and dB;
- phase margin PM = angle(L) + 180 deg wrapped to [-180, 180) at a gain crossover |L| = 1; of
  several, the smallest in magnitude (python-control's choice);
- delay margin: the smallest extra delay that puts a gain crossover on -1:
  min over crossovers of mod(PM_i, 360 deg) / omega_i  [s], in samples (fractional) for
  discrete loops; 0 for a continuous loop with |L(j inf)| >= 1 (no delay is tolerated);
- modulus margin min |1 + L| (the distance of the Nyquist curve to -1) = 1 / max |S|;
- disk margin (balanced, skew 0, as python-control ``disk_margins``): alpha = 1 / max |S - 1/2|
  with S = 1/(1 + L); the loop stays stable for any gain/phase factor in the disk it bounds.
The margins of a loop whose closed loop is unstable are not margins: ``stable`` is False and
every output prints ``unstable`` in their place (the fields keep the frequency-domain values).

Crossovers do not depend on a grid's extent: they are the eigenvalues of the pencils of
``crossings.py`` on the imaginary axis (unit circle), confirmed and refined on L itself. A grid
search (sign changes on the dense log grid of ``frequency_grid``, refined by Brent's method)
runs beside it and the two lists are merged. Extrema (modulus, disk) are H-infinity norms found
by the level-set iteration of ``crossings.peak_modulus``, whose last level is a proof.
Guards against python-control's known defects on discrete loops:
- issue 784: a spurious phase crossover at omega = 0 (GM about 0) for loops with an integrator:
  crossings where |L| is beyond 1e12 (a pole) are dropped;
- an uncancelled pole/zero pair at z = 1 gives an infinite modulus margin: pairs at z = 1 (and
  s = 0) are cancelled before the analysis (``cancel_boundary_pairs``);
- crossovers above the Nyquist frequency (aliases): only 0 < omega <= pi/dt is searched;
- a Nyquist encirclement count that flips with rounding: stability is decided by the closed-loop
  eigenvalues; the Nyquist count (``nyquist_count``) is computed on two indentations and is
  reported as ambiguous when they disagree, never trusted over the poles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import eigvals as generalized_eigvals

from toolbox.analysis.brent import bounded_minimum, brent_root
from toolbox.analysis.crossings import (
    ZERO_MAGNITUDE,
    PencilError,
    gain_candidates,
    gain_crossings,
    log_modulus,
    merge,
    peak_modulus,
    real_candidates,
    real_crossings,
    relative_imag,
    sensitivity,
    top_frequency,
)
from toolbox.analysis.freqresp import FrequencyResponse, evaluate, response, response_matrix
from toolbox.analysis.loops import StateSpaceData
from toolbox.analysis.stability import STABILITY_TOL, is_stable, unstable, unstable_of

__all__ = [
    "STABILITY_TOL", "MarginSet", "disk_gain_interval", "disk_gain_phase", "evaluate",
    "frequency_grid", "is_stable", "margins", "mimo_disk_margin", "on_axis", "response",
    "unstable", "with_delay",
]

POLE_MAGNITUDE = 1e12  # |L| beyond this at a "crossing" means a pole, not a crossing
MAX_GRID_POINTS = 20000


@dataclass(frozen=True)
class MarginSet:
    """Margins of one loop (SI; ``inf`` where a margin does not exist, e.g. no crossover).

    When ``stable`` is False the closed loop is unstable and the margin fields hold the
    frequency-domain values only (they are not margins; ``as_dict`` gives None for them).
    """

    discrete: bool
    dt: float
    stable: bool
    unstable_poles: tuple[complex, ...]
    gain_margin: float
    phase_crossover_rad_s: float
    phase_margin_deg: float
    gain_crossover_rad_s: float
    delay_margin_s: float
    modulus_margin: float
    modulus_frequency_rad_s: float
    disk_margin: float
    disk_gain_margin_db: float
    disk_phase_margin_deg: float
    phase_crossovers: tuple[float, ...] = ()
    gain_crossovers: tuple[float, ...] = ()
    phase_margins_deg: tuple[float, ...] = ()
    notes: tuple[str, ...] = field(default=())
    gain_margins: tuple[float, ...] = ()  # 1/|L| at each phase crossover, in that order
    delay_margins_s: tuple[float, ...] = ()  # mod(PM_i, 360 deg) / omega_i at each crossover
    disk_frequency_rad_s: float = math.nan  # where |S - 1/2| peaks (inf: the limit s -> inf)

    @property
    def gain_margin_db(self) -> float:
        return 20 * math.log10(self.gain_margin) if self.gain_margin > 0 else -math.inf

    @property
    def delay_margin_samples(self) -> float | None:
        return self.delay_margin_s / self.dt if self.discrete else None

    def as_dict(self) -> dict[str, float | None]:
        """The JSON margin set: infinite or missing values as None (see ``json_value``); all
        None, with ``stable`` false, for an unstable closed loop."""
        values = {
            "gain_margin_db": self.gain_margin_db,
            "phase_margin_deg": self.phase_margin_deg,
            "gain_crossover_rad_s": self.gain_crossover_rad_s,
            "phase_crossover_rad_s": self.phase_crossover_rad_s,
            "delay_margin_s": self.delay_margin_s,
            "modulus_margin": self.modulus_margin,
            "disk_margin": self.disk_margin,
        }
        if self.discrete:
            values["delay_margin_samples"] = self.delay_margin_samples
        out: dict = {}
        infinite = []
        for key, value in values.items():
            if not self.stable and not key.endswith("_rad_s"):
                out[key] = None
            elif value is None or not math.isfinite(value):
                out[key] = None
                if value is not None and not math.isnan(value):
                    infinite.append(key)
            else:
                out[key] = float(value)
        out["infinite"] = infinite
        out["stable"] = bool(self.stable)
        out["unstable_poles"] = [[p.real, p.imag] for p in self.unstable_poles]
        return out


# ---- frequency grid --------------------------------------------------------------------------
def channel(ss: StateSpaceData, i: int) -> StateSpaceData:
    """The SISO element L_ii of a square loop (the other channels open)."""
    return StateSpaceData(ss.a, ss.b[:, [i]], ss.c[[i], :], ss.d[[i]][:, [i]], ss.dt)


def _as_frequencies(points: np.ndarray, ss: StateSpaceData) -> np.ndarray:
    """Corner frequencies [rad/s] of poles or zeros: |s|, or |ln z| / dt."""
    points = np.asarray(points, dtype=complex)
    points = points[np.isfinite(points)]
    if ss.is_discrete:
        points = points[np.abs(points) > 0]
        return np.abs(np.log(points)) / ss.dt
    return np.abs(points)


def transmission_zeros(ss: StateSpaceData) -> np.ndarray:
    """Finite zeros of a SISO loop: generalised eigenvalues of [[A, b], [c, d]] vs diag(I, 0)."""
    n = ss.a.shape[0]
    if n == 0:
        return np.zeros(0, complex)
    m = np.block([[ss.a, ss.b], [ss.c, ss.d]])
    e = np.zeros_like(m)
    e[:n, :n] = np.eye(n)
    if not np.all(np.isfinite(m)):
        return np.zeros(0, complex)
    with np.errstate(all="ignore"):
        z = generalized_eigvals(m, e)
    return z[np.isfinite(z)]


def characteristic_frequencies(ss: StateSpaceData,
                               crossings: list[np.ndarray] | None = None) -> np.ndarray:
    """Every frequency where the loop's response can turn: its poles and zeros (corners) and
    its gain and phase crossovers (from the pencils, refined on L: independent of any grid),
    per diagonal element of a square loop. ``crossings``: the SISO loop's, if known."""
    corners = [_as_frequencies(np.linalg.eigvals(ss.a), ss)] if ss.a.size else []
    found: list[np.ndarray] = []
    for i in range(min(ss.n_channels, ss.b.shape[1])):
        siso = channel(ss, i)
        corners.append(_as_frequencies(transmission_zeros(siso), ss))
        if crossings is not None and ss.n_channels == 1:
            found.extend(crossings)
            continue
        fr = FrequencyResponse(siso)
        try:  # refined: a raw pencil eigenvalue can be a rounding artefact far off scale
            found.append(gain_crossings(siso, 1.0, fr)[0])
            found.append(real_crossings(siso, fr)[0])
        except PencilError:  # the grid then spans the corners alone
            pass
    c = np.concatenate(corners) if corners else np.zeros(0)
    c = c[np.isfinite(c) & (c > 0)]
    if c.size:  # an eigenvalue at rounding level (an integrator's 1e-17) is not a corner
        c = c[c > 1e-14 * c.max()]
    f = np.concatenate([c, *found]) if found else c
    return f[np.isfinite(f) & (f > 0)]


def frequency_grid(ss: StateSpaceData, per_decade: int = 500, decades: float = 3.0,
                   crossings: list[np.ndarray] | None = None,
                   frequencies: np.ndarray | None = None) -> np.ndarray:
    """Dense log grid spanning every corner (pole, zero) and every gain and phase crossover of
    the loop (square loops: of each diagonal element), ``decades`` beyond each side; discrete
    loops end at Nyquist. For Bode and Nyquist plots and the margins' grid search.
    ``frequencies``: ``characteristic_frequencies(ss)``, when the caller has them."""
    f = characteristic_frequencies(ss, crossings) if frequencies is None else frequencies
    top = math.pi / ss.dt if ss.is_discrete else None
    if f.size:
        lo, hi = f.min() / 10 ** decades, f.max() * 10 ** decades
    else:
        lo, hi = 1e-3, 1e3
    if top is not None:
        hi = top
        lo = min(lo, hi * 1e-6)
    lo = min(lo, hi * 1e-6)
    n = int(min(MAX_GRID_POINTS, max(200, per_decade * math.log10(hi / lo))))
    w = np.logspace(math.log10(lo), math.log10(hi), n)
    if top is not None:  # exactly pi/dt, not 10 ** log10(pi/dt) (``on_axis``)
        w[-1] = top
    return w


def on_axis(omega: np.ndarray, dt: float) -> np.ndarray:
    """The one grid rule of every discrete analysis: the points of ``omega`` [rad/s] in
    0 < omega < pi/dt, then exactly pi/dt (z = -1). 10 ** log10(pi/dt) is 1 ulp above or below
    pi/dt for many dt (0.02, 0.004, 0.1, ...): a filter ``omega <= pi/dt`` would drop the
    Nyquist point, where a loop with a one-step measurement delay often has its smallest
    margin. Continuous loops (dt = 0): the positive points, unchanged."""
    omega = np.asarray(omega, dtype=float)
    if dt <= 0:
        return omega[omega > 0]
    top = math.pi / dt
    return np.append(omega[(omega > 0) & (omega < top)], top)


def _response_matrix(ss: StateSpaceData, omega: np.ndarray) -> np.ndarray:
    return response_matrix(ss, omega)


def with_delay(ss: StateSpaceData, delay_s: float, pade_order: int = 8) -> StateSpaceData:
    """The loop followed by the same delay on every channel: z^-n (n = round(delay/dt)) or a
    Pade approximant of order ``pade_order``."""
    if delay_s <= 0:
        return ss
    if ss.is_discrete:
        n = round(delay_s / ss.dt)
        if n == 0:
            return ss
        shift_a = np.eye(n, k=-1)
        shift_b = np.zeros((n, 1))
        shift_b[0, 0] = 1.0
        shift_c = np.zeros((1, n))
        shift_c[0, -1] = 1.0
        da, db, dc, dd = shift_a, shift_b, shift_c, np.zeros((1, 1))
    else:
        da, db, dc, dd = _pade_ss(delay_s, pade_order)
    p = ss.n_channels
    if p > 1:
        eye = np.eye(p)
        da, db, dc, dd = (np.kron(eye, m) for m in (da, db, dc, dd))
    # series: e -> L -> delay -> y
    na, nd = ss.a.shape[0], da.shape[0]
    a = np.block([[ss.a, np.zeros((na, nd))], [db @ ss.c, da]])
    b = np.vstack([ss.b, db @ ss.d])
    c = np.hstack([dd @ ss.c, dc])
    return StateSpaceData(a, b, c, dd @ ss.d, ss.dt)


def pade_coefficients(delay_s: float, order: int) -> tuple[np.ndarray, np.ndarray]:
    """(num, den) of the (order, order) Pade approximant of e^{-s T}, highest power first.

    den_k = (2n - k)! n! / ((2n)! k! (n - k)!) T^k, num_k = (-1)^k den_k (Baker, Pade
    approximants), the same as python-control's ``pade``.
    """
    n = order
    den = [math.factorial(2 * n - k) * math.factorial(n)
           / (math.factorial(2 * n) * math.factorial(k) * math.factorial(n - k)) * delay_s ** k
           for k in range(n + 1)]
    num = [(-1) ** k * c for k, c in enumerate(den)]
    return np.array(num[::-1]) / den[-1], np.array(den[::-1]) / den[-1]


def _pade_ss(delay_s: float, order: int):
    # realised for a unit delay and time-scaled (s T -> s): the coefficients stay moderate
    num, den = pade_coefficients(1.0, order)
    a, b, c, d = tf_to_ss(num, den)
    return a / delay_s, b / delay_s, c, d


def tf_to_ss(num, den) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Controllable canonical realisation of a proper SISO num/den (highest power first).

    Written here rather than taken from scipy.signal, whose import alone costs about a second.
    """
    num = np.atleast_1d(np.asarray(num, dtype=float))
    den = np.atleast_1d(np.asarray(den, dtype=float))
    nz = np.flatnonzero(den)
    den = den[nz[0]:]
    n = len(den) - 1
    if len(np.trim_zeros(num, "f")) > n + 1:
        raise ValueError("improper transfer function")
    num = np.concatenate([np.zeros(n + 1 - len(num)), num]) / den[0]
    den = den / den[0]
    d = num[0]
    if n == 0:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[d]])
    a = np.zeros((n, n))
    a[0, :] = -den[1:]
    a[1:, :-1] = np.eye(n - 1)
    b = np.zeros((n, 1))
    b[0, 0] = 1.0
    c = (num[1:] - d * den[1:]).reshape(1, n)
    return a, b, c, np.array([[d]])


# ---- margins ---------------------------------------------------------------------------------
def margins(ss: StateSpaceData, omega: np.ndarray | None = None) -> MarginSet:
    """Every margin of the SISO loop ``ss`` (see the module docstring for the definitions).

    ``omega`` replaces the grid of the grid search (the pencils' crossings are found anyway)."""
    if ss.n_channels != 1:
        raise ValueError("margins() is for single loops; use mimo_disk_margin or "
                         "common_margins for the 2x2 loop")
    notes: list[str] = []
    fr = FrequencyResponse(ss)
    top = top_frequency(ss)
    try:
        cand_g, cand_r = gain_candidates(ss, 1.0), real_candidates(ss)
    except PencilError:
        cand_g, cand_r = np.zeros(0), np.zeros(0)
        notes.append("the crossing pencils did not converge (LAPACK): crossovers from the grid "
                     "search alone")
    exact_c = gain_crossings(ss, 1.0, fr, cand=cand_g)[0]
    exact_r = real_crossings(ss, fr, cand=cand_r)[0]
    w = frequency_grid(ss, crossings=[exact_c, exact_r]) if omega is None \
        else np.asarray(omega, dtype=float)
    if ss.is_discrete:
        if np.any(w > top * (1 + 1e-12)):
            notes.append("frequencies above Nyquist dropped")
    w = on_axis(w, ss.dt)  # z = -1 always belongs to the search
    with np.errstate(all="ignore"):
        lw = fr.siso(w)
    bad = unstable_of(ss.closed_loop_a(), ss.is_discrete)

    # gain crossovers |L| = 1: the pencil's, and the grid's sign changes (merged)
    with np.errstate(all="ignore"):
        logmag = np.log(np.abs(lw))
    wc = merge([*exact_c, *_roots(log_modulus(fr), w, logmag, top)])
    # phase crossovers: L real (Im L / |L| changes sign) with Re L < 0
    with np.errstate(all="ignore"):
        rel = lw.imag / np.abs(lw)
    w180 = merge([*exact_r, *_roots(relative_imag(fr), w[:-1] if ss.is_discrete else w,
                                    rel[:-1] if ss.is_discrete else rel, top)])
    w180 = w180[w180 < top * (1 - 1e-10)] if math.isfinite(top) else w180
    ends = [0.0] + ([top] if math.isfinite(top) else [])
    with np.errstate(all="ignore"):
        l_ends = fr.siso(np.array(ends), exact=True)
    for w_end, l_end in zip(ends, l_ends, strict=True):
        # L of real coefficients is real at omega = 0 and at z = -1: a crossing when negative
        if np.isfinite(l_end) and l_end.real < 0:
            w180 = np.append(w180, w_end)
    w180 = np.sort(w180)
    with np.errstate(all="ignore"):
        resp180 = fr.siso(w180, exact=True) if w180.size else np.zeros(0, complex)
    keep = np.isfinite(resp180) & (resp180.real < 0) & (np.abs(resp180) < POLE_MAGNITUDE) \
        & (np.abs(resp180) > ZERO_MAGNITUDE)  # the grid search's too (see crossings.py)
    dropped = int(np.sum(~np.isfinite(resp180) | (np.abs(resp180) >= POLE_MAGNITUDE)))
    if dropped:
        notes.append(f"{dropped} phase crossing(s) at a pole dropped (python-control issue 784)")
    w180, resp180 = w180[keep], resp180[keep]

    gms = 1 / np.abs(resp180)
    if gms.size:
        i = int(np.argmin(np.abs(np.log(gms))))
        gm, w_gm = float(gms[i]), float(w180[i])
    else:
        gm, w_gm = math.inf, math.nan

    respc = fr.siso(wc, exact=True) if wc.size else np.zeros(0, complex)
    pms = np.remainder(np.degrees(np.angle(respc)), 360.0) - 180.0
    delays = np.radians(np.remainder(pms, 360.0)) / wc if wc.size else np.zeros(0)
    if pms.size:
        j = int(np.argmin(np.abs(pms)))
        pm, w_pm = float(pms[j]), float(wc[j])
        dm = float(np.min(delays))
    else:
        pm, w_pm, dm = math.inf, math.nan, math.inf
    if not ss.is_discrete and abs(float(ss.d[0, 0])) >= 1:
        dm = 0.0  # |L(j inf)| >= 1: the delayed curve circles -1 at ever higher frequency
        notes.append("|L(j inf)| >= 1: no delay is tolerated (delay margin 0)")

    mm, w_mm, alpha, w_disk = _modulus_and_disk(ss, w)
    dgm, dpm = disk_gain_phase(alpha)
    return MarginSet(
        discrete=ss.is_discrete, dt=ss.dt, stable=bool(bad.size == 0),
        unstable_poles=tuple(complex(p) for p in bad),
        gain_margin=gm, phase_crossover_rad_s=w_gm, phase_margin_deg=pm,
        gain_crossover_rad_s=w_pm, delay_margin_s=dm, modulus_margin=float(mm),
        modulus_frequency_rad_s=float(w_mm), disk_margin=float(alpha),
        disk_gain_margin_db=dgm, disk_phase_margin_deg=dpm,
        phase_crossovers=tuple(float(x) for x in w180), gain_crossovers=tuple(float(x) for x in wc),
        phase_margins_deg=tuple(float(x) for x in pms), notes=tuple(notes),
        gain_margins=tuple(float(x) for x in gms), delay_margins_s=tuple(float(x) for x in delays),
        disk_frequency_rad_s=float(w_disk),
    )


def _modulus_and_disk(ss: StateSpaceData, w: np.ndarray) -> tuple[float, float, float, float]:
    """(min |1 + L|, omega there, balanced disk margin 1 / max |S - 1/2|, omega there), from
    the H-infinity peaks of S and S - 1/2 (level sets: no grid can hide a peak)."""
    s = sensitivity(ss)
    if s is None:
        return 0.0, math.inf, 0.0, math.inf
    peak_s, w_mm = peak_modulus(s, w)
    peak_d, w_disk = peak_modulus(sensitivity(ss, 0.5), w)
    mm = 1 / peak_s if peak_s > 0 else math.inf
    alpha = 1 / peak_d if peak_d > 0 else math.inf
    return mm, w_mm, alpha, w_disk


def disk_gain_phase(alpha: float) -> tuple[float, float]:
    """Balanced disk margin alpha -> (gain margin dB, phase margin deg) of its disk."""
    if not math.isfinite(alpha):
        return math.inf, math.inf
    if alpha >= 2:  # the disk reaches infinite gain (python-control: phase margin 90 deg)
        g_min = (1 - alpha / 2) / (1 + alpha / 2)
        return (20 * math.log10(1 / g_min) if g_min > 0 else math.inf), 90.0
    g_min, g_max = disk_gain_interval(alpha)
    gm_db = 20 * math.log10(min(1 / g_min, g_max))
    cos_pm = (1 + g_min * g_max) / (g_min + g_max)
    pm = math.degrees(math.acos(cos_pm)) if abs(cos_pm) < 1 else math.inf
    return gm_db, pm


def disk_gain_interval(alpha: float) -> tuple[float, float]:
    """The real gains (g_min, g_max) on the balanced disk of size alpha (< 2)."""
    return (1 - alpha / 2) / (1 + alpha / 2), (1 + alpha / 2) / (1 - alpha / 2)


def mimo_disk_margin(ss: StateSpaceData, omega: np.ndarray | None = None) -> tuple[float, float]:
    """Multivariable (simultaneous, independent per loop) balanced disk margin of a 2x2 loop.

    alpha = 1 / max_omega mu(S - I/2) with mu for two complex scalar blocks; for two blocks the
    D-scaled bound min_d sigma_max(D M D^-1), D = diag(d, 1), equals mu (Doyle 1982), so the
    value is exact, not an upper bound. Returns (alpha, omega at the peak).
    """
    w = frequency_grid(ss, per_decade=100) if omega is None else np.asarray(omega, float)
    if ss.is_discrete:  # the Nyquist point always in (``on_axis``)
        w = on_axis(w, ss.dt)
    s_half = half_sensitivity(ss)
    if s_half is None:
        return 0.0, 0.0  # I + D singular: the loop is ill-posed, no margin at all
    fr = FrequencyResponse(s_half)
    with np.errstate(all="ignore"):
        mus = np.nan_to_num(mu2(fr.matrix(w)), nan=0.0)
    k = int(np.argmax(mus))
    lo, hi = w[max(k - 1, 0)], w[min(k + 1, len(w) - 1)]

    def neg_mu(x: float) -> float:
        return -float(mu2(fr.matrix(np.array([x]))[0]))

    best_w, best = w[k], mus[k]
    if hi > lo:
        x, fx = bounded_minimum(neg_mu, lo, hi, lo * 1e-10)
        if -fx > best:
            best_w, best = x, -fx
    return (1 / best if best > 0 else math.inf), float(best_w)


def half_sensitivity(ss: StateSpaceData) -> StateSpaceData | None:
    """S - I/2 of a square loop, S = (I + L)^-1, from the closed loop's own realisation (None
    when I + D is singular: the loop is ill-posed). Not by inverting I + L point by point:
    near an open-loop pole (an integrator, at the grid's 1e-16 rad/s) I + L is huge and
    rank-deficient in its leading term, and its inverse rounds to a singular matrix."""
    eye = np.eye(ss.c.shape[0])
    try:
        e = np.linalg.inv(eye + ss.d)
    except np.linalg.LinAlgError:
        return None
    return StateSpaceData(ss.a - ss.b @ e @ ss.c, ss.b @ e, -e @ ss.c, e - 0.5 * eye, ss.dt)


def mu2(m: np.ndarray) -> np.ndarray:
    """mu of 2x2 complex matrices (shape (..., 2, 2)) for a diagonal complex structure.

    mu = min_d sigma_max(D M D^-1), D = diag(d, 1). Scaling keeps |m11|, |m22|, |m12 m21| and
    det M; sigma_max^2 = (F + sqrt(F^2 - 4 |det|^2)) / 2 with F the squared Frobenius norm is
    smallest when |m12| d = |m21| / d (both off-diagonal moduli sqrt|m12 m21|). sigma_max is
    then taken as the largest eigenvalue of the scaled M^H M, (p + r)/2 + sqrt(((p - r)/2)^2 +
    |q|^2): a sum of squares, accurate to eps. The form with F and det cancels when the two
    singular values are close (M near I/2, the high- and low-frequency ends of a PI loop) and
    loses half the digits there (1e-9 relative noise on a disk margin of 2: a false FAIL).
    """
    m11, m12, m21, m22 = m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1]
    off = np.sqrt(np.abs(m12) * np.abs(m21))  # both off-diagonal moduli after scaling
    with np.errstate(invalid="ignore"):
        u12 = np.exp(1j * np.angle(m12)) * off
        u21 = np.exp(1j * np.angle(m21)) * off
    a2, b2, c2 = np.abs(m11) ** 2, np.abs(m22) ** 2, off ** 2
    half_gap = 0.5 * (a2 - b2)  # (p - r) / 2, p = |m11|^2 + c, r = c + |m22|^2
    q = np.conj(m11) * u12 + np.conj(u21) * m22
    return np.sqrt(0.5 * (a2 + b2) + c2 + np.sqrt(half_gap ** 2 + np.abs(q) ** 2))


# ---- helpers ---------------------------------------------------------------------------------
def _roots(fun, w: np.ndarray, values: np.ndarray, top: float = math.inf) -> list[float]:
    """Refined zeros of ``fun`` where ``values`` (fun on the grid w) changes sign."""
    sign = np.sign(values)
    idx = np.flatnonzero((sign[:-1] * sign[1:] < 0) & np.isfinite(values[:-1])
                         & np.isfinite(values[1:]))
    out = []
    for i in idx:  # the grid's values are modal; the bracket is confirmed on ``fun`` (solves)
        f_lo, f_hi = fun(w[i]), fun(w[i + 1])
        if math.isfinite(f_lo) and math.isfinite(f_hi) and f_lo * f_hi <= 0:
            out.append(brent_root(fun, w[i], w[i + 1], xtol=w[i] * 1e-15, rtol=1e-15))
    out.extend(w[np.flatnonzero(values == 0)].tolist())
    return [x for x in out if 0 < x <= top]


def cancel_boundary_pairs(num: np.ndarray, den: np.ndarray, discrete: bool,
                          tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray, int]:
    """Cancel pole/zero pairs at z = 1 (discrete) or s = 0 (continuous) of num/den.

    A pair left there makes python-control report an infinite modulus margin; the pair is not a
    property of the loop, only of how it was written (e.g. an angle difference over a step).
    Returns (num, den, number of pairs cancelled).
    """
    point = 1.0 if discrete else 0.0
    num = np.atleast_1d(np.asarray(num, dtype=float))
    den = np.atleast_1d(np.asarray(den, dtype=float))
    count = 0

    def vanishes(poly: np.ndarray) -> bool:
        # a root at the point, by the residual (roots of clustered polynomials are imprecise)
        scale = np.sum(np.abs(poly))
        return len(poly) > 1 and abs(np.polyval(poly, point)) <= tol * scale

    while vanishes(num) and vanishes(den):
        num, _ = np.polydiv(num, [1.0, -point])
        den, _ = np.polydiv(den, [1.0, -point])
        count += 1
    return num, den, count


def from_tf(num, den, dt: float = 0.0) -> StateSpaceData:
    """A SISO loop from a transfer function num/den (z or s), boundary pairs cancelled."""
    num, den, _ = cancel_boundary_pairs(num, den, dt > 0)
    a, b, c, d = tf_to_ss(num, den)
    return StateSpaceData(np.atleast_2d(a), np.atleast_2d(b), np.atleast_2d(c),
                          np.atleast_2d(d), dt)
