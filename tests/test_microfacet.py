"""Mode `microfacet` (Schuessler et al. 2017): the model's random walk on the two facets
equals its closed form (a Lambertian about w_g of albedo rho c / (1 - rho (1 - c))), and
`sample`, `eval` and `pdf` describe that one BSDF."""

from __future__ import annotations

import numpy as np
import pytest
from test_shaders import quad_object, unit, vec

from nmcompare.core.backend import load_mitsuba
from nmcompare.core.conventions import encode_normals
from nmcompare.data import ROOT as DATA
from nmcompare.modes import microfacet
from nmcompare.scene.build import mitsuba_mesh

mi = load_mitsuba()
import drjit as dr  # noqa: E402

TILTS_DEG = (0.0, 30.0, 60.0, 80.0, 87.0)
VIEWS_DEG = (0.0, 45.0, 85.0)
TILT_AZIMUTH = 0.7  # the map tilts toward this azimuth; views come from `VIEW_AZIMUTH`
VIEW_AZIMUTH = 2.0


def tilted(theta_deg, azimuth=TILT_AZIMUTH):
    t = np.radians(theta_deg)
    return [np.sin(t) * np.cos(azimuth), np.sin(t) * np.sin(azimuth), np.cos(t)]


def interaction(tilt, wi_local, n: int, albedo: float = 1.0, nested=None):
    """A microfacet BSDF on the z = 0 quad and `n` copies of the hit at its centre."""
    texel = encode_normals(unit(tilt)).tolist()
    obj = quad_object(texel)
    if nested is None:
        nested = mi.load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": albedo}})
    texture = mi.load_dict({"type": "rgb", "value": [float(c) for c in texel]})
    bsdf = microfacet.microfacet_class(mi.variant())(nested, texture)
    shape = mitsuba_mesh(mi, obj, bsdf)
    bsdf.bind(shape)
    scene = mi.load_dict({"type": "scene", "quad": shape})
    ray = mi.Ray3f(mi.Point3f(dr.full(mi.Float, 0.1, n), 0.2, 1.0), mi.Vector3f(0.0, 0.0, -1.0))
    si = scene.ray_intersect(ray)
    si.wi = vec(unit(wi_local))
    bsdf.keep_alive = scene
    return bsdf, si


def incident(theta_deg, phi=VIEW_AZIMUTH):
    return tilted(theta_deg, phi)


def tilt_cos(bsdf, si) -> float:
    wp, _, _, _ = bsdf.microsurface(si, True)
    return float(np.array(wp.z)[0])


def closed_form(albedo, c):
    return albedo * c / (1.0 - albedo * (1.0 - c))


def walks(bsdf, si, n, seed=0, max_events=microfacet.MAX_EVENTS):
    """(weights, directions, events, escaped) of `n` reference walks."""
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, n)
    s1, s2 = sampler.next_1d(), sampler.next_2d()
    d, w, events, escaped = bsdf.reference_walk(mi.BSDFContext(), si, s1, s2, max_events=max_events)
    return np.array(w)[0], np.array(d), np.array(events), np.array(escaped)


WALK_CASES = [(t, v) for t in (30.0, 60.0, 80.0, 87.0) for v in VIEWS_DEG]


@pytest.mark.parametrize(("tilt", "view"), WALK_CASES)
def test_walk_energy_is_the_closed_form(tilt, view):
    """The untruncated walk's mean weight is rho c / (1 - rho (1 - c)) (nested albedo 0.7,
    within 3 standard errors); with albedo 1 every walk escapes with weight exactly 1 and
    none reaches the safety cap."""
    n = 40_000
    bsdf, si = interaction(tilted(tilt), incident(view), n, albedo=0.7)
    c = tilt_cos(bsdf, si)
    weights, _, _, _ = walks(bsdf, si, n)
    se = weights.std() / np.sqrt(n)
    expected = closed_form(0.7, c)
    assert abs(weights.mean() - expected) <= 3 * se, (weights.mean(), se, expected)
    assert np.allclose(np.array(bsdf.effective_albedo(si))[0], expected, rtol=1e-5)
    white, si1 = interaction(tilted(tilt), incident(view), n)
    weights, _, events, escaped = walks(white, si1, n, seed=1)
    assert escaped.all() and (weights == 1.0).all() and events.max() < microfacet.MAX_EVENTS


