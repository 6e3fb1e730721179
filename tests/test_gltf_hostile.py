"""glTF files from strangers: node graphs, nesting, buffer sizes, memory, JSON types and
non-finite transforms each end in one sentence that names the JSON path, never a hang,
a traceback, a MemoryError or a numpy warning."""

from __future__ import annotations

import copy
import json
import os
import struct
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from nmcompare import cli
from nmcompare.core.errors import UserError
from nmcompare.io import gltf
from nmcompare.io.materials import read_parts, texture_entry
from nmcompare.io.mesh_files import load_mesh_file

REPO = Path(__file__).resolve().parents[1]
WHERE = "s.yaml: objects[0].mesh"
QUAD = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], "<f4")
UV = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], "<f4")  # glTF's top-left origin
INDICES = np.array([0, 1, 2, 0, 2, 3], "<u4")


def quad_doc(uri: str = "quad.bin") -> tuple[dict, bytes]:
    """A textured quad (positions, UVs, indices in one external buffer) with a material of
    two image files: the smallest document every JSON path below lives in."""
    blob = QUAD.tobytes() + UV.tobytes() + INDICES.tobytes()
    views = [(0, 48), (48, 32), (80, 24)]
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [
            {
                "primitives": [
                    {"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2, "material": 0}
                ]
            }
        ],
        "materials": [
            {
                "pbrMetallicRoughness": {"baseColorTexture": {"index": 1}},
                "normalTexture": {"index": 0, "scale": 1.0},
            }
        ],
        "textures": [{"source": 0}, {"source": 1}],
        "images": [{"uri": "n.png"}, {"uri": "b.png"}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3"},
            {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC2"},
            {"bufferView": 2, "componentType": 5125, "count": 6, "type": "SCALAR"},
        ],
        "bufferViews": [{"buffer": 0, "byteOffset": o, "byteLength": n} for o, n in views],
        "buffers": [{"uri": uri, "byteLength": len(blob)}],
    }
    return doc, blob


def write(folder: Path, doc: dict, blob: bytes, name: str = "quad.gltf") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "quad.bin").write_bytes(blob)
    for image in ("n.png", "b.png"):
        Image.new("RGB", (4, 4), (128, 128, 255)).save(folder / image)
    path = folder / name
    path.write_text(json.dumps(doc))  # Infinity and NaN as JSON's extensions write them
    return path


def refused(path: Path, *words, need_uvs: bool = False) -> str:
    with pytest.raises(UserError) as info:
        load_mesh_file(path, WHERE, need_uvs=need_uvs)
    return one_sentence(str(info.value), WHERE, *words)


def one_sentence(message: str, start: str, *words) -> str:
    assert message.startswith(start) and message.endswith(".") and "\n" not in message
    assert "Error:" not in message and "Traceback" not in message, message
    for word in words:
        assert word in message, (word, message)
    return message


# ------------------------------------------------------------------------ node graphs


def test_node_dag_of_40_levels_is_refused_not_walked(tmp_path):
    """Forty levels of nodes, each with two edges to the next, and no mesh on them (the
    quad hangs off another root): 2^40 paths. glTF requires trees, so the second edge to a
    node is refused; run in a child process so that a regression fails, not hangs."""
    doc, blob = quad_doc()
    dag = [{"children": [i + 2, i + 2]} for i in range(40)] + [{}]
    doc["nodes"] = [{"mesh": 0}, *dag]
    doc["scenes"] = [{"nodes": [0, 1]}]
    path = write(tmp_path, doc, blob)
    code = f"""
        from nmcompare.core.errors import UserError
        from nmcompare.io.mesh_files import load_mesh_file
        try:
            load_mesh_file({str(path)!r}, "x", need_uvs=False)
        except UserError as exc:
            print(exc)
    """
    run = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    one_sentence(run.stdout.strip(), "x: ", "nodes[1].children lists nodes[2] twice")
    doc["nodes"] = [{"mesh": 0}, {"children": [2]}, {"children": [1]}]  # a cycle to the root
    with pytest.raises(UserError) as info:
        load_mesh_file(write(tmp_path, doc, blob), "x")
    one_sentence(str(info.value), "x: ", "nodes[1] is reached twice", "must form trees")


