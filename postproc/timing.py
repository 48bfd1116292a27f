"""The time law: retime the certified path q(s) into a jerk-limited trajectory at the control rate.

The geometry is fixed: every sample is ``q[k] = path(s[k])`` exactly, and only the path parameter
``s(t)`` is computed here. Three steps (method ``"fir"``, the default):

1. **TOPPRA** (TOPP-RA, reachability analysis) gives the time-optimal ``s(t)`` under the joint
   acceleration limits and a cap on the path speed ``sd <= cap(s)``, where ``cap`` folds in the
   joint velocity limits (``|q_s,j| sd <= V_j``) and a geometric jerk cap
   (``|q_sss,j| sd^3 <= jerk_share * J_j``, the jerk that the path's shape alone would cause). With
   only these two constraint kinds every stage problem of TOPP-RA has a closed form, solved by
   :class:`postproc.topp.ToppProblem` (the same speeds as the ``toppra`` package's Seidel solver
   to rounding: within 1e-9 of the largest in ``tests/test_topp.py``; ``TimeLawConfig(topp_solver="toppra")`` runs
   ``toppra`` itself). Its ``s(t)`` is piecewise quadratic in time (constant ``sdd`` between
   gridpoints: the law of toppra's ``ParametrizeConstAccel``, rebuilt here in closed form from the
   gridpoint speeds).
2. **Jerk limiting along s**: ``s(t)`` is passed through a moving-average (FIR) filter of width
   ``w = filter_factor * max_j(A_j / J_j)``: ``s_f(t) = (1/w) * integral_{t-w}^{t} s(tau) dtau``.
   This is the S-curve construction of CNC interpolators: the filtered path acceleration is the
   mean of ``sdd`` over the window, so the path jerk ``(sdd(t) - sdd(t - w)) / w`` is bounded, the
   motion starts and ends at rest (``s_f`` is exactly 0 before and 1 after), stays monotone and
   lasts ``T + w``. A second, short box of width ``w2 = smooth_factor * w`` makes the jerk
   continuous (smoother servo targets, fewer polynomial segments in the exported program; about
   2 % longer). Both are evaluated in closed form from the integrals of TOPPRA's piecewise
   quadratic ``s(t)``.
3. **Verification as the controller sees it**, on the samples at the control period ``dt``: first,
   second and third finite differences of ``q`` (the trajectory padded with the rest positions
   before and after) against ``limit_fraction`` times each limit, and the analytic derivatives
   of ``q(s(t))`` at the ticks as well. Where a sample breaks a limit by
   a ratio ``rho`` (velocity ``r_v``, acceleration ``sqrt(r_a)``, jerk ``cbrt(r_j)``: the factor by
   which time would have to be stretched), the path speed cap over the s-range that the filter
   window saw there is lowered to ``sd / rho`` and TOPPRA runs again (at most ``max_refinements``
   times). What still breaks a limit afterwards is removed by a uniform slowdown of ``s(t)``
   (stretching time by ``k`` scales velocity by ``1/k``, acceleration ``1/k^2``, jerk ``1/k^3``),
   resampled and re-verified until every limit holds. A time law that cannot be made to hold
   raises :class:`TimingError`, never returns.

**Stops.** A path with breaks (:attr:`~postproc.path.JointPath.breaks`: a drawn corner, the top
of a descent) is timed piece by piece: TOPPRA comes to rest at each stop (a zero speed cap there:
the closed form's passes restart from rest, with the derivatives of the piece that ends there on
its last stage; ``toppra`` runs rest to rest on each piece), and the law dwells at each stop for
``w + w2 + 2 dt`` before it goes on. The filters then see ``s``
constant over their whole support there, so the filtered motion rests at the stop (velocity,
acceleration and jerk pass through zero) and never drives through the kink.

Method ``"ruckig"`` is a simple baseline: one rest-to-rest Ruckig profile (1 DOF, on s) with
constant path limits ``min_j V_j / max|q_s,j|`` (and likewise for acceleration and jerk), followed
by the same verification and uniform slowdown. It ignores where the path is easy and where it is
hard, so it is slower; it exists for comparison.

Units: seconds, radians. Shapes: ``n`` samples, 6 joints.

    >>> traj = time_law(JointPath(waypoints), load_ur5().limits, controller="cb3")
    >>> traj.q.shape, traj.dt, traj.duration
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from safety import EditMPError, InvalidInputError, Limits

from .path import JointPath, import_toppra
from .topp import ToppProblem, _rowmin

__all__ = [
    "CONTROLLER_PERIODS",
    "TimeLawConfig",
    "TimeLawInfo",
    "TimingError",
    "Trajectory",
    "controller_period",
    "finite_differences",
    "time_law",
]

#: Control period [s] of each UR controller generation: CB3 125 Hz, e-Series 500 Hz.
CONTROLLER_PERIODS = {"cb3": 0.008, "e-series": 0.002}

_PAD = 3  # rest samples assumed before and after a trajectory in the finite differences


class TimingError(EditMPError):
    """The time law failed.

    Attributes:
        stage: ``"toppra"``, ``"ruckig"`` or ``"verify"``: where it failed.
        reason: Why, in words.
        figures: Numbers that go with the reason (dict, may be empty).
    """

    def __init__(self, stage: str, reason: str, figures: dict | None = None):
        self.stage = stage
        self.reason = reason
        self.figures = dict(figures or {})
        super().__init__(f"time law, stage {stage}: {reason}")


def controller_period(controller: str) -> float:
    """Control period [s] of ``controller`` ("cb3" or "e-series").

    Raises:
        InvalidInputError: for another name.
    """
    if controller not in CONTROLLER_PERIODS:
        raise InvalidInputError("controller", f"one of {sorted(CONTROLLER_PERIODS)}", controller)
    return CONTROLLER_PERIODS[controller]


@dataclass(frozen=True)
class TimeLawConfig:
    """Settings of :func:`time_law` (the defaults are measured choices, see the module docstring).

    Attributes:
        method: ``"fir"`` (TOPPRA, FIR jerk filter, local refinement) or ``"ruckig"`` (baseline).
        limit_fraction: The time law aims at this fraction of every limit (the certificate checks
            the full limit), in (0, 1].
        n_grid: TOPPRA grid intervals (uniform in s, plus the path's knots).
        filter_factor: Filter width in units of ``max_j(A_j / J_j)`` (2: a full swing from +A to -A
            takes the width at the jerk limit).
        jerk_share: Share of each jerk limit that the path's shape may use at the capped speed.
        max_refinements: TOPPRA re-runs with locally lowered speed caps.
        max_slowdowns: Uniform slowdown iterations before giving up.
        smooth_factor: Width of the second, smoothing filter in units of the first's (0: none).
        topp_solver: How TOPP-RA's stage problems are solved: ``"closed_form"`` (the default,
            :mod:`postproc.topp`: the speed cap and the acceleration box make every stage problem
            a bound on u between linear functions of x) or ``"toppra"`` (the ``toppra`` package,
            its Seidel LP solver, one run per piece between stops: the reference; the speeds agree
            to rounding).
    """

    method: str = "fir"
    limit_fraction: float = 0.98
    n_grid: int = 100
    filter_factor: float = 2.0
    jerk_share: float = 0.7
    max_refinements: int = 4
    max_slowdowns: int = 30
    smooth_factor: float = 0.25
    topp_solver: str = "closed_form"

    def __post_init__(self):
        if self.method not in ("fir", "ruckig"):
            raise InvalidInputError("config.method", "'fir' or 'ruckig'", self.method)
        if self.topp_solver not in ("closed_form", "toppra"):
            raise InvalidInputError("config.topp_solver", "'closed_form' or 'toppra'", self.topp_solver)
        for name, lo, hi in (("limit_fraction", 0.0, 1.0), ("jerk_share", 0.0, 1.0)):
            v = getattr(self, name)
            if not (np.isfinite(v) and lo < v <= hi):
                raise InvalidInputError(f"config.{name}", f"a number in ({lo}, {hi}]", v)
        if not (np.isfinite(self.filter_factor) and self.filter_factor > 0):
            raise InvalidInputError("config.filter_factor", "a number > 0", self.filter_factor)
        if not (np.isfinite(self.smooth_factor) and self.smooth_factor >= 0):
            raise InvalidInputError("config.smooth_factor", "a number >= 0", self.smooth_factor)
        for name, lo in (("n_grid", 10), ("max_refinements", 0), ("max_slowdowns", 1)):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < lo:
                raise InvalidInputError(f"config.{name}", f"an integer >= {lo}", v)


@dataclass(frozen=True)
class TimeLawInfo:
    """Figures of the stages of one time law.

    Attributes:
        method: The method used.
        toppra_duration: Duration [s] of the last TOPPRA profile (velocity and acceleration limits
            and speed caps only; ``nan`` for ``"ruckig"``).
        filter_width: Width w [s] of the jerk filter (0 for ``"ruckig"``).
        smooth_width: Width w2 [s] of the second, smoothing filter (0: none).
        refinements: TOPPRA re-runs with lowered local speed caps.
        slowdown: Final uniform time stretch (>= 1 when a slowdown was needed; the sampling
            rounds it to whole ticks, so it is slightly above 1 otherwise).
        ratios: Largest |finite difference| / limit of velocity, acceleration, jerk (dict).
        n_gridpoints: TOPPRA gridpoints.
        timings_ms: Wall time [ms] per stage (``toppra``, ``filter``, ``verify``, ``total``).
    """

    method: str
    toppra_duration: float
    filter_width: float
    smooth_width: float
    refinements: int
    slowdown: float
    ratios: dict
    n_gridpoints: int
    timings_ms: dict


@dataclass(frozen=True, repr=False)
class Trajectory:
    """A time law along a path, sampled at the control period.

    Attributes:
        t: (n,) sample times [s], ``t[k] = k * dt``; ``t[-1]`` is the duration.
        s: (n,) path parameter, from 0 to 1, non-decreasing.
        q: (n, 6) joint positions [rad], ``q[k] == path(s[k])``.
        qd, qdd, qddd: (n, 6) analytic velocity [rad/s], acceleration [rad/s^2] and jerk [rad/s^3]
            of ``q(s(t))`` at the ticks (chain rule). The controller sees the finite differences
            (:meth:`controller_derivatives`); both views are within ``limit_fraction`` of the
            limits (the analytic ones at the ticks; between ticks the continuous jerk is not
            sampled).
        dt: Control period [s].
        controller: ``"cb3"`` or ``"e-series"``.
        path: The :class:`~postproc.path.JointPath` that was timed.
        limits: The limits the time law was built for (after ``speed`` scaling).
        info: :class:`TimeLawInfo`, the stage figures.

    All arrays are read-only.
    """

    t: np.ndarray
    s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    qddd: np.ndarray
    dt: float
    controller: str
    path: JointPath
    limits: Limits
    info: TimeLawInfo = field(compare=False)

    @property
    def duration(self) -> float:
        """Duration [s] (``t[-1]``)."""
        return float(self.t[-1])

    @property
    def n_samples(self) -> int:
        return len(self.t)

    def controller_derivatives(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Finite-difference velocity, acceleration and jerk, as the controller sees them.

        See :func:`finite_differences` (padded with the rest positions before and after).
        """
        return finite_differences(self.q, self.dt)

    def __repr__(self) -> str:
        r = self.info.ratios
        return (f"Trajectory({self.controller}, n={self.n_samples}, dt={self.dt}, duration={self.duration:.3f} s, "
                f"method={self.info.method}, ratios v/a/j={r['velocity']:.3f}/{r['acceleration']:.3f}/"
                f"{r['jerk']:.3f}, slowdown={self.info.slowdown:.3f})")


