"""The generator's forward pass in numpy: decoding without torch.

:class:`NumpyGenerator` computes what :class:`editmp.gan.Generator` computes in eval mode
(BatchNorm from its running statistics), in float32, from the same weights (a ``state_dict`` as
numpy arrays). Planning and fast editing decode with it, so that a process that plans never
imports torch (its import alone costs about a second, most of a cold start). The two agree to
float32 rounding and the GELU approximation below: within 1e-4 rad on every shipped model, what
``tests/test_cache.py`` (``test_numpy_generator_decodes_what_torch_does``) asserts on its 257 codes;
within 1e-5 on seeded random networks of every shape (``tests/test_infer.py``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["NumpyGenerator", "gelu", "erf32"]

T_STEPS, N_JOINTS = 8, 6
BN_EPS = 1e-5  # torch.nn.BatchNorm1d's default, which the generator's token norms use


# erf as a rational function in float32 (the approximation Eigen uses for float erf): |error| <=
# 4.3e-7 over the reals (tests/test_cache.py, test_erf32_against_the_reference: < 5e-7 on a grid
# against scipy.special.erf in float64). The decode's GELU does not use it (see _G below).
_ERF_P = tuple(np.float32(a) for a in (-2.72614225801306e-10, 2.77068142495902e-08, -2.10102402082508e-06,
                                       -5.69250639462346e-05, -7.34990630326855e-04, -2.95459980854025e-03,
                                       -1.60960333262415e-02))
_ERF_Q = tuple(np.float32(b) for b in (-1.45660718464996e-05, -2.13374055278905e-04, -1.68282697438203e-03,
                                       -7.37332916720468e-03, -1.42647390514189e-02))
_FOUR = np.float32(4.0)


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


# GELU(x) = x Phi(x) = max(x, 0) - g(|x|), with g(u) = u Phi(-u), and g(u) ~= u / Q(u)^8, Q a
# polynomial of degree 7 (fitted to g on [0, 7.5] in float64 by reweighted least squares towards the
# smallest largest error; the 1/2 of Phi = erfc / 2 taken into Q). In float32 |GELU error| <= 1e-6
# over the reals (absolute), what tests/test_infer.py asserts against scipy in float64. It costs 22
# numpy passes over the array where x (1 + erf32(x / sqrt 2)) / 2 cost 28. The power is kept low on
# purpose: Q^k multiplies Q's float32 rounding by k, and fast editing's forward-difference Jacobians
# (steps of 1e-3 in z) see that rounding as noise; a degree-5 Q^32 (20 passes) made them noisier than
# the erf form's, and avoid's hard scenes took more Levenberg-Marquardt steps. With Q^8 the noise is
# within 20 % of a correctly rounded GELU's, what tests/test_infer.py asserts. Q >= 1.09 on [0, 100] (no
# root); Q^8 overflows to inf beyond u = 23.1 (where the true g is 1e-116), so g is exactly 0 there;
# the argument clipped at 30 makes GELU(-inf) = 0 and GELU(inf) = inf; NaN stays NaN.
_G = tuple(np.float32(c) for c in (1.0905036926269531, 0.10881897062063217, 0.048551227897405624,
                                   0.010025989264249802, 0.0002806286793202162, 0.0006545798969455063,
                                   -9.590460103936493e-05, 2.1762520191259682e-05))  # Q's, constant term first
_G_CLIP = 30.0
_FILLED: dict = {}  # value -> a flat read-only float32 array of it, grown to the largest size asked for
_FILLED_MAX = 1 << 19  # values per kept array (2 MiB; GELU inputs of up to 512 codes): above, a scalar


def _filled(value: float, size: int):
    """``value`` as numpy's maximum and minimum take it fastest for ``size`` values: a read-only flat
    float32 array (a view of one kept array; numpy's binary loops run faster on two contiguous arrays
    than on an array and a scalar), or for more than ``_FILLED_MAX`` values the float32 scalar (the
    same results)."""
    if size > _FILLED_MAX:
        return np.float32(value)
    a = _FILLED.get(value)
    if a is None or a.size < size:
        a = np.full(min(max(size, 2 * (0 if a is None else a.size)), _FILLED_MAX), value, np.float32)
        a.flags.writeable = False
        _FILLED[value] = a
    return a[:size]


def _gelu_(x: np.ndarray) -> np.ndarray:
    """GELU of a C-contiguous float32 array in place (x is overwritten and returned). The squarings
    overflow to inf where |x| > 23.1, on purpose: call it under ``np.errstate(over="ignore")``."""
    f = x.reshape(-1)  # a view (x is contiguous): flat, like the filled arrays
    u = np.abs(f)
    np.minimum(u, _filled(_G_CLIP, f.size), out=u)
    p = u * _G[-1]
    for c in _G[-2:0:-1]:
        p += c
        p *= u
    p += _G[0]
    for _ in range(3):  # Q^8
        np.multiply(p, p, out=p)
    np.divide(u, p, out=p)  # g(|x|)
    np.maximum(f, _filled(0.0, f.size), out=f)
    f -= p
    return x


def gelu(x: np.ndarray) -> np.ndarray:
    """torch.nn.GELU() (the exact, erf form) of a float32 array, to 1e-6 (absolute, over the reals);
    a new array. GELU(-inf) = 0, GELU(inf) = inf, NaN stays NaN."""
    y = np.array(x, np.float32, order="C")  # contiguous: _gelu_ works on its flat view
    with np.errstate(over="ignore"):
        return _gelu_(y)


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
        f = {k: np.asarray(v, np.float64) for k, v in weights.items() if not k.endswith("num_batches_tracked")}
        self.latent, self.heads, self.scaled = int(latent), int(heads), bool(scaled)
        d = N_JOINTS + T_STEPS

        def c32(a):
            return np.ascontiguousarray(a, np.float32)

        def lin(name):  # y = x @ W.T + b
            return f[name + ".weight"].T, f[name + ".bias"]

        def norm(name):  # the eval BatchNorm as one affine map x * s + t (editmp.gan._TokenNorm)
            scale = f[name + ".weight"] / np.sqrt(f[name + ".running_var"] + BN_EPS)
            return scale, f[name + ".bias"] - f[name + ".running_mean"] * scale

        def folded(nm, ln, extra=None):
            # (x * s + t) @ W + b for tokens x with a last column of ones: one matrix (d + 1, out),
            # the norm in its rows and the bias (plus extra @ (s W), a bias not yet added to x) in the last
            (s, t), (w, b) = nm, ln
            sw = s[:, None] * w
            bias = t @ w + b + (0.0 if extra is None else extra @ sw)
            return c32(np.vstack([sw, bias[None]]))

        (w0, b0), (w1, b1) = lin("noise.0"), lin("noise.2")
        if w0.shape[0] != self.latent:
            raise ValueError(f"noise.0 takes {w0.shape[0]} inputs, the latent is {self.latent}")
        self.noise = (c32(w0), c32(b0), c32(w1), c32(b1))
        dh = d // self.heads
        self.blocks = []
        for i in range(int(depth)):
            wq, bq = lin(f"blocks.{i}.att.qkv")
            if self.scaled:  # the scores' 1 / sqrt(dh) taken into the queries' columns
                wq, bq = wq.copy(), bq.copy()
                wq[:, :d] /= math.sqrt(dh)
                bq[:d] /= math.sqrt(dh)
            wo, bo = lin(f"blocks.{i}.att.out")
            wm0, bm0 = lin(f"blocks.{i}.mlp.0")
            wm1, bm1 = lin(f"blocks.{i}.mlp.2")
            # the attention's output bias bo is added to x after the MLP, together with bm1: the
            # MLP's first map sees it through its bias row (extra)
            self.blocks.append((folded(norm(f"blocks.{i}.n1.bn"), (wq, bq)), c32(wo),
                                folded(norm(f"blocks.{i}.n2.bn"), (wm0, bm0), extra=bo), c32(wm1), c32(bo + bm1)))
        (wh0, bh0), (wh1, bh1) = lin("head.0"), lin("head.2")
        self.head = (c32(np.vstack([wh0, bh0[None]])), c32(wh1), c32(bh1))
        code = np.zeros((T_STEPS, T_STEPS + 1), np.float32)  # the step's one-hot code, then the ones column
        code[:, :T_STEPS] = np.eye(T_STEPS)
        code[:, T_STEPS] = 1.0
        self._code = code

    def __call__(self, z: np.ndarray) -> np.ndarray:
        z = self._codes(z)
        with np.errstate(over="ignore"):  # _gelu_'s squarings, by design
            return self._forward(z)[0]

    def jvp(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """G(z) (B, 8, 6) and its derivatives along every latent axis (B, latent, 8, 6), float32:
        ``out[1][b, l] = dG(z_b) / dz_l``, forward mode through the same maps (one pass; the GELU's
        derivative ``Phi(u) + u phi(u)`` with :func:`erf32`'s Phi, the softmax's ``A (dS - sum_keys A
        dS)``). ``out[0]`` is what :meth:`__call__` gives for z, bit for bit."""
        z = self._codes(z)
        with np.errstate(over="ignore"):
            return self._forward(z, tangents=True)

    def _codes(self, z) -> np.ndarray:
        z = np.asarray(z, np.float32)
        if z.ndim != 2 or z.shape[1] != self.latent:
            from safety import InvalidInputError

            raise InvalidInputError("z", f"an array of shape (B, {self.latent})", f"shape {z.shape}")
        return z

    def _forward(self, z: np.ndarray, tangents: bool = False):
        """(G(z), None), or with ``tangents`` (G(z), dG/dz): see :meth:`jvp`. The tangents are
        computed beside the values and never feed them: the values are the same either way."""
        B = z.shape[0]
        n = B * T_STEPS
        d = N_JOINTS + T_STEPS
        h, dh = self.heads, d // self.heads
        L = self.latent
        w0, b0, w1, b1 = self.noise
        a = z @ w0
        a += b0
        if tangents:  # a's tangent along z_l is row l of w0, through the GELU: (B, L, width)
            ta = (_gelu_slope(a)[:, None, :] * w0[None]).reshape(B * L, -1) @ w1
        a = _gelu_(a) @ w1
        a += b1
        # tokens as rows (B * 8, d + 1): the noise map's joints, the step's code, and a column of
        # ones that gives every map from the tokens its bias (and the norm before it) in one product
        xa = np.empty((B, T_STEPS, d + 1), np.float32)
        xa[:, :, :N_JOINTS] = a.reshape(B, T_STEPS, N_JOINTS)
        xa[:, :, N_JOINTS:] = self._code
        xa = xa.reshape(n, d + 1)
        x = xa[:, :d]  # the tokens (a view)
        if tangents:  # the tokens' tangents (B * L * 8, d + 1): the code's and the ones' columns are 0
            txa = np.zeros((B * L, T_STEPS, d + 1), np.float32)
            txa[:, :, :N_JOINTS] = ta.reshape(B * L, T_STEPS, N_JOINTS)
            txa = txa.reshape(B * L * T_STEPS, d + 1)
            tx = txa[:, :d]
        att = np.empty((T_STEPS, B, h, T_STEPS), np.float32)  # scores, keys first: (key, movement, head, query)
        heads = np.empty((B, T_STEPS, h, dh), np.float32)  # the heads' outputs, as token rows
        for wq, wo, wm0, wm1, bias in self.blocks:
            # attention over the 8 tokens of a movement, batched over movements and heads (q, k and v
            # are views of the (n, 3 d) product); the scores kept with the key axis first, so that the
            # softmax's maximum and sum over the keys are reductions over the first axis (contiguous
            # slices; over a last axis of 8 numpy's reductions are slow)
            t = (xa @ wq).reshape(B, T_STEPS, 3, h, dh).transpose(2, 0, 3, 1, 4)  # (q/k/v, B, h, 8, dh)
            np.matmul(t[1], t[0].transpose(0, 1, 3, 2), out=att.transpose(1, 2, 0, 3))
            att -= att.max(0)
            np.exp(att, out=att)
            att /= att.sum(0)
            if tangents:
                th = self._attention_tangent(txa @ wq, t, att, B, L)
            np.matmul(att.transpose(1, 2, 3, 0), t[2], out=heads.transpose(0, 2, 1, 3))
            x += heads.reshape(n, d) @ wo
            u = xa @ wm0
            if tangents:  # the same two steps for the tangents: the heads', then the MLP's
                tx += th @ wo
                tu = (txa @ wm0).reshape(B, L, T_STEPS, -1)
                tu *= _gelu_slope(u).reshape(B, 1, T_STEPS, -1)
                tx += tu.reshape(B * L * T_STEPS, -1) @ wm1
            y = _gelu_(u) @ wm1
            y += bias  # the attention's output bias and the MLP's
            x += y
        wh0, wh1, bh1 = self.head
        u = xa @ wh0
        dy = None
        if tangents:
            tu = (txa @ wh0).reshape(B, L, T_STEPS, -1)
            tu *= _gelu_slope(u).reshape(B, 1, T_STEPS, -1)
            dy = (tu.reshape(B * L * T_STEPS, -1) @ wh1).reshape(B, L, T_STEPS, N_JOINTS)
        y = _gelu_(u) @ wh1
        y += bh1
        return y.reshape(B, T_STEPS, N_JOINTS), dy

    def _attention_tangent(self, tqkv: np.ndarray, t: np.ndarray, att: np.ndarray, B: int, L: int) -> np.ndarray:
        """The heads' outputs' tangents (B * L * 8, d) as token rows, from the tangents of q, k, v
        (tqkv: (B * L * 8, 3 d)), the values' q, k, v (t: (3, B, h, 8, dh)) and softmax (att: keys first).

        Every product is one per movement and head with the L tangents stacked in its rows or columns
        (numpy's stacked products of 8 x 8 matrices cost a call each); the softmax's sum over the keys
        is a product with ones (a reduction over an inner axis of 8 is slow)."""
        h = self.heads
        d = N_JOINTS + T_STEPS
        dh = d // h
        tt = tqkv.reshape(B, L, T_STEPS, 3, h, dh).transpose(3, 0, 4, 1, 2, 5)  # (q/k/v, B, h, L, 8, dh)
        q, k, v = t[0], t[1], t[2]  # (B, h, 8, dh)
        A = att.transpose(1, 2, 0, 3)  # (B, h, key, query)
        dS = (tt[1].reshape(B, h, L * T_STEPS, dh) @ q.transpose(0, 1, 3, 2)).reshape(B, h, L, T_STEPS, T_STEPS)
        kq = k @ tt[0].transpose(0, 1, 4, 2, 3).reshape(B, h, dh, L * T_STEPS)  # (B, h, key, L * query)
        dS += kq.reshape(B, h, T_STEPS, L, T_STEPS).transpose(0, 1, 3, 2, 4)  # (B, h, L, key, query)
        A5 = A[:, :, None]
        dS -= _ONES8 @ (A5 * dS)
        dS *= A5  # the softmax's tangent
        th = (dS.transpose(0, 1, 2, 4, 3).reshape(B, h, L * T_STEPS, T_STEPS) @ v).reshape(B, h, L, T_STEPS, dh)
        av = A.transpose(0, 1, 3, 2) @ tt[2].transpose(0, 1, 3, 2, 4).reshape(B, h, T_STEPS, L * dh)
        th += av.reshape(B, h, T_STEPS, L, dh).transpose(0, 1, 3, 2, 4)  # (B, h, L, query, dh)
        return th.transpose(0, 2, 3, 1, 4).reshape(B * L * T_STEPS, d)


_ONES8 = np.ones((1, T_STEPS), np.float32)
_SQRT_HALF = np.float32(math.sqrt(0.5))
_INV_SQRT_2PI = np.float32(1.0 / math.sqrt(2.0 * math.pi))


def _gelu_slope(u: np.ndarray) -> np.ndarray:
    """GELU'(u) = Phi(u) + u phi(u) of a float32 array (a new array; u is not changed)."""
    phi = np.exp(np.float32(-0.5) * u * u) * _INV_SQRT_2PI
    phi *= u
    Phi = erf32(u * _SQRT_HALF)
    Phi += np.float32(1.0)
    Phi *= np.float32(0.5)
    Phi += phi
    return Phi
