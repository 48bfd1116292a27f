"""Task ``chair``: fitting a chair leg with a screwdriver (docs/tasks.md, "The specification").

A chair lies upside down on the table, axis-aligned. Its seat plate (W_s x L_s x 0.02 m, z from 0
to 0.02) is centred at (cx, cy); four legs 0.04 x 0.04 x h stand on the plate's top face (z from
0.02 to 0.02 + h), their centres 0.04 m in from the plate's edges. Legs are numbered
counter-clockwise seen from above, starting at the corner farthest from the robot on the -y side:
leg0 (-x, -y), leg1 (+x, -y), leg2 (+x, +y), leg3 (-x, +y) relative to the plate's centre (the
robot's base is at the origin, on the +x side of every chair). Obstacles: ``plate``, ``leg0`` ..
``leg3``.

The screwdriver (tool ``screwdriver``: a cylinder r = 0.02 m along tool0's z, its tip, the TCP,
0.15 m from tool0, its collision body stopping 10 mm short of the tip) points straight down. Its
yaw is free: for a tool-down pose, the yaw only turns wrist_3 (q[5]); q[0..4] follow from the
tip position alone. The demonstrator therefore sets q[5] directly (see below).

Scene (all in ``base``, metres):

- start: :func:`home_configuration`, one fixed configuration for every scene: tool down, yaw 0
  (tool0's x along base x), tool0 at :data:`HOME_TOOL0`, on the IK branch :data:`BRANCH`
  (shoulder, elbow, wrist signs of :func:`safety.ur5_branch`) of every goal configuration;
- target: the screw point of leg k, on the plate's top face (z = 0.02), :data:`SCREW_OFFSET`
  from leg k's centre towards the plate's centre (:func:`screw_point`);
- params: ``W_s, L_s, cx, cy, h`` (the chair), ``k`` (the leg to fit, 0..3), ``cross`` (the leg
  to cross: the leg whose centre is nearest to the straight xy segment from the home TCP to the
  target, possibly leg k itself; :func:`crossing_leg`), ``clearance`` (how high the tip passes
  above the crossed leg's top), ``clearance_max`` (the highest clearance the arm reaches above that
  leg in this scene, measured when the scene was drawn) and ``planner`` (0 in a drawn scene;
  :func:`editmp.generate_demos` stores 1 in the scene kept beside a demonstration that OMPL made).

Variables:

- ve = (x_t, y_t, z_apex, x_leg, y_leg): the target's x, y; z_apex = 0.02 + h + clearance, the
  tip's crossing height; x, y of the crossed leg's centre;
- vm = (x7, y7, z4, x4, y4): the tip's x, y at waypoint 7; its height and x, y at waypoint 4;
- edit_error = vm - ve, complete when every |e| <= eta = 5 mm.

Success (raw, :meth:`ChairTask.success`): tip within 10 mm of the target and tool0's z within 5
degrees of -z at waypoint 7; the certified joint path (``CollisionChecker.check_path(tau,
margin=0)``: every link and the tool against legs, plate, table and itself) collision-free; joint
limits held.

Demonstrator (:meth:`ChairTask.demonstrate`): waypoint 0 is the home configuration; 1-3 rise and
move towards the crossed leg (random spacing along the way = speed, a sideways bow, a rise profile
that climbs early or late), 4 is the apex above the crossed leg's centre at z_apex, 5 descends
towards the target (between right above it and a third of the way back to the crossed leg, at a
random height that keeps the tool clear of the crossed leg's top edge), 6 is 0.04-0.10 m right
above the target (so the last segment is close to vertical and clear of leg k), 7 at the target.
The wrist_3 angle drifts from the home's by up to +-0.5 rad on the way (the yaw a person does not
hold fixed). Each waypoint is an IK solution seeded from the previous one and must stay on
:data:`BRANCH`. A candidate passes a cheap Cartesian check of the tool against the legs, then the
certified path check with margin :data:`~editmp.tasks.base.DEMO_MARGIN`, :meth:`ChairTask.success`
and |edit_error| <= eta. After :data:`HAND_ATTEMPTS` failed shapes, OMPL RRTConnect plans in joint
space from home to the goal configuration (seeded from the generator), the path is shortcut,
resampled to 8 waypoints and verified with the certified check again; such a demonstration need
not match the apex variables (``DemoResult.method == "ompl"``; demonstration files record it as
``params["planner"] = 1``).

Measured (this module, 2 CPU cores): 17.6 scenes + demonstrations per second over 1000 high-variance
scenes (21.4 demos/s for :meth:`ChairTask.demonstrate` alone), 18.8/s (20.1) over 500 low-variance
ones; the first hand-built shape passed in 98.3 % (high) and 99.8 % (low) of the scenes, a hand-built
one within :data:`HAND_ATTEMPTS` in 999 / 1000 and 500 / 500, OMPL was needed once (1 / 1000 high,
0 / 500 low), no scene failed. The straight joint path from home to the goal hits a link other than
the tool (:meth:`ChairTask.straight_path_blocked`) in 56 % and 63 % of two sets of 300 high-variance
scenes (seeds 7 and 2024) and in 50-53 % of low-variance ones (by leg k: about 99 % for k = 1, 58 %
for k = 0 and 2, 6 % for k = 3).

Changes from the specification
---------------------
- **High-variance scenes are conditioned on a feasible goal.** The specification's ranges are kept, but the
  claim that "a collision-free goal configuration exists in every sampled scene" does not hold for
  this UR5 model and tool: over 2000 uniform draws the tool-down goal configuration on the home's
  branch hits a leg in 56 % (forearm over the near leg2: 43 %, wrist_1 on the near leg1: 13 %); the
  other seven IK branches do no better (0-46 % free against 47 % on this one, 200 draws), and
  turning the yaw changes no clearance (the yaw only turns wrist_3, the tool and the ee_link box
  about the tool axis; spread of the goal's clearance over 25 yaws: 0.00 mm in 60 scenes). Legs of
  at most 0.175 m would make every goal free but leave almost no scene whose straight path is
  blocked (0 of 150 at h = 0.15 m, 2.7 % at 0.20 m). So the ranges stay and
  :meth:`ChairTask.sample_scene` draws k uniformly, then redraws the chair until home, goal and the
  lowest apex are reachable and clear by :data:`GOAL_MARGIN`. Acceptance by leg (2000 draws):
  k = 0: 86 %, 1: 43 %, 2: 33 %, 3: 11 % (43 % overall); the accepted chairs shift a little
  (k = 1 tends to cy < 0, k = 2 to cy > 0, k = 3 to W_s > 0.36 m), all ranges stay covered. The
  home was clear in all 2000 draws; the apex at 0.04 m was out of reach or not clear in 0.85 %.
- **Low-variance chair** W_s = L_s = 0.44 m, centre (-0.45, 0.00), h = 0.30 m instead of 0.38 m at
  (-0.50, 0.00): at the latter the goals of legs 2 and 3 collide (forearm - leg2 at -4.0 mm and
  -31.3 mm); at the chosen one all four goals keep >= 8.0 mm.
- **Clearance** is drawn per scene in [0.04, c_max] with c_max = min(0.12, the highest clearance at
  which the apex above the crossed leg is reachable and clear, to 1 cm): above the far legs the
  UR5 does not reach 0.12 m in 5 % of the scenes (c_max down to 0.05 m). Recorded as
  ``params["clearance_max"]``.
- **Yaw**: since it moves no clearance, the goal keeps the home's wrist_3 angle
  (:meth:`ChairTask.goal_configuration`) and the demonstrations drift from it by up to
  :data:`DRIFT_MAX`, always within the joint limits and on the same branch (the branch signs do not
  depend on wrist_3).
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

from .planning import joint_transit
from .base import DEMO_MARGIN, ETA, DemoFailed, DemoResult, SuccessReport, Task, _torch, check_tau, scene_key

__all__ = [
    "ChairTask",
    "ChairLayout",
    "leg_centers",
    "screw_point",
    "chair_obstacles",
    "crossing_leg",
    "tool_down",
    "home_configuration",
    "HOME_TOOL0",
    "BRANCH",
    "HIGH",
    "NOMINAL",
]

# ----------------------------------------------------------------------------- geometry constants
PLATE_T = 0.02  # seat plate thickness; its top face is the plane z = PLATE_T [m]
LEG_SIDE = 0.04  # legs are LEG_SIDE x LEG_SIDE x h [m]
LEG_INSET = 0.04  # leg centres this far in from the plate's edges [m]
SCREW_OFFSET = 0.10  # screw point: this far from leg k's centre towards the plate's centre [m]
TOOL_RADIUS = 0.02  # the screwdriver's radius [m]
TOOL_GAP = 0.01  # its collision body stops this far short of the tip [m]
#: horizontal distance of the tool axis from a leg's axis below which the tool body can touch it [m]
LEG_REACH = LEG_SIDE / math.sqrt(2) + TOOL_RADIUS

#: High-variance ranges [m] (k is uniform over the four legs).
HIGH = {"W_s": (0.30, 0.45), "L_s": (0.30, 0.45), "cx": (-0.60, -0.42), "cy": (-0.15, 0.15), "h": (0.25, 0.35)}
#: Low-variance chair (see "Changes from the specification").
NOMINAL = {"W_s": 0.44, "L_s": 0.44, "cx": -0.45, "cy": 0.0, "h": 0.30}
CLEARANCE_RANGE = (0.04, 0.12)  # tip above the crossed leg's top [m]; the top is cut to the scene's reach

HOME_TOOL0 = (-0.20, -0.35, 0.50)  # tool0 at home [m]
#: IK seed of the home: the UR's usual "elbow up, tool down" posture.
HOME_SEED = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)
BRANCH = (1, 1, -1)  # (shoulder, elbow, wrist) of the home and of every goal

END_TOL = 0.010  # success: tip within this distance of the target [m]
TILT_TOL = math.radians(5.0)  # success: tool axis within this angle of vertical [rad]
GOAL_MARGIN = 0.005  # a scene is kept only if home, goal and apex keep this clearance [m]
PLAN_MARGIN = 0.004  # OMPL's valid states keep this clearance [m]
HAND_ATTEMPTS = 6  # hand-built shapes tried before OMPL
OMPL_ATTEMPTS = 3
SCENE_DRAWS = 500  # chairs drawn before sample_scene gives up
DRIFT_MAX = 0.5  # wrist_3 drift at the goal, +- [rad]
APPROACH = 0.05  # the plan's straight vertical descent onto the target [m] (at least 30 mm asked)
#: the path law's checks on every sample of a plan [m] / [deg] (docs/tasks.md, "Path laws")
PATH_LINE_TOL, PATH_TILT_TOL, PATH_END_TOL = 0.001, 0.5, 0.0005
_P_FIELDS = ("W_s", "L_s", "cx", "cy", "h", "k", "cross", "clearance")
GEOMETRY_TOL = 0.001  # params that repeat the geometry must agree with it this well [m]
_FEATURE_WAYPOINTS = np.array([7, 4])  # the waypoints whose tip positions are the features
# vm's entries in the features (..., 2, 3) flattened to (..., 6): x, y at waypoint 7; z, x, y at waypoint 4
_VM_FLAT = np.array([0, 1, 5, 3, 4])


# ----------------------------------------------------------------------------- geometry
def leg_centers(W_s: float, L_s: float, cx: float, cy: float) -> np.ndarray:
    """Centres (4, 2) [m] of the legs 0..3 seen from above (numbering: module docstring)."""
    ax, ay = W_s / 2 - LEG_INSET, L_s / 2 - LEG_INSET
    signs = np.array([(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)])
    return np.array([cx, cy]) + signs * np.array([ax, ay])


def screw_point(W_s: float, L_s: float, cx: float, cy: float, k: int) -> np.ndarray:
    """Screw point (3,) [m] of leg k: on the plate's top, SCREW_OFFSET from the leg towards the centre."""
    return _screw_points(leg_centers(W_s, L_s, cx, cy)[k:k + 1], cx, cy)[0]


