"""`CheckPart`s from a mesh file (.gltf, .glb, .obj) through nmcompare's own readers: the
mesh (`mesh_files`), each part's material (`materials`) and its normal map's stored values
(`textures.read_image`, never linearised, green and scale not applied)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nmcompare.checks.asset.part import CheckPart
from nmcompare.io.materials import opened, read_parts, texture_entry
from nmcompare.io.mesh_files import load_mesh_file
from nmcompare.io.textures import read_image


def load_parts(path, normal_convention: str | None = None, where: str | None = None):
    """Every part of the file as a `CheckPart`. `normal_convention` overrides an OBJ's
    declared convention (glTF is OpenGL by definition). Images shared by parts are read
    once. A part gets the file's tangents when every one of its vertices has them (a file
    may carry TANGENT on some primitives only)."""

    path = Path(path)
    where = where or str(path)
    parts = read_parts(path, where)
    loaded = load_mesh_file(path, where, need_uvs=False, need_tangents=False)
    container = "obj" if path.suffix.lower() == ".obj" else "gltf"
    mesh = loaded.mesh
    part_of = loaded.parts if loaded.parts is not None else np.zeros(len(mesh.faces), np.int64)
    order = np.argsort(part_of, kind="stable")
    starts = np.searchsorted(part_of[order], np.arange(len(parts) + 1))
    documents, images, out = {}, {}, []
    for p in parts:
        faces = mesh.faces[order[starts[p.part] : starts[p.part + 1]]]
        if not len(faces):
            continue
        used, compact = np.unique(faces, return_inverse=True)
        stored, label = None, None
        if p.normal_texture:
            entry = texture_entry(path, p.part, "normal", f"{where}: {p.label}", documents)
            if entry.identity not in images:
                with opened(entry) as (file, shown):
                    pixels, _ = read_image(file, f"{where}: {shown}")
                images[entry.identity] = (_rgb(pixels), shown)
            stored, label = images[entry.identity]
        tangents = None
        if loaded.tangents is not None and (
            loaded.has_tangent is None or loaded.has_tangent[used].all()
        ):
            tangents = loaded.tangents[used]
        out.append(
            CheckPart(
                label=p.label,
                positions=mesh.positions[used],
                normals=mesh.normals[used],
                uvs=mesh.uvs[used],
                faces=compact.reshape(-1, 3).astype(np.int64),
                tangents=tangents,
                normal_map=stored,
                map_name=label,
                convention=(normal_convention or p.convention) if container == "obj" else "opengl",
                scale=float(p.normal_scale),
                container=container,
                material=p.material,
            )
        )
    users: dict[int, int] = {}
    for part in out:
        if part.normal_map is not None:
            users[id(part.normal_map)] = users.get(id(part.normal_map), 0) + 1
    for part in out:
        if part.normal_map is not None:
            part.map_users = users[id(part.normal_map)]
    return out


def _rgb(pixels: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32: grey widened, alpha dropped."""
    if pixels.shape[-1] == 1:
        return np.ascontiguousarray(np.broadcast_to(pixels, (*pixels.shape[:2], 3)))
    return np.ascontiguousarray(pixels[..., :3])
