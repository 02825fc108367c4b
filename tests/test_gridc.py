"""The compiled grid pass (``toolbox.robust.gridc``) against numpy's scan of L on the same
grid (``batched_margins._scan``), the oracle: the same crossing intervals, exact zeros and
extremum indices, on random loops of every size, continuous and discrete, with rows that have
no modal form and rows whose |L| and phase cross many times."""

from __future__ import annotations

import numpy as np
import pytest

from toolbox.robust import gridc
from toolbox.robust.batched_loops import LoopStack
from toolbox.robust.batched_margins import PER_DECADE, _grid_events, _grids, _Modal, _scan

ALL = gridc.MAGNITUDE | gridc.IMAGINARY | gridc.MODULUS | gridc.DISK

native = gridc.load()
needs_cc = pytest.mark.skipif(native is None, reason="no C compiler: numpy's scan is used")


def _random_stack(rng, n: int, k: int, dt: float, jordan: bool = False) -> LoopStack:
    """n random loops of k states: poles inside the boundary (some near it, lightly damped),
    gains over six decades; ``jordan``: every third sample a defective (Jordan) A."""
    a = np.empty((n, k, k))
    for i in range(n):
        if dt > 0:
            radius = rng.uniform(0.2, 0.9999, k)
            angle = rng.uniform(0, np.pi, k)
            poles = radius * np.cos(angle)
        else:
            poles = -10.0 ** rng.uniform(-3, 3, k)
        q = rng.normal(size=(k, k))
        a[i] = q @ np.diag(poles) @ np.linalg.inv(q)
        if jordan and i % 3 == 0:
            a[i] = np.diag(np.full(k, poles[0])) + np.diag(np.ones(k - 1), 1)
    b = rng.normal(size=(n, k, 1))
    c = rng.normal(size=(n, 1, k)) * 10.0 ** rng.uniform(-3, 3, (n, 1, 1))
    d = rng.normal(size=(n, 1, 1)) * rng.choice([0.0, 1.0], (n, 1, 1))
    return LoopStack(a, b, c, d, dt)


def _same(numpy_scan, compiled, lw, agree: float = 0.9) -> None:
    """The same events; extremum indices whose values (numpy's, on lw) are equal to rounding:
    the compiled pass compares squared magnitudes, so on a plateau flat to the last bits
    it may pick another point of it (the value reported is refined from there)."""
    (ev_a, min_a, max_a), (ev_b, min_b, max_b) = numpy_scan, compiled
    for kind in range(4):
        for x, y in zip(ev_a.get(kind, ((), ())), ev_b.get(kind, ((), ())), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=f"kind {kind}")
    rows = np.arange(lw.shape[0])
    with np.errstate(all="ignore"):
        for ia, ib, values in ((min_a, min_b, np.abs(1 + lw)),
                               (max_a, max_b, np.abs(1 / (1 + lw) - 0.5))):
            va, vb = values[rows, ia], values[rows, ib]
            close = (va == vb) | (np.abs(va - vb) <= 4e-16 * np.abs(va))
            assert close.all(), (rows[~close], ia[~close], ib[~close], va[~close], vb[~close])
            assert np.mean(ia == ib) >= agree  # the same point but on plateaus


@needs_cc
@pytest.mark.parametrize("dt", [0.0, 1e-4, 0.01, 0.05])
@pytest.mark.parametrize("k", [1, 2, 5, 9])
def test_the_compiled_pass_finds_what_numpy_finds(dt, k):
    rng = np.random.default_rng(int(dt * 1e4) * 10 + k)
    stack = _random_stack(rng, 24, k, dt, jordan=k > 1)
    modal = _Modal(stack)
    w, lengths = _grids(modal.lam, dt, PER_DECADE)
    found = 0
    for want in (ALL, gridc.MAGNITUDE, gridc.IMAGINARY | gridc.DISK, gridc.MODULUS):
        lw = modal.grid(w)
        ref = _scan(lw, want)
        got = _grid_events(modal, w, lengths, want)
        _same(ref, got, lw)
        found += sum(len(r) for r, _ in got[0].values())
    if k > 1:
        assert modal.bad.size, "the Jordan samples go by resolvent solves"
    assert found > 0  # the test compares crossings, not only empty lists


