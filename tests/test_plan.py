"""plan(): certified trajectories, independent re-checks, typed failures, export."""

import json

import numpy as np
import pytest

import editmp
from editmp.model import example_scene_path
from editmp.plan import PlanConfig, PlanningError, plan
from postproc import finite_differences, read_urscript
from safety import CollisionChecker, CollisionError, InvalidInputError, SceneError, UnreachableError, load_ur5


def _dense_recheck(p, factor: int = 10):
    """Independent check: 10x denser samples (linear between the plan's), exact python-fcl distances
    on every 3rd dense sample (the margin minus what a joint step of that size can move) and limits."""
    q = p.trajectory.q
    a = np.linspace(0, 1, factor, endpoint=False)[None, :, None]
    dense = np.concatenate([(q[:-1, None] + a * (q[1:, None] - q[:-1, None])).reshape(-1, 6), q[-1:]])
    checker = CollisionChecker(p.scene)
    d = checker.min_clearance_batch(dense[::3])
    assert d.min() >= p.margin - 1e-4, d.min()
    lim = p.trajectory.limits
    assert np.all(lim.within(dense))
    qd, qdd, qddd = finite_differences(q, p.trajectory.dt)
    for x, L in ((qd, lim.velocity), (qdd, lim.acceleration), (qddd, lim.jerk)):
        assert np.all(np.abs(x) <= L * (1 + 1e-9))


@pytest.fixture(scope="module")
def example_plans():
    return {t: plan(editmp.Scene.from_json(example_scene_path(t))) for t in ("rectangle", "avoid", "chair")}


@pytest.mark.parametrize("task", ["rectangle", "avoid", "chair"])
def test_example_scene_plans_are_certified_and_recheck(example_plans, task):
    p = example_plans[task]
    assert p.certificate.ok and p.certificate.min_clearance >= p.margin
    tr = p.trajectory
    assert np.allclose(tr.q, p.nudge.path(tr.s), atol=1e-12)  # the samples lie on q(s)
    assert np.allclose(tr.q[0], p.scene.start) and np.allclose(tr.q[-1], p.waypoints[-1])
    assert np.allclose(p.raw_waypoints[0], p.scene.start)
    assert set(p.timings) >= {"check", "edit", "nudge", "time_law", "certify", "total"}
    assert p.attempts in (1, 2)
    _dense_recheck(p)


@pytest.mark.parametrize("task", ["rectangle", "avoid", "chair"])
def test_seeded_scene_plan_or_typed_failure(task):
    """A seeded unseen scene: either a certified plan that passes the re-check, or a PlanningError."""
    scene = editmp.sample_scene(task, "high", 4242)
    try:
        p = plan(scene)
    except PlanningError as e:
        assert e.stage in ("edit", "nudge", "time_law", "certify") and e.reason
        return
    assert p.certificate.ok
    _dense_recheck(p)


def test_urscript_reproduces_samples_and_retimes(example_plans, tmp_path):
    p = example_plans["avoid"]
    prog = read_urscript(p.to_urscript(tmp_path / "a.script"))
    S = prog.samples()
    assert np.abs(S[: len(p.trajectory.q)] - p.trajectory.q).max() <= 1e-6
    text = (tmp_path / "a.script").read_text()
    assert text.startswith("def editmp_move():") and text.rstrip().endswith("end") and "servoj(" in text
    prog_e = read_urscript(p.to_urscript(tmp_path / "e.script", controller="e-series"))
    assert prog_e.dt == 0.002
    doc = json.loads(p.to_json(tmp_path / "t.json").read_text())
    assert doc["controller"] == "cb3"
    with pytest.raises(InvalidInputError, match="gain"):
        p.to_urscript(tmp_path / "bad.script", gain=50)


