"""Benchmark: building the MPC's solver (``make_solver``: QP data, line search, QP solver, the
compiled twins loaded from the disk cache) against the op-by-op construction as baseline.

One command:  python benchmarks/bench_mpc_build.py  [--repeat R] [designs...]

The baseline is the construction that ``tests/mpc_reference_build.py`` keeps (the line
search's rollout rebuilt in Python for every step length, the residuals rebuilt one at a
time, one product per block of the condensing, the disk-cache keys from the serialisations of
the whole SX functions) put in place of the toolbox's for the same run; the rest of the
solver's construction is shared. Both compile the same code (tests/test_mpc_construction.py
compares the serialisations) under different keys: the first build of each, which may compile
(seconds, once per machine), is not timed. Rounds interleave the two (a load that comes and
goes hits both alike); printed: median and fastest wall time of each, the ratio of the
medians, and the machine's load average (the machines are shared: compare ratios, not
absolute times).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib.util
import os
import statistics
import sys
import time
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DESIGNS = ("designs/compare/f1tenth_point.toml", "designs/compare/turtlebot3_point.toml",
           "designs/compare/ackermann_polar.toml", "designs/compare/diffdrive_point.toml")


def _reference_module():
    spec = importlib.util.spec_from_file_location(
        "mpc_reference_build", ROOT / "tests" / "mpc_reference_build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@contextlib.contextmanager
def op_by_op() -> Iterator[None]:
    """The toolbox's line search and condensed QP data built the op-by-op way meanwhile."""
    from toolbox.mpc.condense import CondensedQp
    from toolbox.mpc.linesearch import LineSearch

    ref = _reference_module()
    # the SX functions also in place of the MX definitions, so that the disk cache keys them
    # by their own serialisations, as the op-by-op construction did (an SX function's
    # expansion is itself)
    swaps = ((LineSearch, "full", ref.line_search_full),
             (LineSearch, "full_definition", ref.line_search_full),
             (LineSearch, "shorter", ref.line_search_shorter),
             (LineSearch, "shorter_definition", ref.line_search_shorter),
             (CondensedQp, "data", ref.condensed_data),
             (CondensedQp, "data_definition", ref.condensed_data))
    saved = {(cls, name): cls.__dict__[name] for cls, name, _ in swaps}
    for cls, name, build in swaps:  # cached per instance, as the toolbox's own
        attr = functools.cached_property(lambda s, build=build: build(s.ocp))
        attr.__set_name__(cls, name)
        setattr(cls, name, attr)
    try:
        yield
    finally:
        for (cls, name), attr in saved.items():
            setattr(cls, name, attr)


def build_time(ocp, baseline: bool) -> float:
    """Wall time [s] of ``make_solver`` on a fresh copy of ``ocp`` (nothing built yet)."""
    from toolbox.mpc.ocp import Ocp
    from toolbox.mpc.rti import make_solver

    fresh = Ocp(ocp.nominal, ocp.settings)
    with op_by_op() if baseline else contextlib.nullcontext():
        start = time.perf_counter()
        make_solver(fresh)
        return time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("designs", nargs="*", default=list(DESIGNS))
    parser.add_argument("--repeat", type=int, default=5, metavar="R")
    args = parser.parse_args(argv)
    from toolbox.design import load_design
    from toolbox.errors import ToolboxError
    from toolbox.mpc.run import mpc_controller

    try:  # every design loaded and its MPC built first (compiling if not cached): a bad one
        # is one line, exit 2, before any timing
        controllers = [mpc_controller(load_design(ROOT / path)) for path in args.designs]
    except ToolboxError as exc:
        print(f"bench_mpc_build: error: {exc}", file=sys.stderr)
        return 2
    load_before = os.getloadavg()
    print(f"{'design':42s} {'set-up':16s} {'new ms':>8s} {'(min)':>7s} {'op-by-op ms':>12s} "
          f"{'(min)':>7s} {'ratio':>6s}")
    for path, controller in zip(args.designs, controllers, strict=True):
        ocp = controller.ocp
        build_time(ocp, True)  # untimed: the baseline's first build (compiles if not cached)
        new, old = [], []
        for _ in range(max(1, args.repeat)):
            new.append(build_time(ocp, False))
            old.append(build_time(ocp, True))
        s = ocp.settings
        setup = (f"{s.resolved_qp_solver()}{'+jit' if s.resolved_jit() else ''}"
                 f"{'+ls' if s.line_search else ''}")
        med_new, med_old = statistics.median(new), statistics.median(old)
        print(f"{path:42s} {setup:16s} {1e3 * med_new:8.0f} {1e3 * min(new):7.0f} "
              f"{1e3 * med_old:12.0f} {1e3 * min(old):7.0f} {med_old / med_new:6.2f}")
    print(f"ratio: op-by-op median / new median. machine: {os.cpu_count()} cores, load average "
          f"{load_before[0]:.2f} before and {os.getloadavg()[0]:.2f} after (1 min)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
