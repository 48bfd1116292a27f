"""A task of one's own: the registry, its typed errors, and a task written outside the package
that trains, edits and plans through the command line."""

import json
import textwrap

import numpy as np
import pytest

import editmp
from editmp.cli import build_parser, main
from editmp.tasks import Task, TaskCapabilityError, TaskRegistrationError, get_task, register_task, unregister_task
from safety import Scene, SceneError

#: a task of its own, as a user writes it in a file of their own: bring the gripper's cube to a
#: point, any path (the library's defaults for the nudge and the path law)
POINT_TASK = textwrap.dedent('''
    import numpy as np

    import editmp
    from editmp.tasks import SuccessReport, Task
    from safety import CollisionChecker, get_tool, tcp_positions, tcp_positions_torch


    class PointTask(Task):
        name = "point"
        tool = "gripper_cube"
        ve_names = ("x", "y", "z")
        vm_names = ("x7", "y7", "z7")
        err_names = ("x_end", "y_end", "z_end")

        def _tcp(self):
            return np.array(get_tool(self.tool).tcp, float)

        def ve(self, scene):
            self.check_scene(scene)
            return np.array(scene.target, float)

        def vm(self, tau, scene):
            self.check_scene(scene)
            return tcp_positions(np.asarray(tau, float)[..., 7, :], self._tcp())

        def vm_torch(self, tau, scene):
            self.check_scene(scene)
            return tcp_positions_torch(tau[..., 7, :], self._tcp())

        def features(self, tau):
            return tcp_positions(np.asarray(tau, float)[..., 7:8, :], self._tcp())

        def features_torch(self, tau):
            return tcp_positions_torch(tau[..., 7:8, :], self._tcp())

        def error_from_features(self, F, ve):
            v = self.check_ve(ve)
            if isinstance(F, np.ndarray):
                return F[..., 0, :] - v
            import torch

            return F[..., 0, :] - torch.as_tensor(v, dtype=F.dtype)

        def success(self, tau, scene, checker=None):
            end = float(np.linalg.norm(self.edit_error(tau, scene)))
            path = (checker or CollisionChecker(scene)).check_path(tau, margin=0.0)
            return SuccessReport.from_checks(
                {"end": end <= 0.01, "collision_free": path.ok, "limits": self.limits_ok(tau)},
                {"end_error": end}, {"end": f"end error {end * 1e3:.1f} mm", "collision_free": path.reason,
                                     "limits": "joint limits"})

        def final_checks(self, q, waypoints, scene):
            end = float(np.linalg.norm(tcp_positions(np.asarray(q, float)[-1], self._tcp()) - scene.target))
            return SuccessReport.from_checks({"end": end <= 0.01}, {"end_error": end}, {"end": "end error"})


    editmp.register_task("point", PointTask, replace=True)
''')


@pytest.fixture
def point_file(tmp_path):
    path = tmp_path / "point_task.py"
    path.write_text(POINT_TASK)
    yield path
    unregister_task("point")


def _minimal(**attrs):
    """A complete Task subclass (every abstract method), with class attributes ``attrs``."""
    body = {name: (lambda self, *a, **k: None) for name in sorted(Task.__abstractmethods__)}
    body.update(name="mini", tool="none", ve_names=("a",), vm_names=("a",), err_names=("a",))
    body.update(attrs)
    return type("Mini", (Task,), body)


def test_registration_errors_are_typed_and_name_the_field():
    with pytest.raises(TaskRegistrationError, match="library's tasks"):
        register_task("chair", _minimal(name="chair"))
    with pytest.raises(TaskRegistrationError) as e:
        register_task("9lives", _minimal())
    assert e.value.field == "name"
    with pytest.raises(TaskRegistrationError, match="Task subclass"):
        register_task("mini", object())
    with pytest.raises(TaskRegistrationError, match="Task subclass"):
        register_task("mini", dict)
    with pytest.raises(TaskRegistrationError, match="the factory returned"):
        register_task("mini", lambda: 3)
    incomplete = type("Half", (Task,), {"name": "mini", "tool": "none"})
    with pytest.raises(TaskRegistrationError) as e:
        register_task("mini", incomplete)
    assert "ve" in e.value.got and "success" in e.value.got  # the missing methods, named
    with pytest.raises(TaskRegistrationError) as e:
        register_task("mini", _minimal(name="other"))
    assert e.value.field == "task.name"
    with pytest.raises(TaskRegistrationError) as e:
        register_task("mini", _minimal(tool="hammer"))
    assert e.value.field == "task.tool"
    with pytest.raises(TaskRegistrationError) as e:
        register_task("mini", _minimal(ve_names=()))
    assert e.value.field == "task.ve_names"
    with pytest.raises(TaskRegistrationError) as e:
        register_task("mini", _minimal(path_kind="curvy"))
    assert e.value.field == "task.path_kind"
    with pytest.raises(TaskRegistrationError) as e:  # a shortened transit needs the rest of the path
        register_task("mini", _minimal(transit_length=lambda self: 7))
    assert e.value.field == "task.exact_approach"
    with pytest.raises(TaskRegistrationError) as e:
        register_task("mini", _minimal(path_kind="planar"))
    assert e.value.field == "task.planar_frame"
    assert "mini" not in editmp.task_names()  # nothing half-registered
    try:
        register_task("mini", _minimal())
        with pytest.raises(TaskRegistrationError, match="registered already"):
            register_task("mini", _minimal())
        assert register_task("mini", _minimal(), replace=True).name == "mini"
    finally:
        unregister_task("mini")
    with pytest.raises(TaskRegistrationError):
        unregister_task("avoid")


