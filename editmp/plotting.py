"""Pictures of demonstrations and movements (matplotlib; imported only by the command line)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from safety import Scene, fk_batch, get_tool

from .tasks import dense_path

__all__ = ["plot_demos", "plot_movement", "plot_plan", "plot_trajectory", "save_figure"]


def _tcp_paths(joints: np.ndarray, tools: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Dense TCP paths (N, K, 3) and waypoint TCPs (N, 8, 3)."""
    dense = dense_path(joints, 12)
    P, W = [], []
    for i, tool in enumerate(tools):
        tcp = get_tool(tool).tcp
        P.append(fk_batch(dense[i], tcp)[:, :3, 3])
        W.append(fk_batch(joints[i], tcp)[:, :3, 3])
    return np.array(P), np.array(W)


def _draw_boxes(ax, scene: Scene, color="tab:red"):
    from matplotlib.patches import Polygon

    for ob in scene.obstacles:
        h = ob.size / 2
        corners = np.array([[-h[0], -h[1], 0], [h[0], -h[1], 0], [h[0], h[1], 0], [-h[0], h[1], 0]])
        xy = (corners @ ob.rotation.T + ob.center)[:, :2]
        c = "gold" if ob.name == "B" else ("tab:brown" if ob.name == "plate" else color)
        ax.add_patch(Polygon(xy, closed=True, facecolor=c, edgecolor="k", alpha=0.35 if ob.name == "plate" else 0.6,
                             lw=0.8))


def plot_demos(joints: np.ndarray, scenes, out: str | Path, title: str = "", n_panels: int = 6,
               tool: str = "none") -> Path:
    """Draw the TCP paths of demonstrations, top view, with their obstacles (paper Fig. 1, Fig. 6).

    Left: all paths (up to 300). Right: ``n_panels`` single demonstrations, each in its own scene.
    ``scenes`` may be None (joints-only files): then the TCP is that of ``tool``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    joints = np.asarray(joints)
    n = len(joints)
    tools = [s.tool for s in scenes] if scenes else [tool] * n
    sel = np.linspace(0, n - 1, min(n, 300)).astype(int)
    P, W = _tcp_paths(joints[sel], [tools[i] for i in sel])
    n_panels = min(n_panels, n)
    fig = plt.figure(figsize=(13, 5.5))
    gs = fig.add_gridspec(2, 4, width_ratios=[2, 1, 1, 1])
    ax = fig.add_subplot(gs[:, 0])
    for k in range(len(sel)):
        ax.plot(P[k, :, 0], P[k, :, 1], lw=0.6, alpha=0.35)
    ax.scatter(W[:, :, 0].ravel(), W[:, :, 1].ravel(), s=2, c="k", alpha=0.3)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (base frame)")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{title}: {len(sel)} of {n} TCP paths" if title else f"{len(sel)} of {n} TCP paths")
    ax.grid(alpha=0.3)
    picks = np.linspace(0, len(sel) - 1, n_panels).astype(int) if n_panels else []
    for j, k in enumerate(picks):
        a = fig.add_subplot(gs[j // 3, 1 + j % 3])
        i = sel[k]
        if scenes:
            _draw_boxes(a, scenes[i])
            a.plot(*scenes[i].target[:2], "g*", ms=9)
        a.plot(P[k, :, 0], P[k, :, 1], "b-", lw=1)
        a.plot(W[k, :, 0], W[k, :, 1], "ko", ms=3)
        a.set_aspect("equal")
        a.set_title(f"#{i}", fontsize=8)
        a.tick_params(labelsize=6)
        a.grid(alpha=0.3)
        if scenes and scenes[i].task == "chair":
            a.set_title(f"#{i}: apex z = {W[k, 4, 2]:.2f} m", fontsize=8)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.tmp{out.suffix}")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(out)
    return out


def save_figure(fig, out: str | Path, dpi: int = 110) -> Path:
    """Save a matplotlib figure atomically (temporary file, then rename) and close it."""
    import matplotlib.pyplot as plt

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.tmp{out.suffix}")
    fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    tmp.replace(out)
    return out


def plot_movement(movements, scene: Scene, out: str | Path, title: str = "", labels=None) -> Path:
    """TCP paths of one or more movements (8, 6) in a scene: top view (x-y) and side view (x-z).

    ``movements``: (8, 6) or a list of (m, 6) joint paths (waypoints or dense samples) [rad].
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    if isinstance(movements, np.ndarray) and movements.ndim == 2:
        movements = [movements]
    tcp = get_tool(scene.tool).tcp
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.8))
    _draw_boxes(a, scene)
    for ob in scene.obstacles:  # side view: axis-aligned extents
        lo = ob.center - ob.size / 2
        b.add_patch(Rectangle((lo[0], lo[2]), ob.size[0], ob.size[2], facecolor="tab:red", alpha=0.3, edgecolor="k"))
    for k, tau in enumerate(movements):
        tau = np.asarray(tau, float)
        dense = dense_path(tau, 12) if len(tau) <= 16 else tau
        P = fk_batch(dense, tcp)[:, :3, 3]
        W = fk_batch(tau, tcp)[:, :3, 3] if len(tau) <= 16 else None
        lab = labels[k] if labels else None
        for ax, (i, j) in ((a, (0, 1)), (b, (0, 2))):
            line, = ax.plot(P[:, i], P[:, j], lw=1.2, label=lab if ax is a else None)
            if W is not None:
                ax.plot(W[:, i], W[:, j], "o", ms=3, color=line.get_color())
    for ax, yl in ((a, "y [m]"), (b, "z [m]")):
        ax.plot(scene.target[0], scene.target[1 if ax is a else 2], "g*", ms=11)
        ax.set_xlabel("x [m] (base frame)")
        ax.set_ylabel(yl)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    a.set_title(f"{title} (top view)" if title else "top view")
    b.set_title("side view")
    if labels:
        a.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, out)


