"""The MPC's closed loop linearised around its target, as the robot runs it.

Around the target (the robot at rest on it, inputs zero, every stage's reference the target)
the MPC's first input is, to first order, u = K x_hat: the unconstrained QP of the real-time
iteration, du = -H^-1 g(x0), differentiated in x0 (central differences of 1e-6; the QP data
are smooth there). Its warm start drops out to first order: at a zero-residual optimum a
Gauss-Newton step from any nearby guess lands on the optimum to second order.

The loop has two parts, kept apart so that it can be broken where the real loop is:
- the plant: the robot's physical states xp (the prediction's states without the
  controller's memory), the nominal model's right-hand side linearised (Ac, Bc), held over
  one period T (input a, the applied command) and over any part h of it, which a latency
  needs: exact ZOH maps by matrix exponential (``split``);
- the controller, with its own memory as internal states (``settings.compute_delay``):
  none:   x_hat = [xp; m],                      u = K x_hat,  a = u,  m+ = S a
  period: x_hat = F([xp; m], p) (predicted),    u = K x_hat,  a = p,  p+ = u,  m+ = S p
  where p is the pending command (the command the controller believes is being applied,
  ``MpcState.pending``) and m the memory of the last applied steering that the Ackermann
  prediction carries as its fifth state when the car has no steering actuator (S selects
  it; nothing for the differential drive). Breaking the loop at the plant input cuts the
  wire from a to the plant only: the controller still predicts from p.
Modes the torques cannot move or the controller does not see (the lateral position and the
heading of a robot at rest) are integrators on the unit circle that no controller stabilises
locally; they are removed from the plant first (a Kalman decomposition, checked to hold in
continuous time so that it holds for every part-period map). The plant is the NOMINAL robot
(the MPC's own model). The margins per channel take the measurement as the state; the common
delay margin of the differential drive takes it as the simulator and the MPC make it (the
encoder speeds are the mean over the last simulation step, advanced by half a step under the
command the MPC believes acted: ``measured_matrix``), which on the TurtleBot3 presets, whose
step is a third of the period or all of it, moves the margin by 10-200 ms.

A latency tau = n T + f (0 <= f < T) on every input at once has the exact discrete model
(the modified z-transform): during period j the plant sees a_{j-n-1} for f, then a_{j-n}:
    xp+ = Phi(T) xp + Phi(T - f) Gamma(f) a_{j-n-1} + Gamma(T - f) a_{j-n}
with Phi(h) = e^{Ac h}, Gamma(h) = int_0^h e^{Ac s} ds Bc (``closed_loop_matrix``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
from scipy.linalg import expm, orth

from toolbox.mpc.condense import CondensedQp
from toolbox.mpc.ocp import Ocp

if TYPE_CHECKING:
    from toolbox.design.schema import Design

EPSILON = 1e-6
INVARIANCE_TOL = 1e-7  # the removed integrators must stay unreachable at every part period


def feedback_gain(ocp: Ocp, x_star: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """K (nu x nx): d u_0 / d x0 of the unconstrained RTI QP at the rest point ``x_star``."""
    cq = CondensedQp(ocp)
    theta = cq.theta()
    w_star = ocp.initial_guess(x_star)
    data = cq.data

    def first_input(x0: np.ndarray) -> np.ndarray:
        h, g = (np.array(v) for v in data(w_star, x0, ref, theta)[:2])
        du = -np.linalg.solve(h, g.ravel())
        return du[:ocp.nu]

    k = np.zeros((ocp.nu, ocp.nx))
    for i in range(ocp.nx):
        e = np.zeros(ocp.nx)
        e[i] = EPSILON
        k[:, i] = (first_input(x_star + e) - first_input(x_star - e)) / (2 * EPSILON)
    return k


def plant_jacobians(ocp: Ocp, x_star: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the prediction model over one period at (x_star, u = 0)."""
    x = ca.SX.sym("x", ocp.nx)
    u = ca.SX.sym("u", ocp.nu)
    f = ocp.step(x, u)
    jac = ca.Function("plant_jacobians", [x, u], [ca.jacobian(f, x), ca.jacobian(f, u)])
    a, b = jac(x_star, np.zeros(ocp.nu))
    return np.array(a), np.array(b)


