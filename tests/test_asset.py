"""One mesh file with no scene file: materials, camera: auto, views, coverage, the CLI."""

from __future__ import annotations

import base64
import io
import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from nmcompare.assets.asset import AssetOptions, check_asset, config_for_asset, validate_asset
from nmcompare.cli import main
from nmcompare.core.backend import load_mitsuba
from nmcompare.core.errors import UserError
from nmcompare.data import ROOT as DATA
from nmcompare.scene.framing import MARGIN, half_fov
from nmcompare.scene.prepare import prepare_objects

MESHES = DATA / "meshes"
TINY = AssetOptions(size=24, views=1)


# ------------------------------------------------------------------------------ writers


def png(pixels: np.ndarray) -> bytes:
    out = io.BytesIO()
    Image.fromarray(pixels.astype(np.uint8)).save(out, "PNG")
    return out.getvalue()


def srgb_decode(code: np.ndarray) -> np.ndarray:
    v = code / 255.0
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def albedo_codes(seed=0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (8, 8, 3))


def normal_codes(seed=1) -> np.ndarray:
    """Tilted normals (x, y up to 0.6), each texel different, encoded as 8-bit codes."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.6, 0.6, (8, 8, 2))
    n = np.concatenate([xy, np.sqrt(1 - (xy**2).sum(-1, keepdims=True))], -1)
    return np.round((n * 0.5 + 0.5) * 255)


def face(centre, t, b, uv_mirrored=False):
    """A quad with outward normal cross(t, b); UVs [0, 1]^2, u along t (mirrored: -t)."""
    c, t, b = (np.asarray(x, float) for x in (centre, t, b))
    p = np.array([c - t - b, c + t - b, c + t + b, c - t + b])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    if uv_mirrored:
        uv[:, 0] = 1 - uv[:, 0]
    n = np.cross(t, b)
    return p, np.tile(n / np.linalg.norm(n), (4, 1)), uv, np.array([[0, 1, 2], [0, 2, 3]])


def box(size=1.0, centre=(0, 0, 0)):
    """A closed box of 6 separate faces (6 UV islands), outward normals."""
    s, c = size, np.asarray(centre, float)
    axes = np.eye(3) * s
    quads = []
    for k in range(3):
        n, t = axes[k], axes[(k + 1) % 3]
        b = np.cross(n, t) / s
        quads.append(face(c + n, t, b))
        quads.append(face(c - n, t, -b))
    return merge(quads)


def merge(quads):
    pos, nrm, uv, faces, off = [], [], [], [], 0
    for p, n, u, f in quads:
        pos.append(p), nrm.append(n), uv.append(u), faces.append(f + off)
        off += len(p)
    return np.concatenate(pos), np.concatenate(nrm), np.concatenate(uv), np.concatenate(faces)


def write_gltf(path: Path, prims, materials, images, image_mode="view"):
    """A .gltf or .glb: prims are (positions, normals, uvs (OpenGL), faces, material) and
    optional tangents; images are PNG bytes stored as files, data: URIs or bufferViews."""
    blob = bytearray()
    views, accessors = [], []

    def add(data: bytes, **extra) -> int:
        while len(blob) % 4:
            blob.append(0)
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data), **extra})
        blob.extend(data)
        return len(views) - 1

    def accessor(a: np.ndarray, kind: str, ctype=5126) -> int:
        dtype = np.float32 if ctype == 5126 else np.uint32
        view = add(np.ascontiguousarray(a, dtype).tobytes())
        acc = {"bufferView": view, "componentType": ctype, "count": len(a), "type": kind}
        if kind == "VEC3" and ctype == 5126:
            acc.update(min=a.min(0).tolist(), max=a.max(0).tolist())
        accessors.append(acc)
        return len(accessors) - 1

    gl_prims = []
    for prim in prims:
        p, n, uv, f, material, *tangents = prim
        attrs = {"POSITION": accessor(p, "VEC3"), "NORMAL": accessor(n, "VEC3")}
        if uv is not None:  # None: a primitive without UVs
            uv = uv.copy()
            uv[:, 1] = 1 - uv[:, 1]  # glTF's top-left origin
            attrs["TEXCOORD_0"] = accessor(uv, "VEC2")
        if tangents:
            attrs["TANGENT"] = accessor(tangents[0], "VEC4")
        entry = {"attributes": attrs, "indices": accessor(f.reshape(-1), "SCALAR", 5125)}
        if material is not None:
            entry["material"] = material
        gl_prims.append(entry)
    gl_images = []
    for i, data in enumerate(images):
        if image_mode == "file":
            (path.parent / f"image{i}.png").write_bytes(data)
            gl_images.append({"uri": f"image{i}.png"})
        elif image_mode == "data":
            gl_images.append({"uri": "data:image/png;base64," + base64.b64encode(data).decode()})
        else:
            gl_images.append({"bufferView": add(data), "mimeType": "image/png"})
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": gl_prims}],
        "materials": materials,
        "textures": [{"source": i} for i in range(len(images))],
        "images": gl_images,
        "accessors": accessors,
        "bufferViews": views,
    }
    if path.suffix == ".glb":
        doc["buffers"] = [{"byteLength": len(blob)}]
        js = json.dumps(doc).encode()
        js += b" " * (-len(js) % 4)
        blob += b"\0" * (-len(blob) % 4)
        body = struct.pack("<II", len(js), 0x4E4F534A) + js
        body += struct.pack("<II", len(blob), 0x004E4942) + bytes(blob)
        path.write_bytes(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)
    else:
        uri = "data:application/octet-stream;base64," + base64.b64encode(bytes(blob)).decode()
        doc["buffers"] = [{"byteLength": len(blob), "uri": uri}]
        path.write_text(json.dumps(doc))
    return path


def material(name, base=None, factor=(1, 1, 1, 1), normal=None, scale=None):
    m = {"name": name, "pbrMetallicRoughness": {"baseColorFactor": list(factor)}}
    if base is not None:
        m["pbrMetallicRoughness"]["baseColorTexture"] = {"index": base}
    if normal is not None:
        m["normalTexture"] = {"index": normal, **({"scale": scale} if scale is not None else {})}
    return m


def quad_prim(material_index, x=0.0):
    p, n, uv, f = face((x, 0, 0), (1, 0, 0), (0, 1, 0))
    return p, n, uv, f, material_index


def write_obj(path: Path, quads, mtl: str, names):
    """An OBJ of quads (one `usemtl` per quad, from `names`) with its .mtl."""
    lines = [f"mtllib {path.stem}.mtl"]
    base = 0
    for (p, _, uv, f), name in zip(quads, names, strict=True):
        lines.append(f"usemtl {name}")
        lines += [f"v {a} {b} {c}" for a, b, c in p]
        lines += [f"vt {u} {v}" for u, v in uv]
        lines += [f"f {' '.join(f'{base + i + 1}/{base + i + 1}' for i in tri)}" for tri in f]
        base += len(p)
    path.write_text("\n".join(lines) + "\n")
    (path.parent / f"{path.stem}.mtl").write_text(mtl)
    return path


# ---------------------------------------------------------------------------- materials


def check_texels(obj, factor, scale):
    """The loaded albedo is the file's (linearised) times the factor; the normal map's
    decoded x and y are the file's times `scale`, z untouched: the stored texels are not
    renormalised (the shaders renormalise after decoding, as glTF defines)."""
    expect = srgb_decode(albedo_codes()) * np.asarray(factor)
    np.testing.assert_allclose(obj.albedo, expect, rtol=1e-5, atol=1e-6)
    file = normal_codes() / 255.0 * 2 - 1
    got = obj.normal_map.astype(np.float64) * 2 - 1
    np.testing.assert_allclose(got[..., :2], file[..., :2] * scale, atol=1e-5)
    np.testing.assert_allclose(got[..., 2], file[..., 2], atol=1e-5)


@pytest.mark.parametrize(
    ("suffix", "image_mode"), [(".glb", "view"), (".gltf", "data"), (".gltf", "file")]
)
def test_gltf_material_factor_and_normal_scale(tmp_path, suffix, image_mode):
    factor = (0.5, 0.8, 0.25)
    path = write_gltf(
        tmp_path / f"model{suffix}",
        [quad_prim(0)],
        [material("brick", base=0, factor=(*factor, 1.0), normal=1, scale=0.5)],
        [png(albedo_codes()), png(normal_codes())],
        image_mode,
    )
    config = config_for_asset(path, TINY)
    obj = config.scene.objects[0]
    assert (obj.normal_scale, obj.normal_convention, obj.tangents) == (0.5, "opengl", "mikktspace")
    check_texels(prepare_objects(config)[0], factor, 0.5)


@pytest.mark.parametrize("key", ["norm", "map_Bump -bm 0.5", "map_bump -bm 0.5", "NORM"])
def test_obj_mtl_kd_times_map_and_normal_scale(tmp_path, key):
    (tmp_path / "albedo.png").write_bytes(png(albedo_codes()))
    (tmp_path / "normal.png").write_bytes(png(normal_codes()))
    scale = 0.5 if "-bm" in key else 1.0
    mtl = f"newmtl brick\nKd 0.5 0.8 0.25\nmap_Kd albedo.png\n{key} normal.png\n"
    path = write_obj(
        tmp_path / "model.obj", [face((0, 0, 0), (1, 0, 0), (0, 1, 0))], mtl, ["brick"]
    )
    objects = prepare_objects(config_for_asset(path, TINY))
    check_texels(objects[0], (0.5, 0.8, 0.25), scale)
    directx = config_for_asset(path, AssetOptions(normal_convention="directx"))
    assert directx.scene.objects[0].normal_convention == "directx"
    flipped = prepare_objects(directx)[0].normal_map
    np.testing.assert_allclose(flipped[..., 1], 1 - objects[0].normal_map[..., 1], atol=1e-6)


def test_image_outside_the_asset_folder_is_refused(tmp_path):
    (tmp_path / "outside.png").write_bytes(png(albedo_codes()))
    folder = tmp_path / "asset"
    folder.mkdir()
    path = write_gltf(folder / "m.gltf", [quad_prim(0)], [material("a", base=0)], [b""], "file")
    doc = json.loads(path.read_text())
    doc["images"][0]["uri"] = "../outside.png"
    path.write_text(json.dumps(doc))
    with pytest.raises(UserError, match="outside the asset's folder"):
        prepare_objects(config_for_asset(path, TINY))


@pytest.mark.parametrize(
    ("uri", "match"),
    [
        ("data:image/png,AAAA", r"images\[0\] has a data: URI that is not base64"),
        ("data:image/png;base64,@@@@", r"images\[0\] has a bad base64 data: URI"),
    ],
)
def test_image_data_uri_errors_name_the_image(tmp_path, uri, match):
    path = write_gltf(tmp_path / "m.gltf", [quad_prim(0)], [material("a", base=0)], [b""], "data")
    doc = json.loads(path.read_text())
    doc["images"][0]["uri"] = uri
    path.write_text(json.dumps(doc))
    with pytest.raises(UserError, match=match):
        prepare_objects(config_for_asset(path, TINY))


def test_a_primitive_without_triangles_is_one_sentence(tmp_path):
    """Two indices in a TRIANGLES primitive (exporters write such strays): refused, naming
    the part, not a traceback from framing an empty part."""
    p, n, uv, _, _ = quad_prim(0)
    stray = (p, n, uv, np.array([0, 1]), 0)
    path = write_gltf(tmp_path / "m.gltf", [quad_prim(0), stray], [material("a")], [])
    with pytest.raises(UserError, match=r"part 1 \(.*\) has no triangles"):
        prepare_objects(config_for_asset(path, TINY))


def test_each_primitive_keeps_its_maps_and_a_primitive_without_one_is_not_checked(tmp_path):
    red, green = np.zeros((8, 8, 3)), np.zeros((8, 8, 3))
    red[..., 0], green[..., 1] = 255, 255
    path = write_gltf(
        tmp_path / "two.glb",
        [quad_prim(0), quad_prim(1, x=3.0)],
        [material("red", base=0, normal=2), material("green", base=1)],
        [png(red), png(green), png(normal_codes())],
    )
    objects = prepare_objects(config_for_asset(path, TINY))
    assert objects[0].albedo[..., 0].min() == 1 and objects[0].albedo[..., 1].max() == 0
    assert objects[1].albedo[..., 1].min() == 1 and objects[1].albedo[..., 0].max() == 0
    assert objects[0].normal_map is not None and objects[1].normal_map is None
    row = validate_asset(path, tmp_path / "out", TINY)
    assert row["primitives"] == 2 and row["not_checked"] == ["meshes[0].primitives[1]"]
    saved = json.loads((tmp_path / "out" / "two.glb.asset.json").read_text())
    islands = saved["views"]["islands"]
    assert {r["material"] for r in islands if r["status"] == "no normal map"} == {"green"}
    checked = {c["part"] for c in saved["checks"] if c["status"] != "not applicable"}
    assert checked == {"meshes[0].primitives[0]"}  # green (no normal map): nothing to check


def test_tangents_supplied_when_the_file_has_them_and_the_flag_overrides(tmp_path):
    p, n, uv, f, m = quad_prim(0)
    tangents = np.tile([1.0, 0, 0, 1], (4, 1))
    mats, imgs = [material("a", normal=0)], [png(normal_codes())]
    with_t = write_gltf(tmp_path / "t.glb", [(p, n, uv, f, m, tangents)], mats, imgs)
    without = write_gltf(tmp_path / "n.glb", [(p, n, uv, f, m)], mats, imgs)
    assert config_for_asset(with_t).scene.objects[0].tangents == "supplied"
    assert config_for_asset(without).scene.objects[0].tangents == "mikktspace"
    forced = config_for_asset(with_t, AssetOptions(tangents="vertex"))
    assert forced.scene.objects[0].tangents == "vertex"
    with pytest.raises(UserError, match="TANGENT"):
        prepare_objects(config_for_asset(without, AssetOptions(tangents="supplied")))


def test_each_part_gets_its_own_tangents_in_a_file_that_mixes_them(tmp_path):
    """A glTF whose first primitive carries TANGENT and whose second does not: the first is
    checked against its TANGENT (handedness applies, and catches its negated w), the second
    against MikkTSpace; neither loses what it has to the other."""
    p, n, uv, f, m = quad_prim(0)
    q = quad_prim(0, x=3.0)
    bad = np.tile([1.0, 0, 0, -1.0], (4, 1))  # w negated: contradicts the UV winding
    path = write_gltf(
        tmp_path / "mixed.glb", [(p, n, uv, f, m, bad), q], [material("a", normal=0)],
        [png(normal_codes())],
    )  # fmt: skip
    config = config_for_asset(path)
    assert [o.tangents for o in config.scene.objects] == ["supplied", "mikktspace"]
    objects = prepare_objects(config)
    assert objects[0].tangents[:, 3].tolist() == [-1.0] * len(objects[0].tangents)
    row, detail = check_asset(path, AssetOptions(views=0))
    statuses = {(c["name"], c["part"]): c["status"] for c in detail["checks"]}
    assert statuses[("handedness", "meshes[0].primitives[0]")] == "fail"
    assert statuses[("handedness", "meshes[0].primitives[1]")] == "not applicable"
    assert row["verdict"] == "wrong" and [x["check"] for x in row["failed"]] == ["handedness"]


def test_a_part_without_uvs_that_needs_none_does_not_refuse_the_file(tmp_path):
    """A textured primitive beside an untextured one without TEXCOORD_0 (as
    TextureTransformMultiTest has): the file reads, the untextured part renders flat."""
    p, n, uv, f, m = quad_prim(0)
    q, qn, _, qf, _ = quad_prim(1, x=3.0)
    path = write_gltf(
        tmp_path / "bare.glb", [(p, n, uv, f, m), (q, qn, None, qf, None)],
        [material("a", normal=0)], [png(normal_codes())],
    )  # fmt: skip
    objects = prepare_objects(config_for_asset(path))
    assert objects[0].normal_map is not None and objects[1].normal_map is None
    assert np.all(objects[1].mesh.uvs == 0)


# ------------------------------------------------------------------------------- camera


def sphere_obj(path: Path, rings=32, segments=64) -> Path:
    th = np.linspace(0, np.pi, rings + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    t, p = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], -1).reshape(-1, 3)
    v = np.concatenate([[[0, 1, 0]], v, [[0, -1, 0]]])
    idx = 1 + np.arange(len(th) * segments).reshape(len(th), segments)
    nxt = np.roll(idx, -1, axis=1)
    faces = [(0, nxt[0, j], idx[0, j]) for j in range(segments)]
    for i in range(len(th) - 1):
        for j in range(segments):
            a, b, c, d = idx[i, j], nxt[i, j], nxt[i + 1, j], idx[i + 1, j]
            faces += [(a, b, c), (a, c, d)]
    faces += [(len(v) - 1, idx[-1, j], nxt[-1, j]) for j in range(segments)]
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in v]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_auto_camera_frames_the_bounding_sphere_at_any_scale(tmp_path, write_scene, scale):
    """In a YAML scene (`camera: {auto: true, view}`): the sphere's silhouette spans
    tan(half / MARGIN) / tan(half) of the image's smaller side, centred."""
    from nmcompare.checks.raster import rasterize
    from nmcompare.checks.validate import raster_inputs
    from nmcompare.scene.config import load_config

    sphere_obj(tmp_path / "sphere.obj")
    offset = [5 * scale, -2 * scale, 1 * scale]
    path = write_scene(
        {
            "camera": {"auto": True, "view": [1.0, 0.5, -2.0], "width": 64, "height": 48},
            "objects": [{"mesh": "sphere.obj", "transform": {"scale": scale, "translate": offset}}],
        }
    )
    config = load_config(path)
    objects = prepare_objects(config)
    cam = config.scene.camera
    view = np.subtract(cam.origin, cam.target)
    np.testing.assert_allclose(cam.target, offset, rtol=1e-9, atol=1e-6 * scale)
    np.testing.assert_allclose(view / np.linalg.norm(view), np.array([1, 0.5, -2]) / 5.25**0.5)
    mask = rasterize(*raster_inputs(config, objects)).mask
    half = half_fov(cam)
    expect = 48 * math.tan(half / MARGIN) / math.tan(half)  # 0.90 of the 48 rows
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    assert abs(len(rows) - expect) <= 1.5 and abs(len(cols) - expect) <= 1.5
    ys, xs = np.nonzero(mask)
    assert abs(ys.mean() - 23.5) < 0.5 and abs(xs.mean() - 31.5) < 0.5


