"""Frequency response of a loop from its state-space realisation (no polynomial is formed).

``FrequencyResponse(ss)`` factors the realisation once and evaluates L at any number of
points; ``evaluate``/``response`` are one-shot forms of it. Discrete loops are evaluated at
z = e^{j omega dt}, continuous ones at s = j omega.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import schur

from toolbox.analysis.loops import StateSpaceData

MODAL_CONDITION = 1e6  # eigenvector condition number below which the modal form is used
# a value of L carries about this many times n eps cond(V) of relative rounding (``rounding``)
ROUNDING_FACTOR = 16.0
EPS = float(np.finfo(float).eps)
_FACTORED: dict[int, FrequencyResponse] = {}  # by id of the realisation, which each one holds


class FrequencyResponse:
    """L at complex points, with the realisation factored once.

    Discrete loops are evaluated in delta form: (zI - A) = ((z - 1) I - (A - I)) with
    z - 1 = expm1(j omega dt), so that a loop slow against its sampling (poles and z near 1)
    loses no digits to the cancellation in z - lambda. Modal form c V diag(1 / (v - nu)) V^-1 b
    + d (nu the eigenvalues of A, or of A - I) when A is well diagonalisable (cond(V) < 1e6: the
    error stays below ~1e-10 relative); otherwise, and for ``exact`` values, the complex Schur
    form M = Q T Q^H, factored once: (v I - M)^-1 b = Q (v I - T)^-1 Q^H b by back-substitution
    over the states, vectorised over the points. That is backward stable like an LU solve per
    point, and 10-50 times faster than batched solves on the self-check's dense grids.
    """

    def __new__(cls, ss: StateSpaceData) -> FrequencyResponse:
        # one factoring per realisation: margins, crossings and self-checks each ask for the
        # same loop's (two requests in three repeat one; the object holds ``ss``, so its id
        # is its own)
        hit = _FACTORED.get(id(ss))
        if hit is not None and hit.ss is ss:
            return hit
        return super().__new__(cls)

    def __init__(self, ss: StateSpaceData) -> None:
        if _FACTORED.get(id(ss)) is self:  # factored already (``__new__``): nothing changes
            return
        self.ss = ss
        self.n = ss.a.shape[0]
        self.shift = 1.0 if ss.is_discrete else 0.0
        self.m = ss.a - self.shift * np.eye(self.n)
        self.eye = np.eye(self.n)
        self.b_col = ss.b[:, :1].astype(complex)
        self.modal = False
        self.condition = 1.0  # cond(V) of the eigenvectors, capped at MODAL_CONDITION
        self._schur: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        if self.n:
            lam, vec = np.linalg.eig(self.m)
            cond = float(np.linalg.cond(vec)) if np.all(np.isfinite(lam)) else math.inf
            self.condition = min(cond, MODAL_CONDITION) if math.isfinite(cond) \
                else MODAL_CONDITION
            if np.all(np.isfinite(lam)) and cond < MODAL_CONDITION:
                self.modal = True
                self.lam = lam
                left = ss.c @ vec
                right = np.linalg.solve(vec, ss.b.astype(complex))
                # residue of mode i in entry (p, m), as (modes, p * m): one product per call
                self.residues = (left.T[:, :, None] * right[:, None, :]).reshape(
                    self.n, left.shape[0] * right.shape[1])
        if len(_FACTORED) >= 256:
            _FACTORED.pop(next(iter(_FACTORED)))
        _FACTORED[id(ss)] = self  # only once factored: a failure is raised again next time

    @property
    def rounding(self) -> float:
        """Relative rounding one value of L carries from its realisation: ROUNDING_FACTOR
        n eps cond(V) (the modal sum's residues cancel to cond(V) eps; the Schur form, used
        beyond MODAL_CONDITION, is backward stable and is given the cap). Two evaluations of
        the same loop by different grids or forms may differ by this much: the self-checks'
        tolerances are scaled by it, never a fixed absolute number."""
        return ROUNDING_FACTOR * max(self.n, 1) * EPS * self.condition

    def at_offsets(self, v: np.ndarray, exact: bool = False) -> np.ndarray:
        """L at p = shift + v (v = s, or v = z - 1 for discrete loops), shape (k, p, m).

        ``exact``: by the Schur form even when the modal form is available (the modal sum can lose
        cond(V) eps relative to cancelling residues: fine for a grid search, not for a value
        that is reported)."""
        ss = self.ss
        v = np.atleast_1d(np.asarray(v, dtype=complex))
        if self.n == 0:
            return np.broadcast_to(ss.d.astype(complex), (len(v), *ss.d.shape)).copy()
        if self.modal and not exact:
            with np.errstate(all="ignore"):
                inv = 1.0 / (v[:, None] - self.lam[None, :])
                return (inv @ self.residues).reshape(len(v), *ss.d.shape) + ss.d[None]
        t, left, right = self._triangular()
        n, k, inputs = self.n, len(v), right.shape[1]
        x = np.empty((n, k, inputs), dtype=complex)
        with np.errstate(all="ignore"):
            pivots = v[None, :] - np.diag(t)[:, None]  # (n, k)
            for i in range(n - 1, -1, -1):
                acc = np.broadcast_to(right[i], (k, inputs))
                if i < n - 1:
                    acc = acc + np.tensordot(t[i, i + 1:], x[i + 1:], axes=1)
                x[i] = acc / pivots[i][:, None]
            out = np.einsum("pi,ikm->kpm", left, x) + ss.d[None]
        on_pole = np.any(pivots == 0, axis=0)
        if on_pole.any():  # a point on a pole: L is infinite there
            out[on_pole] = math.inf
        return out

    def _triangular(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(T, c Q, Q^H b) of the complex Schur form M = Q T Q^H, computed once."""
        if self._schur is None:
            t, q = schur(self.m.astype(complex), output="complex")
            self._schur = (t, self.ss.c @ q, q.conj().T @ self.ss.b)
        return self._schur

    def at_points(self, point: np.ndarray, exact: bool = False) -> np.ndarray:
        """L at the complex points s (or z), shape (k, p, m)."""
        point = np.atleast_1d(np.asarray(point, dtype=complex))
        return self.at_offsets(point - self.shift, exact)

    def matrix(self, omega: np.ndarray, exact: bool = False) -> np.ndarray:
        """L(j omega) or L(e^{j omega dt}), shape (k, p, m)."""
        omega = np.atleast_1d(np.asarray(omega, dtype=float))
        v = np.expm1(1j * omega * self.ss.dt) if self.ss.is_discrete else 1j * omega
        return self.at_offsets(v, exact)

    def siso(self, omega: np.ndarray, exact: bool = False) -> np.ndarray:
        """SISO L at each omega [rad/s]."""
        return self.matrix(omega, exact)[:, 0, 0]

    def _offset(self, omega: float) -> complex:
        if self.ss.is_discrete:  # z - 1 = expm1(j w dt) = -2 sin^2(w dt / 2) + j sin(w dt)
            dt = self.ss.dt
            return complex(-2 * math.sin(omega * dt / 2) ** 2, math.sin(omega * dt))
        return complex(0.0, omega)

    def scalar(self, omega: float) -> complex:
        """SISO L at one omega, by a solve (root refinement and reported values use it)."""
        ss = self.ss
        if self.n == 0:
            return complex(ss.d[0, 0])
        try:
            x = np.linalg.solve(self._offset(omega) * self.eye - self.m, self.b_col)
        except np.linalg.LinAlgError:
            return complex(math.inf, 0.0)
        return complex((ss.c[0] @ x)[0] + ss.d[0, 0])

    def point(self, omega: float) -> np.ndarray:
        """L at one omega as a (p, m) matrix, by a solve."""
        ss = self.ss
        if self.n == 0:
            return ss.d.astype(complex)
        try:
            x = np.linalg.solve(self._offset(omega) * self.eye - self.m, ss.b)
        except np.linalg.LinAlgError:
            return np.full(ss.d.shape, math.inf, dtype=complex)
        return ss.c @ x + ss.d


def evaluate(ss: StateSpaceData, point: np.ndarray) -> np.ndarray:
    """L at the complex points (shape (k, p, m))."""
    return FrequencyResponse(ss).at_points(point)


def response_matrix(ss: StateSpaceData, omega: np.ndarray) -> np.ndarray:
    """L(j omega) (or L(e^{j omega dt})) for each omega [rad/s], shape (k, p, m)."""
    return FrequencyResponse(ss).matrix(omega)


def response(ss: StateSpaceData, omega: np.ndarray) -> np.ndarray:
    """SISO L at each omega [rad/s]."""
    return response_matrix(ss, omega)[:, 0, 0]
