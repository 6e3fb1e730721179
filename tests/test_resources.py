"""The committed brick textures: reproducible, and a normal map that matches its own bricks."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from nmcompare.core.conventions import decode_normals
from nmcompare.data import ROOT as DATA

RES = Path(__file__).resolve().parents[1] / "res"
TEXTURES = DATA / "textures"
NAMES = ("cube_diffuse.png", "cube_normal.png")


@pytest.fixture(scope="module")
def mt():
    """res/make_textures.py imported as a module."""
    spec = importlib.util.spec_from_file_location("make_textures", RES / "make_textures.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def geometry(mt):
    return mt.geometry()


@pytest.fixture(scope="module")
def normals():
    texels = np.asarray(Image.open(TEXTURES / "cube_normal.png").convert("RGB")) / 255.0
    return decode_normals(texels)


def test_script_recreates_committed_files(mt, tmp_path):
    mt.main(["--out", str(tmp_path)])
    for name in NAMES:
        assert (tmp_path / name).read_bytes() == (TEXTURES / name).read_bytes(), name
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(NAMES)  # no temporary left


def test_textures_are_512_rgb(mt):
    for name in NAMES:
        with Image.open(TEXTURES / name) as im:
            assert im.mode == "RGB"
            assert im.size == (mt.SIZE, mt.SIZE) == (512, 512)


def test_normal_map_is_bluish(normals):
    assert normals[..., 2].mean() > 0.8
    assert normals[..., 2].min() > 0.0


def test_upper_edges_green_lower_edges_not(geometry, normals):
    lay, _ = geometry
    ny = normals[..., 1]
    assert lay["top_edge"].sum() > 1000 and lay["bottom_edge"].sum() > 1000
    assert ny[lay["top_edge"]].mean() > 0.2  # going up leaves the brick: tilted toward +y
    assert ny[lay["bottom_edge"]].mean() < -0.2


def test_left_edges_face_minus_x_right_edges_plus_x(geometry, normals):
    lay, _ = geometry
    nx = normals[..., 0]
    assert nx[lay["left_edge"]].mean() < -0.2
    assert nx[lay["right_edge"]].mean() > 0.2


def test_top_edge_sits_at_the_top_of_each_brick(mt, geometry):
    """Guards the layout the edge test relies on: top-edge texels lie above bottom-edge ones."""
    lay, h = geometry
    rows = np.arange(mt.SIZE)[:, None] % mt.BRICK_H * np.ones((1, mt.SIZE))
    assert rows[lay["top_edge"]].max() < mt.BRICK_H / 2 < rows[lay["bottom_edge"]].min()
    assert h[lay["mortar"]].mean() < h[lay["brick"]].mean() - 0.5 * mt.DEPTH


def test_normals_follow_height_gradient(geometry, normals):
    """n_x has the sign of -dh/dx and n_y that of -dh/dy with y measured image-up."""
    _, h = geometry
    dh_dx = np.roll(h, -1, axis=1) - np.roll(h, 1, axis=1)
    dh_dup = np.roll(h, 1, axis=0) - np.roll(h, -1, axis=0)  # row 0 is the top
    for n, grad in ((normals[..., 0], dh_dx), (normals[..., 1], dh_dup)):
        steep = np.abs(grad) > 0.2
        assert steep.sum() > 5000
        assert np.mean(np.sign(n[steep]) == -np.sign(grad[steep])) > 0.99


def test_normals_match_script_within_quantisation(mt, geometry, normals):
    _, h = geometry
    assert np.abs(normals - mt.normals_from_height(h)).max() < 0.02


def test_albedo_is_brick_coloured(geometry):
    lay, _ = geometry
    rgb = np.asarray(Image.open(TEXTURES / "cube_diffuse.png").convert("RGB"), dtype=np.float64)
    bricks, mortar = rgb[lay["brick"] & (lay["dist"] > 10)], rgb[lay["mortar"]]
    assert bricks[:, 0].mean() > bricks[:, 2].mean() + 40
    assert np.ptp(mortar.mean(axis=0)) < 15  # grey
    assert mortar.mean() > bricks.mean()  # lighter than the bricks
    per_brick = [rgb[lay["brick_id"] == i].mean() for i in range(32)]
    assert np.std(per_brick) > 3  # bricks vary
