"""The certificate of a sampled trajectory: limits and clearance, proven on the final samples.

:func:`certify` takes plain arrays (times ``t`` (n,) [s], joint samples ``q`` (n, 6) [rad]) as the
controller will play them, one sample per control period ``dt``, and checks:

- **positions** within ``limits.lower`` / ``limits.upper`` (the polyline between samples then
  stays inside too: the limits are a box);
- **velocity, acceleration, jerk** as the controller sees them: first, second and third finite
  differences at ``dt``, of the samples padded with 3 copies of the first sample before and of
  the last after (the robot rests there), within ``limits.velocity`` / ``acceleration`` /
  ``jerk`` of every joint;
- **rest** at both ends: the first and last step move at most ``jerk * dt^2`` per period (what the
  jerk limit allows from rest);
- **clearance** >= ``margin`` for every link and the tool against the obstacles and the table
  (and the self-collision pairs), **between samples too**: the joint-space polyline through the
  samples is certified by :meth:`~safety.CollisionChecker.check_path` (sphere bounds, exact
  distances and a motion bound between configurations);
- optionally: the first sample equals ``start``, the last equals ``goal``, and the samples lie on
  a given path (``path(s) == q``);
- optionally, **the task's checks on every sample** (``task_checks``: a callable that measures
  what the task's path law promises, such as the pen's distance to the drawing plane or the
  descent's distance to its vertical line; each result names its figure, its limit and where the
  worst sample is). A check over its limit fails the certificate.

Clearance on many samples is made cheap without losing the proof: the samples are *thinned* to
anchors such that every sample lies within ``eps_j`` (per joint) of the chord between its two
anchors; the dense polyline then stays within ``delta = max_pairs sum_j eps_j R_pj`` [m] of the
anchor polyline in the workspace (``R_pj`` is the checker's motion bound of pair p per unit of
joint j), so certifying the anchors at ``margin + delta`` certifies the samples at ``margin``.
``delta`` is kept under ``thin_tol``. If the thinned check fails, the full sample polyline is
checked, so thinning never turns a good trajectory into a failed one. The check asks for the
margin only (``tighten=0``), with ``second_order=True`` (a body-box pair with exact ends is also
bounded along its segment by python-fcl's witness directions at the ends, second order in the
step; a bound within 1 cm of the margin gets exact ends only where it could be the reported
minimum) and pieces of at most 5 cm of motion bound: ``min_clearance`` is a valid lower bound,
not the tightest one; ``min_sample_clearance`` gives the exact distances met.

Expected failures are values: the :class:`Certificate` says ``ok=False`` and lists its reasons.
Misuse (bad shapes, NaN, wrong types) raises :class:`~safety.errors.InvalidInputError`.

    >>> cert = certify(traj.t, traj.q, load_ur5().limits, CollisionChecker(scene), margin=0.01)
    >>> cert.ok, cert.min_clearance, cert.jerk_ratio
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .errors import InvalidInputError
from .robot import JOINT_NAMES, Limits

__all__ = ["Certificate", "certify", "thin_samples"]

_PAD = 3
_RATIO_TOL = 1e-9  # relative slack on the limits for floating-point rounding
_STEP = 0.05  # [m] check_path's pre-subdivision of the anchors' polyline (its default 0.02)


@dataclass(frozen=True, repr=False)
class Certificate:
    """What was proven about a sampled trajectory.

    Attributes:
        ok: True when every check passed.
        reasons: Why not (empty when ok), one readable sentence per failed check.
        min_clearance: Certified lower bound [m] on the clearance over the whole motion, samples
            and the polyline between them (``-inf`` if a sample collides; meaningful when the
            clearance check passed, otherwise the figure where it failed).
        min_sample_clearance: Smallest exact (fcl) distance [m] met at a checked configuration.
        clearance_where: (time [s], (body, body)) of the binding pair.
        velocity_ratio, acceleration_ratio, jerk_ratio: Largest |finite difference| / limit.
        velocity_where, acceleration_where, jerk_where: (time [s], joint index) of each maximum.
        position_excess: Largest excursion [rad] beyond a position limit (0 when inside).
        position_where: (time [s], joint index) of it (None when inside).
        start_speed, end_speed: Largest joint speed [rad/s] of the first and last step.
        start_error, goal_error: max |q[0] - start|, max |q[-1] - goal| [rad] (None if not given).
        path_error: max |q - path(s)| [rad] (None if no path was given).
        margin: The clearance margin [m] certified against.
        n_samples: Samples checked; dt: control period [s]; duration: ``t[-1] - t[0]`` [s].
        n_clearance_configs: Configurations the clearance proof used (anchors and bisection points).
        thin_inflation: delta [m] added to the margin for the thinned anchors (0: not thinned).
        task: The task's checks on the samples, one dict each: ``name``, ``value`` (the worst
            sample's figure), ``limit``, ``unit`` ("m" or "deg"), ``where`` (its time [s]), ``ok``
            (empty when none were asked).
        timings_ms: Wall time [ms] of the limit checks and the clearance proof.
    """

    ok: bool
    reasons: tuple[str, ...]
    min_clearance: float
    min_sample_clearance: float
    clearance_where: tuple
    velocity_ratio: float
    velocity_where: tuple
    acceleration_ratio: float
    acceleration_where: tuple
    jerk_ratio: float
    jerk_where: tuple
    position_excess: float
    position_where: tuple | None
    start_speed: float
    end_speed: float
    start_error: float | None
    goal_error: float | None
    path_error: float | None
    margin: float
    n_samples: int
    dt: float
    duration: float
    n_clearance_configs: int
    thin_inflation: float
    task: tuple = ()
    timings_ms: dict = field(default_factory=dict, compare=False)

    def summary(self) -> str:
        """A few readable lines: the verdict, the figures and the reasons."""
        def at(where):
            return f"t={where[0]:.3f} s, {JOINT_NAMES[where[1]]}"

        pair = self.clearance_where[1]
        lines = [
            (f"Certificate: {'OK' if self.ok else 'FAILED'} ({self.n_samples} samples, dt={self.dt} s, "
            f"duration {self.duration:.3f} s)"),
            (f"  clearance >= {self.min_clearance * 1e3:.2f} mm (margin {self.margin * 1e3:.1f} mm) at "
            f"t={self.clearance_where[0]:.3f} s, {pair[0]} - {pair[1]}"),
            (f"  velocity {self.velocity_ratio:.3f} of limit ({at(self.velocity_where)}), acceleration "
            f"{self.acceleration_ratio:.3f} ({at(self.acceleration_where)}), jerk {self.jerk_ratio:.3f} "
            f"({at(self.jerk_where)})"),
            (f"  position excess {self.position_excess:.3g} rad; rest: start {self.start_speed:.3g} rad/s, "
            f"end {self.end_speed:.3g} rad/s"),
        ]
        extra = [f"{n} {v:.3g} rad" for n, v in (("start error", self.start_error), ("goal error", self.goal_error),
                                                 ("path error", self.path_error)) if v is not None]
        if extra:
            lines.append("  " + ", ".join(extra))
        for c in self.task:
            scale, u = (1e3, "mm") if c["unit"] == "m" else (1.0, "deg")
            lines.append(f"  task {c['name']}: {c['value'] * scale:.4g} {u} (limit {c['limit'] * scale:.4g} {u}) at "
                         f"t={c['where']:.3f} s{'' if c['ok'] else '  FAILED'}")
        lines += [f"  - {r}" for r in self.reasons]
        return "\n".join(lines)

    def figures(self) -> dict:
        """The headline figures as plain numbers (for file headers and logs)."""
        return {
            "ok": self.ok, "margin_m": self.margin, "min_clearance_m": round(self.min_clearance, 6),
            "clearance_pair": list(self.clearance_where[1]),
            "clearance_where_s": round(float(self.clearance_where[0]), 4), "velocity_ratio": round(self.velocity_ratio, 4),
            "acceleration_ratio": round(self.acceleration_ratio, 4), "jerk_ratio": round(self.jerk_ratio, 4),
            "position_excess_rad": self.position_excess, "n_samples": self.n_samples, "dt_s": self.dt,
            "task": {c["name"]: {"value": float(f"{c['value']:.4g}"),
                                 "limit": c["limit"], "unit": c["unit"], "where_s": round(c["where"], 4),
                                 "ok": c["ok"]} for c in self.task},
        }

    def __repr__(self) -> str:
        head = (f"Certificate(ok={self.ok}, min_clearance={self.min_clearance * 1e3:.2f} mm, "
                f"v/a/j ratios={self.velocity_ratio:.3f}/{self.acceleration_ratio:.3f}/{self.jerk_ratio:.3f}, "
                f"n_samples={self.n_samples}")
        return head + (f", reasons={list(self.reasons)})" if self.reasons else ")")


def _array(name: str, value, shape_tail: tuple, min_len: int = 1) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError(name, "an array of numbers", type(value).__name__) from None
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail or len(a) < min_len:
        want = f"shape ({'n' if not shape_tail else 'n, ' + ', '.join(map(str, shape_tail))})"
        raise InvalidInputError(name, f"{want} with n >= {min_len}", f"shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InvalidInputError(name, "finite values", "NaN or inf")
    return a


def thin_samples(q: np.ndarray, pair_radii: np.ndarray, tol: float, max_stride: int = 256):
    """Anchors among the samples such that the sample polyline stays within ``tol`` [m] of theirs.

    Args:
        q: (n, 6) samples [rad].
        pair_radii: (P, 6) motion bounds [m/rad] of the checked pairs.
        tol: Largest workspace deviation [m] allowed.
        max_stride: Longest window in samples.

    Returns:
        (anchors, delta): sorted sample indices (first and last included) and the largest
        ``max_p sum_j eps_j R_pj`` [m] over the windows between consecutive anchors, where
        ``eps_j`` is the largest deviation of a sample from the time-linear chord in joint j.
    """
    n = len(q)
    if n <= 2:
        return np.arange(n), 0.0
    Rt = pair_radii.T  # (6, P)
    levels = {}
    h = 1
    while h < min(max_stride, n - 1):
        h *= 2
    top = h
    # every level's windows at once: window (a, b = min(a + h, n - 1)) of level h covers samples a..b;
    # their deviations from the chords in one flat gather, the largest per window by one reduceat
    hs = [top >> i for i in range(top.bit_length() - 1)]  # top, top / 2, ..., 2
    A = [np.arange(0, n - 1, hh) for hh in hs]
    a = np.concatenate(A)
    b = np.minimum(a + np.repeat(hs, [len(x) for x in A]), n - 1)
    cnt = b - a + 1
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    w = np.repeat(np.arange(len(a)), cnt)
    # (np.take gathers the same values as indexing, several times faster on rows)
    aw = np.take(a, w)
    k = aw + (np.arange(len(w)) - np.take(start, w))  # the samples a..b of each window
    lam = (k - aw) / np.take(np.maximum(b - a, 1), w)
    qa = np.take(q, a, axis=0)
    chord = np.take(qa, w, axis=0) + lam[:, None] * np.take(np.take(q, b, axis=0) - qa, w, axis=0)
    dev = np.take(q, k, axis=0) - chord
    np.abs(dev, out=dev)
    eps = np.maximum.reduceat(dev, start, axis=0)  # (windows, 6)
    i0 = 0
    for hh, x in zip(hs, A):
        levels[hh] = (eps[i0:i0 + len(x)] @ Rt).max(axis=1)  # (W,)
        i0 += len(x)
    # descend from the top level: a window within tol is kept (its two ends become anchors), any
    # other splits into its two halves; at h = 2 a split window keeps its single intervals (exact, no
    # deviation). A few hundred windows at most, visited in plain Python (each level's figures as a list)
    marks = [0, n - 1]
    delta = 0.0
    idx = list(range(len(levels[top]))) if top >= 2 else []
    h = top
    last = n - 1
    while h >= 2 and idx:
        infl = levels[h].tolist()
        nxt = []
        for i in idx:
            a = i * h
            if a >= last:  # a window that starts past the samples
                continue
            v = infl[i]
            if v <= tol:
                marks += (a, min(a + h, last))
                if v > delta:
                    delta = v
            else:
                if h == 2:
                    marks += (a, min(a + 1, last), min(a + 2, last))
                nxt.append(i)
        idx = [2 * i for i in nxt] + [2 * i + 1 for i in nxt]
        h //= 2
    keep = np.zeros(n, bool)
    keep[marks] = True
    marks = keep
    return np.flatnonzero(marks), delta


def certify(t, q, limits: Limits, checker, margin: float = 0.01, dt: float | None = None, start=None,
            goal=None, start_tol: float = 1e-6, goal_tol: float = 1e-6, path=None, s=None,
            path_tol: float = 1e-9, thin_tol: float = 5e-4, task_checks=None) -> Certificate:
    """Certify a sampled trajectory: limits, rest, clearance between samples, start and goal.

    Args:
        t: (n,) sample times [s] at the control period, n >= 2.
        q: (n, 6) joint samples [rad], as the controller plays them.
        limits: The joint limits to certify against (:class:`~safety.Limits`).
        checker: A :class:`~safety.CollisionChecker` for the scene (obstacles, table, tool).
        margin: Clearance [m] that every body must keep, between samples too; >= 0.
        dt: Control period [s]; default: the spacing of ``t`` (which must be uniform).
        start: (6,) configuration [rad] the first sample must equal (optional).
        goal: (6,) configuration [rad] the last sample must equal (optional).
        start_tol: Largest joint error [rad] allowed for the start.
        goal_tol: Largest joint error [rad] allowed for the goal.
        path: Optional callable ``path(s) -> (n, 6)``; with ``s`` (n,), checks that the samples
            lie on it within ``path_tol`` [rad].
        thin_tol: Largest workspace deviation [m] accepted when thinning samples for the
            clearance proof (0 disables thinning).
        task_checks: Optional callable ``task_checks(q, s, t) -> list of dicts`` (keys ``name``,
            ``value``, ``limit``, ``unit``, ``where``, ``ok``), the task's checks on the samples
            (``s`` is None when no path was given); any with ``ok`` False fails the certificate.

    Returns:
        A :class:`Certificate` (``ok`` False with reasons when a check fails).

    Raises:
        InvalidInputError: malformed input (shapes, NaN, types, non-positive dt, negative margin).
    """
    t0 = time.perf_counter()
    t = _array("t", t, (), 2)
    q = _array("q", q, (6,), 2)
    if len(t) != len(q):
        raise InvalidInputError("t", f"{len(q)} times (one per sample of q)", f"{len(t)} times")
    if not isinstance(limits, Limits):
        raise InvalidInputError("limits", "a safety.Limits", type(limits).__name__)
    if not hasattr(checker, "check_path"):
        raise InvalidInputError("checker", "a safety.CollisionChecker", type(checker).__name__)
    if not (np.isfinite(margin) and margin >= 0):
        raise InvalidInputError("margin", "a clearance >= 0 [m]", margin)
    for name, v in (("start_tol", start_tol), ("goal_tol", goal_tol), ("path_tol", path_tol), ("thin_tol", thin_tol)):
        if not (np.isfinite(v) and v >= 0):
            raise InvalidInputError(name, "a number >= 0", v)
    n = len(q)
    reasons: list[str] = []
    steps = np.diff(t)
    if dt is None:
        dt = float((t[-1] - t[0]) / (n - 1))
    if not (np.isfinite(dt) and dt > 0):
        raise InvalidInputError("dt", "a control period > 0 [s]", dt)
    dt = float(dt)
    if np.max(np.abs(steps - dt)) > 1e-9 + 1e-6 * dt:
        k = int(np.argmax(np.abs(steps - dt)))
        reasons.append(f"samples are not one control period apart: t[{k + 1}] - t[{k}] = {steps[k]:.6g} s, "
                       f"dt = {dt:.6g} s")

    def time_of(i):
        return float(t[int(min(max(i, 0), n - 1))])  # np.clip's value, for a plain number

    # positions
    over = np.maximum(limits.lower - q, q - limits.upper)
    excess = float(max(over.max(), 0.0))
    position_where = None
    if excess > 0:
        i, j = divmod(int(np.argmax(over)), 6)
        position_where = (time_of(i), j)
        reasons.append(f"position limit exceeded by {excess:.4g} rad at t={t[i]:.3f} s ({JOINT_NAMES[j]})")

    # finite differences (padded with rest), as the controller sees them
    Q = np.concatenate([np.repeat(q[:1], _PAD, 0), q, np.repeat(q[-1:], _PAD, 0)])
    d = Q
    figs = {}
    for order, name, lim in ((1, "velocity", limits.velocity), (2, "acceleration", limits.acceleration),
                             (3, "jerk", limits.jerk)):
        d = d[1:] - d[:-1]  # np.diff's operation
        r = np.abs(d)
        r /= dt**order
        r /= lim
        i, j = divmod(int(np.argmax(r)), 6)
        ratio = float(r[i, j])
        where = (time_of(i - _PAD + order / 2), j)  # the difference spans padded samples i..i+order
        figs[name] = (ratio, where)
        if ratio > 1 + _RATIO_TOL:
            reasons.append(f"{name} {ratio:.3f} x the limit ({ratio * lim[j]:.4g} > {lim[j]:.4g}) at "
                           f"t={where[0]:.3f} s ({JOINT_NAMES[j]})")
    rest = limits.jerk * dt**2
    first, last = np.abs(q[1] - q[0]) / dt, np.abs(q[-1] - q[-2]) / dt  # each made once: the same speeds
    start_speed = float(first.max())
    end_speed = float(last.max())
    rest_tol = rest * (1 + _RATIO_TOL)
    if (first > rest_tol).any():
        reasons.append(f"does not start at rest: first step at {start_speed:.4g} rad/s "
                       f"(at most jerk*dt^2 = {rest.min():.3g} rad/s from rest)")
    if (last > rest_tol).any():
        reasons.append(f"does not end at rest: last step at {end_speed:.4g} rad/s "
                       f"(at most jerk*dt^2 = {rest.min():.3g} rad/s into rest)")

    # start, goal, path
    start_error = goal_error = path_error = None
    if start is not None:
        start_error = float(np.max(np.abs(q[0] - _array("start", [start], (6,))[0])))
        if start_error > start_tol:
            reasons.append(f"first sample is {start_error:.3g} rad from the start (tolerance {start_tol:.1g})")
    if goal is not None:
        goal_error = float(np.max(np.abs(q[-1] - _array("goal", [goal], (6,))[0])))
        if goal_error > goal_tol:
            reasons.append(f"last sample is {goal_error:.3g} rad from the goal (tolerance {goal_tol:.1g})")
    if (path is None) != (s is None):
        raise InvalidInputError("path" if path is None else "s", "path and s given together", "only one of them")
    if path is not None:
        if not callable(path):
            raise InvalidInputError("path", "a callable path(s) -> (n, 6)", type(path).__name__)
        s = _array("s", s, (), n)
        if len(s) != n:
            raise InvalidInputError("s", f"{n} path parameters (one per sample)", f"{len(s)} values")
        on = np.asarray(path(s), float)
        if on.shape != q.shape:
            raise InvalidInputError("path", f"path(s) of shape {q.shape}", f"shape {on.shape}")
        path_error = float(np.max(np.abs(on - q)))
        if path_error > path_tol:
            k = int(np.argmax(np.abs(on - q).max(axis=1)))
            reasons.append(f"samples leave the path by {path_error:.3g} rad (t={t[k]:.3f} s, tolerance {path_tol:.1g})")
    task = ()
    if task_checks is not None:
        if not callable(task_checks):
            raise InvalidInputError("task_checks", "a callable task_checks(q, s, t) -> list of dicts",
                                    type(task_checks).__name__)
        task = tuple(dict(c) for c in task_checks(q, s, t))
        for c in task:
            if not c.get("ok", False):
                scale, u = (1e3, "mm") if c.get("unit") == "m" else (1.0, "deg")
                reasons.append(f"task check {c['name']}: {c['value'] * scale:.4g} {u} > {c['limit'] * scale:.4g} {u} "
                               f"at t={c['where']:.3f} s")
    t1 = time.perf_counter()

    # clearance, certified between samples
    pc, anchors, delta = None, np.arange(n), 0.0
    if thin_tol > 0 and n > 2:
        anchors, delta = thin_samples(q, checker.pair_radii, thin_tol)
        pc = checker.check_path(q[anchors], margin + delta, tighten=0.0, step=_STEP, second_order=True)
        if not pc.ok:  # thinning only ever costs the inflation: decide on the full polyline
            pc, anchors, delta = None, np.arange(n), 0.0
    if pc is None:
        pc = checker.check_path(q, margin, tighten=0.0, step=_STEP, second_order=True)
    seg = int(pc.where[0]) if pc.where and pc.where[0] is not None else 0
    pair = tuple(pc.where[1]) if pc.where else ("", "")
    clearance_where = (time_of(anchors[min(max(seg, 0), len(anchors) - 1)]), pair)
    min_clearance = float(pc.clearance_bound - delta)
    if not pc.ok:
        reasons.append(f"clearance not certified: {pc.reason} (sample polyline, t={clearance_where[0]:.3f} s)")
    t2 = time.perf_counter()

    return Certificate(
        ok=not reasons, reasons=tuple(reasons), min_clearance=min_clearance,
        min_sample_clearance=float(pc.min_sample_clearance), clearance_where=clearance_where,
        velocity_ratio=figs["velocity"][0], velocity_where=figs["velocity"][1],
        acceleration_ratio=figs["acceleration"][0], acceleration_where=figs["acceleration"][1],
        jerk_ratio=figs["jerk"][0], jerk_where=figs["jerk"][1],
        position_excess=excess, position_where=position_where, start_speed=start_speed, end_speed=end_speed,
        start_error=start_error, goal_error=goal_error, path_error=path_error, margin=float(margin),
        n_samples=n, dt=dt, duration=float(t[-1] - t[0]), n_clearance_configs=int(pc.n_configs),
        thin_inflation=float(delta), task=task, timings_ms={"limits": 1e3 * (t1 - t0), "clearance": 1e3 * (t2 - t1)},
    )
