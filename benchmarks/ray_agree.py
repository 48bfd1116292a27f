"""Same seeds, same figures: ``benchmarks/tables.py --quick`` locally and on Ray, every record compared.

    python benchmarks/ray_agree.py                    # both quick runs, a few minutes each
    python benchmarks/ray_agree.py --tables-args "--methods ProMP,DMP --sets avoid/high --scenes 4"

Runs ``tables.py --quick --retrain`` twice, each as its own process and each training EditMP's
avoid/low model itself (``--retrain``): once on ``--workers`` local processes, once with ``--ray``
(a local Ray with ``--workers`` CPUs). Then compares, exactly (floats bit for bit, NaN equal to NaN):

- every field of every record (one per set, method and scene; ``--records-json``) except the wall
  times ``tables.TIMING_FIELDS``;
- every figure of the two ``tables.json`` (summaries, Tables III and IV) except wall times and
  how the run was started (:data:`NOT_COMPARED`).

Writes ``benchmarks/results/ray_agree.json`` (``--results``): commit, date, host, Ray's version,
the commands, how many records and fields were compared, every difference found (none expected),
both runs' wall times and the host's load average before and after each (other work on the host
slows a run: the wall times compare the engines only on an otherwise idle host). Exit status 0 when the runs agree, 1 when they do not.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: keys of tables.json that are wall times or say how the run was started: not compared
NOT_COMPARED = {"median_generate_ms", "median_certified_plan_ms", "inversion_s", "fit_seconds", "phases_s",
                "wall_min", "command", "ray", "workers", "figures", "evaluate_s"}


def same(a, b) -> bool:
    """Exactly equal, NaN equal to NaN (floats compared bit for bit through ==)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def compare_records(local: list[dict], ray: list[dict], skip) -> tuple[int, int, list[dict]]:
    """(records compared, fields compared, differences) of two record lists sorted alike."""
    diffs, fields = [], 0
    if len(local) != len(ray):
        diffs.append({"what": "record count", "local": len(local), "ray": len(ray)})
    for a, b in zip(local, ray):
        key = [a.get("set"), a.get("method"), a.get("protocol"), a.get("seed")]
        for k in sorted(set(a) | set(b)):
            if k in skip:
                continue
            fields += 1
            if k not in a or k not in b or not same(a[k], b[k]):
                diffs.append({"record": key, "field": k, "local": repr(a.get(k))[:80], "ray": repr(b.get(k))[:80]})
    return min(len(local), len(ray)), fields, diffs


def compare_json(a, b, path: str = "") -> tuple[int, list[dict]]:
    """(values compared, differences) of two JSON documents, keys of :data:`NOT_COMPARED` left out."""
    if isinstance(a, dict) and isinstance(b, dict):
        n, diffs = 0, []
        for k in sorted(set(a) | set(b)):
            if k in NOT_COMPARED:
                continue
            if k not in a or k not in b:
                diffs.append({"path": f"{path}/{k}", "local": repr(a.get(k))[:80], "ray": repr(b.get(k))[:80]})
                continue
            m, d = compare_json(a[k], b[k], f"{path}/{k}")
            n, diffs = n + m, diffs + d
        return n, diffs
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        n, diffs = 0, []
        for i, (x, y) in enumerate(zip(a, b)):
            m, d = compare_json(x, y, f"{path}[{i}]")
            n, diffs = n + m, diffs + d
        return n, diffs
    return 1, ([] if same(a, b) else [{"path": path, "local": repr(a)[:80], "ray": repr(b)[:80]}])


def _rel(arg: str) -> str:
    """A path inside the repository as relative to it (the results name no machine's folders)."""
    return arg[len(str(ROOT)) + 1:] if arg.startswith(str(ROOT) + os.sep) else arg


def run_tables(args: list[str]) -> float:
    """Run tables.py with ``args`` as a process (its progress on this terminal); its wall time [min]."""
    cmd = [sys.executable, str(ROOT / "benchmarks" / "tables.py"), *args]
    print("$ " + " ".join(shlex.quote(_rel(c)) for c in ["python", "benchmarks/tables.py", *args]), flush=True)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT)
    if r.returncode == 130:
        raise KeyboardInterrupt
    if r.returncode != 0:
        raise SystemExit(f"ray_agree.py: tables.py {' '.join(args)} failed with status {r.returncode}")
    return (time.perf_counter() - t0) / 60


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2, help="local processes, and the local Ray's CPUs (default 2)")
    ap.add_argument("--tables-args", default="", help="more arguments for both tables.py runs (default none)")
    ap.add_argument("--out", default=str(ROOT / "out" / "ray_agree"), help="the runs' output folders go here")
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "ray_agree.json"))
    args = ap.parse_args(argv)
    import ray

    from benchmarks.tables import TIMING_FIELDS
    from safety.scene import atomic_write_text

    out = Path(args.out)
    base = ["--quick", "--retrain", "--workers", str(args.workers), *shlex.split(args.tables_args)]
    runs = {"local": [*base, "--out", str(out / "local"), "--records-json", str(out / "local" / "records.json")],
            "ray": [*base, "--ray", "--out", str(out / "ray"), "--records-json", str(out / "ray" / "records.json")]}
    wall, load = {}, {}
    try:
        for name, a in runs.items():
            before = os.getloadavg()[0]
            wall[name] = round(run_tables(a), 2)
            load[name] = {"before": round(before, 2), "after": round(os.getloadavg()[0], 2)}  # 1-minute averages
    except KeyboardInterrupt:
        print("ray_agree.py: interrupted; nothing written", file=sys.stderr)
        return 130
    rec = {n: json.loads((out / n / "records.json").read_text()) for n in runs}
    n_rec, n_fields, rec_diffs = compare_records(rec["local"], rec["ray"], set(TIMING_FIELDS))
    tab = {n: json.loads((out / n / "tables.json").read_text()) for n in runs}
    n_vals, tab_diffs = compare_json(tab["local"], tab["ray"])
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                                capture_output=True, text=True).stdout.strip())
    res = {"commit": commit + ("+changes" if dirty else ""), "date": time.strftime("%Y-%m-%d"),
           "host": socket.gethostname(), "cpus": os.cpu_count(), "ray": ray.__version__,
           "commands": {n: "python benchmarks/tables.py " + " ".join(shlex.quote(_rel(x)) for x in a)
                        for n, a in runs.items()},
           "load_average": load,
           "records_compared": n_rec, "record_fields_compared": n_fields,
           "fields_not_compared": list(TIMING_FIELDS), "record_differences": rec_diffs[:50],
           "n_record_differences": len(rec_diffs),
           "tables_json_values_compared": n_vals, "tables_json_not_compared": sorted(NOT_COMPARED),
           "tables_json_differences": tab_diffs[:50], "n_tables_json_differences": len(tab_diffs),
           "agree": not rec_diffs and not tab_diffs, "wall_min": wall}
    atomic_write_text(Path(args.results), json.dumps(res, indent=1) + "\n")
    print(f"{n_rec} records ({n_fields} fields) and {n_vals} tables.json values compared: "
          f"{len(rec_diffs)} record and {len(tab_diffs)} tables.json differences; wall time local "
          f"{wall['local']} min, Ray {wall['ray']} min; wrote {args.results}")
    return 0 if res["agree"] else 1


if __name__ == "__main__":
    sys.exit(main())
