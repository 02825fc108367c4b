"""The MPC's SX functions built the straightforward way, op by op in Python: the construction
that ``toolbox/mpc`` used before its one-period model, rollout merit and residuals became SX
functions inlined per stage and per step length, and before its condensing multiplied a
stage's blocks side by side. Kept here as the oracle of ``test_mpc_construction.py``: the
rollout rebuilt for every step length with ``Ocp.model_step`` called on expressions, the
residuals rebuilt for every use, one residual at a time, one product per block of the
condensing.
"""

from __future__ import annotations

import math

import casadi as ca

from toolbox.mpc.condense import CondensedQp, _check_stage_separable
from toolbox.mpc.linesearch import ALPHAS, PENALTY
from toolbox.mpc.ocp import NREF, REGULARIZATION, Ocp


def _r(weight, error):
    if isinstance(weight, ca.SX | ca.MX):
        return ca.sqrt(2.0 * weight) * error
    return math.sqrt(2.0 * weight) * error


def residuals(ocp: Ocp, w, ref, weights=None, terminal=None, period=None):
    """``Ocp.residuals`` one residual at a time."""
    s = ocp.settings
    wt = s.weights if weights is None else weights
    term = s.terminal if terminal is None else terminal
    period = s.period if period is None else period
    xs = [w[ocp.x_index(k)] for k in range(ocp.horizon + 1)]
    us = [w[ocp.u_index(k)] for k in range(ocp.horizon)]
    parts = []
    for k in range(ocp.horizon + 1):
        x = xs[k]
        xr, yr, vr = ref[NREF * k], ref[NREF * k + 1], ref[NREF * k + 2]
        last = k == ocp.horizon
        wp = term.position if last else wt.position
        wv = term.speed if last else wt.speed
        parts += [_r(wp, x[0] - xr), _r(wp, x[1] - yr), _r(wv, x[3] - vr)]
        if ocp.kind == "diffdrive":
            parts.append(_r(term.omega if last else wt.omega, x[4]))
        if last:
            break
        u = us[k]
        parts += [_r(wt.torque, u[0])]
        if ocp.kind == "diffdrive":
            parts.append(_r(wt.torque, u[1]))
        else:
            parts.append(_r(wt.steering, u[1]))
            if ocp.has_previous_steering:
                parts.append(_r(wt.steering_rate, (u[1] - x[4]) / period))
    return ca.vertcat(*parts)


def qp_data(ocp: Ocp) -> ca.Function:
    """``Ocp.qp_data`` (the sparse QP of HPIPM and qrqp) with the residuals above."""
    w = ca.SX.sym("w", ocp.nw)
    x0 = ca.SX.sym("x0", ocp.nx)
    ref = ca.SX.sym("ref", NREF * (ocp.horizon + 1))
    w0 = ca.vertcat(x0, w[ocp.nx:])
    wl = ca.SX.sym("wl", ocp.nw)
    r = residuals(ocp, wl, ref)
    jac = ca.jacobian(r, wl)
    hess = ca.mtimes(jac.T, jac) + REGULARIZATION * ca.SX.eye(ocp.nw)
    grad = ca.mtimes(jac.T, r)
    c = ocp.constraints(wl)
    a = ca.jacobian(c, wl)
    lin = ca.Function("lin", [wl, ref], [hess, grad, a, c])
    h, g, a_, c_ = lin(w0, ref)
    c_lo, c_hi = ocp.constraint_bounds()
    lo, hi = ocp.bounds()
    lbx = ca.vertcat(ca.DM.zeros(ocp.nx), lo[ocp.nx:] - w0[ocp.nx:])
    ubx = ca.vertcat(ca.DM.zeros(ocp.nx), hi[ocp.nx:] - w0[ocp.nx:])
    return ca.Function(
        "qp_data", [w, x0, ref], [w0, h, g, a_, c_lo - c_, c_hi - c_, lbx, ubx],
        ["w", "x0", "ref"], ["w0", "h", "g", "a", "lba", "uba", "lbx", "ubx"])


def cost(ocp: Ocp) -> ca.Function:
    """``Ocp.cost`` with the residuals above."""
    w = ca.SX.sym("w", ocp.nw)
    ref = ca.SX.sym("ref", NREF * (ocp.horizon + 1))
    return ca.Function("cost", [w, ref], [0.5 * ca.sumsqr(residuals(ocp, w, ref))])


