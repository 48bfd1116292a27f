"""Task ``avoid``: carrying a cube around an obstacle, through the gap behind it (docs/tasks.md, "The specification").

The gripper holds a 40 mm cube whose centre is the TCP; the tool points down with a fixed yaw
(rotation vector (pi, 0, 0) in ``base``: tool0's x along base x), the TCP moves in the plane
z = 0.025 m (tool0 at 0.125 m). Seen from above, gripper and cube cover the *footprint*, a
rectangle of half-extents (0.03 along x, 0.02 along y) around the TCP.

Scene (all in ``base``, metres):

- start: the IK configuration of S = (-0.300, -0.080) in the plane, tool down, on the branch of
  :data:`SEED` (elbow up, wrist not flipped); target: G = (x_G, y_G, 0.025).
- obstacle ``A``: 0.08 m tall on the table, y-extent W centred at y = -0.010, x from -0.260 to
  -0.300 - L (so it always spans at least -0.26..-0.30, also at L = 0);
- obstacle ``B``: 0.08 m tall, near face at x = -0.300 - L - gap, thickness ``B_T`` along x,
  y-extent ``B_W`` >= W centred at ``B_yc`` such that it covers A's y-extent;
- params: W, L, gap, x_G, y_G, B_T, B_W, B_yc.

Movement variables, on the joint path interpolated densely (:func:`~editmp.tasks.base.dense_path`,
:data:`DENSE_PER_SEGMENT` samples per segment): the *band* samples are those whose footprint
overlaps A's y-band [-0.01 - W/2, -0.01 + W/2]; every S->G path crosses the band (S's and G's
footprints lie on opposite sides of it, which :meth:`AvoidTask.make_scene` enforces). Should a
path jump over the band between two samples, the samples nearest to it count instead.

- ve = (W, L, gap, x_G, y_G);
- vm = (x7, y7, L_clear, L_reach): the TCP of waypoint 7; L_clear = min over band samples of
  -0.300 - (x + 0.03) (how far beyond x = -0.3 the footprint's near edge stays), L_reach = max over
  band samples of -0.300 - (x - 0.03) (how far the far edge reaches);
- edit_error = (x7 - x_G, y7 - y_G, max(0, L + 0.010 - L_clear), max(0, L_reach - (L + gap - 0.010))):
  editing is complete when every entry is <= eta = 5 mm, so a completed edit keeps the footprint
  at least 5 mm from A's far face and from B's near face inside the band.

Success (raw, :meth:`AvoidTask.success`): end within 10 mm of G; the certified joint path
(``CollisionChecker.check_path(margin=0)`` on the joint polyline through tau) free of
A, B, the table and self-collision; the
TCP within 5 mm of its plane and inside x in [-0.600, -0.250], y in [-0.250, 0.250] at every dense
sample; joint limits held.

Demonstrator (:meth:`AvoidTask.demonstrate`): a person's detour in the plane. The leg out from S
and the leg back to G are quadratic Bezier curves that keep the footprint below / above the band;
two waypoints E and X (and sometimes a third, M, between them) cross the band inside the corridor
between A and B. What varies: the crossing depth inside the corridor (entry and exit apart), the
y of the legs and the rounding of both corners (the Bezier control points), how many of the six
inner waypoints each leg gets, and their spacing along the curve (the speed). Every waypoint is an
IK solution seeded from the previous one, on the start's branch. After a first lift to joints the
crossing waypoints are shifted along x so that the *joint-interpolated* crossing stays in the
corridor (joint interpolation moves the TCP on arcs about the base: a crossing in y bulges outward
by 4-9 mm). Each candidate must pass the cheap checks (edit error, plane, workspace) and then the
certified path check with margin :data:`~editmp.tasks.base.DEMO_MARGIN`; after
:data:`HAND_ATTEMPTS` failed shapes OMPL (RRTConnect in the TCP plane, footprint against the
inflated boxes, seeded from the generator) finds a path, which is resampled to 8 waypoints
(keeping its corners), lifted and verified the same way.

Changes from the specification
---------------------
- gap range [0.08, 0.12] instead of [0.06, 0.12]: the footprint is 0.06 m long in x, so a gap of
  0.06 m leaves no clearance at all, and with the 10 mm clearance target of edit_error on both sides
  (complete at >= 5 mm) a gap of 0.08 m is the smallest with an error-free crossing.
  Nominal (0.05, 0.08, 0.09) unchanged.
- B's size is not fixed by the specification: nominal thickness 0.04 m and y-extent 0.10 m centred at
  y = -0.010; high variance: thickness in [0.03, 0.08], y-extent W + [0, 0.10], centre shifted so
  that B still covers A's y-extent.
- The plane check stays dense at 5 mm. Measured: a 0.25 m radial move between two waypoints lifts
  the TCP by 14 mm under joint interpolation (a 0.10 m one by 3 mm; tangential moves stay in the
  plane), so the demonstrator keeps segments that move radially below :data:`SEG_MAX` (0.11 m).
  Over 200 demonstrations (100 per variance) the dense plane deviation was at most 4.6 mm
  (median 1.6-1.8 mm), always upwards (lowest -0.0001 mm): the cube never dips towards the table.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from safety import (
    TOOL_DOWN_ROTVEC,
    Box,
    CollisionChecker,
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
    rotvec_to_matrix,
    ur5_branch,
)

from .planning import resample_keep_corners, rrt_connect
from .base import (DEMO_MARGIN, ETA, DemoFailed, DemoResult, SuccessReport, Task, _torch, check_tau, dense_path,
                   dense_path_torch, scene_key)

__all__ = ["AvoidTask", "AvoidLayout", "PLANE_Z", "START_XY", "FOOTPRINT", "WORKSPACE",
           "HIGH", "NOMINAL", "SEED"]

PLANE_Z = 0.025  # TCP plane [m]
START_XY = (-0.300, -0.080)  # S [m]
FOOTPRINT = (0.030, 0.020)  # half-extents of gripper + cube seen from above, along base x and y [m]
A_Y = -0.010  # y of A's centre line [m]
A_NEAR_X = -0.260  # x of A's near face [m]
EDGE_X = -0.300  # x beyond which L, L_clear, L_reach are measured [m]
OBSTACLE_H = 0.08  # height of A and B [m]
CLEAR = 0.010  # clearance that edit_error asks of the footprint to A and B in the band [m]
END_TOL = 0.010  # success: end within this distance of G [m]
PLANE_TOL = 0.005  # success: TCP within this distance of its plane [m]
WORKSPACE = {"x": (-0.600, -0.250), "y": (-0.250, 0.250)}
HIGH = {"W": (0.02, 0.08), "L": (0.00, 0.18), "gap": (0.08, 0.12), "x_G": (-0.320, -0.280),
        "y_G": (0.060, 0.100), "B_T": (0.03, 0.08), "B_extra": (0.00, 0.10)}
NOMINAL = {"W": 0.05, "L": 0.08, "gap": 0.09, "B_T": 0.04, "B_W": 0.10, "B_yc": A_Y}
#: IK seed of the start (and branch of every scene): elbow up, wrist not flipped, branch (1, 1, -1).
SEED = np.array([-0.099, -1.694, 2.579, -2.456, -1.571, 1.472])
DENSE_PER_SEGMENT = 16  # samples per segment of the dense joint path used by vm and success
SEG_MAX = 0.11  # the demonstrator's longest planned segment [m] (joint interpolation lifts the TCP)
HAND_ATTEMPTS = 8  # hand-built shapes tried before OMPL
OMPL_ATTEMPTS = 3
_P_FIELDS = ("W", "L", "gap", "x_G", "y_G", "B_T", "B_W", "B_yc")
GEOMETRY_TOL = 0.001  # params that repeat the geometry must agree with it this well [m]
#: the path law: corner blends leave the polyline by at most PATH_BLEND [m]; checks on every sample
#: of a plan [m] / [deg] (docs/tasks.md, "Path laws")
PATH_BLEND, PATH_BLEND_MAX = 0.001, 0.010
PATH_HEIGHT_TOL, PATH_TILT_TOL, PATH_END_TOL = 0.001, 2.0, 0.0005


@functools.lru_cache(maxsize=1)
def _down() -> np.ndarray:
    R = rotvec_to_matrix(TOOL_DOWN_ROTVEC)
    R.setflags(write=False)
    return R


@functools.lru_cache(maxsize=1)
def _tcp() -> np.ndarray:
    T = np.array(get_tool("gripper_cube").tcp, float)
    T.setflags(write=False)
    return T


def _ik_xy(x: float, y: float, seed: np.ndarray) -> np.ndarray:
    """Joint configuration (6,) with the TCP at (x, y, PLANE_Z), tool down, from ``seed``."""
    return ik(pose(_down(), (x, y, PLANE_Z)), seed, tcp=_tcp())


@functools.lru_cache(maxsize=1)
def _start_q() -> np.ndarray:
    q = _ik_xy(*START_XY, SEED)
    q.setflags(write=False)
    return q


@dataclass(frozen=True)
class AvoidLayout:
    """The geometry of one ``avoid`` scene, from its params [m].

    Derived: ``xa`` = A's far face x, ``xb`` = B's near face x; ``band`` = the TCP y-interval in
    which the footprint overlaps A's y-band; ``corridor`` = the TCP x-interval inside the band that
    keeps the footprint :data:`CLEAR` from A and from B (empty, lo > hi, when gap < 0.08).
    """

    W: float
    L: float
    gap: float
    x_G: float
    y_G: float
    B_T: float
    B_W: float
    B_yc: float

    @classmethod
    def from_scene(cls, scene: Scene) -> "AvoidLayout":
        """The layout from the scene's geometry (:meth:`from_geometry`); ``params``, where given,
        must agree with it within :data:`GEOMETRY_TOL` (else :class:`~safety.SceneError` names both)."""
        lay = cls.from_geometry(scene)
        for k in _P_FIELDS:
            if k in scene.params:
                v, d = float(scene.params[k]), getattr(lay, k)
                if abs(v - d) > GEOMETRY_TOL:
                    raise SceneError(f"params.{k}", f"{d:.4f} (what the scene's geometry gives, within "
                                                    f"{GEOMETRY_TOL * 1e3:.0f} mm) or nothing", v)
        return lay

    @classmethod
    def from_geometry(cls, scene: Scene) -> "AvoidLayout":
        """The layout derived from the scene's boxes ``A`` and ``B`` (by name: the task's own; any
        other box is an extra obstacle) and its target.

        A must stand axis-aligned with its y-centre on the task's line y = -0.010 (the corridor the
        generator learned: S and G lie on either side of it); W is its y-size, L how far its far face
        reaches beyond x = -0.300. B must be axis-aligned behind A: gap = A's far face - B's near
        face > 0, B_T, B_W, B_yc its x-size, y-size and y-centre. The target must lie in the carrying
        plane z = 0.025 m (x_G, y_G: its x, y). Tolerance :data:`GEOMETRY_TOL`.

        Raises:
            SceneError: a missing box, a box turned or off the task's line, B not behind A, a target
                off the plane (naming the field, what was expected and what came).
        """
        boxes = {b.name: b for b in scene.obstacles}
        for name, what in (("A", "the obstacle between start and goal"), ("B", "the obstacle behind A")):
            if name not in boxes:
                raise SceneError("obstacles", f"a box named {name!r} ({what}; the avoid task's own boxes are "
                                              f"found by name)", [b.name for b in scene.obstacles])
        A, B = boxes["A"], boxes["B"]
        for name, b in (("A", A), ("B", B)):
            if max(map(abs, b.rpy.tolist())) > 1e-6:  # np.abs(b.rpy).max() > 1e-6, on Python floats
                raise SceneError(f"obstacles.{name}.rpy", "[0, 0, 0] (the task's boxes are axis-aligned)",
                                 b.rpy.tolist())
        if abs(A.center[1] - A_Y) > GEOMETRY_TOL:
            raise SceneError("obstacles.A.center[1]", f"{A_Y} (A centred on the task's line between S and G)",
                             float(A.center[1]))
        xa = float(A.center[0] - A.size[0] / 2)
        xb = float(B.center[0] + B.size[0] / 2)
        if not xb < xa:
            raise SceneError("obstacles.B", f"a box behind A (its near face x < A's far face x = {xa:.4f})", xb)
        if abs(scene.target[2] - PLANE_Z) > GEOMETRY_TOL:
            raise SceneError("target[2]", f"{PLANE_Z} (the carrying plane)", float(scene.target[2]))
        T = fk(np.asarray(scene.start, float), _tcp())
        tilt = math.degrees(math.acos(float(np.clip(-T[2, 2], -1.0, 1.0))))
        if abs(T[2, 3] - PLANE_Z) > GEOMETRY_TOL or tilt > PATH_TILT_TOL:
            raise SceneError("start", f"a configuration with the cube in the carrying plane z = {PLANE_Z} m "
                                      f"(within {GEOMETRY_TOL * 1e3:.0f} mm) and the tool down (within "
                                      f"{PATH_TILT_TOL:g} deg)", f"TCP z = {T[2, 3]:.4f} m, tilt {tilt:.2f} deg")
        return cls(W=float(A.size[1]), L=EDGE_X - xa, gap=xa - xb, x_G=float(scene.target[0]),
                   y_G=float(scene.target[1]), B_T=float(B.size[0]), B_W=float(B.size[1]), B_yc=float(B.center[1]))

    @property
    def xa(self) -> float:
        return EDGE_X - self.L

    @property
    def xb(self) -> float:
        return EDGE_X - self.L - self.gap

    @property
    def band(self) -> tuple[float, float]:
        return A_Y - self.W / 2 - FOOTPRINT[1], A_Y + self.W / 2 + FOOTPRINT[1]

    @property
    def corridor(self) -> tuple[float, float]:
        return self.xb + FOOTPRINT[0] + CLEAR, self.xa - FOOTPRINT[0] - CLEAR

    def boxes(self) -> tuple[Box, Box]:
        """Obstacles A and B."""
        a = Box("A", [(A_NEAR_X + self.xa) / 2, A_Y, OBSTACLE_H / 2], [A_NEAR_X - self.xa, self.W, OBSTACLE_H])
        b = Box("B", [self.xb - self.B_T / 2, self.B_yc, OBSTACLE_H / 2], [self.B_T, self.B_W, OBSTACLE_H])
        return a, b

    def footprint_clearance(self, xy: np.ndarray) -> np.ndarray:
        """Planar distance (...,) [m] of the footprint at TCP positions xy (..., 2) to A and B (< 0: overlap)."""
        xy = np.asarray(xy, float)
        out = np.full(xy.shape[:-1], np.inf)
        for bx in self.boxes():
            lo = bx.center[:2] - bx.size[:2] / 2 - FOOTPRINT
            hi = bx.center[:2] + bx.size[:2] / 2 + FOOTPRINT
            d = np.maximum(lo - xy, xy - hi)
            outside = np.sqrt(np.square(np.maximum(d, 0)).sum(-1))
            out = np.minimum(out, np.where(d.max(-1) > 0, outside, d.max(-1)))
        return out


def _band_mask_np(y: np.ndarray, yl: float, yh: float) -> np.ndarray:
    """``AvoidTask._band_mask(y, yl, yh, np)`` for y (..., n), from cheaper comparisons.

    The footprint's distance to the band, max(yl - y, y - yh, 0), is 0 exactly where yl <= y <= yh
    (a rounded difference of two floats is <= 0 exactly where the exact one is), so in a row with
    a sample inside the band the mask (distance <= its row minimum, 0) is that comparison; only the
    rows with none (the nearest samples stand in) and any y that is NaN (which makes its row's
    minimum NaN and its mask empty) take the distances themselves.
    """
    m = y >= yl
    m &= y <= yh
    lost = ~m.any(-1)  # rows (...,) with no sample in the band
    if np.isnan(y).any():
        lost = True  # every row as _band_mask does it
    if lost is True or lost.any():
        yy = y if lost is True or m.ndim == 1 else y[lost]
        mm = AvoidTask._band_mask(yy, yl, yh, np)
        if yy is y:
            return mm
        m[lost] = mm
    return m


def _bezier_points(p0, k, p1, fracs: np.ndarray, n: int = 256) -> tuple[np.ndarray, float]:
    """Points (len(fracs), 2) at arc-length fractions of the quadratic Bezier p0-k-p1, and its length."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    c = (1 - t) ** 2 * p0 + 2 * (1 - t) * t * k + t**2 * p1
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    total = float(s[-1])
    q = np.asarray(fracs) * total
    return np.stack([np.interp(q, s, c[:, 0]), np.interp(q, s, c[:, 1])], axis=1), total


