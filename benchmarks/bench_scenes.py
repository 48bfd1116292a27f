"""Scenes from the user's world: params-free scenes, extra boxes, fuzzed scene files.

    python benchmarks/bench_scenes.py [--part params extra fuzz] [--n 200] [--fuzz 10000]

- ``params``: for each task, ``--n`` scenes ``sample_scene(task, "high", 300000 + i)`` planned as
  drawn and with every parameter the geometry gives removed (avoid: all; chair: all but its
  ``clearance``, the crossing height the geometry does not choose; rectangle: none, its w, h, x0, y0
  are the request): certified success of both and the largest difference of their waypoints.
- ``extra``: avoid and chair scenes with 1-5 extra boxes (``extra_boxes``: seeded random sizes and
  poses, rpy included, each kept only where it leaves the scene's plan without them clear by 10 mm
  and clear of the start and the goal, so that a path exists): certified success and every failure's
  type; and ``plan()`` time against the number of extra boxes, 0 to 10, on the same scenes
  (medians; side by side in one run, in turn per scene).
- ``fuzz``: ``--fuzz`` mutated scene files (``mutations``: keys dropped, wrong types, NaN and
  infinities, huge, negative and zero sizes, wrong lengths, cut-off text, boxes over the start or
  the target); each read, validated and, when accepted, planned: the count of untyped exceptions,
  of returned plans that are not certified, and the slowest case.

Writes ``benchmarks/results/scenes.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._results import merge_result  # noqa: E402

KEEP = {"avoid": (), "chair": ("clearance",), "rectangle": ("w", "h", "x0", "y0")}


def strip(scene):
    """The scene without the params its geometry gives."""
    from editmp import Scene

    d = scene.to_dict()
    d["params"] = {k: v for k, v in d["params"].items() if k in KEEP[scene.task]}
    return Scene.from_dict(d)


def mutations(d: dict, rng: np.random.Generator, n: int) -> list[str]:
    """``n`` seeded mutations of a scene's JSON object, each as JSON text (see the module docstring)."""
    keys = list(d)
    bad = [None, "x", [], {}, float("nan"), float("inf"), -1e300, 1e300, 0, -1, [1, 2], [1, 2, 3, 4, 5, 6, 7], True]
    out = []
    for _ in range(n):
        m = json.loads(json.dumps(d))
        kind = int(rng.integers(9))
        if kind == 0:
            m.pop(keys[int(rng.integers(len(keys)))], None)
        elif kind == 1:
            m[keys[int(rng.integers(len(keys)))]] = bad[int(rng.integers(len(bad)))]
        elif kind == 2 and m.get("obstacles"):
            ob = m["obstacles"][int(rng.integers(len(m["obstacles"])))]
            ob[["center", "size", "rpy", "name"][int(rng.integers(4))]] = bad[int(rng.integers(len(bad)))]
        elif kind == 3 and m.get("obstacles"):
            ob = m["obstacles"][int(rng.integers(len(m["obstacles"])))]
            ob["size"] = [float(rng.choice([0.0, -0.05, 50.0, 1e-9]))] * 3
        elif kind == 4 and m.get("params"):
            k = list(m["params"])[int(rng.integers(len(m["params"])))]
            m["params"][k] = bad[int(rng.integers(len(bad)))]
        elif kind == 5:
            m["start"] = list(rng.uniform(-7, 7, int(rng.integers(4, 8))))
        elif kind == 6:  # a box over the target or the avoid start's TCP
            at = m["target"] if rng.uniform() < 0.5 else [-0.3, -0.08, 0.02]
            m.setdefault("obstacles", []).append({"name": "extra", "center": at, "size": [0.05, 0.05, 0.05]})
        elif kind == 7 and m.get("params"):  # a parameter dropped (derived, or a required request)
            m["params"].pop(list(m["params"])[int(rng.integers(len(m["params"])))])
        text = json.dumps(m, allow_nan=True)
        if kind == 8:  # cut-off text
            text = text[: int(rng.integers(1, len(text)))]
        out.append(text)
    return out


def extra_boxes(scene, plan, rng: np.random.Generator, count: int, tries: int = 400):
    """``count`` boxes (8-60 mm, any pose) in the cell that keep ``plan``'s samples, its start and
    goal 10 mm clear (a path exists), or fewer where ``tries`` draws do not find them."""
    from editmp import Box, Scene
    from safety import CollisionChecker

    boxes, q = [], np.asarray(plan.trajectory.q)[::4]
    for _ in range(tries):
        if len(boxes) >= count:
            break
        size = rng.uniform(0.008, 0.06, 3)
        c = np.array([rng.uniform(-0.7, -0.15), rng.uniform(-0.3, 0.3), size[2] / 2])
        b = Box(f"extra{len(boxes)}", c, size, [0.0, 0.0, rng.uniform(-np.pi, np.pi)] if rng.uniform() < 0.7
                else rng.uniform(-0.4, 0.4, 3))
        ch = CollisionChecker(tool=scene.tool, boxes=[b], table=False, self_collision=False)
        if np.min(ch.min_clearance_batch(q, cap=0.01)) >= 0.01:
            boxes.append(b)
    return Scene(scene.task, scene.start, scene.target, scene.obstacles + tuple(boxes), scene.tool, scene.params)


