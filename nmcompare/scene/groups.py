"""Objects that shade alike, drawn as one Mitsuba mesh (`ShadingGroup`).

A Python BSDF is traced into the kernel once per BSDF instance at each render, and a
kernel that dispatches over k BSDFs is compiled with k copies of their code: 1,001
instances of one glTF mesh took 56 s in `validate --size 16 --views 1`, 48 s of them in
two 16x16 pictures. Objects whose BSDF is the same function of the hit (the same material
keys, texel arrays and filter; see `shading_key`) are one mesh, one BSDF and one trace, so
the cost is the triangles', not the objects'. An emissive object stays on its own: its
area emitter is sampled per mesh.

Object and triangle numbers stay the objects' own: `objects_of` maps a
triangle of the merged mesh back to (object, triangle within it).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from nmcompare.core.meshes import Mesh
from nmcompare.scene.prepare import PreparedObject

_VALUE_TEXELS = 16
"""Texel arrays this small (a constant albedo or factor) are compared by value, larger ones
by identity: parts that share a material share its arrays (`prepare.SharedInputs`)."""


def _texels_key(texels: np.ndarray | None):
    if texels is None:
        return None
    if texels.size <= _VALUE_TEXELS:
        return ("value", texels.shape, np.asarray(texels, np.float32).tobytes())
    return ("array", id(texels))


def shading_key(obj: PreparedObject) -> tuple:
    """What a mode's BSDF of `obj` depends on (`nmcompare.modes`: the material keys, the
    filter and the texel arrays); objects of one key get the same BSDF."""
    if obj.emission is not None:
        return ("emissive", obj.index)
    c = obj.config
    return (
        c.material,
        c.specular,
        c.filter,
        *(_texels_key(a) for a in (obj.albedo, obj.normal_map, obj.roughness, obj.metallic)),
    )


@dataclass
class ShadingGroup:
    """Objects (indices into the job's list) of one `shading_key`, as one mesh."""

    members: np.ndarray  # (k,) int64, in object order
    face_starts: np.ndarray  # (k + 1,) int64: member j's triangles in the merged mesh

    def merged(self, objects: list[PreparedObject]) -> PreparedObject:
        """The members as one object: the first member's material and textures, every
        member's vertices and tangents, faces renumbered (float32, as Mitsuba stores
        them). A lone member is itself."""
        first = objects[int(self.members[0])]
        if len(self.members) == 1:
            return first
        parts = [objects[int(i)] for i in self.members]
        counts = np.cumsum([0] + [len(p.mesh.positions) for p in parts[:-1]])

        def stack(get):
            return np.concatenate([np.asarray(get(p), np.float32) for p in parts])

        faces = np.concatenate([p.mesh.faces + base for p, base in zip(parts, counts, strict=True)])
        mesh = Mesh(
            stack(lambda p: p.mesh.positions),
            stack(lambda p: p.mesh.normals),
            stack(lambda p: p.mesh.uvs),
            faces,
        )
        return dataclasses.replace(
            first, mesh=mesh, tangents=stack(lambda p: p.tangents), convex=False
        )


def group_objects(objects: list[PreparedObject]) -> list[ShadingGroup]:
    """The objects by `shading_key`, groups in the order of their first member."""
    keys: dict[tuple, list[int]] = {}
    for i, obj in enumerate(objects):
        keys.setdefault(shading_key(obj), []).append(i)
    groups = []
    for members in keys.values():
        sizes = [len(objects[i].mesh.faces) for i in members]
        groups.append(
            ShadingGroup(np.asarray(members, np.int64), np.cumsum([0, *sizes]).astype(np.int64))
        )
    return groups


def objects_of(
    groups: list[ShadingGroup], group: np.ndarray, prim: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(object index, triangle within it) of triangle `prim` of group `group`'s mesh, for
    arrays of hits (every group >= 0 and < len(groups)); O(hits log objects)."""
    base = np.cumsum([0] + [int(g.face_starts[-1]) for g in groups[:-1]]).astype(np.int64)
    starts = np.concatenate([g.face_starts[:-1] + b for g, b in zip(groups, base, strict=True)])
    members = np.concatenate([g.members for g in groups])
    face = base[group] + prim
    j = np.searchsorted(starts, face, side="right") - 1
    return members[j], face - starts[j]
