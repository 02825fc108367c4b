"""Benchmark of ``toolbox check designs/`` (issue 8's budget: under 5 s) and ``toolbox --help``
(under 0.3 s).

Runs each as a user does (a fresh process), ``--repeat`` rounds, and prints the median and the
fastest wall time of each. Baselines measured in the same rounds (interleaved, so that they
see the same load from other processes):
- ``toolbox check designs/ --jobs 1``: the serial path (one process, designs one after another);
- a process that only starts Python and imports the toolbox's design loader (the cost no
  command can avoid).
Prints the ratios to them and to the budgets; exits 1 when a median exceeds its budget. The
machine is shared: run it at a quiet moment and look at the load it prints. The runs use the
toolbox's modules as bytecode, as an installation has them (a ``PYTHONDONTWRITEBYTECODE`` in
the environment is dropped for them: compiling some 60 modules from source costs 0.1 s a run).

    python benchmarks/bench_check.py [--designs designs] [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BUDGET_CHECK_S = 5.0
BUDGET_HELP_S = 0.3
TOOLBOX = [sys.executable, "-m", "toolbox"]


ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def wall(cmd: list[str]) -> tuple[float, int]:
    """Wall time [s] of one run of ``cmd`` and its exit status."""
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=ENV)
    return time.perf_counter() - start, proc.returncode


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", default="designs")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    cmds = {
        "import": [sys.executable, "-c", "import toolbox.design"],
        "check": [*TOOLBOX, "check", args.designs, "--quiet"],
        "serial": [*TOOLBOX, "check", args.designs, "--quiet", "--jobs", "1"],
        "help": [*TOOLBOX, "--help"],
    }
    wall(cmds["check"])  # warm-up: compiled C in the cache, files in the page cache
    times: dict[str, list[float]] = {k: [] for k in cmds}
    codes: dict[str, int] = {}
    loads = []
    for _ in range(args.repeat):
        loads.append(os.getloadavg()[0])
        for key, cmd in cmds.items():
            t, codes[key] = wall(cmd)
            times[key].append(t)
    med = {k: statistics.median(v) for k, v in times.items()}
    best = {k: min(v) for k, v in times.items()}
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"{args.repeat} rounds on {cores} cores, load average {min(loads):.2f}-{max(loads):.2f}"
          " at their starts; median (fastest) wall time:")
    print(f"baseline (python + import toolbox.design): {med['import']:.3f} s "
          f"({best['import']:.3f} s)")
    print(f"toolbox check {args.designs} --jobs 1 (serial baseline): {med['serial']:.2f} s "
          f"({best['serial']:.2f} s), exit {codes['serial']}")
    print(f"toolbox check {args.designs}: {med['check']:.2f} s ({best['check']:.2f} s), "
          f"exit {codes['check']}: {med['serial'] / med['check']:.2f}x faster than serial, "
          f"{med['check'] / med['import']:.1f}x the import baseline, "
          f"{med['check'] / BUDGET_CHECK_S:.0%} of the {BUDGET_CHECK_S:g} s budget")
    print(f"toolbox --help: {med['help']:.3f} s ({best['help']:.3f} s): "
          f"{med['help'] / med['import']:.1f}x the import baseline, "
          f"{med['help'] / BUDGET_HELP_S:.0%} of the {BUDGET_HELP_S:g} s budget")
    ok = med["check"] <= BUDGET_CHECK_S and med["help"] <= BUDGET_HELP_S
    print("within budget" if ok else "OVER BUDGET")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
