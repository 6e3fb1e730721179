"""A seeded mutation fuzzer for the nmcompare CLI: every input it reads, every way it may end.

Why: bad input must give one sentence and exit 2, never a traceback, a crash, a hang, a NaN
image or a half-updated output folder (docs/robustness.md). Hand-written tests
cover the cases someone thought of; this finds the next class.

How:
- Seeds are generated in code at tiny sizes (a 16x16 camera, spp 1, 8x8 textures, the 64-
  triangle `tangent_panel` of `res/make_meshes.py` as OBJ, PLY ASCII and binary, glTF with an
  embedded or external buffer, GLB; PNG 8- and 16-bit, JPEG, EXR).
- A case is a seed choice plus 1-3 mutations, each drawn from its own integer seed, so a case
  is rebuilt exactly from its description (and shrunk by dropping mutations).
- Beyond the scene's inputs (tools/fuzz_hostile.py): file-system placements (links out of
  the output folder onto a victim file, link loops, FIFOs, folders and devices where files
  go, read-only and full output folders, what a killed run left), bench cache entries
  (through the cache API, and rarely through `bench`), `report` on every kind of output
  mutated field by field, and signals at named points or random moments of a run; and the
  glTF reader's own field-level families (tools/fuzz_gltf.py: node graphs, accessors,
  images, materials, extensions, buffers, deep JSON), validated or rendered.
- A worker process imports nmcompare once and runs many cases in-process through
  `nmcompare.cli.main(argv)`; the parent enforces a per-case timeout and restarts the worker
  when it dies or hangs (faulthandler writes the stack it died or hung in).
- Oracle per case: exit 0; exit 1 only from `validate`; or exit 2 whose stderr has exactly
  one `nmcompare: error:` line, as its last line, no `Traceback`, under 2,000 characters.
  A signal the case sends itself may also end it with 128 + its number and the sentence
  "nmcompare: interrupted ...", the folder as it was or wholly updated, as that says.
  Never a signal, a timeout, an exception out of `main`, a NaN/Inf in a written EXR image
  layer (validate's `angle_error` is NaN off the compared pixels by design), a temporary
  or hidden file left behind, an input file changed, a failed case that changed the output
  folder, or a successful render that replaced only part of the earlier set (EXR + PNG).

Usage:
    python tools/fuzz.py [--minutes 15] [--cases N] [--seed 0] [--jobs 1] [--out DIR]
--out DIR keeps one shrunk reproducer per failure class (DIR/<class>/: the files, argv,
repro.sh, result.json). The summary table goes to stdout; exit 1 when something failed.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import importlib.util
import io
import json
import math
import os
import queue
import random
import re
import shutil
import struct
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _load_tool(name: str):
    spec = importlib.util.spec_from_file_location(
        f"nmcompare_{name}", REPO / "tools" / f"{name}.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


hostile = _load_tool("fuzz_hostile")
hostile.FUZZ = sys.modules[__name__]
Special = hostile.Special
SCENE_NAME = "fz"
OLD_SET = {  # an earlier run's outputs, pre-placed in every output folder
    f"{SCENE_NAME}.exr": b"old exr\n",
    f"{SCENE_NAME}.png": b"old png\n",
    f"{SCENE_NAME}.validate.exr": b"old validate exr\n",
    f"{SCENE_NAME}.validate.mitsuba.png": b"old heatmap\n",
    f"{SCENE_NAME}.validate.tbn.png": b"old heatmap\n",
}
MAX_MESSAGE = 2000
MESH_SEEDS = ("cube", "obj", "ply_ascii", "ply_binary", "gltf", "gltf_bin", "glb")
ASSET_SEEDS = ("obj", "gltf", "gltf_bin", "glb")  # also fed as the CLI's argument
ALBEDO_SEEDS = ("list", "png8", "jpeg", "exr", "png16")
NORMAL_SEEDS = ("none", "list", "png8", "png16", "exr")
SEED_FILES = {  # seed key -> file name inside a case folder
    "obj": "mesh.obj",
    "ply_ascii": "mesh.ply",
    "ply_binary": "mesh.ply",
    "gltf": "mesh.gltf",
    "gltf_bin": "mesh.gltf",
    "glb": "mesh.glb",
    "png8": "tex.png",
    "png16": "tex.png",
    "jpeg": "tex.jpg",
    "exr": "tex.exr",
}

# ------------------------------------------------------------------------------ seeds


def _make_meshes_module():
    spec = importlib.util.spec_from_file_location("make_meshes", REPO / "res" / "make_meshes.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _ply_binary(p, n, uv, faces) -> bytes:
    head = (
        "ply\nformat binary_little_endian 1.0\ncomment fuzz seed\n"
        f"element vertex {len(p)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property float nx\nproperty float ny\nproperty float nz\n"
        "property float s\nproperty float t\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()
    body = bytearray()
    for i in range(len(p)):
        body += struct.pack("<8f", *p[i], *n[i], *uv[i])
    for f in faces:
        body += struct.pack("<B3i", 3, *(int(x) for x in f))
    return head + bytes(body)


def _texture(kind: str, role: str) -> bytes:
    """An 8x8 image: a gentle normal map (role 'normal') or a colour ramp (role 'albedo')."""
    import numpy as np

    y, x = np.mgrid[0:8, 0:8] / 7.0
    if role == "normal":
        nx, ny = 0.2 * (x - 0.5), 0.2 * (y - 0.5)
        rgb = np.stack([nx, ny, np.sqrt(1 - nx * nx - ny * ny)], -1) * 0.5 + 0.5
    else:
        rgb = np.stack([x, y, 1 - x * y], -1)
    if kind == "exr":
        import OpenEXR

        fd, temp = tempfile.mkstemp(suffix=".exr")
        os.close(fd)
        try:
            data = {"RGB": np.ascontiguousarray(rgb, np.float32)}
            header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
            with OpenEXR.File(header, data) as file:
                file.write(temp)
            return Path(temp).read_bytes()
        finally:
            os.unlink(temp)
    buffer = io.BytesIO()
    if kind == "png16":
        import png

        rows = (rgb * 65535).round().astype(np.uint16).reshape(8, 24)
        png.Writer(8, 8, greyscale=False, bitdepth=16).write(buffer, rows.tolist())
        return buffer.getvalue()
    from PIL import Image

    image = Image.fromarray((rgb * 255).round().astype(np.uint8), "RGB")
    image.save(buffer, "JPEG" if kind == "jpeg" else "PNG", quality=90)
    return buffer.getvalue()


def make_seeds() -> dict[str, dict[str, bytes]]:
    """Seed key -> {file name: bytes}: every mesh and texture seed a case may reference."""
    mm = _make_meshes_module()
    p, n, uv, t, f = mm.tangent_panel()
    doc, blob = mm.gltf_document(
        [[{"positions": p, "normals": n, "uvs": uv, "tangents": t, "faces": f, "material": 0}]]
    )
    seeds = {
        "obj": {"mesh.obj": mm.obj_text(p, uv, n, mm._same_index(f), "fuzz seed").encode()},
        "ply_ascii": {"mesh.ply": mm.ply_text(p, n, uv, f).encode()},
        "ply_binary": {"mesh.ply": _ply_binary(p, n, uv, f)},
        "gltf": {"mesh.gltf": mm.gltf_bytes(doc, blob, binary=False)},
        "gltf_bin": {
            "mesh.gltf": mm.gltf_bytes(doc, blob, binary=False, bin_uri="mesh.bin"),
            "mesh.bin": blob,
        },
        "glb": {"mesh.glb": mm.gltf_bytes(doc, blob, binary=True)},
    }
    for kind in ("png8", "png16", "jpeg", "exr"):
        seeds[f"albedo:{kind}"] = {"albedo_" + SEED_FILES[kind]: _texture(kind, "albedo")}
        seeds[f"normal:{kind}"] = {"normal_" + SEED_FILES[kind]: _texture(kind, "normal")}
    seeds["report"] = hostile.report_seeds()
    return seeds


def base_scene(mesh: str, albedo: str, normal: str) -> dict:
    obj: dict = {"mesh": "cube" if mesh == "cube" else SEED_FILES[mesh]}
    obj["albedo"] = [0.6, 0.5, 0.4] if albedo == "list" else "albedo_" + SEED_FILES[albedo]
    if normal == "list":
        obj["normal_map"] = [0.5, 0.5, 1.0]
    elif normal != "none":
        obj["normal_map"] = "normal_" + SEED_FILES[normal]
    obj["normal_convention"] = "opengl"
    obj["normal_scale"] = 1.0
    obj["tangents"] = "mikktspace"
    obj["filter"] = "bilinear"
    obj["transform"] = {"translate": [0.0, 0.0, 0.0], "rotate": [10.0, 20.0, 0.0], "scale": 1.0}
    origin = [3.0, 2.5, 4.0] if mesh == "cube" else [0.0, 0.0, 4.0]
    return {
        "name": SCENE_NAME,
        "camera": {
            "origin": origin,
            "target": [0.0, 0.0, 0.0],
            "up": [0.0, 1.0, 0.0],
            "fov": 40,
            "width": 16,
            "height": 16,
        },
        "render": {"spp": 1, "seed": 0, "max_depth": "auto", "variant": "llvm_ad_rgb"},
        "objects": [obj],
        "lights": [
            {"type": "point", "position": [2.0, 3.0, 2.0], "intensity": [30.0, 30.0, 30.0]},
            {"type": "directional", "direction": [-1.0, -1.0, -0.5], "irradiance": [1, 1, 1]},
            {"type": "constant", "radiance": [0.05, 0.05, 0.05]},
        ],
        "modes": ["flat", "no_tangent", "mitsuba", "tbn"],
        "mitsuba": {"flip_invalid_normals": True, "use_shadowing_function": True},
    }


# ------------------------------------------------------------------------------ mutations

EXTREMES = [
    0, -1, 1, 1e308, -1e308, float("nan"), float("inf"), float("-inf"), 1e-320, True, False,
    None, "", "x" * 5000, "a" * 250, ".", "..", "../../../etc/passwd", "/dev/zero", [], [1],
    [1, 2], [0, 0, 0, 0, 0], [1e308, 1e308, 1e308], [-1e308, 0, 0], [float("nan")] * 3,
    {"a": 1}, {}, [[[[[[[[1]]]]]]]], 2**31, 2**32, 2**63, 2**64, -(2**31), 16385, 16384,
    1048577, 1.5, "auto", "cube", "tbn", "supplied", "directx", "cuda_ad_rgb", "point",
    "constant", [{"type": "constant"}, {"type": "constant"}],
]  # fmt: skip
NUMBER_TOKENS = [
    "0", "-1", "1e308", "-1e308", "nan", "inf", "-inf", "1e999", "4294967296", "2147483648",
    "-2147483649", "99999999999999999999", "1e-320", "0.0", "-0", "0x10", "1e", ".", "NaN",
]  # fmt: skip
INT32_EXTREMES = [0, 0xFFFFFFFF, 0x7FFFFFFF, 0x80000000, 1, 0x10000, 0xFFFF]
FLOAT32_EXTREMES = [float("nan"), float("inf"), float("-inf"), 3.4e38, -3.4e38, 0.0, 1e-45]
NUMBER_RE = re.compile(rb"-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?")


def _paths(tree, prefix=()):
    """Every (path, value) in a nested dict/list tree, the root excluded."""
    items = tree.items() if isinstance(tree, dict) else enumerate(tree)
    for key, value in items:
        yield (*prefix, key), value
        if isinstance(value, (dict, list)):
            yield from _paths(value, (*prefix, key))


def _get_parent(tree, path):
    for key in path[:-1]:
        tree = tree[key]
    return tree


def _tree_mutate(tree, rng: random.Random, extremes) -> str:
    """Replace, delete or add one value of a JSON/YAML tree in place; returns what it did."""
    paths = list(_paths(tree))
    if not paths:
        return "empty tree"
    path, _ = rng.choice(paths)
    parent = _get_parent(tree, path)
    op = rng.random()
    if op < 0.6:
        parent[path[-1]] = json.loads(json.dumps(rng.choice(extremes)))
        return f"set {'.'.join(map(str, path))} = {str(parent[path[-1]])[:40]}"
    if op < 0.8:
        del parent[path[-1]]
        return f"delete {'.'.join(map(str, path))}"
    if op < 0.9 and isinstance(parent, dict):
        parent[rng.choice(["extra", "scale", "mesh", "type", "uri", "count"])] = rng.choice(
            extremes
        )
        return f"add key under {'.'.join(map(str, path[:-1]))}"
    value = parent[path[-1]]  # type swap: a scalar becomes a list and back
    parent[path[-1]] = [value, value] if not isinstance(value, list) else str(value)
    return f"swap type of {'.'.join(map(str, path))}"


def _yaml_text_mutate(text: bytes, rng: random.Random) -> tuple[bytes, str]:
    lines = text.split(b"\n")
    op = rng.randrange(6)
    i = rng.randrange(len(lines))
    if op == 0:  # a key given twice
        lines.insert(i, lines[i])
        return b"\n".join(lines), f"duplicate line {i}"
    if op == 1:
        del lines[i]
        return b"\n".join(lines), f"delete line {i}"
    if op == 2:
        return _replace_numbers(text, rng), "replace number tokens"
    if op == 3:  # deep nesting
        depth = rng.choice([50, 500, 5000])
        return text + b"\nextra: " + b"[" * depth + b"]" * depth + b"\n", f"nesting {depth}"
    if op == 4:  # an alias bomb inside objects
        bomb = b"\nbomb: &a0 [x, x, x, x, x, x, x, x, x]\n"
        for k in range(1, 6):
            bomb += b"b%d: &a%d [" % (k, k) + b", ".join([b"*a%d" % (k - 1)] * 9) + b"]\n"
        return text + bomb, "alias bomb"
    return _bytes_mutate(text, rng)


def _replace_numbers(data: bytes, rng: random.Random, count: int | None = None) -> bytes:
    spans = [m.span() for m in NUMBER_RE.finditer(data)]
    if not spans:
        return data
    picked = sorted(rng.sample(spans, min(len(spans), count or rng.choice([1, 1, 2, 5]))))
    out, last = bytearray(), 0
    for a, b in picked:
        out += data[last:a] + rng.choice(NUMBER_TOKENS).encode()
        last = b
    return bytes(out + data[last:])


def _bytes_mutate(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    if not data:
        return b"\0", "empty -> NUL"
    data = bytearray(data)
    op = rng.randrange(7)
    n = len(data)
    if op == 0:
        for _ in range(rng.choice([1, 2, 8])):
            data[rng.randrange(n)] ^= 1 << rng.randrange(8)
        return bytes(data), "flip bits"
    if op == 1:
        cut = rng.choice([0, 1, 8, 20, 33, n // 2, n - 1, rng.randrange(n)])
        return bytes(data[:cut]), f"truncate to {cut}"
    if op == 2:
        a = rng.randrange(n)
        b = min(n, a + rng.choice([1, 4, 16, 256, n]))
        return bytes(data[:a] + data[b:]), f"remove bytes {a}:{b}"
    if op == 3:
        a = rng.randrange(n)
        b = min(n, a + rng.choice([4, 64, 1024]))
        return bytes(data[:b] + data[a:b] + data[b:]), f"duplicate bytes {a}:{b}"
    if op == 4 and n >= 4:
        a = rng.randrange(n - 3) & ~3
        value = rng.choice(INT32_EXTREMES)
        data[a : a + 4] = struct.pack("<I" if rng.random() < 0.5 else ">I", value)
        return bytes(data), f"int32 at {a} = {value:#x}"
    if op == 5 and n >= 4:
        a = rng.randrange(n - 3) & ~3
        data[a : a + 4] = struct.pack("<f", rng.choice(FLOAT32_EXTREMES))
        return bytes(data), f"float32 at {a}"
    a = rng.randrange(n + 1)
    return bytes(data[:a] + bytes(rng.randrange(256) for _ in range(16)) + data[a:]), "insert"


def _png_chunks(data: bytes):
    pos, chunks = 8, []
    while pos + 8 <= len(data):
        length, kind = struct.unpack(">I4s", data[pos : pos + 8])
        chunks.append([kind, data[pos + 8 : pos + 8 + length]])
        pos += 12 + length
    return chunks


def _png_mutate(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    """Chunk-level PNG edits with valid CRCs, so they get past the container check."""
    chunks = _png_chunks(data)
    if data[:8] != b"\x89PNG\r\n\x1a\n" or not chunks:
        return _bytes_mutate(data, rng)
    op = rng.randrange(4)
    what = ""
    if op == 0:
        k = rng.randrange(len(chunks))
        what = f"drop chunk {chunks[k][0].decode(errors='replace')}"
        del chunks[k]
    elif op == 1:  # IHDR field to an extreme
        ihdr = bytearray(chunks[0][1])
        field = rng.choice(["w", "h", "depth", "colour"])
        if field in "wh" and len(ihdr) >= 8:
            at = 0 if field == "w" else 4
            ihdr[at : at + 4] = struct.pack(">I", rng.choice([0, 1, 9, 0x7FFFFFFF, 100000]))
        elif len(ihdr) >= 10:
            ihdr[8 if field == "depth" else 9] = rng.choice([0, 1, 2, 4, 8, 16, 3, 6, 255])
        chunks[0][1] = bytes(ihdr)
        what = f"IHDR {field}"
    elif op == 2:  # IDAT content replaced, CRC fixed
        for chunk in chunks:
            if chunk[0] == b"IDAT":
                raw = bytes(rng.randrange(256) for _ in range(rng.choice([1, 64, 4096])))
                chunk[1] = zlib.compress(raw)
        what = "IDAT replaced"
    else:
        k = rng.randrange(len(chunks))
        chunks.insert(k, list(chunks[k]))
        what = f"duplicate chunk {chunks[k][0].decode(errors='replace')}"
    out = bytearray(data[:8])
    for kind, body in chunks:
        out += struct.pack(">I", len(body)) + kind + body
        out += struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)
    return bytes(out), what


gltf_cases = _load_tool("fuzz_gltf")  # field-level glTF generators: make(family, seed)


def _gltf_json_mutate(doc: dict, rng: random.Random) -> str:
    extremes = [*EXTREMES, float("inf"), -1, 2**53, 1e20, "data:,", "missing.bin", {"uri": 1}]
    keys = ["count", "byteLength", "byteOffset", "byteStride", "componentType", "buffer"]
    paths = [p for p, _ in _paths(doc) if p[-1] in keys]
    if paths and rng.random() < 0.5:  # aim at the numbers that size buffers
        path = rng.choice(paths)
        _get_parent(doc, path)[path[-1]] = rng.choice([float("inf"), -1, 0, 2**31, 2**64, 1.5])
        return f"set {'.'.join(map(str, path))}"
    return _tree_mutate(doc, rng, extremes)


def _glb_parts(data: bytes):
    if len(data) < 20 or data[:4] != b"glTF":
        return None
    jlen = struct.unpack("<I", data[12:16])[0]
    doc = json.loads(data[20 : 20 + jlen])
    rest = data[20 + jlen :]
    blob = rest[8 : 8 + struct.unpack("<I", rest[:4])[0]] if len(rest) >= 8 else b""
    return doc, blob


def _glb_pack(doc: dict, blob: bytes) -> bytes:
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js
    body += struct.pack("<II", len(blob), 0x004E4942) + blob
    return b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body


def mutate_file(name: str, data: bytes, rng: random.Random) -> tuple[bytes, str]:
    """One mutation of a referenced file, aware of its format where that helps."""
    suffix = Path(name).suffix
    roll = rng.random()
    if suffix in (".obj", ".ply") and roll < 0.5:
        return _replace_numbers(data, rng), "replace number tokens"
    if suffix == ".gltf" and roll < 0.6:
        with contextlib.suppress(ValueError):
            doc = json.loads(data)
            what = _gltf_json_mutate(doc, rng)
            return json.dumps(doc).encode(), what
    if suffix == ".glb" and roll < 0.6:
        with contextlib.suppress(ValueError, struct.error):
            parts = _glb_parts(data)
            if parts:
                what = _gltf_json_mutate(parts[0], rng)
                return _glb_pack(parts[0], parts[1]), what
    if suffix == ".png" and roll < 0.5:
        return _png_mutate(data, rng)
    return _bytes_mutate(data, rng)


# ------------------------------------------------------------------------------ cases


def draw_case(rng: random.Random, index: int) -> dict:
    """A case description: seeds, command, mutations (each with its own seed), and where
    drawn a file-system placement and a signal (tools/fuzz_hostile.py)."""
    roll = rng.random()
    if roll < 0.10:
        return _draw_report_case(rng, index)
    if roll < 0.18:
        return _draw_cache_case(rng, index, "cache")
    if roll < 0.185:
        return _draw_cache_case(rng, index, "bench")
    if roll < 0.30:  # tools/fuzz_gltf.py: node graphs, accessors, images, materials, ...
        case = {
            "id": index,
            "command": "validate" if rng.random() < 0.5 else "render",
            "gltf": [rng.choice(gltf_cases.FAMILIES), rng.randrange(2**32)],
            "mutations": [],
        }
    else:
        case = _draw_scene_case(rng, index)
    if rng.random() < 0.15:
        case["placement"] = rng.randrange(2**32)
    if rng.random() < 0.1:
        case["signal"] = hostile.draw_signal(rng, case["command"])
    return case


def _draw_report_case(rng: random.Random, index: int) -> dict:
    names = rng.sample(hostile.REPORT_FILES, rng.randrange(1, len(hostile.REPORT_FILES) + 1))
    case = {
        "id": index,
        "command": "report",
        "outputs": sorted(names),
        "mutations": [
            {"target": "out/" + rng.choice(names), "seed": rng.randrange(2**32)}
            for _ in range(rng.choice([0, 1, 1, 2, 3]))
        ],
    }
    if rng.random() < 0.2:
        case["placement"] = rng.randrange(2**32)
    if rng.random() < 0.1:
        case["signal"] = hostile.draw_signal(rng, "report")
    return case


def _draw_cache_case(rng: random.Random, index: int, command: str) -> dict:
    case = {
        "id": index,
        "command": command,
        "mutations": [],
        "cache_mutations": [rng.randrange(2**32) for _ in range(rng.choice([0, 1, 1, 2]))],
    }
    if rng.random() < 0.15:
        case["placement"] = rng.randrange(2**32)
    if command == "bench" and rng.random() < 0.2:
        case["signal"] = hostile.draw_signal(rng, "bench")
    return case


def _draw_scene_case(rng: random.Random, index: int) -> dict:
    mesh = rng.choice(MESH_SEEDS)
    albedo = rng.choice(ALBEDO_SEEDS)
    normal = rng.choice(NORMAL_SEEDS)
    # The mesh file itself as the CLI's argument (`validate model.glb`): no scene file.
    direct = mesh in ASSET_SEEDS and rng.random() < 0.25
    targets = ([] if direct else ["yaml"] * 5) + ["argv"]
    if mesh != "cube":
        targets += ["mesh"] * 3
    if mesh == "gltf_bin":
        targets += ["bin"]
    if albedo != "list":
        targets += ["albedo"] * 2
    if normal not in ("none", "list"):
        targets += ["normal"] * 2
    mutations = [
        {"target": rng.choice(targets), "seed": rng.randrange(2**32)}
        for _ in range(rng.choice([1, 1, 2, 3]))
    ]
    return {
        "id": index,
        "command": "validate" if rng.random() < 0.2 else "render",
        "mesh": mesh,
        "albedo": albedo,
        "normal": normal,
        "mutations": mutations,
        "direct": direct,
    }


def build_case(case: dict, seeds: dict) -> tuple[dict[str, bytes], list[str], list[str]]:
    """(files by name, argv, what each mutation did) of a case description."""
    if case.get("gltf"):
        files, argv, notes = _build_gltf_case(case)
    elif case["command"] == "report":
        files, argv, notes = _build_report_case(case, seeds)
    elif case["command"] in ("cache", "bench"):
        files, argv, notes = _build_cache_case(case)
    else:
        files, argv, notes = _build_scene_case(case, seeds)
    files[hostile.VICTIM] = hostile.VICTIM_TEXT
    if case.get("placement") is not None:
        inputs = [
            name for name in files
            if not name.startswith("out/") and name not in ("scene.yaml", hostile.VICTIM)
        ]  # fmt: skip
        rng = random.Random(case["placement"])
        notes.append(hostile.placement(files, rng, case["command"], inputs or ["scene.yaml"]))
    if case.get("signal"):
        notes.append(f"signal: {case['signal']}")
    return files, argv, notes


def _build_gltf_case(case: dict):
    """One case of tools/fuzz_gltf.py's families: the asset validated on its own at one
    view, or rendered as a scene's mesh with its own materials."""
    family, seed = case["gltf"]
    files, notes = gltf_cases.make(family, seed)
    files = dict(files)
    asset = gltf_cases.asset_name(files)
    notes = [f"gltf {family} {seed}: {'; '.join(notes)}"]
    if case["command"] == "validate":
        return files, ["validate", asset, "--out", "out", "--size", "16", "--views", "1"], notes
    scene = base_scene("glb", "list", "none")
    scene["objects"][0].update(mesh=asset, normal_map="material", albedo="material")
    files["scene.yaml"] = json.dumps(scene).encode()
    return files, ["render", "scene.yaml", "--out", "out"], notes


