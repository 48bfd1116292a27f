"""The paper's tables, raw and certified: EditMP against the baselines (issue 6), in both protocols.

    python benchmarks/tables.py            # the full run: 512 demonstrations, 500 test scenes per set
    python benchmarks/tables.py --quick    # 32 demonstrations, 20 scenes, short training: minutes
    python benchmarks/tables.py --protocol paper   # one protocol only (default: both, side by side)

What it does, every number produced by the run (none typed in, the paper's beside them):

1. Training sets: ``generate_demos(task, N, variance, seed=0)`` for avoid/high, avoid/low,
   chair/high and rectangle/high (N = 512; the shipped models' training sets are the high-variance
   ones of seed 0). RRTConnect is not run on the rectangle (it plans to a goal; a rectangle is a
   shape to draw).
2. Methods, each fitted on each set (in parallel processes): EditMP (the shipped model for the
   high-variance sets; for avoid/low a generator trained here on the low-variance set for
   ``--steps-low`` steps, a fixed number so that the model is the same wherever it is trained, or the
   one an earlier run trained so in the work folder ``out/tables_work``, unless ``--retrain``),
   ProMP, DMP, AdaptProMP, KMP, GAMP (``editmp.baselines``) and the RRTConnect planner pipeline
   (learns nothing). DMP is not run on the rectangle either: a
   point-to-point primitive cannot take the rectangle's corner points, which are the task's target.
   Protocols (``--protocol``, ``editmp.baselines.conditioning``): "paper" conditions each baseline
   on what the paper's were given, the start and the target (DMP the goal, ProMP and KMP the start
   and end points, AdaptProMP also the obstacles, GAMP its condition without via-points,
   RRTConnect start, goal and obstacles); "via" also on the task's via-points that ve implies
   (avoid's corridor centre, chair's apex). The rectangle's corner points are its target: both
   protocols give them. A method whose result does not depend on the protocol (EditMP, DMP,
   RRTConnect, and every method on the rectangle) is fitted and evaluated once and shown under
   both; GAMP, whose fit takes its condition, is fitted once per protocol; ProMP, AdaptProMP and
   KMP are fitted once and evaluated under each protocol.
3. Test scenes: ``sample_scene(task, variance, 500000 + i)``, the set's own distribution (the low-
   variance training set is tested on low-variance scenes), never a training scene.
4. Per method and scene, in parallel processes:
   - raw: ``method.generate(scene)`` -> 8 waypoints, judged by ``task.success`` (joint-linear path
     between them, TASKS.md); its wall time; and the raw path's own figures
     (``benchmarks/executed.py`` on ``editmp.tasks.dense_path`` of the waypoints: the same figures
     as the executed path's, of the motion the raw success judges).
   - certified: the waypoints through the post-processing (EditMP: ``editmp.plan``, which edits again
     with its own retry from a second latent bank; a baseline: ``editmp.postprocess``: NLP, time
     law, certificate), then ``task.final_checks`` on the final trajectory (end, plane, tilt: the
     criteria that the certificate's clearance and limits do not cover). A scene counts when the
     certificate holds and the final checks pass. Planning time = generate + post-processing.
     What the certified motion does on every sample (``benchmarks/executed.py``, DH kinematics and
     the scene's own numbers: plane, edges, carrying height, descent line, end error), how far the
     nudge moved the method's waypoints, and the motion's duration are reported beside.
5. Table III: coverage (GAN inversion, 10 mm and 5 mm) of each shipped model on its N training
   demonstrations. Table IV: editing boundaries for avoid (``benchmarks/edit_boundaries.py``).
6. Pictures like the paper's Fig. 6: the TCP paths of every method over the same scenes.
7. Under each set's table a paragraph, made from the measured numbers by :func:`describe`: who
   leads raw success per protocol, what the paper protocol changes per method, the certified range,
   the largest nudge, the fastest planning, and where EditMP does not lead.

Writes ``<out>/tables.md``, ``tables.json``, ``tables_records.csv.gz`` (one row per method,
protocol and scene; protocol "both" for a method evaluated once) and ``fig6_<task>.png``;
``--records-json FILE`` also every record at full precision.

Where it runs (``editmp.parallel.Engine``): ``--workers`` local processes, or with ``--ray [ADDRESS]``
Ray tasks on a local Ray (``--workers`` CPUs) or a running cluster (``docs/cluster.md``). Every job
runs on one thread and every method's result depends only on its inputs (seeds, fixed step counts),
so the records are the same wherever the jobs ran, bar the timing fields (``gen_ms``, ``plan_ms``,
``eval_ms``, the fit seconds; ``benchmarks/ray_agree.py`` checks it).

Default ``--out``: ``benchmarks/results`` for the full run, ``out/tables_quick`` for ``--quick``
(so that a quick run never replaces the committed results).
"""

from __future__ import annotations

import argparse
import csv
import gzip
import io
import json
import math
import os
import pickle
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

ROOT = Path(__file__).resolve().parents[1]
SETS = {"avoid/high": ("avoid", "high"), "avoid/low": ("avoid", "low"), "chair/high": ("chair", "high"),
        "rectangle/high": ("rectangle", "high")}
METHODS = ("EditMP", "ProMP", "DMP", "AdaptProMP", "KMP", "GAMP", "RRTConnect")
#: the protocols in the order the tables show them (editmp.baselines.PROTOCOLS)
PROTOCOLS = ("paper", "via")
#: methods that do not apply to a set, and why (written under its table)
NOT_FOR = {"rectangle/high": {
    "RRTConnect": "a planner from a start to a goal; the rectangle is a shape to draw",
    "DMP": "a point-to-point primitive: it takes start and goal, not the rectangle's corner points, which are "
           "the task's target"}}
#: the executed-path figures shown per task (benchmarks/executed.py), in this order
PATH_FIGURES = {"avoid": ("height_mm", "tilt_deg", "end_mm"),
                "chair": ("approach_line_mm", "vertical_descent_mm", "end_mm", "end_tilt_deg"),
                "rectangle": ("plane_mm", "edge_mm", "orientation_deg", "end_mm")}
