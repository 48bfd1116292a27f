"""What an executed trajectory does, judged apart from the project: the UR5's DH kinematics and the
scene's own numbers, not the path law, the project's kinematics or its certificate.

    figures(scene_dict, q) -> {"plane_mm": ..., "edge_mm": ..., ...}   # worst sample of one plan

Per task (every figure is the worst over the samples q (n, 6) of one plan):

- rectangle: ``plane_mm`` (|z - 0.109|), ``edge_mm`` (distance to the ideal rectangle's edges
  p0 -> ... -> p7, from the scene's w, h, x0, y0), ``orientation_deg`` (angle of the pen's frame to
  the rotation vector (1.132, -1.331, -1.341)), ``end_mm`` (last sample to p7);
- avoid: ``height_mm`` (|z - 0.025| of the cube's centre), ``tilt_deg`` (tool axis against straight
  down), ``end_mm`` (last sample to the scene's target);
- chair: ``end_mm``, ``end_tilt_deg``, and over the final run of samples within 30 mm above the
  target, ``approach_line_mm`` (horizontal distance to the vertical line through the target) and
  ``approach_tilt_deg``; ``vertical_descent_mm``, the height above the target from which the TCP
  stays within 1 mm of that line to the end.

The DH parameters are the UR5's (d1 as in the URDF, 0.089159 m); the TCP offsets along tool0's z
are TASKS' (pen 0, gripper cube 0.10 m, screwdriver 0.15 m).
"""

from __future__ import annotations

import numpy as np

D = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
A = (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)
ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)
TCP_Z = {"pen": 0.0, "gripper_cube": 0.10, "screwdriver": 0.15}
PEN_ROTVEC = (1.132, -1.331, -1.341)


def dh_fk(q: np.ndarray, tcp_z: float = 0.0) -> np.ndarray:
    """Poses (n, 4, 4) of the TCP (tool0 moved ``tcp_z`` along its z) in the UR base frame."""
    q = np.atleast_2d(np.asarray(q, float))
    T = np.broadcast_to(np.eye(4), (len(q), 4, 4)).copy()
    for i in range(6):
        ct, st = np.cos(q[:, i]), np.sin(q[:, i])
        ca, sa = np.cos(ALPHA[i]), np.sin(ALPHA[i])
        M = np.zeros((len(q), 4, 4))
        M[:, 0, 0], M[:, 0, 1], M[:, 0, 2], M[:, 0, 3] = ct, -st * ca, st * sa, A[i] * ct
        M[:, 1, 0], M[:, 1, 1], M[:, 1, 2], M[:, 1, 3] = st, ct * ca, -ct * sa, A[i] * st
        M[:, 2, 1], M[:, 2, 2], M[:, 2, 3] = sa, ca, D[i]
        M[:, 3, 3] = 1.0
        T = T @ M
    off = np.eye(4)
    off[2, 3] = tcp_z
    return T @ off


def _rotvec(rv) -> np.ndarray:
    rv = np.asarray(rv, float)
    th = np.linalg.norm(rv)
    k = rv / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def _seg_dist(x: np.ndarray, P: np.ndarray) -> np.ndarray:
    best = np.full(len(x), np.inf)
    for a, b in zip(P[:-1], P[1:]):
        d = b - a
        lam = np.clip((x - a) @ d / (d @ d), 0, 1)
        best = np.minimum(best, np.linalg.norm(x - (a + lam[:, None] * d), axis=1))
    return best


def figures(scene: dict, q) -> dict:
    """The worst-sample figures (see the module docstring) of samples q (n, 6) in ``scene`` (the
    scene's JSON dict)."""
    task, tool = scene["task"], scene["tool"]
    T = dh_fk(q, TCP_Z[tool])
    p, z_axis = T[:, :3, 3], T[:, :3, 2]
    target = np.asarray(scene["target"], float)
    deg = np.degrees
    if task == "rectangle":
        w, h, x0, y0 = (float(scene["params"][k]) for k in ("w", "h", "x0", "y0"))
        xy = [(x0, y0), (x0 + w / 2, y0), (x0 + w, y0), (x0 + w, y0 + h / 2), (x0 + w, y0 + h),
              (x0 + w / 2, y0 + h), (x0, y0 + h), (x0, y0 + h / 2)]
        P = np.array([(a, b, 0.109) for a, b in xy])
        R = _rotvec(PEN_ROTVEC)
        cosang = np.clip((np.einsum("nij,ij->n", T[:, :3, :3], R) - 1) / 2, -1, 1)
        return {"plane_mm": 1e3 * float(np.abs(p[:, 2] - 0.109).max()),
                "edge_mm": 1e3 * float(_seg_dist(p, P).max()),
                "orientation_deg": float(deg(np.arccos(cosang)).max()),
                "end_mm": 1e3 * float(np.linalg.norm(p[-1] - P[-1]))}
    if task == "avoid":
        tilt = deg(np.arccos(np.clip(-z_axis[:, 2], -1, 1)))
        return {"height_mm": 1e3 * float(np.abs(p[:, 2] - 0.025).max()), "tilt_deg": float(tilt.max()),
                "end_mm": 1e3 * float(np.linalg.norm(p[-1] - target))}
    if task == "chair":
        low = p[:, 2] <= target[2] + 0.03 + 1e-9
        i = len(p) - 1
        while i > 0 and low[i - 1]:
            i -= 1
        run = slice(i, len(p))
        tilt = deg(np.arccos(np.clip(-z_axis[:, 2], -1, 1)))
        hd = np.linalg.norm(p[:, :2] - target[:2], axis=1)
        j = len(p) - 1
        while j > 0 and hd[j - 1] <= 1e-3:
            j -= 1
        return {"end_mm": 1e3 * float(np.linalg.norm(p[-1] - target)), "end_tilt_deg": float(tilt[-1]),
                "approach_line_mm": 1e3 * float(hd[run].max()),
                "approach_tilt_deg": float(tilt[run].max()),
                "vertical_descent_mm": 1e3 * float(p[j:, 2].max() - target[2])}
    raise ValueError(f"unknown task {task!r}")
