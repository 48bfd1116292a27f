"""KMP baseline (editmp.baselines.kmp): the maths on hand-checked cases, then the baseline on real demos."""

import itertools

import numpy as np
import pytest

from editmp.baselines import BaselineFailed, conditioning
from editmp.baselines.kmp import GMM, KMPBaseline, demo_tcp_paths, gmm_fit, gmr, insert_points, kmp_kernel, kmp_predict
from editmp.demos import generate_demos
from editmp.tasks import get_task
from safety import InvalidInputError, fk, fk_batch


# ------------------------------------------------------------------ the maths, by hand
def test_kmp_single_point_closed_form():
    # one reference point: (K + lam Sigma)^-1 = 1 / (1 + lam s), so E[xi(t)] = exp(-l (t - t0)^2) mu0 / (1 + lam s)
    t0, mu0, s, l, lam = 0.2, 1.5, 0.5, 10.0, 2.0
    pred = kmp_predict([t0], [mu0], [s], [0.2, 0.5], l, lam)[:, 0]
    np.testing.assert_allclose(pred, [0.75, np.exp(-0.9) * 0.75], rtol=1e-12)


def test_kmp_two_points_closed_form():
    # t = (0, 1), K + lam s I = [[d, e], [e, d]] with d = 1 + lam s, e = exp(-l); its inverse by hand
    a, b, s, l, lam = 1.0, -2.0, 0.3, 2.0, 1.5
    d, e = 1 + lam * s, np.exp(-l)
    alpha = np.array([d * a - e * b, d * b - e * a]) / (d * d - e * e)
    k_half = np.exp(-l / 4)
    pred = kmp_predict([0.0, 1.0], [a, b], [s, s], [0.5, 1.0], l, lam)[:, 0]
    np.testing.assert_allclose(pred, [k_half * alpha.sum(), e * alpha[0] + alpha[1]], rtol=1e-12)


def test_via_point_passes_and_far_away_is_kernel_ridge_regression():
    # reference: sin(2 pi t) at 41 points, identity covariance; a via-point (t = 0.3, 2.0) with variance 1e-10
    t = np.linspace(0, 1, 41)
    y = np.sin(2 * np.pi * t)
    l, lam = 200.0, 1.0
    td, md, Sd = insert_points(t, y, np.ones(41), [0.3], [2.0], [[1e-10]])
    assert len(td) == 41 and td[12] == 0.3 and md[12, 0] == 2.0  # 0.3 is on the grid: replaced, not appended
    tq = np.linspace(0, 1, 201)
    f = kmp_predict(td, md, Sd, tq, l, lam)[:, 0]
    assert abs(f[60] - 2.0) < 1e-3  # through the via-point, 1.0 above the reference there
    # far from it (exp(-200 * 0.45^2) ~ 1e-18), the kernel ridge regression of the reference alone
    krr = np.exp(-l * (tq[:, None] - t[None]) ** 2) @ np.linalg.solve(
        np.exp(-l * (t[:, None] - t[None]) ** 2) + lam * np.eye(41), y)
    far = np.abs(tq - 0.3) >= 0.45
    np.testing.assert_allclose(f[far], krr[far], atol=1e-4)
    assert np.abs(f - krr).max() > 0.5  # ... and not near it


def test_kmp_blocks_rotate_with_the_outputs():
    # K's blocks are k(t, t') I_O: rotating every mean and covariance by R rotates the prediction by R;
    # with diagonal covariances the outputs are independent 1-D problems
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0, 1, 12))
    mu = rng.normal(size=(12, 2))
    A = rng.normal(size=(12, 2, 2))
    S = A @ np.swapaxes(A, 1, 2) * 0.1 + 0.01 * np.eye(2)
    tq = np.linspace(0, 1, 30)
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[c, -s], [s, c]])
    f = kmp_predict(t, mu, S, tq, 20.0, 0.5)
    fr = kmp_predict(t, mu @ R.T, R @ S @ R.T, tq, 20.0, 0.5)
    np.testing.assert_allclose(fr, f @ R.T, atol=1e-10)
    Sd = S * np.eye(2)
    fd = kmp_predict(t, mu, Sd, tq, 20.0, 0.5)
    for j in range(2):
        np.testing.assert_allclose(fd[:, j], kmp_predict(t, mu[:, j], Sd[:, j, j], tq, 20.0, 0.5)[:, 0], atol=1e-10)


