"""Mesh files: triangulation, UV conventions, normals, glTF tangents, errors, res/meshes."""

from __future__ import annotations

import base64
import importlib.util
import json
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh

from nmcompare.core.errors import UserError
from nmcompare.core.tangents import compute_tangents, split_by_corner_tangents
from nmcompare.data import ROOT as DATA
from nmcompare.io.mesh_files import load_mesh_file

RES = Path(__file__).resolve().parents[1] / "res"
MESHES = DATA / "meshes"
WHERE = "scenes/x.yaml: objects[0].mesh"


@pytest.fixture(scope="module")
def mm():
    """res/make_meshes.py imported as a module (it also holds the OBJ/PLY/glTF writers)."""
    spec = importlib.util.spec_from_file_location("make_meshes", RES / "make_meshes.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def load(path, **kw):
    return load_mesh_file(Path(path), WHERE, **kw)


def mikk(mesh):
    return compute_tangents(mesh.positions, mesh.normals, mesh.uvs, mesh.faces, "mikktspace")


def write(tmp_path, name, content) -> Path:
    path = tmp_path / name
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    return path


def asymmetric_mesh():
    """Two triangles of a bent strip with UVs that no flip or swap leaves unchanged."""
    p = np.array([[0, 0, 0], [1, 0, 0.2], [1.1, 1, 0.1], [0, 1.2, 0.3]], float)
    uv = np.array([[0.1, 0.05], [0.8, 0.1], [0.7, 0.9], [0.15, 0.7]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    n = np.array([[0, 0, 1], [-0.2, 0, 1], [0, -0.1, 1], [0.1, 0.2, 1]], float)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return p, n, uv, f


def gltf_raw_accessor(doc: dict, blob: bytes, index: int) -> np.ndarray:
    """An accessor straight from the bytes (float32, tightly packed or strided)."""
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    width = {"VEC2": 2, "VEC3": 3, "VEC4": 4}[acc["type"]]
    stride = view.get("byteStride", 4 * width)
    start = view["byteOffset"] + acc.get("byteOffset", 0)
    rows = [struct.unpack_from(f"<{width}f", blob, start + i * stride) for i in range(acc["count"])]
    return np.array(rows, dtype=np.float64)


# ------------------------------------------------------------------------ triangulation


def test_obj_polygons_are_fans_from_the_first_corner(tmp_path):
    text = "\n".join(
        [
            *("v 0 0 0", "v 1 0 0", "v 1 1 0", "v 0 1 0", "v 2 0 0", "v 2 1 0", "v 1.5 2 0"),
            *("vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1"),
            *("f 1/1 2/2 3/3 4/4", "f 2/1 5/2 6/3 7/4 3/4"),
        ]
    )
    path = write(tmp_path, "poly.obj", text)
    m = load(path).mesh
    # Vertices in order of first use: (v, vt) = (1,1) (2,2) (3,3) (4,4) (2,1) (5,2) ...
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [4, 7, 8]]
    assert m.positions[[4, 5, 6, 7, 8]].tolist() == [
        [1, 0, 0], [2, 0, 0], [2, 1, 0], [1.5, 2, 0], [1, 1, 0]
    ]  # fmt: skip
    assert m.uvs[[0, 1, 2, 3, 4]].tolist() == [[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]]
    # trimesh splits along the same diagonals (same corner sets, its own corner order)
    t = trimesh.load(path, force="mesh", process=False)
    ours = sorted(sorted(map(tuple, tri)) for tri in m.positions[m.faces].tolist())
    theirs = sorted(sorted(map(tuple, tri)) for tri in t.vertices[t.faces].tolist())
    assert ours == theirs


def test_ply_polygons_use_the_same_rule(tmp_path, mm):
    text = mm.ply_text(
        np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], float),
        np.tile([0.0, 0.0, 1.0], (5, 1)),
        np.array([[0, 0], [1, 0], [1, 1], [0, 1], [1, 0]], float),
        [[0, 1, 2, 3], [1, 4, 2]],
    )
    m = load(write(tmp_path, "quad.ply", text)).mesh
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 2]]  # file order, quad first


# ------------------------------------------------------------------------ UV conventions


