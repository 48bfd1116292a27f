"""RRTConnect baseline: 8 certified waypoints from start to goal, deterministic, rectangle refused."""

import numpy as np
import pytest

from editmp.baselines import BaselineFailed
from editmp.baselines.rrt import RRTConnectBaseline
from editmp.demos import generate_demos
from editmp.tasks import get_task
from editmp.tasks.avoid import PLANE_Z
from editmp.tasks.base import dense_path
from safety import CollisionChecker, InvalidInputError, fk, get_tool


@pytest.fixture(scope="module")
def demos():
    return {task: generate_demos(task, n=3, variance="high", seed=5)[0] for task in ("avoid", "chair")}


def _tip(q, scene):
    return fk(q, np.asarray(get_tool(scene.tool).tcp, float))[:3, 3]


def _dense_clearance(tau, scene):
    """Smallest exact clearance [m] over the joint polyline through tau, 10 samples per segment."""
    checker = CollisionChecker(scene)
    return min(checker.min_clearance(q).distance for q in dense_path(tau, 10))


@pytest.mark.parametrize("task,seed", [("chair", 300001), ("avoid", 300002)])
def test_generate_reaches_goal_clear(demos, task, seed):
    t = get_task(task)
    scene = t.sample_scene("high", seed)
    b = RRTConnectBaseline(seed=0).fit(demos[task])
    plan = b.plan(scene)
    tau = plan.tau
    assert tau.shape == (8, 6) and not tau.flags.writeable
    np.testing.assert_array_equal(tau[0], scene.start)
    assert np.linalg.norm(_tip(tau[-1], scene) - scene.target) < 1e-3
    assert plan.path.ok and _dense_clearance(tau, scene) >= 0.0
    report = t.success(tau, scene)
    assert report.checks["collision_free"] and report.checks["end"] and report.checks["limits"]
    if task == "avoid":  # planned in the TCP plane: every waypoint on it
        assert plan.space == "plane"
        assert max(abs(_tip(q, scene)[2] - PLANE_Z) for q in tau) < 1e-4
    else:
        assert plan.space == "joint"
        np.testing.assert_allclose(tau[-1], t.goal_configuration(scene), atol=1e-9)


def test_avoid_joint_space_for_comparison(demos):
    t = get_task("avoid")
    scene = t.sample_scene("low", 300003)
    plan = RRTConnectBaseline(space="joint").fit(demos["avoid"]).plan(scene)
    assert plan.space == "joint" and plan.tau.shape == (8, 6)
    np.testing.assert_array_equal(plan.tau[0], scene.start)
    assert np.linalg.norm(_tip(plan.tau[-1], scene) - scene.target) < 1e-3
    assert plan.margin < 0.005  # the start keeps only ~5 mm (cube over the table): half of that is asked
    assert _dense_clearance(plan.tau, scene) >= 0.0


def test_deterministic_in_seed_and_scene(demos):
    t = get_task("avoid")
    s1, s2 = t.sample_scene("high", 300010), t.sample_scene("high", 300011)
    a = RRTConnectBaseline(seed=3).fit(demos["avoid"])
    first = a.generate(s1)
    a.generate(s2)  # what was planned before does not matter
    np.testing.assert_array_equal(a.generate(s1), first)
    np.testing.assert_array_equal(RRTConnectBaseline(seed=3).fit(demos["avoid"]).generate(s1), first)
    other = RRTConnectBaseline(seed=4).fit(demos["avoid"]).generate(s1)
    assert not np.array_equal(other, first)


def test_rectangle_refused():
    d, _ = generate_demos("rectangle", n=2, variance="high", seed=0)
    b = RRTConnectBaseline().fit(d)
    with pytest.raises(BaselineFailed, match="does not apply"):
        b.generate(get_task("rectangle").sample_scene("high", 300000))


def test_unfitted_and_bad_input(demos):
    scene = get_task("chair").sample_scene("high", 300000)
    with pytest.raises(BaselineFailed, match="not fitted"):
        RRTConnectBaseline().generate(scene)
    b = RRTConnectBaseline().fit(demos["avoid"])
    with pytest.raises(InvalidInputError, match="avoid"):
        b.generate(scene)  # a chair scene for a planner fitted on avoid
    with pytest.raises(InvalidInputError):
        RRTConnectBaseline().fit(demos["avoid"].joints)  # no task
    for kw in ({"time_limit": 0.0}, {"margin": -0.001}, {"space": "cartesian"}, {"attempts": 0}):
        with pytest.raises(InvalidInputError):
            RRTConnectBaseline(**kw)
