"""EditMP behind the same :class:`~editmp.baselines.Baseline` interface as the baselines.

``EditMPMethod(model)`` wraps a trained generator; ``EditMPMethod().fit(demos, minutes=...)`` trains
one (:func:`editmp.train.train`). ``generate(scene)`` is :func:`editmp.edit` (fast mode by default)
and returns its waypoints as generated; an edit that does not reach eta still returns its waypoints
(the raw success check judges them), as the baselines return theirs. ``plan(scene)`` is
:func:`editmp.plan`, the certified pipeline (editing with its own retry from a second latent bank,
the NLP, the time law, the certificate).
"""

from __future__ import annotations

import numpy as np

from safety import InvalidInputError, Scene

from .base import Baseline, check_fit_demos

__all__ = ["EditMPMethod"]


class EditMPMethod(Baseline):
    """EditMP: edit the latent code of a trained generator towards the scene's ve."""

    name = "EditMP"

    def __init__(self, model=None, mode: str = "fast", edit_config=None):
        if mode not in ("fast", "paper"):
            raise InvalidInputError("mode", "'fast' or 'paper'", mode)
        self.mode, self.edit_config = mode, edit_config
        self.model = None
        if model is not None:
            self._set_model(model)

    def _set_model(self, model) -> None:
        from editmp.model import EditMPModel, load_model

        self.model = model if isinstance(model, EditMPModel) else load_model(model)
        self.task = self.model.task

    def fit(self, demos, out=None, minutes: float | None = None, steps: int | None = None, seed: int = 0,
            threads: int | None = 1, **train_kw) -> EditMPMethod:
        """Train a generator on ``demos`` (a Demos with scenes); ``out`` the model file (optional)."""
        from editmp.directions import latent_directions
        from editmp.train import train

        joints = check_fit_demos(demos)
        task = getattr(demos, "task", None)
        if task is None:
            raise InvalidInputError("demos", "demonstrations with their scenes (a task)", "joints only")
        if minutes is None and steps is None:
            raise InvalidInputError("minutes/steps", "a training budget (minutes or steps)", "neither")
        res = train(joints, task, out=out, minutes=minutes, steps=steps, seed=seed, threads=threads, **train_kw)
        res.model.directions = latent_directions(res.model, n=10000, seed=seed)
        if out is not None:
            res.model.save(out)  # again, with the directions (atomic)
        self._set_model(res.model)
        self.train_result = res
        return self

    def generate(self, scene: Scene) -> np.ndarray:
        from editmp.edit import edit

        self._check_scene(scene)
        return np.array(edit(self.model, scene, mode=self.mode, config=self.edit_config).waypoints, float)

    def plan(self, scene: Scene, config=None):
        """The certified pipeline :func:`editmp.plan` with this model."""
        from editmp.plan import PlanConfig, plan

        self._check_scene(scene)
        cfg = config or PlanConfig(mode=self.mode, edit=self.edit_config)
        return plan(scene, self.model, cfg)
