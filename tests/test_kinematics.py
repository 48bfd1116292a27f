import casadi as ca
import numpy as np
import pytest
import torch

from safety import (
    InvalidInputError,
    UnreachableError,
    fk,
    fk_batch,
    fk_casadi,
    fk_torch,
    get_tool,
    ik,
    joint_poses,
    joint_poses_torch,
    load_ur5,
    pose,
    rotvec_to_matrix,
    tcp_positions,
    tcp_positions_torch,
    ur5_branch,
)


def random_q(rng, n):
    lim = load_ur5().limits
    return rng.uniform(lim.lower, lim.upper, (n, 6))


def test_three_fk_views_agree(rng):
    Q = random_q(rng, 1000)
    tcp = get_tool("screwdriver").tcp
    A = np.array([fk(q, tcp) for q in Q])
    B = fk_batch(Q, tcp)
    C = fk_torch(torch.tensor(Q, dtype=torch.float64), tcp).numpy()
    qs = ca.SX.sym("q", 6)
    f = ca.Function("f", [qs], [fk_casadi(qs, tcp)])
    D = np.array(f.map(len(Q))(Q.T)).T.reshape(len(Q), 4, 4).transpose(0, 2, 1)
    for X in (B, C, D):
        assert np.abs(X[:, :3, 3] - A[:, :3, 3]).max() < 1e-9
        assert np.abs(X[:, :3, :3] - A[:, :3, :3]).max() < 1e-9


def test_joint_poses_views_agree(rng):
    Q = random_q(rng, 50)
    A = joint_poses(Q)
    B = joint_poses_torch(torch.tensor(Q)).numpy()
    assert np.abs(A - B).max() < 1e-12


@pytest.mark.parametrize("tool", ["none", "pen", "gripper_cube", "screwdriver"])
def test_position_only_fk_agrees(rng, tool):
    Q = random_q(rng, 500).reshape(50, 10, 6)  # any batch shape
    tcp = None if tool == "none" else get_tool(tool).tcp
    A = fk_batch(Q, tcp)[..., :3, 3]
    assert tcp_positions(Q, tcp).shape == (50, 10, 3)
    assert np.abs(tcp_positions(Q, tcp) - A).max() < 1e-12
    assert np.abs(tcp_positions_torch(torch.tensor(Q), tcp).numpy() - A).max() < 1e-12
    assert np.abs(tcp_positions(Q[0, 0], tcp) - A[0, 0]).max() < 1e-12  # one configuration
    q = torch.tensor(Q[0, :4], requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: tcp_positions_torch(x, tcp), (q,), eps=1e-6, atol=1e-7)


def test_torch_fk_float32(rng):
    Q = random_q(rng, 100)
    A = fk_batch(Q)
    B = fk_torch(torch.tensor(Q, dtype=torch.float32))
    assert B.dtype == torch.float32
    assert np.abs(B.numpy()[:, :3, 3] - A[:, :3, 3]).max() < 1e-5


def test_torch_fk_gradient_matches_finite_differences(rng):
    q = torch.tensor(random_q(rng, 4), dtype=torch.float64, requires_grad=True)
    tcp = get_tool("gripper_cube").tcp
    assert torch.autograd.gradcheck(lambda x: fk_torch(x, tcp)[..., :3, :], (q,), eps=1e-6, atol=1e-7)


def _ur5_dh(q):
    d = [0.089459, 0, 0, 0.10915, 0.09465, 0.0823]
    a = [0, -0.425, -0.39225, 0, 0, 0]
    alpha = [np.pi / 2, 0, 0, np.pi / 2, -np.pi / 2, 0]
    T = np.eye(4)
    for i in range(6):
        ct, st, ca_, sa = np.cos(q[i]), np.sin(q[i]), np.cos(alpha[i]), np.sin(alpha[i])
        T = T @ np.array([[ct, -st * ca_, st * sa, a[i] * ct], [st, ct * ca_, -ct * sa, a[i] * st],
                          [0, sa, ca_, d[i]], [0, 0, 0, 1]])
    return T


