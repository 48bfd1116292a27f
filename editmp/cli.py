"""The ``editmp`` command line (also ``python -m editmp``).

Commands built so far: ``demos`` (make demonstrations), ``show`` (draw them, or a plan's 3D view), ``train`` (the
GAN, with its latent directions), ``coverage`` (Table III), ``edit`` (adapt a movement to a
scene) and ``plan`` (a certified trajectory, URScript program, CSV/JSON, pictures and a 3D view).

Every ``--task`` takes the names of :func:`editmp.task_names`: the library's tasks, tasks installed
under the entry-point group ``editmp.tasks``, and those registered by a module or ``.py`` file
given with ``--task-module`` (imported before the command runs; it calls
:func:`editmp.register_task`).
"""

from __future__ import annotations

import argparse
import sys

from safety import EditMPError, InvalidInputError

__all__ = ["main"]


def _cmd_demos(args) -> int:
    from .demos import DEMO_BLOCK, generate_demos, generate_demos_blocks

    if args.workers is None and args.ray is None and args.block is None:  # one generator, one process
        demos, stats = generate_demos(args.task, args.n, args.variance, args.seed, progress=not args.quiet,
                                      tool=args.tool)
        how = ""
    else:  # blocks, each from its own generator: the same set wherever they run
        from .parallel import Engine

        block = DEMO_BLOCK if args.block is None else args.block
        with Engine(workers=args.workers or (None if args.ray else 1), ray=args.ray) as engine:
            demos, stats = generate_demos_blocks(args.task, args.n, args.variance, args.seed, block=block,
                                                 engine=engine, progress=False if args.quiet else None,
                                                 tool=args.tool, task_modules=args.task_module or ())
            how = f", blocks of {block} on {engine.describe()}"
    path = demos.save(args.out)
    rej = ", ".join(f"{k}: {v}" for k, v in sorted(stats.rejected.items())) or "none"
    print(f"wrote {len(demos)} {args.task} demonstrations ({args.variance} variance, seed {args.seed}{how}) "
          f"to {path}")
    print(f"{stats.demos_per_second:.1f} demos/s, {stats.attempts} scenes drawn; rejected: {rej}")
    return 0


def _cmd_show(args) -> int:
    from pathlib import Path

    src = Path(args.demos)
    if src.suffix.lower() == ".json":  # an exported plan: its 3D view
        from .view import PlanView

        out = Path(args.out) if args.out else src.with_suffix(".html")
        if out.suffix.lower() != ".html":
            raise InvalidInputError("--out", "an .html file for a trajectory file (its 3D view)", str(out))
        view = PlanView.from_json(src)
        path = view.write_html(out)
        print(f"drew {view!r} to {path}")
        return 0
    from .demos import load_demos

    demos = load_demos(src, scenes=args.scenes)
    out = Path(args.out) if args.out else src.with_suffix(".png")
    title = demos.task or "demonstrations"
    if out.suffix.lower() == ".html":
        from .view import write_demos_html

        path = write_demos_html(demos.joints, demos.scenes, out, index=args.index, tool=args.tool)
        print(f"drew demonstration #{args.index} of {len(demos)} in its scene, with the others' TCP paths, to {path}")
        return 0
    from .plotting import plot_demos

    path = plot_demos(demos.joints, demos.scenes, out, title=title, tool=args.tool)
    print(f"drew {len(demos)} demonstrations to {path}")
    return 0


def _demos_and_task(path, task, scenes=None, tool=None):
    """The demonstrations, the task to train or measure, and its tool (from the scenes where they say)."""
    from .demos import load_demos
    from .tasks import get_task

    demos = load_demos(path, scenes=scenes)
    task = task or demos.task
    if task is None:
        raise InvalidInputError("--task", "a task name for a joints-only file", "nothing")
    t = get_task(task)
    if tool is None:
        tool = demos.tool
    elif demos.tool is not None and demos.tool != tool:
        raise InvalidInputError("tool", f"{tool!r} (given, or the model's)", f"{demos.tool!r} (the demonstrations' "
                                                                             f"scenes)")
    if tool is not None and not t.any_tool and tool != t.tool:
        raise InvalidInputError("tool", f"{t.tool!r} (the {task} task's tool)", f"{tool!r} (the demonstrations')")
    return demos, task, (tool if t.any_tool else None)


def _device_arg(spec: str, announce: bool = True, world: int = 1):
    """The torch device of ``--device`` (a typed error names the flag); says which where ``announce``
    (under torchrun, ``world`` > 1, one GPU per process)."""
    from .device import describe_device, resolve_device

    dev = resolve_device(spec, field="--device")
    if announce:
        if world > 1:
            where = "cuda:LOCAL_RANK, one GPU per process, NCCL" if dev.type == "cuda" else "cpu, gloo"
            where += f", {world} processes"
        else:
            where = describe_device(dev)
        print(f"device: {where}", flush=True)
    return dev


