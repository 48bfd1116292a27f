"""Coverage against the latent dimension: is the paper's 8-dimensional z enough for our demonstrations?

    python benchmarks/ablate_latent.py [--tasks chair avoid] [--latents 8 16] [--minutes 15] [--bound-only]

First, the linear bound (:func:`editmp.latent.affine_bound`, the one ``editmp train`` chooses its
latent dimension from): PCA of the demonstrations' TCP paths (8 waypoints x 3), the share
of demonstrations that the best k-dimensional affine subspace reproduces within 10 / 5 mm
(mean per-waypoint TCP distance, as coverage counts it) for k = 4 .. 16, and the latent that
:func:`editmp.latent.choose_latent` picks. A smooth generator with a k-dimensional latent can do
better than its affine subspace, but this shows how many independent directions the
demonstrator's variation has. ``--bound-only`` stops there (no training).

Then, for each task and latent dimension, training with the shipped defaults otherwise
(:class:`editmp.gan.GANConfig`, seed 0, one thread, ``--minutes`` of training) on the 512
high-variance demonstrations of :func:`editmp.generate_demos` (seed 0, as
``benchmarks/train_shipped.py``), and the coverage by inversion (:func:`editmp.coverage.coverage`).
Runs are sequential (one core). Writes ``benchmarks/results/ablation_latent.json``; a run's
entry is written when it finishes, so an interrupted run keeps the finished ones.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from benchmarks._results import merge_result  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "ablation_latent.json"


def pca_bound(joints: np.ndarray, task: str, ks=(4, 6, 8, 10, 12, 14, 16)) -> dict:
    """Share of demonstrations within 10 / 5 mm of their projection on the best k-dim affine subspace."""
    from editmp.coverage import tcp_of_task
    from editmp.latent import affine_bound

    return affine_bound(joints, tcp_of_task(task)).to_dict(ks=ks)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=["chair", "avoid"], choices=["rectangle", "avoid", "chair", "reach"])
    ap.add_argument("--latents", nargs="+", type=int, default=[8, 16])
    ap.add_argument("--minutes", type=float, default=15.0)
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument("--save-models", type=Path, default=None, help="folder for the trained models (not committed)")
    ap.add_argument("--bound-only", action="store_true", help="the affine bound and the latent choice, no training")
    args = ap.parse_args(argv)

    import torch

    from editmp.coverage import coverage
    from editmp.demos import generate_demos
    from editmp.gan import GANConfig
    from editmp.train import train

    torch.set_num_threads(1)
    merge_result(OUT, "machine", {"platform": platform.platform(), "python": platform.python_version(),
                                  "torch": torch.__version__, "threads": 1})
    for task in args.tasks:
        demos, _ = generate_demos(task, args.n, "high", seed=0)
        bound = pca_bound(demos.joints, task)
        merge_result(OUT, f"{task}/pca_bound", bound)
        print(task, "PCA bound (k: cov10 / cov5):",
              ", ".join(f"{k}: {v['cov10'] * 100:.0f} / {v['cov5'] * 100:.0f} %" for k, v in bound.items()), flush=True)
        from editmp.coverage import tcp_of_task
        from editmp.latent import choose_latent

        choice = choose_latent(demos.joints, tcp_of_task(task))
        merge_result(OUT, f"{task}/latent_choice", {"latent": choice.latent, "k_bound": choice.k_bound,
                                                    "headroom": choice.headroom, "multiple": choice.multiple})
        print(task, choice.summary(), flush=True)
        if args.bound_only:
            continue
        for latent in args.latents:
            cfg = replace(GANConfig(), latent=latent)
            out = None if args.save_models is None else args.save_models / f"{task}_latent{latent}.pt"
            t0 = time.perf_counter()
            r = train(demos.joints, task, out, cfg, minutes=args.minutes, seed=0, threads=1)
            train_s = time.perf_counter() - t0
            cov = coverage(r.model, demos.joints)
            entry = {"demos": f"generate_demos({task!r}, {args.n}, 'high', seed=0)", "config": cfg.to_dict(),
                     "minutes": args.minutes, "steps": r.steps, "train_s": round(train_s, 1),
                     "cov10": cov.shares[0], "cov5": cov.shares[1],
                     "median_mm": float(1000 * np.median(cov.distance)), "inversion_s": round(cov.seconds, 1)}
            merge_result(OUT, f"{task}/latent{latent}", entry)
            print(f"{task} latent {latent}: {r.steps} steps, coverage {entry['cov10'] * 100:.1f} % / "
                  f"{entry['cov5'] * 100:.1f} %, median {entry['median_mm']:.1f} mm", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
