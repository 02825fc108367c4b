"""Failures of the machine are the user's to act on, not bugs: out of memory, a full disk or a
read-only file system are one line and exit 2; a compiler that hangs leaves the function
interpreted after a bounded time, with one note and the same numbers."""

from __future__ import annotations

import errno

import casadi as ca
import numpy as np
import pytest
from tests_helpers import ROOT

from toolbox import compiled
from toolbox.cli import main

SPEED = ROOT / "designs" / "seed" / "ackermann_speed.toml"


@pytest.mark.parametrize("fault, words", [
    (MemoryError(), "out of memory"),
    (OSError(errno.ENOSPC, "No space left on device", "/data/run.csv"), "No space left"),
    (OSError(errno.EROFS, "Read-only file system", "/data/run.csv"), "Read-only file system"),
])
def test_a_machine_fault_is_one_line_and_exit_2(fault, words, capsys, monkeypatch):
    import toolbox.workflows.run

    def failing(*args, **kwargs):
        raise fault

    monkeypatch.setattr(toolbox.workflows.run, "run_design", failing)
    code = main(["simulate", str(SPEED)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and words in err, err
    assert "a bug" not in err


def test_another_os_error_is_still_a_bug(capsys, monkeypatch, tmp_path):
    import toolbox.workflows.run

    monkeypatch.setenv("WMR_TOOLBOX_CACHE", str(tmp_path))

    def failing(*args, **kwargs):
        raise OSError(errno.EBADF, "Bad file descriptor")

    monkeypatch.setattr(toolbox.workflows.run, "run_design", failing)
    assert main(["simulate", str(SPEED)]) == 3
    assert "a bug in the toolbox" in capsys.readouterr().err


def test_a_hanging_compiler_leaves_the_function_interpreted(tmp_path, monkeypatch, caplog):
    hang = tmp_path / "cc"
    hang.write_text("#!/bin/sh\nexec sleep 30\n")  # exec: the killed process is the sleep
    hang.chmod(0o755)
    monkeypatch.setenv("CC", str(hang))
    monkeypatch.setenv("WMR_TOOLBOX_CACHE", str(tmp_path / "cache"))
    x = ca.SX.sym("x")
    fn = ca.Function("f", [x], [ca.sin(x) * x])
    twin, account = compiled.compile_function(fn, timeout=0.5)
    assert twin is None and "took more than 0.5 s" in account
    assert "runs interpreted" in caplog.text
    assert not list((tmp_path / "cache").glob("*.so"))
    assert float(fn(np.pi / 3)) == float(np.sin(np.pi / 3) * np.pi / 3)
