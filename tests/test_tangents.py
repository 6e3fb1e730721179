"""Tangent frames: known answers, hard cases, MikkTSpace reference values and properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nmcompare.core.conventions import bitangent, uv_area_sign
from nmcompare.core.tangents import METHODS, compute_tangents, split_by_corner_tangents

Z = (0.0, 0.0, 1.0)


def assert_valid_frames(tangents, normals, faces):
    """The contract every output must meet: finite, unit, orthogonal to N, w = +-1."""
    assert tangents.dtype == np.float32
    assert tangents.shape == (len(faces), 3, 4)
    assert np.isfinite(tangents).all()
    t = tangents[..., :3].astype(np.float64)
    n = np.asarray(normals, np.float64)[faces]
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    assert np.abs(np.linalg.norm(t, axis=-1) - 1.0).max() < 1e-5
    assert np.abs(np.einsum("...i,...i", t, n)).max() < 1e-5
    assert np.isin(tangents[..., 3], (-1.0, 1.0)).all()


def quad(uv_mirror: bool = False):
    """Unit quad in the xy plane, u along +x (or -x when mirrored), v along +y."""
    p = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float64)
    n = np.tile(Z, (4, 1))
    uv = p[:, :2].copy()
    if uv_mirror:
        uv[:, 0] = 1.0 - uv[:, 0]
    return p, n, uv, np.array([[0, 1, 2], [0, 2, 3]])


def cube():
    """24-vertex cube; on each face u runs along U, v along V and the normal is U x V."""
    sides = [  # origin, U, V
        ((0, 0, 1), (1, 0, 0), (0, 1, 0)),
        ((0, 1, 0), (1, 0, 0), (0, -1, 0)),
        ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
        ((0, 0, 0), (0, 0, 1), (0, 1, 0)),
        ((0, 1, 0), (0, 0, 1), (1, 0, 0)),
        ((0, 0, 0), (1, 0, 0), (0, 0, 1)),
    ]
    p, n, uv, f, expect = [], [], [], [], []
    for k, (o, u, v) in enumerate(sides):
        o, u, v = (np.array(x, np.float64) for x in (o, u, v))
        p += [o, o + u, o + u + v, o + v]
        n += [np.cross(u, v)] * 4
        uv += [(0, 0), (1, 0), (1, 1), (0, 1)]
        f += [[4 * k, 4 * k + 1, 4 * k + 2], [4 * k, 4 * k + 2, 4 * k + 3]]
        expect += [u, u]
    return np.array(p), np.array(n), np.array(uv, np.float64), np.array(f), np.array(expect)


def mirror_seam(symmetric: bool):
    """Two unit quads meeting at x = 0 with u = |x|: a welded mirror seam (vertices 1, 4).

    Left faces (x < 0) are mirrored in UV. symmetric=True triangulates the right quad as the
    mirror image of the left one, so every seam vertex has as many faces on each side.
    """
    p = np.array([[-1, 0, 0], [0, 0, 0], [1, 0, 0], [-1, 1, 0], [0, 1, 0], [1, 1, 0]], float)
    n = np.tile(Z, (6, 1))
    uv = np.stack([np.abs(p[:, 0]), p[:, 1]], 1)
    left = [[0, 1, 4], [0, 4, 3]]
    right = [[1, 2, 4], [2, 5, 4]] if symmetric else [[1, 2, 5], [1, 5, 4]]
    return p, n, uv, np.array(left + right)


def grid(nx, ny, rng, *, quantize_uv=False, mirror=False):
    """A bumpy nx x ny grid with smooth-ish normals and jittered UVs (some may fold)."""
    xs, ys = np.meshgrid(np.linspace(-1, 1, nx + 1), np.linspace(-1, 1, ny + 1))
    x, y = xs.ravel(), ys.ravel()
    z = 0.3 * rng.standard_normal(x.size)
    p = np.stack([x, y, z], 1)
    n = np.stack([-0.3 * x, -0.3 * y, np.ones_like(x)], 1) + 0.2 * rng.standard_normal(p.shape)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    uv = 0.5 * p[:, :2] + 0.5 + 0.08 * rng.standard_normal((x.size, 2))
    if mirror:
        uv[:, 0] = np.abs(x) + 0.05 * rng.standard_normal(x.size)
    if quantize_uv:
        uv = np.round(uv * 4.0) / 4.0  # exact zero-area and collinear UV triangles
    idx = np.arange(x.size).reshape(ny + 1, nx + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    diag = rng.random(a.size) < 0.5
    f1 = np.where(diag[:, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    f2 = np.where(diag[:, None], np.stack([a, c, d], 1), np.stack([b, c, d], 1))
    return p, n, uv, np.concatenate([f1, f2])


# ------------------------------------------------------------------------- known answers


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("uv_mirror", [False, True])
def test_quad_known_frame(method, uv_mirror):
    p, n, uv, f = quad(uv_mirror)
    t = compute_tangents(p, n, uv, f, method)
    assert_valid_frames(t, n, f)
    sign = -1.0 if uv_mirror else 1.0
    np.testing.assert_allclose(t[..., :3], np.broadcast_to([sign, 0, 0], (2, 3, 3)), atol=1e-6)
    assert (t[..., 3] == sign).all()
    # Mirrored or not, v runs along +y, so the bitangent is (0, 1, 0).
    b = bitangent(n[f], t[..., :3], t[..., 3])
    np.testing.assert_allclose(b, np.broadcast_to([0, 1, 0], (2, 3, 3)), atol=1e-6)


@pytest.mark.parametrize("method", METHODS)
def test_cube_known_frames(method):
    p, n, uv, f, expect = cube()
    t = compute_tangents(p, n, uv, f, method)
    assert_valid_frames(t, n, f)
    np.testing.assert_allclose(t[..., :3], np.repeat(expect[:, None], 3, axis=1), atol=1e-6)
    assert (t[..., 3] == 1.0).all()


def test_matches_mikktspace_reference_values():
    """Output of mmikk/MikkTSpace (genTangSpaceDefault, compiled from the C source) on a
    bumpy 4x2 grid with a mirror line at x = 0; 6 decimals."""
    nx, ny = 4, 2
    xs, ys = np.meshgrid(np.linspace(-1, 1, nx + 1), np.linspace(0, 1, ny + 1))
    x, y = xs.ravel(), ys.ravel()
    p = np.stack([x, y, 0.25 * np.sin(2.0 * x + 1.0) * np.cos(3.0 * y)], 1)
    n = np.stack(
        [
            -0.5 * np.cos(2.0 * x + 1.0) * np.cos(3.0 * y),
            0.75 * np.sin(2.0 * x + 1.0) * np.sin(3.0 * y),
            np.ones_like(x),
        ],
        1,
    )
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    uv = np.stack([np.abs(x) + 0.1 * y * y, y + 0.05 * x * x], 1)
    p, n, uv = (a.astype(np.float32).astype(np.float64) for a in (p, n, uv))
    idx = np.arange(len(x)).reshape(ny + 1, nx + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    # fmt: off
    ref = np.array([
        [-0.962827, -0.072852, -0.260109, -1], [-0.893431, -0.047179, -0.446716, -1],
        [-0.998135, -0.049799, -0.035303, -1], [-0.893431, -0.047179, -0.446716, -1],
        [-0.96513, -0.023302, -0.260731, -1], [-0.998743, 0.031544, -0.038943, -1],
        [0.965074, -0.025689, 0.260716, 1], [0.977884, -0.048393, -0.203472, 1],
        [0.996974, -0.070315, 0.033159, 1], [0.977884, -0.048393, -0.203472, 1],
        [0.893997, -0.070286, -0.442525, 1], [0.997375, -0.06683, -0.027867, 1],
        [-0.9995, -0.014396, -0.028163, -1], [-0.998135, -0.049799, -0.035303, -1],
        [-0.895093, -0.049995, 0.443068, -1], [-0.998135, -0.049799, -0.035303, -1],
        [-0.998743, 0.031544, -0.038943, -1], [-0.965476, -0.018337, 0.259847, -1],
        [0.99959, -0.011401, 0.026279, 1], [0.996974, -0.070315, 0.033159, 1],
        [0.977623, -0.044311, 0.205646, 1], [0.996974, -0.070315, 0.033159, 1],
        [0.997375, -0.06683, -0.027867, 1], [0.895188, -0.072441, 0.439762, 1],
        [-0.962827, -0.072852, -0.260109, -1], [-0.998135, -0.049799, -0.035303, -1],
        [-0.9995, -0.014396, -0.028163, -1], [-0.893431, -0.047179, -0.446716, -1],
        [-0.998743, 0.031544, -0.038943, -1], [-0.998135, -0.049799, -0.035303, -1],
        [0.965074, -0.025689, 0.260716, 1], [0.996974, -0.070315, 0.033159, 1],
        [0.99959, -0.011401, 0.026279, 1], [0.977884, -0.048393, -0.203472, 1],
        [0.997375, -0.06683, -0.027867, 1], [0.996974, -0.070315, 0.033159, 1],
        [-0.9995, -0.014396, -0.028163, -1], [-0.895093, -0.049995, 0.443068, -1],
        [-0.965597, -0.060834, 0.252829, -1], [-0.998135, -0.049799, -0.035303, -1],
        [-0.965476, -0.018337, 0.259847, -1], [-0.895093, -0.049995, 0.443068, -1],
        [0.99959, -0.011401, 0.026279, 1], [0.977623, -0.044311, 0.205646, 1],
        [0.966033, -0.046288, -0.254241, 1], [0.996974, -0.070315, 0.033159, 1],
        [0.895188, -0.072441, 0.439762, 1], [0.977623, -0.044311, 0.205646, 1],
    ]).reshape(-1, 3, 4)
    # fmt: on
    t = compute_tangents(p, n, uv, f, "mikktspace")
    assert_valid_frames(t, n, f)
    np.testing.assert_allclose(t[..., :3], ref[..., :3], atol=2e-6)
    np.testing.assert_array_equal(t[..., 3], ref[..., 3])


def off_pole_uv_fan():
    """The six triangles round vertex (1, 0, 0) of a 12 x 24 latitude-longitude sphere
    about z, with UVs spherical about x (u = atan2(z, y), v = acos(x)): the UV pole sits on
    that vertex, off the mesh's poles. Triangles facing each other across it are exact
    mirror images in y and z, so after projection on N = (1, 0, 0) their vOs are exactly
    opposite. Unwelded corners (18 vertices); u unwrapped per face, the pole at u = 0.5."""
    c, s = np.cos(np.pi / 12), np.sin(np.pi / 12)
    pole = [1.0, 0.0, 0.0]
    down, up, east, west = [c, 0, -s], [c, 0, s], [c, s, 0], [c, -s, 0]
    down_east, up_west = [c * c, c * s, -s], [c * c, -c * s, s]
    tris = [
        [pole, down, down_east],
        [pole, down_east, east],
        [west, down, pole],
        [up, pole, east],
        [up_west, west, pole],
        [up_west, pole, up],
    ]
    p = np.array(tris, np.float64).reshape(-1, 3)
    u = (np.arctan2(p[:, 2], p[:, 1]) / (2 * np.pi) + 0.5).reshape(-1, 3)
    on_pole = (p[:, 1] == 0) & (p[:, 2] == 0)
    u[on_pole.reshape(-1, 3)] = 0.5
    wrap = (u.max(axis=1) - u.min(axis=1) > 0.5)[:, None] & (u < 0.5)
    u = np.where(wrap, u + 1.0, u).ravel()
    uv = np.stack([u, np.arccos(np.clip(p[:, 0], -1, 1)) / np.pi], 1)
    p, uv = (a.astype(np.float32).astype(np.float64) for a in (p, uv))
    return p, p.copy(), uv, np.arange(18).reshape(6, 3)


def folded_strip():
    """A bumpy 4 x 1 strip, x in [-1, 1], whose x > 0 half is folded back onto x < 0
    (positions (-|x|, y, z(|x|))) while u keeps running along x. The third quad is
    triangulated as the mirror image of the second, so at the crease their triangles have
    exactly opposite vOs; the fourth quad is not, so nothing cancels completely."""
    xs = np.linspace(-1, 1, 5)
    x, y = np.tile(xs, 2), np.repeat([0.0, 1.0], 5)
    col = np.abs(np.tile(np.arange(5), 2) - 2)  # 2, 1, 0, 1, 2: distance from the crease
    row = np.repeat([0, 1], 5)
    z = np.array([[0.287, -0.923, 0.548], [0.116, 0.395, 0.021]])[row, col]
    nx = np.array([[-0.103, 0.006, 0.365], [0.144, -0.049, -0.071]])[row, col]
    ny = np.array([[0.336, -0.361, -0.074], [0.307, 0.389, 0.083]])[row, col]
    p = np.stack([-np.abs(x), y, z], 1)
    n = np.stack([nx, ny, np.ones_like(x)], 1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    uv = np.stack([(x + 1) / 2, y + 0.1 * x * x], 1)
    a, b, c, d = np.arange(4), np.arange(1, 5), np.arange(6, 10), np.arange(5, 9)
    f = [[a[i], b[i], c[i]] for i in range(4)] + [[a[i], c[i], d[i]] for i in range(4)]
    f[2], f[6] = [a[2], b[2], d[2]], [b[2], c[2], d[2]]  # quad 2 mirrors quad 1
    p, n, uv = (v.astype(np.float32).astype(np.float64) for v in (p, n, uv))
    return p, n, uv, np.array(f)


# Output of mmikk/MikkTSpace's genTangSpaceDefault (180 degree threshold), compiled from the
# C source outside this repository with BuildNeighborsFast's last run of edges sorted (the
# unfixed build gives the same values here), fed the float32 arrays these helpers return;
# 6 decimals. In both meshes some corners of one group have exactly opposite projected vOs
# (float32 dot <= -1), which MikkTSpace's subgroups keep apart: averaging them anyway
# (nmcompare before it formed subgroups) was off by 22.8 to 157.2 degrees on the fan and
# by 10.3 to 169.7 degrees on the strip.
# fmt: off
OFF_POLE_UV_FAN_REF = [
        [0, 0.921863, 0.387516, -1], [0.093262, 0.932822, 0.34806, -1],
        [0.002931, 0.713951, 0.700189, -1], [0, 0.402825, 0.915277, -1],
        [0.002931, 0.713951, 0.700189, -1], [-0.004234, 0.0158, 0.999866, -1],
        [-0.004234, -0.0158, -0.999866, -1], [-0.179814, 0.719254, -0.671074, -1],
        [0, 0.707107, -0.707107, -1], [0.00257, -0.999951, -0.009591, -1],
        [0, -0.707107, 0.707107, -1], [-0.004234, 0.0158, 0.999866, -1],
        [0.002931, -0.713951, -0.700189, -1], [-0.004234, -0.0158, -0.999866, -1],
        [0, -0.402825, -0.915277, -1], [0.002931, -0.713951, -0.700189, -1],
        [0, -0.921863, -0.387516, -1], [0.00257, -0.999951, -0.009591, -1],
]
FOLDED_STRIP_REF = [
        [0.939212, 0.056791, -0.33861, 1], [0.990245, -0.129053, -0.05253, 1],
        [0.986335, 0.164024, -0.015475, 1], [0.990245, -0.129053, -0.05253, 1],
        [0.856738, -0.455778, 0.241386, 1], [0.708001, -0.697256, 0.112105, 1],
        [-0.856738, 0.455778, -0.241386, 1], [-0.991975, -0.120708, -0.037624, 1],
        [-0.708001, 0.697256, -0.112105, 1], [-0.991975, -0.120708, -0.037624, 1],
        [-0.939034, 0.01181, 0.343621, 1], [-0.9821, -0.180221, -0.054771, 1],
        [0.939212, 0.056791, -0.33861, 1], [0.986335, 0.164024, -0.015475, 1],
        [0.993485, 0.095206, 0.062635, 1], [0.990245, -0.129053, -0.05253, 1],
        [0.974548, 0.132328, -0.18096, 1], [0.986335, 0.164024, -0.015475, 1],
        [-0.991975, -0.120708, -0.037624, 1], [-0.998439, -0.046604, -0.030795, 1],
        [-0.974548, -0.132328, 0.18096, 1], [-0.991975, -0.120708, -0.037624, 1],
        [-0.9821, -0.180221, -0.054771, 1], [-0.998439, -0.046604, -0.030795, 1],
]
# fmt: on


@pytest.mark.parametrize(
    "mesh, ref",
    [(off_pole_uv_fan, OFF_POLE_UV_FAN_REF), (folded_strip, FOLDED_STRIP_REF)],
    ids=["off_pole_uv_fan", "folded_strip"],
)
def test_matches_mikktspace_where_tangents_are_exactly_opposite(mesh, ref):
    p, n, uv, f = mesh()
    ref = np.array(ref).reshape(-1, 3, 4)
    t = compute_tangents(p, n, uv, f, "mikktspace")
    assert_valid_frames(t, n, f)
    np.testing.assert_allclose(t[..., :3], ref[..., :3], atol=2e-6)
    np.testing.assert_array_equal(t[..., 3], ref[..., 3])


# ---------------------------------------------------------------------------- hard cases


@pytest.mark.parametrize("symmetric", [False, True])
def test_mirror_seam_mikktspace_splits(symmetric):
    """Seam vertices 1 and 4 are welded but each side keeps its own frame and w."""
    p, n, uv, f = mirror_seam(symmetric)
    t = compute_tangents(p, n, uv, f, "mikktspace")
    assert_valid_frames(t, n, f)
    np.testing.assert_allclose(t[:2, :, :3], np.broadcast_to([-1, 0, 0], (2, 3, 3)), atol=1e-6)
    np.testing.assert_allclose(t[2:, :, :3], np.broadcast_to([1, 0, 0], (2, 3, 3)), atol=1e-6)
    assert (t[:2, :, 3] == -1).all() and (t[2:, :, 3] == 1).all()
    b = bitangent(n[f], t[..., :3], t[..., 3])
    np.testing.assert_allclose(b, np.broadcast_to([0, 1, 0], (4, 3, 3)), atol=1e-6)
    _, _, _, tan, _ = split_by_corner_tangents(p, n, uv, f, t)
    assert len(tan) == 8  # the two seam vertices doubled, nothing else


def test_mirror_seam_vertex_method_one_side_wins():
    """Vertex method on a welded seam: each seam vertex takes the side with more faces.

    Vertex 1 has 2 right faces and 1 left: frame (+x, +1). Vertex 4 has 2 left faces and 1
    right: (-x, -1). So the left face (0, 1, 4) has the wrong frame at vertex 1 and the
    right face (1, 5, 4) the wrong one at vertex 4.
    """
    p, n, uv, f = mirror_seam(symmetric=False)
    t = compute_tangents(p, n, uv, f, "vertex")
    assert_valid_frames(t, n, f)
    per_vertex = {int(f[i, j]): t[i, j] for i, j in np.ndindex(f.shape)}
    np.testing.assert_allclose(per_vertex[1], [1, 0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(per_vertex[4], [-1, 0, 0, -1], atol=1e-6)
    np.testing.assert_allclose(t[0, 1], [1, 0, 0, 1], atol=1e-6)  # left face, wrong w


def test_mirror_seam_vertex_method_symmetric_cancels_to_fallback():
    """With as many faces on each side, dp/du cancels exactly at the seam: fallback frame
    (the axis least aligned with N = +z is x), w = +1, even in the mirrored faces."""
    p, n, uv, f = mirror_seam(symmetric=True)
    t = compute_tangents(p, n, uv, f, "vertex")
    assert_valid_frames(t, n, f)
    seam = np.isin(f, [1, 4])
    np.testing.assert_allclose(t[seam], np.broadcast_to([1, 0, 0, 1], (seam.sum(), 4)), atol=1e-6)
    np.testing.assert_allclose(t[0, 0], [-1, 0, 0, -1], atol=1e-6)  # off the seam: correct


def strip_with_zero_uv_face():
    """2x1 quads in the xy plane, u along +y and v along -x (a rotation: w = +1), so the
    true tangent (0, 1, 0) differs from the fallback (1, 0, 0). Face 2 = (1, 2, 5) has zero
    UV area: vertex 2 gets vertex 1's UV."""
    p = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0]], float)
    n = np.tile(Z, (6, 1))
    uv = np.stack([p[:, 1] / 2, 1 - p[:, 0] / 2], 1)
    uv[2] = uv[1]
    return p, n, uv, np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]])


