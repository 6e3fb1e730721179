"""The automatic camera (`camera: auto`) and the rig of view directions for assets.

Framing rule, written once: the bounding sphere is centred on the centre of the world
bounding box of every object, with the largest distance of a vertex from that centre as
its radius (not the minimal sphere: at most sqrt(3) times too large for a cube's
corners-only worst case, never too small). The camera looks at the centre from
`distance = radius / sin(half / MARGIN)`, where `half` is the half field of view along
the image's smaller side, so the sphere's angular radius is exactly `half / MARGIN`: its
silhouette spans tan(half / MARGIN) / tan(half) of the smaller side (0.90 at fov 40 and
MARGIN 1.1) whatever the model's scale.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import ValidationError

from nmcompare.core.errors import UserError

MARGIN = 1.1
"""The bounding sphere's angular radius is the half field of view (smaller side) / MARGIN."""
DEFAULT_VIEW = (3.0, 2.5, 4.0)
"""`camera: auto` without `view`: the direction of the default camera's origin."""


def bounding_sphere(points: list[np.ndarray]) -> tuple[np.ndarray, float]:
    """(centre, radius) of the box-centred sphere around every point (float64); parts with
    no points are ignored (the caller refuses a model with none)."""
    points = [p for p in points if len(p)]
    if not points:
        raise ValueError("no vertices to frame")
    lo = np.min([p.min(axis=0) for p in points], axis=0)
    hi = np.max([p.max(axis=0) for p in points], axis=0)
    centre = (lo + hi) / 2
    radius = max(float(np.sqrt(((p - centre) ** 2).sum(axis=1).max())) for p in points)
    return centre, radius


def half_fov(camera) -> float:
    """Half the field of view (radians) along the image's smaller side (fov is along x)."""
    hx = math.radians(camera.fov) / 2
    hy = math.atan(math.tan(hx) * camera.height / camera.width)
    return min(hx, hy)


def framed(camera, points: list[np.ndarray], where: str):
    """A copy of `camera` (a `config.Camera` with `auto`) looking at the bounding sphere of
    `points` from its `view` direction; a degenerate model is one UserError sentence."""
    centre, radius = bounding_sphere(points)
    if not radius > 0:
        raise UserError(
            f"{where}: camera: auto cannot frame a model of zero size (every vertex at one "
            "point); give the camera's origin and target instead."
        )
    view = np.asarray(camera.view or DEFAULT_VIEW, np.float64)
    view = view / np.linalg.norm(view)
    distance = radius / math.sin(half_fov(camera) / MARGIN)
    origin = centre + distance * view
    up = (0.0, 1.0, 0.0) if abs(view[1]) < 0.99 else (0.0, 0.0, -1.0 if view[1] > 0 else 1.0)
    try:
        return type(camera).model_validate(
            {
                **camera.model_dump(),
                "origin": tuple(float(c) for c in origin),
                "target": tuple(float(c) for c in centre),
                "up": up,
            }
        )
    except ValidationError as err:
        reason = err.errors()[0]["msg"].removeprefix("Value error, ")
        raise UserError(f"{where}: camera: auto: {reason}.") from None


def view_directions(count: int | None) -> list[tuple[float, float, float]]:
    """The rig: the 8 cube diagonals in antipodal pairs, then the 6 axes (14, the default),
    so any prefix is spread out (1 view sees 3 faces of a box, 2 views all 6). More than 14:
    a Fibonacci sphere of `count` directions."""
    diagonals = [
        (1, 1, 1), (-1, -1, -1), (-1, 1, -1), (1, -1, 1),
        (1, 1, -1), (-1, -1, 1), (-1, 1, 1), (1, -1, -1),
    ]  # fmt: skip
    axes = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
    rig = [tuple(float(c) for c in d) for d in diagonals + axes]
    count = len(rig) if count is None else count
    if count <= len(rig):
        return rig[:count]
    k = np.arange(count) + 0.5
    y = 1 - 2 * k / count
    r = np.sqrt(1 - y * y)
    phi = math.pi * (3 - math.sqrt(5)) * k
    return [
        (float(a), float(b), float(c))
        for a, b, c in zip(r * np.cos(phi), y, r * np.sin(phi), strict=True)
    ]
