"""Path laws: the executed motion does the task between the waypoints, judged on the samples.

The judge of a plan's samples is ``benchmarks/executed.py`` (the UR5's DH kinematics and the scene's
own numbers), apart from the path law's and the certificate's code.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

import editmp
from editmp.plan import PlanConfig, PlanningError, postprocess
from editmp.tasks import get_task
from postproc import JointPath, time_law
from postproc.planar import footprint, nudge_polyline, polygon_distance, shadows
from postproc.taskpath import Check, Line, PathLaw, PathLawError, ik_along, realise
from safety import CollisionChecker, certify, fk, fk_batch, get_tool, ik, load_ur5, pose, rotvec_to_matrix

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.executed import dh_fk, figures  # noqa: E402

PEN = rotvec_to_matrix((1.132, -1.331, -1.341))
DOWN = rotvec_to_matrix((np.pi, 0.0, 0.0))


def _plan(task, seed):
    return editmp.plan(editmp.sample_scene(task, "high", seed=seed))


@pytest.fixture(scope="module")
def plans():
    return {t: [_plan(t, 4100 + i) for i in range(2)] for t in ("rectangle", "avoid", "chair")}


# ----------------------------------------------------------------------------- the pieces

def test_ik_along_reaches_random_poses(rng):
    robot = load_ur5()
    q0 = rng.uniform(robot.limits.lower / 2, robot.limits.upper / 2, (40, 6))
    tcp = get_tool("gripper_cube").tcp
    T = fk_batch(q0, tcp)
    q, res = ik_along(T[:, :3, :3], T[:, :3, 3], q0 + rng.normal(0, 0.03, q0.shape), tcp)
    assert res < 1e-9
    T2 = np.array([fk(x, tcp) for x in q])  # pinocchio, not the batched chain the IK used
    assert np.abs(T2 - T).max() < 1e-8


def test_closed_form_ik_solves_every_branch(rng):
    """The UR5's closed form, on the branch of a reference configuration, gives back a configuration
    with that pose (by the model's own kinematics) on that branch; where the reference is the
    configuration itself, that configuration (away from singularities)."""
    import postproc.taskpath as TP

    assert TP._predictor_ok()
    q0 = rng.uniform(-3.0, 3.0, (400, 6))
    T = fk_batch(q0)
    q = TP._closed_form(T[:, :3, :3], T[:, :3, 3], q0)
    ok = np.all(np.isfinite(q), axis=1)
    assert ok.mean() > 0.95  # NaN only where the wrist or shoulder is singular
    assert np.abs(fk_batch(q[ok]) - T[ok]).max() < 1e-9
    assert np.array_equal(TP.branches(q[ok]), TP.branches(q0[ok]))
    regular = ok & (np.abs(np.sin(q0[:, 4])) > 0.1) & (np.abs(np.sin(q0[:, 2])) > 0.1)
    assert np.abs(q[regular] - q0[regular]).max() < 1e-8


def test_ik_along_without_the_closed_form_reaches_the_same_solution(rng, monkeypatch):
    """Where the closed form does not describe the model (wrong DH numbers here), Newton starts from
    the seeds and converges to the same configurations."""
    import postproc.taskpath as TP

    q0 = rng.uniform(-2.0, 2.0, (60, 6))
    q0 = q0[(np.abs(np.sin(q0[:, 4])) > 0.2) & (np.abs(np.sin(q0[:, 2])) > 0.2)]
    tcp = get_tool("screwdriver").tcp
    T = fk_batch(q0, tcp)
    seeds = q0 + rng.normal(0, 0.02, q0.shape)
    q1, r1 = ik_along(T[:, :3, :3], T[:, :3, 3], seeds, tcp)
    monkeypatch.setattr(TP, "_DH", (0.09, -0.43, -0.39, 0.11, 0.095, 0.08))
    monkeypatch.setattr(TP, "_PREDICTOR", {})
    assert not TP._predictor_ok()
    q2, r2 = ik_along(T[:, :3, :3], T[:, :3, 3], seeds, tcp)
    assert r1 < 1e-9 and r2 < 1e-9
    assert np.abs(q1 - q0).max() < 1e-7 and np.abs(q2 - q0).max() < 1e-7


def test_line_helpers_are_numpys_to_the_last_bit(rng):
    """A Line's samples, its polyline check and its rotation check use numpy's arithmetic without
    its wrappers: the same bits as np.linspace and np.linalg.norm / np.clip, and the same decisions
    as np.allclose and np.linalg.det, on seeded random cases."""
    import postproc.taskpath as TP
    from safety import InvalidInputError

    for _ in range(300):
        k = int(rng.integers(1, 8))
        a = rng.uniform(-1, 1, k) * 10.0 ** rng.integers(-4, 2, k)
        b = a + np.abs(rng.standard_normal(k)) * 10.0 ** rng.integers(-4, 1, k)
        b[0] = a[0] if rng.uniform() < 0.1 else b[0]  # a zero step: linspace's own branch
        m = rng.integers(1, 200, k)
        ref = np.concatenate([np.linspace(x, y, j + 1)[1:] for x, y, j in zip(a, b, m)])
        assert np.array_equal(TP._linspaces(a.tolist(), b.tolist(), m.tolist()), ref)
    for _ in range(100):
        x = rng.standard_normal((int(rng.integers(1, 300)), 3))
        P = rng.standard_normal((int(rng.integers(2, 9)), 3))
        if rng.uniform() < 0.2:
            P[1] = P[0]
        a, d = P[:-1], P[1:] - P[:-1]
        lam = np.clip(np.einsum("nkj,kj->nk", x[:, None, :] - a[None], d) / np.maximum((d * d).sum(1), 1e-300), 0, 1)
        ref = np.linalg.norm(x[:, None, :] - (a[None] + lam[..., None] * d[None]), axis=2).min(1)
        assert np.array_equal(TP._polyline_distance(x, P), ref)
    for i in range(400):
        R = rotvec_to_matrix(rng.uniform(-2, 2, 3))
        R = R * (-1 if i % 2 else 1) + rng.standard_normal((3, 3)) * 10.0 ** rng.uniform(-8, -4) * (i % 3 > 0)
        ok = np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) >= 0
        try:
            TP._rotation("r", R)
            assert ok, R
        except InvalidInputError:
            assert not ok, R


def _rect_law(scene):
    task = get_task("rectangle")
    W = task.law_waypoints(scene, task.demonstrate(scene, np.random.default_rng(0)))
    return task, W, task.path_law(scene, W)


def test_rectangle_law_stays_on_the_edges_between_knots(rng):
    task = get_task("rectangle")
    for _ in range(4):
        sc = task.sample_scene("high", rng)
        W = task.law_waypoints(sc, task.demonstrate(sc, rng))
        tp = realise(task.path_law(sc, W))
        s = np.linspace(0, 1, 4001)  # between the knots as well
        f = figures(sc.to_dict(), tp.path(s))
        assert f["plane_mm"] < 1e-3 and f["edge_mm"] < 1e-3 and f["orientation_deg"] < 1e-3, f
        assert f["end_mm"] < 1e-6
        # the corners are reached: stops there, and the path passes each corner exactly
        P = dh_fk(tp.path(tp.path.stops))[:, :3, 3]
        ideal = np.asarray(task.path_law(sc, W).pieces[0].points)[[2, 4, 6]]
        assert np.abs(P - ideal).max() < 1e-8


def test_blended_corners_keep_within_the_blend(rng):
    """Random planar polylines at the cube's height: the realised path leaves the polyline by at most
    the blend (and does leave it at a real corner), and ends exactly at the last point."""
    tcp = get_tool("gripper_cube").tcp
    q0 = ik(pose(DOWN, (-0.3, -0.08, 0.025)), np.array([-0.099, -1.694, 2.579, -2.456, -1.571, 1.472]), tcp=tcp)
    for _ in range(5):
        k = int(rng.integers(3, 7))
        P = np.concatenate([[[-0.3, -0.08]], np.array([-0.3, -0.08]) + np.cumsum(rng.uniform(-0.05, 0.05, (k - 1, 2)), 0)])
        P = np.concatenate([P, np.full((k, 1), 0.025)], 1)
        seeds = [q0]
        for p in P[1:]:
            seeds.append(ik(pose(DOWN, p), seeds[-1], tcp=tcp))
        blend = float(rng.uniform(0.0005, 0.003))
        law = PathLaw((Line(P, DOWN, np.array(seeds), blend=blend),), tcp,
                      (Check("polyline", "polyline", blend + 1e-6, 0),))
        tp = realise(law)
        s = np.linspace(0, 1, 3001)
        x = dh_fk(tp.path(s), 0.10)[:, :3, 3]
        from benchmarks.executed import _seg_dist

        dev = _seg_dist(x, P)
        assert dev.max() <= blend + 1e-6
        assert np.abs(x[:, 2] - 0.025).max() < 1e-6
        assert np.linalg.norm(x[-1] - P[-1]) < 1e-8
        assert tp.check(tp.path(s), s)[0]["ok"]


def test_time_law_rests_at_every_stop():
    sc = editmp.sample_scene("rectangle", "high", seed=11)
    _, _, law = _rect_law(sc)
    tp = realise(law)
    tr = time_law(tp.path, load_ur5().limits)
    for sb in tp.path.stops:
        at = np.nonzero(np.abs(tr.s - sb) < 1e-12)[0]
        assert len(at) >= 2, "the law dwells at the stop for at least two ticks"
        assert np.abs(tr.qd[at]).max() < 1e-6  # rad/s: at rest (the limits are pi rad/s)
    # and the samples between the stops do not overshoot a corner: every sample on the edges
    f = figures(sc.to_dict(), tr.q)
    assert f["edge_mm"] < 1e-3


def test_jointpath_breaks_are_pieces():
    W = np.array([[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0], [1, 1, 0, 0, 0, 0], [1, 1, 1, 0, 0, 0.]])
    p = JointPath(W, np.array([0, 1 / 3, 2 / 3, 1]), breaks=(1, 2))
    s = np.linspace(0, 1, 301)
    # each piece of two waypoints is the straight line between them
    Q = p(s)
    assert np.abs(Q[s <= 1 / 3][:, 1:]).max() < 1e-12
    assert np.allclose(p(np.array([1 / 3, 2 / 3])), W[1:3])
    with pytest.raises(editmp.InvalidInputError, match="breaks"):
        JointPath(W, breaks=(0,))


def test_a_branch_flip_along_the_path_is_refused():
    tcp = get_tool("gripper_cube").tcp
    q0 = ik(pose(DOWN, (-0.3, -0.08, 0.025)), np.array([-0.099, -1.694, 2.579, -2.456, -1.571, 1.472]), tcp=tcp)
    q1 = q0.copy()
    q1[4] = -q1[4]  # wrist flipped: another branch at another TCP pose
    P = np.array([fk(q0, tcp)[:3, 3], fk(q0, tcp)[:3, 3] + [0.05, 0.0, 0.0]])
    with pytest.raises(PathLawError):
        realise(PathLaw((Line(P, DOWN, np.array([q0, q1])),), tcp))


# ----------------------------------------------------------------------------- planar nudge

def _box_poly(rng):
    c = rng.uniform(-0.2, 0.2, 2)
    h = rng.uniform(0.01, 0.06, 2)
    a = rng.uniform(0, np.pi)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return (np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * h) @ R.T + c


def _boundary(poly, n=200):
    pts = []
    for a, b in zip(poly, np.roll(poly, -1, 0)):
        pts.append(a + np.linspace(0, 1, n, endpoint=False)[:, None] * (b - a))
    return np.concatenate(pts)


def _inside(P, poly):
    """Which points P (n, 2) lie inside the counter-clockwise convex polygon ``poly``."""
    e = np.roll(poly, -1, 0) - poly
    rel = P[:, None, :] - poly[None]
    return (e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0] >= 0).all(1)


def test_polygon_distance_is_exact_when_apart(rng):
    for _ in range(30):
        A, B = _box_poly(rng), _box_poly(rng)
        d, u = polygon_distance(A, B)
        bA, bB = _boundary(A), _boundary(B)
        brute = np.linalg.norm(bA[:, None] - bB[None], axis=2).min()
        if d > 0:
            assert abs(d - brute) < 2e-3 * max(np.ptp(A), np.ptp(B)) + 1e-4, (d, brute)
            assert (A @ u).min() - (B @ u).max() == pytest.approx(d, abs=1e-12)
        else:  # overlapping: the boundaries meet, or one holds a vertex of the other
            assert d <= 1e-12
            assert brute < 5e-3 or _inside(A, B).any() or _inside(B, A).any()


def test_planar_nudge_clears_a_blocked_polyline(rng):
    """A polyline through a box, nudged: every swept segment keeps the margin by the exact distance,
    no point moves beyond the trust region, the fixed ends stay."""
    F = np.array([[-0.03, -0.02], [0.03, -0.02], [0.03, 0.02], [-0.03, 0.02]])
    for _ in range(10):
        O = np.array([[-0.01, -0.01], [0.01, -0.01], [0.01, 0.01], [-0.01, 0.01]]) + rng.uniform(-0.01, 0.01, 2)
        P = np.stack([np.full(6, 0.0), np.linspace(-0.15, 0.15, 6)], 1) + [rng.uniform(-0.005, 0.005), 0.0]
        assert polygon_distance(np.concatenate([P[2] + F, P[3] + F]), O)[0] < 0  # blocked
        res = nudge_polyline(P, F, [("O", O)], margin=0.004, trust=0.07)
        assert res.status == "solved", res.reason
        assert np.allclose(res.points[[0, -1]], P[[0, -1]])
        assert np.linalg.norm(res.points - P, axis=1).max() <= 0.07 + 1e-9
        for a, b in zip(res.points[:-1], res.points[1:]):
            d, _ = polygon_distance(np.concatenate([a + F, b + F]), O)
            assert d >= 0.004 - 1e-9
        # and a trust region too small to go around fails with a reason, never a wrong answer
        small = nudge_polyline(P, F, [("O", O)], margin=0.004, trust=0.005)
        assert small.status == "failed" and "trust region" in small.reason


def test_pair_table_at_once_equals_pair_by_pair(rng):
    """The vectorised (segment, obstacle) table gives polygon_distance's distance and direction for
    every pair, with obstacles of different vertex counts, overlapping segments and fixed ends."""
    from postproc.planar import _hull2d, _pair_table, _pair_table_loop, segment_clearances

    F = _hull2d(rng.uniform(-0.03, 0.03, (6, 2)))
    overlaps = 0
    for _ in range(20):
        hexagon = _hull2d(rng.uniform(-0.05, 0.05, (8, 2)) + rng.uniform(-0.2, 0.2, 2))
        obstacles = [("box", _box_poly(rng)), ("hex", hexagon)]
        P = rng.uniform(-0.25, 0.25, (int(rng.integers(2, 9)), 2))
        fixed = {0, len(P) - 1}
        D1, U1 = _pair_table(P, F, obstacles, fixed)
        D2, U2 = _pair_table_loop(P, F, obstacles, fixed)
        assert np.abs(D1 - D2).max() < 1e-12 and np.abs(U1 - U2).max() < 1e-9
        overlaps += int((D2 < 0).sum())
        D3, U3 = _pair_table(P, F, obstacles, fixed)  # what depends on F and the obstacles alone is kept
        assert np.array_equal(D1, D3) and np.array_equal(U1, U3)
        hexagon += 0.03  # the same array, moved: its own table
        D4, U4 = _pair_table(P, F, obstacles, fixed)
        D5, U5 = _pair_table_loop(P, F, obstacles, fixed)
        assert np.abs(D4 - D5).max() < 1e-12 and np.abs(U4 - U5).max() < 1e-9
        assert np.array_equal(segment_clearances(P, F, obstacles), D4.min(1))  # the last table's D serves
        D6, U6 = _pair_table(P, F, obstacles)  # another fixed: its own directions
        D7, U7 = _pair_table_loop(P, F, obstacles)
        assert np.array_equal(D6, D4) and np.abs(U6 - U7).max() < 1e-9
    assert overlaps > 0  # the pushed-sideways directions were compared too


def test_shadows_kept_are_new_arrays_of_the_boxes():
    """Shadows of the same boxes come again as new, writable arrays equal to the boxes' projected
    hulls; a box set that differs gets its own."""
    from postproc.planar import _hull2d
    from safety import Box

    sc = editmp.sample_scene("avoid", "high", seed=4)
    zr = (0.005, 0.125)

    def hulls(boxes):
        out = {}
        for b in boxes:
            C = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
            out[b.name] = _hull2d(((C * b.size / 2) @ b.rotation.T + b.center)[:, :2])
        return out

    a, b = shadows(sc.obstacles, zr), shadows(sc.obstacles, zr)
    want = hulls(sc.obstacles)
    assert [n for n, _ in a] == [n for n, _ in b] == ["A", "B"]
    for (_, Oa), (n, Ob) in zip(a, b):
        assert Oa is not Ob and Ob.flags.writeable and np.array_equal(Ob, want[n])
        Oa[:] = 0.0
    assert all(np.array_equal(O, want[n]) for n, O in shadows(sc.obstacles, zr))
    moved = (Box("A", sc.obstacles[0].center + [0.0, 0.0, 0.2], sc.obstacles[0].size), sc.obstacles[1])
    assert [n for n, _ in shadows(moved, zr)] == ["B"]  # A lifted above the tool's heights
    turned = (Box("A", sc.obstacles[0].center, sc.obstacles[0].size, [0.0, 0.0, 0.3]), sc.obstacles[1])
    assert np.array_equal(shadows(turned, zr)[0][1], hulls(turned)["A"])


def test_footprint_of_the_gripper_is_its_box():
    F, (zlo, zhi) = footprint(get_tool("gripper_cube"), DOWN)
    assert np.allclose(np.sort(np.abs(F), axis=0).max(0), [0.03, 0.02])
    assert zlo == pytest.approx(-0.02) and zhi == pytest.approx(0.10)
    sc = editmp.sample_scene("avoid", "high", seed=3)
    assert {n for n, _ in shadows(sc.obstacles, (0.025 + zlo, 0.025 + zhi))} == {"A", "B"}


# ----------------------------------------------------------------------------- plans

def test_certified_plans_do_the_task_on_every_sample(plans):
    """Judged by DH kinematics and the scene's numbers on the final samples (the targets)."""
    for p in plans["rectangle"]:
        f = figures(p.scene.to_dict(), p.trajectory.q)
        assert f["plane_mm"] <= 0.5 and f["edge_mm"] <= 1.0 and f["orientation_deg"] <= 1.0 and f["end_mm"] <= 0.5, f
    for p in plans["avoid"]:
        f = figures(p.scene.to_dict(), p.trajectory.q)
        assert f["height_mm"] <= 1.0 and f["tilt_deg"] <= 2.0 and f["end_mm"] <= 0.5, f
    for p in plans["chair"]:
        f = figures(p.scene.to_dict(), p.trajectory.q)
        assert f["end_mm"] <= 0.5 and f["end_tilt_deg"] <= 0.5 and f["approach_line_mm"] <= 1.0, f
        assert f["vertical_descent_mm"] >= 30.0, f
    for ps in plans.values():
        for p in ps:
            assert p.certificate.ok and p.certificate.task and all(c["ok"] for c in p.certificate.task)
            assert p.nudge_move <= p.config.trust_tcp + 1e-9
            assert "task" in p.certificate.figures() and "task" in p.certificate.summary()


def test_task_checks_tcp_poses_are_the_last_joint_frame_times_flange_and_tcp(plans, rng):
    """TaskPath.tcp_poses (the task checks' kinematics) against the joint frames' composition, on the
    plans' samples and on random configurations."""
    from safety import joint_poses, load_ur5

    for ps in plans.values():
        tp = ps[0].path
        Ft = load_ur5().chain.flange @ tp.law.tcp
        for q in (ps[0].trajectory.q, rng.uniform(-np.pi, np.pi, (50, 6))):
            assert np.abs(tp.tcp_poses(q) - joint_poses(q)[:, 5] @ Ft).max() <= 1e-14


def _ik_near(q, tcp, dp):
    T = fk(q, tcp)
    return ik(pose(T[:3, :3], T[:3, 3] + dp), q, tcp=tcp)


@pytest.mark.parametrize("task,check", [("rectangle", "plane"), ("avoid", "carrying_height"), ("chair", "end")])
def test_a_broken_law_fails_the_certificate_with_its_figure(plans, task, check):
    p = plans[task][0]
    tr = p.trajectory
    tcp = get_tool(p.scene.tool).tcp
    q = np.array(tr.q)
    k = len(q) - 1 if check == "end" else len(q) // 2
    dp = np.array([0.002, 0.0, 0.0]) if check == "end" else np.array([0.0, 0.0, 0.002])  # twice a limit at most
    q[k] = _ik_near(q[k], tcp, dp)
    if check == "end":  # the motion ends there, at rest
        q[-1] = q[k]
    cert = certify(tr.t, q, tr.limits, CollisionChecker(p.scene), margin=p.margin, dt=tr.dt,
                   task_checks=lambda qq, s, t: p.path.check(qq, tr.s, t))
    assert not cert.ok
    c = {c["name"]: c for c in cert.task}[check]
    assert not c["ok"] and c["value"] == pytest.approx(2e-3, abs=1e-5)
    assert c["where"] == pytest.approx(tr.t[k])
    assert any(check in r for r in cert.reasons)


def test_the_trust_region_turns_a_far_nudge_into_a_typed_failure():
    """avoid: waypoints on the straight line from S to G, which A blocks; the planar nudge has to go
    around A (centimetres), which a 5 mm trust region refuses, naming the figure."""
    task = get_task("avoid")
    sc = editmp.sample_scene("avoid", "high", seed=5)
    tcp = get_tool("gripper_cube").tcp
    S = fk(np.asarray(sc.start), tcp)[:3, 3]
    W = [np.asarray(sc.start)]
    for lam in np.linspace(0, 1, 8)[1:]:
        W.append(ik(pose(DOWN, S + lam * (np.asarray(sc.target) - S)), W[-1], tcp=tcp))
    W = np.array(W)
    with pytest.raises(PlanningError) as e:
        postprocess(sc, W, PlanConfig(trust_tcp=0.005))
    assert e.value.stage == "nudge" and "trust region of 5 mm" in e.value.reason
    assert e.value.figures["trust_tcp"] == 0.005
    with pytest.raises(editmp.InvalidInputError, match="trust_tcp"):
        PlanConfig(trust_tcp=0.0)


def test_the_chair_nudge_keeps_its_trust_region():
    """chair: the joint NLP's TCP bound is the trust region; a plan's nudge stays inside it, and
    one too small for a needed nudge fails at stage 'nudge'."""
    task = get_task("chair")
    found = False
    for seed in range(4200, 4230):
        sc = editmp.sample_scene("chair", "high", seed=seed)
        tau = task.demonstrate(sc, np.random.default_rng(seed))
        tau = tau + np.random.default_rng(seed).normal(0, 0.03, tau.shape) * (np.arange(8) > 0)[:, None]
        try:
            p = postprocess(sc, tau)
        except PlanningError:
            continue
        if p.nudge.status != "solved" or p.nudge_move < 0.004:
            continue
        found = True
        assert p.nudge_move <= p.config.trust_tcp + 1e-9
        assert np.abs(p.waypoints - p.law_waypoints).max() <= p.config.trust_joint + 1e-9
        # a smaller region: the NLP finds a nudge inside it, or the attempt fails at the nudge
        small = PlanConfig(trust_tcp=p.nudge_move / 4, trust_joint=0.2)
        try:
            q = postprocess(sc, tau, small)
            assert q.nudge_move <= small.trust_tcp + 1e-9
            assert np.abs(q.waypoints[:7] - q.law_waypoints[:7]).max() <= 0.2 + 1e-9
        except PlanningError as e:
            assert e.stage == "nudge"
        with pytest.raises(PlanningError) as e:  # a needed nudge of > 4 mm cannot fit in 1 mrad
            postprocess(sc, tau, PlanConfig(trust_tcp=1e-4, trust_joint=1e-3))
        assert e.value.stage == "nudge" and "trust" in e.value.reason
        break
    if not found:
        pytest.skip("no scene among 30 needed a chair nudge of more than 4 mm")


def test_sample_by_sample_ik_when_the_batch_does_not_converge(monkeypatch):
    """Where the batched IK of a Line leaves a residual, each sample is lifted from the one before:
    the path is the same task path."""
    import postproc.taskpath as TP

    task = get_task("rectangle")
    sc = task.sample_scene("high", 3)
    law = task.path_law(sc, task.law_waypoints(sc, task.demonstrate(sc, np.random.default_rng(0))))
    orig, calls = TP._ik_solve, []

    def first_fails(*a, **kw):
        q, res, Tj = orig(*a, **kw)
        calls.append(1)
        return (q, 1.0, None) if len(calls) == 1 else (q, res, Tj)

    monkeypatch.setattr(TP, "_ik_solve", first_fails)
    tp = realise(law)
    assert len(calls) > 2
    f = figures(sc.to_dict(), tp.path(np.linspace(0, 1, 2001)))
    assert f["plane_mm"] < 1e-3 and f["edge_mm"] < 1e-3


def test_log_so3_is_the_trace_formula():
    """_log_so3 of seeded random rotations (one, a batch, two batch axes; C and transposed layouts) is
    bit for bit the rotation-vector formula written with np.trace and the entries by name."""
    from scipy.spatial.transform import Rotation

    from postproc.taskpath import _log_so3

    def reference(R):
        c = np.minimum(np.maximum((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1.0), 1.0)
        ang = np.arccos(c)
        w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
        s = np.sin(ang)
        return w * np.where(s > 1e-9, ang / (2 * np.maximum(s, 1e-300)), 0.5 + ang**2 / 12)[..., None]

    rng = np.random.default_rng(21)
    for shape in [(), (1,), (14,), (3, 5)]:
        n = int(np.prod(shape))
        R = Rotation.from_rotvec(rng.normal(size=(max(n, 1), 3)) * rng.uniform(1e-6, 3.0, (max(n, 1), 1)))
        R = R.as_matrix().reshape(shape + (3, 3))
        for RR in (R, np.swapaxes(R, -1, -2)):
            got, want = _log_so3(RR), reference(RR)
            assert got.shape == want.shape and np.array_equal(got, want)
    small = Rotation.from_rotvec([[1e-10, 0.0, 0.0]]).as_matrix()  # the series branch near the identity
    assert np.array_equal(_log_so3(small), reference(small))
