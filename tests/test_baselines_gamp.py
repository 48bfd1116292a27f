"""GAMP baseline (editmp/baselines/gamp.py): a conditional GAN over ProMP weights.

Fitted on small seeded demonstration sets made here (generate_demos, 20 each), never on out/demos,
with short trainings (a small network, hundreds of steps: about a second or two each).
"""

import numpy as np
import pytest
import torch

from editmp.baselines import BaselineFailed, conditioning
from editmp.baselines.gamp import (
    GAMPBaseline,
    GAMPConfig,
    condition_vector,
    dense_paths,
    project_weights,
    rbf_basis,
    reconstruct,
)
from editmp.demos import Demos, generate_demos
from editmp.tasks import get_task
from safety import InvalidInputError, fk_batch

DEMO_SEED = 7
#: a short training for tests: small networks, few steps, a faster generator (measured: the
#: conditional fit R^2 below reaches 0.52-0.58 on avoid and 0.66-0.74 on chair over seeds 0-3)
SHORT = {"steps": 1000, "hidden": 64, "batch": 32, "lr_g": 2e-4, "lr_d": 1e-3, "ema": 0.99}


@pytest.fixture(scope="module")
def demos():
    cache = {}

    def get(task):
        if task not in cache:
            cache[task] = generate_demos(task, 20, "high", seed=DEMO_SEED)[0]
        return cache[task]

    return get


@pytest.fixture(scope="module")
def fitted(demos):
    cache = {}

    def get(task, **kw):
        key = (task, tuple(sorted(kw.items())))
        if key not in cache:
            cache[key] = GAMPBaseline(GAMPConfig(**{**SHORT, **kw})).fit(demos(task))
        return cache[key]

    return get


def test_rbf_basis_is_normalised():
    phi = rbf_basis(15, np.linspace(0, 1, 99), 1.25)
    assert phi.shape == (99, 15)
    assert np.allclose(phi.sum(1), 1.0)
    assert np.all(phi > 0)


@pytest.mark.parametrize("task", ["avoid", "chair"])
def test_ridge_projection_reconstructs_the_demonstrations(demos, task):
    """Projected and reconstructed with the default basis (15 RBFs, width 1.25), the demos' waypoints
    come back within 0.02 rad and 5 mm of TCP (measured: avoid 0.003 rad / 1.2 mm, chair 0.009 rad /
    3.5 mm on these 20; 1.6 mm / 3.7 mm at most on the 512-demo sets); the end within the 10 mm goal
    tolerance is what matters for success."""
    d = demos(task)
    cfg = GAMPConfig()
    phi = rbf_basis(cfg.n_basis, np.linspace(0, 1, cfg.n_dense), cfg.basis_width)
    Y = dense_paths(d.joints, cfg.n_dense)
    step = (cfg.n_dense - 1) // 7  # waypoint i is dense sample step * i
    assert np.allclose(Y[:, ::step], d.joints, atol=1e-12)  # the dense path passes through the waypoints
    W = project_weights(Y, phi, cfg.ridge)
    assert W.shape == (20, 6, cfg.n_basis)
    R = reconstruct(W, phi)[:, ::step]
    assert np.abs(R - d.joints).max() < 0.02
    tcp = conditioning(d.scenes[0]).tcp
    err = np.linalg.norm(fk_batch(R, tcp)[..., :3, 3] - fk_batch(d.joints, tcp)[..., :3, 3], axis=-1)
    assert err.max() < 0.005
    # a coarse basis cannot: 4 RBFs lose the detour (the bound is not vacuous)
    phi4 = rbf_basis(4, np.linspace(0, 1, cfg.n_dense), cfg.basis_width)
    R4 = reconstruct(project_weights(Y, phi4, cfg.ridge), phi4)[:, ::step]
    assert np.linalg.norm(fk_batch(R4, tcp)[..., :3, 3] - fk_batch(d.joints, tcp)[..., :3, 3], axis=-1).max() > 0.005


def _sample_stats(b, d, n=500):
    z = torch.randn(n, b.config.latent, generator=torch.Generator().manual_seed(3)).numpy()
    mean_sample = b.waypoints_of(b.sample_weights(b.c_mean_, z)).mean(0)
    J = d.joints
    mu, sd = J.mean(0), J.std(0)
    rel = np.sqrt(((mean_sample - mu) ** 2).mean() / (sd ** 2).mean())
    cond_means = np.stack([b.waypoints_of(b.sample_weights(condition_vector(conditioning(s, b.mean_demo_)),
                                                           z[:200])).mean(0) for s in d.scenes])
    r2 = 1.0 - ((cond_means - J) ** 2).sum() / ((J - mu) ** 2).sum()
    return rel, r2


