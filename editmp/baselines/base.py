"""What every baseline shares: the scene information it is given, and the interface it keeps.

Every method of the comparison (the paper's Tables I and II; ``docs/tables.md``) learns from the same
demonstration file as EditMP (:class:`editmp.demos.Demos`: joints (N, 8, 6) [rad] and the scene of
each) and is given the same information about a new scene: its start, its goal, its obstacles and
ve. :func:`conditioning` turns a scene into that information in the form the movement primitives
use it: start and goal as joint configurations and as TCP positions, and the task's via-points
(phase in [0, 1], TCP position) with their joint configurations (IK at the task's tool orientation).

Two protocols (:data:`PROTOCOLS`) say which via-points a baseline is given:

- ``"via"`` (the default): the fixed via-points below, which ve implies.
- ``"paper"``: what the EditMP paper gives its baselines, the task's start and target only: no
  via-points for avoid and chair. Each method then takes of that what it takes by its nature (DMP
  the goal; ProMP and KMP the start and end points; AdaptProMP also the obstacles; GAMP its
  condition without via-points; RRTConnect start, goal and obstacles). For the rectangle the
  target *is* the rectangle: its six corner and mid-side points are the task's target, not points
  ve implies on the way, so both protocols give them (:func:`protocols_agree`).

A method that takes no via-points (DMP, RRTConnect, EditMP itself) gives the same movement under
both protocols; :attr:`Baseline.takes_via` says which do, :attr:`Baseline.fit_takes_via` which use
them in ``fit`` too (GAMP's condition vector), so must be fitted once per protocol.

The via-points per task (fixed here so that every method is conditioned on the same ones):

- ``rectangle``: the six ideal corner and mid-side points p1..p6 at phases i/7 (p0 is the start,
  p7 the goal): the task is fully given by them.
- ``avoid``: one via-point at phase 0.5, the centre of the corridor between obstacles A and B
  (x the corridor's middle, y the middle of A's band, in the TCP plane). The demonstrations cross
  there: their TCP goes deepest in -x at waypoints 2-5, most often 3-4.
- ``chair``: the apex at phase 4/7 (waypoint 4, as vm defines it): above the crossed leg at the
  crossing height. The goal configuration is the task's own (:meth:`ChairTask.goal_configuration`,
  on the start's IK branch).

A baseline produces 8 joint waypoints (8, 6) for a scene, or raises :class:`BaselineFailed` (for
example when IK of its Cartesian path fails): a failure counts as an unsuccessful scene in the tables.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from safety import EditMPError, InvalidInputError, Scene, UnreachableError, get_tool, ik, pose

__all__ = [
    "PROTOCOLS",
    "Baseline",
    "BaselineFailed",
    "Conditioning",
    "check_fit_demos",
    "check_protocol",
    "conditioning",
    "protocols_agree",
    "resample_waypoints",
    "task_rotation",
]

T = 8  # waypoints of a movement
#: the conditioning protocols: "via" gives the task's via-points, "paper" only start and target
PROTOCOLS = ("via", "paper")


class BaselineFailed(EditMPError):
    """A baseline could not produce a movement for a scene (the reason in words)."""


@dataclass(frozen=True)
class Conditioning:
    """The scene information a baseline is given.

    start_q, goal_q: (6,) [rad]; start_xyz, goal_xyz: (3,) TCP positions [m] in ``base``;
    rotation: (3, 3) the task's TCP orientation (for chair, the yaw-0 tool-down one; its yaw is free);
    tcp: (4, 4) the tool's TCP in tool0; via: tuple of (phase, xyz (3,)); via_q: the same via-points as
    joint configurations, tuple of (phase, q (6,)); obstacles: the scene's boxes; ve: (n_ve,) [m];
    protocol: the protocol it was made under (:data:`PROTOCOLS`).
    """

    task: str
    start_q: np.ndarray
    goal_q: np.ndarray
    start_xyz: np.ndarray
    goal_xyz: np.ndarray
    rotation: np.ndarray
    tcp: np.ndarray
    via: tuple
    via_q: tuple
    obstacles: tuple
    ve: np.ndarray
    protocol: str = "via"


def check_protocol(protocol, field: str = "protocol") -> str:
    """``protocol`` if it is one of :data:`PROTOCOLS`; else :class:`InvalidInputError` naming ``field``."""
    if not isinstance(protocol, str) or protocol not in PROTOCOLS:
        raise InvalidInputError(field, f"one of {list(PROTOCOLS)}", protocol)
    return protocol


def protocols_agree(task: str) -> bool:
    """Whether both protocols give a scene of ``task`` the same conditioning.

    True for the rectangle (its corner points are the task's target, given in both), False for
    avoid and chair (their via-points are given under "via" only).
    """
    if task not in ("rectangle", "avoid", "chair"):
        raise InvalidInputError("task", "rectangle, avoid or chair", task)
    return task == "rectangle"


def task_rotation(task: str) -> np.ndarray:
    """The TCP orientation (3, 3) the task holds (rectangle: the pen's; avoid, chair: tool down, yaw 0)."""
    if task == "rectangle":
        from editmp.tasks.rectangle import _pen_rotation

        return np.array(_pen_rotation())
    if task == "avoid":
        from editmp.tasks.avoid import _down

        return np.array(_down())
    if task == "chair":
        from editmp.tasks.chair import tool_down

        return tool_down(0.0)
    raise InvalidInputError("task", "rectangle, avoid or chair", task)


def _ik(rotation, xyz, seed, tcp, what: str) -> np.ndarray:
    try:
        return ik(pose(rotation, xyz), seed, tcp=tcp)
    except UnreachableError as e:
        raise BaselineFailed(f"IK of the {what} at {np.round(xyz, 4).tolist()} failed: {e}") from None


def conditioning(scene: Scene, seed: np.ndarray | None = None, protocol: str = "via") -> Conditioning:
    """The scene information of ``scene`` under ``protocol`` (see the module docstring).

    ``seed``: (8, 6) joint waypoints (the demonstrations' mean) whose waypoint nearest each phase
    seeds the IK of the goal and the via-points, so that they lie on the demonstrations' IK branch;
    default: the scene's start for every IK. ``protocol``: "via" (the task's via-points) or "paper"
    (none for avoid and chair; the rectangle's points in both). Start, goal, obstacles and ve are the
    same under both.

    Raises:
        InvalidInputError: not a Scene, a bad seed or protocol. BaselineFailed: an IK failed.
    """
    from editmp.tasks import get_task

    if not isinstance(scene, Scene):
        raise InvalidInputError("scene", "a Scene", type(scene).__name__)
    check_protocol(protocol)
    task = get_task(scene.task)
    start = np.asarray(scene.start, float)
    seed = np.tile(start, (T, 1)) if seed is None else np.asarray(seed, float)
    if seed.shape != (T, 6):
        raise InvalidInputError("seed", f"joint waypoints of shape ({T}, 6)", f"shape {seed.shape}")
    R, tcp = task_rotation(scene.task), np.asarray(get_tool(scene.tool).tcp, float)
    from safety import fk

    start_xyz = fk(start, tcp)[:3, 3]

    def seed_at(phase):
        return seed[int(round(phase * (T - 1)))]

    if scene.task == "rectangle":
        from editmp.tasks.rectangle import rectangle_points

        pts = rectangle_points(*task.request(scene))
        goal_xyz = pts[7]
        via = tuple((i / (T - 1), pts[i]) for i in range(1, T - 1))
        goal_q = _ik(R, goal_xyz, seed[-1], tcp, "goal")
    elif scene.task == "avoid":
        from editmp.tasks.avoid import A_Y, PLANE_Z

        lay = task.layout(scene)
        goal_xyz = np.array([lay.x_G, lay.y_G, PLANE_Z])
        via = ((0.5, np.array([0.5 * sum(lay.corridor), A_Y, PLANE_Z])),)
        goal_q = _ik(R, goal_xyz, seed[-1], tcp, "goal")
    else:  # chair
        lay = task.layout(scene)
        goal_xyz = np.asarray(lay.target, float)
        via = ((4 / (T - 1), np.asarray(lay.apex, float)),)
        try:
            goal_q = task.goal_configuration(scene)
        except UnreachableError as e:
            raise BaselineFailed(f"no goal configuration: {e}") from None
    if protocol == "paper" and not protocols_agree(scene.task):
        via = ()  # the paper's baselines get the start and the target only
    via_q = tuple((ph, _ik(R, xyz, seed_at(ph), tcp, "via-point")) for ph, xyz in via)
    return Conditioning(scene.task, start, np.asarray(goal_q, float), start_xyz, np.asarray(goal_xyz, float), R,
                        tcp, via, via_q, tuple(scene.obstacles), task.ve(scene), protocol)


def resample_waypoints(Y: np.ndarray, n: int = T) -> np.ndarray:
    """n waypoints (n, d) of a dense path Y (m, d) sampled uniformly in time (phase), ends kept."""
    Y = np.asarray(Y, float)
    if Y.ndim != 2 or len(Y) < 2:
        raise InvalidInputError("Y", "a dense path of shape (m >= 2, d)", f"shape {Y.shape}")
    s = np.linspace(0.0, 1.0, len(Y))
    q = np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(q, s, Y[:, j]) for j in range(Y.shape[1])], axis=1)


