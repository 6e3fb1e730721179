"""glTF cases for the fuzzer, generated at the level of fields: node graphs, accessors,
images, materials, extensions, buffers and deep JSON.

Why: byte and JSON-value mutations rarely build the structures that break a glTF reader (a
DAG of shared children, a stride that does not fit, a texture transform with a zero
scale, a Draco bitstream that does not decode); these generators build them on purpose.

Each case starts from one valid, textured asset (a bent quad strip with normals, UVs,
TANGENT, a material with a normal map as a file and a base colour as a data: URI) and
applies one to three field mutations from one family. A case is rebuilt exactly from
(family, seed), so the fuzzer can store that pair in its case description and shrink or
replay it.

For tools/fuzz.py:
    FAMILIES                  the generator families (names)
    make(family, seed)        -> (files, notes): {file name: bytes} for a case folder (the
                                 asset is ASSET_GLTF or ASSET_GLB), and what was done
    cases(rng, folder)        -> [(name, path)]: one case per family, written under folder
The oracle is the fuzzer's: run `validate <asset> --size 16 --views 1` (or a scene whose
object is `mesh: <asset>` with `normal_map: material`), expect exit 0, 1 (validate) or 2
with one sentence and no traceback, within the case timeout.

Standalone: python tools/fuzz_gltf.py [--minutes 5] [--seed 1] runs the families through
tools/fuzz.py's worker and oracle and prints the failure classes.
"""

from __future__ import annotations

import base64
import copy
import importlib.util
import io
import json
import random
import struct
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ASSET_GLTF, ASSET_GLB = "asset.gltf", "asset.glb"
FAMILIES = ("nodes", "accessors", "images", "materials", "extensions", "buffers", "deep_json")

_NUMBERS = [0, -1, 1, 3, 1.5, 2**31, 2**32, 2**53 + 1, 1e308, -1e308, float("nan"),
            float("inf"), float("-inf"), 1e-320, True, None, "1", [], {}, [0]]  # fmt: skip


# ------------------------------------------------------------------------------ the asset


def _strip():
    """(positions, normals, glTF UVs, tangents, triangles) of a 4 x 2 bent quad strip."""
    import numpy as np

    u, v = np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 3))
    u, v = u.ravel(), v.ravel()
    p = np.stack([2 * u - 1, v - 0.5, 0.2 * np.sin(3 * u)], -1)
    n = np.stack([-0.6 * np.cos(3 * u), 0 * u, np.ones_like(u)], -1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t = np.stack([np.ones_like(u), 0 * u, 0.6 * np.cos(3 * u), np.ones_like(u)], -1)
    t[:, :3] /= np.linalg.norm(t[:, :3], axis=1, keepdims=True)
    quads = [(r * 5 + c, r * 5 + c + 1, r * 5 + c + 6, r * 5 + c + 5) for r in range(2)
             for c in range(4)]  # fmt: skip
    f = np.array([(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads])
    return p, n, np.stack([u, 1 - v], -1), t, f


def _png(rgb: tuple[int, int, int], size: int = 4) -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.new("RGB", (size, size), rgb).save(buffer, "PNG")
    return buffer.getvalue()


def base_asset() -> tuple[dict, bytearray, dict[str, bytes]]:
    """(document, binary buffer, other files) of the valid asset every case starts from."""
    import numpy as np

    p, n, uv, t, f = _strip()
    blob, views, accessors = bytearray(), [], []
    for data, kind, ctype in ((p, "VEC3", "<f4"), (n, "VEC3", "<f4"), (uv, "VEC2", "<f4"),
                              (t, "VEC4", "<f4"), (f.ravel(), "SCALAR", "<u4")):  # fmt: skip
        raw = np.asarray(data, ctype).tobytes()
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(raw)})
        accessors.append({"bufferView": len(views) - 1, "componentType": 5125 if ctype == "<u4"
                          else 5126, "count": len(data), "type": kind})  # fmt: skip
        blob += raw
    accessors[0].update(min=p.min(0).tolist(), max=p.max(0).tolist())
    base = "data:image/png;base64," + base64.b64encode(_png((200, 150, 100))).decode()
    doc = {
        "asset": {"version": "2.0", "generator": "nmcompare tools/fuzz_gltf.py"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"children": [1], "translation": [0, 0, 0]}, {"mesh": 0, "scale": [1, 1, 1]}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2,
                                                   "TANGENT": 3}, "indices": 4, "material": 0,
                                    "mode": 4}]}],
        "materials": [{"name": "m", "normalTexture": {"index": 0, "scale": 1.0},
                       "pbrMetallicRoughness": {"baseColorTexture": {"index": 1},
                                                "baseColorFactor": [1, 1, 1, 1]}}],
        "textures": [{"source": 0}, {"source": 1}],
        "images": [{"uri": "normal.png"}, {"uri": base}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(blob)}],
    }  # fmt: skip
    return doc, blob, {"normal.png": _png((140, 120, 240))}


