from __future__ import annotations

import functools

import numpy as np

from nmcompare.core.backend import load_mitsuba
from nmcompare.rendering import polytope as first_hit

CLOSED_FORMS = (None, "lambert", "normalmap", "normalmap_shadowed")
TABLE_SIZE = 2049  # K(c) at c = -1 + 2 i / (TABLE_SIZE - 1); linear interpolation error < 1e-6


def shadow_terminator(cos_n, cos_w):
    """Mitsuba's normalmap shadowing term G (Conty Estevez et al. 2019) for a shading
    normal at cos_n and a direction at cos_w to the (geometric = local) normal."""
    tan2_n = (1.0 - cos_n**2) / np.maximum(cos_n**2, 1e-300)
    alpha2 = np.minimum(0.125 * tan2_n, 1.0)
    tan2_w = (1.0 - cos_w**2) / np.maximum(cos_w**2, 1e-300)
    return 2.0 / (1.0 + np.sqrt(1.0 + alpha2 * tan2_w))


def lune_factor(c, shadowing: bool = False, order: int = 96):
    """(1 / pi) * integral over H(n_g) of max(0, n_s . w) [G(w)] dw for n_s . n_g = c, by
    quadrature: in polar angle theta to n_g the azimuth integral of max(0, a cos phi + b)
    is closed form, 2 (a sin phi0 + b phi0) with phi0 = arccos(-b / a), and Gauss-Legendre
    runs on each side of the kink at a = |b|. Without G it is (1 + c) / 2 (the tests hold
    it to that); with G it is what `lune_factor_table` tabulates."""
    c = np.clip(np.atleast_1d(np.asarray(c, np.float64)), -1.0, 1.0)
    s = np.sqrt(1.0 - c * c)
    kink = np.arctan2(np.abs(c), s)  # a = |b| there: theta_w = atan(|c| / s)
    x, w = np.polynomial.legendre.leggauss(order)
    total = np.zeros_like(c)
    for lo, hi in ((np.zeros_like(c), kink), (kink, np.full_like(c, np.pi / 2))):
        half = (hi - lo)[:, None] / 2
        theta = lo[:, None] + half * (x[None, :] + 1.0)
        a, b = s[:, None] * np.sin(theta), c[:, None] * np.cos(theta)
        ratio = np.clip(-b / np.maximum(a, 1e-300), -1.0, 1.0)
        phi0 = np.where(a > np.abs(b), np.arccos(ratio), np.where(b > 0, np.pi, 0.0))
        azimuth = 2.0 * (a * np.sin(phi0) + b * phi0)
        if shadowing:
            azimuth = azimuth * shadow_terminator(c[:, None], np.cos(theta))
        total += np.sum(w[None, :] * half * azimuth * np.sin(theta), axis=1)
    return total / np.pi


@functools.cache
def lune_factor_table(shadowing: bool) -> np.ndarray:
    """K(c) on TABLE_SIZE points of [-1, 1] (float32, for linear interpolation)."""
    return lune_factor(np.linspace(-1.0, 1.0, TABLE_SIZE), shadowing).astype(np.float32)