SCENE_SEED = 500000  # baselines' defaults were chosen on 300000+ and 400000+ scenes: never these
# The paper's success rates (TASKS.md), shown beside ours; methods the paper did not run have none.
PAPER = {
    "avoid/high": {"ProMP": 0.054, "GAMP": 0.106, "KMP": 0.774, "EditMP": 0.974},
    "avoid/low": {"ProMP": 0.058, "GAMP": 0.906, "KMP": 1.0, "EditMP": 1.0},
    "chair/high": {"AdaptProMP": 0.094, "GAMP": 0.046, "KMP": 0.042, "EditMP": 0.916},
}
PAPER_COVERAGE = {"cov10": 0.9961, "cov5": 0.8398}
PAPER_TABLE_IV = "L_max^G about 0.240-0.260 m against L_max^D 0.103-0.198 m (W 40..180 mm; larger obstacles)"
FIG_SCENES = 3  # scenes per set drawn in the Fig. 6 pictures

#: record fields that are wall times, different from run to run; every other field is the same
TIMING_FIELDS = ("gen_ms", "plan_ms", "eval_ms")


# ----------------------------------------------------------------------------- methods
def method_class(name: str):
    """The class of a method by its table name (:data:`editmp.baselines.METHODS`)."""
    import editmp.baselines as bl

    return getattr(bl, bl.METHODS[name])


def make_method(name: str, quick: bool, protocol: str | None = None):
    """An unfitted method by its table name; ``protocol`` for a method that takes via-points (else ignored)."""
    import editmp.baselines as bl

    kw = {"protocol": protocol} if protocol is not None and method_class(name).takes_via else {}
    if name == "GAMP" and quick:
        return bl.GAMPBaseline(bl.GAMPConfig(steps=200), **kw)
    return method_class(name)(**kw)


def plan_units(set_keys, names, protocols) -> tuple[list, list]:
    """What a run fits and evaluates, with nothing done twice that gives the same result.

    Returns (fits, evals): fits [(set, label, method, fit protocol or None)], evals [(set, label,
    protocol)]. ``label`` names one fitted method: its name, or ``name@protocol`` where the fit
    depends on the protocol (GAMP on avoid and chair: one fit per protocol). The evaluation protocol
    is "paper" or "via", or "both" where the result does not depend on it: a method that takes no
    via-points (EditMP, DMP, RRTConnect) and every method on a task whose protocols agree (the
    rectangle), fitted and evaluated once and shown under both.
    """
    from editmp.baselines import protocols_agree

    fits, evals = [], []
    for k in set_keys:
        for m in names:
            if m in NOT_FOR.get(k, {}):
                continue
            cls = method_class(m)
            if not cls.takes_via or protocols_agree(SETS[k][0]):
                fits.append((k, m, m, None))
                evals.append((k, m, "both"))
            elif cls.fit_takes_via:
                for p in protocols:
                    fits.append((k, f"{m}@{p}", m, p))
                    evals.append((k, f"{m}@{p}", p))
            else:
                fits.append((k, m, m, None))
                evals.extend((k, m, p) for p in protocols)
    return fits, evals


def _fit_job(demo_sets: dict, args):
    """Fit one method on one training set (``demo_sets``: every set's Demos, shared by the jobs);
    returns (set, label, pickled method, seconds, error)."""
    set_key, label, quick, steps_low, name, protocol = args
    import torch

    torch.set_num_threads(1)
    from editmp.baselines.editmp_method import EditMPMethod

    t0 = time.perf_counter()
    try:
        demos = demo_sets[set_key]
        if name == "EditMP":
            task, variance = SETS[set_key]
            if variance == "high":
                m = EditMPMethod(task)  # the shipped model, trained on this very set (seed 0, N = 512)
            else:  # a fixed number of steps: the same model on any machine, any worker
                m = EditMPMethod().fit(demos, steps=steps_low, seed=0)
        else:
            m = make_method(name, quick, protocol).fit(demos)
        return set_key, label, pickle.dumps(m), time.perf_counter() - t0, ""
    except Exception as e:  # a method that cannot be fitted is reported, not hidden
        return set_key, label, None, time.perf_counter() - t0, f"{type(e).__name__}: {e}"


# ----------------------------------------------------------------------------- evaluation
def evaluate(method, scene, keep_tau: bool = False) -> dict:
    """Raw and certified result of one method in one scene (see the module docstring)."""
    from editmp.baselines import BaselineFailed
    from editmp.baselines.editmp_method import EditMPMethod
    from editmp.plan import PlanningError, postprocess
    from editmp.tasks import dense_path, get_task
    from safety import CollisionChecker, EditMPError

    from benchmarks.executed import figures

    task = get_task(scene.task)
    rec = {"raw": False, "raw_reason": "", "gen_ms": float("nan"), "certified": False, "cert_stage": "",
           "cert_reason": "", "plan_ms": float("nan"), "min_clearance_mm": float("nan"), "nudge_mm": float("nan"),
           "duration_s": float("nan"), "eval_ms": float("nan")}
    t0 = time.perf_counter()
    try:
        tau = method.generate(scene)
    except BaselineFailed as e:
        rec.update(gen_ms=(time.perf_counter() - t0) * 1e3, raw_reason=f"generate: {e}"[:200], cert_stage="generate",
                   cert_reason=str(e)[:200], eval_ms=(time.perf_counter() - t0) * 1e3)
        return rec
    gen_s = time.perf_counter() - t0
    rec["gen_ms"] = gen_s * 1e3
    if keep_tau:
        rec["tau"] = np.asarray(tau).tolist()
    # the raw waypoints' own path (joint-linear, what the raw success judges), by the same judge
    rec.update({f"rawpath_{k}": v for k, v in figures(scene.to_dict(), dense_path(np.asarray(tau, float))).items()})
    checker = CollisionChecker(scene)
    rep = task.success(tau, scene, checker)
    rec["raw"] = bool(rep.ok)
    rec["raw_reason"] = "" if rep.ok else next(k for k, v in rep.checks.items() if not v)
    t1 = time.perf_counter()
    try:
        if isinstance(method, EditMPMethod):
            p = method.plan(scene)  # edits again (with its retry); its time replaces the raw edit's
            plan_s = time.perf_counter() - t1
        else:
            p = postprocess(scene, tau)
            plan_s = gen_s + time.perf_counter() - t1
        fin = task.final_checks(p.trajectory.q, p.waypoints, scene)
        rec["plan_ms"] = plan_s * 1e3
        rec["min_clearance_mm"] = p.certificate.min_clearance * 1e3
        rec["nudge_mm"] = p.nudge_move * 1e3
        rec["duration_s"] = p.trajectory.duration
        rec.update({f"path_{k}": v for k, v in figures(scene.to_dict(), p.trajectory.q).items()})
        rec["certified"] = bool(fin.ok)
        if not fin.ok:
            rec.update(cert_stage="final_checks", cert_reason=fin.reason[:200])
    except PlanningError as e:
        rec.update(cert_stage=e.stage, cert_reason=e.reason[:200])
    except EditMPError as e:  # CollisionError / UnreachableError at the check stage, InvalidInputError
        rec.update(cert_stage="check", cert_reason=f"{type(e).__name__}: {e}"[:200])
    rec["eval_ms"] = (time.perf_counter() - t0) * 1e3
    return rec


