"""`editmp train` with its defaults on each task's 512 high-variance demonstrations, against the shipped models.

    python benchmarks/train_defaults.py [--tasks rectangle avoid chair] [--minutes 15] [--n 512]

For each task: the shipped model's training set (``generate_demos(task, n, "high", seed=0)``, written
to ``out/train_defaults/demos_<task>_<n>.npz`` once), then the user's command as a new process,

    editmp train out/train_defaults/demos_<task>_<n>.npz -o out/train_defaults/<task>.pt --minutes 15

with nothing else given (the latent dimension chosen from the demonstrations, the shipped models'
other defaults), then the coverage of the same demonstrations (GAN inversion, 10 and 5 mm;
``editmp.coverage.coverage`` with its defaults, as ``benchmarks/train_shipped.py`` measured the
shipped models) and the difference to the shipped model's figures in
``benchmarks/results/shipped.json``. The training is a wall-time budget: on a busy host it takes
fewer steps, so the run records the steps reached and the host's load average.

Writes one key per task (``<task>/<minutes>min``) to ``benchmarks/results/train_defaults.json``,
with the commit and the date. The models are not committed.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._results import merge_result  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "train_defaults.json"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=["rectangle", "avoid", "chair"], choices=["rectangle", "avoid", "chair"])
    ap.add_argument("--minutes", type=float, default=15.0)
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "train_defaults")
    ap.add_argument("--results", type=Path, default=OUT)
    ap.add_argument("--threads", type=int, default=None,
                    help="pass --threads N to editmp train (default: torch's choice; 1 beside other jobs: two "
                         "threads beside other jobs on this 2-core host ran at 2.8 steps/s, one thread beside one other "
                         "training at 5.9: train_defaults.json)")
    ap.add_argument("--coverage-only", action="store_true",
                    help="measure the coverage of the models an earlier run of this script left in --work")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)  # the inversion: with two threads on a busy 2-core host one run took 3.9 s a step

    from editmp.coverage import coverage
    from editmp.demos import generate_demos, load_demos, save_demos
    from editmp.model import load_model

    args.work.mkdir(parents=True, exist_ok=True)
    shipped = json.loads((ROOT / "benchmarks" / "results" / "shipped.json").read_text())
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    try:
        for task in args.tasks:
            demos_file = args.work / f"demos_{task}_{args.n}.npz"
            if not demos_file.is_file():
                print(f"{task}: generating {args.n} high-variance demonstrations (seed 0)", flush=True)
                demos, _ = generate_demos(task, args.n, "high", seed=0, progress=True)
                save_demos(demos, demos_file)
            model_file = args.work / f"{task}.pt"
            cmd = [sys.executable, "-m", "editmp", "train", str(demos_file), "-o", str(model_file),
                   "--minutes", f"{args.minutes:g}", "--log", str(args.work / f"{task}.csv")]
            if args.threads:
                cmd += ["--threads", str(args.threads)]
            if not args.coverage_only:
                print("$ editmp " + " ".join(cmd[3:]), flush=True)
            load_before = os.getloadavg()
            t0 = time.perf_counter()
            if args.coverage_only:
                proc = None
                old = json.loads(args.results.read_text()).get(f"{task}/{args.minutes:g}min", {}) \
                    if args.results.is_file() else {}
                wall, load_after = old.get("train_wall_s"), None
            else:
                proc = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
                wall = round(time.perf_counter() - t0, 1)
                load_after = os.getloadavg()
                sys.stdout.write(proc.stdout)
                if proc.returncode != 0:
                    print(f"{task}: editmp train failed with exit status {proc.returncode}", file=sys.stderr)
                    return proc.returncode
            m = re.search(r"latent (\d+)", proc.stdout) if proc is not None else None
            model = load_model(model_file)
            cov = coverage(model, load_demos(demos_file).joints, progress=True)
            ref = shipped.get(task, {})
            entry = {
                "commit": commit, "date": datetime.date.today().isoformat(),
                "command": "editmp " + " ".join(cmd[3:]).replace(str(ROOT) + "/", ""),
                "demos": f"generate_demos({task!r}, {args.n}, 'high', seed=0)",
                "latent": model.config.latent, "latent_printed": int(m.group(1)) if m else None,
                "losses": {"w_tcp": model.config.w_tcp, "w_task": model.config.w_task},
                "steps": model.info.get("steps"), "train_s": model.info.get("seconds"),
                "train_wall_s": wall,
                "loadavg_1min_before_after": None if load_after is None else [round(load_before[0], 2),
                                                                              round(load_after[0], 2)],
                "steps_per_s": round(model.info["steps"] / model.info["seconds"], 2),
                "cov10": cov.shares[0], "cov5": cov.shares[1],
                "median_mm": round(float(1000 * np.median(cov.distance)), 3),
                "inversion_s": round(cov.seconds, 1),
                "shipped": {"latent": ref.get("config", {}).get("latent"), "steps": ref.get("steps"),
                            "cov10": ref.get("final_cov10"), "cov5": ref.get("final_cov5")},
            }
            if ref:
                entry["points_below_shipped"] = {
                    "cov10": round(100 * (ref["final_cov10"] - cov.shares[0]), 2),
                    "cov5": round(100 * (ref["final_cov5"] - cov.shares[1]), 2)}
                entry["within_1_point"] = bool(max(entry["points_below_shipped"].values()) <= 1.0)
            merge_result(args.results, f"{task}/{args.minutes:g}min", entry)
            print(f"{task}: latent {entry['latent']}, coverage {100 * cov.shares[0]:.1f} / {100 * cov.shares[1]:.1f} % "
                  f"(shipped {100 * ref.get('final_cov10', float('nan')):.1f} / {100 * ref.get('final_cov5', float('nan')):.1f} %)",
                  flush=True)
    except KeyboardInterrupt:
        print("interrupted: the tasks finished so far are in the results file", file=sys.stderr)
        return 130
    print(f"wrote {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