def walk_sampler(tilt, view, albedo=1.0):
    def sample_func(sample):
        bsdf, si = interaction(tilted(tilt), incident(view), dr.width(sample), albedo)
        s2 = mi.Point2f(sample[1], sample[2])
        d, w, _, escaped = bsdf.reference_walk(mi.BSDFContext(), si, sample[0], s2)
        return d, dr.select(escaped & dr.any(w > 0), 1.0, 0.0)

    return sample_func


def chi2_test(sample_func, pdf_func, samples=200_000, seed=0):
    from mitsuba import chi2

    return chi2.ChiSquareTest(
        domain=chi2.SphericalDomain(),
        sample_func=sample_func,
        pdf_func=pdf_func,
        sample_dim=3,
        res=101,
        ires=8,
        sample_count=samples,
        seed=seed,
    )


def cosine_pdf(wo):
    return dr.select(wo.z > 0, dr.inv_pi * wo.z, 0.0)


WALK_CHI2 = [(30.0, 45.0), (60.0, 85.0), (80.0, 0.0), (87.0, 45.0)]


@pytest.mark.parametrize(("tilt", "view"), WALK_CHI2)
def test_walk_leaves_cosine_distributed_about_w_g(tilt, view):
    """mitsuba.chi2: the walk's escape directions follow cos / pi about w_g, the closed
    form's pdf, whatever the tilt and the view (Sidak over the cases)."""
    test = chi2_test(walk_sampler(tilt, view), cosine_pdf, seed=WALK_CHI2.index((tilt, view)))
    assert test.run(test_count=len(WALK_CHI2)), test.messages


def test_chi2_tells_the_walk_from_a_lobe_about_w_p():
    """The chi2 test has the power to see the tilt: the same walk against a cosine lobe
    about w_p (what plain normal mapping draws, cut at the surface) is rejected."""
    wp = mi.Vector3f(*[float(c) for c in unit(tilted(30.0))])

    def lobe_about_wp(wo):
        cos = dr.dot(wo, wp)
        cut = (cos > 0) & (wo.z > 0)
        norm = (1.0 + float(np.cos(np.radians(30.0)))) / 2.0  # the cut lobe's albedo
        return dr.select(cut, dr.inv_pi * cos / norm, 0.0)

    test = chi2_test(walk_sampler(30.0, 45.0), lobe_about_wp)
    assert not test.run(quiet=True)


SAMPLE_CASES = [(t, v) for t in TILTS_DEG for v in VIEWS_DEG]


@pytest.mark.parametrize(("tilt", "view"), SAMPLE_CASES)
def test_chi2_sample_matches_pdf(tilt, view):
    """mitsuba.chi2 of `sample` against `pdf` at tilts 0-87 degrees and views 0-85
    degrees, 200k samples each (a seed per case: independent tests), Sidak-corrected to
    1% over the 15 cases."""
    ctx = mi.BSDFContext()

    def sample_func(sample):
        bsdf, si = interaction(tilted(tilt), incident(view), dr.width(sample), 0.6)
        bs, weight = bsdf.sample(ctx, si, sample[0], mi.Point2f(sample[1], sample[2]))
        return bs.wo, dr.select(dr.all(weight == 0), 0.0, 1.0)

    def pdf_func(wo):
        bsdf, si = interaction(tilted(tilt), incident(view), dr.width(wo), 0.6)
        return bsdf.pdf(ctx, si, wo)

    test = chi2_test(sample_func, pdf_func, seed=SAMPLE_CASES.index((tilt, view)))
    assert test.run(test_count=len(SAMPLE_CASES)), test.messages


@pytest.mark.parametrize(("tilt", "view"), [(0.0, 30.0), (60.0, 45.0), (87.0, 85.0)])
def test_sample_weight_is_eval_over_pdf(tilt, view):
    """Every sample's weight is eval / pdf at its direction, eval_pdf is (eval, pdf), and
    the weight is the closed form's albedo (RGB albedo: per channel)."""
    n = 256
    nested = mi.load_dict(
        {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.9, 0.5, 0.2]}}
    )
    bsdf, si = interaction(tilted(tilt), incident(view), n, nested=nested)
    ctx = mi.BSDFContext()
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(3, n)
    bs, weight = bsdf.sample(ctx, si, sampler.next_1d(), sampler.next_2d())
    value, pdf = bsdf.eval_pdf(ctx, si, bs.wo)
    pdf = np.array(pdf)
    assert (pdf > 0).all() and (np.array(bs.pdf) == pdf).all()
    np.testing.assert_allclose(np.array(weight), np.array(value) / pdf, rtol=2e-6)
    np.testing.assert_allclose(np.array(value), np.array(bsdf.eval(ctx, si, bs.wo)), rtol=1e-7)
    c = tilt_cos(bsdf, si)
    expected = [closed_form(a, c) for a in (0.9, 0.5, 0.2)]
    np.testing.assert_allclose(np.array(weight)[:, 0], expected, rtol=1e-5)


