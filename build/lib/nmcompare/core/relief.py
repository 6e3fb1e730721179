"""The relief a tangent-space normal map stands for: its height field and its geometry.

Height (`integrate_normal_map`)
    A decoded normal n = (x, y, z) (OpenGL green: +y is +v, image up) is the normal of a
    height field h(u, v) whose slopes, in texel units, are dh/du = -x/z and dh/dv = -y/z.
    Image row 0 is the top, so +v is -row: dh/drow = +y/z. The slopes are integrated in
    the least-squares sense by Frankot-Chellappa in the Fourier domain: the textures wrap
    (`repeat`), which is exactly the periodic boundary the discrete Fourier transform
    assumes, and the least-squares solution is one division per frequency. The derivative
    model is the central difference, D(w) = i sin(w), because that is how slopes are baked
    from a sampled height (`res/make_textures.py` does so); the null space of that operator
    (the mean, and the Nyquist rows and columns) is set to 0. Where a map is not integrable
    the least-squares height is still the best surface for it; `Relief.residual_deg` is the
    RMS angle between the decoded normals and the normals of the integrated height.
    The height is shifted so that its lowest point is 0: the relief stands on the mesh.

World scale (`texel_world_size`)
    A texel's world size on a triangle is |dp/du| / width along u and |dp/dv| / height
    along v (dp/du, dp/dv from the triangle's positions and UVs). The height, in texels,
    becomes world units through their geometric mean, the square root of the texel's world
    area (where texels are not square in the world, the slopes' angles differ along u and
    v from the map's; the relief keeps the map's height). One height scale must fit the
    whole mesh: when that size over all triangles spreads by more than
    `MAX_SCALE_SPREAD` (max / min), the mesh is refused unless `relief.height_scale` is
    set; then the area-weighted median size is used and `height_scale` multiplies it.

Geometry (`displace`)
    Every triangle is subdivided uniformly, n segments per edge, with one n per mesh
    (the largest UV extent of an edge along u or v, in texels, over `relief.resolution`):
    on the built-in cube each face's two triangles become exactly one grid vertex per
    texel corner. Vertices of an edge that two triangles share (vertices are one when
    position, UV and normal are) are made once, so an island is connected. On an island's
    border (a UV seam or the mesh's own border) the height is 0, so the border vertices
    are the undisplaced edge points, computed from the
    edge's endpoints in one canonical order: the two sides of a seam get bit-identical
    positions and the relief is watertight wherever the mesh was. Every other vertex moves
    by height(uv) * N (N the interpolated smooth normal). Shading normals are the
    area-weighted vertex normals of the displaced triangles.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from nmcompare.core.conventions import decode_normals, uv_to_pixel
from nmcompare.core.errors import UserError
from nmcompare.core.meshes import Mesh

MIN_Z = 0.05
"""Decoded normals at or below the horizon (z < MIN_Z) are clamped to z = MIN_Z: slope 20."""
MAX_SCALE_SPREAD = 1.1
"""Largest max/min spread of the texel world sizes that one height scale may cover."""
_ROWS_PER_CHUNK = 256


@dataclass
class HeightField:
    height: np.ndarray  # (H, W) float32, texels, row 0 at the top, min 0
    residual_deg: float  # RMS angle between the map's normals and the height's, degrees
    seconds: float


def slopes(texels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(dh/du, dh/drow) in texel units, float32 (H, W), of OpenGL-green encoded texels."""
    h, w = texels.shape[:2]
    du = np.empty((h, w), np.float32)
    drow = np.empty((h, w), np.float32)
    for r0 in range(0, h, _ROWS_PER_CHUNK):  # bounded float64 temporaries
        n = decode_normals(texels[r0 : r0 + _ROWS_PER_CHUNK])
        z = np.maximum(n[..., 2], MIN_Z)
        du[r0 : r0 + _ROWS_PER_CHUNK] = -n[..., 0] / z
        drow[r0 : r0 + _ROWS_PER_CHUNK] = n[..., 1] / z  # dh/dv = -y/z and v = -row
    return du, drow


