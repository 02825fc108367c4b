"""Self-checks of the 2x2 wheel loop's margins against closed-loop poles: the multivariable
disk margin (independent gains inside the disk keep it stable; a denser sweep finds no smaller
margin) and the common margins (both wheels scaled, rotated or delayed together: just inside
stable, just beyond unstable)."""

from __future__ import annotations

import math

import numpy as np

from toolbox.analysis.freqresp import FrequencyResponse
from toolbox.analysis.loops import StateSpaceData
from toolbox.analysis.margins import (
    frequency_grid,
    half_sensitivity,
    is_stable,
    mimo_disk_margin,
    with_delay,
)
from toolbox.analysis.perturbed import CommonMargins, closed_loop_unstable, rotated_pole_gap
from toolbox.analysis.selfcheck import (
    MAX_DELAY_SAMPLES,
    CheckItem,
    SelfCheck,
    disk_probe_gains,
    gain_bracket,
    pade_order_for,
    phase_beyond,
    rounding_near_one,
    shown,
)
from toolbox.analysis.stability import unstable_of


def common_check(ss: StateSpaceData, cm: CommonMargins) -> list[CheckItem]:
    """The common margins against closed-loop poles of the 2x2 loop with both wheels scaled,
    rotated or delayed together: just inside stable, just beyond unstable."""
    if closed_loop_unstable(ss):
        return []

    def word(n: int) -> str:
        return "stable" if n == 0 else "unstable"

    items = []
    if math.isfinite(cm.gain_margin):
        near, far = gain_bracket(cm.gain_margin)
        inside, beyond = closed_loop_unstable(ss, near), closed_loop_unstable(ss, far)
        items.append(CheckItem("common gain margin (poles)", inside == 0 and beyond > 0,
                               f"both wheels x{near:.6g}: {word(inside)}, x{far:.6g}: "
                               f"{word(beyond)}"))
    else:
        bad = [g for g in np.geomspace(1e-3, 1e3, 13) if closed_loop_unstable(ss, g)]
        items.append(CheckItem("common gain margin (poles)", not bad,
                               "no common gain crossing; both wheels x1e-3 to x1e3 "
                               + ("stable" if not bad else f"UNSTABLE at x{bad[0]:.3g}")))
    if math.isfinite(cm.phase_margin_deg) and cm.phase_margin_deg > 0:
        pm = math.radians(cm.phase_margin_deg)
        lo = closed_loop_unstable(ss, complex(math.cos(0.99 * pm), -math.sin(0.99 * pm)))
        far = phase_beyond(pm)
        hi = closed_loop_unstable(ss, complex(math.cos(far), -math.sin(far)))
        items.append(CheckItem("common phase margin (poles)", lo == 0 and hi > 0,
                               f"both wheels lagged {0.99 * cm.phase_margin_deg:.6g} deg: "
                               f"{word(lo)}, {math.degrees(far):.6g} deg: {word(hi)}"))
    if math.isfinite(cm.delay_margin_s) and cm.delay_margin_s > 0:
        lo_s, hi_s = 0.99 * cm.delay_margin_s, 1.01 * cm.delay_margin_s
        if ss.is_discrete:
            n_lo, n_hi = math.floor(lo_s / ss.dt), math.ceil(hi_s / ss.dt)
            s_lo = s_hi = True
            if n_hi <= MAX_DELAY_SAMPLES:
                s_lo = is_stable(with_delay(ss, n_lo * ss.dt).closed_loop_a(), True)
                s_hi = is_stable(with_delay(ss, n_hi * ss.dt).closed_loop_a(), True)
            if n_hi <= MAX_DELAY_SAMPLES and not (s_lo and s_hi):
                items.append(CheckItem("common delay margin (poles)", s_lo and not s_hi,
                                       f"both wheels delayed {n_lo} samples: "
                                       f"{'stable' if s_lo else 'unstable'}, {n_hi}: "
                                       f"{'stable' if s_hi else 'unstable'}"))
            elif cm.delay_crossing is not None:
                # z^-n too large, or unstable only between whole samples: the rotated loop
                phase, omega = cm.delay_crossing
                gap = rotated_pole_gap(ss, phase, omega)
                items.append(CheckItem("common delay margin (poles)",
                                       gap <= 1e-5 + rounding_near_one(ss, abs(omega)),
                                       f"{n_hi} samples exceed {MAX_DELAY_SAMPLES}; both wheels "
                                       f"rotated by {math.degrees(phase):.6g} deg: a pole "
                                       f"{gap:.2g} (relative) from {omega:.6g} rad/s"))
        else:
            order = pade_order_for(cm.delay_frequency_rad_s * hi_s)
            s_lo = is_stable(with_delay(ss, lo_s, order).closed_loop_a(), False)
            s_hi = is_stable(with_delay(ss, hi_s, order).closed_loop_a(), False)
            items.append(CheckItem("common delay margin (poles)", s_lo and not s_hi,
                                   f"both wheels delayed {lo_s:.6g} s: "
                                   f"{'stable' if s_lo else 'unstable'}, {hi_s:.6g} s: "
                                   f"{'stable' if s_hi else 'unstable'} (Pade order {order})"))
    return items