def physical_states(ocp: Ocp) -> tuple[list[int], list[int]]:
    """(indices of the prediction's states that are the robot's, indices that are the
    controller's memory): the Ackermann delta_prev is memory unless an actuator holds it."""
    if ocp.kind == "ackermann" and ocp.has_previous_steering and not ocp.nominal.actuated:
        return [0, 1, 2, 3], [4]
    return list(range(ocp.nx)), []


@dataclass(frozen=True)
class MpcLinear:
    """The linearised MPC loop: plant (``split``) and controller (module docstring)."""

    k: np.ndarray           # nu x nx: u = K x_hat
    a_pred: np.ndarray      # nx x nx: the prediction's Jacobians over T (compute delay)
    b_pred: np.ndarray      # nx x nu
    phys: tuple[int, ...]   # prediction states that are the plant's
    memory: tuple[int, ...]  # prediction states that are the controller's memory
    basis: np.ndarray       # n_phys x nr: the part the inputs reach and the controller sees
    period: float           # s
    delay: bool             # settings.compute_delay
    ac: np.ndarray = dataclasses.field(repr=False)  # continuous Jacobians of the plant,
    bc: np.ndarray = dataclasses.field(repr=False)  # physical states only
    # the measurement (``measured_matrix``): "state" (the Ackermann car reads its true state),
    # "mean" (encoder speeds: the mean over the last simulation step dt, counter or ideal
    # encoders) or "instant" (seed encoders: the speed at the step's end); the MPC advances
    # the measured speeds by dt / 2 under the command it believes acted (jx, ju: that
    # half-step's Jacobians, speed rows)
    measure: str = "state"
    dt: float = 0.0
    jx: np.ndarray | None = dataclasses.field(default=None, repr=False)
    ju: np.ndarray | None = dataclasses.field(default=None, repr=False)

    @property
    def nu(self) -> int:
        return self.k.shape[0]

    def split(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """(Phi(h), Gamma(h)) of the plant in the reduced coordinates, 0 <= h <= T: the
        exponential of [[Ac, Bc], [0, 0]] h (the ZOH's exact discretisation)."""
        n, nu = self.ac.shape[0], self.nu
        big = np.zeros((n + nu, n + nu))
        big[:n, :n], big[:n, n:] = self.ac, self.bc
        e = expm(big * h)
        v = self.basis
        return v.T @ e[:n, :n] @ v, v.T @ e[:n, n:]

    @cached_property
    def plant(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) of the reduced plant over one period."""
        return self.split(self.period)

    @cached_property
    def controller(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(Ac, Bc, Cc, Dc): controller states c+ = Ac c + Bc xr, applied a = Cc c + Dc xr,
        from the reduced plant state xr (module docstring)."""
        nx, nu = self.k.shape[1], self.nu
        e_p = np.zeros((nx, len(self.phys)))
        e_p[list(self.phys), range(len(self.phys))] = 1.0
        e_p = e_p @ self.basis
        e_m = np.zeros((nx, len(self.memory)))
        e_m[list(self.memory), range(len(self.memory))] = 1.0
        s = np.zeros((len(self.memory), nu))
        if self.memory:
            s[0, 1] = 1.0  # the memory is the steering (Ackermann's delta_prev)
        k = self.k
        nm = len(self.memory)
        if not self.delay:
            ac, bc = s @ k @ e_m, s @ k @ e_p
            return ac, bc, k @ e_m, k @ e_p
        # states c = (p, m)
        ka, kb = k @ self.a_pred, k @ self.b_pred
        ac = np.block([[kb, ka @ e_m], [s, np.zeros((nm, nm))]])
        bc = np.vstack([ka @ e_p, np.zeros((nm, e_p.shape[1]))])
        cc = np.hstack([np.eye(nu), np.zeros((nu, nm))])
        return ac, bc, cc, np.zeros((nu, e_p.shape[1]))

    def broken(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D) of the loop broken at the plant input, e -> y = -a (closes e = -y)."""
        a, b = self.plant
        ac, bc, cc, dc = self.controller
        nr, nc = a.shape[0], ac.shape[0]
        big_a = np.block([[a, np.zeros((nr, nc))], [bc, ac]])
        big_b = np.vstack([b, np.zeros((nc, self.nu))])
        big_c = -np.hstack([dc, cc])
        return big_a, big_b, big_c, np.zeros((self.nu, self.nu))

    def closed_loop_matrix(self, latency: float = 0.0) -> np.ndarray:
        """The closed loop's state matrix with ``latency`` [s] on every input at once
        (exact for the sampled-data loop, module docstring): states (xr, c, a_{j-1}, ...,
        a_{j-n-1})."""
        t = self.period
        n = int(np.floor(latency / t))
        f = latency - n * t
        if f > t * (1 - 1e-12):  # rounding: f = T is the next whole period
            n, f = n + 1, 0.0
        a, _ = self.plant
        phi_rest, gam_rest = self.split(t - f)
        _, gam_f = self.split(f)
        g0, g1 = gam_rest, phi_rest @ gam_f  # a_{j-n} for T - f, a_{j-n-1} for f
        ac, bc, cc, dc = self.controller
        nr, nc, nu = a.shape[0], ac.shape[0], self.nu
        nb = n + 1  # buffer a_{j-1} .. a_{j-n-1}
        size = nr + nc + nb * nu
        m = np.zeros((size, size))
        now = np.zeros((nu, size))  # a_j as a row block of the state
        now[:, :nr], now[:, nr:nr + nc] = dc, cc

        def past(i: int) -> np.ndarray:  # a_{j-i}
            if i == 0:
                return now
            row = np.zeros((nu, size))
            start = nr + nc + (i - 1) * nu
            row[:, start:start + nu] = np.eye(nu)
            return row

        m[:nr, :nr] = a
        m[:nr] += g0 @ past(n) + g1 @ past(n + 1)
        m[nr:nr + nc, :nr], m[nr:nr + nc, nr:nr + nc] = bc, ac
        m[nr + nc:nr + nc + nu] = now
        for i in range(1, nb):
            m[nr + nc + i * nu: nr + nc + (i + 1) * nu] = past(i)
        return m

    def spectral_radius(self, latency: float = 0.0) -> float:
        """Of the closed loop with ``latency`` [s]: the measured loop where the measurement
        has dynamics (``measured_matrix``), else the state-measured one."""
        m = self.closed_loop_matrix(latency) if self.measure == "state" else \
            self.measured_matrix(latency)
        return float(np.max(np.abs(np.linalg.eigvals(m))))

    def pieces(self, h: float) -> tuple[np.ndarray, ...]:
        """(Phi, Gamma, Psi, Lambda) over h in reduced coordinates: x(h) = Phi x + Gamma u,
        int_0^h x = Psi x + Lambda u (u held), by one matrix exponential."""
        n, nu = self.ac.shape[0], self.nu
        big = np.zeros((2 * n + nu, 2 * n + nu))
        big[:n, :n], big[:n, n:n + nu] = self.ac, self.bc
        big[n + nu:, :n] = np.eye(n)
        e = expm(big * h)
        v = self.basis
        return (v.T @ e[:n, :n] @ v, v.T @ e[:n, n:n + nu], v.T @ e[n + nu:, :n] @ v,
                v.T @ e[n + nu:, n:n + nu])

    def measured_matrix(self, latency: float = 0.0) -> np.ndarray:
        """The closed loop over one period with the measurement as the simulator and the MPC
        make it (``measure``), lifted over the period's m = T / dt simulation steps, each
        step split where the latency switches the command: states (xr, zeta = int of xr
        over the last step, p (compute delay), q = the command applied last period, the
        commands of the last n + 1 steps)."""
        dt, nu = self.dt, self.nu
        m = round(self.period / dt)
        v = self.basis
        nr = v.shape[1]
        nx = self.k.shape[1]
        npd = nu if self.delay else 0
        ns = math.floor(latency / dt + 1e-9)
        f = latency - ns * dt
        if f <= 1e-9 * dt:
            f = 0.0
        depth = ns + 1
        size = 2 * nr + npd + nu + depth * nu
        iz, ip, iq, ir = nr, 2 * nr, 2 * nr + npd, 2 * nr + npd + nu

        def rows(start: int, n: int) -> np.ndarray:
            out = np.zeros((n, size))
            out[:, start:start + n] = np.eye(n)
            return out

        xr, zr, q = rows(0, nr), rows(iz, nr), rows(iq, nu)
        e_p = np.zeros((nx, len(self.phys)))
        e_p[list(self.phys), range(len(self.phys))] = 1.0
        e_m = np.zeros((nx, len(self.memory)))
        e_m[list(self.memory), range(len(self.memory))] = 1.0
        meas = e_p @ v @ xr  # x_hat before the speed correction
        if self.memory:
            meas = meas + e_m @ q[1:2]  # the remembered steering: the last applied
        if self.measure != "state":
            # speeds (states 3, 4): the half-step advance of the mean (or end) speeds
            seen = (v @ zr / dt) if self.measure == "mean" else v @ xr
            meas[3:5] = self.jx @ seen + self.ju @ q
        sample = np.eye(size)
        if self.delay:
            pend = rows(ip, nu)
            sample[ip:ip + nu] = self.k @ (self.a_pred @ meas + self.b_pred @ pend)
            sample[iq:iq + nu] = pend
        else:
            sample[iq:iq + nu] = self.k @ meas
        hold = q  # after the sample, q holds the command applied over this period

        def cmd(i: int) -> np.ndarray:  # the command computed i steps ago
            return hold if i == 0 else rows(ir + (i - 1) * nu, nu)

        step = np.zeros((size, size))
        if f == 0.0:
            phi, gam, psi, lam = self.pieces(dt)
            u2 = cmd(ns)
            step[:nr] = phi @ xr + gam @ u2
            step[iz:iz + nr] = psi @ xr + lam @ u2
        else:
            phi1, gam1, psi1, lam1 = self.pieces(f)
            phi2, gam2, psi2, lam2 = self.pieces(dt - f)
            u1, u2 = cmd(ns + 1), cmd(ns)
            mid = phi1 @ xr + gam1 @ u1
            step[:nr] = phi2 @ mid + gam2 @ u2
            step[iz:iz + nr] = psi1 @ xr + lam1 @ u1 + psi2 @ mid + lam2 @ u2
        step[ip:ip + npd, ip:ip + npd] = np.eye(npd)
        step[iq:iq + nu, iq:iq + nu] = np.eye(nu)
        step[ir:ir + nu] = hold
        for i in range(2, depth + 1):
            step[ir + (i - 1) * nu: ir + i * nu] = cmd(i - 1)
        return np.linalg.matrix_power(step, m) @ sample


def target_of(design: Design) -> tuple[float, float]:
    ref = design.reference
    if hasattr(ref, "points"):
        return ref.points[-1]
    return ref.target


def linearise(design: Design, heading: float = 0.0, encoder: str | None = None
              ) -> MpcLinear:
    """The design's MPC loop linearised at its target with heading [rad] (module docstring);
    ``encoder`` replaces the design's encoder mode (what the measurement is)."""
    settings = design.mpc
    ocp = Ocp(design.robot.nominal, settings)
    tx, ty = target_of(design)
    x_star = np.zeros(ocp.nx)
    x_star[:3] = (tx, ty, heading)
    ref = np.tile([tx, ty, 0.0], ocp.horizon + 1)
    k = feedback_gain(ocp, x_star, ref)
    a_pred, b_pred = plant_jacobians(ocp, x_star)
    phys, memory = physical_states(ocp)
    ac, bc = continuous_jacobians(ocp, x_star)
    ac, bc = ac[np.ix_(phys, phys)], bc[phys, :]
    ap = expm(ac * settings.period)
    bp = expm(np.block([[ac, bc], [np.zeros((ocp.nu, len(phys) + ocp.nu))]])
              * settings.period)[:len(phys), len(phys):]
    # what the controller reads of the plant, with and without its prediction
    reads = np.vstack([k[:, phys], (k @ a_pred)[:, phys]])
    reachable, basis = loop_basis(ap, bp, reads)
    lin = MpcLinear(k, a_pred, b_pred, tuple(phys), tuple(memory), basis, settings.period,
                    settings.compute_delay, ac, bc)
    _check_invariance(lin, reachable)
    if design.kind == "diffdrive":
        mode = design.encoder if encoder is None else encoder
        dt = design.simulation.dt
        x, u = ca.SX.sym("x", ocp.nx), ca.SX.sym("u", ocp.nu)
        half = ocp.model_step(x, u, ocp.param_vector(), dt / 2)
        jac = ca.Function("half_step", [x, u], [ca.jacobian(half, x), ca.jacobian(half, u)])
        jx, ju = (np.array(m)[3:5] for m in jac(x_star, np.zeros(ocp.nu)))
        lin = dataclasses.replace(lin, measure="instant" if mode == "seed" else "mean",
                                  dt=dt, jx=jx, ju=ju)
    return lin


def continuous_jacobians(ocp: Ocp, x_star: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Ac, Bc): the Jacobians of the prediction model's right-hand side at (x_star, 0),
    as d/dh of one RK4 step at h = 0 (which is the right-hand side itself, exactly)."""
    one = Ocp(ocp.nominal, dataclasses.replace(ocp.settings, substeps=1))
    x, u, h = ca.SX.sym("x", ocp.nx), ca.SX.sym("u", ocp.nu), ca.SX.sym("h")
    rate = ca.jacobian(one.model_step(x, u, one.param_vector(), h), h)
    fn = ca.Function("rhs_jacobians", [x, u, h], [ca.jacobian(rate, x), ca.jacobian(rate, u)])
    a, b = fn(x_star, np.zeros(ocp.nu), 0.0)
    return np.array(a), np.array(b)


def loop_basis(a: np.ndarray, b: np.ndarray, c: np.ndarray, tol: float = 1e-9
               ) -> tuple[np.ndarray, np.ndarray]:
    """(reachable, kept): orthonormal bases of the controllable subspace of (a, b) and of
    the part of it that ``c`` (what the controller reads) observes: a Kalman decomposition
    by orthonormal projections."""
    n = a.shape[0]
    ctrb = np.hstack([np.linalg.matrix_power(a, i) @ b for i in range(n)])
    v = orth(ctrb, rcond=tol)
    av, cv = v.T @ a @ v, c @ v
    obsv = np.vstack([cv @ np.linalg.matrix_power(av, i) for i in range(av.shape[0])])
    w = orth(obsv.T, rcond=tol)
    return v, v @ w


def _check_invariance(lin: MpcLinear, v: np.ndarray) -> None:
    """The removed modes must stay out of the loop in continuous time too (else the
    reduction would be wrong for a latency, which splits the period): the reachable
    subspace ``v`` is Ac-invariant and holds Bc, and the unseen modes inside it do not feed
    the kept coordinates; relative to the Jacobians' size."""
    keep = lin.basis
    out_v = np.eye(v.shape[0]) - v @ v.T
    a, b = lin.ac, lin.bc
    tol = INVARIANCE_TOL * max(1.0, float(np.abs(a).max()), float(np.abs(b).max()))
    bad = [np.abs(out_v @ a @ v).max(initial=0.0), np.abs(out_v @ b).max(initial=0.0)]
    if keep.shape[1] < v.shape[1]:
        # the complement of keep inside v: its leading directions, as many as removed
        u, _, _ = np.linalg.svd(v - keep @ (keep.T @ v))
        unseen = u[:, :v.shape[1] - keep.shape[1]]
        bad.append(np.abs(keep.T @ a @ unseen).max(initial=0.0))
    if max(bad) > tol:
        raise ValueError("the MPC's linearised plant: the modes removed at the period act "
                         f"inside it ({max(bad):.3g}); the latency model needs them")

SCAN_STEPS_PER_PERIOD = 40  # the latency scan's resolution before the bisection, T/40
SCAN_PERIODS = 200          # no crossing within 200 periods: the loop tolerates any latency


def common_delay_margin(lin: MpcLinear, base: float = 0.0, xtol: float = 1e-9) -> float:
    """The smallest extra latency [s] on every input at once that puts a closed-loop pole
    on (or outside) the unit circle, on top of ``base`` [s]: a scan of the spectral radius
    at T/40, then bisection to ``xtol``. 0 when the loop is unstable without it; inf when
    no crossing is found within ``SCAN_PERIODS`` periods."""

    def excess(tau: float) -> float:
        return lin.spectral_radius(base + tau) - 1.0

    if excess(0.0) >= 0.0:
        return 0.0
    step = lin.period / SCAN_STEPS_PER_PERIOD
    lo = 0.0
    for i in range(1, SCAN_STEPS_PER_PERIOD * SCAN_PERIODS + 1):
        hi = i * step
        if excess(hi) >= 0.0:
            while hi - lo > xtol:  # the bracket holds stable lo, unstable hi
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if excess(mid) < 0.0 else (lo, mid)
            return 0.5 * (lo + hi)
        lo = hi
    return float("inf")
