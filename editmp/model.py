"""A trained EditMP model: the generator with its config, normalisation and task, in one file.

File format (``torch.save`` of a plain dict, read with ``weights_only=True``)::

    {"format": "editmp-model", "version": 1, "task": "avoid", "tool": "gripper_cube", "config": {...GANConfig...},
     "norm_mean": (8, 6) tensor, "norm_std": (8, 6) tensor, "generator": state_dict,
     "info": {"steps": ..., "seed": ..., "seconds": ..., "demos": ...},
     "directions": {...LatentDirections.to_payload()...}  # optional: latent directions per vm
     # "tool" is optional (files before it: the task's own tool)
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
import json
import weakref
from importlib import resources
from pathlib import Path

import numpy as np

from safety import InvalidInputError
from safety import TOOLS
from safety.scene import atomic_write

from .netconfig import GANConfig, Normalizer

__all__ = ["EditMPModel", "ModelFileError", "load_model", "save_file", "read_file", "FORMAT", "VERSION",
           "shipped_model_path", "example_scene_path", "cpu_tensors"]

FORMAT = "editmp-model"
VERSION = 1


class ModelFileError(InvalidInputError):
    """A model or checkpoint file is missing, truncated, corrupt or of another format/version."""


_UNREAD = object()  # directions not read from the model file yet


class EditMPModel:
    """A generator ready to use: ``sample(n)`` and ``decode(z)`` give joint trajectories [rad].

    ``EditMPModel(task, config, generator, normalizer, info=None, directions=None)``. The generator
    (a torch :class:`~editmp.gan.Generator`) is kept in eval mode (BatchNorm uses its running
    statistics), so a trajectory depends on its own z only. A model read by :func:`load_model`
    holds its weights as numpy arrays and builds the torch module only when something asks for it
    (``.generator``, ``decode``, ``sample``, training, paper-mode editing): planning and fast
    editing decode with :meth:`decode_np` and never import torch. A model is treated as immutable:
    :meth:`to` gives (and keeps) a copy on another device. ``decode`` takes z on the model's
    :attr:`device`; ``sample`` draws z on the CPU (the same codes on every device) and returns a
    NumPy array.
    """

    def __init__(self, task: str, config: GANConfig, generator=None, normalizer: Normalizer | None = None,
                 info: dict | None = None, directions=None, *, weights: dict | None = None,
                 source: str | None = None, digest: str | None = None, tool: str | None = None):
        if generator is None and weights is None:
            raise InvalidInputError("generator", "a Generator or its weights", "neither")
        if normalizer is None:
            raise InvalidInputError("normalizer", "a Normalizer", "nothing")
        self.task, self.config, self.normalizer = task, config, normalizer
        if tool is not None and tool not in TOOLS:
            raise InvalidInputError("tool", f"one of {sorted(TOOLS)}", tool)
        self._tool = tool
        self.info = dict(info or {})
        self._generator = None
        self._weights = weights
        self._numpy = None
        self._np_norm = None
        self._directions = directions
        self.source, self.digest = source, digest  # the model file and its sha256 (None: built in memory)
        if generator is not None:
            self._adopt(generator)

    def _adopt(self, generator) -> None:
        generator.eval()
        for p in generator.parameters():
            p.requires_grad_(False)
        self._generator = generator

    def __repr__(self) -> str:
        return f"EditMPModel(task={self.task!r}, tool={self.tool!r}, latent={self.latent}, source={self.source!r})"

    @property
    def tool(self) -> str:
        """The tool whose TCP the model was trained with (the task's own, or for a task that takes
        any tool, such as ``reach``, the demonstrations')."""
        return self._tool if self._tool is not None else self.task_object.tool

    @property
    def task_object(self):
        """The model's :class:`~editmp.tasks.Task`, bound to the model's tool."""
        from .tasks import get_task

        return get_task(self.task, self._tool)

    @property
    def generator(self):
        """The torch generator (built from the weights on first use; imports torch)."""
        if self._generator is None:
            import torch

            from .gan import Generator

            G = Generator(self.config)
            try:
                G.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in self._weights.items()})
            except (RuntimeError, KeyError) as e:
                raise ModelFileError(f"{self.source or 'model'}: generator", "weights matching the config",
                                     str(e)[:200]) from None
            self._adopt(G)
        return self._generator

    @property
    def weights(self) -> dict:
        """The generator's ``state_dict`` as numpy arrays (name -> array)."""
        if self._weights is None:
            self._weights = {k: v.detach().cpu().numpy() for k, v in self._generator.state_dict().items()}
        return self._weights

    @property
    def directions(self):
        """The latent directions stored in the model file (:class:`~editmp.directions.LatentDirections`)
        or computed for it, None if neither (read from the file on first use)."""
        if self._directions is _UNREAD:
            self._directions = _read_directions(read_file(self.source), self.source, self.config)
        return self._directions

    @directions.setter
    def directions(self, value) -> None:
        self._directions = value

    @property
    def latent(self) -> int:
        """The latent dimension (the paper's 8 unless the config says otherwise)."""
        return self.config.latent

    @property
    def device(self):
        """Where the generator's weights are, a torch.device (the CPU unless :meth:`to` or
        ``load_model(device=...)``)."""
        import torch

        if self._generator is None:
            return torch.device("cpu")
        return next(self._generator.parameters()).device

    def to(self, device) -> "EditMPModel":
        """This model on ``device`` ("cpu", "cuda", "cuda:N", "auto" or a torch.device): itself if it is
        there already, else a copy (kept, so that asking again costs nothing).

        Raises:
            InvalidInputError: a device that is not there (:func:`editmp.device.resolve_device`).
        """
        import torch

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
                                      self.info, self.directions, tool=self._tool)
        return copies[key]

    def numpy_generator(self):
        """The generator's forward pass in numpy (:class:`~editmp.infer.NumpyGenerator`), built once.

        Built from the weights as they are now: a model trained further in place must be re-read."""
        if self._numpy is None:
            from .infer import NumpyGenerator

            c = self.config
            self._numpy = NumpyGenerator(self.weights, c.depth, c.heads, c.latent, c.scaled_attention)
        return self._numpy

    def decode_np(self, z) -> np.ndarray:
        """Joint trajectories (B, 8, 6) [rad], float32, of latent codes z (B, latent), in numpy (no torch)."""
        x = self.numpy_generator()(z)
        std, mean = self._norm32()
        x *= std
        x += mean
        return x

    def decode_np_jvp(self, z) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`decode_np` of z (B, latent) and its derivatives (B, latent, 8, 6) [rad per unit z]
        along every latent axis, float32 (:meth:`~editmp.infer.NumpyGenerator.jvp`)."""
        x, dx = self.numpy_generator().jvp(z)
        std, mean = self._norm32()
        x *= std
        x += mean
        dx *= std
        return x, dx

    def _norm32(self) -> tuple[np.ndarray, np.ndarray]:
        """The normaliser's std and mean (8, 6) in float32, made once."""
        if self._np_norm is None:
            n = self.normalizer
            self._np_norm = (n.std.astype(np.float32), n.mean.astype(np.float32))
        return self._np_norm

    def decode(self, z):
        """Joint trajectories (B, 8, 6) [rad] of latent codes z (B, latent) (a torch tensor on the
        model's device); differentiable in z."""
        return self.normalizer.decode(self.generator(z))

    def sample(self, n: int, seed: int | None = None) -> np.ndarray:
        """n trajectories (n, 8, 6) [rad] from z ~ N(0, I) (seeded, torch's generator; z drawn on the CPU)."""
        import torch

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
    import torch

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
    import torch

    return {
        "format": FORMAT,
        "version": VERSION,
        "task": m.task,
        "tool": m.tool,
        "config": m.config.to_dict(),
        "norm_mean": torch.tensor(m.normalizer.mean),
        "norm_std": torch.tensor(m.normalizer.std),
        "generator": cpu_tensors(m.generator.state_dict()),
        "info": dict(m.info),
        **({"directions": m.directions.to_payload()} if m.directions is not None else {}),
    }


