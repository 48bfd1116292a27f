import numpy as np
import pytest
import torch

from editmp.coverage import coverage, invert, invert_tcp, tcp_of_task
from editmp.gan import GANConfig
from editmp.train import train
from safety import InvalidInputError, fk_batch


@pytest.fixture(scope="module")
def model():
    from editmp import generate_demos

    demos, _ = generate_demos("rectangle", 24, "high", seed=4)
    return train(demos.joints, "rectangle", None, GANConfig(depth=1, width=32, batch=24), steps=30, seed=0,
                 threads=1).model


def test_own_samples_are_covered(model):
    samples = model.sample(64, seed=3)
    res = coverage(model, samples, restarts=4, steps=300)
    assert res.share(0.010) >= 0.99, res.summary()


def test_shifted_demonstrations_are_not_covered(model):
    samples = model.sample(64, seed=3)
    P = fk_batch(samples, tcp_of_task("rectangle"))[..., :3, 3]
    inv = invert_tcp(model, P + [0.0, 0.0, 0.05], restarts=2, steps=200)
    assert np.mean(inv.distance < 0.010) <= 0.05


def test_inversion_finds_a_known_code(model):
    z = torch.randn(8, 8, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        tau = model.decode(z).double().numpy()
    inv = invert(model, tau, restarts=2, steps=300)
    assert inv.z.shape == (8, 8) and np.median(inv.distance) < 0.002


def test_bad_input(model):
    with pytest.raises(InvalidInputError, match="shape"):
        invert(model, np.zeros((3, 7, 6)))
    with pytest.raises(InvalidInputError, match="restarts"):
        invert(model, np.zeros((3, 8, 6)), restarts=0)
