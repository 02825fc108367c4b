"""Every requirement of a design for a batch of sampled robots.

``Evaluator(design)`` holds what one process builds once (the compiled batched closed loop,
the MPC where the design runs one); ``evaluate(values)`` returns, per requirement, each
sample's value and whether it meets the requirement, judged exactly as ``toolbox check``
judges one robot:
- margins: value >= limit and the closed loop stable (``batched_margins``);
- pole goals (damping, natural frequency of every closed-loop pole): value >= limit;
- scenario metrics: the run completed, the value finite and <= limit (``scenario``);
- the implemented closed loop's stability: no pole on or outside the boundary.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from toolbox.analysis.loop_analysis import MARGIN_UNITS
from toolbox.analysis.stability import pole_damping
from toolbox.design.uncertainty_section import STABILITY_LOOP, requirement_names
from toolbox.robust.batched_loops import (
    LoopStack,
    ackermann_loop_stacks,
    diffdrive_loop_stacks,
)
from toolbox.robust.batched_margins import mimo_disk_margins, siso_margins
from toolbox.robust.sampling import true_columns
from toolbox.robust.scenario import BatchScenario, MpcScenario, scenario_spec

if TYPE_CHECKING:
    from toolbox.design.schema import Design

POLE_KEYS = {"damping_min": "1", "natural_frequency_min_rad_s": "rad/s"}
SCENARIO_UNITS = {"max_overshoot_pct": "%", "settling_time_s": "s",
                  "steady_state_error": "m/s", "final_position_error_m": "m",
                  "odometry_error_m": "m", "limit_excess_max_pct": "%"}
CHUNK = 256  # samples per task, and robots per compiled batched step


@dataclass(frozen=True)
class Requirement:
    """One requirement as ``toolbox check`` names it; ``sense`` "min": value >= limit."""

    name: str
    limit: float
    sense: str
    unit: str


def requirements_of(design: Design) -> tuple[Requirement, ...]:
    """The requirements a sweep evaluates, in ``requirement_names`` order."""
    out = []
    req = design.requirements
    loops = {lr.loop: lr for lr in req.loops} if req is not None else {}
    for name in requirement_names(req, design.kind):
        parts = name.split(".")
        if parts[0] == "scenario":
            key = parts[1]
            unit = SCENARIO_UNITS[key]
            if key == "steady_state_error" and type(design.reference).__name__ == \
                    "BodySpeedReference":
                unit = "m/s or rad/s"
            out.append(Requirement(name, getattr(req.scenario, key), "max", unit))
        elif parts[-1] == "stable":
            out.append(Requirement(name, 0.0, "max", "unstable poles"))
        else:
            key = parts[2]
            unit = MARGIN_UNITS.get(key) or POLE_KEYS[key]
            out.append(Requirement(name, getattr(loops[parts[0]], key), "min", unit))
    return tuple(out)


class Evaluator:
    """Builds once per process; ``evaluate`` takes (n, d) parameter values (n <= batch)."""

    def __init__(self, design, batch: int = CHUNK, compile: bool = True) -> None:
        self.design = design
        self.unc = design.uncertainty
        self.requirements = requirements_of(design)
        self.batch = batch
        self.compile = compile
        self._scenario = None
        self._loop = None
        req = design.requirements
        self.needs_scenario = req is not None and req.scenario is not None

    # ---- scenario -----------------------------------------------------------------------
    def _scenario_runner(self):
        if self._scenario is None:
            from toolbox.mpc import uses_mpc

            design = self.design
            scen = design.requirements.scenario
            odometry = scen.odometry_error_m is not None
            spec = scenario_spec(design, odometry)
            if scen.limit_excess_max_pct is not None:  # the limits its controller is bound by
                from toolbox.design.bindings import declared_limits

                spec = dataclasses.replace(spec, limits=declared_limits(design))
            if uses_mpc(design):
                changes = self._loop_changes()
                changes.pop("delay_buffer", None)  # refused for MPC designs by the loader
                self._scenario = MpcScenario(self._with_symbolic_inertia(design), spec,
                                             **changes)
                self._loop = self._scenario.loop
            else:
                self._loop = self._with_symbolic_inertia(design).closed_loop(
                    **self._loop_changes())
                self._scenario = BatchScenario(self._loop, design.simulation.duration, spec,
                                               self.batch, self.compile)
        return self._scenario

    def _loop_changes(self) -> dict:
        """A sampled compute delay makes the delay a parameter of the step (a buffer of the
        largest delay drawn); a sampled steering lag keeps the lag in the plant at tau = 0."""
        changes: dict = {}
        if self.unc.delay_index is not None:
            changes["delay_buffer"] = max(self.unc.max_delay, self.design.delay_steps)
        if "steering_time_constant" in self.unc.keys:
            changes["steering_lag"] = True
        return changes

    def _with_symbolic_inertia(self, design):
        """A sampled inertia needs Iz as an input of the loop, not derived from M and r."""
        true = design.robot.true
        if design.kind == "diffdrive" and "inertia" in self.unc.keys and true.inertia is None:
            robot = dataclasses.replace(design.robot,
                                        true=dataclasses.replace(true, inertia=true.iz))
            return dataclasses.replace(design, robot=robot)
        return design

    def parameter_matrix(self, cols: dict[str, np.ndarray]) -> np.ndarray:
        """The loop's parameter vector for each sample (n_p, n): the design's numbers with the
        true robot's entries replaced."""
        self._scenario_runner()
        loop = self._loop
        n = next(iter(cols.values())).shape[0]
        p = np.repeat(loop.parameters[:, None], n, axis=1)
        for i, name in enumerate(loop.parameter_names):
            if name.startswith("true.") and name[5:] in cols:
                p[i] = cols[name[5:]]
            elif name == "delay_steps" and "compute_delay_samples" in cols:
                p[i] = cols["compute_delay_samples"]
        return p

    def prepare(self) -> None:
        """Build (and compile) everything now, so that worker processes find it cached."""
        if self.needs_scenario:
            self._scenario_runner()

    @property
    def engine(self) -> str:
        return self._scenario.engine if self._scenario is not None else "none"

    # ---- everything ---------------------------------------------------------------------
    def evaluate(self, values: np.ndarray) -> dict[str, np.ndarray]:
        """Per requirement name: values (n,), ``<name>:ok`` (meets it) and ``<name>:valid``
        (the value means something: the loop is stable, the run completed)."""
        design = self.design
        cols = true_columns(design.kind, self.unc, values)
        out: dict[str, np.ndarray] = {}
        out.update(self._loops(cols))
        if self.needs_scenario:
            scen = self._scenario_runner().metrics(self.parameter_matrix(cols))
            for r in self.requirements:
                if r.name.startswith("scenario."):
                    v = scen[r.name.split(".")[1]]
                    out[r.name] = v
                    with np.errstate(invalid="ignore"):
                        out[r.name + ":ok"] = scen["ok"] & np.isfinite(v) & (v <= r.limit)
                    out[r.name + ":valid"] = scen["ok"]
        return out

    def _loops(self, cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The loop requirements; samples with a sampled compute delay are grouped by their
        delay (one stack of loops per delay: the buffer's size is the loop's order)."""
        delays = cols.get("compute_delay_samples")
        if delays is None:
            return self._loops_with(cols, self.design.delay_steps)
        n = delays.shape[0]
        out: dict[str, np.ndarray] = {}
        for d in np.unique(delays):
            rows = np.flatnonzero(delays == d)
            part = self._loops_with({k: v[rows] for k, v in cols.items()}, int(d))
            for key, v in part.items():
                if key not in out:
                    out[key] = np.empty(n, dtype=v.dtype)
                out[key][rows] = v
        return out

    def _loops_with(self, cols: dict[str, np.ndarray], delay: int) -> dict[str, np.ndarray]:
        d, sim = self.design, self.design.simulation
        if d.kind == "diffdrive":
            stacks = diffdrive_loop_stacks(cols, d.robot.nominal, d.wheel_pid, sim.dt,
                                           sim.integrator, sim.substeps, d.encoder, delay)
        else:
            stacks = ackermann_loop_stacks(cols, d.speed_pid, sim.dt, sim.integrator,
                                           sim.substeps, delay)
        out: dict[str, np.ndarray] = {}
        cache: dict[tuple[str, int], dict[str, np.ndarray]] = {}
        need: dict[tuple[str, int], set[str]] = {}  # the margins each view must compute
        for r in self.requirements:
            parts = r.name.split(".")
            if len(parts) == 3 and parts[0] != "scenario" and parts[2] not in POLE_KEYS:
                key = "delay_margin_s" if parts[2] == "delay_margin_samples" else parts[2]
                basis = 0 if parts[1] == "continuous" else 1
                if parts[0] == "wheels":
                    if key != "disk_margin":
                        for view in ("wheel_left", "wheel_right"):
                            need.setdefault((view, basis), set()).add(key)
                else:
                    need.setdefault((parts[0], basis), set()).add(key)

        def margins_of(loop: str, basis: int) -> dict[str, np.ndarray]:
            key = (loop, basis)
            if key not in cache:
                if loop == "wheels":
                    left, right = margins_of("wheel_left", basis), margins_of("wheel_right",
                                                                               basis)
                    cache[key] = _worst_views(left, right)
                    cache[key]["disk_margin"] = mimo_disk_margins(stacks["wheels"][basis])
                else:
                    cache[key] = siso_margins(stacks[loop][basis],
                                              frozenset(need.get(key, ())))
            return cache[key]

        for r in self.requirements:
            parts = r.name.split(".")
            if r.name.startswith("scenario."):
                continue
            loop, basis_name = parts[0], parts[1]
            basis = 0 if basis_name == "continuous" else 1
            if parts[-1] == "stable":
                count = _unstable_count(stacks[STABILITY_LOOP[d.kind]][1])
                out[r.name], out[r.name + ":ok"] = count, count == 0
                out[r.name + ":valid"] = np.ones(count.shape, bool)
            elif parts[2] in POLE_KEYS:
                stack = stacks[loop][basis]
                poles = np.linalg.eigvals(stack.closed_loop_a())
                zeta, wn = pole_damping(poles, stack.dt if stack.is_discrete else 0.0)
                v = (zeta if parts[2] == "damping_min" else wn).min(axis=1).astype(float)
                out[r.name], out[r.name + ":ok"] = v, v >= r.limit
                out[r.name + ":valid"] = np.ones(v.shape, bool)
            else:
                ms = margins_of(loop, basis)
                key = parts[2]
                if key == "delay_margin_samples":
                    v = ms["delay_margin_s"] / sim.dt
                else:
                    v = ms[key]
                out[r.name] = v
                out[r.name + ":ok"] = (ms["stable"] > 0) & (v >= r.limit)
                out[r.name + ":valid"] = ms["stable"] > 0
        return out


def _unstable_count(stack: LoopStack) -> np.ndarray:
    from toolbox.analysis.margins import STABILITY_TOL

    poles = np.linalg.eigvals(stack.closed_loop_a())
    if stack.is_discrete:
        bad = np.abs(poles) >= 1 - STABILITY_TOL
    else:
        bad = poles.real >= -STABILITY_TOL
    return bad.sum(axis=1).astype(float)


def _worst_views(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The 2x2 loop's loop-at-a-time margins: of the two views, the phase margin nearer 0,
    the gain margin nearer 0 dB, the smaller delay and modulus margins (``check._worst``)."""
    pick_pm = np.abs(a["phase_margin_deg"]) <= np.abs(b["phase_margin_deg"])
    pick_gm = np.abs(a["gain_margin_db"]) <= np.abs(b["gain_margin_db"])
    return {
        "phase_margin_deg": np.where(pick_pm, a["phase_margin_deg"], b["phase_margin_deg"]),
        "gain_margin_db": np.where(pick_gm, a["gain_margin_db"], b["gain_margin_db"]),
        "delay_margin_s": np.minimum(a["delay_margin_s"], b["delay_margin_s"]),
        "modulus_margin": np.minimum(a["modulus_margin"], b["modulus_margin"]),
        "stable": np.minimum(a["stable"], b["stable"]),
    }


_EVALUATORS: dict[tuple[str, str, int, int], Evaluator] = {}


def evaluator_for(source: str, where: str, batch: int = CHUNK) -> Evaluator:
    """This thread's evaluator of the design text (built on first use, then reused: chunks
    of one sweep share its compiled functions; nothing compiled crosses a process, and a
    Dask worker running several threads gives each its own, as the MPC keeps solver state)."""
    import threading

    key = (where, source, batch, threading.get_ident())
    ev = _EVALUATORS.get(key)
    if ev is None:
        import tomllib
        from pathlib import Path

        from toolbox.design.load import parse_design

        design = parse_design(tomllib.loads(source), where, Path(where), source)
        ev = _EVALUATORS[key] = Evaluator(design, batch)
    return ev

