"""The on-disk cache (safety.cache) and what uses it: models, latent banks, the arm's collision links.

A cache written by one process is used by the next; a corrupt or stale entry is rebuilt, never
trusted; processes writing at once leave it valid; a process that plans from a filled cache
imports no torch; the numpy generator decodes what the torch one does.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from safety import cache

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def cdir(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("EDITMP_CACHE_DIR", str(d))
    return d


def _run(code: str, cdir: Path, *args) -> dict:
    env = dict(os.environ, EDITMP_CACHE_DIR=str(cdir), PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, cwd=ROOT,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


LOAD = """
import json, sys
import numpy as np
import editmp
from editmp.edit import latent_bank
m = editmp.load_model("avoid")
b = latent_bank(m, 256, 3)
z = np.random.default_rng(0).standard_normal((4, m.latent))
print(json.dumps({"torch": "torch" in sys.modules, "tau": m.decode_np(z).tolist(), "bank": b.tau[:3].tolist()}))
"""


def test_a_cache_written_by_one_process_is_used_by_the_next(cdir):
    first = _run(LOAD, cdir)
    assert first["torch"]  # nothing cached yet: the model file is read with torch
    files = sorted(p.name for p in cdir.iterdir())
    assert any(f.startswith("model-") for f in files) and any(f.startswith("bank-") for f in files)
    stamps = {p.name: p.stat().st_mtime_ns for p in cdir.iterdir()}
    second = _run(LOAD, cdir)
    assert not second["torch"]  # weights and bank from the cache, no torch in the process
    assert second["tau"] == first["tau"] and second["bank"] == first["bank"]
    assert {p.name: p.stat().st_mtime_ns for p in cdir.iterdir()} == stamps  # read, not rewritten


def test_cache_off_writes_nothing(cdir, monkeypatch):
    monkeypatch.setenv("EDITMP_CACHE", "0")
    key = cache.key_of("test", x=1)
    assert cache.store(key, {"a": np.arange(3)}) is None and cache.load(key) is None
    assert not cdir.exists()


@pytest.mark.parametrize("damage", ["truncate", "garbage", "flipped", "stale", "bad_shape"])
def test_a_corrupt_or_stale_entry_is_rebuilt_never_trusted(cdir, damage):
    from editmp.model import load_model

    m0 = load_model("chair")  # reads the file, writes the entry
    (entry,) = [p for p in cdir.iterdir() if p.name.startswith("model-")]
    raw = entry.read_bytes()
    if damage == "truncate":
        entry.write_bytes(raw[: len(raw) // 2])
    elif damage == "garbage":
        entry.write_bytes(b"not an entry" * 100)
    elif damage == "flipped":  # one bit of the data changed: the checksum differs
        b = bytearray(raw)
        b[-100] ^= 0x10
        entry.write_bytes(bytes(b))
    else:  # a complete entry under this name that is not this entry: another key, or weights of another shape
        key, arrays = cache.read_entry(entry)
        if damage == "stale":
            key = key.replace('"editmp"', '"editmp-old"')
        else:
            w = [k for k in arrays if k.startswith("w/") and k.endswith("weight")][0]
            arrays[w] = arrays[w][:, :1]
        with open(entry, "wb") as f:
            cache.write_entry(f, key, arrays)
    with pytest.warns(RuntimeWarning, match="not valid"):
        m1 = load_model("chair")
    z = np.random.default_rng(1).standard_normal((3, m0.latent))
    assert np.array_equal(m1.decode_np(z), m0.decode_np(z))  # rebuilt from the model file
    key, _ = cache.read_entry(entry)  # and the entry written anew, valid
    assert json.loads(key)["kind"] == "model"
    m2 = load_model("chair")
    assert np.array_equal(m2.decode_np(z), m0.decode_np(z))


def test_an_entry_keeps_every_array_dtype_and_shape(cdir):
    rng = np.random.default_rng(5)
    arrays = {"f64": rng.standard_normal((7, 3, 2)), "f32": rng.standard_normal(5).astype(np.float32),
              "i": np.arange(11, dtype=np.int16), "empty": np.zeros((0, 3)), "scalar": np.array(3.5),
              "text": np.array("link_name"), "strided": rng.standard_normal((6, 6))[::2, 1:]}
    key = cache.key_of("test", x=3)
    assert cache.store(key, arrays) is not None
    got = cache.load(key)
    assert set(got) == set(arrays)
    for k, a in arrays.items():
        assert got[k].dtype == a.dtype and got[k].shape == a.shape and np.array_equal(got[k], a), k
    got["f64"][0, 0, 0] = 1.0  # writable, like an array read from an npz


def test_stale_key_under_another_version_is_not_read(cdir, monkeypatch):
    key = cache.key_of("test", x=1)
    cache.store(key, {"a": np.arange(3)})
    monkeypatch.setattr(cache, "_VERSION", "99.0")
    assert cache.load(cache.key_of("test", x=1)) is None  # another version: another entry


WRITE = """
import sys
import numpy as np
from safety import cache
key = cache.key_of("race", x=1)
a = np.random.default_rng(int(sys.argv[1])).standard_normal((300, 300))
for _ in range(20):
    cache.store(key, {"a": a, "seed": np.array(int(sys.argv[1]))})
