"""A task of your own in one file: placing a cube on a shelf of varying height, past a post.

    python examples/own_task.py              # --small (the default): runs in well under a minute
    python examples/own_task.py --full       # the benchmark size (512 demonstrations, 15 minutes, 200 scenes)
    python examples/own_task.py --n 64 --steps 300 --scenes 20   # any size between (a benchmark run too)
    python examples/own_task.py --full --latent 32               # another latent dimension than the chosen one
    editmp --task-module examples/own_task.py demos --task shelf -n 64 -o shelf.npz   # the task on the command line

What it shows:

1. ``ShelfTask``: the general ``reach`` task (a straight final approach onto the target, around any
   boxes) with a scene distribution and a geometry of its own: a shelf (a box on the table, 0.05 to
   0.20 m high) on which the gripper sets its 40 mm cube down from above, a post between the
   robot and the shelf. The scene check finds the boxes ``shelf`` and ``post`` by name and holds the
   target to the shelf's top. Registered from outside the package with ``editmp.register_task``.
2. Demonstrations from OMPL through the library's demonstrator helpers (``ReachTask.demonstrate_info``:
   RRTConnect in joint space, ``editmp.tasks.planning.joint_transit``), each checked.
3. A short training with the defaults fitted to the demonstrations (``editmp.train.default_config``:
   the latent dimension from their affine bound), smaller networks at ``--small``.
4. An edit to an unseen scene and a certified plan (URScript written with ``--out``).

``--full`` is a benchmark: 512 demonstrations, the defaults, ``--minutes`` of training (15), coverage
of the demonstrations, then ``plan()`` on 200 unseen scenes; it writes the key ``shelf/full`` of
``benchmarks/results/own_task.json`` (other sizes: their own key, such as ``shelf/n64_steps300_scenes20``),
with the commit and the date. A size whose key is absent from that file has not been run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import editmp
from editmp.tasks.reach import ReachTask
from safety import Box, EditMPError, Scene, SceneError, fk, get_tool

SHELF_SIZE = (0.16, 0.20)  # the shelf's top, x by y [m]
HEIGHT = (0.05, 0.20)  # the shelf's height range [m]
CUBE = 0.04  # the cube's edge [m]; its centre is the gripper's TCP
GAP = 0.008  # the cube's bottom this far above the shelf when set down [m]
POST = (0.04, 0.04, 0.45)  # the post's size [m]
TOL = 0.001  # geometry a scene repeats must agree this well [m]


class ShelfTask(ReachTask):
    """Place the gripper's cube on a shelf from above, past a post (see the module docstring).

    ve, vm, the editing error, the success check, the nudge and the path law are ``reach``'s
    (``editmp.tasks.reach``); this task adds its scenes and their geometry."""

    name = "shelf"
    tool = "gripper_cube"
    any_tool = False  # the gripper and its cube only

    def layout(self, scene: Scene):
        """reach's layout, after the shelf's own checks: boxes ``shelf`` (on the table, axis-aligned)
        and ``post``; the target over the shelf's top, the cube's bottom :data:`GAP` above it; the
        approach straight down.

        Raises:
            SceneError: naming the field, what was expected and what came.
        """
        lay = super().layout(scene)
        boxes = {b.name: b for b in scene.obstacles}
        for name in ("shelf", "post"):
            if name not in boxes:
                raise SceneError("obstacles", f"a box named {name!r} (the shelf task's own boxes)", sorted(boxes))
        shelf = boxes["shelf"]
        if np.abs(shelf.rpy).max() > 1e-6 or abs(shelf.center[2] - shelf.size[2] / 2) > TOL:
            raise SceneError("obstacles.shelf", "an axis-aligned box standing on the table",
                             {"center": shelf.center.tolist(), "rpy": shelf.rpy.tolist()})
        top = float(shelf.size[2])
        want = top + CUBE / 2 + GAP
        if abs(scene.target[2] - want) > TOL:
            raise SceneError("target[2]", f"{want:.4f} (the cube {GAP * 1e3:.0f} mm above the shelf's top at "
                                          f"{top:.4f} m)", float(scene.target[2]))
        inside = np.abs(scene.target[:2] - shelf.center[:2]) <= shelf.size[:2] / 2 - CUBE / 2 + TOL
        if not inside.all():
            raise SceneError("target", "a point whose cube lies on the shelf's top", scene.target.tolist())
        if np.abs(lay.axis - (0.0, 0.0, -1.0)).max() > 1e-6:
            raise SceneError("params.ax/ay/az", "[0, 0, -1] (the cube is set down from above)", lay.axis.tolist())
        return lay

    def sample_scene(self, variance: str = "high", rng=None) -> Scene:
        """A shelf 0.05-0.20 m high (low variance: 0.12 m) whose centre lies in x [-0.56, -0.42],
        y [0.02, 0.18] m (low: (-0.48, 0.10)), the target anywhere on its top (low: its centre), a
        post between the start's TCP and the shelf, at least 6 cm from it; redrawn until reach's
        admission holds (goal and approach reachable and 5 mm clear)."""
        from editmp.tasks.chair import home_configuration

        self._check_variance(variance)
        rng = self._rng(rng)
        q0 = home_configuration()
        s_xy = fk(q0, get_tool(self.tool).tcp)[:2, 3]
        for _ in range(200):
            if variance == "low":
                c, h, off = np.array([-0.48, 0.10]), 0.12, np.zeros(2)
                s, side = 0.5, 0.0
            else:
                c = np.array([rng.uniform(-0.56, -0.42), rng.uniform(0.02, 0.18)])
                h = rng.uniform(*HEIGHT)
                off = rng.uniform(-1, 1, 2) * (np.array(SHELF_SIZE) / 2 - CUBE / 2 - 0.01)
                s, side = rng.uniform(0.35, 0.6), rng.uniform(-0.03, 0.03)
            t = np.array([*(c + off), h + CUBE / 2 + GAP])
            d = t[:2] - s_xy
            n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
            p = s_xy + s * d + side * n
            gap = np.maximum(np.abs(p - c) - np.array(SHELF_SIZE) / 2 - POST[0] / 2, 0.0)
            if np.linalg.norm(gap) < 0.06 or np.linalg.norm(p - s_xy) < 0.10:
                continue
            boxes = (Box("shelf", [c[0], c[1], h / 2], [*SHELF_SIZE, h]),
                     Box("post", [p[0], p[1], POST[2] / 2], list(POST)))
            scene = Scene(self.name, q0, t, boxes, self.tool, {"approach": 0.05, "planner": 0})
            if self._admit(scene):
                return scene
        raise EditMPError(f"no feasible {variance}-variance shelf scene in 200 draws")


def register() -> ShelfTask:
    """Make ``shelf`` a task for the whole library (scenes, models, every command)."""
    return editmp.register_task("shelf", ShelfTask, replace=True)


register()  # on import: ``editmp --task-module examples/own_task.py ...`` sees the task


def run(n: int, steps: int | None, minutes: float | None, scenes: int, small: bool, seed: int, out: Path | None,
        quiet: bool = True, latent: int | None = None, w_tcp: float | None = None) -> dict:
    """Demonstrations, training, then plans on unseen scenes; the figures as a dict."""
    from editmp.coverage import coverage
    from editmp.train import default_config, train

    task = editmp.get_task("shelf")
    t0 = time.perf_counter()
    demos, stats = editmp.generate_demos("shelf", n, "high", seed=seed, progress=not quiet)
    res = {"demos": n, "demo_seconds": round(time.perf_counter() - t0, 1), "demo_scenes_drawn": stats.attempts}
    print(f"{n} shelf demonstrations from OMPL in {res['demo_seconds']} s ({stats.attempts} scenes drawn)")
    small_nets = {"depth": 1, "width": 32, "batch": 16} if small else {}
    cfg, choice = default_config(demos.joints, "shelf", latent=latent, w_tcp=w_tcp, **small_nets)
    print(choice.summary() if choice is not None else f"latent dimension {latent} (given)")
    t0 = time.perf_counter()
    r = train(demos.joints, "shelf", None, cfg, steps=steps, minutes=minutes, seed=seed, threads=1,
              progress=not quiet)
    res.update(latent=cfg.latent, k_bound=None if choice is None else choice.k_bound, config=cfg.to_dict(), steps=r.steps,
               train_seconds=round(time.perf_counter() - t0, 1))
    print(f"trained {r.steps} steps in {res['train_seconds']} s (latent {cfg.latent})")
    if not small:
        cov = coverage(r.model, demos.joints, progress=not quiet)
        res.update(cov10=cov.shares[0], cov5=cov.shares[1])
        print(cov.summary())
    plans, ends, times, failures = 0, [], [], {}
    first = None
    from tqdm import tqdm

    for i in tqdm(range(scenes), desc="plan unseen scenes", unit="scene", disable=quiet or small):
        scene = task.sample_scene("high", 10_000 + seed * 1000 + i)  # seeds no demonstration used
        try:
            p = editmp.plan(scene, model=r.model)
        except EditMPError as e:
            key = getattr(e, "stage", type(e).__name__)
            failures[key] = failures.get(key, 0) + 1
            if small:
                print(f"unseen scene {i}: {type(e).__name__}: {e}")
            continue
        plans += 1
        ends.append(p.goal_error)
        times.append(p.timings["total"])
        if first is None:
            first = p
            print(f"unseen scene {i} (shelf {scene.obstacle('shelf').size[2] * 100:.1f} cm high): {p}")
            print(p.certificate.summary())
            if out is not None:
                out.mkdir(parents=True, exist_ok=True)
                print(f"wrote {p.to_urscript(out / 'program.script')}")
        if small and plans:
            break
    res.update(scenes_tried=i + 1, certified=plans, failures=failures,
               end_error_max_m=float(max(ends)) if ends else None,
               plan_seconds_median=float(np.median(times)) if times else None)
    print(f"certified plans: {plans} of {i + 1} unseen scenes" +
          (f", end within {max(ends) * 1e3:.4f} mm" if ends else ""))
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--small", action="store_true", help="the test size (default): 16 demonstrations, 80 steps of "
                                                           "small networks, up to 3 unseen scenes until one plans")
    size.add_argument("--full", action="store_true", help="the benchmark size: 512 demonstrations, 15 minutes, "
                                                          "200 unseen scenes (writes benchmarks/results/own_task.json)")
    ap.add_argument("--n", type=int, help="demonstrations (--full: 512)")
    ap.add_argument("--minutes", type=float, help="training time (--full: 15)")
    ap.add_argument("--steps", type=int, help="training steps instead of a time")
    ap.add_argument("--scenes", type=int, help="unseen scenes to plan (--full: 200)")
    ap.add_argument("--latent", type=int, help="latent dimension (default: chosen from the demonstrations)")
    ap.add_argument("--w-tcp", type=float, help="weight of the task-space reconstruction loss (default: editmp train's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-o", "--out", type=Path, help="folder for the first plan's URScript program")
    args = ap.parse_args(argv)
    sized = args.full or any(v is not None for v in (args.n, args.minutes, args.steps, args.scenes, args.latent,
                                         args.w_tcp))
    if not sized:
        res = run(16, 80, None, 3, True, args.seed, args.out)
        return 0 if res["certified"] else 1
    n = args.n or 512
    steps = args.steps
    minutes = None if steps is not None else (args.minutes or 15.0)
    scenes = args.scenes or 200
    try:
        res = run(n, steps, minutes, scenes, False, args.seed, args.out, quiet=False, latent=args.latent,
                  w_tcp=args.w_tcp)
    except KeyboardInterrupt:
        print("\ninterrupted: nothing was written to benchmarks/results/own_task.json", file=sys.stderr)
        return 130
    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root))
    import platform
    import subprocess

    from benchmarks._results import merge_result

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True,
                            text=True).stdout.strip()
    res = {"commit": commit, "date": time.strftime("%Y-%m-%d"), "platform": platform.platform(), **res}
    key = "shelf/full" if (n, steps, minutes, scenes) == (512, None, 15.0, 200) else \
        f"shelf/n{n}_" + (f"steps{steps}" if steps is not None else f"min{minutes:g}") + f"_scenes{scenes}"
    if args.latent is not None:
        key += f"_latent{args.latent}"
    if args.w_tcp is not None:
        key += f"_wtcp{args.w_tcp:g}"
    merge_result(root / "benchmarks" / "results" / "own_task.json", key, res)
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