def test_pinocchio_matches_ur5_dh_on_published_demos(upstream):
    for name in ("ractangles_8.npy", "curves_2d.npy"):
        Q = np.load(upstream / name)[::16].reshape(-1, 6)
        P = fk_batch(Q)[:, :3, 3]
        D = np.array([_ur5_dh(q)[:3, 3] for q in Q])
        err = np.linalg.norm(P - D, axis=1)
        assert err.max() < 0.5e-3, err.max()


def test_published_orientation_and_plane(upstream):
    Q = np.load(upstream / "ractangles_8.npy")[:64].reshape(-1, 6)
    T = fk_batch(Q)
    R = rotvec_to_matrix((1.132, -1.331, -1.341))
    assert np.abs(T[:, :3, :3] - R).max() < 2e-3
    assert np.abs(T[:, 2, 3] - 0.109).max() < 1e-4


def test_ik_round_trip_keeps_branch(rng):
    seed = np.array([-0.439, -1.455, 2.357, -0.893, 1.303, -0.010])
    tcp = get_tool("gripper_cube").tcp
    for _ in range(20):
        q0 = seed + rng.uniform(-0.3, 0.3, 6)
        target = fk(q0, tcp)
        q = ik(target, seed, tcp=tcp)
        assert np.abs(fk(q, tcp) - target).max() < 1e-6
        assert ur5_branch(q) == ur5_branch(seed)


def test_ik_unreachable_raises():
    with pytest.raises(UnreachableError) as e:
        ik(pose(np.eye(3), [1.5, 0.0, 0.3]), np.zeros(6))
    assert e.value.residual > 0.4
    assert "mm" in str(e.value)


def test_bad_q_shapes():
    with pytest.raises(InvalidInputError, match="shape"):
        fk_batch(np.zeros((3, 5)))
    with pytest.raises(InvalidInputError, match="target"):
        ik(np.zeros((3, 3)), np.zeros(6))


def test_limits_defaults_and_validation():
    lim = load_ur5().limits
    assert lim.upper[2] == pytest.approx(np.pi) and lim.lower[2] == pytest.approx(-np.pi)
    assert lim.upper[0] == pytest.approx(2 * np.pi)
    assert np.allclose(lim.velocity, np.pi) and np.allclose(lim.acceleration, 5.0)
    assert np.all(lim.jerk > 0)
    with pytest.raises(InvalidInputError, match="limits.velocity"):
        lim.with_(velocity=np.zeros(6))
    with pytest.raises(InvalidInputError, match="limits.acceleration"):
        lim.with_(acceleration=-1.0)
    with pytest.raises(InvalidInputError, match="speed"):
        lim.scaled(0.0)
    s = lim.scaled(0.5)
    assert np.allclose(s.velocity, np.pi / 2) and np.allclose(s.jerk, lim.jerk / 8)


def test_joint_poses_match_pinocchio_frames_any_batch_shape(rng):
    """Every joint frame of the batched chain against pinocchio's joint placements (1e-12 m), for a
    single configuration, flat and nested batches and an empty one; fk_batch the same."""
    import pinocchio as pin

    robot = load_ur5()
    data = robot.model.createData()
    W = robot.chain.world_to_base
    tcp = get_tool("gripper_cube").tcp
    Q = random_q(rng, 24)
    for q in (Q[0], Q[:1], Q[:7], Q.reshape(2, 3, 4, 6), Q[:0]):
        A, F = joint_poses(q), fk_batch(q, tcp)
        assert A.shape == q.shape[:-1] + (6, 4, 4) and F.shape == q.shape[:-1] + (4, 4)
        flat, Af, Ff = q.reshape(-1, 6), A.reshape(-1, 6, 4, 4), F.reshape(-1, 4, 4)
        for k, qk in enumerate(flat):
            pin.forwardKinematics(robot.model, data, qk)
            for i in range(6):
                assert np.abs(Af[k, i] - W @ data.oMi[i + 1].homogeneous).max() < 1e-12
            assert np.abs(Ff[k] - fk(qk, tcp)).max() < 1e-12
