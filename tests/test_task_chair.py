"""The ``chair`` task: scenes, geometry, home, demonstrations, vm in numpy and torch, success, input checks."""

import math

import numpy as np
import pytest
import torch

from editmp.tasks import chair as chair_mod
from editmp.tasks.base import DEMO_MARGIN, ETA, dense_path
from editmp.tasks.chair import (
    BRANCH,
    CLEARANCE_RANGE,
    HIGH,
    HOME_TOOL0,
    NOMINAL,
    ChairTask,
    home_configuration,
    leg_centers,
)
from safety import CollisionChecker, InvalidInputError, Scene, SceneError, fk, get_tool, ik, ur5_branch

TCP = get_tool("screwdriver").tcp


@pytest.fixture(scope="module")
def task():
    return ChairTask()


@pytest.fixture(scope="module")
def scenes(task):
    rng = np.random.default_rng(7)
    return {v: [task.sample_scene(v, rng) for _ in range(5)] for v in ("high", "low")}


@pytest.fixture(scope="module")
def demos(task, scenes):
    rng = np.random.default_rng(8)
    return {v: [task.demonstrate_info(s, rng) for s in scenes[v]] for v in ("high", "low")}


def test_registered(task):
    from editmp.tasks import get_task

    assert get_task("chair").name == "chair" and task.tool == "screwdriver"


