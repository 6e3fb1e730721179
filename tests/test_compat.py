"""Renderer compatibility in texture space: each renderer's frame against the asset's
intended shading, per island, on every triangle."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from conftest import REPO
from test_asset import cube_asset, face, material, merge, png, write_gltf

import nmcompare  # noqa: F401  (sets up the LLVM path before drjit)
from nmcompare.assets.asset import AssetOptions, check_asset, config_for_asset
from nmcompare.checks.compat import (
    RENDERERS,
    VISIBLE_DEG,
    _MitsubaPart,
    check_compat,
    parse_renderers,
)
from nmcompare.checks.uv_raster import part_object, rasterize_uv
from nmcompare.core.errors import UserError
from nmcompare.core.tangents import compute_tangents
from nmcompare.scene.prepare import prepare_objects

sys.path.insert(0, str(REPO / "benchmarks"))
from bench_assets import displaced_sphere


def tilted_codes(size=16, seed=3) -> np.ndarray:
    """8-bit codes of a map tilted in x and y (up to ~35 degrees), every texel different."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.5, 0.5, (size, size, 2))
    n = np.concatenate([xy, np.sqrt(1 - (xy**2).sum(-1, keepdims=True))], -1)
    return np.round((n * 0.5 + 0.5) * 255)


def decoded(codes: np.ndarray) -> np.ndarray:
    n = codes.reshape(-1, 3) / 255.0 * 2.0 - 1.0
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def report_for(path, tangents=None, renderers=tuple(RENDERERS)):
    config = config_for_asset(path, AssetOptions(tangents=tangents))
    objects = prepare_objects(config)
    return check_compat(config, objects, renderers), config, objects


def islands_of(report, name):
    return {(r.part, r.island): r for r in report.renderers[name].islands}


@pytest.fixture(scope="module")
def two_quads(tmp_path_factory):
    """A plain and a mirrored quad (u reversed) sharing one tilted map, no TANGENT."""
    folder = tmp_path_factory.mktemp("two_quads")
    codes = tilted_codes()
    quads = [face((-1, 0, 0), (1, 0, 0), (0, 1, 0)), face((1, 0, 0), (1, 0, 0), (0, 1, 0), True)]
    p, n, uv, f = merge(quads)
    path = write_gltf(folder / "quads.glb", [(p, n, uv, f, 0)], [material("m", normal=0)],
                      [png(codes)])  # fmt: skip
    return path, codes


def test_tbn_agrees_and_mitsuba_flips_green_on_the_mirrored_island(two_quads):
    path, codes = two_quads
    report, _, _ = report_for(path)
    tbn, mitsuba = islands_of(report, "tbn"), islands_of(report, "mitsuba")
    assert len(tbn) == 2 and all(r.samples >= 16 * 16 for r in tbn.values())
    # tbn reads the reference's own tangents through Mitsuba: float32 rounding only.
    assert max(r.max for r in tbn.values()) < 0.01
    (plain,) = [k for k, r in mitsuba.items() if not r.mirrored]
    (mirrored,) = [k for k, r in mitsuba.items() if r.mirrored]
    # Non-mirrored flat panel: Mitsuba's dp/du frame is MikkTSpace's (float32 bound).
    assert mitsuba[plain].max < 0.01 and not mitsuba[plain].visibly_off
    # Mirrored: green read upside down, (x, y, z) -> (x, -y, z), an angle of
    # 2 atan(|y| / sqrt(x^2 + z^2)) per texel; the island covers every texel of the map.
    n = decoded(codes)
    flip = np.degrees(2 * np.arctan2(np.abs(n[:, 1]), np.hypot(n[:, 0], n[:, 2])))
    r = mitsuba[mirrored]
    assert r.visibly_off and r.p99 > 20
    assert abs(r.max - flip.max()) < 0.05 and abs(r.mean - flip.mean()) < 0.5
    assert report.visibly_off(["mitsuba"]) == ["mitsuba"] and report.visibly_off(["tbn"]) == []
    # Without TANGENT three.js's derivative frame keeps the handedness (det of the UV
    # Jacobian), glTF-Sample-Viewer's does not: it flips green exactly as Mitsuba does.
    assert max(r.max for r in islands_of(report, "threejs").values()) < 0.01
    viewer = islands_of(report, "gltf-sample-viewer")
    assert abs(viewer[mirrored].max - r.max) < 0.01 and viewer[plain].max < 0.01


