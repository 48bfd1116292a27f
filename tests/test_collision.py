import numpy as np
import pytest

from safety import (
    Box,
    CollisionChecker,
    InvalidInputError,
    UnreachableError,
    fk,
    get_tool,
    ik,
    load_ur5,
    pose,
    robot_geometry,
)
from safety.kinematics import joint_poses, rotvec_to_matrix

SEED = np.array([-0.439, -1.455, 2.357, -0.893, 1.303, -0.010])
DOWN = rotvec_to_matrix((np.pi, 0, 0))


def tool_down_q(p):
    return ik(pose(DOWN, p), SEED, tcp=get_tool("gripper_cube").tcp)


@pytest.fixture(scope="module")
def q_up():
    return tool_down_q([-0.40, 0.10, 0.30])


@pytest.mark.parametrize("gap", [0.001, 0.0, -0.001, 0.0002])
def test_hand_made_cube_cases(q_up, gap):
    """A box beside the held cube: just clear, touching, just inside."""
    c = fk(q_up, get_tool("gripper_cube").tcp)[:3, 3]
    box = Box("probe", c + [0, 0.02 + 0.025 + gap, -0.005], [0.05, 0.05, 0.03])
    cc = CollisionChecker.from_boxes([box], tool="gripper_cube", table=False)
    cl = cc.min_clearance(q_up)
    assert cl.pair == ("cube", "probe")
    assert cl.distance == pytest.approx(gap, abs=1e-6)
    assert cc.in_collision(q_up) == (gap <= 0)
    assert cc.distance(q_up, ("cube", "probe")) == pytest.approx(gap, abs=1e-6)


def test_table_is_an_obstacle(q_up):
    cc = CollisionChecker.from_boxes([], tool="gripper_cube")
    low = tool_down_q([-0.40, 0.10, 0.019])  # cube bottom 1 mm below the table top
    assert cc.min_clearance(low).pair[1] == "table"
    assert cc.min_clearance(low).distance == pytest.approx(-0.001, abs=1e-5)
    assert cc.distance(q_up, ("cube", "table")) == pytest.approx(0.28, abs=1e-5)
    # the shoulder link's mesh hangs 24 mm above the table whatever the pan angle
    assert cc.distance(q_up, ("shoulder_link", "table")) == pytest.approx(cc.distance(low, ("shoulder_link", "table")))


def test_path_check_catches_collision_between_samples():
    qa, qb = tool_down_q([-0.40, -0.15, 0.30]), tool_down_q([-0.40, 0.15, 0.30])
    tcp = get_tool("gripper_cube").tcp
    mid = fk((qa + qb) / 2, tcp)[:3, 3]
    wall = Box("wall", mid, [0.10, 0.01, 0.05])
    cc = CollisionChecker.from_boxes([wall], tool="gripper_cube")
    assert cc.distance(qa, ("cube", "wall")) > 0.05 and cc.distance(qb, ("gripper", "wall")) > 0.05
    assert not cc.in_collision(qa) and not cc.in_collision(qb)
    assert cc.in_collision((qa + qb) / 2)
    res = cc.check_path(np.array([qa, qb]))
    assert not res.ok
    assert "segment 0" in res.reason
    # without the wall the same path is certified
    free = CollisionChecker.from_boxes([], tool="gripper_cube").check_path(np.array([qa, qb]))
    assert free.ok and free.clearance_bound > 0


def test_certified_paths_pass_dense_recheck(rng):
    """Seeded random segments among random boxes: whatever check_path certifies is clear densely."""
    certified = 0
    margin = 0.01
    for trial in range(25):
        boxes = [Box(f"b{i}", [rng.uniform(-0.6, -0.2), rng.uniform(-0.3, 0.3), rng.uniform(0.02, 0.3)],
                     rng.uniform(0.03, 0.12, 3)) for i in range(3)]
        cc = CollisionChecker.from_boxes(boxes, tool="gripper_cube")
        qa = tool_down_q([rng.uniform(-0.55, -0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.15, 0.4)])
        qb = qa + rng.uniform(-0.5, 0.5, 6)
        res = cc.check_path(np.array([qa, qb]), margin=margin)
        if not res.ok:
            continue
        certified += 1
        s = np.linspace(0, 1, 400)[:, None]
        dense = cc.min_clearance_batch(qa + s * (qb - qa))
        assert dense.min() >= margin - 1e-9
        assert dense.min() >= res.clearance_bound - 1e-9
    assert certified >= 5