# ------------------------------------------------------------------------------ families


def _pick(rng, items):
    return items[rng.randrange(len(items))]


def _nodes(doc, blob, files, rng) -> str:
    op = rng.randrange(8)
    nodes = doc["nodes"]
    if op == 0:  # a DAG: every level's two edges reach the same child
        depth = rng.choice([3, 20, 40, 64])
        chain = [{"children": [2 + i + 1] * 2} for i in range(depth)] + [{"mesh": 0}]
        nodes[0]["children"] = [1, 2]
        nodes.extend(chain)
        return f"nodes: DAG of {depth} levels with doubled edges"
    if op == 1:  # a cycle
        nodes[1]["children"] = [rng.choice([0, 1])]
        return "nodes: a cycle back to an ancestor"
    if op == 2:  # deep or wide trees
        count = rng.choice([999, 1001, 5000])
        if rng.random() < 0.5:
            nodes.extend({"children": [len(nodes) + i + 1]} for i in range(count))
            nodes[-1] = {"mesh": 0}
            nodes[1]["children"] = [2]
            return f"nodes: a chain {count} deep"
        nodes[1]["children"] = list(range(2, 2 + count))
        nodes.extend({"mesh": 0} for _ in range(count))
        return f"nodes: {count} instances of the mesh"
    if op == 3:
        node = nodes[rng.randrange(2)]
        values = [[1.0] * 15, [1.0] * 17, [float("nan")] + [0.0] * 15, [1e308] * 16,
                  [0.0] * 16, "abc", 5]  # fmt: skip
        node["matrix"] = _pick(rng, values)
        return f"nodes: matrix = {str(node['matrix'])[:40]}"
    if op == 4:
        node = nodes[rng.randrange(2)]
        key = rng.choice(["translation", "rotation", "scale"])
        values = [[1e400, 0, 0], [0, 0], [0, 0, 0], [1e300] * 4, ["a", 0, 0], [float("nan")] * 4]
        node[key] = _pick(rng, values)
        return f"nodes: {key} = {str(node[key])[:40]}"
    if op == 5:
        nodes[rng.randrange(2)]["children"] = _pick(rng, [5, [5], [-1], [1.0], "1", [1, 1], {}])
        return "nodes: children of the wrong type or range"
    if op == 6:
        nodes[1]["mesh"] = _pick(rng, [7, -1, 0.5, True, "0", None])
        return f"nodes: mesh = {nodes[1]['mesh']}"
    doc["scenes"][0]["nodes"] = _pick(rng, [[1], [0, 0], [0, 1], [9], "0", [None]])
    return f"nodes: scene roots {doc['scenes'][0]['nodes']}"


