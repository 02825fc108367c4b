"""The MPC's optimal control problem, discretised by multiple shooting.

Prediction model: ``toolbox.model.dynamics`` with the NOMINAL parameters, integrated by the same RK4
(``toolbox.model.integrators.rk4``) over one MPC period T in ``substeps`` steps, the input held.
States of the prediction:
- Ackermann: (x, y, theta, v), and delta (the wheel angle at the sample: the steering applied
  in the previous sample) when a steering-rate cost or limit is set or the robot has a
  steering actuator: the rate then keeps the stage structure. With an actuator the wheel angle
  moves from delta towards the command u[1] during the sample: a first-order lag of the
  robot's time constant, integrated with the car; or, rate-limited only, a ramp over the
  period (exact when the travel |u[1] - delta| = rate T, the steering-rate row's bound);
- differential drive: (x, y, theta, v, omega); the encoder-wheel angles of ``dynamics.py`` do
  not act on the motion and are dropped (the function is called with them at zero).
Decision vector, stage by stage as HPIPM needs it: w = [x_0, u_0, x_1, u_1, ..., x_N].
Reference per stage k = 0..N: (x_ref, y_ref, v_ref).
The cost is 0.5 |r(w)|^2 with the residuals r of ``settings.py``'s cost, so that the
Gauss-Newton Hessian J'J (J = dr/dw) is positive semidefinite and needs no second derivatives
(it drops the residuals' and the dynamics' curvature).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from toolbox.model.dynamics import (
    ackermann_dynamics,
    ackermann_param_vector,
    diffdrive_dynamics,
    diffdrive_param_vector,
)
from toolbox.model.integrators import rk4
from toolbox.model.params import AckermannParams, DiffDriveParams
from toolbox.mpc.settings import MpcSettings

NREF = 3  # x_ref, y_ref, v_ref per stage
REGULARIZATION = 1e-8  # added to the Gauss-Newton Hessian: keeps the QP strictly convex


@dataclass(frozen=True)
class Ocp:
    """The discretised problem for one robot (nominal parameters) and one settings set."""

    nominal: DiffDriveParams | AckermannParams
    settings: MpcSettings

    @property
    def kind(self) -> str:
        return "diffdrive" if isinstance(self.nominal, DiffDriveParams) else "ackermann"

    @property
    def horizon(self) -> int:
        return self.settings.horizon

    @property
    def has_previous_steering(self) -> bool:
        """Ackermann with a steering-rate cost or limit: the state carries delta_prev."""
        lim, w = self.settings.limits, self.settings.weights
        return self.kind == "ackermann" and (math.isfinite(lim.steering_rate)
                                             or w.steering_rate > 0 or self.nominal.actuated)

    @property
    def nx(self) -> int:
        if self.kind == "ackermann":
            return 5 if self.has_previous_steering else 4
        return 5

    @property
    def nu(self) -> int:
        return 2

    @property
    def nw(self) -> int:
        return self.horizon * (self.nx + self.nu) + self.nx

    @property
    def ng(self) -> int:
        """General (non-dynamic) constraints per stage 0..N-1: the steering rate."""
        return 1 if self.kind == "ackermann" and math.isfinite(self.rate_limit) else 0

    @property
    def rate_limit(self) -> float:
        return self.settings.limits.steering_rate

    @property
    def steering_limit(self) -> float:
        if self.kind != "ackermann":
            return math.inf
        return self.settings.limits.with_steering_stop(self.nominal.steering_limit).steering

    # ---- index helpers on w --------------------------------------------------------------
    def x_index(self, k: int) -> slice:
        start = k * (self.nx + self.nu)
        return slice(start, start + self.nx)

    def u_index(self, k: int) -> slice:
        start = k * (self.nx + self.nu) + self.nx
        return slice(start, start + self.nu)

    def states(self, w: np.ndarray) -> np.ndarray:
        """(N+1, nx) predicted states of a decision vector."""
        return np.array([w[self.x_index(k)] for k in range(self.horizon + 1)])

    def inputs(self, w: np.ndarray) -> np.ndarray:
        """(N, nu) planned inputs of a decision vector."""
        return np.array([w[self.u_index(k)] for k in range(self.horizon)])

    def shift(self, w: np.ndarray) -> np.ndarray:
        """Warm start for the next sample: drop stage 0, repeat the last input and state."""
        return w[self._shift_index]

    @cached_property
    def _shift_index(self) -> np.ndarray:
        stage, nw, nx, nu = self.nx + self.nu, self.nw, self.nx, self.nu
        return np.r_[stage:nw, nw - nx - nu:nw - nx, nw - nx:nw]

    def initial_guess(self, x0: np.ndarray) -> np.ndarray:
        """Every stage at x0, every input zero."""
        w = np.zeros(self.nw)
        for k in range(self.horizon + 1):
            w[self.x_index(k)] = x0
        return w

    # ---- model ----------------------------------------------------------------------------
    @cached_property
    def step(self) -> ca.Function:
        """F(x[5], u[2]) -> x_next[5] over one MPC period, nominal parameters."""
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", self.nu)
        x_next = self.model_step(x, u, self.param_vector(), self.settings.period)
        return ca.Function("mpc_step", [x, u], [x_next], ["x", "u"], ["x_next"])

    @cached_property
    def model(self) -> ca.Function:
        """M(x, u, p, period) -> x_next: ``model_step`` for any parameters and period [s], as
        one SX function. Called with SX arguments it inlines the very operations that
        ``model_step`` would build (CasADi replays them in C++, the same simplifications
        on the way), at a small fraction of the cost of building them again in Python:
        the line search's rollouts call it N times per step length."""
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", self.nu)
        p = ca.SX.sym("p", len(self.param_vector()))
        period = ca.SX.sym("period")
        return ca.Function("mpc_model", [x, u, p, period],
                           [self.model_step(x, u, p, period)],
                           ["x", "u", "p", "period"], ["x_next"])

    def param_vector(self) -> np.ndarray:
        """The nominal parameter vector of the robot's dynamics."""
        if self.kind == "ackermann":
            return ackermann_param_vector(self.nominal)
        return diffdrive_param_vector(self.nominal)

    def model_step(self, x, u, p, period):
        """x_next of one MPC period for parameters ``p`` and period [s] (numbers, or symbols
        when a compiled function is to serve every design of the same structure)."""
        m = self.settings.substeps
        if self.kind == "ackermann":
            if self.nominal.actuated:
                return self._actuated_step(x, u, p, period, m)
            core = rk4(ackermann_dynamics(), x[0:4], u, p, period, m)
            return ca.vertcat(core, u[1]) if self.has_previous_steering else core
        full = diffdrive_dynamics()
        xs = ca.SX.sym("xs", 5)
        us = ca.SX.sym("us", 2)
        ps = ca.SX.sym("ps", full.size1_in(2))
        # the wheel angles do not act on the motion: evaluate with them at zero, keep 0..4
        f5 = ca.Function("f5", [xs, us, ps], [full(ca.vertcat(xs, 0, 0), us, ps)[0:5]])
        return rk4(f5, x, u, p, period, m)

    def _actuated_step(self, x, u, p, period, m):
        """The car and its steering actuator over one period (see the module docstring)."""
        f = ackermann_dynamics()
        tc = self.nominal.steering_time_constant
        h = period / m
        core, delta = x[0:4], x[4]
        if tc > 0:
            def g(c, d):
                return ca.vertcat(f(c, ca.vertcat(u[0], d), p), (u[1] - d) / tc)

            z = ca.vertcat(core, delta)
            for _ in range(m):
                k1 = g(z[0:4], z[4])
                k2 = g(z[0:4] + h / 2 * k1[0:4], z[4] + h / 2 * k1[4])
                k3 = g(z[0:4] + h / 2 * k2[0:4], z[4] + h / 2 * k2[4])
                k4 = g(z[0:4] + h * k3[0:4], z[4] + h * k3[4])
                z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            return z
        travel = u[1] - delta
        for i in range(m):
            d0 = delta + travel * (i / m)
            dm = delta + travel * ((i + 0.5) / m)
            d1 = delta + travel * ((i + 1) / m)
            k1 = f(core, ca.vertcat(u[0], d0), p)
            k2 = f(core + h / 2 * k1, ca.vertcat(u[0], dm), p)
            k3 = f(core + h / 2 * k2, ca.vertcat(u[0], dm), p)
            k4 = f(core + h * k3, ca.vertcat(u[0], d1), p)
            core = core + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return ca.vertcat(core, u[1])

    # ---- bounds ---------------------------------------------------------------------------
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) bounds on w; x_0 is left free here (fixed by the measurement)."""
        lim = self.settings.limits
        lo = np.full(self.nw, -np.inf)
        hi = np.full(self.nw, np.inf)
        tau = lim.torque
        if self.kind == "ackermann":
            u_lo, u_hi = [-tau, -self.steering_limit], [tau, self.steering_limit]
        else:
            u_lo, u_hi = [-tau, -tau], [tau, tau]
        for k in range(self.horizon):
            lo[self.u_index(k)], hi[self.u_index(k)] = u_lo, u_hi
        for k in range(1, self.horizon + 1):
            xi = self.x_index(k)
            lo[xi.start + 3], hi[xi.start + 3] = lim.speed_min, lim.speed_max
            if self.kind == "diffdrive":
                lo[xi.start + 4], hi[xi.start + 4] = -lim.omega, lim.omega
        return lo, hi

    # ---- symbolic problem -----------------------------------------------------------------
    def _split(self, w):
        xs = [w[self.x_index(k)] for k in range(self.horizon + 1)]
        us = [w[self.u_index(k)] for k in range(self.horizon)]
        return xs, us

    def residuals(self, w, ref, weights=None, terminal=None, period=None):
        """Least-squares residuals r(w) of the cost (0.5 |r|^2), ``ref`` is (N+1)*3 flat.
        ``weights``, ``terminal`` and ``period`` default to the settings' (symbols may be
        given instead, see ``model_step``). Stage by stage: position x, y and speed errors
        (differential drive: and omega), then the inputs (Ackermann: and the steering rate
        (delta - delta_prev) / T when the state carries delta_prev); each residual is
        sqrt(2 weight) error, so that 0.5 |r|^2 sums weight error^2."""
        s = self.settings
        wt = s.weights if weights is None else weights
        term = s.terminal if terminal is None else terminal
        period = s.period if period is None else period
        layout = self._residual_layout
        # the errors as three elementwise operations on gathered entries (each residual's
        # operations as one by one, a fraction of the Python calls), then put in order
        groups = [w[list(layout.diff_w)] - ref[list(layout.diff_ref)], w[list(layout.plain)]]
        if layout.rate_u:
            groups.append((w[list(layout.rate_u)] - w[list(layout.rate_x)]) / period)
        errors = ca.vertcat(*groups)[list(layout.order)]
        values = [getattr(term if last else wt, name) for name, last in layout.weights]
        if all(isinstance(v, int | float) for v in values):
            return ca.DM([math.sqrt(2.0 * v) for v in values]) * errors
        if all(isinstance(v, ca.SX | ca.MX) for v in values):
            return ca.sqrt(2.0 * ca.vertcat(*values)) * errors
        return ca.vertcat(*[_r(v, errors[i]) for i, v in enumerate(values)])

    @cached_property
    def _residual_layout(self) -> _ResidualLayout:
        """Where each residual's error comes from, and its weight (see ``residuals``)."""
        diff_w: list[int] = []
        diff_ref: list[int] = []
        plain: list[int] = []
        rate_u: list[int] = []
        rate_x: list[int] = []
        tagged: list[tuple[int, int]] = []  # (group, index in the group), residual order
        weights: list[tuple[str, bool]] = []  # (weight's name, terminal)

        def add(group: list[int], group_id: int, index: int, weight: str, last: bool) -> None:
            tagged.append((group_id, len(group)))
            group.append(index)
            weights.append((weight, last))

        for k in range(self.horizon + 1):
            xs = self.x_index(k).start
            last = k == self.horizon
            for comp, ref_comp, name in ((0, 0, "position"), (1, 1, "position"),
                                         (3, 2, "speed")):
                diff_ref.append(NREF * k + ref_comp)
                add(diff_w, 0, xs + comp, name, last)
            if self.kind == "diffdrive":
                add(plain, 1, xs + 4, "omega", last)
            if last:
                break
            us = self.u_index(k).start
            add(plain, 1, us, "torque", False)
            if self.kind == "diffdrive":
                add(plain, 1, us + 1, "torque", False)
            else:
                add(plain, 1, us + 1, "steering", False)
                if self.has_previous_steering:
                    rate_x.append(xs + 4)
                    add(rate_u, 2, us + 1, "steering_rate", False)
        offsets = (0, len(diff_w), len(diff_w) + len(plain))
        order = tuple(offsets[g] + i for g, i in tagged)
        return _ResidualLayout(tuple(diff_w), tuple(diff_ref), tuple(plain), tuple(rate_u),
                               tuple(rate_x), order, tuple(weights))

    def constraints(self, w):
        """Stage-ordered [gap_0, lincon_0, gap_1, ...]: gaps F(x_k, u_k) - x_{k+1} = 0 and
        the steering-rate rows u_k[1] - delta_prev_k (bounded by rate * T)."""
        xs, us = self._split(w)
        rows = []
        for k in range(self.horizon):
            rows.append(self.step(xs[k], us[k]) - xs[k + 1])
            if self.ng:
                rows.append(us[k][1] - xs[k][4])
        return ca.vertcat(*rows)

    def constraint_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = [], []
        band = self.rate_limit * self.settings.period if self.ng else 0.0
        for _ in range(self.horizon):
            lo += [0.0] * self.nx
            hi += [0.0] * self.nx
            if self.ng:
                lo.append(-band)
                hi.append(band)
        return np.array(lo), np.array(hi)

    @cached_property
    def qp_data(self) -> ca.Function:
        """Gauss-Newton QP at w (with x_0 replaced by the measurement) in the step dw:
        (w, x0, ref) -> (w0, H, g, A, lba, uba, lbx, ubx)."""
        w = ca.SX.sym("w", self.nw)
        x0 = ca.SX.sym("x0", self.nx)
        ref = ca.SX.sym("ref", NREF * (self.horizon + 1))
        w0 = ca.vertcat(x0, w[self.nx:])
        wl = ca.SX.sym("wl", self.nw)
        r = self.residuals(wl, ref)
        jac = ca.jacobian(r, wl)
        hess = ca.mtimes(jac.T, jac) + REGULARIZATION * ca.SX.eye(self.nw)
        grad = ca.mtimes(jac.T, r)
        c = self.constraints(wl)
        a = ca.jacobian(c, wl)
        lin = ca.Function("lin", [wl, ref], [hess, grad, a, c])
        h, g, a_, c_ = lin(w0, ref)
        c_lo, c_hi = self.constraint_bounds()
        lo, hi = self.bounds()
        lbx = ca.vertcat(ca.DM.zeros(self.nx), lo[self.nx:] - w0[self.nx:])
        ubx = ca.vertcat(ca.DM.zeros(self.nx), hi[self.nx:] - w0[self.nx:])
        return ca.Function(
            "qp_data", [w, x0, ref], [w0, h, g, a_, c_lo - c_, c_hi - c_, lbx, ubx],
            ["w", "x0", "ref"], ["w0", "h", "g", "a", "lba", "uba", "lbx", "ubx"])

    def nlp(self) -> dict:
        """The NLP for IPOPT: {'x': w, 'p': ref, 'f', 'g'}; x_0 is fixed through its bounds."""
        w = ca.SX.sym("w", self.nw)
        ref = ca.SX.sym("ref", NREF * (self.horizon + 1))
        r = self.residuals(w, ref)
        return {"x": w, "p": ref, "f": 0.5 * ca.sumsqr(r), "g": self.constraints(w)}

    def cost(self) -> ca.Function:
        """(w, ref) -> 0.5 |r|^2, for reports and tests."""
        w = ca.SX.sym("w", self.nw)
        ref = ca.SX.sym("ref", NREF * (self.horizon + 1))
        return ca.Function("cost", [w, ref], [0.5 * ca.sumsqr(self.residuals(w, ref))])


@dataclass(frozen=True)
class _ResidualLayout:
    """Indices into w (and ref) of the residuals' errors by kind: differences w - ref, plain
    entries of w, steering rates (w[u] - w[x]) / T; ``order`` puts the three kinds, stacked,
    in the residuals' order; ``weights``: (name of the weight, terminal) per residual."""

    diff_w: tuple[int, ...]
    diff_ref: tuple[int, ...]
    plain: tuple[int, ...]
    rate_u: tuple[int, ...]
    rate_x: tuple[int, ...]
    order: tuple[int, ...]
    weights: tuple[tuple[str, bool], ...]


def _r(weight, error):
    """Residual whose 0.5 r^2 is weight * error^2 (weight a number or a symbol)."""
    if isinstance(weight, ca.SX | ca.MX):
        return ca.sqrt(2.0 * weight) * error
    return math.sqrt(2.0 * weight) * error
