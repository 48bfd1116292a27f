"""The geometric path q(s) through the waypoints: the one object every stage agrees on.

The clearance NLP constrains points of this path between the waypoints, the time law retimes
along it (s(t), never the geometry), and the certificate checks that the samples lie on it. It is
a cubic spline (scipy ``CubicSpline``, ``not-a-knot`` ends, the same as toppra's
``SplineInterpolator``) over fixed knots ``s_0 = 0 < ... < s_{m-1} = 1``.

A path may have *stops* (``breaks``): interior knots where it is only continuous, not smooth (a
corner of a drawn rectangle, the top of a straight descent). Between stops each piece is its own
not-a-knot spline; the time law brings the motion to rest at every stop, so the kink is never
driven through at speed.

For fixed knots the spline is *linear in the waypoints*: ``q(s) = B(s) @ W`` with a basis matrix
``B(s)`` of shape (n, m) that depends on the knots only (:meth:`JointPath.basis`). This lets the NLP
state clearance at intermediate path points with constant matrices, exactly on the path that is
then timed.

Shapes: waypoints W (m, 6) [rad]; s in [0, 1].
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline, PPoly

from safety import InvalidInputError

__all__ = ["JointPath", "path_knots"]


def path_knots(waypoints) -> np.ndarray:
    """Knots (m,) in [0, 1] for waypoints (m, 6): half chord length, half uniform.

    The uniform half keeps knots strictly increasing when two waypoints coincide.
    """
    W = _check_waypoints(waypoints)
    m = len(W)
    chord = np.linalg.norm(np.diff(W, axis=0), axis=1)
    total = chord.sum()
    uni = np.linspace(0.0, 1.0, m)
    if total <= 1e-12:
        return uni
    cum = np.concatenate([[0.0], np.cumsum(chord)]) / total
    k = 0.5 * cum + 0.5 * uni
    k[0], k[-1] = 0.0, 1.0
    return k


def _check_waypoints(waypoints, name: str = "waypoints") -> np.ndarray:
    W = np.asarray(waypoints, dtype=float)
    if W.ndim != 2 or W.shape[1] != 6 or W.shape[0] < 2:
        raise InvalidInputError(name, "joint waypoints of shape (m >= 2, 6)", f"shape {W.shape}")
    if not np.all(np.isfinite(W)):
        raise InvalidInputError(name, "finite joint angles", "NaN or inf")
    return W


class JointPath:
    """Cubic spline q(s), s in [0, 1], through waypoints W (m, 6) at knots (m,).

    Args:
        waypoints: (m, 6) joint angles [rad], m >= 2.
        knots: (m,) strictly increasing from 0 to 1; default :func:`path_knots` of the waypoints.
        breaks: indices (0 < i < m - 1) of the waypoints where the path stops: the pieces between
            them are separate not-a-knot splines (each needs >= 2 waypoints), joined with
            continuous position only.

    Raises:
        InvalidInputError: on a bad shape, NaN, knots that are not strictly increasing in [0, 1], or
            breaks that are not interior indices in increasing order.
    """

    def __init__(self, waypoints, knots=None, breaks=()):
        W = _check_waypoints(waypoints)
        k = path_knots(W) if knots is None else np.asarray(knots, dtype=float)
        if k.shape != (len(W),) or not np.all(np.isfinite(k)) or not np.all(np.diff(k) > 0) \
                or abs(k[0]) > 1e-12 or abs(k[-1] - 1) > 1e-12:
            raise InvalidInputError("knots", f"{len(W)} strictly increasing values from 0 to 1",
                                    np.asarray(knots).tolist())
        self.waypoints = W.copy()
        self.knots = k.copy()
        self.waypoints.setflags(write=False)
        self.knots.setflags(write=False)
        br = tuple(int(i) for i in breaks)
        if any(not 0 < i < len(W) - 1 for i in br) or any(b >= a for a, b in zip(br[1:], br)):
            raise InvalidInputError("breaks", f"increasing interior waypoint indices in 1..{len(W) - 2}", list(breaks))
        self.breaks = br
        if not br:
            self._spline = CubicSpline(self.knots, self.waypoints, bc_type="not-a-knot")
        else:  # one piecewise polynomial: each piece's spline, its intervals concatenated
            edges = (0, *br, len(W) - 1)
            cs = [CubicSpline(self.knots[a:b + 1], self.waypoints[a:b + 1], bc_type="not-a-knot")
                  for a, b in zip(edges[:-1], edges[1:])]
            self._spline = PPoly(np.concatenate([c.c for c in cs], axis=1), self.knots)
        self._derivs = [self._spline] + [self._spline.derivative(i) for i in (1, 2, 3)]

    def __call__(self, s, order: int = 0) -> np.ndarray:
        """q(s) (order 0) or its derivative d^order q / ds^order, shape s.shape + (6,)."""
        if order not in (0, 1, 2, 3):
            raise InvalidInputError("order", "0, 1, 2 or 3", order)
        s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
        return self._derivs[order](s)

    @property
    def stops(self) -> np.ndarray:
        """Path parameters (k,) of the stops (the knots at ``breaks``)."""
        return self.knots[list(self.breaks)] if self.breaks else np.zeros(0)

    def basis(self, s, order: int = 0) -> np.ndarray:
        """B (n, m) with ``path(s, order) == B @ waypoints`` for the knots of this path (no breaks)."""
        if self.breaks:
            raise InvalidInputError("path", "a path without breaks (one spline)", f"breaks {list(self.breaks)}")
        return spline_basis(self.knots, s, order)

    def with_waypoints(self, waypoints) -> JointPath:
        """The same knots (and breaks) through other waypoints (what the NLP returns)."""
        return JointPath(waypoints, self.knots, self.breaks)

    def toppra_path(self, interval=None):
        """The same path for toppra: a ``toppra.SplineInterpolator`` (no breaks, whole path) or an
        adapter that evaluates this path on ``interval`` (s0, s1) (default (0, 1))."""
        toppra = import_toppra()
        if not self.breaks and interval is None:
            return toppra.SplineInterpolator(self.knots, self.waypoints, bc_type="not-a-knot")
        return _ToppraAdapter(self, (0.0, 1.0) if interval is None else interval)

    def __repr__(self) -> str:
        extra = f", breaks={list(self.breaks)}" if self.breaks else ""
        if len(self.knots) > 12:
            return f"JointPath(m={len(self.waypoints)}{extra})"
        return f"JointPath(m={len(self.waypoints)}, knots={np.round(self.knots, 4).tolist()}{extra})"


def import_toppra():
    """``import toppra``, without the ~0.3 s of ``matplotlib.pyplot`` that toppra imports at load
    time for plotting functions this project never calls.

    Where matplotlib is not loaded yet, a placeholder module stands in for ``matplotlib.pyplot``
    while toppra loads and is taken out of ``sys.modules`` right after, so that a later ``import
    matplotlib.pyplot`` anywhere loads the real one. Only toppra's own plotting helpers (never
    called here) see the placeholder; using it raises an ImportError that says so.
    """
    import sys
    import types

    if "toppra" in sys.modules:
        return sys.modules["toppra"]
    stubs = [m for m in ("matplotlib", "matplotlib.pyplot") if m not in sys.modules]
    if "matplotlib.pyplot" in stubs:
        def missing(name):
            if name.startswith("__"):  # module machinery (repr, pickling, inspect) asks for these
                raise AttributeError(name)
            raise ImportError(f"matplotlib.pyplot.{name}: toppra's plotting is not available when toppra was "
                              "imported by postproc before matplotlib (import matplotlib.pyplot first)")

        for m in stubs:
            mod = types.ModuleType(m)
            mod.__getattr__ = missing
            mod.__path__ = []  # a package, so that the submodule's import finds its parent
            sys.modules[m] = mod
        if "matplotlib" in stubs:
            sys.modules["matplotlib"].pyplot = sys.modules["matplotlib.pyplot"]
    try:
        import toppra
    finally:
        for m in stubs:
            sys.modules.pop(m, None)
    return toppra


def _ToppraAdapter(path: JointPath, interval):
    """A ``toppra`` geometric path that evaluates ``path`` on ``interval`` (for paths with breaks)."""
    lo, hi = float(interval[0]), float(interval[1])
    import_toppra()
    from toppra.interpolator import AbstractGeometricPath

    class _Adapter(AbstractGeometricPath):
        def __call__(self, ss, order=0):
            # inside a piece: stay on its side of a stop at the interval's ends
            return path(np.clip(ss, lo + 1e-12 * (lo > 0), hi - 1e-12 * (hi < 1)), order)

        @property
        def dof(self):
            return 6

        @property
        def path_interval(self):
            return np.array([lo, hi])

    return _Adapter()


def spline_basis(knots, s, order: int = 0) -> np.ndarray:
    """Basis (n, m) of the not-a-knot cubic spline over ``knots`` evaluated at s (n,)."""
    knots = np.asarray(knots, dtype=float)
    s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, 1.0)
    sp = CubicSpline(knots, np.eye(len(knots)), bc_type="not-a-knot")
    return (sp.derivative(order) if order else sp)(s)