def _cmd_train(args) -> int:
    import os

    from .train import default_config, train

    rank0 = int(os.environ.get("RANK", "0")) == 0
    dev = _device_arg(args.device, announce=rank0, world=int(os.environ.get("WORLD_SIZE", "1")))
    demos, task, tool = _demos_and_task(args.demos, args.task, args.scenes, args.tool)
    if demos.task is not None and demos.task != task:
        print(f"training task {task} on demonstrations whose scenes are of task {demos.task}")
    cfg, choice = default_config(demos.joints, task, tool, batch=args.batch, latent=args.latent, w_tcp=args.w_tcp,
                                 w_task=args.w_task)
    if choice is not None and rank0:
        print(choice.summary() + " (--latent N sets it)")
    r = train(demos.joints, task, out=args.out, config=cfg, steps=args.steps, minutes=args.minutes, seed=args.seed,
              threads=args.threads, checkpoint=args.checkpoint, checkpoint_every=args.checkpoint_every,
              resume=args.resume, log=args.log or str(args.out) + ".csv", progress=not args.quiet,
              info={"demos_file": str(args.demos)}, device=dev, tool=tool)
    if rank0:
        from .directions import latent_directions

        t = r.model.task_object
        # the directions' reference scene: the task's own, else the first demonstration's
        ref = None if t.provides("sample_scene") else next((sc for sc in demos.scenes or () if sc.task == task), None)
        if t.provides("sample_scene") or ref is not None:
            r.model.directions = latent_directions(r.model, n=10000, seed=args.seed, scene=ref)
        else:
            print(f"no latent directions stored: task {task} has no scene sampler and the demonstrations no "
                  f"{task} scenes (paper-mode editing computes them from the scene it edits for)")
        r.model.save(args.out)
        print(f"trained {task} for {r.steps} steps ({r.steps - r.resumed_from} in this run, {r.seconds:.1f} s, "
              f"{r.steps_per_second:.1f} steps/s; latent {cfg.latent}); wrote {args.out}")
    return 0


def _cmd_coverage(args) -> int:
    from .coverage import coverage
    from .model import load_model

    dev = _device_arg(args.device)
    model = load_model(args.model)
    demos, _, _ = _demos_and_task(args.demos, model.task, args.scenes, model.tool)
    res = coverage(model, demos.joints, restarts=args.restarts, steps=args.steps, seed=args.seed, device=dev,
                   progress=not args.quiet)
    print(res.summary())
    return 0


def _cmd_edit(args) -> int:
    import json
    from pathlib import Path

    import numpy as np

    from safety.scene import atomic_write_text

    from .edit import edit
    from .model import load_model
    from .plotting import plot_movement

    dev = _device_arg(args.device, announce=args.mode == "paper")
    if args.mode == "fast" and dev.type != "cpu" and args.device != "auto":
        raise InvalidInputError("--device", "'cpu' or 'auto' with --mode fast (fast editing runs on the CPU)",
                                args.device)
    scene = _scene_arg(args.scene)
    model = load_model(args.model or scene.task)
    r = edit(model, scene, mode=args.mode, device=dev if args.mode == "paper" else None)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"task": scene.task, "mode": r.mode, "success": r.success, "waypoints": r.waypoints.tolist(),
           "z": r.z.tolist(), "ve": r.ve.tolist(), "vm": np.asarray(r.vm).tolist(),
           "error": dict(zip(r.error_names, r.error.tolist())), "eta": r.eta, "iterations": r.iterations,
           "seconds": r.seconds, "reason": r.reason, "scene": scene.to_dict()}
    atomic_write_text(out / "edit.json", json.dumps(doc, indent=1) + "\n")
    pic = plot_movement(r.waypoints, scene, out / "edit.png", title=f"{scene.task}: {r.mode} edit")
    print(r)
    print(f"wrote {out / 'edit.json'} and {pic}")
    return 0 if r.success else 1


def _scene_arg(name: str):
    """A scene file, or the name of an example scene shipped with the package (rectangle, avoid, chair)."""
    from pathlib import Path

    from safety import Scene

    from .model import example_scene_path
    from .tasks import TASKS

    if not Path(name).exists() and name in TASKS:
        name = example_scene_path(name)
    return Scene.from_json(name)