def _accessors(doc, blob, files, rng) -> str:
    i = rng.randrange(len(doc["accessors"]))
    acc = doc["accessors"][i]
    key = rng.choice(["count", "byteOffset", "componentType", "type", "normalized", "sparse",
                      "bufferView", "byteStride", "viewOffset", "viewLength"])  # fmt: skip
    if key == "componentType":
        acc[key] = _pick(rng, [5130, 5124, "5126", 5121, 5120, 5122, 5123, None])
    elif key == "type":
        acc[key] = _pick(rng, ["VEC7", "vec3", "MAT4", "SCALAR", "VEC2", 3])
    elif key == "normalized":
        acc[key] = _pick(rng, [True, "yes", 1])
    elif key == "sparse":
        acc[key] = _pick(rng, [
            {"count": 1, "indices": {"bufferView": 4, "componentType": 5125},
             "values": {"bufferView": 0}},
            {"count": 10**9, "indices": {"bufferView": 4, "componentType": 5125},
             "values": {"bufferView": 0}},
            {"count": 1}, [], {"count": 1, "indices": {"bufferView": 4, "componentType": 5126},
                               "values": {"bufferView": 0}},
        ])  # fmt: skip
    elif key in ("byteStride", "viewOffset", "viewLength"):
        view = doc["bufferViews"][acc["bufferView"]]
        field = {"byteStride": "byteStride", "viewOffset": "byteOffset",
                 "viewLength": "byteLength"}[key]  # fmt: skip
        view[field] = _pick(rng, [0, 1, 3, 4, 6, 12, 256, 252, 10**12, -4, 2.5, *_NUMBERS[:3]])
        return f"accessors: bufferViews[{acc['bufferView']}].{field} = {view[field]}"
    else:
        acc[key] = _pick(rng, [*_NUMBERS, len(blob), 10**6, 2**28, 10**9])
    return f"accessors: accessors[{i}].{key} = {str(acc.get(key))[:40]}"


def _images(doc, blob, files, rng) -> str:
    op = rng.randrange(7)
    if op == 0:
        doc["textures"][rng.randrange(2)] = _pick(rng, ["x", 5, [], None, {}])
        return "images: a texture of the wrong JSON type"
    if op == 1:
        doc["images"][rng.randrange(2)] = _pick(rng, [5, "x", [], None, {}])
        return "images: an image of the wrong JSON type"
    if op == 2:
        image = doc["images"][rng.randrange(2)]
        image["uri"] = _pick(rng, [5, "", "missing.png", "../x.png", "/etc/passwd",
                                   "data:image/png;base64,@@", "data:,x", "file:///etc/passwd",
                                   "normal.png" * 50, "%2e%2e/x.png"])  # fmt: skip
        return f"images: uri = {str(image['uri'])[:40]}"
    if op == 3:  # an image inside the buffer, through a bufferView
        png = _png((10, 200, 30))
        while len(blob) % 4:
            blob.append(0)
        length = _pick(rng, [len(png), len(png) * 4, 8])
        doc["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": length})
        blob.extend(png)
        doc["buffers"][0]["byteLength"] = len(blob)
        doc["images"][0] = {"bufferView": len(doc["bufferViews"]) - 1,
                            "mimeType": _pick(rng, ["image/png", "image/ktx2", 5])}  # fmt: skip
        return "images: a bufferView image"
    if op == 4:
        doc["textures"][0] = _pick(rng, [{"source": 9}, {"source": -1}, {"source": [0]},
                                         {"extensions": {"KHR_texture_basisu": {"source": 0}}},
                                         {"source": 0.5}])  # fmt: skip
        return f"images: textures[0] = {doc['textures'][0]}"
    if op == 5:
        files["normal.png"] = _pick(rng, [b"", b"\x89PNG\r\n\x1a\n", _png((1, 2, 3), 1),
                                          files["normal.png"][:30]])  # fmt: skip
        return "images: a broken or tiny normal.png"
    del doc["images"]
    return "images: no images list"


