"""The UR5 of ``example-robot-data``, loaded through pinocchio, with its limits and tools.

The robot model is immutable and built once per process (:func:`load_ur5` caches it). All three
views of the kinematics (pinocchio, torch, CasADi; see :mod:`safety.kinematics`) are generated from
the same :class:`KinematicChain`, which is read from the pinocchio model, never typed in by hand.

Frames: every pose that this package returns is expressed in the URDF frame ``base``, the UR
controller's base frame (``base_link`` turned by pi about z). Units: metres, radians, seconds.
"""

from __future__ import annotations

import functools
import importlib.metadata
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .errors import InvalidInputError

__all__ = [
    "JOINT_NAMES",
    "Limits",
    "KinematicChain",
    "Robot",
    "load_ur5",
    "find_robot_data",
    "VisualMesh",
    "visual_meshes",
]

JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)

#: Default jerk limit [rad/s^3]. UR publishes none. 50 rad/s^3 lets the acceleration limit of
#: 5 rad/s^2 be built up in 0.1 s, which is about the rise time of the UR's own ``movej`` ramps,
#: and keeps the jerk far below what the joint drives can produce (they reach 5 rad/s^2 in a
#: single 8 ms control tick, i.e. 625 rad/s^3). See docs/world.md, "Limits".
DEFAULT_JERK = 50.0


