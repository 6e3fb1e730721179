"""Each mode against the relief under one light per face and elevation
(`nmcompare.checks.truth_lights`, a table of `nmcompare bench`)."""

from __future__ import annotations

import math

import numpy as np
from conftest import TEXTURES, scene_dict

from nmcompare.checks import truth_lights
from nmcompare.scene.config import load_config
from nmcompare.scene.prepare import prepare_objects


def test_light_direction_meets_the_face_at_its_elevation_from_the_camera_side():
    n = np.array([0.0, 0.0, 1.0])
    to_camera = np.array([3.0, 2.5, 4.0])
    for elevation in (0.0, 60.0, 80.0):
        d = truth_lights.light_direction(n, to_camera, elevation)
        angle = math.degrees(math.acos(np.clip(-d @ n, -1.0, 1.0)))
        assert abs(angle - elevation) < 1e-6 and abs(np.linalg.norm(d) - 1.0) < 1e-12
        if elevation > 0:  # toward the light: in the plane of n and the camera, its side
            assert abs(np.cross(n, to_camera) @ d) < 1e-12 and (-d) @ to_camera > 0


def test_flat_matches_its_closed_form_and_the_table_is_whole(write_scene):
    """A constant-albedo cube with the brick map: flat's face mean is a E cos / pi at each
    elevation (the light meets that face at that angle), every (elevation, face, mode)
    has a row against the relief, and the markdown marks a closest mode per row."""
    scene = scene_dict(
        objects=[
            {
                "mesh": "cube",
                "albedo": [0.5, 0.5, 0.5],
                "normal_map": str(TEXTURES / "cube_normal.png"),
            }
        ],
        modes=["flat"],
    )
    scene["camera"].update(width=40, height=40)
    config = load_config(write_scene(scene))
    objects = prepare_objects(config)
    data = truth_lights.compare(
        config, objects, quick=True, modes=("flat", "microfacet"), elevations=(0.0, 60.0)
    )
    assert data["faces"] == ["+x", "+y", "+z"]
    rows = {(r["elevation"], r["face"], r["mode"]): r for r in data["rows"]}
    assert len(rows) == 2 * 3 * 2
    for (elevation, _, mode), r in rows.items():
        assert (
            r["truth_mean"] > 0 and r["truth_noise_rmse"] > 0 and r["rmse"] > r["truth_noise_rmse"]
        )
        if mode == "flat":
            expected = 0.5 * math.cos(math.radians(elevation)) / math.pi
            assert abs(r["mean"] - expected) <= 1e-5 * expected, (elevation, r["mean"], expected)
    text = truth_lights.markdown(data)
    lines = text.splitlines()
    assert len(lines) == 2 + 6 and all(line.count("*") >= 2 for line in lines[2:])


def test_other_scenes_are_skipped_with_the_reason(write_scene):
    config = load_config(
        write_scene(scene_dict(objects=[{"mesh": "cube", "albedo": [0.5, 0.5, 0.5]}]))
    )
    data = truth_lights.compare(config, prepare_objects(config), quick=True)
    assert data == {"skipped": "the cube has no normal map: there is no relief to be true to"}
