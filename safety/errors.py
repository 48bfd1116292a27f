"""The project's exceptions: one root, typed subclasses that carry the numbers that broke.

Every error that EditMP raises on purpose derives from :class:`EditMPError`, so a caller can
catch the whole family with one ``except``. Input errors are also ``ValueError`` so that code
written against numpy-style libraries keeps working.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "EditMPError",
    "InvalidInputError",
    "SceneError",
    "DemoFileError",
    "UnreachableError",
    "CollisionError",
]


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class EditMPError(Exception):
    """Root of every error raised on purpose by editmp, postproc and safety."""


class InvalidInputError(EditMPError, ValueError):
    """A value given by the user does not have the expected form.

    Attributes:
        field: Dotted name of the offending field (``"obstacles[1].size"``).
        expected: What was expected, in words.
        got: What came instead (the value or a description of it).
    """

    def __init__(self, field: str, expected: str, got: Any):
        self.field = field
        self.expected = expected
        self.got = got
        super().__init__(f"{field}: expected {expected}, got {_short(got)}")


class SceneError(InvalidInputError):
    """A scene (JSON file or dict) is malformed or inconsistent."""


class DemoFileError(InvalidInputError):
    """A demonstration file cannot be read or holds invalid joints."""


class UnreachableError(EditMPError):
    """No joint configuration reaches a requested TCP pose.

    Attributes:
        target: The requested pose (4x4, base frame) or position.
        residual: The remaining position error [m] of the best attempt.
    """

    def __init__(self, message: str, target: Any = None, residual: float | None = None):
        self.target = target
        self.residual = residual
        super().__init__(message)


class CollisionError(EditMPError):
    """A configuration that must be free (such as a scene's start) is in collision.

    Attributes:
        pair: Names of the two bodies in contact.
        distance: Their signed distance [m] (negative: penetration).
    """

    def __init__(self, message: str, pair: tuple[str, str] | None = None, distance: float | None = None):
        self.pair = pair
        self.distance = distance
        super().__init__(message)
