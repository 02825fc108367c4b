"""The feedback loops of a design, continuous and as implemented, from its one parameter set.

A loop is the open-loop transfer from the error e = r - y to the measurement y, broken where the
simulator feeds the measurement back (so L = P C with the PID in front of the plant):
- ``speed`` (Ackermann): drive torque -> v;
- ``wheels`` (differential drive): the 2x2 system wheel torques -> measured wheel speeds with
  one PID per wheel; ``wheel_left`` / ``wheel_right`` are its single-loop views with the other
  loop closed; ``v`` / ``omega`` the same loops seen in body coordinates (the reference split and
  the odometry use the nominal encoder wheelbase B: v = (vl + vr)/2, omega = (vr - vl)/B).
Continuous: L(s) = P(s) C(s) with C(s) = kp + ki/s + kd s (the idealised PID), P the plant
of ``toolbox.model.transfer`` (the ``true`` parameters, odometry gain r_nominal / r_true), realised
here from the same parameters (tests check both against ``transfer.py``) so that ``toolbox check``
never imports python-control.
Implemented: the exact discrete map of one simulator step (``implemented.py``) and the PID's own
difference equations (``controllers/pid.py``): C(z) = kp + ki dt z/(z-1) + kd (z-1)/(dt z).
With ``control.compute_delay = "period"`` the implemented loop has the simulator's one-period
buffer between the PID and the plant (``implemented.delayed``: the torque computed at step k acts
during step k + 1), so its margins, poles, predicted steps and the tuning on the implemented
basis all see it; the continuous loop stays the idealised PID without the delay (a z^-1 has no
finite-order continuous realisation; its effect is exactly dt off the delay margin).
Saturation and encoder quantisation are not linear and are left out of both.

Every loop is kept as a state-space realisation (A, B, C, D) built without cancellation, so the
closed-loop poles of a single-loop view include the other loop's poles (they are real poles of
the robot), and python-control objects are made from it on demand.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from toolbox.analysis.implemented import (
    DiscretePlant,
    ackermann_speed_discrete,
    delayed,
    diffdrive_speed_matrices,
    diffdrive_wheel_plant,
)
from toolbox.controllers.pid import PIDGains
from toolbox.design.requirements import LOOP_NAMES
from toolbox.errors import ToolboxError

if TYPE_CHECKING:
    import control as ct

    from toolbox.design import Design

__all__ = ["LOOP_NAMES", "Loop", "StateSpaceData", "design_loops", "loop_of"]


@dataclass(frozen=True)
class StateSpaceData:
    """x' = a x + b e (or x+ for dt > 0), y = c x + d e; dt = 0 for continuous time."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    dt: float = 0.0

    @property
    def is_discrete(self) -> bool:
        return self.dt > 0

    @property
    def n_channels(self) -> int:
        return self.c.shape[0]

    @cached_property
    def balanced(self) -> StateSpaceData:
        """The same loop diagonally balanced (``balance``), computed once: the crossing
        searches, the peak search and both Kronecker forms of a loop each ask."""
        return balance(self)

    def to_control(self, **names: object) -> ct.StateSpace:
        """python-control ``StateSpace``; ``names``: its ``name``, ``inputs``, ``outputs``."""
        import control as ct

        return ct.ss(self.a, self.b, self.c, self.d, self.dt if self.dt > 0 else 0, **names)

    def to_tf(self) -> ct.TransferFunction:
        """SISO transfer function (scipy's ss2tf; no cancellation)."""
        import control as ct
        from scipy.signal import ss2tf

        if self.n_channels != 1:
            raise ToolboxError("to_tf is for single-loop views; the 2x2 loop stays state-space")
        num, den = ss2tf(self.a, self.b, self.c, self.d)
        return ct.tf(_trim(num[0]), den, self.dt if self.dt > 0 else 0)

    def frequency_response(self, omega: np.ndarray) -> np.ndarray:
        """L at s = j omega (or z = e^{j omega dt}); shape (len(omega), p, p)."""
        point = np.exp(1j * omega * self.dt) if self.is_discrete else 1j * omega
        n = self.a.shape[0]
        eye = np.eye(n)
        out = np.empty((len(omega), self.n_channels, self.b.shape[1]), dtype=complex)
        for k, z in enumerate(point):
            out[k] = self.c @ np.linalg.solve(z * eye - self.a, self.b) + self.d
        return out

    def closed_loop_a(self, gain: float = 1.0) -> np.ndarray:
        """State matrix of e = -gain y (unity negative feedback with the loop gain scaled)."""
        p = self.n_channels
        m = np.linalg.solve(np.eye(p) + gain * self.d, self.c)
        return self.a - gain * self.b @ m

    def closed_loop_poles(self, gain: float = 1.0) -> np.ndarray:
        return np.linalg.eigvals(self.closed_loop_a(gain))

    def closed_loop_response(self, reference: np.ndarray, steps: int) -> np.ndarray:
        """Discrete loop under e = r - y from rest: y_k (the measurement used at step k) for
        k = 0 .. steps-1, shape (steps, channels); the row index matches the simulator's."""
        x = np.zeros(self.a.shape[0])
        ys = np.empty((steps, self.n_channels))
        for k in range(steps):
            ys[k] = self.c @ x
            x = self.a @ x + self.b @ (reference - ys[k])
        return ys

    def transform(self, t: np.ndarray) -> StateSpaceData:
        """The same loop in coordinates y' = T y (e' = T e): T L T^-1."""
        t_inv = np.linalg.inv(t)
        return replace(self, b=self.b @ t_inv, c=t @ self.c, d=t @ self.d @ t_inv)

    def close_channel(self, keep: int, close: int) -> StateSpaceData:
        """Single-loop view of a 2x2 loop: channel ``close`` closed (e_j = -y_j), ``keep`` open."""
        bi, bj = self.b[:, [keep]], self.b[:, [close]]
        ci, cj = self.c[[keep], :], self.c[[close], :]
        dii, dij = self.d[keep, keep], self.d[keep, close]
        dji, djj = self.d[close, keep], self.d[close, close]
        # e_j = -(cj x + dji e_i) / (1 + djj)
        k = 1.0 / (1.0 + djj)
        a = self.a - k * bj @ cj
        b = bi - k * dji * bj
        c = ci - k * dij * cj
        d = np.array([[dii - k * dij * dji]])
        return StateSpaceData(a, b, c, d, self.dt)


