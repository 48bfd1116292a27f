import numpy as np
import pytest

from editmp import DemoFileError, load_demos
from editmp.tasks.rectangle import RectangleTask
from safety import fk_batch


def test_published_rectangles_load_and_vm_recovered(upstream):
    demos = load_demos(upstream / "ractangles_8.npy")
    assert demos.joints.shape == (1024, 8, 6) and demos.scenes is None
    task = RectangleTask()
    vm = task.vm(demos.joints)
    # direct FK, independent of the pinocchio model: the UR5's DH parameters
    from test_kinematics import _ur5_dh

    sub = demos.joints[::8]
    P = np.array([[_ur5_dh(q)[:3, 3] for q in tau] for tau in sub])
    direct = np.stack([P[:, 2, 0] - P[:, 0, 0], P[:, 4, 1] - P[:, 2, 1], P[:, 0, 0], P[:, 0, 1]], 1)
    assert np.abs(vm[::8] - direct).max() < 1e-3
    P = fk_batch(demos.joints)[..., :3, 3]
    # the published layout: corners and midpoints of axis-aligned rectangles in the workspace
    assert vm[:, 0].max() < 0.30 and vm[:, 1].max() < 0.23
    assert P[..., 0].min() > -0.581 and P[..., 0].max() < -0.279


def test_published_curves_load(upstream):
    demos = load_demos(upstream / "curves_2d.npy")
    assert demos.joints.shape == (4096, 8, 6)


@pytest.mark.parametrize("arr, match", [
    (np.zeros((4, 7, 6)), "shape"),
    (np.zeros((8, 6)), "shape"),
    (np.full((2, 8, 6), np.nan), "finite"),
    (np.full((2, 8, 6), 7.0), "within"),
])
def test_bad_joint_files(tmp_path, arr, match):
    p = tmp_path / "bad.npy"
    np.save(p, arr)
    with pytest.raises(DemoFileError, match=match):
        load_demos(p)


def test_elbow_out_of_range(tmp_path):
    a = np.zeros((1, 8, 6))
    a[0, 3, 2] = 3.5  # the elbow is held to +-pi
    np.save(tmp_path / "e.npy", a)
    with pytest.raises(DemoFileError) as e:
        load_demos(tmp_path / "e.npy")
    assert "[0, 3, 2]" in e.value.field


def test_corrupt_and_missing(tmp_path):
    p = tmp_path / "junk.npz"
    p.write_bytes(b"not a zip file")
    with pytest.raises(DemoFileError, match="readable"):
        load_demos(p)
    with pytest.raises(DemoFileError, match="existing"):
        load_demos(tmp_path / "nope.npz")
    np.savez(tmp_path / "nojoints.npz", q=np.zeros((1, 8, 6)))
    with pytest.raises(DemoFileError, match="joints"):
        load_demos(tmp_path / "nojoints.npz")


def test_generated_files_record_the_planner(tmp_path):
    from editmp import generate_demos

    demos, stats = generate_demos("avoid", 3, "low", seed=2)
    assert all(s.params["planner"] in (0, 1) for s in demos.scenes)
    assert sum(s.params["planner"] for s in demos.scenes) == stats.planner_made
    p = demos.save(tmp_path / "a.npz")
    back = load_demos(p)
    assert np.array_equal(back.joints, demos.joints) and back.scenes == demos.scenes
    assert back.meta["task"] == "avoid" and back.meta["seed"] == 2


# ------------------------------------------------------------------------- joints and JSON-lines scenes
@pytest.fixture(scope="module")
def small_set():
    from editmp import generate_demos

    demos, _ = generate_demos("reach", 4, "high", seed=7)
    return demos


def _write(tmp_path, joints, lines, name="scenes.jsonl"):
    np.save(tmp_path / "joints.npy", joints)
    (tmp_path / name).write_text("\n".join(lines) + "\n")
    return tmp_path / "joints.npy", tmp_path / name


