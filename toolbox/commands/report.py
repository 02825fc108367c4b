"""``toolbox report [PATH ...] [--out reports/] [--force] [--jobs N]``.

Exit status as every command: 0 every design passes, 1 a requirement or a run fails, 2 a
design file does not load (its one-line message is printed, as every command prints it) or an
output cannot be written, 3 an internal error in a stage (the traceback is in that design's
``results.json``). The worst design decides; every design still gets its page.
"""

from __future__ import annotations

import argparse

EXAMPLE = """Each design gets <out>/<folder>/report.html and results.json, the folder named by the
design file's path below the common folder of the PATHs (designs/seed/x.toml: seed-x); an
index.html lists them all with status, worst margin and final error.

example:
  toolbox report designs/ --out reports/ --jobs 2
  toolbox report designs/seed/ackermann_speed.toml --force
"""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.epilog = EXAMPLE
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("paths", nargs="*", metavar="PATH", default=["designs"],
                        help="design files or folders of them, searched recursively for *.toml "
                        "(default: designs/)")
    parser.add_argument("--out", default="reports", metavar="DIR",
                        help="folder of the reports (default: reports/)")
    parser.add_argument("--force", action="store_true",
                        help="redo every report, also those whose inputs have not changed")
    parser.add_argument("--jobs", type=int, default=None, metavar="N",
                        help="designs reported in parallel (default: up to 2)")


def run(args: argparse.Namespace) -> int:
    import sys
    import time
    from pathlib import Path

    from toolbox.cli import say
    from toolbox.errors import ToolboxError
    from toolbox.report.build import build_reports
    from toolbox.report.cache import RESULTS_NAME

    if args.jobs is not None and args.jobs < 1:
        raise ToolboxError(f"--jobs must be at least 1, got {args.jobs}")

    start = time.perf_counter()
    rendered = [0, 0]  # designs rendered, designs skipped

    def progress(done: int, total: int, entry) -> None:
        rendered[entry.skipped] += 1
        if entry.skipped:
            what = "unchanged, skipped"
        else:
            # the stages of this design, and the time left at this run's pace so far
            stages = ", ".join(f"{k} {v:.1f}" for k, v in entry.stages if v >= 0.05)
            left = (time.perf_counter() - start) / rendered[0] * (total - done)
            what = f"{entry.seconds:.1f} s" + (f": {stages}" if stages else "")
            if done < total:
                what += f"; about {left:.0f} s left"
        print(f"[{done}/{total}] {entry.slug}: {entry.status} ({what})", file=sys.stderr,
              flush=True)
        for message in entry.warnings:
            say(args, "warning", message)
        for stage, message, internal in entry.failures:
            if internal:
                where = Path(args.out) / entry.slug / RESULTS_NAME
                say(args, "internal error", f"{entry.design_file}: {stage}: {message} (a bug "
                    f"in the toolbox; the traceback is in {where})")
            else:
                say(args, "error", message)

    run_ = build_reports(args.paths, args.out, force=args.force, jobs=args.jobs,
                         progress=progress)
    counts = ", ".join(f"{n} {s}" for s, n in sorted(run_.counts.items()))
    print(f"{run_.index} ({counts})")
    return run_.exit_code
