"""Task path laws: what the motion does *between* the waypoints, realised as a dense joint path.

A task declares its path law (:class:`PathLaw`): a sequence of pieces, each either

- :class:`Line`: the TCP moves on straight segments through given TCP points at a fixed tool
  orientation (a pen stroke in the drawing plane, a carried cube at its height, a vertical
  descent). Corners are either *stops* (the motion comes to rest there and the corner is drawn
  exactly) or *blends*: a circular arc tangent to both segments whose deviation from the corner's
  polyline is at most :attr:`Line.blend` [m] (the arc's midpoint is the farthest point, at
  ``r (1 - cos(phi / 2))`` for a turn of phi with radius r); or
- :class:`Joint`: a joint-space spline through joint waypoints (a transit that may take any shape
  that is clear).

The motion rests between consecutive pieces. :func:`realise` turns a law into a
:class:`~postproc.path.JointPath` that the clearance check, the time law and the certificate all
work on: a Line is sampled densely along its TCP path (at most :data:`STEP` apart, arcs in steps
of at most 10 degrees) and each sample is lifted by IK (:func:`ik_along`: batched Newton steps on
the SE(3) error from the joint-space interpolation of the segment's end configurations, started
at the UR5's closed-form solution on each seed's branch where it lies near the seed, then
checked: the residual below 1e-9 m / 1e-9 rad, the UR5 branch (shoulder, elbow, wrist signs) of
every sample that of the piece's start, no joint step between neighbouring samples above
:data:`MAX_STEP`); the cubic spline through those samples (knots by TCP arc length) stays on the
TCP path to well under a micrometre. Stops become the path's ``breaks``.

:meth:`TaskPath.check` measures what the law promises on any joint samples along the path (the
final trajectory's): per :class:`Check`, the worst value over the samples and where it occurs. The
certificate (:func:`safety.certify`, ``task_checks``) holds a plan to them.

Units: metres, radians; the checks report angles in degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from safety import EditMPError, InvalidInputError, fk_batch, joint_poses, load_ur5

from .path import JointPath, _check_knots, _row_norms

__all__ = ["MAX_STEP", "STEP", "Check", "Joint", "Line", "PathLaw", "PathLawError", "TaskPath", "branches",
           "ik_along", "ik_points", "realise"]

STEP = 0.004  #: largest TCP distance [m] between two samples of a Line
ARC_STEP = math.radians(10.0)  #: largest turn between two samples of a blend
MAX_STEP = 0.15  #: largest joint change [rad] between neighbouring samples before IK counts as jumping
MAX_TURN = math.radians(170.0)  #: sharper turns are stops, never blends
IK_TOL = 1e-9  #: [m] and [rad]: residual accepted from :func:`ik_along`
START_TOL = 1e-3  #: [rad] a Line's first configuration may differ this much from the law's pose there


class PathLawError(EditMPError):
    """The path law cannot be realised: a point out of reach, IK that jumps branch or jumps
    between samples, a law that contradicts itself. ``where``: the piece and sample, if known."""

    def __init__(self, message: str, where: str = ""):
        self.where = where
        super().__init__(message + (f" ({where})" if where else ""))


def _points(name: str, value, ncol: int, min_len: int) -> np.ndarray:
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError(name, f"an array of shape (k >= {min_len}, {ncol})", type(value).__name__) from None
    if a.ndim != 2 or a.shape[1] != ncol or len(a) < min_len:
        raise InvalidInputError(name, f"an array of shape (k >= {min_len}, {ncol})", f"shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InvalidInputError(name, "finite values", "NaN or inf")
    a.setflags(write=False)
    return a


def _rotation(name: str, R) -> np.ndarray:
    R = np.array(R, dtype=float)
    # np.allclose(R.T @ R, I, atol=1e-6)'s test, element by element; then the sign of the determinant
    # of a matrix that close to orthogonal (|det| within 1e-4 of 1): the triple product's
    if R.shape != (3, 3) or not np.all(np.isfinite(R)) or not np.all(np.abs(R.T @ R - _EYE3) <= _ORTHO_TOL) \
            or _triple(R.tolist()) < 0:
        raise InvalidInputError(name, "a 3x3 rotation matrix", R.tolist() if R.size < 20 else f"shape {R.shape}")
    R.setflags(write=False)
    return R


_EYE3 = np.eye(3)
_ORTHO_TOL = 1e-6 + 1e-5 * _EYE3  # np.allclose's atol + rtol |I|
_EYE3.setflags(write=False)
_ORTHO_TOL.setflags(write=False)


def _triple(R: list) -> float:
    """(R_0 x R_1) . R_2 of the rows of a 3x3 matrix: its determinant."""
    (a, b, c), (d, e, f), (g, h, i) = R
    return (b * f - c * e) * g + (c * d - a * f) * h + (a * e - b * d) * i


@dataclass(frozen=True)
class Line:
    """TCP straight segments through ``points`` (k, 3) [m] at the fixed TCP ``rotation`` (3, 3).

    seeds: (k, 6) joint configurations [rad] at the points, on one IK branch (the first one is
    where the piece starts: its TCP must be ``points[0]`` at ``rotation``); they seed the IK and
    name the branch. blend: the largest deviation [m] of a corner's arc from the polyline, one
    number for every corner or one per point (k,) (entries 0 and k-1 unused); 0: the corner is a
    stop. stops: indices (1..k-2) of points where the motion rests (no blend). Collinear points
    are passed straight through.
    """

    points: np.ndarray
    rotation: np.ndarray
    seeds: np.ndarray
    blend: float = 0.0
    stops: tuple[int, ...] = ()

    def __post_init__(self):
        P = _points("line.points", self.points, 3, 2)
        object.__setattr__(self, "points", P)
        object.__setattr__(self, "rotation", _rotation("line.rotation", self.rotation))
        Q = _points("line.seeds", self.seeds, 6, 2)
        if len(Q) != len(P):
            raise InvalidInputError("line.seeds", f"{len(P)} configurations (one per point)", f"{len(Q)}")
        object.__setattr__(self, "seeds", Q)
        b = np.array(self.blend, float)
        if b.ndim == 0:
            b = np.full(len(P), float(b))
        if b.shape != (len(P),) or not np.all(np.isfinite(b)) or np.any(b < 0):
            raise InvalidInputError("line.blend", f"a deviation >= 0 [m], or {len(P)} of them", self.blend)
        b.setflags(write=False)
        object.__setattr__(self, "blend", b)
        st = tuple(sorted(int(i) for i in self.stops))
        if any(not 0 < i < len(P) - 1 for i in st):
            raise InvalidInputError("line.stops", f"interior point indices in 1..{len(P) - 2}", list(self.stops))
        object.__setattr__(self, "stops", st)
        if (_row_norms(P[1:] - P[:-1]) < 1e-6).any():
            raise InvalidInputError("line.points", "consecutive points at least 1 um apart", "two equal points")


@dataclass(frozen=True)
class Joint:
    """A joint-space spline through ``waypoints`` (k, 6) [rad] (not-a-knot, knots ``knots`` or
    :func:`~postproc.path.path_knots`): the path a clearance NLP certified, kept as it is."""

    waypoints: np.ndarray
    knots: np.ndarray | None = None

    def __post_init__(self):
        object.__setattr__(self, "waypoints", _points("joint.waypoints", self.waypoints, 6, 2))
        if self.knots is not None:
            k = np.array(self.knots, float)
            k.setflags(write=False)
            object.__setattr__(self, "knots", k)


@dataclass(frozen=True)
class Check:
    """One promise of a law, measured on samples: ``kind`` on ``piece`` (index), at most ``limit``.

    kinds: ``"polyline"`` (TCP distance [m] to the piece's polyline: its points, or ``ref`` (j, 3)),
    ``"plane"`` (|n . p - offset| [m], ``ref`` = (nx, ny, nz, offset)), ``"orientation"`` (angle [deg]
    between the TCP frame and the piece's rotation), ``"axis"`` (angle [deg] between the TCP's z
    axis and the rotation's), ``"end"`` (TCP distance [m] of the last sample to ``ref`` (3,)),
    ``"end_axis"`` (``"axis"`` at the last sample). ``piece`` None: every sample.
    """

    name: str
    kind: str
    limit: float
    piece: int | None = None
    ref: np.ndarray | None = None

    KINDS = ("polyline", "plane", "orientation", "axis", "end", "end_axis")

    def __post_init__(self):
        if self.kind not in self.KINDS:
            raise InvalidInputError("check.kind", f"one of {list(self.KINDS)}", self.kind)
        if not (np.isfinite(self.limit) and self.limit >= 0):
            raise InvalidInputError("check.limit", "a number >= 0", self.limit)
        if self.ref is not None:
            r = np.array(self.ref, float)
            r.setflags(write=False)
            object.__setattr__(self, "ref", r)

    @property
    def unit(self) -> str:
        return "deg" if self.kind in ("orientation", "axis", "end_axis") else "m"


@dataclass(frozen=True)
class PathLaw:
    """A task's path law: ``pieces`` (Line / Joint, consecutive: each starts where the last ends),
    the tool's ``tcp`` (4, 4) in tool0, and the ``checks`` the certificate holds the motion to."""

    pieces: tuple
    tcp: np.ndarray
    checks: tuple[Check, ...] = ()

    def __post_init__(self):
        pieces = tuple(self.pieces)
        if not pieces or any(not isinstance(p, (Line, Joint)) for p in pieces):
            raise InvalidInputError("law.pieces", "one or more Line / Joint pieces",
                                    [type(p).__name__ for p in pieces])
        object.__setattr__(self, "pieces", pieces)
        T = np.array(self.tcp, float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InvalidInputError("law.tcp", "a 4x4 pose", f"shape {T.shape}")
        T.setflags(write=False)
        object.__setattr__(self, "tcp", T)
        object.__setattr__(self, "checks", tuple(self.checks))
        for c in self.checks:
            if c.piece is not None and not 0 <= c.piece < len(pieces):
                raise InvalidInputError("check.piece", f"a piece index in 0..{len(pieces) - 1}", c.piece)


# ----------------------------------------------------------------------------- kinematics

def _log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) of rotations R (..., 3, 3) (angles below pi)."""
    Rf = R.reshape(R.shape[:-2] + (9,))  # entries (0,1) (0,2) (1,0) (1,2) (2,0) (2,1): 1 2 3 5 6 7
    # the trace as np.trace adds it (entries 0, 4, 8 in turn), clipped to [-1, 1]
    c = np.minimum(np.maximum((Rf[..., 0] + Rf[..., 4] + Rf[..., 8] - 1) / 2, -1.0), 1.0)
    ang = np.arccos(c)
    w = Rf[..., _LOG_A] - Rf[..., _LOG_B]
    s = np.sin(ang)
    k = np.where(s > 1e-9, ang / (2 * np.maximum(s, 1e-300)), 0.5 + ang**2 / 12)
    return w * k[..., None]


_LOG_A, _LOG_B = np.array([7, 2, 3]), np.array([5, 6, 1])  # the index arrays of :func:`_log_so3`


def _jacobian(Tj: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Base-frame geometric Jacobians (n, 6, 6) (rows: v, w) from the joint poses Tj (n, 6, 4, 4) and
    the TCP poses T (n, 4, 4) of the same configurations."""
    z = Tj[:, :, :3, :3] @ load_ur5().chain.axes[:, :, None]  # joint axes in base (n, 6, 3, 1)
    z = z[..., 0]
    r = T[:, None, :3, 3] - Tj[:, :, :3, 3]  # (n, 6, 3)
    J = np.empty((len(T), 6, 6))
    J[:, 0] = z[..., 1] * r[..., 2] - z[..., 2] * r[..., 1]  # z x r, component by component
    J[:, 1] = z[..., 2] * r[..., 0] - z[..., 0] * r[..., 2]
    J[:, 2] = z[..., 0] * r[..., 1] - z[..., 1] * r[..., 0]
    J[:, 3:] = np.swapaxes(z, 1, 2)
    return J


def branches(q: np.ndarray) -> np.ndarray:
    """UR5 IK branch signs (n, 3) (shoulder, elbow, wrist) of q (n, 6); as :func:`safety.ur5_branch`."""
    q = np.atleast_2d(q)
    return _branches_of(q, joint_poses(q))


def _branches_of(q: np.ndarray, J: np.ndarray) -> np.ndarray:
    """:func:`branches` of q (n, 6) from its joint poses J (n, 6, 4, 4)."""
    reach = _reach(load_ur5().chain)
    # wrist_1's origin in the pan joint's frame, along the reach: (R0^T (p3 - p0)) . reach = (p3 - p0) . R0 reach
    side = ((J[:, 3, :3, 3] - J[:, 0, :3, 3])[:, None, :] @ (J[:, 0, :3, :3] @ reach)[:, :, None])[:, 0, 0]
    return np.where(np.stack([side, np.sin(q[:, 2]), np.sin(q[:, 4])], 1) >= 0, 1, -1)


def _reach(ch) -> np.ndarray:
    """The pan joint's reach direction (3,) of the chain ``ch`` (the lift axis crossed with the pan
    axis), computed once per chain."""
    hit = _REACH.get("chain")
    if hit is None or hit[0] is not ch:
        lift = ch.placements[1, :3, :3] @ ch.axes[1]
        hit = (ch, np.cross(lift, ch.axes[0]))
        _REACH["chain"] = hit
    return hit[1]


_REACH: dict = {}


# The UR5's closed-form IK, used as the predictor of the Newton steps (:func:`_ik_solve`): its DH
# parameters [m] (the URDF's numbers: d1, a2, a3, d4 = 0.13585 - 0.1197 + 0.093, d5, d6). Whether the
# robot model is this arm is checked once against its own kinematics (:func:`_predictor_ok`);
# otherwise, or where the closed form has no answer near the seed, Newton starts from the seed.
_DH = (0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823)
PREDICT_RADIUS = 0.5  #: [rad] the closed-form solution seeds Newton only within this of the given seed
_PREDICTOR: dict = {}


def _closed_form(R: np.ndarray, p: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """UR5 IK in closed form: configurations (n, 6) whose tool0 is at rotations R (n, 3, 3) and
    positions p (n, 3) in ``base``, each on the branch (:func:`branches`' signs, from the DH angles)
    of q_ref (n, 6) and within 2 pi of it joint by joint (NaN where the pose is out of reach)."""
    d1, a2, a3, d4, d5, d6 = _DH
    n = len(p)
    # both shoulder solutions at once: rows 0..n-1 the first, n..2n-1 the second (the branch picks below)
    R2, q_ref2 = np.concatenate([R, R]), np.concatenate([q_ref, q_ref])
    z6 = R2[:, :, 2]
    p5 = np.concatenate([p, p]) - d6 * z6  # wrist_3's origin
    shoulder = -(a2 * np.cos(q_ref2[:, 1]) + a3 * np.cos(q_ref2[:, 1] + q_ref2[:, 2])) >= 0  # its sign is +1
    elbow = np.where(np.sin(q_ref2[:, 2]) >= 0, 1.0, -1.0)
    wrist = np.where(np.sin(q_ref2[:, 4]) >= 0, 1.0, -1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        psi = np.arctan2(p5[:, 1], p5[:, 0])
        al = np.arcsin(d4 / np.hypot(p5[:, 0], p5[:, 1]))
        q1 = psi + np.concatenate([al[:n], np.pi - al[n:]])
        s1, c1 = np.sin(q1), np.cos(q1)
        # R_01^T R_06 = Rz(q2 + q3 + q4) Ry(-q5) Rz(q6): its last row is z1^T R_06, z1 = (s1, -c1, 0)
        m2 = s1[:, None] * R2[:, 0, :] - c1[:, None] * R2[:, 1, :]
        q5 = wrist * np.arccos(np.minimum(np.maximum(m2[:, 2], -1.0), 1.0))
        s5 = np.sin(q5)
        q6 = np.arctan2(-m2[:, 1] / s5, m2[:, 0] / s5)
        a = np.arctan2(z6[:, 2] / -s5, (c1 * z6[:, 0] + s1 * z6[:, 1]) / -s5)  # q2 + q3 + q4
        # wrist_2's origin in frame 1: the wrist_3 origin less d5 along joint 5's axis (sin a, -cos a, 0)
        px = c1 * p5[:, 0] + s1 * p5[:, 1] - d5 * np.sin(a)
        py = p5[:, 2] - d1 + d5 * np.cos(a)
        c3 = (px**2 + py**2 - a2**2 - a3**2) / (2 * a2 * a3)
        q3 = elbow * np.arccos(np.where(np.abs(c3) <= 1.0, c3, np.nan))
        q2 = np.arctan2(py, px) - np.arctan2(a3 * np.sin(q3), a2 + a3 * np.cos(q3))
        q = np.stack([q1, q2, q3, a - q2 - q3, q5, q6], 1)
        q = q_ref2 + (q - q_ref2 + np.pi) % (2 * np.pi) - np.pi  # each joint the turn nearest the reference
        dist = np.where((-px >= 0) == shoulder, np.abs(q - q_ref2).max(1), np.inf)
    # both solutions can lie on the branch (its shoulder sign is the wrist's side, not the choice of
    # q1): the one nearer the reference
    qa, qb, da, db = q[:n], q[n:], dist[:n], dist[n:]
    return np.where((da <= db)[:, None], qa, np.where(np.isfinite(db)[:, None], qb, np.nan))


def _predictor_ok() -> bool:
    """Whether the closed form describes the loaded robot (once per process): tool0's poses of the
    model's own kinematics at fixed random configurations, solved back, give those poses within 1e-9
    (m, and rotation entries) on the same branches."""
    robot = load_ur5()
    hit = _PREDICTOR.get("robot")
    if hit is not None and hit[0] is robot:
        return hit[1]
    q = np.random.default_rng(0).uniform(-3.0, 3.0, (64, 6))
    T = joint_poses(q)[:, 5] @ robot.chain.flange
    with np.errstate(invalid="ignore"):
        qc = _closed_form(T[:, :3, :3], T[:, :3, 3], q)
    ok = bool(np.all(np.isfinite(qc)))
    if ok:  # the same poses (a configuration near a singularity may be another one of them), the same branches
        ok = bool(np.abs(joint_poses(qc)[:, 5] @ robot.chain.flange - T).max() < 1e-9
                  and np.array_equal(branches(q), _branch_signs(q)) and np.array_equal(branches(qc), branches(q)))
    _PREDICTOR["robot"] = (robot, ok)
    return ok


def _branch_signs(q: np.ndarray) -> np.ndarray:
    """The branch signs (n, 3) that :func:`_closed_form` reads from the DH angles of q (n, 6)."""
    _, a2, a3 = _DH[:3]
    sg = lambda v: np.where(v >= 0, 1, -1)  # noqa: E731
    return np.stack([sg(-(a2 * np.cos(q[:, 1]) + a3 * np.cos(q[:, 1] + q[:, 2]))), sg(np.sin(q[:, 2])),
                     sg(np.sin(q[:, 4]))], 1)


def _branches_fast(q: np.ndarray) -> np.ndarray:
    """:func:`branches` of q (n, 6), from the DH angles where :func:`_predictor_ok` found them equal
    (no kinematics), else by :func:`branches`."""
    return _branch_signs(q) if _predictor_ok() else branches(q)


def _predict(R: np.ndarray, P: np.ndarray, seeds: np.ndarray, Ft: np.ndarray) -> tuple[np.ndarray, bool]:
    """Start configurations (n, 6) for Newton: the closed-form solution on each seed's branch where
    it lies within :data:`PREDICT_RADIUS` of the seed, else the seed; and whether any row was predicted."""
    if not _predictor_ok():
        return seeds, False
    # tool0's pose from the TCP's: T_tcp = T_6 Ft with Ft = flange @ tcp, T_tool0 = T_6 flange
    G = _tool0_from_tcp(Ft)  # T_tool0 = T_tcp G
    Rt = R @ G[:3, :3]
    pt = P + R @ G[:3, 3]
    with np.errstate(invalid="ignore"):
        q = _closed_form(Rt, pt, seeds)
        near = np.all(np.abs(q - seeds) < PREDICT_RADIUS, axis=1)  # NaN compares False
    if not near.any():
        return seeds, False
    return np.where(near[:, None], q, seeds), True


def _tool0_from_tcp(Ft: np.ndarray) -> np.ndarray:
    """G (4, 4) = Ft^-1 flange (``np.linalg.solve``), tool0's pose in the TCP's frame; the last few
    kept by the bytes of Ft and the robot (a plan uses one or two TCPs)."""
    flange = load_ur5().chain.flange
    key = (Ft.tobytes(), id(flange))
    hit = _G.get(key)
    if hit is None or hit[0] is not flange:
        if len(_G) > 16:
            _G.clear()
        hit = (flange, np.linalg.solve(Ft, flange))
        _G[key] = hit
    return hit[1]


_G: dict = {}
_DAMPING = 1e-10 * np.eye(6)  # the Levenberg term of the Newton steps
_DAMPING.setflags(write=False)


def ik_along(R, P, seeds, tcp, max_iter: int = 30, tol: float = IK_TOL) -> tuple[np.ndarray, float]:
    """IK of many TCP poses at once: batched damped Newton steps on the SE(3) error from ``seeds``.

    Args:
        R: (3, 3) or (n, 3, 3) TCP rotations in ``base``; P: (n, 3) TCP positions [m];
        seeds: (n, 6) starting configurations [rad] (each converges to the solution near it: on its
            UR5 branch, each joint within a turn);
        tcp: (4, 4) the TCP in tool0.

    The UR5's closed-form solution on each seed's branch starts the Newton steps where it lies within
    :data:`PREDICT_RADIUS` of the seed (then one step and the check of the residual usually suffice);
    elsewhere they start from the seed.

    Returns:
        (q (n, 6), residual): the configurations and the largest remaining position [m] or
        rotation [rad] error (below ``tol`` when converged).
    """
    q, res, _ = _ik_solve(R, P, seeds, tcp, max_iter, tol)
    return q, res


def _ik_solve(R, P, seeds, tcp, max_iter: int = 30, tol: float = IK_TOL):
    """:func:`ik_along`, and the joint poses (n, 6, 4, 4) of the returned q when it converged (else None)."""
    P = np.asarray(P, float)
    R = np.broadcast_to(np.asarray(R, float), (len(P), 3, 3))
    q = np.array(seeds, float)
    Ft = load_ur5().chain.flange @ np.asarray(tcp, float)
    polish = False
    if len(P):
        q, polish = _predict(R, P, q, Ft)  # a predicted start: one Newton step from it before the check
    res = np.inf
    for it in range(max_iter):
        Tj = joint_poses(q)
        T = Tj[:, 5] @ Ft
        e = np.concatenate([P - T[:, :3, 3], _log_so3(R @ T[:, :3, :3].transpose(0, 2, 1))], axis=1)
        res = float(np.abs(e).max()) if len(e) else 0.0
        if res < tol and not (polish and it == 0):
            return q, res, Tj
        J = _jacobian(Tj, T)
        JT = J.transpose(0, 2, 1)
        dq = np.linalg.solve(J @ JT + _DAMPING, e[..., None])
        dq = (JT @ dq)[..., 0]
        step = np.abs(dq).max(1, keepdims=True)
        q = q + dq * np.minimum(1.0, 0.3 / np.maximum(step, 1e-300))
    return q, res, None


def ik_points(R, P, seeds, tcp, branch_of=None, what: str = "point") -> np.ndarray:
    """Exact IK (n, 6) of TCP poses (rotations R (3, 3) or (n, 3, 3), positions P (n, 3)) from
    ``seeds`` (n, 6), each on the UR5 branch of ``branch_of`` (6,) (default: of its own seed).

    Raises:
        PathLawError: a pose out of reach (naming it) or a solution on another branch.
    """
    P = np.atleast_2d(np.asarray(P, float))
    seeds = np.atleast_2d(np.asarray(seeds, float))
    q, res, Tj = _ik_solve(R, P, seeds, tcp)
    if not res < IK_TOL * 10:  # one by one, more steps: a far seed converges slowly
        Rb = np.broadcast_to(np.asarray(R, float), (len(P), 3, 3))
        for j in range(len(P)):
            qj, rj = ik_along(Rb[j], P[j:j + 1], q[j:j + 1], tcp, max_iter=200)
            if not rj < IK_TOL * 10:
                raise PathLawError(f"{what} {j}: TCP {np.round(P[j], 4).tolist()} is out of reach at the task's "
                                   f"orientation (IK residual {rj:.2g})")
            q[j] = qj[0]
        Tj = None
    if branch_of is None:
        want = _branches_fast(seeds)
    else:
        want = np.broadcast_to(_branches_fast(np.asarray(branch_of, float)[None]), q.shape[:1] + (3,))
    got = branches(q) if Tj is None else _branches_of(q, Tj)
    bad = np.nonzero(np.any(got != want, axis=1))[0]
    if len(bad):
        j = int(bad[0])
        raise PathLawError(f"{what} {j}: the IK solution at TCP {np.round(P[j], 4).tolist()} lies on branch "
                           f"{tuple(got[j])}, not {tuple(want[j])}")
    return q


# ----------------------------------------------------------------------------- geometry of a Line

def _line_samples(line: Line):
    """TCP positions (n, 3) along the blended polyline, the fraction (n,) of each along its
    segment's chord (for seeding), the segment index (n,), and the sample indices of the stops
    and of the points passed (dict point index -> sample index, for points not blended away)."""
    P = line.points
    k = len(P)
    d = P[1:] - P[:-1]
    L = _row_norms(d)
    u = d / L[:, None]
    t = np.zeros(k)  # tangent distance of each point's blend (0: none)
    arcs = {}
    stops = set(line.stops)
    for i in range(1, k - 1):
        c = min(max(float(u[i - 1] @ u[i]), -1.0), 1.0)
        phi = math.acos(c)
        if phi < 1e-6 or i in stops:
            continue
        if phi > MAX_TURN or line.blend[i] <= 0:
            stops.add(i)
            continue
        # deviation of the arc's midpoint: r (1 - cos(phi/2)) with r = t / tan(phi/2)
        t_max = line.blend[i] * math.tan(phi / 2) / (1 - math.cos(phi / 2))
        t[i] = min(t_max, 0.45 * L[i - 1], 0.45 * L[i])
        arcs[i] = phi
    # the straight part of each segment i, along its chord from t[i] to L[i] - t[i + 1]: m_i samples
    # (its start is the last sample already: P[0] or an arc's end), np.linspace's values, all at once
    tl, Ll = t.tolist(), L.tolist()
    lo = tl[:-1]
    hi = [Li - tn for Li, tn in zip(Ll, tl[1:])]
    m = [max(int(math.ceil((b - a) / STEP)), 1) for a, b in zip(lo, hi)]
    segs = np.repeat(np.arange(k - 1), m)
    lam = _linspaces(lo, hi, m)
    X_line = P[segs] + lam[:, None] * u[segs]
    frac_line = lam / L[segs]
    if not arcs:
        X, frac, seg = [P[:1], X_line], [np.zeros(1), frac_line], [np.zeros(1, int), segs]
    else:
        ends = np.cumsum(m).tolist()
        cuts = list(zip([0] + ends[:-1], ends))
        X_parts = [X_line[a:b] for a, b in cuts]
        frac_parts = [frac_line[a:b] for a, b in cuts]
        seg_parts = [segs[a:b] for a, b in cuts]
        X, frac, seg = [P[:1]], [np.zeros(1)], [np.zeros(1, int)]
    at = {0: 0}
    n = 1
    stop_samples = []
    for i in range(k - 1):
        if arcs:
            X.append(X_parts[i])
            frac.append(frac_parts[i])
            seg.append(seg_parts[i])
        n += m[i]
        if t[i + 1] == 0:
            at[i + 1] = n - 1
            if i + 1 in stops:
                stop_samples.append(n - 1)
        if i + 1 in arcs:  # the blend at point i + 1: from T1 (on segment i) to T2 (on segment i + 1)
            phi, ti = arcs[i + 1], tl[i + 1]
            r = ti / math.tan(phi / 2)
            T1, T2 = P[i + 1] - ti * u[i], P[i + 1] + ti * u[i + 1]
            bis = u[i + 1] - u[i]
            C = P[i + 1] + bis / math.sqrt(bis.dot(bis)) * (r / math.cos(phi / 2))  # np.linalg.norm's sqrt(x . x)
            va, vb = T1 - C, T2 - C
            ma = max(int(math.ceil(phi / ARC_STEP)), int(math.ceil(r * phi / STEP)), 4)
            s = np.arange(1.0, ma + 1.0) * (1.0 / ma)  # np.linspace(0, 1, ma + 1)[1:]: j * step (+ 0.0), the last 1
            s[-1] = 1.0
            sp = math.sin(phi)
            arc = C + (np.sin((1 - s) * phi)[:, None] * va + np.sin(s * phi)[:, None] * vb) / sp
            X.append(arc)
            # seeds: before the arc's midpoint along segment i's end, after it along i + 1's start
            before = s < 0.5
            frac.append(np.where(before, 1.0 - 1e-12, 0.0))
            seg.append(np.where(before, i, i + 1))
            n += len(s)
    return np.concatenate(X), np.concatenate(frac), np.concatenate(seg), sorted(stop_samples), at


def _linspaces(a: list, b: list, m: list) -> np.ndarray:
    """``np.concatenate([np.linspace(a_i, b_i, m_i + 1)[1:] for ...])`` for floats a, b and counts
    m_i >= 1, bit for bit: linspace's arithmetic (j times the step (b_i - a_i) / m_i, plus a_i; the
    last one b_i) in one pass."""
    step = [(bi - ai) / mi for ai, bi, mi in zip(a, b, m)]
    if 0.0 in step:  # linspace's own handling of a zero step
        return np.concatenate([np.linspace(ai, bi, mi + 1)[1:] for ai, bi, mi in zip(a, b, m)])
    ends = np.cumsum(m)
    j = np.arange(1, int(ends[-1]) + 1) - np.repeat(ends - m, m)  # 1..m_i within each segment
    y = j.astype(float) * np.repeat(step, m)
    y += np.repeat(a, m)
    y[ends - 1] = b
    return y


def _realise_line(line: Line, tcp: np.ndarray, where: str):
    X, frac, seg, stop_samples, at = _line_samples(line)
    Q = line.seeds
    seeds = Q[seg] + frac[:, None] * (Q[np.minimum(seg + 1, len(Q) - 1)] - Q[seg])
    q, res, Tj = _ik_solve(line.rotation, X, seeds, tcp)
    if not res < 1e-6:  # a point out of reach or a seed too far: lift sample by sample instead
        q = np.empty_like(seeds)
        q[0] = Q[0]
        for j in range(1, len(X)):
            qj, rj = ik_along(line.rotation, X[j:j + 1], q[j - 1:j], tcp, max_iter=60)
            if not rj < IK_TOL * 1e3:
                raise PathLawError(f"IK along the path does not converge at TCP {np.round(X[j], 4).tolist()} "
                                   f"(residual {rj:.2g})", f"{where}, sample {j}")
            q[j] = qj[0]
        q, res, Tj = _ik_solve(line.rotation, X, q, tcp)
    if not res < IK_TOL * 10:
        raise PathLawError(f"IK along the path leaves a residual of {res:.2g}", where)
    start_err = float(np.abs(q[0] - Q[0]).max())
    if start_err > START_TOL:
        raise PathLawError(f"the piece's first configuration is not at its first point and rotation "
                           f"({start_err:.2g} rad off, more than {START_TOL:g})", where)
    q[0] = Q[0]  # exactly where the robot is (a start written with a few decimals is a hair off the law)
    br = branches(q) if Tj is None else _branches_of(q, Tj)
    br[0] = _branches_fast(q[:1])[0]  # the poses were of the IK's own first configuration
    bad = np.nonzero(np.any(br != br[0], axis=1))[0]
    if len(bad):
        raise PathLawError(f"the IK branch changes along the path (from {tuple(br[0])} to {tuple(br[bad[0]])})",
                           f"{where}, sample {bad[0]}")
    jump = np.abs(q[1:] - q[:-1]).max(1)
    if jump.max() > MAX_STEP:
        j = int(np.argmax(jump))
        raise PathLawError(f"the joints jump {jump[j]:.3f} rad between two samples {STEP * 1e3:.0f} mm apart "
                           f"(near a singularity)", f"{where}, sample {j}")
    arclen = np.concatenate([[0.0], np.cumsum(_row_norms(X[1:] - X[:-1]))])
    return q, X, arclen, stop_samples, at


# ----------------------------------------------------------------------------- the realised path

@dataclass(frozen=True, repr=False)
class TaskPath:
    """A realised law: ``path`` (:class:`~postproc.path.JointPath`, stops as breaks), the ``law``,
    ``ranges`` ((s0, s1) of each piece), ``waypoint_s`` (the path parameter of each piece's points
    or waypoints that the path passes exactly, as a list per piece)."""

    path: JointPath
    law: PathLaw
    ranges: tuple
    waypoint_s: tuple = field(default=())

    def tcp_poses(self, q) -> np.ndarray:
        """TCP poses (n, 4, 4) of joint samples q (n, 6) (``fk_batch``: the last joint frame times the
        flange and the law's TCP, without the other five frames' poses)."""
        return fk_batch(np.atleast_2d(np.asarray(q, float)), self.law.tcp)

    def values(self, q, s) -> list[tuple]:
        """Per-sample figures of the law's checks: one (check, sample indices, values) per
        :class:`Check`, for samples q (n, 6) at path parameters s (n,) (``"end"`` kinds: the last)."""
        q = np.atleast_2d(np.asarray(q, float))
        s = np.asarray(s, float)
        T = self.tcp_poses(q)
        p = T[:, :3, 3]
        out = []
        for c in self.law.checks:
            if c.kind in ("end", "end_axis"):
                idx = np.array([len(q) - 1])
            elif c.piece is None:
                idx = np.arange(len(q))
            else:
                lo, hi = self.ranges[c.piece]
                idx = np.nonzero((s >= lo - 1e-12) & (s <= hi + 1e-12))[0]
            piece = self.law.pieces[c.piece] if c.piece is not None else None
            if not len(idx):
                vals = np.zeros(0)
            elif c.kind == "polyline":
                vals = _polyline_distance(p[idx], c.ref if c.ref is not None else piece.points)
            elif c.kind == "plane":
                vals = np.abs(p[idx] @ c.ref[:3] - c.ref[3])
            elif c.kind == "orientation":
                Rr = piece.rotation if c.ref is None else c.ref
                cosang = (np.einsum("nij,ij->n", T[idx, :3, :3], Rr) - 1) / 2
                vals = np.degrees(np.arccos(np.minimum(np.maximum(cosang, -1.0), 1.0)))
            elif c.kind in ("axis", "end_axis"):
                Rr = c.ref if c.ref is not None else self.law.pieces[-1 if c.piece is None else c.piece].rotation
                zr = Rr[:, 2] if Rr.shape == (3, 3) else Rr / np.linalg.norm(Rr)
                vals = np.degrees(np.arccos(np.minimum(np.maximum(T[idx, :3, 2] @ zr, -1.0), 1.0)))
            else:  # end
                vals = _row_norms(p[idx] - c.ref)
            out.append((c, idx, vals))
        return out

    def check(self, q, s, t=None) -> list[dict]:
        """The law's checks on samples q (n, 6) at path parameters s (n,) (times t (n,) for ``where``).

        Returns one dict per :class:`Check`: name, kind, value (the worst over its samples), limit,
        unit, where (time [s] or sample index of the worst), ok.
        """
        q = np.atleast_2d(np.asarray(q, float))
        t = np.arange(len(q), dtype=float) if t is None else np.asarray(t, float)
        out = []
        for c, idx, vals in self.values(q, s):
            j = int(np.argmax(vals)) if len(vals) else 0
            v = float(vals[j]) if len(vals) else 0.0
            where = float(t[idx[j]]) if len(idx) else float(t[0])
            out.append({"name": c.name, "kind": c.kind, "value": v, "limit": float(c.limit), "unit": c.unit,
                        "where": where, "ok": bool(v <= c.limit * (1 + 1e-9) + 1e-12)})
        return out

    def __repr__(self) -> str:
        kinds = "+".join(type(p).__name__ for p in self.law.pieces)
        return f"TaskPath({kinds}, {len(self.path.waypoints)} knots, stops at s={np.round(self.path.stops, 3).tolist()})"


def _polyline_distance(x: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Distance (n,) of points x (n, 3) to the polyline through P (k, 3).

    The differences to the segments' starts and feet are formed as rows (n, 3 (k - 1)) (numpy's
    inner loops over a row, not over 3 values); the projections (einsum) and the squared lengths
    (add.reduce) run on the same (n, k - 1, 3) arrays as ever."""
    a, b = P[:-1], P[1:]
    d = b - a
    L2 = np.maximum((d * d).sum(1), 1e-300)
    n, m = len(x), len(a)
    xt = np.tile(x, (1, m))  # x[:, None, :] repeated along the segments, as rows
    a_row, d_row = a.reshape(1, 3 * m), d.reshape(1, 3 * m)
    xa = (xt - a_row).reshape(n, m, 3)  # x[:, None, :] - a[None]
    lam = np.minimum(np.maximum(np.einsum("nkj,kj->nk", xa, d) / L2, 0.0), 1.0)
    foot = np.repeat(lam, 3, axis=1) * d_row  # a[None] + lam[..., None] * d[None]
    foot += a_row
    D = xt - foot  # to the foot points
    return np.sqrt(np.add.reduce((D * D).reshape(n, m, 3), axis=2)).min(1)  # np.linalg.norm(D, axis=2)'s arithmetic


def realise(law: PathLaw) -> TaskPath:
    """The dense joint path of ``law`` (see the module docstring).

    Raises:
        PathLawError: IK along a Line fails, jumps, or changes branch; pieces that do not join.
        InvalidInputError: a malformed law.
    """
    if not isinstance(law, PathLaw):
        raise InvalidInputError("law", "a PathLaw", type(law).__name__)
    Qs, lens, breaks_local, passes = [], [], [], []
    for i, piece in enumerate(law.pieces):
        where = f"piece {i} ({type(piece).__name__})"
        if isinstance(piece, Line):
            q, _, arclen, stop_samples, at = _realise_line(piece, law.tcp, where)
            u = arclen / arclen[-1]
            Qs.append((q, u))
            breaks_local.append(stop_samples)
            passes.append(at)
        else:
            W = piece.waypoints
            Qs.append((W, _check_knots(W, piece.knots)))  # the knots JointPath(W, piece.knots) would have
            breaks_local.append([])
            passes.append({j: j for j in range(len(W))})
        if i:
            prev = Qs[i - 1][0][-1]
            gap = float(np.abs(Qs[i][0][0] - prev).max())
            if gap > 1e-6:
                raise PathLawError(f"piece {i} starts {gap:.2g} rad from where piece {i - 1} ends", where)
        chord = float(_row_norms(Qs[i][0][1:] - Qs[i][0][:-1]).sum())
        lens.append(max(chord, 1e-9))
    share = np.concatenate([[0.0], np.cumsum(lens)]) / sum(lens)
    W_all, k_all, breaks, ranges, wps = [], [], [], [], []
    offset = 0
    for i, ((q, u), br, at) in enumerate(zip(Qs, breaks_local, passes)):
        s0, s1 = share[i], share[i + 1]
        kn = s0 + (s1 - s0) * u
        first = 0 if i == 0 else 1  # the joint between pieces is one knot, a stop
        if i:
            breaks.append(offset - 1)
        W_all.append(q[first:])
        k_all.append(kn[first:])
        breaks += [offset - first + j for j in br]
        ranges.append((float(s0), float(s1)))
        wps.append([float(kn[j]) for _, j in sorted(at.items())])
        offset += len(q) - first
    W = np.concatenate(W_all)
    knots = np.concatenate(k_all)
    knots[0], knots[-1] = 0.0, 1.0
    return TaskPath(JointPath(W, knots, tuple(sorted(set(breaks)))), law, tuple(ranges), tuple(wps))