def test_joints_with_json_lines_scenes(tmp_path, small_set):
    import json

    lines = [json.dumps(s.to_dict()) for s in small_set.scenes]
    j, s = _write(tmp_path, small_set.joints, [lines[0], "", lines[1], "   ", lines[2], lines[3], ""])
    d = load_demos(j, scenes=s)
    assert np.array_equal(d.joints, small_set.joints) and d.scenes == small_set.scenes
    assert (d.task, d.tool) == ("reach", "gripper_cube")
    # a joints-only .npz takes them too
    np.savez(tmp_path / "j.npz", joints=small_set.joints)
    assert load_demos(tmp_path / "j.npz", scenes=s).scenes == small_set.scenes
    # an .npz that holds its scenes takes no second set
    small_set.save(tmp_path / "full.npz")
    with pytest.raises(DemoFileError, match="one place") as e:
        load_demos(tmp_path / "full.npz", scenes=s)
    assert e.value.field == "scenes"


def test_json_lines_errors_name_the_line(tmp_path, small_set):
    import json

    good = [json.dumps(s.to_dict()) for s in small_set.scenes]
    j, s = _write(tmp_path, small_set.joints, good[:3])
    with pytest.raises(DemoFileError) as e:
        load_demos(j, scenes=s)
    assert e.value.field == "scenes.jsonl" and "4 scenes" in e.value.expected and "3" in str(e.value.got)
    j, s = _write(tmp_path, small_set.joints, [good[0], "", '{"task": "reach", "start": [0, 0', good[2], good[3]])
    with pytest.raises(DemoFileError) as e:
        load_demos(j, scenes=s)
    assert e.value.field == "scenes.jsonl:line 3"  # the file's own line number, blank lines counted
    bad = small_set.scenes[1].to_dict()
    bad["obstacles"][0]["size"] = [0.04, -0.04, 0.4]
    j, s = _write(tmp_path, small_set.joints, [good[0], json.dumps(bad), good[2], good[3]])
    with pytest.raises(DemoFileError) as e:
        load_demos(j, scenes=s)
    assert e.value.field == "scenes.jsonl:line 2: obstacles[0].size"
    other = {**small_set.scenes[2].to_dict(), "tool": "screwdriver"}
    j, s = _write(tmp_path, small_set.joints, [good[0], good[1], json.dumps(other), good[3]])
    with pytest.raises(DemoFileError, match="tool") as e:
        load_demos(j, scenes=s)
    assert e.value.field == "scenes.jsonl:line 3"
    moved = small_set.joints.copy()
    moved[3, 0, 1] += 0.01  # the fourth demonstration does not start at its scene's start
    j, s = _write(tmp_path, moved, good)
    with pytest.raises(DemoFileError, match="first waypoint") as e:
        load_demos(j, scenes=s)
    assert e.value.field == "scenes.jsonl:line 4: start"
    j, s = _write(tmp_path, small_set.joints, ["", " "])
    with pytest.raises(DemoFileError, match="one scene per line"):
        load_demos(j, scenes=s)
    with pytest.raises(DemoFileError, match="existing"):
        load_demos(j, scenes=tmp_path / "none.jsonl")
    j, s = _write(tmp_path, small_set.joints[:, :7], good)
    with pytest.raises(DemoFileError, match="shape"):
        load_demos(j, scenes=s)


def test_joints_only_files_train_sample_and_measure_coverage(tmp_path, small_set, capsys):
    """Joints alone, no scenes: training (the task and tool named), sampling, coverage; a tool that is
    not the task's is a clear error."""
    from editmp import load_model
    from editmp.cli import main

    np.save(tmp_path / "j.npy", small_set.joints)
    m = tmp_path / "m.pt"
    assert main(["train", str(tmp_path / "j.npy"), "--task", "reach", "--tool", "gripper_cube", "-o", str(m),
                 "--steps", "3", "--batch", "4", "--threads", "1", "-q"]) == 0
    model = load_model(m)
    assert model.tool == "gripper_cube" and model.sample(2, seed=0).shape == (2, 8, 6)
    assert main(["coverage", str(m), str(tmp_path / "j.npy"), "--restarts", "1", "--steps", "3"]) == 0
    assert "coverage at 10 mm" in capsys.readouterr().out
    assert main(["train", str(tmp_path / "j.npy"), "--task", "chair", "--tool", "gripper_cube", "-o", str(m),
                 "--steps", "1", "-q"]) == 2
    assert "the chair task's tool" in capsys.readouterr().err
    assert main(["train", str(tmp_path / "j.npy"), "-o", str(m), "--steps", "1", "-q"]) == 2
    assert "--task" in capsys.readouterr().err
