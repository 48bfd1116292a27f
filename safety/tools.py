"""Tools: collision bodies fixed to ``tool0``, each with its tool centre point (TCP).

Shapes are given in the ``tool0`` frame (z out of the flange). Sizes are those of
``docs/tasks.md``; where the specification leaves a choice, it is written down here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InvalidInputError

__all__ = ["Shape", "Tool", "TOOLS", "get_tool", "TOOL_DOWN_ROTVEC"]

#: "Tool down" with a fixed yaw: tool0's z along -z of ``base``, tool0's x along base x.
TOOL_DOWN_ROTVEC = (np.pi, 0.0, 0.0)


def _tz(z: float) -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = z
    return T


@dataclass(frozen=True)
class Shape:
    """A primitive collision body of a tool.

    kind: ``"box"`` (dims = full sizes x, y, z [m]) or ``"cylinder"`` (dims = radius, length [m],
    along the shape's z); placement: 4x4 pose of the shape's centre in ``tool0``.
    """

    name: str
    kind: str
    dims: tuple[float, ...]
    placement: np.ndarray

    def surface_points(self, n: int = 64) -> np.ndarray:
        """Points (k, 3) in ``tool0`` whose convex hull is this shape (a cylinder's rim is sampled)."""
        if self.kind == "box":
            h = np.asarray(self.dims) / 2
            local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
        else:
            r, length = self.dims
            a = np.linspace(0, 2 * np.pi, n, endpoint=False)
            ring = np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(a)], 1)
            local = np.concatenate([ring + [0, 0, -length / 2], ring + [0, 0, length / 2]])
        return local @ self.placement[:3, :3].T + self.placement[:3, 3]


@dataclass(frozen=True)
class Tool:
    """A tool: its name, TCP (4x4 pose in ``tool0``) and collision shapes."""

    name: str
    tcp: np.ndarray
    shapes: tuple[Shape, ...]


TOOLS: dict[str, Tool] = {
    # The published rectangle data draw with tool0 itself in the plane z = 0.109 m (the specification: the
    # pen tip is tool0). The pen's body is its holder, a short cylinder on the flange face.
    "pen": Tool("pen", np.eye(4), (Shape("pen", "cylinder", (0.012, 0.03), _tz(-0.015)),)),
    # Gripper: a box 0.06 (along tool0 x = base x when tool down) x 0.04 x 0.08 m below tool0,
    # holding a 40 mm cube whose centre is the TCP, 0.10 m from tool0.
    "gripper_cube": Tool(
        "gripper_cube",
        _tz(0.10),
        (Shape("gripper", "box", (0.06, 0.04, 0.08), _tz(0.04)), Shape("cube", "box", (0.04, 0.04, 0.04), _tz(0.10))),
    ),
    # Screwdriver: a cylinder r = 0.02, 0.15 m long along tool0 z; the tip (TCP) is at 0.15 m. Its
    # collision body stops 10 mm short of the tip, which touches the plate when it screws.
    "screwdriver": Tool("screwdriver", _tz(0.15), (Shape("screwdriver", "cylinder", (0.02, 0.14), _tz(0.07)),)),
    "none": Tool("none", np.eye(4), ()),
}


def get_tool(name: str) -> Tool:
    """The tool called ``name`` (one of :data:`TOOLS`)."""
    try:
        return TOOLS[name]
    except KeyError:
        raise InvalidInputError("tool", f"one of {sorted(TOOLS)}", name) from None
