"""Coverage (the paper's Table III): how much of the demonstrations the generator can regenerate.

For every demonstration tau_H, GAN inversion finds z* = argmin_z d(G(z), tau_H), where d is the
mean over the 8 waypoints of the TCP distance [m] (the TCP of the task's tool, through the torch
forward kinematics). The search is batched over all demonstrations and several restarts at once
(Adam on z). Coverage at a threshold is the share of demonstrations with d(G(z*), tau_H) below it
(10 mm and 5 mm in the paper).

The inversion runs where ``device`` says ("cpu" by default; "auto", "cuda", "cuda:N"): the
generator (a copy, :meth:`EditMPModel.to`), the targets and the codes move there; the starting
codes are drawn on the CPU, so the search starts from the same codes on every device.

:func:`sample_quality` is the other side: the share of freshly sampled G(z) that pass the task's
raw success check against the demonstration scene that suits them best (smallest editing error).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from safety import InvalidInputError, get_tool, tcp_positions_torch

from .model import EditMPModel
from .tasks import get_task

__all__ = ["invert", "invert_tcp", "coverage", "Inversion", "CoverageResult", "sample_quality", "tcp_of_task"]


def tcp_of_task(task: str, tool: str | None = None) -> np.ndarray:
    """The TCP (4, 4) in tool0 of ``task``'s tool (``tool``: for a task that takes any tool)."""
    return np.array(get_tool(get_task(task, tool).tool).tcp, float)


@dataclass(frozen=True)
class Inversion:
    """z: (N, latent) best latent codes; distance: (N,) mean per-waypoint TCP distance [m]; seconds."""

    z: np.ndarray
    distance: np.ndarray
    seconds: float


@dataclass(frozen=True)
class CoverageResult:
    """Coverage of a demonstration set: shares below each threshold [m], the distances, timing."""

    thresholds: tuple
    shares: tuple
    distance: np.ndarray
    seconds: float

    def share(self, threshold: float) -> float:
        return float(np.mean(self.distance < threshold))

    def summary(self) -> str:
        d = self.distance * 1e3
        parts = [f"coverage at {t * 1e3:g} mm: {s * 100:.2f} %" for t, s in zip(self.thresholds, self.shares)]
        q = np.percentile(d, [50, 90, 99, 100])
        return ("; ".join(parts) + f" (N = {len(d)}); distance mm: median {q[0]:.2f}, p90 {q[1]:.2f}, "
                f"p99 {q[2]:.2f}, max {q[3]:.2f}; inversion {self.seconds:.1f} s")