@functools.cache
def convex_integrator_class(variant: str):
    """The integrator class for a Mitsuba variant (it subclasses that variant's type)."""
    mi = load_mitsuba(variant)
    import drjit as dr

    def power_heuristic(a, b):
        a2, b2 = dr.square(a), dr.square(b)
        return dr.select(a2 + b2 > 0, a2 / (a2 + b2), 0.0)

    class ConvexDirectIntegrator(mi.SamplingIntegrator):
        """Camera ray, an emitting surface's radiance at its hit, delta lights every sample,
        the environment in closed form or by MIS; no other ray. Given a
        `first_hit.Polytope` the camera ray's hit is found from its planes instead of by
        Embree.

        With a closed form, everything after the hit (the surface interaction, the
        textures, the mode's normal, the lights) runs in a call that only the lanes that
        hit enter (`_closed_form`): a packet of camera rays that all miss skips it. Inline,
        every lane computed it and the misses threw it away: on scenes/cube.yaml at
        512x512 in a job's one scene that cost 1.9-2.5x the CPU seconds of a depth-only
        camera-ray pass, and costs 1.25-1.6x through the call, images bit-identical
        (benchmarks/bench_targets.py). Dr.Jit inlines a call to a single target, so the
        misses get a target of their own, which returns black.
        """

        def __init__(self, props=None, closed_form=None, polytope=None):
            super().__init__(props if props is not None else mi.Properties())
            if closed_form not in CLOSED_FORMS:
                raise ValueError(f"closed_form {closed_form!r}: one of {CLOSED_FORMS}")
            self.closed_form = closed_form
            self.polytope = polytope
            self.normal = None
            if closed_form == "normalmap_shadowed":
                self.table = mi.Float(lune_factor_table(True))

        def bind(self, parts):
            """The scene's (shape, Shading) pairs: the closed forms read `Shading.normal`."""
            if self.polytope is not None and len(parts) != 1:
                raise ValueError("the analytic first hit needs exactly one object")
            if self.closed_form is not None:
                if len(parts) != 1:
                    raise ValueError("a closed form needs exactly one object")
                self.normal = parts[0][1].normal

        def sample(self, scene, sampler, ray, medium=None, active=True):
            if self.closed_form is not None:
                return self._closed_form(scene, ray, active), active, []
            if self.polytope is None:
                si = scene.ray_intersect(ray, mi.RayFlags.All, True, active)  # coherent
            else:
                si = first_hit.ray_intersect(mi, scene.shapes()[0], self.polytope, ray, active)
            hit = active & si.is_valid()
            ctx = mi.BSDFContext()
            shapes = scene.shapes()
            bsdf = shapes[0].bsdf() if len(shapes) == 1 else si.bsdf(ray)  # inline: see above
            n_g = si.n
            front = hit & (dr.dot(n_g, -ray.d) > 0)  # the back of an open mesh: black
            result = mi.Spectrum(0.0)
            env = scene.environment()
            if env is not None:
                miss = active & ~si.is_valid()
                result += dr.select(miss, env.eval(si, miss), 0.0)
            glow = shapes[0].emitter() if len(shapes) == 1 else None
            if glow is not None:  # emission at the hit; a convex object cannot light itself
                result += dr.select(front, glow.eval(si, front), 0.0)
            elif len(shapes) > 1:
                result += dr.select(front, si.emitter(scene, front).eval(si, front), 0.0)
            return self._mis(scene, env, sampler, si, bsdf, ctx, front, result), active, []

        def _closed_form(self, scene, ray, active):
            """The environment on the misses; the hit's shading (`_shade`) in a call that
            only the lanes that hit enter (see the class docstring)."""
            if self.normal is None:
                raise RuntimeError("ConvexDirectIntegrator.bind(parts) was not called")
            shape = scene.shapes()[0]
            if self.polytope is None:
                pi = scene.ray_intersect_preliminary(ray, True, active)  # coherent
            else:
                pi = first_hit.preliminary_intersection(
                    mi, mi.ShapePtr(shape), self.polytope, ray, active
                )
            hit = active & pi.is_valid()
            result = mi.Spectrum(0.0)
            env = scene.environment()
            if env is not None:  # on a miss, as Mitsuba's surface interaction holds it
                miss = active & ~hit
                si = dr.zeros(mi.SurfaceInteraction3f)
                si.t, si.wi, si.time, si.wavelengths = dr.inf, -ray.d, ray.time, ray.wavelengths
                result += dr.select(miss, env.eval(si, miss), 0.0)

            def shade(ray, pi):
                return self._shade(scene, shape, ray, pi)

            def black(ray, pi):
                return mi.Spectrum(0.0)

            index = dr.select(hit, mi.UInt32(0), mi.UInt32(1))
            return result + dr.switch(index, [shade, black], ray, pi)

        def _shade(self, scene, shape, ray, pi):
            """The closed forms at a hit: its emission, delta lights by formula, the
            environment's lune."""
            si = pi.compute_surface_interaction(ray, mi.RayFlags.All, pi.is_valid())
            bsdf = shape.bsdf()
            n_g = si.n
            front = si.is_valid() & (dr.dot(n_g, -ray.d) > 0)  # the back of an open mesh
            result = mi.Spectrum(0.0)
            glow = shape.emitter()
            if glow is not None:  # emission at the hit; a convex object cannot light itself
                result += dr.select(front, glow.eval(si, front), 0.0)
            n_s = self.normal(si, front)
            albedo = bsdf.eval_diffuse_reflectance(si, front)
            facing = front & (dr.dot(n_s, -ray.d) > 0)  # diffuse: cos_theta_i > 0
            for emitter in scene.emitters():
                if mi.has_flag(emitter.flags(), mi.EmitterFlags.Delta):
                    ds, weight = emitter.sample_direction(si, mi.Point2f(0.5), front)
                    ok = facing & (dr.dot(n_g, ds.d) > 0) & (ds.pdf > 0)
                    cosine = dr.maximum(dr.dot(n_s, ds.d), 0.0)
                    if self.closed_form == "normalmap_shadowed":
                        cosine *= self._shadowing(si.to_local(n_s), si.to_local(ds.d))
                    result += dr.select(ok, albedo * (dr.inv_pi * cosine) * weight, 0.0)
            env = scene.environment()
            if env is not None:
                radiance = env.eval(dr.zeros(mi.SurfaceInteraction3f), front)  # constant
                result += dr.select(facing, radiance * albedo * self._lune(dr.dot(n_s, n_g)), 0)
            return result

        @staticmethod
        def _shadowing(n_local, wo_local):
            """Mitsuba's `eval_shadow_terminator` (normalmap_helpers.h), both vectors in the
            unperturbed shading frame."""

            def tan2(v):
                cos2 = dr.square(v.z)
                return dr.maximum(1.0 - cos2, 0.0) / cos2

            alpha2 = dr.minimum(0.125 * tan2(n_local), 1.0)
            return 2.0 / (1.0 + dr.sqrt(1.0 + alpha2 * tan2(wo_local)))

        def _lune(self, c):
            """K(c): (1 / pi) * integral over H(n_g) of the cosine [times G] (see above)."""
            if self.closed_form != "normalmap_shadowed":
                return dr.fma(c, 0.5, 0.5)
            x = dr.clip(dr.fma(c, 0.5, 0.5), 0.0, 1.0) * (TABLE_SIZE - 1)
            i = dr.minimum(mi.UInt32(x), TABLE_SIZE - 2)
            t = x - mi.Float(i)
            k0 = dr.gather(mi.Float, self.table, i)
            k1 = dr.gather(mi.Float, self.table, i + 1)
            return dr.lerp(k0, k1, t)

        def _mis(self, scene, env, sampler, si, bsdf, ctx, front, result):
            """Delta lights through `bsdf.eval`, the environment by MIS."""
            n_g = si.n
            for emitter in scene.emitters():
                if mi.has_flag(emitter.flags(), mi.EmitterFlags.Delta):
                    ds, weight = emitter.sample_direction(si, mi.Point2f(0.5), front)
                    ok = front & (dr.dot(n_g, ds.d) > 0) & (ds.pdf > 0)
                    value = bsdf.eval(ctx, si, si.to_local(ds.d), front)  # one mask: see above
                    result += dr.select(ok, value * weight, 0.0)
            if env is not None:
                result += self._environment(scene, env, sampler, si, bsdf, ctx, front)
            return result

        def _environment(self, scene, env, sampler, si, bsdf, ctx, front):
            """The environment term by MIS; a direction with dot(n_g, w) > 0 escapes."""
            n_g = si.n
            # Emitter sampling.
            ds, weight = env.sample_direction(si, sampler.next_2d(front), front)
            ok = front & (dr.dot(n_g, ds.d) > 0) & (ds.pdf > 0)
            value, bsdf_pdf = bsdf.eval_pdf(ctx, si, si.to_local(ds.d), front)
            out = dr.select(ok, value * weight * power_heuristic(ds.pdf, bsdf_pdf), 0.0)
            # BSDF sampling.
            sample2 = sampler.next_2d(front)
            bs, bsdf_weight = bsdf.sample(ctx, si, sampler.next_1d(front), sample2, front)
            wo = si.to_world(bs.wo)
            ok = front & (dr.dot(n_g, wo) > 0) & (bs.pdf > 0)
            esc = dr.zeros(mi.SurfaceInteraction3f)
            esc.wi = -wo
            esc.p = si.p
            esc.t = dr.inf
            radiance = env.eval(esc, ok)
            ds_b = mi.DirectionSample3f()
            ds_b.d = wo
            ds_b.delta = False
            em_pdf = env.pdf_direction(si, ds_b, ok)
            out += dr.select(ok, bsdf_weight * radiance * power_heuristic(bs.pdf, em_pdf), 0.0)
            return out

        def aov_names(self):
            return []

        def to_string(self):
            return "ConvexDirectIntegrator[]"

    return ConvexDirectIntegrator


def convex_integrator(mi, closed_form=None, polytope=None):
    """An instance for the current variant, ready to put into a scene dict (a closed form
    needs `bind(parts)` once the scene is built: `scene.build_scene` does it)."""
    return convex_integrator_class(mi.variant())(closed_form=closed_form, polytope=polytope)