def _build_report_case(case: dict, seeds: dict):
    files = {f"out/{name}": seeds["report"][f"out/{name}"] for name in case["outputs"]}
    notes = []
    for m in case["mutations"]:
        if m["target"] in files and isinstance(files[m["target"]], bytes):
            name = m["target"]
            files[name], what = hostile.mutate_report_file(
                name, files[name], random.Random(m["seed"])
            )
            notes.append(f"{name}: {what}")
    return files, ["report", "out"], notes


def _build_cache_case(case: dict):
    files = {}
    notes = [f"cache entry: {len(case['cache_mutations'])} mutation(s)"]
    if case["command"] == "cache":
        entry = hostile.cache_entry(case["cache_mutations"])
        files[f"cache/references/{hostile.CACHE_KEY}.npz"] = entry
        return files, ["cache"], notes
    import yaml

    scene = base_scene("cube", "list", "none")
    scene["camera"].update(width=8, height=8)
    scene["modes"] = ["flat"]
    files["scene.yaml"] = yaml.safe_dump(scene, sort_keys=False).encode()
    argv = ["bench", "scene.yaml", "--quick", "--plans", "auto", "--cache", "cache", "--out", "out"]
    return files, argv, notes


def _build_scene_case(case: dict, seeds: dict):
    import yaml

    files: dict[str, bytes] = {}
    if case["mesh"] != "cube":
        files.update(seeds[case["mesh"]])
    if case["albedo"] != "list":
        files.update(seeds[f"albedo:{case['albedo']}"])
    if case["normal"] not in ("none", "list"):
        files.update(seeds[f"normal:{case['normal']}"])
    scene = base_scene(case["mesh"], case["albedo"], case["normal"])
    argv_extra: list[str] = []
    yaml_text_ops = []
    notes = []
    role_file = {
        "mesh": SEED_FILES.get(case["mesh"]),
        "bin": "mesh.bin",
        "albedo": "albedo_" + SEED_FILES.get(case["albedo"], ""),
        "normal": "normal_" + SEED_FILES.get(case["normal"], ""),
    }
    for m in case["mutations"]:
        rng = random.Random(m["seed"])
        target = m["target"]
        if target == "yaml":
            if rng.random() < 0.7:
                notes.append("yaml: " + _tree_mutate(scene, rng, EXTREMES))
            else:
                yaml_text_ops.append(rng)
        elif target == "argv":
            option = rng.choice(["--spp", "--modes", "--out", "--tolerance"])
            if option == "--spp":
                value = str(rng.choice([0, -1, 1, 2, 4096, 2**31, 2**32, 10**12, 2**64]))
            elif option == "--modes":
                value = rng.choice(["flat,flat", "", ",", "tbn", "TBN", "flat,nope", "x" * 300])
            elif option == "--tolerance":
                value = rng.choice(["inf", "nan", "-1", "0", "1e308", "1e-300", "90"])
            else:
                value = rng.choice(["", ".", "out/sub", "out/fz.png", "/dev/null", "x" * 300])
            if option == "--tolerance" and case["command"] != "validate":
                option, value = "--spp", "1"
            if option in ("--spp", "--modes") and case["command"] == "validate":
                option, value = "--tolerance", rng.choice(["inf", "nan", "-1", "0"])
            argv_extra += [option, value]
            notes.append(f"argv: {option} {value!r}"[:80])
        else:
            name = role_file[target]
            files[name], what = mutate_file(name, files[name], rng)
            notes.append(f"{name}: {what}")
    text = yaml.safe_dump(scene, sort_keys=False, width=1000).encode()
    for rng in yaml_text_ops:
        text, what = _yaml_text_mutate(text, rng)
        notes.append(f"yaml text: {what}")
    files["scene.yaml"] = text
    target, small = "scene.yaml", []
    if case.get("direct"):  # the mesh file as the argument, at a tiny size and one view
        target = SEED_FILES[case["mesh"]]
        small = ["--size", "16"] + (["--views", "1"] if case["command"] == "validate" else [])
    argv = [case["command"], target, "--out", "out", *small, *argv_extra]
    if "--out" in argv_extra:  # the later --out wins in argparse; keep just that one
        argv = [case["command"], target, *small, *argv_extra]
    return files, argv, notes