def test_camera_auto_string_in_yaml(write_scene):
    from nmcompare.scene.config import load_config

    config = load_config(write_scene("camera: auto\nobjects:\n  - mesh: cube\n"))
    prepare_objects(config)
    origin = np.array(config.scene.camera.origin)
    distance = math.sqrt(3) / math.sin(half_fov(config.scene.camera) / MARGIN)
    np.testing.assert_allclose(origin, distance * np.array([3, 2.5, 4]) / np.sqrt(31.25))


# ----------------------------------------------------------------------------- coverage


def cube_asset(tmp_path, name="cube.glb", inner=False):
    prims = [(*box(), 0)]
    mats = [material("outer", normal=0)]
    if inner:
        prims.append((*box(0.3, (0.1, 0, 0)), 1))
        mats.append(material("inner", normal=0))
    return write_gltf(tmp_path / name, prims, mats, [png(normal_codes())])


def test_coverage_one_view_sees_three_faces_the_default_views_all_six(tmp_path):
    """The views see what they see; the checks and the compatibility table check every
    triangle whatever the views (and the verdict does not depend on them)."""
    path = cube_asset(tmp_path)
    one, detail = check_asset(path, AssetOptions(size=24, views=1))
    cov = {"triangles_checked": 1.0, "triangles_seen": 0.5, "islands_unseen": 3}
    assert one["coverage"] == cov
    assert one["verdict"] == "right" and one["islands"] == 6, one["failed"]
    views = detail["views"]
    assert sorted(r["area_seen"] for r in views["islands"]) == [0, 0, 0, 1, 1, 1]
    every, detail = check_asset(path, AssetOptions(size=24))
    views = detail["views"]
    assert len(views["views"]) == 14
    cov = {"triangles_checked": 1.0, "triangles_seen": 1.0, "islands_unseen": 0}
    assert every["coverage"] == cov
    assert every["verdict"] == "right", every["failed"]
    # Merged per island, not per view: every compared pixel of every view is in one island.
    views_px = sum(v["compared_px"] for v in views["views"])
    assert sum(r["pixels"] for r in views["islands"]) == views_px
    assert max(r["pixels"] for r in views["islands"]) > max(
        v["compared_px"] for v in views["views"]
    )
    none, detail = check_asset(path, AssetOptions(size=24, views=0))
    assert detail["views"] is None and none["coverage"]["triangles_seen"] is None
    assert none["verdict"] == "right" and none["checks"] == every["checks"]


