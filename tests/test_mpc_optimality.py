"""The MPC's plan against IPOPT from several starts (``mpc_ipopt_reference.py``).

Property, on random states of the presets and of random robots far from them (mass and
inertia by 10^+-1, wheel radius by 10^+-0.5, torque limit by 10^+-0.5 on top, MPC period
x 0.5..2): the controller's first input is within 1 % of each input's range of the best
converged IPOPT solution on at least 99 % of samples, and no sample flagged converged has a
plan whose cost exceeds 1.1 x the best. A sample: a random pose, speed and yaw rate (or
wheel angle) around a random point target (bearing anywhere, so targets behind and to the
side, where two turn directions compete), the controller started at that state as it starts
a run (``prime``), then one sample's solve (``plan``: the warm start and, where the turn is
large, the second starts). Tolerances: 1 % and 1.1 are the issue's; IPOPT runs to 1e-10.

Default: SAMPLES = 10 states (about 18 s of CPU); WMR_MPC_OPTIMALITY_SAMPLES=n for a larger run.
The figures are printed (pytest -s shows them).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from pathlib import Path

import casadi as ca
import numpy as np
from mpc_ipopt_reference import IpoptReference

from toolbox.design import load_design
from toolbox.model.params import Robot
from toolbox.mpc.run import mpc_controller
from toolbox.sim.references import PointReference

ROOT = Path(__file__).resolve().parent.parent
PRESETS = ("clearpath_jackal", "turtlebot3_burger", "f1tenth", "mit_racecar",
           "clearpath_husky", "turtlebot3_waffle_pi")
SAMPLES = int(os.environ.get("WMR_MPC_OPTIMALITY_SAMPLES", "10"))
WITHIN = 0.01      # of each input's range
COST_RATIO = 1.1   # a converged-flagged plan's cost against the best


def _random_design(rng: np.random.Generator, name: str, far: bool):
    d = load_design(ROOT / "designs" / "robots" / f"{name}.toml")
    p = d.robot.nominal
    mpc = d.mpc
    if far:
        km, kr, ka = 10 ** rng.uniform(-1, 1), 10 ** rng.uniform(-0.5, 0.5), \
            10 ** rng.uniform(-0.5, 0.5)
        if d.kind == "diffdrive":
            p = p.with_values(mass=p.mass * km, inertia=p.iz * km,
                              traction_radius_left=p.traction_radius_left * kr,
                              traction_radius_right=p.traction_radius_right * kr,
                              encoder_radius_left=p.encoder_radius_left * kr,
                              encoder_radius_right=p.encoder_radius_right * kr)
        else:
            p = p.with_values(mass=p.mass * km, traction_radius=p.traction_radius * kr)
        steps = mpc.period_steps(d.simulation.dt)
        new_steps = max(1, round(steps * 2 ** rng.uniform(-1, 1)))
        limits = dataclasses.replace(mpc.limits, torque=mpc.limits.torque * km * kr * ka)
        mpc = dataclasses.replace(mpc, period=new_steps * d.simulation.dt, limits=limits)
    return d, p, mpc


@functools.cache
def _preset_controller(name: str):
    """A preset's controller and its IPOPT reference, built once (a controller keeps no
    state between calls of ``prime`` and ``plan``)."""
    rng = np.random.default_rng(0)
    return _controller(*_random_design(rng, name, far=False))


def _controller(d, p, mpc):
    design = dataclasses.replace(d, robot=Robot.ideal(p), mpc=mpc, limits=None,
                                 reference=PointReference((1.0, 0.0)))
    c = mpc_controller(design, samples=1.0)
    c.initial_state()  # builds what the controller builds before its loop runs
    c._x, c._u = ca.SX.sym("x", c.ocp.nx), ca.SX.sym("u", c.ocp.nu)
    return c, IpoptReference(c.ocp)


def _sample(rng: np.random.Generator, name: str, far: bool):
    """(controller, its IPOPT reference, x0, ref) of one random state around a random point
    target."""
    if far:
        while True:
            c, oracle = _controller(*_random_design(rng, name, far))
            # a robot so fast for its period that the prediction's RK4 diverges (the
            # one-period step's Jacobian at rest has an eigenvalue outside the unit
            # circle) has no meaningful plan: not a sample (the design's substeps would
            # have to grow)
            jac = ca.Function("a", [c._x, c._u], [ca.jacobian(c.ocp.step(c._x, c._u), c._x)])
            if max(abs(np.linalg.eigvals(np.array(jac(0, 0))))) <= 1 + 1e-9:
                break
    else:
        c, oracle = _preset_controller(name)
    s = c.settings
    lim = s.limits
    p = c.loop.robot.nominal
    size = p.encoder_wheelbase if c.kind == "diffdrive" else p.wheelbase
    v_cap = min(abs(lim.speed_max), abs(lim.speed_min), 2.0)
    reach = v_cap * s.period * s.horizon  # the horizon's travel at the speed limit
    dist = rng.uniform(0.3, 1.5) * max(reach, 2 * size)
    bearing = rng.uniform(-math.pi, math.pi)
    target = (dist * math.cos(bearing), dist * math.sin(bearing))
    x0 = np.zeros(c.ocp.nx)
    x0[3] = rng.uniform(-0.3, 0.3) * v_cap
    if c.kind == "diffdrive":
        x0[4] = rng.uniform(-0.3, 0.3) * min(lim.omega, 4.0)
    elif c.ocp.nx == 5:
        x0[4] = rng.uniform(-0.5, 0.5) * c.ocp.steering_limit
    horizon = dataclasses.replace(c.horizon, reference=PointReference(target))
    return c, oracle, x0, horizon.evaluate({}, x0[:3])


def _figures(n: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    within = flagged = 0
    worst_flagged, worst_du = 1.0, 0.0
    rows, infeasible = [], 0
    for i in range(n):
        name = PRESETS[i % len(PRESETS)]
        far = i % 2 == 1
        while True:
            c, oracle, x0, ref = _sample(rng, name, far)
            w = c.prime(x0, ref)
            out, second = c.plan(w, x0, ref)
            best = oracle.solve(x0, ref, out.w if out.ok else None)
            if best is not None:
                break
            # no start converges: the state breaks a bound whatever the inputs do (a random
            # robot too weak to stop its yaw rate within the bound): not a sample
            assert not out.converged
            infeasible += 1
        u0 = c.ocp.u_index(0)
        du = float(np.max(np.abs(out.w[u0] - best.w[u0]) / (2 * oracle.u_max)))
        ratio = float(oracle.cost(out.w, ref)) / best.cost
        within += du <= WITHIN
        if out.converged:
            flagged += 1
            worst_flagged = max(worst_flagged, ratio)
        worst_du = max(worst_du, du)
        rows.append((name, far, du, ratio, out.converged, second))
    return {"samples": n, "within_pct": 100.0 * within / n, "flagged": flagged,
            "worst_flagged_ratio": worst_flagged, "worst_du": worst_du, "rows": rows,
            "infeasible": infeasible}


def test_first_input_matches_the_best_ipopt_solution_from_several_starts():
    f = _figures(SAMPLES, seed=21)
    print(f"\nMPC against IPOPT from several starts: {f['samples']} samples "
          f"(presets and random robots), {f['within_pct']:.1f} % with the first input "
          f"within 1 % of the input range, {f['flagged']} flagged converged, worst cost "
          f"ratio of a converged-flagged plan {f['worst_flagged_ratio']:.4f}, largest "
          f"first-input difference {100 * f['worst_du']:.2f} % of the range; "
          f"{f['infeasible']} infeasible states redrawn")
    bad = [r for r in f["rows"] if r[2] > WITHIN or (r[4] and r[3] > COST_RATIO)]
    assert f["within_pct"] >= 99.0, bad
    assert f["worst_flagged_ratio"] <= COST_RATIO, bad


def test_the_jackal_s_first_corner_turns_the_better_way():
    """The issue's case: the Clearpath Jackal preset at its first path corner (samples
    41-46, t = 4.1-4.6 s), where the shifted warm start planned the turn the wrong way round
    and was flagged converged (cost 437.8 against IPOPT's 16.44 at t = 4.4 s). Every one of
    those samples: first input within 1 % of the input range of IPOPT's best from several
    starts where flagged converged, and no flagged plan above 1.1 x the best cost."""
    from toolbox.mpc.run import mpc_closed_loop
    from toolbox.sim.simulator import simulate

    design = load_design(ROOT / "designs" / "robots" / "clearpath_jackal.toml")
    loop = mpc_closed_loop(design)
    c = mpc_controller(design, loop)
    seen = []
    plan = c.plan

    def recording(w, x0, ref):
        out, won = plan(w, x0, ref)
        seen.append((x0.copy(), ref.copy(), out, won))
        return out, won

    c.plan = recording
    simulate(loop, 4.8, controller=c)
    oracle = IpoptReference(c.ocp)
    u0 = c.ocp.u_index(0)
    tried = 0
    for x0, ref, out, won in seen[41:47]:
        tried += won is not None
        best = oracle.solve(x0, ref, out.w)
        du = np.max(np.abs(out.w[u0] - best.w[u0]) / (2 * oracle.u_max))
        ratio = float(oracle.cost(out.w, ref)) / best.cost
        assert out.converged and du <= WITHIN and ratio <= COST_RATIO, (du, ratio, won)
    assert tried  # the corner is where the second start runs