def _cmd_plan(args) -> int:
    import json
    from pathlib import Path

    from safety.scene import atomic_write_text

    from .plan import PlanConfig, PlanningError, plan

    scene = _scene_arg(args.scene)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = PlanConfig(mode=args.mode, controller=args.controller, speed=args.speed,
                     **({} if args.margin is None else {"margin": args.margin}))
    try:
        p = plan(scene, model=args.model, config=cfg)
    except PlanningError as e:
        atomic_write_text(out / "failure.json", json.dumps({"stage": e.stage, "reason": e.reason,
                                                            "scene": scene.to_dict()}, indent=1) + "\n")
        raise
    files = [p.to_urscript(out / "program.script", lookahead=args.lookahead, gain=args.gain),
             p.to_csv(out / "trajectory.csv"), p.to_json(out / "trajectory.json"),
             p.to_html(out / "plan.html")]
    if args.plots:  # matplotlib is imported only for these pictures, so only when asked
        from .plotting import plot_plan, plot_trajectory

        files += [plot_trajectory(p.trajectory, out / "limits.png", title=f"{scene.task}: joint motion against limits"),
                  plot_plan(p, out / "path.png", title=f"{scene.task}: TCP path")]
    print(p)
    print(p.certificate.summary())
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


_DEVICE_HELP = "auto (default: a CUDA device where torch sees one, else the CPU), cpu, cuda or cuda:N"


def _import_task_modules(names) -> None:
    """Import the modules or ``.py`` files of ``--task-module`` (they register their tasks)."""
    import importlib
    import importlib.util
    from pathlib import Path

    for name in names or ():
        try:
            if name.endswith(".py") or Path(name).is_file():
                path = Path(name)
                if not path.is_file():
                    raise FileNotFoundError(f"no file {path}")
                spec = importlib.util.spec_from_file_location(f"editmp_task_module_{path.stem}", path)
                mod = importlib.util.module_from_spec(spec)
                sys.modules[spec.name] = mod
                spec.loader.exec_module(mod)
            else:
                importlib.import_module(name)
        except EditMPError:
            raise
        except Exception as e:  # the user's module failed to import
            raise InvalidInputError("--task-module", "a module or .py file that imports (and registers its tasks)",
                                    f"{name}: {type(e).__name__}: {e}") from None


