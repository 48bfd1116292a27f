"""GAMP: generative adversarial movement primitives, a conditional GAN over ProMP weight space.

The EditMP paper compares against "GAMP" without describing it beyond its name; this module is the
closest honest version we could build from that name: a ProMP-style weight representation of each
demonstration, and a conditional GAN that learns the distribution of those weights given the scene.

Representation (what a ProMP uses):

- Each demonstration, 8 joint waypoints (8, 6) [rad] at phases i/7, is interpolated to ``n_dense``
  points on a uniform phase grid s in [0, 1] by a cubic spline through the waypoints at uniform knots
  (:class:`postproc.path.JointPath` with knots i/7, so that the dense path passes through the
  waypoints exactly at their phases; the task's own path between waypoints is joint-linear, whose
  kinks a smooth basis cannot follow).
- Phi (n_dense, n_basis): normalised Gaussian RBFs over phase (each row sums to 1), centres
  uniform in [0, 1], std ``basis_width`` times the centre spacing; the same for every joint.
  15 RBFs of width 1.25 (more than a ProMP's usual 8-12): measured on the 512-demo sets, the
  projected waypoints' TCP stays within 1.6 mm (avoid) and 3.7 mm (chair) of the demonstrations';
  10 RBFs of width 1.0 lose up to 9 / 21 mm, mostly at the end, where the goal tolerance is 10 mm.
- Per joint, ridge regression ``w_j = (Phi^T Phi + ridge I)^-1 Phi^T y_j``; a demonstration's
  weight vector is w = (w_1, ..., w_6), shape (6 * n_basis,). Weights are normalised per component
  (mean and std over the demonstrations, std floored).

Condition: c = (ve, start_xyz, goal_xyz, via-point xyz) of :func:`~editmp.baselines.base.conditioning`
of the scene (IK seeded by the demonstrations' mean), the scene information every baseline gets,
normalised per component over the demonstrations (a component constant over the demonstrations,
such as the fixed start or the low-variance obstacle dimensions, has its std floored and so stays
at 0 for the training scenes). Under the protocol ``"paper"`` there are no via-points for avoid
and chair, so c = (ve, start_xyz, goal_xyz); c is the generator's input, so the protocol is fixed
at ``fit``: a GAMP is fitted once per protocol.

Network and loss (choices of ours, the paper gives none): G(z, c) and D(w, c) are MLPs (``layers``
hidden layers of ``hidden`` units, LeakyReLU 0.2) on the concatenation of their inputs; z ~ N(0, I)
of size ``latent``. Non-saturating GAN loss (softplus of the logits) with an R1 gradient penalty of
weight ``r1`` on D at the demonstrations; Adam (beta1 0.5) with a two-timescale rule, D learning 20
times faster than G (``lr_d`` 1e-3, ``lr_g`` 5e-5); the generator used is an exponential moving
average (``ema``) of G's weights. Training runs a fixed number of ``steps`` (each one D and one G
update on a batch drawn with replacement), float32, deterministic from ``seed`` on one thread
(torch's global RNG is restored afterwards); ``fit(demos, seconds=...)`` optionally stops earlier at
a wall-clock budget (then the result depends on the machine's speed).

Generation for a scene: K = ``candidates`` latent codes (fixed by ``seed``, the same for every
scene) are decoded for the scene's c to weights, dense joint paths Phi @ w, and 8 waypoints at
phases i/7 (:func:`~editmp.baselines.base.resample_waypoints`). The start is imposed by adding the
offset (start - q(0)) with a weight falling linearly from 1 at s = 0 to 0 at s = 1, so waypoint 0
equals the start exactly and the end is untouched. Among the K candidates the one with the least
``|TCP(waypoint 7) - goal| + via_weight * min_s |TCP(s) - via|`` is returned (TCP(s) on the
joint-linear path through the waypoints, 8 samples per segment): the goal and the via-points
are scene information every method gets; obstacles are not used in the selection. The goal is not
imposed (a ProMP would condition on it; a GAN sample is what it is), so a GAMP movement ends where
its generator puts it. Under "paper" (no via-points) the selection is by the goal alone.

Measured (2-core CPU shared with other jobs, one torch thread; raw success ``task.success(...).ok``
on test scenes ``sample_scene(variance, 300000 + i)``, i < 100, fitted on ``out/demos/*.npz``, 512
demonstrations, defaults; model seeds 0 / 1 / 2):

- avoid high (avoid_high.npz): 19 / 44 / 38 %; failures: the cube touching the table (the TCP
  sinks > 5 mm below its plane: 46 / 32 / 38) or leaving its plane (32 / 21 / 18).
- avoid low (avoid_low.npz): 70 / 76 / 42 %; the same two failures.
- chair high (chair_high.npz): 26 / 42 / 25 %; nearly all failures are the end > 10 mm from the
  target (median end error 10-14 mm).
- fit 29-44 s for 10 000 steps on 512 demonstrations; generate 4.5-8 ms (median).

The paper's figures are 10.6 %, 90.6 % and 4.6 %; we did not tune towards them. The GAN's samples
are imprecise in the directions where the demonstrations do not vary at all (the avoid TCP plane,
held to 5 mm): with equal learning rates the TCP height of samples for a training scene spread with
a std of 7-16 mm. Tuning, on avoid high only (the first runs, sadly, on the test scenes 300000+,
the later ones on 400000+): equal learning rates 2e-4 gave 0-3 % (also with 20 000 steps, width
256, batch 256 or R1 10), lr_g 1e-4 / lr_d 4e-4 16-24 %, lr_g 5e-5 / lr_d 5e-4 30-31 %, lr_g 5e-5
/ lr_d 1e-3 34 % (400000+), lr_d 2e-3 21 %, 20 000 steps 30 %; K = 8 / 32 / 128 candidates 20 /
34 / 34-38 %, via_weight 0 18 %. The spread over model seeds (above) is large: report several.

Shapes: demonstrations (N, 8, 6) [rad]; weights (N, 6 * n_basis); conditions (N, n_c) [m];
a movement (8, 6) [rad].
"""

