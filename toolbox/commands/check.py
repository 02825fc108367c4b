"""``toolbox check [PATH ...] [--junit FILE] [--json FILE] [--quiet] [--jobs N]``: the CI gate.

Exit 0 when every requirement of every design holds, 1 when any fails (an unstable loop or a
self-check disagreement is a failure too), 2 on bad input (any design file that does not load,
an output that cannot be written: checked before any work, nothing written), 3 on an internal
error.
``--jobs`` runs the designs in worker processes; the output and the exit status are those of a
serial run (``--jobs 1``).
"""

from __future__ import annotations

import argparse

EXAMPLE = """exit status: 0 every requirement holds, 1 one fails, 2 bad input.

example:
  toolbox check designs/ --junit check.xml --json check.json
  toolbox check designs/designed/ackermann_speed_bode.toml --quiet --jobs 1
"""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.epilog = EXAMPLE
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("paths", nargs="*", default=["designs"], metavar="PATH",
                        help="design files or folders (searched recursively for *.toml); "
                             "default: designs/")
    parser.add_argument("--junit", metavar="FILE", help="write JUnit XML (one test case per "
                        "requirement)")
    parser.add_argument("--json", metavar="FILE", help="write margins and results as JSON")
    parser.add_argument("--quiet", action="store_true",
                        help="print only the failing rows (and their design's line) and the "
                        "summary line")
    parser.add_argument("--jobs", type=int, default=None, metavar="N",
                        help="worker processes (default: the cores available); the output is "
                        "the same for any N")


def run(args: argparse.Namespace) -> int:
    from toolbox.cli import say, warn_design
    from toolbox.design import load_design
    from toolbox.errors import ToolboxError
    from toolbox.outputs import check_outputs, write_all
    from toolbox.workflows.check import check_runs
    from toolbox.workflows.check_output import (
        collect_design_files,
        format_table,
        json_text,
        junit_xml,
    )

    if args.jobs is not None and args.jobs < 1:
        raise ToolboxError(f"--jobs must be at least 1, got {args.jobs}")
    check_outputs([(args.junit, "--junit", ()), (args.json, "--json", ())])
    files = collect_design_files(args.paths)
    designs = [load_design(f) for f in files]  # any bad file: exit 2 before any output
    for design in designs:
        warn_design(args, design)
    results = check_runs(designs, args.jobs)
    for check in results:  # what a run shows that no requirement asked (issue 11)
        for message in check.warnings:
            say(args, "warning", message)
    outputs = []  # both or neither, also on a full disk
    if args.junit:
        xml = junit_xml(results)
        outputs.append((args.junit, lambda tmp: tmp.write_text(xml, encoding="utf-8")))
    if args.json:
        doc = json_text(results)
        outputs.append((args.json, lambda tmp: tmp.write_text(doc, encoding="utf-8")))
    write_all(outputs)
    print(format_table(results, quiet=args.quiet))
    return 0 if all(r.passed for r in results) else 1
