"""Benchmark of ``toolbox check designs/`` (issue 3's budget: under 5 s) and ``toolbox --help``
(under 0.3 s).

Runs each as a user does (a fresh process, best of ``--repeat``), and as the baseline measured in
the same run a process that only starts Python and imports the toolbox's design loader (the cost
no command can avoid). Prints the times, their ratio to the baseline and to the budget; exits 1
when a budget is exceeded.

    python benchmarks/bench_check.py [--designs designs] [--repeat 3]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BUDGET_CHECK_S = 5.0
BUDGET_HELP_S = 0.3
TOOLBOX = [sys.executable, "-m", "toolbox"]


def best_of(cmd: list[str], repeat: int) -> tuple[float, int]:
    best, code = float("inf"), 0
    for _ in range(repeat):
        start = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        best = min(best, time.perf_counter() - start)
        code = proc.returncode
    return best, code


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", default="designs")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    base, _ = best_of([sys.executable, "-c", "import toolbox.design"], args.repeat)
    check, code = best_of([*TOOLBOX, "check", args.designs, "--quiet"], args.repeat)
    helptime, _ = best_of([*TOOLBOX, "--help"], args.repeat)
    print(f"baseline (python + import toolbox.design): {base:.3f} s")
    print(f"toolbox check {args.designs}: {check:.3f} s  ({check / base:.1f}x baseline, "
          f"{check / BUDGET_CHECK_S:.0%} of the {BUDGET_CHECK_S:g} s budget), exit {code}")
    print(f"toolbox --help: {helptime:.3f} s  ({helptime / base:.1f}x baseline, "
          f"{helptime / BUDGET_HELP_S:.0%} of the {BUDGET_HELP_S:g} s budget)")
    ok = check <= BUDGET_CHECK_S and helptime <= BUDGET_HELP_S
    print("within budget" if ok else "OVER BUDGET")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
