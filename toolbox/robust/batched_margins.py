"""Stability margins of many loops at once: the definitions of ``toolbox.analysis.margins``,
evaluated with stacked linear algebra.

Per stack of n single loops: one batched eigen-decomposition gives the modal form
L(z) = sum_i r_i / (z - lambda_i) + d; L is evaluated on one log grid shared by the stack
(wide enough for every sample's corners, 500 points a decade, up to Nyquist), crossings found
where the sign changes are refined by bisection to the last bit, extrema by golden section.
Samples whose eigenvectors are ill conditioned (cond >= 1e6, where the modal form loses
accuracy) are evaluated by batched resolvent solves instead, as the one-loop analysis does.
The values agree with the one-loop analysis to about 1e-10 relative
(``tests/test_robust_margins.py``).
"""

from __future__ import annotations

import math

import numpy as np

from toolbox.analysis.margins import POLE_MAGNITUDE, STABILITY_TOL, mu2
from toolbox.robust import gridc
from toolbox.robust.batched_loops import LoopStack

PER_DECADE = 500
MIMO_PER_DECADE = 100
# a bracket is one or two grid steps (0.5 % at 500 a decade): 52 halvings reach the last bit
# of the root; 50 golden-section steps narrow it to 1e-12 relative, where the extremum's
# value no longer changes in double precision (it is flat there, quadratically)
BISECT_ITERATIONS = 52
GOLDEN_ITERATIONS = 50
MARGIN_FIELDS = ("gain_margin_db", "phase_margin_deg", "delay_margin_s", "modulus_margin",
                 "disk_margin", "stable")


def on_circle(theta: np.ndarray) -> np.ndarray:
    """e^{j theta} as cos + j sin filled in place: the same numbers as np.exp(1j * theta), in
    two thirds of the time (no complex exponential of a zero real part)."""
    out = np.empty(np.shape(theta), dtype=complex)
    out.real = np.cos(theta)
    out.imag = np.sin(theta)
    return out


def stable(stack: LoopStack) -> np.ndarray:
    """Closed-loop stability of each sample (every pole inside the boundary, with the same
    tolerance as the one-loop analysis), and the closed-loop poles (n, k)."""
    poles = np.linalg.eigvals(stack.closed_loop_a())
    if stack.is_discrete:
        ok = np.all(np.abs(poles) < 1 - STABILITY_TOL, axis=1)
    else:
        ok = np.all(poles.real < -STABILITY_TOL, axis=1)
    return ok, poles


