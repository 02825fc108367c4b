"""What a report is made of: the outcome of each stage of one design, computed once.

``collect(path, ...)`` loads, simulates, checks, compares and sweeps a design, each stage
handing what it computed to the next (the loops built once, the run checked, the check's
analysis and sweep reused by the comparison and the robustness section); a stage that fails is
recorded as a ``Failure`` (what failed and why) instead of stopping the report.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from toolbox.errors import ToolboxError

if TYPE_CHECKING:
    from toolbox.design.schema import Design
    from toolbox.robust.sweep import SweepResult
    from toolbox.sim.results import SimulationResult
    from toolbox.workflows.check import DesignCheck
    from toolbox.workflows.compare import Comparison

STAGES = ("load", "simulate", "check", "compare", "robustness")


@dataclass(frozen=True)
class Failure:
    """A stage that did not deliver: ``unavailable`` when its module is not in this toolbox."""

    stage: str
    message: str
    detail: str = ""
    unavailable: bool = False

    def to_json(self) -> dict[str, object]:
        return {"stage": self.stage, "message": self.message, "unavailable": self.unavailable,
                "detail": self.detail}


@dataclass(frozen=True)
class ReportData:
    """Everything one page and its results.json show."""

    path: Path
    slug: str
    key: str
    provenance: dict[str, Any]
    design: Design | None = None  # when it loaded
    result: SimulationResult | None = None
    check: DesignCheck | None = None  # with the loops it analysed (``check.systems``)
    comparison: Comparison | None = None
    sweep: SweepResult | None = None  # the robustness section's, with the worst-case search
    failures: dict[str, Failure] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.design.name if self.design is not None else self.path.stem

    @property
    def status(self) -> str:
        """``error`` (a stage did not load, run, check or compare), ``fail``, ``pass``, or
        ``unchecked`` (the check is not part of this toolbox). A design with an errored stage
        is never ``pass``."""
        if any(not f.unavailable for f in self.failures.values()):
            return "error"
        if self.result is not None and not self.result.status.ok:
            return "fail"
        if self.check is None:
            return "unchecked"
        return "pass" if bool(self.check.passed) else "fail"

    @property
    def status_reason(self) -> str:
        for stage in STAGES:
            failure = self.failures.get(stage)
            if failure is not None and not failure.unavailable:
                return f"{stage} failed: {failure.message}"
        if self.result is not None and not self.result.status.ok:
            return f"simulation {self.result.status.reason}: {self.result.status.message}"
        if self.check is None:
            failure = self.failures.get("check")
            if failure is not None and not failure.unavailable:
                return f"check failed: {failure.message}"
            return f"requirements not checked: {failure.message}" if failure else \
                "requirements not checked"
        if self.check.passed:
            return "every requirement met"
        failed = [r.name for r in getattr(self.check, "requirements", ()) if not r.passed]
        return "failed: " + ", ".join(failed) if failed else "check failed"


def failure_of(stage: str, exc: BaseException, module: str = "") -> Failure:
    """A ``Failure`` from an exception: user errors in one line, surprises with a traceback."""
    if isinstance(exc, ModuleNotFoundError) and module and (exc.name or "").startswith(module):
        return Failure(stage, f"{exc.name} is not part of this toolbox yet", unavailable=True)
    if isinstance(exc, ToolboxError):
        return Failure(stage, str(exc))
    detail = "".join(traceback.format_exception(exc))
    return Failure(stage, f"{type(exc).__name__}: {exc}", detail)


def collect(path: Path, slug: str, key: str) -> ReportData:
    """Run every stage of the design at ``path``; never raises for a bad design."""
    from toolbox.report.provenance import provenance

    failures: dict[str, Failure] = {}
    seconds: dict[str, float] = {}

    def stage(name: str, run, module: str = "") -> Any:
        """Time one stage; a failure is recorded for the page, never raised."""
        t0 = time.perf_counter()
        try:
            return run()
        except Exception as exc:
            failures[name] = failure_of(name, exc, module)
            return None
        finally:
            seconds[name] = time.perf_counter() - t0

    def load():
        from toolbox.design import load_design

        return load_design(path)

    loops: dict | None = None

    def simulate():
        nonlocal loops
        from toolbox.workflows.run import run_design

        try:
            from toolbox.analysis.loops import design_loops

            loops = design_loops(design)  # built once: the run, the check and the page
        except Exception:  # a degenerate loop: the check stage reports it
            loops = None
        return run_design(design, loops=loops)

    def check():
        from toolbox.workflows.check import check_run

        return check_run(design, result, loops=loops)  # reuses the run and the loops

    def compare():
        from toolbox.workflows.compare import compare_design

        return compare_design(design, pid_analyses=checked.loops if checked else None)

    def robustness():
        from toolbox.robust.report import report_sweep

        return report_sweep(design, checked.sweep if checked is not None else None)

    design = stage("load", load)
    result = checked = comparison = sweep = None
    if design is not None:
        result = stage("simulate", simulate)
        checked = stage("check", check, "toolbox.workflows.check")
        if design.mpc is not None:
            comparison = stage("compare", compare, "toolbox.workflows.compare")
        if design.uncertainty is not None:
            sweep = stage("robustness", robustness, "toolbox.robust")

    return ReportData(path=path, slug=slug, key=key, provenance=provenance(path), design=design,
                      result=result, check=checked, comparison=comparison, sweep=sweep,
                      failures=failures, seconds=seconds)
