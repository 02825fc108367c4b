"""A first run on a new machine costs what a later one does: a check or a comparison of a
design compiles nothing but a sweep's batched loop (compiling pays only for long runs,
``docs/commands.md``), and a second run compiles nothing at all. The oracle is the cache
folder itself: which files appear, and whether any is written again."""

from __future__ import annotations

from pathlib import Path

from tests_helpers import ROOT

from toolbox.design import load_design
from toolbox.workflows.check import check_design
from toolbox.workflows.compare import compare_design


def designs(tmp_path: Path):
    robust = tmp_path / "robust.toml"  # 40 robots: a sweep, quickly
    robust.write_text((ROOT / "designs" / "robust" / "ackermann_point_robust.toml").read_text()
                      .replace("samples = 500", "samples = 40"))
    return [load_design(ROOT / "designs" / "seed" / "diffdrive_wheel_speed.toml"),
            load_design(ROOT / "designs" / "compare" / "ackermann_polar.toml"),
            load_design(ROOT / "designs" / "robots" / "clearpath_jackal.toml"),
            load_design(robust)]


def run_all(ds) -> None:
    for d in ds:
        check_design(d)
        if d.mpc is not None:
            compare_design(d)


def cached(folder: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in folder.glob("*.so")}


def test_a_first_run_compiles_only_the_sweep_and_a_second_run_nothing(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("WMR_TOOLBOX_CACHE", str(cache))
    ds = designs(tmp_path)
    run_all(ds)
    first = cached(cache)
    assert all(name.startswith(("robust_batch", "grid_events")) for name in first), first
    run_all(ds)
    assert cached(cache) == first  # nothing compiled, nothing written again
