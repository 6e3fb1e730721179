"""OBJ meshes and their `.mtl` materials (Wavefront's spec), read into `RawMesh` and
`PartMaterial` records; see `nmcompare.io.mesh_files` and `nmcompare.io.materials` for the
rules shared by every format."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nmcompare.core.errors import quote
from nmcompare.io import inputs
from nmcompare.io.parsed import BadFile, BadMaterial, PartMaterial, RawMesh, cached, fan

OBJ_DEFAULT_CONVENTION = "opengl"
OBJ_DEFAULT_ALBEDO = (0.5, 0.5, 0.5)


def _obj_index(token: str, count: int, kind: str, lineno: int) -> int:
    try:
        i = int(token)
    except ValueError:
        raise BadFile(f"line {lineno}: {quote(token)} is not a {kind} index") from None
    j = i - 1 if i > 0 else count + i
    if i == 0 or not 0 <= j < count:
        raise BadFile(f"line {lineno}: {kind} index {i} is out of range (1..{count})")
    return j


def read_obj(data: bytes) -> RawMesh:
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
            raise BadFile(f"line {lineno}: {bad}") from None
        if tag != "f":
            continue
        if len(parts) < 4:
            raise BadFile(f"line {lineno}: a face needs at least 3 corners")
        corners = []
        for tok in parts[1:]:
            fields = tok.split("/")
            if len(fields) > 3 or not fields[0]:
                raise BadFile(f"line {lineno}: {quote(tok)} is not a face corner")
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
        triangles = fan(corners)
        tris += triangles
        tri_part += [materials.setdefault(current, len(materials))] * len(triangles)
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

    return RawMesh(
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


# ------------------------------------------------------------------------------ materials


def _obj_usage(path: Path) -> tuple[list[str | None], list[str]]:
    """Materials in order of first use by a face (as `mesh_files` numbers parts) and the
    `mtllib` files named."""
    try:
        data = inputs.read_regular(path)
    except OSError as exc:
        raise BadMaterial(f"cannot read the file ({exc.strerror or exc})") from None
    order: dict[str | None, None] = {}
    libs: list[str] = []
    current = None
    for line in data.decode("utf-8", errors="replace").splitlines():
        tokens = line.split("#", 1)[0].split(maxsplit=1)
        if not tokens:
            continue
        if tokens[0] == "f":
            order.setdefault(current, None)
        elif tokens[0] == "usemtl":
            current = " ".join(tokens[1:][0].split()) if len(tokens) > 1 else None
        elif tokens[0] == "mtllib" and len(tokens) > 1:
            libs.append(tokens[1].strip())
    return list(order), libs


def _read_mtl(path: Path, libs: list[str]) -> dict[str, dict]:
    materials: dict[str, dict] = {}
    for lib in libs:
        try:
            target = inputs.confined(path.parent, lib)
        except ValueError as exc:
            raise BadMaterial(f"mtllib {quote(lib)} is refused: {exc}") from None
        try:
            text = inputs.read_regular(target, limit=64 << 20).decode("utf-8", errors="replace")
        except OSError as exc:
            raise BadMaterial(f"cannot read mtllib {quote(lib)} ({exc.strerror or exc})") from None
        current = None
        for lineno, line in enumerate(text.splitlines(), start=1):
            tokens = line.split("#", 1)[0].split()
            if not tokens:
                continue
            tag, rest = tokens[0], tokens[1:]
            # Exporters differ in case (`map_bump`, `map_kd`, `Map_Kd`): one spelling each.
            tag = _MTL_TAGS.get(tag.lower(), tag)
            if tag == "newmtl":
                current = materials.setdefault(" ".join(rest), {})
            elif current is None:
                continue
            elif tag == "Kd":
                try:
                    current["Kd"] = tuple(float(x) for x in rest[:3])
                except ValueError:
                    raise BadMaterial(f"{lib} line {lineno}: Kd needs 3 numbers") from None
            elif tag in ("map_Kd", "norm", "map_Bump", "bump"):
                current.setdefault("map_Bump" if tag == "bump" else tag, _map(rest, lib, lineno))
    return materials


_MTL_TAGS = {"newmtl": "newmtl", "kd": "Kd", "map_kd": "map_Kd", "norm": "norm",
             "map_bump": "map_Bump", "bump": "bump"}  # fmt: skip
_MAP_OPTIONS = {"-bm": 1, "-boost": 1, "-mm": 2, "-texres": 1, "-clamp": 1, "-blendu": 1,
                "-blendv": 1, "-imfchan": 1, "-cc": 1, "-type": 1}  # fmt: skip


def _map(tokens: list[str], lib: str, lineno: int) -> dict:
    out, i = {"scale": 1.0}, 0
    while i < len(tokens) and tokens[i].startswith("-"):
        option = tokens[i]
        if option in ("-o", "-s", "-t"):
            raise BadMaterial(
                f"{lib} line {lineno}: the texture transform {option} is not applied by "
                "nmcompare (its UVs would be wrong); bake it into the UVs"
            )
        if option not in _MAP_OPTIONS:
            raise BadMaterial(f"{lib} line {lineno}: unknown map option {quote(option)}")
        if option == "-bm":
            try:
                out["scale"] = float(tokens[i + 1])
            except (IndexError, ValueError):
                raise BadMaterial(f"{lib} line {lineno}: -bm needs a number") from None
            if not 0 <= out["scale"] <= 1e6:  # the range the scene's normal_scale takes
                raise BadMaterial(f"{lib} line {lineno}: -bm {tokens[i + 1]} is not in 0..1e6")
        i += 1 + _MAP_OPTIONS[option]
    if i >= len(tokens):
        raise BadMaterial(f"{lib} line {lineno}: the map names no file")
    out["file"] = " ".join(tokens[i:])
    return out


def obj_parts(path: Path) -> list[PartMaterial]:
    order, libs = _obj_usage(path)
    materials = _read_mtl(path, libs)
    out = []
    for k, name in enumerate(order):
        m = materials.get(name) if name is not None else None
        label = f"usemtl {name}" if name is not None else "(no usemtl)"
        if m is None:
            fields = (k, label, name or "(none)", OBJ_DEFAULT_ALBEDO, False, False, 1.0)
            out.append(PartMaterial(*fields, OBJ_DEFAULT_CONVENTION, False))
            continue
        kd = m.get("Kd", (1.0, 1.0, 1.0) if "map_Kd" in m else OBJ_DEFAULT_ALBEDO)
        if len(kd) != 3 or not all(0 <= c <= 1 for c in kd):
            raise BadMaterial(f"material {quote(name)} has a Kd outside [0, 1]")
        normal = m.get("norm") or m.get("map_Bump")
        scale = normal["scale"] if normal else 1.0
        fields = (k, label, name, kd, "map_Kd" in m, normal is not None, scale)
        out.append(PartMaterial(*fields, OBJ_DEFAULT_CONVENTION, False))
    return out


def obj_texture(path: Path, part: int, which: str, cache: dict):
    order, libs = cached(cache, ("obj", str(path)), lambda: _obj_usage(path))
    if not 0 <= part < len(order):
        raise BadMaterial(f"there is no part {part} (the file has {len(order)})")
    name = order[part]
    mtl = cached(cache, ("mtl", str(path)), lambda: _read_mtl(path, libs))
    m = mtl.get(name, {}) if name is not None else {}
    entry = m.get("map_Kd") if which == "albedo" else (m.get("norm") or m.get("map_Bump"))
    if entry is None:
        raise BadMaterial(
            f"material {quote(name)} has no {'map_Kd' if which == 'albedo' else 'norm'}"
        )
    try:
        target = inputs.confined(path.parent, entry["file"])
    except ValueError as exc:
        raise BadMaterial(f"the map {quote(entry['file'])} is refused: {exc}") from None
    return target, f"{entry['file']} (material {name})", None, None
