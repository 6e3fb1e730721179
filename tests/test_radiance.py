"""Radiance checked against closed forms, on real Mitsuba renders (llvm_ad_rgb, CPU).

Noise-free by construction: a single convex cube under one directional light, so with
max_depth 2 the path tracer's estimate is exact for every sample (a delta light is only
reached by emitter sampling, with MIS weight 1), and face interiors are uniform.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import TEXTURES, scene_dict

from nmcompare.core.conventions import encode_normals
from nmcompare.core.meshes import CUBE_FACES
from nmcompare.rendering.renderer import render
from nmcompare.scene.config import load_config

ALBEDO = np.array([0.6, 0.5, 0.4])
IRRADIANCE = np.array([2.0, 1.5, 1.0])
LIGHT_DIR = np.array([-0.5, -0.8, -0.6])  # travels toward -x, -y, -z: lights +x, +y, +z faces
TILT = np.array([0.25, 0.2, 0.95])  # tangent-space normal of the constant texel


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def face_interiors(result, shrink: int = 2):
    """{cube face index: (H, W) mask of pixels at least `shrink` px inside that face}."""
    face = np.where(result.first_hit.prim_id >= 0, result.first_hit.prim_id // 2, -1)
    h, w = face.shape
    masks = {}
    for k in np.unique(face[face >= 0]):
        mask = face == k
        padded = np.pad(mask, shrink, constant_values=False)  # outside the image: not inside
        inner = mask.copy()
        for dy in range(2 * shrink + 1):
            for dx in range(2 * shrink + 1):
                inner &= padded[dy : dy + h, dx : dx + w]
        if inner.sum() >= 20:
            masks[int(k)] = inner
    return masks


def shadow_terminator(n_local, wo_local):
    """Estevez et al. 2019, as in Mitsuba's normalmap_helpers.h."""

    def tan2(v):
        return (1.0 - v[2] ** 2) / v[2] ** 2

    alpha2 = min(0.125 * tan2(n_local), 1.0)
    return 2.0 / (1.0 + np.sqrt(1.0 + alpha2 * tan2(wo_local)))


def expected_radiance(mode: str, face: int, shadowing: bool) -> np.ndarray:
    _, n, t = CUBE_FACES[face]
    n, t = np.array(n, float), np.array(t, float)
    b = np.cross(n, t)  # every cube face has w = +1
    m = unit(TILT)
    l_dir = -unit(LIGHT_DIR)
    world = unit(m) if mode == "no_tangent" else unit(t * m[0] + b * m[1] + n * m[2])
    factor = 1.0
    if mode == "mitsuba" and shadowing:
        wo_local = np.array([l_dir @ t, l_dir @ b, l_dir @ n])
        factor = shadow_terminator(m, wo_local)
    return ALBEDO / np.pi * IRRADIANCE * max(0.0, world @ l_dir) * factor


def tilted_scene(write_scene, shadowing: bool):
    scene = scene_dict(
        objects=[
            {
                "mesh": "cube",
                "albedo": ALBEDO.tolist(),
                "normal_map": encode_normals(unit(TILT)).tolist(),
            }
        ],
        lights=[
            {
                "type": "directional",
                "direction": LIGHT_DIR.tolist(),
                "irradiance": IRRADIANCE.tolist(),
            }
        ],
        mitsuba={"use_shadowing_function": shadowing},
        modes=["no_tangent", "mitsuba", "tbn"],
    )
    scene["camera"].update(width=72, height=72)
    scene["render"]["spp"] = 2
    return load_config(write_scene(scene))


@pytest.mark.parametrize("shadowing", [False, True])
def test_tilted_texel_matches_lambert_per_face(write_scene, shadowing):
    result = render(tilted_scene(write_scene, shadowing))
    interiors = face_interiors(result)
    assert sorted(interiors) == [0, 2, 4], "the camera should see the +x, +y and +z faces"
    for mode, image in result.modes.items():
        for face, mask in interiors.items():
            measured = image.radiance[mask].mean(axis=0)
            expected = expected_radiance(mode, face, shadowing)
            np.testing.assert_allclose(
                measured, expected, rtol=1e-3, err_msg=f"{mode}, face {CUBE_FACES[face][0]}"
            )


def test_no_tangent_lights_every_face_alike(write_scene):
    """The lab's left image: without tangent space every face gets the same normal."""
    result = render(tilted_scene(write_scene, shadowing=False))
    image = result.modes["no_tangent"]
    means = [image.radiance[m].mean(axis=0) for m in face_interiors(result).values()]
    np.testing.assert_allclose(means, [means[0]] * len(means), rtol=1e-4)
    tbn = result.modes["tbn"]
    tbn_means = [tbn.radiance[m].mean(axis=0)[0] for m in face_interiors(result).values()]
    assert np.ptp(tbn_means) > 0.05 * max(tbn_means), "tbn faces should differ"


def test_flat_texel_reproduces_flat(write_scene):
    """A texel decoding to exactly (0, 0, 1) changes nothing, with every light type."""
    scene = scene_dict(
        objects=[
            {
                "mesh": "cube",
                "albedo": str(TEXTURES / "cube_diffuse.png"),
                "normal_map": [0.5, 0.5, 1.0],
            }
        ],
        lights=[
            {"type": "point", "position": [2.0, 3.0, 2.0], "intensity": [30.0, 30.0, 30.0]},
            {"type": "directional", "direction": [-1.0, -1.0, -0.5]},
            {"type": "constant", "radiance": [0.05, 0.05, 0.05]},
        ],
        modes=["flat", "mitsuba", "tbn"],
    )
    result = render(load_config(write_scene(scene)))
    flat = result.modes["flat"].radiance
    assert flat.max() > 0.1
    for mode in ("mitsuba", "tbn"):
        other = result.modes[mode].radiance
        assert np.isfinite(other).all()
        relative = np.abs(other - flat) / np.maximum(np.abs(flat), 1e-3)
        assert relative.max() <= 1e-3, f"{mode}: max relative difference {relative.max():.2e}"
