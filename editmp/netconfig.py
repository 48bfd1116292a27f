"""The EditMP networks' sizes and settings, and the normalisation of joint trajectories.

Kept apart from :mod:`editmp.gan` (which defines the torch modules) so that reading a model's
configuration, normalising and planning need no torch; :mod:`editmp.gan` re-exports every name.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from safety import InvalidInputError

__all__ = ["GANConfig", "Normalizer", "T_STEPS", "N_JOINTS", "LATENT", "TOKEN"]

T_STEPS, N_JOINTS, LATENT = 8, 6, 8
TOKEN = N_JOINTS + T_STEPS  # 14


@dataclass(frozen=True)
class GANConfig:
    """Sizes and loss weights of the EditMP GAN (defaults chosen by measurement on a 2-core CPU).

    Measured on 512 avoid demonstrations, 5 minutes of training on one thread each (two runs side
    by side), coverage at 10 / 5 mm; the variants are those of ``benchmarks/ablate_gan.py`` (these
    figures come from earlier runs of the same code paths before that script was committed;
    its results file is not committed yet; the first variant ran 7 minutes). The paper's equal
    weights (adversarial, Teacher, KL = 1, 1, 1, no codes) 2.0 / 0.0 %; with latent codes
    (w_rec 1) 4.3 / 0.0 %; Teacher and KL at 0.1, generator lr 1e-3: 61 / 8.6 %; w_rec 10: 70 / 9.0 %;
    width 128: 94 / 27 %; width 256: 83 / 15 % (fewer steps); width 128, w_rec 30, EMA 0.99:
    97 / 30 % (the defaults).

    depth: Blocks per network; heads: attention heads (divide 14: 1, 2, 7, 14); width: hidden width
    of every MLP; alpha: Teacher mixing weight; w_adv, w_teacher, w_kl: generator loss weights;
    lr_g, lr_d, lr_t: Adam learning rates; batch: demonstrations per step (per process);
    scaled_attention: divide q k^T by sqrt(head size) (the paper writes softmax(q k^T) v: False).
    r1: weight of the R1 gradient penalty on the discriminator at demonstrations (an addition to
    the paper's losses: without it the discriminator wins within a few hundred steps on a CPU
    batch and the generator stops learning; 0 turns it off).
    d_noise: std of Gaussian instance noise added to every trajectory the discriminator sees (in
    normalised units; an addition: joints that never move in the demonstrations, such as
    wrist_3 in rectangles, otherwise give the discriminator a trivial tell).
    w_rec, w_prior, lr_codes: latent codes per demonstration, learnt with the generator (an
    addition for coverage, after GLO / latent-optimised GANs): every demonstration i keeps a code
    z_i, the generator gets ``w_rec * ||G(z_i) - tau_i||^2`` and the codes a moment-matching
    prior ``w_prior * (|mean z|^2 + |cov z - I|^2)`` so that z ~ N(0, I) still samples the
    demonstrations' distribution. With w_rec = 0 the losses are the paper's alone.
    latent: dimension of z (the paper's 8, the default here; ``editmp train`` without ``--latent``
    chooses it from the demonstrations, :func:`editmp.train.default_config`; the shipped avoid and
    chair models use 16 and 32, see benchmarks/train_shipped.py). Our
    demonstrators vary in more independent directions than 8 (``benchmarks/ablate_latent.py``:
    the best 8-dimensional affine fit reproduces 47 % of the chair demonstrations within 10 mm, a
    12-dimensional one 100 %), so a wider latent is the first thing to try for coverage.
    w_tcp: weight of a reconstruction in task space (an addition; needs w_rec > 0): the mean
    squared distance [cm^2] between the TCP waypoints of G(z_i) and of demonstration i. The joint
    space loss weighs every joint alike; this one weighs them by what they move the tool.
    w_task: weight of the task's invariants on generated movements (an addition):
    the mean Huber loss (r^2 for |r| <= 1, 2|r| - 1 beyond: samples far off do not dominate) of
    :meth:`Task.invariant_residual_torch` of G(z) for random z (r in units of the success check's
    tolerance), for tasks that have them (rectangle: the drawing plane and the
    pen's orientation); demonstrations keep them, so the target distribution is unchanged.
    Both 0 by default (the paper's losses and the codes alone).
    """

    depth: int = 2
    heads: int = 2
    width: int = 128
    alpha: float = 0.95
    w_adv: float = 1.0
    w_teacher: float = 0.1
    w_kl: float = 0.1
    lr_g: float = 1e-3
    lr_d: float = 2e-4
    lr_t: float = 1e-3
    batch: int = 128
    scaled_attention: bool = False
    r1: float = 1.0
    d_noise: float = 0.1
    w_rec: float = 30.0
    w_prior: float = 1.0
    lr_codes: float = 1e-2
    latent: int = LATENT
    w_tcp: float = 0.0
    w_task: float = 0.0

    def __post_init__(self):
        for f in ("depth", "heads", "width", "batch", "latent"):
            v = getattr(self, f)
            if not isinstance(v, int) or v < 1:
                raise InvalidInputError(f"config.{f}", "a positive integer", v)
        if TOKEN % self.heads:
            raise InvalidInputError("config.heads", "a divisor of 14 (1, 2, 7 or 14)", self.heads)
        if not 0.0 < self.alpha < 1.0:
            raise InvalidInputError("config.alpha", "a number in (0, 1)", self.alpha)
        for f in ("w_adv", "w_teacher", "w_kl", "lr_g", "lr_d", "lr_t", "r1", "d_noise", "w_rec", "w_prior",
                  "lr_codes", "w_tcp", "w_task"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InvalidInputError(f"config.{f}", "a finite number >= 0", v)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "GANConfig":
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise InvalidInputError("config", f"fields among {sorted(known)}", sorted(unknown))
        return cls(**d)


@dataclass(frozen=True)
class Normalizer:
    """Per-(waypoint, joint) affine normalisation of joint trajectories, fitted on demonstrations.

    mean, std: (8, 6) [rad]; std is floored at ``1e-3`` rad (a joint that never moves, such as
    wrist_3 in the published rectangles, would otherwise divide by zero).
    """

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, joints: np.ndarray) -> "Normalizer":
        j = np.asarray(joints, np.float64)
        return cls(j.mean(0), np.maximum(j.std(0), 1e-3))

    def encode(self, joints):
        if _is_tensor(joints):
            return (joints - self._t(self.mean, joints)) / self._t(self.std, joints)
        return (np.asarray(joints) - self.mean) / self.std

    def decode(self, x):
        if _is_tensor(x):
            return x * self._t(self.std, x) + self._t(self.mean, x)
        return np.asarray(x) * self.std + self.mean

    @staticmethod
    def _t(a: np.ndarray, like):
        import torch

        return torch.as_tensor(np.array(a), dtype=like.dtype, device=like.device)


def _is_tensor(x) -> bool:
    """Whether x is a torch tensor, without importing torch where it is not loaded."""
    return type(x).__module__.startswith("torch")
