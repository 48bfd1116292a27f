import numpy as np
import pytest
import torch

from editmp.cli import main
from editmp.gan import GANConfig
from editmp.model import ModelFileError, load_model, read_file
from editmp.train import train
from safety import InvalidInputError

SMALL = GANConfig(depth=1, width=32, batch=32)


@pytest.fixture(scope="module")
def toy():
    rng = np.random.default_rng(1)
    return rng.normal(0, 0.3, (48, 8, 6)) + np.array([-0.4, -1.4, 2.3, -0.9, 1.3, 0.0])


def test_resume_equals_unbroken_run(toy, tmp_path):
    full = train(toy, "rectangle", tmp_path / "full.pt", SMALL, steps=40, seed=5, threads=1, checkpoint_every=20)
    train(toy, "rectangle", tmp_path / "half.pt", SMALL, steps=20, seed=5, threads=1, checkpoint_every=20)
    resumed = train(toy, "rectangle", tmp_path / "half.pt", SMALL, steps=40, seed=5, threads=1, checkpoint_every=20,
                    resume=True)
    assert resumed.resumed_from == 20 and resumed.steps == 40
    a, b = full.model.generator.state_dict(), resumed.model.generator.state_dict()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    ck = read_file(tmp_path / "half.pt.ckpt")
    assert ck["step"] == 40


def test_model_file_round_trip(toy, tmp_path):
    r = train(toy, "avoid", tmp_path / "m.pt", SMALL, steps=5, seed=0, threads=1)
    m = load_model(tmp_path / "m.pt")
    z = torch.randn(4, 8)
    assert torch.equal(m.decode(z), r.model.decode(z))
    assert m.task == "avoid" and m.info["steps"] == 5
    assert m.sample(3, seed=1).shape == (3, 8, 6)
    assert np.array_equal(m.sample(3, seed=1), m.sample(3, seed=1))


def test_other_latent_dimension_trains_saves_and_edits(toy, tmp_path):
    from dataclasses import replace

    import editmp
    from editmp.edit import EditConfig, edit

    cfg = replace(SMALL, latent=12)
    r = train(toy, "avoid", tmp_path / "m12.pt", cfg, steps=5, seed=0, threads=1)
    m = load_model(tmp_path / "m12.pt")
    assert m.latent == 12 and m.config.latent == 12
    assert torch.equal(m.decode(torch.ones(2, 12)), r.model.decode(torch.ones(2, 12)))
    with pytest.raises(InvalidInputError, match="12"):
        m.decode(torch.ones(2, 8))
    scene = editmp.sample_scene("avoid", variance="high", seed=3)
    for mode in ("fast", "paper"):
        res = edit(m, scene, mode, EditConfig(epochs=3, bank=256, retries=0))
        assert res.z.shape == (12,) and res.waypoints.shape == (8, 6)
    # a model file from before the field existed loads as the paper's 8
    d = read_file(tmp_path / "m12.pt")
    assert GANConfig.from_dict({k: v for k, v in d["config"].items() if k != "latent"}).latent == 8
    with pytest.raises(InvalidInputError, match="latent"):
        GANConfig(latent=0)


