"""The clearance nudge of a TCP polyline in a plane: for tasks whose tool moves at a fixed height
and orientation (``avoid``: a carried cube), clearance is a planar problem.

Seen from above, the tool is its *footprint* F (a convex polygon around the TCP: the projection of
the tool's collision bodies at the law's orientation), and an obstacle that reaches into the
tool's height range is its shadow O (the convex projection of the box). Along a straight segment
from P_a to P_b the footprint sweeps the convex polygon ``conv((P_a + F) u (P_b + F))``, so:

    for a unit direction u:  u . P_j + min_F u . f - max_O u . o >= m   for j = a and b
    implies that the whole swept segment keeps a planar distance >= m from O.

:func:`nudge_polyline` keeps every (segment, obstacle) pair that is near (distance below
``margin + ACTIVE``) apart along its separating direction u (from the exact distance of the two
convex polygons at the current points: the best of their edge normals and vertex-pair
directions), which makes the problem a QP in the free points (CasADi's ``conic`` interface to DAQP):

    min  sum_j |P_j - P_j^0|^2 + w_smooth sum_j |second difference of (P - P^0)|^2
    s.t. the rows above for every near pair, and each free point within ``trust`` of P_j^0
         (an inscribed octagon: 4 two-sided directions at trust cos(pi/8)).

Each row holds for *every* point of its swept segment, so a solution keeps the margin exactly,
not only at samples; rounds re-choose the directions (the constraint along a fixed u is
conservative) until the exact distances hold. Corner blends of the path law leave the polyline by
at most their ``blend`` deviation: the caller adds it to the margin.

Units: metres. Points are (x, y) in the task frame ``base``.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import numpy as np

from safety import Box, InvalidInputError

__all__ = ["ACTIVE", "PlanarResult", "footprint", "nudge_polyline", "nudge_polyline_detour", "polygon_distance",
           "segment_clearances", "shadows"]

ACTIVE = 0.02  #: [m] pairs closer than margin + ACTIVE get a row
MAX_ROUNDS = 4
_OCT = np.array([[1.0, 0.0], [0.0, 1.0], [math.sqrt(0.5), math.sqrt(0.5)], [math.sqrt(0.5), -math.sqrt(0.5)]])


def _hull2d(P: np.ndarray) -> np.ndarray:
    """Convex hull (counter-clockwise vertices) of 2D points (Andrew's monotone chain)."""
    pts = sorted(set(map(tuple, np.round(np.asarray(P, float), 12).tolist())))  # Python floats: cheaper arithmetic
    if len(pts) <= 2:
        return np.array(pts, float)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1], float)


def footprint(tool, rotation: np.ndarray) -> tuple[np.ndarray, tuple[float, float]]:
    """The footprint (j, 2) [m] of ``tool`` (a :class:`safety.Tool`) at TCP rotation (3, 3), relative
    to the TCP, and the z range (lo, hi) [m] of its bodies relative to the TCP (cached per tool and
    rotation; the array is read-only)."""
    R = np.asarray(rotation, float)
    key = (id(tool), R.tobytes())
    hit = _FOOTPRINTS.get(key)
    if hit is not None and hit[0] is tool:  # the tool itself kept: an id is reused once it is gone
        return hit[1]
    tcp = np.asarray(tool.tcp, float)
    R0 = R @ tcp[:3, :3].T  # tool0's rotation
    p0 = -R0 @ tcp[:3, 3]  # tool0's origin relative to the TCP
    if not tool.shapes:  # no body: the TCP itself
        out = np.zeros((1, 2)), (0.0, 0.0)
    else:
        pts = np.concatenate([s.surface_points() for s in tool.shapes]) @ R0.T + p0
        out = _hull2d(pts[:, :2]), (float(pts[:, 2].min()), float(pts[:, 2].max()))
    out[0].setflags(write=False)
    if len(_FOOTPRINTS) >= 64:
        _FOOTPRINTS.clear()
    _FOOTPRINTS[key] = (tool, out)
    return out


_FOOTPRINTS: dict = {}


_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
_CORNERS.setflags(write=False)


