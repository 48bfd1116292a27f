"""Export a timed trajectory: a URScript program for the UR controller, CSV and JSON of the samples.

The URScript program stays small however long the motion: it holds no line per sample but
**piecewise quintic polynomials in time**, evaluated tick by tick on the controller::

    def editmp_move():
      # header: limits, time law, certificate figures, scene
      movej([start], a=..., v=...)
      # segment k: ticks a..b-1
      i = 0
      while i < L:                       # L = b - a ticks
        u = i * 1/L
        j0 = c0 + u * (c1 + u * (c2 + u * (c3 + u * (c4 + u * c5))))
        ...                              # j1 .. j5
        servoj([j0, j1, j2, j3, j4, j5], 0, 0, dt, lookahead, gain)
        i = i + 1
      end
      ...                                # further segments
      # hold the goal while the servo filter settles, then leave servo mode
      ...
      stopj(...)
    end

Each segment is the quintic Hermite interpolant of the trajectory between two ticks (position,
velocity and acceleration of the time law matched there, so the played motion is C2 across
segments); segments are grown greedily as long as every tick inside is reproduced within
``fit_tol`` [rad]. The written text is parsed back (:func:`read_urscript`), evaluated at every tick
exactly as the controller would (in double precision), and checked before the file is written:
every target within ``max_error`` (1e-6 rad) of its sample, and the finite-difference velocity,
acceleration and jerk of the played targets within the trajectory's limits. (A fit error of
1e-7 rad over a few ticks is already a few rad/s^3 of jerk at 2 ms, so the jerk check, not the
position one, is what usually binds; when it fails the fit is redone ten times tighter.)
Coefficients are written as plain decimals with 15 places. Files are written atomically.
"""

from __future__ import annotations

import csv
import functools
import io
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from safety import EditMPError, InvalidInputError
from safety.scene import atomic_write_text

from .timing import CONTROLLER_PERIODS, Trajectory, finite_differences

__all__ = ["ExportError", "UrscriptProgram", "read_urscript", "to_csv", "to_json", "to_urscript"]

#: Joint acceleration [rad/s^2] and speed [rad/s] of the ``movej`` to the start (not certified).
MOVEJ_ACCELERATION = 1.0
MOVEJ_SPEED = 0.5
_ERR_MARK = "@max_error@"
_HERMITE_ORDER = 3  # derivatives matched at segment ends: position, velocity, acceleration (quintic, C2)


class ExportError(EditMPError):
    """A program could not be written so that it reproduces the trajectory.

    Attributes:
        reason: Why, in words.
    """

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(f"export: {reason}")


# ---------------------------------------------------------------------------------------------
# piecewise quintic fit
# ---------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=4)
def _hermite_matrix(r: int) -> np.ndarray:
    """M (r, r) with c_high = M @ (end conditions - contribution of c_low) for Hermite order r.

    The interpolant of degree 2r - 1 on u in [0, 1] has c_k = D_k(0) / k! for k < r (the start's
    derivatives); the top coefficients c_r .. c_{2r-1} follow from the end's derivatives through the
    constant matrix F[k, m] = m! / (m - k)! (k < r <= m), inverted once.
    """
    F = np.array([[math.perm(m, k) for m in range(r, 2 * r)] for k in range(r)], dtype=float)
    return np.linalg.inv(F)


def _hermite(D, a: int, b: int, dt: float) -> np.ndarray:
    """Hermite coefficients (6 joints, 2r powers of u) on u in [0, 1] from tick a to tick b.

    ``D`` is the list [q, qd, qdd(, qddd)] of (n, 6) arrays; r = len(D) derivatives are matched at
    both ends (r = 3: quintic, C2; r = 4: septic, C3).
    """
    r = len(D)
    h = (b - a) * dt
    scale = [h**k for k in range(r)]
    start = np.stack([D[k][a] * scale[k] for k in range(r)])  # (r, 6): d^k/du^k at u = 0
    end = np.stack([D[k][b] * scale[k] for k in range(r)])
    low = start / np.array([math.factorial(k) for k in range(r)], dtype=float)[:, None]  # c_0 .. c_{r-1}
    # contribution of the low coefficients to the end derivatives: sum_{m<r} m!/(m-k)! c_m
    G = np.array([[math.perm(m, k) for m in range(r)] for k in range(r)], dtype=float)
    high = _hermite_matrix(r) @ (end - G @ low)
    return np.concatenate([low, high]).T


