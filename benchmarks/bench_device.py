"""Benchmark of the devices: training steps/s and the inversion of N demonstrations, a device against
one CPU thread, and the CPU path side by side with another commit.

    python benchmarks/bench_device.py [--device auto] [--steps 300] [--n 512] [--repeats 2]
    python benchmarks/bench_device.py --against 7408ac1 --device cpu     # the CPU path, this tree vs 7408ac1

The work: ``--n`` high-variance demonstrations of ``--task`` (``generate_demos(task, n, "high",
seed=0)``, the shipped generator's training set), generated once and shared by every run.
Training: the shipped configuration of the task (``GANConfig(latent=SHIPPED_LATENT[task])`` and its
``SHIPPED_LOSSES``), seed 0, 20 steps of warm-up, then ``--steps`` steps timed (wall time of the
``train()`` call, the model's copy back to the CPU included). Inversion: the shipped generator of the
task, :func:`editmp.coverage.invert` of the ``--n`` demonstrations (4 restarts x 300 Adam steps, its
defaults), after a small warm-up inversion; the time is the call's wall time.

Every run is a fresh process (a worker) that imports the tree it measures (``PYTHONPATH``), with
one CPU thread (``torch.set_num_threads(1)``). Sides:

- ``cpu``: this tree on the CPU;
- ``--against REV``: a git worktree of REV on the CPU, run alternately with ``cpu`` (A B B A ...)
  so that both are measured under the same load; the ratios of the medians this / before are
  reported, and whether both sides trained the same weights and found the same inversion
  (SHA-256 of the generator's state and of the distances);
- ``--device`` (default ``auto``): when it resolves to a CUDA device, this tree on it, against
  the ``cpu`` side (one CPU thread), with the GPU's name (``torch.cuda.get_device_name``). Where
  it resolves to the CPU, nothing is measured for the GPU and the results file says ``"gpu": null``
  with the reason.

Writes ``benchmarks/results/device.json`` (keys ``cpu_ab`` and ``gpu``, each with commit and date).
Targets (the issue): the CPU path no slower than before; on a GPU training >= 10x the steps/s of
one CPU thread and the inversion of 512 demonstrations <= 10 s.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "device.json"


# ----------------------------------------------------------------------------- the worker (either tree)

def _digest(arrays) -> str:
    import numpy as np

    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def worker(args) -> int:
    """One measurement in the tree ``args.worker``; one JSON line on stdout."""
    sys.path.insert(0, args.worker)  # before any import of the project: the tree measured, nothing else
    answers = os.fdopen(os.dup(1), "w")  # whatever a library prints goes to stderr
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    import torch

    torch.set_num_threads(1)
    import editmp
    from editmp.demos import load_demos

    kw = {} if args.device == "cpu" else {"device": args.device}  # a tree from before devices knows none
    joints = load_demos(args.demos).joints
    import safety

    out = {"tree": [editmp.__file__, safety.__file__], "device": args.device}
    if kw:
        out["device_name"] = torch.cuda.get_device_name(torch.device(args.device))
    if args.job == "train":
        from editmp.gan import GANConfig
        from editmp.train import train
        from benchmarks.train_shipped import SHIPPED_LATENT, SHIPPED_LOSSES

        cfg = GANConfig(latent=SHIPPED_LATENT[args.task], **SHIPPED_LOSSES.get(args.task, {}))
        train(joints, args.task, None, cfg, steps=20, seed=0, threads=1, **kw)  # warm-up
        t0 = time.perf_counter()
        r = train(joints, args.task, None, cfg, steps=args.steps, seed=0, threads=1, **kw)
        wall = time.perf_counter() - t0
        out.update(steps=r.steps, seconds=wall, steps_per_s=r.steps / wall,
                   weights=_digest(v.cpu().numpy() for v in r.model.generator.state_dict().values()))
    else:
        from editmp.coverage import invert

        model = editmp.load_model(args.task)
        invert(model, joints[:8], steps=5, **kw)  # warm-up
        if kw and torch.device(args.device).type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        inv = invert(model, joints, **kw)
        wall = time.perf_counter() - t0
        out.update(n=len(joints), seconds=wall, distances=_digest([inv.distance]),
                   median_mm=float(1e3 * statistics.median(inv.distance.tolist())))
    print(json.dumps(out), file=answers, flush=True)
    return 0


# ----------------------------------------------------------------------------- the driver

def _run(tree: Path, job: str, device: str, args, demos: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, __file__, "--worker", str(tree), "--job", job, "--device", device, "--task", args.task,
           "--steps", str(args.steps), "--demos", str(demos)]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=str(tree))
    if r.returncode != 0:
        raise RuntimeError(f"worker {job} {device} in {tree} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _med(rows, key):
    return statistics.median(r[key] for r in rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="auto", help="the device measured against one CPU thread (auto, cuda, cuda:N)")
    ap.add_argument("--against", default=None, help="a git revision whose CPU path is measured side by side")
    ap.add_argument("--task", default="avoid", choices=["rectangle", "avoid", "chair"])
    ap.add_argument("--steps", type=int, default=300, help="timed training steps per run")
    ap.add_argument("--n", type=int, default=512, help="demonstrations to invert")
    ap.add_argument("--repeats", type=int, default=2, help="runs per side and job")
    ap.add_argument("--results", default=str(RESULTS))
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--job", default="train", choices=["train", "invert"], help=argparse.SUPPRESS)
    ap.add_argument("--demos", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return worker(args)
    sys.path.insert(0, str(ROOT))
    from tqdm import tqdm

    from benchmarks._results import merge_result
    from editmp.demos import generate_demos
    from editmp.device import resolve_device
    import torch

    dev = resolve_device(args.device, field="--device")
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    head = {"commit": commit, "date": time.strftime("%Y-%m-%d"), "host": os.uname().nodename,
            "torch": torch.__version__, "task": args.task, "train_steps": args.steps, "inversion_n": args.n,
            "repeats": args.repeats, "cpu_threads": 1}
    tmp = tempfile.mkdtemp(prefix="editmp-dev-")
    base = None
    try:
        demos_path = Path(tmp) / "demos.npz"
        print(f"generating {args.n} {args.task} demonstrations", flush=True)
        generate_demos(args.task, args.n, "high", seed=0, progress=True)[0].save(demos_path)
        sides = [("cpu", ROOT, "cpu")]
        if args.against:
            base = Path(tmp) / "base"
            subprocess.run(["git", "worktree", "add", "--detach", str(base), args.against], cwd=ROOT, check=True,
                           capture_output=True)
            sides.append(("before", base, "cpu"))
        if dev.type == "cuda":
            sides.append(("gpu", ROOT, str(dev)))
        rows = {name: {"train": [], "invert": []} for name, _, _ in sides}
        plan = []
        for i in range(args.repeats):
            for job in ("train", "invert"):
                order = sides if i % 2 == 0 else sides[::-1]  # alternate which side goes first
                plan += [(name, tree, d, job) for name, tree, d in order]
        for name, tree, d, job in tqdm(plan, desc="runs", unit="run"):
            r = _run(tree, job, d, args, demos_path)
            rows[name][job].append(r)
            tqdm.write(f"{name:6s} {job:6s} {json.dumps({k: v for k, v in r.items() if k != 'tree'})}")
        cpu = rows["cpu"]
        summary = {"train_steps_per_s": [round(r["steps_per_s"], 3) for r in cpu["train"]],
                   "inversion_s": [round(r["seconds"], 2) for r in cpu["invert"]],
                   "inversion_median_mm": cpu["invert"][0]["median_mm"]}
        if args.against:
            before = rows["before"]
            ab = {**head, "against": args.against, "this": summary,
                  "before": {"train_steps_per_s": [round(r["steps_per_s"], 3) for r in before["train"]],
                             "inversion_s": [round(r["seconds"], 2) for r in before["invert"]]},
                  "train_steps_per_s_ratio_this_over_before":
                      round(_med(cpu["train"], "steps_per_s") / _med(before["train"], "steps_per_s"), 3),
                  "inversion_s_ratio_this_over_before":
                      round(_med(cpu["invert"], "seconds") / _med(before["invert"], "seconds"), 3),
                  "same_weights": len({r["weights"] for r in cpu["train"] + before["train"]}) == 1,
                  "same_inversion": len({r["distances"] for r in cpu["invert"] + before["invert"]}) == 1}
            merge_result(args.results, "cpu_ab", ab)
            print("cpu this / before: train steps/s", ab["train_steps_per_s_ratio_this_over_before"],
                  "inversion time", ab["inversion_s_ratio_this_over_before"], "same weights", ab["same_weights"],
                  "same inversion", ab["same_inversion"], flush=True)
        if dev.type == "cuda":
            g = rows["gpu"]
            gpu = {**head, "device": str(dev), "name": g["train"][0]["device_name"],
                   "train_steps_per_s": [round(r["steps_per_s"], 3) for r in g["train"]],
                   "inversion_s": [round(r["seconds"], 2) for r in g["invert"]],
                   "inversion_median_mm": g["invert"][0]["median_mm"], "cpu_one_thread": summary,
                   "train_speedup_over_one_cpu_thread":
                       round(_med(g["train"], "steps_per_s") / _med(cpu["train"], "steps_per_s"), 2),
                   "inversion_speedup_over_one_cpu_thread":
                       round(_med(cpu["invert"], "seconds") / _med(g["invert"], "seconds"), 2),
                   "targets": {"train_speedup": 10, "inversion_512_s": 10}}
        else:
            gpu = None
            merge_result(args.results, "gpu_reason",
                         f"not measured: {args.device!r} resolved to the CPU on host {head['host']} "
                         f"(torch {torch.__version__}, torch.cuda.is_available() False), {head['date']}, "
                         f"commit {commit}")
        merge_result(args.results, "gpu", gpu)
        if gpu is not None:
            merge_result(args.results, "gpu_reason", None)
            print("gpu", json.dumps(gpu), flush=True)
        print(f"wrote {args.results}")
    except KeyboardInterrupt:
        print("interrupted: nothing written for the runs under way", file=sys.stderr)
        return 130
    finally:
        if base is not None:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT, capture_output=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
