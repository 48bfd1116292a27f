"""Task ``reach``: from the start to a target TCP position, around any boxes, with a straight final
approach (``docs/own_task.md``). A general task that needs no code: any scene that holds a start,
a target, a tool and boxes is a reach scene once its ``task`` says so (:func:`reach_scene`).

Scene (all in ``base``, metres):

- start: where the robot is; target: the TCP's end position; tool: any (the task is bound to the
  scene's tool, :meth:`Task.for_tool`; models record theirs); obstacles: every box is an obstacle.
- params, all optional: ``approach`` (the length of the straight final approach, default
  :data:`APPROACH`, in :data:`APPROACH_RANGE`), ``ax, ay, az`` (the approach direction, which is
  also the tool's z axis on it: all three or none, normalised; default (0, 0, -1), straight down,
  tool down), ``margin`` (the clearance the plan keeps and certifies, default :data:`MARGIN`, in
  :data:`MARGIN_RANGE`; a target where the tool touches a surface needs a margin below its gap),
  ``planner`` (1 in a scene kept beside a demonstration OMPL made).

Derived: d, the unit approach direction; a = target - approach * d, the approach point where the
straight line starts.

Variables (every entry in metres; editing is complete when every |error| <= eta = 5 mm):

- ve = (x_t, y_t, z_t, x_a, y_a, z_a): the target and the approach point;
- vm = (x7, y7, z7, x6, y6, z6): the TCP at waypoints 7 and 6;
- features: the TCP at waypoint 7, the point :data:`LEVER` behind it on the tool's z axis, the TCP at
  waypoint 6;
- edit_error = (p7 - target (3); the tool axis' error at waypoint 7 times :data:`LEVER`, p7 - b7 -
  LEVER d (3; 5 mm is 2.9 degrees); waypoint 6's distance from the approach line, in two directions
  across it (2); how much waypoint 6 falls short of the approach length along the line,
  max(0, approach - (target - p6) . d) (1)). Waypoint 6 may lie farther back on the line than the
  approach point (demonstrations whose last segment is longer are edited as they are); the plan
  puts it exactly there.

Success (raw, :meth:`ReachTask.success`): the TCP at waypoint 7 within :data:`END_TOL` of the
target and the tool's z axis within :data:`AXIS_TOL` of d; the approach straight: the TCP on the
joint path from waypoint 6 to 7 (:func:`~editmp.tasks.base.dense_path`) within :data:`LINE_TOL` of
the approach line and waypoint 6 at least ``approach - LINE_TOL`` back along it; the certified joint
path collision-free (``CollisionChecker.check_path(margin=0)``); joint limits held.

Path law (as chair's): the transit, a joint spline through waypoints 0..6, nudged by the clearance
NLP with waypoint 6 fixed at the approach point (tool along d, the yaw of the edited movement);
then, after a stop, the straight line from the approach point to the target at that rotation.
Checked on every sample of a plan: the line within :data:`PATH_LINE_TOL`, the tool axis within
:data:`PATH_AXIS_TOL` degrees of d on it and at the end, the end within :data:`PATH_END_TOL` of the
target.

Demonstrator (:meth:`ReachTask.demonstrate_info`): the goal and approach configurations by IK (tool
along d, the start's yaw turned by a random drift up to :data:`DRIFT_MAX`, on the start's IK
branch); OMPL RRTConnect in joint space from the start to the approach configuration, valid states
:data:`PLAN_MARGIN` clear (:func:`~editmp.tasks.planning.joint_transit`), resampled to waypoints
0..6; waypoint 7 the goal. Each demonstration is verified by the certified path check with margin
:data:`~editmp.tasks.base.DEMO_MARGIN` and :meth:`ReachTask.success`.

Scene sampler (:meth:`ReachTask.sample_scene`, for tests and ``editmp demos --task reach``): the
chair task's home start (tool down), a target in front of the robot, one tall post near the line
from the start to the target; a scene is kept when its goal and approach configurations are
reachable on the start's branch and keep :data:`GOAL_MARGIN`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from safety import (
    Box,
    CollisionChecker,
    EditMPError,
    InvalidInputError,
    PathCheck,
    Scene,
    SceneError,
    UnreachableError,
    fk,
    get_tool,
    ik,
    pose,
    tcp_positions,
    tcp_positions_torch,
    ur5_branch,
)

from .base import DEMO_MARGIN, DemoFailed, DemoResult, SuccessReport, Task, _torch, check_tau, dense_path
from .planning import joint_transit

__all__ = ["ReachTask", "ReachLayout", "reach_scene", "approach_rotation", "APPROACH", "MARGIN", "LEVER"]

APPROACH = 0.05  #: default length [m] of the straight final approach
APPROACH_RANGE = (0.005, 0.30)
AXIS = (0.0, 0.0, -1.0)  #: default approach direction (straight down, tool down)
MARGIN = 0.004  #: default clearance [m] of a plan
MARGIN_RANGE = (0.0, 0.05)
LEVER = 0.10  #: the axis feature's point lies this far behind the TCP on the tool's z axis [m]
END_TOL = 0.010  #: raw success: end within this of the target [m]
AXIS_TOL = math.radians(5.0)  #: raw success: tool axis within this of d [rad]
LINE_TOL = 0.005  #: raw success: the approach within this of its line [m]
#: the path law's checks on every sample of a plan [m] / [deg] / [m]
PATH_LINE_TOL, PATH_AXIS_TOL, PATH_END_TOL = 0.001, 0.5, 0.0005
GOAL_MARGIN = 0.005  #: the sampler keeps scenes whose goal and approach configurations keep this [m]
PLAN_MARGIN = 0.004  #: OMPL's valid states keep this clearance [m]
DEMO_ATTEMPTS = 4
DRIFT_MAX = 0.5  #: the demonstrator turns the start's yaw about d by up to this [rad]
SCENE_DRAWS = 200
AXIS_NORM_TOL = 1e-9


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def approach_rotation(axis, like) -> np.ndarray:
    """The TCP rotation (3, 3) whose z axis is ``axis`` (3,) and whose x axis is that of the
    rotation ``like`` (3, 3) projected across it (any perpendicular where they are parallel)."""
    z = _unit(axis)
    x = np.asarray(like, float)[:, 0]
    x = x - (x @ z) * z
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x = _unit(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def _turn(R: np.ndarray, angle: float) -> np.ndarray:
    """R turned by ``angle`` [rad] about its own z axis."""
    c, s = math.cos(angle), math.sin(angle)
    return R @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _across(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (3,) across d (3,), a right-handed frame with it (deterministic in d)."""
    u = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    u = u / np.linalg.norm(u)
    return u, np.cross(d, u)


