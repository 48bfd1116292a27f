"""TOPP-RA in closed form (postproc.topp) against toppra's own solver, and the constraints it meets.

toppra (its Seidel LP wrapper, the interpolation discretisation, one run per piece between stops,
as ``TimeLawConfig(topp_solver="toppra")`` runs it) is the reference: the gridpoint speeds and the
controllable sets agree to rounding, on seeded random paths (with stops, a joint that does not move,
a joint whose velocity is zero on a gridpoint, random caps) and on the tasks' own paths.
"""

import numpy as np
import pytest

from postproc import JointPath, TimeLawConfig, time_law
from postproc import timing as T
from postproc.topp import ToppProblem, _forward_with_retries, topp_speeds
from safety import load_ur5

LIMITS = load_ur5().limits
REL = 1e-9  # agreement with toppra, relative to the largest speed (found: about 1e-12)


def _toppra(path, grid, cap, acc, stop_at):
    """toppra's speeds (N+1,) and controllable sets (N+1, 2), one run per piece."""
    import toppra.algorithm as algo

    edges = [0, *map(int, stop_at), len(grid) - 1]
    sd, K = np.zeros(len(grid)), np.zeros((len(grid), 2))
    acc_c = T._acceleration_constraint(acc)
    for a, b in zip(edges[:-1], edges[1:]):
        inst = algo.TOPPRA([T._speed_cap_constraint(cap[a:b + 1]), acc_c], path.toppra_path((grid[a], grid[b])),
                           gridpoints=grid[a:b + 1], solver_wrapper="seidel", parametrizer="ParametrizeConstAccel")
        _, sd_p, _, K_p = inst.compute_parameterization(0.0, 0.0, return_data=True)
        sd[a:b + 1], K[a:b + 1] = sd_p, K_p
    sd[0] = sd[-1] = 0.0
    return sd, K


def _problem(path, grid, cap, acc):
    """The closed form's problem as the time law builds it (both sides of each stop)."""
    stop_at = np.searchsorted(grid, path.stops) if path.breaks else np.zeros(0, int)
    cap = cap.copy()
    cap[stop_at] = 0.0
    d1, d2 = path(grid, 1), path(grid, 2)
    d1l, d2l = d1.copy(), d2.copy()
    d1l[stop_at], d2l[stop_at] = path(grid[stop_at] - 1e-12, 1), path(grid[stop_at] - 1e-12, 2)
    return ToppProblem(grid, d1, d2, acc, d1l, d2l), cap, stop_at, (d1, d2, d1l, d2l)


def _random_case(rng, kind):
    m = int(rng.integers(3, 13))
    W = np.cumsum(rng.normal(scale=rng.uniform(0.05, 0.6), size=(m, 6)), axis=0)
    knots, breaks = None, ()
    if kind == "still joint":  # q'_j = 0 everywhere: rows without u
        W[:, int(rng.integers(6))] = 0.3
    elif kind == "turning joint":  # q'_0 = 0 on the gridpoint s = 0.5 (a parabola through 3 points)
        m, knots = 3, np.array([0.0, 0.5, 1.0])
        W = W[:3]
        W[:, 0] = [0.0, 1.0, 0.0]
    elif kind == "stops" and m >= 5:
        breaks = tuple(sorted(rng.choice(np.arange(1, m - 1), size=int(rng.integers(1, min(3, m - 2) + 1)),
                                         replace=False).tolist()))
    path = JointPath(W, knots, breaks)
    grid = np.union1d(np.linspace(0.0, 1.0, int(rng.integers(20, 160)) + 1), path.knots)
    acc = rng.uniform(1.0, 20.0, 6)
    vel = rng.uniform(0.5, 4.0, 6)
    cap = np.min(vel / np.maximum(np.abs(path(grid, 1)), 1e-12), axis=1)
    cap *= np.where(rng.random(len(grid)) < 0.3, rng.uniform(0.2, 1.0, len(grid)), 1.0)
    return path, grid, cap, acc


