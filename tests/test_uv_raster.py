"""Texture-space rasterization: every covered texel centre of every island, the right face
and barycentrics, the lab's TBN normal there, and a sample on every triangle."""

from __future__ import annotations

import numpy as np
import pytest

import nmcompare  # noqa: F401  (sets up the LLVM path before anything imports drjit)
from nmcompare.checks import uv_raster
from nmcompare.checks.raster import RasterObject
from nmcompare.checks.uv_raster import corner_points, rasterize_uv


def jittered_panel(seed: int, n: int = 6, lo: float = 0.1, hi: float = 0.9, mirror=False):
    """(positions, normals, uvs, tangents, faces) of an n x n grid of jittered quads in UV,
    lifted to a bumpy surface; tangents random (unit, not orthogonal to N) with w = +-1."""
    rng = np.random.default_rng(seed)
    g = np.linspace(lo, hi, n + 1)
    uu, vv = (a.ravel() for a in np.meshgrid(g, g))
    inner = (uu > lo) & (uu < hi) & (vv > lo) & (vv < hi)
    step = (hi - lo) / n
    uv = np.stack([uu, vv], 1) + rng.uniform(-0.3, 0.3, (len(uu), 2)) * step * inner[:, None]
    if mirror:
        uv[:, 0] = lo + hi - uv[:, 0]
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = (
        idx[:-1, :-1].ravel(),
        idx[:-1, 1:].ravel(),
        idx[1:, 1:].ravel(),
        idx[1:, :-1].ravel(),
    )
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    pos = np.c_[uu, vv, 0.1 * rng.standard_normal(len(uu))]
    nrm = np.c_[0.2 * rng.standard_normal((len(uu), 2)), np.ones(len(uu))]
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    t = np.c_[np.ones(len(uu)), 0.3 * rng.standard_normal((len(uu), 2))]
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    tan = np.c_[t, np.where(mirror, -1.0, 1.0) * np.ones(len(uu))]
    return pos, nrm, uv, tan, faces


