"""The materials a mesh file names: glTF `pbrMetallicRoughness` / `normalTexture`, OBJ `.mtl`.

Read per *part*, numbered as `mesh_files` numbers them (`LoadedMesh.parts`): a glTF
triangle primitive instance in reading order, an OBJ `usemtl` material in order of first
use. Only what normal mapping needs is read, and conventions are written down once here:

glTF (2.0 spec, section 3.9)
    albedo = baseColorTexture (sRGB) x baseColorFactor (linear; alpha dropped); no texture:
    the factor alone; no material: the spec's default, white. normalTexture: OpenGL
    convention (+Y toward image up), its `scale` multiplies the decoded x and y before the
    shader renormalises (`Object.normal_scale`). Images are files (relative URIs, confined
    to the asset's folder like buffers), `data:` URIs or bufferViews (GLB). Samplers are
    not read: nmcompare always wraps (repeat) and filters bilinearly. The base colour must
    use the normal texture's texCoord set (the mesh reader reads one set). The mesh's UVs
    are the normal texture's, KHR_texture_transform applied (`nmcompare.io.mesh_files`);
    another texture of the material with a different transform has that difference as its
    `TextureEntry.uv_map`, an affine map of the mesh's UVs to apply at lookup.
OBJ (.mtl, Wavefront's spec)
    albedo = map_Kd (sRGB) x Kd, as the spec multiplies them; no map_Kd: Kd; no material:
    grey 0.5. Normal map: `norm`, else `map_Bump` / `bump` read as a tangent-space normal map
    (what Blender and most exporters write there), OpenGL convention by default (override:
    `--normal-convention`), its `-bm` value as the scale. `mtllib` and map paths are relative
    to the OBJ's folder and confined to it. `-o`, `-s`, `-t` (texture transforms) are refused.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator
from pathlib import Path

from nmcompare.core.errors import UserError, cut
from nmcompare.io.gltf import gltf_doc, gltf_parts, gltf_texture
from nmcompare.io.obj import obj_parts, obj_texture
from nmcompare.io.parsed import BadFile, BadMaterial, PartMaterial, TextureEntry, Unsupported

ASSET_SUFFIXES = (".gltf", ".glb", ".obj")
"""Mesh files that name their own materials: what `validate` takes as an asset."""


def _naming(where: str, path: Path) -> str:
    """`where` and the file, the file once: the asset path is often `where` itself."""
    return where if str(path) in where else f"{where}: {path}"


def _not_a_material_file(path: Path, where: str, key: str | None) -> UserError:
    """The refusal of a mesh file that names no materials (PLY), for the scene key `key`
    (`albedo`, `normal_map`) or, without one, for the file as an asset."""
    kind = {".ply": "a PLY file, which carries no materials"}.get(
        path.suffix.lower(), f"a '{path.suffix}' file, from which nmcompare reads no materials"
    )
    if key is None:
        return UserError(
            f"{_naming(where, path)}: {path.name} is {kind}; use a .gltf, .glb or .obj file "
            "(with its .mtl)."
        )
    return UserError(
        f"{where}: `{key}: material` takes the image the mesh file's material names, but "
        f"{path.name} is {kind}; give {key} an image file or a colour instead."
    )


def _sentence(where: str, path: Path, exc: Exception) -> UserError:
    """One sentence for what a glTF or OBJ reader raised."""
    naming = _naming(where, path)
    if isinstance(exc, Unsupported):
        return UserError(f"{naming}: the file {cut(exc.what, 300)}; {exc.fix}.")
    if isinstance(exc, BadFile):
        return UserError(
            f"{naming}: not a valid glTF file ({cut(exc, 300)}); fix it or re-export the asset."
        )
    if isinstance(exc, OSError):
        return UserError(
            f"{naming}: cannot read the file ({exc.strerror or exc}); check the path and its "
            "permissions."
        )
    return UserError(f"{naming}: {cut(exc, 300)}; fix or re-export the asset.")


def read_parts(path: Path, where: str) -> list[PartMaterial]:
    """Every part of a .gltf, .glb or .obj file with its material (one UserError sentence
    for a file or material that cannot be read). Of a glTF only the JSON is read."""
    path = Path(path)
    try:
        if path.suffix.lower() == ".obj":
            return obj_parts(path)
        if path.suffix.lower() not in (".gltf", ".glb"):
            raise _not_a_material_file(path, where, None)
        doc, _ = gltf_doc(path)
        return gltf_parts(doc)
    except (BadMaterial, BadFile, Unsupported, OSError) as exc:
        raise _sentence(where, path, exc) from None
    except MemoryError:
        raise UserError(
            f"{_naming(where, path)}: the file needs more memory than is available to read; "
            "free memory or re-export it smaller."
        ) from None
    except (AttributeError, KeyError, IndexError, TypeError, ValueError) as exc:
        raise UserError(
            f"{_naming(where, path)}: not a valid glTF or OBJ file ({type(exc).__name__}: "
            f"{cut(exc)}); fix it or re-export the asset."
        ) from None


def texture_entry(
    path: Path,
    part: int,
    which: str,
    where: str,
    cache: dict | None = None,
    *,
    maps_uvs: bool = False,
) -> TextureEntry:
    """A part's `albedo` or `normal` image. `cache` (a dict the caller keeps while it reads
    one scene) holds each file's parsed document, so k parts read the file once, not k
    times (of a GLB only the JSON and the image's own bytes are read).

    A glTF texture whose KHR_texture_transform differs from the one the mesh's UVs follow
    has a `uv_map`; a caller that looks it up at the mesh's UVs as they are (`maps_uvs`
    False) gets a refusal that says the file is valid, never a texture in the wrong place."""
    path = Path(path)
    cache = {} if cache is None else cache
    key = {"albedo": "albedo", "normal": "normal_map"}.get(which, which)  # the scene's key
    try:
        if path.suffix.lower() == ".obj":
            return TextureEntry(*obj_texture(path, part, which, cache))
        if path.suffix.lower() not in (".gltf", ".glb"):
            raise _not_a_material_file(path, where, key)
        entry = TextureEntry(*gltf_texture(path, part, which, cache))
    except (BadMaterial, BadFile, Unsupported, OSError) as exc:
        raise _sentence(where, path, exc) from None
    if entry.uv_map is not None and not maps_uvs:
        what = {
            "albedo": "base colour",
            "normal": "normal map",
            "emission": "emissive texture",
        }.get(which, "metallic-roughness texture")
        raise UserError(
            f"{_naming(where, path)}: the file is valid, but the {what} of part {part} has its "
            "own KHR_texture_transform, different from the one its mesh UVs are read with "
            "(the normal map's), and nmcompare looks this texture up at the mesh's UVs; give "
            "the material's textures one transform, or bake this one into its image."
        )
    return entry


@contextlib.contextmanager
def opened(entry: TextureEntry) -> Iterator[tuple[Path, str]]:
    """(image file, its description): the file itself, or a temporary copy of an embedded
    image (data: URI or GLB bufferView), so that every image goes through
    `nmcompare.io.textures`' one reader and its checks."""
    if entry.blob is None:
        yield entry.file, entry.label
        return
    with tempfile.TemporaryDirectory(prefix="nmcompare-image-") as folder:
        temp = Path(folder) / f"embedded{entry.suffix}"
        temp.write_bytes(entry.blob)
        yield temp, entry.label