def _check_against_toppra(path, grid, cap, acc):
    P, cap, stop_at, _ = _problem(path, grid, cap, acc)
    sd = P.speeds(cap)
    ref, K = _toppra(path, grid, cap, acc, stop_at)
    scale = ref.max()
    assert scale > 0 and np.all(np.isfinite(sd))
    assert np.abs(sd - ref).max() <= REL * scale
    # the controllable sets: the upper ends agree, the lower ends are 0 (toppra's general case)
    H = np.array(P.controllable(cap))
    assert np.abs(H - K[:, 1]).max() <= REL * K[:, 1].max()
    assert np.abs(K[:, 0]).max() <= 1e-12 * K[:, 1].max()
    return P, sd, cap


@pytest.mark.parametrize("kind", ["plain", "stops", "still joint", "turning joint"])
def test_speeds_are_toppras_on_random_paths(kind):
    rng = np.random.default_rng({"plain": 0, "stops": 1, "still joint": 2, "turning joint": 3}[kind])
    for _ in range(6):
        _check_against_toppra(*_random_case(rng, kind))


def test_speeds_meet_every_constraint():
    """Independent of toppra: sd <= cap, and |q' u + q'' x| <= A at both ends of every interval
    (the interpolation discretisation), x = sd^2, u = (x_{i+1} - x_i) / (2 Delta_i); at rest at the
    ends and at every stop, moving elsewhere. Within 1e-5 of A: toppra's safeguard (kept here)
    puts each x_{i+1} 1e-8 or 0.01 % (the less) below the x_i + 2 Delta_i u_i its u_i reaches, so
    the u of the speeds is slightly below u_i, which can pass a bound on a decelerating stage by up
    to about 1e-6 of A (found; the time law verifies its samples and refines where a limit is
    passed)."""
    rng = np.random.default_rng(7)
    for kind in ("plain", "stops", "still joint") * 3:
        path, grid, cap, acc = _random_case(rng, kind)
        P, cap, stop_at, (d1, d2, d1l, d2l) = _problem(path, grid, cap, acc)
        sd = P.speeds(cap)
        x = sd**2
        u = np.diff(x) / (2 * np.diff(grid))
        assert np.all(sd <= cap * (1 + 1e-12)) and sd[0] == 0 and sd[-1] == 0 and np.all(sd[stop_at] == 0)
        at_i = np.abs(d1[:-1] * u[:, None] + d2[:-1] * x[:-1, None])
        at_next = np.abs(d1l[1:] * u[:, None] + d2l[1:] * x[1:, None])
        assert np.all(at_i <= acc * (1 + 1e-5)) and np.all(at_next <= acc * (1 + 1e-5))
        assert np.all(sd[1:-1][np.isin(np.arange(1, len(grid) - 1), stop_at, invert=True)] > 0)


def test_pruned_forward_pass_is_the_full_one():
    """The forward pass keeps only the rows that can bound u at each stage: the speeds are those
    of the pass over every row (toppra's, with its retries), to rounding (a row left out is at or
    above a kept one at both ends of a stage's range of x, so in between too, but for a rounding
    where two rows nearly coincide)."""
    rng = np.random.default_rng(11)
    for kind in ("plain", "stops", "still joint", "turning joint") * 2:
        path, grid, cap, acc = _random_case(rng, kind)
        P, cap, _, _ = _problem(path, grid, cap, acc)
        full = _forward_with_retries(P.controllable(cap), P._W, P._R, P.two_d)
        sd = np.sqrt(full)
        sd[0] = sd[-1] = 0.0
        assert np.abs(sd - P.speeds(cap)).max() <= 1e-14 * sd.max()


def test_lower_and_higher_caps_on_one_problem():
    """A problem solved again under other caps (the time law's refinements lower them) gives what a
    new problem gives: the rows kept for higher caps serve lower ones, and are chosen anew for
    higher ones."""
    rng = np.random.default_rng(13)
    for kind in ("plain", "stops") * 3:
        path, grid, cap, acc = _random_case(rng, kind)
        P, cap, stop_at, _ = _problem(path, grid, cap, acc)
        P.speeds(cap)
        for factor in (rng.uniform(0.3, 1.0, len(grid)), np.full(len(grid), 1.7)):
            other = cap * factor
            ref = _problem(path, grid, other, acc)[0].speeds(other)
            assert np.abs(P.speeds(other) - ref).max() <= 1e-14 * ref.max()


