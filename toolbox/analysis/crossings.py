"""Exact crossings of a SISO loop's frequency response, found without a frequency grid.

Where |L| = gamma and where L is real are the finite eigenvalues, on the imaginary axis
(continuous) or the unit circle (discrete), of pencils M - p N built from the realisation
(A, b, c, d) in descriptor form (the Hamiltonian / symplectic pencils; they need no inverse of
A, of d or of d^2 - gamma^2). With x' = A x + b u, xi the state of the mirrored loop L(-s)
(L(1/z)) and v = (x, xi, u):
- |L| = 1 (gamma: c, d scaled by 1/gamma): 1 - L(-s) L(s) = 0 on s = j omega, since
  L(-j omega) = conj L(j omega) for real coefficients; 1 - L(1/z) L(z) = 0 on |z| = 1;
- L real: L(s) - L(-s) = 0 (L(z) - L(1/z) = 0).
No grid enters, so no grid's extent can hide a crossing. The eigenvalues carry rounding, so
each one near the boundary is only a candidate: it is kept when a sign change of the defining
function is found on L itself next to it, and refined there by Brent's method. Rounding can
thus neither add a crossing nor move one; the grid search in ``margins.py`` runs beside it.

``peak_modulus`` (the H-infinity norm over frequency, for the modulus and disk margins) is the
level-set iteration of Boyd-Balakrishnan and Bruinsma-Steinbuch on the same pencil: a level
with no crossing proves the peak lies below it.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import eig

from toolbox.analysis.brent import bounded_minimum, brent_root
from toolbox.analysis.freqresp import FrequencyResponse
from toolbox.analysis.loops import StateSpaceData
from toolbox.errors import SolverError


class PencilError(SolverError):
    """The generalised eigenvalue solver (LAPACK ggev) did not converge on a pencil."""


# |L| below this at a real crossing: L is zero to rounding and its phase is noise (a loop of
# relative degree 2 far above its corners); such a "crossover" would be a 240 dB gain margin
ZERO_MAGNITUDE = 1e-12
CANDIDATE_TOL = 1e-4  # |Re s| / |s| (|ln|z|| / |arg z|) below which an eigenvalue is tried
BRACKETS = (1e-9, 1e-7, 1e-5, 1e-3, 1e-2, 5e-2)  # relative half-widths tried around a candidate
PEAK_RTOL = 1e-10


def top_frequency(ss: StateSpaceData) -> float:
    """The end of the frequency axis: pi/dt (Nyquist) for discrete loops, inf otherwise."""
    return math.pi / ss.dt if ss.is_discrete else math.inf


# ---- pencils ---------------------------------------------------------------------------------
def _gain_pencil(ss: StateSpaceData) -> tuple[np.ndarray, np.ndarray]:
    a, b, c = ss.a, ss.b, ss.c
    d = float(ss.d[0, 0])
    n = a.shape[0]
    z, i = np.zeros((n, n)), np.eye(n)
    zb = np.zeros((n, 1))
    last = np.hstack([-d * c, -c, [[1 - d * d]]])
    if ss.is_discrete:
        m = np.block([[a, z, b], [z, i, zb], [last]])
        nn = np.block([[i, z, zb], [b @ c, a, b * d], [np.zeros((1, 2 * n + 1))]])
    else:
        m = np.block([[a, z, b], [-b @ c, -a, -b * d], [last]])
        nn = np.block([[i, z, zb], [z, i, zb], [np.zeros((1, 2 * n + 1))]])
    return m, nn


def _real_pencil(ss: StateSpaceData) -> tuple[np.ndarray, np.ndarray]:
    a, b, c = ss.a, ss.b, ss.c
    n = a.shape[0]
    z, i = np.zeros((n, n)), np.eye(n)
    zb = np.zeros((n, 1))
    last = np.hstack([c, -c, [[0.0]]])
    if ss.is_discrete:
        m = np.block([[a, z, b], [z, i, zb], [last]])
        nn = np.block([[i, z, zb], [z, a, b], [np.zeros((1, 2 * n + 1))]])
    else:
        m = np.block([[a, z, b], [z, -a, -b], [last]])
        nn = np.block([[i, z, zb], [z, i, zb], [np.zeros((1, 2 * n + 1))]])
    return m, nn


def _boundary_candidates(m: np.ndarray, nn: np.ndarray, ss: StateSpaceData) -> np.ndarray:
    """Frequencies omega > 0 of the finite pencil eigenvalues close to the boundary."""
    if not (np.all(np.isfinite(m)) and np.all(np.isfinite(nn))):
        return np.zeros(0)
    try:
        alpha, beta = eig(m, nn, right=False, homogeneous_eigvals=True)
    except np.linalg.LinAlgError as exc:  # QZ did not converge: said so by the caller
        raise PencilError("the crossing pencil's eigenvalues did not converge") from exc
    scale = max(np.linalg.norm(m, 1), np.linalg.norm(nn, 1), 1e-300)
    finite = np.abs(beta) > 1e-13 * np.abs(alpha)
    # a singular pencil (alpha = beta = 0) gives arbitrary values: dropped
    finite &= (np.abs(alpha) + np.abs(beta)) > 1e-13 * scale
    lam = alpha[finite] / beta[finite]
    if ss.is_discrete:
        lam = lam[np.abs(lam) > 0]
        logz = np.log(lam.astype(complex))
        near = np.abs(logz.real) <= CANDIDATE_TOL * np.abs(logz.imag) + 1e-12
        w = np.abs(logz.imag[near]) / ss.dt
        return np.unique(w[(w > 0) & (w <= math.pi / ss.dt * (1 + 1e-12))])
    near = np.abs(lam.real) <= CANDIDATE_TOL * np.abs(lam.imag)
    w = np.abs(lam.imag[near])
    return np.unique(w[w > 0])


# ---- refinement on L itself ------------------------------------------------------------------
def refine_root(fun, w0: float, top: float = math.inf) -> float | None:
    """A zero of ``fun`` next to ``w0`` (a sign change within a few relative widths), refined
    by Brent's method; None when there is none (the candidate was rounding)."""
    f0 = fun(w0)
    if f0 == 0:
        return w0
    if not math.isfinite(f0):
        return None
    for h in BRACKETS:
        lo, hi = w0 * (1 - h), min(w0 * (1 + h), top)
        f_lo = fun(lo)
        if math.isfinite(f_lo) and f_lo * f0 <= 0:
            return brent_root(fun, lo, w0, xtol=lo * 1e-15, rtol=1e-15, maxiter=200)
        if hi > w0:
            f_hi = fun(hi)
            if math.isfinite(f_hi) and f_hi * f0 <= 0:
                return brent_root(fun, w0, hi, xtol=w0 * 1e-15, rtol=1e-15, maxiter=200)
    return None


