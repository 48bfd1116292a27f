"""The three tasks (``docs/tasks.md``): ``rectangle``, ``avoid``, ``chair``."""

from __future__ import annotations

from safety import InvalidInputError

from .base import ETA, T_WAYPOINTS, VARIANCES, DemoFailed, SuccessReport, Task, dense_path, dense_path_torch

__all__ = ["get_task", "TASKS", "Task", "SuccessReport", "DemoFailed", "ETA", "T_WAYPOINTS", "VARIANCES",
           "dense_path", "dense_path_torch"]

_MODULES = {"rectangle": ("rectangle", "RectangleTask"), "avoid": ("avoid", "AvoidTask"), "chair": ("chair", "ChairTask")}
_TASKS: dict[str, Task] = {}


def get_task(name: str) -> Task:
    """The task called ``name`` ("rectangle", "avoid" or "chair"); its module is imported on first use."""
    if name not in _MODULES:
        raise InvalidInputError("task", f"one of {sorted(_MODULES)}", name)
    if name not in _TASKS:
        import importlib

        mod, cls = _MODULES[name]
        _TASKS[name] = getattr(importlib.import_module(f"{__name__}.{mod}"), cls)()
    return _TASKS[name]


TASKS = tuple(_MODULES)