# the error each loop's PID sees (input of L) and the measurement fed back (output of L)
SIGNAL_NAMES: dict[str, tuple[list[str], list[str]]] = {
    "speed": (["e_v"], ["v"]),
    "wheels": (["e_left", "e_right"], ["v_left_meas", "v_right_meas"]),
    "wheel_left": (["e_left"], ["v_left_meas"]),
    "wheel_right": (["e_right"], ["v_right_meas"]),
    "v": (["e_v"], ["v"]),
    "omega": (["e_omega"], ["omega"]),
}


@dataclass(frozen=True)
class Loop:
    """One feedback loop of a design.

    ``continuous_ss`` / ``implemented_ss``: the loop e -> y; ``gains`` the PID gains in it;
    ``channels`` 1 (a single loop) or 2 (the 2x2 wheel system). ``mirror_of``: the name of a
    loop this one is the mirror image of (the right wheel's of the left's, on a robot whose
    left and right are alike): the same transfer function, so its analysis is that loop's.
    """

    name: str
    description: str
    continuous_ss: StateSpaceData
    implemented_ss: StateSpaceData
    gains: PIDGains
    dt: float
    units: str
    mirror_of: str | None = None

    @property
    def channels(self) -> int:
        return self.continuous_ss.n_channels

    def _names(self, basis: str) -> dict[str, object]:
        inputs, outputs = SIGNAL_NAMES.get(self.name, (None, None))
        return {"name": f"L_{self.name}_{basis}", "inputs": inputs, "outputs": outputs}

    @property
    def continuous(self) -> ct.StateSpace:
        """L(s) as a python-control state-space system, signals named (``SIGNAL_NAMES``)."""
        return self.continuous_ss.to_control(**self._names("continuous"))

    @property
    def implemented(self) -> ct.StateSpace:
        """L(z) as implemented, as a python-control discrete state-space system (dt set)."""
        return self.implemented_ss.to_control(**self._names("implemented"))

    def continuous_tf(self) -> ct.TransferFunction:
        return self.continuous_ss.to_tf()

    def implemented_tf(self) -> ct.TransferFunction:
        return self.implemented_ss.to_tf()


