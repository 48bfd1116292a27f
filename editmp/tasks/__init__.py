"""The three tasks of ``../shared/TASKS.md``: ``rectangle``, ``avoid``, ``chair``."""

from __future__ import annotations

from safety import InvalidInputError

from .base import ETA, T_WAYPOINTS, VARIANCES, DemoFailed, SuccessReport, Task, dense_path, dense_path_torch

__all__ = ["get_task", "TASKS", "Task", "SuccessReport", "DemoFailed", "ETA", "T_WAYPOINTS", "VARIANCES",
           "dense_path", "dense_path_torch"]

_TASKS: dict[str, Task] = {}


def _registry() -> dict[str, Task]:
    if not _TASKS:
        from .avoid import AvoidTask
        from .chair import ChairTask
        from .rectangle import RectangleTask

        for t in (RectangleTask(), AvoidTask(), ChairTask()):
            _TASKS[t.name] = t
    return _TASKS


def get_task(name: str) -> Task:
    """The task called ``name`` ("rectangle", "avoid" or "chair")."""
    reg = _registry()
    if name not in reg:
        raise InvalidInputError("task", f"one of {sorted(reg)}", name)
    return reg[name]


TASKS = ("rectangle", "avoid", "chair")
