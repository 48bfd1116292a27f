"""The numpy decode (editmp.infer): its GELU against the float64 reference, the forward pass against
torch's Generator on seeded random networks of every shape the config allows, and the digest that
names the decode in cache keys."""

import warnings

import numpy as np
import pytest

from editmp import infer
from editmp.infer import NumpyGenerator, gelu

GELU_BOUND = 1e-6  # what editmp/infer.py states for its GELU (absolute, over the reals)


def _gelu64(x: np.ndarray) -> np.ndarray:
    """torch.nn.GELU() in float64: x Phi(x), through erfc on each side (no cancellation)."""
    from scipy.special import erfc

    x = np.asarray(x, np.float64)
    with np.errstate(invalid="ignore"):
        return np.where(x > 0, x - x * 0.5 * erfc(x / np.sqrt(2)), x * 0.5 * erfc(-x / np.sqrt(2)))


def test_gelu_within_its_bound_on_a_dense_grid_and_out_to_1e4():
    x = np.concatenate([np.linspace(-30, 30, 2_000_001), np.geomspace(1e-30, 1e4, 20001),
                        -np.geomspace(1e-30, 1e4, 20001)]).astype(np.float32)
    err = np.abs(gelu(x).astype(np.float64) - _gelu64(x))
    assert err.max() <= GELU_BOUND
    pos, neg = x > 8, x < -8  # g(|x|) < 1e-14 there (its approximation < 1e-12)
    assert np.array_equal(gelu(x[pos]), x[pos])
    assert np.abs(gelu(x[neg])).max() < 1e-12 and np.array_equal(gelu(x[x < -23.1]), np.zeros((x < -23.1).sum()))


def test_gelu_on_seeded_random_values_of_every_scale():
    rng = np.random.default_rng(5)
    x = (rng.standard_normal(200_000) * 10.0 ** rng.uniform(-8, 4, 200_000)).astype(np.float32)
    assert np.abs(gelu(x).astype(np.float64) - _gelu64(x)).max() <= GELU_BOUND


