"""ProMP, DMP and AdaptProMP baselines (editmp/baselines/promp.py).

Fitted on small seeded demonstration sets made here (generate_demos, 20 each), never on out/demos.
"""

import dataclasses

import numpy as np
import pytest

from editmp.baselines import BaselineFailed, conditioning, resample_waypoints
from editmp.baselines.promp import AdaptProMPBaseline, BoxClearance, DMPBaseline, ProMPBaseline, dense_demos
from editmp.demos import generate_demos
from editmp.tasks import get_task
from safety import CollisionChecker, InvalidInputError, fk

TEST_SEED = 300000  # the benchmarks' test scenes
DEMO_SEEDS = {"avoid": 3, "chair": 1, "rectangle": 2}
METHODS = {"ProMP": ProMPBaseline, "DMP": DMPBaseline, "AdaptProMP": AdaptProMPBaseline}


@pytest.fixture(scope="module")
def demos():
    cache = {}

    def get(task):
        if task not in cache:
            cache[task] = generate_demos(task, 20, "high", seed=DEMO_SEEDS[task])[0]
        return cache[task]

    return get


@pytest.fixture(scope="module")
def fitted(demos):
    cache = {}

    def get(method, task):
        if method == "DMP":
            # movement_primitives.dmp imports pytransform3d (not a dependency of movement_primitives itself)
            pytest.importorskip("pytransform3d", reason="movement_primitives.dmp needs pytransform3d")
        if (method, task) not in cache:
            cache[method, task] = METHODS[method]().fit(demos(task))
        return cache[method, task]

    return get


def mean_conditioning(d):
    """The conditioning of a demo scene with start and goal replaced by the demonstrations' mean ones,
    no via-points and no obstacles."""
    mean = d.joints.mean(0)
    c = conditioning(d.scenes[0], seed=mean)
    return dataclasses.replace(c, start_q=mean[0], goal_q=mean[-1], via_q=(), obstacles=())


def test_dense_demos_pass_through_the_waypoints(demos):
    J = demos("avoid").joints[:4]
    Y = dense_demos(J, steps=7 * 29 + 1)  # waypoint i lands on sample 29 i
    assert Y.shape == (4, 204, 6)
    np.testing.assert_allclose(Y[:, ::29], J, atol=1e-12)
    # linear in the waypoints: the dense mean is the dense path of the mean
    np.testing.assert_allclose(Y.mean(0), dense_demos(J.mean(0, keepdims=True), 204)[0], atol=1e-12)


# --------------------------------------------------------------------------- (a) reproduction of the mean
# Tolerances [rad], from what the representations can do (measured on these sets: ProMP <= 0.025 rad,
# DMP <= 0.03 rad): 20 normalised RBFs per joint miss the dense demonstrations by up to ~0.01 rad at the
# ends, and conditioning on the mean's own start and goal (via_std 0.005 rad) corrects that miss, which
# moves the interior by about twice as much; a DMP starts at rest (zero velocity) where the spline does
# not, so it lags the mean by ~0.027 rad at waypoint 1. Against that, the demonstrations themselves
# spread by 0.18-0.32 rad (largest per-joint std), and the straight joint path from start to goal misses
# the mean by far more (checked: at least 4x the tolerance).
TOL = {"ProMP": 0.04, "DMP": 0.04, "AdaptProMP": 0.04}


@pytest.mark.parametrize("task", ["avoid", "chair"])
@pytest.mark.parametrize("method", list(METHODS))
def test_reproduces_the_demonstration_mean(fitted, demos, method, task):
    d = demos(task)
    b = fitted(method, task)
    mean = d.joints.mean(0)
    tau = b.generate_from(mean_conditioning(d))
    err = np.abs(tau - mean).max()
    assert err <= TOL[method], f"{method} on {task}: max error {err:.4f} rad"
    straight = np.linspace(mean[0], mean[-1], 8)
    assert np.abs(straight - mean).max() >= 4 * TOL[method]  # the check can tell a shape from none
    np.testing.assert_array_equal(tau[0], mean[0])


@pytest.mark.parametrize("task", ["avoid", "chair"])
def test_promp_conditioned_on_its_own_ends_stays_near_the_unconditioned_mean(fitted, demos, task):
    d = demos(task)
    b = fitted("ProMP", task)
    unconditioned = resample_waypoints(b.dense_mean())
    assert np.abs(unconditioned - d.joints.mean(0)).max() < 0.015  # the RBF fit of the mean
    conditioned = b.generate_from(mean_conditioning(d))
    assert np.abs(conditioned - unconditioned)[1:].max() < 0.03