def _eval_job(fitted: dict, args):
    """Evaluate one fitted method (its label) under one protocol ("both": once for both) on a chunk of
    scene seeds (``fitted``: every pickled method, shared by the jobs)."""
    set_key, label, protocol, seeds = args
    import editmp

    task, variance = SETS[set_key]
    method = pickle.loads(fitted[(set_key, label)])  # a fresh copy per chunk: nothing carried from chunk to chunk
    if protocol in PROTOCOLS:
        method = method.with_protocol(protocol)
    name = label.split("@")[0]
    out = []
    for i, seed in enumerate(seeds):
        scene = editmp.sample_scene(task, variance, seed=seed)
        rec = evaluate(method, scene, keep_tau=(seed - SCENE_SEED) < FIG_SCENES)
        rec.update(set=set_key, method=name, protocol=protocol, seed=seed)
        out.append(rec)
    return out


# ----------------------------------------------------------------------------- tables
#: the executed-path figure each set's paragraph speaks of (the task's own geometry)
PRIMARY_FIGURE = {"avoid": "height_mm", "chair": "approach_line_mm", "rectangle": "edge_mm"}


def _summary(rows: list[dict]) -> dict:
    n = len(rows)
    if n == 0:
        return {"n": 0}
    gen = np.array([r["gen_ms"] for r in rows], float)
    plan = np.array([r["plan_ms"] for r in rows if r["certified"]], float)
    raw_fail, cert_fail = {}, {}
    for r in rows:
        if not r["raw"]:
            k = r["raw_reason"].split(":")[0]
            raw_fail[k] = raw_fail.get(k, 0) + 1
        if not r["certified"]:
            cert_fail[r["cert_stage"]] = cert_fail.get(r["cert_stage"], 0) + 1
    ok = [r for r in rows if r["certified"]]
    path = {}
    for k in sorted({k for r in ok for k in r if k.startswith("path_")}):
        v = np.array([r[k] for r in ok if k in r], float)
        path[k[5:]] = {"median": float(f"{np.median(v):.4g}"), "max": float(f"{v.max():.4g}")}
    raw_path = {}  # every generated movement's raw path, certified or not
    for k in sorted({k for r in rows for k in r if k.startswith("rawpath_")}):
        v = np.array([r[k] for r in rows if k in r], float)
        raw_path[k[8:]] = {"median": float(f"{np.median(v):.4g}"), "p95": float(f"{np.percentile(v, 95):.4g}")}
    nud = np.array([r["nudge_mm"] for r in ok], float)
    ev = np.array([r.get("eval_ms", np.nan) for r in rows], float)
    return {"n": n, "protocol": rows[0].get("protocol", "both"),
            "raw_success": round(float(np.mean([r["raw"] for r in rows])), 4),
            "certified_success": round(float(np.mean([r["certified"] for r in rows])), 4),
            "median_generate_ms": round(float(np.nanmedian(gen)), 2) if np.isfinite(gen).any() else None,
            "median_certified_plan_ms": round(float(np.median(plan)), 1) if len(plan) else None,
            "raw_failures": raw_fail, "certified_failures": cert_fail,
            "raw_path": raw_path, "executed_path": path,
            "nudge_mm": ({"median": round(float(np.median(nud)), 2), "p95": round(float(np.percentile(nud, 95)), 2)}
                         if len(nud) else {}),
            "median_duration_s": round(float(np.median([r["duration_s"] for r in ok])), 2) if ok else None,
            "evaluate_s": round(float(np.nansum(ev)) / 1e3, 1)}


def summarise(records: list[dict], protocols) -> dict:
    """{set: {method: {protocol: summary}}} of the records, in the order of SETS, METHODS and ``protocols``.

    A method evaluated once (protocol "both") has the same summary under each protocol; its
    summary's "protocol" says "both".
    """
    groups: dict = {}
    for r in records:
        groups.setdefault((r["set"], r["method"], r["protocol"]), []).append(r)
    sets: dict = {}
    for k in SETS:
        for m in METHODS:
            byp = {}
            for p in protocols:
                rows = groups.get((k, m, p)) or groups.get((k, m, "both"))
                if rows:
                    byp[p] = _summary(rows)
            if byp:
                if len(byp) > 1 and all(s["protocol"] == "both" for s in byp.values()):
                    first = next(iter(byp.values()))
                    byp = {p: first for p in byp}  # one summary, shown under both
                sets.setdefault(k, {})[m] = byp
    return sets


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def _ms(x) -> str:
    return "-" if x is None else f"{x:.0f}"


def _units(per: dict) -> list[tuple[str, str, dict]]:
    """(method, protocol, summary) of one set: one per evaluation (a method evaluated once: protocol 'both')."""
    out = []
    for m, byp in per.items():
        seen = set()
        for p, s in byp.items():
            tag = s.get("protocol", p)
            if tag not in seen and s.get("n"):
                seen.add(tag)
                out.append((m, tag, s))
    return out


def _uname(m: str, p: str) -> str:
    return m if p == "both" else f"{m} ({p})"


def _within_noise(a: float, b: float, n: int) -> bool:
    """Whether two success shares of n scenes each differ by at most two standard errors of their difference."""
    pbar = 0.5 * (a + b)
    return abs(a - b) <= 2.0 * math.sqrt(max(pbar * (1.0 - pbar), 0.0) * 2.0 / max(n, 1)) + 1e-12


def _names(items) -> str:
    items = list(items)
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _some(items, k: int = 3) -> str:
    """The first k items in words, and how many more."""
    items = list(items)
    return _names(items if len(items) <= k else [*items[:k], f"{len(items) - k} more"])


def _extremes(vals) -> tuple:
    """(lowest value, names at it, highest value, names at it) of [(value, name)] (values compared exactly)."""
    lo, hi = min(v for v, _ in vals), max(v for v, _ in vals)
    return lo, [u for v, u in vals if v == lo], hi, [u for v, u in vals if v == hi]


