"""Limits checked where the input is read: every bad scene file, mesh or transform is one
UserError sentence naming the file, the key and the fix, before any work is done.

Inputs come from strangers: FIFOs, devices, alias bombs, glTF buffers that point at
/etc/passwd, JSON numbers that are Infinity. Each case here was a hang, a traceback, a
crash or a silent wrong result before.
"""

from __future__ import annotations

import base64
import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import scene_dict

from nmcompare.core.errors import UserError
from nmcompare.io.mesh_files import load_mesh_file
from nmcompare.scene import config as config_mod
from nmcompare.scene.config import load_config, parse_config
from nmcompare.scene.prepare import prepare_objects

CLI = [sys.executable, "-m", "nmcompare"]


def refused(text_or_dict, *words, path="scene.yaml") -> str:
    """The UserError message parse_config gives, checked to name every word."""
    text = text_or_dict if isinstance(text_or_dict, str) else yaml.safe_dump(text_or_dict)
    with pytest.raises(UserError) as info:
        parse_config(text, path)
    message = str(info.value)
    assert message.startswith(path), message
    for word in words:
        assert word in message, (word, message)
    assert len(message) < 600 and "\n" not in message, message
    return message


def with_camera(**values) -> dict:
    scene = scene_dict()
    scene["camera"].update(values)
    return scene


def with_render(**values) -> dict:
    scene = scene_dict()
    scene["render"].update(values)
    return scene


def with_transform(**values) -> dict:
    scene = scene_dict()
    scene["objects"][0]["transform"] = values
    return scene


# ------------------------------------------------------------------------ numbers


@pytest.mark.parametrize(
    "scene, key",
    [
        (with_camera(width=True), "camera.width"),
        (with_camera(fov=True), "camera.fov"),
        (with_render(spp=True), "render.spp"),
        (with_render(seed=True), "render.seed"),
        (with_render(max_depth=True), "render.max_depth"),
        (with_transform(scale=True), "objects[0].transform.scale"),
        (with_transform(scale=[1, True, 1]), "objects[0].transform.scale[1]"),
        (scene_dict(lights=[{"type": "point", "position": [0, 0, True]}]), "lights[0].position"),
    ],
)
def test_booleans_are_not_numbers(scene, key):
    refused(scene, key, "True", "valid")


def test_integers_are_still_accepted_for_floats():
    scene = with_camera(fov=40, origin=[3, 2, 4])
    scene["render"]["spp"] = 64
    cfg = parse_config(yaml.safe_dump(scene))
    assert cfg.scene.camera.fov == 40.0 and cfg.scene.camera.origin == (3.0, 2.0, 4.0)
    assert cfg.scene.render.spp == 64
    refused(with_camera(width=64.0), "camera.width", "integer")  # a float is not a width


def test_seed_is_a_uint32():
    assert parse_config(yaml.safe_dump(with_render(seed=2**32 - 1))).scene.render.seed == 2**32 - 1
    refused(with_render(seed=2**32), "render.seed", "4294967296", str(2**32 - 1))


def test_max_depth_has_a_documented_maximum():
    top = config_mod.MAX_DEPTH
    assert parse_config(yaml.safe_dump(with_render(max_depth=top))).scene.render.max_depth == top
    refused(with_render(max_depth=top + 1), "render.max_depth", f"1 to {top}")
    refused(with_render(max_depth=2**31), "render.max_depth", "2147483648")


@pytest.mark.parametrize(
    "scene, key",
    [
        (with_camera(origin=[1e308, 0.0, 0.0]), "camera.origin[0]"),
        (with_camera(target=[-1e308, 0.0, 0.0]), "camera.target[0]"),
        (with_transform(translate=[1e308, 0, 0]), "objects[0].transform.translate[0]"),
        (scene_dict(lights=[{"type": "point", "position": [0, 3e38, 0]}]), "lights[0].position"),
    ],
)
def test_coordinates_beyond_float32_are_refused(scene, key):
    refused(scene, key, "float32", "1e18")


