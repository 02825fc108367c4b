"""A compiled cache that cannot lie: every cached shared library is checked against the SHA-256
recorded when it was written, before it is loaded. A flipped byte (at several offsets), a
truncated file or a lost record is removed with one note and built again; the run gives the
numbers of a clean run, bit for bit (the oracle), and never dies by a signal."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from tests_helpers import ROOT

from toolbox import compiled

SEED = ROOT / "designs" / "seed" / "diffdrive_trajectory.toml"
ROBUST = ROOT / "designs" / "robust" / "ackermann_point_robust.toml"

needs_cc = pytest.mark.skipif(compiled.compiler() is None, reason="no C compiler")


def damage(path, how: str) -> None:
    data = bytearray(path.read_bytes())
    if how == "truncate":
        path.write_bytes(bytes(data[: len(data) // 2]))
    elif how == "record":
        path.with_name(path.name + ".sha256").unlink()
    else:  # a flipped byte at a fraction of the file
        at = int(float(how) * (len(data) - 1))
        data[at] ^= 0x40
        path.write_bytes(bytes(data))


@needs_cc
@pytest.mark.parametrize("how", ["0.0", "0.3", "0.7", "1.0", "truncate", "record"])
def test_a_damaged_compiled_chunk_is_rebuilt_not_loaded(how, tmp_path, monkeypatch, caplog):
    from toolbox.design import load_design
    from toolbox.sim.simulator import COMPILE_MIN_STEPS, simulate

    monkeypatch.setenv("WMR_TOOLBOX_CACHE", str(tmp_path))
    design = load_design(SEED)
    clean = simulate(design.closed_loop(), design.simulation.duration,
                     expected_steps=COMPILE_MIN_STEPS)
    (so,) = tmp_path.glob("closed_loop_run*.so")
    assert compiled.verified(so)
    damage(so, how)
    again = simulate(design.closed_loop(), design.simulation.duration,
                     expected_steps=COMPILE_MIN_STEPS)
    assert "did not match its recorded SHA-256" in caplog.text
    assert "compiled C" in again.meta["engine"]
    np.testing.assert_array_equal(again.data, clean.data)
    assert compiled.verified(so)  # rebuilt, with its record


@needs_cc
@pytest.mark.parametrize("how", ["0.1", "0.5", "truncate"])
def test_a_damaged_sweep_library_gives_the_clean_sweep(how, tmp_path):
    """The sweep's batched C (ctypes) in a fresh process, as a user runs ``toolbox sweep``:
    exit code and JSON equal to the clean run's, a note on stderr, no death by a signal."""
    env_cache = tmp_path / "cache"
    design = tmp_path / "robust.toml"
    design.write_text(ROBUST.read_text().replace("samples = 500", "samples = 60"))

    def sweep(out: str) -> subprocess.CompletedProcess:
        import os

        return subprocess.run([sys.executable, "-m", "toolbox", "sweep", str(design), "--json",
                               str(tmp_path / out), "--quiet"], capture_output=True, text=True,
                              env={**os.environ, "WMR_TOOLBOX_CACHE": str(env_cache)},
                              timeout=300)

    first = sweep("clean.json")
    libraries = sorted(env_cache.glob("robust_batch_*.so"))
    assert libraries and first.returncode in (0, 1)
    for so in libraries:
        damage(so, how)
    second = sweep("again.json")
    assert second.returncode == first.returncode, second.stderr
    assert "did not match its recorded SHA-256" in second.stderr
    assert (tmp_path / "again.json").read_text() == (tmp_path / "clean.json").read_text()


@needs_cc
def test_an_unwritable_cache_folder_means_interpreted_runs_and_one_note(tmp_path, monkeypatch,
                                                                        caplog):
    """The oracle: the same run without compiling, bit for bit."""
    from toolbox.design import load_design
    from toolbox.sim.simulator import COMPILE_MIN_STEPS, simulate

    monkeypatch.setenv("WMR_TOOLBOX_CACHE", "/sys/wmr-toolbox-cache")  # cannot be created
    design = load_design(SEED)
    run = simulate(design.closed_loop(), design.simulation.duration,
                   expected_steps=COMPILE_MIN_STEPS)
    plain = simulate(design.closed_loop(), design.simulation.duration, compiled=False)
    assert "compiled" not in run.meta["engine"]
    np.testing.assert_array_equal(run.data, plain.data)
    assert caplog.text.count("cannot be written") == 1
