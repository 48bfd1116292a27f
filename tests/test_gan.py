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
