"""The certificate's second-order bounds for body-box pairs (check_path(second_order=True)): every
direction's gap stays below python-fcl's distance, the witness direction's gap is the distance, the
segment bound holds on dense exact distances, and the mode never certifies what the first-order one
rejects for a collision, nor anything a dense re-check finds closer than the margin."""

import numpy as np
import pytest

from safety import Box, CollisionChecker, fk, get_tool, ik, load_ur5, pose
from safety.kinematics import rotvec_to_matrix

SEED = np.array([-0.439, -1.455, 2.357, -0.893, 1.303, -0.010])
DOWN = rotvec_to_matrix((np.pi, 0, 0))
TOOLS = ["none", "pen", "gripper_cube", "screwdriver"]


def tool_down_q(p, tool):
    return ik(pose(DOWN, p), SEED, tcp=get_tool(tool).tcp)


def random_boxes(rng, k=3):
    return [Box(f"b{i}", [rng.uniform(-0.6, -0.2), rng.uniform(-0.3, 0.3), rng.uniform(0.02, 0.3)],
                rng.uniform(0.03, 0.12, 3), rng.normal(scale=0.5, size=3)) for i in range(k)]


def witness(cc, q, p):
    d, pts = cc.closest_points(q, int(p))
    return d, pts[0] - pts[1]


@pytest.mark.parametrize("tool", TOOLS)
def test_direction_gaps_below_exact_and_tight_on_the_witness(tool, rng):
    lim = load_ur5().limits
    below, tight = 0, []
    for _ in range(6):
        cc = CollisionChecker.from_boxes(random_boxes(rng), tool=tool)
        for q in rng.uniform(lim.lower, lim.upper, (8, 6)):
            T = cc.body_poses(q)
            for p in cc._sph_cols:
                d, w = witness(cc, q, p)
                if d <= 1e-4:
                    continue
                body, box = cc.pairs[p, 1], cc.pairs[p, 2]
                N = np.concatenate([rng.normal(size=(5, 3)), w[None]])
                N /= np.linalg.norm(N, axis=1, keepdims=True)
                g = cc._direction_gaps(np.repeat(T[body][None], 6, 0), np.full(6, body), np.full(6, box), N)
                assert np.all(g <= d + 1e-9), (cc.pair_names[p], g, d)
                below += 1
                tight.append(d - g[-1])
    assert below > 50
    # python-fcl's witness points give the separating direction: its gap is the distance (GJK's tolerance)
    assert np.median(tight) < 1e-6 and np.max(tight) < 1e-3


@pytest.mark.parametrize("tool", ["gripper_cube", "screwdriver"])
def test_second_order_segment_bound_holds_on_dense_exact_distances(tool, rng):
    checked = 0
    for _ in range(20):
        cc = CollisionChecker.from_boxes(random_boxes(rng), tool=tool)
        qa = tool_down_q([rng.uniform(-0.55, -0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.15, 0.4)], tool)
        qb = qa + rng.normal(scale=0.15, size=6)
        Tall = cc.body_poses(np.array([qa, qb]))
        P = len(cc.pairs)
        Nall = np.full((2, P, 3), np.nan)
        cols = []
        for p in cc._sph_cols:
            da, wa = witness(cc, qa, p)
            db, wb = witness(cc, qb, p)
            if da > 1e-4 and db > 1e-4:
                Nall[0, p], Nall[1, p] = wa, wb
                cols.append(p)
        if not cols:
            continue
        cols = np.array(cols)
        E = len(cols)
        bound = cc._segment_direction_bounds(Tall, Nall, np.zeros(E, int), np.ones(E, int), cols,
                                             np.tile(np.abs(qb - qa), (E, 1)))
        s = np.linspace(0, 1, 101)
        dense = np.array([[cc.distance(qa + si * (qb - qa), int(p)) for p in cols] for si in s])
        assert np.all(dense.min(axis=0) >= bound - 1e-9)
        checked += E
    assert checked > 20


def test_second_order_check_path_is_sound_and_no_weaker(rng):
    """Random segments among random boxes: what the second-order mode certifies is clear densely,
    and whatever the first-order mode certifies it certifies too."""
    margin, both, more = 0.005, 0, 0
    for _ in range(30):
        cc = CollisionChecker.from_boxes(random_boxes(rng), tool="gripper_cube")
        qa = tool_down_q([rng.uniform(-0.55, -0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.15, 0.4)], "gripper_cube")
        Q = np.array([qa, qa + rng.uniform(-0.4, 0.4, 6), qa + rng.uniform(-0.4, 0.4, 6)])
        old = cc.check_path(Q, margin, tighten=0.0)
        new = cc.check_path(Q, margin, tighten=0.0, step=0.05, second_order=True)
        if old.ok:
            assert new.ok
            both += 1
        if new.ok:
            more += not old.ok
            s = np.linspace(0, 1, 300)[:, None]
            for a, b in zip(Q[:-1], Q[1:]):
                dense = cc.min_clearance_batch(a + s * (b - a))
                assert dense.min() >= margin - 1e-9
                assert dense.min() >= new.clearance_bound - 1e-9
    assert both >= 5


def test_second_order_mode_catches_collision_between_samples():
    tool = "gripper_cube"
    qa, qb = tool_down_q([-0.40, -0.15, 0.30], tool), tool_down_q([-0.40, 0.15, 0.30], tool)
    mid = fk((qa + qb) / 2, get_tool(tool).tcp)[:3, 3]
    cc = CollisionChecker.from_boxes([Box("wall", mid, [0.10, 0.01, 0.05])], tool=tool)
    assert not cc.in_collision(qa) and not cc.in_collision(qb) and cc.in_collision((qa + qb) / 2)
    for step in (0.02, 0.05, 1.0):
        res = cc.check_path(np.array([qa, qb]), 0.0, tighten=0.0, step=step, second_order=True)
        assert not res.ok and "segment 0" in res.reason
