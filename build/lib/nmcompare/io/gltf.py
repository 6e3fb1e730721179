"""glTF 2.0 (.gltf and .glb): meshes, node transforms, supplied tangents and materials,
read into `RawMesh` and `PartMaterial` records; see `nmcompare.io.mesh_files` (vertices,
UVs, the V flip, tangents) and `nmcompare.io.materials` (what a material gives) for the
rules written down once."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from nmcompare.core.errors import cut, quote
from nmcompare.core.meshes import transformed_tangents
from nmcompare.io import inputs
from nmcompare.io.parsed import BadFile, BadMaterial, PartMaterial, RawMesh, cached

GLTF_DEFAULT_ALBEDO = (1.0, 1.0, 1.0)
_MIME_SUFFIX = {"image/png": ".png", "image/jpeg": ".jpg"}

_GLTF_COMPONENTS = {5120: "i1", 5121: "u1", 5122: "i2", 5123: "u2", 5125: "u4", 5126: "f4"}
_GLTF_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_SUPPORTED_REQUIRED = {"KHR_mesh_quantization"}


_MAX_ACCESSOR_COUNT = 1 << 28  # a quarter billion elements: beyond any mesh we can render
_MAX_VERTICES = 1 << 28  # over all primitives and instances together
_MAX_NODE_DEPTH = 1000  # node hierarchies (skeletons included) are far shallower
_MAX_INSTANCES = 1 << 16  # a node tree sharing children can otherwise multiply exponentially
_MAX_BYTES = 1 << 62  # byte offsets and lengths


def _int(value, what: str, hi: int = _MAX_BYTES, lo: int = 0) -> int:
    """A JSON integer in lo..hi: JSON gives floats (1.5, 1e400 = Infinity, NaN), bools and
    strings as well, which `int()` would round, overflow on, or take as 0/1."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise BadFile(f"{what} is {quote(value)}, not an integer in {lo}..{hi}")
    return value


def _item(seq, index, what: str):
    """seq[index] for a JSON index: a whole number in range (no negative indexing)."""
    if not isinstance(seq, list):
        raise BadFile(f"{what} refers to a missing or malformed list")
    if not seq:
        raise BadFile(f"{what} is {quote(index)}, but the list it indexes is empty")
    return seq[_int(index, what, len(seq) - 1)]


_ATTRIBUTE_WIDTH = {"POSITION": 3, "NORMAL": 3, "TANGENT": 4, "TEXCOORD": 2}


def _glb_chunks(data: bytes) -> tuple[dict, bytes | None]:
    if data[:4] != b"glTF":
        raise BadFile("no 'glTF' magic at the start")
    if len(data) < 20:
        raise BadFile("the file is too short")
    version, length = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise BadFile(f"GLB version {version}, only version 2 is supported")
    pos, js, binary = 12, None, None
    while pos + 8 <= min(length, len(data)):
        clen, ctype = struct.unpack_from("<II", data, pos)
        chunk = data[pos + 8 : pos + 8 + clen]
        if len(chunk) != clen:
            raise BadFile("a chunk is cut short")
        if ctype == 0x4E4F534A and js is None:
            js = chunk
        elif ctype == 0x004E4942 and binary is None:
            binary = chunk
        pos += 8 + clen
    if js is None:
        raise BadFile("no JSON chunk")
    return _json(js), binary


