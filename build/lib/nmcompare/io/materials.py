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
    use the normal texture's texCoord set (the mesh reader reads one set).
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
from nmcompare.io.parsed import BadMaterial, PartMaterial, TextureEntry

ASSET_SUFFIXES = (".gltf", ".glb", ".obj")
"""Mesh files that name their own materials: what `validate` takes as an asset."""


def _naming(where: str, path: Path) -> str:
    """`where` and the file, the file once: the asset path is often `where` itself."""
    return where if str(path) in where else f"{where}: {path}"


def read_parts(path: Path, where: str) -> list[PartMaterial]:
    """Every part of a .gltf, .glb or .obj file with its material (one UserError sentence
    for a file or material that cannot be read)."""
    path = Path(path)
    try:
        if path.suffix.lower() == ".obj":
            return obj_parts(path)
        doc, _ = gltf_doc(path)
        return gltf_parts(doc)
    except BadMaterial as exc:
        raise UserError(f"{_naming(where, path)}: {exc}; fix or re-export the asset.") from None
    except (AttributeError, KeyError, IndexError, TypeError, ValueError) as exc:
        raise UserError(
            f"{_naming(where, path)}: a malformed material ({type(exc).__name__}: {cut(exc)}); "
            "fix or re-export the asset."
        ) from None


def texture_entry(
    path: Path, part: int, which: str, where: str, cache: dict | None = None
) -> TextureEntry:
    """A part's `albedo` or `normal` image. `cache` (a dict the caller keeps while it reads
    one scene) holds each file's parsed document, so k parts read the file once, not k
    times (a GLB is read whole, its binary chunk included)."""
    path = Path(path)
    cache = {} if cache is None else cache
    try:
        if path.suffix.lower() == ".obj":
            return TextureEntry(*obj_texture(path, part, which, cache))
        return TextureEntry(*gltf_texture(path, part, which, cache))
    except BadMaterial as exc:
        raise UserError(f"{_naming(where, path)}: {exc}; fix or re-export the asset.") from None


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
