"""Latent directions: which way in z moves each movement variable (the paper's Sec. III-B).

Sample n latent codes, decode them, compute every movement variable vm of G(z) (through the torch
or numpy FK of the task), then find one direction per variable in two ways:

- ``paper``: pairs of samples that differ (almost) in one variable only; their differences
  z_n - z_m, oriented so that the variable grows, averaged and normalised to unit length.
  A pair counts for variable i when |dv_i| is at least one standard deviation and every other
  variable moves by at most a tenth of that (in standard deviations); the best-ratio pairs among
  ``pairs`` random ones are kept.
- ``lstsq``: an affine fit vm ~ A z + b over all samples; the direction for variable i is column
  i of pinv(A), the smallest change of z that moves vm_i by one unit [m] and holds the others.

Linearity of each variable along its (paper) direction: vm_i(t d_i) for t in [-2, 2] from z = 0,
its R^2 against a straight line and the slope (metres per unit step of z).

For ``avoid``, vm depends on the scene's band (its W): the directions are computed on a reference
scene (the low-variance nominal scene with seed 0), recorded by its JSON.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from safety import InvalidInputError, Scene

from .gan import LATENT

__all__ = ["LatentDirections", "latent_directions"]


@dataclass(frozen=True)
class LatentDirections:
    """Directions in latent space per movement variable.

    names: the task's vm names (n,); paper: (n, 8) unit directions (pair method); lstsq: (n, 8)
    z-change per +1 m of vm_i with the others held (pinv of the affine fit); slope: (n,) [m per
    unit step] of vm_i along the paper direction; r2: (n,) R^2 of vm_i along it; fit_r2: (n,) R^2
    of the affine fit over all samples; vm_ref: (n,) vm of G(0); scene: the reference scene JSON.
    """

    names: tuple
    paper: np.ndarray
    lstsq: np.ndarray
    slope: np.ndarray
    r2: np.ndarray
    fit_r2: np.ndarray
    vm_ref: np.ndarray
    n_samples: int
    seed: int
    scene: str
    seconds: float = 0.0
    pairs_used: tuple = field(default=())

    def init_paper(self, vm_target, max_step: float = 2.0) -> np.ndarray:
        """z moved from 0 along each variable's paper direction by (target - vm_ref) / slope.

        Each step is clipped to +-``max_step`` units: the latent space of a CPU-trained model is
        far from linear (see :meth:`summary`), and an unclipped step for a variable with a small
        slope lands far outside N(0, I), where the generator was never trained.
        """
        vm_target = np.asarray(vm_target, float)
        steps = (vm_target - self.vm_ref) / np.where(np.abs(self.slope) > 1e-9, self.slope, np.inf)
        return (np.clip(steps, -max_step, max_step)[:, None] * self.paper).sum(0)

    def summary(self) -> str:
        rows = [f"{n:>8s}: R^2 {r:.3f} along its direction, {s * 1e3:+.1f} mm per unit step; affine fit R^2 {f:.3f}"
                for n, r, s, f in zip(self.names, self.r2, self.slope, self.fit_r2)]
        return "\n".join(rows)

    def to_payload(self) -> dict:
        return {"names": list(self.names), "paper": torch.tensor(self.paper), "lstsq": torch.tensor(self.lstsq),
                "slope": torch.tensor(self.slope), "r2": torch.tensor(self.r2), "fit_r2": torch.tensor(self.fit_r2),
                "vm_ref": torch.tensor(self.vm_ref), "n_samples": int(self.n_samples), "seed": int(self.seed),
                "scene": self.scene, "seconds": float(self.seconds), "pairs_used": list(self.pairs_used)}

    @classmethod
    def from_payload(cls, d: dict, n_vm: int, latent: int = LATENT) -> LatentDirections:
        """Raises InvalidInputError (field named) on a malformed payload."""
        if not isinstance(d, dict):
            raise InvalidInputError("directions", "a dict", type(d).__name__)
        try:
            arrays = {k: np.asarray(d[k].double().numpy() if isinstance(d[k], torch.Tensor) else d[k], float)
                      for k in ("paper", "lstsq", "slope", "r2", "fit_r2", "vm_ref")}
            names = tuple(d["names"])
        except KeyError as e:
            raise InvalidInputError(f"directions.{e.args[0]}", "a value (required field)", "nothing") from None
        for k in ("paper", "lstsq"):
            if arrays[k].shape != (n_vm, latent) or not np.all(np.isfinite(arrays[k])):
                raise InvalidInputError(f"directions.{k}", f"a finite ({n_vm}, {latent}) array", arrays[k].shape)
        for k in ("slope", "r2", "fit_r2", "vm_ref"):
            if arrays[k].shape != (n_vm,):
                raise InvalidInputError(f"directions.{k}", f"a ({n_vm},) array", arrays[k].shape)
        return cls(names, **arrays, n_samples=int(d.get("n_samples", 0)), seed=int(d.get("seed", 0)),
                   scene=str(d.get("scene", "")), seconds=float(d.get("seconds", 0.0)),
                   pairs_used=tuple(d.get("pairs_used", ())))


def _vm_of(model, task, scene, z: np.ndarray, chunk: int = 2048) -> np.ndarray:
    out = []
    with torch.no_grad():
        for i in range(0, len(z), chunk):
            zc = torch.tensor(z[i:i + chunk], dtype=torch.float32, device="cpu").to(model.device)
            tau = model.decode(zc).double().cpu().numpy()
            out.append(task.vm(tau, scene))
    return np.concatenate(out)


def latent_directions(model, n: int = 10000, seed: int = 0, scene: Scene | None = None,
                      pairs: int = 400_000, keep: float = 0.002) -> LatentDirections:
    """Find the latent direction of every movement variable of ``model``'s task (see the module).

    Args:
        n: latent samples z ~ N(0, I).
        seed: their seed.
        scene: reference scene for vm (default :meth:`Task.reference_scene`, the task's
            low-variance scene of seed 0); a task without a sampler needs one
            (:class:`~editmp.tasks.TaskCapabilityError` otherwise).
        pairs: random pairs drawn for the pair method.
        keep: share of the best pairs kept per variable (at least 20).
    """
    if n < 100:
        raise InvalidInputError("n", "at least 100 samples", n)
    t0 = time.perf_counter()
    task = model.task_object
    scene = task.reference_scene() if scene is None else scene
    rng = np.random.default_rng(seed)
    nz = model.latent
    z = rng.standard_normal((n, nz))
    vm = _vm_of(model, task, scene, z)
    ok = np.all(np.isfinite(vm), axis=1)
    z, vm = z[ok], vm[ok]
    nv = vm.shape[1]
    # least squares: vm ~ [z, 1] @ C
    X = np.concatenate([z, np.ones((len(z), 1))], 1)
    C, *_ = np.linalg.lstsq(X, vm, rcond=None)
    A = C[:nz].T  # (nv, nz)
    res = vm - X @ C
    fit_r2 = 1 - res.var(0) / np.maximum(vm.var(0), 1e-18)
    lstsq_dirs = np.linalg.pinv(A).T  # (nv, 8): row i moves vm_i by +1, others 0 (to first order)
    # pair method
    sd = np.maximum(vm.std(0), 1e-12)
    a = rng.integers(0, len(z), pairs)
    b = rng.integers(0, len(z), pairs)
    dv = (vm[a] - vm[b]) / sd
    dz = z[a] - z[b]
    paper = np.zeros((nv, nz))
    used = []
    for i in range(nv):
        others = np.delete(np.abs(dv), i, axis=1).max(1)
        big = np.abs(dv[:, i]) >= 1.0
        ratio = np.where(big, np.abs(dv[:, i]) / (others + 1e-9), 0.0)
        k = max(20, int(keep * pairs))
        idx = np.argsort(-ratio)[:k]
        idx = idx[ratio[idx] > 0]
        if len(idx) == 0:  # no pair moves this variable alone: fall back to the affine fit's direction
            d = lstsq_dirs[i]
        else:
            d = (np.sign(dv[idx, i])[:, None] * dz[idx]).mean(0)
        paper[i] = d / max(np.linalg.norm(d), 1e-12)
        used.append(len(idx))
    # linearity along each paper direction, from z = 0
    t = np.linspace(-2, 2, 41)
    zz = np.concatenate([ti * paper for ti in t])  # (41 * nv, 8), grouped by t
    vv = _vm_of(model, task, scene, np.concatenate([zz, np.zeros((1, nz))]))
    vm_ref = vv[-1]
    vv = vv[:-1].reshape(len(t), nv, nv)
    slope, r2 = np.zeros(nv), np.zeros(nv)
    for i in range(nv):
        y = vv[:, i, i]
        good = np.isfinite(y)
        p = np.polyfit(t[good], y[good], 1)
        slope[i] = p[0]
        r2[i] = 1 - np.var(y[good] - np.polyval(p, t[good])) / max(np.var(y[good]), 1e-18)
    return LatentDirections(tuple(task.vm_names), paper, lstsq_dirs, slope, r2, fit_r2, vm_ref, len(z), seed,
                            scene.to_json(), time.perf_counter() - t0, tuple(used))