def plot_plan(plan, out: str | Path, title: str = "") -> Path:
    """What a plan's TCP does, against what the task asks: top view, side view, and the task's
    checks along the motion.

    Top (x-y) and side (x-z) views: the obstacles, the task's ideal path (the path law's polylines:
    the rectangle's edges, the cube's polyline, the descent), the target, the executed TCP path
    (every sample of the certified trajectory), the edited waypoints and the final ones. The side
    view's z axis spans at least 40 mm, so that a path in a plane is a readable line, not a strip.
    The third panel draws each check of the path law in millimetres against time, with its limit.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    scene, tr, tp = plan.scene, plan.trajectory, plan.path
    tcp = get_tool(scene.tool).tcp
    P = fk_batch(np.asarray(tr.q), tcp)[:, :3, 3]
    Wr = fk_batch(np.asarray(plan.raw_waypoints), tcp)[:, :3, 3]
    Wf = fk_batch(np.asarray(plan.waypoints), tcp)[:, :3, 3]
    fig = plt.figure(figsize=(14, 4.8))
    gs = fig.add_gridspec(1, 3, width_ratios=[1.1, 1.1, 1.0])
    a, b, c = (fig.add_subplot(gs[0, i]) for i in range(3))
    _draw_boxes(a, scene)
    for ob in scene.obstacles:
        lo = ob.center - ob.size / 2
        b.add_patch(Rectangle((lo[0], lo[2]), ob.size[0], ob.size[2], facecolor="tab:red", alpha=0.3, edgecolor="k"))
    first = True
    for piece in tp.law.pieces:
        if hasattr(piece, "points"):
            Q = np.asarray(piece.points)
            for ax, (i, j) in ((a, (0, 1)), (b, (0, 2))):
                ax.plot(Q[:, i], Q[:, j], "--", color="0.45", lw=1.6, label="task path (ideal)" if first and ax is a
                        else None, zorder=1)
            first = False
    for ax, (i, j) in ((a, (0, 1)), (b, (0, 2))):
        ax.plot(P[:, i], P[:, j], "-", color="tab:blue", lw=1.3, label="executed TCP" if ax is a else None, zorder=3)
        ax.plot(Wr[:, i], Wr[:, j], "o", ms=4, mfc="none", color="tab:orange", label="edited waypoints" if ax is a
                else None, zorder=4)
        ax.plot(Wf[:, i], Wf[:, j], "x", ms=5, color="k", label="final waypoints" if ax is a else None, zorder=5)
        ax.plot(scene.target[i], scene.target[j], "g*", ms=12, label="target" if ax is a else None, zorder=6)
        ax.set_xlabel("x [m] (base frame)")
        ax.grid(alpha=0.3)
    a.set_ylabel("y [m]")
    a.set_aspect("equal", adjustable="datalim")
    b.set_ylabel("z [m]")
    z = np.concatenate([P[:, 2], Wr[:, 2], [scene.target[2]]])
    mid, half = (z.max() + z.min()) / 2, max((z.max() - z.min()) / 2 * 1.15, 0.02)
    b.set_ylim(mid - half, mid + half)
    b.ticklabel_format(axis="y", useOffset=False)
    a.set_title(f"{title} (top view)" if title else "top view")
    b.set_title("side view")
    a.legend(fontsize=7, loc="best")
    for chk, idx, vals in tp.values(tr.q, tr.s):
        if chk.unit != "m" or len(idx) < 2:
            continue
        line, = c.plot(tr.t[idx], vals * 1e3, lw=1.1, label=f"{chk.name} (max {vals.max() * 1e3:.3g} mm)")
        c.axhline(chk.limit * 1e3, color=line.get_color(), ls="--", lw=0.8)
    for t_stop in tr.t[np.isin(tr.s, tp.path.stops)][::2]:
        c.axvline(t_stop, color="0.8", lw=0.6, zorder=0)
    c.set_xlabel("t [s]")
    c.set_ylabel("deviation [mm] (dashed: limit)")
    c.set_title("the task's checks on every sample")
    c.grid(alpha=0.3)
    c.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    return save_figure(fig, out)


def plot_trajectory(traj, out: str | Path, title: str = "") -> Path:
    """Joint position, velocity, acceleration and jerk of a trajectory against its limits.

    Velocity, acceleration and jerk are the finite differences at the control period, as the
    controller sees them (``traj.controller_derivatives()``); dashed lines are the limits.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lim = traj.limits
    qd, qdd, qddd = traj.controller_derivatives()
    rows = [("position [rad]", traj.q, None), ("velocity [rad/s]", qd, lim.velocity),
            ("acceleration [rad/s^2]", qdd, lim.acceleration), ("jerk [rad/s^3]", qddd, lim.jerk)]
    fig, axes = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
    for ax, (name, y, L) in zip(axes, rows):
        t = traj.dt * (np.arange(len(y)) - (len(y) - len(traj.t)) // 2) if len(y) != len(traj.t) else traj.t
        for j in range(6):
            line, = ax.plot(t, y[:, j], lw=1, label=f"q{j}")
            if L is not None:
                ax.axhline(L[j], color=line.get_color(), ls="--", lw=0.7)
                ax.axhline(-L[j], color=line.get_color(), ls="--", lw=0.7)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=6, fontsize=7)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title or f"{traj.controller}: {traj.n_samples} samples, dt {traj.dt} s, {traj.duration:.2f} s")
    fig.tight_layout()
    return save_figure(fig, out)
