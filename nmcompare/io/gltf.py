"""glTF 2.0 (.gltf and .glb): meshes, node transforms, supplied tangents and materials,
read into `RawMesh` and `PartMaterial` records; see `nmcompare.io.mesh_files` (vertices,
UVs, the V flip, tangents) and `nmcompare.io.materials` (what a material gives) for the
rules written down once.

The file comes from a stranger, so the reader is bounded before it works:
- the JSON's nesting depth is scanned before it is parsed (`gltf_json`);
- every value is type-checked where it is read, and a refusal names its JSON path;
- the node graph must be what glTF says it is, trees (one parent per node, scenes list
  roots), so a walk visits each node once, with caps on visits, depth and mesh instances;
- buffers are read lazily, only the ranges accessors and images use (`gltf_buffers`), after
  the memory the mesh will take is estimated from the accessors' counts.

Extensions read: KHR_mesh_quantization (integer attributes, normalised or not),
KHR_texture_transform (`nmcompare.io.texture_transform`: the mesh's UVs are the normal
map's transformed UVs, so tangents computed from them follow the transform) and
KHR_draco_mesh_compression (`nmcompare.io.draco`, with the optional DracoPy).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nmcompare.core import budget
from nmcompare.core.errors import quote
from nmcompare.core.meshes import transformed_tangents
from nmcompare.io import draco, inputs
from nmcompare.io import gltf_json as J
from nmcompare.io import texture_transform as tt
from nmcompare.io.gltf_buffers import Buffer, buffers, read_document
from nmcompare.io.parsed import BadFile, BadMaterial, PartMaterial, RawMesh, Unsupported, cached

GLTF_DEFAULT_ALBEDO = (1.0, 1.0, 1.0)
_MIME_SUFFIX = {"image/png": ".png", "image/jpeg": ".jpg"}

_COMPONENTS = {5120: "i1", 5121: "u1", 5122: "i2", 5123: "u2", 5125: "u4", 5126: "f4"}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_READ_EXTENSIONS = {"KHR_mesh_quantization", tt.EXTENSION, draco.EXTENSION}

_MAX_ACCESSOR_COUNT = 1 << 28  # a quarter billion elements: beyond any mesh we can render
_MAX_VERTICES = 1 << 28  # over all primitives and instances together
_MAX_NODE_DEPTH = 1000  # node hierarchies (skeletons included) are far shallower
_MAX_NODE_VISITS = 1 << 20  # nodes walked in the scene's trees
_MAX_INSTANCES = 1 << 16  # meshes placed by nodes

_ATTRIBUTE_WIDTH = {"POSITION": 3, "NORMAL": 3, "TANGENT": 4, "TEXCOORD": 2}


# ------------------------------------------------------------------------------ document


def _check_document(doc: dict) -> set[str]:
    """The version and the extensions a reader must know; returns extensionsRequired."""
    asset = J.field(doc, "asset", "", J.obj, {})
    version = asset.get("version")
    if not isinstance(version, str) or not version.startswith("2"):
        raise BadFile(f"asset.version is {quote(version)}; only glTF 2.0 is read")
    used = J.field(doc, "extensionsUsed", "", J.arr, [])
    required = J.field(doc, "extensionsRequired", "", J.arr, [])
    for key, names in (("extensionsUsed", used), ("extensionsRequired", required)):
        for i, name in enumerate(names):
            J.string(name, f"{key}[{i}]")
    unknown = sorted(set(required) - _READ_EXTENSIONS)
    if unknown:
        raise Unsupported(
            f"requires the glTF extension(s) {', '.join(unknown)}, which nmcompare does not read",
            "re-export the file without them",
        )
    if draco.EXTENSION in required and draco.decoder() is None:
        raise draco.missing(required=True)
    return set(required)


# ------------------------------------------------------------------------------- nodes


def _local_matrix(node: dict, where: str) -> np.ndarray:
    if "matrix" in node:
        m = np.array(J.numbers(node["matrix"], f"{where}.matrix", 16)).reshape(4, 4).T
        return m  # column-major in the file
    tx, ty, tz = J.field(node, "translation", where, lambda v, p: J.numbers(v, p, 3), [0, 0, 0])
    x, y, z, w = J.field(node, "rotation", where, lambda v, p: J.numbers(v, p, 4), [0, 0, 0, 1])
    sx, sy, sz = J.field(node, "scale", where, lambda v, p: J.numbers(v, p, 3), [1, 1, 1])
    m = np.eye(4)
    m[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    m[:3, :3] *= [sx, sy, sz]  # R @ diag(s)
    m[:3, 3] = tx, ty, tz
    return m


def _mesh_instances(doc: dict) -> list[tuple[int | None, int, np.ndarray]]:
    """(node, mesh, world matrix) in pre-order over the default scene's trees; without
    scenes every mesh once, untransformed.

    glTF 2.0 (section 3.5.3) requires the node hierarchy to be disjoint strict trees: no
    cycles, at most one parent per node, and a scene lists root nodes. A node reached a
    second time breaks that and is refused, so each node is visited at most once; without
    the rule a DAG of 40 levels with two edges to each child would place 2^40 instances.
    """
    J.field(doc, "nodes", "", J.arr, [])  # a list, if present
    scenes = J.field(doc, "scenes", "", J.arr, [])
    if not scenes:
        meshes = J.field(doc, "meshes", "", J.arr, [])
        return [(None, i, np.eye(4)) for i in range(len(meshes))]
    si = J.index(doc.get("scene", 0), "scene", doc, "scenes")
    scene = J.item(doc, "scenes", si)
    roots = J.field(scene, "nodes", f"scenes[{si}]", J.arr, [])
    reached: dict[int, str] = {}
    stack: list[tuple[int, np.ndarray, int]] = []
    for k in range(len(roots) - 1, -1, -1):
        r = J.index(roots[k], f"scenes[{si}].nodes[{k}]", doc, "nodes")
        if r in reached:
            raise BadFile(f"scenes[{si}].nodes lists nodes[{r}] twice")
        reached[r] = f"scenes[{si}].nodes"
        stack.append((r, np.eye(4), 1))
    out: list[tuple[int | None, int, np.ndarray]] = []
    visits = 0
    while stack:
        ni, parent, depth = stack.pop()
        visits += 1
        if visits > _MAX_NODE_VISITS:
            raise Unsupported(
                f"has more than {_MAX_NODE_VISITS} nodes in its scene",
                "merge nodes or split the scene",
            )
        if depth > _MAX_NODE_DEPTH:
            raise Unsupported(
                f"nests its nodes more than {_MAX_NODE_DEPTH} levels deep (at nodes[{ni}])",
                "flatten the node hierarchy",
            )
        where = f"nodes[{ni}]"
        node = J.item(doc, "nodes", ni)
        with np.errstate(all="ignore"):  # an overflow is found and named where it is used
            world = parent @ _local_matrix(node, where)
        if "mesh" in node:
            out.append((ni, J.index(node["mesh"], f"{where}.mesh", doc, "meshes"), world))
            if len(out) > _MAX_INSTANCES:
                raise Unsupported(
                    f"places meshes more than {_MAX_INSTANCES} times", "merge the instances"
                )
        children = J.field(node, "children", where, J.arr, [])
        for k in range(len(children) - 1, -1, -1):
            c = J.index(children[k], f"{where}.children[{k}]", doc, "nodes")
            if c in reached and reached[c] == f"{where}.children":
                raise BadFile(f"{where}.children lists nodes[{c}] twice")
            if c in reached:
                raise BadFile(
                    f"nodes[{c}] is reached twice, from {where}.children and from "
                    f"{reached[c]}; glTF's nodes must form trees (one parent per node, no "
                    "cycles, scenes list only roots)"
                )
            reached[c] = f"{where}.children"
            stack.append((c, world, depth + 1))
    return out


# ---------------------------------------------------------------------------- parts


@dataclass(frozen=True)
class TextureRef:
    """One textureInfo of a material: its texture, UV set and KHR_texture_transform."""

    where: str  # "materials[0].normalTexture"
    info: dict
    texture: int
    tex_coord: int
    transform: np.ndarray | None  # 3x3, glTF UV space (None: identity)


@dataclass(frozen=True)
class Part:
    """A triangle primitive with every placement of it: (node, world matrix) for each node
    that places its mesh (one, untransformed, without scenes).

    A part is a primitive, not a placement: instances of a mesh share its material, UVs
    and map, so their triangles are one part's, checked and drawn together (1,001
    placements as 1,001 parts cost 29 s in `validate --size 16 --views 1`, nearly all of it
    per part)."""

    mesh: int
    prim: int
    placements: list  # [(node or None, (4, 4) world matrix)], in scene order
    data: dict
    label: str
    material: int | None
    normal: TextureRef | None
    base: TextureRef | None

    @property
    def name(self) -> str:
        """The part's label in reports: its JSON path, with its count of placements."""
        n = len(self.placements)
        return self.label if n == 1 else f"{self.label} ({n} instances)"

    @property
    def uv_ref(self) -> TextureRef | None:
        """The texture whose UVs the mesh carries: the normal map's, else the base colour's
        (`materials` refuses a material whose two use different sets)."""
        return self.normal or self.base