def finite_differences(q, dt: float, pad: int = _PAD) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Controller-view derivatives of samples q (n, 6) at period dt [s].

    The samples are padded with ``pad`` copies of ``q[0]`` before and of ``q[-1]`` after (the robot
    rests there), then ``qd = diff(q) / dt``, ``qdd = diff(q, 2) / dt^2``, ``qddd = diff(q, 3) / dt^3``.

    Returns:
        (qd, qdd, qddd) of shapes (n + 2 pad - 1, 6), (n + 2 pad - 2, 6), (n + 2 pad - 3, 6).
    """
    q = np.asarray(q, float)
    n = len(q)
    if n and pad >= 0:  # the padded samples, as np.concatenate of np.repeat(q[:1], pad, 0), q, ... gives them
        Q = np.empty((n + 2 * pad,) + q.shape[1:])
        Q[:pad], Q[pad:pad + n], Q[pad + n:] = q[0], q, q[-1]
    else:
        Q = np.concatenate([np.repeat(q[:1], pad, 0), q, np.repeat(q[-1:], pad, 0)])
    d1 = Q[1:] - Q[:-1]  # np.diff, the same values
    d2 = d1[1:] - d1[:-1]
    d3 = d2[1:] - d2[:-1]
    return d1 / dt, d2 / dt**2, d3 / dt**3


# ---------------------------------------------------------------------------------------------
# TOPPRA and the piecewise-quadratic profile
# ---------------------------------------------------------------------------------------------


def _speed_cap_constraint(cap: np.ndarray):
    """A toppra constraint ``0 <= sd^2 <= cap^2`` at the gridpoints (cap given on the grid)."""
    import_toppra()
    from toppra.constraint.linear_constraint import LinearConstraint

    class _SpeedCap(LinearConstraint):
        def __init__(self):
            super().__init__()
            self.dof = 6

        def compute_constraint_params(self, path, gridpoints):
            xb = np.zeros((len(gridpoints), 2))
            xb[:, 1] = cap**2
            return None, None, None, None, None, None, xb

    return _SpeedCap()


def _acceleration_constraint(acc: np.ndarray):
    """toppra's joint acceleration constraint |qdd_j| <= acc_j, interpolation discretisation."""
    import_toppra()
    from toppra import constraint

    return constraint.JointAccelerationConstraint(np.stack([-acc, acc], 1),
                                                  discretization_scheme=constraint.DiscretizationType.Interpolation)


