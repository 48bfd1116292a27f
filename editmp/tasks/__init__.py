"""The tasks (``docs/tasks.md``, ``docs/own_task.md``): ``rectangle``, ``avoid``, ``chair``, ``reach``,
and any task registered with :func:`register_task` or installed under the entry-point group
``editmp.tasks``.

    >>> import editmp
    >>> editmp.register_task("shelf", ShelfTask)     # a Task subclass, instance or factory
    >>> editmp.get_task("shelf"), editmp.task_names()

A registered name is a task for every part of the library: scenes that carry it load
(:class:`safety.Scene`), ``editmp train/edit/plan/coverage/demos --task`` accept it, its models
load. Entry points: in a package's ``pyproject.toml``::

    [project.entry-points."editmp.tasks"]
    shelf = "my_package.shelf:ShelfTask"

are looked up when a name is not known yet (and when :func:`task_names` lists them).
"""

from __future__ import annotations

import importlib
import inspect
import re

from safety import TOOLS, InvalidInputError
from safety import scene as _scene

from .base import (ETA, T_WAYPOINTS, VARIANCES, DemoFailed, SuccessReport, Task, TaskCapabilityError,
                   dense_path, dense_path_torch)

__all__ = ["get_task", "is_task", "register_task", "unregister_task", "task_names", "TaskRegistrationError", "TASKS",
           "ENTRY_POINT_GROUP", "Task", "SuccessReport", "DemoFailed", "TaskCapabilityError", "ETA", "T_WAYPOINTS",
           "VARIANCES", "dense_path", "dense_path_torch"]

ENTRY_POINT_GROUP = "editmp.tasks"
#: the library's own tasks: name -> (module, class)
_BUILTIN = {"rectangle": ("rectangle", "RectangleTask"), "avoid": ("avoid", "AvoidTask"),
            "chair": ("chair", "ChairTask"), "reach": ("reach", "ReachTask")}
_REGISTERED: dict[str, Task] = {}  # name -> the registered instance
_TASKS: dict[tuple[str, str | None], Task] = {}  # (name, tool) -> instance
_ENTRY_POINTS_SEEN = False
_BROKEN: dict = {}  # installed tasks that failed to load: name -> why
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_.-]{0,63}$")
_PATH_KINDS = ("fixed", "planar", "joint")

#: the paper's three tasks, which ship a trained model and an example scene
TASKS = ("rectangle", "avoid", "chair")


class TaskRegistrationError(InvalidInputError):
    """A task cannot be registered: a bad or taken name, not a Task, missing methods, attributes
    that break the contract (``field``, ``expected``, ``got`` name which)."""


def task_names() -> tuple[str, ...]:
    """Every task name: the library's, then the registered and installed ones (entry points; one that
    fails to load is left out with a warning, and :func:`get_task` of it raises why)."""
    _load_entry_points()
    return tuple(_BUILTIN) + tuple(n for n in _REGISTERED if n not in _BUILTIN)


def is_task(name) -> bool:
    """Whether ``name`` is a task: the library's and registered ones without a look at the installed
    packages (their entry points are read only for another name, and only once)."""
    return isinstance(name, str) and (name in _BUILTIN or name in _REGISTERED or _resolve(name))


def get_task(name: str, tool: str | None = None) -> Task:
    """The task called ``name``; its module is imported on first use. ``tool``: for a task that
    takes any tool (``reach``), the instance bound to that tool (:meth:`Task.for_tool`; None: the
    task's default tool); other tasks ignore it.

    Raises:
        InvalidInputError: an unknown name (the known ones listed), or an unknown tool.
    """
    key = (name, tool)
    if key in _TASKS:
        return _TASKS[key]
    if not is_task(name):
        if name in _BROKEN:
            raise _BROKEN[name]
        raise InvalidInputError("task", f"one of {list(task_names())} (a task of your own: editmp.register_task)",
                                name)
    base = _TASKS.get((name, None))
    if base is None:
        if name in _BUILTIN:
            mod, cls = _BUILTIN[name]
            base = getattr(importlib.import_module(f"{__name__}.{mod}"), cls)()
        else:
            base = _REGISTERED[name]
        _TASKS[(name, None)] = base
    _TASKS[key] = base.for_tool(tool)
    return _TASKS[key]


def register_task(name: str, task, *, replace: bool = False) -> Task:
    """Make ``task`` the task called ``name`` for the whole library (see the module docstring).

    Args:
        name: letters, digits, ``_ . -``, starting with a letter; not one of the library's tasks.
        task: a :class:`Task` subclass (instantiated without arguments), an instance, or a factory
            (a callable without arguments that returns an instance).
        replace: allow replacing a task registered earlier under ``name`` (never a library task).

    Returns:
        The registered instance.

    Raises:
        TaskRegistrationError: a bad or taken name, not a Task, abstract methods left unimplemented
            (named), a ``name`` attribute other than ``name``, an unknown tool, empty variable
            names, an unknown path kind, a shortened transit without ``exact_approach``, a planar
            law without ``planar_frame``.
    """
    if not isinstance(name, str) or not _NAME.match(name):
        raise TaskRegistrationError("name", "a task name of letters, digits, '_', '.', '-', starting with a letter "
                                            "(at most 64 characters)", name)
    if name in _BUILTIN:
        raise TaskRegistrationError("name", f"a name other than the library's tasks {list(_BUILTIN)}", name)
    if name in _REGISTERED and not replace:
        raise TaskRegistrationError("name", f"a name not taken ({name!r} is registered already; replace=True "
                                            f"replaces it)", name)
    inst = _instantiate(name, task)
    _validate(name, inst)
    unregister_task(name)
    _REGISTERED[name] = inst
    _TASKS[(name, None)] = inst
    _scene.register_task_name(name)
    return inst