def test_sphere_bounds_never_exceed_exact(rng):
    boxes = [Box(f"b{i}", [-0.4 + 0.05 * i, 0.1 * i - 0.2, 0.04], [0.05, 0.05, 0.08]) for i in range(5)]
    cc = CollisionChecker.from_boxes(boxes, tool="screwdriver")
    lim = load_ur5().limits
    Q = rng.uniform(lim.lower, lim.upper, (60, 6))
    LB = cc.lower_bounds(Q)
    for q, lb in zip(Q, LB):
        ex = cc.distances(q)
        pos = ex > 0
        assert np.all(lb[pos] <= ex[pos] + 1e-9)
        assert np.all(lb[~pos] <= 1e-9)  # a collision is never hidden by the bound
        # table pairs are computed exactly from the hull vertices (python-fcl's GJK can be above it)
        ref = np.where(cc.exact_pairs & (lb >= 0), lb, ex)
        m = cc.min_clearance(q).distance
        assert m == pytest.approx(ref.min(), abs=1e-9) or ex.min() < 0


def test_table_distances_are_the_lowest_hull_point(rng):
    """The table pairs' exact distances: the lowest vertex (cylinder: analytic lowest point) above
    the table top, never above python-fcl's distance, and equal to a brute-force vertex check."""
    for tool in ("gripper_cube", "screwdriver", "pen"):
        cc = CollisionChecker.from_boxes([], tool=tool)
        Q = rng.normal(scale=1.0, size=(40, 6)) + [0, -1.57, 1.57, -1.57, -1.57, 0]
        LB = cc.lower_bounds(Q)
        cols = np.nonzero(cc.exact_pairs)[0]
        assert len(cols) == cc.n_env  # every body but base_link against the table
        for q, lb in zip(Q, LB):
            ex = cc.distances(q)
            assert np.all(lb[cols] <= ex[cols] + 1e-9)
            T = cc.body_poses(q)
            for c in cols:
                b = cc.geometry.bodies[cc.pairs[c, 1]]
                if b.name == "screwdriver" or b.name == "pen":
                    pts = b.points @ T[cc.pairs[c, 1], :3, :3].T + T[cc.pairs[c, 1], :3, 3]  # sampled rims
                    assert lb[c] <= pts[:, 2].min() + 1e-12 and lb[c] >= pts[:, 2].min() - 2e-4
                else:
                    pts = b.points @ T[cc.pairs[c, 1], :3, :3].T + T[cc.pairs[c, 1], :3, 3]
                    assert lb[c] == pytest.approx(pts[:, 2].min(), abs=1e-12)


@pytest.mark.parametrize("tool", ["none", "pen", "gripper_cube", "screwdriver"])
def test_sphere_covers_contain_bodies(tool, rng):
    g = robot_geometry(tool)
    for b in g.bodies:
        # random points of the convex hull: convex combinations of its vertices
        w = rng.dirichlet(np.ones(len(b.points)) * 0.2, 500)
        pts = np.concatenate([w @ b.points, b.points])
        d = np.linalg.norm(pts[:, None, :] - b.spheres[None, :, :3], axis=2) - b.spheres[None, :, 3]
        assert d.min(axis=1).max() <= 1e-9, b.name


def test_self_collision_pairs_follow_srdf():
    g = robot_geometry("screwdriver")
    names = {frozenset((g.bodies[a].name, g.bodies[b].name)) for a, b in g.self_pairs}
    assert frozenset(("upper_arm_link", "forearm_link")) not in names  # disabled in the SRDF
    assert frozenset(("base_link", "forearm_link")) in names
    assert frozenset(("screwdriver", "forearm_link")) in names
    assert frozenset(("screwdriver", "wrist_3_link")) not in names  # the flange holds it


def test_folded_arm_self_collides():
    cc = CollisionChecker.from_boxes([], tool="none", table=False)
    q = np.array([0.0, -1.57, 3.0, 0.0, 0.0, 0.0])  # elbow folded onto the upper arm
    cl = cc.min_clearance(q)
    assert cl.distance < 0


def test_bad_path_input():
    cc = CollisionChecker.from_boxes([], tool="none")
    with pytest.raises(InvalidInputError, match="shape"):
        cc.check_path(np.zeros((3, 5)))
    with pytest.raises(InvalidInputError, match="finite"):
        cc.check_path(np.full((2, 6), np.nan))