def shadows(boxes, z_range: tuple[float, float]) -> list[tuple[str, np.ndarray]]:
    """(name, shadow (4..8, 2)) of the boxes whose height range meets ``z_range`` [m].

    Kept for the last box sets (:class:`safety.Box` values, keyed by their names and the bytes of
    their arrays, and the range): each call gets a new list of new arrays."""
    boxes = tuple(boxes)
    key = None
    if all(type(b) is Box for b in boxes):
        key = (tuple((b.name, b.center.tobytes(), b.size.tobytes(), b.rpy.tobytes()) for b in boxes),
               float(z_range[0]), float(z_range[1]))
        hit = _SHADOWS.get(key)
        if hit is not None:
            return [(name, O.copy()) for name, O in hit]
    out = []
    for b in boxes:
        C = (_CORNERS * (np.asarray(b.size, float) / 2)) @ b.rotation.T + np.asarray(b.center, float)
        if C[:, 2].max() < z_range[0] or C[:, 2].min() > z_range[1]:
            continue
        out.append((b.name, _hull2d(C[:, :2])))
    if key is not None:
        kept = tuple((name, O.copy()) for name, O in out)
        for _, O in kept:
            O.setflags(write=False)
        if len(_SHADOWS) >= 64:
            _SHADOWS.clear()
        _SHADOWS[key] = kept
    return out


_SHADOWS: dict = {}


def _normals(poly: np.ndarray) -> np.ndarray:
    if len(poly) < 2:
        return np.zeros((0, 2))
    e = np.roll(poly, -1, axis=0) - poly
    n = np.stack([e[:, 1], -e[:, 0]], 1)
    L = np.linalg.norm(n, axis=1)
    return n[L > 1e-15] / L[L > 1e-15, None]


def _hull_normals(P: np.ndarray) -> np.ndarray:
    """``_normals(_hull2d(P))``, cached by the points' bytes (the same footprint and shadows come again
    in every round and for every segment); read-only."""
    P = np.ascontiguousarray(P, float)
    key = (P.shape, P.tobytes())
    n = _NORMALS.get(key)
    if n is None:
        n = _normals(_hull2d(P))
        n.setflags(write=False)
        if len(_NORMALS) >= 256:
            _NORMALS.clear()
        _NORMALS[key] = n
    return n


_NORMALS: dict = {}


