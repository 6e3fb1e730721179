"""Production sizes: convexity by convex hull, textures in float32 with one pixel limit, and
every unreadable texture file a clear error."""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

import numpy as np
import OpenEXR
import pytest
import trimesh
from PIL import Image

from nmcompare.core import meshes
from nmcompare.core.conventions import srgb_to_linear, texel_table
from nmcompare.core.errors import UserError
from nmcompare.core.meshes import Mesh, is_convex
from nmcompare.io.textures import (
    MAX_IMAGE_SIZE,
    MAX_TEXTURE_PIXELS,
    PNG_SIGNATURE,
    load_albedo,
    load_normal_map,
)

# ---------------------------------------------------------------------------------------
# Convexity


def brute_force_is_convex(mesh: Mesh, rel_tol: float = 1e-6) -> bool:
    """The original vertices x faces rule, kept as the reference the hull version must match."""
    p = mesh.corner_positions
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    lengths = np.linalg.norm(n, axis=1)
    extent = np.ptp(mesh.positions, axis=0).max() or 1.0
    keep = lengths > meshes.NEEDLE_AREA * extent**2
    n = n[keep] / lengths[keep, None]
    offsets = np.einsum("fi,fi->f", n, p[keep, 0])
    heights = mesh.positions @ n.T - offsets[None, :]
    return bool(np.all(heights <= rel_tol * extent))


def make_mesh(positions, faces) -> Mesh:
    positions = np.asarray(positions, np.float64)
    v = len(positions)
    normals = np.tile([0.0, 0.0, 1.0], (v, 1))
    return Mesh(positions, normals, np.zeros((v, 2)), np.asarray(faces, np.int64).reshape(-1, 3))


def voxels(cells) -> Mesh:
    """The outer surface of a union of unit voxels, each exposed face two outward triangles."""
    cells = {tuple(c) for c in cells}
    unit = meshes.cube()
    positions, faces = [], []
    for cell in sorted(cells):
        for k, (_, normal, _) in enumerate(meshes.CUBE_FACES):
            if tuple(np.add(cell, normal)) in cells:
                continue  # an inner wall
            for tri in unit.faces[2 * k : 2 * k + 2]:
                faces.append(np.arange(3) + len(positions))
                positions += list(unit.positions[tri] * 0.5 + np.add(cell, 0.5))
    return make_mesh(positions, faces)


def from_trimesh(m: trimesh.Trimesh) -> Mesh:
    return make_mesh(m.vertices, m.faces)


def sphere(subdivisions=3) -> Mesh:
    return from_trimesh(trimesh.creation.icosphere(subdivisions=subdivisions))


def hemisphere() -> Mesh:
    m = trimesh.creation.icosphere(subdivisions=3)
    upper = m.triangles_center[:, 2] > 0
    return from_trimesh(m.submesh([np.flatnonzero(upper)], append=True))


def flat_panel() -> Mesh:
    g = np.linspace(-1.0, 1.0, 6)
    x, y = np.meshgrid(g, g)
    positions = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    faces = []
    for i in range(5):
        for j in range(5):
            a = i * 6 + j
            faces += [(a, a + 1, a + 7), (a, a + 7, a + 6)]
    return make_mesh(positions, faces)


CONVEX = {
    "cube": meshes.cube,
    "sphere": sphere,
    "hemisphere (open shell)": hemisphere,
    "flat panel": flat_panel,
    "cube of voxels": lambda: voxels(
        [(i, j, k) for i in range(2) for j in range(2) for k in (0, 1)]
    ),
}
CONCAVE = {
    "L-shape": lambda: voxels([(0, 0, 0), (1, 0, 0), (0, 1, 0)]),
    "cube with a dent": lambda: voxels(
        [(i, j, k) for i in range(3) for j in range(3) for k in range(3) if (i, j, k) != (1, 1, 2)]
    ),
    "two disjoint cubes": lambda: voxels([(0, 0, 0), (3, 0, 0)]),
    "inverted cube": lambda: make_mesh(meshes.cube().positions, meshes.cube().faces[:, ::-1]),
}


@pytest.fixture(params=["hull", "direct"])
def convexity_path(request, monkeypatch):
    """Each test below on both paths of `is_convex`: Qhull's climb, and the direct test that
    small meshes take (`BRUTE_FORCE_ENTRIES`)."""
    from nmcompare.core import meshes

    monkeypatch.setattr(meshes, "BRUTE_FORCE_ENTRIES", 0 if request.param == "hull" else 1 << 40)
    return request.param


