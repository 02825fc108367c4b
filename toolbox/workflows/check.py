"""Checking a design: ``check_design(design)`` evaluates every requirement of ``toolbox check``.

The orchestration only: it builds the design's loops once, analyses them
(``analysis.loop_analysis``), runs the design where a requirement or a warning needs its run
(``workflows.run``), sweeps it where ``[requirements.robust]`` asks (``robust.sweep``), and
returns all of it in one ``DesignCheck``: the verdicts (``analysis.verdicts``) and the data
they were judged on, so that the report draws from the same value and computes nothing again.

The polar (outer) loop is linearised about its reference (``analysis.outer_loop``): its local
poles are in ``outer`` and the JSON, and a locally unstable, oscillatory or too fast outer loop
is a warning (not a failure: the scenario requirements judge what the robot does).

Every loop always gets two implicit requirements: its implemented closed loop is stable (an
unstable loop fails with its poles, it is not bad input), and its margins pass the self-check.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from toolbox.analysis.loop_analysis import LoopAnalysis, analyse_loops, analysis_key
from toolbox.analysis.loops import Loop, design_loops
from toolbox.analysis.outer_loop import OuterLoop, analyse_outer_loop
from toolbox.analysis.verdicts import (
    RequirementResult,
    loop_results,
    run_warnings,
    scenario_results,
    validate_scenario,
    warnings_need_run,
)
from toolbox.errors import AnalysisError, ToolboxError
from toolbox.workflows.run import run_design

if TYPE_CHECKING:
    from toolbox.design.schema import Design
    from toolbox.robust.sweep import SweepResult
    from toolbox.sim.results import SimulationResult


@dataclass(frozen=True)
class DesignCheck:
    """The verdicts of one design (``requirements``, ``warnings``, the loops' margins in
    ``loops``) and the data they were judged on: the loops as systems (``systems``), the run
    (``run``, None where nothing needed it) and the sweep of ``[requirements.robust]``
    (``sweep``). ``verdicts()`` drops the data (what ``toolbox check`` prints needs none)."""

    name: str
    path: str
    loops: dict[str, LoopAnalysis]
    requirements: list[RequirementResult] = field(default_factory=list)
    warnings: tuple[str, ...] = ()  # what the run shows that no requirement asked about
    systems: dict[str, Loop] | None = field(default=None, repr=False, compare=False)
    run: SimulationResult | None = field(default=None, repr=False, compare=False)
    sweep: SweepResult | None = field(default=None, repr=False, compare=False)
    outer: OuterLoop | None = None  # the polar loop linearised (analysis/outer_loop.py)

    @property
    def passed(self) -> bool:
        return all(r.passed for r in self.requirements)

    def failures(self) -> list[RequirementResult]:
        return [r for r in self.requirements if not r.passed]

    def verdicts(self) -> DesignCheck:
        """The same check without its data (small to send between processes)."""
        return dataclasses.replace(self, systems=None, run=None, sweep=None)

    def to_json(self) -> dict:
        return {
            "name": self.name, "path": self.path, "passed": bool(self.passed),
            "loops": {name: la.to_json() for name, la in self.loops.items()},
            "requirements": [r.to_json() for r in self.requirements],
            "warnings": list(self.warnings),
            "outer_loop": None if self.outer is None else self.outer.to_json(),
        }


def check_design(design: Design, result: SimulationResult | None = None, *,
                 loops: dict[str, Loop] | None = None) -> DesignCheck:
    """Analyse every loop and evaluate every requirement of ``design``.

    ``result``: the design's own run (``workflows.run.run_design``) and ``loops`` its loops
    (``design_loops``) when the caller has them already: nothing is computed twice."""
    loops = design_loops(design) if loops is None else loops
    analyses = analyse_loops(design, loops)
    results = loop_results(design, loops, analyses)
    req = design.requirements
    if req is not None and req.scenario is not None:
        validate_scenario(design)
        if result is None:
            result = run_design(design, loops=loops)
        results.extend(scenario_results(design, result))
    if result is None and warnings_need_run(design):
        result = run_design(design, loops=loops)
    outer = analyse_outer_loop(design, analyses)
    warnings = run_warnings(design, result)
    if outer is not None and outer.findings:
        warnings += (f"{design.path}: " + "; ".join(outer.findings),)
    sweep = None
    if design.robust is not None:  # [requirements.robust]: a sweep
        from toolbox.robust.gate import robust_results
        from toolbox.robust.sweep import sweep_design

        sweep = sweep_design(design, search_iterations=0)
        results.extend(robust_results(sweep))
    return DesignCheck(design.name, str(design.path), analyses, results, warnings,
                       systems=loops, run=result, sweep=sweep, outer=outer)


def check_run(design: Design, result: SimulationResult | None = None, *,
              loops: dict[str, Loop] | None = None) -> DesignCheck:
    """``check_design`` with numerical failures of a valid but degenerate design (a singular
    or non-finite loop) as ``AnalysisError`` naming the file, not a traceback."""
    import numpy as np

    try:
        return check_design(design, result, loops=loops)
    except ToolboxError:
        raise
    except (ArithmeticError, np.linalg.LinAlgError) as exc:
        raise AnalysisError(f"{design.path}: the loop analysis failed numerically "
                            f"({type(exc).__name__}: {exc}); the loops of this design are "
                            "numerically degenerate") from exc


def check_verdicts(design: Design) -> DesignCheck:
    """``check_run(design).verdicts()``: what a worker of ``check_runs`` sends back."""
    return check_run(design).verdicts()


def check_cost(design: Design) -> float:
    """A rough cost of ``check_run(design)`` [s of CPU on this project's machines], only to
    start the longest designs first: a sweep of [requirements.robust] (its samples' runs and
    margins), an MPC's build, the 2x2 wheel loop's analysis, a scenario's simulation."""
    sim = design.simulation
    steps = sim.duration / sim.dt * max(1, sim.substeps)
    diffdrive = design.kind == "diffdrive"
    cost = 0.2 if diffdrive else 0.04  # margins and self-checks
    req = design.requirements
    if req is not None and req.scenario is not None:
        cost += steps * (1e-5 if design.controller == "mpc" else 1e-6)
        cost += 0.15 if design.controller == "mpc" else 0.0  # the MPC's build, C cached
    if getattr(design, "robust", None) is not None and design.uncertainty is not None:
        # per robot: its batched run, and its batched margins (the 2x2 loop's cost more)
        cost += design.uncertainty.samples * (steps * 1.2e-7 + (1.5e-3 if diffdrive else 8e-4))
    return cost


def check_runs(designs: list[Design], jobs: int | None = None) -> list[DesignCheck]:
    """``[check_verdicts(d) for d in designs]``, on ``jobs`` worker processes (default: the
    cores available): the same results in the same order, the first error (in design order)
    raised, warnings passed on as a serial run gives them (``toolbox.parallel``)."""
    from toolbox.parallel import available_cores, ordered_map

    jobs = available_cores() if jobs is None else jobs
    if jobs > 1 and any(d.robust is not None for d in designs):
        # once here, not once per worker (the samples' inverse CDFs need scipy.special)
        import scipy.special  # noqa: F401

        import toolbox.robust.gate
        import toolbox.robust.sweep  # noqa: F401
    # designs whose loops are alike in one worker: it analyses them once (the analysis cache
    # of ``analysis.loop_analysis``, keyed by the loops' numbers)
    return ordered_map(check_verdicts, designs, jobs, cost=check_cost, group=analysis_key)
