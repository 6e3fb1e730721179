"""The TBN shader's sampling, its below-surface policy, and its first-hit normals."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from conftest import TEXTURES, scene_dict

from nmcompare.core.backend import load_mitsuba
from nmcompare.core.conventions import encode_normals
from nmcompare.core.meshes import Mesh
from nmcompare.modes import tbn
from nmcompare.modes import texture as mode_texture
from nmcompare.modes.perturbed import BEND_EPSILON
from nmcompare.scene.build import build_scene, mitsuba_mesh
from nmcompare.scene.config import parse_config
from nmcompare.scene.prepare import PreparedObject, prepare_objects

mi = load_mitsuba()
import drjit as dr  # noqa: E402  (after load_mitsuba, which finds libLLVM)


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def vec(v):
    return mi.Vector3f(*[float(c) for c in v])


def quad_object(texel, sign: float = 1.0) -> PreparedObject:
    """A unit quad in the z = 0 plane facing +z, u along +x, with a given tangent sign."""
    positions = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    mesh = Mesh(
        positions,
        np.tile([0.0, 0.0, 1.0], (4, 1)),
        np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float),
        np.array([[0, 1, 2], [0, 2, 3]]),
    )
    tangents = np.tile(np.array([1, 0, 0, sign], np.float32), (4, 1))
    config = parse_config("objects: [{mesh: cube}]").scene.objects[0]
    albedo = np.full((1, 1, 3), 0.7, np.float32)
    normal_map = np.asarray(texel, np.float32).reshape(1, 1, 3)
    return PreparedObject(0, config, mesh, tangents, albedo, normal_map, convex=True)


def tbn_interaction(texel, wi_local, n: int, sign: float = 1.0):
    """A TangentSpaceBSDF and `n` copies of the interaction at the quad's centre."""
    obj = quad_object(texel, sign)
    texture = mi.load_dict({"type": "rgb", "value": [float(c) for c in texel]})
    bsdf = tbn.bsdf_class(mi.variant())(mi.load_dict({"type": "diffuse"}), texture)
    shape = mitsuba_mesh(mi, obj, bsdf)
    bsdf.bind(shape)
    scene = mi.load_dict({"type": "scene", "quad": shape})
    ray = mi.Ray3f(mi.Point3f(dr.full(mi.Float, 0.1, n), 0.2, 1.0), mi.Vector3f(0.0, 0.0, -1.0))
    si = scene.ray_intersect(ray)
    si.wi = vec(unit(wi_local))
    bsdf.keep_alive = scene  # si.shape points into the scene: attributes read 0 once it is freed
    return bsdf, si


@pytest.mark.parametrize("theta_deg", [10.0, 45.0, 75.0])
@pytest.mark.parametrize("tilt", [(0.4, 0.0, 0.9), (-0.3, 0.5, 0.8)])
def test_chi2_sample_matches_pdf(theta_deg, tilt):
    """mitsuba.chi2: the directions `sample` draws follow `pdf`, at several incident angles."""
    from mitsuba import chi2

    texel = encode_normals(unit(tilt)).tolist()
    theta = np.radians(theta_deg)
    wi = [np.sin(theta) * np.cos(2.0), np.sin(theta) * np.sin(2.0), np.cos(theta)]
    ctx = mi.BSDFContext()

    def sample_func(sample):
        bsdf, si = tbn_interaction(texel, wi, dr.width(sample))
        bs, weight = bsdf.sample(ctx, si, sample[0], mi.Point2f(sample[1], sample[2]))
        w = dr.select(dr.all(weight == 0), 0.0, 1.0)
        return bs.wo, w

    def pdf_func(wo):
        bsdf, si = tbn_interaction(texel, wi, dr.width(wo))
        return bsdf.pdf(ctx, si, wo)

    test = chi2.ChiSquareTest(
        domain=chi2.SphericalDomain(),
        sample_func=sample_func,
        pdf_func=pdf_func,
        sample_dim=3,
        res=101,
        ires=8,
        sample_count=200_000,
    )
    assert test.run(), test.messages


def test_eval_pdf_agree_with_eval_and_pdf():
    bsdf, si = tbn_interaction(encode_normals(unit([0.3, -0.4, 0.8])).tolist(), [0.2, 0.1, 1.0], 1)
    ctx = mi.BSDFContext()
    rng = np.random.default_rng(1)
    for wo in rng.normal(size=(20, 3)):
        wo = vec(unit(wo))
        value, pdf = bsdf.eval_pdf(ctx, si, wo)
        assert np.allclose(np.array(value), np.array(bsdf.eval(ctx, si, wo)), atol=1e-7)
        assert np.allclose(np.array(pdf), np.array(bsdf.pdf(ctx, si, wo)), atol=1e-7)


