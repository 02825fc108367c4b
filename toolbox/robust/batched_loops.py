"""The feedback loops of many sampled robots at once, as stacks of state-space matrices.

The same loops as ``toolbox.analysis.loops`` (same break points, same realisations, same
state order), built with stacked numpy linear algebra instead of one robot at a time: arrays
have a leading sample axis. Only the true robot varies between samples; the nominal values
(odometry scale, reference split), the PID gains and the timing are the design's.
``tests/test_robust_margins.py`` checks every matrix against ``design_loops`` per sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolbox.analysis.implemented import delay_realisation
from toolbox.analysis.loops import pid_discrete
from toolbox.controllers.pid import PIDGains


@dataclass(frozen=True)
class LoopStack:
    """x' = a x + b e (x+ for dt > 0), y = c x + d e for n samples: a (n, k, k), b (n, k, p),
    c (n, p, k), d (n, p, p); dt = 0 for continuous time."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    dt: float = 0.0

    @property
    def n(self) -> int:
        return self.a.shape[0]

    @property
    def is_discrete(self) -> bool:
        return self.dt > 0

    def close_channel(self, keep: int, close: int) -> LoopStack:
        """Single-loop views (``StateSpaceData.close_channel`` for every sample)."""
        bi, bj = self.b[:, :, [keep]], self.b[:, :, [close]]
        ci, cj = self.c[:, [keep], :], self.c[:, [close], :]
        dii, dij = self.d[:, keep, keep], self.d[:, keep, close]
        dji, djj = self.d[:, close, keep], self.d[:, close, close]
        k = 1.0 / (1.0 + djj)
        a = self.a - k[:, None, None] * bj @ cj
        b = bi - (k * dji)[:, None, None] * bj
        c = ci - (k * dij)[:, None, None] * cj
        d = (dii - k * dij * dji)[:, None, None]
        return LoopStack(a, b, c, d, self.dt)

    def transform(self, t: np.ndarray) -> LoopStack:
        """The loops in coordinates y' = T y (T constant): T L T^-1."""
        t_inv = np.linalg.inv(t)
        return LoopStack(self.a, self.b @ t_inv, t @ self.c, t @ self.d @ t_inv, self.dt)

    def closed_loop_a(self) -> np.ndarray:
        """State matrices under unity negative feedback e = -y, (n, k, k)."""
        p = self.c.shape[1]
        m = np.linalg.solve(np.eye(p)[None] + self.d, self.c)
        return self.a - self.b @ m


def _rk4_map(a: np.ndarray, b: np.ndarray, dt: float, substeps: int):
    """Stacked ``implemented.rk4_map``: RK4 of x' = a x + b u over dt, u held."""
    eye = np.eye(a.shape[-1])[None]
    h = dt / substeps
    m = h * a
    m2 = m @ m
    m3 = m2 @ m
    r = eye + m + m2 / 2 + m3 / 6 + m3 @ m / 24
    s = eye + m / 2 + m2 / 6 + m3 / 24
    ad = np.broadcast_to(eye, a.shape).copy()
    bd = np.zeros_like(b, dtype=float)
    for _ in range(substeps):
        ad, bd = r @ ad, r @ bd + s @ (h * b)
    return ad, bd


def _delayed(pa, pb, pc, steps: int):
    """Stacked ``implemented.delayed``: the plant behind ``steps`` periods of compute delay."""
    return (pa, pb, pc) if steps == 0 else delay_realisation(pa, pb, pc, steps)


def _series_discrete(pa, pb, pc, g: PIDGains, dt: float, delay_steps: int = 0) -> LoopStack:
    """L(z) = P(z) C(z) I, the same PID on each channel (``loops._series_discrete``), with
    ``delay_steps`` periods of compute delay between the PID and the plant."""
    pa, pb, pc = _delayed(pa, pb, np.asarray(pc), delay_steps)
    ac, bc, cc, dc = pid_discrete(g, dt)
    n, _, p = pb.shape
    eye = np.eye(p)
    ac, bc, cc, dc = (np.kron(eye, m) for m in (ac, bc, cc, dc))
    na, nc = pa.shape[1], ac.shape[0]
    a = np.zeros((n, na + nc, na + nc))
    a[:, :na, :na] = pa
    a[:, :na, na:] = pb @ cc
    a[:, na:, na:] = ac
    b = np.concatenate([pb @ dc, np.broadcast_to(bc, (n, *bc.shape))], axis=1)
    c = np.concatenate([pc, np.zeros((n, p, nc))], axis=2)
    return LoopStack(a, b, c, np.zeros((n, p, p)), dt)


def _series_continuous(ap, bp, cp, g: PIDGains) -> LoopStack:
    """L(s) = P(s) (kp + ki/s + kd s) I (``loops._series_continuous``)."""
    n, _, p = bp.shape
    eye = np.eye(p)
    b_e = g.kd * ap @ bp + g.kp * bp
    if g.ki != 0:
        k = ap.shape[1]
        a = np.zeros((n, k + p, k + p))
        a[:, :k, :k] = ap
        a[:, :k, k:] = bp
        b = np.concatenate([b_e, np.broadcast_to(g.ki * eye, (n, p, p))], axis=1)
        c = np.concatenate([cp, np.zeros((n, p, p))], axis=2)
    else:
        a, b, c = ap, b_e, cp
    return LoopStack(a, b, c, g.kd * cp @ bp)


