"""Write the small test and demo meshes in `res/meshes/`, the same bytes every run.

mirrored_panel.obj
    A gently bulging rectangular panel facing +z, x in [-1.5, 1.5], y in [-1, 1], 24 x 16
    quads. Its right half mirrors the left half's UVs: u = (x + 1.5) / 1.5 for x <= 0 and
    u = (1.5 - x) / 1.5 for x >= 0, v = (y + 1) / 2, so u = 1 on the seam x = 0, whose
    vertices are shared by both halves. Under MikkTSpace w = +1 on the left half and -1 on
    the right, and the seam vertices split: the scene for Mitsuba's green inversion.
mirrored_seam_cube.obj
    The cube [-1, 1]^3, each face 2 x 1 quads whose right half mirrors the left (u = 1 on
    the face's middle column, shared): a closed mesh with a mirror seam on every face.
degenerate_uv.obj
    A 4 x 4 panel with faces of zero UV area: one quad whose corners share one UV, one
    whose UVs lie on a horizontal line and one whose UVs lie on a vertical line.
degenerate_tri.obj
    A 4 x 4 panel (no normals in the file) plus zero-area triangles: one repeating a vertex
    index, one through two vertices with bit-identical positions (the second used by
    nothing else) and one through three collinear vertices.
tangent_parallel.obj
    A floor with a vertical fin whose u runs up the fin while its vertex normals point up
    (+z, shared with the floor): dp/du is parallel to the normal, so it projects to zero.
tangent_panel.{obj,ply,gltf,glb}
    One small mirrored panel (8 x 4 quads) in four formats, vertices in the same order in
    each. The glTF (base64 buffer) and GLB carry TANGENT from
    `compute_tangents(method="mikktspace")`, split per corner where the seam needs it, in
    glTF's convention: v stored as 1 - v, w unchanged (see `nmcompare.io.mesh_files`).

Everything is elementwise float64 numpy arithmetic, written with 6 fixed decimals (OBJ,
PLY) or as float32 (glTF), so rerunning the script recreates every file byte for byte.
The glTF tangents go through `compute_tangents` (arccos, sums); a different numpy or libm
could in principle move a float64 last bit across a float32 rounding boundary.

Usage: python res/make_meshes.py [--out DIR]   (default: nmcompare/data/meshes)
"""

from __future__ import annotations

import argparse
import base64
import json
import struct
from pathlib import Path

import numpy as np

from nmcompare.core.meshes import CUBE_FACES
from nmcompare.core.tangents import compute_tangents, split_by_corner_tangents
from nmcompare.io.outputs import atomic_write

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "nmcompare" / "data" / "meshes"
BULGE = 0.15  # height of the panel's centre above its rim
HEADER = "# written by res/make_meshes.py; UVs: OpenGL convention (origin bottom-left)\n"


# ------------------------------------------------------------------------------ shapes


def _grid(nx: int, ny: int, x0: float, x1: float, y0: float, y1: float):
    """Vertices (row-major, y outer) and CCW-from-+z quads (a, b, c, d) of an nx x ny grid."""
    xs = x0 + (x1 - x0) * np.arange(nx + 1) / nx
    ys = y0 + (y1 - y0) * np.arange(ny + 1) / ny
    x, y = np.meshgrid(xs, ys)
    idx = np.arange((nx + 1) * (ny + 1)).reshape(ny + 1, nx + 1)
    quads = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], axis=-1).reshape(
        -1, 4
    )
    return x.ravel(), y.ravel(), quads


def _pillow(x: np.ndarray, y: np.ndarray, half_w: float, half_h: float):
    """Positions and unit normals of z = BULGE (1 - (x/half_w)^2) (1 - (y/half_h)^2)."""
    a, b = 1.0 - (x / half_w) ** 2, 1.0 - (y / half_h) ** 2
    z = BULGE * a * b
    dzdx = BULGE * (-2.0 * x / half_w**2) * b
    dzdy = BULGE * a * (-2.0 * y / half_h**2)
    n = np.stack([-dzdx, -dzdy, np.ones_like(x)], axis=1)
    n /= np.sqrt((n * n).sum(axis=1))[:, None]
    return np.stack([x, y, z], axis=1), n


def mirrored_panel(nx: int = 24, ny: int = 16):
    """(positions, normals, uvs, quads) of the mirrored panel (nx even: x = 0 is a column)."""
    x, y, quads = _grid(nx, ny, -1.5, 1.5, -1.0, 1.0)
    p, n = _pillow(x, y, 1.5, 1.0)
    u = np.where(x <= 0.0, (x + 1.5) / 1.5, (1.5 - x) / 1.5)
    uv = np.stack([u, (y + 1.0) / 2.0], axis=1)
    return p, n, uv, quads