def test_forward_pass_retries_like_toppra():
    """Controllable sets slightly too large (rounding, in toppra's words): where a stage is
    infeasible at x, the forward pass lowers x to max(x - 1e-8, 0.999 x) and tries again, at most
    10 times, as toppra does; far too large: it gives up (None), never a speed that breaks a
    constraint."""
    rng = np.random.default_rng(5)
    path, grid, cap, acc = _random_case(rng, "plain")
    P, cap, _, (d1, d2, d1l, d2l) = _problem(path, grid, cap, acc)
    H = np.array(P.controllable(cap))
    X = np.minimum(P._X, cap[:-1] ** 2)
    assert np.any(H[:-1] >= X * (1 - 1e-9))  # the maximum velocity curve binds somewhere
    for more, ok in ((np.where(H > 0, 3e-8, 0.0), True), (0.5 * H, False)):
        xs = _forward_with_retries((H + more).tolist(), P._W, P._R, P.two_d)
        if not ok:
            assert xs is None
            continue
        u = np.diff(xs) / (2 * np.diff(grid))
        assert np.all(np.abs(d1[:-1] * u[:, None] + d2[:-1] * xs[:-1, None]) <= acc * (1 + 1e-5))
        assert np.all(np.abs(d1l[1:] * u[:, None] + d2l[1:] * xs[1:, None]) <= acc * (1 + 1e-5))
        assert np.all(xs <= H + more) and np.all(xs[1:-1] > 0)
    # and the module's function is the problem's solution
    assert np.array_equal(topp_speeds(grid, d1, d2, cap, acc, d1l, d2l), P.speeds(cap))


@pytest.fixture(scope="module")
def task_paths():
    """The tasks' own paths (their path laws through demonstrations, realised by IK): the
    rectangle's with three stops, the chair's with one, the avoid task's."""
    from editmp.tasks import get_task
    from postproc.taskpath import realise

    out = []
    for name, seed in (("rectangle", 2), ("avoid", 3), ("chair", 1)):
        task = get_task(name)
        scene = task.sample_scene("high", seed)
        W = task.law_waypoints(scene, task.demonstrate(scene, np.random.default_rng(seed)))
        out.append(realise(task.path_law(scene, W)).path)
    return out


def test_speeds_are_toppras_on_the_tasks_paths(task_paths):
    assert any(len(p.breaks) >= 3 for p in task_paths) and any(len(p.breaks) == 1 for p in task_paths)
    cfg = TimeLawConfig()
    for path in task_paths:
        V, A, J = (x * cfg.limit_fraction for x in (LIMITS.velocity, LIMITS.acceleration, LIMITS.jerk))
        extra = path.knots if len(path.knots) <= 40 else np.concatenate([[0.0, 1.0], path.stops])
        grid = np.union1d(np.linspace(0.0, 1.0, cfg.n_grid + 1), extra)
        cap = np.min(V / np.maximum(np.abs(path(grid, 1)), 1e-12), axis=1)
        q3 = np.abs(path(grid, 3))
        cap = np.minimum(cap, np.min(np.cbrt(cfg.jerk_share * J / np.maximum(q3, 1e-12)), axis=1))
        _check_against_toppra(path, grid, cap, A)
        _check_against_toppra(path, grid, cap * np.linspace(1.0, 0.4, len(grid)), A)


def test_time_law_with_either_solver(task_paths):
    """The whole time law with the closed form and with toppra: both within the limits, durations
    the same to a tick in the median (the speeds differ by rounding only; a refinement decided on
    the other side of a ratio of 1 could change one), samples within 1e-5 rad where as long."""
    dT, same = [], []
    for path in task_paths:
        for controller in ("cb3", "e-series"):
            a = time_law(path, LIMITS, controller)
            b = time_law(path, LIMITS, controller, config=TimeLawConfig(topp_solver="toppra"))
            for tr in (a, b):
                d1, d2, d3 = tr.controller_derivatives()
                assert np.all(np.abs(d1) <= 0.98 * LIMITS.velocity * (1 + 1e-9))
                assert np.all(np.abs(d2) <= 0.98 * LIMITS.acceleration * (1 + 1e-9))
                assert np.all(np.abs(d3) <= 0.98 * LIMITS.jerk * (1 + 1e-9))
            dT.append(abs(a.duration - b.duration) / a.dt)
            if a.n_samples == b.n_samples:
                same.append(np.abs(a.q - b.q).max())
    assert np.median(dT) <= 1.0 + 1e-9
    assert len(same) >= len(dT) // 2 and max(same) < 1e-5