def test_adapt_without_obstacles_is_the_promp(fitted, demos):
    c = mean_conditioning(demos("avoid"))
    a = fitted("AdaptProMP", "avoid")
    np.testing.assert_allclose(a.generate_from(c), fitted("ProMP", "avoid").generate_from(c), atol=1e-12)
    assert a.last_info_["adapted"] is False


def test_dmp_of_the_mean_equals_the_mean_of_per_demo_dmps(demos):
    """The library's forcing term is linear in the demonstration, so imitating the mean demonstration
    (what DMPBaseline does) gives the average of the per-demonstration weights."""
    pytest.importorskip("pytransform3d", reason="movement_primitives.dmp needs pytransform3d")
    d = demos("chair")
    b = DMPBaseline().fit(d)
    per = [DMPBaseline().fit(dataclasses.replace(d, joints=np.stack([j, j]))).dmp_.get_weights() for j in d.joints]
    np.testing.assert_allclose(b.dmp_.get_weights(), np.mean(per, axis=0), rtol=1e-8, atol=1e-8)


def test_em_and_regression_learn_nearly_the_same_mean(fitted, demos):
    em = fitted("ProMP", "avoid")
    reg = ProMPBaseline(learning="regression").fit(demos("avoid"))
    assert em.learning == "em"
    assert np.abs(em.dense_mean() - reg.dense_mean()).max() < 0.01


# --------------------------------------------------------------------------- (b) test scenes
@pytest.mark.parametrize("task", ["avoid", "chair", "rectangle"])
@pytest.mark.parametrize("method", list(METHODS))
def test_generate_on_test_scenes(fitted, method, task):
    t = get_task(task)
    b = fitted(method, task)
    for i in range(3):
        scene = t.sample_scene("high", TEST_SEED + i)
        tau = b.generate(scene)
        assert tau.shape == (8, 6) and np.all(np.isfinite(tau))
        np.testing.assert_array_equal(tau[0], scene.start)
        c = conditioning(scene, seed=b.mean_demo_)
        goal_err = np.linalg.norm(fk(tau[-1], c.tcp)[:3, 3] - c.goal_xyz)
        # ProMPs: conditioned on the goal with std 0.005 rad (measured <= 5 mm with 20 demonstrations,
        # <= 0.7 mm with 512); DMP: still converging at t = 1 (measured < 1 mm)
        assert goal_err < 0.0075, f"{method} {task} scene {i}: {goal_err * 1e3:.1f} mm"
        if method == "ProMP" and task != "rectangle":
            ph, xyz = c.via[0]
            y = b.conditioned(c).mean_trajectory(np.array([0.0, ph, 1.0]))[1]
            assert np.linalg.norm(fk(y, c.tcp)[:3, 3] - xyz) < 0.01  # passes its via-point


def test_promp_in_the_paper_protocol_ignores_the_via_points(demos):
    d = demos("chair")
    scene = get_task("chair").sample_scene("high", TEST_SEED)
    b = ProMPBaseline(protocol="paper", learning="regression").fit(d)
    c = conditioning(scene, seed=b.mean_demo_)  # the via protocol's, with the apex
    cp = conditioning(scene, seed=b.mean_demo_, protocol="paper")
    assert len(b.observations(c)) == 3 and len(b.observations(cp)) == 2
    np.testing.assert_allclose(b.generate(scene), b.generate_from(dataclasses.replace(c, via_q=())))
    np.testing.assert_allclose(b.generate(scene), b.generate_from(cp))
    # the same fitted ProMP under the via protocol takes the apex, and moves elsewhere
    assert np.abs(b.with_protocol("via").generate(scene) - b.generate(scene)).max() > 1e-3


# --------------------------------------------------------------------------- (c) misuse
@pytest.mark.parametrize("method", list(METHODS))
def test_unfitted_and_wrong_task_raise(fitted, demos, method):
    fitted_avoid = fitted(method, "avoid")
    scene = get_task("avoid").sample_scene("high", TEST_SEED)
    with pytest.raises(BaselineFailed, match="not fitted"):
        METHODS[method]().generate(scene)
    with pytest.raises(BaselineFailed, match="not fitted"):
        METHODS[method]().generate_from(mean_conditioning(demos("avoid")))
    chair_scene = get_task("chair").sample_scene("high", TEST_SEED)
    with pytest.raises(InvalidInputError, match="scene.task"):
        fitted_avoid.generate(chair_scene)
    with pytest.raises(InvalidInputError, match="cond.task"):
        fitted_avoid.generate_from(mean_conditioning(demos("chair")))
    with pytest.raises(InvalidInputError, match="scene"):
        fitted_avoid.generate("not a scene")


