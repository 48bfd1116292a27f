"""Demonstration sets: generation by the tasks' expert demonstrators, files, and loading.

File formats (``docs/own_task.md``, "Demonstrations from your files"):

- ``.npz`` with ``joints``, float64 (N, 8, 6) [rad], and ``scenes``, N JSON strings in the scene
  format (what :func:`save_demos` writes);
- joints (N, 8, 6) in a ``.npy`` (or an ``.npz`` without ``scenes``) plus their scenes as JSON lines
  (``load_demos("joints.npy", scenes="scenes.jsonl")``: line i is the scene of demonstration i;
  blank lines are skipped);
- joints alone (``.npy`` or ``.npz``), such as the published EditMP sets ``ractangles_8.npy``,
  ``curves_2d.npy``: enough to train, sample and measure coverage; editing needs a scene of the task.

Every set with scenes is checked: as many scenes as demonstrations, one task and one tool in all,
each demonstration's first waypoint at its scene's start (within :data:`START_TOL`).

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

from safety import CollisionChecker, DemoFileError, InvalidInputError, Scene, SceneError, load_ur5
from safety.scene import atomic_write

from .tasks import T_WAYPOINTS, get_task
from .tasks.base import DEMO_MARGIN, DemoFailed

__all__ = ["Demos", "load_demos", "save_demos", "generate_demos", "generate_demos_blocks", "GenerationStats",
           "read_scenes_jsonl", "START_TOL", "DEMO_BLOCK"]

START_TOL = 1e-3  #: [rad] a demonstration's first waypoint may differ this much from its scene's start
DEMO_BLOCK = 64  #: demonstrations per block of :func:`generate_demos_blocks` (by default)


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
        """The scenes' task (joints-only files: the ``task`` their metadata names, else None)."""
        if self.scenes:
            return self.scenes[0].task
        return self.meta.get("task")

    @property
    def tool(self) -> str | None:
        """The scenes' tool (joints-only files: the metadata's, else None)."""
        if self.scenes:
            return self.scenes[0].tool
        return self.meta.get("tool")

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


def read_scenes_jsonl(path) -> tuple[Scene, ...]:
    """Scenes from a JSON-lines file: one scene object per line, blank lines skipped.

    Raises:
        DemoFileError: a missing or unreadable file, a line that is no JSON object or no valid scene
            (named by its line number: ``scenes.jsonl:line 3: obstacles[0].size``), no scene at all.
    """
    path = Path(path)
    if not path.is_file():
        raise DemoFileError("scenes", "an existing JSON-lines file of scenes", str(path))
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise DemoFileError(path.name, "a readable text file of JSON lines", f"{type(e).__name__}: {e}") from None
    scenes = []
    for i, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        where = f"{path.name}:line {i}"
        try:
            d = json.loads(line)
        except json.JSONDecodeError as e:
            raise DemoFileError(where, "one scene as a JSON object on one line", f"{e.msg} at column {e.colno}") from None
        try:
            scenes.append(Scene.from_dict(d))
        except SceneError as e:
            raise DemoFileError(f"{where}: {e.field}", e.expected, e.got) from None
    if not scenes:
        raise DemoFileError(path.name, "one scene per line", "no scene")
    return tuple(scenes)


def _check_scenes(joints: np.ndarray, scenes, source: str, where) -> None:
    """Count, one task and tool, first waypoints at the starts; ``where(i)`` names scene i."""
    if len(scenes) != len(joints):
        raise DemoFileError(source, f"{len(joints)} scenes (one per demonstration)", f"{len(scenes)} scenes")
    task, tool = scenes[0].task, scenes[0].tool
    for i, sc in enumerate(scenes):
        if sc.task != task or sc.tool != tool:
            raise DemoFileError(where(i), f"a scene of task {task!r} with tool {tool!r} (as the first one)",
                                f"task {sc.task!r}, tool {sc.tool!r}")
        err = float(np.abs(joints[i, 0] - sc.start).max())
        if err > START_TOL:
            raise DemoFileError(f"{where(i)}: start", f"the first waypoint of demonstration {i} (within "
                                                      f"{START_TOL} rad)", f"{err:.4f} rad from it")


