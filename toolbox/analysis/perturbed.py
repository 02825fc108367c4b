"""Closed loops under a common perturbation g (the same factor on every channel): where their
poles reach the stability boundary, found from closed-loop eigenvalues, not from L(j omega).

Closing e = -g y on a square loop (A, B, C, D) gives A_cl(g) = A - g B (I + g D)^-1 C. With
q(g) = det(I + g D) and adj(I + g D) = I + g adj(D) (2x2; 1 for a single loop),
P(g) = q(g) A_cl(g) = q A - g B adj(I + g D) C is a matrix polynomial in g. A closed-loop pole on
the boundary makes a Kronecker form singular:
- continuous, real g: a pair lambda_i + lambda_j = 0 (a pole at 0 or a pair +-j omega):
  P(g) (+) P(g) = P (x) I + I (x) P;
- discrete, real g: lambda_i lambda_j = 1: P (x) P - q^2 I;
- g = e^{-j phi} on the unit circle (a phase rotation): conj A_cl(g) = A_cl(1/g), so
  lambda_i + conj lambda_j = 0 (continuous) and lambda_i conj lambda_j = 1 (discrete) are
  polynomial in g after multiplying by g^K q(1/g) (K the degree).
Each is a polynomial eigenvalue problem (companion linearisation, generalised eigenvalues). For
real g the Kronecker forms commute with the swap x (x) y -> y (x) x, so their symmetric
subspace (n (n + 1) / 2 of the n^2 dimensions) holds every pair i <= j and the problem is
solved there: the same roots, an eighth of the QZ work (``symmetric_part``).
Every root is checked on A_cl(g) itself (an eigenvalue on the boundary) and polished by Newton's
method on det(I + g L(j omega)) = 0; the spurious roots of the Kronecker forms (pairs of
distinct eigenvalues that mirror each other) fail that check.

Used twice: as the self-check method that shares no blind spot with the frequency-response
margins (a real gain crossing is a phase crossover, a rotation crossing a gain crossover), and
for the simultaneous margins of the 2x2 wheel loop (both wheels perturbed together).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import eig

from toolbox.analysis.crossings import PencilError
from toolbox.analysis.freqresp import FrequencyResponse
from toolbox.analysis.loops import StateSpaceData
from toolbox.analysis.stability import continuous_equivalent, unstable_of

# |log |g|| (rotations) or |Im g| / |g| (gains) below which a root is tried: loose, as poles
# clustered near z = 1 blur the Kronecker roots; Newton and the residual decide
ROOT_TOL = 1e-3
MIN_GAIN = 1e-9  # loop-gain factors below this are the open loop itself
RESIDUAL_TOL = 1e-8  # |det(I + g L)| / (1 + |g| |L|)^p on a confirmed crossing


@dataclass(frozen=True)
class Crossing:
    """A closed loop under e = -g y with a pole on the boundary: g = gain (real) or
    e^{-j phase} (a rotation by ``phase_rad`` of lag, in [0, 2 pi)); ``omega`` the pole's
    frequency [rad/s] (Im s, or arg z / dt; negative for the mirrored pole)."""

    gain: float
    phase_rad: float
    omega: float


# ---- matrix polynomials (ascending coefficient lists) ---------------------------------------
@functools.cache
def symmetric_basis(n: int) -> np.ndarray:
    """Orthonormal basis (n^2, n (n + 1) / 2) of the symmetric tensors: e_i (x) e_i, and
    (e_i (x) e_j + e_j (x) e_i) / sqrt 2 for i < j (read-only; built once per n)."""
    basis = np.zeros((n * n, n * (n + 1) // 2))
    col = 0
    for i in range(n):
        basis[i * n + i, col] = 1.0
        col += 1
        for j in range(i + 1, n):
            basis[i * n + j, col] = basis[j * n + i, col] = math.sqrt(0.5)
            col += 1
    basis.flags.writeable = False
    return basis


def symmetric_part(coeffs: list[np.ndarray], n: int) -> list[np.ndarray]:
    """U^T K_k U for a Kronecker-structured polynomial K(g) = sum g^k K_k that commutes with the
    swap (real g): K(g) U = U (U^T K(g) U), so det K(g) vanishes exactly where the symmetric
    part's determinant does (the antisymmetric part only repeats the pairs i < j)."""
    u = symmetric_basis(n)
    return [u.T @ k @ u for k in coeffs]


