"""Texture-space samples of one part: OpenGL draws its triangles at their UVs.

Every triangle of a part is checked this way, whatever a camera would see: the part's
triangles are rasterized in UV space onto the normal map's own texel grid, one UV island
at a time, and each covered texel centre becomes a surface sample (face, barycentrics)
with the reference's mapped normal there (the lab's TBN shader of `raster`, the same
texelFetch lookup). Renderer-compatibility checks evaluate other tangent frames at the
same samples (`checks.compat`).

Grid and orientation (`core.conventions`)
    UVs are OpenGL-convention (origin bottom-left). Texel (row r, col c), row 0 at the TOP
    of the image as stored, has its centre at uv ((c + 0.5) / W, 1 - (r + 0.5) / H), i.e.
    at continuous pixel coordinates (x, y) = (u W, (1 - v) H) = (c + 0.5, r + 0.5). In an
    island whose UVs leave [0, 1] (tiling) r and c run past the image and the lookup wraps
    (repeat), as Mitsuba's bitmap does; the samples keep the unwrapped (r, c).

Per island
    Islands overlap in UV space (mirrored halves sharing texels, stacked shells), so each is
    drawn alone, its faces only, into a target the size of its UV bounding box (in tiles of
    at most `TILE` x `TILE`), and only that box is read back: every island keeps its own
    coverage, and the cost is the islands' box areas plus their faces. Within one island a
    texel centre belongs to one triangle (OpenGL's fill rule; a folded island keeps the
    triangle drawn last).

Sampling cap
    At most `MAX_SAMPLES` texel centres are read back over all islands (their box areas).
    Past it, every island is sampled on the sub-grid r, c = 0 mod `stride` (the same texels
    for overlapping islands), stride the smallest integer that fits; an island whose box
    alone exceeds `MAX_ISLAND_SAMPLES` (a tiling island unwrapped over many repeats) gets a
    stride of its own. The strides are reported per island.

Triangles no sample fell on
    A triangle smaller than the grid spacing (or a zero-area one, or one overdrawn in a
    folded island) gets one sample at its centroid (barycentrics 1/3, 1/3), shaded by the
    same fragment shader from its vertex attributes interpolated there (a point drawn at a
    pixel of its own). So every triangle has at least one sample, by construction.

Barycentrics follow Mitsuba's convention (`rendering.polytope`): (b1, b2) with
p = (1 - b1 - b2) p0 + b1 p1 + b2 p2, so a sample goes to Mitsuba's
`compute_surface_interaction` as it is. They are OpenGL's own float32 interpolation at the
texel centre (a geometry shader gives each corner its unit barycentric), which is where
its reference normal was computed.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

import numpy as np

from nmcompare.checks.raster import (
    LOOKUP_GLSL,
    RasterObject,
    fold_texels,
    gl_context,
    max_texture_size,
)
from nmcompare.checks.validate import uv_islands
from nmcompare.core.conventions import uv_to_mitsuba

MAX_SAMPLES = 4_000_000
"""Texel centres read back per part, over all islands' boxes (a 2048 x 2048 grid): a 4k map
is sampled every second texel in each direction, or sparser if its islands' boxes cover
more than the map."""
MAX_ISLAND_SAMPLES = MAX_SAMPLES // 2
"""Texel centres one island's box may cost: an island unwrapped over many repeats (or one
large island) is sampled more sparsely rather than thinning every other island's grid."""
TILE = 1024
"""Side of the render target: an island box larger than this is drawn in tiles."""
_MAX_EXACT_ID = 2**24 - 2

_VERTEX_SHADER = """
#version 330 core
uniform vec2 st_origin;   // an integer-valued st near the island (exact subtraction)
uniform vec2 grid_origin; // texel (col, row) of the island grid's first sample, from st_origin
uniform vec2 resolution;  // map width and height in texels
uniform float stride;
uniform vec2 tile;        // first grid sample of this tile
uniform vec2 tile_size;   // pixels of this tile

in vec3 in_normal;
in vec4 in_tangent;
in vec2 in_st;            // Mitsuba bitmap coordinates (u, 1 - v), float32 as Mitsuba stores

out vec3 g_N;
out vec3 g_T;
out float g_sign;
out vec2 g_st;

void main() {
    // Texel centre (c + 0.5, r + 0.5) = ((u - u0) W, (st.y - t0) H); grid sample i at
    // texel grid_origin + stride * i lands on pixel centre i + 0.5 of the tile.
    vec2 texel = (in_st - st_origin) * resolution - 0.5;
    vec2 pixel = (texel - grid_origin) / stride + 0.5 - tile;
    gl_Position = vec4(2.0 * pixel / tile_size - 1.0, 0.0, 1.0);
    // As the lab's vertex shader (raster): unit T and N per vertex.
    g_N = normalize(in_normal);
    g_T = normalize(in_tangent.xyz);
    g_sign = in_tangent.w;
    g_st = in_st;
}
"""

