"""The MPC's construction (one-period model, rollout merit and residuals as SX functions
inlined by CasADi, the condensing's products side by side) against the straightforward op-by-op
construction kept in ``mpc_reference_build.py``, on random robots of both kinds.

Oracles: the reference functions evaluated at random inputs (1e-13 relative to each output's
largest entry: the same operations in the same order give equal numbers, the tolerance only
leaves room for a reordering that CasADi might do) and their serialisations (equal: then the
compiled C, its disk-cache key and every closed-loop figure are the same as before), for the
functions with the design's numbers as inputs (condensed QP data, line search) and as
constants (sparse QP data, cost); the whole
RTI step function (QP data, QP solver, line search) against the same step composed from the
reference functions, for DAQP and HPIPM, with and without the line search.
"""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import mpc_reference_build as reference
import numpy as np
import pytest

from toolbox.controllers.limits import Limits
from toolbox.model.params import AckermannParams, DiffDriveParams
from toolbox.mpc.condense import CondensedQp
from toolbox.mpc.linesearch import LineSearch
from toolbox.mpc.ocp import NREF, Ocp
from toolbox.mpc.rti import RtiSolver
from toolbox.mpc.settings import MpcSettings, MpcTerminal, MpcWeights

RTOL = 1e-13
# (kind, steering actuator): ideal steering, rate limit only, first-order lag, lag and rate
CASES = [("ackermann", "ideal"), ("ackermann", "rate"), ("ackermann", "lag"),
         ("ackermann", "lag+rate"), ("diffdrive", None), ("diffdrive", None),
         ("ackermann", "ideal"), ("diffdrive", None)]