def test_node_visits_and_depth_are_capped(tmp_path, monkeypatch):
    doc, blob = quad_doc()
    doc["nodes"] = [{"mesh": 0, "children": list(range(1, 301))}] + [{}] * 300
    monkeypatch.setattr(gltf, "_MAX_NODE_VISITS", 100)
    refused(write(tmp_path, doc, blob), "has more than 100 nodes in its scene", "merge nodes")
    monkeypatch.undo()
    assert len(load_mesh_file(write(tmp_path, doc, blob), "x").mesh.faces) == 2
    doc["nodes"] = [{"children": [i + 1]} for i in range(1001)] + [{"mesh": 0}]
    refused(write(tmp_path, doc, blob), "more than 1000 levels deep")


# ------------------------------------------------------------------------ JSON depth


def test_json_nested_100000_deep_is_refused_before_parsing(tmp_path):
    doc, blob = quad_doc()
    text = json.dumps(doc).replace('"nodes": [{"mesh": 0}]', '"nodes": [{"mesh": 0, "extras": '
                                   + "[" * 100_000 + "]" * 100_000 + "}]")  # fmt: skip
    path = tmp_path / "deep.gltf"
    write(tmp_path, doc, blob)
    path.write_text(text)
    refused(path, "more than 128 levels deep", "the most nmcompare reads", "extras")
    with pytest.raises(UserError) as info:
        read_parts(path, str(path))
    one_sentence(str(info.value), str(path), "levels deep", "flatten")
    # brackets inside strings, escaped quotes and backslashes are not nesting
    from nmcompare.io import gltf_json

    assert gltf_json.nesting_depth(b'{"a": "[[[\\"[[", "b": [["\\\\"]]}') == 3
    shallow = json.dumps({"extras": [[["x"]]] * 3, "s": "{" * 500}).encode()
    assert gltf_json.nesting_depth(shallow) == 4


# ---------------------------------------------------------------- buffers and memory


def _peak_rss_code(path: Path, what: str) -> str:
    return textwrap.dedent(f"""
        import resource
        from pathlib import Path
        from nmcompare.io.materials import read_parts
        from nmcompare.io.mesh_files import load_mesh_file
        def peak():
            return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        before = peak()
        {what}
        print(peak() - before)
    """)


def test_600_mib_buffer_of_which_140_bytes_are_used_is_not_read_whole(tmp_path):
    doc, blob = quad_doc()
    path = write(tmp_path, doc, blob)
    with open(tmp_path / "quad.bin", "r+b") as f:
        f.truncate(600 * 2**20)  # sparse: costs no disk
    doc["buffers"][0]["byteLength"] = 600 * 2**20
    path.write_text(json.dumps(doc))
    code = _peak_rss_code(path, f"load_mesh_file(Path({str(path)!r}), 'x', need_uvs=False)")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    grown = int(run.stdout.split()[-1])
    assert grown < 64 * 2**20, f"peak RSS grew by {grown / 2**20:.0f} MiB reading 140 bytes"


def test_glb_padded_to_1_5_gib_reads_under_a_1_2_gb_address_space_limit(tmp_path):
    doc, blob = quad_doc()
    del doc["buffers"][0]["uri"]
    padded = 1536 * 2**20
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    head = struct.pack("<II", len(js), 0x4E4F534A) + js
    bin_length = padded - 12 - len(head) - 8
    doc["buffers"][0]["byteLength"] = len(blob)
    path = tmp_path / "padded.glb"
    with open(path, "wb") as f:
        f.write(b"glTF" + struct.pack("<II", 2, padded) + head)
        f.write(struct.pack("<II", bin_length, 0x004E4942) + blob)
        f.truncate(padded)  # the BIN chunk runs on as a sparse 1.5 GiB of zeros
    Image.new("RGB", (4, 4)).save(tmp_path / "n.png")
    limit = "resource.setrlimit(resource.RLIMIT_AS, (1_200_000_000, 1_200_000_000))"
    work = f"""{limit}
        parts = read_parts(Path({str(path)!r}), 'x')
        mesh = load_mesh_file(Path({str(path)!r}), 'x').mesh
        assert len(parts) == 1 and len(mesh.faces) == 2, (parts, mesh)"""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    run = subprocess.run(
        [sys.executable, "-c", _peak_rss_code(path, work)],
        capture_output=True, text=True, env=env, cwd=tmp_path,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]


