"""Movement editing: adapt a learned movement to a scene by editing its latent code.

Two modes, both driving every editing error |e_i| (``task.edit_error``: vm - ve, or one-sided
clearances for ``avoid``) below eta = 5 mm with the generator frozen:

``mode="paper"`` (the paper's Sec. III-B, kept as the reference): z is initialised from the latent
directions given ve (each variable moved along its own direction, :meth:`LatentDirections.init_paper`),
an Edit net (three fully connected 8 x 8 layers with leaky ReLU) sits between z and G, and Adam
optimises z and the Edit net on mean |e_i| until every |e_i| <= eta or 1000 epochs. The paper does
not say how the Edit net starts; here it is residual, E(z) = z + MLP(z) with the last layer zero,
so that it starts as the identity and the directions' initialisation is kept.

``mode="fast"`` (the default): the same goal reached with less.

1. A bank of latent samples (4096, seeded, computed once per model) with their movements and TCP
   features; the candidates whose editing error for this ve is smallest start the search (a learned
   nearest-neighbour initialiser vm -> z), from the bank's movements (no decode).
2. Levenberg-Marquardt on all candidates at once: the Jacobian of the errors with respect to z
   by forward differences, in one batched decode of (1 + latent) codes per candidate, computed
   only where another step follows (a step's trial point costs one decode per candidate); a small
   prior term keeps z where the generator was trained.
3. Early stop as soon as a candidate reaches every |e_i| <= eta (checked in float64 on the
   decoded waypoints, the same check as ``success``); among the candidates that reach it, the one
   with the most clearance from the scene's obstacles (sphere-cover lower bound along the joint
   path) is chosen.

Devices: ``device`` ("cpu", "auto", "cuda", "cuda:N") is where paper mode optimises (the generator,
a copy on that device, the code and the Edit net; the Edit net is initialised on the CPU, so it
starts the same everywhere); None runs it where the model is. Fast mode, and so ``plan()``, runs
on the CPU (a CPU copy of a model that is elsewhere): its batches are a few candidates times
(1 + latent) codes, and no measurement says a GPU pays for them.

The result is an :class:`EditResult`; a ve the model cannot reach ends with ``success=False``
and the remaining error, never an exception. Bad input (a ve of the wrong length, NaN) raises
:class:`~safety.InvalidInputError`.
"""

from __future__ import annotations

import functools
import time
import weakref
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from safety import CollisionChecker, InvalidInputError, Scene

from .model import EditMPModel
from .netconfig import LATENT
from .tasks import ETA
from .tasks.base import dense_path

__all__ = ["EditConfig", "EditNet", "EditResult", "edit", "ensure_directions", "latent_bank"]

MODES = ("fast", "paper")


