"""A trained EditMP model: the generator with its config, normalisation and task, in one file.

File format (``torch.save`` of a plain dict, read with ``weights_only=True``)::

    {"format": "editmp-model", "version": 1, "task": "avoid", "config": {...GANConfig...},
     "norm_mean": (8, 6) tensor, "norm_std": (8, 6) tensor, "generator": state_dict,
     "info": {"steps": ..., "seed": ..., "seconds": ..., "demos": ...},
     "directions": {...LatentDirections.to_payload()...}  # optional: latent directions per vm
     # checkpoints also hold: "discriminator", "teacher", "optimizers", "rng", "step"
    }

Files are device-free: every tensor is written from the CPU and read onto the CPU
(``map_location="cpu"``), so a model trained on a GPU loads and plans on a machine without one;
``load_model(..., device="cuda")`` or :meth:`EditMPModel.to` puts it on a device.

Writing is atomic (temporary file, then rename): a failed or interrupted write never replaces a
good file. Reading checks the format, the version and every field; a wrong, truncated or corrupt
file raises :class:`ModelFileError` that says what is wrong.
"""

from __future__ import annotations

import copy
import weakref
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import torch

from safety import InvalidInputError
from safety.scene import TASK_NAMES, atomic_write

from .gan import GANConfig, Generator, Normalizer

__all__ = ["EditMPModel", "ModelFileError", "load_model", "save_file", "read_file", "FORMAT", "VERSION",
           "shipped_model_path", "example_scene_path", "cpu_tensors"]

FORMAT = "editmp-model"
VERSION = 1


class ModelFileError(InvalidInputError):
    """A model or checkpoint file is missing, truncated, corrupt or of another format/version."""