def _texture_ref(doc: dict, holder: dict, key: str, where: str) -> TextureRef | None:
    info = J.field(holder, key, where, J.obj)
    if info is None:
        return None
    path = f"{where}.{key}"
    texture = J.integer(info.get("index"), f"{path}.index")  # checked against textures when read
    tex_coord = J.integer(info.get("texCoord", 0), f"{path}.texCoord", 1 << 16)
    override, transform = tt.of_texture_info(info, path)
    if override is not None:
        tex_coord = J.integer(override, f"{path}.extensions.{tt.EXTENSION}.texCoord", 1 << 16)
    return TextureRef(path, info, texture, tex_coord, transform)


def triangle_parts(doc: dict) -> list[Part]:
    """Every triangle primitive with its placements, in the order parts are numbered
    everywhere (`LoadedMesh.parts`): a pre-order walk of the scene's nodes, a mesh's
    primitives in order where the walk first places it; points and lines are skipped.
    Types are checked on the way."""
    out = []
    placed: dict[int, list[Part]] = {}  # mesh -> its parts, placed again by a later node
    for node, mesh_index, world in _mesh_instances(doc):
        if mesh_index in placed:
            for part in placed[mesh_index]:
                part.placements.append((node, world))
            continue
        placed[mesh_index] = []
        mesh = J.item(doc, "meshes", mesh_index)
        prims = J.field(mesh, "primitives", f"meshes[{mesh_index}]", J.arr)
        if not prims:
            raise BadFile(f"meshes[{mesh_index}] has no primitives (glTF requires at least one)")
        for pi, prim in enumerate(prims):
            label = f"meshes[{mesh_index}].primitives[{pi}]"
            prim = J.obj(prim, label)
            if J.integer(prim.get("mode", 4), f"{label}.mode", 6) not in (4, 5, 6):
                continue  # points and lines carry no surface
            attrs = J.field(prim, "attributes", label, J.obj)
            if attrs is None:
                raise BadFile(f"{label} has no attributes")
            m = prim.get("material")
            normal = base = None
            if m is not None:
                m = J.index(m, f"{label}.material", doc, "materials")
                where = f"materials[{m}]"
                material = J.item(doc, "materials", m)
                normal = _texture_ref(doc, material, "normalTexture", where)
                pbr = J.field(material, "pbrMetallicRoughness", where, J.obj, {})
                base = _texture_ref(doc, pbr, "baseColorTexture", f"{where}.pbrMetallicRoughness")
            part = Part(mesh_index, pi, [(node, world)], prim, label, m, normal, base)
            out.append(part)
            placed[mesh_index].append(part)
    return out


