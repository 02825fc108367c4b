"""The outer (position) loop linearised: local poles of the polar law about its reference.

The polar law (``controllers/polar.py``) commands v = k_rho rho (signed, saturated at v_max)
and, from the bearing error alpha = atan2(dy, dx) - theta, either omega = k_alpha alpha
(differential drive) or the steering angle delta = k_alpha alpha (Ackermann, omega = v tan(delta)
/ L). Two references have a linearisation, both forward, below every saturation:

**A fixed target** (``point``; each corner of a ``path`` while it is the target). In Siegwart's
polar coordinates (rho, alpha, beta = -theta - alpha; Siegwart, Nourbakhsh, Scaramuzza,
"Introduction to Autonomous Mobile Robots", sec. 3.6) with omega = k_alpha alpha + k_beta beta:

    rho' = -k_rho rho cos(alpha),  alpha' = k_rho sin(alpha) - omega,  beta' = -k_rho sin(alpha)

linearised: poles -k_rho and the roots of s^2 + (k_alpha - k_rho) s - k_beta k_rho, stable iff
k_rho > 0, k_beta < 0, k_alpha - k_rho > 0. This project's law has no k_beta (k_beta = 0): the
poles are -k_rho, -(k_alpha - k_rho) and 0, the last one the final heading, which the law does
not regulate (neutral, not unstable). The car turns at v tan(delta) / L = k_rho rho tan(k_alpha
alpha) / L, which vanishes with rho: alpha' = k_rho (1 - k_alpha rho / L) alpha, a pole that is
positive within rho < L / k_alpha of the target and tends to +k_rho there. The car's polar
law is not asymptotically stable at its target for any gains: the lateral offset d = rho alpha
obeys d' = -(k_rho k_alpha rho / L) d, whose rate vanishes with rho, so d freezes at d0
exp(-k_alpha rho0 / L) while the bearing error d / rho grows; once it leaves the linear range
the steering runs to its stop and swings back (lock to lock), or the car circles the target.

**A reference point moving on a straight line** at v_r (``line``, ``path`` while it cruises;
not across a corner switch or during the trapezoid's ramps, where the reference is not steady).
The robot trails at rho* = v_r / k_rho; along track the lag obeys s' = -k_rho s; across track
(lateral offset e, heading error psi) the characteristic polynomial is

    differential drive:  s^2 + k_alpha s + k_alpha k_rho
    Ackermann:           s^2 + (v_r k_alpha / L) s + v_r k_alpha k_rho / L

(e' = v_r psi, psi' = omega with alpha = -psi - e / rho*): oscillatory when k_alpha < 4 k_rho,
respectively v_r k_alpha < 4 k_rho L.

**The heading loop on its way, as sampled** (``point`` and ``path``, far from the target:
rho >> L / k_alpha). The simulator holds each command over its step dt and, with
``control.compute_delay``, applies it d steps late, so the bearing error obeys
alpha_{k+1} = alpha_k - g alpha_{k-d} with the loop gain per step g = dt v k_alpha / L (car, at
the polar's top speed v_max, the steering a direct command) or g = dt k_alpha (differential
drive, the omega loop taken as ideal): poles the roots of z^d (z - 1) + g. Without delay the
pole 1 - g is oscillatory beyond g = 1 (a sign change at every step) and unstable beyond
g = 2, where the steering swings lock to lock at the loop's rate; with one period's delay the
pair is complex beyond g = 1/4 and unstable beyond g = 1. The continuous forms above do not
see this: it is the mechanism of the Donkey Car's lock-to-lock steering at 20 Hz.

Verdicts (``OuterLoop.findings``): unstable (a pole with Re > 0), oscillatory (a complex pair
damped below ``DAMPING_MIN``), or too fast for its inner loop: an outer pole faster than
``1 / SEPARATION`` of the crossover of the inner speed loop it commands (the ``speed`` loop;
``v`` for rho and ``omega`` for the bearing on the differential drive), the usual cascade rule
(the inner loop must look like a unit gain at the outer loop's frequencies).
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from toolbox.sim.references import LineReference, PathReference, PointReference

if TYPE_CHECKING:
    from toolbox.analysis.loop_analysis import LoopAnalysis
    from toolbox.design.schema import Design

DAMPING_MIN = 0.5   # a complex pair damped below this is called oscillatory
SEPARATION = 3.0    # inner crossover / outer pole below which the cascade is too tight
NEUTRAL = 1e-12     # |pole| [1/s] below which a pole is the neutral final-heading mode


def point_poles(k_rho: float, k_alpha: float, k_beta: float = 0.0) -> tuple[complex, ...]:
    """Local poles [1/s] of the unicycle's polar law at a fixed target (Siegwart's form,
    module docstring): -k_rho and the roots of s^2 + (k_alpha - k_rho) s - k_beta k_rho."""
    b, c = k_alpha - k_rho, -k_beta * k_rho
    root = cmath.sqrt(b * b - 4 * c)
    return (complex(-k_rho), (-b + root) / 2, (-b - root) / 2)


def car_point_poles(k_rho: float, k_alpha: float, wheelbase: float, rho: float
                    ) -> tuple[complex, ...]:
    """Local poles [1/s] of the car's polar law at distance ``rho`` [m] from a fixed target,
    the distance frozen (module docstring): -k_rho, k_rho (1 - k_alpha rho / L), 0."""
    return (complex(-k_rho), complex(k_rho * (1 - k_alpha * rho / wheelbase)), 0j)


def tracking_poles(kind: str, k_rho: float, k_alpha: float, v_ref: float,
                   wheelbase: float | None = None) -> tuple[complex, ...]:
    """Local poles [1/s] of the polar law trailing a point that moves straight at ``v_ref``
    [m/s]: -k_rho (along track) and the roots of the lateral polynomial (module docstring)."""
    if kind == "diffdrive":
        b, c = k_alpha, k_alpha * k_rho
    else:
        b, c = v_ref * k_alpha / wheelbase, v_ref * k_alpha * k_rho / wheelbase
    root = cmath.sqrt(b * b - 4 * c)
    return (complex(-k_rho), (-b + root) / 2, (-b - root) / 2)


def sampled_heading_poles(gain: float, delay_steps: int = 0) -> tuple[complex, ...]:
    """Poles (z) of alpha_{k+1} = alpha_k - g alpha_{k-d}: the roots of z^d (z - 1) + g
    (module docstring); ``gain`` g = dt v k_alpha / L (car) or dt k_alpha."""
    coeffs = np.zeros(delay_steps + 2)
    coeffs[0], coeffs[1], coeffs[-1] = 1.0, -1.0, gain
    if delay_steps == 0:
        coeffs = np.array([1.0, gain - 1.0])
    return tuple(complex(z) for z in np.roots(coeffs))


def heading_gain(design: Design) -> float:
    """The sampled heading loop's gain per step g (module docstring)."""
    polar, dt = design.polar, design.simulation.dt
    if design.kind == "ackermann":
        return dt * polar.v_max * polar.kp_ang / design.robot.nominal.wheelbase
    return dt * polar.kp_ang