def _toppra_stops(path: JointPath, grid: np.ndarray, cap: np.ndarray, acc_constraint, stop_at) -> np.ndarray:
    """Path speeds sd (N+1,) at the gridpoints, rest to rest, and at rest at every stop: one TOPPRA
    run per piece between stops (a zero speed cap inside one run is fragile)."""
    if not len(stop_at):
        return _toppra(path.toppra_path(), grid, cap, acc_constraint)
    edges = [0, *map(int, stop_at), len(grid) - 1]
    sd = np.zeros(len(grid))
    for a, b in zip(edges[:-1], edges[1:]):
        sd[a:b + 1] = _toppra(path.toppra_path((grid[a], grid[b])), grid[a:b + 1], cap[a:b + 1], acc_constraint)
    return sd


def _toppra(tpath, grid: np.ndarray, cap: np.ndarray, acc_constraint) -> np.ndarray:
    """Path speeds sd (N+1,) at the gridpoints, rest to rest; raises TimingError on failure."""
    import_toppra()
    import toppra.algorithm as algo

    try:
        inst = algo.TOPPRA([_speed_cap_constraint(cap), acc_constraint], tpath, gridpoints=grid,
                           solver_wrapper="seidel", parametrizer="ParametrizeConstAccel")
        _, sd, _ = inst.compute_parameterization(0.0, 0.0)
    except Exception as exc:  # toppra raises plain exceptions on bad problems
        raise TimingError("toppra", f"TOPPRA raised {type(exc).__name__}: {exc}") from exc
    code = getattr(inst.problem_data, "return_code", None)
    if sd is None or not np.all(np.isfinite(sd)):
        raise TimingError("toppra", f"TOPPRA could not parametrize the path (return code {code})",
                          {"n_gridpoints": len(grid)})
    sd = np.maximum(np.asarray(sd, float), 0.0)
    sd[0] = sd[-1] = 0.0
    return sd