def test_same_mesh_in_four_formats_loads_identically(tmp_path, mm):
    p, n, uv, f = asymmetric_mesh()
    doc, blob = mm.gltf_document([[{"positions": p, "normals": n, "uvs": uv, "faces": f}]])
    paths = [
        write(tmp_path, "m.obj", mm.obj_text(p, uv, n, mm._same_index(f))),
        write(tmp_path, "m.ply", mm.ply_text(p, n, uv, f)),
        write(tmp_path, "m.gltf", mm.gltf_bytes(doc, blob, binary=False)),
        write(tmp_path, "m.glb", mm.gltf_bytes(doc, blob, binary=True)),
    ]
    for path in paths:
        m = load(path).mesh
        assert m.faces.tolist() == f.tolist(), path.name
        np.testing.assert_allclose(m.positions, p, atol=1e-6, rtol=0, err_msg=path.name)
        np.testing.assert_allclose(m.uvs, uv, atol=1e-6, rtol=0, err_msg=path.name)
        np.testing.assert_allclose(m.normals, n, atol=1e-6, rtol=0, err_msg=path.name)
    # the glTF file itself holds top-left UVs: v_file = 1 - v
    stored = gltf_raw_accessor(
        doc, blob, doc["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_0"]
    )
    np.testing.assert_allclose(stored, np.stack([uv[:, 0], 1 - uv[:, 1]], 1), atol=1e-7)


def test_committed_panel_formats_agree_and_trimesh_flips_gltf_v(mm):
    loaded = [load(MESHES / f"tangent_panel{ext}") for ext in (".obj", ".ply", ".gltf", ".glb")]
    ref = loaded[0].mesh
    for lm in loaded[1:]:
        assert np.array_equal(lm.mesh.faces, ref.faces)
        for a, b in ((lm.mesh.positions, ref.positions), (lm.mesh.uvs, ref.uvs)):
            np.testing.assert_allclose(a, b, atol=1e-6, rtol=0)
        np.testing.assert_allclose(lm.mesh.normals, ref.normals, atol=1e-6, rtol=0)
    # The fact this module relies on: trimesh turns glTF's top-left V into bottom-left,
    # so its uv equals ours, while the file stores 1 - v.
    for ext in (".gltf", ".glb"):
        t = trimesh.load(MESHES / f"tangent_panel{ext}", force="mesh", process=False)
        np.testing.assert_allclose(t.visual.uv, loaded[2].mesh.uvs, atol=1e-6, rtol=0)
        np.testing.assert_allclose(t.vertices, loaded[2].mesh.positions, atol=0, rtol=0)
    doc = json.loads((MESHES / "tangent_panel.gltf").read_text())
    assert doc["buffers"][0]["uri"].startswith("data:application/octet-stream;base64,")
    assert not np.allclose(loaded[2].mesh.uvs[:, 1], 1 - loaded[2].mesh.uvs[:, 1])


@pytest.mark.parametrize(
    "names", [("s", "t"), ("u", "v"), ("texture_u", "texture_v"), ("texture_s", "texture_t")]
)
def test_ply_uv_property_names(tmp_path, mm, names):
    p, n, uv, f = asymmetric_mesh()
    text = mm.ply_text(p, n, uv, f).replace("float s\n", f"float {names[0]}\n")
    text = text.replace("float t\n", f"float {names[1]}\n")
    m = load(write(tmp_path, "m.ply", text)).mesh
    np.testing.assert_allclose(m.uvs, uv, atol=1e-6, rtol=0)


@pytest.mark.parametrize("with_triangle", [False, True])  # rows alike (one read) or not
def test_binary_ply_and_per_corner_texcoords(tmp_path, with_triangle):
    p, _, uv, _ = asymmetric_mesh()
    for order, fmt in (("<", "binary_little_endian"), (">", "binary_big_endian")):
        head = (
            f"ply\nformat {fmt} 1.0\nelement vertex 4\n"
            + "".join(f"property double {c}\n" for c in ("x", "y", "z"))
            + f"element face {1 + with_triangle}\n"
            + "property list uchar uint vertex_indices\n"
            + "property list uchar float texcoord\nend_header\n"
        )
        body = np.asarray(p, dtype=order + "f8").tobytes()
        # the quad 0 1 2 3 with its UVs given per corner
        body += struct.pack(order + "B4I", 4, 0, 1, 2, 3)
        body += struct.pack(order + "B8f", 8, *uv.astype(np.float32).ravel())
        if with_triangle:  # 2 1 0 with other UVs at 1 and 0: two more vertices
            body += struct.pack(order + "B3I", 3, 2, 1, 0)
            body += struct.pack(order + "B6f", 6, *uv[2], 0.5, 0.5, 0.25, 0.25)
        m = load(write(tmp_path, f"{fmt}.ply", head.encode() + body)).mesh
        want = [[0, 1, 2], [0, 2, 3]] + ([[2, 4, 5]] if with_triangle else [])
        assert m.faces.tolist() == want
        np.testing.assert_allclose(m.positions[:4], p, atol=0, rtol=0)
        np.testing.assert_allclose(m.uvs[:4], uv, atol=1e-7, rtol=0)
        if with_triangle:
            assert m.positions[4:].tolist() == p[[1, 0]].tolist()
            assert m.uvs[4:].tolist() == [[0.5, 0.5], [0.25, 0.25]]


