"""The relief a normal map stands for: height integration, world scale, displaced geometry,
and the `displaced` mode against `tbn`."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from conftest import scene_dict
from PIL import Image

from nmcompare.core import relief
from nmcompare.core.conventions import FLAT_TEXEL, decode_normals
from nmcompare.data import ROOT as DATA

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
    texels = np.asarray(Image.open(DATA / "textures" / "cube_normal.png").convert("RGB")) / 255.0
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


# -- world scale -----------------------------------------------------------------------------


def test_cube_texel_size_is_face_width_over_texels():
    from nmcompare.core.meshes import cube

    assert relief.world_scale(cube(), 512, 512, None, "s.yaml: objects[0]") == 2.0 / 512
    assert relief.world_scale(cube(), 512, 512, 3.0, "s.yaml: objects[0]") == 3 * 2.0 / 512


def test_stretched_uvs_are_refused_unless_height_scale_is_set():
    from nmcompare.core.errors import UserError
    from nmcompare.core.meshes import cube, transform_matrix, transformed

    stretched = transformed(cube(), transform_matrix(scale=(1.0, 1.0, 3.0)))
    with pytest.raises(UserError) as error:
        relief.world_scale(stretched, 64, 64, None, "s.yaml: objects[0]")
    text = str(error.value)
    assert "s.yaml: objects[0].relief.height_scale" in text and "1.73x" in text
    assert text.count(".") >= 1 and "\n" not in text
    # set: the area-weighted median of sqrt(texel area): the four 2 x 6 faces' sqrt(12) / 64
    assert relief.world_scale(stretched, 64, 64, 2.0, "x") == pytest.approx(2 * 12**0.5 / 64)


# -- displaced geometry ----------------------------------------------------------------------

S = 4  # the tests' map: the brick height at 1/4 size (128 x 128), slopes kept


@pytest.fixture(scope="module")
def small_map(mt, tmp_path_factory):
    """(8-bit texels in [0, 1], PNG path, layout at the same size) of the brick map at 1/S."""
    lay, height = mt.geometry()
    encoded = np.rint(relief.encode_height(height[::S, ::S] / S) * 255).astype(np.uint8)
    path = tmp_path_factory.mktemp("relief") / "bricks_small.png"
    Image.fromarray(encoded).save(path)
    return encoded / 255.0, path, {k: v[::S, ::S] for k, v in lay.items()}


def _relief_cube(texels, resolution=1, seal=True, gain=1.0):
    from nmcompare.core.meshes import cube

    field = relief.integrate_normal_map(texels)
    rows, cols = field.height.shape
    scale = relief.world_scale(cube(), cols, rows, None, "x")
    return relief.displace(cube(), field.height * gain, scale, resolution, seal=seal)


def test_cube_relief_sizes():
    texels = np.broadcast_to(np.array(FLAT_TEXEL, np.float32), (32, 32, 3))
    for resolution, steps in ((1, 32), (4, 8)):
        mesh = _relief_cube(texels, resolution)
        assert mesh.subdivisions == steps
        assert len(mesh.faces) == 12 * steps * steps
        assert len(mesh.positions) == 6 * (steps + 1) ** 2  # one vertex per lattice corner
        assert mesh.positions.dtype == np.float32 and mesh.faces.dtype == np.uint32
        assert np.abs(np.abs(mesh.positions).max(axis=1) - 1).max() < 1e-6  # flat: on the cube


def _misses(positions, faces, rays=100_000):
    """Rays from a sphere of radius 5 toward the centre that hit nothing."""
    from nmcompare.core.backend import load_mitsuba

    mi = load_mitsuba("llvm_ad_rgb")
    import drjit as dr

    mesh = mi.Mesh("relief", len(positions), len(faces))
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(positions.ravel())
    params["faces"] = mi.UInt32(faces.ravel())
    params.update()
    scene = mi.load_dict({"type": "scene", "relief": mesh})
    k = np.arange(rays) + 0.5  # a Fibonacci sphere of directions
    z = 1 - 2 * k / rays
    phi = np.pi * (1 + 5**0.5) * k
    d = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)
    ray = mi.Ray3f(mi.Point3f(*(5 * d).T.astype(np.float32)), mi.Vector3f(*(-d).T))
    hit = np.array(scene.ray_intersect(ray).is_valid(), dtype=bool)
    dr.sync_thread()
    return int((~hit).sum())


def test_displaced_cube_is_watertight(small_map):
    """Borders at height 0 from canonical edge points: no ray toward the centre gets in.
    Displacing the borders too (seal=False) opens the cube's edges: the test can fail."""
    texels, _, _ = small_map
    sealed = _relief_cube(texels, gain=8.0)  # 8x deeper than the map says: wide cracks if any
    assert _misses(sealed.positions, sealed.faces) == 0
    cracked = _relief_cube(texels, seal=False, gain=8.0)
    assert _misses(cracked.positions, cracked.faces) > 100