class _ProfileGrid:
    """What :class:`_Profile` takes from the grid and the stops alone (the same for every speed
    profile on them: the time law's refinements build it once)."""

    def __init__(self, grid: np.ndarray, stops=()):
        self.grid = grid
        self.two_ds = 2 * np.diff(grid)
        self.s0 = grid[:-1].copy()
        self.has_stops = len(stops) > 0
        if self.has_stops:  # the intervals with the dwells inserted at the stop gridpoints
            at = np.asarray(stops, int)
            self.pos = at + np.arange(len(at))  # where np.insert(x, at, value) puts the values
            dwelt = np.zeros(len(grid) - 1 + len(at), bool)
            dwelt[self.pos] = True
            self.src = np.arange(len(dwelt)) - np.cumsum(dwelt)
            self.s0 = self.s0[self.src]
            self.s0[self.pos] = grid[at]


class _Profile:
    """TOPPRA's ConstAccel time law: s(t) piecewise quadratic, extended by rest before and after.

    ``parts``: the grid's :class:`_ProfileGrid` for these ``stops`` (built here if None)."""

    def __init__(self, grid: np.ndarray, sd: np.ndarray, stops=(), dwell: float = 0.0,
                 parts: _ProfileGrid | None = None):
        g = _ProfileGrid(grid, stops) if parts is None else parts
        vsum = sd[1:] + sd[:-1]
        if (vsum <= 0).any():
            i = int(np.argmin(vsum))
            raise TimingError("toppra", f"path speed is zero on grid interval {i} (s = {grid[i]:.4f})")
        sq = sd**2
        a = (sq[1:] - sq[:-1]) / g.two_ds
        h = g.two_ds / vsum
        s0, v0 = g.s0, sd[:-1].copy()
        if g.has_stops:  # rest for ``dwell`` at each stop gridpoint: an interval with s = grid[g], sd = 0
            pos, src = g.pos, g.src
            a, h, v0 = a[src], h[src], v0[src]
            a[pos], h[pos], v0[pos] = 0.0, dwell, 0.0
        # one array (6, M + 1) of what _eval gathers per time, a row each: a, v0, s0 (on the M
        # intervals) and S0, SS0, tau (at their M + 1 ends; each a 0 then the cumulative sums)
        M = len(a)
        rows = np.empty((6, M + 1))
        rows[:3, M] = 0.0
        rows[0, :M], rows[1, :M], rows[2, :M] = a, v0, s0
        rows[3:, 0] = 0.0
        self.a, self.s0, self.v0 = a, s0, v0
        self.tau = rows[5]
        np.cumsum(h, out=self.tau[1:])
        self.T = float(self.tau[-1])
        h2, h3 = h**2, h**3
        self.S0, self.SS0 = rows[3], rows[4]
        np.cumsum(s0 * h + v0 * h2 / 2 + a * h3 / 6, out=self.S0[1:])
        np.cumsum(self.S0[:-1] * h + s0 * h2 / 2 + v0 * h3 / 6 + a * h**4 / 24, out=self.SS0[1:])
        self._rows = rows
        self._starts = rows[5, :M]  # tau at the intervals' starts

    def _interval(self, t: np.ndarray):
        """t clipped to [0, T] and the interval of each (tau_i <= t < tau_{i+1}; the last one closed).

        As np.clip(np.searchsorted(tau, t, "right") - 1, 0, M - 1) with M intervals: tau_0 = 0 <= t,
        and a search among tau_0 .. tau_{M-1} ends at M - 1 for t = T (or nan)."""
        tc = np.minimum(self.T, np.maximum(0.0, t))  # np.clip(t, 0.0, T), the same values
        return tc, self._starts.searchsorted(tc, side="right") - 1

    def _eval(self, t: np.ndarray, want_s: bool, want_a: bool, want_SS: bool, rows=None) -> list:
        """[s, sd, sdd, S = int_0^t s, SS = int_0^t S] at times t (any real values), with None for
        those not wanted (s and sdd, SS). ``rows``: None, or a (4, len(t)) array whose rows receive
        SS, S, s and sd (in that order; with want_s and want_SS) in place of new arrays."""
        T = self.T
        tc, i = self._interval(t)
        a, v0, s0, S0, SS0, tau = self._rows.take(i, axis=1)
        u = tc - tau
        ua = u * a
        before, after = t < 0, t > T
        out = before | after
        late = np.maximum(t - T, 0.0)
        # each value as np.where(before, 0, np.where(after, its value after T, its value inside)): the
        # value inside, then the other two written over it where they hold (np.copyto, the same values)
        copyto, add = np.copyto, np.add
        o = (None,) * 4 if rows is None else rows
        res = [None] * 5
        if want_s:
            s = add(s0, u * (v0 + ua / 2), out=o[2])
            copyto(s, 1.0, where=after)
            copyto(s, 0.0, where=before)
            res[0] = s
        v = add(v0, a * u, out=o[3])
        copyto(v, 0.0, where=out)
        res[1] = v
        S = add(S0, u * (s0 + u * (v0 / 2 + ua / 6)), out=o[1])
        copyto(S, self.S0[-1] + late, where=after)
        copyto(S, 0.0, where=before)
        res[3] = S
        if want_SS:
            SS = add(SS0, u * (S0 + u * (s0 / 2 + u * (v0 / 6 + ua / 24))), out=o[0])
            copyto(SS, self.SS0[-1] + self.S0[-1] * late + late**2 / 2, where=after)
            copyto(SS, 0.0, where=before)
            res[4] = SS
        if want_a:  # a: a row of the gathered array, written over last (nothing above reads it after this)
            copyto(a, 0.0, where=out)
            res[2] = a
        return res

    def position(self, t: np.ndarray) -> np.ndarray:
        """s at times t (any real values)."""
        T = self.T
        tc, i = self._interval(t)
        u = tc - self.tau[i]
        s = self.s0[i] + u * (self.v0[i] + u * self.a[i] / 2)
        return np.where(t < 0, 0.0, np.where(t > T, 1.0, s))

    def filtered(self, t: np.ndarray, w: float, w2: float = 0.0):
        """The FIR-filtered law (box of width w, then of width w2 if > 0): s, sd, sdd, sddd at times t.

        One evaluation at all the shifted times: the filtered s is (S(t) - S(t - w)) / w for one box,
        and (SS(t) - SS(t - w) - SS(t - w2) + SS(t - w - w2)) / (w w2) for two (likewise sd, sdd,
        sddd from S, s, sd for two boxes; from s, sd, sdd for one)."""
        n = len(t)
        if w2 <= 0:
            s, v, a, S, _ = self._eval(np.concatenate([t, t - w]), True, True, False)
            return tuple((x[:n] - x[n:]) / w for x in (S, s, v, a))
        x = np.empty((4, 4 * n))  # SS, S, s, sd at the four shifts
        self._eval(np.concatenate([t, t - w, t - w2, t - (w + w2)]), True, False, True, x)
        x = x.reshape(4, 4, n)  # [quantity, shift, time]
        return tuple((((x[:, 0] - x[:, 1]) - x[:, 2]) + x[:, 3]) / (w * w2))