# ------------------------------------------------------------------------------- normals


def test_flat_shaded_obj_stays_faceted_and_shared_vertices_average(tmp_path):
    # A tent: two faces meeting at the ridge y = 1 with slopes of different size.
    pts = ["v 0 0 0", "v 0 1 1", "v 1 1 1", "v 1 0 0", "v 0 3 0", "v 1 3 0"]
    uvs = ["vt 0 0", "vt 0 1", "vt 1 1", "vt 1 0"]
    n1 = np.array([0, -1, 1]) / np.sqrt(2)  # first quad's normal
    n2 = np.array([0, 1, 2]) / np.sqrt(5)  # second quad's normal
    # Angle-weighted: both quads are rectangles, 90 degrees at every ridge corner however
    # they are split, so the ridge gets n1 + n2 (area weights would give each ridge vertex
    # a different normal, depending on the diagonal).
    ridge = (n1 + n2) / np.linalg.norm(n1 + n2)
    cases = {
        # the second face has its own ridge `v` lines: faceted
        "split": (["v 0 1 1", "v 1 1 1", "f 1/1 4/4 3/3 2/2", "f 7/1 8/4 6/3 5/2"], None),
        # the same `v` lines with the same UVs: one vertex each, averaged
        "shared": (["f 1/1 4/4 3/3 2/2", "f 2/2 3/3 6/4 5/1"], ridge),
        # the same `v` lines with other UVs (a UV seam): two vertices each, still averaged
        "seam": (["f 1/1 4/4 3/3 2/2", "f 2/1 3/4 6/3 5/2"], ridge),
    }
    for name, (lines, expected) in cases.items():
        m = load(write(tmp_path, f"{name}.obj", "\n".join([*pts, *uvs, *lines]))).mesh
        on_ridge = np.isclose(m.positions[:, 1], 1.0)
        assert on_ridge.sum() == {"split": 4, "shared": 2, "seam": 4}[name]
        face_of = np.zeros(len(m.positions), int)
        face_of[m.faces[2:].ravel()] = 1  # triangles 2 and 3 are the second quad
        for i in np.flatnonzero(~on_ridge | (expected is None)):
            want = n1 if face_of[i] == 0 else n2
            np.testing.assert_allclose(m.normals[i], want, atol=1e-12, err_msg=name)
        if expected is not None:
            for i in np.flatnonzero(on_ridge):
                np.testing.assert_allclose(m.normals[i], expected, atol=1e-12, err_msg=name)


def test_file_normals_kept_and_zero_normals_replaced(tmp_path):
    text = "\n".join(
        [
            *("v 0 0 0", "v 1 0 0", "v 0 1 0", "v 5 5 5", "vt 0 0", "vt 1 0", "vt 0 1"),
            *("vn 0 0.6 0.8", "vn 0 0 0", "vn 0 0 2"),
            *("f 1/1/1 2/2/2 3/3/3", "f 4/1/2 4/2/2 2/3/2"),
        ]
    )
    m = load(write(tmp_path, "n.obj", text)).mesh
    np.testing.assert_allclose(m.normals[0], [0.0, 0.6, 0.8], atol=1e-15)  # read as is
    assert m.normals[2].tolist() == [0.0, 0.0, 1.0]  # normalised
    assert m.normals[1].tolist() == [0.0, 0.0, 1.0]  # zero: first face's normal
    # vertices of the degenerate face only: no usable face, so +z
    assert m.normals[3].tolist() == m.normals[4].tolist() == [0.0, 0.0, 1.0]


