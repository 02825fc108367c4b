"""The batched margins' grid pass in one compiled loop: where on each sample's grid the
crossings and extrema lie, without forming L on the whole grid.

``batched_margins`` evaluates L(e^{j w dt}) (or L(j w)) of n samples on grids of a few thousand
points and scans the result several times (|L|, Im L / |L|, |1 + L|, |1/(1 + L) - 1/2|): each
scan reads an (n, G) complex array far larger than the cache. Here one pass over each row
evaluates the modal sum d + sum_i r_i / (z - lambda_i) point by point, in the same IEEE
operations as numpy (its complex division, Smith's, written out) and reports only what the
refinement needs: the grid intervals where log|L| or Im L changes sign, the points where
either is exactly 0, and per row the first index of the least |1 + L| and of the largest
|1/(1 + L) - 1/2|. Magnitudes are compared squared (the same order except within rounding of
a tie; the values reported are computed again, by numpy, at the points found). Rows without a
modal form are skipped (the caller evaluates them by resolvent solves). ``mu_argmax`` does the
same for the 2x2 loops' disk margins: per row, the first index of the largest mu(S - I/2).
None from ``load`` when no C compiler is there: ``batched_margins`` then scans numpy arrays
(``tests/test_gridc.py``: the same events and indices, but on plateaus flat to rounding, where
|L| is within rounding of 1, or where |L| overflows; the same operations as numpy's where the
C library's sin and cos are numpy's, as glibc's are).
"""

from __future__ import annotations

import ctypes
import functools

import numpy as np