@pytest.mark.parametrize("name", CONVEX)
def test_convex_meshes_are_convex(name, convexity_path):
    mesh = CONVEX[name]()
    assert is_convex(mesh) and brute_force_is_convex(mesh)


@pytest.mark.parametrize("name", CONCAVE)
def test_concave_meshes_are_not_convex(name, convexity_path):
    mesh = CONCAVE[name]()
    assert not is_convex(mesh) and not brute_force_is_convex(mesh)


def test_degenerate_triangles_are_skipped():
    cube = meshes.cube()
    extra = np.array([[0, 0, 1], [5, 5, 5], [2, 3, 2]])  # repeated corners: zero area
    mesh = make_mesh(cube.positions, np.concatenate([cube.faces, extra]))
    assert is_convex(mesh)
    collinear = make_mesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]])
    assert is_convex(collinear) and brute_force_is_convex(collinear)


def test_a_uv_sphere_with_needle_pole_rows_is_convex(monkeypatch):
    """A UV sphere keeps one vertex per segment at each pole. At the south pole they differ
    by rounding (sin(pi) = 1.2e-16), so the pole row's faces are needles whose normals are
    noise. They take part as corners only, and the sphere is convex."""
    rings, segments = 60, 80
    theta = np.linspace(0.0, np.pi, rings + 1)
    phi = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    t, f = np.meshgrid(theta, phi, indexing="ij")
    points = np.stack([np.sin(t) * np.cos(f), np.sin(t) * np.sin(f), np.cos(t)], -1)
    idx = np.arange((rings + 1) * (segments + 1)).reshape(rings + 1, segments + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])
    mesh = make_mesh(points.reshape(-1, 3), faces)
    assert is_convex(mesh) and brute_force_is_convex(mesh)
    monkeypatch.setattr(meshes, "NEEDLE_AREA", 0.0)  # asking the needles' noisy planes
    assert not is_convex(mesh)
    monkeypatch.undo()
    dented = mesh.positions.copy()
    dented[idx[rings // 2, 5]] *= 0.9  # one equator vertex pushed in
    assert not is_convex(make_mesh(dented, faces))


def test_fewer_than_four_points_and_a_single_triangle():
    tri = make_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    assert is_convex(tri)
    both = make_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 1]])
    assert is_convex(both)  # flat: every vertex lies on both planes


def test_flat_set_with_a_bent_triangle_is_not_convex():
    panel = flat_panel()
    positions = panel.positions.copy()
    positions[14, 2] = 0.3  # one interior vertex lifted: a tent, concave around it
    bent = make_mesh(positions, panel.faces)
    assert not is_convex(bent) and not brute_force_is_convex(bent)


def test_200k_triangle_sphere_is_convex_and_a_dent_is_found(monkeypatch):
    m = trimesh.creation.uv_sphere(count=[320, 320])
    assert len(m.faces) > 200_000
    mesh = from_trimesh(m)
    assert is_convex(mesh)
    positions = mesh.positions.copy()
    positions[len(positions) // 3 + 7] *= 0.99  # one vertex pushed 1% inward
    assert not is_convex(make_mesh(positions, mesh.faces))  # found by the quick search
    monkeypatch.setattr(meshes, "_quick_refutation", lambda *args, **kwargs: False)
    assert not is_convex(make_mesh(positions, mesh.faces))  # found by the hull climb alone


def random_meshes(count=300, seed=7):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        points = rng.normal(size=(int(rng.integers(5, 40)), 3)) * rng.uniform(0.1, 10, size=3)
        hull = trimesh.convex.convex_hull(points)
        positions, faces = np.array(hull.vertices), np.array(hull.faces)
        kind = rng.integers(0, 5)
        if kind == 1:  # some vertices moved in or out by amounts around the tolerance
            extent = np.ptp(positions, axis=0).max()
            which = rng.random(len(positions)) < 0.3
            scale = 10.0 ** rng.uniform(-9, -3, size=which.sum()) * extent
            positions[which] += rng.normal(size=(which.sum(), 3)) * scale[:, None]
        elif kind == 2:  # a few faces flipped
            flip = rng.random(len(faces)) < 0.1
            faces[flip] = faces[flip][:, ::-1]
        elif kind == 3:  # an extra vertex no face uses, inside or outside
            positions = np.vstack([positions, positions.mean(0) + rng.normal(size=3)])
        elif kind == 4:  # a random soup
            positions = rng.normal(size=(12, 3))
            faces = rng.integers(0, 12, size=(8, 3))
        yield make_mesh(positions, faces)


@pytest.mark.parametrize("quick", [True, False], ids=["with quick refutation", "hull only"])
def test_hull_version_agrees_with_brute_force_on_random_meshes(quick, monkeypatch):
    if not quick:  # every verdict from the hull climb alone
        monkeypatch.setattr(meshes, "_quick_refutation", lambda *args, **kwargs: False)
    results = [(is_convex(m), brute_force_is_convex(m)) for m in random_meshes()]
    assert all(a == b for a, b in results)
    verdicts = [a for a, _ in results]
    assert 50 < sum(verdicts) < len(verdicts) - 50  # both answers well represented


# ---------------------------------------------------------------------------------------
# Textures: float32 from decode, one pixel limit, every unreadable file one sentence

WHERE = "scene.yaml: objects[0].albedo"


def write_png(path, pixels: np.ndarray) -> Path:
    Image.fromarray(pixels).save(path)
    return path


def loaders():
    return {
        "albedo": lambda p: load_albedo(p.name, p, WHERE),
        "normal_map": lambda p: load_normal_map(p.name, p, WHERE, "opengl", 1.0),
    }


def png_header(width, height, depth=8, colour=2) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)
    chunk = struct.pack(">I", 13) + b"IHDR" + ihdr
    return PNG_SIGNATURE + chunk + struct.pack(">I", zlib.crc32(chunk[4:]))