def save_file(payload: dict, path) -> Path:
    """``torch.save`` to ``path`` atomically."""
    import torch

    return atomic_write(path, lambda tmp: torch.save(payload, tmp))


def read_file(path) -> dict:
    """Read and check a model or checkpoint file; raises ModelFileError."""
    import torch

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
    _check_task(d["task"], f"{path}: task")
    if d.get("tool") is not None and d["tool"] not in TOOLS:
        raise ModelFileError(f"{path}: tool", f"one of {sorted(TOOLS)}", d["tool"])
    for key in ("norm_mean", "norm_std"):
        t = d[key]
        if not isinstance(t, torch.Tensor) or tuple(t.shape) != (8, 6) or not torch.isfinite(t).all():
            raise ModelFileError(f"{path}: {key}", "a finite (8, 6) tensor", getattr(t, "shape", type(t).__name__))
    return d


def _check_task(task, field: str) -> None:
    """ModelFileError unless ``task`` is a known task (the library's or a registered one)."""
    from .tasks import is_task, task_names

    if not is_task(task):
        names = task_names()
        raise ModelFileError(field, f"one of {list(names)} (a model of a task of your own loads once the task "
                                    f"is registered: editmp.register_task)", task)


def _read_directions(d: dict, source, cfg: GANConfig):
    if d.get("directions") is None:
        return None
    from .directions import LatentDirections
    from .tasks import get_task

    try:
        return LatentDirections.from_payload(d["directions"], len(get_task(d["task"]).vm_names), cfg.latent)
    except InvalidInputError as e:
        raise ModelFileError(f"{source}: {e.field}", e.expected, e.got) from None


def model_from_payload(d: dict, source: str = "model", digest: str | None = None) -> EditMPModel:
    from .gan import Generator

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
    directions = _read_directions(d, source, cfg)
    return EditMPModel(d["task"], cfg, G, norm, dict(d.get("info", {})), directions, source=source, digest=digest,
                       tool=d.get("tool"))


