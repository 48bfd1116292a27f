"""TOPP-RA in closed form for the time law's two constraint kinds (no LP solver).

The time law (:mod:`postproc.timing`) asks TOPP-RA (Pham and Pham, "A new approach to time-optimal
path parameterization based on reachability analysis", 2018) for the time-optimal path speeds at
the gridpoints ``s_0 < ... < s_N`` under two kinds of constraint only, with ``x = sd^2`` and
``u = sdd`` (constant on each grid interval, so ``x_{i+1} = x_i + 2 Delta_i u_i``):

* a speed cap ``0 <= x <= cap_i^2``;
* the joint acceleration box ``|q'_j u + q''_j x| <= A_j`` in toppra's *interpolation*
  discretisation: at stage ``i`` on ``(u, x)`` with the derivatives at ``s_i``, and at ``s_{i+1}``
  on ``(u, x + 2 Delta_i u)``, i.e. ``|(q'_j + 2 Delta_i q''_j) u + q''_j x| <= A_j`` with the
  derivatives at ``s_{i+1}``.

Each of the 12 rows (6 joints, two points) is ``|a u + b x| <= A``, with ``alpha = |a|`` and
``B = sign(a) b``: ``u`` lies between ``(-A - B x) / alpha`` and ``(A - B x) / alpha``. Every
constraint of a stage is then "u between two linear functions of x", so both of TOPP-RA's
stage problems (linear programs in ``(u, x)``) have closed forms:

* **Backward pass** (controllable sets ``K_i = [0, H_i]``). ``x`` is feasible at stage ``i``
  exactly when every lower bound on ``u`` lies below every upper bound. A pair of rows ``k, m``
  gives ``x |alpha_k B_m - alpha_m B_k| <= alpha_k A_m + alpha_m A_k`` (a row with ``a = 0``:
  ``|b| x <= A``); with the cap, their minimum is the stage's own bound ``X_i`` (the maximum
  velocity curve), computed for all stages at once. Reaching ``K_{i+1}`` adds
  ``0 <= x + 2 Delta_i u <= H_{i+1}``; with ``D_k = alpha_k - 2 Delta_i B_k`` the pair (row ``k``'s
  lower bound, ``u <= (H_{i+1} - x) / (2 Delta_i)``) gives ``x <= (alpha_k H_{i+1} + 2 Delta_i A_k) / D_k``
  for ``D_k > 0``, and the pair (``u >= -x / (2 Delta_i)``, row ``k``'s upper bound) gives
  ``x <= -2 Delta_i A_k / D_k`` for ``D_k < 0`` (independent of ``H``, folded into ``X_i``). So
  ``H_N = 0`` and ``H_i = min(X_i, min_{D_k > 0} (alpha_k H_{i+1} + 2 Delta_i A_k) / D_k)``: a scalar
  recursion. The lower ends of the controllable sets are 0 throughout, exactly: ``(u, x) = (0, 0)``
  satisfies every constraint (``A_j > 0``, ``cap >= 0``) and reaches ``x_{i+1} = 0``, so by
  induction from ``K_N = [0, 0]`` every ``K_i`` contains 0 (toppra's general case, a lower end
  above 0, does not arise; its result is tested equal to 0 here).
* **Forward pass** (toppra's greedy step, ``TOPPRA._forward_step``): ``x_0 = 0``;
  ``u_i = min(min_k (A_k - B_k x_i) / alpha_k, (H_{i+1} - x_i) / (2 Delta_i))`` over the rows with
  ``alpha_k > 1e-10`` (toppra's one-variable LP ignores smaller coefficients), then toppra's own
  safeguard ``x_{i+1} = min(H_{i+1}, max(x' - 1e-8, 0.9999 x'))`` with ``x' = x_i + 2 Delta_i u_i``
  (1e-8 or 0.01 % below ``x'``, whichever is less), and its retry (``x_i`` lowered to
  ``max(x_i - 1e-8, 0.999 x_i)``, at most 10 times) where the stage is infeasible at ``x_i`` (the
  largest lower bound on ``u`` above the smallest upper one: only by rounding, as ``x_i`` lies
  inside ``K_i``; checked for all stages at once after the pass, which is then run again with the
  retries).

Of a stage's lines only those that can give the minimum for some ``H_{i+1}`` in ``[0, X_{i+1}]``
(backward) or some ``x_i`` in ``[0, H_i]`` (forward) enter the loops (a few of the 12); a
problem keeps them while the caps only go down (the time law's refinements), as they then still
hold every line that can.

Stops (a zero cap at gridpoint ``g``) need no separate runs: ``H_g = 0`` there, so the backward
pass restarts from rest, and the forward pass reaches ``x_g = 0`` and starts again from rest, as
toppra's run per piece does (``d1_left``, ``d2_left``: the derivatives at the stop on the side of
the piece that ends there).

The speeds agree with toppra's (``solver_wrapper="seidel"``, the interpolation scheme) to rounding
(tested, ``tests/test_topp.py``); toppra stays available as the reference
(:class:`~postproc.timing.TimeLawConfig` ``topp_solver="toppra"``).

Shapes: ``N + 1`` gridpoints, 6 joints. Units: s in [0, 1], rad, s (time).
"""

