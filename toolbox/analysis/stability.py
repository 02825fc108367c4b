"""Which closed-loop poles count as unstable: one rule for every analysis module.

A pole is on or beyond the boundary when its continuous-time equivalent s (s itself, or
ln(z) / dt) has Re s >= -STABILITY_TOL |s| - floor, i.e. a damping ratio below 1e-9. The
tolerance is relative because a loop slow against its sampling puts every pole near z = 1
(a crossover at 1e-4 rad/s sampled at 1e-4 s moves a pole by 1e-8 from the unit circle);
the floor (1e-14, the rounding of |z| or of a pole against the largest one) keeps a pole that
rounding cannot separate from the boundary on it.

For a discrete matrix the eigenvalues are taken in delta form, nu = eig(A - I) and
ln z = log(1 + nu) evaluated without forming 1 + nu: poles clustered near z = 1 (slow modes,
fast sampling) are separated there, where eig(A) would blur them by sqrt(eps).
"""

from __future__ import annotations

import numpy as np

STABILITY_TOL = 1e-9
ROUNDING_FLOOR = 1e-14


def log_one_plus(nu: np.ndarray) -> np.ndarray:
    """ln(1 + nu) for complex nu, accurate for small |nu| (the real part as
    log1p(2 Re nu + |nu|^2) / 2)."""
    nu = np.asarray(nu, dtype=complex)
    with np.errstate(divide="ignore"):
        # |1 + nu|^2 - 1, clamped at -1 (z = 0, a pure delay, rounds to just below)
        re = 0.5 * np.log1p(np.maximum(2 * nu.real + np.abs(nu) ** 2, -1.0))
    return re + 1j * np.arctan2(nu.imag, 1 + nu.real)


def _distance(s: np.ndarray, scale_floor: float) -> np.ndarray:
    scale = np.maximum(np.abs(s), scale_floor)
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(s.real), -s.real / scale, np.inf)


def boundary_distance_s(s: np.ndarray) -> np.ndarray:
    """Signed distance of continuous-equivalent poles s (> 0: stable side)."""
    s = np.asarray(s, dtype=complex)
    if s.size == 0:
        return np.zeros(0)
    finite = np.abs(s[np.isfinite(s)])
    big = float(finite.max()) if finite.size else 1.0
    return _distance(s, ROUNDING_FLOOR / STABILITY_TOL * max(big, 1e-300))


def boundary_distance(poles: np.ndarray, discrete: bool) -> np.ndarray:
    """Signed damping-like distance of each pole to the boundary (> 0: stable side)."""
    poles = np.asarray(poles, dtype=complex)
    if poles.size == 0:
        return np.zeros(0)
    floor = ROUNDING_FLOOR / STABILITY_TOL
    if discrete:
        return _distance(log_one_plus(poles - 1), floor)
    return _distance(poles, floor * max(float(np.max(np.abs(poles))), 1e-300))


def matrix_poles(a: np.ndarray, discrete: bool) -> tuple[np.ndarray, np.ndarray]:
    """(poles, boundary distances) of x+ = a x (or x' = a x); discrete in delta form."""
    if a.size == 0:
        return np.zeros(0, complex), np.zeros(0)
    if not discrete:
        poles = np.linalg.eigvals(a)
        return poles, boundary_distance(poles, False)
    nu = np.linalg.eigvals(a - np.eye(a.shape[0]))
    return 1 + nu, _distance(log_one_plus(nu), ROUNDING_FLOOR / STABILITY_TOL)


def unstable(poles: np.ndarray, discrete: bool) -> np.ndarray:
    """The poles on or beyond the stability boundary."""
    poles = np.asarray(poles, dtype=complex)
    return poles[boundary_distance(poles, discrete) <= STABILITY_TOL]


def unstable_of(a: np.ndarray, discrete: bool) -> np.ndarray:
    """The poles of the matrix ``a`` on or beyond the boundary (delta form when discrete)."""
    poles, dist = matrix_poles(a, discrete)
    return poles[dist <= STABILITY_TOL]


def is_stable(a: np.ndarray, discrete: bool) -> bool:
    """Whether x+ = a x (or x' = a x) is stable by the rule above."""
    return unstable_of(a, discrete).size == 0


def continuous_equivalent(a: np.ndarray, dt: float) -> np.ndarray:
    """The poles of ``a`` as s (continuous, dt = 0) or as ln(z) / dt from the delta form."""
    if a.size == 0:
        return np.zeros(0, complex)
    if dt <= 0:
        return np.linalg.eigvals(a)
    w = log_one_plus(np.linalg.eigvals(a - np.eye(a.shape[0])))
    out = np.empty(w.shape, dtype=complex)  # parts divided apart: -inf (z = 0) must not NaN
    out.real, out.imag = w.real / dt, w.imag / dt
    return out
def pole_damping(poles: np.ndarray, dt: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(zeta, omega_n [rad/s]) of each closed-loop pole; discrete poles through s = ln(z) / dt.

    A pole at s = 0 (or z = 1) has zeta = 0 and omega_n = 0; a discrete pole at z = 0 (a pure
    delay, infinitely fast) has zeta = 1 and omega_n = inf.
    """
    poles = np.asarray(poles, dtype=complex)
    if dt > 0:
        with np.errstate(divide="ignore", invalid="ignore"):  # ln(0): masked just below
            s = np.where(poles == 0, -np.inf, np.log(poles + 0j) / dt)
    else:
        s = poles
    wn = np.abs(s)
    with np.errstate(invalid="ignore", divide="ignore"):
        zeta = np.where(wn == 0, 0.0, np.where(np.isinf(wn), 1.0, -s.real / wn))
    return zeta, wn
