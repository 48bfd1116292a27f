"""The on-disk cache of what a first call builds: built once per machine, then read in milliseconds.

What is cached (each entry one ``.npz`` file, no pickles):

- ``model``: a model file's generator weights, normaliser and metadata as numpy arrays, so that
  :func:`editmp.load_model` and fast editing need neither ``torch.load`` nor ``import torch``;
- ``bank``: a model's latent bank (the seeded codes, their decoded movements and task features,
  :func:`editmp.edit.latent_bank`).

Where: ``$EDITMP_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/editmp``, else ``~/.cache/editmp``.
``EDITMP_CACHE=0`` (or ``off``) turns the cache off: everything is built in memory, nothing is
read or written.

Keys: an entry's file name is a hash of its kind, the library's version, the cache format and the
hash of its inputs (for a model, the sha256 of the model file's bytes); the full key is stored in
the entry too and compared when it is read, so a stale entry (another version, another model
file) is never used, whatever its name. An entry that cannot be read (truncated, corrupt, not an
npz, a key that differs, arrays missing or of the wrong shape) is rebuilt and rewritten, never
trusted. Writing is atomic (a temporary file in the same folder, then ``os.replace``): two
processes that write the same entry at once each replace it with a complete file, and a reader
sees the old file or a new one, never half of one. A cache folder that cannot be written (read-only
home, full disk) costs the speed only: the entry is built and used in memory.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import warnings
import zipfile
from pathlib import Path

import numpy as np

__all__ = ["cache_dir", "enabled", "key_of", "load", "store", "file_hash", "FORMAT"]

FORMAT = 1  # bump when the layout of an entry changes


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("editmp")
    except metadata.PackageNotFoundError:  # a source tree on sys.path, not installed
        return "unknown"


_VERSION: str | None = None


def library_version() -> str:
    global _VERSION
    if _VERSION is None:
        _VERSION = _version()
    return _VERSION


def enabled() -> bool:
    """False where ``EDITMP_CACHE`` is ``0``, ``off``, ``no`` or ``false``."""
    return os.environ.get("EDITMP_CACHE", "1").strip().lower() not in ("0", "off", "no", "false")


def cache_dir() -> Path:
    """The cache folder (not created here)."""
    d = os.environ.get("EDITMP_CACHE_DIR")
    if d:
        return Path(d).expanduser()
    x = os.environ.get("XDG_CACHE_HOME")
    return (Path(x).expanduser() if x else Path.home() / ".cache") / "editmp"


def file_hash(path) -> str:
    """sha256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def key_of(kind: str, **inputs) -> str:
    """The full key of an entry: its kind, the library version, the format and its inputs (JSON)."""
    return json.dumps({"kind": kind, "editmp": library_version(), "format": FORMAT,
                       "numpy": np.__version__.split(".")[0], **inputs}, sort_keys=True)


def _path(key: str) -> Path:
    kind = json.loads(key)["kind"]
    return cache_dir() / f"{kind}-{hashlib.sha256(key.encode()).hexdigest()[:24]}.npz"


def load(key: str, check=None) -> dict | None:
    """The arrays of the entry ``key``, or None where there is none or it is not valid.

    ``check(arrays)`` may raise any exception to reject an entry (shapes, dtypes); a rejected or
    unreadable entry is removed, so that the next :func:`store` writes it anew.
    """
    if not enabled():
        return None
    p = _path(key)
    if not p.is_file():
        return None
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        if str(arrays.pop("__key__")) != key:
            raise ValueError("stale entry: its key differs")
        if check is not None:
            check(arrays)
        return arrays
    except Exception as e:  # truncated, corrupt, foreign, stale: rebuilt, never trusted
        warnings.warn(f"editmp cache: entry {p.name} is not valid ({type(e).__name__}: {e}); rebuilding it",
                      RuntimeWarning, stacklevel=2)
        try:
            p.unlink()
        except OSError:
            pass
        return None


def store(key: str, arrays: dict) -> Path | None:
    """Write the entry ``key`` atomically; None (and no error) where the cache is off or not writable."""
    if not enabled():
        return None
    p = _path(key)
    tmp = None
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=p.stem + ".", suffix=".tmp", dir=p.parent)
        with os.fdopen(fd, "wb") as f:
            np.savez(f, __key__=np.array(key), **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
        return p
    except (OSError, zipfile.LargeZipFile) as e:
        warnings.warn(f"editmp cache: could not write {p} ({e}); going on without it", RuntimeWarning, stacklevel=2)
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        return None
