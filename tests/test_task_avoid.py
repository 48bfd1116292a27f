"""The ``avoid`` task: scenes, vm / edit error (numpy and torch), success and the demonstrator."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from editmp.tasks.avoid import FOOTPRINT, HIGH, NOMINAL, PLANE_Z, START_XY, AvoidTask, _ik_xy, _tcp
from editmp.tasks.base import DEMO_MARGIN, ETA
from safety import CollisionChecker, InvalidInputError, Scene, fk, ur5_branch

TASK = AvoidTask()


def _scenes(variance: str, n: int, seed: int):
    rng = np.random.default_rng(seed)
    return [TASK.sample_scene(variance, rng) for _ in range(n)]


@pytest.fixture(scope="module")
def demos():
    """A few demonstrations per variance: (scene, checker, tau)."""
    out = {}
    for variance, seed in (("high", 1), ("low", 2)):
        rng = np.random.default_rng(seed)
        rows = []
        for scene in _scenes(variance, 6, seed + 10):
            checker = CollisionChecker(scene)
            rows.append((scene, checker, TASK.demonstrate(scene, rng, checker)))
        out[variance] = rows
    return out


@pytest.mark.parametrize("variance", ["high", "low"])
def test_scenes_valid_and_in_range(variance):
    for scene in _scenes(variance, 20, 3):
        p = scene.params
        assert scene.task == "avoid" and scene.tool == "gripper_cube"
        lo = {k: v[0] for k, v in HIGH.items()}
        hi = {k: v[1] for k, v in HIGH.items()}
        if variance == "low":
            for k in ("W", "L", "gap", "B_T", "B_W", "B_yc"):
                assert p[k] == NOMINAL[k]
        for k in ("W", "L", "gap", "x_G", "y_G", "B_T"):
            assert lo[k] <= p[k] <= hi[k], k
        assert p["W"] <= p["B_W"] <= p["W"] + HIGH["B_extra"][1] + 1e-12
        # B covers A's y-extent; A always spans at least -0.26 .. -0.30
        assert p["B_yc"] - p["B_W"] / 2 <= -0.01 - p["W"] / 2 + 1e-12
        assert p["B_yc"] + p["B_W"] / 2 >= -0.01 + p["W"] / 2 - 1e-12
        A = scene.obstacle("A")
        assert A.center[0] + A.size[0] / 2 == pytest.approx(-0.26)
        assert A.center[0] - A.size[0] / 2 == pytest.approx(-0.30 - p["L"])
        assert scene.obstacle("B").center[0] + scene.obstacle("B").size[0] / 2 == pytest.approx(-0.3 - p["L"] - p["gap"])
        # start: S in the plane, tool down, elbow up, collision-free; every S->G path crosses the band
        T = fk(scene.start, _tcp())
        np.testing.assert_allclose(T[:3, 3], [*START_XY, PLANE_Z], atol=1e-6)
        np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-6)
        assert ur5_branch(scene.start) == (1, 1, -1)
        assert CollisionChecker(scene).min_clearance(scene.start).distance > 0
        band_lo, band_hi = -0.01 - p["W"] / 2, -0.01 + p["W"] / 2
        assert START_XY[1] + FOOTPRINT[1] < band_lo and p["y_G"] - FOOTPRINT[1] > band_hi
        np.testing.assert_allclose(TASK.ve(scene), [p["W"], p["L"], p["gap"], p["x_G"], p["y_G"]])


@pytest.mark.parametrize("variance", ["high", "low"])
def test_demonstrations_pass_every_check(demos, variance):
    rows = demos[variance]
    for scene, checker, tau in rows:
        assert tau.shape == (8, 6)
        np.testing.assert_array_equal(tau[0], scene.start)
        assert checker.check_path(tau, margin=DEMO_MARGIN).ok
        report = TASK.success(tau, scene, checker)
        assert report.ok, report.reason
        assert report.figures["end_error"] <= 1e-5
        err = TASK.edit_error(tau, scene)
        assert np.all(np.abs(err) <= ETA), err
        # every waypoint in the plane, tool down, on the start's branch
        T = np.array([fk(q, _tcp()) for q in tau])
        np.testing.assert_allclose(T[:, 2, 3], PLANE_Z, atol=1e-5)
        np.testing.assert_allclose(T[:, :3, 2], np.tile([0, 0, -1], (8, 1)), atol=1e-5)
        assert all(ur5_branch(q) == ur5_branch(scene.start) for q in tau)
    taus = np.array([r[2] for r in rows])
    for i in range(len(taus)):
        for j in range(i + 1, len(taus)):
            assert not np.allclose(taus[i], taus[j])


def test_demonstrations_vary_in_one_scene():
    scene = _scenes("low", 1, 4)[0]
    checker = CollisionChecker(scene)
    rng = np.random.default_rng(5)
    a, b = TASK.demonstrate(scene, rng, checker), TASK.demonstrate(scene, rng, checker)
    assert np.abs(a - b).max() > 1e-3
    # determinism: the same generator state gives the same demonstration
    np.testing.assert_array_equal(TASK.demonstrate(scene, np.random.default_rng(5), checker), a)


def test_ompl_fallback_is_verified_and_seeded():
    scene = _scenes("high", 1, 6)[0]
    checker = CollisionChecker(scene)
    res = TASK.demonstrate_info(scene, np.random.default_rng(7), checker, hand_attempts=0)
    assert res.method == "ompl"
    assert checker.check_path(res.tau, margin=DEMO_MARGIN).ok
    assert TASK.success(res.tau, scene, checker).ok
    assert np.all(np.abs(TASK.edit_error(res.tau, scene)) <= ETA)
    again = TASK.demonstrate_info(scene, np.random.default_rng(7), checker, hand_attempts=0)
    np.testing.assert_array_equal(again.tau, res.tau)


def test_numpy_and_torch_agree(demos):
    for variance in ("high", "low"):
        scene, _, tau = demos[variance][0]
        noisy = tau + np.random.default_rng(0).normal(0, 0.02, (8, 6))  # a movement with nonzero errors
        taus = np.stack([tau, noisy])
        t = torch.tensor(taus, dtype=torch.float64)
        np.testing.assert_allclose(TASK.vm_torch(t, scene).numpy(), TASK.vm(taus, scene), atol=1e-9, rtol=0)
        np.testing.assert_allclose(TASK.edit_error_torch(t, scene).numpy(), TASK.edit_error(taus, scene),
                                   atol=1e-9, rtol=0)
        assert TASK.vm(taus, scene).shape == (2, 4) and TASK.edit_error(taus[0], scene).shape == (4,)


def test_torch_gradient_finite_and_nonzero(demos):
    scene, _, tau = demos["high"][0]
    t = torch.tensor(tau[None], dtype=torch.float64, requires_grad=True)
    v = TASK.vm_torch(t, scene)
    for k in range(4):
        (g,) = torch.autograd.grad(v[0, k], t, retain_graph=True)
        assert torch.isfinite(g).all() and g.abs().max() > 0, TASK.vm_names[k]
    # an edit error that is active (the crossing pushed into A) has a gradient
    tau_bad = tau.copy()
    tau_bad[1:7, 0] -= 0.15  # swing the inner waypoints towards A (pan joint)
    t = torch.tensor(tau_bad[None], dtype=torch.float64, requires_grad=True)
    e = TASK.edit_error_torch(t, scene)
    e.abs().sum().backward()
    assert torch.isfinite(t.grad).all() and t.grad.abs().max() > 0


def test_stopping_short_fails_on_end_error(demos):
    scene, checker, tau = demos["low"][0]
    short = tau.copy()
    short[7] = tau[6]
    report = TASK.success(short, scene, checker)
    assert not report.ok and not report.checks["end"]
    assert report.reason.startswith("end error")
    assert report.figures["end_error"] > 0.01


def test_straight_joint_path_hits_A():
    scene = _scenes("high", 1, 8)[0]
    q_goal = _ik_xy(scene.params["x_G"], scene.params["y_G"], np.array(scene.start))
    tau = np.linspace(scene.start, q_goal, 8)
    report = TASK.success(tau, scene)
    assert report.checks["end"] and not report.checks["collision_free"]
    assert not report.ok and "collision" in report.reason
    assert TASK.edit_error(tau, scene)[2] > ETA  # the footprint never gets beyond A's far face


def test_bad_input_raises():
    scene = _scenes("low", 1, 9)[0]
    tau = np.tile(np.asarray(scene.start), (8, 1))
    with pytest.raises(InvalidInputError):
        TASK.vm(tau[:7], scene)
    with pytest.raises(InvalidInputError):
        TASK.success(np.tile(tau, (2, 1, 1)), scene)
    bad = tau.copy()
    bad[3, 2] = np.nan
    for fn in (TASK.vm, TASK.edit_error, TASK.success):
        with pytest.raises(InvalidInputError):
            fn(bad, scene)
    with pytest.raises(InvalidInputError):
        TASK.vm_torch(torch.zeros(2, 7, 6, dtype=torch.float64), scene)
    with pytest.raises(InvalidInputError):
        TASK.vm_torch(tau, scene)  # numpy, not a tensor
    other = Scene("rectangle", scene.start, scene.target, (), "pen", {"w": 0.1})
    for fn in (TASK.ve, lambda s: TASK.vm(tau, s), lambda s: TASK.success(tau, s),
               lambda s: TASK.demonstrate(s, np.random.default_rng(0))):
        with pytest.raises(InvalidInputError):
            fn(other)
    no_params = Scene("avoid", scene.start, scene.target, scene.obstacles, "gripper_cube", {})
    assert np.array_equal(TASK.ve(no_params), TASK.ve(scene))  # the geometry is the scene
    wrong = Scene("avoid", scene.start, scene.target, scene.obstacles, "gripper_cube",
                  {"W": scene.params["W"] + 0.002})
    with pytest.raises(InvalidInputError, match="params.W"):
        TASK.ve(wrong)
    with pytest.raises(InvalidInputError, match="'B'"):
        TASK.ve(Scene("avoid", scene.start, scene.target, scene.obstacles[:1], "gripper_cube", {}))
    with pytest.raises(InvalidInputError):
        TASK.sample_scene("medium", 0)
    with pytest.raises(InvalidInputError):
        TASK.make_scene(0.05, 0.08, 0.05, -0.30, 0.08)  # gap shorter than the footprint
    with pytest.raises(InvalidInputError):
        TASK.make_scene(0.12, 0.08, 0.09, -0.30, 0.08)  # A so wide that it covers the start
    with pytest.raises(InvalidInputError):
        TASK.make_scene(0.05, float("nan"), 0.09, -0.30, 0.08)



def _errors_termwise(task, F, ve):
    """Avoid's editing errors written out term by term from features F (..., 113, 3) and ve (ve read
    as Python floats, as the task reads it: float32 features stay float32)."""
    from editmp.tasks.avoid import A_Y, CLEAR, EDGE_X, FOOTPRINT

    W, L, gap, x_G, y_G = np.asarray(ve, float).tolist()
    x, y = F[..., 0], F[..., 1]
    yl, yh = A_Y - W / 2 - FOOTPRINT[1], A_Y + W / 2 + FOOTPRINT[1]
    m = task._band_mask(y, yl, yh, np)
    l_clear = np.where(m, EDGE_X - (x + FOOTPRINT[0]), np.inf).min(-1)
    l_reach = np.where(m, EDGE_X - (x - FOOTPRINT[0]), -np.inf).max(-1)
    return np.stack([x[..., -1] - x_G, y[..., -1] - y_G, np.maximum(0.0, L + CLEAR - l_clear),
                     np.maximum(0.0, l_reach - (L + gap - CLEAR))], -1)

def test_editing_errors_equal_the_termwise_formula(rng):
    """error_from_features (from the band's largest and smallest x) gives exactly the values of the
    term-wise formula (the minimum of L_clear and the maximum of L_reach over the band mask), on
    seeded random TCP paths, with the band crossed, missed (the nearest samples stand in) and batched."""
    from editmp.tasks.avoid import A_Y

    task = AvoidTask()
    for i in range(40):
        ve = np.array([rng.uniform(0.02, 0.08), rng.uniform(0.0, 0.1), rng.uniform(0.08, 0.12),
                       rng.uniform(-0.5, -0.3), rng.uniform(0.05, 0.15)])
        F = np.cumsum(rng.normal(0, 0.01, (5, 3, 113, 3)), axis=-2) + [-0.4, A_Y + rng.uniform(-0.2, 0.2), 0.03]
        want = _errors_termwise(task, F, ve)
        assert np.array_equal(task.error_from_features(F, ve), want)
        assert np.array_equal(task.error_from_features(F[0, 0], ve), want[0, 0])


def test_layout_and_spec_kept_per_scene_content():
    """The task keeps the layouts (and nudge specs) of the last scenes: the same as a fresh
    computation for every scene, and a scene whose params dict was written to is judged anew."""
    from editmp.tasks.avoid import AvoidLayout
    from safety import SceneError

    task = AvoidTask()
    rng = np.random.default_rng(17)
    scenes = [task.sample_scene("high", rng) for _ in range(12)]
    for s in scenes + scenes[::-1]:  # more scenes than are kept, then again
        assert task.layout(s) == AvoidLayout.from_scene(s)
        spec = task.nudge_spec(s)
        assert np.array_equal(spec.goal, s.target) and spec.margin == 0.003 and not spec.goal.flags.writeable
        assert spec.plane.offset == PLANE_Z
    s = scenes[0]
    lay = task.layout(s)
    s.params["W"] = lay.W + 0.002  # a dict inside a frozen scene can still be written: no longer its geometry
    for fn in (task.layout, task.nudge_spec, task.ve):
        with pytest.raises(SceneError, match="params.W"):
            fn(s)
    s.params["W"] = lay.W
    assert task.layout(s) == lay


def test_band_mask_from_comparisons_equals_the_distance_mask(rng):
    """The band mask from two comparisons (distances only where a row has no sample in the band or
    holds a NaN) is _band_mask's, on seeded rows that cross the band, miss it, touch its edges
    exactly, hold NaN; batched, single, empty, float64 and float32."""
    from editmp.tasks.avoid import _band_mask_np

    for i in range(30):
        yl, yh = -0.01 - rng.uniform(0.03, 0.06), -0.01 + rng.uniform(0.03, 0.06)
        y = np.cumsum(rng.normal(0, 0.01, (4, 5, 113)), axis=-1) + rng.uniform(-0.3, 0.3, (4, 5, 1))
        y[0, 0, 7], y[0, 1, 9] = yl, yh  # on the edges
        y[1, :2] += 1.0  # far above the band: the nearest samples stand in
        if i % 3 == 0:
            y[2, 3, int(rng.integers(113))] = np.nan
        for yy in (y, y.astype(np.float32), y[0, 2], y[1, 0], y[2, 3], y[:0]):
            got, want = _band_mask_np(yy, yl, yh), AvoidTask._band_mask(yy, yl, yh, np)
            assert got.shape == want.shape and np.array_equal(got, want)


def test_editing_errors_on_float32_and_nan_features_equal_the_termwise_formula(rng):
    """error_from_features on float32 features (the bank's) and features with NaN equals the
    term-wise formula in value and dtype."""
    from editmp.tasks.avoid import A_Y

    task = AvoidTask()
    for i in range(20):
        ve = np.array([rng.uniform(0.02, 0.08), rng.uniform(0.0, 0.1), rng.uniform(0.08, 0.12), -0.3, 0.08])
        F = np.cumsum(rng.normal(0, 0.01, (6, 113, 3)), axis=-2) + [-0.4, A_Y + rng.uniform(-0.1, 0.1), 0.03]
        F[1, :, 1] += 0.5  # misses the band
        F[2, int(rng.integers(113)), int(rng.integers(2))] = np.nan
        for FF in (F, F.astype(np.float32)):
            want = _errors_termwise(task, FF, ve)
            got = task.error_from_features(FF, ve)
            assert got.dtype == want.dtype and np.array_equal(got, want, equal_nan=True)


def test_dense_tcp_path_reused_is_a_fresh_equal_array(rng):
    """The last movement's dense TCP path is reused: equal to a fresh computation, in the same
    layout, a new array each call (writing into one changes no other)."""
    from editmp.tasks.avoid import DENSE_PER_SEGMENT
    from editmp.tasks.base import dense_path
    from safety import tcp_positions

    task = AvoidTask()
    scene = _scenes("high", 1, 3)[0]
    for _ in range(3):
        tau = np.asarray(scene.start) + rng.normal(0, 0.05, (8, 6))
        fresh = tcp_positions(dense_path(tau, DENSE_PER_SEGMENT), _tcp())
        P1 = task.features(tau)
        P2 = task.features(tau)
        assert P1 is not P2 and np.array_equal(P1, fresh) and np.array_equal(P2, fresh)
        assert P1.strides == P2.strides == fresh.strides
        P1[:] = 0.0
        P2[:] = 0.0
        assert np.array_equal(task.features(tau), fresh)
        assert np.array_equal(task.vm(tau, scene), task.vm(tau.copy(), scene))
        batch = np.stack([tau, tau + 0.01])
        assert np.array_equal(task.features(batch),
                              tcp_positions(dense_path(batch, DENSE_PER_SEGMENT), _tcp()))
