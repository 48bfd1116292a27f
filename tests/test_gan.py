import numpy as np
import pytest
import torch

from editmp.gan import Discriminator, GANConfig, Generator, Normalizer, Teacher, kl_loss
from editmp.train import train
from safety import InvalidInputError

SMALL = GANConfig(depth=1, width=32, batch=32)


def test_shapes():
    cfg = GANConfig()
    G, D, T = Generator(cfg), Discriminator(cfg), Teacher(cfg)
    x = G(torch.randn(5, 8))
    assert x.shape == (5, 8, 6) and D(x).shape == (5,) and T(x).shape == (5, 8, 6)
    with pytest.raises(InvalidInputError, match="shape"):
        G(torch.randn(5, 7))


def test_determinism():
    outs = []
    for _ in range(2):
        torch.manual_seed(7)
        G = Generator(SMALL).eval()
        outs.append(G(torch.ones(3, 8)))
    assert torch.equal(outs[0], outs[1])


@pytest.mark.parametrize("field, value", [("heads", 3), ("depth", 0), ("alpha", 1.0), ("lr_g", -1.0)])
def test_config_validation(field, value):
    with pytest.raises(InvalidInputError, match=f"config.{field}"):
        GANConfig(**{field: value})


def test_config_round_trip():
    assert GANConfig.from_dict(SMALL.to_dict()) == SMALL
    with pytest.raises(InvalidInputError):
        GANConfig.from_dict({"depth": 2, "colour": "red"})


def test_kl_loss():
    a = torch.randn(16)
    assert kl_loss(a, a).item() == pytest.approx(0.0, abs=1e-7)
    assert kl_loss(a, -a).item() > 0


def test_normalizer_round_trip(rng):
    j = rng.normal(0, 1, (20, 8, 6))
    j[:, :, 5] = 0.3  # a joint that never moves
    n = Normalizer.fit(j)
    assert np.allclose(n.decode(n.encode(j)), j)
    t = torch.tensor(j)
    assert torch.allclose(n.decode(n.encode(t)), t)
    assert np.all(n.std >= 1e-3)


def test_few_steps_lower_the_teacher_loss(tmp_path):
    """A toy set of smooth trajectories: the Teacher learns to denoise it within 60 steps."""
    rng = np.random.default_rng(0)
    s = np.linspace(0, 1, 8)[None, :, None]
    joints = rng.uniform(-1, 1, (64, 1, 6)) * s + rng.uniform(-0.5, 0.5, (64, 1, 6))
    log = tmp_path / "log.csv"
    train(joints, "rectangle", steps=60, seed=0, threads=1, config=SMALL, log=log)
    rows = np.genfromtxt(log, delimiter=",", names=True)
    assert rows["t_loss"][-1] < 0.5 * rows["t_loss"][0]


def test_eval_token_norm_and_attention_match_torch_reference():
    """The eval-mode token norm (its affine map) equals BatchNorm1d's own eval output, and the
    attention's written-out softmax equals torch.softmax, on seeded random weights and inputs; in
    training mode the token norm still uses the batch's statistics."""
    from editmp.gan import Attention, _TokenNorm

    g = torch.Generator().manual_seed(0)
    tn = _TokenNorm(14)
    with torch.no_grad():
        tn.bn.running_mean.copy_(torch.randn(14, generator=g))
        tn.bn.running_var.copy_(torch.rand(14, generator=g) + 0.1)
        tn.bn.weight.copy_(torch.randn(14, generator=g))
        tn.bn.bias.copy_(torch.randn(14, generator=g))
    x = torch.randn(32, 8, 14, generator=g)
    tn.eval()
    ref = tn.bn(x.transpose(1, 2)).transpose(1, 2)
    assert torch.allclose(tn(x), ref, atol=1e-5, rtol=1e-5)
    tn.train()
    y = tn(x)
    assert torch.allclose(y.mean(dim=(0, 1)), tn.bn.bias, atol=1e-4)  # batch statistics, not running ones
    att = Attention(14, 2, scaled=False)
    B, n, d = x.shape
    q, k, v = att.qkv(x).reshape(B, n, 3, 2, d // 2).permute(2, 0, 3, 1, 4)
    ref = att.out((torch.softmax(q @ k.transpose(-1, -2), -1) @ v).transpose(1, 2).reshape(B, n, d))
    assert torch.allclose(att(x), ref, atol=1e-5, rtol=1e-5)
    big = Attention(14, 2, scaled=False)
    with torch.no_grad():
        big.qkv.weight.mul_(100.0)  # logits in the thousands: the written-out softmax must not overflow
    out = big(x)
    assert torch.isfinite(out).all()
