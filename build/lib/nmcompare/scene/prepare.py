"""From a validated config to render-ready objects, and from those to Mitsuba scenes.

`prepare_objects` does everything that does not need Mitsuba (meshes, transforms,
tangents, texels) and its output feeds both the path tracer (`build_scene`) and the
OpenGL reference, so the two see identical data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nmcompare.core import meshes as meshes_mod
from nmcompare.core.budget import check_textures
from nmcompare.core.errors import UserError
from nmcompare.core.meshes import Mesh
from nmcompare.core.tangents import compute_tangents, orthonormalize, split_by_corner_tangents
from nmcompare.io.materials import opened, texture_entry
from nmcompare.io.mesh_files import load_mesh_file
from nmcompare.io.textures import image_size, load_albedo, load_normal_map
from nmcompare.scene.config import MATERIAL, MAX_COORDINATE, SceneConfig, sci_text
from nmcompare.scene.config import Object as ObjectConfig
from nmcompare.scene.framing import framed


@dataclass
class PreparedObject:
    """One object in world space, split so per-vertex tangents equal per-corner ones."""

    index: int
    config: ObjectConfig
    mesh: Mesh
    tangents: np.ndarray  # (V, 4) float32: T.xyz, w
    albedo: np.ndarray  # (H, W, 3) float32 linear
    normal_map: np.ndarray | None  # (H, W, 3) float32 OpenGL-green encoded, or None
    convex: bool

    @property
    def filter(self) -> str:
        return self.config.filter


class SharedInputs:
    """What the objects of one scene share, read once: a mesh file with its faces grouped
    by part, and texel arrays by source. A glTF of k primitives is k objects; read, filtered
    and textured k times, 64 primitives of 400k triangles with 1k maps took 31.0 s and
    1.98 GiB to prepare (2.9 s and 0.37 GiB shared), and with 4k maps validate was killed
    at 24 GiB. Parts sharing a material get the same array object, so the Dr.Jit, Mitsuba
    and OpenGL textures made of it are made once (`shaders.packed_texels`,
    `modes.base.texture`, `raster`) and `budget` counts it once."""

    def __init__(self):
        self.files: dict[tuple, tuple] = {}
        self.texels: dict[tuple, np.ndarray | None] = {}
        self.documents: dict = {}  # `materials.texture_entry`'s parsed files
        self.sized: set[str] = set()  # image files counted by `reserve`
        self.texel_count = 0

    def mesh_file(self, path, where: str, need_uvs: bool, need_tangents: bool):
        """(LoadedMesh, faces' order by part, start of each part in that order)."""

        key = (str(path), need_uvs, need_tangents)
        if key not in self.files:
            loaded = load_mesh_file(path, where, need_uvs=need_uvs, need_tangents=need_tangents)
            order = starts = None
            if loaded.parts is not None:
                order = np.argsort(loaded.parts, kind="stable")
                starts = np.searchsorted(loaded.parts[order], np.arange(len(loaded.part_info) + 1))
            self.files[key] = (loaded, order, starts)
        return self.files[key]

    def image(self, key: tuple, load):
        """The texels `load()` gives, once per `key` (the source and how it is read)."""
        if key not in self.texels:
            self.texels[key] = load()
        return self.texels[key]

    def reserve(self, file, where: str) -> None:
        """Count image `file` (header only) among the scene's textures and refuse, in one
        sentence, before it is decoded, a set that cannot fit (`budget.check_textures`)."""

        if file is None or str(file) in self.sized:
            return
        width, height = image_size(file, where)
        self.sized.add(str(file))
        self.texel_count += width * height
        check_textures(self.texel_count, len(self.sized), str(file), where)


def load_object_mesh(
    config: SceneConfig, index: int, shared: SharedInputs | None = None
) -> tuple[Mesh, np.ndarray | None]:
    """The object's mesh in world space and, for `tangents: supplied`, the file's
    per-vertex tangents (V, 4) moved by the same transform."""
    obj = config.scene.objects[index]
    where = f"{config.path}: objects[{index}].mesh"
    supplied = None
    if obj.mesh == "cube":
        if obj.tangents == "supplied":
            raise UserError(
                f"{where}: the built-in cube carries no tangents to supply; "
                "use tangents: mikktspace (or face, vertex)."
            )
        mesh = meshes_mod.cube()
    else:
        needs_uvs = obj.normal_map is not None or isinstance(obj.albedo, str)
        loaded, order, starts = (shared or SharedInputs()).mesh_file(
            config.resolve(obj.mesh), where, needs_uvs, obj.tangents == "supplied"
        )
        mesh, supplied = loaded.mesh, loaded.tangents
        if obj.part is not None:
            mesh, supplied = _select_part(loaded, order, starts, obj.part, where)
        _check_world_mesh(mesh, supplied, where, "re-export the mesh at a smaller scale")
        _check_uvs(mesh, where)
    t = obj.transform
    matrix = meshes_mod.transform_matrix(t.translate, t.rotate, t.scale)
    with np.errstate(all="ignore"):  # overflow is reported below, naming the key
        if supplied is not None:
            supplied = meshes_mod.transformed_tangents(supplied, matrix)
        world = meshes_mod.transformed(mesh, matrix)
    fix = "bring the transform's scale and translate (with the mesh's own size) toward unit size"
    _check_world_mesh(world, supplied, f"{config.path}: objects[{index}].transform", fix)
    return world, supplied


def _select_part(loaded, order, starts, part: int, where: str) -> tuple[Mesh, np.ndarray | None]:
    """The faces of one part of a mesh file (`Object.part`), in file order, its vertices
    compacted; `order`/`starts` group the faces by part (`SharedInputs.mesh_file`), so a
    part costs its own size, not the file's."""
    count = len(loaded.part_info)
    if loaded.parts is None or not part < count:
        has = f"has {count} part(s)" if loaded.parts is not None else "has no parts (PLY)"
        raise UserError(
            f"{where}: part {part} is not in the mesh file, which {has}; use a part from 0 "
            "to the number of glTF triangle primitives (or OBJ materials) minus 1."
        )
    faces = loaded.mesh.faces[order[starts[part] : starts[part + 1]]]
    if not len(faces):
        label = loaded.part_info[part][0]
        raise UserError(
            f"{where}: part {part} ({label}) has no triangles (a primitive with fewer than 3 "
            "indices, or only degenerate ones); remove it from the file or re-export it."
        )
    used, compact = np.unique(faces, return_inverse=True)
    m = loaded.mesh
    mesh = Mesh(
        m.positions[used], m.normals[used], m.uvs[used], compact.reshape(-1, 3).astype(np.int64)
    )
    return mesh, None if loaded.tangents is None else loaded.tangents[used]


MAX_UV = 1e6
"""UVs repeat every unit; Mitsuba keeps them in float32, where 1e6 still resolves a texel
of a 16k map to 1/16 and 1e308 is infinite."""


def _check_uvs(mesh: Mesh, where: str) -> None:
    if not mesh.uvs.size:
        return
    largest = float(np.max(np.abs(mesh.uvs)))
    if not largest <= MAX_UV:
        raise UserError(
            f"{where}: the mesh has UV coordinates beyond +-{sci_text(MAX_UV)} (largest "
            f"{largest:.3g}), which float32 cannot resolve; re-export the UVs near 0..1."
        )


def _check_world_mesh(mesh: Mesh, supplied: np.ndarray | None, where: str, fix: str) -> None:
    """A transform of finite numbers can still overflow (scale 1e300 on a mesh of size
    1e10) or underflow (scale 1e-300: normals by the inverse become infinite), and
    Mitsuba works in float32: refuse a mesh that is not finite, leaves +-MAX_COORDINATE,
    or collapses to a point in float32, naming the key (`where`)."""
    largest = float(np.max(np.abs(mesh.positions))) if mesh.positions.size else 0.0
    if not np.isfinite(mesh.positions).all() or largest > MAX_COORDINATE:
        raise UserError(
            f"{where}: the mesh reaches coordinates beyond +-{sci_text(MAX_COORDINATE)} "
            f"(largest {largest:.3g}), too large for Mitsuba's float32; {fix}."
        )
    p32 = mesh.positions.astype(np.float32)
    if mesh.positions.size and np.ptp(mesh.positions) > 0 and np.ptp(p32, axis=0).max() == 0:
        raise UserError(
            f"{where}: the mesh collapses to a single point in float32 (its "
            f"size is {float(np.ptp(mesh.positions, axis=0).max()):.3g}); {fix}."
        )
    for label, values in (("normals", mesh.normals), ("tangents", supplied)):
        if values is not None and not np.isfinite(values).all():
            raise UserError(
                f"{where}: the mesh's {label} become NaN or infinite (a scale too small or "
                f"too large to invert in float64); {fix}."
            )


def corner_tangents(mesh: Mesh, method: str, supplied: np.ndarray | None) -> np.ndarray:
    """(F, 3, 4) tangents per face corner, by `method` or from the file's vertices."""
    if method == "supplied":
        frames = orthonormalize(mesh.normals[mesh.faces].reshape(-1, 3), supplied[mesh.faces])
        return frames.reshape(len(mesh.faces), 3, 4)
    return compute_tangents(mesh.positions, mesh.normals, mesh.uvs, mesh.faces, method)


def prepare_objects(config: SceneConfig) -> list[PreparedObject]:
    """Everything a render needs that Mitsuba does not: meshes in world space, tangents,
    texels; the path tracer and the OpenGL reference both read these.

    Parameters
    ----------
    config : SceneConfig
        The scene (`nmcompare.load_scene`). With `camera: auto` its camera is framed here.

    Returns
    -------
    list of PreparedObject
        One per scene object: the mesh split so per-vertex tangents equal per-corner ones,
        its tangents (V, 4), albedo and normal-map texels (float32), and its convexity.
    """
    prepared = []
    shared = SharedInputs()
    for i, obj in enumerate(config.scene.objects):
        mesh, supplied = load_object_mesh(config, i, shared)
        corner = corner_tangents(mesh, obj.tangents, supplied)
        positions, normals, uvs, tangents, faces = split_by_corner_tangents(
            mesh.positions, mesh.normals, mesh.uvs, mesh.faces, corner
        )
        mesh = Mesh(positions, normals, uvs, faces.astype(np.int64))

        def resolved(value):
            return config.resolve(value) if isinstance(value, str) else None

        albedo, normal_map = _object_texels(config, i, resolved, shared)
        prepared.append(
            PreparedObject(i, obj, mesh, tangents, albedo, normal_map, meshes_mod.is_convex(mesh))
        )
    if config.scene.camera.auto:  # `camera: auto` frames the objects once they are loaded
        config.scene.camera = framed(
            config.scene.camera, [o.mesh.positions for o in prepared], str(config.path)
        )
    return prepared


def _object_texels(
    config: SceneConfig, i: int, resolved, shared: SharedInputs
) -> tuple[np.ndarray, np.ndarray | None]:
    """Albedo (times `albedo_factor`) and normal-map texels of object i; `material` takes
    the texture its mesh file's material names (`nmcompare.io.materials`). Objects with the
    same source read the same way get the same array (`SharedInputs`)."""
    import contextlib

    obj = config.scene.objects[i]
    where = f"{config.path}: objects[{i}]"

    entries = {}

    def entry(key: str, which: str):
        """The image a `material` key names (its file or embedded bytes), once."""
        if key not in entries:
            part = 0 if obj.part is None else obj.part
            entries[key] = texture_entry(
                config.resolve(obj.mesh), part, which, f"{where}.{key}", shared.documents
            )
        return entries[key]

    def source(stack, key: str, which: str):
        value = getattr(obj, key)
        if value != MATERIAL:
            return value, resolved(value)

        file, label = stack.enter_context(opened(entry(key, which)))
        return label, file

    def identity(key: str, which: str):
        """What decides the texels: the value, or for `material` the image it names."""
        value = getattr(obj, key)
        if value != MATERIAL:
            return (key, repr(value))
        return (key, *entry(key, which).identity)

    def albedo():
        with contextlib.ExitStack() as stack:
            label, file = source(stack, "albedo", "albedo")
            shared.reserve(file, f"{where}.albedo")
            return load_albedo(label, file, f"{where}.albedo")

    def normal_map():
        with contextlib.ExitStack() as stack:
            label, file = source(stack, "normal_map", "normal")
            shared.reserve(file, f"{where}.normal_map")
            return load_normal_map(
                label, file, f"{where}.normal_map", obj.normal_convention, obj.normal_scale
            )

    base = shared.image(identity("albedo", "albedo"), albedo)
    factor = tuple(obj.albedo_factor)
    scaled = base
    if factor != (1.0, 1.0, 1.0):
        key = (*identity("albedo", "albedo"), factor)
        scaled = shared.image(key, lambda: base * np.asarray(factor, np.float32))
    key = (*identity("normal_map", "normal"), obj.normal_convention, obj.normal_scale)
    return scaled, shared.image(key, normal_map)
