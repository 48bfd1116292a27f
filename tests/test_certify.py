"""The certificate: good trajectories pass, broken ones fail with the right figure, and what it
certifies holds under an independent, 10x denser re-check."""

import itertools

import numpy as np
import pytest

from postproc import JointPath, time_law
from safety import Box, Certificate, CollisionChecker, InvalidInputError, certify, fk, get_tool, load_ur5, thin_samples

LIMITS = load_ur5().limits
MARGIN = 0.001  # demonstrations start and end a few mm above the table


@pytest.fixture(scope="module")
def batch(seeded_demos):
    """(scene, waypoints, path, cb3 trajectory, checker) for seeded real scenes and demonstrations."""
    out = []
    for scene, tau in seeded_demos:
        path = JointPath(tau)
        out.append((scene, tau, path, time_law(path, LIMITS, "cb3"), CollisionChecker(scene)))
    return out


def cert_of(item, traj=None, **kw):
    _scene, tau, path, tr, checker = item
    tr = tr if traj is None else traj
    args = {"margin": MARGIN, "start": tau[0], "goal": tau[-1], "path": path, "s": tr.s}
    args.update(kw)
    return certify(tr.t, tr.q, LIMITS, checker, **args)


@pytest.mark.parametrize("controller", ["cb3", "e-series"])
def test_good_trajectories_certify(batch, controller):
    n_ok = 0
    for item in batch:
        tr = item[3] if controller == "cb3" else time_law(item[2], LIMITS, controller)
        item = (*item[:3], tr, item[4])
        c = cert_of(item)
        assert isinstance(c, Certificate)
        assert c.velocity_ratio <= 0.98 + 1e-9 and c.acceleration_ratio <= 0.98 + 1e-9 and c.jerk_ratio <= 0.98 + 1e-9
        assert c.position_excess == 0 and c.path_error == 0
        assert c.start_error < 1e-12 and c.goal_error < 1e-12
        assert c.n_samples == item[3].n_samples and c.dt == item[3].dt
        if c.ok:
            n_ok += 1
            assert c.reasons == () and c.min_clearance >= MARGIN
        else:  # only clearance can fail here: the spline between demonstration waypoints
            assert all(r.startswith("clearance not certified") for r in c.reasons)
            assert c.min_clearance < MARGIN
    assert n_ok >= 4


def dense(q, k=10):
    """Linear interpolation with k - 1 points between consecutive samples: ((n-1) k + 1, 6)."""
    u = np.arange(k)[:, None] / k
    D = (q[:-1, None, :] + u[None] * (q[1:] - q[:-1])[:, None, :]).reshape(-1, 6)
    return np.concatenate([D, q[-1:]])


def test_certified_trajectories_pass_a_denser_independent_recheck(batch):
    checked = 0
    for item in batch:
        _scene, tau, path, tr, checker = item
        if not cert_of(item).ok:
            continue
        checked += 1
        D = dense(tr.q)
        # clearance: exact (fcl) minimum over all pairs at every dense configuration; with the cap,
        # a clearance above the margin is reported as the margin, one below it exactly
        exact = np.array([checker.min_clearance(x, cap=MARGIN).distance for x in D])
        assert exact.min() >= MARGIN
        # limits, recomputed independently of safety.certify and postproc.timing
        assert np.all(LIMITS.within(D))
        pad = np.concatenate([[tr.q[0]] * 3, tr.q, [tr.q[-1]] * 3])
        v = (pad[1:] - pad[:-1]) / tr.dt
        a = (v[1:] - v[:-1]) / tr.dt
        j = (a[1:] - a[:-1]) / tr.dt
        for x, lim in ((v, LIMITS.velocity), (a, LIMITS.acceleration), (j, LIMITS.jerk)):
            assert np.all(np.abs(x) <= lim * (1 + 1e-9))
        # the samples lie on q(s), and the path passes the demonstration's waypoints
        assert np.array_equal(path(tr.s), tr.q)
        assert np.abs(path(path.knots) - tau).max() < 1e-12
    assert checked >= 4


