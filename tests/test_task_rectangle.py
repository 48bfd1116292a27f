import numpy as np
import pytest
import torch

from editmp.tasks.base import ETA
from editmp.tasks.rectangle import PLANE_Z, WORKSPACE, RectangleTask, rectangle_points
from safety import CollisionChecker, InvalidInputError, Scene

task = RectangleTask()


@pytest.mark.parametrize("variance", ["high", "low"])
def test_scenes_in_range_and_demos_pass(variance, rng):
    taus = []
    for _ in range(6):
        s = task.sample_scene(variance, rng)
        w, h, x0, y0 = task.ve(s)
        assert WORKSPACE["x"][0] <= x0 and x0 + w <= WORKSPACE["x"][1] + 1e-12
        assert WORKSPACE["y"][0] <= y0 and y0 + h <= WORKSPACE["y"][1] + 1e-12
        if variance == "low":
            assert abs(w / 0.15 - 1) <= 0.1 + 1e-9 and abs(h / 0.10 - 1) <= 0.1 + 1e-9
            assert np.hypot(x0 + 0.50, y0 + 0.05) <= 0.010 + 1e-9
        cc = CollisionChecker(s)
        tau = task.demonstrate(s, rng)
        assert np.array_equal(tau[0], s.start)
        rep = task.success(tau, s, cc)
        assert rep.ok, rep.reason
        assert cc.check_path(tau, margin=0.002).ok
        assert np.all(np.abs(task.edit_error(tau, s)) <= ETA)
        taus.append(tau)
    assert len({t.tobytes() for t in taus}) == len(taus)


def test_seeded_sampler_is_deterministic():
    a = task.sample_scene("high", 7)
    b = task.sample_scene("high", 7)
    assert a == b


def test_vm_numpy_torch_agree(rng):
    s = task.sample_scene("high", rng)
    tau = np.stack([task.demonstrate(s, rng) for _ in range(3)])
    tau = tau + rng.normal(0, 0.01, tau.shape)
    t = torch.tensor(tau, requires_grad=True)
    vm_t = task.vm_torch(t, s)
    assert np.abs(vm_t.detach().numpy() - task.vm(tau, s)).max() < 1e-9
    e = task.edit_error_torch(t, s)
    assert np.abs(e.detach().numpy() - task.edit_error(tau, s)).max() < 1e-9
    e.abs().sum().backward()
    assert torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0


def test_ideal_points_are_the_layout():
    p = rectangle_points(0.2, 0.1, -0.5, -0.05)
    assert np.allclose(p[2, :2], [-0.3, -0.05]) and np.allclose(p[4, :2], [-0.3, 0.05])
    assert np.allclose(p[7, :2], [-0.5, 0.0]) and np.allclose(p[:, 2], PLANE_Z)


def test_wrong_rectangle_fails_success(rng):
    s = task.sample_scene("high", rng)
    tau = task.demonstrate(s, rng)
    other = task.make_scene(*(task.ve(s) * [0.5, 0.5, 1, 1]))
    rep = task.success(tau, Scene.from_dict(dict(s.to_dict(), params=other.params, target=other.target.tolist())))
    assert not rep.ok and "mean waypoint error" in rep.reason


def test_tilted_pen_fails_success(rng):
    s = task.sample_scene("low", rng)
    tau = task.demonstrate(s, rng).copy()
    tau[:, 5] += 0.1  # turn the pen 5.7 degrees about its axis
    rep = task.success(tau, s)
    assert not rep.checks["orientation"]


def test_bad_input(rng):
    s = task.sample_scene("high", rng)
    with pytest.raises(InvalidInputError, match="shape"):
        task.vm(np.zeros((7, 6)), s)
    with pytest.raises(InvalidInputError, match="finite"):
        task.edit_error(np.full((8, 6), np.nan), s)
    with pytest.raises(InvalidInputError, match="variance"):
        task.sample_scene("medium", rng)
    with pytest.raises(InvalidInputError, match="workspace|inside"):
        task.make_scene(0.29, 0.1, -0.40, 0.0)
    avoid_like = Scene.from_dict(dict(s.to_dict(), task="avoid"))
    with pytest.raises(InvalidInputError, match="scene.task"):
        task.ve(avoid_like)