# ---- controllers -------------------------------------------------------------------------
def pid_discrete(g: PIDGains, dt: float) -> tuple[np.ndarray, ...]:
    """(A, B, C, D) of the PID difference equations of ``controllers/pid.py`` (saturation off).

    State (I_{k-1}, e_{k-1}); u_k = kp e_k + I_{k-1} + ki dt e_k + kd (e_k - e_{k-1}) / dt.
    States of zero gains are left out: an unused integrator would be a hidden pole at z = 1.
    """
    rows_a, rows_b, cols_c = [], [], []
    if g.ki != 0:
        rows_a.append(1.0)
        rows_b.append(g.ki * dt)
        cols_c.append(1.0)
    if g.kd != 0:
        rows_a.append(0.0)
        rows_b.append(1.0)
        cols_c.append(-g.kd / dt)
    n = len(rows_a)
    a = np.diag(rows_a).reshape(n, n)
    b = np.array(rows_b, dtype=float).reshape(n, 1)
    c = np.array(cols_c, dtype=float).reshape(1, n)
    d = np.array([[g.kp + g.ki * dt + g.kd / dt]])
    return a, b, c, d


def _series_discrete(plant: DiscretePlant, g: PIDGains) -> StateSpaceData:
    """L(z) = P(z) C(z) I for a p-channel plant with the same PID on each channel."""
    ac, bc, cc, dc = pid_discrete(g, plant.dt)
    p = plant.c.shape[0]
    eye = np.eye(p)
    ac, bc, cc, dc = (np.kron(eye, m) for m in (ac, bc, cc, dc))
    na, nc = plant.a.shape[0], ac.shape[0]
    a = np.block([[plant.a, plant.b @ cc], [np.zeros((nc, na)), ac]])
    b = np.vstack([plant.b @ dc, bc])
    c = np.hstack([plant.c, np.zeros((p, nc))])
    return StateSpaceData(a, b, c, np.zeros((p, p)), plant.dt)


def _series_continuous(ap: np.ndarray, bp: np.ndarray, cp: np.ndarray,
                       g: PIDGains) -> StateSpaceData:
    """L(s) = P(s) (kp + ki/s + kd s) I, P = (ap, bp, cp, 0) strictly proper.

    The derivative is absorbed by xi = x - kd bp e: xi' = ap xi + bp z + (kd ap bp + kp bp) e,
    z' = ki e, y = cp xi + kd cp bp e, a proper realisation of the idealised PID loop.
    """
    p = cp.shape[0]
    n = ap.shape[0]
    eye = np.eye(p)
    b_e = g.kd * ap @ bp + g.kp * bp
    if g.ki != 0:
        a = np.block([[ap, bp], [np.zeros((p, n)), np.zeros((p, p))]])
        b = np.vstack([b_e, g.ki * eye])
        c = np.hstack([cp, np.zeros((p, p))])
    else:
        a, b, c = ap, b_e, cp
    return StateSpaceData(a, b, c, g.kd * cp @ bp)


# ---- loops of a design -------------------------------------------------------------------
def balance(ss: StateSpaceData) -> StateSpaceData:
    """The same loop in a diagonally balanced realisation: [[A, b], [c, d]] balanced as one
    matrix, for better-conditioned eigenvalues. For one channel the input/output scaling
    cancels in L; for p channels L becomes T^-1 L T (T diagonal): the same eigenvalues of L
    and the same closed loops under a common factor g I."""
    n = ss.a.shape[0]
    if n == 0:
        return ss
    aug = np.block([[ss.a, ss.b], [ss.c, ss.d]])
    if not np.all(np.isfinite(aug)):
        return ss
    import warnings

    from scipy.linalg import matrix_balance

    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # scipy's cast of a huge exponent
        _, (scale, _perm) = matrix_balance(aug, permute=False, separate=True)
    if not (np.all(np.isfinite(scale)) and np.all(scale > 0)):
        return ss
    t, t_in, t_out = scale[:n], scale[n:], scale[n:]
    a = ss.a * (t[None, :] / t[:, None])
    b = ss.b * (t_in[None, :] / t[:, None])
    c = ss.c * (t[None, :] / t_out[:, None])
    return StateSpaceData(a, b, c, ss.d * (t_in[None, :] / t_out[:, None]), ss.dt)


