"""``toolbox.parallel.ordered_map`` and ``toolbox check --jobs``: whatever the number of worker
processes, the same values in the same order, the same first error, the same warnings, the same
output and exit status as the serial loop (the oracle here is that loop, run in this process)."""

from __future__ import annotations

import json
import os
import shutil
import time
import warnings
from pathlib import Path

import pytest

from toolbox.cli import main
from toolbox.parallel import can_fork, ordered_map

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.skipif(not can_fork(), reason="workers are forked (not on Windows)")


def _square_and_pid(x: int) -> tuple[int, int]:
    time.sleep(0.002 * (x % 5))  # finish out of order
    return x * x, os.getpid()


def test_values_in_item_order_from_other_processes():
    items = list(range(23))
    out = ordered_map(_square_and_pid, items, 3, cost=lambda x: x % 7, group=lambda x: x % 4)
    assert [v for v, _ in out] == [x * x for x in items]
    pids = {pid for _, pid in out}
    assert os.getpid() not in pids and len(pids) > 1  # it did run elsewhere
    # one group, one worker: items with the same key share a process (and its caches)
    for key in range(4):
        assert len({pid for x, (_, pid) in zip(items, out, strict=True) if x % 4 == key}) == 1


def test_one_job_runs_here():
    assert {pid for _, pid in ordered_map(_square_and_pid, [1, 2, 3], 1)} == {os.getpid()}


class Unpicklable(Exception):
    def __init__(self, a, b):  # pickling calls Unpicklable(message) and fails
        super().__init__(f"{a}/{b}")

    def __reduce__(self):
        raise TypeError("no")


def _fails(x: int) -> int:
    if x == 2:
        time.sleep(0.2)  # the later failure (item 5) is known first
        raise ValueError("item 2")
    if x == 5:
        raise KeyError("item 5")
    if x == 7:
        raise Unpicklable("a", "b")
    return x


def test_the_first_error_in_item_order_is_raised():
    with pytest.raises(ValueError, match="item 2") as info:
        ordered_map(_fails, list(range(8)), 2, cost=lambda x: -x)
    assert "in a worker process" in "".join(getattr(info.value, "__notes__", []))
    with pytest.raises(KeyError, match="item 5"):
        ordered_map(_fails, [0, 1, 5, 7], 2)
    with pytest.raises(RuntimeError, match="Unpicklable: a/b"):
        ordered_map(_fails, [0, 1, 7, 3], 2)


def _warns(x: int) -> int:
    warnings.warn(f"repeated {x % 2}", UserWarning, stacklevel=1)
    if x == 3:
        warnings.warn("once only", RuntimeWarning, stacklevel=1)
    return x


def _recorded(jobs: int) -> list[tuple[str, str]]:
    with warnings.catch_warnings(record=True) as log:
        warnings.simplefilter("default")  # once per location: the deduplication that matters
        ordered_map(_warns, list(range(9)), jobs, cost=lambda x: x)
    return [(w.category.__name__, str(w.message)) for w in log]


def test_warnings_reach_the_parent_as_a_serial_loop_gives_them():
    serial = _recorded(1)
    assert serial == [("UserWarning", "repeated 0"), ("UserWarning", "repeated 1"),
                      ("RuntimeWarning", "once only")]
    assert _recorded(2) == serial
    assert _recorded(4) == serial


def test_check_jobs_output_and_exit_status_equal_serial(tmp_path, capsys):
    """A folder with a passing, a failing (an unstable loop) and a scenario design: stdout,
    JSON and exit status of --jobs 2 and 3 equal those of --jobs 1."""
    folder = tmp_path / "designs"
    folder.mkdir()
    for name in ("ackermann_speed", "diffdrive_wheel_speed", "diffdrive_trajectory"):
        shutil.copy(ROOT / "designs" / "seed" / f"{name}.toml", folder)
    text = (ROOT / "designs" / "seed" / "diffdrive_wheel_speed.toml").read_text()
    (folder / "unstable.toml").write_text(text.replace("kp = 1.0", "kp = 40.0", 1)
                                          .replace('name = "', 'name = "unstable_', 1))
    runs = {}
    for jobs in (1, 2, 3):
        js = tmp_path / f"c{jobs}.json"
        code = main(["check", str(folder), "--jobs", str(jobs), "--json", str(js)])
        runs[jobs] = (code, capsys.readouterr().out, json.loads(js.read_text()))
    assert runs[1][0] == 1 and "3 passed" not in runs[1][1]
    assert runs[2] == runs[1] and runs[3] == runs[1]


def test_check_jobs_must_be_positive(capsys):
    assert main(["check", str(ROOT / "designs" / "seed"), "--jobs", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--jobs must be at least 1, got 0" in err[0]


def _dies(x: int) -> int:
    if x == 3:
        os._exit(9)  # as a segfault or the OOM killer would end it
    return x


def test_a_worker_that_dies_is_an_error_not_a_hang():
    with pytest.raises(RuntimeError, match="a worker process died"):
        ordered_map(_dies, list(range(6)), 2)


@pytest.mark.parametrize("preset, expected", [(None, "1"), ("3", "3")])
def test_the_command_line_runs_one_blas_thread_unless_told(preset, expected):
    """The toolbox's matrices are small: OpenBLAS's thread pool only oversubscribes the cores
    beside the --jobs workers. A command sets OPENBLAS_NUM_THREADS=1 before NumPy loads (its
    pool is sized then), and keeps a value the user set; NumPy's own report of its pool (the
    oracle, read in the same process) says what it got."""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS",
                                                              "MKL_NUM_THREADS")}
    if preset is not None:
        env["OPENBLAS_NUM_THREADS"] = preset
    code = ("import ctypes, sys\n"
            "from toolbox.cli import main\n"
            "main(['check', sys.argv[1], '--quiet'])\n"
            "import numpy\n"
            "paths = {l.split()[-1] for l in open('/proc/self/maps') if 'openblas' in l}\n"
            "for path in paths:\n"
            "    lib = ctypes.CDLL(path)\n"
            "    for name in ('scipy_openblas_get_num_threads64_', 'openblas_get_num_threads'):\n"
            "        if hasattr(lib, name):\n"
            "            print('threads', getattr(lib, name)())\n")
    design = ROOT / "designs" / "seed" / "ackermann_speed.toml"
    out = subprocess.run([sys.executable, "-c", code, str(design)], capture_output=True,
                         text=True, env=env, cwd=ROOT, check=True).stdout.split()
    if "threads" not in out:
        pytest.skip("NumPy's BLAS is not an OpenBLAS this test can ask")
    assert min(int(out[-1]), os.cpu_count() or 1) == min(int(expected), os.cpu_count() or 1)
