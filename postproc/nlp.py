"""The clearance NLP: move coarse joint waypoints as little as possible so that the path clears.

    >>> from postproc.nlp import NudgeSpec, build_clearance_nlp, nudge
    >>> spec = task.nudge_spec(scene)                                   # or NudgeSpec(goal=..., margin=...)
    >>> nlp = build_clearance_nlp(len(scene.obstacles), scene.tool, spec)   # built once per structure, cached
    >>> res = nudge(nlp, tau, scene, spec)
    >>> res.status, res.path      # "already_clear" / "solved" / "infeasible" / "failed", JointPath on tau's knots

**The path.** What is made clear is the path that is then timed: the not-a-knot cubic spline q(s)
through the waypoints at the knots of the *given* waypoints (:class:`~postproc.path.JointPath`),
linear in the waypoints, q(s) = B(s) W. The NLP (CasADi SX; an SQP with DAQP's QPs, IPOPT where
the SQP does not succeed) moves waypoints 1..m-1
(waypoint 0, the start, stays) and keeps the task's goal (the TCP position at one waypoint within
a tolerance), an optional plane band for the TCP (at the waypoints, optionally at
``plane_points`` intermediate points per segment too), an optional orientation hold (the frame, or
one axis), an optional bound on each waypoint's TCP displacement, and the joint limits (waypoints).
Objective: ``w_stay |W - W_raw|^2 + w_smooth |second differences of W - W_raw|^2`` [rad^2]: stay
close and spread a change smoothly over the neighbours (a smooth change, not a smoothed path).

**Clearance in the NLP** is stated at *slots*: a point s of the spline, a robot body, a box
(obstacle or the table), chosen per call where the pair is near (the structure is fixed, the
slots are parameters). A slot keeps the separation along a fixed unit direction u (from
python-fcl's witness points at the current path)

    sep_u(q) = min_{x in X(q)} u.x - max_{y in O} u.y  <=  signed distance(X, O)   for every u,

where X is the body as python-fcl holds it (the convex hull of the mesh's hull vertices; box
corners; a tool cylinder's 64-gon rims grown by r (1 - cos(pi/64))) and
``max_O u.y = u.o + sum_i H_i |u.R_i|``. To keep it cheap, min over X takes the 24 hull vertices
lowest along u at the current configuration exactly, and for the others the bound
``u.c + cut - R_c |R^T u - R_0^T u|`` (a vertex v outside the subset has (R_0^T u).(v - c) >= cut and
|v - c| <= R_c); log-sum-exp minima (never above the true minimum) join them. The result is a lower
bound of python-fcl's distance for *every* q, tight near the current one: the NLP's clearance is
conservative. Each slot asks clearance >= margin + min(its motion bound, 0.5 mm) + 0.1 mm.
Row derivatives are assembled by hand (each row depends on one q = W_all b); the Hessian is the
objective's plus the waypoint rows' curvature, the slots' left out (:data:`SLOT_CURVATURE`).

**Certification** (:func:`certify_path`) decides, not the NLP. A sample s_j covers the path to the
midpoints towards its neighbours. There |q_i(s) - q_i(s_j)| <= Dq_i = max over both sides of
|q_i(e) - q_i(s_j)| + (e - s_j)^2 / 8 max|q_i''| (q'' is piecewise linear; the knots are samples),
and, moving the distal joints first, no point of body b moves more than
D_b = sum_i Dq_i (rho_ib + sum_{i' > i} Dq_i' R_i'b): rho_ib bounds the distance of b from joint
i's axis at q(s_j), R_i'b is the global motion radius of :func:`safety.robot_geometry`; against the
table (a body's distance to it is its lowest z) only the vertical part counts, |e_z x a_i| times
that. Every (sample, body, box) must have clearance - D >= margin: by the body's bounding sphere,
else a vectorised bound (32 hull vertices grown by a ball that contains the hull, separations along
the box's axes), else python-fcl's distance at the sample; samples that still fail have their
covering intervals halved (up to :data:`REFINE_DEPTH` times). A certified path keeps python-fcl
clearance >= margin at *every* s, so at every time sample of any time law along it.

:func:`nudge` certifies the given path and checks the spec; if both hold it returns
"already_clear". Otherwise it solves, certifies the result and, if that fails, solves again from
there with slots chosen anew (at most ``max_rounds`` solves). Each solve is the SQP's (from
waypoints near the solution 2-5 iterations, 3-4 ms, against IPOPT's ~10 of ~1.3 ms);
where it does not succeed (a QP it cannot solve, no step, out of iterations), its last iterate
(within the variable bounds), else the iterate of its run nearest the constraints, is certified
and checked against the spec first, and only where both say no does IPOPT solve that round from
the same start. A solve whose objective stalls (a two-point cycle: the slots' linearisations jump
between hull vertices) is stopped by an iteration callback (:data:`STALL`): a certified cycle
point ends the round; an SQP cycle that is not certified starts the next round there (slots chosen
anew), IPOPT in the last round. The SQP ends on its active
bounds, so its goal, plane, orientation and TCP rows ask :data:`SQP_INSET` of their normalised band inside. Expected failures are statuses with
the reason: the start or the fixed base closer than the margin, a spec that contradicts itself (a
waypoint farther from the plane than it may move), IPOPT's infeasibility or no certified result.

Self-collision is not constrained (the demonstrations' self-clearance is large and the nudge moves
little); the certificate downstream checks it.
"""

from __future__ import annotations

import functools
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from safety import TABLE, InvalidInputError, Limits, Scene, get_tool, joint_poses, load_ur5, robot_geometry
from safety.collision import _fcl_distance_value, fcl_signed_distance
from safety.kinematics import joint_poses_casadi

from .path import JointPath, spline_basis

__all__ = [
    "REFINE_DEPTH",
    "BodyModel",
    "ClearanceNLP",
    "NudgeResult",
    "NudgeSpec",
    "OrientationHold",
    "Plane",
    "body_models",
    "build_clearance_nlp",
    "certify_path",
    "model_lower_bounds",
    "nudge",
    "slot_function",
]

N_FILTER = 32  # vertices per body of the cheap certification bound (grown by a containing ball)
N_SLOT = 24  # hull vertices per slot taken exactly in the NLP
BETA = 10000.0  # log-sum-exp sharpness [1/m]
SMOOTH = 1e-6  # [rad] smoothing of the norm |R^T u - R_0^T u|
REFINE_DEPTH = 6  # certification: halvings of a covering interval before a sample counts as failing
SLOT_TOL = 1e-4  # [m] a slot asks this much more than the margin (IPOPT's tolerance)
SLOT_MOTION = 5e-4  # [m] and at most this much of its sample's motion bound (certification refines the rest)
SLOT_SPREAD = 0.004  # [m] violated slots of one pair are spaced so that about this much motion lies between
ACTIVE = 0.015  # [m] a (sample, body, box) whose clearance - motion is below margin + ACTIVE gets a slot
PLANE_TOL_SLACK = 1e-5  # [m] plane, goal and hold checks accept this much over the tolerance
#: IPOPT iterations per solve (the SQP's: at most :data:`SQP_MAX_ITER`). 20, was 60: the IPOPT solves
#: that went past 20 iterations cycled or wandered off; the next round, with slots chosen at its last
#: iterate, does better from there (docs/design_notes.md, "The NLP's solves stop where they stall").
MAX_ITER = 20
PLANE_POINTS = 3  #: intermediate points per segment where a plane is held (:func:`build_clearance_nlp`'s default)
#: (slots, intermediate plane points): whether their curvature enters the Lagrangian's Hessian. Off:
#: the Hessian is the objective's (scaled up) plus the waypoint rows', positive definite and cheap;
#: measured on 29 avoid/chair cases it took as many iterations as the exact one, in half the time.
SLOT_CURVATURE = [False, False]
#: IPOPT's options (quiet; tolerances for a problem in metres and radians whose result is certified after)
IPOPT_OPTIONS = {"print_level": 0, "sb": "yes", "tol": 1e-4, "constr_viol_tol": 1e-6, "acceptable_tol": 1e-2,
                 "acceptable_constr_viol_tol": 1e-6, "acceptable_iter": 2, "mu_strategy": "adaptive",
                 "mu_init": 1e-3, "bound_relax_factor": 0.0, "obj_scaling_factor": 100.0}
#: The SQP tried first (CasADi sqpmethod, exact Hessian, line search; its QPs by DAQP, dense): from
#: waypoints near the solution it needs 2-5 iterations (3-4 ms a solve) where IPOPT's interior
#: point takes ~10 of ~1.3 ms. A round whose SQP does not succeed is solved by IPOPT from the same start.
SQP_OPTIONS = {"tol_pr": 1e-6, "tol_du": 1e-4, "min_step_size": 1e-12}
SQP_MAX_ITER = 30  # SQP iterations per solve (at most MAX_ITER)
#: the SQP's goal, orientation, TCP and plane rows (normalised: the band is [-1, 1] or <= 1) ask this
#: much inside their band: an SQP ends on an active bound, which downstream checks (``<=`` the
#: tolerance) must not see a rounding error over
SQP_INSET = 1e-3
SOLVER = "sqp"  # "sqp": the SQP first, IPOPT where it fails; "ipopt": IPOPT only
#: A solve stops early where it has stalled: from iteration :data:`STALL_MIN` on, an objective that
#: moved less than STALL (relative) over the last two iterations (a two-point cycle or convergence).
#: There the iterate, else the one before (the cycle's other point), is certified and checked
#: against the spec; one that passes ends the round as solved, else the round ends at the iterate
#: (the SQP's: see :data:`SQP_CYCLE_NEXT_ROUND`; IPOPT's: as if out of iterations, the next round
#: from there). The slots' linearisations jump (another hull vertex, the other side of the smooth
#: minimum), and both solvers can cycle between two points for the rest of their iterations
#: (docs/design_notes.md, "The NLP's solves stop where they stall").
STALL, STALL_MIN = 2e-3, 4
#: an SQP stalled on a cycle that is not certified: True, the next round starts at its iterate
#: (slots chosen there; IPOPT in the last round); False, IPOPT solves the round from its start
SQP_CYCLE_NEXT_ROUND = True
#: an SQP that fails (no step, out of iterations) on an iterate that is not certified: True, the
#: iterate of its run nearest the constraints (largest bound violation smallest) is certified too
#: before IPOPT is asked (it is often the first step, before the SQP wandered off)
SQP_NEAREST = True
SLOTS_BASE, SLOTS_PER_BOX, SLOTS_MAX = 16, 4, 64  # default slot budget
STATUS = ("already_clear", "solved", "infeasible", "failed")


def _vec(name: str, value, n: int) -> np.ndarray:
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError(name, f"{n} numbers", value) from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise InvalidInputError(name, f"{n} finite numbers", value)
    a.setflags(write=False)
    return a


def _unit(name: str, value) -> np.ndarray:
    """A read-only unit vector (3,) from a non-zero 3-vector; InvalidInputError naming ``name``."""
    v = _vec(name, value, 3)
    if np.linalg.norm(v) < 1e-9:
        raise InvalidInputError(name, "a non-zero vector", v.tolist())
    v = v / np.linalg.norm(v)
    v.setflags(write=False)
    return v


def _pos(name: str, value, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(name, "a number", value) from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise InvalidInputError(name, "a finite number " + (">= 0" if allow_zero else "> 0"), value)
    return v


# ----------------------------------------------------------------------------- the task's asks

@dataclass(frozen=True)
class Plane:
    """The TCP stays within ``tolerance`` [m] of the plane n . p = offset (n: unit normal in ``base``):
    -below <= n . p - offset <= tolerance, ``below`` defaulting to ``tolerance``.

    waypoints_only: held at the waypoints only; otherwise also at the NLP's intermediate points
    (``plane_points`` per segment of :func:`build_clearance_nlp`).
    """

    normal: np.ndarray
    offset: float
    tolerance: float
    waypoints_only: bool = False
    below: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "normal", _unit("plane.normal", self.normal))
        object.__setattr__(self, "offset", float(_vec("plane.offset", [self.offset], 1)[0]))
        object.__setattr__(self, "tolerance", _pos("plane.tolerance", self.tolerance))
        object.__setattr__(self, "below", self.tolerance if self.below is None else _pos("plane.below", self.below))
        object.__setattr__(self, "waypoints_only", bool(self.waypoints_only))

    def deviation(self, p) -> np.ndarray:
        """How far (...,) [m] points p (..., 3) are outside the band (0 inside)."""
        d = np.asarray(p, float) @ self.normal - self.offset
        return np.maximum(np.maximum(d - self.tolerance, -self.below - d), 0.0)


@dataclass(frozen=True)
class OrientationHold:
    """The TCP frame stays within ``tolerance`` [rad] of ``rotation`` (3x3, in ``base``).

    axis: if given (3,), a unit axis of the TCP frame: only that axis is held (the angle between
    R a and rotation a); waypoints: indices (1..m-1) where held, default all but the start.
    """

    rotation: np.ndarray
    tolerance: float
    axis: np.ndarray | None = None
    waypoints: tuple[int, ...] | None = None

    def __post_init__(self):
        R = np.array(self.rotation, dtype=float)
        if R.shape != (3, 3) or not np.all(np.isfinite(R)) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
            raise InvalidInputError("orientation.rotation", "a 3x3 rotation matrix", R.tolist())
        R.setflags(write=False)
        object.__setattr__(self, "rotation", R)
        tol = _pos("orientation.tolerance", self.tolerance)
        if tol >= math.pi:
            raise InvalidInputError("orientation.tolerance", "an angle in (0, pi) rad", tol)
        object.__setattr__(self, "tolerance", tol)
        if self.axis is not None:
            object.__setattr__(self, "axis", _unit("orientation.axis", self.axis))
        if self.waypoints is not None:
            object.__setattr__(self, "waypoints", tuple(int(i) for i in self.waypoints))


