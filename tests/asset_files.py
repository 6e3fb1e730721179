"""Small generated glTF assets for the library's tests and benchmark: a box with a normal
map, each face one UV island; `mirrored` faces have u running backwards (UV determinant
negative), as a symmetric model's unwrap has."""

from __future__ import annotations

import base64
import io
import json
import struct
from pathlib import Path

import numpy as np
from PIL import Image

FACES = (  # outward normal, +u direction; +v = cross(n, u), so cross(u, v) = n
    ((1, 0, 0), (0, 0, -1)),
    ((-1, 0, 0), (0, 0, 1)),
    ((0, 1, 0), (1, 0, 0)),
    ((0, -1, 0), (1, 0, 0)),
    ((0, 0, 1), (1, 0, 0)),
    ((0, 0, -1), (-1, 0, 0)),
)


def normal_map_png(size: int = 32) -> bytes:
    """An OpenGL-convention map tilted in both x and y (a green flip changes it)."""
    u, v = np.meshgrid((np.arange(size) + 0.5) / size, 1 - (np.arange(size) + 0.5) / size)
    n = np.stack(
        [0.35 * np.sin(2 * np.pi * u), 0.25 + 0.2 * np.cos(2 * np.pi * v), np.ones_like(u)], -1
    )
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    buffer = io.BytesIO()
    Image.fromarray(np.round((n * 0.5 + 0.5) * 255).astype(np.uint8)).save(buffer, "PNG")
    return buffer.getvalue()


def box(mirrored: tuple[int, ...] = (), cells: int = 2, scale: float = 1.0):
    """(positions, normals, gltf uvs, faces) of a box of half-size `scale`, `cells`^2 quads
    per face; the faces listed in `mirrored` have u reversed."""
    positions, normals, uvs, faces = [], [], [], []
    g = np.linspace(0.0, 1.0, cells + 1)
    uu, vv = (a.ravel() for a in np.meshgrid(g, g))
    for k, (n, t) in enumerate(FACES):
        n, t = np.array(n, float), np.array(t, float)
        b = np.cross(n, t)
        base = len(positions) * len(uu)
        positions.append(scale * (n + (2 * uu[:, None] - 1) * t + (2 * vv[:, None] - 1) * b))
        normals.append(np.repeat(n[None], len(uu), 0))
        u = 1 - uu if k in mirrored else uu
        uvs.append(np.stack([u, 1 - vv], -1))  # glTF: origin top-left
        for j in range(cells):
            for i in range(cells):
                a = base + j * (cells + 1) + i
                faces += [(a, a + 1, a + cells + 2), (a, a + cells + 2, a + cells + 1)]
    return (
        np.concatenate(positions).astype(np.float32),
        np.concatenate(normals).astype(np.float32),
        np.concatenate(uvs).astype(np.float32),
        np.array(faces, np.uint32),
    )


def write_box(
    path: Path,
    mirrored: tuple[int, ...] = (),
    cells: int = 2,
    scale: float = 1.0,
    primitives: int = 1,
    materials: int = 1,
):
    """A .gltf (data: URIs, self-contained) or a .glb (one BIN chunk) of `box`. With
    `primitives` > 1 the box's six faces are split over that many primitives (face k in
    primitive k % primitives), sharing the vertex accessors; primitive i uses material
    i % `materials`, material m its own normal-map image (32 >> m texels a side)."""
    path = Path(path)
    arrays = box(mirrored, cells, scale)
    per_face = 2 * cells * cells
    groups = [
        arrays[3].reshape(6, per_face, 3)[k::primitives].reshape(-1, 3) for k in range(primitives)
    ]
    arrays = (*arrays[:3], *groups)
    blob, views, accessors = b"", [], []
    for k, a in enumerate(arrays):
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": a.nbytes})
        kind = "SCALAR" if k >= 3 else ("VEC2" if a.shape[1] == 2 else "VEC3")
        accessor = {
            "bufferView": k,
            "componentType": 5125 if k >= 3 else 5126,
            "count": a.size if k >= 3 else len(a),
            "type": kind,
        }
        if k == 0:
            accessor.update(min=a.min(0).tolist(), max=a.max(0).tolist())
        accessors.append(accessor)
        blob += a.tobytes()
    images = []
    for m in range(materials):
        png = normal_map_png(32 >> m)
        images.append({"bufferView": len(views), "mimeType": "image/png"})
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(png)})
        blob += png + b"\0" * (-len(png) % 4)
    name = "mirrored" if mirrored else "plain"
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [
            {
                "primitives": [
                    {
                        "attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2},
                        "indices": 3 + i,
                        "material": i % materials,
                    }
                    for i in range(primitives)
                ]
            }
        ],
        "materials": [
            {
                "name": name if m == 0 else f"{name} {m}",
                "pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.7, 0.6, 1.0]},
                "normalTexture": {"index": m, "scale": 1.0},
            }
            for m in range(materials)
        ],
        "textures": [{"source": m} for m in range(materials)],
        "images": images,
        "bufferViews": views,
        "accessors": accessors,
        "buffers": [{"byteLength": len(blob)}],
    }
    if path.suffix == ".glb":
        text = json.dumps(doc).encode()
        text += b" " * (-len(text) % 4)
        chunks = struct.pack("<II", len(text), 0x4E4F534A) + text
        chunks += struct.pack("<II", len(blob), 0x004E4942) + blob
        path.write_bytes(struct.pack("<III", 0x46546C67, 2, 12 + len(chunks)) + chunks)
    else:
        uri = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
        doc["buffers"][0]["uri"] = uri
        path.write_text(json.dumps(doc))
    return path
