"""Baselines of the paper's comparison (Tables I and II), all behind :class:`Baseline`.

    from editmp.baselines import KMPBaseline
    tau = KMPBaseline().fit(demos).generate(scene)    # (8, 6) joint waypoints [rad]

Methods (each module imported on first use): ``ProMPBaseline``, ``DMPBaseline``,
``AdaptProMPBaseline`` (:mod:`.promp`), ``KMPBaseline`` (:mod:`.kmp`), ``GAMPBaseline`` and
``GAMPConfig`` (:mod:`.gamp`), ``RRTConnectBaseline`` (:mod:`.rrt`), and EditMP itself behind the
same interface, ``EditMPMethod`` (:mod:`.editmp_method`). See :mod:`editmp.baselines.base` for the
scene information every method is given and its two protocols (``PROTOCOLS``: "via" gives the
task's via-points, "paper" only start and target); ``METHODS`` maps the tables' names to the classes.
"""

from importlib import import_module

from .base import (
    PROTOCOLS,
    Baseline,
    BaselineFailed,
    Conditioning,
    check_fit_demos,
    check_protocol,
    conditioning,
    protocols_agree,
    resample_waypoints,
    task_rotation,
)

_LAZY = {
    "ProMPBaseline": "promp", "DMPBaseline": "promp", "AdaptProMPBaseline": "promp", "KMPBaseline": "kmp",
    "GAMPBaseline": "gamp", "GAMPConfig": "gamp", "RRTConnectBaseline": "rrt", "EditMPMethod": "editmp_method",
}
#: the tables' method names -> class names
METHODS = {"EditMP": "EditMPMethod", "ProMP": "ProMPBaseline", "DMP": "DMPBaseline",
           "AdaptProMP": "AdaptProMPBaseline", "KMP": "KMPBaseline", "GAMP": "GAMPBaseline",
           "RRTConnect": "RRTConnectBaseline"}

__all__ = ["METHODS", "PROTOCOLS", "Baseline", "BaselineFailed", "Conditioning", "check_fit_demos",  # noqa: RUF022
           "check_protocol", "conditioning", "protocols_agree", "resample_waypoints", "task_rotation", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