@dataclass(frozen=True)
class NudgeSpec:
    """What a task asks of the nudged waypoints. Positions are of the scene tool's TCP, in ``base`` [m].

    Attributes:
        goal: TCP goal (3,) at waypoint ``goal_index`` (default the last), within ``goal_tolerance``
            [m]; None: no goal.
        plane: :class:`Plane` for the TCP, or None.
        orientation: :class:`OrientationHold`, or None.
        tcp_tolerance: each waypoint's TCP stays within this distance [m] of the given one (or of
            ``tcp_reference``); None: free.
        tcp_reference: (m, 3) TCP positions [m] that ``tcp_tolerance`` measures from instead of the
            given waypoints' (for a task whose waypoints have known ideal positions); row 0 is unused.
        joint_tolerance: each joint of each waypoint stays within this change [rad] of the given
            one (variable bounds, intersected with the position limits); None: free.
        fix_last: the last waypoint stays exactly where it is given (its bounds are its value): for a
            task whose path goes on from there (chair's descent starts at the transit's end).
        margin: clearance [m] kept from every obstacle and the table along the whole path.
        samples_per_segment: certification samples per segment before refinement.
        w_stay, w_smooth: objective weights (see the module docstring).
    """

    goal: np.ndarray | None = None
    goal_tolerance: float = 0.002
    goal_index: int = -1
    plane: Plane | None = None
    orientation: OrientationHold | None = None
    tcp_tolerance: float | None = None
    tcp_reference: np.ndarray | None = None
    joint_tolerance: float | None = None
    fix_last: bool = False
    margin: float = 0.010
    samples_per_segment: int = 16
    w_stay: float = 1.0
    w_smooth: float = 1.0

    def __post_init__(self):
        if self.goal is not None:
            object.__setattr__(self, "goal", _vec("spec.goal", self.goal, 3))
        object.__setattr__(self, "goal_tolerance", _pos("spec.goal_tolerance", self.goal_tolerance))
        if isinstance(self.goal_index, bool) or not isinstance(self.goal_index, (int, np.integer)):
            raise InvalidInputError("spec.goal_index", "an integer waypoint index", self.goal_index)
        if self.plane is not None and not isinstance(self.plane, Plane):
            raise InvalidInputError("spec.plane", "a Plane or None", type(self.plane).__name__)
        if self.orientation is not None and not isinstance(self.orientation, OrientationHold):
            raise InvalidInputError("spec.orientation", "an OrientationHold or None", type(self.orientation).__name__)
        if self.tcp_tolerance is not None:
            object.__setattr__(self, "tcp_tolerance", _pos("spec.tcp_tolerance", self.tcp_tolerance))
        if self.tcp_reference is not None:
            ref = np.asarray(self.tcp_reference, float)
            if ref.ndim != 2 or ref.shape[1] != 3 or len(ref) < 2 or not np.all(np.isfinite(ref)):
                raise InvalidInputError("spec.tcp_reference", "finite TCP positions of shape (m, 3)",
                                        getattr(ref, "shape", ref))
            if self.tcp_tolerance is None:
                raise InvalidInputError("spec.tcp_tolerance", "a tolerance when tcp_reference is given", None)
            ref = ref.copy()
            ref.setflags(write=False)
            object.__setattr__(self, "tcp_reference", ref)
        if self.joint_tolerance is not None:
            object.__setattr__(self, "joint_tolerance", _pos("spec.joint_tolerance", self.joint_tolerance))
        object.__setattr__(self, "margin", _pos("spec.margin", self.margin, allow_zero=True))
        n = self.samples_per_segment
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= 256:
            raise InvalidInputError("spec.samples_per_segment", "an integer in 1..256", n)
        object.__setattr__(self, "w_stay", _pos("spec.w_stay", self.w_stay))
        object.__setattr__(self, "w_smooth", _pos("spec.w_smooth", self.w_smooth, allow_zero=True))

    def shape(self, m: int = 8) -> tuple:
        """What the NLP's structure depends on, for m waypoints: (goal index or 0, plane: 0 none /
        1 waypoints / 2 everywhere, orientation: 0 none / 1 frame / 2 axis, held waypoints, TCP bound)."""
        gi = self.goal_index % m if -m <= self.goal_index < m else -1
        if self.goal is not None and gi <= 0:
            raise InvalidInputError("spec.goal_index", f"a waypoint index in 1..{m - 1} (or negative from the end)",
                                    self.goal_index)
        plane = 0 if self.plane is None else (1 if self.plane.waypoints_only else 2)
        o = self.orientation
        orient = 0 if o is None else (1 if o.axis is None else 2)
        held = () if o is None else tuple(int(i) for i in _orient_rows(o, m))
        return (gi if self.goal is not None else 0, plane, orient, held, self.tcp_tolerance is not None)


# ----------------------------------------------------------------------------- body covers

@dataclass(frozen=True)
class BodyModel:
    """One robot body for the NLP and the certification.

    joint: 0 for a fixed body, 1..6 for the joint that moves it. hull: (n, 3) [m] the vertices of
    the body as python-fcl holds it, in that joint's frame (``base`` for joint 0), grown by
    ``hull_eps`` [m] (0 except for tool cylinders, whose rims are 64-gons inside the cylinder).
    verts: (<= 32, 3) a subset of ``hull``; ``conv(verts) + ball(eps)`` contains the body.
    centre: (3,) the hull vertices' centroid. motion_radii: (6,) bounds [m] of the distance of the
    body's points from each joint's origin, for every configuration. rverts (8, 3), reps: a coarser
    cover of the same kind, for the motion bounds.
    """

    name: str
    joint: int
    hull: np.ndarray = field(repr=False)
    hull_eps: float
    verts: np.ndarray = field(repr=False)
    eps: float
    centre: np.ndarray = field(repr=False)
    motion_radii: np.ndarray = field(repr=False)
    rverts: np.ndarray = field(repr=False)
    reps: float
    is_tool: bool = False


def _fib_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = np.pi * (1 + 5 ** 0.5) * i
    return np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], 1)


def _dist_to_hull_upper(v: np.ndarray, S: np.ndarray) -> float:
    """An upper bound on the distance of point v from conv(S): |v - S^T lam| for a feasible lam."""
    from scipy.optimize import nnls

    M = 10.0
    lam, _ = nnls(np.vstack([S.T, M * np.ones(len(S))]), np.r_[v, M])
    if lam.sum() <= 0:  # pragma: no cover - nnls returns a non-zero lam here
        return float(np.linalg.norm(S - v, axis=1).min())
    lam = lam / lam.sum()
    return float(np.linalg.norm(v - S.T @ lam))


def _hull_subset(V: np.ndarray, n: int) -> tuple[np.ndarray, float]:
    """n of the points V (greedy: the largest support gap first) and eps with conv(V) in conv(S) + ball(eps)."""
    idx, eps = _hull_subset_index(V, n)
    return V[idx], eps


def _hull_subset_index(V: np.ndarray, n: int) -> tuple[np.ndarray, float]:
    """The indices of :func:`_hull_subset`'s points in V, and its eps."""
    if len(V) <= n:
        return np.arange(len(V)), 0.0
    U = _fib_sphere(2000)
    hs = (V @ U.T).max(0)
    idx = [int(np.argmax(V @ U[0]))]
    while len(idx) < n:
        gap = hs - (V[idx] @ U.T).max(0)
        j = int(np.argmax(V @ U[int(np.argmax(gap))]))
        if j in idx:
            break
        idx.append(j)
    S = V[idx]
    return np.array(idx), max(_dist_to_hull_upper(v, S) for v in V) + 1e-7


def _hull_subsets(hulls: list) -> list:
    """[(indices, eps) for N_FILTER points, (indices, eps) for 8] of each hull (:func:`_hull_subset`),
    from the on-disk cache (:mod:`safety.cache`) keyed by the hulls' bytes: the greedy choice and
    its bound (nnls per vertex) take most of a second per tool, the same on every run."""
    import hashlib

    from safety import cache

    h = hashlib.sha256()
    for V in hulls:
        h.update(np.ascontiguousarray(V, np.float64).tobytes())
    key = cache.key_of("hull-subsets", hulls=h.hexdigest(), n=[N_FILTER, 8])

    def check(a):
        if int(a["n"]) != len(hulls):
            raise ValueError("another number of bodies")
        for i, V in enumerate(hulls):
            for name in (f"i{i}", f"r{i}"):
                if a[name].ndim != 1 or (len(a[name]) and (a[name].min() < 0 or a[name].max() >= len(V))):
                    raise ValueError(f"{name}: indices out of range")

    a = cache.load(key, check)
    if a is not None:
        return [((a[f"i{i}"], float(a[f"e{i}"])), (a[f"r{i}"], float(a[f"f{i}"]))) for i in range(len(hulls))]
    out = [(_hull_subset_index(V, N_FILTER), _hull_subset_index(V, 8)) for V in hulls]
    flat = {"n": np.array(len(hulls))}
    for i, ((ii, e), (ri, f)) in enumerate(out):
        flat.update({f"i{i}": ii, f"e{i}": np.array(e), f"r{i}": ri, f"f{i}": np.array(f)})
    cache.store(key, flat)
    return out


