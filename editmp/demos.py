"""Demonstration sets: generation by the tasks' expert demonstrators, files, and loading.

File format (docs/architecture.md): ``.npz`` with ``joints``, float64 (N, 8, 6) [rad], and ``scenes``, N JSON
strings in the scene format; a bare ``.npy`` of shape (N, 8, 6) is accepted as joints without
scenes (such as the published EditMP sets ``ractangles_8.npy``, ``curves_2d.npy``).

Every generated demonstration is checked before it is kept, independently of the demonstrator:
joint limits, the certified path check with clearance >= ``DEMO_MARGIN``, the task's raw success
check, and that it equals no earlier demonstration.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from safety import CollisionChecker, DemoFileError, InvalidInputError, Scene, load_ur5
from safety.scene import atomic_write

from .tasks import T_WAYPOINTS, get_task
from .tasks.base import DEMO_MARGIN, DemoFailed

__all__ = ["Demos", "load_demos", "save_demos", "generate_demos", "GenerationStats"]


@dataclass(frozen=True)
class Demos:
    """A demonstration set.

    joints: (N, 8, 6) float64 [rad], read-only. scenes: N scenes, or None for joints-only files.
    """

    joints: np.ndarray
    scenes: tuple[Scene, ...] | None = None
    meta: dict = field(default_factory=dict, compare=False)

    def __len__(self) -> int:
        return len(self.joints)

    @property
    def task(self) -> str | None:
        if self.scenes:
            return self.scenes[0].task
        return self.meta.get("task")

    def save(self, path) -> Path:
        return save_demos(self, path)


@dataclass(frozen=True)
class GenerationStats:
    """How a set was made: tries per kept demonstration, rejections by reason, wall time [s]."""

    kept: int
    attempts: int
    rejected: dict
    seconds: float
    planner_made: int = 0

    @property
    def demos_per_second(self) -> float:
        return self.kept / self.seconds if self.seconds > 0 else float("nan")


def validate_joints(joints, source: str = "joints") -> np.ndarray:
    """Check a joint array: shape (N, 8, 6), finite, within the UR5's position limits."""
    arr = np.asarray(joints)
    if arr.dtype == object or not np.issubdtype(arr.dtype, np.number):
        raise DemoFileError(source, "a numeric array of shape (N, 8, 6)", f"dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (T_WAYPOINTS, 6) or arr.shape[0] < 1:
        raise DemoFileError(source, f"an array of shape (N, {T_WAYPOINTS}, 6), N >= 1", f"shape {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        i, t, j = np.argwhere(bad)[0]
        raise DemoFileError(f"{source}[{i}, {t}, {j}]", "finite joint angles", "NaN or inf")
    lim = load_ur5().limits
    out = (arr < lim.lower) | (arr > lim.upper)
    if out.any():
        i, t, j = np.argwhere(out)[0]
        raise DemoFileError(f"{source}[{i}, {t}, {j}]",
                            f"an angle within [{lim.lower[j]:.4f}, {lim.upper[j]:.4f}] rad (joint {j})",
                            float(arr[i, t, j]))
    arr.setflags(write=False)
    return arr


def load_demos(path) -> Demos:
    """Read a demonstration file (``.npz`` with joints and scenes, or a bare ``.npy`` of joints).

    Raises:
        DemoFileError: missing file, unreadable content, wrong shape, NaN, angles out of range,
            or a scene count that does not match the joints.
    """
    path = Path(path)
    if not path.is_file():
        raise DemoFileError("path", "an existing .npz or .npy file", str(path))
    try:
        if path.suffix == ".npy":
            joints = np.load(path, allow_pickle=False)
            return Demos(validate_joints(joints, f"{path.name}"), None, {"source": str(path)})
        with np.load(path, allow_pickle=False) as z:
            if "joints" not in z.files:
                raise DemoFileError(f"{path.name}", "an .npz with an array 'joints'", f"arrays {z.files}")
            joints = z["joints"]
            scenes_raw = z["scenes"] if "scenes" in z.files else None
            meta = json.loads(str(z["meta"])) if "meta" in z.files else {}
    except DemoFileError:
        raise
    except Exception as e:  # numpy raises ValueError / OSError / zipfile errors for corrupt files
        raise DemoFileError(f"{path.name}", "a readable .npz or .npy file", f"{type(e).__name__}: {e}") from None
    joints = validate_joints(joints, f"{path.name}:joints")
    scenes = None
    if scenes_raw is not None:
        if scenes_raw.shape != (len(joints),):
            raise DemoFileError(f"{path.name}:scenes", f"{len(joints)} scene strings", f"shape {scenes_raw.shape}")
        scenes = tuple(Scene.from_json(str(s)) for s in scenes_raw)
    meta["source"] = str(path)
    return Demos(joints, scenes, meta)


def save_demos(demos: Demos, path) -> Path:
    """Write demonstrations to ``path`` (.npz) atomically: a failed write never replaces a good file."""
    path = Path(path)
    if path.suffix != ".npz":
        raise InvalidInputError("path", "a file name ending in .npz", str(path))
    arrays = {"joints": np.asarray(demos.joints, np.float64), "meta": np.array(json.dumps(demos.meta, default=str))}
    if demos.scenes is not None:
        arrays["scenes"] = np.array([s.to_json() for s in demos.scenes])
    atomic_write(path, lambda tmp: np.savez_compressed(tmp, **arrays), suffix=".npz")
    return path


def generate_demos(task: str, n: int, variance: str = "high", seed: int = 0, progress: bool = False,
                   max_attempts_per_demo: int = 20) -> tuple[Demos, GenerationStats]:
    """Make ``n`` checked demonstrations of ``task`` with its expert demonstrator.

    Each scene is drawn from the task's ``variance`` distribution; a scene whose demonstration
    fails (demonstrator gave up, or a check below failed) is re-drawn. Deterministic in ``seed``.

    Returns:
        (demos, stats)

    Raises:
        InvalidInputError: bad arguments. RuntimeError: if more than
            ``max_attempts_per_demo * n`` scenes were needed (the demonstrator is broken).
    """
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise InvalidInputError("n", "a positive integer", n)
    t = get_task(task)
    rng = np.random.default_rng(seed)
    joints, scenes = [], []
    rejected: dict[str, int] = {}
    attempts = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc=f"{task} demos ({variance})", unit="demo")
    t0 = time.perf_counter()
    seen = set()
    planner_made = 0
    while len(joints) < n:
        attempts += 1
        if attempts > max_attempts_per_demo * n:
            raise RuntimeError(f"{task}: only {len(joints)} of {n} demonstrations after {attempts - 1} scenes; "
                               f"rejections: {rejected}")
        scene = t.sample_scene(variance, rng)
        checker = CollisionChecker(scene)
        try:
            found = t.demonstrate_info(scene, rng, checker=checker)
        except DemoFailed as e:
            key = "demonstrator: " + str(e).split(":")[0][:60]
            rejected[key] = rejected.get(key, 0) + 1
            continue
        tau = found.tau
        # the scene kept beside the demonstration records whether the planner made it
        scene = dataclasses.replace(scene, params={**scene.params, "planner": int(found.method == "ompl")})
        reason = _verify(t, tau, scene, checker, seen)
        if reason:
            rejected[reason] = rejected.get(reason, 0) + 1
            continue
        seen.add(tau.round(9).tobytes())
        planner_made += found.method == "ompl"
        joints.append(tau)
        scenes.append(scene)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    seconds = time.perf_counter() - t0
    meta = {"task": task, "variance": variance, "seed": seed, "n": n, "demo_margin": DEMO_MARGIN}
    demos = Demos(validate_joints(np.array(joints)), tuple(scenes), meta)
    return demos, GenerationStats(n, attempts, rejected, seconds, planner_made)


def _verify(task, tau: np.ndarray, scene: Scene, checker: CollisionChecker, seen: set) -> str:
    """'' if the demonstration may be kept, else the reason it is rejected."""
    if tau.shape != (T_WAYPOINTS, 6) or not np.all(np.isfinite(tau)):
        return "bad shape or NaN"
    if not task.limits_ok(tau):
        return "joint limits"
    if not np.allclose(tau[0], scene.start, atol=1e-9):
        return "does not start at the scene's start"
    if not checker.check_path(tau, margin=DEMO_MARGIN).ok:
        return "certified path check"
    if not task.success(tau, scene, checker).ok:
        return "task success check"
    if tau.round(9).tobytes() in seen:
        return "duplicate"
    return ""
