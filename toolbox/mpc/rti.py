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

from toolbox.mpc.compiling import announce_first_build, cached_compile
from toolbox.mpc.condense import CondensedQp
from toolbox.mpc.linesearch import LineSearch
from toolbox.mpc.ocp import NREF, Ocp

# "speed_abs" suits one QP per sample (measured: "speed", "balance" and "robust" stopped at
# their iteration limit on near-degenerate QPs of a cold start, "speed_abs" did not)
HPIPM_OPTIONS = {"mode": "speed_abs", "iter_max": 50}


@dataclass(frozen=True)
class SolveOutcome:
    """The new decision vector and how the solve went (time in s, wall clock).

    ``converged``: the last iteration's QP step moved the first input (the command) by at
    most ``convergence_tol`` of its range (RTI), or the NLP solver
    reported success (and, with full steps, the new plan's shooting gaps are below
    ``GAP_TOL``); ``first_input_change``: that move, as a fraction of the input's range
    (nan: not known);
    ``alpha``: the last line-search step length."""

    w: np.ndarray
    ok: bool
    status: str
    iterations: int
    solve_time: float
    qp_iterations: int = 0
    converged: bool = True
    first_input_change: float = float("nan")
    alpha: float = 1.0
    kkt: float = float("nan")


TEST_STAGES = 1  # inputs that enter the iteration's stopping test: the command
OUTPUTS = ("w_next", "step", "qp_cost", "lam_a", "lam_x", "total", "alpha", "descent",
           "change", "gap", "kkt", "excess")
GAP_TOL = 1e-3  # largest shooting gap / state-bound excess (m, rad, m/s, rad/s) of a converged plan


class RtiSolver:
    """Real-time iteration on ``ocp``: per call, Gauss-Newton QP steps from the warm start,
    each globalised by ``linesearch.LineSearch`` (unless ``line_search`` is off), repeated
    while the first input still moves by more than ``tol`` of its range, up to
    ``max_iterations`` and within ``budget`` seconds. The QP data, the QP solver and the line
    search are ONE CasADi function called through ``Function.buffer()``. The test is on the
    QP's step on the first input (the command to apply), before the step length: a cycling
    Gauss-Newton iteration moves it by its whole range, a converging one by little."""

    def __init__(self, ocp: Ocp, qp_solver: str = "hpipm", hpipm: dict | None = None,
                 jit: bool = False, line_search: bool = False, max_iterations: int = 1,
                 tol: float = 0.05, budget: float = math.inf, jit_required: bool = True
                 ) -> None:
        self.ocp = ocp
        n = ocp.horizon
        # one CondensedQp for the announcement, the step and the line search (its theta
        # layout and residuals), so that each of its functions is built once
        shared = CondensedQp(ocp)
        ls = _LineSearchParts(ocp, jit, jit_required, shared) if line_search else None
        cq = shared if qp_solver == "daqp" else None
        if jit:
            announce_first_build(_jit_functions(ocp, qp_solver, ls, cq))
        if ls is not None:
            ls.build()
        if cq is not None:
            self.function = _condensed_step(ocp, jit, ls, jit_required, cq)
        else:
            self.function = _sparse_step(ocp, qp_solver, hpipm, jit, ls, jit_required)
        self.max_iterations = max_iterations
        self.tol = tol
        self.budget = budget
        self._w = np.zeros(ocp.nw)
        self._x0 = np.zeros(ocp.nx)
        self._ref = np.zeros(NREF * (n + 1))
        self._out = [np.zeros(self.function.size1_out(i)) for i in range(len(OUTPUTS))]
        (self._w_next, self._step, _, _, _, self._total, self._alpha, self._descent,
         self._change,
         self._gap, self._kkt, self._excess) = self._out
        self._buffer, self._eval = self.function.buffer()
        for i, arr in enumerate((self._w, self._x0, self._ref)):
            self._buffer.set_arg(i, memoryview(arr))
        for i, arr in enumerate(self._out):
            self._buffer.set_res(i, memoryview(arr))

    def solve(self, w_guess: np.ndarray, x0: np.ndarray, ref: np.ndarray) -> SolveOutcome:
        start = time.perf_counter()
        # a NaN measurement: no QP to solve (CasADi would raise on the NaN bounds); x0 @ x0
        # is NaN or inf if any entry is (or overflows, which no state of a robot does), at a
        # fifth of the cost of np.sum
        if not math.isfinite(x0 @ x0):
            return SolveOutcome(np.full(self.ocp.nw, np.nan), False, "non_finite", 1,
                                time.perf_counter() - start, converged=False)
        self._w[:] = w_guess
        self._x0[:] = x0
        self._ref[:] = ref
        qp_iterations = 0
        change = math.nan
        settled = False
        for it in range(1, self.max_iterations + 1):
            try:
                self._eval()
            except RuntimeError as exc:
                # CasADi's QP interfaces reject ill-posed data (NaN, lbx > ubx) by raising
                last = (str(exc).strip().splitlines() or ["?"])[-1][:120]
                return SolveOutcome(np.full(self.ocp.nw, np.nan), False,
                                    f"qp_failed ({last})", it, time.perf_counter() - start,
                                    converged=False)
            stats = self._buffer.stats()
            qp_iterations += int(stats.get("iter_count", 0))
            # the sum of w_next (an output) is finite only if every entry is: NaN and inf
            # propagate through it
            if not (bool(stats.get("success", False)) and math.isfinite(self._total[0])):
                return SolveOutcome(self._w_next.copy(), False,
                                    _status_text(stats, self._w_next), it,
                                    time.perf_counter() - start, qp_iterations, False)
            change = float(self._change[0])
            self._w[:] = self._w_next
            if change <= self.tol and self._gap[0] <= GAP_TOL:
                settled = True
                if self._converged():
                    break
            if time.perf_counter() - start > self.budget:
                break
        # converged: ``_converged`` (the KKT and merit tests), not only the first input settled
        kkt = float(self._kkt[0])
        converged = settled and self._converged()
        status = "solved" if settled else "not_converged"
        return SolveOutcome(self._w_next.copy(), True, status, it,
                            time.perf_counter() - start, qp_iterations, converged, change,
                            float(self._alpha[0]), kkt)


    def _converged(self) -> bool:
        """The last iteration's KKT test and merit test: the QP at the plan (whose solution
        is zero exactly at a KKT point of the NLP: stationarity with the QP's multipliers,
        primal feasibility, complementarity) moves no input of any stage by more than
        ``tol`` of its range, the plan has no gap and keeps its state bounds, and the line
        search took the full step as a descent of the merit."""
        return bool(self._kkt[0] <= self.tol and self._excess[0] <= GAP_TOL
                    and self._descent[0] == 1.0 and self._alpha[0] == 1.0)


