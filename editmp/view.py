"""3D views in one offline HTML file: the UR5 running a plan, or demonstrations among a scene's boxes.

    >>> plan = editmp.plan(scene)
    >>> plan.to_html("plan.html")                                   # what editmp plan -o DIR writes
    >>> PlanView.from_json("out/trajectory.json").write_html("plan.html")   # from an exported plan
    >>> write_demos_html(demos.joints, demos.scenes, "demos.html", index=3)

The page is meshcat's static viewer (three.js), the page that ``meshcat.Visualizer.static_html()``
returns, built without a meshcat server: the scene is meshcat's own commands (``SetObject``,
``SetTransform``, ``SetProperty``, ``SetAnimation``), lowered and packed with msgpack here and
replayed by the viewer when the page loads. Everything is inside the file: the viewer's script, the
UR5's visual meshes (example-robot-data's COLLADA files, :func:`safety.robot.visual_meshes`), the
animation. Opening it makes no request.

A plan's page shows the arm (visual meshes) with its tool (the tool's collision bodies), the table
top, every box, the TCP's executed path (every sample) as a blue line, the waypoints' TCPs as orange
points, the target as a green point, and the closest approach: the sample of smallest exact
clearance (python-fcl, every checked pair), its two witness points in magenta inside a faint halo.
The header states the certificate's figures (clearance bound and pair, margin, the velocity,
acceleration and jerk ratios, the task's checks). Controls: play / pause (real time), a time
slider on which the closest approach is marked, a button that jumps to it. The URL fragment
``#t=1.23`` opens the page paused at t = 1.23 s, ``#closest`` at the closest approach.

The page reports its own state for tests: the element ``#editmp-status`` carries ``data-state``
("loading", then "ready"), ``data-errors`` (script errors and ``console.error`` calls counted),
``data-requests`` (resources the page loaded that are not ``data:`` or ``blob:`` URLs) and
``data-time`` (the animation's time shown).
"""

from __future__ import annotations

import base64
import functools
import html
import json
import math
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from safety import CollisionChecker, InvalidInputError, Scene, get_tool, tcp_positions
from safety.collision import TABLE
from safety.scene import atomic_write

__all__ = ["ClosestApproach", "PlanView", "closest_approach", "write_plan_html", "demos_html", "write_demos_html"]

#: format key of the exported trajectory files this module reads (postproc.export.to_json)
TRAJECTORY_FORMAT = "editmp.trajectory/1"

_TOOL_COLOR = 0x3A3A40
_PATH_COLOR = 0x1F5FFF
_WAYPOINT_COLOR = 0xFF8C00
_TARGET_COLOR = 0x14B814
_CLOSEST_COLOR = 0xFF00D0
_TABLE_COLOR = 0xD9D2C3
_BOX_COLORS = {"plate": 0xA0703C, "B": 0xE8B90C}
_BOX_COLOR = 0xD03838


@dataclass(frozen=True)
class ClosestApproach:
    """The sample of a motion where the robot comes closest to something.

    index: the sample; time: its time (the view's time axis); distance: the exact signed distance
    [m] (python-fcl) of the closest pair there, over every pair the checker checks (boxes, the
    table, self pairs); pair: (body, body); points: (2, 3) the two bodies' witness points in ``base``.
    """

    index: int
    time: float
    distance: float
    pair: tuple
    points: np.ndarray


def closest_approach(checker: CollisionChecker, q, t=None) -> ClosestApproach:
    """The sample of ``q`` (n, 6) with the smallest exact clearance, and its witness points.

    Exact over the samples, found by branch and bound: the checker's lower bounds of every pair at
    every sample (one batched computation), then exact distances (python-fcl; the table's pairs are
    exact already) of (sample, pair) in the order of their bound, until the next bound is no smaller
    than the best distance found: the value :meth:`~safety.CollisionChecker.min_clearance` gives at
    the closest sample. Between samples the certificate's bound holds (``Certificate.min_clearance``);
    this is where the samples come closest. ``t`` (n,): the samples' times (default: their indices).

    Raises:
        InvalidInputError: q not of shape (n, 6) with n >= 1, or not finite.
    """
    q = np.asarray(q, float)
    if q.ndim != 2 or q.shape[1] != 6 or len(q) < 1 or not np.all(np.isfinite(q)):
        raise InvalidInputError("q", "finite joint samples of shape (n, 6), n >= 1", f"shape {q.shape}")
    t = np.arange(len(q), dtype=float) if t is None else np.asarray(t, float)
    LB = checker.lower_bounds(q)  # (n, P): a lower bound of every pair at every sample
    P = LB.shape[1]
    best, bi, bp = np.inf, 0, 0
    for k in np.argsort(LB, axis=None, kind="stable"):
        i, p = divmod(int(k), P)
        if LB[i, p] >= best:
            break
        # the table's pairs are exact (apart; in contact, python-fcl's depth, as min_clearance)
        d = LB[i, p] if checker.exact_pairs[p] and LB[i, p] >= 0 else checker.distance(q[i], p)
        if d < best:
            best, bi, bp = float(d), i, p
    pair = checker.pair_names[bp]
    _, pts = checker.closest_points(q[bi], pair)
    return ClosestApproach(bi, float(t[bi]), float(best), pair, pts)