def part_params(n: int) -> dict:
    import editmp
    from safety import EditMPError
    from tqdm import tqdm

    out = {}
    for task in ("avoid", "chair", "rectangle"):
        ok = [0, 0]
        diff = []
        for i in tqdm(range(n), desc=f"params {task}", disable=None):
            sc = editmp.sample_scene(task, "high", 300000 + i)
            got = []
            for j, s in enumerate((sc, strip(sc))):
                try:
                    p = editmp.plan(s)
                    ok[j] += 1
                    got.append(p.waypoints)
                except EditMPError:
                    got.append(None)
            if got[0] is not None and got[1] is not None:
                diff.append(float(np.abs(got[0] - got[1]).max()))
        out[task] = {"n": n, "certified_with_params": ok[0] / n, "certified_without": ok[1] / n,
                     "max_waypoint_difference_rad": max(diff) if diff else None,
                     "params_dropped": {"avoid": "all (W, L, gap, x_G, y_G, B_T, B_W, B_yc)",
                                        "chair": "W_s, L_s, cx, cy, h, k, cross (clearance kept)",
                                        "rectangle": "none: w, h, x0, y0 are the request"}[task]}
        print(task, out[task], flush=True)
    return out


def part_extra(n: int) -> dict:
    import editmp
    from safety import EditMPError
    from tqdm import tqdm

    rng = np.random.default_rng(0)
    out = {}
    for task in ("avoid", "chair"):
        ok, fails, times = 0, Counter(), {k: [] for k in (0, 1, 3, 5, 10)}
        total, placed = 0, []
        for i in tqdm(range(n), desc=f"extra {task}", disable=None):
            sc = editmp.sample_scene(task, "high", 300000 + i)
            base = editmp.plan(sc)
            k = int(rng.integers(1, 6))
            sc2 = extra_boxes(sc, base, rng, k)
            placed.append(len(sc2.obstacles) - len(sc.obstacles))
            total += 1
            try:
                p = editmp.plan(sc2)
                ok += 1
                assert p.certificate.ok
            except EditMPError as e:
                fails[f"{type(e).__name__}: {getattr(e, 'stage', '')}"] += 1
            if i < max(20, n // 5):  # time against the number of extra boxes, in turn per scene
                for c in times:
                    s = extra_boxes(sc, base, np.random.default_rng(i), c) if c else sc
                    t0 = time.perf_counter()
                    try:
                        editmp.plan(s)
                        times[c].append(time.perf_counter() - t0)
                    except EditMPError:
                        pass
        med = {c: round(float(np.median(v)) * 1e3, 1) for c, v in times.items() if v}
        out[task] = {"n": total, "extra_boxes_placed_mean": float(np.mean(placed)), "certified_success": ok / total,
                     "failures": dict(fails), "plan_median_ms_by_extra_boxes": med,
                     "ratio_5_to_0": round(med[5] / med[0], 3) if 5 in med and 0 in med else None,
                     "timed_scenes": len(times[0])}
        print(task, out[task], flush=True)
    return out


def part_fuzz(n: int) -> dict:
    import editmp
    from editmp import Scene
    from editmp.tasks import get_task
    from safety import EditMPError
    from tqdm import tqdm

    rng = np.random.default_rng(1)
    bases = [editmp.sample_scene(t, "high", seed=s).to_dict() for t in ("avoid", "chair", "rectangle") for s in range(5)]
    per = int(np.ceil(n / len(bases)))
    counts, untyped, uncertified, slowest = Counter(), [], 0, (0.0, "")
    cases = [t for d in bases for t in mutations(d, rng, per)][:n]
    for text in tqdm(cases, desc="fuzz", disable=None):
        t0 = time.perf_counter()
        try:
            sc = Scene.from_json(text)
            get_task(sc.task).ve(sc)
        except EditMPError as e:
            counts[f"rejected: {type(e).__name__}"] += 1
            continue
        except Exception as e:  # noqa: BLE001 - what this benchmark counts
            untyped.append(f"{type(e).__name__}: {str(e)[:100]}")
            continue
        try:
            p = editmp.plan(sc)
            counts["planned"] += 1
            uncertified += not p.certificate.ok
        except EditMPError as e:
            counts[f"plan failed: {type(e).__name__}"] += 1
        except Exception as e:  # noqa: BLE001
            untyped.append(f"plan {type(e).__name__}: {str(e)[:100]}")
        dt = time.perf_counter() - t0
        if dt > slowest[0]:
            slowest = (dt, text[:120])
    out = {"n": len(cases), "outcomes": dict(counts), "untyped": len(untyped), "untyped_examples": untyped[:10],
           "uncertified_plans": uncertified, "slowest_s": round(slowest[0], 2), "slowest_case": slowest[1]}
    print("fuzz", out, flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", nargs="+", default=["params", "extra", "fuzz"], choices=["params", "extra", "fuzz"])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--fuzz", type=int, default=10000)
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "scenes.json"))
    args = ap.parse_args(argv)
    import subprocess

    import torch

    torch.set_num_threads(1)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    head = {"commit": commit, "date": time.strftime("%Y-%m-%d")}
    try:
        for part in args.part:
            res = {"params": lambda: part_params(args.n), "extra": lambda: part_extra(args.n),
                   "fuzz": lambda: part_fuzz(args.fuzz)}[part]()
            merge_result(args.results, part, {**head, **res})
    except KeyboardInterrupt:
        print("interrupted: the part under way is not written", file=sys.stderr)
        return 130
    print(f"wrote {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
