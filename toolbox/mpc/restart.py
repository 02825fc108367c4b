"""A second start at direction changes: the better of two local solutions.

From the shifted warm start the real-time iteration stays in the local solution it is in. At a
path corner, or with the target to the side or behind, the problem has two (a left and a right
turn, forward or back) and the warm start can be in the worse one: measured on the Clearpath
Jackal preset at its first corner, a plan turning right first, cost 437.8, against IPOPT's best
(from several starts) turning left, cost 16.44, and the iteration flagged it converged.

Where the turn ahead is large (``turn_ahead``) or the iteration did not converge, the
controller also solves from two more starts and keeps the plan of lowest merit (``merit``:
the cost plus an exact L1 penalty on gaps, state-bound and steering-rate excesses):
- the mirrored turn: the warm start's inputs with the turn reversed (the differential drive's
  wheel torques swapped, the car's steering negated), rolled out from the measured state;
- the polar rollout: the fallback (polar controller over the speed PID) driving the nominal
  model towards the horizon's last reference point, the plan of a controller that turns
  towards it.
Each is one SX function called through ``Function.buffer`` (tens of microseconds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from toolbox.mpc.fallback import PolarFallback
from toolbox.mpc.linesearch import PENALTY
from toolbox.mpc.ocp import NREF, Ocp

# a reference stage farther than half the robot's size whose bearing from the heading exceeds
# this is a turn ahead with two candidate directions (the Jackal's corners: 80-90 deg before
# the plan turns; a point target 45 deg to the side at the Ackermann benchmark's start stays
# below it, so a run that needs no second start pays nothing for it)
TURN_ANGLE = math.radians(60.0)
# a candidate replaces the plan only if its merit is lower by more than this fraction
# (rounding: two starts converged to the same plan differ in the last digits)
MERIT_MARGIN = 1e-6


@dataclass
class Buffered:
    """A CasADi function called on numpy arrays bound once (``Function.buffer``)."""

    fn: ca.Function
    args: list[np.ndarray] = field(init=False)
    out: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.args = [np.zeros(self.fn.size1_in(i)) for i in range(self.fn.n_in())]
        self.out = np.zeros(self.fn.size1_out(0))
        self._buffer, self._run = self.fn.buffer()
        for i, a in enumerate(self.args):
            self._buffer.set_arg(i, memoryview(a))
        self._buffer.set_res(0, memoryview(self.out))

    def __call__(self, *values: np.ndarray) -> np.ndarray:
        for a, v in zip(self.args, values, strict=True):
            a[:] = v
        self._run()
        return self.out.copy()


class SecondStart:
    """The trigger, the two extra starts and the merit that compares plans."""

    def __init__(self, ocp: Ocp, fallback: PolarFallback, limits: np.ndarray,
                 size: float) -> None:
        self.ocp = ocp
        self.size = size  # m: reference points nearer than size / 2 have no useful bearing
        n = ocp.horizon
        self._stages = sorted({n, max(1, n // 2)})
        self.merit = Buffered(_merit(ocp))
        self.rollout = Buffered(_rollout(ocp))
        self.polar = Buffered(_polar_rollout(ocp, fallback, limits))
        u = np.arange(ocp.nw)
        self._inputs = np.concatenate([u[ocp.u_index(k)] for k in range(n)])

    def turn_ahead(self, x0: np.ndarray, ref: np.ndarray) -> bool:
        """Whether a reference point at mid-horizon or at its end lies more than
        ``TURN_ANGLE`` off the robot's heading (and farther than half its size)."""
        x, y, theta = float(x0[0]), float(x0[1]), float(x0[2])
        for k in self._stages:
            dx, dy = ref[NREF * k] - x, ref[NREF * k + 1] - y
            if math.hypot(dx, dy) > 0.5 * self.size:
                off = math.atan2(dy, dx) - theta
                off = (off + math.pi) % (2 * math.pi) - math.pi
                if abs(off) > TURN_ANGLE:
                    return True
        return False

    def mirrored(self, w: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """The plan ``w``'s inputs with the turn reversed, rolled out from x0."""
        u = w[self._inputs].reshape(-1, self.ocp.nu)
        if self.ocp.kind == "diffdrive":
            u = u[:, ::-1]
        else:
            u = u * np.array([1.0, -1.0])
        return self.rollout(x0, u.ravel())

    def candidates(self, w: np.ndarray, x0: np.ndarray, ref: np.ndarray
                   ) -> list[tuple[str, np.ndarray]]:
        return [("mirrored", self.mirrored(w, x0)), ("polar", self.polar(x0, ref))]


def _merit(ocp: Ocp) -> ca.Function:
    """(w, ref) -> 0.5 |r|^2 + PENALTY (|gaps|_1 + state-bound and steering-rate excess)."""
    w = ca.SX.sym("w", ocp.nw)
    ref = ca.SX.sym("ref", NREF * (ocp.horizon + 1))
    cost = 0.5 * ca.sumsqr(ocp.residuals(w, ref))
    rows = ocp.constraints(w)
    lo_g, hi_g = ocp.constraint_bounds()
    excess = ca.sum1(ca.fmax(rows - ca.DM(hi_g), 0) + ca.fmax(ca.DM(lo_g) - rows, 0))
    lo, hi = ocp.bounds()
    for i in range(ocp.nx, ocp.nw):
        if math.isfinite(hi[i]):
            excess += ca.fmax(w[i] - hi[i], 0)
        if math.isfinite(lo[i]):
            excess += ca.fmax(lo[i] - w[i], 0)
    return ca.Function("plan_merit", [w, ref], [cost + PENALTY * excess])


def _rollout(ocp: Ocp) -> ca.Function:
    """(x0, inputs stacked) -> the decision vector of those inputs from x0 (no gaps)."""
    x0 = ca.SX.sym("x0", ocp.nx)
    us = ca.SX.sym("u", ocp.horizon * ocp.nu)
    parts, x = [x0], x0
    for k in range(ocp.horizon):
        u = us[k * ocp.nu:(k + 1) * ocp.nu]
        x = ocp.step(x, u)
        parts += [u, x]
    return ca.Function("input_rollout", [x0, us], [ca.vertcat(*parts)])


def _polar_rollout(ocp: Ocp, fallback: PolarFallback, limits: np.ndarray) -> ca.Function:
    """(x0, ref) -> the polar fallback's plan over the horizon, clipped to the limits."""
    x0 = ca.SX.sym("x0", ocp.nx)
    ref = ca.SX.sym("ref", NREF * (ocp.horizon + 1))
    s = ca.DM(fallback.initial_state())
    lim = ca.DM(limits)
    parts, x, n = [x0], x0, ocp.horizon
    for _ in range(n):
        v = x[3]
        if ocp.kind == "ackermann":
            measured = ca.vertcat(v, 0)
        else:
            half = x[4] * fallback.nominal.encoder_wheelbase / 2
            measured = ca.vertcat(v - half, v + half)
        # towards the horizon's last reference point: at a corner the path's near points
        # trail the robot (its profile slows down there) and lie behind it
        u, s = fallback.function(s, x[0:3], measured, ref[NREF * n:NREF * n + 2])
        u = ca.fmin(ca.fmax(u, -lim), lim)
        x = ocp.step(x, u)
        parts += [u, x]
    return ca.Function("polar_rollout", [x0, ref], [ca.vertcat(*parts)])
