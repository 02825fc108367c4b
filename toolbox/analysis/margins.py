"""Stability margins of one loop (continuous or discrete), computed on its frequency response.

Definitions (L the loop e -> y, unity negative feedback; omega in rad/s; discrete loops are
evaluated at z = e^{j omega dt} for 0 < omega <= pi/dt, the Nyquist frequency):
- gain margin GM = 1/|L| at a phase crossover (L real and negative); of several, the one closest
  to 1 in log scale (python-control's choice), in ratio and dB;
- phase margin PM = angle(L) + 180 deg wrapped to [-180, 180) at a gain crossover |L| = 1; of
  several, the smallest in magnitude (python-control's choice);
- delay margin: the smallest extra delay that puts a gain crossover on -1:
  min over crossovers of mod(PM_i, 360 deg) / omega_i  [s] (and in samples for discrete loops);
- modulus margin min |1 + L| (the distance of the Nyquist curve to -1);
- disk margin (balanced, skew 0, as python-control ``disk_margins``): alpha = 1 / max |S - 1/2|
  with S = 1/(1 + L); the loop stays stable for any gain/phase factor in the disk it bounds.

Crossings are bracketed on a dense log grid and refined by Brent's method; extrema by bounded
scalar minimisation. Guards against python-control's known defects on discrete loops:
- issue 784: a spurious phase crossover at omega = 0 (GM about 0) for loops with an integrator:
  the grid starts above 0 and crossings where |L| is beyond 1e12 (a pole) are dropped;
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
from scipy.optimize import brentq, minimize_scalar

from toolbox.analysis.loops import StateSpaceData

POLE_MAGNITUDE = 1e12  # |L| beyond this at a "crossing" means a pole, not a crossing
STABILITY_TOL = 1e-9  # a closed-loop pole within this of the boundary counts as unstable


@dataclass(frozen=True)
class MarginSet:
    """Margins of one loop (SI; ``inf`` where a margin does not exist, e.g. no crossover)."""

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

    @property
    def gain_margin_db(self) -> float:
        return 20 * math.log10(self.gain_margin) if self.gain_margin > 0 else -math.inf

    @property
    def delay_margin_samples(self) -> float | None:
        return self.delay_margin_s / self.dt if self.discrete else None

    def as_dict(self) -> dict[str, float | None]:
        """The JSON margin set: infinite or missing values as None (see ``json_value``)."""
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
            if value is None or not math.isfinite(value):
                out[key] = None
                if value is not None and not math.isnan(value):
                    infinite.append(key)
            else:
                out[key] = float(value)
        out["infinite"] = infinite
        out["stable"] = bool(self.stable)
        out["unstable_poles"] = [[p.real, p.imag] for p in self.unstable_poles]
        return out


# ---- frequency grid and response -----------------------------------------------------------
def frequency_grid(ss: StateSpaceData, per_decade: int = 500) -> np.ndarray:
    """Dense log grid covering every corner of the loop (3 decades beyond), up to Nyquist."""
    poles = np.linalg.eigvals(ss.a) if ss.a.size else np.zeros(0)
    if ss.is_discrete:
        with np.errstate(divide="ignore"):
            corners = np.abs(np.log(poles[np.abs(poles) > 0].astype(complex))) / ss.dt
        top = math.pi / ss.dt
    else:
        corners = np.abs(poles)
        top = None
    corners = corners[corners > 1e-9]
    lo = (corners.min() if corners.size else 1.0) * 1e-3
    hi = top if top is not None else (corners.max() if corners.size else 1.0) * 1e3
    lo = min(lo, hi * 1e-6)
    n = max(200, int(per_decade * math.log10(hi / lo)))
    return np.logspace(math.log10(lo), math.log10(hi), n)


def response(ss: StateSpaceData, omega: np.ndarray) -> np.ndarray:
    """SISO L at each omega (vectorised solves, no polynomial cancellation)."""
    return _response_matrix(ss, omega)[:, 0, 0]


def _response_matrix(ss: StateSpaceData, omega: np.ndarray) -> np.ndarray:
    omega = np.atleast_1d(np.asarray(omega, dtype=float))
    point = np.exp(1j * omega * ss.dt) if ss.is_discrete else 1j * omega
    n = ss.a.shape[0]
    if n == 0:
        return np.broadcast_to(ss.d.astype(complex), (len(omega), *ss.d.shape)).copy()
    return evaluate(ss, point)


def evaluate(ss: StateSpaceData, point: np.ndarray) -> np.ndarray:
    """L at the complex points (shape (k, p, m)).

    Modal form c V diag(1 / (p - lambda)) V^-1 b + d when A is well diagonalisable (cond(V) <
    1e6: the error stays below ~1e-10 relative), batched solves of (p I - A) x = b otherwise.
    """
    point = np.atleast_1d(np.asarray(point, dtype=complex))
    n = ss.a.shape[0]
    lam, vec = np.linalg.eig(ss.a)
    if np.linalg.cond(vec) < 1e6:
        left = ss.c @ vec
        right = np.linalg.solve(vec, ss.b.astype(complex))
        with np.errstate(all="ignore"):
            inv = 1.0 / (point[:, None] - lam[None, :])
        return np.einsum("pi,ki,im->kpm", left, inv, right) + ss.d[None]
    mats = point[:, None, None] * np.eye(n)[None] - ss.a[None]
    with np.errstate(all="ignore"):
        x = np.linalg.solve(mats, np.broadcast_to(ss.b, (len(point), *ss.b.shape)))
    return ss.c[None] @ x + ss.d[None]


# ---- stability -------------------------------------------------------------------------------
def unstable(poles: np.ndarray, discrete: bool) -> np.ndarray:
    """The poles on or beyond the stability boundary."""
    if discrete:
        return poles[np.abs(poles) >= 1 - STABILITY_TOL]
    return poles[poles.real >= -STABILITY_TOL]


def is_stable(a: np.ndarray, discrete: bool) -> bool:
    return a.size == 0 or unstable(np.linalg.eigvals(a), discrete).size == 0


def with_delay(ss: StateSpaceData, delay_s: float, pade_order: int = 8) -> StateSpaceData:
    """The loop followed by a delay: z^-n (n = round(delay/dt)) or a Pade approximant."""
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
    num, den = pade_coefficients(delay_s, order)
    return tf_to_ss(num, den)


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
    """Every margin of the SISO loop ``ss`` (see the module docstring for the definitions)."""
    if ss.n_channels != 1:
        raise ValueError("margins() is for single loops; use mimo_disk_margin for the 2x2 loop")
    notes: list[str] = []
    w = frequency_grid(ss) if omega is None else np.asarray(omega, dtype=float)
    if ss.is_discrete:
        nyq = math.pi / ss.dt
        if np.any(w > nyq * (1 + 1e-12)):
            notes.append("frequencies above Nyquist dropped")
        w = w[(w > 0) & (w < nyq)]
        w = np.append(w, nyq)  # z = -1 always belongs to the search
    else:
        w = w[w > 0]
    lw = response(ss, w)
    poles = np.linalg.eigvals(ss.closed_loop_a())
    bad = unstable(poles, ss.is_discrete)

    def mag_log(x: float) -> float:
        return math.log(abs(response(ss, np.array([x]))[0]))

    def imag_rel(x: float) -> float:
        v = response(ss, np.array([x]))[0]
        return v.imag / abs(v)

    # gain crossovers |L| = 1
    logmag = np.log(np.abs(lw))
    wc = _roots(mag_log, w, logmag)
    # phase crossovers: Im L = 0 with Re L < 0 (sign changes of Im L / |L|)
    rel = lw.imag / np.abs(lw)
    w180 = _roots(imag_rel, w, rel)
    if ss.is_discrete and abs(lw[-1].imag) <= 1e-12 * abs(lw[-1]) and lw[-1].real < 0:
        w180 = np.append(w180, w[-1])  # z = -1: L is real there (real coefficients)
    resp180 = response(ss, w180) if w180.size else np.zeros(0, complex)
    keep = (resp180.real < 0) & (np.abs(resp180) < POLE_MAGNITUDE)
    dropped = int(np.sum((resp180.real < 0) & ~keep))
    if dropped:
        notes.append(f"{dropped} phase crossing(s) at a pole dropped (python-control issue 784)")
    w180, resp180 = w180[keep], resp180[keep]
    if w180.size:  # a root found twice (grid point and bracket) counts once
        order = np.argsort(w180)
        w180, resp180 = w180[order], resp180[order]
        first = np.concatenate([[True], np.diff(w180) > 1e-12 * w180[1:]])
        w180, resp180 = w180[first], resp180[first]

    gms = 1 / np.abs(resp180)
    if gms.size:
        i = int(np.argmin(np.abs(np.log(gms))))
        gm, w_gm = float(gms[i]), float(w180[i])
    else:
        gm, w_gm = math.inf, math.nan

    respc = response(ss, wc) if wc.size else np.zeros(0, complex)
    pms = np.remainder(np.degrees(np.angle(respc)), 360.0) - 180.0
    if pms.size:
        j = int(np.argmin(np.abs(pms)))
        pm, w_pm = float(pms[j]), float(wc[j])
        delays = np.radians(np.remainder(pms, 360.0)) / wc
        dm = float(np.min(delays))
    else:
        pm, w_pm, dm = math.inf, math.nan, math.inf

    mm, w_mm = _minimum(lambda x: abs(1 + response(ss, np.array([x]))[0]), w,
                        np.abs(1 + lw))
    dist = np.abs(1 / (1 + lw) - 0.5)
    peak, _ = _minimum(lambda x: -abs(1 / (1 + response(ss, np.array([x]))[0]) - 0.5), w, -dist)
    if not ss.is_discrete:
        # s -> infinity: L -> D (grid ends 3 decades past the last corner, the limit is exact)
        d = float(ss.d[0, 0])
        mm = min(mm, abs(1 + d))
        peak = min(peak, -abs(1 / (1 + d) - 0.5))
    alpha = 1 / -peak if peak < 0 else math.inf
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
    )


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
    if ss.is_discrete:
        w = w[(w > 0) & (w <= math.pi / ss.dt)]
    lw = _response_matrix(ss, w)
    eye = np.eye(lw.shape[1])
    m = np.linalg.inv(eye[None] + lw) - 0.5 * eye[None]
    mus = mu2(m)
    k = int(np.argmax(mus))
    lo, hi = w[max(k - 1, 0)], w[min(k + 1, len(w) - 1)]

    def neg_mu(x: float) -> float:
        mk = np.linalg.inv(eye + _response_matrix(ss, np.array([x]))[0]) - 0.5 * eye
        return -float(mu2(mk))

    best_w, best = w[k], mus[k]
    if hi > lo:
        res = minimize_scalar(neg_mu, bounds=(lo, hi), method="bounded",
                              options={"xatol": lo * 1e-10})
        if -res.fun > best:
            best_w, best = res.x, -res.fun
    return (1 / best if best > 0 else math.inf), float(best_w)


def mu2(m: np.ndarray) -> np.ndarray:
    """mu of 2x2 complex matrices (shape (..., 2, 2)) for a diagonal complex structure.

    mu = min_d sigma_max(D M D^-1), D = diag(d, 1). Scaling keeps |m11|, |m22|, |m12 m21| and
    det M; sigma_max^2 = (F + sqrt(F^2 - 4 |det|^2)) / 2 with F the squared Frobenius norm,
    smallest when |m12| d = |m21| / d, i.e. F = |m11|^2 + |m22|^2 + 2 |m12 m21| (closed form).
    """
    f = (np.abs(m[..., 0, 0]) ** 2 + np.abs(m[..., 1, 1]) ** 2
         + 2 * np.abs(m[..., 0, 1] * m[..., 1, 0]))
    det = np.abs(m[..., 0, 0] * m[..., 1, 1] - m[..., 0, 1] * m[..., 1, 0])
    return np.sqrt((f + np.sqrt(np.maximum(f * f - 4 * det * det, 0.0))) / 2)


# ---- helpers ---------------------------------------------------------------------------------
def _roots(fun, w: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Refined zeros of ``fun`` where ``values`` (fun on the grid w) changes sign."""
    sign = np.sign(values)
    idx = np.flatnonzero((sign[:-1] * sign[1:] < 0) & np.isfinite(values[:-1])
                         & np.isfinite(values[1:]))
    out = []
    for i in idx:
        out.append(brentq(fun, w[i], w[i + 1], xtol=w[i] * 1e-14, rtol=1e-14))
    exact = np.flatnonzero(values == 0)
    out.extend(w[exact].tolist())
    return np.array(sorted(out))


def _minimum(fun, w: np.ndarray, values: np.ndarray) -> tuple[float, float]:
    """Refined minimum of ``fun`` around the grid minimum of ``values``: (min, argmin)."""
    k = int(np.nanargmin(values))
    best, best_w = float(values[k]), float(w[k])
    lo, hi = w[max(k - 1, 0)], w[min(k + 1, len(w) - 1)]
    if hi > lo:
        res = minimize_scalar(fun, bounds=(lo, hi), method="bounded",
                              options={"xatol": lo * 1e-12})
        if res.fun < best:
            best, best_w = float(res.fun), float(min(max(res.x, lo), hi))
    return best, best_w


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
