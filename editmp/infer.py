"""The generator's forward pass in numpy: decoding without torch.

:class:`NumpyGenerator` computes exactly what :class:`editmp.gan.Generator` computes in eval mode
(BatchNorm from its running statistics), in float32, from the same weights (a ``state_dict`` as
numpy arrays). Planning and fast editing decode with it, so that a process that plans never
imports torch (its import alone costs about a second, most of a cold start). The two agree to
float32 rounding and the erf approximation below (tested on every shipped model: within 1e-4 rad,
measured 1e-5).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["NumpyGenerator", "gelu", "erf32"]

T_STEPS, N_JOINTS = 8, 6
BN_EPS = 1e-5  # torch.nn.BatchNorm1d's default, which the generator's token norms use
_CODE = np.eye(T_STEPS, dtype=np.float32)


# erf as a rational function in float32 (the approximation Eigen uses for float erf): |error| <=
# 4.3e-7 over the reals (measured on a grid of 2e6 points against scipy.special.erf in float64),
# 5.3x faster than scipy's erf on float32 arrays, which computes in double (489 against 2581 us
# for 1056 x 128 values, benchmarks/bench_speed.py's parts)
_ERF_P = tuple(np.float32(a) for a in (-2.72614225801306e-10, 2.77068142495902e-08, -2.10102402082508e-06,
                                       -5.69250639462346e-05, -7.34990630326855e-04, -2.95459980854025e-03,
                                       -1.60960333262415e-02))
_ERF_Q = tuple(np.float32(b) for b in (-1.45660718464996e-05, -2.13374055278905e-04, -1.68282697438203e-03,
                                       -7.37332916720468e-03, -1.42647390514189e-02))
_FOUR = np.float32(4.0)
_RSQRT2 = np.float32(1.0 / math.sqrt(2.0))


def erf32(x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """erf of a float32 array (|error| <= 4.3e-7); ``out`` (x's shape, float32, may be x itself)
    receives the clipped argument and is overwritten."""
    x = np.clip(x, -_FOUR, _FOUR, out=out)
    x2 = x * x
    p = x2 * _ERF_P[0]
    p += _ERF_P[1]
    for a in _ERF_P[2:]:
        p *= x2
        p += a
    p *= x
    q = x2 * _ERF_Q[0]
    q += _ERF_Q[1]
    for b in _ERF_Q[2:]:
        q *= x2
        q += b
    return np.divide(p, q, out=p)


def gelu(x: np.ndarray) -> np.ndarray:
    """torch.nn.GELU() (the exact, erf form) in float32, to 1.4e-6."""
    y = x * _RSQRT2
    y = erf32(y, out=y)
    y += 1.0
    y *= x
    y *= 0.5
    return y


def _affine(x: np.ndarray, w: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x @ w + b, the sum in place."""
    y = x @ w
    y += b
    return y


class NumpyGenerator:
    """G: z (B, latent) -> normalised trajectories (B, 8, 6), float32.

    Args:
        weights: the generator's ``state_dict`` as numpy arrays (name -> array).
        depth: the :class:`~editmp.gan.GANConfig`'s depth.
        heads: its attention heads.
        latent: its latent dimension.
        scaled: its ``scaled_attention``.
    """

    def __init__(self, weights: dict, depth: int, heads: int, latent: int, scaled: bool):
        f = {k: np.ascontiguousarray(np.asarray(v, np.float32)) for k, v in weights.items()
             if not k.endswith("num_batches_tracked")}
        self.latent, self.heads, self.scaled = int(latent), int(heads), bool(scaled)

        def lin(name):  # y = x @ W.T + b, with W.T kept contiguous
            return np.ascontiguousarray(f[name + ".weight"].T), f[name + ".bias"]

        def norm(name):  # the eval BatchNorm as one affine map (editmp.gan._TokenNorm)
            scale = 1.0 / np.sqrt(f[name + ".running_var"] + np.float32(BN_EPS))
            shift = -f[name + ".running_mean"] * scale
            return (scale * f[name + ".weight"]).astype(np.float32), (shift * f[name + ".weight"]
                                                                       + f[name + ".bias"]).astype(np.float32)

        self.noise = (lin("noise.0"), lin("noise.2"))
        if self.noise[0][0].shape[0] != self.latent:
            raise ValueError(f"noise.0 takes {self.noise[0][0].shape[0]} inputs, the latent is {self.latent}")
        self.blocks = [(norm(f"blocks.{i}.n1.bn"), lin(f"blocks.{i}.att.qkv"), lin(f"blocks.{i}.att.out"),
                        norm(f"blocks.{i}.n2.bn"), lin(f"blocks.{i}.mlp.0"), lin(f"blocks.{i}.mlp.2"))
                       for i in range(int(depth))]
        self.head = (lin("head.0"), lin("head.2"))

    def __call__(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, np.float32)
        if z.ndim != 2 or z.shape[1] != self.latent:
            from safety import InvalidInputError

            raise InvalidInputError("z", f"an array of shape (B, {self.latent})", f"shape {z.shape}")
        B = z.shape[0]
        n = B * T_STEPS
        (w0, b0), (w1, b1) = self.noise
        d = N_JOINTS + T_STEPS
        x = np.empty((B, T_STEPS, d), np.float32)  # tokens: the noise map's joints, then the step's code
        x[:, :, :N_JOINTS] = _affine(gelu(_affine(z, w0, b0)), w1, b1).reshape(B, T_STEPS, N_JOINTS)
        x[:, :, N_JOINTS:] = _CODE
        x = x.reshape(n, d)
        h, dh = self.heads, d // self.heads
        # every operation below computes what the plain expression computes, term by term and in its
        # order (the same float32 results): sums in place, the softmax's maximum and sum over the 8
        # keys from the key slices (numpy sums 8 contiguous values as ((0+1)+(2+3))+((4+5)+(6+7)))
        for (s1, t1), (wq, bq), (wo, bo), (s2, t2), (wm0, bm0), (wm1, bm1) in self.blocks:
            # tokens as rows (B * 8, 14): every linear map is one matrix product; attention over
            # the 8 tokens of a movement by broadcasting (tiny per-movement products are slow in a loop)
            a = x * s1
            a += t1
            qkv = _affine(a, wq, bq).reshape(B, T_STEPS, 3, h, dh).transpose(2, 0, 3, 1, 4)
            q, k, v = np.ascontiguousarray(qkv[0]), np.ascontiguousarray(qkv[1].transpose(0, 1, 3, 2)), \
                np.ascontiguousarray(qkv[2])  # (B, h, n, dh), k transposed
            att = q @ k
            if self.scaled:
                att = att / np.float32(math.sqrt(dh))
            m = np.maximum(att[..., 0], att[..., 1])
            for i in range(2, T_STEPS):
                np.maximum(m, att[..., i], out=m)
            att -= m[..., None]
            e = np.exp(att, out=att)
            tot = e[..., 0] + e[..., 1]
            tot += e[..., 2] + e[..., 3]
            right = e[..., 4] + e[..., 5]
            right += e[..., 6] + e[..., 7]
            tot += right
            e /= tot[..., None]
            y = (e @ v).transpose(0, 2, 1, 3).reshape(n, d)
            x = x + _affine(y, wo, bo)
            a = x * s2
            a += t2
            x += _affine(gelu(_affine(a, wm0, bm0)), wm1, bm1)
        (wh0, bh0), (wh1, bh1) = self.head
        return _affine(gelu(_affine(x, wh0, bh0)), wh1, bh1).reshape(B, T_STEPS, N_JOINTS)
