"""Benchmark: the sweeps' single-loop margins (``batched_margins.siso_margins``) with the grid
pass compiled (``toolbox/robust/gridc.py``) against numpy's scan of the same grid as
baseline.

One command:  python benchmarks/bench_sweep_margins.py  [--repeat R] [designs...]

Each robust design's loops are built for its own samples (the stacks its sweep analyses);
the margins its requirements ask for are then computed both ways, rounds interleaved (a load
that comes and goes hits both alike). Printed per design: the median and fastest wall time
of each, the ratio of the medians, and whether the two gave the same margins to the last bit;
then the machine's load average (the machines are shared: compare ratios, not absolute
times).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DESIGNS = ("designs/robust/ackermann_point_robust.toml",
           "designs/robust/diffdrive_line_robust.toml",
           "designs/robust/turtlebot3_burger_robust.toml")


def stacks_of(path: Path) -> list[tuple]:
    """(stack, keys) of every single-loop margin evaluation of the design's own sweep."""
    import toolbox.robust.evaluate as evaluate
    from toolbox.design import load_design
    from toolbox.robust.sweep import sweep_design

    seen: list[tuple] = []
    original = evaluate.siso_margins

    def record(stack, keys=None):
        seen.append((stack, keys))
        return original(stack, keys)

    evaluate.siso_margins = record
    try:
        sweep_design(load_design(path), search_iterations=0, workers=1)
    finally:
        evaluate.siso_margins = original
    return seen


def margins_time(stacks: list[tuple], compiled: bool) -> tuple[float, list[dict]]:
    """(wall time [s], results) of every stack's margins, the grid pass compiled or not."""
    from toolbox.robust import gridc
    from toolbox.robust.batched_margins import siso_margins

    native = gridc.load
    if not compiled:
        gridc.load = lambda: None
    try:
        start = time.perf_counter()
        out = [siso_margins(stack, keys) for stack, keys in stacks]
        return time.perf_counter() - start, out
    finally:
        gridc.load = native


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("designs", nargs="*", default=list(DESIGNS))
    parser.add_argument("--repeat", type=int, default=5, metavar="R")
    args = parser.parse_args(argv)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the toolbox's commands
    from toolbox.robust import gridc

    if gridc.load() is None:
        print("no C compiler here: the grid pass runs in numpy, nothing to compare")
        return 1
    from toolbox.errors import ToolboxError

    try:  # every design loaded and swept before any timing: a bad one is one line, exit 2
        all_stacks = [stacks_of(ROOT / path) for path in args.designs]
    except ToolboxError as exc:
        print(f"bench_sweep_margins: error: {exc}", file=sys.stderr)
        return 2
    load_before = os.getloadavg()
    print(f"{'design':46s} {'robots':>6s} {'compiled ms':>12s} {'(min)':>7s} "
          f"{'numpy ms':>9s} {'(min)':>7s} {'ratio':>6s}  same")
    for path, stacks in zip(args.designs, all_stacks, strict=True):
        margins_time(stacks, True)  # untimed: first calls (the library loads, caches warm)
        new, old = [], []
        for _ in range(max(1, args.repeat)):
            t_new, r_new = margins_time(stacks, True)
            t_old, r_old = margins_time(stacks, False)
            new.append(t_new)
            old.append(t_old)
        same = all(np.array_equal(a[k], b[k], equal_nan=True)
                   for a, b in zip(r_new, r_old, strict=True) for k in a)
        robots = sum(stack.n for stack, _ in stacks)
        med_new, med_old = statistics.median(new), statistics.median(old)
        print(f"{path:46s} {robots:6d} {1e3 * med_new:12.0f} {1e3 * min(new):7.0f} "
              f"{1e3 * med_old:9.0f} {1e3 * min(old):7.0f} {med_old / med_new:6.2f}  "
              f"{'yes' if same else 'NO'}")
    print(f"ratio: numpy median / compiled median; robots: loops analysed (samples x loops). "
          f"machine: {os.cpu_count()} cores, load average {load_before[0]:.2f} before and "
          f"{os.getloadavg()[0]:.2f} after (1 min)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
