"""The geometric path q(s) through the waypoints: the one object every stage agrees on.

The clearance NLP constrains points of this path between the waypoints, the time law retimes
along it (s(t), never the geometry), and the certificate checks that the samples lie on it. It is
a cubic spline with ``not-a-knot`` ends (the spline of scipy's ``CubicSpline`` and toppra's
``SplineInterpolator``, built here in numpy: :class:`Spline`) over fixed knots
``s_0 = 0 < ... < s_{m-1} = 1``.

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

from safety import InvalidInputError

__all__ = ["JointPath", "Spline", "path_knots", "not_a_knot"]


def _tridiagonal_factor(d: list, du: list, dl: list) -> tuple:
    """The elimination of :func:`_tridiagonal_solve` on the matrix alone (Python lists of floats:
    diagonal d (n,), super-diagonal du (n,), padded with a 0.0, sub-diagonal dl (n-1,); changed in
    place): LAPACK ``dgtsv``'s row interchanges and multipliers, and the factors d, du, dl that its
    back-substitution reads. What :func:`_tridiagonal_apply` needs for any right-hand side."""
    n = len(d)
    swaps, facts = [], []
    for i in range(n - 1):
        if abs(d[i]) >= abs(dl[i]):  # no row interchange
            if d[i] == 0.0:
                raise np.linalg.LinAlgError("singular spline system")
            fact = dl[i] / d[i]
            d[i + 1] = d[i + 1] - fact * du[i]
            dl[i] = 0.0
            swaps.append(False)
        else:  # interchange rows i and i + 1
            fact = d[i] / dl[i]
            d[i] = dl[i]
            temp = d[i + 1]
            d[i + 1] = du[i] - fact * temp
            if i < n - 2:
                dl[i] = du[i + 1]
                du[i + 1] = -fact * dl[i]
            du[i] = temp
            swaps.append(True)
        facts.append(fact)
    if d[n - 1] == 0.0:
        raise np.linalg.LinAlgError("singular spline system")
    return any(swaps), swaps, facts, d, du, dl


def _tridiagonal_apply(factor: tuple, B: np.ndarray) -> np.ndarray:
    """x (n, k) with A x = B (n, k) from :func:`_tridiagonal_factor`'s factorisation of A: the
    operations of ``dgtsv`` on each column of B, in its order, on Python floats (one loop per
    column, no numpy call per row)."""
    any_swap, swaps, facts, d, du, dl = factor
    n = len(d)
    dn = d[n - 1]
    if n > 1:
        u2, d2 = du[n - 2], d[n - 2]
        back = list(zip(du[n - 3::-1], dl[n - 3::-1], d[n - 3::-1])) if n > 2 else []
    cols = []
    for r in B.T.tolist():
        if any_swap:
            for i, (swap, f) in enumerate(zip(swaps, facts)):
                if swap:
                    r[i], r[i + 1] = r[i + 1], r[i] - f * r[i + 1]
                else:
                    r[i + 1] = r[i + 1] - f * r[i]
        else:
            prev = r[0]
            for i, f in enumerate(facts, 1):
                prev = r[i] = r[i] - f * prev
        x2 = r[n - 1] / dn
        col = [x2]
        if n > 1:
            x1 = (r[n - 2] - u2 * x2) / d2
            col.append(x1)
            for v, (u, ll, dd) in zip(r[n - 3::-1], back):
                x1, x2 = (v - u * x1 - ll * x2) / dd, x1
                col.append(x1)
        col.reverse()
        cols.append(col)
    return np.ascontiguousarray(np.array(cols, dtype=float).reshape(len(cols), n).T)


def _tridiagonal_solve(dl: np.ndarray, d: np.ndarray, du: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with A x = b for the tridiagonal A (sub-diagonal dl (n-1,), diagonal d (n,), super-diagonal
    du (n-1,)), b (n, k): Gaussian elimination with partial pivoting, in LAPACK ``dgtsv``'s order of
    operations (what scipy's ``solve_banded((1, 1), ...)`` calls).

    On Python floats (:func:`_tridiagonal_factor`, :func:`_tridiagonal_apply`): the same IEEE
    double operations, in the same order, as numpy's on each row (no fused multiply-add), without a
    numpy call per row."""
    n = len(d)
    factor = _tridiagonal_factor([float(v) for v in d], [float(v) for v in du] + [0.0], [float(v) for v in dl])
    B = np.array(b, dtype=float)
    return _tridiagonal_apply(factor, B.reshape(n, -1)).reshape(B.shape)


