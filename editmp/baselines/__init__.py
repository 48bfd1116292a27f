"""Baselines of the paper's comparison (Tables I and II), all behind :class:`Baseline`.

See :mod:`editmp.baselines.base` for the scene information every method is given.
"""

from .base import (
           Baseline,
           BaselineFailed,
           Conditioning,
           check_fit_demos,
           conditioning,
           resample_waypoints,
           task_rotation,
)

__all__ = [
           "Baseline",
           "BaselineFailed",
           "Conditioning",
           "check_fit_demos",
           "conditioning",
           "resample_waypoints",
           "task_rotation",
]