class AvoidTask(Task):
    """Planar obstacle avoidance with the gripper and cube (see the module docstring)."""

    name = "avoid"
    edit_candidates = 4  # as many raw successes as 8 at a lower cost (docs/design_notes.md)
    tool = "gripper_cube"
    ve_names = ("W", "L", "gap", "x_G", "y_G")
    vm_names = ("x7", "y7", "L_clear", "L_reach")
    err_names = ("x_end", "y_end", "clear_A", "clear_B")
    #: all derived from the boxes A, B and the target (:meth:`AvoidLayout.from_geometry`); optional
    scene_params = (*_P_FIELDS, "planner")

    # ------------------------------------------------------------------ scenes
    def make_scene(self, W: float, L: float, gap: float, x_G: float, y_G: float, B_T: float = NOMINAL["B_T"],
                   B_W: float | None = None, B_yc: float = A_Y) -> Scene:
        """The scene of one layout [m]; ``B_W`` defaults to max(W, 0.10).

        Raises:
            InvalidInputError: non-finite or non-positive sizes, gap <= 0.06 (the footprint's
                length), B not covering A's y-extent, a goal outside the workspace, or start / goal
                footprints not clear of A and B or not on opposite sides of A's band.
        """
        B_W = max(W, NOMINAL["B_W"]) if B_W is None else B_W
        vals = {"W": W, "L": L, "gap": gap, "x_G": x_G, "y_G": y_G, "B_T": B_T, "B_W": B_W, "B_yc": B_yc}
        for k, v in vals.items():
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
                raise InvalidInputError(f"params.{k}", "a finite number", v)
        vals = {k: float(v) for k, v in vals.items()}
        if vals["W"] <= 0 or vals["B_T"] <= 0 or vals["L"] < 0:
            raise InvalidInputError("params", "W > 0, B_T > 0, L >= 0", vals)
        if vals["gap"] <= 2 * FOOTPRINT[0]:
            raise InvalidInputError("params.gap", f"a gap > {2 * FOOTPRINT[0]} m (the footprint's length)", gap)
        lay = AvoidLayout(**vals)
        if lay.B_yc - lay.B_W / 2 > A_Y - lay.W / 2 + 1e-12 or lay.B_yc + lay.B_W / 2 < A_Y + lay.W / 2 - 1e-12:
            raise InvalidInputError("params.B_W/B_yc", "B's y-extent covering A's", vals)
        (xl, xh), (yl, yh) = WORKSPACE["x"], WORKSPACE["y"]
        if not (xl <= x_G <= xh and yl <= y_G <= yh):
            raise InvalidInputError("params.x_G/y_G", f"a goal inside x {WORKSPACE['x']}, y {WORKSPACE['y']}",
                                    (x_G, y_G))
        band = lay.band
        if not (START_XY[1] < band[0] and lay.y_G > band[1]):
            raise InvalidInputError("params.W/y_G", "start and goal footprints on opposite sides of A's band",
                                    {"W": W, "y_G": y_G})
        ends = lay.footprint_clearance(np.array([START_XY, (x_G, y_G)]))
        if np.any(ends <= 0):
            raise InvalidInputError("params", "start and goal footprints clear of A and B", vals)
        return Scene("avoid", _start_q(), (x_G, y_G, PLANE_Z), lay.boxes(), self.tool, vals)

    def sample_scene(self, variance: str = "high", rng=None) -> Scene:
        """A scene of the high- or low-variance distribution (see the module docstring)."""
        self._check_variance(variance)
        rng = self._rng(rng)
        x_G, y_G = rng.uniform(*HIGH["x_G"]), rng.uniform(*HIGH["y_G"])
        if variance == "low":
            return self.make_scene(NOMINAL["W"], NOMINAL["L"], NOMINAL["gap"], x_G, y_G,
                                   NOMINAL["B_T"], NOMINAL["B_W"], NOMINAL["B_yc"])
        W, L, gap = rng.uniform(*HIGH["W"]), rng.uniform(*HIGH["L"]), rng.uniform(*HIGH["gap"])
        B_T = rng.uniform(*HIGH["B_T"])
        B_W = W + rng.uniform(*HIGH["B_extra"])
        B_yc = A_Y + rng.uniform(-0.5, 0.5) * (B_W - W)
        return self.make_scene(W, L, gap, x_G, y_G, B_T, B_W, B_yc)

    def layout(self, scene: Scene) -> AvoidLayout:
        """The scene's :class:`AvoidLayout` (raises InvalidInputError for a scene of another task)."""
        self._check_scene(scene)
        return self._memo(scene)["layout"]

    def _memo(self, scene: Scene) -> dict:
        """What the task derives from a checked scene ("layout"; "spec", once :meth:`nudge_spec` asked):
        one plan asks for them several times (check, edit, law, nudge, blends). Kept for the last
        scenes, by everything of the scene they are computed from (:func:`~editmp.tasks.base.scene_key`:
        a scene whose params dict was written to is another scene); frozen values."""
        memo = self.__dict__.setdefault("_scene_memo", {})
        key = scene_key(scene)
        entry = memo.get(key)
        if entry is None:
            entry = {"layout": AvoidLayout.from_scene(scene)}  # raises for a bad scene: nothing kept
            if len(memo) >= 8:
                memo.pop(next(iter(memo)), None)
            memo[key] = entry
        return entry

    def ve(self, scene: Scene) -> np.ndarray:
        """(W, L, gap, x_G, y_G) [m]."""
        g = self.layout(scene)
        return np.array([g.W, g.L, g.gap, g.x_G, g.y_G])

    # ------------------------------------------------------------------ movement variables
    def _tcp_dense(self, tau: np.ndarray) -> np.ndarray:
        """TCP positions (..., 7 * DENSE_PER_SEGMENT + 1, 3) [m] along the dense joint path.

        Those of the last single movement (8, 6) are kept (by its bytes): an edit's result is asked
        for its features, then for its vm. Each call gets its own array (a copy in the same layout)."""
        one = type(tau) is np.ndarray and tau.ndim == 2 and tau.dtype == np.float64 and tau.flags.c_contiguous
        if one:
            key = (tau.shape, tau.tobytes())
            hit = self.__dict__.get("_dense_memo")
            if hit is not None and hit[0] == key:
                return np.copy(hit[1], order="K")
        P = tcp_positions(dense_path(tau, DENSE_PER_SEGMENT), _tcp())
        if one:
            self.__dict__["_dense_memo"] = (key, np.copy(P, order="K"))
        return P

    @staticmethod
    def _band_mask(y, yl: float, yh: float, xp):
        """Samples (..., n) whose footprint overlaps the band, or the nearest ones if none does."""
        dist = xp.clip(xp.maximum(yl - y, y - yh), 0, None) if xp is np else (
            xp.maximum(yl - y, y - yh).clamp(min=0))
        if xp is np:
            return dist <= dist.min(-1, keepdims=True)
        return dist <= dist.amin(-1, keepdim=True)

    def vm(self, tau, scene: Scene) -> np.ndarray:
        """(x7, y7, L_clear, L_reach) [m], shape (..., 4), of tau (..., 8, 6)."""
        g = self.layout(scene)
        P = self._tcp_dense(check_tau(tau))
        x, y = P[..., 0], P[..., 1]
        m = self._band_mask(y, *g.band, np)
        l_clear = np.where(m, EDGE_X - (x + FOOTPRINT[0]), np.inf).min(-1)
        l_reach = np.where(m, EDGE_X - (x - FOOTPRINT[0]), -np.inf).max(-1)
        return np.stack([P[..., -1, 0], P[..., -1, 1], l_clear, l_reach], -1)

    def _check_tensor(self, tau):
        import torch

        if not isinstance(tau, torch.Tensor):
            raise InvalidInputError("tau", "a torch tensor of shape (..., 8, 6)", type(tau).__name__)
        if tuple(tau.shape[-2:]) != (8, 6):
            raise InvalidInputError("tau", "a tensor of shape (..., 8, 6)", f"shape {tuple(tau.shape)}")
        return tau

    def vm_torch(self, tau, scene: Scene):
        """Differentiable vm (..., 4) of a tensor tau (..., 8, 6) (hard band mask, min / max over it)."""
        import torch

        g = self.layout(scene)
        tau = self._check_tensor(tau)
        P = tcp_positions_torch(dense_path_torch(tau, DENSE_PER_SEGMENT), _tcp())
        x, y = P[..., 0], P[..., 1]
        with torch.no_grad():
            m = self._band_mask(y.detach(), *g.band, torch)
        inf = torch.tensor(float("inf"), dtype=tau.dtype, device=tau.device)
        l_clear = torch.where(m, EDGE_X - (x + FOOTPRINT[0]), inf).amin(-1)
        l_reach = torch.where(m, EDGE_X - (x - FOOTPRINT[0]), -inf).amax(-1)
        return torch.stack([P[..., -1, 0], P[..., -1, 1], l_clear, l_reach], -1)

    def edit_error(self, tau, scene: Scene) -> np.ndarray:
        """(x7 - x_G, y7 - y_G, max(0, L + 0.01 - L_clear), max(0, L_reach - (L + gap - 0.01))) [m], (..., 4)."""
        return self.error_from_features(self.features(check_tau(tau)), self.ve(scene))

    def edit_error_torch(self, tau, scene: Scene):
        """Differentiable :meth:`edit_error` (..., 4) of a tensor tau (..., 8, 6)."""
        return self.error_from_features(self.features_torch(self._check_tensor(tau)), self.ve(scene))

    # ------------------------------------------------------------------ editing features
    def features(self, tau) -> np.ndarray:
        """TCP positions (..., 7 * DENSE_PER_SEGMENT + 1, 3) [m] along the dense joint path."""
        return self._tcp_dense(check_tau(tau))

    def features_torch(self, tau):
        return tcp_positions_torch(dense_path_torch(tau, DENSE_PER_SEGMENT), _tcp())

    def error_from_features(self, F, ve):
        """:meth:`edit_error` from features F (..., 113, 3) and ve = (W, L, gap, x_G, y_G) (numpy or torch)."""
        W, L, gap, x_G, y_G = self.check_ve(ve).tolist()
        xp = np if isinstance(F, np.ndarray) else _torch()
        x, y = F[..., 0], F[..., 1]
        yl, yh = A_Y - W / 2 - FOOTPRINT[1], A_Y + W / 2 + FOOTPRINT[1]
        if xp is np:
            # the band mask as _band_mask gives it, from contiguous copies of the coordinates
            x, y = np.ascontiguousarray(x), np.ascontiguousarray(y)
            m = _band_mask_np(y, yl, yh)
            # EDGE_X - (x + f) falls as x grows (rounding is monotone): its minimum over the band is
            # at the largest x there, and likewise the maximum of EDGE_X - (x - f) at the smallest,
            # so both are the same values as the terms' own minimum and maximum
            x_hi = x.max(-1, where=m, initial=-np.inf)  # np.max's reduction, without its wrapper
            x_lo = x.min(-1, where=m, initial=np.inf)
            l_clear, l_reach = EDGE_X - (x_hi + FOOTPRINT[0]), EDGE_X - (x_lo - FOOTPRINT[0])
            cols = (x[..., -1] - x_G, y[..., -1] - y_G, np.maximum(0.0, L + CLEAR - l_clear),
                    np.maximum(0.0, l_reach - (L + gap - CLEAR)))
            out = np.empty(x.shape[:-1] + (4,), np.result_type(*cols))  # np.stack(cols, -1), cheaper
            out[..., 0], out[..., 1], out[..., 2], out[..., 3] = cols
            return out
        else:
            torch = xp
            with torch.no_grad():
                m = self._band_mask(y.detach(), yl, yh, torch)
            inf = torch.tensor(float("inf"), dtype=F.dtype, device=F.device)
            l_clear = torch.where(m, EDGE_X - (x + FOOTPRINT[0]), inf).amin(-1)
            l_reach = torch.where(m, EDGE_X - (x - FOOTPRINT[0]), -inf).amax(-1)
            c_a, c_b = (L + CLEAR - l_clear).clamp(min=0), (l_reach - (L + gap - CLEAR)).clamp(min=0)
        return xp.stack([x[..., -1] - x_G, y[..., -1] - y_G, c_a, c_b], -1)

    def shape_residual(self, F, ve):
        """TCP height off its plane at every 4th dense sample, in units of 2.5 mm (29,).

        Tighter than the 5 mm of success: the cube's underside is 5 mm above the table.
        """
        r = F[..., ::4, 2] - PLANE_Z
        if isinstance(r, np.ndarray):
            r /= 0.0025  # in place: the same quotient, one temporary fewer
            return r
        return r / 0.0025

    def score_lower_bound(self, F, ve, target: float) -> np.ndarray:
        """max(|x_end - x_G|, |y_end - y_G|) / target: the end-point part of the editing errors."""
        *_, x_G, y_G = (float(v) for v in self.check_ve(ve))
        return np.maximum(np.abs(F[:, -1, 0] - x_G), np.abs(F[:, -1, 1] - y_G)) / target

    def vm_target(self, ve) -> np.ndarray:
        """vm with the most slack for ve: the end at G, the footprint centred in the corridor."""
        W, L, gap, x_G, y_G = self.check_ve(ve)
        l_clear = L + (gap - 2 * FOOTPRINT[0]) / 2
        return np.array([x_G, y_G, l_clear, l_clear + 2 * FOOTPRINT[0]])

    # ------------------------------------------------------------------ success
    def success(self, tau, scene: Scene, checker: CollisionChecker | None = None) -> SuccessReport:
        """Raw success of one movement (8, 6) (see the module docstring); figures in metres."""
        self.layout(scene)
        tau = check_tau(tau)
        if tau.shape != (8, 6):
            raise InvalidInputError("tau", "one movement of shape (8, 6)", f"shape {tau.shape}")
        checker = checker or CollisionChecker(scene)
        # the joint polyline through tau, handed over densely sampled: the same path, certified faster
        return self._report(tau, scene, checker.check_path(tau, margin=0.0))

    def final_checks(self, q, waypoints, scene: Scene) -> SuccessReport:
        """End at G, TCP in its plane and inside the workspace at every sample of ``q`` (n, 6)."""
        self.layout(scene)
        P = tcp_positions(np.asarray(q, float), _tcp())
        end = float(np.linalg.norm(P[-1] - scene.target))
        plane = float(np.abs(P[:, 2] - PLANE_Z).max())
        (xl, xh), (yl, yh) = WORKSPACE["x"], WORKSPACE["y"]
        out = float(max(xl - P[:, 0].min(), P[:, 0].max() - xh, yl - P[:, 1].min(), P[:, 1].max() - yh, 0.0))
        checks = {"end": end <= END_TOL, "plane": plane <= PLANE_TOL, "workspace": out == 0.0}
        reasons = {"end": f"end error {end * 1e3:.2f} mm > {END_TOL * 1e3:.0f} mm",
                   "plane": f"TCP {plane * 1e3:.2f} mm off its plane (> {PLANE_TOL * 1e3:.0f} mm) between samples",
                   "workspace": f"TCP {out * 1e3:.2f} mm outside the workspace"}
        return SuccessReport.from_checks(checks, {"end_error": end, "plane_dev": plane, "workspace_excess": out},
                                         reasons)

    def _report(self, tau: np.ndarray, scene: Scene, path: PathCheck, P: np.ndarray | None = None) -> SuccessReport:
        P = self._tcp_dense(tau) if P is None else P
        end = float(np.linalg.norm(P[-1] - scene.target))
        dev = np.abs(P[:, 2] - PLANE_Z)
        plane, plane_wp = float(dev.max()), float(dev[::DENSE_PER_SEGMENT].max())
        (xl, xh), (yl, yh) = WORKSPACE["x"], WORKSPACE["y"]
        out = float(max(xl - P[:, 0].min(), P[:, 0].max() - xh, yl - P[:, 1].min(), P[:, 1].max() - yh, 0.0))
        checks = {
            "end": end <= END_TOL,
            "collision_free": bool(path.ok),
            "plane": plane <= PLANE_TOL,
            "workspace": out == 0.0,
            "limits": self.limits_ok(tau),
        }
        figures = {"end_error": end, "clearance_bound": float(path.clearance_bound), "plane_dev": plane,
                   "plane_dev_waypoints": plane_wp, "workspace_excess": out}
        reasons = {
            "end": f"end error {end * 1e3:.2f} mm > {END_TOL * 1e3:.0f} mm",
            "collision_free": f"path not collision-free: {path.reason}",
            "plane": f"TCP {plane * 1e3:.2f} mm off its plane (> {PLANE_TOL * 1e3:.0f} mm)",
            "workspace": f"TCP {out * 1e3:.2f} mm outside the workspace",
            "limits": "joint limits exceeded",
        }
        return SuccessReport.from_checks(checks, figures, reasons)

    # ------------------------------------------------------------------ demonstrations
    def demonstrate_info(self, scene: Scene, rng: np.random.Generator, checker: CollisionChecker | None = None,
                         hand_attempts: int = HAND_ATTEMPTS) -> DemoResult:
        """Like :meth:`demonstrate`, with the method used, the attempts and the checks passed.

        ``hand_attempts``: hand-built shapes to try before OMPL (0: OMPL only).
        """
        g = self.layout(scene)
        rng = self._rng(rng)
        checker = checker or CollisionChecker(scene)
        q0 = np.array(scene.start, float)
        s_xy = fk(q0, _tcp())[:2, 3]
        branch = ur5_branch(q0)
        why = []
        for k in range(hand_attempts):
            xy, cross = self._hand_waypoints(g, s_xy, rng)
            res = self._lift_and_verify(xy, cross, q0, branch, scene, g, checker)
            if isinstance(res, DemoResult):
                return DemoResult(res.tau, "hand", k + 1, res.path, res.report)
            why.append(res)
        for k in range(OMPL_ATTEMPTS):
            try:
                xy = self.ompl_waypoints(g, s_xy, rng)
            except DemoFailed as e:
                why.append(str(e))
                continue
            cross = [i for i in range(1, 7) if xy[i, 0] < g.xa - FOOTPRINT[0]]  # waypoints beyond A
            res = self._lift_and_verify(xy, cross, q0, branch, scene, g, checker)
            if isinstance(res, DemoResult):
                return DemoResult(res.tau, "ompl", hand_attempts + k + 1, res.path, res.report)
            why.append(res)
        raise DemoFailed(f"no valid avoid demonstration after {len(why)} attempts; last: {why[-1]}")

    def _hand_waypoints(self, g: AvoidLayout, s_xy: np.ndarray, rng: np.random.Generator):
        """A person's detour: waypoints (8, 2) in the plane [m] and the indices of the crossing points."""
        c_lo, c_hi = g.corridor
        mid, half = (c_lo + c_hi) / 2, max(0.0, (c_hi - c_lo) / 2)
        yl, yh = g.band
        G = np.array([g.x_G, g.y_G])
        x_e, x_x = mid + half * rng.uniform(-1, 1, 2)
        E = np.array([x_e, yl - rng.uniform(0.010, 0.030)])
        X = np.array([x_x, yh + rng.uniform(0.010, 0.030)])
        # corner rounding and leg heights: the Bezier control points stay below / above the band
        a1, a2 = rng.uniform(0.0, 0.5, 2)
        K1 = np.array([E[0] + a1 * (s_xy[0] - E[0]),
                       rng.uniform(min(s_xy[1], E[1]) - 0.025, max(s_xy[1], E[1]))])
        K2 = np.array([X[0] + a2 * (G[0] - X[0]),
                       rng.uniform(min(X[1], G[1]), max(X[1], G[1]) + 0.025)])
        _, len1 = _bezier_points(s_xy, K1, E, np.zeros(1))
        _, len2 = _bezier_points(X, K2, G, np.zeros(1))
        need1 = max(1, math.ceil(len1 / SEG_MAX) - 1)
        need2 = max(1, math.ceil(len2 / SEG_MAX) - 1)
        free = 4 - need1 - need2
        if free < 0:  # legs longer than SEG_MAX allows: share the points by length
            n1 = int(np.clip(round(4 * len1 / (len1 + len2)), 1, 3))
            n2, n_mid = 4 - n1, 0
        else:
            n_mid = int(free >= 1 and rng.uniform() < 0.35)
            extra = free - n_mid
            e1 = int(rng.integers(0, extra + 1))
            n1, n2 = need1 + e1, need2 + extra - e1
        # spacing along each leg (the speed): Dirichlet fractions, redrawn if a chord gets too long
        for _ in range(20):
            f1 = np.cumsum(rng.dirichlet(np.full(n1 + 1, 4.0)))[:-1]
            f2 = np.cumsum(rng.dirichlet(np.full(n2 + 1, 4.0)))[:-1]
            leg1, _ = _bezier_points(s_xy, K1, E, f1)
            leg2, _ = _bezier_points(X, K2, G, f2)
            mids = [np.array([mid + half * rng.uniform(-1, 1), (E[1] + X[1]) / 2 + rng.uniform(-0.01, 0.01)])] \
                if n_mid else []
            xy = np.vstack([s_xy, leg1, E, *mids, X, leg2, G])
            if np.linalg.norm(np.diff(xy, axis=0), axis=1).max() <= 1.15 * SEG_MAX:
                break
        i_e = 1 + n1
        cross = list(range(i_e, i_e + 2 + n_mid))
        return xy, cross

    def _lift(self, xy: np.ndarray, q0: np.ndarray, branch) -> np.ndarray:
        """IK of waypoints 1..7 (xy (8, 2)) chained from q0; raises UnreachableError off the branch."""
        tau = np.empty((8, 6))
        tau[0] = q0
        for i in range(1, 8):
            tau[i] = _ik_xy(xy[i, 0], xy[i, 1], tau[i - 1])
            if ur5_branch(tau[i]) != branch:
                raise UnreachableError(f"waypoint {i} left the start's IK branch", xy[i])
        return tau

    def _lift_and_verify(self, xy, cross, q0, branch, scene, g: AvoidLayout, checker) -> DemoResult | str:
        """Lift xy to joints (correcting the crossing for joint interpolation) and verify; a reason if not."""
        yl, yh = g.band
        c_lo, c_hi = g.corridor
        slack = ETA - 0.001  # aim 1 mm inside the editing tolerance
        xy = np.array(xy, float)
        try:
            tau = self._lift(xy, q0, branch)
            for _ in range(2 if cross else 0):
                P = self._tcp_dense(tau)
                m = self._band_mask(P[:, 1], yl, yh, np)
                r0, r1 = P[m, 0].min(), P[m, 0].max()
                lo, hi = c_lo - slack, c_hi + slack
                if r0 >= lo and r1 <= hi:
                    break
                if r1 - r0 > hi - lo:
                    shift = (lo + hi) / 2 - (r0 + r1) / 2
                else:
                    shift = (lo - r0) if r0 < lo else (hi - r1)
                xy[cross, 0] += shift
                tau = self._lift(xy, q0, branch)
        except UnreachableError as e:
            return f"IK: {e}"
        P = self._tcp_dense(tau)
        err = self.edit_error(tau, scene)
        if np.any(np.abs(err) > ETA):
            return f"edit error {np.round(err * 1e3, 2).tolist()} mm > eta"
        pre = self._report(tau, scene, PathCheck(True, np.inf, np.inf, (), "", 0, 0), P)
        if not pre.ok:
            return pre.reason
        # the same polyline, sampled densely first: cheaper to certify (batched bounds); no tightening
        path = checker.check_path(tau, margin=DEMO_MARGIN)
        if not path.ok:
            return f"certified check: {path.reason}"
        report = self._report(tau, scene, path, P)  # clear by DEMO_MARGIN implies clear at margin 0
        if not report.ok:
            return report.reason
        tau.setflags(write=False)
        return DemoResult(tau, "", 0, path, report)

    def ompl_waypoints(self, g: AvoidLayout, s_xy: np.ndarray, rng: np.random.Generator,
                       time_limit: float = 0.5) -> np.ndarray:
        """8 waypoints (8, 2) [m] from OMPL RRTConnect in the TCP plane, seeded from ``rng``.

        Valid states keep the footprint 8 mm from A and 4 mm from B (a corridor of at least 8 mm
        at gap = 0.08); B counts as reaching to the workspace's far edge, so that the path passes
        between A and B and not round B's far face (L_reach would exceed L + gap); the path is
        shortcut, then resampled to 8 waypoints that keep its corners (extra points split the
        longest pieces). Raises :class:`DemoFailed` when no path is found within ``time_limit`` [s].
        """

        A, B = g.boxes()
        rects = []
        for bx, infl in ((A, 0.008), (B, 0.004)):
            lo = bx.center[:2] - bx.size[:2] / 2 - FOOTPRINT - infl
            hi = bx.center[:2] + bx.size[:2] / 2 + FOOTPRINT + infl
            rects.append([float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])])
        rects[1][0] = -np.inf  # B walls off the far side: the way round B's far face is not the task's

        def valid(st) -> bool:
            x, y = st[0], st[1]
            for x0, y0, x1, y1 in rects:
                if x0 < x < x1 and y0 < y < y1:
                    return False
            return True

        lo = [WORKSPACE["x"][0] + 0.005, WORKSPACE["y"][0] + 0.005]
        hi = [WORKSPACE["x"][1] - 0.005, WORKSPACE["y"][1] - 0.005]
        pts = rrt_connect(lo, hi, s_xy, (g.x_G, g.y_G), valid, rng, 0.002, time_limit)
        return resample_keep_corners(pts, 8)

    # ------------------------------------------------------------------ post-processing
    # ------------------------------------------------------------------ the path law
    path_kind = "planar"  # the cube's TCP polyline is nudged in its plane (postproc.planar)

    def planar_frame(self, scene: Scene):
        """Tool down (yaw fixed) and the carrying plane z = :data:`PLANE_Z`."""
        return _down(), PLANE_Z

    def law_waypoints(self, scene: Scene, waypoints) -> np.ndarray:
        """Waypoints 1..6 at their TCP's (x, y) in the carrying plane, tool down; waypoint 7 exactly
        at the target; by IK from the given ones, on the start's branch."""
        from postproc.taskpath import ik_points

        self.layout(scene)
        W = np.array(check_tau(waypoints, "waypoints"), float)
        W[0] = scene.start
        P = tcp_positions(W, _tcp())
        P[:, 2] = PLANE_Z
        P[7] = scene.target
        W[1:] = ik_points(_down(), P[1:], W[1:], _tcp(), scene.start, "avoid waypoint")
        return W

    def planar_blend(self) -> float:
        return PATH_BLEND

    def corner_blends(self, scene: Scene, P: np.ndarray) -> np.ndarray:
        """Per point (k,) of the polyline P the deviation [m] its corner's blend may take: what the footprint's
        planar clearance on the two segments beside it leaves above the margin (less 0.2 mm), at
        least :data:`PATH_BLEND` where the nudge made room for that, at most :data:`PATH_BLEND_MAX`.
        Every point of a blend lies within its deviation of the polyline and the footprint only
        translates, so the blended path keeps the margin wherever the polyline kept margin + it."""
        from postproc.planar import footprint, segment_clearances, shadows

        F, zr = footprint(get_tool(self.tool), _down())
        obstacles = shadows(scene.obstacles, (PLANE_Z + zr[0], PLANE_Z + zr[1]))
        D = segment_clearances(P[:, :2], F, obstacles)  # (k - 1,)
        room = np.minimum(np.concatenate([[np.inf], D]), np.concatenate([D, [np.inf]])) - self.nudge_spec(scene).margin
        return np.clip(room - 2e-4, 0.0, PATH_BLEND_MAX)

    def path_law(self, scene: Scene, waypoints, knots=None, via=None):
        """The TCP polyline of the waypoints in the carrying plane, tool down, each corner blended by
        a circular arc whose deviation from the polyline keeps the clearance (:meth:`corner_blends`:
        between :data:`PATH_BLEND`, which the planar nudge makes room for, and
        :data:`PATH_BLEND_MAX`; a corner with less room is a stop). Checked on every sample: the
        carrying height within :data:`PATH_HEIGHT_TOL` of the plane, the tool within
        :data:`PATH_TILT_TOL` degrees of down, the polyline within the largest blend, the end within
        :data:`PATH_END_TOL` of the target. ``via``: (TCP points (k, 3), their configurations (k, 6))
        of a polyline that holds the waypoints and points the planar nudge inserted for a detour
        around an obstacle (default: the waypoints' own polyline)."""
        from postproc.taskpath import Check, Line, PathLaw

        self.layout(scene)
        W = check_tau(waypoints, "waypoints")
        P = tcp_positions(W, _tcp())
        if via is not None:
            P, W = np.asarray(via[0], float), np.asarray(via[1], float)
        blend = self.corner_blends(scene, P)
        line = Line(P, _down(), W, blend=blend)
        checks = (Check("carrying_height", "plane", PATH_HEIGHT_TOL, 0, ref=(0.0, 0.0, 1.0, PLANE_Z)),
                  Check("tilt", "axis", PATH_TILT_TOL, 0),
                  Check("polyline", "polyline", float(blend[1:-1].max(initial=0.0)) + 1e-4, 0),
                  Check("end", "end", PATH_END_TOL, ref=scene.target))
        return PathLaw((line,), _tcp(), checks)

    def nudge_spec(self, scene: Scene):
        """The clearance kept from A, B and the table: 3 mm. (The joint NLP's goal and plane below
        are for a caller that nudges joint waypoints directly; :func:`editmp.plan` nudges the TCP
        polyline in its plane instead, :attr:`path_kind`.)

        The margin is 3 mm, not the default 10 mm: the cube rides 5 mm above the table by design, and
        a gap of 0.08 m leaves the 0.06 m footprint 10 mm on each side.
        """
        from postproc.nlp import NudgeSpec, Plane

        self._check_scene(scene)
        entry = self._memo(scene)
        spec = entry.get("spec")
        if spec is None:  # frozen, its arrays read-only: one per scene (a plan asks twice)
            spec = entry["spec"] = NudgeSpec(goal=scene.target, goal_tolerance=END_TOL - 0.002,
                                             plane=Plane((0.0, 0.0, 1.0), PLANE_Z, PLANE_TOL - 0.0005), margin=0.003)
        return spec
