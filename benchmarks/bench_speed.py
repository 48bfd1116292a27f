"""Speed of EditMP from the first call on: this checkout against another revision, side by side.

    python benchmarks/bench_speed.py --against 7408ac1            # cold start, warm plan(), min_clearance
    python benchmarks/bench_speed.py --against HEAD~1 --n 40 --cold 7 --tasks avoid chair

Both trees run in one run, alternately (which goes first alternates too), so that the ratios hold
on a shared, noisy machine; the other revision is checked out in a temporary git worktree.

1. **Cold start** (``--cold`` rounds per side): ``python -m editmp plan avoid -o DIR`` as a new
   process, wall time to its exit (the files written). This tree runs with its on-disk cache
   (:mod:`safety.cache`) in a folder of its own: the first round starts from an empty cache
   ("first on a machine"), the later ones find it filled ("a later process"). Then, per task, the
   first ``plan()`` in a new interpreter after ``import editmp`` (the scene drawn before the clock
   starts), and the median of 5 warm plans after it in the same process: their ratio.
3. **Warm** ``plan()``: ``--n`` unseen scenes per task in one worker process per side (those of
   ``bench_plan.py``), one thread; per stage and in all, median and p95 [ms]; with the certified
   success and the executed path's figures (``benchmarks/executed.py``), which must not change.
4. ``min_clearance`` of one configuration against 5 boxes and the table (chair demonstrations,
   as ``bench_world.py`` measures it): median [us].
5. **Parts** (``parts``): the chair clearance NLP's build in a new process (both trees); in this
   tree the generator's GELU against its erf form (the rational erf) and scipy's erf, on 1056 x 128
   values, its decode of 132 codes with numpy's BLAS on one
   thread against the process's default, and the certificate of 8 chair plans with the heap
   padded (``import editmp``'s default) against ``EDITMP_HEAP_PAD=0``.

Writes ``benchmarks/results/speed.json``: key ``against:REV`` (this side, the other, their ratios;
commit, date, host), and ``parts:against:REV`` for 5.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._results import merge_result  # noqa: E402
from benchmarks.bench_plan import SEED0, STAGES, _Side, summarise  # noqa: E402

FIRST_PLAN = """
import json, sys, time
import numpy as np
t0 = time.perf_counter()
import editmp
t1 = time.perf_counter()
task = sys.argv[1]
scene = editmp.sample_scene(task, "high", 300000)
t2 = time.perf_counter()
p = editmp.plan(scene)
t3 = time.perf_counter()
for i in range(1, 6):  # other scenes first: what a process has done before its next plan
    editmp.plan(editmp.sample_scene(task, "high", 300000 + i))
warm = []
for _ in range(3):  # the same scene again, warm (plan() is deterministic: the same work)
    a = time.perf_counter()
    editmp.plan(scene)
    warm.append(time.perf_counter() - a)
print(json.dumps({"import": t1 - t0, "first": t3 - t2, "warm": float(np.median(warm)),
                  "stages": {k: v for k, v in p.timings.items()}}))
"""

MIN_CLEARANCE = """
import json, time
import numpy as np
from editmp import generate_demos
from safety import CollisionChecker
demos, _ = generate_demos("chair", 20, "high", seed=11, progress=False)
cfgs = [(CollisionChecker(s), q) for tau, s in zip(demos.joints, demos.scenes) for q in tau[::2]]
meds = []
for _ in range(3):
    times = []
    for cc, q in cfgs:
        best = 1e9
        for _ in range(5):
            t0 = time.perf_counter(); cc.min_clearance(q); best = min(best, time.perf_counter() - t0)
        times.append(best)
    meds.append(np.median(times))
print(json.dumps({"us": float(np.median(meds) * 1e6), "boxes": len(demos.scenes[0].obstacles), "configs": len(cfgs)}))
"""

NLP_BUILD = """
import json, time
from dataclasses import replace
import editmp
from editmp.tasks import get_task
from postproc.nlp import build_clearance_nlp
scene = editmp.sample_scene("chair", "high", 300000)
task = get_task("chair")
spec = replace(task.nudge_spec(scene), tcp_tolerance=0.05, joint_tolerance=0.6)  # what plan() builds for
t0 = time.perf_counter()
build_clearance_nlp(len(scene.obstacles), scene.tool, spec, n_waypoints=task.transit_length())
print(json.dumps({"s": time.perf_counter() - t0}))
"""

CERTIFY = """
import json, time
import numpy as np
import editmp
from safety import CollisionChecker, certify
plans = [editmp.plan(editmp.sample_scene("chair", "high", 300000 + i)) for i in range(8)]
ts = []
for p in plans:
    tr, cc = p.trajectory, CollisionChecker(p.scene)
    best = 1e9
    for _ in range(3):
        cc._path_cache.clear()
        t0 = time.perf_counter()
        certify(tr.t, tr.q, tr.limits, cc, margin=p.margin, dt=tr.dt, start=p.scene.start, goal=p.waypoints[-1],
                path=p.path.path, s=tr.s, task_checks=p.path.check)
        best = min(best, time.perf_counter() - t0)
    ts.append(best)
