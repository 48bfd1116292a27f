"""Forward and inverse kinematics of the UR5, in three views generated from one pinocchio model.

- numeric: :func:`fk` (pinocchio) and :func:`joint_poses` (batched numpy, the same chain);
- batched differentiable: :func:`fk_torch`, :func:`joint_poses_torch` (float32 or float64);
- symbolic: :func:`fk_casadi`, :func:`joint_poses_casadi` (CasADi SX or MX);
- positions only: :func:`tcp_positions` (numpy), :func:`tcp_positions_torch` (differentiable): the
  TCP's position without the rotations; on the 8136 configurations of one avoid editing step about 3x
  (numpy) and 4.5x (torch float32) cheaper than the full poses (``benchmarks/bench_world.py``).

All poses are 4x4 homogeneous transforms in the task frame ``base`` [m]. ``tcp`` is an optional
4x4 pose of the tool centre point in ``tool0``; without it the pose of ``tool0`` is returned.
The three views are held equal by ``tests/test_kinematics.py`` (1e-9 m on random configurations).
"""

from __future__ import annotations

import numpy as np

from .errors import InvalidInputError, UnreachableError
from .robot import Robot, load_ur5

__all__ = [
    "fk",
    "joint_poses",
    "fk_batch",
    "fk_torch",
    "joint_poses_torch",
    "tcp_positions",
    "tcp_positions_torch",
    "fk_casadi",
    "joint_poses_casadi",
    "ik",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "pose",
]


def rotvec_to_matrix(rv) -> np.ndarray:
    """Rotation matrix (3, 3) of a rotation vector (3,) [rad]."""
    rv = np.asarray(rv, float)
    th = np.linalg.norm(rv)
    if th < 1e-12:
        return np.eye(3)
    k = rv / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def matrix_to_rotvec(R) -> np.ndarray:
    """Rotation vector (3,) of a rotation matrix (3, 3)."""
    import pinocchio as pin

    return np.asarray(pin.log3(np.asarray(R, float)))


def pose(R=None, p=None) -> np.ndarray:
    """A 4x4 transform from a rotation (3x3) and a translation (3,)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if p is not None:
        T[:3, 3] = p
    return T


_DATA: dict = {}


def _pin_data(robot: Robot):
    """A pinocchio Data for the robot's model, reused between calls (not thread-safe)."""
    key = id(robot.model)
    if key not in _DATA:
        _DATA[key] = robot.model.createData()
    return _DATA[key]


def _check_q(q, name="q") -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (6,):
        raise InvalidInputError(name, "joint angles of shape (..., 6)", f"shape {q.shape}")
    return q


# ----------------------------------------------------------------------------- numeric views

def fk(q, tcp=None, robot: Robot | None = None) -> np.ndarray:
    """Pose (4, 4) of tool0 (or of ``tcp``) in ``base`` for one configuration q (6,), by pinocchio."""
    import pinocchio as pin

    robot = robot or load_ur5()
    q = _check_q(q)
    data = _pin_data(robot)
    pin.framesForwardKinematics(robot.model, data, q)
    T = robot.chain.world_to_base @ data.oMf[robot.tool0_frame_id].homogeneous
    return T if tcp is None else T @ tcp


