"""Scenes: a task, a start configuration, a target, box obstacles, a tool and task parameters.

JSON form::

    {"task": "avoid", "start": [6 joint angles], "target": [x, y, z],
     "obstacles": [{"name": "A", "center": [x, y, z], "size": [sx, sy, sz], "rpy": [r, p, y]}],
     "tool": "gripper_cube", "params": {"W": 0.05, ...}}

Everything in the task frame ``base``, SI units. Validation happens at the boundary
(:meth:`Scene.from_dict`, the constructor): a :class:`~safety.errors.SceneError` names the field,
what was expected and what came. The table (top at z = 0) is implicit: it is part of every world.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import SceneError
from .tools import TOOLS

__all__ = ["Box", "Scene", "TASK_NAMES", "task_names", "register_task_name", "unregister_task_name",
           "set_task_resolver", "rpy_to_matrix", "atomic_write", "atomic_write_text", "atomic_replace"]

#: the library's own tasks (the paper's three and the general ``reach``)
TASK_NAMES = ("rectangle", "avoid", "chair", "reach")
#: task names registered from outside the library (``editmp.register_task`` fills this; safety
#: itself knows nothing of what a task is beyond its name)
_REGISTERED: dict[str, None] = {}
#: called with a name that is not known yet; returns whether it made it known (``editmp`` sets it to
#: its entry-point lookup, so that a scene file of an installed task loads before its module is imported)
_RESOLVER = None


def task_names() -> tuple[str, ...]:
    """The task names a scene may carry: :data:`TASK_NAMES`, then the registered ones, in order."""
    return TASK_NAMES + tuple(_REGISTERED)


def register_task_name(name: str) -> None:
    """Let scenes name the task ``name`` (a task registered outside the library).

    Raises:
        InvalidInputError: a name that is not a non-empty string.
    """
    from .errors import InvalidInputError

    if not isinstance(name, str) or not name:
        raise InvalidInputError("task name", "a non-empty string", name)
    if name not in TASK_NAMES:
        _REGISTERED[name] = None


def unregister_task_name(name: str) -> None:
    """Forget a registered task name (the library's own stay)."""
    _REGISTERED.pop(name, None)


def set_task_resolver(resolver) -> None:
    """``resolver(name) -> bool`` is asked about a task name a scene carries that is not known yet."""
    global _RESOLVER
    _RESOLVER = resolver


def _known_task(name) -> bool:
    if not isinstance(name, str):
        return False
    if name in TASK_NAMES or name in _REGISTERED:
        return True
    return bool(_RESOLVER is not None and _RESOLVER(name) and name in _REGISTERED)
_KNOWN_KEYS = {"task", "start", "target", "obstacles", "tool", "params"}


def rpy_to_matrix(rpy) -> np.ndarray:
    """Rotation matrix of roll-pitch-yaw angles (URDF convention: R = Rz(y) Ry(p) Rx(r))."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def _vector(field_name: str, value: Any, n: int, positive: bool = False) -> np.ndarray:
    if isinstance(value, (str, bytes)) or value is None:
        raise SceneError(field_name, f"a list of {n} numbers", value)
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise SceneError(field_name, f"a list of {n} numbers", value) from None
    if arr.shape != (n,):
        raise SceneError(field_name, f"a list of {n} numbers", value)
    if not np.all(np.isfinite(arr)):
        raise SceneError(field_name, "finite numbers (no NaN or inf)", value)
    if positive and np.any(arr <= 0):
        raise SceneError(field_name, "sizes > 0", value)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Box:
    """A box obstacle: centre [m], full size [m] and orientation (roll, pitch, yaw) [rad] in ``base``."""

    name: str
    center: np.ndarray
    size: np.ndarray
    rpy: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        object.__setattr__(self, "center", _vector(f"obstacle {self.name!r}.center", self.center, 3))
        object.__setattr__(self, "size", _vector(f"obstacle {self.name!r}.size", self.size, 3, positive=True))
        object.__setattr__(self, "rpy", _vector(f"obstacle {self.name!r}.rpy", self.rpy, 3))

    @property
    def rotation(self) -> np.ndarray:
        return rpy_to_matrix(self.rpy)

    @property
    def transform(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.center
        return T

    def __eq__(self, other) -> bool:
        return isinstance(other, Box) and self.to_dict() == other.to_dict()

    __hash__ = None

    def to_dict(self) -> dict:
        return {"name": self.name, "center": self.center.tolist(), "size": self.size.tolist(), "rpy": self.rpy.tolist()}


@dataclass(frozen=True, eq=False)
class Scene:
    """A task scene. Arrays are read-only.

    Attributes:
        task: One of :func:`task_names` (the library's :data:`TASK_NAMES` and the registered ones).
        start: Start configuration, shape (6,) [rad].
        target: TCP goal position in ``base``, shape (3,) [m].
        obstacles: Box obstacles besides the table.
        tool: Name of the tool (see :mod:`safety.tools`).
        params: Task parameters (floats), such as W, L, gap for ``avoid``.
    """

    task: str
    start: np.ndarray
    target: np.ndarray
    obstacles: tuple[Box, ...] = ()
    tool: str = "none"
    params: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict, compare=False)  # unknown JSON fields, kept on round trip

    def __post_init__(self):
        if not _known_task(self.task):
            raise SceneError("task", f"one of {list(task_names())} (a task of your own: register it first, "
                                     f"editmp.register_task)", self.task)
        object.__setattr__(self, "start", _vector("start", self.start, 6))
        if np.any(np.abs(self.start) > 2 * np.pi + 1e-9):
            raise SceneError("start", "joint angles within [-2 pi, 2 pi] rad", self.start.tolist())
        object.__setattr__(self, "target", _vector("target", self.target, 3))
        if self.tool not in TOOLS:
            raise SceneError("tool", f"one of {sorted(TOOLS)}", self.tool)
        obstacles = tuple(self.obstacles)
        for i, ob in enumerate(obstacles):
            if not isinstance(ob, Box):
                raise SceneError(f"obstacles[{i}]", "a Box", type(ob).__name__)
        names = [ob.name for ob in obstacles]
        if len(set(names)) != len(names):
            raise SceneError("obstacles", "unique obstacle names", names)
        object.__setattr__(self, "obstacles", obstacles)
        if not isinstance(self.params, dict):
            raise SceneError("params", "an object of name: number", self.params)
        clean = {}
        for k, v in self.params.items():
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
                raise SceneError(f"params.{k}", "a finite number", v)
            clean[str(k)] = int(v) if isinstance(v, (int, np.integer)) else float(v)
        object.__setattr__(self, "params", clean)

    # ------------------------------------------------------------------ I/O
    @classmethod
    def from_dict(cls, d: Any) -> "Scene":
        """Build and validate a scene from its JSON object."""
        if not isinstance(d, dict):
            raise SceneError("scene", "a JSON object", type(d).__name__)
        for key in ("task", "start", "target"):
            if key not in d:
                raise SceneError(key, "a value (required field)", "nothing")
        obstacles = d.get("obstacles", [])
        if not isinstance(obstacles, list):
            raise SceneError("obstacles", "a list of boxes", obstacles)
        boxes = []
        for i, ob in enumerate(obstacles):
            if not isinstance(ob, dict):
                raise SceneError(f"obstacles[{i}]", "an object with center and size", ob)
            for key in ("center", "size"):
                if key not in ob:
                    raise SceneError(f"obstacles[{i}].{key}", "a list of 3 numbers (required)", "nothing")
            name = ob.get("name", f"box{i}")
            if not isinstance(name, str):
                raise SceneError(f"obstacles[{i}].name", "a string", name)
            for key in ("center", "size", "rpy"):
                if key in ob:
                    _vector(f"obstacles[{i}].{key}", ob[key], 3, positive=(key == "size"))
            boxes.append(Box(name, ob["center"], ob["size"], ob.get("rpy", [0.0, 0.0, 0.0])))
        tool = d.get("tool", "none")
        if not isinstance(tool, str):
            raise SceneError("tool", "a string", tool)
        extra = {k: v for k, v in d.items() if k not in _KNOWN_KEYS}
        return cls(d["task"], d["start"], d["target"], tuple(boxes), tool, d.get("params", {}) or {}, extra)

    @classmethod
    def from_json(cls, source: str | os.PathLike) -> "Scene":
        """Read a scene from a JSON file path, or from a JSON string that starts with ``{``."""
        text = str(source)
        if not text.lstrip().startswith("{"):
            path = Path(source)
            if not path.is_file():
                raise SceneError("path", "an existing scene JSON file", str(path))
            text = path.read_text()
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise SceneError("scene", "valid JSON", f"{e.msg} at line {e.lineno} column {e.colno}") from None
        return cls.from_dict(d)

    def __eq__(self, other) -> bool:
        return isinstance(other, Scene) and self.to_dict() == other.to_dict()

    __hash__ = None

    def to_dict(self) -> dict:
        d = {
            "task": self.task,
            "start": self.start.tolist(),
            "target": self.target.tolist(),
            "obstacles": [ob.to_dict() for ob in self.obstacles],
            "tool": self.tool,
            "params": dict(self.params),
        }
        d.update(self.extra)
        return d

    def to_json(self, path: str | os.PathLike | None = None) -> str:
        """The scene as JSON text; written atomically to ``path`` when given."""
        text = json.dumps(self.to_dict(), indent=1)
        if path is not None:
            atomic_write_text(path, text)
        return text

    def obstacle(self, name: str) -> Box:
        for ob in self.obstacles:
            if ob.name == name:
                return ob
        raise SceneError("obstacle", f"one of {[o.name for o in self.obstacles]}", name)


def _umask_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_replace(tmp: str | os.PathLike, path: str | os.PathLike) -> None:
    """Move a finished temporary file onto ``path`` with the permissions of a normally created file."""
    os.chmod(tmp, _umask_mode())
    os.replace(tmp, path)


def atomic_write(path: str | os.PathLike, write, suffix: str = ".tmp") -> Path:
    """Write a file through ``write(tmp_path)`` into a temporary file beside ``path``, then rename it.

    A failed or interrupted write never replaces a good file (the temporary one is removed).
    ``suffix`` is the temporary file's ending (some writers insist on theirs, e.g. ``.npz``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=suffix)
    os.close(fd)
    try:
        write(tmp)
        atomic_replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_write`)."""
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))