def test_one_moved_sample_fails_with_its_figure(batch):
    _scene, _tau, path, tr, checker = batch[4]
    q = tr.q.copy()
    k = len(q) // 2
    q[k, 2] += 0.002  # 2 mrad on the elbow
    c = certify(tr.t, q, LIMITS, checker, margin=MARGIN, path=path, s=tr.s)
    assert not c.ok
    # jerk sees it first: a third difference of 2 mrad / dt^3, at that sample, on joint 2
    assert c.jerk_ratio == pytest.approx(np.max(np.abs(np.diff(np.r_[[q[0]] * 3, q, [q[-1]] * 3], 3, axis=0)[:, 2]))
                                         / tr.dt**3 / LIMITS.jerk[2], rel=1e-9)
    assert c.jerk_ratio > 10 and c.jerk_where[1] == 2 and abs(c.jerk_where[0] - tr.t[k]) <= 2 * tr.dt
    assert c.path_error == pytest.approx(0.002, rel=1e-9)
    assert any("jerk" in r for r in c.reasons) and any("leave the path" in r for r in c.reasons)


def test_lowered_limit_fails_with_the_ratio(batch):
    _scene, _tau, _path, tr, checker = batch[0]
    c0 = cert_of(batch[0])
    v = np.max(np.abs(np.diff(tr.q, axis=0)), axis=0) / tr.dt  # the largest speed per joint
    j = int(np.argmax(v / LIMITS.velocity))
    lim = LIMITS.with_(velocity=np.where(np.arange(6) == j, v[j] / 1.5, LIMITS.velocity))
    c = certify(tr.t, tr.q, lim, checker, margin=MARGIN)
    assert not c.ok and c.velocity_ratio == pytest.approx(1.5, rel=1e-9) and c.velocity_where[1] == j
    assert any(r.startswith("velocity 1.500") for r in c.reasons)
    assert c.acceleration_ratio == pytest.approx(c0.acceleration_ratio)
    lim = LIMITS.with_(upper=np.where(np.arange(6) == 0, tr.q[:, 0].max() - 0.01, LIMITS.upper))
    c = certify(tr.t, tr.q, lim, checker, margin=MARGIN)
    assert not c.ok and c.position_excess == pytest.approx(0.01) and c.position_where[1] == 0


def test_obstacle_on_the_path_fails_there(batch):
    scene, _tau, _path, tr, _checker = batch[4]
    k = len(tr.q) // 2
    tcp = fk(tr.q[k], get_tool(scene.tool).tcp)[:3, 3]
    blocked = CollisionChecker(scene, boxes=list(scene.obstacles) + [Box("intruder", tcp, [0.05, 0.05, 0.05])])
    c = certify(tr.t, tr.q, LIMITS, blocked, margin=MARGIN)
    assert not c.ok and c.min_clearance < 0
    assert "intruder" in c.clearance_where[1]
    assert abs(c.clearance_where[0] - tr.t[k]) < 0.5
    assert any(r.startswith("clearance not certified") and "intruder" in r for r in c.reasons)


def test_start_goal_and_rest(batch):
    _scene, tau, _path, tr, checker = batch[0]
    goal = tau[-1] + np.r_[0.0, 0.0, 1e-3, 0, 0, 0]
    c = certify(tr.t, tr.q, LIMITS, checker, margin=MARGIN, start=tau[0], goal=goal)
    assert not c.ok and c.goal_error == pytest.approx(1e-3) and c.start_error < 1e-12
    assert any("from the goal" in r for r in c.reasons)
    half = len(tr.q) // 2  # stopped in full motion
    c = certify(tr.t[:half], tr.q[:half], LIMITS, checker, margin=MARGIN)
    assert not c.ok and any("does not end at rest" in r for r in c.reasons) and c.end_speed > 0.1
    c = certify(tr.t[half:] - tr.t[half], tr.q[half:], LIMITS, checker, margin=MARGIN)
    assert not c.ok and any("does not start at rest" in r for r in c.reasons)
    t = tr.t.copy()
    t[5:] += 0.001
    c = certify(t, tr.q, LIMITS, checker, margin=MARGIN, dt=tr.dt)
    assert any("not one control period apart" in r for r in c.reasons)