def _trim(poly: list[np.ndarray]) -> list[np.ndarray]:
    while len(poly) > 1 and not np.any(poly[-1]):
        poly = poly[:-1]
    return poly


def kron2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.kron of two matrices (the same products, bit for bit) as one broadcast product:
    np.kron's general n-d path costs ~100 us of Python per call, and the Kronecker forms
    take a few hundred such products per loop."""
    return (a[:, None, :, None] * b[None, :, None, :]).reshape(a.shape[0] * b.shape[0],
                                                                a.shape[1] * b.shape[1])


def _kron(p: list[np.ndarray], q: list[np.ndarray]) -> list[np.ndarray]:
    out = [np.zeros((p[0].shape[0] * q[0].shape[0],) * 2, dtype=complex)
           for _ in range(len(p) + len(q) - 1)]
    for i, pi in enumerate(p):
        for j, qj in enumerate(q):
            out[i + j] = out[i + j] + kron2(pi, qj)
    return out


def _add(p: list[np.ndarray], q: list[np.ndarray], sign: float = 1.0) -> list[np.ndarray]:
    n = max(len(p), len(q))
    shape = (p or q)[0].shape
    z = np.zeros(shape, dtype=complex)
    return [(p[k] if k < len(p) else z) + sign * (q[k] if k < len(q) else z) for k in range(n)]


def _scalar_times(s: list[complex], p: list[np.ndarray]) -> list[np.ndarray]:
    """A scalar polynomial times a matrix polynomial."""
    return _kron([complex(c) * np.eye(1) for c in s], p)


def _reverse(p: list, degree: int) -> list:
    """g^degree p(1/g)."""
    padded = list(p) + [np.zeros_like(np.asarray(p[0]))] * (degree + 1 - len(p))
    return padded[::-1]


def _polyeig(coeffs: list[np.ndarray]) -> np.ndarray:
    """Finite eigenvalues g of sum_k g^k Q_k (companion linearisation)."""
    coeffs = _trim([np.asarray(c, dtype=complex) for c in coeffs])
    m = len(coeffs) - 1
    if m == 0:
        return np.zeros(0, complex)
    n = coeffs[0].shape[0]
    big_a = np.zeros((m * n, m * n), dtype=complex)
    big_b = np.eye(m * n, dtype=complex)
    for k in range(m - 1):
        big_a[k * n:(k + 1) * n, (k + 1) * n:(k + 2) * n] = np.eye(n)
    for k in range(m):
        big_a[(m - 1) * n:, k * n:(k + 1) * n] = -coeffs[k]
    big_b[(m - 1) * n:, (m - 1) * n:] = coeffs[m]
    if not (np.all(np.isfinite(big_a)) and np.all(np.isfinite(big_b))):
        return np.zeros(0, complex)
    try:
        alpha, beta = eig(big_a, big_b, right=False, homogeneous_eigvals=True)
    except np.linalg.LinAlgError as exc:
        raise PencilError("the Kronecker form's eigenvalues did not converge") from exc
    scale = max(np.abs(big_a).max(), np.abs(big_b).max(), 1e-300)
    ok = (np.abs(beta) > 1e-12 * np.abs(alpha)) & (np.abs(alpha) + np.abs(beta) > 1e-13 * scale)
    return alpha[ok] / beta[ok]


# ---- the closed loop as a polynomial in g ----------------------------------------------------
def _closed_loop_polynomial(ss: StateSpaceData) -> tuple[list[np.ndarray], list[float]]:
    """(P, q) with A_cl(g) = P(g) / q(g)."""
    a, b, c, d = ss.a, ss.b, ss.c, ss.d
    p = d.shape[0]
    if p == 1:
        q = [1.0, float(d[0, 0])]
        poly = [a, q[1] * a - b @ c]
    elif p == 2:
        adj = np.array([[d[1, 1], -d[0, 1]], [-d[1, 0], d[0, 0]]])
        q = [1.0, float(np.trace(d)), float(np.linalg.det(d))]
        poly = [a, q[1] * a - b @ c, q[2] * a - b @ adj @ c]
    else:
        raise ValueError("closed loops under a common perturbation: 1 or 2 channels")
    while len(q) > 1 and q[-1] == 0:
        q = q[:-1]
    return _trim([np.asarray(m, dtype=complex) for m in poly]), q


def closed_loop_matrix(ss: StateSpaceData, g: complex) -> np.ndarray:
    """A - g B (I + g D)^-1 C (complex g allowed)."""
    p = ss.d.shape[0]
    try:
        m = np.linalg.solve(np.eye(p) + g * ss.d, ss.c.astype(complex))
    except np.linalg.LinAlgError:  # I + g D singular: the loop is ill-posed at this g
        return np.full(ss.a.shape, np.inf, dtype=complex)
    return ss.a - g * (ss.b @ m)


def closed_loop_unstable(ss: StateSpaceData, g: complex = 1.0) -> int:
    """Number of closed-loop poles on or beyond the boundary under e = -g y."""
    return int(unstable_of(closed_loop_matrix(ss, g), ss.is_discrete).size)


def _boundary_polynomial(ss: StateSpaceData, rotation: bool) -> list[np.ndarray]:
    poly, q = _closed_loop_polynomial(ss)
    n = ss.a.shape[0]
    eye = [np.eye(n, dtype=complex)]
    k = max(len(poly), len(q)) - 1
    if ss.is_discrete:
        # delta form, A_cl = I + dt A_delta: z-poles near 1 (slow loops, fast sampling) become
        # well-scaled delta-poles; |z| = 1 <=> mu + conj(nu) + dt mu conj(nu) = 0
        qpad = list(q) + [0.0] * (len(poly) - len(q))
        poly = [(m - c * np.eye(n)) / ss.dt for m, c in zip(poly, qpad, strict=False)]
        poly = poly + [-c * np.eye(n, dtype=complex) / ss.dt for c in qpad[len(poly):]]
        poly = _trim(poly)
        k = max(len(poly), len(q)) - 1
    if rotation:
        poly_c = _reverse(poly, k)
        q_c = [complex(x) for x in _reverse([np.asarray(x) for x in q], k)]
    else:
        poly_c, q_c = poly, list(q)
    if not (rotation or ss.is_discrete):  # P (+) P: the common factor q(g) left out
        return _add(_kron(poly, eye), _kron(eye, poly))
    total = _add(_scalar_times(q_c, _kron(poly, eye)), _scalar_times(q, _kron(eye, poly_c)))
    if ss.is_discrete:
        total = _add(total, [ss.dt * m for m in _kron(poly, poly_c)])
    return total


def _boundary_frequencies(ss: StateSpaceData, g: complex) -> list[float]:
    """Frequencies [rad/s] of the closed-loop poles under g that may sit on the boundary
    (damping below 1e-2: g may be a blurred root; or at s = 0), from the delta form when
    discrete."""
    mat = closed_loop_matrix(ss, g)
    if mat.size == 0 or not np.all(np.isfinite(mat)):
        return []
    s = continuous_equivalent(mat, ss.dt)
    s = s[np.isfinite(s)]
    if s.size == 0:
        return []
    big = max(float(np.max(np.abs(s))), 1e-300)
    at_zero = np.abs(s) <= 1e-9 * big
    near = at_zero | (np.abs(s.real) <= 1e-2 * np.abs(s))
    return [0.0 if z else float(x.imag) for x, z in zip(s[near], at_zero[near], strict=True)]


def _residual(fr: FrequencyResponse, g: complex, omega: float) -> float:
    """|det(I + g L(j omega))|, relative to (1 + |g| |L|)^p: 0 exactly on a crossing."""
    lw = fr.point(omega)
    if not np.all(np.isfinite(lw)):
        return math.inf
    p = lw.shape[0]
    det = np.linalg.det(np.eye(p) + g * lw)
    return float(abs(det) / (1 + abs(g) * np.linalg.norm(lw, 2)) ** p)


def _det_of(lw: np.ndarray, g: complex) -> complex:
    """det(I + g L) of one or two channels, L = lw at one frequency."""
    if lw.shape[0] == 1:
        return complex(1 + g * lw[0, 0])
    return complex((1 + g * lw[0, 0]) * (1 + g * lw[1, 1]) - g * g * lw[0, 1] * lw[1, 0])


def _polish(fr: FrequencyResponse, theta: float, omega: float, rotation: bool,
            top: float) -> tuple[float, float]:
    """Newton on det(I + g(theta) L(j omega)) = 0 in (theta, omega); the start when it fails."""
    def g_of(t: float) -> complex:
        return complex(math.cos(t), -math.sin(t)) if rotation else t

    if omega == 0 or (math.isfinite(top) and abs(abs(omega) - top) < 1e-9 * top):
        # a real crossing at 0 or at Nyquist, where L is real: one real equation in the gain
        # (a rotation there is 0 or pi, exact as it is)
        return (theta if rotation else _polish_gain(fr, theta, omega)), omega
    t, w = theta, omega
    scale_t = 1.0 if rotation else abs(theta)
    lw = fr.point(w)  # L at the current frequency: the derivative in theta reuses it
    f = _det_of(lw, g_of(t))
    f0 = abs(f)
    for _ in range(12):
        ht, hw = 1e-7 * scale_t, 1e-7 * abs(w)
        ft = (_det_of(lw, g_of(t + ht)) - _det_of(lw, g_of(t - ht))) / (2 * ht)
        fw = (_det_of(fr.point(w + hw), g_of(t)) - _det_of(fr.point(w - hw), g_of(t))) / (2 * hw)
        jac = np.array([[ft.real, fw.real], [ft.imag, fw.imag]])
        try:
            step = np.linalg.solve(jac, [-f.real, -f.imag])
        except np.linalg.LinAlgError:
            return theta, omega
        t, w = t + step[0], w + step[1]
        lw = fr.point(w)
        f = _det_of(lw, g_of(t))
        if abs(step[0]) <= 1e-15 * scale_t and abs(step[1]) <= 1e-15 * abs(w):
            break
    # a Kronecker root blurred by clustered poles can lie 1e-3 off: Newton may travel that far
    # (a crossing it lands on is confirmed by the residual either way)
    moved = abs(t - theta) > 0.1 * scale_t or abs(w - omega) > 0.1 * abs(omega)
    if not (abs(f) <= max(f0, 1e-12)) or moved or not (math.isfinite(t) and math.isfinite(w)):
        return theta, omega
    return t, w


def _polish_gain(fr: FrequencyResponse, gain: float, omega: float) -> float:
    """Newton on the real det(I + g L) = 0 in g alone (L real: omega at 0 or at Nyquist); the
    start when it does not improve on it. Without it such a crossing's gain is the Kronecker
    root's, which carries the pencil's rounding (4.6e-8 relative seen at Nyquist, beyond the
    residual test)."""
    g = gain
    with np.errstate(all="ignore"):
        lw = fr.point(omega)  # one frequency throughout: L once
        f = _det_of(lw, g).real
    if not math.isfinite(f):  # on a pole of L (an integrator at 0): nothing to polish
        return gain
    f0 = abs(f)
    for _ in range(12):
        h = 1e-7 * abs(g)
        with np.errstate(all="ignore"):
            slope = (_det_of(lw, g + h).real - _det_of(lw, g - h).real) / (2 * h)
        if not (slope != 0 and math.isfinite(slope)):
            break
        step = -f / slope
        g += step
        with np.errstate(all="ignore"):
            f = _det_of(lw, g).real
        if abs(step) <= 1e-15 * abs(g):
            break
    if not (abs(f) <= f0 and math.isfinite(g)) or abs(g - gain) > 0.1 * abs(gain):
        return gain
    return float(g)


def boundary_crossings(ss: StateSpaceData, rotation: bool) -> list[Crossing]:
    """Every real gain g > 0 (``rotation`` False) or every rotation g = e^{-j phi}
    (``rotation`` True) under which the closed loop has a pole on the boundary, sorted by gain or
    by phase. A root of the Kronecker form is kept when a closed-loop pole under it sits on the
    boundary at a frequency where det(I + g L) vanishes (after Newton's polish, to
    ``RESIDUAL_TOL`` relative)."""
    if ss.a.size == 0:
        return []
    # balanced: the Kronecker forms square the spread of the entries (same closed loops: a
    # diagonal similarity, and a diagonal input/output scaling that commutes with g I)
    ss = ss.balanced
    coeffs = _boundary_polynomial(ss, rotation)
    if not rotation:  # real gains: the swap-symmetric part holds every root
        coeffs = symmetric_part(coeffs, ss.a.shape[0])
    roots = _polyeig(coeffs)
    if rotation:
        roots = roots[np.abs(np.log(np.abs(roots) + 1e-300)) <= ROOT_TOL]
        roots = roots / np.abs(roots)
    else:
        roots = roots[(np.abs(roots.imag) <= ROOT_TOL * np.abs(roots))
                      & (roots.real > MIN_GAIN)].real
    fr = FrequencyResponse(ss)
    top = math.pi / ss.dt if ss.is_discrete else math.inf
    out: list[Crossing] = []
    for g in roots:
        theta0 = (-math.atan2(g.imag, g.real)) if rotation else float(g.real)
        # every pole near the boundary is tried: two crossovers of nearly the same phase put
        # two poles there, and each confirmed pair is kept (duplicates merged below)
        for omega0 in _boundary_frequencies(ss, complex(g)):
            theta, omega = _polish(fr, theta0, omega0, rotation, top)
            g_final = complex(math.cos(theta), -math.sin(theta)) if rotation else theta
            if not _residual(fr, g_final, omega) <= RESIDUAL_TOL:
                continue
            if rotation:
                out.append(Crossing(1.0, theta % (2 * math.pi), omega))
            elif theta > MIN_GAIN:
                out.append(Crossing(theta, 0.0, omega))
    return _dedupe(out, rotation)


def _dedupe(items: list[Crossing], rotation: bool) -> list[Crossing]:
    key = (lambda c: (c.phase_rad, c.omega)) if rotation else (lambda c: (c.gain, abs(c.omega)))
    items = sorted(items, key=key)
    out: list[Crossing] = []
    for c in items:
        if out:
            last = out[-1]
            same_w = abs(abs(c.omega) - abs(last.omega)) <= 1e-7 * max(abs(c.omega), 1e-300) \
                or (c.omega == 0 and last.omega == 0)
            if rotation:
                same = abs(c.phase_rad - last.phase_rad) <= 1e-7 and \
                    abs(c.omega - last.omega) <= 1e-7 * max(abs(c.omega), 1e-300)
            else:
                same = abs(c.gain - last.gain) <= 1e-7 * c.gain and same_w
            if same:
                continue
        out.append(c)
    return out


# ---- margins from the crossings ------------------------------------------------------------
@dataclass(frozen=True)
class CommonMargins:
    """Margins under one factor on every channel at once (both wheels perturbed together).

    ``gain_margin``: of the real gains that put a closed-loop pole on the boundary, the one
    closest to 1 in log scale (inf: none); ``phase_margin_deg``: the smallest rotation, lag or
    lead; ``delay_margin_s``: the smallest common delay (the same on every channel) that puts a
    pole on the boundary."""

    gain_margin: float
    gain_frequency_rad_s: float
    phase_margin_deg: float
    phase_frequency_rad_s: float
    delay_margin_s: float
    delay_frequency_rad_s: float
    dt: float
    gains: tuple[float, ...] = ()
    rotations: tuple[tuple[float, float], ...] = ()  # (lag phase [rad], omega [rad/s])
    delay_crossing: tuple[float, float] | None = None  # the rotation setting the delay margin

    @property
    def gain_margin_db(self) -> float:
        return 20 * math.log10(self.gain_margin) if self.gain_margin > 0 else -math.inf

    @property
    def delay_margin_samples(self) -> float | None:
        return self.delay_margin_s / self.dt if self.dt > 0 else None

    def as_dict(self) -> dict:
        """JSON form: infinite values as None and listed in ``infinite``."""
        values = {"gain_margin_db": self.gain_margin_db, "phase_margin_deg": self.phase_margin_deg,
                  "delay_margin_s": self.delay_margin_s}
        if self.dt > 0:
            values["delay_margin_samples"] = self.delay_margin_samples
        out: dict = {k: (float(v) if math.isfinite(v) else None) for k, v in values.items()}
        out["infinite"] = [k for k, v in values.items() if math.isinf(v)]
        return out


def delay_of(c: Crossing) -> float:
    """The smallest delay whose phase lag omega tau matches the rotation of ``c`` (inf for a
    crossing at omega = 0, which no delay moves)."""
    if c.omega == 0:
        return math.inf
    if c.omega > 0:
        phase = c.phase_rad if c.phase_rad > 0 else 2 * math.pi
        return phase / c.omega
    phase = 2 * math.pi - c.phase_rad
    return phase / -c.omega


def common_margins(ss: StateSpaceData) -> CommonMargins:
    """Common gain, phase and delay margins of a square loop (1 or 2 channels); NaN (a
    requirement on it fails) when the eigenvalue solver does not converge."""
    try:
        gains = boundary_crossings(ss, rotation=False)
        rots = boundary_crossings(ss, rotation=True)
    except PencilError:
        nan = math.nan
        return CommonMargins(nan, nan, nan, nan, nan, nan, ss.dt)
    if gains:
        k = int(np.argmin([abs(math.log(c.gain)) for c in gains]))
        gm, w_gm = gains[k].gain, abs(gains[k].omega)
    else:
        gm, w_gm = math.inf, math.nan
    if rots:
        wrapped = [abs((c.phase_rad + math.pi) % (2 * math.pi) - math.pi) for c in rots]
        k = int(np.argmin(wrapped))
        pm, w_pm = math.degrees(wrapped[k]), abs(rots[k].omega)
        delays = [delay_of(c) for c in rots]
        j = int(np.argmin(delays))
        dm, w_dm = delays[j], abs(rots[j].omega)
        crossing = (rots[j].phase_rad, rots[j].omega)
    else:
        pm, w_pm, dm, w_dm, crossing = math.inf, math.nan, math.inf, math.nan, None
    return CommonMargins(gm, w_gm, pm, w_pm, dm, w_dm, ss.dt,
                         tuple(c.gain for c in gains),
                         tuple((c.phase_rad, c.omega) for c in rots), crossing)


def rotated_pole_gap(ss: StateSpaceData, phase_rad: float, omega: float) -> float:
    """Relative distance from the closed-loop poles under e^{-j phase} (every channel) to the
    boundary point at ``omega`` (j omega, or e^{j omega dt} as s = ln(z) / dt)."""
    s = continuous_equivalent(closed_loop_matrix(ss, complex(math.cos(phase_rad),
                                                             -math.sin(phase_rad))), ss.dt)
    return float(np.min(np.abs(s - 1j * omega))) / abs(omega) if s.size else math.inf
