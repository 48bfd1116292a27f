"""The general task ``reach``: its variables against forward kinematics, its scene checks, its
demonstrator, and reach on demonstrations it did not make (chair's)."""

import json
import math

import numpy as np
import pytest
import torch

import editmp
from editmp.cli import main
from editmp.tasks import get_task
from editmp.tasks.reach import LEVER, ReachLayout, reach_scene
from safety import InvalidInputError, Scene, SceneError, fk, get_tool


@pytest.fixture(scope="module")
def reach_demos():
    demos, stats = editmp.generate_demos("reach", 6, "high", seed=2)
    return demos


def _expected_error(tau, scene, tool):
    """The editing error computed from its definition, with the library's full FK (poses)."""
    lay = ReachLayout.from_scene(scene)
    T = np.array(get_tool(tool).tcp, float)
    T7, T6 = fk(tau[7], T), fk(tau[6], T)
    d = lay.axis
    end = T7[:3, 3] - lay.target
    axis = LEVER * (T7[:3, 2] - d)  # p7 - b7 = LEVER z7
    r6 = T6[:3, 3] - lay.target
    across = r6 - (r6 @ d) * d
    short = max(0.0, lay.approach + r6 @ d)
    return end, axis, float(np.linalg.norm(across)), short


def test_errors_are_what_they_say_on_seeded_movements(reach_demos, rng):
    """On demonstrations and on seeded random movements near them: every entry equals its
    definition from full FK, the torch version equals the numpy one, edit_error = vm - ve for
    end and waypoint 6 where the movement lies on the line."""
    task = get_task("reach")
    for tau, scene in zip(reach_demos.joints, reach_demos.scenes):
        e = task.edit_error(tau, scene)
        assert np.abs(e).max() < 1e-6  # a demonstration is the request, exactly
        np.testing.assert_allclose(task.vm(tau, scene), task.ve(scene), atol=1e-6)
        for _ in range(4):
            t2 = tau + rng.normal(0, 0.05, tau.shape)
            sc = reach_scene(scene, approach=float(rng.uniform(0.02, 0.12)),
                             axis=rng.normal(0, 0.3, 3) + [0, 0, -1])
            e = task.edit_error(t2, sc)
            end, axis, across, short = _expected_error(t2, sc, "gripper_cube")
            np.testing.assert_allclose(e[:3], end, atol=1e-12)
            np.testing.assert_allclose(e[3:6], axis, atol=1e-12)
            assert abs(np.linalg.norm(e[6:8]) - across) < 1e-12 and abs(e[8] - short) < 1e-12
            et = task.edit_error_torch(torch.tensor(t2[None], dtype=torch.float64), sc)[0].numpy()
            np.testing.assert_allclose(et, e, atol=1e-10)


def test_errors_differentiate_like_finite_differences(reach_demos):
    task = get_task("reach")
    tau, scene = reach_demos.joints[0], reach_scene(reach_demos.scenes[0], approach=0.2)  # "short" active
    x = torch.tensor(tau + 0.01, dtype=torch.float64, requires_grad=True)
    w = torch.linspace(-1, 1, 9, dtype=torch.float64)
    (task.edit_error_torch(x[None], scene)[0] @ w).backward()
    g = x.grad.numpy()
    h = 1e-6
    for i, j in ((7, 0), (7, 4), (6, 1), (6, 2)):
        dp, dm = tau + 0.01, tau + 0.01
        dp[i, j] += h
        dm[i, j] -= h
        fd = (task.edit_error(dp, scene) - task.edit_error(dm, scene)) @ w.numpy() / (2 * h)
        assert abs(fd - g[i, j]) < 1e-5 * max(1.0, abs(fd))


def test_scene_params_are_checked_with_the_field_named(reach_demos):
    task = get_task("reach")
    sc = reach_demos.scenes[0]
    d = sc.to_dict()
    for params, field in (({"approach": 0.5}, "params.approach"), ({"approach": 0.0}, "params.approach"),
                          ({"ax": 1.0}, "params.ax/ay/az"), ({"ax": 0.0, "ay": 0.0, "az": 0.0}, "params.ax/ay/az"),
                          ({"margin": 0.2}, "params.margin"), ({"W": 0.05}, "params.W"),
                          ({"planner": 3}, "params.planner")):
        with pytest.raises(SceneError) as e:
            task.ve(Scene.from_dict({**d, "params": params}))
        assert e.value.field == field, (params, e.value.field)
    screw = get_task("reach", "screwdriver")
    with pytest.raises(SceneError, match="tool"):
        screw.ve(sc)  # a gripper scene for the screwdriver's reach
    assert screw.tool == "screwdriver" and get_task("reach").tool == "gripper_cube"
    assert get_task("reach", "screwdriver") is screw
    with pytest.raises(InvalidInputError, match="tool"):
        get_task("reach", "hammer")
    # the axis is normalised; the approach point lies approach back along it
    lay = ReachLayout.from_scene(reach_scene(sc, approach=0.1, axis=(0, 0, -3)))
    np.testing.assert_allclose(lay.approach_point, np.asarray(sc.target) + [0, 0, 0.1], atol=1e-15)