def _quads_to_tris(quads: np.ndarray) -> np.ndarray:
    """The loader's rule: (a, b, c, d) -> (a, b, c), (a, c, d), in order."""
    return np.stack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]], axis=1).reshape(-1, 3)


def _first_use_order(p, n, uv, tangents, faces):
    """Vertices renumbered in order of first use by the faces (how OBJ files load)."""
    _, first = np.unique(faces.ravel(), return_index=True)
    order = faces.ravel()[np.sort(first)]
    new = np.empty(len(p), dtype=np.int64)
    new[order] = np.arange(len(order))
    return p[order], n[order], uv[order], tangents[order], new[faces]


def tangent_panel():
    """(positions, normals, uvs, tangents (V, 4), triangles) of the 8 x 4 glTF panel."""
    p, n, uv, quads = mirrored_panel(8, 4)
    tris = _quads_to_tris(quads)
    corner = compute_tangents(p, n, uv, tris, method="mikktspace")
    sp, sn, suv, st, sf = split_by_corner_tangents(p, n, uv, tris, corner)
    return _first_use_order(sp, sn, suv, st.astype(np.float64), sf.astype(np.int64))


# ----------------------------------------------------------------------------- writers


def _fmt(values) -> str:
    out = []
    for x in values:
        s = f"{float(x):.6f}"
        out.append("0.000000" if s == "-0.000000" else s)
    return " ".join(out)


def obj_text(positions, uvs, normals, faces, comment: str = "") -> str:
    """OBJ text. `faces`: polygons of (v, vt, vn) 0-based index triples, None = omitted."""
    lines = [HEADER] + [f"# {c}\n" for c in comment.splitlines()]
    lines += [f"v {_fmt(p)}\n" for p in positions]
    lines += [f"vt {_fmt(t)}\n" for t in uvs]
    lines += [f"vn {_fmt(n)}\n" for n in normals]
    for poly in faces:
        corners = []
        for v, t, n in poly:
            c = f"{v + 1}"
            if t is not None or n is not None:
                c += "/" + ("" if t is None else f"{t + 1}")
            if n is not None:
                c += f"/{n + 1}"
            corners.append(c)
        lines.append("f " + " ".join(corners) + "\n")
    return "".join(lines)


def _same_index(polys) -> list:
    """Polygons of vertex indices as (i, i, i) triples: v, vt and vn numbered alike."""
    return [[(int(i), int(i), int(i)) for i in poly] for poly in polys]


