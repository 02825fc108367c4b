"""Brent's methods on one real variable: a bracketed root and a bounded minimum.

The margins refine crossovers and extrema with these. SciPy's ``brentq`` and
``minimize_scalar(method="bounded")`` do the same, but importing ``scipy.optimize`` costs a
quarter of a second, a twentieth of ``toolbox check designs/`` (``tests/test_brent.py`` checks
both functions against SciPy's on random problems).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from toolbox.errors import SolverError

GOLDEN = 0.5 * (3.0 - math.sqrt(5.0))  # the golden section's smaller part, 0.382
SQRT_EPS = math.sqrt(2.2e-16)


def brent_root(fun: Callable[[float], float], a: float, b: float, xtol: float,
               rtol: float, maxiter: int = 100) -> float:
    """A zero of ``fun`` in [a, b], where ``fun(a)`` and ``fun(b)`` differ in sign, to within
    ``xtol + rtol |x|`` (inverse quadratic interpolation, secant steps and bisection).

    A bracket without a sign change is a ValueError; no convergence within ``maxiter``
    evaluations a SolverError."""
    fa, fb = fun(a), fun(b)
    if fa == 0:
        return a
    if fb == 0:
        return b
    if fa * fb > 0:
        raise ValueError(f"no sign change on [{a:.17g}, {b:.17g}]: f = {fa:.3g}, {fb:.3g}")
    # b: the best estimate; a: the previous one; c: the far end of the bracket [b, c]
    c, fc = a, fa
    step = prev_step = b - a
    for _ in range(maxiter):
        if (fb > 0) == (fc > 0):  # the root left [b, c]: the previous estimate is the far end
            c, fc = a, fa
            step = prev_step = b - a
        if abs(fc) < abs(fb):  # keep b the better end
            a, b, c = b, c, b
            fa, fb, fc = fb, fc, fb
        tol = 0.5 * (xtol + rtol * abs(b))
        half = 0.5 * (c - b)
        if fb == 0 or abs(half) < tol:
            return b
        if abs(prev_step) > tol and abs(fb) < abs(fa):
            if a == c:  # two points: the secant
                trial = -fb * (b - a) / (fb - fa)
            else:  # three: inverse quadratic interpolation through (a, b, c)
                da = (fa - fb) / (a - b)
                dc = (fc - fb) / (c - b)
                trial = -fb * (fc * dc - fa * da) / (dc * da * (fc - fa))
            if 2 * abs(trial) < min(abs(prev_step), 3 * abs(half) - tol):
                prev_step, step = step, trial  # interpolation shrinks fast enough: take it
            else:
                prev_step = step = half
        else:
            prev_step = step = half
        a, fa = b, fb
        b += step if abs(step) > tol else math.copysign(tol, half)
        fb = fun(b)
    raise SolverError(f"Brent's root search did not converge in {maxiter} evaluations on "
                      f"[{min(b, c):.17g}, {max(b, c):.17g}]")


def bounded_minimum(fun: Callable[[float], float], lo: float, hi: float, xatol: float,
                    maxiter: int = 500) -> tuple[float, float]:
    """(x, fun(x)) at a local minimum of ``fun`` on [lo, hi], to within ``xatol`` (plus
    sqrt(eps) |x|): golden-section steps, parabolic ones where the parabola is trusted.
    At most ``maxiter`` evaluations; the best point so far is returned when they run out (the
    callers compare it with what they had, so a short search can only fail to improve)."""
    a, b = lo, hi
    x = w = v = a + GOLDEN * (b - a)  # x: best, w: second best, v: the one before
    fx = fw = fv = fun(x)
    d = e = 0.0  # this step and the one before
    for _ in range(maxiter - 1):
        mid = 0.5 * (a + b)
        tol1 = SQRT_EPS * abs(x) + xatol / 3.0
        tol2 = 2.0 * tol1
        if abs(x - mid) <= tol2 - 0.5 * (b - a):
            break
        golden = True
        if abs(e) > tol1:  # a parabola through x, w and v
            r = (x - w) * (fx - fv)
            q = (x - v) * (fx - fw)
            p = (x - v) * q - (x - w) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = abs(q)
            r, e = e, d
            if abs(p) < abs(0.5 * q * r) and q * (a - x) < p < q * (b - x):
                golden = False
                d = p / q
                u = x + d
                if u - a < tol2 or b - u < tol2:  # not too close to the ends
                    d = tol1 if mid >= x else -tol1
        if golden:
            e = (a - x) if x >= mid else (b - x)
            d = GOLDEN * e
        u = x + (math.copysign(max(abs(d), tol1), d) if d != 0 else tol1)
        fu = fun(u)
        if fu <= fx:
            if u >= x:
                a = x
            else:
                b = x
            v, fv, w, fw, x, fx = w, fw, x, fx, u, fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, fv, w, fw = w, fw, u, fu
            elif fu <= fv or v == x or v == w:
                v, fv = u, fu
    return x, fx
