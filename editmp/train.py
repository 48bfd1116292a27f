"""Training the EditMP GAN: adversarial + Teacher + KL losses, checkpoints, resume, DDP.

    from editmp.train import train
    result = train(demos.joints, "avoid", out="avoid.pt", minutes=10, seed=0)

Each step: (1) the discriminator on a demonstration batch against a generated one (BCE);
(2) the Teacher Net on ``alpha * tau_H + (1 - alpha) * (tau_G - mean tau_G)`` towards tau_H (MSE);
(3) the generator on ``w_adv * BCE(D(G(z)), 1) + w_teacher * ||T(G(z)) - G(z)||^2 +
w_kl * KL(D(tau_H) || D(G(z)))``. The saved generator is an exponential moving average of the
trained one (``ema``; 0 saves the raw weights).

Checkpoints (the model file format of :mod:`editmp.model` plus the discriminator, the Teacher,
the optimisers, the EMA, the random generators' states and the step) are written atomically
every ``checkpoint_every`` steps and at the end; ``resume=True`` continues from the last one and
gives the same weights as an unbroken run of the same length.

``device`` ("cpu", the default; "auto", "cuda", "cuda:N"; :mod:`editmp.device`) is where the
networks, the demonstrations and the latent codes live. The random numbers are drawn on the CPU
from CPU generators and moved, and the networks are built on the CPU and moved, so the random
streams and the checkpoints' generator states are the same on every device, and on the CPU the
run is the one it was before devices existed, bit for bit. Checkpoints and model files hold CPU
tensors only (a run may resume on another device); the returned model is on the CPU.

Under ``torchrun --nproc_per_node N`` (environment ``WORLD_SIZE`` > 1) the three networks are
wrapped in DistributedDataParallel: on CUDA one GPU per process (``cuda:LOCAL_RANK``) and the NCCL
backend, on the CPU gloo (:func:`editmp.device.ddp_backend`). Each process draws its own batches,
gradients are averaged and so are the BatchNorm statistics after each step, so every process
holds the same weights; only rank 0 writes files. The
time budget is decided on rank 0 and shared, so all processes stop at the same step.
"""

from __future__ import annotations

import copy
import csv
import math
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from safety import InvalidInputError, get_tool, tcp_positions_torch

from .device import ddp_backend, ddp_device, resolve_device
from .gan import Discriminator, GANConfig, Generator, Normalizer, Teacher, kl_loss
from .model import EditMPModel, ModelFileError, cpu_tensors, model_payload, read_file, save_file

__all__ = ["train", "TrainResult", "LOG_FIELDS", "default_config", "TASK_LOSSES"]

#: the task-space losses of ``editmp train``: the shipped rectangle model's
#: (``benchmarks/train_shipped.py``, ``SHIPPED_LOSSES``). ``w_tcp`` (the codes' reconstruction at the
#: TCP) for every task: coverage is measured at the TCP, and on the shelf example's 512 planner-made
#: demonstrations it took 15 minutes' coverage from 93.4 / 66.0 % to 100 / 98.6 % (10 / 5 mm;
#: benchmarks/results/own_task.json); ``w_task`` for a task with invariants
#: (:meth:`Task.invariant_residual_torch`).
TASK_LOSSES = {"w_tcp": 3.0, "w_task": 1.0}

