"""The generators shipped inside the package load by name and regenerate their training data."""

import numpy as np
import pytest

import editmp
from editmp.coverage import coverage
from editmp.model import shipped_model_path


@pytest.mark.parametrize("task", ["rectangle", "avoid", "chair"])
def test_shipped_model_loads(task):
    if not shipped_model_path(task).is_file():
        pytest.fail(f"no shipped model for {task}: run benchmarks/train_shipped.py")
    m = editmp.load_model(task)
    assert m.task == task and m.info["demos"] and m.info["steps"] > 0
    tau = m.sample(16, seed=0)
    assert tau.shape == (16, 8, 6) and np.all(np.isfinite(tau))


@pytest.mark.parametrize("task, median_mm", [("rectangle", 5.0), ("avoid", 10.0)])
def test_shipped_model_regenerates_its_demonstrations(task, median_mm):
    """The first 16 of its 512 training demonstrations (same generator, same seed) are covered."""
    demos, _ = editmp.generate_demos(task, 16, "high", seed=0)
    res = coverage(editmp.load_model(task), demos.joints)
    assert np.median(res.distance) * 1e3 < median_mm, res.summary()
