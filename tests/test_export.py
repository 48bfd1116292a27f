"""Exports: a compact URScript program that reproduces every tick, CSV and JSON of the samples."""

import json

import numpy as np
import pytest

from postproc import JointPath, finite_differences, read_urscript, time_law, to_csv, to_json, to_urscript
from safety import InvalidInputError, load_ur5

LIMITS = load_ur5().limits
CASES = [("avoid", 1), ("chair", 2), ("rectangle", 4)]


@pytest.fixture(scope="module")
def paths():
    from editmp.tasks import get_task

    out = []
    for task, seed in CASES:
        t = get_task(task)
        out.append(JointPath(t.demonstrate(t.sample_scene("high", seed), np.random.default_rng(seed))))
    return out


@pytest.mark.parametrize("controller", ["cb3", "e-series"])
def test_program_reproduces_every_tick(paths, controller, tmp_path):
    for i, path in enumerate(paths):
        tr = time_law(path, LIMITS, controller)
        f = to_urscript(tr, tmp_path / f"move{i}.script", lookahead=0.05, gain=500)
        text = f.read_text()
        lines = text.splitlines()
        assert lines[0] == "def editmp_move():" and lines[-1] == "end"
        prog = read_urscript(f)
        played = prog.samples()
        assert played.shape == tr.q.shape
        assert np.abs(played - tr.q).max() <= 1e-6  # every tick
        assert np.abs(prog.start - tr.q[0]).max() <= 1e-9 and np.abs(prog.goal - tr.q[-1]).max() <= 1e-9
        assert (prog.dt, prog.lookahead, prog.gain) == (tr.dt, 0.05, 500.0)
        assert prog.hold >= round(2 * 0.05 / tr.dt)
        # what the controller plays stays within the limits (the segments join with C2 continuity)
        for d, lim in zip(finite_differences(played, tr.dt), (LIMITS.velocity, LIMITS.acceleration, LIMITS.jerk)):
            assert np.all(np.abs(d) <= lim)
        assert text.count("servoj(") == prog.n_segments + 1 and text.count("movej(") == 1
        assert f"servoj([j0, j1, j2, j3, j4, j5], 0, 0, {tr.dt}, 0.05, 500.0)" in text


def test_size_grows_with_segments_not_samples(paths, tmp_path):
    path = paths[1]
    short = time_law(path, LIMITS, "e-series")
    long = time_law(path, LIMITS, "e-series", speed=0.25)
    assert long.n_samples > 3.5 * short.n_samples
    fs = to_urscript(short, tmp_path / "short.script")
    fl = to_urscript(long, tmp_path / "long.script")
    ps, pl = read_urscript(fs), read_urscript(fl)
    assert abs(pl.n_segments - ps.n_segments) <= 0.2 * ps.n_segments
    size_s, size_l = fs.stat().st_size, fl.stat().st_size
    assert size_l < 1.3 * size_s
    assert size_l < 40 * long.n_samples  # far below a line per sample (about 130 bytes each)
    # the size is the segments' (about 1 kB each), whatever the number of ticks in them
    assert abs(size_l / pl.n_segments - size_s / ps.n_segments) < 0.15 * size_s / ps.n_segments


def test_header_records_limits_certificate_and_scene(paths, tmp_path):
    tr = time_law(paths[0], LIMITS, "cb3")
    scene = {"task": "avoid", "start": [0.0] * 6, "obstacles": [{"name": "A\nB"}]}
    f = to_urscript(tr, tmp_path / "h.script", header={"certificate": {"ok": True, "min_clearance_m": 0.0123},
                                                        "scene": scene, "note": "line one\nline two"})
    prog = read_urscript(f)
    head = "\n".join(prog.header)
    assert "velocity [3.141593" in head and "jerk [50.0" in head
    assert 'certificate: {"ok": true, "min_clearance_m": 0.0123}' in head
    assert 'scene: {"task": "avoid"' in head and "note: line one line two" in head
    assert "max error" in head and "@max_error@" not in head
    lines = f.read_text().splitlines()
    first_move = next(i for i, ln in enumerate(lines) if "movej(" in ln)
    assert all(ln.startswith("  # ") for ln in lines[1:first_move])  # the header comes first, comments only


def test_validation(paths, tmp_path):
    tr = time_law(paths[0], LIMITS, "cb3")
    out = tmp_path / "v.script"
    for value in (0.01, 0.3, "0.1", float("nan")):
        with pytest.raises(InvalidInputError, match="lookahead"):
            to_urscript(tr, out, lookahead=value)
    for value in (50, 5000, True):
        with pytest.raises(InvalidInputError, match="gain"):
            to_urscript(tr, out, gain=value)
    with pytest.raises(InvalidInputError, match="controller"):
        to_urscript(tr, out, controller="e-series")
    with pytest.raises(InvalidInputError, match="controller"):
        to_urscript(tr, out, controller="cb2")
    with pytest.raises(InvalidInputError, match="header"):
        to_urscript(tr, out, header=["not", "a", "dict"])
    with pytest.raises(InvalidInputError, match="traj"):
        to_urscript(tr.q, out)
    assert not out.exists()
    # a failed export never replaces a good file, nor leaves a temporary one
    to_urscript(tr, out)
    before = out.read_text()
    with pytest.raises(InvalidInputError):
        to_urscript(tr, out, header={"": 1})
    assert out.read_text() == before and sorted(p.name for p in tmp_path.iterdir()) == ["v.script"]


def test_csv_and_json_round_trip(paths, tmp_path):
    tr = time_law(paths[2], LIMITS, "e-series")
    fc = to_csv(tr, tmp_path / "t.csv")
    header = fc.read_text().splitlines()[0].split(",")
    assert header[:4] == ["t", "s", "q0", "q1"] and len(header) == 26
    data = np.loadtxt(fc, delimiter=",", skiprows=1)
    assert np.array_equal(data[:, 0], tr.t) and np.array_equal(data[:, 2:8], tr.q)
    assert np.array_equal(data[:, 20:26], tr.qddd)
    fj = to_json(tr, tmp_path / "t.json", header={"certificate": {"ok": True}})
    doc = json.loads(fj.read_text())
    assert doc["format"] == "editmp.trajectory/1" and doc["controller"] == "e-series" and doc["dt"] == 0.002
    assert np.array_equal(np.array(doc["q"]), tr.q) and np.array_equal(np.array(doc["s"]), tr.s)
    assert doc["limits"]["jerk"] == tr.limits.jerk.tolist()
    assert np.array_equal(JointPath(doc["path"]["waypoints"], doc["path"]["knots"])(np.array(doc["s"])), tr.q)
    assert doc["header"] == {"certificate": {"ok": True}}