def test_thinning_is_sound_and_matches_the_full_check(batch):
    for item in batch[:3]:
        _scene, _tau, _path, tr, checker = item
        anchors, delta = thin_samples(tr.q, checker.pair_radii, 5e-4)
        assert anchors[0] == 0 and anchors[-1] == len(tr.q) - 1 and np.all(np.diff(anchors) > 0)
        assert 0 <= delta <= 5e-4
        # every sample is within the reported deviation of its anchors' chord
        R = checker.pair_radii
        for a, b in itertools.pairwise(anchors):
            lam = (np.arange(a, b + 1) - a)[:, None] / (b - a)
            eps = np.abs(tr.q[a:b + 1] - (tr.q[a] + lam * (tr.q[b] - tr.q[a]))).max(axis=0)
            assert (R @ eps).max() <= delta + 1e-15
        full = cert_of(item, thin_tol=0.0)
        thin = cert_of(item)
        assert full.ok == thin.ok
        if thin.ok:
            assert thin.min_clearance >= MARGIN and thin.n_clearance_configs <= full.n_clearance_configs * 1.5


def test_summary_and_repr(batch):
    c = cert_of(batch[4])
    assert "OK" in c.summary() and "clearance" in c.summary() and repr(c).startswith("Certificate(ok=True")
    f = c.figures()
    assert f["ok"] is True and f["n_samples"] == c.n_samples
    bad = cert_of(batch[4], goal=batch[4][1][-1] + 0.01)
    assert "FAILED" in bad.summary() and "goal" in bad.summary() and "reasons" in repr(bad)


def test_bad_input(batch):
    scene, _tau, _path, tr, checker = batch[0]
    with pytest.raises(InvalidInputError, match="^q"):
        certify(tr.t, tr.q[:, :5], LIMITS, checker)
    q = tr.q.copy()
    q[3, 1] = np.nan
    with pytest.raises(InvalidInputError, match="NaN"):
        certify(tr.t, q, LIMITS, checker)
    with pytest.raises(InvalidInputError, match="^t"):
        certify(tr.t[:-1], tr.q, LIMITS, checker)
    with pytest.raises(InvalidInputError, match="margin"):
        certify(tr.t, tr.q, LIMITS, checker, margin=-0.01)
    with pytest.raises(InvalidInputError, match="limits"):
        certify(tr.t, tr.q, None, checker)
    with pytest.raises(InvalidInputError, match="checker"):
        certify(tr.t, tr.q, LIMITS, scene)
    with pytest.raises(InvalidInputError, match="dt"):
        certify(tr.t, tr.q, LIMITS, checker, dt=0)
    with pytest.raises(InvalidInputError, match="path"):
        certify(tr.t, tr.q, LIMITS, checker, s=tr.s)
    with pytest.raises(InvalidInputError, match="goal"):
        certify(tr.t, tr.q, LIMITS, checker, goal=[0, 1, 2])