def test_start_in_collision_is_a_typed_error():
    scene = editmp.Scene.from_json(example_scene_path("chair"))
    d = scene.to_dict()
    d["start"] = list(np.asarray(d["start"]) + np.array([0, 0.9, 0, 0, 0, 0]))  # shoulder down into the table
    bad = editmp.Scene.from_dict(d)
    assert CollisionChecker(bad).min_clearance(bad.start).distance < 0
    with pytest.raises(CollisionError, match="start collides") as e:
        plan(bad)
    c = CollisionChecker(bad).min_clearance(bad.start)
    assert e.value.pair == tuple(c.pair) and "table" in e.value.pair and e.value.distance == c.distance < 0


def test_unreachable_goal_is_a_typed_error():
    d = editmp.Scene.from_json(example_scene_path("avoid")).to_dict()
    d["target"] = [-1.6, 0.0, 0.025]
    d["params"] = {}  # the target's x, y would contradict params x_G, y_G: the geometry is the scene
    scene = editmp.Scene.from_dict(d)
    with pytest.raises(UnreachableError, match="beyond the arm's reach"):
        plan(scene)


def test_bad_limits_and_nan_scene():
    lim = load_ur5().limits
    with pytest.raises(InvalidInputError, match="limits.velocity"):
        lim.with_(velocity=np.zeros(6))
    with pytest.raises(InvalidInputError, match="limits.jerk"):
        lim.with_(jerk=-np.ones(6))
    d = editmp.Scene.from_json(example_scene_path("avoid")).to_dict()
    d["start"][2] = float("nan")
    with pytest.raises(SceneError, match="start"):
        editmp.Scene.from_dict(d)
    with pytest.raises(InvalidInputError, match="config.speed"):
        PlanConfig(speed=0.0)
    with pytest.raises(InvalidInputError, match="scene"):
        plan({"task": "avoid"})


def test_failing_stage_is_named():
    """A margin no plan can keep: the goal itself (the cube rides 5 mm above the table) says so,
    naming the table."""
    scene = editmp.Scene.from_json(example_scene_path("avoid"))
    with pytest.raises(CollisionError, match="table") as e:
        plan(scene, config=PlanConfig(margin=0.2))
    assert e.value.pair[1] == "table" and e.value.distance < 0.2
    # (a trust region no nudge fits in fails at stage "nudge": tests/test_taskpath.py)


def test_postprocess_certifies_demonstrations_and_final_checks_hold(seeded_demos):
    """Any waypoints (here: demonstrations) come out certified, and the task's criteria hold on the
    final trajectory; the same trajectory moved off the avoid plane fails the plane check."""
    from editmp.tasks import get_task

    for scene, tau in seeded_demos[:4]:  # avoid and chair
        p = editmp.postprocess(scene, tau)
        assert p.edit is None and p.certificate.ok
        np.testing.assert_array_equal(p.raw_waypoints[0], scene.start)
        _dense_recheck(p)
        task = get_task(scene.task)
        fin = task.final_checks(p.trajectory.q, p.waypoints, scene)
        assert fin.ok, fin.reason
    scene, tau = seeded_demos[0]
    p = editmp.postprocess(scene, tau)
    q = p.trajectory.q.copy()
    n = len(q)
    q[n // 3: 2 * n // 3, 1] -= 0.05  # shoulder lift in the middle third: the TCP leaves its plane
    fin = get_task("avoid").final_checks(q, p.waypoints, scene)
    assert fin.checks["end"] and not fin.checks["plane"] and "plane" in fin.reason


def test_postprocess_rejects_bad_waypoints(seeded_demos):
    scene, tau = seeded_demos[0]
    with pytest.raises(InvalidInputError, match="waypoints"):
        editmp.postprocess(scene, tau[:5])
    bad = np.array(tau, float)
    bad[3, 2] = np.nan
    with pytest.raises(InvalidInputError, match="waypoints"):
        editmp.postprocess(scene, bad)
    with pytest.raises(InvalidInputError, match="scene"):
        editmp.postprocess("avoid", tau)
