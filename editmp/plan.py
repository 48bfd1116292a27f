"""``plan(scene)``: from a scene to a certified, executable UR5 trajectory.

    >>> import editmp
    >>> plan = editmp.plan(editmp.sample_scene("avoid", "high", seed=0))
    >>> plan.certificate.ok, plan.trajectory.duration, plan.timings
    >>> plan.to_urscript("move.script", controller="cb3")

Stages (DESIGN.md), each timed in :attr:`Plan.timings` [s]:

1. ``check``: the scene is checked: the start within the position limits and clear of the obstacles
   and the table (:class:`~safety.CollisionError` otherwise).
2. ``edit``: :func:`editmp.edit` with the model (default: the shipped model of the scene's task).
   The edited waypoint 0 is replaced by the scene's start (the generator reproduces it to a few mm,
   the robot is exactly there), and the goal is checked reachable by IK at the edited movement's last
   orientation (:class:`~safety.UnreachableError`).
3. ``nudge``: the clearance NLP (:func:`postproc.nlp.nudge`) with the task's :meth:`nudge_spec`
   (goal, plane, margin); it keeps the knots, so the path it certifies is the one timed.
4. ``time_law``: TOPPRA and jerk limiting along that path (:func:`postproc.time_law`).
5. ``certify``: :func:`safety.certify` on the final samples: limits as the controller sees them,
   rest at both ends, clearance >= the margin between samples, the start, the goal configuration,
   the samples on the path; and the TCP at the scene's target within the task's tolerance.

Any stage that fails raises :class:`PlanningError` (a subclass of :class:`~safety.EditMPError`)
naming the stage and the reason, with the partial results in ``.partial``; ``plan`` never returns a
trajectory whose certificate does not hold.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from safety import (
    CollisionChecker,
    CollisionError,
    EditMPError,
    InvalidInputError,
    Limits,
    Scene,
    UnreachableError,
    certify,
    fk,
    get_tool,
    ik,
    load_ur5,
    pose,
)

__all__ = ["Plan", "PlanConfig", "PlanningError", "plan", "postprocess"]

STAGES = ("check", "edit", "nudge", "time_law", "certify")


class PlanningError(EditMPError):
    """A stage of :func:`plan` failed. ``stage``: one of :data:`STAGES`; ``reason``: in words;
    ``partial``: dict of what the stages before produced (edit result, nudge result, trajectory,
    certificate) for inspection."""

    def __init__(self, stage: str, reason: str, partial: dict | None = None):
        self.stage, self.reason, self.partial = stage, reason, dict(partial or {})
        super().__init__(f"plan failed at stage {stage!r}: {reason}")


@dataclass(frozen=True)
class PlanConfig:
    """Settings of :func:`plan`.

    mode: editing mode ("fast" or "paper"); edit: an :class:`~editmp.EditConfig` or None (default
    ``EditConfig(accept="eta")``: editing stops at eta without the raw success check, which the
    NLP and the certificate make redundant and which costs the rectangle a retry in most scenes);
    controller: "cb3" (125 Hz) or "e-series" (500 Hz); speed: fraction of the limits in (0, 1];
    limits: :class:`~safety.Limits` (default the UR5's); margin: clearance [m] for the NLP and the
    certificate (default: the task's, :meth:`Task.nudge_spec`); time_law: a
    :class:`~postproc.TimeLawConfig` or None; nudge_rounds: NLP solves at most (each from the last
    iterate with its constraints chosen anew; 6 solved chair scenes that 3 left unsolved);
    attempts: how many edits (fast mode: each from another latent bank) to try when a later stage
    fails; the last failure is raised.
    """

    mode: str = "fast"
    edit: object = None
    controller: str = "cb3"
    speed: float = 1.0
    limits: Limits | None = None
    margin: float | None = None
    time_law: object = None
    nudge_rounds: int = 6
    attempts: int = 2

    def __post_init__(self):
        from postproc import controller_period

        if self.mode not in ("fast", "paper"):
            raise InvalidInputError("config.mode", "'fast' or 'paper'", self.mode)
        controller_period(self.controller)
        if not (isinstance(self.speed, (int, float)) and np.isfinite(self.speed) and 0 < self.speed <= 1):
            raise InvalidInputError("config.speed", "a number in (0, 1]", self.speed)
        if self.limits is not None and not isinstance(self.limits, Limits):
            raise InvalidInputError("config.limits", "a safety.Limits", type(self.limits).__name__)
        if not (isinstance(self.attempts, int) and self.attempts >= 1):
            raise InvalidInputError("config.attempts", "an integer >= 1", self.attempts)
        if not (isinstance(self.nudge_rounds, int) and self.nudge_rounds >= 1):
            raise InvalidInputError("config.nudge_rounds", "an integer >= 1", self.nudge_rounds)
        if self.margin is not None and not (np.isfinite(self.margin) and self.margin >= 0):
            raise InvalidInputError("config.margin", "a clearance >= 0 [m]", self.margin)


@dataclass(frozen=True, repr=False)
class Plan:
    """A certified plan.

    scene; raw_waypoints: (8, 6) the edited waypoints (waypoint 0 set to the start); waypoints:
    (8, 6) after the NLP; trajectory: :class:`~postproc.Trajectory` (t, q, qd, qdd, ...);
    certificate: :class:`~safety.Certificate` (``ok`` is True); edit, nudge: the stage results;
    timings: stage -> wall time [s] (and "total"); margin: the clearance certified [m];
    attempts: edits tried (see :attr:`PlanConfig.attempts`);
    goal_error: the TCP's distance [m] to the spec's goal at its waypoint (the path passes through it).
    """

    scene: Scene
    raw_waypoints: np.ndarray
    waypoints: np.ndarray
    trajectory: object
    certificate: object
    edit: object
    nudge: object
    timings: dict
    margin: float
    goal_error: float
    config: PlanConfig = field(default_factory=PlanConfig)
    spec: object = None
    attempts: int = 1

    def __repr__(self) -> str:
        tr, c = self.trajectory, self.certificate
        return (f"Plan({self.scene.task}: {tr.controller}, {tr.n_samples} samples, {tr.duration:.2f} s; "
                f"certified {c.ok}, clearance >= {c.min_clearance * 1e3:.1f} mm; nudge {self.nudge.status}; "
                f"total {self.timings['total'] * 1e3:.0f} ms)")

    def header(self) -> dict:
        """Figures for export headers: limits, certificate, source scene, stage timings."""
        lim = self.trajectory.limits
        return {"scene": self.scene.to_dict(), "certificate": self.certificate.figures(),
                "limits": {k: np.asarray(getattr(lim, k)).round(6).tolist()
                           for k in ("lower", "upper", "velocity", "acceleration", "jerk")},
                "margin_m": self.margin, "goal_error_m": self.goal_error, "nudge": self.nudge.status,
                "timings_ms": {k: round(v * 1e3, 2) for k, v in self.timings.items()}}

    def for_controller(self, controller: str) -> Plan:
        """This plan re-timed and re-certified for another controller (same path, same checks)."""
        if controller == self.trajectory.controller:
            return self
        cfg = replace(self.config, controller=controller)
        return _time_and_certify(self.scene, self.raw_waypoints, self.edit, self.nudge, cfg, self.spec,
                                 CollisionChecker(self.scene), {}, time.perf_counter())

    def to_urscript(self, path, controller: str | None = None, lookahead: float = 0.1, gain: float = 300) -> Path:
        """Write a URScript program (``movej`` to the start, then ``servoj`` at the controller's period).

        A controller other than the plan's re-times and re-certifies the same path first.
        """
        from postproc import to_urscript

        p = self.for_controller(controller or self.trajectory.controller)
        return to_urscript(p.trajectory, path, lookahead=lookahead, gain=gain, header=p.header())

    def to_csv(self, path) -> Path:
        from postproc import to_csv

        return to_csv(self.trajectory, path)

    def to_json(self, path) -> Path:
        from postproc import to_json

        return to_json(self.trajectory, path, header=self.header())


_MODELS: dict = {}


def _default_model(task: str):
    from .model import load_model

    if task not in _MODELS:
        _MODELS[task] = load_model(task)
    return _MODELS[task]


def plan(scene: Scene, model=None, config: PlanConfig | None = None) -> Plan:
    """Plan a certified trajectory for ``scene`` (see the module docstring).

    Args:
        scene: a :class:`~safety.Scene` of one of the tasks.
        model: an :class:`~editmp.EditMPModel` (or a model file path / task name); default the
            shipped model of the scene's task.
        config: :class:`PlanConfig`.

    Returns:
        A :class:`Plan` whose certificate holds.

    Raises:
        InvalidInputError: not a Scene, a model of another task, bad config.
        CollisionError: the start collides or lies outside the position limits.
        UnreachableError: the target cannot be reached.
        PlanningError: editing, the NLP, the time law or the certificate failed (``.stage``) in
            every attempt; the last attempt's failure is raised.
    """
    from .model import EditMPModel, load_model
    from .tasks import get_task

    t_all = time.perf_counter()
    config = config or PlanConfig()
    if not isinstance(scene, Scene):
        raise InvalidInputError("scene", "a Scene (Scene.from_json, editmp.sample_scene)", type(scene).__name__)
    task = get_task(scene.task)
    if model is None:
        model = _default_model(scene.task)
    elif not isinstance(model, EditMPModel):
        model = load_model(model)
    if model.task != scene.task:
        raise InvalidInputError("model", f"a model of task {scene.task!r}", f"a model of task {model.task!r}")
    timings: dict = {}

    # 1. check the scene
    limits, start, checker, spec, nlp = _check_scene(scene, task, config, timings)
    edit_cfg = config.edit
    if edit_cfg is None:
        from .edit import EditConfig

        # the NLP and the certificate judge clearance and shape anyway: editing need not retry for them
        edit_cfg = EditConfig(accept="eta")
    failure = None
    for attempt in range(config.attempts):
        # a later attempt edits from another latent bank (another seed): another movement to nudge
        cfg_a = replace(edit_cfg, seed=edit_cfg.seed + attempt) if config.mode == "fast" else edit_cfg
        try:
            return _edit_to_plan(scene, model, config, cfg_a, spec, nlp, checker, limits, start, dict(timings),
                                 t_all, attempt)
        except PlanningError as e:
            if e.stage == "edit" and config.mode == "paper":
                raise
            failure = e
    raise failure


def _check_scene(scene: Scene, task, config: PlanConfig, timings: dict):
    """Stage ``check``: start within limits and clear, target within reach; the task's NLP spec."""
    t0 = time.perf_counter()
    limits = config.limits or load_ur5().limits
    start = np.asarray(scene.start, float)
    if not bool(limits.within(start)):
        raise CollisionError(f"scene.start {np.round(start, 4).tolist()} is outside the joint position limits")
    checker = CollisionChecker(scene)
    c0 = checker.min_clearance(start)
    if c0.distance < 0:
        raise CollisionError(f"scene.start collides: {c0.pair[0]} - {c0.pair[1]} at {c0.distance * 1e3:.1f} mm")
    _check_reach(scene)
    timings["check"] = time.perf_counter() - t0

    from postproc.nlp import build_clearance_nlp

    spec = task.nudge_spec(scene)
    if config.margin is not None:
        spec = replace(spec, margin=config.margin)
    nlp = build_clearance_nlp(len(scene.obstacles), scene.tool)
    return limits, start, checker, spec, nlp


def postprocess(scene: Scene, waypoints, config: PlanConfig | None = None) -> Plan:
    """Certify any 8 joint waypoints for ``scene``: check -> nudge -> time law -> certify.

    The post-processing of :func:`plan` without the editing stage, for waypoints from anywhere (a
    baseline of the comparison, a user's own movement). Waypoint 0 is replaced by the scene's start
    (the robot is there); ``Plan.edit`` is None. ``config.mode``, ``edit`` and ``attempts`` are not used.

    Raises:
        InvalidInputError: waypoints not (8, 6) finite, not a Scene.
        CollisionError, UnreachableError: as :func:`plan`.
        PlanningError: the NLP, the time law or the certificate failed (``.stage``).
    """
    from postproc.nlp import nudge

    from .tasks import get_task
    from .tasks.base import check_tau

    t_all = time.perf_counter()
    config = config or PlanConfig()
    if not isinstance(scene, Scene):
        raise InvalidInputError("scene", "a Scene (Scene.from_json, editmp.sample_scene)", type(scene).__name__)
    raw = np.array(check_tau(waypoints, "waypoints"), float)
    if raw.ndim != 2:
        raise InvalidInputError("waypoints", "one movement of shape (8, 6)", f"shape {raw.shape}")
    task = get_task(scene.task)
    timings: dict = {}
    limits, start, checker, spec, nlp = _check_scene(scene, task, config, timings)
    raw[0] = start
    t0 = time.perf_counter()
    nres = nudge(nlp, raw, scene, spec, limits=limits, max_rounds=config.nudge_rounds)
    timings["nudge"] = time.perf_counter() - t0
    if nres.status not in ("already_clear", "solved"):
        raise PlanningError("nudge", f"{nres.status} ({nres.return_status or 'no solve'}): {nres.reason}",
                            {"nudge": nres})
    return _time_and_certify(scene, raw, None, nres, config, spec, checker, timings, t_all)


def _edit_to_plan(scene, model, config, edit_cfg, spec, nlp, checker, limits, start, timings, t_all, attempt):
    from postproc.nlp import nudge

    from .edit import edit

    # 2. edit
    t0 = time.perf_counter()
    ed = edit(model, scene, mode=config.mode, config=edit_cfg, checker=checker)
    if not ed.success:
        raise PlanningError("edit", ed.reason, {"edit": ed, "attempt": attempt})
    raw = np.array(ed.waypoints, float)
    raw[0] = start
    tcp = get_tool(scene.tool).tcp
    try:
        ik(pose(fk(raw[-1], tcp)[:3, :3], scene.target), raw[-1], tcp=tcp)
    except UnreachableError as e:
        raise UnreachableError(f"scene.target {np.round(scene.target, 4).tolist()} is not reachable "
                               f"at the movement's end orientation: {e}", scene.target) from None
    timings["edit"] = time.perf_counter() - t0

    # 3. nudge
    t0 = time.perf_counter()
    nres = nudge(nlp, raw, scene, spec, limits=limits, max_rounds=config.nudge_rounds)
    timings["nudge"] = time.perf_counter() - t0
    if nres.status not in ("already_clear", "solved"):
        raise PlanningError("nudge", f"{nres.status} ({nres.return_status or 'no solve'}): {nres.reason}",
                            {"edit": ed, "nudge": nres, "attempt": attempt})
    return replace(_time_and_certify(scene, raw, ed, nres, config, spec, checker, timings, t_all), attempts=attempt + 1)


def _check_reach(scene: Scene) -> None:
    """UnreachableError when the target lies beyond any reach of the arm with its tool.

    Bound: the distance from joint 1's origin to the TCP is at most the sum of the distances between
    consecutive joint origins from joint 1 on, plus the flange and the tool's TCP offsets.
    """
    ch = load_ur5().chain
    links = np.linalg.norm(ch.placements[1:, :3, 3], axis=1).sum()
    reach = links + np.linalg.norm(ch.flange[:3, 3]) + np.linalg.norm(np.asarray(get_tool(scene.tool).tcp)[:3, 3])
    origin = (ch.world_to_base @ ch.placements[0])[:3, 3]
    d = float(np.linalg.norm(np.asarray(scene.target, float) - origin))
    if d > reach:
        raise UnreachableError(f"scene.target {np.round(scene.target, 4).tolist()} is {d:.3f} m from the shoulder, "
                               f"beyond the arm's reach of {reach:.3f} m with tool {scene.tool!r}", scene.target)


def _time_and_certify(scene, raw, ed, nres, config, spec, checker, timings, t_all) -> Plan:
    from postproc import TimingError, time_law

    margin = spec.margin
    limits = config.limits or load_ur5().limits
    t0 = time.perf_counter()
    try:
        traj = time_law(nres.path, limits, controller=config.controller, speed=config.speed, config=config.time_law)
    except TimingError as e:
        raise PlanningError("time_law", str(e), {"edit": ed, "nudge": nres}) from None
    timings["time_law"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    W = np.asarray(nres.waypoints, float)
    # the certificate holds the controller to the full limits (the time law aimed at a fraction)
    cert = certify(traj.t, traj.q, traj.limits, checker, margin=margin, dt=traj.dt,
                   start=np.asarray(scene.start, float), goal=W[-1], path=nres.path, s=traj.s)
    # the goal: the TCP at the spec's goal waypoint (the path passes through every waypoint exactly)
    tcp = get_tool(scene.tool).tcp
    goal_err = 0.0 if spec.goal is None else float(np.linalg.norm(fk(W[spec.goal_index], tcp)[:3, 3] - spec.goal))
    tol = spec.goal_tolerance + 1e-5
    timings["certify"] = time.perf_counter() - t0
    partial = {"edit": ed, "nudge": nres, "trajectory": traj, "certificate": cert}
    if not cert.ok:
        raise PlanningError("certify", "; ".join(cert.reasons), partial)
    if goal_err > tol:
        raise PlanningError("certify", f"TCP {goal_err * 1e3:.1f} mm from the target (> {tol * 1e3:.0f} mm)", partial)
    timings["total"] = time.perf_counter() - t_all
    return Plan(scene, raw, W, traj, cert, ed, nres, timings, float(margin), goal_err, config, spec)
