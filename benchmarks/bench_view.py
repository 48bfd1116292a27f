"""Benchmark of the 3D view: the size and write time of a plan's HTML page, per task.

    python benchmarks/bench_view.py [--n 5] [--repeat 3] [--results benchmarks/results/view.json]

Per task: the shipped example scene (what ``editmp plan TASK -o out`` plans) and ``n - 1`` sampled
high-variance scenes (seeds 9000 on), each planned once; each plan's page is written ``repeat``
times in this one process and the median kept ("warm": meshcat imported, the visual meshes
loaded). The first write of the run, right after the first plan, is reported apart ("first in a
process": it imports meshcat and loads the UR5's visual meshes, once per process). Sizes in MB
(10^6 bytes); what the motion adds is the size less that of the same plan's page cut to its first
two samples, per second of motion; the shipped scene's page is also written for the e-Series
(500 Hz). Targets: a ~3 s motion's page <= 5 MB, written in <= 1 s
after the plan (warm).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._results import merge_result

SEED0 = 9000


def _stats(x) -> dict:
    x = np.asarray(x, float)
    return {"median": round(float(np.median(x)), 4), "max": round(float(x.max()), 4)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5, help="plans per task (the shipped example and n - 1 sampled)")
    ap.add_argument("--repeat", type=int, default=3, help="writes per plan (median kept)")
    ap.add_argument("--tasks", nargs="+", default=["chair", "avoid", "rectangle"])
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "view.json"))
    args = ap.parse_args(argv)
    from tqdm import tqdm

    import editmp
    from editmp.model import example_scene_path
    from editmp.view import PlanView

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    head = {"commit": commit, "date": time.strftime("%Y-%m-%d"), "host": os.uname().nodename}
    out = Path(tempfile.mkdtemp(prefix="editmp-view-"))
    first = None
    try:
        for task in args.tasks:
            scenes = [editmp.Scene.from_json(example_scene_path(task))]
            scenes += [editmp.sample_scene(task, "high", SEED0 + i) for i in range(args.n - 1)]
            rows = []
            for k, scene in enumerate(tqdm(scenes, desc=task, disable=None)):
                try:
                    p = editmp.plan(scene)
                except editmp.EditMPError as e:  # a sampled scene that does not plan: named, not counted
                    print(f"{task} scene {k}: not planned ({e})", file=sys.stderr)
                    continue
                times = []
                for r in range(args.repeat + (1 if first is None else 0)):
                    t0 = time.perf_counter()
                    path = p.to_html(out / f"{task}_{k}.html")
                    dt = time.perf_counter() - t0
                    if first is None:  # the run's first write: meshcat's import and the meshes' loading
                        first = {"task": task, "write_s": round(dt, 4)}
                        continue
                    times.append(dt)
                row = {"shipped": k == 0, "duration_s": p.trajectory.duration, "samples": p.trajectory.n_samples,
                       "size_mb": path.stat().st_size / 1e6, "write_s": float(np.median(times))}
                # what the motion adds: the page of the same plan cut to its first two samples
                tr = p.trajectory
                still = PlanView(p.scene, tr.t[:2], tr.q[:2], tr.controller, p.waypoints,
                                 p.certificate.figures()).write_html(out / "still.html")
                row["size_mb_without_motion"] = still.stat().st_size / 1e6
                if k == 0:  # the same path timed for the e-Series (500 Hz: four times the samples)
                    e = p.for_controller("e-series")
                    row["e_series"] = {"samples": e.trajectory.n_samples, "duration_s": e.trajectory.duration,
                                       "size_mb": e.to_html(out / "e.html").stat().st_size / 1e6}
                rows.append(row)
            if not rows:
                continue
            size = [r["size_mb"] for r in rows]
            dur = [r["duration_s"] for r in rows]
            motion = np.array(size) - np.array([r["size_mb_without_motion"] for r in rows])
            shipped = rows[0] if rows[0]["shipped"] else None
            res = {**head, "n": len(rows), "repeat": args.repeat,
                   "shipped": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in shipped.items()
                               if k != "shipped"} if shipped else None,
                   "duration_s": _stats(dur), "size_mb": _stats(size),
                   "size_mb_without_motion": _stats([r["size_mb_without_motion"] for r in rows]),
                   "motion_mb_per_s": _stats(motion / np.array(dur)),
                   "write_s_warm": _stats([r["write_s"] for r in rows]),
                   "targets": {"size_mb": 5.0, "write_s": 1.0}}
            merge_result(args.results, task, res)
            print(task, json.dumps(res), flush=True)
        if first is not None:
            merge_result(args.results, "first_write_in_process", {**head, **first})
            print("first write in a process:", json.dumps(first))
        print(f"wrote {args.results}")
    except KeyboardInterrupt:
        print("interrupted: nothing written for the task under way", file=sys.stderr)
        return 130
    finally:
        for f in out.glob("*"):
            f.unlink()
        out.rmdir()
    return 0


if __name__ == "__main__":
    sys.exit(main())
