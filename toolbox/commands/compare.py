"""``toolbox compare DESIGN [--json FILE] [--plot PATH]``: polar+PID vs MPC side by side.

Exit 0 when both controllers reach the target, 1 when one does not (one line per controller
that misses, after the table: which, how far from the target at the end against ``--tolerance``, its
final heading error, and the run's status), 2 on bad input. "Reaches" is ``run_metrics``'s
definition: the true position ends within ``--tolerance`` of the scenario's final point (its
``reach_time_s`` is finite), the run completed, and, with ``--heading-tolerance DEG``, the final
heading is within it of the direction of the reference's last segment (off by default: the
polar law does not regulate the final heading at a point target).
"""

from __future__ import annotations

import argparse

EXAMPLE = """exit status: 0 both controllers reach the target, 1 one does not, 2 bad input.

example:
  toolbox compare designs/compare/ackermann_polar.toml --json metrics.json --plot paths.png
  (writes paths.png and paths_time.png)
"""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.epilog = EXAMPLE
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("design", help="design file (TOML) with [control.polar] and "
                        "[control.mpc]")
    parser.add_argument("--json", metavar="FILE", help="write the metrics as JSON")
    parser.add_argument("--plot", metavar="PATH",
                        help="write the XY plot to PATH (PNG or SVG) and the time histories "
                        "beside it, as <stem>_time<suffix>")
    parser.add_argument("--tolerance", type=float, default=0.01, metavar="M",
                        help="distance to the target counted as reached [m] (default 0.01)")
    parser.add_argument("--heading-tolerance", type=float, default=None, metavar="DEG",
                        help="also require the final heading within DEG of the direction of "
                        "the reference's last segment (default: not judged)")


def run(args: argparse.Namespace) -> int:
    import json
    import math
    from pathlib import Path

    from toolbox.cli import warn_design
    from toolbox.design import load_design
    from toolbox.errors import ToolboxError
    from toolbox.outputs import check_outputs, write_all
    from toolbox.workflows.compare import compare_design
    from toolbox.workflows.run import PLOT_SUFFIXES

    if not (args.tolerance > 0 and math.isfinite(args.tolerance)):
        raise ToolboxError(f"--tolerance must be finite and > 0, got {args.tolerance!r}")
    heading = args.heading_tolerance
    if heading is not None and not (heading > 0 and math.isfinite(heading)):
        raise ToolboxError(f"--heading-tolerance must be finite and > 0 [deg], got {heading!r}")
    plot = Path(args.plot) if args.plot else None
    time_plot = plot.with_name(f"{plot.stem}_time{plot.suffix}") if plot else None
    check_outputs([(args.json, "--json", ()), (plot, "--plot", PLOT_SUFFIXES),
                   (time_plot, "--plot (time histories)", PLOT_SUFFIXES)])
    design = load_design(args.design)
    warn_design(args, design)
    comparison = compare_design(design, tolerance=args.tolerance)
    outputs = []  # all or none, also on a full disk
    if args.json:
        doc = json.dumps(comparison.to_json(), indent=2) + "\n"
        outputs.append((args.json, lambda tmp: tmp.write_text(doc, encoding="utf-8")))
    if plot is not None:
        from toolbox.figures import figure_writer

        figures = comparison.figures()
        outputs += [(plot, figure_writer(figures["xy"], plot)),
                    (time_plot, figure_writer(figures["time"], time_plot))]
    write_all(outputs)
    print(comparison.table())
    misses = missed_targets(comparison, None if heading is None else math.radians(heading))
    for line in misses:  # the verdict, on stdout with the table (as check prints its own)
        print(f"target missed: {line}")
    return 1 if misses else 0


def missed_targets(comparison, heading_tolerance: float | None = None) -> list[str]:
    """One line per controller of ``comparison`` (a ``workflows.compare.Comparison``) that does
    not reach its target (module docstring); ``heading_tolerance`` [rad] or None."""
    import math

    out = []
    for run, m in comparison.metrics.items():
        status = comparison.results[run].status
        err, psi = m["final_position_error_m"], m["final_heading_error_rad"]
        # the final distance within the tolerance: reach_time_s is finite exactly then
        far = not err <= comparison.tolerance  # nan: not reached
        turned = (heading_tolerance is not None
                  and not (math.isfinite(psi) and abs(psi) <= heading_tolerance))
        if not (far or turned or not status.ok):
            continue
        what = []
        if far:
            what.append(f"ends {err:.4g} m from the target, {err - comparison.tolerance:.3g} m "
                        f"beyond the tolerance {comparison.tolerance:g} m")
        else:
            what.append(f"ends {err:.4g} m from the target (tolerance {comparison.tolerance:g} "
                        "m)")
        heading = f"final heading error {psi:.3g} rad ({math.degrees(psi):.3g} deg)"
        if turned:
            heading += (f", {math.degrees(abs(psi) - heading_tolerance):.3g} deg beyond the "
                        f"tolerance {math.degrees(heading_tolerance):g} deg")
        what.append(heading)
        if not status.ok:
            what.append(f"run {status.message}")
        out.append(f"{comparison.design.path}: {run} does not reach the target: "
                   + "; ".join(what))
    return out