_GEOMETRY_SHADER = """
#version 330 core
layout(triangles) in;
layout(triangle_strip, max_vertices = 3) out;
uniform int draw_base;    // position of the draw's first triangle in the draw list
uniform sampler2D face_ids;  // draw list position -> sorted face index (float, exact < 2^24)

in vec3 g_N[];
in vec3 g_T[];
in float g_sign[];
in vec2 g_st[];

out vec3 v_N;
out vec3 v_T;
out float v_sign;
out vec2 v_st;
out vec2 v_bary;
flat out float v_face;

void main() {
    for (int i = 0; i < 3; ++i) {
        gl_Position = gl_in[i].gl_Position;
        v_N = g_N[i];
        v_T = g_T[i];
        v_sign = g_sign[i];
        v_st = g_st[i];
        v_bary = vec2(i == 1 ? 1.0 : 0.0, i == 2 ? 1.0 : 0.0);
        int at = draw_base + gl_PrimitiveIDIn;
        v_face = texelFetch(face_ids, ivec2(at % @ID_WIDTH@, at / @ID_WIDTH@), 0).r;
        EmitVertex();
    }
    EndPrimitive();
}
""".replace("@ID_WIDTH@", "4096")
_ID_WIDTH = 4096

_POINT_SHADER = """
#version 330 core
uniform vec2 tile_size;
in vec2 in_pixel;  // integer pixel of the point
in vec3 in_normal; // attributes already interpolated at the centroid
in vec3 in_tangent;
in float in_sign;
in vec2 in_st;
in vec2 in_bary;
in float in_face;

out vec3 v_N;
out vec3 v_T;
out float v_sign;
out vec2 v_st;
out vec2 v_bary;
flat out float v_face;

void main() {
    gl_Position = vec4(2.0 * (in_pixel + 0.5) / tile_size - 1.0, 0.0, 1.0);
    gl_PointSize = 1.0;
    v_N = in_normal;
    v_T = in_tangent;
    v_sign = in_sign;
    v_st = in_st;
    v_bary = in_bary;
    v_face = in_face;
}
"""

_FRAGMENT_SHADER = """
#version 330 core
uniform sampler2D normal_tex;
uniform ivec3 normal_size;  // width, height, fold row length (raster.fold_texels; 0: none)
uniform int filter_mode;  // 0 nearest, 1 bilinear

in vec3 v_N;
in vec3 v_T;
in float v_sign;
in vec2 v_st;
in vec2 v_bary;
flat in float v_face;

layout(location = 0) out vec4 out_normal;   // mapped normal, face + 1
layout(location = 1) out vec4 out_texel;    // decoded tangent-space normal
layout(location = 2) out vec2 out_bary;

@LOOKUP_GLSL@
void main() {
    // The lab's TBN, exactly as raster's fragment shader builds it.
    vec3 N = normalize(v_N);
    vec3 T = normalize(v_T - N * dot(N, v_T));
    float s = v_sign >= 0.0 ? 1.0 : -1.0;
    vec3 B = s * cross(N, T);
    mat3 TBN = mat3(T, B, N);
    vec3 n_ts = normalize(lookup(normal_tex, normal_size, v_st) * 2.0 - 1.0);
    out_normal = vec4(normalize(TBN * n_ts), v_face + 1.0);
    out_texel = vec4(n_ts, 0.0);
    out_bary = v_bary;
}
""".replace("@LOOKUP_GLSL@", LOOKUP_GLSL)