def _merits(ocp: Ocp, alphas: tuple[float, ...], base: bool = True):
    cq = CondensedQp(ocp)
    n, nx, nu = ocp.horizon, ocp.nx, ocp.nu
    w = ca.SX.sym("w", ocp.nw)
    x0 = ca.SX.sym("x0", nx)
    ref = ca.SX.sym("ref", NREF * (n + 1))
    du = ca.SX.sym("du", n * nu)
    theta = ca.SX.sym("theta", len(cq.theta()))
    p, period, weights, terminal, _, _, x_lo, x_hi, band = cq._symbols(theta)
    us = [w[ocp.u_index(k)] for k in range(n)]

    def merit(alpha: float):
        parts, excess = [x0], 0
        x = x0
        for k in range(n):
            u = us[k] + alpha * du[k * nu:(k + 1) * nu]
            if ocp.ng:
                travel = u[1] - x[4]
                excess += ca.fmax(0, travel - band) + ca.fmax(0, -travel - band)
            x = ocp.model_step(x, u, p, period)
            parts += [u, x]
            for which, comp in enumerate(cq.bounded_states):
                excess += ca.fmax(0, x[comp] - x_hi[which]) + ca.fmax(0, x_lo[which] - x[comp])
        wa = ca.vertcat(*parts)
        r = residuals(ocp, wa, ref, weights, terminal, period)
        return wa, 0.5 * ca.sumsqr(r) + PENALTY * excess

    if not base:
        phi_base = ca.SX.sym("phi_base")
        return [w, x0, ref, du, theta, phi_base], phi_base, {a: merit(a) for a in alphas}
    _, phi_base = merit(0.0)
    phi_base = phi_base + 1e-10 * (1 + ca.fabs(phi_base))
    return [w, x0, ref, du, theta], phi_base, {a: merit(a) for a in alphas}


def line_search_full(ocp: Ocp) -> ca.Function:
    args, phi_base, cands = _merits(ocp, ALPHAS[:1])
    wa, phi = cands[ALPHAS[0]]
    return ca.Function("rti_line_search_full", args, [wa, phi, phi_base],
                       ["w", "x0", "ref", "du", "theta"], ["w_full", "phi", "phi_base"])


def line_search_shorter(ocp: Ocp) -> ca.Function:
    args, phi_base, cands = _merits(ocp, ALPHAS[1:], base=False)
    short = ALPHAS[-1]
    best_w, best_a, descent = cands[short][0], ca.SX(short), ca.SX(0)
    for alpha in reversed(ALPHAS[1:]):
        wa, phi = cands[alpha]
        better = phi < phi_base
        best_w = ca.if_else(better, wa, best_w)
        best_a = ca.if_else(better, alpha, best_a)
        descent = ca.if_else(better, 1, descent)
    return ca.Function("rti_line_search_shorter", args, [best_w, best_a, descent],
                       ["w", "x0", "ref", "du", "theta", "phi_base"],
                       ["w_next", "alpha", "descent"])


def _model(ocp: Ocp) -> ca.Function:
    x = ca.SX.sym("x", ocp.nx)
    u = ca.SX.sym("u", ocp.nu)
    p = ca.SX.sym("p", len(ocp.param_vector()))
    period = ca.SX.sym("period")
    f = ocp.model_step(x, u, p, period)
    return ca.Function("model", [x, u, p, period], [ca.jacobian(f, x), ca.jacobian(f, u), f])