def polygon_distance(A: np.ndarray, B: np.ndarray, normals: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """Signed distance of convex point sets A (i, 2) and B (j, 2) (their hulls) and the direction u
    (2,) from B towards A that attains it: exact when apart, minus the penetration depth when they
    overlap (the best of the hulls' edge normals and the vertex-pair directions).

    normals: (n, 2) unit directions that include every edge normal of both hulls (computed from
    the hulls when None). Extra directions never change the result: the signed distance of convex
    sets is the largest gap over all directions, and every direction's gap is at most it."""
    d = (A[:, None, :] - B[None, :, :]).reshape(-1, 2)
    L = np.linalg.norm(d, axis=1)
    if normals is None:
        normals = np.concatenate([_normals(_hull2d(A)), _normals(_hull2d(B))])
    U = np.concatenate([normals, d[L > 1e-12] / L[L > 1e-12, None]])
    U = np.concatenate([U, -U])
    gap = (A @ U.T).min(0) - (B @ U.T).max(0)
    k = int(np.argmax(gap))
    return float(gap[k]), U[k]


def _pair_prep(F: np.ndarray, Os: list, key: tuple) -> tuple:
    """What :func:`_pair_table` needs of the footprint F (contiguous) and the shadows Os alone:
    (nF, nO, fill, Ob, nOb), kept for the last ones by their bytes (``key``, :func:`_prep_key`;
    read-only; a plan asks twice, each nudge round once more)."""
    hit = _PREPS.get(key)
    if hit is not None:
        return hit
    # edge normals, once: the swept footprint's hull (F's hull plus the segment) has F's edges and two
    # edges along the segment; an obstacle's are its hull's
    K = len(Os)
    nF = _hull_normals(F)
    nO = [_hull_normals(O) for O in Os]
    fill = nF[0] if len(nF) else np.array([1.0, 0.0])  # pads the directions: an extra one never changes the largest gap
    mo, mn = max(len(O) for O in Os), max(len(n) for n in nO)
    Ob = np.array([np.concatenate([O, np.repeat(O[-1:], mo - len(O), 0)]) for O in Os])  # (K, mo, 2)
    nOb = np.array([np.concatenate([n, np.repeat(n[-1:], mn - len(n), 0)]) if len(n) else
                    np.repeat(fill[None], mn, 0) for n in nO]).reshape(K, mn, 2)  # (K, mn, 2)
    for a in (fill, Ob, nOb):
        a.setflags(write=False)
    if len(_PREPS) >= 64:
        _PREPS.clear()
    _PREPS[key] = hit = (nF, nO, fill, Ob, nOb)
    return hit


_PREPS: dict = {}


def _prep_key(F: np.ndarray, Os: list) -> tuple:
    return F.shape, F.tobytes(), tuple((O.shape, O.tobytes()) for O in Os)


#: the last table: ((P's shape and bytes, _prep_key), fixed, D, U), read-only. A plan asks for the same
#: polyline's table twice (the nudge finds it clear, the path law's corner blends measure it again)
_LAST_TABLE: list = [None]


@functools.lru_cache(maxsize=64)
def _grid(S: int, K: int) -> tuple[np.ndarray, np.ndarray]:
    """Index grids (S, 1) and (1, K) of the (segment, obstacle) table (read-only)."""
    i_s, i_k = np.arange(S)[:, None], np.arange(K)[None, :]
    i_s.setflags(write=False)
    i_k.setflags(write=False)
    return i_s, i_k


def _pair_table(P: np.ndarray, F: np.ndarray, obstacles, fixed=(),
                distances_only: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Distances (segments, obstacles) and directions (segments, obstacles, 2).

    ``distances_only``: the caller reads D alone (which ``fixed`` does not change), so the last
    table of the same polyline, footprint and obstacles serves whatever its ``fixed`` was.

    A segment that overlaps an obstacle is pushed sideways: its direction is the segment's normal
    on the side away from the obstacle's centre (the least penetration may point along the segment,
    which no move of its ends can mend without the neighbours running into the obstacle).

    Every (segment, obstacle) pair at once: :func:`polygon_distance`'s directions for each pair (the
    swept footprint's edge normals, F's and the segment's; the obstacle's; the vertex-pair directions,
    then all of them negated) in its order, the obstacles padded to one vertex count by repeating
    their last vertex and normal (a repeat comes after what it repeats: the gap and the first
    direction that attains it are polygon_distance's)."""
    P = np.asarray(P, float)
    S, K = len(P) - 1, len(obstacles)
    D = np.empty((S, K))
    U = np.empty((S, K, 2))
    if S <= 0 or not K:
        return D, U
    Os = [np.asarray(O, float) for _, O in obstacles]
    Fc = np.ascontiguousarray(F, float)
    pkey = _prep_key(Fc, Os)
    key = (P.shape, P.tobytes(), pkey)
    try:
        fixed_key = frozenset(fixed)
    except TypeError:
        fixed_key = None
    last = _LAST_TABLE[0]
    if last is not None and fixed_key is not None and last[0] == key and (last[1] == fixed_key or distances_only):
        return last[2].copy(), last[3].copy()
    nF, nO, fill, Ob, nOb = _pair_prep(Fc, Os, pkey)
    d = P[1:] - P[:-1]
    L = np.sqrt(np.add.reduce(d * d, axis=1))  # np.linalg.norm(d, axis=1), its own formula
    has_nd = L > 1e-15
    nd = np.empty((S, 2))  # np.stack([-d[:, 1], d[:, 0]], 1)
    np.negative(d[:, 1], out=nd[:, 0])
    nd[:, 1] = d[:, 0]
    nd = np.where(has_nd[:, None], nd / np.where(has_nd, L, 1.0)[:, None],
                  fill)  # no segment normal: a repeat of F's first (changes nothing)
    swept = np.empty((S, 2 * len(F), 2))  # np.concatenate([P[:-1, None] + F[None], P[1:, None] + F[None]], axis=1)
    np.add(P[:-1, None, :], F[None], out=swept[:, :len(F)])
    np.add(P[1:, None, :], F[None], out=swept[:, len(F):])
    diff = (swept[:, None, :, None, :] - Ob[None, :, None, :, :]).reshape(S, K, -1, 2)  # (S, K, 2f mo, 2)
    Ld = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)
    ok = Ld > 1e-12
    # the directions (S, K, M, 2): F's normals, the segment's, the obstacle's, the vertex pairs'; then
    # all of them negated (the concatenations written in place: the same C-ordered array)
    nf, nm, nv = len(nF), nOb.shape[1], diff.shape[2]
    M = nf + 1 + nm + nv
    Uall = np.empty((S, K, 2 * M, 2))
    Uall[:, :, :nf] = nF
    Uall[:, :, nf] = nd[:, None, :]
    Uall[:, :, nf + 1:nf + 1 + nm] = nOb[None]
    Uall[:, :, nf + 1 + nm:M] = np.where(ok[..., None], diff / np.where(ok, Ld, 1.0)[..., None], fill)
    np.negative(Uall[:, :, :M], out=Uall[:, :, M:])
    Ut = np.swapaxes(Uall, -1, -2)  # (S, K, 2, M)
    gA = (swept[:, None] @ Ut).min(axis=2)
    gB = (Ob[None] @ Ut).max(axis=2)
    gap = gA - gB
    best = np.argmax(gap, axis=2)
    i_s, i_k = _grid(S, K)
    D[:] = gap[i_s, i_k, best]  # np.take_along_axis at the first largest gap
    U[:] = Uall[i_s, i_k, best]
    for i, k in zip(*np.nonzero((D < 0) & (L[:, None] > 1e-6))):
        O = Os[k]
        ends = [j for j in (i, i + 1) if j in fixed]
        if ends:  # a fixed end: the direction that separates its footprint best
            dj, uj = polygon_distance(P[ends[0]] + F, O, np.concatenate([nF, nO[k]]))
            if dj > 0:
                U[i, k] = uj
                continue
        n = np.array([-d[i, 1], d[i, 0]]) / L[i]
        side = ((P[i] + P[i + 1]) / 2 - O.mean(0)) @ n
        U[i, k] = n if side >= 0 else -n
    if fixed_key is not None:
        kept = (D.copy(), U.copy())
        for a in kept:
            a.setflags(write=False)
        _LAST_TABLE[0] = (key, fixed_key, *kept)
    return D, U