def load_demos(path, scenes=None) -> Demos:
    """Read a demonstration file (see the module docstring for the formats).

    Args:
        path: ``.npz`` (joints, and scenes where it holds them) or ``.npy`` (joints (N, 8, 6)).
        scenes: a JSON-lines file with the scenes of joints that come without them (None: none).

    Raises:
        DemoFileError: missing file, unreadable content, wrong shape, NaN, angles out of range,
            a scene count that does not match the joints, a bad scene (its line), scenes of several
            tasks or tools, a first waypoint away from its scene's start, scenes in both files.
    """
    path = Path(path)
    if not path.is_file():
        raise DemoFileError("path", "an existing .npz or .npy file", str(path))
    meta: dict = {}
    scenes_raw = None
    try:
        if path.suffix == ".npy":
            joints = np.load(path, allow_pickle=False)
            source = f"{path.name}"
        else:
            with np.load(path, allow_pickle=False) as z:
                if "joints" not in z.files:
                    raise DemoFileError(f"{path.name}", "an .npz with an array 'joints'", f"arrays {z.files}")
                joints = z["joints"]
                scenes_raw = z["scenes"] if "scenes" in z.files else None
                meta = json.loads(str(z["meta"])) if "meta" in z.files else {}
            source = f"{path.name}:joints"
    except DemoFileError:
        raise
    except Exception as e:  # numpy raises ValueError / OSError / zipfile errors for corrupt files
        raise DemoFileError(f"{path.name}", "a readable .npz or .npy file", f"{type(e).__name__}: {e}") from None
    joints = validate_joints(joints, source)
    out = None
    if scenes_raw is not None:
        if scenes is not None:
            raise DemoFileError("scenes", f"scenes in one place ({path.name} holds them already)", str(scenes))
        if scenes_raw.shape != (len(joints),):
            raise DemoFileError(f"{path.name}:scenes", f"{len(joints)} scene strings", f"shape {scenes_raw.shape}")
        out = []
        for i, text in enumerate(scenes_raw):
            try:
                out.append(Scene.from_json(str(text)))
            except SceneError as e:
                raise DemoFileError(f"{path.name}:scenes[{i}]: {e.field}", e.expected, e.got) from None
        _check_scenes(joints, out, f"{path.name}:scenes", lambda i: f"{path.name}:scenes[{i}]")
        out = tuple(out)
    elif scenes is not None:
        out = read_scenes_jsonl(scenes)
        name = Path(scenes).name
        lines = _scene_lines(Path(scenes))
        _check_scenes(joints, out, name, lambda i: f"{name}:line {lines[i]}")
        meta["scenes_source"] = str(scenes)
    meta["source"] = str(path)
    return Demos(joints, out, meta)


def _scene_lines(path: Path) -> list[int]:
    """The line numbers (from 1) of the non-blank lines of a JSON-lines file."""
    return [i for i, line in enumerate(path.read_text().splitlines(), start=1) if line.strip()]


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
                   max_attempts_per_demo: int = 20, tool: str | None = None) -> tuple[Demos, GenerationStats]:
    """Make ``n`` checked demonstrations of ``task`` with its expert demonstrator.

    ``tool``: for a task that takes any tool (``reach``), the tool to demonstrate with (default:
    the task's default tool).

    Each scene is drawn from the task's ``variance`` distribution; a scene whose demonstration
    fails (demonstrator gave up, or a check below failed) is re-drawn. Deterministic in ``seed``.

    Returns:
        (demos, stats)

    Raises:
        InvalidInputError: bad arguments. TaskCapabilityError: a task without a scene sampler or a
            demonstrator. RuntimeError: if more than ``max_attempts_per_demo * n`` scenes were needed
            (the demonstrator is broken).
    """
    from .tasks import TaskCapabilityError

    if not isinstance(n, (int, np.integer)) or n < 1:
        raise InvalidInputError("n", "a positive integer", n)
    t = get_task(task, tool)
    for part, what in (("sample_scene", "scene sampler (sample_scene)"),
                       ("demonstrate_info", "demonstrator (demonstrate_info)")):
        if not t.provides(part):
            raise TaskCapabilityError(task, what, "generate_demos needs both; load your own demonstrations "
                                                  "with editmp.load_demos instead")
    rng = np.random.default_rng(seed)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc=f"{task} demos ({variance})", unit="demo")
    t0 = time.perf_counter()
    joints, scenes, attempts, rejected = _draw_demos(t, task, n, variance, rng, max_attempts_per_demo, bar)
    if bar is not None:
        bar.close()
    planner_made = sum(int(sc.params["planner"]) for sc in scenes)
    seconds = time.perf_counter() - t0
    meta = {"task": task, "tool": t.tool, "variance": variance, "seed": seed, "n": n, "demo_margin": DEMO_MARGIN}
    demos = Demos(validate_joints(np.array(joints)), tuple(scenes), meta)
    return demos, GenerationStats(n, attempts, rejected, seconds, planner_made)