def _condense(cq: CondensedQp) -> ca.Function:
    ocp = cq.ocp
    n_stage, nx, nu = ocp.horizon, ocp.nx, ocp.nu
    w = ca.SX.sym("w", ocp.nw)
    x0 = ca.SX.sym("x0", nx)
    ref = ca.SX.sym("ref", NREF * (n_stage + 1))
    theta = ca.SX.sym("theta", len(cq.theta()))
    a_in = ca.SX.sym("a", nx * nx * n_stage)
    b_in = ca.SX.sym("b", nx * nu * n_stage)
    f_in = ca.SX.sym("f", nx * n_stage)
    _, period, weights, terminal, u_lo, u_hi, x_lo, x_hi, band = cq._symbols(theta)
    w0 = ca.vertcat(x0, w[nx:])
    wl = ca.SX.sym("wl", ocp.nw)
    r_sym = residuals(ocp, wl, ref, weights, terminal, period)
    jac_sym = ca.jacobian(r_sym, wl)
    _check_stage_separable(ocp, jac_sym.sparsity())
    jtj = ca.Function("jtj", [wl, ref, theta], [ca.mtimes(jac_sym.T, jac_sym),
                                                ca.mtimes(jac_sym.T, r_sym)])
    hess, grad = jtj(w0, ref, theta)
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
    g_blk: list[list] = [[] for _ in range(n_stage + 1)]
    t = [ca.SX.zeros(nx, 1)]
    for k in range(n_stage):
        g_blk[k + 1] = [ca.mtimes(a_m[k], g_kj) for g_kj in g_blk[k]] + [b_m[k]]
        t.append(ca.mtimes(a_m[k], t[k]) + c_v[k])
    p_m: list = [None] * (n_stage + 1)
    lam: list = [None] * (n_stage + 1)
    p_m[n_stage] = q_blk[n_stage]
    lam[n_stage] = qv[n_stage] + ca.mtimes(q_blk[n_stage], t[n_stage])
    for k in range(n_stage - 1, 0, -1):
        p_m[k] = q_blk[k] + ca.mtimes(a_m[k].T, ca.mtimes(p_m[k + 1], a_m[k]))
        lam[k] = qv[k] + ca.mtimes(q_blk[k], t[k]) + ca.mtimes(a_m[k].T, lam[k + 1])
    blocks = [[ca.SX.zeros(nu, nu) for _ in range(n_stage)] for _ in range(n_stage)]
    grads = []
    for i in range(n_stage):
        bp = ca.mtimes(b_m[i].T, p_m[i + 1])
        blocks[i][i] = r_blk[i] + ca.mtimes(bp, b_m[i])
        for j in range(i):
            h_ij = ca.mtimes(bp, g_blk[i + 1][j]) + ca.mtimes(s_blk[i], g_blk[i][j])
            blocks[i][j] = h_ij
            blocks[j][i] = h_ij.T
        grads.append(sv[i] + ca.mtimes(s_blk[i], t[i]) + ca.mtimes(b_m[i].T, lam[i + 1]))
    h = ca.densify(ca.blockcat(blocks) + REGULARIZATION * ca.SX.eye(cq.n))
    g = ca.vertcat(*grads)
    rows, lo, hi = [], [], []
    for k, comp, _, _ in cq.state_rows:
        coeff = [g_blk[k][j][comp, :] for j in range(k)]
        coeff += [ca.SX.zeros(1, nu) for _ in range(k, n_stage)]
        rows.append(ca.horzcat(*coeff))
        value = xs[k][comp] + t[k][comp]
        which = cq.bounded_states.index(comp)
        lo.append(x_lo[which] - value)
        hi.append(x_hi[which] - value)
    if ocp.ng:
        for k in range(n_stage):
            coeff = [-g_blk[k][j][4, :] for j in range(k)]
            coeff.append(ca.SX(ca.DM([[0.0, 1.0]])))
            coeff += [ca.SX.zeros(1, nu) for _ in range(k + 1, n_stage)]
            rows.append(ca.horzcat(*coeff))
            value = us[k][1] - xs[k][4] - t[k][4]
            lo.append(-band - value)
            hi.append(band - value)
    a_rows = ca.densify(ca.vertcat(*rows)) if rows else ca.SX(0, cq.n)
    lba = ca.vertcat(*lo) if lo else ca.SX(0, 1)
    uba = ca.vertcat(*hi) if hi else ca.SX(0, 1)
    u_now = ca.vertcat(*us)
    lin = ca.vertcat(*[ca.vec(m) for m in a_m + b_m + c_v])
    return ca.Function(
        "condense", [w, x0, ref, theta, a_in, b_in, f_in],
        [h, g, a_rows, lba, uba, ca.repmat(u_lo, n_stage) - u_now,
         ca.repmat(u_hi, n_stage) - u_now, lin])


def condensed_data(ocp: Ocp) -> ca.Function:
    cq = CondensedQp(ocp)
    n_stage, nx = ocp.horizon, ocp.nx
    w = ca.SX.sym("w", ocp.nw)
    x0 = ca.SX.sym("x0", nx)
    ref = ca.SX.sym("ref", NREF * (n_stage + 1))
    theta = ca.SX.sym("theta", len(cq.theta()))
    p, period = cq._symbols(theta)[:2]
    w0 = ca.vertcat(x0, w[nx:])
    model = _model(ocp)
    lins = [model(w0[ocp.x_index(k)], w0[ocp.u_index(k)], p, period) for k in range(n_stage)]
    outs = _condense(cq)(w, x0, ref, theta, *[ca.vertcat(*[ca.vec(lin[i]) for lin in lins])
                                               for i in range(3)])
    return ca.Function("condensed_qp_data", [w, x0, ref, theta], outs,
                       ["w", "x0", "ref", "theta"],
                       ["h", "g", "a", "lba", "uba", "lbx", "ubx", "lin"])