@pytest.mark.parametrize(
    "layout, jacobian",
    [
        ("unstretched", ((1.0, 0.0), (0.0, 1.0))),
        ("mirrored", ((-1.0, 0.0), (0.0, 1.0))),
        ("sheared", ((1.0, -0.5), (0.0, 1.0))),  # u = x - 0.5 y
        ("stretched", ((0.5, 0.0), (0.0, 1.0))),  # u = x / 2: dP/du twice dP/dv
    ],
)
def test_threejs_derivative_frame_against_its_closed_form(tmp_path, layout, jacobian):
    """A flat panel z = 0 with uv = A (x, y) + c and one constant texel (x, y, z). The
    reference is MikkTSpace: T = dP/du, B = cross(N, T), normal (x, y, z). three.js's
    derivative frame is T ~ cross(dP/dv, N), B ~ cross(N, dP/du) (see
    compat.threejs_derivative_frame), which gives
      unstretched, mirrored: (x, y, z), no difference;
      sheared (u = x - s y): (x, y - s x, sqrt(1 + s^2) z);
      stretched (u = x / 2):  (x / 2, y, z)."""
    a = np.array(jacobian)
    g = np.linspace(-1.0, 1.0, 5)
    xx, yy = (v.ravel() for v in np.meshgrid(g, g))
    pos = np.c_[xx, yy, np.zeros_like(xx)]
    uv = np.c_[xx, yy] @ a.T
    uv = (uv - uv.min(0)) / (uv.max(0) - uv.min(0)).max() * 0.9 + 0.05
    idx = np.arange(25).reshape(5, 5)
    q0, q1, q2, q3 = (
        idx[:-1, :-1].ravel(),
        idx[:-1, 1:].ravel(),
        idx[1:, 1:].ravel(),
        idx[1:, :-1].ravel(),
    )
    faces = np.concatenate([np.stack([q0, q1, q2], 1), np.stack([q0, q2, q3], 1)])
    code = np.round((np.array([0.45, 0.3, 0.84]) * 0.5 + 0.5) * 255)
    codes = np.tile(code, (32, 32, 1))
    nrm = np.tile([0.0, 0.0, 1.0], (len(pos), 1))
    path = write_gltf(tmp_path / f"{layout}.glb", [(pos, nrm, uv, faces, 0)],
                      [material("m", normal=0)], [png(codes)])  # fmt: skip
    report, _, _ = report_for(path)
    (three,) = islands_of(report, "threejs").values()
    x, y, z = decoded(code[None, None])[0]
    s = 0.5
    expected = {
        "unstretched": (x, y, z),
        "mirrored": (x, y, z),
        "sheared": (x, y - s * x, np.sqrt(1 + s * s) * z),
        "stretched": (x / 2, y, z),
    }[layout]
    e = np.array(expected) / np.linalg.norm(expected)
    angle = np.degrees(np.arccos(np.clip(e @ np.array([x, y, z]), -1, 1)))
    assert three.samples > 300
    assert abs(three.mean - angle) < 2e-3 and abs(three.max - angle) < 2e-3
    if layout in ("sheared", "stretched"):
        assert angle > 5  # the difference is real, and measured as derived
    else:
        assert three.max < 2e-3
    # The other frames on this panel: tbn is the reference; Mitsuba and the Sample
    # Viewer (dP/du, cross(N, T), no handedness) agree except where mirrored.
    (tbn,) = islands_of(report, "tbn").values()
    (mitsuba,) = islands_of(report, "mitsuba").values()
    (viewer,) = islands_of(report, "gltf-sample-viewer").values()
    assert tbn.max < 0.01
    assert abs(viewer.max - mitsuba.max) < 0.01 and abs(viewer.mean - mitsuba.mean) < 0.01
    assert (mitsuba.max > 20) == (layout == "mirrored")