def merge(roots: list[float] | np.ndarray, rel: float = 1e-7) -> np.ndarray:
    """Sorted roots, those closer than ``rel`` (relative) counted once."""
    r = np.sort(np.asarray([x for x in roots if x is not None], dtype=float))
    if r.size < 2:
        return r
    keep = np.concatenate([[True], np.diff(r) > rel * r[1:]])
    return r[keep]


def log_modulus(fr: FrequencyResponse, level: float = 1.0):
    """omega -> ln |L| - ln level (the gain-crossover function)."""
    def fun(w: float) -> float:
        v = abs(fr.scalar(w))
        return math.log(v / level) if v > 0 else -math.inf
    return fun


def relative_imag(fr: FrequencyResponse):
    """omega -> Im L / |L| (the real-axis crossing function)."""
    def fun(w: float) -> float:
        v = fr.scalar(w)
        return v.imag / abs(v) if v != 0 else 0.0
    return fun


def gain_candidates(ss: StateSpaceData, level: float = 1.0) -> np.ndarray:
    """Raw candidate omegas of |L| = level (pencil eigenvalues near the boundary)."""
    bal = ss.balanced
    scaled = StateSpaceData(bal.a, bal.b, bal.c / level, bal.d / level, bal.dt)
    return _boundary_candidates(*_gain_pencil(scaled), ss)


def real_candidates(ss: StateSpaceData) -> np.ndarray:
    """Raw candidate omegas of Im L = 0, the ends 0 and pi/dt excluded."""
    cand = _boundary_candidates(*_real_pencil(ss.balanced), ss)
    top = top_frequency(ss)
    return cand[cand < top * (1 - 1e-9)] if math.isfinite(top) else cand


