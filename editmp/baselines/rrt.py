"""A classical planner for the comparison: OMPL RRTConnect with the project's collision checker.

:class:`RRTConnectBaseline` learns nothing from the demonstrations; for each scene it plans a path
from the start to the goal, simplifies it (OMPL's rope shortcutting and vertex reduction), resamples
it to 8 waypoints that keep its corners (:func:`editmp.tasks.planning.resample_keep_corners`) and
certifies the joint polyline through those 8 waypoints with
``CollisionChecker.check_path(margin=0)``, the check of the tasks' raw success. It hands back the
8 waypoints; nudge, time law and certificate are the pipeline's business, not this module's.

Usage::

    from editmp.baselines.rrt import RRTConnectBaseline
    tau = RRTConnectBaseline(seed=0).fit(demos).generate(scene)   # (8, 6) [rad]

Per task:

- ``chair``: joint-space RRTConnect from ``scene.start`` to ``conditioning(scene).goal_q`` (the
  task's goal configuration, tool down, on the start's IK branch). Valid states keep
  ``CollisionChecker.min_clearance >= margin`` (every link and the tool against legs, plate, table
  and itself). The joint box is narrowed: each joint to [min(start, goal) - 1.2 rad,
  max(start, goal) + 1.2 rad] within the robot's position limits, the elbow and wrist_2 to the
  open half-turn of the start's branch sign (so the path never passes the elbow or wrist
  singularity: no branch change). These are the bounds the chair demonstrator's
  :meth:`~editmp.tasks.chair.ChairTask.ompl_path` uses.
- ``avoid`` (default ``space="auto"``): **task-space planning**. The task asks the TCP to stay within
  5 mm of the plane z = 0.025 m; a joint-space RRT cannot keep a plane (its random states leave it
  with probability 1), so the planner works in the TCP plane (x, y), as the avoid demonstrator's
  :meth:`~editmp.tasks.avoid.AvoidTask.ompl_waypoints` does: a state is valid when the footprint of
  gripper and cube (0.06 x 0.04 m seen from above) keeps ``margin`` from obstacles A and B; B counts
  as reaching to the workspace's far edge (the task says the cube passes *between* A and B, not round
  B's far face); the bounds are the task's workspace less 5 mm. Each of the 8 points is lifted by IK
  at the tool-down orientation, chained from the start, and must stay on the start's IK branch.
  Approximation: the plane is held at the 8 waypoints only; between them the joint-linear motion
  moves the TCP off the plane (upwards, a few mm on a 0.1 m radial segment) and bulges a crossing
  outward by a few mm. Neither is corrected here (the avoid demonstrator shifts its crossing
  points; this planner does not): the certified check still guards collisions, the plane deviation
  is left to the raw success check and to the pipeline's nudge.
- ``avoid`` with ``space="joint"``: joint-space RRTConnect as for chair, from the start to
  ``conditioning(scene).goal_q`` (IK of G seeded from the demonstrations' mean). The plane is not
  kept: for comparison only.
- ``rectangle``: not applicable (the task is drawing a given shape, not reaching a goal):
  :meth:`RRTConnectBaseline.generate` raises :class:`BaselineFailed`; :data:`TASKS` lists what it plans.

Margins: the joint-space planners demand ``min_clearance >= margin`` (default 5 mm) but never more
than half the clearance of the start and goal themselves: the avoid start keeps only 5.0 mm (the
cube rides 5 mm above the table), the chair goal 10 mm (its tool body is 10 mm above the plate).

Retries: a plan can fail (no path within ``time_limit``, IK of a lifted point off the branch) or
its 8-waypoint polyline can fail the certified check: the simplified path has more than 8 vertices
and the arc-length resampling cuts a corner, or OMPL's discrete motion check (resolution 0.5 % of
the space's extent in joints, 2 mm in the plane) missed a graze. Then the planner plans again with
the next draw of the same generator, up to ``attempts`` times, and raises :class:`BaselineFailed`
naming every attempt's reason.

Determinism: OMPL is seeded (:func:`~editmp.tasks.planning.rrt_connect`) from a numpy generator
built from ``seed`` and a CRC-32 of the scene's JSON form, so the same seed and scene give the same
waypoints, whatever was generated before. (RRTConnect stops at its first solution; the
``time_limit`` only ends an unsuccessful search, so a solution does not depend on the machine's speed
unless the search runs into the limit.)

Measured (raw ``task.success`` on test scenes 300000 + i, default arguments, 2 shared CPU cores):
avoid high 100 / 100 (500 scenes: 499, one 6.1 mm off the plane), avoid low 100 / 100 (500: 499,
one 5.04 mm off the plane), chair high 100 / 100 (500: 500). Plane deviation over the 100 avoid
high scenes: median 1.8 mm, max 4.7 mm. One of the 500 avoid high scenes needed a second attempt
(the joint-interpolated crossing bulged 1.7 mm into B). With ``space="joint"`` avoid fails the plane
in every scene (median 0.25 m off it). generate(): median 20-60 ms for avoid, 110-200 ms for chair
(the range is the machine's load).

What the classical pipeline does differently: a planner such as MoveIt's would plan with OMPL in
joint space with a path constraint (projection or a constrained state space) for avoid, and time the
dense simplified path itself; here the comparison needs 8 waypoints, so the path is resampled.
"""

