from pathlib import Path

import numpy as np
import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
UPSTREAM = SHARED / "data" / "upstream"


@pytest.fixture(scope="session")
def upstream():
    """Paths of the published demonstration sets (test data in ../shared, never copied here)."""
    if not (UPSTREAM / "ractangles_8.npy").is_file():
        pytest.skip(f"published data not found under {UPSTREAM}")
    return UPSTREAM


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
