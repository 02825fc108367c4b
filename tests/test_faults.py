"""The fast subset of the fault campaign (``tests/faults.py``): every file of a sweep's compiled
cache flipped at one place, cut to half and emptied; one figure-cache file flipped and cut; one
SIGKILL of ``sweep``, ``report --jobs 2`` and ``simulate --csv`` each. The oracle is the clean
run of the same command: its exit code and its output, byte for byte (a report's tables)."""

from __future__ import annotations

import sys

from tests_helpers import ROOT


def test_the_fast_fault_campaign_finds_no_problem(capsys):
    sys.path.insert(0, str(ROOT / "tests"))
    import faults

    code = faults.main(["--offsets", "1", "--figures", "1", "--kills", "1"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "0 problem(s)" in out and "problem:" not in out