class _RuckigProfile:
    """One rest-to-rest 1-DOF Ruckig profile on s (phases of constant jerk)."""

    def __init__(self, v: float, a: float, j: float):
        from ruckig import InputParameter, Result, Ruckig
        from ruckig import Trajectory as RTrajectory

        inp = InputParameter(1)
        inp.current_position, inp.target_position = [0.0], [1.0]
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v], [a], [j]
        traj = RTrajectory(1)
        res = Ruckig(1).calculate(inp, traj)
        if res not in (Result.Working, Result.Finished):
            raise TimingError("ruckig", f"Ruckig returned {res}", {"v": v, "a": a, "j": j})
        pr = traj.profiles[0][0]
        self.T = float(traj.duration)
        self.t0 = np.concatenate([[0.0], np.cumsum(pr.t)])
        self.j, self.a0 = np.array(pr.j), np.array(pr.a)
        self.v0, self.p0 = np.array(pr.v), np.array(pr.p)

    def filtered(self, t: np.ndarray):
        tc = np.clip(t, 0.0, self.T)
        i = np.clip(np.searchsorted(self.t0, tc, side="right") - 1, 0, len(self.j) - 1)
        u = tc - self.t0[i]
        j, a0, v0, p0 = self.j[i], self.a0[i], self.v0[i], self.p0[i]
        s = p0 + u * (v0 + u * (a0 / 2 + u * j / 6))
        v = v0 + u * (a0 + u * j / 2)
        a = a0 + u * j
        out = (t <= 0) | (t >= self.T)
        return (np.where(t >= self.T, 1.0, np.where(t <= 0, 0.0, s)), np.where(out, 0.0, v),
                np.where(out, 0.0, a), np.where(out, 0.0, j))


