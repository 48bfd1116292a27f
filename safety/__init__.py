"""safety: the UR5 world and the checks that can be trusted.

The robot model (pinocchio, from ``example-robot-data``), limits, tools, scenes, forward and
inverse kinematics in three views, collision / distance queries with python-fcl, including a
path check that is certified between samples, and :func:`certify`, the certificate of a sampled
trajectory (limits as the controller sees them, rest, clearance between samples, start and goal).
Imports no other package of the project.

    >>> from safety import load_ur5, fk, CollisionChecker, Scene, certify
"""

from .certify import Certificate, certify, thin_samples
from .collision import TABLE, Clearance, CollisionChecker, PathCheck, robot_geometry
from .errors import CollisionError, DemoFileError, EditMPError, InvalidInputError, SceneError, UnreachableError
from .kinematics import (
    fk,
    fk_batch,
    fk_casadi,
    fk_torch,
    ik,
    joint_poses,
    joint_poses_casadi,
    joint_poses_torch,
    matrix_to_rotvec,
    pose,
    rotvec_to_matrix,
    tcp_positions,
    tcp_positions_torch,
    ur5_branch,
)
from .robot import JOINT_NAMES, Limits, Robot, load_ur5
from .scene import TASK_NAMES, Box, Scene
from .tools import TOOL_DOWN_ROTVEC, TOOLS, Tool, get_tool

__all__ = [
    "JOINT_NAMES",
    "TABLE",
    "TASK_NAMES",
    "TOOLS",
    "TOOL_DOWN_ROTVEC",
    "Box",
    "Certificate",
    "Clearance",
    "CollisionChecker",
    "CollisionError",
    "DemoFileError",
    "EditMPError",
    "InvalidInputError",
    "Limits",
    "PathCheck",
    "Robot",
    "Scene",
    "SceneError",
    "Tool",
    "UnreachableError",
    "certify",
    "fk",
    "fk_batch",
    "fk_casadi",
    "fk_torch",
    "tcp_positions",
    "tcp_positions_torch",
    "get_tool",
    "ik",
    "joint_poses",
    "joint_poses_casadi",
    "joint_poses_torch",
    "load_ur5",
    "matrix_to_rotvec",
    "pose",
    "robot_geometry",
    "rotvec_to_matrix",
    "thin_samples",
    "ur5_branch",
]
