"""Run one function over many jobs: in this process, in local processes, or as Ray tasks.

    from editmp.parallel import Engine

    def area(scale, box):                      # a module-level (picklable) function
        return scale * box[0] * box[1]

    boxes = [(1, 2), (3, 4), (5, 6)]
    Engine(workers=2).map(area, boxes, shared=10.0)                 # two local processes (spawn)
    with Engine(workers=2, ray="local") as eng:                      # a local Ray with 2 CPUs
        eng.map(area, boxes, shared=10.0)                            # -> [20.0, 120.0, 300.0]
    Engine(ray="auto").map(area, boxes, shared=10.0)                 # the running cluster ray.init finds

``map`` returns the results in the jobs' order, whatever ran where and when. ``shared`` is given to
every call as its first argument: sent once to each local process (their initializer), put once in
Ray's object store (``ray.put``) and read once per Ray worker process, never once per job. Each job
runs with one BLAS thread and one torch thread (``OMP_NUM_THREADS=1`` and friends, threadpoolctl,
``torch.set_num_threads(1)``), so that a result does not depend on how many threads the process that
ran it had; only the jobs' own inputs decide it.

Ray is imported only by an engine with ``ray`` set, when it first runs: a process that never asks
for Ray never imports it. Ray is the optional extra ``cluster``
(``pip install -c constraints.txt -e '.[cluster]'``); without it an engine with ``ray`` set raises
:class:`~safety.InvalidInputError` naming the extra.

What a Ray cluster's nodes need (``docs/cluster.md``): the same Python environment as the driver,
this package included at the same commit (or a Ray ``runtime_env`` that gives them one). Every Ray
result carries a fingerprint of the worker's code (the sources and data files of ``safety``,
``postproc`` and ``editmp`` and the versions of the numerical dependencies); a result computed on
other code raises :class:`ClusterError` instead of being mixed in.

A Ctrl-C stops the run: outstanding Ray tasks are cancelled (``ray.cancel(force=True)``), local
worker processes terminated (they ignore the interrupt themselves, so none prints a traceback), and
``KeyboardInterrupt`` reaches the caller (the command line exits with status 130).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from safety import EditMPError, InvalidInputError

__all__ = ["Engine", "ClusterError", "code_fingerprint", "INSTALL_CLUSTER", "LOCAL"]

#: the ``ray`` value of a Ray started here (``editmp demos --ray`` without an address)
LOCAL = "local"
#: how to install Ray (the optional extra ``cluster``)
INSTALL_CLUSTER = "pip install -c constraints.txt -e '.[cluster]'"
#: thread variables set to 1 in every worker process
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
#: the distributions whose versions enter :func:`code_fingerprint` (numerical results depend on them)
FINGERPRINT_DISTS = ("numpy", "scipy", "torch", "casadi", "pin", "python-fcl", "ompl", "ruckig", "toppra",
                     "movement-primitives")

_NO_SHARED = object()


class ClusterError(EditMPError):
    """A Ray cluster cannot give the results this process would: a worker ran other code.

    Attributes:
        node: the address of the node whose worker differed.
        expected: this process's :func:`code_fingerprint`.
        got: the worker's.
    """

    def __init__(self, message: str, node: str = "", expected: str = "", got: str = ""):
        self.node, self.expected, self.got = node, expected, got
        super().__init__(message)


# ----------------------------------------------------------------------------- fingerprint
_FINGERPRINT: str | None = None


def code_fingerprint() -> str:
    """sha256 (hex, 16 digits) of what decides this process's numerical results: the ``.py`` files and
    data files of the packages ``safety``, ``postproc`` and ``editmp`` (paths and bytes), and the
    versions of :data:`FINGERPRINT_DISTS`. Computed once per process."""
    global _FINGERPRINT
    if _FINGERPRINT is None:
        from importlib import metadata

        import editmp
        import postproc
        import safety

        h = hashlib.sha256()
        for mod in (safety, postproc, editmp):
            root = Path(mod.__file__).resolve().parent
            for f in sorted(p for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts
                            and p.suffix in (".py", ".pt", ".json")):
                h.update(f"{mod.__name__}/{f.relative_to(root).as_posix()}\0".encode())
                h.update(f.read_bytes())
        for dist in FINGERPRINT_DISTS:
            try:
                v = metadata.version(dist)
            except metadata.PackageNotFoundError:
                v = "absent"
            h.update(f"{dist}=={v}\0".encode())
        _FINGERPRINT = h.hexdigest()[:16]
    return _FINGERPRINT


# ----------------------------------------------------------------------------- threads
_LIMITS: list = []  # the threadpoolctl limit of a worker process, kept alive


def _one_thread_process() -> None:
    """Make this (worker) process run BLAS, OpenMP and torch on one thread, for good."""
    for var in THREAD_VARS:
        os.environ[var] = "1"  # for libraries loaded from now on (torch reads OMP_NUM_THREADS at import)
    if not _LIMITS:
        from threadpoolctl import threadpool_limits

        _LIMITS.append(threadpool_limits(limits=1))
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


@contextlib.contextmanager
def _one_thread_here():
    """One BLAS and one torch thread in this process while the block runs; restored afterwards."""
    from threadpoolctl import threadpool_limits

    torch = sys.modules.get("torch")
    n = torch.get_num_threads() if torch is not None else None
    if torch is not None:
        torch.set_num_threads(1)
    try:
        with threadpool_limits(limits=1):
            yield
    finally:
        if torch is not None and n != 1:
            torch.set_num_threads(n)


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored while the block runs (in the main thread; elsewhere a no-op)."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _call(fn, shared, job):
    return fn(job) if shared is _NO_SHARED else fn(shared, job)


# ----------------------------------------------------------------------------- local processes
_LOCAL: dict = {}


def _reap(procs, wait: float) -> None:
    """Join each of the (terminated) processes, killing one still alive after ``wait`` seconds."""
    for p in procs:
        p.join(wait)
        if p.is_alive():
            p.kill()
            p.join(wait)


def _init_local(has_shared: bool, shared) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops the pool; no traceback from here
    _one_thread_process()
    _LOCAL["shared"] = shared if has_shared else _NO_SHARED  # (the marker itself does not survive pickling)


def _local_job(fn, job):
    torch = sys.modules.get("torch")  # imported by an earlier job: keep it on one thread too
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    return _call(fn, _LOCAL["shared"], job)


# ----------------------------------------------------------------------------- Ray tasks
_RAY_CACHE: dict = {}


def _ray_job(refs, job):
    """A Ray task: ``refs`` = [function ref, shared ref or None] (in a list, so Ray hands the refs over
    unresolved and each worker process resolves them once); returns (result, fingerprint, node)."""
    import ray

    if not _RAY_CACHE.get("setup"):
        _one_thread_process()
        _RAY_CACHE["setup"] = True
    vals = []
    for ref in refs:
        if ref is None:
            vals.append(_NO_SHARED)
            continue
        key = ref.hex()
        if key not in _RAY_CACHE:
            if len(_RAY_CACHE) > 8:  # values of earlier runs
                _RAY_CACHE.clear()
                _RAY_CACHE["setup"] = True
            _RAY_CACHE[key] = ray.get(ref)
        vals.append(_RAY_CACHE[key])
    fn, shared = vals
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    return _call(fn, shared, job), code_fingerprint(), ray.util.get_node_ip_address()


def _import_ray():
    try:
        import ray
    except ImportError as e:
        raise InvalidInputError("ray", f"Ray installed (the optional extra 'cluster': {INSTALL_CLUSTER})",
                                f"{type(e).__name__}: {e}") from None
    return ray


# ----------------------------------------------------------------------------- the engine
@dataclass
class Engine:
    """Where :meth:`map` runs its jobs.

    Args:
        workers: local processes (None: ``os.cpu_count()``; 1: the jobs run in this process, one
            after another); with ``ray="local"`` the CPUs of the Ray started here (None: Ray's
            count); with a cluster address not used (the cluster's CPUs decide).
        ray: None: no Ray. ``"local"``: a Ray started in this process (``ray.init(num_cpus=workers)``).
            Any other string: the address given to ``ray.init`` (``"auto"``, ``"HOST:PORT"`` of a
            running cluster, ``"ray://HOST:10001"`` for Ray Client). Where Ray is already initialised
            in this process, that session is used as it is.
        runtime_env: Ray's ``runtime_env`` for a session this engine starts (``py_modules``,
            ``env_vars``, ...); the thread variables of :data:`THREAD_VARS` are added.

    Use it in a ``with`` block to keep one Ray session for several :meth:`map` calls; without one,
    each call starts and stops its own.

    Raises:
        InvalidInputError: ``workers`` not a positive integer, ``ray`` an empty string, or (when it
            first runs) Ray not installed.
    """

    workers: int | None = None
    ray: str | None = None
    runtime_env: dict | None = None
    _session: Any = field(default=None, init=False, repr=False)
    _started: bool = field(default=False, init=False, repr=False)
    _entered: bool = field(default=False, init=False, repr=False)

    def __post_init__(self):
        if self.workers is not None and (isinstance(self.workers, bool) or not isinstance(self.workers, int)
                                         or self.workers < 1):
            raise InvalidInputError("workers", "a positive integer or None", self.workers)
        if self.ray is not None and (not isinstance(self.ray, str) or not self.ray.strip()):
            raise InvalidInputError("ray", "None, 'local' or the address of a Ray cluster", self.ray)

    def describe(self) -> str:
        """Where the jobs run, in words."""
        if self.ray is None:
            n = self.workers or os.cpu_count() or 1
            return "this process" if n == 1 else f"{n} local processes"
        if self.ray == LOCAL:
            return f"a local Ray ({self.workers or 'all'} CPUs)"
        return f"the Ray cluster at {self.ray}"

    # ------------------------------------------------------------------ Ray session
    def __enter__(self) -> Engine:
        self._entered = True
        return self

    def __exit__(self, *exc) -> None:
        self._entered = False
        self.close()

    def close(self) -> None:
        """Stop the Ray session this engine started (none other)."""
        if self._started and self._session is not None:
            self._session.shutdown()
        self._session, self._started = None, False

    def _ray(self):
        if self._session is not None:
            return self._session
        ray = _import_ray()
        if not ray.is_initialized():
            env = dict(self.runtime_env or {})
            env["env_vars"] = {**{v: "1" for v in THREAD_VARS}, **env.get("env_vars", {})}
            kw: dict = {"runtime_env": env, "logging_level": "warning", "log_to_driver": True}
            if self.ray == LOCAL:
                kw.update(num_cpus=self.workers, include_dashboard=False)
            else:
                kw["address"] = self.ray
            ray.init(**kw)
            self._started = True
        self._session = ray
        return ray

    # ------------------------------------------------------------------ map
    def map(self, fn: Callable, jobs: Iterable, shared: Any = _NO_SHARED, *, desc: str | None = None,
            unit: str = "job", sizes: Sequence[int] | None = None, progress: bool | None = None) -> list:
        """``[fn(shared, job) for job in jobs]`` (``[fn(job) ...]`` without ``shared``), run where the
        engine says; the results in the jobs' order.

        Args:
            fn: a module-level function (pickled by reference; for Ray, by cloudpickle).
            jobs: the jobs, one argument each.
            shared: a large input every call takes first, sent once per process (see the module's
                docstring).
            desc: the progress bar's label.
            unit: the progress bar's unit.
            sizes: how much of the bar each job is (a bar of demonstrations rather than of jobs),
                default 1 each.
            progress: a tqdm bar; None: on a terminal only.

        Raises:
            Exception: the error a job raised, the first one seen (the other jobs are cancelled).
            ClusterError: a Ray worker ran other code than this process.
            KeyboardInterrupt: Ctrl-C (after cancelling what was outstanding).
        """
        jobs = list(jobs)
        if sizes is not None and len(sizes) != len(jobs):
            raise InvalidInputError("sizes", f"one size per job ({len(jobs)})", len(sizes))
        if not jobs:
            return []
        from tqdm import tqdm

        w = [1] * len(jobs) if sizes is None else [int(s) for s in sizes]
        bar = tqdm(total=sum(w), desc=desc, unit=unit, disable=None if progress is None else not progress,
                   dynamic_ncols=True)
        try:
            if self.ray is not None:
                return self._map_ray(fn, jobs, shared, w, bar)
            n = min(self.workers or os.cpu_count() or 1, len(jobs))
            if n == 1:
                out = []
                with _one_thread_here():
                    for job, k in zip(jobs, w):
                        out.append(_call(fn, shared, job))
                        bar.update(k)
                return out
            return self._map_local(fn, jobs, shared, w, bar, n)
        finally:
            bar.close()

    def _map_local(self, fn, jobs, shared, w, bar, n) -> list:
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
        from multiprocessing import get_context

        import multiprocessing

        before = set(multiprocessing.active_children())  # whatever this map starts beyond these is its own
        ex = ProcessPoolExecutor(n, mp_context=get_context("spawn"), initializer=_init_local,
                                 initargs=(shared is not _NO_SHARED, None if shared is _NO_SHARED else shared))
        out: list = [None] * len(jobs)
        ok = False
        try:
            with _sigint_ignored():  # the processes start here: they ignore Ctrl-C from birth, the parent stops them
                futs = {ex.submit(_local_job, fn, job): i for i, job in enumerate(jobs)}
            pending = set(futs)
            while pending:
                done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)  # Ctrl-C between waits
                for f in done:
                    i = futs[f]
                    out[i] = f.result()  # a job's error is raised here
                    bar.update(w[i])
            ok = True
            return out
        finally:
            if ok:
                ex.shutdown(wait=True)
            else:  # an error or Ctrl-C: nothing more starts, the running jobs end with their processes
                procs = list((getattr(ex, "_processes", None) or {}).values())  # (shutdown forgets them)
                for p in procs:
                    p.terminate()
                ex.shutdown(wait=False, cancel_futures=True)
                manager = getattr(ex, "_executor_manager_thread", None)  # it ends once it sees the pool broken
                if manager is not None:
                    manager.join(5)
                _reap(procs, 5.0)
                # and a worker the pool was still starting, or had already forgotten, when the error or
                # the interrupt came: until none of the processes this map started is left (10 s at most)
                deadline = time.monotonic() + 10.0
                while time.monotonic() < deadline:
                    late = [p for p in multiprocessing.active_children() if p not in before]
                    if not late:
                        break
                    for p in late:
                        p.terminate()
                    _reap(late, 0.5)

    def _map_ray(self, fn, jobs, shared, w, bar) -> list:
        ray = self._ray()
        try:
            refs_in = [ray.put(fn), None if shared is _NO_SHARED else ray.put(shared)]
            task = ray.remote(num_cpus=1)(_ray_job)
            refs = [task.remote(refs_in, job) for job in jobs]
            index = {r: i for i, r in enumerate(refs)}
            out: list = [None] * len(jobs)
            pending = list(refs)
            mine = code_fingerprint()
            try:
                while pending:
                    done, pending = ray.wait(pending, num_returns=1, timeout=0.5)  # Ray's wait blocks Ctrl-C
                    if pending:  # everything else that is ready, in one sweep
                        more, pending = ray.wait(pending, num_returns=len(pending), timeout=0)
                        done += more
                    for r in done:
                        try:
                            res, fp, node = ray.get(r)
                        except ray.exceptions.RayTaskError as e:
                            cause = e.as_instanceof_cause()
                            raise cause from None
                        if fp != mine:
                            raise ClusterError(f"a Ray worker on {node} runs other code than this process "
                                               f"(code fingerprint {fp}, here {mine}): install this package "
                                               f"at the same commit, with the same dependencies, on every "
                                               f"node (docs/cluster.md)", node, mine, fp)
                        out[index[r]] = res
                        bar.update(w[index[r]])
            except BaseException:
                for r in pending:
                    with contextlib.suppress(Exception):
                        ray.cancel(r, force=True)
                raise
            return out
        finally:
            if not self._entered:
                self.close()