print('{"ok": true}')
"""


def test_processes_writing_at_once_leave_it_valid(cdir):
    env = dict(os.environ, EDITMP_CACHE_DIR=str(cdir), PYTHONPATH=str(ROOT))
    procs = [subprocess.Popen([sys.executable, "-c", WRITE, str(s)], env=env, cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE) for s in range(4)]
    for p in procs:
        assert p.wait(timeout=300) == 0, p.stderr.read()[-2000:]
    got = cache.load(cache.key_of("race", x=1))
    assert got is not None  # one complete entry, whoever wrote last
    s = int(got["seed"])
    assert np.array_equal(got["a"], np.random.default_rng(s).standard_normal((300, 300)))
    assert [p.name for p in cdir.iterdir() if p.suffix == ".tmp"] == []  # no temporary file left


def test_unwritable_cache_costs_speed_only(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.setenv("EDITMP_CACHE_DIR", str(blocker / "sub"))  # under a file: cannot be made
    with pytest.warns(RuntimeWarning, match="could not write"):
        assert cache.store(cache.key_of("test", x=2), {"a": np.arange(2)}) is None


@pytest.mark.parametrize("task", ["rectangle", "avoid", "chair"])
def test_numpy_generator_decodes_what_torch_does(task):
    import torch

    from editmp.model import load_model

    m = load_model(task)
    z = np.random.default_rng(7).standard_normal((257, m.latent)).astype(np.float32)
    with torch.no_grad():
        ref = m.decode(torch.from_numpy(z)).numpy()
    assert np.abs(m.decode_np(z) - ref).max() < 1e-4


def test_the_bank_s_key_names_the_decode(cdir, monkeypatch):
    """Another source behind the decode or the features, another bank entry: a bank decoded and
    featured by one code is never read by another; the same code reads its own entry again; where
    the source cannot be named (None) nothing is cached. The digest covers the decode
    (editmp.infer), the denormalisation (editmp.model), the task's module, the task base class, the
    kinematics and editmp.edit (the feature slopes), and changes with any of their bytes."""
    import importlib

    from editmp import infer, model as model_module
    from editmp.model import load_model
    from editmp.tasks import base
    from safety import kinematics

    edit = importlib.import_module("editmp.edit")  # the module (editmp.edit is also the function's name)
    m = load_model("rectangle")
    assert m.digest
    cls = type(m.task_object)
    files = edit._bank_sources(cls)
    assert {infer.__file__, model_module.__file__, base.__file__, kinematics.__file__,
            sys.modules[cls.__module__].__file__, edit.__file__} == set(files)
    assert edit._bank_digest(cls) == edit._source_digest(files)
    changed = cdir / "infer_changed.py"
    changed.write_bytes(open(infer.__file__, "rb").read().replace(b"_G_CLIP = 30.0", b"_G_CLIP = 31.0"))
    assert edit._source_digest([changed if f == infer.__file__ else f for f in files]) != edit._bank_digest(cls)
    changed.unlink()

    def bank_files():
        return {p.name: p.stat().st_mtime_ns for p in cdir.iterdir() if p.name.startswith("bank-")}

    def build(code):
        monkeypatch.setattr(edit, "_bank_digest", lambda c: code)
        edit._BANKS.pop(m, None)
        return edit.latent_bank(m, 64, 5)

    a = build("one decode")
    first = bank_files()
    assert len(first) == 1
    b = build("another decode")
    second = bank_files()
    assert len(second) == 2 and set(first) < set(second)
    again = build("one decode")
    assert bank_files() == second  # read, not written
    assert np.array_equal(again.tau, a.tau) and np.array_equal(b.tau, a.tau)  # (the decode itself is the same here)
    build(None)
    assert bank_files() == second  # nothing cached where the source cannot be named


@pytest.mark.parametrize("task", ["rectangle", "chair", "avoid"])
def test_the_bank_s_feature_slopes_are_the_features_derivatives(cdir, task):
    """The bank keeps dF/dz where latent x features is small (rectangle, chair): torch's autograd
    Jacobian of the task's features of the decoded movement, in float64, at every entry of a seeded
    bank; the cached entry gives them back bit for bit, and one written without them (the layout
    before) is rebuilt, not trusted. Avoid's 113 dense points keep none."""
    import importlib

    import torch

    from editmp.model import load_model

    edit = importlib.import_module("editmp.edit")
    m = load_model(task)
    t = m.task_object
    edit._BANKS.pop(m, None)
    b = edit.latent_bank(m, 24, 7)
    if task == "avoid":
        assert b.slopes is None and m.latent * b.features[0].size > edit._SLOPES_MAX
        return
    assert b.slopes.shape == (24, m.latent) + b.features.shape[1:] and b.slopes.dtype == np.float32
    g = m.generator.double()
    try:
        def feats(z):
            return t.features_torch(m.normalizer.decode(g(z)))

        J = torch.autograd.functional.jacobian(feats, torch.from_numpy(b.z).double()).numpy()  # (N, k, 3, N, L)
    finally:
        m.generator.float()
    ref = np.stack([J[i, ..., i, :] for i in range(len(b.z))])  # (N, k, 3, L)
    ref = np.moveaxis(ref, -1, 1)
    assert np.abs(b.slopes - ref).max() <= 1e-4 * np.abs(ref).max()
    edit._BANKS.pop(m, None)
    again = edit.latent_bank(m, 24, 7)  # from the cache
    assert np.array_equal(again.slopes, b.slopes) and np.array_equal(again.tau, b.tau)
    key = [p for p in cdir.iterdir() if p.name.startswith("bank-")]
    assert len(key) == 1
    got, arrays = cache.read_entry(key[0])
    cache.store(got, {k: v for k, v in arrays.items() if k != "slopes"})  # an entry without the slopes
    edit._BANKS.pop(m, None)
    with pytest.warns(RuntimeWarning, match="feature slopes missing"):
        rebuilt = edit.latent_bank(m, 24, 7)
    assert np.array_equal(rebuilt.slopes, b.slopes)
    assert "slopes" in cache.read_entry(key[0])[1]  # written anew