def _horner(coefs: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Evaluate (6, d+1) coefficients at u (k,) like the program does: (k, 6)."""
    val = np.broadcast_to(coefs[:, -1], (len(u), coefs.shape[0])).copy()
    for m in range(coefs.shape[1] - 2, -1, -1):
        val = coefs[:, m] + u[:, None] * val
    return val


def _piece_error(D, a: int, b: int, dt: float) -> float:
    u = np.arange(b - a + 1) * (1.0 / (b - a))
    return float(np.max(np.abs(_horner(_hermite(D, a, b, dt), u) - D[0][a:b + 1])))


def _segments(D, dt: float, tol: float) -> list[tuple[int, int]]:
    """Greedy split of ticks 0..N into (a, b) pieces whose Hermite interpolant stays within tol."""
    N = len(D[0]) - 1
    out, a = [], 0
    while a < N:
        good, step = a + 1, 1
        while a + step <= N and _piece_error(D, a, a + step, dt) <= tol:
            good = a + step
            step *= 2
        lo, hi = good, min(a + step, N + 1)
        while hi - lo > 1:
            m = (lo + hi) // 2
            if _piece_error(D, a, m, dt) <= tol:
                lo = m
            else:
                hi = m
        out.append((a, lo))
        a = lo
    return out


# ---------------------------------------------------------------------------------------------
# URScript text
# ---------------------------------------------------------------------------------------------


def _num(x: float) -> str:
    """A plain decimal literal (no exponent), absolute precision 1e-15."""
    s = f"{float(x):.15f}".rstrip("0")
    s = s + "0" if s.endswith(".") else s
    return "0.0" if s in ("-0.0", "0.0") else s


def _vec(v) -> str:
    return "[" + ", ".join(_num(x) for x in v) + "]"


def _check_number(name: str, value, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not np.isfinite(value) or not (lo <= value <= hi):
        raise InvalidInputError(name, f"a number in [{lo}, {hi}]", value)
    return float(value)


def _header_lines(traj: Trajectory, header: dict | None, extra: list[str]) -> list[str]:
    lim = traj.limits
    info = traj.info
    lines = [
        "EditMP trajectory program, written by postproc.export.to_urscript",
        *extra,
        "limits (rad, rad/s, rad/s^2, rad/s^3):",
        f"  lower {np.round(lim.lower, 6).tolist()}",
        f"  upper {np.round(lim.upper, 6).tolist()}",
        f"  velocity {np.round(lim.velocity, 6).tolist()}",
        f"  acceleration {np.round(lim.acceleration, 6).tolist()}",
        f"  jerk {np.round(lim.jerk, 6).tolist()}",
        (f"time law: method {info.method}, TOPPRA {info.toppra_duration:.3f} s, filter {info.filter_width:.3f} s, "
        f"slowdown {info.slowdown:.4f}, ratios v/a/j {info.ratios['velocity']:.4f}/"
        f"{info.ratios['acceleration']:.4f}/{info.ratios['jerk']:.4f}"),
        "the movej to the start is not part of the certified motion",
    ]
    for key, value in (header or {}).items():
        if not isinstance(key, str) or not key or any(c in key for c in "\r\n"):
            raise InvalidInputError("header", "a dict with non-empty one-line string keys", key)
        text = value if isinstance(value, str) else json.dumps(value, default=_json_default)
        lines.append(f"{key}: " + text.replace("\r", " ").replace("\n", " "))
    return ["  # " + ln for ln in lines]


def _json_default(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if hasattr(x, "to_dict"):
        return x.to_dict()
    if hasattr(x, "figures"):
        return x.figures()
    return repr(x)


def _program(traj: Trajectory, segs, coefs, lookahead: float, gain: float, header_lines: list[str]) -> str:
    dt = traj.dt
    tail = f"0, 0, {_num(dt)}, {_num(lookahead)}, {_num(gain)}"
    hold = max(math.ceil(2 * lookahead / dt), 1)
    out = ["def editmp_move():", *header_lines,
           f"  movej({_vec(traj.q[0])}, a={_num(MOVEJ_ACCELERATION)}, v={_num(MOVEJ_SPEED)})"]
    for k, ((a, b), c) in enumerate(zip(segs, coefs)):
        L = b - a
        out += [f"  # segment {k}: ticks {a}-{b - 1}", "  i = 0", f"  while i < {L}:",
                f"    u = i * {_num(1.0 / L)}"]
        for j in range(6):
            expr = _num(c[j, -1])
            for m in range(c.shape[1] - 2, -1, -1):
                expr = f"{_num(c[j, m])} + u * ({expr})"
            out.append(f"    j{j} = {expr}")
        out += [f"    servoj([j0, j1, j2, j3, j4, j5], {tail})", "    i = i + 1", "  end"]
    out += [f"  # last tick {len(traj.q) - 1}, then hold the goal while the servo filter settles",
            "  i = 0", f"  while i < {hold + 1}:", f"    servoj({_vec(traj.q[-1])}, {tail})",
            "    i = i + 1", "  end", f"  stopj({_num(MOVEJ_ACCELERATION * 2)})", "end", ""]
    return "\n".join(out)


@dataclass(frozen=True)
class UrscriptProgram:
    """A program written by :func:`to_urscript`, read back.

    Attributes:
        start: (6,) target of the ``movej`` [rad].
        segments: list of (L, u_step, coefs (6, d+1)) per segment: L ticks with ``u = i * u_step``,
            coefficients of u^0 .. u^d per joint (d = 5).
        goal: (6,) the held final target [rad]; hold: ticks it is held (the first is the last tick).
        dt, lookahead, gain: the ``servoj`` arguments.
        header: the comment lines of the header (before the ``movej``).
    """

    start: np.ndarray
    segments: list
    goal: np.ndarray
    hold: int
    dt: float
    lookahead: float
    gain: float
    header: list

    def samples(self) -> np.ndarray:
        """Targets (N+1, 6) of every tick, evaluated as the controller does (segments, then the goal)."""
        parts = [_horner(c, np.arange(L) * step) for L, step, c in self.segments]
        return np.concatenate(parts + [self.goal[None]])

    @property
    def n_segments(self) -> int:
        return len(self.segments)


_NUM = r"-?\d+(?:\.\d+)?"


def read_urscript(path) -> UrscriptProgram:
    """Parse a program written by :func:`to_urscript` (for tests and inspection).

    ``read_urscript(path).samples()`` gives the target of every tick, evaluated as the
    controller evaluates the polynomials.

    Raises:
        InvalidInputError: if the file is not such a program.
    """
    return _parse(Path(path).read_text(), str(path))


def _parse(text: str, path: str = "<text>") -> UrscriptProgram:
    lines = text.splitlines()
    if not lines or lines[0].strip() != "def editmp_move():" or "end" not in (ln.strip() for ln in lines[-2:]):
        raise InvalidInputError("path", "a program written by to_urscript (def editmp_move(): ... end)", path)
    header = []
    for ln in lines[1:]:
        if not ln.strip().startswith("# "):
            break
        header.append(ln.strip()[2:])
    mv = re.search(r"movej\(\[([^\]]*)\]", text)
    if not mv:
        raise InvalidInputError("path", "a movej to the start", path)
    start = np.array([float(x) for x in mv.group(1).split(",")])
    segments = []
    seg_re = re.compile(r"while i < (\d+):\n\s+u = i \* (" + _NUM + r")\n((?:\s+j\d = .*\n){6})")
    for m in seg_re.finditer(text):
        L, step = int(m.group(1)), float(m.group(2))
        rows = []
        for ln in m.group(3).strip().splitlines():
            nums = [float(x) for x in re.findall(r"(?<![\w.])" + _NUM, ln.split("=", 1)[1])]
            rows.append(nums)
        segments.append((L, step, np.array(rows)))
    hold_m = re.search(r"while i < (\d+):\n\s+servoj\(\[([^\]]*)\], (" + _NUM + r"), (" + _NUM + r"), (" + _NUM
                       + r"), (" + _NUM + r"), (" + _NUM + r")\)", text)
    if not hold_m or not segments:
        raise InvalidInputError("path", "segments and a final hold", path)
    goal = np.array([float(x) for x in hold_m.group(2).split(",")])
    return UrscriptProgram(start, segments, goal, int(hold_m.group(1)), float(hold_m.group(5)),
                           float(hold_m.group(6)), float(hold_m.group(7)), header)


def to_urscript(traj: Trajectory, path, controller: str | None = None, lookahead: float = 0.1,
                gain: float = 300, header: dict | None = None, fit_tol: float = 5e-7,
                max_error: float = 1e-6) -> Path:
    """Write ``traj`` as a URScript program ``def editmp_move(): ... end`` to ``path``.

    Args:
        traj: A :class:`~postproc.timing.Trajectory` (its samples are the certified ones).
        path: Output file (written atomically).
        controller: ``"cb3"`` or ``"e-series"``; must be the one the trajectory was timed for
            (default: that one).
        lookahead: ``servoj`` lookahead time [s], in [0.03, 0.2].
        gain: ``servoj`` gain, in [100, 2000].
        header: Extra header entries (certificate figures, scene, ...): ``key: value`` comment
            lines, values as JSON.
        fit_tol: Fit tolerance [rad] per tick of the polynomial segments.
        max_error: Largest error [rad] allowed between the program's targets and the samples.

    Returns:
        The path written.

    Raises:
        InvalidInputError: bad trajectory, controller, lookahead, gain, header or tolerances.
        ExportError: the program cannot reproduce the samples within ``max_error`` and the limits.
    """
    if not isinstance(traj, Trajectory):
        raise InvalidInputError("traj", "a postproc.Trajectory", type(traj).__name__)
    controller = traj.controller if controller is None else controller
    if controller not in CONTROLLER_PERIODS:
        raise InvalidInputError("controller", f"one of {sorted(CONTROLLER_PERIODS)}", controller)
    if controller != traj.controller:
        raise InvalidInputError("controller", f"'{traj.controller}', the controller the trajectory was timed for "
                                f"(dt = {traj.dt} s); time it again for '{controller}'", controller)
    lookahead = _check_number("lookahead", lookahead, 0.03, 0.2)
    gain = _check_number("gain", gain, 100, 2000)
    max_error = _check_number("max_error", max_error, 1e-12, 1e-3)
    fit_tol = _check_number("fit_tol", fit_tol, 1e-12, max_error)
    if header is not None and not isinstance(header, dict):
        raise InvalidInputError("header", "a dict or None", type(header).__name__)
    q, dt = traj.q, traj.dt
    D = [traj.q, traj.qd, traj.qdd, traj.qddd][:_HERMITE_ORDER]
    lim = traj.limits
    problem = ""
    for _ in range(4):
        segs = _segments(D, dt, fit_tol)
        coefs = [_hermite(D, a, b, dt) for a, b in segs]
        # header first without the fit figures, to measure the program, then the final text
        extra = [(f"controller {controller}, dt {dt} s, {len(q)} ticks, duration {traj.duration:.3f} s, "
                 f"{len(segs)} quintic segments (C2), fit tolerance {fit_tol:.1e} rad, max error {_ERR_MARK} rad"),
                 f"servoj: lookahead_time {lookahead} s, gain {gain}"]
        text = _program(traj, segs, coefs, lookahead, gain, _header_lines(traj, header, extra))
        prog = _parse(text)
        played = prog.samples()
        err = float(np.max(np.abs(played - q)))
        d1, d2, d3 = finite_differences(played, dt)
        ratios = [float(np.max(np.abs(d) / li)) for d, li in ((d1, lim.velocity), (d2, lim.acceleration),
                                                              (d3, lim.jerk))]
        start_err = float(np.max(np.abs(prog.start - q[0])))
        if err <= max_error and start_err <= max_error and max(ratios) <= 1.0:
            atomic_write_text(path, text.replace(_ERR_MARK, f"{err:.2e}", 1))
            return Path(path)
        problem = (f"max error {err:.3g} rad (allowed {max_error:.1g}), finite-difference ratios v/a/j "
                   f"{ratios[0]:.4f}/{ratios[1]:.4f}/{ratios[2]:.4f}")
        fit_tol /= 10
    raise ExportError(f"program does not reproduce the trajectory: {problem}")


def _sample_table(traj: Trajectory) -> tuple[list[str], np.ndarray]:
    cols = ["t", "s"] + [f"{name}{j}" for name in ("q", "qd", "qdd", "qddd") for j in range(6)]
    data = np.column_stack([traj.t, traj.s, traj.q, traj.qd, traj.qdd, traj.qddd])
    return cols, data


def to_csv(traj: Trajectory, path) -> Path:
    """Write the samples as CSV: columns t, s, q0..q5, qd0..5, qdd0..5, qddd0..5 (SI units).

    Values are written with full precision (``repr``), so reading them back gives the samples exactly.
    """
    if not isinstance(traj, Trajectory):
        raise InvalidInputError("traj", "a postproc.Trajectory", type(traj).__name__)
    cols, data = _sample_table(traj)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for row in data:
        w.writerow([repr(float(x)) for x in row])
    atomic_write_text(path, buf.getvalue())
    return Path(path)


def to_json(traj: Trajectory, path, header: dict | None = None) -> Path:
    """Write the trajectory as JSON: the samples, dt, controller, limits, the path and the stage figures.

    Keys: ``format`` ("editmp.trajectory/1"), ``controller``, ``dt``, ``duration``, ``limits``
    (lower, upper, velocity, acceleration, jerk), ``path`` (waypoints, knots), ``time_law``
    (the :class:`~postproc.timing.TimeLawInfo` figures), ``header`` (given entries), and the arrays
    ``t`` (n,), ``s`` (n,), ``q``, ``qd``, ``qdd``, ``qddd`` (n, 6).
    """
    if not isinstance(traj, Trajectory):
        raise InvalidInputError("traj", "a postproc.Trajectory", type(traj).__name__)
    if header is not None and not isinstance(header, dict):
        raise InvalidInputError("header", "a dict or None", type(header).__name__)
    lim = traj.limits
    info = traj.info
    doc = {
        "format": "editmp.trajectory/1",
        "controller": traj.controller,
        "dt": traj.dt,
        "duration": traj.duration,
        "limits": {k: getattr(lim, k).tolist() for k in ("lower", "upper", "velocity", "acceleration", "jerk")},
        "path": {"waypoints": traj.path.waypoints.tolist(), "knots": traj.path.knots.tolist()},
        "time_law": {"method": info.method,
                     "toppra_duration": info.toppra_duration if np.isfinite(info.toppra_duration) else None,
                     "filter_width": info.filter_width, "refinements": info.refinements,
                     "slowdown": info.slowdown, "ratios": info.ratios, "timings_ms": info.timings_ms},
        "header": header or {},
        "t": traj.t.tolist(), "s": traj.s.tolist(), "q": traj.q.tolist(), "qd": traj.qd.tolist(),
        "qdd": traj.qdd.tolist(), "qddd": traj.qddd.tolist(),
    }
    atomic_write_text(path, json.dumps(doc, default=_json_default, allow_nan=False) + "\n")
    return Path(path)
