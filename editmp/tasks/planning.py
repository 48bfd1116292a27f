"""The demonstrators' fallback planner: OMPL RRTConnect in a box of R^d, seeded from a generator."""

from __future__ import annotations

import numpy as np

from .base import DemoFailed

__all__ = ["rrt_connect", "resample_keep_corners"]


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