def _supplies_tangents(part: Part) -> bool:
    """TANGENT is there and still describes the UVs the mesh is read with."""
    ref = part.uv_ref
    return "TANGENT" in part.data["attributes"] and tt.keeps_tangents(
        None if ref is None else ref.transform
    )


# --------------------------------------------------------------------------- accessors


def _accessor(doc: dict, bufs: list[Buffer], index: int) -> np.ndarray:
    """Accessor `index` as a (count, width) float64 array (normalised ints scaled)."""
    where = f"accessors[{index}]"
    acc = J.item(doc, "accessors", index)
    ctype = _component(acc, where)
    width = _width(acc, where)
    count = J.integer(acc.get("count"), f"{where}.count", _MAX_ACCESSOR_COUNT)
    if "bufferView" in acc:
        out = _view_elements(doc, bufs, acc, where, ctype, width, count).astype(np.float64)
    else:  # zeros (sparse values aside): no larger than the data the file carries
        available = sum(b.length for b in bufs)
        if count > max(available, 1 << 16):
            raise BadFile(
                f"{where}.count is {count} with no bufferView, more than the {available} "
                "bytes of the file's buffers"
            )
        out = np.zeros((count, width), dtype=np.float64)
    if "sparse" in acc:
        sp = J.obj(acc["sparse"], f"{where}.sparse")
        n = J.integer(sp.get("count"), f"{where}.sparse.count", count)
        ind = J.field(sp, "indices", f"{where}.sparse", J.obj)
        val = J.field(sp, "values", f"{where}.sparse", J.obj)
        if ind is None or val is None:
            raise BadFile(f"{where}.sparse lacks indices or values")
        iw = f"{where}.sparse.indices"
        itype = _component(ind, iw)
        ids = _view_elements(doc, bufs, ind, iw, itype, 1, n)[:, 0].astype(np.int64)
        vals = _view_elements(doc, bufs, val, f"{where}.sparse.values", ctype, width, n)
        if n and (ids.min() < 0 or ids.max() >= count):
            raise BadFile(f"{iw} reach outside the {count} elements of {where}")
        out[ids] = vals
    if J.field(acc, "normalized", where, _boolean, False) and ctype != "f4":
        out = _normalized(out, ctype)
    return out


def _normalized(values: np.ndarray, ctype: str) -> np.ndarray:
    """glTF's normalised integers: c / max, at least -1 (spec, section 3.11)."""
    return np.maximum(values / np.iinfo(np.dtype(ctype)).max, -1.0)


def _boolean(value, where: str) -> bool:
    if not isinstance(value, bool):
        raise BadFile(f"{where} is {quote(value)}, not true or false")
    return value


def _component(holder: dict, where: str) -> str:
    value = holder.get("componentType")
    if isinstance(value, bool) or value not in _COMPONENTS:
        raise BadFile(
            f"{where}.componentType is {quote(value)}, not one of "
            f"{', '.join(str(k) for k in _COMPONENTS)}"
        )
    return _COMPONENTS[value]


