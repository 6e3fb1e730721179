"""The camera ray's first hit on a lone closed convex polytope, found without a BVH.

A closed convex polytope is the intersection of the half-spaces behind its face planes,
so a ray o + t d is inside it for t_in <= t <= t_out, where t_in is the largest t at which
it crosses a plane inward (n . d < 0) and t_out the smallest at which it crosses one
outward (Kay and Kajiya's slabs, generalised to any planes: Haines, "Fast Ray-Convex
Polyhedron Intersection", Graphics Gems II). The ray hits the entry plane at t_in when
t_in > 0, or, starting inside, the exit plane at t_out; the triangle is the one of that
plane which holds the point. Per ray that is one test per distinct plane and one
barycentric test per triangle, unrolled into the kernel with the planes as constants: no
traversal and no gather. Up to `TEST_LIMIT` tests it is faster than Mitsuba's Embree
call (`benchmarks/bench_plan.py --first-hit`: a cube, 18 tests, 1.55x; a hexagonal prism,
28, 1.67x; an icosahedron, 40, 1.11x; a hull of 28 triangles, 56, 0.68x); above it the
caller keeps Embree.

The hit goes to the mesh's own `compute_surface_interaction`, so the surface interaction
(position from the barycentrics, frames, UVs, attributes) is Mitsuba's. Barycentrics
follow Mitsuba's convention: prim_uv = (b1, b2) with p = (1 - b1 - b2) p0 + b1 p1 + b2 p2.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

TEST_LIMIT = 32
"""Most plane tests + triangle tests per ray for the analytic first hit (see above)."""
PLANE_TOLERANCE = 1e-6
"""Triangles lie on one plane when their unit normals and offsets (over the mesh's extent)
differ by less than this: the tolerance `meshes.is_convex` accepts."""


@dataclass(frozen=True)
class Polytope:
    """The face planes of a closed convex mesh and, per plane, its triangles."""

    normals: np.ndarray  # (P, 3) float64, unit, outward
    offsets: np.ndarray  # (P,) float64: n . x = offset on the plane
    triangles: tuple[tuple[int, ...], ...]  # per plane: indices into the mesh's faces
    origins: np.ndarray  # (F, 3): each face's corner p0
    duals: np.ndarray  # (F, 2, 3): b1 = dual_1 . (x - p0), b2 = dual_2 . (x - p0)

    @property
    def triangle_count(self) -> int:
        return sum(len(t) for t in self.triangles)

    def describe(self) -> str:
        p, t = len(self.normals), self.triangle_count
        return f"{p} face plane{'s' * (p != 1)}, {t} triangle{'s' * (t != 1)}"


def _open_edges(positions: np.ndarray, faces: np.ndarray, tol: float) -> int:
    """Directed edges (between welded positions, split where another corner lies on them,
    so a T-junction matches) not matched by exactly one reverse edge: 0 for a closed,
    consistently wound surface. Bounded work: only called for <= TEST_LIMIT faces."""
    points, weld = np.unique(positions, axis=0, return_inverse=True)
    corners = weld.reshape(-1)[faces]
    pieces = []
    for a, b in np.stack([corners, np.roll(corners, -1, axis=1)], -1).reshape(-1, 2):
        if a == b:
            continue  # a collapsed corner has no edge
        d = points[b] - points[a]
        r = points - points[a]
        s = r @ d / (d @ d)
        off = np.linalg.norm(r - s[:, None] * d, axis=1)
        inner = np.flatnonzero((off <= tol) & (s > 0) & (s < 1))
        chain = [a, *inner[np.argsort(s[inner])], b]
        pieces.extend(itertools.pairwise(chain))
    edges = np.array(pieces, dtype=np.int64).reshape(-1, 2)
    count = np.unique(edges, axis=0, return_counts=True)[1]
    if np.any(count != 1):
        return int(np.sum(count != 1))
    keys = edges[:, 0] * len(points) + edges[:, 1]
    reverse = edges[:, 1] * len(points) + edges[:, 0]
    return len(np.setxor1d(keys, reverse))


def polytope(
    positions: np.ndarray, faces: np.ndarray, limit: int = TEST_LIMIT
) -> tuple[Polytope | None, str]:
    """(the polytope, why) of a mesh already known to be convex (`meshes.is_convex`), or
    (None, why not). `positions` should be what Mitsuba intersects (float32 values)."""
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) > limit:  # each triangle is a test: no need to look further
        return None, f"{len(faces)} triangles: more tests per ray than the limit of {limit}"
    positions = np.asarray(positions, dtype=np.float64)
    extent = float(np.ptp(positions, axis=0).max()) if len(positions) else 0.0
    extent = extent or 1.0
    open_edges = _open_edges(positions, faces, PLANE_TOLERANCE * extent)
    if open_edges:
        return None, f"not a closed surface ({open_edges} unmatched edges): a ray can enter it"
    p = positions[faces]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    n = np.cross(e1, e2)
    length = np.linalg.norm(n, axis=1)
    keep = np.flatnonzero(length > 1e-12 * extent * extent)  # a face of no area is never hit
    if len(keep) < 4:
        return None, "fewer than 4 faces with area: no volume"
    unit = n[keep] / length[keep, None]
    offset = np.einsum("fi,fi->f", unit, p[keep, 0])
    # Group coplanar faces: pairwise, as F <= limit (bounded work).
    close = (np.abs(unit[:, None] - unit[None]).max(axis=2) < PLANE_TOLERANCE) & (
        np.abs(offset[:, None] - offset[None]) < PLANE_TOLERANCE * extent
    )
    group = np.full(len(keep), -1)
    for i in range(len(keep)):
        if group[i] < 0:
            group[close[i] & (group < 0)] = group.max() + 1
    planes = [np.flatnonzero(group == g) for g in range(group.max() + 1)]
    if len(planes) + len(keep) > limit:
        return None, (
            f"{len(planes)} planes + {len(keep)} triangles: more tests per ray than the "
            f"limit of {limit}"
        )
    # Dual basis of each face's edges: b1 = d1 . (x - p0), b2 = d2 . (x - p0) for x in
    # its plane (the inverse of the 2x2 Gram matrix applied to the edges).
    gram = np.stack(
        [
            np.stack([np.einsum("fi,fi->f", e1, e1), np.einsum("fi,fi->f", e1, e2)], -1),
            np.stack([np.einsum("fi,fi->f", e1, e2), np.einsum("fi,fi->f", e2, e2)], -1),
        ],
        -2,
    )
    duals = np.zeros((len(faces), 2, 3))
    inverse = np.linalg.inv(gram[keep])
    duals[keep] = np.einsum("fab,fbi->fai", inverse, np.stack([e1[keep], e2[keep]], 1))
    return (
        Polytope(
            normals=np.stack([unit[g[0]] for g in planes]),
            offsets=np.array([offset[g].mean() for g in planes]),
            triangles=tuple(tuple(int(keep[i]) for i in g) for g in planes),
            origins=p[:, 0].copy(),
            duals=duals,
        ),
        "a closed convex mesh",
    )


def preliminary_intersection(mi, shape_ptr, polytope: Polytope, ray, active):
    """Mitsuba's `PreliminaryIntersection3f` of `ray` with the polytope (see the module):
    valid, t, prim_index, prim_uv and shape set, as `scene.ray_intersect_preliminary` sets
    them for this one shape."""
    import drjit as dr

    def const(v):
        return mi.ScalarVector3f(*(float(x) for x in v))

    t_in, t_out = mi.Float(-dr.inf), mi.Float(ray.maxt)
    plane_in, plane_out = mi.UInt32(0), mi.UInt32(0)
    outside = mi.Bool(False)  # parallel to a plane and behind it: never inside
    for k, (normal, offset) in enumerate(zip(polytope.normals, polytope.offsets, strict=True)):
        speed = dr.dot(const(normal), ray.d)
        height = float(offset) - dr.dot(const(normal), ray.o)  # > 0: o behind the plane
        t = height / speed
        entering = (speed < 0) & (t > t_in)
        t_in, plane_in = dr.select(entering, t, t_in), dr.select(entering, k, plane_in)
        leaving = (speed > 0) & (t < t_out)
        t_out, plane_out = dr.select(leaving, t, t_out), dr.select(leaving, k, plane_out)
        outside |= (speed == 0) & (height < 0)
    starts_outside = t_in > 0
    t = dr.select(starts_outside, t_in, t_out)
    plane = dr.select(starts_outside, plane_in, plane_out)
    valid = active & ~outside & (t_in <= t_out) & (t_out > 0) & (t < ray.maxt)
    x = dr.fma(ray.d, t, ray.o)
    # The plane's triangle that holds x: the largest smallest barycentric (at a shared
    # edge or rounding's gap either neighbour is right; never a triangle far from x).
    best, prim, b1, b2 = mi.Float(-dr.inf), mi.UInt32(0), mi.Float(0), mi.Float(0)
    for k, members in enumerate(polytope.triangles):
        on_plane = plane == k
        for f in members:
            r = x - const(polytope.origins[f])
            u = dr.dot(const(polytope.duals[f, 0]), r)
            v = dr.dot(const(polytope.duals[f, 1]), r)
            score = dr.minimum(dr.minimum(u, v), 1.0 - u - v)
            take = on_plane & (score > best) if len(members) > 1 else on_plane
            best = dr.select(take, score, best)
            prim, b1, b2 = dr.select(take, f, prim), dr.select(take, u, b1), dr.select(take, v, b2)
    pi = dr.zeros(mi.PreliminaryIntersection3f, dr.width(valid))
    pi.valid = valid  # Mitsuba 3.9 reads this field, not t: unset, no hit is computed
    pi.t = dr.select(valid, t, dr.inf)
    pi.prim_index = prim
    pi.prim_uv = mi.Point2f(b1, b2)
    pi.shape = dr.select(valid, shape_ptr, dr.zeros(mi.ShapePtr))
    return pi


def ray_intersect(mi, shape, polytope: Polytope, ray, active):
    """The surface interaction `scene.ray_intersect(ray, RayFlags.All)` gives for a scene
    whose only shape is `shape`, the mesh `polytope` was made from."""
    pi = preliminary_intersection(mi, mi.ShapePtr(shape), polytope, ray, active)
    return pi.compute_surface_interaction(ray, mi.RayFlags.All, pi.valid)
