"""The records the format readers (`obj`, `ply`, `gltf`) hand back, and their errors.

`RawMesh` is what a reader found before `mesh_files` completes normals and validates;
`PartMaterial` and `TextureEntry` are what a part's material says and where its images are.
A reader describes a problem as a phrase (`BadFile` for the file's structure, `BadMaterial`
for a material); `mesh_files` and `materials` turn it into one `UserError` sentence that
names the file.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np


class BadFile(Exception):
    """A parse problem, described as a phrase; turned into a UserError with the file's name."""


class BadMaterial(Exception):
    """A material problem, described as a phrase; turned into a UserError with the file's name."""


@dataclass
class RawMesh:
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


@dataclass(frozen=True)
class PartMaterial:
    """What one part's material says (no image is read to build it)."""

    part: int
    label: str  # "meshes[0].primitives[1]" or "usemtl brick"
    material: str  # the material's name, or "(none)"
    albedo_factor: tuple[float, float, float]
    albedo_texture: bool
    normal_texture: bool
    normal_scale: float
    convention: str
    has_tangents: bool  # glTF TANGENT on this primitive


@dataclass(frozen=True)
class TextureEntry:
    """Where one part's image is: a file, or the bytes of an embedded one."""

    file: Path | None
    label: str  # e.g. "model.glb images[2] (bricks.png)" or "bricks.png (material wall)"
    blob: bytes | None
    suffix: str | None

    @property
    def identity(self) -> tuple[str, str]:
        """Equal for parts that name the same image (a file, or one embedded image)."""
        return ("file", str(self.file)) if self.file is not None else ("embedded", self.label)


def cached(cache: dict, key: tuple, make):
    """cache[key], made by `make()` the first time."""
    if key not in cache:
        cache[key] = make()
    return cache[key]


def fan(corners: list[int]) -> list[tuple[int, int, int]]:
    """Polygon (c0, c1, ..., ck) -> triangles (c0, ci, ci+1), i = 1..k-1."""
    return [(corners[0], corners[i], corners[i + 1]) for i in range(1, len(corners) - 1)]
