"""Editing: latent directions, paper and fast editing, reachability and bad input."""

import numpy as np
import pytest
import torch

import editmp
from editmp.directions import LatentDirections, latent_directions
from editmp.edit import EditConfig, edit, latent_bank
from editmp.model import ModelFileError, load_model, model_payload, save_file
from editmp.tasks import ETA, get_task
from safety import InvalidInputError


@pytest.fixture(scope="module")
def models():
    return {t: editmp.load_model(t) for t in ("rectangle", "avoid", "chair")}


def test_shipped_models_carry_directions(models):
    for name, m in models.items():
        d = m.directions
        assert isinstance(d, LatentDirections)
        assert d.names == get_task(name).vm_names
        assert d.paper.shape == (len(d.names), m.latent)
        assert np.allclose(np.linalg.norm(d.paper, axis=1), 1.0)


def test_directions_roundtrip_and_corrupt(tmp_path, models):
    m = models["rectangle"]
    p = m.save(tmp_path / "r.pt")
    d2 = load_model(p).directions
    assert np.array_equal(d2.paper, m.directions.paper) and d2.names == m.directions.names
    payload = model_payload(m)
    payload["directions"]["paper"] = torch.zeros(3, 8)
    save_file(payload, tmp_path / "bad.pt")
    with pytest.raises(ModelFileError, match="directions.paper"):
        load_model(tmp_path / "bad.pt")


def test_direction_moves_its_variable_monotonically(models):
    """Along the rectangle's w and h directions the variable grows monotonically over z in [-1, 1]."""
    m = models["rectangle"]
    t = get_task("rectangle")
    d = latent_directions(m, n=2000, seed=1)  # recomputed: the method, not only the stored result
    sc = t.sample_scene("low", 0)
    ts = np.linspace(-1, 1, 21)
    for name in ("w", "h"):
        i = d.names.index(name)
        z = torch.tensor(ts[:, None] * d.paper[i], dtype=torch.float32)
        with torch.no_grad():
            v = t.vm(m.decode(z).double().numpy(), sc)[:, i]
        assert np.all(np.diff(v) > 0), (name, v)
        assert d.slope[i] > 0.01 and d.r2[i] > 0.5


@pytest.mark.parametrize("task", ["rectangle", "avoid", "chair"])
def test_paper_and_fast_reach_eta_on_easy_scene(models, task):
    t = get_task(task)
    sc = t.sample_scene("low", 1)
    for mode in ("paper", "fast"):
        r = edit(models[task], sc, mode=mode)
        assert r.success, (mode, r)
        err = t.edit_error(r.waypoints, sc)
        assert np.allclose(err, r.error) and np.all(np.abs(err) <= ETA)
        assert r.waypoints.shape == (8, 6) and r.z.shape == (models[task].latent,) and r.mode == mode


@pytest.mark.parametrize("task", ["rectangle", "avoid", "chair"])
def test_fast_edit_seeded_scenes_consistent(models, task):
    """On seeded high-variance scenes, the reported error is the task's, success iff all <= eta, and
    the waypoints are the generator's at the reported code (the search keeps the movements it decoded
    instead of decoding the final codes again: equal to float32 rounding)."""
    t = get_task(task)
    for seed in range(4):
        sc = t.sample_scene("high", 500 + seed)
        r = edit(models[task], sc)
        err = t.edit_error(r.waypoints, sc)
        assert np.allclose(err, r.error, atol=1e-9)
        assert r.success == bool(np.all(np.abs(err) <= ETA))
        assert np.allclose(r.ve, t.ve(sc)) and r.seconds > 0
        with torch.no_grad():
            again = models[task].decode(torch.tensor(r.z[None], dtype=torch.float32)).double().numpy()[0]
        assert np.abs(again - r.waypoints).max() < 1e-5


@pytest.mark.parametrize("task", ["rectangle", "avoid", "chair"])
def test_broyden_jacobian_reaches_eta_with_fewer_decodes(models, task):
    """EditConfig(jacobian="broyden") reaches eta on seeded high-variance scenes where the forward
    differences do (all but one of 12: a secant estimate may run out of steps where the differences
    do not; on avoid's scene 701 it ends at 5.6 mm), and decodes fewer latent codes over scenes that
    need more than one step."""
    t = get_task(task)
    m = models[task]
    decoded = {"n": 0}
    plain = type(m).decode_np  # what fast editing decodes with

    def counting(self, z):
        decoded["n"] += len(z)
        return plain(self, z)

    latent_bank(m)  # built before counting (its 4096 decodes are not the search's)
    counts = {"fd": 0, "broyden": 0}
    missed = []
    for seed in range(12):
        sc = t.sample_scene("high", 700 + seed)
        res = {}
        for jac in ("fd", "broyden"):
            decoded["n"] = 0
            m.decode_np = counting.__get__(m)
            try:
                res[jac] = edit(m, sc, config=EditConfig(jacobian=jac, retries=0, accept="eta"))
            finally:
                del m.decode_np
            if res["fd"].iterations > 1:
                counts[jac] += decoded["n"]
        if res["fd"].success and not res["broyden"].success:
            missed.append((seed, res["broyden"]))
    assert len(missed) <= 1, missed
    assert counts["fd"] > 0, "no scene needed more than one step"
    assert counts["broyden"] < counts["fd"], counts
    with pytest.raises(InvalidInputError, match="config.jacobian"):
        EditConfig(jacobian="exact")


