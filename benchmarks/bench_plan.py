"""Benchmark of ``plan()``: certified success, what the executed motion does, stage timings.

    python benchmarks/bench_plan.py [--n 200] [--tasks rectangle avoid chair] [--controller cb3]
    python benchmarks/bench_plan.py --against HEAD~1 [--n 200]      # this tree and another commit, side by side
    python benchmarks/bench_plan.py --trust 1,10 --results benchmarks/results/plan_trust.json   # no trust region

For each task, ``--n`` scenes ``sample_scene(task, "high", seed=300000 + i)`` (not the training
scenes) are planned with the shipped model and default settings, each in a worker process (one
per side). With ``--against REV`` a git worktree of REV is made and both sides plan every scene,
alternating which goes first, so that their timings are measured side by side on one machine.

Reported per side and task: the share of scenes with a certified plan and the failures by stage;
what the executed trajectory does, judged apart from the project (``benchmarks/executed.py``: DH
kinematics and the scene's own numbers; the worst sample of each plan, then the median and the max
over the plans); the nudge (its status, the largest TCP move of a waypoint: median, p95, max, and
the share of plans below the trust region); median and p95 wall time of each stage and of the
whole, the motion's duration. With two sides also the ratio of the median ``plan()`` times. One-off
costs (loading the model, the latent bank, building the NLP) are paid on a warm-up scene first.
Writes ``benchmarks/results/plan.json`` (key ``task:controller``; with ``--against``, ``ab`` too).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._results import merge_result  # noqa: E402
from benchmarks.executed import figures  # noqa: E402

STAGES = ("check", "edit", "nudge", "time_law", "certify", "total")
TARGET = {"avoid": 0.99, "chair": 0.97, "rectangle": 0.99}
SEED0 = 300000


# ----------------------------------------------------------------------------- the worker (either tree)

def worker(tree: str, controller: str, threads: int, trust: str = "") -> int:
    """Plan scenes named on stdin ("task seed" per line, "warm task" to warm up), one JSON line out each."""
    sys.path.insert(0, tree)
    # this script's own imports (benchmarks._results) loaded this checkout's ``safety``: drop the
    # project's modules so that every package of the side comes from its own tree
    for name in [m for m in sys.modules if m.split(".")[0] in ("safety", "postproc", "editmp")]:
        del sys.modules[name]
    # the answers get their own copy of stdout; whatever a library prints (C level too) goes to stderr
    answers = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    import torch

    torch.set_num_threads(threads)
    import editmp
    from editmp.plan import PlanConfig, PlanningError, plan
    from safety import EditMPError

    extra = {}
    if trust:  # "tcp,joint": the trust region [m], [rad] (only for a tree whose PlanConfig has it)
        extra = dict(zip(("trust_tcp", "trust_joint"), map(float, trust.split(","))))
    cfg = PlanConfig(controller=controller, **extra)
    import postproc
    import safety

    where = [editmp.__file__, postproc.__file__, safety.__file__]
    if not all(Path(w).resolve().is_relative_to(Path(tree).resolve()) for w in where):
        raise RuntimeError(f"a side's packages come from another tree than {tree}: {where}")
    print(json.dumps({"ready": editmp.__file__}), file=answers, flush=True)
    for line in sys.stdin:
        task, seed = line.split()
        scene = editmp.sample_scene(task, "high", int(seed) if seed != "warm" else SEED0 - 1)
        t0 = time.perf_counter()
        try:
            p = plan(scene, config=cfg)
        except PlanningError as e:
            out = {"ok": False, "stage": e.stage, "reason": e.reason[:160]}
        except EditMPError as e:
            out = {"ok": False, "stage": type(e).__name__, "reason": str(e)[:160]}
        except Exception as e:  # a bug, not an expected failure: counted and named, the run goes on
            out = {"ok": False, "stage": f"error {type(e).__name__}", "reason": str(e)[:160]}
        else:
            wall = time.perf_counter() - t0
            move = getattr(p, "nudge_move", None)
            out = {"ok": True, "wall": wall, "timings": {k: p.timings.get(k) for k in STAGES[:-1]},
                   "q": np.round(p.trajectory.q, 12).tolist(), "duration": p.trajectory.duration,
                   "nudge": p.nudge.status, "nudge_move": float(p.nudge.moved_tcp if move is None else move),
                   "nudge_joint": float(p.nudge.moved_joint),
                   "attempts": p.attempts, "clearance": p.certificate.min_clearance,
                   "trust": getattr(p.config, "trust_tcp", None)}
        out["scene"] = scene.to_dict()
        print(json.dumps(out), file=answers, flush=True)
    return 0


# ----------------------------------------------------------------------------- the driver

class _Side:
    def __init__(self, name: str, tree: Path, controller: str, threads: int, trust: str = ""):
        self.name = name
        env = dict(os.environ, PYTHONPATH=str(tree))
        env.setdefault("OMP_NUM_THREADS", str(threads))  # numpy's BLAS on as many threads as torch
        self.proc = subprocess.Popen([sys.executable, __file__, "--worker", str(tree), "--controller", controller,
                                      "--threads", str(threads), "--trust", trust], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, env=env, cwd=str(tree))
        self.where = json.loads(self.proc.stdout.readline())["ready"]

    def ask(self, task: str, seed) -> dict:
        self.proc.stdin.write(f"{task} {seed}\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def close(self):
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


def _q(v, scale=1e3, nd=1):
    v = np.asarray([x for x in v if x is not None], float) * scale
    return {"median": round(float(np.median(v)), nd), "p95": round(float(np.percentile(v, 95)), nd)} if len(v) else {}


def summarise(task: str, rows: list[dict]) -> dict:
    n = len(rows)
    ok = [r for r in rows if r["ok"]]
    fails = Counter(r["stage"] for r in rows if not r["ok"])
    reasons = Counter(f"{r['stage']}: {r['reason'][:90]}" for r in rows if not r["ok"])
    figs = [figures(r["scene"], np.asarray(r["q"])) for r in ok]
    path = {}
    for k in (figs[0] if figs else {}):
        v = np.array([f[k] for f in figs])
        path[k] = {"median": float(f"{np.median(v):.4g}"), "max": float(f"{v.max():.4g}")}
    moves = np.array([r["nudge_move"] for r in ok]) * 1e3
    jmoves = np.array([r.get("nudge_joint", np.nan) for r in ok])
    trust = ok[0]["trust"] if ok and ok[0]["trust"] else None
    out = {
        "n": n, "certified_success": len(ok) / max(n, 1), "target": TARGET[task],
        "failures_by_stage": dict(fails), "top_failure_reasons": dict(reasons.most_common(6)),
        "executed_path_worst_sample": path,
        "nudge_status": dict(Counter(r["nudge"] for r in ok)),
        "nudge_move_mm": ({"median": round(float(np.median(moves)), 2), "p95": round(float(np.percentile(moves, 95)), 2),
                           "max": round(float(moves.max()), 2)} if len(moves) else {}),
        "nudge_joint_rad": ({"median": round(float(np.median(jmoves)), 3), "p95": round(float(np.percentile(jmoves, 95)), 3),
                             "max": round(float(jmoves.max()), 3)} if len(jmoves) else {}),
        "certified_on_a_later_attempt": sum(r["attempts"] > 1 for r in ok),
        "stage_times_ms": {k: _q([r["timings"][k] for r in ok]) for k in STAGES[:-1]},
        "plan_ms": _q([r["wall"] for r in ok]),
        "duration_s": _q([r["duration"] for r in ok], 1.0, 3),
        "min_certified_clearance_mm": round(min(r["clearance"] for r in ok) * 1e3, 2) if ok else None,
    }
    if trust:
        out["trust_tcp_mm"] = trust * 1e3
        out["nudge_below_trust_share"] = round(float(np.mean(moves < trust * 1e3 - 1e-6)), 4)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--tasks", nargs="+", default=["rectangle", "avoid", "chair"])
    ap.add_argument("--controller", default="cb3", choices=["cb3", "e-series"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--against", default=None, help="a git revision to plan the same scenes with, side by side")
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "plan.json"))
    ap.add_argument("--trust", default="", help="trust region 'TCP_M,JOINT_RAD' for this tree's plans "
                                                "(default: PlanConfig's)")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return worker(args.worker, args.controller, args.threads, args.trust)
    from tqdm import tqdm

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    tmp = None
    sides = [_Side("this", ROOT, args.controller, args.threads, args.trust)]
    try:
        if args.against:
            tmp = tempfile.mkdtemp(prefix="editmp-ab-")
            subprocess.run(["git", "worktree", "add", "--detach", tmp, args.against], cwd=ROOT, check=True,
                           capture_output=True)
            sides.append(_Side(args.against, Path(tmp), args.controller, args.threads))
        for s in sides:
            print(f"side {s.name}: {s.where}", flush=True)
        path = Path(args.results)
        for task in args.tasks:
            rows = {s.name: [] for s in sides}
            for s in sides:
                s.ask(task, "warm")
            for i in tqdm(range(args.n), desc=task, disable=None):
                order = sides if i % 2 == 0 else sides[::-1]  # alternate which side goes first
                for s in order:
                    rows[s.name].append(s.ask(task, SEED0 + i))
            res = {s.name: summarise(task, rows[s.name]) for s in sides}
            head = {"commit": commit, "date": time.strftime("%Y-%m-%d"), "controller": args.controller,
                    "host": os.uname().nodename, **({"trust": args.trust} if args.trust else {})}
            merge_result(path, f"{task}:{args.controller}", {**head, **res["this"]})
            if args.against:
                a, b = res["this"]["plan_ms"], res[args.against]["plan_ms"]
                ab = {**head, "against": args.against, "this": res["this"], "before": res[args.against],
                      "plan_median_ratio": round(a["median"] / b["median"], 3) if a and b else None}
                merge_result(path, f"ab:{task}:{args.controller}", ab)
                print(task, "plan() median this / before:", ab["plan_median_ratio"], flush=True)
            print(task, json.dumps(res), flush=True)
        print(f"wrote {path}")
    except KeyboardInterrupt:
        print("interrupted: nothing written for the task under way", file=sys.stderr)
        return 130
    finally:
        for s in sides:
            try:
                s.close()
            except Exception:  # a worker that died already
                s.proc.kill()
        if tmp:
            subprocess.run(["git", "worktree", "remove", "--force", tmp], cwd=ROOT, capture_output=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
