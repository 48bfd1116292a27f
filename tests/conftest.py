import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

# the suite's own on-disk cache (safety.cache): a run never reads or writes the user's
os.environ["EDITMP_CACHE_DIR"] = tempfile.mkdtemp(prefix="editmp-test-cache-")
os.environ.pop("EDITMP_CACHE", None)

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


#: seeded (task, seed) cases of real scenes and demonstrations shared by the post-processing tests
DEMO_CASES = (("avoid", 0), ("avoid", 3), ("chair", 1), ("chair", 4), ("rectangle", 2), ("rectangle", 5))


@pytest.fixture(scope="session")
def seeded_demos():
    """[(scene, tau)] for :data:`DEMO_CASES`: ``task.demonstrate`` on ``sample_scene(task, "high", seed)``."""
    from editmp.tasks import get_task

    out = []
    for task, seed in DEMO_CASES:
        t = get_task(task)
        scene = t.sample_scene("high", seed)
        out.append((scene, t.demonstrate(scene, np.random.default_rng(seed))))
    return out


@pytest.fixture
def ctrl_c():
    """Ctrl-C (SIGINT) raises KeyboardInterrupt in this process during the test, as in a terminal.

    A suite started in the background of a non-interactive shell (``cmd &``) inherits SIGINT
    ignored, and Python then leaves it ignored: tests that send themselves a SIGINT would see
    nothing happen. The handler there before is put back afterwards."""
    import signal

    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
