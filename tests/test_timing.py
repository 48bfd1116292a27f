"""The time law: jerk-limited, on the path, at rest at both ends, as the controller sees it."""

import numpy as np
import pytest

from postproc import JointPath, TimeLawConfig, TimingError, Trajectory, finite_differences, time_law
from safety import EditMPError, InvalidInputError, load_ur5

LIMITS = load_ur5().limits


@pytest.fixture(scope="module")
def paths(seeded_demos):
    """Paths through real demonstrations (8 collision-free waypoints) of seeded scenes."""
    return [JointPath(tau) for _scene, tau in seeded_demos]


def within(traj: Trajectory, lim, fraction=1.0):
    d1, d2, d3 = finite_differences(traj.q, traj.dt)
    tol = 1 + 1e-9
    return (np.all(np.abs(d1) <= fraction * lim.velocity * tol) and np.all(np.abs(d2) <= fraction * lim.acceleration * tol)
            and np.all(np.abs(d3) <= fraction * lim.jerk * tol))


@pytest.mark.parametrize("controller,dt", [("cb3", 0.008), ("e-series", 0.002)])
def test_real_paths_within_limits_on_path_and_at_rest(paths, controller, dt):
    for path in paths:
        tr = time_law(path, LIMITS, controller)
        n = tr.n_samples
        assert tr.dt == dt and tr.controller == controller
        assert np.allclose(tr.t, np.arange(n) * dt, atol=1e-12, rtol=0)
        # the geometry is the path's: every sample is path(s) exactly, s runs 0 -> 1 monotonically
        assert np.array_equal(tr.q, path(tr.s))
        assert tr.s[0] == 0.0 and tr.s[-1] == 1.0 and np.all(np.diff(tr.s) >= 0)
        assert np.abs(tr.q[0] - path.waypoints[0]).max() < 1e-12
        assert np.abs(tr.q[-1] - path.waypoints[-1]).max() < 1e-12
        # finite differences at the control period (padded with rest): within 98 % of every limit
        assert within(tr, LIMITS, 0.98)
        r = tr.info.ratios
        assert max(r.values()) <= 0.98 + 1e-9 and r["jerk"] > 0.5  # the jerk limit binds somewhere
        # analytic derivatives at the ticks too
        assert np.all(np.abs(tr.qd) <= LIMITS.velocity * 0.98 + 1e-9)
        assert np.all(np.abs(tr.qdd) <= LIMITS.acceleration * 0.98 + 1e-9)
        assert np.all(np.abs(tr.qddd) <= LIMITS.jerk * 0.98 + 1e-9)
        # at rest at both ends
        for k in (0, -1):
            assert np.all(tr.qd[k] == 0) and np.all(np.abs(tr.qdd[k]) < 1e-9)
        # chain rule consistent with the samples: qd matches the central difference
        d = (tr.q[2:] - tr.q[:-2]) / (2 * dt)
        assert np.abs(d - tr.qd[1:-1]).max() < 0.02 * LIMITS.velocity.max()
        # duration: longer than TOPPRA alone (velocity and acceleration only), by the filters at least
        assert tr.duration >= tr.info.toppra_duration + tr.info.filter_width
        for a in (tr.t, tr.s, tr.q, tr.qd, tr.qdd, tr.qddd):
            assert not a.flags.writeable


def test_speed_scales_limits_and_time(paths):
    path = paths[2]
    fast = time_law(path, LIMITS, "cb3")
    slow = time_law(path, LIMITS, "cb3", speed=0.5)
    assert slow.limits.velocity[0] == pytest.approx(LIMITS.velocity[0] * 0.5)
    assert within(slow, LIMITS.scaled(0.5), 0.98)
    # uniformly scaled limits give a time law stretched by 1/speed (up to whole ticks)
    assert slow.duration == pytest.approx(fast.duration / 0.5, rel=0.02)


def test_lower_jerk_limit_is_met_and_slower(paths):
    path = paths[0]
    lim = LIMITS.with_(jerk=np.full(6, 10.0))
    tr = time_law(path, lim, "e-series")
    assert within(tr, lim, 0.98)
    assert tr.duration > time_law(path, LIMITS, "e-series").duration