SOURCE = r"""
#include <math.h>

/* numpy's complex division (Smith's method, as umath's loops), on (ar, ai) / (br, bi) */
static inline void cdiv(double ar, double ai, double br, double bi, double* qr, double* qi) {
  double bra = fabs(br), bia = fabs(bi);
  if (bra >= bia) {
    if (bra == 0 && bia == 0) { *qr = ar / bra; *qi = ai / bra; return; }
    double rat = bi / br, scl = 1.0 / (br + bi * rat);
    *qr = (ar + ai * rat) * scl; *qi = (ai - ar * rat) * scl;
  } else {
    double rat = br / bi, scl = 1.0 / (bi + br * rat);
    *qr = (ar * rat + ai) * scl; *qi = (ai * rat - ar) * scl;
  }
}

/* the sign of log|L| (kind 0) and of Im L (kind 1): 2 where not finite */
static inline int mag_sign(double lr, double li) {
  if (!isfinite(lr) || !isfinite(li) || (lr == 0 && li == 0)) return 2;
  double m2 = lr * lr + li * li;
  return m2 > 1 ? 1 : (m2 < 1 ? -1 : 0);
}
static inline int imag_sign(double lr, double li) {
  if (!isfinite(lr) || !isfinite(li) || (lr == 0 && li == 0)) return 2;
  return li > 0 ? 1 : (li < 0 ? -1 : 0);
}

/* records (r, j, kind + 1) where the sign s is 0 and (r, j - 1, kind) where it changed
   from the previous point's (both finite); nonzero when the room (cap) is full */
static inline int track(int s, int* prev, int r, int j, int kind, int* events, int* count,
                        int cap) {
  if (s == 0) {
    if (*count >= cap) return 1;
    events[3 * *count] = r; events[3 * *count + 1] = j; events[3 * *count + 2] = kind + 1;
    (*count)++;
  }
  if (j > 0 && s != 2 && *prev != 2 && s * *prev < 0) {
    if (*count >= cap) return 1;
    events[3 * *count] = r; events[3 * *count + 1] = j - 1; events[3 * *count + 2] = kind;
    (*count)++;
  }
  *prev = s;
  return 0;
}

/* events[3 e .. 3 e + 2] = (row, j, kind): kind 0 log|L| changes sign between j and j + 1,
   1 log|L| = 0 at j, 2 Im L changes sign, 3 Im L = 0 at j; want: 1 magnitude events, 2
   imaginary-part events, 4 argmin |1 + L|, 8 argmax |1/(1 + L) - 1/2|. Returns the number of
   events, or -1 when more than cap. */
int grid_events(int n, int width, const double* w, const int* lengths, double dt, int k,
                const double* lam, const double* res, const double* d,
                const unsigned char* skip, int want, int cap, int* events,
                int* argmin_mod, int* argmax_disk) {
  int count = 0;
  for (int r = 0; r < n; r++) {
    argmin_mod[r] = -1; argmax_disk[r] = -1;
    if (skip[r]) continue;
    const double* lr_ = lam + 2 * (long long)r * k;
    const double* rr_ = res + 2 * (long long)r * k;
    double best_mod = 0, best_disk = 0;
    int prev_m = 2, prev_i = 2;
    for (int j = 0; j < lengths[r]; j++) {
      double om = w[(long long)r * width + j], zr, zi;
      if (dt > 0) { double th = om * dt; zr = cos(th); zi = sin(th); }
      else { zr = 0.0; zi = om; }
      double sr = d[2 * r], si = d[2 * r + 1];
      for (int i = 0; i < k; i++) {
        double qr, qi;
        cdiv(rr_[2 * i], rr_[2 * i + 1], zr - lr_[2 * i], zi - lr_[2 * i + 1], &qr, &qi);
        sr += qr; si += qi;
      }
      if ((want & 1) && track(mag_sign(sr, si), &prev_m, r, j, 0, events, &count, cap)) return -1;
      if ((want & 2) && track(imag_sign(sr, si), &prev_i, r, j, 2, events, &count, cap)) return -1;
      if (want & 12) {
        double ar = 1 + sr, ai = si;
        if (want & 4) {
          double m = ar * ar + ai * ai;
          if (!isnan(m) && (argmin_mod[r] < 0 || m < best_mod)) {
            best_mod = m; argmin_mod[r] = j;
          }
        }
        if (want & 8) {
          double qr, qi;
          cdiv(1.0, 0.0, ar, ai, &qr, &qi);
          qr -= 0.5;
          /* 1 + L = 0 gives (inf, nan): an infinite magnitude, as numpy's abs has it */
          double m = (isinf(qr) || isinf(qi)) ? INFINITY : qr * qr + qi * qi;
          if (!isnan(m) && (argmax_disk[r] < 0 || m > best_disk)) {
            best_disk = m; argmax_disk[r] = j;
          }
        }
      }
    }
  }
  return count;
}

static inline void cmul(double ar, double ai, double br, double bi, double* pr, double* pi) {
  *pr = ar * br - ai * bi; *pi = ar * bi + ai * br;
}

/* mu(S - I/2) of a 2x2 loop response L = (l[0] l[1]; l[2] l[3]) (interleaved complex), S =
   (I + L)^-1 in closed form, mu for two scalar blocks (``margins.mu2``) */
static double mu_of(const double* l) {
  double ar = 1 + l[0], ai = l[1], br = l[2], bi = l[3], cr = l[4], ci = l[5];
  double dr = 1 + l[6], di = l[7], pr, pi, qr, qi, detr, deti;
  cmul(ar, ai, dr, di, &pr, &pi);
  cmul(br, bi, cr, ci, &qr, &qi);
  detr = pr - qr; deti = pi - qi;
  double m00r, m00i, m01r, m01i, m10r, m10i, m11r, m11i;
  cdiv(dr, di, detr, deti, &m00r, &m00i); m00r -= 0.5;
  cdiv(-br, -bi, detr, deti, &m01r, &m01i);
  cdiv(-cr, -ci, detr, deti, &m10r, &m10i);
  cdiv(ar, ai, detr, deti, &m11r, &m11i); m11r -= 0.5;
  double xr, xi, yr, yi;
  cmul(m01r, m01i, m10r, m10i, &xr, &xi);
  double f = m00r * m00r + m00i * m00i + m11r * m11r + m11i * m11i + 2 * hypot(xr, xi);
  cmul(m00r, m00i, m11r, m11i, &yr, &yi);
  double det = hypot(yr - xr, yi - xi);
  double disc = f * f - 4 * det * det;
  return sqrt((f + sqrt(disc > 0 ? disc : 0.0)) / 2);
}

/* argmax[r]: the first index of the largest mu(S - I/2) on row r's grid, a NaN counted as 0
   (as margins.mimo_disk_margin counts it: an open-loop pole on the grid), -1 for a row
   skipped; res (n, k, 4) and d (n, 4) complex, entries (0,0), (0,1), (1,0), (1,1) */
int grid_mu(int n, int width, const double* w, const int* lengths, double dt, int k,
            const double* lam, const double* res, const double* d,
            const unsigned char* skip, int* argmax) {
  for (int r = 0; r < n; r++) {
    argmax[r] = -1;
    if (skip[r]) continue;
    const double* lr_ = lam + 2 * (long long)r * k;
    const double* rr_ = res + 8 * (long long)r * k;
    double best = 0;
    for (int j = 0; j < lengths[r]; j++) {
      double om = w[(long long)r * width + j], zr, zi;
      if (dt > 0) { double th = om * dt; zr = cos(th); zi = sin(th); }
      else { zr = 0.0; zi = om; }
      double l[8];
      for (int q = 0; q < 8; q++) l[q] = d[8 * r + q];
      for (int i = 0; i < k; i++) {
        double vr, vi;
        cdiv(1.0, 0.0, zr - lr_[2 * i], zi - lr_[2 * i + 1], &vr, &vi);
        for (int q = 0; q < 4; q++) {
          double tr, ti;
          cmul(vr, vi, rr_[8 * i + 2 * q], rr_[8 * i + 2 * q + 1], &tr, &ti);
          l[2 * q] += tr; l[2 * q + 1] += ti;
        }
      }
      double mu = mu_of(l);
      if (isnan(mu)) mu = 0.0;
      if (argmax[r] < 0 || mu > best) { best = mu; argmax[r] = j; }
    }
  }
  return 0;
}
"""