def test_insert_points_appends_off_the_grid():
    t, mu, S = np.linspace(0, 1, 11), np.zeros((11, 3)), np.tile(np.eye(3), (11, 1, 1))
    td, md, Sd = insert_points(t, mu, S, [0.0, 0.55], [[1, 2, 3], [4, 5, 6]], 1e-8 * np.eye(3))
    assert len(td) == 12 and td[0] == 0.0 and td[-1] == 0.55
    np.testing.assert_array_equal(md[0], [1, 2, 3])
    np.testing.assert_array_equal(md[-1], [4, 5, 6])
    assert Sd[-1, 0, 0] == 1e-8 and mu[0, 0] == 0  # the input is not changed
    np.testing.assert_allclose(kmp_kernel([0.0], [0.5], 4.0), [[np.exp(-1.0)]])


def test_gmr_of_one_gaussian_is_the_conditional_gaussian():
    # mean (0.5, 2), cov [[0.04, 0.02], [0.02, 0.05]]: at t = 0.7, mu = 2 + 0.02/0.04 * 0.2 = 2.1,
    # Sigma = 0.05 - 0.02^2 / 0.04 = 0.04
    g = GMM(np.array([1.0]), np.array([[0.5, 2.0]]), np.array([[[0.04, 0.02], [0.02, 0.05]]]))
    mu, Sigma = gmr(g, [0.7, 0.5])
    np.testing.assert_allclose(mu[:, 0], [2.1, 2.0], rtol=1e-12)
    np.testing.assert_allclose(Sigma[:, 0, 0], [0.04, 0.04], rtol=1e-12)


def test_gmr_mixes_two_components_by_their_posterior():
    # two components with equal weights and the same input variance: at the input midpoint h = (1/2, 1/2),
    # mu = the mean of the two conditional means, Sigma = conditional variance + the spread of the means
    g = GMM(np.array([0.5, 0.5]), np.array([[0.2, 1.0], [0.8, 3.0]]),
            np.array([[[0.01, 0.0], [0.0, 0.02]], [[0.01, 0.0], [0.0, 0.02]]]))
    mu, Sigma = gmr(g, [0.5])
    np.testing.assert_allclose(mu[0, 0], 2.0, rtol=1e-12)
    np.testing.assert_allclose(Sigma[0, 0, 0], 0.02 + 1.0, rtol=1e-12)


def test_gmm_fit_recovers_two_gaussians_and_em_never_decreases_the_likelihood():
    rng = np.random.default_rng(3)
    X = np.vstack([rng.multivariate_normal([0.2, 1.0], [[0.004, 0.002], [0.002, 0.01]], 600),
                   rng.multivariate_normal([0.8, -1.0], [[0.006, 0.0], [0.0, 0.02]], 1400)])
    g = gmm_fit(X, 2, n_iter=100)
    order = np.argsort(g.means[:, 0])
    np.testing.assert_allclose(g.weights[order], [0.3, 0.7], atol=0.01)
    np.testing.assert_allclose(g.means[order], [[0.2, 1.0], [0.8, -1.0]], atol=0.02)
    np.testing.assert_allclose(g.covs[order[0]], [[0.004, 0.002], [0.002, 0.01]], atol=0.002)
    lls = [gmm_fit(X, 3, n_iter=n, tol=-np.inf).log_likelihood for n in (1, 3, 10, 30)]
    assert all(b >= a - 1e-12 for a, b in itertools.pairwise(lls))


# ------------------------------------------------------------------ the baseline on demonstrations
@pytest.fixture(scope="module")
def avoid_fit():
    demos, _ = generate_demos("avoid", n=20, variance="high", seed=0)
    return demos, KMPBaseline().fit(demos)


@pytest.fixture(scope="module")
def chair_fit():
    demos, _ = generate_demos("chair", n=20, variance="high", seed=0)
    return demos, KMPBaseline().fit(demos)