def test_view_distance_keeps_clip_planes_finite():
    refused(with_camera(origin=[1e13, 0.0, 0.0]), "camera.target", "view distance", "1e12")
    refused(with_camera(origin=[1e-13, 0.0, 0.0]), "camera.target", "view distance")
    # origin and target differ in float64 but are one point in float32
    refused(
        with_camera(origin=[1e17, 0.0, 0.0], target=[1e17 + 1e5, 0.0, 0.0]),
        "camera.target",
        "float32 rounding",
    )
    for origin in ([1e12 / 1.01, 0.0, 0.0], [1.01e-12, 0.0, 0.0]):  # the extremes accepted
        cam = parse_config(yaml.safe_dump(with_camera(origin=origin))).scene.camera
        near, far = (np.float32(x) for x in cam.clip_planes())
        assert np.isfinite(near * far) and near > 0 and np.isfinite(far)


def test_directions_too_short_for_float32_are_refused():
    refused(with_camera(up=[0.0, 1e-30, 0.0]), "camera.up", "float32")
    light = {"type": "directional", "direction": [1e-30, 0.0, 0.0]}
    refused(scene_dict(lights=[light]), "lights[0].direction", "float32")


def test_light_values_overflowing_float32_are_refused():
    light = {"type": "point", "position": [1.0, 2.0, 3.0], "intensity": [1e39, 1.0, 1.0]}
    refused(scene_dict(lights=[light]), "lights[0].intensity[0]", "float32")
    light["intensity"] = [1e30, 1.0, 1.0]
    assert parse_config(yaml.safe_dump(scene_dict(lights=[light]))).scene.lights[0].intensity[0]


def test_two_constant_lights_become_one_with_a_note():
    lights = [
        {"type": "constant", "radiance": [0.1, 0.2, 0.3]},
        {"type": "point", "position": [1.0, 2.0, 3.0]},
        {"type": "constant", "radiance": [1.0, 1.0, 1.0]},
    ]
    cfg = parse_config(yaml.safe_dump(scene_dict(lights=lights)), "two.yaml")
    types = [light.type for light in cfg.scene.lights]
    assert types == ["constant", "point"]
    assert np.allclose(cfg.scene.lights[0].radiance, (1.1, 1.2, 1.3))
    assert len(cfg.notes) == 1 and "lights[0], lights[2]" in cfg.notes[0]
    one = parse_config(yaml.safe_dump(scene_dict(lights=lights[:2])))
    assert one.notes == []


# -------------------------------------------------------------------------- names


def test_name_fits_every_output_file_name():
    top = config_mod.MAX_NAME_LENGTH
    name = "n" * top
    assert parse_config(yaml.safe_dump(scene_dict(name=name))).scene.name == name
    longest = max(config_mod.MODES, key=len)
    assert len(f"{name}.validate.{longest}.png".encode()) <= 255
    assert len(f".{name}.validate.{longest}.abcdefgh.png.tmp".encode()) <= 255
    message = refused(scene_dict(name="n" * 250), "name", f"at most {top}", "255")
    assert "..." in message  # the 250-character value is cut


@pytest.mark.parametrize("name", [".", "..", ".hidden", "...."])
def test_names_starting_with_a_dot_are_refused(name):
    refused(scene_dict(name=name), "name", "'.'")


# -------------------------------------------------------------------- scene files


