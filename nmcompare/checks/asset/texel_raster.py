"""Which UV island covers each texel of a map: the part's triangles drawn by OpenGL at their
UVs onto the map's own texel grid, each carrying its island number.

A texel belongs to an island when its centre falls inside one of the island's triangles
(OpenGL's fill rule); where islands overlap in UV space (mirrored halves, stacked shells)
the island drawn last, the highest-numbered, keeps the texel. UVs beyond [0, 1] wrap
(repeat): a triangle is drawn once per repeat of the image its UV box touches, shifted
back onto the image. One draw of every triangle per tile of at most `TILE` x `TILE`
texels; the cost is the triangles (and their repeats) plus the texels.
"""

from __future__ import annotations

import numpy as np

from nmcompare.checks.raster import gl_context

TILE = 4096
MAX_REPEATS = 16
"""Largest factor by which repeats may multiply a part's triangles; past it (a floor tiled a
thousand times) the image is treated as one region (None is returned)."""

_VERTEX = """
#version 330 core
uniform vec2 origin;     // texel (x, y) of the tile's corner
uniform vec2 tile_size;
in vec2 in_pixel;        // continuous pixel coordinates: x right, y down from the image top
in float in_label;
flat out float v_label;
void main() {
    gl_Position = vec4(2.0 * (in_pixel - origin) / tile_size - 1.0, 0.0, 1.0);
    v_label = in_label;
}
"""
_FRAGMENT = """
#version 330 core
flat in float v_label;
out float label;
void main() { label = v_label; }
"""


def _program(ctx):
    cache = _program.__dict__.setdefault("cache", {})
    if id(ctx) not in cache:
        cache[id(ctx)] = ctx.program(vertex_shader=_VERTEX, fragment_shader=_FRAGMENT)
    return cache[id(ctx)]


