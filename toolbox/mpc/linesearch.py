"""Globalisation of the real-time iteration: a line search on the nonlinear rollout.

A full Gauss-Newton step can cycle instead of converging: measured on a TurtleBot3-like robot
(fast yaw, speed and yaw-rate bounds), iterating full steps at one state alternated between
two plans with omega at +2.84 and at -2.84 rad/s over the whole horizon, for ever. Here the
QP's input step du is tried at the step lengths ``ALPHAS``; for each, the inputs u + alpha du
are rolled out through the nonlinear prediction model from the measured state (so the
candidate plan has no gaps), and scored by the exact-penalty merit
    phi = 0.5 |r(w)|^2 + PENALTY * (sum of state-bound and steering-rate excesses),
the L1 penalty being exact for multipliers below PENALTY (a larger excess always costs more
than any cost it saves). The full step is tried first and
taken when it lowers the merit of the current plan's rollout (most samples: then only two
rollouts are computed); otherwise the halved steps are tried, the longest one that lowers
the merit wins (backtracking), and if none does the shortest is taken and the iteration
reports ``descent = 0``. Both parts are SX functions of numbers-free inputs (``theta`` as in
``condense.py``), compiled with the QP data under ``jit``; the second runs only when the
first rejects the full step (a CasADi conditional in the step function).

Construction: the rollout and its merit are one SX function of the step length (``merit``),
built once; each part is an MX function calling it at its step lengths (``*_definition``),
and the part itself is that function's expansion, every call inlined with its alpha folded as
a constant (the same operations, in the same order, as building each rollout anew: a test
compares the serialisations). The disk cache keys the compiled parts by their definitions,
which serialise a third to a half of the bytes of the expansions (``compiled.cached_path``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca

from toolbox.mpc.condense import CondensedQp
from toolbox.mpc.ocp import NREF, Ocp

ALPHAS = (1.0, 0.5, 0.25, 0.125)
PENALTY = 1e4  # per unit of excess (m/s, rad/s, rad per sample)


@dataclass(frozen=True)
class LineSearch:
    """``full(w, x0, ref, du, theta) -> (w_full, phi_full, phi_base)`` (phi_base: the merit
    of the current inputs' rollout, with the rounding allowance) and
    ``shorter(w, x0, ref, du, theta, phi_base) -> (w_next, alpha, descent)`` (the steps
    after the full one); ``step`` composes them."""

    ocp: Ocp
    condensed: CondensedQp | None = None  # theta's layout and the residuals; shared if given

    @cached_property
    def _condensed(self) -> CondensedQp:
        return CondensedQp(self.ocp) if self.condensed is None else self.condensed

    @cached_property
    def merit(self) -> ca.Function:
        """(w, x0, ref, du, alpha, theta) -> (w_alpha, phi): the rollout of the inputs
        u + alpha du from x0 and its merit, built once; the step lengths call it with alpha
        a number (CasADi inlines it and folds the constant as building it again with that
        number would: alpha = 1 drops the product, alpha = 0 the whole step)."""
        ocp = self.ocp
        cq = self._condensed
        n, nx, nu = ocp.horizon, ocp.nx, ocp.nu
        w = ca.SX.sym("w", ocp.nw)
        x0 = ca.SX.sym("x0", nx)
        ref = ca.SX.sym("ref", NREF * (n + 1))
        du = ca.SX.sym("du", n * nu)
        alpha = ca.SX.sym("alpha")
        theta = ca.SX.sym("theta", len(cq.theta()))
        p, period, _, _, _, _, x_lo, x_hi, band = cq._symbols(theta)
        model = ocp.model
        parts, excess = [x0], 0
        x = x0
        for k in range(n):
            u = w[ocp.u_index(k)] + alpha * du[k * nu:(k + 1) * nu]
            if ocp.ng:
                travel = u[1] - x[4]
                excess += ca.fmax(0, travel - band) + ca.fmax(0, -travel - band)
            x = model(x, u, p, period)
            parts += [u, x]
            for which, comp in enumerate(cq.bounded_states):
                excess += ca.fmax(0, x[comp] - x_hi[which]) + ca.fmax(0, x_lo[which] - x[comp])
        wa = ca.vertcat(*parts)
        r = cq.residuals(wa, ref, theta)
        return ca.Function("rti_merit", [w, x0, ref, du, alpha, theta],
                           [wa, 0.5 * ca.sumsqr(r) + PENALTY * excess],
                           ["w", "x0", "ref", "du", "alpha", "theta"], ["w_alpha", "phi"])

    def _symbols(self, mx: bool = False) -> list:
        """Symbols of (w, x0, ref, du, theta)."""
        ocp, sym = self.ocp, (ca.MX if mx else ca.SX).sym
        return [sym("w", ocp.nw), sym("x0", ocp.nx), sym("ref", NREF * (ocp.horizon + 1)),
                sym("du", ocp.horizon * ocp.nu), sym("theta", self.merit.size1_in(5))]

    @cached_property
    def full_definition(self) -> ca.Function:
        """``full`` as an MX function calling ``merit`` at alpha = 1 and 0 (its expansion,
        ``full``, is the SX function that ``jit`` compiles)."""
        w, x0, ref, du, theta = args = self._symbols(mx=True)
        wa, phi = self.merit(w, x0, ref, du, ALPHAS[0], theta)
        _, phi_zero = self.merit(w, x0, ref, du, 0.0, theta)
        return ca.Function("rti_line_search_full", args, [wa, phi, _allowance()(phi_zero)],
                           ["w", "x0", "ref", "du", "theta"], ["w_full", "phi", "phi_base"])

    @cached_property
    def shorter_definition(self) -> ca.Function:
        """``shorter`` as an MX function calling ``merit`` at the shorter steps."""
        args = self._symbols(mx=True)
        phi_base = ca.MX.sym("phi_base")
        cands = [self.merit(*args[:4], alpha, args[4]) for alpha in ALPHAS[1:]]
        best = _longest_descending(self.ocp.nw)(phi_base, *[v for cand in cands for v in cand])
        return ca.Function("rti_line_search_shorter", [*args, phi_base], best,
                           ["w", "x0", "ref", "du", "theta", "phi_base"],
                           ["w_next", "alpha", "descent"])

    @cached_property
    def full(self) -> ca.Function:
        """(w, x0, ref, du, theta) -> (w_full, phi, phi_base), one SX function."""
        return self.full_definition.expand()

    @cached_property
    def shorter(self) -> ca.Function:
        """(w, x0, ref, du, theta, phi_base) -> (w_next, alpha, descent), one SX function."""
        return self.shorter_definition.expand()

    def functions(self) -> list[ca.Function]:
        """The functions that ``jit`` compiles, as their MX definitions: the compiled code is
        their expansion (``compiled.compile_function(..., expand=True)``), the same as
        ``full`` and ``shorter``."""
        return [self.full_definition, self.shorter_definition]

    def step(self, w, x0, ref, du, theta, full: ca.Function | None = None,
             shorter: ca.Function | None = None):
        """(w_next, alpha, descent) as MX; ``full`` / ``shorter``: compiled twins. The
        shorter steps are evaluated only when the full step does not lower the merit."""
        full = self.full if full is None else full
        shorter = self.shorter if shorter is None else shorter
        w_full, phi, phi_base = full(w, x0, ref, du, theta)
        args = [ca.MX.sym(n, shorter.sparsity_in(i)) for i, n in enumerate(shorter.name_in())]
        wf = ca.MX.sym("w_full", self.ocp.nw)
        take_full = ca.Function("rti_take_full", [wf, *args], [wf, ca.MX(1.0), ca.MX(1.0)])
        try_shorter = ca.Function("rti_try_shorter", [wf, *args], shorter.call(args))
        # index 0: the full step does not descend; otherwise (1) it is taken
        switch = ca.Function.conditional("rti_line_search", [try_shorter], take_full)
        out = switch(phi < phi_base, w_full, w, x0, ref, du, theta, phi_base)
        return out[0], out[1], out[2]


def _allowance() -> ca.Function:
    """phi_base -> phi_base + rounding allowance: at a converged plan the full step's merit
    equals the base's to the last digits; a step that is no worse than that counts as a
    descent. (An SX function, so that its operations keep their order in the expansion.)"""
    phi = ca.SX.sym("phi")
    return ca.Function("merit_allowance", [phi], [phi + 1e-10 * (1 + ca.fabs(phi))])


def _longest_descending(nw: int) -> ca.Function:
    """(phi_base, w_a, phi_a for each shorter alpha) -> (w_next, alpha, descent): the longest
    step whose merit is below phi_base; none: the shortest all the same (the QP step is a
    descent direction of the model; the caller counts the sample as not converged)."""
    phi_base = ca.SX.sym("phi_base")
    args, cands = [phi_base], {}
    for alpha in ALPHAS[1:]:
        cands[alpha] = ca.SX.sym("w_a", nw), ca.SX.sym("phi_a")
        args += cands[alpha]
    short = ALPHAS[-1]
    best_w, best_a, descent = cands[short][0], ca.SX(short), ca.SX(0)
    for alpha in reversed(ALPHAS[1:]):  # shortest first: a longer descending step wins
        wa, phi = cands[alpha]
        better = phi < phi_base
        best_w = ca.if_else(better, wa, best_w)
        best_a = ca.if_else(better, alpha, best_a)
        descent = ca.if_else(better, 1, descent)
    return ca.Function("longest_descending", args, [best_w, best_a, descent])