from __future__ import annotations

import json
import math
import time
import zlib
from dataclasses import dataclass

import numpy as np

from safety import CollisionChecker, InvalidInputError, PathCheck, Scene, UnreachableError, ik, pose, ur5_branch

from .base import Baseline, BaselineFailed, Conditioning, T, check_fit_demos, conditioning

__all__ = ["SPACES", "TASKS", "RRTConnectBaseline", "RRTPlan"]

TASKS = ("avoid", "chair")  # the tasks this planner applies to
SPACES = ("auto", "joint")  # auto: chair in joint space, avoid in the TCP plane
JOINT_PAD = 1.2  # joint box: start/goal range widened by this much on each side [rad]
JOINT_RESOLUTION = 0.005  # OMPL's motion-check resolution in joint space (fraction of the extent)
PLANE_RESOLUTION = 0.002  # the same in the TCP plane
WORKSPACE_INSET = 0.005  # the plane planner's bounds: the avoid workspace less this [m]


@dataclass(frozen=True)
class RRTPlan:
    """One planned movement and how it was made.

    tau: (8, 6) joint waypoints [rad] (read-only); space: "joint" or "plane"; attempts: plans made
    (1 = the first passed); n_vertices: vertices of the simplified path that was resampled; margin:
    the clearance [m] the planner's valid states kept; path: the certified check (margin 0) of the
    joint polyline through tau; reasons: why the earlier attempts failed; seconds: wall time.
    """

    tau: np.ndarray
    space: str
    attempts: int
    n_vertices: int
    margin: float
    path: PathCheck
    reasons: tuple
    seconds: float


