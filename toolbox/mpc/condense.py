"""The real-time-iteration QP condensed onto the inputs, for a dense QP solver (DAQP).

The multiple-shooting Gauss-Newton QP of ``Ocp.qp_data`` in dw = (dx_0, du_0, ..., dx_N) has
dx_0 = 0 (the measurement) and the gaps dx_{k+1} = A_k dx_k + B_k du_k + c_k; eliminating the
states leaves a dense QP in du (N nu variables, 40 at N = 20) with the same solution:
dx_k = sum_{j<k} G_kj du_j + t_k, G_{k+1,j} = A_k G_kj, G_{j+1,j} = B_j,
t_0 = 0, t_{k+1} = A_k t_k + c_k.
With the stage blocks of J'J, [[Q_k, S_k'], [S_k, R_k]] on (dx_k, du_k), and J'r = (q_k, s_k)
(the cost's residuals are stage-separable; checked when built), the condensed Hessian is built
by the backward recursion P_N = Q_N, P_k = Q_k + A_k' P_{k+1} A_k:
H_ii = R_i + B_i' P_{i+1} B_i,  H_ij = B_i' P_{i+1} G_{i+1,j} + S_i G_ij (i > j),
g_j = s_j + S_j t_j + B_j' l_{j+1},  l_k = q_k + Q_k t_k + A_k' l_{k+1},  l_N = q_N + Q_N t_N,
O(N^2 nx^2 nu) operations instead of the O(N^3) of J_c' J_c. State bounds and the
steering-rate rows become dense general rows in du. The regularisation is added on du only.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from toolbox.mpc.ocp import NREF, REGULARIZATION, Ocp


@dataclass(frozen=True)
class CondensedQp:
    """Two SX functions around a dense QP solver:
    ``data(w, x0, ref, theta) -> (h, g, a, lba, uba, lbx, ubx, lin)`` (lin: the A_k, B_k,
    c_k that ``expand`` needs; theta: ``theta()``, the design's numbers) and
    ``expand(w, x0, lin, du) -> (w_next, step)``. Neither holds a number of the design, so
    a compiled copy serves every design of the same structure."""

    ocp: Ocp

    @property
    def n(self) -> int:
        """Number of condensed variables (N nu)."""
        return self.ocp.horizon * self.ocp.nu

    @cached_property
    def state_rows(self) -> tuple[tuple[int, int, float, float], ...]:
        """(stage k >= 1, state component, lower, upper) of every finite state bound."""
        lo, hi = self.ocp.bounds()
        rows = []
        for k in range(1, self.ocp.horizon + 1):
            xi = self.ocp.x_index(k)
            for comp in range(self.ocp.nx):
                a, b = lo[xi.start + comp], hi[xi.start + comp]
                if math.isfinite(a) or math.isfinite(b):
                    rows.append((k, comp, float(a), float(b)))
        return tuple(rows)

    @cached_property
    def bounded_states(self) -> tuple[int, ...]:
        """State components with a finite bound (the same at every stage k >= 1)."""
        return tuple(sorted({comp for _, comp, _, _ in self.state_rows}))

    def theta(self) -> np.ndarray:
        """Every number of the design that the QP data use, an input of ``data`` so that one
        compiled function serves every design of the same structure: nominal parameters,
        period, stage and terminal weights, input bounds, state bounds, steering-rate band."""
        ocp, s = self.ocp, self.ocp.settings
        wt, term = s.weights, s.terminal
        lo, hi = ocp.bounds()
        u0 = ocp.u_index(0)
        x1 = ocp.x_index(1)
        band = ocp.rate_limit * s.period if ocp.ng else 0.0
        return np.concatenate([
            ocp.param_vector(), [s.period],
            [wt.position, wt.speed, wt.omega, wt.torque, wt.steering, wt.steering_rate],
            [term.position, term.speed, term.omega], lo[u0], hi[u0],
            [lo[x1.start + c] for c in self.bounded_states],
            [hi[x1.start + c] for c in self.bounded_states], [band]]).astype(float)

    def _symbols(self, theta):
        """Split the symbolic ``theta`` as ``theta()`` lays it out."""
        ocp = self.ocp
        n_p = len(ocp.param_vector())
        nu, nb = ocp.nu, len(self.bounded_states)
        parts, at = [], 0
        for size in (n_p, 1, 6, 3, nu, nu, nb, nb, 1):
            parts.append(theta[at:at + size])
            at += size
        p, period, wv, tv, u_lo, u_hi, x_lo, x_hi, band = parts
        weights = dataclasses.replace(ocp.settings.weights, **{
            k: wv[i] for i, k in enumerate(("position", "speed", "omega", "torque",
                                            "steering", "steering_rate"))})
        terminal = dataclasses.replace(ocp.settings.terminal, **{
            k: tv[i] for i, k in enumerate(("position", "speed", "omega"))})
        return p, period, weights, terminal, u_lo, u_hi, x_lo, x_hi, band

    @cached_property
    def residuals(self) -> ca.Function:
        """(w, ref, theta) -> r: ``Ocp.residuals`` with the weights and the period taken from
        ``theta``, one SX function for the condensing and the line search's merit (a call
        with SX arguments inlines the same operations)."""
        ocp = self.ocp
        w = ca.SX.sym("w", ocp.nw)
        ref = ca.SX.sym("ref", NREF * (ocp.horizon + 1))
        theta = ca.SX.sym("theta", len(self.theta()))
        _, period, weights, terminal = self._symbols(theta)[:4]
        return ca.Function("mpc_residuals", [w, ref, theta],
                           [ocp.residuals(w, ref, weights, terminal, period)],
                           ["w", "ref", "theta"], ["r"])

    @cached_property
    def data(self) -> ca.Function:
        """One SX function: the model's linearisation at every stage, then the condensing
        (``_condense``), inlined: the expansion of ``data_definition``. (Mapping the stage
        function instead, a loop in C, compiled no faster and ran slower: measured.)"""
        return self.data_definition.expand()

    @cached_property
    def data_definition(self) -> ca.Function:
        """``data`` as an MX function: its matrix operations as MX nodes, its per-element
        parts (the model's linearisation, J'J, the regularisation) as SX functions it calls.
        Its expansion holds the operations of the SX function built directly (a test
        compares the serialisations); it builds in less time and serialises in a fifth to a
        third of the bytes, and the disk cache keys the compiled ``data`` by it
        (``compiled.cached_path``), so a cached build never expands it."""
        ocp = self.ocp
        n_stage, nx = ocp.horizon, ocp.nx
        w = ca.MX.sym("w", ocp.nw)
        x0 = ca.MX.sym("x0", nx)
        ref = ca.MX.sym("ref", NREF * (n_stage + 1))
        theta = ca.MX.sym("theta", len(self.theta()))
        p, period = self._symbols(theta)[:2]
        w0 = ca.vertcat(x0, w[nx:])
        model = self._model()
        lins = [model(w0[ocp.x_index(k)], w0[ocp.u_index(k)], p, period)
                for k in range(n_stage)]
        outs = self._condense(w, x0, ref, theta, *[ca.vertcat(*[ca.vec(lin[i]) for lin in lins])
                                                    for i in range(3)])
        return ca.Function("condensed_qp_data", [w, x0, ref, theta], outs,
                           ["w", "x0", "ref", "theta"],
                           ["h", "g", "a", "lba", "uba", "lbx", "ubx", "lin"])

    @cached_property
    def _condense(self) -> ca.Function:
        """(w, x0, ref, theta, A_k, B_k, F(x_k, u_k) stacked) -> the condensed QP data; one
        MX function of the stage blocks, the recursions unrolled (about 12 000 operations
        at N = 20 once expanded)."""
        ocp = self.ocp
        n_stage, nx, nu = ocp.horizon, ocp.nx, ocp.nu
        w = ca.MX.sym("w", ocp.nw)
        x0 = ca.MX.sym("x0", nx)
        ref = ca.MX.sym("ref", NREF * (n_stage + 1))
        theta = ca.MX.sym("theta", len(self.theta()))
        a_in = ca.MX.sym("a", nx * nx * n_stage)
        b_in = ca.MX.sym("b", nx * nu * n_stage)
        f_in = ca.MX.sym("f", nx * n_stage)
        u_lo, u_hi, x_lo, x_hi, band = self._symbols(theta)[4:]
        w0 = ca.vertcat(x0, w[nx:])
        hess, grad = self._gauss_newton()(w0, ref, theta)
        xs = [w0[ocp.x_index(k)] for k in range(n_stage + 1)]
        us = [w0[ocp.u_index(k)] for k in range(n_stage)]
        xi = [ocp.x_index(k) for k in range(n_stage + 1)]
        ui = [ocp.u_index(k) for k in range(n_stage)]
        q_blk = [hess[xi[k], xi[k]] for k in range(n_stage + 1)]
        s_blk = [hess[ui[k], xi[k]] for k in range(n_stage)]
        r_blk = [hess[ui[k], ui[k]] for k in range(n_stage)]
        qv = [grad[xi[k]] for k in range(n_stage + 1)]
        sv = [grad[ui[k]] for k in range(n_stage)]
        a_m = [ca.reshape(a_in[k * nx * nx:(k + 1) * nx * nx], nx, nx) for k in range(n_stage)]
        b_m = [ca.reshape(b_in[k * nx * nu:(k + 1) * nx * nu], nx, nu) for k in range(n_stage)]
        c_v = [f_in[k * nx:(k + 1) * nx] - xs[k + 1] for k in range(n_stage)]
        # forward: G_kj (j < k) side by side in g_row[k] = [G_k0, ..., G_k,k-1] (nx x k nu)
        # and t_k. One product A_k [G_k0, ..., t_k] per stage instead of one per block: a
        # product is computed column by column, so the operations are the same
        g_row = [ca.MX(nx, 0)]
        t = [ca.MX.zeros(nx, 1)]
        for k in range(n_stage):
            prod = ca.mtimes(a_m[k], ca.horzcat(g_row[k], t[k]))
            g_row.append(ca.horzcat(prod[:, :k * nu], b_m[k]))
            t.append(prod[:, k * nu:] + c_v[k])
        # backward: P_k and l_k (A_k' [P_{k+1} A_k, l_{k+1}]: one product, column by column)
        p_m: list = [None] * (n_stage + 1)
        lam: list = [None] * (n_stage + 1)
        p_m[n_stage] = q_blk[n_stage]
        lam[n_stage] = qv[n_stage] + ca.mtimes(q_blk[n_stage], t[n_stage])
        for k in range(n_stage - 1, 0, -1):
            at = ca.mtimes(a_m[k].T, ca.horzcat(ca.mtimes(p_m[k + 1], a_m[k]), lam[k + 1]))
            p_m[k] = q_blk[k] + at[:, :nx]
            lam[k] = qv[k] + ca.mtimes(q_blk[k], t[k]) + at[:, nx:]
        blocks = [[ca.MX.zeros(nu, nu) for _ in range(n_stage)] for _ in range(n_stage)]
        grads = []
        for i in range(n_stage):
            # B_i' [P_{i+1}, l_{i+1}]; B_i' P_{i+1} [G_{i+1,0}, ..., B_i]; S_i [G_i0, ..., t_i]
            bt = ca.mtimes(b_m[i].T, ca.horzcat(p_m[i + 1], lam[i + 1]))
            pg = ca.mtimes(bt[:, :nx], g_row[i + 1])
            sg = ca.mtimes(s_blk[i], ca.horzcat(g_row[i], t[i]))
            blocks[i][i] = r_blk[i] + pg[:, i * nu:]
            if i:  # [H_i0, ..., H_i,i-1]
                row = pg[:, :i * nu] + sg[:, :i * nu]
                for j in range(i):
                    h_ij = row[:, j * nu:(j + 1) * nu]
                    blocks[i][j] = h_ij
                    blocks[j][i] = h_ij.T
            grads.append(sv[i] + sg[:, i * nu:] + bt[:, nx:])
        h = _regularised(ca.blockcat(blocks))
        g = ca.vertcat(*grads)
        # general rows, dense in du: finite state bounds, steering-rate rows
        rows, lo, hi = [], [], []
        for k, comp, _, _ in self.state_rows:
            coeff = [g_row[k][comp, :]] + [ca.MX.zeros(1, nu) for _ in range(k, n_stage)]
            rows.append(ca.horzcat(*coeff))
            value = xs[k][comp] + t[k][comp]
            which = self.bounded_states.index(comp)
            lo.append(x_lo[which] - value)
            hi.append(x_hi[which] - value)
        if ocp.ng:
            for k in range(n_stage):  # du_k[1] - dx_k[4], dx_k = sum_j G_kj du_j + t_k
                coeff = [-g_row[k][4, :], ca.MX(ca.DM([[0.0, 1.0]]))]
                coeff += [ca.MX.zeros(1, nu) for _ in range(k + 1, n_stage)]
                rows.append(ca.horzcat(*coeff))
                value = us[k][1] - xs[k][4] - t[k][4]
                lo.append(-band - value)
                hi.append(band - value)
        a_rows = ca.densify(ca.vertcat(*rows)) if rows else ca.MX(0, self.n)
        lba = ca.vertcat(*lo) if lo else ca.MX(0, 1)
        uba = ca.vertcat(*hi) if hi else ca.MX(0, 1)
        u_now = ca.vertcat(*us)
        lin = ca.vertcat(*[ca.vec(m) for m in a_m + b_m + c_v])
        return ca.Function(
            "condense", [w, x0, ref, theta, a_in, b_in, f_in],
            [h, g, a_rows, lba, uba, ca.repmat(u_lo, n_stage) - u_now,
             ca.repmat(u_hi, n_stage) - u_now, lin])

    def _gauss_newton(self) -> ca.Function:
        """(w, ref, theta) -> (J'J, J'r) of the residuals, one SX function."""
        ocp = self.ocp
        wl = ca.SX.sym("wl", ocp.nw)
        ref = ca.SX.sym("ref", NREF * (ocp.horizon + 1))
        theta = ca.SX.sym("theta", len(self.theta()))
        r_sym = self.residuals(wl, ref, theta)
        jac_sym = ca.jacobian(r_sym, wl)
        _check_stage_separable(ocp, jac_sym.sparsity())
        return ca.Function("jtj", [wl, ref, theta], [ca.mtimes(jac_sym.T, jac_sym),
                                                     ca.mtimes(jac_sym.T, r_sym)])

    def _model(self) -> ca.Function:
        """(x, u, p, period) -> (A, B, F(x, u)) of the prediction model over one sample."""
        x = ca.SX.sym("x", self.ocp.nx)
        u = ca.SX.sym("u", self.ocp.nu)
        p = ca.SX.sym("p", len(self.ocp.param_vector()))
        period = ca.SX.sym("period")
        f = self.ocp.model(x, u, p, period)
        return ca.Function("model", [x, u, p, period],
                           [ca.jacobian(f, x), ca.jacobian(f, u), f])

    @cached_property
    def expand(self) -> ca.Function:
        """(w, x0, lin, du) -> (w0 + dw, |dw|_inf): the states' steps by the linear gaps."""
        ocp = self.ocp
        n_stage, nx, nu = ocp.horizon, ocp.nx, ocp.nu
        w = ca.SX.sym("w", ocp.nw)
        x0 = ca.SX.sym("x0", nx)
        lin = ca.SX.sym("lin", self.data_definition.size1_out(7))
        du = ca.SX.sym("du", self.n)
        a_size, b_size = nx * nx, nx * nu
        off_b, off_c = n_stage * a_size, n_stage * (a_size + b_size)
        dx = ca.SX.zeros(nx, 1)
        parts = [dx]
        for k in range(n_stage):
            a_k = ca.reshape(lin[k * a_size:(k + 1) * a_size], nx, nx)
            b_k = ca.reshape(lin[off_b + k * b_size:off_b + (k + 1) * b_size], nx, nu)
            c_k = lin[off_c + k * nx:off_c + (k + 1) * nx]
            du_k = du[k * nu:(k + 1) * nu]
            dx = ca.mtimes(a_k, dx) + ca.mtimes(b_k, du_k) + c_k
            parts += [du_k, dx]
        dw = ca.vertcat(*parts)
        w0 = ca.vertcat(x0, w[nx:])
        return ca.Function("condensed_expand", [w, x0, lin, du], [w0 + dw, ca.norm_inf(dw)],
                           ["w", "x0", "lin", "du"], ["w_next", "step"])


def _regularised(blocks: ca.MX) -> ca.MX:
    """densify(blocks + REGULARIZATION I) through an SX function: as an MX sum the constant
    would come first, (1e-8 + H_ii) where the directly built function has (H_ii + 1e-8): the
    same numbers, not the same serialisation."""
    hb = ca.SX.sym("hb", blocks.sparsity())
    n = blocks.size1()
    return ca.Function("regularised", [hb], [ca.densify(hb + REGULARIZATION * ca.SX.eye(n))]
                       )(blocks)


def _check_stage_separable(ocp: Ocp, jac: ca.Sparsity) -> None:
    """The condensing assumes every residual row touches one stage's (x_k, u_k) only."""
    stage = ocp.nx + ocp.nu
    touched: dict[int, set[int]] = {}
    for r, c in zip(jac.row(), jac.get_col(), strict=True):
        touched.setdefault(r, set()).add(min(c // stage, ocp.horizon))
    if any(len(s) > 1 for s in touched.values()):
        raise AssertionError("condensing needs stage-separable residuals")