def damping(p: complex) -> float:
    """Damping ratio of a continuous pole (-Re / |p|; 1 for p = 0)."""
    return 1.0 if abs(p) < NEUTRAL else -p.real / abs(p)


@dataclass(frozen=True)
class OuterMode:
    """The linearisation about one reference: its poles [1/s] and what they mean."""

    reference: str                   # "target" or "moving point at v_r"
    poles: tuple[complex, ...]       # s [1/s], or z where ``dt`` is set
    inner_crossover_rad_s: tuple[float, ...]  # per pole: the inner loop it commands [rad/s]
    note: str = ""
    dt: float = 0.0                  # > 0: the poles are z of a loop sampled at dt [s]

    @property
    def s_poles(self) -> tuple[complex, ...]:
        """The poles as s [1/s] (ln(z) / dt for a sampled mode; z = 0 left out)."""
        if self.dt <= 0:
            return self.poles
        return tuple(cmath.log(z) / self.dt for z in self.poles if abs(z) > 0)

    @property
    def unstable(self) -> bool:
        if self.dt > 0:
            return any(abs(z) > 1 + NEUTRAL for z in self.poles)
        return any(p.real > NEUTRAL for p in self.poles)

    @property
    def oscillatory(self) -> bool:
        return any(abs(p.imag) > NEUTRAL and damping(p) < DAMPING_MIN for p in self.s_poles)

    @property
    def too_fast(self) -> list[tuple[complex, float]]:
        """(pole, inner crossover) where the pole is faster than crossover / SEPARATION."""
        return [(p, w) for p, w in zip(self.poles, self.inner_crossover_rad_s, strict=True)
                if math.isfinite(w) and abs(p) * SEPARATION > w and self.dt <= 0]

    def to_json(self) -> dict:
        return {"reference": self.reference,
                "poles": [[p.real, p.imag] for p in self.poles],
                "plane": "z" if self.dt > 0 else "s",
                "damping": [damping(p) for p in self.s_poles],
                "inner_crossover_rad_s": [w if math.isfinite(w) else None
                                          for w in self.inner_crossover_rad_s],
                "unstable": self.unstable, "oscillatory": self.oscillatory,
                "too_fast": bool(self.too_fast), "note": self.note}


@dataclass(frozen=True)
class OuterLoop:
    """The polar loop's local analysis for one design (module docstring)."""

    modes: tuple[OuterMode, ...] = ()
    undefined: str = ""  # why a reference has no linearisation (empty: every one has)
    findings: tuple[str, ...] = field(default=())

    def to_json(self) -> dict:
        return {"modes": [m.to_json() for m in self.modes], "undefined": self.undefined,
                "findings": list(self.findings)}


def _poles_text(poles: tuple[complex, ...]) -> str:
    return ", ".join(f"{p.real:.4g}" if abs(p.imag) <= NEUTRAL else
                     f"{p.real:.4g}{p.imag:+.4g}j" for p in poles)


def _crossover(analyses: dict[str, LoopAnalysis] | None, name: str) -> float:
    if analyses is None or name not in analyses:
        return math.nan
    w = analyses[name].continuous.gain_crossover_rad_s
    return float(w) if w is not None and math.isfinite(w) else math.nan