def design_loops(design: Design, gains: PIDGains | None = None) -> dict[str, Loop]:
    """Every loop of ``design`` by name (see LOOP_NAMES); ``gains`` replaces its PID gains.
    The implemented loops include the design's compute delay (``Design.delay_steps``)."""
    sim = design.simulation
    delay = design.delay_steps
    if design.kind == "ackermann":
        g = gains or design.speed_pid
        return {"speed": ackermann_loop(design.robot.true, g, sim.dt, sim.integrator,
                                        sim.substeps, delay)}
    g = gains or design.wheel_pid
    return diffdrive_loops(design.robot.true, design.robot.nominal, g, sim.dt, sim.integrator,
                           sim.substeps, design.encoder, delay)


def mirror_symmetric(true, nominal) -> bool:
    """Whether swapping the wheels maps the robot onto itself, true and nominal
    (``DiffDriveParams.mirrored``): then the right wheel's loop, with the left one closed, is
    the left's with the right closed (omega -> -omega), the same L."""
    return true == true.mirrored() and nominal == nominal.mirrored()


def loop_of(design: Design, name: str, gains: PIDGains | None = None) -> Loop:
    """The loop ``name`` of ``design``; an unknown name is a ToolboxError listing the known."""
    names = LOOP_NAMES[design.kind]
    if name not in names:
        raise ToolboxError(f"{design.path}: unknown loop {name!r}; the {design.kind} design has "
                           f"loops {', '.join(names)}")
    return design_loops(design, gains)[name]


def ackermann_loop(true, g: PIDGains, dt: float, integrator: str, substeps: int,
                   delay_steps: int = 0) -> Loop:
    """The Ackermann speed loop tau -> v: P(s) = (1/r) / (M s + b), as ``transfer.py`` has it
    (a test checks the two agree; built here from the parameters so that ``check`` does not
    import python-control); ``delay_steps`` control periods of compute delay (implemented)."""
    a = np.array([[-true.lin_friction / true.mass]])
    b = np.array([[1 / (true.mass * true.traction_radius)]])
    cont = _series_continuous(a, b, np.eye(1), g)
    disc = _series_discrete(delayed(ackermann_speed_discrete(true, dt, integrator, substeps),
                                    delay_steps), g)
    return Loop("speed", "Ackermann speed loop: drive torque -> v", cont, disc, g, dt, "m/s")


def diffdrive_loops(true, nominal, g: PIDGains, dt: float, integrator: str, substeps: int,
                    encoder: str, delay_steps: int = 0) -> dict[str, Loop]:
    """The 2x2 wheel loop and its single-loop views (wheel and body coordinates);
    ``delay_steps`` control periods of compute delay on both wheels (implemented)."""
    a, b, cphi = diffdrive_speed_matrices(true)
    scale = np.diag([nominal.encoder_radius_left, nominal.encoder_radius_right])
    cont = _series_continuous(a, b, scale @ cphi, g)
    disc = _series_discrete(delayed(diffdrive_wheel_plant(true, nominal, dt, integrator,
                                                          substeps, encoder), delay_steps), g)
    half = nominal.encoder_wheelbase / 2
    to_body = np.array([[0.5, 0.5], [-0.5 / half, 0.5 / half]])
    cont_b, disc_b = cont.transform(to_body), disc.transform(to_body)
    loops = {
        "wheels": Loop("wheels", "wheel torques -> measured wheel speeds (2x2)", cont, disc, g,
                       dt, "m/s"),
        "wheel_left": Loop("wheel_left", "left wheel speed loop, right loop closed",
                           cont.close_channel(0, 1), disc.close_channel(0, 1), g, dt, "m/s"),
        "wheel_right": Loop("wheel_right", "right wheel speed loop, left loop closed",
                            cont.close_channel(1, 0), disc.close_channel(1, 0), g, dt, "m/s",
                            "wheel_left" if mirror_symmetric(true, nominal) else None),
        "v": Loop("v", "body speed v loop (wheel PIDs seen in body coordinates), omega closed",
                  cont_b.close_channel(0, 1), disc_b.close_channel(0, 1), g, dt, "m/s"),
        "omega": Loop("omega", "body rate omega loop (wheel PIDs in body coordinates), v closed",
                      cont_b.close_channel(1, 0), disc_b.close_channel(1, 0), g, dt, "rad/s"),
    }
    return loops


def _trim(num: np.ndarray) -> np.ndarray:
    """Drop leading zeros (exact zeros only) of a numerator from ss2tf."""
    num = np.atleast_1d(np.asarray(num, dtype=float))
    nz = np.flatnonzero(num)
    return num[nz[0]:] if nz.size else np.zeros(1)