def gain_crossings(ss: StateSpaceData, level: float = 1.0,
                   fr: FrequencyResponse | None = None, cand: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(refined omegas in (0, top] where |L| = level, raw candidate omegas) of a SISO loop."""
    if cand is None:
        cand = gain_candidates(ss, level)
    fr = fr or FrequencyResponse(ss)
    fun = log_modulus(fr, level)
    top = top_frequency(ss)
    return merge([refine_root(fun, w, top) for w in cand]), cand


def real_crossings(ss: StateSpaceData, fr: FrequencyResponse | None = None,
                   cand: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(refined omegas in (0, top) where L is real, raw candidates) of a SISO loop; the ends
    omega = 0 and omega = pi/dt, where L of real coefficients is always real, are left to the
    caller."""
    if cand is None:
        cand = real_candidates(ss)
    top = top_frequency(ss)
    fr = fr or FrequencyResponse(ss)
    fun = relative_imag(fr)
    roots = [refine_root(fun, w, top * (1 - 1e-12) if math.isfinite(top) else top)
             for w in cand]
    roots = [r for r in roots if r is not None and r < top * (1 - 1e-10)
             and abs(fr.scalar(r)) > ZERO_MAGNITUDE]
    return merge(roots), cand


# ---- the peak of |G| over frequency (H-infinity norm) ---------------------------------------
def peak_modulus(ss: StateSpaceData, grid: np.ndarray) -> tuple[float, float]:
    """(sup over omega of |G|, omega there) of a SISO system, omega over [0, inf] (continuous,
    the limit |d| included) or [0, pi/dt]: a grid gives the first lower bound; each level
    gamma slightly above it is tried on the pencil, whose crossings bound the intervals where
    |G| > gamma; none proves the peak below gamma (to ``PEAK_RTOL``)."""
    fr = FrequencyResponse(ss)
    top = top_frequency(ss)
    w = np.sort(np.asarray(grid, dtype=float))
    w = w[(w > 0) & (w <= top)] if math.isfinite(top) else w[w > 0]
    ends = [0.0] + ([top] if math.isfinite(top) else [])
    pts = np.concatenate([ends, w])
    with np.errstate(all="ignore"):
        vals = np.abs(fr.siso(pts))
    if not ss.is_discrete:
        pts = np.append(pts, math.inf)
        vals = np.append(vals, abs(float(ss.d[0, 0])))
    vals = np.where(np.isnan(vals), math.inf, vals)
    k = int(np.argmax(vals))
    best, best_w = float(vals[k]), float(pts[k])
    if not math.isfinite(best) or best == 0:
        return best, best_w
    if math.isfinite(best_w):  # the grid's modal values are for the search; the value, exact
        best = abs(fr.scalar(best_w))
        j = int(np.searchsorted(w, best_w))  # the grid's peak, refined locally first
        if 0 < best_w < top and 0 < j < len(w) - 1 and w[j] == best_w:
            lo, hi = float(w[j - 1]), float(w[j + 1])
            if 0 < lo < hi < math.inf:
                x, fx = bounded_minimum(lambda x: -abs(fr.scalar(x)), lo, hi, lo * 1e-12)
                if -fx > best:
                    best, best_w = float(-fx), float(x)
    for _ in range(60):
        level = best * (1 + 4 * PEAK_RTOL)
        try:
            roots, cand = gain_crossings(ss, level, fr)
        except PencilError:  # no proof this time: the grid's peak, refined, stands
            break
        if roots.size == 0:
            break
        edges = np.concatenate([[0.0], roots, [top if math.isfinite(top) else roots[-1] * 10]])
        mids = np.sqrt(np.maximum(edges[:-1], edges[1:] * 1e-6) * edges[1:])
        trial = np.concatenate([mids, cand, roots])
        trial = trial[(trial > 0) & (trial <= top)]
        tv = np.abs(fr.siso(trial, exact=True))
        j = int(np.argmax(tv))
        if not tv[j] > best * (1 + PEAK_RTOL):
            break
        best, best_w = float(tv[j]), float(trial[j])
    if 0 < best_w < top:
        lo, hi = best_w * (1 - 1e-3), min(best_w * (1 + 1e-3), top)
        x, fx = bounded_minimum(lambda x: -abs(fr.scalar(x)), lo, hi, lo * 1e-13)
        if -fx > best:
            best, best_w = float(-fx), float(x)
    return best, best_w


def sensitivity(ss: StateSpaceData, shift: float = 0.0) -> StateSpaceData | None:
    """S - shift with S = 1 / (1 + L) as a realisation; None when 1 + d = 0 (ill-posed)."""
    d = float(ss.d[0, 0])
    if 1 + d == 0:
        return None
    k = 1.0 / (1.0 + d)
    return StateSpaceData(ss.a - k * ss.b @ ss.c, k * ss.b, -k * ss.c,
                          np.array([[k - shift]]), ss.dt)