from __future__ import annotations

import numpy as np

__all__ = ["ToppProblem", "topp_speeds"]

_TINY_1D = 1e-10  # toppra's one-variable LP ignores a row whose coefficient of u is below this
_MAX_TRIES = 10  # toppra.constants.MAX_TRIES
_SHRINK_ABS, _SHRINK_REL = 1e-8, 0.9999  # toppra's forward-pass safeguard (constants.TINY)


_PAIRS = np.triu_indices(12, 1)  # the 66 pairs of a stage's 12 rows


def _rowmax(a: np.ndarray) -> np.ndarray:
    """``a.max(axis=1)`` of a 2-D array with few columns, the same values (numpy reduces a short
    last axis slowly; over the first axis of the transposed copy it takes the rows' elementwise
    maximum)."""
    return np.ascontiguousarray(a.T).max(axis=0)


def _rowmin(a: np.ndarray) -> np.ndarray:
    """``a.min(axis=1)``, as :func:`_rowmax`."""
    return np.ascontiguousarray(a.T).min(axis=0)


def _rows(grid, d1, d2, d1_left, d2_left, acc):
    """A stage's rows (N, 12): alpha = |a|, B = sign(a) b, b and A, and Delta (N,)."""
    delta = np.diff(grid)
    a = np.concatenate([d1[:-1], d1_left[1:] + 2 * delta[:, None] * d2_left[1:]], axis=1)
    b = np.concatenate([d2[:-1], d2_left[1:]], axis=1)
    alpha = np.abs(a)
    B = np.where(a < 0, -b, np.where(a > 0, b, 0.0))
    A = np.broadcast_to(np.concatenate([acc, acc]), a.shape)
    return alpha, B, b, A, delta


def _stage_bounds(alpha, B, b, A, delta):
    """X_i (N,): the largest x at stage i from its own rows and x_{i+1} >= 0; D (N, 12); and the
    quotients A / alpha, B / alpha and 2 Delta A / D (N, 12; unmasked: inf or nan where a divisor is 0).

    A pair of rows k, m with u between ``-W - R x`` and ``W - R x`` (``W = A / alpha``,
    ``R = B / alpha``) gives ``x <= (W_k + W_m) / |R_k - R_m|`` (the division-free form of the module
    docstring, divided by ``alpha_k alpha_m``); a row with alpha below 1e-200 is taken as one
    without u, ``|b| x <= A`` (its u term is below 1e-200 of A)."""
    k, m = _PAIRS
    has_u = alpha > 1e-200
    with np.errstate(divide="ignore", invalid="ignore"):
        A_alpha, B_alpha = A / alpha, B / alpha
        W = np.where(has_u, A_alpha, np.inf)
        R = np.where(has_u, B_alpha, 0.0)
        Wt, Rt = np.ascontiguousarray(W.T), np.ascontiguousarray(R.T)  # (12, N): rows of the pairs
        pair = ((Wt[k] + Wt[m]) / np.abs(Rt[k] - Rt[m])).min(axis=0)  # inf / x = inf, x / 0 = inf
        own = _rowmin(np.where(~has_u & (b != 0), A / np.abs(b), np.inf))  # a row without u
        two_d = 2 * delta[:, None]
        D = alpha - two_d * B
        # reaching x_{i+1} >= 0 against row k's upper bound on u, where D_k < 0: -2 Delta A / D, as
        # -(2 Delta A / D) (a sign, exact)
        two_dA_D = two_d * A / D
        low = _rowmin(np.where(D < 0, -two_dA_D, np.inf))
    return np.minimum(np.where(np.isnan(pair), np.inf, pair), np.minimum(own, low)), D, A_alpha, B_alpha, two_dA_D


