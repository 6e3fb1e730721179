"""`microfacet`: microfacet-based normal mapping (Schuessler, Heitz, Hanika, Dachsbacher 2017,
"Microfacet-based Normal Mapping for Robust Monte Carlo Path Tracing", ACM TOG 36(6)).

The mapped normal is `tbn`'s (same tangent frame, `TangentSpaceBSDF.world_normal`), but
instead of shading a tilted lobe that is cut at the surface, each point is a microsurface
of two facets over the smooth surface (normal w_g, the shading frame's z):

- the perturbed facet, normal w_p (the mapped normal), with the nested BSDF;
- the tangent facet, w_t = normalize(w_g <w_g, w_p> - w_p), a perfect mirror, which
  lies perpendicular to the surface and closes the groove.

Projected areas per unit surface area: a_p(w) = <w, w_p>+ / <w_p, w_g>,
a_t(w) = <w, w_t>+ sqrt(1 - <w_p, w_g>^2) / <w_p, w_g>; a ray from w first meets the
perturbed facet with probability lambda_p(w) = a_p / (a_p + a_t); a ray leaving a facet
in direction w escapes with probability G1(w) = min(1, <w, w_g> / (a_p(w) + a_t(w)))
(0 for <w, w_g> <= 0), else it meets the other facet.

- `sample` is the paper's random walk on the two facets, untruncated: every event
  multiplies the weight by the nested BSDF's sample weight (or by 1 on the mirror) and
  the walk ends only when the ray escapes, so a white nested BSDF returns weight 1 on
  every path (energy is conserved exactly). `MAX_EVENTS` is only a safety net against a
  numerical loop; `walk_statistics` counts how often it is reached (never, in the tests).
- `eval` is exact for the paths of at most two facet events, as the paper writes them in
  closed form: p; p then t; t then p. It leaves out the longer walks, so it is an
  approximation that never exceeds the true value (the share it misses is a figure in
  the README).
- `pdf` is an approximation: 0.9 x the density of those same paths (nested pdfs in place
  of nested values) + 0.1 x a cosine density (`DEFENSIVE`), so that it is positive
  wherever a longer walk can leave; it integrates to at most 1. `sample`
  reports `pdf(wi, wo)` for its direction, so MIS weights of both strategies agree; the
  exact density of `sample` has no closed form, so `mitsuba.chi2` applies only where the
  model falls back to the nested BSDF.

Guards: where w_p is within `FLAT_SIN` of w_g the nested BSDF is used as is; where w_p
grazes or faces below the surface (<w_p, w_g> < `MIN_COS`) it is lowered onto the cone
<w_p, w_g> = `MIN_COS` (a_t stays finite). A viewer behind the geometric surface sees
the nested BSDF unperturbed (policy 0 of `nmcompare.modes.perturbed`), and light below the
geometric surface is not reflected (policy 2); a walk never leaves below w_g anyway.
"""

from __future__ import annotations

import functools

from nmcompare.core.backend import load_mitsuba
from nmcompare.modes.base import Mode, Shading, nested_bsdf, normal_texture
from nmcompare.modes.tbn import bsdf_class as tbn_class

MAX_EVENTS = 4096
FLAT_SIN = 1e-4
MIN_COS = 0.05
"""Walks get longer as w_p grazes (median about 1.5 / <w_p, w_g> events, the longest of
20k walks about 20 / <w_p, w_g>): at 0.05 (87 degrees) the longest seen was 423 events,
a tenth of `MAX_EVENTS`."""
DEFENSIVE = 0.1
"""Share of a cosine density mixed into `pdf`, so it is positive wherever a longer walk
can leave (MIS needs pdf > 0 wherever `sample` goes)."""