from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from safety import InvalidInputError, Scene, fk_batch

from .base import (
    Baseline,
    BaselineFailed,
    Conditioning,
    T,
    check_fit_demos,
    check_protocol,
    conditioning,
    resample_waypoints,
)

__all__ = ["GAMPBaseline", "GAMPConfig", "condition_vector", "project_weights", "rbf_basis", "reconstruct"]

_STD_FLOOR = 1e-6
_DTYPE = torch.float32


@dataclass(frozen=True)
class GAMPConfig:
    """Settings of :class:`GAMPBaseline` (defaults chosen by measurement, see the module docstring).

    n_basis: RBFs per joint; basis_width: RBF std in units of the centre spacing; n_dense: points of
    the phase grid; ridge: ridge weight of the projection; latent: size of z; hidden, layers: MLP
    width and hidden layers of G and D; steps: training steps (one D and one G update each);
    batch: demonstrations per step; lr_g, lr_d: Adam learning rates; r1: R1 penalty weight; ema:
    decay of the moving average of G's weights that generates;
    candidates: K latent codes per scene; via_weight: weight of the via-point distance in the
    candidate selection; seed: seeds the initialisation, the batches, the noise and the K codes;
    threads: torch threads during fit and generate (None: leave torch's setting).
    """

    n_basis: int = 15
    basis_width: float = 1.25
    n_dense: int = 99
    ridge: float = 1e-6
    latent: int = 8
    hidden: int = 128
    layers: int = 2
    steps: int = 10000
    batch: int = 64
    lr_g: float = 5e-5
    lr_d: float = 1e-3
    r1: float = 1.0
    ema: float = 0.999
    candidates: int = 32
    via_weight: float = 1.0
    seed: int = 0
    threads: int | None = 1

    def __post_init__(self):
        for name in ("n_basis", "n_dense", "latent", "hidden", "layers", "steps", "batch", "candidates"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise InvalidInputError(name, "a positive integer", v)
        if self.n_basis < 2:
            raise InvalidInputError("n_basis", "at least 2", self.n_basis)
        if self.n_dense < T:
            raise InvalidInputError("n_dense", f"at least {T}", self.n_dense)
        for name in ("basis_width", "lr_g", "lr_d"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InvalidInputError(name, "a positive number", v)
        if not (0.0 <= self.ema < 1.0):
            raise InvalidInputError("ema", "a decay in [0, 1)", self.ema)
        for name in ("ridge", "r1", "via_weight"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise InvalidInputError(name, "a number >= 0", v)
        if self.threads is not None and (not isinstance(self.threads, (int, np.integer)) or self.threads < 1):
            raise InvalidInputError("threads", "None or a positive integer", self.threads)

    def to_dict(self) -> dict:
        return asdict(self)


# ---------------------------------------------------------------------------------------- basis


def rbf_basis(n_basis: int, s, width: float = 1.0) -> np.ndarray:
    """Normalised Gaussian RBFs Phi (len(s), n_basis) over phase s in [0, 1]; each row sums to 1.

    Centres ``linspace(0, 1, n_basis)``, std ``width / (n_basis - 1)``.
    """
    s = np.atleast_1d(np.asarray(s, float))
    c = np.linspace(0.0, 1.0, n_basis)
    h = width / (n_basis - 1)
    g = np.exp(-0.5 * ((s[:, None] - c[None, :]) / h) ** 2)
    return g / g.sum(axis=1, keepdims=True)


def dense_paths(joints: np.ndarray, n_dense: int) -> np.ndarray:
    """Dense joint paths (N, n_dense, 6) [rad] through waypoints (N, 8, 6) on a uniform phase grid.

    A cubic spline (:class:`postproc.path.JointPath`) at knots i/7 through each demonstration.
    """
    from postproc.path import JointPath

    joints = np.asarray(joints, float)
    s = np.linspace(0.0, 1.0, n_dense)
    knots = np.linspace(0.0, 1.0, joints.shape[1])
    return np.stack([JointPath(q, knots)(s) for q in joints])


def project_weights(Y: np.ndarray, phi: np.ndarray, ridge: float) -> np.ndarray:
    """Ridge weights W (N, 6, n_basis) of dense paths Y (N, n_dense, 6) on the basis phi (n_dense, n_basis)."""
    A = phi.T @ phi + ridge * np.eye(phi.shape[1])
    # (n_basis, n_dense) @ (N, n_dense, 6) -> (N, n_basis, 6)
    W = np.linalg.solve(A, phi.T @ np.asarray(Y, float))
    return np.transpose(W, (0, 2, 1))


def reconstruct(W: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Dense paths (N, n_dense, 6) of weights W (N, 6, n_basis)."""
    return np.einsum("db,njb->ndj", phi, W)


def condition_vector(cond: Conditioning) -> np.ndarray:
    """c (n_c,) [m]: (ve, start_xyz, goal_xyz, the via-points' xyz) of a scene's conditioning."""
    parts = [np.asarray(cond.ve, float).ravel(), cond.start_xyz, cond.goal_xyz]
    parts += [np.asarray(xyz, float) for _, xyz in cond.via]
    return np.concatenate(parts)


# ---------------------------------------------------------------------------------------- networks


def _mlp(n_in: int, n_out: int, hidden: int, layers: int):
    mods, d = [], n_in
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), nn.LeakyReLU(0.2)]
        d = hidden
    mods.append(nn.Linear(d, n_out))
    return nn.Sequential(*mods)


class _Threads:
    """Sets torch's thread count for a block and restores it."""

    def __init__(self, n):
        self.n, self.old = n, None

    def __enter__(self):
        if self.n is not None:
            self.old = torch.get_num_threads()
            torch.set_num_threads(self.n)

    def __exit__(self, *exc):
        if self.old is not None:
            torch.set_num_threads(self.old)


# ---------------------------------------------------------------------------------------- baseline


class GAMPBaseline(Baseline):
    """Conditional GAN over ProMP weights (see the module docstring).

    Fitted attributes (after :meth:`fit`): ``phi_`` (n_dense, n_basis), ``w_mean_``, ``w_std_``
    (6 * n_basis,), ``c_mean_``, ``c_std_`` (n_c,), ``mean_demo_`` (8, 6), ``generator_``,
    ``discriminator_`` (torch modules; the generator is the EMA copy), ``z_`` (K, latent) the
    candidates' latent codes, ``losses_`` (steps run, 2) D and G loss per step, ``fit_seconds_``.

    ``protocol``: ``"via"`` (default) or ``"paper"``, the conditioning of fit and generate alike
    (:func:`~editmp.baselines.base.conditioning`); a fitted GAMP keeps the protocol it was fitted with.
    """

    name = "GAMP"
    takes_via = True
    fit_takes_via = True

    def __init__(self, config: GAMPConfig | None = None, protocol: str = "via"):
        self.config = GAMPConfig() if config is None else config
        if not isinstance(self.config, GAMPConfig):
            raise InvalidInputError("config", "a GAMPConfig", type(self.config).__name__)
        self.protocol = check_protocol(protocol)
        self.task = None
        self.generator_ = None

    def __repr__(self) -> str:
        state = f"task={self.task!r}" if self.task else "unfitted"
        return (f"GAMPBaseline({state}, protocol={self.protocol!r}, steps={self.config.steps}, "
                f"n_basis={self.config.n_basis})")

    # ------------------------------------------------------------------ data

    def _conditions(self, scenes, mean_demo) -> np.ndarray:
        return np.stack([condition_vector(conditioning(s, mean_demo, self.protocol)) for s in scenes])

    def fit(self, demos, seconds: float | None = None) -> GAMPBaseline:
        """Learn from a :class:`~editmp.demos.Demos` with scenes; returns self.

        ``seconds``: optional wall-clock budget [s]; training stops at ``config.steps`` or when it is
        spent, whichever comes first (a budget makes the result depend on the machine's speed).

        Raises:
            InvalidInputError: demonstrations of a bad shape, without scenes, or ``seconds`` <= 0.
            BaselineFailed: the conditioning (IK of goal or via-point) of a demonstration's scene failed.
        """
        cfg = self.config
        joints = check_fit_demos(demos)
        scenes = getattr(demos, "scenes", None)
        if not scenes or len(scenes) != len(joints):
            raise InvalidInputError("demos", "demonstrations with their scenes (GAMP conditions on each scene)",
                                    "joints without scenes")
        tasks = {s.task for s in scenes}
        if len(tasks) != 1:
            raise InvalidInputError("demos", "demonstrations of one task", sorted(tasks))
        if seconds is not None and not (np.isfinite(seconds) and seconds > 0):
            raise InvalidInputError("seconds", "None or a positive number of seconds", seconds)
        t0 = time.perf_counter()
        mean_demo = joints.mean(axis=0)
        phi = rbf_basis(cfg.n_basis, np.linspace(0.0, 1.0, cfg.n_dense), cfg.basis_width)
        W = project_weights(dense_paths(joints, cfg.n_dense), phi, cfg.ridge).reshape(len(joints), -1)
        C = self._conditions(scenes, mean_demo)
        w_mean, w_std = W.mean(0), np.maximum(W.std(0), _STD_FLOOR)
        c_mean, c_std = C.mean(0), C.std(0)
        c_std = np.where(c_std > _STD_FLOOR, c_std, 1.0)

        with _Threads(cfg.threads), torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)  # the networks' initialisation; torch's global RNG is restored after
            gen = torch.Generator().manual_seed(cfg.seed)
            G = _mlp(cfg.latent + C.shape[1], W.shape[1], cfg.hidden, cfg.layers).to(_DTYPE)
            D = _mlp(W.shape[1] + C.shape[1], 1, cfg.hidden, cfg.layers).to(_DTYPE)
            G_ema = copy.deepcopy(G).requires_grad_(False)
            opt_g = torch.optim.Adam(G.parameters(), lr=cfg.lr_g, betas=(0.5, 0.999))
            opt_d = torch.optim.Adam(D.parameters(), lr=cfg.lr_d, betas=(0.5, 0.999))
            w_all = torch.from_numpy((W - w_mean) / w_std).to(_DTYPE)
            c_all = torch.from_numpy((C - c_mean) / c_std).to(_DTYPE)
            n = len(W)
            losses = []
            softplus = torch.nn.functional.softplus
            for _ in range(cfg.steps):
                idx = torch.randint(n, (cfg.batch,), generator=gen)
                w_real, c = w_all[idx], c_all[idx]
                z = torch.randn(cfg.batch, cfg.latent, generator=gen, dtype=_DTYPE)
                # discriminator
                with torch.no_grad():
                    w_fake = G(torch.cat([z, c], 1))
                w_real = w_real.clone().requires_grad_(cfg.r1 > 0)
                d_real = D(torch.cat([w_real, c], 1))
                loss_d = softplus(-d_real).mean() + softplus(D(torch.cat([w_fake, c], 1))).mean()
                if cfg.r1 > 0:
                    (grad,) = torch.autograd.grad(d_real.sum(), w_real, create_graph=True)
                    loss_d = loss_d + 0.5 * cfg.r1 * grad.pow(2).sum(1).mean()
                opt_d.zero_grad()
                loss_d.backward()
                opt_d.step()
                # generator
                z = torch.randn(cfg.batch, cfg.latent, generator=gen, dtype=_DTYPE)
                loss_g = softplus(-D(torch.cat([G(torch.cat([z, c], 1)), c], 1))).mean()
                opt_g.zero_grad()
                loss_g.backward()
                opt_g.step()
                with torch.no_grad():
                    for pe, p in zip(G_ema.parameters(), G.parameters()):
                        pe.lerp_(p, 1.0 - cfg.ema)
                losses.append((loss_d.item(), loss_g.item()))
                if seconds is not None and time.perf_counter() - t0 > seconds:
                    break
            G_ema.eval()
            D.eval()
            z_gen = torch.Generator().manual_seed(cfg.seed + 1)
            z_codes = torch.randn(cfg.candidates, cfg.latent, generator=z_gen, dtype=_DTYPE)

        self.phi_, self.w_mean_, self.w_std_ = phi, w_mean, w_std
        self.c_mean_, self.c_std_, self.mean_demo_ = c_mean, c_std, mean_demo
        self.generator_, self.discriminator_, self.z_ = G_ema, D, z_codes
        self.losses_ = np.array(losses)
        self.task = scenes[0].task
        self.fit_seconds_ = time.perf_counter() - t0
        return self

    # ------------------------------------------------------------------ sampling

    def _require_fitted(self):
        if self.generator_ is None:
            raise BaselineFailed(f"{self.name} is not fitted: call fit(demos) first")

    def sample_weights(self, c, z=None) -> np.ndarray:
        """Weights (K, 6, n_basis) of G(z, c) for a condition c (n_c,) [m] (unnormalised) and codes z (K, latent).

        Default z: the K = ``candidates`` codes fixed at fit.
        """
        self._require_fitted()
        c = np.asarray(c, float)
        if c.shape != self.c_mean_.shape or not np.all(np.isfinite(c)):
            raise InvalidInputError("c", f"a finite condition of shape {self.c_mean_.shape}", f"shape {c.shape}")
        zt = self.z_ if z is None else torch.as_tensor(np.asarray(z, float), dtype=_DTYPE)
        if zt.ndim != 2 or zt.shape[1] != self.config.latent:
            raise InvalidInputError("z", f"latent codes of shape (K, {self.config.latent})", f"shape {tuple(zt.shape)}")
        ct = torch.from_numpy((c - self.c_mean_) / self.c_std_).to(_DTYPE).expand(len(zt), -1)
        with _Threads(self.config.threads), torch.no_grad():
            w = self.generator_(torch.cat([zt, ct], 1)).double().numpy()
        return (w * self.w_std_ + self.w_mean_).reshape(len(zt), 6, self.config.n_basis)

    def waypoints_of(self, W: np.ndarray, start=None) -> np.ndarray:
        """8 waypoints (K, 8, 6) [rad] of weights W (K, 6, n_basis); with ``start`` (6,) imposed at s = 0."""
        Y = reconstruct(W, self.phi_)
        if start is not None:
            s = np.linspace(0.0, 1.0, Y.shape[1])
            Y = Y + (np.asarray(start, float) - Y[:, :1, :]) * (1.0 - s)[None, :, None]
        taus = np.stack([resample_waypoints(y, T) for y in Y])
        if start is not None:
            taus[:, 0] = start  # equal already up to rounding
        return taus

    def candidates(self, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
        """All K candidates (K, 8, 6) [rad] for a scene and their selection scores (K,) [m], best first."""
        self._check_scene(scene)
        self._require_fitted()
        cond = conditioning(scene, self.mean_demo_, self.protocol)
        taus = self.waypoints_of(self.sample_weights(condition_vector(cond)), cond.start_q)
        scores = self._scores(taus, cond)
        order = np.argsort(scores, kind="stable")
        return taus[order], scores[order]

    def _scores(self, taus: np.ndarray, cond: Conditioning) -> np.ndarray:
        a = np.linspace(0.0, 1.0, 9)[:-1]
        dense = (taus[:, :-1, None, :] * (1 - a)[None, None, :, None]
                 + taus[:, 1:, None, :] * a[None, None, :, None]).reshape(len(taus), -1, 6)
        dense = np.concatenate([dense, taus[:, -1:]], axis=1)
        xyz = fk_batch(dense, cond.tcp)[..., :3, 3]  # (K, n, 3)
        score = np.linalg.norm(xyz[:, -1] - cond.goal_xyz, axis=1)
        for _, v in cond.via:
            score = score + self.config.via_weight * np.linalg.norm(xyz - v, axis=2).min(axis=1)
        return score

    def generate(self, scene: Scene) -> np.ndarray:
        """8 joint waypoints (8, 6) [rad] for ``scene``: the best of K generated candidates.

        Raises:
            InvalidInputError: not a Scene, or a scene of another task than the fitted one.
            BaselineFailed: not fitted, the scene's conditioning failed (IK), or no finite candidate.
        """
        taus, scores = self.candidates(scene)
        if not np.isfinite(scores[0]) or not np.all(np.isfinite(taus[0])):
            raise BaselineFailed("GAMP produced no finite candidate")
        return taus[0].copy()