def assert_user_error(load, path, *words):
    with pytest.raises(UserError) as info:
        load(path)
    message = str(info.value)
    assert message.startswith(WHERE) and str(path) in message, message
    for word in words:
        assert word in message, message
    assert message.count(". ") == 0 and message.endswith("."), message  # one sentence


@pytest.mark.parametrize("loader", ["albedo", "normal_map"])
def test_truncated_png_names_the_file(tmp_path, loader):
    good = write_png(tmp_path / "good.png", np.full((8, 8, 3), 128, np.uint8))
    bad = tmp_path / "cut.png"
    bad.write_bytes(good.read_bytes()[:20])
    assert_user_error(loaders()[loader], bad, "truncated", "re-export")
    half = tmp_path / "half.png"
    half.write_bytes(good.read_bytes()[:40])  # a whole header, no pixel data
    assert_user_error(loaders()[loader], half, "cannot read", "re-save")


@pytest.mark.parametrize("loader", ["albedo", "normal_map"])
def test_fifo_is_refused_without_opening_it(tmp_path, loader):
    fifo = tmp_path / "map.png"
    os.mkfifo(fifo)  # opening it for reading would block until a writer comes
    assert_user_error(loaders()[loader], fifo, "FIFO", "point it at")


@pytest.mark.parametrize("loader", ["albedo", "normal_map"])
def test_directory_empty_file_and_missing_file(tmp_path, loader):
    load = loaders()[loader]
    folder = tmp_path / "textures.png"
    folder.mkdir()
    assert_user_error(load, folder, "is a directory")
    empty = tmp_path / "empty.png"
    empty.touch()
    assert_user_error(load, empty, "empty")
    assert_user_error(load, tmp_path / "missing.png", "not found")


@pytest.mark.parametrize("loader", ["albedo", "normal_map"])
def test_corrupt_exr_is_one_sentence(tmp_path, loader):
    good = tmp_path / "good.exr"
    with OpenEXR.File(
        {"type": OpenEXR.scanlineimage}, {"RGB": np.ones((4, 4, 3), np.float32)}
    ) as f:
        f.write(str(good))
    bad = tmp_path / "bad.exr"
    bad.write_bytes(good.read_bytes()[:60])
    assert_user_error(loaders()[loader], bad, "cannot read EXR", "re-save")


@pytest.mark.parametrize(("depth", "colour"), [(8, 2), (16, 2), (8, 0), (16, 6)])
def test_one_pixel_limit_for_every_png_depth_from_the_header(tmp_path, depth, colour):
    side = MAX_IMAGE_SIZE + 1
    path = tmp_path / "huge.png"
    path.write_bytes(png_header(side, side, depth, colour))  # header only: nothing to decode
    assert_user_error(loaders()["albedo"], path, f"{side}x{side}", str(MAX_TEXTURE_PIXELS))


def test_pixel_limit_for_jpeg_and_exr(tmp_path, monkeypatch):
    import nmcompare.io.textures as textures

    monkeypatch.setattr(textures, "MAX_TEXTURE_PIXELS", 8 * 8 - 1)  # the same check, small
    jpeg = tmp_path / "a.jpg"
    Image.fromarray(np.full((8, 8, 3), 100, np.uint8)).save(jpeg)
    assert_user_error(loaders()["albedo"], jpeg, "8x8", "downscale")
    exr = tmp_path / "a.exr"
    with OpenEXR.File(
        {"type": OpenEXR.scanlineimage}, {"RGB": np.ones((8, 8, 3), np.float32)}
    ) as f:
        f.write(str(exr))
    assert_user_error(loaders()["normal_map"], exr, "8x8", "downscale")


