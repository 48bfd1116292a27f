"""The generators shipped inside the package load by name and produce trajectories."""

import numpy as np
import pytest

import editmp
from editmp.model import shipped_model_path
from safety import load_ur5


@pytest.mark.parametrize("task", ["rectangle", "avoid", "chair"])
def test_shipped_model_loads(task):
    if not shipped_model_path(task).is_file():
        pytest.fail(f"no shipped model for {task}: run benchmarks/train_shipped.py")
    m = editmp.load_model(task)
    assert m.task == task and m.info["demos"] and m.info["steps"] > 0
    tau = m.sample(16, seed=0)
    assert tau.shape == (16, 8, 6) and np.all(np.isfinite(tau))
    lim = load_ur5().limits
    assert np.mean(lim.within(tau.reshape(-1, 6))) > 0.99