# ------------------------------------------------------------------------------------- the model cache
def _cache_arrays(m: EditMPModel, has_directions: bool) -> dict | None:
    """The cache entry of a model read from a file: weights, normaliser, metadata (JSON)."""
    try:
        meta = json.dumps({"task": m.task, "tool": m._tool, "config": m.config.to_dict(), "info": m.info,
                           "directions": bool(has_directions)})
    except (TypeError, ValueError):  # info that JSON cannot hold: no entry, the file is read each time
        return None
    return {"meta": np.array(meta), "norm_mean": m.normalizer.mean, "norm_std": m.normalizer.std,
            **{"w/" + k: v for k, v in m.weights.items()}}


def _from_cache(arrays: dict, source: str, digest: str) -> EditMPModel:
    meta = json.loads(str(arrays["meta"]))
    cfg = GANConfig.from_dict(meta["config"])
    _check_task(meta["task"], f"{source}: task")
    if meta.get("tool") is not None and meta["tool"] not in TOOLS:
        raise ValueError(f"tool {meta['tool']!r}")
    weights = {k[2:]: v for k, v in arrays.items() if k.startswith("w/")}
    mean, std = np.asarray(arrays["norm_mean"], float), np.asarray(arrays["norm_std"], float)
    if mean.shape != (8, 6) or std.shape != (8, 6) or not (np.isfinite(mean).all() and np.isfinite(std).all()):
        raise ValueError("normaliser of the wrong shape")
    m = EditMPModel(meta["task"], cfg, None, Normalizer(mean, std), meta["info"],
                    _UNREAD if meta["directions"] else None, weights=weights, source=source, digest=digest,
                    tool=meta.get("tool"))
    out = m.numpy_generator()(np.zeros((2, cfg.latent), np.float32))  # every layer there, of matching sizes
    if out.shape != (2, 8, 6) or not np.isfinite(out).all():
        raise ValueError(f"the cached generator decodes to {out.shape}")
    return m


def _load_path(path: Path, build: bool = True) -> EditMPModel | None:
    """The model of a file, from the cache where it is there; else read (``build``; else None)."""
    from safety import cache

    if not path.is_file():
        raise ModelFileError("model", "an existing model file", str(path))
    digest = cache.file_hash(path)
    key = cache.key_of("model", sha256=digest)
    box: dict = {}

    def check(arrays):
        try:
            box["model"] = _from_cache(arrays, str(path), digest)
        except ModelFileError as e:  # a valid entry of a task not registered in this process
            box["error"] = e

    if cache.load(key, check) is not None:
        if "error" in box:
            raise box["error"]
        return box["model"]
    if not build:
        return None
    d = read_file(path)
    m = model_from_payload(d, str(path), digest)
    arrays = _cache_arrays(m, d.get("directions") is not None)
    if arrays is not None:
        cache.store(key, arrays)
    return m


def example_scene_path(task: str) -> Path:
    """Path of the example scene shipped for ``task`` (``editmp/data/scenes/<task>.json``; the
    paper's three tasks)."""
    from .tasks import TASKS

    if task not in TASKS:
        raise InvalidInputError("task", f"one of {list(TASKS)} (the tasks with a shipped example scene)", task)
    return Path(str(resources.files("editmp") / "data" / "scenes" / f"{task}.json"))


def shipped_model_path(task: str) -> Path:
    """Path of the generator shipped for ``task`` inside the package."""
    return Path(str(resources.files("editmp") / "data" / f"{task}.pt"))


def load_model(name_or_path, device="cpu") -> EditMPModel:
    """A trained model: a task name ("rectangle", "avoid", "chair") for the shipped generator, or a path.

    A task without a shipped generator (``reach``, a registered one) names no file: train one
    (``editmp train``) and give its path.

    The first read of a model file on a machine reads it with torch and writes its weights to the
    cache (:mod:`safety.cache`, keyed by the file's sha256 and the library's version); later reads
    take them from there without importing torch. The file is read onto the CPU whatever device
    wrote it; ``device`` ("cpu", "auto", "cuda", "cuda:N") is where the returned model's generator is.

    Raises:
        ModelFileError: missing, corrupt or incompatible file.
        InvalidInputError: unknown name, a device that is not there.
    """
    dev = None
    if not (device is None or (isinstance(device, str) and device.strip().lower() == "cpu")):
        from .device import resolve_device

        dev = resolve_device(device)
    from .tasks import TASKS, is_task

    if isinstance(name_or_path, str) and not Path(name_or_path).exists() and is_task(name_or_path):
        if name_or_path not in TASKS:
            raise ModelFileError("model", f"a model file for task {name_or_path!r} (only {list(TASKS)} ship one: "
                                          f"train it with editmp train --task {name_or_path}, then give its path)",
                                 name_or_path)
        path = shipped_model_path(name_or_path)
        if not path.is_file():
            raise ModelFileError("model", f"a shipped model for {name_or_path!r} (editmp/data/{name_or_path}.pt)",
                                 "no such file in this installation")
    else:
        path = Path(name_or_path)
        if not path.exists() and not str(name_or_path).endswith(".pt"):
            raise InvalidInputError("model", f"a task name {list(TASKS)} or a model file path", name_or_path)
    model = _load_path(path)
    return model if dev is None or dev.type == "cpu" else model.to(dev)
