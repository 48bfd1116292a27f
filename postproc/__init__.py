"""postproc: from coarse waypoints to an executable UR5 trajectory.

The stages after editing, each its own module:

- :mod:`postproc.path`: the cubic-spline path q(s) through the waypoints, the one geometry every
  stage shares (:class:`JointPath`).
- :mod:`postproc.taskpath`: a task's path law (straight TCP strokes with stops or blends, joint
  transits) realised as a dense joint path by IK (:func:`realise` -> :class:`TaskPath`), and the
  checks the certificate holds every sample to.
- :mod:`postproc.nlp`: the clearance NLP (CasADi) that nudges joint waypoints for clearance.
- :mod:`postproc.planar`: the clearance nudge of a TCP polyline in a plane (a QP through CasADi).
- :mod:`postproc.timing`: the time law along q(s): TOPPRA (velocity, acceleration), jerk limiting
  along s, verified at the controller's rate (:func:`time_law` -> :class:`Trajectory`; CB3 125 Hz,
  e-Series 500 Hz). Failures raise :class:`TimingError`.
- :mod:`postproc.export`: a compact URScript program (piecewise polynomials, ``servoj``), CSV and
  JSON of the samples (:func:`to_urscript`, :func:`read_urscript`, :func:`to_csv`, :func:`to_json`).

The certificate of the final samples is :func:`safety.certify` (it takes plain arrays).

    >>> from postproc import JointPath, time_law, to_urscript
    >>> from safety import load_ur5, CollisionChecker, certify
    >>> traj = time_law(JointPath(waypoints), load_ur5().limits, controller="cb3")
    >>> cert = certify(traj.t, traj.q, traj.limits, CollisionChecker(scene), start=waypoints[0], goal=waypoints[-1])
    >>> to_urscript(traj, "move.script", header={"certificate": cert.figures()})
"""

from .export import ExportError, UrscriptProgram, read_urscript, to_csv, to_json, to_urscript
from .nlp import ClearanceNLP, NudgeResult, NudgeSpec, OrientationHold, Plane, build_clearance_nlp, certify_path, nudge
from .path import JointPath, path_knots
from .planar import PlanarResult, nudge_polyline
from .taskpath import Check, Joint, Line, PathLaw, PathLawError, TaskPath, realise
from .timing import (
    CONTROLLER_PERIODS,
    TimeLawConfig,
    TimeLawInfo,
    TimingError,
    Trajectory,
    controller_period,
    finite_differences,
    time_law,
)

__all__ = [
    "CONTROLLER_PERIODS",
    "Check",
    "Joint",
    "Line",
    "PathLaw",
    "PathLawError",
    "PlanarResult",
    "TaskPath",
    "nudge_polyline",
    "realise",
    "ClearanceNLP",
    "ExportError",
    "JointPath",
    "NudgeResult",
    "NudgeSpec",
    "OrientationHold",
    "Plane",
    "TimeLawConfig",
    "TimeLawInfo",
    "TimingError",
    "Trajectory",
    "UrscriptProgram",
    "build_clearance_nlp",
    "certify_path",
    "controller_period",
    "finite_differences",
    "nudge",
    "path_knots",
    "read_urscript",
    "time_law",
    "to_csv",
    "to_json",
    "to_urscript",
]