def check_fit_demos(demos, task: str | None = None) -> np.ndarray:
    """The joints (N, 8, 6) of a :class:`~editmp.demos.Demos` (or an array), checked; N >= 2."""
    joints = np.asarray(getattr(demos, "joints", demos), float)
    if joints.ndim != 3 or joints.shape[1:] != (T, 6) or len(joints) < 2:
        raise InvalidInputError("demos", f"at least 2 demonstrations of shape (N, {T}, 6)", f"shape {joints.shape}")
    if not np.all(np.isfinite(joints)):
        raise InvalidInputError("demos", "finite joint angles", "NaN or inf")
    dtask = getattr(demos, "task", None)
    if task is not None and dtask is not None and dtask != task:
        raise InvalidInputError("demos", f"demonstrations of task {task!r}", f"task {dtask!r}")
    return joints


class Baseline(ABC):
    """A movement primitive (or planner) of the comparison.

    ``fit(demos)`` learns from a demonstration file's :class:`~editmp.demos.Demos` (all of one task)
    and returns self; ``generate(scene)`` gives 8 joint waypoints (8, 6) [rad] for a scene of that task,
    or raises :class:`BaselineFailed`. ``name`` is the method's name in the tables.

    A method that takes the task's via-points (``takes_via``) has a ``protocol`` (:data:`PROTOCOLS`,
    a constructor argument) that says whether it is given them; :meth:`with_protocol` gives the same
    fitted method under another protocol where its fit does not depend on it (``fit_takes_via``
    False). A method that takes none gives the same movement under both protocols.
    """

    name: str = "baseline"
    task: str | None = None
    #: whether the movement depends on the protocol (the method takes the task's via-points under "via")
    takes_via: bool = False
    #: whether ``fit`` uses the protocol too (then it is fitted once per protocol)
    fit_takes_via: bool = False
    #: the protocol the method is given (:data:`PROTOCOLS`); None for a method that takes no via-points
    protocol: str | None = None

    def with_protocol(self, protocol: str) -> Baseline:
        """This fitted method under ``protocol``: itself where the protocol changes nothing (it takes no
        via-points, or it already has that protocol), else a shallow copy with ``protocol`` set.

        Raises:
            InvalidInputError: an unknown protocol, or another protocol than the one a method whose
                fit depends on it (``fit_takes_via``) was fitted with.
        """
        check_protocol(protocol)
        if not self.takes_via or protocol == self.protocol:
            return self
        if self.fit_takes_via and self.task is not None and not protocols_agree(self.task):
            raise InvalidInputError("protocol", f"{self.protocol!r}, the protocol {self.name} was fitted with "
                                    "(its fit depends on it: fit it again under the other)", protocol)
        import copy

        other = copy.copy(self)
        other.protocol = protocol
        return other

    @abstractmethod
    def fit(self, demos) -> Baseline:
        """Learn from demonstrations; returns self."""

    @abstractmethod
    def generate(self, scene: Scene) -> np.ndarray:
        """8 joint waypoints (8, 6) [rad] for ``scene``; raises BaselineFailed."""

    def _check_scene(self, scene: Scene) -> None:
        if not isinstance(scene, Scene):
            raise InvalidInputError("scene", "a Scene", type(scene).__name__)
        if self.task is None:
            raise BaselineFailed(f"{self.name} is not fitted: call fit(demos) first")
        if scene.task != self.task:
            raise InvalidInputError("scene.task", f"a scene of task {self.task!r} (what {self.name} learned)",
                                    scene.task)
