import json

import pytest

from safety import Box, Scene, SceneError

GOOD = {
    "task": "avoid",
    "start": [0.1, -1.3, 1.3, 1.5, 1.57, -1.4],
    "target": [-0.3, 0.08, 0.025],
    "obstacles": [{"name": "A", "center": [-0.35, -0.01, 0.04], "size": [0.18, 0.05, 0.08], "rpy": [0, 0, 0]}],
    "tool": "gripper_cube",
    "params": {"W": 0.05, "L": 0.08, "gap": 0.09},
}


def test_round_trip(tmp_path):
    s = Scene.from_dict(GOOD)
    p = tmp_path / "scene.json"
    s.to_json(p)
    s2 = Scene.from_json(p)
    assert s2 == s
    assert json.loads(s2.to_json()) == json.loads(s.to_json())
    assert Scene.from_json(json.dumps(GOOD)) == s
    assert not s.start.flags.writeable


def test_unknown_fields_survive():
    d = dict(GOOD, note="kept")
    assert Scene.from_dict(d).to_dict()["note"] == "kept"


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d.pop("start"), "start"),
    (lambda d: d.update(start=[0.0] * 5), "start"),
    (lambda d: d.update(start=[0.0] * 5 + [float("nan")]), "start"),
    (lambda d: d.update(start="zero"), "start"),
    (lambda d: d.update(target=[0, 0]), "target"),
    (lambda d: d.update(task="juggle"), "task"),
    (lambda d: d.update(tool="hammer"), "tool"),
    (lambda d: d["obstacles"][0].update(size=[0.1, -0.05, 0.08]), "obstacles[0].size"),
    (lambda d: d["obstacles"][0].pop("center"), "obstacles[0].center"),
    (lambda d: d.update(obstacles={"A": 1}), "obstacles"),
    (lambda d: d.update(params={"W": "wide"}), "params.W"),
    (lambda d: d.update(params={"W": float("inf")}), "params.W"),
])
def test_bad_scenes_name_the_field(mutate, field):
    d = json.loads(json.dumps(GOOD))
    mutate(d)
    with pytest.raises(SceneError) as e:
        Scene.from_dict(d)
    assert e.value.field == field
    assert field in str(e.value) and "expected" in str(e.value)


def test_malformed_json(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text('{"task": "avoid", "start": [0, 0,')
    with pytest.raises(SceneError, match="valid JSON"):
        Scene.from_json(p)
    with pytest.raises(SceneError, match="existing scene JSON file"):
        Scene.from_json(tmp_path / "missing.json")
    with pytest.raises(SceneError, match="JSON object"):
        Scene.from_dict([1, 2])


def test_box_negative_size():
    with pytest.raises(SceneError, match="size"):
        Box("X", [0, 0, 0], [0.1, 0.0, 0.1])


def test_atomic_write_keeps_old_file(tmp_path, monkeypatch):
    s = Scene.from_dict(GOOD)
    p = tmp_path / "scene.json"
    s.to_json(p)
    before = p.read_text()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr("safety.scene.os.replace", boom)  # the rename fails
    with pytest.raises(OSError):
        s.to_json(p)
    assert p.read_text() == before
    assert [f.name for f in tmp_path.iterdir()] == ["scene.json"]
