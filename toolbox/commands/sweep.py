"""``toolbox sweep DESIGN [--samples N] [--seed S] [--json OUT] [--plot OUT] [--workers K]
[--scheduler ADDRESS]``: Monte-Carlo over the design's ``[uncertainty]``.

Prints a table per requirement (yield, worst value and its sample, quantiles, worst found by
a local search, sensitivity) and the overall yield; progress on stderr. Exit 0, or 1 when the
design has ``[requirements.robust]`` and a minimum yield is not met; 2 on bad input.
"""

from __future__ import annotations

import argparse
import sys
import time


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("design", help="design file (TOML) with an [uncertainty] section")
    parser.add_argument("--samples", type=int, metavar="N",
                        help="number of samples (default: uncertainty.samples)")
    parser.add_argument("--seed", type=int, metavar="S",
                        help="SeedSequence entropy (default: uncertainty.seed)")
    parser.add_argument("--json", metavar="OUT", help="write the results as JSON")
    parser.add_argument("--plot", metavar="OUT", help="write the histograms (PNG or SVG) and "
                        "the sensitivity map beside it, as <stem>_sensitivity<suffix>")
    parser.add_argument("--workers", type=int, metavar="K", help="local processes (1: this "
                        "process; default: this process for small sweeps, else every core)")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="run the chunks on a running "
                        "dask.distributed scheduler, e.g. tcp://host:8786")
    parser.add_argument("--search", type=int, default=10, metavar="ROUNDS",
                        help="rounds of the worst-case local search (0: none; default 10)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


class ProgressLine:
    """Samples done, rate and the time left, rewritten in place on stderr."""

    def __init__(self, stream=sys.stderr) -> None:
        self.stream = stream
        self.t0 = time.perf_counter()

    def __call__(self, done: int, total: int) -> None:
        elapsed = time.perf_counter() - self.t0
        rate = done / elapsed if elapsed > 0 else 0.0
        left = (total - done) / rate if rate > 0 else float("inf")
        end = "\n" if done >= total else ""
        self.stream.write(f"\r  {done}/{total} samples, {rate:.0f} samples/s, "
                          f"{left:.0f} s left   {end}")
        self.stream.flush()


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from toolbox.design import load_design
    from toolbox.errors import ToolboxError
    from toolbox.outputs import atomic_write_text
    from toolbox.robust import sweep_design

    plot = Path(args.plot) if args.plot else None
    for out in (Path(args.json) if args.json else None, plot):
        if out is not None and str(out.parent) and not out.parent.is_dir():
            raise ToolboxError(f"{out}: the folder {out.parent} does not exist")
    if plot is not None and plot.suffix.lower() not in (".png", ".svg"):
        raise ToolboxError(f"{plot}: plot files must end in .png or .svg")
    if args.search < 0:
        raise ToolboxError(f"--search must be >= 0, got {args.search}")
    design = load_design(args.design)
    progress = None if args.quiet else ProgressLine()
    result = sweep_design(design, args.samples, args.seed, workers=args.workers,
                          scheduler=args.scheduler, progress=progress,
                          search_iterations=args.search)
    print(result.table())
    print(f"({result.samples} samples in {result.elapsed_s:.1f} s on {result.executor}; "
          f"closed loop: {result.engine})", file=sys.stderr)
    if args.json:
        atomic_write_text(args.json, json.dumps(result.to_json(), indent=2, allow_nan=False)
                          + "\n")
    if plot is not None:
        from toolbox.figures import save_figure

        figures = result.figures()
        save_figure(figures["histograms"], plot)
        save_figure(figures["sensitivity"], plot.with_name(f"{plot.stem}_sensitivity"
                                                           f"{plot.suffix}"))
    return 0 if result.passed else 1
