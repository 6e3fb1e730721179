"""Small generated assets for the asset checks (`nmcompare.checks.asset`): a flat panel in two
UV islands whose normal map is baked from a height field, and its deliberately broken copies.

The panel is x in [0, 2], y in [0, 1], facing +z, `cells` x `cells` quads per half. The left
half maps to u = 0.05 + 0.4 x, the right half is mirrored, u = 0.95 - 0.4 (x - 1); both have
v = 0.05 + 0.4 y, so the map is conformal (same scale in u and v) on a 2:1 texture (W = 2 H).
The two halves share their seam's positions and normals but not their UVs: one seam of
`cells` edges between island 0 and island 1 (mirrored, w = -1).

The map is baked from the world height field `height` (bumps whose mixed derivative is not
zero, so green has something to read), texel by texel: the texel's UV goes back to a world
point of its island (continued `PAD` texels beyond the island, as a baker's padding), the
height field's normal there is written in that island's tangent frame, 8-bit. So the map,
the frames and the geometry agree exactly: seams do not jump and the slope field is a
gradient in UV space.
"""

from __future__ import annotations

import numpy as np

from nmcompare.checks.asset import CheckPart
from nmcompare.core.conventions import encode_normals
from nmcompare.core.tangents import compute_tangents

WIDTH, HEIGHT = 128, 64
PAD = 4
BUMPS = ((0.3, 0.35, 1.0), (0.7, 0.7, -0.8), (1.25, 0.4, 0.9), (1.7, 0.65, -1.0), (1.0, 0.2, 0.6))
"""(x, y, sign) of each Gaussian bump of `height`."""
AMPLITUDE, WIDTH_BUMP = 0.03, 0.12


def height_gradient(x, y):
    """(dH/dx, dH/dy) of the height field: a sum of Gaussian bumps."""
    gx = np.zeros_like(x)
    gy = np.zeros_like(y)
    for bx, by, s in BUMPS:
        e = s * AMPLITUDE * np.exp(-((x - bx) ** 2 + (y - by) ** 2) / (2 * WIDTH_BUMP**2))
        gx += e * -(x - bx) / WIDTH_BUMP**2
        gy += e * -(y - by) / WIDTH_BUMP**2
    return gx, gy


def island_uv(x, y, island):
    u = 0.05 + 0.4 * x if island == 0 else 0.95 - 0.4 * (x - 1.0)
    return u, 0.05 + 0.4 * y


def island_xy(u, v, island):
    x = (u - 0.05) / 0.4 if island == 0 else 1.0 + (0.95 - u) / 0.4
    return x, (v - 0.05) / 0.4


CELLS = 8


def fold(island: int, crease_deg: float) -> np.ndarray:
    """The rotation of an island's half: the right half turned about the seam line (x = 1,
    along y) by `crease_deg`, so the panel has a crease of that dihedral angle."""
    if island == 0 or crease_deg == 0:
        return np.eye(3)
    a = np.radians(crease_deg)
    return np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])


def to_world(x, y, island, crease_deg):
    local = np.stack([x - 1.0, y, np.zeros_like(x)], -1)
    return local @ fold(island, crease_deg).T + [1.0, 0.0, 0.0]


def panel_mesh(cells: int = CELLS, crease_deg: float = 0.0):
    """(positions, normals, uvs, faces) of the two-island panel; with a crease, the seam's
    vertex normals are the two halves' average (smooth normals over a crease)."""
    positions, normals, uvs, faces = [], [], [], []
    g = np.linspace(0.0, 1.0, cells + 1)
    base = 0
    for island in (0, 1):
        xx, yy = (a.ravel() for a in np.meshgrid(g + island, g))
        positions.append(to_world(xx, yy, island, crease_deg))
        n = np.tile(fold(island, crease_deg)[:, 2], (len(xx), 1))
        n[np.abs(xx - 1.0) < 1e-12] = seam_normal(crease_deg)
        normals.append(n)
        uvs.append(np.stack(island_uv(xx, yy, island), 1))
        for j in range(cells):
            for i in range(cells):
                a = base + j * (cells + 1) + i
                faces += [(a, a + 1, a + cells + 2), (a, a + cells + 2, a + cells + 1)]
        base += len(xx)
    return (np.concatenate(positions), np.concatenate(normals), np.concatenate(uvs),
            np.array(faces))  # fmt: skip