@functools.cache
def microfacet_class(variant: str):
    """The Python BSDF class for a Mitsuba variant, on `tbn`'s base class."""
    mi = load_mitsuba(variant)
    import drjit as dr  # deferred: Dr.Jit loads with Mitsuba's variant

    base = tbn_class(variant)

    def reflect(v, n):
        return v - 2.0 * dr.dot(v, n) * n

    class MicrofacetNormalBSDF(base):
        """Microfacet-based normal mapping around `TangentSpaceBSDF`'s mapped normal."""

        walk_statistics = None  # set to a dict to count capped walks (tests)

        # --- the microsurface, in the local shading frame (w_g = +z) -------------------
        def microsurface(self, si, active):
            """(w_p, w_t, flat, world frame of the perturbed facet), all local but the frame."""
            n_world, s_hint = self.world_normal(si, active)
            wp = si.sh_frame.to_local(n_world)
            sin_xy = dr.sqrt(dr.square(wp.x) + dr.square(wp.y))
            flat = sin_xy < FLAT_SIN
            # Lower a grazing / below-surface normal onto the cone cos = MIN_COS.
            low = wp.z < MIN_COS
            scale = dr.sqrt(1.0 - MIN_COS * MIN_COS) * dr.rcp(dr.maximum(sin_xy, 1e-30))
            wp = dr.select(low & ~flat, mi.Vector3f(wp.x * scale, wp.y * scale, MIN_COS), wp)
            wp = dr.select(flat, mi.Vector3f(0.0, 0.0, 1.0), dr.normalize(wp))
            inv = dr.rcp(dr.maximum(dr.sqrt(dr.square(wp.x) + dr.square(wp.y)), 1e-30))
            wt = dr.select(
                flat, mi.Vector3f(1.0, 0.0, 0.0), mi.Vector3f(-wp.x * inv, -wp.y * inv, 0.0)
            )
            frame = _frame_from(si.sh_frame.to_world(wp), s_hint)
            return wp, wt, flat, frame

        @staticmethod
        def projected(w, wp, wt):
            """(a_p(w), a_t(w))."""
            ap = dr.maximum(dr.dot(w, wp), 0.0) / wp.z
            at = dr.maximum(dr.dot(w, wt), 0.0) * dr.sqrt(dr.maximum(1.0 - wp.z * wp.z, 0.0)) / wp.z
            return ap, at

        def lambda_p(self, w, wp, wt):
            ap, at = self.projected(w, wp, wt)
            total = ap + at
            return dr.select(total > 0, ap / dr.maximum(total, 1e-30), 0.0)

        def g1(self, w, wp, wt):
            ap, at = self.projected(w, wp, wt)
            g = dr.minimum(1.0, w.z / dr.maximum(ap + at, 1e-30))
            return dr.select(w.z > 0, g, 0.0)

        def _on_facet(self, si, frame, wi_local):
            """The interaction the nested BSDF sees on the perturbed facet."""
            psi = mi.SurfaceInteraction3f(si)
            psi.sh_frame = frame
            psi.wi = frame.to_local(si.sh_frame.to_world(wi_local))
            return psi

        def _to_facet(self, si, frame, v):
            return frame.to_local(si.sh_frame.to_world(v))

        def _from_facet(self, si, frame, v):
            return si.sh_frame.to_local(frame.to_world(v))

        def _front(self, si, active):
            """Policy 0: the viewer is in front of both the geometric and shading surface."""
            return active & (dr.dot(si.n, si.to_world(si.wi)) > 0) & (si.wi.z > 0)

        # --- sample: the random walk -----------------------------------------------------
        def walk(self, ctx, si, sample1, sample2, active=True, max_events=MAX_EVENTS):
            """(direction out, weight, events, escaped) of the walk from si.wi (local).

            `max_events` < MAX_EVENTS truncates the walk (tests compare that with `eval`);
            a walk still inside at the cap returns weight 0.
            """
            wp, wt, flat, frame = self.microsurface(si, active)
            wi = si.wi
            seed = dr.reinterpret_array(mi.UInt32, sample1)
            rng = mi.PCG32(
                size=dr.width(sample1),
                initstate=mi.UInt64(seed)
                + (mi.UInt64(dr.reinterpret_array(mi.UInt32, sample2.x)) << 32),
                initseq=mi.UInt64(dr.reinterpret_array(mi.UInt32, sample2.y)),
            )
            on_p = sample1 < self.lambda_p(wi, wp, wt)
            d = -wi  # the ray's direction of travel
            weight = mi.Spectrum(1.0)
            events = mi.UInt32(0)
            alive = mi.Bool(active)
            escaped = mi.Bool(False)
            first = mi.Bool(True)

            def cond(d, weight, events, alive, escaped, on_p, first, rng):
                return alive

            def body(d, weight, events, alive, escaped, on_p, first, rng):
                u = dr.select(first, sample2, mi.Point2f(rng.next_float32(), rng.next_float32()))
                psi = self._on_facet(si, frame, -d)
                # A ray reaches w_p from its front; rounding can put a grazing one a hair
                # behind it: lift it onto the facet rather than lose the walk.
                psi.wi = dr.normalize(mi.Vector3f(psi.wi.x, psi.wi.y, dr.maximum(psi.wi.z, 1e-6)))
                bs, w = self.nested.sample(ctx, psi, rng.next_float32(), u, alive & on_p)
                d_p = self._from_facet(si, frame, bs.wo)
                ok_p = bs.pdf > 0
                d_new = dr.select(on_p, d_p, reflect(d, wt))
                weight = dr.select(alive & on_p, dr.select(ok_p, weight * w, 0.0), weight)
                d = dr.select(alive, d_new, d)
                events = dr.select(alive, events + 1, events)
                out = alive & (rng.next_float32() < self.g1(d, wp, wt))
                escaped |= out
                dead = alive & dr.all(weight == 0)
                alive = alive & ~out & ~dead & (events < max_events)
                on_p = ~on_p
                first = mi.Bool(False)
                return d, weight, events, alive, escaped, on_p, first, rng

            d, weight, events, alive, escaped, on_p, first, rng = dr.while_loop(
                (d, weight, events, alive, escaped, on_p, first, rng), cond, body
            )
            weight = dr.select(escaped, weight, 0.0)
            # The flat case: the nested BSDF as is (its own sampling, in the shading frame).
            bs0, w0 = self.nested.sample(ctx, si, sample1, sample2, active & flat)
            d = dr.select(flat, bs0.wo, d)
            weight = dr.select(flat, dr.select(bs0.pdf > 0, w0, 0.0), weight)
            escaped = dr.select(flat, bs0.pdf > 0, escaped)
            return d, weight, events, escaped

        def sample(self, ctx, si, sample1, sample2, active=True):
            front = self._front(si, active)
            wo, weight, events, escaped = self.walk(ctx, si, sample1, sample2, front)
            # Counting needs evaluated values: only in direct (test) calls, not in a
            # symbolic vcall, which traces every live BSDF instance.
            if self.walk_statistics is not None and not dr.flag(dr.JitFlag.SymbolicScope):
                capped = front & ~escaped & (events >= MAX_EVENTS)
                stats = self.walk_statistics
                stats["walks"] = stats.get("walks", 0) + int(dr.count(front)[0])
                stats["capped"] = stats.get("capped", 0) + int(dr.count(capped)[0])
                stats["max_events"] = max(stats.get("max_events", 0), int(dr.max(events)[0]))
            valid = front & escaped & (dr.dot(si.n, si.to_world(wo)) > 0)  # policy 2
            bs = mi.BSDFSample3f()
            bs.wo = wo
            bs.pdf = dr.select(valid, self.pdf(ctx, si, wo, valid), 0.0)
            bs.eta = 1.0
            bs.sampled_type = mi.UInt32(+mi.BSDFFlags.DiffuseReflection)
            bs.sampled_component = mi.UInt32(0)
            valid &= bs.pdf > 0
            bs.pdf = dr.select(valid, bs.pdf, 0.0)
            return bs, dr.select(valid, weight, 0.0)

        # --- eval and pdf: the paths of at most two events --------------------------------
        def terms(self, ctx, si, wo, active=True, use_pdf=False):
            """(p, p then t, t then p) contributions to eval * cos (or pdf with `use_pdf`)."""
            wp, wt, flat, frame = self.microsurface(si, active)
            wi = si.wi
            nested = self.nested.pdf if use_pdf else self.nested.eval
            zero = mi.Float(0.0) if use_pdf else mi.Spectrum(0.0)
            lam_p = self.lambda_p(wi, wp, wt)
            g_o = self.g1(wo, wp, wt)
            psi = self._on_facet(si, frame, wi)
            single = lam_p * g_o * nested(ctx, psi, self._to_facet(si, frame, wo), active)
            wo_r = reflect(wo, wt)  # leaves p as wo_r, meets t, leaves as wo
            ok2 = active & (dr.dot(wo, wt) > 0) & ~flat
            pt = nested(ctx, psi, self._to_facet(si, frame, wo_r), ok2)
            pt = dr.select(ok2, lam_p * (1.0 - self.g1(wo_r, wp, wt)) * g_o * pt, zero)
            wi_r = reflect(wi, wt)  # meets t first, reaches p as if from wi_r
            ok3 = active & (dr.dot(wi, wt) > 0) & ~flat
            psi_r = self._on_facet(si, frame, wi_r)
            tp = nested(ctx, psi_r, self._to_facet(si, frame, wo), ok3)
            tp = dr.select(ok3, (1.0 - lam_p) * g_o * tp, zero)
            direct = nested(ctx, si, wo, active & flat)
            single = dr.select(flat, direct, single)
            return single, pt, tp

        def _valid(self, si, wo, active):
            front = self._front(si, active)
            return front & (wo.z > 0) & (dr.dot(si.n, si.to_world(wo)) > 0)

        def eval(self, ctx, si, wo, active=True):
            valid = self._valid(si, wo, active)
            a, b, c = self.terms(ctx, si, wo, valid)
            return dr.select(valid, a + b + c, 0.0)

        def pdf(self, ctx, si, wo, active=True):
            valid = self._valid(si, wo, active)
            a, b, c = self.terms(ctx, si, wo, valid, use_pdf=True)
            _, _, flat, _ = self.microsurface(si, active)
            mixed = (1.0 - DEFENSIVE) * (a + b + c) + DEFENSIVE * dr.inv_pi * wo.z
            return dr.select(valid, dr.select(flat, a, mixed), 0.0)

        def eval_pdf(self, ctx, si, wo, active=True):
            return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

    def _frame_from(n, s_hint):
        s = s_hint - n * dr.dot(n, s_hint)
        ok = dr.squared_norm(s) > 1e-12
        s = dr.select(ok, dr.normalize(s), mi.Frame3f(n).s)
        return mi.Frame3f(s, dr.cross(n, s), n)

    return MicrofacetNormalBSDF


def shading(mi, config, obj) -> Shading:
    bsdf = microfacet_class(mi.variant())(nested_bsdf(mi, obj), normal_texture(mi, obj))

    def normal(si, active=True):
        wp, _, _, _ = bsdf.microsurface(si, active)
        return si.sh_frame.to_world(wp)

    return Shading(bsdf, normal, lambda si, active=True: bsdf.world_normal(si, active)[0])


MODE = Mode(
    name="microfacet",
    summary="microfacet-based normal mapping (Schuessler et al. 2017) on tbn's tangent frame",
    shading=shading,
    uses_normal_map=True,
    tangent_frame=True,
    in_default=False,
)
