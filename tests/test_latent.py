"""The latent dimension from the demonstrations: the affine bound on data of known rank, the choice."""

import numpy as np
import pytest

from editmp.latent import HEADROOM, MULTIPLE, affine_bound, affine_bound_tcp, choose_latent
from safety import InvalidInputError, tcp_positions


def _rank_k_paths(k, n, rng, spread=0.05, noise=0.0):
    """n TCP paths (n, 8, 3) [m] on an exactly k-dimensional affine subspace (plus noise)."""
    base = rng.uniform(-0.5, 0.5, 24)
    B, _ = np.linalg.qr(rng.normal(size=(24, 24)))
    C = rng.normal(0, spread, (n, k))
    X = base + C @ B[:, :k].T + rng.normal(0, noise, (n, 24))
    return X.reshape(n, 8, 3)


@pytest.mark.parametrize("k", [0, 1, 3, 7, 12, 20])
def test_known_rank_is_found(k, rng):
    P = _rank_k_paths(k, 300, rng)
    c = choose_latent(P=P, headroom=1, multiple=1)
    assert c.k_bound == k and c.latent == max(1, k)
    b = c.bound
    assert b.share(k, 0.005) == 1.0 and b.median[k] < 1e-12
    if k:
        assert b.share(k - 1, 0.005) < 0.9  # one dimension fewer misses the target
    # with sub-millimetre noise the same k; the default headroom and rounding on top
    d = choose_latent(P=_rank_k_paths(k, 300, rng, noise=0.0002))
    assert d.k_bound == k
    assert d.latent == max(MULTIPLE, int(np.ceil(HEADROOM * k / MULTIPLE)) * MULTIPLE)
    assert d.latent % MULTIPLE == 0 and d.latent >= HEADROOM * k
    assert f"k = {k}" in d.summary()


def test_bound_is_monotone_and_exact_at_full_rank(rng):
    P = rng.normal(0, 0.05, (40, 8, 3))
    b = affine_bound_tcp(P)
    assert b.ks == tuple(range(25))
    assert np.all(np.diff(b.shares, axis=0) >= 0) and np.all(np.diff(b.median) <= 1e-15)
    assert b.share(24, 0.005) == 1.0 and b.share(30, 0.010) == 1.0
    small = affine_bound_tcp(P[:5])  # 5 paths span 4 dimensions about their mean
    assert small.ks[-1] == 4 and small.median[-1] < 1e-12


def test_joints_bound_is_the_tcp_paths_bound(rng):
    from editmp.tasks.chair import home_configuration
    from safety import get_tool

    q = home_configuration() + rng.normal(0, 0.2, (30, 8, 6))
    tcp = get_tool("screwdriver").tcp
    a, b = affine_bound(q, tcp), affine_bound_tcp(tcp_positions(q, tcp))
    np.testing.assert_array_equal(a.shares, b.shares)
    assert choose_latent(q, tcp).latent == choose_latent(P=tcp_positions(q, tcp)).latent


def test_the_benchmark_uses_the_library_bound(rng):
    from benchmarks.ablate_latent import pca_bound
    from editmp.coverage import tcp_of_task
    from editmp.tasks.chair import home_configuration

    q = home_configuration() + rng.normal(0, 0.1, (30, 8, 6))
    got = pca_bound(q, "chair", ks=(2, 6))
    b = affine_bound(q, tcp_of_task("chair"))
    assert got == b.to_dict(ks=(2, 6)) and set(got) == {"2", "6"}


def test_bad_input():
    with pytest.raises(InvalidInputError, match="P"):
        affine_bound_tcp(np.zeros((1, 8, 3)))
    with pytest.raises(InvalidInputError, match="joints"):
        affine_bound(np.zeros((4, 7, 6)))
    P = np.zeros((4, 8, 3))
    with pytest.raises(InvalidInputError, match="headroom"):
        choose_latent(P=P, headroom=0.5)
    with pytest.raises(InvalidInputError, match="target"):
        choose_latent(P=P, target=((0.01, 1.5),))
    with pytest.raises(InvalidInputError, match="multiple"):
        choose_latent(P=P, multiple=0)