def write_case_dir(folder: Path, files: dict) -> None:
    """The case's files (`Special` entries as what they name); an earlier run's set in
    out/ unless the case brings its own outputs (report)."""
    if folder.exists() or folder.is_symlink():
        hostile.cleanup(folder)
    out = folder / "out"
    out.mkdir(parents=True)
    special = files.get("out/")
    if special == Special("full"):
        hostile.full_mount(out)  # filled below, once the earlier set is in (root only)
    if not any(name.startswith("out/") and name[4:] in hostile.REPORT_FILES for name in files):
        for name, data in OLD_SET.items():
            (out / name).write_bytes(data)
    for name, data in files.items():
        if name == "out/":
            continue
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.is_symlink() or path.exists():
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink()
        if isinstance(data, Special):
            hostile.write_special(path, data)
        else:
            path.write_bytes(data)
    if special == Special("full") and os.path.ismount(out):
        hostile.fill(out)
    elif special == Special("readonly"):
        os.chmod(out, 0o555)


# ------------------------------------------------------------------------------ worker


def _tree_hashes(folder: Path) -> dict[str, str]:
    """sha256 of every regular file below `folder`; links, FIFOs and devices as what they
    are (never opened), folders not followed through links."""
    out = {}
    for root, dirs, names in os.walk(folder, followlinks=False):
        for name in sorted(dirs + names):
            path = Path(root) / name
            key = str(path.relative_to(folder))
            if path.is_symlink():
                out[key] = "link -> " + os.readlink(path)
            elif path.is_file():
                out[key] = hashlib.sha256(path.read_bytes()).hexdigest()
            elif not path.is_dir():
                out[key] = "special"
    return out