def test_shape_patience_truncates_the_same_search(models):
    """shape_patience cuts the search short once a candidate is within eta on its editing errors: the
    same iterates as without it (the search is deterministic), so never more steps, and a result
    that succeeds keeps every editing error within eta; seeded scenes of the task whose shape checks
    hold its searches longest (avoid's plane)."""
    t, m = get_task("avoid"), models["avoid"]
    fewer = 0
    for seed in range(10):
        sc = t.sample_scene("high", 300000 + seed)
        full = edit(m, sc, config=EditConfig(accept="eta", retries=0))
        for k in (0, 2):
            cut = edit(m, sc, config=EditConfig(accept="eta", retries=0, shape_patience=k))
            assert cut.iterations <= full.iterations
            fewer += cut.iterations < full.iterations
            if cut.success:
                assert np.all(np.abs(cut.error) <= EditConfig().eta)
        same = edit(m, sc, config=EditConfig(accept="eta", retries=0, shape_patience=100))
        assert same.iterations == full.iterations and np.array_equal(same.waypoints, full.waypoints)
    assert fewer > 0, "no scene's search was cut short: the test proves nothing"
    for bad in (-1, 1.5, True):
        with pytest.raises(InvalidInputError, match="config.shape_patience"):
            EditConfig(shape_patience=bad)


def test_unreachable_ve_is_a_result_not_an_exception(models):
    t = get_task("rectangle")
    sc = t.sample_scene("low", 0)
    ve = t.ve(sc).copy()
    ve[0] = 1.5  # a 1.5 m wide rectangle: far outside what the model (and the arm) can draw
    for mode in ("fast", "paper"):
        r = edit(models["rectangle"], sc, mode=mode, ve=ve,
                 config=EditConfig(epochs=50, iterations=4))
        assert not r.success
        assert abs(r.error[0]) > ETA
        worst = r.error_names[int(np.argmax(np.abs(r.error)))]
        assert f"{worst} error {np.abs(r.error).max() * 1e3:.1f} mm" in r.reason


def test_bad_input(models):
    m = models["avoid"]
    t = get_task("avoid")
    sc = t.sample_scene("low", 0)
    with pytest.raises(InvalidInputError, match="ve"):
        edit(m, sc, ve=[0.1, 0.2])
    with pytest.raises(InvalidInputError, match="finite"):
        edit(m, sc, ve=[0.1, np.nan, 0.1, -0.4, 0.1])
    with pytest.raises(InvalidInputError, match="mode"):
        edit(m, sc, mode="slow")
    with pytest.raises(InvalidInputError, match="scene.task"):
        edit(m, get_task("chair").sample_scene("low", 0))
    with pytest.raises(InvalidInputError, match="config.candidates"):
        EditConfig(candidates=0)
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(InvalidInputError, match="config.lam0"):
            EditConfig(lam0=bad)


@pytest.mark.parametrize("task", ["rectangle", "avoid", "chair"])
def test_default_candidates_are_the_tasks(models, task):
    """EditConfig(candidates=None, lam0=None), the default, edits exactly as the task's
    edit_candidates and edit_lam0 do."""
    t = get_task(task)
    assert EditConfig().candidates is None
    sc = t.sample_scene("high", 900)
    a = edit(models[task], sc, config=EditConfig(retries=0))
    b = edit(models[task], sc, config=EditConfig(retries=0, candidates=t.edit_candidates))
    assert np.array_equal(a.z, b.z) and a.iterations == b.iterations
    c = edit(models[task], sc, config=EditConfig(retries=0, candidates=t.edit_candidates, lam0=t.edit_lam0))
    assert np.array_equal(a.z, c.z) and a.iterations == c.iterations
    assert {"rectangle": 8, "avoid": 4, "chair": 4}[task] == t.edit_candidates
    assert {"rectangle": 10.0, "avoid": 10.0, "chair": 0.1}[task] == t.edit_lam0


