"""``toolbox.analysis.brent`` against SciPy's ``brentq`` and bounded ``minimize_scalar`` (the
oracles: the same methods, independently written) on random problems, and the errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq, minimize_scalar

from toolbox.analysis.brent import bounded_minimum, brent_root
from toolbox.errors import SolverError


def _random_polynomial(rng) -> np.poly1d:
    return np.poly1d(rng.normal(size=int(rng.integers(2, 7))))


def test_roots_equal_brentq_on_random_brackets():
    """Random polynomials and transcendental functions over brackets from 1e-6 to 1e6 wide: the
    same root as SciPy to the tolerance asked of both (xtol = 1e-15 a, rtol = 1e-15), i.e.
    within a few eps of each other, whatever route each took."""
    rng = np.random.default_rng(3)
    tried = 0
    while tried < 300:
        scale = 10 ** rng.uniform(-6, 6)
        a = scale * rng.uniform(0.1, 1)
        b = a + scale * rng.uniform(0.01, 10)
        if tried % 2:
            poly = _random_polynomial(rng)
            def fun(x, poly=poly, scale=scale):
                return float(poly(x / scale))
        else:
            c1, c2 = rng.normal(size=2)
            def fun(x, c1=c1, c2=c2, scale=scale):
                return math.sin(3 * x / scale + c1) + 0.5 * c2
        if not fun(a) * fun(b) < 0:
            continue
        tried += 1
        ours = brent_root(fun, a, b, xtol=a * 1e-15, rtol=1e-15)
        theirs = brentq(fun, a, b, xtol=a * 1e-15, rtol=1e-15)
        assert a <= ours <= b
        assert abs(ours - theirs) <= 4 * (a * 1e-15 + 1e-15 * abs(theirs)) + 4e-16 * abs(theirs)


def test_minima_equal_minimize_scalar_on_random_intervals():
    """Random smooth functions with one minimum inside [lo, hi] (and some with it at an end):
    the same point as SciPy's bounded method within the asked xatol plus sqrt(eps) |x|, and a
    value no worse than SciPy's beyond rounding."""
    rng = np.random.default_rng(5)
    for k in range(300):
        scale = 10 ** rng.uniform(-6, 6)
        lo = scale * rng.uniform(0.1, 1)
        hi = lo + scale * rng.uniform(0.01, 10)
        centre = lo + (hi - lo) * (rng.uniform(-0.2, 1.2) if k % 3 == 0 else rng.uniform(0, 1))
        width = (hi - lo) * rng.uniform(0.05, 2)
        def fun(x, centre=centre, width=width):
            return -1 / (1 + ((x - centre) / width) ** 2) + 0.1 * math.cos((x - centre) / width)
        xatol = lo * 1e-12
        x, fx = bounded_minimum(fun, lo, hi, xatol)
        res = minimize_scalar(fun, bounds=(lo, hi), method="bounded", options={"xatol": xatol})
        assert lo <= x <= hi and fx == fun(x)
        tol = 2 * (math.sqrt(2.2e-16) * abs(res.x) + xatol)
        assert abs(x - res.x) <= tol, (x, res.x, tol)
        assert fx <= res.fun + 1e-14 * abs(res.fun)


def test_a_bracket_without_a_sign_change_is_refused():
    with pytest.raises(ValueError, match="no sign change"):
        brent_root(lambda x: x * x + 1, -1.0, 1.0, 1e-12, 1e-15)


def test_a_root_search_that_runs_out_of_evaluations_says_so():
    with pytest.raises(SolverError, match="did not converge in 3"):
        brent_root(lambda x: x ** 3 - 2, 0.0, 2.0, 1e-300, 1e-15, maxiter=3)


def test_an_exact_zero_at_an_end_is_returned():
    assert brent_root(lambda x: x - 1, 1.0, 2.0, 1e-12, 1e-15) == 1.0
    assert brent_root(lambda x: x - 2, 1.0, 2.0, 1e-12, 1e-15) == 2.0
