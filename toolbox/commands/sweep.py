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
    parser.add_argument("--search-budget", type=float, default=None, metavar="F",
                        help="the search evaluates at most F x the samples robots (default "
                        "0.2: at most about a third of the sweep's time; inf: no bound)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


class ProgressLine:
    """The phase, robots done of the phase's, the rate and the time left (this phase and what
    the later ones may still evaluate, at the rate measured so far), rewritten in place on
    stderr; a new line per phase."""

    def __init__(self, stream=None) -> None:
        self.stream = sys.stderr if stream is None else stream  # the one of this call
        self.t0 = time.perf_counter()
        self.phase = ""
        self.evaluated = 0  # robots of the phases before this one
        self.done = 0

    def __call__(self, step) -> None:
        now = time.perf_counter()
        if step.phase != self.phase:
            if self.phase:
                self.stream.write("\n")
            self.evaluated += self.done
            self.phase, self.done = step.phase, 0
        self.done = step.done
        elapsed = now - self.t0
        count = self.evaluated + step.done
        rate = count / elapsed if elapsed > 0 and count else 0.0
        remaining = max(step.total - step.done, 0) + step.later
        left = f"{remaining / rate:.0f} s left" if rate > 0 else "time left unknown"
        if step.phase == "sensitivity":
            text = f"  sensitivity ({'done' if step.done else 'ranking the parameters'})"
        else:
            text = (f"  {step.phase}: {step.done}/{step.total} robots, {rate:.0f} robots/s, "
                    f"{left}")
            if step.later:
                text += f" (with up to {step.later} robots of the worst-case search)"
        self.stream.write(f"\r{text:<100s}")
        self.stream.flush()

    def close(self) -> None:
        if self.phase:
            self.stream.write("\n")
            self.stream.flush()


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from toolbox.design import load_design
    from toolbox.errors import ToolboxError
    from toolbox.outputs import check_outputs, write_all
    from toolbox.robust import sweep_design
    from toolbox.robust.worstcase import SEARCH_BUDGET

    plot = Path(args.plot) if args.plot else None
    sensitivity = plot.with_name(f"{plot.stem}_sensitivity{plot.suffix}") if plot else None
    # every output checked before any work: a sweep is long (docs: Errors and exit status)
    check_outputs([(args.json, "--json", ()), (plot, "--plot", (".png", ".svg")),
                   (sensitivity, "--plot (sensitivity map)", (".png", ".svg"))])
    if args.search < 0:
        raise ToolboxError(f"--search must be >= 0, got {args.search}")
    budget = SEARCH_BUDGET if args.search_budget is None else args.search_budget
    design = load_design(args.design)
    progress = None if args.quiet else ProgressLine()
    try:
        result = sweep_design(design, args.samples, args.seed, workers=args.workers,
                              scheduler=args.scheduler, progress=progress,
                              search_iterations=args.search, search_budget=budget)
    finally:
        if progress is not None:
            progress.close()
    print(result.table())
    search = (f"; the worst-case search {result.search_s:.1f} s of it" if result.search
              else "")
    print(f"({result.samples} samples in {result.elapsed_s:.1f} s on {result.executor}"
          f"{search}; closed loop: {result.engine})", file=sys.stderr)
    outputs = []  # all or none, also on a full disk
    if args.json:
        doc = json.dumps(result.to_json(), indent=2, allow_nan=False) + "\n"
        outputs.append((args.json, lambda tmp: tmp.write_text(doc, encoding="utf-8")))
    if plot is not None:
        from toolbox.figures import figure_writer

        figures = result.figures()
        outputs += [(plot, figure_writer(figures["histograms"], plot)),
                    (sensitivity, figure_writer(figures["sensitivity"], sensitivity))]
    write_all(outputs)
    return 0 if result.passed else 1