def generate_demos_blocks(task: str, n: int, variance: str = "high", seed: int = 0, *, block: int = DEMO_BLOCK,
                          engine=None, progress: bool | None = None, max_attempts_per_demo: int = 20,
                          tool: str | None = None, task_modules=()) -> tuple[Demos, GenerationStats]:
    """``n`` checked demonstrations made in blocks that can run anywhere (local processes, Ray tasks)
    and give the same set wherever they run.

    The scheme: block ``i`` (i = 0, 1, ...) makes ``min(block, still needed)`` demonstrations exactly
    as :func:`generate_demos` does, from its own generator ``np.random.default_rng([seed, i])``
    (scenes re-drawn on failure, duplicates within the block rejected). The blocks are joined in
    the order of ``i``; a demonstration equal (to 1e-9 rad) to one of an earlier block is dropped
    and counted under ``"duplicate"``, and blocks after the last are made until ``n`` are kept.
    What a block holds depends only on (task, tool, variance, seed, i, its count), never on where
    or when it ran, so ``engine`` (this process, ``Engine(workers=N)``, ``Engine(ray=...)``) does
    not change the result; ``block`` does. This is another set than ``generate_demos(task, n,
    variance, seed)`` (one generator for all, the shipped models' training sets), which stays as it
    is.

    Args:
        block: demonstrations per block (a job: about 30 ms per demonstration on one core).
        engine: an :class:`editmp.parallel.Engine` (default: this process).
        progress: a progress bar of demonstrations (None: on a terminal only).
        task_modules: modules or ``.py`` files that register the task (``--task-module``), imported
            by each worker that does not know ``task``.

    Returns:
        (demos, stats); ``demos.meta`` records the scheme (``"scheme": "blocks"``, ``"block"``).

    Raises:
        InvalidInputError: bad arguments. TaskCapabilityError: as :func:`generate_demos`.
        RuntimeError: a block needed more than ``max_attempts_per_demo`` scenes per demonstration.
    """
    from .parallel import Engine
    from .tasks import TaskCapabilityError

    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InvalidInputError("n", "a positive integer", n)
    if isinstance(block, bool) or not isinstance(block, (int, np.integer)) or block < 1:
        raise InvalidInputError("block", "a positive integer", block)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidInputError("seed", "a non-negative integer", seed)
    t = get_task(task, tool)
    for part, what in (("sample_scene", "scene sampler (sample_scene)"),
                       ("demonstrate_info", "demonstrator (demonstrate_info)")):
        if not t.provides(part):
            raise TaskCapabilityError(task, what, "generate_demos_blocks needs both; load your own "
                                                  "demonstrations with editmp.load_demos instead")
    engine = engine if engine is not None else Engine(workers=1)
    t0 = time.perf_counter()
    joints, scenes, seen = [], [], set()
    rejected: dict[str, int] = {}
    attempts, next_block = 0, 0
    modules = tuple(str(m) for m in task_modules)
    while len(joints) < n:
        missing = n - len(joints)
        counts = [min(block, missing - k * block) for k in range(-(-missing // block))]
        jobs = [(task, tool, variance, int(seed), next_block + k, c, max_attempts_per_demo, modules)
                for k, c in enumerate(counts)]
        next_block += len(jobs)
        for b_joints, b_scenes, b_attempts, b_rejected in engine.map(
                _demo_block, jobs, desc=f"{task} demos ({variance})", unit="demo", sizes=counts, progress=progress):
            attempts += b_attempts
            for k, v in b_rejected.items():
                rejected[k] = rejected.get(k, 0) + v
            for tau, sc in zip(b_joints, b_scenes):
                key = np.asarray(tau).round(9).tobytes()
                if key in seen:
                    rejected["duplicate"] = rejected.get("duplicate", 0) + 1
                    continue
                if len(joints) < n:
                    seen.add(key)
                    joints.append(tau)
                    scenes.append(sc)
    seconds = time.perf_counter() - t0
    planner_made = sum(int(sc.params["planner"]) for sc in scenes)
    meta = {"task": task, "tool": t.tool, "variance": variance, "seed": seed, "n": n, "demo_margin": DEMO_MARGIN,
            "scheme": "blocks", "block": int(block)}
    demos = Demos(validate_joints(np.array(joints)), tuple(scenes), meta)
    return demos, GenerationStats(n, attempts, rejected, seconds, planner_made)


def _demo_block(job) -> tuple[list, list, int, dict]:
    """One block of :func:`generate_demos_blocks` (a job for :class:`editmp.parallel.Engine`)."""
    task, tool, variance, seed, index, count, max_attempts, modules = job
    from .tasks import task_names

    if modules and task not in task_names():  # a worker process that has not imported the user's task yet
        from .cli import _import_task_modules

        _import_task_modules(modules)
    t = get_task(task, tool)
    return _draw_demos(t, task, count, variance, np.random.default_rng([seed, index]), max_attempts)


def _draw_demos(t, task: str, n: int, variance: str, rng: np.random.Generator, max_attempts_per_demo: int,
                bar=None) -> tuple[list, list, int, dict]:
    """``n`` checked demonstrations drawn from ``rng``, one scene after another: (joints, scenes,
    attempts, rejections by reason). A scene whose demonstration fails is re-drawn; a demonstration
    equal to an earlier one of these ``n`` is rejected as a duplicate."""
    joints, scenes = [], []
    rejected: dict[str, int] = {}
    attempts = 0
    seen = set()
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
        joints.append(tau)
        scenes.append(scene)
        if bar is not None:
            bar.update(1)
    return joints, scenes, attempts, rejected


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