def _materials(doc, blob, files, rng) -> str:
    material = doc["materials"][0]
    normal = material["normalTexture"]
    base = material["pbrMetallicRoughness"]["baseColorTexture"]
    op = rng.randrange(8)
    if op == 0:
        normal["scale"] = _pick(rng, ["abc", -1, 1e9, float("nan"), None, [1]])
        return f"materials: normalTexture.scale = {normal['scale']}"
    if op == 1:
        target = _pick(rng, [normal, base])
        target["texCoord"] = _pick(rng, [1, -1, 0.5, "0", 70000, True])
        return f"materials: texCoord = {target['texCoord']}"
    if op == 2:
        pbr = material["pbrMetallicRoughness"]
        pbr["baseColorFactor"] = _pick(rng, [[1, 1, 1], [2, 0, 0, 1], ["a"] * 4, 1, [1e400] * 4])
        return f"materials: baseColorFactor = {str(pbr['baseColorFactor'])[:40]}"
    if op == 3:
        doc["meshes"][0]["primitives"][0]["material"] = _pick(rng, [True, 1, -1, "0", 0.0, None])
        return "materials: the primitive's material index"
    if op == 4:
        doc["materials"][0] = _pick(rng, [[], "m", 5, {"normalTexture": 3},
                                          {"pbrMetallicRoughness": []}])  # fmt: skip
        return "materials: a material of the wrong JSON type"
    # KHR_texture_transform on one or both textures
    doc.setdefault("extensionsUsed", []).append("KHR_texture_transform")
    ext = {}
    for key, values in (("offset", [[0.5, 0.25], [0], ["a", 0], [1e308, 0]]),
                        ("rotation", [0.3, 1e308, "x", float("nan"), 3.14159]),
                        ("scale", [[2, 0.5], [0, 1], [-1, 1], [1e-300, 1], [1, 1, 1]]),
                        ("texCoord", [0, 1, -1, "0"])):  # fmt: skip
        if rng.random() < 0.6:
            ext[key] = _pick(rng, values)
    targets = [normal, base] if op == 5 else [_pick(rng, [normal, base])]
    for target in targets:
        target["extensions"] = {"KHR_texture_transform": copy.deepcopy(ext)}
    if op == 7:
        doc["extensionsRequired"] = ["KHR_texture_transform"]
    return f"materials: KHR_texture_transform {str(ext)[:50]} on {len(targets)} texture(s)"


