"""Texels mean the same thing whatever file they come from (PNG, EXR, constant, DirectX)."""

from __future__ import annotations

import numpy as np
import OpenEXR
import pytest
import yaml
from conftest import TEXTURES, scene_dict
from PIL import Image

from nmcompare.core.conventions import decode_normals, srgb_to_linear
from nmcompare.core.errors import UserError
from nmcompare.io.textures import load_albedo, load_normal_map
from nmcompare.rendering.renderer import mode_normals
from nmcompare.scene.config import load_config
from nmcompare.scene.prepare import prepare_objects

PNG = TEXTURES / "cube_normal.png"


def png_texels():
    with Image.open(PNG) as image:
        return np.asarray(image, np.float32) / 255.0


def write_exr(path, pixels):
    with OpenEXR.File({"type": OpenEXR.scanlineimage}, {"RGB": pixels.astype(np.float32)}) as f:
        f.write(str(path))
    return path


def test_float_exr_normal_map_equals_the_png(tmp_path):
    exr = write_exr(tmp_path / "n.exr", png_texels())
    a = load_normal_map("n.exr", exr, "x", "opengl", 1.0)
    b = load_normal_map("n.png", PNG, "x", "opengl", 1.0)
    np.testing.assert_array_equal(a, b)


def test_directx_map_read_as_directx_equals_the_opengl_map(tmp_path):
    texels = png_texels()
    texels[..., 1] = 1.0 - texels[..., 1]
    dx = write_exr(tmp_path / "dx.exr", texels)
    a = load_normal_map("dx.exr", dx, "x", "directx", 1.0)
    b = load_normal_map("n.png", PNG, "x", "opengl", 1.0)
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_normal_scale_scales_x_and_y():
    texel = [0.7, 0.4, 0.9]
    scaled = decode_normals(load_normal_map(texel, None, "x", "opengl", 2.0), normalize=False)
    plain = decode_normals(np.array(texel), normalize=False)
    np.testing.assert_allclose(scaled[0, 0], [2 * plain[0], 2 * plain[1], plain[2]], atol=1e-6)


def test_albedo_png_is_linearised_once():
    with Image.open(TEXTURES / "cube_diffuse.png") as image:
        srgb = np.asarray(image, np.float32) / 255.0
    linear = load_albedo("d.png", TEXTURES / "cube_diffuse.png", "x")
    np.testing.assert_allclose(linear, srgb_to_linear(srgb), atol=1e-6)


def test_zero_texel_is_a_clear_error():
    with pytest.raises(UserError, match="zero vector"):
        load_normal_map([0.5, 0.5, 0.5], None, "scene.yaml: objects[0].normal_map", "opengl", 1)


def test_directx_scene_renders_the_same_normals(tmp_path):
    """End to end: a DirectX copy of the map, declared directx, gives identical tbn normals."""
    texels = png_texels()
    texels[..., 1] = 1.0 - texels[..., 1]
    write_exr(tmp_path / "dx.exr", texels)
    normals = []
    for map_, convention in ((str(PNG), "opengl"), ("dx.exr", "directx")):
        scene = scene_dict()
        scene["objects"][0].update(normal_map=map_, normal_convention=convention)
        path = tmp_path / f"{convention}.yaml"
        path.write_text(yaml.safe_dump(scene))
        config = load_config(path)
        _, out = mode_normals(config, prepare_objects(config), ["tbn"])
        normals.append(out["tbn"]["normal"])
    np.testing.assert_allclose(normals[0], normals[1], atol=1e-6)
    assert np.abs(normals[0]).sum() > 100


def test_16_bit_png_keeps_16_bits(tmp_path):
    import png

    from nmcompare.io.textures import read_image

    rng = np.random.default_rng(0)
    values = rng.integers(0, 65536, size=(6, 5, 3), dtype=np.uint16)
    path = tmp_path / "n16.png"
    png.from_array(values.reshape(6, 15), "RGB;16").save(str(path))
    pixels, linear = read_image(path, "x")
    assert not linear and pixels.shape == (6, 5, 3)
    np.testing.assert_allclose(pixels, values / 65535.0, atol=1e-7)
