"""The renderer-free asset checks (`nmcompare.checks.asset`) on a generated panel
(tests/check_assets.py) and its deliberately broken copies: each check passes the intact
asset and catches its broken variant, with the figure asserted."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from check_assets import (
    HEIGHT,
    WIDTH,
    bake,
    panel,
    rotated_tangents,
    tube,
    write_gltf,
    write_obj,
)

from nmcompare.checks.asset import (
    check_asset,
    encoding,
    green,
    handedness,
    run_checks,
    seams,
    tangent,
)
from nmcompare.checks.asset.part import ANGLE_BIN_DEG, grouped_weighted_percentiles
from nmcompare.checks.asset.texel_raster import island_texels
from nmcompare.core.conventions import linear_to_srgb, srgb_to_linear

TRIANGLES = 256  # 2 islands x 8 x 8 quads x 2


def by_name(results):
    return {r.name: r for r in results}


@pytest.fixture(scope="module")
def intact():
    return by_name(run_checks(panel()))


def test_intact_panel_passes_every_check(intact):
    assert {n: r.status for n, r in intact.items()} == {
        "handedness": "pass", "tangent": "pass", "mikktspace": "info", "green": "pass",
        "encoding": "pass", "seams": "pass",
    }  # fmt: skip
    assert intact["handedness"].values["checked"] == TRIANGLES
    assert intact["handedness"].values["contradicting"] == 0
    assert intact["tangent"].figure < 0.01
    assert intact["mikktspace"].figure <= ANGLE_BIN_DEG  # percentiles to the bin width
    assert intact["green"].values["detected"] == "opengl"
    assert intact["green"].figure > 10
    assert intact["encoding"].figure == pytest.approx(1.0, abs=0.005)
    assert intact["seams"].values["compared_edges"] == 8  # the seam at x = 1
    assert intact["seams"].figure < 0.5
    json.dumps([r.to_json() for r in intact.values()])  # plain JSON types


def test_handedness_catches_negated_w():
    broken = panel()
    broken.tangents[:, 3] *= -1
    r = handedness.check(broken)
    assert r.status == "fail"
    assert r.values["contradicting"] == TRIANGLES
    assert r.figure == pytest.approx(100.0)
    assert [row.values["contradicting"] for row in r.rows] == [128, 128]
    assert "256 triangle(s)" in r.fix and "MikkTSpace" in r.fix


def test_handedness_names_the_island_whose_w_was_lost():
    broken = panel()
    right = broken.positions[:, 0] > 1.0 - 1e-9
    island1 = np.zeros(len(broken.positions), bool)
    island1[broken.faces[broken.geometry.island == 1].ravel()] = True
    broken.tangents[island1, 3] = 1.0  # the mirrored half exported with w = +1
    r = handedness.check(broken)
    assert right[island1].all()
    assert r.status == "fail"
    assert [row.status for row in r.rows] == ["pass", "fail"]
    assert r.rows[1].values["contradicting"] == 128
    assert r.figure == pytest.approx(50.0)
    assert "on island 1 of panel" in r.fix


def test_handedness_skips_zero_uv_area_triangles():
    part = panel()
    f = part.faces[0]
    part.uvs[f[1]] = part.uvs[f[0]]  # collapses face 0 and the faces sharing that corner
    flat = np.flatnonzero(np.isin(part.faces, [f[1]]).any(axis=1))
    part.tangents[:, 3] *= -1
    r = handedness.check(part)
    assert r.values["skipped_degenerate"] >= 1
    assert r.values["contradicting"] == TRIANGLES - r.values["skipped_degenerate"]
    assert r.values["skipped_degenerate"] <= len(flat)


@pytest.mark.parametrize("degrees, turn", [(90.0, 90.0), (180.0, 180.0), (10.0, 10.0)])
def test_tangent_measures_a_turned_frame(degrees, turn):
    part = panel()
    part = panel(tangents=rotated_tangents(part, degrees))
    r = tangent.check(part)
    assert r.figure == pytest.approx(turn, abs=0.01)
    assert r.status == ("fail" if turn > tangent.ROTATION_TOLERANCE_DEG else "pass")
    assert all(row.values["median_deg"] == pytest.approx(turn, abs=ANGLE_BIN_DEG) for row in r.rows)
    if r.status == "fail":
        assert f"turned {turn:.0f} degrees" in r.fix


def test_tangent_leaves_an_island_of_one_or_two_triangles_undecided():
    """The panel's islands have 128 triangles each; cut island 1 down to 2 triangles with its
    frame turned: too few to judge the file by (undecided), while island 0 still fails."""
    part = panel(tangents=rotated_tangents(panel(), 90.0))
    island, _ = part.geometry.islands
    keep = np.flatnonzero(island == 0).tolist() + np.flatnonzero(island == 1)[:2].tolist()
    small = panel(faces=part.faces[keep], tangents=part.tangents)
    r = tangent.check(small)
    by_island = {row.island: row.status for row in r.rows}
    assert by_island == {0: "fail", 1: "undecided"} and r.status == "fail"
    assert r.rows[1].values["corners_checked"] == 6


def test_mikktspace_reports_the_frame_angle_as_information():
    part = panel(tangents=rotated_tangents(panel(), 30.0))
    r = tangent.check_mikktspace(part)
    assert r.status == "info"
    assert r.figure == pytest.approx(30.0, abs=ANGLE_BIN_DEG)
    w = panel()
    w.tangents[:, 3] *= -1
    assert tangent.check_mikktspace(w).figure == pytest.approx(180.0, abs=ANGLE_BIN_DEG)


def flipped_green(stored):
    out = stored.copy()
    out[..., 1] = 1.0 - out[..., 1]
    return out


def test_green_detects_an_inverted_green_channel(intact):
    r = green.check(panel(normal_map=flipped_green(bake())))
    assert r.status == "fail"
    assert r.values["detected"] == "directx"
    # Inverting green swaps the two readings exactly: the same confidence, the other way.
    assert r.figure == pytest.approx(intact["green"].figure, rel=1e-5)
    assert "flip the green channel of panel_normal.png" in r.fix
    # the OpenGL reading of the intact map is (nearly) curl-free on the 2:1 texture
    rows = intact["green"].rows
    assert sum(x.values["energy_opengl"] for x in rows) < 0.05 * sum(
        x.values["energy_directx"] for x in rows
    )


def test_green_for_obj_compares_with_the_declared_convention():
    as_obj = dict(container="obj", convention="directx")
    wrong = green.check(panel(**as_obj))
    assert wrong.status == "fail" and wrong.values["detected"] == "opengl"
    assert "declares directx" in wrong.fix
    right = green.check(panel(normal_map=flipped_green(bake()), **as_obj))
    assert right.status == "pass" and right.values["detected"] == "directx"


def test_green_is_undecided_on_a_flat_map():
    flat = np.tile(np.float32([128, 128, 255]) / 255, (HEIGHT, WIDTH, 1))
    r = green.check(panel(normal_map=flat))
    assert r.status == "undecided"
    assert r.fix is None


def test_encoding_catches_a_map_saved_through_the_srgb_curve():
    r = encoding.check(panel(normal_map=linear_to_srgb(bake()).astype(np.float32)))
    assert r.status == "fail"
    assert r.figure == pytest.approx(1.20, abs=0.01)  # mostly flat texels: 1.20
    assert r.values["median_length_srgb_encoded_undone"] == pytest.approx(1.0, abs=0.01)
    assert "linear-to-sRGB" in r.fix
    other = encoding.check(panel(normal_map=srgb_to_linear(bake()).astype(np.float32)))
    assert other.status == "fail"
    assert other.figure == pytest.approx(1.29, abs=0.02)
    assert other.values["median_length_srgb_decoded_undone"] == pytest.approx(1.0, abs=0.01)
    assert "linearised" in other.fix


def test_encoding_catches_negative_blue():
    stored = bake()
    stored[HEIGHT // 2 :, :, 2] = 1.0 - stored[HEIGHT // 2 :, :, 2]  # z < 0: the islands' rows
    r = encoding.check(panel(normal_map=stored))
    assert r.status == "fail"
    assert r.values["negative_blue_share"] == pytest.approx(1.0, abs=0.01)  # the islands' texels
    assert "negative blue" in r.fix


@pytest.mark.parametrize("scale, status", [(1.0, "pass"), (0.0, "fail"), (40.0, "fail")])
def test_encoding_judges_the_normal_scale(scale, status):
    r = encoding.check(panel(scale=scale))
    assert r.status == status
    assert r.values["steep_share_stored"] < encoding.STEEP_MAX_SHARE
    if scale == 40.0:
        assert r.values["steep_share_scaled"] == pytest.approx(0.247, abs=0.01)
        assert "normal scale 40" in r.fix
    if scale == 0.0:
        assert "switches the normal map off" in r.fix


def test_seams_catch_an_island_baked_with_a_tilted_frame():
    r = seams.check(panel(normal_map=bake(tilt_island=1, tilt_deg=20.0)))
    assert r.status == "fail"
    assert r.figure == pytest.approx(20.0, abs=1.0)
    (row,) = r.rows
    assert row.pair == (0, 1) and row.values["edges"] == 8
    assert "between islands 0 and 1" in r.fix


def test_seams_skip_hard_edges():
    part = panel()
    seam = np.abs(part.positions[:, 0] - 1.0) < 1e-9
    right = seam & np.isin(np.arange(len(seam)), part.faces[part.geometry.island == 1])
    a = np.radians(10.0)
    part.normals[right] = [np.sin(a), 0.0, np.cos(a)]  # split normals: a crease meant
    r = seams.check(part)
    assert r.values["hard_edges_skipped"] == 8 and r.values["compared_edges"] == 0
    assert r.status == "pass"


def test_texel_islands_cover_each_island_s_rectangle():
    part = panel()
    labels = island_texels(part.uvs, part.faces, part.geometry.island, WIDTH, HEIGHT)
    u = (np.arange(WIDTH) + 0.5) / WIDTH
    v = 1 - (np.arange(HEIGHT) + 0.5) / HEIGHT
    rows = ((v > 0.05) & (v < 0.45)).sum()
    assert (labels == 0).sum() == rows * ((u > 0.05) & (u < 0.45)).sum()
    assert (labels == 1).sum() == rows * ((u > 0.55) & (u < 0.95)).sum()
    shifted = island_texels(
        part.uvs + np.array([2.0, -1.0]), part.faces, part.geometry.island, WIDTH, HEIGHT
    )
    np.testing.assert_array_equal(shifted, labels)  # repeat wrap


def test_grouped_weighted_percentiles_match_a_direct_computation():
    rng = np.random.default_rng(3)
    group = rng.integers(0, 5, 500)
    value, weight = rng.normal(size=500), rng.uniform(0.1, 2.0, 500)
    got = grouped_weighted_percentiles(group, value, weight, 6, (50.0, 95.0))
    for g in range(5):
        v, w = value[group == g], weight[group == g]
        order = np.argsort(v)
        cum = np.cumsum(w[order])
        for k, q in enumerate((0.5, 0.95)):
            assert got[g, k] == v[order][np.searchsorted(cum, q * cum[-1])]
    assert np.isnan(got[5]).all()


def test_parts_of_one_map_share_what_is_derived_from_it():
    """Two parts naming one stored map share its adjusted copy (one array, read-only) and
    the green check's block curls, made once, with the same figures as a part alone; a
    broken copy of the map (green flipped) is a map of its own and fails."""
    stored = bake()
    a, b = panel(normal_map=stored, map_users=2), panel(normal_map=stored, map_users=2)
    assert a.geometry.shading_map is b.geometry.shading_map
    assert not a.geometry.shading_map.flags.writeable
    alone = green.check(panel(normal_map=stored.copy()))
    shared = green.check(a)
    assert shared.status == alone.status == "pass"
    assert shared.values == alone.values and shared.figure == alone.figure
    assert [r.values for r in green.check(b).rows] == [r.values for r in alone.rows]
    broken = green.check(panel(normal_map=flipped_green(stored), map_users=2))
    assert broken.status == "fail"
    assert broken.figure == pytest.approx(alone.figure, rel=1e-5)


def test_files_read_through_the_project_s_readers(tmp_path):
    part = panel()
    results = by_name(check_asset(write_gltf(tmp_path / "panel.gltf", part)).results)
    assert {n: r.status for n, r in results.items()} == {
        "handedness": "pass", "tangent": "pass", "mikktspace": "info", "green": "pass",
        "encoding": "pass", "seams": "pass",
    }  # fmt: skip
    w = panel()
    w.tangents[:, 3] *= -1
    (tmp_path / "w").mkdir()
    negated = by_name(check_asset(write_gltf(tmp_path / "w" / "panel.gltf", w)).results)
    assert negated["handedness"].values["contradicting"] == TRIANGLES
    obj = write_obj(tmp_path, part)
    assert by_name(check_asset(obj).results)["green"].status == "pass"
    declared = by_name(check_asset(obj, normal_convention="directx").results)["green"]
    assert declared.status == "fail" and declared.values["declared"] == "directx"


def test_seams_skip_edges_along_a_geometric_crease():
    # A 30-degree fold with shared normals: the bake reproduces the crease (the mapped normal
    # jumps by the dihedral angle there), so the seam is not judged but counted, like a
    # hard edge; below MAX_DIHEDRAL_DEG it is judged.
    creased = seams.check(panel(crease_deg=30.0))
    assert creased.values["creased_edges_skipped"] == 8 and creased.values["compared_edges"] == 0
    assert creased.status == "pass" and creased.rows[0].status == "not applicable"
    intact = seams.check(panel(crease_deg=8.0))
    assert intact.status == "pass" and intact.figure < 0.5  # the 8-degree crease is allowed
    assert intact.rows[0].values["jump_median_deg"] == pytest.approx(8.0, abs=0.5)
    gentle = seams.check(panel(crease_deg=8.0, normal_map=bake(1, 30.0, crease_deg=8.0)))
    (row,) = gentle.rows
    assert row.values["crease_median_deg"] == pytest.approx(8.0)
    assert row.values["jump_median_deg"] == pytest.approx(31.0, abs=1.0)  # tilt and crease
    assert gentle.status == "fail" and gentle.figure == pytest.approx(23.0, abs=1.0)


def test_green_frame_correlation_reads_a_smooth_normal_bake():
    x, _ = green.frame_correlation(panel(crease_deg=30.0))
    assert x > 0.5  # the map turns the smooth seam normals back to each half's plane
    assert green.check(panel(crease_deg=30.0)).status == "pass"
    flat_x, flat_y = green.frame_correlation(panel())
    assert abs(flat_x) < 0.05 and abs(flat_y) < 0.05


def test_green_fails_an_island_whose_green_alone_is_inverted():
    stored = bake()
    right = (np.arange(WIDTH) + 0.5) / WIDTH > 0.5
    stored[:, right, 1] = 1.0 - stored[:, right, 1]  # island 1's texels only
    r = green.check(panel(normal_map=stored))
    assert r.values["detected"] == "undecided"  # the part as a whole reads both ways
    assert [row.status for row in r.rows] == ["pass", "fail"]
    assert r.rows[1].values["detected"] == "directx"
    assert r.status == "fail" and "on island(s) 1" in r.fix


def test_texel_islands_put_v_up():
    part = panel()
    labels = island_texels(part.uvs, part.faces, part.geometry.island, WIDTH, HEIGHT)
    row = int((1 - 0.25) * HEIGHT)  # v = 0.25 is in the lower half of the image
    assert labels[row, int(0.25 * WIDTH)] == 0 and labels[row, int(0.75 * WIDTH)] == 1
    assert (labels[: HEIGHT // 2] == -1).all()


def test_seams_inside_one_island_where_its_uvs_jump():
    part = tube()
    r = seams.check(part)
    assert part.geometry.n_islands == 1
    assert r.values["compared_edges"] == 4 and r.rows[0].pair == (0, 0)
    assert r.status == "pass" and r.figure < 0.5
    stored = part.normal_map.copy()
    u = (np.arange(stored.shape[1]) + 0.5) / stored.shape[1]
    tilt = np.array([np.sin(np.radians(30.0)), 0.0, np.cos(np.radians(30.0))])
    stored[:, u > 0.8] = (tilt * 0.5 + 0.5).astype(np.float32)  # the seam's u = 0.9 side only
    broken = seams.check(dataclasses.replace(part, normal_map=stored))
    (row,) = broken.rows
    assert row.values["crease_median_deg"] == pytest.approx(360 / 64)
    assert row.values["jump_median_deg"] == pytest.approx(30.0, abs=1.0)
    assert broken.status == "fail"
    assert broken.figure == pytest.approx(30.0 - 360 / 64, abs=1.0)


def test_handedness_skips_corners_whose_normal_is_against_the_winding():
    part = panel()
    island0 = np.unique(part.faces[part.geometry.island == 0])
    part.normals[island0] *= -1  # normals against the winding: no expected w there
    r = handedness.check(part)
    assert r.values["skipped_against_winding"] == TRIANGLES // 2
    assert r.values["contradicting"] == 0 and r.status == "pass"


def test_tangent_skips_a_uv_sliver_whose_direction_float32_cannot_fix():
    part = panel()
    n = len(part.positions)
    sliver = dataclasses.replace(
        part,
        positions=np.vstack([part.positions, [[3, 0, 0], [4, 0, 0], [3.5, 1, 0]]]),
        normals=np.vstack([part.normals, np.tile([0.0, 0.0, 1.0], (3, 1))]),
        uvs=np.vstack([part.uvs, [[0.5, 0.5], [0.501, 0.5], [0.5005, 0.50001]]]),
        faces=np.vstack([part.faces, [[n, n + 1, n + 2]]]),
        tangents=np.vstack([part.tangents, np.tile([0.0, 1.0, 0.0, 1.0], (3, 1))]),
    )  # its dP/du is +x by the float64 numbers, but float32 UVs fix it only to ~5 degrees
    r = tangent.check(sliver)
    assert r.rows[2].status == "not applicable"
    assert r.rows[2].values["triangles_skipped_degenerate"] == 1
    assert r.status == "pass"


def test_angle_percentiles_match_the_sort_to_the_bin_width():
    from nmcompare.checks.asset.part import angle_percentiles

    rng = np.random.default_rng(5)
    group = rng.integers(0, 4, 20000)
    angle, weight = rng.uniform(0, 180, 20000) ** 2 / 180, rng.uniform(0.1, 2.0, 20000)
    exact = grouped_weighted_percentiles(group, angle, weight, 4, (50.0, 95.0))
    binned = angle_percentiles(group, angle, weight, 4, (50.0, 95.0))
    np.testing.assert_allclose(binned, exact, atol=ANGLE_BIN_DEG)


def test_whole_image_reading_when_no_island_texels_are_drawn():
    r = green.check(panel(whole_image=True))
    assert [row.island for row in r.rows] == [-1] and r.values["region"] == "whole image"
    assert r.values["detected"] == "opengl"
    e = encoding.check(panel(whole_image=True))
    assert e.rows[0].values["texels"] == WIDTH * HEIGHT  # padding and gutter included
