"""Devices: the one parser of auto / cpu / cuda / cuda:N, the DDP choice, device-free model files, the flag.

The choices are tested on any machine by telling the parser how many CUDA devices torch sees
(monkeypatched ``torch.cuda``); the tests that run on a GPU are skipped where there is none.
"""

import numpy as np
import pytest
import torch

from editmp.cli import main
from editmp.device import ddp_backend, ddp_device, describe_device, resolve_device
from editmp.gan import GANConfig
from editmp.model import cpu_tensors, load_model
from editmp.train import train
from safety import InvalidInputError

HAS_CUDA = torch.cuda.is_available()
needs_cuda = pytest.mark.skipif(not HAS_CUDA, reason="no CUDA device on this machine")
SMALL = GANConfig(depth=1, width=32, batch=16)


def _cuda(monkeypatch, n: int):
    """Make torch report ``n`` CUDA devices (0: none)."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: n > 0)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: n)


@pytest.fixture(scope="module")
def toy():
    rng = np.random.default_rng(2)
    return rng.normal(0, 0.3, (32, 8, 6)) + np.array([-0.4, -1.4, 2.3, -0.9, 1.3, 0.0])


def _tensors(obj):
    if isinstance(obj, torch.Tensor):
        yield obj
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _tensors(v)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            yield from _tensors(v)


# ---------------------------------------------------------------------------------------------- parsing
def test_auto_takes_cuda_where_torch_sees_it(monkeypatch):
    _cuda(monkeypatch, 0)
    assert resolve_device("auto") == torch.device("cpu")
    assert "no CUDA" in describe_device(resolve_device("auto"))
    _cuda(monkeypatch, 2)
    assert resolve_device("auto") == torch.device("cuda")
    assert resolve_device("cuda") == torch.device("cuda")
    assert resolve_device("cuda:1") == torch.device("cuda", 1)
    assert resolve_device(torch.device("cuda", 0)) == torch.device("cuda", 0)


def test_cpu_and_none_are_the_cpu(monkeypatch):
    for n in (0, 3):
        _cuda(monkeypatch, n)
        for spec in ("cpu", None, torch.device("cpu")):
            assert resolve_device(spec) == torch.device("cpu")


@pytest.mark.parametrize("spec", ["cuda", "cuda:0", torch.device("cuda", 0)])
def test_cuda_where_there_is_none_names_the_field(monkeypatch, spec):
    _cuda(monkeypatch, 0)
    with pytest.raises(InvalidInputError) as e:
        resolve_device(spec, field="--device")
    assert e.value.field == "--device" and "cpu" in e.value.expected and "cuda" in str(e.value.got)


def test_cuda_index_beyond_the_devices(monkeypatch):
    _cuda(monkeypatch, 2)
    with pytest.raises(InvalidInputError) as e:
        resolve_device("cuda:2")
    assert e.value.field == "device" and "below 2" in e.value.expected and e.value.got == "cuda:2"
    with pytest.raises(InvalidInputError, match="below 2"):
        resolve_device(torch.device("cuda", 5))


@pytest.mark.parametrize("spec", ["gpu", "", "CUDA", "cuda:", "cuda:-1", "cuda:x", "cuda:0:1", " cpu", "mps",
                                  "meta", torch.device("meta"), 0, 1.5, ["cpu"]])
def test_garbage_is_refused(monkeypatch, spec):
    _cuda(monkeypatch, 2)
    with pytest.raises(InvalidInputError) as e:
        resolve_device(spec)
    assert e.value.field == "device" and "auto" in e.value.expected and "cuda:N" in e.value.expected


# ---------------------------------------------------------------------------------------------- DDP
@pytest.mark.parametrize("device_type, cuda, world, backend", [
    ("cpu", False, 1, None), ("cpu", True, 1, None), ("cuda", True, 1, None),
    ("cpu", False, 2, "gloo"), ("cpu", True, 8, "gloo"), ("cuda", True, 2, "nccl"), ("cuda", True, 8, "nccl")])
def test_ddp_backend_choice(device_type, cuda, world, backend):
    assert ddp_backend(device_type, cuda, world) == backend


def test_ddp_backend_refuses_what_cannot_run():
    with pytest.raises(InvalidInputError, match="NCCL needs CUDA"):
        ddp_backend("cuda", False, 2)
    with pytest.raises(InvalidInputError, match="WORLD_SIZE"):
        ddp_backend("cpu", False, 0)
    with pytest.raises(InvalidInputError, match="device"):
        ddp_backend("mps", False, 2)


def test_ddp_device_one_gpu_per_process():
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    assert ddp_device(cpu, 3, 4, 0) == cpu
    assert ddp_device(cuda, 0, 1, 2) == cuda  # one process: as given
    assert ddp_device(torch.device("cuda", 1), 0, 1, 2) == torch.device("cuda", 1)
    for rank in range(4):
        assert ddp_device(cuda, rank, 4, 4) == torch.device("cuda", rank)
    with pytest.raises(InvalidInputError, match="LOCAL_RANK"):
        ddp_device(cuda, 2, 4, 2)  # more processes on this node than GPUs
    with pytest.raises(InvalidInputError, match="each process takes cuda:LOCAL_RANK"):
        ddp_device(torch.device("cuda", 0), 1, 2, 2)


def test_torchrun_on_gpus_starts_nccl_on_the_local_gpu(monkeypatch, toy):
    """The training's own wiring under torchrun (environment), with the process group stubbed: NCCL,
    torch.cuda.set_device(cuda:LOCAL_RANK); on the CPU gloo."""
    import importlib

    import torch.distributed as dist

    train_mod = importlib.import_module("editmp.train")

    calls = {}
    monkeypatch.setattr(dist, "is_initialized", lambda: False)
    monkeypatch.setattr(dist, "init_process_group", lambda backend, **kw: calls.setdefault("backend", backend))
    monkeypatch.setattr(dist, "get_rank", lambda: 1)
    monkeypatch.setattr(dist, "get_world_size", lambda: 2)
    monkeypatch.setattr(torch.cuda, "set_device", lambda d: calls.setdefault("set_device", torch.device(d)))
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("LOCAL_RANK", "1")
    _cuda(monkeypatch, 2)
    d, rank, world, dev = train_mod._dist(resolve_device("auto"))
    assert (calls["backend"], calls["set_device"], dev, rank, world) == ("nccl", torch.device("cuda", 1),
                                                                         torch.device("cuda", 1), 1, 2)
    calls.clear()
    _cuda(monkeypatch, 0)
    d, rank, world, dev = train_mod._dist(resolve_device("auto"))
    assert calls == {"backend": "gloo"} and dev == torch.device("cpu")
    calls.clear()
    _cuda(monkeypatch, 1)  # two processes on a node with one GPU: refused before any group starts
    with pytest.raises(InvalidInputError, match="LOCAL_RANK"):
        train_mod._dist(resolve_device("cuda"))
    assert calls == {}


# ---------------------------------------------------------------------------------------------- files
def test_cpu_tensors_keeps_cpu_objects_and_state_dict_versions():
    m = torch.nn.BatchNorm1d(3)
    sd = m.state_dict()
    assert cpu_tensors(sd) is sd  # nothing to move: the very object (the file is the same as before)
    opt = torch.optim.Adam(m.parameters())
    m(torch.randn(4, 3)).sum().backward()
    opt.step()
    osd = opt.state_dict()
    assert cpu_tensors(osd) is osd
    nested = {"a": [sd, (1, "x")], "b": 3}
    assert cpu_tensors(nested) is nested


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=needs_cuda)])
def test_model_files_are_device_free(toy, tmp_path, device):
    """Trained on ``device``: the model file and the checkpoint hold CPU tensors only; the file loads on
    the CPU and decodes as the returned model does (to 1e-6); a checkpoint resumes on the CPU."""
    r = train(toy, "avoid", tmp_path / "m.pt", SMALL, steps=6, seed=1, threads=1, checkpoint_every=3,
              device=device)
    assert r.device.startswith(device) and r.model.device == torch.device("cpu")
    for f in ("m.pt", "m.pt.ckpt"):
        raw = torch.load(tmp_path / f, weights_only=True)  # no map_location: where the tensors were saved
        devices = {t.device.type for t in _tensors(raw)}
        assert devices == {"cpu"}, (f, devices)
    m = load_model(tmp_path / "m.pt")
    assert m.device == torch.device("cpu") and m.info["device"] == device
    z = torch.randn(16, 8, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        assert torch.allclose(m.decode(z), r.model.decode(z), rtol=0, atol=1e-6)
    resumed = train(toy, "avoid", tmp_path / "m.pt", SMALL, steps=9, seed=1, threads=1, checkpoint_every=3,
                    resume=True, device="cpu")
    assert resumed.resumed_from == 6 and resumed.steps == 9


def test_load_model_device(monkeypatch, tmp_path):
    m = load_model("avoid", device="cpu")
    assert m.device == torch.device("cpu") and m.to("cpu") is m and m.to(None) is m
    _cuda(monkeypatch, 0)
    with pytest.raises(InvalidInputError, match="device"):
        load_model("avoid", device="cuda")
    with pytest.raises(InvalidInputError, match="device"):
        load_model("avoid", device="gpu")


@needs_cuda
def test_on_cuda_model_inversion_and_paper_edit():
    """On a GPU: the model moved there decodes as on the CPU (float32 on other hardware: 1e-4 rad), the
    inversion finds the model's own samples, paper editing reaches eta on an easy scene."""
    import editmp
    from editmp.coverage import invert

    m = editmp.load_model("rectangle")
    g = m.to("cuda")
    assert g.device.type == "cuda" and m.to("cuda") is g and m.device.type == "cpu"
    z = torch.randn(32, m.latent, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        assert torch.allclose(g.decode(z.cuda()).cpu(), m.decode(z), atol=1e-4)
    assert np.array_equal(g.sample(4, seed=3).shape, (4, 8, 6))
    inv = invert(m, m.sample(32, seed=3), restarts=2, steps=300, device="cuda")
    assert isinstance(inv.z, np.ndarray) and np.median(inv.distance) < 0.002
    sc = editmp.sample_scene("rectangle", "low", 1)
    r = editmp.edit(m, sc, "paper", device="cuda")
    assert r.success and isinstance(r.waypoints, np.ndarray)


# ---------------------------------------------------------------------------------------------- the flag
def test_flag_errors_name_the_flag(monkeypatch, tmp_path, capsys):
    demos = tmp_path / "d.npz"
    from editmp import generate_demos

    generate_demos("rectangle", 4, "low", seed=0)[0].save(demos)
    _cuda(monkeypatch, 0)
    assert main(["train", str(demos), "-o", str(tmp_path / "r.pt"), "--steps", "1", "--device", "cuda", "-q"]) == 2
    err = capsys.readouterr().err
    assert "--device: expected 'cpu' or 'auto'" in err and "got 'cuda'" in err
    assert not (tmp_path / "r.pt").exists()
    assert main(["coverage", "rectangle", str(demos), "--device", "gpu"]) == 2
    assert "--device: expected 'auto', 'cpu', 'cuda' or 'cuda:N', got 'gpu'" in capsys.readouterr().err
    _cuda(monkeypatch, 2)
    assert main(["coverage", "rectangle", str(demos), "--device", "cuda:2"]) == 2
    assert "cuda:0 .. cuda:1" in capsys.readouterr().err
    assert main(["edit", "rectangle", "--device", "cuda", "-o", str(tmp_path / "e")]) == 2  # fast mode: CPU only
    assert "--device: expected 'cpu' or 'auto' with --mode fast" in capsys.readouterr().err


def test_flag_auto_says_which(monkeypatch, tmp_path, capsys):
    _cuda(monkeypatch, 0)
    demos = tmp_path / "d.npz"
    from editmp import generate_demos

    generate_demos("rectangle", 8, "low", seed=0)[0].save(demos)
    assert main(["train", str(demos), "-o", str(tmp_path / "r.pt"), "--steps", "2", "--batch", "4", "--threads", "1",
                 "-q"]) == 0  # --device auto by default
    assert "device: cpu (torch sees no CUDA device)" in capsys.readouterr().out
    assert load_model(tmp_path / "r.pt").info["device"] == "cpu"
    assert main(["coverage", str(tmp_path / "r.pt"), str(demos), "--device", "cpu", "--restarts", "1",
                 "--steps", "2", "-q"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("device: cpu") and "coverage at 10 mm" in out