def test_demonstrations_and_plans_with_a_tilted_tool():
    """A tool axis other than down: demonstrations where the planner finds one, each certified by
    postprocess with the end on the target and the tool along the axis."""
    task = get_task("reach")
    axis = np.array([-1.0, 0.0, -1.0]) / math.sqrt(2)
    done = 0
    for seed in range(30, 34):
        sc = reach_scene(task.sample_scene("high", seed), approach=0.05, axis=axis)
        try:
            r = task.demonstrate_info(sc, np.random.default_rng(seed))
        except editmp.tasks.DemoFailed:
            continue
        assert r.report.ok and r.report.figures["tilt"] < 1e-6
        p = editmp.postprocess(sc, r.tau)
        checks = {c["name"]: c for c in p.certificate.task}
        assert p.certificate.ok and checks["end_axis"]["value"] <= 0.5 and checks["end"]["value"] <= 5e-4
        z = fk(p.trajectory.q[-1], get_tool("gripper_cube").tcp)[:3, 2]
        assert math.degrees(math.acos(float(np.clip(z @ axis, -1, 1)))) <= 0.5
        done += 1
    assert done >= 1


@pytest.fixture(scope="module")
def chair_demos():
    demos, _ = editmp.generate_demos("chair", 16, "high", seed=1)
    return demos


def test_reach_judges_and_certifies_chair_demonstrations(chair_demos):
    """chair's demonstrations, their scenes read as reach scenes (start, target, tool, boxes; a
    40 mm approach): reach's raw success holds for most, and every one post-processed is certified
    with the straight descent and the end exact."""
    task = get_task("reach", "screwdriver")
    scenes = [reach_scene(s, approach=0.04) for s in chair_demos.scenes]
    ok = [task.success(t, s).ok for t, s in zip(chair_demos.joints, scenes)]
    assert sum(ok) >= 0.75 * len(ok), ok
    for tau, sc in list(zip(chair_demos.joints, scenes))[:3]:
        p = editmp.postprocess(sc, tau)
        assert p.certificate.ok
        checks = {c["name"]: c["value"] for c in p.certificate.task}
        assert checks["approach_line"] <= 1e-3 and checks["end"] <= 5e-4
        fin = task.final_checks(p.trajectory.q, p.waypoints, sc)
        assert fin.ok, fin.reason


def test_reach_trains_on_chair_demonstrations_then_edits_and_plans(chair_demos, tmp_path, capsys):
    """``editmp train chair.npz --task reach``: the model learns from demonstrations reach did not
    make, takes their tool, and plans unseen scenes (chair's, read as reach scenes)."""
    f = chair_demos.save(tmp_path / "chair.npz")
    model = tmp_path / "reach.pt"
    assert main(["train", str(f), "--task", "reach", "-o", str(model), "--steps", "60", "--batch", "16",
                 "--threads", "1", "-q"]) == 0
    out = capsys.readouterr().out
    assert "on demonstrations whose scenes are of task chair" in out and "affine bound" in out
    m = editmp.load_model(model)
    assert (m.task, m.tool) == ("reach", "screwdriver")
    chair = get_task("chair")
    rcs = []
    for i in range(3):
        sc = reach_scene(chair.sample_scene("high", 700 + i), approach=0.04)
        path = tmp_path / f"s{i}.json"
        sc.to_json(path)
        rcs.append(main(["plan", str(path), "--model", str(model), "-o", str(tmp_path / f"p{i}")]))
    assert rcs.count(0) >= 1 and set(rcs) <= {0, 2}, rcs
    i = rcs.index(0)
    assert main(["edit", str(tmp_path / f"s{i}.json"), "--model", str(model), "-o", str(tmp_path / "e")]) in (0, 1)
    doc = json.loads((tmp_path / "e" / "edit.json").read_text())
    assert len(doc["error"]) == 9 and doc["task"] == "reach"
    # a model of one tool does not plan a scene of another
    other = get_task("reach").sample_scene("high", 3)  # the gripper's
    with pytest.raises(InvalidInputError, match="tool"):
        editmp.plan(other, model=m)
    # and a task without a shipped model says so
    assert main(["plan", str(tmp_path / f"s{i}.json"), "-o", str(tmp_path / "x")]) == 2
    assert "train it with editmp train --task reach" in capsys.readouterr().err


def test_the_documented_reach_scene_is_valid():
    """The scene in docs/own_task.md loads, is admitted, and its demonstration is certified."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "own_task.md").read_text()
    block = text.split("```json\n", 1)[1].split("```", 1)[0]
    sc = Scene.from_json(block)
    task = get_task("reach", sc.tool)
    assert task._admit(sc)
    r = task.demonstrate_info(sc, np.random.default_rng(0))
    assert editmp.postprocess(sc, r.tau).certificate.ok
