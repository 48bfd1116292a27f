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
    """The UR5: pinocchio model, kinematic chain, limits and the files it came from."""

    model: object = field(repr=False)  # pinocchio.Model
    collision_model: object = field(repr=False)  # pinocchio.GeometryModel
    chain: KinematicChain = field(repr=False)
    limits: Limits
    urdf_path: Path
    srdf_path: Path
    base_frame_id: int
    tool0_frame_id: int
    link_names: tuple[str, ...]  # names of the collision links, in pinocchio order
    disabled_pairs: frozenset = field(repr=False)  # frozenset of frozenset({link1, link2}) from the SRDF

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
        for f in dist.files or ():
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
    model, cmodel, _ = pin.buildModelsFromUrdf(str(urdf), package_dirs=[str(share)])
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
    links = tuple(g.name.rsplit("_", 1)[0] for g in cmodel.geometryObjects)
    return Robot(model, cmodel, chain, limits, urdf, srdf, base_id, tool0_id, links, _srdf_disabled(srdf))


@dataclass(frozen=True)
class VisualMesh:
    """One visual mesh of the UR5 (the URDF's ``<visual>`` geometry, for pictures only).

    name: the link (``shoulder_link``, ...); joint: 0 for ``base_link`` (fixed to pinocchio's world,
    i.e. ``base_link``), i in 1..6 for the link moved by joint i; placement: 4x4 pose of the mesh in
    that joint's frame; vertices: (n, 3) [m] in the mesh frame (scale applied); faces: (m, 3)
    vertex indices of the triangles; color: RGBA in [0, 1] from the URDF.
    """

    name: str
    joint: int
    placement: np.ndarray = field(repr=False)
    vertices: np.ndarray = field(repr=False)
    faces: np.ndarray = field(repr=False)
    color: tuple = (0.9, 0.9, 0.9, 1.0)


@functools.lru_cache(maxsize=1)
def visual_meshes() -> tuple[VisualMesh, ...]:
    """The UR5's visual meshes (the example-robot-data COLLADA files, loaded by pinocchio; cached).

    Loading takes about half a second (the meshes hold some 48,000 vertices and 96,000 triangles).
    Arrays are read-only.

    Raises:
        FileNotFoundError: the robot data are not installed (see :func:`find_robot_data`).
        RuntimeError: a visual geometry is not a triangle mesh.
    """
    import pinocchio as pin

    robot = load_ur5()
    urdf, _, share = find_robot_data()
    vmodel = pin.buildGeomFromUrdf(robot.model, str(urdf), pin.GeometryType.VISUAL, package_dirs=[str(share)])
    out = []
    for g in vmodel.geometryObjects:
        G = g.geometry
        if not hasattr(G, "num_tris"):
            raise RuntimeError(f"visual geometry {g.name} is a {type(G).__name__}, not a triangle mesh")
        V = np.asarray(G.vertices(), float) * np.asarray(g.meshScale, float)
        tri = G.tri_indices
        F = np.array([[t[0], t[1], t[2]] for t in map(tri, range(G.num_tris))], dtype=np.int64).reshape(-1, 3)
        P = np.array(g.placement.homogeneous)
        for a in (V, F, P):
            a.setflags(write=False)
        out.append(VisualMesh(g.name.rsplit("_", 1)[0], int(g.parentJoint), P, V, F,
                              tuple(float(c) for c in np.asarray(g.meshColor).ravel()[:4])))
    return tuple(out)
