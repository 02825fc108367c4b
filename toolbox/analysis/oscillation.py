"""An oscillation detector for a command or a rate signal (steering, yaw rate, omega command).

``oscillation(t, u, span)`` finds the turning points of ``u`` (sign changes of its derivative)
with a hysteresis: a running extreme becomes a turning point only once the signal has moved
back from it by more than ``hysteresis`` (a fraction of ``span``, the signal's range, twice its
limit), so quantisation noise and dither below that band never count. Between two consecutive
turning points lies one *swing* (its amplitude: their difference). A monotone move from the
start to a single overshoot and back to rest has one turning point and no swing: an overshoot
is not an oscillation. Figures (SI units of the signal; % of ``span``):

- ``reversals``: the turning points; ``swings``: the amplitudes of the swings between them;
- ``max_swing_pct``: the largest swing in % of ``span`` (a lock-to-lock swing of a steering
  command is 100 %; ``LOCK_TO_LOCK_PCT`` (80 %) and above counts as lock to lock);
- ``rate_per_s``: the largest number of swings of at least ``min_swing`` (a fraction of
  ``span``) that end inside any window of ``window`` seconds, divided by the window (by the
  run's duration when the run is shorter), not only reversals within two samples as the
  chatter figure of ``run_metrics`` counts.

Closed forms the tests use: A sin(2 pi f t) (hysteresis h < 2A) has a turning point at each
extreme, confirmed arccos(1 - h/A) / (2 pi f) after it, every swing is 2A, and a window of W s
(W f not a multiple of 1/2) holds ceil(2 f W) swing ends; A exp(-s t) cos(w t) has extremes
at w t_k = k pi - atan(s/w), |x_k| = A exp(-s t_k) w / sqrt(s^2 + w^2), and turning point k
counts while |x_k| + |x_{k+1}| > h.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

HYSTERESIS = 0.05        # fraction of the range: moves smaller than this are noise
MIN_SWING = 0.10         # fraction of the range: smaller swings do not count in the rate
WINDOW_S = 2.0           # s: the sliding window of the rate
OSCILLATION_LIMIT = 1.0  # swings per second above which a run is flagged as oscillating
LOCK_TO_LOCK_PCT = 80.0  # % of the range: a swing at least this large is lock to lock


@dataclass(frozen=True)
class Oscillation:
    """The turning points and swings of one signal (module docstring)."""

    turning_times: tuple[float, ...]   # s
    turning_values: tuple[float, ...]  # unit of the signal
    span: float                        # the signal's range [unit of the signal]
    rate_per_s: float                  # counted swings per second, worst window [1/s]
    window_s: float                    # the window the rate was taken over [s]
    min_swing: float                   # counted swings are at least this [unit of the signal]

    @property
    def reversals(self) -> int:
        return len(self.turning_times)

    @property
    def swings(self) -> np.ndarray:
        return np.abs(np.diff(np.asarray(self.turning_values, dtype=float)))

    @property
    def max_swing_pct(self) -> float:
        s = self.swings
        return 100.0 * float(s.max()) / self.span if s.size and self.span > 0 else 0.0

    @property
    def lock_to_lock(self) -> int:
        """Swings of at least ``LOCK_TO_LOCK_PCT`` of the range."""
        return int(np.sum(100.0 * self.swings >= LOCK_TO_LOCK_PCT * self.span))

    def describe(self, name: str, unit: str) -> str:
        return (f"{name}: {self.rate_per_s:.3g} swings/s (worst {self.window_s:g} s window), "
                f"{self.reversals} reversals, largest swing {self.max_swing_pct:.3g} % of its "
                f"range {self.span:.4g} {unit}, {self.lock_to_lock} lock to lock")

    def to_json(self) -> dict:
        return {"rate_per_s": self.rate_per_s, "window_s": self.window_s,
                "reversals": self.reversals, "swings": len(self.swings),
                "max_swing_pct": self.max_swing_pct, "lock_to_lock": self.lock_to_lock,
                "span": self.span}


def turning_points(u: np.ndarray, band: float) -> list[int]:
    """Indices of the turning points of ``u`` with hysteresis ``band`` (>= 0, unit of u): the
    running extreme of the current direction, once ``u`` has come back from it by more than
    ``band``. The start is no turning point; the direction is set by the first move > band."""
    u = np.asarray(u, dtype=float)
    out: list[int] = []
    if u.size == 0:
        return out
    direction = 0
    hi = lo = 0  # indices of the running max / min (before a direction is known)
    ext = 0      # index of the running extreme in the current direction
    for i in range(1, u.size):
        x = u[i]
        if direction == 0:
            if x > u[hi]:
                hi = i
            if x < u[lo]:
                lo = i
            if u[hi] - u[lo] > band:  # the first move decides: towards the newer extreme
                direction = 1 if hi > lo else -1
                ext = hi if direction > 0 else lo
            continue
        if direction * (x - u[ext]) > 0:
            ext = i
        elif direction * (u[ext] - x) > band:
            out.append(ext)
            direction = -direction
            ext = i
    return out


def oscillation(t: np.ndarray, u: np.ndarray, span: float, *, hysteresis: float = HYSTERESIS,
                min_swing: float = MIN_SWING, window: float = WINDOW_S) -> Oscillation:
    """The oscillation figures of the signal ``u`` sampled at ``t`` [s] with range ``span``
    (> 0, twice the limit of a symmetric signal); ``hysteresis``, ``min_swing``: fractions of
    ``span``; ``window`` [s]. Non-finite samples are dropped."""
    if not (span > 0 and math.isfinite(span)):
        raise ValueError(f"span must be finite and > 0, got {span!r}")
    if not window > 0:
        raise ValueError(f"window must be > 0, got {window!r}")
    t = np.asarray(t, dtype=float)
    u = np.asarray(u, dtype=float)
    keep = np.isfinite(u) & np.isfinite(t)
    t, u = t[keep], u[keep]
    idx = turning_points(u, hysteresis * span)
    tt, uu = t[idx], u[idx]
    duration = float(t[-1] - t[0]) if t.size > 1 else 0.0
    win = min(window, duration) if duration > 0 else window
    ends = tt[1:][np.abs(np.diff(uu)) >= min_swing * span]  # each swing ends at a turning point
    # the most swing ends in any window (t_j - win, t_j]: a window ending at a swing's end
    most = 0
    for j, te in enumerate(ends):
        most = max(most, j + 1 - int(np.searchsorted(ends, te - win, side="right")))
    return Oscillation(tuple(float(x) for x in tt), tuple(float(x) for x in uu), float(span),
                       most / win, float(win), min_swing * span)