def test_bad_fit_input_and_parameters_raise(demos):
    d = demos("avoid")
    with pytest.raises(InvalidInputError, match="demos"):
        ProMPBaseline().fit(d.joints)  # a bare array says not which task it is
    with pytest.raises(InvalidInputError, match="demos"):
        ProMPBaseline().fit(d.joints[:1])
    with pytest.raises(InvalidInputError, match="demos"):
        ProMPBaseline().fit(dataclasses.replace(d, joints=np.full_like(d.joints, np.nan)))
    with pytest.raises(InvalidInputError, match="n_weights_per_dim"):
        ProMPBaseline(n_weights_per_dim=1)
    with pytest.raises(InvalidInputError, match="via_std"):
        ProMPBaseline(via_std=0.0)
    with pytest.raises(InvalidInputError, match="learning"):
        ProMPBaseline(learning="bayes")
    with pytest.raises(InvalidInputError, match="margin"):
        AdaptProMPBaseline(margin=-0.01)
    with pytest.raises(InvalidInputError, match="cond"):
        ProMPBaseline(learning="regression").fit(d).generate_from("start and goal")


# --------------------------------------------------------------------------- (d) adaptation
def test_box_clearance_is_the_checkers_sphere_bound():
    scene = get_task("chair").sample_scene("high", TEST_SEED + 1)
    ck, bc = CollisionChecker(scene), BoxClearance(scene.obstacles, scene.tool)
    Q = scene.start + 0.3 * np.random.default_rng(0).standard_normal((10, 6))
    lb, mine = ck.lower_bounds(Q), bc(Q)
    n = 0
    for p, (body, box) in enumerate(ck.pair_names[: ck.n_env]):
        if box == "table" or body == "base_link":
            continue
        np.testing.assert_allclose(mine[:, bc.body_names.index(body), bc.box_names.index(box)], lb[:, p], atol=1e-12)
        n += 1
    assert n == mine.shape[1] * mine.shape[2]
    # a lower bound: never above fcl's exact distance
    ex = np.array([ck.distances(q)[: ck.n_env] for q in Q[:3]])
    for p, (body, box) in enumerate(ck.pair_names[: ck.n_env]):
        if box != "table" and body != "base_link":
            assert np.all(mine[:3, bc.body_names.index(body), bc.box_names.index(box)] <= ex[:, p] + 1e-9)


def test_adapt_promp_clears_a_scene_where_promp_collides(fitted):
    """Scene 300002 with these 20 demonstrations: the conditioned ProMP mean drives the gripper into A."""
    t = get_task("avoid")
    scene = t.sample_scene("high", TEST_SEED + 2)
    ck = CollisionChecker(scene)
    promp, adapt = fitted("ProMP", "avoid"), fitted("AdaptProMP", "avoid")
    rp = t.success(promp.generate(scene), scene, ck)
    tau = adapt.generate(scene)
    ra = t.success(tau, scene, ck)
    assert not rp.checks["collision_free"] and rp.figures["clearance_bound"] < 0
    assert ra.checks["collision_free"] and ra.figures["clearance_bound"] > 0
    info = adapt.last_info_
    assert info["adapted"] and info["penalty"] < 0.1 * info["penalty0"]
    # start and goal kept: the adapted and the plain ProMP end at the same configuration
    np.testing.assert_allclose(tau[-1], promp.generate(scene)[-1], atol=1e-4)
    np.testing.assert_array_equal(tau[0], scene.start)


def test_adapt_promp_is_fast_enough(fitted):
    import time

    t = get_task("avoid")
    adapt = fitted("AdaptProMP", "avoid")
    scenes = [t.sample_scene("high", TEST_SEED + i) for i in range(5)]
    times = []
    for s in scenes:
        t0 = time.perf_counter()
        adapt.generate(s)
        times.append(time.perf_counter() - t0)
    assert np.median(times) < 1.0  # ~0.05 s on one core; generous for a loaded CI machine
