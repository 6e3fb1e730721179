"""Triangle meshes as plain numpy arrays: the built-in cube, transforms, validation.

A `Mesh` is what every later stage consumes (tangent generation, the Mitsuba scene,
the OpenGL reference), so it is world-space, triangulated, and its UVs follow the
OpenGL convention of `nmcompare.conventions` (origin bottom-left, v up).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Mesh:
    positions: np.ndarray  # (V, 3) float64, world space
    normals: np.ndarray  # (V, 3) float64, unit
    uvs: np.ndarray  # (V, 2) float64, OpenGL convention
    faces: np.ndarray  # (F, 3) int64, counter-clockwise seen from outside

    def __post_init__(self):
        v = len(self.positions)
        assert self.positions.shape == (v, 3) and self.normals.shape == (v, 3)
        assert self.uvs.shape == (v, 2) and self.faces.ndim == 2 and self.faces.shape[1] == 3

    @property
    def corner_positions(self) -> np.ndarray:
        """(F, 3, 3): the three corner positions of each face."""
        return self.positions[self.faces]


# The cube's faces: outward normal N and tangent T (the +u direction); the bitangent
# (+v, image up) is cross(N, T), so no face is mirrored (w = +1 everywhere) and on the
# four side faces image-up is world-up, as bricks on a wall should be.
CUBE_FACES = (
    ("+x", (1, 0, 0), (0, 0, -1)),
    ("-x", (-1, 0, 0), (0, 0, 1)),
    ("+y", (0, 1, 0), (1, 0, 0)),
    ("-y", (0, -1, 0), (1, 0, 0)),
    ("+z", (0, 0, 1), (1, 0, 0)),
    ("-z", (0, 0, -1), (-1, 0, 0)),
)


def cube() -> Mesh:
    """The lab's cube: [-1, 1]^3, 24 vertices (4 per face), 12 triangles (2 per face).

    Triangle 2k and 2k+1 belong to face k of `CUBE_FACES`; each face carries the whole
    texture, u along T and v along cross(N, T).
    """
    corners_uv = np.array([(0, 0), (1, 0), (1, 1), (0, 1)], dtype=np.float64)
    positions, normals, uvs, faces = [], [], [], []
    for k, (_, n, t) in enumerate(CUBE_FACES):
        n, t = np.array(n, float), np.array(t, float)
        b = np.cross(n, t)
        for u, v in corners_uv:
            positions.append(n + (2 * u - 1) * t + (2 * v - 1) * b)
            normals.append(n)
            uvs.append((u, v))
        faces += [(4 * k, 4 * k + 1, 4 * k + 2), (4 * k, 4 * k + 2, 4 * k + 3)]
    return Mesh(np.array(positions), np.array(normals), np.array(uvs), np.array(faces, np.int64))


def transform_matrix(translate=(0, 0, 0), rotate=(0, 0, 0), scale=1.0) -> np.ndarray:
    """4x4 affine matrix: scale, then rotate about X, Y, Z (degrees), then translate."""
    sx, sy, sz = (scale, scale, scale) if np.isscalar(scale) else scale
    rx, ry, rz = np.radians(rotate)

    def rot(axis, a):
        c, s = np.cos(a), np.sin(a)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        m = np.eye(3)
        m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
        return m

    m = np.eye(4)
    m[:3, :3] = rot(2, rz) @ rot(1, ry) @ rot(0, rx) @ np.diag([sx, sy, sz])
    m[:3, 3] = translate
    return m


def transformed(mesh: Mesh, matrix: np.ndarray) -> Mesh:
    """The mesh moved by an affine matrix; normals by the inverse transpose, renormalised.

    A mirroring matrix (negative determinant) also reverses the winding, so faces stay
    counter-clockwise seen from outside.
    """
    linear = matrix[:3, :3]
    positions = mesh.positions @ linear.T + matrix[:3, 3]
    normals = mesh.normals @ np.linalg.inv(linear)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    faces = mesh.faces if np.linalg.det(linear) > 0 else mesh.faces[:, ::-1].copy()
    return Mesh(positions, normals, mesh.uvs.copy(), faces)


def transformed_tangents(tangents: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Per-vertex (V, 4) tangents moved like directions by an affine matrix.

    T maps with the linear part (it lies along dp/du). A mirroring matrix flips the
    orientation of the surface relative to its UVs, so w changes sign as well.
    """
    linear = matrix[:3, :3]
    out = np.array(tangents, dtype=np.float64, copy=True)
    t = out[:, :3] @ linear.T
    out[:, :3] = t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
    if np.linalg.det(linear) < 0:
        out[:, 3] = -out[:, 3]
    return out


def is_convex(mesh: Mesh, rel_tol: float = 1e-6) -> bool:
    """True when every vertex lies on or behind every face's plane (a closed convex shell)."""
    p = mesh.corner_positions
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    lengths = np.linalg.norm(n, axis=1)
    keep = lengths > 0
    n = n[keep] / lengths[keep, None]
    offsets = np.einsum("fi,fi->f", n, p[keep, 0])
    extent = np.ptp(mesh.positions, axis=0).max() or 1.0
    heights = mesh.positions @ n.T - offsets[None, :]
    return bool(np.all(heights <= rel_tol * extent))
