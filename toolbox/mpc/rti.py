"""Solvers of the MPC's problem, each called once per MPC sample.

- ``RtiSolver`` (default): real-time iteration: one Gauss-Newton SQP step (one QP, HPIPM or
  qrqp) from the shifted previous solution. QP data and QP solver form ONE CasADi function,
  called through ``Function.buffer()`` on arrays bound once, so no conversion happens per call.
- ``NlpSolver``: a converged solve of the same NLP, built once and warm-started with the
  shifted primal and multipliers: CasADi's ``sqpmethod`` (SQP with a line search, QPs by
  qrqp) or IPOPT, iterations capped per sample. (Full Gauss-Newton steps without a line
  search oscillate from a cold start here: the car's steering acts only once it moves.)

Every solve returns a ``SolveOutcome``; a solver failure is data, never an exception.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from toolbox.errors import SolverError
from toolbox.mpc.ocp import NREF, Ocp

# "speed_abs" suits one QP per sample (measured: "speed", "balance" and "robust" stopped at
# their iteration limit on near-degenerate QPs of a cold start, "speed_abs" did not)
HPIPM_OPTIONS = {"mode": "speed_abs", "iter_max": 50}


@dataclass(frozen=True)
class SolveOutcome:
    """The new decision vector and how the solve went (time in s, wall clock)."""

    w: np.ndarray
    ok: bool
    status: str
    iterations: int
    solve_time: float
    qp_iterations: int = 0


class RtiSolver:
    """One Gauss-Newton QP per call on ``ocp`` (real-time iteration)."""

    def __init__(self, ocp: Ocp, qp_solver: str = "hpipm", hpipm: dict | None = None,
                 jit: bool = False) -> None:
        self.ocp = ocp
        data = _compiled(ocp.qp_data) if jit else ocp.qp_data
        qp = {"h": data.sparsity_out("h"), "a": data.sparsity_out("a")}
        n = ocp.horizon
        if qp_solver == "hpipm":
            opts = {"N": n, "nx": [ocp.nx] * (n + 1), "nu": [ocp.nu] * n + [0],
                    "ng": [ocp.ng] * n + [0], "error_on_fail": False,
                    "hpipm": {**HPIPM_OPTIONS, **(hpipm or {})}}
        else:
            opts = {"error_on_fail": False, "print_iter": False, "print_header": False,
                    "print_info": False}
        self.conic = ca.conic("mpc_qp", qp_solver, qp, opts)
        w = ca.MX.sym("w", ocp.nw)
        x0 = ca.MX.sym("x0", ocp.nx)
        ref = ca.MX.sym("ref", NREF * (n + 1))
        w0, h, g, a, lba, uba, lbx, ubx = data(w, x0, ref)
        sol = self.conic(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
        dw = sol["x"]
        # every output of the QP solver is an output here: an output left unused is a null
        # pointer that the HPIPM interface of CasADi 3.8.2 writes into (segmentation fault)
        self.function = ca.Function(
            "rti_step", [w, x0, ref],
            [w0 + dw, ca.norm_inf(dw), sol["cost"], sol["lam_a"], sol["lam_x"]],
            ["w", "x0", "ref"], ["w_next", "step", "qp_cost", "lam_a", "lam_x"])
        self._w = np.zeros(ocp.nw)
        self._x0 = np.zeros(ocp.nx)
        self._ref = np.zeros(NREF * (n + 1))
        self._w_next = np.zeros(ocp.nw)
        self._step = np.zeros(1)
        self._cost = np.zeros(1)
        self._lam_a = np.zeros(self.function.size1_out(3))
        self._lam_x = np.zeros(ocp.nw)
        self._buffer, self._eval = self.function.buffer()
        for i, arr in enumerate((self._w, self._x0, self._ref)):
            self._buffer.set_arg(i, memoryview(arr))
        for i, arr in enumerate((self._w_next, self._step, self._cost, self._lam_a,
                                 self._lam_x)):
            self._buffer.set_res(i, memoryview(arr))

    def solve(self, w_guess: np.ndarray, x0: np.ndarray, ref: np.ndarray) -> SolveOutcome:
        start = time.perf_counter()
        self._w[:] = w_guess
        self._x0[:] = x0
        self._ref[:] = ref
        self._eval()
        stats = self._buffer.stats()
        # the sum is finite only if every entry is (NaN and inf propagate): one pass, no copy
        ok = bool(stats.get("success", False)) and math.isfinite(self._w_next.sum())
        status = "solved" if ok else _status_text(stats, self._w_next)
        elapsed = time.perf_counter() - start
        return SolveOutcome(self._w_next.copy(), ok, status, 1, elapsed,
                            int(stats.get("iter_count", 0)))


class NlpSolver:
    """SQP (``sqpmethod``) or IPOPT on the same NLP; built once, warm-started."""

    def __init__(self, ocp: Ocp, method: str = "ipopt", max_iterations: int = 20) -> None:
        self.ocp = ocp
        self.method = method
        nlp = ocp.nlp()
        if method == "ipopt":
            opts = {"print_time": False, "error_on_fail": False,
                    "ipopt": {"print_level": 0, "sb": "yes", "max_iter": max_iterations,
                              "warm_start_init_point": "yes"}}
        else:
            opts = {"print_time": False, "error_on_fail": False, "print_header": False,
                    "print_iteration": False, "print_status": False,
                    # eigen-clip: the exact Hessian made convex; "regularize" stalled (measured)
                    "max_iter": max_iterations, "convexify_strategy": "eigen-clip",
                    "qpsol": "qrqp",
                    "qpsol_options": {"print_iter": False, "print_header": False,
                                      "print_info": False, "error_on_fail": False}}
        self.solver = ca.nlpsol("mpc_nlp", method, nlp, opts)
        self.lbx, self.ubx = ocp.bounds()
        self.lbg, self.ubg = ocp.constraint_bounds()
        self._lam_x = np.zeros(ocp.nw)
        self._lam_g = np.zeros(len(self.lbg))

    def solve(self, w_guess: np.ndarray, x0: np.ndarray, ref: np.ndarray) -> SolveOutcome:
        start = time.perf_counter()
        lbx, ubx = self.lbx.copy(), self.ubx.copy()
        nx = self.ocp.nx
        lbx[:nx] = ubx[:nx] = x0
        guess = w_guess.copy()
        guess[:nx] = x0
        sol = self.solver(x0=guess, p=ref, lbx=lbx, ubx=ubx, lbg=self.lbg, ubg=self.ubg,
                          lam_x0=self._lam_x, lam_g0=self._lam_g)
        stats = self.solver.stats()
        w = np.asarray(sol["x"]).ravel()
        ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(w)))
        if ok:
            self._lam_x = np.asarray(sol["lam_x"]).ravel()
            self._lam_g = np.asarray(sol["lam_g"]).ravel()
        elapsed = time.perf_counter() - start
        return SolveOutcome(w, ok, str(stats.get("return_status", "unknown")),
                            int(stats.get("iter_count", 0)), elapsed)


def make_solver(ocp: Ocp) -> RtiSolver | NlpSolver:
    """The solver the settings ask for."""
    s = ocp.settings
    if s.solver == "rti":
        return RtiSolver(ocp, s.qp_solver, jit=s.jit)
    return NlpSolver(ocp, "ipopt" if s.solver == "ipopt" else "sqpmethod", s.max_iterations)


def _compiled(fn: ca.Function) -> ca.Function:
    """``fn`` compiled to C by the system compiler. -ffp-contract=off: no fused multiply-add,
    so that compiled and interpreted evaluations agree (measured: they differed with it)."""
    ins = [ca.SX.sym(name, fn.sparsity_in(i)) for i, name in enumerate(fn.name_in())]
    try:
        return ca.Function(f"{fn.name()}_jit", ins, fn.call(ins), fn.name_in(), fn.name_out(),
                           {"jit": True, "compiler": "shell",
                            "jit_options": {"flags": ["-O2", "-ffp-contract=off"],
                                            "verbose": False}})
    except RuntimeError as exc:
        raise SolverError(f"could not compile the MPC's QP data (jit = true): {exc}") from exc


def _status_text(stats: dict, w: np.ndarray) -> str:
    if not np.all(np.isfinite(w)):
        return "non_finite"
    return f"qp_failed ({stats.get('return_status', 'unknown')})"