def test_border_samples_keep_their_weight():
    """A 2D sample on the square's border (a coordinate exactly 0, as PCG32 returns with
    probability 2^-23) is drawn a hair inside: positive pdf, full weight. Without the
    margin Mitsuba's cosine warp puts it on the rim (pdf 0, weight 0): the walks that
    ended with weight 0 at 87-degree normals."""
    ctx = mi.BSDFContext()
    corners = [(0.0, 0.3), (0.5, 0.0), (0.0, 0.0), (0.999999, 0.999999)]
    bsdf, si = interaction(tilted(87.0), incident(85.0), len(corners))
    s2 = mi.Point2f([u for u, _ in corners], [v for _, v in corners])
    bs, weight = bsdf.sample(ctx, si, mi.Float(0.5), s2)
    assert (np.array(bs.pdf) > 0).all() and (np.array(weight) == 1.0).all()
    plain = mi.warp.square_to_cosine_hemisphere_pdf(mi.warp.square_to_cosine_hemisphere(s2))
    assert (np.array(plain)[:3] == 0).all()  # what the margin avoids
    n = 100_000  # and no walk of a white nested BSDF ends with weight 0
    bsdf, si = interaction(tilted(87.0), incident(85.0), n)
    weights, _, _, escaped = walks(bsdf, si, n, seed=11)
    assert escaped.all() and (weights == 1.0).all()


