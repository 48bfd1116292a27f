"""Benchmark of the world: kinematics, clearance queries, certified path checks, demonstration rate.

    python benchmarks/bench_world.py [--demos 64] [--out benchmarks/results/world.json] [--kinematics-only]

Prints the figures and writes them (atomically) to a JSON results file. Timings are medians
over many calls measured in this one run; this machine is shared, so compare ratios, not runs.
Configurations are those of real demonstrations in their own scenes (chair: a plate and four
legs, five boxes plus the table).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from editmp.demos import generate_demos  # noqa: E402
from benchmarks._results import merge_result  # noqa: E402
from safety import CollisionChecker  # noqa: E402
from safety.scene import atomic_write_text  # noqa: E402


def _median_us(fn, args_list, repeat: int = 5, rounds: int = 3) -> float:
    """Median over the cases of the best of ``repeat`` calls; the median of ``rounds`` such rounds."""
    medians = []
    for _ in range(rounds):
        times = []
        for a in args_list:
            best = np.inf
            for _ in range(repeat):
                t0 = time.perf_counter()
                fn(a)
                best = min(best, time.perf_counter() - t0)
            times.append(best)
        medians.append(np.median(times))
    return float(np.median(medians) * 1e6)


def kinematics() -> dict:
    """TCP position of 8136 configurations (one avoid editing step: 72 trajectories x 113 dense
    samples), full poses against positions only, numpy float64 and torch float32, one thread."""
    import torch

    from safety import fk_batch, fk_torch, get_tool, load_ur5, tcp_positions, tcp_positions_torch

    torch.set_num_threads(1)
    lim = load_ur5().limits
    q = np.random.default_rng(0).uniform(lim.lower, lim.upper, (8136, 6))
    qt = torch.tensor(q, dtype=torch.float32)
    tcp = get_tool("gripper_cube").tcp
    out = {"configurations": len(q)}
    with torch.no_grad():
        for name, fn in (("fk_batch_ms", lambda _: fk_batch(q, tcp)), ("tcp_positions_ms", lambda _: tcp_positions(q, tcp)),
                         ("fk_torch_f32_ms", lambda _: fk_torch(qt, tcp)),
                         ("tcp_positions_torch_f32_ms", lambda _: tcp_positions_torch(qt, tcp))):
            out[name] = round(_median_us(fn, [None] * 20, repeat=3) / 1e3, 3)
    out["numpy_ratio"] = round(out["fk_batch_ms"] / out["tcp_positions_ms"], 2)
    out["torch_ratio"] = round(out["fk_torch_f32_ms"] / out["tcp_positions_torch_f32_ms"], 2)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", type=int, default=64, help="demonstrations per task and variance for the rate")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "world.json"))
    ap.add_argument("--kinematics-only", action="store_true", help="measure the kinematics alone (merged into --out)")
    args = ap.parse_args(argv)
    kin = kinematics()
    print(json.dumps({"kinematics": kin}, indent=1), flush=True)
    if args.kinematics_only:
        merge_result(args.out, "kinematics", kin)
        print(f"wrote {args.out}")
        return 0

    results = {"machine": platform.processor() or platform.machine(), "python": platform.python_version(),
               "kinematics": kin}
    # --- clearance and path checks on chair demonstrations (5 boxes + table)
    demos, _ = generate_demos("chair", 40, "high", seed=11)
    cases = []
    for tau, scene in zip(demos.joints, demos.scenes):
        cases.append((CollisionChecker(scene), tau))
    cfgs = [(cc, q) for cc, tau in cases for q in tau[::2]]
    results["n_boxes"] = len(demos.scenes[0].obstacles)
    results["min_clearance_us_median"] = _median_us(lambda a: a[0].min_clearance(a[1]), cfgs)
    results["lower_bounds_us_median"] = _median_us(lambda a: a[0].lower_bounds(a[1]), cfgs)
    results["exact_all_pairs_us_median"] = _median_us(lambda a: a[0].distances(a[1]), cfgs[:40], repeat=2)
    results["n_pairs"] = len(cases[0][0].pairs)

    def fresh_check(a):
        a[0]._path_cache.clear()
        return a[0].check_path(a[1], margin=0.0)

    results["check_path_8_waypoints_ms_median"] = _median_us(fresh_check, cases, repeat=2) / 1e3
    batch = np.concatenate([tau for _, tau in cases])
    t0 = time.perf_counter()
    cases[0][0].lower_bounds(batch)
    results["lower_bounds_batch_us_per_config"] = (time.perf_counter() - t0) / len(batch) * 1e6
    # --- demonstrations per second
    rates = {}
    for task in ("rectangle", "avoid", "chair"):
        for variance in ("high", "low"):
            d, st = generate_demos(task, args.demos, variance, seed=100)
            rates[f"{task}/{variance}"] = {
                "demos_per_s": round(st.demos_per_second, 2),
                "scenes_drawn": st.attempts,
                "rejected": st.rejected,
            }
    results["demos"] = rates
    results["demos_per_task"] = args.demos
    text = json.dumps(results, indent=1)
    atomic_write_text(args.out, text + "\n")
    print(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
