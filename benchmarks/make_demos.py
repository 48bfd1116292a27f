"""Make the full-size demonstration sets and verify them independently.

    python benchmarks/make_demos.py [-n 512] [--seed 0] [--data out/demos] [--tasks rectangle avoid chair]

For each task and variance: generate ``n`` demonstrations (``editmp.generate_demos``), then check
every one again with a fresh collision checker: the certified path check (margin 0), a dense
re-check (40 samples per segment, exact fcl distances), joint limits and the task's success;
count duplicates (no two demonstrations may be equal); for ``chair``, the share of scenes whose
straight joint-space path from home to the goal hits a link other than the tool (TASKS.md asks
for at least a third). Writes the sets to ``--data`` (not committed: regenerate them with this
script), pictures and ``demos.json`` to ``benchmarks/results/``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from editmp.demos import generate_demos  # noqa: E402
from editmp.plotting import plot_demos  # noqa: E402
from editmp.tasks import dense_path, get_task  # noqa: E402
from safety import CollisionChecker  # noqa: E402
from safety.scene import atomic_write_text  # noqa: E402

RESULTS = Path(__file__).parent / "results"


def verify(task_name: str, demos) -> dict:
    task = get_task(task_name)
    n_ok_path = n_ok_dense = n_ok_success = 0
    min_bound, min_dense = np.inf, np.inf
    for tau, scene in zip(demos.joints, demos.scenes):
        cc = CollisionChecker(scene)
        r = cc.check_path(tau, margin=0.0)
        n_ok_path += r.ok
        min_bound = min(min_bound, r.clearance_bound)
        d = cc.min_clearance_batch(dense_path(tau, 40)).min()
        min_dense = min(min_dense, d)
        n_ok_dense += d > 0
        n_ok_success += task.success(tau, scene, cc).ok
    flat = demos.joints.reshape(len(demos), -1)
    dists = np.sqrt(((flat[:, None, :] - flat[None, :, :]) ** 2).sum(-1))
    np.fill_diagonal(dists, np.inf)
    err = np.abs(np.array([task.edit_error(t, s) for t, s in zip(demos.joints, demos.scenes)]))
    return {
        "n": len(demos),
        "certified_path_ok": int(n_ok_path),
        "dense_recheck_ok": int(n_ok_dense),
        "success_ok": int(n_ok_success),
        "min_certified_clearance_m": float(min_bound),
        "min_dense_clearance_m": float(min_dense),
        "duplicates": int((dists < 1e-9).sum() // 2),
        "min_distance_between_demos_rad": float(dists.min()),
        "edit_error_max_m": float(err.max()),
        "edit_error_within_eta": float((err.max(1) <= 0.005).mean()),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=512)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data", default="out/demos")
    ap.add_argument("--tasks", nargs="+", default=["rectangle", "avoid", "chair"])
    ap.add_argument("--variances", nargs="+", default=["high", "low"])
    args = ap.parse_args(argv)
    out_json = RESULTS / "demos.json"
    results = json.loads(out_json.read_text()) if out_json.is_file() else {}
    for task_name in args.tasks:
        for variance in args.variances:
            t0 = time.perf_counter()
            demos, stats = generate_demos(task_name, args.n, variance, args.seed, progress=True)
            path = demos.save(Path(args.data) / f"{task_name}_{variance}.npz")
            entry = {
                "seed": args.seed,
                "file": str(path),
                "generation_s": round(stats.seconds, 2),
                "demos_per_s": round(stats.demos_per_second, 2),
                "scenes_drawn": stats.attempts,
                "rejected": stats.rejected,
            }
            entry.update(verify(task_name, demos))
            task = get_task(task_name)
            if task_name == "chair":
                entry["straight_path_blocked_share"] = float(np.mean([task.straight_path_blocked(s) for s in demos.scenes]))
                entry["planner_made_share"] = float(np.mean([s.params.get("planner", 0) for s in demos.scenes]))
            entry["wall_s"] = round(time.perf_counter() - t0, 1)
            results[f"{task_name}/{variance}"] = entry
            plot_demos(demos.joints, demos.scenes, RESULTS / f"demos_{task_name}_{variance}.png",
                       title=f"{task_name} ({variance} variance)")
            print(task_name, variance, json.dumps(entry, indent=1))
            atomic_write_text(out_json, json.dumps(results, indent=1) + "\n")
    print(f"wrote {out_json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