def placed_cubes(tmp_path, name: str, negate_w: bool = False) -> Path:
    """One cube mesh with its MikkTSpace TANGENT, placed by three nodes (moved, rotated,
    mirrored in x); `negate_w`: every w negated (a file whose tangent signs are all wrong)."""
    from nmcompare.core.tangents import compute_tangents

    p, n, uv, f = box()
    corner = compute_tangents(p, n, uv, f, "mikktspace")  # (F, 3, 4); no corner disagrees
    tangents = np.zeros((len(p), 4))
    tangents[f.reshape(-1)] = corner.reshape(-1, 4)
    if negate_w:
        tangents[:, 3] *= -1
    path = write_gltf(
        tmp_path / name, [(p, n, uv, f, 0, tangents)], [material("cube", normal=0)],
        [png(normal_codes())], image_mode="data",
    )  # fmt: skip
    doc = json.loads(path.read_text())
    doc["scenes"] = [{"nodes": [0]}]
    doc["nodes"] = [
        {"children": [1, 2, 3]},
        {"mesh": 0, "translation": [-3.0, 0.0, 0.0]},
        {"mesh": 0, "translation": [3.0, 0.0, 0.0], "rotation": [0.0, 0.38268, 0.0, 0.92388]},
        {"mesh": 0, "translation": [0.0, 0.0, 3.0], "scale": [-1.0, 1.0, 1.0]},
    ]
    path.write_text(json.dumps(doc))
    return path


