"""Running a design: the functions behind ``toolbox simulate``, and the run that ``check`` and
the report judge."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from toolbox.design import Design, load_design
from toolbox.errors import ToolboxError
from toolbox.sim.results import SimulationResult
from toolbox.sim.simulator import simulate

if TYPE_CHECKING:
    from toolbox.analysis.loops import Loop

CSV_COLUMNS = {
    "diffdrive": ("t", "x", "y", "theta", "v", "omega", "x_odo", "y_odo", "theta_odo",
                  "v_left_meas", "v_right_meas", "tau_left", "tau_right"),
    "ackermann": ("t", "x", "y", "theta", "v", "omega", "tau", "steering"),
}
PLOT_SUFFIXES = (".png", ".svg")


def run_design(design: Design, *, integrator: str | None = None,
               encoder: str | None = None, loops: dict[str, Loop] | None = None
               ) -> SimulationResult:
    """Simulate ``design`` with the controller it selects (``design.controller``: the PID
    speed loop, polar + PID, or the MPC), optionally with another integrator or encoder.
    ``result.meta["controller"]`` says which ran. ``loops``: the design's ``design_loops``
    when the caller has them (used only where the run changes neither integrator nor
    encoder)."""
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
            "unstable_loops": unstable_loops(design, integrator=integrator, encoder=encoder,
                                             loops=loops)}
    if design.controller == "mpc":
        from toolbox.mpc import simulate_mpc

        return simulate_mpc(design, meta=meta, **changes)
    return simulate(loop, design.simulation.duration, meta=meta)


def unstable_loops(design: Design, *, integrator: str | None = None,
                   encoder: str | None = None, loops: dict[str, Loop] | None = None
                   ) -> tuple[tuple[str, tuple[complex, ...]], ...]:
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
        loops = None
    if encoder is not None:
        design = dataclasses.replace(design, encoder=encoder)
        loops = None
    name = "speed" if design.kind == "ackermann" else "wheels"
    try:
        ss = (design_loops(design) if loops is None else loops)[name].implemented_ss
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
    """The CSV (every column, the issue's first) and the plot of a run: both or neither
    (``outputs.write_all``)."""
    from toolbox.outputs import write_all

    outputs = []
    if csv_path is not None:
        first = CSV_COLUMNS[design.kind]
        columns = first + tuple(n for n in result.names if n not in first)
        text = result.to_csv(columns=columns)
        outputs.append((csv_path, lambda tmp: tmp.write_text(text, encoding="utf-8")))
    if plot_path is not None:
        from toolbox.figures import figure_writer

        outputs.append((plot_path, figure_writer(result.plot().figure, plot_path)))
    write_all(outputs)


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