def _width(acc: dict, where: str) -> int:
    value = acc.get("type")
    if not isinstance(value, str) or value not in _WIDTH:
        raise BadFile(f"{where}.type is {quote(value)}, not one of {', '.join(_WIDTH)}")
    return _WIDTH[value]


def _view_elements(doc, bufs, holder: dict, where: str, ctype, width, count) -> np.ndarray:
    """`count` elements of `width` components through holder's bufferView, reading only
    the bytes they span."""
    vi = J.index(holder.get("bufferView"), f"{where}.bufferView", doc, "bufferViews")
    vw = f"bufferViews[{vi}]"
    view = J.item(doc, "bufferViews", vi)
    bi = J.index(view.get("buffer"), f"{vw}.buffer", doc, "buffers")
    if bi >= len(bufs):
        raise BadFile(f"{vw}.buffer is {bi}, but the file has {len(bufs)} buffers")
    view_offset = J.integer(view.get("byteOffset", 0), f"{vw}.byteOffset")
    view_length = J.integer(view.get("byteLength"), f"{vw}.byteLength")
    if view_offset + view_length > bufs[bi].length:
        raise BadFile(f"{vw} runs past the end of buffers[{bi}] ({bufs[bi].length} bytes)")
    offset = J.integer(holder.get("byteOffset", 0), f"{where}.byteOffset")
    elem = np.dtype("<" + ctype).itemsize * width
    stride = elem
    if "byteStride" in view:
        stride = J.integer(view["byteStride"], f"{vw}.byteStride", 252, 4)
        if stride % 4 or stride < elem:
            raise BadFile(f"{vw}.byteStride is {stride}, not a multiple of 4 in {elem}..252")
    if count == 0:
        return np.zeros((0, width))
    span = stride * (count - 1) + elem
    if offset + span > view_length:
        raise BadFile(
            f"{where} needs {span} bytes from byte {offset} of {vw}, which holds {view_length}"
        )
    raw = bufs[bi].read(view_offset + offset, span)
    # Column padding of matrices (MAT2/MAT3 of 1- and 2-byte types) is not handled.
    rows = np.lib.stride_tricks.as_strided(
        np.frombuffer(raw, dtype=np.uint8), shape=(count, elem), strides=(stride, 1)
    )
    return np.ascontiguousarray(rows).view("<" + ctype).reshape(count, width)


# ------------------------------------------------------------------------ a primitive


class _Attributes:
    """A primitive's vertex data, from its accessors or its Draco-compressed bufferView."""

    def __init__(self, doc, bufs, part: Part, decoded: dict):
        """`decoded` is shared by the primitives of one read: Draco meshes by primitive and
        accessor arrays by index (instances of a mesh read each accessor once)."""
        self.doc, self.bufs, self.part, self.decoded = doc, bufs, part, decoded
        self.attrs = part.data["attributes"]
        self.mesh = None
        exts = J.field(part.data, "extensions", part.label, J.obj, {})
        ext = J.field(exts, draco.EXTENSION, f"{part.label}.extensions", J.obj)
        self.ids: dict = {}
        if ext is not None:
            where = f"{part.label}.extensions.{draco.EXTENSION}"
            self.ids = J.field(ext, "attributes", where, J.obj, {})
            if draco.decoder() is None:
                if any("bufferView" not in self._acc(a) for a in self.ids if a in self.attrs):
                    raise draco.missing(required=False)
                self.ids = {}  # read the uncompressed copy the file also carries
            else:
                key = (part.mesh, part.prim)
                if key not in decoded:
                    data = _view_bytes(doc, bufs, ext.get("bufferView"), where)
                    decoded[key] = draco.decode(data, where)
                self.mesh = decoded[key]

    def _acc(self, name: str) -> dict:
        i = J.index(self.attrs[name], f"{self.part.label}.attributes.{name}", self.doc, "accessors")
        return J.item(self.doc, "accessors", i)

    def __contains__(self, name: str) -> bool:
        return name in self.attrs

    def get(self, name: str) -> np.ndarray:
        where = f"{self.part.label}.attributes.{name}"
        i = J.index(self.attrs[name], where, self.doc, "accessors")
        if self.mesh is None or name not in self.ids:
            return self._accessor(i)
        uid = J.integer(self.ids[name], f"{self.part.label}.extensions.{draco.EXTENSION}.{name}")
        data = draco.attribute(self.mesh, uid, where)
        acc = J.item(self.doc, "accessors", i)
        count = J.integer(acc.get("count"), f"accessors[{i}].count", _MAX_ACCESSOR_COUNT)
        if len(data) != count:
            raise BadFile(f"{where} decodes to {len(data)} values, but accessors[{i}] has {count}")
        ctype = _component(acc, f"accessors[{i}]")
        width = _width(acc, f"accessors[{i}]")
        if data.shape[1] != width:
            raise BadFile(
                f"{where} decodes to {data.shape[1]} components, but accessors[{i}] is "
                f"{acc.get('type')}"
            )
        out = data.astype(np.float64)
        if acc.get("normalized") is True and data.dtype.kind in "iu":
            out = _normalized(out, ctype)
        return out

    def indices(self, nverts: int) -> np.ndarray:
        if self.mesh is not None:
            return draco.faces(self.mesh)
        if "indices" in self.part.data:
            i = J.index(
                self.part.data["indices"], f"{self.part.label}.indices", self.doc, "accessors"
            )
            return self._accessor(i)[:, 0].astype(np.int64)
        return np.arange(nverts, dtype=np.int64)

    def _accessor(self, i: int) -> np.ndarray:
        """Accessor i, kept for the read when several primitive instances use it."""
        key = ("accessor", i)
        if key in self.decoded:
            return self.decoded[key]
        values = _accessor(self.doc, self.bufs, i)
        if self.decoded["uses"].get(i, 0) > 1:
            values.flags.writeable = False  # shared by instances
            self.decoded[key] = values
        return values

    @property
    def mode(self) -> int:
        return 4 if self.mesh is not None else self.part.data.get("mode", 4)


