"""The measurements behind the GAN's default loss weights and sizes (editmp/gan.py docstring).

    python benchmarks/ablate_gan.py [--minutes 5] [--only NAME ...]

Each variant trains for ``--minutes`` on one thread on the 512 high-variance avoid
demonstrations (``generate_demos("avoid", 512, "high", seed=0)``, seed 0), then the coverage of
those demonstrations at 10 / 5 mm is measured (:func:`editmp.coverage.coverage`). Two variants
run side by side (one per core), as in the runs that chose the defaults. Writes
``benchmarks/results/ablation.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from editmp.gan import GANConfig  # noqa: E402
from safety.scene import atomic_write_text  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PAPER = replace(GANConfig(), depth=2, width=64, lr_g=2e-4, lr_d=2e-4, w_teacher=1.0, w_kl=1.0, w_rec=0.0)
VARIANTS = {
    "paper_weights_no_codes": (PAPER, 0.999),
    "codes_w_rec_1": (replace(PAPER, w_rec=1.0), 0.999),
    "teacher_kl_0.1_lr_g_1e-3": (replace(PAPER, w_rec=1.0, lr_g=1e-3, w_teacher=0.1, w_kl=0.1), 0.999),
    "w_rec_10": (replace(PAPER, w_rec=10.0, lr_g=1e-3, w_teacher=0.1, w_kl=0.1), 0.999),
    "w_rec_10_width_128": (replace(PAPER, w_rec=10.0, lr_g=1e-3, w_teacher=0.1, w_kl=0.1, width=128), 0.999),
    "w_rec_10_width_256": (replace(PAPER, w_rec=10.0, lr_g=1e-3, w_teacher=0.1, w_kl=0.1, width=256), 0.999),
    "defaults": (GANConfig(), 0.99),
}


def _one(args):
    name, minutes = args
    import torch

    from editmp.coverage import coverage
    from editmp.demos import generate_demos
    from editmp.train import train

    torch.set_num_threads(1)
    cfg, ema = VARIANTS[name]
    demos, _ = generate_demos("avoid", 512, "high", seed=0)
    r = train(demos.joints, "avoid", None, cfg, minutes=minutes, seed=0, threads=1, ema=ema)
    cov = coverage(r.model, demos.joints)
    return name, {"config": cfg.to_dict(), "ema": ema, "steps": r.steps, "cov10": cov.shares[0], "cov5": cov.shares[1],
                  "losses": r.losses}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--only", nargs="+", choices=sorted(VARIANTS))
    args = ap.parse_args(argv)
    names = args.only or list(VARIANTS)
    out = ROOT / "benchmarks" / "results" / "ablation.json"
    results = json.loads(out.read_text()) if out.is_file() else {}
    with ProcessPoolExecutor(2) as pool:
        for name, entry in pool.map(_one, [(n, args.minutes) for n in names]):
            results[name] = {"minutes": args.minutes, **entry}
            print(name, entry["steps"], f"{entry['cov10'] * 100:.1f} % / {entry['cov5'] * 100:.1f} %", flush=True)
            atomic_write_text(out, json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