def test_degenerate_tri_vertex_without_a_real_face_gets_plus_z():
    m = load(MESHES / "degenerate_tri.obj").mesh
    centre = np.flatnonzero((m.positions[:, :2] == 0).all(axis=1))
    assert len(centre) == 2  # the original centre vertex and its bit-identical copy
    only_degenerate = [i for i in centre if np.isclose(m.uvs[i, 0], 0.51)]
    assert len(only_degenerate) == 1
    assert m.normals[only_degenerate[0]].tolist() == [0.0, 0.0, 1.0]
    assert np.allclose(np.linalg.norm(m.normals, axis=1), 1.0)


# ---------------------------------------------------------------------- glTF tangents


def check_supplied_match_mikktspace(lm):
    m = lm.mesh
    assert lm.tangents is not None and lm.tangents.shape == (len(m.positions), 4)
    fresh = mikk(m)
    supplied = lm.tangents[m.faces]
    np.testing.assert_allclose(supplied[..., :3], fresh[..., :3], atol=1e-5, rtol=0)
    assert np.array_equal(supplied[..., 3], fresh[..., 3].astype(np.float64))
    return fresh


@pytest.mark.parametrize("ext", [".gltf", ".glb"])
def test_committed_gltf_tangents_match_mikktspace_with_mirrored_half(ext):
    lm = load(MESHES / f"tangent_panel{ext}", need_tangents=True)
    fresh = check_supplied_match_mikktspace(lm)
    centre_x = lm.mesh.positions[lm.mesh.faces].mean(axis=1)[:, 0]
    assert (fresh[centre_x < 0, :, 3] == 1).all() and (fresh[centre_x > 0, :, 3] == -1).all()
    assert set(np.unique(lm.tangents[:, 3])) == {-1.0, 1.0}


def test_gltf_w_means_image_up_as_the_spec_says():
    """Independent of the loader: from the file's own data, B = w N x T points image-up,
    i.e. toward decreasing stored (top-left) v, on both halves of the mirrored panel."""
    doc = json.loads((MESHES / "tangent_panel.gltf").read_text())
    blob = base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1])
    attrs = doc["meshes"][0]["primitives"][0]["attributes"]
    p, n, uv, t = (
        gltf_raw_accessor(doc, blob, attrs[k])
        for k in ("POSITION", "NORMAL", "TEXCOORD_0", "TANGENT")
    )
    idx = doc["accessors"][doc["meshes"][0]["primitives"][0]["indices"]]
    view = doc["bufferViews"][idx["bufferView"]]
    f = np.frombuffer(blob, "<u4", idx["count"], view["byteOffset"]).reshape(-1, 3)
    e1, e2 = p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]]
    d1, d2 = uv[f[:, 1]] - uv[f[:, 0]], uv[f[:, 2]] - uv[f[:, 0]]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    dp_dv = (d1[:, 0, None] * e2 - d2[:, 0, None] * e1) / det[:, None]  # d p / d v_stored
    for k in range(3):
        vi = f[:, k]
        b = t[vi, 3, None] * np.cross(n[vi], t[vi, :3])
        assert (np.einsum("ij,ij->i", b, dp_dv) < 0).all()