def _vec6(name: str, value, positive: bool) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(6, float(arr))
    if arr.shape != (6,):
        raise InvalidInputError(name, "a scalar or 6 values", f"shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(name, "finite values", arr.tolist())
    if positive and np.any(arr <= 0):
        raise InvalidInputError(name, "values > 0", arr.tolist())
    arr = arr.copy()
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Limits:
    """Joint limits of the arm, per joint, in SI units.

    Attributes:
        lower, upper: Position limits [rad], shape (6,).
        velocity: |qd| limit [rad/s], shape (6,).
        acceleration: |qdd| limit [rad/s^2], shape (6,).
        jerk: |qddd| limit [rad/s^3], shape (6,).

    Defaults (:meth:`ur5_default`): positions from the URDF with the elbow held to +-pi,
    velocity pi rad/s, acceleration 5 rad/s^2 (the conservative value MoveIt uses for UR arms;
    UR publishes none) and jerk :data:`DEFAULT_JERK`.
    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "lower", _vec6("limits.lower", self.lower, positive=False))
        object.__setattr__(self, "upper", _vec6("limits.upper", self.upper, positive=False))
        for name in ("velocity", "acceleration", "jerk"):
            object.__setattr__(self, name, _vec6(f"limits.{name}", getattr(self, name), positive=True))
        if np.any(self.lower >= self.upper):
            raise InvalidInputError("limits.lower", "lower < upper for every joint",
                                    {"lower": self.lower.tolist(), "upper": self.upper.tolist()})

    @classmethod
    def ur5_default(cls, urdf_lower=None, urdf_upper=None) -> "Limits":
        lower = np.array([-2 * np.pi] * 6) if urdf_lower is None else np.array(urdf_lower, float)
        upper = np.array([2 * np.pi] * 6) if urdf_upper is None else np.array(urdf_upper, float)
        lower[2] = max(lower[2], -np.pi)
        upper[2] = min(upper[2], np.pi)
        return cls(lower, upper, np.full(6, np.pi), np.full(6, 5.0), np.full(6, DEFAULT_JERK))

    def with_(self, **changes) -> "Limits":
        """A copy with some fields replaced (each validated like the constructor)."""
        return replace(self, **changes)

    def scaled(self, speed: float) -> "Limits":
        """Velocity scaled by ``speed``, acceleration by ``speed**2``, jerk by ``speed**3``."""
        if not (np.isfinite(speed) and 0 < speed <= 1):
            raise InvalidInputError("speed", "a number in (0, 1]", speed)
        return replace(self, velocity=self.velocity * speed, acceleration=self.acceleration * speed**2,
                       jerk=self.jerk * speed**3)

    def within(self, q: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """Boolean mask: which configurations of ``q`` (..., 6) are inside the position limits."""
        q = np.asarray(q, float)
        return np.all((q >= self.lower - tol) & (q <= self.upper + tol), axis=-1)


@dataclass(frozen=True)
class KinematicChain:
    """The serial chain of the UR5 as read from pinocchio, for generated kinematics.

    For joint i (0..5): ``placements[i]`` is the 4x4 placement of joint i in its parent joint's
    frame (joint 0's parent is the pinocchio world, i.e. ``base_link``), and ``axes[i]`` the unit
    rotation axis in joint i's own frame. ``world_to_base`` is the 4x4 pose of the world in the
    task frame ``base``; ``flange`` the pose of ``tool0`` in joint 5's frame.
    """

    placements: np.ndarray  # (6, 4, 4)
    axes: np.ndarray  # (6, 3)
    world_to_base: np.ndarray  # (4, 4)
    flange: np.ndarray  # (4, 4)


@dataclass(frozen=True)
class Robot:
    """The UR5: pinocchio model, kinematic chain, limits and the files it came from.

    The collision model (pinocchio's GeometryModel, with its meshes) is read from the URDF the
    first time ``collision_model`` is asked for; the project's own collision bodies
    (:func:`safety.collision.robot_geometry`) come from the on-disk cache without it.
    """

    model: object = field(repr=False)  # pinocchio.Model
    chain: KinematicChain = field(repr=False)
    limits: Limits
    urdf_path: Path
    srdf_path: Path
    package_dir: Path
    base_frame_id: int
    tool0_frame_id: int
    disabled_pairs: frozenset = field(repr=False)  # frozenset of frozenset({link1, link2}) from the SRDF
    _memo: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def collision_model(self):
        """pinocchio.GeometryModel of the URDF's collision geometry (read on first use)."""
        if "collision" not in self._memo:
            import pinocchio as pin

            self._memo["collision"] = pin.buildGeomFromUrdf(self.model, str(self.urdf_path), pin.GeometryType.COLLISION,
                                                            package_dirs=[str(self.package_dir)])
        return self._memo["collision"]

    @property
    def link_names(self) -> tuple[str, ...]:
        """Names of the collision links, in pinocchio order."""
        return tuple(g.name.rsplit("_", 1)[0] for g in self.collision_model.geometryObjects)

    @property
    def nq(self) -> int:
        return 6


def find_robot_data() -> tuple[Path, Path, Path]:
    """Locate the UR5 files of the installed ``example-robot-data`` distribution.

    Returns:
        (urdf, srdf, package_dir): paths of ``ur5_robot.urdf``, ``ur5.srdf`` and the folder to
        pass to pinocchio as ``package_dirs`` so that ``package://example-robot-data/...`` resolves.

    Raises:
        FileNotFoundError: if the distribution is not installed or lacks the files.
    """
    env = os.environ.get("EDITMP_ROBOT_DATA")
    candidates = []
    if env:
        candidates.append(Path(env))
    try:
        dist = importlib.metadata.distribution("example-robot-data")
        # where its wheels put the data (cmeel's prefix), before a scan of every file it installed
        candidates.append(Path(dist.locate_file("cmeel.prefix/share")))
        for f in () if (candidates[-1] / "example-robot-data").is_dir() else (dist.files or ()):
            if str(f).endswith("ur_description/urdf/ur5_robot.urdf"):
                urdf = Path(dist.locate_file(f)).resolve()
                candidates.append(urdf.parents[4])  # .../share
                break
    except importlib.metadata.PackageNotFoundError:
        pass
    for share in candidates:
        base = share / "example-robot-data" / "robots" / "ur_description"
        urdf, srdf = base / "urdf" / "ur5_robot.urdf", base / "srdf" / "ur5.srdf"
        if urdf.is_file() and srdf.is_file():
            return urdf, srdf, share
    raise FileNotFoundError(
        "UR5 model not found: install 'example-robot-data' (pip install example-robot-data) or set "
        "EDITMP_ROBOT_DATA to the folder that holds example-robot-data/robots/ur_description"
    )


def _srdf_disabled(srdf: Path) -> frozenset:
    import xml.etree.ElementTree as ET

    root = ET.parse(srdf).getroot()
    return frozenset(frozenset((e.get("link1"), e.get("link2"))) for e in root.iter("disable_collisions"))


@functools.lru_cache(maxsize=1)
def load_ur5() -> Robot:
    """Load the UR5 (cached): pinocchio model, collision geometry, chain and default limits."""
    import pinocchio as pin

    urdf, srdf, share = find_robot_data()
    model = pin.buildModelFromUrdf(str(urdf))
    names = tuple(model.names[1:])
    if names != JOINT_NAMES:
        raise RuntimeError(f"unexpected UR5 joints in {urdf}: {names}")
    base_id = model.getFrameId("base")
    tool0_id = model.getFrameId("tool0")
    placements, axes = [], []
    for j in range(1, model.njoints):
        placements.append(model.jointPlacements[j].homogeneous)
        sn = model.joints[j].shortname()
        if sn in ("JointModelRX", "JointModelRY", "JointModelRZ"):
            axis = np.eye(3)["XYZ".index(sn[-1])]
        elif sn == "JointModelRevoluteUnaligned":
            axis = np.asarray(model.joints[j].extract().axis, float)
        else:  # pragma: no cover - the UR5 has revolute joints only
            raise RuntimeError(f"joint {model.names[j]} has unsupported type {sn}")
        axes.append(axis)
    base_in_world = model.frames[base_id].placement  # base's parent is the universe joint
    if model.frames[base_id].parentJoint != 0 or model.frames[tool0_id].parentJoint != 6:
        raise RuntimeError("unexpected frame tree in the UR5 URDF")
    chain = KinematicChain(
        placements=np.array(placements),
        axes=np.array(axes),
        world_to_base=base_in_world.inverse().homogeneous,
        flange=model.frames[tool0_id].placement.homogeneous,
    )
    for a in (chain.placements, chain.axes, chain.world_to_base, chain.flange):
        a.setflags(write=False)
    limits = Limits.ur5_default(model.lowerPositionLimit, model.upperPositionLimit)
    return Robot(model, chain, limits, urdf, srdf, share, base_id, tool0_id, _srdf_disabled(srdf))


@dataclass(frozen=True)
class VisualMesh:
    """One visual mesh of the UR5 (a URDF ``<visual>`` geometry, one material of it; for pictures only).

    name: the link (``shoulder_link``, ...); joint: 0 for ``base_link`` (fixed to pinocchio's world,
    i.e. ``base_link``), i in 1..6 for the link moved by joint i; placement: 4x4 pose of the mesh in
    that joint's frame; vertices: (n, 3) [m] in the mesh frame (the file's units and scale applied);
    normals: (n, 3) unit vertex normals, or None where the file has none; faces: (m, 3) vertex
    indices of the triangles; color: RGBA in [0, 1], the material's diffuse colour; file: the mesh file.
    """

    name: str
    joint: int
    placement: np.ndarray = field(repr=False)
    vertices: np.ndarray = field(repr=False)
    normals: np.ndarray | None = field(repr=False)
    faces: np.ndarray = field(repr=False)
    color: tuple = (0.8, 0.8, 0.8, 1.0)
    file: str = ""


_DAE = "{http://www.collada.org/2005/11/COLLADASchema}"


def _numbers(text: str | None, dtype=float) -> np.ndarray:
    return np.fromstring(text or "", dtype=dtype, sep=" ")


def read_collada(path) -> list[tuple[np.ndarray, np.ndarray | None, np.ndarray, tuple]]:
    """The triangles of a COLLADA (.dae) file, one part per material.

    Reads what the UR meshes of example-robot-data use: ``<triangles>`` (and ``<polylist>`` of
    triangles) with a VERTEX input and optionally NORMAL, placed by the visual scene's nodes
    (nested ``<matrix>`` transforms), in the file's ``<unit>``, turned to z up from a y-up file, and
    coloured by the diffuse colour of the material bound to each part.

    Returns:
        [(vertices (n, 3) [m], normals (n, 3) or None, faces (m, 3) int, rgba)]: a vertex per
        distinct (position, normal) pair of the file.

    Raises:
        InvalidInputError: a file this reader does not handle (another structure, or not COLLADA).
    """
    import xml.etree.ElementTree as ET

    path = Path(path)
    field_name = f"mesh file {path.name}"
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as e:
        raise InvalidInputError(field_name, "a COLLADA (.dae) file", str(e)) from None
    if root.tag != _DAE + "COLLADA":
        raise InvalidInputError(field_name, "a COLLADA 1.4 document", root.tag)
    asset = root.find(_DAE + "asset")
    unit, up = 1.0, "Z_UP"
    if asset is not None:
        if asset.find(_DAE + "unit") is not None:
            unit = float(asset.find(_DAE + "unit").get("meter", 1.0))
        if asset.find(_DAE + "up_axis") is not None:
            up = asset.find(_DAE + "up_axis").text.strip()
    if up not in ("Z_UP", "Y_UP"):
        raise InvalidInputError(field_name, "up_axis Z_UP or Y_UP", up)
    ids = {e.get("id"): e for e in root.iter() if e.get("id")}

    def ref(url: str):
        e = ids.get((url or "").lstrip("#"))
        if e is None:
            raise InvalidInputError(field_name, "references to elements of the file", url)
        return e

    def color(material_url: str) -> tuple:
        try:
            eff = ref(ref(material_url).find(_DAE + "instance_effect").get("url"))
            c = eff.find(f".//{_DAE}diffuse/{_DAE}color")
            return tuple(float(x) for x in c.text.split()[:4]) if c is not None else (0.8, 0.8, 0.8, 1.0)
        except (InvalidInputError, AttributeError):
            return (0.8, 0.8, 0.8, 1.0)

    up_fix = np.eye(4)
    if up == "Y_UP":  # y up to z up: a quarter turn about x
        up_fix[1:3, 1:3] = [[0.0, -1.0], [1.0, 0.0]]
    parts = []

    def walk(node, T):
        for child in node:
            tag = child.tag[len(_DAE):]
            if tag in ("translate", "rotate", "scale", "lookat", "skew"):
                raise InvalidInputError(field_name, "node transforms given as <matrix>", f"<{tag}>")
        M = node.find(_DAE + "matrix")
        if M is not None:
            T = T @ _numbers(M.text).reshape(4, 4)
        for ig in node.findall(_DAE + "instance_geometry"):
            binds = {im.get("symbol"): im.get("target") for im in ig.iter(_DAE + "instance_material")}
            mesh = ref(ig.get("url")).find(_DAE + "mesh")
            if mesh is None:
                raise InvalidInputError(field_name, "geometries that are meshes", ig.get("url"))
            for prim in mesh:
                tag = prim.tag[len(_DAE):]
                if tag in ("lines", "linestrips"):
                    continue
                if tag not in ("triangles", "polylist"):
                    if tag in ("polygons", "tristrips", "trifans"):
                        raise InvalidInputError(field_name, "<triangles> or <polylist> of triangles", f"<{tag}>")
                    continue
                if tag == "polylist" and np.any(_numbers(prim.find(_DAE + "vcount").text, int) != 3):
                    raise InvalidInputError(field_name, "a <polylist> of triangles", "polygons of other sizes")
                inputs = prim.findall(_DAE + "input")
                stride = max(int(i.get("offset", 0)) for i in inputs) + 1
                idx = _numbers(prim.find(_DAE + "p").text, np.int64).reshape(-1, stride)
                pos = nrm = None
                for i in inputs:
                    sem, off = i.get("semantic"), int(i.get("offset", 0))
                    if sem == "VERTEX":
                        src = ref(ref(i.get("source")).find(f"{_DAE}input[@semantic='POSITION']").get("source"))
                        pos = (_numbers(src.find(_DAE + "float_array").text).reshape(-1, 3), idx[:, off])
                    elif sem == "NORMAL":
                        nrm = (_numbers(ref(i.get("source")).find(_DAE + "float_array").text).reshape(-1, 3),
                               idx[:, off])
                if pos is None or len(idx) % 3:
                    raise InvalidInputError(field_name, "triangles with a VERTEX input", f"<{tag}> without")
                key = pos[1] * (1 << 32) + (nrm[1] if nrm is not None else 0)
                _, first, faces = np.unique(key, return_index=True, return_inverse=True)
                A = up_fix @ T
                V = (pos[0][pos[1][first]] * unit) @ A[:3, :3].T + A[:3, 3] * unit
                N = None
                if nrm is not None:
                    Ninv = np.linalg.inv(A[:3, :3]).T  # normals transform by the inverse transpose
                    N = nrm[0][nrm[1][first]] @ Ninv.T
                    N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)
                parts.append((V, N, faces.reshape(-1, 3), color(binds.get(prim.get("material"), ""))))
        for child in node.findall(_DAE + "node"):
            walk(child, T)

    scene = root.find(f"{_DAE}scene/{_DAE}instance_visual_scene")
    if scene is None:
        raise InvalidInputError(field_name, "a <scene> with a visual scene", "none")
    for node in ref(scene.get("url")).findall(_DAE + "node"):
        walk(node, np.eye(4))
    if not parts:
        raise InvalidInputError(field_name, "at least one triangle mesh", "none")
    return parts


def _urdf_visuals(urdf: Path, share: Path) -> list[tuple[str, Path, np.ndarray, np.ndarray]]:
    """(link, mesh file, origin 4x4 in the link frame, scale (3,)) of every mesh ``<visual>`` of the URDF."""
    import xml.etree.ElementTree as ET

    from .scene import rpy_to_matrix

    out = []
    for link in ET.parse(urdf).getroot().iter("link"):
        for vis in link.findall("visual"):
            mesh = vis.find("geometry/mesh")
            if mesh is None:
                continue
            name = mesh.get("filename", "")
            f = share / name[len("package://"):] if name.startswith("package://") else Path(name.removeprefix("file://"))
            T = np.eye(4)
            org = vis.find("origin")
            if org is not None:
                T[:3, :3] = rpy_to_matrix([float(x) for x in org.get("rpy", "0 0 0").split()])
                T[:3, 3] = [float(x) for x in org.get("xyz", "0 0 0").split()]
            scale = np.array([float(x) for x in mesh.get("scale", "1 1 1").split()])
            out.append((link.get("name"), f, T, scale))
    return out


@functools.lru_cache(maxsize=1)
def visual_meshes() -> tuple[VisualMesh, ...]:
    """The UR5's visual meshes: the URDF's ``<visual>`` meshes of example-robot-data (cached).

    The COLLADA files are read by :func:`read_collada` (the UR5's seven: 95,694 triangles, with
    their normals and material colours), not by pinocchio's geometry loader:
    coal's loader (assimp) joins vertices of different sub-meshes into some triangles of these
    files (docs/world.md). Each link's mesh is placed in its joint's frame as pinocchio places the
    link. Arrays are read-only.

    Raises:
        FileNotFoundError: the robot data or a mesh file are not installed (see :func:`find_robot_data`).
        InvalidInputError: a visual mesh that is not a COLLADA file :func:`read_collada` reads.
    """
    from . import cache

    robot = load_ur5()
    urdf, _, share = find_robot_data()
    key = cache.key_of("ur5-visuals", **robot_files_key(Path(urdf)), share=str(share))
    got: dict = {}

    def unpack(a):
        out = []
        for i in range(int(a["n"])):
            N = a[f"N{i}"]
            mesh = VisualMesh(str(a[f"name{i}"]), int(a[f"joint{i}"]), a[f"P{i}"], a[f"V{i}"], N if N.size else None,
                              a[f"F{i}"].astype(int), tuple(float(x) for x in a[f"c{i}"]), str(a[f"file{i}"]))
            if mesh.placement.shape != (4, 4) or mesh.vertices.ndim != 2 or mesh.faces.ndim != 2:
                raise ValueError(f"mesh {i}: arrays of the wrong shape")
            for x in (mesh.placement, mesh.vertices, mesh.faces) + ((mesh.normals,) if mesh.normals is not None else ()):
                x.setflags(write=False)
            out.append(mesh)
        got["meshes"] = tuple(out)

    if cache.load(key, unpack) is not None:
        return got["meshes"]
    out = []
    for link, f, origin, scale in _urdf_visuals(urdf, share):
        if not f.is_file():
            raise FileNotFoundError(f"visual mesh of {link} not found: {f}")
        frame = robot.model.frames[robot.model.getFrameId(link)]
        P = np.array(frame.placement.homogeneous) @ origin
        if f.suffix.lower() != ".dae":
            raise InvalidInputError(f"visual mesh of {link}", "a COLLADA (.dae) file", f.name)
        for V, N, F, c in read_collada(f):
            V = V * scale
            if N is not None and not np.allclose(scale, scale[0]):  # normals of a stretched mesh
                N = N / scale
                N /= np.linalg.norm(N, axis=1, keepdims=True)
            for a in (P, V, F) + ((N,) if N is not None else ()):
                a.setflags(write=False)
            out.append(VisualMesh(link, int(frame.parentJoint), P, V, N, F, c, str(f)))
    flat = {"n": np.array(len(out))}
    for i, m in enumerate(out):
        flat.update({f"name{i}": np.array(m.name), f"joint{i}": np.array(m.joint), f"P{i}": m.placement,
                     f"V{i}": m.vertices, f"N{i}": m.normals if m.normals is not None else np.zeros(0),
                     f"F{i}": m.faces, f"c{i}": np.array(m.color, float), f"file{i}": np.array(m.file)})
    cache.store(key, flat)
    return tuple(out)


@functools.lru_cache(maxsize=4)
def robot_files_key(urdf: Path) -> dict:
    """What the cache keys of data derived from the robot's files hold (:mod:`safety.cache`): the
    URDF's sha256 and (relative path, size, mtime) of every file under its ``meshes`` folder;
    read once per process."""
    from . import cache

    meshes = Path(urdf).parents[1] / "meshes"
    stamp = sorted((str(p.relative_to(meshes)), p.stat().st_size, p.stat().st_mtime_ns)
                   for p in meshes.rglob("*") if p.is_file()) if meshes.is_dir() else []
    return {"urdf": cache.file_hash(urdf), "meshes": stamp}
