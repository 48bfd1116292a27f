"""Where the networks run: one parser for ``auto``, ``cpu``, ``cuda`` and ``cuda:N``, and the DDP choice.

    from editmp.device import resolve_device, describe_device
    dev = resolve_device("auto")          # torch.device("cuda") where torch sees one, else "cpu"
    print(describe_device(dev))           # "cuda (NVIDIA ...)" or "cpu (torch sees no CUDA device)"

Rules, the same for the command line (``--device``) and the Python calls (``device=``):

- ``auto``: a CUDA device when ``torch.cuda.is_available()``, else the CPU.
- ``cpu``; ``cuda`` (the current CUDA device); ``cuda:N`` (N below ``torch.cuda.device_count()``).
  A CUDA device where torch sees none, an index beyond the devices seen, or anything else raises
  :class:`~safety.InvalidInputError` naming the field, what was expected and what came.
- ``None`` is the CPU (the Python calls' default: results as before, bit for bit).

Random numbers are drawn on the CPU from CPU generators whatever the device, then moved: a run's
random streams, and its checkpoints' generator states, do not depend on where it runs. The
networks are built on the CPU (the same initial weights everywhere) and then moved.

DDP (:func:`ddp_backend`, :func:`ddp_device`): under ``torchrun`` with a CUDA device every process
takes one GPU, ``cuda:LOCAL_RANK``, and the processes talk over NCCL; on the CPU over gloo.
"""

from __future__ import annotations

import re

import torch

from safety import InvalidInputError

__all__ = ["resolve_device", "describe_device", "ddp_backend", "ddp_device", "DEVICE_CHOICES"]

DEVICE_CHOICES = "'auto', 'cpu', 'cuda' or 'cuda:N'"
_CUDA_N = re.compile(r"cuda:(\d+)")


def _cuda_count() -> int:
    return torch.cuda.device_count() if torch.cuda.is_available() else 0


def resolve_device(spec="cpu", field: str = "device") -> torch.device:
    """The torch device that ``spec`` names (see the module docstring).

    Args:
        spec: "auto", "cpu", "cuda", "cuda:N", a ``torch.device`` of type cpu or cuda, or None (the CPU).
        field: the name the error gives the value ("--device" on the command line).

    Raises:
        InvalidInputError: an unknown spec, CUDA where torch sees no CUDA device, an index beyond
            the devices seen.
    """
    if spec is None:
        return torch.device("cpu")
    if isinstance(spec, torch.device):
        if spec.type == "cpu":
            return torch.device("cpu")
        if spec.type != "cuda":
            raise InvalidInputError(field, DEVICE_CHOICES, str(spec))
        spec = str(spec)
    if not isinstance(spec, str):
        raise InvalidInputError(field, DEVICE_CHOICES, f"{type(spec).__name__} {spec!r}")
    n = _cuda_count()
    if spec == "auto":
        return torch.device("cuda") if n > 0 else torch.device("cpu")
    if spec == "cpu":
        return torch.device("cpu")
    m = _CUDA_N.fullmatch(spec)
    if spec != "cuda" and m is None:
        raise InvalidInputError(field, DEVICE_CHOICES, spec)
    if n == 0:
        why = "this torch build has no CUDA" if torch.version.cuda is None else "torch sees no CUDA device"
        raise InvalidInputError(field, "'cpu' or 'auto' here (" + why + ")", spec)
    if m is None:
        return torch.device("cuda")
    index = int(m.group(1))
    if index >= n:
        raise InvalidInputError(field, f"a CUDA device index below {n} (cuda:0 .. cuda:{n - 1})", spec)
    return torch.device("cuda", index)


def describe_device(device: torch.device) -> str:
    """The device in words for a command's output: "cpu (torch sees no CUDA device)", "cuda:0 (NVIDIA ...)"."""
    device = torch.device(device)
    if device.type == "cuda":
        index = device.index if device.index is not None else torch.cuda.current_device()
        return f"cuda:{index} ({torch.cuda.get_device_name(index)})"
    return "cpu" + ("" if _cuda_count() else " (torch sees no CUDA device)")


def ddp_backend(device_type: str, cuda_available: bool, world_size: int) -> str | None:
    """The torch.distributed backend for a run: None for one process, "nccl" for CUDA, "gloo" for the CPU.

    A pure function of its arguments (tested without GPUs). NCCL needs CUDA: ``device_type`` "cuda"
    without ``cuda_available`` raises InvalidInputError (resolve_device refuses it before).
    """
    if not isinstance(world_size, int) or world_size < 1:
        raise InvalidInputError("WORLD_SIZE", "a positive integer", world_size)
    if device_type not in ("cpu", "cuda"):
        raise InvalidInputError("device", "a cpu or cuda device", device_type)
    if world_size == 1:
        return None
    if device_type == "cuda":
        if not cuda_available:
            raise InvalidInputError("device", "'cpu' (NCCL needs CUDA, and torch sees none)", device_type)
        return "nccl"
    return "gloo"


def ddp_device(device: torch.device, local_rank: int, world_size: int, cuda_count: int) -> torch.device:
    """This process's device under torchrun: the CPU stays the CPU; CUDA becomes ``cuda:LOCAL_RANK``.

    One GPU per process, so under ``world_size`` > 1 a CUDA device must not name an index (each
    process takes its own) and ``local_rank`` must be below ``cuda_count``. A pure function.

    Raises:
        InvalidInputError: an index given under several processes, a LOCAL_RANK without its GPU.
    """
    device = torch.device(device)
    if device.type != "cuda" or world_size <= 1:
        return device
    if device.index is not None:
        raise InvalidInputError("device", "'cuda' or 'auto' under torchrun (each process takes cuda:LOCAL_RANK)",
                                str(device))
    if not 0 <= local_rank < cuda_count:
        raise InvalidInputError("LOCAL_RANK", f"a rank below the {cuda_count} CUDA devices seen (one GPU per process)",
                                local_rank)
    return torch.device("cuda", local_rank)