def test_face_normals_per_texel_match_the_map(small_map):
    """Each texel is two triangles at resolution 1; their summed normal, in the face's
    frame (T, B = N x T, N), against the decoded texel: measured median 0.28 degrees,
    p95 1.2 away from the border ring on the +x face (the lattice's corner heights smooth
    the bevels a little); the ring holds the seal's walls down to height 0."""
    from nmcompare.core.conventions import uv_to_pixel
    from nmcompare.core.meshes import CUBE_FACES

    texels, _, _ = small_map
    mesh = _relief_cube(texels)
    side = texels.shape[0]
    p = mesh.positions.astype(np.float64)[mesh.faces]
    cross = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    centre_uv = mesh.uvs.astype(np.float64)[mesh.faces].mean(axis=1)
    decoded = decode_normals(texels).reshape(-1, 3)
    per_face = 2 * side * side
    for k, (_, n, t) in enumerate(CUBE_FACES):
        n, t = np.array(n, float), np.array(t, float)
        frame = np.stack([t, np.cross(n, t), n])
        rows = slice(k * per_face, (k + 1) * per_face)
        xy = np.floor(uv_to_pixel(centre_uv[rows], side, side)).astype(int)
        texel = xy[:, 1] * side + xy[:, 0]
        summed = np.stack([np.bincount(texel, cross[rows, i], side * side) for i in range(3)], 1)
        local = summed @ frame.T
        local /= np.linalg.norm(local, axis=1, keepdims=True)
        angle = np.degrees(
            np.arctan2(np.linalg.norm(np.cross(local, decoded), axis=1), (local * decoded).sum(1))
        ).reshape(side, side)
        assert np.median(angle) < 0.5, CUBE_FACES[k][0]
        inner = angle[1:-1, 1:-1]  # the border ring is the seal's wall down to height 0
        assert np.percentile(inner, 95) < 2.0, CUBE_FACES[k][0]
        assert np.percentile(angle[0], 95) > 5.0  # the wall: so the ring is worth leaving out


# -- the mode --------------------------------------------------------------------------------


def test_displaced_is_registered_off_by_default_and_outside_validate():
    from nmcompare import modes

    mode = modes.get("displaced")
    assert mode.changes_geometry and not mode.tangent_frame and not mode.in_default
    assert "displaced" in modes.NAMES and "displaced" not in modes.DEFAULT_MODES
    assert "displaced" not in modes.TANGENT_MODES


def _head_on(path, direction, modes=("tbn", "displaced"), spp=16):
    """The +z face seen straight on (fov 20: no edge in view), one directional light."""
    return {
        "name": "relief",
        "camera": {"origin": [0.0, 0.0, 6.0], "fov": 20, "width": 96, "height": 96},
        "render": {"spp": spp, "seed": 0},
        "objects": [{"mesh": "cube", "albedo": [0.5, 0.5, 0.5], "normal_map": str(path)}],
        "lights": [{"type": "directional", "direction": [float(c) for c in direction]}],
        "modes": list(modes),
    }


def test_plan_traces_displaced_and_keeps_the_convex_integrator_for_the_rest(small_map, write_scene):
    from nmcompare.rendering.plan import make_plan
    from nmcompare.scene.config import load_config
    from nmcompare.scene.prepare import prepare_objects

    config = load_config(write_scene(_head_on(small_map[1], (0, 0, -1))))
    plan = make_plan(config, prepare_objects(config))
    assert plan.integrator == "convex" and plan.mode_depths == {"displaced": 8}
    assert plan.integrator_dict(None, "displaced") == {"type": "path", "max_depth": 8}
    assert any("visibility (displaced): traced" in line for line in plan.lines())