def not_a_knot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Coefficients c (4, m-1, k) of the not-a-knot cubic spline through y (m, k) at the strictly
    increasing x (m,): on [x_i, x_{i+1}], ``y(s) = sum_j c[j, i] (s - x_i)^(3-j)``.

    The construction of scipy's ``CubicSpline(x, y, bc_type="not-a-knot")`` (the slopes from one
    tridiagonal system; a parabola through three points; the line through two), its coefficients to
    the last bit where the elimination rounds as LAPACK's does (tested against scipy).
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    n = len(x)
    dx = x[1:] - x[:-1]  # np.diff's subtraction
    dxr = dx[:, None]
    slope = (y[1:] - y[:-1]) / dxr
    if n == 2:  # the line: both end slopes are the chord's
        s = np.stack([slope[0], slope[0]])
    elif n == 3:  # the parabola through the three points
        A = np.zeros((3, 3))
        A[0, 0] = A[0, 1] = 1.0
        A[1, 0], A[1, 1], A[1, 2] = dx[1], 2 * (dx[0] + dx[1]), dx[0]
        A[2, 1] = A[2, 2] = 1.0
        b = np.stack([2 * slope[0], 3 * (dxr[0] * slope[1] + dxr[1] * slope[0]), 2 * slope[1]])
        s = np.linalg.solve(A, b)
    else:  # the system from the knots alone, as Python floats (the values numpy's would have)
        xl = x.tolist()
        dxl = [b - a for a, b in zip(xl, xl[1:])]
        e0, e1 = xl[2] - xl[0], xl[-1] - xl[-3]
        d = [dxl[1]] + [2 * (a + b) for a, b in zip(dxl, dxl[1:])] + [dxl[-2]]
        du = [e0] + dxl[:-1] + [0.0]
        dl = dxl[1:] + [e1]
        factor = _tridiagonal_factor(d, du, dl)
        b = np.empty((n, y.shape[1]))
        b[1:-1] = 3 * (dxr[1:] * slope[:-1] + dxr[:-1] * slope[1:])
        h0, h1 = dxl[0], dxl[1]
        b[0] = ((h0 + 2 * e0) * h1 * slope[0] + h0 * h0 * slope[1]) / e0
        h0, h1 = dxl[-1], dxl[-2]
        b[-1] = (h0 * h0 * slope[-2] + (2 * e1 + h0) * h1 * slope[-1]) / e1
        s = _tridiagonal_apply(factor, b)
    t = (s[:-1] + s[1:] - 2 * slope) / dxr
    c = np.empty((4, n - 1, y.shape[1]))
    c[0] = t / dxr
    c[1] = (slope - s[:-1]) / dxr - t
    c[2] = s[:-1]
    c[3] = y[:-1]
    return c


def _derivative_factors(k: int, nu: int) -> np.ndarray:
    """The factors (k, 1, 1) of the nu-th derivative's coefficients: d^nu/ds^nu s^p = p (p-1) ...
    (p-nu+1) s^(p-nu), p = k - j + nu - 1 for row j (read-only, computed once per (k, nu))."""
    factor = _FACTORS.get((k, nu))
    if factor is None:
        factor = np.ones(k)
        for j in range(k):
            p = k - j + nu - 1
            factor[j] = np.prod(np.arange(p - nu + 1, p + 1, dtype=float))
        factor = factor[:, None, None]
        factor.setflags(write=False)
        _FACTORS[(k, nu)] = factor
    return factor


_FACTORS: dict = {}


class Spline:
    """A piecewise cubic y(s) (k values) on breakpoints x (m,): coefficients c (4, m-1, k) as
    :func:`not_a_knot` gives them. Evaluated as scipy's ``PPoly`` evaluates (the interval with
    x_i <= s < x_{i+1}, the last one closed; the sum of c[j] times the powers of s - x_i, lowest
    first), outside [x_0, x_{m-1}] extrapolated from the end pieces."""

    def __init__(self, c: np.ndarray, x: np.ndarray, order: int = 0):
        self.c, self.x, self.order = c, np.asarray(x, dtype=float), order

    def derivative(self, nu: int = 1) -> Spline:
        """The nu-th derivative as a Spline (nu <= 3)."""
        k = self.c.shape[0] - nu
        if k <= 0:
            return Spline(np.zeros((1,) + self.c.shape[1:]), self.x, self.order + nu)
        return Spline(self.c[:k] * _derivative_factors(k, nu), self.x, self.order + nu)

    def __call__(self, s) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        flat = s.reshape(-1)
        i = _interval(self.x, flat)
        h = (flat - self.x[i])[:, None]
        c = self.c
        out = c[-1][i]  # a new array (an index array's gather)
        z = h
        for j in range(c.shape[0] - 2, -1, -1):
            out += c[j][i] * z
            if j:
                z = z * h
        return out.reshape(s.shape + (c.shape[2],))


