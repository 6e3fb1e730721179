"""Triangle meshes as plain numpy arrays: the built-in cube, transforms, validation.

A `Mesh` is what every later stage consumes (tangent generation, the Mitsuba scene,
the OpenGL reference), so it is world-space, triangulated, and its UVs follow the
OpenGL convention of `nmcompare.core.conventions` (origin bottom-left, v up).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nmcompare.core.signals import import_held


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


def mirrored_uv_sphere(rings: int, segments: int):
    """Sphere whose u runs 0 -> 1 -> 0 around the equator: the two halves mirror in u.

    The seam column at longitude 0 is duplicated (u = 0 and u = 1 would differ), the
    mirror line at longitude pi is shared (both halves have u = 1 there), as an artist's
    mirrored UV layout would be.
    """
    theta = np.linspace(0.0, np.pi, rings + 1)  # polar angle, v = 1 - theta / pi
    phi = np.linspace(0.0, 2.0 * np.pi, segments + 1)  # last column duplicates the first
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    pos = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    pos = pos.reshape(-1, 3)
    u = 1.0 - np.abs(ph / np.pi - 1.0)  # 0 at phi = 0, 1 at phi = pi, 0 at phi = 2 pi
    uv = np.stack([u, 1.0 - th / np.pi], -1).reshape(-1, 2)
    idx = np.arange((rings + 1) * (segments + 1)).reshape(rings + 1, segments + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])
    return pos, pos.copy(), uv, faces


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


NEEDLE_AREA = 2e-12
"""Twice the area, relative to the squared extent, below which a face has no usable plane."""


BRUTE_FORCE_ENTRIES = 1 << 16
"""Vertices x face planes up to which `is_convex` tests every pair directly: a bounded
amount of work (the lab's cube is 24 x 12), and no Qhull (importing scipy.spatial alone took
0.4 s of a cube render's 3 s)."""


def is_convex(mesh: Mesh, rel_tol: float = 1e-6) -> bool:
    """True when every vertex lies on or behind every face's plane (a convex shell, open or
    closed; a flat panel counts), within `rel_tol` times the mesh's largest extent.

    The highest vertex above a face's plane is the maximum of a linear function, which is
    reached at a vertex of the convex hull (scipy's Qhull). It is found by climbing the hull's
    vertex graph from the face's own corners (or the hull facet whose normal is nearest), so
    the cost is O(n log n) rather than vertices x faces, and the answer is the brute-force one.
    Meshes of at most `BRUTE_FORCE_ENTRIES` vertex-plane pairs take the brute force itself.
    """
    positions = np.asarray(mesh.positions, dtype=np.float64)
    p = positions[mesh.faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    lengths = np.linalg.norm(n, axis=1)
    extent = np.ptp(positions, axis=0).max() if len(positions) else 0.0
    extent = extent or 1.0
    # Faces with no area have no plane, and a needle of area 1e-12 extent^2 (a UV sphere's
    # pole row, collapsed by rounding) has a plane that is rounding noise: neither is asked.
    # Their corners are still checked against every other face.
    keep = lengths > NEEDLE_AREA * extent * extent
    n = n[keep] / lengths[keep, None]
    offsets = np.einsum("fi,fi->f", n, p[keep, 0])
    del p
    if len(n) == 0:
        return True
    tol = rel_tol * extent
    if len(positions) * len(n) <= BRUTE_FORCE_ENTRIES:  # small: every vertex, every plane
        return _brute_heights_ok(positions, n, offsets, tol)
    if _quick_refutation(positions, mesh.faces[keep], n, offsets, tol):
        return False  # most concave meshes end here, before the hull is built
    hull = _hull(positions)  # over every vertex, used by a face or not, as the rule says
    if hull is None:  # too few points or flat: the hull has no volume
        return _flat_is_convex(positions, n, offsets, tol)
    simplices, normals = hull
    return _climb_is_convex(positions, mesh.faces[keep], simplices, normals, n, offsets, tol)


_CHUNK = 1 << 22  # entries per brute-force block: bounded memory whatever the mesh


def _brute_heights_ok(points: np.ndarray, n: np.ndarray, offsets: np.ndarray, tol) -> bool:
    """Every point on or behind every plane, in blocks of faces (points x faces, bounded)."""
    step = max(1, _CHUNK // max(len(points), 1))
    for s in range(0, len(n), step):
        heights = points @ n[s : s + step].T - offsets[None, s : s + step]
        if np.any(heights > tol):
            return False
    return True


def _quick_refutation(positions, faces, n, offsets, tol, samples: int = 32) -> bool:
    """True when a vertex is found above some face's plane by a cheap, linear search: the
    corners of the faces stored next to each face (files keep neighbours close) and a few
    vertices spread over the index range against every face. Sound, not complete."""
    for shift in (1, -1):
        near = positions[np.roll(faces, shift, axis=0)]  # (F, 3, 3)
        if np.any(np.einsum("fci,fi->fc", near, n) - offsets[:, None] > tol):
            return True
    picks = np.unique(np.linspace(0, len(positions) - 1, samples).astype(np.int64))
    return not _brute_heights_ok(positions[picks], n, offsets, tol)


def _hull(positions: np.ndarray):
    """(hull triangles, outward unit facet normals), or None when the hull has no volume."""
    spatial = import_held("scipy.spatial")  # held: see `import_held`
    ConvexHull, QhullError = spatial.ConvexHull, spatial.QhullError

    if len(positions) < 4:
        return None
    try:  # without pre-merging first: twice as fast on dense spheres, all points on the hull
        hull = ConvexHull(positions, qhull_options="Qt Q0")
    except QhullError:
        try:
            hull = ConvexHull(positions)  # Qhull's defaults, merging nearly coplanar facets
        except QhullError:  # coplanar or collinear input (rank < 3)
            return None
    return hull.simplices, hull.equations[:, :3]


def _flat_is_convex(positions, n, offsets, tol) -> bool:
    """The rule on a point set with no volume: heights are bounded by the face normal's tilt
    out of the set's plane, so only faces whose bound exceeds `tol` need the exact test."""
    centre = positions.mean(axis=0)
    _, _, axes = np.linalg.svd(positions - centre, full_matrices=False)
    plane = axes[-1]  # a non-degenerate face needs three points, so there are three axes
    off = (positions - centre) @ plane
    spread = off.max() - off.min()
    radius = np.linalg.norm(positions - centre, axis=1).max()
    along = n @ plane
    tilt = np.sqrt(np.maximum(0.0, 1.0 - along**2))
    bound = np.abs(along) * spread + tilt * 2.0 * radius
    unsure = bound > tol
    if not unsure.any():
        return True
    return _brute_heights_ok(positions, n[unsure], offsets[unsure], tol)


def _climb_is_convex(positions, faces, simplices, normals, n, offsets, tol, max_steps=1000):
    """Hill-climb n . v over the hull's vertex graph for every face (rows of `faces`, the
    non-degenerate ones) at once; True when no vertex stands above any face's plane.

    A hull vertex no neighbour beats is the maximum over the hull (a linear function on a
    convex polytope has no other local maxima), hence over all vertices.
    """
    cKDTree = import_held("scipy.spatial").cKDTree

    a = simplices[:, [0, 1, 2]].ravel()
    b = simplices[:, [1, 2, 0]].ravel()
    source, target = np.concatenate([a, b]), np.concatenate([b, a])  # repeats are harmless
    order = np.argsort(source, kind="stable")
    edges = np.stack([source[order], target[order]], axis=1)  # (source, target) by source
    del a, b, source, target, order
    starts = np.searchsorted(edges[:, 0], np.arange(len(positions) + 1))
    degree = np.diff(starts)

    # Start at the face's own highest corner that is a hull vertex: on a convex mesh it is
    # already the maximum (one step confirms it). Faces with no corner on the hull start at
    # the best corner of the hull facet whose normal is nearest theirs (k-d tree).
    values = np.einsum("fci,fi->fc", positions[faces], n)
    values[degree[faces] == 0] = -np.inf
    best = np.argmax(values, axis=1)
    rows = np.arange(len(n))
    current, value = faces[rows, best], values[rows, best]
    lost = np.flatnonzero(~np.isfinite(value))
    if len(lost):
        _, facet = cKDTree(normals).query(n[lost], k=1)
        corners = simplices[facet]
        values = np.einsum("fci,fi->fc", positions[corners], n[lost])
        best = np.argmax(values, axis=1)
        current[lost] = corners[np.arange(len(lost)), best]
        value[lost] = values[np.arange(len(lost)), best]
    del values, rows, best
    active = np.arange(len(n))
    for _ in range(max_steps):
        if np.any(value[active] - offsets[active] > tol):
            return False  # a real vertex already stands above this face's plane
        cur = current[active]
        deg = degree[cur]
        segment = np.repeat(np.arange(len(active)), deg)
        first = np.cumsum(deg) - deg
        neighbour = edges[starts[cur][segment] + (np.arange(deg.sum()) - first[segment]), 1]
        vals = np.einsum("ei,ei->e", positions[neighbour], n[active[segment]])
        top = np.maximum.reduceat(vals, first)  # hull vertices have neighbours: deg > 0
        better = top > value[active]
        if not better.any():
            return True
        hit = vals == top[segment]
        faces_hit, pick = np.unique(segment[hit], return_index=True)
        step_to = np.empty(len(active), np.int64)
        step_to[faces_hit] = neighbour[hit][pick]
        moved = active[better]
        current[moved] = step_to[better]
        value[moved] = top[better]
        active = moved
    return _brute_heights_ok(positions, n[active], offsets[active], tol)
