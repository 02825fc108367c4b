"""Benchmark of ``toolbox report`` over every shipped design (issue 5's speed budget).

Measures, as a user runs it (a fresh ``toolbox report`` process each time):
  1. clean cache: every design reported into an empty folder (budget 90 s, issue 20's first
     run on a fresh machine);
  2. ``--force`` on the same folder: every design redone, nothing compiled again and no
     figure whose numbers did not change drawn again (budget 30 s);
  3. rerun with nothing changed: every design skipped (budget 3 s);
and, as the baseline measured in the same run, one process that loads and simulates every
design without reporting (the work no report can avoid). Prints the times, their ratio to the
baseline and to the budget; exits 1 when a budget is exceeded.

    python benchmarks/bench_report.py [--designs designs] [--jobs N] [--cold]

``--cold`` also empties the compiled-loop cache (``$WMR_TOOLBOX_CACHE``, see
``toolbox/compiled.py``) for the measured runs, as on a fresh machine: the first run then
compiles the closed loops too.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BUDGET_CLEAN_S = 90.0
BUDGET_FORCE_S = 30.0
BUDGET_RERUN_S = 3.0

BASELINE = """
import sys
from pathlib import Path
from toolbox.design import load_design
from toolbox.workflows.run import run_design
for path in sorted(Path(sys.argv[1]).rglob("*.toml")):
    try:
        run_design(load_design(path))
    except Exception as exc:
        print(path, exc, file=sys.stderr)
"""


def timed(cmd: list[str], env: dict | None = None
          ) -> tuple[float, float, subprocess.CompletedProcess]:
    """(wall [s], CPU of the command and its workers [s], the finished process)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, done


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", default="designs", help="folder of designs (default: all)")
    parser.add_argument("--jobs", type=int, default=None, help="toolbox report --jobs")
    parser.add_argument("--cold", action="store_true",
                        help="also start from an empty compiled-loop cache")
    args = parser.parse_args()
    toolbox = [sys.executable, "-m", "toolbox"]
    n = len(list((ROOT / args.designs).rglob("*.toml")))
    out = Path(tempfile.mkdtemp(prefix="bench_report_"))
    env = dict(os.environ)
    if args.cold:
        env["WMR_TOOLBOX_CACHE"] = str(out / "compiled")
    try:
        report = [*toolbox, "report", args.designs, "--out", str(out / "reports")]
        if args.jobs is not None:
            report += ["--jobs", str(args.jobs)]
        from toolbox.report.provenance import source_hash

        source = source_hash()
        base_s, base_cpu, base = timed([sys.executable, "-c", BASELINE, args.designs])
        clean_s, clean_cpu, clean = timed(report, env)
        compiled_before = sorted(p.name for p in (out / "compiled").glob("*.so"))
        force_s, force_cpu, force = timed([*report, "--force"], env)
        compiled_after = sorted(p.name for p in (out / "compiled").glob("*.so"))
        rerun_s, rerun_cpu, rerun = timed(report, env)
        source_hash.cache_clear()
        edited = source_hash() != source
    finally:
        shutil.rmtree(out, ignore_errors=True)
    for name, done in (("baseline", base), ("clean", clean), ("force", force),
                       ("rerun", rerun)):
        if done.returncode != 0:
            print(f"{name} failed ({done.returncode}):\n{done.stderr}", file=sys.stderr)
            return 2
    skipped = rerun.stderr.count("unchanged, skipped")
    load = os.getloadavg()[0]
    print(f"designs: {n}  (jobs: {args.jobs or 'default'}; {os.cpu_count()} CPUs; "
          f"load average {load:.2f} at the end; compiled-loop cache "
          f"{'empty at the start' if args.cold else 'as it is'})")
    print(f"baseline: load + simulate every design, one process: {base_s:6.2f} s "
          f"(CPU {base_cpu:6.2f} s)")
    print(f"clean cache : {clean_s:6.2f} s = {clean_s / base_s:5.1f} x baseline, "
          f"{clean_s / BUDGET_CLEAN_S:5.2f} of the {BUDGET_CLEAN_S:g} s budget "
          f"(CPU {clean_cpu:6.2f} s)")
    print(f"--force     : {force_s:6.2f} s = {force_s / base_s:5.2f} x baseline, "
          f"{force_s / BUDGET_FORCE_S:5.2f} of the {BUDGET_FORCE_S:g} s budget "
          f"(CPU {force_cpu:6.2f} s; compiled anew: "
          f"{len(set(compiled_after) - set(compiled_before)) if args.cold else 'n/a'})")
    print(f"rerun       : {rerun_s:6.2f} s = {rerun_s / base_s:5.2f} x baseline, "
          f"{rerun_s / BUDGET_RERUN_S:5.2f} of the {BUDGET_RERUN_S:g} s budget "
          f"({skipped}/{n} skipped; CPU {rerun_cpu:6.2f} s)")
    if edited:
        print("note: the toolbox source changed during the benchmark (another process edited "
              "it), so the rerun had to redo the designs: run again")
    ok = (clean_s <= BUDGET_CLEAN_S and force_s <= BUDGET_FORCE_S
          and rerun_s <= BUDGET_RERUN_S and skipped == n)
    print("within budget" if ok else "OVER BUDGET (or not every design skipped on rerun)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