def _view_bytes(doc: dict, bufs: list[Buffer], value, where: str) -> bytes:
    """The whole bufferView `value` (an image, a Draco mesh) that `where` names."""
    vi = J.index(value, f"{where}.bufferView", doc, "bufferViews")
    length = J.integer(
        J.item(doc, "bufferViews", vi).get("byteLength"), f"bufferViews[{vi}].byteLength"
    )
    view = {"bufferView": vi}
    return _view_elements(doc, bufs, view, where, "u1", 1, length).tobytes()


def _mesh_uv_transform(ref: TextureRef | None, label: str) -> np.ndarray | None:
    """The KHR_texture_transform the mesh's UVs are read through (None: none)."""
    if ref is None or ref.transform is None:
        return None
    if not tt.invertible(ref.transform):
        raise Unsupported(
            f"has a {tt.EXTENSION} on {ref.where} whose scale has a 0, which collapses the "
            f"UVs of {label} onto a line (no tangent frame)",
            "give it a non-zero scale",
        )
    return ref.transform


def _triangles(idx: np.ndarray, mode: int) -> np.ndarray:
    if mode == 4:
        return idx[: len(idx) // 3 * 3].reshape(-1, 3)
    n = max(len(idx) - 2, 0)
    i = np.arange(n)
    if mode == 5:  # strip: (i, i+1+i%2, i+2-i%2)
        return np.stack([idx[i], idx[i + 1 + i % 2], idx[i + 2 - i % 2]], axis=1)
    return np.stack([idx[i + 1], idx[i + 2], np.full(n, idx[0])], axis=1)  # fan


def _check_memory(doc: dict, parts: list[Part]) -> None:
    """Refuse, before any buffer is read, a mesh whose vertices and triangles (from the
    accessors' counts, instances included) would not fit in memory once read and rendered
    (`budget`'s per-vertex and per-face bytes)."""
    vertices = faces = 0
    for part in parts:
        attrs = part.data["attributes"]
        if "POSITION" not in attrs:
            raise BadFile(f"{part.label} has no POSITION")
        for name, key in (("POSITION", attrs["POSITION"]), ("indices", part.data.get("indices"))):
            if key is None:
                continue
            where = f"{part.label}.{'attributes.' if name == 'POSITION' else ''}{name}"
            acc = J.item(doc, "accessors", J.index(key, where, doc, "accessors"))
            count = J.integer(acc.get("count"), f"accessors[{key}].count", _MAX_ACCESSOR_COUNT)
            placed = len(part.placements)
            vertices += count * placed if name == "POSITION" else 0
            if name == "indices" or part.data.get("indices") is None:
                per = count // 3 if part.data.get("mode", 4) == 4 else max(count - 2, 0)
                faces += per * placed
    if vertices > _MAX_VERTICES:
        raise Unsupported(
            f"holds {vertices:,} vertices in its mesh instances, more than nmcompare's "
            f"{_MAX_VERTICES:,}",
            "decimate the mesh or place fewer instances",
        )
    job = budget.Estimate(
        budget.BASE_BYTES, 0, 0, vertices * budget.VERTEX_BYTES + faces * budget.FACE_BYTES
    )
    room = budget.room_for(job)
    if room is not None and job.total > room:
        raise Unsupported(
            f"holds {vertices:,} vertices and {faces:,} triangles in its mesh instances, about "
            f"{job.total / 2**30:.1f} GiB of memory to read and render, but only "
            f"{room / 2**30:.1f} GiB is available",
            "decimate the mesh, place fewer instances, or free memory",
        )


# ------------------------------------------------------------------------------- read


def read_gltf(path: Path, binary: bool) -> RawMesh:
    """The meshes of a .gltf or .glb file (see the module docstring). `OSError` for the
    file itself, `BadFile` for a broken one, `Unsupported` for a valid one it cannot read."""
    doc, glb_bin = read_document(path, binary)
    _check_document(doc)
    parts = triangle_parts(doc)
    _check_memory(doc, parts)
    bufs = buffers(doc, path, glb_bin)
    try:
        with np.errstate(all="ignore"):  # every overflow and NaN is checked and named
            return _read_parts(doc, bufs, parts)
    except MemoryError:
        raise Unsupported(
            "needs more memory than is available to read its meshes",
            "free memory or decimate the mesh",
        ) from None


def _world_linear(part: Part, node: int | None, world: np.ndarray) -> tuple[np.ndarray, float]:
    where = "the scene's transform" if node is None else f"nodes[{node}]"
    if not np.isfinite(world).all():
        raise BadFile(
            f"{where} places {part.label} with a non-finite matrix (its own and its "
            "ancestors' transforms multiplied overflow)"
        )
    lin = world[:3, :3]
    det = float(np.linalg.det(lin))
    if not np.isfinite(det):
        raise BadFile(f"{where} places {part.label} with a non-finite matrix (it overflows)")
    if det == 0:
        raise Unsupported(
            f"places {part.label} at {where} with a singular matrix (a zero scale), which "
            "flattens it and leaves no normals to shade",
            "remove that node or give it a non-zero scale",
        )
    return lin, det


def _read_parts(doc: dict, bufs: list[Buffer], parts: list[Part]) -> RawMesh:
    pos, nrm, hasn, uvs, hasuv, tan, hast, faces, origin = [], [], [], [], [], [], [], [], []
    part_index, part_info = [], []
    gap = None
    offset = 0
    uses: dict[int, int] = {}  # accessor -> primitive instances that read it
    for part in parts:
        for i in (*part.data["attributes"].values(), part.data.get("indices")):
            if isinstance(i, int):
                uses[i] = uses.get(i, 0) + 1
    decoded: dict = {"uses": uses}
    for part in parts:
        label = part.label
        attrs = _Attributes(doc, bufs, part, decoded)
        p = attrs.get("POSITION")
        for key in attrs.attrs:
            want = _ATTRIBUTE_WIDTH.get(key.split("_")[0] if key.startswith("TEXCOORD") else key)
            if want is None:
                continue
            where = f"{label}.attributes.{key}"
            ai = J.index(attrs.attrs[key], where, doc, "accessors")
            acc = J.item(doc, "accessors", ai)
            if _width(acc, f"accessors[{ai}]") != want or acc.get("count") != len(p):
                raise BadFile(
                    f"{where} is {quote(acc.get('count'))} x {quote(acc.get('type'))}, but "
                    f"POSITION has {len(p)} vertices and {key} must be VEC{want}"
                )
        p = p[:, :3]
        idx = attrs.indices(len(p))
        if len(idx) and (idx.min() < 0 or idx.max() >= len(p)):
            raise BadFile(f"{label} has indices outside its {len(p)} vertices")
        f = _triangles(idx, attrs.mode)
        nv = len(p)
        normal = attrs.get("NORMAL")[:, :3] if "NORMAL" in attrs else None
        ref = part.uv_ref
        tex_set = 0 if ref is None else ref.tex_coord
        key = f"TEXCOORD_{tex_set}"
        uv = None
        if key in attrs:
            uv = attrs.get(key)[:, :2]
            transform = _mesh_uv_transform(ref, label)
            if transform is not None:
                uv = tt.apply(transform, uv)
            uv = np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1)  # glTF top-left -> bottom-left
        tangent = None
        if "TANGENT" in attrs and _supplies_tangents(part):
            tangent = attrs.get("TANGENT")
            if tangent.shape[1] != 4:
                raise BadFile(f"{label}.attributes.TANGENT is not VEC4")
        elif "TANGENT" in attrs:
            gap = gap or (
                f"a TANGENT on {label} that does not follow its UVs ({ref.where} has a "
                f"{tt.EXTENSION} that rotates or mirrors them)"
            )
        if tangent is None:
            gap = gap or f"no TANGENT attribute on {label}"
        for node, world in part.placements:  # every instance: the same data, placed
            if offset + nv > _MAX_VERTICES:
                raise Unsupported(
                    f"holds more than {_MAX_VERTICES} vertices in all", "decimate the mesh"
                )
            lin, det = _world_linear(part, node, world)
            pos.append(p @ lin.T + world[:3, 3])
            if normal is not None:
                nrm.append(normal @ np.linalg.inv(lin))
                hasn.append(np.ones(nv, bool))
            else:
                nrm.append(np.zeros((nv, 3)))
                hasn.append(np.zeros(nv, bool))
            uvs.append(uv if uv is not None else np.zeros((nv, 2)))
            hasuv.append(np.full(nv, uv is not None))
            if tangent is not None:
                tan.append(transformed_tangents(tangent, world))
                hast.append(np.ones(nv, bool))
            else:
                tan.append(np.tile([1.0, 0.0, 0.0, 1.0], (nv, 1)))
                hast.append(np.zeros(nv, bool))
            faces.append((f[:, ::-1] if det < 0 else f) + offset)
            part_index.append(np.full(len(f), len(part_info), np.int64))
            origin.append((offset, nv, label))
            offset += nv
        part_info.append((part.name, part.material))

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
    has_tangent = np.concatenate(hast)
    # Parts without TANGENT keep (1, 0, 0, 1) rows, marked in `has_tangent`: a file of parts
    # with and without it gives each part what it has.
    tangents = np.concatenate(tan) if has_tangent.any() else None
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
        part=np.concatenate(part_index),
        part_info=tuple(part_info),
        has_tangent=None if has_tangent.all() else has_tangent,
    )