def seam_normal(crease_deg: float) -> np.ndarray:
    n = fold(0, crease_deg)[:, 2] + fold(1, crease_deg)[:, 2]
    return n / np.linalg.norm(n)


def frames(island, x, crease_deg=0.0, cells=CELLS):
    """(T, B, N) per point of an island at local x, as a shader builds them: N the vertex
    normals interpolated (linear in x in the column of quads at the seam), T the island's
    dP/du made orthogonal to N, B = w N x T with the island's w."""
    r = fold(island, crease_deg)
    face_n = r[:, 2]
    n = np.tile(face_n, (len(x), 1))
    s = np.clip(1.0 - np.abs(x - 1.0) * cells, 0.0, None)[:, None]  # 1 at the seam
    n = n * (1 - s) + seam_normal(crease_deg) * s
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    dpdu = r[:, 0] * (1.0 if island == 0 else -1.0)
    t = dpdu - (n @ dpdu)[:, None] * n
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    w = 1.0 if island == 0 else -1.0
    return t, w * np.cross(n, t), n


def bake(tilt_island: int | None = None, tilt_deg: float = 0.0, crease_deg: float = 0.0):
    """(HEIGHT, WIDTH, 3) float32 stored values (8-bit codes / 255) of the panel's map;
    `tilt_island`'s texels baked with the frame tilted by `tilt_deg` about T. With a
    crease the high-poly surface is the folded panel itself (flat halves with bumps), so
    near the seam the map turns the smooth interpolated normal back to its half's plane."""
    out = np.tile(np.float32([128, 128, 255]) / 255, (HEIGHT, WIDTH, 1))
    rows, cols = np.mgrid[0:HEIGHT, 0:WIDTH]
    u, v = (cols + 0.5) / WIDTH, 1.0 - (rows + 0.5) / HEIGHT
    pad_u, pad_v = PAD / WIDTH, PAD / HEIGHT
    for island in (0, 1):
        lo_u, hi_u = (0.05, 0.45) if island == 0 else (0.55, 0.95)
        inside = (u > lo_u - pad_u) & (u < hi_u + pad_u) & (v > 0.05 - pad_v) & (v < 0.45 + pad_v)
        x, y = island_xy(u[inside], v[inside], island)
        gx, gy = height_gradient(x, y)
        world = np.stack([-gx, -gy, np.ones_like(gx)], 1)
        world /= np.linalg.norm(world, axis=1, keepdims=True)
        world = world @ fold(island, crease_deg).T
        t, b, n = frames(island, x, crease_deg)
        if island == tilt_island:
            a = np.radians(tilt_deg)  # the frame turned about T: B and N tilt
            b, n = np.cos(a) * b + np.sin(a) * n, np.cos(a) * n - np.sin(a) * b
        local = np.stack([np.sum(world * t, 1), np.sum(world * b, 1), np.sum(world * n, 1)], 1)
        out[inside] = np.round(encode_normals(local) * 255) / 255
    return out.astype(np.float32)


def supplied_tangents(positions, normals, uvs, faces) -> np.ndarray:
    """Per-vertex (V, 4) tangents from MikkTSpace (every corner of a vertex agrees here)."""
    corner = compute_tangents(positions, normals, uvs, faces).reshape(-1, 4)
    out = np.zeros((len(positions), 4))
    out[faces.ravel()] = corner
    return out


def panel(crease_deg: float = 0.0, **overrides) -> CheckPart:
    """The intact panel as a glTF part with TANGENT (overrides: any CheckPart field)."""
    p, n, uv, f = panel_mesh(crease_deg=crease_deg)
    fields = dict(
        label="panel",
        positions=p,
        normals=n,
        uvs=uv,
        faces=f,
        tangents=supplied_tangents(p, n, uv, f),
        normal_map=bake(crease_deg=crease_deg),
        map_name="panel_normal.png",
        container="gltf",
    )
    fields.update(overrides)
    return CheckPart(**fields)


def rotated_tangents(part: CheckPart, degrees: float = 90.0) -> np.ndarray:
    """The part's TANGENT turned about each vertex normal by `degrees` (w kept)."""
    t = np.array(part.tangents, np.float64)
    n = np.asarray(part.normals, np.float64)
    a = np.radians(degrees)
    t[:, :3] = np.cos(a) * t[:, :3] + np.sin(a) * np.cross(n, t[:, :3])
    return t


def png_bytes(stored: np.ndarray) -> bytes:
    import io

    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.round(np.clip(stored, 0, 1) * 255).astype(np.uint8)).save(buffer, "PNG")
    return buffer.getvalue()