class RRTConnectBaseline(Baseline):
    """OMPL RRTConnect, simplified and resampled to 8 waypoints (see the module docstring).

    Args:
        time_limit: OMPL's search time per attempt [s].
        margin: clearance [m] the planner's valid states keep (joint space: CollisionChecker
            min_clearance; plane: the footprint's distance to A and B).
        seed: seeds OMPL together with the scene.
        space: "auto" (chair in joint space, avoid in the TCP plane) or "joint" (both in joint space;
            avoid then leaves its plane).
        attempts: plans tried per scene before :class:`BaselineFailed`.

    Raises:
        InvalidInputError: a non-positive time_limit, a negative margin, attempts < 1, an unknown space.
    """

    name = "RRTConnect"

    def __init__(self, time_limit: float = 1.0, margin: float = 0.005, seed: int = 0, space: str = "auto",
                 attempts: int = 3):
        if not (isinstance(time_limit, (int, float)) and math.isfinite(time_limit) and time_limit > 0):
            raise InvalidInputError("time_limit", "a positive number of seconds", time_limit)
        if not (isinstance(margin, (int, float)) and math.isfinite(margin) and margin >= 0):
            raise InvalidInputError("margin", "a clearance >= 0 [m]", margin)
        if space not in SPACES:
            raise InvalidInputError("space", f"one of {list(SPACES)}", space)
        if isinstance(attempts, bool) or not isinstance(attempts, (int, np.integer)) or attempts < 1:
            raise InvalidInputError("attempts", "an integer >= 1", attempts)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise InvalidInputError("seed", "an integer >= 0", seed)
        self.time_limit, self.margin, self.seed = float(time_limit), float(margin), int(seed)
        self.space, self.attempts = space, int(attempts)
        self.task = None
        self.mean_: np.ndarray | None = None

    def __repr__(self) -> str:
        return (f"RRTConnectBaseline(time_limit={self.time_limit}, margin={self.margin}, seed={self.seed}, "
                f"space={self.space!r}, attempts={self.attempts}, task={self.task!r})")

    # ------------------------------------------------------------------ interface
    def fit(self, demos) -> RRTConnectBaseline:
        """Record the demonstrations' task and mean (8, 6) (the IK seed of the goal); nothing is learned.

        Raises:
            InvalidInputError: not a :class:`~editmp.demos.Demos` of a known task (it needs ``.task``),
                or fewer than 2 finite demonstrations of shape (N, 8, 6).
        """
        task = getattr(demos, "task", None)
        if task not in ("rectangle", *TASKS):
            raise InvalidInputError("demos", "a Demos of task rectangle, avoid or chair (with .task)", task)
        joints = check_fit_demos(demos, task)
        mean = joints.mean(axis=0)
        mean.setflags(write=False)
        self.task, self.mean_ = task, mean
        return self

    def generate(self, scene: Scene) -> np.ndarray:
        """8 joint waypoints (8, 6) [rad] from ``scene.start`` to the goal; raises BaselineFailed."""
        return self.plan(scene).tau

    def plan(self, scene: Scene) -> RRTPlan:
        """Like :meth:`generate`, with how the movement was made (:class:`RRTPlan`).

        Raises:
            BaselineFailed: not fitted; a rectangle scene (not applicable); no goal configuration; no
                certified plan within ``attempts``.
            InvalidInputError: not a Scene, or a scene of another task than the fitted one.
        """
        self._check_scene(scene)
        if scene.task not in TASKS:
            raise BaselineFailed(f"{self.name} does not apply to task {scene.task!r}: it plans from a start to a "
                                 f"goal, and {scene.task} asks to draw a given shape (applies to {list(TASKS)})")
        t0 = time.perf_counter()
        rng = self._rng(scene)
        checker = CollisionChecker(scene)
        cond = conditioning(scene, seed=self.mean_)
        space = "plane" if scene.task == "avoid" and self.space == "auto" else "joint"
        margin = self.margin if space == "plane" else self._joint_margin(cond, checker)
        reasons = []
        for k in range(self.attempts):
            try:
                tau, n_vert = (self._plan_plane(scene, cond, rng, margin) if space == "plane"
                               else self._plan_joint(cond, checker, rng, margin))
            except BaselineFailed as e:
                reasons.append(f"attempt {k + 1}: {e}")
                continue
            path = checker.check_path(tau, margin=0.0)
            if path.ok:
                tau.setflags(write=False)
                return RRTPlan(tau, space, k + 1, n_vert, margin, path, tuple(reasons), time.perf_counter() - t0)
            reasons.append(f"attempt {k + 1}: {n_vert} vertices resampled to {T}, certified check: {path.reason}")
        raise BaselineFailed(f"{self.name}: no certified {space} plan in {self.attempts} attempts: "
                             + "; ".join(reasons))

    # ------------------------------------------------------------------ internals
    def _rng(self, scene: Scene) -> np.random.Generator:
        """The generator of one scene: from the seed and a CRC-32 of the scene's JSON form."""
        key = zlib.crc32(json.dumps(scene.to_dict(), sort_keys=True).encode())
        return np.random.default_rng([self.seed, key])

    def _joint_margin(self, cond: Conditioning, checker: CollisionChecker) -> float:
        """``margin``, but at most half the clearance of the start and the goal (which must be > 0)."""
        ends = min(checker.min_clearance(cond.start_q).distance, checker.min_clearance(cond.goal_q).distance)
        if ends <= 0.0:
            raise BaselineFailed(f"start or goal configuration in collision (clearance {ends * 1e3:.2f} mm)")
        return min(self.margin, 0.5 * ends)

    def _plan_joint(self, cond: Conditioning, checker: CollisionChecker, rng: np.random.Generator,
                    margin: float) -> tuple[np.ndarray, int]:
        """Joint-space RRTConnect start -> goal, resampled to (8, 6); and the simplified path's vertices."""
        from editmp.tasks.base import DemoFailed
        from editmp.tasks.planning import resample_keep_corners, rrt_connect

        q0, qg = cond.start_q, cond.goal_q
        lim = checker.robot.limits
        lo = np.maximum(np.minimum(q0, qg) - JOINT_PAD, lim.lower)
        hi = np.minimum(np.maximum(q0, qg) + JOINT_PAD, lim.upper)
        _, elbow, wrist = ur5_branch(q0)
        if ur5_branch(qg)[1:] != (elbow, wrist):
            raise BaselineFailed(f"goal configuration on branch {ur5_branch(qg)}, start on {ur5_branch(q0)}")
        for j, sign in ((2, elbow), (4, wrist)):
            lo[j], hi[j] = (max(lo[j], 0.05), min(hi[j], math.pi - 0.05)) if sign > 0 else \
                (max(lo[j], -math.pi + 0.05), min(hi[j], -0.05))
        if np.any(q0 < lo) or np.any(q0 > hi) or np.any(qg < lo) or np.any(qg > hi):
            raise BaselineFailed("start or goal outside the planner's joint bounds (within 0.05 rad of a "
                                 "singular elbow or wrist_2)")

        def valid(st) -> bool:
            q = np.array([st[i] for i in range(6)])
            return bool(checker.min_clearance(q, cap=margin).distance >= margin)

        try:
            pts = rrt_connect(lo, hi, q0, qg, valid, rng, JOINT_RESOLUTION, self.time_limit)
        except DemoFailed as e:
            raise BaselineFailed(str(e)) from None
        tau = resample_keep_corners(pts, T)
        tau[0], tau[-1] = q0, qg
        return tau, len(pts)

    def _plan_plane(self, scene: Scene, cond: Conditioning, rng: np.random.Generator,
                    margin: float) -> tuple[np.ndarray, int]:
        """avoid: RRTConnect in the TCP plane, resampled to 8 points, lifted by IK; and the path's vertices."""
        from editmp.tasks import get_task
        from editmp.tasks.avoid import FOOTPRINT, PLANE_Z, WORKSPACE
        from editmp.tasks.base import DemoFailed
        from editmp.tasks.planning import resample_keep_corners, rrt_connect

        lay = get_task("avoid").layout(scene)
        rects = []
        for bx in lay.boxes():
            lo = bx.center[:2] - bx.size[:2] / 2 - np.asarray(FOOTPRINT) - margin
            hi = bx.center[:2] + bx.size[:2] / 2 + np.asarray(FOOTPRINT) + margin
            rects.append([float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])])
        rects[1][0] = -np.inf  # B walls off the far side: the cube passes between A and B

        def valid(st) -> bool:
            x, y = st[0], st[1]
            return not any(x0 < x < x1 and y0 < y < y1 for x0, y0, x1, y1 in rects)

        s_xy, g_xy = cond.start_xyz[:2], cond.goal_xyz[:2]
        if not (valid(s_xy) and valid(g_xy)):
            raise BaselineFailed(f"start or goal footprint within {margin * 1e3:.1f} mm of A or B")
        lo = [WORKSPACE["x"][0] + WORKSPACE_INSET, WORKSPACE["y"][0] + WORKSPACE_INSET]
        hi = [WORKSPACE["x"][1] - WORKSPACE_INSET, WORKSPACE["y"][1] - WORKSPACE_INSET]
        try:
            pts = rrt_connect(lo, hi, s_xy, g_xy, valid, rng, PLANE_RESOLUTION, self.time_limit)
        except DemoFailed as e:
            raise BaselineFailed(str(e)) from None
        xy = resample_keep_corners(pts, T)
        branch = ur5_branch(cond.start_q)
        tau = np.empty((T, 6))
        tau[0] = cond.start_q
        for i in range(1, T):
            try:
                tau[i] = ik(pose(cond.rotation, (xy[i, 0], xy[i, 1], PLANE_Z)), tau[i - 1], tcp=cond.tcp)
            except UnreachableError as e:
                raise BaselineFailed(f"IK of plane point {i} at {np.round(xy[i], 4).tolist()}: {e}") from None
            if ur5_branch(tau[i]) != branch:
                raise BaselineFailed(f"plane point {i} at {np.round(xy[i], 4).tolist()} left the start's IK branch")
        return tau, len(pts)