def test_gelu_at_the_extremes_as_torch():
    import torch

    f32 = np.finfo(np.float32)
    x = np.array([-np.inf, np.inf, np.nan, -f32.max, f32.max, -1e4, 1e4, 0.0, -0.0, f32.tiny, -f32.tiny,
                  f32.smallest_subnormal, -14.0, -23.0, -23.2, 23.2, -30.0, -31.0], np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow or invalid-value warning escapes
        got = gelu(x)
    ref = torch.nn.GELU()(torch.from_numpy(x)).numpy()
    assert got[0] == 0 and got[1] == np.inf and np.isnan(got[2])
    assert np.isnan(ref[2])
    fin = np.isfinite(ref)
    assert np.abs(got[fin].astype(np.float64) - ref[fin]).max() <= GELU_BOUND
    assert got.dtype == np.float32 and got.shape == x.shape


def test_gelu_leaves_its_input_and_takes_any_layout():
    rng = np.random.default_rng(2)
    x = rng.standard_normal((40, 130)).astype(np.float32)
    keep = x.copy()
    for view in (x, x.T, x[::3, 1::2], x.astype(np.float64)):
        out = gelu(view)
        assert out.dtype == np.float32 and out.shape == view.shape
        assert np.abs(out - _gelu64(np.asarray(view, np.float32))).max() <= GELU_BOUND
    assert np.array_equal(x, keep)


def _random_generator(depth, heads, latent, scaled):
    """A seeded random Generator (weights and BatchNorm statistics, not the identity), eval mode."""
    import torch

    from editmp.gan import Generator
    from editmp.netconfig import GANConfig

    torch.manual_seed(depth * 100 + heads * 10 + latent)
    g = Generator(GANConfig(depth=depth, heads=heads, latent=latent, width=48, scaled_attention=scaled))
    with torch.no_grad():
        for name, p in g.named_parameters():
            p.add_(0.1 * torch.randn_like(p))
        for name, b in g.named_buffers():
            if name.endswith("running_mean"):
                b.copy_(0.5 * torch.randn_like(b))
            elif name.endswith("running_var"):
                b.copy_(torch.rand_like(b) * 2 + 0.2)
    return g.eval()


@pytest.mark.parametrize("depth,heads,latent,scaled", [(1, 1, 8, False), (2, 2, 16, True), (2, 7, 5, False),
                                                       (3, 14, 32, True), (1, 2, 3, True)])
def test_numpy_generator_decodes_what_torch_does_on_random_networks(depth, heads, latent, scaled):
    """Seeded random weights and BatchNorm statistics (not the identity): every map, norm and bias
    the decode takes into its matrices is checked, with and without the scores' scaling. Outputs of
    order 1 (the shipped models' scale); measured within 2.2e-6."""
    import torch

    g = _random_generator(depth, heads, latent, scaled)
    ng = NumpyGenerator({k: v.numpy() for k, v in g.state_dict().items()}, depth, heads, latent, scaled)
    rng = np.random.default_rng(latent)
    for B in (1, 3, 17, 200):
        z = rng.standard_normal((B, latent)).astype(np.float32)
        with torch.no_grad():
            ref = g(torch.from_numpy(z)).numpy()
        got = ng(z)
        assert got.shape == (B, 8, 6) and got.dtype == np.float32
        assert np.abs(got - ref).max() < 1e-5
    assert ng(np.zeros((0, latent), np.float32)).shape == (0, 8, 6)


@pytest.mark.parametrize("depth,heads,latent,scaled", [(1, 1, 8, False), (2, 2, 16, True), (2, 7, 5, False),
                                                       (3, 14, 32, True), (1, 2, 3, True)])
def test_jvp_is_torch_s_jacobian_and_leaves_the_values_as_they_are(depth, heads, latent, scaled):
    """NumpyGenerator.jvp: its values are __call__'s bit for bit, its derivatives along every latent
    axis torch's autograd Jacobian of the same network in float64, on seeded random networks of
    every shape (the attention's softmax, the GELUs, the norms folded into the maps)."""
    import torch

    g = _random_generator(depth, heads, latent, scaled)
    ng = NumpyGenerator({k: v.numpy() for k, v in g.state_dict().items()}, depth, heads, latent, scaled)
    g64 = g.double()
    rng = np.random.default_rng(latent + 1)
    for B in (1, 5):
        z = rng.standard_normal((B, latent)).astype(np.float32)
        y, dy = ng.jvp(z)
        assert np.array_equal(y, ng(z))
        assert dy.shape == (B, latent, 8, 6) and dy.dtype == np.float32
        J = torch.autograd.functional.jacobian(g64, torch.from_numpy(z).double()).numpy()  # (B, 8, 6, B, L)
        ref = np.stack([J[b, :, :, b, :] for b in range(B)]).transpose(0, 3, 1, 2)
        assert np.abs(dy - ref).max() <= 1e-4 * max(1.0, np.abs(ref).max())
    with pytest.raises(Exception, match="z"):
        ng.jvp(np.zeros((2, latent + 1), np.float32))


def _rounded_gelu_(x: np.ndarray) -> np.ndarray:
    """GELU correctly rounded to float32 (from float64), in place: the reference for rounding noise."""
    x[...] = _gelu64(x)
    return x


@pytest.mark.parametrize("task", ["rectangle", "avoid", "chair"])
def test_forward_differences_of_the_decode_as_smooth_as_with_a_rounded_gelu(task, monkeypatch):
    """Fast editing differences the decode with steps of 1e-3 in z: float32 rounding that jumps
    about makes its Jacobians noisy. Against torch's decode in float64, the forward-difference
    Jacobian's rms error with the decode's GELU is within 20 % of what a correctly rounded GELU gives
    (a GELU that raises a polynomial to a high power, Q^32, gave 1.6x)."""
    import torch

    from editmp.gan import Generator
    from editmp.model import load_model

    m = load_model(task)
    c = m.config
    ref = Generator(c)
    ref.load_state_dict({k: torch.from_numpy(np.asarray(v)) for k, v in m.weights.items()})
    ref = ref.double().eval()
    z = np.random.default_rng(3).standard_normal((128, c.latent)).astype(np.float32)
    zz = np.concatenate([z[:, None], z[:, None] + np.float32(1e-3) * np.eye(c.latent, dtype=np.float32)[None]], 1)
    zz = zz.reshape(-1, c.latent)

    def jac(decode):
        y = np.asarray(decode(zz), np.float64).reshape(len(z), 1 + c.latent, -1)
        return (y[:, 1:] - y[:, :1]) / 1e-3

    with torch.no_grad():
        exact = jac(lambda a: ref(torch.from_numpy(a.astype(np.float64))).numpy())
    g = NumpyGenerator(m.weights, c.depth, c.heads, c.latent, c.scaled_attention)
    ours = np.sqrt(((jac(g) - exact) ** 2).mean())
    monkeypatch.setattr(infer, "_gelu_", _rounded_gelu_)
    rounded = np.sqrt(((jac(g) - exact) ** 2).mean())
    assert ours <= 1.2 * rounded


def test_decode_of_far_codes_is_finite_and_silent():
    from editmp.model import load_model

    m = load_model("rectangle")
    z = (np.random.default_rng(9).standard_normal((33, m.latent)) * 1e3).astype(np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = m.decode_np(z)
    assert np.isfinite(out).all()


def test_gelu_of_large_arrays_as_of_their_parts():
    """Above ``_FILLED_MAX`` values the clip and the maximum take a scalar instead of a kept array:
    the same values."""
    rng = np.random.default_rng(4)
    x = (rng.standard_normal(infer._FILLED_MAX + 777) * 5).astype(np.float32)
    half = x.size // 2
    assert np.array_equal(gelu(x), np.concatenate([gelu(x[:half]), gelu(x[half:])]))