# ---------------------------------------------------------------------------------------------
# the time law
# ---------------------------------------------------------------------------------------------


def _sample(path: JointPath, profile, widths: tuple, T_f: float, dt: float, kappa: float):
    """Sample the law, stretched in time by about kappa, at whole ticks.

    Returns (N, kappa, tau, arrays): tau the filter times of the N+1 ticks and arrays the list
    [s, q, qd, qdd, qddd] (q = path(s), the derivatives by the chain rule in stretched time).
    """
    N = max(math.ceil(T_f * kappa / dt - 1e-9), 1)
    kappa = N * dt / T_f
    tau = np.arange(N + 1) * (dt / kappa)
    s, sd, sdd, sddd = profile.filtered(tau, *widths)
    s = np.maximum.accumulate(np.minimum(1.0, np.maximum(0.0, s)))  # monotone against rounding at the 1e-16 level
    s[0], s[-1] = 0.0, 1.0
    sd, sdd, sddd = sd / kappa, sdd / kappa**2, sddd / kappa**3
    sd[0] = sd[-1] = sdd[0] = sdd[-1] = 0.0  # at rest, exactly (the closed forms leave ~1e-15)
    q, p1, p2, p3 = path.evaluate(s)
    qd = p1 * sd[:, None]
    qdd = p2 * (sd**2)[:, None] + p1 * sdd[:, None]
    qddd = p3 * (sd**3)[:, None] + 3 * p2 * (sd * sdd)[:, None] + p1 * sddd[:, None]
    return N, kappa, tau, [s, q, qd, qdd, qddd]


def _sample_ratios(arrays, dt: float, lim: tuple[np.ndarray, np.ndarray, np.ndarray], diffs=None) -> np.ndarray:
    """Per-sample stretch factor rho (n,) that the limits ask for.

    Both views count: the finite differences at dt (what the controller sees) and the analytic
    derivatives at the ticks. ``rho`` is ``max(r_v, sqrt(r_a), cbrt(r_j))`` over the differences
    that involve each sample (ratios to ``lim``). ``diffs``: ``finite_differences(arrays[1], dt)``
    where the caller has them (computed here if None).
    """
    _, q, qd, qdd, qddd = arrays
    n = len(q)
    if diffs is None:
        diffs = finite_differences(q, dt)
    # the ratios |x| / limit of all six (three differences, three derivatives) in one array
    # (quantity, joint, sample), each joint's row along the samples: one maximum over the joints for
    # all (a row of it for each, as topp._rowmax would give it); the tails past each one's length are unused
    m = len(diffs[0])  # n + 2 _PAD - 1, the longest
    buf = np.zeros((6, 6, m))
    for j, (x, l) in enumerate(zip((*diffs, qd, qdd, qddd), lim + lim)):
        np.divide(np.abs(x).T, l[:, None], out=buf[j, :, :len(x)])
    top = buf.max(axis=1)  # (6, m)
    # a difference of order m starting at padded index i involves padded samples i..i+m: sample k
    # (padded index k + _PAD) sees x_m[k + _PAD - o] for o = 0..m (all within x_m, as m <= _PAD)
    x1, x2, x3 = (top[j, :len(d)] ** root for j, d, root in zip(range(3), diffs, (1.0, 0.5, 1 / 3)))
    end = n + _PAD  # padded indices 0 .. n + _PAD - 1: all that samples 0 .. n - 1 see
    x23 = np.maximum(x2[:end], x3[:end])  # orders 2 and 3 (o <= 2)
    x123 = np.maximum(x1[:end], x23)  # all three (o <= 1)
    P = _PAD
    rho = np.maximum(np.maximum(x123[P:P + n], x123[P - 1:P - 1 + n]),
                     np.maximum(x23[P - 2:P - 2 + n], x3[P - 3:P - 3 + n]))
    analytic = np.maximum(np.maximum(top[3, :n], np.sqrt(top[4, :n])), np.cbrt(top[5, :n]))
    return np.maximum(rho, analytic)


def _max_ratios(diffs, lim: tuple[np.ndarray, np.ndarray, np.ndarray]) -> list[float]:
    """The largest |finite difference| / limit of velocity, acceleration and jerk (``diffs``: the
    samples' :func:`finite_differences`)."""
    return [float((np.abs(d) / l).max()) for d, l in zip(diffs, lim)]