def test_placements_of_one_mesh_are_one_part_and_checked_as_such(tmp_path):
    """Three placements of a cube are one part of 36 triangles and 18 islands (its label
    counts them): right as exported, wrong with every TANGENT w negated, on every
    placement, the mirrored one included."""
    row, detail = check_asset(placed_cubes(tmp_path, "placed.gltf"), AssetOptions(views=0))
    assert row["verdict"] == "right", row["failed"]
    assert detail["part_labels"] == ["meshes[0].primitives[0] (3 instances)"]
    assert row["islands"] == 18
    (hand,) = [c for c in detail["checks"] if c["name"] == "handedness"]
    assert hand["status"] == "pass" and sum(r["values"]["checked"] for r in hand["rows"]) == 36
    (tmp_path / "w").mkdir()
    bad, detail = check_asset(
        placed_cubes(tmp_path / "w", "placed.gltf", negate_w=True), AssetOptions(views=0)
    )
    assert bad["verdict"] == "wrong"
    (hand,) = [c for c in detail["checks"] if c["name"] == "handedness"]
    assert hand["status"] == "fail"
    assert sum(r["values"]["contradicting"] for r in hand["rows"]) == 36


def test_island_inside_a_closed_box_is_unseen_but_checked(tmp_path):
    """A self-occluding asset of two parts: no view sees the inner box, yet every one of its
    triangles is checked by the asset checks and sampled by the compatibility table."""
    path = cube_asset(tmp_path, "boxed.glb", inner=True)
    row, detail = check_asset(path, AssetOptions(size=24, views=2))
    inner = [r for r in detail["views"]["islands"] if r["material"] == "inner"]
    outer = [r for r in detail["views"]["islands"] if r["material"] == "outer"]
    assert len(inner) == 6 and {r["status"] for r in inner} == {"unseen"}
    assert {r["pixels"] for r in inner} == {0} and {r["status"] for r in outer} == {"agrees"}
    assert row["coverage"] == {"triangles_checked": 1.0, "triangles_seen": 0.5, "islands_unseen": 6}
    assert row["verdict"] == "right" and row["islands"] == 12
    parts = detail["compatibility"]["parts"]
    assert [p["triangles_sampled"] for p in parts] == [p["triangles"] for p in parts] == [12, 12]
    tbn = detail["compatibility"]["renderers"]["tbn"]["islands"]
    assert len(tbn) == 12 and all(i["samples"] > 0 for i in tbn)
    seams = [c for c in detail["checks"] if c["name"] == "seams"]
    assert {c["part"] for c in seams} == {"meshes[0].primitives[0]", "meshes[0].primitives[1]"}