class _LineSearchParts:
    """The line search's two SX functions, compiled under ``jit``, and their MX composition."""

    def __init__(self, ocp: Ocp, jit: bool, required: bool,
                 condensed: CondensedQp | None = None) -> None:
        self.search = LineSearch(ocp, condensed)
        self.jit = jit
        self.required = required
        self.full: ca.Function | None = None
        self.shorter: ca.Function | None = None

    def functions(self) -> list[ca.Function]:
        return self.search.functions()

    def build(self) -> None:
        if self.jit:  # keyed by the MX definitions: the SX expansions are built on a miss
            s = self.search
            self.full = cached_compile(s.full_definition, required=self.required,
                                       announce=False, expand=True)
            self.shorter = cached_compile(s.shorter_definition, required=self.required,
                                          announce=False, expand=True)
        else:
            self.full, self.shorter = self.search.full, self.search.shorter

    def __call__(self, w, x0, ref, du, theta):
        return self.search.step(w, x0, ref, du, theta, self.full, self.shorter)


def _jit_functions(ocp: Ocp, qp_solver: str, ls: _LineSearchParts | None,
                   cq: CondensedQp | None = None) -> list[tuple[ca.Function, str, bool]]:
    """The functions that ``jit`` compiles, with their optimisation levels and whether
    their expansion is compiled (``cq``: the condensing the step will use, so that it is
    built once)."""
    if qp_solver == "daqp":
        cq = cq if cq is not None else CondensedQp(ocp)
        out = [(cq.data_definition, "-O1", True), (cq.expand, "-O1", False)]
    else:
        out = [(ocp.qp_data, "-O2", False)]
    return out + ([(f, "-O1", True) for f in ls.functions()] if ls is not None else [])


def _finish(ocp: Ocp, w, x0, ref, w_full, dw_norm, du, cost, lam_a, lam_x, ls, theta
            ) -> ca.Function:
    """The step function's outputs: the QP step (or its line-searched fraction)."""
    if ls is not None:
        w_next, alpha, descent = ls(w, x0, ref, du, theta)
        gap = ca.MX(0.0)  # the line search's plans are rollouts: no gaps
    else:
        w_next, alpha, descent = w_full, ca.MX(1.0), ca.MX(1.0)
        # full steps: a cycling iteration may repeat its inputs while its states jump
        ws = ca.SX.sym("w", ocp.nw)
        rows = ocp.constraints(ws)
        stage = ocp.nx + ocp.ng
        gaps = ca.vertcat(*[rows[k * stage:k * stage + ocp.nx] for k in range(ocp.horizon)])
        gap = ca.Function("shooting_gap", [ws], [ca.norm_inf(gaps)])(w_full)
    # the convergence test: the QP's full step on the first input(s) (the command), as a
    # fraction of each input's range (computed here: numpy on the result costs more)
    du0 = du[0:TEST_STAGES * ocp.nu] if ocp.horizon >= TEST_STAGES else du
    change = ca.mmax(ca.fabs(du0) * ca.DM(_inverse_ranges(ocp)))
    # the KKT residual, scaled: the QP's step on every input of the plan / its range
    kkt = ca.mmax(ca.fabs(du) * ca.DM(np.tile(_inverse_ranges(ocp)[:ocp.nu], ocp.horizon)))
    lo, hi = ocp.bounds()
    lo[:ocp.nx], hi[:ocp.nx] = -np.inf, np.inf  # x_0 is the measurement
    finite_lo, finite_hi = np.where(np.isfinite(lo), lo, -1e300), np.where(np.isfinite(hi), hi,
                                                                             1e300)
    excess = ca.mmax(ca.fmax(ca.fmax(w_next - ca.DM(finite_hi), ca.DM(finite_lo) - w_next), 0))
    return ca.Function("rti_step", [w, x0, ref],
                       [w_next, dw_norm, cost, lam_a, lam_x, ca.sum1(w_next), alpha, descent,
                        change, gap, kkt, excess], ["w", "x0", "ref"], list(OUTPUTS))