def _operators(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference symbols i sin(w) along rows (H, 1) and along columns (1, W//2+1)."""
    d_row = 1j * np.sin(2 * np.pi * np.fft.fftfreq(h))[:, None]
    d_col = 1j * np.sin(2 * np.pi * np.fft.rfftfreq(w))[None, :]
    return d_row, d_col


def integrate_slopes(du: np.ndarray, drow: np.ndarray) -> np.ndarray:
    """Least-squares periodic height (float64, mean 0) with the given central-difference
    slopes along columns (du) and rows (drow)."""
    h, w = du.shape
    d_row, d_col = _operators(h, w)
    spectrum = np.fft.rfft2(du)
    spectrum *= np.conj(d_col)
    other = np.fft.rfft2(drow)
    other *= np.conj(d_row)
    spectrum += other
    del other
    denom = np.abs(d_row) ** 2 + np.abs(d_col) ** 2
    null = denom < 1e-12  # the mean and the frequencies both operators cancel
    spectrum /= np.where(null, 1.0, denom)
    spectrum[null] = 0.0
    return np.fft.irfft2(spectrum, s=(h, w))


def height_slopes(height: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference slopes (d/dcol, d/drow) of a periodic height."""
    dcol = (np.roll(height, -1, axis=1) - np.roll(height, 1, axis=1)) / 2.0
    drow = (np.roll(height, -1, axis=0) - np.roll(height, 1, axis=0)) / 2.0
    return dcol, drow


def slope_residual_deg(du, drow, height) -> float:
    """RMS angle (degrees) between the normals of slopes (du, drow) and the height's,
    in chunks of rows (bounded float64 temporaries)."""
    hc, hr = height_slopes(height)
    total = 0.0
    for r0 in range(0, len(du), _ROWS_PER_CHUNK):
        rows = slice(r0, r0 + _ROWS_PER_CHUNK)
        # normals up to scale: a = (-du, drow, 1), b = (-hc, hr, 1)
        ax, ay = -du[rows].astype(np.float64), drow[rows].astype(np.float64)
        bx, by = -hc[rows], hr[rows]
        cross = np.sqrt((ay - by) ** 2 + (bx - ax) ** 2 + (ax * by - ay * bx) ** 2)
        angle = np.arctan2(cross, ax * bx + ay * by + 1.0)  # exact near 0, unlike arccos
        total += float(np.sum(np.degrees(angle) ** 2))
    return float(np.sqrt(total / du.size))


def integrate_normal_map(texels: np.ndarray) -> HeightField:
    """The least-squares height (texels, min 0) of OpenGL-green encoded normal texels.

    Memory: two float32 slope images, two complex128 half spectra (16 bytes x H x (W/2+1)
    each), the float64 height and its two slope images: measured peak 36 bytes per texel
    above the input (576 MiB at 4096^2, so about 2.3 GiB at 8192^2;
    `benchmarks/bench_relief.py integrate`).
    """
    start = time.perf_counter()
    if texels.shape[:2] == (1, 1):  # a constant map: a plane, flat in texel terms
        texels = np.broadcast_to(texels, (2, 2, texels.shape[2]))
    du, drow = slopes(texels)
    height = integrate_slopes(du, drow)
    residual = slope_residual_deg(du, drow, height)
    height -= height.min()
    return HeightField(height.astype(np.float32), residual, time.perf_counter() - start)


def encode_height(height: np.ndarray) -> np.ndarray:
    """Encoded OpenGL-green normal texels (H, W, 3) in [0, 1] of a periodic height in
    texels (row 0 at the top), by central differences: the inverse of the integration."""
    dcol, drow = height_slopes(np.asarray(height, np.float64))
    n = np.stack([-dcol, drow, np.ones_like(dcol)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return (n * 0.5 + 0.5).astype(np.float32)


def sample_height(height: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup (repeat wrap, texel centres at .5) of a height at OpenGL UVs."""
    hh, ww = height.shape
    xy = uv_to_pixel(uv, ww, hh) - 0.5
    x0 = np.floor(xy[..., 0])
    y0 = np.floor(xy[..., 1])
    fx = xy[..., 0] - x0
    fy = xy[..., 1] - y0
    x0 = x0.astype(np.int64) % ww
    y0 = y0.astype(np.int64) % hh
    x1, y1 = (x0 + 1) % ww, (y0 + 1) % hh
    top = height[y0, x0] * (1 - fx) + height[y0, x1] * fx
    bottom = height[y1, x0] * (1 - fx) + height[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


# -- world scale ---------------------------------------------------------------------------


def texel_world_sizes(mesh: Mesh, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Per triangle with non-zero UV area: (|dp/du| / width, |dp/dv| / height), and the
    triangles' world areas (the weights of the median), float64."""
    p = mesh.positions[mesh.faces]
    uv = mesh.uvs[mesh.faces]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    keep = det != 0
    det = det[keep, None]
    dp_du = (e1[keep] * d2[keep, 1:2] - e2[keep] * d1[keep, 1:2]) / det
    dp_dv = (e2[keep] * d1[keep, 0:1] - e1[keep] * d2[keep, 0:1]) / det
    sizes = np.stack(
        [np.linalg.norm(dp_du, axis=1) / width, np.linalg.norm(dp_dv, axis=1) / height], axis=1
    )
    area = 0.5 * np.linalg.norm(np.cross(e1[keep], e2[keep]), axis=1)
    return sizes, area


def world_scale(
    mesh: Mesh, width: int, height: int, height_scale: float | None, where: str
) -> float:
    """World units per texel of height (see the module's "World scale"), times
    `height_scale`; refuses a mesh whose texel sizes spread by more than
    MAX_SCALE_SPREAD when `height_scale` is not set (None)."""
    sizes, area = texel_world_sizes(mesh, width, height)
    if len(sizes) == 0:
        raise UserError(
            f"{where}: no triangle of the mesh has a UV area, so its relief has no scale; "
            "give the mesh UVs or drop the normal map."
        )
    mean = np.sqrt(sizes[:, 0] * sizes[:, 1])  # the square root of a texel's world area
    spread = float(mean.max() / max(mean.min(), 1e-300))
    if height_scale is None:
        if spread > MAX_SCALE_SPREAD:
            raise UserError(
                f"{where}.relief.height_scale: the mesh's texels vary in world size by "
                f"{spread:.3g}x (more than {MAX_SCALE_SPREAD}x), so no one height scale fits "
                "the relief; set relief.height_scale (1 means the median texel size)."
            )
        return float(np.average(mean, weights=area))
    order = np.argsort(mean)
    cumulative = np.cumsum(area[order])
    median = mean[order][np.searchsorted(cumulative, 0.5 * cumulative[-1])]
    return float(median) * float(height_scale)


# -- displaced geometry --------------------------------------------------------------------


@dataclass
class ReliefMesh:
    positions: np.ndarray  # (V, 3) float32
    normals: np.ndarray  # (V, 3) float32, area-weighted normals of the displaced faces
    uvs: np.ndarray  # (V, 2) float32, OpenGL convention
    faces: np.ndarray  # (F, 3) uint32
    subdivisions: int  # segments per original edge
    scale: float  # world units per texel of height
    seconds: float  # build time (integration included when built by `relief_for`)
    residual_deg: float = float("nan")  # the integration's slope residual (`relief_for`)

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.positions, self.normals, self.uvs, self.faces))


def _lattice(n: int):
    """Local lattice of a triangle subdivided n times: vertex (i, j) with i + j <= n
    (barycentric weights of corners 1 and 2), and the n*n triangles, same winding."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    inside = i + j <= n
    ii, jj = i[inside], j[inside]
    slot = np.full((n + 1, n + 1), -1, np.int64)
    slot[ii, jj] = np.arange(len(ii))
    a, b = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    up = a + b < n
    dn = a + b < n - 1
    tris = [
        np.stack([slot[a[up], b[up]], slot[a[up] + 1, b[up]], slot[a[up], b[up] + 1]], 1),
        np.stack([slot[a[dn] + 1, b[dn]], slot[a[dn] + 1, b[dn] + 1], slot[a[dn], b[dn] + 1]], 1),
    ]
    return ii, jj, np.concatenate(tris)


def _canonical_first(pa: np.ndarray, pb: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """True where endpoint a comes first: lexicographic by position, then by id."""
    d = pb - pa
    nonzero = d != 0
    first = np.argmax(nonzero, axis=1)
    lead = d[np.arange(len(d)), first]
    return np.where(nonzero.any(axis=1), lead > 0, a < b)


def displace(
    mesh: Mesh, height: np.ndarray, scale: float, resolution: int = 1, seal: bool = True
) -> ReliefMesh:
    """The relief surface of `mesh` under a height field (texels) at `scale` world units per
    texel, `resolution` texels per lattice step (see the module's "Geometry").

    `seal=False` displaces island borders too (the cracks a naive displacement leaves;
    the tests use it to show the watertightness test can fail).
    """
    start = time.perf_counter()
    faces = mesh.faces
    f_count = len(faces)
    n = subdivisions(mesh, height.shape, resolution)

    key = np.concatenate([mesh.positions, mesh.uvs, mesh.normals], axis=1)
    _, first_of, island = np.unique(key, axis=0, return_index=True, return_inverse=True)
    island = island.reshape(-1)
    corners = island[faces]  # (F, 3) island vertex ids
    u_count = len(first_of)

    ends = np.stack([corners, np.roll(corners, -1, axis=1)], axis=2).reshape(-1, 2)  # c0c1,..
    pair = np.sort(ends, axis=1)
    edges, edge_of, counts = np.unique(pair, axis=0, return_inverse=True, return_counts=True)
    edge_of = edge_of.reshape(f_count, 3)
    border_edge = counts == 1 if seal else np.zeros(len(edges), bool)
    on_border = np.zeros(u_count, bool)
    on_border[edges[border_edge].ravel()] = True

    pos, nrm, uvs = mesh.positions, mesh.normals, mesh.uvs
    vpos, vnrm, vuv = pos[first_of], nrm[first_of], uvs[first_of]

    # edge vertices, from the canonical endpoint (bit-identical on both sides of a seam)
    a, b = edges[:, 0], edges[:, 1]
    a_first = _canonical_first(vpos[a], vpos[b], a, b)
    start_v = np.where(a_first, a, b)
    end_v = np.where(a_first, b, a)
    t = (np.arange(1, n) / n)[None, :, None]
    e_pos = (vpos[start_v][:, None] + t * (vpos[end_v] - vpos[start_v])[:, None]).reshape(-1, 3)
    e_uv = (vuv[start_v][:, None] + t * (vuv[end_v] - vuv[start_v])[:, None]).reshape(-1, 2)
    e_nrm = (vnrm[start_v][:, None] + t * (vnrm[end_v] - vnrm[start_v])[:, None]).reshape(-1, 3)
    e_border = np.repeat(border_edge, n - 1)

    # interior vertices of every face
    ii, jj, tris = _lattice(n)
    interior = (ii > 0) & (jj > 0) & (ii + jj < n)
    wi = (ii[interior] / n)[None, :, None]
    wj = (jj[interior] / n)[None, :, None]
    fp, fu, fn = pos[faces], uvs[faces], nrm[faces]

    def bary(x):
        return (x[:, 0:1] * (1 - wi - wj) + x[:, 1:2] * wi + x[:, 2:3] * wj).reshape(
            -1, x.shape[-1]
        )

    base = np.concatenate([vpos, e_pos, bary(fp)])
    uv_all = np.concatenate([vuv, e_uv, bary(fu)])
    n_all = np.concatenate([vnrm, e_nrm, bary(fn)])
    i_count = len(base) - u_count - len(e_pos)
    n_all /= np.maximum(np.linalg.norm(n_all, axis=1, keepdims=True), 1e-300)
    fixed = np.concatenate([on_border, e_border, np.zeros(i_count, bool)])
    h = np.where(fixed, 0.0, sample_height(height, uv_all).astype(np.float64) * scale)
    positions = np.where(fixed[:, None], base, base + h[:, None] * n_all)
    del base, n_all, h

    # global index of every local lattice vertex of every face
    local = np.empty((f_count, len(ii)), np.int64)
    local[:, interior] = (
        u_count + len(e_pos) + np.arange(f_count * interior.sum()).reshape(f_count, -1)
    )
    for c, (ci, cj) in enumerate(((0, 0), (n, 0), (0, n))):
        local[:, (ii == ci) & (jj == cj)] = corners[:, c : c + 1]
    # edge e of a face runs from corner e to corner e+1: (i, j) at step k from its start
    steps = [(jj == 0) & (ii > 0) & (ii < n), (ii + jj == n) & (jj > 0) & (jj < n)]
    steps.append((ii == 0) & (jj > 0) & (jj < n))
    k_of = [ii[steps[0]], jj[steps[1]], n - jj[steps[2]]]
    for e in range(3):
        eid = edge_of[:, e]
        forward = start_v[eid] == corners[:, e]
        k = np.where(forward[:, None], k_of[e][None, :], n - k_of[e][None, :])
        local[:, steps[e]] = u_count + eid[:, None] * (n - 1) + (k - 1)
    tri = local[:, tris].reshape(-1, 3)
    del local

    normals = _vertex_normals(positions, tri)
    return ReliefMesh(
        positions.astype(np.float32),
        normals.astype(np.float32),
        uv_all.astype(np.float32),
        tri.astype(np.uint32),
        n,
        scale,
        time.perf_counter() - start,
    )


def _vertex_normals(positions: np.ndarray, tri: np.ndarray, chunk: int = 1 << 20) -> np.ndarray:
    """Area-weighted vertex normals (the sum of the faces' cross products), unit; in
    chunks of triangles so the temporaries stay small."""
    out = np.zeros((len(positions), 3))
    for t0 in range(0, len(tri), chunk):
        t = tri[t0 : t0 + chunk]
        p0, p1, p2 = (positions[t[:, c]] for c in range(3))
        cross = np.cross(p1 - p0, p2 - p0)
        for c in range(3):
            for k in range(3):
                out[:, k] += np.bincount(t[:, c], cross[:, k], len(positions))
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)


# -- per object ----------------------------------------------------------------------------

MAX_TRIANGLES = 50_000_000
"""Largest relief built (about 1.6 GiB of float32 mesh, several times that while building)."""


def relief_for(config, obj) -> ReliefMesh | None:
    """The displaced mesh of a prepared object (`scene.PreparedObject`), built once and
    kept on it; None without a normal map (the object's own mesh is rendered)."""
    if obj.normal_map is None:
        return None
    cached = getattr(obj, "_relief", None)
    if cached is not None:
        return cached
    where = f"{config.path}: objects[{obj.index}]"
    settings = obj.config.relief
    start = time.perf_counter()
    field = integrate_normal_map(obj.normal_map)
    hh, ww = field.height.shape
    scale = world_scale(obj.mesh, ww, hh, settings.height_scale, where)
    n = subdivisions(obj.mesh, field.height.shape, settings.resolution)
    triangles = len(obj.mesh.faces) * n * n
    if triangles > MAX_TRIANGLES:
        raise UserError(
            f"{where}.relief.resolution: the relief would have {triangles:,} triangles (more "
            f"than {MAX_TRIANGLES:,}); raise relief.resolution (texels per quad)."
        )
    mesh = displace(obj.mesh, field.height, scale, settings.resolution)
    mesh.residual_deg = field.residual_deg
    mesh.seconds = time.perf_counter() - start
    obj._relief = mesh
    return mesh


def subdivisions(mesh: Mesh, shape: tuple[int, int], resolution: int) -> int:
    """Segments per triangle edge: the largest UV extent of an edge along u or v, in
    texels, over `resolution` (one n for the whole mesh, so shared edges match)."""
    hh, ww = shape
    duv = mesh.uvs[mesh.faces[:, [1, 2, 0]]] - mesh.uvs[mesh.faces]
    extent = np.abs(duv) * np.array([ww, hh], float)
    return max(1, int(np.ceil(extent.max() / resolution - 1e-9)))
