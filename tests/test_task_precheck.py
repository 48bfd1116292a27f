"""Task.precheck: success without the certified path check, on seeded random movements."""

import numpy as np
import pytest

import editmp


@pytest.mark.parametrize("task_name", ["rectangle", "avoid", "chair"])
def test_precheck_is_success_without_the_path_check(task_name):
    task = editmp.get_task(task_name)
    rng = np.random.default_rng(11)
    seen_fail = 0
    for i in range(4):
        scene = editmp.sample_scene(task_name, variance="high", seed=40 + i)
        tau = task.demonstrate(scene, rng)
        for sigma in (0.0, 0.003, 0.03):
            x = tau + rng.normal(0, sigma, tau.shape)
            full, pre = task.success(x, scene), task.precheck(x, scene)
            assert set(pre.checks) == set(full.checks) - {"collision_free"}
            assert all(pre.checks[k] == full.checks[k] for k in pre.checks)
            assert pre.ok == all(pre.checks.values())
            assert pre.ok or not full.ok  # success implies the precheck
            seen_fail += not pre.ok
    assert seen_fail > 0  # the large perturbations fail something kinematic


def test_precheck_rejects_bad_input():
    task = editmp.get_task("chair")
    scene = editmp.sample_scene("chair", variance="high", seed=1)
    with pytest.raises(editmp.InvalidInputError):
        task.precheck(np.zeros((7, 6)), scene)
    with pytest.raises(editmp.InvalidInputError):
        task.precheck(np.zeros((8, 6)), editmp.sample_scene("avoid", variance="high", seed=1))