@dataclass
class EditMPModel:
    """A generator ready to use: ``sample(n)`` and ``decode(z)`` give joint trajectories [rad].

    The generator is kept in eval mode (BatchNorm uses its running statistics), so a trajectory
    depends on its own z only. A model is treated as immutable: :meth:`to` gives (and keeps) a copy
    on another device. ``decode`` takes z on the model's :attr:`device`; ``sample`` draws z on the
    CPU (the same codes on every device) and returns a NumPy array.
    """

    task: str
    config: GANConfig
    generator: Generator
    normalizer: Normalizer
    info: dict = field(default_factory=dict)
    directions: object = None  # LatentDirections (editmp.directions) when computed or stored in the file

    def __post_init__(self):
        self.generator.eval()
        for p in self.generator.parameters():
            p.requires_grad_(False)

    @property
    def latent(self) -> int:
        """The latent dimension (the paper's 8 unless the config says otherwise)."""
        return self.generator.cfg.latent

    @property
    def device(self) -> torch.device:
        """Where the generator's weights are (the CPU unless :meth:`to` or ``load_model(device=...)``)."""
        return next(self.generator.parameters()).device

    def to(self, device) -> "EditMPModel":
        """This model on ``device`` ("cpu", "cuda", "cuda:N", "auto" or a torch.device): itself if it is
        there already, else a copy (kept, so that asking again costs nothing).

        Raises:
            InvalidInputError: a device that is not there (:func:`editmp.device.resolve_device`).
        """
        from .device import resolve_device

        dev = resolve_device(device)
        if dev.type == "cuda" and dev.index is None:
            dev = torch.device("cuda", torch.cuda.current_device())
        if self.device == dev:
            return self
        copies = _COPIES.setdefault(self.generator, {})
        key = str(dev)
        if key not in copies:
            copies[key] = EditMPModel(self.task, self.config, copy.deepcopy(self.generator).to(dev), self.normalizer,
                                      self.info, self.directions)
        return copies[key]

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Joint trajectories (B, 8, 6) [rad] of latent codes z (B, latent) on the model's device;
        differentiable in z."""
        return self.normalizer.decode(self.generator(z))

    def sample(self, n: int, seed: int | None = None) -> np.ndarray:
        """n trajectories (n, 8, 6) [rad] from z ~ N(0, I) (seeded; z drawn on the CPU)."""
        g = torch.Generator().manual_seed(seed) if seed is not None else None
        z = torch.randn(n, self.latent, generator=g, device="cpu").to(self.device)
        with torch.no_grad():
            return self.decode(z).double().cpu().numpy()

    def save(self, path) -> Path:
        return save_file(model_payload(self), path)


_COPIES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # generator -> {device: EditMPModel}


def cpu_tensors(obj):
    """``obj`` (tensors in dicts, lists and tuples, such as a state_dict or an optimiser's) with every
    tensor on the CPU; tensors already there are the same objects (nothing is copied)."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu() if obj.device.type != "cpu" else obj
    if isinstance(obj, dict):
        moved = {k: cpu_tensors(v) for k, v in obj.items()}
        if all(moved[k] is v for k, v in obj.items()):
            return obj  # all on the CPU already: the very object, so that the file is the same
        out = type(obj)(moved)
        if hasattr(obj, "_metadata"):  # a state_dict's module versions
            out._metadata = obj._metadata
        return out
    if type(obj) in (list, tuple):
        moved = [cpu_tensors(v) for v in obj]
        return obj if all(a is b for a, b in zip(moved, obj)) else type(obj)(moved)
    return obj


def model_payload(m: EditMPModel) -> dict:
    return {
        "format": FORMAT,
        "version": VERSION,
        "task": m.task,
        "config": m.config.to_dict(),
        "norm_mean": torch.tensor(m.normalizer.mean),
        "norm_std": torch.tensor(m.normalizer.std),
        "generator": cpu_tensors(m.generator.state_dict()),
        "info": dict(m.info),
        **({"directions": m.directions.to_payload()} if m.directions is not None else {}),
    }


def save_file(payload: dict, path) -> Path:
    """``torch.save`` to ``path`` atomically."""
    return atomic_write(path, lambda tmp: torch.save(payload, tmp))


def read_file(path) -> dict:
    """Read and check a model or checkpoint file; raises ModelFileError."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError("model", "an existing model file", str(path))
    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated zip, pickle errors, foreign content
        raise ModelFileError(str(path), "a readable EditMP model file (torch.save)", f"{type(e).__name__}: {e}") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ModelFileError(str(path), f"format {FORMAT!r}", d.get("format") if isinstance(d, dict) else type(d).__name__)
    if d.get("version") != VERSION:
        raise ModelFileError(f"{path}: version", f"version {VERSION}", d.get("version"))
    for key in ("task", "config", "norm_mean", "norm_std", "generator"):
        if key not in d:
            raise ModelFileError(f"{path}: {key}", "a value (required field)", "nothing")
    if d["task"] not in TASK_NAMES:
        raise ModelFileError(f"{path}: task", f"one of {list(TASK_NAMES)}", d["task"])
    for key in ("norm_mean", "norm_std"):
        t = d[key]
        if not isinstance(t, torch.Tensor) or tuple(t.shape) != (8, 6) or not torch.isfinite(t).all():
            raise ModelFileError(f"{path}: {key}", "a finite (8, 6) tensor", getattr(t, "shape", type(t).__name__))
    return d


def model_from_payload(d: dict, source: str = "model") -> EditMPModel:
    try:
        cfg = GANConfig.from_dict(d["config"])
    except InvalidInputError as e:
        raise ModelFileError(f"{source}: config", e.expected, e.got) from None
    G = Generator(cfg)
    try:
        G.load_state_dict(d["generator"])
    except (RuntimeError, KeyError) as e:
        raise ModelFileError(f"{source}: generator", "weights matching the config", str(e)[:200]) from None
    norm = Normalizer(d["norm_mean"].double().numpy(), d["norm_std"].double().numpy())
    directions = None
    if d.get("directions") is not None:
        from .directions import LatentDirections
        from .tasks import get_task

        try:
            directions = LatentDirections.from_payload(d["directions"], len(get_task(d["task"]).vm_names), cfg.latent)
        except InvalidInputError as e:
            raise ModelFileError(f"{source}: {e.field}", e.expected, e.got) from None
    return EditMPModel(d["task"], cfg, G, norm, dict(d.get("info", {})), directions)


def example_scene_path(task: str) -> Path:
    """Path of the example scene shipped for ``task`` (``editmp/data/scenes/<task>.json``)."""
    if task not in TASK_NAMES:
        raise InvalidInputError("task", f"one of {list(TASK_NAMES)}", task)
    return Path(str(resources.files("editmp") / "data" / "scenes" / f"{task}.json"))


def shipped_model_path(task: str) -> Path:
    """Path of the generator shipped for ``task`` inside the package."""
    return Path(str(resources.files("editmp") / "data" / f"{task}.pt"))


def load_model(name_or_path, device="cpu") -> EditMPModel:
    """A trained model: a task name ("rectangle", "avoid", "chair") for the shipped generator, or a path.

    The file is read onto the CPU whatever device wrote it; ``device`` ("cpu", "auto", "cuda",
    "cuda:N") is where the returned model's generator is.

    Raises:
        ModelFileError: missing, corrupt or incompatible file; InvalidInputError: unknown name, a
        device that is not there.
    """
    from .device import resolve_device

    dev = resolve_device(device)
    if isinstance(name_or_path, str) and name_or_path in TASK_NAMES:
        path = shipped_model_path(name_or_path)
        if not path.is_file():
            raise ModelFileError("model", f"a shipped model for {name_or_path!r} (editmp/data/{name_or_path}.pt)",
                                 "no such file in this installation")
    else:
        path = Path(name_or_path)
        if not path.exists() and not str(name_or_path).endswith(".pt"):
            raise InvalidInputError("model", f"a task name {list(TASK_NAMES)} or a model file path", name_or_path)
    model = model_from_payload(read_file(path), str(path))
    return model if dev.type == "cpu" else model.to(dev)
