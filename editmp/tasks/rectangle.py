"""Task ``rectangle``: drawing an axis-aligned rectangle with a pen (docs/tasks.md, "The specification").

The pen tip is ``tool0``; it stays in the plane z = 0.109 m with the fixed orientation of the
published data (rotation vector (1.132, -1.331, -1.341) in ``base``). The 8 waypoints are the
corners and edge midpoints p0..p7 of a rectangle of width w (along x) and height h (along y)
whose first corner is (x0, y0).

- ve(scene) = (w, h, x0, y0); vm(tau) = (x(p2) - x(p0), y(p4) - y(p2), x(p0), y(p0));
  edit_error = vm - ve.
- Scene: ``start`` is the configuration at p0 (the pen set down on the first corner), ``target``
  the opposite corner p4, ``params`` = {w, h, x0, y0}. No obstacles besides the table.
- Success: mean distance of the 8 tip waypoints to the ideal ones <= 5 mm, each waypoint within
  2 mm of the plane and 2 degrees of the orientation, joint limits held, and (an addition to
  the specification, since this library hands movements to a real arm) the joint path certified free of
  self-collision and of the table.

Changes from the specification: none. The demonstrator adds a person's imprecision of at most 1 mm per
waypoint in the plane (Gaussian, sigma 0.3 mm, clipped), so demonstrations of the same rectangle
differ; all checks above still hold on every kept demonstration.
"""

from __future__ import annotations

import functools

import numpy as np

from safety import (CollisionChecker, InvalidInputError, PathCheck, Scene, SceneError, UnreachableError, fk_batch,
                    get_tool, ik, tcp_positions, tcp_positions_torch)
from safety.kinematics import pose, rotvec_to_matrix

from .base import DEMO_MARGIN, ETA, DemoFailed, DemoResult, SuccessReport, Task, _torch, check_tau

__all__ = ["RectangleTask", "PEN_ROTVEC", "PLANE_Z", "WORKSPACE", "rectangle_points"]

PEN_ROTVEC = (1.132, -1.331, -1.341)
PLANE_Z = 0.109
WORKSPACE = {"x": (-0.580, -0.280), "y": (-0.125, 0.125)}
HIGH = {"w": (0.02, 0.29), "h": (0.02, 0.22)}
NOMINAL = {"w": 0.15, "h": 0.10, "x0": -0.50, "y0": -0.05}
#: the path law's checks on every sample of a plan [m] / [deg] (docs/tasks.md, "Path laws")
PATH_EDGE_TOL, PATH_PLANE_TOL, PATH_ORIENT_TOL, PATH_END_TOL = 0.001, 0.0005, 1.0, 0.0005
GEOMETRY_TOL = 0.001  # the target must agree with the requested rectangle this well [m]
SHAPE_TOL = np.array([0.003, 0.003, 0.0015])  # units [m] of the shape residuals' x, y, z
SHAPE_TOL.setflags(write=False)
# Branch seed: the median configuration of the published rectangle demonstrations
# (the published set ractangles_8.npy), branch (shoulder, elbow, wrist) = (+1, +1, +1).
SEED = np.array([-0.439, -1.455, 2.357, -0.893, 1.303, -0.010])


def rectangle_points(w: float, h: float, x0: float, y0: float) -> np.ndarray:
    """The 8 ideal waypoints (8, 3) [m] of the rectangle, in the drawing plane."""
    xy = np.array([
        (x0, y0), (x0 + w / 2, y0), (x0 + w, y0), (x0 + w, y0 + h / 2),
        (x0 + w, y0 + h), (x0 + w / 2, y0 + h), (x0, y0 + h), (x0, y0 + h / 2),
    ])
    return np.concatenate([xy, np.full((8, 1), PLANE_Z)], axis=1)


@functools.lru_cache(maxsize=1)
def _pen_rotation() -> np.ndarray:
    R = rotvec_to_matrix(PEN_ROTVEC)
    R.setflags(write=False)
    return R