def test_reproduces_the_demonstrations_mean(avoid_fit):
    demos, kmp = avoid_fit
    t, X = demo_tcp_paths(demos.joints, kmp.tcp_, kmp.n_pred)
    mean = X.mean(0)
    tq, P = kmp.predict([(0.0, mean[0]), (1.0, mean[-1])])
    np.testing.assert_allclose(tq, t)
    err = np.linalg.norm(P - mean, axis=1)
    spread = np.sqrt((np.linalg.norm(X - mean, axis=2) ** 2).mean())  # 53 mm for these 20 demos
    # 15 mm: GMR (12 Gaussians on 20 demos) is a smoothed mean, and the KMP kernel (width 1/sqrt(5) in phase)
    # smooths again; measured 9.6 mm at most, 4.5 mm rms, against the demos' 53 mm spread about their mean
    assert err.max() < 0.015 and err.max() < 0.3 * spread
    assert np.linalg.norm(P[0] - mean[0]) < 1e-6 and np.linalg.norm(P[-1] - mean[-1]) < 1e-6
    # its joints: the path at 8 phases by IK from the demos' (common) start; measured 0.019 rad at most
    # against the demos' spread of up to 0.15 rad per joint
    assert np.ptp(demos.joints[:, 0], axis=0).max() < 1e-9
    q = kmp.lift(demos.joints[0, 0], P, kmp.rotation_)
    np.testing.assert_array_equal(q[0], demos.joints[0, 0])
    assert np.abs(q - demos.joints.mean(0)).max() < 0.04


@pytest.mark.parametrize("task", ["avoid", "chair"])
def test_generate_on_test_scenes(task, avoid_fit, chair_fit):
    _, kmp = avoid_fit if task == "avoid" else chair_fit
    for seed in (300000, 300001, 300002):
        scene = get_task(task).sample_scene("high", seed)
        tau = kmp.generate(scene)
        assert tau.shape == (8, 6) and np.all(np.isfinite(tau))
        np.testing.assert_array_equal(tau[0], scene.start)
        c = conditioning(scene, kmp.mean_demo_)
        F = fk_batch(tau, kmp.tcp_)
        assert np.linalg.norm(F[-1, :3, 3] - c.goal_xyz) < 1e-3
        np.testing.assert_allclose(F[1:, :3, :3], np.broadcast_to(c.rotation, (7, 3, 3)), atol=1e-6)
        tq, P = kmp.predict_tcp(scene)
        for ph, v in c.via:  # the KMP path passes the via-point (variance 1e-8 m^2)
            p = np.array([np.interp(ph, tq, P[:, j]) for j in range(3)])
            assert np.linalg.norm(p - v) < 1e-4
        if task == "chair":  # its apex is waypoint 4 itself
            assert np.linalg.norm(fk(tau[4], kmp.tcp_)[:3, 3] - c.via[0][1]) < 1e-3


# ------------------------------------------------------------------ bad input
def test_bad_input(avoid_fit):
    demos, kmp = avoid_fit
    scene = get_task("avoid").sample_scene("high", 300000)
    with pytest.raises(BaselineFailed, match="not fitted"):
        KMPBaseline().generate(scene)
    with pytest.raises(BaselineFailed, match="not fitted"):
        KMPBaseline().predict([])
    with pytest.raises(InvalidInputError, match="task"):
        kmp.generate(get_task("chair").sample_scene("high", 300000))
    with pytest.raises(InvalidInputError, match="task"):
        KMPBaseline().fit(demos.joints)  # a bare array: no task, so no tool
    with pytest.raises(InvalidInputError, match="demos"):
        KMPBaseline().fit(type(demos)(demos.joints[:1], demos.scenes[:1]))
    with pytest.raises(InvalidInputError, match="scene"):
        kmp.generate("not a scene")
    with pytest.raises(InvalidInputError, match="points"):
        kmp.predict([(1.5, [0, 0, 0])])
    for bad in ({"lam": 0.0}, {"length_scale": -1.0}, {"n_components": 0}, {"dense": "spline"}):
        with pytest.raises(InvalidInputError):
            KMPBaseline(**bad)
    with pytest.raises(InvalidInputError, match="database"):
        kmp_predict([0.0, 1.0], [[1.0], [2.0]], [[[1.0]]], [0.5], 1.0, 1.0)
