"""editmp.parallel without Ray: results in the jobs' order, equal in this process and in local
processes, one thread per job, errors and Ctrl-C; the block scheme of generate_demos_blocks; no Ray
import without --ray; the typed error where Ray is asked for and missing. (With Ray: test_ray.py.)"""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import editmp
from editmp.parallel import INSTALL_CLUSTER, Engine
from safety import InvalidInputError

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- jobs (module level: picklable)
def _delayed(shared, job):
    """(i * shared, the process, its torch threads, the most threads of any of its BLAS/OpenMP pools):
    the early jobs take longest, so they finish last."""
    import torch
    from threadpoolctl import threadpool_info

    i, delay = job
    time.sleep(delay)
    return i * shared, os.getpid(), torch.get_num_threads(), max(p["num_threads"] for p in threadpool_info())


def _fail_on(job):
    if job == 2:
        raise ValueError("job 2 fails")
    time.sleep(0.05)
    return job


def _interrupt(job):
    """Ctrl-C for the process ``job`` names (the one that waits for the jobs), then wait."""
    if job:
        os.kill(job, signal.SIGINT)
    time.sleep(60)


def _jobs(n=6, step=0.05):
    return [(i, step * (n - i)) for i in range(n)]


# ----------------------------------------------------------------------------- the engine
def test_results_in_job_order_equal_here_and_in_processes_one_thread_each():
    import torch

    torch.set_num_threads(2)
    jobs = _jobs()
    here = Engine(workers=1).map(_delayed, jobs, shared=10)
    procs = Engine(workers=2).map(_delayed, jobs, shared=10)
    assert [r[0] for r in here] == [r[0] for r in procs] == [10 * i for i in range(len(jobs))]
    assert {r[1] for r in here} == {os.getpid()}
    assert os.getpid() not in {r[1] for r in procs}  # ran elsewhere, and still came back in order
    assert {r[2:] for r in here + procs} == {(1, 1)}  # one torch thread, one BLAS thread
    assert torch.get_num_threads() == 2  # this process's own, restored
    assert Engine(workers=2).map(_delayed, []) == []
    assert Engine(workers=1).map(abs, [-3, 1, -2]) == [3, 1, 2]  # without a shared input: fn(job)


def test_a_failing_job_raises_its_error_in_the_caller():
    before = set(multiprocessing.active_children())  # an earlier test's processes are not this one's
    for eng in (Engine(workers=1), Engine(workers=2)):
        with pytest.raises(ValueError, match="job 2 fails"):
            eng.map(_fail_on, [1, 2, 3, 4])
    # every worker of the map was terminated and reaped before map() returned
    assert not set(multiprocessing.active_children()) - before


def test_ctrl_c_stops_the_local_processes(ctrl_c):
    with pytest.raises(KeyboardInterrupt):
        Engine(workers=2).map(_interrupt, [os.getpid(), 0, 0, 0])
    for _ in range(150):  # terminated, not left to finish their 60 s (reaping may take a moment)
        if not multiprocessing.active_children():
            break
        time.sleep(0.1)
    assert not multiprocessing.active_children()


def test_bad_engine_arguments_are_typed_errors():
    for kw in ({"workers": 0}, {"workers": 1.5}, {"workers": True}, {"ray": ""}, {"ray": 3}):
        with pytest.raises(InvalidInputError):
            Engine(**kw)
    with pytest.raises(InvalidInputError, match="sizes"):
        Engine(workers=1).map(abs, [1, 2], sizes=[1])