def _nonfinite_exr_layers(path: Path) -> list[str]:
    import numpy as np
    import OpenEXR

    bad = []
    with OpenEXR.File(str(path), separate_channels=True) as file:
        for name, channel in file.parts[0].channels.items():
            if name.endswith(".angle_error"):
                continue  # NaN off the compared pixels, by design (report.py)
            pixels = np.asarray(channel.pixels)
            if pixels.dtype.kind == "f" and not np.isfinite(pixels).all():
                bad.append(name)
    return bad


def _location(tb) -> str:
    """file:function of the innermost nmcompare frame of a traceback (else the innermost)."""
    import traceback

    frames = traceback.extract_tb(tb)
    ours = [f for f in frames if "/nmcompare/" in f.filename]
    frame = (ours or frames or [None])[-1]
    if frame is None:
        return "?"
    return f"{Path(frame.filename).name}:{frame.name}"


def run_one(folder: Path, argv: list[str], command: str, case: dict | None = None) -> dict:
    """Run the CLI in-process inside `folder`; the oracle's verdict as a dict."""
    import traceback

    from nmcompare import cli

    case = case or {}
    if command == "cache":
        return _run_cache(folder)
    if command == "bench":
        with contextlib.suppress(Exception):  # a scene the placement spoilt: bench says why
            hostile.prepare_bench(folder, case)
    before = _tree_hashes(folder)
    err_file = tempfile.TemporaryFile()
    saved = os.dup(1), os.dup(2)
    py_out, py_err = io.StringIO(), io.StringIO()
    exc = None
    code = None
    cwd = os.getcwd()
    try:
        os.chdir(folder)
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(err_file.fileno(), 1)
        os.dup2(err_file.fileno(), 2)
        with (
            contextlib.redirect_stdout(py_out),
            contextlib.redirect_stderr(py_err),
            hostile.SignalPlan(case.get("signal")),
        ):
            try:
                code = cli.main(argv)
            except SystemExit as stop:
                code = stop.code if isinstance(stop.code, int) else 2
            except BaseException as error:  # the oracle classifies it
                exc = error
                trace = "".join(traceback.format_exception(error))
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])
        os.chdir(cwd)
    err_file.seek(0)
    native = err_file.read().decode(errors="replace")
    err_file.close()
    stderr = py_err.getvalue() + native
    verdict = {"code": code, "stderr": stderr[-4000:], "stdout": py_out.getvalue()[-2000:]}
    if exc is not None:
        verdict["symptom"] = "exception"
        verdict["key"] = f"exception {type(exc).__name__} @ {_location(exc.__traceback__)}"
        verdict["stderr"] = trace[-4000:]
        return verdict
    problems = _check(folder, before, code, stderr, command, argv, case.get("signal"))
    if problems:
        verdict["symptom"] = problems[0][0]
        verdict["key"] = f"{problems[0][1]} @ {_context(stderr, problems[0][0])}"
        verdict["details"] = [p[1] for p in problems]
    return verdict


