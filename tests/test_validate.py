"""Tangent validation against the OpenGL reference: right tangents pass, wrong ones are caught."""

from __future__ import annotations

import copy
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from nmcompare.checks.validate import angles_deg, uv_islands, validate
from nmcompare.core.meshes import Mesh
from nmcompare.data import ROOT as DATA
from nmcompare.io import exr
from nmcompare.scene.config import load_config, parse_config
from nmcompare.scene.prepare import prepare_objects

CUBE = DATA / "scenes" / "cube.yaml"


@pytest.fixture(scope="module")
def cube():
    config = load_config(CUBE)
    return config, prepare_objects(config)


def test_cube_tbn_and_mitsuba_agree_with_raster(cube):
    config, objects = cube
    report = validate(config, objects)
    assert report.exit_code == 0
    for mode in ("tbn", "mitsuba"):
        stats = report.modes[mode].overall
        assert stats.pixels > 100_000  # the cube covers ~40% of 512x512
        assert stats.p99 <= 0.5, f"{mode}: p99 {stats.p99:.3f} deg"
        # The cube's three visible faces are three UV islands, each checked on its own.
        assert len(report.modes[mode].per_island) == 3
    # Deterministic direct light: raster Lambert and tbn agree per interior pixel.
    assert report.shading is not None and report.shading.pixels > 50_000
    assert report.shading.max_relative <= 1e-3


def break_sign(obj):
    obj.tangents[:, 3] *= -1


def swap_t_and_b(obj):
    n, t, w = obj.mesh.normals, obj.tangents[:, :3].astype(float), obj.tangents[:, 3:]
    b = w * np.cross(n, t)
    obj.tangents[:, :3] = b  # new T = old B; new w = -w makes the new B the old T
    obj.tangents[:, 3:] = -w


def flip_v_lookup(obj):
    uv = obj.mesh.uvs.copy()
    uv[:, 1] = 1.0 - uv[:, 1]
    obj.mesh = Mesh(obj.mesh.positions, obj.mesh.normals, uv, obj.mesh.faces)


def directx_read_as_opengl(obj):
    obj.normal_map = obj.normal_map.copy()
    obj.normal_map[..., 1] = 1.0 - obj.normal_map[..., 1]


CAUSES = {
    "break_sign": "green flipped",
    "swap_t_and_b": "tangent and bitangent swapped",
    "flip_v_lookup": "no simple remap",
    "directx_read_as_opengl": "green flipped",
}


@pytest.mark.parametrize(
    "breakage", [break_sign, swap_t_and_b, flip_v_lookup, directx_read_as_opengl]
)
def test_wrong_tangents_are_reported(cube, breakage):
    """Each classic mistake, applied to the path tracer's side only, moves p99 past 10 deg."""
    config, objects = cube
    broken = copy.deepcopy(objects)
    for obj in broken:
        breakage(obj)
    report = validate(config, broken, modes=["tbn"], reference_objects=objects, shading_check=False)
    assert report.modes["tbn"].overall.p99 >= 10.0, report.modes["tbn"].overall
    assert not report.modes["tbn"].agrees
    assert report.exit_code == 1
    # Each visible face is an island; each names the mistake that explains it.
    causes = report.modes["tbn"].diagnosis
    assert len(causes) == 3
    assert all(cause.startswith(CAUSES[breakage.__name__]) for cause in causes.values()), causes


def mirrored_cube_config(tmp_path):
    scene = yaml.safe_load(CUBE.read_text())
    scene["name"] = "mirrored_cube"
    obj = scene["objects"][0]
    obj["albedo"] = str(DATA / "textures" / "cube_diffuse.png")
    obj["normal_map"] = str(DATA / "textures" / "cube_normal.png")
    obj["transform"] = {"scale": [-1.0, 1.0, 1.0]}  # mirrors geometry, so UVs: w = -1
    scene["camera"].update(width=160, height=160)
    path = tmp_path / "mirrored.yaml"
    path.write_text(yaml.safe_dump(scene))
    return path


