"""The EditMP networks (paper Sec. III-A, Fig. 3): generator, discriminator, Teacher Net, losses.

Shapes: a trajectory is (B, 8, 6) normalised joint angles (see :class:`Normalizer`); the
positional code is the one-hot (8, 8) of the waypoint index, concatenated to the 6 joint values
of each waypoint, so every token is 14 wide.

- :class:`Generator`: z (B, 8) ~ N(0, I) -> MLP -> (B, 8, 6) noise matrix -> concat code ->
  (B, 8, 14) -> ``depth`` Blocks -> per-token MLP -> (B, 8, 6).
- :class:`Discriminator`: trajectory + code -> (B, 8, 14), a learned class token (1, 14) in front,
  ``depth`` Blocks -> MLP on the class token -> (B,) logits.
- :class:`Teacher`: trajectory + code -> Blocks -> per-token MLP -> (B, 8, 6); trained to map
  ``alpha * tau_H + (1 - alpha) * noise`` back to tau_H (noise: generated trajectories minus
  their mean); the generator's Teacher loss is ``||T(tau_G) - tau_G||``.
- A Block is BatchNorm -> multi-head self-attention softmax(q k^T) v -> residual, then
  BatchNorm -> MLP -> residual.
- :func:`kl_loss`: KL divergence between the discriminator's outputs on a demonstration batch and
  a generated batch (paper Eq. 2), each turned into a distribution over the batch by a softmax.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from safety import InvalidInputError

__all__ = ["GANConfig", "Generator", "Discriminator", "Teacher", "Normalizer", "kl_loss", "positional_code",
           "T_STEPS", "N_JOINTS", "LATENT"]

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
    latent: dimension of z (the paper's 8, the default; the shipped avoid and chair models use 16
    and 32, see benchmarks/train_shipped.py). Our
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


def positional_code(batch: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """The one-hot waypoint code, (batch, 8, 8)."""
    return torch.eye(T_STEPS, device=device, dtype=dtype).expand(batch, T_STEPS, T_STEPS)


class _TokenNorm(nn.Module):
    """BatchNorm over the 14 features of every token (statistics over batch and waypoints)."""

    def __init__(self, dim: int):
        super().__init__()
        self.bn = nn.BatchNorm1d(dim)

    def forward(self, x):  # (B, n, d)
        bn = self.bn
        if self.training or bn.running_mean is None:
            return bn(x.transpose(1, 2)).transpose(1, 2)
        # eval: the same affine map from the running statistics, without BatchNorm1d's two transposes
        # and copies
        scale = torch.rsqrt(bn.running_var + bn.eps)
        shift = -bn.running_mean * scale
        if bn.affine:
            scale, shift = scale * bn.weight, shift * bn.weight + bn.bias
        return x * scale + shift


class Attention(nn.Module):
    def __init__(self, dim: int, heads: int, scaled: bool):
        super().__init__()
        self.heads, self.scaled = heads, scaled
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x):  # (B, n, d)
        B, n, d = x.shape
        h = self.heads
        q, k, v = self.qkv(x).reshape(B, n, 3, h, d // h).permute(2, 0, 3, 1, 4)
        att = q @ k.transpose(-1, -2)
        if self.scaled:
            att = att / math.sqrt(d // h)
        # softmax over the keys, written out: torch 2.13's CPU kernel for a last dimension of 8 took
        # 330 us on a (132, 2, 8, 8) batch against 100 us for these four operations (one-off measurement)
        e = (att - att.amax(-1, keepdim=True)).exp()
        y = (e / e.sum(-1, keepdim=True)) @ v  # (B, h, n, d/h)
        return self.out(y.transpose(1, 2).reshape(B, n, d))


class Block(nn.Module):
    """BatchNorm -> self-attention -> residual; BatchNorm -> MLP -> residual."""

    def __init__(self, dim: int, heads: int, width: int, scaled: bool):
        super().__init__()
        self.n1, self.att = _TokenNorm(dim), Attention(dim, heads, scaled)
        self.n2 = _TokenNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, width), nn.GELU(), nn.Linear(width, dim))

    def forward(self, x):
        x = x + self.att(self.n1(x))
        return x + self.mlp(self.n2(x))


def _blocks(cfg: GANConfig) -> nn.Sequential:
    return nn.Sequential(*[Block(TOKEN, cfg.heads, cfg.width, cfg.scaled_attention) for _ in range(cfg.depth)])


def _with_code(x: torch.Tensor) -> torch.Tensor:
    return torch.cat([x, positional_code(x.shape[0], x.device, x.dtype)], dim=-1)


class Generator(nn.Module):
    """G: z (B, 8) -> normalised trajectory (B, 8, 6)."""

    def __init__(self, cfg: GANConfig):
        super().__init__()
        self.cfg = cfg
        self.noise = nn.Sequential(nn.Linear(cfg.latent, cfg.width), nn.GELU(), nn.Linear(cfg.width, T_STEPS * N_JOINTS))
        self.blocks = _blocks(cfg)
        self.head = nn.Sequential(nn.Linear(TOKEN, cfg.width), nn.GELU(), nn.Linear(cfg.width, N_JOINTS))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        if z.ndim != 2 or z.shape[1] != self.cfg.latent:
            raise InvalidInputError("z", f"a tensor of shape (B, {self.cfg.latent})", f"shape {tuple(z.shape)}")
        x = self.noise(z).reshape(-1, T_STEPS, N_JOINTS)
        return self.head(self.blocks(_with_code(x)))


class Discriminator(nn.Module):
    """D: normalised trajectory (B, 8, 6) -> logits (B,)."""

    def __init__(self, cfg: GANConfig):
        super().__init__()
        self.cls = nn.Parameter(torch.zeros(1, 1, TOKEN))
        self.blocks = _blocks(cfg)
        self.head = nn.Sequential(nn.Linear(TOKEN, cfg.width), nn.GELU(), nn.Linear(cfg.width, 1))

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        x = torch.cat([self.cls.expand(tau.shape[0], 1, TOKEN), _with_code(tau)], dim=1)
        return self.head(self.blocks(x)[:, 0]).squeeze(-1)


class Teacher(nn.Module):
    """T: normalised trajectory (B, 8, 6) -> its denoised version (B, 8, 6)."""

    def __init__(self, cfg: GANConfig):
        super().__init__()
        self.blocks = _blocks(cfg)
        self.head = nn.Sequential(nn.Linear(TOKEN, cfg.width), nn.GELU(), nn.Linear(cfg.width, N_JOINTS))

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        return tau + self.head(self.blocks(_with_code(tau)))


def kl_loss(d_real: torch.Tensor, d_fake: torch.Tensor) -> torch.Tensor:
    """KL(p_real || p_fake) of the discriminator's outputs, each softmaxed over its batch (Eq. 2)."""
    p = F.log_softmax(d_real, dim=0)
    q = F.log_softmax(d_fake, dim=0)
    return (p.exp() * (p - q)).sum()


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
        if isinstance(joints, torch.Tensor):
            return (joints - self._t(self.mean, joints)) / self._t(self.std, joints)
        return (np.asarray(joints) - self.mean) / self.std

    def decode(self, x):
        if isinstance(x, torch.Tensor):
            return x * self._t(self.std, x) + self._t(self.mean, x)
        return np.asarray(x) * self.std + self.mean

    @staticmethod
    def _t(a: np.ndarray, like: torch.Tensor) -> torch.Tensor:
        return torch.as_tensor(np.array(a), dtype=like.dtype, device=like.device)