def test_numpy_engine_frames_match_mitsuba_on_a_curved_mirrored_mesh(tmp_path):
    """glTF-Sample-Viewer's frame without TANGENT is Mitsuba's (dP/du projected on the
    interpolated normal, B = N x T): the numpy model and Mitsuba's C++ give the same
    per-island figures on a bumpy sphere whose halves are mirrored (its pole triangles, of
    no world area, are skipped)."""
    pos, nrm, uv, faces = displaced_sphere(12, 24)
    path = write_gltf(tmp_path / "sphere.glb", [(pos, nrm, uv, faces, 0)],
                      [material("m", normal=0)], [png(tilted_codes(32))])  # fmt: skip
    report, _, _ = report_for(
        path, renderers=("mitsuba", "gltf-sample-viewer", "tbn", "mikktspace")
    )
    mitsuba = islands_of(report, "mitsuba")
    viewer = islands_of(report, "gltf-sample-viewer")
    assert len(mitsuba) == 2 and {r.mirrored for r in mitsuba.values()} == {True, False}
    for key, r in mitsuba.items():
        assert r.samples > 100
        assert abs(viewer[key].p99 - r.p99) < 0.01 and abs(viewer[key].mean - r.mean) < 0.01
    # Without TANGENT the reference is MikkTSpace: the numpy lab frame on recomputed
    # MikkTSpace (`mikktspace`) and Mitsuba's tbn both reproduce it on the curved mesh.
    for name in ("tbn", "mikktspace"):
        assert max(r.max for r in islands_of(report, name).values()) < 0.01, name
    mirrored = next(r for r in mitsuba.values() if r.mirrored)
    assert mirrored.visibly_off and mirrored.p99 > 20


def test_with_tangent_the_engines_read_it_and_recomputing_engines_do_not(tmp_path):
    """A plain and a mirrored quad whose TANGENT is MikkTSpace turned 30 degrees about N
    (w kept): three.js, the Sample Viewer and Unity read it, handedness included (agree with
    the reference); Blender, Unreal and `mikktspace` recompute MikkTSpace and are off by up
    to the turn; tbn reads it."""
    quads = [face((-1, 0, 0), (1, 0, 0), (0, 1, 0)), face((1, 0, 0), (1, 0, 0), (0, 1, 0), True)]
    p, n, uv, f = merge(quads)
    corner = compute_tangents(p, n, uv, f, "mikktspace")  # per corner; a quad's corners agree
    t = np.zeros((len(p), 4))
    t[f.reshape(-1)] = corner.reshape(-1, 4)
    assert sorted(set(t[:, 3])) == [-1.0, 1.0]
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    b = np.cross(n, t[:, :3]) * t[:, 3:]
    t[:, :3] = c * t[:, :3] + s * b  # turned in the tangent plane, w kept
    path = write_gltf(tmp_path / "turned.glb", [(p, n, uv, f, 0, t)], [material("m", normal=0)],
                      [png(tilted_codes())])  # fmt: skip
    report, config, _ = report_for(path)
    assert config.scene.objects[0].tangents == "supplied" and report.parts[0].has_tangent
    for name in ("tbn", "threejs", "gltf-sample-viewer", "unity-urp", "unity-builtin"):
        assert report.renderers[name].worst.max < 0.01, name
    for name in ("blender", "unreal", "mikktspace"):
        for island in report.renderers[name].islands:
            assert island.visibly_off and 5 < island.p99 < 30, (name, island)
    assert report.renderers["threejs"].frame["0"].startswith("with TANGENT")


