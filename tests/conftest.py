import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def paper_cfg():
    from fpev_can.config import load_config

    return load_config(REPO / "configs" / "paper_sim.yaml")


@pytest.fixture(scope="session")
def sawyer_cfg():
    from fpev_can.config import load_config

    return load_config(REPO / "configs" / "fpev4_sawyer.yaml")