@pytest.fixture(scope="module")
def head_on_renders(small_map, tmp_path_factory):
    """tbn and displaced at normal incidence and at 80 degrees from the face's normal."""
    import yaml

    from nmcompare.rendering.renderer import render
    from nmcompare.scene.config import load_config

    folder = tmp_path_factory.mktemp("relief_renders")
    grazing = np.radians(80.0)
    out = {}
    for name, direction in (
        ("normal", (0.0, 0.0, -1.0)),
        ("grazing", (-np.sin(grazing), 0.0, -np.cos(grazing))),  # travels toward -x
    ):
        path = folder / f"{name}.yaml"
        path.write_text(yaml.safe_dump(_head_on(small_map[1], direction)))
        out[name] = render(load_config(path))
    return out


def test_normal_incidence_displaced_matches_tbn(head_on_renders):
    """Light along -N: a height field casts no shadow, so only interreflection (bevels
    lighting the mortar, path depth 8) separates the two: measured displaced/tbn 1.016."""
    result = head_on_renders["normal"]
    tbn = result.modes["tbn"].radiance.mean()
    displaced = result.modes["displaced"].radiance.mean()
    assert displaced / tbn == pytest.approx(1.016, abs=0.012)
    assert result.modes["displaced"].geometry.startswith("0.20M tris")


def _vertical_joints(result, layout):
    """Pixels whose first hit is in a mortar joint between two bricks of one course."""
    from nmcompare.core.conventions import uv_to_pixel

    side = layout["mortar"].shape[0]
    xy = np.floor(uv_to_pixel(result.first_hit.uv, side, side)).astype(int) % side
    mortar = layout["mortar"][xy[..., 1], xy[..., 0]]
    local_row = (xy[..., 1] * S) % 64 + 0.5  # make_textures' course height is 64 texels
    in_bed_joint = np.minimum(local_row, 64 - local_row) < 3.0
    return result.first_hit.valid & mortar & ~in_bed_joint


def test_grazing_light_shadows_the_joints(head_on_renders, small_map):
    """Light 80 degrees from the normal, across the courses: a brick 1 texel high (this
    map) casts a shadow tan(80) = 5.7 texels long over a joint 1.5 texels wide, so in
    `displaced` the joints facing the light's path are in shadow; what they keep is light
    bounced off the lit bricks and pixels that straddle a lit bevel. `tbn` has no
    shadows. Measured: joints at 0.175 of tbn's radiance; the whole face at 0.94."""
    result = head_on_renders["grazing"]
    joints = _vertical_joints(result, small_map[2])
    assert joints.sum() > 100
    tbn = result.modes["tbn"].radiance.mean(-1)
    displaced = result.modes["displaced"].radiance.mean(-1)
    assert displaced[joints].mean() / tbn[joints].mean() == pytest.approx(0.175, abs=0.07)
    assert displaced.mean() / tbn.mean() == pytest.approx(0.94, abs=0.03)
    normal = head_on_renders["normal"]  # the same joints under normal light are not dark
    lit = _vertical_joints(normal, small_map[2])
    ratio = normal.modes["displaced"].radiance.mean(-1)[lit].mean()
    assert ratio / normal.modes["tbn"].radiance.mean(-1)[lit].mean() > 0.95


def test_cli_refuses_a_stretched_mesh_in_one_sentence(write_scene, tmp_path, capsys):
    from nmcompare.cli import main

    scene = scene_dict(modes=["displaced"])
    scene["objects"][0]["normal_map"] = [0.6, 0.5, 0.9]
    scene["objects"][0]["transform"] = {"scale": [1.0, 1.0, 3.0]}
    path = write_scene(scene)
    out = tmp_path / "out"
    assert main(["render", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{path}: objects[0].relief.height_scale" in err and "Traceback" not in err
    assert not out.exists() or not any(p.suffix in (".exr", ".png") for p in out.iterdir())
    scene["objects"][0]["relief"] = {"height_scale": 1.0, "resolution": 1}
    scene["camera"].update(width=16, height=16)
    assert main(["render", str(write_scene(scene)), "--out", str(out)]) == 0
