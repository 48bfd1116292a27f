"""The geometric path q(s) through the waypoints: the one object every stage agrees on.

The clearance NLP constrains points of this path between the waypoints, the time law retimes
along it (s(t), never the geometry), and the certificate checks that the samples lie on it. It is
a cubic spline (scipy ``CubicSpline``, ``not-a-knot`` ends, the same as toppra's
``SplineInterpolator``) over fixed knots ``s_0 = 0 < ... < s_{m-1} = 1``.

For fixed knots the spline is *linear in the waypoints*: ``q(s) = B(s) @ W`` with a basis matrix
``B(s)`` of shape (n, m) that depends on the knots only (:meth:`JointPath.basis`). This lets the NLP
state clearance at intermediate path points with constant matrices, exactly on the path that is
then timed.

Shapes: waypoints W (m, 6) [rad]; s in [0, 1].
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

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

    Raises:
        InvalidInputError: on a bad shape, NaN, or knots that are not strictly increasing in [0, 1].
    """

    def __init__(self, waypoints, knots=None):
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
        self._spline = CubicSpline(self.knots, self.waypoints, bc_type="not-a-knot")
        self._derivs = [self._spline] + [self._spline.derivative(i) for i in (1, 2, 3)]

    def __call__(self, s, order: int = 0) -> np.ndarray:
        """q(s) (order 0) or its derivative d^order q / ds^order, shape s.shape + (6,)."""
        if order not in (0, 1, 2, 3):
            raise InvalidInputError("order", "0, 1, 2 or 3", order)
        s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
        return self._derivs[order](s)

    def basis(self, s, order: int = 0) -> np.ndarray:
        """B (n, m) with ``path(s, order) == B @ waypoints`` for the knots of this path."""
        return spline_basis(self.knots, s, order)

    def with_waypoints(self, waypoints) -> JointPath:
        """The same knots through other waypoints (what the NLP returns)."""
        return JointPath(waypoints, self.knots)

    def toppra_path(self):
        """The same spline as a ``toppra.SplineInterpolator``."""
        import toppra

        return toppra.SplineInterpolator(self.knots, self.waypoints, bc_type="not-a-knot")

    def __repr__(self) -> str:
        return f"JointPath(m={len(self.waypoints)}, knots={np.round(self.knots, 4).tolist()})"


def spline_basis(knots, s, order: int = 0) -> np.ndarray:
    """Basis (n, m) of the not-a-knot cubic spline over ``knots`` evaluated at s (n,)."""
    knots = np.asarray(knots, dtype=float)
    s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, 1.0)
    sp = CubicSpline(knots, np.eye(len(knots)), bc_type="not-a-knot")
    return (sp.derivative(order) if order else sp)(s)
