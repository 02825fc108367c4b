from __future__ import annotations

from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

ROOT = Path(__file__).resolve().parent.parent
SEED = ROOT / "designs" / "seed"


@pytest.fixture(scope="session")
def seed_designs():
    from toolbox.design import load_design

    return {p.stem: load_design(p) for p in sorted(SEED.glob("*.toml"))}


@pytest.fixture(scope="session")
def shipped_checks():
    """``check_design`` of every shipped design, once per test run (two worker processes, the
    verdicts as ``toolbox check`` gives them): design file (resolved) -> DesignCheck."""
    from toolbox.design import load_design
    from toolbox.workflows.check import check_runs

    paths = sorted((ROOT / "designs").rglob("*.toml"))
    checks = check_runs([load_design(p) for p in paths], jobs=2)
    return {p.resolve(): c for p, c in zip(paths, checks, strict=True)}