def test_fifo_scene_file_is_refused_without_waiting(tmp_path):
    fifo = tmp_path / "scene.yaml"
    os.mkfifo(fifo)
    proc = subprocess.run(
        [*CLI, "render", str(fifo), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert "FIFO" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()


def test_device_and_oversized_scene_files_are_refused(tmp_path):
    with pytest.raises(UserError, match="character device"):
        load_config("/dev/zero")
    link = tmp_path / "zero.yaml"
    link.symlink_to("/dev/zero")
    with pytest.raises(UserError, match="character device"):
        load_config(link)
    big = tmp_path / "big.yaml"
    big.write_text("# " + "x" * config_mod.MAX_SCENE_BYTES + "\n")
    with pytest.raises(UserError, match="larger than 1024 KiB"):
        load_config(big)
    with pytest.raises(UserError, match="is a directory"):
        load_config(tmp_path)


def test_deep_nesting_is_refused():
    refused("objects: " + "[" * 10_000 + "]" * 10_000, "nests more than 32")
    depth = config_mod.MAX_NESTING
    # at the limit the structure is read, and the schema complains instead
    message = refused("objects: " + "[" * (depth - 1) + "]" * (depth - 1), "objects[0]")
    assert "nests" not in message


def test_alias_bomb_is_refused_quickly():
    bomb = "objects:\n  - mesh: cube\n    albedo: &a0 [x, x, x, x, x, x, x, x, x, x]\n"
    bomb += "    normal_map: &a1 [" + ", ".join(["*a0"] * 10) + "]\n"
    for i in range(2, 9):
        bomb += f"    k{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]\n"
    refused(bomb, "aliases", str(config_mod.MAX_ALIAS_NODES))


def test_ordinary_aliases_still_work():
    text = (
        "objects:\n  - &obj {mesh: cube, albedo: [0.5, 0.5, 0.5]}\n  - *obj\n"
        "lights:\n  - {type: point, position: &p [1.0, 2.0, 3.0]}\n"
        "  - {type: point, position: *p}\n"
    )
    cfg = parse_config(text)
    assert len(cfg.scene.objects) == 2 and cfg.scene.lights[1].position == (1.0, 2.0, 3.0)


def test_quoted_values_are_cut_to_a_readable_length():
    message = refused(scene_dict(name="é" * 100_000), "name", "...")
    assert len(message) < 400
    message = refused(scene_dict(**{"k" * 100_000: 1}), "unknown key", "...")
    assert len(message) < 400
    scene = scene_dict()
    scene["objects"][0]["albedo"] = list(range(100_000))
    assert len(refused(scene, "objects[0].albedo")) < 400


def test_odd_yaml_values_are_sentences():
    refused("render: {seed: " + "1" * 5000 + "}\nobjects: [{}]\n", "YAML error")
    refused("? [a, b]\n: 1\nobjects: [{}]\n", "not a name")


def test_special_files_as_mesh_say_what_they_are(tmp_path):
    os.mkfifo(tmp_path / "pipe.obj")
    (tmp_path / "folder.obj").mkdir()
    for name, kind in (("pipe.obj", "FIFO"), ("folder.obj", "directory")):
        scene = scene_dict()
        scene["objects"][0]["mesh"] = name
        refused(scene, "objects[0].mesh", kind, path=str(tmp_path / "scene.yaml"))


# ------------------------------------------------------------------------ glTF files

TRIANGLE = struct.pack("<9f", 0, 0, 0, 1, 0, 0, 0, 1, 0)


def gltf_doc(uri: str = "tri.bin", **accessor) -> dict:
    acc = {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"}
    acc.update(accessor)
    return {
        "asset": {"version": "2.0"},
        "buffers": [{"uri": uri, "byteLength": len(TRIANGLE)}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": len(TRIANGLE)}],
        "accessors": [acc],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "nodes": [{"mesh": 0}],
        "scenes": [{"nodes": [0]}],
    }


def write_gltf(folder: Path, doc: dict, binary: bytes = TRIANGLE) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "tri.bin").write_bytes(binary)
    path = folder / "asset.gltf"
    path.write_text(json.dumps(doc))  # writes Infinity and NaN as JSON extensions
    return path


def mesh_error(path: Path, *words) -> str:
    with pytest.raises(UserError) as info:
        load_mesh_file(path, "s.yaml: objects[0].mesh", need_uvs=False)
    message = str(info.value)
    assert message.startswith("s.yaml: objects[0].mesh") and "\n" not in message
    for word in words:
        assert word in message, (word, message)
    assert len(message) < 700, message
    return message


def test_gltf_reference_triangle_loads(tmp_path):
    mesh = load_mesh_file(write_gltf(tmp_path, gltf_doc()), "x", need_uvs=False).mesh
    assert mesh.positions.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0]]


@pytest.mark.parametrize(
    "uri, words",
    [
        ("../../../../etc/passwd", ["outside the asset's folder"]),
        ("%2e%2e/%2e%2e/secret.bin", ["outside the asset's folder"]),
        ("/etc/passwd", ["absolute path"]),
        ("file:///etc/passwd", ["scheme 'file:'"]),
        ("http://example.com/tri.bin", ["scheme 'http:'"]),
    ],
)
def test_gltf_buffer_uris_stay_in_the_asset_folder(tmp_path, uri, words):
    (tmp_path / "secret.bin").write_bytes(TRIANGLE)  # readable, outside the asset's folder
    mesh_error(write_gltf(tmp_path / "a" / "b", gltf_doc(uri)), "buffers[0].uri", *words)


def test_gltf_symlink_out_of_the_folder_is_refused_unless_allowed(tmp_path, monkeypatch):
    (tmp_path / "secret.bin").write_bytes(TRIANGLE)
    path = write_gltf(tmp_path / "asset", gltf_doc("link.bin"))
    (tmp_path / "asset" / "link.bin").symlink_to(tmp_path / "secret.bin")
    mesh_error(path, "outside the asset's folder", "NMCOMPARE_ALLOW_OUTSIDE_URIS")
    path = write_gltf(tmp_path / "asset", gltf_doc("../secret.bin"))
    monkeypatch.setenv("NMCOMPARE_ALLOW_OUTSIDE_URIS", "1")
    assert len(load_mesh_file(path, "x", need_uvs=False).mesh.positions) == 3


def test_gltf_buffer_that_is_a_fifo_is_refused(tmp_path):
    os.mkfifo(tmp_path / "pipe.bin")
    mesh_error(write_gltf(tmp_path, gltf_doc("pipe.bin")), "FIFO")


@pytest.mark.parametrize("value", [float("inf"), float("nan"), -1, 1.5, 3.0, 2**70, "3", True])
@pytest.mark.parametrize("key", ["count", "byteOffset"])
def test_gltf_accessor_numbers_must_be_integers(tmp_path, key, value):
    mesh_error(write_gltf(tmp_path, gltf_doc(**{key: value})), "accessors[0]", key)


@pytest.mark.parametrize("value", [float("inf"), float("nan"), -12, 36.5, 2**70, "36", False])
@pytest.mark.parametrize("where", ["buffers", "bufferViews"])
def test_gltf_byte_lengths_must_be_integers(tmp_path, where, value):
    doc = gltf_doc()
    doc[where][0]["byteLength"] = value
    mesh_error(write_gltf(tmp_path, doc), "byteLength")


@pytest.mark.parametrize("value", [float("inf"), -12, 12.0, 2**70])
def test_gltf_byte_stride_must_be_an_integer(tmp_path, value):
    doc = gltf_doc()
    doc["bufferViews"][0]["byteStride"] = value
    mesh_error(write_gltf(tmp_path, doc), "byteStride")


def test_gltf_negative_indices_do_not_wrap_around(tmp_path):
    doc = gltf_doc()
    doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = -1
    mesh_error(write_gltf(tmp_path, doc), "-1")
    doc = gltf_doc()
    doc["nodes"][0]["mesh"] = -1
    mesh_error(write_gltf(tmp_path, doc), "-1")


def test_gltf_accessor_without_data_cannot_ask_for_gigabytes(tmp_path):
    doc = gltf_doc(count=1 << 20)
    del doc["accessors"][0]["bufferView"]
    mesh_error(write_gltf(tmp_path, doc), "no bufferView")


def test_gltf_node_tree_cannot_multiply_exponentially(tmp_path):
    doc = gltf_doc()
    doc["nodes"] = [{"children": [i + 1, i + 1]} for i in range(20)] + [{"mesh": 0}]
    mesh_error(write_gltf(tmp_path, doc), "nodes[0].children lists nodes[1] twice")
    doc["nodes"] = [{"children": list(range(1, 65538))}] + [{"mesh": 0}] * 65537
    mesh_error(write_gltf(tmp_path, doc), "places meshes more than 65536 times")


def test_glb_with_infinite_count_is_a_sentence(tmp_path):
    doc = gltf_doc(count=float("inf"))
    doc["buffers"][0].pop("uri")
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js
    body += struct.pack("<II", len(TRIANGLE), 0x004E4942) + TRIANGLE
    path = tmp_path / "tri.glb"
    path.write_bytes(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)
    mesh_error(path, "count", "inf")


def test_gltf_data_uri_still_works(tmp_path):
    uri = "data:application/octet-stream;base64," + base64.b64encode(TRIANGLE).decode()
    mesh = load_mesh_file(write_gltf(tmp_path, gltf_doc(uri)), "x", need_uvs=False).mesh
    assert mesh.positions[1].tolist() == [1, 0, 0]


# ------------------------------------------------------------------- PLY and OBJ files


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
@pytest.mark.parametrize("count", ["99999999999", "-5", "1e3", "99999999999999999999999"])
def test_ply_counts_are_checked_against_the_file_size(tmp_path, fmt, count):
    path = tmp_path / "m.ply"
    header = f"ply\nformat {fmt} 1.0\nelement vertex {count}\nproperty float x\n"
    header += "property float y\nproperty float z\nelement face 1\n"
    header += "property list uchar int vertex_indices\nend_header\n"
    path.write_bytes(header.encode() + b"0 0 0\n" * 3)
    mesh_error(path, "element 'vertex' has count", "whole number")


def test_obj_long_bad_line_is_cut(tmp_path):
    path = tmp_path / "m.obj"
    path.write_text("v 0 0 " + "x" * 100_000 + "\n")
    assert "..." in mesh_error(path, "line 1")


def test_obj_mtllib_is_not_followed(tmp_path):
    path = tmp_path / "m.obj"
    path.write_text("mtllib ../../../../etc/passwd\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert len(load_mesh_file(path, "x", need_uvs=False).mesh.faces) == 1


# ------------------------------------------------------------------------ transforms


@pytest.mark.parametrize(
    "transform, words",
    [
        ({"scale": -1e308}, ["coordinates beyond"]),
        ({"scale": 1e30}, ["coordinates beyond"]),
        ({"scale": [1.0, 1e-320, 1.0]}, ["normals", "NaN or infinite"]),
        ({"scale": 1e-300}, ["collapses"]),
        ({"translate": [9.5e17, 0, 0], "scale": 1e17}, ["coordinates beyond"]),
    ],
)
def test_overflowing_transform_names_the_key(transform, words):
    cfg = parse_config(yaml.safe_dump(with_transform(**transform)), "t.yaml")
    with pytest.raises(UserError) as info:
        prepare_objects(cfg)
    message = str(info.value)
    assert "objects[0].transform" in message and "float" in message
    for word in words:
        assert word in message, message


def test_large_but_representable_transform_renders_finite_data():
    cfg = parse_config(yaml.safe_dump(with_transform(scale=1e17)))
    (obj,) = prepare_objects(cfg)
    assert np.isfinite(obj.mesh.positions.astype(np.float32)).all()
    assert np.isfinite(obj.tangents).all() and np.abs(obj.mesh.positions).max() == 1e17


# ------------------------------------------------------------------------- the CLI


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda s: s["camera"].update(width=True), ["camera.width", "True"]),
        (lambda s: s["render"].update(seed=2**32), ["render.seed", "4294967296"]),
        (lambda s: s.update(name=".."), ["name", "'..'"]),
        (lambda s: s["camera"].update(target=[-1e308, 0, 0]), ["camera.target[0]", "float32"]),
        (lambda s: s["objects"][0].update(transform={"scale": -1e308}), ["objects[0].transform"]),
    ],
)
def test_cli_refuses_with_one_sentence(tmp_path, change, words):
    scene = scene_dict()
    change(scene)
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(scene))
    out = tmp_path / "out"
    proc = subprocess.run(
        [*CLI, "render", str(path), "--out", str(out)], capture_output=True, text=True
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("nmcompare: error: "), proc.stderr
    assert str(path) in lines[0] and "Traceback" not in proc.stderr
    for word in words:
        assert word in lines[0], (word, lines[0])
    assert not out.exists()


def test_cli_renders_two_constant_lights_as_one(tmp_path):
    scene = scene_dict(
        lights=[{"type": "constant", "radiance": [0.2] * 3}, {"type": "constant"}],
        modes=["flat"],
    )
    scene["camera"].update(width=8, height=8)
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(scene))
    proc = subprocess.run(
        [*CLI, "render", str(path), "--out", str(tmp_path / "out"), "--spp", "1"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    assert "note:" in proc.stderr and "lights[0], lights[1]" in proc.stderr
    assert (tmp_path / "out" / "test.exr").is_file()


# ------------------------------------- classes the fuzzer's long run found after the fixes

PNG16_BAD_IDAT = (
    "iVBORw0KGgoAAAANSUhEUgAAAAgAAAAIEAIAAAAb/fWfAAAA2ElEQVR4nBXQsckDMQyG4XRZxJ3La7PHDXLgwhiD"
    "MS4Myh6ZIAukVenuIHOk+u9/v+YpJH0g6XZsx/b3TuexXffc8VEj7m3JUVSZQV1zTd6OLZ3XPZ24547PGvHVlhxF"
    "lRnUNdckgdyvRzrxmTt+asRvW3IUVWZQ11yTBGq89nTiK3f81oi/tuQoqsygrrkmCbSlABJAAkhAjqLKDOqaa5LA"
    "KFoJWQlZCVlJjqLKDOqaa5LADDoaORo5GjlajqLKDOqaa5KAud5qrrcib0XeKkdRZQYAAID/Dx/Z38XzFxkvAAAA"
    "AElFTkSuQmCC"
)


def test_a_denormal_field_of_view_is_refused():
    """1e-320 passes `> 0` in float64 but is 0 in Mitsuba's float32."""
    refused(with_camera(fov=1e-320), "camera.fov", "0.000001")


def test_a_constant_albedo_above_one_is_refused():
    scene = scene_dict()
    scene["objects"][0]["albedo"] = [0.6, 16384, 0.4]
    refused(scene, "objects[0].albedo[1]", "less than or equal to 1")


def test_an_exr_albedo_outside_zero_one_is_refused(tmp_path):
    import OpenEXR

    from nmcompare.io.textures import load_albedo

    pixels = np.full((4, 4), 0.5, np.float32)
    channels = {"R": pixels, "G": pixels * 3.0, "B": pixels}  # G = 1.5
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, channels) as file:
        file.write(str(tmp_path / "albedo.exr"))
    with pytest.raises(UserError) as info:
        load_albedo("albedo.exr", tmp_path / "albedo.exr", "s.yaml: objects[0].albedo")
    assert "outside [0, 1]" in str(info.value) and "1.5" in str(info.value)


def test_obj_uvs_that_overflow_float32_are_refused(tmp_path, write_scene):
    """A finite 1e308 UV is infinite in float32: one sentence, never a NaN in an image."""
    (tmp_path / "m.obj").write_text(
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1e308 0\nvt 0 1\nvn 0 0 1\nf 1/1/1 2/2/1 3/3/1\n"
    )
    scene = scene_dict(objects=[{"mesh": "m.obj", "normal_map": [0.5, 0.5, 1.0]}])
    config = load_config(write_scene(scene))
    with pytest.raises(UserError) as info:
        prepare_objects(config)
    assert "objects[0].mesh" in str(info.value) and "UV" in str(info.value)


def test_libpng_warnings_stay_out_of_the_one_sentence(tmp_path):
    """The fuzzer's 16-bit PNG (8x8, one float32 written over its IDAT data): libpng warns
    through Mitsuba's logger (on stdout) before it fails; the CLI prints only its sentence."""
    path = tmp_path / "n.png"
    path.write_bytes(base64.b64decode(PNG16_BAD_IDAT))
    scene = scene_dict(objects=[{"mesh": "cube", "normal_map": "n.png"}])
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(scene))
    proc = subprocess.run(
        [*CLI, "render", str(tmp_path / "s.yaml"), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("nmcompare: error:"), proc.stderr
    assert "libpng" in lines[0] and "libpng" not in proc.stdout, proc.stdout  # the log: stdout
    assert not (tmp_path / "out").exists()
