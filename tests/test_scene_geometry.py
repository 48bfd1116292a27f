"""Scenes from the user's world: the geometry is the scene, params only say what geometry cannot,
extra boxes are planned around or named, and bad scene files give typed errors only."""

import sys
from pathlib import Path

import numpy as np
import pytest

import editmp
from editmp import Box, Scene
from editmp.plan import PlanningError, postprocess
from editmp.tasks import get_task
from safety import CollisionError, EditMPError, SceneError, fk_batch, get_tool

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.bench_scenes import extra_boxes, mutations  # noqa: E402

DERIVED = {"avoid": (), "chair": ("clearance",), "rectangle": ("w", "h", "x0", "y0")}  # params kept


def _strip(scene):
    d = scene.to_dict()
    d["params"] = {k: v for k, v in d["params"].items() if k in DERIVED[scene.task]}
    return Scene.from_dict(d)


@pytest.mark.parametrize("task", ["avoid", "chair", "rectangle"])
def test_params_free_scenes_give_the_same_task(task):
    t = get_task(task)
    for seed in range(6):
        sc = editmp.sample_scene(task, "high", seed=900 + seed)
        bare = _strip(sc)
        assert np.array_equal(t.ve(bare), t.ve(sc))
        tau = t.demonstrate(sc, np.random.default_rng(seed))
        assert np.array_equal(t.edit_error(tau, bare), t.edit_error(tau, sc))


@pytest.mark.parametrize("task", ["avoid", "chair"])
def test_a_plan_without_params_is_the_plan_with_them(task):
    sc = editmp.sample_scene(task, "high", seed=905)
    a, b = editmp.plan(sc), editmp.plan(_strip(sc))
    assert np.abs(a.waypoints - b.waypoints).max() <= 1e-9
    assert b.certificate.ok


def test_a_contradicting_parameter_names_both_values():
    sc = editmp.sample_scene("avoid", "high", seed=3)
    d = sc.to_dict()
    d["params"]["W"] = -5.0
    with pytest.raises(SceneError, match=r"params\.W.*geometry.*-5") as e:
        editmp.plan(Scene.from_dict(d))
    assert e.value.field == "params.W"
    sc = editmp.sample_scene("chair", "high", seed=3)
    d = sc.to_dict()
    d["params"]["h"] = sc.params["h"] + 0.01
    with pytest.raises(SceneError, match=r"params\.h"):
        editmp.plan(Scene.from_dict(d))


@pytest.mark.parametrize("name", ["w", "h", "x0", "y0"])
def test_a_missing_rectangle_parameter_is_a_scene_error(name):
    d = editmp.sample_scene("rectangle", "high", seed=4).to_dict()
    del d["params"][name]
    with pytest.raises(SceneError, match=f"params.{name}"):
        editmp.plan(Scene.from_dict(d))


def test_bad_rectangle_requests_are_refused():
    sc = editmp.sample_scene("rectangle", "high", seed=4)
    for change, field in (({"w": -0.1}, "params.w"), ({"x0": -0.9}, "params.x0/w"), ({"widht": 0.1}, "params.widht")):
        d = sc.to_dict()
        d["params"].update(change)
        with pytest.raises(SceneError, match=field.replace(".", r"\.")):
            get_task("rectangle").ve(Scene.from_dict(d))


def test_an_extra_box_on_the_target_is_named():
    sc = editmp.sample_scene("avoid", "high", seed=6)
    block = Box("clamp", [sc.target[0], sc.target[1], 0.02], [0.03, 0.03, 0.04])
    with pytest.raises(CollisionError, match="clamp") as e:
        editmp.plan(Scene("avoid", sc.start, sc.target, sc.obstacles + (block,), sc.tool, {}))
    assert "clamp" in e.value.pair


def test_an_extra_box_across_the_path_is_gone_around():
    """A cup on the TCP path of a certified avoid plan, placed at seeded points of its way back to the
    goal: the plans that come back are certified and keep the cube clear of the cup; those that do
    not are typed failures; and the planar nudge goes around it in at least one case."""
    tcp = get_tool("gripper_cube").tcp
    ok = 0
    for seed in (20, 22, 24, 26):
        sc = editmp.sample_scene("avoid", "high", seed=seed)
        p = editmp.plan(sc)
        P = fk_batch(p.trajectory.q, tcp)[:, :3, 3]
        for frac in (0.75, 0.8):
            c = P[int(frac * len(P))]
            cup = Box("cup", [c[0], c[1], 0.03], [0.02, 0.02, 0.06])
            sc2 = Scene("avoid", sc.start, sc.target, sc.obstacles + (cup,), sc.tool, {})
            try:
                p2 = editmp.plan(sc2)
            except EditMPError:
                continue
            ok += 1
            assert p2.certificate.ok
            P2 = fk_batch(p2.trajectory.q, tcp)[:, :3, 3]
            # the footprint (0.06 x 0.04) keeps the margin from the cup (0.02 x 0.02): centres apart
            gap = np.maximum(np.abs(P2[:, :2] - c[:2]) - [0.03 + 0.01, 0.02 + 0.01], 0).max(1)
            assert (gap > 0).all()
    assert ok >= 1


def test_fuzzed_scene_files_give_typed_errors_only(rng):
    """A few hundred mutated scene files: reading and validating them raises only the library's
    typed errors; a sample of the accepted ones is planned: certified, or a typed failure."""
    accepted, n = [], 0
    for task in ("avoid", "chair", "rectangle"):
        for seed in range(3):
            d = editmp.sample_scene(task, "high", seed=seed).to_dict()
            for text in mutations(d, rng, 40):
                n += 1
                try:
                    sc = Scene.from_json(text)
                    get_task(sc.task).ve(sc)
                except EditMPError:
                    continue
                accepted.append(sc)
    assert n == 360 and accepted
    for sc in accepted[:: max(1, len(accepted) // 12)]:
        try:
            p = editmp.plan(sc)
        except EditMPError:
            continue
        assert p.certificate.ok


def test_extra_boxes_that_leave_a_path_are_planned_around():
    """Seeded extra boxes (any pose) that keep a plan's path clear: plan() certifies against all
    of them (or says why, typed); a box is never inside the certified motion."""
    rng = np.random.default_rng(3)
    planned = 0
    for task in ("avoid", "chair"):
        for seed in range(2):
            sc = editmp.sample_scene(task, "high", seed=950 + seed)
            sc2 = extra_boxes(sc, editmp.plan(sc), rng, 3)
            assert len(sc2.obstacles) > len(sc.obstacles)
            try:
                p = editmp.plan(sc2)
            except EditMPError:
                continue
            planned += 1
            assert p.certificate.ok and p.certificate.min_clearance >= p.margin - 1e-9
    assert planned >= 3


def test_postprocess_takes_a_params_free_scene():
    sc = editmp.sample_scene("avoid", "high", seed=8)
    tau = get_task("avoid").demonstrate(sc, np.random.default_rng(0))
    a, b = postprocess(sc, tau), postprocess(_strip(sc), tau)
    assert np.abs(a.trajectory.q - b.trajectory.q).max() <= 1e-9
    with pytest.raises((PlanningError, EditMPError)):
        bad = sc.to_dict()
        bad["obstacles"] = [o for o in bad["obstacles"] if o["name"] != "B"]
        postprocess(Scene.from_dict(bad), tau)
