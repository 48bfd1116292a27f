"""Benchmark of the clearance NLP (postproc.nlp.nudge) on real demonstrations and perturbed ones.

    python benchmarks/bench_nlp.py [--n 50] [--out benchmarks/results/nlp.json] [--no-verify]

Per task: ``n`` seeded high-variance scenes with their demonstrations (kind "demo"), the same
demonstrations with waypoints 2..5 perturbed by seeded Gaussian joint noise (kind "perturbed"; sigma
per task below), and pushed ones (kind "pushed", :func:`push`: rectangle: waypoint 3 3 mm below the
plane; avoid: the band-crossing segment moved until the spline passes 5 mm inside B; chair: the
apex 20 mm lower than the clearance above the crossed leg), each nudged with the task's
:meth:`nudge_spec` (chair: its transit, the law waypoints 0..6 that ``plan()`` nudges; the
rectangle's and avoid's joint specs are what a caller nudging joint waypoints directly gets:
``plan()`` does not use the joint NLP for them). Reported: how often the waypoints
had to move, the statuses, the solvers' time (solves only: median / p95), the whole call's wall
time, iterations, rounds, slots, the joint and TCP moves, and (unless ``--no-verify``) an
independent check of every returned path: python-fcl's certified check of the spline sampled at
801 points (``CollisionChecker.check_path``, margin - 0.1 mm) and the goal. The NLP build time is the
first build per task in this process. Timings are from this one run on a shared machine: compare
ratios, not runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from editmp.tasks import get_task
from postproc import nlp as nlp_mod
from postproc.nlp import build_clearance_nlp, certify_path, nudge
from postproc.path import JointPath
from safety import CollisionChecker, UnreachableError, fk, get_tool, ik, pose
from safety.scene import atomic_write_text

SIGMA = {"rectangle": 0.004, "avoid": 0.01, "chair": 0.03}  # perturbation of waypoints 2..5 [rad]
TASKS = ("rectangle", "avoid", "chair")


def _stats(x) -> dict:
    x = np.asarray(x, float)
    if not len(x):
        return {"n": 0}
    return {"n": len(x), "median": float(np.median(x)), "p95": float(np.percentile(x, 95)),
            "max": float(x.max())}


def push(name: str, scene, tau: np.ndarray) -> np.ndarray | None:
    """The demonstration moved into trouble (see the module docstring); None where IK fails."""
    task = get_task(name)
    tcp = get_tool(scene.tool).tcp
    W = np.array(tau, float)
    try:
        if name == "rectangle":
            T = fk(W[3], tcp)
            W[3] = ik(pose(T[:3, :3], T[:3, 3] - [0.0, 0.0, 0.003]), W[3], tcp=tcp)
        elif name == "avoid":
            lay = task.layout(scene)
            knots = JointPath(W).knots
            y = [fk(q, tcp)[1, 3] for q in W]
            i = next(i for i in range(1, 7) if y[i] < lay.band[1] and y[i + 1] > lay.band[0])
            dx = fk(JointPath(W)((knots[i] + knots[i + 1]) / 2), tcp)[0, 3] - (lay.xb + 0.030 - 0.005)
            for j in (i, i + 1):
                T = fk(W[j], tcp)
                W[j] = ik(pose(T[:3, :3], T[:3, 3] - [dx, 0.0, 0.0]), W[j], tcp=tcp)
        else:
            lay = task.layout(scene)
            T = fk(W[4], tcp)
            W[4] = ik(pose(T[:3, :3], T[:3, 3] - [0.0, 0.0, lay.clearance + 0.02]), W[4], tcp=tcp)
    except (UnreachableError, StopIteration):
        return None
    return W


def run_task(name: str, n: int, verify: bool, variance: str) -> dict:
    task = get_task(name)
    rng = np.random.default_rng(2024)
    rows, build_time = [], None
    for seed in range(n):
        scene = task.sample_scene(variance, seed)
        checker = CollisionChecker(scene)
        tau = task.demonstrate(scene, np.random.default_rng(seed), checker)
        if name == "chair":  # the joint NLP nudges chair's transit: law waypoints 0..6
            tau = task.law_waypoints(scene, tau)[:task.transit_length()]
        spec = task.nudge_spec(scene)
        t0 = time.perf_counter()
        nlp = build_clearance_nlp(len(scene.obstacles), scene.tool, spec, n_waypoints=len(tau))
        if build_time is None:
            build_time = time.perf_counter() - t0
        W_pert = tau.copy()
        W_pert[2:6] += rng.normal(0.0, SIGMA[name], (4, 6))
        for kind, W in (("demo", tau), ("perturbed", W_pert), ("pushed", push(name, scene, tau))):
            if W is None:
                continue
            needs = not certify_path(JointPath(W), scene, spec.margin)[0]
            res = nudge(nlp, W, scene, spec)
            row = {"seed": seed, "kind": kind, "raw_clear": not needs, "status": res.status,
                   "return_status": res.return_status, "solve_ms": res.solve_time * 1e3,
                   "wall_ms": res.wall_time * 1e3, "iterations": res.iterations, "rounds": res.rounds,
                   "slots": res.slots, "moved_joint_rad": res.moved_joint, "moved_tcp_mm": res.moved_tcp * 1e3,
                   "clearance_before_mm": res.clearance_before * 1e3, "clearance_after_mm": res.clearance_after * 1e3,
                   "reason": res.reason}
            if verify and res.ok:
                dense = checker.check_path(res.path(np.linspace(0.0, 1.0, 801)), max(spec.margin - 1e-4, 0.0))
                goal = 0.0 if spec.goal is None else float(
                    np.linalg.norm(fk(res.waypoints[spec.goal_index], get_tool(scene.tool).tcp)[:3, 3] - spec.goal))
                row.update(verified_clear=bool(dense.ok), goal_error_mm=goal * 1e3,
                           goal_ok=bool(goal <= spec.goal_tolerance + 1e-6))
            rows.append(row)
    out = {"build_s": build_time, "margin_m": task.nudge_spec(task.sample_scene(variance, 0)).margin,
           "sigma_perturbation_rad": SIGMA[name], "kinds": {}}
    for kind in ("demo", "perturbed", "pushed"):
        R = [r for r in rows if r["kind"] == kind]
        solved = [r for r in R if r["rounds"] > 0]
        statuses = {}
        for r in R:
            statuses[r["status"]] = statuses.get(r["status"], 0) + 1
        out["kinds"][kind] = {
            "cases": len(R),
            "raw_not_clear": sum(not r["raw_clear"] for r in R),
            "statuses": statuses,
            "moved_fraction": sum(r["status"] == "solved" for r in R) / max(len(R), 1),
            "solve_ms": _stats([r["solve_ms"] for r in solved]),
            "wall_ms_all": _stats([r["wall_ms"] for r in R]),
            "wall_ms_solved": _stats([r["wall_ms"] for r in solved]),
            "iterations": _stats([r["iterations"] for r in solved]),
            "rounds_mean": float(np.mean([r["rounds"] for r in solved])) if solved else 0.0,
            "moved_tcp_mm": _stats([r["moved_tcp_mm"] for r in R if r["status"] == "solved"]),
            "moved_joint_rad": _stats([r["moved_joint_rad"] for r in R if r["status"] == "solved"]),
            "verify_failures": sum(1 for r in R if r.get("verified_clear") is False or r.get("goal_ok") is False),
            "not_ok": [{k: r[k] for k in ("seed", "status", "return_status", "reason")} for r in R
                       if r["status"] not in ("already_clear", "solved")],
        }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=50, help="scenes per task")
    ap.add_argument("--variance", default="high", choices=("high", "low"))
    ap.add_argument("--tasks", nargs="*", default=list(TASKS))
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "nlp.json"))
    ap.add_argument("--no-verify", action="store_true", help="skip the independent dense check")
    args = ap.parse_args(argv)
    import casadi

    result = {"machine": {"platform": platform.platform(), "python": platform.python_version(),
                          "cpus": os.cpu_count(), "casadi": casadi.__version__},
              "settings": {"n": args.n, "variance": args.variance, "ipopt": dict(nlp_mod.IPOPT_OPTIONS),
                           "solver": nlp_mod.SOLVER, "sqp": dict(nlp_mod.SQP_OPTIONS),
                           "slot_curvature": list(nlp_mod.SLOT_CURVATURE), "beta": nlp_mod.BETA},
              "tasks": {}}
    t0 = time.perf_counter()
    for name in args.tasks:
        r = run_task(name, args.n, not args.no_verify, args.variance)
        result["tasks"][name] = r
        for kind, k in r["kinds"].items():
            s = k["solve_ms"]
            print(f"{name:9s} {kind:9s} {k['statuses']}  moved {k['moved_fraction']:.0%}  solve ms "
                  f"median {s.get('median', float('nan')):.1f} p95 {s.get('p95', float('nan')):.1f}  wall ms median "
                  f"{k['wall_ms_all'].get('median', float('nan')):.1f}  verify failures {k['verify_failures']}",
                  flush=True)
        print(f"{name:9s} build {r['build_s']:.2f} s", flush=True)
    result["total_s"] = time.perf_counter() - t0
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(result, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