def test_table_second_order_bound_holds_on_dense_segments(rng):
    """Along a joint-space segment the lowest point's height stays >= min(ends) - M/8 (M = (sum|dq|)^2
    max_j R_jb): checked on dense exact table distances of random segments near the table."""
    cc = CollisionChecker.from_boxes([], tool="gripper_cube")
    cols = np.nonzero(cc.exact_pairs)[0]
    rmax = cc.geometry.motion_radii[cc.pairs[cols, 1]].max(axis=1)
    home = np.array([-0.099, -1.694, 2.579, -2.456, -1.571, 1.472])
    for _ in range(30):
        qa = home + rng.normal(scale=0.2, size=6)
        qb = qa + rng.normal(scale=0.15, size=6)
        s = np.linspace(0, 1, 201)[:, None]
        d = cc.lower_bounds(qa + s * (qb - qa))[:, cols]
        bound = np.minimum(d[0], d[-1]) - np.abs(qb - qa).sum() ** 2 * rmax / 8
        assert np.all(d.min(axis=0) >= bound - 1e-12)


def test_pair_motion_bounds_hold_for_self_pairs(rng):
    """A pair's distance changes along a joint step by at most |dq| @ pair_radii[p]; for a self pair
    only the joints between its two bodies count. Checked with exact (fcl) distances on seeded
    random steps, and the self pairs' rows are zero outside those joints."""
    cc = CollisionChecker.from_boxes([Box("b", [-0.45, 0.0, 0.2], [0.1, 0.1, 0.1])], tool="screwdriver")
    g = cc.geometry
    R = cc.pair_radii
    for p, (kind, a, b) in enumerate(cc.pairs):
        if kind == 1:
            j0, j1 = sorted((g.bodies[a].joint, g.bodies[b].joint))
            assert np.all(R[p, :j0] == 0) and np.all(R[p, j1:] == 0) and np.all(R[p, j0:j1] > 0)
    lim = load_ur5().limits
    worst = 0.0
    for _ in range(40):
        q = rng.uniform(lim.lower, lim.upper)
        dq = rng.normal(scale=0.05, size=6)
        d0, d1 = cc.distances(q), cc.distances(q + dq)
        pos = (d0 > 0) & (d1 > 0)
        bound = np.abs(dq) @ R.T
        assert np.all(np.abs(d1 - d0)[pos] <= bound[pos] + 1e-6)
        moved = pos & (bound > 0)
        worst = max(worst, float((np.abs(d1 - d0)[moved] / bound[moved]).max()))
    assert worst > 0.2  # the bound is not vacuous: some pair moves at a fifth of it or more


def test_self_collision_paths_pass_dense_recheck(rng):
    """Seeded random segments near a folded configuration, self pairs only: whatever check_path
    certifies is clear densely, and some segments (through a self collision) are refused."""
    cc = CollisionChecker.from_boxes([], tool="screwdriver", table=False)
    fold = np.array([0.0, -2.0, 2.7, -2.3, -1.57, 0.0])
    certified = refused = 0
    for _ in range(25):
        qa = fold + rng.normal(scale=0.3, size=6)
        qb = qa + rng.normal(scale=0.4, size=6)
        res = cc.check_path(np.array([qa, qb]))
        s = np.linspace(0, 1, 300)[:, None]
        dense = cc.min_clearance_batch(qa + s * (qb - qa))
        if res.ok:
            certified += 1
            assert dense.min() >= res.clearance_bound - 1e-9 and dense.min() > 0
        else:
            refused += 1
            assert dense.min() < 0.01 or "bisections" in res.reason
    assert certified >= 5 and refused >= 3