LOG_FIELDS = ("step", "seconds", "d_loss", "t_loss", "g_adv", "g_teacher", "g_kl", "g_rec", "g_tcp", "g_task")


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`train`: the step in progress was finished and a checkpoint written.

    ``step``: the steps done; ``checkpoint``: the checkpoint file (None when the run has none), from
    which ``resume=True`` continues exactly where the run stopped. The model file is not written, so
    that an interrupted run never replaces a finished model. A second Ctrl-C stops at once.
    """

    def __init__(self, step: int, checkpoint):
        self.step, self.checkpoint = int(step), checkpoint
        where = f"checkpoint {checkpoint} (continue with resume / --resume)" if checkpoint else "no checkpoint"
        super().__init__(f"training interrupted after {step} steps; {where}")


@dataclass
class TrainResult:
    """What a training run did: the model, its steps, wall time [s], and the last losses."""

    model: EditMPModel
    steps: int
    seconds: float
    losses: dict = field(default_factory=dict)
    steps_per_second: float = float("nan")
    resumed_from: int = 0
    device: str = "cpu"


def default_config(joints, task: str, tool: str | None = None, **over):
    """The configuration ``editmp train`` uses for demonstrations ``joints`` (N, 8, 6) of ``task``:
    the defaults of the shipped models (:class:`~editmp.gan.GANConfig`), the latent dimension from
    the demonstrations (:func:`editmp.latent.choose_latent`, by the TCP of the task's tool), the
    task-space reconstruction ``w_tcp`` of :data:`TASK_LOSSES` and, for a task with invariants, its
    ``w_task``. ``over``: fields to set instead
    (``latent=16`` skips the choice).

    Returns:
        (GANConfig, LatentChoice or None when the latent was given).
    """
    from .latent import choose_latent
    from .tasks import get_task

    t = get_task(task, tool)
    fields = dict(TASK_LOSSES) if t.provides("invariant_residual_torch") else {"w_tcp": TASK_LOSSES["w_tcp"]}
    choice = None
    if over.get("latent") is None:
        choice = choose_latent(joints, np.array(get_tool(t.tool).tcp, float))
        fields["latent"] = choice.latent
    fields.update({k: v for k, v in over.items() if v is not None})
    return GANConfig(**fields), choice


def _dist(device: torch.device):
    """(dist or None, rank, world size, this process's device); starts the process group under torchrun."""
    ws = int(os.environ.get("WORLD_SIZE", "1"))
    if ws <= 1:
        return None, 0, 1, device
    import torch.distributed as dist

    cuda_count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    device = ddp_device(device, int(os.environ.get("LOCAL_RANK", "0")), ws, cuda_count)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    backend = ddp_backend(device.type, cuda_count > 0, ws)
    if not dist.is_initialized():
        dist.init_process_group(backend)
    return dist, dist.get_rank(), dist.get_world_size(), device


def _draw(gen: torch.Generator, *shape, device: torch.device) -> torch.Tensor:
    """Standard normal numbers drawn on the CPU from ``gen``, then moved to ``device``."""
    return torch.randn(*shape, generator=gen, device="cpu").to(device)


def _noisy(x: torch.Tensor, std: float, gen: torch.Generator) -> torch.Tensor:
    return x + std * _draw(gen, x.shape, device=x.device) if std > 0 else x


def _same_config(saved: dict, cfg: GANConfig) -> bool:
    """Whether a checkpoint's config is ``cfg`` (fields a file predates take their defaults)."""
    try:
        return GANConfig.from_dict(saved) == cfg
    except InvalidInputError:
        return False


class _FirstInterrupt:
    """Ctrl-C (SIGINT) sets ``hit`` once; the handler that was there before is back for the second."""

    def __init__(self):
        self.hit, self._installed = False, threading.current_thread() is threading.main_thread()
        if self._installed:  # signal handlers can only be set from the main thread
            old = signal.getsignal(signal.SIGINT)
            self._old = signal.default_int_handler if old is None else old  # None: set outside Python
            signal.signal(signal.SIGINT, self._handle)

    def _handle(self, signum, frame):
        self.hit = True
        signal.signal(signal.SIGINT, self._old)

    def restore(self):
        if self._installed:
            signal.signal(signal.SIGINT, self._old)
            self._installed = False


def _ema_update(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    with torch.no_grad():
        for pe, pm in zip(ema.parameters(), model.parameters()):
            pe.mul_(decay).add_(pm.detach(), alpha=1 - decay)
        for be, bm in zip(ema.buffers(), model.buffers()):
            be.copy_(bm)


def train(joints, task: str, out=None, config: GANConfig | None = None, steps: int | None = None,
          minutes: float | None = None, seed: int = 0, threads: int | None = None, checkpoint=None,
          checkpoint_every: int = 500, resume: bool = False, log=None, progress: bool = False,
          ema: float = 0.99, info: dict | None = None, device="cpu", tool: str | None = None) -> TrainResult:
    """Train a generator on demonstrations ``joints`` (N, 8, 6) [rad] of ``task``.

    Args:
        task: a task name (the library's or a registered one, :func:`editmp.register_task`).
        config: :class:`~editmp.gan.GANConfig` (default ``GANConfig()``; :func:`default_config`
            gives the one fitted to the demonstrations that ``editmp train`` uses).
        tool: for a task that takes any tool (``reach``), the demonstrations' tool (default: the
            task's default tool); recorded in the model. Other tasks: their own tool or None.
        out: model file written at the end (atomically); None: not written.
        steps: stop after this many steps in all (counting resumed ones); minutes: wall-time budget
            of this call. At least one of the two is required.
        checkpoint: checkpoint file (default ``<out>.ckpt``); checkpoint_every: steps between writes.
        resume: continue from ``checkpoint`` (error if it is missing or belongs to another run).
        log: CSV file of the losses (one row per 10 steps), appended on resume.
        threads: torch intra-op threads (default: torch's).
        ema: decay of the generator's moving average that is saved (0: the raw generator).
        device: "cpu" (default), "auto", "cuda" or "cuda:N" (under torchrun "cuda" or "auto": each
            process takes cuda:LOCAL_RANK). The returned model is on the CPU.

    Raises:
        InvalidInputError: bad arguments or demonstrations, a device that is not there;
        ModelFileError: a bad checkpoint.
    """
    from .tasks import get_task

    task_obj = get_task(task, tool)  # InvalidInputError for an unknown task or tool
    if tool is not None and tool != task_obj.tool:
        raise InvalidInputError("tool", f"{task_obj.tool!r} (the {task} task's tool)", tool)
    joints = np.asarray(joints, np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (8, 6) or len(joints) < 2:
        raise InvalidInputError("joints", "demonstrations of shape (N, 8, 6), N >= 2", f"shape {joints.shape}")
    if not np.all(np.isfinite(joints)):
        raise InvalidInputError("joints", "finite joint angles", "NaN or inf")
    if steps is None and minutes is None:
        raise InvalidInputError("steps/minutes", "a step count or a time budget", "neither")
    if steps is not None and (not isinstance(steps, int) or steps < 1):
        raise InvalidInputError("steps", "a positive integer", steps)
    if minutes is not None and not (math.isfinite(minutes) and minutes > 0):
        raise InvalidInputError("minutes", "a positive number", minutes)
    if not 0.0 <= ema < 1.0:
        raise InvalidInputError("ema", "a decay in [0, 1)", ema)
    cfg = config or GANConfig()
    dev = resolve_device(device)
    if threads:
        torch.set_num_threads(int(threads))
    dist, rank, world, dev = _dist(dev)
    checkpoint = Path(checkpoint) if checkpoint else (Path(str(out) + ".ckpt") if out else None)
    if resume and (checkpoint is None or not checkpoint.is_file()):
        raise ModelFileError("checkpoint", "an existing checkpoint to resume from", str(checkpoint))

    torch.manual_seed(seed)
    norm = Normalizer.fit(joints)
    X = torch.tensor(norm.encode(joints), dtype=torch.float32, device="cpu").to(dev)
    with torch.device("cpu"):  # built on the CPU from the seeded CPU generator: the same weights on every device
        G, D, T = Generator(cfg), Discriminator(cfg), Teacher(cfg)
    G, D, T = G.to(dev), D.to(dev), T.to(dev)
    G_ema = copy.deepcopy(G)
    tcp = np.array(get_tool(task_obj.tool).tcp, float)
    if cfg.w_tcp > 0:
        if cfg.w_rec <= 0:
            raise InvalidInputError("config.w_tcp", "0 unless w_rec > 0 (it reconstructs the latent codes)", cfg.w_tcp)
        P_demo = tcp_positions_torch(torch.tensor(joints, dtype=torch.float32, device=dev), tcp)  # (N, 8, 3) [m]
    if cfg.w_task > 0 and task_obj.invariant_residual_torch(torch.tensor(joints[:1], dtype=torch.float32)) is None:
        raise InvalidInputError("config.w_task", f"0 for task {task!r} (it has no invariants)", cfg.w_task)
    opt_g = torch.optim.Adam(G.parameters(), cfg.lr_g, betas=(0.5, 0.999))
    opt_d = torch.optim.Adam(D.parameters(), cfg.lr_d, betas=(0.5, 0.999))
    opt_t = torch.optim.Adam(T.parameters(), cfg.lr_t, betas=(0.5, 0.999))
    codes = torch.nn.Parameter(_draw(torch.Generator().manual_seed(seed + 7), len(X), cfg.latent, device=dev))
    opt_c = torch.optim.Adam([codes], cfg.lr_codes)
    g_data = torch.Generator().manual_seed(seed * 1000 + 17 + rank)
    g_z = torch.Generator().manual_seed(seed * 1000 + 29 + rank)
    step, elapsed_before = 0, 0.0
    if resume:
        ck = read_file(checkpoint)
        if ("step" not in ck or ck["task"] != task or ck.get("tool", task_obj.tool) != task_obj.tool
                or not _same_config(ck["config"], cfg)):
            raise ModelFileError(str(checkpoint), f"a checkpoint of this run (task {task!r}, this config)",
                                 f"task {ck['task']!r}, config {ck['config']}")
        if not np.allclose(ck["norm_mean"].numpy(), norm.mean) or not np.allclose(ck["norm_std"].numpy(), norm.std):
            raise ModelFileError(str(checkpoint), "a checkpoint trained on these demonstrations", "other normalisation")
        G.load_state_dict(ck["raw_generator"])
        G_ema.load_state_dict(ck["generator"])
        D.load_state_dict(ck["discriminator"])
        T.load_state_dict(ck["teacher"])
        for o, k in ((opt_g, "opt_g"), (opt_d, "opt_d"), (opt_t, "opt_t"), (opt_c, "opt_c")):
            o.load_state_dict(ck[k])
        with torch.no_grad():
            codes.copy_(ck["codes"])
        g_data.set_state(ck["rng_data"][rank] if world > 1 else ck["rng_data"][0])
        g_z.set_state(ck["rng_z"][rank] if world > 1 else ck["rng_z"][0])
        step = int(ck["step"])
        elapsed_before = float(ck["info"].get("seconds", 0.0))
    resumed_from = step
    mods = {"G": G, "D": D, "T": T}
    if dist is not None:
        from torch.nn.parallel import DistributedDataParallel as DDP

        ids = [dev.index] if dev.type == "cuda" else None  # one GPU per process
        mods = {k: DDP(v, device_ids=ids) for k, v in mods.items()}
    Gd, Dd, Td = mods["G"], mods["D"], mods["T"]

    log_rows = []
    log_path = Path(log) if log else None
    if log_path and rank == 0:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        if resume and log_path.is_file():  # keep the rows up to the checkpoint's step
            with open(log_path) as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= step]
            with open(log_path, "w", newline="") as f:
                w = csv.DictWriter(f, LOG_FIELDS)
                w.writeheader()
                w.writerows(rows)
        else:
            with open(log_path, "w", newline="") as f:
                csv.DictWriter(f, LOG_FIELDS).writeheader()

    def rng_states(gen):
        st = gen.get_state()  # a CPU tensor: the generators are CPU ones on every device
        if dist is None:
            return [st]
        st = st.to(dev)  # NCCL gathers device tensors only
        all_st = [torch.empty_like(st) for _ in range(world)]
        dist.all_gather(all_st, st)
        return [s.cpu() for s in all_st]

    def write_checkpoint():
        rd, rz = rng_states(g_data), rng_states(g_z)
        if rank != 0 or checkpoint is None:
            return
        m = EditMPModel(task, cfg, copy.deepcopy(G_ema), norm, _info(), tool=task_obj.tool)
        p = model_payload(m)
        p.update(cpu_tensors({"raw_generator": G.state_dict(), "discriminator": D.state_dict(),
                              "teacher": T.state_dict(), "opt_g": opt_g.state_dict(), "opt_d": opt_d.state_dict(),
                              "opt_t": opt_t.state_dict(), "opt_c": opt_c.state_dict(),
                              "codes": codes.detach().clone(), "rng_data": rd, "rng_z": rz, "step": step}))
        save_file(p, checkpoint)

    def flush_log():
        if log_path and rank == 0 and log_rows:
            with open(log_path, "a", newline="") as f:
                csv.DictWriter(f, LOG_FIELDS).writerows(log_rows)
        log_rows.clear()

    t0 = time.perf_counter()

    def _info():
        d = dict(info or {})
        d.update({"steps": step, "seed": seed, "seconds": elapsed_before + time.perf_counter() - t0,
                  "demos": len(joints), "world_size": world, "ema": ema, "device": dev.type})
        return d

    bar = None
    if progress and rank == 0:
        from tqdm import tqdm

        bar = tqdm(total=steps, initial=step, desc=f"train {task}", unit="step")
    B = cfg.batch
    ones, zeros = torch.ones(B, device=dev), torch.zeros(B, device=dev)
    losses = {}
    for mod in (G, D, T):
        mod.train()
    interrupted = _FirstInterrupt()
    try:
        while True:
            stop = steps is not None and step >= steps
            if minutes is not None and time.perf_counter() - t0 >= minutes * 60:
                stop = True
            if interrupted.hit:
                stop = True
            if dist is not None:  # rank 0 decides
                flag = torch.tensor([1.0 if stop else 0.0], device=dev)
                dist.broadcast(flag, 0)
                stop = bool(flag.item())
            if stop:
                break
            idx = torch.randint(len(X), (B,), generator=g_data, device="cpu").to(dev)
            real = X[idx]
            z = _draw(g_z, B, cfg.latent, device=dev)
            z2 = _draw(g_z, B, cfg.latent, device=dev)
            # (1) discriminator
            with torch.no_grad():
                fake = G(z)
            real_in = real.detach().requires_grad_(cfg.r1 > 0)
            d_out = Dd(_noisy(torch.cat([real_in, fake]), cfg.d_noise, g_z))
            d_loss = F.binary_cross_entropy_with_logits(d_out, torch.cat([ones, zeros]))
            if cfg.r1 > 0:  # R1: gradient penalty at the demonstrations
                (grad,) = torch.autograd.grad(d_out[:B].sum(), real_in, create_graph=True)
                d_total = d_loss + 0.5 * cfg.r1 * grad.pow(2).sum(dim=(1, 2)).mean()
            else:
                d_total = d_loss
            opt_d.zero_grad(set_to_none=True)
            d_total.backward()
            opt_d.step()
            # (2) Teacher Net
            noise = fake - fake.mean(0, keepdim=True)
            t_loss = F.mse_loss(Td(cfg.alpha * real + (1 - cfg.alpha) * noise), real)
            opt_t.zero_grad(set_to_none=True)
            t_loss.backward()
            opt_t.step()
            # (3) generator. The discriminator sees demonstrations and generated trajectories in one
            # batch, here as in (1), so that its BatchNorm statistics are those it was trained with;
            # the Teacher judges with its running statistics (eval mode), learnt on demonstrations.
            use_codes = cfg.w_rec > 0
            zc = codes[idx] if use_codes else None
            g_out = Gd(torch.cat([z2, zc]) if use_codes else z2)  # one forward (DDP), random and learnt codes
            fake = g_out[:B]
            d_out = D(_noisy(torch.cat([real, fake]), cfg.d_noise, g_z))
            d_real, d_fake = d_out[:B].detach(), d_out[B:]
            T.eval()
            g_teacher = F.mse_loss(T(fake), fake)
            T.train()
            g_adv = F.binary_cross_entropy_with_logits(d_fake, ones)
            g_kl = kl_loss(d_real, d_fake)
            g_loss = cfg.w_adv * g_adv + cfg.w_teacher * g_teacher + cfg.w_kl * g_kl
            g_rec = torch.zeros((), device=dev)
            g_tcp, g_task = torch.zeros((), device=dev), torch.zeros((), device=dev)
            if cfg.w_task > 0:  # the task's invariants on generated movements (GANConfig.w_task)
                r_inv = task_obj.invariant_residual_torch(norm.decode(fake))
                g_task = 2 * F.huber_loss(r_inv, torch.zeros_like(r_inv), delta=1.0)  # r^2 within, 2|r| - 1 beyond
                g_loss = g_loss + cfg.w_task * g_task
            if use_codes:  # latent codes per demonstration (see GANConfig.w_rec)
                g_rec = F.mse_loss(g_out[B:], real)
                if cfg.w_tcp > 0:  # the same in task space [cm^2] (GANConfig.w_tcp)
                    P = tcp_positions_torch(norm.decode(g_out[B:]), tcp)
                    g_tcp = (P - P_demo[idx]).pow(2).sum(-1).mean() * 1e4
                    g_loss = g_loss + cfg.w_tcp * g_tcp
                mu = codes.mean(0)
                cov = torch.cov(codes.T)
                prior = mu.pow(2).sum() + (cov - torch.eye(cfg.latent, device=dev)).pow(2).sum()
                g_loss = g_loss + cfg.w_rec * g_rec + cfg.w_prior * prior
                opt_c.zero_grad(set_to_none=True)
            opt_g.zero_grad(set_to_none=True)
            g_loss.backward()
            opt_g.step()
            if use_codes:
                if dist is not None:
                    dist.all_reduce(codes.grad)
                    codes.grad.div_(world)
                opt_c.step()
            step += 1
            if dist is not None:  # BatchNorm statistics are per process: average them
                for mod in (G, D, T):
                    for b in mod.buffers():
                        if b.is_floating_point():
                            dist.all_reduce(b)
                            b.div_(world)
            _ema_update(G_ema, G, ema if step > 1 else 0.0)
            if step % 10 == 0 or step == 1:
                losses = {"d_loss": d_loss.item(), "t_loss": t_loss.item(), "g_adv": g_adv.item(),
                          "g_teacher": g_teacher.item(), "g_kl": g_kl.item(), "g_rec": g_rec.item(),
                          "g_tcp": g_tcp.item(), "g_task": g_task.item()}
                log_rows.append({"step": step, "seconds": round(elapsed_before + time.perf_counter() - t0, 3),
                                 **{k: f"{v:.6g}" for k, v in losses.items()}})
                if bar is not None:
                    bar.set_postfix(d=f"{losses['d_loss']:.3f}", t=f"{losses['t_loss']:.4f}")
            if bar is not None:
                bar.update(1)
            if checkpoint is not None and checkpoint_every and step % checkpoint_every == 0:
                flush_log()
                write_checkpoint()
    finally:
        interrupted.restore()
    if bar is not None:
        bar.close()
    flush_log()
    write_checkpoint()
    if interrupted.hit:
        raise TrainingInterrupted(step, checkpoint if rank == 0 else None)
    if dev.type == "cuda":  # the queued kernels count in the time
        torch.cuda.synchronize(dev)
    seconds = time.perf_counter() - t0
    model = EditMPModel(task, cfg, copy.deepcopy(G_ema if ema > 0 else G).cpu(), norm, _info(), tool=task_obj.tool)
    if out is not None and rank == 0:
        model.save(out)
    n_new = step - resumed_from
    return TrainResult(model, step, seconds, losses, n_new / seconds if seconds > 0 else float("nan"), resumed_from,
                       str(dev))
