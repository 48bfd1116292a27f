"""The clearance NLP: conservative clearance, covers that contain the bodies, nudges that clear and
keep the goal, honest failures, typed errors on bad input. Seeded; no timing assertions."""

from dataclasses import replace

import numpy as np
import pytest

from editmp.tasks import get_task
from postproc.nlp import (
    NudgeResult,
    NudgeSpec,
    OrientationHold,
    Plane,
    body_models,
    build_clearance_nlp,
    certify_path,
    model_lower_bounds,
    nudge,
    slot_function,
)
from postproc.path import JointPath
from safety import Box, CollisionChecker, InvalidInputError, Scene, fk, get_tool, ik, pose, robot_geometry

TOOLS = ("pen", "gripper_cube", "screwdriver")
DENSE = np.linspace(0.0, 1.0, 801)


def _fib(n):
    i = np.arange(n) + 0.5
    phi, th = np.arccos(1 - 2 * i / n), np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], 1)


@pytest.fixture(scope="module")
def demos():
    """Two seeded high-variance scenes and demonstrations per task."""
    out = {}
    for name in ("rectangle", "avoid", "chair"):
        task = get_task(name)
        out[name] = []
        for seed in (0, 1):
            sc = task.sample_scene("high", seed)
            ch = CollisionChecker(sc)
            out[name].append((sc, task.demonstrate(sc, np.random.default_rng(seed), ch), ch))
    return out


def _transit(task, sc, tau):
    """What the task's joint NLP nudges: chair's transit (law waypoints 0..6), the others' waypoints."""
    if task.name == "chair":
        return task.law_waypoints(sc, tau)[:task.transit_length()]
    return tau


def _goal_error(res, spec, scene):
    return float(np.linalg.norm(fk(res.waypoints[spec.goal_index], get_tool(scene.tool).tcp)[:3, 3] - spec.goal))


# ----------------------------------------------------------------------------- covers and bounds

