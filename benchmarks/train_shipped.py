"""Regenerate the demonstrations and retrain the shipped generators from scratch.

    python benchmarks/train_shipped.py [--tasks rectangle avoid chair] [--steps N] [--chunk 1500]
                                       [--stop auto|target|none]

For each task: 512 high-variance demonstrations (``generate_demos(task, 512, "high", seed=0)``),
then training with seed 0 in chunks of ``--chunk`` steps (each chunk resumes the last checkpoint:
the result equals one unbroken run, see tests/test_train.py), with the coverage of the 512
demonstrations measured after every chunk (inversion time not counted as training).

When to stop (``--stop``; ``auto``, the default, is ``none`` for the tasks of ``SHIPPED_STEPS``
when training the shipped models, ``target`` otherwise):

- ``target``: at most ``--steps`` (default 9000), stopping once coverage reaches 99.6 % at 10 mm
  and 90 % at 5 mm; the chunk with the best coverage is kept (measured: avoid fell from 95.9 % to
  82.8 % at 10 mm between 6000 and 9000 steps in one run).
- ``none``: exactly ``--steps`` (default: the task's ``SHIPPED_STEPS``, else 9000), and the last
  chunk is kept (the rectangle's plane and orientation keep improving after its coverage is met).

Deterministic in the seed (a fixed step count, not a time budget). The latent directions (10000
samples, the same seed) are computed on the kept model and stored in it. Writes
``editmp/data/<task>.pt`` and ``benchmarks/results/shipped.json`` (the coverage curve per task).
Other demonstration sets: ``--demos FILE`` (e.g. ../shared/data/upstream/ractangles_8.npy with
``--tasks rectangle --out-dir out/models``) measures how fast coverage rises on them without
touching the shipped files (``--stop auto`` is ``target`` there, as in
``benchmarks/bench_training.py``). The latent dimension is chosen per task (``SHIPPED_LATENT``: the
paper's 8 for rectangle, 16 for avoid, 32 for chair; why: docs/design_notes.md and
benchmarks/results/ablation_latent.json), and so are the task-space losses (``SHIPPED_LOSSES``:
the rectangle's TCP reconstruction and plane); ``--latent N`` trains every task with N instead
(give ``--out-dir`` and ``--results`` elsewhere to leave the shipped files alone).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from editmp.coverage import coverage  # noqa: E402
from editmp.demos import generate_demos, load_demos  # noqa: E402
from editmp.directions import latent_directions  # noqa: E402
from editmp.gan import GANConfig  # noqa: E402
from editmp.model import load_model  # noqa: E402
from editmp.train import TASK_LOSSES, train  # noqa: E402
from benchmarks._results import merge_result  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

# Latent dimension of each shipped generator. The paper's 8 reaches Table III's coverage on the
# rectangles only; avoid and chair demonstrations vary in more independent directions (a linear
# fit needs 12 and 16 dimensions for 5 mm), and 15 minutes of training reach the target with 16
# and 32 (benchmarks/ablate_latent.py).
SHIPPED_LATENT = {"rectangle": 8, "avoid": 16, "chair": 32}
# Task-space losses of each shipped generator (GANConfig.w_tcp, w_task). The rectangle's raw success
# needs every waypoint within 2 mm of the drawing plane, which joint-space losses alone miss (12 %
# of 1000 samples kept it; with these, 98.5 %; a one-off measurement).
SHIPPED_LOSSES = {"rectangle": dict(TASK_LOSSES)}  # editmp train's default for a task with invariants
# Tasks trained for a fixed number of steps, without the coverage stop (the last chunk is kept):
# the rectangle's plane and orientation keep improving after its coverage reaches the target
# (fast editing's raw success, one-off runs of benchmarks/compare_edit_models.py not committed:
# 93 % with the model of the 4500-step chunk where coverage was first met and 98 % at 6000 on 100
# scenes; 95 % at 6000 and 97 % at 9000 on 200 scenes).
SHIPPED_STEPS = {"rectangle": 9000}


def run(task: str, joints, out: Path, steps: int, chunk: int, seed: int, threads: int, label: str,
        log: Path | None = None, latent: int = 8, losses: dict | None = None, early_stop: bool = True) -> dict:
    cfg = GANConfig(latent=latent, **(losses or {}))
    curve = []
    best, best_file = None, out.with_name(f".{out.name}.best")
    train_s = 0.0
    done = 0
    ck = out.with_suffix(".ckpt")
    if ck.exists():
        ck.unlink()
    while done < steps:
        target = min(steps, done + chunk)
        r = train(joints, task, out, cfg, steps=target, seed=seed, threads=threads, checkpoint=ck,
                  checkpoint_every=chunk, resume=done > 0,
                  log=log or ROOT / "benchmarks" / "results" / f"train_log_{out.stem}.csv",
                  info={"demos": label})
        train_s += r.seconds
        done = r.steps
        cov = coverage(r.model, joints)
        point = {"steps": done, "train_s": round(train_s, 1), "cov10": cov.shares[0], "cov5": cov.shares[1],
                 "median_mm": round(float(np.median(cov.distance)) * 1e3, 3),
                 "inversion_s": round(cov.seconds, 1)}
        curve.append(point)
        print(task, label, json.dumps(point), flush=True)
        if not early_stop or best is None or (cov.shares[0], cov.shares[1]) > (best["cov10"], best["cov5"]):
            best = point  # the best coverage so far; without the stop, the last chunk
            shutil.copyfile(out, best_file)
        if early_stop and cov.shares[0] >= 0.996 and cov.shares[1] >= 0.90:
            break
    ck.unlink(missing_ok=True)
    os.replace(best_file, out)  # keep the chosen chunk (with the stop: the best coverage; it can get worse late)
    model = load_model(out)
    model.directions = latent_directions(model, n=10000, seed=seed)  # stored with the model
    model.save(out)
    first99 = next((p["train_s"] for p in curve if p["cov10"] >= 0.99), None)
    return {"demos": label, "config": cfg.to_dict(), "seed": seed, "steps": done, "train_s": round(train_s, 1),
            "steps_per_s": round(done / train_s, 2), "curve": curve, "selected_steps": best["steps"],
            "final_cov10": best["cov10"], "final_cov5": best["cov5"], "train_s_to_cov10_99": first99,
            "model": str(out)}


def _positive(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return v


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=["rectangle", "avoid", "chair"])
    ap.add_argument("--steps", type=_positive, default=None,
                    help="steps at most (--stop target) or exactly (--stop none); default: the task's "
                         "SHIPPED_STEPS, else 9000")
    ap.add_argument("--stop", choices=["auto", "target", "none"], default="auto",
                    help="stop at the coverage target, or not (auto: none for SHIPPED_STEPS tasks when "
                         "training the shipped models, else target)")
    ap.add_argument("--chunk", type=_positive, default=1500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--demos", help="train on this file instead of regenerated demonstrations")
    ap.add_argument("--latent", type=_positive, default=None,
                    help="latent dimension for every task (default: SHIPPED_LATENT, per task)")
    ap.add_argument("--out-dir", default=str(ROOT / "editmp" / "data"))
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "shipped.json"))
    args = ap.parse_args(argv)
    res_path = Path(args.results)
    for task in args.tasks:
        t0 = time.perf_counter()
        if args.demos:
            joints, label = load_demos(args.demos).joints, Path(args.demos).name
        else:
            demos, _ = generate_demos(task, 512, "high", seed=args.seed)
            joints, label = demos.joints, f"generate_demos({task!r}, 512, 'high', seed={args.seed})"
        out = Path(args.out_dir) / (f"{task}.pt" if not args.demos else f"{task}_{Path(args.demos).stem}.pt")
        log = res_path.parent / f"train_log_{out.stem}.csv"  # beside the results file
        stop = args.stop if args.stop != "auto" else ("none" if task in SHIPPED_STEPS and not args.demos else "target")
        steps = args.steps if args.steps is not None else SHIPPED_STEPS.get(task, 9000)
        latent = args.latent if args.latent is not None else SHIPPED_LATENT.get(task, 8)
        entry = run(task, joints, out, steps, args.chunk, args.seed, args.threads, label, log=log, latent=latent,
                    losses=SHIPPED_LOSSES.get(task), early_stop=stop == "target")
        entry["stop"] = stop
        entry["wall_s"] = round(time.perf_counter() - t0, 1)
        merge_result(res_path, f"{task}" if not args.demos else f"{task}:{label}", entry)
    print(f"wrote {res_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