def _keep(v0, v1, bound0, bound1):
    """Lines (N, L) that can give the minimum of themselves and the line ``bound`` somewhere
    between two ends (v0, v1, bound0, bound1: the values there; all linear in between).

    A line is left out where the line that is lowest at one end (``bound`` first among equals)
    is at or below it at both ends (and lower at one, or earlier): that one is then at or below
    it everywhere between, and is itself kept or left out for another such, so the minimum over
    the kept lines and ``bound`` is the minimum over all.
    """
    n, L = v0.shape
    # both ends at once: ends[e] (L + 1, n) is ``bound`` then the lines at end e (the stages along the
    # last axis: the comparisons below run along it)
    ends = np.empty((2, L + 1, n))
    ends[0, 0], ends[1, 0] = bound0, bound1
    ends[0, 1:], ends[1, 1:] = v0.T, v1.T
    r = ends.argmin(axis=1)  # (2, n): the lowest at each end
    cols = np.arange(n)
    r0, r1 = ends[0][r, cols][:, None], ends[1][r, cols][:, None]  # (2, 1, n): its values at both ends
    V0, V1 = ends[0, 1:], ends[1, 1:]  # (L, n): the lines at both ends
    below = (r0 <= V0) & (r1 <= V1) & ((r0 < V0) | (r1 < V1) | (r[:, None] < np.arange(1, L + 1)[:, None]))
    return ((np.isfinite(V0) | np.isfinite(V1)) & ~(below[0] | below[1])).T


def _flat(mask, a, b) -> list:
    """Per stage, the kept entries of two (N, L) arrays as a list of (a, b) pairs."""
    pairs = list(zip(a[mask].tolist(), b[mask].tolist()))
    out, i = [], 0
    for j in mask.sum(axis=1).cumsum().tolist():  # each stage's end in pairs
        out.append(pairs[i:j])
        i = j
    return out