def test_gltf_layouts_transforms_and_primitive_order(tmp_path, mm):
    """Interleaved strided data, an external .bin, nodes with TRS, a matrix and a mirror,
    and two primitives: supplied tangents still match MikkTSpace on what was loaded."""
    p, n, uv, t, f = mm.tangent_panel()
    q, qn, quv, qf = asymmetric_mesh()
    qt = split_by_corner_tangents(q, qn, quv, qf, compute_tangents(q, qn, quv, qf))
    q, qn, quv, qtan, qf = qt
    prim_a = {"positions": p, "normals": n, "uvs": uv, "tangents": t, "faces": f, "material": 0}
    prim_b = {"positions": q, "normals": qn, "uvs": quv, "tangents": qtan, "faces": qf}
    nodes = [
        {"children": [1, 2], "translation": [0.0, 0.0, -2.0], "scale": [2.0, 2.0, 2.0]},
        {"mesh": 0, "rotation": [0.0, np.sin(0.15), 0.0, np.cos(0.15)]},  # 0.3 rad about y
        {"mesh": 1, "matrix": [-1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 3, 0, 0, 1]},  # mirror x
    ]
    doc, blob = mm.gltf_document([[prim_a, prim_b], [prim_b]], nodes=nodes, interleave=True)
    write(tmp_path, "data.bin", blob)
    path = write(tmp_path, "scene.gltf", mm.gltf_bytes(doc, blob, False, bin_uri="data.bin"))
    lm = load(path, need_tangents=True)
    sizes = [len(p), len(q), len(q)]
    assert len(lm.mesh.positions) == sum(sizes)
    check_supplied_match_mikktspace(lm)
    # order: node 1's two primitives, then node 2's; node transforms as trimesh applies them
    a = lm.mesh.positions[: len(p)]
    rot = np.array([[np.cos(0.3), 0, np.sin(0.3)], [0, 1, 0], [-np.sin(0.3), 0, np.cos(0.3)]])
    np.testing.assert_allclose(a, 2 * p.astype(np.float32) @ rot.T + [0, 0, -2], atol=1e-9)
    mirrored = lm.mesh.positions[len(p) + len(q) :]
    np.testing.assert_allclose(
        mirrored, 2 * (q.astype(np.float32) * [-1, 1, 1] + [3, 0, 0]) + [0, 0, -2], atol=1e-9
    )
    assert lm.mesh.faces[-1].tolist() == (qf[-1][::-1] + len(p) + len(q)).tolist()
    assert (lm.tangents[len(p) + len(q) :, 3] == -qtan[:, 3]).all()  # mirror flips w
    tm = trimesh.load(path, force="mesh", process=False)
    ours, theirs = (
        np.unique(lm.mesh.positions.round(9), axis=0),
        np.unique(tm.vertices.round(9), axis=0),
    )
    np.testing.assert_allclose(ours, theirs, atol=1e-9)


def test_placements_of_a_mesh_are_one_part(tmp_path, mm):
    """A mesh placed by three nodes (moved, rotated, mirrored) is one part: every
    placement's triangles under its one number, each with its own transform, winding and
    w, and one label that counts them (a part is a primitive, not a placement)."""
    p, n, uv, t, f = mm.tangent_panel()
    prim = {"positions": p, "normals": n, "uvs": uv, "tangents": t, "faces": f, "material": 0}
    nodes = [
        {"children": [1, 2, 3]},
        {"mesh": 0, "translation": [-3.0, 0.0, 0.0]},
        {"mesh": 0, "rotation": [0.0, np.sin(0.15), 0.0, np.cos(0.15)]},  # 0.3 rad about y
        {"mesh": 0, "matrix": [-1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 3, 0, 0, 1]},  # mirror x
    ]
    doc, blob = mm.gltf_document([[prim]], nodes=nodes)
    path = write(tmp_path, "placed.glb", mm.gltf_bytes(doc, blob, True))
    lm = load(path, need_tangents=True)
    v, k = len(p), len(f)
    assert lm.parts.tolist() == [0] * (3 * k)
    assert [label for label, _ in lm.part_info] == ["meshes[0].primitives[0] (3 instances)"]
    check_supplied_match_mikktspace(lm)  # each placement's tangents are its own frame's
    p32 = p.astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(lm.mesh.positions[:v], p32 + np.array([-3, 0, 0]), atol=1e-9)
    rot = np.array([[np.cos(0.3), 0, np.sin(0.3)], [0, 1, 0], [-np.sin(0.3), 0, np.cos(0.3)]])
    np.testing.assert_allclose(lm.mesh.positions[v : 2 * v], p32 @ rot.T, atol=1e-9)
    np.testing.assert_allclose(lm.mesh.positions[2 * v :], p32 * [-1, 1, 1] + [3, 0, 0], atol=1e-9)
    assert lm.mesh.faces[2 * k :].tolist() == (f[:, ::-1] + 2 * v).tolist()  # winding kept
    assert (lm.tangents[2 * v :, 3] == -t[:, 3]).all()  # the mirror flips w
    assert (lm.tangents[: 2 * v, 3] == np.tile(t[:, 3], 2)).all()


