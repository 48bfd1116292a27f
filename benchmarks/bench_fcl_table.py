"""python-fcl's distance against the exact distance to the table, for the robot's convex hulls.

    python benchmarks/bench_fcl_table.py [--n 400]

The table is a box whose top is z = 0 and that is far wider than the arm's reach, so a convex
body's signed distance to it is the height of its lowest point while it is above it; the checker
computes that from the hull vertices (``CollisionChecker.exact_pairs``). For ``--n`` random
configurations around each task's start (normal, 0.4 rad), per body: the largest amount by which
python-fcl's distance exceeds the exact one, and the largest by which it falls below, over pairs
between 0 and 0.05 m and over all pairs above the table. Writes ``benchmarks/results/fcl_table.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import editmp  # noqa: E402
from safety import CollisionChecker  # noqa: E402
from safety.scene import atomic_write_text  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=400)
    args = ap.parse_args(argv)
    out = {}
    for task in ("rectangle", "avoid", "chair"):
        sc = editmp.sample_scene(task, "high", 5)
        ch = CollisionChecker(sc)
        Q = sc.start + np.random.default_rng(0).normal(scale=0.4, size=(args.n, 6))
        cols = np.nonzero(ch.exact_pairs)[0]
        exact = ch.lower_bounds(Q)[:, cols]
        fcl = np.array([ch.distances(q)[cols] for q in Q])
        rows = {}
        for j, c in enumerate(cols):
            above = fcl[:, j] > 0
            near = above & (fcl[:, j] < 0.05)
            d = fcl[:, j] - exact[:, j]
            if above.any():
                rows[ch.pair_names[c][0]] = {
                    "fcl_above_exact_max_mm_near": round(float(d[near].max()) * 1e3, 4) if near.any() else None,
                    "fcl_above_exact_max_mm_all": round(float(d[above].max()) * 1e3, 4),
                    "fcl_below_exact_max_mm_all": round(float(-d[above].min()) * 1e3, 4), "n_near": int(near.sum())}
        out[task] = rows
        print(task, json.dumps(rows), flush=True)
    path = ROOT / "benchmarks" / "results" / "fcl_table.json"
    atomic_write_text(path, json.dumps(out, indent=1) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
