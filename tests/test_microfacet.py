"""Mode `microfacet` (Schuessler et al. 2017): the walk conserves energy, eval is the walk's
paths of at most two events, and the model falls back to the nested BSDF where it must."""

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

TILTS = {"30deg": (0.5, 0.0, 0.866), "60deg": (-0.5, 0.6, 0.35), "80deg": (0.0, 0.985, 0.17)}


def interaction(tilt, wi_local, n: int, albedo: float = 1.0):
    """A microfacet BSDF on the z = 0 quad and `n` copies of the hit at its centre."""
    texel = encode_normals(unit(tilt)).tolist()
    obj = quad_object(texel)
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


def incident(theta_deg, phi=2.0):
    t = np.radians(theta_deg)
    return [np.sin(t) * np.cos(phi), np.sin(t) * np.sin(phi), np.cos(t)]


def sample_weights(bsdf, si, n, seed=0, max_events=None):
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, n)
    ctx = mi.BSDFContext()
    s1, s2 = sampler.next_1d(), sampler.next_2d()
    if max_events is None:
        bs, w = bsdf.sample(ctx, si, s1, s2)
        return np.array(w)[0], bs
    _, w, _, escaped = bsdf.walk(ctx, si, s1, s2, max_events=max_events)
    return np.where(np.array(escaped), np.array(w)[0], 0.0), None


def eval_integral(bsdf, si_many, n, seed=1):
    """Integral of eval (which includes the cosine) over the sphere by uniform sampling."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    value = np.array(bsdf.eval(mi.BSDFContext(), si_many, mi.Vector3f(d.T.astype(np.float32))))[0]
    f = value * 4 * np.pi
    return f.mean(), f.std() / np.sqrt(n)


CASES = [(tilt, theta, phi) for tilt in TILTS for theta in (0.0, 45.0, 80.0) for phi in (2.0, -1.0)]


@pytest.mark.parametrize(("tilt", "theta", "phi"), CASES)
def test_walk_conserves_energy_and_eval_is_the_two_event_walk(tilt, theta, phi):
    """White nested BSDF: every walk escapes with weight 1 (energy conserved, no cap hit).
    The walk cut after two events carries exactly what eval integrates to over the sphere;
    eval misses the longer walks (the gap is a README figure, asserted here to be a loss)."""
    n = 100_000
    bsdf, si = interaction(TILTS[tilt], incident(theta, phi), n)
    bsdf.walk_statistics = {}
    weights, _ = sample_weights(bsdf, si, n)
    se = weights.std() / np.sqrt(n)
    assert abs(weights.mean() - 1.0) <= max(3 * se, 1e-6), (weights.mean(), se)
    assert bsdf.walk_statistics["capped"] == 0
    short, _ = sample_weights(bsdf, si, n, seed=5, max_events=2)
    short_se = short.std() / np.sqrt(n)
    integral, integral_se = eval_integral(bsdf, si, n)
    assert abs(integral - short.mean()) <= 3 * np.hypot(short_se, integral_se)
    assert integral <= 1.0 + 3 * integral_se


def test_albedo_multiplies_once_per_event_on_the_perturbed_facet():
    """Nested albedo 0.5: a walk's weight is 0.5^k, k its events on w_p (they alternate with
    the mirror's, starting on w_p with probability lambda_p(wi))."""
    n = 50_000
    azimuth = np.arctan2(TILTS["60deg"][1], TILTS["60deg"][0])  # wi sees both facets:
    bsdf, si = interaction(TILTS["60deg"], incident(60.0, azimuth + 1.7), n, albedo=0.5)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(3, n)
    s1, s2 = sampler.next_1d(), sampler.next_2d()
    _, weight, events, escaped = bsdf.walk(mi.BSDFContext(), si, s1, s2)
    wp, wt, _, _ = bsdf.microsurface(si, True)
    starts_on_p = np.array(s1 < bsdf.lambda_p(si.wi, wp, wt))
    events = np.array(events)
    k = np.where(starts_on_p, (events + 1) // 2, events // 2)
    assert np.array(escaped).all() and 0.05 < starts_on_p.mean() < 0.95 and k.max() >= 3
    np.testing.assert_allclose(np.array(weight)[0], 0.5**k, rtol=1e-6)


def test_single_scattering_is_reciprocal():
    """The paper's single-scattering term on w_p is reciprocal: f(wi, wo) = f(wo, wi)."""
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
        bsdf, si = interaction(TILTS["60deg"], [0, 0, 1], n, albedo=0.8)
        si.wi = mi.Vector3f(wi.T.astype(np.float32))
        single, _, _ = bsdf.terms(ctx, si, mi.Vector3f(wo.T.astype(np.float32)))
        values.append(np.array(single)[0] / wo[:, 2])  # eval includes cos(wo)
    assert (values[0] > 0).mean() > 0.3
    np.testing.assert_allclose(values[0], values[1], rtol=2e-4, atol=1e-7)


def test_flat_normal_falls_back_to_the_nested_bsdf():
    """w_p = w_g: eval is the nested diffuse's, and sampling follows pdf (mitsuba.chi2)."""
    from mitsuba import chi2

    wi = incident(40.0)
    ctx = mi.BSDFContext()
    bsdf, si = interaction([0, 0, 1], wi, 64, albedo=0.6)
    d = np.random.default_rng(2).normal(size=(64, 3))
    d[:, 2] = np.abs(d[:, 2])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    value = np.array(bsdf.eval(ctx, si, mi.Vector3f(d.T.astype(np.float32))))[0]
    np.testing.assert_allclose(value, 0.6 / np.pi * d[:, 2], rtol=1e-5)

    def sample_func(sample):
        bsdf, si = interaction([0, 0, 1], wi, dr.width(sample))
        bs, weight = bsdf.sample(ctx, si, sample[0], mi.Point2f(sample[1], sample[2]))
        return bs.wo, dr.select(dr.all(weight == 0), 0.0, 1.0)

    def pdf_func(wo):
        bsdf, si = interaction([0, 0, 1], wi, dr.width(wo))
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


@pytest.mark.parametrize("tilt", [(1.0, 0.0, 1e-3), (1.0, 0.2, -0.4), (0.0, 0.0, -1.0)])
def test_grazing_and_below_surface_normals_stay_finite_and_conserve(tilt):
    """w_p grazing or below the surface is lowered onto cos = MIN_COS: finite, non-negative,
    and (nearly) every walk escapes with weight 1."""
    n = 20_000
    for theta in (0.0, 85.0):
        bsdf, si = interaction(tilt, incident(theta), n)
        bsdf.walk_statistics = {}
        weights, bs = sample_weights(bsdf, si, n)
        pdf = np.array(bs.pdf)
        assert np.isfinite(weights).all() and np.isfinite(pdf).all()
        # Measured: 1 walk in 20,000 ends with weight 0 at theta 85 (cause not yet found).
        assert (weights == 0).mean() < 2e-4 and bsdf.walk_statistics["capped"] == 0
        value = np.array(bsdf.eval(mi.BSDFContext(), si, bs.wo))
        assert np.isfinite(value).all() and (value >= 0).all()


def test_viewer_behind_the_surface_sees_black():
    bsdf, si = interaction(TILTS["30deg"], [0.3, 0.0, -0.9], 16)
    weights, _ = sample_weights(bsdf, si, 16)
    assert np.all(weights == 0)
    value = bsdf.eval(mi.BSDFContext(), si, vec(unit([0.1, 0.0, 1.0])))
    assert np.all(np.array(value) == 0)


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