def _segment_distance_reference(p1, q1, p2, q2):
    """Closest points of two segments by the textbook clamped solution (Ericson, Real-Time Collision
    Detection, 5.1.9), evaluated independently of segment_distance_bound."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    if a <= 1e-18 and e <= 1e-18:
        return float(np.linalg.norm(r))
    if a <= 1e-18:
        s, t = 0.0, float(np.clip(f / e, 0, 1))
    else:
        c = d1 @ r
        if e <= 1e-18:
            s, t = float(np.clip(-c / a, 0, 1)), 0.0
        else:
            b = d1 @ d2
            den = a * e - b * b
            s = float(np.clip((b * f - c * e) / den, 0, 1)) if den > 0 else 0.0
            t = (b * s + f) / e
            if t < 0:
                s, t = float(np.clip(-c / a, 0, 1)), 0.0
            elif t > 1:
                s, t = float(np.clip((b - c) / a, 0, 1)), 1.0
    return float(np.linalg.norm(p1 + s * d1 - p2 - t * d2))


def test_segment_distance_bound_against_the_textbook_solution(rng):
    """Random, crossing, parallel, near-parallel and zero-length segments: the bound is never above
    the closest-point distance and at most 1e-6 (|d1| + |d2|) below it; batched equals one by one."""
    from safety.collision import segment_distance_bound

    n = 600
    P1, Q1, P2, Q2 = (rng.normal(scale=0.3, size=(n, 3)) for _ in range(4))
    k = n // 6
    d = rng.normal(size=(k, 3))
    Q1[:k] = P1[:k] + d
    Q2[:k] = P2[:k] + d * rng.uniform(-2, 2, (k, 1))  # parallel, overlapping or not
    Q2[k:2 * k] = P2[k:2 * k] + (Q1[k:2 * k] - P1[k:2 * k]) + rng.normal(scale=1e-7, size=(k, 3))  # near-parallel
    Q2[2 * k:2 * k + 20] = P2[2 * k:2 * k + 20]  # a point
    Q1[2 * k + 10:2 * k + 30] = P1[2 * k + 10:2 * k + 30]
    mid = (P1[3 * k:4 * k] + Q1[3 * k:4 * k]) / 2  # crossing: the second segment through the first's middle
    Q2[3 * k:4 * k] = 2 * mid - P2[3 * k:4 * k]
    lb = segment_distance_bound(P1, Q1, P2, Q2)
    for i in range(n):
        ref = _segment_distance_reference(P1[i], Q1[i], P2[i], Q2[i])
        slack = 1e-6 * (np.linalg.norm(Q1[i] - P1[i]) + np.linalg.norm(Q2[i] - P2[i])) + 1e-9
        assert ref - slack <= lb[i] <= ref + 1e-12, (i, lb[i], ref)
        assert segment_distance_bound(P1[i], Q1[i], P2[i], Q2[i]) == pytest.approx(lb[i], abs=1e-12)
    assert np.all(np.abs(lb[3 * k:4 * k]) < 1e-9)


@pytest.mark.parametrize("tool", ["none", "pen", "gripper_cube", "screwdriver"])
def test_self_pair_bounds_below_exact_near_self_collision(tool, rng):
    """Near folded configurations (self pairs within centimetres), the capsule bounds of the self
    pairs (and min_clearance's sphere bounds for one configuration) stay below python-fcl's
    distances, and at or below zero where the bodies touch; min_clearance finds the exact minimum."""
    cc = CollisionChecker.from_boxes([], tool=tool, table=False)
    fold = np.array([0.0, -2.0, 2.7, -2.3, -1.57, 0.0])
    Q = fold + rng.normal(scale=0.3, size=(80, 6))
    LB = cc.lower_bounds(Q)
    near = 0
    for q, lb in zip(Q, LB):
        ex = cc.distances(q)
        pos = ex > 0
        assert np.all(lb[pos] <= ex[pos] + 1e-9) and np.all(lb[~pos] <= 1e-9)
        one = cc._one_bounds(q)
        assert np.all(one[pos] <= ex[pos] + 1e-9) and np.all(one[~pos] <= 1e-9)
        assert cc.min_clearance(q).distance == pytest.approx(ex.min(), abs=1e-9)
        near += int(np.any(ex[cc.n_env:] < 0.03))
    assert near >= 10


def test_signed_distance_of_nearly_concentric_boxes(rng):
    """fcl_signed_distance: apart, python-fcl's distance; two overlapping boxes, the penetration depth
    by the separating-axis test, also nearly concentric ones (libccd's penetration step aborted the
    process on such a pair, found by fuzzing scene files); no call may bring the process down."""
    import fcl

    from safety.collision import fcl_signed_distance

    g1, g2 = fcl.Box(0.04, 0.04, 0.04), fcl.Box(0.05, 0.05, 0.05)
    # the pose that aborted the process (as fcl printed it)
    R = np.array([[1, 2.0615697356018758269e-13, 5.4067343430350366645e-11],
                  [2.0615697329543935006e-13, -1, -4.3340472239867278514e-11],
                  [5.4067414508216156328e-11, 4.334048596356625331e-11, -1]])
    a = fcl.CollisionObject(g1, fcl.Transform(R, np.array([-0.28227775572760765987, 0.080453102076785215635,
                                                            0.025000000004407663123])))
    b = fcl.CollisionObject(g2, fcl.Transform(np.eye(3), np.array([-0.2822777557771053436, 0.080453102112574462201,
                                                                   0.025000000000000001388])))
    d, res = fcl_signed_distance(a, b, g1, g2)
    assert d == pytest.approx(-0.045, abs=1e-6)
    p1, p2 = res.nearest_points
    assert np.linalg.norm(p1 - p2) == pytest.approx(0.045, abs=1e-6)
    for _ in range(50):
        off = rng.normal(0, 1e-9, 3)
        R = np.eye(3) + np.array([[0, -1, 1], [1, 0, -1], [-1, 1, 0]]) * rng.normal(0, 1e-11)
        a = fcl.CollisionObject(fcl.Box(0.04, 0.04, 0.04), fcl.Transform(R, np.array([-0.28, 0.08, 0.025]) + off))
        b = fcl.CollisionObject(fcl.Box(0.05, 0.05, 0.05), fcl.Transform(np.eye(3), np.array([-0.28, 0.08, 0.025])))
        d, _ = fcl_signed_distance(a, b, g1, g2)
        assert d == pytest.approx(-0.045, abs=1e-6)
        c = fcl.CollisionObject(fcl.Box(0.04, 0.04, 0.04), fcl.Transform(np.eye(3), np.array([0.2, 0.0, 0.0]) + off))
        d2, res = fcl_signed_distance(a, c, g1, g1)
        assert d2 == pytest.approx(fcl.distance(a, c, fcl.DistanceRequest(), fcl.DistanceResult()), abs=1e-12)
        assert d2 > 0 and len(res.nearest_points) == 2


def test_closest_points_are_the_witnesses_of_the_distance(rng):
    """Seeded random configurations among random boxes: for every pair, closest_points gives the
    pair's distance, two points that far apart, and a point on the box's surface for a box pair."""
    boxes = [Box(f"b{i}", [rng.uniform(-0.6, -0.2), rng.uniform(-0.3, 0.3), rng.uniform(0.05, 0.3)],
                 rng.uniform(0.03, 0.12, 3), rng.uniform(-0.5, 0.5, 3)) for i in range(3)]
    cc = CollisionChecker.from_boxes(boxes, tool="screwdriver")
    by_name = {b.name: b for b in cc.boxes}
    checked = 0
    for _ in range(4):
        q = tool_down_q([rng.uniform(-0.55, -0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.15, 0.4)]) \
            + rng.uniform(-0.3, 0.3, 6)
        for p in rng.choice(len(cc.pairs), 12, replace=False):
            d, pts = cc.closest_points(q, int(p))
            assert pts.shape == (2, 3)
            assert d == pytest.approx(cc.distance(q, int(p)), abs=1e-9)
            if d <= 0:
                continue
            checked += 1
            assert np.linalg.norm(pts[0] - pts[1]) == pytest.approx(d, abs=1e-6)
            name = cc.pair_names[int(p)][1]
            if name in by_name:  # the second point lies on the box's surface
                b = by_name[name]
                local = b.rotation.T @ (pts[1] - b.center)
                assert np.max(np.abs(local) / (b.size / 2)) == pytest.approx(1.0, abs=1e-5)
    assert checked >= 20
    assert cc.closest_points(q, cc.pair_names[0])[0] == pytest.approx(cc.distance(q, 0), abs=1e-9)
    with pytest.raises(InvalidInputError, match="pair"):
        cc.closest_points(q, ("cube", "nothing"))
    with pytest.raises(InvalidInputError, match="pair"):
        cc.closest_points(q, len(cc.pairs))


def _table_exact(cc, q):
    """The table pairs' exact distances by brute force from pinocchio's body poses (P,), NaN for other
    pairs: a polytope body's lowest hull vertex, a tool cylinder's lowest point (its axis a:
    c_z - h |a_z| - r |(a_x, a_y)|), above the table's top."""
    from safety.collision import TABLE

    T = cc.body_poses(q)
    shapes = {sh.name: sh for sh in cc.geometry.tool.shapes}
    top = TABLE.center[2] + TABLE.size[2] / 2
    out = np.full(len(cc.pairs), np.nan)
    for p in np.flatnonzero(cc.exact_pairs):
        bi = cc.pairs[p, 1]
        b, Tb = cc.geometry.bodies[bi], T[bi]
        sh = shapes.get(b.name) if b.is_tool else None
        if sh is not None and sh.kind == "cylinder":
            a = Tb[:3, 2]
            out[p] = Tb[2, 3] - sh.dims[1] / 2 * abs(a[2]) - sh.dims[0] * np.hypot(a[0], a[1]) - top
        else:
            out[p] = (b.points @ Tb[:3, :3].T + Tb[:3, 3])[:, 2].min() - top
    return out


def _clearance_cases(rng, seeded_demos):
    """Seeded (checker, configurations): random boxes (rotated, some around the tool), every tool,
    with and without the table and self pairs, once a table among the boxes too; the chair task's
    scenes with their demonstrations' waypoints and configurations near them."""
    from safety.collision import TABLE

    lim = load_ur5().limits
    fold = np.array([0.0, -2.0, 2.7, -2.3, -1.57, 0.0])
    cases = []
    for trial in range(14):
        tool = ("none", "pen", "gripper_cube", "screwdriver")[trial % 4]
        Q = []
        for _ in range(6):
            try:
                Q.append(tool_down_q([rng.uniform(-0.55, -0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.02, 0.4)])
                         + rng.normal(scale=0.15, size=6))
            except UnreachableError:  # an unreachable draw: another kind of configuration instead
                Q.append(rng.uniform(lim.lower, lim.upper))
        Q += [rng.uniform(lim.lower, lim.upper) for _ in range(3)]
        Q += [fold + rng.normal(scale=0.3, size=6) for _ in range(3)]
        tcp = get_tool(tool).tcp
        boxes = []
        for i in range(int(rng.integers(0, 6))):
            near = fk(Q[int(rng.integers(0, 6))], tcp)[:3, 3] if i % 2 == 0 else np.array([-0.4, 0.0, 0.2])
            boxes.append(Box(f"b{i}", near + rng.normal(scale=0.12, size=3), rng.uniform(0.02, 0.25, 3),
                             rng.uniform(-np.pi, np.pi, 3)))
        if trial == 5:
            boxes.insert(len(boxes) // 2, TABLE)  # a table among the boxes: bounded by spheres, no base_link pair
        kw = {"table": trial % 3 != 2, "self_collision": trial % 5 != 3}
        cases.append((CollisionChecker.from_boxes(boxes, tool=tool, **kw), np.array(Q), False))
    for scene, tau in seeded_demos:
        if scene.task == "chair":
            Q = np.concatenate([tau, tau[1:-1] + rng.normal(scale=0.05, size=tau[1:-1].shape)])
            cases.append((CollisionChecker(scene), Q, True))
    return cases


def test_min_clearance_is_the_exact_minimum_over_all_pairs(rng, seeded_demos):
    """On seeded random scenes and configurations (and the chair task's), min_clearance equals the
    brute-force minimum over every pair to 1e-9 m: python-fcl on every pair, a table pair clear of
    the table by its lowest point (the exact distance python-fcl's GJK approximates), and names a
    pair that achieves it; with a cap it is min(that, cap); in_collision says whether it is <= 0.
    Box, table and self pairs are each the closest pair in some of the cases."""
    import gc

    cases = _clearance_cases(rng, seeded_demos)
    gc.collect()  # what a checker's compiled query reads and writes must outlive its setup
    junk = [np.full(1000, np.nan) for _ in range(100)]  # noqa: F841 - memory a freed buffer would reuse
    kinds = {"box": 0, "table": 0, "self": 0}
    chair = 0
    for cc, Q, is_chair in cases:
        for q in Q:
            ex = cc.distances(q)
            tab = _table_exact(cc, q)
            clear = cc.exact_pairs & (tab >= 0)
            assert np.all(tab[clear] <= ex[clear] + 1e-9)  # python-fcl is never below the exact lowest point
            assert np.all(np.abs(tab[clear] - ex[clear]) <= 2e-3)  # ... and near it (GJK on the hulls)
            ref = np.where(clear, tab, ex)
            best = float(ref.min())
            cl = cc.min_clearance(q)
            assert cl.distance == pytest.approx(best, abs=1e-9)
            named = [p for p, nm in enumerate(cc.pair_names) if nm == cl.pair]
            assert named and min(ref[named]) == pytest.approx(best, abs=1e-9)
            p = named[int(np.argmin(ref[named]))]
            kinds["self" if cc.pairs[p, 0] == 1 else "table" if cc.exact_pairs[p] else "box"] += 1
            for cap in (-0.01, 0.0, 0.005, 0.03, 0.2):
                assert cc.min_clearance(q, cap=cap).distance == pytest.approx(min(best, cap), abs=1e-9)
            assert cc.in_collision(q) == (best <= 0)
            chair += is_chair
    assert chair >= 20
    assert min(kinds.values()) >= 5, kinds
    empty = CollisionChecker.from_boxes([], tool="none", table=False, self_collision=False)
    assert empty.min_clearance(np.zeros(6)).distance == np.inf
    assert empty.min_clearance(np.zeros(6), cap=0.01).distance == 0.01
    with pytest.raises(InvalidInputError, match="q"):
        cases[0][0].min_clearance(np.zeros(5))


def test_min_clearance_bounds_never_exceed_exact(rng, seeded_demos):
    """min_clearance's bounds of one configuration, for every pair of the seeded cases: at most the
    exact distance (python-fcl's; at most 1e-9 m where a pair touches); the table pairs equal to
    their lowest point; a body-box pair equal to the batched sphere bound (the same formula); a self
    pair at most its sphere pairs' brute-force bound (centre distance less both radii and 1e-9 m)
    and within 1e-6 m of it."""
    n_self = 0
    for cc, Q, _ in _clearance_cases(rng, seeded_demos):
        for q in Q:
            lb = cc._one_bounds(q)
            ex = cc.distances(q)
            pos = ex > 0
            assert np.all(lb[pos] <= ex[pos] + 1e-9) and np.all(lb[~pos] <= 1e-9)
            tab = _table_exact(cc, q)
            assert np.allclose(lb[cc.exact_pairs], tab[cc.exact_pairs], rtol=0, atol=1e-12)
            F = cc.frames(q)
            env = cc._env_bounds(cc.sphere_centers(q, F), F)
            box = np.flatnonzero(~cc.exact_pairs[:cc.n_env])
            assert np.allclose(lb[box], env[box], rtol=0, atol=1e-12)
            C = cc.sphere_centers(q)
            r = cc._sph[:, 3]
            for p in range(cc.n_env, len(cc.pairs)):
                a, b = cc.pairs[p, 1:]
                ia, ib = np.flatnonzero(cc._owner == a), np.flatnonzero(cc._owner == b)
                d = np.linalg.norm(C[ia][:, None] - C[ib][None], axis=2) - r[ia][:, None] - r[ib][None] - 1e-9
                assert d.min() - 1e-6 <= lb[p] <= d.min() + 1e-12
                n_self += 1
    assert n_self > 1000


def test_checkers_sharing_a_layout_do_not_disturb_each_other(rng):
    """Checkers of one tool and box count share their pair layout (built once, read-only): queries
    interleaved between two checkers with other boxes, and run in two threads at once, give what a
    checker built and queried alone gives."""
    import threading

    def boxes(seed):
        r = np.random.default_rng(seed)
        return [Box(f"box{seed}_{k}", r.uniform([-0.6, -0.6, 0.05], [0.6, 0.6, 0.6]), r.uniform(0.05, 0.3, 3),
                    r.uniform(-np.pi, np.pi, 3)) for k in range(3)]

    Q = rng.uniform(-np.pi, np.pi, (12, 6))
    seeds = (int(rng.integers(1 << 30)), int(rng.integers(1 << 30)) | 1 << 30)  # two different seeds
    alone = []
    for s in seeds:
        cc = CollisionChecker.from_boxes(boxes(s), tool="gripper_cube")
        alone.append(([cc.min_clearance(q) for q in Q], cc.lower_bounds(Q), cc.check_path(Q[:3], 0.0)))
    a, b = (CollisionChecker.from_boxes(boxes(s), tool="gripper_cube") for s in seeds)
    assert a.pairs is b.pairs and not a.pairs.flags.writeable and not a.exact_pairs.flags.writeable
    assert a.pair_names != b.pair_names  # the names are each checker's own
    for i, q in enumerate(Q):  # interleaved
        assert a.min_clearance(q) == alone[0][0][i]
        assert b.min_clearance(q) == alone[1][0][i]
    assert np.array_equal(a.lower_bounds(Q), alone[0][1]) and np.array_equal(b.lower_bounds(Q), alone[1][1])
    out = [None, None]

    def run(k):
        cc = CollisionChecker.from_boxes(boxes(seeds[k]), tool="gripper_cube")
        out[k] = ([cc.min_clearance(q) for q in Q for _ in range(5)][::5], cc.check_path(Q[:3], 0.0))

    threads = [threading.Thread(target=run, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for k in range(2):
        assert out[k][0] == alone[k][0]
        assert out[k][1] == alone[k][2]


@pytest.mark.parametrize("tool", ["gripper_cube", "screwdriver"])
def test_exact_distances_with_poses_made_on_demand_are_the_batch_ones(tool, rng):
    """check_path makes body poses only where exact distances need them (_BodyPoses) and takes
    python-fcl's distance without a result object where it keeps no nearest points: seeded random
    configurations among random boxes (some in collision) give the batch's poses bit for bit, and
    distances and witness directions equal fcl_signed_distance's at those poses."""
    import fcl

    from safety.collision import _BodyPoses, _fcl_distance_value, fcl_signed_distance

    boxes = [Box(f"b{k}", rng.uniform([-0.6, -0.6, 0.05], [0.6, 0.6, 0.6]), rng.uniform(0.05, 0.4, 3),
                 rng.uniform(-np.pi, np.pi, 3)) for k in range(3)]
    cc = CollisionChecker.from_boxes(boxes, tool=tool)
    Q = rng.uniform(-np.pi, np.pi, (16, 6))
    F = cc.frames(Q)
    T = F[..., cc._joint_of, :, :] @ cc._placements
    lazy = _BodyPoses(F, cc._joint_of, cc._placements)
    nb, P = len(cc.geometry.bodies), len(cc.pairs)
    r, b = rng.integers(0, len(Q), 200), rng.integers(0, nb, 200)
    assert np.array_equal(lazy[r, b], T[r, b])
    rows = np.sort(rng.integers(0, len(Q), 120))
    cols = rng.integers(0, P, 120)
    w_batch, w_lazy = np.full((120, 3), np.nan), np.full((120, 3), np.nan)
    d_batch = cc._exact_entries(T, rows, cols, w_batch)
    d_lazy = cc._exact_entries(lazy, rows, cols, w_lazy)
    assert np.array_equal(d_batch, d_lazy) and np.array_equal(w_batch, w_lazy, equal_nan=True)
    touching = 0
    for k, (i, p) in enumerate(zip(rows, cols)):
        kind, a, o = cc.pairs[p]
        for bi in ((a,) if kind == 0 else (a, o)):
            cc._body_objs[bi].setTransform(fcl.Transform(T[i, bi, :3, :3], T[i, bi, :3, 3]))
        o2 = cc._box_objs[o] if kind == 0 else cc._body_objs[o]
        g2 = cc._box_geoms[o] if kind == 0 else cc._body_geoms[o]
        d, res = fcl_signed_distance(cc._body_objs[a], o2, cc._body_geoms[a], g2)
        assert d_batch[k] == d == _fcl_distance_value(cc._body_objs[a], o2, cc._body_geoms[a], g2)
        if kind == 0 and d > 0:
            assert np.array_equal(w_batch[k], res.nearest_points[0] - res.nearest_points[1])
        else:
            assert np.isnan(w_batch[k]).all()
        touching += d <= 0
    assert touching < len(rows)  # the random cases include pairs apart


def test_frames_are_the_world_pose_then_the_joint_poses_for_any_batch_shape(rng):
    """frames(q) of a batch (..., 6) is the world-to-base pose followed by joint_poses(q), bit for bit,
    contiguous, for batches of any leading shape (one configuration: pinocchio's frames, to 1e-12)."""
    cc = CollisionChecker(None, tool="none", boxes=[])
    W = np.asarray(cc.robot.chain.world_to_base, float)
    for shape in [(1, 6), (7, 6), (2, 3, 6), (0, 6)]:
        q = rng.uniform(-np.pi, np.pi, shape)
        F = cc.frames(q)
        want = np.concatenate([np.broadcast_to(W, shape[:-1] + (1, 4, 4)), joint_poses(q, cc.robot)], axis=-3)
        assert F.shape == shape[:-1] + (7, 4, 4) and F.flags.c_contiguous
        assert np.array_equal(F, want)
    q = rng.uniform(-np.pi, np.pi, 6)
    assert np.allclose(cc.frames(q), cc.frames(q[None])[0], rtol=0, atol=1e-12)
    with pytest.raises(InvalidInputError):
        cc.frames(np.zeros((3, 5)))