def test_erf32_against_the_reference():
    from scipy.special import erf

    from editmp.infer import erf32

    x = np.linspace(-9, 9, 200001).astype(np.float32)
    assert np.abs(erf32(x) - erf(x.astype(np.float64))).max() < 5e-7
    y = x.copy()
    assert np.array_equal(erf32(y, out=y), erf32(x))  # in place: the same values


def test_link_geometry_from_the_cache_is_the_urdf_s(cdir):
    code = """
import json
import numpy as np
from safety.collision import robot_geometry
g = robot_geometry("pen")
print(json.dumps([[b.name, b.joint, np.asarray(b.points).tolist(), b.spheres.tolist()] for b in g.bodies]))
"""
    env = dict(os.environ, EDITMP_CACHE_DIR=str(cdir), PYTHONPATH=str(ROOT))
    outs = []
    for _ in range(2):  # the first process builds the entry from the meshes, the second reads it
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        outs.append(r.stdout)
    assert any(p.name.startswith("ur5-links-") for p in cdir.iterdir())
    assert outs[0] == outs[1]


def test_import_and_plan_without_torch(cdir):
    """``import editmp`` and a plan from a filled cache never load torch (its import alone is about
    a second of a cold start), scipy.interpolate, scipy.sparse or toppra; the import has every
    built-in tool's collision bodies and min_clearance query in memory, and each shipped model with
    its latent bank that the cache holds (those only: the import reads, never builds)."""
    code = """
import json, sys
import editmp
from safety.collision import _one_config_model, robot_geometry
from safety.tools import TOOLS
before = "torch" in sys.modules
loaded = [robot_geometry.cache_info().currsize, _one_config_model.cache_info().currsize]
models = sorted(sys.modules["editmp.plan"]._MODELS)
p = editmp.plan(editmp.sample_scene("rectangle", "high", 3))
print(json.dumps({"at_import": before, "after_plan": "torch" in sys.modules, "ok": p.certificate.ok,
                  "scipy": sorted(m for m in ("scipy.interpolate", "scipy.sparse") if m in sys.modules),
                  "toppra": "toppra" in sys.modules, "preloaded": loaded == [len(TOOLS)] * 2, "models": models}))
"""
    first = _run(code, cdir)  # fills the cache (the model file is read with torch once)
    assert first["models"] == []
    banks = sorted(p.name for p in cdir.iterdir() if p.name.startswith(("bank-", "model-")))
    assert len(banks) == 2  # the rectangle's model and bank: the import built nothing for the others
    r = _run(code, cdir)
    # nor scipy.interpolate and scipy.sparse (3/4 of a second with what they import): the path's
    # spline is postproc's own, toppra's ECOS wrapper is never used; nor toppra itself: the time
    # law's closed form (postproc.topp) is the default
    assert r == {"at_import": False, "after_plan": False, "ok": True, "scipy": [], "toppra": False, "preloaded": True,
                 "models": ["rectangle"]}
    assert sorted(p.name for p in cdir.iterdir() if p.name.startswith(("bank-", "model-"))) == banks


