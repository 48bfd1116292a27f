"""The examples run as tests, at their small size."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import editmp
from editmp.tasks import unregister_task
from safety import SceneError

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture
def own_task():
    spec = importlib.util.spec_from_file_location("own_task_example", EXAMPLES / "own_task.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # registers "shelf"
    yield mod
    unregister_task("shelf")


def test_own_task_small_runs_to_a_certified_plan(own_task, tmp_path, capsys):
    assert own_task.main(["--small", "-o", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "shelf demonstrations from OMPL" in out and "affine bound" in out and "Certificate: OK" in out
    assert (tmp_path / "program.script").stat().st_size > 1000


def test_the_shelf_task_checks_its_geometry(own_task, tmp_path):
    task = editmp.get_task("shelf")
    sc = task.sample_scene("high", 3)
    assert sc.task == "shelf" and {b.name for b in sc.obstacles} == {"shelf", "post"}
    top = sc.obstacle("shelf").size[2]
    assert abs(sc.target[2] - (top + own_task.CUBE / 2 + own_task.GAP)) < 1e-9
    d = sc.to_dict()
    with pytest.raises(SceneError) as e:
        task.ve(editmp.Scene.from_dict({**d, "target": [sc.target[0], sc.target[1], sc.target[2] + 0.01]}))
    assert e.value.field == "target[2]"
    with pytest.raises(SceneError) as e:
        task.ve(editmp.Scene.from_dict({**d, "obstacles": [o for o in d["obstacles"] if o["name"] != "post"]}))
    assert e.value.field == "obstacles"
    with pytest.raises(SceneError) as e:
        task.ve(editmp.Scene.from_dict({**d, "params": {"ax": 1.0, "ay": 0.0, "az": 0.0}}))
    assert e.value.field == "params.ax/ay/az"
    # the command line knows the task once the file is given
    from editmp.cli import main

    assert main(["--task-module", str(EXAMPLES / "own_task.py"), "demos", "--task", "shelf", "-n", "2", "-o",
                 str(tmp_path / "shelf.npz"), "-q"]) == 0
    demos = editmp.load_demos(tmp_path / "shelf.npz")
    assert demos.task == "shelf" and np.all([task.success(t, s).ok for t, s in zip(demos.joints, demos.scenes)])