def _run_cache(folder: Path) -> dict:
    """A cache case: one lookup through the API (`fuzz_hostile.run_cache`)."""
    try:
        found = hostile.run_cache(folder)
    except BaseException as error:  # the oracle classifies it
        import traceback

        return {
            "code": None,
            "symptom": "exception",
            "key": f"exception {type(error).__name__} @ {_location(error.__traceback__)}",
            "stderr": "".join(traceback.format_exception(error))[-4000:],
        }
    if found:
        return {"code": 0, "symptom": found["symptom"], "key": f"{found['what']} @ cache"}
    return {"code": 0}


def _context(stderr: str, symptom: str) -> str:
    """What a symptom is about, for deduplication: the YAML key an error names, else the
    first stderr line that is not nmcompare's (paths and numbers blanked)."""
    lines = [line for line in stderr.splitlines() if line.strip()]
    if symptom == "error-format":
        other = [line for line in lines if not line.startswith("nmcompare: error:")]
        if other and re.search(r"\(EXR_ERR_\w+\)", other[-1]):
            return "stderr: a message of the OpenEXR C library"
        if other:
            text = re.sub(r"\S*/\S*", "<path>", other[-1])
            return "stderr: " + re.sub(r"\d+", "#", text)[:50]
        return "no error line" if lines else "empty stderr"
    if symptom == "long-message":
        return "any key whose value is quoted"
    match = re.search(r"\.yaml(?::\d+)?: ([A-Za-z_][\w.\[\]-]*)", stderr)
    if match:
        return re.sub(r"\d+", "#", match.group(1))
    return "no YAML key named"


