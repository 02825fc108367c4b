"""Scenario metrics of many sampled robots from one compiled, batched closed loop.

The closed loop's step takes every number as an input (``sim/symparams.py``), so one step
function serves every sample: ``BatchRunner`` maps a run of ``m`` steps over ``B`` robots
(``mapaccum`` inside ``map``), keeps only the signals the metrics need, and is compiled to C
once per process (``compiled.py``; identical results interpreted). Each robot's arithmetic is
the simulator's, in the same order, so a sample's metric equals that of ``toolbox simulate``
on the same robot. Designs whose controller is their MPC run robot by robot (the MPC is
Python between samples), with the solver built once per process and reused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from toolbox.analysis.step_metrics import speed_channels, step_metrics_batch
from toolbox.analysis.verdicts import POSITION_REFERENCES, SPEED_REFERENCES, final_target
from toolbox.sim.closedloop import ClosedLoop
from toolbox.sim.simulator import steps_for

if TYPE_CHECKING:
    from toolbox.design.schema import Design

STEPS_PER_CALL = 200  # as the simulator's chunk: mapaccum builds slowly beyond a few hundred


@dataclass(frozen=True)
class ScenarioSpec:
    """What a scenario's requirements need: the (signal, reference) channels of a speed
    scenario, the final target of a position one, and whether odometry is read."""

    channels: tuple[tuple[str, str], ...]
    target: tuple[float, float] | None
    odometry: bool
    band_pct: float
    limits: tuple = ()  # DeclaredLimits judged for limit_excess_max_pct (limit_excess.py)


def scenario_spec(design: Design, odometry: bool) -> ScenarioSpec:
    ref = design.reference
    speed = isinstance(ref, SPEED_REFERENCES)
    channels = tuple(speed_channels(design)) if speed else ()
    target = final_target(ref) if isinstance(ref, POSITION_REFERENCES) else None
    band = design.requirements.scenario.settling_band_pct
    return ScenarioSpec(channels, target, odometry, band)


class BatchRunner:
    """``B`` robots for ``m`` steps in one call: (z (n_z, B), ext (n_ext, B), p (n_p, B)) ->
    (z after m steps (n_z, B), logged signals (k, B, m), diverged (B,)); a robot diverged when
    a state became non-finite or went beyond its limit in ``ClosedLoop.divergence_limits``
    after any step (the simulator's rule, from the same limits, judged per step).

    Runs the batched C of ``batchc.py`` where it compiles, else CasADi's ``map`` over a
    ``mapaccum`` (compiled by ``compiled.py`` where possible): the same numbers either way."""

    def __init__(self, loop: ClosedLoop, signals: tuple[str, ...], m: int, batch: int,
                 compile: bool = True) -> None:
        step = loop.function
        n_z, n_ext, n_p = step.size1_in(0), step.size1_in(1), step.size1_in(2)
        z, ext, p = ca.SX.sym("z", n_z), ca.SX.sym("ext", n_ext), ca.SX.sym("p", n_p)
        z_next, log = step(z, ext, p)
        rows = [loop.log_names.index(s) for s in signals]
        picked = ca.vertcat(*[log[i] for i in rows])
        self.reduced = ca.Function("robust_step", [z, ext, p], [z_next, picked])
        self.m, self.batch, self.k = m, batch, len(rows)
        self._native = None
        if compile:
            from toolbox.robust.batchc import load

            self._native = load(self.reduced, loop.divergence_limits)
        self.flexible = self._native is not None  # any number of robots per call
        if self._native is not None:
            self.engine = self._native.engine
            return
        # the fallback logs beside the signals the largest |state| / limit of each step, plus
        # the sum of (x - x) over all states: NaN exactly when a state is not finite
        limits = loop.divergence_limits
        bounded = [i for i in range(n_z) if np.isfinite(limits[i])]
        big = ca.SX(0)
        if bounded:
            big = ca.mmax(ca.vertcat(*[ca.fabs(z_next[i]) / limits[i] for i in bounded]))
        if n_z:
            big = big + ca.sum1(z_next - z_next)
        with_big = ca.Function("robust_step_big", [z, ext, p], [z_next, ca.vertcat(picked,
                                                                                     big)])
        acc = with_big.mapaccum("robust_acc", m)
        zm, em, pm = ca.MX.sym("z", n_z), ca.MX.sym("ext", n_ext), ca.MX.sym("p", n_p)
        zs, logs = acc(zm, ca.repmat(em, 1, m), ca.repmat(pm, 1, m))
        one = ca.Function("robust_robot", [zm, em, pm], [zs[:, -1], logs])
        self.function = one.map(batch)
        self.engine = "interpreted (CasADi VM)"
        if compile:
            from toolbox.compiled import compile_function

            compiled, self.engine = compile_function(self.function)
            if compiled is not None:
                self.function = compiled

    def __call__(self, z: np.ndarray, ext: np.ndarray, p: np.ndarray,
                 steps: int | None = None):
        """Run ``steps`` steps (default and, for CasADi's map, always ``m``)."""
        if self._native is not None:
            z_new, logs, bad = self._native(z, ext, p, self.m if steps is None else steps)
            return z_new, logs, bad >= 0
        if steps not in (None, self.m):
            raise ValueError(f"this runner takes {self.m} steps a call, not {steps}")
        out = self.function(z, ext, p)
        z_new = np.array(out[0])
        # map: robot j's m columns side by side, so column j m + s is robot j after step s
        logs = np.array(out[1]).reshape((self.k + 1, self.batch, self.m))
        big = logs[-1]
        with np.errstate(invalid="ignore"):
            diverged = ~np.all(np.isfinite(big) & (big <= 1.0), axis=1)
        return z_new, logs[:-1], diverged


class BatchScenario:
    """The design's closed loop run for a batch of parameter columns; metrics per robot."""

    def __init__(self, loop: ClosedLoop, duration: float, spec: ScenarioSpec, batch: int,
                 compile: bool = True) -> None:
        self.loop, self.spec, self.batch = loop, spec, batch
        self.n_steps = steps_for(duration, loop.dt)
        signals = tuple(dict.fromkeys(n for pair in spec.channels for n in pair))
        if spec.limits:
            from toolbox.analysis.limit_excess import signals_needed

            signals = tuple(dict.fromkeys((*signals, *signals_needed(spec.limits,
                                                                      loop.log_names))))
        self.signals = signals
        m = min(STEPS_PER_CALL, self.n_steps)
        first = BatchRunner(loop, signals, m, batch, compile)
        self.runners = [first]
        rest = self.n_steps % m
        # (runner, steps) per call; the generated C takes any step count, CasADi's map a
        # fixed one (a second, interpreted map for the remainder)
        self.calls = [(first, m)] * (self.n_steps // m)
        if rest:
            tail = first if first.flexible else BatchRunner(loop, signals, rest, batch,
                                                            compile=False)
            self.runners.append(tail)
            self.calls.append((tail, rest))

    @property
    def engine(self) -> str:
        return self.runners[0].engine

    def metrics(self, params: np.ndarray) -> dict[str, np.ndarray]:
        """Per robot (columns of ``params``, at most ``batch``): final position error,
        odometry error, overshoot, settling time, steady-state error, and ``ok`` (the run did
        not diverge), as ``toolbox check`` computes them from one run."""
        n = params.shape[1]
        width = n if self.runners[0].flexible else self.batch
        p = np.zeros((params.shape[0], width))
        p[:, :n] = params
        p[:, n:] = params[:, :1]  # CasADi's map has a fixed width: pad with the first robot
        z = np.repeat(self.loop.initial_state()[:, None], width, axis=1)
        ext = np.zeros((self.loop.n_external, width))
        ok = np.ones(width, bool)
        parts = []
        for runner, steps in self.calls:
            z, logs, diverged = runner(z, ext, p, steps)
            ok &= ~diverged
            if self.signals:
                parts.append(logs)
        names = self.loop.state_names
        out: dict[str, np.ndarray] = {"ok": ok[:n]}
        final = {name: z[names.index(name), :n] for name in ("x", "y", "x_odo", "y_odo")
                 if name in names}
        if self.spec.target is not None:
            tx, ty = self.spec.target
            out["final_position_error_m"] = np.hypot(final["x"] - tx, final["y"] - ty)
        if self.spec.odometry:
            out["odometry_error_m"] = np.hypot(final["x"] - final["x_odo"],
                                               final["y"] - final["y_odo"])
        if self.spec.channels:
            series = np.concatenate(parts, axis=2)[:, :n, :]  # (signal, robot, step)
            out.update(step_metrics_batch(series, self.signals, self.spec.channels,
                                          self.loop.dt, self.spec.band_pct))
        if self.spec.limits:
            from toolbox.analysis.limit_excess import excess_pct

            series = np.concatenate(parts, axis=2)[:, :n, :]
            by_name = {s: series[i] for i, s in enumerate(self.signals)}
            out["limit_excess_max_pct"] = excess_pct(self.spec.limits, by_name,
                                                     self.loop.dt)[0]
        return out


class MpcScenario:
    """Robot by robot with the design's MPC (built once, reused: it only knows the nominal
    robot); the same metrics as ``BatchScenario``."""

    def __init__(self, design, spec: ScenarioSpec, **changes) -> None:
        from toolbox.mpc.run import mpc_closed_loop, mpc_controller, run_samples

        self.design, self.spec = design, spec
        self.loop = mpc_closed_loop(design, **changes)  # changes: e.g. steering_lag
        robots = design.uncertainty.samples if design.uncertainty is not None else 1
        self.controller = mpc_controller(design, self.loop,
                                         samples=robots * run_samples(design))
        # every robot's run steps the same loop: its chunks are compiled where that pays
        self.expected_steps = robots * round(design.simulation.duration / design.simulation.dt)
        self.engine = "MPC, robot by robot"

    def metrics(self, params: np.ndarray) -> dict[str, np.ndarray]:
        from toolbox.sim.simulator import simulate

        n = params.shape[1]
        cols: dict[str, list[float]] = {}
        for j in range(n):
            result = simulate(self.loop, self.design.simulation.duration,
                              controller=self.controller, params=params[:, j],
                              expected_steps=self.expected_steps)
            row = {"ok": float(result.status.ok)}
            if self.spec.target is not None:
                tx, ty = self.spec.target
                row["final_position_error_m"] = math.hypot(result.final("x") - tx,
                                                           result.final("y") - ty)
            if self.spec.odometry:
                row["odometry_error_m"] = math.hypot(result.final("x") - result.final("x_odo"),
                                                     result.final("y") - result.final("y_odo"))
            if self.spec.limits:
                from toolbox.analysis.limit_excess import worst_excess

                worst = worst_excess(self.design, result)
                row["limit_excess_max_pct"] = math.nan if worst is None else worst.pct
            for key, value in row.items():
                cols.setdefault(key, []).append(value)
        out = {k: np.array(v) for k, v in cols.items()}
        out["ok"] = out["ok"].astype(bool)
        return out