def describe(set_key: str, per: dict, protocols, paper: dict | None = None) -> str:
    """A paragraph in plain words of what one set's measured figures show (made from the numbers only).

    ``per``: {method: {protocol: summary}} (:func:`summarise`); ``paper``: the paper's success rates.
    """
    from editmp.baselines import protocols_agree

    task = SETS[set_key][0]
    units = _units(per)
    if not units:
        return "No method was evaluated on this set."
    n = units[0][2]["n"]
    agree = protocols_agree(task)
    views = [protocols[0]] if agree else list(protocols)
    S = []

    def view_name(p):
        return "under both protocols" if agree else f"under the {p} protocol"

    # raw success: who leads per protocol
    for p in views:
        vals = {m: byp[p]["raw_success"] for m, byp in per.items() if p in byp and byp[p].get("n")}
        if not vals:
            continue
        hi, lo = max(vals.values()), min(vals.values())
        leaders = [m for m, v in vals.items() if v == hi]
        lows = [m for m, v in vals.items() if v == lo]
        txt = (f"Raw success {view_name(p)}: {_names(leaders)} lead{'s' if len(leaders) == 1 else ''} with {_pct(hi)}")
        if lo < hi:
            txt += f", {_names(lows)} {'is' if len(lows) == 1 else 'are'} lowest with {_pct(lo)}"
        if "EditMP" in vals and "EditMP" not in leaders:
            txt += f"; EditMP {_pct(vals['EditMP'])}"
        S.append(txt + ".")
    # what the paper protocol changes, method by method
    if not agree and len(protocols) == 2:
        changed, same = [], []
        for m, byp in per.items():
            a, b = byp.get("via"), byp.get("paper")
            if a is None or b is None:
                continue
            if a is b or a.get("protocol") == "both":
                same.append(m)
            else:
                changed.append((b["raw_success"] - a["raw_success"], m, a, b))
        if changed:
            parts = [f"{m} {_pct(a['raw_success'])} to {_pct(b['raw_success'])} raw ({100 * d:+.1f} points), "
                     f"{_pct(a['certified_success'])} to {_pct(b['certified_success'])} certified"
                     for d, m, a, b in sorted(changed, key=lambda t: t[0])]
            S.append("Without the via-points (via protocol to paper protocol): " + "; ".join(parts) + ".")
        if same:
            S.append(f"{_names(same)} take{'s' if len(same) == 1 else ''} no via-points: evaluated once, the same "
                     "under both protocols.")
    # the paper's figures beside ours
    if paper:
        parts = []
        for m, fig in paper.items():
            byp = per.get(m)
            if not byp:
                continue
            if agree or all(byp[p].get("protocol") == "both" for p in views if p in byp):
                ours = f"{_pct(next(iter(byp.values()))['raw_success'])} raw"
            else:
                ours = "raw " + ", ".join(f"{_pct(byp[p]['raw_success'])} under {p}" for p in views if p in byp)
            parts.append(f"{m} {_pct(fig)} (here {ours})")
        if parts:
            S.append("The paper's success rates: " + "; ".join(parts) + ".")
    # certified success
    cert = [(s["certified_success"], _uname(m, p)) for m, p, s in units]
    lo, lows, hi, top = _extremes(cert)
    near = [u for c, u in cert if _within_noise(c, hi, n)]
    if lo == hi:
        txt = f"Certified success is {_pct(hi)} for every method, so it does not separate them here"
    else:
        txt = f"Certified success runs from {_pct(lo)} ({_names(lows)}) to {_pct(hi)}"
        txt += f" ({_names(top)})" if len(top) <= 4 else f" ({len(top)} of {len(cert)} evaluations)"
        if len(near) == len(cert):
            txt += ": every method within sampling noise of the best, so certified success does not separate them"
        elif len(near) > len(top):
            txt += f"; within sampling noise of the best: {_names(near)}"
    S.append(txt + ".")
    # the raw path's own geometry, and the executed path's
    fig = PRIMARY_FIGURE[task]
    raw = [(s["raw_path"][fig]["median"], _uname(m, p)) for m, p, s in units if fig in s.get("raw_path", {})]
    if raw:
        lo, lows, hi, highs = _extremes(raw)
        txt = (f"The raw waypoints' own path ({fig}, median over the movements of each one's worst sample): "
               f"smallest {_names(lows)} {lo:.3g}, largest {_names(highs)} {hi:.3g}")
        ed = [v for v, u in raw if u == "EditMP"]
        if ed and "EditMP" not in lows + highs:
            txt += f"; EditMP {ed[0]:.3g}"
        S.append(txt + ".")
    ex = [(s["executed_path"][fig]["max"], _uname(m, p)) for m, p, s in units if fig in s.get("executed_path", {})]
    if ex:
        worst = max(ex)
        txt = f"Executed, every certified plan of every method keeps {fig} within {worst[0]:.3g} (worst: {worst[1]})"
        if worst[0] < 0.01:  # micrometres or millidegrees: the path law's, whoever made the waypoints
            txt += ": the task's path law, not the method, decides it"
        S.append(txt + ".")
    # the nudge
    nud = [((s["nudge_mm"]["median"], s["nudge_mm"]["p95"]), _uname(m, p)) for m, p, s in units if s.get("nudge_mm")]
    if nud:
        (c, d), smalls, (a, b), bigs = _extremes(nud)
        if (a, b) == (c, d):
            txt = f"The nudge moves every method's certified waypoints alike (median {a:g} mm, p95 {b:g} mm)"
        else:
            txt = (f"The nudge (median / p95) moves the certified waypoints most for {_names(bigs)} ({a:g} / {b:g} mm) "
                   f"and least for {_names(smalls)} ({c:g} / {d:g} mm)")
            ed = [v for v, u in nud if u == "EditMP"]
            if ed and "EditMP" not in smalls + bigs:
                txt += f"; EditMP {ed[0][0]:g} / {ed[0][1]:g} mm"
        S.append(txt + ".")
    # planning time and duration
    for key, what, unit, fmt in (("median_certified_plan_ms", "Planning time (median over certified plans)", "ms",
                                  "{:.0f}"),
                                 ("median_duration_s", "Motion duration (median)", "s", "{:.2f}")):
        vals = [(s[key], _uname(m, p)) for m, p, s in units if s.get(key) is not None]
        if not vals:
            continue
        lo, lows, hi, highs = _extremes(vals)
        if lo == hi:
            S.append(f"{what}: {fmt.format(lo)} {unit} for every method.")
            continue
        txt = (f"{what}: {'fastest' if unit == 'ms' else 'shortest'} {_names(lows)} {fmt.format(lo)} {unit}, "
               f"{'slowest' if unit == 'ms' else 'longest'} {_names(highs)} {fmt.format(hi)} {unit}")
        ed = [v for v, u in vals if u == "EditMP"]
        if ed and "EditMP" not in lows + highs:
            txt += f"; EditMP {fmt.format(ed[0])} {unit}"
        S.append(txt + ".")
    # where EditMP does not lead
    ed = [s for m, p, s in units if m == "EditMP"]
    if ed:
        e = ed[0]
        others = [(m, p, s) for m, p, s in units if m != "EditMP"]
        behind = []
        for key, what in (("raw_success", "raw success"), ("certified_success", "certified success")):
            better = sorted(((s[key], _uname(m, p)) for m, p, s in others if s[key] > e[key]), reverse=True)
            if better:
                items = [f"{u} {_pct(v)}{' (within sampling noise)' if _within_noise(v, e[key], n) else ''}"
                         for v, u in better]
                behind.append(f"{what}: {_some(items)} against its {_pct(e[key])}")
        if e.get("nudge_mm"):
            en = (e["nudge_mm"]["median"], e["nudge_mm"]["p95"])
            better = sorted(((s["nudge_mm"]["median"], s["nudge_mm"]["p95"]), _uname(m, p)) for m, p, s in others
                            if s.get("nudge_mm") and (s["nudge_mm"]["median"], s["nudge_mm"]["p95"]) < en)
            if better:
                behind.append("the nudge (median / p95): " + _some([f"{u} {a:g} / {b:g} mm" for (a, b), u in better])
                              + f" against its {en[0]:g} / {en[1]:g} mm")
        for key, what, fmt, unit in (("median_certified_plan_ms", "planning time", "{:.0f}", "ms"),
                                     ("median_duration_s", "motion duration", "{:.2f}", "s")):
            if e.get(key) is None:
                continue
            better = sorted((s[key], _uname(m, p)) for m, p, s in others if s.get(key) is not None and s[key] < e[key])
            if better:
                behind.append(f"{what}: " + _some([f"{u} {fmt.format(v)} {unit}" for v, u in better])
                              + f" against its {fmt.format(e[key])} {unit}")
        if fig in e.get("raw_path", {}):
            ev = e["raw_path"][fig]["median"]
            better = sorted((s["raw_path"][fig]["median"], _uname(m, p)) for m, p, s in others
                            if fig in s.get("raw_path", {}) and s["raw_path"][fig]["median"] < ev)
            if better:
                behind.append(f"the raw path's {fig}: " + _some([f"{u} {v:.3g}" for v, u in better])
                              + f" against its {ev:.3g}")
        if behind:
            S.append("Where EditMP does not lead: " + "; ".join(behind) + ".")
        else:
            S.append("EditMP leads or ties on every column here.")
    S.append(f"({n} scenes; sampling noise: two standard errors of the difference of two shares.)")
    return " ".join(S)