@pytest.mark.parametrize("variant", ["equal", "collinear", "rounded"])
def test_zero_uv_area_face(variant):
    """Face 2's UVs: two equal, three exactly collinear, or collinear up to rounding (the
    computed area is 1.4e-17, not 0: still treated as zero, relative to the edge lengths)."""
    p, n, uv, f = strip_with_zero_uv_face()
    if variant == "collinear":
        uv[2] = 2 * uv[1] - uv[5]
        assert uv_area_sign(*uv[f[2]]) == 0
    elif variant == "rounded":
        uv[2] = uv[1] + 0.3 * (uv[5] - uv[1])
        assert uv_area_sign(*uv[f[2]]) != 0
    true_t, fallback = [0, 1, 0, 1], [1, 0, 0, 1]
    t = {m: compute_tangents(p, n, uv, f, m) for m in METHODS}
    for m in METHODS:
        assert_valid_frames(t[m], n, f)
        for face in (0, 1, 3):  # the good faces keep the true frame everywhere
            np.testing.assert_allclose(t[m][face], np.broadcast_to(true_t, (3, 4)), atol=1e-6)
    # face: the whole zero-area face falls back.
    np.testing.assert_allclose(t["face"][2], np.broadcast_to(fallback, (3, 4)), atol=1e-6)
    # mikktspace: corners shared with good faces (vertices 1, 5) join their group; vertex 2
    # is in no group with a good face and falls back. The vertex method does the same
    # because the zero-area face adds nothing to the sums.
    for m in ("mikktspace", "vertex"):
        np.testing.assert_allclose(t[m][2, [0, 2]], np.broadcast_to(true_t, (2, 4)), atol=1e-6)
        np.testing.assert_allclose(t[m][2, 1], fallback, atol=1e-6)


