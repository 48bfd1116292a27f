"""The task interface: the contract a task keeps with the library (``docs/own_task.md``).

A task says what a scene asks for and how a movement is judged in it. The library's tasks
(``rectangle``, ``avoid``, ``chair``, ``reach``) and a user's own (:func:`editmp.register_task`)
are subclasses of :class:`Task`; the library never asks a task for more than this contract.

Shapes: a movement ``tau`` is (8, 6) joint angles [rad]; batched (B, 8, 6). Positions are of the
tool's TCP in the frame ``base`` [m].

**Must give** (abstract: a subclass without one cannot be instantiated or registered):

==========================================  =====================================================
``name``, ``tool``                          the task's name (what scenes carry) and its tool (one of
                                            :data:`safety.TOOLS`; ``any_tool = True``: any, bound
                                            per scene or model by :meth:`Task.for_tool`)
``ve_names``, ``vm_names``, ``err_names``   names of ve, vm and of the editing error's entries
``ve(scene)``                               environment variables (n_ve,) [m]: what the scene asks
``vm(tau, scene)``, ``vm_torch``            movement variables (..., n_vm): the same measured on a
                                            movement (numpy; differentiable torch)
``features(tau)``, ``features_torch``       TCP features (..., k, 3) [m] the editing error needs
``error_from_features(F, ve)``              the editing error (..., n_err) [m] from features and ve
                                            (numpy or torch in, the same kind out); editing is done
                                            when every entry is within eta = 5 mm
``success(tau, scene, checker)``            the raw success check (:class:`SuccessReport`)
``final_checks(q, waypoints, scene)``       the task's criteria on a post-processed trajectory's
                                            samples (besides the certificate's limits and clearance)
==========================================  =====================================================

**Has a default that a task overrides where its geometry asks** (what the library does with it):

- ``edit_error``, ``edit_error_torch``: ``error_from_features(features(tau), ve(scene))``.
- ``scene_params`` and :meth:`Task.check_scene`: the names a scene's ``params`` may hold and the
  validation of a scene (task name, tool, parameter names; a task adds its values and geometry,
  raising :class:`~safety.SceneError` naming the field). ``plan()`` calls it in its first stage.
- ``nudge_spec(scene)``: what the clearance nudge keeps (:class:`postproc.nlp.NudgeSpec`; default:
  the last TCP within 5 mm of the target, 10 mm clearance); its margin is the certified clearance.
- ``path_kind``, ``law_waypoints``, ``path_law``: the path law (:mod:`postproc.taskpath`); the
  default is a joint spline through the 8 waypoints, nudged by the clearance NLP ("joint"). A task
  with a fixed end piece (a straight approach) nudges only the first :meth:`transit_length`
  waypoints and gives :meth:`exact_approach`; "planar" tasks give :meth:`planar_frame`.
- ``precheck``: cheap kinematic checks that rule out editing candidates before ``success`` (default:
  none, ``success`` decides); ``shape_residual``, ``shape_ok``: extra shape residuals fast editing
  drives (default: none); ``vm_target``: vm that fulfils ve (default vm = ve; paper-mode editing).

**May give** (the library says so with a typed error where it needs one that is absent):

- ``sample_scene(variance, rng)``: a scene distribution; needed by ``generate_demos`` (``editmp
  demos``), ``editmp.sample_scene`` and the latent directions' reference scene (else a scene from
  the demonstrations is used).
- ``demonstrate_info(scene, rng, checker)``: an expert demonstrator; needed by ``generate_demos``.
- ``score_lower_bound``: a cheap bound that lets fast editing skip most of its latent bank.
- ``invariant_residual_torch``: what every movement keeps (training's ``w_task``); ``scene_of``.

:meth:`Task.provides` tells which optional parts a task gives.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from safety import (CollisionChecker, EditMPError, InvalidInputError, PathCheck, Scene, SceneError, get_tool,
                    load_ur5)

__all__ = [
    "TaskCapabilityError",
    "T_WAYPOINTS",
    "ETA",
    "VARIANCES",
    "Task",
    "SuccessReport",
    "DemoResult",
    "DemoFailed",
    "dense_path",
    "dense_path_torch",
    "check_tau",
]

T_WAYPOINTS = 8
ETA = 0.005  # editing tolerance [m] (the paper's eta)
VARIANCES = ("high", "low")
DEMO_MARGIN = 0.002  # a demonstration keeps at least this clearance [m], certified between samples
NUDGE_MARGIN = 0.010  # default clearance [m] that post-processing keeps (Task.nudge_spec)


class DemoFailed(EditMPError):
    """The demonstrator found no valid movement for a scene (the scene is then re-drawn)."""


class TaskCapabilityError(EditMPError, NotImplementedError):
    """A task was asked for an optional part it does not give (a scene sampler, a demonstrator).

    Attributes: task (its name), capability (what was asked, such as ``"sample_scene"``).
    """

    def __init__(self, task: str, capability: str, what: str = ""):
        self.task, self.capability = task, capability
        super().__init__(f"task {task!r} gives no {capability}" + (f": {what}" if what else ""))


#: the optional parts of a task (:meth:`Task.provides`)
OPTIONAL = ("sample_scene", "demonstrate_info", "score_lower_bound", "invariant_residual_torch", "scene_of")


def check_tau(tau, name: str = "tau") -> np.ndarray:
    """Validate a movement (8, 6) or a batch (N, 8, 6): finite joint angles."""
    tau = np.asarray(tau, dtype=float)
    if tau.shape[-2:] != (T_WAYPOINTS, 6):
        raise InvalidInputError(name, f"joint waypoints of shape (..., {T_WAYPOINTS}, 6)", f"shape {tau.shape}")
    if not np.all(np.isfinite(tau)):
        raise InvalidInputError(name, "finite joint angles", "NaN or inf")
    return tau


def _torch():
    import torch

    return torch


def scene_key(scene: Scene) -> tuple:
    """Everything of ``scene`` that a task computes from it (task, tool, start, target, every box,
    params), as a hashable key: equal keys, equal scenes (their arrays compared by their bytes)."""
    return (scene.task, scene.tool, scene.start.tobytes(), scene.target.tobytes(),
            tuple((b.name, b.center.tobytes(), b.size.tobytes(), b.rpy.tobytes()) for b in scene.obstacles),
            tuple(sorted(scene.params.items())))


def dense_path(tau: np.ndarray, per_segment: int = 16) -> np.ndarray:
    """Joint-space linear interpolation of (..., m, 6) waypoints: (..., (m-1)*per_segment + 1, 6)."""
    tau = np.asarray(tau, float)
    s = np.linspace(0, 1, per_segment, endpoint=False)[:, None]
    a, b = tau[..., :-1, None, :], tau[..., 1:, None, :]
    seg = a + s * (b - a)
    out = seg.reshape(tau.shape[:-2] + (-1, 6))
    return np.concatenate([out, tau[..., -1:, :]], axis=-2)


def dense_path_torch(tau, per_segment: int = 16):
    """Torch version of :func:`dense_path` (differentiable)."""
    import torch

    s = torch.linspace(0, 1, per_segment + 1, dtype=tau.dtype, device=tau.device)[:-1, None]
    a, b = tau[..., :-1, None, :], tau[..., 1:, None, :]
    seg = a + s * (b - a)
    out = seg.reshape(tau.shape[:-2] + (-1, 6))
    return torch.cat([out, tau[..., -1:, :]], dim=-2)


@dataclass(frozen=True)
class SuccessReport:
    """Raw success of a movement in a scene.

    ok: every check holds; checks: name -> bool; figures: name -> measured value (SI units);
    reason: the first failed check, in words ('' when ok).
    """

    ok: bool
    checks: dict = field(default_factory=dict)
    figures: dict = field(default_factory=dict)
    reason: str = ""

    @classmethod
    def from_checks(cls, checks: dict, figures: dict, reasons: dict) -> "SuccessReport":
        failed = [k for k, v in checks.items() if not v]
        return cls(not failed, checks, figures, reasons.get(failed[0], failed[0]) if failed else "")


#: the path check :meth:`Task.precheck` assumes (clear everywhere)
_ASSUMED_CLEAR = PathCheck(True, np.inf, np.inf, (), "", 0, 0)


@dataclass(frozen=True)
class DemoResult:
    """A demonstration and how it was found.

    tau: (8, 6) joints [rad]; method: "hand" (the demonstrator's own shape) or "ompl" (the planner's
    fallback); attempts: shapes tried in all; path: the certified check (margin DEMO_MARGIN) it
    passed; report: its success report.
    """

    tau: np.ndarray
    method: str
    attempts: int
    path: PathCheck
    report: SuccessReport


class Task(ABC):
    """A task: what a scene asks for and how a movement is judged in it (the contract: the module
    docstring). Subclasses are stateless; :func:`editmp.tasks.get_task` keeps one instance per name
    (and per tool for an ``any_tool`` task)."""

    name: str
    tool: str
    #: whether the task takes any tool (``reach``): :meth:`for_tool` binds it to the tool of a scene,
    #: demonstration set or model; False: the task's scenes carry :attr:`tool`
    any_tool: bool = False
    ve_names: tuple[str, ...]
    vm_names: tuple[str, ...]
    err_names: tuple[str, ...]
    #: raw success checks whose failure makes fast editing retry with more candidates (None: any)
    edit_retry_checks: tuple[str, ...] | None = None
    #: raw success checks that the shape residuals stand for: a retry for one of them weighs the
    #: shape twice as much, a retry for any other check a fifth
    edit_shape_checks: tuple[str, ...] = ()
    #: fast editing's candidates when EditConfig.candidates is None (measured per task: see
    #: docs/design_notes.md, "Fast editing's settings")
    edit_candidates: int = 8
    #: fast editing's initial Levenberg-Marquardt damping when EditConfig.lam0 is None (the same notes)
    edit_lam0: float = 10.0
    #: the names a scene's ``params`` may hold for this task (any other is refused at load);
    #: ``planner`` records that OMPL made a demonstration (demonstration files)
    scene_params: tuple[str, ...] = ("planner",)

    # ------------------------------------------------------------------ scenes
    def sample_scene(self, variance: str = "high", rng: np.random.Generator | int | None = None) -> Scene:
        """A scene drawn from the task's high- or low-variance distribution (optional).

        Raises:
            TaskCapabilityError: the task gives no sampler (the default).
        """
        raise TaskCapabilityError(self.name, "scene sampler (sample_scene)",
                                  "give scenes from files (editmp.Scene.from_json) or write one")

    def reference_scene(self) -> Scene:
        """The scene the latent directions measure vm in (default: ``sample_scene("low", 0)``).

        Raises:
            TaskCapabilityError: the task has no sampler; pass a scene (a demonstration's) instead.
        """
        return self.sample_scene("low", 0)

    def provides(self, part: str) -> bool:
        """Whether the task gives the optional ``part`` (one of :data:`OPTIONAL`): it overrides the default."""
        if part not in OPTIONAL:
            raise InvalidInputError("part", f"one of {list(OPTIONAL)}", part)
        return getattr(type(self), part) is not getattr(Task, part)

    def for_tool(self, tool: str | None) -> "Task":
        """This task for scenes with ``tool``: itself, unless the task takes any tool
        (:attr:`any_tool`), when a copy bound to that tool (its TCP measures vm and features).
        A task with a tool of its own returns itself whatever ``tool`` is (its scene check names a
        scene of another tool).

        Raises:
            InvalidInputError: an unknown tool for an ``any_tool`` task.
        """
        if tool is None or tool == self.tool or not self.any_tool:
            return self
        import copy

        get_tool(tool)  # a known tool, else InvalidInputError
        other = copy.copy(self)
        other.tool = tool
        return other

    def check_scene(self, scene: Scene) -> None:
        """Validate a scene of this task: a :class:`~safety.Scene` of this task and tool whose
        ``params`` names are among :attr:`scene_params` (default). A task with parameters or
        geometry of its own checks their values too (calling this first).

        Raises:
            InvalidInputError: not a Scene, another task. SceneError: another tool, an unknown or bad
                parameter, geometry the task cannot read (naming the field, expected and got).
        """
        self._check_scene(scene)

    @abstractmethod
    def ve(self, scene: Scene) -> np.ndarray:
        """Environment variables (n_ve,) [m] of a scene."""

    # ------------------------------------------------------------------ movement variables
    @abstractmethod
    def vm(self, tau: np.ndarray, scene: Scene) -> np.ndarray:
        """Movement variables (..., n_vm) [m] of tau (..., 8, 6) in the scene."""

    @abstractmethod
    def vm_torch(self, tau, scene: Scene):
        """Differentiable movement variables (B, n_vm) of tau (B, 8, 6), a torch tensor."""

    def edit_error(self, tau: np.ndarray, scene: Scene) -> np.ndarray:
        """Per-variable editing error (..., n_err) [m]; editing is complete when all |e| <= eta.
        Default: :meth:`error_from_features` of :meth:`features` and :meth:`ve`."""
        self.check_scene(scene)
        return self.error_from_features(self.features(check_tau(tau)), self.ve(scene))

    def edit_error_torch(self, tau, scene: Scene):
        """Differentiable editing error (B, n_err) of tau (B, 8, 6) (default: as :meth:`edit_error`)."""
        self.check_scene(scene)
        return self.error_from_features(self.features_torch(tau), self.ve(scene))

    # ------------------------------------------------------------------ editing in ve space
    # The editing error depends on a movement only through a few TCP features (positions [m]) and on
    # the scene only through ve: ``edit_error(tau, scene) == error_from_features(features(tau), ve(scene))``.
    # Editing uses this to score many candidate movements against one ve without re-running FK.
    def check_ve(self, ve) -> np.ndarray:
        """ve as a float array (n_ve,); raises InvalidInputError on a wrong length or NaN."""
        try:
            v = np.asarray(ve, dtype=float).reshape(-1) if not hasattr(ve, "detach") else ve.detach().cpu().double().numpy().reshape(-1)
        except (TypeError, ValueError):
            raise InvalidInputError("ve", f"{len(self.ve_names)} numbers {self.ve_names} [m]", repr(ve)) from None
        if v.shape != (len(self.ve_names),):
            raise InvalidInputError("ve", f"{len(self.ve_names)} numbers {self.ve_names} [m]", f"{v.size} numbers")
        if not np.all(np.isfinite(v)):
            raise InvalidInputError("ve", "finite numbers", v.tolist())
        return v

    @abstractmethod
    def features(self, tau) -> np.ndarray:
        """TCP features (..., k, 3) [m] of movements tau (..., 8, 6) that the editing error needs."""

    @abstractmethod
    def features_torch(self, tau):
        """Differentiable :meth:`features` of a tensor tau (..., 8, 6)."""

    @abstractmethod
    def error_from_features(self, F, ve):
        """Editing error (..., n_err) [m] from features F (numpy or torch, the same kind back) and ve."""

    def shape_residual(self, F, ve):
        """Extra residuals (..., k) of the movement's shape that raw success asks beyond the editing
        error, in units of their tolerances (|r| <= 1 is within), from features F; None if none.

        Fast editing drives these too; the paper's editing does not.
        """
        return None

    def shape_ok(self, s):
        """Whether shape residuals s (..., k) (numpy or torch, :meth:`shape_residual`'s units) are
        within what raw success asks: (...,) booleans. Fast editing stops on it and prefers the
        candidates that pass it. Default: every |s_j| <= 1."""
        return (s.abs() <= 1.0).all(-1) if not isinstance(s, np.ndarray) else np.all(np.abs(s) <= 1.0, axis=-1)

    def invariant_residual_torch(self, tau):
        """Residuals (..., k) of what every movement of this task keeps whatever the scene (a plane,
        a tool orientation), in units of the raw success check's tolerance, of a tensor tau
        (..., 8, 6) [rad]; differentiable. None (the default): the task has none.

        Training can hold generated movements to them (:attr:`editmp.gan.GANConfig.w_task`); every
        demonstration keeps them (|r| <= 1).
        """
        return None

    def scene_of(self, tau) -> Scene | None:
        """The scene that the movement tau (8, 6) fits best, where the task can build it from the
        movement alone (rectangle: the rectangle its corners draw); None (the default) where a scene
        holds more than a movement tells (obstacles). Used by :func:`editmp.coverage.sample_quality`."""
        return None

    def score_lower_bound(self, F: np.ndarray, ve, target: float) -> np.ndarray | None:
        """A cheap lower bound (N,) of max_i |editing error_i| / target over features F (N, ...), or
        None (the default): fast editing then bounds its bank's scores by their editing-error part
        (the errors of every entry, without the shape residuals)."""
        return None

    def vm_target(self, ve) -> np.ndarray:
        """The movement variables (n_vm,) that fulfil ve with the most slack (default: vm = ve)."""
        return self.check_ve(ve).copy()

    # ------------------------------------------------------------------ success, demonstrations
    @abstractmethod
    def success(self, tau: np.ndarray, scene: Scene, checker: CollisionChecker | None = None) -> SuccessReport:
        """The task's raw success check of one movement (8, 6) in a scene."""

    def precheck(self, tau: np.ndarray, scene: Scene) -> SuccessReport:
        """:meth:`success` without the certified path check (its "collision_free" check left out):
        what can be judged from the waypoints' kinematics alone, for ruling candidates out cheaply.
        ``success(tau).ok`` implies ``precheck(tau).ok``. Default, for a task that gives no
        ``_report(tau, scene, path)``: no checks (an empty report that holds; ``success`` decides)."""
        self._check_scene(scene)
        tau = check_tau(tau)
        if tau.shape != (8, 6):
            raise InvalidInputError("tau", "one movement of shape (8, 6)", f"shape {tau.shape}")
        if type(self)._report is Task._report:
            return SuccessReport(True, {}, {}, "")
        rep = self._report(tau, scene, _ASSUMED_CLEAR)
        checks = {k: v for k, v in rep.checks.items() if k != "collision_free"}
        figures = {k: v for k, v in rep.figures.items() if k not in ("clearance_bound", "min_sample_clearance")}
        return SuccessReport(all(checks.values()), checks, figures, rep.reason)

    def _report(self, tau: np.ndarray, scene: Scene, path: PathCheck) -> SuccessReport:
        """The success report of ``tau`` given its certified path check (optional: a task that gives
        it gets :meth:`precheck` from it, with the path assumed clear)."""
        raise NotImplementedError

    @abstractmethod
    def final_checks(self, q, waypoints, scene: Scene) -> SuccessReport:
        """The task's success criteria besides collision and joint limits (which the certificate
        holds), judged on a post-processed trajectory: its samples ``q`` (n, 6) [rad] and the
        waypoints (8, 6) its path passes through. Used for the certified success of the tables."""

    def demonstrate(self, scene: Scene, rng: np.random.Generator,
                    checker: CollisionChecker | None = None) -> np.ndarray:
        """An expert movement (8, 6) for the scene; raises :class:`DemoFailed` if none is found.

        ``checker`` (the scene's CollisionChecker) is reused when given.
        """
        return self.demonstrate_info(scene, rng, checker).tau

    def demonstrate_info(self, scene: Scene, rng: np.random.Generator,
                         checker: CollisionChecker | None = None) -> DemoResult:
        """Like :meth:`demonstrate`, with how the movement was found and the checks it passed (optional).

        Raises:
            TaskCapabilityError: the task gives no demonstrator (the default).
        """
        raise TaskCapabilityError(self.name, "demonstrator (demonstrate_info)",
                                  "give demonstrations from files (editmp.load_demos) or write one")

    # ------------------------------------------------------------------ helpers
    def _rng(self, rng) -> np.random.Generator:
        return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)

    def _check_variance(self, variance: str) -> None:
        if variance not in VARIANCES:
            raise InvalidInputError("variance", f"one of {list(VARIANCES)}", variance)

    def _check_scene(self, scene: Scene) -> None:
        if not isinstance(scene, Scene):
            raise InvalidInputError("scene", "a Scene", type(scene).__name__)
        if scene.task != self.name:
            raise InvalidInputError("scene.task", repr(self.name), scene.task)
        if scene.tool != self.tool:
            raise SceneError("tool", f"{self.tool!r} (the {self.name} task's tool)", scene.tool)
        for k, v in scene.params.items():
            if k not in self.scene_params:
                raise SceneError(f"params.{k}", f"one of {list(self.scene_params)} (the {self.name} task's "
                                                f"parameters) or nothing", v)
        if "planner" in scene.params and scene.params["planner"] not in (0, 1):
            raise SceneError("params.planner", "0 (a demonstrator's own movement) or 1 (OMPL's)",
                             scene.params["planner"])

    def limits_ok(self, tau: np.ndarray) -> bool:
        return bool(np.all(load_ur5().limits.within(tau)))

    # ------------------------------------------------------------------ the path law
    #: how post-processing keeps this task's path clear (see :func:`editmp.plan`): "fixed" (the
    #: task's geometry fixes the path: nothing is moved, the certificate judges it), "planar" (the
    #: tool's TCP polyline is nudged in its plane, :func:`postproc.planar.nudge_polyline`), "joint"
    #: (the waypoints of a joint-space transit are nudged by the clearance NLP,
    #: :func:`postproc.nlp.nudge`, on the first :meth:`transit_length` waypoints)
    path_kind: str = "joint"

    def law_waypoints(self, scene: Scene, waypoints) -> np.ndarray:
        """The waypoints (8, 6) [rad] put exactly onto the task's geometry, by IK from the given
        ones (on the start's branch): what the path law passes through and the nudge starts from.
        Waypoint 0 is the scene's start. Default: unchanged.

        Raises:
            postproc.taskpath.PathLawError: a waypoint out of reach or on another branch.
        """
        W = np.array(check_tau(waypoints, "waypoints"), float)
        W[0] = scene.start
        return W

    def path_law(self, scene: Scene, waypoints, knots=None, via=None):
        """The :class:`postproc.taskpath.PathLaw` through law waypoints (8, 6) (from
        :meth:`law_waypoints`, possibly nudged): its pieces and the checks that the certificate holds
        every sample of the final trajectory to. ``knots``: of the transit's spline ("joint" tasks:
        the NLP's, so that the path timed is the one it certified). Default: the joint spline."""
        from postproc.taskpath import Joint, PathLaw

        self._check_scene(scene)
        return PathLaw((Joint(waypoints, knots),), get_tool(scene.tool).tcp)

    def transit_length(self) -> int:
        """How many of the law waypoints (from the start) the joint NLP nudges ("joint" tasks): all
        8 by default; fewer where the path ends in a piece of its own (a straight approach), which
        :meth:`exact_approach` then puts back after the nudge."""
        return T_WAYPOINTS

    def exact_approach(self, scene: Scene, transit) -> np.ndarray:
        """("joint" tasks with :meth:`transit_length` < 8) the law waypoints (8, 6) [rad] from a nudged
        transit (m, 6): the transit's last waypoint kept, the waypoints after it put exactly on the
        task's geometry (by IK). The NLP keeps the transit's end fixed (``NudgeSpec.fix_last``)."""
        raise NotImplementedError(f"task {self.name!r} nudges {self.transit_length()} waypoints but gives no "
                                  f"exact_approach")

    def planar_frame(self, scene: Scene):
        """("planar" tasks) the TCP rotation (3, 3) and the plane height z [m] of the polyline."""
        raise NotImplementedError(f"task {self.name!r} has no planar path law")

    def planar_blend(self) -> float:
        """("planar" tasks) the deviation [m] of a corner's blend that the planar nudge makes room
        for (it keeps margin + this); the path law may blend more where there is more room."""
        return 0.0

    # ------------------------------------------------------------------ post-processing
    def nudge_spec(self, scene: Scene):
        """What the clearance NLP (:func:`postproc.nlp.nudge`) must keep for this task's scene.

        Default: the TCP of the last waypoint within 5 mm of ``scene.target``, clearance
        :data:`NUDGE_MARGIN` from every obstacle and the table. Tasks with tighter needs override it.
        Returns a :class:`postproc.nlp.NudgeSpec`.
        """
        from postproc.nlp import NudgeSpec

        self._check_scene(scene)
        return NudgeSpec(goal=scene.target, goal_tolerance=0.005, margin=NUDGE_MARGIN)

    def __repr__(self) -> str:
        return f"<Task {self.name}>"
