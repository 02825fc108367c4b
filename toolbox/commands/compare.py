"""``toolbox compare DESIGN [--json FILE] [--plot PATH]``: polar+PID vs MPC side by side."""

from __future__ import annotations

import argparse

EXAMPLE = """example:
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
    return 0
