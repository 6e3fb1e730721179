"""Mesh files (.obj, .ply, .gltf, .glb) read into a `Mesh`, plus the tangents a glTF supplies.

The readers are small and written here, not trimesh's, because trimesh 5.2 loses what
normal mapping needs: `trimesh.load(..., force="mesh")` silently replaces the file's
vertex normals with computed ones (`Scene.dump` copies the meshes without the cache that
holds them), `maintain_order=True` keeps one UV per OBJ position (UV seams lost), glTF
TEXCOORD_0 is only read on primitives that have a material, glTF TANGENT is dropped, and
PLY quads are split in a different face order from OBJ quads. The tests hold these
readers to trimesh where trimesh is right (positions, UVs, the glTF V flip).

Rules shared by every format:

Vertices
    Nothing is welded or merged. OBJ: one vertex per distinct `v/vt/vn` index triple, in
    order of first use by a face (unused `v` lines are dropped). PLY: the file's vertices,
    in order (split only when per-corner `texcoord` lists give one vertex several UVs).
    glTF: each primitive's vertices in accessor order, primitives concatenated in the
    order of a pre-order walk of the scene's node tree (roots in `scenes[scene].nodes`
    order, children in `children` order, a mesh's primitives in order); each primitive
    brings its whole accessors, so primitives sharing one vertex buffer each get a copy.
    Point and line primitives are skipped.
Triangulation
    A polygon with corners (c0, c1, ..., ck) becomes the fan (c0, c1, c2), (c0, c2, c3),
    ..., (c0, ck-1, ck), in file order; a quad (a, b, c, d) gives (a, b, c), (a, c, d),
    split along a-c. glTF strips and fans follow the glTF spec's orders.
UVs
    Always returned in the OpenGL convention (origin bottom-left, v up). OBJ and PLY
    already use it and are kept as they are; glTF's top-left UVs become (u, 1 - v). PLY
    UV properties are found under `u`/`v`, `s`/`t`, `texture_u`/`texture_v` or
    `texture_s`/`texture_t` (first pair present), or per-corner `texcoord` face lists.
    glTF uses the TEXCOORD set the material's normalTexture names (`texCoord`, default 0);
    KHR_texture_transform is not applied.
Normals
    The file's vertex normals where it has them, normalised. A vertex without one gets the
    angle-weighted sum (corner angle times unit face normal, Thürmer and Wüthrich 1998) of
    the triangles that use its position index in the file (an OBJ `v` line, a PLY vertex,
    a glTF vertex), normalised. Angle weights make the result independent of how a planar
    polygon is triangulated; grouping by position index means a UV seam over one `v` does
    not crease the shading, while nothing is welded by position: a flat-shaded OBJ whose
    faces have their own `v` lines stays faceted. Zero-area triangles add nothing. A
    zero-length normal, read or computed, becomes the unit normal of the first
    non-degenerate triangle (lowest face index) using that position index, else (0, 0, 1).
glTF node transforms
    Positions by the node's world matrix, normals by its inverse transpose (renormalised),
    tangents by its linear part (renormalised) with w times sign(det); a mirroring matrix
    also reverses winding, as `nmcompare.meshes.transformed` does.
Supplied tangents (glTF TANGENT) and the V flip
    glTF's normalTexture has "+X right, +Y up" in the *image*, and its bitangent
    `B = w * cross(N, T)` is the world direction that +Y maps to: image up. glTF's v grows
    image-down, so image up is -v_gltf = +v_opengl (v_opengl = 1 - v_gltf), which is
    exactly what B means in `nmcompare.conventions`. T (the +u direction) and N do not
    change with the flip either, so w is kept as it is, NOT negated. This is what Blender's
    glTF exporter does (it writes MikkTSpace's bitangent_sign, computed on bottom-left
    UVs, unchanged while writing u, 1 - v); negating w would be right only for a file whose
    B pointed toward +v_gltf, which the spec rules out. Tangents are normalised, w becomes
    its sign; they are not re-orthogonalised against N. Only vertices that faces use must
    have a valid tangent (finite, non-zero, w != 0); unused ones become (1, 0, 0, 1).
"""

from __future__ import annotations

import json
import re
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nmcompare import inputs
from nmcompare.errors import UserError, cut, quote
from nmcompare.meshes import Mesh, transformed_tangents

__all__ = ["FORMATS", "LoadedMesh", "load_mesh_file"]

FORMATS = (".obj", ".ply", ".gltf", ".glb")


@dataclass(frozen=True)
class LoadedMesh:
    mesh: Mesh
    tangents: np.ndarray | None  # (V, 4) float64 from the file (glTF TANGENT), else None
    parts: np.ndarray | None = None
    """(F,) int: the part of each face (a glTF triangle primitive instance, in reading
    order; an OBJ `usemtl` material, in order of first use); None for PLY."""
    part_info: tuple[tuple[str, object], ...] = ()
    """Per part: (label, material), the material a glTF material index (or None) or an OBJ
    material name (or None before any `usemtl`)."""


class _Bad(Exception):
    """A parse problem, described as a phrase; turned into a UserError with the file's name."""


@dataclass
class _Raw:
    """What a reader found, before normals are completed and everything is validated."""

    positions: np.ndarray  # (V, 3)
    normals: np.ndarray  # (V, 3), rows where has_normal is False are ignored
    has_normal: np.ndarray  # (V,) bool
    uvs: np.ndarray | None  # (V, 2) OpenGL convention, None when the file has none
    has_uv: np.ndarray | None  # (V,) bool, where uvs is not None
    faces: np.ndarray  # (F, 3) int64
    tangents: np.ndarray | None  # (V, 4)
    tangent_gap: str | None  # why tangents is None for a glTF (which primitive lacks them)
    group: np.ndarray  # (V,) int: the file's position index (OBJ v, PLY vertex) of each vertex
    describe: Callable[[int], str]  # vertex index -> where it comes from in the file
    part: np.ndarray | None = None  # (F,) part index per face (see LoadedMesh.parts)
    part_info: tuple[tuple[str, object], ...] = ()


