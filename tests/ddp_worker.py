"""Run by tests/test_ddp.py under torchrun: train a few steps, save this rank's weights."""

import os
import sys

import numpy as np
import torch

from editmp.gan import GANConfig
from editmp.train import train

out = sys.argv[1]
rng = np.random.default_rng(0)
joints = rng.normal(0, 0.3, (64, 8, 6))
r = train(joints, "rectangle", steps=6, seed=3, threads=1, config=GANConfig(depth=1, width=16, batch=16),
          checkpoint=os.path.join(out, "ckpt.pt"), checkpoint_every=3)
rank = int(os.environ["RANK"])
torch.save({"G": r.model.generator.state_dict(), "world": r.model.info["world_size"], "steps": r.steps},
           os.path.join(out, f"rank{rank}.pt"))