def test_zero_area_triangles():
    """A triangle (3, 4, 6) whose vertex 6 sits exactly on vertex 4 (own UV) and a needle
    (0, 1, 7) with three collinear positions."""
    p, n, uv, f = strip_with_zero_uv_face()
    uv[2] = [0.0, 0.0]  # make face 2 healthy again
    p = np.vstack([p, p[4], [0.5, 0, 0]])
    n = np.vstack([n, Z, Z])
    uv = np.vstack([uv, [0.9, 0.9], [0.3, 0.2]])
    f = np.vstack([f, [3, 4, 6], [0, 1, 7]])
    for m in METHODS:
        assert_valid_frames(compute_tangents(p, n, uv, f, m), n, f)
    t = compute_tangents(p, n, uv, f, "mikktspace")
    # Degenerate (two identical positions): corners copy the first healthy corner at the
    # same welded vertex; vertex 6 has none and falls back.
    np.testing.assert_array_equal(t[4, 0], t[1, 2])  # vertex 3
    np.testing.assert_array_equal(t[4, 1], t[0, 2])  # vertex 4
    np.testing.assert_allclose(t[4, 2], [1, 0, 0, 1], atol=1e-6)
    # Collinear but distinct positions are not degenerate to MikkTSpace: the needle's
    # tangent lies along its line (+-x), here against u's direction on the line.
    d1, d2 = uv[1] - uv[0], uv[7] - uv[0]
    along = np.sign(d2[1] * 1.0 - d1[1] * 0.5) * np.sign(d1[0] * d2[1] - d2[0] * d1[1])
    np.testing.assert_allclose(t[5, 2, :3], [along, 0, 0], atol=1e-6)


