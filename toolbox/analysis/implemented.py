"""The speed plants as the simulator really runs them: exact discrete maps of one control step.

The speed dynamics of both robots are linear and do not depend on the pose, so one control
period of the simulator is an exact linear map of the speed state, with the command held:
- seed Euler: x+ = (I + dt A) x + dt B u (the seed's update order; the encoder angles advance
  with the NEW speeds, phi+ = phi + dt Cphi x+);
- RK4 with h = dt / substeps on the linear system: x+ = R(hA) x + S(hA) h B u with the degree-4
  Taylor polynomials R(M) = I + M + M^2/2 + M^3/6 + M^4/24, S(M) = I + M/2 + M^2/6 + M^3/24,
  composed ``substeps`` times (classical RK4 on a linear ODE is exactly this map).
The measurement the controller uses at step k (closedloop.py, "measure"):
- diff drive, encoder ``counter``/``ideal``: (phi_k - phi_{k-1}) r_nominal / dt, the angle
  increment of the past step (quantisation of ``counter`` is left out: it is not linear);
- diff drive, encoder ``seed``: the wheel speed at the end of step k-1 times r_nominal / r_true
  (the seed's per-step increment computed from the new speed, its truncation left out);
- Ackermann: the true v at the end of step k-1.
An increment is a linear function of the state and command at the start of the step, so the
plant is written with the measurement as an extra state w_{k+1} = (E x_k + F u_k) r / dt: no
integrating angle state, hence no pole/zero pair at z = 1 to cancel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolbox.model.params import AckermannParams, DiffDriveParams


@dataclass(frozen=True)
class DiscretePlant:
    """x+ = a x + b u, y = c x (y: the measurements the controller sees), period dt [s]."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    dt: float
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]


def rk4_map(a: np.ndarray, b: np.ndarray, dt: float, substeps: int) -> tuple[np.ndarray,
                                                                             np.ndarray]:
    """(Ad, Bd) of classical RK4 in ``substeps`` steps over dt on x' = a x + b u, u held."""
    n = a.shape[0]
    eye = np.eye(n)
    h = dt / substeps
    m = h * a
    m2 = m @ m
    m3 = m2 @ m
    r = eye + m + m2 / 2 + m3 / 6 + m3 @ m / 24
    s = eye + m / 2 + m2 / 6 + m3 / 24
    ad, bd = eye, np.zeros_like(b, dtype=float)
    for _ in range(substeps):
        ad, bd = r @ ad, r @ bd + s @ (h * b)
    return ad, bd


def euler_map(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Bd) of the explicit Euler step: x+ = x + dt (a x + b u)."""
    return np.eye(a.shape[0]) + dt * a, dt * b


def diffdrive_speed_matrices(p: DiffDriveParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, Cphi): d(v, omega)/dt = A (v, omega) + B (tau_l, tau_r); dphi/dt = Cphi (v, omega)."""
    a = np.diag([-p.lin_friction / p.mass, -p.ang_friction / p.iz])
    b = np.array([
        [1 / (p.mass * p.traction_radius_left), 1 / (p.mass * p.traction_radius_right)],
        [-p.torque_arm / (p.iz * p.traction_radius_left),
         p.torque_arm / (p.iz * p.traction_radius_right)],
    ])
    if p.has_com_offset:  # v/omega coupling of an off-centre mass (model/dynamics.py)
        a, b = _com_coupled(p, b)
    half_b = p.encoder_wheelbase / 2
    cphi = np.array([
        [1 / p.encoder_radius_left, -half_b / p.encoder_radius_left],
        [1 / p.encoder_radius_right, half_b / p.encoder_radius_right],
    ])
    return a, b, cphi


