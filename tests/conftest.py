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
