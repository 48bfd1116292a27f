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