def time_law(path: JointPath, limits: Limits, controller: str = "cb3", speed: float = 1.0,
             config: TimeLawConfig | None = None) -> Trajectory:
    """Jerk-limited time law along ``path``, sampled at the controller's period.

    Args:
        path: The certified geometric path q(s) (:class:`~postproc.path.JointPath`); never changed.
        limits: Joint limits (velocity, acceleration, jerk are used; positions are the path's
            business and are checked by the certificate).
        controller: ``"cb3"`` (dt = 8 ms) or ``"e-series"`` (dt = 2 ms).
        speed: Fraction of the limits to use, in (0, 1] (``limits.scaled(speed)``).
        config: :class:`TimeLawConfig`; default settings if None.

    Returns:
        A :class:`Trajectory` that starts and ends at rest, with ``q[k] == path(s[k])`` and
        finite-difference velocity, acceleration and jerk within ``limit_fraction`` of the limits.

    Raises:
        InvalidInputError: bad path, limits, controller, speed or config.
        TimingError: TOPPRA (or Ruckig) cannot parametrize the path, or the limits cannot be met.
    """
    t_start = time.perf_counter()
    if not isinstance(path, JointPath):
        raise InvalidInputError("path", "a postproc.JointPath", type(path).__name__)
    if not isinstance(limits, Limits):
        raise InvalidInputError("limits", "a safety.Limits", type(limits).__name__)
    dt = controller_period(controller)
    cfg = TimeLawConfig() if config is None else config
    if not isinstance(cfg, TimeLawConfig):
        raise InvalidInputError("config", "a TimeLawConfig or None", type(cfg).__name__)
    if isinstance(speed, bool) or not isinstance(speed, (int, float, np.integer, np.floating)):
        raise InvalidInputError("speed", "a number in (0, 1]", speed)
    lim = limits.scaled(float(speed)) if speed != 1.0 else limits
    f = cfg.limit_fraction
    V, A, J = lim.velocity * f, lim.acceleration * f, lim.jerk * f
    timings = {"toppra": 0.0, "filter": 0.0, "verify": 0.0}

    W = path.waypoints
    if path.breaks and cfg.method != "fir":
        raise InvalidInputError("config.method", "'fir' for a path with stops (breaks)", cfg.method)
    if np.max(np.abs(W - W[0])) <= 1e-12:  # nothing to move: a trajectory that stays at rest
        z = np.zeros((2, 6))
        arrays = _frozen([np.arange(2) * dt, np.array([0.0, 1.0]), path(np.array([0.0, 1.0])), z, z, z])
        info = TimeLawInfo(cfg.method, 0.0, 0.0, 0.0, 0, 1.0, {"velocity": 0.0, "acceleration": 0.0, "jerk": 0.0},
                           0, {**timings, "total": 1e3 * (time.perf_counter() - t_start)})
        return Trajectory(*arrays, dt=dt, controller=controller, path=path, limits=lim, info=info)

    # gridpoints: uniform in s, plus the knots where q_sss jumps (for a dense path, 4 mm apart, only
    # its stops: its third derivative jumps little at each knot and the verification sees the rest)
    extra = path.knots if len(path.knots) <= 4 * cfg.n_grid // 10 else np.concatenate([[0.0, 1.0], path.stops])
    grid = np.union1d(np.linspace(0.0, 1.0, cfg.n_grid + 1), extra)
    refinements = 0
    if cfg.method == "fir":
        # q_sss is piecewise constant (jumps at the knots): take both sides of each gridpoint; at a
        # stop, q_s and q_ss of the piece that ends there too (TOPP-RA's last stage of that piece)
        stop_at = np.searchsorted(grid, path.stops) if path.breaks else np.zeros(0, int)
        n = len(grid)
        d1, d2, d3 = path.evaluate(np.concatenate([grid, grid - 1e-9, grid[stop_at] - 1e-12]), (1, 2, 3))
        q1 = np.abs(d1[:n])
        cap_v = _rowmin(V / np.maximum(q1, 1e-12))
        q3 = np.maximum(np.abs(d3[:n]), np.abs(d3[n:2 * n]))
        cap = np.minimum(cap_v, _rowmin(np.cbrt(cfg.jerk_share * J / np.maximum(q3, 1e-12))))
        w = cfg.filter_factor * float(np.max(A / J))
        w2 = cfg.smooth_factor * w
        # stops: TOPPRA comes to rest there, then the law dwells for the filters' support (and two
        # ticks), so that the filtered motion rests at the stop and the kink is never driven through
        dwell = w + w2 + 2 * dt
        cap[stop_at] = 0.0
        t0 = time.perf_counter()
        if cfg.topp_solver == "toppra":
            acc_constraint = _acceleration_constraint(A)

            def speeds(cap):
                return _toppra_stops(path, grid, cap, acc_constraint, stop_at)
        else:
            d1_left, d2_left = d1[:n].copy(), d2[:n].copy()
            d1_left[stop_at], d2_left[stop_at] = d1[2 * n:], d2[2 * n:]
            problem = ToppProblem(grid, d1[:n], d2[:n], A, d1_left, d2_left)

            def speeds(cap):
                sd = problem.speeds(cap)
                if not np.isfinite(sd).all():
                    raise TimingError("toppra", "TOPP-RA could not parametrize the path (its forward pass "
                                                "found a stage infeasible after every retry)", {"n_gridpoints": n})
                return sd
        profile_grid = _ProfileGrid(grid, stop_at)
        timings["toppra"] += time.perf_counter() - t0
        while True:
            t0 = time.perf_counter()
            sd = speeds(cap)
            profile = _Profile(grid, sd, stop_at, dwell, profile_grid)
            t1 = time.perf_counter()
            T_f = profile.T + w + w2
            N, kappa, tau, arrays = _sample(path, profile, (w, w2), T_f, dt, 1.0)
            t2 = time.perf_counter()
            diffs = finite_differences(arrays[1], dt)
            rho = _sample_ratios(arrays, dt, (V, A, J), diffs)
            t3 = time.perf_counter()
            timings["toppra"] += t1 - t0
            timings["filter"] += t2 - t1
            timings["verify"] += t3 - t2
            if rho.max() <= 1.0 or refinements >= cfg.max_refinements:
                break
            cap = _lower_caps(cap, grid, sd, profile, tau, w + w2, dt / kappa, rho)
            cap[stop_at] = 0.0
            refinements += 1
        toppra_T = profile.T
    else:
        m1 = np.max(np.abs(path(grid, 1)), axis=0)
        t0 = time.perf_counter()
        profile = _RuckigProfile(*(float(np.min(x / np.maximum(m1, 1e-12))) for x in (V, A, J)))
        w, w2, T_f, toppra_T = 0.0, 0.0, profile.T, float("nan")
        N, kappa, tau, arrays = _sample(path, profile, (), T_f, dt, 1.0)
        t1 = time.perf_counter()
        diffs = finite_differences(arrays[1], dt)
        rho = _sample_ratios(arrays, dt, (V, A, J), diffs)
        timings["toppra"] += t1 - t0
        timings["verify"] += time.perf_counter() - t1

    widths = (w, w2) if cfg.method == "fir" else ()
    # uniform slowdown until every finite difference is within the (fractional) limits
    for _ in range(cfg.max_slowdowns):
        top = float(rho.max())
        if top <= 1.0:
            break
        t1 = time.perf_counter()
        N, kappa, tau, arrays = _sample(path, profile, widths, T_f, dt, kappa * max(top, 1.0 + 1e-6))
        t2 = time.perf_counter()
        diffs = finite_differences(arrays[1], dt)
        rho = _sample_ratios(arrays, dt, (V, A, J), diffs)
        timings["filter"] += t2 - t1
        timings["verify"] += time.perf_counter() - t2
    if rho.max() > 1.0:
        raise TimingError("verify", f"limits still exceeded by a factor {rho.max():.4f} after "
                                    f"{cfg.max_slowdowns} slowdowns", {"rho": float(rho.max())})
    rmax = _max_ratios(diffs, (lim.velocity, lim.acceleration, lim.jerk))
    arrays = _frozen([np.arange(N + 1) * dt, *arrays])
    timings_ms = {k: 1e3 * v for k, v in timings.items()}
    timings_ms["total"] = 1e3 * (time.perf_counter() - t_start)
    info = TimeLawInfo(cfg.method, float(toppra_T), float(w), float(w2), refinements, float(kappa),
                       {"velocity": rmax[0], "acceleration": rmax[1], "jerk": rmax[2]}, len(grid), timings_ms)
    return Trajectory(*arrays, dt=dt, controller=controller, path=path, limits=lim, info=info)


