"""``plan(scene)``: from a scene to a certified, executable UR5 trajectory.

    >>> import editmp
    >>> plan = editmp.plan(editmp.sample_scene("avoid", "high", seed=0))
    >>> plan.certificate.ok, plan.trajectory.duration, plan.timings
    >>> plan.to_urscript("move.script", controller="cb3")

Stages (docs/architecture.md), each timed in :attr:`Plan.timings` [s]:

1. ``check``: the scene is checked: the start within the position limits and clear of the obstacles
   and the table (:class:`~safety.CollisionError` otherwise).
2. ``edit``: :func:`editmp.edit` with the model (default: the shipped model of the scene's task).
   The edited waypoint 0 is replaced by the scene's start (the generator reproduces it to a few mm,
   the robot is exactly there), and the goal is checked reachable by IK at the edited movement's last
   orientation (:class:`~safety.UnreachableError`).
3. ``nudge``: the task's path law (:meth:`Task.path_law`). The waypoints are first put exactly on
   the task's geometry (:meth:`Task.law_waypoints`: the rectangle's ideal corners, the cube's
   carrying plane, chair's approach point and goal; the goal is always reached exactly). Then they
   are nudged for clearance the way the task's :attr:`~Task.path_kind` says: not at all ("fixed":
   the request fixes the path), the TCP polyline in its plane (:func:`postproc.planar.nudge_polyline`,
   "planar"), or the transit's joint waypoints by the clearance NLP (:func:`postproc.nlp.nudge`,
   "joint"), always within the trust region (:attr:`PlanConfig.trust_tcp`, :attr:`~PlanConfig.trust_joint`).
   Last, the law is realised as a dense joint path (:func:`postproc.taskpath.realise`: IK along
   the task-space path, stops as breaks).
4. ``time_law``: TOPPRA and jerk limiting along that path (:func:`postproc.time_law`); the motion
   rests at every stop.
5. ``certify``: :func:`safety.certify` on the final samples: limits as the controller sees them,
   rest at both ends, clearance >= the margin between samples, the start, the goal configuration,
   the samples on the path, and the path law's task checks on every sample (plane, edges, tool
   orientation, descent line, end at the target).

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
    get_tool,
    load_ur5,
    tcp_positions,
)

__all__ = ["Plan", "PlanConfig", "PlanningError", "plan", "postprocess"]

STAGES = ("check", "edit", "nudge", "time_law", "certify")


class PlanningError(EditMPError):
    """A stage of :func:`plan` failed. ``stage``: one of :data:`STAGES`; ``reason``: in words;
    ``partial``: dict of what the stages before produced (edit result, nudge result, trajectory,
    certificate) for inspection; ``figures``: the numbers that broke (dict, may be empty), such as
    ``{"tcp_move": 0.071, "trust_tcp": 0.05}``."""

    def __init__(self, stage: str, reason: str, partial: dict | None = None, figures: dict | None = None):
        self.stage, self.reason, self.partial = stage, reason, dict(partial or {})
        self.figures = dict(figures or {})
        super().__init__(f"plan failed at stage {stage!r}: {reason}")


@dataclass(frozen=True)
class PlanConfig:
    """Settings of :func:`plan`.

    mode: editing mode ("fast" or "paper"); edit: an :class:`~editmp.EditConfig` or None (default
    ``EditConfig(accept="eta", shape_patience=2, jacobian="broyden")``: editing stops at eta without
    the raw success check, which the nudge and the certificate make redundant and which costs the
    rectangle a retry in most scenes, takes at most two more steps for the task's shape checks once
    a candidate is within eta, since the path law puts the movement on the task's geometry anyway
    (avoid's searches that chased its plane for up to 12 steps were its slowest plans), and updates
    its Jacobians by secants between forward differences: fewer decodes, and every plan of
    ``benchmarks/bench_plan.py`` certified as with differences at every step);
    controller: "cb3" (125 Hz) or "e-series" (500 Hz); speed: fraction of the limits in (0, 1];
    limits: :class:`~safety.Limits` (default the UR5's); margin: clearance [m] for the nudge and the
    certificate (default: the task's, :meth:`Task.nudge_spec`); time_law: a
    :class:`~postproc.TimeLawConfig` or None; nudge_rounds: NLP solves at most (each from the last
    iterate with its constraints chosen anew; 6 solved chair scenes that 3 left unsolved);
    trust_tcp: the most [m] the nudge may move any waypoint's TCP (from where the path law put it);
    trust_joint: the most [rad] it may change any joint of a waypoint; a nudge that would need more
    fails the attempt (docs/tasks.md, "Path laws", gives the measurement behind the defaults);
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
    trust_tcp: float = 0.05
    trust_joint: float = 0.6
    attempts: int = 3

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
        for name in ("trust_tcp", "trust_joint"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (np.isfinite(v) and v > 0):
                raise InvalidInputError(f"config.{name}", "a number > 0 [m or rad]", v)


@dataclass(frozen=True, repr=False)
class Plan:
    """A certified plan.

    scene; raw_waypoints: (8, 6) the edited waypoints (waypoint 0 set to the start);
    law_waypoints: (8, 6) those put on the task's geometry (:meth:`Task.law_waypoints`);
    waypoints: (8, 6) after the nudge (the path passes through them, or, at a blended corner,
    within the blend); path: the realised :class:`~postproc.taskpath.TaskPath` (``path.path`` is
    the JointPath that was timed); trajectory: :class:`~postproc.Trajectory` (t, q, qd, qdd, ...);
    certificate: :class:`~safety.Certificate` (``ok`` is True; ``.task`` the path law's checks);
    edit, nudge: the stage results; timings: stage -> wall time [s] (and "total"); margin: the
    clearance certified [m]; attempts: edits tried (see :attr:`PlanConfig.attempts`);
    goal_error: the TCP's distance [m] at the last sample to the task's end point;
    nudge_move: the largest TCP move [m] of a waypoint by the nudge; law_move: the largest TCP move
    [m] of a waypoint onto the task's geometry (from the raw waypoints).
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
    path: object = None
    law_waypoints: np.ndarray | None = None
    nudge_move: float = 0.0
    law_move: float = 0.0

    def __repr__(self) -> str:
        tr, c = self.trajectory, self.certificate
        return (f"Plan({self.scene.task}: {tr.controller}, {tr.n_samples} samples, {tr.duration:.2f} s; "
                f"certified {c.ok}, clearance >= {c.min_clearance * 1e3:.1f} mm; nudge {self.nudge.status} "
                f"({self.nudge_move * 1e3:.1f} mm); end {self.goal_error * 1e3:.3f} mm; "
                f"total {self.timings['total'] * 1e3:.0f} ms)")

    def header(self) -> dict:
        """Figures for export headers: limits, certificate (with the task checks), source scene, stage timings."""
        lim = self.trajectory.limits
        return {"scene": self.scene.to_dict(), "certificate": self.certificate.figures(),
                "limits": {k: np.asarray(getattr(lim, k)).round(6).tolist()
                           for k in ("lower", "upper", "velocity", "acceleration", "jerk")},
                "margin_m": self.margin, "goal_error_m": self.goal_error, "nudge": self.nudge.status,
                "nudge_move_m": round(self.nudge_move, 6), "law_move_m": round(self.law_move, 6),
                "timings_ms": {k: round(v * 1e3, 2) for k, v in self.timings.items()}}

    def for_controller(self, controller: str) -> Plan:
        """This plan re-timed and re-certified for another controller (same path, same checks)."""
        if controller == self.trajectory.controller:
            return self
        cfg = replace(self.config, controller=controller)
        ctx = replace(_Stage.of(self.scene, cfg), spec=self.spec)
        return _time_and_certify(ctx, self.raw_waypoints, self.edit, _Shaped(
            self.waypoints, self.law_waypoints, self.nudge, self.path, self.nudge_move, self.law_move), {},
            time.perf_counter())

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
        """Write the samples as JSON (:func:`postproc.to_json`); the header is :meth:`header` and the
        final joint waypoints (``waypoints``, (8, 6) [rad]), from which :meth:`editmp.view.PlanView.from_json`
        rebuilds the 3D view."""
        from postproc import to_json

        return to_json(self.trajectory, path, header={**self.header(),
                                                      "waypoints": np.asarray(self.waypoints, float).tolist()})

    def to_html(self, path) -> Path:
        """Write the 3D view of this plan: one self-contained HTML file (:mod:`editmp.view`) with the
        UR5 playing the certified trajectory among the scene's boxes, the TCP path, the waypoints,
        the target, the closest approach and the certificate's figures."""
        from .view import write_plan_html

        return write_plan_html(self, path)


_MODELS: dict = {}


def _default_model(task: str):
    from .model import load_model

    if task not in _MODELS:
        _MODELS[task] = load_model(task)
    return _MODELS[task]


def _preload_models() -> None:
    """Each shipped model and its latent bank, where the on-disk cache holds both (nothing is read
    with torch, decoded or built): a process's first plan of a built-in task then reads neither."""
    from .edit import latent_bank
    from .model import _load_path, shipped_model_path
    from .tasks import TASKS

    for task in TASKS:
        path = shipped_model_path(task)
        if task in _MODELS or not path.is_file():
            continue
        m = _load_path(path, build=False)
        if m is not None and latent_bank(m, build=False) is not None:
            _MODELS[task] = m


@dataclass(frozen=True)
class _Stage:
    """What every stage after the check needs: the scene, its task, the settings and the world."""

    scene: Scene
    task: object
    config: PlanConfig
    limits: Limits
    start: np.ndarray
    checker: CollisionChecker
    spec: object

    @classmethod
    def of(cls, scene: Scene, config: PlanConfig) -> _Stage:
        from .tasks import get_task

        task = get_task(scene.task, scene.tool)
        task.check_scene(scene)
        spec = task.nudge_spec(scene)
        if config.margin is not None:
            spec = replace(spec, margin=config.margin)
        return cls(scene, task, config, config.limits or load_ur5().limits, np.asarray(scene.start, float),
                   CollisionChecker(scene), spec)


@dataclass(frozen=True)
class _Shaped:
    """The nudge stage's output: final waypoints, law waypoints, nudge result, realised path, moves."""

    waypoints: np.ndarray
    law_waypoints: np.ndarray
    nudge: object
    path: object
    nudge_move: float
    law_move: float


def plan(scene: Scene, model=None, config: PlanConfig | None = None) -> Plan:
    """Plan a certified trajectory for ``scene`` (see the module docstring).

    Args:
        scene: a :class:`~safety.Scene` of one of the tasks (the library's or a registered one).
        model: an :class:`~editmp.EditMPModel` (or a model file path / task name); default the
            shipped model of the scene's task (a task without one, such as ``reach``, needs it).
        config: :class:`PlanConfig`.

    Returns:
        A :class:`Plan` whose certificate holds.

    Raises:
        InvalidInputError: not a Scene, a model of another task, bad config.
        CollisionError: the start collides or lies outside the position limits, or the goal
            configuration keeps less than the margin from a box (named).
        UnreachableError: the target cannot be reached.
        PlanningError: editing, the nudge (or the trust region), the time law or the certificate
            failed (``.stage``) in every attempt; the last attempt's failure is raised.
    """
    from .model import EditMPModel, load_model

    t_all = time.perf_counter()
    config = config or PlanConfig()
    if not isinstance(scene, Scene):
        raise InvalidInputError("scene", "a Scene (Scene.from_json, editmp.sample_scene)", type(scene).__name__)
    if model is None:
        model = _default_model(scene.task)
    elif not isinstance(model, EditMPModel):
        model = load_model(model)
    if model.task != scene.task:
        raise InvalidInputError("model", f"a model of task {scene.task!r}", f"a model of task {model.task!r}")
    if model.task_object.any_tool and model.tool != scene.tool:
        raise InvalidInputError("model", f"a model of task {scene.task!r} with the scene's tool {scene.tool!r}",
                                f"a model with tool {model.tool!r}")
    timings: dict = {}

    # 1. check the scene
    ctx = _check_scene(scene, config, timings)
    edit_cfg = config.edit
    if edit_cfg is None:
        from .edit import EditConfig

        # the nudge and the certificate judge clearance and shape anyway: editing need not retry for
        # them, nor chase the shape checks long (the path law puts the movement on the task's geometry)
        edit_cfg = EditConfig(accept="eta", shape_patience=2, jacobian="broyden")
    failure = None
    for attempt in range(config.attempts):
        # a later attempt edits from another latent bank (another seed): another movement to nudge
        cfg_a = replace(edit_cfg, seed=edit_cfg.seed + attempt) if config.mode == "fast" else edit_cfg
        try:
            return _edit_to_plan(ctx, model, cfg_a, dict(timings), t_all, attempt)
        except PlanningError as e:
            if e.stage == "edit" and config.mode == "paper":
                raise
            failure = e
    raise failure


def _check_scene(scene: Scene, config: PlanConfig, timings: dict) -> _Stage:
    """Stage ``check``: start within limits and clear, target within reach; the task's spec."""
    t0 = time.perf_counter()
    ctx = _Stage.of(scene, config)
    if not bool(ctx.limits.within(ctx.start)):
        raise CollisionError(f"scene.start {np.round(ctx.start, 4).tolist()} is outside the joint position limits")
    c0 = ctx.checker.min_clearance(ctx.start)
    if c0.distance < 0:
        raise CollisionError(f"scene.start collides: {c0.pair[0]} - {c0.pair[1]} at {c0.distance * 1e3:.1f} mm",
                             tuple(c0.pair), c0.distance)
    _check_reach(scene)
    timings["check"] = time.perf_counter() - t0
    return ctx


def _nudge_spec(ctx: _Stage):
    """The spec the joint NLP solves: the task's, held within the trust region (the NLP is built for
    its structure by the first nudge that must solve)."""
    return replace(ctx.spec, tcp_tolerance=ctx.config.trust_tcp, joint_tolerance=ctx.config.trust_joint)


def postprocess(scene: Scene, waypoints, config: PlanConfig | None = None) -> Plan:
    """Certify any 8 joint waypoints for ``scene``: check -> nudge -> time law -> certify.

    The post-processing of :func:`plan` without the editing stage, for waypoints from anywhere (a
    baseline of the comparison, a user's own movement): the same path law, trust region and
    certificate. Waypoint 0 is replaced by the scene's start (the robot is there); ``Plan.edit`` is
    None. ``config.mode``, ``edit`` and ``attempts`` are not used.

    Raises:
        InvalidInputError: waypoints not (8, 6) finite, not a Scene.
        CollisionError, UnreachableError: as :func:`plan`.
        PlanningError: the nudge (or its trust region), the time law or the certificate failed (``.stage``).
    """
    from .tasks.base import check_tau

    t_all = time.perf_counter()
    config = config or PlanConfig()
    if not isinstance(scene, Scene):
        raise InvalidInputError("scene", "a Scene (Scene.from_json, editmp.sample_scene)", type(scene).__name__)
    raw = np.array(check_tau(waypoints, "waypoints"), float)
    if raw.ndim != 2:
        raise InvalidInputError("waypoints", "one movement of shape (8, 6)", f"shape {raw.shape}")
    timings: dict = {}
    ctx = _check_scene(scene, config, timings)
    raw[0] = ctx.start
    shaped = _nudge(ctx, raw, {}, timings)
    return _time_and_certify(ctx, raw, None, shaped, timings, t_all)


def _edit_to_plan(ctx: _Stage, model, edit_cfg, timings, t_all, attempt) -> Plan:
    from .edit import edit

    # 2. edit
    t0 = time.perf_counter()
    # on the CPU whatever device the model is on: one scene's batches are tiny (a few candidates x
    # (1 + latent) codes) and no measurement says a GPU pays for them (docs/learning.md, "Devices")
    ed = edit(model, ctx.scene, mode=ctx.config.mode, config=edit_cfg, checker=ctx.checker, device="cpu")
    if not ed.success:
        raise PlanningError("edit", ed.reason, {"edit": ed, "attempt": attempt})
    raw = np.array(ed.waypoints, float)
    raw[0] = ctx.start
    timings["edit"] = time.perf_counter() - t0
    partial = {"edit": ed, "attempt": attempt}
    shaped = _nudge(ctx, raw, partial, timings)
    return replace(_time_and_certify(ctx, raw, ed, shaped, timings, t_all), attempts=attempt + 1)


def _nudge(ctx: _Stage, raw: np.ndarray, partial: dict, timings: dict) -> _Shaped:
    """Stage ``nudge``: law waypoints, the nudge of the task's kind within the trust region, the
    realised path law (see the module docstring)."""
    from postproc.taskpath import PathLawError, realise

    t0 = time.perf_counter()
    scene, task, cfg = ctx.scene, ctx.task, ctx.config
    tcp = get_tool(scene.tool).tcp
    try:
        W_law = task.law_waypoints(scene, raw)
    except PathLawError as e:
        raise UnreachableError(f"the task's geometry is out of reach: {e}", scene.target) from None
    goal = ctx.checker.min_clearance(W_law[-1])
    if goal.distance < ctx.spec.margin:  # nothing a nudge may do: the goal is the task's
        raise CollisionError(f"the goal configuration (TCP at the task's end point) keeps "
                             f"{goal.distance * 1e3:.1f} mm from {goal.pair[1] if goal.pair[0] != 'table' else 'the table'}"
                             f" ({goal.pair[0]} - {goal.pair[1]}), less than the margin "
                             f"{ctx.spec.margin * 1e3:.1f} mm", tuple(goal.pair), goal.distance)
    P_raw, P_law = tcp_positions(raw, tcp), tcp_positions(W_law, tcp)
    law_move = float(np.linalg.norm(P_law[1:] - P_raw[1:], axis=1).max())
    knots, via = None, None
    try:
        if task.path_kind == "fixed":
            W = W_law
            nres = _nudge_result("already_clear", W_law, t0, reason="the task fixes the path")
        elif task.path_kind == "planar":
            W, nres, via = _nudge_planar(ctx, W_law, P_law, tcp, t0, partial)
        else:
            from postproc.nlp import nudge

            m = task.transit_length()
            # the NLP for this spec's structure, built (once per process and structure) by the first
            # nudge that must solve: a transit that is already clear needs none
            res = nudge(None, W_law[:m], scene, _nudge_spec(ctx), limits=ctx.limits, max_rounds=cfg.nudge_rounds)
            if not res.ok:
                raise PlanningError("nudge", f"{res.status} ({res.return_status or 'no solve'}) within the trust "
                                             f"region ({cfg.trust_tcp * 1e3:.0f} mm, {cfg.trust_joint:.2f} rad): "
                                             f"{res.reason}", {**partial, "nudge": res},
                                    {"trust_tcp": cfg.trust_tcp, "trust_joint": cfg.trust_joint})
            if m < len(W_law) and np.array_equal(res.waypoints, W_law[:m]):
                W = W_law  # the transit as the law put it (already clear): the approach is the law's
            else:
                W = task.exact_approach(scene, res.waypoints) if m < len(W_law) else np.array(res.waypoints)
            knots = res.path.knots
            nres = res
        P = P_law if np.array_equal(W, W_law) else tcp_positions(W, tcp)
        move = float(np.linalg.norm(P[1:] - P_law[1:], axis=1).max())
        jmove = float(np.abs(W - W_law).max())
        figs = {"tcp_move": move, "joint_move": jmove, "trust_tcp": cfg.trust_tcp, "trust_joint": cfg.trust_joint}
        if move > cfg.trust_tcp + 1e-6 or jmove > cfg.trust_joint + 1e-6:
            raise PlanningError("nudge", f"the nudge moved a waypoint's TCP {move * 1e3:.1f} mm and a joint "
                                         f"{jmove:.3f} rad (trust region {cfg.trust_tcp * 1e3:.0f} mm, "
                                         f"{cfg.trust_joint:.2f} rad)", {**partial, "nudge": nres}, figs)
        tp = realise(task.path_law(scene, W, knots, via))
    except PathLawError as e:
        raise PlanningError("nudge", f"path law: {e}", partial) from None
    nres = replace(nres, path=tp.path, moved_tcp=move, moved_joint=jmove)
    timings["nudge"] = time.perf_counter() - t0
    return _Shaped(W, W_law, nres, tp, move, law_move)


def _nudge_result(status, W, t0, clearance=(np.nan, np.nan), rounds=0, reason=""):
    """A :class:`~postproc.NudgeResult` for a nudge that is not the joint NLP's; its path and moves
    are set by :func:`_nudge` once the law is realised."""
    from postproc import NudgeResult

    return NudgeResult(status, "", np.array(W), None, 0.0, 0.0, float(clearance[0]), float(clearance[1]),
                       status != "failed", 0, rounds, 0.0, time.perf_counter() - t0, 0, reason)


def _nudge_planar(ctx: _Stage, W_law, P_law, tcp, t0, partial):
    """The "planar" nudge: the TCP polyline in the task's plane (postproc.planar), lifted by IK."""
    from postproc.planar import footprint, nudge_polyline_detour, shadows
    from postproc.taskpath import ik_points

    scene, task, cfg = ctx.scene, ctx.task, ctx.config
    R, z = task.planar_frame(scene)
    F, zr = footprint(get_tool(scene.tool), R)
    obstacles = shadows(scene.obstacles, (z + zr[0], z + zr[1]))
    pr, index = nudge_polyline_detour(P_law[:, :2], F, obstacles, ctx.spec.margin + task.planar_blend(),
                                      cfg.trust_tcp)
    if pr.status == "failed":
        raise PlanningError("nudge", f"planar nudge failed: {pr.reason}", partial,
                            {"clearance": pr.clearance_after, "trust_tcp": cfg.trust_tcp})
    W, via = np.array(W_law), None
    if pr.status == "solved":
        P = np.concatenate([pr.points, np.full((len(pr.points), 1), z)], axis=1)
        # seeds: a waypoint's own law configuration; an inserted point's, the waypoint before it
        seeds = W_law[np.searchsorted(index, np.arange(len(P)), side="right") - 1]
        Q = np.array(seeds)
        Q[1:-1] = ik_points(R, P[1:-1], seeds[1:-1], tcp, scene.start, "nudged point")
        W = Q[index]
        if len(P) > len(W_law):  # points inserted for a detour: the law's polyline has them too
            P[-1] = scene.target
            via = (P, Q)
    return W, _nudge_result(pr.status, W, t0, (pr.clearance_before, pr.clearance_after), pr.rounds, pr.reason), via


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


def _time_and_certify(ctx: _Stage, raw, ed, shaped: _Shaped, timings, t_all) -> Plan:
    from postproc import TimingError, time_law

    cfg = ctx.config
    tp = shaped.path
    partial = {"edit": ed, "nudge": shaped.nudge}
    t0 = time.perf_counter()
    try:
        traj = time_law(tp.path, ctx.limits, controller=cfg.controller, speed=cfg.speed, config=cfg.time_law)
    except TimingError as e:
        raise PlanningError("time_law", str(e), partial) from None
    timings["time_law"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    W = np.asarray(shaped.waypoints, float)
    # the certificate holds the controller to the full limits (the time law aimed at a fraction)
    cert = certify(traj.t, traj.q, traj.limits, ctx.checker, margin=ctx.spec.margin, dt=traj.dt,
                   start=ctx.start, goal=W[-1], path=tp.path, s=traj.s, task_checks=tp.check)
    ends = [c["value"] for c in cert.task if c["kind"] == "end"]
    if ends:
        goal_err = float(ends[0])
    else:  # a law without an end check (the default joint spline): the last sample's TCP to the target
        goal_err = float(np.linalg.norm(tcp_positions(traj.q[-1], get_tool(ctx.scene.tool).tcp) - ctx.scene.target))
    timings["certify"] = time.perf_counter() - t0
    partial.update(trajectory=traj, certificate=cert)
    if not cert.ok:
        raise PlanningError("certify", "; ".join(cert.reasons), partial)
    timings["total"] = time.perf_counter() - t_all
    return Plan(ctx.scene, raw, W, traj, cert, ed, shaped.nudge, timings, float(ctx.spec.margin), goal_err, cfg,
                ctx.spec, path=tp, law_waypoints=np.asarray(shaped.law_waypoints), nudge_move=shaped.nudge_move,
                law_move=shaped.law_move)