def _pose_chain(robot: Robot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The chain folded for :func:`joint_poses`, cached per robot.

    Joint i's motion in its parent's frame is P_i R_i(q_i) = A0_i + sin(q_i) A1_i + (1 - cos(q_i)) A2_i
    (Rodrigues: (A0, A1, A2) = P_i^R (I, K_i, K_i^2), K_i the cross-product matrix of the unit axis)
    with the translation t_i. Returns C (6, 10, 3) with ``C[i, 3 k + b, j] = A_k[j, b]`` and
    ``C[i, 9] = t_i``, so that for a rotation stored transposed (``Rt[j, a] = R[a, j]``),
    ``(C[i] @ Rt)[3 k + b, a] = (R A_k)[a, b]`` and row 9 is R t_i; B (3, 3, 3, 1): joint 0's
    (A0, A1, A2) with the world-to-base rotation folded in, each transposed; p0 (3,): joint 0's
    origin in ``base``.
    """
    hit = _POSE_CHAINS.get(id(robot))
    if hit is not None and hit[0] is robot:  # the robot itself kept: an id is reused once it is gone
        return hit[1]
    ch = robot.chain
    A = np.empty((6, 3, 3, 3))  # joint, term k, row, column
    for i in range(6):
        a = np.asarray(ch.axes[i], float)
        K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        PR = np.asarray(ch.placements[i][:3, :3], float)
        A[i] = PR, PR @ K, PR @ K @ K
    t = np.array([np.asarray(ch.placements[i][:3, 3], float) for i in range(6)])
    W = np.asarray(ch.world_to_base, float)
    C = np.empty((6, 10, 3))
    C[:, :9] = A.transpose(0, 1, 3, 2).reshape(6, 9, 3)
    C[:, 9] = t
    B = np.ascontiguousarray((W[:3, :3] @ A[0]).transpose(0, 2, 1))[..., None]
    p0 = W[:3, :3] @ t[0] + W[:3, 3]
    out = (C, B, p0)
    for arr in out:
        arr.setflags(write=False)
    _POSE_CHAINS[id(robot)] = (robot, out)
    return out


_POSE_CHAINS: dict = {}


def _joint_frames(q: np.ndarray, robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """Rotations RR (6, 3, 3, n) and positions PP (6, 3, n) of the joint frames in ``base`` for
    configurations q (n, 6), component-major: ``RR[i, b, a, m]`` is entry (a, b) of joint i's
    rotation at configuration m, so that every step below works on contiguous rows of length n.

    One step per joint: R_i = R_{i-1} (A0 + s A1 + c1 A2), p_i = p_{i-1} + R_{i-1} t_i, with the
    four products R_{i-1} (A0 | A1 | A2 | t_i) as one matrix product (10, 3) @ (3, 3 n).
    """
    C, B, p0 = _pose_chain(robot)
    Q = np.ascontiguousarray(q.T)  # (6, n): each joint's angles one contiguous row
    n = Q.shape[1]
    SC = np.empty((2, 6, n))
    np.sin(Q, out=SC[0])
    np.cos(Q, out=SC[1])
    np.subtract(1.0, SC[1], out=SC[1])
    SC = SC[:, :, None, None, :]  # (2, 6, 1, 1, n)
    RR = np.empty((6, 3, 3, n))
    PP = np.empty((6, 3, n))
    # one buffer for every joint's product (10, 3 n), its views made once (the same products, into place)
    U = np.empty((10, 3 * n))
    Uv = U.reshape(10, 3, n)
    U9, U0 = Uv[9], Uv[0:3]
    W = Uv[3:9].reshape(2, 3, 3, n)
    W0, W1 = W[0], W[1]
    R = RR[0]
    np.multiply(B[1], SC[0, 0], out=R)
    R += B[0]
    np.multiply(B[2], SC[1, 0], out=W0)  # W0 free until the first product: the temporary of B[2] * SC[1, 0]
    R += W0
    PP[0] = p0[:, None]
    R2 = RR.reshape(6, 3, 3 * n)  # R2[i] is joint i's rotation as the (3, 3 n) operand of the next product
    for i in range(1, 6):
        np.matmul(C[i], R2[i - 1], out=U)
        np.add(PP[i - 1], U9, out=PP[i])
        W *= SC[:, i]
        R = RR[i]
        np.add(U0, W0, out=R)
        R += W1
    return RR, PP


_BOTTOM = np.array([0.0, 0.0, 0.0, 1.0])  # a pose's last row
_BOTTOM.setflags(write=False)


def _joint_poses_into(q: np.ndarray, robot: Robot, out: np.ndarray) -> None:
    """:func:`joint_poses` of configurations q (n, 6), written into ``out`` (n, 6, 4, 4) (a view may do)."""
    RR, PP = _joint_frames(q, robot)
    out[..., :3, :3] = RR.transpose(3, 0, 2, 1)
    out[..., :3, 3] = PP.transpose(2, 0, 1)
    out[..., 3, :] = _BOTTOM  # (0, 0, 0, 1) in one assignment


def joint_poses(q, robot: Robot | None = None) -> np.ndarray:
    """Poses (..., 6, 4, 4) of the six joint frames in ``base``, batched over q (..., 6)."""
    robot = robot or load_ur5()
    q = _check_q(q)
    q2 = q.reshape(-1, 6)
    out = np.empty((len(q2), 6, 4, 4))
    _joint_poses_into(q2, robot, out)
    return out.reshape(q.shape[:-1] + (6, 4, 4))


def fk_batch(q, tcp=None, robot: Robot | None = None) -> np.ndarray:
    """Poses (..., 4, 4) of tool0 (or ``tcp``) in ``base``, batched numpy over q (..., 6)."""
    robot = robot or load_ur5()
    q = _check_q(q)
    RR, PP = _joint_frames(q.reshape(-1, 6), robot)
    F = np.asarray(robot.chain.flange, float)
    if tcp is not None:
        F = F @ np.asarray(tcp, float)
    n = RR.shape[-1]
    # the last frame times F: rotation R5 F^R, position p5 + R5 F^t, one product (4, 3) @ (3, 3 n)
    G = np.concatenate([F[:3, :3].T, F[None, :3, 3]])  # rows: columns of F^R, then F^t
    U = (G @ RR[5].reshape(3, 3 * n)).reshape(4, 3, n)
    out = np.empty((n, 4, 4))
    out[:, :3, :3] = U[:3].transpose(2, 1, 0)
    out[:, :3, 3] = (PP[5] + U[3]).T
    out[:, 3, :3] = 0.0
    out[:, 3, 3] = 1.0
    return out.reshape(q.shape[:-1] + (4, 4))


# ----------------------------------------------------------------------------- torch view

def joint_poses_torch(q, robot: Robot | None = None):
    """Poses (..., 6, 4, 4) of the joint frames in ``base``; q a torch tensor (..., 6).

    Differentiable; computed in q's dtype (float32 or float64) and device.
    """
    import torch

    robot = robot or load_ur5()
    ch = robot.chain
    if q.shape[-1] != 6:
        raise InvalidInputError("q", "a tensor of shape (..., 6)", f"shape {tuple(q.shape)}")
    kw = dict(dtype=q.dtype, device=q.device)
    axes = torch.tensor(np.array(ch.axes), **kw)
    K = torch.zeros(6, 3, 3, **kw)
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axes[:, 2], axes[:, 1], -axes[:, 0]
    K = K - K.transpose(-1, -2)
    s, c = torch.sin(q)[..., None, None], torch.cos(q)[..., None, None]
    R = torch.eye(3, **kw) + s * K + (1 - c) * (K @ K)  # (..., 6, 3, 3)
    P = torch.tensor(np.array(ch.placements), **kw)
    W = torch.tensor(np.array(ch.world_to_base), **kw)
    # rotation and translation composed apart (cheaper than 4x4 products): T_i = T_{i-1} P_i R_i
    Rw, pw = W[:3, :3], W[:3, 3]
    rots, poss = [], []
    for i in range(6):
        pw = pw + Rw @ P[i, :3, 3]
        Rw = (Rw @ P[i, :3, :3]) @ R[..., i, :, :]
        rots.append(Rw)
        poss.append(pw.expand(q.shape[:-1] + (3,)))
    Rs = torch.stack(rots, dim=-3)  # (..., 6, 3, 3)
    ps = torch.stack(poss, dim=-2)[..., None]  # (..., 6, 3, 1)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], **kw).expand(Rs.shape[:-2] + (1, 4))
    return torch.cat([torch.cat([Rs, ps], dim=-1), bottom], dim=-2)


def fk_torch(q, tcp=None, robot: Robot | None = None):
    """Pose (..., 4, 4) of tool0 (or ``tcp``, a 4x4 array) in ``base``; q a torch tensor (..., 6)."""
    import torch

    robot = robot or load_ur5()
    T = joint_poses_torch(q, robot)[..., 5, :, :] @ torch.tensor(np.array(robot.chain.flange), dtype=q.dtype, device=q.device)
    if tcp is not None:
        T = T @ torch.tensor(np.array(tcp, dtype=float), dtype=q.dtype, device=q.device)
    return T


# ----------------------------------------------------------------------------- positions only

def _position_chain(tcp, robot: Robot) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The chain folded for :func:`tcp_positions`, cached per (robot, tcp).

    For joint i (Rodrigues, unit axis a_i with cross-product matrix K_i), a point v in joint i's
    frame lands at P_i R_i(q_i) v = A0_i v + sin(q_i) A1_i v + (1 - cos(q_i)) A2_i v + t_i in the
    parent's frame, with (A0, A1, A2) = P_i^R (I, K_i, K_i^2): one (9, 3) matrix per joint.
    Returns M (6, 9, 3), t (6, 3), the TCP point in the last joint's frame (3,) and the last
    joint's product M[5] @ v0 (9, 1), the same for every configuration (computed as the batched
    product computes it, column by column).
    """
    key = (id(robot), None if tcp is None else np.asarray(tcp, float).tobytes())
    hit = _POSITION_CHAINS.get(key)
    if hit is not None and hit[0] is robot:  # the robot itself kept: an id is reused once it is gone
        return hit[1]
    ch = robot.chain
    M = np.empty((6, 9, 3))
    for i in range(6):
        a = np.asarray(ch.axes[i], float)
        K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        PR = np.asarray(ch.placements[i][:3, :3], float)
        M[i] = np.concatenate([PR, PR @ K, PR @ K @ K])
    t = np.array([np.asarray(ch.placements[i][:3, 3], float) for i in range(6)])
    F = np.asarray(ch.flange, float) @ (np.eye(4) if tcp is None else np.asarray(tcp, float))
    # the world-to-base transform folded into joint 0 (a fixed rigid motion before it)
    W = np.asarray(ch.world_to_base, float)
    M[0] = np.concatenate([W[:3, :3] @ M[0][3 * k:3 * k + 3] for k in range(3)])
    t[0] = W[:3, :3] @ t[0] + W[:3, 3]
    v0 = F[:3, 3].copy()
    u5 = (M[5] @ np.broadcast_to(v0[:, None], (3, 2)))[:, :1].copy()
    out = (M, t, v0, u5)
    if len(_POSITION_CHAINS) >= 64:
        _POSITION_CHAINS.clear()
    _POSITION_CHAINS[key] = (robot, out)
    return out


_POSITION_CHAINS: dict = {}


def tcp_positions(q, tcp=None, robot: Robot | None = None) -> np.ndarray:
    """Positions (..., 3) [m] in ``base`` of tool0 (or ``tcp``), batched numpy over q (..., 6).

    Equal to ``fk_batch(q, tcp)[..., :3, 3]`` (tested to 1e-12 m), without the rotations.
    """
    robot = robot or load_ur5()
    q = _check_q(q)
    M, t, _, u = _position_chain(tcp, robot)
    # joints-first layout (6, n): every row below is contiguous, each step one (9, 3) @ (3, n)
    # product instead of (..., 9) rows gathered with strides; the sines and the cosines' terms in
    # one array, so that one product scales both terms of a step (the same values, term by term)
    Q = np.ascontiguousarray(q.reshape(-1, 6).T)
    n = Q.shape[1]
    SC = np.empty((2, 6, n))
    np.sin(Q, out=SC[0])
    np.cos(Q, out=SC[1])
    np.subtract(1.0, SC[1], out=SC[1])
    SC = SC[:, :, None, :]  # (2, 6, 1, n)
    # the last joint acts on the fixed TCP point: its product u is one column, for every configuration
    v = np.empty((3, n))
    w = u[3:9].reshape(2, 3, 1) * SC[:, 5]
    np.add(u[0:3], w[0], out=v)
    v += w[1]
    v += t[5][:, None]
    # one buffer for every joint's product (9, n), its views made once (the same products and sums, into place)
    u = np.empty((9, n))
    w = u[3:9].reshape(2, 3, n)
    u0, w0, w1 = u[0:3], w[0], w[1]
    tc = t[:, :, None]
    for i in range(4, -1, -1):
        np.matmul(M[i], v, out=u)  # (9, n)
        w *= SC[:, i]
        np.add(u0, w0, out=v)  # v is read by the product above before it is written here
        v += w1
        v += tc[i]
    return v.T.reshape(q.shape[:-1] + (3,))


def tcp_positions_torch(q, tcp=None, robot: Robot | None = None):
    """Differentiable :func:`tcp_positions` of a torch tensor q (..., 6), in q's dtype and device."""
    import torch

    robot = robot or load_ur5()
    if q.shape[-1] != 6:
        raise InvalidInputError("q", "a tensor of shape (..., 6)", f"shape {tuple(q.shape)}")
    M, t, v0, _ = _position_chain(tcp, robot)
    kw = dict(dtype=q.dtype, device=q.device)
    Mt, tt = torch.as_tensor(M, **kw).transpose(-1, -2), torch.as_tensor(t, **kw)
    s, c1 = torch.sin(q), 1.0 - torch.cos(q)
    v = torch.as_tensor(v0, **kw).expand(q.shape[:-1] + (3,))
    for i in range(5, -1, -1):
        u = v @ Mt[i]
        v = u[..., 0:3] + s[..., i, None] * u[..., 3:6] + c1[..., i, None] * u[..., 6:9] + tt[i]
    return v


# ----------------------------------------------------------------------------- CasADi view

def joint_poses_casadi(q, robot: Robot | None = None) -> list:
    """The six joint poses in ``base`` as CasADi 4x4 expressions of q (SX or MX, 6 entries)."""
    import casadi as ca

    robot = robot or load_ur5()
    ch = robot.chain
    T = ca.DM(ch.world_to_base)
    out = []
    for i in range(6):
        a = ch.axes[i]
        K = ca.DM([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        R = ca.DM.eye(3) + ca.sin(q[i]) * K + (1 - ca.cos(q[i])) * (K @ K)
        M = ca.vertcat(ca.horzcat(ca.DM(ch.placements[i, :3, :3]) @ R, ca.DM(ch.placements[i, :3, 3])),
                       ca.DM([[0, 0, 0, 1]]))
        T = T @ M
        out.append(T)
    return out


def fk_casadi(q, tcp=None, robot: Robot | None = None):
    """Pose of tool0 (or ``tcp``) in ``base`` as a CasADi 4x4 expression of q."""
    import casadi as ca

    robot = robot or load_ur5()
    T = joint_poses_casadi(q, robot)[5] @ ca.DM(robot.chain.flange)
    return T if tcp is None else T @ ca.DM(tcp)


# ----------------------------------------------------------------------------- inverse kinematics

def ik(target, seed, tcp=None, robot: Robot | None = None, tol: float = 1e-7, rot_tol: float = 1e-7,
       max_iter: int = 200, damping: float = 1e-6, check_limits: bool = True) -> np.ndarray:
    """Joint configuration whose tool0 (or ``tcp``) reaches the pose ``target`` (4, 4) in ``base``.

    Damped least squares (Levenberg-Marquardt) on the SE(3) log error, from ``seed`` (6,). The
    solution stays on the IK branch of the seed (shoulder, elbow and wrist signs) as long as
    the target is on it; check with :func:`ur5_branch`.

    Args:
        tol: Position tolerance [m]. rot_tol: orientation tolerance [rad].

    Raises:
        UnreachableError: if the error does not fall below the tolerances, or the solution
            leaves the joint limits (with ``check_limits``). The error carries the residual [m].
    """
    import pinocchio as pin

    robot = robot or load_ur5()
    target = np.asarray(target, float)
    if target.shape != (4, 4) or not np.all(np.isfinite(target)):
        raise InvalidInputError("target", "a finite 4x4 pose", f"shape {target.shape}")
    q = _check_q(seed, "seed").copy()
    T_goal_tool0 = target if tcp is None else target @ np.linalg.inv(tcp)
    # goal of tool0 expressed in the pinocchio world
    oMgoal = pin.SE3(np.linalg.inv(robot.chain.world_to_base) @ T_goal_tool0)
    model = robot.model
    data = model.createData()
    fid = robot.tool0_frame_id
    err = np.inf
    for _ in range(max_iter):
        pin.framesForwardKinematics(model, data, q)
        dM = data.oMf[fid].actInv(oMgoal)
        e = pin.log6(dM).vector
        err = np.linalg.norm(dM.translation)
        if err < tol and np.linalg.norm(e[3:]) < rot_tol:
            break
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
        J = pin.Jlog6(dM.inverse()) @ J
        dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), e)
        step = np.linalg.norm(dq)
        if step > 0.5:
            dq *= 0.5 / step
        q = q + dq
    else:
        raise UnreachableError(f"IK did not converge: position error {err * 1e3:.2f} mm", target, float(err))
    if check_limits and not robot.limits.within(q, tol=1e-9):
        # try wrapping revolute joints by 2 pi into the limits
        q = np.where(q > robot.limits.upper, q - 2 * np.pi, q)
        q = np.where(q < robot.limits.lower, q + 2 * np.pi, q)
        if not robot.limits.within(q, tol=1e-9):
            raise UnreachableError("IK solution outside the joint limits", target, float(err))
    return q


def ur5_branch(q, robot: Robot | None = None) -> tuple[int, int, int]:
    """Signs (shoulder, elbow, wrist) that name the UR5's IK branch of configuration q (6,).

    shoulder: on which side of the pan axis the wrist centre lies, along the arm's reach direction
    (perpendicular to the pan and lift axes); elbow: sign of sin(elbow); wrist: sign of sin(wrist_2).
    Two configurations on the same branch can move into each other without a wrist flip.
    """
    robot = robot or load_ur5()
    q = _check_q(q)
    ch = robot.chain
    J = joint_poses(q, robot)
    p_wc = np.linalg.inv(J[0]) @ J[3][:, 3]  # wrist_1 origin in the pan joint's frame
    lift = ch.placements[1, :3, :3] @ ch.axes[1]
    reach = np.cross(lift, ch.axes[0])
    sg = lambda v: 1 if v >= 0 else -1  # noqa: E731
    return sg(p_wc[:3] @ reach), sg(np.sin(q[2])), sg(np.sin(q[4]))