def _screw_points(legs: np.ndarray, cx: float, cy: float) -> np.ndarray:
    """:func:`screw_point` (m, 3) of the legs with centres legs (m, 2) (rows of :func:`leg_centers`)."""
    d = np.array([cx, cy]) - legs
    norms = np.array([np.linalg.norm(di) for di in d])  # each row's own norm, as np.linalg.norm(d_k)
    pts = np.full((len(legs), 3), PLATE_T)
    pts[:, :2] = legs + SCREW_OFFSET * d / norms[:, None]
    return pts


def chair_obstacles(W_s: float, L_s: float, cx: float, cy: float, h: float) -> tuple[Box, ...]:
    """The boxes ``plate``, ``leg0`` .. ``leg3`` of a chair [m]."""
    boxes = [Box("plate", [cx, cy, PLATE_T / 2], [W_s, L_s, PLATE_T])]
    for i, (x, y) in enumerate(leg_centers(W_s, L_s, cx, cy)):
        boxes.append(Box(f"leg{i}", [x, y, PLATE_T + h / 2], [LEG_SIDE, LEG_SIDE, h]))
    return tuple(boxes)


def _vm_of(F: np.ndarray) -> np.ndarray:
    """vm (..., 5) (x, y at waypoint 7; z, x, y at waypoint 4) of the tip positions F (..., 2, 3):
    one take from the flattened pairs, the same values and the same C order as their stack (which
    follows F's own layout only for more than one batch axis: there, a C-ordered F)."""
    if F.shape[-2:] != (2, 3) or (F.ndim > 3 and not F.flags.c_contiguous):
        return np.stack([F[..., 0, 0], F[..., 0, 1], F[..., 1, 2], F[..., 1, 0], F[..., 1, 1]], -1)
    return F.reshape(F.shape[:-2] + (6,)).take(_VM_FLAT, axis=-1)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (...,) of points p (..., 2) from the segment a-b (2,)."""
    ab = b - a
    s = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-18), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[..., None] * ab), axis=-1)


def crossing_leg(W_s: float, L_s: float, cx: float, cy: float, start_xy, target_xy) -> int:
    """The leg (0..3) whose centre is nearest to the xy segment start_xy -> target_xy [m]."""
    return _crossing_leg(leg_centers(W_s, L_s, cx, cy), start_xy, target_xy)


def _crossing_leg(legs: np.ndarray, start_xy, target_xy) -> int:
    """:func:`crossing_leg` from the leg centres legs (4, 2)."""
    d = _segment_distance(legs, np.asarray(start_xy, float)[:2], np.asarray(target_xy, float)[:2])
    return int(np.argmin(d))


def tool_down(yaw: float = 0.0) -> np.ndarray:
    """Rotation (3, 3) of tool0 pointing down, turned by ``yaw`` [rad] about base z: Rz(yaw) Rx(pi)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