@needs_cc
def test_many_crossings_outgrow_the_first_room():
    """Lightly damped resonances all along the grid: more events than the first buffer holds
    (it grows, nothing is dropped)."""
    n, pairs = 6, 12
    dt = 0.01
    lam = np.concatenate([0.995 * np.exp(1j * np.linspace(0.1, 3.0, pairs)),
                          0.995 * np.exp(-1j * np.linspace(0.1, 3.0, pairs))])
    a = np.zeros((n, 2 * pairs, 2 * pairs), complex)
    a[:] = np.diag(lam)
    # a real realisation of the conjugate pairs: block rotations
    blocks = np.zeros((2 * pairs, 2 * pairs))
    for i, z in enumerate(lam[:pairs]):
        blocks[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[z.real, -z.imag], [z.imag, z.real]]
    stack = LoopStack(np.repeat(blocks[None], n, 0), np.ones((n, 2 * pairs, 1)),
                      np.ones((n, 1, 2 * pairs)) * np.linspace(0.05, 5, n)[:, None, None],
                      np.zeros((n, 1, 1)), dt)
    modal = _Modal(stack)
    w, lengths = _grids(modal.lam, dt, PER_DECADE)
    raw, amin, amax = native(w, lengths, dt, modal.lam, modal.res, modal.d, ~modal.ok, ALL,
                             cap=4)
    assert len(raw) > 4 * n
    lw = modal.grid(w)
    events = {kind: (raw[raw[:, 2] == kind, 0], raw[raw[:, 2] == kind, 1]) for kind in range(4)}
    _same(_scan(lw, ALL), (events, amin, amax), lw)


def _random_mimo_stack(rng, n: int, k: int, dt: float) -> LoopStack:
    """n random 2x2 loops of k states (every fourth sample defective: resolvent solves)."""
    one = _random_stack(rng, n, k, dt, jordan=True)
    b = rng.normal(size=(n, k, 2))
    c = rng.normal(size=(n, 2, k)) * 10.0 ** rng.uniform(-2, 2, (n, 1, 1))
    d = rng.normal(size=(n, 2, 2)) * rng.choice([0.0, 0.3], (n, 1, 1))
    return LoopStack(one.a, b, c, d, dt)


@needs_cc
@pytest.mark.parametrize("dt", [0.0, 0.01])
@pytest.mark.parametrize("k", [2, 6])
def test_the_compiled_mu_scan_gives_numpy_s_disk_margins(dt, k, monkeypatch):
    """The 2x2 disk margins with the grid's peak of mu found by the compiled pass against the
    same margins with numpy's scan (the oracle): equal to rounding (a plateau flat to the last
    bits may be entered at another of its points), and bit for bit on most samples. A margin
    of 2 is mu -> 1/2 as L -> 0 (the limit at 0 or infinity): the plateau there is flat to
    1e-9, and its local refinements from two of its points differ as much (the one-loop
    comparison in test_robust_margins.py allows 1e-5 there)."""
    from toolbox.robust.batched_margins import mimo_disk_margins

    stack = _random_mimo_stack(np.random.default_rng(7 + k), 24, k, dt)
    got = mimo_disk_margins(stack)
    monkeypatch.setattr(gridc, "load", lambda: None)
    want = mimo_disk_margins(stack)
    finite = np.isfinite(want)
    assert finite.sum() > 12  # the test compares margins, not only infinities
    np.testing.assert_array_equal(np.isfinite(got), finite)
    plateau = finite & (np.abs(want - 2) < 1e-6)
    np.testing.assert_allclose(got[finite & ~plateau], want[finite & ~plateau], rtol=1e-12)
    np.testing.assert_allclose(got[plateau], want[plateau], atol=1e-5)
    assert np.mean(got == want) > 0.8


def _scan_input(w, dt, lam, res, d):
    """L on the grid rows as ``_Modal.grid`` forms it (the numpy scan's input)."""
    from toolbox.robust.batched_margins import on_circle

    z = on_circle(w * dt) if dt > 0 else 1j * w
    out = np.empty(w.shape, complex)
    out[:] = d[:, None]
    with np.errstate(all="ignore"):
        for i in range(lam.shape[1]):
            out += res[:, i, None] / (z - lam[:, i, None])
    return out


def _exactly_on_the_grid(w, dt):
    """A pole at the grid point w exactly as the pass forms z there (z - pole = 0)."""
    th = w * dt
    return complex(np.cos(th), np.sin(th)) if dt > 0 else 1j * w