def test_cli_reports_mitsuba_on_a_mirrored_cube(tmp_path):
    """A mirror transform flips UV handedness: Mitsuba's frame reads green upside down."""
    path = mirrored_cube_config(tmp_path)
    proc = subprocess.run(
        [sys.executable, "-m", "nmcompare", "validate", path, "--out", tmp_path / "v",
         "--json"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    figures = json.loads(proc.stdout)
    assert figures["disagreeing"] == ["mitsuba"]
    assert figures["modes"]["mitsuba"]["overall"]["p99"] >= 10.0
    assert figures["modes"]["tbn"]["overall"]["p99"] <= 0.5
    assert "mitsuba" in proc.stderr and "Traceback" not in proc.stderr
    channels, meta = exr.read_layers(tmp_path / "v" / "mirrored_cube.validate.exr")
    assert {"mitsuba.angle_error", "tbn.angle_error", "raster.normal.X"} <= set(channels)
    assert channels["mitsuba.angle_error"].max() > 45.0
    assert json.loads(meta["report"])["disagreeing"] == ["mitsuba"]
    for mode in ("mitsuba", "tbn"):
        assert (tmp_path / "v" / f"mirrored_cube.validate.{mode}.png").stat().st_size > 10_000


def test_cli_validate_passes_on_the_lab_cube(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "nmcompare", "validate", CUBE, "--out", tmp_path],
        capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "p99" in proc.stdout and "agrees" in proc.stdout and "shading check" in proc.stdout


def test_bad_tolerance_is_a_clear_error(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "nmcompare", "validate", CUBE, "--tolerance", "0",
         "--out", tmp_path],
        capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 2 and "--tolerance" in proc.stderr
    assert not list(tmp_path.iterdir())


def test_angles_are_accurate_for_tiny_and_large_angles():
    a = np.array([[1.0, 0.0, 0.0]] * 3)
    t = np.radians([1e-4, 30.0, 179.0])
    b = np.stack([np.cos(t), np.sin(t), np.zeros(3)], axis=-1)
    np.testing.assert_allclose(angles_deg(a, b), [1e-4, 30.0, 179.0], rtol=1e-6)


def test_uv_islands_of_the_cube_are_its_faces():
    config = parse_config("objects: [{mesh: cube}]")
    obj = prepare_objects(config)[0]
    islands, orientation = uv_islands(
        obj.mesh.positions, obj.mesh.normals, obj.mesh.uvs, obj.mesh.faces
    )
    np.testing.assert_array_equal(islands, np.repeat(np.arange(6), 2))
    np.testing.assert_array_equal(orientation, np.ones(6))


def test_mirrored_scene_shows_the_finding():
    """scenes/mirrored.yaml: Mitsuba 3.9.1 inverts green on the mirrored half only; tbn
    with MikkTSpace tangents agrees with the raster everywhere."""
    config = load_config(DATA / "scenes" / "mirrored.yaml")
    report = validate(config, prepare_objects(config), shading_check=False)
    assert report.disagreeing == ["mitsuba"] and report.exit_code == 1
    islands = report.modes["mitsuba"].per_island
    mirrored = [s for name, s in islands.items() if name.endswith("(mirrored)")]
    plain = [s for name, s in islands.items() if not name.endswith("(mirrored)")]
    assert len(mirrored) == 1 and len(plain) == 1
    assert mirrored[0].p99 >= 45.0 and mirrored[0].over > 0.5
    assert plain[0].p99 <= 0.5
    (cause,) = report.modes["mitsuba"].diagnosis.values()
    assert cause.startswith("green flipped")
    assert all(s.p99 <= 0.5 for s in report.modes["tbn"].per_island.values())


def test_nothing_compared_is_not_agreement(write_scene, tmp_path):
    """A camera that sees no object must not pass validation by default."""
    from conftest import scene_dict

    scene = scene_dict()
    scene["camera"].update(origin=[0.0, 0.0, 20.0], target=[0.0, 30.0, 20.0], up=[0, 0, 1])
    config = load_config(write_scene(scene))
    report = validate(config, prepare_objects(config))
    assert report.modes["tbn"].overall.pixels == 0
    assert not report.modes["tbn"].agrees and report.exit_code == 1