def _com_coupled(p: DiffDriveParams, forces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the speed dynamics with the centre of mass at (a, b) from the axle midpoint,
    linearised at rest (the omega^2 and omega v terms vanish there): domega/dt = (R2 + b R1) /
    (Iz + M a^2), dv/dt = R1 / M + b domega/dt with R1 = F - b_lin v, R2 = T - beta omega."""
    m, lat = p.mass, p.com_offset_y
    den = p.iz + m * p.com_offset_x ** 2
    f_row = forces[0] * m  # F per unit torque: 1 / r
    r1 = np.array([-p.lin_friction, 0.0])
    r2 = np.array([0.0, -p.ang_friction])
    w_a = (r2 + lat * r1) / den
    w_b = (forces[1] * p.iz + lat * f_row) / den  # T per unit torque: L (+-1 / r)
    return np.vstack([r1 / m + lat * w_a, w_a]), np.vstack([f_row / m + lat * w_b, w_b])


def diffdrive_wheel_plant(true: DiffDriveParams, nominal: DiffDriveParams, dt: float,
                          integrator: str, substeps: int, encoder: str) -> DiscretePlant:
    """Wheel torques -> the measured wheel speeds the PIDs see, one control step at a time.

    State (v, omega, m_left, m_right): true body speeds and the measurements of the last step.
    """
    a, b, cphi = diffdrive_speed_matrices(true)
    if integrator == "seed":
        ad, bd = euler_map(a, b, dt)
    else:
        aug_a = np.block([[a, np.zeros((2, 2))], [cphi, np.zeros((2, 2))]])
        aug_b = np.vstack([b, np.zeros((2, 2))])
        full_a, full_b = rk4_map(aug_a, aug_b, dt, substeps)
        ad, bd = full_a[:2, :2], full_b[:2]
    if integrator == "seed" or encoder == "seed":
        # the angle (or the seed encoder's increment) advances with the new speeds
        e, f = dt * cphi @ ad, dt * cphi @ bd
    else:
        e, f = full_a[2:, :2], full_b[2:]
    scale = np.diag([nominal.encoder_radius_left, nominal.encoder_radius_right]) / dt
    big_a = np.block([[ad, np.zeros((2, 2))], [scale @ e, np.zeros((2, 2))]])
    big_b = np.vstack([bd, scale @ f])
    big_c = np.hstack([np.zeros((2, 2)), np.eye(2)])
    return DiscretePlant(big_a, big_b, big_c, dt, ("tau_left", "tau_right"),
                         ("v_left_meas", "v_right_meas"))


def ackermann_speed_discrete(true: AckermannParams, dt: float, integrator: str,
                             substeps: int) -> DiscretePlant:
    """Drive torque -> the true speed at the end of the previous step (what the PID sees)."""
    a = np.array([[-true.lin_friction / true.mass]])
    b = np.array([[1 / (true.mass * true.traction_radius)]])
    if integrator == "seed":
        ad, bd = euler_map(a, b, dt)
    else:
        ad, bd = rk4_map(a, b, dt, substeps)
    return DiscretePlant(ad, bd, np.eye(1), dt, ("tau",), ("v",))


def delayed(plant: DiscretePlant, steps: int) -> DiscretePlant:
    """The plant behind a compute delay of ``steps`` control periods, as the simulator applies
    it (``sim/closedloop.py``): the command computed at step k acts during step k + steps.
    No cancellation: the delay's poles at z = 0 stay in the loop (they are the buffer the
    controller really has)."""
    if steps < 0:
        raise ValueError(f"a compute delay must be >= 0 periods, got {steps}")
    if steps == 0:
        return plant
    a, b, c = delay_realisation(plant.a, plant.b, plant.c, steps)
    return DiscretePlant(a, b, c, plant.dt, plant.inputs, plant.outputs)


def delay_realisation(a: np.ndarray, b: np.ndarray, c: np.ndarray, steps: int
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, b, c) of a discrete plant (any leading batch axes: (..., n, n), (..., n, m),
    (..., p, n)) behind ``steps`` >= 1 periods of delay on its inputs.

    State (x, q_1 .. q_steps) with q_j the command computed j periods ago:
    x+ = a x + b q_steps, q_1+ = u, q_j+ = q_{j-1}; y = c x.
    """
    lead, n, m = a.shape[:-2], a.shape[-1], b.shape[-1]
    nq = steps * m
    ad = np.zeros((*lead, n + nq, n + nq))
    ad[..., :n, :n] = a
    ad[..., :n, n + nq - m:] = b
    ad[..., n + m:, n:n + nq - m] = np.eye(nq - m)
    bd = np.zeros((*lead, n + nq, m))
    bd[..., n:n + m, :] = np.eye(m)
    cd = np.concatenate([c, np.zeros((*lead, c.shape[-2], nq))], axis=-1)
    return ad, bd, cd