@functools.lru_cache(maxsize=1)
def _tcp() -> np.ndarray:
    T = np.array(get_tool("screwdriver").tcp, float)
    T.setflags(write=False)
    return T


def _ik_tip(p, seed) -> np.ndarray:
    """Configuration (6,) with the tip at p (3,) [m], tool down, yaw 0, from ``seed`` (raises UnreachableError)."""
    return ik(pose(tool_down(0.0), p), seed, tcp=_tcp())


@functools.lru_cache(maxsize=1)
def home_configuration() -> np.ndarray:
    """The home (6,) [rad]: tool down, yaw 0, tool0 at :data:`HOME_TOOL0`, on :data:`BRANCH` (read-only).

    Computed once by IK from :data:`HOME_SEED`; checked to lie on :data:`BRANCH` and to keep
    :data:`GOAL_MARGIN` from the table and from itself.
    """
    q = ik(pose(tool_down(0.0), HOME_TOOL0), np.array(HOME_SEED))
    if ur5_branch(q) != BRANCH:  # pragma: no cover - fixed inputs
        raise RuntimeError(f"home configuration on branch {ur5_branch(q)}, expected {BRANCH}")
    clear = CollisionChecker(tool="screwdriver").min_clearance(q)
    if clear.distance < GOAL_MARGIN:  # pragma: no cover - fixed inputs
        raise RuntimeError(f"home configuration not clear: {clear}")
    q.setflags(write=False)
    return q


@functools.lru_cache(maxsize=256)
def default_clearance(W_s: float, L_s: float, cx: float, cy: float, h: float, k: int, cross: int) -> float:
    """The tip's height [m] above the crossed leg for a scene that does not choose one: the middle
    of the range the demonstrator draws from (from 0.04 m to the highest the arm reaches above that
    leg from home, at most 0.12 m: :meth:`ChairTask.sample_scene`), by the same IK and clearance
    test. Cached per chair."""
    task = ChairTask()
    home = home_configuration()
    scene = task.make_scene(W_s, L_s, cx, cy, h, k, CLEARANCE_RANGE[0], cross)
    checker = CollisionChecker(scene)
    lay = ChairLayout.validated(W_s, L_s, cx, cy, h, k, cross, CLEARANCE_RANGE[0])
    lo, hi = CLEARANCE_RANGE
    if not task._apex_ok(lay, lo, home, checker):
        return lo
    if not task._apex_ok(lay, hi, home, checker):
        a, b = lo, hi
        while b - a > 0.01:
            m = (a + b) / 2
            a, b = (m, b) if task._apex_ok(lay, m, home, checker) else (a, m)
        hi = a
    return round((lo + hi) / 2, 6)