@functools.lru_cache(maxsize=16)
def _tcps(tool: str) -> tuple[np.ndarray, np.ndarray]:
    """The tool's TCP (4, 4) in tool0 and the point LEVER behind it on its z axis, read-only."""
    T = np.array(get_tool(tool).tcp, float)
    B = T @ np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, -LEVER], [0, 0, 0, 1.0]])
    for a in (T, B):
        a.setflags(write=False)
    return T, B


@dataclass(frozen=True)
class ReachLayout:
    """A reach scene's request: target (3,) [m], axis d (3,) unit, approach length [m], margin [m]."""

    target: np.ndarray
    axis: np.ndarray
    approach: float
    margin: float

    @property
    def approach_point(self) -> np.ndarray:
        """Where the straight approach starts (3,) [m]: approach back along d from the target."""
        return self.target - self.approach * self.axis

    @classmethod
    def from_scene(cls, scene: Scene) -> "ReachLayout":
        """The layout of a scene's params (see the module docstring for their defaults).

        Raises:
            SceneError: an approach or margin out of range, an axis given in part or of length 0.
        """
        p = scene.params
        approach = float(p.get("approach", APPROACH))
        lo, hi = APPROACH_RANGE
        if not lo <= approach <= hi:
            raise SceneError("params.approach", f"the straight approach's length in [{lo}, {hi}] m", p["approach"])
        names = [k for k in ("ax", "ay", "az") if k in p]
        if names and len(names) != 3:
            raise SceneError("params.ax/ay/az", "all three components of the approach direction, or none",
                             {k: p[k] for k in names})
        axis = np.array([p["ax"], p["ay"], p["az"]], float) if names else np.array(AXIS)
        n = float(np.linalg.norm(axis))
        if not n > 1e-6:
            raise SceneError("params.ax/ay/az", "an approach direction of length > 0", axis.tolist())
        margin = float(p.get("margin", MARGIN))
        mlo, mhi = MARGIN_RANGE
        if not mlo <= margin <= mhi:
            raise SceneError("params.margin", f"a clearance in [{mlo}, {mhi}] m", p["margin"])
        t = np.array(scene.target, float)
        d = axis / n
        for a in (t, d):
            a.setflags(write=False)
        return cls(t, d, approach, margin)


