"""Closed convex meshes for the first-hit tests and `benchmarks/bench_plan.py --first-hit`:
facets of scipy's convex hull, wound counter-clockwise seen from outside, each triangle
with its own three corners (face normals, UVs from a fixed projection)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull

from nmcompare.core.meshes import Mesh


def hull_mesh(points: np.ndarray) -> Mesh:
    points = np.asarray(points, dtype=np.float64)
    hull = ConvexHull(points)
    faces = hull.simplices.copy()
    p = points[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    flip = np.einsum("fi,fi->f", n, hull.equations[:, :3]) < 0
    faces[flip] = faces[flip][:, ::-1]
    corners = points[faces].reshape(-1, 3)
    n = np.cross(corners[1::3] - corners[0::3], corners[2::3] - corners[0::3])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    uvs = 0.5 + 0.25 * corners[:, :2] / np.abs(points).max()
    return Mesh(corners, np.repeat(n, 3, axis=0), uvs, np.arange(len(corners)).reshape(-1, 3))


def icosphere(subdivisions: int) -> Mesh:
    """The icosahedron (20 triangles), each subdivision 4x the triangles, on the unit sphere."""
    g = (1 + 5**0.5) / 2
    v = [(-1, g, 0), (1, g, 0), (-1, -g, 0), (1, -g, 0), (0, -1, g), (0, 1, g)]
    v += [(0, -1, -g), (0, 1, -g), (g, 0, -1), (g, 0, 1), (-g, 0, -1), (-g, 0, 1)]
    points = np.array(v, float)
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    for _ in range(subdivisions):
        hull = ConvexHull(points)
        mids = points[hull.simplices[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2, 2)].mean(axis=2)
        mids = np.unique(np.round(mids.reshape(-1, 3), 12), axis=0)
        points = np.vstack([points, mids / np.linalg.norm(mids, axis=1, keepdims=True)])
    return hull_mesh(points)


def random_hull(count: int, seed: int) -> Mesh:
    return hull_mesh(np.random.default_rng(seed).normal(size=(count, 3)))


def prism(sides: int) -> Mesh:
    """A regular prism: `sides` + 2 planes, 4 sides - 4 triangles."""
    a = 2 * np.pi * np.arange(sides) / sides
    ring = np.stack([np.cos(a), np.sin(a)], -1)
    return hull_mesh(np.vstack([np.c_[ring, -np.ones(sides)], np.c_[ring, np.ones(sides)]]))


def octahedron() -> Mesh:
    return hull_mesh(np.vstack([np.eye(3), -np.eye(3)]))


def tetrahedron() -> Mesh:
    return hull_mesh(np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float))


def scaled(mesh: Mesh, radius: float) -> Mesh:
    """`mesh` scaled about the origin to circumradius `radius`."""
    s = radius / np.linalg.norm(mesh.positions, axis=1).max()
    return Mesh(mesh.positions * s, mesh.normals, mesh.uvs, mesh.faces)