# ------------------------------------------------------------------------------ materials


def gltf_doc(path: Path) -> tuple[dict, Buffer | None]:
    """(document, GLB BIN chunk) of a .gltf or .glb; only the JSON is read. `OSError` for
    the file, `BadFile` / `Unsupported` for its content."""
    doc, glb_bin = read_document(path, path.suffix.lower() == ".glb")
    _check_document(doc)
    return doc, glb_bin


def gltf_parts(doc: dict) -> list[PartMaterial]:
    out = []
    for k, part in enumerate(triangle_parts(doc)):
        shown = part.name
        has_tangents = _supplies_tangents(part)
        if part.material is None:  # the spec's default material: white, metallic 1, roughness 1
            fields = (k, shown, "(none)", GLTF_DEFAULT_ALBEDO, False, False, 1.0)
            out.append(PartMaterial(*fields, "opengl", has_tangents, metallic=1.0))
            continue
        m = part.material
        where = f"materials[{m}]"
        material = J.item(doc, "materials", m)
        pbr = J.field(material, "pbrMetallicRoughness", where, J.obj, {})
        factor4 = J.field(
            pbr, "baseColorFactor", f"{where}.pbrMetallicRoughness",
            lambda v, p: J.numbers(v, p, 4), [1.0, 1.0, 1.0, 1.0],
        )  # fmt: skip
        factor = tuple(factor4[:3])
        base, normal = part.base, part.normal
        if base is not None and normal is not None and base.tex_coord != normal.tex_coord:
            raise BadMaterial(
                f"{where} uses TEXCOORD_{base.tex_coord} for its base colour and "
                f"TEXCOORD_{normal.tex_coord} for its normal map, and nmcompare reads one UV "
                "set per part"
            )
        scale = 1.0
        if normal is not None:
            scale = J.field(normal.info, "scale", normal.where, J.number, 1.0)
        if not 0 <= scale <= 1e6:
            raise BadMaterial(f"{where}.normalTexture.scale is {scale:g}, not in 0..1e6")
        if not all(0 <= c <= 1 for c in factor):
            raise BadMaterial(
                f"{where}.pbrMetallicRoughness.baseColorFactor is {factor4}, outside [0, 1]"
            )
        name = material.get("name", where)
        name = name if isinstance(name, str) else where
        fields = (k, shown, name, factor, base is not None, normal is not None, scale)
        rest = _metallic_roughness(doc, material, pbr, where)
        out.append(PartMaterial(*fields, "opengl", has_tangents, **rest))
    return out