@pytest.mark.parametrize("method", METHODS)
def test_tangent_parallel_to_normal(method):
    """Normals along +x, dp/du along +x: nothing is left after projection. Fallback: the
    axis least aligned with N is y, w = +1."""
    p, _, uv, f = quad()
    n = np.tile([1.0, 0.0, 0.0], (4, 1))
    t = compute_tangents(p, n, uv, f, method)
    assert_valid_frames(t, n, f)
    np.testing.assert_allclose(t, np.broadcast_to([0, 1, 0, 1], (2, 3, 4)), atol=1e-6)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("scale", [1e-4, 1e4, 1e-170, 1e170])
def test_scale_invariance(method, scale):
    p, n, uv, f = grid(6, 5, np.random.default_rng(3), mirror=True)
    ref = compute_tangents(p, n, uv, f, method)
    t = compute_tangents(p * scale, n, uv, f, method)
    assert_valid_frames(t, n, f)
    np.testing.assert_allclose(t[..., :3], ref[..., :3], atol=1e-5)
    np.testing.assert_array_equal(t[..., 3], ref[..., 3])


def test_zero_normal_is_tolerated():
    p, n, uv, f = quad()
    n[2] = 0.0
    for m in METHODS:
        t = compute_tangents(p, n, uv, f, m)
        assert np.isfinite(t).all()
        np.testing.assert_allclose(np.linalg.norm(t[..., :3], axis=-1), 1.0, atol=1e-6)