# ----------------------------------------------------------------------------- layout of a scene
@dataclass(frozen=True)
class ChairLayout:
    """The parameters of one ``chair`` scene [m]; k and cross are leg indices 0..3."""

    W_s: float
    L_s: float
    cx: float
    cy: float
    h: float
    k: int
    cross: int
    clearance: float

    @classmethod
    def from_scene(cls, scene: Scene) -> "ChairLayout":
        """The layout from the scene's geometry (:meth:`from_geometry`). ``params``, where given, must
        agree with it (W_s, L_s, cx, cy, h within :data:`GEOMETRY_TOL`, k and cross exactly), else
        :class:`~safety.SceneError` names both values; ``clearance`` (how high the tip passes above
        the crossed leg, a choice the geometry does not make) is taken from ``params`` where given,
        else :func:`default_clearance` of the geometry."""
        g = cls.from_geometry(scene)
        p = scene.params
        for name in ("W_s", "L_s", "cx", "cy", "h"):
            if name in p and abs(float(p[name]) - getattr(g, name)) > GEOMETRY_TOL:
                raise SceneError(f"params.{name}", f"{getattr(g, name):.4f} (what the scene's geometry gives, "
                                                   f"within {GEOMETRY_TOL * 1e3:.0f} mm) or nothing", p[name])
        for name in ("k", "cross"):
            if name in p and p[name] != getattr(g, name):
                raise SceneError(f"params.{name}", f"{getattr(g, name)} (what the scene's geometry gives) or nothing",
                                 p[name])
        clearance = p["clearance"] if "clearance" in p else default_clearance(g.W_s, g.L_s, g.cx, g.cy, g.h, g.k,
                                                                               g.cross)
        return cls.validated(g.W_s, g.L_s, g.cx, g.cy, g.h, g.k, g.cross, clearance)

    @classmethod
    def from_geometry(cls, scene: Scene) -> "ChairLayout":
        """W_s, L_s, cx, cy, h, k and cross from the scene's boxes ``plate`` and ``leg0`` .. ``leg3`` (by
        name: the task's own; any other box is an extra obstacle), its target and its start
        (clearance: a placeholder, see :meth:`from_scene`).

        The plate lies on the table (z from 0 to 0.02), the legs stand on it at the plate's corners,
        0.04 m in from its edges, all of one height h, every box axis-aligned; the target is the screw
        point of one leg k (on the plate's top, 0.10 m from that leg towards the centre); cross is the
        leg nearest to the straight line from the start's TCP to the target. Tolerance
        :data:`GEOMETRY_TOL`.

        Raises:
            SceneError: a missing or turned box, legs off the plate's corners or of different heights,
                a target that is no leg's screw point (naming the field, expected and got).
        """
        boxes = {b.name: b for b in scene.obstacles}
        names = ["plate", "leg0", "leg1", "leg2", "leg3"]
        for n in names:
            if n not in boxes:
                raise SceneError("obstacles", f"boxes named {names} (the chair task's own boxes are found by name)",
                                 [b.name for b in scene.obstacles])
            if np.abs(boxes[n].rpy).max() > 1e-6:
                raise SceneError(f"obstacles.{n}.rpy", "[0, 0, 0] (the chair's boxes are axis-aligned)",
                                 boxes[n].rpy.tolist())
        pl = boxes["plate"]
        W_s, L_s, cx, cy = (float(v) for v in (pl.size[0], pl.size[1], pl.center[0], pl.center[1]))
        if abs(pl.center[2] - pl.size[2] / 2) > GEOMETRY_TOL or abs(pl.size[2] - PLATE_T) > GEOMETRY_TOL:
            raise SceneError("obstacles.plate", f"a plate {PLATE_T} m thick lying on the table (z from 0)",
                             {"center_z": float(pl.center[2]), "size_z": float(pl.size[2])})
        if not 2 * LEG_INSET + LEG_SIDE < min(W_s, L_s):
            raise SceneError("obstacles.plate.size", f"a plate larger than {2 * LEG_INSET + LEG_SIDE} m", [W_s, L_s])
        legs = leg_centers(W_s, L_s, cx, cy)
        h = float(boxes["leg0"].size[2])
        for i in range(4):
            b = boxes[f"leg{i}"]
            if np.abs(b.center[:2] - legs[i]).max() > GEOMETRY_TOL:
                raise SceneError(f"obstacles.leg{i}.center", f"{np.round(legs[i], 4).tolist()} (the plate's corner "
                                                             f"{i}, {LEG_INSET} m in from its edges)",
                                 b.center[:2].tolist())
            if abs(b.size[2] - h) > GEOMETRY_TOL or abs(b.center[2] - b.size[2] / 2 - PLATE_T) > GEOMETRY_TOL:
                raise SceneError(f"obstacles.leg{i}", f"a leg {h:.4f} m tall standing on the plate (z from {PLATE_T})",
                                 {"center_z": float(b.center[2]), "size_z": float(b.size[2])})
        pts = _screw_points(legs, cx, cy)  # screw_point of each leg
        d = np.linalg.norm(pts - scene.target, axis=1)
        k = int(np.argmin(d))
        if d[k] > GEOMETRY_TOL:
            raise SceneError("target", f"the screw point of one leg ({np.round(pts, 4).tolist()}, within "
                                       f"{GEOMETRY_TOL * 1e3:.0f} mm)", scene.target.tolist())
        start_tip = fk(np.asarray(scene.start, float), _tcp())[:3, 3]
        cross = _crossing_leg(legs, start_tip, pts[k])
        return cls(W_s=W_s, L_s=L_s, cx=cx, cy=cy, h=h, k=k, cross=cross, clearance=CLEARANCE_RANGE[0])

    @classmethod
    def validated(cls, W_s, L_s, cx, cy, h, k, cross, clearance) -> "ChairLayout":
        """A layout from raw values, checked (raises InvalidInputError naming the field)."""
        vals = {"W_s": W_s, "L_s": L_s, "cx": cx, "cy": cy, "h": h, "clearance": clearance}
        for name, v in vals.items():
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
                raise InvalidInputError(f"params.{name}", "a finite number", v)
        for name in ("k", "cross"):
            v = {"k": k, "cross": cross}[name]
            ok = isinstance(v, (int, np.integer)) or (isinstance(v, (float, np.floating)) and float(v).is_integer())
            if isinstance(v, bool) or not ok or not 0 <= int(v) <= 3:
                raise InvalidInputError(f"params.{name}", "a leg index 0, 1, 2 or 3", v)
        vals = {n: float(v) for n, v in vals.items()}
        for name in ("W_s", "L_s"):
            if not 2 * LEG_INSET + LEG_SIDE < vals[name] <= 2.0:
                raise InvalidInputError(f"params.{name}", f"a plate size in ({2 * LEG_INSET + LEG_SIDE}, 2.0] m",
                                        vals[name])
        if math.hypot(vals["W_s"] / 2 - LEG_INSET, vals["L_s"] / 2 - LEG_INSET) <= SCREW_OFFSET:
            raise InvalidInputError("params.W_s/L_s", f"legs more than {SCREW_OFFSET} m from the plate's centre",
                                    (vals["W_s"], vals["L_s"]))
        if not 0.0 < vals["h"] <= 1.0:
            raise InvalidInputError("params.h", "a leg height in (0, 1] m", vals["h"])
        if not 0.0 < vals["clearance"] <= 0.5:
            raise InvalidInputError("params.clearance", "a clearance in (0, 0.5] m", vals["clearance"])
        return cls(k=int(k), cross=int(cross), **vals)

    @property
    def legs(self) -> np.ndarray:
        """Leg centres (4, 2) [m]."""
        return leg_centers(self.W_s, self.L_s, self.cx, self.cy)

    @property
    def target(self) -> np.ndarray:
        """Screw point (3,) of leg k [m]."""
        return screw_point(self.W_s, self.L_s, self.cx, self.cy, self.k)

    @property
    def top(self) -> float:
        """Height of the legs' tops [m]."""
        return PLATE_T + self.h

    @property
    def z_apex(self) -> float:
        """Crossing height of the tip [m]."""
        return PLATE_T + self.h + self.clearance

    @property
    def apex(self) -> np.ndarray:
        """Tip position (3,) at the apex: above the crossed leg's centre at z_apex [m]."""
        x, y = self.legs[self.cross]
        return np.array([x, y, self.z_apex])

    def boxes(self) -> tuple[Box, ...]:
        return chair_obstacles(self.W_s, self.L_s, self.cx, self.cy, self.h)