def write_gltf(path, part: CheckPart, scale: float = 1.0):
    """`part` as a self-contained .gltf (data: URIs): POSITION, NORMAL, TEXCOORD_0 (glTF's
    top-left v), TANGENT when the part has one, a material whose normalTexture is the map."""
    import base64
    import json

    uv = np.array(part.uvs, np.float32)
    uv[:, 1] = 1.0 - uv[:, 1]
    arrays = [
        np.asarray(part.positions, np.float32), np.asarray(part.normals, np.float32), uv,
        np.asarray(part.faces, np.uint32).ravel(),
    ]  # fmt: skip
    names = ["POSITION", "NORMAL", "TEXCOORD_0"]
    if part.tangents is not None:
        arrays.insert(3, np.asarray(part.tangents, np.float32))
        names.append("TANGENT")
    blob, views, accessors = b"", [], []
    for k, a in enumerate(arrays):
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": a.nbytes})
        index = k == len(arrays) - 1
        accessor = {
            "bufferView": k,
            "componentType": 5125 if index else 5126,
            "count": a.size if index else len(a),
            "type": "SCALAR" if index else f"VEC{a.shape[1]}",
        }
        if k == 0:
            accessor.update(min=a.min(0).tolist(), max=a.max(0).tolist())
        accessors.append(accessor)
        blob += a.tobytes()
    png = base64.b64encode(png_bytes(part.normal_map)).decode()
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{
            "attributes": {name: i for i, name in enumerate(names)},
            "indices": len(arrays) - 1, "material": 0,
        }]}],
        "materials": [{"name": "panel", "normalTexture": {"index": 0, "scale": scale}}],
        "textures": [{"source": 0}],
        "images": [{"uri": "data:image/png;base64," + png}],
        "bufferViews": views,
        "accessors": accessors,
        "buffers": [{
            "byteLength": len(blob),
            "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode(),
        }],
    }  # fmt: skip
    path.write_text(json.dumps(doc))
    return path


def write_obj(folder, part: CheckPart, bm: float = 1.0):
    """`part` as panel.obj + panel.mtl (map_Bump -bm) + panel_normal.png in `folder`."""
    (folder / "panel_normal.png").write_bytes(png_bytes(part.normal_map))
    (folder / "panel.mtl").write_text(
        f"newmtl panel\nKd 0.8 0.8 0.8\nmap_Bump -bm {bm} panel_normal.png\n"
    )
    lines = ["mtllib panel.mtl", "usemtl panel"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in part.positions]
    lines += [f"vt {u:.6f} {v:.6f}" for u, v in part.uvs]
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in part.normals]
    lines += ["f " + " ".join(f"{i + 1}/{i + 1}/{i + 1}" for i in face) for face in part.faces]
    path = folder / "panel.obj"
    path.write_text("\n".join(lines) + "\n")
    return path


def tube(around: int = 64, along: int = 4, size: int = 64) -> CheckPart:
    """An open cylinder (radius 1, height 2) in one UV island, u = 0.1 + 0.8 angle / 2 pi:
    the column of faces at angle 0 meets the one at 2 pi along a seam whose UVs jump from
    0.9 to 0.1 inside the island; shared positions and normals, a dihedral of 360 / `around`
    degrees between neighbouring faces. Flat map, no TANGENT (MikkTSpace)."""
    a = np.linspace(0.0, 2 * np.pi, around + 1)
    h = np.linspace(0.0, 2.0, along + 1)
    aa, hh = (x.ravel() for x in np.meshgrid(a, h))
    ring = np.where(np.isclose(aa, 2 * np.pi), 0.0, aa)  # the seam's positions are shared
    positions = np.stack([np.cos(ring), np.sin(ring), hh], 1)
    normals = np.stack([np.cos(ring), np.sin(ring), np.zeros_like(ring)], 1)
    uvs = np.stack([0.1 + 0.8 * aa / (2 * np.pi), 0.1 + 0.4 * hh], 1)
    faces = []
    for j in range(along):
        for i in range(around):
            p = j * (around + 1) + i
            faces += [(p, p + 1, p + around + 2), (p, p + around + 2, p + around + 1)]
    flat = np.tile(np.float32([128, 128, 255]) / 255, (size, size, 1))
    return CheckPart("tube", positions, normals, uvs, np.array(faces), normal_map=flat)
