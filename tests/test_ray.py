"""editmp.parallel on Ray (a local Ray with 2 CPUs, one for the module): the same results as the
local run, in the jobs' order; shared inputs put once; errors, Ctrl-C and workers on other code;
``editmp demos --ray`` equal to ``--workers 2`` and ``--workers 1``; a small ``tables.py`` run the
same with and without ``--ray`` (timing fields aside). Skipped where Ray is not installed."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="Ray is the optional extra 'cluster' (pip install -c constraints.txt "
                                        "-e '.[cluster]'); the test extra installs it")

from test_parallel import _delayed, _fail_on, _interrupt, _jobs, _same_demos

import editmp
from editmp.parallel import ClusterError, Engine

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray with 2 CPUs for the module (its start takes seconds); this folder and the
    repository on its workers' path (the test helpers, ``benchmarks``)."""
    if ray.is_initialized():
        ray.shutdown()
    path = os.pathsep.join([str(ROOT), str(ROOT / "tests")])
    ray.init(num_cpus=2, include_dashboard=False, logging_level="warning",
             runtime_env={"env_vars": {"PYTHONPATH": path, "EDITMP_CACHE_DIR": os.environ["EDITMP_CACHE_DIR"]}})
    yield ray
    ray.shutdown()


def test_results_in_job_order_and_equal_to_the_local_run(local_ray):
    jobs = _jobs()
    here = Engine(workers=1).map(_delayed, jobs, shared=10)
    on_ray = Engine(ray="local").map(_delayed, jobs, shared=10)  # Ray is up: the engine uses that session
    assert [r[0] for r in on_ray] == [r[0] for r in here] == [10 * i for i in range(len(jobs))]
    assert os.getpid() not in {r[1] for r in on_ray}
    assert {r[2:] for r in on_ray} == {(1, 1)}  # one torch thread, one BLAS thread in each task
    assert local_ray.is_initialized()  # a session the engine did not start is left running


def test_shared_input_and_function_are_put_once(local_ray, monkeypatch):
    calls = []
    put = local_ray.put
    monkeypatch.setattr(local_ray, "put", lambda v, *a, **k: calls.append(type(v)) or put(v, *a, **k))
    big = np.arange(200_000, dtype=float)
    out = Engine(ray="local").map(np.dot, [big] * 1 + [np.ones_like(big)] * 5, shared=big)
    assert out[0] == float(big @ big) and out[1:] == [float(big.sum())] * 5
    assert len(calls) == 2  # the function and the shared input, for 6 tasks


def test_a_failing_task_raises_its_error(local_ray):
    with pytest.raises(ValueError, match="job 2 fails"):
        Engine(ray="local").map(_fail_on, [1, 2, 3, 4])


def test_ctrl_c_cancels_the_outstanding_tasks(local_ray, ctrl_c):
    with pytest.raises(KeyboardInterrupt):
        Engine(ray="local").map(_interrupt, [os.getpid(), 0, 0, 0, 0])
    for _ in range(300):  # the cancelled tasks give their CPUs back (not after their 60 s)
        if local_ray.available_resources().get("CPU", 0) == 2:
            break
        time.sleep(0.1)
    assert local_ray.available_resources().get("CPU", 0) == 2


def test_a_worker_on_other_code_is_an_error(local_ray, monkeypatch):
    import editmp.parallel as par

    monkeypatch.setattr(par, "_FINGERPRINT", "0" * 16)  # this process now looks like other code
    with pytest.raises(ClusterError, match="other code") as e:
        Engine(ray="local").map(abs, [1, -2])
    assert e.value.expected == "0" * 16 and e.value.got != e.value.expected


def test_demos_on_ray_equal_two_processes_and_this_one(local_ray, tmp_path):
    from editmp.cli import main

    files = {}
    for name, how in (("ray", ["--ray"]), ("w2", ["--workers", "2"]), ("w1", ["--workers", "1"])):
        files[name] = tmp_path / f"{name}.npz"
        assert main(["demos", "--task", "chair", "-n", "5", "--seed", "2", "--block", "2", "-q", *how,
                     "-o", str(files[name])]) == 0
    d = {k: editmp.load_demos(f) for k, f in files.items()}
    assert len(d["ray"]) == 5
    assert _same_demos(d["ray"], d["w2"]) and _same_demos(d["ray"], d["w1"])


def test_tables_with_and_without_ray_give_the_same_records(local_ray, tmp_path):
    sys.path.insert(0, str(ROOT))
    import json

    from benchmarks.ray_agree import compare_records
    from benchmarks.tables import TIMING_FIELDS, main

    base = ["--quick", "--methods", "ProMP,DMP", "--sets", "avoid/high", "--scenes", "4", "--demos", "16",
            "--skip-coverage", "--skip-boundaries"]
    recs = {}
    for name, how in (("local", ["--workers", "1"]), ("ray", ["--ray"])):
        f = tmp_path / f"{name}.json"
        assert main([*base, *how, "--out", str(tmp_path / name), "--records-json", str(f)]) == 0
        recs[name] = json.loads(f.read_text())
    n, fields, diffs = compare_records(recs["local"], recs["ray"], set(TIMING_FIELDS))
    assert n == 3 * 4 and fields >= 12 * 10 and diffs == []  # ProMP under both protocols, DMP once
    assert {r["method"] for r in recs["ray"]} == {"ProMP", "DMP"}
    # the comparison is not vacuous: one changed figure is found
    i = next(i for i, r in enumerate(recs["ray"]) if np.isfinite(r["nudge_mm"]))  # a certified plan's
    recs["ray"][i]["nudge_mm"] = float(np.nextafter(recs["ray"][i]["nudge_mm"], np.inf))
    assert [d["field"] for d in compare_records(recs["local"], recs["ray"], set(TIMING_FIELDS))[2]] == ["nudge_mm"]