def _pre_args(argv):
    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--task-module", action="append")
    known, _ = pre.parse_known_args(argv)
    return known.task_module


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def build_parser() -> argparse.ArgumentParser:
    from .tasks import task_names

    names = list(task_names())
    p = argparse.ArgumentParser(prog="editmp", description="EditMP: editable movement primitives for the UR5")
    p.add_argument("--task-module", action="append", metavar="MODULE_OR_FILE",
                   help="import this module or .py file first (it registers tasks with editmp.register_task); "
                        "repeatable")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demos", help="generate checked expert demonstrations")
    d.add_argument("--task", required=True, choices=names)
    d.add_argument("--tool", help="tool to demonstrate with, for a task that takes any tool (reach; default: "
                                  "the task's default)")
    d.add_argument("--variance", default="high", choices=["high", "low"])
    d.add_argument("-n", type=int, default=512, help="number of demonstrations (default 512)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("-o", "--out", required=True, help="output .npz file")
    d.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    d.add_argument("--workers", type=_positive_int, metavar="N",
                   help="make the set in blocks on N local processes (1: this process); the same set for "
                        "every N and for --ray (docs/cluster.md); without --workers, --ray and --block one "
                        "generator makes it serially, as the shipped models' training sets were made")
    d.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                   help="make the set in blocks as Ray tasks: on a local Ray (no ADDRESS; --workers CPUs) or the "
                        "cluster at ADDRESS (auto, HOST:PORT, ray://HOST:10001); needs the extra 'cluster'")
    d.add_argument("--block", type=_positive_int, metavar="N",
                   help="demonstrations per block (default 64); the set depends on it")
    d.set_defaults(func=_cmd_demos)
    s = sub.add_parser("show", help="draw a demonstration file (.npz or .npy: TCP paths, .png or a 3D .html) or "
                                    "an exported plan (trajectory.json: its 3D view, .html)")
    s.add_argument("demos", help="demonstration file (.npz, .npy) or trajectory.json written by editmp plan")
    s.add_argument("-o", "--out", help="output: .png (demonstrations, top view) or .html (3D view; the only output "
                                       "of a trajectory.json); default beside the file, .png / .html")
    s.add_argument("--scenes", help="the scenes of a joints-only file, as JSON lines (one scene per line)")
    s.add_argument("--tool", default="none", help="tool whose TCP to draw for joints-only .npy files")
    s.add_argument("--index", type=int, default=0, help="which demonstration the 3D view shows in its scene "
                                                        "(default 0)")
    s.set_defaults(func=_cmd_show)
    t = sub.add_parser("train", help="train the EditMP GAN on demonstrations (.npz or (N, 8, 6) .npy)")
    t.add_argument("demos")
    t.add_argument("-o", "--out", required=True, help="model file to write (.pt)")
    t.add_argument("--task", choices=names, help="the task to learn (default: the scenes'; required for joints-only "
                                                 "files); any task whose scenes the demonstrations' can be, such as "
                                                 "reach for any demonstrations with start, target, tool and boxes")
    t.add_argument("--scenes", help="the scenes of a joints-only file, as JSON lines (one scene per line)")
    t.add_argument("--tool", help="the tool of joints-only demonstrations, for a task that takes any tool (reach)")
    t.add_argument("--minutes", type=float, help="wall-time budget of this run")
    t.add_argument("--steps", type=int, help="total steps (counting resumed ones)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, help="torch threads (default: torch's choice)")
    t.add_argument("--batch", type=int, help="batch size per process")
    t.add_argument("--latent", type=int, help="latent dimension (default: chosen from the demonstrations' affine "
                                              "bound, printed; editmp.latent)")
    t.add_argument("--w-tcp", type=float, help="weight of the task-space reconstruction loss (default 3)")
    t.add_argument("--w-task", type=float, help="weight of the task's invariants on samples (default 1 for a task "
                                                "with invariants, else 0)")
    t.add_argument("--checkpoint", help="checkpoint file (default: <out>.ckpt)")
    t.add_argument("--checkpoint-every", type=int, default=500, help="steps between checkpoints")
    t.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    t.add_argument("--log", help="loss log CSV (default: <out>.csv)")
    t.add_argument("--device", default="auto", help=_DEVICE_HELP)
    t.add_argument("-q", "--quiet", action="store_true")
    t.set_defaults(func=_cmd_train)
    c = sub.add_parser("coverage", help="share of demonstrations the generator regenerates (GAN inversion)")
    c.add_argument("model", help="model file or task name of a shipped model")
    c.add_argument("demos")
    c.add_argument("--scenes", help="the scenes of a joints-only file, as JSON lines (not needed for coverage)")
    c.add_argument("--restarts", type=int, default=4)
    c.add_argument("--steps", type=int, default=300)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--device", default="auto", help=_DEVICE_HELP)
    c.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=_cmd_coverage)
    e = sub.add_parser("edit", help="adapt the learned movement to a scene (latent editing)")
    e.add_argument("scene", help="scene JSON file")
    e.add_argument("--model", help="model file or task name (default: the shipped model of the scene's task)")
    e.add_argument("--mode", default="fast", choices=["fast", "paper"])
    e.add_argument("-o", "--out", default="out/edit", help="output folder (edit.json, edit.png)")
    e.add_argument("--device", default="cpu", help="where --mode paper optimises: auto, cpu (default), cuda or "
                                                   "cuda:N; fast mode runs on the CPU")
    e.set_defaults(func=_cmd_edit)
    pl = sub.add_parser("plan", help="plan a certified UR5 trajectory for a scene and export it (URScript, CSV, JSON)")
    pl.add_argument("scene", help="scene JSON file, or rectangle / avoid / chair for a shipped example scene")
    pl.add_argument("--model", help="model file or task name (default: the shipped model of the scene's task)")
    pl.add_argument("--mode", default="fast", choices=["fast", "paper"], help="editing mode")
    pl.add_argument("--controller", default="cb3", choices=["cb3", "e-series"])
    pl.add_argument("--speed", type=float, default=1.0, help="fraction of the joint limits, in (0, 1]")
    pl.add_argument("--margin", type=float, help="clearance [m] (default: the task's)")
    pl.add_argument("--lookahead", type=float, default=0.1, help="servoj lookahead time [s], 0.03 .. 0.2")
    pl.add_argument("--gain", type=float, default=300, help="servoj gain, 100 .. 2000")
    pl.add_argument("-o", "--out", default="out/plan", help="output folder")
    pl.add_argument("--plots", action="store_true",
                    help="also draw limits.png (joint motion against the limits) and path.png (the TCP path)")
    pl.set_defaults(func=_cmd_plan)
    return p


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        _import_task_modules(_pre_args(argv))
        parser = build_parser()
    except EditMPError as e:
        print(f"editmp: error: {e}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    if args.command == "train" and args.steps is None and args.minutes is None:
        args.minutes = 15.0
    try:
        return args.func(args)
    except EditMPError as e:
        print(f"editmp {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # Ctrl-C: one line, no traceback; jobs stopped (editmp.parallel); files are written atomically
        msg = str(e) or "interrupted"
        print(f"\neditmp {args.command}: {msg}", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
