"""Objects that shade alike are one Mitsuba mesh (`nmcompare.scene.groups`): the hits keep
their objects' own numbers, and every mode's normals are what per-object meshes give."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from conftest import TEXTURES, scene_dict

from nmcompare.core.backend import load_mitsuba
from nmcompare.rendering.renderer import first_hit, mode_normals
from nmcompare.scene.build import JobScene, build_scene
from nmcompare.scene.config import load_config
from nmcompare.scene.groups import ShadingGroup, group_objects, objects_of
from nmcompare.scene.prepare import prepare_objects

mi = load_mitsuba("llvm_ad_rgb")


def cube(translate, albedo=(0.5, 0.5, 0.5), rotate=(0.0, 0.0, 0.0)) -> dict:
    return {
        "mesh": "cube",
        "albedo": list(albedo),
        "normal_map": str(TEXTURES / "cube_normal.png"),
        "transform": {"translate": list(translate), "rotate": list(rotate), "scale": 0.8},
    }


@pytest.fixture(scope="module")
def three_cubes(tmp_path_factory):
    """Cubes 0 and 2 share a material (and a map); cube 1's albedo differs."""
    scene = scene_dict(
        camera={
            "origin": [0.5, 3.0, 7.0],
            "target": [0, 0, 0],
            "up": [0, 1, 0],
            "fov": 55,
            "width": 96,
            "height": 64,
        },
        objects=[
            cube([-1.7, 0, 0], rotate=(0, 30, 0)),
            cube([0, 0, -1.5], albedo=(0.2, 0.4, 0.6)),
            cube([1.7, 0, 0], rotate=(20, 0, 0)),
        ],
    )
    path = tmp_path_factory.mktemp("groups") / "scene.yaml"
    path.write_text(yaml.safe_dump(scene, sort_keys=False))
    config = load_config(path)
    return config, prepare_objects(config)


def test_objects_that_shade_alike_are_one_group(three_cubes):
    _, objects = three_cubes
    groups = group_objects(objects)
    assert [g.members.tolist() for g in groups] == [[0, 2], [1]]
    assert groups[0].face_starts.tolist() == [0, 12, 24]
    merged = groups[0].merged(objects)
    assert len(merged.mesh.faces) == 24 and merged.mesh.faces.max() == 2 * 24 - 1
    np.testing.assert_allclose(merged.mesh.positions[24:], objects[2].mesh.positions, atol=1e-6)


def test_hits_on_a_merged_mesh_keep_their_objects_numbers(three_cubes):
    """The job's scene (two shapes) and per-object scenes (three shapes) hit the same
    object and triangle at each pixel, and tbn's and mitsuba's normals agree there."""
    config, objects = three_cubes
    job = JobScene(mi, config, objects)
    assert len(job.shapes) == 2
    merged, merged_normals = first_hit(mi, job.scene, job.use("flat"), groups=job.groups)
    seen = set(np.unique(merged.object_id[merged.valid]).tolist())
    assert seen == {0, 1, 2}, "the camera must see every cube"
    for mode in ("tbn", "mitsuba"):
        scene, parts = build_scene(mi, config, objects, mode)
        own, own_normals = first_hit(mi, scene, parts)
        same = (own.object_id == merged.object_id) & (own.prim_id == merged.prim_id)
        assert same.mean() >= 0.999, f"{mode}: {(~same).sum()} pixels hit another triangle"
        assert own.prim_id[own.valid].max() < 12  # triangles within each object
        a, b = own_normals(parts), merged_normals(job.use(mode))
        both = same & own.valid
        assert np.abs(a[both] - b[both]).max() < 1e-5, mode
        # The per-pixel normal is not one constant: the map's relief is in it.
        assert np.ptp(a[both], axis=0).max() > 0.1


def test_mode_normals_through_the_job_scene_match_per_object_scenes(three_cubes):
    config, objects = three_cubes
    hit, normals = mode_normals(config, objects, ["tbn"])
    scene, parts = build_scene(mi, config, objects, "tbn")
    own, own_normals = first_hit(mi, scene, parts)
    both = hit.valid & own.valid & (hit.prim_id == own.prim_id) & (hit.object_id == own.object_id)
    assert both.sum() > 0.99 * own.valid.sum()
    expected = own_normals(parts, "mapped_normal")
    assert np.abs(normals["tbn"]["mapped_normal"][both] - expected[both]).max() < 1e-5


def test_objects_of_maps_merged_triangles_back():
    groups = [
        ShadingGroup(np.array([0, 3, 4]), np.array([0, 5, 5, 9])),  # object 3 has no faces
        ShadingGroup(np.array([1, 2]), np.array([0, 2, 7])),
    ]
    group = np.array([0, 0, 0, 0, 1, 1, 1])
    prim = np.array([0, 4, 5, 8, 0, 2, 6])
    obj, local = objects_of(groups, group, prim)
    assert obj.tolist() == [0, 0, 4, 4, 1, 2, 2]
    assert local.tolist() == [0, 4, 0, 3, 0, 0, 4]


def test_an_emissive_object_keeps_its_own_mesh(tmp_path):
    glowing = {**cube([1.7, 0, 0]), "emission": [1.0, 1.0, 1.0]}
    scene = scene_dict(objects=[cube([-1.7, 0, 0]), glowing, {**glowing}])
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(scene, sort_keys=False))
    objects = prepare_objects(load_config(path))
    assert [g.members.tolist() for g in group_objects(objects)] == [[0], [1], [2]]