def analyse_outer_loop(design: Design, analyses: dict[str, LoopAnalysis] | None = None
                       ) -> OuterLoop | None:
    """The polar loop of ``design`` linearised about its reference (module docstring); None
    for a design without one (a speed scenario, or no ``[control.polar]``). ``analyses``: the
    design's inner loops (``analyse_loops``), for the cascade rule."""
    polar, ref = design.polar, design.reference
    if polar is None or not isinstance(ref, (PointReference, LineReference, PathReference)):
        return None
    kr, ka = polar.kp_lin, polar.kp_ang
    car = design.kind == "ackermann"
    wheelbase = design.robot.nominal.wheelbase if car else None
    w_rho = _crossover(analyses, "speed" if car else "v")
    # the car's bearing acts through the steering, which no speed loop closes
    w_alpha = math.nan if car else _crossover(analyses, "omega")
    modes: list[OuterMode] = []
    if car:
        radius = wheelbase / ka if ka > 0 else math.inf
        modes.append(OuterMode(
            "target", car_point_poles(kr, ka, wheelbase, 0.0), (w_rho, math.nan, math.nan),
            f"the bearing pole k_rho (1 - k_alpha rho / L) is positive within L / k_alpha = "
            f"{radius:.4g} m of the target: the lateral offset there is no longer corrected "
            "and the bearing error grows; the last pole is the final heading (neutral)"))
    else:
        modes.append(OuterMode("target", point_poles(kr, ka), (w_rho, w_alpha, w_alpha),
                               "the zero pole is the final heading, which the polar law does "
                               "not regulate (neutral)"))
    if isinstance(ref, (PointReference, PathReference)):
        g, d = heading_gain(design), design.delay_steps
        note = (f"loop gain per step g = {g:.4g}" + (f" at v_max {polar.v_max:g} m/s" if car
                                                       else "") + f", delay {d} step(s)")
        if d <= 1:  # the closed-form thresholds (module docstring)
            note += (f": oscillatory beyond {1.0 if d == 0 else 0.25:g}, unstable beyond "
                     f"{2.0 if d == 0 else 1.0:g}")
        modes.append(OuterMode("way to the target (sampled)", sampled_heading_poles(g, d),
                               (math.nan,) * (d + 1), note, dt=design.simulation.dt))
    undefined = ""
    if isinstance(ref, (LineReference, PathReference)):
        v_r = ref.profile.v_max
        if v_r > polar.v_max:
            undefined = (f"the reference cruises at {v_r:g} m/s, above the polar's v_max "
                         f"{polar.v_max:g} m/s: the law saturates, no linearisation about it")
        else:
            modes.append(OuterMode(
                f"moving point at {v_r:g} m/s", tracking_poles(design.kind, kr, ka, v_r,
                                                                 wheelbase),
                (w_rho, w_alpha, w_alpha), f"trailing {v_r / kr:.4g} m behind it on a "
                "straight segment (not defined across a corner switch or on the ramps)"))
    findings = []
    for m in modes:
        unit = "(z)" if m.dt > 0 else "1/s"
        if m.unstable:
            findings.append(f"the outer loop about its {m.reference} is locally unstable "
                            f"(poles {_poles_text(m.poles)} {unit}; {m.note})")
        elif m.oscillatory:
            zeta = min(damping(p) for p in m.s_poles)
            findings.append(f"the outer loop about its {m.reference} is locally oscillatory "
                            f"(poles {_poles_text(m.poles)} {unit}, damping {zeta:.3g} < "
                            f"{DAMPING_MIN:g}; {m.note})")
        for p, w in m.too_fast:
            findings.append(f"the outer loop about its {m.reference} is too fast for its "
                            f"inner loop: pole {_poles_text((p,))} 1/s against the inner "
                            f"crossover {w:.4g} rad/s (wanted |pole| <= crossover / "
                            f"{SEPARATION:g})")
    return OuterLoop(tuple(modes), undefined, tuple(findings))


def polar_state_to_pose(rho: float, alpha: float, beta: float,
                        target: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """The pose (x, y, theta) with polar coordinates (rho, alpha, beta) about ``target``
    (theta = -alpha - beta; the target seen at bearing -beta)."""
    theta = -alpha - beta
    return np.array([target[0] - rho * math.cos(-beta), target[1] - rho * math.sin(-beta),
                     theta])


def pose_to_polar_state(pose: np.ndarray, target: tuple[float, float] = (0.0, 0.0)
                        ) -> np.ndarray:
    """(rho, alpha, beta) of ``pose`` about ``target`` (alpha, beta wrapped to [-pi, pi])."""
    dx, dy = target[0] - pose[0], target[1] - pose[1]
    rho = math.hypot(dx, dy)
    alpha = _wrap(math.atan2(dy, dx) - pose[2])
    beta = _wrap(-pose[2] - alpha)
    return np.array([rho, alpha, beta])


def _wrap(a: float) -> float:
    """a wrapped to [-pi, pi]; exact for |a| <= pi (no rounding from adding pi)."""
    return math.remainder(a, 2 * math.pi)