def _metallic_roughness(doc: dict, material: dict, pbr: dict, where: str) -> dict:
    """The rest of a glTF material as `PartMaterial` fields: metallicFactor and
    roughnessFactor (default 1, spec section 3.9.2) and whether metallicRoughnessTexture
    multiplies them; emissiveFactor (default black) times KHR_materials_emissive_strength's
    emissiveStrength (default 1), and whether emissiveTexture multiplies it; whether an
    occlusionTexture is there (not applied: `nmcompare.modes.material` says why)."""
    at = f"{where}.pbrMetallicRoughness"

    def unit(value, path):
        return J.number(value, path, 0.0, 1.0)

    emissive = J.field(
        material, "emissiveFactor", where, lambda v, p: J.numbers(v, p, 3), [0.0, 0.0, 0.0]
    )
    if not all(0 <= c <= 1 for c in emissive):
        raise BadMaterial(f"{where}.emissiveFactor is {emissive}, outside [0, 1]")
    extensions = J.field(material, "extensions", where, J.obj, {})
    strength = J.field(extensions, EMISSIVE_STRENGTH, f"{where}.extensions", J.obj, {})
    strength = J.field(
        strength,
        "emissiveStrength",
        f"{where}.extensions.{EMISSIVE_STRENGTH}",
        lambda v, p: J.number(v, p, 0.0, MAX_EMISSIVE_STRENGTH),
        1.0,
    )
    textured = _texture_ref(doc, pbr, "metallicRoughnessTexture", at) is not None
    return {
        "metallic": J.field(pbr, "metallicFactor", at, unit, 1.0),
        "roughness": J.field(pbr, "roughnessFactor", at, unit, 1.0),
        "metallic_texture": textured,
        "roughness_texture": textured,
        "emission": tuple(c * strength for c in emissive),
        "emission_texture": _texture_ref(doc, material, "emissiveTexture", where) is not None,
        "occlusion_texture": _texture_ref(doc, material, "occlusionTexture", where) is not None,
    }