def _log(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(10 ** rng.uniform(math.log10(lo), math.log10(hi)))


def random_ocp(seed: int, kind: str, actuator: str | None) -> Ocp:
    """A robot over orders of magnitude and settings with or without each bound (seeded)."""
    rng = np.random.default_rng(seed)
    if kind == "ackermann":
        nominal: AckermannParams | DiffDriveParams = AckermannParams(
            mass=_log(rng, 0.1, 5000), lin_friction=_log(rng, 1e-3, 1e2),
            traction_radius=_log(rng, 0.01, 0.6), wheelbase=_log(rng, 0.1, 3.0),
            steering_limit=float(rng.uniform(0.2, 1.2)),
            steering_rate_limit=float(rng.uniform(1, 10)) if "rate" in actuator else math.inf,
            steering_time_constant=float(rng.uniform(0.01, 0.1)) if "lag" in actuator else 0.0)
    else:
        nominal = DiffDriveParams(
            mass=_log(rng, 0.1, 5000), body_radius=_log(rng, 0.05, 1.0),
            lin_friction=_log(rng, 1e-3, 1e2), ang_friction=_log(rng, 1e-3, 1e2),
            traction_radius_left=_log(rng, 0.01, 0.6), traction_radius_right=_log(rng, 0.01, 0.6),
            torque_arm=_log(rng, 0.05, 1.0), encoder_radius_left=_log(rng, 0.01, 0.6),
            encoder_radius_right=_log(rng, 0.01, 0.6), encoder_wheelbase=_log(rng, 0.1, 2.0),
            encoder_ticks=1024, com_offset_x=float(rng.uniform(-0.05, 0.05)),
            com_offset_y=float(rng.uniform(-0.05, 0.05)))
    speed = float(rng.uniform(0.5, 3)) if rng.random() < 0.7 else math.inf
    limits = Limits(
        torque=_log(rng, 0.1, 10), speed_max=speed,
        speed_min=-speed if rng.random() < 0.5 else -math.inf,
        steering_rate=float(rng.uniform(1, 5)) if kind == "ackermann" and rng.random() < 0.5
        else math.inf,
        omega=float(rng.uniform(0.5, 3)) if kind == "diffdrive" and rng.random() < 0.6
        else math.inf)
    weights = MpcWeights(*(float(v) for v in rng.uniform(0.001, 100, 6)))
    if rng.random() < 0.5:  # no steering-rate cost: without a rate limit, delta_prev goes
        weights = MpcWeights(*(float(v) for v in rng.uniform(0.001, 100, 5)), 0.0)
    settings = MpcSettings(horizon=int(rng.integers(2, 6)), period=float(rng.uniform(0.02, 0.1)),
                           limits=limits, weights=weights,
                           terminal=MpcTerminal(*(float(v) for v in rng.uniform(1, 1e4, 3))),
                           substeps=int(rng.integers(1, 4)))
    return Ocp(nominal, settings)


def random_point(ocp: Ocp, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """(w, x0, ref, du): a plan near x0 with random inputs, a random reference and step."""
    x0 = np.concatenate([rng.uniform(-1, 1, 2), [rng.uniform(-math.pi, math.pi)],
                         rng.uniform(-0.4, 0.4, ocp.nx - 3)])
    w = ocp.initial_guess(x0) + 0.1 * rng.standard_normal(ocp.nw)
    ref = rng.uniform(-1, 1, NREF * (ocp.horizon + 1))
    du = 0.5 * rng.standard_normal(ocp.horizon * ocp.nu)
    return w, x0, ref, du


def assert_same(new: list, old: list) -> None:
    """Equal infinities and NaNs in the same places; finite entries to RTOL of the output's
    largest finite entry."""
    for a, b in zip(new, old, strict=True):
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        assert a.shape == b.shape
        finite = np.isfinite(b)
        assert np.array_equal(a[~finite], b[~finite], equal_nan=True)
        scale = max(float(np.max(np.abs(b[finite]), initial=0.0)), 1e-300)
        assert float(np.max(np.abs(a[finite] - b[finite]), initial=0.0)) <= RTOL * scale


@pytest.mark.parametrize("seed", range(len(CASES)))
def test_functions_equal_the_op_by_op_construction(seed):
    """The line search's two functions and the condensed QP data: equal at random inputs,
    and the same serialisation (so the same compiled file)."""
    ocp = random_ocp(seed, *CASES[seed])
    cq = CondensedQp(ocp)
    ls = LineSearch(ocp, cq)
    theta = cq.theta()
    rng = np.random.default_rng(100 + seed)
    pairs = [(ls.full, reference.line_search_full(ocp)),
             (ls.shorter, reference.line_search_shorter(ocp)),
             (cq.data, reference.condensed_data(ocp))]
    for new, old in pairs:
        assert new.serialize() == old.serialize(), new.name()
    for _ in range(5):
        w, x0, ref, du = random_point(ocp, rng)
        full_new = ls.full(w, x0, ref, du, theta)
        assert_same(full_new, pairs[0][1](w, x0, ref, du, theta))
        phi_base = full_new[2]  # the shorter steps compared with the full step's base merit
        assert_same(ls.shorter(w, x0, ref, du, theta, phi_base),
                    pairs[1][1](w, x0, ref, du, theta, phi_base))
        assert_same(cq.data(w, x0, ref, theta), pairs[2][1](w, x0, ref, theta))


@pytest.mark.parametrize("seed", range(len(CASES)))
def test_numeric_weight_functions_equal_the_op_by_op_construction(seed):
    """The sparse QP data (HPIPM, qrqp) and the cost, whose residuals carry the weights as
    numbers: equal at random inputs and in their serialisations."""
    ocp = random_ocp(seed, *CASES[seed])
    rng = np.random.default_rng(400 + seed)
    new_qp, old_qp = ocp.qp_data, reference.qp_data(ocp)
    new_cost, old_cost = ocp.cost(), reference.cost(ocp)
    assert new_qp.serialize() == old_qp.serialize()
    assert new_cost.serialize() == old_cost.serialize()
    for _ in range(5):
        w, x0, ref, _ = random_point(ocp, rng)
        assert_same(new_qp(w, x0, ref), old_qp(w, x0, ref))
        assert_same([new_cost(w, ref)], [old_cost(w, ref)])


@pytest.mark.parametrize("seed", range(len(CASES)))
def test_residuals_equal_the_one_at_a_time_residuals(seed):
    """The residuals with symbolic weights and period (as the condensing and the line search
    use them) and with a mix of numbers and symbols (the per-residual path)."""
    ocp = random_ocp(seed, *CASES[seed])
    cq = CondensedQp(ocp)
    w = ca.SX.sym("w", ocp.nw)
    ref = ca.SX.sym("ref", NREF * (ocp.horizon + 1))
    theta = ca.SX.sym("theta", len(cq.theta()))
    _, period, weights, terminal = cq._symbols(theta)[:4]
    mixed = dataclasses.replace(weights, torque=ocp.settings.weights.torque)
    rng = np.random.default_rng(500 + seed)
    point = [rng.standard_normal(ocp.nw), rng.standard_normal(NREF * (ocp.horizon + 1)),
             cq.theta()]
    for wts in (weights, mixed):
        new = ca.Function("r", [w, ref, theta], [ocp.residuals(w, ref, wts, terminal, period)])
        old = ca.Function("r", [w, ref, theta],
                          [reference.residuals(ocp, w, ref, wts, terminal, period)])
        assert new.serialize() == old.serialize()
        assert_same([new(*point)], [old(*point)])


@pytest.mark.parametrize("seed", range(len(CASES)))
def test_model_function_is_the_model_step(seed):
    """``Ocp.model`` at the nominal parameters and period against ``Ocp.step`` (built with
    those numbers by ``model_step``, with no function in between), at random states."""
    ocp = random_ocp(seed, *CASES[seed])
    rng = np.random.default_rng(200 + seed)
    p, period = ocp.param_vector(), ocp.settings.period
    for _ in range(5):
        w, x0, _, du = random_point(ocp, rng)
        u = w[ocp.u_index(0)] + du[:ocp.nu]
        assert_same([ocp.model(x0, u, p, period)], [ocp.step(x0, u)])


def _reference_solver(monkeypatch, ocp: Ocp, qp_solver: str, line_search: bool) -> RtiSolver:
    """The RTI step composed from the reference functions (op-by-op construction)."""
    with monkeypatch.context() as m:
        m.setattr(LineSearch, "full", property(lambda s: reference.line_search_full(s.ocp)))
        m.setattr(LineSearch, "shorter",
                  property(lambda s: reference.line_search_shorter(s.ocp)))
        m.setattr(CondensedQp, "data", property(lambda s: reference.condensed_data(s.ocp)))
        return RtiSolver(ocp, qp_solver, line_search=line_search)


@pytest.mark.parametrize("qp_solver", ["daqp", "hpipm"])
@pytest.mark.parametrize("line_search", [True, False])
@pytest.mark.parametrize("seed", [0, 2, 3, 4])
def test_rti_step_equals_the_step_of_the_op_by_op_construction(monkeypatch, seed, qp_solver,
                                                               line_search):
    """Every output of the step function (new plan, QP step and cost, multipliers, step
    length, convergence figures) at random plans, interpreted (jit off: the compiled twin is
    checked against the interpreted one elsewhere)."""
    ocp = random_ocp(seed, *CASES[seed])
    new = RtiSolver(ocp, qp_solver, line_search=line_search)
    old = _reference_solver(monkeypatch, ocp, qp_solver, line_search)
    rng = np.random.default_rng(300 + seed)
    solved = 0
    for _ in range(3):
        w, x0, ref, _ = random_point(ocp, rng)
        out = new.function(w, x0, ref)
        assert_same(out, old.function(w, x0, ref))
        solved += bool(np.all(np.isfinite(np.asarray(out[0]))))
    assert solved  # the QP was solved at one point at least: the plans were compared


def test_the_reference_construction_can_tell_a_change():
    """The comparison is able to fail: a reference with another step length of the full
    step (0.5) differs from the line search's function at random inputs and in its
    serialisation."""
    ocp = random_ocp(0, *CASES[0])
    cq = CondensedQp(ocp)
    args, phi_base, cands = reference._merits(ocp, (0.5,))
    wa, phi = cands[0.5]
    other = ca.Function("rti_line_search_full", args, [wa, phi, phi_base],
                        ["w", "x0", "ref", "du", "theta"], ["w_full", "phi", "phi_base"])
    assert other.serialize() != LineSearch(ocp, cq).full.serialize()
    w, x0, ref, du = random_point(ocp, np.random.default_rng(1))
    with pytest.raises(AssertionError):
        assert_same(LineSearch(ocp, cq).full(w, x0, ref, du, cq.theta()),
                    other(w, x0, ref, du, cq.theta()))


def test_compiled_line_search_is_the_expansion_of_its_definition(tmp_path, monkeypatch):
    """``compile_function(..., expand=True)``: the compiled twin of an MX definition computes
    its expansion (bit for bit: -ffp-contract=off, the same operations) and is cached under
    a key of its own, not the key of the definition compiled as it stands."""
    from toolbox import compiled

    monkeypatch.setenv("WMR_TOOLBOX_CACHE", str(tmp_path))
    if compiled.compiler() is None:
        pytest.skip("no C compiler")
    ocp = random_ocp(0, *CASES[0])
    ocp = Ocp(ocp.nominal, dataclasses.replace(ocp.settings, horizon=2))
    cq = CondensedQp(ocp)
    ls = LineSearch(ocp, cq)
    twin, account = compiled.compile_function(ls.full_definition, "-O1", expand=True)
    assert twin is not None, account
    path = compiled.cached_path(ls.full_definition, "-O1", expand=True)
    assert path.exists() and path != compiled.cached_path(ls.full_definition, "-O1")
    assert [p.name for p in tmp_path.glob("*.so")] == [path.name]
    rng = np.random.default_rng(7)
    for _ in range(5):
        w, x0, ref, du = random_point(ocp, rng)
        for a, b in zip(twin(w, x0, ref, du, cq.theta()), ls.full(w, x0, ref, du, cq.theta()),
                        strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b))
