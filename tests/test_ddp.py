import subprocess
import sys
from pathlib import Path

import torch

WORKER = Path(__file__).with_name("ddp_worker.py")


def test_two_processes_hold_the_same_weights(tmp_path):
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", str(WORKER),
           str(tmp_path)]
    for attempt in range(2):  # a second try only for rendezvous / socket trouble, never for results
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        transient = any(w in r.stderr for w in ("rendezvous", "Address already in use", "Connection reset",
                                                "Connection refused", "Broken pipe"))
        if r.returncode == 0 or not transient:
            break
    assert r.returncode == 0, r.stderr[-3000:]
    a, b = (torch.load(tmp_path / f"rank{i}.pt", weights_only=True) for i in (0, 1))
    assert a["world"] == b["world"] == 2 and a["steps"] == b["steps"] == 6
    for k in a["G"]:
        assert torch.equal(a["G"][k], b["G"][k]), k
    # the weights did move from their initialisation, so equality is not trivial
    from editmp.gan import GANConfig, Generator

    torch.manual_seed(3)
    init = Generator(GANConfig(depth=1, width=16, batch=16)).state_dict()
    assert any(not torch.equal(init[k], a["G"][k]) for k in init if init[k].is_floating_point())
    assert (tmp_path / "ckpt.pt").is_file()  # rank 0 wrote the checkpoint
