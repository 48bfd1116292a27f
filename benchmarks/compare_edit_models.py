"""Fast editing with the shipped model against another model of the same task, side by side.

    python benchmarks/compare_edit_models.py TASK MODEL.pt [--n 100] [--label NAME]
    python benchmarks/compare_edit_models.py TASK shipped --set jacobian=broyden [--base FILE]

MODEL (and ``--base``, default the shipped model) is a model file or ``shipped``; ``--set
KEY=VALUE`` (repeatable) changes the :class:`~editmp.edit.EditConfig` of MODEL's edits only, so
that one model can be compared with itself under two settings.

For ``--n`` unseen high-variance scenes (``sample_scene(task, "high", seed=100000 + i)``, as
``bench_editing.py``), both models edit every scene with ``mode="fast"`` (default
:class:`~editmp.edit.EditConfig`), one after the other, so that they see the same machine load.
Reported per model (``base_result``, ``other``): edit success, raw success (``task.success`` of
the edited waypoints), median and p95 wall time (the scene's checker is built inside each edit),
mean Levenberg-Marquardt steps (retries included). One thread; the latent banks are built before
timing. Used for the latent dimension comparison of ``benchmarks/ablate_latent.py`` (its models
are not committed: train them with ``ablate_latent.py --save-models DIR``) and for the A/Bs of
fast editing's settings (docs/design_notes.md). Writes
``benchmarks/results/compare_edit_models.json`` under the key ``TASK/LABEL``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._results import merge_result  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "compare_edit_models.json"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("task", choices=["rectangle", "avoid", "chair"])
    ap.add_argument("model", help="a model file, or 'shipped'")
    ap.add_argument("--base", default="shipped", help="the model compared against (a file, or 'shipped')")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="EditConfig field for MODEL's edits (repeatable)")
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--label", default=None)
    args = ap.parse_args(argv)

    import torch

    import editmp
    from dataclasses import fields

    from editmp.edit import EditConfig, edit, latent_bank
    from editmp.model import load_model
    from safety import InvalidInputError

    torch.set_num_threads(1)
    task = editmp.get_task(args.task)

    def get(name):
        m = editmp.load_model(args.task) if name == "shipped" else load_model(name)
        if m.task != args.task:
            raise SystemExit(f"{name} is a model of {m.task!r}, not {args.task!r}")
        return m

    types = {f.name: f.type for f in fields(EditConfig)}
    changes = {}
    for kv in args.set:
        k, _, v = kv.partition("=")
        if k not in types:
            raise SystemExit(f"--set {kv}: EditConfig has no field {k!r} (fields: {sorted(types)})")
        t = types[k]
        t = t.replace(" | None", "") if isinstance(t, str) else t  # optional fields take a value here
        try:
            changes[k] = v if t in ("str", str) else (float(v) if t in ("float", float) else int(v))
        except ValueError:
            raise SystemExit(f"--set {kv}: EditConfig.{k} takes a {t}, got {v!r}") from None
    try:
        configs = {"base": EditConfig(), "other": EditConfig(**changes)}
    except InvalidInputError as e:
        raise SystemExit(f"--set: {e}") from None
    models = {"base": get(args.base), "other": get(args.model)}
    for m in models.values():
        latent_bank(m)
    rows = {k: [] for k in models}
    for i in range(args.n):
        scene = task.sample_scene("high", 100000 + i)
        for k, m in models.items():
            t0 = time.perf_counter()
            r = edit(m, scene, config=configs[k])
            dt = time.perf_counter() - t0
            rows[k].append((dt, r.success, task.success(r.waypoints, scene).ok, r.iterations))
    out = {"n": args.n, "model": str(args.model), "base": str(args.base), "set": changes, "threads": 1}
    for k, v in rows.items():
        a = np.array(v, float)
        out[k if k == "other" else "base_result"] = {"latent": models[k].latent, "success": float(a[:, 1].mean()), "raw_success": float(a[:, 2].mean()),
                  "median_ms": round(float(np.median(a[:, 0]) * 1e3), 1),
                  "p95_ms": round(float(np.percentile(a[:, 0], 95) * 1e3), 1),
                  "mean_iterations": round(float(a[:, 3].mean()), 2)}
        o = out[k if k == "other" else "base_result"]
        print(f"{args.task} {k} (latent {models[k].latent}): raw {o['raw_success'] * 100:.1f} %, "
              f"median {o['median_ms']} ms, p95 {o['p95_ms']} ms, {o['mean_iterations']} steps", flush=True)
    merge_result(OUT, f"{args.task}/{args.label or Path(args.model).stem}", out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