class ToppProblem:
    """The acceleration part of TOPP-RA's stage problems along one grid, built once; each
    :meth:`speeds` call solves it for one set of speed caps (the time law's refinements change the
    caps only).

    Args:
        grid: (N+1,) strictly increasing gridpoints.
        d1: (N+1, 6) q'(s) at the gridpoints (at a stop: the side of the piece that starts there).
        d2: (N+1, 6) q''(s), likewise.
        acc: (6,) joint acceleration limits A_j > 0.
        d1_left: (N+1, 6) q'(s) on the side of the piece that ends at each gridpoint (it differs
            from d1 only at stops); default d1.
        d2_left: (N+1, 6) q''(s) on that side; default d2.
    """

    def __init__(self, grid, d1, d2, acc, d1_left=None, d2_left=None):
        grid, acc = np.asarray(grid, float), np.asarray(acc, float)
        d1_left = d1 if d1_left is None else d1_left
        d2_left = d2 if d2_left is None else d2_left
        alpha, B, b, A, delta = _rows(grid, d1, d2, d1_left, d2_left, acc)
        self.N = len(delta)
        self.two_d = 2 * delta
        self._X, D, A_alpha, B_alpha, two_dA_D = _stage_bounds(alpha, B, b, A, delta)
        pos = D > 0
        use = alpha > _TINY_1D
        with np.errstate(divide="ignore", invalid="ignore"):
            # backward: x_i <= slope_k H_{i+1} + icpt_k for D_k > 0
            self._slope = np.where(pos, alpha / D, 0.0)
            self._icpt = np.where(pos, two_dA_D, np.inf)
        # forward: u <= W_k - R_k x for alpha_k > 1e-10 (and u >= -W_k - R_k x)
        self._W = np.where(use, A_alpha, np.inf)
        self._R = np.where(use, B_alpha, 0.0)
        self._negWt, self._Rt = np.ascontiguousarray(-self._W.T), np.ascontiguousarray(self._R.T)  # (12, N)
        self._two_d_l = self.two_d.tolist()
        # the lines kept (backward: per stage from the last to the first; forward: from the first), and for what
        self._back = self._back_X = self._fwd = self._fwd_H = None

    def controllable(self, cap) -> list:
        """The upper ends H (list, N+1) of the controllable sets K_i = [0, H_i] under the caps
        (N+1,) (toppra's ``K[:, 1]``): ``H_N = 0``,
        ``H_i = min(X_i, min_{D_k > 0} (slope_k H_{i+1} + icpt_k))``."""
        X = np.minimum(self._X, np.asarray(cap, float)[:-1] ** 2)
        # for H_{i+1} in [0, X_{i+1}], only the lines that can be the minimum somewhere count; the
        # lines kept for larger X still hold every one that can (the time law only lowers caps)
        if self._back is None or not (X <= self._back_X).all():
            hmax = np.append(X[1:], 0.0)
            keep = _keep(self._icpt, self._slope * hmax[:, None] + self._icpt, X, X)
            self._back, self._back_X = _flat(keep, self._slope, self._icpt)[::-1], X
        # the stages from the last to the first, each H_i from H_{i+1} (h)
        N = self.N
        H = [0.0] * (N + 1)
        h = 0.0
        for i, best, lines in zip(range(N - 1, -1, -1), X.tolist()[::-1], self._back):
            for sl, ic in lines:
                v = sl * h + ic
                if v < best:
                    best = v
            h = best if best > 0.0 else 0.0
            H[i] = h
        return H

    def speeds(self, cap) -> np.ndarray:
        """TOPP-RA's path speeds sd (N+1,) at the gridpoints under the caps (N+1,), rest to rest;
        all ``nan`` where toppra's forward pass would give up."""
        H = self.controllable(cap)
        Ha = np.array(H)
        W, R, two_d = self._W, self._R, self.two_d
        # u_i = min(min_k (W_k - R_k x_i), (H_{i+1} - x_i) / (2 Delta_i)): for x_i in [0, H_i],
        # only the rows that can be that minimum somewhere (those kept for larger H hold them)
        if self._fwd is None or not (Ha <= self._fwd_H).all():
            with np.errstate(invalid="ignore"):
                v1 = W - R * Ha[:-1, None]
            keep = _keep(W, v1, Ha[1:] / two_d, (Ha[1:] - Ha[:-1]) / two_d)
            self._fwd, self._fwd_H = _flat(keep, W, R), Ha
        shrink_abs, shrink_rel = _SHRINK_ABS, _SHRINK_REL
        N = self.N
        xs = [0.0] * (N + 1)
        us = [0.0] * N
        x = 0.0
        for i, hn, td, rows in zip(range(N), H[1:], self._two_d_l, self._fwd):
            up = (hn - x) / td
            for w, r in rows:
                v = w - r * x
                if v < up:
                    up = v
            us[i] = up
            xn = x + td * up
            a, b = xn - shrink_abs, shrink_rel * xn  # x' = max(a, b), then into [0, H_{i+1}]
            x = a if a >= b else b
            if x > hn:
                x = hn
            elif x < 0.0:
                x = 0.0
            xs[i + 1] = x
        # every stage feasible at its x_i (no lower bound on u above u_i)? In exact arithmetic it
        # is (x_i lies in K_i); where rounding says otherwise, toppra's retries
        xa = np.array(xs)
        with np.errstate(invalid="ignore"):
            lo = np.maximum(-xa[:-1] / two_d, (self._negWt - self._Rt * xa[:-1]).max(axis=0))
        if (lo > np.array(us)).any():
            xa = _forward_with_retries(H, W, R, two_d)
            if xa is None:
                return np.full(self.N + 1, np.nan)
        sd = np.sqrt(xa)
        sd[0] = sd[-1] = 0.0
        return sd


def topp_speeds(grid, d1, d2, cap, acc, d1_left=None, d2_left=None) -> np.ndarray:
    """TOPP-RA's path speeds sd (N+1,) at the gridpoints, rest to rest, in closed form
    (:class:`ToppProblem`, solved once; arguments as there, ``cap`` (N+1,) the speed caps)."""
    return ToppProblem(grid, d1, d2, acc, d1_left, d2_left).speeds(cap)


def _forward_with_retries(H, W, R, two_d):
    """toppra's forward pass with its retries, all rows (the rare case)."""
    N = len(two_d)
    W_l, R_l, two_d_l = W.tolist(), R.tolist(), two_d.tolist()
    xs = [0.0] * (N + 1)
    x, i, tries = 0.0, 0, 0
    while i < N:
        hn, td = H[i + 1], two_d_l[i]
        up, lo = (hn - x) / td, -x / td
        for w, r in zip(W_l[i], R_l[i]):
            if w != np.inf:
                up, lo = min(up, w - r * x), max(lo, -w - r * x)
        if lo > up:  # infeasible at x: toppra lowers x and tries again
            if tries >= _MAX_TRIES:
                return None
            x = max(x - 1e-8, 0.999 * x)
            xs[i] = x
            tries += 1
            continue
        tries = 0
        xn = x + td * up
        xn = max(xn - _SHRINK_ABS, _SHRINK_REL * xn)
        x = min(hn, max(0.0, xn))
        xs[i + 1] = x
        i += 1
    return np.array(xs)