def _interval(x: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The interval index (n,) of each s (n,) on breakpoints x (m,): i with x_i <= s < x_{i+1}, in
    0..m-2 (``np.clip(np.searchsorted(x, s, side="right") - 1, 0, m - 2)``, without clip's wrapper)."""
    i = np.searchsorted(x, s, side="right")
    i -= 1
    np.maximum(i, 0, out=i)
    np.minimum(i, len(x) - 2, out=i)
    return i


def path_knots(waypoints) -> np.ndarray:
    """Knots (m,) in [0, 1] for waypoints (m, 6): half chord length, half uniform.

    The uniform half keeps knots strictly increasing when two waypoints coincide.
    """
    W = _check_waypoints(waypoints)
    m = len(W)
    chord = _row_norms(W[1:] - W[:-1])
    total = chord.sum()
    uni = np.arange(m, dtype=float) * (1.0 / (m - 1))  # np.linspace(0, 1, m)'s values: j * step (+ 0.0), the last 1
    uni[-1] = 1.0
    if total <= 1e-12:
        return uni
    cum = np.concatenate([[0.0], np.cumsum(chord)]) / total
    k = 0.5 * cum + 0.5 * uni
    k[0], k[-1] = 0.0, 1.0
    return k


def _row_norms(D: np.ndarray) -> np.ndarray:
    """Euclidean norms (n,) of the rows of D (n, k): ``np.linalg.norm(D, axis=1)``'s arithmetic
    (the square root of the reduced sum of squares), without its wrapper."""
    return np.sqrt(np.add.reduce(D * D, axis=1))


def _check_waypoints(waypoints, name: str = "waypoints") -> np.ndarray:
    W = np.asarray(waypoints, dtype=float)
    if W.ndim != 2 or W.shape[1] != 6 or W.shape[0] < 2:
        raise InvalidInputError(name, "joint waypoints of shape (m >= 2, 6)", f"shape {W.shape}")
    if not np.all(np.isfinite(W)):
        raise InvalidInputError(name, "finite joint angles", "NaN or inf")
    return W


def _check_knots(W: np.ndarray, knots) -> np.ndarray:
    """The knots (m,) of a path through W (m, 6): ``knots`` checked (strictly increasing from 0 to
    1), or :func:`path_knots` of W where ``knots`` is None."""
    k = path_knots(W) if knots is None else np.asarray(knots, dtype=float)
    if k.shape != (len(W),) or not np.isfinite(k).all() or not (k[1:] - k[:-1] > 0).all() \
            or abs(k[0]) > 1e-12 or abs(k[-1] - 1) > 1e-12:
        raise InvalidInputError("knots", f"{len(W)} strictly increasing values from 0 to 1",
                                np.asarray(knots).tolist())
    return k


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
        k = _check_knots(W, knots)
        self.waypoints = W.copy()
        self.knots = k.copy()
        self.waypoints.setflags(write=False)
        self.knots.setflags(write=False)
        br = tuple(int(i) for i in breaks)
        if any(not 0 < i < len(W) - 1 for i in br) or any(b >= a for a, b in zip(br[1:], br)):
            raise InvalidInputError("breaks", f"increasing interior waypoint indices in 1..{len(W) - 2}", list(breaks))
        self.breaks = br
        if not br:
            self._spline = Spline(not_a_knot(self.knots, self.waypoints), self.knots)
        else:  # one piecewise polynomial: each piece's spline, its intervals concatenated
            edges = (0, *br, len(W) - 1)
            cs = [not_a_knot(self.knots[a:b + 1], self.waypoints[a:b + 1]) for a, b in zip(edges[:-1], edges[1:])]
            self._spline = Spline(np.concatenate(cs, axis=1), self.knots)
        self._derivs = [self._spline] + [self._spline.derivative(i) for i in (1, 2, 3)]
        self._stacked = None  # the coefficients of every order, stacked (built by evaluate)

    def __call__(self, s, order: int = 0) -> np.ndarray:
        """q(s) (order 0) or its derivative d^order q / ds^order, shape s.shape + (6,)."""
        if order not in (0, 1, 2, 3):
            raise InvalidInputError("order", "0, 1, 2 or 3", order)
        s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
        return self._derivs[order](s)

    def evaluate(self, s, orders=(0, 1, 2, 3)) -> list[np.ndarray]:
        """``[self(s, order) for order in orders]``, each bit for bit, with one interval search and
        one gather of the coefficients for all of them (what the time law samples).

        Args:
            s: path parameters (any shape), clipped to [0, 1].
            orders: derivative orders, each 0 to 3.

        Returns:
            A list of arrays of shape s.shape + (6,), one per order.
        """
        if any(o not in (0, 1, 2, 3) for o in orders):
            raise InvalidInputError("orders", "derivative orders 0, 1, 2 or 3", list(orders))
        s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
        flat = s.reshape(-1)
        x = self.knots
        i = _interval(x, flat)
        h = (flat - x[i])[:, None]
        z = [None, h]  # the powers of h as Spline.__call__ forms them: h, h * h, (h * h) * h
        for _ in range(2 - min(orders, default=3)):
            z.append(z[-1] * h)
        if self._stacked is None:  # every order's coefficients, one array: one gather serves all
            self._stacked = np.concatenate([d.c for d in self._derivs], axis=0)
        c = np.take(self._stacked, i, axis=1)
        out = []
        shape = s.shape + (6,)
        for order in orders:
            k = 4 - order
            first = (0, 4, 7, 9)[order]
            if k == 1:
                r = c[first].copy()
            else:  # Spline.__call__'s sum: the constant term plus c_j z, lowest power first
                r = c[first + k - 1] + c[first + k - 2] * h
                for j in range(k - 3, -1, -1):
                    r += c[first + j] * z[k - 1 - j]
            out.append(r.reshape(shape))
        return out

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
        """The same path for toppra: an adapter (a toppra ``AbstractGeometricPath``) that evaluates
        this path on ``interval`` (s0, s1) (default (0, 1)); the spline toppra's
        ``SplineInterpolator`` would build over the same knots, without scipy."""
        return _ToppraAdapter(self, (0.0, 1.0) if interval is None else interval)

    def __repr__(self) -> str:
        extra = f", breaks={list(self.breaks)}" if self.breaks else ""
        if len(self.knots) > 12:
            return f"JointPath(m={len(self.waypoints)}{extra})"
        return f"JointPath(m={len(self.waypoints)}, knots={np.round(self.knots, 4).tolist()}{extra})"


class _Deferred:
    """Stands for ``<module>.<name>`` (a scipy class) in toppra's modules: the real one is imported
    on first use (a call or an attribute), so that loading toppra does not load its module."""

    def __init__(self, module: str, name: str):
        self._module, self._name = module, name

    def _real(self):
        import importlib

        return getattr(importlib.import_module(self._module), self._name)

    def __call__(self, *args, **kwargs):
        return self._real()(*args, **kwargs)

    def __getattr__(self, attr):
        if attr.startswith("__"):
            raise AttributeError(attr)
        return getattr(self._real(), attr)

    def __repr__(self):
        return f"<{self._module}.{self._name}, imported on first use>"


def _deferred_module(name: str, names=()):
    """A module that stands for ``name`` while toppra loads: ``names`` as :class:`_Deferred`, any
    other attribute from the real module, imported then."""
    import sys
    import types

    mod = types.ModuleType(name)
    for n in names:
        setattr(mod, n, _Deferred(name, n))

    def __getattr__(attr):
        if attr.startswith("__"):
            raise AttributeError(attr)
        import importlib

        if sys.modules.get(name) is mod:
            del sys.modules[name]
        return getattr(importlib.import_module(name), attr)

    mod.__getattr__ = __getattr__
    return mod


# what toppra imports at load time for parts this project does not use: its scipy interpolators
# (this project gives toppra its own path) and its ECOS solver wrapper's scipy.sparse
_DEFERRED = {"scipy.interpolate": ("UnivariateSpline", "CubicSpline", "PPoly", "BPoly"), "scipy.sparse": ()}


def import_toppra():
    """``import toppra``, without the ~0.3 s of ``matplotlib.pyplot`` that toppra imports at load
    time for plotting functions this project never calls, and without the
    ``scipy.interpolate`` (with scipy.optimize, scipy.special and what they import) that toppra's
    interpolators import at load time: this project gives toppra its own path (:class:`Spline`).

    Where matplotlib is not loaded yet, a placeholder module stands in for ``matplotlib.pyplot``
    while toppra loads and is taken out of ``sys.modules`` right after, so that a later ``import
    matplotlib.pyplot`` anywhere loads the real one. Only toppra's own plotting helpers (never
    called here) see the placeholder; using it raises an ImportError that says so. Where
    scipy.interpolate and scipy.sparse (toppra's ECOS wrapper's) are not loaded yet,
    modules of deferred names stand in for them in the same way (:func:`_deferred_module`):
    toppra's ``SplineInterpolator`` and the like still work, and import the real module when first
    used; a later ``import scipy.interpolate`` anywhere loads the real one.
    """
    import sys
    import types

    if "toppra" in sys.modules:
        return sys.modules["toppra"]
    deferred = {m: _deferred_module(m, names) for m, names in _DEFERRED.items() if m not in sys.modules}
    if deferred:
        import scipy

        for m, mod in deferred.items():
            sys.modules[m] = mod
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
        for m, mod in deferred.items():
            if sys.modules.get(m) is mod:
                del sys.modules[m]
            if scipy.__dict__.get(m.split(".")[1]) is mod:  # scipy's own lazy loading serves scipy.<m>
                delattr(scipy, m.split(".")[1])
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
    sp = Spline(not_a_knot(knots, np.eye(len(knots))), knots)
    return (sp.derivative(order) if order else sp)(s)