def load_mesh_file(
    path: Path, where: str, *, need_uvs: bool = True, need_tangents: bool = False
) -> LoadedMesh:
    """Read a mesh file into a `Mesh` (see the module docstring for every rule).

    `where` prefixes every error (e.g. "scenes/x.yaml: objects[0].mesh"). `need_uvs`:
    a mesh without UVs is an error, else it gets zero UVs. `need_tangents`: the file must
    supply tangents (glTF TANGENT on every primitive). `tangents` in the result is the
    file's tangents whenever it has usable ones, whatever `need_tangents` says.
    Every problem raises `UserError`, one sentence naming the file and the fix.
    """
    path = Path(path)
    name = f"mesh file '{path}'"
    ext = path.suffix.lower()
    if ext not in FORMATS:
        raise UserError(
            f"{where}: {name} has an unsupported extension '{path.suffix}'; "
            f"use one of {', '.join(FORMATS)}."
        )
    try:
        data = inputs.read_regular(path)  # a FIFO is refused, not waited on
    except inputs.NotRegular as exc:
        raise UserError(
            f"{where}: {name} is {exc.kind}, not a regular file; point the key at a mesh file."
        ) from None
    except OSError as exc:
        raise UserError(
            f"{where}: cannot read {name} ({exc.strerror or exc}); check the path and "
            f"its permissions."
        ) from None
    kind = {".obj": "OBJ", ".ply": "PLY", ".gltf": "glTF", ".glb": "GLB"}[ext]
    if ext != ".glb" and data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]  # a UTF-8 byte-order mark would hide the first line or key
    try:
        if ext == ".obj":
            raw = _read_obj(data)
        elif ext == ".ply":
            raw = _read_ply(data)
        else:
            raw = _read_gltf(data, path, binary=ext == ".glb")
    except _Bad as exc:
        raise UserError(
            f"{where}: {name} is not a valid {kind} file ({cut(exc, 300)}); re-export it."
        ) from None
    except (
        AttributeError, KeyError, IndexError, TypeError, ValueError, ArithmeticError, MemoryError,
        RecursionError,
    ) as exc:  # fmt: skip
        # Structure the readers did not expect (a number where a list belongs, say).
        raise UserError(
            f"{where}: {name} is not a valid {kind} file ({type(exc).__name__}: {cut(exc)}); "
            "re-export it."
        ) from None
    return _finish(raw, where, name, need_uvs, need_tangents)


# ------------------------------------------------------------------------ shared finish


def _first_bad(a: np.ndarray) -> int | None:
    bad = ~np.isfinite(a).reshape(len(a), -1).all(axis=1)
    return int(np.flatnonzero(bad)[0]) if bad.any() else None