def ply_text(positions, normals, uvs, faces) -> str:
    head = [
        "ply",
        "format ascii 1.0",
        "comment written by res/make_meshes.py; UVs: OpenGL convention (origin bottom-left)",
        f"element vertex {len(positions)}",
        *[f"property float {c}" for c in ("x", "y", "z", "nx", "ny", "nz", "s", "t")],
        f"element face {len(faces)}",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    rows = [_fmt([*p, *n, *t]) for p, n, t in zip(positions, normals, uvs, strict=True)]
    rows += [f"{len(f)} " + " ".join(str(int(i)) for i in f) for f in faces]
    return "\n".join(head + rows) + "\n"


def gltf_document(meshes, nodes=None, interleave: bool = False):
    """(glTF JSON dict, binary buffer) for `meshes`: lists of primitive dicts.

    A primitive has `positions`, `faces` and optionally `normals`, `uvs` (OpenGL
    convention, written as glTF's u, 1 - v), `tangents` (V, 4) and `material` (index).
    `nodes` defaults to one node per mesh; roots are the nodes no node lists as a child.
    `interleave` puts each primitive's vertex attributes in one strided bufferView.
    """
    blob = bytearray()
    views, accessors = [], []

    def add_view(data: bytes, stride: int | None = None, target: int = 34962) -> int:
        while len(blob) % 4:
            blob.append(0)
        view = {"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)}
        if stride is not None:
            view["byteStride"] = stride
        view["target"] = target
        views.append(view)
        blob.extend(data)
        return len(views) - 1

    def add_accessor(view: int, offset: int, ctype: int, count: int, kind: str, arr=None):
        acc = {"bufferView": view, "componentType": ctype, "count": count, "type": kind}
        if offset:
            acc["byteOffset"] = offset
        if arr is not None:
            acc["min"] = [float(x) for x in arr.min(axis=0)]
            acc["max"] = [float(x) for x in arr.max(axis=0)]
        accessors.append(acc)
        return len(accessors) - 1

    doc_meshes, materials = [], 0
    for prims in meshes:
        out_prims = []
        for prim in prims:
            attrs = {"POSITION": np.asarray(prim["positions"], np.float32)}
            if prim.get("normals") is not None:
                attrs["NORMAL"] = np.asarray(prim["normals"], np.float32)
            if prim.get("uvs") is not None:
                uv = np.array(prim["uvs"], np.float64)
                uv[:, 1] = 1.0 - uv[:, 1]
                attrs["TEXCOORD_0"] = uv.astype(np.float32)
            if prim.get("tangents") is not None:
                attrs["TANGENT"] = np.asarray(prim["tangents"], np.float32)
            count = len(attrs["POSITION"])
            kinds = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}
            ids = {}
            if interleave:
                stride = sum(a.shape[1] * 4 for a in attrs.values())
                packed = np.concatenate(list(attrs.values()), axis=1).astype("<f4")
                view = add_view(packed.tobytes(), stride=stride)
                offset = 0
                for name, a in attrs.items():
                    extra = a if name == "POSITION" else None
                    ids[name] = add_accessor(view, offset, 5126, count, kinds[a.shape[1]], extra)
                    offset += a.shape[1] * 4
            else:
                for name, a in attrs.items():
                    view = add_view(a.astype("<f4").tobytes())
                    extra = a if name == "POSITION" else None
                    ids[name] = add_accessor(view, 0, 5126, count, kinds[a.shape[1]], extra)
            idx = np.asarray(prim["faces"], dtype="<u4").ravel()
            iview = add_view(idx.tobytes(), target=34963)
            out = {"attributes": ids, "indices": add_accessor(iview, 0, 5125, len(idx), "SCALAR")}
            out["mode"] = 4
            if prim.get("material") is not None:
                out["material"] = int(prim["material"])
                materials = max(materials, int(prim["material"]) + 1)
            out_prims.append(out)
        doc_meshes.append({"primitives": out_prims})
    if nodes is None:
        nodes = [{"mesh": i} for i in range(len(meshes))]
    children = {c for node in nodes for c in node.get("children", [])}
    doc = {
        "asset": {"version": "2.0", "generator": "nmcompare res/make_meshes.py"},
        "scene": 0,
        "scenes": [{"nodes": [i for i in range(len(nodes)) if i not in children]}],
        "nodes": nodes,
        "meshes": doc_meshes,
    }
    if materials:
        doc["materials"] = [
            {"name": f"material{i}", "pbrMetallicRoughness": {"metallicFactor": 0.0}}
            for i in range(materials)
        ]
    doc["accessors"] = accessors
    doc["bufferViews"] = views
    while len(blob) % 4:
        blob.append(0)
    doc["buffers"] = [{"byteLength": len(blob)}]
    return doc, bytes(blob)


def gltf_bytes(doc: dict, blob: bytes, binary: bool, bin_uri: str | None = None) -> bytes:
    """A .glb, or a .gltf with the buffer embedded as base64 (or at `bin_uri`)."""
    doc = json.loads(json.dumps(doc))
    if binary:
        js = json.dumps(doc, separators=(",", ":")).encode()
        js += b" " * (-len(js) % 4)
        body = struct.pack("<II", len(js), 0x4E4F534A) + js
        body += struct.pack("<II", len(blob), 0x004E4942) + blob
        return b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body
    doc["buffers"][0]["uri"] = (
        bin_uri or "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
    )
    return (json.dumps(doc, indent=1) + "\n").encode()


# -------------------------------------------------------------------------- the files


def _panel_obj() -> str:
    p, n, uv, quads = mirrored_panel()
    return obj_text(
        p, uv, n, _same_index(quads),
        "mirrored panel: u = (x + 1.5) / 1.5 for x <= 0, (1.5 - x) / 1.5 for x >= 0\n"
        "the seam x = 0 (u = 1) is shared; the right half's UVs are mirrored (w = -1)",
    )  # fmt: skip


def _cube_obj() -> str:
    pos, uvs, nrm, polys = [], [], [], []
    for k, (_, n, t) in enumerate(CUBE_FACES):
        n, t = np.array(n, float), np.array(t, float)
        b = np.cross(n, t)
        nrm.append(n)
        base = len(pos)
        for r in (0.0, 1.0):
            for s in (0.0, 0.5, 1.0):
                pos.append(n + (2 * s - 1) * t + (2 * r - 1) * b)
                uvs.append((1.0 - abs(2 * s - 1), r))
        for c in (0, 1):
            quad = (base + c, base + c + 1, base + c + 4, base + c + 3)
            polys.append([(i, i, k) for i in quad])
    return obj_text(
        pos, uvs, nrm, polys,
        "cube [-1, 1]^3, each face's right half mirrors its left half's UVs (u = 1 mid-face)",
    )  # fmt: skip


def _degenerate_uv_obj() -> str:
    x, y, quads = _grid(4, 4, -1.0, 1.0, -1.0, 1.0)
    p, n = _pillow(x, y, 1.0, 1.0)
    uv = [tuple(t) for t in np.stack([(x + 1) / 2, (y + 1) / 2], axis=1)]
    polys = _same_index(quads)
    special = {
        5: [(0.3, 0.3)] * 4,  # quad (1, 1): one UV for every corner, zero area
        10: [(0.5, 0.5), (0.6, 0.5), (0.7, 0.5), (0.55, 0.5)],  # quad (2, 2): on v = 0.5
        12: [(0.25, 0.8), (0.25, 0.85), (0.25, 0.95), (0.25, 0.9)],  # quad (0, 3): on u = 0.25
    }
    for q, corners in special.items():
        poly = []
        for (vi, _, ni), t in zip(polys[q], corners, strict=True):
            uv.append(t)
            poly.append((vi, len(uv) - 1, ni))
        polys[q] = poly
    return obj_text(
        p, uv, n, polys,
        "4 x 4 panel; quad 5: all corners one UV; quad 10: UVs on v = 0.5; quad 12: on u = 0.25",
    )  # fmt: skip


def _degenerate_tri_obj() -> str:
    x, y, quads = _grid(4, 4, -1.0, 1.0, -1.0, 1.0)
    p, _ = _pillow(x, y, 1.0, 1.0)
    uv = np.stack([(x + 1) / 2, (y + 1) / 2], axis=1)
    tris = [list(t) for t in _quads_to_tris(quads)]
    p = np.concatenate([p, p[[12]]])  # vertex 25: a copy of vertex 12's position
    uv = np.concatenate([uv, uv[[12]] + [0.01, 0.0]])
    extra = [
        [6, 6, 7],  # a repeated vertex index
        [12, 25, 13],  # two distinct vertices with bit-identical positions
        [0, 1, 2],  # three collinear vertices (the rim row y = -1 is straight)
    ]
    polys = [[(int(i), int(i), None) for i in t] for t in tris[:16] + extra + tris[16:]]
    return obj_text(
        p, uv, [], polys,
        "4 x 4 panel without normals; faces 16-18 have zero area: a repeated index,\n"
        "two bit-identical positions (v 13, v 26) and three collinear vertices",
    )  # fmt: skip


def _tangent_parallel_obj() -> str:
    x, y, quads = _grid(2, 2, -1.0, 1.0, -1.0, 1.0)
    pos = [tuple(q) for q in np.stack([x, y, np.zeros_like(x)], axis=1)]
    uv = [tuple(t) for t in np.stack([(x + 1) / 2, (y + 1) / 2], axis=1)]
    polys = [[(int(i), int(i), 0) for i in q] for q in quads]
    # The fin on y = 0 (vertices 3, 4, 5 of the floor), rising to z = 0.5, facing -y.
    for xi in (-1.0, 0.0, 1.0):
        pos.append((xi, 0.0, 0.5))
    for xi in (-1.0, 0.0, 1.0):
        uv.append((0.5, (xi + 1) / 2))  # bottom: u = 0.5
    for xi in (-1.0, 0.0, 1.0):
        uv.append((1.0, (xi + 1) / 2))  # top: u = 1, so u grows up the fin, along +z = N
    for c in (0, 1):
        polys.append(
            [(3 + c, 9 + c, 0), (4 + c, 10 + c, 0), (10 + c, 13 + c, 0), (9 + c, 12 + c, 0)]
        )
    return obj_text(
        pos, uv, [(0.0, 0.0, 1.0)], polys,
        "floor z = 0 with a fin on y = 0 facing -y; every vertex normal is +z and on the\n"
        "fin u grows along +z, so dp/du is parallel to the normal",
    )  # fmt: skip


def files() -> dict[str, bytes]:
    """Every file's name and exact bytes."""
    p, n, uv, t, f = tangent_panel()
    doc, blob = gltf_document(
        [[{"positions": p, "normals": n, "uvs": uv, "tangents": t, "faces": f, "material": 0}]]
    )
    return {
        "mirrored_panel.obj": _panel_obj().encode(),
        "mirrored_seam_cube.obj": _cube_obj().encode(),
        "degenerate_uv.obj": _degenerate_uv_obj().encode(),
        "degenerate_tri.obj": _degenerate_tri_obj().encode(),
        "tangent_parallel.obj": _tangent_parallel_obj().encode(),
        "tangent_panel.obj": obj_text(p, uv, n, _same_index(f), "8 x 4 mirrored panel").encode(),
        "tangent_panel.ply": ply_text(p, n, uv, f).encode(),
        "tangent_panel.gltf": gltf_bytes(doc, blob, binary=False),
        "tangent_panel.glb": gltf_bytes(doc, blob, binary=True),
    }


def _write(data: bytes, path: Path) -> None:
    """Write atomically (a temporary file in the same folder, then a rename)."""
    atomic_write(path, lambda temp: Path(temp).write_bytes(data))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name, data in files().items():
        _write(data, args.out / name)
        print(f"wrote {args.out / name} ({len(data)} bytes)")


if __name__ == "__main__":
    main()