def random_map(seed: int, h: int, w: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = np.c_[rng.uniform(-0.6, 0.6, (h * w, 2)), np.ones(h * w)]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return (n * 0.5 + 0.5).reshape(h, w, 3).astype(np.float32)


def texel_centres(samples) -> np.ndarray:
    """OpenGL UV of each sample's texel centre."""
    r, c = samples.texel[:, 0].astype(float), samples.texel[:, 1].astype(float)
    return np.stack([(c + 0.5) / samples.width, 1.0 - (r + 0.5) / samples.height], 1)


def barycentrics(uv, faces, points):
    """(b1, b2) of each point in its face, float64 (numpy, independent of OpenGL)."""
    p0, p1, p2 = (uv[faces[:, k]] for k in range(3))
    e1, e2, r = p1 - p0, p2 - p0, points - p0
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    b1 = (r[:, 0] * e2[:, 1] - r[:, 1] * e2[:, 0]) / det
    b2 = (e1[:, 0] * r[:, 1] - e1[:, 1] * r[:, 0]) / det
    return np.stack([b1, b2], 1)


SUBPIXEL = 1.0 / 256.0
"""OpenGL decides coverage on vertex positions snapped to a sub-pixel grid (llvmpipe: 8 bits),
so a texel centre this close to an edge may fall to the neighbouring triangle."""


def inside_by(uv, faces, points, width, height):
    """Signed distance in texels from each point to the nearest edge of its face (> 0 inside)."""
    b = barycentrics(uv, faces, points)
    b = np.c_[1 - b.sum(axis=1), b]
    px = uv[faces] * [width, height]  # (N, 3, 2) in texels
    e1, e2 = px[:, 1] - px[:, 0], px[:, 2] - px[:, 0]
    area2 = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    opposite = np.linalg.norm(np.roll(px, -1, axis=1) - np.roll(px, -2, axis=1), axis=2)
    return (b * area2[:, None] / opposite).min(axis=1)


def covered_texels(uv, faces, width, height, margin=SUBPIXEL):
    """Every texel (row, col) whose centre lies inside a face by more than `margin` texels,
    brute force over texels x faces: small meshes only."""
    r, c = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    pts = np.stack([(c.ravel() + 0.5) / width, 1 - (r.ravel() + 0.5) / height], 1)
    inside = np.zeros(len(pts), bool)
    for f in faces:
        inside |= inside_by(uv, np.repeat(f[None], len(pts), 0), pts, width, height) > margin
    return {(int(a), int(b)) for a, b in zip(r.ravel()[inside], c.ravel()[inside], strict=True)}


def lab_tbn(obj, samples, texel_rgb):
    """The reference's mapped normal in numpy: the vertex shader's unit N and T
    interpolated, Gram-Schmidt, B = w cross(N, T), normalize(T x + B y + N z)."""
    n_v = obj.normals / np.linalg.norm(obj.normals, axis=1, keepdims=True)
    t_v = obj.tangents[:, :3] / np.linalg.norm(obj.tangents[:, :3], axis=1, keepdims=True)
    n = corner_points(obj, samples, n_v)
    t = corner_points(obj, samples, t_v)
    w = np.where(corner_points(obj, samples, obj.tangents[:, 3:]) >= 0, 1.0, -1.0)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t -= n * np.sum(n * t, axis=1, keepdims=True)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = w * np.cross(n, t)
    m = texel_rgb * 2.0 - 1.0
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    out = m[:, :1] * t + m[:, 1:2] * b + m[:, 2:] * n
    return out / np.linalg.norm(out, axis=1, keepdims=True), m


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("filter_type", ["bilinear", "nearest"])
def test_faces_barycentrics_and_normals_against_numpy(seed, filter_type):
    pos, nrm, uv, tan, faces = jittered_panel(seed)
    h, w = 40 + seed, 56 - 3 * seed
    nm = random_map(seed, h, w)
    obj = RasterObject(pos, nrm, uv, tan, faces, normal_map=nm, filter=filter_type)
    s = rasterize_uv(obj)
    grid = ~s.centroid
    assert grid.sum() > 0.5 * h * w * 0.64  # the panel covers 64% of the map
    # Each grid sample's face holds its texel centre, at these barycentrics.
    b = barycentrics(uv, faces[s.face[grid]], texel_centres(s)[grid])
    np.testing.assert_allclose(s.bary[grid], b, atol=1e-5)
    assert inside_by(uv, faces[s.face[grid]], texel_centres(s)[grid], w, h).min() > -SUBPIXEL
    # Every texel centre inside the panel is a sample, once (one island, no overlap).
    got = {(int(r), int(c)) for r, c in s.texel[grid]}
    assert len(got) == grid.sum()
    assert covered_texels(uv, faces, w, h) <= got
    # The reference normal is the lab's TBN of the texel at that centre (exactly the
    # texel under nearest and, at a texel centre, under bilinear too).
    rgb = nm[s.texel[:, 0] % h, s.texel[:, 1] % w].astype(np.float64)
    expected, m = lab_tbn(obj, s, rgb)
    np.testing.assert_allclose(s.normal[grid], expected[grid], atol=2e-5)
    np.testing.assert_allclose(s.texel_normal[grid], m[grid], atol=2e-5)


def test_barycentrics_map_to_the_texel_centre_in_world_space_too():
    pos, nrm, uv, tan, faces = jittered_panel(5)
    obj = RasterObject(pos, nrm, uv, tan, faces, normal_map=random_map(5, 32, 32))
    s = rasterize_uv(obj)
    grid = ~s.centroid
    np.testing.assert_allclose(corner_points(obj, s, uv)[grid], texel_centres(s)[grid], atol=1e-6)


def test_overlapping_islands_keep_their_own_samples():
    """Two islands on the same texels (a mirrored copy and a stacked copy of one panel):
    each has every texel it covers, as if drawn alone."""
    pos, nrm, uv, tan, faces = jittered_panel(3)
    alone = rasterize_uv(RasterObject(pos, nrm, uv, tan, faces, normal_map=random_map(3, 32, 32)))
    p2, n2, uv2, t2, f2 = jittered_panel(3, mirror=True)  # same texels, u reversed
    pos3 = pos + np.array([0.0, 0.0, 2.0])  # stacked: same UVs, elsewhere in space
    obj = RasterObject(
        np.concatenate([pos, p2 + np.array([3.0, 0, 0]), pos3]),
        np.concatenate([nrm, n2, nrm]),
        np.concatenate([uv, uv2, uv]),
        np.concatenate([tan, t2, tan]),
        np.concatenate([faces, f2 + len(pos), faces + 2 * len(pos)]),
        normal_map=random_map(3, 32, 32),
    )
    s = rasterize_uv(obj)
    assert len(s.islands) == 3
    assert [isl.mirrored for isl in s.islands] == [False, True, False]
    n_alone = int((~alone.centroid).sum())
    for k, isl in enumerate(s.islands):
        sl = s.island_slice(k)
        assert int((~s.centroid[sl]).sum()) == (n_alone if k != 1 else isl.stop - isl.start)
        first = k * len(faces)
        assert np.all((s.face[sl] >= first) & (s.face[sl] < first + len(faces)))
    # The stacked copy samples the same texels as the original, face for face.
    a, c = s.island_slice(0), s.island_slice(2)
    np.testing.assert_array_equal(s.texel[a], s.texel[c])
    np.testing.assert_array_equal(s.face[a] + 2 * len(faces), s.face[c])
    # The mirrored copy covers about the same number of texels (its own triangles).
    assert abs(s.islands[1].samples - n_alone) < 0.1 * n_alone


def test_a_triangle_smaller_than_a_texel_gets_a_centroid_sample():
    """A sliver between texel centres, and a triangle of zero UV area: one centroid sample
    each, shaded like the rest; every triangle has a sample."""
    h = w = 8
    c = np.array([3.5, 3.5]) / w  # a texel corner: the nearest centres are half a texel off
    d = 0.1 / w
    uv = np.array(
        [[0.05, 0.05], [0.95, 0.05], [0.95, 0.95], c, (c[0] + d, c[1]), (c[0], c[1] + d),
         [0.5, 0.5], [0.5, 0.5], [0.5, 0.5]]
    )  # fmt: skip
    pos = np.c_[uv, np.zeros(len(uv))]
    pos[6:] += [[0, 0, 1], [0.1, 0, 1], [0, 0.1, 1]]  # the zero-UV-area one has 3D area
    faces = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    nrm = np.tile([0.0, 0.0, 1.0], (len(uv), 1))
    tan = np.tile([1.0, 0.0, 0.0, 1.0], (len(uv), 1))
    nm = random_map(7, h, w)
    obj = RasterObject(pos, nrm, uv, tan, faces, normal_map=nm, filter="nearest")
    s = rasterize_uv(obj)
    assert set(np.unique(s.face)) == {0, 1, 2}
    for f in (1, 2):
        mine = s.face == f
        assert mine.sum() == 1 and s.centroid[mine].all()
        np.testing.assert_allclose(s.bary[mine], [[1 / 3, 1 / 3]], atol=1e-6)
    sliver = np.flatnonzero(s.face == 1)[0]
    assert tuple(s.texel[sliver]) == (4, 3)  # the texel holding its centroid
    expected, _ = lab_tbn(obj, s, nm[4, 3][None].astype(np.float64).repeat(len(s), 0))
    np.testing.assert_allclose(s.normal[sliver], expected[sliver], atol=2e-5)
    assert not s.centroid[s.face == 0].any()  # the big one has grid samples only


def test_tiled_island_wraps_its_lookups_and_large_boxes_are_tiled(monkeypatch):
    """UVs in [1.3, 2.9] x [-1.6, -0.2]: texels beyond the image, lookups with repeat; a
    small tile size forces several tiles per island, with the same samples."""
    pos, nrm, uv, tan, faces = jittered_panel(4, n=8)
    uv = uv * [2.0, 1.75] + [1.1, -1.775]
    h, w = 24, 20
    nm = random_map(4, h, w)
    obj = RasterObject(pos, nrm, uv, tan, faces, normal_map=nm)
    whole = rasterize_uv(obj)
    monkeypatch.setattr(uv_raster, "TILE", 7)
    tiled = rasterize_uv(obj)
    assert whole.islands[0].tiled and whole.islands[0].cols > 7 and whole.islands[0].rows > 7
    key = np.lexsort((whole.texel[:, 1], whole.texel[:, 0]))
    key2 = np.lexsort((tiled.texel[:, 1], tiled.texel[:, 0]))
    np.testing.assert_array_equal(whole.texel[key], tiled.texel[key2])
    differ = whole.face[key] != tiled.face[key2]  # a centre on a shared edge, rounded apart
    assert differ.sum() <= 2
    for f in (whole.face[key][differ], tiled.face[key2][differ]):
        d = inside_by(uv, faces[f], texel_centres(whole)[key][differ], w, h)
        assert np.all(np.abs(d) < SUBPIXEL)
    s = whole
    assert s.texel[:, 1].min() > w and s.texel[:, 1].max() >= 2 * w  # u in [1.3, 2.9]
    assert s.texel[:, 0].min() > h  # v < 0: below the image
    grid = ~s.centroid
    b = barycentrics(uv, faces[s.face[grid]], texel_centres(s)[grid])
    np.testing.assert_allclose(s.bary[grid], b, atol=2e-5)
    rgb = nm[s.texel[:, 0] % h, s.texel[:, 1] % w].astype(np.float64)
    expected, _ = lab_tbn(obj, s, rgb)
    np.testing.assert_allclose(s.normal[grid], expected[grid], atol=2e-5)


def test_sampling_cap_thins_the_grid_and_keeps_every_triangle():
    pos, nrm, uv, tan, faces = jittered_panel(6, n=10)
    obj = RasterObject(pos, nrm, uv, tan, faces, normal_map=random_map(6, 64, 64))
    full = rasterize_uv(obj)
    capped = rasterize_uv(obj, max_samples=400)
    isl = capped.islands[0]
    assert isl.stride > 1 and isl.rows * isl.cols <= 400
    grid = ~capped.centroid
    assert np.all(capped.texel[grid] % isl.stride == 0)
    assert grid.sum() < full.islands[0].samples / (isl.stride**2 - 1)
    assert set(np.unique(capped.face)) == set(range(len(faces)))  # every triangle sampled
    assert capped.centroid.sum() > 0
    # The image view puts each grid sample at its place on the sub-grid.
    img = capped.image(0, capped.face.astype(float), fill=-1)
    assert img.shape == (isl.rows, isl.cols) and (img >= 0).sum() == grid.sum()