def test_memory_is_estimated_from_the_accessors_before_any_buffer_is_read(tmp_path, monkeypatch):
    """Counts that would need more memory than is free are refused from the JSON alone: the
    buffer file is missing, and the message is about memory, not about the buffer."""
    doc, blob = quad_doc()
    doc["accessors"][0]["count"] = 50_000_000
    doc["accessors"][1]["count"] = 50_000_000
    path = write(tmp_path, doc, blob)
    (tmp_path / "quad.bin").unlink()
    monkeypatch.setattr("nmcompare.core.budget.available_bytes", lambda: 4 * 2**30)
    monkeypatch.setattr("nmcompare.core.budget._rss_bytes", lambda: 0)
    refused(path, "50,000,000 vertices", "GiB is available", "decimate the mesh")


# -------------------------------------------------------------------- types and paths

CASES = {  # mutation of the quad's document -> words of the refusal
    "componentType 5130": (
        lambda d: d["accessors"][0].update(componentType=5130),
        "accessors[0].componentType",
    ),
    "type VEC7": (lambda d: d["accessors"][1].update(type="VEC7"), "accessors[1].type is 'VEC7'"),
    "matrix of 15": (
        lambda d: d["nodes"][0].update(matrix=[1.0] * 15),
        "nodes[0].matrix has 15 numbers",
    ),
    "children 5": (lambda d: d["nodes"][0].update(children=5), "nodes[0].children is a number"),
    "mesh 7": (lambda d: d["nodes"][0].update(mesh=7), "nodes[0].mesh is 7"),
    "no primitives": (lambda d: d["meshes"][0].pop("primitives"), "meshes[0] has no primitives"),
    "material true": (
        lambda d: d["meshes"][0]["primitives"][0].update(material=True),
        "meshes[0].primitives[0].material is True",
    ),
    "attributes list": (
        lambda d: d["meshes"][0]["primitives"].__setitem__(0, [5]),
        "meshes[0].primitives[0] is a list",
    ),
    "bufferView offset": (
        lambda d: d["bufferViews"][2].update(byteOffset="8"),
        "bufferViews[2].byteOffset is '8'",
    ),
}


@pytest.mark.parametrize("case", CASES)
def test_a_wrong_json_type_names_its_path_in_both_readers(tmp_path, case):
    mutate, words = CASES[case]
    doc, blob = quad_doc()
    mutate(doc)
    path = write(tmp_path, doc, blob)
    message = refused(path, words, "is not a valid glTF file")
    assert "malformed material" not in message
    if case.startswith(("componentType", "type", "bufferView")):
        return  # accessors are read by the mesh reader only
    with pytest.raises(UserError) as info:
        read_parts(path, str(path))
    one_sentence(str(info.value), str(path), words, "not a valid glTF file")


@pytest.mark.parametrize(
    ("mutate", "words"),
    [
        (lambda d: d["textures"].__setitem__(0, "x"), "textures[0] is a string"),
        (lambda d: d["images"].__setitem__(0, 5), "images[0] is a number"),
        (lambda d: d["images"][1].update(uri=5), "images[1].uri is a number"),
        (lambda d: d["textures"][0].update(source=[0]), "textures[0].source is [0]"),
    ],
)
def test_textures_and_images_of_the_wrong_json_type_name_their_path(tmp_path, mutate, words):
    doc, blob = quad_doc()
    mutate(doc)
    path = write(tmp_path, doc, blob)
    with pytest.raises(UserError) as info:
        for which in ("normal", "albedo"):
            texture_entry(path, 0, which, "s.yaml: objects[0].normal_map")
    one_sentence(str(info.value), "s.yaml: objects[0].normal_map", words)


