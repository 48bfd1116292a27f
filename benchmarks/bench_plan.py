"""Benchmark of ``plan()``: certified success and stage timings on unseen high-variance scenes.

    python benchmarks/bench_plan.py [--n 200] [--tasks rectangle avoid chair] [--controller cb3]

For each task, ``--n`` scenes ``sample_scene(task, "high", seed=300000 + i)`` (not the training
scenes) are planned with the shipped model and default settings. Reported: the share of scenes
with a certified plan, the failures by stage, median and p95 wall time of each stage and of the
whole, how often the NLP had to move the waypoints (status "solved" against "already_clear") and by
how much (largest joint change, largest TCP displacement of a waypoint). One-off costs (loading the
model, the latent bank, building the NLP) are paid on a warm-up scene before timing starts.
Writes ``benchmarks/results/plan.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import editmp  # noqa: E402
from editmp.model import example_scene_path  # noqa: E402
from editmp.plan import PlanConfig, PlanningError, plan  # noqa: E402
from safety import EditMPError  # noqa: E402
from benchmarks._results import merge_result  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("check", "edit", "nudge", "time_law", "certify", "total")
TARGET = {"avoid": 0.99, "chair": 0.97, "rectangle": 0.99}


def _q(v):
    v = np.asarray(v) * 1e3
    return {"median_ms": round(float(np.median(v)), 1), "p95_ms": round(float(np.percentile(v, 95)), 1)} if len(v) else {}


def bench_task(task: str, n: int, controller: str) -> dict:
    cfg = PlanConfig(controller=controller)
    t0 = time.perf_counter()
    plan(editmp.Scene.from_json(example_scene_path(task)), config=cfg)
    warm = time.perf_counter() - t0
    times = {k: [] for k in STAGES}
    fails, reasons = Counter(), Counter()
    moved_j, moved_t, statuses, clear, dur = [], [], Counter(), [], []
    retried = 0
    for i in range(n):
        scene = editmp.sample_scene(task, "high", 300000 + i)
        t1 = time.perf_counter()
        try:
            p = plan(scene, config=cfg)
        except PlanningError as e:
            fails[e.stage] += 1
            reasons[f"{e.stage}: {e.reason[:80]}"] += 1
            if "nudge" in e.partial:
                statuses[e.partial["nudge"].status] += 1
            continue
        except EditMPError as e:
            fails[type(e).__name__] += 1
            reasons[f"{type(e).__name__}: {str(e)[:80]}"] += 1
            continue
        wall = time.perf_counter() - t1
        for k in STAGES:
            times[k].append(p.timings[k] if k != "total" else wall)
        statuses[p.nudge.status] += 1
        if p.nudge.status == "solved":
            moved_j.append(p.nudge.moved_joint)
            moved_t.append(p.nudge.moved_tcp)
        clear.append(p.certificate.min_clearance)
        retried += p.attempts > 1
        dur.append(p.trajectory.duration)
        if (i + 1) % 50 == 0:
            print(f"{task}: {i + 1}/{n}, certified {len(clear)}", flush=True)
    ok = len(clear)
    return {
        "n": n, "controller": controller, "certified_success": ok / n, "target": TARGET[task],
        "failures_by_stage": dict(fails), "top_failure_reasons": dict(reasons.most_common(6)),
        "stage_times": {k: _q(v) for k, v in times.items()},
        "nudge_status": dict(statuses),
        "nudge_moved_share_of_certified": round(len(moved_j) / max(ok, 1), 3),
        "nudge_moved_joint_rad": {"median": float(np.median(moved_j)), "max": float(np.max(moved_j))} if moved_j else {},
        "nudge_moved_tcp_mm": {"median": float(np.median(moved_t) * 1e3), "max": float(np.max(moved_t) * 1e3)}
        if moved_t else {},
        "certified_on_second_attempt": retried,
        "min_certified_clearance_mm": round(float(np.min(clear)) * 1e3, 2) if clear else None,
        "duration_s": {"median": round(float(np.median(dur)), 3)} if dur else {},
        "warmup_s": round(warm, 2),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--tasks", nargs="+", default=["rectangle", "avoid", "chair"])
    ap.add_argument("--controller", default="cb3", choices=["cb3", "e-series"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "plan.json"))
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    path = Path(args.results)
    for task in args.tasks:
        res = bench_task(task, args.n, args.controller)
        print(task, json.dumps(res), flush=True)
        merge_result(path, f"{task}:{args.controller}", res)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
