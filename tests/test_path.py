"""The geometric path q(s): linear in the waypoints, passes through them, validates input."""

import numpy as np
import pytest

from postproc.path import JointPath, path_knots
from safety import InvalidInputError


@pytest.mark.parametrize("seed", range(5))
def test_basis_reproduces_spline_and_interpolates(seed):
    rng = np.random.default_rng(seed)
    W = rng.normal(size=(8, 6))
    p = JointPath(W)
    s = rng.uniform(0, 1, 40)
    for order in range(4):
        assert np.allclose(p.basis(s, order) @ W, p(s, order), atol=1e-9)
    assert np.allclose(p(p.knots), W, atol=1e-12)
    assert np.allclose(p.toppra_path()(s), p(s), atol=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_spline_is_scipys_to_the_last_bit(seed):
    """postproc's not-a-knot spline (no scipy at run time) against scipy's CubicSpline: the same
    coefficients and values of every derivative, bit for bit, for 2 to 200 knots, inside the
    knots, on them and beyond the ends; a path with stops against scipy's PPoly of its pieces."""
    from scipy.interpolate import CubicSpline, PPoly

    from postproc.path import Spline, not_a_knot

    rng = np.random.default_rng(seed)
    for n in (2, 3, 4, 5, *rng.integers(6, 200, 6)):
        x = np.concatenate([[0.0], np.sort(rng.uniform(0, 1, n - 2)), [1.0]])
        y = rng.standard_normal((n, 6)) * rng.uniform(0.01, 3)
        ref = CubicSpline(x, y, bc_type="not-a-knot")
        c = not_a_knot(x, y)
        assert np.array_equal(c, ref.c), n
        s = np.concatenate([rng.uniform(-0.05, 1.05, 300), x])
        ours = Spline(c, x)
        for order in range(4):
            a = (ours.derivative(order) if order else ours)(s)
            b = (ref.derivative(order) if order else ref)(s)
            assert np.array_equal(a, b), (n, order)
    W = rng.standard_normal((12, 6))
    p = JointPath(W, breaks=(3, 7))
    pieces = [CubicSpline(p.knots[a:b + 1], W[a:b + 1], bc_type="not-a-knot") for a, b in ((0, 3), (3, 7), (7, 11))]
    ref = PPoly(np.concatenate([c.c for c in pieces], axis=1), p.knots)
    s = rng.uniform(0, 1, 200)
    for order in range(4):
        assert np.array_equal(p(s, order), (ref.derivative(order) if order else ref)(s))


@pytest.mark.parametrize("seed", range(3))
def test_evaluate_is_the_call_bit_for_bit(seed):
    """JointPath.evaluate (one interval search and gather for all orders) gives each order's
    values bit for bit as path(s, order), with and without stops, for any subset of orders and for
    s inside, on and beyond the knots (clipped) and of any shape."""
    rng = np.random.default_rng(seed)
    for breaks in ((), (3,), (2, 5, 9)):
        W = rng.standard_normal((12, 6))
        p = JointPath(W, breaks=breaks)
        s = np.concatenate([rng.uniform(-0.1, 1.1, 200), p.knots])
        for orders in ((0, 1, 2, 3), (1, 2, 3), (0, 2), (3,), (2, 0), ()):
            out = p.evaluate(s, orders)
            assert len(out) == len(orders)
            for o, v in zip(orders, out):
                assert np.array_equal(v, p(s, o)), (breaks, orders, o)
        v = p.evaluate(s[:24].reshape(4, 6), (0, 1))
        assert v[0].shape == (4, 6, 6) and np.array_equal(v[1], p(s[:24].reshape(4, 6), 1))


@pytest.mark.parametrize("seed", range(3))
def test_knot_helpers_are_numpys_to_the_last_bit(seed):
    """path_knots, the interval search and the row norms use numpy's arithmetic without its
    wrappers: the same bits as np.diff, np.linalg.norm, np.linspace and np.clip on seeded cases."""
    from postproc.path import _interval, _row_norms

    rng = np.random.default_rng(seed)
    for _ in range(100):
        m = int(rng.integers(2, 40))
        W = rng.standard_normal((m, 6)) * 10.0 ** rng.integers(-6, 2)
        if rng.uniform() < 0.2:
            W[1] = W[0]
        chord = np.linalg.norm(np.diff(W, axis=0), axis=1)
        if chord.sum() <= 1e-12:  # coinciding waypoints: the uniform knots
            ref = np.linspace(0.0, 1.0, m)
        else:
            ref = 0.5 * (np.concatenate([[0.0], np.cumsum(chord)]) / chord.sum()) + 0.5 * np.linspace(0.0, 1.0, m)
            ref[0], ref[-1] = 0.0, 1.0
        assert np.array_equal(path_knots(W), ref)
        assert np.array_equal(_row_norms(np.diff(W, axis=0)), chord)
        s = np.concatenate([rng.uniform(-0.1, 1.1, 50), ref])
        assert np.array_equal(_interval(ref, s), np.clip(np.searchsorted(ref, s, side="right") - 1, 0, m - 2))
    for m in range(2, 30):  # coinciding waypoints: the uniform knots themselves
        assert np.array_equal(path_knots(np.zeros((m, 6))), np.linspace(0.0, 1.0, m))


def test_knots_strict_with_repeated_waypoints():
    W = np.zeros((8, 6))
    W[4:] = 1.0
    W[2] = W[1]
    k = path_knots(W)
    assert k[0] == 0 and k[-1] == 1 and np.all(np.diff(k) > 0)


def test_bad_input():
    with pytest.raises(InvalidInputError, match="waypoints"):
        JointPath(np.zeros((8, 5)))
    W = np.zeros((8, 6)); W[3, 2] = np.nan
    with pytest.raises(InvalidInputError, match="NaN"):
        JointPath(W)
    with pytest.raises(InvalidInputError, match="knots"):
        JointPath(np.random.default_rng(0).normal(size=(3, 6)), knots=[0, 0.7, 0.5])
