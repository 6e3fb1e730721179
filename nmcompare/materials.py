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
from dataclasses import dataclass
from pathlib import Path

from . import inputs
from .errors import UserError, cut, quote

OBJ_DEFAULT_CONVENTION = "opengl"
GLTF_DEFAULT_ALBEDO = (1.0, 1.0, 1.0)
OBJ_DEFAULT_ALBEDO = (0.5, 0.5, 0.5)
_MIME_SUFFIX = {"image/png": ".png", "image/jpeg": ".jpg"}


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


class _Fail(Exception):
    pass


def _naming(where: str, path: Path) -> str:
    """`where` and the file, the file once: the asset path is often `where` itself."""
    return where if str(path) in where else f"{where}: {path}"


def read_parts(path: Path, where: str) -> list[PartMaterial]:
    """Every part of a .gltf, .glb or .obj file with its material (one UserError sentence
    for a file or material that cannot be read)."""
    path = Path(path)
    try:
        if path.suffix.lower() == ".obj":
            return _obj_parts(path)
        doc, _ = _gltf_doc(path)
        return _gltf_parts(doc)
    except _Fail as exc:
        raise UserError(f"{_naming(where, path)}: {exc}; fix or re-export the asset.") from None
    except (AttributeError, KeyError, IndexError, TypeError, ValueError) as exc:
        raise UserError(
            f"{_naming(where, path)}: a malformed material ({type(exc).__name__}: {cut(exc)}); "
            "fix or re-export the asset."
        ) from None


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
            return TextureEntry(*_obj_texture(path, part, which, cache))
        return TextureEntry(*_gltf_texture(path, part, which, cache))
    except _Fail as exc:
        raise UserError(f"{_naming(where, path)}: {exc}; fix or re-export the asset.") from None


@contextlib.contextmanager
def opened(entry: TextureEntry) -> Iterator[tuple[Path, str]]:
    """(image file, its description): the file itself, or a temporary copy of an embedded
    image (data: URI or GLB bufferView), so that every image goes through
    `nmcompare.textures`' one reader and its checks."""
    if entry.blob is None:
        yield entry.file, entry.label
        return
    with tempfile.TemporaryDirectory(prefix="nmcompare-image-") as folder:
        temp = Path(folder) / f"embedded{entry.suffix}"
        temp.write_bytes(entry.blob)
        yield temp, entry.label


def _cached(cache: dict, key: tuple, make):
    if key not in cache:
        cache[key] = make()
    return cache[key]


# ---------------------------------------------------------------------------------- glTF


def _gltf_doc(path: Path):
    from .mesh_files import _Bad, _glb_chunks, _json

    try:
        data = inputs.read_regular(path)
    except OSError as exc:
        raise _Fail(f"cannot read the file ({exc.strerror or exc})") from None
    try:
        if path.suffix.lower() == ".glb":
            return _glb_chunks(data)
        return _json(data.removeprefix(b"\xef\xbb\xbf")), None
    except _Bad as exc:
        raise _Fail(f"not a valid glTF file ({exc})") from None


def _gltf_parts(doc: dict) -> list[PartMaterial]:
    from .mesh_files import _Bad, _mesh_instances

    try:
        instances = _mesh_instances(doc)
    except _Bad as exc:
        raise _Fail(f"bad scene or node ({exc})") from None
    out, seen = [], set()
    for mi, _ in instances:
        for pi, prim in enumerate(doc["meshes"][mi]["primitives"]):
            if prim.get("mode", 4) not in (4, 5, 6):
                continue  # points and lines: skipped by the mesh reader too
            label = f"meshes[{mi}].primitives[{pi}]"
            shown = label if label not in seen else f"{label} (instance {len(out)})"
            seen.add(label)
            has_tangents = "TANGENT" in prim.get("attributes", {})
            m = prim.get("material")
            if m is None:
                fields = (len(out), shown, "(none)", GLTF_DEFAULT_ALBEDO, False, False, 1.0)
                out.append(PartMaterial(*fields, "opengl", has_tangents))
                continue
            material = doc["materials"][m]
            pbr = material.get("pbrMetallicRoughness", {})
            factor = tuple(float(c) for c in pbr.get("baseColorFactor", (1, 1, 1, 1))[:3])
            base, normal = pbr.get("baseColorTexture"), material.get("normalTexture")
            if base is not None and normal is not None:
                if base.get("texCoord", 0) != normal.get("texCoord", 0):
                    raise _Fail(
                        f"materials[{m}] uses TEXCOORD_{base.get('texCoord', 0)} for its base "
                        f"colour and TEXCOORD_{normal.get('texCoord', 0)} for its normal map, "
                        "and nmcompare reads one UV set"
                    )
            scale = float(normal.get("scale", 1.0)) if normal is not None else 1.0
            if not 0 <= scale <= 1e6:
                raise _Fail(f"materials[{m}].normalTexture.scale is {scale}, not in 0..1e6")
            if not all(0 <= c <= 1 for c in factor):
                raise _Fail(f"materials[{m}] has a baseColorFactor outside [0, 1]")
            name = str(material.get("name", f"materials[{m}]"))
            fields = (len(out), shown, name, factor, base is not None, normal is not None, scale)
            out.append(PartMaterial(*fields, "opengl", has_tangents))
    return out


