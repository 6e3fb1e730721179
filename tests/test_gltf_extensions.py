"""glTF extensions nmcompare reads: KHR_texture_transform (the mesh's UVs are the normal
map's transformed UVs), KHR_mesh_quantization (integer attributes) and
KHR_draco_mesh_compression (through the optional DracoPy)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from nmcompare.core.conventions import uv_to_pixel
from nmcompare.core.errors import UserError
from nmcompare.core.tangents import compute_tangents
from nmcompare.io import draco
from nmcompare.io import texture_transform as tt
from nmcompare.io.materials import read_parts, texture_entry
from nmcompare.io.mesh_files import load_mesh_file

RES = Path(__file__).resolve().parents[1] / "res"
KHR = tt.EXTENSION
ROTATED = {"offset": [0.3, -0.2], "rotation": 0.7, "scale": [1.7, 0.6]}


@pytest.fixture(scope="module")
def mm():
    spec = importlib.util.spec_from_file_location("make_meshes", RES / "make_meshes.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def flip(uv):
    """glTF's top-left UVs <-> OpenGL's bottom-left ones (its own inverse)."""
    return np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1)


def normal_image(size: int = 16) -> np.ndarray:
    """An image with no symmetry, so a wrong lookup reads other values."""
    y, x = np.mgrid[0:size, 0:size] / size
    rgb = np.stack([0.5 + 0.4 * np.sin(7 * x + 3 * y), 0.5 + 0.3 * np.cos(5 * y - 2 * x),
                    0.8 + 0.2 * x * y], -1)  # fmt: skip
    return np.round(rgb * 255).astype(np.uint8)


def write_asset(mm, folder: Path, uvs, *, normal=None, base=None, tangents=None, name="a.gltf",
                extra_uvs=None, tex_coord=0):  # fmt: skip
    """The tangent panel with `uvs` (OpenGL convention) and a material whose normal map and
    base colour carry the KHR_texture_transform objects `normal` / `base` (None: none)."""
    p, n, _, t, f = mm.tangent_panel()
    prim = {"positions": p, "normals": n, "uvs": uvs, "faces": f, "material": 0}
    if tangents is not None:
        prim["tangents"] = t
    doc, blob = mm.gltf_document([[prim]])
    if extra_uvs is not None:  # a second UV set, TEXCOORD_1
        data = flip(extra_uvs).astype("<f4").tobytes()
        doc["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
        view = len(doc["bufferViews"]) - 1
        acc = {"bufferView": view, "componentType": 5126, "count": len(p), "type": "VEC2"}
        doc["accessors"].append(acc)
        doc["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_1"] = len(doc["accessors"]) - 1
        blob += data
        doc["buffers"][0]["byteLength"] = len(blob)
    infos = {"normalTexture": {"index": 0, "texCoord": tex_coord},
             "baseColorTexture": {"index": 1, "texCoord": tex_coord}}  # fmt: skip
    for key, ext in (("normalTexture", normal), ("baseColorTexture", base)):
        if ext is not None:
            infos[key]["extensions"] = {KHR: ext}
    doc["materials"] = [
        {
            "name": "m",
            "normalTexture": infos["normalTexture"],
            "pbrMetallicRoughness": {"baseColorTexture": infos["baseColorTexture"]},
        }
    ]
    doc["textures"] = [{"source": 0}, {"source": 1}]
    doc["images"] = [{"uri": "n.png"}, {"uri": "b.png"}]
    if normal is not None or base is not None:
        doc["extensionsUsed"] = [KHR]
    folder.mkdir(parents=True, exist_ok=True)
    Image.fromarray(normal_image()).save(folder / "n.png")
    Image.fromarray(normal_image()[::-1]).save(folder / "b.png")
    path = folder / name
    path.write_bytes(mm.gltf_bytes(doc, blob, binary=False))
    return path


def baked(uv_gl: np.ndarray, ext: dict) -> np.ndarray:
    """OpenGL UVs with a transform applied in glTF's space, as a re-export would store them."""
    return flip(tt.apply(tt.matrix(ext, "x"), flip(uv_gl)))


def bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup with repeat wrap at OpenGL UVs (texel centres at .5)."""
    h, w = image.shape[:2]
    xy = uv_to_pixel(uv, w, h) - 0.5
    x0, y0 = np.floor(xy[:, 0]).astype(int), np.floor(xy[:, 1]).astype(int)
    fx, fy = (xy[:, 0] - x0)[:, None], (xy[:, 1] - y0)[:, None]
    img = image.astype(np.float64)

    def at(x, y):
        return img[y % h, x % w]

    top = at(x0, y0) * (1 - fx) + at(x0 + 1, y0) * fx
    return top * (1 - fy) + (at(x0, y0 + 1) * (1 - fx) + at(x0 + 1, y0 + 1) * fx) * fy


def angles(a, b) -> np.ndarray:
    a, b = a[..., :3], b[..., :3]
    cos = np.sum(a * b, -1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


# -------------------------------------------------------------------- the transform


def test_matrix_follows_the_spec_example_and_its_rotation_direction():
    """The extension's README: offset [0, 1], rotation pi/2, scale 0.5 "utilizes only the
    lower left quadrant of the source image, rotated clockwise 90 degrees" (glTF UVs, v
    down). The transposed rotation of the README's GLSL listing (glTF issue #1563) maps
    the square onto u in [-0.5, 0], outside the image."""
    m = tt.matrix({"offset": [0, 1], "rotation": math.pi / 2, "scale": [0.5, 0.5]}, "x")
    corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    got = tt.apply(m, corners)
    np.testing.assert_allclose(got, [[0, 1], [0, 0.5], [0.5, 0.5], [0.5, 1]], atol=1e-12)
    np.testing.assert_allclose(
        tt.apply(tt.matrix({"offset": [0, 1], "scale": [1, -1]}, "x"), corners),
        [[0, 1], [1, 1], [1, 0], [0, 0]],  # the README's "inverts the T axis"
    )
    # T * R * S: scale first, then rotate, then offset
    m = tt.matrix(ROTATED, "x")
    c, s = math.cos(0.7), math.sin(0.7)
    u, v = 0.25, 0.8
    su, sv = 1.7 * u, 0.6 * v
    assert tt.apply(m, np.array([[u, v]]))[0] == pytest.approx(
        [c * su + s * sv + 0.3, -s * su + c * sv - 0.2]
    )


def test_texture_transformed_uvs_read_as_the_baked_asset_does(mm, tmp_path):
    """The same panel twice: raw UVs with a rotating, non-uniform transform on both
    textures, and the transform baked into the UVs. UVs, MikkTSpace tangents, the texels
    looked up at the same surface points and the prepared objects of `validate` agree."""
    _, _, uv, _, _ = mm.tangent_panel()
    a = write_asset(mm, tmp_path / "a", uv, normal=ROTATED, base=ROTATED)
    b = write_asset(mm, tmp_path / "b", baked(uv, ROTATED))
    ma, mb = load_mesh_file(a, "x").mesh, load_mesh_file(b, "x").mesh
    np.testing.assert_allclose(ma.uvs, mb.uvs, atol=2e-6)
    assert np.abs(ma.uvs - uv).max() > 0.5  # the transform moved them
    ta, tb = (compute_tangents(m.positions, m.normals, m.uvs, m.faces) for m in (ma, mb))
    assert angles(ta, tb).max() < 0.01 and (ta[..., 3] == tb[..., 3]).all()
    assert angles(ta, compute_tangents(ma.positions, ma.normals, uv, ma.faces)).max() > 30
    rng = np.random.default_rng(5)
    bary = rng.dirichlet([1, 1, 1], len(ma.faces))[:, :, None]
    image = normal_image()
    looked = [bilinear(image, (m.uvs[m.faces] * bary).sum(1)) for m in (ma, mb)]
    np.testing.assert_allclose(looked[0], looked[1], atol=1e-3)
    for which in ("normal", "albedo"):
        assert texture_entry(a, 0, which, "x").uv_map is None  # both textures: one transform
    from nmcompare.assets.asset import AssetOptions, check_asset, config_for_asset
    from nmcompare.scene.prepare import prepare_objects

    pa, pb = (prepare_objects(config_for_asset(p))[0] for p in (a, b))
    np.testing.assert_allclose(pa.mesh.uvs, pb.mesh.uvs, atol=2e-6)
    assert angles(pa.tangents, pb.tangents).max() < 0.01
    np.testing.assert_array_equal(pa.normal_map, pb.normal_map)
    # the verdict about the file: the same checks, the same renderer figures
    (ra, _), (rb, _) = (check_asset(p, AssetOptions(views=0, size=16)) for p in (a, b))
    assert ra["verdict"] == rb["verdict"] and ra["checks"] == rb["checks"]
    for name, mode in ra["renderers"].items():
        other = rb["renderers"][name]
        assert mode["islands_visibly_off"] == other["islands_visibly_off"], name
        assert mode["worst_p99_deg"] == pytest.approx(other["worst_p99_deg"], abs=0.1), name


def test_base_colour_with_its_own_transform_gets_a_uv_map(mm, tmp_path):
    """The mesh's UVs follow the normal map; the base colour's different transform becomes
    an affine map of them. A caller that does not apply maps is refused in a sentence that
    calls the file valid."""
    _, _, uv, _, _ = mm.tangent_panel()
    own = {"offset": [0.1, 0.4], "scale": [2.0, 3.0]}
    path = write_asset(mm, tmp_path, uv, normal=ROTATED, base=own)
    mesh = load_mesh_file(path, "x").mesh
    np.testing.assert_allclose(mesh.uvs, baked(uv, ROTATED), atol=2e-6)
    with pytest.raises(UserError, match="the file is valid, but the base colour of part 0 has"):
        texture_entry(path, 0, "albedo", "x")
    entry = texture_entry(path, 0, "albedo", "x", maps_uvs=True)
    m = np.array([*entry.uv_map, (0, 0, 1)])
    np.testing.assert_allclose(tt.apply(m, mesh.uvs), baked(uv, own), atol=1e-5)
    assert texture_entry(path, 0, "normal", "x").uv_map is None


def test_supplied_tangents_kept_under_a_scale_dropped_under_a_rotation(mm, tmp_path):
    _, _, uv, t, _ = mm.tangent_panel()
    scaled = {"offset": [0.5, 0.25], "scale": [2.0, 0.5]}
    kept = load_mesh_file(write_asset(mm, tmp_path / "s", uv, normal=scaled, tangents=True), "x")
    assert angles(kept.tangents, t).max() < 1e-4 and (kept.tangents[:, 3] == t[:, 3]).all()
    path = write_asset(mm, tmp_path / "r", uv, normal=ROTATED, tangents=True)
    assert load_mesh_file(path, "x").tangents is None
    assert read_parts(path, str(path))[0].has_tangents is False
    with pytest.raises(UserError, match=r"does not follow its UVs .* rotates or mirrors them"):
        load_mesh_file(path, "x", need_tangents=True)


def test_tex_coord_override_picks_the_uv_set(mm, tmp_path):
    _, _, uv, _, _ = mm.tangent_panel()
    other = uv[:, ::-1] * 0.5
    override = {"texCoord": 1}
    path = write_asset(mm, tmp_path, uv, normal=override, base=override, extra_uvs=other)
    np.testing.assert_allclose(load_mesh_file(path, "x").mesh.uvs, other, atol=1e-6)
    path = write_asset(mm, tmp_path, uv, normal=override, extra_uvs=other)
    with pytest.raises(UserError, match="uses TEXCOORD_0 for its base colour and TEXCOORD_1"):
        read_parts(path, str(path))


# -------------------------------------------------------------------- quantization


def test_mesh_quantization_reads_normalised_integers_like_floats(mm, tmp_path):
    """KHR_mesh_quantization as gltfpack writes it: int16 positions dequantised by the node's
    scale and offset, int8 normalised normals and tangents padded to 4 bytes, uint16
    normalised UVs dequantised by KHR_texture_transform; against the float file."""
    p, n, uv, t, f = mm.tangent_panel()
    lo, span = p.min(0), np.ptp(p, 0).max()
    qp = np.round((p - lo) / span * 32767).astype("<i2")
    qn = np.round(n * 127).astype("<i1")
    qt = np.round(t * 127).astype("<i1")
    guv = flip(uv)
    uv_lo, uv_span = guv.min(0), np.ptp(guv, 0)
    quv = np.round((guv - uv_lo) / uv_span * 65535).astype("<u2")
    pad = np.zeros((len(p), 1))
    columns = [np.hstack([qp, pad.astype("<i2")]), np.hstack([qn, pad.astype("<i1")]), qt, quv]
    blob, views = b"", []
    for c in columns:
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": c.nbytes,
                      "byteStride": c.shape[1] * c.itemsize})  # fmt: skip
        blob += c.tobytes()
    faces = f.astype("<u4").ravel().tobytes()
    views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(faces)})
    blob += faces
    kinds = [(5122, "VEC3", False), (5120, "VEC3", True), (5120, "VEC4", True),
             (5123, "VEC2", True)]  # fmt: skip
    accessors = [{"bufferView": i, "componentType": c, "count": len(p), "type": k, "normalized": z}
                 for i, (c, k, z) in enumerate(kinds)]  # fmt: skip
    accessors.append({"bufferView": 4, "componentType": 5125, "count": f.size, "type": "SCALAR"})
    dequant = {"offset": uv_lo.tolist(), "scale": (uv_span / 65535 * 65535).tolist()}
    info = {"index": 0, "extensions": {KHR: dequant}}
    doc = {
        "asset": {"version": "2.0"},
        "extensionsUsed": ["KHR_mesh_quantization", KHR],
        "extensionsRequired": ["KHR_mesh_quantization"],
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "translation": lo.tolist(), "scale": [span / 32767] * 3}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1, "TANGENT": 2,
                                                   "TEXCOORD_0": 3}, "indices": 4,
                                    "material": 0}]}],
        "materials": [{"normalTexture": info}],
        "textures": [{"source": 0}],
        "images": [{"uri": "n.png"}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(blob)}],
    }  # fmt: skip
    path = tmp_path / "q.glb"
    path.write_bytes(mm.gltf_bytes(doc, blob, binary=True))
    got = load_mesh_file(path, "x", need_tangents=True)
    np.testing.assert_allclose(got.mesh.positions, p, atol=span / 32767)
    np.testing.assert_allclose(got.mesh.uvs, uv, atol=np.ptp(guv, 0).max() / 65535)
    assert angles(got.mesh.normals, n).max() < 1.0
    assert angles(got.tangents, t).max() < 1.0 and (got.tangents[:, 3] == t[:, 3]).all()
    assert not np.allclose(got.mesh.uvs, quv / 65535, atol=0.01)  # the dequantising transform


# ------------------------------------------------------------------------------ Draco


def draco_asset(mm, folder: Path, *, fallback: bool) -> tuple[Path, tuple]:
    """The tangent panel Draco-compressed with DracoPy (normals, UVs and tangents kept as
    floats, positions at 16 bits), unique ids read back; `fallback` also stores the plain
    accessors and leaves the extension out of extensionsRequired."""
    import DracoPy

    p, n, uv, t, f = mm.tangent_panel()
    data = DracoPy.encode(
        p.astype(np.float32), f.astype(np.uint32), quantization_bits=16,
        normals=n.astype(np.float64), tex_coord=flip(uv).astype(np.float64),
        generic_attributes={5: t.astype(np.float32)}, preserve_order=True,
    )  # fmt: skip
    ids = {a["attribute_type"]: a["unique_id"] for a in DracoPy.decode(data).attributes}
    names = {"POSITION": ids[0], "NORMAL": ids[1], "TEXCOORD_0": ids[3], "TANGENT": ids[4]}
    prim = {"positions": p, "normals": n, "uvs": uv, "tangents": t, "faces": f}
    doc, blob = mm.gltf_document([[prim]])
    if not fallback:
        blob = b""
        doc["bufferViews"] = []
        for acc in doc["accessors"]:
            del acc["bufferView"]
    blob += b"\0" * (-len(blob) % 4)
    doc["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
    blob += data + b"\0" * (-len(data) % 4)
    doc["buffers"][0]["byteLength"] = len(blob)
    ext = {"bufferView": len(doc["bufferViews"]) - 1, "attributes": names}
    doc["meshes"][0]["primitives"][0]["extensions"] = {draco.EXTENSION: ext}
    doc["extensionsUsed"] = [draco.EXTENSION]
    if not fallback:
        doc["extensionsRequired"] = [draco.EXTENSION]
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "d.glb"
    path.write_bytes(mm.gltf_bytes(doc, blob, binary=True))
    return path, (p, n, uv, t, f)


def test_draco_decodes_like_the_uncompressed_panel(mm, tmp_path):
    pytest.importorskip("DracoPy")
    path, (p, n, uv, t, f) = draco_asset(mm, tmp_path, fallback=False)
    got = load_mesh_file(path, "x", need_tangents=True)
    np.testing.assert_array_equal(got.mesh.faces, f)
    np.testing.assert_allclose(got.mesh.positions, p, atol=np.ptp(p, 0).max() / 2**15)
    np.testing.assert_allclose(got.mesh.uvs, uv, atol=1e-6)
    np.testing.assert_allclose(got.mesh.normals, n, atol=1e-6)
    np.testing.assert_allclose(got.tangents, t, atol=1e-6)
    assert read_parts(path, str(path))[0].has_tangents


def test_draco_without_dracopy_is_refused_as_a_valid_file(mm, tmp_path, monkeypatch):
    pytest.importorskip("DracoPy")  # to write the file
    path, _ = draco_asset(mm, tmp_path / "required", fallback=False)
    monkeypatch.setattr(draco, "decoder", lambda: None)
    for read in (lambda: load_mesh_file(path, "x"), lambda: read_parts(path, "x")):
        with pytest.raises(UserError) as info:
            read()
        message = str(info.value)
        assert "is a valid glTF file" in message and "pip install 'nmcompare[draco]'" in message
        assert "not a valid" not in message and "re-export the file without Draco" in message
    path, (p, *_) = draco_asset(mm, tmp_path / "fallback", fallback=True)
    np.testing.assert_array_equal(load_mesh_file(path, "x").mesh.positions, p.astype(np.float32))