def _check(
    folder: Path, before: dict, code, stderr: str, command: str, argv=(), signal_spec=None
) -> list[tuple[str, str]]:
    problems = []
    after = _tree_hashes(folder)
    inputs = {k: v for k, v in before.items() if not k.startswith(("out/", "cache/"))}
    changed_inputs = [k for k, v in inputs.items() if after.get(k) != v]
    if changed_inputs:
        problems.append(("input-changed", f"input file changed: {changed_inputs[0]}"))
    new = [k for k in after if k not in before]
    temps = [k for k in new if k.endswith(".tmp")]
    if temps:
        problems.append(("temp-left", f"temporary file left (exit {code})"))
    hidden = [k for k in new if Path(k).name.startswith(".") and not k.endswith(".tmp")]
    if hidden:
        problems.append(("hidden-output", f"hidden output file written (exit {code})"))
    lines = [line for line in stderr.splitlines() if line.strip()]
    error_lines = [line for line in lines if line.startswith("nmcompare: error:")]
    if "Traceback" in stderr:
        problems.append(("traceback", f"Traceback on stderr (exit {code})"))
    ok_codes = (0, 1, 2) if command == "validate" else (0, 2)
    interrupted = hostile.interrupted_code(code, signal_spec)
    if code not in ok_codes and not interrupted:
        problems.append(("exit-code", f"exit {code} from {command}"))
    # a killed run's leftovers are cleaned, rightly, when the lock is taken (with a note),
    # whatever happens after
    before = {k: v for k, v in before.items() if not hostile.leftover(k)}  # cleaned, rightly
    if interrupted:  # native lines (Mitsuba's "winding down") may follow: ours come first here
        ours = [line for line in lines if line.startswith("nmcompare:")]
        last = ours[-1] if ours else ""
        if "Traceback" not in stderr and not last.startswith("nmcompare: interrupted"):
            problems.append(("signal-message", "a signal's exit without its sentence"))
        if last.endswith("was left as it was.") and (
            any(after.get(k) != v for k, v in before.items() if k.startswith("out/"))
            or [
                k
                for k in after
                if k not in before and k.startswith("out/") and not hostile.leftover(k)
            ]
        ):
            problems.append(("mixed-output", "interrupted run changed the output folder"))
    out_arg = argv[argv.index("--out") + 1] if "--out" in argv[:-1] else None
    if command == "report":
        out_arg = argv[1]
    locked = command != "validate" or str(argv[1]).endswith(".yaml")  # a mesh file: per asset
    if code == 0 and out_arg == "out" and locked:
        left = [k for k in after if hostile.leftover(k)]
        if left:
            problems.append(("stale-left", f"a killed run's {Path(left[0]).name} left"))
    if code == 0 and command == "report":
        why = hostile.page_problem(folder)
        if why:
            problems.append(("page", why))
    if code == 2:
        if len(error_lines) != 1 or lines[-1] != error_lines[0]:
            problems.append(("error-format", "exit 2 without exactly one final error line"))
        elif len(error_lines[0]) > MAX_MESSAGE:
            problems.append(("long-message", f"error line over {MAX_MESSAGE} characters"))
        if any(after.get(k) != v for k, v in before.items() if k.startswith("out/")) or [
            k for k in new if k.startswith("out/") or "/" not in k
        ]:
            problems.append(("mixed-output", "failed run changed the output folder"))
    if code in (0, 1):
        for k in after:
            if k.endswith(".exr") and after.get(k) != before.get(k):
                try:
                    bad = _nonfinite_exr_layers(folder / k)
                except Exception as err:
                    bad = [f"unreadable ({type(err).__name__})"]
                if bad:
                    kind = "validate" if ".validate." in k else "render"
                    layer = re.sub(r"^(flat|no_tangent|mitsuba|tbn)\b", "<mode>", bad[0])
                    layer = layer.rsplit(".", 1)[0] if "." in layer else layer
                    problems.append(("nan-image", f"NaN/Inf in {kind} EXR layer {layer}"))
                    break
        if command == "render" and code == 0:
            out = [k for k in new if k.endswith(".exr") and ".validate." not in k]
            for k in out or [f"out/{SCENE_NAME}.exr"]:
                png = k[: -len(".exr")] + ".png"
                if (after.get(k) != before.get(k)) != (after.get(png) != before.get(png)):
                    problems.append(("partial-set", "render replaced only part of EXR + PNG"))
    return problems