def test_blas_threads_are_limited_only_while_editing():
    """Fast editing runs numpy's BLAS on one thread (small products); before and after, the process
    keeps its own setting (the certificate's large batched products use every core)."""
    from threadpoolctl import threadpool_info

    import editmp

    def blas():
        return [d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"]

    before = blas()
    editmp.plan(editmp.sample_scene("rectangle", "high", 4))
    assert blas() == before


CLEARANCE = """
import json
import numpy as np
import editmp
from safety import CollisionChecker
scene = editmp.sample_scene("chair", "high", 5)
cc = CollisionChecker(scene)
Q = np.random.default_rng(2).uniform(-2, 2, (40, 6))
print(json.dumps([[c.distance, list(c.pair)] for c in map(cc.min_clearance, Q)]))
"""


def test_min_clearance_query_from_the_cache_gives_the_same_answers(cdir):
    """min_clearance's compiled query (a serialised CasADi Function): built by the first process,
    read by the next, rebuilt where the entry is damaged; the same distances and pairs each time.
    (``EDITMP_PRELOAD=0``: ``import editmp`` would read or build every built-in tool's query.)"""
    env = dict(os.environ, EDITMP_CACHE_DIR=str(cdir), PYTHONPATH=str(ROOT), EDITMP_PRELOAD="0")

    def run():
        r = subprocess.run([sys.executable, "-c", CLEARANCE], capture_output=True, text=True, env=env, cwd=ROOT,
                           timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        return r.stdout.strip().splitlines()[-1], r.stderr

    first, _ = run()
    (entry,) = [p for p in cdir.iterdir() if p.name.startswith("clearance-query-")]
    stamp = entry.stat().st_mtime_ns
    second, _ = run()
    assert second == first and entry.stat().st_mtime_ns == stamp  # read, not rebuilt
    raw = bytearray(entry.read_bytes())
    raw[len(raw) // 2] ^= 0x01
    entry.write_bytes(bytes(raw))
    third, err = run()
    assert third == first and "not valid" in err  # the damaged entry rebuilt, never used