print(json.dumps({"ms": float(np.median(ts) * 1e3)}))
"""

IN_PROCESS = """
import json, time
import numpy as np
from scipy.special import erf
import editmp
from editmp.edit import _one_blas_thread
from editmp.infer import erf32, gelu

def best(f, n=30):
    f()
    return min(_t(f) for _ in range(n))

def _t(f):
    t0 = time.perf_counter(); f(); return time.perf_counter() - t0

x = np.random.default_rng(0).standard_normal((1056, 128)).astype(np.float32)
m = editmp.load_model("chair")
z = np.random.default_rng(1).standard_normal((132, m.latent)).astype(np.float32)
def one():
    with _one_blas_thread():
        m.decode_np(z)
def gelu_erf_form():  # the GELU as x (1 + erf(x / sqrt 2)) / 2 with the rational erf, as the decode had it
    y = x * np.float32(0.7071067811865476)
    erf32(y, out=y)
    y += 1.0
    y *= x
    y *= 0.5
print(json.dumps({"gelu_us": best(lambda: gelu(x)) * 1e6, "gelu_erf_form_us": best(gelu_erf_form) * 1e6,
                  "erf32_us": best(lambda: erf32(x)) * 1e6, "scipy_erf_us": best(lambda: erf(x)) * 1e6,
                  "decode_132_default_blas_us": best(lambda: m.decode_np(z)) * 1e6,
                  "decode_132_one_blas_thread_us": best(one) * 1e6}))
"""


def parts(trees: dict, caches: Path) -> dict:
    """The parts behind the docs' figures (see the module docstring, 5)."""
    out = {"nlp_build_s": {}}
    for name, tree in trees.items():
        runs = [_json_of([sys.executable, "-c", NLP_BUILD], tree, caches / name)["s"] for _ in range(3)]
        out["nlp_build_s"][name] = round(float(np.median(runs)), 3)
    r = _json_of([sys.executable, "-c", IN_PROCESS], trees["this"], caches / "this")
    out.update({k: round(v, 1) for k, v in r.items()})
    out["certify_8_chair_plans_ms"] = {}
    for pad, label in (("1", "heap_pad_on"), ("0", "heap_pad_off")):
        r = _json_of([sys.executable, "-c", CERTIFY], trees["this"], caches / "this", {"EDITMP_HEAP_PAD": pad})
        out["certify_8_chair_plans_ms"][label] = round(r["ms"], 2)
    return out



def _env(tree: Path, cache: Path | None) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1")
    env.pop("EDITMP_CACHE", None)
    if cache is not None:
        env["EDITMP_CACHE_DIR"] = str(cache)
    return env


def _json_of(cmd, tree: Path, cache: Path | None, extra_env: dict | None = None) -> dict:
    r = subprocess.run(cmd, cwd=tree, env={**_env(tree, cache), **(extra_env or {})}, capture_output=True, text=True,
                       timeout=600)
    if r.returncode != 0:
        raise RuntimeError(f"{cmd[:3]} in {tree} failed: {r.stderr[-800:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def cold_cli(tree: Path, cache: Path) -> float:
    out = Path(tempfile.mkdtemp(prefix="editmp-cold-"))
    try:
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "editmp", "plan", "avoid", "-o", str(out)], cwd=tree,
                           env=_env(tree, cache), capture_output=True, text=True, timeout=600)
        wall = time.perf_counter() - t0
        if r.returncode != 0 or not (out / "program.script").is_file():
            raise RuntimeError(f"editmp plan in {tree} failed: {r.stderr[-800:]}")
        return wall
    finally:
        shutil.rmtree(out, ignore_errors=True)


