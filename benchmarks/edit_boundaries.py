"""Editing boundaries for ``avoid`` (the paper's Table IV).

    python benchmarks/edit_boundaries.py [--step 0.01] [--l-max 0.40]

For each obstacle width W (5 values over the high-variance range 0.02 .. 0.08 m):

- L_max^D: the longest obstacle L among the 512 high-variance training demonstrations
  (``generate_demos("avoid", 512, "high", seed=0)``, the shipped model's training set) whose W lies
  within +-7.5 mm of this W: the longest the demonstrations cross.
- L_max^G: editing with the shipped model (fast mode) towards ever longer L, in steps of ``--step``
  from 0, on scenes with this W, gap 0.10 m and the nominal goal; an edit counts when editing
  succeeds (every |e_i| <= eta) and the edited waypoints pass the task's raw success check
  (collision-free, end, plane, workspace, limits). L_max^G is the longest L before the first failure;
  the longest single success is reported too. L stops where the scene itself can no longer be built
  (``make_scene`` refuses it), at ``--l-max``, or after ``--stop-after`` (5) failures in a row.

Writes ``benchmarks/results/edit_boundaries.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from editmp.demos import generate_demos
from editmp.edit import edit
from editmp.model import load_model
from editmp.tasks import get_task
from safety import CollisionChecker, InvalidInputError
from safety.scene import atomic_write_text

ROOT = Path(__file__).resolve().parents[1]
WIDTHS = (0.02, 0.035, 0.05, 0.065, 0.08)
GAP = 0.10
GOAL = (-0.30, 0.08)


def boundaries(model, ve: np.ndarray, widths=WIDTHS, step: float = 0.01, l_max: float = 0.40,
               stop_after: int = 5) -> list[dict]:
    """Table IV rows for ``avoid``: per width W, L_max^D from the demonstrations' ve (N, 5) and L_max^G
    from editing with ``model`` towards ever longer L (see the module docstring); the scan of a W
    stops after ``stop_after`` failures in a row (failing edits are the slow ones: they retry)."""
    task = get_task("avoid")
    rows = []
    for W in widths:
        near = np.abs(ve[:, 0] - W) <= 0.0075
        l_d = float(ve[near, 1].max()) if near.any() else float("nan")
        first_fail, best, tried, reason, in_row = None, None, 0, "", 0
        for L in np.arange(0.0, l_max + 1e-9, step):
            if in_row >= stop_after:
                reason = f"{stop_after} failures in a row up to L = {L - step:.2f}"
                break
            try:
                scene = task.make_scene(W, float(L), GAP, *GOAL)
            except InvalidInputError as e:
                reason = f"scene refused at L = {L:.2f}: {e}"
                break
            tried += 1
            checker = CollisionChecker(scene)
            r = edit(model, scene, checker=checker)
            ok = r.success and task.success(r.waypoints, scene, checker).ok
            in_row = 0 if ok else in_row + 1
            if ok:
                best = float(L)
            elif first_fail is None:
                first_fail = float(L)
        l_g = (first_fail - step) if first_fail is not None else best
        rows.append({"W": W, "demos_in_bin": int(near.sum()), "L_max_D": round(l_d, 4),
                     "L_max_G": None if l_g is None or l_g < 0 else round(l_g, 4),
                     "L_longest_success": best, "first_failure_L": first_fail, "scenes_tried": tried,
                     "stopped": reason or f"reached --l-max {l_max}"})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", type=float, default=0.01)
    ap.add_argument("--l-max", type=float, default=0.40)
    ap.add_argument("--stop-after", type=int, default=5, help="stop a width's scan after this many failures in a row")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "edit_boundaries"))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    task = get_task("avoid")
    model = load_model("avoid")
    demos, _ = generate_demos("avoid", 512, "high", seed=0)
    ve = np.array([task.ve(s) for s in demos.scenes])  # (N, 5): W, L, gap, x_G, y_G
    rows = boundaries(model, ve, WIDTHS, args.step, args.l_max, args.stop_after)
    res = {"gap": GAP, "goal": GOAL, "step": args.step, "mode": "fast", "rows": rows,
           "seconds": round(time.perf_counter() - t0, 1)}
    out = Path(args.out)
    atomic_write_text(out.with_suffix(".json"), json.dumps(res, indent=1) + "\n")
    md = ["# Table IV: editing boundaries for avoid (measured by benchmarks/edit_boundaries.py)", "",
          f"gap {GAP} m, goal {GOAL}, L step {args.step} m, fast editing, success = edit within eta and raw success.",
          "", "| W [m] | demos in bin | L_max^D [m] | L_max^G [m] | longest success [m] | stopped |",
          "|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['W']:.3f} | {r['demos_in_bin']} | {r['L_max_D']:.3f} | {r['L_max_G']} | "
                  f"{r['L_longest_success']} | {r['stopped']} |")
    atomic_write_text(out.with_suffix(".md"), "\n".join(md) + "\n")
    print(f"wrote {out.with_suffix('.json')} and .md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