def test_ray_asked_for_but_not_installed(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now fails, as where it is not installed
    with pytest.raises(InvalidInputError) as e:
        Engine(ray="local").map(abs, [1])
    assert e.value.field == "ray" and INSTALL_CLUSTER in e.value.expected
    from editmp.cli import main

    assert main(["demos", "--task", "rectangle", "-n", "2", "--ray", "-o", str(tmp_path / "d.npz"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "editmp demos: error: ray:" in err and "'.[cluster]'" in err
    assert not (tmp_path / "d.npz").exists()


def test_nothing_imports_ray_without_it(tmp_path):
    code = f"""
import sys
sys.path.insert(0, {str(ROOT)!r})
import operator
from editmp.cli import main
from editmp.parallel import Engine
import benchmarks.tables, benchmarks.ray_agree
assert main(["demos", "--task", "rectangle", "-n", "3", "--workers", "2", "--block", "2", "-q",
             "-o", {str(tmp_path / "d.npz")!r}]) == 0
assert Engine(workers=1).map(operator.mul, [1, 2], shared=3) == [3, 6]
print("ray" in sys.modules)
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.split()[-1:] == ["False"]


def test_ctrl_c_in_the_command_line_exits_130_without_traceback(monkeypatch, tmp_path, capsys):
    import editmp.demos
    from editmp.cli import main

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(editmp.demos, "generate_demos_blocks", interrupted)
    assert main(["demos", "--task", "avoid", "-n", "3", "--workers", "2", "-o", str(tmp_path / "d.npz")]) == 130
    assert "editmp demos: interrupted" in capsys.readouterr().err
    assert not (tmp_path / "d.npz").exists()


# ----------------------------------------------------------------------------- demonstrations in blocks
def _same_demos(a, b) -> bool:
    return (np.array_equal(a.joints, b.joints) and a.joints.tobytes() == b.joints.tobytes()
            and [s.to_json() for s in a.scenes] == [s.to_json() for s in b.scenes])


def test_a_block_is_generate_demos_from_its_own_generator():
    """Block i makes exactly what the serial generator makes from default_rng([seed, i])."""
    one, st = editmp.generate_demos_blocks("chair", 4, "high", seed=7, block=4)
    ref, _ = editmp.generate_demos("chair", 4, "high", seed=[7, 0])
    assert _same_demos(one, ref) and st.kept == 4
    two, _ = editmp.generate_demos_blocks("chair", 6, "high", seed=7, block=4)  # block 0 (4), block 1 (2)
    ref1, _ = editmp.generate_demos("chair", 2, "high", seed=[7, 1])
    assert np.array_equal(two.joints[:4], ref.joints) and np.array_equal(two.joints[4:], ref1.joints)
    assert two.meta["scheme"] == "blocks" and two.meta["block"] == 4


def test_blocks_give_the_same_set_in_this_process_and_in_processes(tmp_path):
    from editmp.cli import main

    files = {}
    for w in ("1", "2"):
        files[w] = tmp_path / f"w{w}.npz"
        assert main(["demos", "--task", "avoid", "-n", "5", "--seed", "3", "--block", "2", "--workers", w, "-q",
                     "-o", str(files[w])]) == 0
    a, b = (editmp.load_demos(f) for f in files.values())
    assert _same_demos(a, b) and len(a) == 5
    assert not _same_demos(a, editmp.generate_demos("avoid", 5, "high", seed=3)[0])  # not the serial set


def test_duplicates_across_blocks_are_dropped_in_block_order(monkeypatch):
    """Blocks whose demonstrations repeat earlier blocks': the later copy goes, more blocks refill, and the
    set follows from the block indices alone."""
    import editmp.demos as dm

    scene = editmp.sample_scene("avoid", "high", seed=0)
    scene = type(scene).from_dict({**scene.to_dict(), "params": {**scene.params, "planner": 0}})
    base = np.tile(scene.start, (8, 1))

    def tau(k):
        t = base.copy()
        t[1:, 0] += 0.01 * k
        return t

    # block i holds demonstrations tau(i), tau(i + 1), ...: each repeats one of the block before
    def fake_block(job):
        task, tool, variance, seed, index, count, max_attempts, modules = job
        return [tau(index + j) for j in range(count)], [scene] * count, count + 1, {"joint limits": 1}

    monkeypatch.setattr(dm, "_demo_block", fake_block)
    demos, st = dm.generate_demos_blocks("avoid", 5, "high", seed=0, block=2)
    # blocks 0, 1, 2 (2, 2, 1 demonstrations) give 0 1 | 1 2 | 2: 3 kept; the refill block 3 gives 3 4
    assert [round(float(d[1, 0] - scene.start[0]) / 0.01) for d in demos.joints] == [0, 1, 2, 3, 4]
    assert st.rejected["duplicate"] == 2 and st.rejected["joint limits"] == 4 and st.attempts == 3 + 3 + 2 + 3


def test_block_arguments_are_checked():
    for kw in ({"block": 0}, {"seed": -1}, {"block": 2.5}):
        with pytest.raises(InvalidInputError):
            editmp.generate_demos_blocks("avoid", 2, **kw)