def test_sample_weight_is_eval_over_pdf():
    bsdf, si = tbn_interaction(encode_normals(unit([0.3, -0.4, 0.8])).tolist(), [0.2, 0.1, 1.0], 64)
    ctx = mi.BSDFContext()
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(3, 64)
    bs, weight = bsdf.sample(ctx, si, sampler.next_1d(), sampler.next_2d())
    value = bsdf.eval(ctx, si, bs.wo)
    ok = np.array(bs.pdf) > 0
    assert ok.sum() > 40
    expected = np.array(value)[:, ok] / np.array(bs.pdf)[ok]
    np.testing.assert_allclose(np.array(weight)[:, ok], expected, rtol=1e-4)


def test_handedness_flips_green():
    """Same texel, w = -1: the shading normal's bitangent component changes sign."""
    texel = encode_normals(unit([0.0, 0.6, 0.8])).tolist()
    normals = []
    for sign in (1.0, -1.0):
        bsdf, si = tbn_interaction(texel, [0.0, 0.0, 1.0], 1, sign)
        normals.append(np.array(bsdf.shading_frame(si).n).ravel())
    np.testing.assert_allclose(normals[0], [0.0, 0.6, 0.8], atol=1e-6)
    np.testing.assert_allclose(normals[1], [0.0, -0.6, 0.8], atol=1e-6)


def test_viewer_below_perturbed_surface_bends_normal():
    """Policy 1: a normal tilted away from a grazing viewer is bent to face it, minimally."""
    tilt = unit([0.8, 0.0, 0.6])  # leans toward +x
    wi = unit([-0.9, 0.0, 0.2])  # grazing, from -x: n . wi < 0
    assert tilt @ wi < 0
    bsdf, si = tbn_interaction(encode_normals(tilt).tolist(), wi, 1)
    n = np.array(bsdf.shading_frame(si).n).ravel()
    assert np.isclose(np.linalg.norm(n), 1.0, atol=1e-6)
    assert n @ wi > 0.5 * BEND_EPSILON
    expected = unit(tilt + (BEND_EPSILON - tilt @ wi) * wi)
    np.testing.assert_allclose(n, expected, atol=1e-6)
    # A viewer in front of the perturbed surface leaves the normal untouched.
    bsdf, si = tbn_interaction(encode_normals(tilt).tolist(), [0.5, 0.0, 0.8], 1)
    np.testing.assert_allclose(np.array(bsdf.shading_frame(si).n).ravel(), tilt, atol=1e-6)


def test_light_below_geometric_surface_is_blocked():
    """Policy 2: the perturbed normal faces wo, the geometric surface does not: no light."""
    tilt = unit([0.8, 0.0, 0.6])
    bsdf, si = tbn_interaction(encode_normals(tilt).tolist(), [0.0, 0.0, 1.0], 1)
    wo_below = unit([0.9, 0.0, -0.1])  # n_p . wo > 0 but below the quad
    assert tilt @ wo_below > 0
    ctx = mi.BSDFContext()
    assert np.all(np.array(bsdf.eval(ctx, si, vec(wo_below))) == 0)
    assert np.all(np.array(bsdf.pdf(ctx, si, vec(wo_below))) == 0)
    wo_above = unit([0.9, 0.0, 0.1])
    value = np.array(bsdf.eval(ctx, si, vec(wo_above))).ravel()
    np.testing.assert_allclose(value, 0.5 / np.pi * (tilt @ wo_above), rtol=1e-5)  # default albedo


def test_mitsuba_normal_matches_aov_sh_normal():
    """Our copy of Mitsuba's normalmap frame equals what its C++ sh_frame reports."""
    from nmcompare.rendering.renderer import render

    scene = scene_dict(
        objects=[
            {
                "mesh": "cube",
                "normal_map": str(TEXTURES / "cube_normal.png"),
                "transform": {"rotate": [10, 25, 0]},
            }
        ],
        modes=["mitsuba"],
    )
    config = parse_config(yaml.safe_dump(scene), "/tmp/aov.yaml")
    result = render(config)
    objects = prepare_objects(config)
    aov_scene, _ = build_scene(
        mi,
        config,
        objects,
        "mitsuba",
        integrator={"type": "aov", "aovs": "nn:sh_normal"},
        sampler={"type": "stratified", "sample_count": 1, "jitter": False},
    )
    aov = np.array(mi.render(aov_scene, spp=1))
    valid = result.first_hit.valid
    ours = result.modes["mitsuba"].normal[valid]
    theirs = aov[..., -3:][valid]
    theirs /= np.linalg.norm(theirs, axis=-1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip(np.sum(ours * theirs, -1), -1, 1)))
    assert valid.sum() > 500
    assert np.percentile(angle, 99.5) < 0.05 and angle.max() < 1.0


