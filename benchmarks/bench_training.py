"""Benchmark of training: steps per second, and coverage against training time.

    python benchmarks/bench_training.py [--minutes 15] [--skip-curves]

1. Steps per second of the default configuration, of the paper's losses alone (``w_rec = 0``) and
   of the shipped avoid generator's latent 16, 200 steps each on the same 512 avoid
   demonstrations, and of the rectangle's task-space losses on 512 rectangles, one after another in
   this run.
2. Coverage curves (share of demonstrations regenerated below 10 mm and 5 mm against training
   time, inversion time not counted) on ``../shared/data/upstream/ractangles_8.npy`` (1024
   published demonstrations) with the same procedure and configuration as the shipped rectangle
   model (``benchmarks/train_shipped.py``; stopping at the coverage target), whose curves are read
   from ``benchmarks/results/shipped.json``.
3. Sample quality of each shipped model: the share of 200 samples G(z) that pass the raw success
   check in their best-suited scene (:func:`editmp.coverage.sample_quality`: the rectangle's own
   scene, ``Task.scene_of``; for the others the best of the 512 training scenes nearest to it).
Writes ``benchmarks/results/training.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.train_shipped import SHIPPED_LATENT, SHIPPED_LOSSES, run  # noqa: E402
from editmp.coverage import sample_quality  # noqa: E402
from editmp.demos import generate_demos, load_demos  # noqa: E402
from editmp.model import load_model, shipped_model_path  # noqa: E402
from editmp.gan import GANConfig  # noqa: E402
from editmp.train import train  # noqa: E402
from safety.scene import atomic_write_text  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
UPSTREAM = ROOT.parent / "shared" / "data" / "upstream"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=15.0, help="training budget per curve")
    ap.add_argument("--chunk", type=int, default=1500)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--skip-curves", action="store_true")
    args = ap.parse_args(argv)
    out = ROOT / "benchmarks" / "results" / "training.json"
    results = json.loads(out.read_text()) if out.is_file() else {}
    demos, _ = generate_demos("avoid", 512, "high", seed=0)
    rates = {}
    rect, _ = generate_demos("rectangle", 512, "high", seed=0)
    variants = (("default", "avoid", demos, GANConfig()),
                ("paper_losses_only", "avoid", demos, replace(GANConfig(), w_rec=0.0)),
                ("avoid_latent16", "avoid", demos, GANConfig(latent=SHIPPED_LATENT["avoid"])),
                ("rectangle_task_losses", "rectangle", rect,
                 GANConfig(latent=SHIPPED_LATENT["rectangle"], **SHIPPED_LOSSES["rectangle"])))
    for name, task, d, cfg in variants:
        train(d.joints, task, None, cfg, steps=20, seed=0, threads=args.threads)  # warm-up
        t0 = time.perf_counter()
        r = train(d.joints, task, None, cfg, steps=200, seed=0, threads=args.threads)
        rates[name] = round(200 / (time.perf_counter() - t0), 2)
        print(name, rates[name], "steps/s", r.losses)
    results["steps_per_s"] = rates
    results["threads"] = args.threads
    if not args.skip_curves and (UPSTREAM / "ractangles_8.npy").is_file():
        joints = load_demos(UPSTREAM / "ractangles_8.npy").joints
        cfg = dict(latent=SHIPPED_LATENT["rectangle"], losses=SHIPPED_LOSSES.get("rectangle"))
        probe = train(joints, "rectangle", None, variants[-1][3], steps=50, seed=0, threads=args.threads)
        steps = int(probe.steps_per_second * args.minutes * 60)
        steps -= steps % args.chunk
        results["ractangles_8"] = run("rectangle", joints, ROOT / "out" / "models" / "rectangle_ractangles_8.pt",
                                      max(steps, args.chunk), args.chunk, 0, args.threads, "ractangles_8.npy",
                                      early_stop=True, **cfg)  # how fast coverage reaches the target
    quality = {}
    for task in ("rectangle", "avoid", "chair"):
        if shipped_model_path(task).is_file():
            scenes = {"avoid": demos, "rectangle": rect}.get(task) or generate_demos(task, 512, "high", seed=0)[0]
            scenes = scenes.scenes
            quality[task] = sample_quality(load_model(task), scenes, n=200, seed=1)
            print(task, "sample quality", quality[task])
    results["sample_quality_200"] = quality
    shipped = ROOT / "benchmarks" / "results" / "shipped.json"
    if shipped.is_file():
        results["shipped"] = {k: {kk: v[kk] for kk in ("final_cov10", "final_cov5", "train_s", "steps",
                                                       "train_s_to_cov10_99")}
                              for k, v in json.loads(shipped.read_text()).items()}
    atomic_write_text(out, json.dumps(results, indent=1) + "\n")
    print(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