def test_thinning_contract_on_seeded_noisy_samples(rng):
    """Anchors first and last, sorted; every sample within the reported delta of its anchors' chord;
    delta within the tolerance (smooth and noisy motions, every stride limit)."""
    R = rng.uniform(0.0, 1.0, (30, 6))
    for _ in range(60):
        n = int(rng.integers(3, 600))
        t = np.linspace(0, 1, n)[:, None]
        q = np.sin(t * rng.uniform(0.5, 8, 6) + rng.uniform(0, 6, 6)) * rng.uniform(0.1, 2, 6)
        q += rng.normal(scale=10 ** rng.uniform(-7, -3), size=q.shape)
        tol = 10 ** rng.uniform(-5, -2.5)
        anchors, delta = thin_samples(q, R, tol, max_stride=int(rng.choice([2, 8, 256])))
        assert anchors[0] == 0 and anchors[-1] == n - 1 and np.all(np.diff(anchors) > 0)
        assert 0 <= delta <= tol
        for a, b in itertools.pairwise(anchors):
            lam = (np.arange(a, b + 1) - a)[:, None] / (b - a)
            eps = np.abs(q[a:b + 1] - (q[a] + lam * (q[b] - q[a]))).max(axis=0)
            assert (R @ eps).max() <= delta + 1e-15


def _thin_reference(q, pair_radii, tol, max_stride=256):
    """thin_samples as one numpy step per level (the form before its descent was plain Python)."""
    n = len(q)
    if n <= 2:
        return np.arange(n), 0.0
    h = 1
    while h < min(max_stride, n - 1):
        h *= 2
    top = h
    hs = [top >> i for i in range(top.bit_length() - 1)]
    A = [np.arange(0, n - 1, hh) for hh in hs]
    a = np.concatenate(A)
    b = np.minimum(a + np.repeat(hs, [len(x) for x in A]), n - 1)
    cnt = b - a + 1
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    w = np.repeat(np.arange(len(a)), cnt)
    k = a[w] + (np.arange(len(w)) - start[w])
    lam = (k - a[w]) / np.maximum(b - a, 1)[w]
    eps = np.maximum.reduceat(np.abs(q[k] - (q[a][w] + lam[:, None] * (q[b] - q[a])[w])), start, axis=0)
    levels, i0 = {}, 0
    for hh, x in zip(hs, A):
        levels[hh] = (eps[i0:i0 + len(x)] @ pair_radii.T).max(axis=1)
        i0 += len(x)
    marks = np.zeros(n, bool)
    marks[[0, n - 1]] = True
    delta, idx, h = 0.0, np.arange(len(levels[top])), top
    while h >= 2 and len(idx):
        idx = idx[idx * h < n - 1]
        infl = levels[h][idx]
        keep = infl <= tol
        a = idx[keep] * h
        marks[a] = True
        marks[np.minimum(a + h, n - 1)] = True
        if keep.any():
            delta = max(delta, float(infl[keep].max()))
        split = idx[~keep]
        if h == 2:
            for j in range(3):
                marks[np.minimum(split * 2 + j, n - 1)] = True
        idx = np.concatenate([2 * split, 2 * split + 1])
        h //= 2
    return np.flatnonzero(marks), delta


def test_thinning_is_the_vectorised_descent_bit_for_bit(rng):
    """Seeded smooth, noisy and random-walk samples, every stride limit: the same anchors and the same
    inflation (to the bit) as the level-by-level numpy form."""
    for _ in range(80):
        n = int(rng.integers(3, 700))
        if rng.random() < 0.5:
            t = np.linspace(0, 1, n)[:, None]
            q = np.sin(t * rng.uniform(0.5, 8, 6) + rng.uniform(0, 6, 6)) * rng.uniform(0.1, 2, 6)
            q += rng.normal(scale=10 ** rng.uniform(-7, -3), size=q.shape)
        else:
            q = np.cumsum(rng.normal(scale=10 ** rng.uniform(-4, -1), size=(n, 6)), axis=0)
        R = rng.uniform(0.0, 1.0, (int(rng.integers(1, 60)), 6))
        tol = 10 ** rng.uniform(-5, -2)
        stride = int(rng.choice([2, 4, 8, 64, 256, 1024]))
        anchors, delta = thin_samples(q, R, tol, max_stride=stride)
        ref_anchors, ref_delta = _thin_reference(q, R, tol, max_stride=stride)
        assert np.array_equal(anchors, ref_anchors)
        assert delta == ref_delta and isinstance(delta, float)
