"""Every output of every command is checked before any work: a read-only folder, a missing
folder and a folder where the file should be each give one line naming the option, exit 2,
and nothing is loaded, run or written. The oracle for "before any work": the design loader
(and the report's stage runner) replaced by one that fails the test if it is reached."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest
from tests_helpers import ROOT

from toolbox.cli import main

SPEED = ROOT / "designs" / "seed" / "ackermann_speed.toml"
MPC = ROOT / "designs" / "compare" / "ackermann_polar.toml"
ROBUST = ROOT / "designs" / "robust" / "ackermann_point_robust.toml"

# (command line before the option, option, file name it writes)
OUTPUTS = [
    (["simulate", str(SPEED)], "--csv", "run.csv"),
    (["simulate", str(SPEED)], "--plot", "run.png"),
    (["check", str(SPEED)], "--junit", "check.xml"),
    (["check", str(SPEED)], "--json", "check.json"),
    (["design", str(SPEED), "--loop", "speed", "--method", "bode", "--crossover", "5",
      "--phase-margin", "60"], "--plot", "bode.png"),
    (["design", str(SPEED), "--loop", "speed", "--method", "bode", "--crossover", "5",
      "--phase-margin", "60"], "--output", "designed.toml"),
    (["compare", str(MPC)], "--json", "compare.json"),
    (["compare", str(MPC)], "--plot", "paths.png"),
    (["sweep", str(ROBUST)], "--json", "sweep.json"),
    (["sweep", str(ROBUST)], "--plot", "sweep.png"),
]


def read_only_folder(tmp_path: Path) -> Path:
    """A folder no file can be created in: a read-only mode bit for a user, sysfs for root
    (whom permission bits do not stop)."""
    if os.geteuid() != 0:
        folder = tmp_path / "read-only"
        folder.mkdir()
        folder.chmod(0o555)
        return folder
    for candidate in (Path("/sys"), Path("/proc")):
        try:
            fd, probe = tempfile.mkstemp(dir=candidate)
        except OSError:
            return candidate
        os.close(fd)
        os.unlink(probe)
    pytest.skip("no read-only folder on this machine")


@pytest.fixture
def no_work(monkeypatch):
    """The loader and the report's stages fail the test when reached."""
    import toolbox.design
    import toolbox.design.load
    import toolbox.report.data

    def reached(*args, **kwargs):
        raise AssertionError("work started before the outputs were checked")

    monkeypatch.setattr(toolbox.design, "load_design", reached)
    monkeypatch.setattr(toolbox.design.load, "load_design", reached)
    monkeypatch.setattr(toolbox.report.data, "collect", reached)


def bad_paths(tmp_path: Path, name: str) -> dict[str, Path]:
    in_place = tmp_path / "in-place" / name
    in_place.mkdir(parents=True)
    return {"read-only folder": read_only_folder(tmp_path) / name,
            "missing folder": tmp_path / "no-such-folder" / name,
            "folder in the file's place": in_place}


@pytest.mark.parametrize("args, option, name", OUTPUTS,
                         ids=[f"{a[0]} {o}" for a, o, _ in OUTPUTS])
def test_a_bad_output_is_refused_before_any_work(args, option, name, tmp_path, capsys,
                                                 no_work):
    for what, path in bad_paths(tmp_path, name).items():
        before = sorted(p.name for p in tmp_path.rglob("*"))
        code = main([*args, option, str(path)])
        err = capsys.readouterr().err
        assert code == 2, (what, err)
        assert err.count("\n") == 1 and option in err, (what, err)
        assert sorted(p.name for p in tmp_path.rglob("*")) == before, what


def test_a_bad_report_folder_is_refused_before_any_work(tmp_path, capsys, no_work):
    """``report --out``: a missing folder is made (that is its job); a read-only one and a
    file in its place are refused."""
    a_file = tmp_path / "a-file"
    a_file.write_text("")
    for what, out in {"read-only folder": read_only_folder(tmp_path) / "reports",
                      "a file in the folder's place": a_file}.items():
        code = main(["report", str(SPEED), "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 2, (what, err)
        assert err.count("\n") == 1 and "--out" in err, (what, err)


def test_a_second_output_refused_leaves_the_first_unwritten(tmp_path, capsys, no_work):
    """``sweep --json ok.json --plot <read-only>/x.png``: neither is written."""
    ok = tmp_path / "ok.json"
    code = main(["sweep", str(ROBUST), "--json", str(ok), "--plot",
                 str(read_only_folder(tmp_path) / "x.png")])
    assert code == 2 and "--plot" in capsys.readouterr().err
    assert not ok.exists()


def test_write_all_leaves_neither_when_the_second_output_fails(tmp_path):
    """The oracle is the folder: after a full disk on the second of two outputs, neither new
    file is there, the earlier versions are untouched and no temporary file is left."""
    import errno

    from toolbox.errors import OutputError
    from toolbox.outputs import write_all

    first, second = tmp_path / "c.xml", tmp_path / "c.json"
    first.write_text("old xml")

    def full(tmp: Path) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OutputError, match="No space left on device"):
        write_all([(first, lambda tmp: tmp.write_text("new xml")), (second, full)])
    assert first.read_text() == "old xml" and not second.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.xml"]
    write_all([(first, lambda tmp: tmp.write_text("new xml")),
               (second, lambda tmp: tmp.write_text("{}"))])
    assert first.read_text() == "new xml" and second.read_text() == "{}"


def test_check_on_a_full_disk_writes_neither_report(tmp_path, capsys, monkeypatch):
    """``check --junit c.xml --json c.json`` when the disk fills while the JSON is written:
    one line, exit 2, and no c.xml either (it was left behind before)."""
    import errno

    real = Path.write_text

    def filling(self, data, *args, **kwargs):
        if self.name.startswith(".c.json."):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, data, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", filling)
    code = main(["check", str(SPEED), "--junit", str(tmp_path / "c.xml"), "--json",
                 str(tmp_path / "c.json")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "No space left" in err, err
    assert list(tmp_path.iterdir()) == []