# ----------------------------------------------------------------------------- the task
class ChairTask(Task):
    """Fitting a chair leg: over a leg and down to its screw point (see the module docstring)."""

    name = "chair"
    edit_candidates = 4  # as many raw successes as 8 at a lower cost (docs/design_notes.md)
    edit_lam0 = 0.1  # 10 cost 1.5 points of raw success on 600 selection scenes (docs/design_notes.md)
    tool = "screwdriver"
    ve_names = ("x_t", "y_t", "z_apex", "x_leg", "y_leg")
    vm_names = ("x7", "y7", "z4", "x4", "y4")
    err_names = ("x_end", "y_end", "z_apex", "x_apex", "y_apex")
    #: all but the clearance derived from the boxes plate, leg0..3, the target and the start
    #: (:meth:`ChairLayout.from_geometry`); optional
    scene_params = (*_P_FIELDS, "clearance_max", "planner")

    # ------------------------------------------------------------------ scenes
    def make_scene(self, W_s: float, L_s: float, cx: float, cy: float, h: float, k: int, clearance: float,
                   cross: int | None = None, clearance_max: float | None = None) -> Scene:
        """The scene of one chair [m] with leg k to fit; ``cross`` defaults to :func:`crossing_leg`.

        Does not check that the goal is reachable and free (:meth:`sample_scene` draws only such
        scenes; see :meth:`feasibility`).

        Raises:
            InvalidInputError: non-finite values, plate sizes that leave no room for the legs and
                the screw point, h or clearance outside (0, 1] / (0, 0.5] m, k or cross not 0..3.
        """
        if cross is None:
            ChairLayout.validated(W_s, L_s, cx, cy, h, k, 0, clearance)  # validate before use
            home_tip = fk(home_configuration(), _tcp())[:3, 3]
            cross = crossing_leg(W_s, L_s, cx, cy, home_tip, screw_point(W_s, L_s, cx, cy, int(k)))
        lay = ChairLayout.validated(W_s, L_s, cx, cy, h, k, cross, clearance)
        params = {"W_s": lay.W_s, "L_s": lay.L_s, "cx": lay.cx, "cy": lay.cy, "h": lay.h, "k": lay.k,
                  "cross": lay.cross, "clearance": lay.clearance, "planner": 0}
        if clearance_max is not None:
            params["clearance_max"] = float(clearance_max)
        return Scene("chair", home_configuration(), lay.target, lay.boxes(), self.tool, params)

    def layout(self, scene: Scene) -> ChairLayout:
        """The scene's :class:`ChairLayout` (raises InvalidInputError for a scene of another task)."""
        self._check_scene(scene)
        cm = scene.params.get("clearance_max")
        if cm is not None and not 0 < cm <= 0.5:
            raise SceneError("params.clearance_max", "a clearance in (0, 0.5] m", cm)
        # one plan asks for its scene's layout several times (check, edit, law, nudge, certificate):
        # kept for the last scenes, by everything of the scene it is computed from (a frozen result)
        memo = self.__dict__.setdefault("_layout_memo", {})
        key = scene_key(scene)
        lay = memo.get(key)
        if lay is None:
            lay = ChairLayout.from_scene(scene)
            if len(memo) >= 8:
                memo.pop(next(iter(memo)), None)
            memo[key] = lay
        return lay

    def goal_configuration(self, scene: Scene, drift: float = 0.0) -> np.ndarray:
        """Goal (6,) [rad]: tip at the target, tool down, by IK from the scene's start, with wrist_3 at
        the start's value plus ``drift`` [rad].

        Raises:
            UnreachableError: no IK solution on the start's branch.
        """
        self.layout(scene)
        q0 = np.asarray(scene.start, float)
        q = _ik_tip(scene.target, q0)
        if ur5_branch(q) != ur5_branch(q0):
            raise UnreachableError(f"goal IK on branch {ur5_branch(q)}, start on {ur5_branch(q0)}", scene.target)
        q[5] = q0[5] + drift
        return q

    def _apex_ok(self, lay: ChairLayout, clearance: float, seed: np.ndarray, checker: CollisionChecker) -> bool:
        x, y = lay.legs[lay.cross]
        try:
            q = _ik_tip((x, y, lay.top + clearance), seed)
        except UnreachableError:
            return False
        return ur5_branch(q) == BRANCH and checker.min_clearance(q, cap=GOAL_MARGIN).distance >= GOAL_MARGIN

    def _admit(self, W_s, L_s, cx, cy, h, k, rng) -> Scene | None:
        """A scene of this chair and leg k with a drawn clearance, or None if its goal, home or apex at
        the lowest clearance is unreachable or not clear by GOAL_MARGIN."""
        home = home_configuration()
        scene = self.make_scene(W_s, L_s, cx, cy, h, k, CLEARANCE_RANGE[0])
        checker = CollisionChecker(scene)
        if checker.min_clearance(home, cap=GOAL_MARGIN).distance < GOAL_MARGIN:
            return None
        try:
            qg = self.goal_configuration(scene)
        except UnreachableError:
            return None
        if checker.min_clearance(qg, cap=GOAL_MARGIN).distance < GOAL_MARGIN:
            return None
        lay = self.layout(scene)
        lo, hi = CLEARANCE_RANGE
        if not self._apex_ok(lay, lo, home, checker):
            return None
        if not self._apex_ok(lay, hi, home, checker):  # bisect the highest reachable clearance (1 cm)
            a, b = lo, hi
            while b - a > 0.01:
                m = (a + b) / 2
                a, b = (m, b) if self._apex_ok(lay, m, home, checker) else (a, m)
            hi = a
        c = float(rng.uniform(lo, hi))
        return self.make_scene(W_s, L_s, cx, cy, h, k, c, lay.cross, clearance_max=hi)

    def sample_scene(self, variance: str = "high", rng=None) -> Scene:
        """A scene of the high- or low-variance distribution.

        k is drawn uniformly first; then chairs are drawn (high: uniform over :data:`HIGH`; low: the
        :data:`NOMINAL` chair) until home, goal and the apex at the lowest clearance are reachable
        on :data:`BRANCH` and keep :data:`GOAL_MARGIN`; the clearance is then uniform between
        0.04 m and the highest the arm reaches above the crossed leg (at most 0.12 m).
        """
        self._check_variance(variance)
        rng = self._rng(rng)
        k = int(rng.integers(4))
        for _ in range(SCENE_DRAWS):
            if variance == "low":
                g = NOMINAL
            else:
                g = {n: float(rng.uniform(*HIGH[n])) for n in ("W_s", "L_s", "cx", "cy", "h")}
            scene = self._admit(g["W_s"], g["L_s"], g["cx"], g["cy"], g["h"], k, rng)
            if scene is not None:
                return scene
        raise EditMPError(f"no feasible {variance}-variance chair for leg {k} in {SCENE_DRAWS} draws")

    def ve(self, scene: Scene) -> np.ndarray:
        """(x_t, y_t, z_apex, x_leg, y_leg) [m], shape (5,)."""
        lay = self.layout(scene)
        x, y = lay.legs[lay.cross]
        return np.array([float(scene.target[0]), float(scene.target[1]), lay.z_apex, x, y])

    def straight_path_blocked(self, scene: Scene) -> bool:
        """Whether the straight joint path from the start to :meth:`goal_configuration` hits a link.

        Certified check (``check_path``, margin 0) of the robot without its tool (tool ``"none"``;
        the ``ee_link`` box on the flange stays) against the scene's boxes and the table.

        Raises:
            UnreachableError: the goal has no IK solution on the start's branch.
        """
        q = self.goal_configuration(scene)
        checker = CollisionChecker(scene, tool="none")
        return not checker.check_path(np.array([scene.start, q]), margin=0.0).ok

    # ------------------------------------------------------------------ movement variables
    def vm(self, tau, scene: Scene) -> np.ndarray:
        """(x7, y7, z4, x4, y4) [m], shape (..., 5), of tau (..., 8, 6)."""
        self.layout(scene)
        tau = check_tau(tau)
        P = tcp_positions(tau[..., _FEATURE_WAYPOINTS, :], _tcp())
        return _vm_of(P)

    def _check_tensor(self, tau):
        import torch

        if not isinstance(tau, torch.Tensor):
            raise InvalidInputError("tau", "a torch tensor of shape (..., 8, 6)", type(tau).__name__)
        if tuple(tau.shape[-2:]) != (8, 6):
            raise InvalidInputError("tau", "a tensor of shape (..., 8, 6)", f"shape {tuple(tau.shape)}")
        return tau

    def vm_torch(self, tau, scene: Scene):
        """Differentiable vm (..., 5) of a tensor tau (..., 8, 6)."""
        import torch

        self.layout(scene)
        tau = self._check_tensor(tau)
        P = tcp_positions_torch(tau[..., [7, 4], :], _tcp())
        return torch.stack([P[..., 0, 0], P[..., 0, 1], P[..., 1, 2], P[..., 1, 0], P[..., 1, 1]], -1)

    def edit_error(self, tau, scene: Scene) -> np.ndarray:
        """vm - ve [m], shape (..., 5)."""
        self.layout(scene)
        return self.error_from_features(self.features(check_tau(tau)), self.ve(scene))

    def edit_error_torch(self, tau, scene: Scene):
        """Differentiable vm - ve (..., 5) of a tensor tau (..., 8, 6)."""
        return self.error_from_features(self.features_torch(self._check_tensor(tau)), self.ve(scene))

    # ------------------------------------------------------------------ editing features
    def features(self, tau) -> np.ndarray:
        """Tip positions (..., 2, 3) [m] at waypoints 7 and 4."""
        return tcp_positions(check_tau(tau)[..., _FEATURE_WAYPOINTS, :], _tcp())

    def features_torch(self, tau):
        return tcp_positions_torch(tau[..., [7, 4], :], _tcp())

    def error_from_features(self, F, ve):
        """vm - ve from the tip positions F (..., 2, 3) at waypoints 7 and 4."""
        v = self.check_ve(ve)
        if isinstance(F, np.ndarray):
            return _vm_of(F) - v
        xp = _torch()
        vm = xp.stack([F[..., 0, 0], F[..., 0, 1], F[..., 1, 2], F[..., 1, 0], F[..., 1, 1]], -1)
        return vm - xp.as_tensor(v, dtype=F.dtype, device=F.device)

    def shape_residual(self, F, ve):
        """The tip's height at waypoint 7 against the plate's top, in units of 5 mm (1,)."""
        return (F[..., 0, 2:3] - PLATE_T) / 0.005

    # ------------------------------------------------------------------ success
    def success(self, tau, scene: Scene, checker: CollisionChecker | None = None) -> SuccessReport:
        """Raw success of one movement (8, 6); figures: end_error [m], tilt [rad], clearance_bound [m]."""
        self.layout(scene)
        tau = check_tau(tau)
        if tau.shape != (8, 6):
            raise InvalidInputError("tau", "one movement of shape (8, 6)", f"shape {tau.shape}")
        checker = checker or CollisionChecker(scene)
        return self._report(tau, scene, checker.check_path(tau, margin=0.0))

    def final_checks(self, q, waypoints, scene: Scene) -> SuccessReport:
        """Tip at the target and the tool vertical at the last sample of ``q`` (n, 6)."""
        self.layout(scene)
        T = fk(np.asarray(q, float)[-1], _tcp())
        end = float(np.linalg.norm(T[:3, 3] - scene.target))
        tilt = float(math.acos(float(np.clip(-T[2, 2], -1.0, 1.0))))
        checks = {"end": end <= END_TOL, "vertical": tilt <= TILT_TOL}
        reasons = {"end": f"end error {end * 1e3:.2f} mm > {END_TOL * 1e3:.0f} mm",
                   "vertical": f"tool tilted {math.degrees(tilt):.2f} deg > {math.degrees(TILT_TOL):.0f} deg at the end"}
        return SuccessReport.from_checks(checks, {"end_error": end, "tilt": tilt}, reasons)

    def _report(self, tau: np.ndarray, scene: Scene, path: PathCheck) -> SuccessReport:
        T = fk(tau[7], _tcp())
        end = float(np.linalg.norm(T[:3, 3] - scene.target))
        tilt = float(math.acos(float(np.clip(-T[2, 2], -1.0, 1.0))))
        checks = {
            "end": end <= END_TOL,
            "vertical": tilt <= TILT_TOL,
            "collision_free": bool(path.ok),
            "limits": self.limits_ok(tau),
        }
        figures = {"end_error": end, "tilt": tilt, "clearance_bound": float(path.clearance_bound),
                   "min_sample_clearance": float(path.min_sample_clearance)}
        reasons = {
            "end": f"end error {end * 1e3:.2f} mm > {END_TOL * 1e3:.0f} mm",
            "vertical": f"tool tilted {math.degrees(tilt):.2f} deg > {math.degrees(TILT_TOL):.0f} deg at the end",
            "collision_free": f"path not collision-free: {path.reason}",
            "limits": "joint limits exceeded",
        }
        return SuccessReport.from_checks(checks, figures, reasons)

    # ------------------------------------------------------------------ demonstrations
    def demonstrate_info(self, scene: Scene, rng: np.random.Generator,
                         checker: CollisionChecker | None = None) -> DemoResult:
        """Like :meth:`demonstrate`, with the method used, the attempts and the checks passed."""
        lay = self.layout(scene)
        rng = self._rng(rng)
        checker = checker or CollisionChecker(scene)
        q0 = np.array(scene.start, float)
        branch = ur5_branch(q0)
        why = []
        for n in range(HAND_ATTEMPTS):
            P, drift = self._hand_waypoints(lay, fk(q0, _tcp())[:3, 3], scene.target, rng)
            res = self._lift_and_verify(P, drift, q0, branch, scene, lay, checker)
            if isinstance(res, DemoResult):
                return DemoResult(res.tau, "hand", n + 1, res.path, res.report)
            why.append(res)
        for n in range(OMPL_ATTEMPTS):
            try:
                tau = self.ompl_path(scene, rng, checker)
            except (DemoFailed, UnreachableError) as e:
                why.append(f"OMPL: {e}")
                continue
            res = self._verify(tau, scene, checker, need_ve=False)
            if isinstance(res, DemoResult):
                return DemoResult(res.tau, "ompl", HAND_ATTEMPTS + n + 1, res.path, res.report)
            why.append(res)
        raise DemoFailed(f"no valid chair demonstration after {len(why)} attempts; last: {why[-1]}")

    def _hand_waypoints(self, lay: ChairLayout, p0: np.ndarray, target: np.ndarray, rng: np.random.Generator):
        """A person's movement: tip positions (8, 3) [m] and wrist_3 drifts (8,) [rad] from the home's."""
        A = lay.apex + np.append(rng.uniform(-0.0015, 0.0015, 2), rng.uniform(-0.0015, 0.0015))
        T = np.asarray(target, float)
        c_eff = lay.clearance + TOOL_GAP - 0.015  # vertical room of the tool body over the leg's top, less 15 mm
        slope = max(c_eff, 0.005) / LEG_REACH  # the tip may sink this much per metre away from the leg
        # 1-3: towards the crossed leg
        s = np.sort(np.array([rng.uniform(0.12, 0.35), rng.uniform(0.38, 0.62), rng.uniform(0.66, 0.90)]))
        d = A[:2] - p0[:2]
        n = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9)
        bow = rng.uniform(-0.04, 0.04)
        gamma = rng.uniform(0.3, 1.2)
        P = np.empty((8, 3))
        P[0] = p0
        for i, si in enumerate(s, start=1):
            xy = p0[:2] + si * d + bow * math.sin(math.pi * si) * n
            z = p0[2] + (A[2] - p0[2]) * si**gamma
            dist = float(np.linalg.norm(xy - A[:2]))
            P[i] = (*xy, min(A[2], max(z, A[2] - slope * dist)))
        P[4] = A
        # 6, 7: right above the target, then at it
        P[7] = T + np.append(rng.uniform(-0.001, 0.001, 2), 0.0)
        P[6] = T + np.append(rng.uniform(-0.002, 0.002, 2), rng.uniform(0.04, 0.10))
        # 5: on the way down, between above the target and a third of the way back to the crossed leg
        rho = rng.uniform(0.0, 0.35)
        xy5 = T[:2] + rho * (A[:2] - T[:2]) + rng.uniform(-0.005, 0.005, 2)
        dist5 = float(np.linalg.norm(xy5 - A[:2]))
        z_lo = max(P[6, 2] + 0.04, A[2] - slope * dist5)
        z_hi = A[2] - 0.01
        P[5] = (*xy5, z_lo + rng.uniform(0.1, 0.9) * max(z_hi - z_lo, 0.0))
        # wrist_3 drift: a random monotone share of the final drift
        w = np.concatenate([[0.0], np.cumsum(rng.dirichlet(np.full(7, 3.0)))])
        drift = rng.uniform(-DRIFT_MAX, DRIFT_MAX) * w
        drift[7] = drift[6] = drift[7]
        return P, drift

    def _tool_clear_of_legs(self, P: np.ndarray, lay: ChairLayout, n: int = 24) -> bool:
        """Cheap Cartesian test: the straight tip polyline P (8, 3) keeps the tool body over every leg's top."""
        s = np.linspace(0.0, 1.0, n)[:, None]
        pts = (P[:-1, None, :] + s * (P[1:, None, :] - P[:-1, None, :])).reshape(-1, 3)
        horiz = np.linalg.norm(pts[:, None, :2] - lay.legs[None], axis=-1)  # (m, 4)
        near = horiz < LEG_REACH + 0.005
        low = pts[:, 2] + TOOL_GAP < lay.top + 0.005
        return not np.any(near & low[:, None])

    def _lift(self, P: np.ndarray, drift: np.ndarray, q0: np.ndarray, branch) -> np.ndarray:
        """Joints (8, 6): IK of the tip positions P[1:] chained from q0, wrist_3 = q0's + drift."""
        tau = np.empty((8, 6))
        tau[0] = q0
        for i in range(1, 8):
            q = _ik_tip(P[i], tau[i - 1])
            if ur5_branch(q) != branch:
                raise UnreachableError(f"waypoint {i} left the home's IK branch", P[i])
            q[5] = q0[5] + drift[i]
            tau[i] = q
        return tau

    def _lift_and_verify(self, P, drift, q0, branch, scene, lay, checker) -> DemoResult | str:
        if not self._tool_clear_of_legs(P, lay):
            return "tool path over a leg's top"
        try:
            tau = self._lift(P, drift, q0, branch)
        except UnreachableError as e:
            return f"IK: {e}"
        return self._verify(tau, scene, checker, need_ve=True)

    def _verify(self, tau: np.ndarray, scene: Scene, checker: CollisionChecker, need_ve: bool) -> DemoResult | str:
        """A DemoResult if tau passes edit_error <= eta (if ``need_ve``), the certified check and success."""
        if need_ve:
            err = self.edit_error(tau, scene)
            if np.any(np.abs(err) > ETA):
                return f"edit error {np.round(err * 1e3, 2).tolist()} mm > eta"
        pre = self._report(tau, scene, PathCheck(True, np.inf, np.inf, (), "", 0, 0))
        if not pre.ok:
            return pre.reason
        path = checker.check_path(tau, margin=DEMO_MARGIN)
        if not path.ok:
            return f"certified check: {path.reason}"
        report = self._report(tau, scene, path)  # clear by DEMO_MARGIN implies clear at margin 0
        if not report.ok:  # pragma: no cover - implied by the checks above
            return report.reason
        tau.setflags(write=False)
        return DemoResult(tau, "", 0, path, report)

    def ompl_path(self, scene: Scene, rng: np.random.Generator, checker: CollisionChecker | None = None,
                  time_limit: float = 1.0) -> np.ndarray:
        """8 waypoints (8, 6) [rad] from OMPL RRTConnect in joint space, start to goal, seeded from ``rng``.

        The goal is :meth:`goal_configuration` with a random wrist_3 drift. Valid states keep
        :data:`PLAN_MARGIN`; the elbow and wrist_2 are bounded to the start's branch. The path is
        simplified (OMPL's shortcutting, seeded too), then resampled to 8 waypoints that keep its
        corners where it has at most 8. Raises :class:`DemoFailed` when no path is found within
        ``time_limit`` [s].
        """

        self.layout(scene)
        checker = checker or CollisionChecker(scene)
        q0 = np.array(scene.start, float)
        qg = self.goal_configuration(scene, drift=float(rng.uniform(-DRIFT_MAX, DRIFT_MAX)))
        return joint_transit(checker, q0, qg, rng, 8, PLAN_MARGIN, time_limit)

    # ------------------------------------------------------------------ post-processing
    # ------------------------------------------------------------------ the path law
    path_kind = "joint"  # the transit (waypoints 0..6) is nudged by the joint NLP; the descent is fixed

    def transit_length(self) -> int:
        return 7

    def _yaw(self, q) -> float:
        R = fk(np.asarray(q, float), _tcp())
        return math.atan2(R[1, 0], R[0, 0])

    def approach_point(self, scene: Scene) -> np.ndarray:
        """The top (3,) [m] of the straight descent: :data:`APPROACH` above the target."""
        return np.asarray(scene.target, float) + (0.0, 0.0, APPROACH)

    def law_waypoints(self, scene: Scene, waypoints) -> np.ndarray:
        """Waypoints 0..5 as given; 6 exactly :data:`APPROACH` above the target, tool vertical with
        the yaw of the given waypoint 7; 7 exactly at the target with that rotation (by IK from the
        given ones, on the start's branch)."""
        from postproc.taskpath import ik_points

        self.layout(scene)
        W = np.array(check_tau(waypoints, "waypoints"), float)
        W[0] = scene.start
        R = tool_down(self._yaw(W[7]))
        W[6:] = ik_points(R, [self.approach_point(scene), scene.target], W[6:], _tcp(), scene.start,
                          "chair waypoint")
        return W

    def exact_approach(self, scene: Scene, transit) -> np.ndarray:
        """Law waypoints (8, 6) from a nudged transit (7, 6): its last waypoint put exactly at the
        approach point (vertical, its own yaw), the goal below it. (The NLP keeps that waypoint fixed,
        ``NudgeSpec.fix_last``, so it moves by the IK's rounding only.)"""
        from postproc.taskpath import ik_points

        T = np.asarray(transit, float)
        R = tool_down(self._yaw(T[6]))
        tail = ik_points(R, [self.approach_point(scene), scene.target], [T[6], T[6]], _tcp(), scene.start,
                         "chair waypoint")
        return np.concatenate([T[:6], tail])

    def path_law(self, scene: Scene, waypoints, knots=None, via=None):
        """The transit: the joint spline through waypoints 0..6 (at ``knots``, the NLP's); then, after
        a stop, the straight vertical descent of :data:`APPROACH` onto the target. Checked on every
        sample: the descent within :data:`PATH_LINE_TOL` of the vertical line through the target and
        the tool within :data:`PATH_TILT_TOL` degrees of vertical on it; the end within
        :data:`PATH_END_TOL` of the target, vertical within :data:`PATH_TILT_TOL` degrees."""
        from postproc.taskpath import Check, Joint, Line, PathLaw

        self.layout(scene)
        W = check_tau(waypoints, "waypoints")
        R = tool_down(self._yaw(W[7]))
        line = Line([self.approach_point(scene), scene.target], R, W[6:], blend=0.0)
        down = (0.0, 0.0, -1.0)
        checks = (Check("approach_line", "polyline", PATH_LINE_TOL, 1),
                  Check("approach_tilt", "axis", PATH_TILT_TOL, 1, ref=down),
                  Check("end", "end", PATH_END_TOL, ref=scene.target),
                  Check("end_tilt", "end_axis", PATH_TILT_TOL, ref=down))
        return PathLaw((Joint(W[:7], knots), line), _tcp(), checks)

    def nudge_spec(self, scene: Scene):
        """The clearance NLP on the transit (waypoints 0..6) keeps its end exactly at the approach
        configuration (``fix_last``: the law waypoint 6, vertical, 50 mm above the target, where the
        descent starts), and 4 mm from legs, plate and table. (A tolerance on the end, then an exact
        IK after the NLP, moved the certified transit: a chair demonstration's nudged path then kept
        3.7 of the 4 mm.)

        The margin is 4 mm, not the default 10 mm: a scene is admitted when its goal configuration
        keeps :data:`GOAL_MARGIN` (5 mm), and at the goal the tool body is 10 mm above the plate by
        design.
        """
        from postproc.nlp import NudgeSpec

        self.layout(scene)
        return NudgeSpec(goal=self.approach_point(scene), goal_tolerance=1e-3, fix_last=True, margin=0.004)