def test_pillow_bomb_check_does_not_refuse_what_the_limit_allows(tmp_path, monkeypatch):
    from PIL import Image as PILImage

    monkeypatch.setattr(PILImage, "MAX_IMAGE_PIXELS", 10)  # Pillow alone would refuse 8x8
    path = write_png(tmp_path / "a.png", np.full((8, 8, 3), 255, np.uint8))
    assert load_albedo("a.png", path, WHERE).shape == (8, 8, 3)
    assert PILImage.MAX_IMAGE_PIXELS == 10  # restored after the load


def test_texels_are_float32_through_the_sRGB_table():
    codes = np.arange(256, dtype=np.uint8).reshape(16, 16, 1)
    table = texel_table(8, srgb=True)
    assert table.dtype == np.float32 and table.shape == (256,)
    np.testing.assert_allclose(table, srgb_to_linear(np.arange(256) / 255), rtol=1e-6, atol=1e-9)
    wide = texel_table(16, srgb=True)
    assert wide.shape == (65536,) and wide[65535] == 1.0 and wide[257 * 128] == table[128]
    assert table[codes].dtype == np.float32


def test_16_bit_albedo_and_grey_albedo_and_rgba(tmp_path):
    import png

    values = np.array([[[0, 32768, 65535], [1000, 2000, 3000]]], np.uint16)
    path = tmp_path / "a16.png"
    png.from_array(values.reshape(1, 6), "RGB;16").save(str(path))
    albedo = load_albedo("a16.png", path, WHERE)
    assert albedo.dtype == np.float32
    np.testing.assert_allclose(albedo, srgb_to_linear(values / 65535.0), rtol=1e-6)
    grey = write_png(tmp_path / "g.png", np.array([[0, 128, 255]], np.uint8))
    g = load_albedo("g.png", grey, WHERE)
    assert g.shape == (1, 3, 3) and g.dtype == np.float32
    np.testing.assert_allclose(g[0, :, 1], srgb_to_linear(np.array([0, 128, 255]) / 255), 1e-6)
    rgba = write_png(tmp_path / "rgba.png", np.array([[[10, 20, 30, 0]]], np.uint8))
    np.testing.assert_allclose(
        load_albedo("rgba.png", rgba, WHERE)[0, 0], srgb_to_linear(np.array([10, 20, 30]) / 255)
    )


def paeth_png16(path, img: np.ndarray) -> Path:
    """A 16-bit RGB PNG whose every row uses the Paeth filter, as image editors write them."""
    h, w, c = img.shape
    raw = img.astype(">u2").view(np.uint8).reshape(h, w * c * 2).astype(np.int16)
    bpp = c * 2
    a, b, cc = (np.zeros_like(raw) for _ in range(3))
    a[:, bpp:], b[1:], cc[1:, bpp:] = raw[:, :-bpp], raw[:-1], raw[:-1, :-bpp]
    p = a + b - cc
    pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - cc)
    pred = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, cc))
    rows = np.concatenate([np.full((h, 1), 4, np.int16), (raw - pred) % 256], axis=1)

    def chunk(kind, data):
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", w, h, 16, 2, 0, 0, 0)
    idat = zlib.compress(rows.astype(np.uint8).tobytes())
    path.write_bytes(
        PNG_SIGNATURE + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")
    )
    return path


def test_16_bit_normal_map_with_paeth_filter_reads_every_code(tmp_path):
    """The fast 16-bit reader must unfilter exactly what pypng, the slow reference, reads."""
    import png

    rng = np.random.default_rng(3)
    values = rng.integers(0, 65536, size=(9, 7, 3), dtype=np.uint16)
    values[..., 2] = 65535  # no zero vectors
    path = paeth_png16(tmp_path / "n16.png", values)
    _, _, rows, _ = png.Reader(filename=str(path)).asDirect()
    np.testing.assert_array_equal(np.vstack(list(map(np.uint16, rows))).reshape(9, 7, 3), values)
    out = load_normal_map("n16.png", path, WHERE, "directx", 1.0)
    expected = values / 65535.0
    expected[..., 1] = 1.0 - expected[..., 1]
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, expected, atol=1e-7)