def _programs():
    ctx, _ = gl_context()
    cache = _programs.__dict__.setdefault("cache", {})
    if id(ctx) not in cache:
        cache[id(ctx)] = (
            ctx.program(
                vertex_shader=_VERTEX_SHADER,
                geometry_shader=_GEOMETRY_SHADER,
                fragment_shader=_FRAGMENT_SHADER,
            ),
            ctx.program(vertex_shader=_POINT_SHADER, fragment_shader=_FRAGMENT_SHADER),
        )
    return ctx, *cache[id(ctx)]


@dataclass
class IslandSamples:
    """One island's share of the samples: `UVSamples` arrays [start, stop)."""

    island: int
    mirrored: bool
    faces: int
    row0: int  # texel row of the island grid's first sample (unwrapped, row 0 = top)
    col0: int
    rows: int  # grid samples down and across the box (0 when no texel centre falls in it)
    cols: int
    stride: int  # texels between grid samples
    start: int
    stop: int
    centroids: int  # samples added at the centroids of triangles no grid sample fell on
    tiled: bool  # its UVs leave [0, 1]: lookups wrap (repeat)

    @property
    def samples(self) -> int:
        return self.stop - self.start


@dataclass
class UVSamples:
    """Surface samples of one part in texture space, grouped by island (see the module).

    Arrays have one row per sample; `islands[k]` holds the slice of island k. `texel` is
    (row, col) of the sample's texel (row 0 = top; unwrapped, so beyond the image on tiling
    islands; for a centroid sample, the texel holding the centroid).
    """

    width: int
    height: int
    face: np.ndarray  # (N,) int32, triangle index in the part
    bary: np.ndarray  # (N, 2) float32, Mitsuba's (b1, b2)
    texel: np.ndarray  # (N, 2) int32, (row, col)
    centroid: np.ndarray  # (N,) bool: a centroid sample
    normal: np.ndarray  # (N, 3) float32: the reference's mapped world normal
    texel_normal: np.ndarray  # (N, 3) float32: decoded tangent-space normal normalize(2 rgb - 1)
    islands: list[IslandSamples] = field(default_factory=list)
    island_of_face: np.ndarray | None = None  # (F,) int

    def __len__(self) -> int:
        return len(self.face)

    def island_slice(self, k: int) -> slice:
        return slice(self.islands[k].start, self.islands[k].stop)

    def image(self, k: int, values: np.ndarray, fill=np.nan) -> np.ndarray:
        """Island k's grid samples of `values` (one per sample) as an image of its box on
        its sampling grid, (rows, cols, ...), row 0 at the top; `fill` where none."""
        isl = self.islands[k]
        values = np.asarray(values)
        out = np.full((isl.rows, isl.cols, *values.shape[1:]), fill, dtype=np.result_type(values))
        s = slice(isl.start, isl.stop)
        grid = ~self.centroid[s]
        r = (self.texel[s][grid, 0] - isl.row0) // isl.stride
        c = (self.texel[s][grid, 1] - isl.col0) // isl.stride
        out[r, c] = values[s][grid]
        return out


def part_object(obj) -> RasterObject:
    """The `RasterObject` of a prepared part (`scene.prepare.PreparedObject`: mesh in world space,
    reference tangents, OpenGL-green normal map), as `checks.validate.raster_inputs` builds it."""
    if obj.normal_map is None:
        raise ValueError(f"object {obj.index} has no normal map: nothing to sample")
    m = obj.mesh
    return RasterObject(
        positions=m.positions,
        normals=m.normals,
        uvs=m.uvs,
        tangents=obj.tangents,
        faces=m.faces,
        normal_map=obj.normal_map,
        filter=obj.filter,
    )


def corner_points(obj: RasterObject, samples: UVSamples, values: np.ndarray) -> np.ndarray:
    """Per-vertex `values` (V, k) interpolated at each sample, float64 (N, k)."""
    f = np.asarray(obj.faces)[samples.face]
    b = samples.bary.astype(np.float64)
    v = np.asarray(values, np.float64)
    return (1.0 - b[:, :1] - b[:, 1:]) * v[f[:, 0]] + b[:, :1] * v[f[:, 1]] + b[:, 1:] * v[f[:, 2]]


