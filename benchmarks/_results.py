"""Results files of the benchmarks: one JSON object per file, one entry per run key."""

from __future__ import annotations

import json
from pathlib import Path

from safety.scene import atomic_write_text


def merge_result(path, key: str, value) -> Path:
    """Set ``key`` to ``value`` in the JSON object at ``path`` and write it atomically.

    The file is re-read just before writing, so that runs writing other keys are kept.
    """
    path = Path(path)
    results = json.loads(path.read_text()) if path.is_file() else {}
    results[key] = value
    atomic_write_text(path, json.dumps(results, indent=1) + "\n")
    return path
