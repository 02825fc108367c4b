"""An independent full solve of the MPC's optimal control problem: IPOPT from several starts.

The oracle of ``test_mpc_optimality.py``. It shares only the one-period prediction model
(``Ocp.step``, checked against the simulator elsewhere) and the decision vector's layout with
the toolbox; the cost is written here from the settings' weights as ``settings.py`` states it
(not through ``Ocp.residuals``), the bounds from the limits, the steering-rate rows from the
rate limit. Starts: every stage at x0 with zero inputs, constant-input rollouts turning left,
right and going straight (forward and back), and, when given, the controller's own plan
(so that IPOPT polishes the local solution the controller is in and its cost is known to the
solver's tolerance). The best converged solution is the one of lowest cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from toolbox.mpc.ocp import NREF, Ocp


@dataclass(frozen=True)
class Reference:
    """IPOPT's best converged solution of one sample's problem."""

    w: np.ndarray
    cost: float
    converged_starts: int
    costs: tuple[float, ...]  # every converged start's cost


class IpoptReference:
    """IPOPT on the OCP of ``ocp`` (one build, many solves)."""

    def __init__(self, ocp: Ocp) -> None:
        self.ocp = ocp
        n, nx = ocp.horizon, ocp.nx
        s = ocp.settings
        w = ca.SX.sym("w", ocp.nw)
        ref = ca.SX.sym("ref", NREF * (n + 1))
        xs = [w[ocp.x_index(k)] for k in range(n + 1)]
        us = [w[ocp.u_index(k)] for k in range(n)]
        cost = 0
        gaps, rate_rows = [], []
        for k in range(n + 1):
            x = xs[k]
            wt = s.terminal if k == n else s.weights
            xr, yr, vr = ref[NREF * k], ref[NREF * k + 1], ref[NREF * k + 2]
            cost += wt.position * ((x[0] - xr) ** 2 + (x[1] - yr) ** 2)
            cost += wt.speed * (x[3] - vr) ** 2
            if ocp.kind == "diffdrive":
                cost += wt.omega * x[4] ** 2
            if k == n:
                break
            u = us[k]
            if ocp.kind == "diffdrive":
                cost += s.weights.torque * (u[0] ** 2 + u[1] ** 2)
            else:
                cost += s.weights.torque * u[0] ** 2 + s.weights.steering * u[1] ** 2
                if nx == 5:  # the state carries the wheel angle of the previous sample
                    cost += s.weights.steering_rate * ((u[1] - x[4]) / s.period) ** 2
                    if math.isfinite(s.limits.steering_rate):
                        rate_rows.append(u[1] - x[4])
            gaps.append(ocp.step(x, u) - xs[k + 1])
        self.cost = ca.Function("reference_cost", [w, ref], [cost])
        g = ca.vertcat(*gaps, *rate_rows)
        band = s.limits.steering_rate * s.period if rate_rows else 0.0
        self.lbg = np.r_[np.zeros(n * nx), -band * np.ones(len(rate_rows))]
        self.ubg = np.r_[np.zeros(n * nx), band * np.ones(len(rate_rows))]
        opts = {"print_time": False, "error_on_fail": False,
                "ipopt": {"print_level": 0, "sb": "yes", "max_iter": 500, "tol": 1e-10,
                          "acceptable_iter": 0}}
        self.solver = ca.nlpsol("reference_ipopt", "ipopt",
                                {"x": w, "p": ref, "f": cost, "g": g}, opts)
        lim = s.limits
        lo, hi = np.full(ocp.nw, -np.inf), np.full(ocp.nw, np.inf)
        u_max = np.array([lim.torque, lim.torque if ocp.kind == "diffdrive"
                          else ocp.steering_limit])
        for k in range(n):
            lo[ocp.u_index(k)], hi[ocp.u_index(k)] = -u_max, u_max
        for k in range(1, n + 1):
            i = ocp.x_index(k).start
            lo[i + 3], hi[i + 3] = lim.speed_min, lim.speed_max
            if ocp.kind == "diffdrive":
                lo[i + 4], hi[i + 4] = -lim.omega, lim.omega
        self.lbx, self.ubx, self.u_max = lo, hi, u_max

    def rollout(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The decision vector of the constant input ``u`` from x0 (no gaps)."""
        ocp = self.ocp
        w = np.zeros(ocp.nw)
        x = np.asarray(x0, float)
        w[ocp.x_index(0)] = x
        for k in range(ocp.horizon):
            w[ocp.u_index(k)] = u
            x = np.asarray(ocp.step(x, u)).ravel()
            w[ocp.x_index(k + 1)] = x
        return w

    def starts(self, x0: np.ndarray) -> list[np.ndarray]:
        """Zero inputs everywhere, and constant inputs: straight forward and back, turning
        left and right forward and back (the mirrored turns)."""
        ocp = self.ocp
        zero = np.zeros(ocp.nw)
        for k in range(ocp.horizon + 1):
            zero[ocp.x_index(k)] = x0
        a, b = 0.5 * self.u_max
        if ocp.kind == "diffdrive":
            inputs = [(a, a), (-a, -a), (a, 0.3 * a), (0.3 * a, a), (-a, -0.3 * a),
                      (-0.3 * a, -a), (a, -a), (-a, a)]
        else:
            inputs = [(a, 0.0), (-a, 0.0), (a, b), (a, -b), (-a, b), (-a, -b)]
        return [zero] + [self.rollout(x0, np.array(u)) for u in inputs]

    def solve(self, x0: np.ndarray, ref: np.ndarray, plan: np.ndarray | None = None
              ) -> Reference | None:
        """The best converged solution from every start (and from ``plan``); None if IPOPT
        converges from none (a state from which the bounds cannot be kept)."""
        lbx, ubx = self.lbx.copy(), self.ubx.copy()
        nx = self.ocp.nx
        lbx[:nx] = ubx[:nx] = x0
        best_w, best, costs = None, math.inf, []
        guesses = self.starts(x0) + ([] if plan is None else [plan])
        for guess in guesses:
            guess = np.clip(guess, lbx, ubx)
            sol = self.solver(x0=guess, p=ref, lbx=lbx, ubx=ubx, lbg=self.lbg, ubg=self.ubg)
            if not self.solver.stats()["success"]:
                continue
            cost = float(sol["f"])
            costs.append(cost)
            if cost < best:
                best, best_w = cost, np.asarray(sol["x"]).ravel()
        if best_w is None:
            return None
        return Reference(best_w, best, len(costs), tuple(costs))