def _json(raw: bytes) -> dict:
    try:
        doc = json.loads(raw.rstrip(b"\0 ").decode("utf-8"))  # some writers pad with NUL
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BadFile(f"bad JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise BadFile("the JSON is not an object")
    return doc


def _buffers(doc: dict, path: Path, glb_bin: bytes | None) -> list[bytes]:
    out = []
    buffers = doc.get("buffers", [])
    if not isinstance(buffers, list):
        raise BadFile("'buffers' is not a list")
    for i, buf in enumerate(buffers):
        if not isinstance(buf, dict):
            raise BadFile(f"buffers[{i}] is not an object")
        uri = buf.get("uri")
        length = _int(buf.get("byteLength", 0), f"buffers[{i}].byteLength")
        if uri is not None and not isinstance(uri, str):
            raise BadFile(f"buffers[{i}].uri is {quote(uri)}, not a string")
        if uri is None:
            if i != 0 or glb_bin is None:
                raise BadFile(f"buffers[{i}] has no uri and there is no GLB BIN chunk")
            blob = glb_bin
        elif uri.startswith("data:"):
            try:
                _, blob = inputs.data_uri(uri)
            except ValueError as exc:
                raise BadFile(f"buffers[{i}] has {exc}") from None
        else:
            try:
                target = inputs.confined(path.parent, uri)
            except ValueError as exc:
                raise BadFile(f"buffers[{i}].uri {quote(uri)} is refused: {exc}") from None
            try:  # only the bytes the buffer declares; a FIFO is refused, not waited on
                blob = inputs.read_regular(target, length=length)
            except OSError as exc:
                raise BadFile(
                    f"cannot read buffers[{i}] {quote(str(target))} ({exc.strerror or exc})"
                ) from None
        if len(blob) < length:
            raise BadFile(f"buffers[{i}] is shorter than its byteLength")
        out.append(blob)
    return out


def _accessor(doc: dict, buffers: list[bytes], index: int) -> np.ndarray:
    """Accessor `index` as a (count, width) float64 array (normalised ints scaled)."""
    acc = _item(doc.get("accessors"), index, "an accessor index")
    try:
        ctype = _GLTF_COMPONENTS[acc["componentType"]]
        width = _GLTF_WIDTH[acc["type"]]
        count = _int(acc["count"], "count", _MAX_ACCESSOR_COUNT)
        if "bufferView" in acc:
            out = _view_elements(doc, buffers, acc["bufferView"], acc, ctype, width, count)
            out = out.astype(np.float64)
        else:  # zeros (sparse values aside): no larger than the data the file carries
            available = sum(len(b) for b in buffers)
            if count > max(available, 1 << 16):
                raise BadFile(
                    f"count {count} has no bufferView and exceeds the {available} bytes of "
                    "the file's buffers"
                )
            out = np.zeros((count, width), dtype=np.float64)
        if "sparse" in acc:
            sp = acc["sparse"]
            n = _int(sp["count"], "sparse.count", count)
            idt = _GLTF_COMPONENTS[sp["indices"]["componentType"]]
            ids = _view_elements(
                doc, buffers, sp["indices"]["bufferView"], sp["indices"], idt, 1, n
            )
            vals = _view_elements(
                doc, buffers, sp["values"]["bufferView"], sp["values"], ctype, width, n
            )
            ids = ids[:, 0].astype(np.int64)
            if n and (ids.min() < 0 or ids.max() >= count):
                raise BadFile(f"sparse indices reach outside the {count} elements")
            out[ids] = vals
        if acc.get("normalized") and ctype != "f4":
            info = np.iinfo(np.dtype(ctype))
            out = np.maximum(out / info.max, -1.0)
        return out
    except BadFile as exc:
        raise BadFile(f"accessors[{index}] cannot be read ({exc})") from None
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise BadFile(
            f"accessors[{index}] cannot be read ({exc.__class__.__name__}: {cut(exc)})"
        ) from None


def _view_elements(doc, buffers, view_index, holder, ctype, width, count) -> np.ndarray:
    view = _item(doc.get("bufferViews"), view_index, "bufferView")
    blob = _item(buffers, view["buffer"], "bufferView.buffer")
    view_offset = _int(view.get("byteOffset", 0), "bufferView.byteOffset")
    base = view_offset + _int(holder.get("byteOffset", 0), "byteOffset")
    item = np.dtype("<" + ctype).itemsize
    elem = item * width
    stride = _int(view.get("byteStride", elem), "byteStride") or elem
    if "byteStride" in view and not (elem <= stride <= 252 and stride % 4 == 0):
        raise ValueError(f"byteStride {stride} is not a multiple of 4 in {elem}..252")
    end = view_offset + _int(view["byteLength"], "bufferView.byteLength")
    if count and base + stride * (count - 1) + elem > min(end, len(blob)):
        raise ValueError("the data runs past its bufferView")
    if count == 0:
        return np.zeros((0, width))
    # Column padding of matrices (MAT2/MAT3 of 1- and 2-byte types) is not handled.
    rows = np.lib.stride_tricks.as_strided(
        np.frombuffer(blob, dtype=np.uint8, count=stride * (count - 1) + elem, offset=base),
        shape=(count, elem),
        strides=(stride, 1),
    )
    return np.ascontiguousarray(rows).view("<" + ctype).reshape(count, width)


def _node_matrix(node: dict) -> np.ndarray:
    if not isinstance(node, dict):
        raise BadFile("a node is not an object")
    if "matrix" in node:
        return np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T  # column-major
    t = np.eye(4)
    t[:3, 3] = node.get("translation", (0.0, 0.0, 0.0))
    x, y, z, w = node.get("rotation", (0.0, 0.0, 0.0, 1.0))
    r = np.eye(4)
    r[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    s = np.diag([*node.get("scale", (1.0, 1.0, 1.0)), 1.0])
    return t @ r @ s


def _mesh_instances(doc: dict) -> list[tuple[int, np.ndarray]]:
    """(mesh index, world matrix) in pre-order over the default scene's node tree."""
    nodes = doc.get("nodes", [])
    scenes = doc.get("scenes")
    if not scenes:  # no scene: every mesh once, untransformed
        return [(i, np.eye(4)) for i in range(len(doc.get("meshes", [])))]
    roots = _item(scenes, doc.get("scene", 0), "scene").get("nodes", [])
    out: list[tuple[int, np.ndarray]] = []
    stack = [(_int(r, "a scene's node", len(nodes) - 1), np.eye(4), ()) for r in reversed(roots)]
    while stack:
        ni, parent, seen = stack.pop()
        if ni in seen:
            raise BadFile(f"nodes[{ni}] is its own ancestor")
        if len(seen) >= _MAX_NODE_DEPTH:
            raise BadFile(f"the node tree is more than {_MAX_NODE_DEPTH} levels deep")
        node = nodes[ni]
        world = parent @ _node_matrix(node)
        if "mesh" in node:
            out.append((_int(node["mesh"], f"nodes[{ni}].mesh"), world))
            if len(out) > _MAX_INSTANCES:
                raise BadFile(f"the node tree places meshes more than {_MAX_INSTANCES} times")
        for c in reversed(node.get("children", [])):
            stack.append((_int(c, f"nodes[{ni}].children", len(nodes) - 1), world, (*seen, ni)))
    return out


def _prim_faces(prim: dict, doc, buffers, nverts: int, label: str) -> np.ndarray | None:
    mode = prim.get("mode", 4)
    if mode not in (4, 5, 6):
        return None  # points and lines carry no surface
    if "indices" in prim:
        idx = _accessor(doc, buffers, prim["indices"])[:, 0].astype(np.int64)
    else:
        idx = np.arange(nverts, dtype=np.int64)
    if len(idx) and (idx.min() < 0 or idx.max() >= nverts):
        raise BadFile(f"{label} has indices outside its {nverts} vertices")
    if mode == 4:
        return idx[: len(idx) // 3 * 3].reshape(-1, 3)
    n = max(len(idx) - 2, 0)
    i = np.arange(n)
    if mode == 5:  # strip: (i, i+1+i%2, i+2-i%2)
        return np.stack([idx[i], idx[i + 1 + i % 2], idx[i + 2 - i % 2]], axis=1)
    return np.stack([idx[i + 1], idx[i + 2], np.full(n, idx[0])], axis=1)  # fan


def read_gltf(data: bytes, path: Path, binary: bool) -> RawMesh:
    doc, glb_bin = _glb_chunks(data) if binary else (_json(data), None)
    if not str(doc.get("asset", {}).get("version", "")).startswith("2"):
        raise BadFile("asset.version is not 2.x; only glTF 2.0 is supported")
    required = doc.get("extensionsRequired", [])
    if not isinstance(required, list):
        raise BadFile("extensionsRequired is not a list")
    unsupported = sorted(set(required) - _SUPPORTED_REQUIRED)
    if unsupported:
        raise BadFile(f"it requires the unsupported extension(s) {', '.join(unsupported)}")
    if "KHR_texture_transform" in doc.get("extensionsUsed", []):
        raise BadFile(
            "it uses KHR_texture_transform, which nmcompare does not apply (its UVs would be "
            "wrong); bake the transform into the UVs"
        )
    buffers = _buffers(doc, path, glb_bin)
    try:
        instances = _mesh_instances(doc)
        meshes = doc.get("meshes", [])
        parts = []
        for mesh_index, world in instances:
            for pi, prim in enumerate(_item(meshes, mesh_index, "a node's mesh")["primitives"]):
                parts.append((mesh_index, pi, prim, world))
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise BadFile(f"bad scene, node or mesh ({exc.__class__.__name__}: {exc})") from None

    pos, nrm, hasn, uvs, hasuv, tan, faces, origin = [], [], [], [], [], [], [], []
    part, part_info, seen_labels = [], [], set()
    gap = None
    offset = 0
    for mesh_index, pi, prim, world in parts:
        label = f"meshes[{mesh_index}].primitives[{pi}]"
        attrs = prim.get("attributes", {})
        if "POSITION" not in attrs:
            raise BadFile(f"{label} has no POSITION")
        p = _accessor(doc, buffers, attrs["POSITION"])
        for key in attrs:
            want = _ATTRIBUTE_WIDTH.get(key.split("_")[0] if key.startswith("TEXCOORD") else key)
            if want is None:
                continue
            acc = _item(doc.get("accessors"), attrs[key], f"{label} attribute {key}")
            if _GLTF_WIDTH.get(acc.get("type")) != want or acc.get("count") != len(p):
                raise BadFile(
                    f"{label} attribute {key} is {acc.get('count')} x {acc.get('type')}, but "
                    f"POSITION has {len(p)} vertices and {key} must be VEC{want}"
                )
        p = p[:, :3]
        if offset + len(p) > _MAX_VERTICES:
            raise BadFile(f"the primitives hold more than {_MAX_VERTICES} vertices in all")
        f = _prim_faces(prim, doc, buffers, len(p), label)
        if f is None:
            continue
        nv = len(p)
        lin = world[:3, :3]
        det = np.linalg.det(lin)
        if not abs(det) > 0:
            raise BadFile(f"the node transform of {label} is singular (a zero scale)")
        pos.append(p @ lin.T + world[:3, 3])
        if "NORMAL" in attrs:
            nrm.append(_accessor(doc, buffers, attrs["NORMAL"])[:, :3] @ np.linalg.inv(lin))
            hasn.append(np.ones(nv, bool))
        else:
            nrm.append(np.zeros((nv, 3)))
            hasn.append(np.zeros(nv, bool))
        tex_set = 0
        mat = prim.get("material")
        if mat is not None:
            try:
                material = _item(doc.get("materials"), mat, f"{label}.material")
                # The UV set of the normal map, else of the base colour (materials.py
                # refuses a material whose two textures name different sets).
                texture = material.get("normalTexture") or material.get(
                    "pbrMetallicRoughness", {}
                ).get("baseColorTexture", {})
                tex_set = _int(texture.get("texCoord", 0), "texCoord")
            except (BadFile, AttributeError):
                raise BadFile(
                    f"{label} names a missing or malformed material {quote(mat)}"
                ) from None
        key = f"TEXCOORD_{tex_set}"
        if key in attrs:
            uv = _accessor(doc, buffers, attrs[key])[:, :2].copy()
            uv[:, 1] = 1.0 - uv[:, 1]  # glTF top-left origin -> OpenGL bottom-left
            uvs.append(uv)
            hasuv.append(np.ones(nv, bool))
        else:
            uvs.append(np.zeros((nv, 2)))
            hasuv.append(np.zeros(nv, bool))
        if "TANGENT" in attrs:
            t = _accessor(doc, buffers, attrs["TANGENT"])
            if t.shape[1] != 4:
                raise BadFile(f"{label} has a TANGENT that is not VEC4")
            tan.append(transformed_tangents(t, world))
        else:
            tan.append(None)
            gap = gap or f"no TANGENT attribute on {label}"
        faces.append((f[:, ::-1] if det < 0 else f) + offset)
        part.append(np.full(len(f), len(part_info), np.int64))
        name = label if label not in seen_labels else f"{label} (instance {len(part_info)})"
        seen_labels.add(label)
        part_info.append((name, mat))
        origin.append((offset, nv, label))
        offset += nv

    def describe(i: int) -> str:
        for start, n, label in origin:
            if start <= i < start + n:
                return f"vertex {i - start} of {label}"
        return "?"

    if not pos:
        empty = np.zeros((0, 3))
        return RawMesh(
            empty, empty, np.zeros(0, bool), None, None, np.zeros((0, 3), np.int64), None,
            "no TANGENT", np.zeros(0, np.int64), describe,
        )  # fmt: skip
    has_uv = np.concatenate(hasuv)
    tangents = None if gap else np.concatenate(tan)
    if gap is None and not tan:
        gap = "no TANGENT attribute"
    return RawMesh(
        positions=np.concatenate(pos),
        normals=np.concatenate(nrm),
        has_normal=np.concatenate(hasn),
        uvs=np.concatenate(uvs) if has_uv.any() else None,
        has_uv=has_uv if has_uv.any() else None,
        faces=np.concatenate(faces).astype(np.int64),
        tangents=tangents,
        tangent_gap=gap,
        group=np.arange(offset),
        describe=describe,
        part=np.concatenate(part),
        part_info=tuple(part_info),
    )


# ------------------------------------------------------------------------------ materials


def gltf_doc(path: Path):
    try:
        data = inputs.read_regular(path)
    except OSError as exc:
        raise BadMaterial(f"cannot read the file ({exc.strerror or exc})") from None
    try:
        if path.suffix.lower() == ".glb":
            return _glb_chunks(data)
        return _json(data.removeprefix(b"\xef\xbb\xbf")), None
    except BadFile as exc:
        raise BadMaterial(f"not a valid glTF file ({exc})") from None


def gltf_parts(doc: dict) -> list[PartMaterial]:
    try:
        instances = _mesh_instances(doc)
    except BadFile as exc:
        raise BadMaterial(f"bad scene or node ({exc})") from None
    out, seen = [], set()
    for mesh_index, _ in instances:
        for pi, prim in enumerate(doc["meshes"][mesh_index]["primitives"]):
            if prim.get("mode", 4) not in (4, 5, 6):
                continue  # points and lines: skipped by the mesh reader too
            label = f"meshes[{mesh_index}].primitives[{pi}]"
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
                    raise BadMaterial(
                        f"materials[{m}] uses TEXCOORD_{base.get('texCoord', 0)} for its base "
                        f"colour and TEXCOORD_{normal.get('texCoord', 0)} for its normal map, "
                        "and nmcompare reads one UV set"
                    )
            scale = float(normal.get("scale", 1.0)) if normal is not None else 1.0
            if not 0 <= scale <= 1e6:
                raise BadMaterial(f"materials[{m}].normalTexture.scale is {scale}, not in 0..1e6")
            if not all(0 <= c <= 1 for c in factor):
                raise BadMaterial(f"materials[{m}] has a baseColorFactor outside [0, 1]")
            name = str(material.get("name", f"materials[{m}]"))
            fields = (len(out), shown, name, factor, base is not None, normal is not None, scale)
            out.append(PartMaterial(*fields, "opengl", has_tangents))
    return out


def gltf_texture(path: Path, part: int, which: str, cache: dict):
    doc, glb_bin = cached(cache, ("gltf", str(path)), lambda: gltf_doc(path))
    parts = cached(cache, ("parts", str(path)), lambda: gltf_parts(doc))
    if not 0 <= part < len(parts):
        raise BadMaterial(f"there is no part {part} (the file has {len(parts)})")
    # Walk to the primitive again: the material index is what we need.
    prims = cached(
        cache,
        ("primitives", str(path)),
        lambda: [
            prim
            for mesh_index, _ in _mesh_instances(doc)
            for prim in doc["meshes"][mesh_index]["primitives"]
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
        raise BadMaterial(f"part {part} ({parts[part].label}) has no {key}")
    try:
        texture = _item(doc.get("textures"), ref.get("index"), f"materials[{m}].{key}.index")
        if "source" not in texture:
            raise BadMaterial(
                f"textures[{ref.get('index')}] has no PNG or JPEG source (only an extension's "
                "image, such as KTX2 or WebP, which nmcompare does not decode)"
            )
        s = texture["source"]
        image = _item(doc.get("images"), s, f"textures[{ref.get('index')}].source")
    except BadFile as exc:
        raise BadMaterial(str(exc)) from None
    label = f"{path.name} images[{s}]"
    suffix = _MIME_SUFFIX.get(image.get("mimeType"), ".png")
    uri = image.get("uri")
    if uri is not None:
        if uri.startswith("data:"):
            try:
                mime, blob = inputs.data_uri(uri)
            except ValueError as exc:
                raise BadMaterial(f"images[{s}] has {exc}") from None
            return None, label, blob, _MIME_SUFFIX.get(mime, suffix)
        try:
            return inputs.confined(path.parent, uri), f"{label} ({uri})", None, None
        except ValueError as exc:
            raise BadMaterial(f"images[{s}].uri {quote(uri)} is refused: {exc}") from None
    if "bufferView" not in image:
        raise BadMaterial(f"images[{s}] has neither a uri nor a bufferView")
    try:
        buffers = cached(cache, ("buffers", str(path)), lambda: _buffers(doc, path, glb_bin))
        view = _item(doc.get("bufferViews"), image["bufferView"], f"images[{s}].bufferView")
        blob = _item(buffers, view.get("buffer", 0), "bufferView.buffer")
        start = int(view.get("byteOffset", 0))
        data = blob[start : start + int(view["byteLength"])]
    except (BadFile, KeyError, ValueError, TypeError) as exc:
        raise BadMaterial(f"images[{s}] cannot be read ({exc})") from None
    return None, label, data, suffix