def _pixel_triangles(uvs, faces, width: int, height: int):
    """(face of each drawn copy, (copies, 3, 2) pixel coordinates): every triangle once per
    repeat of the image its UV box touches, shifted back onto it; None past `MAX_REPEATS`."""
    uv = np.asarray(uvs, np.float64)[np.asarray(faces)]  # (F, 3, 2)
    px = np.empty_like(uv)
    px[..., 0] = uv[..., 0] * width
    px[..., 1] = (1.0 - uv[..., 1]) * height
    lo = np.floor(px.min(axis=1) / [width, height]).astype(np.int64)  # first repeat touched
    hi = np.floor(px.max(axis=1) / [width, height]).astype(np.int64)
    span = hi - lo + 1
    copies = span[:, 0] * span[:, 1]
    if copies.sum() > MAX_REPEATS * max(len(faces), 1):
        return None
    if (copies == 1).all():  # no triangle crosses a repeat: each drawn once
        return np.arange(len(faces)), px - (lo * [width, height])[:, None, :]
    face = np.repeat(np.arange(len(faces)), copies)
    k = np.arange(len(face)) - np.repeat(np.cumsum(copies) - copies, copies)
    shift = lo[face] + np.stack([k % span[face, 0], k // span[face, 0]], axis=1)
    return face, px[face] - (shift * [width, height])[:, None, :]


def island_texels(uvs, faces, island, width: int, height: int) -> np.ndarray | None:
    """(height, width) int32: the island of each texel (-1 where no triangle covers it),
    row 0 at the top of the image; None when repeats would multiply the triangles by more
    than `MAX_REPEATS`."""
    import moderngl

    found = _pixel_triangles(uvs, faces, width, height)
    if found is None:
        return None
    face, pixel = found
    label = np.repeat(np.asarray(island, np.float32)[face] + 1, 3)  # 0: uncovered
    order = np.argsort(label[::3], kind="stable")  # higher islands drawn last
    data = np.empty(len(face) * 3, [("p", "f4", 2), ("l", "f4")])
    data["p"] = pixel[order].reshape(-1, 2)
    data["l"] = label.reshape(-1, 3)[order].ravel()
    ctx, _ = gl_context()
    program = _program(ctx)
    out = np.zeros((height, width), np.int32)
    buffer = ctx.buffer(data.tobytes())
    try:
        vao = ctx.vertex_array(program, [(buffer, "2f 1f", "in_pixel", "in_label")])
        for y0 in range(0, height, TILE):
            for x0 in range(0, width, TILE):
                w, h = min(TILE, width - x0), min(TILE, height - y0)
                target = ctx.texture((w, h), 1, dtype="f4")
                fbo = ctx.framebuffer(color_attachments=[target])
                try:
                    fbo.use()
                    ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE | moderngl.BLEND)
                    fbo.clear(0.0)
                    program["origin"].value = (float(x0), float(y0))
                    program["tile_size"].value = (float(w), float(h))
                    vao.render(moderngl.TRIANGLES)
                    # Framebuffer row 0 is pixel y = y0: the image's own row order.
                    tile = np.frombuffer(fbo.read(components=1, dtype="f4"), np.float32)
                    out[y0 : y0 + h, x0 : x0 + w] = tile.reshape(h, w).astype(np.int32)
                finally:
                    fbo.release()
                    target.release()
        vao.release()
    finally:
        buffer.release()
    return out - 1


_DEPTH_VERTEX = """
#version 330 core
uniform vec2 size;
uniform float levels;    // labels + 2: a label's depth is (label + 1) / levels, in (0, 1)
in vec2 in_pixel;
in float in_label;
flat out float v_label;
void main() {
    float depth = (in_label + 1.0) / levels;
    gl_Position = vec4(2.0 * in_pixel / size - 1.0, 2.0 * depth - 1.0, 1.0);
    v_label = in_label;
}
"""


def label_texels(uvs, faces, labels: list, width: int, height: int) -> list[np.ndarray] | None:
    """For each per-face label vector in `labels` (non-negative integers), the (height,
    width) int32 label of each texel, the **highest** label where triangles overlap (-1
    where none covers it); None past `MAX_REPEATS`. One vertex buffer for every vector
    (only the labels are uploaded again) and a depth test instead of a sort: the cost is
    one draw of the triangles per vector. Pictures are small: one tile of at most `TILE`."""
    import moderngl

    if width > TILE or height > TILE:
        raise ValueError(f"label_texels draws one tile of at most {TILE} texels a side")
    found = _pixel_triangles(uvs, faces, width, height)
    if found is None:
        return None
    face, pixel = found
    ctx, _ = gl_context()
    cache = label_texels.__dict__.setdefault("programs", {})
    if id(ctx) not in cache:
        cache[id(ctx)] = ctx.program(vertex_shader=_DEPTH_VERTEX, fragment_shader=_FRAGMENT)
    program = cache[id(ctx)]
    positions = ctx.buffer(np.ascontiguousarray(pixel, np.float32).tobytes())
    values = ctx.buffer(reserve=max(len(face), 1) * 3 * 4)
    target = ctx.texture((width, height), 1, dtype="f4")
    depth = ctx.depth_renderbuffer((width, height))
    fbo = ctx.framebuffer(color_attachments=[target], depth_attachment=depth)
    out = []
    try:
        vao = ctx.vertex_array(program, [(positions, "2f", "in_pixel"), (values, "1f", "in_label")])
        fbo.use()
        ctx.disable(moderngl.CULL_FACE | moderngl.BLEND)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.depth_func = ">"
        program["size"].value = (float(width), float(height))
        for label in labels:
            per_face = np.asarray(label, np.float64)
            program["levels"].value = float(per_face.max(initial=0.0) + 2.0)
            values.write(np.repeat(per_face[face], 3).astype(np.float32).tobytes())
            fbo.clear(-1.0, depth=0.0)
            vao.render(moderngl.TRIANGLES)
            tile = np.frombuffer(fbo.read(components=1, dtype="f4"), np.float32)
            out.append(tile.reshape(height, width).astype(np.int32))
        vao.release()
    finally:
        ctx.depth_func = "<"
        ctx.disable(moderngl.DEPTH_TEST)
        for thing in (fbo, depth, target, values, positions):
            thing.release()
    return out