MAGNITUDE, IMAGINARY, MODULUS, DISK = 1, 2, 4, 8
_INT = ctypes.POINTER(ctypes.c_int)
_DBL = ctypes.POINTER(ctypes.c_double)
_U8 = ctypes.POINTER(ctypes.c_ubyte)


def _arguments(w, lengths, dt, lam, res, d, skip) -> tuple[list, list, np.ndarray]:
    """(the C functions' leading arguments n, width, w, lengths, dt, k, lam, res, d, skip;
    the contiguous arrays they point into, which the caller holds while the call runs; the
    rows not skipped)."""
    arrays = [np.ascontiguousarray(w, dtype=float), np.ascontiguousarray(lengths, np.intc),
              np.ascontiguousarray(lam, dtype=complex), np.ascontiguousarray(res, complex),
              np.ascontiguousarray(d, dtype=complex), np.ascontiguousarray(skip, np.ubyte)]
    w_, len_, lam_, res_, d_, skip_ = arrays
    args = [w_.shape[0], w_.shape[1], w_.ctypes.data_as(_DBL), len_.ctypes.data_as(_INT),
            float(dt), lam_.shape[1], lam_.ctypes.data_as(_DBL), res_.ctypes.data_as(_DBL),
            d_.ctypes.data_as(_DBL), skip_.ctypes.data_as(_U8)]
    return args, arrays, ~skip_.astype(bool)


class GridEvents:
    """The compiled grid pass (``load``)."""

    def __init__(self, lib: ctypes.CDLL) -> None:
        fn = lib.grid_events
        fn.argtypes = [ctypes.c_int, ctypes.c_int, _DBL, _INT, ctypes.c_double, ctypes.c_int,
                       _DBL, _DBL, _DBL, _U8, ctypes.c_int, ctypes.c_int, _INT, _INT, _INT]
        fn.restype = ctypes.c_int
        mu = lib.grid_mu
        mu.argtypes = [ctypes.c_int, ctypes.c_int, _DBL, _INT, ctypes.c_double, ctypes.c_int,
                       _DBL, _DBL, _DBL, _U8, _INT]
        mu.restype = ctypes.c_int
        self._fn, self._mu, self._lib = fn, mu, lib

    def mu_argmax(self, w: np.ndarray, lengths: np.ndarray, dt: float, lam: np.ndarray,
                  res: np.ndarray, d: np.ndarray, skip: np.ndarray) -> np.ndarray:
        """Per row, the grid index of the largest mu(S - I/2) of a 2x2 loop (-1 for a row
        skipped): lam (n, k) modes, res (n, k, 4) their residues in entries (0,0), (0,1),
        (1,0), (1,1), d (n, 4)."""
        args, held, _ = _arguments(w, lengths, dt, lam, res, d, skip)
        out = np.empty(w.shape[0], np.intc)
        self._mu(*args, out.ctypes.data_as(_INT))
        del held  # the arrays the pointers point into, alive until here
        return out

    def __call__(self, w: np.ndarray, lengths: np.ndarray, dt: float, lam: np.ndarray,
                 res: np.ndarray, d: np.ndarray, skip: np.ndarray, want: int,
                 cap: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(events (e, 3) of (row, j, kind) in row-then-j order, argmin |1 + L| (n,),
        argmax |1/(1 + L) - 1/2| (n,)), -1 for a row skipped or without a finite value;
        w (n, G) each row's grid (the first lengths[i] entries), lam and res (n, k) the modes
        and residues, d (n,) complex; ``cap``: the events room to start with."""
        args, held, kept = _arguments(w, lengths, dt, lam, res, d, skip)
        n = w.shape[0]
        amin, amax = np.empty(n, np.intc), np.empty(n, np.intc)
        # at most one event of each kind pair per point: room for that many always suffices
        bound = 2 * int(np.asarray(lengths)[kept].sum()) + 1
        cap = min(16 * n + 64 if cap is None else max(int(cap), 1), bound)
        while True:
            events = np.empty((cap, 3), np.intc)
            count = self._fn(*args, want, cap, events.ctypes.data_as(_INT),
                             amin.ctypes.data_as(_INT), amax.ctypes.data_as(_INT))
            if count >= 0:
                del held  # the arrays the pointers point into, alive until here
                return events[:count], amin, amax
            cap = bound  # a loop whose |L| or phase oscillates along its grid: room for all


def load() -> GridEvents | None:
    """The grid pass compiled (cached on disk by content, loaded once per process and
    compiler), or None where compiling is off (``batchc.sweep_compiler``) or fails."""
    from toolbox.robust.batchc import sweep_compiler

    cc = sweep_compiler()
    return _load(cc) if cc is not None else None


@functools.cache
def _load(cc: str) -> GridEvents | None:
    from toolbox.robust.batchc import compile_shared

    lib = compile_shared(SOURCE, "grid_events", cc)
    return GridEvents(lib) if lib is not None else None
