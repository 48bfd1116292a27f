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