def test_every_island_of_a_self_occluding_asset_is_checked(tmp_path):
    """A box inside a closed box: two views see no pixel of the inner one, texture space
    samples every triangle of every island of both."""
    path = cube_asset(tmp_path, "boxed.glb", inner=True)
    row, _ = check_asset(path, AssetOptions(size=24, views=2))
    assert row["coverage"]["islands_unseen"] == 6 and row["coverage"]["triangles_seen"] == 0.5
    report, _, objects = report_for(path, renderers=("tbn", "mitsuba", "threejs"))
    assert len(report.parts) == 2
    for part, obj in zip(report.parts, objects, strict=True):
        assert part.triangles_sampled == part.triangles == len(obj.mesh.faces)
    for r in report.renderers.values():
        assert len(r.islands) == 12 and all(i.samples > 0 for i in r.islands)
    assert report.renderers["tbn"].worst.max < 0.01


def test_a_sample_maps_back_to_its_world_point_through_mitsuba(two_quads):
    """Face and barycentrics of texture-space samples, handed to Mitsuba's surface
    interaction, land on the numpy-interpolated world point, at the texel centre's UV."""
    import drjit as dr

    from nmcompare.checks.compat import surface_points
    from nmcompare.core.backend import load_mitsuba

    path, _ = two_quads
    config = config_for_asset(path)
    (obj,) = prepare_objects(config)
    samples = rasterize_uv(part_object(obj))
    sl = slice(0, len(samples))
    points, ng = surface_points(obj, samples, sl)
    part = _MitsubaPart(load_mitsuba(config.scene.render.variant), config, obj)
    si = part.interaction(samples.face, samples.bary, points, ng)
    dr.eval(si.p, si.uv)
    p = np.array(si.p).T
    f = obj.mesh.faces[samples.face]
    b = samples.bary.astype(np.float64)
    expected = (1 - b[:, :1] - b[:, 1:]) * obj.mesh.positions[f[:, 0]]
    expected += b[:, :1] * obj.mesh.positions[f[:, 1]] + b[:, 1:] * obj.mesh.positions[f[:, 2]]
    np.testing.assert_allclose(p, expected, atol=1e-6)
    grid = ~samples.centroid
    st = np.array(si.uv).T[grid]  # Mitsuba's (u, 1 - v)
    r, c = samples.texel[grid, 0], samples.texel[grid, 1]
    np.testing.assert_allclose(st[:, 0], (c + 0.5) / samples.width, atol=1e-5)
    np.testing.assert_allclose(st[:, 1], (r + 0.5) / samples.height, atol=1e-5)
    assert np.all(np.array(si.is_valid()))


def test_report_is_json_with_a_name_description_and_source_per_renderer(two_quads):
    path, _ = two_quads
    report, _, _ = report_for(path)
    data = json.loads(json.dumps(report.to_json()))
    assert data["threshold_deg"] == VISIBLE_DEG
    assert set(data["renderers"]) == set(RENDERERS)
    for r in data["renderers"].values():
        assert r["description"] and r["source"] and r["frame"]["0"]
        assert len(r["islands"]) == 2 and r["worst"]["p99"] >= 0
    assert data["renderers"]["mitsuba"]["visibly_off"] is True
    assert data["renderers"]["mitsuba"]["islands_visibly_off"] == 1
    assert data["parts"][0]["triangles_sampled"] == data["parts"][0]["triangles"] == 4
    with pytest.raises(ValueError, match="unknown renderer"):
        check_compat(*report_for(path)[1:], renderers=("unity",))
    assert data["renderers"]["mitsuba"]["worst"]["over"] > 0.5  # most of the mirrored quad
    assert parse_renderers(" threejs, unity-urp ") == ("threejs", "unity-urp")
    for bad, match in (("unity", "unknown renderer 'unity'"), ("tbn,tbn", "twice"), (",", "empty")):
        with pytest.raises(UserError, match=match):
            parse_renderers(bad)
