"""Benchmark of the clearance NLP's path certificate (``postproc.nlp._certify``) against another revision.

    python benchmarks/bench_certify_path.py --against REV [--n 30] [--reps 3]
        [--results benchmarks/results/certify_path.json]

Captures every certification chair's nudge makes in warm ``plan()`` calls of ``--n`` scenes
(``sample_scene("chair", "high", seed=300000 + i)``, after 3 warm-up plans), then certifies each
captured path again with this tree's ``postproc/nlp.py`` and with REV's (``git show
REV:postproc/nlp.py`` loaded as a second module of this process, beside this tree's other
modules), alternating which goes first, ``--reps`` times. Times are CPU times per call
(``time.process_time``: the host is shared; compare ratios, not runs). Reported: the calls, each
side's median and mean per call, the ratio of the sums and the median of the per-call ratios, and
how many certificates differ in anything (decision, reason, samples, smallest clearance, frames,
bounds, motion bounds, which bounds are exact, and the slot candidates the nudge takes from the
certificate), compared bit for bit. One thread (OMP_NUM_THREADS=1 as for bench_plan).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._results import merge_result  # noqa: E402

SEED0 = 300000


def _load(rev: str):
    """REV's postproc/nlp.py as the module ``postproc._nlp_at_rev`` (its relative imports: this tree's)."""
    src = subprocess.run(["git", "show", f"{rev}:postproc/nlp.py"], cwd=ROOT, check=True, capture_output=True,
                         text=True).stdout
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as f:
        f.write(src)
    try:
        spec = importlib.util.spec_from_file_location("postproc._nlp_at_rev", f.name)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = mod
        spec.loader.exec_module(mod)
    finally:
        os.unlink(f.name)
    return mod


def _capture(n: int, tqdm) -> list:
    """(scene, waypoints, knots, breaks, margin, per_segment) of each _certify call in n warm chair plans."""
    import editmp
    import postproc.nlp as N

    cases, cur = [], {}
    orig = N._certify

    def spy(w, path, margin, per_segment, *a, **k):
        cases.append((cur["scene"], np.array(path.waypoints), np.array(path.knots), path.breaks, margin, per_segment))
        return orig(w, path, margin, per_segment, *a, **k)

    for i in range(3):
        editmp.plan(editmp.sample_scene("chair", "high", seed=SEED0 + 100 + i))
    N._certify = spy
    try:
        for i in tqdm(range(n), desc="plans", disable=None):
            cur["scene"] = editmp.sample_scene("chair", "high", seed=SEED0 + i)
            editmp.plan(cur["scene"])
    finally:
        N._certify = orig
    return cases


def _same(a, b, near_a, near_b) -> bool:
    eq = np.array_equal
    return (a.ok == b.ok and a.reason == b.reason and a.where == b.where and a.min_clearance == b.min_clearance
            and eq(a.s, b.s) and eq(a.F, b.F) and eq(a.lb, b.lb) and eq(a.D, b.D)
            and eq(a.samples.level, b.samples.level) and near_a == near_b)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", required=True, help="a git revision whose postproc/nlp.py is compared")
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "certify_path.json"))
    args = ap.parse_args(argv)
    from tqdm import tqdm

    import postproc.nlp as N
    from postproc.path import JointPath

    try:
        before = _load(args.against)
        cases = _capture(args.n, tqdm)
        paths = [JointPath(c[1], c[2], c[3]) for c in cases]
        sides = (N, before)

        def run(mod, i):
            c = cases[i]
            return mod._certify(mod._world(c[0]), paths[i], c[4], c[5])

        differ = 0
        for i, c in enumerate(cases):  # agreement (and a warm-up of both sides)
            a, b = run(N, i), run(before, i)
            # the slot candidates (violated, priority, s, body, box, motion bound; not the frames)
            na = [x[:3] + x[4:] for x in N._near(a, N._world(c[0]), c[4], 1e-3)]
            nb = [x[:3] + x[4:] for x in before._near(b, before._world(c[0]), c[4], 1e-3)]
            differ += not _same(a, b, na, nb)
        T = np.zeros((2, args.reps, len(cases)))
        for r in tqdm(range(args.reps), desc="timing", disable=None):
            for i in range(len(cases)):
                for s in ((0, 1) if (r + i) % 2 == 0 else (1, 0)):
                    t0 = time.process_time()
                    run(sides[s], i)
                    T[s, r, i] = time.process_time() - t0
        T *= 1e3
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                text=True).stdout.strip()
        res = {"commit": commit, "date": time.strftime("%Y-%m-%d"), "host": os.uname().nodename,
               "against": args.against, "plans": args.n, "calls": len(cases), "reps": args.reps,
               "this_ms": {"median": round(float(np.median(T[0])), 3), "mean": round(float(T[0].mean()), 3)},
               "before_ms": {"median": round(float(np.median(T[1])), 3), "mean": round(float(T[1].mean()), 3)},
               "ratio_of_sums": round(float(T[1].sum() / T[0].sum()), 3),
               "median_per_call_ratio": round(float(np.median(T[1] / T[0])), 3),
               "certificates_differing": int(differ)}
        print(res, flush=True)
        path = merge_result(Path(args.results), f"chair:{args.against}", res)
        print(f"wrote {path}")
    except KeyboardInterrupt:
        print("interrupted: nothing written", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