def _grid_range(lo: np.ndarray, hi: np.ndarray, stride: np.ndarray):
    """First grid texel (a multiple of `stride`) whose centre is >= lo and the count up to hi,
    in continuous pixel units (centre of texel i at i + 0.5)."""
    first = np.ceil((lo - 0.5) / stride) * stride
    last = np.floor((hi - 0.5) / stride) * stride
    count = np.maximum(0, (last - first) // stride + 1)
    return first.astype(np.int64), count.astype(np.int64)


def _strides(lo, hi, max_samples: int, max_island: int) -> np.ndarray:
    """Per island the sampling stride (see the module docstring)."""

    def cost(s):
        _, nx = _grid_range(lo[:, 0], hi[:, 0], s)
        _, ny = _grid_range(lo[:, 1], hi[:, 1], s)
        return nx * ny

    own = np.ones(len(lo), np.int64)
    while True:  # islands too large alone get a stride of their own (a few rounds)
        big = cost(own) > max_island
        if not big.any():
            break
        own[big] = np.maximum(own[big] + 1, np.sqrt(cost(own)[big] / max_island) * own[big])
    stride = 1
    while cost(np.maximum(own, stride)).sum() > max_samples:
        stride += 1
    return np.maximum(own, stride)


_session: dict | None = None
"""The GL objects `rasterize_uv` calls share inside `shared_targets()`, else None."""


@contextlib.contextmanager
def shared_targets():
    """Inside it, `rasterize_uv` calls keep their render targets and the last normal map's
    texture for the next call: the parts of one map (1,001 instances of one glTF mesh)
    uploaded the map and made three 1024^2 float targets each, 8.0 s of 10.6 s. Released at
    the end, so nothing outlives the caller's loop."""
    global _session
    if _session is not None:  # nested: the outer one owns them
        yield
        return
    _session = {}
    try:
        yield
    finally:
        held, _session = _session, None
        for _, things in held.values():
            for thing in things:
                thing.release()


def _held(key, make):
    """`make()` -> (value, GL objects to release), kept in the session under `key`'s slot
    (one per slot: a new key releases the old value), or made for this call only."""
    if _session is None:
        return make()
    slot, ident = key
    old = _session.get(slot)
    if old is not None and old[0][0] == ident:
        return old[0][1], []
    if old is not None:
        for thing in old[1]:
            thing.release()
        del _session[slot]
    value, things = make()
    _session[slot] = ((ident, value), things)
    return value, []


def rasterize_uv(
    obj: RasterObject,
    islands: tuple[np.ndarray, np.ndarray] | None = None,
    max_samples: int = MAX_SAMPLES,
    max_island_samples: int = MAX_ISLAND_SAMPLES,
) -> UVSamples:
    """Texture-space samples of one part (see the module docstring).

    `obj`: the part as the raster reference sees it (positions, normals, OpenGL UVs,
    reference tangents (V, 4) with w, faces, normal map (H, W, 3) OpenGL-green texels,
    filter). `islands`: `checks.validate.uv_islands` of the part, when the caller has them.
    """
    import moderngl

    faces = np.asarray(obj.faces, np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be (F, 3), got {faces.shape}")
    if len(faces) > _MAX_EXACT_ID:
        raise ValueError(f"at most {_MAX_EXACT_ID} triangles per part")
    texels = np.ascontiguousarray(np.asarray(obj.normal_map, np.float32))
    if texels.ndim != 3 or texels.shape[2] != 3:
        raise ValueError(f"normal_map must be (H, W, 3), got {texels.shape}")
    height, width = texels.shape[:2]
    if islands is None:
        islands = uv_islands(
            np.asarray(obj.positions), np.asarray(obj.normals), np.asarray(obj.uvs), faces
        )
    island_of_face, orientation = islands
    island_of_face = np.asarray(island_of_face, np.int64)
    n_islands = int(island_of_face.max()) + 1 if len(faces) else 0

    st32 = uv_to_mitsuba(obj.uvs).astype(np.float32)  # what Mitsuba stores
    st = st32.astype(np.float64)
    order = np.argsort(island_of_face, kind="stable")
    starts = np.searchsorted(island_of_face[order], np.arange(n_islands + 1))
    sorted_faces = faces[order]
    corner = st[sorted_faces]  # (F, 3, 2)
    st_lo = np.minimum.reduceat(corner.min(axis=1), starts[:-1], axis=0)
    st_hi = np.maximum.reduceat(corner.max(axis=1), starts[:-1], axis=0)
    res = np.array([width, height], np.float64)
    origin = np.floor(st_lo)  # integer st near each island: the shader subtracts it exactly
    lo, hi = (st_lo - origin) * res, (st_hi - origin) * res  # pixel units from the origin
    stride = _strides(lo, hi, max_samples, max_island_samples)
    first_x, cols = _grid_range(lo[:, 0], hi[:, 0], stride)
    first_y, rows = _grid_range(lo[:, 1], hi[:, 1], stride)
    tiled = (st_lo < 0).any(axis=1) | (st_hi > 1).any(axis=1)

    ctx, tri_prog, point_prog = _programs()
    owned = []
    grid: dict[str, list[np.ndarray]] = {k: [] for k in _FIELDS}
    try:

        def map_texture():
            stored, row = fold_texels(texels, max_texture_size(ctx))  # a side over GL's limit
            tex = ctx.texture((stored.shape[1], stored.shape[0]), 3, data=stored, dtype="f4")
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)  # unused: texelFetch
            return (tex, row, obj.normal_map), [tex]  # the map kept: its id stays its own

        (tex, row, _), made = _held(("map", (id(ctx), id(obj.normal_map))), map_texture)
        owned += made
        tex.use(location=0)
        filter_mode = 0 if obj.filter == "nearest" else 1
        for prog in (tri_prog, point_prog):
            prog["normal_tex"].value = 0
            prog["normal_size"].value = (width, height, row)
            prog["filter_mode"].value = filter_mode

        def render_targets():
            size = (TILE, TILE)
            targets = [
                ctx.texture(size, 4, dtype="f4"),
                ctx.texture(size, 4, dtype="f4"),
                ctx.texture(size, 2, dtype="f4"),
            ]
            fbo = ctx.framebuffer(color_attachments=targets)
            return fbo, [fbo, *targets]

        fbo, made = _held(("targets", id(ctx)), render_targets)
        owned += made
        fbo.use()
        ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE | moderngl.BLEND)

        def read(w: int, h: int) -> tuple[np.ndarray, ...]:
            out = []
            for i, comps in enumerate((4, 4, 2)):
                raw = fbo.read(viewport=(0, 0, w, h), components=comps, attachment=i, dtype="f4")
                out.append(np.frombuffer(raw, np.float32).reshape(h, w, comps))
            return tuple(out)

        vertex = np.concatenate(
            [np.asarray(obj.normals, np.float32), np.asarray(obj.tangents, np.float32), st32],
            axis=1,
        )
        draws, draw_faces = _tile_draws(
            corner, origin, res, first_x, first_y, stride, rows, cols, starts
        )
        ids = np.zeros(-(-max(len(draw_faces), 1) // _ID_WIDTH) * _ID_WIDTH, np.float32)
        ids[: len(draw_faces)] = draw_faces
        id_tex = ctx.texture((_ID_WIDTH, len(ids) // _ID_WIDTH), 1, data=ids, dtype="f4")
        owned.append(id_tex)
        id_tex.use(location=1)
        tri_prog["face_ids"].value = 1
        vbo = ctx.buffer(np.ascontiguousarray(vertex, np.float32))
        ibo = ctx.buffer(np.ascontiguousarray(sorted_faces[draw_faces], np.uint32))
        owned += [vbo, ibo]
        vao = ctx.vertex_array(
            tri_prog, [(vbo, "3f 4f 2f", "in_normal", "in_tangent", "in_st")], index_buffer=ibo,
            index_element_size=4,
        )  # fmt: skip
        owned.append(vao)
        tri_prog["resolution"].value = (float(width), float(height))
        base_row = (origin[:, 1] * height).astype(np.int64) + first_y  # absolute texel rows
        base_col = (origin[:, 0] * width).astype(np.int64) + first_x
        for k, ty, tx, at, count in draws:
            tri_prog["st_origin"].value = tuple(float(x) for x in origin[k])
            tri_prog["grid_origin"].value = (float(first_x[k]), float(first_y[k]))
            tri_prog["stride"].value = float(stride[k])
            tri_prog["draw_base"].value = int(at)
            w, h = min(TILE, int(cols[k]) - tx), min(TILE, int(rows[k]) - ty)
            ctx.viewport = (0, 0, w, h)
            fbo.clear(0.0, 0.0, 0.0, 0.0, viewport=(0, 0, w, h))
            tri_prog["tile"].value = (float(tx), float(ty))
            tri_prog["tile_size"].value = (float(w), float(h))
            vao.render(moderngl.TRIANGLES, vertices=3 * count, first=3 * at)
            normal, texel_n, bary = read(w, h)
            hit = normal[..., 3] > 0.5
            if not hit.any():
                continue
            yy, xx = np.nonzero(hit)  # readback row yy = grid row ty + yy (top down)
            grid["face"].append(np.rint(normal[hit, 3]).astype(np.int64) - 1)
            grid["bary"].append(bary[hit])
            grid["row"].append(base_row[k] + stride[k] * (ty + yy))
            grid["col"].append(base_col[k] + stride[k] * (tx + xx))
            grid["normal"].append(normal[hit, :3])
            grid["texel_normal"].append(texel_n[hit, :3])
        # Triangles no grid sample fell on: one sample at the centroid each.
        covered = np.zeros(len(faces), bool)
        for block in grid["face"]:
            covered[block] = True
        missing = np.flatnonzero(~covered)  # sorted indices
        cen = _centroid_samples(ctx, point_prog, fbo, read, obj, sorted_faces, missing, st, res)
    finally:
        for o in reversed(owned):
            o.release()

    # One array per field: every island's grid samples, then its centroid samples.
    cat = {k: np.concatenate(grid[k] + [cen[k]]) if grid[k] else cen[k] for k in _FIELDS}
    is_centroid = np.arange(len(cat["face"])) >= len(cat["face"]) - len(cen["face"])
    sorted_island = island_of_face[order]
    key = sorted_island[cat["face"]] * 2 + is_centroid
    perm = np.argsort(key, kind="stable")
    counts = np.bincount(key, minlength=2 * n_islands).reshape(n_islands, 2)
    ends = np.cumsum(counts.sum(axis=1))
    records = [
        IslandSamples(
            island=k,
            mirrored=bool(orientation[k] < 0),
            faces=int(starts[k + 1] - starts[k]),
            row0=int(base_row[k]),
            col0=int(base_col[k]),
            rows=int(rows[k]),
            cols=int(cols[k]),
            stride=int(stride[k]),
            start=int(ends[k] - counts[k].sum()),
            stop=int(ends[k]),
            centroids=int(counts[k, 1]),
            tiled=bool(tiled[k]),
        )
        for k in range(n_islands)
    ]
    return UVSamples(
        width=width,
        height=height,
        face=order[cat["face"][perm]].astype(np.int32),
        bary=cat["bary"][perm].astype(np.float32),
        texel=np.stack([cat["row"][perm], cat["col"][perm]], axis=1).astype(np.int32),
        centroid=is_centroid[perm],
        normal=cat["normal"][perm].astype(np.float32),
        texel_normal=cat["texel_normal"][perm].astype(np.float32),
        islands=records,
        island_of_face=island_of_face,
    )


def _tile_draws(corner, origin, res, first_x, first_y, stride, rows, cols, starts):
    """The draw list: per island and tile, (island, tile row, tile col, first, count) into
    `draw_faces` (sorted face indices), which holds each island's faces whose grid bounding
    box meets the tile. An island of one tile draws its faces as they are; a larger one
    draws each face only in the tiles it touches (a face on a tile border in each), so the
    vertex work is the faces', not faces x tiles."""
    n = len(starts) - 1
    tiles_x = -(-cols // TILE)
    tiles_y = -(-rows // TILE)
    island = np.repeat(np.arange(n), np.diff(starts))
    lo = np.zeros((len(island), 2), np.int64)
    hi = np.zeros((len(island), 2), np.int64)
    multi = (tiles_x * tiles_y)[island] > 1
    if multi.any():
        k = island[multi]
        px = (corner[multi] - origin[k][:, None]) * res - 0.5  # texel coordinates
        px = (px - np.stack([first_x[k], first_y[k]], 1)[:, None]) / stride[k][:, None, None]
        tiles = np.stack([tiles_x[k], tiles_y[k]], 1)
        lo[multi] = np.clip(np.floor((px.min(axis=1) - 1) / TILE), 0, tiles - 1)
        hi[multi] = np.clip(np.floor((px.max(axis=1) + 1) / TILE), 0, tiles - 1)
    span = (hi[:, 0] - lo[:, 0] + 1) * (hi[:, 1] - lo[:, 1] + 1)
    face = np.repeat(np.arange(len(island)), span)
    j = np.arange(len(face)) - np.repeat(np.cumsum(span) - span, span)  # index within span
    width = (hi[:, 0] - lo[:, 0] + 1)[face]
    tx = lo[face, 0] + j % width
    ty = lo[face, 1] + j // width
    k = island[face]
    key = (k * (tiles_y.max(initial=1) + 1) + ty) * (tiles_x.max(initial=1) + 1) + tx
    order = np.argsort(key, kind="stable")
    key, face = key[order], face[order]
    cut = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    counts = np.diff(np.r_[cut, len(key)])
    k, ty, tx = k[order][cut], ty[order][cut], tx[order][cut]
    draws = [
        (int(a), int(b) * TILE, int(c) * TILE, int(at), int(m))
        for a, b, c, at, m in zip(k, ty, tx, cut, counts, strict=True)
        if rows[a] > 0 and cols[a] > 0
    ]
    return draws, face


_FIELDS = ("face", "bary", "row", "col", "normal", "texel_normal")


def _centroid_samples(ctx, prog, fbo, read, obj, sorted_faces, missing, st, res) -> dict:
    """One sample at the centroid of each triangle in `missing` (sorted indices), shaded by
    the same fragment shader from the vertex shader's values interpolated there: `_FIELDS`."""
    import moderngl

    out = {k: [] for k in _FIELDS}
    empty = {
        "face": np.zeros(0, np.int64),
        "bary": np.zeros((0, 2), np.float32),
        "row": np.zeros(0, np.int64),
        "col": np.zeros(0, np.int64),
        "normal": np.zeros((0, 3), np.float32),
        "texel_normal": np.zeros((0, 3), np.float32),
    }
    if len(missing) == 0:
        return empty
    f = sorted_faces[missing]
    nrm = np.asarray(obj.normals, np.float64)
    tan = np.asarray(obj.tangents, np.float64)
    unit_n = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    unit_t = tan[:, :3] / np.maximum(np.linalg.norm(tan[:, :3], axis=1, keepdims=True), 1e-300)
    per_pass = TILE * TILE
    ctx.viewport = (0, 0, TILE, TILE)
    prog["tile_size"].value = (float(TILE), float(TILE))
    for start in range(0, len(f), per_pass):
        fs = f[start : start + per_pass]
        ids = missing[start : start + per_pass]
        k = np.arange(len(fs))
        st_c = st[fs].mean(axis=1)
        data = np.concatenate(
            [
                np.stack([k % TILE, k // TILE], axis=1),
                unit_n[fs].mean(axis=1),  # as the vertex shader's values, interpolated
                unit_t[fs].mean(axis=1),
                tan[fs, 3].mean(axis=1)[:, None],
                st_c,
                np.full((len(fs), 2), 1.0 / 3.0),
                ids[:, None],
            ],
            axis=1,
        ).astype(np.float32)
        vbo = ctx.buffer(np.ascontiguousarray(data))
        vao = ctx.vertex_array(
            prog,
            [(vbo, "2f 3f 3f 1f 2f 2f 1f", "in_pixel", "in_normal", "in_tangent", "in_sign",
              "in_st", "in_bary", "in_face")],
        )  # fmt: skip
        try:
            h = int(np.ceil(len(fs) / TILE))
            fbo.clear(0.0, 0.0, 0.0, 0.0, viewport=(0, 0, TILE, h))
            vao.render(moderngl.POINTS, vertices=len(fs))
            normal, texel_n, bary = read(TILE, h)
        finally:
            vao.release()
            vbo.release()
        normal = normal.reshape(-1, 4)[: len(fs)]
        if not np.array_equal(np.rint(normal[:, 3]).astype(np.int64) - 1, ids):
            raise RuntimeError("OpenGL lost a centroid sample (a point not drawn)")
        out["face"].append(ids)
        out["bary"].append(bary.reshape(-1, 2)[: len(fs)])
        # The texel holding the centroid, unwrapped: continuous pixel (u W, st.y H) floored.
        out["row"].append(np.floor(st_c[:, 1] * res[1]).astype(np.int64))
        out["col"].append(np.floor(st_c[:, 0] * res[0]).astype(np.int64))
        out["normal"].append(normal[:, :3])
        out["texel_normal"].append(texel_n.reshape(-1, 4)[: len(fs), :3])
    return {k: np.concatenate(v) for k, v in out.items()}