@pytest.mark.parametrize("task", ["avoid", "chair"])
def test_short_training_reproduces_the_mean_and_the_dependence_on_the_scene(demos, fitted, task):
    """After 1000 steps on 20 demos:

    - the mean of 500 samples G(z, c_mean) lies within 0.25 of the demos' RMS spread (per waypoint
      and joint, RMS over them) of the mean demonstration (measured 0.10-0.16 over seeds 0-3; the
      demos' own mean has a standard error of 1/sqrt(20) = 0.22 of their spread, so a tighter bound
      would test noise);
    - and G has learned how the movement depends on the scene: the mean sample for each demo's own
      condition explains at least 30 % of the demos' variance (R^2 >= 0.3; measured 0.52-0.74).
      The untrained generator, whose output is already near the mean (normalised weights near 0),
      explains none (R^2 < 0.1): the second check is what training has to earn.
    """
    d = demos(task)
    rel, r2 = _sample_stats(fitted(task), d)
    assert rel < 0.25
    assert r2 >= 0.3
    _, r2_untrained = _sample_stats(GAMPBaseline(GAMPConfig(**{**SHORT, "steps": 1})).fit(d), d)
    assert r2_untrained < 0.1


def test_fit_is_deterministic_in_the_seed(demos):
    d = demos("avoid")
    cfg = {**SHORT, "steps": 200}
    a = GAMPBaseline(GAMPConfig(**cfg)).fit(d)
    b = GAMPBaseline(GAMPConfig(**cfg)).fit(d)
    c = GAMPBaseline(GAMPConfig(**cfg, seed=1)).fit(d)
    sa, sb, sc = (m.generator_.state_dict() for m in (a, b, c))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)
    assert np.array_equal(a.losses_, b.losses_)
    scene = get_task("avoid").sample_scene("high", 11)
    assert np.array_equal(a.generate(scene), b.generate(scene))
    # torch's global RNG is left as it was
    torch.manual_seed(5)
    x = torch.rand(1)
    torch.manual_seed(5)
    GAMPBaseline(GAMPConfig(**cfg)).fit(d)
    assert torch.equal(torch.rand(1), x)


@pytest.mark.parametrize("task", ["avoid", "chair"])
def test_generate_gives_finite_waypoints_from_the_start(fitted, task):
    b = fitted(task)
    t = get_task(task)
    for seed in (11, 12, 13):
        scene = t.sample_scene("high", seed)
        tau = b.generate(scene)
        assert tau.shape == (8, 6) and np.all(np.isfinite(tau))
        assert np.array_equal(tau[0], np.asarray(scene.start, float))
        taus, scores = b.candidates(scene)
        assert taus.shape == (b.config.candidates, 8, 6)
        assert np.all(np.diff(scores) >= 0)
        assert np.array_equal(taus[0], tau)
        # the score is the end's distance to the goal plus the via-point's distance to the path
        c = conditioning(scene, b.mean_demo_)
        end = fk_batch(tau[-1], c.tcp)[:3, 3]
        assert scores[0] >= np.linalg.norm(end - c.goal_xyz) - 1e-12


def test_fit_time_budget_stops_early(demos):
    b = GAMPBaseline(GAMPConfig(**{**SHORT, "steps": 100000})).fit(demos("avoid"), seconds=0.5)
    assert 1 <= len(b.losses_) < 100000
    assert b.fit_seconds_ < 5.0


def test_errors(demos, fitted):
    scene = get_task("avoid").sample_scene("high", 11)
    with pytest.raises(BaselineFailed, match="not fitted"):
        GAMPBaseline().generate(scene)
    with pytest.raises(BaselineFailed, match="not fitted"):
        GAMPBaseline().sample_weights(np.zeros(11))
    b = fitted("avoid")
    with pytest.raises(InvalidInputError, match="scene.task"):
        b.generate(get_task("chair").sample_scene("high", 11))
    with pytest.raises(InvalidInputError, match="scene"):
        b.generate("not a scene")
    with pytest.raises(InvalidInputError, match="c"):
        b.sample_weights(np.zeros(3))
    with pytest.raises(InvalidInputError, match="demos"):
        GAMPBaseline().fit(Demos(demos("avoid").joints))  # joints without scenes
    with pytest.raises(InvalidInputError, match="demos"):
        GAMPBaseline().fit(np.zeros((5, 7, 6)))
    with pytest.raises(InvalidInputError, match="seconds"):
        GAMPBaseline().fit(demos("avoid"), seconds=0)
    with pytest.raises(InvalidInputError, match="n_basis"):
        GAMPConfig(n_basis=1)
    with pytest.raises(InvalidInputError, match="ema"):
        GAMPConfig(ema=1.0)
    with pytest.raises(InvalidInputError, match="config"):
        GAMPBaseline(config={"steps": 10})
