"""Solvers of the MPC's problem, each called once per MPC sample.

- ``RtiSolver`` (default): real-time iteration: one Gauss-Newton SQP step (one QP) from the
  shifted previous solution. QP data and QP solver form ONE CasADi function, called through
  ``Function.buffer()`` on arrays bound once, so no conversion happens per call. QP solvers:
  HPIPM or qrqp on the stage-ordered multiple-shooting QP, or DAQP on the same QP condensed
  onto the inputs (``condense.py``). Measured at N = 20 on the Ackermann point task, per
  call: HPIPM about 130 us of which about 55 us are CasADi's interface allocating HPIPM's
  memory; DAQP on the dense 40 x 40 QP about 30-40 us; the condensed QP data 120 us
  interpreted, 18 us compiled (-O1). At N = 50 the dense QP (100 variables) is slower than
  HPIPM's sparse one.
- ``jit``: the QP data (and for DAQP the state expansion) compiled to C once per machine and
  function content (disk cache, ``compiling.cached_compile``); the condensed functions take every
  number of the design as an input (``CondensedQp.theta``), so one compiled file serves every
  design of the same structure (robot kind, horizon, substeps, which constraints exist).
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

from toolbox.mpc.compiling import cached_compile
from toolbox.mpc.condense import CondensedQp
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
        n = ocp.horizon
        if qp_solver == "daqp":
            self.function = _condensed_step(ocp, jit)
        else:
            self.function = _sparse_step(ocp, qp_solver, hpipm, jit)
        self._w = np.zeros(ocp.nw)
        self._x0 = np.zeros(ocp.nx)
        self._ref = np.zeros(NREF * (n + 1))
        self._w_next = np.zeros(ocp.nw)
        self._step = np.zeros(1)
        self._cost = np.zeros(1)
        self._lam_a = np.zeros(self.function.size1_out(3))
        self._lam_x = np.zeros(self.function.size1_out(4))
        self._total = np.zeros(1)
        self._buffer, self._eval = self.function.buffer()
        for i, arr in enumerate((self._w, self._x0, self._ref)):
            self._buffer.set_arg(i, memoryview(arr))
        for i, arr in enumerate((self._w_next, self._step, self._cost, self._lam_a,
                                 self._lam_x, self._total)):
            self._buffer.set_res(i, memoryview(arr))

    def solve(self, w_guess: np.ndarray, x0: np.ndarray, ref: np.ndarray) -> SolveOutcome:
        start = time.perf_counter()
        # a NaN measurement: no QP to solve (CasADi would raise on the NaN bounds); x0 @ x0
        # is NaN or inf if any entry is (or overflows, which no state of a robot does), at a
        # fifth of the cost of np.sum
        if not math.isfinite(x0 @ x0):
            return SolveOutcome(np.full(self.ocp.nw, np.nan), False, "non_finite", 1,
                                time.perf_counter() - start)
        self._w[:] = w_guess
        self._x0[:] = x0
        self._ref[:] = ref
        try:
            self._eval()
        except RuntimeError as exc:
            # CasADi's QP interfaces reject ill-posed data (NaN, lbx > ubx) by raising
            last = (str(exc).strip().splitlines() or ["?"])[-1][:120]
            return SolveOutcome(np.full(self.ocp.nw, np.nan), False, f"qp_failed ({last})", 1,
                                time.perf_counter() - start)
        stats = self._buffer.stats()
        # the sum of w_next (an output) is finite only if every entry is: NaN and inf
        # propagate through it
        ok = bool(stats.get("success", False)) and math.isfinite(self._total[0])
        status = "solved" if ok else _status_text(stats, self._w_next)
        return SolveOutcome(self._w_next.copy(), ok, status, 1, time.perf_counter() - start,
                            int(stats.get("iter_count", 0)))


def _condensed_step(ocp: Ocp, jit: bool) -> ca.Function:
    """QP data condensed onto the inputs (``condense.py``), DAQP, the states expanded."""
    cq = CondensedQp(ocp)
    data, expand = cq.data, cq.expand
    if jit:
        data, expand = cached_compile(data), cached_compile(expand)
    qp = {"h": data.sparsity_out("h"), "a": data.sparsity_out("a")}
    conic = ca.conic("mpc_qp", "daqp", qp, {"error_on_fail": False})
    w = ca.MX.sym("w", ocp.nw)
    x0 = ca.MX.sym("x0", ocp.nx)
    ref = ca.MX.sym("ref", NREF * (ocp.horizon + 1))
    h, g, a, lba, uba, lbx, ubx, lin = data(w, x0, ref, ca.DM(cq.theta()))
    sol = conic(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
    w_next, step = expand(w, x0, lin, sol["x"])
    return ca.Function("rti_step", [w, x0, ref],
                       [w_next, step, sol["cost"], sol["lam_a"], sol["lam_x"], ca.sum1(w_next)],
                       ["w", "x0", "ref"],
                       ["w_next", "step", "qp_cost", "lam_a", "lam_x", "total"])


def _sparse_step(ocp: Ocp, qp_solver: str, hpipm: dict | None, jit: bool) -> ca.Function:
    """The stage-ordered multiple-shooting QP, HPIPM or qrqp."""
    data = cached_compile(ocp.qp_data, "-O2") if jit else ocp.qp_data
    qp = {"h": data.sparsity_out("h"), "a": data.sparsity_out("a")}
    n = ocp.horizon
    if qp_solver == "hpipm":
        opts = {"N": n, "nx": [ocp.nx] * (n + 1), "nu": [ocp.nu] * n + [0],
                "ng": [ocp.ng] * n + [0], "error_on_fail": False,
                "hpipm": {**HPIPM_OPTIONS, **(hpipm or {})}}
    else:
        opts = {"error_on_fail": False, "print_iter": False, "print_header": False,
                "print_info": False}
    conic = ca.conic("mpc_qp", qp_solver, qp, opts)
    w = ca.MX.sym("w", ocp.nw)
    x0 = ca.MX.sym("x0", ocp.nx)
    ref = ca.MX.sym("ref", NREF * (n + 1))
    w0, h, g, a, lba, uba, lbx, ubx = data(w, x0, ref)
    sol = conic(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
    dw = sol["x"]
    # every output of the QP solver is an output here: an output left unused is a null
    # pointer that the HPIPM interface of CasADi 3.8.2 writes into (segmentation fault)
    return ca.Function(
        "rti_step", [w, x0, ref],
        [w0 + dw, ca.norm_inf(dw), sol["cost"], sol["lam_a"], sol["lam_x"],
         ca.sum1(w0 + dw)],
        ["w", "x0", "ref"], ["w_next", "step", "qp_cost", "lam_a", "lam_x", "total"])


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


def _status_text(stats: dict, w: np.ndarray) -> str:
    if not np.all(np.isfinite(w)):
        return "non_finite"
    return f"qp_failed ({stats.get('return_status', 'unknown')})"