def test_viewer_behind_the_surface_sees_the_nested_bsdf_unperturbed():
    """Policy 0: from behind an open surface, no perturbation and a one-sided diffuse: black."""
    tilt = unit([0.5, 0.0, 0.8])
    bsdf, si = tbn_interaction(encode_normals(tilt).tolist(), [0.3, 0.0, -0.9], 1)
    np.testing.assert_allclose(np.array(bsdf.shading_frame(si).n).ravel(), [0, 0, 1], atol=1e-6)
    ctx = mi.BSDFContext()
    for wo in ([0.0, 0.0, -1.0], [0.2, 0.1, -0.7], [0.0, 0.0, 1.0]):
        assert np.all(np.array(bsdf.eval(ctx, si, vec(unit(wo)))) == 0)


def test_textures_of_one_texel_array_share_one_packed_copy():
    """A 4k map's 256 MB padded copy exists once per texels array (the `flat` scene and each
    mode's BSDFs look up the same albedo and normal map), not once per texture; it goes
    with the last texture, and the cache forgets an array once it is freed."""
    import gc
    import weakref

    from nmcompare.modes.base import texture

    rng = np.random.default_rng(5)
    texels = rng.random((4, 8, 3)).astype(np.float32)
    a, b = texture(mi, texels, "bilinear"), texture(mi, texels, "nearest")
    other = texture(mi, texels.copy(), "bilinear")
    assert a.packed is b.packed and other.packed is not a.packed
    np.testing.assert_array_equal(np.array(other.packed), np.array(a.packed))
    padded = np.array(a.packed).reshape(4, 8, 4)
    np.testing.assert_array_equal(padded[..., :3], texels)
    assert np.all(padded[..., 3] == 0)

    packed_texels = mode_texture.classes(mi.variant()).packed_texels
    held = weakref.ref(a.held)
    del a, b
    gc.collect()
    assert held() is None  # no texture of `texels` left: the copy is freed

    short_lived = rng.random((2, 2, 3)).astype(np.float32)
    keep = packed_texels(short_lived)
    key = id(short_lived)
    assert packed_texels.cache.get(key) is keep
    del short_lived
    gc.collect()
    assert key not in packed_texels.cache  # a later array with this id gets its own copy


def test_affine_interpolants_by_chunks_equal_all_at_once():
    """Chunking the float64 work over faces (to bound its temporaries) changes no bit,
    degenerate triangles included."""
    from nmcompare.modes.tbn import affine_interpolants

    rng = np.random.default_rng(6)
    positions, values = rng.normal(size=(50, 3)), rng.normal(size=(50, 4))
    faces = rng.integers(0, 50, (203, 3))
    faces[:5, 2] = faces[:5, 1]  # degenerate: g = 0
    whole = affine_interpolants(positions, values, faces, chunk=len(faces))
    for chunk in (1, 7, 64):
        got = affine_interpolants(positions, values, faces, chunk=chunk)
        assert got.dtype == np.float32
        np.testing.assert_array_equal(got.view(np.uint32), whole.view(np.uint32))
    assert np.all(whole[:5, :4, :3] == 0) and np.any(whole[5:, :4, :3] != 0)
    np.testing.assert_array_equal(whole[:, 4, :3], positions[faces[:, 0]].astype(np.float32))


@pytest.mark.parametrize("shape", [(8, 16), (5, 12), (1, 16), (7, 1)])
@pytest.mark.parametrize("filter_type", ["bilinear", "nearest"])
def test_hit_masked_texture_equals_mitsubas_bitmap(shape, filter_type):
    """The modes' own lookup (repeat wrap with the resolution as a literal: a mask for
    power-of-two sizes, a remainder otherwise) against Mitsuba's `bitmap` on the same
    texels, at 100,000 uv from -3 to 3 (every wrap, negative coordinates, texel edges)."""
    rng = np.random.default_rng(shape[0] * 31 + shape[1])
    texels = rng.random((*shape, 3)).astype(np.float32)
    wrapped = mode_texture.texture(mi, texels, filter_type)
    si = dr.zeros(mi.SurfaceInteraction3f, 100_000)
    uv = rng.uniform(-3.0, 3.0, (2, 100_000))
    uv[:, :64] = np.linspace(-2.0, 2.0, 64)  # exact texel edges and corners too
    si.uv = mi.Point2f(*uv.astype(np.float32))
    si.t = mi.Float(np.ones(100_000, np.float32))
    got = np.array(wrapped.eval(si, True))
    want = np.array(wrapped.inner.eval(si, True))
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-7)