@needs_cc
@pytest.mark.parametrize("dt", [0.0, 0.01])
def test_exact_zeros_and_poles_on_the_grid_as_numpy_has_them(dt):
    """Rows where |L| = 1 and Im L = 0 exactly at every point (L = d), where Im L = 0 only, and
    where a pole sits exactly on a grid point (L not finite there): the compiled pass reports
    the same events and extremum indices as numpy's scan of the same L."""
    g = 801
    # 1.0 on the grid exactly (the last row's 1 + L = 0 there)
    row = np.concatenate([np.logspace(-2, -0.01, 400), [1.0], np.logspace(0.01, 2, 400)])
    w = np.tile(row, (5, 1))
    lengths = np.full(5, g)
    pole = _exactly_on_the_grid(w[0, 300], dt)
    lam = np.array([[0.5, 0.2], [0.5, 0.2], [pole, np.conj(pole)], [pole, np.conj(pole)],
                    [0.0, 0.5]])
    if dt == 0:
        lam[:2] = -lam[:2]
    else:
        lam[4] = [1.0, 0.5]  # an integrator at z = 1
    res = np.array([[0, 0], [0, 0], [1.0, 1.0], [0.3 + 2j, 0.3 - 2j], [-1j, 0.0]])
    d = np.array([1.0, 0.5, 0.0, -0.2, 0.0], dtype=complex)
    lw = _scan_input(w, dt, lam, res, d)
    assert not np.isfinite(lw[2:4, 300]).any()  # the poles are on the grid
    if dt == 0:
        assert lw[4, 400] == -1  # L = -j / (j omega) = -1 at omega = 1: 1 + L = 0
    raw, amin, amax = native(w, lengths, dt, lam, res, d, np.zeros(5, bool), ALL)
    events = {kind: (raw[raw[:, 2] == kind, 0], raw[raw[:, 2] == kind, 1]) for kind in range(4)}
    ref = _scan(lw, ALL)
    _same(ref, (events, amin, amax), lw, agree=0.75)  # a third row is a plateau at 1/2
    assert np.sum(events[1][0] == 0) == g and np.sum(events[3][0] == 0) == g  # |L| = 1, real
    assert np.sum(events[1][0] == 1) == 0 and np.sum(events[3][0] == 1) == g  # real only
    if dt == 0:
        assert amax[4] == 400  # |1/(1 + L) - 1/2| is infinite there


@needs_cc
@pytest.mark.parametrize("dt", [0.0, 0.01])
def test_the_mu_peak_skips_a_pole_on_the_grid_as_the_one_loop_analysis(dt):
    """mu(S - I/2) is NaN where an open-loop pole sits exactly on a grid point; it counts as 0
    there (``margins.mimo_disk_margin`` does so), so the peak is the largest elsewhere, as
    numpy's scan of the same L finds it (first index of the largest value)."""
    from toolbox.robust.batched_margins import _mu_of

    g = 801
    n = 3
    w = np.tile(np.logspace(-2, 2, g), (n, 1))
    lengths = np.full(n, g)
    rng = np.random.default_rng(3)
    at = np.array([300, 0, 650])  # the first point too: a NaN there must not hold the peak
    lam = np.array([[p, np.conj(p), -0.5 if dt == 0 else 0.5]
                    for p in (_exactly_on_the_grid(w[0, j], dt) for j in at)])
    res = rng.normal(size=(n, 3, 4)) + 1j * rng.normal(size=(n, 3, 4))
    res[:, 1] = np.conj(res[:, 0])
    d = rng.normal(size=(n, 4)) * 0.1 + 0j
    ls = np.stack([_scan_input(w, dt, lam, res[:, :, q], d[:, q]) for q in range(4)], axis=-1)
    with np.errstate(all="ignore"):
        mus = _mu_of(ls.reshape(n, g, 2, 2))
    rows = np.arange(n)
    assert np.isnan(mus[rows, at]).all()  # the poles are on the grid
    want = np.argmax(np.nan_to_num(mus, nan=0.0), axis=1)
    got = native.mu_argmax(w, lengths, dt, lam, res, d, np.zeros(n, bool))
    np.testing.assert_allclose(mus[rows, got], mus[rows, want], rtol=4e-16)
    assert (got != at).all()


@needs_cc
def test_compiling_turned_off_scans_with_numpy_to_the_same_margins(monkeypatch):
    """``WMR_TOOLBOX_COMPILE_SWEEP=0`` (or ``WMR_TOOLBOX_COMPILE=0``) leaves the pass to numpy,
    read at each call (not only at the first); the margins agree with the compiled pass's."""
    from toolbox.robust.batched_margins import siso_margins

    stack = _random_stack(np.random.default_rng(12), 24, 4, 0.01, jordan=True)
    compiled = siso_margins(stack)
    for name in ("WMR_TOOLBOX_COMPILE_SWEEP", "WMR_TOOLBOX_COMPILE"):
        with monkeypatch.context() as m:
            m.setenv(name, "0")
            m.delenv("WMR_TOOLBOX_COMPILE_SWEEP" if name == "WMR_TOOLBOX_COMPILE" else "_",
                     raising=False)
            assert gridc.load() is None
            scanned = siso_margins(stack)
        for key, value in compiled.items():
            np.testing.assert_allclose(scanned[key], value, rtol=1e-12, err_msg=key)
    assert gridc.load() is not None
