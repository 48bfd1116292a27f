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