def test_normal_scale_that_is_not_a_number_is_a_sentence(tmp_path, write_scene):
    doc, blob = quad_doc()
    doc["materials"][0]["normalTexture"]["scale"] = "abc"
    write(tmp_path, doc, blob)
    obj = {"mesh": "quad.gltf", "albedo": [0.5, 0.5, 0.5], "normal_map": "material"}
    scene = {"objects": [obj], "lights": [{"type": "directional", "direction": [0, 0, -1]}]}
    out = tmp_path / "out"
    message = _cli(["render", str(write_scene(scene)), "--out", str(out), "--spp", "1"])
    one_sentence(message, "nmcompare: error: ", "materials[0].normalTexture.scale is a string")
    assert not out.exists() or not any(out.iterdir())


def _cli(argv) -> str:
    """The single error line of a CLI run that must exit 2 (no traceback)."""
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = cli.main(argv)
    lines = [line for line in err.getvalue().splitlines() if line.strip()]
    assert code == 2 and lines, (code, err.getvalue())
    assert "Traceback" not in err.getvalue() and len(lines) == 1, err.getvalue()
    return lines[0]


@pytest.mark.parametrize(
    ("node", "words"),
    [
        ({"mesh": 0, "matrix": [1, 0, 0, 0, 0, float("nan"), 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]},
         "nodes[0].matrix[5] is nan: a non-finite matrix"),
        ({"mesh": 0, "translation": [1e400, 0, 0]},
         "nodes[0].translation[0] is inf: a non-finite translation"),
        ({"mesh": 0, "scale": [1e300, 1e300, 1e300], "children": [1]},
         "non-finite matrix"),
    ],
)  # fmt: skip
def test_a_non_finite_transform_is_named_and_warns_nothing(tmp_path, node, words):
    doc, blob = quad_doc()
    doc["nodes"] = [node, {"mesh": 0, "scale": [1e300, 1e300, 1e300]}]
    path = write(tmp_path, doc, blob)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a numpy RuntimeWarning would fail the test
        message = refused(path, words)
    assert "singular" not in message
    doc["nodes"] = [{"mesh": 0, "scale": [1, 0, 1]}]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        message = refused(write(tmp_path, doc, blob), "singular matrix (a zero scale)")
    assert "not a valid" not in message  # a zero scale is valid glTF (it hides a node)


def test_ply_with_material_keys_says_ply_carries_no_materials(tmp_path, write_scene):
    ply = tmp_path / "m.ply"
    ply.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nproperty float s\nproperty float t\nelement face 1\n"
        "property list uchar int vertex_indices\nend_header\n0 0 0 0 0\n1 0 0 1 0\n0 1 0 0 1\n"
        "3 0 1 2\n"
    )
    scene = {"objects": [{"mesh": "m.ply", "albedo": "material"}],
             "lights": [{"type": "directional", "direction": [0, 0, -1]}]}  # fmt: skip
    message = _cli(["render", str(write_scene(scene)), "--out", str(tmp_path / "o")])
    one_sentence(message, "nmcompare: error: ", "objects[0].albedo", "PLY file, which carries no "
                 "materials", "give albedo an image file or a colour")  # fmt: skip
    assert "not a valid glTF" not in message


def test_validate_of_a_broken_glb_exits_2_with_one_sentence(tmp_path):
    doc, blob = quad_doc()
    bad = copy.deepcopy(doc)
    bad["accessors"][2]["componentType"] = 5130
    path = write(tmp_path, bad, blob)
    message = _cli(["validate", str(path), "--out", str(tmp_path / "o"), "--size", "16",
                    "--views", "1"])  # fmt: skip
    one_sentence(message, "nmcompare: error: ", "accessors[2].componentType is 5130")