def _samples(name: str, t, q) -> tuple[np.ndarray, np.ndarray]:
    try:
        t, q = np.array(t, dtype=float), np.array(q, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError(name, "numbers: t (n,) [s] and q (n, 6) [rad]", "values that are not numbers") from None
    if t.ndim != 1 or q.shape != (len(t), 6) or len(t) < 1:
        raise InvalidInputError(name, "t of shape (n,) and q of shape (n, 6), n >= 1", f"t {t.shape}, q {q.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
        raise InvalidInputError(name, "finite t and q", "NaN or inf")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        raise InvalidInputError(f"{name}.t", "increasing sample times", "times that do not increase")
    return t, q


@dataclass(frozen=True, repr=False)
class PlanView:
    """What a plan's page draws: the scene, the samples, the waypoints, the certificate's figures.

    scene: the :class:`~safety.Scene`; t: (n,) sample times [s]; q: (n, 6) joint samples [rad] (the
    certified ones); controller: its name ("cb3", "e-series"); waypoints: (m, 6) joint waypoints
    whose TCPs are drawn as points, or None; certificate: :meth:`Certificate.figures` (a dict), or
    None. Build it with :meth:`from_plan` or :meth:`from_json`.
    """

    scene: Scene
    t: np.ndarray
    q: np.ndarray
    controller: str = ""
    waypoints: np.ndarray | None = None
    certificate: dict | None = None

    def __post_init__(self):
        if not isinstance(self.scene, Scene):
            raise InvalidInputError("scene", "a safety.Scene", type(self.scene).__name__)
        t, q = _samples("trajectory", self.t, self.q)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "q", q)
        if self.waypoints is not None:
            w = np.array(self.waypoints, dtype=float)
            if w.ndim != 2 or w.shape[1] != 6 or not np.all(np.isfinite(w)):
                raise InvalidInputError("waypoints", "finite joint waypoints of shape (m, 6)", f"shape {w.shape}")
            object.__setattr__(self, "waypoints", w)
        if self.certificate is not None and not isinstance(self.certificate, dict):
            raise InvalidInputError("certificate", "Certificate.figures() (a dict) or None",
                                    type(self.certificate).__name__)

    def __repr__(self) -> str:
        return (f"PlanView({self.scene.task}: {self.controller or 'controller not given'}, {len(self.t)} samples, "
                f"{self.t[-1] - self.t[0]:.2f} s)")

    @classmethod
    def from_plan(cls, plan) -> PlanView:
        """The view of a :class:`~editmp.Plan`: its certified samples, its final waypoints, its certificate."""
        tr = plan.trajectory
        return cls(plan.scene, tr.t, tr.q, tr.controller, plan.waypoints, plan.certificate.figures())

    @classmethod
    def from_json(cls, path) -> PlanView:
        """The view of a trajectory file written by ``editmp plan`` / :meth:`Plan.to_json`.

        It needs the scene in the header (every such file has it); waypoints (``header.waypoints``)
        are drawn where the file has them (files written before they were exported lack them).

        Raises:
            InvalidInputError: not such a file (missing, not JSON, another format, no scene).
        """
        path = Path(path)
        if not path.is_file():
            raise InvalidInputError("path", "an existing trajectory.json (editmp plan -o DIR)", str(path))
        try:
            doc = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise InvalidInputError(f"path {path.name}", "a trajectory JSON file written by editmp plan",
                                    f"not JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
        except UnicodeDecodeError:
            raise InvalidInputError(f"path {path.name}", "a trajectory JSON file written by editmp plan",
                                    "not text") from None
        if not isinstance(doc, dict) or doc.get("format") != TRAJECTORY_FORMAT:
            got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
            raise InvalidInputError("format", f"{TRAJECTORY_FORMAT!r} (a file written by editmp plan)", got)
        header = doc.get("header") or {}
        if not isinstance(header, dict) or "scene" not in header:
            raise InvalidInputError("header.scene", "the scene the trajectory was planned for", "nothing")
        scene = Scene.from_dict(header["scene"])
        for key in ("t", "q"):
            if key not in doc:
                raise InvalidInputError(key, "the samples (t and q)", "nothing")
        return cls(scene, doc["t"], doc["q"], str(doc.get("controller", "")), header.get("waypoints"),
                   header.get("certificate"))

    def html(self) -> str:
        """The page (see the module docstring)."""
        return _plan_page(self)

    def write_html(self, path) -> Path:
        """Write the page to ``path`` atomically; returns the path."""
        return _write(path, self.html())


def write_plan_html(plan, path) -> Path:
    """Write the page of a :class:`~editmp.Plan` (or a :class:`PlanView`) to ``path``; returns the path."""
    view = plan if isinstance(plan, PlanView) else PlanView.from_plan(plan)
    return view.write_html(path)


def _write(path, text: str) -> Path:
    data = text.encode("utf-8")
    return atomic_write(path, lambda tmp: Path(tmp).write_bytes(data), suffix=".html")


# ---------------------------------------------------------------------------------------------
# the page of a plan
# ---------------------------------------------------------------------------------------------


def _mm(x: float) -> str:
    return f"{x * 1e3:.2f} mm"


def _plan_header(v: PlanView, ca: ClosestApproach) -> tuple[str, list[str]]:
    sc, cert = v.scene, v.certificate or {}
    dur = float(v.t[-1] - v.t[0])
    title = f"{sc.task}: {v.controller + ', ' if v.controller else ''}{len(v.t)} samples, {dur:.3f} s"
    lines = []
    if cert:
        ok = bool(cert.get("ok"))
        verdict = '<b class="ok">certified</b>' if ok else '<b class="bad">certificate FAILED</b>'
        pair = cert.get("clearance_pair") or ["?", "?"]
        where = cert.get("clearance_where_s")
        at = f" at t = {where:.3f} s" if isinstance(where, (int, float)) else ""
        lines.append(f"{verdict}: clearance &ge; {_mm(cert.get('min_clearance_m', float('nan')))} "
                     f"(margin {_mm(cert.get('margin_m', float('nan')))}), {html.escape(pair[0])} &ndash; "
                     f"{html.escape(pair[1])}{at}")
        lines.append("of the limits: velocity {:.3f}, acceleration {:.3f}, jerk {:.3f}".format(
            *(float(cert.get(k, float("nan"))) for k in ("velocity_ratio", "acceleration_ratio", "jerk_ratio"))))
        task = cert.get("task") or {}
        if task:
            parts = []
            for name, c in task.items():
                scale, u = (1e3, "mm") if c.get("unit") == "m" else (1.0, "deg")
                mark = "" if c.get("ok", True) else ' <b class="bad">FAILED</b>'
                parts.append(f"{html.escape(name)} {c['value'] * scale:.3g} {u} (limit {c['limit'] * scale:.3g} {u})"
                             f"{mark}")
            lines.append("task: " + ", ".join(parts))
    else:
        lines.append("no certificate in this file")
    lines.append(f'<span class="ca">closest approach</span> (exact, at a sample): {_mm(ca.distance)}, '
                 f"{html.escape(ca.pair[0])} &ndash; {html.escape(ca.pair[1])} at t = {ca.time:.3f} s")
    if v.waypoints is None:
        lines.append("waypoints: not in this file")
    return title, lines


def _plan_page(v: PlanView) -> str:
    sc = v.scene
    checker = CollisionChecker(sc)
    t = v.t - v.t[0]
    ca = closest_approach(checker, v.q, t)
    tcp = get_tool(sc.tool).tcp
    P = tcp_positions(v.q, tcp)
    W = tcp_positions(v.waypoints, tcp) if v.waypoints is not None else None
    title, lines = _plan_header(v, ca)
    page = _Page()
    page.world(sc.obstacles, sc.target, sc.tool, np.concatenate([P, [sc.target]]))
    page.robot(checker, v.q, t)
    page.line("paths/tcp", P, _PATH_COLOR)
    if W is not None:
        page.points("paths/waypoints", W, _WAYPOINT_COLOR, 0.007)
    page.closest(ca)
    legend = [(_PATH_COLOR, "executed TCP path"), (_WAYPOINT_COLOR, "waypoints (TCP)"), (_TARGET_COLOR, "target"),
              (_CLOSEST_COLOR, "closest points")]
    return page.html(title, lines, legend, t, ca, unit="s", step=float(np.median(np.diff(t))) if len(t) > 1 else 0.01)


# ---------------------------------------------------------------------------------------------
# the page of demonstrations
# ---------------------------------------------------------------------------------------------


def demos_html(joints, scenes=None, index: int = 0, tool: str = "none", title: str = "",
               max_paths: int = 100) -> str:
    """A page of demonstrations: demonstration ``index`` in its scene (its boxes, target and tool),
    the arm moving along its joint waypoints (linear in joint space, 12 points per segment, as
    :func:`~editmp.tasks.dense_path`; the slider runs along the waypoints, it is not timed), its TCP
    path bold with its waypoints, and up to ``max_paths`` TCP paths of the others (each made for its
    own scene) as faint lines.

    Args:
        joints: (N, 8, 6) waypoints [rad]. scenes: N scenes, or None (joints-only files: no boxes,
            the TCP of ``tool``). index: which demonstration, in [0, N).

    Raises:
        InvalidInputError: joints not (N, m, 6), scenes not N, index out of range.
    """
    from .tasks import dense_path

    J = np.asarray(joints, float)
    if J.ndim != 3 or J.shape[2] != 6 or len(J) < 1 or J.shape[1] < 2 or not np.all(np.isfinite(J)):
        raise InvalidInputError("joints", "finite demonstrations of shape (N, m, 6), m >= 2", f"shape {J.shape}")
    n = len(J)
    if scenes is not None and len(scenes) != n:
        raise InvalidInputError("scenes", f"{n} scenes (one per demonstration)", f"{len(scenes)}")
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < n:
        raise InvalidInputError("index", f"a demonstration index in [0, {n})", index)
    index = int(index)
    sc = scenes[index] if scenes is not None else None
    tool_name = sc.tool if sc is not None else tool
    get_tool(tool_name)
    tcp = get_tool(tool_name).tcp
    per = 12
    Q = dense_path(J[index], per)
    s = np.arange(len(Q)) / per  # waypoint index along the path
    checker = CollisionChecker(sc) if sc is not None else CollisionChecker(tool=tool_name)
    ca = closest_approach(checker, Q, s)
    P = tcp_positions(Q, tcp)
    W = tcp_positions(J[index], tcp)
    others = [k for k in np.linspace(0, n - 1, min(n, max_paths + 1)).astype(int).tolist() if k != index][:max_paths]
    page = _Page()
    boxes = sc.obstacles if sc is not None else ()
    target = sc.target if sc is not None else None
    page.world(boxes, target, tool_name, np.concatenate([P] + ([[target]] if target is not None else [])))
    page.robot(checker, Q, s)
    if others:
        tools = [scenes[k].tool if scenes is not None else tool for k in others]
        segs = []
        for k, tl in zip(others, tools):
            Pk = tcp_positions(dense_path(J[k], per), get_tool(tl).tcp)
            segs.append(np.stack([Pk[:-1], Pk[1:]], axis=1).reshape(-1, 3))
        page.segments("paths/others", np.concatenate(segs), 0x5A6478, opacity=0.35)
    page.line("paths/tcp", P, _PATH_COLOR)
    page.points("paths/waypoints", W, _WAYPOINT_COLOR, 0.007)
    page.closest(ca)
    task = sc.task if sc is not None else "demonstrations"
    head = title or f"{task}: demonstration #{index} of {n}"
    note = "" if sc is not None else f"; no scenes in this file: no boxes, the TCP of tool {html.escape(tool_name)}"
    lines = [(f"the arm moves along the waypoints of #{index} (joint-linear, not timed: the slider is the "
              f"waypoint index); {len(others)} other demonstrations' TCP paths in grey, each made for its own "
              f"scene{note}"),
             (f'<span class="ca">closest approach</span> of #{index} (exact, at a sample of the joint-linear '
              f"path): {_mm(ca.distance)}, {html.escape(ca.pair[0])} &ndash; {html.escape(ca.pair[1])} at waypoint "
              f"{ca.time:.2f}")]
    legend = [(_PATH_COLOR, f"TCP path of #{index}"), (_WAYPOINT_COLOR, "its waypoints"),
              (0x5A6478, "the others' TCP paths")] + ([(_TARGET_COLOR, "target")] if target is not None else []) \
        + [(_CLOSEST_COLOR, "closest points")]
    return page.html(head, lines, legend, s, ca, unit="waypoint", step=1.0 / per)


def write_demos_html(joints, scenes, path, index: int = 0, tool: str = "none", title: str = "") -> Path:
    """Write :func:`demos_html` to ``path`` atomically; returns the path."""
    return _write(path, demos_html(joints, scenes, index, tool, title))


# ---------------------------------------------------------------------------------------------
# meshcat commands
# ---------------------------------------------------------------------------------------------


def _quaternions(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) as (x, y, z, w) of rotation matrices (..., 3, 3) (Shepperd's method)."""
    R = np.asarray(R, float)
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    cand = np.stack([tr, R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]], axis=-1)
    k = np.argmax(cand, axis=-1)
    q = np.empty(R.shape[:-2] + (4,))
    # k = 0: w largest
    s = np.sqrt(np.maximum(1.0 + tr, 1e-300)) * 2
    w0 = np.stack([(R[..., 2, 1] - R[..., 1, 2]) / s, (R[..., 0, 2] - R[..., 2, 0]) / s,
                   (R[..., 1, 0] - R[..., 0, 1]) / s, s / 4], axis=-1)
    s = np.sqrt(np.maximum(1.0 + R[..., 0, 0] - R[..., 1, 1] - R[..., 2, 2], 1e-300)) * 2
    x0 = np.stack([s / 4, (R[..., 0, 1] + R[..., 1, 0]) / s, (R[..., 0, 2] + R[..., 2, 0]) / s,
                   (R[..., 2, 1] - R[..., 1, 2]) / s], axis=-1)
    s = np.sqrt(np.maximum(1.0 - R[..., 0, 0] + R[..., 1, 1] - R[..., 2, 2], 1e-300)) * 2
    y0 = np.stack([(R[..., 0, 1] + R[..., 1, 0]) / s, s / 4, (R[..., 1, 2] + R[..., 2, 1]) / s,
                   (R[..., 0, 2] - R[..., 2, 0]) / s], axis=-1)
    s = np.sqrt(np.maximum(1.0 - R[..., 0, 0] - R[..., 1, 1] + R[..., 2, 2], 1e-300)) * 2
    z0 = np.stack([(R[..., 0, 2] + R[..., 2, 0]) / s, (R[..., 1, 2] + R[..., 2, 1]) / s, s / 4,
                   (R[..., 1, 0] - R[..., 0, 1]) / s], axis=-1)
    for i, c in enumerate((w0, x0, y0, z0)):
        m = k == i
        q[m] = c[m]
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _continuous(qs: np.ndarray) -> np.ndarray:
    """Quaternions (n, 4) with signs flipped so that consecutive ones have a positive dot product."""
    qs = np.array(qs)
    if len(qs) > 1:
        flip = np.einsum("ij,ij->i", qs[1:], qs[:-1]) < 0
        sign = np.concatenate([[1.0], np.where(np.cumsum(flip) % 2 == 1, -1.0, 1.0)])
        qs *= sign[:, None]
    return qs


def _rx(a: float) -> np.ndarray:
    T = np.eye(4)
    T[1, 1] = T[2, 2] = math.cos(a)
    T[2, 1], T[1, 2] = math.sin(a), -math.sin(a)
    return T


def _translation(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _meshcat_dir() -> Path:
    """The meshcat package's folder (found, not imported)."""
    import importlib.util

    spec = importlib.util.find_spec("meshcat")
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError("meshcat is not installed (pip install meshcat): the 3D view needs its viewer")
    return Path(list(spec.submodule_search_locations)[0])


def _meshcat_modules():
    """meshcat's animation, commands, geometry and path modules, without its package ``__init__``,
    which imports the visualizer and with it zmq, PIL and IPython (0.3 s of a cold ``editmp plan``)
    for a server this page never starts. Where meshcat is not loaded yet, a bare package stands in
    while the four load and is taken out after, so that a later ``import meshcat`` runs meshcat's
    own ``__init__`` (and finds these modules loaded)."""
    import importlib
    import sys
    import types

    names = ("animation", "commands", "geometry", "path")
    if "meshcat" not in sys.modules:
        pkg = types.ModuleType("meshcat")
        pkg.__path__ = [str(_meshcat_dir())]
        sys.modules["meshcat"] = pkg
        try:
            mods = [importlib.import_module(f"meshcat.{n}") for n in names]
        finally:
            if sys.modules.get("meshcat") is pkg:
                del sys.modules["meshcat"]
        return tuple(mods)
    return tuple(importlib.import_module(f"meshcat.{n}") for n in names)


class _Page:
    """The meshcat commands of one page, lowered to msgpack, and the page around them."""

    def __init__(self):
        import warnings

        with warnings.catch_warnings():  # meshcat's package imports its server's zmq event loop, deprecated
            warnings.simplefilter("ignore", DeprecationWarning)
            mca, mcc, mcg, mpath = _meshcat_modules()
        MPath = mpath.Path
        import umsgpack

        self.g, self.c, self.a, self.MPath, self.msgpack = mcg, mcc, mca, MPath, umsgpack
        self.blobs: list[str] = []  # each command: msgpack, base64, as a JSON string literal
        self.clips: dict = {}
        self.bounds: np.ndarray | None = None

    # -- plumbing
    def path(self, name: str):
        return self.MPath(("meshcat",) + tuple(name.split("/")))

    def _uuid(self, element, key: str):
        element.uuid = str(uuid.uuid5(uuid.NAMESPACE_URL, "editmp-view/" + key))
        return element

    def send(self, cmd) -> None:
        self.blobs.append(_literal(self.msgpack.packb(cmd.lower())))

    def mesh(self, name: str, geometry, material, T=None) -> None:
        g = self.g
        obj = g.Points(geometry, material) if isinstance(material, g.PointsMaterial) else g.Mesh(geometry, material)
        for el, k in ((geometry, "geometry"), (material, "material"), (obj, "object")):
            self._uuid(el, f"{name}/{k}")
        self.send(self.c.SetObject(obj, path=self.path(name)))
        if T is not None:
            self.send(self.c.SetTransform(np.asarray(T, float), self.path(name)))

    def material(self, color: int, opacity: float = 1.0, kind: str = "phong", **kw):
        g = self.g
        cls = {"phong": g.MeshPhongMaterial, "lambert": g.MeshLambertMaterial, "line": g.LineBasicMaterial}[kind]
        return cls(color=color, opacity=opacity, transparent=opacity < 1, **kw)

    def _grow(self, pts) -> None:
        pts = np.asarray(pts, float).reshape(-1, 3)
        lo, hi = pts.min(0), pts.max(0)
        self.bounds = np.array([lo, hi]) if self.bounds is None else \
            np.array([np.minimum(self.bounds[0], lo), np.maximum(self.bounds[1], hi)])

    # -- things in the scene
    def world(self, boxes, target, tool: str, points) -> None:
        """The table top, the boxes, the target; the camera is placed from these and ``points``."""
        g = self
        self._grow(points)
        self._grow(np.zeros(3))
        for ob in boxes:
            h = ob.size / 2
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
            self._grow(corners @ ob.rotation.T + ob.center)
            color = _BOX_COLORS.get(ob.name, _BOX_COLOR)
            g.mesh(f"scene/{_safe(ob.name)}", self.g.Box(list(ob.size)),
                   self.material(color, 0.85 if ob.name == "plate" else 1.0), ob.transform)
        lo, hi = self.bounds
        lo, hi = lo[:2] - 0.3, hi[:2] + 0.3
        top = float(TABLE.center[2] + TABLE.size[2] / 2)
        size = [float(hi[0] - lo[0]), float(hi[1] - lo[1]), 0.01]
        g.mesh("scene/table", self.g.Box(size), self.material(_TABLE_COLOR, kind="lambert"),
               _translation([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, top - 0.005 - 1e-4]))
        if target is not None:
            g.mesh("scene/target", self.g.Sphere(0.009), self.material(_TARGET_COLOR),
                   _translation(np.asarray(target, float)))
        self.tool = tool

    def robot(self, checker: CollisionChecker, q: np.ndarray, t: np.ndarray) -> None:
        """The arm's visual meshes on its joint frames, the tool on the flange, animated along q at times t."""

        F = checker.frames(q)  # (n, 7, 4, 4): the world (base_link) and the six joints, in base
        self._grow(F[0, :, :3, 3])
        self.blobs.extend(_robot_meshes())
        flange = checker.robot.chain.flange
        for sh in get_tool(self.tool).shapes:
            T = flange @ sh.placement
            if sh.kind == "box":
                geom = self.g.Box(list(sh.dims))
            else:  # meshcat's cylinder lies along its y axis, the tool's along z
                geom = self.g.Cylinder(sh.dims[1], sh.dims[0])
                T = T @ _rx(math.pi / 2)
            color = 0x3070D0 if sh.name == "cube" else _TOOL_COLOR
            self.mesh(f"robot/j6/tool/{sh.name}", geom, self.material(color), T)
        self.send(self.c.SetTransform(F[0, 0], self.path("robot/j0")))
        for j in range(1, 7):
            T = F[:, j]
            self.send(self.c.SetTransform(T[0], self.path(f"robot/j{j}")))
            self.clips[f"robot/j{j}"] = (t, T[:, :3, 3], _continuous(_quaternions(T[:, :3, :3])))

    def line(self, name: str, P: np.ndarray, color: int) -> None:
        g = self.g
        geom = g.PointsGeometry(np.asarray(P, np.float32).T)
        obj = g.Line(geom, self.material(color, kind="line"))
        for el, k in ((geom, "geometry"), (obj.material, "material"), (obj, "object")):
            self._uuid(el, f"{name}/{k}")
        self.send(self.c.SetObject(obj, path=self.path(name)))
        # a tube under the line: a 1-pixel line alone is hard to see
        keep = np.unique(np.linspace(0, len(P) - 1, min(len(P), 400)).round().astype(int))
        self.mesh(f"{name}_tube", _tube(self.g, np.asarray(P)[keep], 0.0025), self.material(color, 0.9))

    def segments(self, name: str, P: np.ndarray, color: int, opacity: float = 1.0) -> None:
        g = self.g
        geom = g.PointsGeometry(np.asarray(P, np.float32).T)
        obj = g.LineSegments(geom, self.material(color, opacity, kind="line"))
        for el, k in ((geom, "geometry"), (obj.material, "material"), (obj, "object")):
            self._uuid(el, f"{name}/{k}")
        self.send(self.c.SetObject(obj, path=self.path(name)))

    def points(self, name: str, P: np.ndarray, color: int, radius: float) -> None:
        for i, p in enumerate(np.asarray(P, float)):
            self.mesh(f"{name}/{i}", self.g.Sphere(radius), self.material(color), _translation(p))

    def closest(self, ca: ClosestApproach) -> None:
        a, b = ca.points
        for k, p in (("a", a), ("b", b)):
            self.mesh(f"closest/{k}", self.g.Sphere(0.004), self.material(_CLOSEST_COLOR), _translation(p))
        self.segments("closest/segment", np.array([a, b]), _CLOSEST_COLOR)
        self.mesh("closest/halo", self.g.Sphere(0.03), self.material(_CLOSEST_COLOR, 0.18, depthWrite=False),
                  _translation((a + b) / 2))

    # -- the page
    def _camera(self) -> None:
        """Frame the scene: meshcat's camera orbits the viewer's origin (this viewer has no command to
        move its target), so the scene is shifted to put the workspace's centre there, and the camera
        looks at it from the side of the workspace, from above, with a 40 degree field of view."""
        lo, hi = self.bounds
        center = (lo + hi) / 2
        radius = max(float(np.linalg.norm(hi - lo)) / 2, 0.3)
        u = center[:2] / (np.linalg.norm(center[:2]) or 1.0)  # from the base towards the work
        side = np.array([u[1], -u[0]])
        el = math.radians(28)
        d = np.array([*(math.cos(el) * (0.9 * side - 0.45 * u)), 0.0])
        d[:2] *= math.cos(el) / np.linalg.norm(d[:2])
        d[2] = math.sin(el)
        fov = 40.0
        offset = d * radius / math.sin(math.radians(fov / 2)) * 0.95
        self.send(self.c.SetTransform(_translation(-center), self.MPath(("meshcat",))))
        cam = self.MPath(("Cameras", "default", "rotated", "<object>"))
        # the camera sits in meshcat's "rotated" frame (y up): world (x, y, z) is (x, z, -y) there
        self.send(self.c.SetProperty("position", [float(offset[0]), float(offset[2]), float(-offset[1])], cam))
        self.send(self.c.SetProperty("fov", fov, cam))
        for node in ("Grid", "Axes"):
            self.send(self.c.SetProperty("visible", False, self.MPath((node,))))

    def _animation(self) -> None:
        a, msg = self.a, self.msgpack
        anim = a.Animation()
        for name, (t, pos, quat) in self.clips.items():
            tracks = {"position": _Track(msg, "position", "vector3", t, pos),
                      "quaternion": _Track(msg, "quaternion", "quaternion", t, quat)}
            anim.clips[self.path(name)] = a.AnimationClip(tracks=tracks, fps=1, name="editmp")
        self.send(self.c.SetAnimation(anim, play=False, repetitions=1))

    def html(self, title: str, lines: list[str], legend, t: np.ndarray, ca: ClosestApproach, unit: str,
             step: float) -> str:
        self._camera()
        self._animation()
        js = (_meshcat_dir() / "viewer" / "dist" / "main.min.js").read_text(encoding="utf-8")
        if "</script" in js.lower():  # pragma: no cover - would end the inline script early
            raise RuntimeError("meshcat's main.min.js contains '</script': it cannot be inlined")
        commands = ",\n".join(self.blobs)
        duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
        cfg = {"duration": duration, "step": step, "unit": unit, "closest": ca.time,
               "closest_label": f"{ca.distance * 1e3:.2f} mm, {ca.pair[0]} - {ca.pair[1]}"}
        legend_html = "".join(f'<span class="sw" style="background:#{c:06x}"></span>{html.escape(s)} '
                              for c, s in legend)
        body = "".join(f"<div>{ln}</div>" for ln in lines)
        pct = 100.0 * ca.time / duration if duration > 0 else 0.0
        return _TEMPLATE.format(title=html.escape(title), header=body, legend=legend_html, viewer=js,
                                commands=commands, config=json.dumps(cfg), pct=f"{pct:.4f}",
                                closest_at=f"{ca.time:.3f} s" if unit == "s" else f"{unit} {ca.time:.2f}")


def _literal(blob: bytes) -> str:
    return json.dumps(base64.b64encode(blob).decode("ascii"))


@functools.lru_cache(maxsize=1)
def _robot_meshes() -> tuple[str, ...]:
    """The ``SetObject`` and ``SetTransform`` commands of the arm's visual meshes, one mesh per link
    and material, under ``robot/j<joint>/<link>/<k>`` (the same in every page: made once per process)."""
    from safety.robot import visual_meshes

    page = _Page()
    parts: dict = {}
    for vm in visual_meshes():
        k = parts[vm.name] = parts.get(vm.name, -1) + 1
        rgb = np.clip(np.asarray(vm.color[:3]) * 255, 0, 255).round().astype(int)
        color = int(rgb[0]) << 16 | int(rgb[1]) << 8 | int(rgb[2])
        page.mesh(f"robot/j{vm.joint}/{vm.name}/{k}", _IndexedMesh(page.g, vm.vertices, vm.faces, vm.normals),
                  page.material(color, shininess=40, flatShading=vm.normals is None), vm.placement)
    return tuple(page.blobs)


def _safe(name: str) -> str:
    """A scene-tree name for a box (meshcat paths split at '/')."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "box"


class _IndexedMesh:
    """A triangle mesh as a three.js BufferGeometry: what ``meshcat.geometry.TriangularMeshGeometry``
    lowers (float32 positions, indices), with 16-bit indices where they fit and, where given, unit
    normals in 8 bits (without, the viewer computes them)."""

    field = "geometries"

    def __init__(self, mcg, vertices, faces, normals=None):
        self.uuid = ""
        self._mcg = mcg
        self.vertices = np.ascontiguousarray(vertices, np.float32)
        self.faces = np.ascontiguousarray(faces)
        self.normals = None if normals is None else np.asarray(normals, float)

    def intrinsic_transform(self):
        return np.eye(4)

    def lower_in_object(self, object_data):
        object_data.setdefault(self.field, []).append(self.lower(object_data))
        return self.uuid

    def lower(self, object_data):
        import umsgpack

        small = self.faces.size and int(self.faces.max()) < 65536
        idx = self.faces.astype(np.uint16 if small else np.uint32).ravel()
        index = {"itemSize": 1, "type": "Uint16Array" if small else "Uint32Array",
                 "array": umsgpack.Ext(0x14 if small else 0x16, idx.tobytes()), "normalized": False}
        attributes = {"position": self._mcg.pack_numpy_array(self.vertices.T)}
        if self.normals is not None:  # unit normals in 8 bits: three.js reads them back as value / 127
            n8 = np.clip(np.round(self.normals * 127), -127, 127).astype(np.int8)
            attributes["normal"] = {"itemSize": 3, "type": "Int8Array", "array": umsgpack.Ext(0x11, n8.tobytes()),
                                    "normalized": True}
        return {"uuid": self.uuid, "type": "BufferGeometry", "data": {"attributes": attributes, "index": index}}


def _tube(mcg, P: np.ndarray, r: float, sides: int = 6):
    """A tube of radius r [m] around the polyline P (k, 3), as an indexed mesh."""
    P = np.asarray(P, float)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(P, axis=0), axis=1) > 1e-5])
    P = P[keep]
    if len(P) < 2:
        P = np.array([P[0], P[0] + [0, 0, 1e-4]])
    tan = np.gradient(P, axis=0)
    tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-12)
    ref = np.where(np.abs(tan[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    n1 = np.cross(tan, ref)
    n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
    n2 = np.cross(tan, n1)
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    V = P[:, None, :] + r * (np.cos(a)[None, :, None] * n1[:, None, :] + np.sin(a)[None, :, None] * n2[:, None, :])
    k = len(P)
    i = np.arange(k - 1)[:, None] * sides
    j = np.arange(sides)[None, :]
    a0, a1 = i + j, i + (j + 1) % sides
    b0, b1 = a0 + sides, a1 + sides
    F = np.concatenate([np.stack([a0, b0, a1], -1).reshape(-1, 3), np.stack([a1, b0, b1], -1).reshape(-1, 3)])
    return _IndexedMesh(mcg, V.reshape(-1, 3), F)


class _Track:
    """An animation track as three.js reads it (``AnimationClip.parse``): times and values as float32
    arrays, which meshcat's ``AnimationTrack`` would write key by key."""

    def __init__(self, msgpack, name: str, jstype: str, times, values):
        self.msgpack, self.name, self.jstype = msgpack, name, jstype
        self.times = np.ascontiguousarray(times, np.float32)
        self.values = np.ascontiguousarray(values, np.float32).ravel()

    def lower(self):
        ext = self.msgpack.Ext
        return {"name": "." + self.name, "type": self.jstype, "times": ext(0x17, self.times.tobytes()),
                "values": ext(0x17, self.values.tobytes())}


_TEMPLATE = """<!DOCTYPE html>
<html>
<head>
<meta charset="utf-8">
<title>{title}</title>
<script>
window.EDITMP_ERRORS = [];
function editmpError(msg) {{
  window.EDITMP_ERRORS.push(String(msg));
  var s = document.getElementById("editmp-status");
  if (s) {{ s.setAttribute("data-errors", String(window.EDITMP_ERRORS.length)); s.textContent = "script error: " + msg; s.style.display = "block"; }}
}}
window.addEventListener("error", function (e) {{ editmpError((e.message || "error") + " (" + (e.filename || "") + ":" + (e.lineno || "") + ")"); }});
window.addEventListener("unhandledrejection", function (e) {{ editmpError("unhandled rejection: " + e.reason); }});
(function () {{ var ce = console.error; console.error = function () {{ editmpError("console.error: " + Array.prototype.join.call(arguments, " ")); return ce.apply(console, arguments); }}; }})();
</script>
<style>
body {{ margin: 0; font: 13px/1.35 system-ui, -apple-system, "Segoe UI", sans-serif; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#editmp-header {{ position: absolute; left: 8px; top: 8px; max-width: min(760px, calc(100vw - 260px)); padding: 7px 10px;
  background: rgba(255,255,255,0.86); border-radius: 5px; color: #111; box-shadow: 0 1px 4px rgba(0,0,0,0.25); }}
#editmp-header h1 {{ font-size: 15px; margin: 0 0 3px 0; }}
#editmp-header .ok {{ color: #117a11; }} #editmp-header .bad {{ color: #c00000; }}
#editmp-header .ca {{ color: #b0008f; font-weight: 600; }}
#editmp-header .legend {{ margin-top: 3px; color: #333; }}
.sw {{ display: inline-block; width: 10px; height: 10px; margin: 0 3px 0 8px; border-radius: 2px; vertical-align: -1px; }}
#editmp-controls {{ position: absolute; left: 8px; right: 8px; bottom: 8px; display: flex; gap: 10px; align-items: center;
  padding: 6px 10px; background: rgba(255,255,255,0.86); border-radius: 5px; box-shadow: 0 1px 4px rgba(0,0,0,0.25); }}
#editmp-controls button {{ font: inherit; padding: 2px 10px; }}
#editmp-track {{ position: relative; flex: 1; height: 28px; }}
#editmp-slider {{ position: absolute; left: 0; right: 0; top: 6px; width: 100%; margin: 0; }}
#editmp-mark {{ position: absolute; top: 0; width: 3px; height: 28px; margin-left: -1px; background: #ff00d0; cursor: pointer; }}
#editmp-time {{ min-width: 150px; font-variant-numeric: tabular-nums; }}
#editmp-status {{ display: none; position: absolute; left: 8px; bottom: 56px; padding: 4px 8px; background: #c00000; color: #fff; }}
</style>
</head>
<body>
<div id="editmp-status" data-state="loading" data-errors="0" data-requests="-1" data-time=""></div>
<div id="meshcat-pane"></div>
<div id="editmp-header"><h1>{title}</h1>{header}<div class="legend">{legend}</div></div>
<div id="editmp-controls">
  <button id="editmp-play">play</button>
  <div id="editmp-track"><input id="editmp-slider" type="range" min="0" value="0">
    <div id="editmp-mark" style="left: calc({pct}% + (8px - {pct} * 0.16px))" title="closest approach"></div></div>
  <span id="editmp-time"></span>
  <button id="editmp-closest" title="jump to the closest approach">closest approach ({closest_at})</button>
</div>
<script>
{viewer}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
(function () {{
  var commands = [
{commands}
  ];
  for (var i = 0; i < commands.length; i++) {{
    var s = atob(commands[i]), b = new Uint8Array(s.length);
    for (var k = 0; k < s.length; k++) b[k] = s.charCodeAt(k);
    viewer.handle_command_bytearray(b);
  }}
}})();
</script>
<script>
(function () {{
  var C = {config};
  var A = viewer.animator, slider = document.getElementById("editmp-slider");
  var play = document.getElementById("editmp-play"), label = document.getElementById("editmp-time");
  var status = document.getElementById("editmp-status"), wasPlaying = false;
  slider.max = C.duration; slider.step = C.step;
  function fmt(t) {{ return C.unit === "s" ? t.toFixed(3) + " / " + C.duration.toFixed(3) + " s"
                                           : "waypoint " + t.toFixed(2) + " / " + C.duration.toFixed(0); }}
  function show(t) {{ slider.value = t; label.textContent = fmt(t); status.setAttribute("data-time", t.toFixed(4)); }}
  function seek(t) {{
    t = Math.max(0, Math.min(C.duration, t));
    A.pause(); A.seek(t); show(t); play.textContent = "play"; wasPlaying = false;
  }}
  // the actions must be running for seek() to pose the arm: start them, then hold the clock
  A.play(); A.pause(); A.seek(0);
  play.onclick = function () {{
    if (A.playing) {{ seek(A.time); return; }}
    var t = parseFloat(slider.value);
    if (t >= C.duration - 1e-9) t = 0;
    A.seek(t); A.play(); play.textContent = "pause"; wasPlaying = true;
  }};
  slider.oninput = function () {{ seek(parseFloat(slider.value)); }};
  document.getElementById("editmp-closest").onclick = function () {{ seek(C.closest); }};
  document.getElementById("editmp-mark").onclick = function () {{ seek(C.closest); }};
  function tick() {{
    if (A.playing) {{ show(A.time); }}
    else if (wasPlaying) {{ seek(C.duration); }}
    requestAnimationFrame(tick);
  }}
  // #t=1.23 or #closest: paused there (on load and whenever the fragment changes)
  function fromHash() {{
    var h = (location.hash || "").replace(/^#/, ""), m = /(?:^|&)t=([0-9.eE+-]+)/.exec(h);
    if (m) {{ seek(parseFloat(m[1])); return true; }}
    if (/(?:^|&)closest(?:&|$)/.test(h)) {{ seek(C.closest); return true; }}
    return false;
  }}
  window.addEventListener("hashchange", fromHash);
  if (!fromHash()) {{ show(0); play.onclick(); }}
  requestAnimationFrame(tick);
  // resources the page loads (none but data: URLs are expected): counted whenever one arrives
  function count() {{
    var n = 0;
    performance.getEntriesByType("resource").forEach(function (e) {{ if (!/^(data|blob):/.test(e.name)) n++; }});
    status.setAttribute("data-requests", String(n));
  }}
  count();
  if (window.PerformanceObserver) {{ new PerformanceObserver(count).observe({{type: "resource", buffered: true}}); }}
  requestAnimationFrame(function () {{ count(); status.setAttribute("data-state", "ready"); }});
}})();
</script>
</body>
</html>
"""