def test_mirrored_uvs_are_right_and_mitsuba_would_shade_them_off(tmp_path):
    """A correct file with a mirrored island: the asset is right; Mitsuba's frame (no
    handedness) would shade the mirrored island visibly off, which makes the verdict wrong
    only when the user names it (`renderers`)."""
    quads = [face((-1, 0, 0), (1, 0, 0), (0, 1, 0)), face((1, 0, 0), (1, 0, 0), (0, 1, 0), True)]
    p, n, uv, f = merge(quads)
    path = write_gltf(tmp_path / "mirrored.glb", [(p, n, uv, f, 0)], [material("m", normal=0)],
                      [png(normal_codes())])  # fmt: skip
    row, detail = check_asset(path, AssetOptions(size=32, views=1))
    assert row["verdict"] == "right" and row["renderers_off"] == []
    mitsuba = detail["compatibility"]["renderers"]["mitsuba"]["islands"]
    off = {i["island"] for i in mitsuba if i["visibly_off"]}
    mirrored = {i["island"] for i in mitsuba if i["mirrored"]}
    assert off == mirrored and len(mirrored) == 1
    assert all(i["p99"] < 0.05 for i in detail["compatibility"]["renderers"]["tbn"]["islands"])
    islands = {r["island"]: r for r in detail["views"]["islands"]}
    worst = max(islands.values(), key=lambda r: r["modes"]["mitsuba"]["p99"])
    assert worst["mirrored"] and worst["modes"]["mitsuba"]["cause"].startswith("green flipped")
    assert all(r["modes"]["tbn"]["p99"] <= 0.5 for r in islands.values())
    named, _ = check_asset(path, AssetOptions(size=32, views=0, renderers=("mitsuba",)))
    assert named["verdict"] == "wrong" and named["renderers_off"] == ["mitsuba"]
    assert named["failed"] == []  # the file is right; the named renderer is not
    tbn, _ = check_asset(path, AssetOptions(size=32, views=0, renderers=("tbn", "threejs")))
    assert tbn["verdict"] == "right"