EMISSIVE_STRENGTH = "KHR_materials_emissive_strength"
MAX_EMISSIVE_STRENGTH = 1e6
_MATERIAL_TEXTURES = {  # which -> (in pbrMetallicRoughness?, key)
    "roughness": (True, "metallicRoughnessTexture"),
    "metallic": (True, "metallicRoughnessTexture"),
    "emission": (False, "emissiveTexture"),
}


def _material_texture(doc: dict, found: Part, which: str) -> tuple[TextureRef | None, str]:
    """(the part's textureInfo for `which`, its key): the base colour and normal map from
    the part, the metallic-roughness and emissive textures from its material, on the UV set
    the mesh is read with (`Part.uv_ref`) or refused: another set would be looked up at the
    wrong UVs."""
    if which in ("albedo", "normal"):
        key = "baseColorTexture" if which == "albedo" else "normalTexture"
        return (found.base if which == "albedo" else found.normal), key
    in_pbr, key = _MATERIAL_TEXTURES[which]
    if found.material is None:
        return None, key
    where = f"materials[{found.material}]"
    material = J.item(doc, "materials", found.material)
    holder = J.field(material, "pbrMetallicRoughness", where, J.obj, {}) if in_pbr else material
    ref = _texture_ref(doc, holder, key, f"{where}.pbrMetallicRoughness" if in_pbr else where)
    uv_set = 0 if found.uv_ref is None else found.uv_ref.tex_coord
    if ref is not None and ref.tex_coord != uv_set:
        raise BadMaterial(
            f"{ref.where} uses TEXCOORD_{ref.tex_coord} while the part's UVs are "
            f"TEXCOORD_{uv_set}, and nmcompare reads one UV set per part; re-export it on one "
            "UV set, or render with --material diffuse"
        )
    return ref, key


def gltf_texture(path: Path, part: int, which: str, cache: dict):
    """(file, label, blob, suffix, uv_map) of a part's `albedo`, `normal`, `roughness`,
    `metallic` (both the metallicRoughnessTexture) or `emission` image
    (`TextureEntry`'s fields); `uv_map` is the texture's KHR_texture_transform relative
    to the one the mesh's UVs were read with (None when they agree)."""
    doc, glb_bin = cached(cache, ("gltf", str(path)), lambda: gltf_doc(path))
    parts = cached(cache, ("parts", str(path)), lambda: triangle_parts(doc))
    if not 0 <= part < len(parts):
        raise BadMaterial(f"there is no part {part} (the file has {len(parts)})")
    found = parts[part]
    ref, key = _material_texture(doc, found, which)
    if ref is None:
        raise BadMaterial(f"part {part} ({found.label}) has no {key}")
    if which == "normal":  # the textureInfo is checked whole, as `gltf_parts` reads it
        J.field(ref.info, "scale", ref.where, J.number, 1.0)
    try:
        uv_map = tt.relative(ref.transform, _mesh_uv_transform(found.uv_ref, found.label))
    except ArithmeticError:
        raise Unsupported(
            f"has {tt.EXTENSION} values on {ref.where} and {found.uv_ref.where} whose relative "
            "map overflows",
            "bring the transforms' offsets and scales toward 1",
        ) from None
    t = J.index(ref.texture, f"{ref.where}.index", doc, "textures")
    texture = J.item(doc, "textures", t)
    if "source" not in texture:
        raise BadMaterial(
            f"textures[{t}] has no PNG or JPEG source (only an extension's image, such as "
            "KTX2 or WebP, which nmcompare does not decode)"
        )
    s = J.index(texture["source"], f"textures[{t}].source", doc, "images")
    image = J.item(doc, "images", s)
    label = f"{path.name} images[{s}]"
    mime = J.field(image, "mimeType", f"images[{s}]", J.string)
    suffix = _MIME_SUFFIX.get(mime, ".png")
    uri = J.field(image, "uri", f"images[{s}]", J.string)
    if uri is not None:
        if uri.startswith("data:"):
            try:
                mime, blob = inputs.data_uri(uri)
            except ValueError as exc:
                raise BadMaterial(f"images[{s}] has {exc}") from None
            return None, label, blob, _MIME_SUFFIX.get(mime, suffix), uv_map
        try:
            file = inputs.confined(path.parent, uri)
        except (ValueError, RuntimeError) as exc:
            raise BadMaterial(f"images[{s}].uri {quote(uri)} is refused: {exc}") from None
        return file, f"{label} ({uri})", None, None, uv_map
    if "bufferView" not in image:
        raise BadMaterial(f"images[{s}] has neither a uri nor a bufferView")
    bufs = cached(cache, ("buffers", str(path)), lambda: buffers(doc, path, glb_bin))
    data = _view_bytes(doc, bufs, image["bufferView"], f"images[{s}]")
    return None, label, data, suffix, uv_map