def diffdrive_speed_stack(t: dict[str, np.ndarray]):
    """Stacked ``implemented.diffdrive_speed_matrices`` with the centre-of-mass coupling
    written generally (it reduces to the centred model at zero offset)."""
    m, iz = t["mass"], t["iz"]
    lat, lon = t["com_offset_y"], t["com_offset_x"]
    n = m.shape[0]
    den = iz + m * lon * lon
    f_row = np.stack([1 / t["traction_radius_left"], 1 / t["traction_radius_right"]], axis=1)
    t_row = t["torque_arm"][:, None] * np.stack([-1 / t["traction_radius_left"],
                                                 1 / t["traction_radius_right"]], axis=1)
    r1 = np.stack([-t["lin_friction"], np.zeros(n)], axis=1)
    r2 = np.stack([np.zeros(n), -t["ang_friction"]], axis=1)
    w_a = (r2 + lat[:, None] * r1) / den[:, None]
    w_b = (t_row + lat[:, None] * f_row) / den[:, None]
    a = np.stack([r1 / m[:, None] + lat[:, None] * w_a, w_a], axis=1)
    b = np.stack([f_row / m[:, None] + lat[:, None] * w_b, w_b], axis=1)
    half = t["encoder_wheelbase"] / 2
    cphi = np.zeros((n, 2, 2))
    cphi[:, 0, 0] = 1 / t["encoder_radius_left"]
    cphi[:, 0, 1] = -half / t["encoder_radius_left"]
    cphi[:, 1, 0] = 1 / t["encoder_radius_right"]
    cphi[:, 1, 1] = half / t["encoder_radius_right"]
    return a, b, cphi


def diffdrive_loop_stacks(t: dict[str, np.ndarray], nominal, g: PIDGains, dt: float,
                          integrator: str, substeps: int, encoder: str, delay_steps: int = 0
                          ) -> dict[str, tuple[LoopStack, LoopStack]]:
    """(continuous, implemented) stacks of every differential-drive loop by name;
    ``delay_steps``: the compute delay of the implemented loops [control periods]."""
    a, b, cphi = diffdrive_speed_stack(t)
    n = a.shape[0]
    scale = np.diag([nominal.encoder_radius_left, nominal.encoder_radius_right])
    cont = _series_continuous(a, b, scale[None] @ cphi, g)
    if integrator == "seed":
        ad, bd = np.eye(2)[None] + dt * a, dt * b
    else:
        aug_a = np.zeros((n, 4, 4))
        aug_a[:, :2, :2] = a
        aug_a[:, 2:, :2] = cphi
        aug_b = np.concatenate([b, np.zeros((n, 2, 2))], axis=1)
        full_a, full_b = _rk4_map(aug_a, aug_b, dt, substeps)
        ad, bd = full_a[:, :2, :2], full_b[:, :2]
    if integrator == "seed" or encoder == "seed":
        e, f = dt * cphi @ ad, dt * cphi @ bd
    else:
        e, f = full_a[:, 2:, :2], full_b[:, 2:]
    sc = scale / dt
    big_a = np.zeros((n, 4, 4))
    big_a[:, :2, :2] = ad
    big_a[:, 2:, :2] = sc[None] @ e
    big_b = np.concatenate([bd, sc[None] @ f], axis=1)
    big_c = np.broadcast_to(np.hstack([np.zeros((2, 2)), np.eye(2)]), (n, 2, 4))
    disc = _series_discrete(big_a, big_b, big_c, g, dt, delay_steps)
    half = nominal.encoder_wheelbase / 2
    to_body = np.array([[0.5, 0.5], [-0.5 / half, 0.5 / half]])
    cont_b, disc_b = cont.transform(to_body), disc.transform(to_body)
    return {
        "wheels": (cont, disc),
        "wheel_left": (cont.close_channel(0, 1), disc.close_channel(0, 1)),
        "wheel_right": (cont.close_channel(1, 0), disc.close_channel(1, 0)),
        "v": (cont_b.close_channel(0, 1), disc_b.close_channel(0, 1)),
        "omega": (cont_b.close_channel(1, 0), disc_b.close_channel(1, 0)),
    }


def ackermann_loop_stacks(t: dict[str, np.ndarray], g: PIDGains, dt: float, integrator: str,
                          substeps: int, delay_steps: int = 0
                          ) -> dict[str, tuple[LoopStack, LoopStack]]:
    """(continuous, implemented) stacks of the Ackermann speed loop; ``delay_steps``: the
    compute delay of the implemented loop [control periods]."""
    a = (-t["lin_friction"] / t["mass"])[:, None, None]
    b = (1 / (t["mass"] * t["traction_radius"]))[:, None, None]
    n = a.shape[0]
    one = np.ones((n, 1, 1))
    cont = _series_continuous(a, b, one, g)
    if integrator == "seed":
        ad, bd = 1 + dt * a, dt * b
    else:
        ad, bd = _rk4_map(a, b, dt, substeps)
    return {"speed": (cont, _series_discrete(ad, bd, one, g, dt, delay_steps))}
