"""Benchmark of the devices: training steps/s and the inversion of demonstrations on a device against
one CPU thread, and the CPU path side by side with another commit.

    python benchmarks/bench_device.py [--device auto] [--gpu-steps 300] [--gpu-n 512]
    python benchmarks/bench_device.py --against 7408ac1 [--rounds 6] [--steps 300] [--n 384]

The work: high-variance demonstrations of ``--task`` (``generate_demos(task, n, "high", seed=0)``,
the shipped generator's training set), generated once and shared by every side. Training: the
shipped configuration of the task (``GANConfig(latent=SHIPPED_LATENT[task])`` with its
``SHIPPED_LOSSES``), seed 0, timed over the ``train()`` call (the model's copy back to the CPU
included). Inversion: the shipped generator of the task, :func:`editmp.coverage.invert` with its
defaults (4 restarts x 300 Adam steps), timed over the call. Every side is one worker process
that imports the tree it measures (``PYTHONPATH``), runs with one CPU thread and warms up first
(20 training steps, a small inversion).

- ``--against REV`` (the CPU path, this tree against a git worktree of REV): ``--rounds`` rounds,
  each side in turn (the order alternating: A B, B A, ...), so that both see the same load on a
  shared machine. Each round trains ``--steps / --rounds`` steps from seed 0 and inverts the next
  ``--n / --rounds`` demonstrations. Reported per side: steps/s per round and their median, the
  inversion time of all ``--n`` demonstrations (the sum over the rounds); the ratios this / before
  (of the medians, and the time of the inversions), in wall time and in the process's CPU time
  (``time.process_time``: with one thread, far less moved by other jobs on the host than the wall
  clock); and whether both sides trained the same
  weights and found the same inversion (SHA-256 of the generator's state and of the distances).
- ``--device`` (default ``auto``): when it resolves to a CUDA device, this tree on it against this
  tree on one CPU thread: ``--gpu-steps`` steps of training and the inversion of ``--gpu-n``
  demonstrations in one batch, each side once after its warm-up, with the GPU's name
  (``torch.cuda.get_device_name``). Where it resolves to the CPU nothing is measured and the
  results file says ``"gpu": null`` with the reason.

Writes ``benchmarks/results/device.json`` (keys ``cpu_ab``, ``gpu`` and ``gpu_reason``, with
commit and date). Targets: the CPU path no slower than before; on a GPU training >= 10x the
steps/s of one CPU thread and the inversion of 512 demonstrations <= 10 s.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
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
    """Measure in the tree ``args.worker`` on ``args.device``: one request a line on stdin
    ("train STEPS", "invert START STOP"), one JSON line out each."""
    sys.path.insert(0, args.worker)  # before any import of the project: the tree measured, nothing else
    answers = os.fdopen(os.dup(1), "w")  # whatever a library prints goes to stderr
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    import torch

    torch.set_num_threads(1)
    import editmp
    import safety
    from benchmarks.train_shipped import SHIPPED_LATENT, SHIPPED_LOSSES
    from editmp.coverage import invert
    from editmp.demos import load_demos
    from editmp.gan import GANConfig
    from editmp.train import train

    kw = {} if args.device == "cpu" else {"device": args.device}  # a tree from before devices knows none
    cuda = args.device != "cpu" and torch.device(args.device).type == "cuda"
    joints = load_demos(args.demos).joints
    cfg = GANConfig(latent=SHIPPED_LATENT[args.task], **SHIPPED_LOSSES.get(args.task, {}))
    model = editmp.load_model(args.task)
    train(joints, args.task, None, cfg, steps=20, seed=0, threads=1, **kw)  # warm-up
    invert(model, joints[:8], steps=5, **kw)
    ready = {"tree": [editmp.__file__, safety.__file__], "device": args.device}
    if cuda:
        ready["name"] = torch.cuda.get_device_name(torch.device(args.device))
    print(json.dumps(ready), file=answers, flush=True)
    for line in sys.stdin:
        job, *nums = line.split()
        if cuda:
            torch.cuda.synchronize()
        t0, c0 = time.perf_counter(), time.process_time()
        if job == "train":
            r = train(joints, args.task, None, cfg, steps=int(nums[0]), seed=0, threads=1, **kw)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            out = {"steps": r.steps, "seconds": wall, "steps_per_s": r.steps / wall, "cpu_seconds": cpu,
                   "weights": _digest(v.cpu().numpy() for v in r.model.generator.state_dict().values())}
        else:
            a, b = int(nums[0]), int(nums[1])
            inv = invert(model, joints[a:b], **kw)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            out = {"n": b - a, "seconds": wall, "cpu_seconds": cpu, "distances": _digest([inv.distance]),
                   "distance_m": inv.distance.tolist()}
        print(json.dumps(out), file=answers, flush=True)
    return 0


class _Side:
    def __init__(self, name: str, tree: Path, device: str, args, demos: Path):
        self.name = name
        env = dict(os.environ, PYTHONPATH=str(tree))
        self.proc = subprocess.Popen([sys.executable, __file__, "--worker", str(tree), "--device", device,
                                      "--task", args.task, "--demos", str(demos)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, env=env, cwd=str(tree))
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the worker of side {name} ({tree}, {device}) failed to start")
        self.ready = json.loads(line)

    def ask(self, request: str) -> dict:
        self.proc.stdin.write(request + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the worker of side {self.name} died on {request!r}")
        return json.loads(line)

    def close(self):
        if self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()


# ----------------------------------------------------------------------------- the driver

def _cpu_ab(sides, args, tqdm) -> dict:
    """Rounds of (train, invert a chunk) on the two CPU sides, alternating which goes first."""
    this, before = sides
    per = max(1, args.steps // args.rounds)
    edges = [round(i * args.n / args.rounds) for i in range(args.rounds + 1)]
    rows = {s.name: {"train": [], "invert": []} for s in sides}
    for i in tqdm(range(args.rounds), desc="rounds (cpu this / before)", unit="round"):
        for s in (sides if i % 2 == 0 else sides[::-1]):
            rows[s.name]["train"].append(s.ask(f"train {per}"))
            rows[s.name]["invert"].append(s.ask(f"invert {edges[i]} {edges[i + 1]}"))
        tqdm.write(f"round {i}: steps/s " + ", ".join(
            f"{s.name} {rows[s.name]['train'][-1]['steps_per_s']:.2f}" for s in sides) + "; inversion s " + ", ".join(
            f"{s.name} {rows[s.name]['invert'][-1]['seconds']:.1f}" for s in sides))

    def side(name):
        t, v = rows[name]["train"], rows[name]["invert"]
        return {"train_steps_per_s": [round(r["steps_per_s"], 3) for r in t],
                "train_steps_per_s_median": round(statistics.median(r["steps_per_s"] for r in t), 3),
                "train_cpu_s_total": round(sum(r["cpu_seconds"] for r in t), 2),
                "inversion_s_per_round": [round(r["seconds"], 2) for r in v],
                "inversion_s_total": round(sum(r["seconds"] for r in v), 2),
                "inversion_cpu_s_total": round(sum(r["cpu_seconds"] for r in v), 2)}

    a, b = side(this.name), side(before.name)
    ta, tb = rows[this.name], rows[before.name]
    dist = [d for r in ta["invert"] for d in r["distance_m"]]
    return {"rounds": args.rounds, "train_steps_per_round": per, "inverted": args.n,
            "inversion_per_round": edges[1] - edges[0],
            "this": a, "before": b,
            "train_steps_per_s_ratio_this_over_before": round(a["train_steps_per_s_median"]
                                                              / b["train_steps_per_s_median"], 3),
            "train_round_ratios_median": round(statistics.median(
                x["steps_per_s"] / y["steps_per_s"] for x, y in zip(ta["train"], tb["train"])), 3),
            "inversion_time_ratio_this_over_before": round(a["inversion_s_total"] / b["inversion_s_total"], 3),
            "train_cpu_time_ratio_this_over_before": round(a["train_cpu_s_total"] / b["train_cpu_s_total"], 3),
            "inversion_cpu_time_ratio_this_over_before": round(a["inversion_cpu_s_total"]
                                                               / b["inversion_cpu_s_total"], 3),
            "same_weights": len({r["weights"] for r in ta["train"] + tb["train"]}) == 1,
            "same_inversion": all(x["distances"] == y["distances"] for x, y in zip(ta["invert"], tb["invert"])),
            "inversion_median_mm": round(1e3 * statistics.median(dist), 3)}


def _gpu(cpu, gpu, args, tqdm) -> dict:
    out = {}
    for s in tqdm((cpu, gpu), desc="gpu against one cpu thread", unit="side"):
        t = s.ask(f"train {args.gpu_steps}")
        v = s.ask(f"invert 0 {args.gpu_n}")
        out[s.name] = {"train_steps_per_s": round(t["steps_per_s"], 3), "train_seconds": round(t["seconds"], 2),
                       "inversion_s": round(v["seconds"], 2),
                       "inversion_median_mm": round(1e3 * statistics.median(v["distance_m"]), 3)}
        tqdm.write(f"{s.name}: {json.dumps(out[s.name])}")
    g, c = out[gpu.name], out[cpu.name]
    return {"device": gpu.ready["device"], "name": gpu.ready["name"], "train_steps": args.gpu_steps,
            "inverted": args.gpu_n, "gpu": g, "cpu_one_thread": c,
            "train_speedup_over_one_cpu_thread": round(g["train_steps_per_s"] / c["train_steps_per_s"], 2),
            "inversion_speedup_over_one_cpu_thread": round(c["inversion_s"] / g["inversion_s"], 2),
            "targets": {"train_speedup_over_one_cpu_thread": 10, "inversion_512_s": 10}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="auto", help="the device measured against one CPU thread (auto, cuda, cuda:N)")
    ap.add_argument("--against", default=None, help="a git revision whose CPU path is measured side by side")
    ap.add_argument("--task", default="avoid", choices=["rectangle", "avoid", "chair"])
    ap.add_argument("--rounds", type=int, default=6, help="alternating rounds of the CPU side by side")
    ap.add_argument("--steps", type=int, default=300, help="training steps per side over the rounds")
    ap.add_argument("--n", type=int, default=384, help="demonstrations inverted per side over the rounds")
    ap.add_argument("--gpu-steps", type=int, default=300, help="training steps timed on the GPU and on one CPU thread")
    ap.add_argument("--gpu-n", type=int, default=512, help="demonstrations inverted in one batch on the GPU and the CPU")
    ap.add_argument("--results", default=str(RESULTS))
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--demos", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return worker(args)
    sys.path.insert(0, str(ROOT))
    import torch
    from tqdm import tqdm

    from benchmarks._results import merge_result
    from editmp.demos import generate_demos
    from editmp.device import resolve_device

    dev = resolve_device(args.device, field="--device")
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    head = {"commit": commit, "date": time.strftime("%Y-%m-%d"), "host": os.uname().nodename,
            "torch": torch.__version__, "task": args.task, "cpu_threads": 1}
    tmp = tempfile.mkdtemp(prefix="editmp-dev-")
    base, sides = None, []
    try:
        demos_path = Path(tmp) / "demos.npz"
        n = max(args.n if args.against else 0, args.gpu_n if dev.type == "cuda" else 0)
        if n:
            generate_demos(args.task, n, "high", seed=0, progress=True)[0].save(demos_path)
        cpu = _Side("this", ROOT, "cpu", args, demos_path) if n else None
        sides = [cpu] if cpu else []
        if args.against:
            base = Path(tmp) / "base"
            subprocess.run(["git", "worktree", "add", "--detach", str(base), args.against], cwd=ROOT, check=True,
                           capture_output=True)
            sides.append(_Side("before", base, "cpu", args, demos_path))
            for s in sides:
                print(f"side {s.name}: {s.ready['tree']}", flush=True)
            ab = {**head, "against": args.against, **_cpu_ab(sides, args, tqdm)}
            merge_result(args.results, "cpu_ab", ab)
            print("cpu this / before: train steps/s", ab["train_steps_per_s_ratio_this_over_before"],
                  "(median of the rounds' ratios", ab["train_round_ratios_median"], "); inversion time",
                  ab["inversion_time_ratio_this_over_before"], "; CPU time: train",
                  ab["train_cpu_time_ratio_this_over_before"], "inversion", ab["inversion_cpu_time_ratio_this_over_before"],
                  "; same weights", ab["same_weights"],
                  "; same inversion", ab["same_inversion"], flush=True)
        if dev.type == "cuda":
            gside = _Side("gpu", ROOT, str(dev), args, demos_path)
            sides.append(gside)
            gpu = {**head, **_gpu(cpu, gside, args, tqdm)}
            merge_result(args.results, "gpu", gpu)
            merge_result(args.results, "gpu_reason", None)
            print("gpu", json.dumps(gpu), flush=True)
        else:
            merge_result(args.results, "gpu", None)
            merge_result(args.results, "gpu_reason",
                         f"not measured: --device {args.device!r} resolved to the CPU on host {head['host']} "
                         f"(torch {torch.__version__}, torch.cuda.is_available() False), {head['date']}, "
                         f"commit {commit}")
        print(f"wrote {args.results}")
    except KeyboardInterrupt:
        print("interrupted: nothing written for the part under way", file=sys.stderr)
        return 130
    finally:
        for s in sides:
            s.close()
        if base is not None:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT, capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
