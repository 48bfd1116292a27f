"""How much the via-points give a ProMP: raw success on avoid with and without them.

    python benchmarks/baselines_via.py [--n 100]

ProMP (``ProMPBaseline``, EM) fitted on ``generate_demos("avoid", 512, variance, seed=0)``,
conditioned on start, via-point and goal (``protocol="via"``) or on start and goal only
(``protocol="paper"``, written as ``no_via``), over n scenes ``sample_scene("avoid", variance,
300000 + i)``; raw = ``task.success``. Writes ``benchmarks/results/baselines_via.json``.
``benchmarks/tables.py`` shows both protocols for every baseline.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "baselines_via.json"))
    args = ap.parse_args(argv)
    import numpy as np

    import editmp
    from editmp.baselines import BaselineFailed, ProMPBaseline
    from editmp.tasks import get_task
    from safety.scene import atomic_write_text

    task = get_task("avoid")
    res = {"n": args.n, "scenes": "sample_scene('avoid', variance, 300000 + i)"}
    for variance in ("high", "low"):
        demos, _ = editmp.generate_demos("avoid", 512, variance, seed=0)
        for protocol in ("via", "paper"):
            t0 = time.perf_counter()
            b = ProMPBaseline(protocol=protocol).fit(demos)
            fit_s = time.perf_counter() - t0
            ok = []
            for i in range(args.n):
                scene = task.sample_scene(variance, 300000 + i)
                try:
                    ok.append(task.success(b.generate(scene), scene).ok)
                except BaselineFailed:
                    ok.append(False)
            key = f"{variance}/{'via' if protocol == 'via' else 'no_via'}"
            res[key] = {"raw_success": round(float(np.mean(ok)), 3), "fit_s": round(fit_s, 1)}
            print(key, res[key], flush=True)
    atomic_write_text(args.out, json.dumps(res, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