def _extensions(doc, blob, files, rng) -> str:
    op = rng.randrange(6)
    if op == 0:
        doc["extensionsRequired"] = _pick(rng, [["EXT_meshopt_compression"], "x", [5],
                                                ["KHR_mesh_quantization"], [None]])  # fmt: skip
        return f"extensions: extensionsRequired = {doc['extensionsRequired']}"
    if op == 1:
        doc["extensionsUsed"] = _pick(rng, [5, [5], "KHR_texture_transform", [{}]])
        return "extensions: extensionsUsed of the wrong type"
    if op in (2, 3):  # a Draco primitive: real DracoPy data when it is installed, else garbage
        data = _draco_bytes(rng) if op == 2 else bytes(rng.randrange(256) for _ in range(64))
        while len(blob) % 4:
            blob.append(0)
        doc["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
        blob.extend(data)
        doc["buffers"][0]["byteLength"] = len(blob)
        ids = _pick(rng, [{"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2, "TANGENT": 3},
                          {"POSITION": 9}, {"POSITION": "0"}, []])  # fmt: skip
        prim = doc["meshes"][0]["primitives"][0]
        prim["extensions"] = {"KHR_draco_mesh_compression": {
            "bufferView": len(doc["bufferViews"]) - 1, "attributes": ids}}  # fmt: skip
        doc["extensionsUsed"] = ["KHR_draco_mesh_compression"]
        if rng.random() < 0.6:
            doc["extensionsRequired"] = ["KHR_draco_mesh_compression"]
            for acc in doc["accessors"]:
                acc.pop("bufferView", None)
        return f"extensions: Draco primitive ({'DracoPy data' if op == 2 else 'garbage'})"
    if op == 4:  # KHR_mesh_quantization: integer positions, UVs, normals
        doc["extensionsUsed"] = doc["extensionsRequired"] = ["KHR_mesh_quantization"]
        acc = doc["accessors"][rng.choice([0, 1, 2, 3])]
        acc["componentType"] = _pick(rng, [5120, 5121, 5122, 5123])
        acc["normalized"] = rng.random() < 0.5
        return f"extensions: quantised accessor {acc['componentType']}"
    doc["meshes"][0]["primitives"][0]["extensions"] = _pick(rng, [5, [], {"KHR_x": 1}])
    return "extensions: primitive extensions of the wrong type"


def _draco_bytes(rng) -> bytes:
    try:
        import DracoPy
        import numpy as np
    except ImportError:
        return b"DRACO" + bytes(rng.randrange(256) for _ in range(40))
    p, n, uv, _t, f = _strip()
    data = DracoPy.encode(p.astype(np.float32), f.astype(np.uint32), normals=n,
                          tex_coord=uv.astype(np.float64), preserve_order=True)  # fmt: skip
    if rng.random() < 0.3:  # truncated or flipped bits
        data = bytearray(data)
        data[rng.randrange(len(data))] ^= 0xFF
        data = bytes(data[: rng.randrange(8, len(data) + 1)])
    return data


def _buffers(doc, blob, files, rng) -> str:
    op = rng.randrange(5)
    if op == 0:
        doc["buffers"][0]["byteLength"] = _pick(rng, [len(blob) + 1, 0, -1, 2**40, 1.5, "8"])
        return f"buffers: byteLength = {doc['buffers'][0]['byteLength']}"
    if op == 1:
        doc["buffers"].append({"byteLength": 64, "uri": _pick(rng, ["missing.bin", "..", ".",
                                                                   "normal.png", 5])})  # fmt: skip
        doc["bufferViews"][0]["buffer"] = 1
        return "buffers: a second buffer of doubtful uri"
    if op == 2:
        del blob[rng.randrange(len(blob)) :]
        return "buffers: the binary buffer cut short"
    if op == 3:
        doc["buffers"] = _pick(rng, [[], {}, [5], None])
        return "buffers: the buffers list of the wrong type"
    doc["bufferViews"][rng.randrange(5)]["buffer"] = _pick(rng, [1, -1, "0", None, 0.0])
    return "buffers: a bufferView's buffer index"


def _deep_json(doc, blob, files, rng) -> str:
    depth = rng.choice([100, 128, 129, 1000, 100_000])
    opener, closer = _pick(rng, [("[", "]"), ('{"a":', "}")])
    inner = opener * depth + "0" + closer * depth
    if rng.random() < 0.3:  # brackets hidden in a string with escaped quotes: not nesting
        inner = json.dumps('\\"' + "[" * depth + '\\"')
    where = _pick(rng, ["nodes", "materials", "root"])
    holder = doc if where == "root" else doc[where][0]
    holder["extras"] = "@@DEEP@@"
    doc["@@inner"] = inner
    return f"deep_json: extras nested {depth} deep on {where}"


_MUTATORS = {
    "nodes": _nodes, "accessors": _accessors, "images": _images, "materials": _materials,
    "extensions": _extensions, "buffers": _buffers, "deep_json": _deep_json,
}  # fmt: skip


def _encode(doc: dict, blob: bytes, binary: bool) -> bytes:
    inner = doc.pop("@@inner", None)
    text = json.dumps(doc, allow_nan=True)  # NaN and Infinity as JSON's extensions write them
    if inner is not None:
        text = text.replace('"@@DEEP@@"', inner)
    if not binary:
        return text.encode()
    js = text.encode() + b" " * (-len(text.encode()) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js
    body += struct.pack("<II", len(blob), 0x004E4942) + bytes(blob)
    return b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body


def make(family: str, seed: int) -> tuple[dict[str, bytes], list[str]]:
    """The files of one case of `family` (deterministic in `seed`) and what was done.

    The asset is `ASSET_GLB` (one BIN chunk) or `ASSET_GLTF` (with its buffer in
    `asset.bin`, or as a data: URI), beside `normal.png`."""
    rng = random.Random(seed)
    doc, blob, files = base_asset()
    notes = []
    for _ in range(rng.choice([1, 1, 2, 3])):
        try:
            notes.append(_MUTATORS[family](doc, blob, files, rng))
        except (KeyError, IndexError, TypeError, AttributeError):  # an earlier one removed it
            notes.append(f"{family}: skipped (an earlier mutation removed what it changes)")
    layout = rng.choice(["glb", "bin", "data"])
    if layout == "glb":
        files[ASSET_GLB] = _encode(doc, blob, binary=True)
    else:
        buffers = doc.get("buffers")
        if isinstance(buffers, list) and buffers and isinstance(buffers[0], dict):
            if layout == "bin":
                buffers[0]["uri"] = "asset.bin"
                files["asset.bin"] = bytes(blob)
            else:
                buffers[0]["uri"] = (
                    "data:application/octet-stream;base64," + base64.b64encode(bytes(blob)).decode()
                )
        files[ASSET_GLTF] = _encode(doc, blob, binary=False)
    notes.append(f"layout {layout}")
    return files, notes


def asset_name(files: dict[str, bytes]) -> str:
    return ASSET_GLB if ASSET_GLB in files else ASSET_GLTF


def cases(rng: random.Random, folder: Path) -> list[tuple[str, Path]]:
    """One generated case per family, each in its own subfolder of `folder`: [(a name that
    says the family and seed, the asset's path)]."""
    out = []
    for family in FAMILIES:
        seed = rng.randrange(2**32)
        files, _ = make(family, seed)
        sub = Path(folder) / f"{family}-{seed}"
        sub.mkdir(parents=True, exist_ok=True)
        for name, data in files.items():
            (sub / name).write_bytes(data)
        out.append((f"gltf:{family}:{seed}", sub / asset_name(files)))
    return out


# ---------------------------------------------------------------------- a standalone run


def _fuzz_module():
    spec = importlib.util.spec_from_file_location("nmcompare_fuzz", REPO / "tools" / "fuzz.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    import argparse
    import tempfile
    import time

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=5.0)
    parser.add_argument("--cases", type=int, default=0, help="stop after N cases (0: no limit)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--timeout", type=float, default=60.0)
    args = parser.parse_args(argv)
    fuzz = _fuzz_module()
    rng = random.Random(args.seed)
    scratch = Path(tempfile.mkdtemp(prefix="nmcompare-fuzz-gltf-"))
    worker = fuzz.Worker(scratch, args.timeout, 4.0)
    classes: dict[str, list] = {}
    counts: dict[str, int] = {}
    deadline, n = time.monotonic() + args.minutes * 60, 0
    while time.monotonic() < deadline and not (args.cases and n >= args.cases):
        family, seed = rng.choice(FAMILIES), rng.randrange(2**32)
        files, notes = make(family, seed)
        folder = scratch / "case"
        fuzz.write_case_dir(folder, files)
        if rng.random() < 0.5:
            argv = ["validate", asset_name(files), "--out", "out", "--size", "16", "--views", "1"]
            command = "validate"
        else:
            scene = fuzz.base_scene("glb", "list", "none")
            scene["objects"][0].update(mesh=asset_name(files), normal_map="material",
                                       albedo="material")  # fmt: skip
            (folder / "scene.yaml").write_text(json.dumps(scene))
            argv, command = ["render", "scene.yaml", "--out", "out"], "render"
        verdict = worker.run(folder, argv, command, args.timeout)
        n += 1
        code = str(verdict.get("code"))
        counts[code] = counts.get(code, 0) + 1
        if verdict.get("key"):
            classes.setdefault(verdict["key"], []).append((family, seed, notes, argv))
    worker.stop()
    print(f"seed {args.seed}: {n} cases; exit codes {counts}; {len(classes)} failure class(es)")
    for key, found in sorted(classes.items(), key=lambda kv: -len(kv[1])):
        family, seed, notes, argv = found[0]
        print(f"{len(found):>5}  {key}\n       make({family!r}, {seed}): {'; '.join(notes)}  "
              f"argv {' '.join(argv)}")  # fmt: skip
    return 1 if classes else 0


if __name__ == "__main__":
    sys.exit(main())