def test_a_registered_name_is_a_task_everywhere():
    """Scenes of it load, get_task finds it, the command line offers it; unregistered, none of that."""
    d = {"task": "mini", "start": [0.0] * 6, "target": [-0.4, 0.0, 0.2], "tool": "none"}
    with pytest.raises(SceneError, match="register"):
        Scene.from_dict(d)
    t = register_task("mini", _minimal())
    try:
        assert get_task("mini") is t and "mini" in editmp.task_names()
        assert Scene.from_dict(d).task == "mini"
        p = build_parser()
        args = p.parse_args(["train", "x.npy", "-o", "m.pt", "--task", "mini"])
        assert args.task == "mini"
        assert not t.provides("sample_scene") and not t.provides("demonstrate_info")
        with pytest.raises(TaskCapabilityError, match="sampler"):
            editmp.sample_scene("mini")
        with pytest.raises(TaskCapabilityError, match="sampler"):
            editmp.generate_demos("mini", 2)
    finally:
        unregister_task("mini")
    with pytest.raises(SceneError):
        Scene.from_dict(d)
    with pytest.raises(editmp.InvalidInputError, match="register_task"):
        get_task("mini")


def test_entry_points_register_tasks(monkeypatch):
    import editmp.tasks as tasks

    class EP:
        name, value = "mini", "somewhere:Mini"

        def load(self):
            return _minimal()

    monkeypatch.setattr(tasks, "_entry_points", lambda: [EP()])
    monkeypatch.setattr(tasks, "_ENTRY_POINTS_SEEN", False)
    try:
        # a scene file names the installed task before anything imported it
        sc = Scene.from_dict({"task": "mini", "start": [0.0] * 6, "target": [-0.4, 0.0, 0.2], "tool": "none"})
        assert sc.task == "mini" and get_task("mini").name == "mini"
    finally:
        unregister_task("mini")

    class Broken(EP):
        def load(self):
            raise ImportError("no module named somewhere")

    monkeypatch.setattr(tasks, "_entry_points", lambda: [Broken()])
    monkeypatch.setattr(tasks, "_ENTRY_POINTS_SEEN", False)
    monkeypatch.setattr(tasks, "_BROKEN", {})
    with pytest.raises(TaskRegistrationError, match="entry point"):  # asked for by name: why it is absent
        get_task("mini")
    monkeypatch.setattr(tasks, "_ENTRY_POINTS_SEEN", False)
    with pytest.warns(RuntimeWarning, match="not loaded"):  # listed: left out, every other task still there
        names = editmp.task_names()
    assert "mini" not in names and "reach" in names
    with pytest.raises(TaskRegistrationError, match="entry point"):
        get_task("mini")


@pytest.fixture(scope="module")
def point_demos():
    """Demonstrations of reach (its OMPL demonstrator), kept as a user's files: joints and scenes of
    the task ``point``."""
    demos, _ = editmp.generate_demos("reach", 20, "high", seed=4)
    scenes = [{**s.to_dict(), "task": "point", "params": {"planner": s.params["planner"]}} for s in demos.scenes]
    return demos.joints, scenes


def test_a_task_from_a_file_of_its_own_trains_edits_and_plans(point_file, point_demos, tmp_path, capsys):
    """``editmp --task-module point_task.py``: train on joints (.npy) and scenes (JSON lines), edit and
    plan unseen scenes of the task, with the library's defaults for its nudge and path law."""
    joints, scenes = point_demos
    np.save(tmp_path / "joints.npy", joints)
    (tmp_path / "scenes.jsonl").write_text("".join(json.dumps(s) + "\n" for s in scenes))
    model = tmp_path / "point.pt"
    pre = ["--task-module", str(point_file)]
    assert main(pre + ["train", str(tmp_path / "joints.npy"), "--scenes", str(tmp_path / "scenes.jsonl"), "-o",
                       str(model), "--steps", "60", "--threads", "1", "--batch", "16", "-q"]) == 0
    out = capsys.readouterr().out
    assert "affine bound" in out and "trained point for 60 steps" in out
    m = editmp.load_model(model)
    assert m.task == "point" and m.tool == "gripper_cube"
    # the task has no sampler: the directions were measured in a demonstration's scene
    assert m.directions is not None and m.directions.names == ("x7", "y7", "z7")
    reach = get_task("reach")
    results = []
    for i in range(3):
        sc = reach.sample_scene("high", 500 + i)  # scenes no demonstration used
        d = {**sc.to_dict(), "task": "point", "params": {}}
        path = tmp_path / f"scene{i}.json"
        path.write_text(json.dumps(d))
        rc = main(pre + ["plan", str(path), "--model", str(model), "-o", str(tmp_path / f"plan{i}")])
        results.append(rc)
        if rc == 0:
            assert (tmp_path / f"plan{i}" / "program.script").stat().st_size > 1000
    assert results.count(0) >= 1, results  # certified plans on unseen scenes; any other is a typed error (2)
    assert set(results) <= {0, 2}
    # edit in Python: every editing error within eta on a planned scene
    sc = Scene.from_json(tmp_path / f"scene{results.index(0)}.json")
    r = editmp.edit(m, sc)
    assert r.waypoints.shape == (8, 6) and r.error.shape == (3,)
    p = editmp.plan(sc, model=m)
    from safety import fk, get_tool

    end = fk(p.trajectory.q[-1], get_tool("gripper_cube").tcp)[:3, 3]
    assert p.certificate.ok and np.linalg.norm(end - sc.target) <= 0.005 + 1e-6  # the default spec's goal