def reach_scene(scene: Scene, approach: float | None = None, axis=None, margin: float | None = None) -> Scene:
    """The ``reach`` scene of any scene: the same start, target, tool and boxes; ``params`` only the
    reach task's (``approach``, the axis, ``margin`` where given; ``planner`` kept)."""
    if not isinstance(scene, Scene):
        raise InvalidInputError("scene", "a Scene", type(scene).__name__)
    params = {}
    if approach is not None:
        params["approach"] = float(approach)
    if axis is not None:
        a = np.asarray(axis, float).reshape(-1)
        if a.shape != (3,):
            raise InvalidInputError("axis", "a direction of 3 numbers", axis)
        params.update(ax=float(a[0]), ay=float(a[1]), az=float(a[2]))
    if margin is not None:
        params["margin"] = float(margin)
    if "planner" in scene.params:
        params["planner"] = scene.params["planner"]
    out = Scene("reach", scene.start, scene.target, scene.obstacles, scene.tool, params)
    ReachLayout.from_scene(out)
    return out


class ReachTask(Task):
    """A movement to a target with a straight final approach, around any boxes, any tool (the module
    docstring). ``get_task("reach", tool)`` gives the task bound to a tool; unbound, its default
    tool is ``gripper_cube``."""

    name = "reach"
    tool = "gripper_cube"
    any_tool = True
    ve_names = ("x_t", "y_t", "z_t", "x_a", "y_a", "z_a")
    vm_names = ("x7", "y7", "z7", "x6", "y6", "z6")
    err_names = ("x_end", "y_end", "z_end", "x_axis", "y_axis", "z_axis", "side_1", "side_2", "short")
    scene_params = ("approach", "ax", "ay", "az", "margin", "planner")
    path_kind = "joint"  # the transit (waypoints 0..6) by the joint NLP; the approach is a fixed line

    # ------------------------------------------------------------------ scenes
    def layout(self, scene: Scene) -> ReachLayout:
        """The scene's :class:`ReachLayout`, after the checks of :meth:`Task.check_scene`."""
        self._check_scene(scene)
        return ReachLayout.from_scene(scene)

    def check_scene(self, scene: Scene) -> None:
        self.layout(scene)

    def make_scene(self, start, target, obstacles=(), approach: float | None = None, axis=None,
                   margin: float | None = None) -> Scene:
        """A reach scene for this task's tool (params only where given)."""
        base = Scene("reach", start, target, tuple(obstacles), self.tool, {})
        return reach_scene(base, approach, axis, margin)

    def goal_configurations(self, scene: Scene, drift: float = 0.0, seed=None) -> tuple[np.ndarray, np.ndarray]:
        """The configurations (6,), (6,) [rad] at the approach point and at the target: tool along d,
        the yaw of ``seed`` (default the start) turned by ``drift`` [rad] about d, by IK on the start's
        IK branch.

        Raises:
            UnreachableError: either pose out of reach or only on another branch.
        """
        lay = self.layout(scene)
        tcp = _tcps(self.tool)[0]
        q0 = np.asarray(scene.start, float)
        seed = q0 if seed is None else np.asarray(seed, float)
        R = _turn(approach_rotation(lay.axis, fk(seed, tcp)[:3, :3]), drift)
        branch = ur5_branch(q0)
        qa = ik(pose(R, lay.approach_point), seed, tcp=tcp)
        qg = ik(pose(R, lay.target), qa, tcp=tcp)
        for q, what, p in ((qa, "approach point", lay.approach_point), (qg, "target", lay.target)):
            if ur5_branch(q) != branch:
                raise UnreachableError(f"the {what} is reached only on IK branch {ur5_branch(q)}, the start is on "
                                       f"{branch}", p)
        return qa, qg

    def sample_scene(self, variance: str = "high", rng=None) -> Scene:
        """A scene for tests and ``editmp demos --task reach`` (module docstring): the chair task's
        home start, a target x in [-0.58, -0.36], y in [-0.05, 0.22], z in [0.06, 0.20] m (low
        variance: within 1 cm of (-0.46, 0.10, 0.12)), a 0.04 x 0.04 m post 0.30-0.45 m tall
        (low: 0.40) near the line from the start's TCP to the target, at least 0.10 m from both; the
        approach 0.05 m straight down. Redrawn until the goal and approach configurations are
        reachable on the start's branch and keep :data:`GOAL_MARGIN`, and the start keeps it too."""
        from .chair import home_configuration

        self._check_variance(variance)
        rng = self._rng(rng)
        q0 = home_configuration()
        s_xy = fk(q0, _tcps(self.tool)[0])[:2, 3]
        for _ in range(SCENE_DRAWS):
            if variance == "low":
                t = np.array([-0.46, 0.10, 0.12]) + rng.uniform(-0.01, 0.01, 3)
                s, off, H = 0.5, 0.0, 0.40
            else:
                t = np.array([rng.uniform(-0.58, -0.36), rng.uniform(-0.05, 0.22), rng.uniform(0.06, 0.20)])
                s, off, H = rng.uniform(0.35, 0.65), rng.uniform(-0.03, 0.03), rng.uniform(0.30, 0.45)
            d = t[:2] - s_xy
            n = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9)
            c = s_xy + s * d + off * n
            if min(np.linalg.norm(c - t[:2]), np.linalg.norm(c - s_xy)) < 0.10:
                continue
            post = Box("post", [c[0], c[1], H / 2], [0.04, 0.04, H])
            scene = Scene("reach", q0, t, (post,), self.tool, {"approach": APPROACH, "planner": 0})
            if self._admit(scene):
                return scene
        raise EditMPError(f"no feasible {variance}-variance reach scene in {SCENE_DRAWS} draws")

    def _admit(self, scene: Scene) -> bool:
        checker = CollisionChecker(scene)
        if checker.min_clearance(scene.start, cap=GOAL_MARGIN).distance < GOAL_MARGIN:
            return False
        try:
            qa, qg = self.goal_configurations(scene)
        except UnreachableError:
            return False
        return all(checker.min_clearance(q, cap=GOAL_MARGIN).distance >= GOAL_MARGIN for q in (qa, qg))

    def ve(self, scene: Scene) -> np.ndarray:
        """(x_t, y_t, z_t, x_a, y_a, z_a) [m], shape (6,): the target and the approach point."""
        lay = self.layout(scene)
        return np.concatenate([lay.target, lay.approach_point])

    # ------------------------------------------------------------------ movement variables
    def vm(self, tau, scene: Scene) -> np.ndarray:
        """(x7, y7, z7, x6, y6, z6) [m], shape (..., 6): the TCP at waypoints 7 and 6."""
        self.layout(scene)
        P = tcp_positions(check_tau(tau)[..., [7, 6], :], _tcps(self.tool)[0])
        return P.reshape(P.shape[:-2] + (6,))

    def _check_tensor(self, tau):
        import torch

        if not isinstance(tau, torch.Tensor):
            raise InvalidInputError("tau", "a torch tensor of shape (..., 8, 6)", type(tau).__name__)
        if tuple(tau.shape[-2:]) != (8, 6):
            raise InvalidInputError("tau", "a tensor of shape (..., 8, 6)", f"shape {tuple(tau.shape)}")
        return tau

    def vm_torch(self, tau, scene: Scene):
        """Differentiable vm (..., 6) of a tensor tau (..., 8, 6)."""
        self.layout(scene)
        P = tcp_positions_torch(self._check_tensor(tau)[..., [7, 6], :], _tcps(self.tool)[0])
        return P.reshape(P.shape[:-2] + (6,))

    def edit_error_torch(self, tau, scene: Scene):
        """Differentiable editing error (..., 9) of a tensor tau (..., 8, 6)."""
        return self.error_from_features(self.features_torch(self._check_tensor(tau)), self.ve(scene))

    # ------------------------------------------------------------------ editing features
    def features(self, tau) -> np.ndarray:
        """(..., 3, 3) [m]: the TCP at waypoint 7, the point LEVER behind it on the tool axis, the TCP at 6."""
        tau = check_tau(tau)
        T, B = _tcps(self.tool)
        return np.concatenate([tcp_positions(tau[..., 7:8, :], T), tcp_positions(tau[..., 7:8, :], B),
                               tcp_positions(tau[..., 6:7, :], T)], axis=-2)

    def features_torch(self, tau):
        torch = _torch()
        T, B = _tcps(self.tool)
        return torch.cat([tcp_positions_torch(tau[..., 7:8, :], T), tcp_positions_torch(tau[..., 7:8, :], B),
                          tcp_positions_torch(tau[..., 6:7, :], T)], dim=-2)

    def error_from_features(self, F, ve):
        """The editing error (..., 9) [m] from features F (..., 3, 3) and ve (module docstring)."""
        v = self.check_ve(ve)
        t, a = v[:3], v[3:]
        L = float(np.linalg.norm(t - a))
        if not L > 1e-9:
            raise InvalidInputError("ve", "an approach point apart from the target", v.tolist())
        d = (t - a) / L
        u1, u2 = _across(d)
        if isinstance(F, np.ndarray):
            xp, cat = np, (lambda xs: np.concatenate(xs, -1))
            tt, dd, U = t, d, np.stack([u1, u2], 1)
        else:
            xp = _torch()
            cat = lambda xs: xp.cat(xs, -1)  # noqa: E731
            kw = dict(dtype=F.dtype, device=F.device)
            tt, dd, U = xp.as_tensor(t, **kw), xp.as_tensor(d, **kw), xp.as_tensor(np.stack([u1, u2], 1), **kw)
        p7, b7, p6 = F[..., 0, :], F[..., 1, :], F[..., 2, :]
        end = p7 - tt
        axis = p7 - b7 - LEVER * dd
        r6 = p6 - tt
        side = r6 @ U
        along = -(r6 @ dd)  # how far back along the line waypoint 6 lies
        short = (L - along).clip(0.0, None) if xp is np else (L - along).clamp(min=0.0)
        return cat([end, axis, side, short[..., None]])

    # ------------------------------------------------------------------ success
    def success(self, tau, scene: Scene, checker: CollisionChecker | None = None) -> SuccessReport:
        """Raw success of one movement (8, 6) (module docstring); figures end_error [m], tilt [rad],
        approach_dev [m], approach_len [m], clearance_bound [m]."""
        self.layout(scene)
        tau = check_tau(tau)
        if tau.shape != (8, 6):
            raise InvalidInputError("tau", "one movement of shape (8, 6)", f"shape {tau.shape}")
        checker = checker or CollisionChecker(scene)
        return self._report(tau, scene, checker.check_path(tau, margin=0.0))

    def _end(self, q7, lay: ReachLayout) -> tuple[float, float]:
        T = fk(np.asarray(q7, float), _tcps(self.tool)[0])
        end = float(np.linalg.norm(T[:3, 3] - lay.target))
        tilt = float(math.acos(float(np.clip(T[:3, 2] @ lay.axis, -1.0, 1.0))))
        return end, tilt

    def _report(self, tau: np.ndarray, scene: Scene, path: PathCheck) -> SuccessReport:
        lay = ReachLayout.from_scene(scene)
        end, tilt = self._end(tau[7], lay)
        P = tcp_positions(dense_path(tau[6:8]), _tcps(self.tool)[0]) - lay.target  # (17, 3)
        along = -(P @ lay.axis)
        dev = float(np.linalg.norm(P + along[:, None] * lay.axis, axis=1).max())
        length = float(along[0])
        checks = {
            "end": end <= END_TOL,
            "axis": tilt <= AXIS_TOL,
            "approach": dev <= LINE_TOL and length >= lay.approach - LINE_TOL,
            "collision_free": bool(path.ok),
            "limits": self.limits_ok(tau),
        }
        figures = {"end_error": end, "tilt": tilt, "approach_dev": dev, "approach_len": length,
                   "clearance_bound": float(path.clearance_bound),
                   "min_sample_clearance": float(path.min_sample_clearance)}
        reasons = {
            "end": f"end error {end * 1e3:.2f} mm > {END_TOL * 1e3:.0f} mm",
            "axis": f"tool axis {math.degrees(tilt):.2f} deg off the approach (> {math.degrees(AXIS_TOL):.0f} deg)",
            "approach": (f"approach not straight: {dev * 1e3:.2f} mm off its line (at most {LINE_TOL * 1e3:.0f}), "
                         f"{length * 1e3:.1f} mm long (at least {(lay.approach - LINE_TOL) * 1e3:.1f})"),
            "collision_free": f"path not collision-free: {path.reason}",
            "limits": "joint limits exceeded",
        }
        return SuccessReport.from_checks(checks, figures, reasons)

    def final_checks(self, q, waypoints, scene: Scene) -> SuccessReport:
        """The end at the target and the tool along the approach at the last sample of ``q`` (n, 6)."""
        lay = self.layout(scene)
        end, tilt = self._end(np.asarray(q, float)[-1], lay)
        checks = {"end": end <= END_TOL, "axis": tilt <= AXIS_TOL}
        reasons = {"end": f"end error {end * 1e3:.2f} mm > {END_TOL * 1e3:.0f} mm",
                   "axis": f"tool axis {math.degrees(tilt):.2f} deg off the approach at the end"}
        return SuccessReport.from_checks(checks, {"end_error": end, "tilt": tilt}, reasons)

    # ------------------------------------------------------------------ demonstrations
    def demonstrate_info(self, scene: Scene, rng: np.random.Generator,
                         checker: CollisionChecker | None = None) -> DemoResult:
        """An OMPL demonstration (module docstring); raises :class:`DemoFailed` after
        :data:`DEMO_ATTEMPTS` attempts."""
        self.layout(scene)
        rng = self._rng(rng)
        checker = checker or CollisionChecker(scene)
        why = []
        for n in range(DEMO_ATTEMPTS):
            try:
                qa, qg = self.goal_configurations(scene, drift=float(rng.uniform(-DRIFT_MAX, DRIFT_MAX)))
                transit = joint_transit(checker, scene.start, qa, rng, 7, PLAN_MARGIN)
            except (DemoFailed, UnreachableError) as e:
                why.append(str(e))
                continue
            tau = np.concatenate([transit, qg[None]])
            pre = self._report(tau, scene, PathCheck(True, np.inf, np.inf, (), "", 0, 0))
            if not pre.ok:
                why.append(pre.reason)
                continue
            path = checker.check_path(tau, margin=DEMO_MARGIN)
            if not path.ok:
                why.append(f"certified check: {path.reason}")
                continue
            report = self._report(tau, scene, path)
            tau.setflags(write=False)
            return DemoResult(tau, "ompl", n + 1, path, report)
        raise DemoFailed(f"no valid reach demonstration after {len(why)} attempts; last: {why[-1]}")

    # ------------------------------------------------------------------ the path law
    def transit_length(self) -> int:
        return 7

    def _rotation(self, scene: Scene, q) -> np.ndarray:
        lay = ReachLayout.from_scene(scene)
        return approach_rotation(lay.axis, fk(np.asarray(q, float), _tcps(self.tool)[0])[:3, :3])

    def law_waypoints(self, scene: Scene, waypoints) -> np.ndarray:
        """Waypoints 0..5 as given; 6 exactly at the approach point and 7 exactly at the target, the
        tool along d with the yaw of the given waypoint 7 (by IK from the given ones, on the start's
        branch)."""
        from postproc.taskpath import ik_points

        lay = self.layout(scene)
        W = np.array(check_tau(waypoints, "waypoints"), float)
        W[0] = scene.start
        R = self._rotation(scene, W[7])
        W[6:] = ik_points(R, [lay.approach_point, lay.target], W[6:], _tcps(self.tool)[0], scene.start,
                          "reach waypoint")
        return W

    def exact_approach(self, scene: Scene, transit) -> np.ndarray:
        """Law waypoints (8, 6) from a nudged transit (7, 6): its end put exactly at the approach
        point (its own rotation about d), the goal after it."""
        from postproc.taskpath import ik_points

        lay = self.layout(scene)
        T = np.asarray(transit, float)
        R = self._rotation(scene, T[6])
        tail = ik_points(R, [lay.approach_point, lay.target], [T[6], T[6]], _tcps(self.tool)[0], scene.start,
                         "reach waypoint")
        return np.concatenate([T[:6], tail])

    def path_law(self, scene: Scene, waypoints, knots=None, via=None):
        """The transit through waypoints 0..6 (at ``knots``, the NLP's), then after a stop the straight
        approach onto the target, checked as the module docstring says."""
        from postproc.taskpath import Check, Joint, Line, PathLaw

        lay = self.layout(scene)
        W = check_tau(waypoints, "waypoints")
        R = self._rotation(scene, W[7])
        line = Line([lay.approach_point, lay.target], R, W[6:], blend=0.0)
        d = tuple(float(x) for x in lay.axis)
        checks = (Check("approach_line", "polyline", PATH_LINE_TOL, 1),
                  Check("approach_axis", "axis", PATH_AXIS_TOL, 1, ref=d),
                  Check("end", "end", PATH_END_TOL, ref=lay.target),
                  Check("end_axis", "end_axis", PATH_AXIS_TOL, ref=d))
        return PathLaw((Joint(W[:7], knots), line), _tcps(self.tool)[0], checks)

    def nudge_spec(self, scene: Scene):
        """The clearance NLP on the transit keeps its end exactly at the approach configuration
        (``fix_last``) and the scene's margin (default :data:`MARGIN`) from every box and the table."""
        from postproc.nlp import NudgeSpec

        lay = self.layout(scene)
        return NudgeSpec(goal=lay.approach_point, goal_tolerance=1e-3, fix_last=True, margin=lay.margin)

    def vm_target(self, ve) -> np.ndarray:
        """vm with waypoint 6 at the approach point: ve itself."""
        return self.check_ve(ve).copy()
