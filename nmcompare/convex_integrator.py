"""Direct light on a lone convex object, with visibility known in closed form.

For one convex object (`meshes.is_convex`: the surface lies behind every face's plane),
a ray leaving a surface point p in a direction w with dot(n_g, w) > 0 starts outside the
half-space that holds the whole surface and stays outside it, so it hits nothing: it is
unoccluded exactly then, and nothing can be reflected onto the object. What remains of
the light transport is the camera ray plus, at its hit,

- every delta light (point, directional) evaluated at every sample through the mode's
  BSDF (`bsdf.eval`), no random choice among them, no shadow ray;
- the environment (`constant`), if any, by multiple importance sampling of the BSDF
  (`bsdf.sample`) and the environment (`sample_direction`), power heuristic, with the same
  closed-form visibility instead of a ray;
- the environment seen directly where the camera ray misses.

It only calls the BSDF's `eval`, `sample` and `pdf`, so it works for every shading mode,
Mitsuba's `normalmap` included. `nmcompare.plan` decides when it applies.

Cost: the four BSDF calls of a sample (two delta lights, `eval_pdf` and `sample`) see the
same surface point, so their frame and texture work is the same. Three choices let Dr.Jit's
value numbering (`dr.JitFlag.ValueNumbering`, on by default) merge it into one copy in the
kernel: with one shape the concrete BSDF (`shape.bsdf()`) is called instead of the
`BSDFPtr`, so the calls are traced inline rather than as four virtual calls; every call
gets the same mask (`front`; the per-direction masks are applied afterwards with
`dr.select`), because a gather under another mask is another operation; and the modes'
textures look up under the hit mask whatever finer mask a BSDF passes
(`shaders.HitMaskedTexture`). Camera rays are traced as coherent (Embree's coherent
mode). Fields of the SurfaceInteraction that no call reads are dead code and never reach
the kernel, so `RayFlags` need not be narrowed. Measured in benchmarks/bench_plan.py.
"""

from __future__ import annotations

import functools

from .backend import load_mitsuba


@functools.cache
def convex_integrator_class(variant: str):
    """The integrator class for a Mitsuba variant (it subclasses that variant's type)."""
    mi = load_mitsuba(variant)
    import drjit as dr

    def power_heuristic(a, b):
        a2, b2 = dr.square(a), dr.square(b)
        return dr.select(a2 + b2 > 0, a2 / (a2 + b2), 0.0)

    class ConvexDirectIntegrator(mi.SamplingIntegrator):
        """Camera ray, delta lights every sample, environment by MIS; no other ray."""

        def __init__(self, props=None):
            super().__init__(props if props is not None else mi.Properties())

        def sample(self, scene, sampler, ray, medium=None, active=True):
            si = scene.ray_intersect(ray, mi.RayFlags.All, True, active)  # coherent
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
            for emitter in scene.emitters():
                if mi.has_flag(emitter.flags(), mi.EmitterFlags.Delta):
                    ds, weight = emitter.sample_direction(si, mi.Point2f(0.5), front)
                    ok = front & (dr.dot(n_g, ds.d) > 0) & (ds.pdf > 0)
                    value = bsdf.eval(ctx, si, si.to_local(ds.d), front)  # one mask: see above
                    result += dr.select(ok, value * weight, 0.0)
            if env is not None:
                result += self._environment(scene, env, sampler, si, bsdf, ctx, front)
            return result, active, []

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


def convex_integrator(mi):
    """An instance for the current variant, ready to put into a scene dict."""
    return convex_integrator_class(mi.variant())()