def _face_normals(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    p = positions[faces]
    return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def _unit(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows scaled to unit length (max-abs prescale avoids under/overflow); (rows, nonzero)."""
    m = np.max(np.abs(a), axis=1, keepdims=True)
    s = a / np.where(m > 0, m, 1.0)
    length = np.linalg.norm(s, axis=1, keepdims=True)
    ok = length[:, 0] > 0
    return np.where(ok[:, None], s / np.where(length > 0, length, 1.0), 0.0), ok


def _finish(raw: _Raw, where: str, name: str, need_uvs: bool, need_tangents: bool):
    nv = len(raw.positions)
    faces = raw.faces
    if len(faces) == 0:
        raise UserError(
            f"{where}: {name} has no faces (triangles or polygons); export the mesh with "
            f"its faces, not as points or lines."
        )
    for label, arr, mask in (
        ("position", raw.positions, None),
        ("normal", raw.normals, raw.has_normal),
        ("texture coordinate", raw.uvs, raw.has_uv),
    ):
        if arr is None:
            continue
        check = arr if mask is None else np.where(mask[:, None], arr, 0.0)
        bad = _first_bad(check)
        if bad is not None:
            raise UserError(
                f"{where}: {name} has a NaN or infinite {label} at vertex {bad} "
                f"({raw.describe(bad)}); fix or re-export the mesh."
            )

    if raw.uvs is None or not raw.has_uv.all():
        if need_uvs:
            detail = (
                "no texture coordinates"
                if raw.uvs is None or not raw.has_uv.any()
                else f"no texture coordinates at vertex "
                f"{int(np.flatnonzero(~raw.has_uv)[0])} "
                f"({raw.describe(int(np.flatnonzero(~raw.has_uv)[0]))})"
            )
            raise UserError(
                f"{where}: {name} has {detail}, and normal mapping needs UVs; re-export "
                f"the mesh with UVs (texture coordinates) on every vertex."
            )
        uvs = np.zeros((nv, 2)) if raw.uvs is None else np.where(raw.has_uv[:, None], raw.uvs, 0)
    else:
        uvs = raw.uvs

    positions = np.ascontiguousarray(raw.positions, dtype=np.float64)
    fn = _face_normals(positions, faces)
    normals = np.where(raw.has_normal[:, None], raw.normals, 0.0)
    missing = ~raw.has_normal
    _, group = np.unique(raw.group, return_inverse=True)
    group = group.ravel()
    ng = int(group.max()) + 1 if nv else 0
    gf = group[faces]
    fn_unit, fn_ok = _unit(fn)
    if missing.any():
        acc = np.zeros((ng, 3))
        corners = positions[faces]
        for k in range(3):
            a = corners[:, (k + 1) % 3] - corners[:, k]
            b = corners[:, (k + 2) % 3] - corners[:, k]
            angle = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))
            np.add.at(acc, gf[:, k], angle[:, None] * fn_unit)
        normals = np.where(missing[:, None], acc[group], normals)
    normals, ok = _unit(normals)
    if not ok.all():
        first = np.full(ng, len(faces), dtype=np.int64)
        good = np.flatnonzero(fn_ok)
        for k in range(3):
            np.minimum.at(first, gf[good, k], good)
        first = first[group]
        has = first < len(faces)
        fallback = np.where(
            has[:, None], fn_unit[np.minimum(first, len(faces) - 1)], np.array([0.0, 0.0, 1.0])
        )
        normals = np.where(ok[:, None], normals, fallback)

    tangents = raw.tangents
    gap = raw.tangent_gap
    if tangents is not None:
        # Only the tangents of vertices that faces use must be valid; others become +x.
        used = np.zeros(nv, dtype=bool)
        used[faces.ravel()] = True
        tangents = np.where(used[:, None], tangents, np.array([1.0, 0.0, 0.0, 1.0]))
        bad = _first_bad(tangents)
        xyz, t_ok = _unit(np.nan_to_num(tangents[:, :3]) if bad is not None else tangents[:, :3])
        zero_w = tangents[:, 3] == 0
        if bad is not None:
            gap = f"a NaN or infinite TANGENT at vertex {bad} ({raw.describe(bad)})"
        elif not t_ok.all() or zero_w.any():
            i = int(np.flatnonzero(~t_ok | zero_w)[0])
            gap = f"a zero TANGENT or w = 0 at vertex {i} ({raw.describe(i)})"
        if gap is not None:
            tangents = None
        else:
            tangents = np.concatenate([xyz, np.where(tangents[:, 3:] < 0, -1.0, 1.0)], axis=1)
    if need_tangents and tangents is None:
        why = gap or "no glTF TANGENT attribute (only .gltf and .glb files can supply them)"
        raise UserError(
            f"{where}: `tangents: supplied` needs tangents from the file, but {name} has "
            f"{why}; use `tangents: mikktspace` (what glTF viewers compute) instead."
        )
    mesh = Mesh(
        positions,
        np.ascontiguousarray(normals, dtype=np.float64),
        np.ascontiguousarray(uvs, dtype=np.float64),
        np.ascontiguousarray(faces, dtype=np.int64),
    )
    return LoadedMesh(
        mesh,
        None if tangents is None else tangents.astype(np.float64),
        None if raw.part is None else np.asarray(raw.part, np.int64),
        raw.part_info,
    )


def _fan(corners: list[int]) -> list[tuple[int, int, int]]:
    """Polygon (c0, c1, ..., ck) -> triangles (c0, ci, ci+1), i = 1..k-1."""
    return [(corners[0], corners[i], corners[i + 1]) for i in range(1, len(corners) - 1)]


# ---------------------------------------------------------------------------------- OBJ


def _obj_index(token: str, count: int, kind: str, lineno: int) -> int:
    try:
        i = int(token)
    except ValueError:
        raise _Bad(f"line {lineno}: {quote(token)} is not a {kind} index") from None
    j = i - 1 if i > 0 else count + i
    if i == 0 or not 0 <= j < count:
        raise _Bad(f"line {lineno}: {kind} index {i} is out of range (1..{count})")
    return j


def _read_obj(data: bytes) -> _Raw:
    text = data.decode("utf-8", errors="replace").replace("\\\r\n", " ").replace("\\\n", " ")
    v, vt, vn = [], [], []
    keys: dict[tuple[int, int, int], int] = {}
    tris: list[tuple[int, int, int]] = []
    tri_part: list[int] = []
    materials: dict[str | None, int] = {}  # usemtl name -> part, in order of first use
    current: str | None = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        parts = line.split("#", 1)[0].split()
        if not parts:
            continue
        tag = parts[0]
        if tag == "usemtl":
            current = " ".join(parts[1:]) or None
            continue
        try:
            if tag == "v":
                v.append([float(x) for x in parts[1:4]])
                if len(v[-1]) != 3:
                    raise ValueError
            elif tag == "vt":
                uv = [float(x) for x in parts[1:3]]
                if not uv:
                    raise ValueError
                vt.append(uv if len(uv) == 2 else [uv[0], 0.0])
            elif tag == "vn":
                vn.append([float(x) for x in parts[1:4]])
                if len(vn[-1]) != 3:
                    raise ValueError
        except ValueError:
            bad = f"{quote(line.strip())} is not a valid {quote(tag)} line"
            raise _Bad(f"line {lineno}: {bad}") from None
        if tag != "f":
            continue
        if len(parts) < 4:
            raise _Bad(f"line {lineno}: a face needs at least 3 corners")
        corners = []
        for tok in parts[1:]:
            fields = tok.split("/")
            if len(fields) > 3 or not fields[0]:
                raise _Bad(f"line {lineno}: {quote(tok)} is not a face corner")
            vi = _obj_index(fields[0], len(v), "vertex", lineno)
            ti = (
                _obj_index(fields[1], len(vt), "texture", lineno)
                if len(fields) > 1 and fields[1]
                else -1
            )
            ni = (
                _obj_index(fields[2], len(vn), "normal", lineno)
                if len(fields) > 2 and fields[2]
                else -1
            )
            key = (vi, ti, ni)
            if key not in keys:
                keys[key] = len(keys)
            corners.append(keys[key])
        fan = _fan(corners)
        tris += fan
        tri_part += [materials.setdefault(current, len(materials))] * len(fan)
    k = np.array(list(keys), dtype=np.int64).reshape(-1, 3)
    pos = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    tex = np.asarray(vt, dtype=np.float64).reshape(-1, 2)
    nrm = np.asarray(vn, dtype=np.float64).reshape(-1, 3)
    has_uv = k[:, 1] >= 0
    has_n = k[:, 2] >= 0

    def describe(i: int) -> str:
        vi, ti, ni = (int(x) for x in k[i])
        out = f"v {vi + 1}"
        out += f", vt {ti + 1}" if ti >= 0 else ""
        out += f", vn {ni + 1}" if ni >= 0 else ""
        return out + " in the file's 1-based numbering"

    return _Raw(
        positions=pos[k[:, 0]],
        normals=nrm[np.maximum(k[:, 2], 0)] if len(nrm) else np.zeros((len(k), 3)),
        has_normal=has_n,
        uvs=tex[np.maximum(k[:, 1], 0)] if has_uv.any() else None,
        has_uv=has_uv if has_uv.any() else None,
        faces=np.asarray(tris, dtype=np.int64).reshape(-1, 3),
        tangents=None,
        tangent_gap=None,
        group=k[:, 0],
        describe=describe,
        part=np.asarray(tri_part, dtype=np.int64),
        part_info=tuple(
            (f"usemtl {name}" if name is not None else "(no usemtl)", name) for name in materials
        ),
    )


# ---------------------------------------------------------------------------------- PLY

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_PLY_UV_NAMES = (("u", "v"), ("s", "t"), ("texture_u", "texture_v"), ("texture_s", "texture_t"))


def _ply_type(name: str) -> str:
    if name not in _PLY_TYPES:
        raise _Bad(f"unknown property type {quote(name)}")
    return _PLY_TYPES[name]


def _ply_header(data: bytes):
    end = re.search(rb"end_header[ \t]*\r?\n", data)
    if not data.startswith(b"ply") or end is None:
        raise _Bad("no 'ply ... end_header' header")
    lines = data[: end.start()].decode("ascii", errors="replace").splitlines()
    fmt, elements = None, []
    for line in lines[1:]:
        p = line.split()
        if not p or p[0] in ("comment", "obj_info"):
            continue
        if p[0] == "format" and len(p) >= 2:
            fmt = p[1]
        elif p[0] == "element" and len(p) == 3:
            # A count is checked against the file's size before anything is allocated: every
            # element takes at least one byte (binary) or one token (ASCII).
            if not re.fullmatch(r"[0-9]{1,19}", p[2]) or int(p[2]) > len(data):
                raise _Bad(
                    f"element {quote(p[1])} has count {quote(p[2])}, not a whole number up to "
                    f"the file's {len(data)} bytes"
                )
            elements.append((p[1], int(p[2]), []))
        elif p[0] == "property" and elements:
            if p[1] == "list" and len(p) == 5:
                elements[-1][2].append((p[4], _ply_type(p[3]), _ply_type(p[2])))
            elif len(p) == 3:
                elements[-1][2].append((p[2], _ply_type(p[1]), None))
            else:
                raise _Bad(f"bad header line {quote(line)}")
        else:
            raise _Bad(f"bad header line {quote(line)}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise _Bad(f"unknown format {quote(fmt)}")
    return fmt, elements, end.end()


def _ply_elements(data: bytes) -> dict[str, dict[str, object]]:
    """Every element's properties: scalars as arrays, lists as lists of arrays."""
    fmt, elements, start = _ply_header(data)
    out: dict[str, dict[str, object]] = {}
    if fmt == "ascii":
        tokens = data[start:].split()
        pos = 0
        for name, count, props in elements:
            cols: dict[str, list] = {p[0]: [] for p in props}
            if all(p[2] is None for p in props):
                n = count * len(props)
                if pos + n > len(tokens):
                    raise _Bad(f"element {quote(name)} is cut short")
                block = np.array(tokens[pos : pos + n], dtype=np.float64).reshape(count, -1)
                pos += n
                out[name] = {p[0]: block[:, j] for j, p in enumerate(props)}
                continue
            for _ in range(count):
                for pname, _t, ctype in props:
                    if ctype is None:
                        cols[pname].append(float(tokens[pos]))
                        pos += 1
                    else:
                        c = int(tokens[pos])
                        cols[pname].append(np.array(tokens[pos + 1 : pos + 1 + c], np.float64))
                        pos += 1 + c
            if pos > len(tokens):
                raise _Bad(f"element {quote(name)} is cut short")
            out[name] = {
                p[0]: (np.array(cols[p[0]]) if p[2] is None else cols[p[0]]) for p in props
            }
        return out
    bo = "<" if fmt == "binary_little_endian" else ">"
    pos = start
    for name, count, props in elements:
        if all(p[2] is None for p in props):
            dt = np.dtype([(p[0], bo + p[1]) for p in props])
            if pos + dt.itemsize * count > len(data):
                raise _Bad(f"element {quote(name)} is cut short")
            rec = np.frombuffer(data, dtype=dt, count=count, offset=pos)
            pos += dt.itemsize * count
            out[name] = {p[0]: rec[p[0]].astype(np.float64) for p in props}
            continue
        fast = _ply_uniform_rows(data, pos, count, props, bo)
        if fast is not None:
            out[name], pos = fast
            continue
        cols = {p[0]: [] for p in props}
        for _ in range(count):
            for pname, t, ctype in props:
                if ctype is None:
                    sz = np.dtype(t).itemsize
                    cols[pname].append(float(np.frombuffer(data, bo + t, 1, pos)[0]))
                    pos += sz
                else:
                    csz, isz = np.dtype(ctype).itemsize, np.dtype(t).itemsize
                    c = int(np.frombuffer(data, bo + ctype, 1, pos)[0])
                    cols[pname].append(np.frombuffer(data, bo + t, c, pos + csz).astype(float))
                    pos += csz + c * isz
        out[name] = {p[0]: (np.array(cols[p[0]]) if p[2] is None else cols[p[0]]) for p in props}
    return out


def _ply_uniform_rows(data: bytes, pos: int, count: int, props, bo: str):
    """Binary rows whose lists all have the first row's lengths (all triangles, say), read
    in one go: ({name: array}, end offset), or None when the rows differ."""
    fields, p = [], pos
    for pname, t, ctype in props:
        if ctype is None:
            fields.append((pname, bo + t))
            p += np.dtype(t).itemsize
        else:
            if p + np.dtype(ctype).itemsize > len(data):
                return None
            c = int(np.frombuffer(data, bo + ctype, 1, p)[0])
            fields += [(pname + "\0count", bo + ctype), (pname, bo + t, (c,))]
            p += np.dtype(ctype).itemsize + c * np.dtype(t).itemsize
    dt = np.dtype(fields)
    if count == 0 or pos + dt.itemsize * count > len(data):
        return None
    rec = np.frombuffer(data, dtype=dt, count=count, offset=pos)
    for pname, _t, ctype in props:
        if ctype is not None and (rec[pname + "\0count"] != rec.dtype[pname].shape[0]).any():
            return None
    cols = {pname: rec[pname].astype(np.float64) for pname, _t, _c in props}
    return cols, pos + dt.itemsize * count


def _fan_rows(rows: np.ndarray, nv: int) -> np.ndarray:
    """`_fan` for every face at once when all have the same corner count (binary files read
    as one record array): the same triangles in the same order and the same errors as the
    per-face loop, without a Python step per face (1M triangles: 2.5 s of the load)."""
    count, k = rows.shape
    if k < 3:
        raise _Bad("face 0 has fewer than 3 corners")
    if not np.isfinite(rows).all():
        raise _Bad(f"face {int(np.argmin(np.isfinite(rows).all(1)))} has a non-finite index")
    idx = rows.astype(np.int64)  # truncates as int() does
    bad = ((idx < 0) | (idx >= nv)).any(1)
    if bad.any():
        raise _Bad(f"face {int(np.argmax(bad))} indexes outside the {nv} vertices")
    first = np.broadcast_to(idx[:, :1], (count, k - 2))
    return np.stack([first, idx[:, 1:-1], idx[:, 2:]], axis=-1).reshape(-1, 3)


def _read_ply(data: bytes) -> _Raw:
    try:
        el = _ply_elements(data)
    except (ValueError, IndexError, struct.error) as exc:
        if isinstance(exc, _Bad):
            raise
        raise _Bad(f"the data does not match the header ({exc})") from None
    vert = el.get("vertex")
    if vert is None or not all(c in vert for c in "xyz"):
        raise _Bad("no 'vertex' element with x, y and z")
    pos = np.stack([vert[c] for c in "xyz"], axis=1)
    nv = len(pos)
    has_n = all(c in vert for c in ("nx", "ny", "nz"))
    nrm = np.stack([vert[c] for c in ("nx", "ny", "nz")], axis=1) if has_n else np.zeros((nv, 3))
    uv = None
    for a, b in _PLY_UV_NAMES:
        if a in vert and b in vert:
            uv = np.stack([vert[a], vert[b]], axis=1)
            break
    face = el.get("face", {})
    lists = face.get("vertex_indices", face.get("vertex_index", []))
    corner_uv = face.get("texcoord") if uv is None else None
    src: list[int] = []  # per output vertex: the PLY vertex it copies
    keys: dict[tuple, int] = {}
    tris: list[tuple[int, int, int]] = []
    uvs_out: list = []
    uniform = isinstance(lists, np.ndarray) and lists.ndim == 2 and corner_uv is None and len(lists)
    for fi, poly in enumerate([] if uniform else lists):
        idx = [int(x) for x in poly]
        if len(idx) < 3:
            raise _Bad(f"face {fi} has fewer than 3 corners")
        if min(idx) < 0 or max(idx) >= nv:
            raise _Bad(f"face {fi} indexes outside the {nv} vertices")
        if corner_uv is not None:
            tc = np.asarray(corner_uv[fi], dtype=np.float64)
            if tc.shape != (2 * len(idx),):
                raise _Bad(f"face {fi} has {len(tc)} texcoord values for {len(idx)} corners")
            corners = []
            for j, vi in enumerate(idx):
                key = (vi, tc[2 * j], tc[2 * j + 1])
                if key not in keys:
                    keys[key] = len(src)
                    src.append(vi)
                    uvs_out.append((tc[2 * j], tc[2 * j + 1]))
                corners.append(keys[key])
            idx = corners
        tris += _fan(idx)
    if uniform:
        faces = _fan_rows(lists, nv)
    else:
        faces = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    if corner_uv is not None:
        s = np.asarray(src, dtype=np.int64)
        pos, nrm, uv = pos[s], nrm[s], np.asarray(uvs_out, dtype=np.float64).reshape(-1, 2)
    else:
        s = np.arange(nv)

    def describe(i: int) -> str:
        return f"PLY vertex {int(s[i])}, 0-based"

    return _Raw(
        positions=pos,
        normals=nrm,
        has_normal=np.full(len(pos), has_n),
        uvs=uv,
        has_uv=None if uv is None else np.ones(len(pos), bool),
        faces=faces,
        tangents=None,
        tangent_gap=None,
        group=s,
        describe=describe,
    )


# --------------------------------------------------------------------------------- glTF

_GLTF_COMPONENTS = {5120: "i1", 5121: "u1", 5122: "i2", 5123: "u2", 5125: "u4", 5126: "f4"}
_GLTF_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_SUPPORTED_REQUIRED = {"KHR_mesh_quantization"}


_MAX_ACCESSOR_COUNT = 1 << 28  # a quarter billion elements: beyond any mesh we can render
_MAX_VERTICES = 1 << 28  # over all primitives and instances together
_MAX_NODE_DEPTH = 1000  # node hierarchies (skeletons included) are far shallower
_MAX_INSTANCES = 1 << 16  # a node tree sharing children can otherwise multiply exponentially
_MAX_BYTES = 1 << 62  # byte offsets and lengths


def _int(value, what: str, hi: int = _MAX_BYTES, lo: int = 0) -> int:
    """A JSON integer in lo..hi: JSON gives floats (1.5, 1e400 = Infinity, NaN), bools and
    strings as well, which `int()` would round, overflow on, or take as 0/1."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise _Bad(f"{what} is {quote(value)}, not an integer in {lo}..{hi}")
    return value


def _item(seq, index, what: str):
    """seq[index] for a JSON index: a whole number in range (no negative indexing)."""
    if not isinstance(seq, list):
        raise _Bad(f"{what} refers to a missing or malformed list")
    if not seq:
        raise _Bad(f"{what} is {quote(index)}, but the list it indexes is empty")
    return seq[_int(index, what, len(seq) - 1)]


_ATTRIBUTE_WIDTH = {"POSITION": 3, "NORMAL": 3, "TANGENT": 4, "TEXCOORD": 2}


def _glb_chunks(data: bytes) -> tuple[dict, bytes | None]:
    if data[:4] != b"glTF":
        raise _Bad("no 'glTF' magic at the start")
    if len(data) < 20:
        raise _Bad("the file is too short")
    version, length = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise _Bad(f"GLB version {version}, only version 2 is supported")
    pos, js, binary = 12, None, None
    while pos + 8 <= min(length, len(data)):
        clen, ctype = struct.unpack_from("<II", data, pos)
        chunk = data[pos + 8 : pos + 8 + clen]
        if len(chunk) != clen:
            raise _Bad("a chunk is cut short")
        if ctype == 0x4E4F534A and js is None:
            js = chunk
        elif ctype == 0x004E4942 and binary is None:
            binary = chunk
        pos += 8 + clen
    if js is None:
        raise _Bad("no JSON chunk")
    return _json(js), binary


def _json(raw: bytes) -> dict:
    try:
        doc = json.loads(raw.rstrip(b"\0 ").decode("utf-8"))  # some writers pad with NUL
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _Bad(f"bad JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise _Bad("the JSON is not an object")
    return doc


def _buffers(doc: dict, path: Path, glb_bin: bytes | None) -> list[bytes]:
    out = []
    buffers = doc.get("buffers", [])
    if not isinstance(buffers, list):
        raise _Bad("'buffers' is not a list")
    for i, buf in enumerate(buffers):
        if not isinstance(buf, dict):
            raise _Bad(f"buffers[{i}] is not an object")
        uri = buf.get("uri")
        length = _int(buf.get("byteLength", 0), f"buffers[{i}].byteLength")
        if uri is not None and not isinstance(uri, str):
            raise _Bad(f"buffers[{i}].uri is {quote(uri)}, not a string")
        if uri is None:
            if i != 0 or glb_bin is None:
                raise _Bad(f"buffers[{i}] has no uri and there is no GLB BIN chunk")
            blob = glb_bin
        elif uri.startswith("data:"):
            try:
                _, blob = inputs.data_uri(uri)
            except ValueError as exc:
                raise _Bad(f"buffers[{i}] has {exc}") from None
        else:
            try:
                target = inputs.confined(path.parent, uri)
            except ValueError as exc:
                raise _Bad(f"buffers[{i}].uri {quote(uri)} is refused: {exc}") from None
            try:  # only the bytes the buffer declares; a FIFO is refused, not waited on
                blob = inputs.read_regular(target, length=length)
            except OSError as exc:
                raise _Bad(
                    f"cannot read buffers[{i}] {quote(str(target))} ({exc.strerror or exc})"
                ) from None
        if len(blob) < length:
            raise _Bad(f"buffers[{i}] is shorter than its byteLength")
        out.append(blob)
    return out


def _accessor(doc: dict, buffers: list[bytes], index: int) -> np.ndarray:
    """Accessor `index` as a (count, width) float64 array (normalised ints scaled)."""
    acc = _item(doc.get("accessors"), index, "an accessor index")
    try:
        ctype = _GLTF_COMPONENTS[acc["componentType"]]
        width = _GLTF_WIDTH[acc["type"]]
        count = _int(acc["count"], "count", _MAX_ACCESSOR_COUNT)
        if "bufferView" in acc:
            out = _view_elements(doc, buffers, acc["bufferView"], acc, ctype, width, count)
            out = out.astype(np.float64)
        else:  # zeros (sparse values aside): no larger than the data the file carries
            available = sum(len(b) for b in buffers)
            if count > max(available, 1 << 16):
                raise _Bad(
                    f"count {count} has no bufferView and exceeds the {available} bytes of "
                    "the file's buffers"
                )
            out = np.zeros((count, width), dtype=np.float64)
        if "sparse" in acc:
            sp = acc["sparse"]
            n = _int(sp["count"], "sparse.count", count)
            idt = _GLTF_COMPONENTS[sp["indices"]["componentType"]]
            ids = _view_elements(
                doc, buffers, sp["indices"]["bufferView"], sp["indices"], idt, 1, n
            )
            vals = _view_elements(
                doc, buffers, sp["values"]["bufferView"], sp["values"], ctype, width, n
            )
            ids = ids[:, 0].astype(np.int64)
            if n and (ids.min() < 0 or ids.max() >= count):
                raise _Bad(f"sparse indices reach outside the {count} elements")
            out[ids] = vals
        if acc.get("normalized") and ctype != "f4":
            info = np.iinfo(np.dtype(ctype))
            out = np.maximum(out / info.max, -1.0)
        return out
    except _Bad as exc:
        raise _Bad(f"accessors[{index}] cannot be read ({exc})") from None
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise _Bad(
            f"accessors[{index}] cannot be read ({exc.__class__.__name__}: {cut(exc)})"
        ) from None


def _view_elements(doc, buffers, view_index, holder, ctype, width, count) -> np.ndarray:
    view = _item(doc.get("bufferViews"), view_index, "bufferView")
    blob = _item(buffers, view["buffer"], "bufferView.buffer")
    view_offset = _int(view.get("byteOffset", 0), "bufferView.byteOffset")
    base = view_offset + _int(holder.get("byteOffset", 0), "byteOffset")
    item = np.dtype("<" + ctype).itemsize
    elem = item * width
    stride = _int(view.get("byteStride", elem), "byteStride") or elem
    if "byteStride" in view and not (elem <= stride <= 252 and stride % 4 == 0):
        raise ValueError(f"byteStride {stride} is not a multiple of 4 in {elem}..252")
    end = view_offset + _int(view["byteLength"], "bufferView.byteLength")
    if count and base + stride * (count - 1) + elem > min(end, len(blob)):
        raise ValueError("the data runs past its bufferView")
    if count == 0:
        return np.zeros((0, width))
    # Column padding of matrices (MAT2/MAT3 of 1- and 2-byte types) is not handled.
    rows = np.lib.stride_tricks.as_strided(
        np.frombuffer(blob, dtype=np.uint8, count=stride * (count - 1) + elem, offset=base),
        shape=(count, elem),
        strides=(stride, 1),
    )
    return np.ascontiguousarray(rows).view("<" + ctype).reshape(count, width)


def _node_matrix(node: dict) -> np.ndarray:
    if not isinstance(node, dict):
        raise _Bad("a node is not an object")
    if "matrix" in node:
        return np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T  # column-major
    t = np.eye(4)
    t[:3, 3] = node.get("translation", (0.0, 0.0, 0.0))
    x, y, z, w = node.get("rotation", (0.0, 0.0, 0.0, 1.0))
    r = np.eye(4)
    r[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    s = np.diag([*node.get("scale", (1.0, 1.0, 1.0)), 1.0])
    return t @ r @ s


def _mesh_instances(doc: dict) -> list[tuple[int, np.ndarray]]:
    """(mesh index, world matrix) in pre-order over the default scene's node tree."""
    nodes = doc.get("nodes", [])
    scenes = doc.get("scenes")
    if not scenes:  # no scene: every mesh once, untransformed
        return [(i, np.eye(4)) for i in range(len(doc.get("meshes", [])))]
    roots = _item(scenes, doc.get("scene", 0), "scene").get("nodes", [])
    out: list[tuple[int, np.ndarray]] = []
    stack = [(_int(r, "a scene's node", len(nodes) - 1), np.eye(4), ()) for r in reversed(roots)]
    while stack:
        ni, parent, seen = stack.pop()
        if ni in seen:
            raise _Bad(f"nodes[{ni}] is its own ancestor")
        if len(seen) >= _MAX_NODE_DEPTH:
            raise _Bad(f"the node tree is more than {_MAX_NODE_DEPTH} levels deep")
        node = nodes[ni]
        world = parent @ _node_matrix(node)
        if "mesh" in node:
            out.append((_int(node["mesh"], f"nodes[{ni}].mesh"), world))
            if len(out) > _MAX_INSTANCES:
                raise _Bad(f"the node tree places meshes more than {_MAX_INSTANCES} times")
        for c in reversed(node.get("children", [])):
            stack.append((_int(c, f"nodes[{ni}].children", len(nodes) - 1), world, (*seen, ni)))
    return out


def _prim_faces(prim: dict, doc, buffers, nverts: int, label: str) -> np.ndarray | None:
    mode = prim.get("mode", 4)
    if mode not in (4, 5, 6):
        return None  # points and lines carry no surface
    if "indices" in prim:
        idx = _accessor(doc, buffers, prim["indices"])[:, 0].astype(np.int64)
    else:
        idx = np.arange(nverts, dtype=np.int64)
    if len(idx) and (idx.min() < 0 or idx.max() >= nverts):
        raise _Bad(f"{label} has indices outside its {nverts} vertices")
    if mode == 4:
        return idx[: len(idx) // 3 * 3].reshape(-1, 3)
    n = max(len(idx) - 2, 0)
    i = np.arange(n)
    if mode == 5:  # strip: (i, i+1+i%2, i+2-i%2)
        return np.stack([idx[i], idx[i + 1 + i % 2], idx[i + 2 - i % 2]], axis=1)
    return np.stack([idx[i + 1], idx[i + 2], np.full(n, idx[0])], axis=1)  # fan


def _read_gltf(data: bytes, path: Path, binary: bool) -> _Raw:
    doc, glb_bin = _glb_chunks(data) if binary else (_json(data), None)
    if not str(doc.get("asset", {}).get("version", "")).startswith("2"):
        raise _Bad("asset.version is not 2.x; only glTF 2.0 is supported")
    required = doc.get("extensionsRequired", [])
    if not isinstance(required, list):
        raise _Bad("extensionsRequired is not a list")
    unsupported = sorted(set(required) - _SUPPORTED_REQUIRED)
    if unsupported:
        raise _Bad(f"it requires the unsupported extension(s) {', '.join(unsupported)}")
    if "KHR_texture_transform" in doc.get("extensionsUsed", []):
        raise _Bad(
            "it uses KHR_texture_transform, which nmcompare does not apply (its UVs would be "
            "wrong); bake the transform into the UVs"
        )
    buffers = _buffers(doc, path, glb_bin)
    try:
        instances = _mesh_instances(doc)
        meshes = doc.get("meshes", [])
        parts = []
        for mi, world in instances:
            for pi, prim in enumerate(_item(meshes, mi, "a node's mesh")["primitives"]):
                parts.append((mi, pi, prim, world))
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise _Bad(f"bad scene, node or mesh ({exc.__class__.__name__}: {exc})") from None

    pos, nrm, hasn, uvs, hasuv, tan, faces, origin = [], [], [], [], [], [], [], []
    part, part_info, seen_labels = [], [], set()
    gap = None
    offset = 0
    for mi, pi, prim, world in parts:
        label = f"meshes[{mi}].primitives[{pi}]"
        attrs = prim.get("attributes", {})
        if "POSITION" not in attrs:
            raise _Bad(f"{label} has no POSITION")
        p = _accessor(doc, buffers, attrs["POSITION"])
        for key in attrs:
            want = _ATTRIBUTE_WIDTH.get(key.split("_")[0] if key.startswith("TEXCOORD") else key)
            if want is None:
                continue
            acc = _item(doc.get("accessors"), attrs[key], f"{label} attribute {key}")
            if _GLTF_WIDTH.get(acc.get("type")) != want or acc.get("count") != len(p):
                raise _Bad(
                    f"{label} attribute {key} is {acc.get('count')} x {acc.get('type')}, but "
                    f"POSITION has {len(p)} vertices and {key} must be VEC{want}"
                )
        p = p[:, :3]
        if offset + len(p) > _MAX_VERTICES:
            raise _Bad(f"the primitives hold more than {_MAX_VERTICES} vertices in all")
        f = _prim_faces(prim, doc, buffers, len(p), label)
        if f is None:
            continue
        nv = len(p)
        lin = world[:3, :3]
        det = np.linalg.det(lin)
        if not abs(det) > 0:
            raise _Bad(f"the node transform of {label} is singular (a zero scale)")
        pos.append(p @ lin.T + world[:3, 3])
        if "NORMAL" in attrs:
            nrm.append(_accessor(doc, buffers, attrs["NORMAL"])[:, :3] @ np.linalg.inv(lin))
            hasn.append(np.ones(nv, bool))
        else:
            nrm.append(np.zeros((nv, 3)))
            hasn.append(np.zeros(nv, bool))
        tex_set = 0
        mat = prim.get("material")
        if mat is not None:
            try:
                material = _item(doc.get("materials"), mat, f"{label}.material")
                # The UV set of the normal map, else of the base colour (materials.py
                # refuses a material whose two textures name different sets).
                texture = material.get("normalTexture") or material.get(
                    "pbrMetallicRoughness", {}
                ).get("baseColorTexture", {})
                tex_set = _int(texture.get("texCoord", 0), "texCoord")
            except (_Bad, AttributeError):
                raise _Bad(f"{label} names a missing or malformed material {quote(mat)}") from None
        key = f"TEXCOORD_{tex_set}"
        if key in attrs:
            uv = _accessor(doc, buffers, attrs[key])[:, :2].copy()
            uv[:, 1] = 1.0 - uv[:, 1]  # glTF top-left origin -> OpenGL bottom-left
            uvs.append(uv)
            hasuv.append(np.ones(nv, bool))
        else:
            uvs.append(np.zeros((nv, 2)))
            hasuv.append(np.zeros(nv, bool))
        if "TANGENT" in attrs:
            t = _accessor(doc, buffers, attrs["TANGENT"])
            if t.shape[1] != 4:
                raise _Bad(f"{label} has a TANGENT that is not VEC4")
            tan.append(transformed_tangents(t, world))
        else:
            tan.append(None)
            gap = gap or f"no TANGENT attribute on {label}"
        faces.append((f[:, ::-1] if det < 0 else f) + offset)
        part.append(np.full(len(f), len(part_info), np.int64))
        name = label if label not in seen_labels else f"{label} (instance {len(part_info)})"
        seen_labels.add(label)
        part_info.append((name, mat))
        origin.append((offset, nv, label))
        offset += nv

    def describe(i: int) -> str:
        for start, n, label in origin:
            if start <= i < start + n:
                return f"vertex {i - start} of {label}"
        return "?"

    if not pos:
        empty = np.zeros((0, 3))
        return _Raw(
            empty, empty, np.zeros(0, bool), None, None, np.zeros((0, 3), np.int64), None,
            "no TANGENT", np.zeros(0, np.int64), describe,
        )  # fmt: skip
    has_uv = np.concatenate(hasuv)
    tangents = None if gap else np.concatenate(tan)
    if gap is None and not tan:
        gap = "no TANGENT attribute"
    return _Raw(
        positions=np.concatenate(pos),
        normals=np.concatenate(nrm),
        has_normal=np.concatenate(hasn),
        uvs=np.concatenate(uvs) if has_uv.any() else None,
        has_uv=has_uv if has_uv.any() else None,
        faces=np.concatenate(faces).astype(np.int64),
        tangents=tangents,
        tangent_gap=gap,
        group=np.arange(offset),
        describe=describe,
        part=np.concatenate(part),
        part_info=tuple(part_info),
    )