def _pair_table_loop(P: np.ndarray, F: np.ndarray, obstacles, fixed=()) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_pair_table` pair by pair (:func:`polygon_distance`): the reference the tests hold it to."""
    S = len(P) - 1
    D = np.empty((S, len(obstacles)))
    U = np.empty((S, len(obstacles), 2))
    nF = _normals(_hull2d(F))
    nO = [_normals(_hull2d(O)) for _, O in obstacles]
    for i in range(S):
        swept = np.concatenate([P[i] + F, P[i + 1] + F])
        d = P[i + 1] - P[i]
        L = float(np.linalg.norm(d))
        nd = np.array([[-d[1], d[0]]]) / L if L > 1e-15 else np.zeros((0, 2))
        for k, (_, O) in enumerate(obstacles):
            D[i, k], U[i, k] = polygon_distance(swept, O, np.concatenate([nF, nd, nO[k]]))
            if D[i, k] < 0 and L > 1e-6:
                ends = [j for j in (i, i + 1) if j in fixed]
                if ends:
                    dj, uj = polygon_distance(P[ends[0]] + F, O, np.concatenate([nF, nO[k]]))
                    if dj > 0:
                        U[i, k] = uj
                        continue
                n = np.array([-d[1], d[0]]) / L
                side = ((P[i] + P[i + 1]) / 2 - O.mean(0)) @ n
                U[i, k] = n if side >= 0 else -n
    return D, U


def segment_clearances(P, F, obstacles) -> np.ndarray:
    """Planar distance (k - 1,) [m] of the footprint F swept along each segment of the polyline P
    (k, 2) to the nearest obstacle shadow (inf without obstacles)."""
    P = np.asarray(P, float)
    if not obstacles:
        return np.full(len(P) - 1, np.inf)
    return _pair_table(P, np.asarray(F, float), obstacles, distances_only=True)[0].min(1)


@functools.lru_cache(maxsize=8)
def _qp(nv: int, nrow: int):
    import casadi as ca

    return ca.conic("planar", "daqp", {"h": ca.Sparsity.dense(nv, nv), "a": ca.Sparsity.dense(nrow, nv)},
                    {"error_on_fail": False})


@dataclass(frozen=True)
class PlanarResult:
    """Outcome of :func:`nudge_polyline`.

    status: "already_clear", "solved" or "failed"; points: (k, 2) [m] (on failure the last
    iterate); moved: largest point move [m]; clearance_before, clearance_after: smallest planar
    distance [m] of a swept segment to an obstacle; pair: (segment, obstacle name) of the latter;
    rounds: QP solves; wall_time [s]; reason: why not, in words.
    """

    status: str
    points: np.ndarray
    moved: float
    clearance_before: float
    clearance_after: float
    pair: tuple
    rounds: int
    wall_time: float
    reason: str = ""


def nudge_polyline(P, F, obstacles, margin: float, trust: float, fixed=(0, -1), w_smooth: float = 1.0) -> PlanarResult:
    """Move the free points of the polyline P (k, 2) [m] as little as possible so that the footprint
    F (j, 2) swept along it keeps ``margin`` [m] from every obstacle shadow ((name, (i, 2)) pairs),
    each free point within ``trust`` [m] of where it was; ``fixed``: indices that stay.

    Raises:
        InvalidInputError: malformed points, footprint, margin or trust.
    """
    t0 = time.perf_counter()
    P0 = np.array(P, float)
    if P0.ndim != 2 or P0.shape[1] != 2 or len(P0) < 2 or not np.all(np.isfinite(P0)):
        raise InvalidInputError("points", "finite (k >= 2, 2) TCP positions", getattr(P0, "shape", P0))
    F = np.asarray(F, float)
    if F.ndim != 2 or F.shape[1] != 2 or not len(F):
        raise InvalidInputError("footprint", "a (j, 2) polygon", getattr(F, "shape", F))
    for name, v in (("margin", margin), ("trust", trust)):
        if not (np.isfinite(v) and v >= 0):
            raise InvalidInputError(name, "a distance >= 0 [m]", v)
    k = len(P0)
    fixed_idx = {int(i) % k for i in fixed}
    free = [i for i in range(k) if i not in fixed_idx]

    def summary(D):
        if not D.size:
            return np.inf, ()
        i, j = np.unravel_index(int(np.argmin(D)), D.shape)
        return float(D[i, j]), (int(i), obstacles[j][0])

    if not obstacles:
        return PlanarResult("already_clear", P0, 0.0, np.inf, np.inf, (), 0, time.perf_counter() - t0)
    D, U = _pair_table(P0, F, obstacles, fixed_idx)
    before, pair0 = summary(D)
    if D.min() >= margin or not free:
        st = "already_clear" if D.min() >= margin else "failed"
        return PlanarResult(st, P0, 0.0, before, before, pair0, 0, time.perf_counter() - t0,
                            "" if st == "already_clear" else "no free point to move")
    nv = 2 * len(free)
    col = {i: 2 * n for n, i in enumerate(free)}
    # objective: |x - x0|^2 + w_smooth |second differences|^2 (fixed points contribute no change)
    Dm = np.zeros((max(k - 2, 0), k))
    for r in range(k - 2):
        Dm[r, r:r + 3] = (1.0, -2.0, 1.0)
    Dm = Dm[:, free]
    H1 = np.eye(len(free)) + w_smooth * Dm.T @ Dm
    H = 2 * np.kron(H1, np.eye(2))
    S = k - 1
    n_pair_rows = 2 * S * len(obstacles)
    nrow = n_pair_rows + 4 * len(free)
    solver = _qp(nv, nrow)
    hF = lambda u: (F @ u).min()  # noqa: E731
    P = P0.copy()
    rounds = 0
    for rounds in range(1, MAX_ROUNDS + 1):
        A = np.zeros((nrow, nv))
        lba = np.full(nrow, -np.inf)
        uba = np.full(nrow, np.inf)
        r = 0
        for i in range(S):
            for kk, (_, O) in enumerate(obstacles):
                if D[i, kk] >= margin + ACTIVE:
                    continue
                u = U[i, kk]
                rhs = margin + 1e-6 + (O @ u).max() - hF(u)
                for j in (i, i + 1):
                    if j in col:
                        A[r, col[j]:col[j] + 2] = u
                        lba[r] = rhs - u @ P0[j]  # in the variables dx = P_j - P0_j
                    elif u @ P0[j] < rhs - 1e-12:  # a fixed point that breaks the row: nothing can mend it
                        lba[r] = np.inf
                    r += 1
        r = n_pair_rows
        for n, i in enumerate(free):
            for c in _OCT:
                A[r, col[i]:col[i] + 2] = c
                lba[r], uba[r] = -trust * math.cos(math.pi / 8), trust * math.cos(math.pi / 8)
                r += 1
        if np.any(np.isinf(lba) & (lba > 0)):
            seg = int(np.argmin(D.min(1)))
            return PlanarResult("failed", P, float(np.linalg.norm(P - P0, axis=1).max()), before, float(D.min()),
                                summary(D)[1], rounds, time.perf_counter() - t0,
                                f"segment {seg} is blocked at a point that may not move")
        x0 = (P[free] - P0[free]).reshape(-1)
        sol = solver(h=H, g=np.zeros(nv), a=A, lba=lba, uba=uba, x0=x0)
        ok = solver.stats().get("success", False)
        x = np.asarray(sol["x"]).ravel()
        if not ok or not np.all(np.isfinite(x)):
            return PlanarResult("failed", P, float(np.linalg.norm(P - P0, axis=1).max()), before, float(D.min()),
                                summary(D)[1], rounds, time.perf_counter() - t0,
                                f"no clear polyline within the trust region of {trust * 1e3:.0f} mm "
                                f"(QP: {solver.stats().get('return_status', '?')}; nearest pair at "
                                f"{D.min() * 1e3:.1f} mm, margin {margin * 1e3:.1f} mm)")
        P = P0.copy()
        P[free] += x.reshape(-1, 2)
        D, U = _pair_table(P, F, obstacles, fixed_idx)
        if D.min() >= margin:
            after, pair = summary(D)
            return PlanarResult("solved", P, float(np.linalg.norm(P - P0, axis=1).max()), before, after, pair,
                                rounds, time.perf_counter() - t0)
    after, pair = summary(D)
    return PlanarResult("failed", P, float(np.linalg.norm(P - P0, axis=1).max()), before, after, pair, rounds,
                        time.perf_counter() - t0,
                        f"clearance {after * 1e3:.2f} mm < margin {margin * 1e3:.1f} mm after {rounds} QP rounds")


def _blocked_span(a: np.ndarray, b: np.ndarray, F: np.ndarray, O: np.ndarray, reach: float) -> tuple[float, float] | None:
    """The interval (l0, l1) of the segment a -> b (fractions) where the footprint comes within
    ``reach`` [m] of the shadow O, or None where it never does (200 samples)."""
    lam = np.linspace(0.0, 1.0, 201)
    normals = np.concatenate([_normals(_hull2d(F)), _normals(_hull2d(O))])
    d = np.array([polygon_distance(a + l * (b - a) + F, O, normals)[0] for l in lam])
    near = np.nonzero(d < reach)[0]
    if not len(near):
        return None
    return float(lam[near[0]]), float(lam[near[-1]])


def nudge_polyline_detour(P, F, obstacles, margin: float, trust: float, w_smooth: float = 1.0,
                          max_insert: int = 6) -> tuple[PlanarResult, np.ndarray]:
    """:func:`nudge_polyline`, and where that finds no clear polyline, the same with points inserted
    into the blocked segments: where a segment's footprint comes within ``margin + 10 mm`` of an
    obstacle, a point 10 mm before that stretch and one 10 mm after it (within the segment), so
    that the stretch between them can bend around the obstacle while the waypoints stay within the
    trust region (the inserted points too, from where they were on their segment).

    Returns:
        (result, index): ``result.points`` (k', 2) the polyline with any inserted points, and
        ``index`` (k,) the positions of the given points in it.
    """
    P = np.asarray(P, float)
    res = nudge_polyline(P, F, obstacles, margin, trust, w_smooth=w_smooth)
    if res.status != "failed" or not obstacles:
        return res, np.arange(len(P))
    F = np.asarray(F, float)
    D, _ = _pair_table(P, F, obstacles)
    pts, index, inserted = [P[0]], [0], 0
    for i in range(len(P) - 1):
        a, b = P[i], P[i + 1]
        L = float(np.linalg.norm(b - a))
        spans = [_blocked_span(a, b, F, O, margin + 0.01) for k, (_, O) in enumerate(obstacles) if D[i, k] < margin]
        spans = [s for s in spans if s is not None]
        if spans and inserted < max_insert and L > 1e-3:
            pad = 0.01 / L
            l0, l1 = max(min(s[0] for s in spans) - pad, 0.0), min(max(s[1] for s in spans) + pad, 1.0)
            for lam in (l0, l1):
                if 0.02 < lam < 0.98 and inserted < max_insert:
                    pts.append(a + lam * (b - a))
                    inserted += 1
        pts.append(b)
        index.append(len(pts) - 1)
    if not inserted:
        return res, np.arange(len(P))
    res2 = nudge_polyline(np.array(pts), F, obstacles, margin, trust, w_smooth=w_smooth)
    if res2.status == "failed":
        return res, np.arange(len(P))
    return res2, np.array(index)