@functools.lru_cache(maxsize=8)
def body_models(tool: str = "none") -> tuple[BodyModel, ...]:
    """The bodies of :func:`safety.robot_geometry` for ``tool``, in its order (cached; arrays read-only)."""
    geo = robot_geometry(tool)
    shapes = {sh.name: sh for sh in get_tool(tool).shapes}
    w2b = load_ur5().chain.world_to_base
    out = []
    hulls = []
    for b in geo.bodies:
        P = np.array(b.placement, float)
        if b.joint == 0:
            P = w2b @ P
        hulls.append(np.asarray(b.points, float) @ P[:3, :3].T + P[:3, 3])
    subsets = _hull_subsets(hulls)
    for bi, b in enumerate(geo.bodies):
        P = np.array(b.placement, float)
        if b.joint == 0:
            P = w2b @ P  # a fixed body is stored in base
        local = np.asarray(b.points, float)
        hull_eps = 0.0
        if b.is_tool and shapes[b.name].kind == "cylinder":  # fcl holds a true cylinder; points are 64-gon rims
            hull_eps = shapes[b.name].dims[0] * (1 - math.cos(math.pi / (len(local) // 2))) + 1e-9
        hull = local @ P[:3, :3].T + P[:3, 3]
        (i_sub, eps), (i_rsub, reps) = subsets[bi]
        sub, rsub = hull[i_sub], hull[i_rsub]
        rsub = np.concatenate([rsub, np.repeat(rsub[:1], 8 - len(rsub), 0)])
        arrs = [hull, sub, hull.mean(0), np.array(geo.motion_radii[bi], float), rsub]
        for a in arrs:
            a.setflags(write=False)
        out.append(BodyModel(b.name, int(b.joint), arrs[0], hull_eps, arrs[1], eps + hull_eps, arrs[2], arrs[3],
                             arrs[4], reps + hull_eps, bool(b.is_tool)))
    return tuple(out)


# ----------------------------------------------------------------------------- the world of one scene

class _World:
    """Bodies, boxes and python-fcl objects of one scene, stacked for vectorised bounds."""


    def __init__(self, scene: Scene):
        import fcl

        for name, v in _World._of_tool(scene.tool).items():
            setattr(self, name, v)
        boxes = list(scene.obstacles) + [TABLE]
        self.box_names = tuple(bx.name for bx in boxes)
        rots = [bx.rotation for bx in boxes]  # each box's once (a property that computes it)
        self.R = np.array(rots).reshape(-1, 3, 3)
        self.o = np.array([bx.center for bx in boxes]).reshape(-1, 3)
        self.H = np.array([bx.size / 2 for bx in boxes]).reshape(-1, 3)
        nb, K = len(self.bodies), len(boxes)
        self.pair_ok = np.ones((nb, K), bool)
        self.pair_ok[self.bjoint == 0, -1] = False  # base_link stands on the table
        self.Rflat = np.ascontiguousarray(self.R.transpose(1, 0, 2).reshape(3, -1))  # (3, 3K)
        self.oR = np.einsum("ki,kij->kj", self.o, self.R).reshape(-1)  # (3K,)
        self._box_geoms = [fcl.Box(*bx.size) for bx in boxes]
        self._box_objs = [fcl.CollisionObject(g, fcl.Transform(r, bx.center))
                          for g, r, bx in zip(self._box_geoms, rots, boxes)]

    @staticmethod
    def _of_tool(tool: str) -> dict:
        """The bodies' part of a world for ``tool`` (read-only arrays; python-fcl objects that are posed
        per query, hence per thread)."""
        cache = _WORLDS.__dict__.setdefault("tools", {})
        hit = cache.get(tool)
        if hit is not None:
            return hit
        import fcl

        bodies = body_models(tool)
        d = {"bodies": bodies}
        # every body padded to N_FILTER vertices (repeating one) so that reductions are reshapes
        d["verts"] = np.array([np.concatenate([b.verts, np.repeat(b.verts[:1], N_FILTER - len(b.verts), 0)])
                               for b in bodies])  # (nb, N_FILTER, 3)
        d["eps"] = np.array([b.eps for b in bodies])
        nh = max(len(b.hull) for b in bodies)  # full hulls, padded, for the exact table distance
        d["hull"] = np.concatenate([np.concatenate([b.hull, np.repeat(b.hull[:1], nh - len(b.hull), 0)])
                                    for b in bodies])
        d["hjoint"] = np.repeat([b.joint for b in bodies], nh)
        d["hull_eps"] = np.array([b.hull_eps for b in bodies])
        d["nh"] = nh
        d["bjoint"] = np.array([b.joint for b in bodies])
        d["mradii"] = np.array([b.motion_radii for b in bodies])
        d["moved"] = np.arange(1, 7)[None, :] <= d["bjoint"][:, None]  # (nb, 6)
        d["rmoved"] = d["mradii"] * d["moved"]  # (nb, 6)
        d["rmax"] = d["rmoved"].max(axis=1)
        d["axes"] = np.asarray(load_ur5().chain.axes, float)
        # each joint axis as (column, sign) where it is a coordinate axis of its frame (the UR5's are):
        # R a is then that column of R, which is what the product gives (the other terms are zeros)
        d["axis_cols"] = _axis_columns(d["axes"])
        d["centres"] = np.array([b.centre for b in bodies])
        d["radii"] = np.array([np.linalg.norm(b.hull - b.centre, axis=1).max() + b.hull_eps for b in bodies])
        d["rverts"] = np.array([b.rverts for b in bodies])  # (nb, 8, 3)
        d["reps"] = np.array([b.reps for b in bodies])
        d["hull_by_joint"] = [(j, np.nonzero(d["hjoint"] == j)[0]) for j in range(7) if np.any(d["hjoint"] == j)]
        # per joint: the unpadded hulls (3, P) of its bodies that are checked against the table (every
        # body but the fixed ones: base_link stands on it), where each body's vertices start
        # (np.minimum.reduceat), the bodies; and its bodies' rverts (3, 8 nb_j)
        d["table_groups"], d["rvert_groups"] = [], []
        for j in range(7):
            bis = [bi for bi, b in enumerate(bodies) if b.joint == j and b.joint != 0]
            if bis:
                starts = np.cumsum([0] + [len(bodies[bi].hull) for bi in bis[:-1]])
                d["table_groups"].append((j, np.ascontiguousarray(np.concatenate([bodies[bi].hull for bi in bis]).T),
                                          starts, np.array(bis)))
            bis = [bi for bi, b in enumerate(bodies) if b.joint == j]
            if j and bis:
                d["rvert_groups"].append((j, np.array(bis), np.ascontiguousarray(d["rverts"][bis].reshape(-1, 3).T)))
        # the moving bodies in the order of rvert_groups, and whether joint i moves each (6, nb_moving)
        d["rvert_bodies"] = np.concatenate([bis for _, bis, _ in d["rvert_groups"]])
        d["rvert_moved"] = d["moved"][d["rvert_bodies"]].T
        nbm = len(d["rvert_bodies"])  # their 8 nbm columns ordered by vertex, then body
        d["rvert_order"] = (np.arange(nbm)[None, :] * 8 + np.arange(8)[:, None]).reshape(-1)
        # each joint's columns of the concatenated vertices (3, 8 nb_moving), and their reps
        widths = [P.shape[1] for _, _, P in d["rvert_groups"]]
        ends = np.cumsum(widths).tolist()
        d["rvert_slices"] = [(j, P, slice(e - wd, e)) for (j, _, P), wd, e in zip(d["rvert_groups"], widths, ends)]
        d["rvert_width"] = int(sum(widths))
        d["reps_moving"] = d["reps"][d["rvert_bodies"]]
        # all of them side by side: where each body's vertices start in the concatenated heights, the
        # bodies in that order and their joints
        tg = d["table_groups"]
        d["table_starts"] = np.cumsum([0] + [len(bodies[bi].hull) for _, _, _, bis in tg for bi in bis])[:-1]
        d["table_bodies"] = np.concatenate([bis for _, _, _, bis in tg])
        d["table_joints"] = d["bjoint"][d["table_bodies"]]
        widths = [V.shape[1] for _, V, _, _ in tg]
        ends = np.cumsum(widths).tolist()
        d["table_slices"] = [(j, V, slice(e - wd, e)) for (j, V, _, _), wd, e in zip(tg, widths, ends)]
        d["table_width"] = int(sum(widths))
        geo = robot_geometry(tool)
        w2b = load_ur5().chain.world_to_base
        d["_place"] = [(w2b @ b.placement) if b.joint == 0 else np.asarray(b.placement) for b in geo.bodies]
        d["place"] = np.array(d["_place"])  # (nb, 4, 4)
        d["_geoms"] = [b.geometry for b in geo.bodies]
        d["_objs"] = [fcl.CollisionObject(b.geometry, fcl.Transform()) for b in geo.bodies]
        for v in d.values():
            if isinstance(v, np.ndarray):
                v.setflags(write=False)
        cache[tool] = d
        return d

    def exact(self, F: np.ndarray, bi: int, k: int) -> tuple[float, np.ndarray]:
        """python-fcl signed distance [m] of body bi to box k at frames F (7, 4, 4), and the unit
        direction u that separates them (from the box towards the body)."""
        b = self.bodies[bi]
        d, res = self._distance(F, bi, k)
        p1, p2 = (np.asarray(p, float) for p in res.nearest_points)
        v = (p1 - p2) * (1.0 if d >= 0 else -1.0)
        nv = np.linalg.norm(v)
        if nv < 1e-7:  # touching: the box face whose separation is largest
            c = F[b.joint][:3, :3] @ b.centre + F[b.joint][:3, 3]
            loc = self.R[k].T @ (c - self.o[k]) / self.H[k]
            i = int(np.argmax(np.abs(loc)))
            v = self.R[k][:, i] * np.sign(loc[i] or 1.0)
            nv = 1.0
        return d, v / nv

    def _distance(self, F: np.ndarray, bi: int, k: int) -> tuple[float, object]:
        """python-fcl signed distance [m] of body bi to box k at frames F (7, 4, 4), and its result."""
        import fcl

        T = F[self.bodies[bi].joint] @ self._place[bi]
        obj = self._objs[bi]
        obj.setTransform(fcl.Transform(T[:3, :3], T[:3, 3]))
        return fcl_signed_distance(obj, self._box_objs[k], self._geoms[bi], self._box_geoms[k])

    def distances(self, F: np.ndarray, j, b, k) -> np.ndarray:
        """python-fcl signed distances (p,) [m] of body b[i] to box k[i] at frames F[j[i]] (F: (n, 7, 4, 4));
        each body posed once for a run of entries with the same sample and body."""
        import fcl

        out = np.empty(len(j))
        first = np.ones(len(j), bool)  # the first entry of each run of one sample and body
        first[1:] = (j[1:] != j[:-1]) | (b[1:] != b[:-1])
        f = np.nonzero(first)[0]
        T = np.matmul(F[j[f], self.bjoint[b[f]]], self.place[b[f]])  # each what F[j, joint] @ placement gives
        R, t = T[:, :3, :3], T[:, :3, 3]
        tf = fcl.Transform()  # one transform, set in place for each pose (fcl copies it into the object)
        p = -1
        for i, (new, bi, kk) in enumerate(zip(first.tolist(), b.tolist(), k.tolist())):
            obj = self._objs[bi]
            if new:
                p += 1
                tf.setRotation(R[p])
                tf.setTranslation(t[p])
                obj.setTransform(tf)
            out[i] = _fcl_distance_value(obj, self._box_objs[kk], self._geoms[bi], self._box_geoms[kk])
        return out

    def box_support(self, k: int, u: np.ndarray) -> float:
        """max over box k of u . y [m]."""
        return float(u @ self.o[k] + np.abs(u @ self.R[k]) @ self.H[k])


_JOINTS = np.arange(1, 7)[:, None]  # the joint frames' indices in _frames, as a column
_ROWS = np.arange(3)[None, :]


def _axis_columns(axes: np.ndarray):
    """(columns (6, 1), signs (6, 1)) where every axis of axes (6, 3) is +-1 times a unit coordinate
    vector (joint i's axis in base is then that column of its rotation, times the sign), else None."""
    cols, signs = [], []
    for a in axes:
        c = int(np.argmax(np.abs(a)))
        if abs(a[c]) != 1.0 or np.count_nonzero(a) != 1:
            return None
        cols.append(c)
        signs.append(float(a[c]))
    out = np.array(cols)[:, None], np.array(signs)[:, None]
    for arr in out:
        arr.setflags(write=False)
    return out


def _world(scene: Scene) -> _World:
    """The :class:`_World` of ``scene``, kept per thread for the last few scenes (keyed by the tool and
    the boxes' names, centres, sizes and angles): building one (python-fcl objects, stacked bounds)
    costs more than a warm nudge's certification. Its python-fcl objects are posed per query, so a
    world is never shared between threads."""
    key = (scene.tool, tuple((b.name, np.asarray(b.center, float).tobytes(), np.asarray(b.size, float).tobytes(),
                              np.asarray(b.rpy, float).tobytes()) for b in scene.obstacles))
    cache = _WORLDS.__dict__.setdefault("worlds", {})
    w = cache.get(key)
    if w is None:
        w = _World(scene)
        if len(cache) >= 8:
            cache.pop(next(iter(cache)))
        cache[key] = w
    return w


_WORLDS = threading.local()
_HOOK = threading.local()  # .fn: the running solve's per-iteration function (x, f, g) -> stop


@functools.lru_cache(maxsize=4)
def _iteration_callback(nx: int, ng: int, np_: int):
    """A CasADi iteration callback for nlpsols with these sizes: it hands (x, f, g) of each iterate
    to this thread's ``_HOOK.fn`` (none: nothing) and stops the solver where that returns True."""
    import casadi as ca

    class _Callback(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.construct("clearance_nudge_iteration", {})

        def get_n_in(self):
            return ca.nlpsol_n_out()

        def get_n_out(self):
            return 1

        def get_name_in(self, i):
            return ca.nlpsol_out(i)

        def get_name_out(self, i):
            return "ret"

        def get_sparsity_in(self, i):
            n = {"f": 1, "x": nx, "lam_x": nx, "g": ng, "lam_g": ng, "lam_p": np_}[ca.nlpsol_out(i)]
            return ca.Sparsity.dense(n, 1)

        def eval(self, arg):
            fn = getattr(_HOOK, "fn", None)
            stop = fn is not None and fn(np.array(arg[0]).ravel(), float(arg[1]), np.array(arg[2]).ravel())
            return [1 if stop else 0]

    return _Callback()


def _frames(Q: np.ndarray) -> np.ndarray:
    """Poses (n, 7, 4, 4) in ``base``: index 0 the identity (fixed bodies are stored in base), 1..6 the joints."""
    J = joint_poses(Q)
    F = np.empty(Q.shape[:-1] + (7, 4, 4))
    F[..., 0, :, :] = _EYE4
    F[..., 1:, :, :] = J
    return F


_EYE4 = np.eye(4)
_EYE4.setflags(write=False)


def _sphere_bounds(w: _World, F: np.ndarray) -> np.ndarray:
    """Lower bounds (n, nb, K) [m] from each body's bounding sphere; the table column is exact
    (:func:`_table_distance`); inf for unchecked pairs (the fixed bodies, ``base_link``, and the
    table: the only ones, and the table's column is inf there)."""
    n, K, nb = F.shape[0], len(w.box_names), len(w.bodies)
    T = F[:, w.bjoint]  # (n, nb, 4, 4)
    C = np.matmul(T[..., :3, :3], w.centres[None, :, :, None])[..., 0] + T[..., :3, 3]  # (n, nb, 3)
    loc = C @ w.Rflat
    loc -= w.oR
    np.abs(loc, out=loc)
    loc = loc.reshape(n, nb, K, 3)
    loc -= w.H
    lb = _box_gap(loc)
    lb -= w.radii[None, :, None]
    _table_distance(w, F, lb[:, :, -1])
    return lb


def _box_gap(g: np.ndarray) -> np.ndarray:
    """|max(g, 0)| where some g_i > 0, else max_i g_i (here: their sum, one of them 0), over the last
    axis (3) of g [m]: the distance of a point from a box given its per-axis gaps g_i = |x_i| - H_i.

    Element-wise over the three components (a reduction over a last axis of 3 costs numpy a loop
    per row); bit for bit ``sqrt(square(max(g, 0)).sum(-1)) + min(g.max(-1), 0)``.
    """
    p = np.maximum(g, 0)
    p *= p
    out = p[..., 0] + p[..., 1]
    out += p[..., 2]
    np.sqrt(out, out=out)
    m = np.maximum(g[..., 0], g[..., 1])
    np.maximum(m, g[..., 2], out=m)
    np.minimum(m, 0, out=m)
    out += m
    return out


def _vertex_bounds(w: _World, F: np.ndarray, j: np.ndarray, b: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Lower bounds (p,) [m] for the pairs (sample j, body b, box k): the body as conv(verts) + ball(eps);
    along box axis i its extent [lo, hi] gives the separation g_i = max(lo - H_i, -H_i - hi);
    |max(g, 0)| if some g_i > 0, else max_i g_i."""
    T = F[j, w.bjoint[b]]  # (p, 4, 4)
    V = np.matmul(w.verts[b], np.swapaxes(T[:, :3, :3], 1, 2)) + T[:, None, :3, 3]
    local = np.matmul(np.swapaxes(w.R[k], 1, 2), np.swapaxes(V - w.o[k][:, None, :], 1, 2))  # (p, 3, N)
    eps, Hk = w.eps[b][:, None], w.H[k]
    hi = local.max(axis=2)
    hi += eps
    lo = local.min(axis=2)
    lo -= eps
    lo -= Hk
    np.negative(Hk, out=Hk)
    Hk -= hi
    g = np.maximum(lo, Hk, out=lo)  # max(lo - H, -H - hi)
    # the reductions over 3 element-wise (bit for bit the same)
    gmax = np.maximum(g[:, 0], g[:, 1])
    np.maximum(gmax, g[:, 2], out=gmax)
    pp = np.maximum(g, 0)
    pp *= pp
    r = pp[:, 0] + pp[:, 1]
    r += pp[:, 2]
    np.sqrt(r, out=r)
    return np.where(gmax > 0, r, gmax)


def _cheap_bounds(w: _World, F: np.ndarray) -> np.ndarray:
    """The cheap lower bounds (n, nb, K) [m] of every pair: bounding spheres, then the vertex bound."""
    lb = _sphere_bounds(w, F)
    j, b, k = np.nonzero(np.isfinite(lb))
    keep = k < len(w.box_names) - 1
    j, b, k = j[keep], b[keep], k[keep]
    if len(j):
        lb[j, b, k] = np.maximum(lb[j, b, k], _vertex_bounds(w, F, j, b, k))
    return lb


def _table_distance(w: _World, F: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The python-fcl distance (n, nb) [m] of each body to the table: its lowest hull vertex's z
    (the table is a box 4 m wide whose top is z = 0; the robot reaches less than 1 m); inf for a
    body not checked against the table (``base_link``). Written into ``out`` (n, nb) where given."""
    n = F.shape[0]
    if out is None:
        out = np.empty((n, len(w.bodies)))
    out[...] = np.inf
    # (n, P): heights of the bodies' hull vertices less their frame's, each joint's one matrix product
    # (written in place into its columns: the same product)
    z = np.empty((n, w.table_width))
    for j, V, sl in w.table_slices:
        np.matmul(F[:, j, 2, :3], V, out=z[:, sl])
    bis = w.table_bodies
    out[:, bis] = np.minimum.reduceat(z, w.table_starts, axis=1) + F[:, w.table_joints, 2, 3] - w.hull_eps[bis]
    return out


def model_lower_bounds(Q, scene: Scene) -> np.ndarray:
    """The certification's cheap lower bounds (n, nb, K) [m] on the python-fcl signed distance of each
    body of :func:`body_models` (scene's tool) to each obstacle and the table (last), at Q (n, 6).

    ``inf`` where a pair is not checked (``base_link`` and the table).
    """
    Q = np.atleast_2d(np.asarray(Q, float))
    w = _World(scene)
    return _cheap_bounds(w, _frames(Q))


def _axis_radii(w: _World, F: np.ndarray) -> np.ndarray:
    """rho (n, nb, 6) [m]: a bound of the largest distance of each body from each joint axis
    (8 vertices grown by a containing ball; 0 where the joint does not move the body)."""
    n = F.shape[0]
    o = F[:, 1:, :3, 3]  # (n, 6, 3)
    o0, o1, o2 = o[..., 0], o[..., 1], o[..., 2]
    oo = o0 * o0 + o1 * o1 + o2 * o2  # |o|^2 (n, 6), as einsum sums it
    # the 8 vertices of the bodies on each joint j in base, (n, 3, 8 nb_j), each joint's one matrix
    # product (3 n, 3) @ (3, 8 nb_j), then all of them (n, 3, 8 nb_moving), and their distances from
    # all six axes at once (the pairs a joint does not move are dropped at the end): fewer, larger
    # products than one per joint and sample, with the same entries bit for bit where tested
    # (tests/test_nlp_certificate.py compares with the per-joint form; a BLAS kernel could round a
    # product's last bit differently with its shape, as the table's product does with its rows).
    # The rotations joint-major (6, n, 3, 3), so that each joint's (3 n, 3) is a view of one copy.
    Fr = np.ascontiguousarray(F[:, 1:, :3, :3].transpose(1, 0, 2, 3))
    X = np.empty((n, 3, w.rvert_width))
    for j, P, sl in w.rvert_slices:
        np.add((Fr[j - 1].reshape(3 * n, 3) @ P).reshape(n, 3, -1), F[:, j, :3, 3:4], out=X[:, :, sl])
    xx = X[:, 0] * X[:, 0] + X[:, 1] * X[:, 1] + X[:, 2] * X[:, 2]  # |X|^2 (n, 8 nb_moving), as einsum sums it
    r2 = o @ X  # (n, 6, 8 nb_moving): squared distance from each joint's origin, xx - 2 o.X + |o|^2
    r2 *= 2
    np.subtract(xx[:, None, :], r2, out=r2)
    r2 += oo[:, :, None]
    a = _joint_axes(w, F)  # (n, 6, 3)
    along = a @ X
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    oa = o0 * a0 + o1 * a1 + o2 * a2  # o . a (n, 6), as einsum sums it
    along -= oa[:, :, None]
    np.multiply(along, along, out=along)  # along**2
    r2 -= along
    v = r2[:, :, w.rvert_order].reshape(n, 6, 8, -1)  # (n, 6, 8, nb_moving)
    # the largest of each body's 8 (sqrt and max(., 0) are monotone: the max first, then one sqrt)
    d = v.max(axis=2)  # (n, 6, nb_moving)
    np.maximum(d, 0, out=d)
    np.sqrt(d, out=d)
    d += w.reps_moving
    rho = np.zeros((n, len(w.bodies), 6))
    rho[:, w.rvert_bodies] = np.swapaxes(np.where(w.rvert_moved, d, 0.0), 1, 2)
    return rho


def _joint_axes(w: _World, F: np.ndarray) -> np.ndarray:
    """(n, 6, 3): each joint's axis in ``base`` at frames F (n, 7, 4, 4)."""
    if w.axis_cols is None:
        return np.einsum("nkij,kj->nki", F[:, 1:, :3, :3], w.axes)
    cols, signs = w.axis_cols
    return F[:, _JOINTS, _ROWS, cols] * signs  # (n, 6, 3): +-1 times a column, exactly


def _motion(w: _World, dq: np.ndarray, rho: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Motion bounds for joint changes up to dq (n, 6) from the configurations of frames F:

    D (n, nb) [m], of the displacement of any point of each body, and Dz (n, nb), of its vertical
    displacement (the table's distance is the body's lowest z): joint i's rotation moves a point
    vertically at most |e_z x a_i| times its distance from the axis.
    """
    contrib = dq[:, None, :] * w.rmoved[None]  # (n, nb, 6): dq R where joint i moves the body, else 0 (dq finite)
    cum = np.empty_like(contrib)  # the sums over i' >= i, from the last joint (np.cumsum's order)
    cum[..., 5] = contrib[..., 5]
    for i in range(4, -1, -1):
        np.add(cum[..., i + 1], contrib[..., i], out=cum[..., i])
    distal = cum - contrib  # sum over i' > i
    arm = (rho + distal) * w.moved[None]  # (n, nb, 6)
    if w.axis_cols is None:
        az = _joint_axes(w, F)[:, :, 2]  # (n, 6): z of each joint axis in base
    else:  # the z of +-1 times a column of each joint's rotation, as _joint_axes gives it
        cols, signs = w.axis_cols
        az = F[:, _JOINTS[:, 0], 2, cols[:, 0]] * signs[:, 0]
    tilt = np.sqrt(np.maximum(1 - az**2, 0))  # |e_z x a_i|
    return np.einsum("ni,nbi->nb", dq, arm), np.einsum("ni,nbi->nb", dq * tilt, arm)


def _grid(knots: np.ndarray, per_segment: int) -> np.ndarray:
    """per_segment equal steps on each knot interval, then 1: bit for bit the concatenated
    ``np.linspace(knots[i], knots[i + 1], per_segment + 1)[:-1]`` (i * step + start, step = delta / per_segment)."""
    step = (knots[1:] - knots[:-1]) / per_segment
    y = np.arange(per_segment, dtype=float)[None, :] * step[:, None] + knots[:-1, None]
    return np.concatenate([y.reshape(-1), [1.0]])


@dataclass
class _Cert:
    ok: bool
    reason: str
    min_clearance: float  # smallest python-fcl clearance at a sample [m]
    s: np.ndarray  # samples (after refinement)
    F: np.ndarray  # their frames
    lb: np.ndarray  # (n, nb, K) clearance: exact where computed, else a lower bound
    D: np.ndarray  # (n, nb, K) motion bounds of the covering intervals
    where: tuple = ()  # (s, body, box) of the worst entry when not ok
    samples: object = None  # the _Samples behind it


class _Samples:
    """Samples of one path with their frames, clearance bounds and axis radii, grown by refinement.

    lb holds, per (sample, body, box), the best lower bound known: the bounding sphere's at first,
    the vertex bound or python-fcl's distance once asked for (``tighten``); level says which.
    Per sample also q and |q''| (n, 6); per interval between neighbouring samples the path and |q''|
    at its midpoint (qm, q2m) and the bounds of |q(s') - q(s_j)| over its two halves (right: the
    half beside its first sample, left: the half beside its second). A refinement computes all of
    these for its new samples and intervals only; a new sample at an interval's midpoint takes that
    midpoint's values.
    """

    def __init__(self, w: _World, path: JointPath, s: np.ndarray):
        self.w, self.path = w, path
        nb, K = len(w.bodies), len(w.box_names)
        self.s = np.zeros(0)
        self.q, self.q2 = np.zeros((0, 6)), np.zeros((0, 6))
        self.F = np.zeros((0, 7, 4, 4))
        self.lb, self.level = np.zeros((0, nb, K)), np.zeros((0, nb, K), np.int8)  # 0 sphere, 1 vertex, 2 exact
        self.rho = np.zeros((0, nb, 6))
        self._ivs = np.zeros((0, 4, 6))
        self.qm, self.q2m, self.right, self.left = (self._ivs[:, i] for i in range(4))
        self.add(s)

    def add(self, s_new: np.ndarray) -> None:
        """Add the samples s_new (those not there yet)."""
        s_new = np.asarray(s_new, float)
        # those not there yet, sorted (np.setdiff1d's result: with none there, np.unique's)
        s_new = np.setdiff1d(s_new, self.s) if len(self.s) else np.unique(s_new)
        if len(s_new):
            q, q2 = self.path.evaluate(s_new, (0, 2))  # bit for bit path(s_new), path(s_new, 2)
            self._insert(s_new, self._rows(q, np.abs(q2)))

    def split(self, iv: np.ndarray) -> None:
        """Add the midpoints of the intervals iv (indices into the intervals: [s[i], s[i + 1]]), whose
        path values are known.

        (Computing them ahead, with the midpoints of their halves, would save a batch where the next
        refinement adds those; but a batch's size changes the last bits of some bounds (the table's
        distance through its matrix product), and the certificate stays what it was bit for bit.)
        """
        iv = np.unique(iv)
        lo, hi = self.s[iv], self.s[iv + 1]
        m = (hi + lo) / 2
        keep = (m != lo) & (m != hi)  # an interval too short to halve keeps its ends
        if np.any(keep):
            iv = iv[keep]
            self._insert(m[keep], self._rows(self.qm[iv], self.q2m[iv]))

    def _rows(self, q: np.ndarray, q2: np.ndarray) -> dict:
        """The per-sample values of new samples with path values q and |q''| (p, 6)."""
        w = self.w
        F = _frames(q)
        return {"q": q, "q2": q2, "F": F, "lb": _sphere_bounds(w, F), "rho": _axis_radii(w, F)}

    def _insert(self, s_new: np.ndarray, new: dict) -> None:
        """Insert samples s_new (sorted, none there yet) with their rows (:meth:`_rows`); merge by position."""
        w = self.w
        lev = np.zeros(new["lb"].shape, np.int8)
        lev[:, :, -1] = 2  # the table's distance is exact
        new = dict(new, s=s_new, D=np.empty_like(new["lb"]), level=lev)
        n0, n = len(self.s), len(self.s) + len(s_new)
        if n0 == 0:
            for name, v in new.items():
                setattr(self, name, v)
            is_new = np.ones(n, bool)
        else:
            pos = np.searchsorted(self.s, s_new) + np.arange(len(s_new))
            is_new = np.zeros(n, bool)
            is_new[pos] = True
            old = np.nonzero(~is_new)[0]
            for name, v in new.items():
                cur = getattr(self, name)
                out = np.empty((n,) + cur.shape[1:], cur.dtype)
                out[old] = cur
                out[pos] = v
                setattr(self, name, out)
        # the intervals: those between two old neighbours keep their values, the others are computed
        stale = is_new[:-1] | is_new[1:]
        t = np.nonzero(stale)[0]
        ivs = np.empty((n - 1, 4, 6))  # per interval: q and |q''| at its midpoint, the bounds of its halves
        L = np.empty((n - 1, len(w.bodies)))
        if n0:
            kept = np.nonzero(~stale)[0]
            old_iv = np.cumsum(~is_new)[kept] - 1  # the old index of their first sample
            ivs[kept] = self._ivs[old_iv]
            L[kept] = self.L[old_iv]
        if len(t):
            s, q, q2 = self.s, self.q, self.q2
            mids = (s[t + 1] + s[t]) / 2
            qm, q2m = self.path.evaluate(mids, (0, 2))
            q2m = np.abs(q2m)
            h = (mids - s[t])[:, None]
            qa, qb, q2a, q2b = q[t], q[t + 1], q2[t], q2[t + 1]
            ivs[t, 0], ivs[t, 1] = qm, q2m
            ivs[t, 2] = np.abs(qm - qa) + h**2 / 8 * np.maximum(q2a, q2m)  # half [s_j, mid_j]
            ivs[t, 3] = np.abs(qb - qm) + h**2 / 8 * np.maximum(q2b, q2m)  # half [mid_j, s_j+1]
            # the table's second-order bound over the interval (see motion)
            E = (s[t + 1] - s[t])[:, None] ** 2 / 8 * np.maximum(q2a, q2b)  # (p, 6)
            ht = self.lb[:, :, -1]  # (n, nb)
            L[t] = (np.minimum(ht[t], ht[t + 1]) - np.abs(qb - qa).sum(1)[:, None] ** 2 * w.rmax[None] / 8
                    - E @ w.rmoved.T)
        self._ivs, self.L = ivs, L
        self.qm, self.q2m, self.right, self.left = ivs[:, 0], ivs[:, 1], ivs[:, 2], ivs[:, 3]
        # the samples whose motion bound is to be computed (again): the ends of the new intervals
        self.stale = is_new
        is_new[t] = True
        is_new[t + 1] = True

    def cover(self) -> np.ndarray:
        """Dq (n, 6): bound of |q(s') - q(s_j)| over the covering interval of each sample s_j (the
        halves of the intervals beside it): |q(mid) - q(s_j)| plus h^2/8 max|q''| on each half
        (q'' is linear between samples, which never straddle a knot)."""
        dq = np.zeros_like(self.q)
        dq[:-1] = self.right
        dq[1:] = np.maximum(dq[1:], self.left)
        return dq

    def motion(self) -> np.ndarray:
        """(n, nb, K) motion bound of each pair over each sample's covering interval [m].

        For the table (whose column of ``lb`` is a lower bound of each body's lowest point), also a
        second-order bound over the intervals between neighbouring samples, and the smaller of the
        two is kept: on [s_j, s_j+1] the spline is the chord plus e with |e_i| <= h^2/8 max|q_i''|
        (q'' is linear between samples, which never straddle a knot); along the chord every point's
        height is within M/8 of its linear interpolation, M = (sum_i |dq_i|)^2 max_i R_ib bounding
        |d^2 p/dt^2| on a revolute chain; e moves a point by at most sum_i |e_i| R_ib. So the lowest
        point keeps min(lb_j, lb_j+1) - M/8 - sum_i E_i R_ib over the interval, and sample j, whose
        cover lies in the two intervals beside it, the smaller of their two bounds.

        The bounds are kept: a refinement computes them for its new samples and their neighbours
        only (a sample's bound depends on the intervals beside it alone).
        """
        r = np.nonzero(self.stale)[0]
        if len(r):
            self.D[r] = self._motion_at(r)
            self.stale[:] = False
        return self.D

    def _motion_at(self, r: np.ndarray) -> np.ndarray:
        """The motion bounds (len(r), nb, K) of the samples r (see :meth:`motion`)."""
        n = len(self.s)
        D, Dz = _motion(self.w, self.cover()[r], self.rho[r], self.F[r])
        out = np.empty(D.shape + (len(self.w.box_names),))
        out[:, :, :-1] = D[:, :, None]
        if n >= 2:
            h = self.lb[r, :, -1]  # (p, nb)
            # the smaller bound of the intervals beside each sample, r - 1 and r (inf where there is none)
            Lpad = np.empty((n + 1, h.shape[1]))
            Lpad[0] = Lpad[n] = np.inf
            Lpad[1:n] = self.L
            Lj = np.minimum(Lpad[r + 1], Lpad[r])
            with np.errstate(invalid="ignore"):
                np.minimum(Dz, np.where(np.isfinite(h), h - Lj, np.inf), out=out[:, :, -1])
        else:
            out[:, :, -1] = Dz  # the table
        return out

    def tighten(self, mask: np.ndarray) -> None:
        """Where ``mask`` (n, nb, K): the vertex bound first, then python-fcl's distance if still in ``mask``."""
        j, b, k = np.nonzero(mask & (self.level == 0))
        if len(j):
            self.lb[j, b, k] = np.maximum(self.lb[j, b, k], _vertex_bounds(self.w, self.F, j, b, k))
            self.level[j, b, k] = 1
        return j, b, k

    def make_exact(self, mask: np.ndarray) -> None:
        """Replace the bound by python-fcl's distance where ``mask`` (n, nb, K) and not yet exact."""
        j, b, k = np.nonzero(mask & (self.level < 2))
        if len(j):
            self.lb[j, b, k] = np.maximum(self.lb[j, b, k], self.w.distances(self.F, j, b, k))
            self.level[j, b, k] = 2

    def exact_at(self, i: tuple) -> float:
        """python-fcl's distance at the entry i = (sample, body, box), made exact; the entry's new bound."""
        if self.level[i] < 2:
            self.lb[i] = max(self.lb[i], self.w._distance(self.F[i[0]], int(i[1]), int(i[2]))[0])
            self.level[i] = 2
        return float(self.lb[i])


def _min_exact(S: _Samples) -> float:
    """The smallest clearance at the samples [m]: python-fcl's, found by branch and bound over the bounds.

    Each step makes the smallest bound exact (the first in C order among equal ones) until the
    smallest is exact. Bounds only grow, and an exact bound E is never passed: no entry whose bound
    exceeds E is ever the smallest, so the steps run over the entries at or below E alone (in C order).
    """
    lb = np.where(np.isfinite(S.lb), S.lb, np.inf)
    flat = lb.reshape(-1)
    exact = flat[S.level.reshape(-1) == 2]
    E = exact.min() if len(exact) else np.inf
    if not np.isfinite(E):  # no exact bound to stop at: over all entries
        for _ in range(64):
            i = np.unravel_index(int(np.argmin(lb)), lb.shape)
            if S.level[i] == 2 or not np.isfinite(lb[i]):
                break
            lb[i] = S.exact_at(i)
        return float(lb.min())
    cand = np.nonzero(flat <= E)[0]
    vals = flat[cand]
    nb, K = lb.shape[1], lb.shape[2]
    level = S.level
    for _ in range(64):
        c = int(np.argmin(vals))
        j, r = divmod(int(cand[c]), nb * K)
        i = (j,) + divmod(r, K)
        if level[i] == 2:  # (the entries here are finite: at most E)
            break
        vals[c] = S.exact_at(i)
    return float(vals.min())


def _certify(w: _World, path: JointPath, margin: float, per_segment: int, depth: int = REFINE_DEPTH) -> _Cert:
    S = _Samples(w, path, _grid(path.knots, per_segment))
    for level in range(depth + 1):
        D = S.motion()
        S.tighten(S.lb - D < margin)
        S.make_exact(S.lb - D < margin)
        slack = S.lb - D
        bad = (slack < margin).any(axis=(1, 2))
        hard = (S.lb < margin).any(axis=(1, 2))
        if not bad.any():
            return _Cert(True, "", _min_exact(S), S.s, S.F, S.lb, D, (), S)
        if hard.any() or level == depth:
            j = int(np.argmax(hard)) if hard.any() else int(np.argmax(bad))
            bi, k = np.unravel_index(int(np.argmin(slack[j])), slack[j].shape)
            what = "clearance below the margin" if hard.any() else \
                f"not certified between samples after {depth} halvings"
            reason = (f"s = {S.s[j]:.4f}: {w.bodies[bi].name} - {w.box_names[k]}: clearance "
                      f"{S.lb[j, bi, k] * 1e3:.2f} mm, motion bound {D[j, bi, k] * 1e3:.2f} mm, "
                      f"margin {margin * 1e3:.1f} mm: {what}")
            return _Cert(False, reason, _min_exact(S), S.s, S.F, S.lb, D,
                         (float(S.s[j]), w.bodies[bi].name, w.box_names[k]), S)
        j = np.nonzero(bad)[0]  # halve the intervals on both sides of each sample whose cover is not certified
        S.split(np.concatenate([j[j > 0] - 1, j[j < len(S.s) - 1]]))
    raise AssertionError("unreachable")  # pragma: no cover


def certify_path(path: JointPath, scene: Scene, margin: float, per_segment: int = 16) -> tuple[bool, float, str]:
    """Whether the spline ``path`` keeps python-fcl clearance >= ``margin`` [m] from the scene's boxes
    and the table at every s in [0, 1] (see the module docstring).

    Returns:
        (ok, smallest clearance found at a sample [m], reason ('' when ok)).
    """
    if not isinstance(path, JointPath):
        raise InvalidInputError("path", "a JointPath", type(path).__name__)
    c = _certify(_world(scene), path, _pos("margin", margin, allow_zero=True), int(per_segment))
    return c.ok, c.min_clearance, c.reason


# ----------------------------------------------------------------------------- the NLP

class _Layout:
    """Named blocks of one flat CasADi parameter vector (column-major, like CasADi's reshape)."""

    def __init__(self, blocks: list[tuple[str, tuple[int, int]]]):
        self.blocks, off = {}, 0
        for name, shape in blocks:
            self.blocks[name] = (off, shape)
            off += shape[0] * shape[1]
        self.size = off

    def sym(self, p, name: str):
        import casadi as ca

        off, (r, c) = self.blocks[name]
        return ca.reshape(p[off:off + r * c], r, c)

    def pack(self, values: dict) -> np.ndarray:
        return self.pack_into(np.zeros(self.size), values)

    def pack_into(self, out: np.ndarray, values: dict, prefix: str = "") -> np.ndarray:
        """Write the blocks ``prefix + name`` of ``values`` into the flat vector ``out``, in place."""
        for name, v in values.items():
            off, (r, c) = self.blocks[prefix + name]
            a = np.asarray(v, float)
            if a.ndim <= 1 and a.size == r * c:  # a flat block: its entries in order
                out[off:off + r * c] = a.reshape(-1)
            else:
                out[off:off + r * c] = np.broadcast_to(a, (r, c)).reshape(-1, order="F")
        return out


def _slot_blocks(m: int, N: int) -> list:
    return [("bs", (m, 1)), ("sel", (6, 1)), ("V", (N, 3)), ("w", (N, 1)), ("c", (3, 1)), ("ul0", (3, 1)),
            ("cut", (1, 1)), ("Rc", (1, 1)), ("u", (3, 1)), ("hO", (1, 1)), ("eps", (1, 1))]


def _smin(a, b):
    """Smooth minimum of two SX values, never above min(a, b)."""
    import casadi as ca

    m = ca.fmin(a, b)
    return m - ca.log(ca.exp(-BETA * (a - m)) + ca.exp(-BETA * (b - m))) / BETA


def _slot_sep(q, P: dict):
    """The NLP's separation bound [m] of one slot (see the module docstring) at q (6,) SX."""
    import casadi as ca

    Ts = joint_poses_casadi(q)
    R = sum(P["sel"][j] * Ts[j][:3, :3] for j in range(6))
    t = sum(P["sel"][j] * Ts[j][:3, 3] for j in range(6))
    ul = R.T @ P["u"]
    pv = P["V"] @ ul
    m = ca.mmin(pv)
    near = m - ca.log(ca.dot(P["w"], ca.exp(-BETA * (pv - m)))) / BETA
    d = ul - P["ul0"]
    far = ca.dot(ul, P["c"]) + P["cut"] - P["Rc"] * ca.sqrt(ca.dot(d, d) + SMOOTH**2)
    return ca.dot(P["u"], t) + _smin(near, far) - P["eps"] - P["hO"]


def slot_function(scene: Scene, body: str, box: str, q_ref):
    """The NLP's clearance bound of one (body, box) pair as a CasADi Function q (6,) -> [m], set up
    at the configuration ``q_ref`` (6,) as :func:`nudge` sets up a slot: the separating direction of
    python-fcl's witness points there, the 24 hull vertices lowest along it. For every q its value is
    at most python-fcl's signed distance; at q_ref it is that distance less the log-sum-exp smoothing
    (at most log(24) / BETA, 0.8 mm at BETA = 4000; 0.35 mm for a box face) and a tool cylinder's hull_eps.

    Raises:
        InvalidInputError: an unknown body or box name, a fixed body (``base_link``), a bad q_ref.
    """
    import casadi as ca

    w = _World(scene)
    names = [b.name for b in w.bodies]
    if body not in names or w.bodies[names.index(body)].joint == 0:
        raise InvalidInputError("body", f"one of {[b.name for b in w.bodies if b.joint]}", body)
    if box not in w.box_names:
        raise InvalidInputError("box", f"one of {list(w.box_names)}", box)
    q_ref = _vec("q_ref", q_ref, 6)
    bi, k = names.index(body), w.box_names.index(box)
    vals, _, _ = _slot_values(w, np.r_[1.0, np.zeros(7)], _frames(q_ref[None])[0], bi, k, 0.0)
    lay = _Layout(_slot_blocks(8, N_SLOT))
    q = ca.SX.sym("q", 6)
    P = {n: lay.sym(ca.DM(lay.pack(vals)), n) for n, _ in _slot_blocks(8, N_SLOT)}
    return ca.Function(f"clearance_{body}_{box}", [q], [_slot_sep(q, P)], ["q"], ["clearance"])


class _Rows:
    """Constraint rows that each depend on one configuration q = W_all b (b: spline basis weights).

    Row derivatives come from 6-vectors: d row / d W_i = b_i grad_q row, and the Lagrangian Hessian
    block (i, j) gets lam b_i b_j hess_q row; CasADi's own AD would not see this structure.
    """

    def __init__(self, m: int):
        self.m = m
        self.e, self.J, self.H = [], [], []  # values; (1, 6(m-1)) rows; (b, H_q) pairs

    def add(self, builder, q, b=None, index: int | None = None, curvature: bool = True):
        """Row builder(qs) at q (SX 6) = W_all b, or at waypoint ``index`` (1..m-1) when b is None.

        curvature: False leaves the row's curvature out of the Lagrangian's Hessian."""
        import casadi as ca

        qs = ca.SX.sym("q", 6)
        e = builder(qs)
        grad = ca.gradient(e, qs)
        hess = ca.hessian(e, qs)[0] if curvature else ca.SX(6, 6)
        e, grad, hess = ca.substitute([e, grad, hess], [qs], [q])
        n = self.m - 1
        if b is None:
            w = ca.DM.zeros(n, 1)
            w[index - 1] = 1
            self.J.append(ca.kron(w.T, grad.T))
            self.H.append((index, hess))
        else:
            self.J.append(ca.kron(b[1:].T, grad.T))
            self.H.append((b[1:], hess))
        self.e.append(e)

    def add_row(self, e, grad, b):
        """A row already built: its value e and its gradient grad (6) in q at q = W_all b; no curvature."""
        import casadi as ca

        self.J.append(ca.kron(b[1:].T, grad.T))
        self.H.append((b[1:], ca.SX(6, 6)))
        self.e.append(e)

    def hessian(self, lam):
        import casadi as ca

        n = self.m - 1
        blocks = [[ca.SX.zeros(6, 6) for _ in range(n)] for _ in range(n)]
        for r, (b, hess) in enumerate(self.H):
            if hess.nnz() == 0:
                continue
            if isinstance(b, int):
                blocks[b - 1][b - 1] += lam[r] * hess
            else:
                lh = lam[r] * hess
                for i in range(n):
                    for j in range(i, n):
                        blocks[i][j] += (b[i] * b[j]) * lh
        for i in range(n):
            for j in range(i):
                blocks[i][j] = ca.SX.zeros(6, 6)
        return ca.blockcat(blocks)


@functools.lru_cache(maxsize=4)
def _slot_row(m: int, N: int):
    """The Function (q (6), slot parameters but ``bs``) -> (separation bound, its gradient in q) of
    :func:`_slot_sep`: the same expression for every slot, built once."""
    import casadi as ca

    blocks = _slot_blocks(m, N)[1:]
    flat = ca.SX.sym("S", sum(r * c for _, (r, c) in blocks))
    S, at = {}, 0
    for n, (r, c) in blocks:
        S[n] = ca.reshape(flat[at:at + r * c], r, c)
        at += r * c
    q = ca.SX.sym("q", 6)
    e = _slot_sep(q, S)
    return ca.Function("slot_row", [q, flat], [e, ca.gradient(e, q)], {"never_inline": True})


@functools.lru_cache(maxsize=1)
def _tool0_pose():
    """The Function q (6) -> tool0's pose (4, 4) in ``base`` (:func:`joint_poses_casadi`), built once:
    called on SX arguments it repeats the expression's operations (the same values as building the
    expression there), without building the six joint products in Python again for every row."""
    import casadi as ca

    q = ca.SX.sym("q", 6)
    return ca.Function("tool0_pose", [q], [joint_poses_casadi(q)[5]])


@functools.lru_cache(maxsize=16)
def _solver(m: int, K: int, pp: int, max_iter: int, shape: tuple):
    """The CasADi nlpsols (IPOPT, and the SQP tried first) for m waypoints, K slots, pp plane points per segment and a spec's
    :meth:`NudgeSpec.shape`, with its parameter layout and row ranges."""
    import casadi as ca

    N = N_SLOT
    gi, plane, orient, held, hold = shape
    nP = (m - 1) * pp if plane == 2 else 0
    lay = _Layout([("Wraw", (6, m)), ("wts", (2, 1)), ("Ftcp", (4, 4)), ("goal", (3, 1)),
                   ("ginv", (1, 1)), ("pn", (3, 1)), ("poff", (1, 1)), ("pinv", (1, 1)), ("Bp", (nP, m)),
                   ("Rstar", (3, 3)), ("axis", (3, 1)), ("oinv", (1, 1)), ("praw", (3, m - 1)), ("hinv", (1, 1))]
                  + [(f"s{k}_{n}", sh) for k in range(K) for n, sh in _slot_blocks(m, N)])
    p = ca.SX.sym("p", lay.size)
    P = {n: lay.sym(p, n) for n in lay.blocks if not n.startswith("s")}
    W = ca.SX.sym("W", 6, m - 1)
    x = ca.vec(W)
    Wall = ca.horzcat(P["Wraw"][:, 0], W)  # (6, m)
    # objective: stay close, change smoothly
    Dl = ca.horzcat(ca.DM.zeros(6, 1), W - P["Wraw"][:, 1:])
    f = P["wts"][0] * ca.sumsqr(Dl) + P["wts"][1] * ca.sumsqr(Dl[:, 2:] - 2 * Dl[:, 1:-1] + Dl[:, :-2])

    def tcp(q):
        return _tool0_pose()(q) @ P["Ftcp"]

    R = _Rows(m)
    rows, count = {}, [0]

    def section(name, n):
        rows[name] = slice(count[0], count[0] + n)
        count[0] += n

    if gi:  # goal: (|p - goal| / tol)^2 <= 1
        R.add(lambda q: ca.sumsqr(tcp(q)[:3, 3] - P["goal"]) * P["ginv"], W[:, gi - 1], index=gi)
    section("goal", 1 if gi else 0)
    for i in held:  # orientation: (1 - cos angle) / (1 - cos tol) <= 1, of the frame (to Rstar) or one axis
        if orient == 1:
            R.add(lambda q: (1 - (ca.trace(P["Rstar"].T @ tcp(q)[:3, :3]) - 1) / 2) * P["oinv"], W[:, i - 1], index=i)
        else:
            R.add(lambda q: (1 - ca.dot(tcp(q)[:3, :3] @ P["axis"], P["Rstar"] @ P["axis"])) * P["oinv"], W[:, i - 1],
                  index=i)
    section("orient", len(held))
    if hold:  # TCP displacement bound, (|p - p_raw| / tol)^2 <= 1
        for i in range(1, m):
            R.add(lambda q, i=i: ca.sumsqr(tcp(q)[:3, 3] - P["praw"][:, i - 1]) * P["hinv"], W[:, i - 1], index=i)
    section("hold", (m - 1) * hold)
    if plane:  # plane at the waypoints, (n.p - offset) / tol in [-1, 1], and between them
        for i in range(1, m):
            R.add(lambda q: (ca.dot(P["pn"], tcp(q)[:3, 3]) - P["poff"]) * P["pinv"], W[:, i - 1], index=i)
        for j in range(nP):
            b = P["Bp"][j, :].T
            R.add(lambda q: (ca.dot(P["pn"], tcp(q)[:3, 3]) - P["poff"]) * P["pinv"], Wall @ b, b,
                  curvature=SLOT_CURVATURE[1])
    section("plane", (m - 1 + nP) if plane else 0)
    slot = _slot_row(m, N) if not SLOT_CURVATURE[0] else None
    size = sum(r * c for _, (r, c) in _slot_blocks(m, N))
    for k in range(K):
        if slot is None:
            S = {n: lay.sym(p, f"s{k}_{n}") for n, _ in _slot_blocks(m, N)}
            R.add(lambda q, S=S: _slot_sep(q, S), Wall @ S["bs"], S["bs"], curvature=SLOT_CURVATURE[0])
        else:  # one slot's row and gradient: a call of one Function (its expression is not copied K times)
            off = lay.blocks[f"s{k}_bs"][0]  # a slot's blocks lie together, bs first
            bs = p[off:off + m]
            R.add_row(*slot(Wall @ bs, p[off + m:off + size]), bs)
    section("slots", K)
    g = ca.vertcat(*R.e)
    J = ca.vertcat(*R.J)
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.shape[0])
    H = lam_f * ca.hessian(f, x)[0] + R.hessian(lam_g)
    H = ca.triu(H)
    jac_g = ca.Function("nlp_jac_g", [x, p], [g, J], ["x", "p"], ["g", "jac_g_x"])
    hess_l = ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [H], ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
    cb = _iteration_callback(x.shape[0], g.shape[0], p.shape[0])
    opts = {"print_time": False, "error_on_fail": False, "jac_g": jac_g, "hess_lag": hess_l, "iteration_callback": cb,
            **{f"ipopt.{k}": v for k, v in IPOPT_OPTIONS.items()}, "ipopt.max_iter": max_iter}
    made: list = []

    def solver():  # IPOPT, built the first time a round needs it (the SQP succeeds in most)
        if not made:
            made.append(ca.nlpsol("clearance_nudge", "ipopt", {"x": x, "p": p, "f": f, "g": g}, opts))
        return made[0]

    # the SQP on the same problem: objective, constraints and their derivatives in one function, the
    # Hessian as a full symmetric matrix
    jac_fg = ca.Function("nlp_jac_fg", [x, p], [f, ca.gradient(f, x), g, J], ["x", "p"],
                         ["f", "grad_f_x", "g", "jac_g_x"])
    hess_full = ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [H + ca.triu(H, False).T],
                            ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
    if not ca.has_conic("daqp"):  # pragma: no cover - a CasADi without DAQP: IPOPT alone
        solver()
        return solver, None, lay, rows, nP
    sqp = ca.nlpsol("clearance_nudge_sqp", "sqpmethod", {"x": x, "p": p, "f": f, "g": g},
                    {"print_time": False, "error_on_fail": False, "jac_fg": jac_fg, "hess_lag": hess_full,
                     "qpsol": "daqp", "qpsol_options": {"error_on_fail": False}, "print_header": False,
                     "print_iteration": False, "print_status": False, "iteration_callback": cb, **SQP_OPTIONS,
                     "max_iter": min(max_iter, SQP_MAX_ITER)})
    return solver, sqp, lay, rows, nP


@dataclass(frozen=True)
class ClearanceNLP:
    """The clearance NLP for one tool, obstacle count, waypoint count and spec shape
    (see :func:`build_clearance_nlp`); the CasADi solver itself is shared by equal structures.

    shape: :meth:`NudgeSpec.shape` of the specs it takes; n_slots: clearance constraints per solve;
    plane_points: intermediate plane points per segment; build_time: seconds the build took
    (near 0 when the solver came from the cache).
    """

    tool: str
    n_obstacles: int
    n_waypoints: int
    shape: tuple
    n_slots: int
    plane_points: int
    max_iter: int
    build_time: float
    ipopt: object = field(repr=False, compare=False)  # () -> the IPOPT nlpsol (built on first call)
    layout: _Layout = field(repr=False, compare=False)
    rows: dict = field(repr=False, compare=False)
    n_plane: int = field(repr=False, compare=False)
    sqp: object = field(default=None, repr=False, compare=False)

    @property
    def solver(self):
        """The IPOPT nlpsol (built the first time it is asked for: most rounds need the SQP alone)."""
        return self.ipopt()


def _int_in(name: str, v, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
        raise InvalidInputError(name, f"an integer in {lo}..{hi}", v)
    return int(v)


def build_clearance_nlp(n_obstacles: int, tool: str, spec: NudgeSpec | None = None, *, n_waypoints: int = 8,
                        n_slots: int | None = None, plane_points: int = PLANE_POINTS,
                        max_iter: int = MAX_ITER) -> ClearanceNLP:
    """Build (once per structure, cached) the clearance NLP for scenes with ``n_obstacles`` boxes and ``tool``.

    Args:
        n_obstacles: obstacles besides the table; sizes the default slot budget
            (``SLOTS_BASE + SLOTS_PER_BOX * (n_obstacles + 1)``).
        tool: tool name (:data:`safety.TOOLS`); its body covers are built now.
        spec: the kind of spec it will take (only its :meth:`NudgeSpec.shape` matters: which of goal,
            plane, orientation and TCP bound exist); None: a goal at the last waypoint, nothing else.
        n_waypoints: m, waypoints per movement.
        n_slots: clearance constraints per solve (a sample, a body, a box each).
        plane_points: intermediate points per segment where a plane is held.
        max_iter: IPOPT iterations per solve (the SQP's: at most :data:`SQP_MAX_ITER`).

    Raises:
        InvalidInputError: a negative obstacle count, an unknown tool, a spec that is not a NudgeSpec,
            sizes out of range.
    """
    _int_in("n_obstacles", n_obstacles, 0, 10_000)
    get_tool(tool)
    m = _int_in("n_waypoints", n_waypoints, 2, 32)
    spec = NudgeSpec(goal=np.zeros(3)) if spec is None else spec
    if not isinstance(spec, NudgeSpec):
        raise InvalidInputError("spec", "a NudgeSpec or None", type(spec).__name__)
    K = min(SLOTS_MAX, SLOTS_BASE + SLOTS_PER_BOX * (int(n_obstacles) + 1)) if n_slots is None else n_slots
    K = _int_in("n_slots", K, 1, 512)
    pp = _int_in("plane_points", plane_points, 0, 16)
    it = _int_in("max_iter", max_iter, 1, 10_000)
    t0 = time.perf_counter()
    body_models(tool)
    shape = spec.shape(m)
    solver, sqp, lay, rows, nP = _solver(m, K, pp, it, shape)
    return ClearanceNLP(tool, int(n_obstacles), m, shape, K, pp, it, time.perf_counter() - t0, solver, lay, rows, nP,
                        sqp)


# ----------------------------------------------------------------------------- nudge

@dataclass(frozen=True)
class NudgeResult:
    """The outcome of :func:`nudge`.

    status: "already_clear" (the given path passed; nothing solved), "solved", "infeasible" (IPOPT,
        or a fixed body such as the start, says no) or "failed" (no certified solution within the
        rounds); return_status: the last solver's return status, the SQP's or IPOPT's ('' when
        nothing was solved; "User_Requested_Stop" where the solve stalled, :data:`STALL`);
        waypoints: (m, 6) [rad], the nudged ones (on failure: the last iterate, not for use);
        path: :class:`JointPath` through them at the given waypoints' knots;
        moved_joint: largest joint change [rad]; moved_tcp: largest TCP displacement of a waypoint [m];
        clearance_before / clearance_after: smallest clearance at a certification sample [m]
        (python-fcl where a pair was near, else the cheap lower bound), of the given and the returned path;
        certified: the returned path is certified at the spec's margin (see :func:`certify_path`);
        iterations: SQP and IPOPT iterations, all rounds; rounds: solves; solve_time: the solvers' time [s];
        wall_time: the whole call [s]; slots: clearance constraints in the last solve; reason: why
        not ok, in words ('' when ok).
    """

    status: str
    return_status: str
    waypoints: np.ndarray = field(repr=False)
    path: JointPath = field(repr=False)
    moved_joint: float
    moved_tcp: float
    clearance_before: float
    clearance_after: float
    certified: bool
    iterations: int
    rounds: int
    solve_time: float
    wall_time: float
    slots: int
    reason: str = ""

    @property
    def ok(self) -> bool:
        """The returned waypoints hold the spec (status "already_clear" or "solved")."""
        return self.status in ("already_clear", "solved")

    @property
    def moved(self) -> tuple[float, float]:
        """(largest joint change [rad], largest waypoint TCP displacement [m])."""
        return self.moved_joint, self.moved_tcp


def _check_waypoints(waypoints, m: int, name: str = "waypoints") -> np.ndarray:
    try:
        W = np.asarray(waypoints, dtype=float) if not isinstance(waypoints, str) else None
    except (TypeError, ValueError):
        W = None
    if W is None or W.shape != (m, 6):
        raise InvalidInputError(name, f"joint waypoints of shape ({m}, 6)",
                                f"shape {W.shape}" if W is not None else type(waypoints).__name__)
    if not np.all(np.isfinite(W)):
        raise InvalidInputError(name, "finite joint angles", "NaN or inf")
    return W


def _tcp_poses(W: np.ndarray, Ftcp: np.ndarray) -> np.ndarray:
    return joint_poses(W)[..., 5, :, :] @ Ftcp


def _spec_violation(W: np.ndarray, path: JointPath, spec: NudgeSpec, Ftcp: np.ndarray, W_raw: np.ndarray,
                    s_plane: np.ndarray, limits: Limits, gi: int, T_raw: np.ndarray | None = None) -> str:
    """'' if the waypoints hold the spec's goal, plane, orientation, TCP bound and limits; else why not.
    T_raw: ``_tcp_poses(W_raw, Ftcp)`` where known (computed here otherwise)."""
    T = T_raw if W is W_raw and T_raw is not None else _tcp_poses(W, Ftcp)
    tol = PLANE_TOL_SLACK
    if spec.goal is not None:
        e = float(np.linalg.norm(T[gi, :3, 3] - spec.goal))
        if e > spec.goal_tolerance + tol:
            return f"goal: waypoint {gi} TCP {e * 1e3:.2f} mm from the goal (> {spec.goal_tolerance * 1e3:.2f} mm)"
    if spec.plane is not None:
        pts = [T[1:, :3, 3]]
        if not spec.plane.waypoints_only and len(s_plane):
            pts.append(_tcp_poses(path(s_plane), Ftcp)[:, :3, 3])
        dev = spec.plane.deviation(np.concatenate(pts))
        if dev.max() > tol:
            return f"plane: TCP {dev.max() * 1e3:.2f} mm outside the plane's band"
    if spec.orientation is not None:
        o = spec.orientation
        idx = _orient_rows(o, len(W))
        R = T[idx, :3, :3]
        if o.axis is None:
            c = (np.einsum("nij,ij->n", R, o.rotation) - 1) / 2
        else:
            c = (R @ o.axis) @ (o.rotation @ o.axis)
        ang = float(np.degrees(np.arccos(np.clip(c.min(), -1, 1))))
        if c.min() < math.cos(o.tolerance) - 1e-7:
            return f"orientation: {ang:.2f} deg off (> {math.degrees(o.tolerance):.2f} deg)"
    if spec.tcp_tolerance is not None:
        d = np.linalg.norm(T[1:, :3, 3] - _tcp_ref(spec, W_raw, Ftcp, T_raw)[1:], axis=1).max()
        if d > spec.tcp_tolerance + tol:
            return f"TCP moved {d * 1e3:.2f} mm (> {spec.tcp_tolerance * 1e3:.2f} mm)"
    if not np.all(limits.within(W, tol=1e-9)):
        return "joint limits"
    if spec.joint_tolerance is not None:
        d = float(np.abs(W - W_raw).max())
        if d > spec.joint_tolerance + 1e-9:
            return f"a joint moved {d:.3f} rad (> {spec.joint_tolerance:.3f} rad)"
    return ""


def _tcp_ref(spec: NudgeSpec, W: np.ndarray, Ftcp: np.ndarray, T: np.ndarray | None = None) -> np.ndarray:
    """(m, 3) positions the TCP bound measures from: ``spec.tcp_reference`` or the waypoints' TCPs
    (T: ``_tcp_poses(W, Ftcp)`` where known)."""
    if spec.tcp_reference is not None:
        if len(spec.tcp_reference) != len(W):
            raise InvalidInputError("spec.tcp_reference", f"{len(W)} rows (one per waypoint)", len(spec.tcp_reference))
        return np.asarray(spec.tcp_reference)
    return (_tcp_poses(W, Ftcp) if T is None else T)[:, :3, 3]


def _spec_conflict(W: np.ndarray, spec: NudgeSpec, Ftcp: np.ndarray, gi: int, T: np.ndarray | None = None) -> str:
    """'' unless the spec contradicts itself for these waypoints: with a TCP bound, a waypoint farther
    from the plane's band, or the goal waypoint farther from the goal, than it may move (T: their
    TCP poses where known)."""
    if spec.tcp_tolerance is None:
        return ""
    P = _tcp_ref(spec, W, Ftcp, T)
    tol = spec.tcp_tolerance + PLANE_TOL_SLACK
    if spec.plane is not None:
        dev = spec.plane.deviation(P[1:])
        if dev.max() > tol:
            i = int(np.argmax(dev)) + 1
            return (f"waypoint {i}: TCP {dev.max() * 1e3:.2f} mm outside the plane's band, farther than the "
                    f"{spec.tcp_tolerance * 1e3:.2f} mm it may move")
    if spec.goal is not None:
        e = float(np.linalg.norm(P[gi] - spec.goal)) - spec.goal_tolerance
        if e > tol:
            return (f"waypoint {gi}: TCP {e * 1e3:.2f} mm beyond the goal tolerance, farther than the "
                    f"{spec.tcp_tolerance * 1e3:.2f} mm it may move")
    return ""


def _orient_rows(o: OrientationHold, m: int) -> np.ndarray:
    idx = np.arange(1, m) if o.waypoints is None else np.array(sorted(set(o.waypoints)), int)
    if len(idx) and (idx.min() < 1 or idx.max() > m - 1):
        raise InvalidInputError("orientation.waypoints", f"indices in 1..{m - 1}", list(o.waypoints))
    return idx


def _near(cert: _Cert, w: _World, margin: float, buffer: float) -> list:
    """Candidate slots (violated, priority, s, F, bi, k, D) of a certification: pairs of moving bodies
    whose clearance - motion bound is below margin + ACTIVE, the most urgent first. violated: the
    slot's own constraint (clearance >= margin + min(D, buffer) + SLOT_TOL) fails there now."""
    cert.samples.tighten(cert.lb - cert.D < margin + ACTIVE)  # vertex bounds where spheres say little
    slack = cert.lb - cert.D
    movable = np.array([b.joint > 0 for b in w.bodies])
    j, bi, k = np.nonzero((slack < margin + ACTIVE) & movable[None, :, None])
    prio = cert.lb[j, bi, k] - np.minimum(cert.D[j, bi, k], buffer) - SLOT_TOL
    order = np.argsort(prio, kind="stable")
    return [(bool(prio[o] < margin), float(prio[o]), float(cert.s[j[o]]), cert.F[j[o]], int(bi[o]), int(k[o]),
             float(cert.D[j[o], bi[o], k[o]])) for o in order]


def _select(cands: list, K: int, gap: float, kept: list = ()) -> list:
    """Up to K candidates: the violated ones first (most violated first, per body and box at least
    gap / 2 apart in s, closer where the motion bound D exceeds SLOT_SPREAD), then ``kept`` (the last
    round's slots, set up again at this path), then the others (gap apart)."""
    chosen, seen = [], {}

    def take(c, g):
        ss = seen.setdefault((c[4], c[5]), [])
        if len(chosen) < K and all(abs(c[2] - x) >= g for x in ss):
            chosen.append(c)
            ss.append(c[2])

    for c in cands:
        if c[0]:  # closer where the path moves fast: the motion between two slots stays near SLOT_SPREAD
            take(c, gap / 2 * min(1.0, SLOT_SPREAD / max(c[6], 1e-9)))
    for c in kept:
        take(c, gap / 4)
    for c in cands:
        if not c[0]:
            take(c, gap)
    return chosen


def _slot_values(w: _World, bs: np.ndarray, F: np.ndarray, bi: int, k: int, rhs: float) -> tuple[dict, float, float]:
    """Parameter values of one slot with basis weights bs (m,) at a sample with frames F, its bound and distance."""
    d, u = w.exact(F, bi, k)
    b = w.bodies[bi]
    R = F[b.joint][:3, :3]
    ul0 = R.T @ u
    pv = b.hull @ ul0
    order = np.argsort(pv)
    sub = b.hull[order[:N_SLOT]]
    rest = b.hull[order[N_SLOT:]]
    wv = np.ones(N_SLOT)
    if len(sub) < N_SLOT:
        wv[len(sub):] = 0.0
        sub = np.concatenate([sub, np.repeat(sub[:1], N_SLOT - len(sub), 0)])
    if len(rest):
        cut = float(((rest - b.centre) @ ul0).min())
        Rc = float(np.linalg.norm(rest - b.centre, axis=1).max())
    else:
        cut, Rc = 1.0, 0.0
    vals = {"bs": bs, "sel": _EYE6[b.joint - 1], "V": sub, "w": wv,
            "c": b.centre, "ul0": ul0, "cut": cut, "Rc": Rc, "u": u, "hO": w.box_support(k, u), "eps": b.hull_eps}
    return vals, rhs, d


_EYE6 = np.eye(6)
_EYE6.setflags(write=False)


def _dummy_slot(m: int) -> dict:
    return {"bs": np.eye(m)[-1], "sel": np.eye(6)[5], "V": np.zeros((N_SLOT, 3)), "w": np.ones(N_SLOT),
            "c": np.zeros(3), "ul0": np.array([0.0, 0.0, 1.0]), "cut": 1.0, "Rc": 0.0, "u": np.array([0.0, 0.0, 1.0]),
            "hO": -10.0, "eps": 0.0}


def nudge(nlp: ClearanceNLP | None, waypoints, scene: Scene, spec: NudgeSpec | None = None, warm_start=None, *,
          limits: Limits | None = None, max_rounds: int = 3) -> NudgeResult:
    """Move ``waypoints`` (m, 6) [rad] as little as the spec allows so that their path clears the scene.

    The path is the spline through the waypoints at the knots of the *given* waypoints. Waypoint 0
    (the start) never moves. See the module docstring for the constraints and the certificate.

    Args:
        nlp: from :func:`build_clearance_nlp`; None: built (cached) for the scene's tool, obstacles
            and spec, and only once a solve is needed (a path that is already clear builds none).
            If it was built for a spec of another shape, the one for this spec's shape (same sizes) is used.
        waypoints: (m, 6) joint angles [rad], m = ``nlp.n_waypoints``.
        scene: the scene (its tool's TCP, obstacles; the table is implicit).
        spec: what the task asks; None: ``NudgeSpec(goal=scene.target)``.
        warm_start: (m, 6) initial guess for the solver, or a :class:`NudgeResult`; default the waypoints.
        limits: joint position limits; default the UR5's.
        max_rounds: solves at most; each starts where the last ended, with slots (points, bodies,
            boxes and separating directions) chosen again at that path.

    Returns:
        A :class:`NudgeResult`. An infeasible or failed solve is a status with the reason, never an error.

    Raises:
        InvalidInputError: a waypoint array of the wrong shape or with NaN, a spec or scene of the
            wrong type, a goal index that names the start, an NLP built for another tool.
    """
    t_start = time.perf_counter()
    if not isinstance(scene, Scene):
        raise InvalidInputError("scene", "a Scene", type(scene).__name__)
    spec = NudgeSpec(goal=scene.target) if spec is None else spec
    if not isinstance(spec, NudgeSpec):
        raise InvalidInputError("spec", "a NudgeSpec", type(spec).__name__)
    if nlp is None:
        m = np.asarray(waypoints).shape[0] if np.ndim(waypoints) == 2 else 8
        m, pp = max(2, min(32, m)), PLANE_POINTS
    elif not isinstance(nlp, ClearanceNLP):
        raise InvalidInputError("nlp", "a ClearanceNLP or None", type(nlp).__name__)
    elif nlp.tool != scene.tool:
        raise InvalidInputError("nlp.tool", f"the scene's tool {scene.tool!r}", nlp.tool)
    else:
        m, pp = nlp.n_waypoints, nlp.plane_points
    W_raw = _check_waypoints(waypoints, m)

    def solvers() -> ClearanceNLP:  # the NLP, built (cached per structure) only once a solve is needed
        if nlp is None:
            return build_clearance_nlp(len(scene.obstacles), scene.tool, spec, n_waypoints=m)
        if spec.shape(m) != nlp.shape:  # the same sizes, the structure this spec needs (cached)
            return build_clearance_nlp(nlp.n_obstacles, nlp.tool, spec, n_waypoints=m, n_slots=nlp.n_slots,
                                       plane_points=nlp.plane_points, max_iter=nlp.max_iter)
        return nlp

    gi = spec.shape(m)[0]
    if isinstance(warm_start, NudgeResult):
        warm_start = warm_start.waypoints
    W0 = W_raw.copy() if warm_start is None else _check_waypoints(warm_start, m, "warm_start").copy()
    W0[0] = W_raw[0]
    if not isinstance(max_rounds, (int, np.integer)) or max_rounds < 1:
        raise InvalidInputError("max_rounds", "an integer >= 1", max_rounds)
    limits = limits or load_ur5().limits
    robot = load_ur5()
    Ftcp = robot.chain.flange @ get_tool(scene.tool).tcp
    margin = spec.margin
    w = _world(scene)
    path_raw = JointPath(W_raw)
    knots = path_raw.knots

    def plane_samples():  # the path samples the plane bounds (besides the waypoints)
        return np.concatenate([np.linspace(knots[i], knots[i + 1], pp + 2)[1:-1] for i in range(m - 1)]) \
            if pp else np.zeros(0)

    s_plane = plane_samples() if spec.plane is not None else np.zeros(0)  # read by the spec check with a plane only
    cert0 = _certify(w, path_raw, margin, spec.samples_per_segment)
    T_raw = _tcp_poses(W_raw, Ftcp)  # the given waypoints' TCP poses, computed once
    why = _spec_violation(W_raw, path_raw, spec, Ftcp, W_raw, s_plane, limits, gi, T_raw)

    def result(status, ret, W, path, cert, iters, rounds, t_solve, nslots, reason):
        if W is W_raw:  # not moved: both moves are 0.0 (what the differences of equal arrays give)
            moved_joint = moved_tcp = 0.0
        else:
            T1 = _tcp_poses(W, Ftcp)
            moved_joint = float(np.abs(np.asarray(W, float) - W_raw).max())
            moved_tcp = float(np.linalg.norm(T1[:, :3, 3] - T_raw[:, :3, 3], axis=1).max())
        W = np.array(W, float)
        W.setflags(write=False)
        return NudgeResult(status, ret, W, path, moved_joint, moved_tcp,
                           cert0.min_clearance, cert.min_clearance, bool(cert.ok), iters, rounds, t_solve,
                           time.perf_counter() - t_start, nslots, reason)

    if cert0.ok and not why:
        return result("already_clear", "", W_raw, path_raw, cert0, 0, 0, 0.0, 0, "")
    # what no nudge can change: the start (sample s = 0) and the fixed base, by python-fcl
    S0 = cert0.samples
    at0 = np.zeros(S0.lb.shape, bool)
    at0[0] = True
    S0.make_exact(at0 & (S0.lb < margin))
    hard = np.argwhere(S0.lb[0] < margin)
    if len(hard):
        bi, k = hard[np.argmin(S0.lb[0][tuple(hard.T)])]
        who = "the start" if w.bodies[bi].joint else f"the fixed {w.bodies[bi].name}"
        return result("infeasible", "", W_raw, path_raw, cert0, 0, 0, 0.0, 0,
                      f"{who}: {w.bodies[bi].name} - {w.box_names[k]} clearance {S0.lb[0, bi, k] * 1e3:.2f} mm "
                      f"< margin {margin * 1e3:.1f} mm")

    conflict = _spec_conflict(W_raw, spec, Ftcp, gi, T_raw)
    if conflict:
        return result("infeasible", "", W_raw, path_raw, cert0, 0, 0, 0.0, 0, conflict)

    nlp = solvers()
    lay, rows, K = nlp.layout, nlp.rows, nlp.n_slots
    s_plane = (s_plane if spec.plane is not None else plane_samples()) if nlp.n_plane else np.zeros(0)
    Bp = spline_basis(knots, s_plane) if len(s_plane) else np.zeros((0, m))
    base = {"Wraw": W_raw.T, "wts": [spec.w_stay, spec.w_smooth], "Ftcp": Ftcp,
            "goal": spec.goal if spec.goal is not None else np.zeros(3),
            "ginv": 1.0 / spec.goal_tolerance**2 if spec.goal is not None else 0.0,
            "pn": spec.plane.normal if spec.plane else [0, 0, 1.0], "poff": spec.plane.offset if spec.plane else 0.0,
            "pinv": 1.0 / max(spec.plane.tolerance, spec.plane.below) if spec.plane else 0.0, "Bp": Bp,
            "Rstar": spec.orientation.rotation if spec.orientation else np.eye(3),
            "axis": spec.orientation.axis if spec.orientation is not None and spec.orientation.axis is not None
            else [0, 0, 1.0],
            "oinv": 1.0 / (1.0 - math.cos(spec.orientation.tolerance)) if spec.orientation else 0.0,
            "praw": _tcp_ref(spec, W_raw, Ftcp, T_raw)[1:].T,
            "hinv": 1.0 / spec.tcp_tolerance**2 if spec.tcp_tolerance else 0.0}
    ng = rows["slots"].stop
    lbg, ubg = np.full(ng, -np.inf), np.full(ng, np.inf)
    ubg[rows["goal"]] = 1.0
    ubg[rows["orient"]] = 1.0
    ubg[rows["hold"]] = 1.0
    if spec.plane is not None:
        scale = max(spec.plane.tolerance, spec.plane.below)
        lbg[rows["plane"]], ubg[rows["plane"]] = -spec.plane.below / scale, spec.plane.tolerance / scale
    lbg_sqp, ubg_sqp = lbg.copy(), ubg.copy()
    for name in ("goal", "orient", "hold", "plane"):
        lbg_sqp[rows[name]] += SQP_INSET
        ubg_sqp[rows[name]] -= SQP_INSET
    lbx = np.tile(limits.lower, m - 1)
    ubx = np.tile(limits.upper, m - 1)
    if spec.joint_tolerance is not None:  # the joint trust region: bounds around the given waypoints
        lbx = np.maximum(lbx, W_raw[1:].reshape(-1) - spec.joint_tolerance)
        ubx = np.minimum(ubx, W_raw[1:].reshape(-1) + spec.joint_tolerance)
    if spec.fix_last:
        lbx[-6:] = ubx[-6:] = W_raw[-1]
        W0[-1] = W_raw[-1]
    gap = 1.0 / ((m - 1) * 4)
    p_base = lay.pack(base)
    dummy = _dummy_slot(m)
    W_cur, path_cur, cert_cur = W0, (path_raw if warm_start is None else JointPath(W0, knots)), cert0
    if warm_start is not None:
        cert_cur = _certify(w, path_cur, margin, spec.samples_per_segment)
    iters, t_solve, ret = 0, 0.0, ""
    cert_new, W_new, path_new, nslots = cert_cur, W_cur, path_cur, 0
    kept: list = []

    def _judged(x):
        """(W, path, certificate, why) of the iterate x: why is '' where the spec holds."""
        W = np.vstack([W_raw[:1], x.reshape(m - 1, 6)])
        path = JointPath(W, knots)
        cert = _certify(w, path, margin, spec.samples_per_segment)
        return W, path, cert, _spec_violation(W, path, spec, Ftcp, W_raw, s_plane, limits, gi, T_raw)

    def _certified(x):
        """(W, path, certificate, '') of the iterate x where its path is certified and meets the spec, else None."""
        W = np.vstack([W_raw[:1], x.reshape(m - 1, 6)])
        path = JointPath(W, knots)
        if _spec_violation(W, path, spec, Ftcp, W_raw, s_plane, limits, gi, T_raw):  # cheap: before the certificate
            return None
        cert = _certify(w, path, margin, spec.samples_per_segment)
        return (W, path, cert, "") if cert.ok else None

    class _Stall:
        """The running solve's iteration hook (see :data:`STALL`): found, the certified iterate it
        stopped at; last, the judged iterate where it stopped without one."""

        def __init__(self, lo, hi):
            self.lo, self.hi = lo, hi
            self.fs, self.xs, self.viol, self.found, self.last = [], [], [], None, None

        def __call__(self, x, fv, g):
            self.fs.append(fv)
            self.xs.append(x)
            with np.errstate(invalid="ignore"):
                v = float(np.max(np.maximum(self.lo - g, g - self.hi), initial=0.0))
            self.viol.append(v if np.isfinite(v) and np.isfinite(fv) else np.inf)
            k = len(self.fs) - 1
            if k < STALL_MIN or abs(fv - self.fs[k - 2]) > STALL * max(abs(fv), 1e-12):
                return False
            for i in (k, k - 1):  # the iterate, else the other point of the cycle
                if np.all(np.isfinite(self.xs[i])):
                    j = _judged(np.clip(self.xs[i], lbx, ubx))
                    if j[2].ok and not j[3]:
                        self.found = j
                        break
                    self.last = self.last or j
            return True

    def _solve(solver, **args):
        hook = _Stall(args["lbg"], args["ubg"])
        _HOOK.fn = hook
        try:
            sol = solver(**args)
        finally:
            _HOOK.fn = None
        return sol, solver.stats(), hook

    for rnd in range(1, max_rounds + 1):
        pre = None
        buffer = SLOT_MOTION * 2 ** (rnd - 1)  # later rounds keep more of the motion bound in hand
        if kept:  # the last round's slots at this path (their sample's motion bound as it was)
            F_kept = _frames(path_cur(np.array([c[2] for c in kept])))
            kept = [(False, c[1], c[2], F_kept[i], c[4], c[5], c[6]) for i, c in enumerate(kept)]
        chosen = _select(_near(cert_cur, w, margin, buffer), K, gap, kept)
        slot_vals, slot_lb = [], np.full(K, -np.inf)
        B = spline_basis(knots, [c[2] for c in chosen]) if chosen else np.zeros((0, m))
        for i, (_, _, _, F, bi, k, D) in enumerate(chosen):
            vals, rhs, _ = _slot_values(w, B[i], F, bi, k, margin + min(D, buffer) + SLOT_TOL)
            slot_vals.append(vals)
            slot_lb[i] = rhs
        kept = chosen
        nslots = len(chosen)
        p = p_base.copy()
        for i in range(K):
            lay.pack_into(p, slot_vals[i] if i < nslots else dummy, f"s{i}_")
        lbg[rows["slots"]] = slot_lb
        lbg_sqp[rows["slots"]] = slot_lb
        x0 = W_cur[1:].reshape(-1)
        t0 = time.perf_counter()
        x = None
        if SOLVER == "sqp" and nlp.sqp is not None:  # the SQP first; IPOPT where it does not succeed
            sol, st, hook = _solve(nlp.sqp, x0=x0, p=p, lbg=lbg_sqp, ubg=ubg_sqp, lbx=lbx, ubx=ubx)
            iters += int(st.get("iter_count", 0))
            x = np.asarray(sol["x"]).ravel()
            if hook.found is not None:  # stalled on a certified iterate
                pre = hook.found
                x = pre[0][1:].reshape(-1)
            elif hook.last is not None:  # stalled on a cycle that is not certified
                if SQP_CYCLE_NEXT_ROUND and rnd < max_rounds:  # the next round, slots chosen there
                    pre = hook.last
                    x = pre[0][1:].reshape(-1)
                else:  # IPOPT
                    x = None
            elif not (st.get("success", False) and np.all(np.isfinite(x))):
                # an SQP out of iterations often ends on a clear path already: the certificate and the
                # spec decide, as they do for IPOPT's result; IPOPT solves the round only where they say no
                pre = _certified(np.clip(x, lbx, ubx)) if np.all(np.isfinite(x)) else None
                if SQP_NEAREST and pre is None and len(hook.viol) > 1:  # else the iterate that came nearest the constraints
                    k = 1 + int(np.argmin(hook.viol[1:]))
                    if np.isfinite(hook.viol[k]) and not np.array_equal(hook.xs[k], x):
                        pre = _certified(np.clip(hook.xs[k], lbx, ubx))
                x = None if pre is None else pre[0][1:].reshape(-1)
        if x is None:
            pre = None
            sol, st, hook = _solve(nlp.solver, x0=x0, p=p, lbg=lbg, ubg=ubg, lbx=lbx, ubx=ubx)
            iters += int(st.get("iter_count", 0))
            x = np.asarray(sol["x"]).ravel()
            pre = hook.found if hook.found is not None else hook.last  # stalled: judged already
        ret = str(st.get("return_status", ""))
        t_solve += time.perf_counter() - t0
        if pre is not None:
            W_new, path_new, cert_new, why = pre
        else:
            W_new = np.vstack([W_raw[:1], x.reshape(m - 1, 6)])
            if not np.all(np.isfinite(W_new)):
                return result("failed", ret, W_cur, path_cur, cert_cur, iters, rnd, t_solve, nslots,
                              f"IPOPT: {ret} (non-finite iterate)")
            path_new = JointPath(W_new, knots)
            cert_new = _certify(w, path_new, margin, spec.samples_per_segment)
            why = _spec_violation(W_new, path_new, spec, Ftcp, W_raw, s_plane, limits, gi, T_raw)
        if cert_new.ok and not why:  # the certificate and the spec decide, whatever IPOPT's status
            return result("solved", ret, W_new, path_new, cert_new, iters, rnd, t_solve, nslots, "")
        # next round from here: slots (and their separating directions) set up again at this path
        W_cur, path_cur, cert_cur = W_new, path_new, cert_new
    status = "infeasible" if ret == "Infeasible_Problem_Detected" else "failed"
    detail = why or cert_new.reason
    return result(status, ret, W_new, path_new, cert_new, iters, max_rounds, t_solve, nslots,
                  f"IPOPT: {ret} after {max_rounds} solves; {detail}")