def test_invariant_residual_agrees_with_success(rng):
    """|r| <= 1 on every demonstration; a movement whose plane or orientation check fails has |r| > 1
    at that waypoint; the residual has a gradient."""
    for _ in range(4):
        s = task.sample_scene("high", rng)
        tau = task.demonstrate(s, rng)
        r = task.invariant_residual_torch(torch.tensor(tau))
        assert r.shape == (16,) and r.abs().max() <= 1.0
        bad = tau + rng.normal(0, 0.01, tau.shape)
        t = torch.tensor(bad, requires_grad=True)
        r = task.invariant_residual_torch(t)
        rep = task.precheck(bad, s)
        assert bool(r[:8].abs().max() > 1) == (not rep.checks["plane"])
        # the residual's rotation measure is the angle to within 1e-3 relative (small angles)
        assert bool(r[8:].abs().max() > 1) == (rep.figures["orientation_dev_deg"] > 2.0) or \
            abs(rep.figures["orientation_dev_deg"] - 2.0) < 0.01
        r.pow(2).sum().backward()
        assert torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0


def test_scene_of_a_movement(rng):
    """A demonstration's own scene is (to the demonstrator's 1 mm jitter) the scene it was made for
    and it passes there; a movement drawing outside the workspace has none."""
    for _ in range(3):
        s = task.sample_scene("high", rng)
        tau = task.demonstrate(s, rng)
        own = task.scene_of(tau)
        assert own is not None and own.task == "rectangle"
        assert np.abs(task.ve(own) - task.ve(s)).max() < 0.002
        assert task.success(tau, own).ok
    s = task.make_scene(0.1, 0.1, -0.45, -0.05)
    tau = task.demonstrate(s, rng).copy()
    tau[:, 0] += 0.6  # the whole drawing swung 34 degrees about the base: out of the workspace
    assert task.scene_of(tau) is None


@pytest.mark.parametrize("dz, inside", [(0.0019, True), (0.0021, False), (-0.0019, True), (-0.0021, False)])
def test_invariant_residual_at_the_plane_tolerance(rng, dz, inside):
    """One waypoint lifted 1.9 mm (inside the 2 mm tolerance) or 2.1 mm (outside) off the plane:
    the residual crosses 1 exactly where the success check's plane criterion flips."""
    s = task.sample_scene("high", rng)
    tau = task.demonstrate(s, rng).copy()
    p = rectangle_points(*task.ve(s))[3] + np.array([0.0, 0.0, dz])
    tau[3] = task._ik(p, tau[3])
    r = task.invariant_residual_torch(torch.tensor(tau))
    assert (float(r[:8].abs().max()) <= 1.0) == inside
    assert abs(float(r[3]) - dz / 0.002) < 1e-6
    assert task.precheck(tau, s).checks["plane"] == inside


def test_shape_ok_is_the_success_checks_mean_error_and_plane(rng):
    """RectangleTask.shape_ok on shape residuals says what the raw success check's mean waypoint
    error (<= 5 mm) and plane (<= 2 mm) say of the same tip waypoints, at 95 % of each tolerance;
    numpy and torch agree; it passes every deviation that a per-coordinate |s| <= 1 passes, and more."""
    t = RectangleTask()
    ve = np.array([0.12, 0.08, -0.50, -0.04])
    ideal = rectangle_points(*ve)
    n = 400
    scale = rng.uniform(0.0005, 0.006, (n, 1, 1))
    F = ideal + rng.normal(size=(n, 8, 3)) * scale * np.array([1.0, 1.0, 0.3])
    s = t.shape_residual(F, ve)
    got = t.shape_ok(s)
    d = F - ideal
    want = (np.linalg.norm(d, axis=-1).mean(-1) <= 0.95 * ETA) & (np.abs(d[..., 2]).max(-1) <= 0.95 * 0.002)
    assert np.array_equal(got, want)
    assert 0.1 < got.mean() < 0.9  # both outcomes drawn
    assert np.array_equal(t.shape_ok(torch.as_tensor(s)).numpy(), got)
    per_coord = np.all(np.abs(s) <= 1.0, axis=-1)
    assert np.any(got & ~per_coord) and not np.any(per_coord & ~got)  # per coordinate: at most 4.5 mm
