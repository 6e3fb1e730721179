"""PLY meshes (ASCII and binary), read into `RawMesh` records; see
`nmcompare.io.mesh_files` for the rules shared by every format."""

from __future__ import annotations

import re
import struct

import numpy as np

from nmcompare.core.errors import quote
from nmcompare.io.parsed import BadFile, RawMesh, fan

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_PLY_UV_NAMES = (("u", "v"), ("s", "t"), ("texture_u", "texture_v"), ("texture_s", "texture_t"))


def _ply_type(name: str) -> str:
    if name not in _PLY_TYPES:
        raise BadFile(f"unknown property type {quote(name)}")
    return _PLY_TYPES[name]


def _ply_header(data: bytes):
    end = re.search(rb"end_header[ \t]*\r?\n", data)
    if not data.startswith(b"ply") or end is None:
        raise BadFile("no 'ply ... end_header' header")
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
                raise BadFile(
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
                raise BadFile(f"bad header line {quote(line)}")
        else:
            raise BadFile(f"bad header line {quote(line)}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise BadFile(f"unknown format {quote(fmt)}")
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
                    raise BadFile(f"element {quote(name)} is cut short")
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
                raise BadFile(f"element {quote(name)} is cut short")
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
                raise BadFile(f"element {quote(name)} is cut short")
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
        raise BadFile("face 0 has fewer than 3 corners")
    if not np.isfinite(rows).all():
        raise BadFile(f"face {int(np.argmin(np.isfinite(rows).all(1)))} has a non-finite index")
    idx = rows.astype(np.int64)  # truncates as int() does
    bad = ((idx < 0) | (idx >= nv)).any(1)
    if bad.any():
        raise BadFile(f"face {int(np.argmax(bad))} indexes outside the {nv} vertices")
    first = np.broadcast_to(idx[:, :1], (count, k - 2))
    return np.stack([first, idx[:, 1:-1], idx[:, 2:]], axis=-1).reshape(-1, 3)


def read_ply(data: bytes) -> RawMesh:
    try:
        el = _ply_elements(data)
    except (ValueError, IndexError, struct.error) as exc:
        if isinstance(exc, BadFile):
            raise
        raise BadFile(f"the data does not match the header ({exc})") from None
    vert = el.get("vertex")
    if vert is None or not all(c in vert for c in "xyz"):
        raise BadFile("no 'vertex' element with x, y and z")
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
            raise BadFile(f"face {fi} has fewer than 3 corners")
        if min(idx) < 0 or max(idx) >= nv:
            raise BadFile(f"face {fi} indexes outside the {nv} vertices")
        if corner_uv is not None:
            tc = np.asarray(corner_uv[fi], dtype=np.float64)
            if tc.shape != (2 * len(idx),):
                raise BadFile(f"face {fi} has {len(tc)} texcoord values for {len(idx)} corners")
            corners = []
            for j, vi in enumerate(idx):
                key = (vi, tc[2 * j], tc[2 * j + 1])
                if key not in keys:
                    keys[key] = len(src)
                    src.append(vi)
                    uvs_out.append((tc[2 * j], tc[2 * j + 1]))
                corners.append(keys[key])
            idx = corners
        tris += fan(idx)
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

    return RawMesh(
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
