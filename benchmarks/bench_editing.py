"""Benchmark of editing: paper mode against fast mode, side by side, on unseen scenes.

    python benchmarks/bench_editing.py [--n 200] [--tasks rectangle avoid chair] [--threads 1]

For each task, ``--n`` high-variance test scenes (``sample_scene(task, "high", seed=100000 + i)``;
the training demonstrations come from ``generate_demos(..., seed=0)``, whose scene stream never
repeats these) are edited with the shipped model, once with ``mode="paper"`` and once with
``mode="fast"``, alternating per scene so that both see the same machine load. Reported per mode:
editing success (every |e_i| <= eta), raw success (``task.success`` of the edited waypoints,
before any post-processing), median and p95 wall time, mean iterations; and the ratio of the
median times. One-off costs (the latent bank of fast mode) are paid before timing starts and
reported apart. Writes ``benchmarks/results/editing.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from editmp.edit import edit, ensure_directions, latent_bank  # noqa: E402
from editmp.model import load_model  # noqa: E402
from editmp.tasks import get_task  # noqa: E402
from safety import CollisionChecker  # noqa: E402
from benchmarks._results import merge_result  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TARGET_RAW = {"avoid": 0.974, "chair": 0.916, "rectangle": 0.99}


def _stats(rows: list[dict]) -> dict:
    t = np.array([r["seconds"] for r in rows]) * 1e3
    return {"success": float(np.mean([r["success"] for r in rows])),
            "raw_success": float(np.mean([r["raw"] for r in rows])),
            "median_ms": round(float(np.median(t)), 2), "p95_ms": round(float(np.percentile(t, 95)), 2),
            "mean_iterations": round(float(np.mean([r["iterations"] for r in rows])), 1)}


def bench_task(task: str, n: int) -> dict:
    t = get_task(task)
    model = load_model(task)
    t0 = time.perf_counter()
    latent_bank(model)
    bank_s = time.perf_counter() - t0
    ensure_directions(model)
    rows = {"paper": [], "fast": []}
    fails = {"paper": {}, "fast": {}}
    for i in range(n):
        scene = t.sample_scene("high", 100000 + i)
        checker = CollisionChecker(scene)
        order = ("paper", "fast") if i % 2 == 0 else ("fast", "paper")
        for mode in order:
            r = edit(model, scene, mode=mode, checker=checker if mode == "fast" else None)
            rep = t.success(r.waypoints, scene, checker)
            rows[mode].append({"success": r.success, "raw": rep.ok, "seconds": r.seconds, "iterations": r.iterations})
            if not rep.ok:
                key = next(k for k, v in rep.checks.items() if not v)
                fails[mode][key] = fails[mode].get(key, 0) + 1
        if (i + 1) % 20 == 0:
            print(f"{task}: {i + 1}/{n} scenes; fast {_stats(rows['fast'])}; paper {_stats(rows['paper'])}", flush=True)
    out = {"n": n, "bank_seconds": round(bank_s, 2), "paper": _stats(rows["paper"]), "fast": _stats(rows["fast"]),
           "raw_failures": fails, "target_raw_success": TARGET_RAW[task]}
    out["median_ratio_paper_over_fast"] = round(out["paper"]["median_ms"] / out["fast"]["median_ms"], 1)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--tasks", nargs="+", default=["rectangle", "avoid", "chair"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "editing.json"))
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    path = Path(args.results)
    for task in args.tasks:
        res = bench_task(task, args.n)
        res["threads"] = args.threads
        print(task, json.dumps(res), flush=True)
        merge_result(path, task, res)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