class RectangleTask(Task):
    name = "rectangle"
    tool = "pen"
    ve_names = ("w", "h", "x0", "y0")
    vm_names = ("w", "h", "x0", "y0")
    err_names = ("w", "h", "x0", "y0")
    #: the request, what geometry cannot say: required (:meth:`request`)
    scene_params = ("w", "h", "x0", "y0", "planner")
    # Retrying for the 2 mm plane and 5 mm shape checks lifted raw success to ~50 % but the median
    # edit to ~650 ms with the 8-dimensional joint-space generator of commit 2cff8f5 (39 % and 63 ms
    # without), when most edits failed them. With the shipped generator 2 % of edits fail the 5 mm
    # mean error, every one of them after reaching eta; a retry with more candidates at twice the
    # shape weight mends most of them (docs/design_notes.md, "Fast editing's settings").
    edit_retry_checks = ("collision_free", "limits", "mean_error")
    edit_shape_checks = ("mean_error",)

    # ------------------------------------------------------------------ scenes
    def make_scene(self, w: float, h: float, x0: float, y0: float) -> Scene:
        """The scene of one rectangle; raises InvalidInputError if it leaves the workspace."""
        for name, v in (("w", w), ("h", h), ("x0", x0), ("y0", y0)):
            if not np.isfinite(v):
                raise InvalidInputError(f"params.{name}", "a finite number", v)
        if w <= 0 or h <= 0:
            raise InvalidInputError("params.w/h", "positive width and height", (w, h))
        (xl, xh), (yl, yh) = WORKSPACE["x"], WORKSPACE["y"]
        if x0 < xl - 1e-12 or x0 + w > xh + 1e-12 or y0 < yl - 1e-12 or y0 + h > yh + 1e-12:
            raise InvalidInputError("params", f"a rectangle inside x {WORKSPACE['x']}, y {WORKSPACE['y']}",
                                    {"w": w, "h": h, "x0": x0, "y0": y0})
        pts = rectangle_points(w, h, x0, y0)
        start = self._ik(pts[0], SEED)
        return Scene("rectangle", start, pts[4], (), self.tool, {"w": w, "h": h, "x0": x0, "y0": y0})

    def sample_scene(self, variance: str = "high", rng=None) -> Scene:
        self._check_variance(variance)
        rng = self._rng(rng)
        if variance == "high":
            w = rng.uniform(*HIGH["w"])
            h = rng.uniform(*HIGH["h"])
            x0 = rng.uniform(WORKSPACE["x"][0], WORKSPACE["x"][1] - w)
            y0 = rng.uniform(WORKSPACE["y"][0], WORKSPACE["y"][1] - h)
        else:
            w = NOMINAL["w"] * rng.uniform(0.9, 1.1)
            h = NOMINAL["h"] * rng.uniform(0.9, 1.1)
            r, a = 0.010 * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
            x0, y0 = NOMINAL["x0"] + r * np.cos(a), NOMINAL["y0"] + r * np.sin(a)
        return self.make_scene(w, h, x0, y0)

    def request(self, scene: Scene) -> tuple[float, float, float, float]:
        """The rectangle asked for, (w, h, x0, y0) [m] from ``params`` (what geometry cannot say: what
        to draw), checked: all four present and finite, w and h > 0, the rectangle inside the
        workspace x in [-0.580, -0.280], y in [-0.125, 0.125], and the scene's target at its corner
        p4 within :data:`GEOMETRY_TOL`.

        Raises:
            SceneError: a missing or bad parameter, a rectangle outside the workspace, a target that
                contradicts it (naming the field, what was expected and what came).
        """
        self._check_scene(scene)
        p = scene.params
        vals = []
        for name in ("w", "h", "x0", "y0"):
            if name not in p:
                raise SceneError(f"params.{name}", "a number [m] (the rectangle to draw: w, h, x0, y0)", "nothing")
            vals.append(float(p[name]))
        w, h, x0, y0 = vals
        for name, v in (("w", w), ("h", h)):
            if not v > 0:
                raise SceneError(f"params.{name}", "a size > 0 [m]", v)
        (xl, xh), (yl, yh) = WORKSPACE["x"], WORKSPACE["y"]
        tol = 1e-9
        if x0 < xl - tol or x0 + w > xh + tol:
            raise SceneError("params.x0/w", f"a rectangle inside x {list(WORKSPACE['x'])} m", [x0, x0 + w])
        if y0 < yl - tol or y0 + h > yh + tol:
            raise SceneError("params.y0/h", f"a rectangle inside y {list(WORKSPACE['y'])} m", [y0, y0 + h])
        p4 = rectangle_points(w, h, x0, y0)[4]
        if np.abs(scene.target - p4).max() > GEOMETRY_TOL:
            raise SceneError("target", f"{np.round(p4, 4).tolist()} (corner p4 of the requested rectangle)",
                             scene.target.tolist())
        return w, h, x0, y0

    def ve(self, scene: Scene) -> np.ndarray:
        return np.array(self.request(scene))

    # ------------------------------------------------------------------ movement variables
    def vm(self, tau, scene: Scene | None = None) -> np.ndarray:
        P = tcp_positions(check_tau(tau))
        return np.stack([P[..., 2, 0] - P[..., 0, 0], P[..., 4, 1] - P[..., 2, 1], P[..., 0, 0], P[..., 0, 1]], -1)

    def vm_torch(self, tau, scene: Scene | None = None):
        import torch

        P = tcp_positions_torch(tau)
        return torch.stack([P[..., 2, 0] - P[..., 0, 0], P[..., 4, 1] - P[..., 2, 1], P[..., 0, 0], P[..., 0, 1]], -1)

    def edit_error(self, tau, scene: Scene) -> np.ndarray:
        return self.error_from_features(self.features(check_tau(tau)), self.ve(scene))

    def edit_error_torch(self, tau, scene: Scene):
        return self.error_from_features(self.features_torch(tau), self.ve(scene))

    # ------------------------------------------------------------------ editing features
    def features(self, tau) -> np.ndarray:
        """Pen-tip waypoints (..., 8, 3) [m]."""
        return tcp_positions(check_tau(tau))

    def features_torch(self, tau):
        return tcp_positions_torch(tau)

    def error_from_features(self, F, ve):
        """vm - ve from the tip waypoints F (..., 8, 3)."""
        v = self.check_ve(ve)
        xp = np if isinstance(F, np.ndarray) else _torch()
        vm = xp.stack([F[..., 2, 0] - F[..., 0, 0], F[..., 4, 1] - F[..., 2, 1], F[..., 0, 0], F[..., 0, 1]], -1)
        return vm - (v if xp is np else xp.as_tensor(v, dtype=F.dtype, device=F.device))

    def shape_residual(self, F, ve):
        """Tip waypoints against the ideal rectangle of ve: x, y in units of 3 mm, z of 1.5 mm (24,)."""
        ideal = rectangle_points(*self.check_ve(ve))
        tol = np.array(SHAPE_TOL)
        if not isinstance(F, np.ndarray):
            ideal, tol = (_torch().as_tensor(a, dtype=F.dtype, device=F.device) for a in (ideal, tol))
        r = (F - ideal) / tol
        return r.reshape(r.shape[:-2] + (-1,))

    def shape_ok(self, s):
        """The success check's mean waypoint error (5 mm) and plane (2 mm) on the waypoint deviations
        that s holds, each at 95 % of its tolerance (a per-coordinate |s_j| <= 1 asks more than
        success does, and costs Levenberg-Marquardt steps)."""
        xp = np if isinstance(s, np.ndarray) else _torch()
        tol = SHAPE_TOL if xp is np else xp.as_tensor(np.array(SHAPE_TOL), dtype=s.dtype, device=s.device)
        d = s.reshape(s.shape[:-1] + (8, 3)) * tol  # (..., 8, 3) [m]
        mean = xp.sqrt((d * d).sum(-1)).mean(-1)
        plane = xp.abs(d[..., 2]).max(-1) if xp is np else d[..., 2].abs().amax(-1)
        return (mean <= 0.95 * ETA) & (plane <= 0.95 * 0.002)

    def scene_of(self, tau) -> Scene | None:
        """The rectangle (w, h, x0, y0) = vm(tau) as a scene; None if it leaves the workspace or is
        not a rectangle (w or h <= 0) or its first corner is out of reach."""
        tau = check_tau(tau)
        if tau.shape != (8, 6):
            raise InvalidInputError("tau", "one movement of shape (8, 6)", f"shape {tau.shape}")
        w, h, x0, y0 = self.vm(tau)
        try:
            return self.make_scene(float(w), float(h), float(x0), float(y0))
        except (InvalidInputError, UnreachableError):
            return None

    def invariant_residual_torch(self, tau):
        """Every waypoint's tip height above the drawing plane in units of 2 mm and the pen's
        rotation away from its orientation (Frobenius norm of R - R_pen over sqrt(2), about the
        angle) in units of 2 degrees: (..., 16)."""
        import torch

        from safety import fk_torch

        T = fk_torch(tau)
        plane = (T[..., :3, 3][..., 2] - PLANE_Z) / 0.002
        Rt = torch.as_tensor(np.array(_pen_rotation()), dtype=tau.dtype, device=tau.device)
        rot = (T[..., :3, :3] - Rt).pow(2).sum((-1, -2)).add(1e-12).sqrt() / (np.sqrt(2) * np.radians(2.0))
        return torch.cat([plane, rot], -1)

    # ------------------------------------------------------------------ success
    def success(self, tau, scene: Scene, checker: CollisionChecker | None = None) -> SuccessReport:
        self._check_scene(scene)
        tau = check_tau(tau)
        if tau.shape != (8, 6):
            raise InvalidInputError("tau", "one movement of shape (8, 6)", f"shape {tau.shape}")
        checker = checker or CollisionChecker(scene)
        return self._report(tau, scene, checker.check_path(tau, margin=0.0))

    def _report(self, tau: np.ndarray, scene: Scene, path: PathCheck) -> SuccessReport:
        T = fk_batch(tau)
        P = T[:, :3, 3]
        ideal = rectangle_points(*self.ve(scene))
        mean_err = float(np.linalg.norm(P - ideal, axis=1).mean())
        plane = float(np.abs(P[:, 2] - PLANE_Z).max())
        Rt = _pen_rotation()
        cosang = np.clip((np.einsum("nij,ij->n", T[:, :3, :3], Rt) - 1) / 2, -1, 1)
        tilt = float(np.degrees(np.arccos(cosang)).max())
        checks = {
            "mean_error": mean_err <= ETA,
            "plane": plane <= 0.002,
            "orientation": tilt <= 2.0,
            "limits": self.limits_ok(tau),
            "collision_free": path.ok,
        }
        figures = {"mean_error": mean_err, "plane_dev": plane, "orientation_dev_deg": tilt,
                   "clearance_bound": path.clearance_bound}
        reasons = {
            "mean_error": f"mean waypoint error {mean_err * 1e3:.2f} mm > 5 mm",
            "plane": f"a waypoint is {plane * 1e3:.2f} mm off the drawing plane (> 2 mm)",
            "orientation": f"pen orientation off by {tilt:.2f} deg (> 2 deg)",
            "limits": "joint limits exceeded",
            "collision_free": f"path not collision-free: {path.reason}",
        }
        return SuccessReport.from_checks(checks, figures, reasons)

    def final_checks(self, q, waypoints, scene: Scene) -> SuccessReport:
        """The rectangle's shape, plane and pen orientation at the ``waypoints`` (8, 6) the path passes
        through (the specification judges them at the waypoints); ``q`` is not needed beyond them."""
        self._check_scene(scene)
        T = fk_batch(check_tau(waypoints, "waypoints"))
        P = T[:, :3, 3]
        mean_err = float(np.linalg.norm(P - rectangle_points(*self.ve(scene)), axis=1).mean())
        plane = float(np.abs(P[:, 2] - PLANE_Z).max())
        cosang = np.clip((np.einsum("nij,ij->n", T[:, :3, :3], _pen_rotation()) - 1) / 2, -1, 1)
        tilt = float(np.degrees(np.arccos(cosang)).max())
        checks = {"mean_error": mean_err <= ETA, "plane": plane <= 0.002, "orientation": tilt <= 2.0}
        reasons = {"mean_error": f"mean waypoint error {mean_err * 1e3:.2f} mm > 5 mm",
                   "plane": f"a waypoint is {plane * 1e3:.2f} mm off the drawing plane (> 2 mm)",
                   "orientation": f"pen orientation off by {tilt:.2f} deg (> 2 deg)"}
        return SuccessReport.from_checks(checks, {"mean_error": mean_err, "plane_dev": plane,
                                                  "orientation_dev_deg": tilt}, reasons)

    # ------------------------------------------------------------------ demonstrations
    def _ik(self, p: np.ndarray, seed: np.ndarray) -> np.ndarray:
        try:
            return ik(pose(_pen_rotation(), p), seed, tcp=get_tool(self.tool).tcp)
        except UnreachableError as e:
            raise UnreachableError(f"rectangle point {np.round(p, 4).tolist()} unreachable: {e}", p, e.residual) from None

    def demonstrate_info(self, scene: Scene, rng: np.random.Generator,
                         checker: CollisionChecker | None = None) -> DemoResult:
        """The rectangle drawn corner by corner, each waypoint an IK solution seeded from the last."""
        self._check_scene(scene)
        pts = rectangle_points(*self.ve(scene))
        jitter = np.clip(rng.normal(0, 0.0003, (8, 2)), -0.001, 0.001)
        jitter[0] = 0.0  # waypoint 0 is the scene's start configuration
        pts[:, :2] += jitter
        tau = np.empty((8, 6))
        tau[0] = scene.start
        try:
            for i in range(1, 8):
                tau[i] = self._ik(pts[i], tau[i - 1])
        except UnreachableError as e:
            raise DemoFailed(str(e)) from None
        checker = checker or CollisionChecker(scene)
        path = checker.check_path(tau, margin=DEMO_MARGIN)
        if not path.ok:
            raise DemoFailed(f"rectangle demonstration not clear: {path.reason}")
        report = self.success(tau, scene, checker)
        if not report.ok:
            raise DemoFailed(f"rectangle demonstration fails its check: {report.reason}")
        return DemoResult(tau, "hand", 1, path, report)

    # ------------------------------------------------------------------ the path law
    path_kind = "fixed"  # the request (w, h, x0, y0) fixes the drawn path; nothing is nudged

    def law_waypoints(self, scene: Scene, waypoints) -> np.ndarray:
        """The ideal corners and edge midpoints p0..p7 at the pen's orientation, by IK from the given
        waypoints (on the start's branch): the edit's few millimetres of shape error are not drawn."""
        from postproc.taskpath import ik_points

        self._check_scene(scene)
        W = np.array(check_tau(waypoints, "waypoints"), float)
        W[0] = scene.start
        P = rectangle_points(*self.ve(scene))
        W[1:] = ik_points(_pen_rotation(), P[1:], W[1:], get_tool(self.tool).tcp, scene.start, "rectangle waypoint")
        return W

    def path_law(self, scene: Scene, waypoints, knots=None, via=None):
        """Straight pen strokes p0 -> p1 -> ... -> p7 in the drawing plane at the pen's orientation,
        stopping at the corners p2, p4, p6 (the corners are drawn exactly; the edge midpoints are
        passed straight through). Checked on every sample: the tip's distance to the ideal edges
        <= :data:`PATH_EDGE_TOL`, to the plane <= :data:`PATH_PLANE_TOL`, the pen's orientation
        <= :data:`PATH_ORIENT_TOL` degrees, and the end within :data:`PATH_END_TOL` of p7."""
        from postproc.taskpath import Check, Line, PathLaw

        self._check_scene(scene)
        P = rectangle_points(*self.ve(scene))
        line = Line(P, _pen_rotation(), check_tau(waypoints, "waypoints"), blend=0.0, stops=(2, 4, 6))
        checks = (Check("edge_distance", "polyline", PATH_EDGE_TOL, 0),
                  Check("plane", "plane", PATH_PLANE_TOL, 0, ref=(0.0, 0.0, 1.0, PLANE_Z)),
                  Check("pen_orientation", "orientation", PATH_ORIENT_TOL, 0),
                  Check("end", "end", PATH_END_TOL, ref=P[-1]))
        return PathLaw((line,), get_tool(self.tool).tcp, checks)

    # ------------------------------------------------------------------ post-processing
    def nudge_spec(self, scene: Scene):
        """The clearance the certificate asks of a plan: 10 mm from the table (the pen never comes
        near it). The path itself is the task's (:meth:`path_law`); the joint NLP is not used, but
        the spec keeps what it would hold, for a caller that nudges waypoints directly: each tip
        within 3 mm of its ideal point, 2 mm of the plane, the pen within 1.8 deg of its orientation.
        """
        from postproc.nlp import NudgeSpec, OrientationHold, Plane

        self._check_scene(scene)
        return NudgeSpec(goal=scene.target, goal_tolerance=ETA, goal_index=4,
                         plane=Plane((0.0, 0.0, 1.0), PLANE_Z, 0.002, waypoints_only=True),
                         orientation=OrientationHold(_pen_rotation(), np.radians(1.8)),
                         tcp_tolerance=0.003, tcp_reference=rectangle_points(*self.ve(scene)), margin=0.010)
