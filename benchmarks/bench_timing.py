"""Benchmark of the time law: wall time, durations against pure TOPPRA, and the Ruckig baseline.

    python benchmarks/bench_timing.py [--n 10]

On the spline paths through ``--n`` demonstrations per task (``task.demonstrate`` on
``sample_scene(task, "high", seed)``, seeds 0 .. n-1), for CB3 and e-Series: the median and p90
wall time of ``time_law`` (default method "fir"), the samples per trajectory, the ratio of its
duration to a plain TOPPRA run under the velocity and acceleration limits only (the price of
jerk limiting), and the ratio of the "ruckig" baseline's duration to it, side by side on the
same paths. Writes ``benchmarks/results/timing.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import editmp  # noqa: E402
from postproc import JointPath, TimeLawConfig, time_law  # noqa: E402
from safety import load_ur5  # noqa: E402
from safety.scene import atomic_write_text  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _toppra_duration(path: JointPath, limits) -> float:
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    vlim = np.stack([-limits.velocity, limits.velocity], 1)
    alim = np.stack([-limits.acceleration, limits.acceleration], 1)
    inst = algo.TOPPRA([constraint.JointVelocityConstraint(vlim), constraint.JointAccelerationConstraint(alim)],
                       path.toppra_path(), parametrizer="ParametrizeConstAccel")
    traj = inst.compute_trajectory()
    return float(traj.duration)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "timing.json"))
    args = ap.parse_args(argv)
    limits = load_ur5().limits
    paths = []
    for task in ("rectangle", "avoid", "chair"):
        t = editmp.get_task(task)
        for seed in range(args.n):
            tau = t.demonstrate(t.sample_scene("high", seed), np.random.default_rng(seed))
            paths.append(JointPath(tau))
    out = {"n_paths": len(paths)}
    for controller in ("cb3", "e-series"):
        wall, n, r_toppra, r_ruckig = [], [], [], []
        for p in paths:
            t0 = time.perf_counter()
            tr = time_law(p, limits, controller=controller)
            wall.append(time.perf_counter() - t0)
            n.append(tr.n_samples)
            r_toppra.append(tr.duration / _toppra_duration(p, limits))
            rk = time_law(p, limits, controller=controller, config=TimeLawConfig(method="ruckig"))
            r_ruckig.append(rk.duration / tr.duration)
        w = np.array(wall) * 1e3
        out[controller] = {"time_law_median_ms": round(float(np.median(w)), 1),
                           "time_law_p90_ms": round(float(np.percentile(w, 90)), 1),
                           "samples_median": int(np.median(n)),
                           "duration_over_toppra_va_median": round(float(np.median(r_toppra)), 3),
                           "ruckig_baseline_over_default_median": round(float(np.median(r_ruckig)), 3)}
        print(controller, json.dumps(out[controller]), flush=True)
    atomic_write_text(Path(args.results), json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
