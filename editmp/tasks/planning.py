"""The demonstrators' planner helpers: OMPL RRTConnect in a box of R^d, seeded from a generator,
a joint-space transit of the UR5 between two configurations, resampling to waypoints."""

from __future__ import annotations

import math

import numpy as np

from .base import DemoFailed

__all__ = ["rrt_connect", "resample_keep_corners", "joint_transit"]


def rrt_connect(lo, hi, start, goal, valid, rng: np.random.Generator, resolution: float,
                time_limit: float) -> np.ndarray:
    """A simplified RRTConnect path (k, d) from ``start`` to ``goal`` inside the box [lo, hi].

    ``valid(state)`` tells whether a state (indexable, d values) is free; ``resolution`` is OMPL's
    state-validity checking resolution (a fraction of the space's extent). OMPL's generator is
    seeded from ``rng``, so the path depends on ``rng`` alone. Raises DemoFailed if no exact
    solution is found within ``time_limit`` [s].
    """
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    d = len(lo)
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LogLevel.LOG_NONE)  # setSeed logs an error after the first planner; seeding still holds
    try:
        ou.RNG.setSeed(int(rng.integers(1, 2**31 - 1)))
        space = ob.RealVectorStateSpace(d)
        bounds = ob.RealVectorBounds(d)
        for i in range(d):
            bounds.setLow(i, float(lo[i]))
            bounds.setHigh(i, float(hi[i]))
        space.setBounds(bounds)
        ss = og.SimpleSetup(space)
        ss.setStateValidityChecker(valid)
        ss.getSpaceInformation().setStateValidityCheckingResolution(resolution)
        s, g = space.allocState(), space.allocState()
        for i in range(d):
            s[i], g[i] = float(start[i]), float(goal[i])
        ss.setStartAndGoalStates(s, g)
        ss.setPlanner(og.RRTConnect(ss.getSpaceInformation()))
        ss.solve(time_limit)
        if not ss.haveExactSolutionPath():
            raise DemoFailed(f"OMPL found no path in {time_limit} s")
        path = ss.getSolutionPath()
        simp = og.PathSimplifier(ss.getSpaceInformation())
        simp.ropeShortcutPath(path)
        simp.reduceVertices(path)
        return np.array([[path.getState(i)[j] for j in range(d)] for i in range(path.getStateCount())])
    finally:
        ou.setLogLevel(level)


def resample_keep_corners(pts: np.ndarray, n: int) -> np.ndarray:
    """n points (n, d) on the polyline pts (m, d): its vertices kept if m <= n (extra points split the
    longest pieces), else by arc length."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    if len(pts) > n:
        s = np.concatenate([[0.0], np.cumsum(seg)])
        q = np.linspace(0.0, s[-1], n)
        return np.stack([np.interp(q, s, pts[:, j]) for j in range(pts.shape[1])], axis=1)
    splits = np.ones(len(seg), int)
    for _ in range(n - len(pts)):
        splits[np.argmax(seg / splits)] += 1
    out = [pts[0]]
    for i, m in enumerate(splits):
        for j in range(1, m + 1):
            out.append(pts[i] + (pts[i + 1] - pts[i]) * j / m)
    return np.array(out)


def joint_transit(checker, q0, qg, rng: np.random.Generator, n: int, margin: float, time_limit: float = 1.0,
                  spread: float = 1.2) -> np.ndarray:
    """``n`` joint waypoints (n, 6) [rad] from ``q0`` to ``qg`` by OMPL RRTConnect in joint space.

    Valid states keep ``margin`` [m] from every box and the table (``checker``, a
    :class:`~safety.CollisionChecker` of the scene); the search box is the two configurations'
    range widened by ``spread`` [rad] within the position limits, the elbow and wrist_2 held to
    q0's IK branch (so that the path does not pass a singularity). The path is simplified, then
    resampled to n waypoints that keep its corners where it has at most n (:func:`resample_keep_corners`);
    the ends are q0 and qg exactly. Deterministic in ``rng``.

    Raises:
        DemoFailed: q0 or qg outside the branch's box, or no path within ``time_limit`` [s].
    """
    from safety import ur5_branch

    q0, qg = np.asarray(q0, float), np.asarray(qg, float)
    limits = checker.robot.limits
    lo = np.maximum(np.minimum(q0, qg) - spread, limits.lower)
    hi = np.minimum(np.maximum(q0, qg) + spread, limits.upper)
    _, elbow, wrist = ur5_branch(q0)
    lo[2], hi[2] = (0.05, math.pi - 0.05) if elbow > 0 else (-math.pi + 0.05, -0.05)
    lo[4], hi[4] = (0.05, math.pi - 0.05) if wrist > 0 else (-math.pi + 0.05, -0.05)
    for q in (q0, qg):
        if np.any(q < lo) or np.any(q > hi):
            raise DemoFailed("start or goal outside the planner's branch bounds")

    def valid(st) -> bool:
        q = np.array([st[i] for i in range(6)])
        return bool(checker.min_clearance(q, cap=margin).distance >= margin)

    pts = rrt_connect(lo, hi, q0, qg, valid, rng, 0.005, time_limit)
    tau = resample_keep_corners(pts, n)
    tau[0], tau[-1] = q0, qg
    return tau