def _gltf_texture(path: Path, part: int, which: str, cache: dict):
    from .mesh_files import _Bad, _buffers, _item, _mesh_instances

    doc, glb_bin = _cached(cache, ("gltf", str(path)), lambda: _gltf_doc(path))
    parts = _cached(cache, ("parts", str(path)), lambda: _gltf_parts(doc))
    if not 0 <= part < len(parts):
        raise _Fail(f"there is no part {part} (the file has {len(parts)})")
    # Walk to the primitive again: the material index is what we need.
    prims = _cached(
        cache,
        ("primitives", str(path)),
        lambda: [
            prim
            for mi, _ in _mesh_instances(doc)
            for prim in doc["meshes"][mi]["primitives"]
            if prim.get("mode", 4) in (4, 5, 6)
        ],
    )
    m = prims[part].get("material")
    material = doc["materials"][m] if m is not None else {}
    ref = (
        material.get("pbrMetallicRoughness", {}).get("baseColorTexture")
        if which == "albedo"
        else material.get("normalTexture")
    )
    key = "baseColorTexture" if which == "albedo" else "normalTexture"
    if ref is None:
        raise _Fail(f"part {part} ({parts[part].label}) has no {key}")
    try:
        texture = _item(doc.get("textures"), ref.get("index"), f"materials[{m}].{key}.index")
        if "source" not in texture:
            raise _Fail(
                f"textures[{ref.get('index')}] has no PNG or JPEG source (only an extension's "
                "image, such as KTX2 or WebP, which nmcompare does not decode)"
            )
        s = texture["source"]
        image = _item(doc.get("images"), s, f"textures[{ref.get('index')}].source")
    except _Bad as exc:
        raise _Fail(str(exc)) from None
    label = f"{path.name} images[{s}]"
    suffix = _MIME_SUFFIX.get(image.get("mimeType"), ".png")
    uri = image.get("uri")
    if uri is not None:
        if uri.startswith("data:"):
            try:
                mime, blob = inputs.data_uri(uri)
            except ValueError as exc:
                raise _Fail(f"images[{s}] has {exc}") from None
            return None, label, blob, _MIME_SUFFIX.get(mime, suffix)
        try:
            return inputs.confined(path.parent, uri), f"{label} ({uri})", None, None
        except ValueError as exc:
            raise _Fail(f"images[{s}].uri {quote(uri)} is refused: {exc}") from None
    if "bufferView" not in image:
        raise _Fail(f"images[{s}] has neither a uri nor a bufferView")
    try:
        buffers = _cached(cache, ("buffers", str(path)), lambda: _buffers(doc, path, glb_bin))
        view = _item(doc.get("bufferViews"), image["bufferView"], f"images[{s}].bufferView")
        blob = _item(buffers, view.get("buffer", 0), "bufferView.buffer")
        start = int(view.get("byteOffset", 0))
        data = blob[start : start + int(view["byteLength"])]
    except (_Bad, KeyError, ValueError, TypeError) as exc:
        raise _Fail(f"images[{s}] cannot be read ({exc})") from None
    return None, label, data, suffix


# ----------------------------------------------------------------------------------- OBJ


def _obj_usage(path: Path) -> tuple[list[str | None], list[str]]:
    """Materials in order of first use by a face (as `mesh_files` numbers parts) and the
    `mtllib` files named."""
    try:
        data = inputs.read_regular(path)
    except OSError as exc:
        raise _Fail(f"cannot read the file ({exc.strerror or exc})") from None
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
            raise _Fail(f"mtllib {quote(lib)} is refused: {exc}") from None
        try:
            text = inputs.read_regular(target, limit=64 << 20).decode("utf-8", errors="replace")
        except OSError as exc:
            raise _Fail(f"cannot read mtllib {quote(lib)} ({exc.strerror or exc})") from None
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
                    raise _Fail(f"{lib} line {lineno}: Kd needs 3 numbers") from None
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
            raise _Fail(
                f"{lib} line {lineno}: the texture transform {option} is not applied by "
                "nmcompare (its UVs would be wrong); bake it into the UVs"
            )
        if option not in _MAP_OPTIONS:
            raise _Fail(f"{lib} line {lineno}: unknown map option {quote(option)}")
        if option == "-bm":
            try:
                out["scale"] = float(tokens[i + 1])
            except (IndexError, ValueError):
                raise _Fail(f"{lib} line {lineno}: -bm needs a number") from None
            if not 0 <= out["scale"] <= 1e6:  # the range the scene's normal_scale takes
                raise _Fail(f"{lib} line {lineno}: -bm {tokens[i + 1]} is not in 0..1e6")
        i += 1 + _MAP_OPTIONS[option]
    if i >= len(tokens):
        raise _Fail(f"{lib} line {lineno}: the map names no file")
    out["file"] = " ".join(tokens[i:])
    return out


def _obj_parts(path: Path) -> list[PartMaterial]:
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
            raise _Fail(f"material {quote(name)} has a Kd outside [0, 1]")
        normal = m.get("norm") or m.get("map_Bump")
        scale = normal["scale"] if normal else 1.0
        fields = (k, label, name, kd, "map_Kd" in m, normal is not None, scale)
        out.append(PartMaterial(*fields, OBJ_DEFAULT_CONVENTION, False))
    return out


def _obj_texture(path: Path, part: int, which: str, cache: dict):
    order, libs = _cached(cache, ("obj", str(path)), lambda: _obj_usage(path))
    if not 0 <= part < len(order):
        raise _Fail(f"there is no part {part} (the file has {len(order)})")
    name = order[part]
    mtl = _cached(cache, ("mtl", str(path)), lambda: _read_mtl(path, libs))
    m = mtl.get(name, {}) if name is not None else {}
    entry = m.get("map_Kd") if which == "albedo" else (m.get("norm") or m.get("map_Bump"))
    if entry is None:
        raise _Fail(f"material {quote(name)} has no {'map_Kd' if which == 'albedo' else 'norm'}")
    try:
        target = inputs.confined(path.parent, entry["file"])
    except ValueError as exc:
        raise _Fail(f"the map {quote(entry['file'])} is refused: {exc}") from None
    return target, f"{entry['file']} (material {name})", None, None
