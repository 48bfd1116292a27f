"""The command line as a user runs it (examples are tests)."""

import subprocess
import sys

import numpy as np

from editmp import load_demos
from editmp.cli import main


def test_demos_and_show(tmp_path, capsys):
    out = tmp_path / "rect.npz"
    assert main(["demos", "--task", "rectangle", "--variance", "low", "-n", "4", "--seed", "3", "-o", str(out), "-q"]) == 0
    assert "wrote 4 rectangle demonstrations" in capsys.readouterr().out
    demos = load_demos(out)
    assert demos.joints.shape == (4, 8, 6) and len(demos.scenes) == 4
    assert demos.scenes[0].task == "rectangle"
    png = tmp_path / "rect.png"
    assert main(["show", str(out), "-o", str(png)]) == 0
    assert png.stat().st_size > 10_000
    page = tmp_path / "rect.html"  # 3D: demonstration 2 in its scene, the others' TCP paths
    assert main(["show", str(out), "-o", str(page), "--index", "2"]) == 0
    assert "demonstration #2 of 4" in page.read_text()
    assert main(["show", str(out), "-o", str(page), "--index", "4"]) == 2
    assert "index in [0, 4)" in capsys.readouterr().err


def test_same_seed_same_file(tmp_path):
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    for p in (a, b):
        main(["demos", "--task", "rectangle", "-n", "3", "--seed", "5", "-o", str(p), "-q"])
    assert np.array_equal(load_demos(a).joints, load_demos(b).joints)


def test_show_published_npy(tmp_path, upstream):
    png = tmp_path / "pub.png"
    assert main(["show", str(upstream / "ractangles_8.npy"), "-o", str(png), "--tool", "pen"]) == 0
    assert png.is_file()


def test_bad_file_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros((3, 7, 6)))
    assert main(["show", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "expected an array of shape (N, 8, 6)" in err


def test_python_dash_m(tmp_path):
    r = subprocess.run([sys.executable, "-m", "editmp", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "demos" in r.stdout and "show" in r.stdout


def test_edit_command_writes_waypoints_and_picture(tmp_path):
    import json

    import editmp
    from editmp.cli import main

    scene = tmp_path / "scene.json"
    editmp.sample_scene("avoid", "low", 1).to_json(scene)
    rc = main(["edit", str(scene), "-o", str(tmp_path / "out")])
    doc = json.loads((tmp_path / "out" / "edit.json").read_text())
    assert rc == (0 if doc["success"] else 1)
    assert np.array(doc["waypoints"]).shape == (8, 6)
    assert (tmp_path / "out" / "edit.png").stat().st_size > 10_000
    assert main(["edit", str(tmp_path / "missing.json")]) == 2


def test_plan_command_on_shipped_example(tmp_path, capsys):
    from editmp.cli import main

    out = tmp_path / "plan"
    assert main(["plan", "chair", "-o", str(out)]) == 0
    for name in ("program.script", "trajectory.csv", "trajectory.json", "plan.html"):
        assert (out / name).stat().st_size > 1000, name
    assert not (out / "limits.png").exists() and not (out / "path.png").exists()  # pictures only when asked
    assert "Certificate: OK" in capsys.readouterr().out
    assert main(["plan", "chair", "-o", str(out), "--plots"]) == 0
    for name in ("limits.png", "path.png"):
        assert (out / name).stat().st_size > 1000, name
    # the exported plan's 3D view, rebuilt from trajectory.json: the same page
    view = tmp_path / "view.html"
    assert main(["show", str(out / "trajectory.json"), "-o", str(view)]) == 0
    assert view.read_bytes() == (out / "plan.html").read_bytes()
    assert main(["show", str(out / "trajectory.json"), "-o", str(tmp_path / "view.png")]) == 2
    assert "an .html file" in capsys.readouterr().err
    assert main(["plan", "chair", "-o", str(out), "--lookahead", "0.5"]) == 2  # servoj lookahead out of range
