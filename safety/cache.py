"""The on-disk cache of what a first call builds: built once per machine, then read in milliseconds.

What is cached (each entry one file of raw arrays, no pickles):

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
entry, a checksum or a key that differs, arrays missing or of the wrong shape) is rebuilt and rewritten, never
trusted. The entry's
format: 8 magic bytes, the length of a JSON header (the key, each array's name, dtype, shape and
offset, the data's size and CRC-32), then the arrays' bytes, 64-byte aligned; it is read with one
``read`` and no copies (an ``.npz`` reads each array as a zip member, and the arm's links are 50
arrays). Writing is atomic (a temporary file in the same folder, then ``os.replace``): two
processes that write the same entry at once each replace it with a complete file, and a reader
sees the old file or a new one, never half of one. A cache folder that cannot be written (read-only
home, full disk) costs the speed only: the entry is built and used in memory.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import struct
import warnings
import zlib
from pathlib import Path

import numpy as np

__all__ = ["cache_dir", "enabled", "key_of", "load", "store", "file_hash", "read_entry", "write_entry", "FORMAT"]

FORMAT = 2  # bump when the layout of an entry changes (2: raw arrays with a JSON header, not npz)
MAGIC = b"EDITMPC2"
_ALIGN = 64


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
    return cache_dir() / f"{kind}-{hashlib.sha256(key.encode()).hexdigest()[:24]}.entry"


def write_entry(f, key: str, arrays: dict) -> None:
    """Write an entry (its key and the arrays) to the binary file object ``f``."""
    meta, chunks, off = [], [], 0
    for name, a in arrays.items():
        a = np.asarray(a)  # (np.ascontiguousarray would make a 0-d array 1-d)
        if not a.flags.c_contiguous:
            a = a.copy(order="C")
        if a.dtype.hasobject:
            raise TypeError(f"cache entry {name!r}: object arrays are not stored")
        pad = -off % _ALIGN
        if pad:
            chunks.append(b"\0" * pad)
            off += pad
        meta.append([str(name), a.dtype.str, list(a.shape), off, a.nbytes])
        chunks.append(a.tobytes())
        off += a.nbytes
    data = b"".join(chunks)
    header = json.dumps({"key": key, "arrays": meta, "size": len(data), "crc32": zlib.crc32(data)}).encode()
    f.write(MAGIC + struct.pack("<Q", len(header)) + header)
    f.write(data)


def read_entry(path) -> tuple[str, dict]:
    """(key, arrays) of an entry file; ValueError where it is not a complete, intact entry."""
    with open(path, "rb") as f:
        # into an uninitialised numpy buffer (the arrays are writable views of it): a bytearray
        # would first be zero-filled, a pass over fresh memory that the read then makes again
        raw = np.empty(os.fstat(f.fileno()).st_size, np.uint8)
        got = f.readinto(memoryview(raw))
    if got != len(raw):
        raise ValueError("the file changed while it was read")
    if len(raw) < 16 or raw[:8].tobytes() != MAGIC:
        raise ValueError("not an editmp cache entry")
    (n,) = struct.unpack("<Q", raw[8:16].tobytes())
    head = json.loads(raw[16:16 + n].tobytes().decode())
    buf = memoryview(raw)[16 + n:]
    if len(buf) != head["size"]:
        raise ValueError(f"truncated: {len(buf)} of {head['size']} bytes")
    if zlib.crc32(buf) != head["crc32"]:
        raise ValueError("its checksum differs")
    arrays = {}
    for name, dt, shape, off, nb in head["arrays"]:
        dtype = np.dtype(dt)
        if dtype.hasobject or off + nb > len(buf) or nb != dtype.itemsize * int(np.prod(shape, dtype=np.int64)):
            raise ValueError(f"array {name!r}: a bad header entry")
        a = np.frombuffer(buf, dtype, count=nb // dtype.itemsize if dtype.itemsize else 0, offset=off)
        arrays[name] = a.reshape(tuple(shape))
    return head["key"], arrays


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
        got, arrays = read_entry(p)
        if got != key:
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
            write_entry(f, key, arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
        for old in p.parent.glob(f"{json.loads(key)['kind']}-*.npz"):  # format 1's entries: never read again
            try:
                old.unlink()
            except OSError:
                pass
        return p
    except OSError as e:
        warnings.warn(f"editmp cache: could not write {p} ({e}); going on without it", RuntimeWarning, stacklevel=2)
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        return None
