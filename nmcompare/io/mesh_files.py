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
    glTF uses the TEXCOORD set the material's normalTexture names (`texCoord`, default 0;
    else its baseColorTexture's), mapped by that texture's KHR_texture_transform (glTF UV
    space, before the flip): the mesh's UVs are the ones the normal map is looked up at, so
    tangents computed from them follow the transform. A supplied TANGENT is kept under an
    offset or a positive scale, which leave dP/du's direction and the handedness as they
    are, and dropped (MikkTSpace then) under a rotation or a mirroring scale.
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
    also reverses winding, as `nmcompare.core.meshes.transformed` does.
Supplied tangents (glTF TANGENT) and the V flip
    glTF's normalTexture has "+X right, +Y up" in the *image*, and its bitangent
    `B = w * cross(N, T)` is the world direction that +Y maps to: image up. glTF's v grows
    image-down, so image up is -v_gltf = +v_opengl (v_opengl = 1 - v_gltf), which is
    exactly what B means in `nmcompare.core.conventions`. T (the +u direction) and N do not
    change with the flip either, so w is kept as it is, NOT negated. This is what Blender's
    glTF exporter does (it writes MikkTSpace's bitangent_sign, computed on bottom-left
    UVs, unchanged while writing u, 1 - v); negating w would be right only for a file whose
    B pointed toward +v_gltf, which the spec rules out. Tangents are normalised, w becomes
    its sign; they are not re-orthogonalised against N. Only vertices that faces use must
    have a valid tangent (finite, non-zero, w != 0); unused ones become (1, 0, 0, 1).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nmcompare.core.errors import UserError, cut
from nmcompare.core.meshes import Mesh
from nmcompare.io import inputs
from nmcompare.io.gltf import read_gltf
from nmcompare.io.obj import read_obj
from nmcompare.io.parsed import BadFile, RawMesh, Unsupported
from nmcompare.io.ply import read_ply

__all__ = ["FORMATS", "LoadedMesh", "load_mesh_file"]

FORMATS = (".obj", ".ply", ".gltf", ".glb")


@dataclass(frozen=True)
class LoadedMesh:
    mesh: Mesh
    tangents: np.ndarray | None  # (V, 4) float64 from the file (glTF TANGENT), else None
    parts: np.ndarray | None = None
    """(F,) int: the part of each face (a glTF triangle primitive with all its
    placements, in reading order; an OBJ `usemtl` material, in order of first use); None
    for PLY."""
    part_info: tuple[tuple[str, object], ...] = ()
    """Per part: (label, material), the material a glTF material index (or None) or an OBJ
    material name (or None before any `usemtl`)."""
    has_uv: np.ndarray | None = None
    """(V,) bool: the vertices the file gives UVs (the others hold 0, 0); None: every one."""
    has_tangent: np.ndarray | None = None
    """(V,) bool: the vertices whose `tangents` row is the file's (a glTF whose primitives
    do not all carry TANGENT; the others hold (1, 0, 0, 1)); None: every one."""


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
    kind = {".obj": "OBJ", ".ply": "PLY", ".gltf": "glTF", ".glb": "GLB"}[ext]
    try:
        if ext in (".gltf", ".glb"):  # reads its JSON, then only the bytes accessors use
            raw = read_gltf(path, binary=ext == ".glb")
        else:
            data = inputs.read_regular(path)  # a FIFO is refused, not waited on
            if data.startswith(b"\xef\xbb\xbf"):
                data = data[3:]  # a UTF-8 byte-order mark would hide the first line
            raw = read_obj(data) if ext == ".obj" else read_ply(data)
    except inputs.NotRegular as exc:
        raise UserError(
            f"{where}: {name} is {exc.kind}, not a regular file; point the key at a mesh file."
        ) from None
    except OSError as exc:
        raise UserError(
            f"{where}: cannot read {name} ({exc.strerror or exc}); check the path and "
            f"its permissions."
        ) from None
    except Unsupported as exc:
        raise UserError(f"{where}: {name} {cut(exc.what, 300)}; {exc.fix}.") from None
    except BadFile as exc:
        raise UserError(
            f"{where}: {name} is not a valid {kind} file ({cut(exc, 300)}); re-export it."
        ) from None
    except MemoryError:
        raise UserError(
            f"{where}: {name} needs more memory than is available to read; free memory or "
            "decimate the mesh."
        ) from None
    except (
        AttributeError, KeyError, IndexError, TypeError, ValueError, ArithmeticError,
        RecursionError,
    ) as exc:  # fmt: skip
        # Structure the readers did not expect (a number where a list belongs, say).
        raise UserError(
            f"{where}: {name} is not a valid {kind} file ({type(exc).__name__}: {cut(exc)}); "
            "re-export it."
        ) from None
    with np.errstate(all="ignore"):  # non-finite values are found and named, not warned of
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


def _finish(raw: RawMesh, where: str, name: str, need_uvs: bool, need_tangents: bool):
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
    has_tangent = raw.has_tangent
    if tangents is not None:
        # Only the tangents of vertices that faces use must be valid; others become +x.
        used = np.zeros(nv, dtype=bool)
        used[faces.ravel()] = True
        if has_tangent is not None:
            used &= has_tangent
        tangents = np.where(used[:, None], tangents, np.array([1.0, 0.0, 0.0, 1.0]))
        bad = _first_bad(tangents)
        xyz, t_ok = _unit(np.nan_to_num(tangents[:, :3]) if bad is not None else tangents[:, :3])
        zero_w = tangents[:, 3] == 0
        if bad is not None:
            gap = f"a NaN or infinite TANGENT at vertex {bad} ({raw.describe(bad)})"
        elif not t_ok.all() or zero_w.any():
            i = int(np.flatnonzero(~t_ok | zero_w)[0])
            gap = f"a zero TANGENT or w = 0 at vertex {i} ({raw.describe(i)})"
        if gap is not None and (bad is not None or not t_ok.all() or zero_w.any()):
            tangents = has_tangent = None
        else:
            tangents = np.concatenate([xyz, np.where(tangents[:, 3:] < 0, -1.0, 1.0)], axis=1)
    if need_tangents and (tangents is None or has_tangent is not None):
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
    has_uv = None if raw.has_uv is None or raw.has_uv.all() else raw.has_uv
    return LoadedMesh(
        mesh,
        None if tangents is None else tangents.astype(np.float64),
        None if raw.part is None else np.asarray(raw.part, np.int64),
        raw.part_info,
        has_uv=np.zeros(nv, bool) if raw.uvs is None else has_uv,
        has_tangent=has_tangent,
    )