def test_albedo_multiplies_once_per_event_on_the_perturbed_facet():
    """Nested albedo 0.5: a walk's weight is 0.5^k, k its events on w_p (they alternate with
    the mirror's, starting on w_p with probability lambda_p(wi)); k is geometric with
    success probability c, the law the closed form sums."""
    n = 50_000
    bsdf, si = interaction(tilted(60.0), incident(60.0, TILT_AZIMUTH + 1.7), n, albedo=0.5)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(3, n)
    s1, s2 = sampler.next_1d(), sampler.next_2d()
    _, weight, events, escaped = bsdf.reference_walk(mi.BSDFContext(), si, s1, s2)
    wp, wt, _, _ = bsdf.microsurface(si, True)
    starts_on_p = np.array(s1 < bsdf.lambda_p(si.wi, wp, wt))
    events = np.array(events)
    k = np.where(starts_on_p, (events + 1) // 2, events // 2)
    assert np.array(escaped).all() and 0.05 < starts_on_p.mean() < 0.95 and k.max() >= 3
    np.testing.assert_allclose(np.array(weight)[0], 0.5**k, rtol=1e-6)
    c = tilt_cos(bsdf, si)
    se = np.sqrt((1 - c) / c**2 / n)  # the geometric law's mean 1 / c and its spread
    assert abs(k.mean() - 1.0 / c) <= 3 * se, (k.mean(), 1.0 / c)


def test_eval_is_reciprocal_and_integrates_to_the_albedo():
    """f(wi, wo) = f(wo, wi), and the integral of eval over the sphere is rho_eff."""
    rng = np.random.default_rng(4)
    n = 2000
    a = rng.normal(size=(n, 3))
    b = rng.normal(size=(n, 3))
    a[:, 2], b[:, 2] = np.abs(a[:, 2]) + 0.05, np.abs(b[:, 2]) + 0.05
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    ctx = mi.BSDFContext()
    values = []
    for wi, wo in ((a, b), (b, a)):
        bsdf, si = interaction(tilted(60.0), [0, 0, 1], n, albedo=0.8)
        si.wi = mi.Vector3f(wi.T.astype(np.float32))
        value = bsdf.eval(ctx, si, mi.Vector3f(wo.T.astype(np.float32)))
        values.append(np.array(value)[0] / wo[:, 2])  # eval includes cos(wo)
    assert (values[0] > 0).all()
    np.testing.assert_allclose(values[0], values[1], rtol=1e-5)
    d = rng.normal(size=(200_000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    bsdf, si = interaction(tilted(60.0), incident(45.0), len(d), albedo=0.8)
    f = np.array(bsdf.eval(ctx, si, mi.Vector3f(d.T.astype(np.float32))))[0] * 4 * np.pi
    assert abs(f.mean() - closed_form(0.8, 0.5)) <= 3 * f.std() / np.sqrt(len(d))


def test_flat_normal_is_the_nested_bsdf():
    """w_p = w_g: eval is the nested diffuse's."""
    ctx = mi.BSDFContext()
    bsdf, si = interaction([0, 0, 1], incident(40.0), 64, albedo=0.6)
    d = np.random.default_rng(2).normal(size=(64, 3))
    d[:, 2] = np.abs(d[:, 2])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    value = np.array(bsdf.eval(ctx, si, mi.Vector3f(d.T.astype(np.float32))))[0]
    np.testing.assert_allclose(value, 0.6 / np.pi * d[:, 2], rtol=1e-5)


@pytest.mark.parametrize("tilt", [(1.0, 0.0, 1e-3), (1.0, 0.2, -0.4), (0.0, 0.0, -1.0)])
def test_grazing_and_below_surface_normals_stay_finite_and_conserve(tilt):
    """w_p grazing or below the surface (straight down too) is lowered onto cos = MIN_COS:
    finite values, and every white walk escapes with weight 1."""
    n = 20_000
    for theta in (0.0, 85.0):
        bsdf, si = interaction(tilt, incident(theta), n, albedo=0.5)
        c = tilt_cos(bsdf, si)
        assert c == pytest.approx(microfacet.MIN_COS, abs=1e-6)
        value = np.array(bsdf.eval(mi.BSDFContext(), si, vec(unit([0.2, 0.1, 1.0]))))
        assert np.isfinite(value).all() and (value > 0).all()
        white, si1 = interaction(tilt, incident(theta), n)
        weights, _, _, escaped = walks(white, si1, n)
        assert escaped.all() and (weights == 1.0).all()


def test_viewer_behind_the_surface_sees_black():
    bsdf, si = interaction(tilted(30.0), [0.3, 0.0, -0.9], 16)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, 16)
    bs, weight = bsdf.sample(mi.BSDFContext(), si, sampler.next_1d(), sampler.next_2d())
    assert np.all(np.array(weight) == 0) and np.all(np.array(bs.pdf) == 0)
    value = bsdf.eval(mi.BSDFContext(), si, vec(unit([0.1, 0.0, 1.0])))
    assert np.all(np.array(value) == 0)


def test_a_glossy_nested_bsdf_is_refused(write_scene, monkeypatch):
    """The closed form needs a Lambertian on w_p: Mitsuba's principled (a glTF
    metallic-roughness material) is refused, by the class and, naming the object, by
    the mode."""
    from conftest import scene_dict

    from nmcompare.core.errors import UserError
    from nmcompare.scene.build import build_scene
    from nmcompare.scene.config import load_config
    from nmcompare.scene.prepare import prepare_objects

    principled = mi.load_dict({"type": "principled", "roughness": 0.3})
    with pytest.raises(microfacet.NotLambertian, match="Principled"):
        interaction(tilted(30.0), incident(0.0), 4, nested=principled)
    config = load_config(
        write_scene(
            scene_dict(
                objects=[
                    {"mesh": "cube", "albedo": [0.5, 0.5, 0.5], "normal_map": [0.6, 0.5, 0.9]}
                ],
                modes=["microfacet"],
            )
        )
    )
    objects = prepare_objects(config)
    # Materials other than diffuse cannot come from a scene yet: stand one in.
    monkeypatch.setattr(microfacet, "nested_bsdf", lambda mi, obj: principled)
    with pytest.raises(UserError, match=r"objects\[0\]: .*Principled.* in mode tbn"):
        build_scene(mi, config, objects, "microfacet")


def test_microfacet_mapped_normal_agrees_with_the_raster():
    """Its mapped normal is tbn's: `validate` applies and agrees on the lab's cube."""

    from nmcompare.checks.validate import validate
    from nmcompare.scene.config import load_config
    from nmcompare.scene.prepare import prepare_objects

    config = load_config(DATA / "scenes" / "cube.yaml")
    config.scene.camera.width = config.scene.camera.height = 96
    objects = prepare_objects(config)
    report = validate(config, objects, modes=["microfacet"], shading_check=False)
    assert list(report.modes) == ["microfacet"]
    assert report.modes["microfacet"].agrees, report.modes["microfacet"].overall