def _med(v, scale=1.0, nd=3):
    v = np.asarray(v, float) * scale
    return {"median": round(float(np.median(v)), nd), "p95": round(float(np.percentile(v, 95)), nd),
            "min": round(float(v.min()), nd), "n": int(len(v))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", required=True, help="the git revision to compare with")
    ap.add_argument("--n", type=int, default=40, help="warm scenes per task")
    ap.add_argument("--cold", type=int, default=5, help="cold-start rounds per side")
    ap.add_argument("--tasks", nargs="+", default=["rectangle", "avoid", "chair"])
    ap.add_argument("--skip", nargs="*", default=[], choices=["cold", "first", "warm", "clearance", "parts"])
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "speed.json"))
    args = ap.parse_args(argv)
    from tqdm import tqdm

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                                capture_output=True, text=True).stdout.strip())
    head = {"commit": commit + ("+changes" if dirty else ""), "against": args.against, "date": time.strftime("%Y-%m-%d"),
            "host": os.uname().nodename, "cpus": os.cpu_count()}
    other = Path(tempfile.mkdtemp(prefix="editmp-speed-"))
    caches = Path(tempfile.mkdtemp(prefix="editmp-speed-cache-"))
    subprocess.run(["git", "worktree", "add", "--detach", str(other), args.against], cwd=ROOT, check=True,
                   capture_output=True)
    trees = {"this": ROOT, "before": other}
    out: dict = {**head}
    try:
        if "cold" not in args.skip:
            walls = {"this": [], "before": []}
            for i in tqdm(range(args.cold), desc="cold editmp plan", disable=None):
                for name in (("this", "before") if i % 2 == 0 else ("before", "this")):
                    walls[name].append(cold_cli(trees[name], caches / name))
            cold = {"this_first_on_machine_s": round(walls["this"][0], 3),
                    "this_later_process_s": _med(walls["this"][1:] or walls["this"]),
                    "before_s": _med(walls["before"])}
            cold["ratio_before_over_this"] = round(cold["before_s"]["median"] / cold["this_later_process_s"]["median"], 2)
            out["cold_cli_avoid"] = cold
            print("cold editmp plan avoid:", json.dumps(cold), flush=True)
        if "first" not in args.skip:
            first = {}
            for task in tqdm(args.tasks, desc="first plan()", disable=None):
                first[task] = {}
                for name in ("this", "before"):
                    # a process before fills this side's cache for the task (what a machine has after its
                    # first use of the task); the measured process is the next one
                    _json_of([sys.executable, "-c", FIRST_PLAN, task], trees[name], caches / name)
                    r = _json_of([sys.executable, "-c", FIRST_PLAN, task], trees[name], caches / name)
                    first[task][name] = {"import_s": round(r["import"], 3), "first_plan_s": round(r["first"], 3),
                                         "warm_plan_s": round(r["warm"], 4),
                                         "first_over_warm": round(r["first"] / r["warm"], 2),
                                         "first_stages_ms": {k: round(v * 1e3, 1) for k, v in r["stages"].items()}}
                print(task, "first plan():", json.dumps(first[task]), flush=True)
            out["first_plan"] = first
        if "parts" not in args.skip:
            merge_result(Path(args.results), f"parts:against:{args.against}", {**head, **parts(trees, caches)})
            print("parts written", flush=True)
        if "clearance" not in args.skip:
            mc = {}
            for name in ("this", "before"):
                mc[name] = _json_of([sys.executable, "-c", MIN_CLEARANCE], trees[name], caches / name)
            mc["ratio_before_over_this"] = round(mc["before"]["us"] / mc["this"]["us"], 2)
            out["min_clearance_5_boxes_us"] = mc
            print("min_clearance:", json.dumps(mc), flush=True)
        if "warm" not in args.skip:
            sides = [_Side("this", ROOT, "cb3", 1), _Side("before", other, "cb3", 1)]
            warm = {}
            try:
                for task in args.tasks:
                    rows = {s.name: [] for s in sides}
                    for s in sides:
                        s.ask(task, "warm")
                    for i in tqdm(range(args.n), desc=f"warm {task}", disable=None):
                        for s in (sides if i % 2 == 0 else sides[::-1]):
                            rows[s.name].append(s.ask(task, SEED0 + i))
                    res = {s.name: summarise(task, rows[s.name]) for s in sides}
                    keep = ("certified_success", "executed_path_worst_sample", "stage_times_ms", "plan_ms", "duration_s",
                            "failures_by_stage")
                    warm[task] = {k: {kk: res[k][kk] for kk in keep} for k in res}
                    a, b = res["this"]["plan_ms"], res["before"]["plan_ms"]
                    warm[task]["ratio_before_over_this"] = {
                        st: round(res["before"]["stage_times_ms"][st]["median"] / res["this"]["stage_times_ms"][st]["median"], 2)
                        for st in STAGES[:-1] if res["this"]["stage_times_ms"].get(st) and res["before"]["stage_times_ms"].get(st)}
                    warm[task]["ratio_before_over_this"]["plan"] = round(b["median"] / a["median"], 2)
                    warm[task]["this_p95_over_median"] = round(a["p95"] / a["median"], 2)
                    print(task, "warm:", json.dumps(warm[task]["ratio_before_over_this"]),
                          "this", a, "before", b, flush=True)
            finally:
                for s in sides:
                    s.close()
            out["warm_plan"] = warm
    except KeyboardInterrupt:
        print("interrupted: nothing written", file=sys.stderr)
        return 130
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(other)], cwd=ROOT, capture_output=True)
        shutil.rmtree(caches, ignore_errors=True)
    if set(out) - set(head):  # a section of the comparison ran (the parts have their own key)
        merge_result(Path(args.results), f"against:{args.against}", out)
    print(f"wrote {args.results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