# ---------------------------------------------------------------------------------- CLI


def test_cli_validate_and_render_a_mesh_file(tmp_path, capsys):
    quads = [face((-1, 0, 0), (1, 0, 0), (0, 1, 0)), face((1, 0, 0), (1, 0, 0), (0, 1, 0), True)]
    p, n, uv, f = merge(quads)
    path = write_gltf(tmp_path / "m.glb", [(p, n, uv, f, 0)], [material("m", normal=0)],
                      [png(normal_codes())])  # fmt: skip
    out = tmp_path / "out"
    small = ["--out", str(out), "--size", "24"]
    assert main(["validate", str(path), *small, "--views", "1", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["verdict"] == "right" and len(printed["views"]["views"]) == 1
    assert main(["validate", str(path), *small, "--views", "0", "--renderer", "mitsuba"]) == 1
    text = capsys.readouterr().out
    assert "m.glb: wrong: 0 check(s) failed" in text and "renderer mitsuba: 1 of 2" in text
    assert main(["validate", str(path), *small, "--views", "0", "--renderer", "blender"]) == 0
    assert (out / "m.glb.asset.json").is_file()
    assert main(["validate", str(path), *small, "--views", "1", "--tangents", "bogus"]) == 2
    bad = ["--views", "1", "--normal-convention", "directx"]
    assert main(["validate", str(path), *small, *bad]) == 2
    assert "OpenGL by definition" in capsys.readouterr().err
    assert main(["render", str(path), *small, "--spp", "1", "--modes", "tbn"]) == 0
    assert (out / "m.glb.exr").is_file() and (out / "m.glb.png").is_file()


@pytest.mark.parametrize(
    ("name", "content", "match"),
    [
        ("bad.glb", b"not a glb at all", "not a valid glTF file"),
        ("lost.obj", b"mtllib lost.mtl\nusemtl a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
         "cannot read mtllib 'lost.mtl'"),
        ("moved.obj", b"mtllib moved.mtl\nusemtl a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\n"
         b"f 1/1 2/1 3/1\n",
         "image .* not found"),
    ],
)  # fmt: skip
def test_broken_assets_are_one_sentence(tmp_path, name, content, match):
    (tmp_path / "moved.mtl").write_text("newmtl a\nmap_Kd gone.png\n")
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(UserError, match=match) as err:
        check_asset(path, TINY)
    assert "\n" not in str(err.value) and str(err.value).count(str(path)) == 1


def test_view_without_auto_is_refused(write_scene):
    from nmcompare.scene.config import load_config

    text = "camera: {view: [1.0, 0.0, 0.0]}\nobjects:\n  - mesh: cube\n"
    with pytest.raises(UserError, match=r"scene.yaml:1: camera.view .* add auto: true"):
        load_config(write_scene(text))


def test_views_sharing_one_cache_match_fresh_validations(tmp_path):
    """The cache (vertex buffers, Mitsuba scene, bound BSDFs) changes no pixel: a second
    camera validated with the first's cache equals a fresh validation."""
    from nmcompare.checks.validate import validate
    from nmcompare.scene.config import SceneConfig
    from nmcompare.scene.framing import framed

    path = cube_asset(tmp_path)
    config = config_for_asset(path, AssetOptions(size=24))
    objects = prepare_objects(config)
    points = [o.mesh.positions for o in objects]
    cache, reports = {}, []
    for view in ((1.0, 1.0, 1.0), (-1.0, 0.2, 0.5)):
        cam = framed(config.scene.camera.model_copy(update={"view": view}), points, "x")
        one = SceneConfig(config.scene.model_copy(update={"camera": cam}), config.path, "")
        cached = validate(one, objects, ["mitsuba", "tbn"], shading_check=False, cache=cache)
        fresh = validate(one, objects, ["mitsuba", "tbn"], shading_check=False)
        reports.append(fresh)
        for mode in ("mitsuba", "tbn"):
            np.testing.assert_array_equal(cached.angle_images[mode], fresh.angle_images[mode])
        for key in ("object", "prim", "island"):
            np.testing.assert_array_equal(cached.pixel_ids[key], fresh.pixel_ids[key])
    assert not np.array_equal(reports[0].pixel_ids["prim"], reports[1].pixel_ids["prim"])


@pytest.mark.parametrize(
    ("options", "match"),
    [
        (AssetOptions(modes=("flat",)), "tangent-space modes"),
        (AssetOptions(modes=("tbn", "tbn")), "twice"),
        (AssetOptions(views=-1), "--views -1 is not valid"),
        (AssetOptions(renderers=("unity",)), "--renderer unity is not valid"),
        (AssetOptions(renderer_tolerance=0.0), "--renderer-tolerance 0.0 is not valid"),
        (AssetOptions(tangents="sideways"), "--tangents sideways"),
    ],
)
def test_bad_options_are_one_sentence(tmp_path, options, match):
    path = cube_asset(tmp_path)
    with pytest.raises(UserError, match=match):
        config_for_asset(path, options)


def test_a_negative_bump_multiplier_names_the_mtl_line(tmp_path):
    (tmp_path / "n.png").write_bytes(png(normal_codes()))
    (tmp_path / "neg.mtl").write_text("newmtl a\nnorm -bm -2 n.png\n")
    path = tmp_path / "neg.obj"
    path.write_text("mtllib neg.mtl\nusemtl a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1\n")
    with pytest.raises(UserError, match=r"neg.mtl line 2: -bm -2 is not in 0..1e6"):
        check_asset(path, TINY)


# ---------------------------------------------------------------- parts read and shared once


def test_parts_read_the_file_once_and_share_their_images(tmp_path, monkeypatch):
    """A glTF of k primitives is k objects: the file is read once for the meshes and once
    for the materials (not once per part), each part's faces are the file's faces of that
    primitive in order, parts naming one image share one texel array (and so one texture),
    and the memory estimate counts that image once."""
    from asset_files import box, write_box

    from nmcompare.core import budget
    from nmcompare.io import gltf
    from nmcompare.modes.base import texture

    path = write_box(tmp_path / "parts.glb", primitives=3, materials=2)
    config = config_for_asset(path, TINY)
    reads, real = [], gltf.read_document  # the JSON; buffers are read by range, lazily

    def counted(p, *args, **kwargs):
        reads.append(p)
        return real(p, *args, **kwargs)

    monkeypatch.setattr(gltf, "read_document", counted)
    objects = prepare_objects(config)
    assert len(objects) == 3 and len(reads) == 2, reads
    faces = box()[3].reshape(6, -1, 3)
    for k, obj in enumerate(objects):  # primitive k holds box faces k and k + 3
        corners = obj.mesh.positions[obj.mesh.faces]
        expected = box()[0][faces[k::3].reshape(-1, 3)]
        np.testing.assert_allclose(corners, expected, atol=1e-6)
    # Primitives 0 and 2 use material 0 (a 32^2 map), primitive 1 material 1 (16^2).
    assert objects[0].normal_map is objects[2].normal_map
    assert objects[1].normal_map is not objects[0].normal_map
    assert objects[0].normal_map.shape[:2] == (32, 32)
    assert objects[1].normal_map.shape[:2] == (16, 16)
    mi = load_mitsuba()
    assert texture(mi, objects[0].normal_map, "bilinear") is texture(
        mi, objects[2].normal_map, "bilinear"
    )
    estimate = budget.estimate_job(config, ["tbn"], 4, objects)
    assert estimate.textures == (32 * 32 + 16 * 16) * budget.TEXEL_BYTES


def test_first_hit_normals_of_many_parts_equal_the_masked_evaluation(tmp_path):
    """With several parts each part's shading runs on its own pixels (rays compacted and
    traced again): the normals equal, bit for bit, evaluating every part's shading at
    every pixel under its mask (the former way, parts x pixels of work)."""
    import drjit as dr
    from asset_files import write_box

    from nmcompare.rendering.renderer import first_hit, pixel_centre_rays
    from nmcompare.scene.build import build_scene, shading_for

    mi = load_mitsuba()
    config = config_for_asset(write_box(tmp_path / "p.glb", primitives=3, materials=2), TINY)
    config.scene.camera.width = config.scene.camera.height = 40
    objects = prepare_objects(config)
    scene, parts = build_scene(mi, config, objects, "flat")
    hit, normals = first_hit(mi, scene, parts)
    assert sorted(np.unique(hit.object_id)) == [-1, 0, 1, 2]  # every part in view
    rays, _ = pixel_centre_rays(mi, scene.sensors()[0])
    si = scene.ray_intersect(rays)
    for mode in ("mitsuba", "tbn"):
        mode_parts = []
        for (shape, _), obj in zip(parts, objects, strict=True):
            shading = shading_for(mi, config, obj, mode)
            shading.bind(shape)
            mode_parts.append((shape, shading))
        for which in ("normal", "mapped_normal"):
            total = mi.Vector3f(0.0)
            for shape, shading in mode_parts:
                mask = (si.shape == mi.ShapePtr(shape)) & si.is_valid()
                total = dr.select(mask, getattr(shading, which)(si, mask), total)
            masked = np.where(hit.valid.reshape(-1, 1), np.array(total).T, 0.0)
            ours = normals(mode_parts, which).reshape(-1, 3)
            assert np.abs(ours).max() > 0.5
            np.testing.assert_array_equal(ours, masked.astype(np.float32), err_msg=mode)
