"""Collision and distance for the UR5, its tool and a scene's boxes (python-fcl).

The robot's bodies are the convex hulls of the URDF's collision meshes (the ``ee_link`` box
included) plus the tool's primitives. Obstacles are boxes; the table is a box whose top is the
plane z = 0 of ``base``, an obstacle for every body except ``base_link``. Self-collision pairs:
every pair of bodies on different joints, minus the SRDF's ``disable_collisions``; the tool is
checked against every link except the flange links it is fixed to (``wrist_3_link``, ``ee_link``)
and ``wrist_2_link``, which holds the flange.

Two levels of query:

- **bounds**: each body is contained in a capsule fitted to its hull, and covered by spheres
  along that capsule. Sphere-box distances bound every body-box pair, capsule-capsule distances
  (segment distance less both radii) every self pair; vectorised over many configurations
  (:meth:`CollisionChecker.lower_bounds`).
- **exact**: python-fcl signed distance (GJK/EPA) per pair (:meth:`CollisionChecker.distance`).

:meth:`CollisionChecker.min_clearance` combines both (branch and bound: exact distances only for
the pairs whose bound could be the minimum). Its bounds of one configuration (the self pairs by
their sphere pairs there) come from one CasADi evaluation per query (forward kinematics, sphere
centres, a cylinder tool's lowest point; built once per tool and process) and a few numpy products
into preallocated arrays, all bounds reduced at once (figures: ``docs/world.md``).

:meth:`CollisionChecker.check_path` certifies a joint-space polyline between its samples: no point
of body b moves more than ``delta_b = sum_j |dq_j| R_jb`` along a segment, where ``R_jb`` bounds the
distance of b's points from joint j's origin for every configuration (for a self pair, the sum runs
over the joints between its two bodies only: in the frame of the body nearer the base, only those
move the other); a pair with end clearances d_a, d_b is clear over the whole segment by at least
``(d_a + d_b - delta) / 2``. The table's pairs, and with ``second_order=True`` every body-box pair
with exact ends (by python-fcl's witness directions), have a second-order bound instead. Segments
that cannot be certified are bisected.
"""

from __future__ import annotations

import functools
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InvalidInputError
from .kinematics import _check_q, _joint_poses_into
from .robot import Robot, load_ur5
from .scene import Box, Scene
from .tools import Tool, get_tool

__all__ = [
    "Body",
    "RobotGeometry",
    "robot_geometry",
    "CollisionChecker",
    "Clearance",
    "PathCheck",
    "TABLE",
    "read_stl",
    "fit_capsule",
    "capsule_spheres",
]

#: The table as a box obstacle: top face at z = 0 of ``base``.
TABLE = Box("table", [0.0, 0.0, -0.5], [4.0, 4.0, 1.0])

_FLANGE_LINKS = ("wrist_3_link", "ee_link", "wrist_2_link")


_REQUESTS: list = []


def _requests() -> list:
    """python-fcl's two distance requests (unsigned, signed), made once per process."""
    if not _REQUESTS:
        import fcl

        _REQUESTS.extend([fcl.DistanceRequest(enable_signed_distance=False),
                          fcl.DistanceRequest(enable_signed_distance=True)])
    return _REQUESTS


class _Witness:
    """A ``DistanceResult``'s ``nearest_points`` for a distance fcl was not asked for."""

    def __init__(self, p1, p2):
        self.nearest_points = (p1, p2)


def _box_box_sat(o1, h1, o2, h2) -> tuple[float, _Witness]:
    """Signed distance of two overlapping boxes (half-extents h1, h2) by the separating-axis test:
    minus the penetration depth, with witness points whose difference is along the axis of least
    overlap (from o2 towards o1)."""
    R1, R2 = np.asarray(o1.getRotation()), np.asarray(o2.getRotation())
    c1, c2 = np.asarray(o1.getTranslation()), np.asarray(o2.getTranslation())
    axes = [R1[:, i] for i in range(3)] + [R2[:, i] for i in range(3)]
    axes += [np.cross(R1[:, i], R2[:, j]) for i in range(3) for j in range(3)]
    best, u_best = np.inf, np.array([0.0, 0.0, 1.0])
    d = c1 - c2
    for L in axes:
        n = np.linalg.norm(L)
        if n < 1e-9:
            continue
        L = L / n
        overlap = np.abs(R1.T @ L) @ h1 + np.abs(R2.T @ L) @ h2 - abs(L @ d)
        if overlap < best:
            best, u_best = overlap, (L if L @ d >= 0 else -L)
    depth = max(float(best), 0.0)
    return -depth, _Witness(c2 - depth * u_best, c2)


def fcl_signed_distance(o1, o2, g1=None, g2=None) -> tuple[float, object]:
    """python-fcl's signed distance [m] of two collision objects, and its result (``nearest_points``).

    Apart, it is python-fcl's distance. Where the two touch, libccd's penetration step can abort the
    whole process (a C++ ``std::logic_error``, no Python exception: a fuzzed scene with a box
    centred on the carried cube did so, with either solver type): two boxes (geometries ``g1``,
    ``g2`` given as ``fcl.Box``) then get their depth from the separating-axis test instead; other
    pairs, python-fcl's signed distance.
    """
    import fcl

    requests = _requests()
    res = fcl.DistanceResult()
    d = float(fcl.distance(o1, o2, requests[0], res))
    if d > 0:
        return d, res
    if isinstance(g1, fcl.Box) and isinstance(g2, fcl.Box):
        return _box_box_sat(o1, np.asarray(g1.side, float) / 2, o2, np.asarray(g2.side, float) / 2)
    res = fcl.DistanceResult()
    return float(fcl.distance(o1, o2, requests[1], res)), res


class _Result:
    """A lighter stand-in for ``fcl.DistanceResult`` (whose ``__init__`` is Python code): python-fcl's
    ``distance`` reads ``min_distance`` and, where it found a smaller distance, writes the nearest
    points (and the objects) into it, as into a ``DistanceResult``."""

    min_distance = sys.float_info.max
    nearest_points = (None, None)


class _NoResult:
    """A result python-fcl's ``distance`` never writes into (its ``min_distance`` is -inf): the
    distance returned is the same, without the conversion of the nearest points to numpy arrays."""

    min_distance = -np.inf


_NO_RESULT = _NoResult()


def _fcl_distance_value(o1, o2, g1=None, g2=None) -> float:
    """:func:`fcl_signed_distance`'s distance [m] alone (the same value, the same python-fcl calls),
    without making its result's nearest points."""
    import fcl

    d = float(fcl.distance(o1, o2, _requests()[0], _NO_RESULT))
    if d > 0:
        return d
    return fcl_signed_distance(o1, o2, g1, g2)[0]


def read_stl(path) -> np.ndarray:
    """Unique vertices (n, 3) of a binary or ASCII STL file [file units]."""
    raw = open(path, "rb").read()
    if raw[:5] == b"solid" and b"facet" in raw[:512]:
        pts = [list(map(float, ln.split()[1:4])) for ln in raw.decode(errors="replace").splitlines()
               if ln.strip().startswith("vertex")]
        return np.unique(np.array(pts), axis=0)
    n = int(np.frombuffer(raw[80:84], np.uint32)[0])
    dt = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    tri = np.frombuffer(raw[84:84 + 50 * n], dt)
    return np.unique(tri["v"].reshape(-1, 3).astype(float), axis=0)


