"""The fuzz test's fast subset (issue 9): mutated shipped designs through the loader, and a few
accepted ones through simulate, check and compare. The long run (10,000 files) is one command:
``nice -n 10 python tests/fuzzing.py --files 10000 --pipeline 300`` (see tests/fuzzing.py)."""

from __future__ import annotations

from pathlib import Path

import fuzzing
from hypothesis import HealthCheck, given, settings

SETTINGS = {"deadline": None, "suppress_health_check": [HealthCheck.function_scoped_fixture,
                                                         HealthCheck.too_slow]}


@settings(max_examples=150, **SETTINGS)
@given(fuzzing.mutated_text())
def test_every_mutated_file_is_accepted_or_refused_in_one_line(tmp_path, example):
    data, done = example
    path = tmp_path / "design.toml"
    path.write_bytes(data)
    outcome = fuzzing.check_load(path)
    assert not outcome.problems, (done, outcome.problems)


@settings(max_examples=4, **SETTINGS)
@given(fuzzing.mutated_text(benign=True))
def test_accepted_files_run_or_fail_cleanly(tmp_path, monkeypatch, example):
    data, done = example
    path = tmp_path / "design.toml"
    path.write_bytes(data)
    if not fuzzing.check_load(path).accepted:
        return
    monkeypatch.setattr(fuzzing, "PIPELINE_STEPS", 200)
    monkeypatch.setenv("WMR_TOOLBOX_COMPILE", "0")
    outcome = fuzzing.run_pipeline(data, tmp_path / "pipe")
    assert not outcome["problems"], (done, outcome["problems"])


def test_the_writer_round_trips_the_shipped_designs():
    """The fuzzer's TOML writer (it writes NaN, huge integers and deep nesting, which tomlkit
    cannot) reads back as the document it was given."""
    import tomllib

    for name, doc in fuzzing.DOCS.items():
        assert tomllib.loads(fuzzing.dumps(doc)) == doc, name


def test_long_run_regression_heavy_jackal_compare(tmp_path, capsys):
    """The long fuzz run's one crash: the Jackal preset with 100x its mass, 20 s: the MPC's
    local 2x2 loop has an open-loop integrator, the disk margin's grid reached 1.5e-16 rad/s,
    and inverting I + L there raised LinAlgError (exit 3). Now exit 0 and a finite 2x2 disk
    margin equal to the 30 s run's. Exit 1: at 100x the mass neither controller reaches the
    target in 20 s, and compare says so."""
    import json
    import re

    from toolbox.cli import main

    text = (Path(__file__).resolve().parent.parent / "designs" / "robots"
            / "clearpath_jackal.toml").read_text()
    mass = float(re.search(r"^mass = ([0-9.]+)", text, re.M).group(1))
    text = re.sub(r"^mass = [0-9.]+", f"mass = {mass * 100!r}", text, count=1, flags=re.M)
    text = re.sub(r"^duration = 30.0", "duration = 20.0", text, count=1, flags=re.M)
    path = tmp_path / "jackal_heavy.toml"
    path.write_text(text)
    out = tmp_path / "c.json"
    assert main(["compare", str(path), "--json", str(out)]) == 1
    assert "does not reach the target" in capsys.readouterr().out
    disk = json.loads(out.read_text())["local_margins"]["mpc"]["both (2x2 disk margin)"]
    assert 0 < disk["disk_margin"] < 2