def _grids(lam: np.ndarray, dt: float, per_decade: int, mimo: bool = False
           ) -> tuple[np.ndarray, np.ndarray]:
    """Each sample's own grid, exactly ``margins.frequency_grid`` (and the filtering that
    ``margins``/``mimo_disk_margin`` apply to it), as rows of one array padded with NaN:
    (grids (n, G), lengths (n,)). The same grid per sample gives the same brackets and
    endpoints as the one-loop analysis, so the refined values agree to rounding.

    The rows are np.logspace's numbers, formed for all samples at once (its y = j step +
    start, the end set to stop, 10 ** y); the scalars that size each row (ends, count) are
    computed per sample with ``math``, as ``frequency_grid`` does (a test compares the rows
    with np.logspace bit for bit)."""
    n = lam.shape[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        if dt > 0:
            nonzero = np.abs(lam) > 0
            corners = np.where(nonzero, np.abs(np.log(np.where(nonzero, lam, 1.0)
                                                      .astype(complex))) / dt, np.nan)
        else:
            corners = np.abs(lam).astype(float)
        corners = np.where(corners > 1e-9, corners, np.nan)
        found = np.any(corners > 1e-9, axis=1)
        c_min = np.where(found, np.nanmin(np.where(found[:, None], corners, 1.0), axis=1), 1.0)
        c_max = np.where(found, np.nanmax(np.where(found[:, None], corners, 1.0), axis=1), 1.0)
    top = math.pi / dt if dt > 0 else None
    starts, steps, stops, counts = (np.empty(n) for _ in range(4))
    for i in range(n):
        lo = float(c_min[i]) * 1e-3
        hi = top if top is not None else float(c_max[i]) * 1e3
        lo = min(lo, hi * 1e-6)
        count = max(200, int(per_decade * math.log10(hi / lo)))
        starts[i], stops[i], counts[i] = math.log10(lo), math.log10(hi), count
        steps[i] = (stops[i] - starts[i]) / (count - 1)
    width = int(counts.max())
    j = np.arange(width, dtype=float)
    y = j[None, :] * steps[:, None] + starts[:, None]
    last = counts.astype(int) - 1
    y[np.arange(n), last] = stops
    with np.errstate(over="ignore"):  # a short row's tail may overflow: it is not read
        w = np.power(10.0, y)
    nyq = math.pi / dt if dt > 0 else math.inf
    if dt > 0:  # every row ends exactly at pi/dt (``margins.on_axis``), not 10 ** log10(pi/dt)
        w[np.arange(n), last] = nyq
    # each row increases: the kept part (w > 0, up to and with Nyquist, as the one-loop
    # analysis keeps) is one slice of it, found by bisection; 10 ** y underflowing to 0 only
    # at its start. SISO and multivariable rows are the same since the rule is one (``mimo``
    # is kept for the callers)
    first = [int(np.searchsorted(w[i, :last[i] + 1], 0.0, "right")) for i in range(n)]
    ends = [int(np.searchsorted(w[i, :last[i] + 1], nyq, "right")) for i in range(n)]
    lengths = np.array([e - f for f, e in zip(first, ends, strict=True)], dtype=int)
    out = np.full((n, int(lengths.max())), np.nan)
    for i in range(n):
        out[i, :lengths[i]] = w[i, first[i]:ends[i]]
    return out, lengths


class _Modal:
    """L of each sample: modal form where the eigenvectors are well conditioned, batched
    resolvent solves c (zI - A)^-1 b + d elsewhere (as ``margins.evaluate`` chooses)."""

    def __init__(self, stack: LoopStack) -> None:
        self.dt = stack.dt
        self.stack = stack
        lam, vec = np.linalg.eig(stack.a)
        self.lam = lam
        self.ok = np.linalg.cond(vec) < 1e6
        safe = np.where(self.ok[:, None, None], vec, np.eye(vec.shape[1])[None])
        left = (stack.c[:, 0, :][:, None, :] @ safe)[:, 0, :]
        right = np.linalg.solve(safe, stack.b[:, :, [0]].astype(complex))[:, :, 0]
        self.res = left * right
        self.d = stack.d[:, 0, 0]
        self.bad = np.flatnonzero(~self.ok)

    def point(self, omega: np.ndarray) -> np.ndarray:
        return on_circle(omega * self.dt) if self.dt > 0 else 1j * omega

    def _solve(self, rows: np.ndarray, z: np.ndarray) -> np.ndarray:
        """c (zI - A)^-1 b + d at (rows[i], z[i]) pairs, in blocks to bound memory."""
        st = self.stack
        k = st.a.shape[1]
        out = np.empty(z.shape, complex)
        for lo in range(0, z.size, 8192):
            r, zz = rows[lo:lo + 8192], z[lo:lo + 8192]
            mats = zz[:, None, None] * np.eye(k)[None] - st.a[r]
            with np.errstate(all="ignore"):
                x = np.linalg.solve(mats, st.b[r][:, :, [0]].astype(complex))
            out[lo:lo + 8192] = (st.c[r][:, [0], :] @ x)[:, 0, 0] + st.d[r, 0, 0]
        return out

    def at(self, rows: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """L at (rows[i], omega[i]) pairs (same shapes)."""
        z = self.point(omega)
        out = np.full(z.shape, 0j) + self.d[rows]
        with np.errstate(all="ignore"):
            for i in range(self.lam.shape[1]):
                out = out + self.res[rows, i] / (z - self.lam[rows, i])
        if self.bad.size:
            sel = ~self.ok[rows]
            if sel.any():
                out[sel] = self._solve(rows[sel], z[sel])
        return out

    def grid(self, w: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """L on each sample's grid row w (n, G) (of the samples ``rows``, default all, w then
        their rows); NaN where the row is padded."""
        rows = np.arange(self.lam.shape[0]) if rows is None else rows
        z = self.point(w)
        out = np.empty(w.shape, complex)
        out[:] = self.d[rows, None]
        term = np.empty(w.shape, complex)  # in place: the grid is the sweep's largest array
        with np.errstate(all="ignore"):
            for i in range(self.lam.shape[1]):
                np.subtract(z, self.lam[rows, i, None], out=term)
                np.divide(self.res[rows, i, None], term, out=term)
                out += term
        for at, row in enumerate(rows):
            if not self.ok[row]:
                ok = np.isfinite(w[at])
                out[at, ok] = self._solve(np.full(int(ok.sum()), row), z[at, ok])
        return out


def _bisect(fun, rows, lo, hi):
    """Roots of fun(rows, omega) bracketed by [lo, hi] (a sign change), refined to the bit."""
    f_lo = fun(rows, lo)
    for _ in range(BISECT_ITERATIONS):
        mid = 0.5 * (lo + hi)
        f_mid = fun(rows, mid)
        same = np.sign(f_mid) == np.sign(f_lo)
        lo = np.where(same, mid, lo)
        f_lo = np.where(same, f_mid, f_lo)
        hi = np.where(same, hi, mid)
    return 0.5 * (lo + hi)


def _golden(fun, rows, lo, hi):
    """Minimum of fun(rows, omega) on [lo, hi] by golden section: (value, argmin)."""
    g = (math.sqrt(5) - 1) / 2
    x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1, f2 = fun(rows, x1), fun(rows, x2)
    for _ in range(GOLDEN_ITERATIONS):
        left = f1 < f2  # the minimum lies in [lo, x2]
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        new_x1 = np.where(left, hi - g * (hi - lo), x2)
        new_x2 = np.where(left, x1, lo + g * (hi - lo))
        new_f1 = np.where(left, np.nan, f2)
        new_f2 = np.where(left, f1, np.nan)
        x1, x2, f1, f2 = new_x1, new_x2, new_f1, new_f2
        if left.any():
            f1[left] = fun(rows[left], x1[left])
        if (~left).any():
            f2[~left] = fun(rows[~left], x2[~left])
    pick = f1 < f2
    return np.where(pick, f1, f2), np.where(pick, x1, x2)


def _pick(rows: np.ndarray, key: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Per row, the value whose key is smallest (first on ties); inf for rows without any."""
    out = np.full(n, math.inf)
    if rows.size:
        order = np.lexsort((key, rows))
        sorted_rows = rows[order]
        first = np.concatenate([[True], sorted_rows[1:] != sorted_rows[:-1]])
        out[sorted_rows[first]] = values[order[first]]
    return out


def _crossings(values: np.ndarray):
    """(rows, grid index) where a row of values changes sign between index j and j+1."""
    s = np.sign(values)
    fin = np.isfinite(values)
    hit = (s[:, :-1] * s[:, 1:] < 0) & fin[:, :-1] & fin[:, 1:]
    return np.nonzero(hit)


def _refined_min(fun, k, w, lengths, rows_all):
    """fun's grid minimum per row (at index k) refined on the neighbouring interval."""
    best = fun(rows_all, w[rows_all, k])
    lo = w[rows_all, np.maximum(k - 1, 0)]
    hi = w[rows_all, np.minimum(k + 1, lengths - 1)]
    val, _ = _golden(fun, rows_all, lo, hi)
    return np.where((hi > lo) & (val < best), val, best)


def _scan(lw: np.ndarray, want: int) -> tuple[dict[int, tuple], np.ndarray, np.ndarray]:
    """What the refinement needs from L on the grid rows lw (numpy; ``gridc`` computes the
    same in one compiled pass): {kind: (rows, j)} (``gridc``'s kinds), argmin |1 + L| and
    argmax |1/(1 + L) - 1/2| per row (0 for a row without a finite value)."""
    events: dict[int, tuple] = {}
    n = lw.shape[0]
    amin = amax = np.zeros(n, dtype=int)
    with np.errstate(all="ignore"):
        mag = np.abs(lw)
        if want & gridc.MAGNITUDE:
            log_mag = np.log(mag)
            events[0], events[1] = _crossings(log_mag), np.nonzero(log_mag == 0)
        if want & gridc.IMAGINARY:
            rel = lw.imag / mag
            events[2], events[3] = _crossings(rel), np.nonzero(rel == 0)
        if want & gridc.MODULUS:
            mod = np.abs(1 + lw)
            amin = np.argmin(np.where(np.isnan(mod), np.inf, mod), axis=1)
        if want & gridc.DISK:
            disk = np.abs(1 / (1 + lw) - 0.5)
            amax = np.argmax(np.where(np.isnan(disk), -np.inf, disk), axis=1)
    return events, amin, amax


def _grid_events(modal: _Modal, w: np.ndarray, lengths: np.ndarray, want: int
                 ) -> tuple[dict[int, tuple], np.ndarray, np.ndarray]:
    """``_scan`` of every row: by ``gridc``'s compiled pass where it compiles (rows without a
    modal form by numpy on their resolvent values), else by numpy on the whole grid."""
    native = gridc.load()
    if native is None:
        return _scan(modal.grid(w), want)
    raw, amin, amax = native(w, lengths, modal.dt, modal.lam, modal.res, modal.d, ~modal.ok,
                             want)
    events = {kind: (raw[raw[:, 2] == kind, 0].astype(np.intp),
                     raw[raw[:, 2] == kind, 1].astype(np.intp)) for kind in range(4)}
    amin, amax = np.maximum(amin, 0).astype(np.intp), np.maximum(amax, 0).astype(np.intp)
    if modal.bad.size:
        bad_events, bad_min, bad_max = _scan(modal.grid(w[modal.bad], modal.bad), want)
        amin[modal.bad], amax[modal.bad] = bad_min, bad_max
        for kind, (r, j) in bad_events.items():
            r_all = np.concatenate([events[kind][0], modal.bad[r]])
            j_all = np.concatenate([events[kind][1], j])
            order = np.lexsort((j_all, r_all))  # row then index, as np.nonzero gives them
            events[kind] = (r_all[order], j_all[order])
    return events, amin, amax


def siso_margins(stack: LoopStack, keys: frozenset[str] | None = None
                 ) -> dict[str, np.ndarray]:
    """Margins of n single loops: gain_margin_db, phase_margin_deg, delay_margin_s,
    modulus_margin, disk_margin (inf where a margin does not exist) and stable; ``keys``
    limits the work to those margins (the others stay inf)."""
    keys = frozenset(MARGIN_FIELDS) if keys is None else keys
    n = stack.n
    ok_stable, _ = stable(stack)
    modal = _Modal(stack)
    rows_all = np.arange(n)
    w, lengths = _grids(modal.lam, stack.dt, PER_DECADE)
    want = ((gridc.MAGNITUDE if keys & {"phase_margin_deg", "delay_margin_s"} else 0)
            | (gridc.IMAGINARY if "gain_margin_db" in keys else 0)
            | (gridc.MODULUS if "modulus_margin" in keys else 0)
            | (gridc.DISK if "disk_margin" in keys else 0))
    events, amin, amax = _grid_events(modal, w, lengths, want)
    out = {key: np.full(n, math.inf) for key in MARGIN_FIELDS}
    out["stable"] = ok_stable.astype(float)

    def log_mag(rows, om):
        return np.log(np.abs(modal.at(rows, om)))

    def imag_rel(rows, om):
        v = modal.at(rows, om)
        return v.imag / np.abs(v)

    with np.errstate(all="ignore"):
        if want & gridc.MAGNITUDE:
            _phase_and_delay(modal, events, w, n, out, log_mag)
            if not stack.is_discrete:  # |L(j inf)| >= 1: no delay is tolerated (``margins``)
                out["delay_margin_s"] = np.where(np.abs(modal.d) >= 1, 0.0,
                                                 out["delay_margin_s"])
        if want & gridc.IMAGINARY:
            _gain(modal, events, w, lengths, n, rows_all, stack, out, imag_rel)
        if want & gridc.MODULUS:
            mm = _refined_min(lambda rr, om: np.abs(1 + modal.at(rr, om)), amin, w, lengths,
                              rows_all)
            if not stack.is_discrete:
                mm = np.minimum(mm, np.abs(1 + modal.d.real))
            out["modulus_margin"] = mm
        if want & gridc.DISK:
            peak = _refined_min(lambda rr, om: -np.abs(1 / (1 + modal.at(rr, om)) - 0.5),
                                amax, w, lengths, rows_all)
            if not stack.is_discrete:
                peak = np.minimum(peak, -np.abs(1 / (1 + modal.d.real) - 0.5))
            out["disk_margin"] = np.where(peak < 0, 1 / -peak, math.inf)
    return out


def _phase_and_delay(modal, events, w, n, out, log_mag) -> None:
    """Gain crossovers |L| = 1: the phase margin nearest 0 and the smallest delay margin."""
    (r, j), (exact_r, exact_j) = events[0], events[1]
    wc = np.concatenate([_bisect(log_mag, r, w[r, j], w[r, j + 1]), w[exact_r, exact_j]])
    rc = np.concatenate([r, exact_r])
    pm = np.remainder(np.degrees(np.angle(modal.at(rc, wc))), 360.0) - 180.0
    delay = np.radians(np.remainder(pm, 360.0)) / wc
    pm_best = _pick(rc, np.abs(pm), pm, n)
    dm = np.full(n, math.inf)
    np.minimum.at(dm, rc, delay)
    out["phase_margin_deg"], out["delay_margin_s"] = pm_best, dm


def _gain(modal, events, w, lengths, n, rows_all, stack, out, imag_rel) -> None:
    """Phase crossovers (L real, negative, not at a pole): the gain margin nearest 0 dB."""
    (r, j), (exact_r, exact_j) = events[2], events[3]
    w180 = np.concatenate([_bisect(imag_rel, r, w[r, j], w[r, j + 1]),
                           w[exact_r, exact_j]])
    r180 = np.concatenate([r, exact_r])
    if stack.is_discrete:
        last = modal.at(rows_all, w[rows_all, lengths - 1])
        nyq = (np.abs(last.imag) <= 1e-12 * np.abs(last)) & (last.real < 0)
        w180 = np.concatenate([w180, np.full(int(nyq.sum()), math.pi / stack.dt)])
        r180 = np.concatenate([r180, np.flatnonzero(nyq)])
    resp = modal.at(r180, w180)
    keep = (resp.real < 0) & (np.abs(resp) < POLE_MAGNITUDE)
    gms = 1 / np.abs(resp[keep])
    r180 = r180[keep]
    gm = _pick(r180, np.abs(np.log(gms)), gms, n)
    out["gain_margin_db"] = np.where(gm > 0, 20 * np.log10(gm), -math.inf)


def mimo_disk_margins(stack: LoopStack) -> np.ndarray:
    """Multivariable balanced disk margin of n 2x2 loops (``margins.mimo_disk_margin``)."""
    n = stack.n
    lam, vec = np.linalg.eig(stack.a)
    w, lengths = _grids(lam, stack.dt, MIMO_PER_DECADE, mimo=True)
    ok = np.linalg.cond(vec) < 1e6  # else resolvent solves, as ``margins.evaluate``
    k_states = stack.a.shape[1]
    safe = np.where(ok[:, None, None], vec, np.eye(k_states)[None])
    left = stack.c @ safe                                      # (n, 2, k)
    right = np.linalg.solve(safe, stack.b.astype(complex))     # (n, k, 2)
    # residues: mode i's share of entry (p, q), (n, k, 4): L at a point is one product
    res = (left.transpose(0, 2, 1)[:, :, :, None] * right[:, :, None, :]).reshape(
        n, k_states, 4)
    dt = stack.dt

    def solved(lz, rows, z):  # samples without a modal form: resolvent solves
        bad = ~ok[rows]
        for lo in range(0, int(bad.sum()), 8192):
            sel = np.flatnonzero(bad)[lo:lo + 8192]
            r = rows[sel]
            mats = z[sel, None, None] * np.eye(k_states)[None] - stack.a[r]
            lz[sel] = stack.c[r] @ np.linalg.solve(mats, stack.b[r].astype(complex))
        return lz

    def mu_at(rows, om):
        """mu at (rows[i], om[i]) pairs (1-D)."""
        z = on_circle(om * dt) if dt > 0 else 1j * om
        with np.errstate(all="ignore"):
            inv = 1.0 / (z[:, None] - lam[rows])  # (m, k)
            lz = (inv[:, None, :] @ res[rows])[:, 0, :].reshape(-1, 2, 2)
            return _mu_of(solved(lz, rows, z) + stack.d[rows])

    def mu_grid(om, rows):
        """mu on the grid rows om (m, G) of the samples ``rows``: one batched product."""
        z = on_circle(om * dt) if dt > 0 else 1j * om
        with np.errstate(all="ignore"):
            inv = 1.0 / (z[:, :, None] - lam[rows, None, :])  # (m, G, k)
            lz = (inv @ res[rows]).reshape(-1, 2, 2)
            each = np.repeat(rows, om.shape[1])
            lz = solved(lz, each, z.ravel())
            return _mu_of(lz + stack.d[each]).reshape(om.shape)

    def argmax(rows):  # numpy's scan of the grid rows (``gridc`` compiles it); a NaN (an
        # open-loop pole on the grid) counts as 0, as ``margins.mimo_disk_margin`` counts it
        mus = np.nan_to_num(mu_grid(w[rows], rows), nan=0.0)
        return np.argmax(np.where(np.isfinite(w[rows]), mus, -np.inf), axis=1)

    rows_all = np.arange(n)
    native = gridc.load()
    if native is None:
        k = argmax(rows_all)
    else:
        k = native.mu_argmax(w, lengths, dt, lam, res, stack.d.reshape(n, 4), ~ok).astype(
            np.intp)
        bad = np.flatnonzero(~ok)
        if bad.size:
            k[bad] = argmax(bad)
    # the peak's value computed again at that point: the grid's batched product rounded it
    # differently (below 1e-13 relative on random loops), and only its place is needed
    with np.errstate(all="ignore"):
        best = mu_at(rows_all, w[rows_all, k])
    lo = w[rows_all, np.maximum(k - 1, 0)]
    hi = w[rows_all, np.minimum(k + 1, lengths - 1)]
    val, _ = _golden(lambda rr, om: -mu_at(rr, om), rows_all, lo, hi)
    best = np.where(hi > lo, np.maximum(best, -val), best)
    with np.errstate(divide="ignore"):
        return np.where(best > 0, 1 / best, math.inf)


def _mu_of(lz: np.ndarray) -> np.ndarray:
    """mu of S - I/2 for 2x2 loop responses lz (..., 2, 2), S = (I + L)^-1 in closed form."""
    a = 1 + lz[..., 0, 0]
    b = lz[..., 0, 1]
    c = lz[..., 1, 0]
    d = 1 + lz[..., 1, 1]
    det = a * d - b * c
    m = np.empty(lz.shape, complex)
    m[..., 0, 0] = d / det - 0.5
    m[..., 0, 1] = -b / det
    m[..., 1, 0] = -c / det
    m[..., 1, 1] = a / det - 0.5
    return mu2(m)