def test_scenes_valid_and_in_range(task, scenes):
    for variance, ss in scenes.items():
        for s in ss:
            p = s.params
            assert s.task == "chair" and s.tool == "screwdriver"
            assert [b.name for b in s.obstacles] == ["plate", "leg0", "leg1", "leg2", "leg3"]
            assert np.array_equal(s.start, home_configuration())
            if variance == "high":
                for n, (lo, hi) in HIGH.items():
                    assert lo <= p[n] <= hi, n
            else:
                for n, v in NOMINAL.items():
                    assert p[n] == pytest.approx(v)
            assert p["k"] in (0, 1, 2, 3) and p["cross"] in (0, 1, 2, 3) and p["planner"] in (0, 1)
            assert CLEARANCE_RANGE[0] <= p["clearance"] <= p["clearance_max"] <= CLEARANCE_RANGE[1]
            # the leg to cross is the one nearest to the home-tip -> target segment
            a = fk(s.start, TCP)[:2, 3]
            b = s.target[:2]
            legs = leg_centers(p["W_s"], p["L_s"], p["cx"], p["cy"])
            t = np.clip((legs - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
            d = np.linalg.norm(legs - (a + t[:, None] * (b - a)), axis=1)
            assert p["cross"] == int(np.argmin(d))
            # the JSON round trip keeps the scene
            assert Scene.from_json(s.to_json()).params == p
    # seeded: the same generator gives the same scene
    s1 = task.sample_scene("high", np.random.default_rng(3))
    s2 = task.sample_scene("high", np.random.default_rng(3))
    assert s1.params == s2.params and np.array_equal(s1.target, s2.target)


def test_target_geometry(task, scenes):
    for s in scenes["high"] + scenes["low"]:
        p = s.params
        plate, legs = s.obstacles[0], s.obstacles[1:]
        assert plate.center[2] + plate.size[2] / 2 == pytest.approx(0.02)
        for leg in legs:  # legs on the plate's top, 0.04 m in from its edges
            assert leg.center[2] - leg.size[2] / 2 == pytest.approx(0.02)
            assert leg.size[2] == pytest.approx(p["h"])
            assert abs(abs(leg.center[0] - p["cx"]) - (p["W_s"] / 2 - 0.04)) < 1e-12
            assert abs(abs(leg.center[1] - p["cy"]) - (p["L_s"] / 2 - 0.04)) < 1e-12
        leg = legs[p["k"]].center[:2]
        centre = np.array([p["cx"], p["cy"]])
        assert s.target[2] == pytest.approx(0.02)
        assert np.linalg.norm(s.target[:2] - leg) == pytest.approx(0.10, abs=1e-12)
        u, v = s.target[:2] - leg, centre - leg
        assert u @ v / (np.linalg.norm(u) * np.linalg.norm(v)) == pytest.approx(1.0, abs=1e-12)
        assert np.all(np.abs(s.target[:2] - centre) < np.array([p["W_s"], p["L_s"]]) / 2)
        ve = task.ve(s)
        assert ve[:2] == pytest.approx(s.target[:2])
        assert ve[2] == pytest.approx(0.02 + p["h"] + p["clearance"])
        assert ve[3:] == pytest.approx(legs[p["cross"]].center[:2])


def test_home_free_and_on_the_goals_branch(task, scenes):
    q = home_configuration()
    T = fk(q)
    assert T[:3, 3] == pytest.approx(HOME_TOOL0, abs=1e-6)
    assert T[:3, 2] == pytest.approx([0, 0, -1], abs=1e-9)
    assert ur5_branch(q) == BRANCH
    assert not q.flags.writeable
    for s in scenes["high"] + scenes["low"]:
        checker = CollisionChecker(s)
        assert checker.min_clearance(q).distance > 0.0
        g = task.goal_configuration(s)
        assert ur5_branch(g) == ur5_branch(q)
        assert checker.min_clearance(g).distance > 0.0
        assert fk(g, TCP)[:3, 3] == pytest.approx(s.target, abs=1e-5)


def test_wrist_3_turns_the_tool_about_its_axis():
    """The demonstrator sets the yaw through q[5] alone: tip and tool axis stay where they are."""
    q = home_configuration().copy()
    T0 = fk(q, TCP)
    q[5] += 0.7
    T1 = fk(q, TCP)
    assert T1[:3, 3] == pytest.approx(T0[:3, 3], abs=1e-9)
    assert T1[:3, 2] == pytest.approx(T0[:3, 2], abs=1e-9)
    assert not np.allclose(T1[:3, 0], T0[:3, 0])


def test_demonstrations_verified(task, scenes, demos):
    taus = []
    for variance in ("high", "low"):
        for s, d in zip(scenes[variance], demos[variance]):
            tau = d.tau
            assert tau.shape == (8, 6)
            assert np.array_equal(tau[0], s.start)
            checker = CollisionChecker(s)  # a fresh checker: independent of the demonstrator's
            assert checker.check_path(tau, margin=DEMO_MARGIN).ok
            rep = task.success(tau, s, checker)
            assert rep.ok, rep.reason
            assert rep.figures["end_error"] <= 0.010 and rep.figures["tilt"] <= math.radians(5)
            assert all(ur5_branch(q) == BRANCH for q in tau)
            assert s.params["planner"] == 0  # the drawn scene is left as it was
            if d.method == "hand":
                assert np.all(np.abs(task.edit_error(tau, s)) <= ETA)
                P = fk(tau[6], TCP)[:3, 3]
                assert P[2] > s.target[2] + 0.03  # waypoint 6 above the target
            taus.append(tau)
    for i in range(len(taus)):
        for j in range(i + 1, len(taus)):
            assert not np.allclose(taus[i], taus[j])
    # seeded: the same generator gives the same demonstration
    s = scenes["high"][0]
    a = task.demonstrate(s, np.random.default_rng(11))
    b = task.demonstrate(s, np.random.default_rng(11))
    assert np.array_equal(a, b)


def test_ompl_fallback(task, scenes, monkeypatch):
    s = task.sample_scene("high", np.random.default_rng(5))
    monkeypatch.setattr(chair_mod, "HAND_ATTEMPTS", 0)
    d = task.demonstrate_info(s, np.random.default_rng(6))
    assert d.method == "ompl" and s.params["planner"] == 0
    assert np.array_equal(d.tau[0], s.start)
    assert CollisionChecker(s).check_path(d.tau, margin=DEMO_MARGIN).ok
    assert task.success(d.tau, s).ok
    again = task.ompl_path(s, np.random.default_rng(9))
    assert np.array_equal(again, task.ompl_path(s, np.random.default_rng(9)))  # OMPL seeded from the generator


def test_vm_numpy_torch_agree_and_gradient(task, scenes, demos):
    s = scenes["high"][1]
    rng = np.random.default_rng(2)
    tau = np.stack([d.tau for d in demos["high"]]) + rng.normal(0, 0.05, (5, 8, 6))
    v_np = task.vm(tau, s)
    assert v_np.shape == (5, 5)
    t = torch.tensor(tau, dtype=torch.float64, requires_grad=True)
    v_t = task.vm_torch(t, s)
    assert np.abs(v_t.detach().numpy() - v_np).max() < 1e-9
    e_t = task.edit_error_torch(t, s)
    assert np.abs(e_t.detach().numpy() - task.edit_error(tau, s)).max() < 1e-9
    assert np.abs(task.edit_error(tau, s) - (v_np - task.ve(s))).max() == 0.0
    e_t.square().sum().backward()
    assert torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0
    assert t.grad[:, [0, 1, 2, 3, 5, 6]].abs().max() == 0  # vm reads waypoints 4 and 7 only
    # vm of a single movement: tip of waypoint 7 and 4
    one = task.vm(demos["high"][1].tau, s)
    assert one[:2] == pytest.approx(fk(demos["high"][1].tau[7], TCP)[:2, 3])
    assert one[2:] == pytest.approx(fk(demos["high"][1].tau[4], TCP)[[2, 0, 1], 3])


def test_end_off_by_2cm_fails(task, scenes, demos):
    s, tau = scenes["low"][0], np.array(demos["low"][0].tau)
    goal = fk(tau[7], TCP)
    goal[0, 3] += 0.02
    tau[7] = ik(goal, tau[7], tcp=TCP)
    rep = task.success(tau, s)
    assert not rep.ok and not rep.checks["end"]
    assert rep.figures["end_error"] == pytest.approx(0.02, abs=1.5e-3)


def test_straight_path_blocked(task):
    blocked = task.make_scene(**NOMINAL, k=1, clearance=0.06)
    free = task.make_scene(**NOMINAL, k=0, clearance=0.06)
    assert task.straight_path_blocked(blocked)
    assert not task.straight_path_blocked(free)
    # independent: a sample on the straight joint path of the blocked scene hits a link (no tool)
    checker = CollisionChecker(blocked, tool="none")
    path = dense_path(np.array([blocked.start, task.goal_configuration(blocked)]), 100)
    clear = [checker.min_clearance(q) for q in path]
    worst = min(clear, key=lambda c: c.distance)
    assert worst.distance < 0 and worst.pair[1].startswith("leg")


def test_bad_input(task, scenes):
    s = scenes["high"][0]
    with pytest.raises(InvalidInputError):
        task.sample_scene("medium", np.random.default_rng(0))
    with pytest.raises(InvalidInputError):
        task.make_scene(**NOMINAL, k=4, clearance=0.06)
    with pytest.raises(InvalidInputError):
        task.make_scene(**{**NOMINAL, "h": float("nan")}, k=0, clearance=0.06)
    with pytest.raises(InvalidInputError):
        task.make_scene(**{**NOMINAL, "W_s": 0.1}, k=0, clearance=0.06)
    with pytest.raises(InvalidInputError):
        task.make_scene(**NOMINAL, k=0, clearance=-0.01)
    with pytest.raises(InvalidInputError):
        task.vm(np.zeros((7, 6)), s)
    with pytest.raises(InvalidInputError):
        task.vm_torch(np.zeros((8, 6)), s)
    with pytest.raises(InvalidInputError):
        task.success(np.zeros((2, 8, 6)), s)
    with pytest.raises(InvalidInputError):
        task.ve(Scene("avoid", s.start, s.target))
    params = dict(s.params)
    del params["cross"]  # derived from the geometry: the same ve without it
    assert np.array_equal(task.ve(Scene("chair", s.start, s.target, s.obstacles, "screwdriver", params)), task.ve(s))
    with pytest.raises(SceneError, match="params.k"):  # contradicts the geometry
        task.ve(Scene("chair", s.start, s.target, s.obstacles, "screwdriver", {**s.params, "k": (s.params["k"] + 1) % 4}))
    with pytest.raises(SceneError, match="params.widht"):  # not a chair parameter
        task.ve(Scene("chair", s.start, s.target, s.obstacles, "screwdriver", {**s.params, "widht": 1.0}))


def test_layout_kept_per_scene_content():
    """The task keeps the layouts of the last scenes: the same layout as a fresh computation for
    every scene, and a scene whose content changed (its params dict written to) gets its own."""
    import dataclasses

    from editmp.tasks import get_task
    from editmp.tasks.chair import ChairLayout

    task = get_task("chair")
    rng = np.random.default_rng(5)
    scenes = [task.sample_scene("high", rng) for _ in range(12)]
    for s in scenes + scenes[::-1]:  # more scenes than are kept, then again
        assert task.layout(s) == ChairLayout.from_scene(s)
    s = scenes[0]
    lay = task.layout(s)
    s.params["clearance"] = lay.clearance + 0.01  # a dict inside a frozen scene can still be written
    assert task.layout(s).clearance == pytest.approx(lay.clearance + 0.01)
    assert task.layout(s) == dataclasses.replace(lay, clearance=lay.clearance + 0.01)


def test_vm_gather_is_the_stack_of_its_entries(task):
    """The editing error's five entries of tip positions F (..., 2, 3) (x, y at waypoint 7; z, x, y at
    waypoint 4), minus ve: the same values, shape and memory order as the stack of the entries, for
    any batch shape and layout of F (tcp_positions' own, C, Fortran); a wrong shape still fails."""
    from safety import tcp_positions

    rng = np.random.default_rng(11)
    ve = rng.normal(size=5)
    for shape in [(8, 6), (1, 8, 6), (7, 8, 6), (3, 4, 8, 6)]:
        F0 = tcp_positions(rng.normal(size=shape)[..., [7, 4], :], TCP)
        for F in (F0, np.ascontiguousarray(F0), np.asfortranarray(F0)):
            want = np.stack([F[..., 0, 0], F[..., 0, 1], F[..., 1, 2], F[..., 1, 0], F[..., 1, 1]], -1) - ve
            got = task.error_from_features(F, ve)
            assert np.array_equal(got, want) and got.shape == want.shape and got.strides == want.strides
    tau = rng.normal(size=(4, 8, 6))
    F = task.features(tau)
    assert np.array_equal(task.vm(tau, task.sample_scene("high", rng)), task.error_from_features(F, np.zeros(5)))
    with pytest.raises(IndexError):
        task.error_from_features(np.zeros((4, 3, 2)), ve)


def test_screw_points_of_shared_legs():
    """screw_point and crossing_leg by their definitions (on seeded random chairs): the screw point
    on the plate's top, SCREW_OFFSET from leg k's centre towards the plate's centre; the crossing
    leg the one nearest to the segment."""
    from editmp.tasks.chair import SCREW_OFFSET, crossing_leg, screw_point

    rng = np.random.default_rng(12)
    for _ in range(200):
        W, L = rng.uniform(0.3, 1.5, 2)
        cx, cy = rng.uniform(-0.8, 0.8, 2)
        k = int(rng.integers(4))
        legs = leg_centers(W, L, cx, cy)
        p = screw_point(W, L, cx, cy, k)
        assert p.shape == (3,) and p[2] == chair_mod.PLATE_T
        d = np.array([cx, cy]) - legs[k]
        assert np.abs(p[:2] - (legs[k] + SCREW_OFFSET * d / np.linalg.norm(d))).max() == 0.0
        a, b = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
        ab = b[:2] - a[:2]
        s = np.clip((legs - a[:2]) @ ab / (ab @ ab), 0, 1)
        dist = np.linalg.norm(legs - (a[:2] + s[:, None] * ab), axis=1)
        assert dist[crossing_leg(W, L, cx, cy, a, b)] <= dist.min() + 1e-12