def test_initial_damping_saves_steps(models):
    """The default initial damping (lam0 10) takes fewer Levenberg-Marquardt steps over seeded
    rectangle scenes than a nearly undamped first step (lam0 0.01), which overshoots where G is far
    from linear, and reaches eta as often."""
    m, t = models["rectangle"], get_task("rectangle")
    steps = {10.0: 0, 0.01: 0}
    reached = {10.0: 0, 0.01: 0}
    for seed in range(12):
        sc = t.sample_scene("high", 1000 + seed)
        for lam0 in steps:
            r = edit(m, sc, config=EditConfig(lam0=lam0, retries=0, accept="eta"))
            steps[lam0] += r.iterations
            reached[lam0] += r.success
    assert steps[10.0] < steps[0.01], steps
    assert reached[10.0] >= reached[0.01], reached


def test_mean_error_retry_mends_a_thin_rectangle(models, monkeypatch):
    """Thin rectangles (h 2-3 cm, w 23-27 cm) at the workspace's far edge are where a first search
    (no retries) reaches eta but misses the 5 mm mean waypoint error: there it stays failed, and the
    retry with more candidates at twice the shape weight mends most of them.

    Which scenes land on which side of 5 mm depends on the processor's rounding, so no one scene is
    asserted: a bounded grid is searched for such first searches (until ``need`` are found) and the
    retry must mend at least half of those found."""
    import importlib

    from editmp.tasks.rectangle import WORKSPACE

    m, t = models["rectangle"], get_task("rectangle")
    E = importlib.import_module("editmp.edit")  # the module (editmp.edit is also the function)
    retries = []  # the configs of the retries edit() starts (it calls itself through the module)

    def spy(model, scene, mode="fast", config=None, **kw):
        retries.append(config)
        return edit(model, scene, mode, config, **kw)

    monkeypatch.setattr(E, "edit", spy)
    x0, need = WORKSPACE["x"][0], 3
    found, mended = [], []
    for y0 in (-0.1, 0.0):
        for w in (0.27, 0.25, 0.23):
            for h in (0.02, 0.025, 0.03):
                if len(found) >= need:
                    break
                sc = t.make_scene(w, h, x0, y0)
                first = edit(m, sc, config=EditConfig(retries=0))
                if not (first.success and first.info.get("raw_ok") is False
                        and first.info.get("raw_failed") == ("mean_error",)):
                    continue
                # reached eta, failed the mean error, and no retry: the result stays failed
                rep = t.success(first.waypoints, sc)
                assert not rep.ok and not rep.checks["mean_error"], (w, h, y0, first.info)
                found.append((w, h, y0))
                retries.clear()
                r = edit(m, sc)
                # the retry for the mean error: 4x the candidates at twice the shape weight
                assert retries and retries[0].shape_weight == 2.0, retries
                assert retries[0].candidates == 4 * t.edit_candidates, retries
                if r.success and t.success(r.waypoints, sc).ok:
                    mended.append((w, h, y0))
    if not found:
        pytest.skip("no thin rectangle in the grid whose first search reaches eta but misses the mean error")
    assert 2 * len(mended) >= len(found), (found, mended)


def test_preselection_by_lower_bound_is_exact(models):
    """The bank preselection that scores only the entries lowest in the task's bound picks the same
    candidates (by score) as scoring the whole bank, on seeded scenes."""
    from editmp.edit import _preselect, _score, latent_bank

    task = get_task("avoid")
    bank = latent_bank(models["avoid"])
    for i in range(12):
        ve = task.ve(editmp.sample_scene("avoid", variance="high", seed=700 + i))
        lb = task.score_lower_bound(bank.features, ve, 0.0045)
        full = _score(task, bank.features, ve, 0.0045, 1.0, 4)
        assert np.all(lb <= full + 1e-12)
        for K, first in ((8, 512), (32, 64), (4, 4)):
            idx = _preselect(task, bank.features, ve, 0.0045, 1.0, 4, K, first)
            assert np.allclose(full[idx], np.sort(full)[:K])


@pytest.mark.parametrize("name", ["rectangle", "chair"])
def test_preselection_by_the_error_part_is_exact(models, name):
    """A task without its own bound: the score's editing-error part bounds it; the heads of 4, 16,
    ... entries lowest in it give exactly the entries (and order) that scoring the whole bank gives."""
    from editmp.edit import _preselect, _score, latent_bank

    task = get_task(name)
    bank = latent_bank(models[name])
    n_err = len(task.err_names)
    for i in range(6):
        ve = task.ve(editmp.sample_scene(name, variance="high", seed=700 + i))
        for w in (1.0, 0.2):
            full = _score(task, bank.features, ve, 0.0045, w, n_err)
            for K, first in ((8, 128), (4, 4), (32, 32)):
                idx = _preselect(task, bank.features, ve, 0.0045, w, n_err, K, first)
                assert np.array_equal(idx, np.argsort(full)[:K])