def fit_capsule(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """A capsule (segment a-b, radius r) that contains every point (hence their convex hull).

    The axis is the points' principal axis; r is the largest distance from it; the segment is
    then shortened at each end as far as the points allow.
    """
    c = points.mean(0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    axis = vt[0]
    t = (points - c) @ axis
    perp = np.linalg.norm((points - c) - np.outer(t, axis), axis=1)
    r = float(perp.max()) + 1e-9
    # shrink each end: the end moves inward by s while all points stay within r of the end point
    lo, hi = float(t.min()), float(t.max())

    def ok(end: float, sign: int) -> bool:
        beyond = sign * (t - end) > 0
        return bool(np.all((t[beyond] - end) ** 2 + perp[beyond] ** 2 <= r * r))

    def shrink(end0: float, sign: int) -> float:
        a, b = 0.0, min(r, (hi - lo) / 2)
        for _ in range(40):
            m = (a + b) / 2
            a, b = (m, b) if ok(end0 - sign * m, sign) else (a, m)
        return end0 - sign * a

    hi2, lo2 = shrink(hi, +1), shrink(lo, -1)
    return c + lo2 * axis, c + hi2 * axis, r


def capsule_spheres(a: np.ndarray, b: np.ndarray, r: float, spacing: float = 0.5) -> np.ndarray:
    """Spheres (k, 4: centre, radius) whose union contains the capsule (a, b, r).

    Centres are spaced by at most ``spacing * r`` along the segment, radius
    sqrt(r^2 + (step/2)^2): a point of the capsule is within r of its foot on the segment, and
    the foot within step/2 of a centre, at a right angle.
    """
    length = float(np.linalg.norm(b - a))
    k = max(1, int(np.ceil(length / (spacing * r))) + 1) if length > 1e-9 else 1
    if k == 1:
        return np.array([[*((a + b) / 2), r + length / 2]])
    s = np.linspace(0, 1, k)[:, None]
    spacing = length / (k - 1)
    R = np.sqrt(r * r + (spacing / 2) ** 2)
    return np.concatenate([a + s * (b - a), np.full((k, 1), R)], axis=1)


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Dot products of component-first vectors (3, ...)."""
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def segment_distance_bound(p1, q1, p2, q2) -> np.ndarray:
    """A lower bound (...,) [m] on the distance between the segments p1-q1 and p2-q2 (..., 3), at most
    1e-6 (|p1 - q1| + |p2 - q2|) below it (exact, up to rounding, unless the segments are within
    1e-6 rad of parallel).

    The smallest distance is either between two interior points, where it is the distance of the
    two lines (no segment points are nearer), or has an end point on one side, where it is that
    point's distance to the other segment (a clamped projection). The line distance is taken wherever
    the lines' nearest points fall inside both segments (1e-6 tolerance), the end points' always.
    Near-parallel segments use the end points only, less ``sin(angle) (|d1| + |d2|)``, which bounds
    how much nearer an interior pair can be.
    """
    # component-first contiguous arrays: every operation below is on flat arrays
    return _segment_distance_bound_cf(*(np.ascontiguousarray(np.moveaxis(np.asarray(x, float), -1, 0))
                                        for x in (p1, q1, p2, q2)))


def _segment_distance_bound_cf(p1, q1, p2, q2) -> np.ndarray:
    """:func:`segment_distance_bound` of component-first arrays (3, ...) (float, contiguous)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, b = _dot(d1, d1), _dot(d2, d2), _dot(d1, d2)
    c, f = _dot(d1, r), _dot(d2, r)
    am, em = np.maximum(a, 1e-300), np.maximum(e, 1e-300)

    def to_segment(w, d, ddm, wd, sign=-1):  # squared distance of the points start + w to the segment (start, start + d)
        # clipped to [0, 1]: np.clip's values but for the sign of a zero (squared below), without its Python layers
        t = np.minimum(np.maximum(wd / ddm, 0.0), 1.0)
        v = w - t * d if sign < 0 else w + t * d  # w + t d: minus the vector of the point -w, the same square
        return _dot(v, v)

    w1, w2 = q1 - p2, q2 - p1
    # the square root of the smallest square: sqrt is monotone and correctly rounded, so it is the smallest
    # of the four square roots, bit for bit (NaN as well: np.minimum passes it on either way)
    ends = np.minimum(np.minimum(to_segment(r, d2, em, f), to_segment(w1, d2, em, _dot(w1, d2))),
                      np.minimum(to_segment(r, d1, am, -c, +1), to_segment(w2, d1, am, _dot(w2, d1))))
    ends = np.sqrt(ends)
    n0 = d1[1] * d2[2] - d1[2] * d2[1]
    n1 = d1[2] * d2[0] - d1[0] * d2[2]
    n2 = d1[0] * d2[1] - d1[1] * d2[0]
    nn = n0 * n0 + n1 * n1 + n2 * n2
    ae = a * e
    par = nn <= 1e-12 * ae  # within 1e-6 rad of parallel, or a segment of length 0
    any_par = bool(par.any())
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (b * f - c * e) / nn  # the lines' nearest points, as fractions of the segments
        t = (a * f - b * c) / nn
        line = np.abs(r[0] * n0 + r[1] * n1 + r[2] * n2) / np.sqrt(nn)
        sin = np.sqrt(np.where(ae > 0, nn / ae, 0.0)) if any_par else None
    tol = 1e-6
    inside = (np.abs(s - 0.5) <= 0.5 + tol) & (np.abs(t - 0.5) <= 0.5 + tol)
    if any_par:
        inside &= ~par
    out = np.where(inside, np.minimum(line, ends), ends)
    if any_par:
        out = np.where(par, ends - sin * (np.sqrt(a) + np.sqrt(e)), out)
    return out - 1e-12


@dataclass(frozen=True)
class Body:
    """A rigid collision body of the robot.

    joint: 0 for a body fixed to the world (``base_link``), i in 1..6 for a body moved by joint i.
    placement: 4x4 pose of the body's frame in joint i's frame (in ``base`` for joint 0).
    points: hull vertices (n, 3) in the body frame; spheres: (k, 4) cover in the body frame;
    capsule: (7,) the capsule (segment end a, end b, radius) that contains the hull, in the body
    frame (the spheres cover it).
    """

    name: str
    joint: int
    placement: np.ndarray = field(repr=False)
    geometry: object = field(repr=False)
    points: np.ndarray = field(repr=False)
    spheres: np.ndarray = field(repr=False)
    is_tool: bool = False
    capsule: np.ndarray = field(default=None, repr=False)


@dataclass(frozen=True)
class RobotGeometry:
    """The bodies of the arm and one tool, their self-collision pairs and motion bounds.

    motion_radii[b, j]: an upper bound [m] on the distance of any point of body b from joint j's
    origin, over all configurations (0 where joint j does not move b).
    """

    tool: Tool
    bodies: tuple[Body, ...]
    self_pairs: np.ndarray  # (P, 2) body indices
    motion_radii: np.ndarray  # (nb, 6)

    def index(self, name: str) -> int:
        for i, b in enumerate(self.bodies):
            if b.name == name:
                return i
        raise InvalidInputError("body", f"one of {[b.name for b in self.bodies]}", name)


def _link_geometry(robot) -> list:
    """The arm's collision links: (name, joint, placement (4, 4), box half sides (3,) or None,
    hull vertices (n, 3), hull triangles (f, 3)), from the URDF's collision geometry (pinocchio,
    the STL meshes, their convex hulls by scipy), kept in the on-disk cache (:mod:`safety.cache`)
    keyed by the robot files' hashes, so that a later process reads neither meshes nor URDF geometry."""
    from . import cache
    from .robot import robot_files_key

    key = cache.key_of("ur5-links", **robot_files_key(Path(robot.urdf_path)), share=str(Path(robot.package_dir)))

    def unpack(a):
        n = int(a["n"])
        out = []
        for i in range(n):
            box = a[f"box{i}"]
            out.append((str(a[f"name{i}"]), int(a[f"joint{i}"]), a[f"placement{i}"], box if box.size else None,
                        a[f"verts{i}"], a[f"faces{i}"].astype(int)))
            if out[-1][2].shape != (4, 4) or out[-1][4].ndim != 2 or out[-1][4].shape[1] != 3:
                raise ValueError(f"link {i}: arrays of the wrong shape")
        return out

    box_out: dict = {}
    arrays = cache.load(key, lambda a: box_out.setdefault("links", unpack(a)))
    if arrays is not None:
        return box_out["links"]
    links = []
    for g in robot.collision_model.geometryObjects:
        name = g.name.rsplit("_", 1)[0]
        P = g.placement.homogeneous
        if g.meshPath and g.meshPath.lower().endswith(".stl"):
            from scipy.spatial import ConvexHull

            pts = read_stl(g.meshPath) * np.asarray(g.meshScale)
            hull = ConvexHull(pts)
            remap = np.full(len(pts), -1)
            remap[hull.vertices] = np.arange(len(hull.vertices))
            links.append((name, int(g.parentJoint), P, None, pts[hull.vertices], remap[hull.simplices]))
        elif type(g.geometry).__name__ == "Box":
            h = np.asarray(g.geometry.halfSide, float)
            pts = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
            links.append((name, int(g.parentJoint), P, h, pts, np.zeros((0, 3), int)))
        else:  # pragma: no cover
            raise RuntimeError(f"unsupported collision geometry {g.name}")
    flat = {"n": np.array(len(links))}
    for i, (name, joint, P, box, verts, faces) in enumerate(links):
        flat.update({f"name{i}": np.array(name), f"joint{i}": np.array(joint), f"placement{i}": P,
                     f"box{i}": np.zeros(0) if box is None else box, f"verts{i}": verts, f"faces{i}": faces})
    cache.store(key, flat)
    return links


def _capsules(point_sets: list) -> list:
    """:func:`fit_capsule` of each point set, as arrays (a, b, r) of 7, kept in the on-disk cache
    (:mod:`safety.cache`) by the points' bytes, so that a process does not repeat the fit's bisection."""
    import hashlib

    from . import cache

    h = hashlib.sha256()
    for P in point_sets:
        P = np.ascontiguousarray(P, float)
        h.update(str(P.shape).encode())
        h.update(P.tobytes())
    key = cache.key_of("capsules", points=h.hexdigest())

    def check(a):
        if a["capsules"].shape != (len(point_sets), 7) or not np.isfinite(a["capsules"]).all():
            raise ValueError("arrays of the wrong shape")

    a = cache.load(key, check)
    if a is not None:
        return list(np.array(a["capsules"], float))
    caps = np.array([np.array([*a_, *b_, r_]) for a_, b_, r_ in map(fit_capsule, point_sets)]).reshape(-1, 7)
    cache.store(key, {"capsules": caps})
    return list(caps)


@functools.lru_cache(maxsize=1)
def arm_bodies() -> tuple[Body, ...]:
    """The arm's collision bodies (every tool's :func:`robot_geometry` shares them; their fcl shapes
    are immutable), built once per process; ``import editmp`` builds them with what it preloads."""
    import fcl

    links = _link_geometry(load_ur5())
    bodies = []
    for (name, joint, P, box, verts, faces), cap in zip(links, _capsules([lk[4] for lk in links])):
        if box is not None:
            geom = fcl.Box(*(2 * box))
        else:
            geom = fcl.Convex(verts, len(faces), np.concatenate([np.full((len(faces), 1), 3), faces], 1).ravel())
        bodies.append(Body(name, joint, P, geom, verts, capsule_spheres(cap[:3], cap[3:6], cap[6]), capsule=cap))
    return tuple(bodies)


@functools.lru_cache(maxsize=8)
def robot_geometry(tool_name: str = "none") -> RobotGeometry:
    """Collision bodies of the UR5 with the tool ``tool_name`` (cached per tool)."""
    import fcl

    robot = load_ur5()
    tool = get_tool(tool_name)
    bodies: list[Body] = list(arm_bodies())
    tool_pts = []
    for sh in tool.shapes:
        local = np.linalg.inv(sh.placement)
        tool_pts.append(sh.surface_points() @ local[:3, :3].T + local[:3, 3])
    caps = _capsules(tool_pts) if tool_pts else []
    flange = robot.chain.flange
    for sh, pts, cap in zip(tool.shapes, tool_pts, caps):
        P = flange @ sh.placement
        if sh.kind == "box":
            geom = fcl.Box(*sh.dims)
        else:
            geom = fcl.Cylinder(sh.dims[0], sh.dims[1])
        bodies.append(Body(sh.name, 6, P, geom, pts, capsule_spheres(cap[:3], cap[3:6], cap[6]), is_tool=True,
                           capsule=cap))

    pairs = []
    for i in range(len(bodies)):
        for j in range(i + 1, len(bodies)):
            bi, bj = bodies[i], bodies[j]
            if bi.joint == bj.joint:
                continue
            if bi.is_tool or bj.is_tool:
                other = bj if bi.is_tool else bi
                if other.name in _FLANGE_LINKS:
                    continue
            else:
                li = "wrist_3_link" if bi.name == "ee_link" else bi.name
                lj = "wrist_3_link" if bj.name == "ee_link" else bj.name
                if frozenset((li, lj)) in robot.disabled_pairs:
                    continue
            pairs.append((i, j))
    # motion radii from the chain: distance between joint origins is fixed by the placements
    ch = robot.chain
    link_len = np.linalg.norm(ch.placements[:, :3, 3], axis=1)  # |origin_i - origin_{i-1}|
    radii = np.zeros((len(bodies), 6))
    for bi, b in enumerate(bodies):
        if b.joint == 0:
            continue
        pts_j = b.points @ b.placement[:3, :3].T + b.placement[:3, 3]
        rho = float(np.linalg.norm(pts_j, axis=1).max())
        for j in range(1, b.joint + 1):  # joint j (1-based) moves body b
            radii[bi, j - 1] = link_len[j:b.joint].sum() + rho
    for b in bodies:
        for arr in (b.placement, b.points, b.spheres, b.capsule):
            arr.setflags(write=False)
    return RobotGeometry(tool, tuple(bodies), np.array(pairs, dtype=int).reshape(-1, 2), radii)


@dataclass(frozen=True)
class Clearance:
    """Minimum signed distance [m] of one configuration and the pair of bodies where it occurs."""

    distance: float
    pair: tuple[str, str]


@dataclass(frozen=True)
class PathCheck:
    """Result of a certified path check.

    ok: every point of the path (between samples too) keeps clearance >= margin.
    clearance_bound: a certified lower bound [m] on the clearance over the whole path (meaningful
        when ok); min_sample_clearance: the smallest exact (fcl) clearance computed at a checked
        configuration (inf if every pair was proven by its sphere bound alone).
    where: (segment index, pair names) of the binding pair; reason: why not ok ('' when ok).
    n_configs: configurations evaluated (waypoints and bisection points); n_exact: fcl calls.
    """

    ok: bool
    clearance_bound: float
    min_sample_clearance: float
    where: tuple
    reason: str
    n_configs: int
    n_exact: int


@functools.lru_cache(maxsize=16)
def _geometry_tables(tool: str, self_collision: bool) -> dict:
    """What a CollisionChecker needs of the arm and ``tool`` alone, whatever the boxes: sphere
    tables, capsules, the self pairs' sphere pairs and motion bounds (arrays read-only)."""
    g = robot_geometry(tool)
    nb = len(g.bodies)
    selfp = [tuple(int(v) for v in p) for p in g.self_pairs] if self_collision else []
    R = g.motion_radii
    self_radii = np.zeros((len(selfp), 6))
    for p, (a, b) in enumerate(selfp):
        # a self pair's distance is that of one body in the other's frame, where only the joints
        # between them move anything: the body further down the chain, by the joints after the nearer one's
        near, far = sorted((a, b), key=lambda i: g.bodies[i].joint)
        j0, j1 = g.bodies[near].joint, g.bodies[far].joint
        self_radii[p, j0:j1] = R[far, j0:j1]  # columns: joints j0 + 1 .. j1
    sph, owner = [], []
    for bi, b in enumerate(g.bodies):
        sph.append(b.spheres)
        owner += [bi] * len(b.spheres)
    t = {"self_radii": self_radii, "_sph": np.concatenate(sph), "_owner": np.array(owner),
         "_joint_of": np.array([b.joint for b in g.bodies]), "_placements": np.array([b.placement for b in g.bodies])}
    cap = np.array([b.capsule for b in g.bodies])
    Pl = t["_placements"]
    t["cap"] = cap
    t["_cap_p"] = np.einsum("bij,bj->bi", Pl[:, :3, :3], cap[:, 0:3]) + Pl[:, :3, 3]
    t["_cap_q"] = np.einsum("bij,bj->bi", Pl[:, :3, :3], cap[:, 3:6]) + Pl[:, :3, 3]
    # for one configuration (min_clearance's branch and bound), self pairs by their sphere pairs: the
    # capsules' few hundred numpy calls per query cost more there than the spheres' few
    si, sj, sp = [], [], []
    for p, (a, b) in enumerate(selfp):
        A, B = np.meshgrid(np.nonzero(t["_owner"] == a)[0], np.nonzero(t["_owner"] == b)[0], indexing="ij")
        si.append(A.ravel())
        sj.append(B.ravel())
        sp.append(np.full(A.size, p))
    t["_ss_i"] = np.concatenate(si) if si else np.zeros(0, int)
    t["_ss_j"] = np.concatenate(sj) if sj else np.zeros(0, int)
    t["_ss_start"] = np.searchsorted(np.concatenate(sp), np.arange(len(sp))) if sp else np.zeros(0, int)
    t["_sph_r"] = t["_sph"][:, 3].copy()
    t["_sph_joint"] = t["_joint_of"][t["_owner"]]
    o = t["_owner"]
    t["_sph_local"] = np.einsum("sij,sj->si", Pl[o, :3, :3], t["_sph"][:, :3]) + Pl[o, :3, 3]
    t["_sph_starts"] = np.searchsorted(o, np.arange(nb))
    js = t["_sph_joint"]
    if np.any(np.diff(js) < 0):
        raise AssertionError("robot_geometry's bodies must come in joint order")  # sphere slices below
    cut = np.concatenate([[0], np.flatnonzero(np.diff(js)) + 1, [len(js)]])
    for v in t.values():
        v.setflags(write=False)
    t["_sph_jslices"] = [(int(js[a]), slice(int(a), int(b))) for a, b in zip(cut[:-1], cut[1:])]
    ends = t["_sph_starts"].tolist() + [len(o)]
    t["_sph_bslices"] = tuple(zip(ends[:-1], ends[1:]))  # each body's spheres (every body has one at least)
    return t


def _frames_one(robot: Robot, data, q: np.ndarray) -> np.ndarray:
    """Poses (7, 4, 4) in ``base`` of the world and the six joints at one configuration q (6,), by
    pinocchio (``data``: a pinocchio Data of ``robot.model``)."""
    import pinocchio as pin

    pin.forwardKinematics(robot.model, data, q)
    oMi = data.oMi
    return robot.chain.world_to_base @ np.array([oMi[j].homogeneous for j in range(7)])


#: Gram-matrix rounding guard of min_clearance's sphere pairs: the squared centre distance as the
#: 5-term product [c_i, 1, |c_i|^2 - g rho^2] . [-2 c_j, |c_j|^2, 1], whose terms sum to at most
#: 4 rho^2 (and g rho^2) in magnitude (rho: the largest centre norm), is within gamma_5 4 rho^2 +
#: 2 gamma_3 rho^2 + u rho^2 < 3.1e-15 rho^2 of its exact value, in any order of summation; the
#: guard g rho^2 (g = 1e-14) subtracted first keeps the square root at or below the centres' distance.
_GRAM_GUARD = 1e-14


@functools.lru_cache(maxsize=64)
def _one_post_function(n_plain: int, n_sqrt: int):
    """The CasADi Function (raw, off) -> raw - off of min_clearance's bounds, whose last ``n_sqrt``
    entries (squared distances) are sqrt(max(raw, 0)) - off: one call instead of three numpy ones."""
    import casadi as ca

    raw, off = ca.SX.sym("raw", n_plain + n_sqrt), ca.SX.sym("off", n_plain + n_sqrt)
    out = ca.vertcat(raw[:n_plain], ca.sqrt(ca.fmax(raw[n_plain:], 0))) - off
    return ca.Function(f"one_post_{n_plain}_{n_sqrt}", [raw, off], [out], ["raw", "off"], ["lb"])


def _model_inputs_hash(tool: str) -> str:
    """sha256 of everything :func:`_build_one_config_model` builds from: the source of this module
    and of the kinematics, the robot chain, every body's joint, placement, points, spheres and
    capsule, the tool's shapes (a change to any of them is another cache entry)."""
    import hashlib

    from . import kinematics

    h = hashlib.sha256()
    for mod in (__file__, kinematics.__file__):
        h.update(Path(mod).read_bytes())
    g, robot = robot_geometry(tool), load_ur5()
    for a in (robot.chain.world_to_base, robot.chain.placements, robot.chain.axes, robot.chain.flange):
        h.update(np.ascontiguousarray(a, float).tobytes())
    for b in g.bodies:
        h.update(f"{b.name}|{b.joint}|{b.is_tool}".encode())
        for a in (b.placement, b.points, b.spheres, b.capsule):
            h.update(np.ascontiguousarray(a, float).tobytes())
    for sh in g.tool.shapes:
        h.update(f"{sh.name}|{sh.kind}|{list(map(float, sh.dims))}".encode())
    return h.hexdigest()


@functools.lru_cache(maxsize=16)
def _one_config_model(tool: str) -> dict:
    """:func:`_build_one_config_model`, kept in the on-disk cache (:mod:`safety.cache`; the CasADi
    Function serialised, keyed by :func:`_model_inputs_hash`), so that a process's first
    ``min_clearance`` deserialises the Function instead of building it."""
    import casadi as ca

    from . import cache

    key = cache.key_of("clearance-query", tool=tool, inputs=_model_inputs_hash(tool))
    box: dict = {}

    def check(a):
        f = ca.Function.deserialize(a["f"].tobytes().decode())
        if f.n_in() != 1 or f.n_out() != 5 or f.size1_in(0) != 6:
            raise ValueError("a function of another shape")
        box["m"] = {"f": f, "S": int(a["S"]), "poly": tuple(int(v) for v in a["poly"]),
                    "cyl": tuple(int(v) for v in a["cyl"]), "Vt": a["Vt"], "tab_starts": a["tab_starts"].astype(np.intp),
                    "nz": int(a["nz"]), "r_body": a["r_body"]}

    if cache.load(key, check) is not None:
        m = box["m"]
        for k in ("Vt", "tab_starts", "r_body"):  # read-only, as the builder gives them
            m[k].setflags(write=False)
        return m
    m = _build_one_config_model(tool)
    cache.store(key, {"f": np.frombuffer(m["f"].serialize().encode(), np.uint8), "S": np.array(m["S"]),
                      "poly": np.array(m["poly"], int), "cyl": np.array(m["cyl"], int), "Vt": m["Vt"],
                      "tab_starts": m["tab_starts"], "nz": np.array(m["nz"]), "r_body": m["r_body"]})
    return m


def _build_one_config_model(tool: str) -> dict:
    """What :meth:`CollisionChecker.min_clearance` evaluates per query for the arm with ``tool``,
    whatever the boxes: one CasADi SX Function of q (6) and the table's vertex matrix.

    The Function's outputs, each in numpy's C order, with c_s the S sphere centres in ``base``:
    ``centres`` (3, S); ``n2_guarded`` (S), |c_s|^2 - g rho^2 (rho^2 = max_s |c_s|^2, g =
    :data:`_GRAM_GUARD`); ``gram_right`` (4, S), rows -2 c_s and |c_s|^2; ``frames_z`` (4 nj), row 2
    of each joint frame that holds a polytope body, its last entry (the frame's height) less the
    table's top; ``cylinders_table`` (n_cyl), each tool cylinder's lowest point above the table,
    c_z - h |a_z| - r sqrt(a_x^2 + a_y^2) (a its axis). Stacked as A^T = [centres; 1; n2_guarded]
    and B = [gram_right; 1] (both (5, S)), ``A @ B`` is every squared centre distance less the guard.

    ``Vt`` (4 nj, nv): column v is [V_v, 1] of a polytope body's hull vertex V_v (in its joint's
    frame) in that joint's four rows, so that ``frames_z @ Vt`` is every vertex's height above the
    table; ``tab_starts`` where each polytope body's columns begin; ``r_body`` each body's sphere
    radius. Built once per tool and kept in the cache by :func:`_one_config_model`; evaluated
    through CasADi's buffer interface into preallocated arrays.
    """
    import casadi as ca

    from .kinematics import joint_poses_casadi

    g = robot_geometry(tool)
    gt = _geometry_tables(tool, False)
    robot = load_ur5()
    q = ca.SX.sym("q", 6)
    J = [ca.SX(ca.DM(robot.chain.world_to_base))] + joint_poses_casadi(q, robot)
    S = len(gt["_sph_local"])
    # a body's sphere centres lie on its capsule's axis (capsule_spheres): c = p + s (e - p) with the
    # axis ends p, e posed once per body (fewer instructions than posing every centre)
    cen = []
    for bi, b in enumerate(g.bodies):
        T = J[b.joint]
        lo, hi = gt["_sph_starts"][bi], (gt["_sph_starts"][bi + 1] if bi + 1 < len(g.bodies) else S)
        X = gt["_sph_local"][lo:hi]
        p, e = gt["_cap_p"][bi], gt["_cap_q"][bi]
        d = e - p
        s_ = (X - p) @ d / max(float(d @ d), 1e-300)
        if hi - lo >= 3 and np.abs(p + s_[:, None] * d - X).max() <= 1e-12:
            pw, ew = T[:3, :3] @ ca.DM(p) + T[:3, 3], T[:3, :3] @ ca.DM(e) + T[:3, 3]
            cen.append(ca.repmat(pw, 1, hi - lo) + (ew - pw) @ ca.DM(s_[None, :]))
        else:
            cen.append(T[:3, :3] @ ca.DM(X.T) + ca.repmat(T[:3, 3], 1, hi - lo))
    C = ca.horzcat(*cen)  # (3, S)
    n2 = ca.sum1(C * C)  # (1, S)
    rho2 = ca.mmax(n2)
    n2g = n2 - _GRAM_GUARD * rho2
    gram_right = ca.vertcat(-2 * C, n2).T  # (S, 4): column-major, numpy's (4, S)
    top = float(TABLE.center[2] + TABLE.size[2] / 2)
    shapes = {sh.name: sh for sh in g.tool.shapes}
    poly, cyl, cyl_d, verts = [], [], [], []
    for bi, b in enumerate(g.bodies):
        if b.joint == 0:
            continue
        sh = shapes.get(b.name) if b.is_tool else None
        if sh is not None and sh.kind == "cylinder":
            T = J[b.joint] @ ca.DM(b.placement)
            az = ca.fabs(T[2, 2])
            r, h = float(sh.dims[0]), float(sh.dims[1]) / 2
            cyl_d.append(T[2, 3] - h * az - r * ca.sqrt(T[0, 2] ** 2 + T[1, 2] ** 2) - top)
            cyl.append(bi)
        else:
            poly.append(bi)
            verts.append((b.joint, b.points @ b.placement[:3, :3].T + b.placement[:3, 3]))  # joint frame
    joints = sorted({j for j, _ in verts})
    Fz = ca.vertcat(*[ca.vertcat(J[j][2, :3].T, J[j][2, 3] - top) for j in joints]) if joints else ca.SX(0, 1)
    Vt = np.zeros((4 * len(joints), sum(len(V) for _, V in verts)))
    starts, n = [], 0
    for j, V in verts:
        r = 4 * joints.index(j)
        Vt[r:r + 3, n:n + len(V)] = V.T
        Vt[r + 3, n:n + len(V)] = 1.0
        starts.append(n)
        n += len(V)
    f = ca.Function(f"one_config_{tool}", [q], [ca.vec(C.T), n2g.T, ca.vec(gram_right), Fz,
                                                ca.vertcat(*cyl_d) if cyl_d else ca.SX(0, 1)],
                    ["q"], ["centres", "n2_guarded", "gram_right", "frames_z", "cylinders_table"])
    if any(np.ptp(b.spheres[:, 3]) > 0 for b in g.bodies):  # pragma: no cover - capsule_spheres gives one
        raise AssertionError("min_clearance needs one sphere radius per body")
    out = {"f": f, "S": S, "poly": tuple(poly), "cyl": tuple(cyl), "Vt": Vt, "tab_starts": np.array(starts, np.intp),
           "nz": 4 * len(joints), "r_body": np.array([b.spheres[0, 3] for b in g.bodies])}
    for k in ("Vt", "tab_starts", "r_body"):
        out[k].setflags(write=False)
    return out


_LAYOUT_KEYS = ("pairs", "n_env", "_env_b", "_env_k", "_self_a", "_self_b", "_pair_radii", "_cap_rr", "_ss_r",
                "_pairs_list", "exact_pairs", "_sph_nbox", "_sph_cols", "_tab_cols", "_tab_rmax", "_tab_top", "_tab_V",
                "_tab_Vh", "_tab_vjoint", "_tab_owner", "_tab_poly", "_tab_starts", "_tab_cyl", "_tab_jslices")


@functools.lru_cache(maxsize=64)
def _pair_layout(tool: str, tables: tuple, self_collision: bool) -> dict:
    """What a CollisionChecker of ``tool`` needs of its pairs whatever its boxes' poses, sizes and
    names: the pairs (one per body and box, the table's ``base_link`` apart, then the self pairs),
    their motion bounds, and the table's exact distances (see :meth:`CollisionChecker._table_distances`).
    ``tables`` says of each box (in order) whether it is :data:`TABLE`. Built once per key and shared
    by every checker with that key (arrays read-only, lists as tuples)."""
    g = robot_geometry(tool)
    gt = _geometry_tables(tool, bool(self_collision))
    env = [(bi, k) for k, is_table in enumerate(tables) for bi, b in enumerate(g.bodies)
           if not (is_table and b.joint == 0)]
    n_env = len(env)
    selfp = [tuple(int(v) for v in p) for p in g.self_pairs] if self_collision else []
    pairs = np.array([(0, a, b) for a, b in env] + [(1, a, b) for a, b in selfp], dtype=int).reshape(-1, 3)
    t: dict = {"pairs": pairs, "n_env": n_env}
    # motion bound per pair and unit joint step: (P, 6): a box pair's row is its body's (how far
    # its points move), a self pair's is fixed by the geometry (see _geometry_tables)
    t["_pair_radii"] = np.concatenate([g.motion_radii[pairs[:n_env, 1]], gt["self_radii"]])
    # env pair lower bound: min over spheres of the body; group spheres by body
    t["_env_b"], t["_env_k"] = pairs[:n_env, 1].copy(), pairs[:n_env, 2].copy()
    # self pairs: bounded by the bodies' capsules (segment distance less both radii), in joint frames
    t["_self_a"], t["_self_b"] = pairs[n_env:, 1].copy(), pairs[n_env:, 2].copy()
    cap = gt["cap"]
    t["_cap_rr"] = cap[t["_self_a"], 6] + cap[t["_self_b"], 6]
    t["_ss_r"] = gt["_sph"][gt["_ss_i"], 3] + gt["_sph"][gt["_ss_j"], 3]
    t["_pairs_list"] = tuple(tuple(int(v) for v in row) for row in pairs)
    # the table: exact distances for free (see CollisionChecker._table_distances)
    t["_tab_cols"] = np.zeros(0, int)
    t["exact_pairs"] = np.zeros(len(pairs), bool)  # pairs that lower_bounds gives exactly
    # the table is the last box when the checker has one (``table=True`` appends it); sphere
    # bounds are computed for the boxes before it
    k = len(tables) - 1 if tables and tables[-1] else None
    t["_sph_nbox"] = len(tables) if k is None else k
    t["_sph_cols"] = np.nonzero(t["_env_k"] != (-1 if k is None else k))[0]
    if k is not None:
        shapes = {sh.name: sh for sh in g.tool.shapes}
        cols, verts, vjoint, owner, cyl = [], [], [], [], []
        for p in range(n_env):
            if t["_env_k"][p] != k:
                continue
            b = g.bodies[t["_env_b"][p]]
            sh = shapes.get(b.name) if b.is_tool else None
            if sh is not None and sh.kind == "cylinder":
                cyl.append((len(cols), b.joint, b.placement, sh.dims[0], sh.dims[1] / 2))
            else:
                V = b.points @ b.placement[:3, :3].T + b.placement[:3, 3]  # in the joint frame
                verts.append(V)
                vjoint += [b.joint] * len(V)
                owner += [len(cols)] * len(V)
            cols.append(p)
        t["_tab_cols"] = np.array(cols, int)
        # second-order motion bound for the table pairs (see _check_path): max_j R_jb per body
        t["_tab_rmax"] = g.motion_radii[t["_env_b"][t["_tab_cols"]]].max(axis=1)
        t["_tab_top"] = float(TABLE.center[2] + TABLE.size[2] / 2)
        t["_tab_V"] = np.concatenate(verts) if verts else np.zeros((0, 3))
        # homogeneous, column per vertex: a frame's row 2 times it is the vertex's height (one product)
        t["_tab_Vh"] = np.ascontiguousarray(np.concatenate([t["_tab_V"], np.ones((len(t["_tab_V"]), 1))], 1).T)
        t["_tab_vjoint"] = np.array(vjoint, int)
        t["_tab_owner"] = np.array(owner, int)
        t["_tab_poly"] = np.unique(t["_tab_owner"])  # table-column indices of the polytope bodies
        t["_tab_starts"] = np.searchsorted(t["_tab_owner"], t["_tab_poly"])
        t["_tab_cyl"] = tuple(cyl)
        js = t["_tab_vjoint"]
        edges = np.flatnonzero(np.diff(js)) + 1 if len(js) else np.zeros(0, int)
        bounds = np.concatenate([[0], edges, [len(js)]]) if len(js) else np.zeros(0, int)
        t["_tab_jslices"] = tuple((int(js[a]), slice(int(a), int(b))) for a, b in zip(bounds[:-1], bounds[1:]))
        t["exact_pairs"][t["_tab_cols"]] = True
    for v in t.values():
        if isinstance(v, np.ndarray):
            v.setflags(write=False)
    return t


@functools.lru_cache(maxsize=256)
def _pair_names(tool: str, tables: tuple, self_collision: bool, box_names: tuple) -> tuple:
    """A checker's ``pair_names``: (body, box) or (body, body) per pair of :func:`_pair_layout`."""
    names = [b.name for b in robot_geometry(tool).bodies]
    return tuple((names[a], box_names[b]) if k == 0 else (names[a], names[b])
                 for k, a, b in _pair_layout(tool, tables, self_collision)["_pairs_list"])


@functools.lru_cache(maxsize=64)
def _one_layout(tool: str, tables: tuple, self_collision: bool) -> dict:
    """The layout of :meth:`CollisionChecker._one_setup`'s work vector for a checker of ``tool`` with
    these boxes (see :func:`_pair_layout`), whatever their poses: where each pair's values lie, the
    offsets subtracted after the minima, which bounds are exact. Shared, read-only (tuples)."""
    lay = _pair_layout(tool, tables, self_collision)
    gt = _geometry_tables(tool, bool(self_collision))
    pairs, n_env, env_b, env_k, sph_cols = lay["pairs"], lay["n_env"], lay["_env_b"], lay["_env_k"], lay["_sph_cols"]
    m = _one_config_model(tool)
    nb, nbx, S = len(robot_geometry(tool).bodies), lay["_sph_nbox"], m["S"]
    r_body = m["r_body"]
    tab = {int(env_b[p]): int(p) for p in lay["_tab_cols"]}
    poly = [tab[b] for b in m["poly"]] if tab else []
    cyl = [tab[b] for b in m["cyl"]] if tab else []
    box_pair = -np.ones(nbx * nb, int)  # (box, body) -> its pair
    box_pair[env_k[sph_cols] * nb + env_b[sph_cols]] = sph_cols
    ss_start = gt["_ss_start"]
    nss = len(gt["_ss_i"])
    n_self = len(pairs) - n_env
    if n_self != (len(ss_start) if nss else 0):  # pragma: no cover
        raise AssertionError("min_clearance's self pairs do not match their sphere pairs")
    perm = box_pair.tolist() + poly + cyl + list(range(n_env, len(pairs)))
    if sorted(p for p in perm if p >= 0) != list(range(len(pairs))):  # pragma: no cover
        raise AssertionError("min_clearance's pair layout does not cover every pair once")
    nv = m["Vt"].shape[1] if poly else 0
    w_tab = nbx * S
    w_cyl = w_tab + nv
    w_self = w_cyl + len(cyl)
    starts = np.concatenate([(k * S + gt["_sph_starts"]) for k in range(nbx)]
                            + [w_tab + m["tab_starts"][:len(poly)], w_cyl + np.arange(len(cyl)),
                               w_self + (ss_start if nss else np.zeros(0, int))]).astype(np.intp)
    i_self = nbx * nb + len(poly) + len(cyl)
    # subtracted after the minima: radii (self pairs: both, and 1e-9 m); -inf: no pair (bound +inf)
    off = np.zeros(len(perm))
    off[:nbx * nb] = np.tile(r_body, nbx)
    off[:nbx * nb][box_pair < 0] = -np.inf
    if nss:
        off[i_self:] = lay["_ss_r"][ss_start] + 1e-9
    exact = np.zeros(len(perm), bool)
    exact[nbx * nb:i_self] = True
    ss_flat = (gt["_ss_i"] * S + gt["_ss_j"]).astype(np.intp)
    for a in (starts, off, ss_flat):
        a.setflags(write=False)
    return {"m": m, "perm": tuple(perm), "starts": starts, "off": off, "exact_l": tuple(exact.tolist()),
            "poly": tuple(poly), "cyl": tuple(cyl), "nss": nss, "w_tab": w_tab, "w_cyl": w_cyl, "w_self": w_self,
            "i_self": i_self, "ss_flat": ss_flat}


class _BodyPoses:
    """Body poses of frames F (K, 7, 4, 4), made where they are indexed: ``poses[rows, bodies]`` is
    ``F[rows, joint_of[bodies]] @ placements[bodies]``, the product of each 4 x 4 pair that
    ``F[..., joint_of, :, :] @ placements`` makes for all of them (numpy's matmul takes each matrix
    of a stack alone: the same values), for the few that exact distances need."""

    __slots__ = ("F", "joint_of", "placements")

    def __init__(self, F: np.ndarray, joint_of: np.ndarray, placements: np.ndarray):
        self.F, self.joint_of, self.placements = F, joint_of, placements

    def __getitem__(self, key):
        rows, bodies = key
        return np.matmul(self.F[rows, self.joint_of[bodies]], self.placements[bodies])


class CollisionChecker:
    """Distances between the robot (with its tool) and a scene's boxes plus the table.

    Build once per scene (``CollisionChecker(scene)`` or ``CollisionChecker.from_boxes``) and
    query many configurations. Not thread-safe (the fcl objects hold poses). What does not depend
    on the boxes' poses, sizes and names (pairs, motion bounds, the table's tables, min_clearance's
    layout) is built once per tool and number of boxes and shared, read-only, by every checker.
    """

    def __init__(self, scene: Scene | None = None, *, tool: str | None = None, boxes=None,
                 table: bool = True, self_collision: bool = True):
        import fcl

        if scene is not None:
            tool = scene.tool if tool is None else tool
            boxes = list(scene.obstacles) if boxes is None else list(boxes)
        tool = tool or "none"
        boxes = list(boxes or [])
        if table:
            boxes = boxes + [TABLE]
        self.robot: Robot = load_ur5()
        self.geometry = g = robot_geometry(tool)
        self._tool_name = tool
        self._self_collision = bool(self_collision)
        self._one = None  # min_clearance's compiled query (_one_setup), made on its first call
        self.boxes = tuple(boxes)
        self._tables = tuple(bx is TABLE for bx in self.boxes)
        self._body_geoms = [b.geometry for b in g.bodies]
        self._body_objs = [fcl.CollisionObject(b.geometry, fcl.Transform()) for b in g.bodies]
        self._box_geoms = [fcl.Box(*bx.size) for bx in self.boxes]
        rotations = [bx.rotation for bx in self.boxes]  # each box's matrix made once (Box.rotation makes it anew)
        self._box_objs = [fcl.CollisionObject(gb, fcl.Transform(R, bx.center))
                          for gb, R, bx in zip(self._box_geoms, rotations, self.boxes)]
        lay = _pair_layout(tool, self._tables, self._self_collision)
        for name in _LAYOUT_KEYS:
            if name in lay:
                setattr(self, name, lay[name])
        box_names = tuple(bx.name for bx in self.boxes)
        try:
            self.pair_names = _pair_names(tool, self._tables, self._self_collision, box_names)
        except TypeError:  # a name that cannot be a cache key
            self.pair_names = _pair_names.__wrapped__(tool, self._tables, self._self_collision, box_names)
        # sphere tables, capsules and sphere pairs: the tool's (shared by every checker of that tool)
        gt = _geometry_tables(tool, self._self_collision)
        for name in ("_sph", "_owner", "_joint_of", "_placements", "_cap_p", "_cap_q", "_ss_i", "_ss_j", "_ss_start",
                     "_sph_r", "_sph_joint", "_sph_local", "_sph_starts", "_sph_jslices", "_sph_bslices"):
            setattr(self, name, gt[name])
        self._box_R = np.array(rotations, float).reshape(-1, 3, 3)
        self._box_c = np.array([bx.center for bx in self.boxes], float).reshape(-1, 3)
        self._box_h = np.array([bx.size for bx in self.boxes], float).reshape(-1, 3) / 2
        # box frame: local = R^T (c - t)  ->  C @ R - t @ R
        self._box_cR = np.einsum("bj,bjk->bk", self._box_c, self._box_R)
        self._data_ = None  # pinocchio Data of robot.model (self._data), made on first use
        self._path_cache: dict = {}
        self._exact = None  # _exact_setup's table, made on first use
        self._pair_cols = None  # _pair_arrays, made on first use
        self._tf = fcl.Transform()  # reused to pose a body: its rotation and translation set in place
        self._support = None  # _support_setup's tables, made on first use
        # for lower_bounds, the boxes bounded with spheres (all but the table), columns grouped by
        # axis (every box's x, then y, then z): C @ _sph_boxRg - _sph_boxcRg is every sphere centre
        # in every box frame, each axis a contiguous block
        nb = self._sph_nbox
        self._sph_boxRg = np.ascontiguousarray(self._box_R[:nb].transpose(1, 2, 0).reshape(3, -1))
        self._sph_boxcRg = self._box_cR[:nb].T.ravel()
        self._sph_boxhg = self._box_h[:nb].T.ravel()

    @property
    def _data(self):
        """A pinocchio Data of ``robot.model`` for this checker's one-configuration frames."""
        if self._data_ is None:
            self._data_ = self.robot.model.createData()
        return self._data_

    def _table_distances(self, F: np.ndarray) -> np.ndarray:
        """Exact signed distances (..., n_table_pairs) of the bodies to the table, for free: the table
        is a box 4 x 4 m whose top face is the plane z = top, so a convex body's signed distance to it
        is (lowest point's z - top) while the body is above it (and a lower bound of it otherwise).
        The lowest point of a hull is its lowest vertex; of a tool cylinder (axis a),
        c_z - h |a_z| - r sqrt(a_x^2 + a_y^2), which is r sqrt(1 - a_z^2) without its loss of digits
        near a vertical axis. The tables come from :func:`_pair_layout`."""
        out = np.empty(F.shape[:-3] + (len(self._tab_cols),))
        if len(self._tab_V):
            z = np.empty(F.shape[:-3] + (len(self._tab_V),))
            for j, sl in self._tab_jslices:  # one matrix product per joint frame: its row 2, [V; 1]
                np.matmul(F[..., j, 2, :], self._tab_Vh[:, sl], out=z[..., sl])
            out[..., self._tab_poly] = np.minimum.reduceat(z, self._tab_starts, axis=-1) - self._tab_top
        for col, j, P, r, h in self._tab_cyl:
            T = F[..., j, :, :] @ P
            az = np.abs(T[..., 2, 2])
            hor = np.sqrt(T[..., 0, 2] ** 2 + T[..., 1, 2] ** 2)
            out[..., col] = T[..., 2, 3] - h * az - r * hor - self._tab_top
        return out

    @property
    def pair_radii(self) -> np.ndarray:
        """Motion bound (P, 6) [m per rad] of each pair: along a joint change dq, the pair's distance
        changes by at most ``sum_j |dq_j| pair_radii[p, j]``. For a box pair, no point of the body moves
        more than that; for a self pair, no point of the body further down the chain moves more than
        that in the frame of the other (only the joints between the two move one against the other)."""
        return self._pair_radii

    @classmethod
    def from_boxes(cls, boxes, tool: str = "none", **kw) -> "CollisionChecker":
        return cls(None, tool=tool, boxes=boxes, **kw)

    # ------------------------------------------------------------------ poses
    def frames(self, q) -> np.ndarray:
        """Poses (..., 7, 4, 4) in ``base`` of the world (index 0) and the six joints (1..6)."""
        q = np.asarray(q, float)
        if q.shape == (6,):
            return _frames_one(self.robot, self._data, q)
        q2 = _check_q(q).reshape(-1, 6)
        F = np.empty((len(q2), 7, 4, 4))  # the world's pose, then the joints' written into place (no concatenation)
        F[:, 0] = self.robot.chain.world_to_base
        _joint_poses_into(q2, self.robot, F[:, 1:])
        return F.reshape(q.shape[:-1] + (7, 4, 4))

    def body_poses(self, q) -> np.ndarray:
        """Poses (..., nb, 4, 4) of the bodies in ``base`` for configurations q (..., 6)."""
        return self.frames(q)[..., self._joint_of, :, :] @ self._placements

    def sphere_centers(self, q, frames=None) -> np.ndarray:
        """Centres (..., S, 3) of all bodies' covering spheres in ``base``."""
        F = self.frames(q) if frames is None else frames
        if F.ndim == 3:  # one configuration: one gather and product is cheaper than a loop
            T = F[self._sph_joint]
            return np.einsum("sij,sj->si", T[:, :3, :3], self._sph_local) + T[:, :3, 3]
        C = np.empty(F.shape[:-3] + (len(self._sph_local), 3))
        for j, sl in self._sph_jslices:  # one matrix product per joint frame (spheres sorted by joint)
            np.add(self._sph_local[sl] @ np.swapaxes(F[..., j, :3, :3], -1, -2), F[..., j, None, :3, 3],
                   out=C[..., sl, :])
        return C

    # ------------------------------------------------------------------ bounds
    def lower_bounds(self, q, frames=None) -> np.ndarray:
        """Lower bounds (..., P) on every pair's signed distance [m]: a body-box pair from the body's
        sphere cover, a self pair from the two bodies' capsules (the table's pairs exactly)."""
        F = self.frames(q) if frames is None else frames
        # sphere centres only where a box is bounded by spheres (the table's pairs are exact)
        out = np.empty(F.shape[:-3] + (len(self.pairs),))  # body-box pairs, then self pairs
        self._env_bounds(self.sphere_centers(q, F) if self._sph_nbox else None, F, out[..., :self.n_env])
        if len(self._self_a):
            # self pairs: the capsules' distance (every hull lies in its capsule); 19 segment pairs per
            # configuration instead of hundreds of sphere pairs, and tighter than the spheres
            T = F[..., self._joint_of, :3, :]  # (..., nb, 3, 4)
            Pw = np.einsum("...bij,bj->...bi", T[..., :3], self._cap_p) + T[..., 3]
            Qw = np.einsum("...bij,bj->...bi", T[..., :3], self._cap_q) + T[..., 3]
            sa, sb = self._self_a, self._self_b
            # the pairs' ends gathered component-first (3, ..., pairs), contiguous: the same values as
            # segment_distance_bound's own layout of Pw[..., sa, :] etc.
            Pc, Qc = np.moveaxis(Pw, -1, 0), np.moveaxis(Qw, -1, 0)
            selfd = _segment_distance_bound_cf(np.take(Pc, sa, axis=-1), np.take(Qc, sa, axis=-1),
                                               np.take(Pc, sb, axis=-1), np.take(Qc, sb, axis=-1))
            np.subtract(selfd, self._cap_rr, out=out[..., self.n_env:])
        return out

    def _one_setup(self) -> None:
        """Set up min_clearance's query of one configuration (see :meth:`_one_bounds`).

        Every value a bound is the minimum of goes into one work vector W, each pair's values
        contiguous, and one ``minimum.reduceat`` takes every bound at once. W holds, in turn: the
        sphere-box values (box-major, each box's row all S spheres: every (box, body) pair of the
        boxes before the table, in the order of ``pairs``), the table's vertex heights (each
        polytope body's), the tool cylinders' table distances and the self pairs' guarded squared
        sphere-pair distances; bound i is pair ``perm[i]`` of ``pairs`` (-1: a (box, body) entry
        that is no pair, as base_link against a table among the boxes, bound +inf). A body's
        spheres share one radius (:func:`capsule_spheres`), so radii are subtracted after the
        minimum and square roots are taken of the self pairs' minima only (both monotone: the same
        values as term by term). The CasADi Function (:func:`_one_config_model`, one per tool)
        writes its outputs into this checker's arrays and every numpy step writes into arrays made
        here: a query allocates almost nothing.
        """
        if not len(self.pairs):  # nothing to check: the minimum over no pairs, +inf (or the cap)
            self._one = (lambda q: np.zeros(0), [], lambda q, cap: (min(np.inf, cap), ("", "")), ())
            return
        lay = _one_layout(self._tool_name, self._tables, self._self_collision)
        m, perm, starts, exact_l = lay["m"], lay["perm"], lay["starts"], lay["exact_l"]
        nbx, S, poly, nss = self._sph_nbox, m["S"], lay["poly"], lay["nss"]
        w_cyl, w_self, w_tab, i_self = lay["w_cyl"], lay["w_self"], lay["w_tab"], lay["i_self"]
        tab = len(self._tab_cols) > 0
        W = np.empty(w_self + nss)
        raw, lb = np.empty(len(perm)), np.empty(len(perm))
        off = lay["off"]
        buf2, post = _one_post_function(i_self, len(perm) - i_self).buffer()
        buf2.set_arg(0, memoryview(raw))
        buf2.set_arg(1, memoryview(off))
        buf2.set_res(0, memoryview(lb))
        # CasADi's low-overhead buffer interface: the Function reads q and writes its outputs in place
        qbuf = np.zeros(6)
        At = np.empty((5, S))  # rows: the centres, 1, the guarded squared norms (A's columns)
        At[3] = 1.0
        B = np.empty((5, S))  # rows: -2 centres, squared norms, 1
        B[4] = 1.0
        Fz = np.empty(m["nz"])
        cyl_out = W[w_cyl:w_self] if tab else np.empty(len(m["cyl"]))
        buf, ev = m["f"].buffer()
        buf.set_arg(0, memoryview(qbuf))
        for i, arr in enumerate((At[:3], At[4], B[:4], Fz, cyl_out)):
            buf.set_res(i, memoryview(arr.reshape(-1)))
        Ch = At[:4]  # homogeneous centres (4, S)
        if nbx:
            # every sphere centre in every box frame, l = R_k^T (c_s - centre_k), in one product: BM's
            # rows (sign, axis a, box k) give l_a - h_a and -l_a - h_a, their maximum |l_a| - h_a
            Rt = self._box_R[:nbx].transpose(2, 0, 1)  # (axis a, box k, 3): box k's axis a in base
            lc = np.einsum("akj,kj->ak", Rt, self._box_c[:nbx])  # each centre's coordinates, box frames
            h = self._box_h[:nbx].T  # (axis, box)
            BM = np.concatenate([np.concatenate([Rt, (-lc - h)[..., None]], axis=2),
                                 np.concatenate([-Rt, (lc - h)[..., None]], axis=2)]).reshape(6 * nbx, 4)
            Y = np.empty((6 * nbx, S))
            Yp, Ym = Y[:3 * nbx], Y[3 * nbx:]
            L = np.empty((3 * nbx, S))
            Lx, Ly, Lz = L[:nbx], L[nbx:2 * nbx], L[2 * nbx:]
            ins = np.empty((nbx, S))
            zero_L, zero_ins = np.zeros_like(L), np.zeros_like(ins)
            W_box = W[:w_tab].reshape(nbx, S)
        if poly:
            Vt, W_tab = m["Vt"], W[w_tab:w_cyl]
        if nss:
            A = At.T
            G = np.empty((S, S))
            Gf = G.reshape(-1)
            ss_flat = lay["ss_flat"]
            W_self = W[w_self:]

        def query(q):
            qbuf[:] = q
            ev()
            if nbx:
                # signed point-box distance of each centre: |l| - h per axis; outside the box the norm
                # of its positive part, inside the largest (negative) component
                np.dot(BM, Ch, out=Y)
                np.maximum(Yp, Ym, out=L)
                np.maximum(Lx, Ly, out=ins)
                np.maximum(ins, Lz, out=ins)
                np.minimum(ins, zero_ins, out=ins)
                np.maximum(L, zero_L, out=L)
                np.multiply(L, L, out=L)
                np.add(Lx, Ly, out=W_box)
                np.add(W_box, Lz, out=W_box)
                np.sqrt(W_box, out=W_box)
                np.add(W_box, ins, out=W_box)
            if poly:
                np.dot(Fz, Vt, out=W_tab)  # every vertex's height above the table
            if nss:
                np.dot(A, B, out=G)  # squared centre distances less the rounding guard
                Gf.take(ss_flat, out=W_self, mode="clip")
            np.minimum.reduceat(W, starts, out=raw)
            post()  # lb = raw - off; the self pairs' entries sqrt(max(raw, 0)) - off
            return lb

        pairs_l, names = self._pairs_list, self.pair_names
        joint_of, placements = self._joint_of.tolist(), self._placements
        robot = self.robot
        objs, geoms, box_objs, box_geoms = self._body_objs, self._body_geoms, self._box_objs, self._box_geoms
        tf = self._tf
        inf = np.inf

        def search(q, cap):
            """Branch and bound over the bounds of q (see min_clearance): (distance, pair name)."""
            query(q)
            order = lb.argsort().tolist()
            best, best_i, posed = inf, order[0], None
            for i in order:
                v = lb.item(i)
                if v >= (best if best < cap else cap):  # noqa: FURB136 - no call in the loop
                    break
                if exact_l[i] and v >= 0:
                    d = v
                else:  # python-fcl, the bodies posed as distance() poses them (pinocchio's frames)
                    if posed is None:
                        posed, F = set(), _frames_one(robot, self._data, q)  # Data made on first use
                    kind, a, b = pairs_l[perm[i]]
                    for bi in ((a,) if kind == 0 else (a, b)):
                        if bi not in posed:
                            T = F[joint_of[bi]] @ placements[bi]
                            tf.setRotation(T[:3, :3])
                            tf.setTranslation(T[:3, 3])
                            objs[bi].setTransform(tf)  # fcl copies the transform into the object
                            posed.add(bi)
                    d = _fcl_distance_value(objs[a], box_objs[b] if kind == 0 else objs[b], geoms[a],
                                            box_geoms[b] if kind == 0 else geoms[b])
                if d < best:
                    best, best_i = d, i
            return min(best, cap), names[perm[best_i]]

        # the buffers hold raw pointers: every array they write or read is kept alive with them
        self._one = (query, perm, search, (buf, buf2, qbuf, At, B, Fz, cyl_out, raw, off, lb))

    def _one_bounds(self, q) -> np.ndarray:
        """Lower bounds (P,) at one configuration q (6,), as :meth:`min_clearance` orders its pairs
        by them: a body-box pair by the body's sphere cover, a table pair exactly (the lowest
        vertex, a cylinder's lowest point), a self pair by its sphere pairs (centre distance less
        both radii and 1e-9 m). In the order of ``pairs``."""
        q = np.asarray(q, float)
        if q.shape != (6,):
            raise InvalidInputError("q", "a configuration of shape (6,)", f"shape {q.shape}")
        if self._one is None:
            self._one_setup()
        query, perm = self._one[:2]
        lb, keep = query(q), np.array(perm) >= 0
        out = np.empty(len(self.pairs))
        out[np.array(perm)[keep]] = lb[keep]
        return out

    def _env_bounds(self, C: np.ndarray, F: np.ndarray, out=None) -> np.ndarray:
        """Body-box lower bounds (..., n_env) from sphere centres C (..., S, 3; not used, may be None,
        without boxes other than the table) and frames F (..., 7, 4, 4), written into ``out`` where given."""
        # spheres vs boxes (the table apart: its pairs are exact, _table_distances): signed point-box
        # distance in each box's frame
        nbox = self._sph_nbox
        env = np.empty(F.shape[:-3] + (self.n_env,)) if out is None else out
        if nbox:
            lead, S = C.shape[:-2], C.shape[-2]
            K = int(np.prod(lead)) if lead else 1
            # (3 nbox, K, S): x in every box frame, then y, then z, straight out of one product (each
            # axis' block and each box's rows contiguous, every step below one long loop instead of
            # many of nbox elements, spheres last for the minimum over each body's)
            L = (self._sph_boxRg.T @ C.reshape(-1, 3).T).reshape(3 * nbox, K, S)
            L -= self._sph_boxcRg[:, None, None]
            np.abs(L, out=L)
            L -= self._sph_boxhg[:, None, None]  # |local| - half size
            lx, ly, lz = L[:nbox], L[nbox:2 * nbox], L[2 * nbox:]
            P2 = np.maximum(L, 0.0)
            P2 *= P2
            sb = P2[:nbox] + P2[nbox:2 * nbox]
            sb += P2[2 * nbox:]
            np.sqrt(sb, out=sb)  # outside part (nbox, K, S)
            inside = np.maximum(lx, ly)
            np.maximum(inside, lz, out=inside)
            np.minimum(inside, 0.0, out=inside)
            sb += inside  # inside part
            # less the radii, written spheres first (S, nbox, K), so that each body's minimum over its
            # spheres is one reduction over contiguous rows (minimum.reduceat over the last axis of
            # (nbox, K, S) is several times slower; a minimum is exact, in any order)
            sbT = np.empty((S,) + sb.shape[:2])
            np.subtract(sb, self._sph_r, out=sbT.transpose(1, 2, 0))
            body_box = np.empty((len(self._sph_bslices),) + sb.shape[:2])  # (nb, nbox, K)
            for i, (lo, hi) in enumerate(self._sph_bslices):
                np.minimum.reduce(sbT[lo:hi], axis=0, out=body_box[i])
            c = self._sph_cols
            env[..., c] = body_box[self._env_b[c], self._env_k[c]].T.reshape(lead + (len(c),))
        if len(self._tab_cols):
            env[..., self._tab_cols] = self._table_distances(F)
        return env

    # ------------------------------------------------------------------ exact
    def _set_poses(self, T_bodies: np.ndarray, which) -> None:
        import fcl

        for bi in which:
            T = T_bodies[bi]
            self._body_objs[bi].setTransform(fcl.Transform(T[:3, :3], T[:3, 3]))

    def _exact_setup(self) -> list:
        """Per pair, what :meth:`_exact_entries` needs (made once per checker): the bodies it poses
        with their fcl objects, the two fcl objects and geometries, whether it is a body-box pair."""
        if self._exact is None:
            objs, boxes, geoms, bgeoms = self._body_objs, self._box_objs, self._body_geoms, self._box_geoms
            self._exact = [(((a, objs[a]),), objs[a], boxes[b], geoms[a], bgeoms[b], True) if kind == 0 else
                           (((a, objs[a]), (b, objs[b])), objs[a], objs[b], geoms[a], geoms[b], False)
                           for kind, a, b in self._pairs_list]
        return self._exact

    def _exact_entries(self, T: np.ndarray, rows: np.ndarray, cols: np.ndarray, witness=None) -> np.ndarray:
        """Exact distances of pairs cols[k] at body poses T[rows[k]] (rows sorted; T (K, nb, 4, 4) or a
        :class:`_BodyPoses`, indexed as ``T[rows, bodies]``): one python loop, each body posed once per
        row. With ``witness`` (len(rows), 3), a body-box entry that is apart also gets python-fcl's
        direction from the box's nearest point to the body's (unnormalised; NaN elsewhere).

        The values are :func:`fcl_signed_distance`'s (python-fcl's unsigned distance, where it is not
        positive that function's signed one); a result object is made only where its nearest points
        are kept (:class:`_Result`)."""
        import fcl

        out = np.empty(len(rows))
        table = self._exact_setup()
        # every entry's body pose (and its second body's, for a self pair) in one batch
        pl = self._pair_arrays()
        kind, A, B = pl[0][cols], pl[1][cols], pl[2][cols]
        PA = T[rows, A]
        two = np.flatnonzero(kind == 1)
        PB = np.empty_like(PA)
        if len(two):
            PB[two] = T[rows[two], B[two]]
        RA, tA, RB, tB = PA[:, :3, :3], PA[:, :3, 3], PB[:, :3, :3], PB[:, :3, 3]
        tf = self._tf
        set_rot, set_trans = tf.setRotation, tf.setTranslation
        distance, request, no_result = fcl.distance, _requests()[0], _NO_RESULT
        want = witness is not None
        wk, wp = [], []
        posed = [-1] * len(self._body_objs)  # the row each body was last posed at (rows sorted: posed once per row)
        for k, (r, p) in enumerate(zip(rows.tolist(), cols.tolist())):
            pose, o1, o2, g1, g2, env = table[p]
            bi, obj = pose[0]
            if posed[bi] != r:
                set_rot(RA[k])
                set_trans(tA[k])
                obj.setTransform(tf)  # fcl copies the transform into the object
                posed[bi] = r
            if not env:  # a self pair: its second body too
                bi, obj = pose[1]
                if posed[bi] != r:
                    set_rot(RB[k])
                    set_trans(tB[k])
                    obj.setTransform(tf)
                    posed[bi] = r
            keep = want and env
            res = _Result() if keep else no_result
            d = float(distance(o1, o2, request, res))
            if not d > 0:  # touching, or NaN: as fcl_signed_distance
                d, res = fcl_signed_distance(o1, o2, g1, g2)
            out[k] = d
            if keep and d > 0:
                wk.append(k)
                wp.append(res.nearest_points)
        if wk:
            pts = np.array(wp, float)  # (E, 2, 3)
            witness[wk] = pts[:, 0] - pts[:, 1]
        return out

    def _pair_arrays(self) -> tuple:
        """``pairs``' columns (kind, body, box or body), contiguous."""
        if self._pair_cols is None:
            self._pair_cols = tuple(np.ascontiguousarray(self.pairs[:, i]) for i in range(3))
        return self._pair_cols

    def _pair_distance(self, p: int) -> float:
        kind, a, b = self.pairs[p]
        o2 = self._box_objs[b] if kind == 0 else self._body_objs[b]
        g2 = self._box_geoms[b] if kind == 0 else self._body_geoms[b]
        return fcl_signed_distance(self._body_objs[a], o2, self._body_geoms[a], g2)[0]

    def distance(self, q, pair: int | tuple[str, str]) -> float:
        """Exact signed distance [m] of one pair (index or names) at configuration q (6,)."""
        p = self.pair_names.index(tuple(pair)) if not isinstance(pair, (int, np.integer)) else int(pair)
        T = self.body_poses(q)
        kind, a, b = self.pairs[p]
        self._set_poses(T, [a] if kind == 0 else [a, b])
        return self._pair_distance(p)

    def closest_points(self, q, pair: int | tuple[str, str]) -> tuple[float, np.ndarray]:
        """Exact signed distance [m] of one pair (index or names) at configuration q (6,), and its
        witness points (2, 3) in ``base``: the point of the first body, then of the second, nearest
        to each other (python-fcl's nearest points, which it gives in the world frame). Apart, their
        distance is the pair's distance; where two boxes overlap, the points are those of
        :func:`fcl_signed_distance` (their difference along the axis of least overlap).

        Raises:
            InvalidInputError: q not of shape (6,), or a pair that is not checked here.
        """
        q = np.asarray(q, float)
        if q.shape != (6,):
            raise InvalidInputError("q", "a configuration of shape (6,)", f"shape {q.shape}")
        if isinstance(pair, (int, np.integer)):
            if not 0 <= int(pair) < len(self.pairs):
                raise InvalidInputError("pair", f"a pair index in [0, {len(self.pairs)})", int(pair))
            p = int(pair)
        else:
            if tuple(pair) not in self.pair_names:
                raise InvalidInputError("pair", "a checked pair of body names (CollisionChecker.pair_names)",
                                        tuple(pair))
            p = self.pair_names.index(tuple(pair))
        T = self.body_poses(q)
        kind, a, b = self.pairs[p]
        self._set_poses(T, [a] if kind == 0 else [a, b])
        o2 = self._box_objs[b] if kind == 0 else self._body_objs[b]
        g2 = self._box_geoms[b] if kind == 0 else self._body_geoms[b]
        d, res = fcl_signed_distance(self._body_objs[a], o2, self._body_geoms[a], g2)
        return float(d), np.array([np.asarray(x, float) for x in res.nearest_points])

    def distances(self, q) -> np.ndarray:
        """Exact signed distances (P,) of every pair at configuration q (6,) [m]."""
        T = self.body_poses(q)
        self._set_poses(T, range(len(self.geometry.bodies)))
        return np.array([self._pair_distance(p) for p in range(len(self.pairs))])

    def min_clearance(self, q, cap: float = np.inf) -> Clearance:
        """Smallest signed distance over all pairs at q (6,) [m], with the pair where it occurs.

        Branch and bound: pairs are evaluated exactly (fcl) in the order of their lower bounds
        (:meth:`_one_bounds`: sphere covers, the table's pairs exact, self pairs by their sphere
        pairs; one CasADi evaluation and a few numpy products per query) until the next bound
        exceeds the best distance found. With a finite ``cap`` the search stops at the cap: a
        clearance above it is reported as ``cap`` (cheaper yes/no queries). A checker without pairs
        (no boxes, no table, no self pairs) reports ``min(inf, cap)`` and the pair ``("", "")``.

        Raises:
            InvalidInputError: q not of shape (6,).
        """
        q = np.asarray(q, float)
        if q.shape != (6,):
            raise InvalidInputError("q", "a configuration of shape (6,)", f"shape {q.shape}")
        if self._one is None:
            self._one_setup()
        d, pair = self._one[2](q, cap)
        return Clearance(float(d), pair)

    def min_clearance_batch(self, Q, cap: float = np.inf) -> np.ndarray:
        """Minimum clearance (n,) [m] of each configuration of Q (n, 6)."""
        Q = np.asarray(Q, float).reshape(-1, 6)
        return np.array([self.min_clearance(q, cap).distance for q in Q])

    def in_collision(self, q) -> bool:
        """True if some pair touches or penetrates at q (6,) (signed distance <= 0)."""
        return self.min_clearance(q, cap=1e-12).distance <= 0.0

    # ------------------------------------------------------------------ certified path
    def check_path(self, Q, margin: float = 0.0, max_depth: int = 14, tighten: float = 0.5,
                   step: float = 0.02, second_order: bool = False) -> PathCheck:
        """Certify the joint-space polyline through Q (m, 6) against collision.

        Returns a :class:`PathCheck`; ``ok`` only if every point of every segment is proven to keep
        clearance >= ``margin`` [m] (sphere bounds and exact distances at the ends of each
        (sub)segment, with the motion bound in between, bisecting up to ``max_depth`` times).
        A (sub)segment is accepted for a pair once its certified bound reaches
        ``margin + tighten * (min end clearance - margin)``, so that ``clearance_bound`` says
        something about the path and not only that it clears the margin. Segments are first cut
        into pieces (on the same polyline) whose motion bound is at most ``step`` [m].
        ``where`` and ``reason`` name the caller's waypoints and segments.

        ``second_order=True`` (what :func:`safety.certify` uses) adds, for a body-box pair with exact
        ends, the bound of python-fcl's witness directions at the ends: along a fixed direction n
        the gap between the body's and the box's projections is a lower bound on their distance
        (the distance itself along the witness direction) and, the box being fixed, stays above
        min(gap at a, gap at b) - M/8 over the segment (M = (sum_j |dq_j|)^2 max_j R_jb, as for the
        table), second order in the step where the motion bound is first order; with ``tighten=0``
        a bound within 1 cm of the margin that the bounds alone certify gets exact ends only where
        it could be the reported minimum (below the smallest other certified bound). Both only
        ever add proven bounds: what the default mode certifies, this one certifies, with a
        ``clearance_bound`` that may differ slightly (other pieces, other bounds).
        """
        Q = np.asarray(Q, float)
        if Q.ndim != 2 or Q.shape[1] != 6 or len(Q) < 1:
            raise InvalidInputError("Q", "waypoints of shape (m, 6), m >= 1", f"shape {Q.shape}")
        if not np.all(np.isfinite(Q)):
            raise InvalidInputError("Q", "finite joint angles", "NaN or inf")
        key = (Q.tobytes(), float(margin), int(max_depth), float(tighten), float(step), bool(second_order))
        if key in self._path_cache:
            return self._path_cache[key]
        for k2, r2 in self._path_cache.items():  # certified at a larger margin: certified at this one
            if r2.ok and k2[0] == key[0] and k2[2:] == key[2:] and k2[1] >= margin:
                return r2
        # Pre-subdivide each segment (points on the same polyline) so that the motion bound of a
        # piece is at most `step`: batched sphere bounds on many points are cheaper than bisection.
        per = np.abs(np.diff(Q, axis=0)) @ self._pair_radii.T  # (m-1, P): delta per segment
        n_sub = np.clip(np.ceil(per.max(axis=1, initial=0.0) / step), 1, 64).astype(int) if len(Q) > 1 else []
        # piece i of segment k ends at Q[k] + (i / n_k) (Q[k + 1] - Q[k]), i = 1..n_k (one array operation)
        n_sub = np.asarray(n_sub, int)
        kk = np.repeat(np.arange(len(n_sub)), n_sub)
        ends = np.cumsum(n_sub)
        ii = np.arange(1, len(kk) + 1) - np.repeat(ends - n_sub, n_sub)
        R = np.concatenate([Q[:1], Q[kk] + (ii / n_sub[kk])[:, None] * (Q[kk + 1] - Q[kk])])
        is_wp = np.full(len(kk) + 1, -1)
        is_wp[0] = 0
        is_wp[ends] = np.arange(1, len(n_sub) + 1)
        result = self._check_path(R, margin, max_depth, tighten, kk.astype(int), is_wp, bool(second_order))
        if len(self._path_cache) >= 16:
            self._path_cache.pop(next(iter(self._path_cache)))
        self._path_cache[key] = result
        return result

    def _support_setup(self) -> tuple:
        """Per body, what :meth:`_direction_gaps` needs of its support function: the bodies grouped by
        kind, (body indices, vertex matrix (3, nv)) for each polytope (an arm link's hull vertices, a
        tool box's corners: the points its fcl shape is the convex hull of), (body, radius, half
        length) for each tool cylinder (its fcl shape's axis is the body frame's z); then, per body,
        ``("poly", V)`` or ``("cyl", r, h)``; then each pair's max_j R_jb (see
        :meth:`_segment_direction_bounds`)."""
        if self._support is None:
            g = self.geometry
            shapes = {sh.name: sh for sh in g.tool.shapes}
            poly, cyl = [], []
            for bi, b in enumerate(g.bodies):
                sh = shapes.get(b.name) if b.is_tool else None
                if sh is not None and sh.kind == "cylinder":
                    cyl.append((bi, float(sh.dims[0]), float(sh.dims[1]) / 2))
                else:
                    poly.append((bi, np.ascontiguousarray(np.asarray(b.points, float).T)))
            kind = {bi: ("poly", V) for bi, V in poly}
            kind.update({bi: ("cyl", r, h) for bi, r, h in cyl})
            self._support = (poly, cyl, kind, self._pair_radii.max(axis=1))
        return self._support

    def _box_support(self, box: np.ndarray, N: np.ndarray) -> np.ndarray:
        """max over box[e] of N[e] . y [m] (E,): the box's projection on each direction."""
        RB = self._box_R[box]  # (E, 3, 3): columns the box's axes
        return (np.einsum("ej,ej->e", self._box_c[box], N)
                + (np.abs(np.einsum("eji,ej->ei", RB, N)) * self._box_h[box]).sum(1))

    def _direction_gaps(self, T: np.ndarray, body: np.ndarray, box: np.ndarray, N: np.ndarray, hi=None) -> np.ndarray:
        """Lower bounds (E,) [m] on the distance of body[e] posed at T[e] (E, 4, 4) from box[e], by the
        separating direction N[e] (E, 3, unit or shorter): the gap between the body's and the box's
        projections on it, min_x n.x - max_y n.y (at most the distance for any |n| <= 1). ``hi``: the
        boxes' side, :meth:`_box_support` (made here when not given)."""
        R, t = T[:, :3, :3], T[:, :3, 3]
        m = np.einsum("eji,ej->ei", R, N)  # n in each body's frame
        lo = np.einsum("ej,ej->e", t, N)
        kind = self._support_setup()[2]
        # each body's entries, in increasing order (a stable sort by body, cut where the body changes)
        order = np.argsort(body, kind="stable")
        sb = body[order]
        cut = (np.flatnonzero(sb[1:] != sb[:-1]) + 1).tolist()
        for i0, i1 in zip([0] + cut, cut + [len(sb)]):
            if i0 == i1:
                continue
            sel = order[i0:i1]
            sup = kind[int(sb[i0])]
            if sup[0] == "poly":
                lo[sel] += (m[sel] @ sup[1]).min(axis=1)
            else:
                r, h = sup[1], sup[2]
                na = m[sel, 2]  # n along the axis
                lo[sel] -= h * np.abs(na) + r * np.sqrt(np.maximum((m[sel] * m[sel]).sum(axis=1) - na * na, 0.0))
        if hi is None:
            hi = self._box_support(box, N)
        return lo - hi - 1e-12

    def _segment_direction_bounds(self, Tall, Nall, a, b, p, dq) -> np.ndarray:
        """Second-order lower bounds (E,) [m] on body-box pairs p[e] over the segments a[e]-b[e] (configs
        into Tall (K, nb, 4, 4), joint steps dq (E, 6)), by the witness directions Nall[a], Nall[b]
        (K, P, 3; NaN: none) that python-fcl gave at the ends. For a fixed unit n, each body point's
        projection n.x(s) along the segment has second derivative at most M = (sum_j |dq_j|)^2
        max_j R_jb (as for the table, see _check_path), so the body's lowest projection, and with it
        the gap of :meth:`_direction_gaps`, keeps min(gap_a, gap_b) - M/8 over the whole segment;
        the better of the two ends' directions is taken (-inf where neither end has one)."""
        E = len(p)
        m8 = dq.sum(axis=1) ** 2 * self._support_setup()[3][p] / 8
        out = np.full(E, -np.inf)
        N = np.concatenate([Nall[a, p], Nall[b, p]])  # (2E, 3): each entry's direction at a, then at b
        nrm = np.sqrt((N * N).sum(axis=1))
        sel = np.flatnonzero(nrm > 0)  # NaN compares false: entries without a direction drop out
        if not len(sel):
            return out
        N = N[sel] / (nrm[sel] * (1 + 1e-12))[:, None]  # |n| <= 1 after rounding
        e = sel % E
        pe = self.pairs[p[e]]
        body, box = pe[:, 1], pe[:, 2]
        # every direction at both ends of its segment: rows (direction, end a), then (direction, end b)
        # (one batch of poses; the boxes' side once for both ends: the same directions and boxes, value
        # by value the same operations)
        body2 = np.concatenate([body, body])
        T = Tall[np.concatenate([a[e], b[e]]), body2]
        hi = self._box_support(box, N)
        g = self._direction_gaps(T, body2, np.concatenate([box, box]), np.concatenate([N, N]), np.concatenate([hi, hi]))
        g = np.minimum(g[:len(sel)], g[len(sel):]) - m8[e]
        # the larger of an entry's (at most two) values: sel is increasing, so each of its two halves
        # (directions at a, at b) names an entry once
        h = int(np.searchsorted(sel, E))
        out[e[:h]] = g[:h]
        out[e[h:]] = np.maximum(out[e[h:]], g[h:])
        return out

    def _check_path(self, Q, margin, max_depth, tighten, seg_of, is_wp, second_order=False) -> PathCheck:
        """Certify the polyline Q; seg_of maps its segments, is_wp its points, to the caller's path.

        Bisection is level-synchronous: all (sub)segments that need a midpoint at one level get it
        in one batched bound computation.
        """
        P = len(self.pairs)
        nexact = 0
        report = 0.01  # [m]
        cfg = [np.asarray(Q, float)]  # configurations, grown level by level
        F0 = self.frames(Q)
        LB = [self.lower_bounds(Q, F0)]  # bounds, replaced by exact distances where computed
        EX = [np.broadcast_to(self.exact_pairs, (len(Q), P)).copy()]  # which entries are exact
        BP = [_BodyPoses(F0, self._joint_of, self._placements)]  # body poses, made where exact distances need them
        N0 = np.full((len(Q), P, 3), np.nan) if second_order else None  # python-fcl's witness directions
        dir_cols = np.zeros(P, bool)
        tab_cols = self._tab_cols  # the table's pairs, as a slice where they are consecutive (views, not copies)
        if len(tab_cols) and np.all(np.diff(tab_cols) == 1):
            tab_cols = slice(int(tab_cols[0]), int(tab_cols[-1]) + 1)
        if second_order:
            dir_cols[self._sph_cols] = True  # body-box pairs bounded by spheres (the table's are exact)
        min_sample = np.inf

        def label_point(i):
            if i < len(Q):
                return (f"waypoint {is_wp[i]}", int(is_wp[i])) if is_wp[i] >= 0 else \
                    (f"segment {seg_of[i - 1]} (between waypoints)", int(seg_of[i - 1]))
            return None

        def make_exact(Qa, La, Ea, Ta, rows, cols, Na=None):
            """Exact distances for entries (rows[k], cols[k]) not yet exact, in place (with their witness
            directions in Na where given)."""
            nonlocal nexact
            todo = ~Ea[rows, cols]
            key = np.unique(rows[todo] * P + cols[todo])  # sorted by row, each entry once
            if len(key):
                rows, cols = np.divmod(key, P)
                wit = None if Na is None else np.full((len(rows), 3), np.nan)
                La[rows, cols] = self._exact_entries(Ta, rows, cols, wit)
                Ea[rows, cols] = True
                if Na is not None:
                    Na[rows, cols] = wit
                nexact += len(key)

        # 1. every sample keeps the margin
        Q0, L0, E0, T0 = cfg[0], LB[0], EX[0], BP[0]
        r, c = np.nonzero(L0 < margin)
        if len(r):
            make_exact(Q0, L0, E0, T0, r, c, N0)
            min_sample = float(L0[r, c].min())
            if min_sample < margin:
                k = int(np.argmin(np.where(L0 < margin, L0, np.inf)))
                i, j = divmod(k, P)
                text, idx = label_point(i)
                return PathCheck(False, float(L0[i, j]), float(L0[i, j]), (idx, self.pair_names[j]),
                                 f"{text}: clearance {L0[i, j] * 1e3:.1f} mm < margin {margin * 1e3:.1f} mm "
                                 f"({self.pair_names[j][0]} - {self.pair_names[j][1]})", len(Q), nexact)
        # 2. segments: intervals (ia, ib) into the level arrays, with their active pairs
        Qall, Lall, Eall, Tall, Nall = Q0, L0, E0, T0, N0
        ia = np.arange(len(Q) - 1)
        ib = ia + 1
        seg = ia.copy()
        active = np.ones((len(ia), P), bool)
        worst, worst_where = np.inf, (0, ("", ""))
        depth = 0
        defer = second_order and tighten == 0
        deferred, near = [], []
        while len(ia):
            dq = np.abs(np.take(Qall, ib, axis=0) - np.take(Qall, ia, axis=0))
            delta = dq @ self._pair_radii.T  # (K, P)

            def judge(sel=None):
                """bound, good, soft of the intervals ``sel`` (index array; None: all), row by row."""
                # (np.take: the rows indexing gives, in fewer steps)
                ja, jb, dl, dqs, act = (ia, ib, delta, dq, active) if sel is None else \
                    (ia[sel], ib[sel], np.take(delta, sel, axis=0), np.take(dq, sel, axis=0),
                     np.take(active, sel, axis=0))
                la, lb = np.take(Lall, ja, axis=0), np.take(Lall, jb, axis=0)
                bound = (la + lb - dl) / 2
                if len(self._tab_cols):
                    # Table pairs (exact ends): every point's height along the segment is within
                    # M/8 of its linear interpolation, M = (sum_j |dq_j|)^2 max_j R_jb bounding
                    # |d^2 p / ds^2| on a revolute chain, so the lowest point keeps
                    # min(d_a, d_b) - M/8: second order in the step instead of first.
                    c = tab_cols
                    m2 = dqs.sum(axis=1)[:, None] ** 2 * self._tab_rmax[None, :] / 8
                    bound[:, c] = np.maximum(bound[:, c], np.minimum(la[:, c], lb[:, c]) - m2)
                need = margin + tighten * np.maximum(np.minimum(la, lb) - margin, 0)  # np.clip(., 0, None)'s call
                # a bound within `report` of the margin is accepted on exact end values only, so that
                # the reported clearance is not the sphere covers' slack
                exact_ends = np.take(Eall, ja, axis=0) & np.take(Eall, jb, axis=0)
                good = (bound >= need) & ((bound >= margin + report) | exact_ends)
                if second_order:  # body-box pairs with exact ends: the witness directions' bound
                    k, p = np.nonzero(act & ~good & exact_ends & dir_cols)
                    if len(k):
                        b2 = self._segment_direction_bounds(Tall, Nall, ja[k], jb[k], p, dqs[k])
                        bound[k, p] = np.maximum(bound[k, p], b2)
                        good[k, p] = bound[k, p] >= need[k, p]
                soft = None
                if defer:  # certified by the bounds, within `report` of the margin: decided after the loop
                    soft = act & ~good & (bound >= margin)
                    good = good | soft
                return bound, good, soft

            bound, good, soft = judge()
            fail = active & ~good
            if fail.any():  # tighten with exact distances at both ends
                k, p = np.nonzero(fail)
                # both ends in one batch (the same entries as end a's, then end b's not yet exact)
                make_exact(Qall, Lall, Eall, Tall, np.concatenate([ia[k], ib[k]]), np.concatenate([p, p]), Nall)
                # judged again: the intervals with an end among those configurations (the others'
                # values and flags did not change; judge is row by row)
                changed = np.zeros(len(Qall), bool)
                changed[ia[k]] = True
                changed[ib[k]] = True
                rows = np.flatnonzero(changed[ia] | changed[ib])
                b_r, g_r, s_r = judge(rows)
                bound[rows], good[rows] = b_r, g_r
                if soft is not None:
                    soft[rows] = s_r
                if depth >= max_depth:
                    good = bound >= margin  # certified at the margin, if not to the tighter level
                    bad = active & ~good
                    if bad.any():
                        k = int(np.argmin(np.where(bad, bound, np.inf)) // P)
                        p = int(np.argmin(np.where(bad[k], bound[k], np.inf)))
                        return PathCheck(False, float(bound[k, p]), min_sample, (int(seg_of[seg[k]]), self.pair_names[p]),
                                         f"segment {seg_of[seg[k]]}: clearance not certified after {max_depth} "
                                         f"bisections ({self.pair_names[p][0]} - {self.pair_names[p][1]})",
                                         len(Qall), nexact)
            ok_now = active & good
            if soft is not None and soft.any():
                k, p = np.nonzero(soft)
                deferred.append((ia[k], ib[k], seg[k], p, bound[k, p]))
                ok_now = ok_now & ~soft
            if second_order:  # exact ends near the margin: reported with the directions' bound (below)
                close = (ok_now & dir_cols & np.take(Eall, ia, axis=0) & np.take(Eall, ib, axis=0)
                         & (bound < margin + report))
                if close.any():
                    k, p = np.nonzero(close)
                    near.append((ia[k], ib[k], seg[k], p, bound[k, p]))
                    ok_now = ok_now & ~close
            if ok_now.any():
                m = np.where(ok_now, bound, np.inf)
                k = int(np.argmin(m) // P)
                p = int(np.argmin(m[k]))
                if m[k, p] < worst:
                    worst, worst_where = float(m[k, p]), (int(seg_of[seg[k]]), self.pair_names[p])
            fail = active & ~good
            rows = np.nonzero(fail.any(axis=1))[0]
            if not len(rows):
                break
            # 3. midpoints of the intervals that still fail, all at once
            qm = (Qall[ia[rows]] + Qall[ib[rows]]) / 2
            Fm = self.frames(qm)
            Lm = self.lower_bounds(qm, Fm)
            Em = np.broadcast_to(self.exact_pairs, Lm.shape).copy()
            Tm = _BodyPoses(Fm, self._joint_of, self._placements)
            Nm = np.full((len(qm), P, 3), np.nan) if second_order else None
            r, c = np.nonzero(fail[rows] & (Lm < margin))
            if len(r):
                make_exact(qm, Lm, Em, Tm, r, c, Nm)
                vals = Lm[r, c]
                min_sample = min(min_sample, float(vals.min()))
                if vals.min() < margin:
                    t = int(np.argmin(vals))
                    p = int(c[t])
                    sg = int(seg_of[seg[rows[r[t]]]])
                    return PathCheck(False, float(vals[t]), float(vals[t]), (sg, self.pair_names[p]),
                                     f"segment {sg}: clearance {vals[t] * 1e3:.1f} mm < margin {margin * 1e3:.1f} mm "
                                     f"between samples ({self.pair_names[p][0]} - {self.pair_names[p][1]})",
                                     len(Qall) + len(qm), nexact)
            base = len(Qall)
            Qall = np.concatenate([Qall, qm])
            Lall = np.concatenate([Lall, Lm])
            Eall = np.concatenate([Eall, Em])
            Tall = _BodyPoses(np.concatenate([Tall.F, Fm]), self._joint_of, self._placements)
            if second_order:
                Nall = np.concatenate([Nall, Nm])
            mid = base + np.arange(len(rows))
            ia, ib = np.concatenate([ia[rows], mid]), np.concatenate([mid, ib[rows]])
            seg = np.concatenate([seg[rows], seg[rows]])
            active = np.concatenate([fail[rows], fail[rows]])
            depth += 1
        if near:
            # certified body-box bounds near the margin: their value is what the check reports, so each
            # gets the witness directions' second-order bound where that is tighter (one batch)
            a, b, sg, p, bd = (np.concatenate(x) for x in zip(*near))
            bd = np.maximum(bd, self._segment_direction_bounds(Tall, Nall, a, b, p, np.abs(Qall[b] - Qall[a])))
            i = int(np.argmin(bd))
            if bd[i] < worst:
                worst, worst_where = float(bd[i]), (int(seg_of[sg[i]]), self.pair_names[p[i]])
        if deferred:
            # a deferred bound at or above the worst certified one cannot be the reported minimum; the
            # others get exact ends (and the witness directions' bound), as every other bound near the margin
            a, b, sg, p, bd = (np.concatenate(x) for x in zip(*deferred))
            low = np.flatnonzero(bd < worst)
            if len(low):
                a, b, sg, p, bd = a[low], b[low], sg[low], p[low], bd[low]
                make_exact(Qall, Lall, Eall, Tall, np.concatenate([a, b]), np.concatenate([p, p]), Nall)
                dq = np.abs(Qall[b] - Qall[a])
                delta = (dq * self._pair_radii[p]).sum(axis=1)
                bd = np.maximum(bd, (Lall[a, p] + Lall[b, p] - delta) / 2)
                d_ = np.flatnonzero(dir_cols[p])
                if len(d_):
                    bd[d_] = np.maximum(bd[d_], self._segment_direction_bounds(Tall, Nall, a[d_], b[d_], p[d_], dq[d_]))
                i = int(np.argmin(bd))
                if bd[i] < worst:
                    worst, worst_where = float(bd[i]), (int(seg_of[sg[i]]), self.pair_names[p[i]])
        if Eall.any():
            min_sample = min(min_sample, float(Lall[Eall].min()))
        return PathCheck(True, worst, min_sample, worst_where, "", len(Qall), nexact)
