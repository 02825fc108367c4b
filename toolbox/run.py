"""Running designs: the functions behind ``toolbox simulate`` (and the check of one design)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from toolbox.design import Design, load_design
from toolbox.errors import AnalysisError, ToolboxError
from toolbox.sim.results import SimulationResult
from toolbox.sim.simulator import simulate

CSV_COLUMNS = {
    "diffdrive": ("t", "x", "y", "theta", "v", "omega", "x_odo", "y_odo", "theta_odo",
                  "v_left_meas", "v_right_meas", "tau_left", "tau_right"),
    "ackermann": ("t", "x", "y", "theta", "v", "omega", "tau", "steering"),
}
PLOT_SUFFIXES = (".png", ".svg")


def run_design(design: Design, *, integrator: str | None = None,
               encoder: str | None = None) -> SimulationResult:
    """Simulate ``design`` with the controller it selects (``design.controller``: the PID
    speed loop, polar + PID, or the MPC), optionally with another integrator or encoder.
    ``result.meta["controller"]`` says which ran."""
    changes: dict = {}
    if integrator is not None:
        changes["integrator"] = integrator
    if encoder is not None:
        if design.kind != "diffdrive":
            raise ToolboxError(f"{design.path}: --encoder applies to the differential drive only")
        changes["encoder_mode"] = encoder
    loop = design.closed_loop(**changes)
    meta = {"design": design.name, "path": str(design.path),
            "integrator": loop.integrator, "encoder": loop.encoder_mode if
            design.kind == "diffdrive" else "none (true pose and speed)", "mode": design.mode,
            "controller": design.controller, "controller_label": design.controller_label,
            "unstable_loops": unstable_loops(design, integrator=integrator, encoder=encoder)}
    if design.controller == "mpc":
        from toolbox.mpc import simulate_mpc

        return simulate_mpc(design, meta=meta, **changes)
    return simulate(loop, design.simulation.duration, meta=meta)


def unstable_loops(design: Design, *, integrator: str | None = None,
                   encoder: str | None = None) -> tuple[tuple[str, tuple[complex, ...]], ...]:
    """(loop, its closed-loop poles on or beyond the stability boundary) of the PID loop the
    simulator runs, when it is unstable as implemented: ``speed`` (Ackermann) or ``wheels``
    (the 2x2 wheel loop; its single-loop views share its closed loop). Empty when stable, and
    for the MPC, which commands the torques itself. A torque limit can hold an unstable loop
    in a limit cycle that completes: the run's summary says so (``summary_text``)."""
    if design.controller == "mpc":
        return ()
    import dataclasses

    import numpy as np

    from toolbox.analysis.loops import design_loops
    from toolbox.analysis.stability import unstable_of

    if integrator is not None:  # the loop as this run runs it
        design = dataclasses.replace(design, simulation=dataclasses.replace(
            design.simulation, integrator=integrator))
    if encoder is not None:
        design = dataclasses.replace(design, encoder=encoder)
    name = "speed" if design.kind == "ackermann" else "wheels"
    try:
        ss = design_loops(design)[name].implemented_ss
        bad = unstable_of(ss.closed_loop_a(), ss.is_discrete)
    except (ArithmeticError, np.linalg.LinAlgError):  # a degenerate loop: check reports it
        return ()
    return ((name, tuple(complex(p) for p in bad)),) if bad.size else ()


def unstable_text(loops: tuple[tuple[str, tuple[complex, ...]], ...]) -> str:
    """One line on the unstable loops of ``unstable_loops`` ("" for none)."""
    return "; ".join(f"loop {name} is UNSTABLE as implemented (closed-loop poles "
                     + ", ".join(f"{p:.6g}" for p in poles) + ")" for name, poles in loops)


def output_checks(csv_path: Any, plot_path: Any) -> list[tuple[Any, str, tuple[str, ...]]]:
    """What ``toolbox simulate`` writes, for ``outputs.check_outputs``."""
    return [(csv_path, "--csv", (".csv",)), (plot_path, "--plot", PLOT_SUFFIXES)]


def write_outputs(design: Design, result: SimulationResult, csv_path: Any = None,
                  plot_path: Any = None) -> None:
    """The CSV (every column, the issue's first) and the plot of a run."""
    from toolbox.outputs import atomic_write_text

    if csv_path is not None:
        first = CSV_COLUMNS[design.kind]
        columns = first + tuple(n for n in result.names if n not in first)
        atomic_write_text(csv_path, result.to_csv(columns=columns))
    if plot_path is not None:
        from toolbox.sim.plotting import save_figure

        save_figure(result.plot().figure, plot_path)


def simulate_design(path: str | Path, *, integrator: str | None = None,
                    encoder: str | None = None, csv_path: str | Path | None = None,
                    plot_path: str | Path | None = None) -> SimulationResult:
    """Load, simulate, and write the CSV and the plot. The outputs are checked before any
    work: a bad design or an unwritable output writes nothing."""
    from toolbox.outputs import check_outputs

    check_outputs(output_checks(csv_path, plot_path))
    design = load_design(path)
    result = run_design(design, integrator=integrator, encoder=encoder)
    write_outputs(design, result, csv_path, plot_path)
    return result


def check_run(design: Design, result: SimulationResult | None = None):
    """``analysis.check.check_design`` with numerical failures of a valid but degenerate design
    (a singular or non-finite loop) as ``AnalysisError`` naming the file, not a traceback."""
    import numpy as np

    from toolbox.analysis.check import check_design

    try:
        return check_design(design, result)
    except ToolboxError:
        raise
    except (ArithmeticError, np.linalg.LinAlgError) as exc:
        raise AnalysisError(f"{design.path}: the loop analysis failed numerically "
                            f"({type(exc).__name__}: {exc}); the loops of this design are "
                            "numerically degenerate") from exc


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


def check_runs(designs: list[Design], jobs: int | None = None) -> list:
    """``[check_run(d) for d in designs]``, on ``jobs`` worker processes (default: the cores
    available): the same results in the same order, the first error (in design order) raised,
    warnings passed on as a serial run gives them (``toolbox.parallel``)."""
    from toolbox.analysis.check import analysis_key
    from toolbox.parallel import available_cores, ordered_map

    jobs = available_cores() if jobs is None else jobs
    if jobs > 1 and any(getattr(d, "robust", None) is not None for d in designs):
        # once here, not once per worker (the samples' inverse CDFs need scipy.special)
        import scipy.special  # noqa: F401

        import toolbox.robust.gate  # noqa: F401
    # designs whose loops are alike in one worker: it analyses them once (check.py's cache)
    return ordered_map(check_run, designs, jobs, cost=check_cost, group=analysis_key)