def unregister_task(name: str) -> None:
    """Forget a registered task (scenes and models of it no longer load). The library's stay.

    Raises:
        TaskRegistrationError: the name of one of the library's tasks.
    """
    if name in _BUILTIN:
        raise TaskRegistrationError("name", "a registered task (the library's own cannot be removed)", name)
    _REGISTERED.pop(name, None)
    for key in [k for k in _TASKS if k[0] == name]:
        del _TASKS[key]
    _scene.unregister_task_name(name)


# ----------------------------------------------------------------------------------------- helpers
def _missing(cls) -> list[str]:
    return sorted(getattr(cls, "__abstractmethods__", ()) or ())


def _instantiate(name: str, task) -> Task:
    what = "a Task subclass, a Task instance or a factory that returns one (editmp.Task)"
    if isinstance(task, Task):
        inst = task
    elif inspect.isclass(task):
        if not issubclass(task, Task):
            raise TaskRegistrationError("task", what, f"class {task.__name__}")
        missing = _missing(task)
        if missing:
            raise TaskRegistrationError("task", f"a Task that implements every method of the contract; "
                                                f"{task.__name__} lacks {missing}", missing)
        try:
            inst = task()
        except TypeError as e:
            raise TaskRegistrationError("task", "a Task subclass that is built without arguments (else pass an "
                                                "instance or a factory)", str(e)) from None
    elif callable(task):
        inst = task()
        if not isinstance(inst, Task):
            raise TaskRegistrationError("task", f"{what}; the factory returned", type(inst).__name__)
    else:
        raise TaskRegistrationError("task", what, type(task).__name__)
    missing = _missing(type(inst))
    if missing:  # pragma: no cover - an ABC instance cannot exist without its methods
        raise TaskRegistrationError("task", "every method of the contract", missing)
    if getattr(inst, "name", None) is None:
        inst.name = name
    return inst


def _validate(name: str, t: Task) -> None:
    cls = type(t)
    if t.name != name:
        raise TaskRegistrationError("task.name", f"{name!r} (the name it is registered under)", t.name)
    tool = getattr(t, "tool", None)
    if tool not in TOOLS:
        raise TaskRegistrationError("task.tool", f"one of {sorted(TOOLS)}", tool)
    for attr in ("ve_names", "vm_names", "err_names"):
        v = getattr(t, attr, None)
        if not isinstance(v, (tuple, list)) or not v or not all(isinstance(x, str) and x for x in v):
            raise TaskRegistrationError(f"task.{attr}", "a non-empty tuple of names", v)
    params = getattr(t, "scene_params", None)
    if not isinstance(params, (tuple, list)) or not all(isinstance(x, str) for x in params):
        raise TaskRegistrationError("task.scene_params", "a tuple of parameter names", params)
    if t.path_kind not in _PATH_KINDS:
        raise TaskRegistrationError("task.path_kind", f"one of {list(_PATH_KINDS)}", t.path_kind)
    m = t.transit_length()
    if isinstance(m, bool) or not isinstance(m, int) or not 2 <= m <= T_WAYPOINTS:
        raise TaskRegistrationError("task.transit_length()", f"an integer in [2, {T_WAYPOINTS}]", m)
    if t.path_kind == "joint" and m < T_WAYPOINTS and cls.exact_approach is Task.exact_approach:
        raise TaskRegistrationError("task.exact_approach", f"a method (the task nudges {m} of {T_WAYPOINTS} "
                                                           f"waypoints: the rest come from it)", "the default")
    if t.path_kind == "planar" and cls.planar_frame is Task.planar_frame:
        raise TaskRegistrationError("task.planar_frame", "a method (a planar path law needs its plane)",
                                    "the default")
    c, lam = t.edit_candidates, t.edit_lam0
    if isinstance(c, bool) or not isinstance(c, int) or c < 1:
        raise TaskRegistrationError("task.edit_candidates", "an integer >= 1", c)
    if not (isinstance(lam, (int, float)) and lam > 0):
        raise TaskRegistrationError("task.edit_lam0", "a number > 0", lam)


def _entry_points():
    from importlib.metadata import entry_points

    return list(entry_points(group=ENTRY_POINT_GROUP))


def _load_entry_point(ep) -> None:
    try:
        obj = ep.load()
    except Exception as e:  # an installed plugin that does not import
        raise TaskRegistrationError(f"entry point {ENTRY_POINT_GROUP}:{ep.name}", f"an importable task ({ep.value})",
                                    f"{type(e).__name__}: {e}") from None
    register_task(ep.name, obj, replace=True)


def _load_entry_points() -> None:
    global _ENTRY_POINTS_SEEN
    if _ENTRY_POINTS_SEEN:
        return
    _ENTRY_POINTS_SEEN = True
    for ep in _entry_points():
        if ep.name not in _BUILTIN and ep.name not in _REGISTERED:
            try:
                _load_entry_point(ep)
            except TaskRegistrationError as e:  # one broken plugin does not take every command down
                import warnings

                _BROKEN[ep.name] = e
                warnings.warn(f"editmp: installed task {ep.name!r} not loaded: {e}", RuntimeWarning, stacklevel=2)


def _resolve(name: str) -> bool:
    """Whether ``name`` is (now) a registered task, after looking at the installed entry points."""
    if name in _REGISTERED:
        return True
    if _ENTRY_POINTS_SEEN:
        return False
    for ep in _entry_points():
        if ep.name == name:
            _load_entry_point(ep)
            return True
    return False


_scene.set_task_resolver(_resolve)