def invert(model: EditMPModel, joints, restarts: int = 4, steps: int = 300, lr: float = 0.05, seed: int = 0,
           tcp=None, device=None, progress: bool = False) -> Inversion:
    """GAN inversion of demonstrations ``joints`` (N, 8, 6) [rad], batched over all of them.

    Restart 0 starts at z = 0, the others at z ~ N(0, I); Adam with learning rate ``lr`` for
    ``steps`` iterations on the mean per-waypoint TCP distance; the best restart is kept.
    ``device``: where it runs (None: where the model is); ``progress``: a progress bar over the steps.

    Raises:
        InvalidInputError: joints of another shape, restarts < 1 or steps < 0, a device that is not there.
    """
    joints = np.asarray(joints, np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (8, 6):
        raise InvalidInputError("joints", "an array of shape (N, 8, 6)", f"shape {joints.shape}")
    tcp = tcp_of_task(model.task, model.tool) if tcp is None else np.asarray(tcp, float)
    target = tcp_positions_torch(torch.tensor(joints, dtype=torch.float32), tcp)  # (N, 8, 3)
    return invert_tcp(model, target.numpy(), restarts, steps, lr, seed, tcp, device, progress)


def invert_tcp(model: EditMPModel, target, restarts: int = 4, steps: int = 300, lr: float = 0.05, seed: int = 0,
               tcp=None, device=None, progress: bool = False) -> Inversion:
    """GAN inversion towards TCP waypoints ``target`` (N, 8, 3) [m] (see :func:`invert`)."""
    from .device import resolve_device

    target = np.asarray(target, np.float64)
    if target.ndim != 3 or target.shape[1:] != (8, 3) or not np.all(np.isfinite(target)):
        raise InvalidInputError("target", "finite TCP waypoints of shape (N, 8, 3)", f"shape {target.shape}")
    if restarts < 1 or steps < 0:
        raise InvalidInputError("restarts/steps", "restarts >= 1 and steps >= 0", (restarts, steps))
    dev = model.device if device is None else resolve_device(device)
    t0 = time.perf_counter()
    model = model.to(dev)
    tcp = tcp_of_task(model.task, model.tool) if tcp is None else np.asarray(tcp, float)
    N = len(target)
    target = torch.tensor(target, dtype=torch.float32, device="cpu").to(dev).repeat(restarts, 1, 1)
    g = torch.Generator().manual_seed(seed)
    z0 = torch.randn(restarts * N, model.latent, generator=g, device="cpu")
    z0[:N] = 0.0
    z = z0.to(dev).clone().requires_grad_(True)
    opt = torch.optim.Adam([z], lr)

    def dist(zz):
        P = tcp_positions_torch(model.decode(zz), tcp)
        return (P - target).norm(dim=-1).mean(-1)

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, desc=f"invert {N} x {restarts}", unit="step")
    for _ in range(steps):
        loss = dist(z)
        opt.zero_grad(set_to_none=True)
        loss.sum().backward()
        opt.step()
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    with torch.no_grad():
        d = dist(z).reshape(restarts, N)
        best = d.argmin(0)
        rows = torch.arange(N, device=dev)
        zb = z.detach().reshape(restarts, N, model.latent)[best, rows]
        db = d[best, rows]
    return Inversion(zb.cpu().numpy(), db.double().cpu().numpy(), time.perf_counter() - t0)


def coverage(model: EditMPModel, joints, thresholds=(0.010, 0.005), **invert_kw) -> CoverageResult:
    """Share of the demonstrations (N, 8, 6) that inversion regenerates below each threshold [m].

    ``invert_kw`` go to :func:`invert` (restarts, steps, lr, seed, tcp, device, progress)."""
    inv = invert(model, joints, **invert_kw)
    shares = tuple(float(np.mean(inv.distance < t)) for t in thresholds)
    return CoverageResult(tuple(thresholds), shares, inv.distance, inv.seconds)


def sample_quality(model: EditMPModel, scenes, n: int = 200, seed: int = 0, candidates: int = 8) -> float:
    """Share of n samples G(z) that pass the raw success check in their best-suited scene.

    For each sample, the scene the task builds from the movement itself (:meth:`Task.scene_of`:
    the rectangle its corners draw), where it can; otherwise the ``candidates`` scenes (among
    ``scenes``) whose target is nearest to the sample's last TCP waypoint are compared by their
    editing error norm. The sample counts if ``task.success`` holds in that scene. An honest, if
    optimistic, measure of how many generated movements are usable as they come.
    """
    from safety import fk_batch

    task = model.task_object
    scenes = list(scenes)
    targets = np.array([s.target for s in scenes])
    samples = model.sample(n, seed=seed)
    ends = fk_batch(samples[:, -1], tcp_of_task(model.task, model.tool))[:, :3, 3]
    ok = 0
    for tau, end in zip(samples, ends):
        own = task.scene_of(tau)
        if own is not None:
            ok += task.success(tau, own).ok
            continue
        near = np.argsort(np.linalg.norm(targets - end, axis=1))[:candidates]
        errs = [np.linalg.norm(task.edit_error(tau, scenes[i])) for i in near]
        ok += task.success(tau, scenes[int(near[int(np.argmin(errs))])]).ok
    return ok / n