@dataclass(frozen=True)
class EditConfig:
    """Settings of :func:`edit`.

    eta: tolerance on every editing error [m]. Paper mode: epochs, lr (Adam on z and the Edit net).
    Fast mode: bank (latent samples kept per model), candidates (optimised together; None: the
    task's :attr:`~editmp.tasks.Task.edit_candidates`, 8 for rectangle, 4 for avoid and chair),
    iterations (Levenberg-Marquardt steps at most, rejected steps included), lam0 (the
    Levenberg-Marquardt damping every candidate starts with, in units of the residuals' squares per
    unit z squared; None: the task's :attr:`~editmp.tasks.Task.edit_lam0`, 10 for rectangle and
    avoid, where it keeps the first steps from overshooting, 0.1 for chair), fd_step
    (finite-difference step in z), prior (weight of |z|^2 against the errors in units of eta),
    select ("clearance" or "error"), want (stop once this many candidates reach the goal, then
    choose among them), retries (when no candidate reaches eta, search again with 4x the candidates,
    2x the iterations and a fifth of the shape weight, this many times; when the raw check that
    failed is one of the task's :attr:`~editmp.tasks.Task.edit_shape_checks`, with twice the shape
    weight), shape_weight (weight of the task's shape residuals against the editing errors), accept
    ("success": among the candidates that reach eta, the one chosen must also pass the task's raw
    success check in the scene (collision-free joint path, plane, ...), tried in order of clearance;
    if none does, the retry runs when a failed check is one of the task's
    :attr:`~editmp.tasks.Task.edit_retry_checks`; "eta": the editing errors alone), jacobian ("fd":
    forward differences at every Levenberg-Marquardt step, 1 + latent decodes per candidate;
    "broyden": forward differences once, then Broyden's secant update from each step's one decode,
    differences again when the search stalls), shape_patience (None: the search goes on for the
    shape checks until they pass, it stalls or the iterations end; a number k: once a candidate is
    within eta on every editing error, at most k more steps for them, then the candidates are chosen
    as usual, those that pass the shape checks first. ``plan()`` uses 2: its path law puts the
    movement on the task's geometry, the plane, the ideal corners, the goal, whatever the raw shape).
    """

    eta: float = ETA
    epochs: int = 1000
    lr: float = 1e-2
    bank: int = 4096
    candidates: int | None = None
    iterations: int = 12
    fd_step: float = 1e-3
    prior: float = 1e-3
    select: str = "clearance"
    want: int = 1
    retries: int = 2
    shape_weight: float = 1.0
    accept: str = "success"
    seed: int = 0
    jacobian: str = "fd"
    lam0: float | None = None
    shape_patience: int | None = None

    def __post_init__(self):
        for name in ("eta", "lr", "fd_step"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InvalidInputError(f"config.{name}", "a positive number", v)
        if not (isinstance(self.retries, (int, np.integer)) and self.retries >= 0):
            raise InvalidInputError("config.retries", "an integer >= 0", self.retries)
        for name in ("epochs", "bank", "candidates", "iterations", "want"):
            v = getattr(self, name)
            if name == "candidates" and v is None:
                continue
            if not (isinstance(v, (int, np.integer)) and v >= 1):
                raise InvalidInputError(f"config.{name}", "an integer >= 1", v)
        if not (np.isfinite(self.shape_weight) and self.shape_weight >= 0):
            raise InvalidInputError("config.shape_weight", "a number >= 0", self.shape_weight)
        if not (np.isfinite(self.prior) and self.prior >= 0):
            raise InvalidInputError("config.prior", "a number >= 0", self.prior)
        if self.select not in ("clearance", "error"):
            raise InvalidInputError("config.select", "'clearance' or 'error'", self.select)
        if self.jacobian not in ("fd", "broyden"):
            raise InvalidInputError("config.jacobian", "'fd' or 'broyden'", self.jacobian)
        if self.lam0 is not None and not (np.isfinite(self.lam0) and self.lam0 > 0):
            raise InvalidInputError("config.lam0", "a positive number", self.lam0)
        if self.shape_patience is not None and not (isinstance(self.shape_patience, (int, np.integer))
                                                    and not isinstance(self.shape_patience, bool)
                                                    and self.shape_patience >= 0):
            raise InvalidInputError("config.shape_patience", "None or an integer >= 0", self.shape_patience)
        if self.accept not in ("success", "eta"):
            raise InvalidInputError("config.accept", "'success' or 'eta'", self.accept)


@dataclass(frozen=True)
class EditResult:
    """The outcome of one edit.

    waypoints: (8, 6) joint angles [rad]; z: (latent,) latent code (the Edit net's output in paper
    mode); vm: (n_vm,) and ve: (n_ve,) [m]; error: (n_err,) editing error [m] with error_names;
    success: every |error| <= eta; iterations: optimiser steps taken; seconds: wall time;
    clearance: the chosen movement's lower-bound clearance [m] along its joint path (NaN if not
    computed); candidates: how many reached eta; reason: '' or why success is false.
    """

    waypoints: np.ndarray
    z: np.ndarray
    vm: np.ndarray
    ve: np.ndarray
    error: np.ndarray
    error_names: tuple
    success: bool
    iterations: int
    seconds: float
    mode: str
    eta: float
    clearance: float = float("nan")
    candidates: int = 0
    reason: str = ""
    info: dict = field(default_factory=dict)

    def __repr__(self) -> str:
        err = ", ".join(f"{n} {e * 1e3:+.1f}" for n, e in zip(self.error_names, self.error))
        return (f"EditResult(success={self.success}, mode={self.mode!r}, error mm [{err}], "
                f"iterations={self.iterations}, {self.seconds * 1e3:.1f} ms)")


def _editnet_class():
    import torch
    from torch import nn

    class EditNet(nn.Module):
        """The paper's Edit net: three fully connected 8 x 8 layers with leaky ReLU, here residual
        (E(z) = z + MLP(z), last layer zero at the start, so E starts as the identity)."""

        def __init__(self, latent: int = LATENT):
            super().__init__()
            self.mlp = nn.Sequential(nn.Linear(latent, latent), nn.LeakyReLU(0.2), nn.Linear(latent, latent),
                                     nn.LeakyReLU(0.2), nn.Linear(latent, latent))
            nn.init.zeros_(self.mlp[-1].weight)
            nn.init.zeros_(self.mlp[-1].bias)

        def forward(self, z: torch.Tensor) -> torch.Tensor:
            return z + self.mlp(z)

    return EditNet


_LAZY: dict = {}


def __getattr__(name):  # EditNet is a torch module: defined when first asked for (paper mode, tests)
    if name == "EditNet":
        if name not in _LAZY:
            _LAZY[name] = _editnet_class()
        return _LAZY[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# ---------------------------------------------------------------------------------------------- caches
_BANKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


@dataclass(frozen=True)
class _Bank:
    z: np.ndarray  # (N, latent) float32: the generator decodes in float32, so these are its inputs exactly
    features: np.ndarray  # (N, k, 3) float32, the task's features of tau (computed in float64, then rounded)
    tau: np.ndarray  # (N, 8, 6) float32, the generator's output (a search starts from these)
    #: (N, latent, k, 3) float32: the features' derivatives along every latent axis at each entry
    #: (the decode's forward mode, then the features' central differences along it in float64); a
    #: search's first Jacobian comes from them without a decode. None where latent x k x 3 is over
    #: :data:`_SLOPES_MAX` (avoid's 113 dense points: 89 MB a bank).
    slopes: np.ndarray | None = None


#: the most floats per bank entry whose feature slopes are kept (rectangle 8 x 24, chair 32 x 6:
#: 3.1 MB a bank in float32)
_SLOPES_MAX = 256
_SLOPE_EPS = 1e-5  # [rad per unit z] the central differences' step along the decode's derivative


def _feature_slopes(task, tau: np.ndarray, dtau: np.ndarray) -> np.ndarray:
    """dF/dz (B, latent, k, 3) float32 at movements tau (B, 8, 6) with decode derivatives dtau (B,
    latent, 8, 6): central differences of the task's features along each derivative, in float64
    (their error is about eps^2 times the features' third derivative, 1e-10 m, far below float32)."""
    t = tau.astype(np.float64)[:, None]
    d = _SLOPE_EPS * dtau.astype(np.float64)
    hi, lo = task.features(t + d), task.features(t - d)
    return ((hi - lo) / (2 * _SLOPE_EPS)).astype(np.float32)


def _bank_sources(task_class) -> list[str]:
    """The source files behind a bank's movements, features and feature slopes: the decode
    (:mod:`editmp.infer`), the model's denormalisation (:mod:`editmp.model`), the task's module and
    the task base class (its features), the kinematics they use (:mod:`safety.kinematics`) and this
    module (the slopes' differences, the bank's layout)."""
    import sys

    from safety import kinematics

    from . import infer
    from . import model as model_module
    from .tasks import base

    own = sys.modules[task_class.__module__].__file__
    return sorted({own, base.__file__, kinematics.__file__, model_module.__file__, infer.__file__, __file__})


def _source_digest(files) -> str:
    """24 hex digits of the sha256 of the files' bytes, in the order given."""
    import hashlib

    return hashlib.sha256(b"".join(Path(f).read_bytes() for f in files)).hexdigest()[:24]


@functools.lru_cache(maxsize=32)
def _bank_digest(task_class) -> str | None:
    """:func:`_source_digest` of :func:`_bank_sources`, read once per process and task class; None
    where a file cannot be read (a task defined interactively): then the bank is not cached on disk."""
    try:
        return _source_digest(_bank_sources(task_class))
    except (OSError, TypeError, KeyError, AttributeError):
        return None


def latent_bank(model: EditMPModel, n: int = 4096, seed: int = 0, *, build: bool = True) -> _Bank | None:
    """n seeded latent samples of ``model`` with their decoded movements and task features (kept
    per model object, and for a model read from a file in the on-disk cache, :mod:`safety.cache`,
    keyed by the file's hash and the source behind the decode and the features,
    :func:`_bank_sources`); fast editing starts from these without decoding them again.

    Everything is kept in float32: the codes are the generator's float32 inputs, and the features
    (TCP positions, rounded to about 3e-8 m) only choose the candidates and give their first
    residuals, which the search replaces by float64 ones at its first step. Half the bytes of
    float64 is what a process's first edit reads from the cache (avoid's 113 dense TCP points per
    movement made its bank 12 MB). ``build=False``: None where the bank is neither kept nor cached
    (nothing is decoded).
    """
    per = _BANKS.setdefault(model, {})
    key = (n, seed)
    if key not in per:
        from safety import cache

        task = model.task_object
        code = _bank_digest(type(task))  # the decode's and the features' source: other code, another entry
        ckey = cache.key_of("bank", model=model.digest, n=int(n), seed=int(seed), dtype="float32",
                            code=code) if model.digest and code else None

        def check(a):
            if a["z"].shape != (n, model.latent) or a["tau"].shape != (n, 8, 6) or len(a["features"]) != n:
                raise ValueError("arrays of the wrong shape")
            if ("slopes" in a) != slopes or ("slopes" in a and a["slopes"].shape != (
                    n, model.latent) + a["features"].shape[1:]):
                raise ValueError("feature slopes missing, unasked for or of the wrong shape")
            if any(a[k].dtype != np.float32 for k in ("z", "features", "tau", "slopes") if k in a):
                raise ValueError("arrays not in float32")

        slopes = model.latent * task.features(np.zeros((1, 8, 6)))[0].size <= _SLOPES_MAX
        a = cache.load(ckey, check) if ckey else None
        if a is not None:
            per[key] = _Bank(a["z"], a["features"], a["tau"], a.get("slopes"))
        elif not build:
            return None
        else:
            z = np.random.default_rng(seed).standard_normal((n, model.latent)).astype(np.float32)
            feats, taus, sl = [], [], []
            # the forward mode carries latent tangents per code: about 1024 movements a batch either way
            step = max(8, 1024 // model.latent) if slopes else 1024
            with _one_blas_thread():
                for i in range(0, n, step):
                    if slopes:
                        tau, dtau = model.decode_np_jvp(z[i:i + step])
                        sl.append(_feature_slopes(task, tau, dtau))
                    else:
                        tau = model.decode_np(z[i:i + step])
                    taus.append(tau)
                    feats.append(task.features(tau.astype(np.float64)).astype(np.float32))
            per[key] = _Bank(z, np.concatenate(feats), np.concatenate(taus), np.concatenate(sl) if slopes else None)
            if ckey:
                b = per[key]
                arrays = {"z": b.z, "features": b.features, "tau": b.tau}
                if slopes:
                    arrays["slopes"] = b.slopes
                cache.store(ckey, arrays)
    return per[key]


_BLAS = None


def _blas_controller():
    """threadpoolctl's controller of the loaded BLAS libraries (its scan of them, once)."""
    global _BLAS
    from threadpoolctl import ThreadpoolController

    if _BLAS is None:
        _BLAS = ThreadpoolController()
    return _BLAS


def _one_blas_thread():
    """A context (use it in ``with``: the limit holds from the call until the block ends) in which
    numpy's BLAS runs on one thread: the generator's small products gain nothing from more threads
    (132 codes: 4.1 ms on one thread, 4.0 ms on the default two, ``benchmarks/bench_speed.py``'s
    parts, an idle host) and lose when OpenBLAS spreads them over cores that other work holds; the
    certificate's large batched products keep every core, so the limit is the editing's alone."""
    return _blas_controller().limit(limits=1, user_api="blas")


def ensure_directions(model: EditMPModel, n: int = 10000, seed: int = 0):
    """The model's latent directions (:class:`~editmp.directions.LatentDirections`), computed (and
    kept on the model object) if it has none."""
    from .directions import latent_directions

    if getattr(model, "directions", None) is None:
        model.directions = latent_directions(model, n=n, seed=seed)
    return model.directions


# ---------------------------------------------------------------------------------------------- edit
def edit(model: EditMPModel, scene: Scene, mode: str = "fast", config: EditConfig | None = None, *,
         ve=None, checker: CollisionChecker | None = None, device=None) -> EditResult:
    """Edit ``model``'s movement to fit ``scene``.

    Args:
        model: a trained generator (:func:`editmp.load_model`). scene: a scene of the model's task.
        mode: "fast" (default) or "paper". config: :class:`EditConfig`.
        ve: environment variables to reach instead of ``task.ve(scene)`` (n_ve,) [m].
        checker: the scene's CollisionChecker, reused for the clearance choice (fast mode).
        device: where paper mode runs (None: where the model is; see the module docstring). Fast
            mode runs on the CPU: None, "cpu" or "auto" only.

    Returns:
        EditResult; ``success`` says whether every editing error is within eta.

    Raises:
        InvalidInputError: unknown mode, a scene of another task, bad ve (length, NaN), bad config,
            a device that is not there, a device other than the CPU for fast mode.
    """
    if mode not in MODES:
        raise InvalidInputError("mode", f"one of {list(MODES)}", mode)
    if not isinstance(model, EditMPModel):
        raise InvalidInputError("model", "an EditMPModel (editmp.load_model)", type(model).__name__)
    dev = None
    if mode == "paper":
        from .device import resolve_device

        dev = model.device if device is None else resolve_device(device)
    elif device is not None and not (isinstance(device, str) and device.strip().lower() in ("cpu", "auto")):
        from .device import resolve_device

        if resolve_device(device).type != "cpu":
            raise InvalidInputError("device", "'cpu' or 'auto' for mode 'fast' (fast editing runs on the CPU)",
                                    str(device))
    config = config or EditConfig()
    task = model.task_object
    if config.candidates is None or config.lam0 is None:
        config = replace(config, candidates=config.candidates or task.edit_candidates,
                         lam0=config.lam0 or task.edit_lam0)
    if not isinstance(scene, Scene):
        raise InvalidInputError("scene", "a Scene", type(scene).__name__)
    if scene.task != model.task:
        raise InvalidInputError("scene.task", f"{model.task!r} (the model's task)", scene.task)
    ve = task.ve(scene) if ve is None else task.check_ve(ve)
    t0 = time.perf_counter()
    if mode == "paper":
        out = _edit_paper(model, task, ve, config, dev)
    else:
        checker = checker or CollisionChecker(scene)  # one for the choice, the checks and every retry
        out = _edit_fast(model, task, scene, ve, config, checker)  # numpy, on the CPU
    tau, z, iters, info = out
    err = task.error_from_features(task.features(tau), ve)
    ok = bool(np.all(np.abs(err) <= config.eta))
    reason = "" if ok else (f"{task.err_names[int(np.argmax(np.abs(err)))]} error "
                            f"{np.abs(err).max() * 1e3:.1f} mm > eta {config.eta * 1e3:.1f} mm")
    # a retry for raw success only where the task says more candidates help (Task.edit_retry_checks)
    retry_on = task.edit_retry_checks

    def raw_fine(inf):
        failed = inf.get("raw_failed", ())
        return inf.get("raw_ok", True) or (retry_on is not None and not set(failed) & set(retry_on))

    raw_ok = raw_fine(info)
    if mode == "fast" and (not ok or not raw_ok) and config.retries > 0:
        # the shape weighs more where a check of the shape failed (Task.edit_shape_checks: the shape
        # residuals are what it asks); else less, so that the shape does not hold eta or clearance back
        shape_failed = ok and bool(set(info.get("raw_failed", ())) & set(task.edit_shape_checks))
        wider = replace(config, candidates=4 * config.candidates, iterations=2 * config.iterations,
                        retries=config.retries - 1, shape_weight=(2.0 if shape_failed else 0.2) * config.shape_weight)
        r2 = edit(model, scene, "fast", wider, ve=ve, checker=checker)
        r2_raw = raw_fine(r2.info)
        if (r2.success and (r2_raw or not ok)) or (not ok and np.abs(r2.error).max() < np.abs(err).max()):
            return replace(r2, seconds=time.perf_counter() - t0, iterations=iters + r2.iterations)
    vm = task.vm(tau, scene)
    return EditResult(tau, z, vm, ve, err, tuple(task.err_names), ok, iters, time.perf_counter() - t0, mode,
                      config.eta, float(info.pop("clearance", np.nan)), int(info.pop("reached", int(ok))), reason, info)


def _edit_paper(model, task, ve, config, dev):
    import torch

    directions = ensure_directions(model)
    z0 = directions.init_paper(task.vm_target(ve))
    model = model.to(dev)
    torch.manual_seed(config.seed)
    with torch.device("cpu"):  # initialised from the seeded CPU generator, then moved
        enet = __getattr__("EditNet")(model.latent)
    enet = enet.to(dev)
    z = torch.tensor(z0[None], dtype=torch.float32, device=dev, requires_grad=True)
    opt = torch.optim.Adam([z, *enet.parameters()], lr=config.lr)
    eta = config.eta
    it = 0
    for it in range(1, config.epochs + 1):
        e = task.error_from_features(task.features_torch(model.decode(enet(z)).double()), ve)
        if float(e.detach().abs().max()) <= eta * 0.98:
            it -= 1
            break
        loss = e.abs().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    with torch.no_grad():
        zf = enet(z)
        tau = model.decode(zf).double().cpu().numpy()[0]
    return tau, zf.cpu().numpy()[0].astype(float), it, {}


def _residuals(task, F, ve, target: float, w: float = 1.0):
    """Editing errors in units of ``target`` [m], then the task's shape residuals (unitless) times w."""
    e = task.error_from_features(F, ve) / target
    r = task.shape_residual(F, ve)
    if r is None:
        return e
    if isinstance(e, np.ndarray):
        return np.concatenate([e, w * r], -1)
    import torch

    return torch.cat([e, w * r], -1)


def _res_z(model, task, z: np.ndarray, ve, target: float, w: float = 1.0):
    """Residuals (B, n) at codes z (B, latent) and the decoded movements (B, 8, 6), in numpy."""
    tau = model.decode_np(z)
    return _residuals(task, task.features(tau.astype(np.float64)), ve, target, w), tau


def _score(task, F, ve, target, w, n_err):
    R = _residuals(task, F, ve, target, w)  # (N, n)
    return np.abs(R[:, :n_err]).max(1) + 0.25 * np.abs(R[:, n_err:]).max(1, initial=0.0) / max(w, 1e-9)


def _preselect(task, F, ve, target, w, n_err, K, first: int = 128):
    """Indices of the K bank entries with the lowest score, best first.

    The score (:func:`_score`) is bounded below by the task's cheap bound
    (:meth:`Task.score_lower_bound`) or, for a task without one, by its editing-error part (computed
    as the score computes it; the score is that part plus its shape part, added to it here). Only
    the ``first`` entries lowest in the bound are scored, then 4x as many, and so on; a head is kept
    only when no entry left out can beat the K-th score found (its bound is at least that score), so
    the choice is exact: the same entries, in the same order, as scoring the whole bank (which is
    done when no head of fewer than all the entries is enough).
    """
    lb = task.score_lower_bound(F, ve, target)
    own = lb is not None
    if not own:
        lb = np.abs(task.error_from_features(F, ve) / target).max(1)

    def score(idx):  # _score's values of the entries idx (all: None)
        if own:
            return _score(task, F if idx is None else F[idx], ve, target, w, n_err)
        r = task.shape_residual(F if idx is None else F[idx], ve)
        e = lb if idx is None else lb[idx]
        return e if r is None else e + 0.25 * np.abs(w * r).max(1, initial=0.0) / max(w, 1e-9)

    m = first
    while K <= m < len(lb):
        part = np.argpartition(lb, m)
        head, rest_lb = part[:m], lb[part[m]]  # part[m]: the lowest bound left out
        s = score(head)
        order = np.argsort(s)[:K]
        if s[order[-1]] <= rest_lb:
            return head[order]
        m *= 4
    s = score(None)
    idx = np.argpartition(s, K - 1)[:K]
    return idx[np.argsort(s[idx])]


def _edit_fast(model, task, scene, ve, config, checker):
    with _one_blas_thread():
        return _edit_fast_1(model, task, scene, ve, config, checker)


def _edit_fast_1(model, task, scene, ve, config, checker):
    bank = latent_bank(model, config.bank, config.seed)
    eta = config.eta
    target = 0.9 * eta  # aim a little inside the tolerance: the final check runs in float64
    w = config.shape_weight
    n_err = len(task.err_names)
    K = min(config.candidates, len(bank.z))
    idx = _preselect(task, bank.features, ve, target, w, n_err, K)
    z = bank.z[idx].astype(np.float64)
    h = config.fd_step
    nz = model.latent
    eye = np.eye(nz) * h
    eye_z = np.eye(nz)
    lam = np.full((K,), float(config.lam0))
    mu = config.prior

    def evaluate(zc):  # residuals at zc and their forward-difference Jacobian, one batched decode
        zz = np.concatenate([zc[:, None, :], zc[:, None, :] + eye[None]], 1).reshape(-1, nz)
        ee, tt = _res_z(model, task, zz, ve, target, w)
        ee = ee.reshape(K, 1 + nz, -1)
        r = ee[:, 0]
        return (r, (ee[:, 1:] - r[:, None]).transpose(0, 2, 1) / h, (r ** 2).sum(1) + mu * (zc ** 2).sum(1),
                tt.reshape(K, 1 + nz, *tt.shape[1:])[:, 0])

    def evaluate_bank():  # the same at the bank's own entries, from their feature slopes: no decode
        F0 = task.features(tau.astype(np.float64))
        FF = np.concatenate([F0[:, None], F0[:, None] + h * bank.slopes[idx].astype(np.float64)], 1)
        ee = _residuals(task, FF.reshape(-1, *F0.shape[1:]), ve, target, w).reshape(K, 1 + nz, -1)
        r = ee[:, 0]
        return r, (ee[:, 1:] - r[:, None]).transpose(0, 2, 1) / h, (r ** 2).sum(1) + mu * (z ** 2).sum(1), tau

    def n_done(r):
        edit_ok = np.abs(r[:, :n_err]).max(1) <= 1.0
        shape_ok = task.shape_ok(r[:, n_err:] / w) if (w > 0 and r.shape[1] > n_err) else np.ones_like(edit_ok)
        return int((edit_ok & shape_ok).sum()), int(edit_ok.sum())

    broyden = config.jacobian == "broyden"
    want = min(config.want, K) if config.select == "clearance" else 1
    # the bank's own movements and features: no decode before the first step
    tau = bank.tau[idx]
    r = _residuals(task, bank.features[idx].astype(np.float64), ve, target, w)
    J = None
    f = None
    it, best_f, stall = 0, float("inf"), 0
    patience, first_edit = config.shape_patience, None  # the step at which a candidate first reached eta
    for it in range(1, config.iterations + 1):
        done, edit_done = n_done(r)
        if edit_done and first_edit is None:
            first_edit = it
        if done >= want or (edit_done and (stall >= 2 or (patience is not None and it - first_edit >= patience))):
            it -= 1
            break
        secant = J is not None and broyden  # this step's Jacobian is a secant estimate
        if J is None:
            # at the bank's entries (the first step) from their slopes where the bank keeps them
            r, J, f, tau = evaluate_bank() if it == 1 and bank.slopes is not None else evaluate(z)
            best_f = float(f.min())
        Jt = J.transpose(0, 2, 1)
        g = Jt @ r[..., None] + mu * z[..., None]  # (K, latent, 1)
        H = Jt @ J + mu * eye_z
        dz = -np.linalg.solve(H + lam[:, None, None] * eye_z, g)[..., 0]
        z_try = z + dz
        # the residuals at z_try alone (one decode per candidate); the Jacobian at an accepted point
        # is computed at the next step's start, so none is wasted on the step that reaches eta
        r_try, tau_try = _res_z(model, task, z_try, ve, target, w)
        f_try = (r_try ** 2).sum(1) + mu * (z_try ** 2).sum(1)
        better = f_try < f
        if broyden:  # Broyden's secant update, valid whether or not the step is taken; none for steps
            # far below the difference step, where float32 rounding of r would dominate the secant
            dd = (dz ** 2).sum(1)
            upd = (dd > (0.1 * h) ** 2).astype(J.dtype)[:, None, None]
            J = J + upd * ((r_try - r) - (J @ dz[..., None])[..., 0])[..., None] * (
                dz / np.maximum(dd, 1e-12)[:, None])[:, None, :]
        elif bool(better.any()):
            J = None
        z = np.where(better[:, None], z_try, z)
        r = np.where(better[:, None], r_try, r)
        tau = np.where(better[:, None, None], tau_try, tau)
        f = np.where(better, f_try, f)
        lam = np.clip(np.where(better, lam * 0.3, lam * 10), 1e-6, 1e6)
        stall = stall + 1 if float(f.min()) > 0.98 * best_f else 0
        best_f = min(best_f, float(f.min()))
        if secant and stall >= 1:  # the secant Jacobian has stopped helping: differences again
            J = None
    taus = np.asarray(tau, np.float64)  # the movements decoded at the final codes (no decode again)
    F = task.features(taus)
    err = task.error_from_features(F, ve)
    shape = task.shape_residual(F, ve)
    ok = np.all(np.abs(err) <= eta, axis=1)
    good = ok & (task.shape_ok(shape) if shape is not None else True)
    pool = good if good.any() else ok
    info: dict = {"reached": int(ok.sum()), "shape_ok": int(good.sum())}
    if pool.sum() > 1 and config.select == "clearance":
        cand = np.nonzero(pool)[0]
        clear = checker.lower_bounds(dense_path(taus[cand], 4)).min(axis=(1, 2))
        order = cand[np.argsort(-clear)]
        info["clearance"] = float(clear.max())
    elif pool.any():
        cand = np.nonzero(pool)[0]
        order = cand[np.argsort(np.abs(err[cand]).max(1))]
    else:
        order = np.array([int(np.argmin(np.abs(err).max(1)))])
    best = int(order[0])
    if config.accept == "success" and ok.any():
        # the first candidate (by clearance, else by error) that passes the raw success check
        info["raw_ok"] = False
        for k, c in enumerate(order):
            # the first candidate gets the whole check (its failed checks decide a retry); later ones
            # are ruled out by the kinematic checks before the certified path check
            if k > 0 and not task.precheck(taus[c], scene).ok:
                continue
            rep = task.success(taus[c], scene, checker)
            if rep.ok:
                best, info["raw_ok"] = int(c), True
                break
            if k == 0:
                info["raw_failed"] = tuple(n for n, v in rep.checks.items() if not v)
    return taus[best], np.asarray(z[best], float), it, info
