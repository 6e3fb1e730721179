"""The relief a normal map stands for: height integration, world scale, displaced geometry,
and the `displaced` mode against `tbn`."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from nmcompare import relief
from nmcompare.conventions import FLAT_TEXEL, decode_normals

RES = Path(__file__).resolve().parents[1] / "res"


@pytest.fixture(scope="module")
def mt():
    spec = importlib.util.spec_from_file_location("make_textures", RES / "make_textures.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _centred(h):
    return np.asarray(h, np.float64) - np.mean(h)


# -- integration -----------------------------------------------------------------------------


def test_brick_map_integrates_to_the_height_it_was_made_from(mt):
    """The committed 8-bit map against make_textures' float64 height: measured RMS 0.0052
    texels, max 0.023 (8-bit rounding of the slopes), residual 0.13 degrees."""
    texels = np.asarray(Image.open(RES / "texture" / "cube_normal.png").convert("RGB")) / 255.0
    field = relief.integrate_normal_map(texels)
    assert field.height.dtype == np.float32 and field.height.min() == 0.0
    error = _centred(field.height) - _centred(mt.height())
    assert np.sqrt(np.mean(error**2)) < 0.01
    assert np.abs(error).max() < 0.05
    assert 0.05 < field.residual_deg < 0.3  # 8-bit slopes are not exactly integrable


def test_brick_slopes_unquantised_integrate_almost_exactly(mt):
    """Float texels: all that is lost is the Nyquist rows/columns (measured RMS 4.3e-5,
    residual 9e-6 degrees)."""
    texels = mt.normals_from_height(mt.height()) * 0.5 + 0.5
    field = relief.integrate_normal_map(texels)
    error = _centred(field.height) - _centred(mt.height())
    assert np.sqrt(np.mean(error**2)) < 2e-4
    assert field.residual_deg < 1e-4


def test_sum_of_sines_round_trips_through_encode_and_integrate():
    rows, cols = 96, 128
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64)
    h = (
        3.0 * np.sin(2 * np.pi * 3 * x / cols)
        + 2.0 * np.cos(2 * np.pi * (2 * y / rows + 5 * x / cols))
        + 0.5 * np.sin(2 * np.pi * 11 * y / rows + 1.0)
    )
    texels = relief.encode_height(h)
    field = relief.integrate_normal_map(texels.astype(np.float64))
    error = _centred(field.height) - _centred(h)
    assert np.sqrt(np.mean(error**2)) < 1e-5  # float32 texels: measured 5.4e-7
    assert field.residual_deg < 1e-4  # measured 8e-6


def test_green_is_up_in_the_image():
    """A map whose normals lean toward +v (green > 0.5) is a height falling toward image up:
    rows nearer the top (row 0) are lower."""
    rows = 64
    y = np.arange(rows, dtype=np.float64)[:, None] * np.ones((1, 8))
    h = 2.0 * np.sin(2 * np.pi * y / rows)  # rises with row (toward image down)
    texels = relief.encode_height(h)
    middle = texels[rows // 2 - 2 : rows // 2 + 2]  # falling part of the sine: d h / d row < 0
    assert (middle[..., 1] < 0.5).all()
    field = relief.integrate_normal_map(texels)
    assert np.corrcoef(field.height[:, 0], h[:, 0])[0, 1] > 0.999


def test_flat_map_gives_a_flat_relief():
    texels = np.broadcast_to(np.array(FLAT_TEXEL, np.float32), (64, 48, 3))
    field = relief.integrate_normal_map(texels)
    assert np.abs(field.height).max() < 1e-6 and field.residual_deg < 1e-6
    const = relief.integrate_normal_map(np.array([[FLAT_TEXEL]], np.float32))
    assert np.abs(const.height).max() < 1e-6


def test_decoded_normals_follow_the_conventions_module():
    texels = relief.encode_height(np.outer(np.arange(8.0), np.ones(8)) % 3)
    du, drow = relief.slopes(texels)
    n = decode_normals(texels)
    assert np.allclose(du, -n[..., 0] / n[..., 2], atol=1e-6)
    assert np.allclose(drow, n[..., 1] / n[..., 2], atol=1e-6)