def _inverse_ranges(ocp: Ocp) -> np.ndarray:
    """1 / (upper - lower) of the inputs that enter the convergence test (0: unbounded)."""
    lo, hi = ocp.bounds()
    u0 = ocp.u_index(0)
    span = hi[u0] - lo[u0]
    inv = np.where(np.isfinite(span) & (span > 0), 1.0 / np.where(span > 0, span, 1.0), 0.0)
    return np.tile(inv, min(TEST_STAGES, ocp.horizon))


def _condensed_step(ocp: Ocp, jit: bool, ls: _LineSearchParts | None = None,
                    required: bool = True, cq: CondensedQp | None = None) -> ca.Function:
    """QP data condensed onto the inputs (``condense.py``), DAQP, the states expanded."""
    cq = cq if cq is not None else CondensedQp(ocp)
    if jit:  # keyed by the MX definition of the data: expanded on a cache miss only
        data = cached_compile(cq.data_definition, required=required, announce=False,
                              expand=True)
        expand = cached_compile(cq.expand, required=required, announce=False)
    else:
        data, expand = cq.data, cq.expand
    qp = {"h": data.sparsity_out("h"), "a": data.sparsity_out("a")}
    conic = ca.conic("mpc_qp", "daqp", qp, {"error_on_fail": False})
    w = ca.MX.sym("w", ocp.nw)
    x0 = ca.MX.sym("x0", ocp.nx)
    ref = ca.MX.sym("ref", NREF * (ocp.horizon + 1))
    theta = ca.DM(cq.theta())
    h, g, a, lba, uba, lbx, ubx, lin = data(w, x0, ref, theta)
    sol = conic(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
    w_next, step = expand(w, x0, lin, sol["x"])
    return _finish(ocp, w, x0, ref, w_next, step, sol["x"], sol["cost"], sol["lam_a"],
                   sol["lam_x"], ls, theta)


def _sparse_step(ocp: Ocp, qp_solver: str, hpipm: dict | None, jit: bool,
                 ls: _LineSearchParts | None = None, required: bool = True) -> ca.Function:
    """The stage-ordered multiple-shooting QP, HPIPM or qrqp."""
    data = cached_compile(ocp.qp_data, "-O2", required, announce=False) if jit \
        else ocp.qp_data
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
    du = ca.vertcat(*[dw[ocp.u_index(k)] for k in range(n)])
    # every output of the QP solver is an output here: an output left unused is a null
    # pointer that the HPIPM interface of CasADi 3.8.2 writes into (segmentation fault)
    return _finish(ocp, w, x0, ref, w0 + dw, ca.norm_inf(dw), du, sol["cost"], sol["lam_a"],
                   sol["lam_x"], ls, ca.DM(CondensedQp(ocp).theta()))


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
        # sqpmethod (CasADi 3.8.2) reports success = False with return_status
        # "Solve_Succeeded" when the warm start is optimal already (0 iterations)
        ok = (bool(stats.get("success", False))
              or stats.get("return_status") == "Solve_Succeeded") \
            and bool(np.all(np.isfinite(w)))
        if ok:
            self._lam_x = np.asarray(sol["lam_x"]).ravel()
            self._lam_g = np.asarray(sol["lam_g"]).ravel()
        elapsed = time.perf_counter() - start
        return SolveOutcome(w, ok, str(stats.get("return_status", "unknown")),
                            int(stats.get("iter_count", 0)), elapsed, converged=ok)


def make_solver(ocp: Ocp, samples: float = math.inf) -> RtiSolver | NlpSolver:
    """The solver the settings ask for ("auto" choices resolved here; ``samples``: how many
    the run will take, for ``jit = "auto"``)."""
    s = ocp.settings
    if s.solver == "rti":
        return RtiSolver(ocp, s.resolved_qp_solver(), jit=s.resolved_jit(samples),
                         line_search=s.line_search, max_iterations=s.iteration_cap,
                         tol=s.convergence_tol,
                         budget=s.budget * s.period if s.deadline == "enforced" else math.inf,
                         jit_required=s.jit is True)
    return NlpSolver(ocp, "ipopt" if s.solver == "ipopt" else "sqpmethod", s.iteration_cap)


def _status_text(stats: dict, w: np.ndarray) -> str:
    if not np.all(np.isfinite(w)):
        return "non_finite"
    return f"qp_failed ({stats.get('return_status', 'unknown')})"