@pytest.mark.parametrize("tool", TOOLS)
def test_covers_contain_the_hulls(tool):
    """conv(verts) + ball(eps) contains every hull point (support functions in 4000 directions, and
    point by point); a tool cylinder is inside its rim polygon's hull grown by hull_eps."""
    from scipy.optimize import nnls

    U = _fib(4000)
    shapes = {sh.name: sh for sh in get_tool(tool).shapes}
    for b in body_models(tool):
        h_hull = (b.hull @ U.T).max(0)
        assert np.all((b.verts @ U.T).max(0) + b.eps - b.hull_eps >= h_hull - 1e-9), b.name
        assert np.all((b.rverts @ U.T).max(0) + b.reps - b.hull_eps >= h_hull - 1e-9), b.name
        for v in b.hull[:: max(1, len(b.hull) // 40)]:  # distance from conv(verts), by a feasible combination
            lam, _ = nnls(np.vstack([b.verts.T, 10 * np.ones(len(b.verts))]), np.r_[v, 10.0])
            assert np.linalg.norm(v - b.verts.T @ (lam / lam.sum())) <= b.eps + 1e-9, b.name
        if b.name in shapes and shapes[b.name].kind == "cylinder":
            r, length = shapes[b.name].dims
            P = np.array(robot_geometry(tool).bodies[[g.name for g in robot_geometry(tool).bodies].index(b.name)]
                         .placement)
            axis, centre = P[:3, 2], P[:3, 3]
            ua = U @ axis
            h_cyl = U @ centre + r * np.sqrt(np.clip(1 - ua**2, 0, None)) + length / 2 * np.abs(ua)
            assert np.all(h_hull + b.hull_eps >= h_cyl - 1e-9), b.name


@pytest.mark.parametrize("task_name", ["avoid", "chair"])
def test_bounds_never_exceed_fcl(task_name):
    """The certification's cheap bounds are never larger than python-fcl's distance, on random
    configurations and on configurations of a demonstration's path."""
    task = get_task(task_name)
    sc = task.sample_scene("high", 3)
    ch = CollisionChecker(sc)
    tau = task.demonstrate(sc, np.random.default_rng(3), ch)
    rng = np.random.default_rng(7)
    lim = ch.robot.limits
    Q = np.concatenate([JointPath(tau)(np.linspace(0, 1, 25)),
                        rng.uniform(lim.lower, lim.upper, (25, 6)) * np.r_[0.5, 0.5, 0.9, 0.5, 0.5, 0.5]])
    lb = model_lower_bounds(Q, sc)
    for i, q in enumerate(Q):
        d = ch.distances(q)
        for p, (kind, a, b) in enumerate(ch.pairs):
            if kind == 0:
                assert lb[i, a, b] <= d[p] + 1e-9, (i, ch.pair_names[p], lb[i, a, b], d[p])


@pytest.mark.parametrize("task_name,pairs", [("avoid", [("gripper", "B"), ("cube", "A"), ("cube", "table")]),
                                             ("chair", [("forearm_link", "leg2"), ("screwdriver", "plate"),
                                                        ("wrist_1_link", "leg1")])])
def test_casadi_clearance_agrees_and_is_conservative(task_name, pairs):
    """The NLP's CasADi clearance of a pair, set up at a configuration, matches python-fcl there
    (to the log-sum-exp smoothing, < 1 mm) and is never larger at configurations around it."""
    task = get_task(task_name)
    sc = task.sample_scene("high", 2)
    ch = CollisionChecker(sc)
    tau = task.demonstrate(sc, np.random.default_rng(2), ch)
    rng = np.random.default_rng(11)
    path = JointPath(tau)
    for body, box in pairs:
        for s in (0.3, 0.6, 0.95):
            q0 = path(s)
            f = slot_function(sc, body, box, q0)
            d0 = ch.distance(q0, (body, box))
            assert d0 - 1e-3 <= float(f(q0)) <= d0 + 1e-9
            for scale in (0.01, 0.05, 0.3):
                for q in q0 + rng.normal(0, scale, (8, 6)):
                    assert float(f(q)) <= ch.distance(q, (body, box)) + 1e-9


def test_certify_path_implies_dense_check(demos):
    """A certified spline passes python-fcl's certified check of its densely sampled polyline."""
    for name in ("avoid", "chair"):
        for sc, tau, ch in demos[name]:
            spec = get_task(name).nudge_spec(sc)
            ok, min_cl, reason = certify_path(JointPath(tau), sc, spec.margin)
            dense = ch.check_path(JointPath(tau)(DENSE), spec.margin - 1e-4)
            if ok:
                assert dense.ok, (name, reason)
                assert min_cl >= spec.margin
            else:
                assert reason


# ----------------------------------------------------------------------------- nudging

def _push_into_b(scene, tau):
    """A demonstration of ``avoid`` whose band-crossing segment is moved (both ends, same orientation)
    so far towards B that the spline between them passes 5 mm inside B. Returns the waypoints and s there."""
    task = get_task("avoid")
    lay = task.layout(scene)
    tcp = get_tool(scene.tool).tcp
    W = np.array(tau)
    knots = JointPath(W).knots
    y = [fk(q, tcp)[1, 3] for q in W]
    i = next(i for i in range(1, 7) if y[i] < lay.band[1] and y[i + 1] > lay.band[0])
    s_mid = (knots[i] + knots[i + 1]) / 2
    dx = fk(JointPath(W)(s_mid), tcp)[0, 3] - (lay.xb + 0.030 - 0.005)
    for j in (i, i + 1):
        T = fk(W[j], tcp)
        W[j] = ik(pose(T[:3, :3], T[:3, 3] - [dx, 0.0, 0.0]), W[j], tcp=tcp)
    return W, s_mid


@pytest.mark.parametrize("seed", [0, 1])
def test_a_waypoint_inside_an_obstacle_comes_out_clear(demos, seed):
    sc, tau, ch = demos["avoid"][seed]
    W, s_mid = _push_into_b(sc, tau)
    assert ch.min_clearance(JointPath(W)(s_mid)).distance < 0  # the raw spline clips B between waypoints
    spec = get_task("avoid").nudge_spec(sc)
    res = nudge(build_clearance_nlp(len(sc.obstacles), sc.tool, spec), W, sc, spec)
    assert res.status == "solved", res.reason
    assert res.certified and res.clearance_before < 0 <= spec.margin <= res.clearance_after
    assert np.array_equal(res.path.knots, JointPath(W).knots)  # the raw knots: what is cleared is what is timed
    assert np.array_equal(res.waypoints[0], W[0])
    assert ch.check_path(res.path(DENSE), spec.margin - 1e-4).ok
    assert _goal_error(res, spec, sc) <= spec.goal_tolerance + 1e-6
    tcp_z = [fk(q, get_tool(sc.tool).tcp)[2, 3] for q in res.waypoints]
    assert np.all(np.abs(np.array(tcp_z) - spec.plane.offset) <= spec.plane.tolerance + 1e-6)
    assert res.moved_joint > 0 and res.moved_tcp > 0.005 and res.iterations > 0 and res.rounds >= 1
    # warm start from the result (an initial guess for IPOPT)
    again = nudge(None, W, sc, spec, warm_start=res)
    assert again.status == "solved" and again.certified


@pytest.mark.parametrize("solver", ["sqp", "ipopt"])
def test_sqp_and_ipopt_alone_both_clear_a_pushed_waypoint(demos, solver, monkeypatch):
    """The SQP solves the pushed avoid movement in a few iterations and keeps SQP_INSET inside the
    plane band; IPOPT alone (``SOLVER = "ipopt"``, also the fallback) solves it too."""
    import postproc.nlp as nlp_mod

    monkeypatch.setattr(nlp_mod, "SOLVER", solver)
    sc, tau, ch = demos["avoid"][0]
    W, _ = _push_into_b(sc, tau)
    spec = get_task("avoid").nudge_spec(sc)
    res = nudge(build_clearance_nlp(len(sc.obstacles), sc.tool, spec), W, sc, spec)
    assert res.status == "solved" and res.certified, res.reason
    assert ch.check_path(res.path(DENSE), spec.margin - 1e-4).ok
    assert _goal_error(res, spec, sc) <= spec.goal_tolerance + 1e-6
    tcp_z = np.array([fk(q, get_tool(sc.tool).tcp)[2, 3] for q in res.waypoints[1:]])
    scale = max(spec.plane.tolerance, spec.plane.below)
    inset = nlp_mod.SQP_INSET * scale if solver == "sqp" and res.return_status == "Solve_Succeeded" else 0.0
    assert np.all(np.abs(tcp_z - spec.plane.offset) <= spec.plane.tolerance - inset + 1e-6)


class _Reporting:
    """A solver that runs the real one and reports ``success`` as told (for the SQP's fallback)."""

    def __init__(self, real, success, x=None):
        self.real, self.success, self.x, self.calls = real, success, x, 0

    def __call__(self, **kw):
        self.calls += 1
        sol = self.real(**kw)
        return sol if self.x is None else {**sol, "x": self.x(kw)}

    def stats(self):
        return {**self.real.stats(), "success": self.success, "return_status": "Maximum_Iterations_Exceeded"}


def _pushed_avoid_with_counted_ipopt(demos):
    """The pushed avoid movement, its spec and NLP, and an IPOPT that counts its calls:
    (scene, W, checker, spec, nlp, ipopt_calls, counted_ipopt)."""
    sc, tau, ch = demos["avoid"][0]
    W, _ = _push_into_b(sc, tau)
    spec = get_task("avoid").nudge_spec(sc)
    nlp = build_clearance_nlp(len(sc.obstacles), sc.tool, spec)
    ipopt_calls = []

    def counted_ipopt():
        ipopt_calls.append(1)
        return nlp.ipopt()

    return sc, W, ch, spec, nlp, ipopt_calls, counted_ipopt


def test_an_sqp_out_of_iterations_on_a_clear_path_needs_no_ipopt(demos, monkeypatch):
    """The SQP's last iterate decides where it is certified and meets the spec (IPOPT is not asked);
    where it is not (here: the start of the round, the pushed waypoints), IPOPT solves the round.
    (The stall stop and the nearest iterate are off: the real SQP inside would give a certified
    iterate of its own; see the next test.)"""
    import postproc.nlp as nlp_mod

    monkeypatch.setattr(nlp_mod, "STALL_MIN", 10**9)
    monkeypatch.setattr(nlp_mod, "SQP_NEAREST", False)
    sc, W, ch, spec, nlp, ipopt_calls, no_ipopt = _pushed_avoid_with_counted_ipopt(demos)
    sqp = _Reporting(nlp.sqp, success=False)
    res = nudge(replace(nlp, sqp=sqp, ipopt=no_ipopt), W, sc, spec)
    assert res.status == "solved" and res.certified and res.return_status == "Maximum_Iterations_Exceeded"
    assert not ipopt_calls and sqp.calls == res.rounds
    assert ch.check_path(res.path(DENSE), spec.margin - 1e-4).ok
    assert _goal_error(res, spec, sc) <= spec.goal_tolerance + 1e-6
    # an iterate that is not clear (the SQP "stops" where it started): IPOPT solves the round
    stuck = _Reporting(nlp.sqp, success=False, x=lambda kw: np.asarray(kw["x0"], float))
    res2 = nudge(replace(nlp, sqp=stuck, ipopt=no_ipopt), W, sc, spec)
    assert ipopt_calls and res2.status == "solved" and res2.certified
    assert ch.check_path(res2.path(DENSE), spec.margin - 1e-4).ok


class _Cycling:
    """A solver that hands the nudge's iteration hook a two-point cycle (a, b, a, b, ...) from the
    start x0 and ends on its last point, as a solver stopped by the hook does."""

    def __init__(self, a, b, n=12):
        self.a, self.b, self.n, self.calls, self.stopped_at = a, b, n, 0, None

    def __call__(self, **kw):
        import postproc.nlp as nlp_mod

        self.calls += 1
        xs = [np.asarray(kw["x0"], float)] + [self.a if i % 2 else self.b for i in range(1, self.n)]
        fs = [0.0] + [1.0 if i % 2 else 1.001 for i in range(1, self.n)]
        for k, (x, f) in enumerate(zip(xs, fs)):
            if nlp_mod._HOOK.fn(x, f, np.zeros(len(kw["lbg"]))):
                self.stopped_at = k
                break
        return {"x": x}

    def stats(self):
        return {"success": False, "return_status": "User_Requested_Stop", "iter_count": self.stopped_at or self.n}


def test_a_cycling_solve_stops_on_its_certified_point(demos):
    """A solve whose objective stalls (a two-point cycle) is stopped by the hook after STALL_MIN
    iterations: where either cycle point is certified and meets the spec it ends the round (IPOPT is
    not asked), else the next round starts there (in the last round: IPOPT solves it)."""
    import postproc.nlp as nlp_mod

    sc, tau, ch = demos["avoid"][0]
    W, _ = _push_into_b(sc, tau)
    spec = get_task("avoid").nudge_spec(sc)
    nlp = build_clearance_nlp(len(sc.obstacles), sc.tool, spec)
    good = nudge(nlp, W, sc, spec)
    assert good.status == "solved"
    clear, stuck = np.asarray(good.waypoints)[1:].reshape(-1), W[1:].reshape(-1)
    ipopt_calls = []

    def no_ipopt():
        ipopt_calls.append(1)
        return nlp.ipopt()

    for a, b in ((clear, stuck), (stuck, clear)):  # the certified point last or the one before
        cyc = _Cycling(a, b)
        res = nudge(replace(nlp, sqp=cyc, ipopt=no_ipopt), W, sc, spec)
        assert cyc.stopped_at == nlp_mod.STALL_MIN and cyc.calls == 1 and not ipopt_calls
        assert res.status == "solved" and res.certified and np.allclose(res.waypoints, good.waypoints)
        assert ch.check_path(res.path(DENSE), spec.margin - 1e-4).ok
    cyc = _Cycling(stuck, stuck)  # neither clear: the next round from there; in the last round IPOPT
    res = nudge(replace(nlp, sqp=cyc, ipopt=no_ipopt), W, sc, spec, max_rounds=2)
    assert cyc.calls == 2 and len(ipopt_calls) == 1 and res.status == "solved" and res.certified
    assert ch.check_path(res.path(DENSE), spec.margin - 1e-4).ok


def test_the_iteration_hook_stops_both_solvers(demos):
    """The real solvers call the hook at every iterate and stop where it says so."""
    import postproc.nlp as nlp_mod

    sc, tau, _ = demos["avoid"][0]
    W, _ = _push_into_b(sc, tau)
    spec = get_task("avoid").nudge_spec(sc)
    nlp = build_clearance_nlp(len(sc.obstacles), sc.tool, spec)
    asked = []

    class _Recording:
        def __call__(self, **kw):
            asked.append(kw)
            return nlp.sqp(**kw)

        def stats(self):
            return nlp.sqp.stats()

    nudge(replace(nlp, sqp=_Recording()), W, sc, spec)  # the arguments of a real solve
    seen = []
    for solver in (nlp.sqp, nlp.solver):
        seen.clear()
        nlp_mod._HOOK.fn = lambda x, f, g: seen.append(x) or len(seen) > 2
        try:
            solver(**asked[0])
        finally:
            nlp_mod._HOOK.fn = None
        assert len(seen) == 3 and solver.stats()["return_status"] == "User_Requested_Stop"
        assert all(x.shape == (6 * (len(W) - 1),) for x in seen)


def test_a_failed_sqp_falls_back_on_its_iterate_nearest_the_constraints(demos, monkeypatch):
    """An SQP that fails on an iterate that is not clear (here: told to end where it started) gives
    the iterate of its run nearest the constraints to the certificate before IPOPT is asked."""
    import postproc.nlp as nlp_mod

    monkeypatch.setattr(nlp_mod, "STALL_MIN", 10**9)
    sc, W, ch, spec, nlp, ipopt_calls, no_ipopt = _pushed_avoid_with_counted_ipopt(demos)
    stuck = _Reporting(nlp.sqp, success=False, x=lambda kw: np.asarray(kw["x0"], float))
    res = nudge(replace(nlp, sqp=stuck, ipopt=no_ipopt), W, sc, spec)
    assert not ipopt_calls and res.status == "solved" and res.certified
    assert not np.array_equal(res.waypoints, W)
    assert ch.check_path(res.path(DENSE), spec.margin - 1e-4).ok
    assert _goal_error(res, spec, sc) <= spec.goal_tolerance + 1e-6


def test_perturbed_chair_movement_is_nudged_clear(demos):
    sc, tau, ch = demos["chair"][0]
    spec = get_task("chair").nudge_spec(sc)
    tau = _transit(get_task("chair"), sc, tau)
    rng = np.random.default_rng(5)
    for _ in range(20):  # a seeded perturbation that needs moving
        W = tau.copy()
        W[2:6] += rng.normal(0, 0.03, (4, 6))
        if not certify_path(JointPath(W), sc, spec.margin)[0]:
            break
    else:  # pragma: no cover
        pytest.skip("no perturbation needed a nudge")
    res = nudge(None, W, sc, spec)
    assert res.status == "solved", res.reason
    assert ch.check_path(res.path(DENSE), spec.margin - 1e-4).ok
    assert _goal_error(res, spec, sc) <= spec.goal_tolerance + 1e-6
    assert np.array_equal(res.waypoints[-1], W[-1])  # fix_last: the descent's start stays


@pytest.mark.parametrize("name", ["rectangle", "avoid", "chair"])
def test_real_demonstrations_keep_goal_and_clearance(demos, name):
    task = get_task(name)
    for sc, tau, ch in demos[name]:
        spec = task.nudge_spec(sc)
        if name == "chair":  # as plan() nudges it: within the default trust region
            spec = replace(spec, tcp_tolerance=0.05, joint_tolerance=0.6)
        tau = _transit(task, sc, tau)
        res = nudge(build_clearance_nlp(len(sc.obstacles), sc.tool, spec, n_waypoints=len(tau)), tau, sc, spec)
        assert res.ok and res.certified, res.reason
        if res.status == "already_clear":
            assert np.array_equal(res.waypoints, tau) and res.iterations == 0 and res.moved == (0.0, 0.0)
        assert ch.check_path(res.path(DENSE), spec.margin - 1e-4).ok
        assert _goal_error(res, spec, sc) <= spec.goal_tolerance + 1e-6
        assert np.array_equal(res.path.knots, JointPath(tau).knots)


def test_nlp_for_another_spec_shape_is_swapped(demos):
    sc, tau, _ = demos["avoid"][1]
    W, _ = _push_into_b(sc, tau)
    res = nudge(build_clearance_nlp(len(sc.obstacles), sc.tool), W, sc, get_task("avoid").nudge_spec(sc))
    assert res.status == "solved"


def test_rectangle_waypoint_off_the_plane_is_put_back(demos):
    """A waypoint 3 or 5 mm below the drawing plane comes back within 2 mm, within 3 mm of its ideal
    point (the spec's tcp_reference); a reference 6 mm below the plane contradicts the spec (2 mm band,
    3 mm move), which is reported without solving."""
    from dataclasses import replace

    sc, tau, _ = demos["rectangle"][0]
    task = get_task("rectangle")
    spec = task.nudge_spec(sc)
    tcp = get_tool(sc.tool).tcp
    for drop in (0.003, 0.005):
        W = tau.copy()
        T = fk(W[3], tcp)
        W[3] = ik(pose(T[:3, :3], T[:3, 3] - [0.0, 0.0, drop]), W[3], tcp=tcp)
        res = nudge(None, W, sc, spec)
        assert res.status == "solved", res.reason
        P = np.array([fk(q, tcp)[:3, 3] for q in res.waypoints])
        assert np.all(spec.plane.deviation(np.c_[np.zeros((8, 2)), P[:, 2]]) <= 1e-5)
        assert np.linalg.norm(P[1:] - spec.tcp_reference[1:], axis=1).max() <= spec.tcp_tolerance + 1e-5
        assert task.success(res.waypoints, sc).ok
    bad = replace(spec, tcp_reference=spec.tcp_reference - [0.0, 0.0, 0.006])
    res = nudge(None, tau, sc, bad)
    assert res.status == "infeasible" and "plane" in res.reason and res.iterations == 0


def test_plane_band_can_be_asymmetric():
    p = Plane([0, 0, 2.0], 0.1, 0.004, below=0.001)
    assert np.allclose(p.normal, [0, 0, 1])
    assert np.allclose(p.deviation([[0, 0, 0.103], [0, 0, 0.0985], [0, 0, 0.106], [0, 0, 0.098]]),
                       [0, 0.0005, 0.002, 0.001])


# ----------------------------------------------------------------------------- honest failures

def test_goal_inside_an_obstacle_is_a_status_not_an_error(demos):
    sc, tau, _ = demos["avoid"][0]
    cage = Box("cage", sc.target, [0.12, 0.12, 0.12])
    bad = Scene(sc.task, sc.start, sc.target, sc.obstacles + (cage,), sc.tool, sc.params)
    spec = get_task("avoid").nudge_spec(bad)
    res = nudge(None, tau, bad, spec, max_rounds=2)
    assert isinstance(res, NudgeResult)
    assert res.status in ("infeasible", "failed") and not res.ok and res.reason
    assert res.return_status


def test_start_in_collision_is_infeasible_without_solving(demos):
    sc, tau, _ = demos["chair"][0]
    tip = fk(sc.start, get_tool(sc.tool).tcp)[:3, 3]
    bad = Scene(sc.task, sc.start, sc.target, sc.obstacles + (Box("block", tip, [0.05, 0.05, 0.05]),), sc.tool,
                sc.params)
    tau = _transit(get_task("chair"), sc, tau)
    res = nudge(None, tau, bad, get_task("chair").nudge_spec(bad))
    assert res.status == "infeasible" and "start" in res.reason and res.iterations == 0
    assert np.array_equal(res.waypoints, tau)


# ----------------------------------------------------------------------------- bad input

def test_bad_input_raises(demos):
    sc, tau, _ = demos["avoid"][0]
    spec = get_task("avoid").nudge_spec(sc)
    nlp = build_clearance_nlp(len(sc.obstacles), sc.tool, spec)
    with pytest.raises(InvalidInputError, match="waypoints"):
        nudge(nlp, tau[:7], sc, spec)
    bad = tau.copy()
    bad[3, 2] = np.nan
    with pytest.raises(InvalidInputError, match="NaN"):
        nudge(nlp, bad, sc, spec)
    with pytest.raises(InvalidInputError, match="spec"):
        nudge(nlp, tau, sc, {"margin": 0.01})
    with pytest.raises(InvalidInputError, match="scene"):
        nudge(nlp, tau, sc.to_dict(), spec)
    with pytest.raises(InvalidInputError, match="tool"):
        nudge(build_clearance_nlp(0, "pen"), tau, sc, spec)
    with pytest.raises(InvalidInputError, match="warm_start|waypoints"):
        nudge(nlp, tau, sc, spec, warm_start=np.zeros((3, 6)))
    with pytest.raises(InvalidInputError, match="margin"):
        NudgeSpec(margin=-0.001)
    with pytest.raises(InvalidInputError, match="goal"):
        NudgeSpec(goal=[0.0, 1.0])
    with pytest.raises(InvalidInputError, match="goal_index"):
        NudgeSpec(goal=[0.0, 0.0, 0.1], goal_index=0).shape()
    with pytest.raises(InvalidInputError, match="normal"):
        Plane([0, 0, 0], 0.1, 0.002)
    with pytest.raises(InvalidInputError, match="rotation"):
        OrientationHold(np.ones((3, 3)), 0.1)
    with pytest.raises(InvalidInputError, match="n_obstacles"):
        build_clearance_nlp(-1, "pen")
    with pytest.raises(InvalidInputError, match="tool"):
        build_clearance_nlp(0, "hammer")
    with pytest.raises(InvalidInputError, match="body"):
        slot_function(sc, "base_link", "A", tau[0])


@pytest.mark.parametrize("seed", range(6))
def test_certified_spline_keeps_the_table_margin_densely(seed):
    """certify_path's table bound (second order between samples): a path it certifies keeps the
    margin from the table at 2000 dense points of the spline (exact lowest-point heights); on
    seeded avoid demonstrations lowered so that the cube skims the table."""
    task = get_task("avoid")
    rng = np.random.default_rng(seed)
    sc = task.sample_scene("high", 700 + seed)
    tau = task.demonstrate(sc, rng)
    W = tau.copy()
    W[1:] += rng.normal(scale=0.004, size=(7, 6))
    path = JointPath(W)
    checker = CollisionChecker(sc)
    cols = np.nonzero(checker.exact_pairs)[0]
    heights = checker.lower_bounds(path(np.linspace(0, 1, 2001)))[:, cols].min()
    for margin in (0.001, 0.003, 0.0045):
        ok, _, _ = certify_path(path, sc, margin)
        if ok:
            assert heights >= margin - 1e-9, (margin, heights)
