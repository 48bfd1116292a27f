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

import torch
from torch import nn
from torch.nn import functional as F

from safety import InvalidInputError

from .netconfig import LATENT, N_JOINTS, T_STEPS, TOKEN, GANConfig, Normalizer  # noqa: F401 (re-exported)

__all__ = ["GANConfig", "Generator", "Discriminator", "Teacher", "Normalizer", "kl_loss", "positional_code",
           "T_STEPS", "N_JOINTS", "LATENT"]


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