def worker_main() -> None:
    """Read JSON lines {folder, argv, command} on stdin; answer one JSON line per case."""
    import faulthandler

    with contextlib.suppress(OSError):
        os.nice(5)
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    stack_path = os.environ.get("NMCOMPARE_FUZZ_STACK", os.devnull)
    stack_file = open(stack_path, "w")  # open for the process's life
    faulthandler.enable(file=stack_file, all_threads=False)
    import nmcompare.cli  # noqa: F401  (import once, before the first case)

    hostile.ignore_stray_signals()
    timeout = float(os.environ.get("NMCOMPARE_FUZZ_TIMEOUT", "60"))
    for line in sys.stdin:
        request = json.loads(line)
        stack_file.seek(0)
        stack_file.truncate()
        faulthandler.dump_traceback_later(max(1.0, timeout - 3), exit=False, file=stack_file)
        start = time.perf_counter()
        verdict = run_one(
            Path(request["folder"]), request["argv"], request["command"], request.get("case")
        )
        faulthandler.cancel_dump_traceback_later()
        verdict["seconds"] = time.perf_counter() - start
        proto.write(json.dumps(verdict) + "\n")


# ------------------------------------------------------------------------------ parent


class Worker:
    """A worker subprocess with a per-case timeout; restarted when it dies or hangs."""

    def __init__(self, scratch: Path, timeout: float, memory_gib: float):
        self.scratch, self.timeout, self.memory_gib = scratch, timeout, memory_gib
        self.stack = scratch / "stack.txt"
        self.proc = None
        self.cases = 0

    def _start(self):
        env = dict(os.environ, NMCOMPARE_FUZZ_STACK=str(self.stack))
        env["NMCOMPARE_FUZZ_TIMEOUT"] = str(self.timeout)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
        limit = int(self.memory_gib * 2**30)

        def limits():
            import resource

            if limit > 0:
                resource.setrlimit(resource.RLIMIT_DATA, (limit, limit))

        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--worker"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            env=env,
            preexec_fn=limits,
        )
        self.lines: queue.Queue = queue.Queue()
        threading.Thread(target=self._pump, args=(self.proc, self.lines), daemon=True).start()
        self.cases = 0

    @staticmethod
    def _pump(proc, lines):
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    def run(self, folder: Path, argv: list[str], command: str, timeout: float, case=None) -> dict:
        if self.proc is None or self.proc.poll() is not None or self.cases >= 400:
            self.stop()
            self._start()
        self.cases += 1
        request = {"folder": str(folder), "argv": argv, "command": command, "case": case}
        self.proc.stdin.write(json.dumps(request))
        self.proc.stdin.write("\n")
        self.proc.stdin.flush()
        try:
            line = self.lines.get(timeout=timeout)
        except queue.Empty:
            line = "timeout"
        if line not in (None, "timeout"):
            return json.loads(line)
        if line == "timeout":
            self.stop()
            symptom, what = "timeout", f"no answer within {timeout:.0f} s"
        else:
            self.proc.wait()
            symptom, what = "signal", f"worker died (returncode {self.proc.returncode})"
        stack = self.stack.read_text(errors="replace") if self.stack.exists() else ""
        where = _stack_location(stack)
        self.proc = None
        return {"code": None, "symptom": symptom, "key": f"{symptom} @ {where}", "stack": stack,
                "details": [what]}  # fmt: skip

    def stop(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.proc = None


def _stack_location(stack: str) -> str:
    """file:function of the innermost nmcompare frame in a faulthandler dump."""
    frames = re.findall(r'File "([^"]+)", line \d+ in (\S+)', stack)
    ours = [f for f in frames if "/nmcompare/" in f[0]]
    if ours:  # faulthandler lists the innermost frame first
        return f"{Path(ours[0][0]).name}:{ours[0][1]}"
    return f"{Path(frames[0][0]).name}:{frames[0][1]}" if frames else "?"


def shrink(case: dict, verdict: dict, worker: Worker, seeds: dict, scratch: Path, timeout):
    """Drop mutations one at a time while the failure keeps its class; the smallest case."""
    runs = 0
    changed = True
    while changed and runs < 8:
        changed = False
        trials = [
            dict(case, mutations=case["mutations"][:k] + case["mutations"][k + 1 :])
            for k in range(len(case["mutations"]))
        ] if len(case["mutations"]) > 1 else []  # fmt: skip
        trials += [{k: v for k, v in case.items() if k != extra}
                   for extra in ("placement", "signal") if case.get(extra) is not None]  # fmt: skip
        for trial in trials:
            files, argv, _ = build_case(trial, seeds)
            write_case_dir(scratch / "shrink", files)
            runs += 1
            got = worker.run(scratch / "shrink", argv, trial["command"], timeout, trial)
            if got.get("key") == verdict["key"]:
                case, verdict, changed = trial, got, True
                break
    return case, verdict, runs


def save_reproducer(out: Path, key: str, case: dict, verdict: dict, seeds: dict) -> Path:
    digest = hashlib.sha256(key.encode()).hexdigest()[:8]
    slug = re.sub(r"[^A-Za-z0-9]+", "_", key).strip("_")[:72] + "_" + digest
    folder = out / slug
    files, argv, notes = build_case(case, seeds)
    write_case_dir(folder, files)
    if case["command"] == "bench":
        with contextlib.suppress(Exception):  # the entry at bench's own key (imports nmcompare)
            hostile.prepare_bench(folder, case)
    out_files = {k: v for k, v in files.items() if k.startswith("out/")}
    hostile.release(folder)
    if not out_files:  # the case's out/ is made again by repro.sh
        shutil.rmtree(folder / "out", ignore_errors=True)
    (folder / "argv.json").write_text(json.dumps(argv) + "\n")
    spec = case.get("signal") or {}
    env = f"NMCOMPARE_TEST_SIGNAL_AT='{spec['point']}:{spec['name']}' " if spec.get("point") else ""
    (folder / "repro.sh").write_text(
        "#!/bin/sh\n# rerun this case in a fresh process (from this folder)\n"
        + (f"# signal: {spec}\n" if spec else "")
        + f'cd "$(dirname "$0")" && mkdir -p out && {env}PYTHONPATH="${{NMCOMPARE_REPO:-{REPO}}}" '
        f"{sys.executable} -m nmcompare "
        + " ".join("'" + a.replace("'", "'\\''") + "'" for a in argv)
        + "\n"
    )
    record = {"key": key, "case": case, "mutations": notes, "verdict": verdict}
    (folder / "result.json").write_text(json.dumps(record, indent=1, default=str) + "\n")
    return folder


def fuzz(args) -> dict:
    seeds = make_seeds()
    rng = random.Random(args.seed)
    scratch = Path(tempfile.mkdtemp(prefix="nmcompare-fuzz-"))
    workers = [Worker(scratch / f"w{j}", args.timeout, args.memory_gib) for j in range(args.jobs)]
    for w in workers:
        w.scratch.mkdir()
    classes: dict[str, dict] = {}
    counts = {"cases": 0, "shrink_runs": 0, "exit": {}, "kinds": {}}
    lock = threading.Lock()
    deadline = time.monotonic() + args.minutes * 60
    start = time.monotonic()
    next_index = iter(range(10**9))

    def loop(worker: Worker):
        while True:
            with lock:
                index = next(next_index)
                if time.monotonic() > deadline or (args.cases and index >= args.cases):
                    return
                case = draw_case(rng, index)
            files, argv, _ = build_case(case, seeds)
            folder = worker.scratch / "case"
            write_case_dir(folder, files)
            verdict = worker.run(folder, argv, case["command"], args.timeout, case)
            with lock:
                counts["cases"] += 1
                code = str(verdict.get("code"))
                counts["exit"][code] = counts["exit"].get(code, 0) + 1
                for kind in (case["command"], *(k for k in ("placement", "signal") if case.get(k))):
                    counts["kinds"][kind] = counts["kinds"].get(kind, 0) + 1
                key = verdict.get("key")
                if key is None:
                    continue
                known = key in classes
                if known:
                    classes[key]["count"] += 1
                    if len(case["mutations"]) >= len(classes[key]["case"]["mutations"]):
                        continue
                else:
                    classes[key] = {"count": 1, "first": index}
            if not args.no_shrink:
                case, verdict, runs = shrink(
                    case, verdict, worker, seeds, worker.scratch, args.timeout
                )
            else:
                runs = 0
            with lock:
                counts["shrink_runs"] += runs
                entry = classes.setdefault(key, {"count": 1, "first": index})
                if "case" in entry and len(case["mutations"]) > len(entry["case"]["mutations"]):
                    continue
                entry.update(case=case, verdict=verdict, notes=build_case(case, seeds)[2])
                if args.out:
                    entry["repro"] = str(save_reproducer(args.out, key, case, verdict, seeds))
                if args.verbose:
                    print(f"[{index}] {key}: {entry['notes']}", file=sys.stderr, flush=True)

    threads = [threading.Thread(target=loop, args=(w,)) for w in workers]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for w in workers:
        w.stop()
    for case_dir in scratch.glob("w*/*"):
        hostile.release(case_dir)
    shutil.rmtree(scratch, ignore_errors=True)
    counts["minutes"] = (time.monotonic() - start) / 60
    return {"counts": counts, "classes": classes}


def summary(result: dict) -> str:
    c = result["counts"]
    rate = c["cases"] / c["minutes"] if c["minutes"] > 0 else math.nan
    exits = ", ".join(f"{k}: {v}" for k, v in sorted(c["exit"].items()))
    kinds = ", ".join(f"{k} {v}" for k, v in sorted(c.get("kinds", {}).items()))
    lines = [
        f"cases {c['cases']} in {c['minutes']:.1f} min ({rate:.0f}/min), shrink runs "
        f"{c['shrink_runs']}; exit codes {exits}",
        f"cases by kind: {kinds}",
        f"{len(result['classes'])} failure class(es)",
    ]
    if result["classes"]:
        lines.append(f"{'count':>6}  {'class':<60}  mutations / reproducer")
    for key, entry in sorted(result["classes"].items(), key=lambda kv: -kv[1]["count"]):
        lines.append(f"{entry['count']:>6}  {key:<60}  {'; '.join(entry.get('notes', []))}")
        if entry.get("repro"):
            lines.append(f"{'':>6}  {'':<60}  -> {entry['repro']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=15.0, help="wall time (default 15)")
    parser.add_argument("--cases", type=int, default=0, help="stop after N cases (0: no limit)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds per case")
    parser.add_argument("--memory-gib", type=float, default=4.0, help="per worker (0: none)")
    parser.add_argument("--out", type=Path, help="folder for one reproducer per class")
    parser.add_argument("--json", type=Path, help="write the result as JSON here")
    parser.add_argument("--no-shrink", action="store_true", help="keep reproducers as found")
    parser.add_argument("--verbose", action="store_true", help="print each new class")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        worker_main()
        return 0
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
    result = fuzz(args)
    print(summary(result), flush=True)
    if args.json:
        args.json.write_text(json.dumps(result, indent=1, default=str) + "\n")
    return 1 if result["classes"] else 0


if __name__ == "__main__":
    sys.exit(main())