def test_bad_model_files(toy, tmp_path):
    train(toy, "avoid", tmp_path / "m.pt", SMALL, steps=2, seed=0, threads=1)
    raw = (tmp_path / "m.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelFileError, match="readable EditMP model file"):
        load_model(tmp_path / "cut.pt")
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(ModelFileError, match="format"):
        load_model(tmp_path / "other.pt")
    d = torch.load(tmp_path / "m.pt", weights_only=True)
    d["version"] = 99
    torch.save(d, tmp_path / "v99.pt")
    with pytest.raises(ModelFileError, match="version"):
        load_model(tmp_path / "v99.pt")
    with pytest.raises(ModelFileError, match="existing"):
        load_model(tmp_path / "missing.pt")
    with pytest.raises(InvalidInputError, match="task name"):
        load_model("juggle")


def test_failed_write_keeps_the_old_model(toy, tmp_path, monkeypatch):
    train(toy, "avoid", tmp_path / "m.pt", SMALL, steps=2, seed=0, threads=1)
    before = (tmp_path / "m.pt").read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr("torch.save", boom)  # editmp.model imports torch where it writes
    with pytest.raises(OSError):
        train(toy, "avoid", tmp_path / "m.pt", SMALL, steps=3, seed=1, threads=1, checkpoint=tmp_path / "c.pt")
    assert (tmp_path / "m.pt").read_bytes() == before


def test_bad_arguments(toy):
    with pytest.raises(InvalidInputError, match="steps/minutes"):
        train(toy, "avoid")
    with pytest.raises(InvalidInputError, match="joints"):
        train(toy[:, :7], "avoid", steps=1)
    with pytest.raises(InvalidInputError, match="task"):
        train(toy, "juggle", steps=1)
    with pytest.raises(ModelFileError, match="checkpoint"):
        train(toy, "avoid", steps=1, resume=True, checkpoint="/nonexistent/ck.pt")


def test_task_space_losses_train_and_are_logged(tmp_path):
    """w_tcp and w_task enter the generator loss and are logged; the same short run with w_task
    holds the generated rectangles far closer to the plane and the pen's orientation (the logged
    invariants' loss) than with a negligible weight; invalid combinations are refused with the field
    named."""
    import csv

    from editmp.demos import generate_demos

    demos, _ = generate_demos("rectangle", 24, "high", seed=3)
    inv = {}
    for w_task in (1e-9, 1.0):  # 1e-9: the invariants' loss is computed and logged, but has no weight
        cfg = GANConfig(depth=1, width=32, batch=16, w_tcp=1.0, w_task=w_task)
        log = tmp_path / f"log{w_task}.csv"
        train(demos.joints, "rectangle", None, cfg, steps=60, seed=0, threads=1, log=log)
        rows = list(csv.DictReader(open(log)))
        assert {"g_tcp", "g_task"} <= set(rows[0]) and float(rows[-1]["g_tcp"]) > 0
        inv[w_task] = np.mean([float(x["g_task"]) for x in rows[-3:]])
    assert inv[1.0] < 0.5 * inv[1e-9], inv
    with pytest.raises(InvalidInputError, match="config.w_task"):
        train(demos.joints, "chair", None, GANConfig(depth=1, width=32, batch=16, w_task=1.0), steps=1)
    with pytest.raises(InvalidInputError, match="config.w_tcp"):
        train(demos.joints, "rectangle", None, GANConfig(depth=1, width=32, batch=16, w_tcp=1.0, w_rec=0.0), steps=1)


def test_time_budget_stops(toy):
    r = train(toy, "avoid", None, SMALL, minutes=0.02, seed=0, threads=1)
    assert 1 <= r.steps and r.seconds < 30


def test_cli_train_and_coverage(tmp_path, capsys):
    demos = tmp_path / "d.npz"
    assert main(["demos", "--task", "rectangle", "-n", "12", "--seed", "1", "-o", str(demos), "-q"]) == 0
    out = tmp_path / "r.pt"
    assert main(["train", str(demos), "-o", str(out), "--steps", "4", "--batch", "8", "--threads", "1", "-q"]) == 0
    printed = capsys.readouterr().out
    assert "trained rectangle for 4 steps" in printed
    # the defaults fitted to the data: rectangles vary in 4 directions (w, h, x0, y0), so 2 x 4 -> 8, and
    # the rectangle's invariants get the shipped model's task-space losses
    assert "latent dimension 8" in printed and "at k = 4" in printed
    cfg = load_model(out).config
    assert (cfg.latent, cfg.w_tcp, cfg.w_task) == (8, 3.0, 1.0)
    assert (tmp_path / "r.pt.csv").is_file()
    assert main(["coverage", str(out), str(demos), "--restarts", "1", "--steps", "5"]) == 0
    assert "coverage at 10 mm" in capsys.readouterr().out
    out2 = tmp_path / "r2.pt"
    assert main(["train", str(demos), "-o", str(out2), "--steps", "3", "--batch", "8", "--threads", "1", "-q",
                 "--latent", "10", "--w-tcp", "2", "--w-task", "0.5"]) == 0
    cfg = load_model(out2).config
    assert (cfg.latent, cfg.w_tcp, cfg.w_task) == (10, 2.0, 0.5)


def _interrupt_at(monkeypatch, at_step: int):
    """Send this process a SIGINT (Ctrl-C) from inside training step ``at_step``."""
    import os
    import signal

    import editmp.train as tr

    calls = {"n": 0}
    real = tr._ema_update

    def ema_then_ctrl_c(*a, **k):
        real(*a, **k)
        calls["n"] += 1
        if calls["n"] == at_step:
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(tr, "_ema_update", ema_then_ctrl_c)


def test_ctrl_c_finishes_the_step_writes_a_checkpoint_and_resumes_exactly(toy, tmp_path, monkeypatch):
    import signal

    from editmp.train import TrainingInterrupted

    full = train(toy, "rectangle", None, SMALL, steps=12, seed=3, threads=1)
    before = signal.getsignal(signal.SIGINT)
    _interrupt_at(monkeypatch, 7)
    with pytest.raises(TrainingInterrupted) as e:
        train(toy, "rectangle", tmp_path / "m.pt", SMALL, steps=10**6, seed=3, threads=1)
    assert e.value.step == 7 and isinstance(e.value, KeyboardInterrupt)
    assert signal.getsignal(signal.SIGINT) is before  # the handler is put back
    assert not (tmp_path / "m.pt").exists()  # an interrupted run writes no model
    assert read_file(tmp_path / "m.pt.ckpt")["step"] == 7
    monkeypatch.undo()
    resumed = train(toy, "rectangle", tmp_path / "m.pt", SMALL, steps=12, seed=3, threads=1, resume=True)
    assert resumed.resumed_from == 7
    a, b = full.model.generator.state_dict(), resumed.model.generator.state_dict()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_cli_train_ctrl_c_is_one_line_and_exit_130(tmp_path, capsys, monkeypatch):
    demos = tmp_path / "d.npz"
    assert main(["demos", "--task", "rectangle", "-n", "8", "--seed", "2", "-o", str(demos), "-q"]) == 0
    good = tmp_path / "r.pt"
    assert main(["train", str(demos), "-o", str(good), "--steps", "2", "--batch", "8", "--threads", "1", "-q"]) == 0
    digest = good.read_bytes()
    capsys.readouterr()
    _interrupt_at(monkeypatch, 3)
    assert main(["train", str(demos), "-o", str(good), "--steps", "100000", "--batch", "8", "--threads", "1",
                 "-q"]) == 130
    err = capsys.readouterr().err
    assert "interrupted after 3 steps" in err and "--resume" in err and "Traceback" not in err
    assert good.read_bytes() == digest  # the finished model is not replaced


@pytest.mark.parametrize("task", ["rectangle", "avoid", "chair", "reach"])
def test_default_losses_tcp_for_every_task_invariants_where_there_are(task):
    """editmp train's defaults: the TCP reconstruction for every task, the invariants' loss only for
    a task that has them (the rectangle of the paper's tasks), the latent given or chosen."""
    from editmp.tasks import get_task
    from editmp.train import TASK_LOSSES, default_config

    joints = np.random.default_rng(3).uniform(-1, 1, (20, 8, 6))
    cfg, choice = default_config(joints, task, latent=16)
    has_inv = get_task(task).provides("invariant_residual_torch")
    assert choice is None and cfg.latent == 16
    assert cfg.w_tcp == TASK_LOSSES["w_tcp"] > 0
    assert cfg.w_task == (TASK_LOSSES["w_task"] if has_inv else 0.0)
    assert has_inv == (task == "rectangle")
    cfg2, _ = default_config(joints, task, latent=16, w_tcp=0.0)  # a weight given is kept
    assert cfg2.w_tcp == 0.0
