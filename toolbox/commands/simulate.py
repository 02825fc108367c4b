"""``toolbox simulate DESIGN [--csv OUT.csv] [--plot OUT.png]``.

Exit 0 when the run completes, 1 when it diverged or went non-finite (the summary says where;
the CSV and the plot hold the run up to there), 2 on bad input. A design whose PID loop is
unstable as implemented gets one warning line on stderr whatever the run did: a torque limit can
turn the instability into a limit cycle that completes (``toolbox check`` fails such a design).
"""

from __future__ import annotations

import argparse

EXAMPLE = """exit status: 0 the run completed, 1 it diverged (or went non-finite), 2 bad input.

example:
  toolbox simulate designs/seed/diffdrive_trajectory.toml --csv run.csv --plot run.png
  toolbox simulate designs/seed/diffdrive_trajectory.toml --integrator rk4 --encoder counter
"""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.epilog = EXAMPLE
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("design", help="design file (TOML)")
    parser.add_argument("--csv", metavar="OUT.csv", help="write every signal as CSV (a header "
                        "row of names; floats exactly, as repr)")
    parser.add_argument("--plot", metavar="OUT.png", help="write the overview plot (PNG or SVG, "
                        "by suffix)")
    parser.add_argument("--integrator", choices=("seed", "rk4"),
                        help="override the design's integrator (seed: the course's Euler; rk4: "
                        "RK4 with the design's substeps)")
    parser.add_argument("--encoder", choices=("seed", "counter", "ideal"),
                        help="override the design's encoder mode (differential drive only)")


def run(args: argparse.Namespace) -> int:
    from toolbox.cli import say, warn_design
    from toolbox.design import load_design
    from toolbox.errors import ExitCode
    from toolbox.outputs import check_outputs
    from toolbox.workflows.run import output_checks, run_design, unstable_text, write_outputs

    check_outputs(output_checks(args.csv, args.plot))  # before any work: all or nothing
    design = load_design(args.design)
    warn_design(args, design)
    result = run_design(design, integrator=args.integrator, encoder=args.encoder)
    unstable = result.meta.get("unstable_loops", ())
    if unstable:
        say(args, "warning", f"{design.path}: {unstable_text(unstable)}: "
            + ("the torque limit holds it in a bounded run that is not the design's linear "
               "behaviour" if result.status.ok else "the run diverged")
            + "; toolbox check fails this design")
    write_outputs(design, result, args.csv, args.plot)
    print(result.summary_text())
    return ExitCode.OK if result.status.ok else ExitCode.FAILED