# ---------------------------------------------------------------------------- validation


@pytest.mark.parametrize("array", ["positions", "normals", "uvs"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_names_first_bad_vertex(array, bad):
    p, n, uv, f = grid(5, 4, np.random.default_rng(0))
    arrays = {"positions": p, "normals": n, "uvs": uv}
    arrays[array][17, 1] = bad
    arrays[array][23, 0] = bad
    for m in METHODS:
        with pytest.raises(ValueError, match=rf"^{array}\[17\] is not finite$"):
            compute_tangents(p, n, uv, f, m)


def test_bad_shapes_and_indices():
    p, n, uv, f = quad()
    with pytest.raises(ValueError, match=r"positions must have shape \(V, 3\)"):
        compute_tangents(p[:, :2], n, uv, f)
    with pytest.raises(ValueError, match=r"uvs must have shape \(V, 2\)"):
        compute_tangents(p, n, p, f)
    with pytest.raises(ValueError, match="same length"):
        compute_tangents(p, n[:3], uv, f)
    with pytest.raises(ValueError, match=r"faces must have shape \(F, 3\)"):
        compute_tangents(p, n, uv, f.ravel())
    with pytest.raises(ValueError, match="integer"):
        compute_tangents(p, n, uv, f.astype(float))
    with pytest.raises(ValueError, match=r"faces\[1\] = \[0, 2, 4\] indexes outside"):
        compute_tangents(p, n, uv, np.array([[0, 1, 2], [0, 2, 4]]))
    with pytest.raises(ValueError, match="outside"):
        compute_tangents(p, n, uv, np.array([[0, -1, 2]]))
    with pytest.raises(ValueError, match="unknown tangent method"):
        compute_tangents(p, n, uv, f, "lengyel")
    assert compute_tangents(p, n, uv, np.zeros((0, 3), int)).shape == (0, 3, 4)


# ----------------------------------------------------------------------------- properties

meshes = st.tuples(
    st.integers(1, 4),
    st.integers(1, 4),
    st.integers(0, 2**32 - 1),
    st.booleans(),
    st.booleans(),
)


def make_mesh(args):
    nx, ny, seed, quantize, mirror = args
    return grid(nx, ny, np.random.default_rng(seed), quantize_uv=quantize, mirror=mirror)


@settings(max_examples=50, deadline=None)
@given(meshes)
def test_property_orthonormal_and_handedness(args):
    p, n, uv, f = make_mesh(args)
    sign = uv_area_sign(uv[f[:, 0]], uv[f[:, 1]], uv[f[:, 2]])
    d1, d2 = uv[f[:, 1]] - uv[f[:, 0]], uv[f[:, 2]] - uv[f[:, 0]]
    area = np.abs(d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1])
    healthy = area > 1e-6 * np.linalg.norm(d1, axis=1) * np.linalg.norm(d2, axis=1)
    for m in METHODS:
        t = compute_tangents(p, n, uv, f, m)
        assert_valid_frames(t, n, f)
        if m != "vertex":
            np.testing.assert_array_equal(t[healthy, :, 3], np.repeat(sign[healthy, None], 3, 1))


@settings(max_examples=50, deadline=None)
@given(meshes, st.integers(0, 2**32 - 1))
def test_property_mikktspace_independent_of_order(args, seed):
    """Permuting faces, relabelling vertices and rotating each face's corners changes
    nothing, corner by corner (zero-UV-area faces included when UVs are quantised)."""
    p, n, uv, f = make_mesh(args)
    ref = compute_tangents(p, n, uv, f)
    rng = np.random.default_rng(seed)
    fo = rng.permutation(len(f))
    vo = rng.permutation(len(p))  # new vertex k is old vertex vo[k]
    inv = np.argsort(vo)
    rot = rng.integers(0, 3, len(f))
    cols = (np.arange(3)[None, :] + rot[fo, None]) % 3  # corner j of new face = old rot+j
    f2 = inv[np.take_along_axis(f[fo], cols, axis=1)]
    t = compute_tangents(p[vo], n[vo], uv[vo], f2)
    expect = np.take_along_axis(ref[fo], cols[..., None], axis=1)
    np.testing.assert_allclose(t[..., :3], expect[..., :3], atol=1e-5)
    np.testing.assert_array_equal(t[..., 3], expect[..., 3])


# --------------------------------------------------------------------- split_by_corner_...


@settings(max_examples=30, deadline=None)
@given(meshes, st.sampled_from(METHODS))
def test_property_split_round_trip(args, method):
    p, n, uv, f = make_mesh(args)
    t = compute_tangents(p, n, uv, f, method)
    p2, n2, uv2, tan, f2 = split_by_corner_tangents(p, n, uv, f, t)
    assert f2.dtype == np.uint32 and tan.dtype == np.float32 and f2.shape == f.shape
    np.testing.assert_array_equal(tan[f2], t)
    np.testing.assert_array_equal(p2[f2], p[f])
    np.testing.assert_array_equal(n2[f2], n[f])
    np.testing.assert_array_equal(uv2[f2], uv[f])
    # No more vertices than distinct (vertex, tangent) pairs; vertex method never splits.
    distinct = {
        (int(v), tuple(x)) for v, x in zip(f.ravel(), t.reshape(-1, 4).tolist(), strict=True)
    }
    assert len(tan) == len(distinct)
    if method == "vertex":
        assert len(tan) == len(np.unique(f))


def test_split_cube_only_where_needed():
    """24-vertex cube: the two triangles of each side agree, so nothing splits. Warp the
    UVs of one side so its triangles disagree: exactly its two diagonal vertices split."""
    p, n, uv, f, _ = cube()
    t = compute_tangents(p, n, uv, f, "face")
    p2, _, _, tan, _ = split_by_corner_tangents(p, n, uv, f, t)
    assert len(p2) == 24
    uv[3] = (0.0, 0.7)  # side 0, corner o + V: used by triangle (0, 2, 3) only
    t = compute_tangents(p, n, uv, f, "face")
    assert not np.allclose(t[0, 0], t[1, 0])  # the two triangles of side 0 now differ
    p2, _, _, tan, f2 = split_by_corner_tangents(p, n, uv, f, t)
    assert len(p2) == 26  # vertices 0 and 2 (the shared diagonal) doubled
    np.testing.assert_array_equal(tan[f2], t)


def test_split_by_w_only_and_signed_zero():
    p, n, uv, f = quad()
    t = np.zeros((2, 3, 4), np.float32)
    t[..., 0] = 1.0
    t[..., 3] = 1.0
    t[1, 1, 3] = -1.0  # vertex 2 in face 1: same xyz, other w -> split
    t[1, 0, 1] = -0.0  # vertex 0 in face 1: -0.0 equals 0.0 -> no split
    _, _, _, tan, f2 = split_by_corner_tangents(p, n, uv, f, t)
    assert len(tan) == 5
    np.testing.assert_array_equal(tan[f2], t)
    with pytest.raises(ValueError, match="corner_tangents must have shape"):
        split_by_corner_tangents(p, n, uv, f, t[:1])


def zero_uv_fan(k=100):
    """A cone of k faces round one apex, all of zero UV area but face 0 (mirrored)."""
    ang = np.linspace(0, 2 * np.pi, k, endpoint=False)
    p = np.vstack([[0, 0, 1], np.stack([np.cos(ang), np.sin(ang), np.zeros(k)], 1)])
    n = p.copy()
    n[1:, 2] = 1.0
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    uv = np.zeros((k + 1, 2))
    uv[1], uv[2] = (0, 1), (1, 0)
    f = np.stack([np.zeros(k, int), 1 + np.arange(k), 1 + (np.arange(k) + 1) % k], 1)
    return p, n, uv, f


def test_high_valence_fan_of_zero_uv_faces():
    """A cone of 100 faces round one apex, all of zero UV area but face 0 (mirrored). The
    zero-area faces adopt face 0's orientation round the whole ring (past the 32 breadth-
    first layers, the rest of the region takes it at once), so all 100 apex corners form
    one group with face 0's frame and w = -1; corners elsewhere fall back."""
    k = 100
    p, n, uv, f = zero_uv_fan(k)
    assert (
        uv_area_sign(*uv[f[0]]) == -1 and (uv_area_sign(*uv[f[1:]].transpose(1, 0, 2)) == 0).all()
    )
    t = compute_tangents(p, n, uv, f, "mikktspace")
    assert_valid_frames(t, n, f)
    apex = compute_tangents(p, n, uv, f[:1], "face")[0, 0]
    assert apex[3] == -1
    np.testing.assert_allclose(t[:, 0], np.broadcast_to(apex, (k, 4)), atol=1e-6)
    # Ring vertices 3..k-1 touch no good face: fallback, w = +1.
    assert (t[2:-1, 1:, 3] == 1).all()


def test_vertex_method_handedness_does_not_depend_on_face_order_at_a_welded_seam():
    """Review regression: on a welded mirror seam the summed bitangent cancels to rounding
    noise; its sign must not decide w (nor depend on face order)."""
    import trimesh

    sphere = trimesh.creation.icosphere(3)
    p = np.asarray(sphere.vertices, float)
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    f = np.asarray(sphere.faces)
    uv = np.stack([np.abs(p[:, 0]) * 0.5 + 0.5 * (p[:, 1] > 0), p[:, 2] * 0.5 + 0.5], 1)
    order = np.random.default_rng(7).permutation(len(f))
    a = compute_tangents(p, n, uv, f, "vertex")
    b = compute_tangents(p, n, uv, f[order], "vertex")[np.argsort(order)]
    assert np.abs(a - b).max() <= 1e-5
