"""The ``editmp`` command line (also ``python -m editmp``).

Commands built so far: ``demos`` (make demonstrations) and ``show`` (draw them). ``train``,
``coverage``, ``edit`` and ``plan`` (DESIGN.md) come with the learning, editing and
post-processing issues and are not available yet.
"""

from __future__ import annotations

import argparse
import sys

from safety import EditMPError

__all__ = ["main"]


def _cmd_demos(args) -> int:
    from .demos import generate_demos

    demos, stats = generate_demos(args.task, args.n, args.variance, args.seed, progress=not args.quiet)
    path = demos.save(args.out)
    rej = ", ".join(f"{k}: {v}" for k, v in sorted(stats.rejected.items())) or "none"
    print(f"wrote {len(demos)} {args.task} demonstrations ({args.variance} variance, seed {args.seed}) to {path}")
    print(f"{stats.demos_per_second:.1f} demos/s, {stats.attempts} scenes drawn; rejected: {rej}")
    return 0


def _cmd_show(args) -> int:
    from .demos import load_demos
    from .plotting import plot_demos

    demos = load_demos(args.demos)
    out = args.out or str(args.demos).rsplit(".", 1)[0] + ".png"
    title = demos.task or "demonstrations"
    path = plot_demos(demos.joints, demos.scenes, out, title=title, tool=args.tool)
    print(f"drew {len(demos)} demonstrations to {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="editmp", description="EditMP: editable movement primitives for the UR5")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demos", help="generate checked expert demonstrations")
    d.add_argument("--task", required=True, choices=["rectangle", "avoid", "chair"])
    d.add_argument("--variance", default="high", choices=["high", "low"])
    d.add_argument("-n", type=int, default=512, help="number of demonstrations (default 512)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("-o", "--out", required=True, help="output .npz file")
    d.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=_cmd_demos)
    s = sub.add_parser("show", help="draw the TCP paths of a demonstration file (.npz or .npy)")
    s.add_argument("demos")
    s.add_argument("-o", "--out", help="output picture (default: beside the file, .png)")
    s.add_argument("--tool", default="none", help="tool whose TCP to draw for joints-only .npy files")
    s.set_defaults(func=_cmd_show)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except EditMPError as e:
        print(f"editmp {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