def write_markdown(res: dict, path: Path) -> None:
    from editmp.baselines import protocols_agree
    from safety.scene import atomic_write_text

    protos = list(res.get("protocols", PROTOCOLS))
    L = ["# The paper's tables, measured (benchmarks/tables.py)", "",
         f"Command: `{res['command']}`; {res['wall_min']:.1f} min, " + (
             f"as Ray tasks ({'a local Ray, ' + str(res['workers']) + ' CPUs' if res.get('ray') == 'local' else res.get('ray')})."
             if res.get("ray") else f"on this machine ({res['workers']} worker processes)."),
         f"Training sets: {res['n_demos']} demonstrations each (`generate_demos(task, N, variance, seed=0)`); "
         f"test scenes: {res['n_scenes']} per set, `sample_scene(task, variance, {SCENE_SEED} + i)`.",
         "Raw: the 8 waypoints as generated, `task.success` (joint-linear path). Certified: after the post-processing "
         "(EditMP: `editmp.plan`; baselines: `editmp.postprocess`), certificate and `task.final_checks` on the final "
         "trajectory. Planning time: generate + post-processing, median over certified scenes.", "",
         "Protocols (`editmp.baselines.conditioning`): **paper** conditions every baseline only on what the paper's "
         "were given, the task's start and target, of which each takes what it takes by its nature (DMP the goal; "
         "ProMP and KMP the start and end points; AdaptProMP also the obstacles; GAMP its condition without "
         "via-points; RRTConnect start, goal and obstacles); **via** also gives the via-points that ve implies "
         "(avoid: the corridor's centre at phase 0.5; chair: the apex at phase 4/7). The rectangle's corner points "
         "are its target, given in both. EditMP, DMP and RRTConnect take no via-points: each is evaluated once and "
         "shown under both protocols (marked *), as is every method on the rectangle. GAMP, whose condition "
         "vector carries the via-points, is fitted once per protocol; ProMP, AdaptProMP and KMP are fitted once "
         "and evaluated under each. Shown: " + " and ".join(protos) + ".", "",
         "Columns that separate the methods: nudge = the largest TCP move of a waypoint by the post-processing's "
         "nudge (median / p95 over the certified plans); raw = what `benchmarks/executed.py` measures on the raw "
         "waypoints' own joint-linear path (`editmp.tasks.dense_path`): each movement's worst sample, median / p95 "
         "over every generated movement; executed = the same on the certified trajectory's samples, median / max "
         "over the certified plans; duration: the motion's, median; plan and generate: ms, median. The paragraph "
         "under each table is made from these numbers by the script.", ""]
    names = [m for m in METHODS if any(m in res["sets"].get(k, {}) for k in SETS)
             or any(e.split(":")[1].split("@")[0] == m for e in res.get("fit_errors", {}))]

    def fit_error(k, m):
        for key, err in res.get("fit_errors", {}).items():
            if key.split("@")[0] == f"{k}:{m}":
                return err
        return None

    def set_section(k):
        task, variance = SETS[k]
        per = res["sets"].get(k, {})
        agree = protocols_agree(task)
        views = protos[:1] if agree else protos
        cols = ["both protocols"] if agree else [f"{p} protocol" for p in protos]
        L.extend([f"### {k}: {variance}-variance training set, {res['n_scenes']} test scenes", "",
                  "| method | " + " | ".join(f"raw: {c}" for c in cols) + " | "
                  + " | ".join(f"certified: {c}" for c in cols) + " | the paper's |",
                  "|---|" + "---|" * (2 * len(cols) + 1)])
        for m in names:
            if m in NOT_FOR.get(k, {}):
                continue
            byp = per.get(m)
            paper = _pct(PAPER.get(k, {}).get(m))
            if not byp:
                err = fit_error(k, m) or "not run"
                L.append(f"| {m} | " + " | ".join([err[:40]] + ["-"] * (2 * len(cols) - 1)) + f" | {paper} |")
                continue
            once = not agree and all(s.get("protocol") == "both" for s in byp.values())
            cells = [_pct(byp[p]["raw_success"]) if p in byp else "-" for p in views]
            cells += [_pct(byp[p]["certified_success"]) if p in byp else "-" for p in views]
            L.append(f"| {m}{' *' if once else ''} | " + " | ".join(cells) + f" | {paper} |")
        L.append("")
        if not agree:
            L.extend(["\\* evaluated once: it takes no via-points, so its figures are the same under both protocols.",
                      ""])
        out = NOT_FOR.get(k, {})
        if out:
            L.extend(["Not in this table: " + "; ".join(f"{m} ({why})" for m, why in out.items()) + ".", ""])
        figs = PATH_FIGURES[task]
        L.extend([("The drawn rectangle's figures" if task == "rectangle" else "What separates the methods")
                  + " (raw: median / p95; executed: median / max; nudge: median / p95):", "",
                  "| method | protocol | nudge mm | " + " | ".join(f"raw {f}" for f in figs) + " | "
                  + " | ".join(f"executed {f}" for f in figs) + " | duration s | plan ms | generate ms |",
                  "|---|---|---|" + "---|" * (2 * len(figs) + 3)])
        for m, p, s in _units(per):
            rp, ep, nd = s.get("raw_path", {}), s.get("executed_path", {}), s.get("nudge_mm") or {}
            cells = [f"{rp[f]['median']:.3g} / {rp[f]['p95']:.3g}" if f in rp else "-" for f in figs]
            cells += [f"{ep[f]['median']:.3g} / {ep[f]['max']:.3g}" if f in ep else "-" for f in figs]
            dur = s.get("median_duration_s")
            L.append(f"| {m} | {p} | " + (f"{nd['median']:g} / {nd['p95']:g}" if nd else "-") + " | "
                     + " | ".join(cells) + f" | {'-' if dur is None else f'{dur:.2f}'} | "
                     f"{_ms(s.get('median_certified_plan_ms'))} | {_ms(s.get('median_generate_ms'))} |")
        L.extend(["", describe(k, per, protos, PAPER.get(k)), ""])

    sections = (("Table I: avoid, high- and low-variance training sets", ("avoid/high", "avoid/low")),
                ("Table II: chair", ("chair/high",)),
                ("Rectangle (the paper's Fig. 8 task; not a table of the paper)", ("rectangle/high",)))
    for title, keys in sections:
        keys = [k for k in keys if k in res["sets"]]
        if keys:
            L.extend([f"## {title}", ""])
            for k in keys:
                set_section(k)
    L.extend(["### Why scenes failed (counts)", "",
              "| set | method | protocol | raw failures | certified failures (stage) |", "|---|---|---|---|---|"])
    for k, per in res["sets"].items():
        for m, p, s in _units(per):
            L.append(f"| {k} | {m} | {p} | {json.dumps(s.get('raw_failures', {}))} | "
                     f"{json.dumps(s.get('certified_failures', {}))} |")
    L.append("")
    cov = res.get("table_iii")
    if cov:
        L.extend(["## Table III: coverage (GAN inversion of the training demonstrations)", "",
                  "| model | demonstrations | coverage 10 mm | coverage 5 mm | median distance mm | paper 10 mm / 5 mm |",
                  "|---|---|---|---|---|---|"])
        for t, c in cov.items():
            L.append(f"| {t} (shipped) | {c['n']} | {_pct(c['cov10'])} | {_pct(c['cov5'])} | {c['median_mm']:.2f} | "
                     f"{_pct(PAPER_COVERAGE['cov10'])} / {_pct(PAPER_COVERAGE['cov5'])} |")
        L.append("")
    b = res.get("table_iv")
    if b:
        L.extend(["## Table IV: editing boundaries for avoid", "",
                  f"gap {b['gap']} m, goal {b['goal']}, L step {b['step']} m; paper: {PAPER_TABLE_IV}.", "",
                  "| W [m] | demos in bin | L_max^D [m] | L_max^G [m] | longest success [m] |", "|---|---|---|---|---|"])
        for r in b["rows"]:
            L.append(f"| {r['W']:.3f} | {r['demos_in_bin']} | {r['L_max_D']} | {r['L_max_G']} | {r['L_longest_success']} |")
        L.append("")

    def fit_cell(k, m):
        fs = res["fit_seconds"]
        if f"{k}:{m}" in fs:
            return str(fs[f"{k}:{m}"])
        per = [f"{fs[f'{k}:{m}@{p}']} ({p})" for p in protos if f"{k}:{m}@{p}" in fs]
        return " / ".join(per) if per else "-"

    L.extend(["## Fit times [s]", "", "| set | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)])
    for k in SETS:
        if k in res["sets"]:
            L.append(f"| {k} | " + " | ".join(fit_cell(k, m) for m in names) + " |")
    L.append("")
    atomic_write_text(path, "\n".join(L) + "\n")


def _records_csv(records: list[dict], path: Path) -> None:
    from safety.scene import atomic_write

    cols = ["set", "method", "protocol", "seed", "raw", "raw_reason", "gen_ms", "certified", "cert_stage",
            "cert_reason", "plan_ms", "min_clearance_mm", "nudge_mm", "duration_s", "eval_ms"]
    cols += sorted({k for r in records for k in r if k.startswith("rawpath_")})
    cols += sorted({k for r in records for k in r if k.startswith("path_")})
    buf = io.StringIO()
    w = csv.DictWriter(buf, cols, extrasaction="ignore")
    w.writeheader()
    for r in sorted(records, key=lambda r: (r["set"], r["method"], r["protocol"], r["seed"])):
        w.writerow({k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()})
    data = gzip.compress(buf.getvalue().encode(), mtime=0)
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(data), suffix=".gz")


def fig6(records: list[dict], out_dir: Path) -> list[Path]:
    """One PNG per task: rows = (variance, scene), columns = methods (one per protocol where it matters);
    TCP path of the raw waypoints (joint-linear between them) among the obstacles (avoid: top view;
    chair: side view x-z)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    import editmp
    from editmp.plotting import save_figure
    from editmp.tasks import dense_path
    from safety import fk_batch, get_tool

    paths = []
    for task in ("avoid", "chair"):
        keys = [k for k in SETS if SETS[k][0] == task]
        rows = [(k, s) for k in keys for s in range(SCENE_SEED, SCENE_SEED + FIG_SCENES)]
        names = [(m, p) for m in METHODS for p in ("both", *PROTOCOLS)
                 if any(r["method"] == m and r["protocol"] == p and r["set"] in keys for r in records)]
        if not names:
            continue
        fig, axes = plt.subplots(len(rows), len(names), figsize=(2.3 * len(names), 2.3 * len(rows)), squeeze=False)
        i, j = (0, 1) if task == "avoid" else (0, 2)
        for r_i, (k, seed) in enumerate(rows):
            scene = editmp.sample_scene(task, SETS[k][1], seed=seed)
            tcp = get_tool(scene.tool).tcp
            for c_i, (m, p) in enumerate(names):
                ax = axes[r_i, c_i]
                for ob in scene.obstacles:
                    lo = ob.center - ob.size / 2
                    ax.add_patch(Rectangle((lo[i], lo[j]), ob.size[i], ob.size[j], fc="tab:red", alpha=0.3, ec="k",
                                           lw=0.5))
                rec = next((r for r in records if r["set"] == k and r["method"] == m and r["protocol"] == p
                            and r["seed"] == seed), None)
                if rec is not None and "tau" in rec:
                    P = fk_batch(dense_path(np.asarray(rec["tau"]), 12), tcp)[:, :3, 3]
                    ax.plot(P[:, i], P[:, j], color="tab:green" if rec["raw"] else "tab:blue", lw=1.2)
                    ax.set_title(f"{_uname(m, p)}: {'ok' if rec['raw'] else rec['raw_reason']}", fontsize=7)
                else:
                    ax.set_title(f"{_uname(m, p)}: {rec['raw_reason'][:20] if rec else 'not run'}", fontsize=7)
                ax.plot(scene.target[i], scene.target[j], "g*", ms=7)
                ax.set_aspect("equal")
                ax.tick_params(labelsize=5)
                if c_i == 0:
                    ax.set_ylabel(f"{k} #{seed - SCENE_SEED}", fontsize=7)
        fig.suptitle(f"{task}: raw TCP paths of every method over the same scenes "
                     f"({'top view x-y' if task == 'avoid' else 'side view x-z'}; green = raw success)", fontsize=9)
        fig.tight_layout()
        paths.append(save_figure(fig, out_dir / f"fig6_{task}.png"))
    return paths


# ----------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="32 demonstrations, 20 scenes, short training")
    ap.add_argument("--scenes", type=int, default=None, help="test scenes per set (default 500; quick 20)")
    ap.add_argument("--demos", type=int, default=None, help="demonstrations per training set (default 512; quick 32)")
    ap.add_argument("--steps-low", type=int, default=None,
                    help="training steps of EditMP on avoid/low (default 5000, about what 10 minutes reached "
                         "beside the other fits; quick 30)")
    ap.add_argument("--workers", type=int, default=2,
                    help="local worker processes (1: this process), or with --ray the local Ray's CPUs")
    ap.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                    help="fit and evaluate as Ray tasks: on a local Ray (no ADDRESS) or the cluster at ADDRESS "
                         "(auto, HOST:PORT, ray://HOST:10001); needs the extra 'cluster' (docs/cluster.md)")
    ap.add_argument("--records-json", metavar="FILE",
                    help="also write every record at full precision (JSON), for comparing runs")
    ap.add_argument("--retrain", action="store_true",
                    help="train EditMP on avoid/low even if an earlier run left its model in the work folder")
    ap.add_argument("--protocol", choices=("paper", "via", "both"), default="both",
                    help="how the baselines are conditioned: the paper's (start and target), with the task's "
                         "via-points, or both side by side (default)")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--sets", default=",".join(SETS))
    ap.add_argument("--skip-coverage", action="store_true")
    ap.add_argument("--skip-boundaries", action="store_true")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    n_scenes = args.scenes or (20 if args.quick else 500)
    n_demos = args.demos or (32 if args.quick else 512)
    steps_low = args.steps_low if args.steps_low is not None else (30 if args.quick else 5000)
    if steps_low < 1 or args.workers < 1:
        ap.error(f"--steps-low and --workers: expected positive integers, got {steps_low} and {args.workers}")
    out = Path(args.out or (ROOT / ("out/tables_quick" if args.quick else "benchmarks/results")))
    work = ROOT / "out" / ("tables_quick_work" if args.quick else "tables_work")
    out.mkdir(parents=True, exist_ok=True)
    work.mkdir(parents=True, exist_ok=True)
    names = [m for m in args.methods.split(",") if m]
    set_keys = [k for k in args.sets.split(",") if k]
    protocols = list(PROTOCOLS) if args.protocol == "both" else [args.protocol]
    for m in names:
        if m not in METHODS:
            ap.error(f"--methods: unknown method {m!r} (known: {', '.join(METHODS)})")
    for k in set_keys:
        if k not in SETS:
            ap.error(f"--sets: unknown set {k!r} (known: {', '.join(SETS)})")
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")  # worker processes: one thread each (BLAS threads fight over 2 cores)
    import torch

    torch.set_num_threads(1)
    from editmp.demos import generate_demos, save_demos

    t_start = time.perf_counter()
    phase: dict = {}

    # 1. training sets
    t0 = time.perf_counter()
    demo_files = {}
    for k in set_keys:
        task, variance = SETS[k]
        f = work / f"demos_{task}_{variance}_{n_demos}.npz"
        if not f.is_file():
            demos, _ = generate_demos(task, n_demos, variance, seed=0)
            save_demos(demos, f)
        demo_files[k] = str(f)
        print(f"training set {k}: {f}", flush=True)
    phase["demos_s"] = round(time.perf_counter() - t0, 1)

    # 2. fit every method on every set, in parallel (the slow ones first); GAMP once per protocol
    from editmp.baselines.editmp_method import EditMPMethod
    from editmp.demos import load_demos
    from editmp.parallel import Engine

    t0 = time.perf_counter()
    engine = Engine(workers=args.workers, ray=args.ray,  # Ray's workers get this package of scripts too
                    runtime_env={"py_modules": [str(ROOT / "benchmarks")]} if args.ray else None)
    demo_sets = {k: load_demos(demo_files[k]) for k in set_keys}
    fit_units, eval_units = plan_units(set_keys, names, protocols)
    fitted, fit_seconds, fit_errors = {}, {}, {}
    low_models = {k: work / f"{SETS[k][0]}_{SETS[k][1]}_{n_demos}_{steps_low}steps.pt"
                  for k in set_keys if SETS[k][1] == "low" and "EditMP" in names}
    for k, f in low_models.items():
        if f.is_file() and not args.retrain:  # trained on this very set, for as many steps, by an earlier run
            fitted[(k, "EditMP")] = pickle.dumps(EditMPMethod(f))
            fit_seconds[f"{k}:EditMP"] = 0.0
    order = {"EditMP": 0, "GAMP": 1}
    jobs = sorted([(k, label, args.quick, steps_low, m, p) for k, label, m, p in fit_units if (k, label) not in fitted],
                  key=lambda j: (order.get(j[4], 2), 0 if SETS[j[0]][1] == "low" else 1))
    for k, m, blob, sec, err in engine.map(_fit_job, jobs, shared=demo_sets, desc="fit", unit="fit"):
        fit_seconds[f"{k}:{m}"] = round(sec, 1)
        if err:
            fit_errors[f"{k}:{m}"] = err
            print(f"fit {k} {m}: FAILED {err}", flush=True)
        else:
            fitted[(k, m)] = blob
            if k in low_models and m == "EditMP":  # kept for the next run (written atomically)
                pickle.loads(blob).model.save(low_models[k])
            print(f"fit {k} {m}: {sec:.1f} s", flush=True)
    phase["fit_s"] = round(time.perf_counter() - t0, 1)

    # 3-4. evaluate, in parallel, in chunks: each fitted method under each protocol it depends on, else once
    t0 = time.perf_counter()
    chunk = 10 if args.quick else 25
    seeds = list(range(SCENE_SEED, SCENE_SEED + n_scenes))
    ejobs = [(k, label, p, seeds[i:i + chunk]) for (k, label, p) in eval_units if (k, label) in fitted
             for i in range(0, n_scenes, chunk)]
    records = []
    for recs in engine.map(_eval_job, ejobs, shared=fitted, desc="evaluate", unit="chunk"):
        records.extend(recs)
    engine.close()
    print(f"evaluated {len(ejobs)} chunks on {engine.describe()} ({time.perf_counter() - t0:.0f} s)", flush=True)
    phase["evaluate_s"] = round(time.perf_counter() - t0, 1)
    if args.records_json:  # floats as repr: they read back exactly
        from safety.scene import atomic_write_text

        atomic_write_text(Path(args.records_json), json.dumps(
            sorted(records, key=lambda r: (r["set"], r["method"], r["protocol"], r["seed"])), allow_nan=True) + "\n")
    sets = summarise(records, protocols)

    cli = list(sys.argv[1:] if argv is None else argv)
    res = {"command": " ".join(["python benchmarks/tables.py", *cli]),
           "quick": args.quick, "n_demos": n_demos, "n_scenes": n_scenes, "workers": args.workers,
           "protocols": protocols, "units": [list(u) for u in eval_units],
           "ray": args.ray, "steps_low": steps_low, "sets": sets, "paper": PAPER, "fit_seconds": fit_seconds,
           "fit_errors": fit_errors}

    # 5. Table III and Table IV
    from editmp.model import load_model

    if not args.skip_coverage:
        t0 = time.perf_counter()
        from editmp.coverage import coverage

        cov = {}
        for task in ("rectangle", "avoid", "chair"):
            f = work / f"demos_{task}_high_{n_demos}.npz"
            if not f.is_file():
                demos, _ = generate_demos(task, n_demos, "high", seed=0)
                save_demos(demos, f)
            c = coverage(load_model(task), load_demos(f).joints)
            cov[task] = {"n": len(c.distance), "cov10": round(c.shares[0], 4), "cov5": round(c.shares[1], 4),
                         "median_mm": round(float(np.median(c.distance)) * 1e3, 3), "inversion_s": round(c.seconds, 1)}
            print(f"Table III {task}: {c.summary()}", flush=True)
        res["table_iii"] = cov
        phase["coverage_s"] = round(time.perf_counter() - t0, 1)
    if not args.skip_boundaries:
        t0 = time.perf_counter()
        from benchmarks.edit_boundaries import GAP, GOAL, WIDTHS, boundaries
        from editmp.demos import load_demos
        from editmp.tasks import get_task

        f = work / f"demos_avoid_high_{n_demos}.npz"
        if not f.is_file():
            demos, _ = generate_demos("avoid", n_demos, "high", seed=0)
            save_demos(demos, f)
        ve = np.array([get_task("avoid").ve(s) for s in load_demos(f).scenes])
        step, l_max, widths = (0.04, 0.12, (0.05,)) if args.quick else (0.01, 0.40, WIDTHS)
        res["table_iv"] = {"gap": GAP, "goal": list(GOAL), "step": step, "l_max": l_max,
                           "rows": boundaries(load_model("avoid"), ve, widths, step, l_max)}
        phase["boundaries_s"] = round(time.perf_counter() - t0, 1)

    # 6. pictures, files
    t0 = time.perf_counter()
    figs = fig6(records, out)
    phase["figures_s"] = round(time.perf_counter() - t0, 1)
    res["phases_s"] = phase
    res["wall_min"] = round((time.perf_counter() - t_start) / 60, 2)
    res["figures"] = [p.name for p in figs]
    from safety.scene import atomic_write_text

    atomic_write_text(out / "tables.json", json.dumps(res, indent=1) + "\n")
    _records_csv(records, out / "tables_records.csv.gz")
    write_markdown(res, out / "tables.md")
    print((out / "tables.md").read_text())
    print(f"wrote {out / 'tables.md'}, tables.json, tables_records.csv.gz, {', '.join(res['figures'])} "
          f"in {res['wall_min']:.1f} min")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:  # the jobs were stopped (editmp.parallel); the results files are written only at the end
        print("\ntables.py: interrupted", file=sys.stderr)
        sys.exit(130)