def _lower_caps(cap, grid, sd, profile, tau, w, dtau, rho) -> np.ndarray:
    """Lower the speed cap to sd / rho over the s-range seen by each run of offending samples."""
    idx = np.flatnonzero(rho > 1.0)
    cut = np.flatnonzero(idx[1:] - idx[:-1] > 1)  # np.diff(idx)
    starts = np.concatenate([[0], cut + 1])
    first, last = idx[starts], idx[np.concatenate([cut, [len(idx) - 1]])]
    ends = profile.position(np.concatenate([tau[first] - w - dtau, tau[last] + 3 * dtau]))
    i0 = np.maximum(np.searchsorted(grid, ends[:len(first)]) - 1, 0).tolist()
    i1 = np.minimum(np.searchsorted(grid, ends[len(first):]) + 2, len(grid)).tolist()
    factor = (0.99 / np.maximum.reduceat(rho[idx], starts)).tolist()
    new, sd_l = cap.tolist(), sd.tolist()  # np.minimum(new, sd * f) over each run, in floats
    for a, b, f in zip(i0, i1, factor):
        for k in range(a, b):
            v = sd_l[k] * f
            if v < new[k]:
                new[k] = v
    new = np.array(new)
    return np.maximum(new, 1e-6)


def _frozen(arrays) -> list[np.ndarray]:
    out = [np.ascontiguousarray(x, dtype=float) for x in arrays]
    for a in out:
        a.setflags(write=False)
    return out