def test_gltf_strip_and_sparse_accessor(tmp_path, mm):
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    uv = p[:, :2].copy()
    doc, blob = mm.gltf_document([[{"positions": p, "uvs": uv, "faces": np.arange(4)}]])
    prim = doc["meshes"][0]["primitives"][0]
    del prim["indices"]
    prim["mode"] = 5
    # sparse: move vertex 3 to z = 0.5 through a sparse substitution
    extra = np.array([3], "<u4").tobytes() + np.array([1, 1, 0.5], "<f4").tobytes()
    doc["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(extra)})
    doc["accessors"][prim["attributes"]["POSITION"]]["sparse"] = {
        "count": 1,
        "indices": {"bufferView": len(doc["bufferViews"]) - 1, "componentType": 5125},
        "values": {"bufferView": len(doc["bufferViews"]) - 1, "byteOffset": 4},
    }
    blob += extra
    doc["buffers"][0]["byteLength"] = len(blob)
    m = load(write(tmp_path, "strip.glb", mm.gltf_bytes(doc, blob, binary=True))).mesh
    assert m.faces.tolist() == [[0, 1, 2], [1, 3, 2]]  # glTF strip order, both CCW
    assert m.positions[3].tolist() == [1.0, 1.0, 0.5]
    assert m.uvs.tolist() == uv.tolist()  # no material: UVs still read (trimesh drops them)
    assert np.allclose(m.normals[0], [0, 0, 1])  # no NORMAL: computed, CCW from +z


# --------------------------------------------------------------------------- errors


def test_no_uvs_is_an_error_only_when_uvs_are_needed(tmp_path):
    path = write(tmp_path, "bare.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(UserError, match="texture coordinates") as err:
        load(path)
    msg = str(err.value)
    assert msg.startswith(WHERE) and "bare.obj" in msg and "re-export" in msg
    m = load(path, need_uvs=False).mesh
    assert m.uvs.tolist() == [[0, 0]] * 3
    assert m.normals.tolist() == [[0, 0, 1]] * 3


def test_nan_names_the_first_bad_vertex(tmp_path, mm):
    text = "v 0 0 0\nv 1 0 0\nv nan 1 0\nvt 0 0\nf 1/1 2/1 3/1\n"
    with pytest.raises(UserError, match=r"NaN or infinite position at vertex 2 \(v 3, vt 1"):
        load(write(tmp_path, "nan.obj", text))
    p, n, uv, f = asymmetric_mesh()
    uv[1, 1] = np.inf
    with pytest.raises(UserError, match=r"texture coordinate at vertex 1 \(PLY vertex 1"):
        load(write(tmp_path, "inf.ply", mm.ply_text(p, n, uv, f)))


def test_supplied_without_tangent_is_an_error(tmp_path, mm):
    with pytest.raises(UserError, match="tangents: mikktspace") as err:
        load(MESHES / "tangent_panel.obj", need_tangents=True)
    assert "tangent_panel.obj" in str(err.value)
    p, n, uv, f = asymmetric_mesh()
    doc, blob = mm.gltf_document([[{"positions": p, "normals": n, "uvs": uv, "faces": f}]])
    path = write(tmp_path, "nt.glb", mm.gltf_bytes(doc, blob, binary=True))
    with pytest.raises(UserError, match=r"no TANGENT attribute on meshes\[0\]\.primitives\[0\]"):
        load(path, need_tangents=True)
    assert load(path).tangents is None


@pytest.mark.parametrize(
    ("name", "content", "match"),
    [
        ("missing.obj", None, "cannot read"),
        ("broken.glb", b"glTF\x02\x00\x00\x00garbage", "not a valid GLB file"),
        ("broken.gltf", b"{not json", "not a valid glTF file"),
        ("broken.obj", "v 0 0 0\nf 1 2 3\n", r"line 2: vertex index 2 is out of range"),
        ("broken.ply", "ply\nformat ascii 1.0\nelement vertex 1\n", "not a valid PLY file"),
        ("points.obj", "v 0 0 0\nv 1 0 0\nvt 0 0\n", "has no faces"),
        ("mesh.stl", "solid x\n", "unsupported extension"),
    ],
)
def test_unreadable_files_are_user_errors(tmp_path, name, content, match):
    path = tmp_path / name
    if content is not None:
        write(tmp_path, name, content)
    with pytest.raises(UserError, match=match) as err:
        load(path)
    msg = str(err.value)
    assert msg.startswith(WHERE + ": ") and name in msg and msg.endswith(".")


# ----------------------------------------------------------------- res/meshes themselves


def test_make_meshes_recreates_committed_files(mm, tmp_path):
    mm.main(["--out", str(tmp_path)])
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(p.name for p in MESHES.iterdir())  # nothing missing, no temp files
    for name in names:
        data = (tmp_path / name).read_bytes()
        assert data == (MESHES / name).read_bytes(), name
        assert len(data) < 200_000, name


def test_mirrored_panel_layout_and_mikktspace_handedness():
    m = load(MESHES / "mirrored_panel.obj").mesh
    assert len(m.positions) == 25 * 17 and len(m.faces) == 2 * 24 * 16
    x, y = m.positions[:, 0], m.positions[:, 1]
    assert x.min() == -1.5 and x.max() == 1.5 and y.min() == -1 and y.max() == 1
    seam = x == 0
    assert seam.sum() == 17 and (m.uvs[seam, 0] == 1).all()
    np.testing.assert_allclose(m.uvs[:, 0], 1 - np.abs(x) / 1.5, atol=1e-6)
    np.testing.assert_allclose(m.uvs[:, 1], (y + 1) / 2, atol=1e-6)
    assert (m.normals[:, 2] > 0.8).all() and m.positions[:, 2].max() == pytest.approx(0.15)
    fresh = mikk(m)
    centre_x = m.positions[m.faces].mean(axis=1)[:, 0]
    assert (fresh[centre_x < 0, :, 3] == 1).all() and (fresh[centre_x > 0, :, 3] == -1).all()
    # the shared seam vertices split, one copy per side: 17 more vertices
    split = split_by_corner_tangents(m.positions, m.normals, m.uvs, m.faces, fresh)
    assert len(split[0]) == len(m.positions) + 17


@pytest.mark.parametrize(
    ("name", "splits"), [("mirrored_seam_cube.obj", 12), ("degenerate_uv.obj", 0)]
)
def test_hard_case_meshes_load_and_give_usable_tangents(name, splits):
    m = load(MESHES / name).mesh
    fresh = mikk(m)
    assert np.isfinite(fresh).all()
    split = split_by_corner_tangents(m.positions, m.normals, m.uvs, m.faces, fresh)
    assert len(split[0]) == len(m.positions) + splits


def test_hard_case_meshes_contain_their_hard_cases():
    uv_mesh = load(MESHES / "degenerate_uv.obj").mesh
    d = uv_mesh.uvs[uv_mesh.faces]
    area = (d[:, 1, 0] - d[:, 0, 0]) * (d[:, 2, 1] - d[:, 0, 1]) - (d[:, 2, 0] - d[:, 0, 0]) * (
        d[:, 1, 1] - d[:, 0, 1]
    )
    assert (np.abs(area) < 1e-12).sum() == 6  # three quads, two triangles each

    tri = load(MESHES / "degenerate_tri.obj").mesh
    c = tri.positions[tri.faces]
    zero = np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1) == 0
    assert zero.sum() == 3

    par = load(MESHES / "tangent_parallel.obj").mesh
    c, t = par.positions[par.faces], par.uvs[par.faces]
    fin = np.isclose(c[:, :, 1], 0).all(axis=1) & (c[:, :, 2].max(axis=1) > 0)
    assert fin.sum() == 4
    for k in np.flatnonzero(fin):
        e1, e2 = c[k, 1] - c[k, 0], c[k, 2] - c[k, 0]
        d1, d2 = t[k, 1] - t[k, 0], t[k, 2] - t[k, 0]
        dp_du = d2[1] * e1 - d1[1] * e2  # times the UV area
        normal = par.normals[par.faces[k, 0]]
        assert np.linalg.norm(np.cross(dp_du, normal)) < 1e-12 * np.linalg.norm(dp_du)


# Regressions from review: each of these once loaded wrongly or crashed.


def _panel_gltf(tmp_path, edit):
    doc = json.loads((DATA / "meshes" / "tangent_panel.gltf").read_text())
    edit(doc)
    path = tmp_path / "edited.gltf"
    path.write_text(json.dumps(doc))
    return path


def test_utf8_bom_does_not_hide_the_first_obj_line(tmp_path):
    body = "v 5 5 5\nv 0 0 0\nv 1 0 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n"
    path = tmp_path / "bom.obj"
    path.write_bytes(b"\xef\xbb\xbf" + body.encode())
    mesh = load_mesh_file(path, "x").mesh
    np.testing.assert_array_equal(mesh.positions[0], [5, 5, 5])


def test_attribute_count_mismatch_is_a_user_error(tmp_path):
    def shorten(doc):
        uv = doc["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_0"]
        doc["accessors"][uv]["count"] -= 1

    with pytest.raises(UserError, match="TEXCOORD_0"):
        load_mesh_file(_panel_gltf(tmp_path, shorten), "x")


def test_malformed_gltf_structure_is_a_user_error(tmp_path):
    path = _panel_gltf(tmp_path, lambda d: d["meshes"][0].__setitem__("primitives", [5]))
    with pytest.raises(UserError, match="not a valid glTF file"):
        load_mesh_file(path, "x")


@pytest.mark.parametrize("corners", [3, 4, 5])
def test_binary_ply_faces_of_one_size_fan_like_the_per_face_rule(tmp_path, corners):
    """Binary faces that all have k corners are read as one array and fanned at once: the
    same triangles, in the same order, as the per-face rule of the ASCII reader."""
    rng = np.random.default_rng(corners)
    nv, nf = 12, 9
    pos = rng.random((nv, 5))  # x y z s t
    polys = np.stack([rng.permutation(nv)[:corners] for _ in range(nf)])
    head = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {nv}\n"
        + "".join(f"property float {c}\n" for c in "xyzst")
        + f"element face {nf}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    body = pos.astype("<f4").tobytes()
    for poly in polys:
        body += struct.pack(f"<B{corners}i", corners, *poly)
    m = load(write(tmp_path, "fan.ply", head.encode() + body)).mesh
    want = [[int(p[0]), int(p[i]), int(p[i + 1])] for p in polys for i in range(1, corners - 1)]
    assert m.faces.tolist() == want
    bad = bytearray(body)
    struct.pack_into("<i", bad, nv * 20 + 5 * (1 + 4 * corners) + 1 + 4, nv)  # face 5, corner 1
    with pytest.raises(UserError, match="face 5 indexes outside the 12 vertices"):
        load(write(tmp_path, "bad.ply", head.encode() + bytes(bad)))


@pytest.mark.parametrize(
    ("uri", "match"),
    [
        ("data:application/octet-stream,AAAA", r"buffers\[0\] has a data: URI that is not base64"),
        ("data:application/octet-stream;base64,@@@@", r"buffers\[0\] has a bad base64 data: URI"),
    ],
)
def test_gltf_buffer_data_uri_errors_name_the_buffer(tmp_path, uri, match):
    doc = json.loads((MESHES / "tangent_panel.gltf").read_text())
    doc["buffers"][0]["uri"] = uri
    with pytest.raises(UserError, match=match):
        load(write(tmp_path, "m.gltf", json.dumps(doc)))


def test_gltf_uv_set_follows_the_base_colour_when_there_is_no_normal_map(tmp_path):
    """A material whose only texture reads TEXCOORD_1 gets TEXCOORD_1 (here: the positions'
    x and y, so the two sets differ), not TEXCOORD_0."""
    doc = json.loads((MESHES / "tangent_panel.gltf").read_text())
    prim = doc["meshes"][0]["primitives"][0]
    blob = base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1])
    uv1 = gltf_raw_accessor(doc, blob, prim["attributes"]["POSITION"])[:, :2].astype("<f4")
    uri = "data:application/octet-stream;base64," + base64.b64encode(uv1.tobytes()).decode()
    doc["buffers"].append({"byteLength": uv1.nbytes, "uri": uri})
    doc["bufferViews"].append({"buffer": 1, "byteOffset": 0, "byteLength": uv1.nbytes})
    view = len(doc["bufferViews"]) - 1
    doc["accessors"].append({"bufferView": view, "componentType": 5126, "count": len(uv1),
                             "type": "VEC2"})  # fmt: skip
    prim["attributes"]["TEXCOORD_1"] = len(doc["accessors"]) - 1
    doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0, "texCoord": 1}}}]
    prim["material"] = 0
    m = load(write(tmp_path, "m.gltf", json.dumps(doc))).mesh
    np.testing.assert_allclose(m.uvs[:, 0], m.positions[:, 0], atol=1e-6)
    np.testing.assert_allclose(m.uvs[:, 1], 1 - m.positions[:, 1], atol=1e-6)
    doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["texCoord"] = 0
    m0 = load(write(tmp_path, "m0.gltf", json.dumps(doc))).mesh
    assert not np.allclose(m0.uvs[:, 0], m0.positions[:, 0], atol=1e-3)
