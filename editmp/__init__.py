"""EditMP: editable movement primitives for the UR5, learned from high-variance demonstrations.

Built so far: the world (robot, scenes, collision, in :mod:`safety`), the three tasks with
their scene samplers, movement variables and expert demonstrators, and demonstration files::

    import editmp
    scene = editmp.sample_scene("avoid", variance="high", seed=0)
    task = editmp.get_task("avoid")
    tau = task.demonstrate(scene, np.random.default_rng(0))       # (8, 6) joint waypoints
    demos, stats = editmp.generate_demos("avoid", 32, "high", seed=0)
    demos.save("demos.npz"); demos = editmp.load_demos("demos.npz")

The learned side: ``editmp.load_model("avoid")`` gives the shipped generator (``.sample(n)``,
``.decode(z)``); :mod:`editmp.train` trains one, :mod:`editmp.coverage` measures how much of a
demonstration set it regenerates.

Editing: ``editmp.edit(model, scene, mode="fast")`` adapts the learned movement to a scene
(:mod:`editmp.edit`; ``mode="paper"`` is the paper's Edit-net editing).

Tasks of your own: ``editmp.register_task("shelf", ShelfTask)`` (``docs/own_task.md``); the general
``reach`` task needs no code.

Planning: ``editmp.plan(scene)`` edits, nudges the waypoints for clearance (CasADi NLP), times
them (TOPPRA + jerk limiting) and certifies the samples; ``plan.to_urscript("prog.script")``.
"""

from __future__ import annotations

import numpy as np

from safety import (
    Box,
    CollisionChecker,
    DemoFileError,
    EditMPError,
    InvalidInputError,
    Scene,
    SceneError,
    UnreachableError,
)

from .demos import Demos, generate_demos, generate_demos_blocks, load_demos, save_demos
from .edit import EditConfig, EditResult, edit
from .plan import Plan, PlanConfig, PlanningError, plan, postprocess
from .model import EditMPModel, ModelFileError, load_model
from .tasks import ETA, TASKS, Task, TaskCapabilityError, TaskRegistrationError, get_task, register_task, task_names

__all__ = [
    "Box", "CollisionChecker", "DemoFileError", "EditMPError", "InvalidInputError", "Scene", "SceneError",
    "UnreachableError", "Demos", "generate_demos", "generate_demos_blocks", "load_demos", "save_demos", "ETA", "TASKS", "Task",
    "get_task", "register_task", "task_names", "TaskRegistrationError", "TaskCapabilityError", "sample_scene", "EditMPModel", "ModelFileError", "load_model", "edit", "EditConfig", "EditResult",
    "plan", "postprocess", "Plan", "PlanConfig", "PlanningError",
]


def sample_scene(task: str, variance: str = "high", seed: int | np.random.Generator | None = 0,
                 tool: str | None = None) -> Scene:
    """A scene of ``task`` drawn from its ``variance`` ("high" or "low") distribution (``tool``: for a
    task that takes any tool, such as ``reach``).

    Raises:
        TaskCapabilityError: the task gives no sampler.
    """
    return get_task(task, tool).sample_scene(variance, seed)


def _pad_the_heap() -> None:
    """glibc's ``mallopt(M_TOP_PAD, 64 MiB)``: the heap keeps up to 64 MiB of freed memory instead of
    handing it back after every large temporary array. Without it, a process that has not grown its
    heap before (one that never imported torch, as a planning process now is) pays page faults on
    each of numpy's large temporaries again: the certificate of 8 chair plans took 32.7 against 20.6 ms
    with the pad (``benchmarks/bench_speed.py``, its parts). Linux with glibc only; ``EDITMP_HEAP_PAD=0``
    leaves the allocator as it is."""
    import ctypes
    import os
    import sys

    if not sys.platform.startswith("linux") or os.environ.get("EDITMP_HEAP_PAD", "1").strip().lower() in (
            "0", "off", "no", "false"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-2, 64 << 20)  # M_TOP_PAD
    except (OSError, AttributeError):  # another libc: nothing to tune
        pass


def _preload() -> None:
    """Import what every ``plan()`` needs (CasADi, python-fcl, pinocchio, the numpy
    generator, the cache, and the standard modules a first plan would otherwise load: numpy's
    random and masked arrays, hashlib, the XML parser, the package metadata) with ``import
    editmp``, so that the first plan of a process costs what a later one does, not a second of
    imports; and the arm's collision bodies with each built-in tool's bodies and ``min_clearance``
    query, each shipped model and its latent bank, read from the on-disk cache (not where it is off
    or does not hold them: then they are built on first use).
    torch is not among them: planning decodes in numpy (:mod:`editmp.infer`), nor scipy.interpolate
    (the path's spline is postproc's own), nor
    toppra (the time law solves its stage problems in closed form, :mod:`postproc.topp`; toppra is
    imported only for ``TimeLawConfig(topp_solver="toppra")``).
    ``EDITMP_PRELOAD=0`` leaves them to the first call that needs them."""
    import os

    _pad_the_heap()
    if os.environ.get("EDITMP_PRELOAD", "1").strip().lower() in ("0", "off", "no", "false"):
        return
    import casadi  # noqa: F401
    import fcl  # noqa: F401
    import pinocchio  # noqa: F401

    import hashlib  # noqa: F401  (the cache's keys)
    import xml.etree.ElementTree  # noqa: F401  (the robot files)

    import numpy.ma  # noqa: F401  (np.unique's)
    import numpy.random  # noqa: F401

    import postproc  # noqa: F401
    from safety import cache

    from . import infer  # noqa: F401
    from .edit import _blas_controller

    cache.library_version()  # the package metadata, read once
    if cache.enabled():  # from the cache (built there on a machine's first run): the arm's collision
        # bodies, and each built-in tool's bodies and min_clearance query (a few ms in all)
        from safety.collision import _one_config_model, arm_bodies, robot_geometry
        from safety.tools import TOOLS

        arm_bodies()
        for tool in TOOLS:
            robot_geometry(tool)
            _one_config_model(tool)
        from .plan import _preload_models

        _preload_models()  # each shipped model and its latent bank (about 16 MB in all)
    _blas_controller()  # threadpoolctl's look at the loaded BLAS libraries (tens of ms), once


_preload()