def mimo_check(ss: StateSpaceData, alpha: float, dense: np.ndarray | None = None
                ) -> SelfCheck:
    """Gains inside the multivariable disk, independently per loop, must keep it stable;
    ``dense``: a grid ten times denser than the margin's (default ``frequency_grid(ss,
    1000)``)."""
    items = []
    bad = unstable_of(ss.closed_loop_a(), ss.is_discrete)
    if bad.size:  # not a self-check failure: the stability requirement reports it
        return SelfCheck((CheckItem("closed loop", True, "unstable (poles " + ", ".join(
            f"{p:.6g}" for p in bad) + "): margins not self-checked"),))
    if math.isfinite(alpha) and alpha < 2:
        g_lo, g_hi = disk_probe_gains(alpha)  # the one-loop check's gains, per loop
        corners = [(f1, f2) for f1 in (g_lo, g_hi) for f2 in (g_lo, g_hi)]
        ok = True
        for f1, f2 in corners:
            f = np.diag([f1, f2])
            a = ss.a - ss.b @ f @ np.linalg.solve(np.eye(2) + ss.d @ f, ss.c)
            ok = ok and is_stable(a, ss.is_discrete)
        items.append(CheckItem("multivariable disk margin (poles)", ok,
                               f"independent loop gains in [{g_lo:.6g}, "
                               f"{g_hi:.6g}]: {'stable' if ok else 'UNSTABLE'}"))
    # sweep: a denser grid cannot find a larger mu (smaller margin) than the refined peak,
    # beyond the rounding both evaluations carry (``sweep_rtol``)
    grid = frequency_grid(ss, per_decade=1000) if dense is None else dense
    swept, w_swept = mimo_disk_margin(ss, grid)
    rtol = sweep_rtol(ss, w_swept)
    ok = alpha <= swept * (1 + rtol) and swept - alpha <= 1e-3 * swept
    items.append(CheckItem("multivariable disk margin (sweep)", ok,
                           f"analytic {shown(alpha, swept)}, dense sweep {shown(swept, alpha)} "
                           f"(tolerance {rtol:.2g} relative)", rtol))
    return SelfCheck(tuple(items))


def sweep_rtol(ss: StateSpaceData, omega: float) -> float:
    """Relative difference two evaluations of the 2x2 disk margin (the refined peak, a denser
    sweep) may show by rounding alone: twice the rounding of one value of S - I/2 by its
    realisation's eigenvector conditioning (``FrequencyResponse.rounding``, 16 n eps cond(V)),
    plus a discrete loop's rounding near z = 1 at the peak (``rounding_near_one``). The issue's
    Kobuki loop read 2.6e-9 apart with a fixed 1e-9: the closed form of mu cancelled there."""
    s_half = half_sensitivity(ss)
    if s_half is None:
        return 0.0
    near_one = rounding_near_one(ss, omega) if math.isfinite(omega) else 0.0
    return 2 * (FrequencyResponse(s_half).rounding + near_one)