def test_ruckig_baseline_is_valid_and_slower(paths):
    total = {"fir": 0.0, "ruckig": 0.0}
    for path in paths:
        for method in total:
            tr = time_law(path, LIMITS, "cb3", config=TimeLawConfig(method=method))
            assert within(tr, LIMITS, 0.98)
            assert np.array_equal(tr.q, path(tr.s))
            total[method] += tr.duration
    assert total["fir"] < total["ruckig"]


def test_stationary_path():
    W = np.tile(np.array([0.1, -1.2, 1.5, -0.3, 1.57, 0.0]), (8, 1))
    tr = time_law(JointPath(W), LIMITS)
    assert tr.n_samples == 2 and np.all(tr.q == W[0]) and tr.duration == pytest.approx(0.008)


def test_toppra_failure_is_a_timing_error(paths, monkeypatch):
    import toppra.algorithm as algo

    monkeypatch.setattr(algo.TOPPRA, "compute_parameterization", lambda self, a, b, return_data=False: (None, None, None))
    with pytest.raises(TimingError) as err:
        time_law(paths[0], LIMITS, config=TimeLawConfig(topp_solver="toppra"))
    assert err.value.stage == "toppra" and "parametrize" in err.value.reason
    assert isinstance(err.value, EditMPError)


def test_closed_form_failure_is_a_timing_error(paths, monkeypatch):
    from postproc.topp import ToppProblem

    monkeypatch.setattr(ToppProblem, "speeds", lambda self, cap: np.full(len(cap), np.nan))
    with pytest.raises(TimingError) as err:
        time_law(paths[0], LIMITS)
    assert err.value.stage == "toppra" and "parametrize" in err.value.reason


def test_bad_input(paths):
    path = paths[0]
    with pytest.raises(InvalidInputError, match="controller"):
        time_law(path, LIMITS, "cb2")
    for speed in (0, 1.5, float("nan"), "fast", True):
        with pytest.raises(InvalidInputError, match="speed"):
            time_law(path, LIMITS, speed=speed)
    with pytest.raises(InvalidInputError, match="path"):
        time_law(path.waypoints, LIMITS)
    with pytest.raises(InvalidInputError, match="limits"):
        time_law(path, {"velocity": 1})
    with pytest.raises(InvalidInputError, match="config.method"):
        TimeLawConfig(method="magic")
    with pytest.raises(InvalidInputError, match="config.limit_fraction"):
        TimeLawConfig(limit_fraction=1.2)
    with pytest.raises(InvalidInputError, match="config.n_grid"):
        TimeLawConfig(n_grid=3)
    with pytest.raises(InvalidInputError, match="config.topp_solver"):
        TimeLawConfig(topp_solver="cvxpy")


def test_repr_and_figures(paths):
    tr = time_law(paths[1], LIMITS, "cb3")
    text = repr(tr)
    assert "cb3" in text and "duration" in text and "ratios" in text
    info = tr.info
    assert info.method == "fir" and info.n_gridpoints > 100 and info.slowdown >= 1.0
    assert set(info.timings_ms) == {"toppra", "filter", "verify", "total"}


@pytest.mark.parametrize("shape,pad", [((40, 6), 3), ((1, 6), 3), ((7, 6), 0), ((5, 6), 1), ((12,), 2), ((0, 6), 3)])
def test_finite_differences_are_np_diff_of_the_padded_samples(shape, pad):
    # bit for bit the np.diff of q padded with pad copies of its first and last sample
    q = np.random.default_rng(sum(shape) + pad).normal(size=shape)
    Q = np.concatenate([np.repeat(q[:1], pad, 0), q, np.repeat(q[-1:], pad, 0)])
    dt = 0.008
    for got, order, scale in zip(finite_differences(q, dt, pad), (1, 2, 3), (dt, dt**2, dt**3)):
        want = np.diff(Q, order, axis=0) / scale
        assert got.shape == want.shape and np.array_equal(got, want)
