"""The hard-case scenes (scenes/hard/): real renders stay finite and tbn stays right.

Each scene is one mesh that breaks naive tangent code (see res/make_meshes.py). For
each: every mode's radiance and first-hit normals are finite, `tbn` (MikkTSpace or the
file's own tangents) agrees with the raster reference, and Mitsuba's frame behaves as
stated in EXPECT_MITSUBA.
"""

from __future__ import annotations

import numpy as np
import pytest

from nmcompare.checks.validate import validate
from nmcompare.data import ROOT as DATA
from nmcompare.rendering.renderer import render
from nmcompare.scene.config import load_config
from nmcompare.scene.prepare import prepare_objects

HARD = sorted((DATA / "scenes" / "hard").glob("*.yaml"))

# What Mitsuba 3.9.1's normalmap does on each case (its frame: s = dp/du, t = n x s).
EXPECT_MITSUBA = {
    "cube_huge": "agrees",  # scale does not matter
    "cube_tiny": "agrees",
    "degenerate_tri": "agrees",  # zero-area triangles are never hit
    "degenerate_uv": "disagrees",  # dp/du undefined on zero-UV-area faces
    "mirrored_seam_cube": "disagrees",  # no handedness: green inverted on mirrored halves
    "supplied_gltf": "disagrees",  # mirrored right half
    "tangent_parallel": "undefined",  # dp/du parallel to n: its frame is NaN there
}


def small(path, width=96, height=72):
    config = load_config(path)
    config.scene.camera.width, config.scene.camera.height = width, height
    config.scene.render.spp = 2
    return config


def test_every_hard_scene_has_an_expectation():
    assert sorted(p.stem for p in HARD) == sorted(EXPECT_MITSUBA)


@pytest.mark.parametrize("path", HARD, ids=[p.stem for p in HARD])
def test_hard_scene_renders_finite_and_tbn_agrees(path):
    config = small(path)
    objects = prepare_objects(config)
    for obj in objects:
        assert np.isfinite(obj.tangents).all()
        assert set(np.unique(obj.tangents[:, 3])) <= {-1.0, 1.0}
    result = render(config, objects=objects)
    for mode, image in result.modes.items():
        assert np.isfinite(image.radiance).all(), f"{mode}: non-finite radiance"
        assert np.isfinite(image.normal).all(), f"{mode}: non-finite normal layer"
        assert image.radiance[result.first_hit.valid].mean() > 1e-3, f"{mode}: black"
    report = validate(small(path, 160, 120), objects, shading_check=False)
    assert report.modes["tbn"].agrees, report.modes["tbn"].overall
    mitsuba = report.modes["mitsuba"]
    expected = EXPECT_MITSUBA[path.stem]
    if expected == "agrees":
        assert mitsuba.agrees, mitsuba.overall
    elif expected == "disagrees":
        assert not mitsuba.agrees and mitsuba.undefined_normals == 0, mitsuba.overall
    else:
        assert mitsuba.undefined_normals > 0
        assert result.modes["mitsuba"].nonfinite_normals > 0
        assert any("undefined (NaN)" in cause for cause in mitsuba.diagnosis.values())
    if path.stem in ("mirrored_seam_cube", "supplied_gltf"):
        mirrored = {k: v for k, v in mitsuba.diagnosis.items() if k.endswith("(mirrored)")}
        assert mirrored and all(v.startswith("green flipped") for v in mirrored.values())
